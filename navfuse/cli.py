"""The ``navfuse`` command: a thin layer over the package (argument parsing, files, exit codes).

Exit codes: 0 success; 2 unusable input or a usage error (one line on stderr
naming the file and the problem, never a traceback).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Optional

from navfuse.io.mavlink import LogError

REPO_ROOT = Path(__file__).resolve().parents[1]
BUNDLED_LOG = REPO_ROOT / "logs" / "px4_octo_2015-06-11.px4log"


class UsageError(Exception):
    """A mistake in what the user asked for (the CLI prints it, exit 2)."""


def _interactive() -> bool:
    return sys.stderr.isatty() and not os.environ.get("CI")


@contextmanager
def _progress_bar(total_bytes: int, desc: str):
    """A byte-count progress bar on a terminal; nothing in CI or a pipe."""
    if not _interactive() or total_bytes <= 0:
        yield None
        return
    from tqdm import tqdm

    with tqdm(total=total_bytes, unit="B", unit_scale=True, desc=desc, leave=False) as bar:
        yield bar.update


def cmd_inspect(args) -> int:
    from navfuse.io.inspect import format_summary, summarize

    path = args.log
    size = os.path.getsize(path) if os.path.isfile(path) else 0
    with _progress_bar(size, "inspect") as progress:
        summary = summarize(path, progress=progress, sysid=args.sysid)
    if sum(m["count"] for m in summary["messages"].values()) == 0:
        raise LogError(path, f"no complete message found ({summary['skipped_bytes']} bytes, all skipped)")
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(format_summary(summary))
    _warn_damage(path, summary["warnings"], summary["skipped_bytes"])
    if summary["sensors"]["imu"] is None:
        print(f"navfuse: error: {path}: no IMU messages found; the log cannot be navigated", file=sys.stderr)
        return 2
    return 0


def _warn_damage(path: str, warnings: list, skipped_bytes: int) -> None:
    """Usable but damaged input: one line on stderr naming the file and what was skipped."""
    if skipped_bytes:
        damage = [w for w in warnings if "ends inside a message" in w or "damaged region" in w]
        print(f"navfuse: warning: {path}: {'; '.join(damage) or f'{skipped_bytes} bytes skipped'}", file=sys.stderr)


def cmd_replay(args) -> int:
    from navfuse.apps.replay import replay

    config = _run_config(args.config)
    attacks = _attacks(args.spoof) if args.spoof else None  # else the config's
    _video_as_frames(args)
    if args.fix_delay is not None:
        _check_fix_delay(args.fix_delay)
    frames, world = _frames_and_world(args)
    size = os.path.getsize(args.log) if os.path.isfile(args.log) else 0
    with _progress_bar(size, "replay") as progress:
        summary = replay(args.log, args.out, config, args.estimator, progress, args.config, attacks, frames, world,
                         frames_source=args.frames, fix_delay_s=args.fix_delay)
    _print_replay(summary, args.out)
    _warn_damage(args.log, summary["reader"]["warnings"], summary["reader"]["skipped_bytes"])
    return 0


def _run_config(path: Optional[str]):
    """``--config FILE`` as a RunConfig (defaults without one); a mistake in it is a UsageError."""
    from navfuse.config import ConfigError
    from navfuse.pipeline.config import load_run_config

    try:
        return load_run_config(path)
    except ConfigError as e:
        raise UsageError(str(e)) from None


def _attacks(specs) -> list:
    """``--spoof SPEC``s parsed; a malformed one is a UsageError."""
    from navfuse.gnss.attacks import SpecError, parse_spec

    try:
        return [parse_spec(s) for s in specs or []]
    except SpecError as e:
        raise UsageError(str(e)) from None


def _video_as_frames(args) -> None:
    """``--video FILE`` is a frames source like ``--frames`` (its camera data in the sidecar ``FILE.csv``)."""
    from navfuse.io.frames import VIDEO_SUFFIXES, is_video

    if getattr(args, "video", None):
        if not is_video(args.video):
            raise UsageError(f"--video {args.video}: expected a video file ({', '.join(VIDEO_SUFFIXES)})")
        args.frames = args.video


def _check_fix_delay(delay_s: float) -> None:
    if not (0.0 <= delay_s <= 5.0):  # the anchored keyframe must still be in the smoothing window then
        raise UsageError(f"--fix-delay {delay_s:g}: expected seconds from 0 to 5")


def _frames_and_world(args):
    """``--frames DIR`` (a frames.csv) or ``--video FILE``, and ``--world DIR``; the world defaults to the
    frames' directory."""
    if not args.frames:
        if args.world:
            raise UsageError("--world is used with --frames or --video (the frames to register against it)")
        return None, None
    from navfuse.io.frames import FramesError, read_frames
    from navfuse.terrain.world import load_world
    from navfuse.terrain.dem import TerrainError

    try:
        frames, warnings = read_frames(args.frames)
        fdir = Path(args.frames) if Path(args.frames).is_dir() else Path(args.frames).parent
        world = load_world(args.world or fdir)
    except (FramesError, TerrainError) as e:
        raise UsageError(str(e)) from None
    for w in warnings[:5]:
        print(f"navfuse: warning: {w}", file=sys.stderr)
    return frames, world


