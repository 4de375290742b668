"""Geodesy and rotations: the one place where navfuse's frame conventions live.

Conventions (decided once; every other module follows them)
-----------------------------------------------------------
Units
    SI inside: metres, seconds, m/s, rad, rad/s. Rotation angles are radians
    everywhere inside the package. Geodetic latitude and longitude are the one
    exception: they name a *place* and are carried in degrees (``lat_deg``,
    ``lon_deg``), as every log, file and CLI gives them; they become radians only
    inside the functions of this module.

Earth model
    WGS84 ellipsoid, a = 6378137 m, f = 1/298.257223563. Heights are ellipsoidal
    (``alt_m``). Logs give heights above mean sea level; navfuse uses them as they
    are inside one run: a constant geoid offset over the few kilometres of a
    flight cancels in the local frame.

ECEF
    Earth-centred, Earth-fixed: x through (0 N, 0 E), z through the north pole.

Navigation frame: local ENU
    East-North-Up tangent frame at a geodetic origin (the first trusted fix or the
    world's origin). Gravity points along -U. ``p_enu = R_enu_ecef(origin) @
    (p_ecef - p_ecef(origin))`` with::

        R_enu_ecef = [[-sin(lon),           cos(lon),          0       ],
                      [-sin(lat)*cos(lon), -sin(lat)*sin(lon), cos(lat)],
                      [ cos(lat)*cos(lon),  cos(lat)*sin(lon), sin(lat)]]

    NED (MAVLink's local frame) is the same origin with axes (N, E, D):
    ``p_ned = R_NED_ENU @ p_enu``, ``R_NED_ENU = [[0,1,0],[1,0,0],[0,0,-1]]``
    (its own inverse).

Body frame
    FRD (x forward, y right, z down), as MAVLink and the autopilots. FLU is
    ``R_FLU_FRD = diag(1, -1, -1)`` (its own inverse). IMU extrinsics are a
    gtsam ``Pose3`` named ``body_P_sensor``.

Rotation matrices
    ``R_a_b`` maps coordinates in frame b to frame a: ``v_a = R_a_b @ v_b``; it is
    also the attitude of b in a. Composition: ``R_a_c = R_a_b @ R_b_c``. Poses
    ``T_a_b`` likewise (gtsam ``Pose3(R_a_b, p_a)``).

Quaternions
    Hamilton, scalar first ``(w, x, y, z)``, unit, representing ``R_a_b`` as
    above (MAVLink's ATTITUDE_QUATERNION and GIMBAL_DEVICE_ATTITUDE_STATUS use
    the same order and sense). Sign is normalised to ``w >= 0``.

Euler angles
    ZYX intrinsic yaw-pitch-roll as MAVLink's ATTITUDE:
    ``R_ned_frd = Rz(yaw) @ Ry(pitch) @ Rx(roll)``; yaw from north towards east,
    pitch nose up positive, roll right wing down positive. The attitude in the
    navigation frame is ``R_enu_frd = R_ENU_NED @ R_ned_frd``.

Camera frame
    OpenCV: x right, y down, z forward (the boresight). A gimbal (or sensor)
    frame is FRD-like with the boresight along x (MAVLink gimbal, MISB ST
    0601): ``R_gimbal_cam = R_SENSOR_CV``, so a frame's camera attitude from its
    gimbal report is ``R_enu_cam = R_ENU_NED @ R_ned_gimbal @ R_SENSOR_CV``
    (:func:`R_enu_cam_of_gimbal`).

Gravity
    Standard gravity ``G0_MPS2`` = 9.80665 m/s^2 (the IMU models, the unit
    conversion of milli-g, the EKF); the navigation frame's gravity is
    ``(0, 0, -G0_MPS2)`` in ENU.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

# WGS84 defining constants and derived values.
WGS84_A_M = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_B_M = WGS84_A_M * (1.0 - WGS84_F)
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared
WGS84_EP2 = WGS84_E2 / (1.0 - WGS84_E2)  # second eccentricity squared

R_NED_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
R_ENU_NED = R_NED_ENU  # a swap of N/E and a flip of U/D is its own inverse
R_FLU_FRD = np.diag([1.0, -1.0, -1.0])
R_FRD_FLU = R_FLU_FRD
R_SENSOR_CV = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # OpenCV axes in the sensor frame
G0_MPS2 = 9.80665  # standard gravity


def R_enu_cam_of_gimbal(R_ned_gimbal) -> np.ndarray:
    """The OpenCV camera's attitude in ENU from the gimbal's in NED: ``R_ENU_NED R_ned_gimbal R_SENSOR_CV``."""
    return R_ENU_NED @ np.asarray(R_ned_gimbal, dtype=float) @ R_SENSOR_CV


# --------------------------------------------------------------------------
# Geodetic <-> ECEF
# --------------------------------------------------------------------------

def lla_to_ecef(lat_deg, lon_deg, alt_m) -> np.ndarray:
    """Geodetic (WGS84) to ECEF, vectorised: returns ``(..., 3)`` metres.

    ``N = a / sqrt(1 - e^2 sin^2 lat)``; ``x = (N + h) cos lat cos lon``,
    ``y = (N + h) cos lat sin lon``, ``z = (N (1 - e^2) + h) sin lat``.
    """
    lat = np.radians(np.asarray(lat_deg, dtype=np.float64))
    lon = np.radians(np.asarray(lon_deg, dtype=np.float64))
    h = np.asarray(alt_m, dtype=np.float64)
    sin_lat, cos_lat = np.sin(lat), np.cos(lat)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * sin_lat * sin_lat)
    x = (n + h) * cos_lat * np.cos(lon)
    y = (n + h) * cos_lat * np.sin(lon)
    z = (n * (1.0 - WGS84_E2) + h) * sin_lat
    return np.stack(np.broadcast_arrays(x, y, z), axis=-1)


def ecef_to_lla(p_ecef) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ECEF to geodetic (WGS84), vectorised: returns ``(lat_deg, lon_deg, alt_m)``.

    Bowring's method iterated on the parametric latitude ``beta``::

        lat = atan2(z + e'^2 b sin^3 beta,  p - e^2 a cos^3 beta),
        beta = atan2((1 - f) sin lat, cos lat),     p = sqrt(x^2 + y^2)

    Three iterations reach machine precision from the surface to orbit. The
    height ``h = p cos lat + z sin lat - a sqrt(1 - e^2 sin^2 lat)`` has no
    singularity at the poles (unlike ``p / cos lat - N``). Longitude at the
    poles, where it is undefined, is ``atan2(y, x)`` (0 on the axis itself).
    """
    p_ecef = np.asarray(p_ecef, dtype=np.float64)
    if p_ecef.ndim == 1:
        return _ecef_to_lla_scalar(float(p_ecef[0]), float(p_ecef[1]), float(p_ecef[2]))
    x, y, z = p_ecef[..., 0], p_ecef[..., 1], p_ecef[..., 2]
    p = np.hypot(x, y)
    lon = np.arctan2(y, x)
    beta = np.arctan2(z, (1.0 - WGS84_F) * p)
    for _ in range(3):
        sin_b, cos_b = np.sin(beta), np.cos(beta)
        lat = np.arctan2(z + WGS84_EP2 * WGS84_B_M * sin_b**3,
                         p - WGS84_E2 * WGS84_A_M * cos_b**3)
        beta = np.arctan2((1.0 - WGS84_F) * np.sin(lat), np.cos(lat))
    sin_lat, cos_lat = np.sin(lat), np.cos(lat)
    h = p * cos_lat + z * sin_lat - WGS84_A_M * np.sqrt(1.0 - WGS84_E2 * sin_lat * sin_lat)
    return np.degrees(lat), np.degrees(lon), h


