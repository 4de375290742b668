"""`navfuse bench render`: the rendering front end over the Swellendam mountains.

Protocol (seeded): camera positions over the mountainous north of the map
(reference relief at least ``min_relief_m`` within 1.5 km), 500-1500 m above
the truth terrain, looking roughly along the map strip (heading within 35 deg
of north or south, so the view stays on the map), 20-60 deg off nadir, no
roll. Poses where the map covers less than 60 % of the view are drawn again.
Each frame is rendered from the **truth** terrain (5 m grid with fractal
relief) with the simulator's sensor look; the front end uses the **reference**
90 m DEM. The prior is the truth moved by 10-50 m in a random direction and
rotated by 1-3 deg about a random axis (both uniform).

A trial succeeds when a fix is given within 10 m and 0.5 deg of the truth; a
fix outside those is counted as wrong. The headline figures are over the
trials with prior errors <= 30 m and <= 2 deg (the issue's condition); all
trials are reported too. Baseline in the same run: a plain Open3D pinhole cast
(``RaycastingScene.create_rays_pinhole`` + ``cast_rays``) of the same scene at
the frame's full resolution.
"""
from __future__ import annotations

import math
import time
from typing import Optional

import numpy as np

from navfuse.geo import R_ENU_NED, R_SENSOR_CV, euler_zyx_to_R
from navfuse.io.camera_csv import Intrinsics
from navfuse.register.render3d2d import RenderFixConfig, RenderFrontEnd, scaled_intrinsics
from navfuse.sim.camera import CameraModel, SensorLook, SensorLookState
from navfuse.terrain.world import load_world
from navfuse.types import CameraFrame


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    import cv2

    return cv2.Rodrigues(axis / np.linalg.norm(axis) * angle)[0]


def rotation_error_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return math.degrees(math.acos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1)))


def sample_pose(world, cam, rng: np.random.Generator, min_relief_m: float = 300.0):
    """``(p_enu, R_enu_cam, agl_m, off_nadir_deg, valid_fraction)`` of one bench pose."""
    e0, n0, e1, n1 = world.map_bounds_enu()
    for _ in range(500):
        e, n = rng.uniform(e0 + 300, e1 - 300), rng.uniform(1000.0, n1 - 500)
        ge, gn = np.meshgrid(np.linspace(e - 1500, e + 1500, 7), np.linspace(n - 1500, n + 1500, 7))
        if np.ptp(world.height_reference(ge, gn)) < min_relief_m:
            continue
        agl = rng.uniform(500.0, 1500.0)
        p = np.array([e, n, float(world.height_truth(e, n)) + agl])
        heading = rng.uniform(-35.0, 35.0) + (180.0 if rng.random() < 0.5 else 0.0)
        off_nadir = rng.uniform(20.0, 60.0)
        R_ned_gimbal = euler_zyx_to_R(0.0, math.radians(off_nadir - 90.0), math.radians(heading))
        R = R_ENU_NED @ R_ned_gimbal @ R_SENSOR_CV
        rr = world.renderer.render(R, p, _quarter(cam.K), cam.width // 4, cam.height // 4)
        if rr.valid.mean() >= 0.6:
            return p, R, agl, off_nadir, float(rr.valid.mean())
    raise RuntimeError("no bench pose found over the map's mountains")


def _quarter(K: np.ndarray) -> np.ndarray:

    return scaled_intrinsics(K, 0.25)


def plain_cast_ms(scene, K: np.ndarray, R_enu_cam: np.ndarray, p_enu: np.ndarray, width: int, height: int) -> float:
    """One plain Open3D pinhole cast (rays made by Open3D, then cast), milliseconds."""
    import open3d as o3d

    extrinsic = np.eye(4)
    extrinsic[:3, :3] = R_enu_cam.T
    extrinsic[:3, 3] = -R_enu_cam.T @ p_enu
    t0 = time.perf_counter()
    rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(o3d.core.Tensor(K), o3d.core.Tensor(extrinsic),
                                                               width, height)
    scene.cast_rays(rays)["t_hit"].numpy()
    return (time.perf_counter() - t0) * 1e3


def run(trials: int = 60, seed: int = 0, world=None, progress: Optional[bool] = None) -> dict:

    world = world or load_world()
    cam = CameraModel()
    look = SensorLookState(SensorLook(), seed)
    # The prior attitude here is 1-3 deg off (not a gimbal report's 0.5 deg): say so to the front end.
    front = RenderFrontEnd(world, RenderFixConfig(attitude_sigma_deg=2.0))
    rng = np.random.default_rng(seed)
    rows = []
    it = range(trials)
    if progress is None:
        import sys

        progress = sys.stderr.isatty()
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="bench render", unit="trial", leave=False)
    for i in it:
        p, R, agl, off_nadir, vf = sample_pose(world, cam, rng)
        r = world.renderer.render(R, p, cam.K, cam.width, cam.height)
        img = look.apply(r, float(i))

        R_ned_gimbal = R_ENU_NED.T @ R @ R_SENSOR_CV.T
        frame = CameraFrame(float(i), img, None, R_ned_gimbal, Intrinsics(cam.K, cam.width, cam.height))
        d = rng.normal(size=3)
        dp = d / np.linalg.norm(d) * rng.uniform(10.0, 50.0)
        ang = rng.uniform(1.0, 3.0)
        R_prior = _rotation(rng.normal(size=3), math.radians(ang)) @ R
        t0 = time.perf_counter()
        res = front.register(frame, p + dp, None, gate=False, R_enu_cam_prior=R_prior)
        fix_ms = (time.perf_counter() - t0) * 1e3
        row = {"agl_m": agl, "off_nadir_deg": off_nadir, "prior_m": float(np.linalg.norm(dp)), "prior_deg": ang,
               "fix_ms": fix_ms, "reason": res.reason, "stage_ms": res.quality.get("ms", {}),
               "plain_cast_ms": plain_cast_ms(front.renderer.scene, cam.K, R, p, cam.width, cam.height)}
        if res.fix is not None:
            row["position_error_m"] = float(np.linalg.norm(res.fix.T_enu_body - p))
            row["rotation_error_deg"] = rotation_error_deg(res.camera_fix.T_enu_body.rotation().matrix(), R)
            row["sigma_h_m"] = res.quality.get("sigma_h_m")
        row["reprojection_rms_px"] = res.quality.get("reprojection_rms_px")
        rows.append(row)
    return summarise(rows)


