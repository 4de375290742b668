"""The AR overlay: projection with near-plane clipping, occlusion against the truth, arrows, ellipses, route states."""
from __future__ import annotations

import math

import numpy as np
import pytest

from navfuse.ar.overlay import LineOfSight, View, clip_near, draw, ellipse_of, pixel_covariance, primitives
from navfuse.ar.scene import Beacon, RouteProgress, Scene
from navfuse.geo import R_ENU_NED, R_SENSOR_CV, euler_zyx_to_R
from navfuse.terrain.render import intrinsics_from_fov

W, H = 640, 480
K = intrinsics_from_fov(W, H, 60.0)


def R_cam(pitch_deg: float, heading_deg: float = 0.0, roll_deg: float = 0.0) -> np.ndarray:
    """R_enu_cam of a gimbal at (roll, pitch, heading), boresight = gimbal x."""
    return R_ENU_NED @ euler_zyx_to_R(math.radians(roll_deg), math.radians(pitch_deg), math.radians(heading_deg)) \
        @ R_SENSOR_CV


def _scene(points, legs=()):
    wps = np.array(legs, float).reshape(-1, 3)
    return Scene(wps, [Beacon(f"T{i}", f"t{i}", "x", i % 2 == 0, np.asarray(p, float)) for i, p in enumerate(points)])


def test_nadir_and_forward_pixels_by_hand():
    # Nadir, image top to the north: a ground point 10 m east of nadir, 100 m below, is f * 0.1 px right.
    v = View(K, W, H, R_cam(-90.0), np.array([0.0, 0.0, 100.0]))
    pr = primitives(v, _scene([[10.0, 0.0, 0.0]]), None, None, target_height_m=0.0)
    assert pr["targets"][0]["ground"] == pytest.approx([K[0, 2] + K[0, 0] * 0.1, K[1, 2]], abs=0.06)
    # Forward (north, level), a point 1000 m ahead and 100 m below: f * 0.1 px below the centre.
    v = View(K, W, H, R_cam(0.0), np.array([0.0, 0.0, 100.0]))
    pr = primitives(v, _scene([[0.0, 1000.0, 0.0]]), None, None, target_height_m=0.0)
    assert pr["targets"][0]["ground"] == pytest.approx([K[0, 2], K[1, 2] + K[0, 0] * 0.1], abs=0.06)
    # Gimbal rolled 90 deg right: the image's right axis now points down, so "below" is on the right.
    v = View(K, W, H, R_cam(0.0, 0.0, 90.0), np.array([0.0, 0.0, 100.0]))
    pr = primitives(v, _scene([[0.0, 1000.0, 0.0]]), None, None, target_height_m=0.0)
    assert pr["targets"][0]["ground"] == pytest.approx([K[0, 2] + K[0, 0] * 0.1, K[1, 2]], abs=0.06)
    # Banked camera (heading east, pitch -30): a point along the boresight lands on the principal point.
    v = View(K, W, H, R_cam(-30.0, 90.0), np.array([0.0, 0.0, 500.0]))
    pr = primitives(v, _scene([[500.0 / math.tan(math.radians(30.0)), 0.0, 0.0]]), None, None, target_height_m=0.0)
    assert pr["targets"][0]["ground"] == pytest.approx([K[0, 2], K[1, 2]], abs=0.06)


def test_banked_airframe_with_a_body_fixed_nadir_camera():
    """ST 0601 chain: airframe rolled 20 deg right, sensor at elevation -90 (straight down in the body).

    The body's down axis, and the camera with it, tilts 20 deg to the left of the vertical (towards
    the raised left wing), so the point straight below appears f tan(20 deg) right of the image centre.
    """
    from navfuse.ar.camera import R_ned_sensor_st0601

    R = R_ENU_NED @ R_ned_sensor_st0601(0.0, 0.0, 20.0, 0.0, -90.0, 0.0) @ R_SENSOR_CV
    v = View(K, W, H, R, np.array([0.0, 0.0, 300.0]))
    pr = primitives(v, _scene([[0.0, 0.0, 0.0]]), None, None, target_height_m=0.0)
    assert pr["targets"][0]["ground"] == pytest.approx([K[0, 2] + K[0, 0] * math.tan(math.radians(20.0)), K[1, 2]],
                                                       abs=0.06)


def test_a_point_behind_the_camera_is_never_drawn():
    v = View(K, W, H, R_cam(0.0), np.array([0.0, 0.0, 100.0]))
    # A leg from 500 m behind to 500 m ahead, 20 m to the right: only the part ahead is drawn, inside the image.
    scene = _scene([[0.0, -800.0, 0.0]], legs=[[20.0, -500.0, 100.0], [20.0, 500.0, 100.0]])
    pr = primitives(v, scene, None, None)
    assert not pr["targets"] and pr["arrows"][0]["behind"]  # the target behind: an arrow, not a beacon
    segs = [s for leg in pr["legs"] for s in leg["segments"]]
    assert segs
    for s in segs:
        for p in (s["a"], s["b"]):
            assert 0 <= p[0] <= W - 1 and 0 <= p[1] <= H - 1
            assert p[0] >= K[0, 2]  # the leg is to the right: a mirrored part would come back on the left
    a, b = np.array([0.0, 0.0, -50.0]), np.array([0.0, 0.0, 50.0])
    c = clip_near(a, b, 1.0)
    assert c[0][2] == pytest.approx(1.0) and c[1][2] == 50.0
    assert clip_near(a, np.array([1.0, 1.0, -2.0]), 1.0) is None


