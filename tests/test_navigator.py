"""The Navigator and the EKF baseline: accuracy and consistency on exact scenarios, survival on bad input."""
import dataclasses
import json
import math

import numpy as np
import pytest
from scenario import FRAME, circle_records

from navfuse.fusion.align import align_from_positions
from navfuse.fusion.config import NavigatorConfig
from navfuse.fusion.ekf import Ekf
from navfuse.fusion.navigator import Navigator
from navfuse.fusion.rollback import rollback_plausible
from navfuse.geo import R_NED_ENU, R_to_euler_zyx
from navfuse.types import GnssFix, ImuSample


def _run(est, recs, sc, t_min=20.0):
    errs, nees = [], []
    for r in recs:
        for sol in est.step(r):
            if sol.t >= t_min and int(round(sol.t * 200)) % 20 == 7:  # 10 Hz samples, off the fix times
                e = sol.p_enu - np.asarray(sc.pose(sol.t).translation())
                errs.append(np.hypot(e[0], e[1]))
                P = sol.covariance[3:6, 3:6]
                nees.append(float(e @ np.linalg.solve(P, e)))
    est.finish()
    return np.array(errs), np.array(nees)


@pytest.mark.parametrize("kind", ["navfuse", "ekf"])
def test_circle_accuracy_and_consistency(kind):
    recs, sc = circle_records(duration_s=60.0)
    est = Navigator(NavigatorConfig(), frame=FRAME) if kind == "navfuse" else Ekf(NavigatorConfig(), frame=FRAME)
    errs, nees = _run(est, recs, sc)
    assert len(errs) > 300
    # GNSS sigma 0.5 m at 5 Hz with a consumer IMU: the online estimate is well inside that.
    assert np.sqrt(np.mean(errs**2)) < 0.5
    # Consistency: the 3-D position NEES is chi-square(3); 97% of it below 11.3 (99% point) is honest.
    assert np.mean(nees < 11.34) > 0.90
    assert any(e["kind"] == "initialised" for e in est.events)


def _preintegrated_fixes(recs, sc):
    """``(t, p_enu, dP, dV, v_enu)`` at each fix, the IMU preintegrated from the start (zero bias). The sample at
    t holds over (t_prev, t]: the scenario's first step is not integrated; the window starts there."""
    import gtsam

    from navfuse.types import GnssFix

    pim = gtsam.PreintegratedImuMeasurements(gtsam.PreintegrationParams.MakeSharedU(9.80665),
                                             gtsam.imuBias.ConstantBias())
    rows, t_prev = [], 0.0
    for r in recs:
        if isinstance(r, ImuSample) and r.t > t_prev:
            pim.integrateMeasurement(r.accel_mps2, r.gyro_radps, r.t - t_prev)
            t_prev = r.t
        elif isinstance(r, GnssFix):
            rows.append((r.t, FRAME.lla_to_enu(r.lat_deg, r.lon_deg, r.alt_m), np.array(pim.deltaPij()),
                         np.array(pim.deltaVij()), np.asarray(sc.velocity_n(r.t), float)))
    return [np.array(c) for c in zip(*rows)]


def test_alignment_recovers_attitude_from_a_turn():
    recs, sc = circle_records(duration_s=12.0, imu_noise=False, gnss_sigma_m=0.0)
    ts, ps, dPs, _, _ = _preintegrated_fixes(recs, sc)
    al = align_from_positions(ts, ps, dPs, sigma_m=0.1)
    R_true = sc.pose(0.0).rotation().matrix()
    d = np.degrees(np.array(R_to_euler_zyx(R_NED_ENU @ al.R_enu_body_0)) - np.array(R_to_euler_zyx(R_NED_ENU @ R_true)))
    assert np.all(np.abs(d) < 0.3), d
    assert al.yaw_sigma_rad < math.radians(5.0)


