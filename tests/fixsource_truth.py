"""A test-only fix source: the simulator's truth at the frame's time, 2 m sigma (what a perfect matcher gives).

It shows what adding a fix source takes: this one class (``name``, ``suits``,
``register``, a config class) and one entry in
``navfuse.register.registry.FIX_SOURCES``.
"""
from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from navfuse.register.base import FixResult, GateConfig, gated
from navfuse.types import PoseFix


@dataclass
class TruthFixConfig(GateConfig):
    sigma_m: float = 2.0
    truth_csv: str = ""  # the flight's truth.csv (t, lat, lon, alt, ...)


class TruthFix:
    name = "truth"

    def __init__(self, world, cfg: TruthFixConfig):
        self.world, self.cfg = world, cfg
        with open(Path(cfg.truth_csv), newline="") as f:
            rows = [[float(r["t"]), float(r["lat"]), float(r["lon"]), float(r["alt"])] for r in csv.DictReader(f)]
        self.truth = np.array(rows)

    def suits(self, frame, p_enu):
        return True, "every view (test source)"

    def register(self, frame, prior_p_enu, prior_cov_p=None, gate=True) -> FixResult:
        t, lat, lon, alt = (np.interp(frame.t, self.truth[:, 0], self.truth[:, k]) for k in range(4))
        p = np.asarray(self.world.frame.lla_to_enu(lat, lon, alt), float)
        q: dict = {}
        fix = PoseFix(frame.t, p, np.eye(3) * self.cfg.sigma_m ** 2, self.name, q)
        return gated(frame.t, fix, prior_p_enu, prior_cov_p, gate, self.cfg, q)