def test_arrow_points_towards_an_off_screen_target():
    v = View(K, W, H, R_cam(-20.0), np.array([0.0, 0.0, 300.0]))
    rng = np.random.default_rng(1)
    for _ in range(40):
        g = np.array([*rng.uniform(-3000, 3000, 2), 0.0])
        pc = v.to_cam(g[None])[0]
        pr = primitives(v, _scene([g]), None, None, target_height_m=0.0)
        if pr["targets"]:
            continue
        a = pr["arrows"][0]
        true = math.degrees(math.atan2(pc[1], pc[0]))
        assert abs((a["angle_deg"] - true + 180) % 360 - 180) < 5.0
        tip = np.array(a["tip"])
        d = tip - K[:2, 2]
        assert abs((math.degrees(math.atan2(d[1], d[0])) - true + 180) % 360 - 180) < 0.5  # the tip lies that way
        assert min(tip[0], W - 1 - tip[0], tip[1], H - 1 - tip[1]) == pytest.approx(28.0, abs=0.2)  # at the border


def test_uncertainty_ellipse_of_a_nadir_view():
    # sigma 4 m horizontal, 100 m above ground: a ground point moves f * 4 / 100 px (1 sigma) in each direction.
    v = View(K, W, H, R_cam(-90.0), np.array([0.0, 0.0, 100.0]), np.diag([16.0, 16.0, 1.0]))
    S = pixel_covariance(v, v.to_cam(np.array([[0.0, 0.0, 0.0]]))[0])
    a, b, _ = ellipse_of(S)
    assert a == pytest.approx(math.sqrt(-2 * math.log(0.05)) * K[0, 0] * 0.04, rel=1e-6)  # chi-square(2) 95 %
    assert b == pytest.approx(a, rel=1e-6)


def test_route_states_follow_the_vehicle():
    scene = Scene(np.array([[0, 0, 100], [1000, 0, 100], [1000, 1000, 100], [0, 1000, 100.0]]))
    prog = RouteProgress(scene)
    assert prog.update(np.array([500.0, 5.0, 100.0])) == 0
    assert prog.leg_states() == ["current", "upcoming", "upcoming"]
    assert prog.waypoint_states() == ["visited", "current", "upcoming", "upcoming"]
    assert prog.update(np.array([990.0, 20.0, 100.0])) == 1  # within the acceptance radius of waypoint 1
    assert prog.leg_states() == ["visited", "current", "upcoming"]


@pytest.fixture(scope="module")
def world():
    from navfuse.terrain.world import load_world

    return load_world()


def test_occlusion_agrees_with_an_independent_line_of_sight(world):
    """Open3D rays on the reference mesh against the DEM marcher of terrain.los (bilinear heights, 5 m steps).

    Lines of sight within 2 m of the terrain somewhere are left out (the two
    surfaces, a 15 m mesh and the bilinear DEM, differ by decimetres there).
    The flags against the truth terrain, over a flight's target-frame pairs,
    are measured by ``bench ar``.
    """
    from navfuse.terrain.los import visible

    rng = np.random.default_rng(7)
    los = LineOfSight(world.reference_renderer.scene, tolerance_m=1.0)
    e0, n0, e1, n1 = world.map_bounds_enu()
    decided = agree = hidden = total = 0
    for _ in range(25):
        e, n = rng.uniform(e0 + 200, e1 - 200), rng.uniform(1000.0, n1 - 500)
        p = np.array([e, n, float(world.height_truth(e, n)) + 500.0])
        ge, gn = rng.uniform(e0, e1, 16), rng.uniform(max(n - 4000, n0), min(n + 4000, n1), 16)
        g = np.stack([ge, gn, world.height_reference(ge, gn) + 2.0], 1)
        flags = los.visible(p, g)
        for k in range(len(g)):
            total += 1
            a = visible(world.frame, world.dem_reference, p, g[k], step_m=5.0, clearance_m=2.0)
            b = visible(world.frame, world.dem_reference, p, g[k], step_m=5.0, clearance_m=-2.0)
            if a == b:  # not within 2 m of grazing anywhere
                decided += 1
                agree += int(flags[k] == a)
                hidden += int(not a)
    assert hidden > 0.1 * total  # the test has hidden cases: the mountains hide about a fifth of the points
    assert decided > 0.8 * total
    assert agree == decided


def test_draw_returns_a_new_image_with_the_overlay():
    v = View(K, W, H, R_cam(-45.0), np.array([0.0, 0.0, 500.0]), np.eye(3) * 4.0)
    scene = _scene([[0.0, 500.0, 0.0], [4000.0, 0.0, 0.0]], legs=[[0, 0, 400], [0, 2000, 400], [500, 2000, 400]])
    pr = primitives(v, scene, RouteProgress(scene), None, {"GNSS": "trusted"})
    img = np.zeros((H, W, 3), np.uint8)
    out = draw(img, pr)
    assert out is not img and img.max() == 0 and out.max() > 0
    assert pr["targets"][0]["id"] == "T0" and pr["arrows"][0]["id"] == "T1"


def test_overlay_command_names_what_is_missing(tmp_path, capsys):
    from navfuse.cli import main

    assert main(["overlay", str(tmp_path), "--out", str(tmp_path / "o.mp4")]) == 2
    assert "not a run directory" in capsys.readouterr().err
    (tmp_path / "config.json").write_text('{"log": "x.tlog", "frames_source": null}')
    assert main(["overlay", str(tmp_path), "--out", str(tmp_path / "o.mp4")]) == 2
    assert "has no frames" in capsys.readouterr().err
