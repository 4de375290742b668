"""Synthetic IMU + GNSS for the estimator tests (GTSAM's exact scenarios, see navfuse.sim.scenario)."""
from __future__ import annotations

import numpy as np

from navfuse.geo import R_ENU_NED, euler_zyx_to_R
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


class Wobble:
    """A circle flown with the attitude wobbling about every axis (roll and pitch within 23 deg), so a
    magnetometer sees the field from all sides: ``R(t) = Rz(yaw0 + w t) Ry(0.3 sin 0.23 t) Rx(0.4 sin 0.31 t)``
    (ENU from FRD as the scenarios), ``p(t)`` a 120 m circle at 10 m/s. Duck-types GTSAM's Scenario (``pose``,
    ``velocity_n``) and ScenarioRunner (the IMU by central differences, exact to O(h^2) with h = 1 ms; white
    noise of the twist scenarios' densities at 200 Hz in the measured readings) for ``iter_records``."""

    G = np.array([0.0, 0.0, -9.80665])

    def __init__(self, seed: int = 4, imu_hz: int = 200, h: float = 1e-3):
        self.rng, self.h = np.random.default_rng(seed), h
        self.sig_a, self.sig_g = 2e-3 * np.sqrt(imu_hz), 1.7e-4 * np.sqrt(imu_hz)

    def R(self, t):
        return R_ENU_NED @ euler_zyx_to_R(0.4 * np.sin(0.31 * t), 0.3 * np.sin(0.23 * t), 1.0 - t / 12.0)

    def p(self, t):
        return np.array([120.0 * np.cos(t / 12.0), 120.0 * np.sin(t / 12.0), 100.0])

    def pose(self, t):
        import gtsam

        return gtsam.Pose3(gtsam.Rot3(self.R(t)), gtsam.Point3(*self.p(t)))

    def velocity_n(self, t):
        return (self.p(t + self.h) - self.p(t - self.h)) / (2 * self.h)

    def actualAngularVelocity(self, t):
        W = self.R(t).T @ (self.R(t + self.h) - self.R(t - self.h)) / (2 * self.h)
        return np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]]) / 2

    def actualSpecificForce(self, t):
        a = (self.p(t + self.h) - 2 * self.p(t) + self.p(t - self.h)) / self.h ** 2
        return self.R(t).T @ (a - self.G)

    def measuredAngularVelocity(self, t):
        return self.actualAngularVelocity(t) + self.rng.normal(0.0, self.sig_g, 3)

    def measuredSpecificForce(self, t):
        return self.actualSpecificForce(t) + self.rng.normal(0.0, self.sig_a, 3)


def wobble_records(duration_s=120.0, mag_hz=10, seed=4, imu_hz=200):
    """The :class:`Wobble` flight's IMU, GNSS (0.5 m, 5 Hz) and magnetometer; returns (records, scenario)."""
    w = Wobble(seed, imu_hz)
    return list(iter_records(w, w, duration_s, imu_hz, frame=FRAME, mag_hz=mag_hz, seed=seed)), w
