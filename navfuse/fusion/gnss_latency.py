"""The GNSS's latency in the Navigator: measured from the log (:mod:`navfuse.gnss.latency`), taken out of each fix.

At every IMU sample the gyro's yaw about the vertical ``psi`` and the horizontal specific force ``F`` are integrated
in ENU with the propagator's attitude (their biases are the fits' own); the trusted fixes of the last
``latency_window_s`` are fitted against both every ``latency_every`` of them. The receiver's own velocity gives the
course where most fixes carry one, else the positions do. The gyro's latency counts once

- it is ``latency_k_se`` standard errors from zero over at least ``latency_min_pairs`` pairs;
- the gyro explains at least ``latency_min_explained`` of the course's turning (the vehicle moves along its heading,
  or at a steady angle to it). Measured: 0.989 on KITTI and 0.9997 on the ArduCopter SITL tlog; 0.04 on the PX4
  octocopter's log, 0.17 on the quadrotor paths, 0.01-0.03 on the simulated Swellendam flights;
- the accelerometer's latency, explaining as much of the velocity's change, agrees with it within
  ``latency_clock_tolerance_s`` and twice their standard errors (:func:`navfuse.gnss.latency.clocks_agree`). The
  gyro times the heading, the accelerometer the velocity, the fixes the course. The simulated multirotor over Turku
  yaws towards its next waypoint and its velocity follows: its fixes are on time (the accelerometer reads
  -0.007 s and -0.017 s on seeds 1 and 2) but its course follows its yaw 0.3 s later (the gyro reads +0.36 s, se
  0.01 s, explaining 0.97). Moved by that reading, the flight's error against its truth (its tlog replayed without
  frames) went from 0.81 to 26.7 m RMSE, 110 m at worst; refused, it stays. The tolerance is for the
  accelerometer's filter: KITTI's reads 0.05 s earlier than its gyro, the SITL tlog's 0.01-0.04 s later.

Until a latency counts (and where none is observable: no turns) fixes are taken at their time stamps. The
accelerometer is rotated to ENU by the estimator's attitude, and its tilt errs: it trails a manoeuvre by a few mrad
(on the test's slalom on-time fixes read 0.1 s early through it, 0.00 s through the true attitude), and a late
receiver's fixes pull it, so that clock reads them nearer on time until the latency is taken out (the slalom's
first fits; KITTI made 0.5 s late reads 0.43 s). Either errs towards a refusal, the safe side.

With ``latency_apply`` (the default) a counted latency ``d`` (standard error ``s``) moves each fix to its time
stamp: the position along the path the prediction flew over the last ``d`` (its velocity, integrated at every IMU
sample: a turn's chord and a change of speed both follow; ``v d`` alone leaves a turn's ``a d^2 / 2``, 0.4 m at
3 m/s^2 and 0.5 s); the receiver's velocity turned by what the gyro turned (``psi(t) - psi(t - d)``; a change of
speed is left); and its claimed horizontal accuracy, where it has one, grown by ``|v_h| s`` in quadrature (what is
left of the latency's error). The fix keeps its time stamp: the smoother's keyframe stays where the IMU is.
Without it the latency is measured and reported (``gnss_latency_measured``, the figures) and the fixes are left.
"""
from __future__ import annotations

import dataclasses
import math
from collections import deque
from typing import Optional

import numpy as np

