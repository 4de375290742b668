"""The GNSS-only baseline: the receiver's fixes as the estimate (what a map display shows without fusion).

One output per GNSS fix: its position in a local ENU frame anchored at the
first fix, its velocity when reported, attitude unknown (identity, flagged),
covariance from the reported accuracies (``gnss_sigmas``). It follows a spoofer
exactly: that is its purpose in a comparison.
"""
from __future__ import annotations

import numpy as np

from navfuse.fusion.config import NavigatorConfig, gnss_sigmas
from navfuse.fusion.filter_base import WithoutSmoother
from navfuse.geo import LocalFrame
from navfuse.types import GnssFix, GnssState, NavSolution


class GnssOnly(WithoutSmoother):
    """An :class:`~navfuse.fusion.estimator.Estimator` that takes the receiver's word for everything."""

    def __init__(self, cfg: NavigatorConfig = NavigatorConfig()):
        self.cfg = cfg
        self.frame = None
        self.events: list = []
        self.counters = {"fixes": 0}
        self.update_ms: list = []
        self.smoothed: list = []
        self._last = None

    def step(self, m) -> list[NavSolution]:
        if not isinstance(m, GnssFix) or m.fix_type < 3:
            return []
        if self.frame is None:
            self.frame = LocalFrame(m.lat_deg, m.lon_deg, m.alt_m)
            self.events.append({"t": m.t, "kind": "origin", "detail": "local ENU origin at the first fix"})
        p = self.frame.lla_to_enu(m.lat_deg, m.lon_deg, m.alt_m)
        v = np.zeros(3) if m.vel_ned_mps is None else np.asarray(m.vel_ned_mps, float)[[1, 0, 2]] * [1, 1, -1]
        sh, sv = gnss_sigmas(m, self.cfg)
        cov = np.diag([np.pi ** 2] * 3 + [sh ** 2, sh ** 2, sv ** 2] + [1.0] * 3)
        sol = NavSolution(m.t, p, v, np.eye(3), GnssState.TRUSTED, ("no_attitude",),
                          (m.lat_deg, m.lon_deg, m.alt_m), cov)
        self.counters["fixes"] += 1
        self._last = sol
        return [sol]

    def predict(self, t: float):
        return self._last

