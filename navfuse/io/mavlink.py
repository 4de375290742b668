"""MAVLink telemetry logs (.tlog) and DataFlash logs (.bin, .log, PX4 .px4log) as typed records.

``LogReader(path)`` is an iterator of :mod:`navfuse.types` records in time order,
on one clock (the vehicle's boot time, see :mod:`navfuse.io.clock`). It reads
the file in chunks, so memory does not grow with the log's length, and it never
raises on damage inside a log: a region that does not frame or fails its CRC is
skipped, counted in ``stats.skipped_bytes``, and reading resumes at the next
valid message. Input that is unusable as a whole raises :class:`LogError`, whose
text names the file and the problem (the CLI prints it as one line, exit 2).

Decoding goes through pymavlink: MAVLink frames with ``MAVLink.decode`` of the
``all`` dialect (CRC and MAVLink 2 payload truncation handled there), DataFlash
records with pymavlink's ``DFFormat`` tables. Our part is the framing and
resynchronisation, the choice of one vehicle and one IMU/GNSS instance, the
units and frames, and the clock.

Units read (MAVLink common.xml): SCALED_IMU* and RAW_IMU accel in milli-g and
gyro in milli-rad/s (RAW_IMU as ArduPilot sends it, already scaled; other
autopilots need ``raw_imu_scale``), HIGHRES_IMU in m/s^2 and rad/s;
GPS_RAW_INT lat/lon 1e-7 deg, alt mm MSL, vel cm/s, cog cdeg, eph/epv HDOP/VDOP
x100 (used as metres at 1 m UERE when h_acc/v_acc are absent).
"""
from __future__ import annotations

import io
import math
import os
import struct
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator, Optional

import numpy as np

from navfuse.geo import G0_MPS2, R_to_quat, euler_zyx_to_R
from navfuse.io.clock import BootClock, ClockStats, ReorderBuffer
from navfuse.types import (
    AttitudeRef,
    BaroSample,
    CameraEvent,
    GimbalAttitude,
    GnssFix,
    ImuSample,
    MissionItem,
    OnboardEstimate,
    StreamEvent,
    Truth,
)

UINT16_MAX = 65535
CHUNK_BYTES = 1 << 20
UNIX_US_MIN = 10**15  # stamps above ~2001-09 in microseconds are Unix time, not boot time

FORMAT_TLOG = "tlog"
FORMAT_DATAFLASH = "dataflash"
FORMAT_DATAFLASH_TEXT = "dataflash-text"

