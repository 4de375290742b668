"""``navfuse demo --out DIR``: the whole chain on the bundled default."""
from __future__ import annotations

import json
from pathlib import Path

from navfuse.apps.common import BUNDLED_LOG
from navfuse.apps.replay import print_replay, replay
from navfuse.ar.run_overlay import overlay_run
from navfuse.console import UsageError, examples, interactive, number, output_dir
from navfuse.fusion.config import NavigatorConfig
from navfuse.gnss.attacks import parse_spec
from navfuse.io.frames import read_frames_csv
from navfuse.io.inspect import format_summary, summarize
from navfuse.report.build import build_report
from navfuse.sim.simulate import SimConfig, simulate
from navfuse.terrain.world import load_world


def demo_spoof(duration_s: float) -> tuple[str, str]:
    """A 2 m/s ramp over the middle half of the flight, then a denial to the end (240 s: 60-180, 180-240)."""
    q = duration_s / 4.0
    return f"ramp:start={q:g},dur={2 * q:g},rate=2", f"denial:start={3 * q:g},dur={q:g}"


def command(args) -> int:
    """The whole chain on the bundled default.

    1. The bundled real PX4 log: inspect and replay (what a user's own log gets).
    2. A simulated flight (240 s by default) over the bundled world, camera at 2 Hz on the gimbal
       programme (nadir 60 s, oblique 30 s, target tracking 30 s): both front ends are used.
    3. The same flight replayed three times under a 2 m/s GNSS ramp (the middle
       half) then a denial (the last quarter): navfuse with the camera fixes and
       the integrity monitor, the EKF baseline, and the GNSS alone.
    4. The comparison report against the simulator's truth.

    A demo that fails or is interrupted leaves no directory it made.
    """
    with output_dir(args.out) as out:
        out.mkdir(parents=True, exist_ok=True)
        return _demo(out, args)


def _demo(out: Path, args) -> int:
    if not BUNDLED_LOG.is_file():
        raise UsageError(f"{BUNDLED_LOG}: the bundled sample log is missing (is this a full checkout?)")
    summary = summarize(str(BUNDLED_LOG))
    (out / "inspect.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "summary.txt").write_text(format_summary(summary) + "\n")
    print(format_summary(summary))
    print_replay(replay(str(BUNDLED_LOG), str(out / "real_run")), out / "real_run")
    spoof = demo_spoof(args.duration)
    print(f"\nsimulating {args.duration:.0f} s over the bundled Swellendam world ...")
    # The gimbal programme (nadir, oblique, target tracking): both camera front ends get their views.
    s = simulate(SimConfig(duration_s=args.duration, gimbal="auto", seed=1), out / "sim", progress=interactive())
    print(f"  {s['distance_m'] / 1000:.1f} km, {s['frames']} frames in {s['timings']['total_s']:.0f} s")
    sim = out / "sim"
    frames, _ = read_frames_csv(sim)
    world = load_world(sim)
    attacks = [parse_spec(x) for x in spoof]
    runs = {}
    for name, kw in (("navfuse", dict(config=NavigatorConfig(integrity=True), frames=frames, world=world,
                                      frames_source=str(sim))),
                     ("ekf", dict(estimator="ekf")), ("gnss_only", dict(estimator="gnss"))):
        print(f"replaying with {name} under {' then '.join(spoof)} ...")
        runs[name] = replay(str(sim / "flight.tlog"), str(out / name), attacks=attacks, **kw)

    print("drawing the overlay video of the navfuse run ...")
    ov = overlay_run(out / "navfuse", out / "overlay.mp4", n_stills=4, progress=interactive(),
                     klv_out=str(out / "overlay.klv"))
    stills = [(f"AR overlay with navfuse's pose, frame at t = {st['t']:.1f} s: route (current leg green), "
               f"target beacons, arrows to targets off screen, 95 % uncertainty ellipses, HUD", st["path"])
              for st in ov["stills"]]
    build_report(out / "navfuse", out, str(sim / "truth.csv"), (out / "ekf", out / "gnss_only"), stills)
    print("\nheadline (horizontal error against the simulator's truth):")
    print(f"  {'run':<10} {'whole flight RMSE':>18} {'ramp window RMSE / max':>24} {'denial window RMSE / max':>26}")
    for name, r in runs.items():
        w = r["attacks"]
        print(f"  {name:<10} {r['truth']['horizontal_rmse_m']:>16.1f} m "
              f"{w[0]['rmse_in_window_m']:>14.1f} / {w[0]['max_error_in_window_m']:.1f} m "
              f"{w[1]['rmse_in_window_m']:>16.1f} / {w[1]['max_error_in_window_m']:.1f} m")
    conf = _first_event(out / "navfuse", "spoof_confirmed")
    if conf:
        print(f"  navfuse confirmed the spoof at t = {conf['t']:.1f} s ({conf['detail']})")
    print(f"  overlay: {ov['video']} ({ov['frames']} frames, {ov['overlay_ms']['median']:.1f} ms per frame median), "
          f"MISB ST 0601 KLV of navfuse's pose: {ov['klv']}")
    print(f"\nwritten: {out / 'report.html'}, {out / 'report.json'}, {out / 'overlay.mp4'}, runs in {out}/")
    return 0


def _first_event(run_dir: Path, kind: str):
    for line in (run_dir / "events.jsonl").read_text().splitlines():
        e = json.loads(line)
        if e["kind"] == kind:
            return e
    return None


def add_parser(sub) -> None:
    sp = sub.add_parser("demo", help="the whole chain on the bundled default",
                        **examples('navfuse demo --out out/demo', 'navfuse demo --out out/demo --duration 120'))
    sp.add_argument("--out", required=True, help="output directory")
    sp.add_argument("--duration", type=number(float, 120), default=240.0, help="seconds of simulated flight (default 240)")
    sp.set_defaults(func=command)
