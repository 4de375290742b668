"""Does the receiver deliver the accuracy it claims? A scale on its ``h_acc`` from the log's own fix-to-fix steps.

A receiver reports its horizontal accuracy ``s`` (``h_acc``, 1 sigma per axis). Many claim less error than
they deliver (multipath, a claimed RTK fix that is float, a figure from a filter's own covariance). A
navigator that believes the claim is overconfident, and a monitor that tests against it convicts an honest
GNSS: on the shared logs with white noise of 1.5 times the claim added, 11 ``spoof_confirmed`` on the SITL
tlog and 2.4 m RMSE against 0.27 m without the monitor; at twice the claim 35 m against 0.37 m.

**The test.** Between consecutive fixes ``k-1`` and ``k`` the IMU alone carries the estimate:

    d = (p_k - p_{k-1}) - (p^-_k - p^+_{k-1}),

``p_k`` the fix, ``p^-_k`` the prediction at fix ``k``, ``p^+_{k-1}`` the estimate once fix ``k-1`` was
judged (fused or not). Per axis ``d = (w_k - w_{k-1}) + (b_k - b_{k-1}) - e``: ``w`` the receiver's white
error, ``b`` its shared error (it moves little between fixes), ``e`` the propagation's error over the
interval, of variance ``P_e = P^-_k - P^+_{k-1}`` (the growth of the position variance; what the estimate
itself got wrong at ``k-1`` cancels, since both ends carry it). With an honest claim ``var(w) <= s^2``, so

    r = d^2 / (s_k^2 + s_{k-1}^2 + P_e)

is at most chi-square(1). A claim short by a factor ``q`` makes ``E[d^2] = q^2 (s_k^2 + s_{k-1}^2) + P_e``,
so over the latest ``window`` values (each axis of each pair)

    q^2 = (sum d^2 - sum P_e) / sum (s_k^2 + s_{k-1}^2),

the moment estimate: the propagation's share is taken out, not divided in (divided in, a prediction whose
variance dwarfs the claim, KITTI's at 1 Hz against a 5 cm claim, hid a receiver 12 times worse than its claim
behind a scale of 4). Each ``d^2`` is first clipped at chi-square(1)'s 99.9 % point of the median reading of
``r`` (``median(r) / 0.4549``: a step or a glitch is one value, and counts no more than that), and the sum of
``d^2`` is taken at its one-sided lower bound ``(1 - sqrt(2 / N))`` (one standard error of a chi-square(1)
mean), so the scale moves only where the data show it, from ``min_values`` on, floored at 1 and capped at
``q_max``. An honest or pessimistic claim stays as it is (:mod:`navfuse.gnss.split` measures how much of it
is white). A prediction more cautious than its error makes ``sum P_e`` too large and keeps ``q`` at 1 (KITTI
as recorded, at 1 Hz: the receiver is never scaled); one less cautious than its error would read as the
receiver's.

**What counts.** Pairs the monitor judged trusted at both ends: a frozen receiver's steps are the vehicle's
whole motion and a carry-off adds its rate to every step, and those episodes stay out. No pair across another
measurement (a camera fix moves the estimate), a restart, a gap over ``max_gap_s``, or a repeated fix (a
receiver whose output is faster than its solutions).

The scale multiplies the claimed horizontal sigma wherever the navigator uses it: the GNSS factors, the
monitor's tests, the consider covariance (:mod:`navfuse.fusion.gnss_error`). The log's receiver: kept across
re-initialisations.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from navfuse.gnss.motion import STALE_M
from navfuse.gnss.split import CHI2_1_MEDIAN

CHI2_1_999 = 10.828  # chi-square(1)'s 99.9 % point
SPARSE_N = 5  # fixes too far apart to make a step, in a row: the claim cannot be checked, taken as it is


def optimism_scale(d2: np.ndarray, s2: np.ndarray, P_e: np.ndarray, q_max: float = math.inf) -> float:
    """``q^2`` (module doc) from the squared steps ``d2`` (one per axis per pair), the claimed variances of their
    two ends summed ``s2`` and the propagation's variance over them ``P_e``: the moment estimate with each
    ``d2`` clipped at chi-square(1)'s 99.9 % point of the median's reading, the sum at its one-sided lower bound
    ``(1 - sqrt(2 / N))`` (one standard error), in ``[1, q_max^2]``; 1 for no values."""
    d2, s2, P_e = (np.asarray(x, float) for x in (d2, s2, P_e))
    ok = np.isfinite(d2) & np.isfinite(s2) & np.isfinite(P_e) & (s2 > 0.0) & (P_e >= 0.0)
    d2, s2, P_e = d2[ok], s2[ok], P_e[ok]
    if d2.size == 0:
        return 1.0
    V = s2 + P_e
    clip = float(np.median(d2 / V)) / CHI2_1_MEDIAN * CHI2_1_999
    lower = float(np.sum(np.minimum(d2, clip * V))) * max(0.0, 1.0 - math.sqrt(2.0 / d2.size))
    return float(np.clip((lower - float(np.sum(P_e))) / float(np.sum(s2)), 1.0, q_max ** 2))


@dataclass
class ReceiverAccuracy:
    """The receiver's accuracy scale ``q`` (:attr:`scale`) from consecutive fixes (module doc)."""

    enabled: bool = True
    min_values: int = 10
    window: int = 400
    max_gap_s: float = 2.0
    q_max: float = 30.0
    report_change: float = 0.1  # an event when q moved by this fraction since the last one reported
    scale: float = 1.0
    _values: deque = field(default_factory=deque)  # (d^2, s_k^2 + s_{k-1}^2, P_e) per axis of each pair
    _last: Optional[tuple] = None  # (t, p_fix_en, s^2, p_post_en, P_post_en diag) once fix k-1 was judged
    _reported: float = 1.0
    _sparse: int = 0  # consecutive fixes too far apart to make a step

    def __post_init__(self):
        self._values = deque(maxlen=self.window)

    def observe(self, t: float, p_fix_en: np.ndarray, s_m: float, p_pred_en: np.ndarray,
                P_pred_en: np.ndarray) -> Optional[str]:
        """Fix ``k`` (the receiver's claimed ``s_m``) against the prediction at it; the event's text when the
        scale moved by ``report_change`` or more."""
        last, self._last = self._last, None
        if not self.enabled or last is None:
            return None
        t0, p0, s0_2, post0, P0 = last
        p = np.asarray(p_fix_en, float)[:2]
        self._sparse = self._sparse + 1 if t - t0 > self.max_gap_s else 0
        if not 0.0 < t - t0 <= self.max_gap_s or float(np.hypot(*(p - p0))) < STALE_M:
            return None
        d = (p - p0) - (np.asarray(p_pred_en, float)[:2] - post0)
        P_e = np.maximum(np.diag(np.asarray(P_pred_en, float))[:2] - P0, 0.0)
        self._values.extend(zip(d ** 2, (s_m ** 2 + s0_2,) * 2, P_e))
        if len(self._values) < self.min_values:
            return None
        self.scale = math.sqrt(optimism_scale(*np.asarray(self._values, float).T, self.q_max))
        if abs(self.scale - self._reported) < self.report_change * self._reported:
            return None
        self._reported = self.scale
        return (f"the receiver's fix-to-fix steps over {len(self._values) // 2} pairs against the IMU's are "
                f"{self.scale:.2f} x what its claimed accuracy allows: its horizontal sigma is scaled by that")

    def settle(self, t: float, p_fix_en: np.ndarray, s_m: float, p_post_en: np.ndarray, P_post_en: np.ndarray,
               trusted: bool) -> None:
        """Fix ``k`` judged (``trusted``: the monitor trusts the GNSS, or there is none) with the estimate after it:
        the start of the next pair, if it counts."""
        self._last = (t, np.asarray(p_fix_en, float)[:2].copy(), s_m ** 2, np.asarray(p_post_en, float)[:2].copy(),
                      np.diag(np.asarray(P_post_en, float))[:2].copy()) if trusted and self.enabled else None

    def interrupt(self) -> None:
        """Something other than the IMU moved the estimate (a camera fix, a restart): no pair across it."""
        self._last = None

    @property
    def checked(self) -> bool:
        """The claim has been checked against ``min_values`` steps, or cannot be (disabled, or a receiver whose
        fixes come further apart than ``max_gap_s``, five in a row): until then a test that sums evidence over
        many fixes (the monitor's CUSUM) has no baseline."""
        return not self.enabled or len(self._values) >= self.min_values or self._sparse >= SPARSE_N

    @property
    def figures(self) -> dict:
        return {"gnss_accuracy_scale": round(self.scale, 3), "gnss_accuracy_pairs": len(self._values) // 2}
