"""The published output's glide after a re-admission: no jump in the pose a pilot sees.

A fix fused after ``readmit_gap_s`` without one (a denial, a rejection) arms
the glide. The next output that jumps off the estimate's own motion,

    jump = p - (p_prev + v_prev dt),

by more than ``BLEND_MIN_M`` starts it: the published position is

    p + dp (t_end - t) / (t_end - t0)   until   t_end = t0 + T,

``dp`` making the output continuous at ``t0`` and ``T`` = ``readmit_blend_s``.
A jump during a glide (the next fixes, the smoother converging after a long
dead reckoning) re-anchors it the same way, ending no sooner than ``T / 2``
later. The published covariance grows by ``dp dp^T`` so it still covers the
estimate; the estimate itself (``predict``) is never blended.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

BLEND_MIN_M = 0.5  # a re-admission moving the estimate less than this is not glided


class Glide:
    def __init__(self, blend_s: float):
        self.blend_s = float(blend_s)
        self._blend: Optional[tuple] = None  # (t0, dp_enu, t_end): the output's offset at t0, gliding to 0 at t_end
        self._raw_prev: Optional[tuple] = None  # (t, p_enu, v_enu) of the latest output, before any glide

    def offset(self, t: float) -> Optional[np.ndarray]:
        """The published position's offset from the estimate at ``t`` (None outside a glide)."""
        if self._blend is None:
            return None
        t0, dp, t_end = self._blend
        if t >= t_end:
            self._blend = None
            return None
        return dp * min((t_end - t) / (t_end - t0), 1.0)

    def observe(self, t: float, p_enu: np.ndarray, v_enu: np.ndarray, armed: bool) -> Optional[float]:
        """An output of the estimate; ``armed``: a fix after a gap was just fused. Returns the size (m) of a
        glide this output starts (None when it starts none)."""
        prev, self._raw_prev = self._raw_prev, (t, p_enu, v_enu)
        if prev is None or self.blend_s <= 0 or not (armed or self._blend is not None):
            return None
        jump = p_enu - (prev[1] + prev[2] * (t - prev[0]))
        if float(np.linalg.norm(jump)) <= BLEND_MIN_M:
            return None
        off = self.offset(t)
        dp = (np.zeros(3) if off is None else off) - jump
        started = self._blend is None
        t_end = t + self.blend_s if started else max(self._blend[2], t + self.blend_s / 2)
        self._blend = (t, dp, t_end)
        return float(np.linalg.norm(dp)) if started else None
