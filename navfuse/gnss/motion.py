"""Does the GNSS move as the IMU does? The offset-free test that re-admission needs.

While the GNSS is kept out, the dead reckoning drifts, and a test of the fix's
offset from it (the gate) can hold out an honest GNSS for good: after a
carry-off that was followed, the GNSS's return to the truth is an offset, and
so is every fix after it. Its *motion* is not. Over a window ``W``:

    d = (p_g(t) - p_g(t - W)) - (p_e(t) - p_e(t - W))

``p_g`` the fixes received, ``p_e`` the estimator's own track (dead reckoning
while the GNSS is out), with

    S_d = 2 sigma_h^2 I + W^2 P_v

(``P_v`` the horizontal velocity covariance now: the dead reckoning's error over
the window grows no faster than its velocity error; taking today's bounds the
window's). ``NIS_d = d^T S_d^-1 d`` is chi-square with 2 degrees of freedom when
the GNSS and the IMU move alike. A carry-off at rate ``r`` gives ``|d| = r W``:
the test also keeps a detected ramp out while it lasts, where the gate alone
would let it back once the dead reckoning's covariance covered its offset.

A pass is no evidence from a receiver that has stopped: one that froze
repeats its last fix, which passes whenever the estimate's own displacement
is inside the test's uncertainty (a dead reckoning whose ``W^2 P_v`` is
large). :meth:`MotionCheck.nis` says so beside ``NIS_d``: the GNSS did not
move at all over the window (under ``STALE_M``, the resolution of MAVLink's
1e-7 degrees) while the estimate moved more than the fixes' own noise
(``3 sqrt(2) sigma_h``). A live receiver on a vehicle at rest still moves by
its noise, and a frozen one on a vehicle at rest is where the vehicle is.
A frozen receiver that keeps its velocity contradicts itself, though:
:class:`StaleRun` compares its run of repeated fixes with the displacement its
own velocity claims, with no IMU at all.
"""
from __future__ import annotations

from bisect import bisect_right
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from navfuse.stats import nis as nis_of

STALE_M = 0.01  # a GNSS that moved less than this over the window repeated its fix


@dataclass
class MotionCheck:
    window_s: float = 10.0
    tol_s: float = 0.6  # a fix this close to t - W stands for it
    fixes: deque = field(default_factory=lambda: deque(maxlen=512))  # (t, p_en) of the fixes received

    def add(self, t: float, p_en: np.ndarray) -> None:
        self.fixes.append((float(t), np.asarray(p_en, float)[:2].copy()))

    def clear(self) -> None:
        """Forget the window (the estimate was reset: its track jumps)."""
        self.fixes.clear()

    def _fix_at(self, t: float) -> Optional[tuple]:
        best = min(self.fixes, key=lambda f: abs(f[0] - t), default=None)
        return best if best is not None and abs(best[0] - t) <= self.tol_s else None

    def nis(self, t: float, p_g_en: np.ndarray, p_e_en: np.ndarray, track_at: Callable[[float], Optional[np.ndarray]],
            sigma_h_m: float, P_v_en: np.ndarray) -> Optional[tuple[float, bool]]:
        """``(NIS_d, stale)`` of the module doc for the fix ``p_g_en`` at ``t`` (``p_e_en`` the estimate then,
        ``track_at(t')`` the estimate's recorded track); None until the window is covered."""
        then = self._fix_at(t - self.window_s)
        if then is None:
            return None
        p_e_then = track_at(then[0])
        if p_e_then is None:
            return None
        W = t - then[0]
        dg = np.asarray(p_g_en, float)[:2] - then[1]
        de = np.asarray(p_e_en, float)[:2] - p_e_then
        S = 2.0 * sigma_h_m**2 * np.eye(2) + W * W * np.asarray(P_v_en, float)[:2, :2]
        stale = bool(np.hypot(*dg) < STALE_M and np.hypot(*de) > 3.0 * np.sqrt(2.0) * sigma_h_m)
        return nis_of(dg - de, S), stale


def track_at(track, t: float) -> Optional[np.ndarray]:
    """The recorded ``track`` (``(t, p_en)`` in time order) at ``t``, linearly interpolated; None outside it."""
    if len(track) < 2 or not track[0][0] <= t <= track[-1][0]:
        return None
    i = min(bisect_right(track, t, key=lambda r: r[0]), len(track) - 1)
    (t0, p0), (t1, p1) = track[i - 1], track[i]
    w = (t - t0) / (t1 - t0) if t1 > t0 else 0.0
    return p0 + w * (p1 - p0)


@dataclass
class StaleRun:
    """A receiver's run of repeated fixes (to ``STALE_M``) and how far its own velocity says it moved over it.

    A live receiver repeats a fix only at rest (the shared logs' honest repeats: at 0.04-0.14 m/s); a frozen one
    repeats its position *and its velocity*. Over the run, ``D = sum_k v_k dt_k`` (``v_k`` the mean of the two
    fixes' velocities, ``T`` the run's span) against the velocity's 1-sigma over the run,
    ``NIS_D = |D|^2 / ((sigma_v T)^2 + 2 STALE_M^2)``: the velocity's error taken as shared by the whole run (the
    conservative reading of a receiver whose velocity error is all shared, as on every shared log), so 2 dof
    however long the run.
    """

    prev: Optional[tuple] = None  # (t, v_en, sigma_v) the receiver gave with its previous fix
    T: float = 0.0
    D: np.ndarray = field(default_factory=lambda: np.zeros(2))

    def add(self, t: float, v_en: Optional[np.ndarray], sigma_v_mps: float, repeated: bool) -> Optional[float]:
        """One fix (``repeated``: its position is the previous one's): ``NIS_D`` of the run so far, or None where
        the fix moved (the run ends) or a velocity is missing."""
        prev, self.prev = self.prev, None if v_en is None else (t, np.asarray(v_en, float)[:2], sigma_v_mps)
        if not repeated or prev is None or self.prev is None:
            self.T, self.D = 0.0, np.zeros(2)
            return None
        dt = t - prev[0]
        self.T, self.D = self.T + dt, self.D + 0.5 * (self.prev[1] + prev[1]) * dt
        return float(self.D @ self.D) / ((max(prev[2], sigma_v_mps) * self.T) ** 2 + 2.0 * STALE_M ** 2)
