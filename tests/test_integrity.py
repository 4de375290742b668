"""The integrity monitor's tests and state machine, on innovations made for the purpose."""
import numpy as np
import pytest

from navfuse.gnss.integrity import InnovationStats, IntegrityConfig, IntegrityMonitor
from navfuse.gnss.motion import track_at
from navfuse.types import GnssState

P = np.eye(2) * 0.25  # prediction covariance: 0.5 m sigma
SIG = 0.5


def _feed(mon, nus, t0=0.0, dt=1.0):
    return [mon.check(t0 + i * dt, nu, P, SIG) for i, nu in enumerate(nus)]


def test_clean_innovations_pass():
    rng = np.random.default_rng(0)
    mon = IntegrityMonitor()
    S = P + np.eye(2) * SIG**2
    nus = rng.multivariate_normal([0, 0], S, 2000)
    out = _feed(mon, nus)
    assert sum(not d.use for d in out) <= 2  # alpha 1e-4 per fix, and the CUSUM's drift
    assert mon.state == "trusted" and not [e for e in mon.events if e["kind"] == "spoof_confirmed"]
    assert abs(np.mean([d.nis for d in out]) - 2.0) < 0.2  # chi-square(2) mean


def test_step_is_rejected_at_once_and_confirmed():
    mon = IntegrityMonitor()
    out = _feed(mon, [np.zeros(2)] * 5 + [np.array([50.0, 0.0])] * 5)
    assert [d.use for d in out] == [True] * 5 + [False] * 5
    kinds = [(e["kind"], e["t"]) for e in mon.events]
    assert kinds[0] == ("spoof_suspected", 5.0) and ("spoof_confirmed", 7.0) in kinds


def test_slow_drift_is_caught_by_the_cusum():
    """An offset growing 0.25 m a fix: below the gate for a long while, caught by the CUSUM first."""
    mon = IntegrityMonitor()
    nus = [np.array([0.25 * i, 0.0]) for i in range(40)]
    out = _feed(mon, nus)
    first = next(i for i, d in enumerate(out) if not d.use)
    gate_alone = next(i for i, nu in enumerate(nus) if nu @ np.linalg.solve(P + np.eye(2) * SIG**2, nu) > mon.gate)
    assert first < gate_alone and "CUSUM" in out[first].reason


def test_the_cusums_evidence_is_per_second_not_per_fix():
    """A receiver's error is shared by fixes close in time, so ten fixes in a second are not ten seconds of
    evidence: the same misfit (NIS 6 a fix, under the gate) fed at 10 Hz reaches the CUSUM's threshold at the
    same time as at 1 Hz (the 1 Hz clock is unchanged), where counted per fix it had taken a tenth of it."""
    nu = np.array([np.sqrt(6.0 * (0.25 + SIG ** 2)), 0.0])

    def t_alarm(dt, step_s):
        mon = IntegrityMonitor(IntegrityConfig(cusum_step_s=step_s))
        out = _feed(mon, [nu] * int(60 / dt), dt=dt)
        return next(i for i, d in enumerate(out) if not d.use) * dt

    assert t_alarm(1.0, 1.0) == t_alarm(1.0, 0.0) == pytest.approx(20.0)  # (6 - 2 - 2) a second: 40 at 20 s
    assert t_alarm(0.1, 1.0) == pytest.approx(20.0, abs=1.0)  # the first fix, with none before it, counts whole
    assert t_alarm(0.1, 0.0) == pytest.approx(2.0, abs=0.15)


def test_readmission_through_probation():
    cfg = IntegrityConfig(probation_n=3, trust_n=4)
    mon = IntegrityMonitor(cfg)
    out = _feed(mon, [np.array([40.0, 0])] * 4 + [np.zeros(2)] * 8)
    states = [d.state for d in out]
    assert states[3] == "rejected" and "probation" in states and states[-1] == "trusted"
    prob = [d for d in out if d.state == "probation" and d.use]
    assert prob and all(d.sigma_scale == cfg.probation_inflation for d in prob)
    assert [e["kind"] for e in mon.events][-1] == "gnss_readmitted"


def test_gap_is_reported():
    mon = IntegrityMonitor()
    mon.check(0.0, np.zeros(2), P, SIG)
    mon.check(10.0, np.zeros(2), P, SIG)
    assert mon.events[0]["kind"] == "gnss_lost"


def test_gap_is_reported_when_it_happens_not_at_the_next_fix():
    """tick() at IMU rate: gnss_lost once the gap passes lost_s (3 s), once per gap; the next gap again."""
    mon = IntegrityMonitor()
    mon.check(0.0, np.zeros(2), P, SIG)
    for k in range(1, 1001):  # 10 s of IMU at 100 Hz, no fix
        mon.tick(k * 0.01)
    assert [e["kind"] for e in mon.events] == ["gnss_lost"] and abs(mon.events[0]["t"] - 3.01) < 1e-9
    mon.check(10.0, np.zeros(2), P, SIG)
    assert len(mon.events) == 1  # not reported again at the fix that ends it
    for k in range(1, 500):
        mon.tick(10.0 + k * 0.01)
    assert [e["kind"] for e in mon.events] == ["gnss_lost", "gnss_lost"]