def _world_or_none(path):
    """The world at ``path`` (None: the bundled default), a user's mistake as a UsageError."""
    from navfuse.terrain.world import load_world
    from navfuse.terrain.dem import TerrainError

    try:
        return load_world(path)
    except TerrainError as e:
        raise UsageError(str(e)) from None


def _print_replay(summary: dict, out) -> None:
    print(f"{summary['log']}: {summary['duration_s']:.1f} s in {summary['wall_s']:.1f} s "
          f"({summary['realtime_factor']}x real time), estimator {summary['estimator']}")
    for key, label in (("truth", "truth"), ("vs_onboard_estimate", "onboard estimate")):
        m = summary.get(key)
        if m:
            print(f"  horizontal error vs {label} ({m['source']}): RMSE {m['horizontal_rmse_m']:.2f} m, "
                  f"median {m['horizontal_median_m']:.2f} m, max {m['horizontal_max_m']:.2f} m")
    vf = summary.get("visual_fixes")
    if vf:
        print(f"  visual fixes: {vf['fixes']} of {vf['frames']} frames; "
              + ", ".join(f"{k} x{n}" for k, n in sorted(vf["reasons"].items(), key=lambda kv: -kv[1])[:4]))
    for a in summary.get("attacks", []):
        extra = ""
        if "max_error_in_window_m" in a:
            extra = f": max error in the window {a['max_error_in_window_m']:.1f} m"
        print(f"  attack {a['spec']} from t = {a['start_t']:.1f} to {a['end_t']:.1f} s{extra}")
    for w in summary["reader"]["warnings"]:
        print(f"  warning: {w}")
    if summary["events"]:
        print("  events: " + ", ".join(f"{k} x{n}" for k, n in sorted(summary["events"].items())))
    print(f"  run directory: {out}")


