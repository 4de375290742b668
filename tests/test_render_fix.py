"""The terrain renderer against analytic geometry, PnP on rendered correspondences, the rendering front end."""
from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import SHARED_DATA, need_shared

from navfuse.geo import R_ENU_NED, R_SENSOR_CV, euler_zyx_to_R
from navfuse.io.camera_csv import Intrinsics
from navfuse.register.render3d2d import RenderFixConfig, RenderFrontEnd, pnp_pose, scaled_intrinsics
from navfuse.terrain.render import TerrainRenderer, intrinsics_from_fov
from navfuse.types import CameraFrame

W, H = 160, 120
K = intrinsics_from_fov(W, H, 60.0)


def _cam(off_nadir_deg: float, heading_deg: float = 0.0) -> np.ndarray:
    """R_enu_cam of a camera ``off_nadir_deg`` from straight down, looking towards ``heading_deg``."""
    return R_ENU_NED @ euler_zyx_to_R(0.0, math.radians(off_nadir_deg - 90.0), math.radians(heading_deg)) @ R_SENSOR_CV


def _no_texture(ids, uvs):
    return np.zeros(len(ids), np.float32), np.zeros(len(ids), np.float32)


def test_depth_of_a_plane_is_exact():
    # The plane u = 10 m, camera at 510 m, 40 deg off nadir: z_cam = (h / cos) along each ray, analytically.
    v = np.array([[-1e5, -1e5, 10.0], [1e5, -1e5, 10.0], [1e5, 1e5, 10.0], [-1e5, 1e5, 10.0]], np.float32)
    tris = np.array([[0, 1, 2], [0, 2, 3]])
    r = TerrainRenderer(v, tris, _no_texture, None).render(_cam(40.0, 30.0), np.array([5.0, -3.0, 510.0]), K, W, H)
    R = _cam(40.0, 30.0)
    u, vv = np.meshgrid(np.arange(W), np.arange(H))
    d_cam = np.stack([(u - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1)
    d_up = (d_cam @ R.T)[..., 2]  # U component of each ray, z_cam = 1
    depth_true = (10.0 - 510.0) / d_up
    assert np.all(np.isfinite(r.depth_m))
    assert np.max(np.abs(r.depth_m - depth_true) / depth_true) < 1e-5  # float32 rays
    assert np.allclose(r.points_enu()[..., 2], 10.0, atol=0.02)


def test_depth_of_a_sphere_matches_the_quadratic():
    import open3d as o3d

    radius, res = 100.0, 400
    mesh = o3d.geometry.TriangleMesh.create_sphere(radius=radius, resolution=res)
    v = np.asarray(mesh.vertices, np.float32) + np.float32([0.0, 0.0, 0.0])
    tris = np.asarray(mesh.triangles)
    p = np.array([0.0, -400.0, 50.0])
    R = R_ENU_NED @ euler_zyx_to_R(0.0, math.radians(-7.0), 0.0) @ R_SENSOR_CV  # looking north at the sphere
    r = TerrainRenderer(v, tris, _no_texture, None).render(R, p, K, W, H)
    u, vv = np.meshgrid(np.arange(W), np.arange(H))
    d = np.stack([(u - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1) @ R.T
    # |p + s d|^2 = r^2: s^2 |d|^2 + 2 s p.d + |p|^2 - r^2 = 0, the nearer root; s is the depth (z_cam = 1).
    a, b, c = (d * d).sum(-1), 2 * (d @ p), p @ p - radius ** 2
    disc = b * b - 4 * a * c
    hit = disc > 0
    s = (-b - np.sqrt(np.where(hit, disc, 0))) / (2 * a)
    # Well inside the silhouette (not grazing), the facets are within R (1 - cos(pi / res)) of the sphere.
    inner = hit & (disc > 0.3 * disc.max())
    assert inner.sum() > 1000
    assert np.array_equal(np.isfinite(r.depth_m)[inner], np.ones(inner.sum(), bool))
    facet_m = radius * (1 - math.cos(math.pi / res))
    assert np.max(np.abs(r.depth_m[inner] - s[inner])) < 3 * facet_m + 1e-3
    assert not np.isfinite(r.depth_m[disc < -0.3 * disc.max()]).any()  # clear misses stay misses


@pytest.fixture(scope="module")
def world():
    from navfuse.terrain.world import load_world

    return load_world()


def _mountain_pose(world, rng):
    from navfuse.bench.render import sample_pose
    from navfuse.sim.camera import CameraModel

    return sample_pose(world, CameraModel(), rng)


def test_pnp_recovers_known_poses_from_rendered_correspondences(world):
    """Pixels and the rendered 3-D points under them: PnP from 30 m / 2 deg off returns within 0.1 m."""
    from navfuse.sim.camera import CameraModel

    cam = CameraModel()
    rng = np.random.default_rng(3)
    for _ in range(4):
        p, R, *_ = _mountain_pose(world, rng)
        r = world.reference_renderer.render(R, p, cam.K, cam.width, cam.height)
        gu, gv = np.meshgrid(np.arange(16, cam.width, 32), np.arange(16, cam.height, 32))
        X = r.points_enu()[gv.ravel(), gu.ravel()]
        uv = np.stack([gu.ravel(), gv.ravel()], 1).astype(float)
        ok = np.isfinite(X).all(axis=1)
        import cv2

        R0 = cv2.Rodrigues(rng.normal(size=3) / math.sqrt(3) * math.radians(2.0))[0] @ R
        p0 = p + rng.normal(size=3) / math.sqrt(3) * 30.0
        sol = pnp_pose(X[ok], uv[ok], cam.K, R0, p0, R0, math.radians(5.0), 0.05, 2.0)
        assert sol.inliers == ok.sum()
        assert np.linalg.norm(sol.p_enu - p) < 0.1
        assert math.degrees(math.acos(np.clip((np.trace(sol.R_enu_cam.T @ R) - 1) / 2, -1, 1))) < 0.01


def _frame(world, p, R, t=0.0, look=True):
    from navfuse.sim.camera import CameraModel, SensorLook, SensorLookState

    cam = CameraModel()
    r = world.renderer.render(R, p, cam.K, cam.width, cam.height)  # the truth terrain
    img = SensorLookState(SensorLook(enabled=look), 0).apply(r, t)
    return CameraFrame(t, img, None, R_ENU_NED.T @ R @ R_SENSOR_CV.T, Intrinsics(cam.K, cam.width, cam.height))


def test_oblique_fix_over_the_mountains_from_a_poor_prior(world):
    """Truth terrain in the frame, reference DEM in the front end; prior 25 m and 1.5 deg off."""
    import cv2

    rng = np.random.default_rng(11)
    fe = RenderFrontEnd(world, RenderFixConfig(attitude_sigma_deg=2.0))
    errs = []
    for i in range(3):
        p, R, *_ = _mountain_pose(world, rng)
        d = rng.normal(size=3)
        R0 = cv2.Rodrigues(rng.normal(size=3) / math.sqrt(3) * math.radians(1.5))[0] @ R
        res = fe.register(_frame(world, p, R, float(i)), p + d / np.linalg.norm(d) * 25.0, None, gate=False,
                          R_enu_cam_prior=R0)
        assert res.fix is not None, res.reason
        assert res.fix.covariance.shape == (3, 3) and res.camera_fix.covariance.shape == (6, 6)
        errs.append(np.linalg.norm(res.fix.T_enu_body - p))
        # The reported 1-sigma is honest to within a factor: the error is under 3 sigma_h (floors included).
        assert errs[-1] < 3 * res.quality["sigma_h_m"] * math.sqrt(3)
    assert np.median(errs) < 1.5  # bench (100 poses, 10-50 m, 1-3 deg): docs/BENCHMARKS.md


def test_no_orthophoto_no_fix(world):
    """Shaded relief is no substitute for the texture: without a map the front end says so."""
    from navfuse.terrain.world import World

    no_map = World("no map", world.frame, None, world.dem_reference.crop(20.50, -34.0, 20.53, -33.97))
    rng = np.random.default_rng(5)
    p, R, *_ = _mountain_pose(world, rng)
    res = RenderFrontEnd(no_map).register(_frame(world, p, R), p, None)
    assert res.fix is None and "orthophoto" in res.reason


def _dted_world():
    """The Sao Tome DTED tile (real voids), textured with seeded noise on its own grid."""
    import cv2
    from scipy import ndimage

    from navfuse.geo import LocalFrame
    from navfuse.terrain.dem import read_dem
    from navfuse.terrain.ortho import Orthophoto
    from navfuse.terrain.world import World

    full = read_dem(need_shared(SHARED_DATA / "dem" / "n00_e006_3arc_v2.dt1"))
    lab, n = ndimage.label(~full.valid)
    big = np.argmax(ndimage.sum(np.ones_like(lab), lab, index=np.arange(1, n + 1))) + 1
    r0, c0 = np.mean(np.nonzero(lab == big), axis=1)
    lat_c, lon_c = full.grid.latlon(np.array([c0]), np.array([r0]))
    lat_c, lon_c = float(lat_c[0]), float(lon_c[0])
    dem = full.crop(lon_c - 0.03, lat_c - 0.03, lon_c + 0.03, lat_c + 0.03)
    rng = np.random.default_rng(0)
    tex = cv2.GaussianBlur(rng.uniform(0, 255, dem.h_m.shape).astype(np.float32), (0, 0), 1.5)
    tex = cv2.normalize(tex, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    ortho = Orthophoto(dem.grid, np.repeat(tex[..., None], 3, axis=2), np.ones(dem.h_m.shape, bool), ("noise",))
    return World("sao_tome", LocalFrame(lat_c, lon_c, 0.0), ortho, dem), (lat_c, lon_c)


def test_dted_voids_are_never_terrain_and_never_give_fixes():
    w, (lat, lon) = _dted_world()  # centred on the tile's largest void
    dem = w.dem_reference
    e, n_, _ = w.frame.lla_to_enu(np.array([lat]), np.array([lon]), np.zeros(1))[0]
    p = np.array([e, n_, float(w.height_reference(e, n_)) + 300.0])
    R = _cam(0.0)
    r = w.reference_renderer.render(R, p, K, W, H)
    hit = np.isfinite(r.depth_m)
    pts = r.points_enu()[hit]
    lat_h, lon_h, _ = w.frame.enu_to_lla(pts)
    ch, rh = dem.grid.colrow(lat_h, lon_h)
    void_cell = ~dem.valid[np.clip(np.round(rh).astype(int), 0, dem.grid.height - 1),
                           np.clip(np.round(ch).astype(int), 0, dem.grid.width - 1)]
    assert void_cell.sum() > 100  # the view does look at the void
    assert not r.valid[hit][void_cell].any()  # a hit on a void is never valid terrain
    frame = CameraFrame(0.0, np.full((H, W, 3), 128, np.uint8), None, R_ENU_NED.T @ R @ R_SENSOR_CV.T,
                        Intrinsics(K, W, H))
    frame.image = r.rgb  # the map itself as the frame: a registration would succeed if it were tried
    res = RenderFrontEnd(w).register(frame, p, np.eye(3))
    assert res.fix is None and "void" in res.reason


def test_predicted_render_uses_the_scaled_camera():
    Ks = scaled_intrinsics(K, 0.5)
    # Pixel centre u maps to (u + 0.5) * s - 0.5: the principal point moves accordingly.
    assert Ks[0, 0] == pytest.approx(K[0, 0] / 2)
    assert Ks[0, 2] == pytest.approx((K[0, 2] + 0.5) * 0.5 - 0.5)
