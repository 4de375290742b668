"""DataFlash logs, binary (.bin, PX4 .px4log) and text (.log): records by their FMT tables, as typed records.

Binary records are ``A3 95 id payload``, laid out by the log's own FMT
messages (pymavlink's ``DFFormat`` character codes); text logs are one
``NAME, v1, v2, ...`` record a line after its ``FMT`` line. IMU from IMU (or
ACC + GYR), GNSS from GPS, barometer from BARO, the autopilot's attitude and
position as references, PX4 sdlog2's SENS/ATT/GPOS too.

A format module gives the reader :func:`prescan` (choose the sources) and
:func:`records` (``(arrival_s, record)`` in file order).
"""
from __future__ import annotations

import math
import struct
from collections import Counter
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Optional

import numpy as np

from navfuse.geo import R_to_quat, euler_zyx_to_R
from navfuse.io.logs.base import (
    FORMAT_DATAFLASH,
    PRESCAN_IMU_FRAMES,
    ReaderStats,
    _Chunks,
    _Vehicle,
    _vel_from_speed_course,
)
from navfuse.io.logs.tlog import _gnss_record
from navfuse.types import (
    AttitudeRef,
    BaroSample,
    CameraEvent,
    GimbalAttitude,
    ImuSample,
    MagSample,
    MissionItem,
    OnboardEstimate,
    Truth,
)

DF_IMU_TYPES = ("IMU", "ACC+GYR", "IMU1", "IMU2")


DF_GNSS_TYPES = ("GPS", "GPS2")


@dataclass
class DFType:
    type_id: int
    name: str
    length: int
    fmt: Any  # pymavlink DFFormat
    columns: list
    time_index: Optional[int]  # index of TimeUS/TimeMS, or None
    time_scale: float


def _df_type(type_id: int, name: str, length: int, fmt_chars: str, columns: str) -> Optional[DFType]:
    from pymavlink.DFReader import FORMAT_TO_STRUCT, DFFormat

    if any(c not in FORMAT_TO_STRUCT for c in fmt_chars):
        return None  # checked here: DFFormat would print its complaint to stdout (into inspect --json)
    try:
        fmt = DFFormat(type_id, name, length, fmt_chars, columns)
    except Exception:
        return None
    if struct.calcsize(fmt.msg_struct) != length - 3:
        return None
    cols = fmt.columns
    tix, scale = None, 1.0
    if "TimeUS" in cols:
        tix, scale = cols.index("TimeUS"), 1e-6
    elif "TimeMS" in cols:
        tix, scale = cols.index("TimeMS"), 1e-3
    return DFType(type_id, fmt.name, length, fmt, cols, tix, scale)


def _cstr(b: bytes) -> str:
    return b.split(b"\x00", 1)[0].decode("ascii", errors="replace")


def iter_dataflash_binary(f, stats: ReaderStats, wanted: set[str], progress=None) -> Iterator[tuple]:
    """Yield ``(DFType, fields_or_None, t_or_None)`` per valid record.

    Fields are decoded for ``wanted`` names only; for the others ``t`` is the
    record's own TimeUS/TimeMS when it leads the record (cheap to read), for rates.
    """
    ch = _Chunks(f, progress)
    types: dict[int, DFType] = {128: _df_type(128, "FMT", 89, "BBnNZ", "Type,Length,Name,Format,Columns")}
    resyncing = False
    while True:
        if not ch.ensure(3):
            ch.skip_tail(stats)
            return
        buf, i = ch.buf, ch.pos
        dft = types.get(buf[i + 2]) if buf[i] == 0xA3 and buf[i + 1] == 0x95 else None
        if dft is not None:
            if not ch.ensure(dft.length):
                ch.skip_tail(stats)
                return
            buf, i = ch.buf, ch.pos
            if resyncing and ch.ensure(dft.length + 2):
                buf, i = ch.buf, ch.pos
                j = i + dft.length
                if buf[j] != 0xA3 or buf[j + 1] != 0x95:
                    dft = None  # a header-like pair of bytes inside damaged data
        if dft is None:
            resyncing = ch.skip_byte(stats, resyncing)
            continue
        resyncing = False
        body_start = i + 3
        ch.pos = i + dft.length
        if dft.type_id == 128:
            tid, length, name, fchars, cols = struct.unpack_from("<BB4s16s64s", buf, body_start)
            new = _df_type(tid, _cstr(name), length, _cstr(fchars), _cstr(cols))
            if new is not None:
                types[tid] = new
            yield dft, None, None
            continue
        if dft.name in wanted:
            try:
                values = struct.unpack_from(dft.fmt.msg_struct, buf, body_start)
            except struct.error:
                stats.decode_errors += 1
                continue
            fields = {}
            for col, v, mul, c in zip(dft.columns, values, dft.fmt.msg_mults, dft.fmt.msg_fmts):
                if mul is not None:
                    v = v * mul
                elif c in "nNZ":
                    v = _cstr(v)
                fields[col] = v
            yield dft, fields, None
        else:
            yield dft, None, _peek_time(dft, buf, body_start) if dft.time_index == 0 else None


