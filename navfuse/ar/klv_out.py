"""MISB ST 0601 KLV out: one UAS Local Set packet per frame, from navfuse's pose.

Encoding is the inverse of :mod:`navfuse.io.klv`'s linear mappings, at the
lengths ST 0601 gives each tag: unsigned ``x = round((v - a) / (b - a) (2^(8L) - 1))``;
signed ``x = round((v - (a + b)/2) / (b - a) (2^(8L) - 2))``. Items in tag order,
the precision time stamp (tag 2) first and the checksum (tag 1) last, over the
16-byte key and a BER length. A value outside its tag's range is clamped for
unsigned tags and sent as the reserved "out of range" value for signed ones.

:func:`pose_fields` turns a pose into the fields an FMV tool needs to draw the
footprint from a GPS-denied platform: the sensor position, the platform's
heading/pitch/roll (ZYX of ``R_ned_body``), the sensor's relative azimuth,
elevation and roll (ZYX of ``R_body_sensor``; boresight = sensor x), the field
of view, the slant range and the frame centre and corners where the rays meet
the terrain (or the ellipsoid at a given height).
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np

from navfuse.ar.camera import pixel_ray_sensor
from navfuse.geo import R_ENU_NED, LocalFrame, R_enu_ecef
from navfuse.io.klv import TAGS, UAS_LS_KEY, checksum
from navfuse.terrain.los import ray_terrain

# ST 0601 value lengths (bytes) of the tags this encoder writes
LENGTHS = {2: 8, 5: 2, 6: 2, 7: 2, 13: 4, 14: 4, 15: 2, 16: 2, 17: 2, 18: 4, 19: 4, 20: 4, 21: 4, 23: 4, 24: 4,
           25: 2, **{k: 2 for k in range(26, 34)}, 65: 1, 75: 2, **{k: 4 for k in range(82, 90)}, 90: 4, 91: 4}
NAME_TO_TAG = {name: tag for tag, (name, _, _) in TAGS.items()}
ST0601_VERSION = 17


class KlvEncodeError(ValueError):
    pass


def _ber_length(n: int) -> bytes:
    if n < 128:
        return bytes([n])
    body = n.to_bytes((n.bit_length() + 7) // 8, "big")
    return bytes([0x80 | len(body)]) + body


def encode_value(tag: int, v) -> bytes:
    """The value bytes of one tag."""
    if tag not in LENGTHS or tag not in TAGS:
        raise KlvEncodeError(f"tag {tag} is not one this encoder writes")
    L = LENGTHS[tag]
    _, kind, params = TAGS[tag]
    if kind == "uint_raw":
        return int(v).to_bytes(L, "big")
    a, b = params
    if kind == "uint":
        top = (1 << (8 * L)) - 1
        x = int(round((float(v) - a) / (b - a) * top))
        return min(max(x, 0), top).to_bytes(L, "big")
    if kind == "int":
        half = (1 << (8 * L - 1)) - 1
        x = int(round((float(v) - (a + b) / 2.0) / (b - a) * ((1 << (8 * L)) - 2)))
        if not math.isfinite(float(v)) or abs(x) > half:
            x = -(half + 1)  # reserved: out of range
        return x.to_bytes(L, "big", signed=True)
    raise KlvEncodeError(f"tag {tag}: {kind} values are not encoded here")


def encode_packet(fields: dict) -> bytes:
    """A UAS Local Set packet from ``{tag or field name: value}`` (names as :mod:`navfuse.io.klv` decodes them)."""
    items = {}
    for k, v in fields.items():
        if v is None:
            continue
        tag = NAME_TO_TAG.get(k, k) if isinstance(k, str) else int(k)
        if not isinstance(tag, int):
            raise KlvEncodeError(f"unknown ST 0601 field {k!r}")
        items[tag] = encode_value(tag, v)
    if 2 not in items:
        raise KlvEncodeError("an ST 0601 packet needs its precision time stamp (tag 2)")
    body = b"".join(bytes([t]) + _ber_length(len(items[t])) + items[t]
                    for t in [2] + sorted(t for t in items if t != 2))
    body += b"\x01\x02"  # the checksum item's tag and length, covered by the checksum
    head = UAS_LS_KEY + _ber_length(len(body) + 2)
    packet = head + body + b"\x00\x00"
    return packet[:-2] + checksum(packet).to_bytes(2, "big")


def _zyx_deg(R: np.ndarray) -> tuple[float, float, float]:
    """(yaw, pitch, roll) degrees of ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    yaw = math.atan2(R[1, 0], R[0, 0])
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    roll = math.atan2(R[2, 1], R[2, 2])
    return math.degrees(yaw), math.degrees(pitch), math.degrees(roll)