def cmd_bench(args) -> int:
    if args.what == "kitti":
        from navfuse.bench.kitti import run_kitti

        if args.spoof:
            from navfuse.bench.kitti import run_kitti_spoof

            _attacks(args.spoof)  # a malformed spec fails before minutes of work
            if args.gps_every != 1:
                raise UsageError("bench kitti --spoof scores 1 Hz GPS (the issue's setting): drop --gps-every")

            def show(a):
                if _interactive():
                    d = "not detected" if a["detect_delay_s"] is None else f"detected after {a['detect_delay_s']:.1f} s"
                    print(f"  {a['spec']}: {d}, max error in window {a['max_error_in_window_m']:.1f} m "
                          f"(dead reckoning {a['dr_max_error_in_window_m']:.1f} m)", file=sys.stderr)

            result = run_kitti_spoof(args.spoof, progress=show)
        else:
            result = run_kitti(args.gps_every)
    elif args.what == "register":
        from navfuse.bench.register import run_register_bench

        def show(cell):
            if _interactive():
                print(f"  {cell['image']:<10} {cell['photometric']:<8} sigma {cell['sigma']:>2} "
                      f"{cell['method']:<12} mce {cell['mce_px']:.4f} px success {cell['success']:.2f} "
                      f"{cell['time_ms']:.0f} ms", file=sys.stderr)

        result = run_register_bench(trials=args.trials or 8, progress=show)
    elif args.what == "render":
        from navfuse.bench.render import run as run_render_bench

        result = run_render_bench(trials=args.trials or 100, seed=args.seed, world=_world_or_none(args.world),
                                  progress=_interactive())
    elif args.what == "ar":
        from navfuse.bench.ar import run_ar_klv

        if not args.klv:
            raise UsageError("bench ar needs --klv FILE (a MISB ST 0601 stream)")
        if not os.path.isfile(args.klv):
            raise UsageError(f"{args.klv}: no such file")
        result = run_ar_klv(args.klv)
        if not args.no_sim:
            import tempfile

            from navfuse.bench.ar_sim import run_ar_sim

            work = args.work or tempfile.mkdtemp(prefix="navfuse-bench-ar-")
            result.update(run_ar_sim(work, args.duration or 180.0))
            result["sim_work_dir"] = str(work)
    elif args.what == "quadrotor":
        from navfuse.bench.quadrotor import run_quadrotor

        if not args.gt or not args.imu:
            raise UsageError("bench quadrotor needs --gt GT.csv and --imu IMU.csv")
        result = run_quadrotor(args.gt, args.imu, args.deny_after)
    else:
        raise UsageError(f"unknown benchmark {args.what!r}")
    text = json.dumps(result, indent=2)
    if args.json:
        Path(args.json).write_text(text + "\n")
    print(text)
    return 0


def cmd_overlay(args) -> int:
    from navfuse.ar.run_overlay import OverlayError, overlay_run
    from navfuse.io.frames import FramesError
    from navfuse.report.runio import RunError
    from navfuse.io.route import RouteError
    from navfuse.terrain.dem import TerrainError

    try:
        result = overlay_run(args.run_dir, args.out, args.frames, args.stills, progress=_interactive(),
                             route_file=args.route, targets_file=args.targets, klv_out=args.klv_out)
    except (OverlayError, FramesError, TerrainError, RouteError, RunError) as e:
        raise UsageError(str(e)) from None
    print(f"{result['video']}: {result['frames']} frames, overlay {result['overlay_ms']['median']:.1f} ms median "
          f"per frame; primitives in {result['primitives']}; stills: {', '.join(st['path'] for st in result['stills'])}")
    return 0


def cmd_serve(args) -> int:
    import asyncio

    from navfuse.feed.server import ServeError, check_bind, serve
    from navfuse.io.live import is_live_url

    config = _run_config(args.config)
    if args.spoof:
        config.spoof = tuple(a.spec for a in _attacks(args.spoof))
    attacks = _attacks(config.spoof)
    try:
        check_bind(args.bind, args.token)
    except ServeError as e:
        raise UsageError(str(e)) from None
    live = is_live_url(args.source)
    if not live and not os.path.isfile(args.source):
        raise UsageError(f"{args.source}: no such file (SOURCE is a log, or a live link such as udpin:0.0.0.0:14550)")
    _video_as_frames(args)
    if args.klv_out and not args.frames:
        raise UsageError("--klv-out needs --frames or --video (one ST 0601 packet per camera frame)")
    if not (0.0 <= args.reorder_window <= 5.0):
        raise UsageError(f"--reorder-window {args.reorder_window:g}: expected seconds from 0 to 5")
    _check_fix_delay(args.fix_delay)
    config.fixes.delay_s = args.fix_delay
    frames = _frame_outputs(args, None if live else args.source, config)
    print(f"navfuse: overlay page http://{args.bind}:{args.port}/{'?token=...' if args.token else ''}, "
          f"feed ws://{args.bind}:{args.port}/feed; "
          f"{'live link ' + args.source if live else f'{args.speed:g}x real time'}"
          f"{', ODOMETRY to ' + args.mavlink_out if args.mavlink_out else ''}"
          f"{', KLV to ' + args.klv_out if args.klv_out else ''}; Ctrl-C stops", file=sys.stderr)
    try:
        stats = asyncio.run(serve(args.source, args.bind, args.port, args.speed, args.token, config, attacks,
                                  args.mavlink_out, exit_at_end=not args.forever, frames=frames,
                                  idle_timeout_s=args.idle_timeout, reorder_window_s=args.reorder_window))
    except (ServeError, OSError) as e:
        raise UsageError(f"serve: {e}") from None
    print(json.dumps(stats))
    return 0


