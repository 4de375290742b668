"""``navfuse bench NAME``: the benchmarks on real data, one subcommand each with its own options.

Every benchmark prints its result as JSON (and writes it to ``--json FILE``);
the measurement itself lives in :mod:`navfuse.bench` (pure of the command line).
"""
from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path

from navfuse.apps.common import attacks_of, world_or_none
from navfuse.bench.ar import run_ar_klv
from navfuse.bench.ar_sim import run_ar_sim
from navfuse.bench.integrity import FlightsConfig, run_integrity, table
from navfuse.bench.kitti import run_kitti, run_kitti_spoof
from navfuse.bench.quadrotor import run_quadrotor
from navfuse.bench.real import OFFSETS_M, PRIOR_SIGMA, TURN_DEG, RealDataError, run_brighton, run_video, sets_present
from navfuse.bench.register import run_register_bench
from navfuse.bench.render import run as run_render_bench
from navfuse.bench.sim_guard import run_sim_benches
from navfuse.console import UsageError, examples, interactive, number, numbers


def kitti(args) -> dict:
    if not args.spoof:
        return run_kitti(args.gps_every)
    attacks_of(args.spoof)  # a malformed spec fails before minutes of work
    if args.gps_every != 1:
        raise UsageError("bench kitti --spoof scores 1 Hz GPS (the issue's setting): drop --gps-every")

    def show(a):
        if interactive():
            d = "not detected" if a["detect_delay_s"] is None else f"detected after {a['detect_delay_s']:.1f} s"
            print(f"  {a['spec']}: {d}, max error in window {a['max_error_in_window_m']:.1f} m "
                  f"(dead reckoning {a['dr_max_error_in_window_m']:.1f} m)", file=sys.stderr)

    return run_kitti_spoof(args.spoof, progress=show)


def register(args) -> dict:
    def show(cell):
        if interactive():
            print(f"  {cell['image']:<10} {cell['photometric']:<8} sigma {cell['sigma']:>2} "
                  f"{cell['method']:<12} mce {cell['mce_px']:.4f} px success {cell['success']:.2f} "
                  f"{cell['time_ms']:.0f} ms", file=sys.stderr)

    return run_register_bench(trials=args.trials, progress=show)


def render(args) -> dict:
    return run_render_bench(trials=args.trials, seed=args.seed, world=world_or_none(args.world),
                            progress=interactive())


def ar(args) -> dict:
    if not os.path.isfile(args.klv):
        raise UsageError(f"{args.klv}: no such file")
    result = run_ar_klv(args.klv)
    if not args.no_sim:
        work = args.work or tempfile.mkdtemp(prefix="navfuse-bench-ar-")
        result.update(run_ar_sim(work, args.duration))
        result["sim_work_dir"] = str(work)
    return result


def quadrotor(args) -> dict:
    return run_quadrotor(args.gt, args.imu, args.deny_after)


def real(args) -> dict:
    if args.turn[0] > args.turn[1]:
        raise UsageError(f"--turn {args.turn[0]:g},{args.turn[1]:g}: the first angle must not exceed the second")
    if not args.data or not Path(args.data).is_dir():
        raise UsageError(f"--data {args.data}: not a directory (the layout of ../shared/data/real)")

    def show(row):
        if interactive():
            what = f"{row['error_h_m']:.2f} m off" if row["accepted"] else f"refused: {row['reason']}"
            print(f"  {row['file']} {row['offset_m']:g} m seed {row['seed']}: {what} ({row['ms']:.0f} ms)",
                  file=sys.stderr)

    def show_video(row):
        if interactive():
            print(f"  video {row['t_s']:.1f} s: {'fixed' if row['fixed'] else 'not fixed'} (ncc {row['ncc']:.2f} "
                  f"against {row['elsewhere']:.2f} elsewhere, {row['ms']:.0f} ms)", file=sys.stderr)

    def show_sim(name):
        if interactive():
            print(f"  simulated: bench {name} ...", file=sys.stderr)

    try:
        sets, skipped = sets_present(Path(args.data), video=not args.no_video)
        out: dict = {}
        if "photos" in sets:
            out.update(run_brighton(Path(args.data), seeds=args.seeds, progress=show, offsets=args.offsets,
                                    turn_deg=args.turn, prior_sigma=args.prior_sigma))
        if "video" in sets:
            out.update(run_video(Path(args.data), progress=show_video))
    except RealDataError as exc:
        raise UsageError(str(exc)) from None
    for name, why in skipped.items():
        print(f"navfuse bench real: {name} skipped: {why}", file=sys.stderr)
    if args.no_sim:
        skipped["sim"] = "left out (--no-sim)"
    else:
        out.update(run_sim_benches(args.work or tempfile.mkdtemp(prefix="navfuse-bench-real-"), show_sim))
    out["skipped"] = skipped
    return out


