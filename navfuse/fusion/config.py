"""Estimator settings: one dataclass, read from and written to JSON or TOML (``--config``, ``config.json``).

It nests the IMU noise model (:class:`~navfuse.fusion.imu.ImuNoise`, or a grade
by name) and the GNSS integrity monitor's settings
(:class:`~navfuse.gnss.integrity.IntegrityConfig`, ``monitor``); the dict form
is :func:`navfuse.config.to_dict` / :func:`navfuse.config.from_dict`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Annotated, Optional

from navfuse.config import (ConfigError, Count, Items, NonNegative, NonNegativeInt, OneOf, Positive, Probability, Range,
                             from_dict, to_dict)
from navfuse.fusion.imu import ImuNoise, imu_grade
from navfuse.gnss.integrity import IntegrityConfig
from navfuse.types import GnssFix


@dataclass
class GnssConfig:
    """How the receiver's fixes are read and weighted."""

    min_fix_type: Annotated[int, Range(0, 6)] = 3
    h_sigma_floor_m: Positive = 0.3
    v_sigma_floor_m: Positive = 0.5
    h_sigma_default_m: Positive = 2.5
    v_sigma_default_m: Positive = 5.0
    v_sigma_scale: Positive = 1.0  # receivers' v_acc is often optimistic
    vel_sigma_floor_mps: Positive = 0.1
    vel_sigma_default_mps: Positive = 0.5
    use_velocity: bool = True
    lever_arm_m: Annotated[tuple, Items(Range(-100.0, 100.0), n=3)] = (0.0, 0.0, 0.0)
    # The first GNSS fix fused after this long without one (a denial, a rejection) moves the
    # estimate by the dead reckoning's error at once; the published output glides there over
    # readmit_blend_s instead of jumping (0: it jumps). The estimate itself (predict) is not blended.
    readmit_gap_s: Positive = 3.0
    readmit_blend_s: NonNegative = 5.0


@dataclass
class GnssErrorConfig:
    """The consider covariance of the GNSS's correlated error (:mod:`navfuse.fusion.gnss_error`)."""

    enabled: bool = True
    min_fixes: Annotated[int, Range(2)] = 50  # trusted fixes before the white fraction is measured (f = 0 until then)
    window: Annotated[int, Range(2)] = 600  # the latest trusted fixes it is measured over
    every: Count = 50  # re-measured every this many fixes
    report_change: Annotated[float, Range(0.0, 1.0, lo_open=True)] = 0.1  # an event when the fraction moves this much
    # The receiver's claimed h_acc replaced by the sigma its fix-to-fix steps against the IMU show, a scale and a
    # floor (navfuse.gnss.accuracy):
    accuracy_scale: bool = True
    accuracy_min_values: Annotated[int, Range(2)] = 10  # steps x 2 axes before the scale is measured (1 until then)
    accuracy_window: Annotated[int, Range(2)] = 400  # the latest values it is measured over
    accuracy_max_gap_s: Positive = 2.0  # consecutive fixes further apart make no step
    accuracy_max: Annotated[float, Range(1.0)] = 30.0  # the scale's cap (the floor's: this times the median claim)
    # The shared error measured from the receiver's track against its own velocity (navfuse.gnss.walk), carried
    # where it exceeds the claim's shared part; over the fixes of the last walk_window_s, at lags with at least
    # walk_min_windows non-overlapping windows (two axes each):
    walk: bool = True
    walk_window_s: Positive = 240.0
    walk_min_windows: Annotated[float, Range(2.0)] = 8.0
    # The receiver's latency against the gyro, from the course of the trusted fixes of the last latency_window_s,
    # measured every latency_every fixes; counted once it is latency_k_se standard errors from zero over at least
    # latency_min_pairs pairs where the gyro explains the course's turning and the accelerometer's latency agrees
    # (a course that lags the heading moves the gyro's alone; navfuse.fusion.gnss_latency). latency_apply takes a
    # counted latency out of each fix:
    latency: bool = True
    latency_apply: bool = True
    latency_window_s: Positive = 300.0
    latency_every: Count = 10
    latency_min_pairs: Annotated[int, Range(3)] = 20
    latency_k_se: Positive = 4.0  # not 3: it is looked at again every latency_every fixes, some 50 times a log
    latency_min_speed_mps: NonNegative = 2.0  # slower, the course is the receiver's noise (as align.min_speed_mps)
    latency_min_explained: Probability = 0.9  # the share of the course's turning the gyro must explain
    latency_clock_tolerance_s: NonNegative = 0.1  # how far an accelerometer's filter may lag its gyro

    def config_problems(self) -> list:
        out = [("min_fixes", f"expected at most window ({self.window}), got {self.min_fixes}")] \
            if self.min_fixes > self.window else []
        return out + ([("accuracy_min_values", f"expected at most accuracy_window ({self.accuracy_window}), got "
                                               f"{self.accuracy_min_values}")]
                      if self.accuracy_min_values > self.accuracy_window else [])