def test_the_receivers_velocity_sharpens_the_alignment():
    """The same turn, 4 s of it, with the receiver's velocities as rows of the fit: the yaw is still right, and
    known better than from the positions alone (a velocity's change is the acceleration itself)."""
    recs, sc = circle_records(duration_s=4.0, imu_noise=False, gnss_sigma_m=0.0)
    ts, ps, dPs, dVs, vs = _preintegrated_fixes(recs, sc)
    args = (ts, ps, dPs)
    plain = align_from_positions(*args, sigma_m=0.1)
    aided = align_from_positions(*args, sigma_m=0.1, dV_body=dVs, v_enu=vs, sigma_v_mps=0.05)
    R_true = sc.pose(0.0).rotation().matrix()
    d = np.degrees(np.array(R_to_euler_zyx(R_NED_ENU @ aided.R_enu_body_0)) - np.array(R_to_euler_zyx(R_NED_ENU @ R_true)))
    assert np.all(np.abs(d) < 0.3), d
    assert aided.yaw_sigma_rad < 0.5 * plain.yaw_sigma_rad, (aided.yaw_sigma_rad, plain.yaw_sigma_rad)
    # A velocity the receiver did not give (NaN, as speed and course leave the vertical) is no row.
    vs_h = vs.copy()
    vs_h[:, 2] = np.nan
    half = align_from_positions(*args, sigma_m=0.1, dV_body=dVs, v_enu=vs_h, sigma_v_mps=0.05)
    assert half is not None and np.isfinite(half.yaw_sigma_rad) and half.yaw_sigma_rad < plain.yaw_sigma_rad


def _made_up_stretch(recs, a, b, filled, deny_s=0.0):
    """IMU samples in (a, b] replaced by a straight-ahead fill while the truth turns; no GNSS for ``deny_s`` after."""
    out = []
    for r in recs:
        if isinstance(r, ImuSample) and a < r.t <= b:
            r = dataclasses.replace(r, gyro_radps=np.zeros(3), filled=filled)
        elif not isinstance(r, ImuSample) and b < r.t < b + deny_s:
            continue
        out.append(r)
    return out


def test_filled_imu_is_not_passed_as_sensed():
    """1.5 s of made-up samples say "straight on" while the vehicle turns (-0.1 rad/s, 8.6 deg), then 20 s without GNSS.

    Integrated as sensed, the covariance is a lie: the horizontal NEES passes
    the 3-sigma point (11.83, chi-square 2) within seconds. Marked ``filled``,
    the fill noise covers it for the whole dead-reckoning stretch.
    """
    recs, sc = circle_records(duration_s=62.0)
    worst = {}
    for filled in (False, True):
        nav = Navigator(NavigatorConfig(), frame=FRAME)
        nees = []
        for r in _made_up_stretch(recs, 38.5, 40.0, filled, deny_s=20.0):
            for sol in nav.step(r):
                if 41.0 <= sol.t <= 60.0 and int(round(sol.t * 200)) % 100 == 0:
                    e = (sol.p_enu - np.asarray(sc.pose(sol.t).translation()))[:2]
                    nees.append(float(e @ np.linalg.solve(sol.covariance[3:5, 3:5], e)))
        worst[filled] = max(nees)
        assert nav.counters["imu_filled"] == int(filled)
    assert worst[False] > 11.83 and worst[True] < 11.83, worst


def test_alignment_window_never_spans_made_up_samples():
    """2 s of fill saying "straight on" in a turn (11.5 deg missing) must not enter the alignment's noise-free model."""
    recs, sc = circle_records(duration_s=20.0, imu_noise=False, gnss_sigma_m=0.05)
    nav = Navigator(NavigatorConfig(), frame=FRAME)
    sols = [sol for r in _made_up_stretch(recs, 1.0, 3.0, True) for sol in nav.step(r)]
    init = [e for e in nav.events if e["kind"] == "initialised"]
    assert len(init) == 1
    # Five fixes and window_s (5 s) after the fill, not before it; a provisional output no sooner than
    # provisional_after_s after it.
    assert init[0]["t"] >= 3.0 + NavigatorConfig().align.window_s
    assert all(s.t >= 3.0 + NavigatorConfig().align.provisional_after_s for s in sols)
    first = next(s for s in sols if "aligning" not in s.flags)
    d = np.degrees(np.array(R_to_euler_zyx(R_NED_ENU @ first.R_enu_body))
                   - np.array(R_to_euler_zyx(R_NED_ENU @ sc.pose(first.t).rotation().matrix())))
    # A window spanning the fill starts 1.8 deg off in yaw.
    assert np.all(np.abs((d + 180) % 360 - 180) < 0.5), d