from navfuse.fusion.config import GnssErrorConfig
from navfuse.geo import LocalFrame, enu_to_ned, ned_to_enu, rot_z
from navfuse.gnss.latency import LatencyFit, accel_latency_fit, clocks_agree, latency_fit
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
        self.clock_tolerance_s = cfg.latency_clock_tolerance_s
        self.fit: Optional[LatencyFit] = None  # the newest fit, counted or not
        self.accel_fit: Optional[LatencyFit] = None  # the same fixes against the accelerometer (the second clock)
        self.counted: Optional[LatencyFit] = None  # the one that counts (taken out of the fixes with latency_apply)
        self._reported: Optional[LatencyFit] = None
        self._refused_reported = False
        self._since = 0
        self.interrupt()

    def interrupt(self) -> None:
        """The IMU's velocity starts again (a re-initialisation): what was collected is dropped, the latency
        kept (it is the receiver's)."""
        self._samples = SampleRows(7)  # t, psi_rad, P_enu (3), F_e, F_n
        self._psi_int_now = 0.0
        self._f_int_now = (0.0, 0.0)  # the horizontal specific force, integrated (floats: the fit stacks them)
        self._p_int_now = np.zeros(3)  # the prediction's velocity, integrated
        self._fixes: deque = deque()  # (t, p_enu, v_enu or None)

    def imu(self, t: float, dt: float, omega_up_radps: float, f_enu_h_mps2: np.ndarray,
            v_enu_mps: np.ndarray) -> None:
        """The gyro's rate about the vertical (ENU up), the horizontal specific force in ENU and the prediction's
        velocity, held over the ``dt`` that ends at ``t`` (the Navigator calls it only where the latency is
        measured: ``enabled``)."""
        self._psi_int_now += omega_up_radps * dt
        self._f_int_now = (self._f_int_now[0] + float(f_enu_h_mps2[0]) * dt,
                           self._f_int_now[1] + float(f_enu_h_mps2[1]) * dt)
        self._p_int_now = self._p_int_now + v_enu_mps * dt
        p = self._p_int_now
        self._samples.append((t, self._psi_int_now, p[0], p[1], p[2], *self._f_int_now))
        self._samples.drop_before(t - self.window_s - 2.0)

    def fix(self, t: float, p_enu: np.ndarray, g: GnssFix) -> Optional[str]:
        """A trusted fix, as the receiver gave it; an event's detail when the latency taken out changes."""
        if not self.enabled or not self._samples:
            return None
        self._fixes.append((t, p_enu, velocity_enu(g)))
        while self._fixes[0][0] < t - self.window_s:
            self._fixes.popleft()
        self._since += 1
        if self._since < self.every:
            return None
        self._since = 0
        self.fit, self.accel_fit = self._measure()
        f = self.fit
        seen = f is not None and f.pairs >= self.min_pairs and f.explained >= self.min_explained and \
            abs(f.latency_s) >= self.k_se * f.se_s
        confirmed = seen and clocks_agree(f, self.accel_fit, self.min_explained, self.clock_tolerance_s)
        self.counted = f if confirmed else None
        return self._report(seen and not confirmed)

    def _measure(self) -> tuple[Optional[LatencyFit], Optional[LatencyFit]]:
        a = self._samples.rows
        t_psi, psi, f_int = a[:, 0].copy(), a[:, 1].copy(), a[:, 5:7].copy()
        t = np.array([r[0] for r in self._fixes])
        vel = [r[2] for r in self._fixes]
        use_velocity = sum(v is not None for v in vel) >= VELOCITY_SHARE * len(vel)
        keep = [i for i, v in enumerate(vel) if v is not None] if use_velocity else range(len(t))
        x = np.array([vel[i] if use_velocity else self._fixes[i][1] for i in keep])
        args = (t[list(keep)], x, t_psi)
        tail = (not use_velocity, MAX_STEP_S, self.min_speed_mps)
        return latency_fit(*args, psi, *tail), accel_latency_fit(*args, f_int, *tail)

    def _report(self, refused: bool) -> Optional[str]:
        old, new = self._reported, self.counted
        refusal = refused and not self._refused_reported
        self._refused_reported = refused
        if old is None and new is None:
            return self._refusal() if refusal else None
        if old is not None and new is not None and \
                abs(new.latency_s - old.latency_s) <= max(2.0 * new.se_s, 0.02):
            return None
        self._reported = new
        if new is None:
            return self._refusal() if refused else (
                f"the GNSS's latency no longer measured ({self._describe(self.fit)}): fixes taken at their "
                f"time stamps")
        return (f"the GNSS's fixes are {new.latency_s:+.3f} s (se {new.se_s:.3f} s) late against the gyro, "
                f"{self._describe(self.accel_fit)} against the accelerometer, from {new.pairs} pairs of course "
                f"changes: " + ("each fix moved to its time stamp" if self.apply else
                                "not taken out (gnss_error.latency_apply is off)"))

    def _refusal(self) -> str:
        f, a = self.fit, self.accel_fit
        return (f"the GNSS's course is {f.latency_s:+.3f} s (se {f.se_s:.3f} s) late against the gyro, but "
                f"{self._describe(a)} against the accelerometer"
                + (f" (explaining {a.explained:.2f} of the velocity's change)" if a is not None else "")
                + ": the course lags the heading (a multirotor that yaws first) or a clock is filtered; "
                  "not counted, fixes taken at their time stamps")

    @staticmethod
    def _describe(fit: Optional[LatencyFit]) -> str:
        return "not observable" if fit is None else f"{fit.latency_s:+.3f} s, se {fit.se_s:.3f} s"

    def corrected(self, g: GnssFix, frame: LocalFrame, p_enu: np.ndarray, v_pred_enu: np.ndarray) -> GnssFix:
        """The fix ``g`` (at ``p_enu``) moved to its time stamp (module doc); itself while no latency counts."""
        d = self.counted
        if d is None or not self.apply or not self._samples:
            return g
        (psi_then, p_then), (psi_now, p_now) = self._at(g.t - d.latency_s), self._at(g.t)
        turn = psi_now - psi_then
        t_newest = float(self._samples.rows[-1, 0])
        ahead_s = max(0.0, g.t - t_newest) - max(0.0, g.t - d.latency_s - t_newest)
        lat, lon, alt = frame.enu_to_lla(p_enu + (p_now - p_then) + v_pred_enu * ahead_s)
        vel = g.vel_ned_mps
        if vel is not None:
            vel = enu_to_ned(rot_z(turn) @ ned_to_enu(np.asarray(vel, float)))
        h_acc = g.h_acc_m
        if h_acc is not None and math.isfinite(h_acc):
            h_acc = math.hypot(h_acc, float(np.hypot(*v_pred_enu[:2])) * d.se_s)
        return dataclasses.replace(g, lat_deg=float(lat), lon_deg=float(lon), alt_m=float(alt),
                                   vel_ned_mps=vel, h_acc_m=h_acc)

    def _at(self, t: float) -> tuple[float, np.ndarray]:
        """``(psi, P)`` at ``t``, linear between samples, held past either end (a fix may be stamped after the
        newest sample: the chord's part beyond it is the prediction's velocity times the time)."""
        a = self._samples.rows
        k = int(np.searchsorted(a[:, 0], t, side="right")) - 1  # the newest sample at or before t
        if k < 0:
            return a[0, 1], a[0, 2:5].copy()  # not a view: the rows move when the store is full
        earlier, later = a[k], a[min(k + 1, len(a) - 1)]
        w = (t - earlier[0]) / (later[0] - earlier[0]) if later[0] > earlier[0] else 1.0
        return earlier[1] + (later[1] - earlier[1]) * w, earlier[2:5] + (later[2:5] - earlier[2:5]) * w

    @property
    def figures(self) -> dict:
        f = self.fit
        if f is None:
            return {}
        return {"gnss_latency_s": round(f.latency_s, 4), "gnss_latency_explained": round(f.explained, 4),
                "gnss_latency_se_s": round(f.se_s, 4) if math.isfinite(f.se_s) else None,
                "gnss_latency_pairs": f.pairs, "gnss_latency_counted": self.counted is not None,
                **_accel_figures(self.accel_fit),
                "gnss_latency_taken_out": self.counted is not None and self.apply}


