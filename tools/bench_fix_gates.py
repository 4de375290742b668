"""The orthophoto front end's basin test and reprojection gate, measured on the integrity bench's simulated flights.

    python tools/bench_fix_gates.py --work /tmp/flights [--turku ../shared/data/world/turku] [--json FILE]

Per flight (navfuse.bench.flights: Swellendam 500 m above the farmland, Turku
120 m above its tiles; simulated into WORK if not there yet), every 3rd frame
registered from prior = truth + N(0, 10 m) horizontally (3 m vertically), the
gates off but their figures recorded (the restart spread, the PnP's
reprojection RMS), so one pass gives the fixes with and without each gate:
how many, their horizontal error, and the share inside their own 3-sigma
(``chi2_2``). Then the time per frame with the gates on and off, the two
interleaved frame by frame in this process (a ratio, not an absolute time).
"""
import argparse
import json
import time
from pathlib import Path

import numpy as np

from navfuse.bench.flights import CHI2_2_3SIGMA, flight_specs, simulated
from navfuse.io.frames import read_frames_csv
from navfuse.register.fix import FixConfig, OrthoFrontEnd
from navfuse.terrain.world import load_world


def figures(rows: list, keep) -> dict:
    sel = [r for r in rows if keep(r)]
    if not sel:
        return {"fixes": 0}
    e = np.array([r["err"] for r in sel])
    inside = np.array([r["nis_h"] <= CHI2_2_3SIGMA for r in sel])
    return {"fixes": len(sel), "h_err_median_m": round(float(np.median(e)), 3),
            "h_err_p90_m": round(float(np.percentile(e, 90)), 3), "h_err_max_m": round(float(e.max()), 3),
            "beyond_5m": int(np.sum(e > 5.0)), "within_3sigma": round(float(inside.mean()), 4)}


def one_flight(d: Path, step: int, timed: int) -> dict:
    truth = np.loadtxt(d / "truth.csv", delimiter=",", skiprows=1)
    world = load_world(d)
    frames = read_frames_csv(d)[0][::step]
    base = FixConfig()
    measure = OrthoFrontEnd(world, FixConfig(basin_tol_px=1e9, max_reprojection_px=float("inf")))
    rng = np.random.default_rng(0)
    rows, priors = [], []
    for fr in frames:
        p_true = truth[np.argmin(np.abs(truth[:, 0] - fr.t)), 4:7]
        prior = p_true + rng.normal(0, 10.0, 3) * [1, 1, 0.3]
        priors.append(prior)
        res = measure.register(fr, prior, np.eye(3) * 100.0)
        if res.fix is None:
            continue
        dv = (np.asarray(res.fix.T_enu_body) - p_true)[:2]
        C = np.asarray(res.fix.covariance)[:2, :2]
        rows.append({"err": float(np.hypot(*dv)), "nis_h": float(dv @ np.linalg.solve(C, dv)),
                     "spread": res.quality.get("restart_spread_px"), "rms": res.quality["reprojection_rms_px"]})

    def stable(r):
        return r["spread"] is not None and r["spread"] <= base.basin_tol_px

    out = {"frames": len(frames), "no_gates": figures(rows, lambda r: True),
           "basin_only": figures(rows, stable),
           "reprojection_only": figures(rows, lambda r: r["rms"] <= base.max_reprojection_px),
           "both": figures(rows, lambda r: stable(r) and r["rms"] <= base.max_reprojection_px)}
    on, off = OrthoFrontEnd(world), OrthoFrontEnd(world, FixConfig(basin_tol_px=float("inf"),
                                                                   max_reprojection_px=float("inf")))
    spent = {"on": 0.0, "off": 0.0}
    for fr, prior in list(zip(frames, priors))[:timed]:
        for name, fe in (("off", off), ("on", on)):
            t0 = time.perf_counter()
            fe.register(fr, prior, np.eye(3) * 100.0)
            spent[name] += time.perf_counter() - t0
    out["time_ratio_on_off"] = round(spent["on"] / spent["off"], 2)
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--work", required=True)
    ap.add_argument("--turku")
    ap.add_argument("--json")
    ap.add_argument("--step", type=int, default=3)
    ap.add_argument("--timed", type=int, default=30, help="frames timed with the gates on and off")
    a = ap.parse_args()
    result = {}
    for spec in flight_specs(a.turku, 1):
        result[spec.name] = one_flight(simulated(spec, Path(a.work)), a.step, a.timed)
        print(spec.name, json.dumps(result[spec.name]), flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
