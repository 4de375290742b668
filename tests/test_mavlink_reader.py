"""The log reader on logs written for the purpose: units, choices, clock handling, damage."""
import math

import numpy as np
import pytest
from logfactory import T0_UNIX, write_dataflash, write_vehicle_tlog

from navfuse.io.logs import LogError, LogReader, read_log
from navfuse.io.tlog_writer import TlogWriter
from navfuse.types import AttitudeRef, BaroSample, GnssFix, ImuSample, MissionItem, OnboardEstimate, StreamEvent, Truth


def _of(records, kind):
    return [r for r in records if isinstance(r, kind)]


def test_tlog_values_round_trip(tmp_path):
    path = tmp_path / "v.tlog"
    written = write_vehicle_tlog(path)
    recs, stats = read_log(str(path))
    imu = _of(recs, ImuSample)
    w_imu = [w for w in written if w["name"] == "HIGHRES_IMU"]
    assert stats.imu_source == "HIGHRES_IMU" and len(imu) == len(w_imu)
    for r, w in zip(imu, w_imu):
        assert r.t == pytest.approx(w["t"], abs=1e-6)
        np.testing.assert_allclose(r.accel_mps2, w["acc"], rtol=1e-6, atol=1e-6)  # float32 on the wire
        np.testing.assert_allclose(r.gyro_radps, w["gyr"], rtol=1e-6, atol=1e-7)
    gps = _of(recs, GnssFix)
    w_gps = [w for w in written if w["name"] == "GPS_RAW_INT"]
    assert len(gps) == len(w_gps)
    for r, w in zip(gps, w_gps):
        assert r.lat_deg == pytest.approx(w["lat"], abs=1e-7) and r.lon_deg == pytest.approx(w["lon"], abs=1e-7)
        assert r.alt_m == pytest.approx(w["alt"], abs=1e-3)
        assert r.h_acc_m == pytest.approx(1.5) and r.v_acc_m == pytest.approx(2.5)  # h_acc/v_acc mm fields
        assert r.fix_type == 3 and r.n_sats == 12
        # 15 m/s on a 90 deg course: east.
        np.testing.assert_allclose(r.vel_ned_mps[:2], [0.0, 15.0], atol=1e-9)
        assert math.isnan(r.vel_ned_mps[2])
    baro = _of(recs, BaroSample)
    # ISA: 950 hPa is about 540 m.
    assert baro and all(530 < b.alt_m < 550 for b in baro) and baro[0].pressure_pa == pytest.approx(95000.0)
    att = _of(recs, AttitudeRef)
    np.testing.assert_allclose(att[0].rpy_rad, [0.01, -0.02, 1.5], atol=1e-6)
    truth = _of(recs, Truth)
    assert truth and truth[0].source == "SIMSTATE" and math.isnan(truth[0].alt_m)
    est = _of(recs, OnboardEstimate)
    assert est and est[0].vel_ned_mps[0] == pytest.approx(1.5)
    times = [r.t for r in recs]
    assert times == sorted(times)


def test_mission_item_from_ground_station_is_kept(tmp_path):
    path = tmp_path / "v.tlog"
    write_vehicle_tlog(path, duration_s=1.0)
    recs, _ = read_log(str(path))
    items = _of(recs, MissionItem)
    assert len(items) == 1 and items[0].lat_deg == pytest.approx(47.4) and items[0].command == 16


def test_vehicle_with_imu_is_chosen(tmp_path):
    path = tmp_path / "multi.tlog"
    write_vehicle_tlog(path, sysid=7, extra_vehicle=True, duration_s=2.0)
    recs, stats = read_log(str(path))
    assert stats.sysid == 7
    assert set(stats.systems) == {2, 7, 255}
    assert all(abs(g.lat_deg - 10.0) > 1 for g in _of(recs, GnssFix))  # vehicle 2's fixes are not mixed in
    recs2, stats2 = read_log(str(path), sysid=2)
    assert stats2.sysid == 2 and stats2.imu_source is None
    assert all(g.lat_deg == pytest.approx(10.0) for g in _of(recs2, GnssFix))


def test_mavlink1_and_2_frames_mixed(tmp_path):
    path = tmp_path / "mixed.tlog"
    written = write_vehicle_tlog(path, duration_s=1.0, mavlink1_every=3)
    recs, stats = read_log(str(path))
    assert len(_of(recs, ImuSample)) == sum(w["name"] == "HIGHRES_IMU" for w in written)
    assert stats.skipped_bytes == 0


