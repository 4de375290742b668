"""The rendering front end end to end: simulated flights over the Swellendam mountains.

    python tools/bench_render_flight.py --json docs/bench_render_flight.json [--duration 300] [--out DIR]

1. Mountain loop (the north of the bundled map, 500 m above the terrain), oblique gimbal (55 deg off
   nadir), replayed with ramp:start=60,dur=180,rate=2 and the integrity monitor on: horizontal error
   over the whole flight and in the window; when the spoof is confirmed against when its offset first
   exceeded 3 sigma of the camera fixes (the median sigma_h of the fixes in the run).
2. The bundled route with the gimbal programme (nadir 60 s, oblique 30 s, target tracking 30 s), GNSS
   clean, replayed with frames and reported: the share and error of each front end.
"""
import argparse
import json
import time
from pathlib import Path

import numpy as np

from navfuse.apps.replay import replay
from navfuse.fusion.config import NavigatorConfig
from navfuse.gnss.attacks import parse_spec
from navfuse.io.frames import read_frames_csv
from navfuse.report.build import build_report
from navfuse.report.metrics import spoof_detection_timing
from navfuse.sim.simulate import SimConfig, simulate
from navfuse.terrain.world import load_world


def mountain_loop(world, path: Path, agl_m: float = 500.0) -> None:
    """A QGC plan: a loop over the north of the map, heights relative to the terrain (frame 10)."""
    corners = [(-650.0, 1500.0), (-650.0, 5000.0), (650.0, 5000.0), (650.0, 1500.0), (-650.0, 1500.0)]
    items = []
    for i, (e, n) in enumerate(corners):
        lat, lon, _ = world.frame.enu_to_lla(np.array([e, n, 0.0]))
        items.append({"type": "SimpleItem", "command": 16, "frame": 10, "doJumpId": i + 1, "autoContinue": True,
                      "params": [0, 0, 0, None, float(lat), float(lon), agl_m]})
    lat0, lon0, _ = world.frame.enu_to_lla(np.array([-650.0, 1500.0, 0.0]))
    plan = {"fileType": "Plan", "version": 1, "groundStation": "navfuse bench",
            "mission": {"version": 2, "firmwareType": 12, "vehicleType": 1, "cruiseSpeed": 23, "hoverSpeed": 5,
                        "plannedHomePosition": [float(lat0), float(lon0), 0.0], "items": items}}
    path.write_text(json.dumps(plan, indent=1))


def fix_sigma_median(run_dir: Path) -> float:
    import csv

    with open(run_dir / "fixes.csv", newline="") as f:
        s = [float(r["sigma_h"]) for r in csv.DictReader(f) if r["accepted"] == "1"]
    return float(np.median(s))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--json")
    ap.add_argument("--duration", type=float, default=300.0)
    ap.add_argument("--out", default="/tmp/bench_render_flight")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    base = load_world()
    result = {}

    # 1. mountains, oblique, ramp
    mountain_loop(base, out / "mountains.plan")
    sim1 = out / "sim_mountains"
    t0 = time.perf_counter()
    simulate(SimConfig(route=str(out / "mountains.plan"), duration_s=a.duration, gimbal="oblique", seed=3), sim1,
             world=base, progress=False)
    frames, _ = read_frames_csv(sim1)
    world = load_world(sim1)
    ramp = [parse_spec("ramp:start=60,dur=180,rate=2")]
    r = replay(str(sim1 / "flight.tlog"), str(out / "ramp"), NavigatorConfig(integrity=True), attacks=ramp,
               frames=frames, world=world)
    events = [json.loads(x) for x in (out / "ramp" / "events.jsonl").read_text().splitlines()]
    sigma_fix = fix_sigma_median(out / "ramp")
    result["mountains_oblique_ramp"] = {
        "duration_s": a.duration, "frames": len(frames), "whole_flight": r["truth"], "window": r["attacks"][0],
        "fix_sigma_h_median_m": sigma_fix,
        **spoof_detection_timing(events, r["attacks"][0]["start_t"], sigma_fix, 2.0),
        "visual_fixes": r["visual_fixes"], "events": r["events"], "wall_s": time.perf_counter() - t0}
    print(json.dumps(result["mountains_oblique_ramp"], indent=1))

    # 2. both kinds of view on the bundled route, clean GNSS
    sim2 = out / "sim_auto"
    simulate(SimConfig(duration_s=a.duration, gimbal="auto", seed=4), sim2, world=base, progress=False)
    frames2, _ = read_frames_csv(sim2)
    r2 = replay(str(sim2 / "flight.tlog"), str(out / "auto"), NavigatorConfig(integrity=True), frames=frames2,
                world=load_world(sim2))
    rep = build_report(out / "auto", out / "auto_report")
    result["both_front_ends"] = {"whole_flight": r2["truth"], "visual_fixes": r2["visual_fixes"],
                                 "report_fixes": rep["runs"][0].get("visual_fixes")}
    print(json.dumps(result["both_front_ends"], indent=1))
    if a.json:
        Path(a.json).write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
