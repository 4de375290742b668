"""MISB ST 0601 (UAS Datalink Local Set) KLV: decode the packets that carry a camera's pose.

Packet layout
-------------
16-byte Universal Label ``06 0E 2B 34 02 0B 01 01 0E 01 03 01 01 00 00 00``, a
BER length (short form < 128, or ``0x8N`` followed by N bytes), then items
``tag, length, value``. Tags are BER-OID: bytes with the high bit set carry 7
more bits each (so tags >= 128 take two bytes). The last item is the checksum
(tag 1, 2 bytes): the 16-bit sum of every byte from the key up to and including
the checksum's length byte, even-indexed bytes shifted left by 8::

    bcc = sum(b << (8 * ((i + 1) % 2)) for i, b in enumerate(packet[:-2])) & 0xFFFF

Value mappings
--------------
*Linear* tags map an integer of L bytes onto a range: unsigned ``x * (b - a) /
(2^(8L) - 1) + a``; signed symmetric ``x * (b - a) / (2^(8L) - 2) + a_mid`` where
the most negative integer (``0x80..``) is the reserved "out of range" value,
decoded as ``None`` and listed in ``errors``. *IMAPB* tags (ST 1201) map
``x`` onto ``[a, b]`` with ``bPow = ceil(log2(b - a))``, ``dPow = 8L - 1``,
``sR = 2^(bPow - dPow)``, ``zOffset = sF a - floor(sF a)`` (``sF = 1/sR``)
when ``a < 0 < b``: ``y = sR (x - zOffset) + a``; the patterns with the top bit set
are ST 1201's special values (``None`` here, reason in ``errors``).

Angles are degrees as the standard gives them (this is a file boundary);
:mod:`navfuse.ar.camera` turns them into rotations. Heights: MSL for tags 15/25,
the ellipsoid for 75/104.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterator, Optional

UAS_LS_KEY = bytes.fromhex("060e2b34020b01010e01030101000000")


class KlvError(ValueError):
    """A packet that cannot be decoded; the text says where and why."""


# tag: (name, kind, params). kind: "uint"/"int" linear (a, b), "imapb" (a, b), "str", "uint_raw", "time".
TAGS: dict[int, tuple[str, str, tuple]] = {
    2: ("precision_time_stamp_us", "uint_raw", ()),
    3: ("mission_id", "str", ()),
    4: ("platform_tail_number", "str", ()),
    5: ("platform_heading_deg", "uint", (0.0, 360.0)),
    6: ("platform_pitch_deg", "int", (-20.0, 20.0)),
    7: ("platform_roll_deg", "int", (-50.0, 50.0)),
    10: ("platform_designation", "str", ()),
    11: ("image_source_sensor", "str", ()),
    12: ("image_coordinate_system", "str", ()),
    13: ("sensor_latitude_deg", "int", (-90.0, 90.0)),
    14: ("sensor_longitude_deg", "int", (-180.0, 180.0)),
    15: ("sensor_true_altitude_m", "uint", (-900.0, 19000.0)),
    16: ("sensor_hfov_deg", "uint", (0.0, 180.0)),
    17: ("sensor_vfov_deg", "uint", (0.0, 180.0)),
    18: ("sensor_relative_azimuth_deg", "uint", (0.0, 360.0)),
    19: ("sensor_relative_elevation_deg", "int", (-180.0, 180.0)),
    20: ("sensor_relative_roll_deg", "uint", (0.0, 360.0)),
    21: ("slant_range_m", "uint", (0.0, 5e6)),
    22: ("target_width_m", "uint", (0.0, 10000.0)),
    23: ("frame_center_latitude_deg", "int", (-90.0, 90.0)),
    24: ("frame_center_longitude_deg", "int", (-180.0, 180.0)),
    25: ("frame_center_elevation_m", "uint", (-900.0, 19000.0)),
    26: ("offset_corner_latitude_1_deg", "int", (-0.075, 0.075)),
    27: ("offset_corner_longitude_1_deg", "int", (-0.075, 0.075)),
    28: ("offset_corner_latitude_2_deg", "int", (-0.075, 0.075)),
    29: ("offset_corner_longitude_2_deg", "int", (-0.075, 0.075)),
    30: ("offset_corner_latitude_3_deg", "int", (-0.075, 0.075)),
    31: ("offset_corner_longitude_3_deg", "int", (-0.075, 0.075)),
    32: ("offset_corner_latitude_4_deg", "int", (-0.075, 0.075)),
    33: ("offset_corner_longitude_4_deg", "int", (-0.075, 0.075)),
    65: ("uas_ls_version", "uint_raw", ()),
    75: ("sensor_ellipsoid_height_m", "uint", (-900.0, 19000.0)),
    82: ("corner_latitude_1_deg", "int", (-90.0, 90.0)),
    83: ("corner_longitude_1_deg", "int", (-180.0, 180.0)),
    84: ("corner_latitude_2_deg", "int", (-90.0, 90.0)),
    85: ("corner_longitude_2_deg", "int", (-180.0, 180.0)),
    86: ("corner_latitude_3_deg", "int", (-90.0, 90.0)),
    87: ("corner_longitude_3_deg", "int", (-180.0, 180.0)),
    88: ("corner_latitude_4_deg", "int", (-90.0, 90.0)),
    89: ("corner_longitude_4_deg", "int", (-180.0, 180.0)),
    90: ("platform_pitch_full_deg", "int", (-90.0, 90.0)),
    91: ("platform_roll_full_deg", "int", (-90.0, 90.0)),
    96: ("target_width_extended_m", "imapb", (0.0, 1.5e6)),
    104: ("sensor_ellipsoid_height_extended_m", "imapb", (-900.0, 40000.0)),
    113: ("altitude_agl_m", "imapb", (-900.0, 40000.0)),
}


def ber_length(buf: bytes, at: int) -> tuple[int, int]:
    """``(length, bytes used)`` of the BER length at ``at``."""
    if at >= len(buf):
        raise KlvError(f"byte {at}: a BER length was expected, the data ended")
    first = buf[at]
    if first < 0x80:
        return first, 1
    n = first & 0x7F
    if n == 0 or n > 8 or at + 1 + n > len(buf):
        raise KlvError(f"byte {at}: BER long-form length of {n} bytes does not fit")
    return int.from_bytes(buf[at + 1:at + 1 + n], "big"), 1 + n


def ber_oid(buf: bytes, at: int) -> tuple[int, int]:
    """``(tag, bytes used)`` of the BER-OID tag at ``at`` (7 bits per byte, high bit = more)."""
    tag, i = 0, at
    while True:
        if i >= len(buf) or i - at > 4:
            raise KlvError(f"byte {at}: BER-OID tag runs past the data")
        b = buf[i]
        tag = (tag << 7) | (b & 0x7F)
        i += 1
        if not b & 0x80:
            return tag, i - at


def checksum(packet: bytes) -> int:
    """ST 0601 16-bit checksum over ``packet`` without its last two bytes (the checksum value)."""
    bcc = 0
    for i, b in enumerate(packet[:-2]):
        bcc += b << (8 * ((i + 1) % 2))
    return bcc & 0xFFFF


def linear(raw: bytes, a: float, b: float, signed: bool) -> Optional[float]:
    """Linear mapping of an L-byte integer onto ``[a, b]``; ``None`` for the signed error value."""
    L = len(raw)
    x = int.from_bytes(raw, "big", signed=signed)
    if signed:
        if x == -(1 << (8 * L - 1)):
            return None  # reserved: out of range
        return x * (b - a) / ((1 << (8 * L)) - 2) + (a + b) / 2.0
    return x * (b - a) / ((1 << (8 * L)) - 1) + a


def imapb(raw: bytes, a: float, b: float) -> Optional[float]:
    """ST 1201 IMAPB decode of an L-byte value onto ``[a, b]``; ``None`` for special values."""
    L = len(raw)
    x = int.from_bytes(raw, "big")
    if raw and raw[0] & 0x80:
        return None  # ST 1201 special values (+-inf, NaN, user-defined) have the top bit set
    b_pow = math.ceil(math.log2(b - a))
    d_pow = 8 * L - 1
    s_f = 2.0 ** (d_pow - b_pow)
    s_r = 2.0 ** (b_pow - d_pow)
    z = s_f * a - math.floor(s_f * a) if a < 0 < b else 0.0
    return s_r * (x - z) + a


@dataclass
class KlvPacket:
    """One decoded UAS Local Set packet."""

    offset: int
    values: dict = field(default_factory=dict)  # name -> decoded value (None: reserved/error value)
    raw: dict = field(default_factory=dict)  # tag -> value bytes, every tag, known or not
    errors: dict = field(default_factory=dict)  # name -> why the value is None
    checksum_ok: bool = False
    unknown_tags: list = field(default_factory=list)


def decode_packet(buf: bytes, at: int = 0, strict: bool = True) -> tuple[KlvPacket, int]:
    """Decode the packet starting at ``at``; returns it and the offset after it.

    ``strict``: a bad checksum raises :class:`KlvError`; otherwise the packet is
    returned with ``checksum_ok = False`` (the lenient option).
    """
    if buf[at:at + 16] != UAS_LS_KEY:
        raise KlvError(f"byte {at}: not the UAS Local Set key")
    length, n = ber_length(buf, at + 16)
    start = at + 16 + n
    end = start + length
    if end > len(buf):
        raise KlvError(f"byte {at}: packet of {length} bytes runs past the end of the data ({len(buf) - start} left)")
    pkt = KlvPacket(offset=at)
    i = start
    while i < end:
        tag, nt = ber_oid(buf, i)
        ln, nl = ber_length(buf, i + nt)
        v0 = i + nt + nl
        if v0 + ln > end:
            raise KlvError(f"byte {i}: tag {tag} value of {ln} bytes runs past its packet")
        value = bytes(buf[v0:v0 + ln])
        pkt.raw[tag] = value
        if tag == 1:
            if ln != 2 or v0 + 2 != end:
                raise KlvError(f"byte {i}: the checksum must be the packet's last item, 2 bytes")
            pkt.checksum_ok = int.from_bytes(value, "big") == checksum(bytes(buf[at:end]))
        elif tag in TAGS:
            _decode_value(pkt, tag, value)
        else:
            pkt.unknown_tags.append(tag)
        i = v0 + ln
    if 1 not in pkt.raw:
        raise KlvError(f"byte {at}: packet without a checksum")
    if strict and not pkt.checksum_ok:
        raise KlvError(f"byte {at}: checksum mismatch")
    return pkt, end


def _decode_value(pkt: KlvPacket, tag: int, value: bytes) -> None:
    name, kind, params = TAGS[tag]
    if kind == "str":
        pkt.values[name] = value.decode("utf-8", errors="replace")
    elif kind == "uint_raw":
        pkt.values[name] = int.from_bytes(value, "big")
    elif kind in ("uint", "int"):
        if not value:
            pkt.values[name], pkt.errors[name] = None, "empty value"
            return
        v = linear(value, params[0], params[1], signed=(kind == "int"))
        pkt.values[name] = v
        if v is None:
            pkt.errors[name] = "reserved value: out of range"
    elif kind == "imapb":
        v = imapb(value, *params) if value else None
        pkt.values[name] = v
        if v is None:
            pkt.errors[name] = "IMAPB special value"


@dataclass
class KlvStats:
    packets: int = 0
    bad_checksum: int = 0
    skipped_bytes: int = 0
    errors: list = field(default_factory=list)


def iter_packets(buf: bytes, strict: bool = True, stats: Optional[KlvStats] = None) -> Iterator[KlvPacket]:
    """Every UAS Local Set packet in ``buf``; bytes between packets and bad packets are skipped and counted."""
    stats = stats if stats is not None else KlvStats()
    i = 0
    while True:
        k = buf.find(UAS_LS_KEY, i)
        if k < 0:
            stats.skipped_bytes += len(buf) - i
            return
        stats.skipped_bytes += k - i
        try:
            pkt, nxt = decode_packet(buf, k, strict)
        except KlvError as e:
            if "checksum mismatch" in str(e):
                stats.bad_checksum += 1
            stats.errors.append(str(e))
            stats.skipped_bytes += 16
            i = k + 16
            continue
        stats.packets += 1
        if not pkt.checksum_ok:
            stats.bad_checksum += 1
        i = nxt
        yield pkt


class KlvState:
    """Values a sender omits keep their last value (ST 0601 allows sending only what changed)."""

    def __init__(self):
        self.values: dict = {}

    def update(self, pkt: KlvPacket) -> dict:
        self.values.update(pkt.values)
        return dict(self.values)


def read_klv(path: str, strict: bool = True) -> tuple[list[KlvPacket], KlvStats]:
    with open(path, "rb") as f:
        data = f.read()
    stats = KlvStats()
    return list(iter_packets(data, strict, stats)), stats


__all__ = ["KlvPacket", "KlvError", "KlvState", "KlvStats", "decode_packet", "iter_packets", "read_klv",
           "checksum", "linear", "imapb", "ber_oid", "ber_length", "UAS_LS_KEY", "TAGS"]