def test_navigator_with_the_monitor_does_not_follow_a_step():
    """The policy end to end on an exact scenario: a 30 m step is kept out; without the monitor it is followed."""
    from scenario import FRAME, circle_records

    from navfuse.fusion.config import NavigatorConfig
    from navfuse.fusion.navigator import Navigator
    from navfuse.gnss.attacks import apply_attacks, parse_spec

    recs, sc = circle_records(duration_s=60.0)

    def max_err(integrity):
        nav = Navigator(NavigatorConfig(integrity=integrity), frame=FRAME)
        worst = 0.0
        for r in apply_attacks(recs, [parse_spec("step:start=30,dur=10,north=30")], t0=0.0):
            for sol in nav.step(r):
                if 30.0 <= sol.t < 40.0:
                    worst = max(worst, float(np.hypot(*(sol.p_enu - np.asarray(sc.pose(sol.t).translation()))[:2])))
        return worst, nav

    guarded, nav = max_err(True)
    naive, _ = max_err(False)
    assert guarded < 2.0 and naive > 10.0, (guarded, naive)
    kinds = [e["kind"] for e in nav.events]
    assert "spoof_confirmed" in kinds and "gnss_readmitted" in kinds
    assert nav.counters["gnss_rejected"] >= 45  # the window's 50 fixes, less none fused


def test_ekf_gate_resets_to_a_step_after_its_timeout():
    """The EKF3-style baseline: a 30 m step is gated out, then adopted after reset_after_s (10 s) of rejections."""
    from scenario import FRAME, circle_records

    from navfuse.fusion.config import NavigatorConfig
    from navfuse.fusion.ekf import Ekf
    from navfuse.gnss.attacks import apply_attacks, parse_spec

    recs, sc = circle_records(duration_s=60.0)
    ekf = Ekf(NavigatorConfig(), frame=FRAME, gate_nis=18.4, reset_after_s=10.0)
    err = {}
    for r in apply_attacks(recs, [parse_spec("step:start=30,dur=25,north=30")], t0=0.0):
        for sol in ekf.step(r):
            err[round(sol.t, 3)] = float(np.hypot(*(sol.p_enu - np.asarray(sc.pose(sol.t).translation()))[:2]))
    resets = [e for e in ekf.events if e["kind"] == "gnss_reset"]
    assert resets and 39.9 <= resets[0]["t"] <= 41.0, resets  # first rejected fix at 30.0 s, plus 10 s
    before = max(v for t, v in err.items() if 30.0 <= t < 39.9)
    after = np.median([v for t, v in err.items() if 42.0 <= t < 55.0])
    assert before < 3.0 and abs(after - 30.0) < 3.0, (before, after)  # kept out, then followed


def test_recovery_between_keyframes_keeps_the_motion_since_the_last_one():
    """A restart called between keyframes starts from the state at that time, not the keyframe's (15 m/s: no jump)."""
    from scenario import FRAME, circle_records

    from navfuse.fusion.config import NavigatorConfig
    from navfuse.fusion.navigator import Navigator
    from navfuse.types import GnssFix

    recs, sc = circle_records(duration_s=30.0, gnss_hz=1)
    nav = Navigator(NavigatorConfig(), frame=FRAME)
    t_reset = None
    for r in recs:
        nav.step(r)
        if t_reset is None and not isinstance(r, GnssFix) and r.t > 20.5:
            before = nav.predict(r.t)
            assert r.t - nav._graph.kf.t > 0.4  # half a keyframe interval travelled: 7 m
            nav.soften(r.t, "test")
            after = nav.predict(r.t)
            t_reset = r.t
            assert np.linalg.norm(after.p_enu - before.p_enu) < 1e-6
            assert np.linalg.norm(after.v_enu - before.v_enu) < 1e-6
    assert t_reset is not None
    sol = nav.predict(recs[-1].t)
    assert np.hypot(*(sol.p_enu - np.asarray(sc.pose(sol.t).translation()))[:2]) < 1.5


def test_a_lone_borderline_fix_is_down_weighted_not_dropped():
    """gate < NIS <= 2 gate, while trusted: fused with its sigma scaled to bring its NIS to the gate."""
    mon = IntegrityMonitor()
    S = P + np.eye(2) * SIG**2  # 0.5 m^2 per axis
    nu = np.array([np.sqrt(25.0 * 0.5), 0.0])  # NIS 25, gate 18.42
    d = _feed(mon, [np.zeros(2)] * 3 + [nu])[-1]
    assert d.use and d.state == "trusted" and abs(d.sigma_scale - np.sqrt(25.0 / mon.gate)) < 1e-9
    assert abs(float(nu @ np.linalg.solve(S * d.sigma_scale**2, nu)) - mon.gate) < 1e-6
    far = _feed(IntegrityMonitor(), [np.zeros(2)] * 3 + [nu * 1.5])[-1]  # NIS 56 > 2 gate
    assert not far.use and far.state == "suspect"


def test_just_after_the_start_a_misfit_is_the_estimates_and_is_fused_at_its_own_sigma():
    """For ``settle_fixes`` fixes after ``estimator_started`` a misfit up to jump_factor x gate is the start's
    (NIS 56 fused at the fix's own sigma, so it pulls the estimate in); beyond it a jump is still kept out;
    after them NIS 56 is kept out as before."""
    nu = np.array([np.sqrt(56.0 * 0.5), 0.0])  # NIS 56 > 2 gate
    mon = IntegrityMonitor()
    mon.estimator_started()
    d = _feed(mon, [np.zeros(2)] * 3 + [nu])[-1]
    assert d.use and d.state == "trusted" and d.sigma_scale == 1.0 and d.reason == "settling: fused"
    mon = IntegrityMonitor()
    mon.estimator_started()
    jump = _feed(mon, [np.zeros(2)] * 3 + [nu * 3.0])[-1]  # NIS 504 > 10 gate
    assert not jump.use and jump.state == "suspect"
    mon = IntegrityMonitor()
    mon.estimator_started()
    late = _feed(mon, [np.zeros(2)] * mon.cfg.settle_fixes + [nu])[-1]
    assert not late.use and late.state == "suspect"


