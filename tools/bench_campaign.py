"""Campaign scaling on this machine: 2 workers against 1, the per-run overhead, the driver's memory.

    python tools/bench_campaign.py --json docs/bench_campaign.json

Three measurements, one process, one local Ray (``ray.init(num_cpus=2)``, started once; its start is timed
apart):

1. **Speed-up**: the same ``--runs``-run KITTI campaign (clean and ramps over a grid of onsets and rates, no
   DR bound) on 1 worker, then on 2; ``speed-up = wall(1) / wall(2)``.
2. **Per-run overhead**: the same runs called directly in this process (``navfuse.bench.campaign.run_one``,
   after one warm-up call), against the 1-worker campaign: ``overhead = wall(1) / sum(direct) - 1``.
3. **Driver memory**: ``--short`` runs of a task that returns its row at once (the bundled log's name, no
   replay), the driver's resident set sampled after each; ``growth = RSS(last) / RSS(at 10 %) - 1``.

On paper: a 10 000-run campaign of these runs, from the measured per-run cost, on 2 cores and on 64.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from navfuse.bench.campaign import run_one  # noqa: E402
from navfuse.campaign.run import run_campaign, scored_row  # noqa: E402
from navfuse.campaign.spec import load_campaign  # noqa: E402


def _kitti_spec(folder: Path, runs: int) -> Path:
    """A KITTI campaign of ``runs`` runs: clean and ramps at onsets x rates (the grid sized to fit)."""
    rates = [round(0.25 * (i + 1), 2) for i in range(max(1, (runs - 1 + 3) // 4))]
    spec = folder / "kitti.toml"
    spec.write_text('name = "bench-kitti"\nseed = 0\nkeep_runs = 0\n[inputs]\nkitti = true\n[scenarios]\n'
                    'spoof = ["clean", "ramp:start={start},dur=30,rate={rate}"]\n'
                    f'grid = {{ start = [120, 200, 280, 360], rate = {rates} }}\n')
    return spec


def _short_spec(folder: Path, runs: int) -> Path:
    spec = folder / "short.toml"
    log = (ROOT / "logs" / "px4_octo_2015-06-11.px4log").as_posix()
    spec.write_text(f'name = "bench-short"\nseed = 0\nkeep_runs = 0\n[inputs]\nlogs = ["{log}"]\n[scenarios]\n'
                    f'spoof = ["step:start=20,dur=20,north={{north}}"]\ngrid = {{ north = {list(range(1, runs + 1))} }}\n')
    return spec


def _instant(spec, runs_dir: str) -> dict:
    """A task with nothing to do but return its row: what the engine costs a run."""
    return scored_row(spec, {"reference": "none"}, None, 0.0)


def _driver_rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def _campaign_wall(campaign, out: Path, task, workers: int) -> float:
    import ray

    ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    try:
        t0 = time.perf_counter()
        res = run_campaign(campaign, out, task, workers=workers)
        wall = time.perf_counter() - t0
    finally:
        ray.shutdown()
    if res["failed"]:
        raise SystemExit(f"bench_campaign: {res['failed']} of {res['runs']} runs failed in {out}")
    return wall


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=40, help="KITTI runs for the speed-up and the overhead (default 40)")
    ap.add_argument("--short", type=int, default=1000, help="instant runs for the driver's memory (default 1000)")
    ap.add_argument("--json", help="write the figures here")
    a = ap.parse_args()
    import ray

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        kitti = load_campaign(_kitti_spec(tmp, a.runs))
        kitti.runs = kitti.runs[:a.runs]
        t0 = time.perf_counter()
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
        ray_start_s = time.perf_counter() - t0
        ray.shutdown()
        run_one(kitti.runs[0], str(tmp / "warm"))  # imports and the drive's read, paid once as a worker does
        direct = []
        for s in kitti.runs:
            t = time.perf_counter()
            row = run_one(s, str(tmp / "direct"))
            direct.append(time.perf_counter() - t)
            assert row["status"] == "ok", row
        wall = {w: _campaign_wall(kitti, tmp / f"w{w}", run_one, w) for w in (1, 2)}
        rows = [json.loads(x) for x in (tmp / "w2" / "results.jsonl").read_text().splitlines()]
        short = load_campaign(_short_spec(tmp, a.short))
        samples = []
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
        try:
            t0 = time.perf_counter()
            run_campaign(short, tmp / "short", _instant, workers=2,
                         progress=lambda done, failed, total: samples.append((done, _driver_rss_mb())))
            short_wall = time.perf_counter() - t0
        finally:
            ray.shutdown()
    direct_s = sum(direct)
    at10 = next(r for d, r in samples if d >= max(1, a.short // 10))
    per_run_s = wall[2] * 2 / len(kitti.runs)  # core-seconds a run
    out = {
        "runs": len(kitti.runs), "ray_start_s": round(ray_start_s, 2),
        "wall_1_worker_s": round(wall[1], 2), "wall_2_workers_s": round(wall[2], 2),
        "speedup": round(wall[1] / wall[2], 3),
        "direct_s": round(direct_s, 2), "direct_median_run_s": round(sorted(direct)[len(direct) // 2], 3),
        "overhead_per_run": round(wall[1] / direct_s - 1.0, 4),
        "peak_rss_mb_per_run_median": sorted(r["rss_mb"] for r in rows)[len(rows) // 2],
        "short_runs": a.short, "short_wall_s": round(short_wall, 2),
        "driver_rss_mb_at_10pct": round(at10, 1), "driver_rss_mb_at_end": round(samples[-1][1], 1),
        "driver_rss_growth": round(samples[-1][1] / at10 - 1.0, 4),
        "core_s_per_run": round(per_run_s, 3),
        "paper_10000_runs_2_cores_h": round(10000 * per_run_s / 2 / 3600, 2),
        "paper_10000_runs_64_cores_min": round(10000 * per_run_s / 64 / 60, 1),
    }
    print(json.dumps(out, indent=1))
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
