#!/usr/bin/env python3
"""Detection delay against false-alarm rate for GNSS carry-off (ramp) spoofing on KITTI.

For each gate level ``alpha`` (the monitor's per-fix false-rejection
probability): a clean run gives the false-alarm figures (fixes rejected /
fixes judged; ``spoof_suspected`` episodes per hour), and ramp attacks of
every rate (0.1 to 5 m/s) from several onsets, each with a seeded bearing,
give the detection delay (first ``spoof_suspected`` or ``spoof_confirmed``
after the onset; none within the 60 s window counts as missed).

    .venv/bin/python tools/bench_spoof_roc.py --json docs/bench_spoof_roc.json --plot docs/spoof_roc.png

Runs use both cores (one process per run). Deterministic for a given ``--seed``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from multiprocessing import Pool

import numpy as np

ALPHAS = (1e-2, 1e-3, 1e-4, 1e-5, 1e-6)
RATES = (0.1, 0.25, 0.5, 1.0, 2.0, 5.0)
ONSETS = (120.0, 200.0, 280.0)
DUR_S = 60.0

_DS = None


def _ds():
    global _DS
    if _DS is None:
        from navfuse.io.datasets import read_kitti

        _DS = read_kitti()
    return _DS


def _nav(alpha: float):
    from navfuse.bench.kitti import kitti_config
    from navfuse.fusion.navigator import Navigator

    cfg = kitti_config()
    cfg.integrity = True
    cfg.monitor.alpha = alpha
    return Navigator(cfg, frame=_ds().frame)


def clean_job(alpha: float) -> dict:
    nav = _nav(alpha)
    for rec in _ds().stream():
        nav.step(rec)
    m = nav.integrity_stats
    hours = (_ds().gnss[-1].t - _ds().gnss[0].t) / 3600.0
    episodes = sum(1 for e in nav.events if e["kind"] == "spoof_suspected")
    return {"alpha": alpha, "false_rejection_rate": round(len(nav.rejected_fixes) / max(m["fixes"], 1), 4),
            "false_alarms_per_hour": round(episodes / hours, 2)}


def attack_job(job: tuple) -> dict:
    from navfuse.bench.spoof import detection
    from navfuse.gnss.attacks import apply_attacks, parse_spec

    alpha, rate, onset, bearing = job
    ds = _ds()
    spec = f"ramp:start={onset},dur={DUR_S},rate={rate},bearing={bearing:.0f}"
    attack = parse_spec(spec)
    t0 = ds.stream_start()
    nav = _nav(alpha)
    for rec in apply_attacks(ds.stream(), [attack], t0):
        nav.step(rec)
    det = detection(nav.events, attack, t0 + attack.start_s, t0 + attack.end_s)
    return {"alpha": alpha, "rate_mps": rate, "spec": spec,
            "detect_delay_s": None if det is None else round(det - t0 - attack.start_s, 2)}


def summarise(clean: list[dict], attacks: list[dict]) -> list[dict]:
    rows = []
    for c in clean:
        row = dict(c)
        for r in RATES:
            d = [a["detect_delay_s"] for a in attacks if a["alpha"] == c["alpha"] and a["rate_mps"] == r]
            hit = [x for x in d if x is not None]
            row[f"{r:g}"] = {"detected": f"{len(hit)}/{len(d)}",
                             "median_delay_s": round(float(np.median(hit)), 2) if hit else None}
        rows.append(row)
    return rows


def table(rows: list[dict]) -> str:
    head = "| alpha | false rejections | false alarms / h | " + " | ".join(f"{r:g} m/s" for r in RATES) + " |"
    lines = [head, "|" + "---|" * (3 + len(RATES))]
    for row in rows:
        cells = []
        for r in RATES:
            c = row[f"{r:g}"]
            cells.append(f"{c['detected']}, {c['median_delay_s']:.1f} s" if c["median_delay_s"] is not None
                         else f"{c['detected']}")
        lines.append(f"| {row['alpha']:g} | {100 * row['false_rejection_rate']:.1f} % | "
                     f"{row['false_alarms_per_hour']:.1f} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(rows: list[dict], path: str) -> None:
    """Per ramp rate: the fraction detected and the median delay, against the gate level (its clean false
    rejections written on top)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    alphas = [r["alpha"] for r in rows]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4.2), sharex=True)
    for rate in RATES:
        cells = [r[f"{rate:g}"] for r in rows]
        frac = [int(c["detected"].split("/")[0]) / int(c["detected"].split("/")[1]) for c in cells]
        delay = [np.nan if c["median_delay_s"] is None else c["median_delay_s"] for c in cells]
        ax1.plot(alphas, frac, "o-", label=f"{rate:g} m/s")
        ax2.plot(alphas, delay, "o-", label=f"{rate:g} m/s")
    for ax in (ax1, ax2):
        ax.set_xscale("log")
        ax.set_xlabel("gate level alpha (per-fix false-rejection probability)")
        ax.grid(True, alpha=0.3)
    ax1.set_ylabel(f"ramps detected within {DUR_S:.0f} s (fraction)")
    ax2.set_ylabel("median detection delay of those detected (s)")
    top = ax1.secondary_xaxis("top")
    top.set_xticks(alphas)
    top.set_xticklabels([f"{100 * r['false_rejection_rate']:.1f} %" for r in rows], fontsize=7)
    top.set_xlabel("clean-run false rejections", fontsize=8)
    ax1.legend(title="ramp rate", fontsize=8)
    fig.suptitle("KITTI, 1 Hz GPS, no camera: carry-off (ramp) detection against the gate level")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--plot", help="write the ROC plot (PNG) here")
    ap.add_argument("--seed", type=int, default=0, help="seed of the bearings")
    ap.add_argument("--alphas", type=float, nargs="+", default=list(ALPHAS))
    ap.add_argument("--replot", metavar="JSON", help="only draw --plot from an earlier --json")
    args = ap.parse_args(argv)
    if args.replot:
        with open(args.replot) as f:
            rows = json.load(f)["rows"]
        print(table(rows))
        if args.plot:
            plot(rows, args.plot)
        return 0
    rng = np.random.default_rng(args.seed)
    bearings = {onset: float(rng.uniform(0.0, 360.0)) for onset in ONSETS}
    jobs = [(a, r, o, bearings[o]) for a in args.alphas for r in RATES for o in ONSETS]
    quiet = not sys.stderr.isatty() or os.environ.get("CI")
    with Pool(2) as pool:
        clean = pool.map(clean_job, args.alphas)
        attacks = []
        for i, res in enumerate(pool.imap(attack_job, jobs)):
            attacks.append(res)
            if not quiet:
                print(f"\r  {i + 1}/{len(jobs)} attack runs", end="", file=sys.stderr)
        if not quiet:
            print(file=sys.stderr)
    rows = summarise(clean, attacks)
    print(table(rows))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"onsets_s": ONSETS, "bearings_deg": bearings, "dur_s": DUR_S, "rows": rows, "runs": attacks},
                      f, indent=1)
    if args.plot:
        plot(rows, args.plot)
    return 0


if __name__ == "__main__":
    sys.exit(main())
