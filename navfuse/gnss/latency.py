"""The GNSS's latency against the IMU: when the track turned, and when the gyro felt it.

A fix stamped ``t`` that describes the vehicle at ``t - d`` (the receiver's
processing, the link, a log's clock) lags the IMU by ``d``. While the velocity
is constant nothing shows it: the track is the true one moved back along
itself, and the estimator fuses it as a position error of ``v d``, unclaimed
(2 m at 10 m/s and 0.2 s, against a 5 cm receiver). A turn shows it: the gyro
feels it ``d`` before the fixes make it.

**The gyro times it; the accelerometer confirms.** The velocity's change is
also the integrated specific force, but accelerometers are often filtered: on
KITTI (OXTS) a fit against the accelerometer (:func:`accel_latency_fit`) reads
the fixes 0.05 s *early* where the gyro reads them on time (-0.002 +- 0.009 s);
on the ArduCopter SITL tlog 0.04 s later than the gyro. So the turn is timed by
the yaw about the vertical, the gyro's rate rotated to ENU by the estimator's
attitude and integrated:

    psi(t) = int e_up . R_enu_body omega_body dt

and the GNSS's turn by its course ``chi``: of the receiver's velocity at the
fix times, or without one of each pair of consecutive fixes (a chord of a
steady turn points along the tangent at its middle, so it is the course at the
pair's midpoint). Over pairs of courses ``k, j``, ``j`` the first at least
``SPAN_S`` after ``k`` (every step between at most ``max_step_s``, both at
speeds above ``min_speed_mps``) the residual

    r_k(d) = vbar_k (wrap(chi_j - chi_k - (psi(t_j - d) - psi(t_k - d))) - b (t_j - t_k))

(``vbar_k`` the pair's mean speed: a course's noise is the velocity's over the
speed, so the residual is a lateral velocity, in m/s) is least at the latency.
``b`` is the gyro's bias about the vertical, fitted with ``d`` (least squares,
at each ``d``). The estimator's own bias estimate is not used: while the fixes
are late the smoother pulls it by whatever their inconsistency asks (on the
test's slalom with fixes 0.3 s late the yaw from it wanders 0.1 rad rms from
the truth, from the raw gyro 0.0004 rad, and the fit reads 0.24 s, not 0.30 s).
The course turns with the heading only where the vehicle moves along it, or at
a steady angle to it (a car, a fixed wing in a steady wind, a multirotor that
faces its leg); a multirotor that yaws while it flies sideways makes the
residuals large, and the standard error says so. A multirotor that yaws first
and lets its velocity follow (the simulated Turku flight: the course 0.3 s
behind the heading) fits well, and the gyro reads the lag as latency. The
accelerometer times the velocity itself and reads such fixes on time, so a
latency counts only where the two clocks agree (:func:`clocks_agree`).

With ``C0`` the mean over the ``n`` pairs of ``|r_k|^2`` (``m`` residuals a
pair: 1 against the gyro, 2 against the accelerometer) at the minimum ``d0``,
and ``J`` the residuals' sensitivity to ``d`` there (the rate of the yaw or of
the specific force at the pair's ends, with the part the bias takes projected
out), least squares in ``d`` gives

    se^2 = C0 / (m sum J^2)

(Gauss-Newton: the cost's own curvature measured on the grid was tried first.
On a circle flown at a steady rate, where nothing shows a latency, the cost is
flat but for noise, its minimum hopped between +0.14 and +0.36 s and its
measured curvature claimed se 0.09 s: counted. ``J`` is about zero there, and
the standard error large.) The span makes a turn's change large against the
courses' noise at any fix rate (a 10 Hz receiver's consecutive courses differ
by their noise more than by the turn); pairs ``SPAN_S`` apart share a course,
which makes them negatively correlated: against a smooth turn that counts the
information short, so the figure errs large. Without changes of turn rate
``J`` is zero and the standard error infinite: the latency is not observable,
and nothing is claimed.
"""
from __future__ import annotations

import math
from typing import NamedTuple, Optional

import numpy as np

GRID_S = np.round(np.arange(-1.0, 1.0 + 1e-9, 0.01), 6)  # the latencies tried
RATE_SPAN_S = 0.05  # the rates in the standard error are central differences over this either side
SPAN_S = 1.0  # the course's change is taken over at least this long (module doc)
GRID_CELLS = 250_000  # latencies x pairs costed at once: a few MB a temporary at any fix rate


class LatencyFit(NamedTuple):
    """A measured latency (s, the fix later than the IMU when positive), its standard error, the pairs it came
    from, their residual's rms (m/s) and the share of the course's turning the gyro explains (module doc)."""

    latency_s: float
    se_s: float
    pairs: int
    rms_mps: float
    explained: float


