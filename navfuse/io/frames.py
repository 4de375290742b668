"""Camera frames listed in a ``frames.csv`` (the simulator's, or a user's in the same columns), or a video.

Columns: ``t`` (seconds, the log's clock), ``file`` (relative to the CSV),
``qw,qx,qy,qz`` (the gimbal attitude ``R_ned_gimbal``: x the boresight, y
right, z down, as ST 0601's sensor frame), ``gimbal_frame`` (``earth_ned``),
``fx,fy,cx,cy,width,height`` (pinhole intrinsics in pixels). Bad rows are
skipped and counted, with the line number, never fatal for the replay.

A video (:func:`read_frames` of a ``.mkv``, ``.mp4``, ``.avi``...) takes its
per-frame camera data from a sidecar CSV beside it, ``VIDEO.csv`` (for example
``flight.mkv.csv``): the same columns with ``frame`` (0 the first frame of the
video) instead of ``file`` (:mod:`navfuse.io.video`).
"""
from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from navfuse.geo import quat_to_R
from navfuse.types import CameraFrame

CAMERA_COLUMNS = ("t", "qw", "qx", "qy", "qz", "fx", "fy", "cx", "cy", "width", "height")
REQUIRED = CAMERA_COLUMNS[:1] + ("file",) + CAMERA_COLUMNS[1:]


class FramesError(ValueError):
    pass


@dataclass
class Intrinsics:
    K: np.ndarray
    width: int
    height: int


VIDEO_SUFFIXES = (".mkv", ".mp4", ".avi", ".mov", ".m4v", ".ts", ".webm")


def is_video(path) -> bool:
    return Path(path).suffix.lower() in VIDEO_SUFFIXES


def read_frames(source) -> tuple[list[CameraFrame], list[str]]:
    """A video with its sidecar CSV (:func:`navfuse.io.video.read_video_frames`), else a frames.csv or its directory."""
    if is_video(source):
        from navfuse.io.video import read_video_frames

        return read_video_frames(source)
    return read_frames_csv(source)


def load_image(frame: CameraFrame, color: bool = True) -> Optional[np.ndarray]:
    """The frame's pixels (BGR, or gray with ``color=False``): in memory, from its image file or decoded
    from its video; None when they cannot be read."""
    import cv2

    img = frame.image
    if img is None and frame.path is not None:
        if frame.index is None:
            img = cv2.imread(frame.path, cv2.IMREAD_COLOR if color else cv2.IMREAD_GRAYSCALE)
        else:
            from navfuse.io.video import decode_frame

            img = decode_frame(frame.path, frame.index)
    if img is None:
        return None
    if not color and img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    return img


def read_frames_csv(path) -> tuple[list[CameraFrame], list[str]]:
    """``(frames sorted by time, warnings)``; ``CameraFrame.gimbal`` is ``R_ned_gimbal`` (3x3)."""
    p = Path(path)
    if p.is_dir():
        p = p / "frames.csv"
    if not p.is_file():
        raise FramesError(f"{p}: no frames.csv here")
    frames, warnings = [], []
    for where, row in csv_rows(p, REQUIRED):
        frame = parse_camera_row(row, where, warnings)
        if frame is not None:
            frame.path = str(p.parent / row["file"])
            frames.append(frame)
    frames.sort(key=lambda fr: fr.t)
    return frames, warnings


def csv_rows(path: Path, required: tuple):
    """``("FILE:LINE", row)`` of a CSV with a header, FramesError naming the file if a required column is missing."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        missing = [c for c in required if c not in (reader.fieldnames or [])]
        if missing:
            raise FramesError(f"{path}: missing columns {', '.join(missing)} (expected {', '.join(required)})")
        for line, row in enumerate(reader, start=2):
            yield f"{path}:{line}", row


def parse_camera_row(row: dict, where: str, warnings: list) -> Optional[CameraFrame]:
    """A CameraFrame (no pixels yet) from one row's ``t``, quaternion and intrinsics; None, with a warning, if bad."""
    try:
        q = np.array([float(row[k]) for k in ("qw", "qx", "qy", "qz")])
        K = np.array([[float(row["fx"]), 0.0, float(row["cx"])], [0.0, float(row["fy"]), float(row["cy"])],
                      [0.0, 0.0, 1.0]])
        frame = CameraFrame(float(row["t"]), None, None, quat_to_R(q / np.linalg.norm(q)),
                            Intrinsics(K, int(row["width"]), int(row["height"])))
    except (ValueError, ZeroDivisionError, TypeError):
        warnings.append(f"{where}: not a valid frame row; skipped")
        return None
    if not np.isfinite(frame.t) or not np.all(np.isfinite(frame.gimbal)):
        warnings.append(f"{where}: non-finite time or attitude; skipped")
        return None
    return frame
