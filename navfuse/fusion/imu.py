"""IMU noise models and GTSAM preintegration parameters.

Noise is given as continuous-time densities, as IMU data sheets and GTSAM take
them: accelerometer white noise ``accel_noise_mps2_rthz`` (m/s^2/sqrt(Hz)),
gyro white noise ``gyro_noise_radps_rthz`` (rad/s/sqrt(Hz)), and bias random
walks ``accel_bias_rw_mps3_rthz`` (m/s^3/sqrt(Hz)) and ``gyro_bias_rw_radps2_rthz``
(rad/s^2/sqrt(Hz)). GTSAM's ``PreintegrationCombinedParams`` takes their squares
as covariances and scales them by the real time between keyframes itself: the
preintegrated covariance grows as ``sigma^2 * dt`` for the white noise and the
bias random walk enters ``CombinedImuFactor`` as ``sigma_rw^2 * dt_ij``.

The navigation frame is ENU with gravity along -U (``MakeSharedU``); the IMU
sensor frame is FRD for autopilot IMUs (``ImuSample.accel_mps2`` is specific
force, about ``(0, 0, -g)`` at rest).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numpy as np

from navfuse.config import NonNegative, Positive
from navfuse.geo import G0_MPS2


@dataclass
class ImuNoise:
    accel_noise_mps2_rthz: Positive = 2.0e-3
    gyro_noise_radps_rthz: Positive = 1.7e-4
    accel_bias_rw_mps3_rthz: Positive = 3.0e-4
    gyro_bias_rw_radps2_rthz: Positive = 2.0e-5
    integration_sigma: Positive = 1e-4
    accel_bias_prior_mps2: Positive = 0.1
    gyro_bias_prior_radps: Positive = 5e-3
    # Gyro noise that grows with the rate (scale-factor and axis-misalignment
    # errors): density sqrt(gyro_noise^2 + (gyro_rate_noise_rthz |w|)^2) over a
    # keyframe interval, |w| the largest rate in it. 0: constant density.
    gyro_rate_noise_rthz: NonNegative = 0.0

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_config(cls, value) -> "ImuNoise":
        """A grade by name (``IMU_GRADES``) in a settings file."""
        if not isinstance(value, str):
            raise ValueError(f"expected a grade name or a table of noise densities, got {value!r}")
        return imu_grade(value)

    def at_rate(self, rate_radps: float) -> "ImuNoise":
        """This model with the gyro density of an interval turning at up to ``rate_radps``."""
        if self.gyro_rate_noise_rthz <= 0.0:
            return self
        g = math.hypot(self.gyro_noise_radps_rthz, self.gyro_rate_noise_rthz * rate_radps)
        return replace(self, gyro_noise_radps_rthz=g, gyro_rate_noise_rthz=0.0)


# Named grades. Values are typical data-sheet figures, not a particular part:
# consumer MEMS (InvenSense MPU-6000/ICM-20602 class: ~150-300 ug/rtHz,
# ~0.005-0.01 deg/s/rtHz), industrial MEMS (ADIS16470 class: ~0.1 deg/rtHr ARW,
# ~8 deg/hr bias instability), and the KITTI OXTS RT3003 figures shipped with
# GTSAM's KITTI example (KittiEquivBiasedImu_metadata.txt).
IMU_GRADES = {
    "consumer": ImuNoise(2.0e-3, 1.7e-4, 3.0e-4, 2.0e-5, 1e-4, 0.2, 1e-2),
    "industrial": ImuNoise(6.0e-4, 3.0e-5, 5.0e-5, 2.0e-6, 1e-5, 0.05, 2e-3),
    "kitti": ImuNoise(1.0e-2, 1.75e-4, 1.67e-4, 2.91e-6, 1e-4, 0.1, 5e-3),
}


def imu_grade(name: str) -> ImuNoise:
    """The named grade's noise model (a copy: settings are changed in place by their users)."""
    if name not in IMU_GRADES:
        raise ValueError(f"unknown IMU grade {name!r} (known: {', '.join(sorted(IMU_GRADES))})")
    return replace(IMU_GRADES[name])


EARTH_RATE_RADPS = 7.292115e-5


def earth_rate_enu(lat_deg: float) -> np.ndarray:
    """Earth's rotation in local ENU axes: ``Omega (0, cos lat, sin lat)``."""
    lat = np.radians(lat_deg)
    return EARTH_RATE_RADPS * np.array([0.0, np.cos(lat), np.sin(lat)])