def velocities(t_s: np.ndarray, x_enu: np.ndarray, positions: bool, max_step_s: float) -> tuple:
    """``(t, v_enu_h)``: the receiver's horizontal velocities ``x_enu`` at ``t_s``, or with ``positions`` the
    velocity of each pair of consecutive positions at most ``max_step_s`` apart, at its midpoint."""
    t, x = np.asarray(t_s, float), np.asarray(x_enu, float)[:, :2]
    if positions:
        dt = np.diff(t)
        ok = (dt > 0) & (dt <= max_step_s)
        t, x = 0.5 * (t[1:] + t[:-1])[ok], (np.diff(x, axis=0)[ok].T / dt[ok]).T
    return t, x


def courses(t_s: np.ndarray, x_enu: np.ndarray, positions: bool, max_step_s: float) -> tuple:
    """``(t, chi_rad, speed_mps)``: the course and speed of :func:`velocities`."""
    t, v = velocities(t_s, x_enu, positions, max_step_s)
    return t, np.arctan2(v[:, 1], v[:, 0]), np.hypot(v[:, 0], v[:, 1])


def span_pairs(t_s: np.ndarray, max_step_s: float, span_s: float = SPAN_S) -> tuple[np.ndarray, np.ndarray]:
    """``(i, j)``: each sample ``i`` with the first ``j > i`` at least ``span_s`` later (or the next one, if that
    is later still), every step between them in ``(0, max_step_s]``."""
    t = np.asarray(t_s, float)
    if len(t) < 2:
        return np.zeros(0, int), np.zeros(0, int)
    i = np.arange(len(t) - 1)
    j = np.maximum(np.searchsorted(t, t[:-1] + span_s - 1e-9), i + 1)
    inside = j < len(t)
    i, j = i[inside], j[inside]
    step = np.diff(t)
    bad = np.concatenate([[0], np.cumsum((step <= 0) | (step > max_step_s))])  # bad steps before each sample
    keep = bad[j] == bad[i]
    return i[keep], j[keep]


def _usable_pairs(t: np.ndarray, speed: np.ndarray, t_imu: np.ndarray, max_step_s: float,
                  min_speed_mps: float) -> Optional[tuple[np.ndarray, np.ndarray]]:
    """The span pairs both at speeds above ``min_speed_mps`` whose spans stay inside the IMU's at every latency
    tried; None with fewer than 4 samples, 2 IMU samples or 3 such pairs (nothing to fit)."""
    if len(t) < 4 or len(t_imu) < 2:
        return None
    i, j = span_pairs(t, max_step_s)
    ok = ((speed[i] > min_speed_mps) & (speed[j] > min_speed_mps)
          & (t[i] - GRID_S[-1] >= t_imu[0]) & (t[j] - GRID_S[0] <= t_imu[-1]))
    return (i[ok], j[ok]) if ok.sum() >= 3 else None


def latency_fit(t_fix: np.ndarray, x_enu: np.ndarray, t_imu: np.ndarray, psi_rad: np.ndarray, positions: bool,
                max_step_s: float, min_speed_mps: float) -> Optional[LatencyFit]:
    """The latency of the fixes (the receiver's velocities ``x_enu``, or with ``positions`` the positions, at
    ``t_fix``) against the gyro's yaw ``psi_rad`` at ``t_imu`` (module doc); None with fewer than 3 pairs inside
    the yaw's span at every latency tried, or a minimum on the grid's edge (the latency is outside it, or
    nothing is observable)."""
    t, chi, speed = courses(t_fix, x_enu, positions, max_step_s)
    t_i, psi = np.asarray(t_imu, float), np.asarray(psi_rad, float)
    pairs = _usable_pairs(t, speed, t_i, max_step_s, min_speed_mps)
    if pairs is None:
        return None
    i, j = pairs
    a, b = t[i], t[j]
    dchi = np.angle(np.exp(1j * (chi[j] - chi[i])))  # a course through west crosses +-pi
    w2, span = (0.5 * (speed[i] + speed[j])) ** 2, b - a

    def costs(d: np.ndarray) -> np.ndarray:
        d = d[:, None]  # a row of residuals per latency tried
        e = np.angle(np.exp(1j * (dchi - (np.interp(b - d, t_i, psi) - np.interp(a - d, t_i, psi)))))
        bias = np.sum(w2 * e * span, axis=1) / np.sum(w2 * span ** 2)
        return np.mean(w2 * (e - bias[:, None] * span) ** 2, axis=1)

    def sensitivity(d: float) -> np.ndarray:
        w = np.sqrt(w2)
        return _without(w * (_rate(b - d, t_i, psi) - _rate(a - d, t_i, psi)), w * span)[:, None]

    return _grid_minimum(costs, sensitivity, float(np.mean(w2 * dchi ** 2)), len(a))


