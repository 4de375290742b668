"""Feature-based homography (SIFT or ORB, ratio test, ``cv2.USAC_MAGSAC``): a seed when the direct basin is exceeded.

``feature_homography(T, I)`` returns ``(H template->image, inlier count)`` or
``(None, 0)``. Images are float32 gray in [0, 1].
"""
from __future__ import annotations

from typing import Optional

import numpy as np


def _detector(kind: str):
    import cv2

    if kind == "sift":
        return cv2.SIFT_create(nfeatures=4000), cv2.NORM_L2
    if kind == "orb":
        return cv2.ORB_create(nfeatures=4000), cv2.NORM_HAMMING
    raise ValueError(f"feature kind must be sift or orb, not {kind!r}")


def feature_homography(T: np.ndarray, I: np.ndarray, kind: str = "sift", ratio: float = 0.75,
                       threshold_px: float = 1.0) -> tuple[Optional[np.ndarray], int]:
    import cv2

    det, norm = _detector(kind)
    t8 = np.clip(T * 255, 0, 255).astype(np.uint8)
    i8 = np.clip(I * 255, 0, 255).astype(np.uint8)
    kt, dt = det.detectAndCompute(t8, None)
    ki, di = det.detectAndCompute(i8, None)
    if dt is None or di is None or len(kt) < 4 or len(ki) < 4:
        return None, 0
    matches = cv2.BFMatcher(norm).knnMatch(dt, di, k=2)
    good = [m[0] for m in matches if len(m) == 2 and m[0].distance < ratio * m[1].distance]
    if len(good) < 4:
        return None, 0
    src = np.float32([kt[m.queryIdx].pt for m in good])
    dst = np.float32([ki[m.trainIdx].pt for m in good])
    H, mask = cv2.findHomography(src, dst, cv2.USAC_MAGSAC, threshold_px)
    if H is None:
        return None, 0
    return H, int(mask.sum()) if mask is not None else 0
