"""Exact-kinematics flights from GTSAM's scenarios, as IMU and GNSS records (tests, long-run benchmark).

A ``ConstantTwistScenario`` moves at a constant body-frame twist: a circle at
``speed_mps`` turning at ``yaw_rate_radps`` (or standing still). GTSAM's
``ScenarioRunner`` gives its specific force and angular rate in the body frame
(FRD here, the navigation frame ENU with gravity -U), exact or with the
noise densities given; GNSS fixes are the true position plus seeded Gaussian
noise (1.5x on the vertical), converted to geodetic through ``frame``.
The full simulator (terrain, camera, MAVLink logs) is a later issue; this is
its smallest, exact case.
"""
from __future__ import annotations

import math
from typing import Iterator, Optional

import numpy as np

from navfuse.geo import R_ENU_NED, LocalFrame, euler_zyx_to_R
from navfuse.fusion.magnetic import DEFAULT_YEAR, earth_field
from navfuse.types import GnssFix, ImuSample, MagSample

DEFAULT_FRAME = LocalFrame(47.0, 8.0, 500.0)


def twist_scenario(speed_mps: float = 15.0, yaw_rate_radps: float = -0.1, static: bool = False,
                   rpy0_rad=(0.05, -0.03, 1.0), accel_noise: float = 2e-3, gyro_noise: float = 1.7e-4,
                   imu_hz: int = 200):
    """``(scenario, runner)``: a circle (or a still vehicle) and its IMU with the given noise densities."""
    import gtsam

    R0 = R_ENU_NED @ euler_zyx_to_R(*rpy0_rad)
    w = np.zeros(3) if static else np.array([0.0, 0.0, yaw_rate_radps])
    v = np.zeros(3) if static else np.array([speed_mps, 0.0, 0.0])
    sc = gtsam.ConstantTwistScenario(w, v, gtsam.Pose3(gtsam.Rot3(R0), gtsam.Point3(0, 0, 100)))
    params = gtsam.PreintegrationParams.MakeSharedU(9.80665)
    params.setAccelerometerCovariance(np.eye(3) * accel_noise**2)
    params.setGyroscopeCovariance(np.eye(3) * gyro_noise**2)
    return sc, gtsam.ScenarioRunner(sc, params, 1.0 / imu_hz, gtsam.imuBias.ConstantBias())


def iter_records(sc, runner, duration_s: float, imu_hz: int = 200, gnss_hz: int = 5, gnss_sigma_m: float = 0.5,
                 imu_noise: bool = True, seed: int = 3, frame: Optional[LocalFrame] = None,
                 gnss_velocity: bool = True, gnss_shared: Optional[tuple] = None, mag_hz: int = 0) -> Iterator:
    """IMU samples and GNSS fixes in time order, generated lazily.

    The fixes' error is white, ``gnss_sigma_m`` per axis (vertical 1.5 x); ``gnss_shared = (sigma_m, tau_s)``
    adds a first-order Gauss-Markov error shared by consecutive fixes, and the fix reports the total
    (``h_acc = hypot(sigma_m, gnss_sigma_m)``), as a receiver does. ``mag_hz``: magnetometer samples too,
    the World Magnetic Model's field at the frame's origin (its newest model at its epoch, as for a log with no
    date) in the body frame, in gauss, with 2 mG of noise.
    """
    frame = frame or DEFAULT_FRAME
    rng = np.random.default_rng(seed)
    dt = 1.0 / imu_hz
    every = imu_hz // gnss_hz
    shared, h_acc = np.zeros(3), gnss_sigma_m
    if gnss_shared is not None:
        sb, tau = gnss_shared
        phi = math.exp(-every * dt / tau)
        shared = rng.normal(0.0, sb, 3)
        h_acc = math.hypot(sb, gnss_sigma_m)
    if mag_hz:
        dec, inc, total_nt, _ = earth_field(frame.lat0_deg, frame.lon0_deg, frame.alt0_m, DEFAULT_YEAR)
        h = total_nt * 1e-5 * math.cos(inc)  # gauss
        m_enu = R_ENU_NED @ np.array([h * math.cos(dec), h * math.sin(dec), total_nt * 1e-5 * math.sin(inc)])
        mag_every = max(imu_hz // mag_hz, 1)
    for k in range(int(duration_s * imu_hz)):
        t = k * dt
        if imu_noise:
            acc, gyr = runner.measuredSpecificForce(t), runner.measuredAngularVelocity(t)
        else:
            acc, gyr = runner.actualSpecificForce(t), runner.actualAngularVelocity(t)
        yield ImuSample(t, np.asarray(acc), np.asarray(gyr), "sim")
        if mag_hz and k % mag_every == 0:
            R = sc.pose(t).rotation().matrix()
            yield MagSample(t, R.T @ m_enu + rng.normal(0.0, 0.002, 3), "sim")
        if k % every == 0:
            if gnss_shared is not None:
                shared = phi * shared + rng.normal(0.0, sb * math.sqrt(1.0 - phi * phi), 3)
            p = np.asarray(sc.pose(t).translation()) + (rng.normal(0.0, gnss_sigma_m, 3) + shared) * [1, 1, 1.5]
            lat, lon, alt = frame.enu_to_lla(p)
            v_ned = None
            if gnss_velocity:
                v_ned = np.asarray(sc.velocity_n(t))[[1, 0, 2]] * [1, 1, -1] + rng.normal(0, 0.1, 3)
            yield GnssFix(t, float(lat), float(lon), float(alt), v_ned, h_acc, 1.5 * h_acc, 3, 12,
                          "sim", 0.1 if gnss_velocity else None)
