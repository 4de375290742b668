"""The simulated half of `navfuse bench ar`: targets drawn with the estimated pose against the truth pose.

A flight over the bundled world with the gimbal on its programme (nadir,
oblique, target tracking), frames at 2 Hz, replayed three times: navfuse with
clean GNSS, navfuse under ``ramp:start=60,dur=120,rate=2``, and the GNSS alone
under the same ramp. For every frame and every target in view at the truth
pose, the pixel distance between the target's ground point projected with the
run's estimated position and with the truth (the gimbal's attitude for both:
an earth-frame gimbal report).

Also, over the same frames: occlusion flags computed at the estimated pose on
the reference mesh against a ray cast at the truth pose on the truth terrain
(and on the reference terrain); for off-screen targets, the arrow's direction
at the estimated pose against the true direction; and the overlay's time per
frame with 20 targets and 30 legs (occlusion included), seeded around the flight.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from navfuse.apps.replay import replay
from navfuse.ar.overlay import LineOfSight, View, draw, primitives
from navfuse.ar.run_overlay import route_for, track_world_enu
from navfuse.ar.scene import Beacon, RouteProgress, Scene, scene_from_files
from navfuse.fusion.config import NavigatorConfig
from navfuse.geo import R_enu_cam_of_gimbal
from navfuse.gnss.attacks import parse_spec
from navfuse.io.frames import read_frames_csv
from navfuse.io.route import read_targets
from navfuse.sim.simulate import SimConfig, simulate
from navfuse.terrain.world import load_world


def _truth(sim_dir: Path, world):
    tr = np.loadtxt(sim_dir / "truth.csv", delimiter=",", skiprows=1)
    return tr[:, 0], world.frame.lla_to_enu(tr[:, 1], tr[:, 2], tr[:, 3])


def _at(t_track: np.ndarray, p_track: np.ndarray, t: float) -> np.ndarray:
    k = int(np.searchsorted(t_track, t, side="right")) - 1
    return p_track[max(k, 0)]


def _stats(x) -> dict:
    x = np.asarray(x, float)
    if len(x) == 0:
        return {"n": 0}
    return {"n": int(len(x)), "median": round(float(np.median(x)), 3), "p95": round(float(np.percentile(x, 95)), 3),
            "max": round(float(x.max()), 3)}


def target_pixel_errors(frames, world, scene, t_est, p_est, t_true, p_true) -> list:
    """Pixel distance, per (frame, target in view at the truth pose), between estimated and true projections."""

    g = np.array([b.ground_enu for b in scene.beacons]).reshape(-1, 3)
    out = []
    for fr in frames:
        if fr.t < t_est[0]:
            continue
        R = R_enu_cam_of_gimbal(fr.gimbal)
        K, w, h = fr.intrinsics.K, fr.intrinsics.width, fr.intrinsics.height
        vt = View(K, w, h, R, _at(t_true, p_true, fr.t))
        ve = View(K, w, h, R, _at(t_est, p_est, fr.t))
        ct, ce = vt.to_cam(g), ve.to_cam(g)
        ok = (ct[:, 2] > 1.0) & (ce[:, 2] > 1.0)
        uv_t, uv_e = vt.project(ct[ok]), ve.project(ce[ok])
        inside = vt.inside(uv_t)
        out.extend(np.linalg.norm(uv_t[inside] - uv_e[inside], axis=1).tolist())
    return out


def synthetic_scene(world, p_track: np.ndarray, rng, n_targets: int = 20, n_legs: int = 30):
    """20 targets on the reference terrain and a 30-leg route around the flight, seeded."""

    e0, n0, e1, n1 = world.map_bounds_enu()
    c = p_track[len(p_track) // 2]
    ge = np.clip(c[0] + rng.uniform(-2500, 2500, n_targets), e0, e1)
    gn = np.clip(c[1] + rng.uniform(-2500, 2500, n_targets), n0, n1)
    gu = world.height_reference(ge, gn)
    beacons = [Beacon(f"S{i}", f"s{i}", "test", bool(i % 2), np.array([ge[i], gn[i], gu[i]])) for i in range(n_targets)]
    k = np.linspace(0, len(p_track) - 1, n_legs + 1).astype(int)
    wps = p_track[k] + rng.normal(0, 50.0, (n_legs + 1, 3))
    return Scene(wps, beacons)


def run_ar_sim(out_dir, duration_s: float = 180.0, seed: int = 1) -> dict:
    import cv2
    import open3d as o3d


    out = Path(out_dir)
    sim = out / "sim"
    simulate(SimConfig(duration_s=duration_s, gimbal="auto", seed=seed), sim, progress=False)
    world = load_world(sim)
    frames, _ = read_frames_csv(sim)
    ramp = [parse_spec("ramp:start=60,dur=120,rate=2")]
    runs = {"clean": dict(config=NavigatorConfig(integrity=True), frames=frames, world=world),
            "spoofed": dict(config=NavigatorConfig(integrity=True), frames=frames, world=world, attacks=ramp),
            "spoofed_gps_only": dict(estimator="gnss", attacks=ramp)}
    scene = scene_from_files(world, route_for(world, {}), read_targets(world.targets_path) if world.targets_path else [])
    t_true, p_true = _truth(sim, world)
    result = {"sim_flight": {"duration_s": duration_s, "frames": len(frames), "targets": len(scene.beacons)},
              "sim_target_px_error": {}}
    tracks = {}
    for name, kw in runs.items():
        replay(str(sim / "flight.tlog"), str(out / name), frames_source=str(sim), **kw)
        t_est, p_est, _, _ = track_world_enu(out / name, world)
        tracks[name] = (t_est, p_est)
        result["sim_target_px_error"][name] = _stats(target_pixel_errors(frames, world, scene, t_est, p_est,
                                                                         t_true, p_true))
    # occlusion and arrows at navfuse's spoofed-run pose against the truth pose, 20 seeded targets
    rng = np.random.default_rng(seed)
    syn = synthetic_scene(world, p_true, rng)
    los = LineOfSight(world.reference_renderer.scene)
    g = np.array([b.ground_enu for b in syn.beacons])
    g_true = g.copy()
    g_true[:, 2] = world.height_truth(g[:, 0], g[:, 1])
    t_est, p_est = tracks["spoofed"]
    agree_truth = agree_ref = pairs = 0
    arrow_err, ms = [], []
    prog = RouteProgress(syn)
    for fr in frames:
        if fr.t < t_est[0]:
            continue
        R = R_enu_cam_of_gimbal(fr.gimbal)
        K, w, h = fr.intrinsics.K, fr.intrinsics.width, fr.intrinsics.height
        pt, pe = _at(t_true, p_true, fr.t), _at(t_est, p_est, fr.t)
        vt, ve = View(K, w, h, R, pt), View(K, w, h, R, pe, np.eye(3))
        ct = vt.to_cam(g)
        uv = vt.project(ct)
        in_view = (ct[:, 2] > 1.0) & vt.inside(uv)
        flags = los.visible(pe, g + [0, 0, 2.0])
        for scene_o3d, gg, counter in ((world.renderer.scene, g_true, "truth"),
                                       (world.reference_renderer.scene, g, "ref")):
            d = gg + [0, 0, 2.0] - pt
            dist = np.linalg.norm(d, axis=1)
            rays = np.hstack([np.broadcast_to(pt, d.shape), d / dist[:, None]]).astype(np.float32)
            tt = scene_o3d.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
            ok = (~(tt < dist - 0.5)) == flags
            if counter == "truth":
                agree_truth += int(ok[in_view].sum())
            else:
                agree_ref += int(ok[in_view].sum())
        pairs += int(in_view.sum())
        ce = ve.to_cam(g)
        off = ~((ce[:, 2] > 1.0) & ve.inside(ve.project(ce)))
        for i in np.nonzero(off & ~in_view)[0]:
            a_est = math.atan2(ce[i, 1], ce[i, 0])
            a_true = math.atan2(ct[i, 1], ct[i, 0])
            arrow_err.append(abs((math.degrees(a_est - a_true) + 180) % 360 - 180))
        img = cv2.imread(fr.path, cv2.IMREAD_COLOR)
        t0 = time.perf_counter()
        prog.update(pe)
        draw(img, primitives(ve, syn, prog, los, {"GNSS": "test"}, t=fr.t))
        ms.append((time.perf_counter() - t0) * 1e3)
    result["occlusion_agreement"] = {"target_frame_pairs": pairs,
                                     "vs_truth_terrain_at_truth_pose": round(agree_truth / max(pairs, 1), 4),
                                     "vs_reference_terrain_at_truth_pose": round(agree_ref / max(pairs, 1), 4)}
    result["arrow_direction_error_deg"] = _stats(arrow_err)
    result["overlay_ms"] = {**_stats(ms), "targets": len(syn.beacons), "legs": len(syn.legs_enu)}
    return result
