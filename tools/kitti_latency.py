#!/usr/bin/env python3
"""Is a GNSS latency observable on KITTI? The track's course against the gyro's yaw, shifted.

A car's course over ground is its heading, so between fixes ``k`` and ``k + 1``
(at the midpoints ``t_m`` of consecutive fix pairs) the course change equals
the yaw integrated from the gyro over the same span. Fixes ``d`` late report
the course ``d`` earlier: the residual

    r_k(d) = dcourse_k - int_{t_m,k - d}^{t_m,k+1 - d} omega_up dt

is least at the latency. Spans above 5 m/s and under 1.5 s only (the course is
noise when standing). The standard error is from the cost's curvature at its
minimum: ``se^2 = 2 s^2 / (n C'')``, ``s^2`` the residual's mean square and
``C''`` the second difference of the cost over +-0.05 s. Measured on KITTI's
own fixes and on them made 0.2 and 0.5 s late (the timestamps moved).

    python tools/kitti_latency.py
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from navfuse.io.datasets import read_kitti  # noqa: E402

GRID_S = np.arange(-1.0, 1.0001, 0.01)


def latency_fit(t_fix: np.ndarray, en: np.ndarray, t_imu: np.ndarray, yaw_up_rad: np.ndarray) -> tuple:
    """``(latency_s, se_s, spans, rms_rad)`` (module doc); ``yaw_up_rad`` the gyro's yaw integrated at ``t_imu``."""
    d = np.diff(en, axis=0)
    speed = np.hypot(*d.T) / np.diff(t_fix)
    course = np.arctan2(d[:, 1], d[:, 0])
    t_mid = 0.5 * (t_fix[1:] + t_fix[:-1])
    dcourse = np.angle(np.exp(1j * np.diff(course)))
    ok = (speed[1:] > 5.0) & (speed[:-1] > 5.0) & (np.diff(t_mid) < 1.5)
    a, b = t_mid[:-1][ok], t_mid[1:][ok]
    cost = np.array([np.mean((dcourse[ok] - (np.interp(b - g, t_imu, yaw_up_rad) - np.interp(a - g, t_imu, yaw_up_rad)))
                             ** 2) for g in GRID_S])
    k = int(np.argmin(cost))
    lo, hi = max(k - 5, 0), min(k + 5, len(GRID_S) - 1)
    curvature = (cost[hi] - 2.0 * cost[k] + cost[lo]) / 0.05 ** 2
    se = float(np.sqrt(2.0 * cost[k] / (ok.sum() * curvature))) if curvature > 0 else float("nan")
    return float(GRID_S[k]), se, int(ok.sum()), float(np.sqrt(cost[k]))


def main() -> int:
    ds = read_kitti()
    t_imu = np.array([r.t for r in ds.imu])
    omega_up = -np.array([r.gyro_radps[2] for r in ds.imu])  # FRD: z is down
    yaw = np.concatenate([[0.0], np.cumsum(0.5 * (omega_up[1:] + omega_up[:-1]) * np.diff(t_imu))])
    t_fix = np.array([r.t for r in ds.gnss])
    en = np.array([ds.frame.lla_to_enu(r.lat_deg, r.lon_deg, r.alt_m)[:2] for r in ds.gnss])
    for late_s in (0.0, 0.2, 0.5):
        lat, se, n, rms = latency_fit(t_fix + late_s, en, t_imu, yaw)
        print(f"fixes {late_s:.1f} s late: latency {lat:+.2f} s (se {se:.3f} s) from {n} spans, "
              f"residual {rms * 1e3:.1f} mrad rms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