def test_a_step_stays_rejected_while_the_dead_reckoning_covariance_grows_over_it():
    """A 50 m jump opens the episode; later the prediction's sigma grows to 15 m, so 50 m alone would pass the
    gate (NIS 11): the jump explains it better, no credit. When the GNSS jumps back, credit and re-admission."""
    mon = IntegrityMonitor()
    J = np.array([0.0, 50.0])
    for i in range(5):
        mon.check(float(i), np.zeros(2), P, SIG)
    for i in range(5, 30):  # the step; the dead reckoning's covariance grows to (15 m)^2
        grow = np.eye(2) * min(0.25 + (i - 5) ** 2, 225.0)
        d = mon.check(float(i), J + 0.3 * (i - 5) * np.array([1.0, 0.0]), grow, SIG)
        assert not d.use, i
    assert mon.state == "rejected"
    for i in range(30, 50):  # the step ends: what is left is the dead reckoning's own drift
        d = mon.check(float(i), 0.3 * 25 * np.array([1.0, 0.0]), np.eye(2) * 225.0, SIG)
    assert mon.state == "trusted" and [e["kind"] for e in mon.events][-1] == "gnss_readmitted"


def test_gyro_noise_grows_with_the_rate():
    from navfuse.fusion.imu import ImuNoise

    n = ImuNoise(gyro_noise_radps_rthz=1e-3, gyro_rate_noise_rthz=0.1)
    assert abs(n.at_rate(0.5).gyro_noise_radps_rthz - np.hypot(1e-3, 0.05)) < 1e-12
    assert n.at_rate(0.0).gyro_noise_radps_rthz == 1e-3
    assert ImuNoise().at_rate(1.0) == ImuNoise()  # no rate term: the model itself


def test_the_jump_memory_expires():
    """After jump_memory_s a persisting offset is judged by the plain test alone: once the prediction's
    covariance covers it, it is re-admitted (a GNSS back at the truth after an undetected carry-off looks so)."""
    mon = IntegrityMonitor(IntegrityConfig(jump_memory_s=20.0))
    J = np.array([0.0, 50.0])
    for i in range(5):
        mon.check(float(i), np.zeros(2), P, SIG)
    wide = np.eye(2) * 30.0**2  # 50 m is NIS 2.8 against it
    uses = [mon.check(float(i), J, wide if i > 8 else P, SIG).use for i in range(5, 60)]
    first = 5 + uses.index(True)
    assert 5 + 20 < first <= 5 + 20 + IntegrityConfig().probation_n + 1, first


def _circle(t):
    """A vehicle on a 50 m circle at 10 m/s (ENU m)."""
    w = 10.0 / 50.0
    return 50.0 * np.array([np.cos(w * t), np.sin(w * t)])


def _meaconing_run(with_track: bool):
    """Clean fixes to 10 s, then fixes 2 s late (meaconing) to 40 s, then clean again; the prediction is the
    truth, its covariance grows to (15 m)^2 while the GNSS is out, so the 20 m lag offset alone passes the gate."""
    mon = IntegrityMonitor()
    out = []
    for k in range(0, 600):
        t = k * 0.1
        if with_track:
            mon.record(t, _circle(t))
        if k % 10 == 0 and t >= 1.0:
            late = 10.0 <= t < 40.0
            nu = _circle(t - 2.0) - _circle(t) if late else np.zeros(2)
            cov = P if mon.state == "trusted" else np.eye(2) * 15.0 ** 2
            out.append((t, mon.check(t, nu, cov, SIG, p_pred_en=_circle(t))))
    return mon, out


def test_meaconing_is_remembered_as_a_lag_not_a_jump():
    """The opening fix is where the track was 2 s ago: that lag, not the opening offset, explains the later ones
    as the vehicle turns. Remembered as a jump only, the offset turns away from it and the replayed fixes are
    re-admitted; remembered as a lag they stay out until the GNSS is back at the truth."""
    mon, out = _meaconing_run(with_track=True)
    opened = next(e for e in mon.events if e["kind"] == "spoof_suspected")
    assert opened["t"] == 10.0 and "2.00 s ago" in opened["detail"], opened
    assert not any(d.use for t, d in out if 10.0 <= t < 40.0)
    assert mon.state == "trusted" and [e["kind"] for e in mon.events][-1] == "gnss_readmitted"
    _, blind = _meaconing_run(with_track=False)  # no track: the jump memory alone
    assert any(d.use for t, d in blind if 10.0 <= t < 40.0)


def test_the_track_is_interpolated_and_bounded():
    mon = IntegrityMonitor()
    assert track_at(mon.track, 0.0) is None
    for k in range(300):
        mon.record(k * 0.05, np.array([k * 0.05, 0.0]))  # every 0.05 s: kept every track_dt_s (0.1 s)
    ts = [r[0] for r in mon.track]
    assert np.all(np.diff(ts) >= mon.cfg.track_dt_s - 1e-9) and len(ts) <= mon.track.maxlen
    assert abs(track_at(mon.track, 12.33)[0] - 12.33) < 1e-9
    assert track_at(mon.track, ts[0] - 1.0) is None and track_at(mon.track, ts[-1] + 0.1) is None