def test_degenerate_input_is_survived_with_events():
    """Minutes still, a NaN burst, a 30 s gap: the Navigator keeps going and says what happened."""
    recs, _ = circle_records(duration_s=150.0, static=True, imu_hz=100, gnss_hz=5)
    moving, _ = circle_records(duration_s=40.0, imu_hz=100, gnss_hz=5)
    t_end = recs[-1].t
    for r in moving:
        r.t += t_end + 30.0  # a 30 s gap, then motion
    for r in recs[5000:5050]:
        if isinstance(r, ImuSample):
            r.accel_mps2 = np.array([np.nan, 0.0, np.inf])
    nav = Navigator(NavigatorConfig.flat(align_max_window_s=20.0), frame=FRAME)
    outputs = 0
    for r in recs + moving:
        for sol in nav.step(r):
            outputs += 1
            assert np.all(np.isfinite(sol.p_enu)) and np.all(np.isfinite(sol.covariance))
    kinds = [e["kind"] for e in nav.events]
    assert "imu_rejected" in kinds and "imu_gap" in kinds
    assert kinds.count("initialised") >= 1
    assert nav.counters["imu_bad"] > 0
    assert outputs > 1000  # it navigated again after the gap
    assert nav.mode == "running"


class _FailOnce:
    """The real smoother, whose next update raises as GTSAM does on an indeterminant system."""

    def __init__(self, real):
        self._real, self._armed = real, True

    def update(self, *a, **k):
        if self._armed:
            self._armed = False
            raise RuntimeError("Indeterminate linear system detected (injected)")
        return self._real.update(*a, **k)

    def __getattr__(self, name):
        return getattr(self._real, name)


def test_smoother_failure_resets_and_continues():
    """A fault the real smoother cannot be made to produce on demand: its update raises once."""
    recs, sc = circle_records(duration_s=40.0)
    nav = Navigator(NavigatorConfig(), frame=FRAME)
    n = 0
    armed = {"done": False}
    for r in recs:
        nav.step(r)
        if nav.mode == "running" and not armed["done"] and r.t > 20.0:
            nav._graph.smoother = _FailOnce(nav._graph.smoother)
            armed["done"] = True
        n += 1
    assert nav.counters["smoother_resets"] == 1
    assert any(e["kind"] == "smoother_reset" for e in nav.events)
    sol = nav.predict(recs[-1].t)
    err = np.hypot(*(sol.p_enu - np.asarray(sc.pose(sol.t).translation()))[:2])
    assert err < 1.0


@pytest.mark.parametrize("kind", ["6dof", "position"])
def test_pose_fix_factor_pulls_the_estimate(kind):
    """Without GNSS after 30 s, pose fixes at the true pose keep the estimate on it."""
    import gtsam

    from navfuse.types import GnssFix, PoseFix

    recs, sc = circle_records(duration_s=60.0)
    nav = Navigator(NavigatorConfig(), frame=FRAME)
    for r in recs:
        if isinstance(r, GnssFix) and r.t > 30.0:
            if int(round(r.t * 5)) % 5 == 0:  # 1 Hz pose fixes instead
                if kind == "6dof":
                    nav.step(PoseFix(r.t, sc.pose(r.t), np.diag([1e-4] * 3 + [0.25] * 3), "test"))
                else:
                    nav.step(PoseFix(r.t, np.asarray(sc.pose(r.t).translation()), np.eye(3) * 0.25, "test"))
            continue
        nav.step(r)
    sol = nav.predict(recs[-1].t)
    err = np.hypot(*(sol.p_enu - np.asarray(sc.pose(sol.t).translation()))[:2])
    assert err < 1.0
    assert isinstance(sc.pose(0.0), gtsam.Pose3)


