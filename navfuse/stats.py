"""Consistency statistics shared by the estimator, the integrity monitor, the fix gates and the reports.

For a Gaussian innovation ``d`` (dimension ``n``) with covariance ``S``, the
normalised innovation squared ``NIS = d^T S^-1 d`` is chi-square with ``n``
degrees of freedom; a gate at false-alarm probability ``alpha`` refuses
``NIS > chi2_n^-1(1 - alpha)`` (:func:`chi2_threshold`, from scipy: never typed
by hand). The same quantiles bound NEES, the normalised estimation error
squared against truth, for the consistency figures (coverage).
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from scipy.special import gammainccinv


@lru_cache(maxsize=None)
def chi2_threshold(dof: int, alpha: float) -> float:
    """The chi-square(``dof``) quantile exceeded with probability ``alpha``: ``P(x > t) = alpha``.

    chi-square(k) is Gamma(k/2, scale 2), so ``t = 2 Q^-1(k/2, alpha)`` with ``Q`` the regularised upper
    incomplete gamma function (scipy.special; scipy.stats would cost every command half a second to import).
    """
    return float(2.0 * gammainccinv(dof / 2.0, alpha))


def chi2_quantile(dof: int, p: float) -> float:
    """The chi-square(``dof``) quantile at probability ``p``: ``P(x <= t) = p``."""
    return chi2_threshold(dof, 1.0 - p)


def nis(d, S) -> float:
    """``d^T S^-1 d``; infinite when ``S`` is singular or the result is not finite (never raises)."""
    try:
        v = float(np.asarray(d, float) @ np.linalg.solve(np.asarray(S, float), np.asarray(d, float)))
    except np.linalg.LinAlgError:
        return math.inf
    return v if math.isfinite(v) else math.inf


def nees_2x2(nu: np.ndarray, S: np.ndarray) -> np.ndarray:
    """``nu_i^T S_i^-1 nu_i`` for stacks ``nu (n, 2)`` and ``S (n, 2, 2)`` by the closed-form inverse; a singular
    or non-finite one is 1e12 (outside any gate)."""
    a, b, c, d = S[:, 0, 0], S[:, 0, 1], S[:, 1, 0], S[:, 1, 1]
    det = a * d - b * c
    x, y = nu[:, 0], nu[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        v = (d * x * x - (b + c) * x * y + a * y * y) / det
    return np.where(np.isfinite(v) & (det > 0), v, 1e12)


def fit_variance_scale(samples: list, dof: int = 2, k_max: float = 1e4, q: float = 0.9) -> float:
    """The ``k`` in ``[1, k_max]`` at which the ``q``-quantile of ``nu^T (A + k B + R)^-1 nu`` over ``samples =
    [(nu, A, B, R)]`` is chi-square's (``dof``) ``q``-quantile.

    A quantile, not the mean: a few wild samples (a manoeuvre the model cannot follow) would set the mean alone,
    while the envelope is asked to hold ``q`` of the time. Every sample's NEES falls as ``k`` grows, so the
    quantile does too: bisection on ``log k``; 1 when ``k = 1`` already covers.
    """
    target = chi2_quantile(dof, q)
    if samples:
        nu = np.array([x[0] for x in samples])
        AR = np.array([x[1] + x[3] for x in samples])
        B = np.array([x[2] for x in samples])
        ok = np.isfinite(nu).all(axis=1) & np.isfinite(AR).all(axis=(1, 2)) & np.isfinite(B).all(axis=(1, 2))
        nu, AR, B = nu[ok], AR[ok], B[ok]
        samples = samples if ok.all() else [x for x, good in zip(samples, ok) if good]

    def stat(k: float) -> float:
        return float(np.quantile(nees_2x2(nu, AR + k * B), q))

    if not samples or stat(1.0) <= target:
        return 1.0
    if stat(k_max) > target:
        return k_max
    lo, hi = 0.0, math.log(k_max)
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stat(math.exp(mid)) > target else (lo, mid)
    return math.exp(hi)


def integrated_autocorrelation(x: np.ndarray) -> float:
    """``tau = 1 + 2 sum_k rho_k``: how many consecutive samples of ``x`` (n, or n x d, each column about its
    mean) carry the information of one independent sample.

    ``rho_k`` is the lag-``k`` autocorrelation pooled over the columns; the sum
    runs while ``rho_k > 0.05`` (beyond, the estimates are mostly noise, which
    only adds; the tail left out is about ``0.1 / (1 - rho)`` for a first-order
    process) and up to ``n // 4``. 1 for white samples; about
    ``(1 + rho) / (1 - rho)`` for a first-order process of lag-1 correlation ``rho``.
    Fewer than 8 samples, or no spread: 1.
    """
    x = np.asarray(x, float)
    x = x.reshape(len(x), -1)
    n = len(x)
    if n < 8:
        return 1.0
    x = x - x.mean(axis=0)
    c0 = float(np.sum(x * x))
    if not c0 > 0:
        return 1.0
    tau = 1.0
    for k in range(1, n // 4 + 1):
        rho = float(np.sum(x[:-k] * x[k:])) / c0 * n / (n - k)
        if not rho > 0.05:
            break
        tau += 2.0 * rho
    return tau