class SampleRows:
    """Rows of ``width`` floats, appended at the end and dropped from the front, in one array: a fit reads the
    window's columns as slices (a deque of tuples was copied through Python at every fit, 30 000 samples of a
    100 Hz IMU's 300 s). ``rows`` is a view, oldest first."""

    def __init__(self, width: int, capacity: int = 1024):
        self._a = np.empty((capacity, width))
        self._lo = self._hi = 0

    def __len__(self) -> int:
        return self._hi - self._lo

    @property
    def rows(self) -> np.ndarray:
        return self._a[self._lo:self._hi]

    def append(self, row: tuple) -> None:
        if self._hi == len(self._a):  # full: the rows kept move to the front, into twice the room if they need it
            n = len(self)
            a = np.empty((2 * len(self._a), self._a.shape[1])) if 2 * n > len(self._a) else self._a
            a[:n] = self._a[self._lo:self._hi]
            self._a, self._lo, self._hi = a, 0, n
        self._a[self._hi] = row
        self._hi += 1

    def drop_before(self, t: float) -> None:
        """The rows whose first column is under ``t`` go (the times increase)."""
        while self._lo < self._hi and self._a[self._lo, 0] < t:
            self._lo += 1


def _accel_figures(f: Optional[LatencyFit]) -> dict:
    if f is None:
        return {"gnss_latency_accel_s": None}
    return {"gnss_latency_accel_s": round(f.latency_s, 4),
            "gnss_latency_accel_se_s": round(f.se_s, 4) if math.isfinite(f.se_s) else None,
            "gnss_latency_accel_explained": round(f.explained, 4)}
