"""``navfuse serve SOURCE``: a log or a live link through the pipeline onto the live feed."""
from __future__ import annotations

import asyncio
import json
import os
import sys
from typing import Optional

from navfuse.apps.common import attacks_of, run_config, video_as_frames
from navfuse.ar.ts_out import Stanag4609Writer
from navfuse.console import UsageError, examples, number
from navfuse.feed.frames import FrameOutputs
from navfuse.feed.server import ServeError, check_bind, serve
from navfuse.io.addresses import ByteSink, numeric_url
from navfuse.io.frames import FramesError
from navfuse.io.logs.live import is_live_url
from navfuse.io.route import RouteError
from navfuse.terrain.dem import TerrainError


def command(args) -> int:
    config = run_config(args.config)
    if args.spoof:
        config.spoof = tuple(a.spec for a in attacks_of(args.spoof))
    attacks = attacks_of(config.spoof)
    token = _token(args)
    try:
        check_bind(args.bind, token)
    except ServeError as e:
        raise UsageError(str(e)) from None
    try:
        mavlink_out = numeric_url(args.mavlink_out) if args.mavlink_out else None  # looked up before the loop runs
    except ValueError as e:
        raise UsageError(f"--mavlink-out {e}") from None
    if args.token and not args.token_file and not os.environ.get("NAVFUSE_TOKEN"):
        print("navfuse: warning: --token is visible to every user of this machine in its process list; "
              "prefer --token-file FILE or NAVFUSE_TOKEN", file=sys.stderr)
    live = is_live_url(args.source)
    if not live and not os.path.isfile(args.source):
        raise UsageError(f"{args.source}: no such file (SOURCE is a log, or a live link such as udpin:0.0.0.0:14550)")
    video_as_frames(args)
    if args.gps_input and not args.mavlink_out:
        raise UsageError("--gps-input needs --mavlink-out (where the autopilot listens, e.g. udpout:127.0.0.1:14550)")
    for option, given in (("--klv-out", args.klv_out), ("--ts-out", args.ts_out)):
        if given and not args.frames:
            raise UsageError(f"{option} needs --frames or --video (one ST 0601 packet per camera frame)")
    config.fixes.delay_s = args.fix_delay
    frames = _frame_outputs(args, None if live else args.source, config)
    banner = (f"navfuse: overlay page http://{args.bind}:{args.port}/{'?token=...' if token else ''}, "
              f"feed ws://{args.bind}:{args.port}/feed; "
              f"{'live link ' + args.source if live else f'{args.speed:g}x real time'}"
              f"{', ODOMETRY to ' + args.mavlink_out if args.mavlink_out else ''}"
              f"{', KLV to ' + args.klv_out if args.klv_out else ''}"
              f"{', STANAG 4609 TS to ' + args.ts_out if args.ts_out else ''}; Ctrl-C stops")

    async def run() -> dict:
        ready = asyncio.Event()
        task = asyncio.create_task(serve(args.source, args.bind, args.port, args.speed, token, config, attacks,
                                         mavlink_out, exit_at_end=not args.forever, frames=frames,
                                         idle_timeout_s=args.idle_timeout, reorder_window_s=args.reorder_window,
                                         allow_origins=args.allow_origin or (), max_clients=args.max_clients,
                                         ready=ready, gps_input=args.gps_input))
        waiting = asyncio.create_task(ready.wait())
        await asyncio.wait([task, waiting], return_when=asyncio.FIRST_COMPLETED)
        if ready.is_set():  # bound and listening: only now is the address worth printing
            print(banner, file=sys.stderr)
        waiting.cancel()
        return await task

    try:
        stats = asyncio.run(run())
    except (ServeError, OSError) as e:
        raise UsageError(f"serve: {e}") from None
    print(json.dumps(stats))
    return 0


def _token(args) -> Optional[str]:
    """The feed's token: ``--token-file`` (its first line), else ``NAVFUSE_TOKEN``, else ``--token`` (which
    other users of the machine can read in its process list: the command warns of it once the token passed)."""
    if args.token_file:
        try:
            with open(args.token_file, encoding="utf-8") as f:
                token = f.readline().strip()
        except (OSError, UnicodeDecodeError) as e:
            raise UsageError(f"--token-file {args.token_file}: cannot read it ({getattr(e, 'strerror', None) or e})") \
                from None
        if not token:
            raise UsageError(f"--token-file {args.token_file}: its first line is empty; expected the token")
        return token
    if os.environ.get("NAVFUSE_TOKEN"):
        return os.environ["NAVFUSE_TOKEN"].strip()
    return args.token