def test_kitti_first_minutes_online_accuracy():
    """Real KITTI IMU + 1 Hz GPS (the gtsam wheel), first 150 s: online error before each fix."""
    from navfuse.bench.kitti import kitti_config
    from navfuse.bench.online import run_online
    from navfuse.io.datasets import read_kitti

    ds = read_kitti()
    t_stop = ds.imu[0].t + 150.0
    stream = (r for r in ds.stream() if r.t < t_stop)
    nav = Navigator(kitti_config(), frame=ds.frame)
    res = run_online(nav, stream, lambda g: ds.frame.lla_to_enu(g.lat_deg, g.lon_deg, g.alt_m), 1)
    e = np.array(res.err_h_m)
    assert len(e) > 120 and np.sqrt(np.mean(e**2)) < 0.35


def test_rebase_keeps_the_estimate():
    """Rebuilding the smoother from its live factors changes nothing but memory and speed."""
    recs, sc = circle_records(duration_s=90.0)
    a = Navigator(NavigatorConfig.flat(rebase_min_slots=300), frame=FRAME)
    b = Navigator(NavigatorConfig.flat(rebase_min_slots=10**9), frame=FRAME)
    for r in recs:
        a.step(r)
        b.step(r)
    assert a.counters.get("smoother_rebases", 0) >= 2 and "smoother_rebases" not in b.counters
    pa, pb = a.predict(recs[-1].t), b.predict(recs[-1].t)
    assert np.linalg.norm(pa.p_enu - pb.p_enu) < 0.02
    assert np.allclose(np.sqrt(np.diag(pa.covariance)), np.sqrt(np.diag(pb.covariance)), rtol=0.05)
    # The GNSS's factors keep their marks through the rebuilds (their indices move: each still names a GNSS
    # factor), so both retract the same fixes; their 3 s dead reckonings then agree within a quarter sigma
    # (4 cm: iSAM2 relinearises the two differently; a wrong index would take out an IMU factor).
    live = a._graph.smoother.sm.getFactors()
    assert {type(live.at(i)).__name__ for _, i in a._graph.smoother.marked_since(recs[-1].t - 5.0)} == \
        {"GPSFactor", "PriorFactorVector"}
    n = a._graph.retract(recs[-1].t - 3.0)
    assert n == b._graph.retract(recs[-1].t - 3.0) and n >= 10  # 5 Hz
    pa, pb = a.predict(recs[-1].t), b.predict(recs[-1].t)
    sigma_h = math.sqrt(max(np.linalg.eigvalsh(pb.covariance[3:5, 3:5])))
    assert np.linalg.norm(pa.p_enu - pb.p_enu) < 0.25 * sigma_h, (pa.p_enu - pb.p_enu, sigma_h)


def _shifted(fix, east_m: float):
    e, n, u = FRAME.lla_to_enu(fix.lat_deg, fix.lon_deg, fix.alt_m)
    lat, lon, alt = FRAME.enu_to_lla(np.array([e + east_m, n, u]))
    return dataclasses.replace(fix, lat_deg=float(lat), lon_deg=float(lon), alt_m=float(alt))


def test_retracting_fused_fixes_is_never_having_fused_them():
    """GNSS fixes 6 m off for a second, fused (no monitor), then taken out of the smoother again
    (``Keyframes.retract``): the estimate is the one of a Navigator that never saw them, to a centimetre (the
    same factors; iSAM2's relinearisation is all that differs), where the pulled one was over a metre off. Its
    position sigmas agree to 10 %: the retracted one is the smoother's marginal at a keyframe made at the
    retraction, the other the Propagator's covariance over 1.2 s of IMU since the last fix."""
    recs, sc = circle_records(duration_s=40.0)
    bad = lambda r: isinstance(r, GnssFix) and 30.0 <= r.t <= 31.0  # noqa: E731
    cfg = NavigatorConfig.flat(integrity=False)
    a, b = Navigator(cfg, frame=FRAME), Navigator(cfg, frame=FRAME)
    for r in recs:
        if r.t > 31.05:
            break
        a.step(_shifted(r, 6.0) if bad(r) else r)
        if not bad(r):
            b.step(r)
    pulled = a.predict(31.05).p_enu
    assert a._graph.retract(29.95) == 6  # 5 Hz: the fixes at 30.0 ... 31.0
    pa, pb = a.predict(31.05), b.predict(31.05)
    assert np.linalg.norm(pa.p_enu - pb.p_enu) < 0.01, (pa.p_enu, pb.p_enu)
    assert np.allclose(np.sqrt(np.diag(pa.covariance)[3:6]), np.sqrt(np.diag(pb.covariance)[3:6]), rtol=0.1)
    assert np.linalg.norm(pulled[:2] - pb.p_enu[:2]) > 1.0  # the fixes had pulled it (1.2 m)