def _peek_time(dft: DFType, buf, at: int) -> Optional[float]:
    try:
        return struct.unpack_from("<" + dft.fmt.msg_struct[1], buf, at)[0] * dft.time_scale
    except struct.error:
        return None


_TEXT_INT = set("bBhHiIMqQ")


_TEXT_STR = set("nNZa")


def iter_dataflash_text(f, stats: ReaderStats, wanted: set[str], progress=None) -> Iterator[tuple]:
    """The text form of DataFlash (``NAME, v1, v2, ...`` lines, FMT lines first)."""
    types: dict[str, DFType] = {}
    for raw in f:
        if progress is not None:
            progress(len(raw))
        line = raw.decode("ascii", errors="replace").strip()
        if not line:
            stats.skipped_bytes += len(raw)
            continue
        parts = [p.strip() for p in line.split(",")]
        name = parts[0]
        if name == "FMT" and len(parts) >= 5:
            try:
                tid, length = int(parts[1]), int(parts[2])
            except ValueError:
                stats.skipped_bytes += len(raw)
                continue
            cols = ",".join(parts[5:])
            dft = _df_type(tid, parts[3], length, parts[4], cols)
            if dft is None:  # formats whose struct does not match: keep the columns anyway
                dft = DFType(tid, parts[3], length, None, parts[5:], None, 1.0)
                if "TimeUS" in dft.columns:
                    dft.time_index, dft.time_scale = dft.columns.index("TimeUS"), 1e-6
            types[dft.name] = dft
            yield dft, None, None
            continue
        dft = types.get(name)
        if dft is None or len(parts) - 1 != len(dft.columns):
            stats.skipped_bytes += len(raw)
            if dft is None:
                stats.bad_regions += 1
            continue
        fmt_chars = dft.fmt.msg_fmts if dft.fmt is not None else ["f"] * len(dft.columns)
        fields, t = None, None
        try:
            if name in wanted:
                fields = {c: _text_value(v, k) for c, v, k in zip(dft.columns, parts[1:], fmt_chars)}
            elif dft.time_index is not None:
                t = float(parts[1 + dft.time_index]) * dft.time_scale
        except (ValueError, OverflowError):  # "inf" or "1e999" into an integer column
            stats.skipped_bytes += len(raw)
            stats.decode_errors += 1
            continue
        yield dft, fields, t


def _text_value(v: str, c: str):
    if c in _TEXT_STR:
        return v
    if c in _TEXT_INT:
        return int(float(v))
    return float(v)


def _df_t(v: _Vehicle, dft: DFType, f: dict) -> Optional[float]:
    if dft.time_index is not None:
        raw = f[dft.columns[dft.time_index]] * dft.time_scale
        if dft.time_scale == 1e-3:  # old ArduPilot TimeMS: uint32
            raw = v.clock.unwrap_ms("TimeMS", int(round(raw * 1e3)))
        return v.clock.boot(raw)
    return v.px4_time_s  # PX4 sdlog2: the latest TIME record


def _df_instance(f: dict) -> int:
    return int(f.get("I", f.get("Instance", 0)))


def _df_imu(name: str):
    def mapper(dft, f, v):
        if _df_instance(f) != 0:
            return None
        t = _df_t(v, dft, f)
        if t is None:
            return None
        gx, gy, gz = (f["GyrX"], f["GyrY"], f["GyrZ"]) if "GyrX" in f else (f["GyroX"], f["GyroY"], f["GyroZ"])
        imu = ImuSample(t, np.array([f["AccX"], f["AccY"], f["AccZ"]], dtype=float),
                        np.array([gx, gy, gz], dtype=float), f"DF:{name}")
        mag = (f["MagX"], f["MagY"], f["MagZ"]) if "MagX" in f else None
        if mag is not None and mag != v.imu_mag:  # PX4 sdlog2: the magnetometer rides on IMU, repeated between samples
            v.imu_mag = mag
            v.pending.append((t, MagSample(t, np.array(mag, dtype=float), f"DF:{name}.Mag")))
        return t, imu
    return mapper


