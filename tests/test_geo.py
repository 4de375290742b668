"""Geodesy and rotation conventions: round trips, exact points, independent oracles."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from navfuse import geo

lat_s = st.floats(-90.0, 90.0)
lon_s = st.floats(-180.0, 180.0)
alt_s = st.floats(-11000.0, 100000.0)
angle_s = st.floats(-math.pi, math.pi)


@settings(max_examples=400, deadline=None)
@given(lat_s, lon_s, alt_s)
def test_lla_ecef_round_trip_anywhere(lat, lon, alt):
    p = geo.lla_to_ecef(lat, lon, alt)
    lat2, lon2, alt2 = geo.ecef_to_lla(p)
    assert abs(alt2 - alt) < 1e-6
    # Compare positions, not angles: longitude is undefined at the poles.
    assert np.linalg.norm(geo.lla_to_ecef(lat2, lon2, alt2) - p) < 1e-6
    # Latitude error as an arc length on the ellipsoid.
    assert abs(lat2 - lat) * math.pi / 180 * geo.WGS84_A_M < 1e-6


@settings(max_examples=200, deadline=None)
@given(st.floats(-1e7, 1e7), st.floats(-1e7, 1e7), st.floats(-1e7, 1e7))
def test_ecef_lla_round_trip_from_ecef(x, y, z):
    p = np.array([x, y, z])
    if np.linalg.norm(p) < 1e6:  # deep inside the Earth, geodetic height is meaningless
        return
    back = geo.lla_to_ecef(*geo.ecef_to_lla(p))
    assert np.linalg.norm(back - p) < 1e-6


def test_exact_points():
    a, b = geo.WGS84_A_M, geo.WGS84_B_M
    np.testing.assert_allclose(geo.lla_to_ecef(0, 0, 0), [a, 0, 0], atol=1e-9)
    np.testing.assert_allclose(geo.lla_to_ecef(0, 90, 0), [0, a, 0], atol=1e-9)
    np.testing.assert_allclose(geo.lla_to_ecef(90, 0, 100), [0, 0, b + 100], atol=1e-9)
    np.testing.assert_allclose(geo.lla_to_ecef(-90, 37, 0), [0, 0, -b], atol=1e-9)
    np.testing.assert_allclose(geo.lla_to_ecef(0, 180, 10), [-(a + 10), 0, 0], atol=1e-8)
    lat, lon, h = geo.ecef_to_lla([0.0, 0.0, b + 5.0])
    assert lat == pytest.approx(90.0) and h == pytest.approx(5.0, abs=1e-9)
    # b = a (1 - f): the defining relation of the ellipsoid.
    assert b == pytest.approx(6356752.314245, abs=1e-6)


@settings(max_examples=200, deadline=None)
@given(lat_s, lon_s, alt_s)
def test_ecef_against_pyproj(lat, lon, alt):
    pyproj = pytest.importorskip("pyproj", reason="pyproj (dev extra) is the oracle")
    tr = pyproj.Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)
    x, y, z = tr.transform(lon, lat, alt)
    np.testing.assert_allclose(geo.lla_to_ecef(lat, lon, alt), [x, y, z], atol=1e-6)


@settings(max_examples=200, deadline=None)
@given(st.floats(-89.0, 89.0), lon_s, st.floats(-500, 3000),
       st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-500, 5000))
def test_enu_against_pymap3d(lat0, lon0, h0, dlat, dlon, h):
    pm = pytest.importorskip("pymap3d", reason="pymap3d (dev extra) is the oracle")
    lat, lon = lat0 + dlat, ((lon0 + dlon + 180) % 360) - 180
    frame = geo.LocalFrame(lat0, lon0, h0)
    e, n, u = pm.geodetic2enu(lat, lon, h, lat0, lon0, h0)
    np.testing.assert_allclose(frame.lla_to_enu(lat, lon, h), [e, n, u], atol=1e-6)
    nn, ee, dd = pm.geodetic2ned(lat, lon, h, lat0, lon0, h0)
    np.testing.assert_allclose(frame.lla_to_ned(lat, lon, h), [nn, ee, dd], atol=1e-6)
    lat2, lon2, h2 = frame.enu_to_lla([e, n, u])
    assert np.linalg.norm(geo.lla_to_ecef(lat2, lon2, h2) - geo.lla_to_ecef(lat, lon, h)) < 1e-6


def test_enu_axes_point_where_named():
    frame = geo.LocalFrame(45.0, 7.0, 200.0)
    # 0.001 deg north of the origin is ~111 m along +N, nothing east, a little down (curvature).
    e, n, u = frame.lla_to_enu(45.001, 7.0, 200.0)
    assert abs(e) < 1e-9 and 110.0 < n < 112.0 and -0.01 < u < 0
    e, n, u = frame.lla_to_enu(45.0, 7.001, 200.0)
    assert 78.0 < e < 79.5 and abs(n) < 0.01
    np.testing.assert_allclose(frame.lla_to_enu(45.0, 7.0, 210.0), [0, 0, 10.0], atol=1e-9)
    np.testing.assert_allclose(geo.enu_to_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])


def test_antimeridian_frame():
    frame = geo.LocalFrame(-16.0, 179.999, 0.0)
    p = frame.lla_to_enu(-16.0, -179.999, 0.0)
    assert 213.0 < p[0] < 215.0  # 0.002 deg east across the antimeridian: ~214 m
    lat, lon, _ = frame.enu_to_lla(p)
    assert lat == pytest.approx(-16.0, abs=1e-10) and lon == pytest.approx(-179.999, abs=1e-10)


@settings(max_examples=300, deadline=None)
@given(angle_s, st.floats(-1.55, 1.55), angle_s)
def test_euler_round_trip(roll, pitch, yaw):
    R = geo.euler_zyx_to_R(roll, pitch, yaw)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    r2, p2, y2 = geo.R_to_euler_zyx(R)
    np.testing.assert_allclose(geo.euler_zyx_to_R(r2, p2, y2), R, atol=1e-9)
    assert abs(geo.wrap_pi(r2 - roll)) < 1e-7 and abs(p2 - pitch) < 1e-7 and abs(geo.wrap_pi(y2 - yaw)) < 1e-7


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=4, max_size=4))
def test_quaternion_round_trip(q):
    q = np.array(q)
    if np.linalg.norm(q) < 1e-3:
        return
    q = q / np.linalg.norm(q)
    R = geo.quat_to_R(q)
    q2 = geo.R_to_quat(R)
    assert q2[0] >= 0
    # q and -q are the same rotation; with w = 0 either sign is canonical.
    assert min(np.abs(q2 - q).max(), np.abs(q2 + q).max()) < 1e-9


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=8, max_size=8))
def test_quaternion_product_is_matrix_product(v):
    q1, q2 = np.array(v[:4]), np.array(v[4:])
    if np.linalg.norm(q1) < 1e-3 or np.linalg.norm(q2) < 1e-3:
        return
    q1, q2 = q1 / np.linalg.norm(q1), q2 / np.linalg.norm(q2)
    np.testing.assert_allclose(geo.quat_to_R(geo.quat_multiply(q1, q2)), geo.quat_to_R(q1) @ geo.quat_to_R(q2),
                               atol=1e-12)


def test_attitude_conventions_by_hand():
    fwd, right, down = np.eye(3)
    # Yaw 90 deg (heading east): the nose points east.
    np.testing.assert_allclose(geo.R_enu_frd_from_euler(0, 0, math.pi / 2) @ fwd, [1, 0, 0], atol=1e-12)
    # Level, heading north: forward is north, right is east, down is -up.
    R = geo.R_enu_frd_from_euler(0, 0, 0)
    np.testing.assert_allclose(R @ fwd, [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(R @ right, [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(R @ down, [0, 0, -1], atol=1e-12)
    # Pitch up 30 deg: the nose rises.
    nose = geo.R_enu_frd_from_euler(0, math.radians(30), 0) @ fwd
    np.testing.assert_allclose(nose, [0, math.cos(math.radians(30)), math.sin(math.radians(30))], atol=1e-12)
    # Roll right 90 deg: the right wing points down.
    np.testing.assert_allclose(geo.R_enu_frd_from_euler(math.pi / 2, 0, 0) @ right, [0, 0, -1], atol=1e-12)
    # MAVLink ATTITUDE quaternion for yaw 90 deg: (cos 45, 0, 0, sin 45).
    q = geo.R_to_quat(geo.euler_zyx_to_R(0, 0, math.pi / 2))
    np.testing.assert_allclose(q, [math.sqrt(0.5), 0, 0, math.sqrt(0.5)], atol=1e-12)
    np.testing.assert_allclose(geo.R_FLU_FRD @ [1, 1, 1], [1, -1, -1])
    e = geo.euler_from_R_enu_frd(geo.R_enu_frd_from_euler(0.1, -0.2, 2.5))
    np.testing.assert_allclose(e, [0.1, -0.2, 2.5], atol=1e-12)


def test_gimbal_lock_keeps_rotation():
    R = geo.euler_zyx_to_R(0.3, math.pi / 2, 0.2)
    np.testing.assert_allclose(geo.euler_zyx_to_R(*geo.R_to_euler_zyx(R)), R, atol=1e-9)


def test_gtsam_round_trip():
    R = geo.euler_zyx_to_R(0.1, 0.2, -2.0)
    T = geo.to_pose3(R, [1.0, -2.0, 3.0])
    R2, p2 = geo.from_pose3(T)
    np.testing.assert_allclose(R2, R, atol=1e-12)
    np.testing.assert_allclose(p2, [1.0, -2.0, 3.0])
    np.testing.assert_allclose(T.transformFrom(np.array([1.0, 0, 0])), R @ [1, 0, 0] + [1, -2, 3], atol=1e-12)


def test_wrap_pi():
    np.testing.assert_allclose(geo.wrap_pi([3 * math.pi, -math.pi, 0.5]), [math.pi, math.pi, 0.5])