def accel_latency_fit(t_fix: np.ndarray, x_enu: np.ndarray, t_imu: np.ndarray, f_int_enu_h: np.ndarray,
                      positions: bool, max_step_s: float, min_speed_mps: float) -> Optional[LatencyFit]:
    """The latency of the same fixes as :func:`latency_fit` against the accelerometer: ``f_int_enu_h`` (n x 2) is
    the horizontal specific force rotated to ENU and integrated, at ``t_imu``. Over the same span pairs the
    residual is the velocity's change less the integrated specific force's over the span moved by ``d``,

        r_k(d) = (v_j - v_k) - (F(t_j - d) - F(t_k - d)) - c (t_j - t_k)

    with ``c`` the horizontal bias (the accelerometer's, and gravity leaking through a tilt error), fitted at
    each ``d``. Two residuals per pair (module doc). ``explained`` is the share of the velocity's
    change the accelerometer explains."""
    t, v = velocities(t_fix, x_enu, positions, max_step_s)
    t_i, F = np.asarray(t_imu, float), np.asarray(f_int_enu_h, float)
    pairs = _usable_pairs(t, np.hypot(v[:, 0], v[:, 1]), t_i, max_step_s, min_speed_mps)
    if pairs is None:
        return None
    i, j = pairs
    a, b = t[i], t[j]
    dv, span = v[j] - v[i], (b - a)[:, None]

    def costs(d: np.ndarray) -> np.ndarray:
        d = d[:, None]  # a (pairs x 2) block of residuals per latency tried
        e = dv - np.stack([np.interp(b - d, t_i, F[:, k]) - np.interp(a - d, t_i, F[:, k]) for k in (0, 1)], axis=2)
        bias = np.sum(e * span, axis=1) / np.sum(span ** 2)
        return np.mean(np.sum((e - bias[:, None, :] * span) ** 2, axis=2), axis=1)

    def sensitivity(d: float) -> np.ndarray:
        return np.column_stack([_without(_rate(b - d, t_i, F[:, k]) - _rate(a - d, t_i, F[:, k]), span[:, 0])
                                for k in (0, 1)])

    return _grid_minimum(costs, sensitivity, float(np.mean(np.sum(dv ** 2, axis=1))), len(a))


def _grid_minimum(costs, sensitivity, signal: float, n_pairs: int) -> Optional[LatencyFit]:
    """The latency where the mean cost over the ``n_pairs`` pairs is least (``costs``: at each latency of an
    array, each independently of the others, so the grid is costed in blocks of ``GRID_CELLS``): on the grid,
    then the parabola through its neighbours; its standard error from the residuals' ``sensitivity`` to it there
    (n x m, module doc); ``signal`` the mean square the residuals are measured against (its share explained).
    None on the grid's edge."""
    rows = max(1, GRID_CELLS // max(n_pairs, 1))
    c = np.concatenate([costs(GRID_S[k:k + rows]) for k in range(0, len(GRID_S), rows)])
    k = int(np.argmin(c))
    if k == 0 or k == len(GRID_S) - 1:
        return None
    d0 = float(GRID_S[k]) + parabola_offset(c[k - 1], c[k], c[k + 1], GRID_S[1] - GRID_S[0])
    c0 = float(costs(np.array([d0]))[0])
    J = sensitivity(d0)
    information = float(np.sum(J ** 2))
    se = math.sqrt(c0 / (J.shape[1] * information)) if information > 0 else math.inf
    return LatencyFit(d0, se, len(J), math.sqrt(c0), 1.0 - c0 / signal if signal > 0 else 0.0)


def _rate(t: np.ndarray, t_imu: np.ndarray, integral: np.ndarray) -> np.ndarray:
    """The rate of an integrated signal at ``t``: its central difference over ``RATE_SPAN_S`` either side."""
    h = RATE_SPAN_S
    return (np.interp(t + h, t_imu, integral) - np.interp(t - h, t_imu, integral)) / (2.0 * h)


def _without(J: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``J`` less its projection on the regressor ``x`` (a bias fitted beside the latency takes that part)."""
    return J - x * (float(x @ J) / float(x @ x))


def clocks_agree(gyro: LatencyFit, accel: Optional[LatencyFit], min_explained: float, tolerance_s: float) -> bool:
    """Whether the accelerometer's latency (:func:`accel_latency_fit`, explaining at least ``min_explained`` of the
    velocity's change) confirms the gyro's: within ``tolerance_s`` (what an accelerometer's filter may lag its
    gyro by) and twice their standard errors combined. A course that lags the heading moves the gyro's reading
    alone; an accelerometer with no finite standard error confirms nothing."""
    if accel is None or accel.explained < min_explained or not math.isfinite(accel.se_s):
        return False
    return abs(gyro.latency_s - accel.latency_s) <= tolerance_s + 2.0 * math.hypot(gyro.se_s, accel.se_s)


def parabola_offset(c_lo: float, c_mid: float, c_hi: float, step: float) -> float:
    """Where the parabola through three equally spaced values has its vertex, from the middle one (within half
    a step either side)."""
    den = c_lo - 2.0 * c_mid + c_hi
    if den <= 0:
        return 0.0
    return float(np.clip(0.5 * (c_lo - c_hi) / den, -0.5, 0.5)) * step