# Preference orders: the first present (and alive) is used; the choice is reported.
MAV_IMU_TYPES = ("HIGHRES_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "RAW_IMU")
MAV_GNSS_TYPES = ("GPS_RAW_INT", "GPS_INPUT", "GPS2_RAW")
DF_IMU_TYPES = ("IMU", "ACC+GYR", "IMU1", "IMU2")
DF_GNSS_TYPES = ("GPS", "GPS2")


class LogError(Exception):
    """Unusable input. ``str(err)`` is one line naming the file and the problem."""

    def __init__(self, path: str, problem: str):
        super().__init__(f"{path}: {problem}")
        self.path = path
        self.problem = problem


def _dialect():
    from pymavlink.dialects.v20 import all as mavlink_all

    return mavlink_all


@dataclass
class ReaderStats:
    """What the reader saw and did, for ``navfuse inspect`` and the run's report."""

    format: str = ""
    messages: Counter = field(default_factory=Counter)
    first_t: dict = field(default_factory=dict)  # name -> first time (s) on the vehicle clock
    last_t: dict = field(default_factory=dict)
    systems: Counter = field(default_factory=Counter)
    skipped_bytes: int = 0
    bad_regions: int = 0
    truncated_tail_bytes: int = 0
    decode_errors: int = 0
    untimed: int = 0
    records: Counter = field(default_factory=Counter)  # record kind/source -> count
    record_first_t: dict = field(default_factory=dict)
    record_last_t: dict = field(default_factory=dict)
    sysid: Optional[int] = None
    imu_source: Optional[str] = None
    gnss_source: Optional[str] = None
    clock: ClockStats = field(default_factory=ClockStats)
    warnings: list = field(default_factory=list)

    def count_message(self, name: str, t: Optional[float]) -> None:
        self.messages[name] += 1
        if t is not None:
            if name not in self.first_t:
                self.first_t[name] = t
            self.last_t[name] = t

    def count_record(self, key: str, t: float) -> None:
        self.records[key] += 1
        if key not in self.record_first_t:
            self.record_first_t[key] = t
        self.record_last_t[key] = t

    def rate_hz(self, name: str) -> float:
        return _rate(self.messages.get(name, 0), self.first_t.get(name), self.last_t.get(name))

    def record_rate_hz(self, key: str) -> float:
        return _rate(self.records.get(key, 0), self.record_first_t.get(key), self.record_last_t.get(key))


def _rate(n: int, t0: Optional[float], t1: Optional[float]) -> float:
    if n < 2 or t0 is None or t1 is None or t1 <= t0:
        return 0.0
    return (n - 1) / (t1 - t0)


# ---------------------------------------------------------------------------
# Format detection
# ---------------------------------------------------------------------------

DF_HEAD = b"\xa3\x95"
ULOG_MAGIC = b"ULog"


def detect_format(path: str) -> str:
    """Return the log format from the file's content (not its name), or raise LogError."""
    if not os.path.exists(path):
        raise LogError(path, "no such file")
    if os.path.isdir(path):
        raise LogError(path, "is a directory, expected a log file")
    try:
        with open(path, "rb") as f:
            head = f.read(1 << 16)
    except OSError as e:
        raise LogError(path, f"cannot be read ({e.strerror})") from None
    if not head:
        raise LogError(path, "empty file")
    if head.startswith(ULOG_MAGIC):
        raise LogError(path, "is a PX4 ULog (.ulg); navfuse reads .tlog and DataFlash (.bin/.log/.px4log) logs")
    if head.startswith(DF_HEAD + b"\x80"):
        return FORMAT_DATAFLASH
    if head.lstrip().startswith(b"FMT,") or head.lstrip().startswith(b"FMT, "):
        return FORMAT_DATAFLASH_TEXT
    if _find_tlog_frames(head, need=2) is not None:
        return FORMAT_TLOG
    if len(head) < 8 + 8:
        raise LogError(path, f"too short to hold one message ({len(head)} bytes)")
    n = _frame_len_at(head, 0)
    if n is not None and n > len(head):
        raise LogError(path, f"not a MAVLink telemetry log or DataFlash log with a complete message: "
                             f"truncated inside its first message ({len(head)} of {n} bytes)")
    if _find_tlog_frames(head, need=1) is not None and len(head) < (1 << 16):
        return FORMAT_TLOG  # a tiny tlog with a single message
    k = head.find(DF_HEAD + b"\x80")
    if k >= 0 and _plausible_df_fmt(head, k):
        return FORMAT_DATAFLASH
    raise LogError(path, "not a MAVLink telemetry log (.tlog) or DataFlash log: "
                         f"no valid message in the first {len(head)} bytes")


def _plausible_df_fmt(buf: bytes, k: int) -> bool:
    if len(buf) < k + 89:
        return False
    name = buf[k + 5:k + 9].rstrip(b"\x00")
    return bool(name) and name.isalnum() and buf[k + 4] >= 3


def _frame_len_at(buf, i: int) -> Optional[int]:
    """Length of the tlog record (stamp + MAVLink frame) starting at ``i``, or None."""
    if i + 8 + 8 > len(buf):
        return None
    m = buf[i + 8]
    if m == 0xFE:
        return 8 + 6 + buf[i + 9] + 2
    if m == 0xFD:
        incompat = buf[i + 10]
        if incompat & ~0x01:
            return None
        return 8 + 10 + buf[i + 9] + 2 + (13 if incompat & 0x01 else 0)
    return None


def _crc_ok(frame, msgid: int, mavlink) -> Optional[bool]:
    """CRC check of one MAVLink frame; None when the message id is unknown."""
    cls = mavlink.mavlink_map.get(msgid)
    if cls is None:
        return None
    sig = 13 if frame[0] == 0xFD and frame[2] & 0x01 else 0
    end = len(frame) - 2 - sig
    crc = mavlink.x25crc(frame[1:end])
    crc.accumulate(bytes((cls.crc_extra,)))
    return crc.crc == (frame[end] | (frame[end + 1] << 8))


def _msgid(frame) -> int:
    if frame[0] == 0xFE:
        return frame[5]
    return frame[7] | (frame[8] << 8) | (frame[9] << 16)


def _find_tlog_frames(buf: bytes, need: int) -> Optional[int]:
    """Offset of the first run of ``need`` consecutive CRC-valid tlog records, or None."""
    mavlink = _dialect()
    for start in range(0, max(0, len(buf) - 16)):
        i, ok = start, 0
        while ok < need:
            n = _frame_len_at(buf, i)
            if n is None or i + n > len(buf):
                break
            frame = buf[i + 8:i + n]
            if _crc_ok(frame, _msgid(frame), mavlink) is not True:
                break
            ok += 1
            i += n
        if ok >= need:
            return start
    return None


# ---------------------------------------------------------------------------
# Chunked byte source (memory independent of the file's size)
# ---------------------------------------------------------------------------

class _Chunks:
    """A sliding window over a binary file: ``buf[pos:]`` with at least ``n`` bytes on request."""

    def __init__(self, f: io.BufferedReader, progress: Optional[Callable[[int], None]] = None):
        self.f = f
        self.progress = progress
        self.buf = b""
        self.pos = 0
        self.base = 0  # file offset of buf[0]
        self.eof = False

    def ensure(self, n: int) -> bool:
        if self.pos + n <= len(self.buf):
            return True
        while not self.eof and self.pos + n > len(self.buf):
            more = self.f.read(max(CHUNK_BYTES, n))
            if not more:
                self.eof = True
                break
            if self.progress is not None:
                self.progress(len(more))
            self.base += self.pos
            self.buf = self.buf[self.pos:] + more
            self.pos = 0
        return self.pos + n <= len(self.buf)

    @property
    def offset(self) -> int:
        return self.base + self.pos

    def remaining(self) -> int:
        return len(self.buf) - self.pos

    def skip_byte(self, stats: "ReaderStats", resyncing: bool) -> bool:
        """Step over one byte that starts no valid record; a new damaged region is counted."""
        if not resyncing:
            stats.bad_regions += 1
        stats.skipped_bytes += 1
        self.pos += 1
        return True

    def skip_tail(self, stats: "ReaderStats") -> None:
        """The file ends inside a record: count what is left as skipped."""
        rest = self.remaining()
        stats.truncated_tail_bytes += rest
        stats.skipped_bytes += rest
        self.pos = len(self.buf)


# ---------------------------------------------------------------------------
# tlog framing
# ---------------------------------------------------------------------------

TLOG_STAMP = struct.Struct(">Q")
MAX_ARRIVAL_STEP_US = 86400 * 10**6  # a day: beyond this a "stamp" is garbage


def iter_tlog_frames(f, stats: ReaderStats, wanted: set[int], mavlink, progress=None) -> Iterator[tuple]:
    """Yield ``(arrival_s, sysid, compid, msgid, name, msg_or_None, payload)`` per valid frame.

    Frames whose id is in ``wanted`` are decoded (``msg`` set, CRC checked by
    pymavlink); the others are CRC-checked and only counted. A frame that fails
    starts a resynchronisation, byte by byte, to the next frame that passes its
    CRC with a plausible arrival stamp; the bytes passed over are counted.
    """
    ch = _Chunks(f, progress)
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    mavlink_map = mavlink.mavlink_map
    names = {k: v.msgname for k, v in mavlink_map.items()}
    last_arrival_us: Optional[int] = None
    resyncing = False
    while True:
        if not ch.ensure(16):
            ch.skip_tail(stats)
            return
        buf, i = ch.buf, ch.pos
        n = _frame_len_at(buf, i)
        good = False
        if n is not None:
            if not ch.ensure(n):
                ch.skip_tail(stats)
                return
            buf, i = ch.buf, ch.pos
            arrival_us = TLOG_STAMP.unpack_from(buf, i)[0]
            plausible = (last_arrival_us is None
                         or abs(arrival_us - last_arrival_us) < MAX_ARRIVAL_STEP_US)
            frame = buf[i + 8:i + n]
            msgid = _msgid(frame)
            if plausible:
                if msgid in wanted:
                    try:
                        msg = mav.decode(bytearray(frame))
                        good = msg is not None and msg.get_type() != "BAD_DATA"
                    except Exception:  # pymavlink raises MAVError, struct.error, ValueError...
                        good = False
                else:
                    msg = None
                    ok = _crc_ok(frame, msgid, mavlink)
                    # An unknown id cannot be checked: accept it only in step.
                    good = ok is True or (ok is None and not resyncing)
        if not good:
            resyncing = ch.skip_byte(stats, resyncing)
            continue
        resyncing = False
        last_arrival_us = arrival_us
        if frame[0] == 0xFE:
            sysid, compid, payload = frame[3], frame[4], frame[6:-2]
        else:
            sig = 13 if frame[2] & 0x01 else 0
            sysid, compid, payload = frame[5], frame[6], frame[10:len(frame) - 2 - sig]
        ch.pos += n
        name = names.get(msgid, f"UNKNOWN_{msgid}")
        yield arrival_us * 1e-6, sysid, compid, msgid, name, msg, payload


# ---------------------------------------------------------------------------
# DataFlash framing (binary and text)
# ---------------------------------------------------------------------------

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
    from pymavlink.DFReader import DFFormat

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
        except ValueError:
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


# ---------------------------------------------------------------------------
# MAVLink message -> record
# ---------------------------------------------------------------------------

def _pressure_altitude_m(p_hpa: float) -> float:
    """ISA pressure altitude: ``44330.77 (1 - (p / 1013.25)^0.190263)`` metres."""
    return 44330.77 * (1.0 - (p_hpa / 1013.25) ** 0.190263)


def _vel_from_speed_course(speed_mps: float, course_rad: float, vd_mps: float) -> np.ndarray:
    return np.array([speed_mps * math.cos(course_rad), speed_mps * math.sin(course_rad), vd_mps])


class _Vehicle:
    """Per-reader state that the message mappers need (clock, chosen sources, latest flags)."""

    def __init__(self, clock: BootClock, raw_imu_scale: float):
        self.clock = clock
        self.raw_imu_scale = raw_imu_scale
        self.gnss_flags: dict[int, tuple[Optional[int], Optional[int]]] = {}
        self.gpa: dict[int, dict] = {}
        self.acc: dict[int, tuple[float, np.ndarray]] = {}
        self.px4_time_s: Optional[float] = None


def _mav_time_ms(v: _Vehicle, key, ms: int, arrival_s: float) -> Optional[float]:
    """A uint32 ``time_boot_ms`` field on the run clock (None: a late message, dropped)."""
    return v.clock.boot(v.clock.unwrap_ms(key, ms))


def _mav_time_us(v: _Vehicle, us: int, arrival_s: float) -> Optional[float]:
    """A ``time_usec`` field: boot time, Unix time (mapped by SYSTEM_TIME) or 0 (use now)."""
    if us <= 0 or us >= UNIX_US_MIN:
        t = v.clock.from_unix(us * 1e-6) if us >= UNIX_US_MIN else None
        return t if t is not None else v.clock.now()
    return v.clock.boot(us * 1e-6)


def _m_highres_imu(m, v, a):
    if getattr(m, "id", 0) != 0:
        return None
    t = _mav_time_us(v, m.time_usec, a)
    if t is None:
        return None
    return t, ImuSample(t, np.array([m.xacc, m.yacc, m.zacc], dtype=float),
                        np.array([m.xgyro, m.ygyro, m.zgyro], dtype=float), "HIGHRES_IMU")


def _scaled_imu(name: str, scale: float = 1.0):
    k_acc = G0_MPS2 * 1e-3 * scale
    k_gyr = 1e-3 * scale

    def mapper(m, v, a):
        if hasattr(m, "time_boot_ms"):
            t = _mav_time_ms(v, name, m.time_boot_ms, a)
        else:
            t = _mav_time_us(v, m.time_usec, a)
        if t is None:
            return None
        return t, ImuSample(t, np.array([m.xacc * k_acc, m.yacc * k_acc, m.zacc * k_acc]),
                            np.array([m.xgyro * k_gyr, m.ygyro * k_gyr, m.zgyro * k_gyr]), name)
    return mapper


def _m_raw_imu(m, v, a):
    if getattr(m, "id", 0) != 0:
        return None
    return _scaled_imu("RAW_IMU", v.raw_imu_scale)(m, v, a)


def _gnss_record(t, name, lat, lon, alt, vel_ned, h_acc, v_acc, fix, sats, v: _Vehicle, inst=0,
                 vel_acc=None, gps_time_s=None):
    jam, spoof = v.gnss_flags.get(inst, (None, None))
    return GnssFix(t, lat, lon, alt, vel_ned, h_acc, v_acc, int(fix), int(sats), name,
                   vel_acc, gps_time_s, jam, spoof)


def _m_gps_raw(name: str):
    def mapper(m, v, a):
        t = _mav_time_us(v, m.time_usec, a)
        if t is None:
            return None
        vel = None
        if m.vel != UINT16_MAX:
            vel = _vel_from_speed_course(m.vel * 0.01, math.radians(m.cog * 0.01), math.nan)
        h_acc = m.h_acc * 1e-3 if getattr(m, "h_acc", 0) else (m.eph * 0.01 if m.eph != UINT16_MAX else None)
        v_acc = m.v_acc * 1e-3 if getattr(m, "v_acc", 0) else (m.epv * 0.01 if m.epv != UINT16_MAX else None)
        vel_acc = m.vel_acc * 1e-3 if getattr(m, "vel_acc", 0) else None
        gps_time = m.time_usec * 1e-6 if m.time_usec >= UNIX_US_MIN else None
        sats = m.satellites_visible if m.satellites_visible != 255 else 0
        return t, _gnss_record(t, name, m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3, vel, h_acc, v_acc,
                               m.fix_type, sats, v, 0 if name == "GPS_RAW_INT" else 1, vel_acc, gps_time)
    return mapper


def _m_gps_input(m, v, a):
    t = _mav_time_us(v, m.time_usec, a)
    if t is None:
        return None
    vel = np.array([m.vn, m.ve, m.vd], dtype=float)
    h_acc = m.horiz_accuracy if m.horiz_accuracy > 0 else (m.hdop if m.hdop > 0 else None)
    v_acc = m.vert_accuracy if m.vert_accuracy > 0 else (m.vdop if m.vdop > 0 else None)
    return t, _gnss_record(t, "GPS_INPUT", m.lat * 1e-7, m.lon * 1e-7, float(m.alt), vel, h_acc, v_acc,
                           m.fix_type, m.satellites_visible, v, m.gps_id,
                           m.speed_accuracy if m.speed_accuracy > 0 else None)


def _m_gnss_integrity(m, v, a):
    v.gnss_flags[m.id] = (m.jamming_state, m.spoofing_state)
    return None


def _m_scaled_pressure(name: str):
    def mapper(m, v, a):
        t = _mav_time_ms(v, name, m.time_boot_ms, a)
        if t is None or m.press_abs <= 0:
            return None
        return t, BaroSample(t, _pressure_altitude_m(m.press_abs), m.press_abs * 100.0, name)
    return mapper


def _m_attitude(m, v, a):
    t = _mav_time_ms(v, "ATTITUDE", m.time_boot_ms, a)
    if t is None:
        return None
    return t, AttitudeRef(t, np.array([m.roll, m.pitch, m.yaw]), "ATTITUDE")


def _m_ahrs2(m, v, a):
    t = v.clock.now()
    if t is None:
        return None
    return t, AttitudeRef(t, np.array([m.roll, m.pitch, m.yaw]), "AHRS2")


def _m_global_position(m, v, a):
    t = _mav_time_ms(v, "GLOBAL_POSITION_INT", m.time_boot_ms, a)
    if t is None or (m.lat == 0 and m.lon == 0):
        return None  # not initialised yet
    return t, OnboardEstimate(t, m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3,
                              np.array([m.vx, m.vy, m.vz], dtype=float) * 0.01, None, "GLOBAL_POSITION_INT")


def _m_simstate(m, v, a):
    t = v.clock.now()
    if t is None or (m.lat == 0 and m.lng == 0):
        return None
    # SIMSTATE has no altitude: NaN says "unknown" rather than a wrong number.
    return t, Truth(t, m.lat * 1e-7, m.lng * 1e-7, math.nan, None,
                    np.array([m.roll, m.pitch, m.yaw]), "SIMSTATE")


def _m_sim_state(m, v, a):
    t = v.clock.now()
    if t is None:
        return None
    lat = m.lat_int * 1e-7 if getattr(m, "lat_int", 0) else math.degrees(m.lat)
    lon = m.lon_int * 1e-7 if getattr(m, "lon_int", 0) else math.degrees(m.lon)
    return t, Truth(t, lat, lon, float(m.alt), np.array([m.vn, m.ve, m.vd], dtype=float),
                    np.array([m.roll, m.pitch, m.yaw]), "SIM_STATE")


def _m_camera_feedback(m, v, a):
    t = _mav_time_us(v, m.time_usec, a)
    if t is None:
        return None
    rpy = np.radians([m.roll, m.pitch, m.yaw])
    return t, CameraEvent(t, int(m.img_idx), m.lat * 1e-7, m.lng * 1e-7, float(m.alt_msl), rpy,
                          "CAMERA_FEEDBACK")


def _m_camera_trigger(m, v, a):
    t = _mav_time_us(v, m.time_usec, a)
    if t is None:
        return None
    return t, CameraEvent(t, int(m.seq), source="CAMERA_TRIGGER")


def _m_gimbal_device(m, v, a):
    mavlink = _dialect()
    t = v.clock.now()  # the gimbal's time_boot_ms is its own clock, not the autopilot's
    if t is None:
        return None
    flags = int(m.flags)
    earth = bool(flags & mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME) or (
        not flags & mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME
        and bool(flags & mavlink.GIMBAL_DEVICE_FLAGS_YAW_LOCK))
    q = np.array(m.q, dtype=float)
    if not np.all(np.isfinite(q)) or np.linalg.norm(q) < 0.5:
        return None
    return t, GimbalAttitude(t, q / np.linalg.norm(q), "earth" if earth else "vehicle_yaw", flags,
                             "GIMBAL_DEVICE_ATTITUDE_STATUS")


def _m_mount_status(m, v, a):
    t = v.clock.now()
    if t is None:
        return None
    # ArduPilot: pointing_a pitch, pointing_b roll, pointing_c yaw (cdeg), yaw relative to the vehicle.
    q = R_to_quat(euler_zyx_to_R(math.radians(m.pointing_b * 0.01), math.radians(m.pointing_a * 0.01),
                                 math.radians(m.pointing_c * 0.01)))
    return t, GimbalAttitude(t, q, "vehicle_yaw", 0, "MOUNT_STATUS")


def _m_mission_item_int(m, v, a):
    t = v.clock.now()
    if t is None:
        return None
    return t, MissionItem(t, int(m.seq), int(m.command), int(m.frame), m.x * 1e-7, m.y * 1e-7, float(m.z),
                          (m.param1, m.param2, m.param3, m.param4), "MISSION_ITEM_INT")


def _m_mission_item(m, v, a):
    t = v.clock.now()
    if t is None:
        return None
    return t, MissionItem(t, int(m.seq), int(m.command), int(m.frame), float(m.x), float(m.y), float(m.z),
                          (m.param1, m.param2, m.param3, m.param4), "MISSION_ITEM")


def _m_system_time(m, v, a):
    boot = v.clock.unwrap_ms("SYSTEM_TIME", m.time_boot_ms)
    v.clock.boot(boot)
    v.clock.observe_unix(m.time_unix_usec * 1e-6, boot)
    return None


MavMapper = Callable[[Any, _Vehicle, float], Optional[tuple]]

# Sensor mappers: only the chosen instance of each kind is mapped (see LogReader).
MAV_IMU_MAPPERS: dict[str, MavMapper] = {
    "HIGHRES_IMU": _m_highres_imu,
    "SCALED_IMU": _scaled_imu("SCALED_IMU"),
    "SCALED_IMU2": _scaled_imu("SCALED_IMU2"),
    "SCALED_IMU3": _scaled_imu("SCALED_IMU3"),
    "RAW_IMU": _m_raw_imu,
}
MAV_GNSS_MAPPERS: dict[str, MavMapper] = {
    "GPS_RAW_INT": _m_gps_raw("GPS_RAW_INT"),
    "GPS2_RAW": _m_gps_raw("GPS2_RAW"),
    "GPS_INPUT": _m_gps_input,
}
MAV_OTHER_MAPPERS: dict[str, MavMapper] = {
    "GNSS_INTEGRITY": _m_gnss_integrity,
    "SCALED_PRESSURE": _m_scaled_pressure("SCALED_PRESSURE"),
    "ATTITUDE": _m_attitude,
    "AHRS2": _m_ahrs2,
    "GLOBAL_POSITION_INT": _m_global_position,
    "SIMSTATE": _m_simstate,
    "SIM_STATE": _m_sim_state,
    "CAMERA_FEEDBACK": _m_camera_feedback,
    "CAMERA_TRIGGER": _m_camera_trigger,
    "GIMBAL_DEVICE_ATTITUDE_STATUS": _m_gimbal_device,
    "MOUNT_STATUS": _m_mount_status,
    "MISSION_ITEM_INT": _m_mission_item_int,
    "MISSION_ITEM": _m_mission_item,
    "SYSTEM_TIME": _m_system_time,
}
# Messages a ground station sends to the vehicle that still describe it.
MAV_ADDRESSED_TO_VEHICLE = {"MISSION_ITEM_INT", "MISSION_ITEM"}


# ---------------------------------------------------------------------------
# DataFlash record -> record
# ---------------------------------------------------------------------------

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
        return t, ImuSample(t, np.array([f["AccX"], f["AccY"], f["AccZ"]], dtype=float),
                            np.array([gx, gy, gz], dtype=float), f"DF:{name}")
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
    "BARO": _df_baro, "SENS": _df_sens, "ATT": _df_att, "POS": _df_pos, "GPOS": _df_gpos,
    "SIM": _df_sim, "CAM": _df_cam, "CMD": _df_cmd, "MNT": _df_mnt, "TIME": _df_time,
}