@dataclass
class AlignConfig:
    """The initial alignment (:mod:`navfuse.fusion.align`) and the first state's uncertainty."""

    window_s: Positive = 5.0
    max_window_s: Positive = 60.0
    max_yaw_sigma_deg: Annotated[float, Range(0.0, 180.0, lo_open=True)] = 5.0  # start once the yaw is this well known; the smoother refines it
    min_speed_mps: NonNegative = 2.0
    # After max_window_s with the yaw still unobservable, take the course
    # over ground as heading: right for cars and fixed wings, wrong for a
    # multirotor (it flies sideways), so off unless a profile turns it on.
    course_fallback: bool = False
    init_vel_sigma_mps: Positive = 0.5
    init_pos_sigma_floor_m: Positive = 0.5
    # The receiver's velocities as rows of the alignment's fit (align.py): on the quadrotor RTK path the yaw
    # sigma at 5 s falls from 14 to 1.4 deg. Off by default: starting sooner (the same 5 deg rule is met
    # sooner) changes every run's first seconds, and the flight and integrity benches are yet to be re-run on it.
    use_velocity: bool = False
    # While the alignment waits (for the window, for a turn), from this long after the first fix on, the
    # fit's state is published once a second, flagged "aligning", with the fit's own sigmas (0: never), once
    # its yaw is known to this (beyond it the linear sigma means little, and the attitude is a shrug).
    provisional_after_s: NonNegative = 2.0
    provisional_max_yaw_sigma_deg: Annotated[float, Range(0.0, 180.0, lo_open=True)] = 20.0

    def config_problems(self) -> list:
        return [("window_s", f"expected at most max_window_s ({self.max_window_s:g}), got {self.window_s:g}")] \
            if self.window_s > self.max_window_s else []


@dataclass
class ImuChecks:
    """What an IMU sample may be, and how made-up samples are integrated."""

    gap_s: Positive = 1.0  # a gap longer than this re-initialises
    # Samples a source made up over a dropout (ImuSample.filled) are integrated
    # with these densities: what the vehicle did there is unknown, not sensed.
    fill_accel_noise_mps2_rthz: Positive = 1.0
    fill_gyro_noise_radps_rthz: Positive = 0.1
    max_accel_mps2: Positive = 16 * 9.81  # 16 g as the sensors' data sheets round it
    max_gyro_radps: Positive = 35.0


@dataclass
class SmootherConfig:
    """The fixed-lag smoother, its keyframes, and a restart's weak priors."""

    lag_s: Annotated[float, Range(0.0, 3600.0, lo_open=True)] = 10.0
    keyframe_max_hz: Annotated[float, Range(0.0, 1000.0, lo_open=True)] = 10.0
    keyframe_min_hz: Annotated[float, Range(0.0, 1000.0, lo_open=True)] = 1.0
    kind: Annotated[str, OneOf("isam2", "batch")] = "isam2"  # or "batch" (Levenberg-Marquardt over the window each update)
    factorization: Annotated[str, OneOf("QR", "CHOLESKY")] = "QR"
    relinearize_threshold: Positive = 0.01
    rebase_min_slots: Count = 2000  # rebuild the smoother when its factor container is this large and 75 % empty
    extra_iterations: NonNegativeInt = 0  # more Gauss-Newton steps per keyframe (iSAM2 takes one)
    reset_pos_sigma_m: Positive = 10.0
    reset_vel_sigma_mps: Positive = 2.0
    reset_att_sigma_rad: Positive = 0.1

    def config_problems(self) -> list:
        return [("keyframe_min_hz", f"expected at most keyframe_max_hz ({self.keyframe_max_hz:g}), "
                                    f"got {self.keyframe_min_hz:g}")] if self.keyframe_min_hz > self.keyframe_max_hz else []


@dataclass
class NoiseFitConfig:
    """The IMU noise fitted to the log (:mod:`navfuse.fusion.noise_fit`): floors from the samples, a variance
    scale from dead-reckoning probes against the trusted GNSS."""

    from_samples: bool = True
    dynamics: bool = True  # each interval's noise grows with what its samples change by (propagation.SampleDifferences)
    probes: bool = True
    horizons_s: Annotated[tuple, Items(Range(0.0, lo_open=True), min_n=1, increasing=True)] = (2.0, 5.0, 10.0, 20.0)
    every_s: Positive = 2.0
    min_samples: Annotated[int, Range(2)] = 8
    k_max: Annotated[float, Range(1.0)] = 1e4
    apply_ratio: Annotated[float, Range(1.0)] = 1.25  # a new scale is applied when it differs from the one in use by this factor