def _frame_outputs(args, log: Optional[str], config):
    """``--frames``/``--world``/``--route``/``--targets``/``--klv-out`` of serve as a FrameOutputs (None: no frames)."""
    if not args.frames:
        if args.world:
            raise UsageError("--world is used with --frames or --video (the frames to register against it)")
        return None
    from navfuse.feed.frames import FrameOutputs, KlvSink
    from navfuse.io.frames import FramesError
    from navfuse.io.route import RouteError
    from navfuse.terrain.dem import TerrainError

    try:
        klv = KlvSink(args.klv_out) if args.klv_out else None
        return FrameOutputs.open(args.frames, args.world, args.route, args.targets, log, klv, config.fixes)
    except (FramesError, TerrainError, RouteError, ValueError, OSError) as e:
        raise UsageError(str(e)) from None


def cmd_report(args) -> int:
    from navfuse.report.build import build_report
    from navfuse.report.runio import RunError

    try:
        result = build_report(args.run_dir, args.out, args.truth, tuple(args.vs or ()))
    except RunError as e:
        raise UsageError(str(e)) from None
    print(f"reference: {result['reference']}")
    for r in result["runs"]:
        h = r.get("h_rmse")
        print(f"  {r['run']:<24} {r['estimator']:<8} horizontal RMSE "
              + (f"{h:.2f} m, CEP95 {r['cep95']:.2f} m" if h is not None else "-"))
    print(f"written: {Path(args.out) / 'report.html'}, {Path(args.out) / 'report.json'}")
    return 0


def cmd_simulate(args) -> int:
    from dataclasses import replace

    from navfuse.sim.camera import CameraModel
    from navfuse.io.route import RouteError
    from navfuse.sim.simulate import SimConfig, SimError, simulate
    from navfuse.terrain.dem import TerrainError

    try:
        width, height = (int(x) for x in args.size.lower().split("x"))
    except ValueError:
        raise UsageError(f"--size must be WIDTHxHEIGHT, e.g. 640x480, not {args.size!r}") from None
    cfg = SimConfig(world=args.world, route=args.route, targets=args.targets, vehicle=args.vehicle,
                    imu_grade=args.imu_grade, duration_s=args.duration, seed=args.seed, gimbal=args.gimbal,
                    frames=not args.no_frames,
                    camera=CameraModel(width, height, args.hfov, args.fps))
    if args.motion_blur:
        cfg.look = replace(cfg.look, motion_blur=True)
    try:
        s = simulate(cfg, args.out, progress=_interactive())
    except (SimError, RouteError, TerrainError, ValueError) as e:
        raise UsageError(str(e)) from None
    out = Path(args.out)
    print(f"simulated {args.duration:.0f} s of {args.vehicle} flight over {s['world']['name']}: "
          f"{s['distance_m'] / 1000:.1f} km, {s['frames']} frames, "
          f"{s['height_above_truth_terrain_m']['min']:.0f}-{s['height_above_truth_terrain_m']['max']:.0f} m "
          f"above the terrain, in {s['timings']['total_s']:.1f} s")
    print(f"written: {out / 'flight.tlog'}, {out / 'truth.csv'}, {out / 'frames.csv'}, {out / 'frames'}/, "
          f"{out / 'world.json'}")
    return 0


