#!/usr/bin/env python3
"""KITTI diagnostics behind the every-10 figures in docs/BENCHMARKS.md.

1. Dead reckoning from *batch-smoothed* states: the Navigator with 1 Hz GPS and
   an unbounded lag (every fix, past and future, informs every state); from
   each smoothed keyframe at a GPS time, the IMU alone predicts the position
   9 s later, compared with the GPS fix there. What even near-perfect states
   give, i.e. the IMU's own quality.
2. The causal optimum without the car prior: GPS 1 fix in 10, a full-batch
   Levenberg-Marquardt smoother (``smoother="batch"``, lag 1000 s), scored
   online like the benchmark. Equal to the iSAM2 figure means the solver is
   not the limit.

    python tools/kitti_diagnostics.py
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from navfuse.bench.kitti import kitti_config  # noqa: E402
from navfuse.bench.online import run_online, summarize_online  # noqa: E402
from navfuse.fusion.imu import preint_params  # noqa: E402
from navfuse.fusion.navigator import Navigator  # noqa: E402
from navfuse.fusion.smoother import B, V, X  # noqa: E402
from navfuse.io.datasets import read_kitti  # noqa: E402


def dr_from_smoothed(ds, horizon_fixes: int = 9) -> dict:
    """With the metadata file's IMU noise (trusting the IMU most gives the best smoothed biases)."""
    import gtsam

    from navfuse.fusion.imu import IMU_GRADES

    cfg = kitti_config(nonholonomic=False)
    cfg.imu = IMU_GRADES["kitti"]
    cfg.smoother.lag_s = 1e6
    nav = Navigator(cfg, frame=ds.frame)
    for r in ds.stream():
        nav.step(r)
    est = nav._graph.smoother.sm.calculateEstimate()
    key_t = {k: v[0] for k, v in nav._estimate_cache.items() if isinstance(v, tuple)}
    gt = np.array([g.t for g in ds.gnss])
    gp = ds.frame.lla_to_enu([g.lat_deg for g in ds.gnss], [g.lon_deg for g in ds.gnss], [g.alt_m for g in ds.gnss])
    it = np.array([s.t for s in ds.imu])
    ia = np.array([s.accel_mps2 for s in ds.imu])
    iw = np.array([s.gyro_radps for s in ds.imu])
    params = preint_params(cfg.imu)
    errs = []
    for k, t0 in sorted(key_t.items()):
        j = int(np.searchsorted(gt, t0 - 1e-6))
        if j + horizon_fixes >= len(gt) or abs(gt[j] - t0) > 1e-6 or not est.exists(X(k)):
            continue
        pose, vel, bias = est.atPose3(X(k)), est.atVector(V(k)), est.atConstantBias(B(k))
        pim = gtsam.PreintegratedCombinedMeasurements(params, bias)
        t_end, tc = gt[j + horizon_fixes], t0
        i = int(np.searchsorted(it, t0, side="right"))
        while i < len(it) and it[i] <= t_end:
            pim.integrateMeasurement(ia[i], iw[i], it[i] - tc)
            tc = it[i]
            i += 1
        if t_end > tc and i < len(it):
            pim.integrateMeasurement(ia[i], iw[i], t_end - tc)
        p = pim.predict(gtsam.NavState(pose, vel), bias).position()
        errs.append(float(np.hypot(*(np.asarray(p) - gp[j + horizon_fixes])[:2])))
    e = np.array(errs)
    return {"n": int(len(e)), "rmse_m": round(float(np.sqrt(np.mean(e**2))), 3), "median_m": round(float(np.median(e)), 3)}


def causal_batch(ds) -> dict:
    cfg = kitti_config(nonholonomic=False)
    cfg.smoother, cfg.smoother.lag_s = "batch", 1000.0
    nav = Navigator(cfg, frame=ds.frame)
    res = run_online(nav, ds.stream(), lambda g: ds.frame.lla_to_enu(g.lat_deg, g.lon_deg, g.alt_m), 10)
    s = summarize_online(res, nav.update_ms)
    return {k: s[k] for k in ("online_heldout_rmse_m", "online_heldout_median_m")}


def main() -> int:
    ds = read_kitti()
    print("dead reckoning 9 s from batch-smoothed states:", dr_from_smoothed(ds))
    print("causal full-batch LM, GPS 1 in 10, no car prior:", causal_batch(ds))
    return 0


if __name__ == "__main__":
    sys.exit(main())
