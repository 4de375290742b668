"""Synthetic IMU + GNSS for the estimator tests (GTSAM's exact scenarios, see navfuse.sim.scenario)."""
from __future__ import annotations

from navfuse.sim.scenario import DEFAULT_FRAME, iter_records, twist_scenario

FRAME = DEFAULT_FRAME


def circle_records(duration_s=60.0, imu_hz=200, gnss_hz=5, speed_mps=15.0, yaw_rate_radps=-0.1,
                   gnss_sigma_m=0.5, imu_noise=True, seed=3, static=False, gnss_shared=None, mag_hz=0):
    """A vehicle on a circle (or still), its IMU (FRD) and GNSS fixes; returns (records, scenario).
    ``gnss_shared = (sigma_m, tau_s)``: the fixes share a Gauss-Markov error too (navfuse.sim.scenario)."""
    sc, runner = twist_scenario(speed_mps, yaw_rate_radps, static, imu_hz=imu_hz)
    recs = list(iter_records(sc, runner, duration_s, imu_hz, gnss_hz, gnss_sigma_m, imu_noise, seed, FRAME,
                             gnss_shared=gnss_shared, mag_hz=mag_hz))
    return recs, sc
