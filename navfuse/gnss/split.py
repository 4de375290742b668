"""A receiver's trusted innovations: how much of its claimed variance is white, and how heavy their tail is.

A receiver's error (in position or in velocity) is partly white and partly
shared by consecutive fixes. The estimate, which follows the receiver, carries
the shared part, so a fix's innovation against the prediction holds only the
white part: per axis ``nu = w + (b_k - b_{k-1}) - e_pred`` with variance
``P + sigma_w^2`` (``P`` the prediction's variance; ``b`` moves little between
fixes). With ``s^2 = sigma_w^2 + sigma_b^2`` the receiver's claimed variance,
``r = nu^2 / (P + s^2)`` is ``rho chi2_1`` with ``rho = (P + sigma_w^2) / (P +
s^2)``; the median of ``chi2_1`` is 0.4549, so ``rho ~ median(r) / 0.4549``
(robust to a few outliers), ``sigma_w^2 = rho (P + s^2) - P`` per fix, and the
white fraction ``f = median(sigma_w^2 / s^2)``, clipped to [0, 1]
(:func:`white_fraction`). A receiver whose claim is honest and white gives
``f ~ 1``; one whose fixes move far less than it claims gives ``f ~ 0``. (A
claim that is simply pessimistic about white noise looks the same; only an
independent reference could tell.)

The same innovations against ``P + f s^2`` give a NIS that should be
chi-square(2); :func:`tail_scale` is the scale ``k >= 1`` that brings its 99th
percentile to chi-square's, so a test against ``k (P + f s^2)`` keeps its
false-alarm rate on a receiver (or a prediction) whose tail is heavier than
Gauss's. The same scale against ``P + s^2`` (the receiver's whole claim) is
``whole_scale``: a receiver whose slow error exceeds its claim (the estimate,
held by the IMU, does not follow all of it) shows it there. :class:`InnovationSplit`
keeps the latest trusted innovations of one horizontal quantity and re-measures
them every so many.
"""
from __future__ import annotations

import math
from collections import deque
from typing import Optional

import numpy as np

from navfuse.stats import chi2_threshold

CHI2_1_MEDIAN = 0.454936  # scipy.stats.chi2(1).median()
TAIL_Q = 0.99  # the measured test's covariance matches chi-square at this quantile of the clean NIS


def white_fraction(nu2: np.ndarray, P: np.ndarray, s2: np.ndarray) -> float:
    """The white share of the claimed variance ``s2`` (module doc): per-axis squared innovations ``nu2``, the
    predictions' variances ``P`` and the fixes' claimed variances ``s2`` (arrays of one length)."""
    nu2, P, s2 = (np.asarray(x, float) for x in (nu2, P, s2))
    ok = np.isfinite(nu2) & np.isfinite(P) & np.isfinite(s2) & (s2 > 0) & (P >= 0)
    if not ok.any():
        return 0.0
    nu2, P, s2 = nu2[ok], P[ok], s2[ok]
    rho = float(np.median(nu2 / (P + s2))) / CHI2_1_MEDIAN
    return float(np.clip(np.median((rho * (P + s2) - P) / s2), 0.0, 1.0))


def tail_scale(nis: np.ndarray, dof: int = 2, q: float = TAIL_Q) -> float:
    """``k >= 1`` such that ``nis / k`` has chi-square(``dof``)'s ``q``-quantile: the covariance scale that keeps
    a chi-square gate's false-alarm rate on innovations whose tail is heavier than Gauss's."""
    nis = np.asarray(nis, float)
    nis = nis[np.isfinite(nis)]
    if nis.size == 0:
        return 1.0
    return max(1.0, float(np.quantile(nis, q)) / chi2_threshold(dof, 1.0 - q))


class InnovationSplit:
    """The latest ``window`` trusted 2-D innovations of one quantity (east, north) with their predictions'
    variances and the receiver's claimed variance; once ``min_n`` are in, every ``every`` more re-measure the
    white ``fraction`` and the tail's ``nis_scale`` (module doc). Until then ``fraction`` is 0 and
    ``nis_scale`` 1, and ``measured`` is False. A re-measure is worth reporting (:meth:`add`'s answer) the first
    time and whenever the fraction has moved by ``report_change`` since the last one reported."""

    def __init__(self, min_n: int, window: int, every: int, report_change: float):
        self.min_n, self.every, self.report_change = min_n, every, report_change
        self._samples: deque = deque(maxlen=window)  # (nu_e^2, nu_n^2, P_e, P_n, s^2)
        self._since = 0
        self._reported: Optional[float] = None  # the fraction last reported
        self.fraction = 0.0
        self.nis_scale = 1.0
        self.whole_scale = 1.0  # the same against the receiver's whole claimed variance, P + s^2
        self.measured = False

    def __len__(self) -> int:
        return len(self._samples)

    def add(self, nu_en: np.ndarray, P_en: np.ndarray, s2: float) -> bool:
        """One trusted innovation ``nu_en`` against a prediction of 2x2 covariance ``P_en``, from a fix that
        claims variance ``s2`` per axis; True when this one re-measured the split and that is worth reporting."""
        nu, P = np.asarray(nu_en, float), np.diag(np.asarray(P_en, float))
        self._samples.append((nu[0] ** 2, nu[1] ** 2, P[0], P[1], float(s2)))
        self._since += 1
        if len(self._samples) < self.min_n or self._since < self.every:
            return False
        self._since = 0
        a = np.asarray(self._samples)
        self.fraction = white_fraction(np.r_[a[:, 0], a[:, 1]], np.r_[a[:, 2], a[:, 3]], np.r_[a[:, 4], a[:, 4]])
        w = self.fraction * a[:, 4]
        self.nis_scale = tail_scale(a[:, 0] / (a[:, 2] + w) + a[:, 1] / (a[:, 3] + w))
        self.whole_scale = tail_scale(a[:, 0] / (a[:, 2] + a[:, 4]) + a[:, 1] / (a[:, 3] + a[:, 4]))
        self.measured = True
        if self._reported is not None and abs(self.fraction - self._reported) < self.report_change:
            return False
        self._reported = self.fraction
        return True

    def claimed_sigma(self) -> float:
        """The median claimed sigma (per axis) over the samples held."""
        return math.sqrt(float(np.median([s[4] for s in self._samples]))) if self._samples else math.nan
