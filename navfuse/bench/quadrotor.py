"""``navfuse bench quadrotor``: a real DJI Phantom 4 RTK flight, an Xsens DOT IMU, GNSS denied at the end.

Steps, all in one run:

1. The IMU-to-truth time offset, two ways: ours from the raw gyro (rate
   magnitude, averaged over the truth's 0.1 s step) against the truth's body
   rates; the reference from the Xsens's own attitude output (its Euler angles,
   differenced to rates) against the same truth. Both by
   :func:`navfuse.fusion.calib.time_offset`.
2. The mounting ``R_body_sensor`` (Wahba/Kabsch on the time-aligned rates).
3. The IMU re-timed and rotated into the body frame.
4. GNSS synthesised from the RTK truth: 5 Hz, 1.5 m sigma per horizontal axis
   (2.25 m vertical), velocity from the truth with 0.2 m/s noise, a fixed seed.
5. GNSS denied after ``deny_after`` s (default: the last 20 s).
6. The Navigator and the EKF baseline on the same records; horizontal error
   against the truth during the denial, growth every 5 s and at the end.
"""
from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Optional

import numpy as np

from navfuse.bench.spoof import HeldRecords, scored_run
from navfuse.fusion.calib import body_rates, mounting_rotation, time_offset
from navfuse.fusion.config import NavigatorConfig
from navfuse.fusion.ekf import Ekf
from navfuse.fusion.imu import IMU_GRADES
from navfuse.fusion.navigator import Navigator
from navfuse.geo import R_ENU_NED, R_to_euler_zyx, euler_zyx_to_R
from navfuse.io.datasets import read_quadrotor
from navfuse.report.metrics import interp_positions
from navfuse.types import GnssFix, ImuSample

GNSS_HZ = 5.0
GNSS_SIGMA_M = 1.5
GNSS_VEL_SIGMA_MPS = 0.2


def _moving_average(x: np.ndarray, n: int) -> np.ndarray:
    k = np.ones(n) / n
    return np.convolve(x, k, mode="same")


def calibrate(ds) -> dict:
    """Time offset (ours and the attitude-correlation reference) and mounting, from ``ds`` as read."""
    t_gt = np.array([r.t for r in ds.truth])
    R_gt = np.array([R_ENU_NED @ euler_zyx_to_R(*r.rpy_rad) for r in ds.truth])
    t_mid, w_ref = body_rates(t_gt, R_gt)
    t_imu = np.array([s.t for s in ds.imu])
    gyr = np.array([s.gyro_radps for s in ds.imu])
    n_avg = max(1, int(round(np.median(np.diff(t_gt)) / np.median(np.diff(t_imu)))))
    mag_gyro = _moving_average(np.linalg.norm(gyr, axis=1), n_avg)
    lag, ncc = time_offset(t_imu, mag_gyro, t_mid, np.linalg.norm(w_ref, axis=1))
    # Reference: the Xsens's own attitude (Euler X/Y/Z as roll/pitch/yaw of its frame) differenced.
    eul = np.array([a.rpy_rad for a in ds.attitude])
    R_x = np.array([euler_zyx_to_R(*e) for e in eul])
    t_xm, w_x = body_rates(t_imu, R_x)
    mag_x = _moving_average(np.linalg.norm(w_x, axis=1), n_avg)
    lag_ref, ncc_ref = time_offset(t_xm, mag_x, t_mid, np.linalg.norm(w_ref, axis=1))
    # Mounting: gyro (averaged per axis) at truth mid-times shifted by the lag.
    gyr_avg = np.stack([_moving_average(gyr[:, i], n_avg) for i in range(3)], axis=1)
    w_s = np.stack([np.interp(t_mid + lag, t_imu, gyr_avg[:, i]) for i in range(3)], axis=1)
    R_bs = mounting_rotation(w_s, w_ref)
    resid = w_ref - w_s @ R_bs.T
    return {"time_offset_s": lag, "time_offset_ncc": ncc, "time_offset_attitude_corr_s": lag_ref,
            "time_offset_attitude_ncc": ncc_ref, "R_body_sensor": R_bs,
            "mounting_residual_radps": float(np.sqrt(np.mean(resid**2)))}


def build_records(ds, cal: dict, deny_after: float, seed: int = 7) -> list:
    """IMU in the body frame on the truth clock, and synthesised GNSS up to ``deny_after``."""
    R_bs, lag = cal["R_body_sensor"], cal["time_offset_s"]
    recs = [ImuSample(s.t - lag, R_bs @ s.accel_mps2, R_bs @ s.gyro_radps, "imu_body") for s in ds.imu]
    t_gt = np.array([r.t for r in ds.truth])
    p_gt = ds.frame.lla_to_enu([r.lat_deg for r in ds.truth], [r.lon_deg for r in ds.truth],
                               [r.alt_m for r in ds.truth])
    v_gt = np.gradient(p_gt, t_gt, axis=0)
    rng = np.random.default_rng(seed)
    t = t_gt[0]
    while t <= min(t_gt[-1], deny_after):
        p = np.array([np.interp(t, t_gt, p_gt[:, i]) for i in range(3)])
        v = np.array([np.interp(t, t_gt, v_gt[:, i]) for i in range(3)])
        p_meas = p + rng.normal(0.0, GNSS_SIGMA_M, 3) * [1, 1, 1.5]
        v_meas = v + rng.normal(0.0, GNSS_VEL_SIGMA_MPS, 3)
        lat, lon, alt = ds.frame.enu_to_lla(p_meas)
        recs.append(GnssFix(float(t), lat, lon, alt, np.array([v_meas[1], v_meas[0], -v_meas[2]]), GNSS_SIGMA_M,
                            1.5 * GNSS_SIGMA_M, 3, 14, "synth_rtk", GNSS_VEL_SIGMA_MPS))
        t += 1.0 / GNSS_HZ
    recs.sort(key=lambda r: (r.t, 0 if isinstance(r, ImuSample) else 1))
    return recs