def _ecef_to_lla_scalar(x: float, y: float, z: float) -> tuple[float, float, float]:
    """:func:`ecef_to_lla` for one point with ``math`` (the same iterations, ~20x faster than numpy)."""
    p = math.hypot(x, y)
    lon = math.atan2(y, x)
    beta = math.atan2(z, (1.0 - WGS84_F) * p)
    for _ in range(3):
        sb, cb = math.sin(beta), math.cos(beta)
        lat = math.atan2(z + WGS84_EP2 * WGS84_B_M * sb**3, p - WGS84_E2 * WGS84_A_M * cb**3)
        beta = math.atan2((1.0 - WGS84_F) * math.sin(lat), math.cos(lat))
    sl, cl = math.sin(lat), math.cos(lat)
    h = p * cl + z * sl - WGS84_A_M * math.sqrt(1.0 - WGS84_E2 * sl * sl)
    return math.degrees(lat), math.degrees(lon), h


# --------------------------------------------------------------------------
# ECEF <-> local ENU / NED
# --------------------------------------------------------------------------

def R_enu_ecef(lat_deg: float, lon_deg: float) -> np.ndarray:
    """Rotation from ECEF axes to the ENU axes at (lat, lon); see the module docstring."""
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    return np.array([[-so, co, 0.0],
                     [-sl * co, -sl * so, cl],
                     [cl * co, cl * so, sl]])