def pose_fields(t_unix_us: int, lla: tuple, R_ned_body: np.ndarray, R_ned_sensor: np.ndarray, hfov_deg: float,
                vfov_deg: float, ground, version: int = ST0601_VERSION) -> dict:
    """ST 0601 fields of one frame.

    ``ground(d_ned) -> (lat, lon, h) | None`` meets a sensor-frame ray (given
    in NED at the sensor) with the terrain: the boresight for the frame centre
    and slant range, the image corners for the corner points (full corners,
    tags 82-89, so a footprint larger than the offsets' +-0.075 deg still fits).
    """
    lat, lon, alt = lla
    heading, pitch, roll = _zyx_deg(R_ned_body)
    az, el, sroll = _zyx_deg(R_ned_body.T @ R_ned_sensor)
    f = {"precision_time_stamp_us": int(t_unix_us), "uas_ls_version": version,
         "platform_heading_deg": heading % 360.0, "platform_pitch_full_deg": pitch, "platform_roll_full_deg": roll,
         "sensor_latitude_deg": lat, "sensor_longitude_deg": lon, "sensor_true_altitude_m": alt,
         "sensor_hfov_deg": hfov_deg, "sensor_vfov_deg": vfov_deg, "sensor_relative_azimuth_deg": az % 360.0,
         "sensor_relative_elevation_deg": el, "sensor_relative_roll_deg": sroll % 360.0}
    if -20.0 <= pitch <= 20.0 and -50.0 <= roll <= 50.0:
        f.update(platform_pitch_deg=pitch, platform_roll_deg=roll)
    centre = ground(R_ned_sensor @ np.array([1.0, 0.0, 0.0]))
    if centre is not None:
        f.update(frame_center_latitude_deg=centre[0], frame_center_longitude_deg=centre[1],
                 frame_center_elevation_m=centre[2])
        e, n, u = LocalFrame(lat, lon, alt).lla_to_enu(*centre)
        f["slant_range_m"] = float(math.sqrt(e * e + n * n + u * u))
    for k, (cu, cv) in enumerate(((-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)), start=1):
        c = ground(R_ned_sensor @ pixel_ray_sensor(cu, cv, hfov_deg, vfov_deg))
        if c is not None:
            f[f"corner_latitude_{k}_deg"], f[f"corner_longitude_{k}_deg"] = c[0], c[1]
    return f


def terrain_ground(world, lla_sensor: tuple):
    """``ground(d_ned)`` on the world's reference DEM, for :func:`pose_fields`."""

    p = world.frame.lla_to_enu(*lla_sensor)
    R_w = world.frame.R_enu_ecef @ R_enu_ecef(lla_sensor[0], lla_sensor[1]).T  # sensor's ENU -> the world's

    def ground(d_ned: np.ndarray) -> Optional[tuple]:
        d = R_w @ (R_ENU_NED @ np.asarray(d_ned, float))
        q = ray_terrain(world.frame, world.dem_reference, p, d[None])[0]
        if not np.all(np.isfinite(q)):
            return None
        la, lo, h = world.frame.enu_to_lla(q)
        return float(la), float(lo), float(h)

    return ground


def frame_packet(world, frame, lla: tuple, R_ned_body: np.ndarray) -> bytes:
    """The ST 0601 packet of one camera frame at the estimated ``lla``: FOV from the frame's intrinsics,
    sensor attitude from its gimbal report, footprint on the world's reference DEM; time on the log's clock."""
    K, intr = frame.intrinsics.K, frame.intrinsics
    hfov = math.degrees(2 * math.atan(intr.width / (2 * K[0, 0])))
    vfov = math.degrees(2 * math.atan(intr.height / (2 * K[1, 1])))
    return encode_packet(pose_fields(int(round(frame.t * 1e6)), lla, R_ned_body, frame.gimbal, hfov, vfov,
                                     terrain_ground(world, lla)))