def _frame_outputs(args, log: Optional[str], config):
    """``--frames``/``--world``/``--route``/``--targets``/``--klv-out``/``--ts-out`` of serve as a FrameOutputs
    (None: no frames)."""
    if not args.frames:
        if args.world:
            raise UsageError("--world is used with --frames or --video (the frames to register against it)")
        return None

    try:
        klv = ByteSink(args.klv_out) if args.klv_out else None
        ts = Stanag4609Writer(args.ts_out) if args.ts_out else None
        return FrameOutputs.open(args.frames, args.world, args.route, args.targets, log, klv, config.fixes, ts)
    except (FramesError, TerrainError, RouteError, ValueError, OSError) as e:
        raise UsageError(str(e)) from None


def add_parser(sub) -> None:
    sp = sub.add_parser("serve", help="a log replayed in real time, or a live MAVLink link, through the Navigator: "
                                      "a WebSocket feed and the browser overlay page",
                        **examples('navfuse serve logs/px4_octo_2015-06-11.px4log --speed 2   # then open http://127.0.0.1:8765/', 'navfuse serve udpin:0.0.0.0:14550 --mavlink-out udpout:127.0.0.1:14551 --gps-input', 'navfuse serve flight.tlog --frames frames/ --ts-out udp://127.0.0.1:5600'))
    sp.add_argument("source", metavar="SOURCE", help="a log, or a live link as pymavlink names it (udpin:HOST:PORT)")
    g = sp.add_mutually_exclusive_group()
    g.add_argument("--frames", help="frames.csv or its directory: visual fixes, overlay primitives, the page's video")
    g.add_argument("--video", metavar="FILE", help="a video instead of --frames; camera data in the sidecar FILE.csv")
    sp.add_argument("--fix-delay", type=number(float, 0, 5), default=0.5, metavar="S",
                    help="register frames in a worker and fuse each fix S seconds (log time) after its frame, so "
                         "poses never wait on a registration; the poses are replay --fix-delay S's (default 0.5; "
                         "0: inline, as plain replay)")
    sp.add_argument("--world", help="world directory (default: the frames' directory)")
    sp.add_argument("--route", help="route file to draw (default: the world's, else the log's mission)")
    sp.add_argument("--targets", help="GeoJSON targets to draw (default: the world's)")
    sp.add_argument("--speed", type=number(float, 0), default=1.0, help="times real time for a log (0: as fast as it goes; default 1)")
    sp.add_argument("--port", type=number(int, 1, 65535), default=8765, help="TCP port (default 8765)")
    sp.add_argument("--bind", default="127.0.0.1", help="address to listen on (other than loopback: needs --token; default 127.0.0.1)")
    sp.add_argument("--token-file", metavar="FILE",
                    help="clients must show the token on this file's first line (at least 16 characters): "
                         "?token=TOKEN in the URL, an 'Authorization: Bearer TOKEN' header, or a first message "
                         "{\"type\": \"auth\", \"token\": ...}; the environment's NAVFUSE_TOKEN does the same")
    sp.add_argument("--token", help="the token itself (visible in the process list: prefer --token-file)")
    sp.add_argument("--allow-origin", action="append", metavar="ORIGIN",
                    help="a browser page's origin, besides the feed's own, that may connect (e.g. "
                         "http://localhost:3000; '*': any); repeat for more")
    sp.add_argument("--max-clients", type=number(int, 1), default=256, help="WebSocket clients at once (default 256)")
    sp.add_argument("--mavlink-out", help="send ODOMETRY here, e.g. udpout:127.0.0.1:14550")
    sp.add_argument("--gps-input", action="store_true",
                    help="also send GPS_INPUT to --mavlink-out: the pose as a GNSS receiver for ArduPilot's GPS_TYPE 14 "
                         "(or MAVProxy's GPSInput)")
    sp.add_argument("--klv-out", help="one ST 0601 packet per frame: udp://HOST:PORT or a file")
    sp.add_argument("--ts-out", metavar="FILE|udp://HOST:PORT",
                    help="the drawn frames and their KLV as STANAG 4609 MPEG-TS (QGIS FMV, VLC: udp://@:PORT)")
    sp.add_argument("--config", help="JSON or TOML settings, as for replay")
    sp.add_argument("--spoof", action="append", metavar="SPEC", help="spoof scenario, as for replay")
    sp.add_argument("--idle-timeout", type=number(float, 0, lo_open=True), help="a live link ends after this many seconds of silence")
    sp.add_argument("--reorder-window", type=number(float, 0, 5), default=0.05, metavar="S",
                    help="a live link's records are put in time order over this window (s), which each waits "
                         "(default 0.05; 0: as they come)")
    sp.add_argument("--forever", action="store_true", help="keep serving after the source ends")
    sp.set_defaults(func=command)
