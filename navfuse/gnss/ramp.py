"""Is the GNSS carried off at a steady rate? The ramp a detected episode may be.

A carry-off the gate caught early (a fast ramp) is out of the estimate, but
the dead reckoning's covariance soon grows to cover its offset, and the fixes
then pass the gate one by one: the ramp is let back in and followed. A jump is
remembered as its offset; a ramp has to be remembered as its *rate*. Over the
episode's fixes so far, the innovations against the dead reckoning
``nu_k = p_gnss(t_k) - p_pred(t_k)`` are fitted with a line per axis,

    nu(t) = a + b (t - t_ref),    t_ref = sum w_k t_k / sum w_k,

weighted least squares with ``w_k = 1 / var_k`` (``var_k = sigma_h^2``, the
fix's own variance: the dead reckoning's error is no noise about the line but
an offset, absorbed by ``a``, and a drift, judged below), so ``a`` and ``b``
are uncorrelated:

    a = sum w_k nu_k / sum w_k,   b = sum w_k dt_k nu_k / sum w_k dt_k^2,   dt_k = t_k - t_ref.

The slope's variance is ``1 / sum w_k dt_k^2`` scaled by the residuals'
chi-square per degree of freedom where that exceeds one (a curved dead
reckoning error is no line), and never below what two fixes at the ends give,
``T`` apart (the span): consecutive fixes share their errors (a receiver's slow
wander), so more fixes between them tell the slope no better. Of a fix's
variance ``var`` the white share ``f`` differs between the ends whole, and the
shared part, Gauss-Markov with correlation time ``tau`` (the monitor's
``shared_tau_s``, the same model as its measured test's), by
``2 (1 - f) var (1 - exp(-T / tau))``:

    var_b >= 2 var_min (f + (1 - f) (1 - exp(-T / tau))) / T^2.

Unmeasured (``f = 1``) that is two independent fixes. The SITL tlog's receiver
(0 % white) wanders 0.3 m over minutes, not over the few seconds a ramp is
told in: taken as independent, its 0.5 m/s carry-off stood at rate NIS 18.0
against the gate's 18.4 and was let back in and followed to 60 m.

The dead reckoning itself drifts at the rate of its velocity error, so the
rate is a fault only when it is *significant* against both:

    NIS_b = b^T (P_b + P_v)^-1 b > gate,

``P_v`` the prediction's horizontal velocity covariance now. That is decided
while the episode is young and ``P_v`` small, which is when a ramp stands out
from the drift; the monitor then keeps the fitted line, as it keeps a jump's
offset, and a later fix is credited only if "no offset" explains it at least
as well as the line's extrapolation.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from navfuse.stats import nis as nis_of

MIN_FIXES = 3
MIN_SPAN_S = 1.0  # a rate needs this much time: at 10 Hz three fixes span 0.2 s


@dataclass(frozen=True)
class RampFit:
    """``nu(t) = offset_en + rate_enps (t - t_ref)``, the slope's 2x2 covariance ``P_rate`` and ``NIS_b``."""

    t_ref: float
    offset_en: np.ndarray
    rate_enps: np.ndarray
    P_rate: np.ndarray
    nis_rate: float

    def at(self, t: float) -> np.ndarray:
        return self.offset_en + self.rate_enps * (t - self.t_ref)


def fit_ramp(t_s: Sequence[float], nu_en: Sequence[np.ndarray], var_m2: Sequence[float],
             P_v_en: np.ndarray, white_fraction: float = 1.0, tau_s: float = math.inf) -> Optional[RampFit]:
    """The line of the module doc through the innovations ``nu_en`` at ``t_s`` (variances ``var_m2``, of which
    ``white_fraction`` white and the rest shared with correlation time ``tau_s``), with ``NIS_b`` against the
    velocity covariance ``P_v_en``; None for fewer than ``MIN_FIXES`` fixes or a span under ``MIN_SPAN_S``."""
    t = np.asarray(t_s, float)
    if len(t) < MIN_FIXES or t[-1] - t[0] < MIN_SPAN_S:
        return None
    nu = np.asarray(nu_en, float).reshape(len(t), 2)
    var = np.asarray(var_m2, float)
    w = 1.0 / var
    t_ref = float(np.sum(w * t) / np.sum(w))
    dt = t - t_ref
    sxx = float(np.sum(w * dt * dt))
    a = (w @ nu) / np.sum(w)
    b = ((w * dt) @ nu) / sxx
    resid = nu - a - np.outer(dt, b)
    chi2_dof = float(np.sum(w[:, None] * resid ** 2)) / (2 * (len(t) - 2)) if len(t) > 2 else 1.0
    span = float(t[-1] - t[0])
    f = min(max(white_fraction, 0.0), 1.0)
    ends = f + (1.0 - f) * -math.expm1(-span / tau_s)  # of var: what differs between fixes T apart
    var_b = max(max(1.0, chi2_dof) / sxx, 2.0 * float(var.min()) * ends / span ** 2)
    P_b = var_b * np.eye(2)
    return RampFit(t_ref, a, b, P_b, nis_of(b, P_b + np.asarray(P_v_en, float)[:2, :2]))


def step_off_line_nis(rate_enps: np.ndarray, line_en: np.ndarray, nu_en: np.ndarray, nu_prev_en: np.ndarray,
                      dt_s: float, sigma_h_m: float, P_v_en: np.ndarray) -> tuple[float, float]:
    """How a fix stepped off a remembered line since the fix ``dt_s`` before it, ``(NIS_on, NIS_back)``:
    ``delta = (nu - nu') - b dt`` (the line's offset cancels) against ``S = 2 sigma_h^2 I + dt^2 P_v`` (the
    receiver's whole sigma at both fixes; the dead reckoning's velocity error over the step), as the line
    going on (``delta ~ 0``) and as the carry-off's end between the two fixes, a jump back to no offset
    (``delta ~ -J``, ``J = line_en`` the line's innovation now). The dead reckoning's drift reaches ``delta``
    only through ``P_v``; an estimate that moves on its own between fixes reaches it too, but not as ``-J``."""
    d = np.asarray(nu_en, float) - np.asarray(nu_prev_en, float) - np.asarray(rate_enps, float) * dt_s
    S = 2.0 * sigma_h_m ** 2 * np.eye(2) + dt_s ** 2 * np.asarray(P_v_en, float)[:2, :2]
    return nis_of(d, S), nis_of(d + np.asarray(line_en, float), S)
