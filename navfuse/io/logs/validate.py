"""What a reader may emit: every record's values finite and inside a physical range, checked at the source.

A damaged log can hold a NaN, an infinity or a value no sensor gives (an
acceleration of 1e30, a latitude of 400 deg, a barometer at 1e-45 Pa) in a
message that frames and decodes correctly. Such a value must not reach the
estimator. :func:`screen` checks one record: a bad *essential* value (an IMU
axis, a fix's latitude) drops the record; a bad *optional* one (a fix's
velocity or accuracy, a barometer's pressure beside its altitude) is cleared
and the record kept. Each is counted as ``Type.field`` (``ReaderStats.invalid``)
and reported once, as the damaged regions are.

The ranges are generous, to hold any real sensor and any flight, and tight
enough that what passes cannot break the models downstream:

==================  =========================================================
ImuSample           each accelerometer axis <= 1000 m/s^2 (100 g), gyro <= 100 rad/s
GnssFix, Truth,     latitude in [-90, 90], longitude in [-180, 180] deg,
OnboardEstimate     altitude in [-1000, 100 000] m; each velocity axis <= 1000 m/s;
                    accuracies in [0, 100 000] m (velocity: [0, 1000] m/s)
BaroSample          altitude in [-1000, 40 000] m (the ISA model the barometer factor
                    inverts ends at 44 km); pressure in [100, 200 000] Pa
AttitudeRef         roll, pitch in [-pi, pi], yaw in [-2 pi, 2 pi]
MagSample           each axis finite, the norm above 0 and <= 1e7 (any unit: G, mG, nT)
==================  =========================================================

Comparisons are written so that a NaN fails them (``not lo <= x <= hi``).
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import replace
from typing import Any, Optional

from navfuse.types import AttitudeRef, BaroSample, GnssFix, ImuSample, MagSample, OnboardEstimate, Truth

ACCEL_MAX_MPS2 = 1000.0
GYRO_MAX_RADPS = 100.0
ALT_RANGE_M = (-1000.0, 100_000.0)
BARO_ALT_RANGE_M = (-1000.0, 40_000.0)
PRESSURE_RANGE_PA = (100.0, 200_000.0)
VEL_MAX_MPS = 1000.0
ACC_RANGE_M = (0.0, 100_000.0)
VEL_ACC_RANGE_MPS = (0.0, 1000.0)
MAG_NORM_MAX = 1e7


def _in(x, lo: float, hi: float) -> bool:
    try:
        return lo <= x <= hi
    except TypeError:  # None, or a value no reader should give
        return False


def _axes_within(v, limit: float) -> bool:
    try:
        return len(v) == 3 and all(-limit <= float(a) <= limit for a in v)
    except (TypeError, ValueError):
        return False


def _position_ok(rec) -> Optional[str]:
    """The essential fields of a position record: the first bad one's name, or None."""
    if not _in(rec.lat_deg, -90.0, 90.0):
        return "lat_deg"
    if not _in(rec.lon_deg, -180.0, 180.0):
        return "lon_deg"
    no_height = isinstance(rec.alt_m, float) and math.isnan(rec.alt_m) and not isinstance(rec, GnssFix)
    if not (no_height or _in(rec.alt_m, *ALT_RANGE_M)):
        return "alt_m"  # a reference may lack heights (NaN: SIMSTATE's); a fix may not
    return None


def _optional(rec, checks: dict, counts: Counter) -> Any:
    """``rec`` with each optional field that fails its check set to None (counted)."""
    bad = {name: None for name, ok in checks.items() if getattr(rec, name) is not None and not ok(getattr(rec, name))}
    for name in bad:
        counts[f"{type(rec).__name__}.{name}"] += 1
    return replace(rec, **bad) if bad else rec


_GNSS_OPTIONAL = {
    "vel_ned_mps": lambda v: _axes_within([a if not (isinstance(a, float) and math.isnan(a)) else 0.0 for a in v],
                                          VEL_MAX_MPS),  # a NaN vertical is "not given" (speed and course)
    "h_acc_m": lambda x: _in(x, *ACC_RANGE_M),
    "v_acc_m": lambda x: _in(x, *ACC_RANGE_M),
    "vel_acc_mps": lambda x: _in(x, *VEL_ACC_RANGE_MPS),
}
_REF_OPTIONAL = {
    "vel_ned_mps": lambda v: _axes_within(v, VEL_MAX_MPS),
    "rpy_rad": lambda r: _axes_within(r, 2.0 * math.pi),
}


def screen(rec: Any, counts: Counter) -> Optional[Any]:
    """The record as it may leave the reader: itself, a copy with bad optional values cleared, or None (dropped).
    ``counts`` gains one per bad value, keyed ``Type.field``."""
    name = type(rec).__name__
    bad: Optional[str] = None
    if isinstance(rec, ImuSample):
        bad = ("accel_mps2" if not _axes_within(rec.accel_mps2, ACCEL_MAX_MPS2) else
               "gyro_radps" if not _axes_within(rec.gyro_radps, GYRO_MAX_RADPS) else None)
    elif isinstance(rec, GnssFix):
        bad = _position_ok(rec)
        if bad is None:
            rec = _optional(rec, _GNSS_OPTIONAL, counts)
    elif isinstance(rec, (OnboardEstimate, Truth)):
        bad = _position_ok(rec)
        if bad is None:
            rec = _optional(rec, _REF_OPTIONAL, counts)
    elif isinstance(rec, BaroSample):
        rec = _optional(rec, {"alt_m": lambda x: _in(x, *BARO_ALT_RANGE_M),
                              "pressure_pa": lambda x: _in(x, *PRESSURE_RANGE_PA)}, counts)
        if rec.alt_m is None and rec.pressure_pa is None:
            return None  # nothing left: counted above
    elif isinstance(rec, AttitudeRef):
        r = rec.rpy_rad
        ok = _axes_within(r, 2.0 * math.pi) and abs(float(r[0])) <= math.pi and abs(float(r[1])) <= math.pi
        bad = None if ok else "rpy_rad"
    elif isinstance(rec, MagSample):
        ok = _axes_within(rec.field_frd, MAG_NORM_MAX) and 0.0 < math.hypot(*map(float, rec.field_frd)) <= MAG_NORM_MAX
        bad = None if ok else "field_frd"
    if bad is not None:
        counts[f"{name}.{bad}"] += 1
        return None
    return rec


def invalid_warning(counts: Counter) -> Optional[str]:
    """One line for the reader's warnings, or None when every value was good."""
    if not counts:
        return None
    parts = ", ".join(f"{k} x{n}" for k, n in sorted(counts.items()))
    return (f"{sum(counts.values())} value(s) not finite or out of physical range, left out at the source "
            f"({parts})")