def test_a_freeze_is_told_from_the_lag_it_first_looks_like():
    """A receiver frozen from 10 s while the vehicle drives on at 10 m/s: its first stale fix is where the track
    was 1 s ago (a lag) and 10 m back (a jump), but only "the fix holds" explains the later ones, so the lag and
    the jump are forgotten. When it thaws, the dead reckoning has drifted 8 m backwards: remembered, the 10 m
    jump and the 1 s lag would explain that better than none and keep the GNSS out for the memory's 60 s."""
    mon = IntegrityMonitor()
    uses = {}
    for k in range(0, 900):
        t = k * 0.1
        p = np.array([10.0 * t, 0.0])
        mon.record(t, p)
        if k % 10 or t < 1.0:
            continue
        frozen = 10.0 <= t < 40.0
        fix = np.array([10.0 * 9.0, 0.0]) if frozen else p + (np.array([-8.0, 0.0]) if t >= 40.0 else 0.0)
        cov = P if t < 10.0 else np.eye(2) * min(0.5 + (t - 10.0), 15.0) ** 2  # dead reckoning from 10 s
        uses[round(t, 1)] = mon.check(t, fix - p, cov, SIG, p_pred_en=p).use
    assert not any(u for t, u in uses.items() if 10.0 <= t < 40.0)
    assert [f.kind for f in mon.faults] in (["hold"], [])
    back = [t for t, u in uses.items() if t >= 40.0 and u]
    assert back and back[0] <= 40.0 + IntegrityConfig().probation_n + 1, back[:3]


def test_a_sudden_change_in_the_receivers_quality_is_evidence_not_a_verdict():
    """A borderline fix (NIS 12: inside the 1e-4 gate, over the 1e-2 quantile) is fused, unless the receiver
    has just claimed 8 -> 12 satellites or twice its accuracy: then it is suspect. A good fix stays good with the
    same change, and the evidence fades after quality_memory_s. Unreported figures (0 satellites) never count."""
    nu = np.array([np.sqrt(12.0 * 0.5), 0.0])  # NIS 12 against S = 0.5 I

    def run(q_before, q_after, nu_last, dt_last=1.0):
        mon = IntegrityMonitor()
        for i in range(5):
            mon.check(float(i), np.zeros(2), P, SIG, quality=q_before)
        mon.check(5.0, np.zeros(2), P, SIG, quality=q_after)
        return mon.check(5.0 + dt_last, nu_last, P, SIG, quality=q_after)

    assert run((2.5, 8), (2.5, 8), nu).use  # no change: NIS 12 is inside the gate
    d = run((2.5, 8), (2.5, 12), nu)
    assert not d.use and "satellites 8 -> 12" in d.reason, d.reason
    assert not run((2.5, 8), (1.0, 8), nu).use  # accuracy 2.5 -> 1.0 m
    assert run((2.5, 8), (2.5, 12), np.zeros(2)).use  # evidence, not a verdict
    assert run((2.5, 8), (2.5, 12), nu, dt_last=20.0).use  # faded
    assert run((None, 0), (None, 0), nu).use and run((2.5, 0), (2.5, 12), nu).use  # 0: not reported


def _readmitted_on_motion(P_vel_en, speed_mps=1.5, t_end=60.0):
    """A vehicle driving east at ``speed_mps``, its receiver frozen from 5 s (the offset grows, the CUSUM rejects
    it) and the estimate dead-reckoned from then (its position sigma growing 0.3 m/s to 10 m): the times the frozen GNSS
    was re-admitted *on its motion*."""
    mon = IntegrityMonitor()
    for k in range(int(t_end * 10)):
        t = k * 0.1
        p = np.array([speed_mps * t, 0.0])
        mon.record(t, p)
        if k % 10:
            continue
        fix = p if t < 5.0 else np.array([speed_mps * 5.0, 0.0])
        cov = P if t < 5.0 else np.eye(2) * min(0.5 + 0.3 * (t - 5.0), 10.0) ** 2
        mon.check(t, fix - p, cov, SIG, p_pred_en=p, P_vel_en=P if t < 5.0 else P_vel_en)
    return [e["t"] for e in mon.events if e["kind"] == "gnss_probation" and "moved as the IMU" in e["detail"]]


def test_a_frozen_receiver_is_not_readmitted_on_its_motion():
    """A frozen receiver repeats its fix: it passes the motion test whenever the estimate's own 10 s displacement
    (15 m) is inside the test's uncertainty (velocity sigma 1 m/s: W^2 P_v = 100 m^2), but a GNSS that did not
    move at all while the estimate moved beyond the fixes' noise is no evidence, and it stays out (it was
    re-admitted on it, and followed). With a velocity sigma of 0.1 m/s the test fails it outright."""
    assert _readmitted_on_motion(np.eye(2) * 1.0) == []
    assert _readmitted_on_motion(np.eye(2) * 0.01) == []