def test_a_fix_marginalised_already_cannot_be_retracted():
    """Beyond the smoother's lag the fix is folded into the marginal: ``retract`` refuses (None) and leaves the
    estimate as it is, and the Navigator then falls back to a dead-reckoning probe."""
    recs, sc = circle_records(duration_s=40.0)
    nav = Navigator(NavigatorConfig.flat(integrity=False, lag_s=5.0), frame=FRAME)
    for r in recs:
        nav.step(r)
    before = nav.predict(recs[-1].t).p_enu
    assert nav._graph.retract(recs[-1].t - 20.0) is None
    assert np.array_equal(nav.predict(recs[-1].t).p_enu, before)
    assert nav._graph.retract(recs[-1].t - 2.0) > 0  # within the lag it can


def test_still_period_gives_the_gyro_bias():
    """A vehicle still for 20 s, then flying: the alignment starts from the still period's gyro mean."""
    still, _ = circle_records(duration_s=20.0, static=True, imu_hz=100)
    moving, sc = circle_records(duration_s=40.0, imu_hz=100)
    bias = np.array([0.003, -0.002, 0.004])
    for r in moving:
        r.t += 20.0
    recs = still + moving
    for r in recs:
        if isinstance(r, ImuSample):
            r.gyro_radps = r.gyro_radps + bias
    nav = Navigator(NavigatorConfig(), frame=FRAME)
    b0 = None
    for r in recs:
        nav.step(r)
        if b0 is None and nav.mode == "running":
            b0 = np.asarray(nav._graph.kf.bias.gyroscope())
    init = [e for e in nav.events if e["kind"] == "initialised"]
    assert init and "still period" in init[0]["detail"]
    measured = np.array(json.loads(init[0]["detail"].split("still period ")[1].split(" rad/s")[0]))
    # The still estimate: ~19 s of a consumer gyro (1.7e-3 rad/s per 100 Hz sample) averages to ~4e-5.
    assert np.abs(measured - bias).max() < 1.5e-4
    # The estimator starts there, with that sigma as the prior.
    assert np.abs(b0 - bias).max() < 2e-4
    # (The synthetic flight jumps from rest to 15 m/s, which no IMU sees: later biases are not checked.)


def test_barometer_holds_the_height_when_gnss_vertical_is_poor():
    """GNSS vertical at 30 m sigma; a barometer with an unknown 37 m offset and 0.3 m noise holds the height."""
    from navfuse.types import BaroSample, GnssFix

    recs, sc = circle_records(duration_s=60.0)
    rng = np.random.default_rng(5)

    def run(with_baro):
        nav = Navigator(NavigatorConfig(), frame=FRAME)
        errs = []
        for r in recs:
            if isinstance(r, GnssFix):
                r = GnssFix(r.t, r.lat_deg, r.lon_deg, r.alt_m + rng.normal(0, 30.0), None, r.h_acc_m, 30.0, 3, 12)
                if with_baro:
                    h = FRAME.alt0_m + float(sc.pose(r.t).translation()[2]) + 37.0 + rng.normal(0, 0.3)
                    nav.step(BaroSample(r.t, h, None, "test"))
            for sol in nav.step(r):
                if sol.t > 30.0 and int(round(sol.t * 200)) % 100 == 3:
                    errs.append(sol.p_enu[2] - float(sc.pose(sol.t).translation()[2]))
        return np.sqrt(np.mean(np.square(errs)))

    with_baro, without = run(True), run(False)
    assert with_baro < 3.0 and with_baro < 0.5 * without, (with_baro, without)


