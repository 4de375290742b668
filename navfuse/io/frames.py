"""Camera frames listed in a ``frames.csv`` (the simulator's, or a user's in the same columns).

Columns: ``t`` (seconds, the log's clock), ``file`` (relative to the CSV),
``qw,qx,qy,qz`` (the gimbal attitude ``R_ned_gimbal``: x the boresight, y
right, z down, as ST 0601's sensor frame), ``gimbal_frame`` (``earth_ned``),
``fx,fy,cx,cy,width,height`` (pinhole intrinsics in pixels). Bad rows are
skipped and counted, with the line number, never fatal for the replay.
"""
from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from navfuse.geo import quat_to_R
from navfuse.types import CameraFrame

REQUIRED = ("t", "file", "qw", "qx", "qy", "qz", "fx", "fy", "cx", "cy", "width", "height")


class FramesError(ValueError):
    pass


@dataclass
class Intrinsics:
    K: np.ndarray
    width: int
    height: int


def read_frames_csv(path) -> tuple[list[CameraFrame], list[str]]:
    """``(frames sorted by time, warnings)``; ``CameraFrame.gimbal`` is ``R_ned_gimbal`` (3x3)."""
    p = Path(path)
    if p.is_dir():
        p = p / "frames.csv"
    if not p.is_file():
        raise FramesError(f"{p}: no frames.csv here")
    frames, warnings = [], []
    with open(p, newline="") as f:
        reader = csv.DictReader(f)
        missing = [c for c in REQUIRED if c not in (reader.fieldnames or [])]
        if missing:
            raise FramesError(f"{p}: missing columns {', '.join(missing)} (expected {', '.join(REQUIRED)})")
        for line, row in enumerate(reader, start=2):
            try:
                q = np.array([float(row[k]) for k in ("qw", "qx", "qy", "qz")])
                K = np.array([[float(row["fx"]), 0.0, float(row["cx"])], [0.0, float(row["fy"]), float(row["cy"])],
                              [0.0, 0.0, 1.0]])
                frame = CameraFrame(float(row["t"]), None, str(p.parent / row["file"]),
                                    quat_to_R(q / np.linalg.norm(q)),
                                    Intrinsics(K, int(row["width"]), int(row["height"])))
            except (ValueError, ZeroDivisionError, TypeError):
                warnings.append(f"{p}:{line}: not a valid frame row; skipped")
                continue
            if not np.isfinite(frame.t) or not np.all(np.isfinite(frame.gimbal)):
                warnings.append(f"{p}:{line}: non-finite time or attitude; skipped")
                continue
            frames.append(frame)
    frames.sort(key=lambda fr: fr.t)
    return frames, warnings
