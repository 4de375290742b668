"""Measurement and solution records: the vocabulary between sources, estimator and outputs.

Every record carries ``t``: float64 seconds on the run's single clock (the
vehicle's boot time for MAVLink and DataFlash logs; the data set's own clock for
the other readers). Units are SI and frames are in the field names (see
:mod:`navfuse.geo` for the conventions): ``accel_mps2`` is specific force in the
sensor frame (FRD for autopilot IMUs), ``vel_ned_mps`` a velocity in NED axes,
``rpy_rad`` MAVLink ZYX Euler angles of the FRD body in NED. Geodetic latitude
and longitude are in degrees, heights in metres (MSL as logs give them).

``source`` names where a record came from (``"HIGHRES_IMU"``, ``"DF:GPS[0]"``,
``"kitti"``...), so a consumer can tell instances apart and a report can say
what was used.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Optional, Union

import numpy as np


class GnssState(str, Enum):
    """The integrity monitor's verdict on the GNSS: trusted -> suspect -> rejected -> probation -> trusted.

    A ``str`` whose value is the name written in trajectory.csv and the feed.
    """

    TRUSTED = "trusted"
    SUSPECT = "suspect"
    REJECTED = "rejected"
    PROBATION = "probation"

    __str__ = str.__str__
    __format__ = str.__format__


class EventKind(str, Enum):
    """What an event in events.jsonl (and the feed's ``event`` messages) reports."""

    ORIGIN = "origin"
    INITIALISED = "initialised"
    REINITIALISE = "reinitialise"
    SMOOTHER_RESET = "smoother_reset"
    IMU_GAP = "imu_gap"
    IMU_REJECTED = "imu_rejected"
    POSE_FIX_REJECTED = "pose_fix_rejected"
    GNSS_LOST = "gnss_lost"
    GNSS_RESET = "gnss_reset"
    GNSS_BLEND = "gnss_blend"
    GNSS_PROBATION = "gnss_probation"
    GNSS_READMITTED = "gnss_readmitted"
    SPOOF_SUSPECTED = "spoof_suspected"
    SPOOF_CONFIRMED = "spoof_confirmed"
    ATTACK_START = "attack_start"
    ATTACK_END = "attack_end"

    __str__ = str.__str__
    __format__ = str.__format__


@dataclass(frozen=True)
class Event:
    """One event: ``t`` on the run's clock, its ``kind``, a sentence for a person (``detail``), who said it
    (``origin``: ``"reader"``, ``"scenario"`` or the estimator's name) and any figures (``extra``)."""

    t: float
    kind: str
    detail: str = ""
    origin: str = ""
    extra: tuple = ()

    @classmethod
    def of(cls, d: dict, origin: str = "") -> "Event":
        """From the dict an estimator appends (``{"t", "kind", "detail", ...}``)."""
        extra = tuple((k, v) for k, v in d.items() if k not in ("t", "kind", "detail", "from"))
        return cls(float(d["t"]), d["kind"], d.get("detail", ""), origin or d.get("from", ""), extra)

    def as_dict(self) -> dict:
        """The events.jsonl form: ``{"t", "kind", "detail", ..., "from"}``."""
        return {"t": self.t, "kind": self.kind, "detail": self.detail, **dict(self.extra), "from": self.origin}


@dataclass(slots=True)
class ImuSample:
    """Specific force (m/s^2, gravity included: ~-9.81 on z at rest in FRD) and angular rate."""

    t: float
    accel_mps2: np.ndarray
    gyro_radps: np.ndarray
    source: str = ""
    # Not a measurement: the source filled a dropout with it (KITTI's files
    # interpolate linearly over gaps of 1.5 s). The Navigator integrates it with
    # the fill noise of its config, so a made-up turn does not pass as sensed.
    filled: bool = False


@dataclass(slots=True)
class GnssFix:
    """A GNSS receiver solution as the receiver reported it.

    ``h_acc_m``/``v_acc_m`` are 1-sigma-like accuracies when the message has them
    (HDOP/VDOP-derived or EPH/EPV otherwise; ``None`` when unknown). ``fix_type``
    follows MAVLink's GPS_FIX_TYPE (0-1 no fix, 2 2D, 3 3D, 4 DGPS, 5 RTK float,
    6 RTK fixed). ``jamming_state``/``spoofing_state`` are the receiver's own
    flags where the message carries them (MAVLink GPS_JAMMING_STATE /
    GPS_SPOOFING_STATE: 0 unknown, 1 ok, 2 mitigated, 3 detected): evidence, not
    verdicts. ``gps_time_s`` is the receiver's own time stamp when known.
    """

    t: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    vel_ned_mps: Optional[np.ndarray]
    h_acc_m: Optional[float]
    v_acc_m: Optional[float]
    fix_type: int
    n_sats: int
    source: str = ""
    vel_acc_mps: Optional[float] = None
    gps_time_s: Optional[float] = None
    jamming_state: Optional[int] = None
    spoofing_state: Optional[int] = None


@dataclass(slots=True)
class MagSample:
    """The magnetometer: the field in the body frame (FRD), in the log's unit (gauss or milligauss: only its
    direction and its relative size are used), calibrated as the autopilot logged it."""

    t: float
    field_frd: np.ndarray
    source: str = ""


@dataclass(slots=True)
class BaroSample:
    """Barometric altitude (m, as the autopilot computes it) and pressure (Pa) when known."""

    t: float
    alt_m: Optional[float]
    pressure_pa: Optional[float] = None
    source: str = ""


@dataclass(slots=True)
class AttitudeRef:
    """The autopilot's own attitude: a reference for comparison; fused only where the log's IMU is too slow to
    integrate alone (:mod:`navfuse.fusion.attitude_aid`)."""

    t: float
    rpy_rad: np.ndarray
    source: str = ""


@dataclass(slots=True)
class _PositionRecord:
    """A full navigation state from somewhere else than navfuse (shared fields)."""

    t: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    vel_ned_mps: Optional[np.ndarray] = None
    rpy_rad: Optional[np.ndarray] = None
    source: str = ""


@dataclass(slots=True)
class OnboardEstimate(_PositionRecord):
    """The autopilot's own navigation solution (GLOBAL_POSITION_INT, POS, GPOS...).

    A reference to compare against when a log has no truth; never fused.
    """


@dataclass(slots=True)
class Truth(_PositionRecord):
    """Ground truth (simulator state, RTK reference). Never fused; used for metrics.

    ``alt_m`` is NaN where the source has no height (ArduPilot's SIMSTATE).
    """


@dataclass(slots=True)
class CameraEvent:
    """A camera shutter event logged by the autopilot, with its own pose tag when given."""

    t: float
    seq: int
    lat_deg: Optional[float] = None
    lon_deg: Optional[float] = None
    alt_m: Optional[float] = None
    rpy_rad: Optional[np.ndarray] = None
    source: str = ""


@dataclass(slots=True)
class GimbalAttitude:
    """Gimbal device attitude ``q_wxyz`` = R_frame_cam-mount, Hamilton (w, x, y, z).

    ``frame`` is ``"earth"`` (relative to NED) or ``"vehicle"`` (relative to the
    body, or yaw relative to the vehicle heading: MAVLink's
    GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME), as the message's flags say.
    """

    t: float
    q_wxyz: np.ndarray
    frame: str
    flags: int = 0
    source: str = ""


@dataclass(slots=True)
class MissionItem:
    """One mission (route) item as uploaded to or read from the vehicle."""

    t: float
    seq: int
    command: int
    frame: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    params: tuple = ()
    source: str = ""


@dataclass(slots=True)
class StreamEvent:
    """Something a reader had to handle in the stream (a clock jump, a reboot...)."""

    t: float
    kind: str
    detail: str = ""


@dataclass(slots=True)
class CameraFrame:
    """A video frame: pixels in memory, an image file, or frame ``index`` of the video file ``path``;
    with the gimbal and intrinsics at ``t``. :func:`navfuse.io.frames.load_image` reads any of them."""

    t: float
    image: Optional[np.ndarray] = None
    path: Optional[str] = None
    gimbal: Any = None
    intrinsics: Any = None
    index: Optional[int] = None  # frame number in the video ``path`` (0 first); None: ``path`` is an image


@dataclass(slots=True)
class PoseFix:
    """An absolute pose fix from a registration front end.

    6-DoF: ``T_enu_body`` a gtsam ``Pose3``, ``covariance`` 6x6 in gtsam's
    tangent ordering (rotation first, then translation, in the body frame).
    Position-only: ``T_enu_body`` a ``Pose3`` or an ENU point, ``covariance``
    3x3 of the ENU position.

    ``fusion_scale``: the factor's covariance is ``covariance * fusion_scale``.
    Consecutive fixes that share their error (the same stretch of map) each
    carry less than one independent fix's information: their correlation time
    over their spacing (:mod:`navfuse.gnss.crosscheck`). ``covariance`` stays
    the one fix's, for its gates and its NIS.
    """

    t: float
    T_enu_body: Any
    covariance: np.ndarray
    source: str
    quality: dict = field(default_factory=dict)
    fusion_scale: float = 1.0


@dataclass(slots=True)
class NavSolution:
    """The estimator's output at ``t``: position, velocity, attitude and uncertainty.

    ``covariance`` is 9x9 over (attitude [rad, body], position [m, ENU],
    velocity [m/s, ENU]); ``lla`` is (lat_deg, lon_deg, alt_m); ``gnss_state``
    is the integrity monitor's state (:class:`GnssState`). An estimator emitting at IMU rate
    may pass ``derive`` instead of ``lla``/``covariance``: a function giving
    both, called on first access (most outputs of a replay are never read).
    """

    t: float
    p_enu: np.ndarray
    v_enu: np.ndarray
    R_enu_body: np.ndarray
    gnss_state: str = "trusted"
    flags: tuple = ()
    _lla: Optional[tuple] = None
    _covariance: Optional[np.ndarray] = None
    derive: Optional[Any] = None

    @property
    def lla(self) -> tuple:
        if self._lla is None:
            self._lla, self._covariance = self.derive()
        return self._lla

    @property
    def covariance(self) -> np.ndarray:
        if self._covariance is None:
            self._lla, self._covariance = self.derive()
        return self._covariance

    @property
    def sigma_enu_m(self) -> np.ndarray:
        """1-sigma of the position along E, N, U."""
        return np.sqrt(np.diag(self.covariance)[3:6])


Measurement = Union[ImuSample, GnssFix, BaroSample, MagSample, AttitudeRef, OnboardEstimate, Truth,
                    CameraEvent, GimbalAttitude, MissionItem, StreamEvent, CameraFrame, PoseFix]
