"""The magnetometer's hard-iron offset from the log's own rotations: a sphere fit, only along what they show.

A hard-iron offset ``c`` (magnetised steel fixed to the vehicle) adds to every
reading in the body frame: ``m = R^T m_earth + c + noise``. As the vehicle
turns, the readings lie on a sphere of radius ``r = |m_earth|`` about ``c``:
``|m - c|^2 = r^2``, which is *linear* in ``(c, k = r^2 - |c|^2)``::

    |m|^2 = 2 m . c + k

Stacking the samples gives ``A x = y`` with rows ``(2 m^T, 1)``. Its least
squares is biased (the noise is in ``A`` too) and its covariance is not the
fit's, so it only starts a Gauss-Newton fit of the distances,
``e_i = |m_i - c| - r`` (noise: the reading's radial component, of a variance
``s^2`` measured from the residuals: no sensor noise is assumed), with a weak
prior ``c ~ N(0, (r / 2)^2)`` that pins what the turns do not show; its
covariance ``(J^T J)^-1`` gives ``P_c``.

Turns about one axis only (a yaw in a level hover) put the readings on a
circle: ``c`` along that axis is then not observable, and the part across it
is only as good as the axis is known (its tilt times the field along it), so
an offset is found only where all three of ``P_c``'s axes are seen (standard
deviation below ``max_sigma`` relative to ``r``; ``observable`` counts them):
a sphere, as an autopilot's own calibration asks for. It is significant when
``c^T P_c^-1 c`` passes the chi-square(3) gate at ``alpha`` and it explains
the field's size: the readings' distances to ``c`` vary at most half as much
as their norms do (``raw_spread``). The second test is for the model's own
error, which the first, with white noise in mind, would call significant: on
the real px4log, a field its autopilot calibrated, a 30 deg disturbance's
samples once made an offset of 12 % of the field "significant" at 6.8 sigma
while it left the norms' spread as it was. An autopilot's calibrated field
gives none. One round of outlier rejection (residuals beyond 4 MADs: a motor's
current, steel passed by) precedes the verdict.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from navfuse.stats import chi2_threshold


@dataclass(frozen=True)
class HardIronFit:
    """The verdict of one fit: the offset (body FRD, the field's units), its covariance, the sphere's radius,
    the count of the offset's axes the turns showed (module doc), the residuals' RMS, the readings used."""

    offset_frd: np.ndarray
    cov: np.ndarray
    radius: float
    observable: int
    rms: float
    n: int
    significant: bool
    raw_spread: float = 0.0  # the readings' norms' standard deviation (what an offset would explain)


def sphere_fit(fields_frd: np.ndarray, max_sigma: float = 0.02, alpha: float = 1e-3) -> Optional[HardIronFit]:
    """The hard-iron fit of ``N x 3`` readings (module doc), or None with fewer than 10 or where the fit fails."""
    m = np.asarray(fields_frd, float)
    m = m[np.all(np.isfinite(m), axis=1)]
    if len(m) < 10:
        return None
    keep = np.ones(len(m), bool)
    for _ in range(2):  # the fit, then again without the outliers of the first
        fit = _fit(m[keep], max_sigma, alpha)
        if fit is None:
            return None
        res = np.linalg.norm(m - fit.offset_frd, axis=1) - fit.radius
        mad = float(np.median(np.abs(res - np.median(res[keep])))) * 1.4826
        new = np.abs(res - np.median(res[keep])) <= 4.0 * max(mad, 1e-12)
        if new.sum() < 10 or np.array_equal(new, keep):
            break
        keep = new
    return fit


def _fit(m: np.ndarray, max_sigma: float, alpha: float, prior: float = 0.5) -> Optional[HardIronFit]:
    """One fit (:func:`_geometric`) and its verdict: the axes seen, and the two significance tests."""
    c, r, P = _geometric(m, prior)
    if P is None:
        return None
    P = P[:3, :3]
    sigma = np.sqrt(np.maximum(np.linalg.eigvalsh(0.5 * (P + P.T)), 0.0))
    seen = int(np.sum(sigma <= max_sigma * r))
    n = np.linalg.norm(m - c, axis=1)
    rms = float(np.sqrt(np.mean((n - r) ** 2)))
    nis = float(c @ np.linalg.solve(P, c))
    spread = float(np.std(np.linalg.norm(m, axis=1)))
    return HardIronFit(c, P, r, seen, rms, len(m), seen == 3 and nis > chi2_threshold(3, alpha) and rms <= 0.5 * spread,
                       spread)


def _geometric(m: np.ndarray, prior: float) -> tuple:
    """``(centre, radius, covariance of (centre, radius))`` of the sphere through ``m``: Gauss-Newton on the
    distances ``e_i = |m_i - c| - r`` from the prior's centre and the linear fit's noise, that noise ``s``
    then measured from the fit's own residuals, with a prior ``c ~ N(0, (prior r)^2)`` (a sphere whose turns
    leave an axis unseen stays solvable). The covariance is None when the fit fails."""
    A = np.hstack([2.0 * m, np.ones((len(m), 1))])
    x, *_ = np.linalg.lstsq(A, np.sum(m * m, axis=1), rcond=None)
    if not np.all(np.isfinite(x)) or len(m) <= 4:
        return None, 0.0, None
    c = np.zeros(3)  # the linear c is arbitrary along an unseen axis
    r = float(np.mean(np.linalg.norm(m, axis=1)))
    s = max(float(np.std(np.linalg.norm(m - x[:3], axis=1))), 1e-9 * r)
    for _ in range(3):  # s from the fit's own residuals, then again
        for _ in range(20):
            J, e = _whitened(m, c, r, s, prior * r)
            step, *_ = np.linalg.lstsq(J, -e, rcond=None)
            c, r = c + step[:3], r + float(step[3])
            if np.linalg.norm(step) < 1e-10 * r:
                break
        s = max(float(np.sqrt(np.sum((np.linalg.norm(m - c, axis=1) - r) ** 2) / (len(m) - 4))), 1e-9 * r)
    J, _ = _whitened(m, c, r, s, prior * r)
    try:
        P = np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return None, 0.0, None
    ok = np.all(np.isfinite(P)) and np.all(np.isfinite(c)) and r > 0.0
    return c, r, P if ok else None


def _whitened(m, c, r, s, sigma_prior):
    """The whitened Jacobian and residuals of the distances and of the prior on ``c``."""
    d = m - c
    n = np.linalg.norm(d, axis=1)
    J = np.vstack([np.hstack([-d / n[:, None], -np.ones((len(m), 1))]) / s,
                   np.hstack([np.eye(3), np.zeros((3, 1))]) / sigma_prior])
    return J, np.r_[(n - r) / s, c / sigma_prior]
