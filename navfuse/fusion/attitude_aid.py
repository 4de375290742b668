"""Attitude aiding from the autopilot's own attitude, where the log's IMU is too slow to be integrated alone.

A telemetry log carries the IMU at 1-10 Hz (MAVLink SCALED_IMU/RAW_IMU
streams), sampled from a sensor the autopilot read at 1 kHz: the rotation
between two samples is lost, and a hold of each rate over 0.1 s misses the
coning of any manoeuvre. The tilt error this leaves costs
``g sin(theta)`` of false horizontal acceleration: 0.17 m/s^2 per degree, 34 m
after 20 s of dead reckoning. The autopilot integrated its IMU at the full rate,
and its attitude is in the same log (``ATTITUDE``, ``ATT``).

Below ``below_imu_hz`` (the IMU rate measured over the alignment window), the
Navigator fuses that attitude on a keyframe at most every ``every_s``: a
Huber-robust prior on the rotation of ``X(k)``,

    e = Log(R_meas^T R)    (body frame; for a level vehicle: roll, pitch, yaw)

with sigmas ``(roll_pitch_sigma_deg, roll_pitch_sigma_deg, yaw_sigma_deg)``
and the Jacobian ``de/dd = Jr^-1(e)`` for ``R Exp(d)`` (none on the translation).
The sigmas are the autopilot's (an EKF with its own GNSS: its roll and pitch
come from gravity and hold through a spoof; its yaw from the magnetometer).
The first source of attitude seen is the one used. The comparison with the
autopilot's attitude in the run's summary is then not independent: the event
``attitude_aided`` says so.
"""
from __future__ import annotations

import math
from typing import Callable, Optional

import gtsam
import numpy as np

from navfuse.fusion.config import AttitudeAidConfig
from navfuse.fusion.smoother import X
from navfuse.geo import R_enu_frd_from_euler
from navfuse.types import AttitudeRef


def attitude_factor(key: int, R_enu_body: np.ndarray, sigmas_rad: np.ndarray, huber_k: float):
    """The prior of the module doc on the rotation of pose ``key``."""
    R_meas = gtsam.Rot3(np.asarray(R_enu_body, float))

    def error(this, values, H):
        e = gtsam.Rot3.Logmap(R_meas.between(values.atPose3(this.keys()[0]).rotation()))
        if H is not None:
            J = np.zeros((3, 6))
            J[:, :3] = gtsam.Rot3.LogmapDerivative(e)
            H[0] = J
        return e

    noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(huber_k),
                                           gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sigmas_rad, float)))
    return gtsam.CustomFactor(noise, [key], error)


class AttitudeAid:
    """Whether to aid (decided once, from the IMU's rate), and the factor of an attitude sample when one is due."""

    def __init__(self, cfg: AttitudeAidConfig):
        self.cfg = cfg
        self.on = False
        self.source: Optional[str] = None
        self._t_last = -math.inf
        self._sigmas = np.radians([cfg.roll_pitch_sigma_deg, cfg.roll_pitch_sigma_deg, cfg.yaw_sigma_deg])

    def decide(self, rate_hz: float) -> Optional[str]:
        """Aid below ``below_imu_hz``; the event's text when it does."""
        self.on = 0.0 < rate_hz < self.cfg.below_imu_hz
        if not self.on:
            return None
        return (f"IMU at {rate_hz:.1f} Hz (< {self.cfg.below_imu_hz:g} Hz): too slow to integrate alone, the "
                f"autopilot's attitude is fused (sigmas {self.cfg.roll_pitch_sigma_deg:g} deg roll/pitch, "
                f"{self.cfg.yaw_sigma_deg:g} deg yaw); the attitude comparison with the autopilot is not independent")

    def take(self, m: AttitudeRef) -> Optional[Callable[[int], list]]:
        """``k -> [factor]`` for sample ``m`` when aiding and one is due, else None."""
        if not self.on or m.rpy_rad is None or not np.all(np.isfinite(m.rpy_rad)):
            return None
        if self.source is None:
            self.source = m.source
        if m.source != self.source or m.t < self._t_last + self.cfg.every_s:
            return None
        self._t_last = m.t
        R = R_enu_frd_from_euler(*np.asarray(m.rpy_rad, float))
        return lambda k: [attitude_factor(X(k), R, self._sigmas, self.cfg.huber_k)]
