"""A replay with camera frames, this tree against another revision, alternating on the same machine.

    python tools/bench_replay_frames.py --baseline 1cd8714 --json docs/bench_replay_frames.json

Simulates the tests' nadir flight once (40 s over the bundled world, nadir camera at 2 Hz, 320x240, seed 11),
then times ``navfuse replay flight.tlog --frames`` under this tree and under a ``git worktree`` of
``--baseline`` (each a fresh process, ``PYTHONPATH`` pointing at its tree), ``--repeats`` times each,
alternating so that a change in the machine's load falls on both. Reports the medians, their ratio, and
whether the two trajectories are byte for byte the same.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _replay(tree: Path, flight: Path, out: Path) -> float:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import sys; from navfuse.cli import main; sys.exit(main(sys.argv[1:]))",
                    "replay", str(flight / "flight.tlog"), "--frames", str(flight), "--out", str(out)],
                   env=env, check=True, capture_output=True)
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", required=True, help="the revision to compare with (a commit, a tag)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json")
    a = ap.parse_args()
    from navfuse.sim.camera import CameraModel
    from navfuse.sim.simulate import SimConfig, simulate

    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        base = work / "baseline"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "-q", "--detach", str(base), a.baseline], check=True)
        try:
            flight = work / "flight"
            simulate(SimConfig(duration_s=40.0, gimbal="nadir", seed=11, camera=CameraModel(width=320, height=240)),
                     flight, progress=False)
            times: dict = {"this": [], "baseline": []}
            for k in range(a.repeats):
                for name, tree in (("baseline", base), ("this", ROOT)):
                    times[name].append(_replay(tree, flight, work / f"{name}{k}"))
                    print(f"{name} {k}: {times[name][-1]:.2f} s", file=sys.stderr)
            same = all((work / f"this{k}" / "trajectory.csv").read_bytes()
                       == (work / f"baseline{k}" / "trajectory.csv").read_bytes() for k in range(a.repeats))
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)], check=False)
    med = {k: statistics.median(v) for k, v in times.items()}
    out = {"baseline": a.baseline, "repeats": a.repeats, "median_s": med, "times_s": times,
           "ratio_this_over_baseline": round(med["this"] / med["baseline"], 3), "same_trajectory": same}
    print(json.dumps(out, indent=1))
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
