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
from dataclasses import dataclass, replace
from typing import Optional

import gtsam
import numpy as np

from navfuse.fusion.config import NavigatorConfig, fill_noise
from navfuse.fusion.imu import preint_params
from navfuse.geo import skew

RATE_STEP_RADPS = 0.02  # gyro-rate levels of the cached preintegration parameters
DYN_BASE = 1e-3  # the smallest sampling-error density kept (accel m/s^2/rtHz; gyro: this times ACCEL_TO_GYRO_BASE)
DYN_STEP = 1.25  # sampling-error densities are cached at levels this factor apart
ACCEL_TO_GYRO_BASE = 0.1  # rad/s per m/s^2 of the gyro's levels


@dataclass
class SampleDifferences:
    """What the samples of an interval change by: the error of holding each one over its interval.

    A sample held over ``dt`` while the true signal moves linearly to the next misses its integral by
    ``(x_{k+1} - x_k) dt / 2``; summed over independent steps this is a white noise of density
    ``q^2 = mean(|dx|^2 / 3) dt / 4`` per axis. Slow telemetry (10 Hz) of a manoeuvring vehicle makes it
    large; a 100 Hz IMU's neighbours differ by its noise only.
    """

    sa: float = 0.0
    sw: float = 0.0
    sdt: float = 0.0
    n: int = 0
    last: Optional[tuple] = None

    def add(self, t: float, a: np.ndarray, w: np.ndarray) -> None:
        if self.last is not None and t > self.last[0]:
            da, dw = a - self.last[1], w - self.last[2]
            self.sa += float(da @ da)
            self.sw += float(dw @ dw)
            self.sdt += t - self.last[0]
            self.n += 1
        self.last = (t, a, w)

    def densities(self) -> tuple[float, float]:
        if self.n == 0:
            return 0.0, 0.0
        dt = self.sdt / self.n
        return math.sqrt(self.sa / self.n / 3.0 * dt / 4.0), math.sqrt(self.sw / self.n / 3.0 * dt / 4.0)

    def levels(self) -> tuple[int, int]:
        """The densities as cache levels (0: below :data:`DYN_BASE`)."""
        out = []
        for q, base in zip(self.densities(), (DYN_BASE, DYN_BASE * ACCEL_TO_GYRO_BASE)):
            out.append(0 if q < base else 1 + math.ceil(math.log(q / base) / math.log(DYN_STEP)))
        return out[0], out[1]

    def restart(self) -> None:
        self.sa = self.sw = self.sdt = 0.0
        self.n = 0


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


def snapshot_of(pim) -> tuple:
    """``(dR, dP, dV, dt, Q)`` of a preintegration, as :func:`propagate_covariance` takes it."""
    return (pim.deltaRij().matrix(), np.asarray(pim.deltaPij()), np.asarray(pim.deltaVij()), pim.deltaTij(),
            np.asarray(pim.preintMeasCov())[0:9, 0:9])


def split_covariance(R_kf: np.ndarray, P_kf: np.ndarray, snapshot: tuple) -> tuple[np.ndarray, np.ndarray]:
    """``(F P F^T, T Q T^T)``: :func:`propagate_covariance`'s two terms apart (the keyframe's, the noise's)."""
    return (propagate_covariance(R_kf, P_kf, snapshot[:4] + (np.zeros((9, 9)),)),
            propagate_covariance(R_kf, np.zeros((9, 9)), snapshot))


