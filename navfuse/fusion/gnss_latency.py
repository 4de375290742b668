"""The GNSS's latency in the Navigator: measured from the log (:mod:`navfuse.gnss.latency`), taken out of each fix.

The gyro's yaw about the vertical ``psi`` is integrated at every sample with the propagator's attitude (its bias
is the fit's); the trusted fixes of the last ``latency_window_s`` are fitted against it every
``latency_every`` of them. The receiver's own velocity gives the course where most fixes carry one, else the
positions do. A latency counts once it is ``latency_k_se`` standard errors from zero over at least
``latency_min_pairs`` pairs, and the gyro explains at least ``latency_min_explained`` of the course's turning
(the vehicle moves along its heading, or at a steady angle to it). Measured: 0.989 on KITTI and 0.9997 on the
ArduCopter SITL tlog; 0.04 on the PX4 octocopter's log, where the fit reads -0.6 s with a standard error of
0.2 s on fixes made 0.2 s late. Until a latency counts (and where none is observable: no turns) fixes are taken
at their time stamps.

With ``latency_apply``, a counted latency ``d`` (standard error ``s``) moves each fix to its time stamp: the
position along the chord the vehicle flew over the last ``d``, ``d`` times the prediction's velocity ``v`` turned
back by half what the gyro turned over it (``psi(t) - psi(t - d)``: a steady turn's chord points along the tangent
at its middle; ``v d`` alone leaves a turn's ``a d^2 / 2``, 0.4 m at 3 m/s^2 and 0.5 s); the receiver's velocity
turned by what the gyro turned (a change of speed is left); and its claimed horizontal accuracy, where it has one,
grown by ``|v_h| s`` in quadrature (what is left of the latency's error). The fix keeps its time stamp: the
smoother's keyframe stays where the IMU is.

**Why ``latency_apply`` is off by default.** The gyro times the heading; the fixes time the course. Where the
course follows the heading at once (a car: KITTI's read -0.002 s, the SITL copter's 0.074 s, the receiver's own),
the two are the same clock. The simulated multirotor over Turku yaws towards its next waypoint and its velocity
follows: its true course matches its true yaw 0.3 s earlier, while its fixes match the truth at their own time
stamps, and the fit reads that lag as a 0.30-0.36 s latency (se 0.01 s, the gyro explaining 0.92-0.98 of the
turning). Moved by it, the Turku flight's error against its truth (its tlog replayed without frames) went 0.81 ->
26.7 m RMSE, 110 m at worst. The accelerometer times the velocity's own change and would tell the two apart, but it
is often filtered (KITTI's lags its gyro by 0.04 s): counting a latency only where both clocks agree is the next
step. Until then the latency is measured and reported (``gnss_latency_measured``, the figures), and taken out only
where the user says the course follows the heading.
"""
from __future__ import annotations

import dataclasses
import math
from collections import deque
from typing import Optional

import numpy as np

from navfuse.fusion.config import GnssErrorConfig
from navfuse.geo import LocalFrame, enu_to_ned, ned_to_enu, rot_z
from navfuse.gnss.latency import LatencyFit, latency_fit
from navfuse.gnss.velocity import velocity_enu
from navfuse.types import GnssFix

MAX_STEP_S = 1.5  # consecutive fixes further apart make no pair (the IMU's velocity drifts between them)
VELOCITY_SHARE = 0.8  # the receiver's velocity is used where this share of the window's fixes carry one


