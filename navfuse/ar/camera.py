"""Camera pointing from platform and sensor angles, and where its rays meet the Earth.

MISB ST 0601 convention
-----------------------
Platform heading, pitch and roll (tags 5/6/7, or 90/91) are ZYX Euler angles of
the airframe in NED, as MAVLink's: ``R_ned_platform = Rz(heading) Ry(pitch) Rx(roll)``.
The sensor's relative azimuth, elevation and roll (tags 18/19/20) rotate the
sensor from the airframe the same way: ``R_platform_sensor = Rz(az) Ry(el) Rx(roll)``.
The boresight is the sensor's x axis, so the line of sight in NED is
``d_ned = R_ned_platform R_platform_sensor (1, 0, 0)``. The image's right and
down are the sensor's y and z axes: a pixel ray at normalised image
coordinates ``(u, v)`` in [-1, 1] is ``(1, u tan(hfov/2), v tan(vfov/2))`` in the sensor frame.

(The OpenCV camera frame of the rest of navfuse, z forward, x right, y down,
is ``R_sensor_cv = [[0,0,1],[1,0,0],[0,1,0]]`` away.)

Ground intersection
-------------------
``ray_ellipsoid(p_ecef, d_ecef, h)``: the first point where ``p + s d`` meets the
ellipsoid raised by ``h`` metres, ``(x^2 + y^2) / (a + h)^2 + z^2 / (b + h)^2 = 1``
(a quadratic in ``s``; the raised ellipsoid differs from a true constant-height
surface by millimetres at these heights).
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np

from navfuse.geo import R_ENU_NED, WGS84_A_M, WGS84_B_M, R_enu_ecef, ecef_to_lla, euler_zyx_to_R, lla_to_ecef


def R_ned_sensor_st0601(heading_deg: float, pitch_deg: float, roll_deg: float, az_deg: float, el_deg: float,
                        sensor_roll_deg: float) -> np.ndarray:
    """``R_ned_sensor`` from the ST 0601 platform and sensor-relative angles (degrees at this boundary)."""
    r = math.radians
    return euler_zyx_to_R(r(roll_deg), r(pitch_deg), r(heading_deg)) @ euler_zyx_to_R(
        r(sensor_roll_deg), r(el_deg), r(az_deg))


def ned_to_ecef_vec(d_ned: np.ndarray, lat_deg: float, lon_deg: float) -> np.ndarray:
    """A direction from local NED axes at (lat, lon) to ECEF axes."""
    return R_enu_ecef(lat_deg, lon_deg).T @ (R_ENU_NED @ np.asarray(d_ned, dtype=float))


def ray_ellipsoid(p_ecef: np.ndarray, d_ecef: np.ndarray, h_m: float = 0.0) -> Optional[np.ndarray]:
    """First intersection of the ray ``p + s d`` (s > 0) with the ellipsoid raised by ``h_m``; None if it misses."""
    a2 = (WGS84_A_M + h_m) ** 2
    b2 = (WGS84_B_M + h_m) ** 2
    p = np.asarray(p_ecef, dtype=float)
    d = np.asarray(d_ecef, dtype=float)
    w = np.array([1.0 / a2, 1.0 / a2, 1.0 / b2])
    A = float(np.sum(w * d * d))
    B = 2.0 * float(np.sum(w * p * d))
    C = float(np.sum(w * p * p)) - 1.0
    disc = B * B - 4 * A * C
    if disc < 0:
        return None
    sq = math.sqrt(disc)
    for s in sorted(((-B - sq) / (2 * A), (-B + sq) / (2 * A))):
        if s > 0:
            return p + s * d
    return None


def pixel_ray_sensor(u: float, v: float, hfov_deg: float, vfov_deg: float) -> np.ndarray:
    """Unit ray in the sensor frame for normalised image coordinates (u right, v down, in [-1, 1])."""
    d = np.array([1.0, u * math.tan(math.radians(hfov_deg) / 2), v * math.tan(math.radians(vfov_deg) / 2)])
    return d / np.linalg.norm(d)


def ground_point(lat_deg: float, lon_deg: float, alt_m: float, R_ned_sensor: np.ndarray, ray_sensor: np.ndarray,
                 ground_h_m: float, slant_m: Optional[float] = None) -> Optional[tuple[float, float, float]]:
    """Geodetic point seen along ``ray_sensor``: at ``slant_m`` along it, or on the ellipsoid raised to ``ground_h_m``."""
    p = lla_to_ecef(lat_deg, lon_deg, alt_m)
    d = ned_to_ecef_vec(R_ned_sensor @ ray_sensor, lat_deg, lon_deg)
    hit = p + slant_m * d if slant_m is not None else ray_ellipsoid(p, d, ground_h_m)
    if hit is None:
        return None
    la, lo, h = ecef_to_lla(hit)
    return float(la), float(lo), float(h)


def range_height_point(lat_deg: float, lon_deg: float, alt_m: float, d_ned: np.ndarray, slant_m: float,
                       ground_h_m: float) -> Optional[tuple[float, float, float]]:
    """The point at ``slant_m`` from the sensor, in the vertical plane of ``d_ned``, at height ``ground_h_m``.

    Range and height fix the depression; the line of sight gives the azimuth
    only. At a 3 km slant range a 0.1 deg error of the sensor's elevation moves
    the point along the range by 5 m / sin(depression); this reads the
    depression off the packet's own range and frame-centre elevation instead.
    Solved by bisection on the depression (height falls monotonically with it);
    None when no depression in (0, 90] deg reaches the height.
    """
    d = np.asarray(d_ned, dtype=float)
    az = math.atan2(d[1], d[0])
    p = lla_to_ecef(lat_deg, lon_deg, alt_m)

    def height(dep: float) -> float:
        v = np.array([math.cos(dep) * math.cos(az), math.cos(dep) * math.sin(az), math.sin(dep)])
        return float(ecef_to_lla(p + slant_m * ned_to_ecef_vec(v, lat_deg, lon_deg))[2])

    lo, hi = 1e-4, math.pi / 2
    if not (height(lo) >= ground_h_m >= height(hi)):
        return None
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if height(mid) > ground_h_m else (lo, mid)
    v = np.array([math.cos(lo) * math.cos(az), math.cos(lo) * math.sin(az), math.sin(lo)])
    la, lo_, h = ecef_to_lla(p + slant_m * ned_to_ecef_vec(v, lat_deg, lon_deg))
    return float(la), float(lo_), float(h)