def demo_spoof(duration_s: float) -> tuple[str, str]:
    """A 2 m/s ramp over the middle half of the flight, then a denial to the end (240 s: 60-180, 180-240)."""
    q = duration_s / 4.0
    return f"ramp:start={q:g},dur={2 * q:g},rate=2", f"denial:start={3 * q:g},dur={q:g}"


def cmd_demo(args) -> int:
    """The whole chain on the bundled default.

    1. The bundled real PX4 log: inspect and replay (what a user's own log gets).
    2. A simulated flight (240 s by default) over the bundled world, camera at 2 Hz on the gimbal
       programme (nadir 60 s, oblique 30 s, target tracking 30 s): both front ends are used.
    3. The same flight replayed three times under a 2 m/s GNSS ramp (the middle
       half) then a denial (the last quarter): navfuse with the camera fixes and
       the integrity monitor, the EKF baseline, and the GNSS alone.
    4. The comparison report against the simulator's truth.
    """
    from navfuse.gnss.attacks import parse_spec
    from navfuse.io.frames import read_frames_csv
    from navfuse.io.inspect import format_summary, summarize
    from navfuse.apps.replay import replay
    from navfuse.report.build import build_report
    from navfuse.sim.simulate import SimConfig, simulate
    from navfuse.terrain.world import load_world
    from navfuse.fusion.config import NavigatorConfig

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if not BUNDLED_LOG.is_file():
        raise UsageError(f"{BUNDLED_LOG}: the bundled sample log is missing (is this a full checkout?)")
    summary = summarize(str(BUNDLED_LOG))
    (out / "inspect.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "summary.txt").write_text(format_summary(summary) + "\n")
    print(format_summary(summary))
    _print_replay(replay(str(BUNDLED_LOG), str(out / "real_run")), out / "real_run")
    if args.duration < 120:
        raise UsageError("--duration must be at least 120 s (the alignment takes about 30 s)")
    spoof = demo_spoof(args.duration)
    print(f"\nsimulating {args.duration:.0f} s over the bundled Swellendam world ...")
    # The gimbal programme (nadir, oblique, target tracking): both camera front ends get their views.
    s = simulate(SimConfig(duration_s=args.duration, gimbal="auto", seed=1), out / "sim", progress=_interactive())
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
    from navfuse.ar.run_overlay import overlay_run

    print("drawing the overlay video of the navfuse run ...")
    ov = overlay_run(out / "navfuse", out / "overlay.mp4", n_stills=4, progress=_interactive(),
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


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="navfuse", description="GPS-denied navigation and AR overlay for UAV ground stations")
    sub = p.add_subparsers(dest="command", required=True)

    sp = sub.add_parser("inspect", help="message types, rates, duration and sensors of a log")
    sp.add_argument("log", help=".tlog, DataFlash .bin/.log or PX4 .px4log")
    sp.add_argument("--json", action="store_true", help="print JSON instead of text")
    sp.add_argument("--sysid", type=int, default=None, help="vehicle system id in a multi-vehicle tlog")
    sp.set_defaults(func=cmd_inspect)

    sp = sub.add_parser("replay", help="run a log through the estimator into a run directory")
    sp.add_argument("log")
    sp.add_argument("--out", required=True, help="run directory to write")
    sp.add_argument("--estimator", choices=["navfuse", "ekf", "gnss"], default=None,
                    help="navfuse (default), the EKF baseline, or the GNSS fixes alone (default: the config's)")
    sp.add_argument("--config", help="JSON or TOML settings (a run's config.json reruns it; see README)")
    sp.add_argument("--spoof", action="append", metavar="SPEC",
                    help="spoof/jam scenario, e.g. ramp:start=200,dur=60,rate=1,bearing=90 (repeatable)")
    g = sp.add_mutually_exclusive_group()
    g.add_argument("--frames", help="directory with frames.csv (or the CSV): register each frame for a fix")
    g.add_argument("--video", metavar="FILE", help="a video whose frames to register; camera data per frame in the "
                                                   "sidecar FILE.csv (frames.csv's columns, 'frame' for 'file')")
    sp.add_argument("--fix-delay", type=float, default=None, metavar="S",
                    help="fuse each frame's fix S seconds (log time) after the frame, as serve does "
                         "(default: the config's fixes.delay_s, 0)")
    sp.add_argument("--world", help="world directory (world.json) for --frames; default: the frames' directory")
    sp.set_defaults(func=cmd_replay)

    sp = sub.add_parser("report", help="accuracy report (HTML + JSON) of a run directory")
    sp.add_argument("run_dir")
    sp.add_argument("--out", required=True)
    sp.add_argument("--truth", help="truth CSV (t,lat,lon,alt,...); default: the log's truth or onboard estimate")
    sp.add_argument("--vs", action="append", metavar="RUN_DIR", help="another run to compare (repeatable)")
    sp.set_defaults(func=cmd_report)

    sp = sub.add_parser("serve", help="a log replayed in real time, or a live MAVLink link, through the Navigator: "
                                      "a WebSocket feed and the browser overlay page")
    sp.add_argument("source", metavar="SOURCE", help="a log, or a live link as pymavlink names it (udpin:HOST:PORT)")
    g = sp.add_mutually_exclusive_group()
    g.add_argument("--frames", help="frames.csv or its directory: visual fixes, overlay primitives, the page's video")
    g.add_argument("--video", metavar="FILE", help="a video instead of --frames; camera data in the sidecar FILE.csv")
    sp.add_argument("--fix-delay", type=float, default=0.5, metavar="S",
                    help="register frames in a worker and fuse each fix S seconds (log time) after its frame, so "
                         "poses never wait on a registration; the poses are replay --fix-delay S's (default 0.5; "
                         "0: inline, as plain replay)")
    sp.add_argument("--world", help="world directory (default: the frames' directory)")
    sp.add_argument("--route", help="route file to draw (default: the world's, else the log's mission)")
    sp.add_argument("--targets", help="GeoJSON targets to draw (default: the world's)")
    sp.add_argument("--speed", type=float, default=1.0, help="times real time for a log (0: as fast as it goes)")
    sp.add_argument("--port", type=int, default=8765)
    sp.add_argument("--bind", default="127.0.0.1", help="address to listen on (other than loopback: needs --token)")
    sp.add_argument("--token", help="clients must connect with ?token=TOKEN")
    sp.add_argument("--mavlink-out", help="send ODOMETRY here, e.g. udpout:127.0.0.1:14550")
    sp.add_argument("--klv-out", help="one ST 0601 packet per frame: udp://HOST:PORT or a file")
    sp.add_argument("--config", help="JSON or TOML settings, as for replay")
    sp.add_argument("--spoof", action="append", metavar="SPEC", help="spoof scenario, as for replay")
    sp.add_argument("--idle-timeout", type=float, help="a live link ends after this many seconds of silence")
    sp.add_argument("--reorder-window", type=float, default=0.05, metavar="S",
                    help="a live link's records are put in time order over this window (s), which each waits "
                         "(default 0.05; 0: as they come)")
    sp.add_argument("--forever", action="store_true", help="keep serving after the source ends")
    sp.set_defaults(func=cmd_serve)

    sp = sub.add_parser("overlay", help="the augmented video of a replay run (route, targets, occlusion, HUD)")
    sp.add_argument("run_dir")
    sp.add_argument("--out", required=True, help="the MP4 to write (primitives .jsonl and PNG stills beside it)")
    sp.add_argument("--frames", help="frames.csv or its directory, or a video with its sidecar (default: the run's own)")
    sp.add_argument("--stills", type=int, default=4, help="PNG stills to write (default 4)")
    sp.add_argument("--route", help="QGC .plan, WPL 110 or JSON waypoints (default: the world's, else the log's)")
    sp.add_argument("--targets", help="GeoJSON targets (default: the world's)")
    sp.add_argument("--klv-out", help="also write one MISB ST 0601 KLV packet per frame to this file")
    sp.set_defaults(func=cmd_overlay)

    sp = sub.add_parser("bench", help="benchmarks on real data (kitti, quadrotor, ar, register, render)")
    sp.add_argument("what", choices=["kitti", "quadrotor", "ar", "register", "render"])
    sp.add_argument("--trials", type=int, default=None,
                    help="register: trials per cell (default 8); render: poses (default 100)")
    sp.add_argument("--seed", type=int, default=0, help="render: seed of the poses and prior errors")
    sp.add_argument("--world", help="render: world directory (default: the bundled Swellendam world)")
    sp.add_argument("--klv", help="ar: MISB ST 0601 KLV file (frame centre and corners recomputed)")
    sp.add_argument("--no-sim", action="store_true", help="ar: the KLV check only, not the simulated flight")
    sp.add_argument("--duration", type=float, default=None, help="ar: seconds of simulated flight (default 180)")
    sp.add_argument("--work", help="ar: directory for the simulated flight and its runs (default: a temp dir)")
    sp.add_argument("--gps-every", type=int, default=1, help="kitti: use 1 GPS fix in N")
    sp.add_argument("--spoof", action="append", help="kitti: spoof scenario (GNSS integrity issue)")
    sp.add_argument("--gt", help="quadrotor: truth CSV")
    sp.add_argument("--imu", help="quadrotor: IMU CSV")
    sp.add_argument("--deny-after", type=float, default=None, help="quadrotor: GNSS denied after S seconds")
    sp.add_argument("--json", help="write the result here too")
    sp.set_defaults(func=cmd_bench)

    sp = sub.add_parser("simulate", help="a flight over a real world, as a MAVLink log with frames and truth")
    sp.add_argument("--world", help="directory with world.json (default: the bundled Swellendam world)")
    sp.add_argument("--route", help="QGC .plan, QGC WPL 110 or JSON waypoints (default: the world's route)")
    sp.add_argument("--targets", help="GeoJSON points (default: the world's targets)")
    sp.add_argument("--vehicle", choices=["fixedwing", "multirotor"], default="fixedwing")
    sp.add_argument("--imu-grade", default="consumer", help="perfect, consumer, industrial or tactical")
    sp.add_argument("--duration", type=float, default=600.0, help="seconds of flight (default 600)")
    sp.add_argument("--seed", type=int, default=1)
    sp.add_argument("--gimbal", default="auto", help="auto, nadir, oblique, track, or nadir:60,oblique:30,...")
    sp.add_argument("--fps", type=float, default=2.0, help="camera frames per second (default 2)")
    sp.add_argument("--size", default="640x480", help="frame size WIDTHxHEIGHT")
    sp.add_argument("--hfov", type=float, default=60.0, help="horizontal field of view, degrees")
    sp.add_argument("--motion-blur", action="store_true", help="blur frames along their image motion")
    sp.add_argument("--no-frames", action="store_true", help="sensors and truth only")
    sp.add_argument("--out", default="sim-out", help="output directory (default ./sim-out)")
    sp.set_defaults(func=cmd_simulate)

    sp = sub.add_parser("demo", help="the whole chain on the bundled default")
    sp.add_argument("--out", required=True, help="output directory")
    sp.add_argument("--duration", type=float, default=240.0, help="seconds of simulated flight (default 240)")
    sp.set_defaults(func=cmd_demo)
    return p


def main(argv: Optional[list] = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (LogError, UsageError) as e:
        print(f"navfuse: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # an output directory we cannot write, a disk that is full
        where = f"{e.filename}: " if e.filename else ""
        print(f"navfuse: error: {where}{e.strerror or e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("navfuse: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
