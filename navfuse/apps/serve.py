"""``navfuse serve SOURCE``: a log or a live link through the pipeline onto the live feed."""
from __future__ import annotations

import asyncio
import json
import os
import sys
from typing import Optional

from navfuse.apps.common import attacks_of, check_fix_delay, run_config, video_as_frames
from navfuse.console import UsageError
from navfuse.feed.frames import FrameOutputs, KlvSink
from navfuse.feed.server import ServeError, check_bind, serve
from navfuse.io.frames import FramesError
from navfuse.io.logs.live import is_live_url
from navfuse.io.route import RouteError
from navfuse.terrain.dem import TerrainError


def command(args) -> int:
    config = run_config(args.config)
    if args.spoof:
        config.spoof = tuple(a.spec for a in attacks_of(args.spoof))
    attacks = attacks_of(config.spoof)
    try:
        check_bind(args.bind, args.token)
    except ServeError as e:
        raise UsageError(str(e)) from None
    live = is_live_url(args.source)
    if not live and not os.path.isfile(args.source):
        raise UsageError(f"{args.source}: no such file (SOURCE is a log, or a live link such as udpin:0.0.0.0:14550)")
    video_as_frames(args)
    if args.klv_out and not args.frames:
        raise UsageError("--klv-out needs --frames or --video (one ST 0601 packet per camera frame)")
    if not (0.0 <= args.reorder_window <= 5.0):
        raise UsageError(f"--reorder-window {args.reorder_window:g}: expected seconds from 0 to 5")
    check_fix_delay(args.fix_delay)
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

    try:
        klv = KlvSink(args.klv_out) if args.klv_out else None
        return FrameOutputs.open(args.frames, args.world, args.route, args.targets, log, klv, config.fixes)
    except (FramesError, TerrainError, RouteError, ValueError, OSError) as e:
        raise UsageError(str(e)) from None


def add_parser(sub) -> None:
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
    sp.set_defaults(func=command)