def _record_key(rec) -> str:
    return f"{type(rec).__name__}:{rec.source}" if hasattr(rec, "source") else type(rec).__name__


# ---------------------------------------------------------------------------
# The reader
# ---------------------------------------------------------------------------

PRESCAN_IMU_FRAMES = 50
PRESCAN_MAX_BYTES = 4 << 20


def choose_mav_sources(imu_count: Counter, alive: set, gnss_seen: Counter, sysid: Optional[int] = None,
                       imu_source: Optional[str] = None, gnss_source: Optional[str] = None) -> tuple:
    """``(sysid, compid, imu_source, gnss_source)`` from the first messages of a MAVLink stream.

    ``imu_count[(sysid, compid, name)]``: IMU messages seen; ``alive``: the
    streams among them with a non-zero acceleration; ``gnss_seen[(sysid,
    name)]``. The vehicle is the system with the most IMU messages (else the
    one sending GNSS); its IMU the first type of ``MAV_IMU_TYPES`` it sends
    alive (lowest component id); its GNSS the first type of ``MAV_GNSS_TYPES``.
    Choices given by the caller are kept.
    """
    if sysid is None:
        by_sys: Counter = Counter()
        for (sid, _, _), n in imu_count.items():
            by_sys[sid] += n
        sysid = by_sys.most_common(1)[0][0] if by_sys else (gnss_seen.most_common(1)[0][0][0] if gnss_seen else None)
    present = {(c, n) for (sid, c, n) in alive if sid == sysid}
    compid = None
    if imu_source is None:
        for name in MAV_IMU_TYPES:
            hits = [c for (c, n) in present if n == name]
            if hits:
                imu_source, compid = name, min(hits)
                break
    else:
        hits = [c for (sid, c, n) in imu_count if sid == sysid and n == imu_source]
        compid = min(hits) if hits else None
    if gnss_source is None:
        for name in MAV_GNSS_TYPES:
            if gnss_seen.get((sysid, name)):
                gnss_source = name
                break
    return sysid, compid, imu_source, gnss_source


