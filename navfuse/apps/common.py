"""What the commands share: the settings file, spoof specs, frames and worlds from the command line.

Each turns a user's mistake into a :class:`~navfuse.console.UsageError` naming it.
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

from navfuse.config import ConfigError
from navfuse.console import UsageError
from navfuse.gnss.attacks import SpecError, parse_spec
from navfuse.io.frames import VIDEO_SUFFIXES, FramesError, is_video, read_frames
from navfuse.pipeline.config import load_run_config
from navfuse.terrain.dem import TerrainError
from navfuse.terrain.world import load_world

REPO_ROOT = Path(__file__).resolve().parents[2]
BUNDLED_LOG = REPO_ROOT / "logs" / "px4_octo_2015-06-11.px4log"


def damage_text(warnings: list, skipped_bytes: int) -> Optional[str]:
    """What the reader skipped, in a few words; None when nothing was."""
    if not skipped_bytes:
        return None
    damage = [w for w in warnings if "ends inside a message" in w or "damaged region" in w]
    return "; ".join(damage) or f"{skipped_bytes} bytes skipped"


def warn_damage(path: str, warnings: list, skipped_bytes: int) -> None:
    """Usable but damaged input: one line on stderr naming the file and what was skipped."""
    damage = damage_text(warnings, skipped_bytes)
    if damage:
        print(f"navfuse: warning: {path}: {damage}", file=sys.stderr)


def run_config(path: Optional[str]):
    """``--config FILE`` as a RunConfig (defaults without one); a mistake in it is a UsageError."""
    try:
        return load_run_config(path)
    except ConfigError as e:
        raise UsageError(str(e)) from None


def attacks_of(specs) -> list:
    """``--spoof SPEC``s parsed; a malformed one is a UsageError."""
    try:
        return [parse_spec(s) for s in specs or []]
    except SpecError as e:
        raise UsageError(str(e)) from None


def video_as_frames(args) -> None:
    """``--video FILE`` is a frames source like ``--frames`` (its camera data in the sidecar ``FILE.csv``)."""
    if getattr(args, "video", None):
        if not is_video(args.video):
            raise UsageError(f"--video {args.video}: expected a video file ({', '.join(VIDEO_SUFFIXES)})")
        args.frames = args.video


def frames_and_world(args):
    """``--frames DIR`` (a frames.csv) or ``--video FILE``, and ``--world DIR``; the world defaults to the
    frames' directory."""
    if not args.frames:
        if args.world:
            raise UsageError("--world is used with --frames or --video (the frames to register against it)")
        return None, None

    try:
        frames, warnings = read_frames(args.frames)
        fdir = Path(args.frames) if Path(args.frames).is_dir() else Path(args.frames).parent
        world = load_world(args.world or fdir)
    except (FramesError, TerrainError) as e:
        raise UsageError(str(e)) from None
    for w in warnings[:5]:
        print(f"navfuse: warning: {w}", file=sys.stderr)
    return frames, world


def world_or_none(path):
    """The world at ``path`` (None: the bundled default), a user's mistake as a UsageError."""
    try:
        return load_world(path)
    except TerrainError as e:
        raise UsageError(str(e)) from None