@dataclass(frozen=True)
class LocalFrame:
    """A local ENU navigation frame anchored at a geodetic origin.

    All conversions are exact rotations and translations of ECEF (no flat-Earth
    approximation), so they hold at any distance from the origin.
    """

    lat0_deg: float
    lon0_deg: float
    alt0_m: float

    @cached_property
    def p0_ecef(self) -> np.ndarray:
        return lla_to_ecef(self.lat0_deg, self.lon0_deg, self.alt0_m)

    @cached_property
    def R_enu_ecef(self) -> np.ndarray:
        return R_enu_ecef(self.lat0_deg, self.lon0_deg)

    def ecef_to_enu(self, p_ecef) -> np.ndarray:
        d = np.asarray(p_ecef, dtype=np.float64) - self.p0_ecef
        return d @ self.R_enu_ecef.T

    def enu_to_ecef(self, p_enu) -> np.ndarray:
        return np.asarray(p_enu, dtype=np.float64) @ self.R_enu_ecef + self.p0_ecef

    def lla_to_enu(self, lat_deg, lon_deg, alt_m) -> np.ndarray:
        """Geodetic to local ENU metres, ``(..., 3)``."""
        return self.ecef_to_enu(lla_to_ecef(lat_deg, lon_deg, alt_m))

    def enu_to_lla(self, p_enu) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Local ENU metres to geodetic ``(lat_deg, lon_deg, alt_m)``."""
        return ecef_to_lla(self.enu_to_ecef(p_enu))

    def lla_to_ned(self, lat_deg, lon_deg, alt_m) -> np.ndarray:
        return enu_to_ned(self.lla_to_enu(lat_deg, lon_deg, alt_m))

    def ned_to_lla(self, p_ned) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.enu_to_lla(ned_to_enu(p_ned))

    def vec_ned_to_enu(self, v_ned) -> np.ndarray:
        """A free vector (velocity) from NED to ENU axes at the origin."""
        return ned_to_enu(v_ned)


def enu_to_ned(v_enu) -> np.ndarray:
    """(E, N, U) -> (N, E, D) for points or vectors, ``(..., 3)``."""
    v = np.asarray(v_enu, dtype=np.float64)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def ned_to_enu(v_ned) -> np.ndarray:
    """(N, E, D) -> (E, N, U) for points or vectors, ``(..., 3)``."""
    return enu_to_ned(v_ned)  # the swap is its own inverse


# --------------------------------------------------------------------------
# Rotations
# --------------------------------------------------------------------------

def rot_x(angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_axis(axis, angle_rad: float) -> np.ndarray:
    """Rodrigues: the rotation by ``angle_rad`` about the unit vector ``axis`` (right-handed),
    ``I + sin(a) K + (1 - cos(a)) K^2`` with ``K = skew(axis)``."""
    K = skew(np.asarray(axis, float) / np.linalg.norm(axis))
    return np.eye(3) + math.sin(angle_rad) * K + (1.0 - math.cos(angle_rad)) * (K @ K)


def euler_zyx_to_R(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """MAVLink Euler angles to ``R_ned_frd = Rz(yaw) Ry(pitch) Rx(roll)``."""
    return rot_z(yaw_rad) @ rot_y(pitch_rad) @ rot_x(roll_rad)


def R_to_euler_zyx(R) -> tuple[float, float, float]:
    """Inverse of :func:`euler_zyx_to_R`: ``(roll, pitch, yaw)`` in radians.

    Yaw and roll in (-pi, pi], pitch in [-pi/2, pi/2]. At pitch = +-pi/2 (gimbal
    lock) roll is set to 0 and the whole rotation about the vertical goes to yaw.
    """
    R = np.asarray(R, dtype=np.float64)
    sin_pitch = float(np.clip(-R[2, 0], -1.0, 1.0))
    pitch = float(np.arcsin(sin_pitch))
    if abs(sin_pitch) > 1.0 - 1e-12:
        roll = 0.0
        yaw = float(np.arctan2(-R[0, 1], R[1, 1]))
    else:
        roll = float(np.arctan2(R[2, 1], R[2, 2]))
        yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    return roll, pitch, yaw


def quat_to_R(q) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` to rotation matrix (normalised first)."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def R_to_quat(R) -> np.ndarray:
    """Rotation matrix to unit quaternion ``(w, x, y, z)`` with ``w >= 0``.

    Shepperd's method: pivot on the largest of ``w^2, x^2, y^2, z^2`` (read from
    the trace and the diagonal) so no division by a small number occurs.
    """
    R = np.asarray(R, dtype=np.float64)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    diag = (tr, R[0, 0], R[1, 1], R[2, 2])
    k = int(np.argmax(diag))
    if k == 0:
        s = 2.0 * np.sqrt(1.0 + tr)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif k == 1:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif k == 2:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def quat_multiply(q1, q2) -> np.ndarray:
    """Hamilton product ``q1 * q2`` (the rotation ``R(q1) @ R(q2)``)."""
    w1, x1, y1, z1 = q1
    w2, x2, y2, z2 = q2
    return np.array([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ])


def R_enu_frd_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """Attitude in the navigation frame from MAVLink Euler angles (NED/FRD)."""
    return R_ENU_NED @ euler_zyx_to_R(roll_rad, pitch_rad, yaw_rad)


def euler_from_R_enu_frd(R_enu_frd) -> tuple[float, float, float]:
    """MAVLink ``(roll, pitch, yaw)`` from an attitude in the navigation frame."""
    return R_to_euler_zyx(R_NED_ENU @ np.asarray(R_enu_frd))


def wrap_pi(angle_rad):
    """Wrap angles to (-pi, pi]."""
    a = np.mod(np.asarray(angle_rad, dtype=np.float64) + np.pi, 2.0 * np.pi) - np.pi
    return np.where(a == -np.pi, np.pi, a)


def skew(v) -> np.ndarray:
    """``skew(v) @ u == cross(v, u)``."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


# --------------------------------------------------------------------------
# gtsam
# --------------------------------------------------------------------------

def to_rot3(R):
    """numpy rotation matrix -> ``gtsam.Rot3`` (re-orthonormalised by gtsam)."""
    import gtsam  # imported here so geo stays importable for pure-numpy users

    return gtsam.Rot3(np.asarray(R, dtype=np.float64))


def to_pose3(R_a_b, p_a):
    """``(R_a_b, p_a)`` -> ``gtsam.Pose3`` T_a_b."""
    import gtsam

    return gtsam.Pose3(to_rot3(R_a_b), gtsam.Point3(*np.asarray(p_a, dtype=np.float64)))


def from_pose3(T) -> tuple[np.ndarray, np.ndarray]:
    """``gtsam.Pose3`` -> ``(R_a_b, p_a)`` numpy arrays."""
    return np.asarray(T.rotation().matrix()), np.asarray(T.translation())
