"""IMU calibration against a reference attitude: time offset and mounting rotation.

Both work on angular rate, which does not depend on where the IMU points:

* body rates from a reference attitude sequence ``R_k`` (nav <- body):
  ``w_k = Log(R_k^T R_{k+1}) / dt`` at the interval's middle;
* the time offset is the lag that maximises the normalised cross-correlation
  of the rate *magnitudes* ``|w_imu(t + lag)|`` and ``|w_ref(t)|`` (a magnitude
  is the same in any frame, so no mounting is needed yet), refined to a
  fraction of a sample by a parabola through the peak;
* the mounting ``R_body_sensor`` then solves Wahba's problem
  ``min sum |w_body - R w_sensor|^2`` by SVD (Kabsch), with the offset applied.
"""
from __future__ import annotations

import numpy as np


def log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vector of ``R`` (axis times angle), stable near 0 and pi."""
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    th = np.arccos(c)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if th < 1e-6:
        return 0.5 * v
    if np.pi - th < 1e-4:  # near pi: from the symmetric part
        A = (R + np.eye(3)) / 2.0
        axis = A[:, int(np.argmax(np.diag(A)))]
        axis = axis / np.linalg.norm(axis)
        return axis * th
    return th / (2.0 * np.sin(th)) * v


def body_rates(t: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(t_mid, w_body)`` from attitudes ``R`` (N, 3, 3) at times ``t``."""
    t = np.asarray(t, dtype=float)
    keep = np.r_[True, np.diff(t) > 0]  # repeated time stamps (seen in real logs) carry no rate
    t, R = t[keep], np.asarray(R)[keep]
    w = np.array([log_so3(R[k].T @ R[k + 1]) / (t[k + 1] - t[k]) for k in range(len(t) - 1)])
    return 0.5 * (t[1:] + t[:-1]), w


def _ncc(a: np.ndarray, b: np.ndarray) -> float:
    a = a - a.mean()
    b = b - b.mean()
    d = np.sqrt((a @ a) * (b @ b))
    return float(a @ b / d) if d > 0 else 0.0


def time_offset(t_a: np.ndarray, x_a: np.ndarray, t_b: np.ndarray, x_b: np.ndarray, max_lag_s: float = 2.0,
                step_s: float = 0.005) -> tuple[float, float]:
    """The ``lag`` with ``x_a(t + lag) ~ x_b(t)``, and its correlation: ``(lag_s, ncc)``.

    Signals are scalar series; ``x_a`` is interpolated at ``t_b + lag`` for
    lags on a ``step_s`` grid, over the times where both exist.
    """
    lags = np.arange(-max_lag_s, max_lag_s + step_s / 2, step_s)
    scores = np.full(len(lags), -np.inf)
    for i, lag in enumerate(lags):
        tt = t_b + lag
        ok = (tt >= t_a[0]) & (tt <= t_a[-1])
        if ok.sum() < 20:
            continue
        scores[i] = _ncc(np.interp(tt[ok], t_a, x_a), x_b[ok])
    k = int(np.argmax(scores))
    lag = lags[k]
    if 0 < k < len(lags) - 1 and np.isfinite(scores[k - 1]) and np.isfinite(scores[k + 1]):
        y0, y1, y2 = scores[k - 1], scores[k], scores[k + 1]
        den = y0 - 2 * y1 + y2
        if den < 0:
            lag += 0.5 * (y0 - y2) / den * step_s
    return float(lag), float(scores[k])


def mounting_rotation(w_sensor: np.ndarray, w_body: np.ndarray) -> np.ndarray:
    """``R_body_sensor`` minimising ``sum |w_body - R w_sensor|^2`` (Kabsch, det +1)."""
    H = np.asarray(w_sensor).T @ np.asarray(w_body)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    return Vt.T @ D @ U.T
