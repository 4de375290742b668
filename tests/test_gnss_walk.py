"""The receiver's shared error measured against its own velocity (navfuse.gnss.walk): a Gauss-Markov error of
known variance back within sampling error, white noise read as none, stretches that a held-out fix breaks,
and the Navigator publishing it where the receiver's claim leaves it out."""
import dataclasses
import math

import numpy as np
import pytest
from scenario import FRAME, circle_records

from navfuse.fusion.config import NavigatorConfig
from navfuse.fusion.gnss_error import InheritedGnssError
from navfuse.fusion.navigator import Navigator
from navfuse.gnss.walk import SharedWalk, lag_statistics, mean_square_variance
from navfuse.sim.receiver import circle_receiver, white_receiver
from navfuse.types import GnssFix


def walked(t, p, v, trusted=None, tau_s=60.0, window_s=240.0):
    # A reading is its window's whenever it is taken: with every fix trusted, one at the last fix is the same as
    # one at each (and the Gauss-Markov test's 12 draws take 1 s, not 25); a fix held out leaves the count short,
    # so then at each.
    w = SharedWalk(window_s, 2.0, 8.0, tau_s, every=1 if trusted is not None else len(t))
    for k in range(len(t)):
        w.add(t[k], p[k], v[k], True if trusted is None else trusted[k])
    return w


def test_a_gauss_markov_error_is_read_at_its_variance():
    """Over 12 draws of 240 s at 5 Hz, sigma_b 2 m (tau 60 s, the model's): the median reading within 25 % of
    2 m, every one within a factor 2 (one draw holds four correlation times)."""
    sig = [math.sqrt(walked(*circle_receiver(seed=s)).variance) for s in range(12)]
    assert np.median(sig) == pytest.approx(2.0, rel=0.25)
    assert 1.0 <= min(sig) and max(sig) <= 4.0


def _read_once(t, p, v):
    walk = SharedWalk(240.0, 2.0, 8.0, 60.0, every=len(t))  # measured once, at the end
    for k in range(len(t)):
        walk.add(t[k], p[k], v[k], True)
    return walk.variance


@pytest.mark.parametrize("outliers", [False, True])
def test_white_noise_alone_reads_as_no_shared_error(outliers):
    """Positions with white error only (0.05-3 m, 200 fixed draws; Gaussian, or with 5 % of fixes four
    times as far off) and a 0.05 m/s velocity: every reading is at most the velocity's integrated error
    (module doc: about u^2 dt tau / 2 = 0.015 m^2) plus 1 % of the white variance. The two-standard-error
    bound with the overlaps counted: measured by tools/bench_walk.py, 1 of 2000 Gaussian draws above it (at
    0.8 w^2) and none of 2000 with outliers; the one-standard-error bound on windows it replaced read 20 and 11
    of 2000, up to 2.6 w^2."""
    rng = np.random.default_rng(1)
    excess = []
    for _ in range(200):
        w_m = float(rng.uniform(0.05, 3.0))
        seed = int(rng.integers(0, 10 ** 6))
        excess.append((_read_once(*white_receiver(w_m, seed, outliers)) - 0.05) / w_m ** 2)
    assert max(excess) <= 0.01


def test_a_shared_error_as_large_as_the_white_noise_is_read():
    """1 m shared beside 1 m white over 240 s (12 draws): read at 0.5-1.0 m, a lower bound (the one-standard-
    error test on non-overlapping windows, which took every window as a single value, read 0 in all 12)."""
    sig = [math.sqrt(_read_once(*circle_receiver(sigma_b=1.0, white_m=1.0, seed=s))) for s in range(12)]
    assert 0.5 <= np.median(sig) <= 1.0
    assert max(sig) <= 1.25


def test_no_velocity_or_a_track_made_of_its_velocity_shows_nothing():
    t, p, v = circle_receiver(sigma_b=0.0, white_m=0.0, vel_sigma=0.0)
    assert walked(t, p, [None] * len(t)).variance == 0.0
    # positions integrated from the velocity itself (a receiver that smooths one with the other)
    dt = np.diff(t)[:, None]
    p_int = np.vstack([p[:1], p[0] + np.cumsum(0.5 * (v[1:] + v[:-1]) * dt, axis=0)])
    assert walked(t, p_int, v).variance == pytest.approx(0.0, abs=1e-12)


def test_a_jump_while_held_out_is_not_counted():
    """A clean receiver whose fixes jump 100 m for 20 s, held out by the monitor (not trusted): the
    stretches on either side read nothing, the jump is not in any lag."""
    t, p, v = circle_receiver(sigma_b=0.0, white_m=0.3, seed=2)
    held = (t >= 100.0) & (t < 120.0)
    p = p.copy()
    p[held] += [100.0, 0.0]
    assert walked(t, p, v, trusted=~held).variance <= 0.05
    assert walked(t, p, v).variance > 100.0  # the same jump trusted is read (the check can fail)