def summarise(rows: list) -> dict:
    def ok(r):
        return "position_error_m" in r and r["position_error_m"] <= 10.0 and r["rotation_error_deg"] <= 0.5

    def med(xs):
        return round(float(np.median(xs)), 3) if len(xs) else None

    head = [r for r in rows if r["prior_m"] <= 30.0 and r["prior_deg"] <= 2.0]
    fixed_head = [r for r in head if "position_error_m" in r]
    stage = {}
    for r in rows:
        for k, v in r["stage_ms"].items():
            stage.setdefault(k, []).append(v)
        if "render" in r["stage_ms"] and r["stage_ms"].get("renders"):
            stage.setdefault("render_each", []).append(r["stage_ms"]["render"] / r["stage_ms"]["renders"])
    reasons: dict = {}
    for r in rows:
        if "position_error_m" not in r:
            reasons[r["reason"]] = reasons.get(r["reason"], 0) + 1
    out = {
        "trials": len(rows), "trials_within_30m_2deg": len(head),
        "success_rate": round(sum(ok(r) for r in head) / max(len(head), 1), 3),
        "success_rate_all": round(sum(ok(r) for r in rows) / max(len(rows), 1), 3),
        "wrong_fixes": sum(("position_error_m" in r) and not ok(r) for r in rows),
        "position_error_median_m": med([r["position_error_m"] for r in fixed_head]),
        "position_error_p90_m": round(float(np.percentile([r["position_error_m"] for r in fixed_head], 90)), 3)
        if fixed_head else None,
        "rotation_error_median_deg": med([r["rotation_error_deg"] for r in fixed_head]),
        "fix_ms_median": med([r["fix_ms"] for r in rows]),
        "render_ms_median": med(stage.get("render_each", [])),  # one prediction render
        "plain_cast_ms_median": med([r["plain_cast_ms"] for r in rows]),
        "stage_ms_median": {k: med(v) for k, v in stage.items()},
        "no_fix_reasons": reasons,
        "rows": rows,
    }
    if out["render_ms_median"] and out["plain_cast_ms_median"]:
        out["render_over_plain_cast"] = round(out["render_ms_median"] / out["plain_cast_ms_median"], 3)
    return out
