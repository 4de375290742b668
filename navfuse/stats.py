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
from scipy.stats import chi2


@lru_cache(maxsize=None)
def chi2_threshold(dof: int, alpha: float) -> float:
    """The chi-square(``dof``) quantile exceeded with probability ``alpha``: ``P(x > t) = alpha``."""
    return float(chi2.isf(alpha, dof))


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
