"""PX4 ULog (.ulg) through pyulog: topics as typed records.

=================================  ==============================================
topic (instance 0 unless chosen)   record
=================================  ==============================================
``sensor_combined``                ``ImuSample`` (FRD body, m/s^2 and rad/s, at
                                   the gyro's stamp); its ``baro_alt_meter`` in
                                   logs before ``vehicle_air_data``
``vehicle_gps_position``, else     ``GnssFix``: position (``lat``/``lon`` 1e-7 deg
``sensor_gps``                     and ``alt`` mm, or the newer ``latitude_deg``,
                                   ``longitude_deg``, ``altitude_msl_m``), NED
                                   velocity when ``vel_ned_valid``, ``eph``/``epv``,
                                   ``s_variance_m_s`` (a sigma, despite its name),
                                   satellites, fix type (MAVLink's numbering),
                                   the jamming/spoofing states
``vehicle_magnetometer``           ``MagSample`` (gauss, FRD); sensor_combined's
                                   ``magnetometer_ga`` in older logs
``vehicle_air_data``               ``BaroSample`` (``baro_alt_meter``, Pa)
``vehicle_attitude``               ``AttitudeRef`` (``q`` = w, x, y, z: FRD to NED)
``vehicle_global_position``        ``OnboardEstimate`` (the EKF2's position)
``vehicle_global_position_ground   ``Truth`` (with the latest
truth``                            ``vehicle_attitude_groundtruth``)
=================================  ==============================================

pyulog parses the chosen topics whole (memory grows with them, not with the
rest of the log); the records leave in time order. A file whose header cannot
be parsed is a :class:`~navfuse.io.logs.base.LogError`; damage inside it
(pyulog resyncs on the next valid message) and the logger's own dropouts are
warnings, and a row with a non-finite or absurd value is skipped and counted
in ``stats.decode_errors``. pyulog's prints are kept off stdout (``inspect
--json`` stays JSON).
"""
from __future__ import annotations

import contextlib
import io
import math
import os
from typing import Any, Iterator, Optional

import numpy as np

from navfuse.geo import R_to_euler_zyx, quat_to_R
from navfuse.io.logs.base import LogError, _Vehicle
from navfuse.io.logs.validate import ACCEL_MAX_MPS2, GYRO_MAX_RADPS
from navfuse.types import AttitudeRef, BaroSample, GnssFix, ImuSample, MagSample, OnboardEstimate, Truth

IMU_TOPICS = ("sensor_combined",)
GNSS_TOPICS = ("vehicle_gps_position", "sensor_gps")
OTHER_TOPICS = ("vehicle_magnetometer", "vehicle_air_data", "vehicle_attitude", "vehicle_global_position",
                "vehicle_global_position_groundtruth", "vehicle_attitude_groundtruth")
RELATIVE_TIMESTAMP_INVALID = 0x7FFFFFFF  # PX4's sensor_combined: this sensor gave no sample


class _BoundedReads(io.FileIO):
    """The file as pyulog reads it, with a bound on how much it may read: pyulog 1.3 steps back over a
    truncated unknown message in the definitions and can read the same bytes for ever. A healthy parse
    reads each byte once or twice; past ``READ_BOUND`` times the file's size (plus 1 MB) it is refused."""

    READ_BOUND = 20

    def __init__(self, path: str):
        super().__init__(path, "rb")
        self._left = self.READ_BOUND * os.path.getsize(path) + (1 << 20)

    def read(self, size: int = -1) -> bytes:
        data = super().read(size)
        self._left -= len(data) + 1  # a zero-length read counts too: a loop of them is no progress
        if self._left < 0:
            raise OSError("reading does not progress (the same bytes read again and again)")
        return data