@dataclass
class AttitudeAidConfig:
    """The autopilot's attitude fused where the IMU is too slow (:mod:`navfuse.fusion.attitude_aid`)."""

    below_imu_hz: NonNegative = 30.0  # aid only an IMU slower than this (0: never)
    every_s: Positive = 0.5
    roll_pitch_sigma_deg: Annotated[float, Range(0.0, 180.0, lo_open=True)] = 1.0
    yaw_sigma_deg: Annotated[float, Range(0.0, 180.0, lo_open=True)] = 3.0
    huber_k: Positive = 1.345


@dataclass
class MagConfig:
    """The magnetometer's heading (:mod:`navfuse.fusion.mag_aid`) and the alignment it allows."""

    enabled: bool = True
    every_s: Positive = 0.5  # at most one heading factor this often
    sigma_deg: Annotated[float, Range(0.0, 180.0, lo_open=True)] = 3.0  # one heading's sigma: the sensor's calibration and the model's declination
    huber_k: Positive = 1.345
    alpha: Probability = 1e-3  # the innovation gate's false-alarm probability
    reference_n: Count = 20  # samples whose median norm is the undisturbed field's size
    field_tolerance: Annotated[float, Range(0.0, 1.0, lo_open=True)] = 0.15  # relative change of the norm that marks a disturbance
    step_n: Count = 4  # fused headings whose mean innovation a disturbance's step is measured from
    align_yaw_sigma_deg: Annotated[float, Range(0.0, 180.0, lo_open=True)] = 5.0  # the yaw of a start from stillness and the magnetometer
    # The hard-iron offset from the log's own turns (fusion/hard_iron.py): fitted every hard_iron_every
    # samples (one per every_s) once there are hard_iron_min_n, over the latest hard_iron_window, until found.
    hard_iron: bool = True
    hard_iron_min_n: Annotated[int, Range(10)] = 60
    hard_iron_every: Count = 20
    hard_iron_window: Annotated[int, Range(10)] = 1200
    hard_iron_max_sigma: Annotated[float, Range(0.0, 1.0, lo_open=True)] = 0.02  # an axis is seen: its sigma over the field's size


@dataclass
class BaroConfig:
    sigma_m: Positive = 1.0
    offset_rw_m_rts: NonNegative = 0.05  # the offset's random walk (weather, datum)
    alpha: Probability = 1e-4  # the gate's false-alarm probability per sample (fusion/baro_gate.py)
    rejoin_s: Positive = 10.0  # off for this long: not a glitch, the offset starts again


@dataclass
class NavigatorConfig:
    imu: ImuNoise = field(default_factory=lambda: imu_grade("consumer"))
    noise_fit: NoiseFitConfig = field(default_factory=NoiseFitConfig)
    attitude_aid: AttitudeAidConfig = field(default_factory=AttitudeAidConfig)
    imu_checks: ImuChecks = field(default_factory=ImuChecks)
    gnss: GnssConfig = field(default_factory=GnssConfig)
    gnss_error: GnssErrorConfig = field(default_factory=GnssErrorConfig)  # its correlated error, considered
    # The GNSS integrity monitor (navfuse.gnss.integrity) gating every fix: on, as
    # the design wants it. Off gives the plain Gaussian GNSS factor.
    integrity: bool = True
    monitor: IntegrityConfig = field(default_factory=IntegrityConfig)  # its settings (its gate: monitor.alpha)
    align: AlignConfig = field(default_factory=AlignConfig)
    smoother: SmootherConfig = field(default_factory=SmootherConfig)
    baro: BaroConfig = field(default_factory=BaroConfig)
    mag: MagConfig = field(default_factory=MagConfig)
    pose_fix_huber_k: Positive = 1.345
    earth_rotation: bool = False  # compensate Earth rate and Coriolis (good IMUs)
    # Ground vehicles (cars: KITTI) do not slip sideways or jump: a prior that
    # the body-frame velocity's lateral and vertical parts are zero, this sigma.
    # None for aircraft.
    nonholonomic_sigma_mps: Optional[Positive] = None
    output_every: Count = 1  # a NavSolution every N IMU samples

    def to_dict(self) -> dict:
        return to_dict(self)

    @classmethod
    def from_dict(cls, d: dict, where: str = "") -> "NavigatorConfig":
        """From a (partial) dict. The flat names of config files before the groups (``lag_s``,
        ``gnss_h_sigma_floor_m``, ``integrity_alpha``...) are read into their groups (:data:`FLAT_NAMES`)."""
        if isinstance(d, dict):
            d = unflatten(d)
        try:
            return from_dict(cls, d, where)
        except TypeError as e:
            raise ConfigError(f"{where or 'navigator'}: {e}") from None

    @classmethod
    def flat(cls, **kw) -> "NavigatorConfig":
        """A config from the flat names (:data:`FLAT_NAMES`) and the group names alike, e.g.
        ``NavigatorConfig.flat(imu=noise, lag_s=20, nonholonomic_sigma_mps=0.05)``."""
        cfg = cls()
        for name, value in kw.items():
            if name in FLAT_NAMES:
                group, field_name = FLAT_NAMES[name]
                setattr(getattr(cfg, group), field_name, value)
            else:
                setattr(cfg, name, value)
        return cfg


