"""The ``navfuse`` command: parsing and dispatch only; each command lives in its module under ``navfuse.apps``
(``bench`` and ``campaign``, which compose the apps, under ``navfuse.bench``).

Exit codes: 0 success; 2 unusable input or a usage error (one line on stderr
naming the file and the problem, never a traceback); 130 interrupted.
"""
from __future__ import annotations

import argparse
import importlib.metadata
import sys
from typing import Optional

from navfuse.apps import demo, inspect, locate, overlay, replay, report, serve, simulate
from navfuse.bench import campaign
from navfuse.bench import command as bench
from navfuse.config import ConfigError
from navfuse.console import OneLineParser, UsageError
from navfuse.extras import ExtraMissing
from navfuse.io.datasets import DatasetError
from navfuse.io.logs import LogError

COMMANDS = (inspect, replay, report, serve, overlay, locate, bench, simulate, demo, campaign)


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="navfuse", description="GPS-denied navigation and AR overlay for UAV ground stations")
    p.add_argument("--version", action="version", version=f"navfuse {_version()}")
    sub = p.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        command.add_parser(sub)
    return p


def _version() -> str:
    try:
        return importlib.metadata.version("navfuse")
    except importlib.metadata.PackageNotFoundError:  # run from a source tree that was never installed
        return "(not installed)"


def main(argv: Optional[list] = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as e:  # --help (0), or a mistake argparse found (2, its one line already printed)
        return e.code if isinstance(e.code, int) else 2
    try:
        return args.func(args)
    except (LogError, UsageError, ConfigError, DatasetError, ExtraMissing) as e:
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