def _imu_tlog(path, stamps_ms, arrival_step=0.005, dup_every=0):
    with TlogWriter(path) as w:
        for i, t_ms in enumerate(stamps_ms):
            msg = w.mav.scaled_imu_encode(t_ms % 2**32, i % 7, 0, -1000, 1, 2, 3, 0, 0, 0, 0)
            rec = w.write(msg, T0_UNIX + i * arrival_step)
            if dup_every and i % dup_every == 0:
                w.write_raw(rec)


def test_time_boot_ms_wrap_around(tmp_path):
    path = tmp_path / "wrap.tlog"
    start = 2**32 - 500  # 4294966.796 s of uptime: the counter wraps half a second in
    _imu_tlog(path, [start + 10 * i for i in range(100)])
    recs, stats = read_log(str(path))
    t = np.array([r.t for r in _of(recs, ImuSample)])
    assert len(t) == 100 and stats.clock.wraps == 1
    np.testing.assert_allclose(np.diff(t), 0.01, atol=1e-9)
    assert t[-1] == pytest.approx((start + 990) * 1e-3)


def test_duplicates_dropped_and_counted(tmp_path):
    path = tmp_path / "dup.tlog"
    _imu_tlog(path, [1000 + 10 * i for i in range(50)], dup_every=5)
    recs, stats = read_log(str(path))
    assert len(_of(recs, ImuSample)) == 50 and stats.clock.duplicates == 10  # every 5th written twice


def test_out_of_order_sorted_and_late_dropped(tmp_path):
    path = tmp_path / "ooo.tlog"
    stamps = [1000 + 10 * i for i in range(100)]
    stamps[40], stamps[41] = stamps[41], stamps[40]  # 10 ms swap: within the window
    stamps.insert(80, 1000)  # one message 0.8 s late: older than what was emitted
    _imu_tlog(path, stamps)
    recs, stats = read_log(str(path), reorder_window_s=0.2)
    t = [r.t for r in _of(recs, ImuSample)]
    assert t == sorted(t) and len(t) == 100
    assert stats.clock.out_of_order_dropped == 1


def test_reboot_continues_on_one_clock(tmp_path):
    path = tmp_path / "reboot.tlog"
    stamps = [100_000 + 10 * i for i in range(50)] + [500 + 10 * i for i in range(50)]
    _imu_tlog(path, stamps)
    recs, stats = read_log(str(path))
    t = [r.t for r in _of(recs, ImuSample)]
    assert stats.clock.jumps_back == 1
    assert t == sorted(t) and len(t) == 99  # the first stamp after the reset is held, then confirmed
    events = _of(recs, StreamEvent)
    assert [e.kind for e in events] == ["clock_jump_back"]


def test_damaged_region_skipped_and_counted(tmp_path):
    good = tmp_path / "good.tlog"
    write_vehicle_tlog(good, duration_s=2.0)
    data = bytearray(good.read_bytes())
    garbage = bytes(range(256)) * 4
    mid = len(data) // 2
    # Insert garbage at a record boundary-agnostic spot, and flip a payload byte further on.
    damaged = data[:mid] + garbage + data[mid:]
    damaged[mid + len(garbage) + 5000] ^= 0xFF
    bad = tmp_path / "bad.tlog"
    bad.write_bytes(bytes(damaged))
    recs_good, _ = read_log(str(good))
    recs_bad, stats = read_log(str(bad))
    assert stats.skipped_bytes >= len(garbage)
    assert stats.bad_regions >= 2
    n_good, n_bad = len(_of(recs_good, ImuSample)), len(_of(recs_bad, ImuSample))
    assert n_good - 4 <= n_bad <= n_good  # at most the few messages the damage touched are lost


def test_cut_in_the_middle_of_a_message(tmp_path):
    good = tmp_path / "good.tlog"
    write_vehicle_tlog(good, duration_s=1.0)
    data = good.read_bytes()
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(data[:-7])
    recs, stats = read_log(str(cut))
    assert stats.truncated_tail_bytes > 0
    assert any("ends inside a message" in w for w in stats.warnings)
    assert len(_of(recs, ImuSample)) >= 190


