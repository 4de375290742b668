"""The shared error's walk (``navfuse.gnss.walk``) on receivers whose error is known: how often white noise alone
reads as shared error, and what a Gauss-Markov error beside white noise reads.

    python tools/bench_walk.py [--draws 2000] [--json OUT]

Receivers from :func:`navfuse.sim.receiver.circle_receiver` (240 s at 5 Hz unless said, 0.05 m/s velocity
noise, the model's ``tau`` 60 s), each read once at its end with the Navigator's defaults (window 240 s, 8
windows, 2 s steps). White: ``--draws`` receivers of 0.05-3 m, Gaussian and with 5 % of fixes four times as far
off; a false reading is one above the velocity's integrated error (0.05 m^2) by more than 1 % of ``w^2``.
Shared: 12 draws per case, the reading's sigma per axis (median, min, max). Deterministic (fixed seeds).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from navfuse.gnss.walk import SharedWalk  # noqa: E402
from navfuse.sim.receiver import circle_receiver, white_receiver  # noqa: E402

SHARED_CASES = [(2.0, 0.3, 240.0), (1.0, 1.0, 240.0), (1.0, 2.0, 240.0), (0.5, 0.3, 240.0), (1.0, 0.3, 70.0),
                (2.0, 2.0, 70.0), (2.0, 2.8, 60.0)]  # (sigma_b m, white m, duration s)


def read_once(t, p, v) -> float:
    walk = SharedWalk(240.0, 2.0, 8.0, 60.0, every=len(t))
    for k in range(len(t)):
        walk.add(t[k], p[k], v[k], True)
    return walk.variance


def white(draws: int, outliers: bool, seed: int) -> dict:
    rng, excess = np.random.default_rng(seed), []
    for _ in range(draws):
        w_m, s = float(rng.uniform(0.05, 3.0)), int(rng.integers(0, 10 ** 6))
        excess.append((read_once(*white_receiver(w_m, s, outliers)) - 0.05) / w_m ** 2)
    e = np.array(excess)
    return {"draws": draws, "outliers": outliers, "false_readings": int(np.sum(e > 0.01)),
            "max_excess_over_w2": round(float(e.max()), 4)}


def shared(sigma_b: float, white_m: float, duration_s: float) -> dict:
    sig = [math.sqrt(read_once(*circle_receiver(duration_s=duration_s, sigma_b=sigma_b, white_m=white_m, seed=s)))
           for s in range(12)]
    return {"sigma_b_m": sigma_b, "white_m": white_m, "duration_s": duration_s,
            "read_median_m": round(float(np.median(sig)), 3), "read_min_m": round(min(sig), 3),
            "read_max_m": round(max(sig), 3), "read_zero": int(sum(x == 0.0 for x in sig))}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--draws", type=int, default=2000)
    ap.add_argument("--json")
    a = ap.parse_args()
    out = {"command": "python tools/bench_walk.py " + " ".join(sys.argv[1:]),
           "white": [white(a.draws, False, 7), white(a.draws, True, 11)],
           "shared": [shared(*c) for c in SHARED_CASES]}
    for w in out["white"]:
        print(f"white{' + outliers' if w['outliers'] else ''}: {w['false_readings']} of {w['draws']} read as shared "
              f"error, the largest {w['max_excess_over_w2']} w^2", flush=True)
    for c in out["shared"]:
        print(f"shared {c['sigma_b_m']} m beside white {c['white_m']} m over {c['duration_s']:.0f} s: read "
              f"{c['read_median_m']} m ({c['read_min_m']}-{c['read_max_m']}, {c['read_zero']} of 12 zero)", flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
