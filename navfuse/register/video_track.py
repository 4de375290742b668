"""A video's frames located on a map one after another, with no camera model and no telemetry.

Each sampled frame is a similarity of the map, ``S``: frame pixels -> map pixels (a place, a heading and a
scale), found by :func:`navfuse.register.global_search.similarity_search` (masked NCC of high-passed images,
Lowe's ratio against the best match elsewhere).

* **The first frame** (and every frame until one is fixed): every scale for footprints of 80-800 m (12,
  geometric) and every heading (9 deg steps) over the whole map, on a map ``search_factor`` times coarser,
  the frame at 64 px wide; then the tracking pass below around the best, over that grid cell: headings
  within half a heading step, scales within half a scale step (5 % steps).
* **A later frame**: within ``track_radius_m`` of the last fix, its scale within 5 %, and its heading within
  what a multirotor turns to at ``max_turn_dps`` since that fix (3 deg steps; the window grows after a refused
  frame), on a map ``track_factor`` times coarser, the frame at ``width_px``.
* **Fixed** when the best correlation beats the best elsewhere (beyond a quarter of the footprint, at most half
  the search radius) by ``min_ratio``; otherwise refused with both figures, and the next frame is searched
  from the last fix.

The fix is the frame centre's ground point (for a nadir camera, below the vehicle to within ``h tan(tilt)``).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from navfuse.io.video import sampled_frames
from navfuse.register.global_search import downsampled, similarity_search

HEADING_STEP_DEG = 3.0  # the tracking pass's heading grid
FIRST_HEADING_STEP_DEG = 9.0  # the first frame's, all round (with the scales' 23 %: a frame at a cell's corner
# still correlates; 12 deg did not, on a map with structure at 3-30 m)
FIRST_FOOTPRINTS_M = (80.0, 800.0)  # the first frame's footprint widths searched ...
FIRST_SCALES = 12  # ... at this many scales, geometric (23 % apart: a frame between two still correlates)


@dataclass
class TrackConfig:
    every_s: float = 0.5  # a frame every this many seconds of video
    width_px: int = 213  # frames are searched at this width
    min_ratio: float = 1.25  # Lowe's ratio: the best correlation over the best elsewhere
    min_cover: float = 0.75  # of the frame's footprint on the map's valid area
    highpass_m: float = 4.0  # correlate the structure finer than this (at least 3 pixels of each level)
    max_turn_dps: float = 30.0  # the heading window: what a multirotor turns at this rate since the last fix
    track_radius_m: float = 30.0  # a later frame is searched this far around the last fix
    track_factor: int = 2  # the tracking pass's map this many times coarser
    search_factor: int = 8  # the first frame's search map this many times coarser


def _resized(frame: np.ndarray, width: int) -> np.ndarray:
    import cv2

    return cv2.resize(frame, (width, max(int(round(frame.shape[0] * width / frame.shape[1])), 1)),
                      interpolation=cv2.INTER_AREA)


def heading_of(S: np.ndarray) -> float:
    """The frame's top edge heading (deg, clockwise from the map's north) of a similarity ``S``."""
    return math.degrees(math.atan2(S[1, 0], S[0, 0])) % 360.0


def track_step(frame, S_prev, levels: dict, cfg: TrackConfig, turn_deg: float):
    """One frame's similarity to the map (``S`` frame px -> fine map px) and its search result (module doc;
    ``levels``: factor -> (gray, valid, gsd_m); ``S_prev`` None for a first frame)."""
    h, w = frame.shape
    centre_frame = np.array([(w - 1) / 2.0, (h - 1) / 2.0, 1.0])
    ft = min(levels)
    rel_scales = np.array([0.95, 1.0, 1.05])  # a later frame's scale within 5 % of the last fix's
    if S_prev is None:
        fc = max(levels)
        g, v, gsd = levels[fc]
        small = _resized(frame, 64)
        scales = np.geomspace(*FIRST_FOOTPRINTS_M, FIRST_SCALES) / (gsd * small.shape[1])  # coarse px per frame px
        Sc, found = similarity_search(small, ((g.shape[1] - 1) / 2.0, (g.shape[0] - 1) / 2.0), scales,
                                      np.arange(0.0, 360.0, FIRST_HEADING_STEP_DEG), g, v, int(max(g.shape) / 2),
                                      cfg.min_cover, max(cfg.highpass_m / gsd, 3.0))  # finer is pixel noise
        # Frame px -> fine map px: the small frame's pixels are (w / 64) frame px; the coarse ones fc fine px.
        k = small.shape[1] / w
        S_prev = np.diag([fc, fc, 1.0]) @ Sc @ np.diag([k, k, 1.0])
        if found.ncc <= -1.0:
            return S_prev, found
        # The tracking pass then covers the search grid's cells around the best: half a heading step either
        # side, and half a scale step (in ratio) either side in 5 % steps.
        turn_deg = max(turn_deg, FIRST_HEADING_STEP_DEG / 2.0)
        half_step = math.sqrt(scales[1] / scales[0])
        rel_scales = np.geomspace(1.0 / half_step, half_step, 2 * math.ceil(math.log(half_step) / math.log(1.05)) + 1)
    g, v, gsd = levels[ft]
    S_t = np.diag([1.0 / ft, 1.0 / ft, 1.0]) @ S_prev
    scale = math.sqrt(abs(np.linalg.det(S_t[:2, :2])))
    yaw = math.degrees(math.atan2(S_t[1, 0], S_t[0, 0]))
    half = HEADING_STEP_DEG * max(math.ceil(turn_deg / HEADING_STEP_DEG), 1)
    S, found = similarity_search(frame, (S_t @ centre_frame)[:2], scale * rel_scales,
                                 yaw + np.arange(-half, half + 1e-9, HEADING_STEP_DEG), g, v,
                                 int(cfg.track_radius_m / gsd), cfg.min_cover, max(cfg.highpass_m / gsd, 3.0))
    return np.diag([ft, ft, 1.0]) @ S, found


def track_video(video_path: str, projected_map, cfg: Optional[TrackConfig] = None,
                progress: Optional[Callable] = None) -> list:
    """Every sampled frame's row (module doc): ``frame``, ``t_s``, ``fixed``, ``reason``, ``ncc``,
    ``elsewhere``, the frame centre's map coordinates ``x_m``, ``y_m`` (the map's CRS), ``heading_deg`` and
    ``ms``; a refused frame's place and heading are its best match's."""
    cfg = cfg or TrackConfig()
    m = projected_map
    levels = {f: (*downsampled(m.gray, m.valid, m.px_to_xy, f)[:2], f * m.gsd_m)
              for f in (cfg.track_factor, cfg.search_factor)}
    rows, S, t_fix = [], None, 0.0
    for k, t, gray in sampled_frames(video_path, cfg.every_s):
        frame = _resized(gray, cfg.width_px)
        t0 = time.perf_counter()
        S_new, found = track_step(frame, S, levels, cfg, cfg.max_turn_dps * (t - t_fix))
        fixed = found.ncc > 0 and found.ncc >= cfg.min_ratio * max(found.second_ncc, 0.0)
        if found.ncc <= -1.0:
            reason = f"less than {100 * cfg.min_cover:.0f} % of the frame's footprint lies on the map"
        elif not fixed:
            reason = (f"ambiguous: another place matches nearly as well (correlation {found.ncc:.2f} against "
                      f"{found.second_ncc:.2f})")
        else:
            reason = "fixed"
        h, w = frame.shape
        c = S_new @ np.array([(w - 1) / 2.0, (h - 1) / 2.0, 1.0])
        xy = m.xy(c[0], c[1])
        row = {"frame": k, "t_s": round(t, 3), "fixed": bool(fixed), "reason": reason, "ncc": round(found.ncc, 3),
               "elsewhere": round(found.second_ncc, 3), "x_m": round(float(xy[0]), 2), "y_m": round(float(xy[1]), 2),
               "heading_deg": round(heading_of(S_new), 1), "ms": round((time.perf_counter() - t0) * 1e3, 1)}
        rows.append(row)
        if fixed:
            S, t_fix = S_new, t
        if progress:
            progress(row)
    return rows


def track_figures(rows: list, window: int = 9) -> dict:
    """Fixed fraction; each fix's distance from a smoothed track (a centred running median of ``window``
    fixes, then a running mean of 3, both narrowing symmetrically at the ends); the largest speed between
    consecutive fixes over the smoothed track's speed there (the issue's "no jump faster than 3x the track's
    speed")."""
    fx = [r for r in rows if r["fixed"]]
    out = {"frames": len(rows), "fixed_fraction": round(len(fx) / len(rows), 3) if rows else None,
           "p95_track_deviation_m": None, "max_speed_ratio": None, "ms_median": None}
    if rows:
        out["ms_median"] = round(float(np.median([r["ms"] for r in rows])), 1)
    if len(fx) < window:
        return out
    t = np.array([r["t_s"] for r in fx])
    p = np.array([[r["x_m"], r["y_m"]] for r in fx])
    n = len(p)

    def centred(a, i, half):  # the window shrinks symmetrically at the ends, so a straight track stays on itself
        k = min(half, i, n - 1 - i)
        return a[i - k:i + k + 1]

    med = np.array([np.median(centred(p, i, window // 2), axis=0) for i in range(n)])
    smooth = np.array([centred(med, i, 1).mean(axis=0) for i in range(n)])
    dev = np.linalg.norm(p - smooth, axis=1)
    dt = np.diff(t)
    v = np.linalg.norm(np.diff(p, axis=0), axis=1) / dt
    v_track = np.linalg.norm(np.diff(smooth, axis=0), axis=1) / dt
    ratio = v / np.maximum(v_track, 0.5)  # below 0.5 m/s the track is a hover: a ratio of noise
    out.update(p95_track_deviation_m=round(float(np.percentile(dev, 95)), 3),
               max_speed_ratio=round(float(ratio.max()), 3),
               track_speed_median_mps=round(float(np.median(v_track)), 3),
               track_length_m=round(float(np.sum(np.linalg.norm(np.diff(smooth, axis=0), axis=1))), 1))
    return out