def integrity(args) -> dict:
    logs = Path(args.logs) if args.logs else None
    quad = Path(args.quadrotor) if args.quadrotor else None
    for what, p in (("--logs", logs), ("--quadrotor", quad)):
        if p is not None and not p.is_dir():
            raise UsageError(f"{what} {p}: not a directory")

    def show(name, family, fig):
        if interactive():
            bad = [k for k, ok in fig["verdicts"].items() if not ok]
            print(f"  {name} {fig.get('spec', family)}: {'FAILED ' + ', '.join(bad) if bad else 'ok'}",
                  file=sys.stderr)

    flights = None
    if args.flights:
        if args.turku and not Path(args.turku).is_dir():
            raise UsageError(f"--turku {args.turku}: not a directory")
        flights = FlightsConfig(Path(args.flights), args.turku, args.seeds, args.frame_step)
    result = run_integrity(logs, kitti=not args.no_kitti, quadrotor_dir=quad, only=args.only, progress=show,
                           flights=flights)
    if not result["cases"] and not result["flights"]:
        looked = [f"logs {logs or '(../shared/data/logs not found)'}", f"quadrotor {quad or '(not found)'}",
                  "KITTI left out" if args.no_kitti else "KITTI", f"flights {args.flights or '(no --flights)'}"]
        raise UsageError(f"nothing to benchmark: {', '.join(looked)}" + (f", --only {args.only!r}" if args.only else "")
                         + _refused_text(result["refused"]))
    if args.table:
        Path(args.table).write_text(table(result) + "\n")
    return result


def _refused_text(refused: list, n: int = 3) -> str:
    """``"; refused: a: why; b: why (and 4 more)"`` of the inputs the corpus could not use, or ""."""
    if not refused:
        return ""
    more = f" (and {len(refused) - n} more)" if len(refused) > n else ""
    return "; refused: " + "; ".join(f"{r['input']}: {r['reason']}" for r in refused[:n]) + more


def command(args) -> int:
    result = args.bench(args)
    text = json.dumps(result, indent=2)
    if args.json:
        Path(args.json).write_text(text + "\n")
    print(text)
    return 0


def _shared(sub: str):
    """``../shared/data/SUB`` (or under $NAVFUSE_SHARED_DATA) when it exists, else None."""
    root = Path(os.environ.get("NAVFUSE_SHARED_DATA", Path(__file__).resolve().parents[2].parent / "shared" / "data"))
    p = root / sub
    return str(p) if p.is_dir() else None


