"""Camera frames listed in a ``frames.csv`` (the simulator's, or a user's in the same columns), or a video.

Columns: ``t`` (seconds, the log's clock), ``file`` (relative to the CSV, and inside its folder: a path
that leaves it is refused with a warning),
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

from pathlib import Path
from typing import Optional

import numpy as np

from navfuse.io.camera_csv import CAMERA_COLUMNS, FramesError, csv_rows, parse_camera_row
from navfuse.io.video import decode_frame, read_video_frames
from navfuse.types import CameraFrame

REQUIRED = CAMERA_COLUMNS[:1] + ("file",) + CAMERA_COLUMNS[1:]


VIDEO_SUFFIXES = (".mkv", ".mp4", ".avi", ".mov", ".m4v", ".ts", ".webm")


def is_video(path) -> bool:
    return Path(path).suffix.lower() in VIDEO_SUFFIXES


def read_frames(source) -> tuple[list[CameraFrame], list[str]]:
    """A video with its sidecar CSV (:func:`navfuse.io.video.read_video_frames`), else a frames.csv or its directory."""
    if is_video(source):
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
    folder = p.parent.resolve()
    for where, row in csv_rows(p, REQUIRED):
        frame = parse_camera_row(row, where, warnings)
        if frame is None:
            continue
        image = (p.parent / row["file"]).resolve()
        if not image.is_relative_to(folder):  # "../../etc/x", "/etc/x": a frames.csv names only its own files
            warnings.append(f"{where}: file {row['file']!r} is outside the frames folder {folder}: left out")
            continue
        frame.path = str(p.parent / row["file"])
        frames.append(frame)
    frames.sort(key=lambda fr: fr.t)
    return frames, warnings