def _df_acc(dft, f, v):
    if _df_instance(f) == 0:
        t = _df_t(v, dft, f)
        if t is not None:
            v.acc[0] = (t, np.array([f["AccX"], f["AccY"], f["AccZ"]], dtype=float))
    return None


def _df_gyr(dft, f, v):
    if _df_instance(f) != 0 or 0 not in v.acc:
        return None
    t = _df_t(v, dft, f)
    t_acc, acc = v.acc[0]
    if t is None or abs(t - t_acc) > 0.0025:  # pair samples of the same IMU tick only
        return None
    return t, ImuSample(t, acc, np.array([f["GyrX"], f["GyrY"], f["GyrZ"]], dtype=float), "DF:ACC+GYR")


def _df_gpa(dft, f, v):
    v.gpa[_df_instance(f)] = f
    return None


def _df_gps(name: str):
    def mapper(dft, f, v):
        inst = _df_instance(f) if name == "GPS" else 1
        if name == "GPS" and inst != 0:
            return None
        t = _df_t(v, dft, f)
        if t is None:
            return None
        if "Fix" in f:  # PX4 sdlog2
            vel = np.array([f["VelN"], f["VelE"], f["VelD"]], dtype=float)
            return t, _gnss_record(t, f"DF:{name}", f["Lat"], f["Lon"], f["Alt"], vel, f["EPH"], f["EPV"],
                                   f["Fix"], f.get("nSat", 0), v, inst, None, f.get("GPSTime", 0) * 1e-6 or None)
        lat, lon = f["Lat"], f.get("Lng", f.get("Lon"))
        vel = _vel_from_speed_course(f.get("Spd", 0.0), math.radians(f.get("GCrs", 0.0)), f.get("VZ", math.nan))
        gpa = v.gpa.get(inst, {})
        h_acc = gpa.get("HAcc") or (f.get("HDop") or None)
        v_acc = gpa.get("VAcc") or None
        return t, _gnss_record(t, f"DF:{name}", lat, lon, f["Alt"], vel, h_acc, v_acc, f.get("Status", 0),
                               f.get("NSats", 0), v, inst, gpa.get("SAcc") or None)
    return mapper


def _df_mag(dft, f, v):  # ArduPilot MAG: milligauss, body frame, offsets applied
    if _df_instance(f) != 0:
        return None
    t = _df_t(v, dft, f)
    if t is None:
        return None
    return t, MagSample(t, np.array([f["MagX"], f["MagY"], f["MagZ"]], dtype=float), "DF:MAG")


def _df_baro(dft, f, v):
    if _df_instance(f) != 0:
        return None
    t = _df_t(v, dft, f)
    if t is None:
        return None
    press = f.get("Press")
    return t, BaroSample(t, float(f["Alt"]), float(press) if press else None, "DF:BARO")


def _df_sens(dft, f, v):  # PX4 sdlog2 sensors
    t = _df_t(v, dft, f)
    if t is None or "BaroAlt" not in f:
        return None
    return t, BaroSample(t, float(f["BaroAlt"]), float(f.get("BaroPres", 0.0)) * 100.0 or None, "DF:SENS")


def _df_att(dft, f, v):
    t = _df_t(v, dft, f)
    if t is None:
        return None
    rpy = np.array([f["Roll"], f["Pitch"], f["Yaw"]], dtype=float)
    if dft.time_index is not None:  # ArduPilot logs degrees, PX4 sdlog2 radians
        rpy = np.radians(rpy)
    return t, AttitudeRef(t, rpy, "DF:ATT")


def _df_pos(dft, f, v):
    t = _df_t(v, dft, f)
    if t is None:
        return None
    return t, OnboardEstimate(t, f["Lat"], f["Lng"], float(f["Alt"]), None, None, "DF:POS")


def _df_gpos(dft, f, v):
    t = _df_t(v, dft, f)
    if t is None:
        return None
    vel = np.array([f["VelN"], f["VelE"], f["VelD"]], dtype=float)
    return t, OnboardEstimate(t, f["Lat"], f["Lon"], float(f["Alt"]), vel, None, "DF:GPOS")


def _df_sim(dft, f, v):
    t = _df_t(v, dft, f)
    if t is None:
        return None
    rpy = np.radians([f["Roll"], f["Pitch"], f["Yaw"]])
    return t, Truth(t, f["Lat"], f["Lng"], float(f["Alt"]), None, rpy, "DF:SIM")


def _df_cam(dft, f, v):
    t = _df_t(v, dft, f)
    if t is None:
        return None
    rpy = np.radians([f.get("Roll", f.get("R", 0.0)), f.get("Pitch", f.get("P", 0.0)), f.get("Yaw", f.get("Y", 0.0))])
    return t, CameraEvent(t, int(f.get("Img", 0)), f.get("Lat"), f.get("Lng"), f.get("Alt"), rpy, "DF:CAM")


