"""IMU propagation between keyframes: the running preintegration and the covariance it carries.

The state at time ``t`` after keyframe ``k`` is GTSAM's prediction from the
keyframe's state and bias through the measurements preintegrated since
(``CombinedImuFactor``'s model). Its covariance is the keyframe's 9x9 marginal
``P`` (attitude [body], position [ENU], velocity [ENU]; cross terms between
pose and velocity dropped) propagated by the linearised preintegration,
``P_t = F P F^T + T Q T^T`` with::

    F = [[dR^T,          0,  0   ],
         [-R [dP]x,      I,  I dt],
         [-R [dV]x,      0,  I   ]]

where ``dR, dP, dV`` are the preintegrated deltas, ``Q`` their covariance from
GTSAM and ``T = diag(I, R, R)``.

Noise per interval: the sensor's densities (:mod:`navfuse.fusion.imu`), with a
gyro density that grows with the largest rate over the interval
(``gyro_rate_noise_rthz``; parameters cached per 0.02 rad/s), or the fill
densities for samples the source made up (``ImuSample.filled``): a
preintegration has one noise model, so an interval is sensed or filled.
"""
from __future__ import annotations

import math

import gtsam
import numpy as np

from navfuse.fusion.config import NavigatorConfig, fill_noise
from navfuse.fusion.imu import preint_params
from navfuse.geo import skew

RATE_STEP_RADPS = 0.02  # gyro-rate levels of the cached preintegration parameters


def propagate_covariance(R_kf: np.ndarray, P_kf: np.ndarray, snapshot: tuple) -> np.ndarray:
    """``F P F^T + T Q T^T`` of the module docstring, from a keyframe's attitude and 9x9 P.

    ``snapshot = (dR, dP, dV, dt, Q)``: the preintegrated deltas since the
    keyframe and their 9x9 covariance (GTSAM order: rotation, position, velocity).
    """
    dR, dP, dV, dt, Q = snapshot
    F = np.eye(9)
    F[0:3, 0:3] = dR.T
    F[3:6, 0:3] = -R_kf @ skew(dP)
    F[6:9, 0:3] = -R_kf @ skew(dV)
    F[3:6, 6:9] = np.eye(3) * dt
    T = np.eye(9)
    T[3:6, 3:6] = R_kf
    T[6:9, 6:9] = R_kf
    return F @ P_kf @ F.T + T @ Q @ T.T


class Propagator:
    """The preintegration from the newest keyframe (``pim``) up to ``t_integrated``."""

    def __init__(self, cfg: NavigatorConfig):
        self.cfg = cfg
        self.params = preint_params(cfg.imu)
        self.lat_deg = None  # set (Earth rotation compensated) at the first fix when the profile wants it
        self._rate_params: dict = {}  # per turn-rate level (gyro_rate_noise_rthz)
        self._fill_params = None  # for made-up samples (imu_fill_*)
        self.pim = None
        self.t_integrated = -math.inf
        self.filling = False  # integrating samples the source made up (ImuSample.filled)
        self.rate_max = 0.0  # the largest body rate (rad/s) since the newest keyframe
        self.gyro_bias = np.zeros(3)

    def clear(self) -> None:
        """Nothing integrated (a re-initialisation); the noise parameters stay."""
        self.pim = None
        self.filling = False
        self.rate_max = 0.0
        self.gyro_bias = np.zeros(3)

    def with_earth_rotation(self, lat_deg: float) -> None:
        """Compensate Earth rate and Coriolis at ``lat_deg`` from now on."""
        self.params = preint_params(self.cfg.imu, lat_deg=lat_deg)
        self.lat_deg = lat_deg
        self._rate_params = {}
        self._fill_params = None

    def start(self, bias, t: float) -> None:
        """A fresh preintegration with the sensor's own noise at ``t`` (a start or a restart of the smoother)."""
        self.pim = gtsam.PreintegratedCombinedMeasurements(self.params, bias)
        self.t_integrated = t

    def integrate_to(self, t: float, acc: np.ndarray, gyr: np.ndarray) -> None:
        """Preintegrate from the last integrated time to ``t`` holding the measurement given."""
        t0 = self.t_integrated
        if t > t0:
            self.pim.integrateMeasurement(acc, gyr, t - t0)
            self.t_integrated = t

    def note_rate(self, gyro_radps: np.ndarray) -> None:
        """A sample's body rate, for the interval's gyro noise."""
        if self.cfg.imu.gyro_rate_noise_rthz > 0.0:
            w = gyro_radps - self.gyro_bias
            self.rate_max = max(self.rate_max, math.sqrt(float(w @ w)))

    def reset(self, bias, last_gyro) -> None:
        """A fresh preintegration from the newest keyframe, its gyro noise for the rate now (``last_gyro``: the
        latest sample's rate, or None)."""
        rate_noise = self.cfg.imu.gyro_rate_noise_rthz
        self.gyro_bias = np.asarray(bias.gyroscope(), dtype=float)
        if self.filling:
            if self._fill_params is None:
                self._fill_params = preint_params(fill_noise(self.cfg), lat_deg=self.lat_deg)
            self.rate_max = 0.0
            self.pim = gtsam.PreintegratedCombinedMeasurements(self._fill_params, bias)
            return
        if rate_noise <= 0.0:
            self.pim.resetIntegrationAndSetBias(bias)
            return
        w_now = np.asarray(last_gyro, float) - self.gyro_bias if last_gyro is not None else np.zeros(3)
        level = math.ceil(max(self.rate_max, float(np.linalg.norm(w_now))) / RATE_STEP_RADPS)
        self.rate_max = 0.0
        if level not in self._rate_params:
            self._rate_params[level] = preint_params(self.cfg.imu.at_rate(level * RATE_STEP_RADPS),
                                                     lat_deg=self.lat_deg)
        self.pim = gtsam.PreintegratedCombinedMeasurements(self._rate_params[level], bias)

    def predict(self, kf):
        """The ``NavState`` now, from keyframe ``kf``."""
        return self.pim.predict(kf.state, kf.bias)

    def snapshot(self) -> tuple:
        pim = self.pim
        return (pim.deltaRij().matrix(), np.asarray(pim.deltaPij()), np.asarray(pim.deltaVij()), pim.deltaTij(),
                np.asarray(pim.preintMeasCov())[0:9, 0:9])

    def covariance(self, kf) -> np.ndarray:
        """The 9x9 covariance now, from keyframe ``kf``'s."""
        return propagate_covariance(kf.state.attitude().matrix(), kf.P, self.snapshot())
