#!/usr/bin/env python3
"""Ingest benchmark: navfuse's typed reader against a bare pymavlink ``recv_match`` loop.

Both read the same file in the same process, alternately, ``--repeat`` times;
the figure is messages in the file per second of wall time (median), and the
ratio ours / bare. A bare loop only decodes; ours also frames, checks CRCs,
chooses the vehicle and the sensor instances, converts units and orders the
stream on one clock, but decodes only the message types it maps.

Memory: peak Python allocation (tracemalloc) reading a synthetic tlog of
``--minutes`` and of four times that, for both readers: ours should not grow
with the log's length (chunked reading), pymavlink's indexed reader does.

    python tools/bench_ingest.py --json docs/bench_ingest.json
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

from navfuse.io.logs import LogReader  # noqa: E402


def bare_loop(path: str) -> int:
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(path)
    n = 0
    while m.recv_match() is not None:
        n += 1
    m.close() if hasattr(m, "close") else None
    return n


def ours(path: str) -> int:
    reader = LogReader(path)
    for _ in reader:
        pass
    return sum(reader.stats.messages.values())


def timed(fn, path):
    t0 = time.perf_counter()
    n = fn(path)
    return n, time.perf_counter() - t0


def peak_alloc_mb(fn, path) -> float:
    tracemalloc.start()
    fn(path)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak / 2**20


def bench_file(path: str, repeat: int) -> dict:
    bare_t, our_t = [], []
    n_bare = n_ours = 0
    for _ in range(repeat):
        n_bare, t = timed(bare_loop, path)
        bare_t.append(t)
        n_ours, t = timed(ours, path)
        our_t.append(t)
    n_file = max(n_bare, n_ours)  # both count every message; pymavlink also counts BAD_DATA chunks
    tb, to = statistics.median(bare_t), statistics.median(our_t)
    return {
        "file": str(path), "bytes": Path(path).stat().st_size,
        "messages_bare": n_bare, "messages_ours": n_ours,
        "bare_msgs_per_s": round(n_file / tb), "ours_msgs_per_s": round(n_file / to),
        "ratio_ours_over_bare": round(tb / to, 3),
        "bare_s": round(tb, 4), "ours_s": round(to, 4),
    }


def memory_check(minutes: float) -> dict:
    from logfactory import write_vehicle_tlog

    out = {}
    with tempfile.TemporaryDirectory() as d:
        for k, mins in (("short", minutes), ("long", 4 * minutes)):
            p = Path(d) / f"{k}.tlog"
            write_vehicle_tlog(p, duration_s=60 * mins, imu_hz=200, gps_hz=5)
            out[k] = {"minutes": mins, "bytes": p.stat().st_size,
                      "ours_peak_mb": round(peak_alloc_mb(ours, str(p)), 2),
                      "bare_peak_mb": round(peak_alloc_mb(bare_loop, str(p)), 2)}
    out["ours_growth"] = round(out["long"]["ours_peak_mb"] / out["short"]["ours_peak_mb"], 3)
    out["bare_growth"] = round(out["long"]["bare_peak_mb"] / out["short"]["bare_peak_mb"], 3)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--minutes", type=float, default=2.0, help="length of the short synthetic log")
    ap.add_argument("files", nargs="*", help="logs to read (default: the bundled px4log and the shared tlog)")
    args = ap.parse_args()
    files = args.files or [str(REPO / "logs" / "px4_octo_2015-06-11.px4log")]
    shared_tlog = REPO.parent / "shared" / "data" / "logs" / "arducopter_sitl_autotest.tlog"
    if not args.files and shared_tlog.exists():
        files.append(str(shared_tlog))
    results = {"files": [bench_file(f, args.repeat) for f in files], "memory": memory_check(args.minutes)}
    for r in results["files"]:
        print(f"{Path(r['file']).name:<36} bare {r['bare_msgs_per_s']:>8} msg/s  ours {r['ours_msgs_per_s']:>8} msg/s"
              f"  ratio {r['ratio_ours_over_bare']:.2f}")
    m = results["memory"]
    print(f"peak alloc, {m['short']['minutes']} vs {m['long']['minutes']} min: ours {m['short']['ours_peak_mb']} -> "
          f"{m['long']['ours_peak_mb']} MB (x{m['ours_growth']}), bare {m['short']['bare_peak_mb']} -> "
          f"{m['long']['bare_peak_mb']} MB (x{m['bare_growth']})")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
