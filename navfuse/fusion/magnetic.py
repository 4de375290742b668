"""The magnetometer's heading: the Earth's field from the World Magnetic Model, tilt compensation, a yaw factor.

Conventions: MAVLink's (NED navigation axes, FRD body, ``R_ned_frd = Rz(yaw)
Ry(pitch) Rx(roll)``, yaw from north towards east). The Earth's field in NED
is ``(H cos D, H sin D, Z)``, ``D`` the declination. A field ``m`` measured in
FRD, levelled with the roll and pitch, is

    m_l = Ry(pitch) Rx(roll) m = Rz(-yaw) m_ned = (H cos(D - yaw), H sin(D - yaw), Z),

so the heading is ``yaw = D - atan2(m_l,y, m_l,x)`` (:func:`heading_rad`).
``D`` comes from the World Magnetic Model (pygeomag, the model whose epoch
covers the flight's date; :func:`earth_field`).

The factor (:func:`yaw_factor`) is on the yaw of ``X(k)`` (``R_enu_frd``, right
perturbation ``R Exp(d)``): with ``R_ned = R_NED_ENU R``, ``yaw =
atan2(r10, r00)`` and ``d r_i0 = r_i1 d_z - r_i2 d_y``, so

    d yaw / d d = (0, a r02 - b r12, b r11 - a r01) / (a^2 + b^2),   a = r10, b = r00.
"""
from __future__ import annotations

import datetime as _dt
import math
from functools import lru_cache
from typing import Optional
import gtsam
import numpy as np

from navfuse.geo import R_NED_ENU, euler_from_R_enu_frd, rot_x, rot_y, wrap_pi

# (first year, pygeomag's coefficient file): the newest model whose epoch began before the date
WMM_MODELS = ((2025.0, "wmm/WMM_2025.COF"), (2020.0, "wmm/WMM_2020.COF"), (2015.0, "wmm/WMM_2015v2.COF"),
              (2010.0, "wmm/WMM_2010.COF"))
DEFAULT_YEAR = 2025.0  # a log with no date: the newest model at its epoch (deterministic), said in the event


UNIX_PLAUSIBLE_S = (1e9, 4102444800.0)  # 2001-09-09 to 2100: a date, not a boot clock or a glitch


def plausible_unix(unix_s: Optional[float]) -> bool:
    """A Unix time that can be a log's date (a damaged stamp reads as the year 424447)."""
    return unix_s is not None and math.isfinite(unix_s) and UNIX_PLAUSIBLE_S[0] <= unix_s <= UNIX_PLAUSIBLE_S[1]


def decimal_year(unix_s: float) -> float:
    """The date of a Unix time as a decimal year (UTC)."""
    d = _dt.datetime.fromtimestamp(unix_s, tz=_dt.timezone.utc)
    start = _dt.datetime(d.year, 1, 1, tzinfo=_dt.timezone.utc)
    end = _dt.datetime(d.year + 1, 1, 1, tzinfo=_dt.timezone.utc)
    return d.year + (d - start).total_seconds() / (end - start).total_seconds()


@lru_cache(maxsize=8)
def _model(cof: str):
    from pygeomag import GeoMag

    return GeoMag(coefficients_file=cof)


def earth_field(lat_deg: float, lon_deg: float, alt_m: float, year: float) -> tuple[float, float, float, str]:
    """``(declination rad, inclination rad, total intensity nT, model)`` at a place and a decimal year."""
    cof = next((c for y0, c in WMM_MODELS if year >= y0), WMM_MODELS[-1][1])
    r = _model(cof).calculate(glat=float(lat_deg), glon=float(lon_deg), alt=float(alt_m) / 1000.0, time=float(year),
                              allow_date_outside_lifespan=True)
    return math.radians(r.d), math.radians(r.i), float(r.f), cof.split("/")[-1].removesuffix(".COF")


def heading_rad(m_frd: np.ndarray, roll_rad: float, pitch_rad: float, declination_rad: float) -> float:
    """True heading (module doc) of field ``m_frd`` measured at ``roll``, ``pitch``, wrapped to (-pi, pi]."""
    m_l = rot_y(pitch_rad) @ rot_x(roll_rad) @ np.asarray(m_frd, float)
    return float(wrap_pi(declination_rad - math.atan2(m_l[1], m_l[0])))


def yaw_of(R_enu_frd: np.ndarray) -> float:
    return euler_from_R_enu_frd(R_enu_frd)[2]


def yaw_jacobian(R_enu_frd: np.ndarray) -> np.ndarray:
    """``d yaw / d d`` for ``R Exp(d)`` (module doc), a 3-vector."""
    R = R_NED_ENU @ np.asarray(R_enu_frd, float)
    a, b = R[1, 0], R[0, 0]
    n = a * a + b * b
    if n < 1e-12:  # pitch at +-90 deg: no yaw
        return np.zeros(3)
    return np.array([0.0, a * R[0, 2] - b * R[1, 2], b * R[1, 1] - a * R[0, 1]]) / n


def yaw_factor(key: int, yaw_meas_rad: float, sigma_rad: float, huber_k: float):
    """``e = wrap(yaw(X) - yaw_meas)`` on pose ``key``, Huber-robust (a field a motor or steel bends)."""

    def error(this, values, H):
        R = values.atPose3(this.keys()[0]).rotation().matrix()
        e = float(wrap_pi(yaw_of(R) - yaw_meas_rad))
        if H is not None:
            J = np.zeros((1, 6))
            J[0, :3] = yaw_jacobian(R)
            H[0] = J
        return np.array([e])

    noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(huber_k),
                                           gtsam.noiseModel.Isotropic.Sigma(1, sigma_rad))
    return gtsam.CustomFactor(noise, [key], error)


def yaw_variance(R_enu_frd: np.ndarray, P_att_body: np.ndarray) -> float:
    """The yaw's variance from the attitude's 3x3 body-frame covariance."""
    J = yaw_jacobian(R_enu_frd)
    return float(J @ np.asarray(P_att_body, float) @ J)