def _df_cmd(dft, f, v):
    t = _df_t(v, dft, f)
    if t is None:
        return None
    return t, MissionItem(t, int(f["CNum"]), int(f["CId"]), int(f.get("Frame", 0)), f["Lat"], f["Lng"],
                          float(f["Alt"]), (f["Prm1"], f["Prm2"], f["Prm3"], f["Prm4"]), "DF:CMD")


def _df_mnt(dft, f, v):
    if _df_instance(f) != 0:
        return None
    t = _df_t(v, dft, f)
    if t is None:
        return None
    yaw = f.get("YawE", f.get("Yaw", 0.0))
    q = R_to_quat(euler_zyx_to_R(math.radians(f["Roll"]), math.radians(f["Pitch"]), math.radians(yaw)))
    return t, GimbalAttitude(t, q, "earth" if "YawE" in f else "vehicle_yaw", 0, "DF:MNT")


def _df_time(dft, f, v):
    t = v.clock.boot(f["StartTime"] * 1e-6)
    if t is not None:
        v.px4_time_s = t
    return None


DfMapper = Callable[[DFType, dict, _Vehicle], Optional[tuple]]


DF_IMU_MAPPERS: dict[str, dict[str, DfMapper]] = {
    "IMU": {"IMU": _df_imu("IMU")},
    "IMU1": {"IMU1": _df_imu("IMU1")},
    "IMU2": {"IMU2": _df_imu("IMU2")},
    "ACC+GYR": {"ACC": _df_acc, "GYR": _df_gyr},
}


DF_GNSS_MAPPERS: dict[str, dict[str, DfMapper]] = {
    "GPS": {"GPS": _df_gps("GPS"), "GPA": _df_gpa},
    "GPS2": {"GPS2": _df_gps("GPS2")},
}


DF_OTHER_MAPPERS: dict[str, DfMapper] = {
    "BARO": _df_baro, "MAG": _df_mag, "SENS": _df_sens, "ATT": _df_att, "POS": _df_pos, "GPOS": _df_gpos,
    "SIM": _df_sim, "CAM": _df_cam, "CMD": _df_cmd, "MNT": _df_mnt, "TIME": _df_time,
}


def _iter_fn(reader):
    return iter_dataflash_binary if reader.format == FORMAT_DATAFLASH else iter_dataflash_text


def prescan(reader) -> None:
    """The IMU and GNSS message types: the first of ``DF_IMU_TYPES`` / ``DF_GNSS_TYPES`` the log has."""
    scratch = ReaderStats()
    names: Counter = Counter()
    with open(reader.path, "rb") as f:
        for k, (dft, _, _) in enumerate(_iter_fn(reader)(f, scratch, set())):
            names[dft.name] += 1
            if k > 20000 and names.get("IMU", 0) + names.get("GYR", 0) > PRESCAN_IMU_FRAMES:
                break
    if reader.imu_source is None:
        for name in DF_IMU_TYPES:
            present = names.get("ACC") and names.get("GYR") if name == "ACC+GYR" else names.get(name)
            if present:
                reader.imu_source = name
                break
    if reader.gnss_source is None:
        for name in DF_GNSS_TYPES:
            if names.get(name):
                reader.gnss_source = name
                break


def records(reader, vehicle: _Vehicle) -> Iterator[tuple[float, Any]]:
    """``(arrival_s, record)`` of the chosen messages, in file order; a record that does not decode is counted."""
    mappers: dict[str, DfMapper] = dict(DF_OTHER_MAPPERS)
    if reader.imu_source:
        mappers.update(DF_IMU_MAPPERS[reader.imu_source])
    if reader.gnss_source:
        mappers.update(DF_GNSS_MAPPERS[reader.gnss_source])
    stats = reader.stats
    with open(reader.path, "rb") as f:
        for dft, fields, t_peek in _iter_fn(reader)(f, stats, set(mappers), reader.progress):
            name = dft.name
            if fields is None:
                stats.count_message(name, t_peek if t_peek is not None else vehicle.clock.now())
                continue
            try:
                out = mappers[name](dft, fields, vehicle)
            except (KeyError, TypeError, ValueError, OverflowError, ZeroDivisionError):
                stats.decode_errors += 1
                continue
            if out is not None:
                stats.count_message(name, out[0])
                yield out
            else:
                stats.count_message(name, vehicle.clock.now())
            while vehicle.pending:  # a second record from the same message (PX4 sdlog2 IMU: the magnetometer)
                yield vehicle.pending.pop(0)