def _ramp_run(P_vel, rate=3.0, end_t=70.0):
    """Trusted 1 Hz fixes to 10 s, then a carry-off at ``rate`` m/s north until ``end_t``, then the truth; the
    prediction is the truth plus a dead reckoning drift of 0.2 m/s east, its position sigma growing 1.5 m a second
    (so that from about 25 s the ramp's offset alone passes the gate), its velocity sigma ``P_vel`` (None: not
    given, no ramp fit). The receiver's noise is 2 cm (a fix repeated to the centimetre would earn no credit)."""
    mon = IntegrityMonitor()
    out = []
    rng = np.random.default_rng(0)
    for k in range(1, 120):
        t = float(k)
        out_since = max(0.0, t - 10.0)
        drift = np.array([0.2 * out_since, 0.0]) if mon.state != "trusted" else np.zeros(2)
        off = np.array([0.0, rate * (t - 10.0)]) if 10.0 <= t < end_t else np.zeros(2)
        off = off + rng.normal(0.0, 0.02, 2)
        cov = P if mon.state == "trusted" else np.eye(2) * (0.5 + 1.5 * out_since) ** 2
        d = mon.check(t, off - drift, cov, SIG, p_pred_en=np.zeros(2) + drift,
                      P_vel_en=None if P_vel is None else np.eye(2) * P_vel)
        out.append((t, d))
    return mon, out


def test_a_ramp_caught_early_is_remembered_by_its_rate():
    """A 3 m/s carry-off caught at its start: the dead reckoning's covariance soon covers its offset and the plain
    test lets it back (and it is followed); remembered as a rate (its line fitted while the velocity sigma was
    0.3 m/s), the fixes stay out until the GNSS is back at the truth, which is re-admitted at once."""
    mon, out = _ramp_run(P_vel=0.09)
    assert any(e["kind"] == "gnss_carry_off" for e in mon.events)
    assert not any(d.use for t, d in out if 12.0 <= t < 70.0)  # caught at 12 s (6 m off, NIS 72)
    back = [t for t, d in out if t >= 70.0 and d.use]
    assert back and back[0] <= 70.0 + IntegrityConfig().probation_n + 1, back[:3]
    _, blind = _ramp_run(P_vel=None)
    assert any(d.use for t, d in blind if 12.0 <= t < 70.0)


def test_a_rate_the_dead_reckoning_could_drift_is_no_ramp():
    """The same run with a velocity sigma of 3 m/s: a 3 m/s rate is inside it, no carry-off is remembered."""
    mon, _ = _ramp_run(P_vel=9.0)
    assert not any(e["kind"] == "gnss_carry_off" for e in mon.events)


def test_a_slow_vehicles_frozen_receiver_stays_out_while_it_repeats_its_fix():
    """A car at 3 m/s whose receiver freezes at 10 s; the dead reckoning's sigma grows 2 m a second from the last
    fused fix, so the car's own displacement never passes the gate against it and "the fix holds" cannot be told
    from "no fault" that way (it was re-admitted, and followed: the estimate stopped with the frozen fix). A
    receiver that repeats its fix to the centimetre while the estimate moves beyond the fixes' noise is told at
    once."""
    mon = IntegrityMonitor()
    uses, told, t_fused = {}, [], 0.0
    for k in range(1, 60):
        t = float(k)
        p = np.array([3.0 * t, 0.0])
        fix = np.array([30.0, 0.0]) if 10.0 <= t < 40.0 else p
        cov = np.eye(2) * (0.5 + 2.0 * (t - t_fused)) ** 2 if t - t_fused > 1.0 else P
        uses[t] = mon.check(t, fix - p, cov, SIG, p_pred_en=p).use
        t_fused = t if uses[t] else t_fused
        hold = next((f for f in mon.faults if f.kind == "hold"), None)
        if hold is not None:
            told.append(mon.gate >= (p - hold.pred_en) @ np.linalg.solve(cov + np.eye(2) * SIG**2, p - hold.pred_en))
    assert told and all(told)  # the gate alone never tells the hold
    assert not any(u for t, u in uses.items() if 12.0 <= t < 40.0), uses
    back = [t for t, u in uses.items() if t >= 40.0 and u]
    assert back and back[0] <= 40.0 + IntegrityConfig().probation_n + 1, back[:3]


def test_a_ramp_that_misses_a_fix_by_more_than_the_gate_is_forgotten():
    """A remembered line is an extrapolation: a fix it misses by more than the gate (the innovations curved away:
    a dead reckoning diverging, or a spoofer that stopped) rules it out, and "no offset" is judged alone."""
    from navfuse.gnss.integrity import Fault

    mon = IntegrityMonitor()
    mon.state, mon.t_jump = "rejected", 0.0
    ramp = Fault("ramp", offset_en=np.zeros(2), rate_enps=np.array([0.0, 2.0]), t_ref=0.0)
    S = np.eye(2) * 5.0**2
    mon.faults = (ramp,)
    near = np.array([0.0, 20.5])  # at 10 s the line says 20 m north: explained, it persists
    assert mon._persisting(10.0, near, S, near @ np.linalg.solve(S, near), np.zeros(2), SIG) is ramp
    off = np.array([0.0, 3.0])  # at 20 s the line says 40 m: missed by 37 m (NIS 55), forgotten
    assert mon._persisting(20.0, off, S, off @ np.linalg.solve(S, off), np.zeros(2), SIG) is None
    assert mon.faults == ()


def _drifted_ramp_monitor():
    """Rejected, a remembered 2 m/s carry-off north; at 9.8 s the previous fix, 7.7 m ahead of a dead reckoning
    that has drifted 11.9 m the line's way (the line said 19.6 m)."""
    from navfuse.gnss.integrity import Fault

    mon = IntegrityMonitor()
    mon.state, mon.t_jump = "rejected", 0.0
    ramp = Fault("ramp", offset_en=np.zeros(2), rate_enps=np.array([0.0, 2.0]), t_ref=0.0)
    mon.faults, mon.step_from = (ramp,), (9.8, np.array([0.0, 7.7]))
    return mon, ramp


