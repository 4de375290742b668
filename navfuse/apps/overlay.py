"""``navfuse overlay RUN_DIR --out FILE.mp4``: the AR video of a run."""
from __future__ import annotations

from navfuse.ar.run_overlay import OverlayError, overlay_run
from navfuse.ar.ts_out import TsOutError
from navfuse.console import UsageError, examples, interactive, number
from navfuse.io.frames import FramesError
from navfuse.io.route import RouteError
from navfuse.report.runio import RunError
from navfuse.terrain.dem import TerrainError


def command(args) -> int:
    try:
        result = overlay_run(args.run_dir, args.out, args.frames, args.stills, progress=interactive(),
                             route_file=args.route, targets_file=args.targets, klv_out=args.klv_out,
                             ts_out=args.ts_out)
    except (OverlayError, FramesError, TerrainError, RouteError, RunError, TsOutError) as e:
        raise UsageError(str(e)) from None
    print(f"{result['video']}: {result['frames']} frames, overlay {result['overlay_ms']['median']:.1f} ms median "
          f"per frame; primitives in {result['primitives']}; stills: {', '.join(st['path'] for st in result['stills'])}")
    if result["ts"]:
        ts = result["ts"]
        print(f"{ts['target']}: STANAG 4609 MPEG-TS, {ts['frames']} frames ({ts['access_units']} pictures at "
              f"{ts['rate_hz']:g} Hz), {ts['klv_packets']} ST 0601 packets")
    return 0


def add_parser(sub) -> None:
    sp = sub.add_parser("overlay", help="the augmented video of a replay run (route, targets, occlusion, HUD)",
                        **examples('navfuse overlay out/run --out out/run/overlay.mp4', 'navfuse overlay out/run --out o.mp4 --klv-out o.klv --ts-out o.ts   # STANAG 4609 for QGIS FMV'))
    sp.add_argument("run_dir")
    sp.add_argument("--out", required=True, help="the MP4 to write (primitives .jsonl and PNG stills beside it)")
    sp.add_argument("--frames", help="frames.csv or its directory, or a video with its sidecar (default: the run's own)")
    sp.add_argument("--stills", type=number(int, 0), default=4, help="PNG stills to write (default 4)")
    sp.add_argument("--route", help="QGC .plan, WPL 110 or JSON waypoints (default: the world's, else the log's)")
    sp.add_argument("--targets", help="GeoJSON targets (default: the world's)")
    sp.add_argument("--klv-out", help="also write one MISB ST 0601 KLV packet per frame to this file")
    sp.add_argument("--ts-out", metavar="FILE|udp://HOST:PORT",
                    help="also the STANAG 4609 MPEG-TS: the overlay video with its ST 0601 KLV (QGIS FMV opens it)")
    sp.set_defaults(func=command)
