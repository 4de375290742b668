"""Camera frames from a video file: pixels decoded by OpenCV (its FFmpeg), camera data from a sidecar CSV.

A video carries pixels, not what the camera was doing. Beside ``VIDEO`` (say
``flight.mkv``) the sidecar ``VIDEO.csv`` (``flight.mkv.csv``) gives, per frame
used, frames.csv's columns (:mod:`navfuse.io.frames`) with ``frame``, the
frame's number in the video (0 the first), instead of ``file``: ``t`` on the
log's clock, the gimbal attitude ``R_ned_gimbal`` as ``qw,qx,qy,qz`` and the
pinhole intrinsics. Frames without a row are not used. A row whose frame is
not in the video, or whose ``width``/``height`` are not the video's, is skipped
with a warning naming its line.

Decoding is sequential (frames are used in time order): one open reader per
video, moved forward with ``grab``; a step back reopens it and grabs forward,
which is exact where container seeking is not.
"""
from __future__ import annotations

from collections import OrderedDict
from pathlib import Path
from typing import Iterator, Optional

import numpy as np

from navfuse.io.camera_csv import CAMERA_COLUMNS, FramesError, csv_rows, parse_camera_row
from navfuse.types import CameraFrame

SIDECAR_REQUIRED = ("frame",) + CAMERA_COLUMNS


def sidecar_path(video) -> Path:
    return Path(str(video) + ".csv")


def video_info(video) -> tuple[int, int, int, float]:
    """``(frame count, width, height, fps)`` as the container states them; FramesError if it cannot be opened."""
    import cv2

    cap = cv2.VideoCapture(str(video))
    try:
        if not cap.isOpened():
            raise FramesError(f"{video}: not a video this OpenCV (FFmpeg) can decode")
        return (int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
                int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)), float(cap.get(cv2.CAP_PROP_FPS)))
    finally:
        cap.release()


def read_video_frames(video, sidecar=None) -> tuple[list[CameraFrame], list[str]]:
    """``(frames sorted by time, warnings)`` of ``video`` with its sidecar (default ``VIDEO.csv``)."""
    v = Path(video)
    if not v.is_file():
        raise FramesError(f"{v}: no such video file")
    n, width, height, _ = video_info(v)
    side = Path(sidecar) if sidecar is not None else sidecar_path(v)
    if not side.is_file():
        raise FramesError(f"{v}: no camera sidecar {side} (frames.csv's columns, with 'frame' instead of 'file')")
    frames, warnings = [], []
    for where, row in csv_rows(side, SIDECAR_REQUIRED):
        frame = parse_camera_row(row, where, warnings)
        if frame is None:
            continue
        try:
            index = int(row["frame"])
        except (TypeError, ValueError):
            warnings.append(f"{where}: frame {row['frame']!r} is not a frame number; skipped")
            continue
        if index < 0 or (n > 0 and index >= n):
            warnings.append(f"{where}: frame {index} is not in the video ({n} frames); skipped")
            continue
        if (frame.intrinsics.width, frame.intrinsics.height) != (width, height):
            warnings.append(f"{where}: {frame.intrinsics.width}x{frame.intrinsics.height} is not the video's "
                            f"{width}x{height}; skipped")
            continue
        frame.path, frame.index = str(v), index
        frames.append(frame)
    frames.sort(key=lambda fr: fr.t)
    return frames, warnings


class _Reader:
    """One open video, read forward; the last few decoded frames kept (the page asks for the frame just used)."""

    def __init__(self, path: str):
        self.path = path
        self._open()
        self.recent: OrderedDict = OrderedDict()

    def _open(self) -> None:
        import cv2

        self.cap = cv2.VideoCapture(self.path)
        self.next = 0

    def frame(self, index: int) -> Optional[np.ndarray]:
        if index in self.recent:
            self.recent.move_to_end(index)
            return self.recent[index]
        if index < self.next:
            self.cap.release()
            self._open()
        while self.next < index:
            if not self.cap.grab():
                return None
            self.next += 1
        ok, img = self.cap.read()
        if not ok:
            return None
        self.next += 1
        self.recent[index] = img
        if len(self.recent) > 4:
            self.recent.popitem(last=False)
        return img


_READERS: dict[str, _Reader] = {}


def decode_frame(path: str, index: int) -> Optional[np.ndarray]:
    """Frame ``index`` of the video at ``path`` (BGR), or None if the video has no such frame."""
    r = _READERS.get(path)
    if r is None:
        if len(_READERS) >= 4:
            _READERS.pop(next(iter(_READERS))).cap.release()
        r = _READERS[path] = _Reader(path)
    return r.frame(index)


def sampled_frames(video_path, every_s: float) -> Iterator[tuple]:
    """``(frame index, t_s, gray float32 in [0, 1])`` every ``every_s`` of a video; the frames between are
    demuxed and decoded (``grab``), not converted. FramesError naming the file when OpenCV cannot open it."""
    import cv2

    cap = cv2.VideoCapture(str(video_path))
    if not cap.isOpened():
        raise FramesError(f"{video_path}: OpenCV cannot open this video")
    try:
        fps = cap.get(cv2.CAP_PROP_FPS) or 30.0
        step = max(int(round(every_s * fps)), 1)
        k = 0
        while True:
            if k % step:
                if not cap.grab():
                    return
                k += 1
                continue
            ok, img = cap.read()
            if not ok:
                return
            yield k, k / fps, cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32) / 255.0
            k += 1
    finally:
        cap.release()
