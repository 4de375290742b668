"""The GNSS error the estimate inherits: the receiver's correlated error as a consider covariance.

A receiver's error is mostly shared by consecutive fixes (atmosphere,
multipath, orbits: correlated over minutes). The graph fuses each fix as
independent, so ``N`` fixes average its horizontal variance down to about
``s^2 / N``, while the estimate, which follows the GNSS, carries the shared
part ``b`` whole. ``b`` is not observable from the IMU and the GNSS alone (the
IMU sees motion, not where the receiver's error sits), so it is not estimated;
its variance is *considered* (Schmidt): the published horizontal covariance is
the graph's plus ``C``, the variance of what of ``b`` the estimate still carries:

* a GNSS fix fused: ``C = sigma_b^2`` (the estimate follows the GNSS);
* no GNSS (a denial, a rejection): ``C`` stays (the dead reckoning carries the
  offset it started from; it does not decorrelate as the receiver's error does);
* an independent fix fused (a camera): the graph moves the estimate by its
  gain ``K = P / (P + R)`` toward it (``P`` the graph's own horizontal variance
  at the fix, ``R`` the fix's), so the inherited part scales by ``(1 - K)^2``.

A GNSS innovation never sees ``C`` (the fix carries the same ``b``); what is
independent of the GNSS does: the published pose, a camera's prior and NIS.

**``sigma_b`` from the log.** The receiver's accuracy ``s`` (``h_acc``, per
axis) is the total error of one fix: ``s^2 = sigma_w^2 + sigma_b^2``. The
trusted fixes' innovations measure the white fraction ``f``
(:mod:`navfuse.gnss.split`): ``sigma_b^2 = (1 - f) s^2``. A receiver whose
``h_acc`` is honest and white gives ``f ~ 1`` (``C ~ 0``); one whose fixes move
far less than it claims gives ``f ~ 0``: its claim is taken as the error the
estimate shares (an ``h_acc`` that is simply pessimistic about white noise
looks the same, so the covariance errs large). Until ``min_fixes`` trusted
fixes are in, ``f = 0``.

**Beyond the claim.** A receiver whose shared error exceeds its claim (a
claim that shrinks while the error does not) is carried at its claim's share
by the rule above. Its own velocity shows more (:mod:`navfuse.gnss.walk`: the
track less the integrated velocity walks with ``b``); that measure ``W`` is
carried beside ``C``, by the same rules, and the published covariance takes
the larger, ``max(C, W)``. The monitor keeps ``C``: its tests are of fixes that
carry the same shared error. Only until the innovations are measured does it
read the walk (:attr:`InheritedGnssError.walk_variance`, the receiver's figure,
not the carried one): its whole sigma is then at least the walk's
(:mod:`navfuse.gnss.integrity`, "Before the innovations are measured").

The same trusted fixes give the integrity monitor its measured test
(:mod:`navfuse.gnss.integrity`, "Measured S"): ``f``, ``C`` and ``k``, the
scale that brings the 99th percentile of their NIS against ``P + f s^2`` to
chi-square(2)'s (:func:`~navfuse.gnss.split.tail_scale`; at least 1).
"""
from __future__ import annotations

import math
from collections import deque
from typing import Optional

import numpy as np

from navfuse.fusion.config import GnssErrorConfig
from navfuse.gnss.integrity import InnovationStats
from navfuse.gnss.split import InnovationSplit
from navfuse.gnss.walk import SharedWalk

WALK_REPORT_CHANGE = 0.25  # an event when the walk's sigma moves by this fraction of the one last reported


def carried_after_fix(C: float, P_graph: float, R_fix: float) -> float:
    """What of the inherited variance ``C`` stays after an independent fix of variance ``R_fix`` is fused where
    the graph's own variance is ``P_graph``: ``(1 - K)^2 C`` with ``K = P_graph / (P_graph + R_fix)``."""
    if not (P_graph >= 0 and R_fix >= 0 and P_graph + R_fix > 0 and math.isfinite(P_graph + R_fix)):
        return C
    keep = R_fix / (P_graph + R_fix)
    return C * keep * keep


