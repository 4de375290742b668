"""The simulated camera-fix benches run beside the real data, so that work for real photos shows what it costs
on the simulated frames in the same run (issue 22): ``bench register`` (the thesis's protocol),
``bench render`` (the rendering front end over the mountains) and the camera fixes end to end
(:mod:`navfuse.bench.fixes`), each with its own defaults, and their headline figures side by side.
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable, Optional

import numpy as np

from navfuse.bench.fixes import run_fixes_bench
from navfuse.bench.register import run_register_bench
from navfuse.bench.render import run as run_render_bench

RENDER_TRIALS = 100  # bench render's own default
REGISTER_TRIALS = 8  # bench register's
FIXES_DURATION_S = 300.0  # tools/bench_fixes.py's


def headline(sim: dict) -> dict:
    """The figures a regression shows in: per registration method its lowest success over the cells and its
    median corner error; the rendering front end's success and error; the camera fixes' rate, error and
    3-sigma share, and the flight's largest error GNSS-denied and under a ramp."""
    out: dict = {}
    if "register" in sim:
        cells = sim["register"]["cells"]
        out["register"] = {m: {"success_min": min(c["success"] for c in cs),
                               "mce_px_median": float(np.median([c["mce_px"] for c in cs]))}
                           for m in sorted({c["method"] for c in cells})
                           for cs in [[c for c in cells if c["method"] == m]]}
    if "render" in sim:
        r = sim["render"]
        out["render"] = {k: r.get(k) for k in ("success_rate", "success_rate_all", "wrong_fixes",
                                                "position_error_median_m", "rotation_error_median_deg")}
    if "fixes" in sim:
        f = sim["fixes"]
        fe = f["front_end"]
        out["fixes"] = {"fix_rate": fe.get("fix_rate"), "h_err_median_m": fe.get("h_err_median_m"),
                        "within_3sigma": fe.get("within_3sigma"),
                        "denial_max_error_m": f["denial"]["with_fixes"].get("max_error_in_window_m"),
                        "ramp_max_error_m": f["ramp"]["window"].get("max_error_in_window_m")}
    return out


def run_sim_benches(work: Path, progress: Optional[Callable[[str], None]] = None) -> dict:
    """The three benches (module doc); the end-to-end flight is simulated and replayed under ``work``.
    ``progress(name)`` before each."""
    sim: dict = {}
    for name, run in (("register", lambda: run_register_bench(trials=REGISTER_TRIALS)),
                      ("render", lambda: run_render_bench(trials=RENDER_TRIALS, progress=False)),
                      ("fixes", lambda: run_fixes_bench(Path(work) / "fixes", FIXES_DURATION_S))):
        if progress:
            progress(name)
        sim[name] = run()
    return {"sim": sim, "sim_headline": headline(sim), "sim_work_dir": str(work)}
