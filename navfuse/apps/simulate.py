"""``navfuse simulate``: a flight over a real world, as a MAVLink log with frames and truth."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from navfuse.console import UsageError, examples, interactive, number, output_dir
from navfuse.io.route import RouteError
from navfuse.sim.camera import CameraModel
from navfuse.sim.simulate import SimConfig, SimError, simulate
from navfuse.terrain.dem import TerrainError


def command(args) -> int:
    try:
        width, height = (int(x) for x in args.size.lower().split("x"))
    except ValueError:
        raise UsageError(f"--size must be WIDTHxHEIGHT, e.g. 640x480, not {args.size!r}") from None
    if not (16 <= width <= 8192 and 16 <= height <= 8192):
        raise UsageError(f"--size {args.size}: expected each side from 16 to 8192 pixels")
    cfg = SimConfig(world=args.world, route=args.route, targets=args.targets, vehicle=args.vehicle,
                    imu_grade=args.imu_grade, duration_s=args.duration, seed=args.seed, gimbal=args.gimbal,
                    frames=not args.no_frames,
                    camera=CameraModel(width, height, args.hfov, args.fps))
    if args.motion_blur:
        cfg.look = replace(cfg.look, motion_blur=True)
    try:
        with output_dir(args.out):  # a simulation that fails leaves no directory it made
            s = simulate(cfg, args.out, progress=interactive())
    except (SimError, RouteError, TerrainError, ValueError) as e:
        raise UsageError(str(e)) from None
    out = Path(args.out)
    print(f"simulated {args.duration:.0f} s of {args.vehicle} flight over {s['world']['name']}: "
          f"{s['distance_m'] / 1000:.1f} km, {s['frames']} frames, "
          f"{s['height_above_truth_terrain_m']['min']:.0f}-{s['height_above_truth_terrain_m']['max']:.0f} m "
          f"above the terrain, in {s['timings']['total_s']:.1f} s")
    frames = f"{out / 'frames.csv'}, {out / 'frames'}/, " if not args.no_frames else ""
    print(f"written: {out / 'flight.tlog'}, {out / 'truth.csv'}, {frames}{out / 'world.json'}")
    return 0


def add_parser(sub) -> None:
    sp = sub.add_parser("simulate", help="a flight over a real world, as a MAVLink log with frames and truth",
                        **examples('navfuse simulate --out out/sim --duration 120', 'navfuse simulate --out out/quad --vehicle multirotor --gimbal nadir --fps 4 --seed 3'))
    sp.add_argument("--world", help="directory with world.json (default: the bundled Swellendam world)")
    sp.add_argument("--route", help="QGC .plan, QGC WPL 110 or JSON waypoints (default: the world's route)")
    sp.add_argument("--targets", help="GeoJSON points (default: the world's targets)")
    sp.add_argument("--vehicle", choices=["fixedwing", "multirotor"], default="fixedwing",
                    help="airframe and its flight dynamics (default fixedwing)")
    sp.add_argument("--imu-grade", default="consumer", help="perfect, consumer, industrial or tactical (default consumer)")
    sp.add_argument("--duration", type=number(float, 1, lo_open=True), default=600.0, help="seconds of flight (default 600)")
    sp.add_argument("--seed", type=int, default=1, help="seed of every noise and error (default 1)")
    sp.add_argument("--gimbal", default="auto", help="auto, nadir, oblique, track, or nadir:60,oblique:30,... (default auto)")
    sp.add_argument("--fps", type=number(float, 0, 120, lo_open=True), default=2.0, help="camera frames per second (default 2)")
    sp.add_argument("--size", default="640x480", help="frame size WIDTHxHEIGHT (default 640x480)")
    sp.add_argument("--hfov", type=number(float, 1, 170), default=60.0, help="horizontal field of view, degrees (default 60)")
    sp.add_argument("--motion-blur", action="store_true", help="blur frames along their image motion")
    sp.add_argument("--no-frames", action="store_true", help="sensors and truth only")
    sp.add_argument("--out", default="sim-out", help="output directory (default ./sim-out)")
    sp.set_defaults(func=command)