class InheritedGnssError:
    """``C`` and ``W`` (m^2, each horizontal axis) over time, the white fraction and the walk they come from
    (module doc); ``tau_s`` the shared error's correlation time the walk assumes (:mod:`navfuse.gnss.walk`)."""

    def __init__(self, cfg: GnssErrorConfig, horizon_s: float, tau_s: float = math.inf):
        self.cfg, self.horizon_s = cfg, horizon_s
        self.split = InnovationSplit(cfg.min_fixes, cfg.window, cfg.every, cfg.report_change)
        self.walk = SharedWalk(cfg.walk_window_s, cfg.accuracy_max_gap_s, cfg.walk_min_windows, tau_s) \
            if cfg.enabled and cfg.walk else None
        self._walk_reported: Optional[float] = None  # the walk's sigma last reported
        self._history: deque = deque()  # (t, max(C, W)) change points, the newest last
        self.C = 0.0  # the claim's shared part carried: the monitor's
        self.W = 0.0  # the walk's, carried by the same rules

    def observe(self, nu_en: np.ndarray, P_en: np.ndarray, sigma_h_m: float) -> Optional[str]:
        """A trusted fix's horizontal innovation ``nu_en`` against the prediction of covariance ``P_en``;
        an event's text when the white fraction was measured, or re-measured and moved."""
        if not self.cfg.enabled:
            return None
        if not self.split.add(nu_en, P_en, sigma_h_m ** 2):
            return None
        sp = self.split
        s = sp.claimed_sigma()
        return (f"the receiver's {s:.2f} m is {sp.fraction:.0%} white (sigma_w {s * math.sqrt(sp.fraction):.2f}"
                f" m) and {1 - sp.fraction:.0%} shared by consecutive fixes (sigma_b "
                f"{s * math.sqrt(1 - sp.fraction):.2f} m, carried by the estimate) over {len(sp)} trusted fixes; "
                f"their innovations' tail scales the monitor's covariance {sp.nis_scale:.2f} x")

    def track(self, t: float, p_en: np.ndarray, v_en: Optional[np.ndarray], trusted: bool) -> Optional[str]:
        """A fix's position and velocity (None: none) for the walk, ``trusted`` as the monitor judged it; an
        event's text when the walk's figure was measured, or re-measured and moved."""
        if self.walk is None or not self.walk.add(t, p_en, v_en, trusted) or self.walk.variance <= 0.0:
            return None
        s, last = math.sqrt(self.walk.variance), self._walk_reported
        if last is not None and abs(s - last) <= WALK_REPORT_CHANGE * last:
            return None
        self._walk_reported = s
        return (f"the receiver's track leaves its own velocity as a shared error of sigma {s:.2f} m would "
                f"(tau {self.walk.tau_s:g} s); carried where it exceeds the claim's shared part")

    def gnss_fused(self, t: float, sigma_h_m: float) -> None:
        """A GNSS fix of horizontal sigma ``sigma_h_m`` fused at ``t``: the estimate carries its shared error."""
        if not self.cfg.enabled:
            self._set(t, 0.0, 0.0)
            return
        self._set(t, (1.0 - self.split.fraction) * sigma_h_m ** 2, self.walk.variance if self.walk else 0.0)

    def fix_fused(self, t: float, P_graph: float, R_fix: float) -> None:
        """An independent fix of horizontal variance ``R_fix`` fused at ``t`` where the graph's is ``P_graph``."""
        self._set(t, carried_after_fix(self.C, P_graph, R_fix), carried_after_fix(self.W, P_graph, R_fix))

    @property
    def walk_variance(self) -> float:
        """The walk's figure as the receiver shows it now (m^2, each horizontal axis; 0 without a walk)."""
        return self.walk.variance if self.walk is not None else 0.0

    @property
    def published(self) -> float:
        """What the published covariance adds to each horizontal axis: ``max(C, W)`` (module doc)."""
        return max(self.C, self.W)

    def at(self, t: float) -> float:
        """The published figure as it was at ``t`` (the smoothed keyframes are read out a lag late)."""
        for t_c, published in reversed(self._history):
            if t_c <= t + 1e-9:
                return published
        return self._history[0][1] if self._history else self.published

    def _set(self, t: float, C: float, W: float) -> None:
        if self._history and abs(self.C - C) < 1e-12 and abs(self.W - W) < 1e-12:
            return
        self.C, self.W = C, W
        self._history.append((t, self.published))
        while len(self._history) > 1 and self._history[1][0] < t - self.horizon_s:
            self._history.popleft()

    @property
    def test(self) -> Optional[InnovationStats]:
        """``(k, f, C)`` for the integrity monitor's measured S (:mod:`navfuse.gnss.integrity`), once measured."""
        sp = self.split
        return InnovationStats(sp.nis_scale, sp.fraction, self.C, sp.whole_scale) if sp.measured else None

    @property
    def figures(self) -> dict:
        sp = self.split
        return {"gnss_white_fraction": round(sp.fraction, 3), "gnss_white_measured": sp.measured,
                "gnss_nis_scale": round(sp.nis_scale, 3),
                "gnss_walk_sigma_m": round(math.sqrt(self.walk.variance), 3) if self.walk else 0.0}