class MavDecoder:
    """One MAVLink message of the chosen vehicle -> ``(t, record)`` or None (another system, a duplicate, ...).

    Messages addressed to the vehicle (its mission) are kept whoever sends them;
    a message repeated byte for byte (a link that forwards twice) is counted
    and dropped; a mapper's failure on a malformed field is counted
    (``stats.decode_errors``), never raised.
    """

    def __init__(self, vehicle: "_Vehicle", stats: "ReaderStats", sysid, compid, imu_source, gnss_source):
        self.mappers: dict[str, MavMapper] = dict(MAV_OTHER_MAPPERS)
        if imu_source:
            self.mappers[imu_source] = MAV_IMU_MAPPERS[imu_source]
        if gnss_source:
            self.mappers[gnss_source] = MAV_GNSS_MAPPERS[gnss_source]
        self.vehicle, self.stats = vehicle, stats
        self.sysid, self.compid, self.imu_name = sysid, compid, imu_source
        self._recent: dict = {}

    def decode(self, arrival, sid, cid, msgid, name, msg, payload):
        stats, vehicle = self.stats, self.vehicle
        # Rates on the vehicle's clock: arrival stamps run at another rate
        # when a simulator runs faster than real time.
        stats.count_message(name, vehicle.clock.now())
        stats.systems[sid] += 1
        if msg is None:
            return None
        if sid != self.sysid:
            if not (name in MAV_ADDRESSED_TO_VEHICLE and getattr(msg, "target_system", None) == self.sysid):
                return None
        elif name == self.imu_name and self.compid is not None and cid != self.compid:
            return None
        recent = self._recent
        key = (msgid, sid, cid, bytes(payload))
        if key in recent:
            stats.clock.duplicates += 1
            return None
        recent[key] = None
        if len(recent) > 512:
            del recent[next(iter(recent))]
        mapper = self.mappers.get(name)
        if mapper is None:
            return None
        try:
            return mapper(msg, vehicle, arrival)
        except (AttributeError, TypeError, ValueError, OverflowError, ZeroDivisionError):
            stats.decode_errors += 1
            return None