@pytest.mark.parametrize("told", [True, False])
def test_a_ramp_the_fixes_have_not_left_persists_however_well_no_offset_explains_them(told):
    """At 10 s the fix is 8 m ahead of the dead reckoning, the line says 20 m: against the dead reckoning's
    5 m sigma "no offset" explains it better (NIS 2.6 against 5.8), and judged on that alone the GNSS would be
    credited while the carry-off goes on (the SITL 1 m/s ramp at 45 deg was let back in and followed to 120 m).
    Its step off the line since the fix before is 0.1 m: the fixes follow the line, the ramp persists. Where the
    step cannot be told (no fix before it: ``step_from`` None) the comparison decides, as before."""
    mon, ramp = _drifted_ramp_monitor()
    if not told:
        mon.step_from = None
    S, nu = np.eye(2) * 5.0**2, np.array([0.0, 8.0])
    got = mon._persisting(10.0, nu, S, nu @ np.linalg.solve(S, nu), np.zeros(2), SIG, np.eye(2) * 0.25)
    assert got is (ramp if told else None)


def test_a_jump_back_off_the_line_ends_the_ramp_at_once():
    """The carry-off ends at 10 s: the fix is back at the truth, 12 m behind the dead reckoning. Its step off the
    line going on is 20.1 m in 0.2 s (NIS 790 against 2 sigma_h^2 + dt^2 P_v = 0.51 m^2), and 0.1 m off the jump
    back to no offset (-J, J = 20 m): the ramp is forgotten at once, though against a dead reckoning of 10 m
    sigma the line still explains the fix within the gate (NIS 10) and would have been kept."""
    mon, _ = _drifted_ramp_monitor()
    S, nu = np.eye(2) * 10.0**2, np.array([0.0, -12.0])
    on, back = mon._ramp_step(mon.faults[0], 10.0, nu, np.array([0.0, 20.0]), SIG, np.eye(2) * 0.25)
    assert on == pytest.approx(20.1**2 / 0.51) and back == pytest.approx(0.1**2 / 0.51)
    assert mon._persisting(10.0, nu, S, nu @ np.linalg.solve(S, nu), np.zeros(2), SIG, np.eye(2) * 0.25) is None
    assert mon.faults == ()


def test_an_estimate_that_moves_on_its_own_leaves_the_ramp_to_the_comparison():
    """A 5 cm receiver (KITTI's): the innovation moves 1.8 m between two fixes, the prediction moving on its own (a
    turn): 1.4 m off the line going on, far beyond the step's 0.12 m sigma, but nowhere near the 20 m jump back. Neither the line going on nor its end: the ramp is
    judged against "no offset" as before (here no offset explains the fix slightly better, so the fix is not
    the ramp's), and it stays remembered for the next fix."""
    mon, ramp = _drifted_ramp_monitor()
    S, nu = np.eye(2) * 5.0**2, np.array([0.0, 9.5])
    on, back = mon._ramp_step(ramp, 10.0, nu, np.array([0.0, 20.0]), 0.05, np.eye(2) * 0.25)
    assert on > mon.gate and back > on
    assert mon._persisting(10.0, nu, S, nu @ np.linalg.solve(S, nu), np.zeros(2), 0.05, np.eye(2) * 0.25) is None
    assert mon.faults == (ramp,)


def test_the_step_is_told_only_between_fixes_with_nothing_else_moving_the_estimate():
    """Each check keeps the fix before for the step; a camera fix (which may move the estimate) or a restart
    leaves none."""
    mon = IntegrityMonitor()
    mon.check(1.0, np.array([0.1, 0.0]), P, SIG, p_pred_en=np.zeros(2))
    mon.check(2.0, np.array([0.2, 0.0]), P, SIG, p_pred_en=np.zeros(2))
    assert mon.step_from[0] == 1.0 and mon.last_nu[0] == 2.0
    mon.observe_gnss(2.0, np.zeros(2), None, SIG)
    mon.check_fix(2.1, np.zeros(3), np.eye(3))
    mon.check(3.0, np.array([0.3, 0.0]), P, SIG, p_pred_en=np.zeros(2))
    assert mon.step_from is None
    mon.estimate_restarted()
    mon.check(4.0, np.array([0.4, 0.0]), P, SIG, p_pred_en=np.zeros(2))
    assert mon.step_from is None and mon.last_nu[0] == 4.0


def _frozen_run(speed_mps, freeze_t=10.0):
    """1 Hz fixes of a vehicle moving east at ``speed_mps`` whose receiver freezes at ``freeze_t`` (position and
    velocity held); the prediction follows the vehicle with a tight covariance. Returns the monitor and the fix
    times that were left out."""
    mon = IntegrityMonitor()
    out = []
    for k in range(1, 20):
        t = float(k)
        truth = np.array([speed_mps * t, 0.0])
        held = min(t, freeze_t)
        fix, v = np.array([speed_mps * held, 0.0]), np.array([speed_mps, 0.0])
        mon.observe_gnss(t, fix, v, SIG, vel_sigma_mps=0.5)
        if not mon.check(t, fix - truth, P, SIG, p_pred_en=truth).use:
            out.append(t)
    return mon, out


