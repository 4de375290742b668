"""Camera against GNSS: which stream may speak (gnss.crosscheck), and the camera faults that test it (register.faults)."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from navfuse.gnss.attacks import apply_attacks, parse_spec
from navfuse.gnss.crosscheck import CameraTrust, extrapolated
from navfuse.register.base import FixResult, GateConfig
from navfuse.register.faults import CameraFaults
from navfuse.types import GnssFix, PoseFix

R_FIX = np.eye(3) * 1.0
P_PRED = np.eye(3) * 0.5 ** 2


def feed(trust: CameraTrust, times, offsets, trusted=True, seed=0):
    """Fixes at ``times`` landing ``offsets`` (2-D, m) off a prediction at the origin, with 1 m noise."""
    rng = np.random.default_rng(seed)
    out = []
    for t, o in zip(times, offsets):
        p_fix = np.r_[np.asarray(o, float) + rng.normal(0, 1.0, 2), 0.0]
        out.append(trust.judge(t, "ortho", p_fix, R_FIX, np.zeros(3), P_PRED, trusted, trusted))
    return out


def test_an_honest_stream_is_vouched_and_a_step_unvouches_it_until_it_agrees_again():
    trust = CameraTrust()
    v = feed(trust, range(5), [(0, 0)] * 5)
    assert [x.vouched for x in v] == [False, False, True, True, True]
    v = feed(trust, range(5, 15), [(30, 0)] * 10, seed=1)  # a wrong map: every fix 30 m east
    assert v[0].jump and not any(x.vouched for x in v)
    assert not any(x.jump for x in v[1:])  # it moves with the IMU: one jump, at the onset
    v = feed(trust, range(15, 20), [(0, 0)] * 5, seed=2)
    assert v[0].jump and v[-1].vouched
    kinds = [k for _, k, _ in trust.events]
    assert kinds == ["camera_vouched", "camera_unvouched", "camera_vouched"]


def test_a_carry_off_pulling_the_prediction_does_not_unvouch_the_camera():
    """A 2 m/s ramp drags the GNSS-held prediction: the offset grows linearly, the extrapolation follows it."""
    trust = CameraTrust()
    feed(trust, range(5), [(0, 0)] * 5)
    times = np.arange(5, 65, 2.0)
    v = feed(trust, times, [(-2.0 * (t - 5), 0) for t in times], seed=3)
    assert not any(x.jump for x in v) and all(x.vouched for x in v)


def test_a_gap_or_an_untrusted_gnss_forgets_and_a_burst_is_refused():
    trust = CameraTrust()
    feed(trust, range(5), [(0, 0)] * 5)
    assert not feed(trust, [40.0], [(0, 0)])[0].vouched  # 35 s without a fix: a fault may have begun unseen
    v = feed(trust, range(41, 44), [(0, 0)] * 3)
    assert v[-1].vouched
    rng = np.random.default_rng(4)
    burst = [25 * np.array([np.cos(a), np.sin(a)]) for a in rng.uniform(0, 2 * np.pi, 6)]
    v = feed(trust, range(44, 50), burst)
    assert sum(x.jump for x in v) >= 5 and not v[-1].vouched
    v = feed(trust, range(50, 56), [(80, 0)] * 6, trusted=False)  # the prediction rests on dead reckoning
    assert not any(x.jump for x in v) and v[0].nis_continuity is None


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-50, 50), min_size=4, max_size=4), st.floats(0.5, 5), st.floats(0.1, 10))
def test_extrapolation_is_exact_for_a_linear_offset(ab, dt0, dt1):
    a, b = np.array(ab[:2]), np.array(ab[2:])
    ts = [0.0, dt0]
    offs = [a + b * t for t in ts]
    o_hat, C = extrapolated(ts, offs, [np.eye(2), np.eye(2)], dt0 + dt1)
    np.testing.assert_allclose(o_hat, a + b * (dt0 + dt1), atol=1e-9)
    r = dt1 / dt0
    np.testing.assert_allclose(C, ((1 + r) ** 2 + r ** 2) * np.eye(2))


def test_camera_faults_move_the_registration_before_the_gate():
    specs = ("camstep:start=10,dur=5,east=30", "step:start=0,dur=99,north=5", "camburst:start=20,dur=5,max=40,seed=3")
    faults = CameraFaults([parse_spec(s) for s in specs])
    faults.t0 = 100.0
    assert [a.kind for a in faults.attacks] == ["camstep", "camburst"]
    fix = PoseFix(111.0, np.array([1.0, 2.0, 3.0]), np.eye(3), "ortho", {})
    res = faults.apply(FixResult(111.0, fix, "accepted", {}), np.array([1.0, 2.0, 3.0]), np.eye(3), True, GateConfig())
    assert res.fix is None and res.candidate is not None and "disagrees with the prior" in res.reason
    np.testing.assert_allclose(res.candidate.T_enu_body, [31.0, 2.0, 3.0])
    assert res.quality["fault_enu"] == [30.0, 0.0, 0.0]
    outside = FixResult(130.0, fix, "accepted", {})
    assert faults.apply(outside, fix.T_enu_body, np.eye(3), True, GateConfig()) is outside
    d = [np.linalg.norm(faults.offset_enu(120.0 + 0.1 * k)) for k in range(40)]
    assert min(d) >= 10.0 - 1e-9 and max(d) <= 40.0
    again = CameraFaults([parse_spec(s) for s in specs])
    again.t0 = 100.0
    assert [np.linalg.norm(again.offset_enu(120.0 + 0.1 * k)) for k in range(40)] == d  # deterministic


def test_camera_faults_leave_the_gnss_stream_alone():
    fixes = [GnssFix(float(t), 60.0, 22.0, 30.0, None, 1.0, 1.5, 3, 10) for t in range(5)]
    out = list(apply_attacks(iter(fixes), [parse_spec("camstep:start=0,dur=10,east=30")]))
    assert [(f.lat_deg, f.lon_deg) for f in out] == [(60.0, 22.0)] * 5


def test_an_overconfident_stream_is_scaled_to_the_spread_it_shows_and_an_honest_one_is_not():
    rng = np.random.default_rng(7)
    for claimed, expect in ((0.3, (4.0, 40.0)), (1.0, (1.0, 1.6))):
        trust = CameraTrust()
        for t in range(80):  # fixes scatter 1 m (per axis) about a prediction good to 0.5 m
            p_fix = np.r_[rng.normal(0, 1.0, 2), 0.0]
            trust.judge(float(t), "ortho", p_fix, np.eye(3) * claimed ** 2, np.zeros(3), P_PRED, True, True)
        k = trust.scale("ortho")
        assert expect[0] <= k <= expect[1], (claimed, k)
        # what the scale is for: 90 % of the (scaled) NIS under chi-square's 90 % quantile (4.61)
        o = rng.normal(0, 1.0, (2000, 2))
        S = k * claimed ** 2 + 0.25
        assert np.mean((o ** 2).sum(axis=1) / S <= 4.61) >= 0.85


def test_a_step_during_a_gap_is_seen_across_it():
    """Fixes every 0.5 s for 6 s, then none for 6.5 s (registrations refused), then a wrong map 30 m east: the
    extrapolation bridges the gap from a baseline as long as it (a 0.5 s one would multiply the noise by 13 and
    pass the step), and the step is a jump."""
    trust = CameraTrust()
    times = np.arange(0.0, 6.0, 0.5)
    assert feed(trust, times, [(0, 0)] * len(times))[-1].vouched
    v = feed(trust, [12.0], [(30, 0)], seed=5)[0]
    assert v.jump and not v.vouched, v


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(0.1, 3.0), min_size=2, max_size=7), st.floats(0.1, 20.0))
def test_the_extrapolation_baseline_covers_the_gap_where_the_history_allows(steps, gap):
    ts = list(np.cumsum(steps))
    offs, covs = [np.zeros(2)] * len(ts), [np.eye(2)] * len(ts)
    _, C = extrapolated(ts, offs, covs, ts[-1] + gap)
    r_best = gap / (ts[-1] - ts[0]) if ts[-1] - ts[0] < gap else 1.0
    assert C[0, 0] <= (1 + r_best) ** 2 + r_best ** 2 + 1e-9
