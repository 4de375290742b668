"""What becomes of one GNSS fix: the integrity monitor's verdict on its position, the gate's on its velocity.

``GnssAdmission.position`` asks the monitor (:mod:`navfuse.gnss.integrity`)
about the fix against the IMU prediction (its position innovation, the
receiver's jamming/spoofing flags as evidence, its accuracy and satellite
count as evidence): the fix's sigma scale, or None to keep it out.
``GnssAdmission.velocity`` gates the receiver's velocity
(:mod:`navfuse.gnss.velocity`): a weight, or None to leave it out. Each
records its normalised innovation, ``(t, source, NIS, dof, used)``, and counts
what it refused.
"""
from __future__ import annotations

import math
from collections import deque
from typing import Optional

import numpy as np

from navfuse.gnss.integrity import InnovationStats, IntegrityMonitor
from navfuse.gnss.velocity import VelocityGate
from navfuse.types import GnssFix, NavSolution

FLAG_DETECTED = 3  # MAVLink GPS_JAMMING_STATE / GPS_SPOOFING_STATE: detected


class GnssAdmission:
    def __init__(self, monitor: IntegrityMonitor, counters: dict, innovations_sink):
        self.monitor, self.counters = monitor, counters
        self._innovations = innovations_sink  # called with (t, source, NIS, dof, used)
        self.gate = VelocityGate()
        # (t, state, NIS, reason) of the fixes the monitor kept out, the latest 10 000 (counters: all of them)
        self.rejected: deque = deque(maxlen=10_000)

    def reset(self) -> None:
        self.gate = VelocityGate()

    def position(self, g: GnssFix, p_enu: np.ndarray, sigma_h_m: float, sol: NavSolution,
                 measured: Optional[InnovationStats] = None) -> Optional[float]:
        """The monitor's verdict on fix ``g`` at ``p_enu`` (ENU, m) against the prediction ``sol``: its sigma
        scale, or None (``measured``: the log's innovation statistics, ``(k, f, C)``, for the monitor's measured S;
        ``k`` times the velocity gate's learnt scale, what the velocities show of the prediction's covariance)."""
        v_g = None if g.vel_ned_mps is None else np.asarray(g.vel_ned_mps, float)[[1, 0, 2]] * [1, 1, -1]
        self.monitor.observe_gnss(g.t, p_enu, v_g, sigma_h_m)
        flagged = g.spoofing_state == FLAG_DETECTED or g.jamming_state == FLAG_DETECTED
        decision = self.monitor.check(g.t, (p_enu - sol.p_enu)[:2], sol.covariance[3:5, 3:5], sigma_h_m,
                                      spoof_flag=flagged, p_pred_en=sol.p_enu[:2], quality=(g.h_acc_m, g.n_sats),
                                      P_vel_en=sol.covariance[6:8, 6:8] * self.gate.scale,
                                      measured=None if measured is None else measured.scaled(self.gate.scale))
        self._innovations((g.t, "gnss", decision.nis, 2, bool(decision.use)))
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
        weight, nis, n = self.gate.weigh(v_enu, sol.v_enu, np.asarray(sol.covariance)[6:9, 6:9], sigma_mps,
                                         self.monitor.quiet)
        if not math.isfinite(nis):
            return weight
        self._innovations((g.t, "gnss_velocity", nis, n, weight is not None))
        if weight is None:
            self.counters["gnss_velocity_rejected"] = self.counters.get("gnss_velocity_rejected", 0) + 1
        elif weight != 1.0:
            self.counters["gnss_velocity_downweighted"] = self.counters.get("gnss_velocity_downweighted", 0) + 1
        return weight