@pytest.mark.parametrize("restart_between", [False, True])
def test_a_late_pose_fix_corrects_the_state_it_was_taken_at(restart_between):
    """A fix taken at 30 s, given at 30.5 s (a frame registered in a worker) after 10 s without GNSS: it pulls the
    estimate to the truth. On the keyframe anchored at 30 s; or, the smoother restarted meanwhile, moved by the
    predicted motion onto the newest keyframe."""
    from navfuse.types import GnssFix, PoseFix

    recs, sc = circle_records(duration_s=32.0)
    errs = {}
    for fused in (False, True):
        nav = Navigator(NavigatorConfig(), frame=FRAME)
        handle = prior = None
        for r in recs:
            if isinstance(r, GnssFix) and r.t > 20.0:
                continue
            if fused and handle is None and r.t >= 30.0:
                prior, handle = nav.predict(30.0), nav.anchor(30.0)
            if fused and handle is not None and r.t >= 30.5 and prior is not None:
                if restart_between:
                    nav.soften(r.t, "test: a restart between the frame and its fix")
                p_true = np.asarray(sc.pose(30.0).translation())
                assert nav.fuse_late(PoseFix(30.0, p_true, np.eye(3) * 0.2**2, "camera"), handle, prior)
                prior = None
            for sol in nav.step(r):
                if abs(sol.t - 31.5) < 1e-6:
                    errs[fused] = float(np.hypot(*(sol.p_enu - np.asarray(sc.pose(sol.t).translation()))[:2]))
        if fused:
            assert nav.counters["pose_fix_late_moved"] == int(restart_between)
    # Measured: 3.9 m without the fix; 0.24 m anchored; 0.96 m moved (the restart's weak priors).
    assert errs[False] > 1.0 and errs[True] < (0.35 if restart_between else 0.1) * errs[False], errs


def _denial_run(**cfg):
    """The consumer-IMU circle with GNSS denied from 30 to 70 s: the published outputs and the estimates."""
    from scenario import FRAME, circle_records

    from navfuse.fusion.config import NavigatorConfig
    from navfuse.fusion.navigator import Navigator
    from navfuse.gnss.attacks import apply_attacks, parse_spec

    recs, sc = circle_records(duration_s=85.0, gnss_hz=5)
    nav = Navigator(NavigatorConfig.flat(**cfg), frame=FRAME)
    out = []
    for r in apply_attacks(recs, [parse_spec("denial:start=30,dur=40")], t0=0.0):
        for s in nav.step(r):
            raw = nav.predict(s.t)
            if raw is None:  # a provisional output: before the smoother starts
                continue
            out.append((s.t, s.p_enu.copy(), s.v_enu.copy(), np.asarray(s.covariance)[3:5, 3:5], raw.p_enu.copy(),
                        np.asarray(sc.pose(s.t).translation()), s.flags))
    return nav, out