def preint_params(noise: ImuNoise, gravity_mps2: float = G0_MPS2, lat_deg: float | None = None):
    """``PreintegrationCombinedParams`` for ENU (gravity -U) from a noise model.

    With ``lat_deg``, Earth's rotation is removed from the gyros and the
    Coriolis term applied (GTSAM's ``omegaCoriolis``); a tactical or
    navigation-grade IMU senses it, a consumer MEMS is too noisy to care.
    """
    import gtsam

    p = gtsam.PreintegrationCombinedParams.MakeSharedU(gravity_mps2)
    if lat_deg is not None:
        p.setOmegaCoriolis(earth_rate_enu(lat_deg))
    I3 = np.eye(3)
    p.setAccelerometerCovariance(I3 * noise.accel_noise_mps2_rthz**2)
    p.setGyroscopeCovariance(I3 * noise.gyro_noise_radps_rthz**2)
    p.setIntegrationCovariance(I3 * noise.integration_sigma**2)
    p.setBiasAccCovariance(I3 * noise.accel_bias_rw_mps3_rthz**2)
    p.setBiasOmegaCovariance(I3 * noise.gyro_bias_rw_radps2_rthz**2)
    return p


def static_window(accel_mps2: np.ndarray, gyro_radps: np.ndarray, accel_std_max_mps2: float = 0.3,
                  gyro_max_radps: float = 0.03) -> bool:
    """Is the vehicle still over these samples (``(N, 3)`` arrays)?

    Still: the specific-force norm is ``g`` within 0.5 m/s^2 on average, it
    varies less than ``accel_std_max_mps2``, and no rate exceeds ``gyro_max_radps``.
    """
    if len(accel_mps2) < 5:
        return False
    norms = np.linalg.norm(accel_mps2, axis=1)
    return (abs(norms.mean() - G0_MPS2) < 0.5 and norms.std() < accel_std_max_mps2
            and np.abs(gyro_radps).max() < gyro_max_radps)


def imu_rate_hz(t_s) -> float:
    """The median sample rate of a run of IMU times (0 with fewer than two)."""
    t = np.asarray(t_s, float)
    if len(t) < 2:
        return 0.0
    dt = float(np.median(np.diff(t)))
    return 1.0 / dt if dt > 0 else 0.0


def roll_pitch_from_accel(f_frd_mps2: np.ndarray) -> tuple[float, float]:
    """Roll and pitch (rad, MAVLink convention) from a still specific force in FRD.

    At rest ``f = R_ned_frd^T (0, 0, -g)``, so ``roll = atan2(-f_y, -f_z)`` and
    ``pitch = atan2(f_x, sqrt(f_y^2 + f_z^2))``.
    """
    fx, fy, fz = f_frd_mps2
    return float(np.arctan2(-fy, -fz)), float(np.arctan2(fx, np.hypot(fy, fz)))


def so3_exp(phi: np.ndarray) -> np.ndarray:
    """Rodrigues: ``Exp(phi) = I + sin(a)/a [phi]x + (1 - cos(a))/a^2 [phi]x^2`` with ``a = |phi|``."""
    a = float(np.linalg.norm(phi))
    K = np.array([[0.0, -phi[2], phi[1]], [phi[2], 0.0, -phi[0]], [-phi[1], phi[0], 0.0]])
    if a < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + math.sin(a) / a * K + (1.0 - math.cos(a)) / (a * a) * K @ K


def strapdown(R0: np.ndarray, p0: np.ndarray, v0: np.ndarray, dt_s: np.ndarray, accel_mps2: np.ndarray,
              gyro_radps: np.ndarray, gravity_mps2: float = G0_MPS2):
    """Dead reckoning in ENU with each sample held over its interval (the integrating-IMU model).

    Per sample: ``a = R_k f_k + g``, ``p += v dt + a dt^2 / 2``, ``v += a dt``,
    ``R_k+1 = R_k Exp(w_k dt)``; exact when rate and body specific force are
    constant over the interval (what GTSAM's preintegration approximates to
    first order in the rotation). Returns the final ``(R, p, v)``.
    """
    R, p, v = np.array(R0, float), np.array(p0, float), np.array(v0, float)
    g = np.array([0.0, 0.0, -gravity_mps2])
    for dt, f, w in zip(dt_s, accel_mps2, gyro_radps):
        a = R @ f + g
        p = p + v * dt + 0.5 * a * dt * dt
        v = v + a * dt
        R = R @ so3_exp(w * dt)
    return R, p, v
