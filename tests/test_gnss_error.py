"""The GNSS error the estimate inherits (navfuse.fusion.gnss_error) and the correlation time of fixes
(navfuse.stats.integrated_autocorrelation): known answers, then the Navigator on fixes that share their error."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scenario import FRAME, circle_records

from navfuse.fusion.config import NavigatorConfig
from navfuse.fusion.gnss_error import carried_after_fix
from navfuse.gnss.split import InnovationSplit, tail_scale, white_fraction
from navfuse.fusion.navigator import Navigator
from navfuse.stats import integrated_autocorrelation


@settings(max_examples=25, deadline=None)
@given(f_true=st.floats(0.0, 1.0), P=st.floats(0.0, 0.5), s=st.floats(0.3, 3.0), seed=st.integers(0, 10_000))
def test_white_fraction_recovers_the_white_share(f_true, P, s, seed):
    """Innovations of variance P + f s^2 (the white part of a claimed s^2): f back within sampling error."""
    rng = np.random.default_rng(seed)
    n = 2000
    nu = rng.normal(0.0, math.sqrt(P + f_true * s * s), n)
    f = white_fraction(nu ** 2, np.full(n, P), np.full(n, s * s))
    # the median's standard error for 2000 chi2_1 samples is about 4 % of rho; in f that is 4 % (P + s^2) / s^2
    assert abs(f - f_true) <= 0.15 * (P + s * s) / (s * s) + 1e-9
    assert 0.0 <= f <= 1.0


def test_white_fraction_ignores_bad_samples_and_bounds():
    assert white_fraction([np.nan, np.inf], [0.1, 0.1], [1.0, 1.0]) == 0.0
    assert white_fraction(np.full(100, 50.0), np.zeros(100), np.ones(100)) == 1.0  # noisier than it claims
    assert white_fraction(np.zeros(100), np.full(100, 0.2), np.ones(100)) == 0.0


@settings(max_examples=25, deadline=None)
@given(c=st.floats(0.3, 20.0), seed=st.integers(0, 10_000))
def test_tail_scale_brings_a_scaled_chi_square_back_to_its_quantile(c, seed):
    """NIS that are c times chi-square(2): k = max(1, c) within the 99th percentile's sampling error (about 5 %
    of it for 5000 samples); the scaled NIS then exceed the 1e-4 gate about as often as chi-square does."""
    rng = np.random.default_rng(seed)
    nis = c * rng.chisquare(2, 5000)
    k = tail_scale(nis)
    assert k >= 1.0
    assert k == pytest.approx(max(1.0, c), rel=0.1)


def test_the_split_is_measured_once_enough_trusted_innovations_are_in_and_then_every_so_many():
    """Innovations of a receiver 20 % white (claimed 1 m, prediction 0.1 m): nothing measured before ``min_n``
    (f = 0, k = 1), then f near 0.2 and k near 1 (chi-square innovations), re-measured every ``every``."""
    rng = np.random.default_rng(3)
    sp = InnovationSplit(min_n=400, window=2000, every=100, report_change=0.0)
    quiet = InnovationSplit(min_n=400, window=2000, every=100, report_change=0.5)
    P, s2, f_true = 0.01, 1.0, 0.2
    remeasured, reported = [], []
    for i in range(1000):
        nu = rng.normal(0.0, math.sqrt(P + f_true * s2), 2)
        if sp.add(nu, np.eye(2) * P, s2):
            remeasured.append(i + 1)
        if quiet.add(nu, np.eye(2) * P, s2):
            reported.append(i + 1)
        if i + 1 < 400:
            assert not sp.measured and sp.fraction == 0.0 and sp.nis_scale == 1.0
    assert remeasured == [400, 500, 600, 700, 800, 900, 1000]
    assert reported == [400]  # the fraction never moves by 0.5 after the first measure
    assert abs(sp.fraction - f_true) <= 0.05
    assert 1.0 <= sp.nis_scale <= 1.2
    assert sp.claimed_sigma() == pytest.approx(1.0) and len(sp) == 1000


def test_tail_scale_of_a_heavy_tail_and_of_nothing():
    rng = np.random.default_rng(2)
    nis = rng.chisquare(2, 4000)
    nis[:200] *= 6.0  # 5 % outliers six times wider: the tail, not the median, sets k
    # The mixture's 99th percentile x: 0.95 exp(-x / 2) + 0.05 exp(-x / 12) = 0.01 (chi2_2's survival exp(-x / 2)).
    from scipy.optimize import brentq

    x99 = brentq(lambda x: 0.95 * math.exp(-x / 2) + 0.05 * math.exp(-x / 12) - 0.01, 1.0, 100.0)
    assert tail_scale(nis) == pytest.approx(x99 / 9.2103, rel=0.1)
    assert np.mean(nis / tail_scale(nis) > 9.2104) <= 0.0101  # chi2_2 at 0.99: 9.2103
    assert tail_scale([]) == 1.0 and tail_scale([np.nan, np.inf]) == 1.0


def test_carried_after_fix_is_the_kalman_complement():
    # a fix as good as the graph halves the inherited error: a quarter of its variance stays
    assert carried_after_fix(0.64, 1.0, 1.0) == pytest.approx(0.16)
    assert carried_after_fix(0.64, 0.0, 1.0) == pytest.approx(0.64)  # a certain graph does not move
    assert carried_after_fix(0.64, 1.0, 0.0) == pytest.approx(0.0)  # a perfect fix takes it all away
    assert carried_after_fix(0.64, math.nan, 1.0) == 0.64


@pytest.mark.parametrize("rho", [0.0, 0.5, 0.9])
def test_integrated_autocorrelation_of_a_first_order_process(rho):
    """AR(1) of lag-1 correlation rho: tau = (1 + rho) / (1 - rho)."""
    rng = np.random.default_rng(1)
    x = np.zeros((20_000, 2))
    for k in range(1, len(x)):
        x[k] = rho * x[k - 1] + rng.normal(size=2)
    tau_true = (1 + rho) / (1 - rho)
    assert integrated_autocorrelation(x) == pytest.approx(tau_true, rel=0.15)


def test_integrated_autocorrelation_degenerate():
    assert integrated_autocorrelation(np.ones(100)) == 1.0
    assert integrated_autocorrelation(np.arange(5.0)) == 1.0


def _coverage(shared, enabled: bool, white_m: float = 0.2):
    """The horizontal 3-sigma coverage, RMSE, median published sigma and the Navigator of a 150 s circle."""
    recs, sc = circle_records(duration_s=150.0, imu_hz=100, gnss_sigma_m=white_m, gnss_shared=shared, seed=5)
    cfg = NavigatorConfig()
    cfg.gnss_error.enabled = enabled
    nav = Navigator(cfg, frame=FRAME)
    inside, errs, sig = [], [], []
    for r in recs:
        for sol in nav.step(r):
            if sol.t >= 30.0 and int(round(sol.t * 100)) % 10 == 3:
                e = (sol.p_enu - np.asarray(sc.pose(sol.t).translation()))[:2]
                P = sol.covariance[3:5, 3:5]
                inside.append(float(e @ np.linalg.solve(P, e)) <= 11.83)  # chi2_2 at 3 sigma (99.73 %)
                errs.append(float(np.hypot(*e)))
                sig.append(math.sqrt(0.5 * np.trace(P)))
    nav.finish()
    return np.mean(inside), math.sqrt(np.mean(np.square(errs))), float(np.median(sig)), nav


def test_the_published_covariance_covers_a_shared_gnss_error():
    """Fixes 0.2 m white plus 1 m shared over 100 s, reported as their total (1.02 m): fused as independent
    the covariance averages down and misses the error the estimate carries; considered, it covers it."""
    shared = (1.0, 100.0)
    cov_off, rmse_off, sig_off, _ = _coverage(shared, enabled=False)
    cov_on, rmse_on, sig_on, nav = _coverage(shared, enabled=True)
    assert cov_off < 0.6  # the defect this answers
    assert cov_on >= 0.95
    assert rmse_on == pytest.approx(rmse_off, rel=1e-9)  # the estimate itself is the same
    assert 0.7 <= sig_on <= 1.3  # about the shared 1 m, not the receiver's claim inflated
    ev = [e for e in nav.events if e["kind"] == "gnss_noise_calibrated"]
    assert ev and ev[-1]["gnss_white_fraction"] <= 0.2  # true: 0.04 / 1.04


def test_white_gnss_keeps_its_tight_covariance():
    """An honest white receiver (0.5 m, above the 0.3 m floor, which would make its claim pessimistic): the
    fraction comes out white, the covariance stays the graph's."""
    cov_on, _, sig_on, nav = _coverage(None, enabled=True, white_m=0.5)
    _, _, sig_off, _ = _coverage(None, enabled=False, white_m=0.5)
    assert nav.noise_fit["gnss_white_fraction"] >= 0.7
    assert cov_on >= 0.95
    assert sig_on <= 1.15 * sig_off
