"""What becomes of one GNSS fix: the integrity monitor's verdict on its position, the gate's on its velocity.

``GnssAdmission.position`` asks the monitor (:mod:`navfuse.gnss.integrity`)
about the fix against the IMU prediction (its position innovation, the
receiver's jamming/spoofing flags as evidence, its accuracy and satellite
count as evidence): the fix's sigma scale, or None to keep it out.
``GnssAdmission.velocity`` gates the receiver's velocity
(:mod:`navfuse.gnss.velocity`): a weight, or None to leave it out. Each
records its normalised innovation, ``(t, source, NIS, dof, used)``, and counts
what it refused. The velocities fused with full trust (the position at its own
sigma, the monitor quiet, the velocity at weight 1) are the log's own measure
of the receiver's velocity error (:mod:`navfuse.gnss.split`): once measured,
the gate tests with it ("Measured S" in :mod:`navfuse.gnss.velocity`), and
each re-measure that moves the white fraction is a ``gnss_velocity_calibrated``
event among the monitor's.
"""
from __future__ import annotations

import math
from collections import deque
from typing import Optional

import numpy as np

from navfuse.gnss.integrity import InnovationStats, IntegrityMonitor
from navfuse.gnss.split import InnovationSplit
from navfuse.gnss.velocity import VelocityGate
from navfuse.types import GnssFix, NavSolution

FLAG_DETECTED = 3  # MAVLink GPS_JAMMING_STATE / GPS_SPOOFING_STATE: detected


class GnssAdmission:
    def __init__(self, monitor: IntegrityMonitor, counters: dict, innovations_sink, split=None):
        """``split``: how the velocity split is measured (``enabled``, ``min_fixes``, ``window``, ``every``,
        ``report_change``, as the navigator's ``gnss_error`` config); None: not measured."""
        self.monitor, self.counters = monitor, counters
        self._innovations = innovations_sink  # called with (t, source, NIS, dof, used)
        self.gate = VelocityGate()
        # the log's receiver: kept across resets
        self.velocity_split = InnovationSplit(split.min_fixes, split.window, split.every, split.report_change) \
            if split is not None and split.enabled else None
        self._position_scale: Optional[float] = None  # the latest position verdict's
        # (t, state, NIS, reason) of the fixes the monitor kept out, the latest 10 000 (counters: all of them)
        self.rejected: deque = deque(maxlen=10_000)

    def reset(self) -> None:
        self.gate = VelocityGate()

    def position(self, g: GnssFix, p_enu: np.ndarray, sigma_h_m: float, sol: NavSolution,
                 measured: Optional[InnovationStats] = None, vel_sigma_mps: float = math.nan) -> Optional[float]:
        """The monitor's verdict on fix ``g`` at ``p_enu`` (ENU, m) against the prediction ``sol``: its sigma
        scale, or None (``measured``: the log's innovation statistics, ``(k, f, C)``, for the monitor's measured S;
        ``k`` times the velocity gate's learnt scale, what the velocities show of the prediction's covariance;
        ``vel_sigma_mps`` the receiver velocity's 1-sigma, for the monitor's test of a frozen receiver)."""
        v_g = None if g.vel_ned_mps is None else np.asarray(g.vel_ned_mps, float)[[1, 0, 2]] * [1, 1, -1]
        self.monitor.observe_gnss(g.t, p_enu, v_g, sigma_h_m, vel_sigma_mps)
        flagged = g.spoofing_state == FLAG_DETECTED or g.jamming_state == FLAG_DETECTED
        decision = self.monitor.check(g.t, (p_enu - sol.p_enu)[:2], sol.covariance[3:5, 3:5], sigma_h_m,
                                      spoof_flag=flagged, p_pred_en=sol.p_enu[:2], quality=(g.h_acc_m, g.n_sats),
                                      P_vel_en=sol.covariance[6:8, 6:8] * self.gate.scale,
                                      measured=None if measured is None else measured.scaled(self.gate.scale))
        self._innovations((g.t, "gnss", decision.nis, 2, bool(decision.use)))
        self._position_scale = decision.sigma_scale if decision.use else None
        if not decision.use:
            self.counters["gnss_rejected"] = self.counters.get("gnss_rejected", 0) + 1
            self.rejected.append((g.t, decision.state, decision.nis, decision.reason))
            self.gate.reset()  # "in a row" counts admitted fixes
            return None
        return decision.sigma_scale

    def velocity(self, g: GnssFix, v_enu: Optional[np.ndarray], sol: Optional[NavSolution],
                 sigma_mps: float) -> Optional[float]:
        """The receiver velocity's weight (1 when there is none to judge), or None to leave it out."""
        if v_enu is None or sol is None:
            return 1.0
        quiet = self.monitor.quiet
        P_v = np.asarray(sol.covariance)[6:9, 6:9]
        weight, nis, n = self.gate.weigh(v_enu, sol.v_enu, P_v, sigma_mps, quiet, self._velocity_test)
        if not math.isfinite(nis):
            return weight
        self._innovations((g.t, "gnss_velocity", nis, n, weight is not None))
        if weight is None:
            self.counters["gnss_velocity_rejected"] = self.counters.get("gnss_velocity_rejected", 0) + 1
        elif weight != 1.0:
            self.counters["gnss_velocity_downweighted"] = self.counters.get("gnss_velocity_downweighted", 0) + 1
        elif quiet and self._position_scale == 1.0:
            self._learn(g.t, (v_enu - sol.v_enu)[:2], P_v[:2, :2], sigma_mps)
        return weight

    @property
    def _velocity_test(self) -> Optional[InnovationStats]:
        sp = self.velocity_split
        if sp is None or not sp.measured or not self.monitor.cfg.measured_test:
            return None
        return InnovationStats(sp.nis_scale, sp.fraction, 0.0)

    def _learn(self, t: float, d_en: np.ndarray, P_en: np.ndarray, sigma_mps: float) -> None:
        """A velocity fused with full trust joins the split; a re-measure that moved it is an event."""
        sp = self.velocity_split
        if sp is None or not sp.add(d_en, P_en, sigma_mps ** 2):
            return
        self.monitor.events.append({
            "t": round(float(t), 6), "kind": "gnss_velocity_calibrated", "state": self.monitor.state,
            "detail": f"the receiver's velocity ({sp.claimed_sigma():.2f} m/s claimed) is {sp.fraction:.0%} white "
                      f"over {len(sp)} trusted velocities; their innovations' tail scales the velocity gate's "
                      f"covariance {sp.nis_scale:.2f} x", **self.figures})

    @property
    def figures(self) -> dict:
        """The velocity split's figures (empty when it is not measured)."""
        sp = self.velocity_split
        return {} if sp is None else {"gnss_velocity_white_fraction": round(sp.fraction, 3),
                                      "gnss_velocity_white_measured": sp.measured,
                                      "gnss_velocity_nis_scale": round(sp.nis_scale, 3)}
