"""Camera fixes end to end on a simulated flight 500 m above the bundled world's farmland.

    python tools/bench_fixes.py --json docs/bench_fixes.json [--duration 300] [--out /tmp/bench_fixes]

1. The front end alone, prior = truth + N(0, 10 m): share of frames with a fix, horizontal error.
2. replay with GNSS denied from 60 s to the end: with the camera fixes, and dead reckoning alone.
3. replay with ramp:start=60,dur=180,rate=2 and the integrity monitor on: when the spoof is
   confirmed against when its offset first exceeds 3 sigma of the fixes, and the error in the window.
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
from navfuse.register.fix import OrthoFrontEnd
from navfuse.report.metrics import spoof_detection_timing
from navfuse.sim.simulate import SimConfig, simulate
from navfuse.terrain.world import load_world


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--json")
    ap.add_argument("--duration", type=float, default=300.0)
    ap.add_argument("--out", default="/tmp/bench_fixes")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    base = load_world()
    plan = json.loads(base.route_path.read_text())
    for item in plan["mission"]["items"]:
        item["params"][6] = 500
    (out / "route.plan").write_text(json.dumps(plan))
    sim_dir = out / "sim"
    simulate(SimConfig(route=str(out / "route.plan"), duration_s=a.duration, gimbal="nadir"), sim_dir, world=base,
             progress=False)
    truth = np.loadtxt(sim_dir / "truth.csv", delimiter=",", skiprows=1)
    world = load_world(sim_dir)
    frames, _ = read_frames_csv(sim_dir)
    result = {"flight": {"duration_s": a.duration, "frames": len(frames), "height_agl_m": 500}}
    fe = OrthoFrontEnd(world)
    rng = np.random.default_rng(0)
    errs, sig, times, n = [], [], [], 0
    for fr in frames[::2]:
        p_true = truth[np.argmin(np.abs(truth[:, 0] - fr.t)), 4:7]
        t0 = time.perf_counter()
        res = fe.register(fr, p_true + rng.normal(0, 10.0, 3), np.eye(3) * 100.0)
        times.append(time.perf_counter() - t0)
        n += 1
        if res.fix is not None:
            errs.append(float(np.linalg.norm(res.fix.T_enu_body[:2] - p_true[:2])))
            sig.append(float(np.sqrt(0.5 * np.trace(res.fix.covariance[:2, :2]))))
    e = np.array(errs)
    result["front_end"] = {"frames": n, "fix_rate": len(e) / n, "h_err_median_m": float(np.median(e)),
                           "h_err_p90_m": float(np.percentile(e, 90)), "h_err_max_m": float(e.max()),
                           "sigma_h_median_m": float(np.median(sig)), "within_3sigma": float(np.mean(e < 3 * np.array(sig))),
                           "time_ms_median": 1e3 * float(np.median(times))}
    print("front end", result["front_end"])
    tlog = str(sim_dir / "flight.tlog")
    deny = [parse_spec(f"denial:start=60,dur={a.duration}")]
    r_fix = replay(tlog, str(out / "deny_fixes"), attacks=deny, frames=frames, world=world)
    r_dr = replay(tlog, str(out / "deny_dr"), attacks=deny)
    result["denial"] = {"with_fixes": r_fix["attacks"][0], "dead_reckoning": r_dr["attacks"][0],
                        "visual_fixes": r_fix["visual_fixes"]}
    print("denial", result["denial"])
    ramp = [parse_spec("ramp:start=60,dur=180,rate=2")]
    r_sp = replay(tlog, str(out / "ramp_fixes"), NavigatorConfig(integrity=True), attacks=ramp, frames=frames,
                  world=world)
    events = [json.loads(x) for x in (out / "ramp_fixes" / "events.jsonl").read_text().splitlines()]
    timing = spoof_detection_timing(events, r_sp["attacks"][0]["start_t"], result["front_end"]["sigma_h_median_m"],
                                    2.0)
    result["ramp"] = {"window": r_sp["attacks"][0], **timing, "events": r_sp["events"],
                      "visual_fixes": r_sp["visual_fixes"]}
    print("ramp", result["ramp"])
    if a.json:
        Path(a.json).write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
