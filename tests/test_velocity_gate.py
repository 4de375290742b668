"""The receiver velocity's gate (navfuse.gnss.velocity): a chi-square test whose covariance scale is learnt
from the velocities it admitted."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from navfuse.gnss.integrity import InnovationStats
from navfuse.gnss.velocity import VELOCITY_ALPHA, VELOCITY_SCALE_MAX, VelocityGate, velocity_S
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
    # twice the plain gate is left out (not quiet: no down-weighting of a lone borderline one)
    assert g.weigh(_offset_for_nis(2.0 * chi2_threshold(3, VELOCITY_ALPHA)), np.zeros(3), P_V, SIGMA, False)[0] is None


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


def test_the_measured_covariance_tests_the_horizontal_against_what_the_log_showed():
    """A receiver whose velocity error is all shared (f = 0) and a 0.05 m/s prediction: a 1 m/s step east
    at 45 deg (a carry-off's onset) is NIS 4 against the default 0.5 m/s sigma (fused) and about 800 against
    ``k P_v`` (left out). ``k`` scales the horizontal block, the vertical keeps the whole sigma, and the
    covariance is never below ``P_v``."""
    P_v = np.eye(3) * 0.05 ** 2
    step = np.array([0.7071, 0.7071, 0.0])
    whole = VelocityGate().weigh(step, np.zeros(3), P_v, SIGMA, quiet=True)
    measured = VelocityGate().weigh(step, np.zeros(3), P_v, SIGMA, True, InnovationStats(1.0, 0.0, 0.0))
    assert whole[0] == 1.0 and whole[1] < 5.0
    assert measured[0] is None and measured[1] == pytest.approx(1.0 / 0.05 ** 2, rel=1e-3)
    S = velocity_S(P_v, SIGMA, InnovationStats(3.0, 0.5, 0.0))
    np.testing.assert_allclose(S[:2, :2], 3.0 * (P_v[:2, :2] + 0.5 * SIGMA ** 2 * np.eye(2)))
    assert S[2, 2] == pytest.approx(P_v[2, 2] + (1.5 * SIGMA) ** 2)
    assert np.linalg.eigvalsh(S - P_v).min() >= -1e-12


@pytest.mark.parametrize("times_gate, quiet, fused", [(1.5, True, True), (1.5, False, False), (2.5, True, False)])
def test_a_lone_borderline_velocity_is_down_weighted_as_a_position_is(times_gate, quiet, fused):
    """After a quiet stretch, one velocity within twice the gate is fused with its sigma scaled to bring it to
    the gate (a turn's first step beyond the prediction's covariance: the px4log's at 30.8 s, NIS 1.06 x the
    gate, left out, cost its clean run 0.61 m RMSE against 0.50 m); beyond twice the gate, or with something
    else against the GNSS, it is left out."""
    g = VelocityGate()
    for _ in range(20):
        g.weigh(_offset_for_nis(2.0), np.zeros(3), P_V, SIGMA, quiet=True)
    gate = chi2_threshold(3, VELOCITY_ALPHA) * g.scale
    w, x, _ = g.weigh(_offset_for_nis(times_gate * gate), np.zeros(3), P_V, SIGMA, quiet=quiet)
    assert (w is not None) == fused
    if fused:
        assert w == pytest.approx(np.sqrt(x / gate))
