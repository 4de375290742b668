"""The receiver's shared error, measured against its own velocity: a figure that needs no claim.

A receiver's position error is ``e = b + w``: ``b`` shared by consecutive fixes
(correlated over tens of seconds), ``w`` white. No fix-to-fix step shows ``b``
(:mod:`navfuse.gnss.accuracy` sees ``w``), and the estimate, which follows the
receiver, carries it whole (:mod:`navfuse.fusion.gnss_error`). The receiver's
velocity, from the carrier's Doppler, does not carry ``b``'s motion. So over a
lag ``L`` the track's displacement less the integrated velocity,

    m(t, L) = p(t + L) - p(t) - int_t^{t+L} v dt
            = b(t + L) - b(t) + w(t + L) - w(t) - int u dt     (u: the velocity's error)

holds the shared error's walk. Per axis, with ``D(L) = E[m^2]``,

    D(L) = 2 sigma_b^2 (1 - rho_b(L)) + 2 sigma_w^2 + V(L),

``rho_b`` the shared error's correlation and ``V`` the integrated velocity
error's variance. One fix step ``L_1`` gives ``D(L_1) ~ 2 sigma_w^2`` (``b``
barely moves, ``V`` is small). With the receiver's shared error taken to be
Gauss-Markov with correlation time ``tau`` (``rho_b = exp(-L / tau)``; the
integrity monitor's ``shared_tau_s``, the same assumption),

    sigma_b^2 = (D(L) - D(L_1)) / (2 (1 - exp(-L / tau)))   at every L.

A short log sees only short lags, where ``D`` holds the shared error's rate,
``sigma_b^2 L / tau``; the model turns that into its variance (an error that
decorrelates faster than ``tau`` reads larger than it is; ``tau = inf`` gives
the model-free lower bound ``(D(L) - D(L_1)) / 2``). ``V`` counts as shared
error too, so the figure errs large: by about ``u^2 dt tau / 2`` for a white
velocity error (0.015 m^2 at 0.05 m/s, 5 Hz, ``tau`` 60 s).

**Measured.** Every trusted fix whose receiver gives a velocity extends the
running ``r(t) = p(t) - int v dt`` (trapezoid between fixes); a fix held out, a
missing velocity or a gap over ``max_step_s`` starts a new stretch (``m`` is
taken within a stretch only). Over the fixes of the last ``window_s``,
``D(L)`` is the mean of ``m^2`` over both axes at lags ``L = 1, 2, 4, ...`` s,
each sample paired with the one ``n_L`` fix steps on; a lag is used where the
stretches hold at least ``min_windows`` non-overlapping windows (two axes
each), so that the shared error's increments are sampled more than a few times.

**Its standard error.** The ``N`` pairs overlap, so their ``m`` covary. For
Gaussian ``m``, ``cov(m_i^2, m_j^2) = 2 gamma(j - i)^2`` with ``gamma`` the
autocovariance of ``m`` over the sample offset ``k``: the white part gives
``D_w (delta_0 - delta_{|k| = n_L} / 2)``, the shared part's increments over
overlapping spans ``D_s (1 - |k| / n_L)`` (while ``L << tau``). So

    var D(L) = (D_s^2 S(n_L) + 2 D_s D_w + 3/2 D_w^2) / N,
    S(n) = sum_k (1 - |k| / n)^2 = 1 + (n - 1)(2n - 1) / (3n),

with ``D_w = D(L_1)`` and ``D_s = max(0, D(L) - D_w)``. (A factor for the
sample's own kurtosis was tried and left out: a 100 m jump that the monitor
let through is shared error, and its tails would have hidden it.) The excess
``D(L) - D(L_1)`` is taken at ``K_SE = 2`` standard errors under it, the two
estimates' variances added: squares of jointly Gaussian values never covary
negatively, so the sum errs large. That lower bound over ``2 (1 - exp(-L / tau))`` is the lag's
figure, and the answer the largest over the lags (0 where none is long
enough): the variance per axis of the shared error the receiver shows,
whatever it claims. A lag whose ``m`` is mostly white noise reads nothing:
measured (``tools/bench_walk.py``), 1 in 2000 white receivers read more than
their velocity's integrated error, where the one standard error on windows
read 20 in 2000. The rare one can still read much: at the 1 s lag the model
multiplies a chance excess by ``1 / (1 - exp(-L / tau))`` (30), and a one-step
figure that came out 2.9 standard errors low made 0.8 of the white variance.

A receiver that smooths its positions with its own velocity shows nothing
here (``m ~ 0``), nor one that gives no velocity: the figure is then 0 and the
claim's shared part rules (:mod:`navfuse.fusion.gnss_error`).
"""
from __future__ import annotations

import math
from collections import deque
from typing import NamedTuple, Optional

import numpy as np


K_SE = 2.0  # the standard errors a lag's excess is taken under (module doc)


class LagStats(NamedTuple):
    """One lag's sample (module doc): ``D`` the mean of ``m^2`` per axis, ``pairs`` the pairs it averages,
    ``steps`` the lag in fix steps (``n_L``) and ``windows`` the non-overlapping windows (two axes each)."""
    D: float
    pairs: int
    steps: float
    windows: float