def test_gnss_integrity_flags_reach_the_fix(tmp_path):
    path = tmp_path / "flags.tlog"
    with TlogWriter(path) as w:
        m = w.mav
        w.write(m.scaled_imu_encode(1000, 0, 0, -1000, 0, 0, 0, 0, 0, 0, 0), T0_UNIX)
        w.write(m.gnss_integrity_encode(0, 0, 0, 3, 3, 0, 0, 0, 0, 0, 0, 0), T0_UNIX + 0.01)
        w.write(m.gps_raw_int_encode(1_010_000, 3, 1, 2, 3, 100, 100, 0, 0, 9), T0_UNIX + 0.02)
        for i in range(3):
            w.write(m.scaled_imu_encode(1100 + i, 0, 0, -1000, 0, 0, 0, 0, 0, 0, 0), T0_UNIX + 0.1)
    recs, _ = read_log(str(path))
    fix = _of(recs, GnssFix)[0]
    assert fix.jamming_state == 3 and fix.spoofing_state == 3
    assert fix.h_acc_m == pytest.approx(1.0)  # from eph (HDOP x100) when h_acc is absent


@pytest.mark.parametrize("text", [False, True])
def test_dataflash_binary_and_text(tmp_path, text):
    path = tmp_path / ("d.log" if text else "d.bin")
    rows = write_dataflash(path, text=text)
    recs, stats = read_log(str(path))
    assert stats.format == ("dataflash-text" if text else "dataflash")
    imu = _of(recs, ImuSample)
    assert stats.imu_source == "IMU" and len(imu) == sum(1 for n, v in rows if n == "IMU" and v[1] == 0)
    np.testing.assert_allclose(imu[0].accel_mps2, [0.1, -0.2, -9.8], atol=1e-6)
    np.testing.assert_allclose(imu[0].gyro_radps, [0.01, 0.02, -0.03], atol=1e-7)
    assert imu[0].t == pytest.approx(5.0)
    assert np.diff([r.t for r in imu]) == pytest.approx(0.01)
    gps = _of(recs, GnssFix)
    assert gps[0].lat_deg == pytest.approx(-35.3632621, abs=1e-7) and gps[0].n_sats == 14
    np.testing.assert_allclose(gps[0].vel_ned_mps, [0.0, 10.0, -0.5], atol=1e-5)
    assert gps[0].h_acc_m == pytest.approx(0.8)
    att = _of(recs, AttitudeRef)[0]
    np.testing.assert_allclose(np.degrees(att.rpy_rad), [10.0, -5.0, 270.0], atol=1e-6)
    assert _of(recs, BaroSample)[0].alt_m == pytest.approx(1.5)


