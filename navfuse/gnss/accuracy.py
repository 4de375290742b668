"""Does the receiver deliver the accuracy it claims? A scale and a floor on its ``h_acc`` from the log's own fix-to-fix
steps.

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

is at most chi-square(1). A claim short by a factor ``q``, and an error the claim leaves out whatever it says
(a floor ``f``: multipath, a figure from a filter that has converged on itself), make the receiver deliver
``sigma^2 = q^2 s^2 + f^2`` and ``E[d^2] = q^2 S + 2 f^2 + P_e`` (``S = s_k^2 + s_{k-1}^2``). Over the latest
``window`` values (each axis of each pair) ``(q^2, f^2)`` is the weighted least-squares fit of that line, by
turns (``f`` given ``q``, then ``q`` given ``f``) from the ratio of the sums ``q^2 = (sum d^2 - sum P_e) /
sum S``, each value weighted by its inverse variance ``w = 1 / E[d^2]^2`` (a Gaussian step's ``d^2`` has
variance ``2 E[d^2]^2``):

    2 f^2 = sum w (d^2 - q^2 S - P_e) / sum w,      q^2 = sum a (d^2 - 2 f^2 - P_e) / sum a S,  a = S w.

With the claim steady the two are one figure (``q^2 S + 2 f^2``; the ratio of the sums gives it to ``q``, and
``f`` stays 0). With a claim that changes while the error does not (px4_sitl_events.ulg's ``h_acc`` shrinks
from 1.2 to 0.3 m over the ten seconds after its start) they are told apart: the ratio of the sums, the early large claims
in it, read ``q = 1.0`` against a 0.6 m error, and the monitor confirmed a spoof on the honest GNSS. The
propagation's share is taken out, not divided in (divided in, a prediction whose variance dwarfs the claim,
KITTI's at 1 Hz against a 5 cm claim, hid a receiver 12 times worse than its claim behind a scale of 4). Each
``d^2`` is first clipped at chi-square(1)'s 99.9 % point of the median reading of ``r`` (``median(r) /
0.4549``: a step or a glitch is one value, and counts no more than that), and each weighted sum of ``d^2`` is
taken at its one-sided lower bound, one standard error below (``sqrt(2 sum a^2 / w)``; ``sqrt(2 / N)`` of
the sum for the equal weights of the first ratio), so the figures move only where the data show it, from
``min_values`` on: ``q`` in ``[0.1, q_max]`` (a claim pessimistic early may fit below 1), ``f >= 0`` and at
most ``q_max`` times the median claim, and the delivered sigma never below the claim: an honest or pessimistic
claim stays as it is (:mod:`navfuse.gnss.split` measures how much of it is white). A prediction more cautious
than its error makes ``sum P_e`` too large and keeps ``q`` at 1 (KITTI as recorded, at 1 Hz: the receiver is
never scaled); one less cautious than its error would read as the receiver's.

**What counts.** Pairs the monitor judged trusted at both ends: a frozen receiver's steps are the vehicle's
whole motion and a carry-off adds its rate to every step, and those episodes stay out. In the settling after a
start (the monitor's first ``settle_fixes``) and until the claim has been checked, every pair: a claim far short
of the error has the monitor reject the receiver before ``min_values`` trusted steps are in, and the claim, never
checked, then held it out (KITTI with 2 m of error over 3 s against its 5 cm claim: out 62 s from its fifth fix,
four pairs counted); the steps do not depend on what was fused, and a step's one jump is clipped. Not beyond the
settling: where camera fixes break the pairs the check can take minutes, and an attack's steps would enter it.
No pair across another
measurement (a camera fix moves the estimate), a restart, a gap over ``max_gap_s``, or a repeated fix (a
receiver whose output is faster than its solutions).

The delivered sigma ``sqrt((q s)^2 + f^2)`` (:meth:`ReceiverAccuracy.sigma_m`) replaces the claimed horizontal
sigma wherever the navigator uses it: the GNSS factors, the monitor's tests, the consider covariance
(:mod:`navfuse.fusion.gnss_error`). The log's receiver: kept across re-initialisations.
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
Q2_MIN = 0.01  # the fit's least q^2 (a claim ten times pessimistic): the weights stay finite
SPARSE_N = 5  # fixes too far apart to make a step, in a row: the claim cannot be checked, taken as it is


def delivered_accuracy(d2: np.ndarray, s2: np.ndarray, P_e: np.ndarray, q_max: float = math.inf,
                       rounds: int = 8) -> tuple[float, float]:
    """``(q^2, f^2)`` (module doc) from the squared steps ``d2`` (one per axis per pair), the claimed variances of
    their two ends summed ``s2`` and the propagation's variance over them ``P_e``: the ratio of the sums, then
    ``rounds`` turns of the weighted fit (the floor given the scale, the scale given the floor), each ``d2``
    clipped at chi-square(1)'s 99.9 % point of the median's reading and each weighted sum at its one-sided lower
    bound; ``q^2`` in ``[Q2_MIN, q_max^2]`` (1 at least for the first ratio), ``f^2`` in ``[0, q_max^2
    median(s2) / 2]``; ``(1, 0)`` for no values."""
    d2, s2, P_e = (np.asarray(x, float) for x in (d2, s2, P_e))
    ok = np.isfinite(d2) & np.isfinite(s2) & np.isfinite(P_e) & (s2 > 0.0) & (P_e >= 0.0)
    d2, s2, P_e = d2[ok], s2[ok], P_e[ok]
    if d2.size == 0:
        return 1.0, 0.0
    V = s2 + P_e
    clip = float(np.median(d2 / V)) / CHI2_1_MEDIAN * CHI2_1_999
    d2 = np.minimum(d2, clip * V)
    lower = float(np.sum(d2)) * max(0.0, 1.0 - math.sqrt(2.0 / d2.size))
    q2 = float(np.clip((lower - float(np.sum(P_e))) / float(np.sum(s2)), 1.0, q_max ** 2))
    c, c_max = 0.0, q_max ** 2 * float(np.median(s2))  # c = 2 f^2, each pair's two ends
    for _ in range(rounds):
        # var(d2) = 2 / w, so a weighted sum b @ d2 has variance 2 sum(b^2 / w): its standard error.
        w = 1.0 / (q2 * s2 + c + P_e) ** 2
        c = float(np.clip((w @ (d2 - q2 * s2 - P_e) - math.sqrt(2.0 * float(np.sum(w)))) / float(np.sum(w)),
                          0.0, c_max))
        w = 1.0 / (q2 * s2 + c + P_e) ** 2
        a = s2 * w
        q2 = float(np.clip((a @ (d2 - c - P_e) - math.sqrt(2.0 * float(a @ s2))) / float(a @ s2), Q2_MIN, q_max ** 2))
    return q2, 0.5 * c


def delivered_sigma(claimed_m: float, q: float, f_m: float) -> float:
    """``sqrt((q s)^2 + f^2)``, never less than the claim ``s`` (module doc)."""
    return max(claimed_m, math.hypot(q * claimed_m, f_m))


@dataclass
class ReceiverAccuracy:
    """The receiver's accuracy scale ``q`` (:attr:`scale`) and floor ``f`` (:attr:`floor_m`) from consecutive
    fixes, and the sigma they deliver (:meth:`sigma_m`; module doc)."""

    enabled: bool = True
    min_values: int = 10
    window: int = 400
    max_gap_s: float = 2.0
    q_max: float = 30.0
    report_change: float = 0.1  # an event when the delivered sigma moved by this fraction since the last report
    scale: float = 1.0  # q
    floor_m: float = 0.0  # f
    _values: deque = field(default_factory=deque)  # (d^2, s_k^2 + s_{k-1}^2, P_e) per axis of each pair
    _last: Optional[tuple] = None  # (t, p_fix_en, s^2, p_post_en, P_post_en diag) once fix k-1 was judged
    _reported: tuple = (1.0, 0.0)  # (q, f) last reported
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
        q2, f2 = delivered_accuracy(*np.asarray(self._values, float).T, self.q_max)
        self.scale, self.floor_m = math.sqrt(q2), math.sqrt(f2)
        now, before = self.sigma_m(s_m), delivered_sigma(s_m, *self._reported)
        if abs(now - before) < self.report_change * before:
            return None
        self._reported = (self.scale, self.floor_m)
        return (f"the receiver's fix-to-fix steps over {len(self._values) // 2} pairs against the IMU's show an error of "
                f"{now:.2f} m where it claims {s_m:.2f} m (its claim times {self.scale:.2f} and "
                f"{self.floor_m:.2f} m beside it): its horizontal sigma is sqrt((q h_acc)^2 + f^2), never below the claim")

    def sigma_m(self, claimed_m: float) -> float:
        """The horizontal sigma the receiver delivers where it claims ``claimed_m``, never less than the claim
        (module doc)."""
        return delivered_sigma(claimed_m, self.scale, self.floor_m)

    def settle(self, t: float, p_fix_en: np.ndarray, s_m: float, p_post_en: np.ndarray, P_post_en: np.ndarray,
               trusted: bool, settling: bool = False) -> None:
        """Fix ``k`` judged (``trusted``: the monitor trusts the GNSS, or there is none; ``settling``: in the
        monitor's settling after a start) with the estimate after it: the start of the next pair, if it counts
        (trusted, or settling with the claim not yet checked: module doc)."""
        self._last = (t, np.asarray(p_fix_en, float)[:2].copy(), s_m ** 2, np.asarray(p_post_en, float)[:2].copy(),
                      np.diag(np.asarray(P_post_en, float))[:2].copy()) \
            if (trusted or (settling and not self.checked)) and self.enabled else None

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
        return {"gnss_accuracy_scale": round(self.scale, 3), "gnss_accuracy_floor_m": round(self.floor_m, 3),
                "gnss_accuracy_pairs": len(self._values) // 2}
