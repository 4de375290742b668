"""Simulator benchmark: render time, frame/map agreement, a 10-minute flight end to end, its replay.

    python tools/bench_sim.py --json docs/bench_sim.json [--duration 600] [--out /tmp/bench_sim]

1. Render time per 640x480 frame over the poses of a simulated flight, against
   a plain Open3D ``cast_rays`` of the same rays in the same process (the
   baseline: what any ray-cast renderer must pay).
2. Frame/map agreement at those poses (sim.checks.frame_map_agreement): the
   95th percentile of the projection residual (px) and the NCC before the look.
3. ``simulate`` of a ``--duration`` flight with 2 Hz frames: wall time.
4. ``replay`` of it (GNSS on, no spoof): horizontal RMSE against the truth.
"""
import argparse
import json
import time
from pathlib import Path

import numpy as np

from navfuse.geo import R_enu_cam_of_gimbal
from navfuse.sim.checks import frame_map_agreement
from navfuse.sim.simulate import SimConfig, Simulation, simulate


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--json")
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--out", default="/tmp/bench_sim")
    ap.add_argument("--frames", type=int, default=200, help="poses for the render timing")
    a = ap.parse_args()
    result = {}
    sim = Simulation(SimConfig(duration_s=a.duration))
    cam = sim.camera
    ks = np.linspace(0, len(sim.traj.t) - 1, a.frames).astype(int)
    poses = [(R_enu_cam_of_gimbal(sim.gimbal_at(k)[0]), sim.traj.p_enu[k]) for k in ks]
    rend = sim.world.renderer
    t0 = time.perf_counter()
    rend.cast(np.eye(3), np.zeros(3), cam.K, 2, 2)
    result["scene_build_s"] = time.perf_counter() - t0
    ours, plain = [], []
    import open3d as o3d

    for R, p in poses:
        t0 = time.perf_counter()
        rend.render(R, p, cam.K, cam.width, cam.height)
        ours.append(time.perf_counter() - t0)
        rays = np.empty((cam.width * cam.height, 6), np.float32)
        rays[:, :3] = p
        rays[:, 3:] = rend._bundle(cam.K, cam.width, cam.height)[0] @ R.T.astype(np.float32)
        t0 = time.perf_counter()
        rend.scene.cast_rays(o3d.core.Tensor(rays))
        plain.append(time.perf_counter() - t0)
    result["render_ms"] = {"median": 1e3 * float(np.median(ours)), "p95": 1e3 * float(np.percentile(ours, 95)),
                           "plain_cast_median": 1e3 * float(np.median(plain)),
                           "ratio_to_plain_cast": float(np.median(ours) / np.median(plain)), "frames": len(ours)}
    print("render", result["render_ms"])
    agree = [frame_map_agreement(sim.world, R, p, cam.K, cam.width, cam.height, seed=i)
             for i, (R, p) in enumerate(poses[::5])]
    agree = [x for x in agree if x["points"] >= 30]
    result["frame_map_agreement"] = {
        "poses": len(agree), "error_px_p95_median": float(np.median([x["error_px_p95"] for x in agree])),
        "error_px_p95_max": float(np.max([x["error_px_p95"] for x in agree])),
        "ncc_min": float(np.min([x["ncc"] for x in agree])), "ncc_median": float(np.median([x["ncc"] for x in agree]))}
    print("agreement", result["frame_map_agreement"])
    out = Path(a.out)
    t0 = time.perf_counter()
    s = simulate(SimConfig(duration_s=a.duration), out / "sim", progress=False)
    result["simulate"] = {"duration_s": a.duration, "wall_s": time.perf_counter() - t0, "frames": s["frames"],
                          "timings": s["timings"], "distance_m": s["distance_m"]}
    print("simulate", result["simulate"])
    from navfuse.apps.replay import replay

    run = replay(str(out / "sim" / "flight.tlog"), str(out / "run"))
    result["replay"] = {k: run["truth"][k] for k in ("horizontal_rmse_m", "horizontal_median_m", "horizontal_max_m")}
    result["replay"]["wall_s"] = run["wall_s"]
    print("replay", result["replay"])
    if a.json:
        Path(a.json).write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