def _parse(path: str, topics: list) -> tuple[Any, str]:
    """``(ULog, what pyulog printed)``; LogError when the file is not a ULog it can parse."""
    from pyulog import ULog
    from pyulog.core import ULogException

    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out), _BoundedReads(path) as f:
            ulog = ULog(f, topics, disable_str_exceptions=True)
    except ULogException as e:
        raise LogError(path, f"not a readable PX4 ULog ({e})") from None
    except Exception as e:  # pyulog on damaged bytes: OSError from a seek, struct.error, IndexError, ...
        raise LogError(path, f"PX4 ULog damaged beyond reading ({type(e).__name__}: {str(e)[:120]})") from None
    if not ulog.message_formats:
        raise LogError(path, "a PX4 ULog with no message definitions (empty, or cut inside its header)")
    return ulog, out.getvalue()


def _topic(ulog, name: str, instance: int = 0) -> Optional[dict]:
    for d in ulog.data_list:
        if d.name == name and d.multi_id == instance and len(d.data.get("timestamp", ())):
            return d.data
    return None


def prescan(reader) -> None:
    """Parse the topics navfuse reads (kept on the reader for :func:`records`) and choose the IMU and the GNSS."""
    ulog, printed = _parse(reader.path, list(IMU_TOPICS + GNSS_TOPICS + OTHER_TOPICS))
    reader._ulog = ulog
    present = {d.name for d in ulog.data_list if len(d.data.get("timestamp", ()))}
    if reader.imu_source is None:
        reader.imu_source = next((n for n in IMU_TOPICS if n in present), None)
    if reader.gnss_source is None:
        reader.gnss_source = next((n for n in GNSS_TOPICS if n in present), None)
    w = reader.stats.warnings
    if ulog.file_corruption or "corrupt" in printed.lower():
        w.append("damaged ULog: pyulog skipped to the next valid message (data between lost)")
    if ulog.dropouts:
        lost_ms = sum(int(getattr(d, "duration", 0)) for d in ulog.dropouts)
        w.append(f"the logger dropped data {len(ulog.dropouts)} time(s) ({lost_ms} ms in all)")


def _col(d: dict, name: str, n: int, default=np.nan) -> np.ndarray:
    if name not in d:
        return np.full(n, default, dtype=float)
    with np.errstate(invalid="ignore"):  # a damaged field's bytes: the screen (validate.py) judges the values
        return np.asarray(d[name], dtype=float)


def _vec(d: dict, name: str, n: int) -> np.ndarray:
    return np.stack([_col(d, f"{name}[{i}]", n) for i in range(3)], axis=1)


def _imu(d: dict, source: str):
    n = len(d["timestamp"])
    acc, gyr = _vec(d, "accelerometer_m_s2", n), _vec(d, "gyro_rad", n)
    ok = (np.all(np.isfinite(acc) & (np.abs(acc) <= ACCEL_MAX_MPS2), axis=1)
          & np.all(np.isfinite(gyr) & (np.abs(gyr) <= GYRO_MAX_RADPS), axis=1))
    src = f"ULG:{source}"
    return d["timestamp"], ok, lambda t, k: ImuSample(t, acc[k].copy(), gyr[k].copy(), src)


def _gnss(d: dict, source: str):
    n = len(d["timestamp"])
    if "latitude_deg" in d:
        lat, lon, alt = _col(d, "latitude_deg", n), _col(d, "longitude_deg", n), _col(d, "altitude_msl_m", n)
    else:
        lat, lon, alt = _col(d, "lat", n) * 1e-7, _col(d, "lon", n) * 1e-7, _col(d, "alt", n) * 1e-3
    vel = np.stack([_col(d, f"vel_{a}_m_s", n) for a in "ned"], axis=1)
    vel_ok = _col(d, "vel_ned_valid", n, 1.0) > 0
    eph, epv, sacc = _col(d, "eph", n), _col(d, "epv", n), _col(d, "s_variance_m_s", n)
    fix, sats = _col(d, "fix_type", n, 0.0), _col(d, "satellites_used", n, 0.0)
    utc = _col(d, "time_utc_usec", n, 0.0)
    jam, spoof = _col(d, "jamming_state", n), _col(d, "spoofing_state", n)
    ok = (np.isfinite(lat) & np.isfinite(lon) & np.isfinite(alt) & (np.abs(lat) <= 90) & (np.abs(lon) <= 180)
          & (np.abs(alt) < 1e5))
    src = f"ULG:{source}"

    def positive(x: float) -> Optional[float]:
        return float(x) if math.isfinite(x) and x > 0 else None

    def state(x: float) -> Optional[int]:
        return int(x) if math.isfinite(x) else None

    def make(t, k):
        v = vel[k].copy() if vel_ok[k] and np.all(np.isfinite(vel[k])) else None
        return GnssFix(t, float(lat[k]), float(lon[k]), float(alt[k]), v, positive(eph[k]), positive(epv[k]),
                       int(fix[k]), int(sats[k]), src, positive(sacc[k]), utc[k] * 1e-6 if utc[k] > 0 else None,
                       state(jam[k]), state(spoof[k]))
    return d["timestamp"], ok, make


