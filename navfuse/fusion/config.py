"""Estimator settings: one dataclass, read from and written to JSON or TOML (``--config``, ``config.json``).

It nests the IMU noise model (:class:`~navfuse.fusion.imu.ImuNoise`, or a grade
by name) and the GNSS integrity monitor's settings
(:class:`~navfuse.gnss.integrity.IntegrityConfig`, ``monitor``); the dict form
is :func:`navfuse.config.to_dict` / :func:`navfuse.config.from_dict`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Optional

from navfuse.config import ConfigError, from_dict, to_dict
from navfuse.fusion.imu import ImuNoise, imu_grade
from navfuse.gnss.integrity import IntegrityConfig
from navfuse.types import GnssFix


@dataclass
class NavigatorConfig:
    imu: ImuNoise = field(default_factory=lambda: imu_grade("consumer"))
    lag_s: float = 10.0
    keyframe_max_hz: float = 10.0
    keyframe_min_hz: float = 1.0
    gnss_min_fix_type: int = 3
    gnss_h_sigma_floor_m: float = 0.3
    gnss_v_sigma_floor_m: float = 0.5
    gnss_h_sigma_default_m: float = 2.5
    gnss_v_sigma_default_m: float = 5.0
    gnss_v_sigma_scale: float = 1.0  # receivers' v_acc is often optimistic
    gnss_vel_sigma_floor_mps: float = 0.1
    gnss_vel_sigma_default_mps: float = 0.5
    use_gnss_velocity: bool = True
    # The GNSS integrity monitor (navfuse.gnss.integrity) gating every fix: on, as
    # the design wants it. Off gives the plain Gaussian GNSS factor.
    integrity: bool = True
    monitor: IntegrityConfig = field(default_factory=IntegrityConfig)  # its settings (its gate: monitor.alpha)
    # The first GNSS fix fused after this long without one (a denial, a rejection) moves the
    # estimate by the dead reckoning's error at once; the published output glides there over
    # readmit_blend_s instead of jumping (0: it jumps). The estimate itself (predict) is not blended.
    readmit_gap_s: float = 3.0
    readmit_blend_s: float = 5.0
    gnss_lever_arm_m: tuple = (0.0, 0.0, 0.0)
    baro_sigma_m: float = 1.0
    baro_offset_rw_m_rts: float = 0.05
    align_window_s: float = 5.0
    align_max_window_s: float = 60.0
    align_max_yaw_sigma_deg: float = 5.0  # start once the yaw is this well known; the smoother refines it
    align_min_speed_mps: float = 2.0
    # After align_max_window_s with the yaw still unobservable, take the course
    # over ground as heading: right for cars and fixed wings, wrong for a
    # multirotor (it flies sideways), so off unless a profile turns it on.
    align_course_fallback: bool = False
    imu_gap_s: float = 1.0
    # Samples a source made up over a dropout (ImuSample.filled) are integrated
    # with these densities: what the vehicle did there is unknown, not sensed.
    imu_fill_accel_noise_mps2_rthz: float = 1.0
    imu_fill_gyro_noise_radps_rthz: float = 0.1
    imu_max_accel_mps2: float = 16 * 9.81  # 16 g as the sensors' data sheets round it
    imu_max_gyro_radps: float = 35.0
    init_vel_sigma_mps: float = 0.5
    init_pos_sigma_floor_m: float = 0.5
    pose_fix_huber_k: float = 1.345
    reset_pos_sigma_m: float = 10.0
    reset_vel_sigma_mps: float = 2.0
    reset_att_sigma_rad: float = 0.1
    earth_rotation: bool = False  # compensate Earth rate and Coriolis (good IMUs)
    # Ground vehicles (cars: KITTI) do not slip sideways or jump: a prior that
    # the body-frame velocity's lateral and vertical parts are zero, this sigma.
    # None for aircraft.
    nonholonomic_sigma_mps: Optional[float] = None
    smoother: str = "isam2"  # or "batch" (Levenberg-Marquardt over the window each update)
    factorization: str = "QR"
    relinearize_threshold: float = 0.01
    rebase_min_slots: int = 2000  # rebuild the smoother when its factor container is this large and 75 % empty
    extra_iterations: int = 0  # more Gauss-Newton steps per keyframe (iSAM2 takes one)
    output_every: int = 1  # a NavSolution every N IMU samples

    def to_dict(self) -> dict:
        return to_dict(self)

    @classmethod
    def from_dict(cls, d: dict, where: str = "") -> "NavigatorConfig":
        """From a (partial) dict; ``integrity_alpha``, the monitor's gate in config files before it was nested,
        is read as ``monitor.alpha``."""
        if isinstance(d, dict) and "integrity_alpha" in d:
            d = dict(d)
            alpha = d.pop("integrity_alpha")
            if isinstance(d.get("monitor", {}), dict):
                d["monitor"] = {**d.get("monitor", {}), "alpha": alpha}
        try:
            return from_dict(cls, d, where)
        except TypeError as e:
            raise ConfigError(f"{where or 'navigator'}: {e}") from None


def gnss_sigmas(g: GnssFix, c: NavigatorConfig) -> tuple[float, float]:
    """Horizontal and vertical 1-sigma (m) of a fix: the receiver's figures, defaults where absent, floors."""
    h = g.h_acc_m if g.h_acc_m and math.isfinite(g.h_acc_m) else c.gnss_h_sigma_default_m
    v = g.v_acc_m * c.gnss_v_sigma_scale if g.v_acc_m and math.isfinite(g.v_acc_m) else c.gnss_v_sigma_default_m
    return max(h, c.gnss_h_sigma_floor_m), max(v, c.gnss_v_sigma_floor_m)


def fill_noise(c: NavigatorConfig) -> ImuNoise:
    """The IMU model for samples a source made up (``ImuSample.filled``): the fill densities, or the sensor's if larger.

    Measured on KITTI's eight interpolated dropouts (1.5 s each) against the
    batch-smoothed track: the fill misses the rotation by 0.5-11 deg (10-20 %
    of the turn made in it) and the velocity by 0.5-1.1 m/s, i.e. about
    0.09 rad/s/rtHz in yaw and 0.4 m/s^2/rtHz per axis, which the defaults cover.
    """
    return replace(c.imu, accel_noise_mps2_rthz=max(c.imu.accel_noise_mps2_rthz, c.imu_fill_accel_noise_mps2_rthz),
                   gyro_noise_radps_rthz=max(c.imu.gyro_noise_radps_rthz, c.imu_fill_gyro_noise_radps_rthz),
                   gyro_rate_noise_rthz=0.0)