def _score(est, recs, ds, deny_after: float) -> dict:
    t_gt = np.array([r.t for r in ds.truth])
    p_gt = ds.frame.lla_to_enu([r.lat_deg for r in ds.truth], [r.lon_deg for r in ds.truth],
                               [r.alt_m for r in ds.truth])
    out_t, out_p, out_s = [], [], []
    for r in recs:
        for sol in est.step(r):
            out_t.append(sol.t)
            out_p.append(sol.p_enu)
            if sol.t > deny_after:
                out_s.append(sol)
    est.finish()
    out_t = np.array(out_t)
    out_p = np.array(out_p)
    ok = (t_gt >= out_t[0]) & (t_gt <= out_t[-1])
    est_at = interp_positions(out_t, out_p, t_gt[ok])[:, :2]
    err = np.hypot(*(est_at - p_gt[ok, :2]).T)
    tt = t_gt[ok]
    before = err[tt <= deny_after]
    growth = {}
    for d in (5, 10, 15, 20):
        sel = np.abs(tt - (deny_after + d)) < 0.06
        if sel.any():
            growth[str(d)] = round(float(err[sel][0]), 3)
    # Honesty: how often the truth is inside the 3-sigma horizontal envelope during the denial.
    inside = []
    for sol in out_s[::12]:
        k = np.searchsorted(t_gt, sol.t)
        if 0 < k < len(t_gt):
            e = sol.p_enu[:2] - interp_positions(t_gt, p_gt, np.array([sol.t]))[0, :2]
            P = sol.covariance[3:5, 3:5]
            inside.append(float(e @ np.linalg.solve(P, e)) < 11.83)  # chi2(2) at 3 sigma
    return {"first_output_s": round(float(out_t[0] - t_gt[0]), 2),
            "final_horizontal_error_m": round(float(err[-1]), 3),
            "rmse_before_denial_m": round(float(np.sqrt(np.mean(before**2))), 3) if len(before) else None,
            "error_after_denial_m": growth,
            "max_error_in_denial_m": round(float(err[tt > deny_after].max()), 3) if (tt > deny_after).any() else None,
            "truth_inside_3sigma_fraction": round(float(np.mean(inside)), 3) if inside else None}


def quadrotor_config() -> NavigatorConfig:
    """Consumer MEMS noise; a 1 m/s^2 accelerometer-bias prior: over this flight the Xsens DOTs'
    mean specific-force norm is 10.5 and 11.0 m/s^2 where gravity is 9.8 (uncalibrated parts).
    No course fallback (the default): a multirotor flies sideways."""
    imu = replace(IMU_GRADES["consumer"], accel_bias_prior_mps2=1.0)
    # A 56 s flight: start on a 15-degree yaw rather than wait for a 5-degree one.
    return NavigatorConfig.flat(imu=imu, align_max_yaw_sigma_deg=15.0)


def run_quadrotor(gt_csv, imu_csv, deny_after=None, seed: int = 7) -> dict:

    ds = read_quadrotor(gt_csv, imu_csv)
    cal = calibrate(ds)
    t_end = ds.truth[-1].t
    deny = t_end - 20.0 if deny_after is None else float(deny_after)
    recs = build_records(ds, cal, deny, seed)
    rpy = np.degrees(R_to_euler_zyx(cal["R_body_sensor"]))
    result = {
        "data": f"{imu_csv} with {gt_csv}",
        "time_offset_s": round(cal["time_offset_s"], 4),
        "time_offset_attitude_corr_s": round(cal["time_offset_attitude_corr_s"], 4),
        "time_offset_difference_s": round(abs(cal["time_offset_s"] - cal["time_offset_attitude_corr_s"]), 4),
        "time_offset_ncc": round(cal["time_offset_ncc"], 3),
        "mounting_rpy_deg": [round(float(a), 2) for a in rpy],
        "mounting_residual_radps": round(cal["mounting_residual_radps"], 4),
        "gnss": {"rate_hz": GNSS_HZ, "sigma_m": GNSS_SIGMA_M, "seed": seed},
        "deny_after_s": round(deny, 3), "denied_s": round(t_end - deny, 3),
        "navfuse": _score(Navigator(quadrotor_config(), frame=ds.frame), recs, ds, deny),
        "ekf": _score(Ekf(quadrotor_config(), frame=ds.frame), recs, ds, deny),
    }
    return result


__all__ = ["run_quadrotor", "calibrate", "build_records"]


def quadrotor_scored_run(imu_csv, scenario: Optional[str], settings: Optional[dict] = None,
                         dr_bound: bool = False) -> dict:
    """One campaign run on a quadrotor path (:func:`navfuse.bench.spoof.scored_run`): its IMU file beside its
    ``*_GT.csv``, the GNSS synthesised around the RTK truth (:func:`build_records`), :func:`quadrotor_config`."""
    imu_csv = Path(imu_csv)
    gt = imu_csv.with_name(imu_csv.name.split("_IMU_")[0] + "_GT.csv")
    ds = read_quadrotor(gt, imu_csv)
    recs = build_records(ds, calibrate(ds), deny_after=math.inf)
    held = HeldRecords(recs, ds.frame)
    return scored_run(held, [r for r in recs if isinstance(r, GnssFix)], lambda ekf: quadrotor_config(), scenario,
                      settings, dr_bound, "RTK truth (the synthesised GNSS's centre)")