def imu_first(record) -> int:
    """Tie order of the re-ordering buffer: an IMU sample before the other records of its time.

    The Navigator integrates the interval up to an IMU sample's time with that
    sample; a fix at the same time, taken first, would integrate it with the
    previous sample instead. IMU first also sends that sample's output before
    the smoother's update for the fix (a live feed's latency).
    """
    return 0 if isinstance(record, ImuSample) else 1


def order_records(records, clock: "BootClock", reorder: "ReorderBuffer", stats: "ReaderStats") -> Iterator[Any]:
    """``(t, record)`` pairs -> records in time order, with the clock's events (resets, jumps) among them."""
    for t, rec in records:
        for ev_t, kind, detail in clock.pop_events():
            for out in reorder.push(ev_t, StreamEvent(ev_t, kind, detail)):
                stats.count_record(_record_key(out), out.t)
                yield out
        if not math.isfinite(t):
            stats.decode_errors += 1
            continue
        for out in reorder.push(t, rec):
            stats.count_record(_record_key(out), out.t)
            yield out
    for out in reorder.flush():
        stats.count_record(_record_key(out), out.t)
        yield out


class LogReader:
    """Iterate a log's typed records in time order (see the module docstring).

    Parameters
    ----------
    path: the log file; its format is read from its content.
    sysid: the vehicle to read in a tlog with several systems (default: the one with IMU data).
    imu_source / gnss_source: force one message type (e.g. ``"SCALED_IMU2"``, ``"IMU"``).
    reorder_window_s: how late a record may arrive and still be put in order.
    raw_imu_scale: RAW_IMU counts -> milli-g / milli-rad/s (1.0 for ArduPilot).
    progress: called with the number of bytes read, chunk by chunk (for a progress bar).

    After iteration ``stats`` holds counts, rates, the choices made and warnings.
    """

    def __init__(self, path: str, sysid: Optional[int] = None, imu_source: Optional[str] = None,
                 gnss_source: Optional[str] = None, reorder_window_s: float = 0.5,
                 raw_imu_scale: float = 1.0, progress: Optional[Callable[[int], None]] = None):
        self.path = str(path)
        self.size_bytes = os.path.getsize(self.path) if os.path.isfile(self.path) else 0
        self._progress = progress
        self.format = detect_format(self.path)
        self.stats = ReaderStats(format=self.format)
        self._sysid = sysid
        self._imu_source = imu_source
        self._gnss_source = gnss_source
        self._reorder_window_s = reorder_window_s
        self._raw_imu_scale = raw_imu_scale
        self._prescan()

    # -- choosing the vehicle and the sensor instances --------------------
    def _prescan(self) -> None:
        if self.format == FORMAT_TLOG:
            self._prescan_tlog()
        else:
            self._prescan_dataflash()
        s = self.stats
        s.sysid, s.imu_source, s.gnss_source = self._sysid, self._imu_source, self._gnss_source

    def _prescan_tlog(self) -> None:
        mavlink = _dialect()
        ids = {v.msgname: k for k, v in mavlink.mavlink_map.items()}
        wanted = {ids[n] for n in MAV_IMU_TYPES + MAV_GNSS_TYPES}
        scratch = ReaderStats()
        imu_count: Counter = Counter()
        alive: set = set()
        gnss_seen: Counter = Counter()
        with open(self.path, "rb") as f:
            for _arrival, sysid, compid, _msgid, name, msg, _ in iter_tlog_frames(f, scratch, wanted, mavlink):
                if msg is None or sysid == 255:
                    continue
                if self._sysid is not None and sysid != self._sysid:
                    continue
                if name in MAV_IMU_TYPES:
                    imu_count[(sysid, compid, name)] += 1
                    if math.sqrt(msg.xacc**2 + msg.yacc**2 + msg.zacc**2) > 0:
                        alive.add((sysid, compid, name))
                    if imu_count[(sysid, compid, name)] >= PRESCAN_IMU_FRAMES and alive:
                        break
                else:
                    gnss_seen[(sysid, name)] += 1
                if f.tell() > PRESCAN_MAX_BYTES and imu_count and alive:
                    break
        self._sysid, self._compid, self._imu_source, self._gnss_source = choose_mav_sources(
            imu_count, alive, gnss_seen, self._sysid, self._imu_source, self._gnss_source)

    def _prescan_dataflash(self) -> None:
        scratch = ReaderStats()
        names: Counter = Counter()
        it_fn = iter_dataflash_binary if self.format == FORMAT_DATAFLASH else iter_dataflash_text
        with open(self.path, "rb") as f:
            for k, (dft, _, _) in enumerate(it_fn(f, scratch, set())):
                names[dft.name] += 1
                if k > 20000 and names.get("IMU", 0) + names.get("GYR", 0) > PRESCAN_IMU_FRAMES:
                    break
        if self._imu_source is None:
            for name in DF_IMU_TYPES:
                present = names.get("ACC") and names.get("GYR") if name == "ACC+GYR" else names.get(name)
                if present:
                    self._imu_source = name
                    break
        if self._gnss_source is None:
            for name in DF_GNSS_TYPES:
                if names.get(name):
                    self._gnss_source = name
                    break

    # -- iteration ------------------------------------------------------------
    def __iter__(self) -> Iterator[Any]:
        clock = BootClock()
        self.stats.clock = clock.stats
        vehicle = _Vehicle(clock, self._raw_imu_scale)
        reorder = ReorderBuffer(clock.stats, self._reorder_window_s, rank=imu_first)
        if self.format == FORMAT_TLOG:
            records = self._iter_tlog(vehicle)
        else:
            records = self._iter_dataflash(vehicle)
        yield from order_records(records, clock, reorder, self.stats)
        self._finish_warnings()

    def _iter_tlog(self, vehicle: _Vehicle) -> Iterator[tuple[float, Any]]:
        mavlink = _dialect()
        dec = MavDecoder(vehicle, self.stats, self._sysid, self._compid, self._imu_source, self._gnss_source)
        ids = {v.msgname: k for k, v in mavlink.mavlink_map.items()}
        wanted = {ids[n] for n in dec.mappers if n in ids}
        with open(self.path, "rb") as f:
            for frame in iter_tlog_frames(f, self.stats, wanted, mavlink, self._progress):
                out = dec.decode(*frame)
                if out is not None:
                    yield out

    def _iter_dataflash(self, vehicle: _Vehicle) -> Iterator[tuple[float, Any]]:
        mappers: dict[str, DfMapper] = dict(DF_OTHER_MAPPERS)
        if self._imu_source:
            mappers.update(DF_IMU_MAPPERS[self._imu_source])
        if self._gnss_source:
            mappers.update(DF_GNSS_MAPPERS[self._gnss_source])
        it_fn = iter_dataflash_binary if self.format == FORMAT_DATAFLASH else iter_dataflash_text
        stats = self.stats
        with open(self.path, "rb") as f:
            for dft, fields, t_peek in it_fn(f, stats, set(mappers), self._progress):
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

    def _finish_warnings(self) -> None:
        s = self.stats
        w = s.warnings
        if not s.imu_source:
            w.append("no IMU messages found (navfuse needs HIGHRES_IMU, SCALED_IMU*, RAW_IMU or DataFlash IMU/ACC+GYR)")
        else:
            rate = self.imu_rate_hz()
            if rate < 50.0:
                w.append(f"IMU rate {rate:.1f} Hz ({s.imu_source}) is too low for good preintegration "
                         "(>= 50 Hz wanted); expect a degraded estimate")
            if s.imu_source == "RAW_IMU":
                w.append("IMU from RAW_IMU: units assume ArduPilot's scaled milli-g/milli-rad/s "
                         f"(raw_imu_scale={self._raw_imu_scale})")
        if not s.gnss_source:
            w.append("no GNSS messages found")
        if s.truncated_tail_bytes:
            w.append(f"log ends inside a message: last {s.truncated_tail_bytes} bytes skipped")
        if s.skipped_bytes - s.truncated_tail_bytes > 0:
            w.append(f"{s.bad_regions} damaged region(s), {s.skipped_bytes - s.truncated_tail_bytes} bytes skipped")
        c = s.clock
        if c.jumps_back:
            w.append(f"vehicle clock jumped back {c.jumps_back} time(s) (reboot?); continued on one clock")
        if c.out_of_order_dropped:
            w.append(f"{c.out_of_order_dropped} message(s) arrived too late to be put in order and were dropped")

    def imu_rate_hz(self) -> float:
        keys = [k for k in self.stats.records if k.startswith("ImuSample:")]
        return max((self.stats.record_rate_hz(k) for k in keys), default=0.0)


def read_log(path: str, **kw) -> tuple[list, ReaderStats]:
    """Read a whole log into memory (for tests and small logs): ``(records, stats)``."""
    reader = LogReader(path, **kw)
    return list(reader), reader.stats