def test_dataflash_damage_resyncs(tmp_path):
    path = tmp_path / "d.bin"
    write_dataflash(path)
    data = bytearray(path.read_bytes())
    data[len(data) // 2:len(data) // 2 + 37] = b"\xa3\x95" + bytes(35)
    bad = tmp_path / "bad.bin"
    bad.write_bytes(bytes(data))
    recs, stats = read_log(str(bad))
    good, _ = read_log(str(path))
    assert stats.skipped_bytes > 0
    assert len(_of(good, ImuSample)) - 3 <= len(_of(recs, ImuSample)) <= len(_of(good, ImuSample))


@pytest.mark.parametrize("content, problem", [
    (None, "no such file"),
    (b"", "empty file"),
    (bytes(np.random.default_rng(1).integers(0, 256, 5000, dtype=np.uint8)), "not a MAVLink"),
    (b"ULog\x01\x12\x35" + bytes(100), "ULog"),
])
def test_unusable_inputs_raise_log_error(tmp_path, content, problem):
    path = tmp_path / "x.tlog"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(LogError) as e:
        LogReader(str(path))
    assert problem in str(e.value) and str(path) in str(e.value)


def test_gps_input_camera_and_gimbal(tmp_path):
    from navfuse.types import CameraEvent, GimbalAttitude

    mavlink = __import__("pymavlink.dialects.v20.all", fromlist=["all"])
    path = tmp_path / "cam.tlog"
    with TlogWriter(path) as w:
        m = w.mav
        gimbal = w.sender(1, 154)
        flags = mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME
        for i in range(10):
            t_ms = 2000 + 100 * i
            a = T0_UNIX + 0.1 * i
            w.write(m.scaled_imu2_encode(t_ms, 0, 0, -1000, 0, 0, 0, 0, 0, 0, 0), a)
            if i == 0:
                w.write(m.system_time_encode(int((T0_UNIX + 10) * 1e6), 2050), a + 0.01)
            if i == 1:
                w.write(m.gps_input_encode(2_100_000, 0, 0, 0, 0, 3, int(-35e7), int(149e7), 600.0, 0.9, 1.2,
                                           1.0, 2.0, -0.5, 0.3, 1.1, 1.7, 15), a + 0.01)
            if i == 3:
                # Stamped in Unix time: mapped to boot time through SYSTEM_TIME.
                w.write(m.camera_feedback_encode(int((T0_UNIX + 10 + 0.3) * 1e6), 1, 0, 4, int(-35e7),
                                                 int(149e7), 610.0, 60.0, 1.0, -2.0, 90.0, 8.0, 0), a + 0.01)
            if i == 4:
                w.write(gimbal.gimbal_device_attitude_status_encode(
                    0, 0, 999999, flags, [0.9238795, 0, 0.3826834, 0], 0, 0, 0, 0), a + 0.01, sender=gimbal)
    recs, stats = read_log(str(path), gnss_source="GPS_INPUT")
    assert stats.imu_source == "SCALED_IMU2"
    fix = _of(recs, GnssFix)[0]
    assert fix.source == "GPS_INPUT" and fix.h_acc_m == pytest.approx(1.1) and fix.n_sats == 15
    np.testing.assert_allclose(fix.vel_ned_mps, [1.0, 2.0, -0.5])
    cam = _of(recs, CameraEvent)[0]
    assert cam.seq == 4 and cam.t == pytest.approx(2.35, abs=1e-3)
    g = _of(recs, GimbalAttitude)[0]
    assert g.frame == "vehicle_yaw" and g.t == pytest.approx(2.4)  # the gimbal's own clock is not used
    np.testing.assert_allclose(g.q_wxyz, [0.9238795, 0, 0.3826834, 0], atol=1e-6)


@pytest.mark.parametrize("bad", ["inf", "-inf", "nan", "1e999", "-1e38", "1e30"])
def test_a_text_dataflash_value_that_no_sensor_gives_is_left_out(tmp_path, bad):
    """Every 7th line of a text DataFlash log has one numeric value replaced by ``bad`` (in an integer column
    too: int("inf") overflows): the reader neither raises nor lets one such value out; each left out is
    counted per field and reported in one warning."""
    from collections import Counter

    from navfuse.io.logs.validate import screen

    good = tmp_path / "good.log"
    write_dataflash(good, text=True)
    lines = good.read_text().splitlines()
    for i in range(len(lines)):
        if not lines[i].startswith("FMT") and i % 7 == 0:
            parts = lines[i].split(", ")
            parts[2 + i % (len(parts) - 2)] = bad
            lines[i] = ", ".join(parts)
    path = tmp_path / "bad.log"
    path.write_text("\n".join(lines) + "\n")
    recs, stats = read_log(str(path))
    assert len(_of(recs, ImuSample)) > 200 and _of(recs, GnssFix)
    for r in recs:
        assert screen(r, Counter()) is r  # nothing leaves that the screen would change
    if bad not in ("1e30",):  # 1e30 in an integer column is a number: only out of range where it lands in one
        assert stats.invalid or stats.decode_errors
    if stats.invalid:
        assert sum("left out at the source" in w for w in stats.warnings) == 1


def test_the_screen_keeps_good_records_and_clears_bad_optional_values():
    """Known answers: a good record passes as itself; a NaN accuracy is cleared, the fix kept; a latitude of 400
    drops it; a barometer of 1e-45 Pa at 44 km has nothing left."""
    from collections import Counter

    from navfuse.io.logs.validate import screen

    c = Counter()
    fix = GnssFix(1.0, 47.0, 8.0, 400.0, np.array([1.0, 0.0, np.nan]), 1.2, 2.0, 3, 12, "t", 0.3)
    assert screen(fix, c) is fix and not c  # a NaN vertical velocity is "not given" (speed and course)
    out = screen(GnssFix(1.0, 47.0, 8.0, 400.0, None, math.nan, 2.0, 3, 12, "t"), c)
    assert out is not None and out.h_acc_m is None and c["GnssFix.h_acc_m"] == 1
    assert screen(GnssFix(1.0, 400.0, 8.0, 400.0, None, 1.0, 2.0, 3, 12, "t"), c) is None and c["GnssFix.lat_deg"] == 1
    assert screen(BaroSample(1.0, 44_330.0, 1e-45, "b"), c) is None
    assert c["BaroSample.alt_m"] == 1 and c["BaroSample.pressure_pa"] == 1
    imu = ImuSample(1.0, np.array([0.0, 0.0, -9.8]), np.array([0.0, 0.0, 0.1]))
    assert screen(imu, c) is imu
    assert screen(ImuSample(1.0, np.array([0.0, 1e30, -9.8]), np.zeros(3)), c) is None