def test_a_frozen_receiver_that_keeps_its_velocity_tells_on_itself_at_its_first_repeat():
    """At 3 m/s the first repeated fix already contradicts the receiver's own velocity (3 m in 1 s, NIS 36
    against its 0.5 m/s sigma), before the prediction has moved away from the frozen fix by more than its
    covariance; the GNSS is rejected after ``confirm_n`` and the episode counts as caught before it pulled the
    estimate (no rollback). At rest (0.05 m/s, the shared logs' honest repeats) a repeat is no evidence."""
    mon, out = _frozen_run(3.0)
    assert out and out[0] == 11.0, out
    told = next(e for e in mon.events if e["kind"] == "spoof_suspected")
    assert "frozen" in told["detail"] and told["t"] == 11.0
    assert any(e["kind"] == "spoof_confirmed" for e in mon.events) and mon.jumped
    _, at_rest = _frozen_run(0.05)
    assert at_rest == [], at_rest


def test_the_stale_run_adds_the_receivers_own_displacement_and_ends_when_a_fix_moves():
    from navfuse.gnss.motion import StaleRun

    run = StaleRun()
    assert run.add(0.0, np.array([2.0, 0.0]), 0.5, repeated=False) is None
    x1 = run.add(0.2, np.array([2.0, 0.0]), 0.5, repeated=True)
    x2 = run.add(0.4, np.array([2.0, 0.0]), 0.5, repeated=True)
    assert run.T == pytest.approx(0.4) and np.allclose(run.D, [0.8, 0.0])
    # the shared-error reading: D and its sigma both grow with T, so the NIS stays (2 / 0.5)^2, less STALE_M's
    assert x1 == pytest.approx(16.0, rel=0.02) and x2 == pytest.approx(16.0, rel=0.01)
    assert run.add(0.6, np.array([2.0, 0.0]), 0.5, repeated=False) is None and run.T == 0.0
    assert run.add(0.8, None, 0.5, repeated=True) is None  # no velocity: nothing to tell


def test_no_ramp_is_remembered_against_a_dead_reckoning_the_gnss_had_been_pulling():
    """A 0.6 m/s carry-off builds the CUSUM up from 11 s and passes the gate only at 16 s: the estimate had taken
    the doubtful fixes in by then, and its dead reckoning's drift would be a line too (the px4log's delay: a
    9 m/s one, remembered, locked the truth out). The same rate caught at its first fix is remembered."""
    from navfuse.gnss.ramp import fit_ramp

    mon, _ = _ramp_run(P_vel=1e-4, rate=0.6)
    opened = next(e for e in mon.events if e["kind"] == "spoof_suspected")
    assert opened["t"] >= 15.0 and not any(e["kind"] == "gnss_carry_off" for e in mon.events)
    ts = np.arange(16.0, 26.0)  # what the fit would have seen: significant, but not clean
    fit = fit_ramp(ts, [np.array([0.0, 0.6 * (t - 10.0)]) for t in ts], [SIG**2] * len(ts), np.eye(2) * 1e-4)
    assert fit.nis_rate > mon.gate


def test_the_measured_covariance_catches_a_pull_the_whole_sigma_hides_and_a_jump_stays_a_jump():
    """Trusted fixes tested against the log's measured ``k (P + f sigma^2 I)`` (integrity.py, "Measured S"):
    with a 1 m receiver of which nothing is white (f = 0) and a 0.1 m prediction, a 1 m innovation is NIS 100
    (rejected) where the whole sigma makes it 1.0; still no jump (a jump is beyond the receiver's whole error:
    NIS 1.0 against it), so the episode remembers only the hold. A 20 m step is a jump either way. Rejected, the
    test adds the shared error's walk since the last clean fix (none here: all of it, ``2 sigma_b^2``); a camera
    that pulled the estimate off the receiver's shared error (C = 0) brings the whole sigma back too."""
    P_small = np.eye(2) * 0.01
    measured = InnovationStats(1.0, 0.0, 1.0)  # k, f, C: the estimate carries the receiver's shared error whole
    mon = IntegrityMonitor()
    d = mon.check(0.0, np.array([1.0, 0.0]), P_small, 1.0, p_pred_en=np.zeros(2), measured=measured)
    assert not d.use and d.nis == pytest.approx(1.0 / 0.01)
    assert [f.kind for f in mon.faults] == ["hold"]
    assert IntegrityMonitor().check(0.0, np.array([1.0, 0.0]), P_small, 1.0).use  # the whole sigma: NIS 0.99
    mon = IntegrityMonitor()
    mon.check(0.0, np.array([20.0, 0.0]), P_small, 1.0, p_pred_en=np.zeros(2), measured=measured)
    assert "jump" in [f.kind for f in mon.faults]
    for i in range(1, 4):
        d = mon.check(float(i), np.array([20.0, 0.0]), P_small, 1.0, p_pred_en=np.zeros(2), measured=measured)
    assert mon.state == GnssState.REJECTED
    d = mon.check(4.0, np.array([0.5, 0.0]), P_small, 1.0, p_pred_en=np.zeros(2), measured=measured)
    assert d.nis == pytest.approx(0.25 / 2.01)  # rejected, no clean fix ever: the shared error's whole walk, 2 sigma_b^2
    # A camera pulled the estimate off the shared error (C = 0): the innovation sees all of it again.
    d = IntegrityMonitor().check(0.0, np.array([1.0, 0.0]), P_small, 1.0, measured=InnovationStats(1.0, 0.0, 0.0))
    assert d.use and d.nis == pytest.approx(1.0 / 1.01)


