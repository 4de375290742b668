"""ST 0601 KLV out: byte for byte against an independent encoder, round trips through our decoder and pose chain."""
from __future__ import annotations

import math

import numpy as np
import pytest

from navfuse.ar.camera import R_ned_sensor_st0601, ground_point
from navfuse.ar.klv_out import LENGTHS, encode_packet, pose_fields
from navfuse.geo import euler_zyx_to_R
from navfuse.io.klv import TAGS, checksum, decode_packet


def _random_fields(rng) -> dict:
    f = {2: int(rng.integers(10 ** 15, 2 * 10 ** 15)), 65: 17}
    for tag in LENGTHS:
        if tag in (2, 65):
            continue
        _, kind, (a, b) = TAGS[tag]
        f[tag] = float(rng.uniform(a, b))
    return f


def test_bytes_agree_with_an_independent_encoder():
    st = pytest.importorskip("stanag4609", reason="stanag4609 (dev extra) is the oracle")
    rng = np.random.default_rng(0)
    for _ in range(200):
        f = _random_fields(rng)
        assert encode_packet(f) == st.encode_uas_local_set(f)


def test_round_trip_through_our_decoder_within_the_quantisation():
    rng = np.random.default_rng(1)
    for _ in range(100):
        f = _random_fields(rng)
        pkt, end = decode_packet(encode_packet(f))
        assert pkt.checksum_ok and not pkt.unknown_tags
        for tag, v in f.items():
            name, kind, params = TAGS[tag]
            got = pkt.values[name]
            if kind == "uint_raw":
                assert got == v
            else:
                a, b = params
                assert abs(got - v) <= (b - a) / (2 ** (8 * LENGTHS[tag]) - 2)  # one step


def test_checksum_and_out_of_range_values():
    p = encode_packet({"precision_time_stamp_us": 1, "uas_ls_version": 17, "platform_pitch_deg": 45.0,
                       "platform_heading_deg": 400.0})
    assert int.from_bytes(p[-2:], "big") == checksum(p)
    pkt, _ = decode_packet(p)
    assert pkt.values["platform_pitch_deg"] is None  # signed, beyond +-20 deg: the reserved value
    assert pkt.values["platform_heading_deg"] == pytest.approx(360.0)  # unsigned: clamped
    bad = bytearray(p)
    bad[20] ^= 0xFF
    with pytest.raises(ValueError):
        decode_packet(bytes(bad))


def test_a_pose_comes_back_through_the_st0601_chain():
    """Encode a banked platform with a slewed sensor; decode; the frame centre recomputed is where it was."""
    lat, lon, alt, h_ground = 41.13, -104.8, 2900.0, 1850.0
    R_body = euler_zyx_to_R(math.radians(12.0), math.radians(-3.0), math.radians(250.0))
    R_sensor = R_body @ euler_zyx_to_R(math.radians(2.0), math.radians(-35.0), math.radians(30.0))

    def ellipsoid(d_ned):
        return ground_point(lat, lon, alt, np.eye(3), d_ned, h_ground)

    f = pose_fields(1_700_000_000_000_000, (lat, lon, alt), R_body, R_sensor, 20.0, 15.0, ellipsoid)
    pkt, _ = decode_packet(encode_packet(f))
    v = pkt.values
    R = R_ned_sensor_st0601(v["platform_heading_deg"], v["platform_pitch_full_deg"], v["platform_roll_full_deg"],
                            v["sensor_relative_azimuth_deg"], v["sensor_relative_elevation_deg"],
                            v["sensor_relative_roll_deg"])
    assert np.allclose(R, R_sensor, atol=1e-4)
    q = ground_point(v["sensor_latitude_deg"], v["sensor_longitude_deg"], v["sensor_true_altitude_m"], R,
                     np.array([1.0, 0.0, 0.0]), h_ground, slant_m=v["slant_range_m"])
    m_per_deg = math.pi / 180 * 6378137.0
    d = math.hypot((q[0] - v["frame_center_latitude_deg"]) * m_per_deg,
                   (q[1] - v["frame_center_longitude_deg"]) * m_per_deg * math.cos(math.radians(lat)))
    assert d < 0.5  # 2 km of slant range, angles quantised to about 1e-4 deg
    assert all(v[f"corner_latitude_{k}_deg"] is not None for k in range(1, 5))