class Propagator:
    """The preintegration from the newest keyframe (``pim``) up to ``t_integrated``."""

    def __init__(self, cfg: NavigatorConfig):
        self.cfg = cfg
        self.noise = cfg.imu  # the densities in use: the configured ones until a fit replaces them (set_noise)
        self.params = preint_params(cfg.imu)
        self.lat_deg = None  # set (Earth rotation compensated) at the first fix when the profile wants it
        self._rate_params: dict = {}  # per turn-rate level (gyro_rate_noise_rthz)
        self._fill_params = None  # for made-up samples (imu_fill_*)
        self.pim = None
        self.t_integrated = -math.inf
        self.filling = False  # integrating samples the source made up (ImuSample.filled)
        self.rate_max = 0.0  # the largest body rate (rad/s) since the newest keyframe
        self.gyro_bias = np.zeros(3)
        self.dynamics = cfg.noise_fit.dynamics
        self._diffs = SampleDifferences()
        self._changes = 0  # in-place changes of ``pim`` (with the pim itself, predict's cache key)
        self._predicted: Optional[tuple] = None  # (pim, _changes, state, bias, NavState)

    def clear(self) -> None:
        """Nothing integrated (a re-initialisation); the noise parameters stay."""
        self.pim = None
        self.filling = False
        self.rate_max = 0.0
        self.gyro_bias = np.zeros(3)
        self._diffs = SampleDifferences()

    def with_earth_rotation(self, lat_deg: float) -> None:
        """Compensate Earth rate and Coriolis at ``lat_deg`` from now on."""
        self.lat_deg = lat_deg
        self.set_noise(self.noise)

    def set_noise(self, noise) -> None:
        """Integrate with ``noise`` (an :class:`~navfuse.fusion.imu.ImuNoise`) from the next keyframe on."""
        self.noise = noise
        self.params = preint_params(noise, lat_deg=self.lat_deg)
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
            self._changes += 1
            self.t_integrated = t

    def note_rate(self, t: float, accel_mps2: np.ndarray, gyro_radps: np.ndarray) -> None:
        """A sample's body rate and its change from the previous sample, for the interval's noise."""
        if self.dynamics:
            self._diffs.add(t, accel_mps2, gyro_radps)
        if self.noise.gyro_rate_noise_rthz > 0.0:
            w = gyro_radps - self.gyro_bias
            self.rate_max = max(self.rate_max, math.sqrt(float(w @ w)))

    def reset(self, bias, last_gyro) -> None:
        """A fresh preintegration from the newest keyframe, its gyro noise for the rate now (``last_gyro``: the
        latest sample's rate, or None)."""
        rate_noise = self.noise.gyro_rate_noise_rthz
        self.gyro_bias = np.asarray(bias.gyroscope(), dtype=float)
        if self.filling:
            if self._fill_params is None:
                self._fill_params = preint_params(fill_noise(self.cfg, self.noise), lat_deg=self.lat_deg)
            self.rate_max = 0.0
            self.pim = gtsam.PreintegratedCombinedMeasurements(self._fill_params, bias)
            return
        dyn = self._diffs.levels() if self.dynamics else (0, 0)
        self._diffs.restart()
        if rate_noise <= 0.0 and dyn == (0, 0):
            self.pim.resetIntegrationAndSetBias(bias)
            self._changes += 1
            return
        level = 0
        if rate_noise > 0.0:
            w_now = np.asarray(last_gyro, float) - self.gyro_bias if last_gyro is not None else np.zeros(3)
            level = math.ceil(max(self.rate_max, float(np.linalg.norm(w_now))) / RATE_STEP_RADPS)
        self.rate_max = 0.0
        key = (level, *dyn)
        if key not in self._rate_params:
            n = self.noise.at_rate(level * RATE_STEP_RADPS)
            a_dyn, g_dyn = (DYN_BASE * DYN_STEP ** (lv - 1) if lv else 0.0 for lv in dyn)
            n = replace(n, accel_noise_mps2_rthz=math.hypot(n.accel_noise_mps2_rthz, a_dyn),
                        gyro_noise_radps_rthz=math.hypot(n.gyro_noise_radps_rthz, g_dyn * ACCEL_TO_GYRO_BASE))
            self._rate_params[key] = preint_params(n, lat_deg=self.lat_deg)
        self.pim = gtsam.PreintegratedCombinedMeasurements(self._rate_params[key], bias)

    def predict(self, kf):
        """The ``NavState`` now, from keyframe ``kf``; worked out once per integrated state and keyframe (the
        output, the latency's attitude and the monitor's track each ask for it at a sample)."""
        c = self._predicted
        if c is not None and c[0] is self.pim and c[1] == self._changes and c[2] is kf.state and c[3] is kf.bias:
            return c[4]
        st = self.pim.predict(kf.state, kf.bias)
        self._predicted = (self.pim, self._changes, kf.state, kf.bias, st)
        return st

    def snapshot(self) -> tuple:
        return snapshot_of(self.pim)

    def covariance(self, kf) -> np.ndarray:
        """The 9x9 covariance now, from keyframe ``kf``'s."""
        return propagate_covariance(kf.state.attitude().matrix(), kf.P, self.snapshot())
