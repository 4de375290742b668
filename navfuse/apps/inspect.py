"""``navfuse inspect LOG``: message types, rates, duration, sensors found, warnings."""
from __future__ import annotations

import json
import os
import sys

from navfuse.apps.common import damage_text, warn_damage
from navfuse.console import examples, number, progress_bar
from navfuse.io.inspect import format_summary, summarize
from navfuse.io.logs import LogError


def command(args) -> int:
    path = args.log
    size = os.path.getsize(path) if os.path.isfile(path) else 0
    with progress_bar(size, "inspect") as bar:
        summary = summarize(path, progress=bar.update if bar is not None else None, sysid=args.sysid)
    if sum(m["count"] for m in summary["messages"].values()) == 0:
        raise LogError(path, f"no complete message found ({summary['skipped_bytes']} bytes, all skipped)")
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(format_summary(summary))
    if summary["sensors"]["imu"] is None:  # the one line of an exit 2 says what was skipped too
        damage = damage_text(summary["warnings"], summary["skipped_bytes"])
        print(f"navfuse: error: {path}: no IMU messages found; the log cannot be navigated"
              + (f" (damaged: {damage})" if damage else ""), file=sys.stderr)
        return 2
    warn_damage(path, summary["warnings"], summary["skipped_bytes"])
    return 0


def add_parser(sub) -> None:
    sp = sub.add_parser("inspect", help="message types, rates, duration and sensors of a log",
                        **examples('navfuse inspect logs/px4_octo_2015-06-11.px4log', 'navfuse inspect flight.tlog --json'))
    sp.add_argument("log", help=".tlog, DataFlash .bin/.log or PX4 .px4log")
    sp.add_argument("--json", action="store_true", help="print JSON instead of text")
    sp.add_argument("--sysid", type=number(int, 1, 255), default=None, help="vehicle system id in a multi-vehicle tlog")
    sp.set_defaults(func=command)