def test_a_frozen_receiver_earns_no_credit_towards_re_admission():
    """Rejected on a step, the GNSS then repeats one fix to the centimetre (a frozen receiver; in a hover it is
    consistent with any dead reckoning): no probation however long it repeats; the same fixes with their noise
    (an honest receiver back) are in probation after ``probation_n``."""
    rng = np.random.default_rng(3)
    for frozen in (True, False):
        mon = IntegrityMonitor()
        p = np.zeros(2)
        for i in range(4):
            mon.check(float(i), np.array([50.0, 0.0]), P, SIG, p_pred_en=p)
        assert mon.state == GnssState.REJECTED
        fix = np.array([0.3, -0.2])
        for i in range(4, 30):
            nu = fix - p if frozen else fix + rng.normal(0.0, 0.1, 2) - p
            mon.check(float(i), nu, P * 4.0, SIG, p_pred_en=p)
        assert (mon.state == GnssState.REJECTED) == frozen, mon.state


def test_the_measured_covariance_grows_with_the_time_out_to_the_shared_errors_whole_walk():
    """``measured_S`` (integrity.py, "Measured S"): none measured, the whole sigma; measured, k (P + f s^2) plus
    the shared error's walk ``2 (1 - f) s^2 (1 - exp(-dt / tau))``: nil at once, 63 % of it after tau, all of
    it long after."""
    from navfuse.gnss.integrity import measured_S

    P2, s, f = np.eye(2) * 0.04, 1.5, 0.2
    assert np.allclose(measured_S(P2, s, None), P2 + np.eye(2) * s * s)
    m = InnovationStats(1.3, f, (1 - f) * s * s)  # the estimate carries the shared error whole
    at = [measured_S(P2, s, m, dt, 60.0)[0, 0] for dt in (0.0, 60.0, 1e6)]
    base = 1.3 * (0.04 + f * s * s)
    walk = 2.0 * (1 - f) * s * s
    assert at == pytest.approx([base, base + walk * (1 - np.exp(-1.0)), base + walk])



def test_a_jump_read_against_a_claim_the_steps_showed_short_is_forgotten():
    """A 5 cm claim and a 1.5 m misfit: NIS 900, a jump against the claim. Once the receiver's steps show it
    delivers 20 times its claim (``accuracy_rescaled``, in two steps), the same offset is within ``jump_factor``
    times the gate of what it can do: the jump is forgotten (``gnss_jump_reread``) and the fixes are judged on "no
    offset" alone. A 50 m step stays a jump at the rescaled sigma; a fix that claims 1 m after the 1.5 m jump (a
    spoofer raising its h_acc) re-reads nothing; and the scale is the product of its changes, down as well as up
    (2, 1/2, 2: twice the claim, NIS 222, still a jump)."""
    P_small = np.eye(2) * 1e-4

    def run(offset_m, ratios, sigma_after=0.05):
        mon = IntegrityMonitor()
        for k in range(5):
            mon.check(float(k), np.zeros(2), P_small, 0.05)
        mon.check(5.0, np.array([offset_m, 0.0]), P_small, 0.05)
        assert any(f.kind == "jump" for f in mon.faults)
        for k, r in enumerate(ratios):
            mon.accuracy_rescaled(6.0 + k, r)
            mon.check(6.0 + k, np.array([offset_m, 0.0]), P_small, sigma_after)
        return mon

    reread = run(1.5, [4.0, 5.0], sigma_after=1.0)
    assert [e["kind"] for e in reread.events].count("gnss_jump_reread") == 1
    assert not any(f.kind in ("jump", "lag") for f in reread.faults)
    for held in (run(50.0, [4.0, 5.0], sigma_after=1.0), run(1.5, [], sigma_after=1.0), run(1.5, [2.0, 0.5, 2.0])):
        assert not any(e["kind"] == "gnss_jump_reread" for e in held.events)
        assert any(f.kind == "jump" for f in held.faults)


def test_before_the_innovations_are_measured_the_whole_sigma_is_at_least_the_receivers_walk():
    """A receiver claiming 0.5 m whose own velocity shows a shared error of 2 m (integrity.py, "Before the
    innovations are measured"): a 4.5 m innovation is NIS 40.5 against the claim (0.25 + 0.25 m^2 an axis: beyond
    the gate's soft band) and 4.8 against the walk's 4 m^2 (with the prediction's 0.25). Without the walk's figure
    three of them in a row confirm a spoof; with it none is suspected. Once the innovations are measured, their S
    rules and the walk is not read (the measured test sees the same 40.5 as before). A 50 m step is a jump
    against either."""
    nu = np.array([4.5, 0.0])
    plain = IntegrityMonitor()
    out = [plain.check(float(i), nu, P, SIG) for i in range(4)]
    assert out[0].nis == pytest.approx(40.5) and not any(d.use for d in out)
    assert any(e["kind"] == "spoof_confirmed" for e in plain.events)
    walked = IntegrityMonitor(walk_m2=4.0)
    out = [walked.check(float(i), nu, P, SIG) for i in range(4)]
    assert out[0].nis == pytest.approx(20.25 / 4.25) and all(d.use for d in out)
    assert walked.state == GnssState.TRUSTED and not walked.events
    measured = InnovationStats(1.0, 1.0, 0.0)  # all white: S = P + sigma^2, the walk unread
    d = IntegrityMonitor(walk_m2=4.0).check(0.0, nu, P, SIG, measured=measured)
    assert d.nis == pytest.approx(40.5) and not d.use
    jumped = IntegrityMonitor(walk_m2=4.0)
    jumped.check(0.0, np.array([50.0, 0.0]), P, SIG, p_pred_en=np.zeros(2))
    assert "jump" in [f.kind for f in jumped.faults]
