"""``navfuse bench kitti``: real KITTI IMU + GPS from the gtsam wheel; GPS used 1 fix in N, the rest held out.

Three estimators run in the same process on the same data, so their ratios hold
on a loaded machine: navfuse's Navigator, the EKF baseline, and the logic of
GTSAM's own ``IMUKittiExampleGPS.py`` (ISAM2, an ``ImuFactor`` per GPS
interval, a bias ``BetweenFactor`` whose sigma grows with the square root of the
number of IMU samples so far, GPS as a pose prior with zero rotation precision,
identity initial rotation; QR factorisation, since Cholesky fails on this data
with an indeterminant system).

The data set's profile (:func:`kitti_config`), and why (the figures behind
each choice: docs/BENCHMARKS.md, "Why the KITTI profile"):

* GPS sigma 0.05 m: KITTI's OXTS RT3003 is an RTK-grade GNSS/INS (about 2 cm);
* IMU noise inflated over the metadata file's figures (accel 0.3 m/s^2/rtHz,
  gyro 5e-3 rad/s/rtHz, bias walks 1e-3 and 1e-5): a car's vibration and
  unmodelled errors (turns above all) are not white sensor noise, and an
  integrity monitor needs a dead reckoning whose 3-sigma holds the truth;
* gyro noise growing with the turn rate, 0.07 /rtHz (``gyro_rate_noise_rthz``):
  scale-factor and misalignment errors make the 1 s predictions miss most in
  turns;
* a non-holonomic prior (no sideways or vertical body velocity, 0.05 m/s):
  KITTI is a car. Aircraft profiles leave it off.

The IMU file papers over eight dropouts of the OXTS unit (1.5 s each, three
of them in turns) with linear interpolation. The reader marks those samples
``filled`` and both estimators integrate them with the fill noise of
:class:`NavigatorConfig` (its defaults; measured on these eight, see
:func:`navfuse.fusion.config.fill_noise`); the alignment window never spans
them. Unmarked, the twin dropouts at 305-309 s alone cost 27 m in the
following 10 s at GPS every 10.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from navfuse.bench.online import OnlineResult, heldout_rmse_at, rmse, run_online, summarize_online
from navfuse.bench.spoof import clean_run, run_attack, scored_run
from navfuse.fusion.config import NavigatorConfig
from navfuse.fusion.ekf import Ekf
from navfuse.fusion.imu import ImuNoise
from navfuse.fusion.navigator import Navigator
from navfuse.io.datasets import read_kitti
from navfuse.report.metrics import interp_positions
from navfuse.stats import chi2_threshold


def kitti_config(nonholonomic: bool = True) -> NavigatorConfig:
    return NavigatorConfig.flat(
        imu=ImuNoise(0.3, 5e-3, 1e-3, 1e-5, 1e-4, 0.1, 5e-3, gyro_rate_noise_rthz=0.07),
        gnss_h_sigma_default_m=0.05, gnss_v_sigma_default_m=0.1,
        gnss_h_sigma_floor_m=0.02, gnss_v_sigma_floor_m=0.02,
        nonholonomic_sigma_mps=0.05 if nonholonomic else None,
        align_course_fallback=True, align_max_yaw_sigma_deg=5.0,  # a car: its course is its heading
    )


def _smoothed_heldout(smoothed, ds, truth, gps_every) -> float | None:
    if not smoothed:
        return None
    ts = np.array([s[0] for s in smoothed])
    ps = np.array([s[1] for s in smoothed])
    order = np.argsort(ts)
    ts, ps = ts[order], ps[order]
    held = [g for i, g in enumerate(ds.gnss) if i % gps_every and ts[0] <= g.t <= ts[-1]]
    if not held:
        return None
    p = interp_positions(ts, ps, np.array([g.t for g in held]))
    errs = [np.hypot(*(pi - truth(g))[:2]) for pi, g in zip(p, held)]
    return round(rmse(errs), 3) if errs else None


def gtsam_example(ds, gps_every: int, score_times=None) -> dict:
    """GTSAM's IMUKittiExampleGPS logic, scored online like the others (prediction before each fix).

    ``score_times``: also score it on these fixes only (navfuse's, which starts later).
    """
    import time

    import gtsam
    from gtsam.symbol_shorthand import B, V, X

    meta = ds.meta
    p, isam = _example_solver(meta)
    gps_t, gps_p, imu_t, imu_a, imu_w, imu_dt = _example_arrays(ds)
    first = 1
    pose = gtsam.Pose3(gtsam.Rot3(), gps_p[first])
    vel = np.zeros(3)
    bias = gtsam.imuBias.ConstantBias()
    noise_gps = gtsam.noiseModel.Diagonal.Precisions(np.r_[np.zeros(3), np.full(3, 1.0 / 0.07)])
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    res = OnlineResult()
    update_ms = []
    j, count, updated, t_last_used, failure = 0, 0, False, None, None
    t0 = time.perf_counter()
    for i in range(first, len(gps_t)):
        t = gps_t[i]
        if i == first:
            _example_priors(graph, values, i, pose, vel, bias)
            t_last_used = t
            continue
        pim = gtsam.PreintegratedImuMeasurements(p, bias)
        while j < len(imu_t) and imu_t[j] <= t:
            if imu_t[j] >= gps_t[i - 1] and imu_dt[j] > 0:
                pim.integrateMeasurement(imu_a[j], imu_w[j], imu_dt[j])
                count += 1
            j += 1
        if updated:  # online: the prediction from the latest estimate, before fix i
            pred = pim.predict(gtsam.NavState(pose, vel), bias)
            res.t.append(t)
            res.err_h_m.append(float(np.hypot(*(pred.position() - gps_p[i])[:2])))
            res.held_out.append(i % gps_every != 0)
            res.since_fix_s.append(t - t_last_used)
        graph.push_back(gtsam.ImuFactor(X(i - 1), V(i - 1), X(i), V(i), B(i - 1), pim))
        sb = np.sqrt(count) * np.r_[np.full(3, meta["AccelerometerBiasSigma"]), np.full(3, meta["GyroscopeBiasSigma"])]
        graph.push_back(gtsam.BetweenFactorConstantBias(B(i - 1), B(i), gtsam.imuBias.ConstantBias(),
                                                        gtsam.noiseModel.Diagonal.Sigmas(sb)))
        if i % gps_every == 0:
            gps_pose = gtsam.Pose3(pose.rotation(), gps_p[i])
            graph.addPriorPose3(X(i), gps_pose, noise_gps)
            values.insert(X(i), gps_pose)
            t_last_used = t
        else:
            values.insert(X(i), pose)
        values.insert(V(i), vel)
        values.insert(B(i), bias)
        if i > first + 2 * gps_every:
            u0 = time.perf_counter()
            try:
                isam.update(graph, values)
                est = isam.calculateEstimate()
            except RuntimeError as e:  # the example has no recovery: it stops here
                failure = f"{str(e).strip().splitlines()[0]} at t = {t - gps_t[0]:.1f} s (fix {i})"
                break
            update_ms.append((time.perf_counter() - u0) * 1e3)
            graph.resize(0)
            values.clear()
            pose, vel, bias = est.atPose3(X(i)), est.atVector(V(i)), est.atConstantBias(B(i))
            updated = True
    res.wall_s = time.perf_counter() - t0
    res.data_s = float(gps_t[-1] - gps_t[first])
    out = summarize_online(res, update_ms)
    if score_times is not None:
        out["online_heldout_rmse_on_navfuse_fixes_m"] = heldout_rmse_at(res, score_times)
    out["failed"] = failure
    errs = []
    if failure is None:
        est = isam.calculateEstimate()
        errs = [np.hypot(*(est.atPose3(X(i)).translation() - gps_p[i])[:2])
                for i in range(first + 1, len(gps_t)) if i % gps_every != 0 and est.exists(X(i))]
    out["smoothed_heldout_rmse_m"] = round(rmse(errs), 3) if errs else None
    return out


def _example_priors(graph, values, i: int, pose, vel, bias) -> None:
    """The example's first state: position known, attitude free, velocity almost free, biases near zero."""
    import gtsam
    from gtsam.symbol_shorthand import B, V, X

    values.insert(X(i), pose)
    values.insert(V(i), vel)
    values.insert(B(i), bias)
    graph.addPriorPose3(X(i), pose, gtsam.noiseModel.Diagonal.Precisions(np.r_[np.zeros(3), np.ones(3)]))
    graph.addPriorVector(V(i), vel, gtsam.noiseModel.Isotropic.Sigma(3, 1000.0))
    graph.addPriorConstantBias(B(i), bias, gtsam.noiseModel.Diagonal.Sigmas(np.r_[np.full(3, 0.1), np.full(3, 5e-5)]))


def _example_solver(meta: dict):
    """The example's preintegration parameters (gravity 9.8, the metadata's sigmas) and its ISAM2 (QR)."""
    import gtsam

    p = gtsam.PreintegrationParams.MakeSharedU(9.8)
    p.setAccelerometerCovariance(np.eye(3) * meta["AccelerometerSigma"] ** 2)
    p.setGyroscopeCovariance(np.eye(3) * meta["GyroscopeSigma"] ** 2)
    p.setIntegrationCovariance(np.eye(3) * meta["IntegrationSigma"] ** 2)
    params = gtsam.ISAM2Params()
    params.setFactorization("QR")
    params.relinearizeSkip = 10
    return p, gtsam.ISAM2(params)


def _example_arrays(ds):
    """GPS times and ENU positions; IMU times, accelerations, rates (in the file's FLU, as the example reads
    them: our records are FRD) and intervals."""
    gps_t = np.array([g.t for g in ds.gnss])
    gps_p = ds.frame.lla_to_enu([g.lat_deg for g in ds.gnss], [g.lon_deg for g in ds.gnss], [g.alt_m for g in ds.gnss])
    imu_t = np.array([s.t for s in ds.imu])
    flu = np.array([1.0, -1.0, -1.0])
    imu_a = np.array([s.accel_mps2 for s in ds.imu]) * flu
    imu_w = np.array([s.gyro_radps for s in ds.imu]) * flu
    return gps_t, gps_p, imu_t, imu_a, imu_w, np.r_[0.0, np.diff(imu_t)]


def run_kitti_spoof(specs: list[str], gate_nis: Optional[float] = None, progress=None,
                    horizon_s: Optional[float] = None, ekf: bool = True) -> dict:
    """``bench kitti --spoof SPEC ...``: each attack scored with every estimator (:mod:`navfuse.bench.spoof`).

    ``gate_nis``: the EKF baseline's gate, by default the monitor's (chi-square 2 dof at 1e-4).
    ``horizon_s``: each attack's runs stop this long after its end (None: the whole drive).
    ``ekf``: whether the EKF baseline runs too.
    """
    ds = read_kitti()
    if gate_nis is None:
        gate_nis = chi2_threshold(2, 1e-4)

    def make_nav(integrity: bool) -> Navigator:
        cfg = kitti_config()
        cfg.integrity = integrity
        return Navigator(cfg, frame=ds.frame)

    def make_ekf() -> Ekf:
        return Ekf(kitti_config(nonholonomic=False), frame=ds.frame, gate_nis=gate_nis)

    truth = list(ds.gnss)
    out: dict = {"gps_every": 1, "data": "KITTI (gtsam wheel): IMU 100 Hz, GPS 1 Hz, 470 s; truth = the clean GPS"}
    out.update(clean_run(ds, make_nav, truth))
    out["attacks"] = []
    for spec in specs:
        out["attacks"].append(run_attack(ds, spec, make_nav, make_ekf if ekf else None, truth, horizon_s))
        if progress is not None:
            progress(out["attacks"][-1])
    return out


def run_kitti(gps_every: int = 1, estimators=("navfuse", "ekf", "gtsam_example")) -> dict:

    ds = read_kitti()

    def truth(g):
        return ds.frame.lla_to_enu(g.lat_deg, g.lon_deg, g.alt_m)

    out: dict = {"gps_every": gps_every, "data": "KITTI (gtsam wheel): IMU 100 Hz, GPS 1 Hz, 470 s",
                 "imu_filled_samples": ds.meta["imu_filled"]}
    scored = None
    if "navfuse" in estimators:
        nav = Navigator(kitti_config(), frame=ds.frame)
        res = run_online(nav, ds.stream(), truth, gps_every)
        out.update(summarize_online(res, nav.update_ms))
        out["first_scored_s"] = round(res.t[0] - ds.stream_start(), 2) if res.t else None
        scored = res.t
        out["smoothed_heldout_rmse_m"] = _smoothed_heldout(nav.drain_smoothed(), ds, truth, gps_every)
        out["events"] = nav.events
        out["counters"] = nav.counters
    out["baselines"] = {}
    if "ekf" in estimators:
        ekf = Ekf(kitti_config(nonholonomic=False), frame=ds.frame)
        res = run_online(ekf, ds.stream(), truth, gps_every)
        out["baselines"]["ekf"] = summarize_online(res, ekf.update_ms)
        if scored is not None:
            out["baselines"]["ekf"]["online_heldout_rmse_on_navfuse_fixes_m"] = heldout_rmse_at(res, scored)
    if "gtsam_example" in estimators:
        out["baselines"]["gtsam_example"] = gtsam_example(ds, gps_every, scored)
    return out


def kitti_scored_run(scenario: Optional[str], settings: Optional[dict] = None, dr_bound: bool = False) -> dict:
    """One campaign run on KITTI (:func:`navfuse.bench.spoof.scored_run`): the data set's profile
    (:func:`kitti_config`; the EKF's without the car prior), truth = the clean GPS."""
    ds = read_kitti()
    return scored_run(ds, list(ds.gnss), lambda ekf: kitti_config(nonholonomic=not ekf), scenario, settings,
                      dr_bound, "KITTI clean GPS (OXTS RTK)")
