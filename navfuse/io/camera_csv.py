"""The camera's per-frame record as CSV columns (frames.csv, a video's sidecar): time, gimbal quaternion, intrinsics.

``t`` on the log's clock; ``qw, qx, qy, qz`` the gimbal's attitude in NED
(``R_ned_gimbal``, Hamilton, scalar first); ``fx, fy, cx, cy, width, height``
the pinhole intrinsics in pixels. A bad row is skipped with a warning naming
the file and the line.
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


class FramesError(ValueError):
    pass


@dataclass
class Intrinsics:
    K: np.ndarray
    width: int
    height: int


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
