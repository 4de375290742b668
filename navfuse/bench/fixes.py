"""Camera fixes end to end on a simulated flight 500 m above the bundled world's farmland, nadir, 2 Hz frames.

1. The front end alone, prior = truth + N(0, 10 m) on every second frame: the share of frames with a fix, the
   horizontal error against the truth, the fixes' sigma and the share inside their own 3 sigma, time per frame.
2. ``replay`` with the GNSS denied from 60 s to the end: with the camera fixes, and dead reckoning alone.
3. ``replay`` with ``ramp:start=60,dur=180,rate=2`` and the integrity monitor on: when the spoof is confirmed
   against when its offset first exceeds 3 sigma of the fixes, and the error in the window.

``tools/bench_fixes.py`` runs it alone; ``navfuse bench real`` runs it beside the real photos (issue 22: the
simulated benches in the same run, so nothing regresses).
"""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from navfuse.apps.replay import replay
from navfuse.fusion.config import NavigatorConfig
from navfuse.gnss.attacks import parse_spec
from navfuse.io.frames import read_frames_csv
from navfuse.register.fix import OrthoFrontEnd
from navfuse.report.metrics import spoof_detection_timing
from navfuse.sim.simulate import SimConfig, simulate
from navfuse.terrain.world import load_world

HEIGHT_AGL_M = 500.0
PRIOR_SIGMA_M = 10.0


def simulate_flight(out: Path, duration_s: float) -> Path:
    """The bundled world's route flown ``HEIGHT_AGL_M`` above ground for ``duration_s``, nadir: its run folder."""
    base = load_world()
    plan = json.loads(base.route_path.read_text())
    for item in plan["mission"]["items"]:
        item["params"][6] = HEIGHT_AGL_M
    (out / "route.plan").write_text(json.dumps(plan))
    sim_dir = out / "sim"
    simulate(SimConfig(route=str(out / "route.plan"), duration_s=duration_s, gimbal="nadir"), sim_dir, world=base,
             progress=False)
    return sim_dir


def front_end_figures(world, frames: list, truth: np.ndarray, seed: int = 0) -> dict:
    """1. of the module doc: every second frame registered from the truth moved by N(0, ``PRIOR_SIGMA_M``)."""
    fe = OrthoFrontEnd(world)
    rng = np.random.default_rng(seed)
    errs, sig, times = [], [], []
    used = frames[::2]
    for fr in used:
        p_true = truth[np.argmin(np.abs(truth[:, 0] - fr.t)), 4:7]
        t0 = time.perf_counter()
        res = fe.register(fr, p_true + rng.normal(0, PRIOR_SIGMA_M, 3), np.eye(3) * PRIOR_SIGMA_M ** 2)
        times.append(time.perf_counter() - t0)
        if res.fix is not None:
            errs.append(float(np.linalg.norm(res.fix.T_enu_body[:2] - p_true[:2])))
            sig.append(float(np.sqrt(0.5 * np.trace(res.fix.covariance[:2, :2]))))
    e = np.array(errs)
    out = {"frames": len(used), "fix_rate": len(e) / len(used) if used else None,
           "time_ms_median": 1e3 * float(np.median(times)) if times else None}
    if len(e):
        out.update(h_err_median_m=float(np.median(e)), h_err_p90_m=float(np.percentile(e, 90)),
                   h_err_max_m=float(e.max()), sigma_h_median_m=float(np.median(sig)),
                   within_3sigma=float(np.mean(e < 3 * np.array(sig))))
    return out


def run_fixes_bench(out_dir, duration_s: float = 300.0, progress: Optional[Callable] = None) -> dict:
    """The module doc's three parts, the flight and the replays under ``out_dir``; ``progress(part, figures)``
    after each."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sim_dir = simulate_flight(out, duration_s)
    truth = np.loadtxt(sim_dir / "truth.csv", delimiter=",", skiprows=1)
    world = load_world(sim_dir)
    frames, _ = read_frames_csv(sim_dir)
    result = {"flight": {"duration_s": duration_s, "frames": len(frames), "height_agl_m": HEIGHT_AGL_M}}
    result["front_end"] = front_end_figures(world, frames, truth)
    if progress:
        progress("front_end", result["front_end"])
    tlog = str(sim_dir / "flight.tlog")
    deny = [parse_spec(f"denial:start=60,dur={duration_s}")]
    r_fix = replay(tlog, str(out / "deny_fixes"), attacks=deny, frames=frames, world=world)
    r_dr = replay(tlog, str(out / "deny_dr"), attacks=deny)
    result["denial"] = {"with_fixes": r_fix["attacks"][0], "dead_reckoning": r_dr["attacks"][0],
                        "visual_fixes": r_fix["visual_fixes"]}
    if progress:
        progress("denial", result["denial"])
    ramp = [parse_spec("ramp:start=60,dur=180,rate=2")]
    r_sp = replay(tlog, str(out / "ramp_fixes"), NavigatorConfig(integrity=True), attacks=ramp, frames=frames,
                  world=world)
    events = [json.loads(x) for x in (out / "ramp_fixes" / "events.jsonl").read_text().splitlines()]
    timing = spoof_detection_timing(events, r_sp["attacks"][0]["start_t"],
                                    result["front_end"].get("sigma_h_median_m") or 0.0, 2.0)
    result["ramp"] = {"window": r_sp["attacks"][0], **timing, "events": r_sp["events"],
                      "visual_fixes": r_sp["visual_fixes"]}
    if progress:
        progress("ramp", result["ramp"])
    return result
