#!/usr/bin/env python3
"""Long-run benchmark: hours of 200 Hz IMU and 5 Hz GNSS through the Navigator; memory and latency per hour.

The flight is GTSAM's ``ConstantTwistScenario`` (a 15 m/s circle), its IMU
from ``ScenarioRunner`` with consumer-grade noise, GNSS with 0.5 m noise; the
records are generated lazily so the generator holds nothing. Per simulated
hour: resident memory at its end (``VmRSS``), keyframe-update latency
percentiles, online horizontal error RMSE against the scenario.

    python tools/bench_longrun.py --hours 3 --json docs/bench_longrun.json
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from navfuse.fusion.config import NavigatorConfig  # noqa: E402
from navfuse.fusion.navigator import Navigator  # noqa: E402
from navfuse.sim.scenario import DEFAULT_FRAME as FRAME  # noqa: E402
from navfuse.sim.scenario import iter_records, twist_scenario
from navfuse.types import ImuSample  # noqa: E402


def rss_mb() -> float:
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def records(hours: float, imu_hz: int = 200, gnss_hz: int = 5, seed: int = 1):
    """The scenario's records, lazily, with a truth tuple every 10 s."""
    sc, runner = twist_scenario(15.0, -0.05, rpy0_rad=(0.0, 0.0, 0.3), imu_hz=imu_hz)
    for rec in iter_records(sc, runner, hours * 3600, imu_hz, gnss_hz, 0.5, True, seed, FRAME, gnss_velocity=False):
        yield rec
        if isinstance(rec, ImuSample) and int(round(rec.t * imu_hz)) % (imu_hz * 10) == 0:
            yield ("truth", rec.t, np.asarray(sc.pose(rec.t).translation()))


def compare_monitor(n: int) -> int:
    """The monitor's cost on the update latency, in this process: the same records, off and on, interleaved."""
    recs = [r for r in records(0.1) if not isinstance(r, tuple)]
    p50 = {False: [], True: []}
    for _ in range(n):
        for integrity in (False, True):
            nav = Navigator(NavigatorConfig(integrity=integrity), frame=FRAME)
            for r in recs:
                nav.step(r)
            p50[integrity].append(round(float(np.percentile(np.asarray(nav.update_ms), 50)), 3))
    out = {"update_p50_ms_off": p50[False], "update_p50_ms_on": p50[True],
           "ratio_on_off": round(float(np.median(p50[True]) / np.median(p50[False])), 3)}
    print(json.dumps(out))
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=3.0)
    ap.add_argument("--json")
    ap.add_argument("--hour-s", type=float, default=3600.0, help="report every this many simulated seconds")
    ap.add_argument("--compare-monitor", type=int, metavar="N",
                    help="instead: N interleaved 6-minute runs each with the integrity monitor off and on, "
                         "the update p50 of each and the ratio of their medians")
    args = ap.parse_args()
    if args.compare_monitor:
        return compare_monitor(args.compare_monitor)
    nav = Navigator(NavigatorConfig(), frame=FRAME)
    hours = []
    err, latest = [], None
    t_hour = args.hour_s
    wall0 = time.perf_counter()

    def report(t_sim):
        nonlocal err
        u = np.asarray(nav.update_ms)
        hours.append({"hour": len(hours) + 1, "sim_s": round(t_sim, 1), "rss_mb": round(rss_mb(), 1),
                      "update_ms": {q: round(float(np.percentile(u, int(q[1:]))), 3) for q in ("p50", "p95", "p99")},
                      "online_rmse_m": round(float(np.sqrt(np.mean(np.square(err)))), 3) if err else None,
                      "keyframes": int(len(u)), "wall_s": round(time.perf_counter() - wall0, 1)})
        print(json.dumps(hours[-1]), flush=True)
        err = []
        nav.update_ms.clear()  # per-period percentiles

    for rec in records(args.hours):
        if isinstance(rec, tuple):
            if latest is not None and rec[1] - latest.t < 0.01:
                err.append(float(np.hypot(*(latest.p_enu - rec[2])[:2])))
            continue
        for sol in nav.step(rec):
            latest = sol
        if len(nav.smoothed) > 1000:
            nav.drain_smoothed()  # as a replay streams them to smoothed.csv
            nav.drain_innovations()  # and these to innovations.csv
        if rec.t >= t_hour:
            report(rec.t)
            t_hour += args.hour_s
    if nav.update_ms:  # the last (partial) period
        report(t_hour)
    out = {"hours": hours, "events": nav.counters}
    if len(hours) >= 3:
        out["rss_ratio_h3_h1"] = round(hours[2]["rss_mb"] / hours[0]["rss_mb"], 3)
        out["p99_ratio_h3_h1"] = round(hours[2]["update_ms"]["p99"] / hours[0]["update_ms"]["p99"], 3)
    print(json.dumps({k: v for k, v in out.items() if k != "hours"}))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
