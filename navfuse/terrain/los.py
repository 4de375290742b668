"""Rays against the terrain: where a line of sight meets the ground, and whether a point is visible.

The terrain is a DEM's bilinear surface (``Dem.height_enu``), not a mesh: these
functions serve the navigator's side (the *reference* DEM), where no ray-cast
scene is built. A ray ``p + s d`` (``s >= 0``) is marched in steps of
``step_m`` to its first sign change of ``u(s) - h(e(s), n(s))``, then bisected
to ``tol_m``.
"""
from __future__ import annotations

import numpy as np

from navfuse.geo import LocalFrame
from navfuse.terrain.dem import Dem


def ray_terrain(frame: LocalFrame, dem: Dem, p_enu: np.ndarray, d_enu: np.ndarray, max_range_m: float = 20000.0,
                step_m: float = 25.0, tol_m: float = 0.01) -> np.ndarray:
    """First ground point of each ray, ``(N, 3)`` ENU; NaN where a ray does not meet the ground."""
    p = np.asarray(p_enu, float).reshape(1, 3)
    d = np.asarray(d_enu, float).reshape(-1, 3)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    s = np.arange(0.0, max_range_m + step_m, step_m)
    pts = p[None, :, :] + s[None, :, None] * d[:, None, :]  # (N, S, 3)
    above = pts[..., 2] - dem.height_enu(frame, pts[..., 0], pts[..., 1])
    below = above <= 0
    first = np.where(below.any(axis=1), np.argmax(below, axis=1), -1)
    out = np.full((len(d), 3), np.nan)
    out[first == 0] = p[0]  # starts under the ground
    hit = np.flatnonzero(first > 0)
    # Every bracket is one step wide: all rays are bisected together, the same number of halvings each.
    lo, hi = s[first[hit] - 1], s[first[hit]]
    while hit.size and np.max(hi - lo) > tol_m:
        mid = 0.5 * (lo + hi)
        q = p[0] + mid[:, None] * d[hit]
        up = q[:, 2] - dem.height_enu(frame, q[:, 0], q[:, 1]) > 0
        open_ = hi - lo > tol_m
        lo, hi = np.where(open_ & up, mid, lo), np.where(open_ & ~up, mid, hi)
    out[hit] = p[0] + (0.5 * (lo + hi))[:, None] * d[hit]
    return out


def visible(frame: LocalFrame, dem: Dem, p_from_enu: np.ndarray, p_to_enu: np.ndarray, step_m: float = 10.0,
            clearance_m: float = 0.5) -> bool:
    """True if the straight line between the two points does not pass under the terrain.

    ``clearance_m`` tolerates the DEM's own error where the line grazes the
    ground (near a target on the ground, the line is close to it by nature).
    """
    a, b = np.asarray(p_from_enu, float), np.asarray(p_to_enu, float)
    n = max(int(np.linalg.norm(b - a) / step_m), 2)
    f = np.linspace(0.0, 1.0, n + 1)[1:-1, None]
    q = a + f * (b - a)
    return bool(np.all(q[:, 2] - dem.height_enu(frame, q[:, 0], q[:, 1]) > -clearance_m))
