"""MAVLink telemetry logs (.tlog): framing with resynchronisation, the vehicle's messages as typed records.

Each frame is an 8-byte big-endian Unix arrival time (us) and a MAVLink 1 or 2
message, decoded by pymavlink's ``all`` dialect (CRC and MAVLink 2 payload
truncation handled there). Our part: the framing and resynchronisation, the
choice of one vehicle and one IMU/GNSS instance (:func:`choose_mav_sources`),
the units and frames (:class:`MavDecoder`), the clock.

Units read (MAVLink common.xml): SCALED_IMU* and RAW_IMU accel in milli-g and
gyro in milli-rad/s (RAW_IMU as ArduPilot sends it, already scaled; other
autopilots need ``raw_imu_scale``), HIGHRES_IMU in m/s^2 and rad/s;
GPS_RAW_INT lat/lon 1e-7 deg, alt mm MSL, vel cm/s, cog cdeg, eph/epv HDOP/VDOP
x100 (used as metres at 1 m UERE when h_acc/v_acc are absent).

A format module gives the reader :func:`prescan` (choose the sources) and
:func:`records` (``(arrival_s, record)`` in file order).
"""
from __future__ import annotations

import math
import struct
from collections import Counter
from typing import Any, Callable, Iterator, Optional

import numpy as np

from navfuse.geo import G0_MPS2, R_to_quat, euler_zyx_to_R
from navfuse.io.logs.base import (
    PRESCAN_IMU_FRAMES,
    PRESCAN_MAX_BYTES,
    UINT16_MAX,
    UNIX_US_MIN,
    ReaderStats,
    _Chunks,
    _pressure_altitude_m,
    _Vehicle,
    _vel_from_speed_course,
)
from navfuse.types import (
    AttitudeRef,
    BaroSample,
    CameraEvent,
    GimbalAttitude,
    GnssFix,
    ImuSample,
    MagSample,
    MissionItem,
    OnboardEstimate,
    Truth,
)

# Preference orders: the first present (and alive) is used; the choice is reported.
MAV_IMU_TYPES = ("HIGHRES_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "RAW_IMU")


MAV_GNSS_TYPES = ("GPS_RAW_INT", "GPS_INPUT", "GPS2_RAW")


def _dialect():
    from pymavlink.dialects.v20 import all as mavlink_all

    return mavlink_all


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
    _mag_alongside(v, t, (m.xmag, m.ymag, m.zmag), "HIGHRES_IMU")
    return t, ImuSample(t, np.array([m.xacc, m.yacc, m.zacc], dtype=float),
                        np.array([m.xgyro, m.ygyro, m.zgyro], dtype=float), "HIGHRES_IMU")


def _mag_alongside(v: _Vehicle, t: float, mag: tuple, name: str) -> None:
    """The magnetometer fields of an IMU message as a second record, when present (gauss or mG; a still
    simulator repeats them exactly: each message is a reading)."""
    if any(mag):
        v.pending.append((t, MagSample(t, np.array(mag, dtype=float), f"{name}.mag")))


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
        if name != "RAW_IMU":  # RAW_IMU's magnetometer is in raw counts
            _mag_alongside(v, t, (m.xmag, m.ymag, m.zmag), name)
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

    def records_of(self, *frame) -> Iterator[tuple[float, Any]]:
        """``(t, record)`` of one frame (:meth:`decode`): none, one, or more (an IMU's magnetometer too)."""
        out = self.decode(*frame)
        if out is not None:
            yield out
        while self.vehicle.pending:
            yield self.vehicle.pending.pop(0)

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


def prescan(reader) -> None:
    """The vehicle (system id), its IMU and GNSS messages: from the first frames (``choose_mav_sources``)."""
    mavlink = _dialect()
    ids = {v.msgname: k for k, v in mavlink.mavlink_map.items()}
    wanted = {ids[n] for n in MAV_IMU_TYPES + MAV_GNSS_TYPES}
    scratch = ReaderStats()
    imu_count: Counter = Counter()
    alive: set = set()
    gnss_seen: Counter = Counter()
    with open(reader.path, "rb") as f:
        for _arrival, sysid, compid, _msgid, name, msg, _ in iter_tlog_frames(f, scratch, wanted, mavlink):
            if msg is None or sysid == 255:
                continue
            if reader.sysid is not None and sysid != reader.sysid:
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
    reader.sysid, reader.compid, reader.imu_source, reader.gnss_source = choose_mav_sources(
        imu_count, alive, gnss_seen, reader.sysid, reader.imu_source, reader.gnss_source)


def records(reader, vehicle: _Vehicle) -> Iterator[tuple[float, Any]]:
    """``(arrival_s, record)`` of the chosen vehicle's messages, in file order."""
    mavlink = _dialect()
    dec = MavDecoder(vehicle, reader.stats, reader.sysid, reader.compid, reader.imu_source, reader.gnss_source)
    ids = {v.msgname: k for k, v in mavlink.mavlink_map.items()}
    wanted = {ids[n] for n in dec.mappers if n in ids}
    with open(reader.path, "rb") as f:
        for frame in iter_tlog_frames(f, reader.stats, wanted, mavlink, reader.progress):
            yield from dec.records_of(*frame)
