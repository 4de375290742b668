"""The receiver's accuracy scale (navfuse.gnss.accuracy): an honest claim is left alone, a claim short by a
factor is found to be, the estimate's own error cancels out of a step, and a step across something else is no
step; on a real log, a receiver twice as noisy as it claims is neither convicted nor followed blindly."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from navfuse.gnss.accuracy import ReceiverAccuracy, delivered_accuracy
from navfuse.gnss.attacks import SpecError, apply_attacks, parse_spec

LOGS = Path(__file__).resolve().parents[2] / "shared" / "data" / "logs"


def _walk(acc: ReceiverAccuracy, times: float, n: int = 300, s: float = 0.5, seed: int = 0, offset=None,
          pe: float = 0.0) -> float:
    """A receiver of claimed sigma ``s`` and white error ``times * s`` on a vehicle at 3 m/s east, 5 Hz; the
    estimate carried by the IMU from wherever it was (``offset(k)``: its own error after fix k), exactly or,
    with ``pe``, with an error of that variance per axis over each interval (and a prediction that says so)."""
    rng = np.random.default_rng(seed)
    v, dt = np.array([3.0, 0.0]), 0.2
    P = np.eye(2) * 0.01
    for k in range(n):
        t = k * dt
        truth = v * t
        fix = truth + rng.normal(0.0, times * s, 2)
        e_prev = np.zeros(2) if offset is None else offset(k - 1)
        pred = truth + e_prev + rng.normal(0.0, np.sqrt(pe), 2)  # the truth, the error carried from k-1, the IMU's
        acc.observe(t, fix, s, pred, P + pe * np.eye(2))
        acc.settle(t, fix, s, truth + (np.zeros(2) if offset is None else offset(k)), P, trusted=True)
    return acc.sigma_m(s) / s


def _delivered_ratio(event: dict) -> float:
    """The delivered sigma over the claim at a ``gnss_accuracy_scaled`` event."""
    return event["gnss_delivered_sigma_m"] / event["gnss_claimed_sigma_m"]


def test_an_honest_claim_is_left_alone_and_a_short_one_is_found():
    assert _walk(ReceiverAccuracy(), 1.0) == 1.0
    assert _walk(ReceiverAccuracy(), 0.5) == 1.0  # pessimistic: what of it is white is gnss.split's to say
    assert 1.8 <= _walk(ReceiverAccuracy(), 2.0) <= 2.1
    assert 2.6 <= _walk(ReceiverAccuracy(), 3.0) <= 3.1


def test_a_prediction_far_less_certain_than_the_claim_neither_hides_a_short_claim_nor_invents_one():
    """KITTI's case: a 5 cm claim, a prediction over one interval of about 0.3 m (variance 32 times the claim's
    sum over a pair). A receiver 12 times worse than its claim read as 3 when the propagation's variance was
    divided into the steps; taken out of them (the moment estimate), it reads 10-12.5 (the lower bound over
    400 values costs a little), and an honest receiver stays at 1."""
    s, pe = 0.05, 32 * 2 * 0.05 ** 2
    assert 10.0 <= _walk(ReceiverAccuracy(), 12.0, 200, s=s, pe=pe) <= 12.5
    assert _walk(ReceiverAccuracy(), 1.0, 200, s=s, pe=pe) == 1.0


def test_a_claim_that_shrinks_while_the_error_does_not_is_told_from_a_claim_short_by_a_factor():
    """A receiver's ``h_acc`` falling from 1.2 m to 0.3 m over its first 10 s (px4_sitl_events.ulg's does) while
    its error stays 0.6 m white: the ratio of the sums, the early large claims in it, reads an honest claim, and
    the monitor confirmed a spoof on the honest GNSS. The weighted fit finds the floor (0.6 m within 15 %, the
    scale about 1), so the delivered sigma at the 0.3 m claim is the error's. A steady claim short by 2 is all
    scale (the ratio of the sums), and one that changes with an error twice it is found twice short at either end."""
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 20.0, 0.1)
    s = np.maximum(0.3, 1.2 - 0.09 * t)
    s2 = np.repeat(s[1:] ** 2 + s[:-1] ** 2, 2)
    d2 = rng.normal(0.0, 0.6 * np.sqrt(2.0), s2.size) ** 2
    zeros = np.zeros(s2.size)
    assert np.sum(d2) / np.sum(s2) < 1.05  # the pooled ratio: the claim looks honest
    q2, f2 = delivered_accuracy(d2, s2, zeros)
    assert 0.51 <= np.sqrt(f2) <= 0.69 and q2 <= 1.3
    assert 0.85 * 0.6 <= np.sqrt(q2 * 0.3 ** 2 + f2) <= 1.15 * 0.6
    steady = np.full(s2.size, 2 * 0.3 ** 2)
    q2, f2 = delivered_accuracy(d2, steady, zeros)
    assert q2 == pytest.approx(np.sum(d2) * (1 - np.sqrt(2 / d2.size)) / np.sum(steady), rel=0.05) and f2 < 0.01
    prop = rng.normal(0.0, 2.0, s2.size) ** 2 * s2  # an error twice a changing claim
    q2, f2 = delivered_accuracy(prop, s2, zeros)
    for claim in (0.3, 1.2):
        assert 0.85 * 2 * claim <= np.sqrt(q2 * claim ** 2 + f2) <= 1.1 * 2 * claim


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 10_000), st.floats(-50.0, 50.0), st.floats(-50.0, 50.0))
def test_the_estimates_own_error_cancels_out_of_a_step(seed, ex, ny):
    """Whatever error the estimate carries from one fix to the next (it cancels between the two ends of a
    step), the scale is the one an exact estimate gives."""
    drift = lambda k: np.array([ex, ny]) * np.sin(0.1 * k)  # noqa: E731
    assert _walk(ReceiverAccuracy(), 2.0, 120, seed=seed, offset=drift) == pytest.approx(
        _walk(ReceiverAccuracy(), 2.0, 120, seed=seed))


def test_no_step_across_an_untrusted_fix_a_camera_fix_or_a_gap_and_one_glitch_counts_once():
    """No step from a fix the monitor did not trust, but in the settling after a start while the claim is
    unchecked (the claim, unchecked, must not hold out the receiver it has the monitor reject); never one across a
    camera fix or a gap."""
    acc = ReceiverAccuracy(min_values=2)
    P = np.eye(2) * 0.01
    acc.settle(0.0, np.zeros(2), 1.0, np.zeros(2), P, trusted=False)
    acc.observe(0.1, np.array([3.0, 0.0]), 1.0, np.zeros(2), P)  # unchecked, but not settling: it does not count
    assert acc.figures["gnss_accuracy_pairs"] == 0
    acc.settle(0.1, np.zeros(2), 1.0, np.zeros(2), P, trusted=False, settling=True)
    acc.observe(0.2, np.array([3.0, 0.0]), 1.0, np.zeros(2), P)  # settling and unchecked: it counts
    assert acc.figures["gnss_accuracy_pairs"] == 1 and acc.checked
    scale = acc.scale
    acc.settle(0.2, np.array([3.0, 0.0]), 1.0, np.zeros(2), P, trusted=False, settling=True)
    acc.observe(0.4, np.array([10.0, 0.0]), 1.0, np.zeros(2), P)  # checked: it does not
    acc.settle(0.4, np.array([10.0, 0.0]), 1.0, np.zeros(2), P, trusted=True)
    acc.interrupt()
    acc.observe(0.6, np.array([15.0, 0.0]), 1.0, np.zeros(2), P)
    acc.settle(0.6, np.array([15.0, 0.0]), 1.0, np.zeros(2), P, trusted=True)
    acc.observe(3.2, np.array([20.0, 0.0]), 1.0, np.zeros(2), P)  # 2.6 s later: beyond max_gap_s
    assert acc.figures["gnss_accuracy_pairs"] == 1 and acc.scale == scale
    gap = ReceiverAccuracy(min_values=2)
    gap.settle(0.0, np.zeros(2), 1.0, np.zeros(2), P, trusted=True)
    gap.interrupt()
    gap.observe(0.2, np.array([5.0, 0.0]), 1.0, np.zeros(2), P)
    assert gap.figures["gnss_accuracy_pairs"] == 0 and gap.scale == 1.0 and not gap.checked
    sparse = ReceiverAccuracy()
    for k in range(1, 6):  # a receiver at 0.1 Hz: its claim cannot be checked, and is taken as it is
        sparse.settle(10.0 * (k - 1), np.zeros(2), 1.0, np.zeros(2), P, trusted=True)
        assert not sparse.checked
        sparse.observe(10.0 * k, np.array([k, 0.0]), 1.0, np.zeros(2), P)
    assert sparse.checked and sparse.scale == 1.0
    r = np.random.default_rng(1).chisquare(1, 400)
    glitched = np.r_[r[:-1], 1e9]
    ones, zeros = np.ones(400), np.zeros(400)
    q2_glitched, f2_glitched = delivered_accuracy(glitched, ones, zeros)
    q2, f2 = delivered_accuracy(r, ones, zeros)
    assert (q2_glitched + 2 * f2_glitched) - (q2 + 2 * f2) < 11.0 / 400 * 1.1 * np.median(r) / 0.4549 + 1e-9


def test_the_overclaim_scenario_adds_what_the_claim_leaves_out():
    """``overclaim:...,times=2``: white noise of sqrt(3) x h_acc added, the quality reported as it was."""
    from navfuse.types import GnssFix

    a = parse_spec("overclaim:start=0,dur=10000,times=2")
    assert a.quality == "keep"
    with pytest.raises(SpecError, match="times must be >= 1"):
        parse_spec("overclaim:start=0,dur=100,times=0.5")
    fixes = [GnssFix(float(t), 47.0, 8.0, 400.0, None, 0.4, 0.8, 3, 10) for t in range(2000)]
    out = list(apply_attacks(fixes, [a], 0.0))
    from navfuse.geo import LocalFrame

    f = LocalFrame(47.0, 8.0, 400.0)
    d = np.array([f.lla_to_enu(g.lat_deg, g.lon_deg, g.alt_m)[:2] for g in out])
    assert np.std(d, axis=0) == pytest.approx([np.sqrt(3) * 0.4] * 2, rel=0.06)
    assert all(g.h_acc_m == 0.4 for g in out)


def test_the_wander_scenario_is_a_gauss_markov_error_of_its_sigma_and_time_constant():
    """``wander:...,sigma=2,tau=30,white=0.6``: per axis a stationary 2 m error whose correlation one tau apart
    is exp(-1), plus 0.6 m white; the quality reported as it was. A bad tau is named."""
    from navfuse.geo import LocalFrame
    from navfuse.types import GnssFix

    a = parse_spec("wander:start=0,dur=100000,sigma=2,tau=30,white=0.6")
    assert a.quality == "keep"
    with pytest.raises(SpecError, match="tau must be > 0"):
        parse_spec("wander:start=0,dur=100,sigma=2,tau=0")
    fixes = [GnssFix(float(t), 47.0, 8.0, 400.0, None, 0.4, 0.8, 3, 10) for t in range(20000)]
    f = LocalFrame(47.0, 8.0, 400.0)
    d = np.array([f.lla_to_enu(g.lat_deg, g.lon_deg, g.alt_m)[:2] for g in apply_attacks(fixes, [a], 0.0)])
    assert np.std(d, axis=0) == pytest.approx([np.hypot(2.0, 0.6)] * 2, rel=0.1)
    lag = 30
    corr = np.mean(d[lag:] * d[:-lag], axis=0) / np.var(d, axis=0)
    assert corr == pytest.approx([np.exp(-1.0) * 4.0 / (4.0 + 0.36)] * 2, abs=0.08)


def test_a_receiver_that_wanders_metres_beyond_a_5_cm_claim_is_not_convicted_on_kitti():
    """KITTI (no claim: the 5 cm default) with 2 m of slow error (tau 30 s) and 0.6 m white: with the
    propagation's variance divided into the steps the scale read 4, the monitor confirmed a spoof 20 times and
    the RMSE was 32.7 m against 3.5 m with the monitor off. Now: the delivered sigma 10-20 x the claim within the
    first 10 s, no spoof
    confirmed, <= 0.5 % rejected, the RMSE within 1.1 x the monitor-off one."""
    from navfuse.bench.integrity import kitti_case
    from navfuse.bench.spoof import HeldRecords, clean_run

    case = kitti_case()
    t0 = case.ds.stream_start()
    wandering = list(apply_attacks(case.ds.stream(), [parse_spec("wander:start=0,dur=100000,sigma=2,tau=30,white=0.6")], t0))
    fig = clean_run(HeldRecords(wandering, case.ds.frame), case.make_nav, case.truth)
    assert not any(e["kind"] == "spoof_confirmed" for e in fig["clean_events"])
    assert fig["false_rejection_rate"] <= 0.005
    assert fig["clean_online_rmse_m"] <= 1.1 * fig["clean_online_rmse_no_monitor_m"]
    scaled = [e for e in fig["clean_events"] if e["kind"] == "gnss_accuracy_scaled"]
    assert scaled and scaled[0]["t"] - fig["first_scored_t"] <= 10.0 and 10.0 <= _delivered_ratio(scaled[-1]) <= 20.0


@pytest.mark.skipif(not (LOGS / "arducopter_sitl_autotest.tlog").exists(), reason="../shared/data/logs is not here")
def test_a_receiver_twice_as_noisy_as_it_claims_is_not_convicted_on_the_sitl_tlog():
    """The SITL tlog (a 0.3 m claim) with white noise making its error twice its claim: without the scale the
    monitor confirmed a spoof 27 times and the RMSE against the recorded fixes was 35 m (0.37 m with the
    monitor off). With it: the delivered sigma found 1.5-2.3 x the claim, no spoof confirmed, <= 0.5 % rejected, and the RMSE
    within 1.1 x the monitor-off one."""
    from navfuse.bench.integrity import log_case
    from navfuse.bench.spoof import HeldRecords, clean_run

    case = log_case(LOGS / "arducopter_sitl_autotest.tlog")
    noisy = list(apply_attacks(case.ds.stream(), [parse_spec("overclaim:start=0,dur=100000,times=2")],
                               case.ds.stream_start()))
    fig = clean_run(HeldRecords(noisy, case.ds.frame), case.make_nav, case.truth)
    assert not any(e["kind"] == "spoof_confirmed" for e in fig["clean_events"])
    assert fig["false_rejection_rate"] <= 0.005
    assert fig["clean_online_rmse_m"] <= 1.1 * fig["clean_online_rmse_no_monitor_m"]
    scaled = [e for e in fig["clean_events"] if e["kind"] == "gnss_accuracy_scaled"]
    assert scaled and 1.5 <= _delivered_ratio(scaled[-1]) <= 2.3