def lag_statistics(t: np.ndarray, r: np.ndarray, stretch: np.ndarray, lag_s: float, step_s: float) -> LagStats:
    """The sample at ``lag_s`` (module doc), each sample ``i`` paired with the first sample at or after
    ``t_i + lag_s`` in its own stretch and less than ``step_s`` beyond it (0: the next sample in its stretch,
    one fix step). ``t`` increasing, ``r`` (n, 2), ``stretch`` the stretch of each sample; ``D`` NaN and
    ``pairs`` 0 where no pair is found."""
    if lag_s <= 0:
        j = np.arange(1, len(t) + 1)
    else:
        j = np.searchsorted(t, t + lag_s - 1e-9)
    ok = j < len(t)
    i, j = np.nonzero(ok)[0], j[ok]
    ok = stretch[j] == stretch[i]  # consecutive samples in a stretch are one fix step apart by construction
    if lag_s > 0:
        ok &= t[j] - t[i] < lag_s + step_s
    i, j = i[ok], j[ok]
    if len(i) == 0:
        return LagStats(math.nan, 0, 0.0, 0.0)
    D = float(np.mean((r[j] - r[i]) ** 2))
    span = float(np.median(t[j] - t[i]))
    step = float(np.median(np.diff(t))) if len(t) > 1 else span
    return LagStats(D, len(i), max(1.0, span / step), 2.0 * len(i) * step / max(span, step))


def mean_square_variance(lag: LagStats, white: float) -> float:
    """``var D(L)`` (module doc) of the sample ``lag`` whose white part is ``white`` (``D(L_1)``)."""
    shared = max(0.0, lag.D - white)
    n = lag.steps
    overlap = 1.0 + (n - 1.0) * (2.0 * n - 1.0) / (3.0 * n)
    return (shared * shared * overlap + 2.0 * shared * white + 1.5 * white * white) / lag.pairs


def shared_variance(t: np.ndarray, r: np.ndarray, stretch: np.ndarray, step_s: float,
                    min_windows: float, tau_s: float = math.inf) -> float:
    """``sigma_b^2`` per axis (module doc) from the samples ``(t, r, stretch)``: the largest over the lags of
    ``(D(L) - D(L_1) - K_SE se) / (2 (1 - exp(-L / tau_s)))``."""
    if len(t) < 3:
        return 0.0
    one = lag_statistics(t, r, stretch, 0.0, step_s)
    if not one.pairs:
        return 0.0
    var_one = mean_square_variance(one, one.D)
    best, lag_s = 0.0, 1.0
    while lag_s <= t[-1] - t[0]:
        lag = lag_statistics(t, r, stretch, lag_s, step_s)
        if lag.windows >= min_windows:
            se = math.sqrt(mean_square_variance(lag, one.D) + var_one)
            best = max(best, (lag.D - one.D - K_SE * se) / (2.0 * -math.expm1(-lag_s / tau_s)))
        lag_s *= 2.0
    return best


class SharedWalk:
    """The running track-less-velocity of one receiver and the shared variance it shows (module doc)."""

    def __init__(self, window_s: float, max_step_s: float, min_windows: float, tau_s: float, every: int = 10):
        self.window_s, self.max_step_s, self.min_windows, self.every = window_s, max_step_s, min_windows, every
        self.tau_s = tau_s
        self._samples: deque = deque()  # (t, r_e, r_n, stretch)
        self._last: Optional[tuple] = None  # (t, p_en, v_en) of the newest fix in the current stretch
        self._stretch = 0
        self._since = 0
        self.variance = 0.0  # m^2 per axis (module doc), re-measured every ``every`` fixes added

    def add(self, t: float, p_en: np.ndarray, v_en: Optional[np.ndarray], trusted: bool) -> bool:
        """A fix at ``t``, its horizontal position ``p_en`` and velocity ``v_en`` (None: none given);
        ``trusted``: the monitor found nothing against it. True when ``variance`` was re-measured."""
        p = np.asarray(p_en, float)[:2]
        v = None if v_en is None else np.asarray(v_en, float)[:2]
        usable = trusted and v is not None and bool(np.all(np.isfinite(p)) and np.all(np.isfinite(v)))
        last = self._last
        if not usable:
            self._last = None
            return False
        if self._samples and t <= self._samples[-1][0]:
            self._samples.clear()  # time went back (a replay's jump): the lags need increasing times
        if last is None or not 0.0 < t - last[0] <= self.max_step_s:
            self._stretch += 1
            r = p.copy()
        else:
            r = np.array(self._samples[-1][1:3]) + (p - last[1]) - 0.5 * (v + last[2]) * (t - last[0])
        self._last = (t, p, v)
        self._samples.append((t, r[0], r[1], self._stretch))
        while self._samples and self._samples[0][0] < t - self.window_s:
            self._samples.popleft()
        self._since += 1
        if self._since < self.every:
            return False
        self._since = 0
        a = np.asarray(self._samples)
        self.variance = shared_variance(a[:, 0], a[:, 1:3], a[:, 3], self.max_step_s, self.min_windows, self.tau_s)
        return True