def add_parser(sub) -> None:
    sp = sub.add_parser("bench", help="benchmarks on real data (kitti, integrity, quadrotor, real, ar, register, render)",
                        **examples("navfuse bench kitti --json kitti.json", "navfuse bench integrity --no-kitti",
                                   "navfuse bench NAME --help   # each benchmark's own options"))
    benches = sp.add_subparsers(dest="what", required=True, metavar="NAME")

    def bench(name: str, run, help_text: str, *example_args: str):
        b = benches.add_parser(name, help=help_text,
                               **examples(*(f"navfuse bench {name} {a}".rstrip() for a in example_args)))
        b.add_argument("--json", help="write the result here too")
        b.set_defaults(func=command, bench=run)
        return b

    b = bench("kitti", kitti, "real KITTI IMU + GPS from the gtsam wheel: online accuracy, GNSS integrity", "",
              "--gps-every 10", "--spoof step:start=60,north=50 --spoof ramp:start=60,rate=2")
    b.add_argument("--gps-every", type=number(int, 1), default=1, help="use 1 GPS fix in N, the others held out (default 1)")
    b.add_argument("--spoof", action="append", metavar="SPEC", help="spoof scenario to score (repeatable)")
    b = bench("real", real, "real photos located against a real map, scored against structure from motion",
              "", "--data ../shared/data/real --seeds 1 --no-sim --json real.json")
    b.add_argument("--data", default=_shared("real"), help="directory with brighton_beach/ (default: ../shared/data/real)")
    b.add_argument("--seeds", type=number(int, 1), default=2, help="priors per offset per photo (default 2)")
    b.add_argument("--offsets", type=numbers(lo=0.0), default=OFFSETS_M, metavar="M[,M...]",
                   help="the priors' distances from the truth (default 5,10,20,30)")
    b.add_argument("--turn", type=numbers((2, 2), lo=0.0), default=TURN_DEG, metavar="FROM,TO",
                   help="the priors' attitude turned by a uniform angle in this range, deg (default 1,5)")
    b.add_argument("--prior-sigma", type=numbers((2, 2), lo=0.0, lo_open=True), default=PRIOR_SIGMA,
                   metavar="H_M,ANG_DEG", help="the sigmas the priors are given with (default 30,5)")
    b.add_argument("--no-video", action="store_true", help="leave the real video out")
    b.add_argument("--no-sim", action="store_true", help="leave out the simulated benches run beside the real data "
                                                         "(register, render, camera fixes end to end: 10-15 min)")
    b.add_argument("--work", help="directory for the simulated flight of the camera fixes (default: a temp dir)")
    b = bench("integrity", integrity, "the honesty corpus: every log, KITTI, the quadrotor paths x every attack",
              "--no-kitti --table integrity.md", "--only px4 --json px4.json", "--flights out/flights --seeds 1")
    b.add_argument("--logs", default=_shared("logs"), help="directory of logs (default: ../shared/data/logs)")
    b.add_argument("--quadrotor", default=_shared("imu/quadrotor_rtk"),
                   help="directory of quadrotor *_GT.csv / *_IMU_N.csv (default: ../shared/data/imu/quadrotor_rtk)")
    b.add_argument("--no-kitti", action="store_true", help="leave KITTI out")
    b.add_argument("--only", metavar="TEXT", help="only the inputs whose name contains TEXT")
    b.add_argument("--flights", metavar="DIR", help="also simulated flights with camera frames, simulated into and "
                                                     "replayed under DIR (default: none)")
    b.add_argument("--turku", default=_shared("world/turku"),
                   help="Turku tiles for a flight over them (default: ../shared/data/world/turku)")
    b.add_argument("--seeds", type=number(int, 1), default=3, help="flights per world (default 3)")
    b.add_argument("--frame-step", type=number(int, 1), default=2, help="register every Nth frame of a flight (default 2)")
    b.add_argument("--table", metavar="FILE", help="write the Markdown table here")
    b = bench("quadrotor", quadrotor, "a real quadrotor flight with RTK truth, GNSS denied",
              "--gt PATH_GT.csv --imu PATH_IMU_1.csv --deny-after 20")
    b.add_argument("--gt", required=True, help="truth CSV")
    b.add_argument("--imu", required=True, help="IMU CSV")
    b.add_argument("--deny-after", type=number(float, 0), default=None, metavar="S", help="GNSS denied after S seconds")
    b = bench("ar", ar, "the camera chain against real MISB KLV; the overlay on a simulated flight",
              "--klv ../shared/data/klv/FILE.klv --no-sim", "--klv out/demo/overlay.klv --duration 90")
    b.add_argument("--klv", required=True, help="MISB ST 0601 KLV file (frame centre and corners recomputed)")
    b.add_argument("--no-sim", action="store_true", help="the KLV check only, not the simulated flight")
    b.add_argument("--duration", type=number(float, 60), default=180.0, help="seconds of simulated flight (default 180)")
    b.add_argument("--work", help="directory for the simulated flight and its runs (default: a temp dir)")
    b = bench("register", register, "the thesis's registration protocol, 5 methods", "--trials 4")
    b.add_argument("--trials", type=number(int, 1), default=8, help="trials per cell (default 8)")
    b = bench("render", render, "the rendering front end over the mountains", "--trials 20 --seed 1")
    b.add_argument("--trials", type=number(int, 1), default=100, help="poses (default 100)")
    b.add_argument("--seed", type=int, default=0, help="seed of the poses and prior errors (default 0)")
    b.add_argument("--world", help="world directory (default: the bundled Swellendam world)")
