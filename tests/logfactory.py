"""Small logs written for the tests: real pymavlink frames, real DataFlash records."""
from __future__ import annotations

import math
import struct

import numpy as np

from navfuse.io.tlog_writer import TlogWriter

T0_UNIX = 1_700_000_000.0


def write_vehicle_tlog(path, duration_s=4.0, imu_hz=200, gps_hz=5, sysid=1, extra_vehicle=False,
                       boot0_ms=1000, mavlink1_every=0):
    """A tlog of one vehicle (plus a GCS and optionally a second vehicle without IMU).

    Returns the list of what was written, for comparison: dicts with the message
    name, its boot time (s) and its raw fields.
    """
    written = []
    with TlogWriter(path, sysid=sysid, compid=1) as w:
        m = w.mav
        gcs = w.sender(255, 190)
        other = w.sender(2, 1)
        n = int(duration_s * imu_hz)
        for i in range(n):
            t_ms = boot0_ms + i * 1000 // imu_hz
            t_s = t_ms * 1e-3
            arrival = T0_UNIX + t_s + 0.02
            acc = (0.1 * math.sin(t_s), 0.2, -9.80665 + 0.05 * i / n)
            gyr = (0.01, -0.02 * math.cos(t_s), 0.03)
            msg = m.highres_imu_encode(int(t_ms * 1000), *acc, *gyr, 0.2, 0.0, 0.4, 1013.0, 0.0, 12.0, 20.0, 0x3F, 0)
            w.write(msg, arrival, mavlink1=bool(mavlink1_every and i % mavlink1_every == 0))
            written.append({"name": "HIGHRES_IMU", "t": t_s, "acc": acc, "gyr": gyr})
            if i % (imu_hz // gps_hz) == 0:
                lat, lon, alt = 47.3977419 + 1e-6 * i, 8.5455938, 488.0 + 0.001 * i
                gps = m.gps_raw_int_encode(int(t_ms * 1000), 3, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                           int(round(alt * 1000)), 120, 180, 1500, 9000, 12,
                                           int(alt * 1000) + 47000, 1500, 2500, 300, 0, 0)
                w.write(gps, arrival + 0.001)
                written.append({"name": "GPS_RAW_INT", "t": t_s, "lat": lat, "lon": lon, "alt": alt})
                w.write(m.attitude_encode(t_ms, 0.01, -0.02, 1.5, 0, 0, 0), arrival + 0.002)
                w.write(m.scaled_pressure_encode(t_ms, 950.0, 0.0, 2000), arrival + 0.003)
                w.write(m.simstate_encode(0.01, -0.02, 1.5, 0, 0, 0, 0, 0, 0, int(lat * 1e7), int(lon * 1e7)),
                        arrival + 0.004)
                w.write(m.global_position_int_encode(t_ms, int(lat * 1e7), int(lon * 1e7), int(alt * 1000), 0,
                                                     150, 0, 0, 9000), arrival + 0.005)
                if extra_vehicle:
                    w.write(other.gps_raw_int_encode(int(t_ms * 1000), 3, int(10 * 1e7), int(20 * 1e7), 0, 100,
                                                     100, 0, 0, 8), arrival + 0.006, sender=other)
                    w.write(gcs.heartbeat_encode(6, 8, 0, 0, 4, 3), arrival + 0.007, sender=gcs)
        # A mission item sent by the ground station to the vehicle.
        w.write(gcs.mission_item_int_encode(sysid, 1, 0, 3, 16, 0, 1, 0, 0, 0, 0, 474000000, 85500000, 50.0, 0),
                T0_UNIX + duration_s + 1.0, sender=gcs)
    return written


# ---------------------------------------------------------------------------
# DataFlash
# ---------------------------------------------------------------------------

DF_FORMATS = {
    # name: (type id, format chars, columns)
    "IMU": (130, "QBffffff", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ"),
    "GPS": (131, "QBBIHBcLLeffff", "TimeUS,I,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ,Yaw"),
    "BARO": (132, "QBfff", "TimeUS,I,Alt,Press,Temp"),
    "ATT": (133, "Qccccc", "TimeUS,DesRoll,Roll,DesPitch,Pitch,Yaw"),
}
_STRUCT = {"Q": "Q", "B": "B", "f": "f", "I": "I", "H": "H", "c": "h", "L": "i", "e": "i"}
_SCALE = {"c": 100.0, "L": 1e7, "e": 100.0}


def _df_fmt_record(type_id, name, fmt, cols):
    length = 3 + struct.calcsize("<" + "".join(_STRUCT[c] for c in fmt))
    return b"\xa3\x95\x80" + struct.pack("<BB4s16s64s", type_id, length, name.encode(), fmt.encode(), cols.encode())


def _df_record(name, values):
    type_id, fmt, _ = DF_FORMATS[name]
    raw = [int(round(v * _SCALE[c])) if c in _SCALE else v for v, c in zip(values, fmt)]
    return b"\xa3\x95" + bytes([type_id]) + struct.pack("<" + "".join(_STRUCT[c] for c in fmt), *raw)


def write_dataflash(path, duration_s=3.0, imu_hz=100, text=False):
    """A small ArduPilot-style DataFlash log (binary, or the text form)."""
    rows = []  # (name, values)
    n = int(duration_s * imu_hz)
    for i in range(n):
        t_us = 5_000_000 + i * 1_000_000 // imu_hz
        rows.append(("IMU", [t_us, 0, 0.01, 0.02, -0.03, 0.1, -0.2, -9.8]))
        rows.append(("IMU", [t_us, 1, 9.0, 9.0, 9.0, 9.0, 9.0, 9.0]))  # a second instance: not chosen
        if i % (imu_hz // 5) == 0:
            rows.append(("GPS", [t_us, 0, 3, 1000, 2200, 14, 0.8, -35.3632621 + 1e-6 * i, 149.1652374, 584.0,
                                 10.0, 90.0, -0.5, 0.0]))
            rows.append(("BARO", [t_us, 0, 1.5, 95000.0, 25.0]))
            rows.append(("ATT", [t_us, 0.0, 10.0, 0.0, -5.0, 270.0]))
    if text:
        lines = ["FMT, 128, 89, FMT, BBnNZ, Type,Length,Name,Format,Columns"]
        for name, (tid, fmt, cols) in DF_FORMATS.items():
            length = 3 + struct.calcsize("<" + "".join(_STRUCT[c] for c in fmt))
            lines.append(f"FMT, {tid}, {length}, {name}, {fmt}, {cols}")
        for name, vals in rows:
            lines.append(name + ", " + ", ".join(repr(v) if isinstance(v, float) else str(v) for v in vals))
        with open(path, "w") as f:
            f.write("\n".join(lines) + "\n")
        return rows
    with open(path, "wb") as f:
        f.write(b"\xa3\x95\x80" +
                struct.pack("<BB4s16s64s", 128, 89, b"FMT", b"BBnNZ", b"Type,Length,Name,Format,Columns"))
        for name, (tid, fmt, cols) in DF_FORMATS.items():
            f.write(_df_fmt_record(tid, name, fmt, cols))
        for name, vals in rows:
            f.write(_df_record(name, vals))
    return rows


def accel_norms(records):
    return np.array([np.linalg.norm(r.accel_mps2) for r in records])