def test_lag_statistics_pair_within_a_stretch():
    t = np.arange(10.0)
    r = np.c_[t, np.zeros(10)]  # walks 1 m a second east
    stretch = np.r_[np.zeros(5), np.ones(5)]
    lag = lag_statistics(t, r, stretch, 2.0, 0.5)
    assert lag.D == pytest.approx(4.0 / 2.0)  # m = 2 m east, 0 north: mean over the two axes of m^2
    assert (lag.pairs, lag.steps) == (6, 2.0)  # 3 pairs in each stretch, two fix steps apart
    assert lag.windows == pytest.approx(2.0 * 6 * 1.0 / 2.0)
    assert lag_statistics(t, r, stretch, 0.0, 0.5).D == pytest.approx(0.5)


@pytest.mark.parametrize("shared", [False, True])
def test_the_mean_squares_variance_is_that_of_its_sampling(shared):
    """``var D(L)`` (module doc) against its spread over 600 draws of 600 fixes at a lag of 5 steps: white
    noise alone (overlapping pairs share an end), and a random walk alone (overlapping pairs share
    increments). Within 15 %: the 600 draws' own sampling error is 6 %."""
    rng = np.random.default_rng(3)
    t = np.arange(600.0)
    D, var = [], []
    for _ in range(600):
        x = rng.normal(0.0, 1.0, (600, 2))
        r = np.cumsum(x, axis=0) if shared else x
        lag = lag_statistics(t, r, np.zeros(600), 5.0, 0.5)
        D.append(lag.D)
        var.append(mean_square_variance(lag._replace(D=5.0 if shared else 2.0), 0.0 if shared else 2.0))
    assert np.var(D) == pytest.approx(np.mean(var), rel=0.15)


def test_the_walk_is_carried_beside_the_claims_share_and_published_as_the_larger():
    cfg = NavigatorConfig().gnss_error
    inh = InheritedGnssError(cfg, 10.0, 60.0)
    inh.walk.variance = 4.0  # as measured
    inh.gnss_fused(1.0, 0.5)  # the split unmeasured: the claim all shared, C = 0.25
    assert (inh.C, inh.W, inh.published) == pytest.approx((0.25, 4.0, 4.0))
    assert inh.test is None or inh.test.C == pytest.approx(0.25)  # the monitor keeps the claim's
    inh.fix_fused(2.0, 1.0, 1.0)  # a camera fix as good as the graph: each carried part quartered
    assert (inh.C, inh.W, inh.at(2.0), inh.at(1.5)) == pytest.approx((0.0625, 1.0, 1.0, 4.0))


def _run(claim_shared: bool, walk: bool):
    """A 150 s circle whose fixes share 1.5 m of Gauss-Markov error (tau 60 s) beside 0.2 m white; the
    receiver claims the white part only unless ``claim_shared``: 3-sigma coverage and median sigma."""
    recs, sc = circle_records(duration_s=150.0, imu_hz=100, gnss_sigma_m=0.2, gnss_shared=(1.5, 60.0), seed=5)
    if not claim_shared:
        recs = [dataclasses.replace(r, h_acc_m=0.2, v_acc_m=0.3) if isinstance(r, GnssFix) else r for r in recs]
    cfg = NavigatorConfig()
    cfg.gnss_error.walk = walk
    nav = Navigator(cfg, frame=FRAME)
    inside, sig = [], []
    for r in recs:
        for sol in nav.step(r):
            if sol.t >= 60.0 and int(round(sol.t * 100)) % 10 == 3:
                e = (sol.p_enu - np.asarray(sc.pose(sol.t).translation()))[:2]
                P = sol.covariance[3:5, 3:5]
                inside.append(float(e @ np.linalg.solve(P, e)) <= 11.83)
                sig.append(math.sqrt(0.5 * np.trace(P)))
    nav.finish()
    return float(np.mean(inside)), float(np.median(sig)), nav


def test_a_claim_short_of_the_shared_error_is_covered_by_the_walk():
    """The receiver claims 0.2 m while its fixes share 1.5 m: with the claim's share alone the published
    covariance misses the error the estimate carries; with the walk it covers it, at about the shared 1.5 m."""
    cov_off, sig_off, _ = _run(claim_shared=False, walk=False)
    cov_on, sig_on, nav = _run(claim_shared=False, walk=True)
    assert cov_off < 0.5  # the defect this answers
    assert cov_on >= 0.9
    assert 0.9 <= sig_on <= 2.5
    ev = [e for e in nav.events if e["kind"] == "gnss_shared_error_measured"]
    assert ev and 0.9 <= ev[-1]["gnss_walk_sigma_m"] <= 2.5


def test_time_that_goes_back_starts_afresh():
    """A replay whose clock jumps back 100 s: the samples before the jump are dropped (the lags need increasing
    times), and a clean receiver still reads nothing after it."""
    t, p, v = circle_receiver(sigma_b=0.0, white_m=0.3, seed=4)
    half = len(t) // 2
    t2 = np.r_[t[:half], t[half:] - 100.0]
    w = walked(t2, p, v)
    assert len(w._samples) == len(t) - half
    assert w.variance <= 0.05
