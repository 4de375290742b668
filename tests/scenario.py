"""Synthetic IMU + GNSS from GTSAM's own scenarios (exact kinematics), for the estimator tests."""
from __future__ import annotations

import numpy as np

from navfuse.geo import R_ENU_NED, LocalFrame, euler_zyx_to_R
from navfuse.types import GnssFix, ImuSample

FRAME = LocalFrame(47.0, 8.0, 500.0)


def circle_records(duration_s=60.0, imu_hz=200, gnss_hz=5, speed_mps=15.0, yaw_rate_radps=-0.1,
                   gnss_sigma_m=0.5, imu_noise=True, seed=3, static=False):
    """A vehicle on a circle (or still), its IMU (FRD) and GNSS fixes; returns (records, scenario)."""
    import gtsam

    R0 = R_ENU_NED @ euler_zyx_to_R(0.05, -0.03, 1.0)
    w = np.zeros(3) if static else np.array([0.0, 0.0, yaw_rate_radps])
    v = np.zeros(3) if static else np.array([speed_mps, 0.0, 0.0])
    sc = gtsam.ConstantTwistScenario(w, v, gtsam.Pose3(gtsam.Rot3(R0), gtsam.Point3(0, 0, 100)))
    params = gtsam.PreintegrationParams.MakeSharedU(9.80665)
    params.setAccelerometerCovariance(np.eye(3) * 2e-3**2)
    params.setGyroscopeCovariance(np.eye(3) * 1.7e-4**2)
    dt = 1.0 / imu_hz
    runner = gtsam.ScenarioRunner(sc, params, dt, gtsam.imuBias.ConstantBias())
    rng = np.random.default_rng(seed)
    recs = []
    every = imu_hz // gnss_hz
    for k in range(int(duration_s * imu_hz)):
        t = k * dt
        if imu_noise:
            acc, gyr = runner.measuredSpecificForce(t), runner.measuredAngularVelocity(t)
        else:
            acc, gyr = runner.actualSpecificForce(t), runner.actualAngularVelocity(t)
        recs.append(ImuSample(t, np.asarray(acc), np.asarray(gyr), "sim"))
        if k % every == 0:
            p = sc.pose(t).translation() + rng.normal(0.0, gnss_sigma_m, 3) * [1, 1, 1.5]
            lat, lon, alt = FRAME.enu_to_lla(p)
            v_ned = np.asarray(sc.velocity_n(t))[[1, 0, 2]] * [1, 1, -1]
            recs.append(GnssFix(t, float(lat), float(lon), float(alt), v_ned + rng.normal(0, 0.1, 3),
                                gnss_sigma_m, 1.5 * gnss_sigma_m, 3, 12, "sim", 0.1))
    return recs, sc