def _stamped(d: dict, ok: np.ndarray, relative: Optional[str]) -> tuple[np.ndarray, np.ndarray]:
    """``(t_us, ok)`` of a sensor's rows; ``relative``: the column of their stamp relative to the row's
    (sensor_combined's, where ``RELATIVE_TIMESTAMP_INVALID`` marks no sample and a sample repeats until the
    next: only its first row is kept)."""
    t_us = np.asarray(d["timestamp"], float)
    if relative is None:
        return t_us, ok
    rel = _col(d, relative, len(t_us), 0.0)
    ok = ok & (rel != RELATIVE_TIMESTAMP_INVALID)
    t_us = t_us + np.where(ok, rel, 0.0)
    return t_us, ok & np.r_[True, np.diff(t_us) != 0]


def _mag(d: dict, source: str, relative: Optional[str] = None):
    """Magnetometer rows (gauss, FRD)."""
    m = _vec(d, "magnetometer_ga", len(d["timestamp"]))
    t_us, ok = _stamped(d, np.all(np.isfinite(m) & (np.abs(m) < 100.0), axis=1) & (np.linalg.norm(m, axis=1) > 0),
                        relative)
    src = f"ULG:{source}"
    return t_us, ok, lambda t, k: MagSample(t, m[k].copy(), src)


def _baro(d: dict, alt_name: str, source: str, relative: Optional[str] = None):
    """Barometer rows (the autopilot's altitude, m; the pressure, Pa, where logged)."""
    n = len(d["timestamp"])
    alt, press = _col(d, alt_name, n), _col(d, "baro_pressure_pa", n)
    t_us, ok = _stamped(d, np.isfinite(alt) & (np.abs(alt) < 1e5), relative)
    src = f"ULG:{source}"
    return t_us, ok, lambda t, k: BaroSample(t, float(alt[k]), float(press[k]) if press[k] > 0 else None, src)


def _rpy(d: dict) -> tuple[np.ndarray, np.ndarray]:
    n = len(d["timestamp"])
    q = np.stack([_col(d, f"q[{i}]", n) for i in range(4)], axis=1)
    ok = np.all(np.isfinite(q), axis=1) & (np.linalg.norm(q, axis=1) > 0.5)
    rpy = np.full((n, 3), np.nan)
    for k in np.flatnonzero(ok):
        rpy[k] = R_to_euler_zyx(quat_to_R(q[k]))
    return rpy, ok


def _attitude(d: dict, source: str):
    rpy, ok = _rpy(d)
    src = f"ULG:{source}"
    return d["timestamp"], ok, lambda t, k: AttitudeRef(t, rpy[k].copy(), src)


