"""The receiver velocity's gate (navfuse.gnss.velocity): a chi-square test whose covariance scale is learnt
from the velocities it admitted."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from navfuse.gnss.velocity import VELOCITY_ALPHA, VELOCITY_SCALE_MAX, VelocityGate
from navfuse.stats import chi2_threshold

SIGMA = 0.5
P_V = np.eye(3) * 0.01


def _offset_for_nis(nis: float) -> np.ndarray:
    """A 3-D velocity offset whose NIS against ``P_V + diag(s^2, s^2, (1.5 s)^2)`` is ``nis`` (all east)."""
    return np.array([np.sqrt(nis * (P_V[0, 0] + SIGMA ** 2)), 0.0, 0.0])


def test_consistent_velocities_keep_the_plain_chi_square_gate():
    rng = np.random.default_rng(0)
    g = VelocityGate()
    S = P_V + np.diag([SIGMA ** 2, SIGMA ** 2, (1.5 * SIGMA) ** 2])
    L = np.linalg.cholesky(S)
    for _ in range(500):
        w, _, _ = g.weigh(L @ rng.normal(size=3), np.zeros(3), P_V, SIGMA, quiet=True)
    assert g.scale < 1.6  # the running NIS per dof of chi-square(3) draws hovers near 1
    assert g.weigh(_offset_for_nis(2.0 * chi2_threshold(3, VELOCITY_ALPHA)), np.zeros(3), P_V, SIGMA, True)[0] is None


def test_a_prediction_drifting_over_several_fixes_is_followed_a_lone_jump_is_not():
    """The px4log turn's NIS sequence is admitted; the same largest NIS after a quiet stretch is left out."""
    turn = [1.0, 2.0, 11.4, 14.4, 32.1, 28.0, 33.0, 57.9, 71.6, 55.8, 34.9, 10.1]
    g = VelocityGate()
    weights = [g.weigh(_offset_for_nis(x), np.zeros(3), P_V, SIGMA, quiet=True)[0] for x in turn]
    assert all(w == 1.0 for w in weights), weights
    quiet = VelocityGate()
    for _ in range(20):
        quiet.weigh(_offset_for_nis(2.0), np.zeros(3), P_V, SIGMA, quiet=True)
    assert quiet.weigh(_offset_for_nis(71.6), np.zeros(3), P_V, SIGMA, quiet=True)[0] is None


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(0.0, 1e4), min_size=1, max_size=60))
def test_the_scale_stays_within_its_bounds(nis_values):
    g = VelocityGate()
    scales = []
    for x in nis_values:
        g.weigh(_offset_for_nis(x), np.zeros(3), P_V, SIGMA, quiet=bool(int(x) % 2))
        scales.append(g.scale)
    assert len(scales) == len(nis_values) and min(scales) >= 1.0 and max(scales) <= VELOCITY_SCALE_MAX