class GnssLatency:
    """The latency measured and taken out (module doc); ``figures`` for the run's record."""

    def __init__(self, cfg: GnssErrorConfig):
        self.enabled, self.apply = cfg.latency, cfg.latency_apply
        self.window_s, self.every = cfg.latency_window_s, cfg.latency_every
        self.min_pairs, self.k_se = cfg.latency_min_pairs, cfg.latency_k_se
        self.min_speed_mps, self.min_explained = cfg.latency_min_speed_mps, cfg.latency_min_explained
        self.fit: Optional[LatencyFit] = None  # the newest fit, counted or not
        self.counted: Optional[LatencyFit] = None  # the one that counts (taken out of the fixes with latency_apply)
        self._reported: Optional[LatencyFit] = None
        self._since = 0
        self.interrupt()

    def interrupt(self) -> None:
        """The IMU's velocity starts again (a re-initialisation): what was collected is dropped, the latency
        kept (it is the receiver's)."""
        self._psi: deque = deque()  # (t, psi_rad)
        self._psi_now = 0.0
        self._fixes: deque = deque()  # (t, p_enu, v_enu or None)

    def imu(self, t: float, dt: float, omega_up_radps: float) -> None:
        """The gyro's rate about the vertical (ENU up) held over the ``dt`` that ends at ``t`` (the Navigator calls
        it only where the latency is measured: ``enabled``)."""
        self._psi_now += omega_up_radps * dt
        self._psi.append((t, self._psi_now))
        while self._psi[0][0] < t - self.window_s - 2.0:
            self._psi.popleft()

    def fix(self, t: float, p_enu: np.ndarray, g: GnssFix) -> Optional[str]:
        """A trusted fix, as the receiver gave it; an event's detail when the latency taken out changes."""
        if not self.enabled or not self._psi:
            return None
        self._fixes.append((t, p_enu, velocity_enu(g)))
        while self._fixes[0][0] < t - self.window_s:
            self._fixes.popleft()
        self._since += 1
        if self._since < self.every:
            return None
        self._since = 0
        self.fit = self._measure()
        f = self.fit
        counted = f is not None and f.pairs >= self.min_pairs and f.explained >= self.min_explained and \
            abs(f.latency_s) >= self.k_se * f.se_s
        self.counted = self.fit if counted else None
        return self._report()

    def _measure(self) -> Optional[LatencyFit]:
        t_psi, psi = (np.array(c) for c in zip(*self._psi))
        t = np.array([r[0] for r in self._fixes])
        vel = [r[2] for r in self._fixes]
        use_velocity = sum(v is not None for v in vel) >= VELOCITY_SHARE * len(vel)
        keep = [i for i, v in enumerate(vel) if v is not None] if use_velocity else range(len(t))
        x = np.array([vel[i] if use_velocity else self._fixes[i][1] for i in keep])
        return latency_fit(t[list(keep)], x, t_psi, psi, not use_velocity, MAX_STEP_S, self.min_speed_mps)

    def _report(self) -> Optional[str]:
        old, new = self._reported, self.counted
        if old is None and new is None:
            return None
        if old is not None and new is not None and \
                abs(new.latency_s - old.latency_s) <= max(2.0 * new.se_s, 0.02):
            return None
        self._reported = new
        if new is None:
            return (f"the GNSS's latency no longer measured ({self._describe(self.fit)}): fixes taken at their "
                    f"time stamps")
        return (f"the GNSS's fixes are {new.latency_s:+.3f} s (se {new.se_s:.3f} s) late against the IMU, from "
                f"{new.pairs} pairs of course changes: " + ("each fix moved to its time stamp" if self.apply else
                                                           "not taken out (gnss_error.latency_apply is off: the "
                                                           "vehicle's course may lag its heading)"))

    @staticmethod
    def _describe(fit: Optional[LatencyFit]) -> str:
        return "not observable" if fit is None else f"{fit.latency_s:+.3f} s, se {fit.se_s:.3f} s"

    def corrected(self, g: GnssFix, frame: LocalFrame, p_enu: np.ndarray, v_pred_enu: np.ndarray) -> GnssFix:
        """The fix ``g`` (at ``p_enu``) moved to its time stamp (module doc); itself while no latency counts."""
        d = self.counted
        if d is None or not self.apply or not self._psi:
            return g
        turn = self._psi_now - self._psi_at(g.t - d.latency_s)
        lat, lon, alt = frame.enu_to_lla(p_enu + d.latency_s * rot_z(-0.5 * turn) @ v_pred_enu)
        vel = g.vel_ned_mps
        if vel is not None:
            vel = enu_to_ned(rot_z(turn) @ ned_to_enu(np.asarray(vel, float)))
        h_acc = g.h_acc_m
        if h_acc is not None and math.isfinite(h_acc):
            h_acc = math.hypot(h_acc, float(np.hypot(*v_pred_enu[:2])) * d.se_s)
        return dataclasses.replace(g, lat_deg=float(lat), lon_deg=float(lon), alt_m=float(alt),
                                   vel_ned_mps=vel, h_acc_m=h_acc)

    def _psi_at(self, t: float) -> float:
        """``psi`` at ``t``, linear between samples; searched from the newest (``t`` is at most a second back)."""
        later = self._psi[-1]
        for earlier in reversed(self._psi):
            if earlier[0] <= t:
                (t0, p0), (t1, p1) = earlier, later
                return p0 + (p1 - p0) * ((t - t0) / (t1 - t0) if t1 > t0 else 1.0)
            later = earlier
        return later[1]

    @property
    def figures(self) -> dict:
        f = self.fit
        if f is None:
            return {}
        return {"gnss_latency_s": round(f.latency_s, 4), "gnss_latency_explained": round(f.explained, 4),
                "gnss_latency_se_s": round(f.se_s, 4) if math.isfinite(f.se_s) else None,
                "gnss_latency_pairs": f.pairs, "gnss_latency_counted": self.counted is not None,
                "gnss_latency_taken_out": self.counted is not None and self.apply}