def _position(d: dict, source: str, kind, attitude: Optional[dict]):
    """``kind`` records at ``d``'s rate; with the latest sample of ``attitude`` (a topic) when given."""
    n = len(d["timestamp"])
    lat, lon, alt = _col(d, "lat", n), _col(d, "lon", n), _col(d, "alt", n)
    if np.all(alt == 0.0):  # PX4's SITL leaves the ground truth's altitude at 0: no height
        alt = np.full(n, np.nan)
    ok = np.isfinite(lat) & np.isfinite(lon) & (np.abs(lat) <= 90) & (np.abs(lon) <= 180)
    rpy_of_row = np.full((n, 3), np.nan)
    if attitude is not None:
        rpy, rpy_ok = _rpy(attitude)
        idx = np.searchsorted(np.asarray(attitude["timestamp"], float), np.asarray(d["timestamp"], float),
                              side="right") - 1
        has = (idx >= 0) & rpy_ok[np.maximum(idx, 0)]
        rpy_of_row[has] = rpy[idx[has]]
    src = f"ULG:{source}"

    def make(t, k):
        rpy_k = rpy_of_row[k].copy() if np.all(np.isfinite(rpy_of_row[k])) else None
        return kind(t, float(lat[k]), float(lon[k]), float(alt[k]), None, rpy_k, src)
    return d["timestamp"], ok, make


def _streams(reader) -> list:
    """``(name, t_us, ok, make)`` per topic read: ``make(t_s, row)`` gives the record of a row."""
    ulog = getattr(reader, "_ulog", None) or _parse(reader.path, list(IMU_TOPICS + GNSS_TOPICS + OTHER_TOPICS))[0]
    out = []
    if reader.imu_source and (d := _topic(ulog, reader.imu_source)) is not None:
        out.append((reader.imu_source, *_imu(d, reader.imu_source)))
    if reader.gnss_source and (d := _topic(ulog, reader.gnss_source)) is not None:
        out.append((reader.gnss_source, *_gnss(d, reader.gnss_source)))
    if (d := _topic(ulog, "vehicle_magnetometer")) is not None:
        out.append(("vehicle_magnetometer", *_mag(d, "vehicle_magnetometer")))
    elif reader.imu_source and (d := _topic(ulog, reader.imu_source)) is not None and "magnetometer_ga[0]" in d:
        out.append((reader.imu_source + ".mag", *_mag(d, reader.imu_source, "magnetometer_timestamp_relative")))
    if (d := _topic(ulog, "vehicle_air_data")) is not None:
        out.append(("vehicle_air_data", *_baro(d, "baro_alt_meter", "vehicle_air_data")))
    elif reader.imu_source and (d := _topic(ulog, reader.imu_source)) is not None and "baro_alt_meter" in d:
        out.append((reader.imu_source + ".baro", *_baro(d, "baro_alt_meter", reader.imu_source,
                                                        "baro_timestamp_relative")))
    if (d := _topic(ulog, "vehicle_attitude")) is not None:
        out.append(("vehicle_attitude", *_attitude(d, "vehicle_attitude")))
    if (d := _topic(ulog, "vehicle_global_position")) is not None:
        out.append(("vehicle_global_position", *_position(d, "vehicle_global_position", OnboardEstimate, None)))
    if (d := _topic(ulog, "vehicle_global_position_groundtruth")) is not None:
        out.append(("vehicle_global_position_groundtruth",
                    *_position(d, "vehicle_global_position_groundtruth", Truth,
                               _topic(ulog, "vehicle_attitude_groundtruth"))))
    return out


def records(reader, vehicle: _Vehicle) -> Iterator[tuple[float, Any]]:
    """``(t_s, record)`` of every topic read, merged in time order (the logger writes each topic in its own
    order); a row that is not finite or plausible is counted in ``decode_errors`` and skipped."""
    streams = _streams(reader)
    stats = reader.stats
    if not streams:
        return
    t_all = np.concatenate([np.asarray(s[1], dtype=np.float64) for s in streams])
    which = np.concatenate([np.full(len(s[1]), i) for i, s in enumerate(streams)])
    row = np.concatenate([np.arange(len(s[1])) for s in streams])
    order = np.argsort(t_all, kind="stable")
    for j in order:
        name, _, ok, make = streams[which[j]]
        k = row[j]
        t = vehicle.clock.boot(t_all[j] * 1e-6) if math.isfinite(t_all[j]) else None
        if t is None or not ok[k]:
            stats.decode_errors += t is not None
            continue
        stats.count_message(name, t)
        yield t, make(t, k)
    reader._ulog = None  # read once; the memory goes with it
