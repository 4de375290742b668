"""What the receiver says of itself, as integrity evidence: a sudden change in its figures.

A spoofer's strong signals lock more satellites at once and a jammer loses
them; either moves the receiver's own accuracy (``h_acc``). So a fix whose
``h_acc`` halved or doubled from the previous one (``h_ratio``), or whose
satellite count changed by ``sats_jump`` or more, is evidence for
``memory_s`` after it: it makes a borderline innovation suspect
(:mod:`navfuse.gnss.integrity`), it convicts nothing on its own. Figures a
receiver does not report (None, or 0 satellites: KITTI's) are not compared.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional


@dataclass
class QualityWatch:
    h_ratio: float
    sats_jump: int
    memory_s: float
    last: Optional[tuple] = None  # (h_acc_m, n_sats) of the previous fix, None where not reported
    change: Optional[tuple] = None  # (t, what changed) of the newest sudden change

    def evidence(self, t: float, h_acc_m: Optional[float], n_sats: Optional[int]) -> str:
        """What changed suddenly in the receiver's own figures within ``memory_s`` of ``t`` ("" if nothing)."""
        h = h_acc_m if h_acc_m and math.isfinite(h_acc_m) and h_acc_m > 0 else None
        n = n_sats if n_sats else None
        if self.last is not None:
            h0, n0 = self.last
            what = []
            if h is not None and h0 is not None and max(h / h0, h0 / h) >= self.h_ratio:
                what.append(f"h_acc {h0:.2f} -> {h:.2f} m")
            if n is not None and n0 is not None and abs(n - n0) >= self.sats_jump:
                what.append(f"satellites {n0} -> {n}")
            if what:
                self.change = (t, ", ".join(what))
        self.last = (h, n)
        return self.change[1] if self.change is not None and t - self.change[0] <= self.memory_s else ""