def test_the_output_glides_after_a_denial_instead_of_jumping():
    """40 s of dead reckoning drift 72 m; the first fix back moves the estimate at once. Published, the output
    glides there over readmit_blend_s: no step beyond its own motion over 0.5 m (72.5 m with the glide off), the
    truth inside its 3-sigma ellipse throughout the glide (its covariance carries the offset), and on the
    estimate again once the glide is over. The smoother iterates on that first fix: without it the next fixes
    disagree with the half-converged estimate and the monitor calls a spoof (8 fixes rejected)."""
    nav, out = _denial_run()
    t = np.array([o[0] for o in out])
    p, v = np.array([o[1] for o in out]), np.array([o[2] for o in out])
    step = np.linalg.norm(np.diff(p, axis=0) - v[:-1] * np.diff(t)[:, None], axis=1)
    assert step[t[1:] > 60].max() < 0.5, step[t[1:] > 60].max()
    glide = [o for o in out if "blending" in o[6]]
    assert glide and 70.0 <= glide[0][0] < 70.1 and glide[-1][0] < 70.0 + 1.5 * nav.cfg.gnss.readmit_blend_s
    nees = [float((o[5] - o[1])[:2] @ np.linalg.solve(o[3], (o[5] - o[1])[:2])) for o in glide]
    assert max(nees) <= 11.83, max(nees)  # chi-square(2) at 3 sigma
    after = [o for o in out if o[0] > glide[-1][0]]
    assert after and all(np.allclose(o[1], o[4]) for o in after)
    assert "gnss_rejected" not in nav.counters and not [e for e in nav.events if e["kind"].startswith("spoof")]
    _, jumpy = _denial_run(readmit_blend_s=0.0)
    tj = np.array([o[0] for o in jumpy])
    pj, vj = np.array([o[1] for o in jumpy]), np.array([o[2] for o in jumpy])
    assert (np.linalg.norm(np.diff(pj, axis=0) - vj[:-1] * np.diff(tj)[:, None], axis=1)).max() > 50.0



def test_the_barometer_gate_rejects_a_glitch_and_rejoins_a_lasting_change():
    from navfuse.fusion.baro_gate import BaroGate

    g = BaroGate(alpha=1e-4, rejoin_s=10.0)
    assert g.judge(0.0, 0.5, 1.0)[0] == "use"
    verdict, text = g.judge(1.0, 200.0, 1.0)
    assert verdict == "reject" and "left out from 1.0 s" in text
    assert g.judge(1.1, 200.0, 1.0) == ("reject", None)  # one event per run
    assert g.judge(1.2, 0.3, 1.0)[0] == "use"  # the glitch is over
    for t in np.arange(2.0, 11.9, 0.1):
        assert g.judge(float(t), 15.0, 1.0)[0] == "reject"
    assert g.judge(12.1, 15.0, 1.0)[0] == "rejoin"  # 10 s off: not a glitch


def test_the_barometer_model_is_real_over_any_height():
    """GTSAM's height model inverted: exact where it holds (a round trip), and a real, positive pressure beyond
    its 44.4 km end (it was a complex number there, a TypeError in the factor)."""
    from navfuse.fusion.smoother import pressure_kpa_for_height

    for h in (-500.0, 0.0, 1500.0, 30_000.0):
        n = pressure_kpa_for_height(h)
        assert (288.08 * (n / 101.29) ** (1 / 5.256) - 273.1 - 15.04) / -0.00649 == pytest.approx(h, abs=1e-6)
    for h in (44_500.0, 1e6):
        n = pressure_kpa_for_height(h)
        assert isinstance(n, float) and 0.0 < n < 1e-20