# Settings' flat names (config files before the groups) -> (group, name in the group).
FLAT_NAMES = {
    **{f"gnss_{n}": ("gnss", n) for n in ("min_fix_type", "h_sigma_floor_m", "v_sigma_floor_m", "h_sigma_default_m",
                                          "v_sigma_default_m", "v_sigma_scale", "vel_sigma_floor_mps",
                                          "vel_sigma_default_mps", "lever_arm_m")},
    "use_gnss_velocity": ("gnss", "use_velocity"), "readmit_gap_s": ("gnss", "readmit_gap_s"),
    "readmit_blend_s": ("gnss", "readmit_blend_s"),
    **{f"align_{n}": ("align", n) for n in ("window_s", "max_window_s", "max_yaw_sigma_deg", "min_speed_mps",
                                            "course_fallback")},
    "init_vel_sigma_mps": ("align", "init_vel_sigma_mps"), "init_pos_sigma_floor_m": ("align", "init_pos_sigma_floor_m"),
    **{f"imu_{n}": ("imu_checks", n) for n in ("gap_s", "fill_accel_noise_mps2_rthz", "fill_gyro_noise_radps_rthz",
                                               "max_accel_mps2", "max_gyro_radps")},
    **{n: ("smoother", n) for n in ("lag_s", "keyframe_max_hz", "keyframe_min_hz", "factorization",
                                    "relinearize_threshold", "rebase_min_slots", "extra_iterations",
                                    "reset_pos_sigma_m", "reset_vel_sigma_mps", "reset_att_sigma_rad")},
    "baro_sigma_m": ("baro", "sigma_m"), "baro_offset_rw_m_rts": ("baro", "offset_rw_m_rts"),
    "integrity_alpha": ("monitor", "alpha"),
}


def unflatten(d: dict) -> dict:
    """A navigator settings dict with its flat names (:data:`FLAT_NAMES`) moved into their groups; the old
    ``smoother: "batch"`` string is ``smoother.kind``."""
    out = {k: v for k, v in d.items() if k not in FLAT_NAMES}
    if isinstance(out.get("smoother"), str):
        out["smoother"] = {"kind": out["smoother"]}
    for name, (group, field_name) in FLAT_NAMES.items():
        if name in d:
            g = out.setdefault(group, {})
            if isinstance(g, dict):
                g.setdefault(field_name, d[name])
    return out


def gnss_sigmas(g: GnssFix, c: NavigatorConfig) -> tuple[float, float]:
    """Horizontal and vertical 1-sigma (m) of a fix: the receiver's figures, defaults where absent, floors."""
    gc = c.gnss
    h = g.h_acc_m if g.h_acc_m and math.isfinite(g.h_acc_m) else gc.h_sigma_default_m
    v = g.v_acc_m * gc.v_sigma_scale if g.v_acc_m and math.isfinite(g.v_acc_m) else gc.v_sigma_default_m
    return max(h, gc.h_sigma_floor_m), max(v, gc.v_sigma_floor_m)


def fill_noise(c: NavigatorConfig, noise: Optional[ImuNoise] = None) -> ImuNoise:
    """The IMU model for samples a source made up (``ImuSample.filled``): the fill densities, or the sensor's if larger.

    Measured on KITTI's eight interpolated dropouts (1.5 s each) against the
    batch-smoothed track: the fill misses the rotation by 0.5-11 deg (10-20 %
    of the turn made in it) and the velocity by 0.5-1.1 m/s, i.e. about
    0.09 rad/s/rtHz in yaw and 0.4 m/s^2/rtHz per axis, which the defaults cover.
    """
    f, n = c.imu_checks, noise or c.imu
    return replace(n, accel_noise_mps2_rthz=max(n.accel_noise_mps2_rthz, f.fill_accel_noise_mps2_rthz),
                   gyro_noise_radps_rthz=max(n.gyro_noise_radps_rthz, f.fill_gyro_noise_radps_rthz),
                   gyro_rate_noise_rthz=0.0)
