"""MISB ST 0601 KLV: the published example packets, the real Cheyenne and AR5 streams, damage."""
import math

import pytest
from conftest import SHARED_DATA, need_shared

from navfuse.io.klv import KlvError, KlvState, ber_length, ber_oid, checksum, decode_packet, imapb, linear, read_klv

KLV = SHARED_DATA / "klv"


def test_ber_and_mappings_by_hand():
    assert ber_oid(bytes([0x05]), 0) == (5, 1)
    assert ber_oid(bytes([0x81, 0x01]), 0) == (129, 2)  # a two-byte BER-OID tag
    assert ber_length(bytes([0x82, 0x01, 0x30]), 0) == (0x130, 3)
    assert linear(bytes([0xFF, 0xFF]), 0.0, 360.0, signed=False) == pytest.approx(360.0)
    assert linear(bytes([0x80, 0x00]), -20.0, 20.0, signed=True) is None  # the reserved error value
    assert linear(bytes([0x7F, 0xFF]), -20.0, 20.0, signed=True) == pytest.approx(20.0)
    # ST 1201 IMAPB(-900, 40000, 3 bytes): 0 maps to the minimum; special values (top bit) to None.
    assert imapb(bytes([0, 0, 0]), -900.0, 40000.0) == pytest.approx(-900.0, abs=0.01)
    assert imapb(bytes([0x80, 0, 0]), -900.0, 40000.0) is None


def test_misb_example_packet_values():
    pkts, stats = read_klv(str(need_shared(KLV / "st0902_dynamic_only.bin")))
    assert len(pkts) == 1 and pkts[0].checksum_ok and stats.skipped_bytes == 0
    v = pkts[0].values
    # The raw integers of the example and the standard's mappings, by hand:
    assert v["precision_time_stamp_us"] == 0x0004605058_4E0180  # 2009-01-12 22:08:22 UTC
    assert v["platform_heading_deg"] == pytest.approx(0x71C2 * 360 / 65535, abs=1e-12)
    assert v["platform_pitch_deg"] == pytest.approx((0xFD3D - 65536) * 40 / 65534, abs=1e-12)
    assert v["sensor_latitude_deg"] == pytest.approx(0x5595B66D * 180 / 4294967294, abs=1e-12)
    assert v["sensor_true_altitude_m"] == pytest.approx(0xC221 * 19900 / 65535 - 900, abs=1e-9)
    assert v["slant_range_m"] == pytest.approx(0x03830926 * 5e6 / 4294967295, abs=1e-9)
    assert v["uas_ls_version"] == 6
    assert round(v["platform_heading_deg"], 4) == 159.9744  # as the standard's example table prints it


def test_published_constant_packet_has_a_bad_checksum():
    data = need_shared(KLV / "st0902_dynamic_constant.bin").read_bytes()
    with pytest.raises(KlvError, match="checksum"):
        decode_packet(data)
    pkt, _ = decode_packet(data, strict=False)  # the lenient option
    assert not pkt.checksum_ok and pkt.values["mission_id"] == "Mission 12"
    assert checksum(data) == 0x3E1E and data[-2:] == bytes([0xAA, 0x43])


def test_corrupted_checksum_is_rejected():
    data = bytearray(need_shared(KLV / "st0902_dynamic_only.bin").read_bytes())
    data[25] ^= 0x01  # inside the time stamp's value: the structure still parses
    with pytest.raises(KlvError, match="checksum"):
        decode_packet(bytes(data))


@pytest.mark.parametrize("name, n", [("cheyenne_st0601.bin", 407), ("ar5_realflight_v11.bin", 19)])
def test_real_streams_decode_every_packet(name, n):
    pkts, stats = read_klv(str(need_shared(KLV / name)))
    assert stats.packets == n and len(pkts) == n
    assert stats.bad_checksum == 0 and stats.skipped_bytes == 0 and not stats.errors
    for p in pkts:
        lat, lon = p.values.get("sensor_latitude_deg"), p.values.get("sensor_longitude_deg")
        assert lat is None or -90 <= lat <= 90
        assert lon is None or -180 <= lon <= 180


def test_ar5_reserved_values_are_flagged_not_garbage():
    pkts, _ = read_klv(str(need_shared(KLV / "ar5_realflight_v11.bin")))
    p = pkts[0]
    assert p.values["uas_ls_version"] == 11
    assert p.values["frame_center_latitude_deg"] is None
    assert "out of range" in p.errors["frame_center_latitude_deg"]


def test_omitted_values_keep_their_last_value():
    pkts, _ = read_klv(str(need_shared(KLV / "cheyenne_st0601.bin")))
    state = KlvState()
    merged = [state.update(p) for p in pkts]
    assert all("sensor_latitude_deg" in m for m in merged)
    assert all(math.isfinite(m["platform_heading_deg"]) for m in merged)


def test_agrees_with_an_independent_decoder():
    st = pytest.importorskip("stanag4609.st0601", reason="stanag4609 (dev extra) is the oracle")
    names = {5: "platform_heading_deg", 6: "platform_pitch_deg", 7: "platform_roll_deg",
             13: "sensor_latitude_deg", 14: "sensor_longitude_deg", 15: "sensor_true_altitude_m",
             16: "sensor_hfov_deg", 17: "sensor_vfov_deg", 18: "sensor_relative_azimuth_deg",
             19: "sensor_relative_elevation_deg", 20: "sensor_relative_roll_deg", 21: "slant_range_m",
             23: "frame_center_latitude_deg", 24: "frame_center_longitude_deg", 25: "frame_center_elevation_m",
             26: "offset_corner_latitude_1_deg", 27: "offset_corner_longitude_1_deg"}
    data = need_shared(KLV / "cheyenne_st0601.bin").read_bytes()
    pkts, _ = read_klv(str(KLV / "cheyenne_st0601.bin"))
    checked = 0
    for p in pkts[:50]:
        length, n = ber_length(data, p.offset + 16)
        # PRESERVE: the oracle is stricter than ST 0601 needs about the nested security set (ST 0102).
        ref = st.decode_uas_local_set(data[p.offset:p.offset + 16 + n + length], verify_checksum=True,
                                      require_version=False, field_decoding=st.FieldDecodingMode.PRESERVE)
        for f in ref.fields:
            name = names.get(f.definition.tag)
            if name and isinstance(f.value, float):
                assert p.values[name] == pytest.approx(f.value, rel=1e-12, abs=1e-9), (name, p.offset)
                checked += 1
    assert checked > 500