@pytest.mark.parametrize("make", [Ekf, Navigator], ids=["ekf", "navigator"])
def test_one_absurd_sample_never_moves_the_estimate(make):
    """An accelerometer sample of 1000 g and a fix with no altitude, mid-flight: each is refused and counted,
    and the track is the clean one (the EKF used to integrate the first into a 100 m/s jump)."""
    from navfuse.types import GnssFix

    recs, _ = circle_records(duration_s=60.0, imu_hz=100, gnss_hz=5)

    def run(records):
        est = make(NavigatorConfig(), frame=FRAME)
        return est, {round(s.t, 6): s.p_enu for r in records for s in est.step(r)}

    _, clean = run(recs)
    bad = [dataclasses.replace(r) for r in recs]
    imu = [i for i, r in enumerate(bad) if isinstance(r, ImuSample)]
    gnss = [i for i, r in enumerate(bad) if isinstance(r, GnssFix)]
    k = imu[len(imu) * 2 // 3]
    bad[k] = dataclasses.replace(bad[k], accel_mps2=np.array([9810.0, 0.0, 0.0]))
    j = gnss[len(gnss) * 2 // 3]
    bad[j] = dataclasses.replace(bad[j], alt_m=math.nan)
    est, damaged = run(bad)
    assert est.counters["imu_bad"] >= 1
    common = sorted(set(clean) & set(damaged))
    assert len(common) > 0.9 * len(clean)
    worst = max(float(np.linalg.norm(clean[t] - damaged[t])) for t in common)
    assert worst < 0.5, worst


def test_a_rollback_is_plausible_only_as_far_as_the_pull_explains():
    """The spoofer pulled the estimate by less than the GNSS was off: a dead reckoning further away than that
    plus three sigma is the IMU's own error (the px4log's 2.8 s probe, 23 m off a pull of 14 m), refused."""
    P = np.eye(2) * 1.0  # 1 m sigma each: 3 sqrt(2) = 4.24 m combined
    assert rollback_plausible([3.0, 0, 0], P, [0.0, 0, 0], P, pull_m=4.0)
    assert rollback_plausible([0.0, 8.2, 0], P, [0.0, 0, 0], P, pull_m=4.0)  # 8.2 <= 4 + 4.24
    assert not rollback_plausible([0.0, 8.3, 0], P, [0.0, 0, 0], P, pull_m=4.0)
    assert not rollback_plausible([23.0, 0, 0], P, [0.0, 0, 0], P, pull_m=14.0)
    assert rollback_plausible([23.0, 0, 0], np.eye(2) * 9.0, [0.0, 0, 0], P, pull_m=14.0)  # 14 + 3 sqrt(10) = 23.5


def _attitude_error_rad(R_est, R_true) -> np.ndarray:
    """The rotation vector of ``R_true^T R_est`` (the body-frame error, as the covariance's attitude block)."""
    import gtsam

    return np.asarray(gtsam.Rot3.Logmap(gtsam.Rot3(R_true.T @ R_est)))


def test_a_provisional_output_while_the_alignment_waits():
    """The circle's alignment starts the smoother after some seconds; before that, from 2 s after the first fix,
    the fit's state comes out once a second, flagged "aligning", and the truth is inside its 3-sigma: position
    and attitude (each axis); published only once the yaw is known to 20 deg (the output is usable, not a shrug)."""
    recs, sc = circle_records(duration_s=14.0)
    nav = Navigator(NavigatorConfig(), frame=FRAME)
    sols = [s for r in recs for s in nav.step(r)]
    init_t = next(e["t"] for e in nav.events if e["kind"] == "initialised")
    prov = [s for s in sols if "aligning" in s.flags]
    t_fix0 = next(r.t for r in recs if not isinstance(r, ImuSample))
    assert prov and prov[0].t <= t_fix0 + 4.5, (prov[0].t if prov else None, t_fix0)  # a 16 deg yaw sigma at 4 s
    assert init_t > prov[-1].t >= prov[0].t + 1.0  # more than one, all before the smoother starts
    assert all(s.t <= init_t for s in prov) and [s.t for s in sols] == sorted(s.t for s in sols)
    for s in prov:
        sig = np.sqrt(np.diag(s.covariance))
        e_p = s.p_enu - np.asarray(sc.pose(s.t).translation())
        e_R = _attitude_error_rad(s.R_enu_body, sc.pose(s.t).rotation().matrix())
        assert np.all(np.abs(e_p) < 3 * sig[3:6]), (s.t, e_p, sig[3:6])
        assert np.all(np.abs(e_R) < 3 * sig[:3]), (s.t, np.degrees(e_R), np.degrees(sig[:3]))
        assert float(e_R @ np.linalg.solve(s.covariance[:3, :3], e_R)) < 14.16  # chi-square(3) at 3 sigma
        assert np.degrees(sig[:3]).max() <= 21.0  # the 20 deg of the fit and the priors
        assert np.all(np.isfinite(s.lla))
    # Off: nothing until the smoother starts, and the smoother's outputs are the same either way.
    c = NavigatorConfig()
    quiet = Navigator(dataclasses.replace(c, align=dataclasses.replace(c.align, provisional_after_s=0.0)), frame=FRAME)
    later = [s for r in recs for s in quiet.step(r)]
    assert not any("aligning" in s.flags for s in later)
    same = [s for s in sols if "aligning" not in s.flags]
    assert len(same) == len(later) and np.allclose([s.p_enu for s in same], [s.p_enu for s in later])
