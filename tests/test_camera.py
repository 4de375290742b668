"""Camera pointing from ST 0601 angles: hand-computed cases, ray-Earth intersection, the real Cheyenne stream."""
import math

import numpy as np
import pytest
from conftest import SHARED_DATA, need_shared

from navfuse.ar.camera import R_ned_sensor_st0601, ground_point, pixel_ray_sensor, ray_ellipsoid
from navfuse.geo import WGS84_A_M, WGS84_B_M, LocalFrame

X = np.array([1.0, 0.0, 0.0])


def test_boresight_by_hand():
    # Level, heading north, sensor straight ahead: the line of sight is north.
    np.testing.assert_allclose(R_ned_sensor_st0601(0, 0, 0, 0, 0, 0) @ X, [1, 0, 0], atol=1e-12)
    # Heading east and the sensor 90 deg right: looking south.
    np.testing.assert_allclose(R_ned_sensor_st0601(90, 0, 0, 90, 0, 0) @ X, [-1, 0, 0], atol=1e-12)
    # Sensor elevation -90 deg: nadir, whatever the heading.
    np.testing.assert_allclose(R_ned_sensor_st0601(37, 0, 0, 0, -90, 0) @ X, [0, 0, 1], atol=1e-12)
    # A 30 deg right bank with the sensor looking right, level in the airframe: 30 deg below the horizon, east.
    d = R_ned_sensor_st0601(0, 0, 30, 90, 0, 0) @ X
    np.testing.assert_allclose(d, [0, math.cos(math.radians(30)), math.sin(math.radians(30))], atol=1e-12)
    # Sensor roll turns the image about the boresight: the image's right (sensor y) goes down at +90.
    R = R_ned_sensor_st0601(0, 0, 0, 0, 0, 90)
    np.testing.assert_allclose(R @ X, [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(R @ np.array([0.0, 1.0, 0.0]), [0, 0, 1], atol=1e-12)


def test_pixel_rays_span_the_field_of_view():
    d = pixel_ray_sensor(1.0, 0.0, 60.0, 40.0)
    assert math.degrees(math.atan2(d[1], d[0])) == pytest.approx(30.0)
    d = pixel_ray_sensor(0.0, -1.0, 60.0, 40.0)
    assert math.degrees(math.atan2(-d[2], d[0])) == pytest.approx(20.0)  # the top edge is up (-z)


def test_ray_ellipsoid_hits_where_it_must():
    p = np.array([WGS84_A_M + 1000.0, 0.0, 0.0])
    np.testing.assert_allclose(ray_ellipsoid(p, np.array([-1.0, 0, 0])), [WGS84_A_M, 0, 0], atol=1e-6)
    np.testing.assert_allclose(ray_ellipsoid(p, np.array([-1.0, 0, 0]), 200.0), [WGS84_A_M + 200, 0, 0], atol=1e-6)
    assert ray_ellipsoid(p, np.array([1.0, 0, 0])) is None  # looking away from the Earth
    q = np.array([0.0, 0.0, WGS84_B_M + 500.0])
    np.testing.assert_allclose(ray_ellipsoid(q, np.array([0, 0, -1.0])), [0, 0, WGS84_B_M], atol=1e-6)


def test_nadir_ground_point_is_below():
    R = R_ned_sensor_st0601(0, 0, 0, 0, -90, 0)
    lat, lon, h = ground_point(45.0, 7.0, 1500.0, R, X, 300.0)
    assert lat == pytest.approx(45.0, abs=1e-9) and lon == pytest.approx(7.0, abs=1e-9) and h == pytest.approx(300, abs=1e-3)
    # 45 deg down-looking to the north from 1200 m above the ground: about 1200 m north (Earth's curvature: ~0.1 m).
    R = R_ned_sensor_st0601(0, 0, 0, 0, -45, 0)
    lat, lon, h = ground_point(45.0, 7.0, 1500.0, R, X, 300.0)
    e, n, u = LocalFrame(45.0, 7.0, 300.0).lla_to_enu(lat, lon, h)
    assert abs(e) < 1e-6 and n == pytest.approx(1200.0, abs=0.5)


def test_cheyenne_frame_centre_recomputed():
    from navfuse.bench.ar import run_ar_klv

    r = run_ar_klv(str(need_shared(SHARED_DATA / "klv" / "cheyenne_st0601.bin")))
    assert r["klv_packets"] == 407
    fc = r["frame_centre_error_m"]
    # At 3.1 km slant range; a flat-earth ray gives 5.0 m median / 14.5 m p90 (the figure).
    assert fc["n"] == 407 and fc["median"] <= 5.0 and fc["p90"] <= 14.5
    assert r["corner_error_m"]["n"] == 4 * 407


def test_range_and_height_fix_the_depression():
    """A line of sight 0.5 deg too steep: the range and the ground height put the point back where it is."""
    from navfuse.ar.camera import range_height_point
    from navfuse.geo import LocalFrame

    lat, lon, alt = 41.1, -104.8, 3000.0
    f = LocalFrame(lat, lon, alt)
    g_enu = np.array([1800.0, 2100.0, -1100.0])  # the ground point, in the sensor's ENU
    g_lat, g_lon, g_h = f.enu_to_lla(g_enu)
    rng_m = float(np.linalg.norm(g_enu))
    d = g_enu / rng_m
    d_ned = np.array([d[1], d[0], -d[2]])
    dep = math.asin(d_ned[2]) + math.radians(0.5)
    az = math.atan2(d_ned[1], d_ned[0])
    wrong = np.array([math.cos(dep) * math.cos(az), math.cos(dep) * math.sin(az), math.sin(dep)])
    la, lo, h = range_height_point(lat, lon, alt, wrong, rng_m, float(g_h))
    e = f.lla_to_enu(la, lo, h) - g_enu
    assert np.linalg.norm(e) < 0.01 and abs(h - g_h) < 1e-3
    assert range_height_point(lat, lon, alt, wrong, 500.0, float(g_h)) is None  # too short to reach the ground


def test_a_frames_csv_names_only_files_in_its_folder(tmp_path):
    """A row whose ``file`` leaves the frames folder ("../x", an absolute path) is left out with a warning naming
    its line; the others are read."""
    from navfuse.io.frames import read_frames_csv

    d = tmp_path / "frames"
    d.mkdir()
    head = "t,file,qw,qx,qy,qz,fx,fy,cx,cy,width,height"
    cam = "1.0,0.0,0.0,0.0,500,500,320,240,640,480"  # qw..qz, fx, fy, cx, cy, width, height
    rows = [f"1.0,img/0.png,{cam}", f"2.0,../outside.png,{cam}", f"3.0,/etc/passwd,{cam}",
            f"4.0,img/../img/1.png,{cam}"]
    (d / "frames.csv").write_text("\n".join([head] + rows) + "\n")
    frames, warnings = read_frames_csv(d)
    assert [f.t for f in frames] == [1.0, 4.0]
    assert len(warnings) == 2 and "frames.csv:3" in warnings[0] and "outside the frames folder" in warnings[1]
