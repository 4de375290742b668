"""Initial alignment: the full attitude, velocity and position from GNSS positions and preintegrated IMU.

No stillness and no magnetometer are needed. (With both, :class:`AlignmentWindow`
starts at once: roll and pitch from the still accelerometer, yaw from the
magnetometer's heading, :mod:`navfuse.fusion.magnetic`.) Over a window starting at the
first fix (time 0), the IMU is preintegrated in the body frame at the start
(``dP_j, dV_j, dR_j`` to each later fix time ``t_j``, zero bias). GTSAM's
preintegration identities then hold with the unknown start state::

    p_j = p_0 + v_0 t_j + 1/2 g t_j^2 + R_0 dP_j
    v_j = v_0 + g t_j + R_0 dV_j                  (when the receiver gives velocity)

They are *linear* in ``(p_0, v_0, M = R_0)``: stacking every fix gives a
linear least-squares problem in 15 unknowns whose ``M``, projected onto SO(3)
(SVD polar factor with det +1), starts a Gauss-Newton refinement over the 9
true unknowns ``(p_0, v_0, delta)`` with ``R_0 <- Exp(delta) R_0`` (``delta`` in
the ENU frame, so its third component is yaw) and the Jacobian
``d(R_0 dP_j)/d(delta) = -[R_0 dP_j]x``. The relaxed linear problem has more
freedom than a rotation and is biased by noise; the refinement is not, and it
is started from eight yaws about the linear answer so a poor start cannot
trap it. Gravity in ``dP`` fixes roll and pitch; horizontal acceleration
(turns, speed changes) fixes yaw. The yaw's standard deviation comes from the
Gauss-Newton covariance, so the caller can tell an observable alignment from a
guess; on a straight, steady track it falls back on the course over ground
(``course_yaw``), which is right for cars and fixed wings.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from navfuse.fusion.imu import roll_pitch_from_accel, static_window
from navfuse.fusion.magnetic import heading_rad
from navfuse.geo import (
    G0_MPS2,
    R_ENU_NED,
    R_NED_ENU,
    R_to_euler_zyx,
    euler_zyx_to_R,
    rot_z,
    skew,
)


@dataclass
class Alignment:
    R_enu_body_0: np.ndarray  # attitude at the window start
    p_enu_0: np.ndarray
    v_enu_0: np.ndarray
    yaw_sigma_rad: float
    residual_rms_m: float
    method: str  # "wahba_ls", "wahba_ls+ba" (with the accelerometer bias) or "course"
    accel_bias_mps2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    # The covariance of the attitude's error ``delta`` (``R = Exp(delta) R_fit``, about the ENU axes: the
    # last is yaw), rad^2, from the fit; None: not measured. It holds at every time of the window.
    att_cov_enu: Optional[np.ndarray] = None


def _polar_so3(M: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def _rows(t, dP, p_meas, g_enu):
    """Design rows of the position equations for one fix: A x = b, x = [p0, v0, vec(M)]."""
    A = np.zeros((3, 15))
    A[:, 0:3] = np.eye(3)
    A[:, 3:6] = np.eye(3) * t
    A[:, 6:15] = np.kron(dP.reshape(1, 3), np.eye(3))  # M dP = (dP^T kron I) vec_colmajor(M)
    b = p_meas - 0.5 * g_enu * t * t
    return A, b


def _skew_stack(v: np.ndarray) -> np.ndarray:
    """``(N, 3)`` vectors to ``(N, 3, 3)`` cross-product matrices."""
    S = np.zeros((len(v), 3, 3))
    S[:, 0, 1], S[:, 0, 2] = -v[:, 2], v[:, 1]
    S[:, 1, 0], S[:, 1, 2] = v[:, 2], -v[:, 0]
    S[:, 2, 0], S[:, 2, 1] = -v[:, 1], v[:, 0]
    return S


def _gauss_newton(R0, t, dP, p_meas, g_enu, iters=8, dP_dba=None, ba_prior_weight=0.0, vel=None):
    """Refine ``(p0, v0, R0[, b_a])``; returns them, the position residuals (N, 3) and the normal matrix.

    ``vel``: ``(dV (N, 3), v_meas (N, 3), dV_dba (N, 3, 3) or None, w)``, the receiver's velocities
    (NaN where it gave none) as rows ``w (v_j - g t_j) = w (v0 + R0 dV_j)``, ``w = sigma_fix / sigma_v``,
    with the Jacobian ``-[R0 dV_j]x`` in the rotation: a velocity's change is the acceleration itself, which
    positions show only through its second integral.

    With ``dP_dba`` (N, 3, 3), the accelerometer bias ``b_a`` is estimated too:
    ``dP_j(b_a) = dP_j + dP_dba_j b_a`` to first order (the preintegration's own
    bias Jacobian), which matters over long windows of sparse fixes. The bias
    carries a zero-mean prior, rows ``w b_a = 0`` with ``w = sigma_fix / sigma_b``:
    in unaccelerated flight a bias and a tilt bend the track alike, and without
    the prior the fit trades one for the other (we saw a 40 deg pitch error).
    """
    p0 = np.zeros(3)
    v0 = np.zeros(3)
    ba = np.zeros(3)
    n = len(t)
    m = 9 if dP_dba is None else 12
    b = p_meas - 0.5 * g_enu * t[:, None] ** 2
    n_prior = 3 if (dP_dba is not None and ba_prior_weight > 0) else 0
    if vel is not None:
        dV, v_meas, dV_dba, w_v = vel
        ok_v = np.isfinite(v_meas).reshape(-1)  # the components the receiver gave
        bv = (v_meas - g_enu * t[:, None]).reshape(-1)[ok_v]
    else:
        ok_v, bv = np.zeros(0, bool), np.zeros(0)
    nv = len(bv)
    J = np.zeros((3 * n + nv + n_prior, m))
    if n_prior:
        J[3 * n + nv:, 9:12] = np.eye(3) * ba_prior_weight
    for j, tj in enumerate(t):
        J[3 * j:3 * j + 3, 0:3] = np.eye(3)
        J[3 * j:3 * j + 3, 3:6] = np.eye(3) * tj
    if nv:
        J[3 * n:3 * n + nv, 3:6] = np.tile(np.eye(3), (n, 1))[ok_v] * w_v

    def dP_of(ba_):
        return dP if dP_dba is None else dP + np.einsum("nij,j->ni", dP_dba, ba_)

    def dV_of(ba_):
        return dV if dV_dba is None or dP_dba is None else dV + np.einsum("nij,j->ni", dV_dba, ba_)

    for it in range(iters):
        RdP = dP_of(ba) @ R0.T
        res = b - p0 - np.outer(t, v0) - RdP
        J[:3 * n, 6:9] = -_skew_stack(RdP).reshape(3 * n, 3)
        if dP_dba is not None:
            J[:3 * n, 9:12] = np.einsum("ij,njk->nik", R0, dP_dba).reshape(3 * n, 3)
        rhs = [res.reshape(-1)]
        if nv:
            RdV = dV_of(ba) @ R0.T
            rhs.append(w_v * (bv - (v0 + RdV).reshape(-1)[ok_v]))
            J[3 * n:3 * n + nv, 6:9] = -_skew_stack(RdV).reshape(3 * n, 3)[ok_v] * w_v
            if dP_dba is not None and dV_dba is not None:
                J[3 * n:3 * n + nv, 9:12] = np.einsum("ij,njk->nik", R0, dV_dba).reshape(3 * n, 3)[ok_v] * w_v
        if n_prior:
            rhs.append(-ba_prior_weight * ba)
        dx, *_ = np.linalg.lstsq(J, np.concatenate(rhs), rcond=None)
        p0 = p0 + dx[0:3]
        v0 = v0 + dx[3:6]
        R0 = _exp_so3(dx[6:9]) @ R0
        if dP_dba is not None:
            ba = ba + dx[9:12]
        if np.linalg.norm(dx[6:9]) < 1e-10 and it > 0:
            break
    res = b - p0 - np.outer(t, v0) - dP_of(ba) @ R0.T
    return p0, v0, R0, res, J.T @ J, ba


def _exp_so3(w):
    th = np.linalg.norm(w)
    K = skew(w)
    if th < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + np.sin(th) / th * K + (1 - np.cos(th)) / th**2 * (K @ K)


def align_from_positions(t_s: np.ndarray, p_enu: np.ndarray, dP_body: np.ndarray, sigma_m: float = 1.0,
                         gravity_mps2: float = G0_MPS2, dP_dba: Optional[np.ndarray] = None,
                         accel_bias_prior_mps2: Optional[float] = None, dV_body: Optional[np.ndarray] = None,
                         v_enu: Optional[np.ndarray] = None, sigma_v_mps: float = 0.5,
                         dV_dba: Optional[np.ndarray] = None) -> Optional[Alignment]:
    """Align from ``N >= 5`` fixes: times from the window start (s), ENU positions, preintegrated ``dP``;
    with ``dV_body`` and ``v_enu`` (N, 3, NaN where the receiver gave none) its velocities too, at
    ``sigma_v_mps``.

    Returns ``None`` when the problem is degenerate (too few fixes, no motion
    information at all).
    """
    t = np.asarray(t_s, dtype=float)
    p = np.asarray(p_enu, dtype=float)
    dP = np.asarray(dP_body, dtype=float)
    if len(t) < 5 or t[-1] - t[0] < 1.0:
        return None
    g = np.array([0.0, 0.0, -gravity_mps2])
    A = np.vstack([_rows(tj, dPj, pj, g)[0] for tj, dPj, pj in zip(t, dP, p)])
    b = np.concatenate([_rows(tj, dPj, pj, g)[1] for tj, dPj, pj in zip(t, dP, p)])
    x, *_ = np.linalg.lstsq(A, b, rcond=None)
    if not np.all(np.isfinite(x)):
        return None
    R_lin = _polar_so3(x[6:15].reshape(3, 3, order="F"))
    vel = None
    if dV_body is not None and v_enu is not None and np.isfinite(v_enu).any():
        vel = (np.asarray(dV_body, float), np.asarray(v_enu, float), dV_dba, sigma_m / sigma_v_mps)
    best = None
    for k in range(8):
        w = sigma_m / accel_bias_prior_mps2 if accel_bias_prior_mps2 else 0.0
        p0, v0, R0, res, H, ba = _gauss_newton(rot_z(k * np.pi / 4) @ R_lin, t, dP, p, g, dP_dba=dP_dba,
                                               ba_prior_weight=w, vel=vel)
        cost = float(np.sum(res**2))
        if np.all(np.isfinite(res)) and (best is None or cost < best[0]):
            best = (cost, p0, v0, R0, res, H, ba)
    if best is None:
        return None
    _, p0, v0, R0, res, H, ba = best
    rms = float(np.sqrt(np.mean(res**2)))
    sigma2 = max(sigma_m, rms) ** 2
    try:
        att_cov = np.linalg.inv(H)[6:9, 6:9] * sigma2
    except np.linalg.LinAlgError:
        att_cov = np.full((3, 3), np.inf)
    return Alignment(R0, p0, v0, float(np.sqrt(max(att_cov[2, 2], 0.0))), rms,
                     "wahba_ls" if dP_dba is None else "wahba_ls+ba", ba, att_cov)


def to_last_body_frame(imu: list, gyro_bias) -> tuple[np.ndarray, np.ndarray]:
    """``(mean specific force, M)`` over IMU samples ``(t, accel, gyro)``: each turned into the body frame of
    the last by the gyro (bias removed), ``M[k] = R_{B_k <- B_last}`` (so ``M[k]^T x_k`` is ``x_k`` in the
    last body frame); the mean force is gravity's direction there when the mean acceleration is small."""
    n = len(imu)
    M = np.zeros((n, 3, 3))
    M[-1] = np.eye(3)
    for k in range(n - 2, -1, -1):
        dt = imu[k + 1][0] - imu[k][0]
        M[k] = _exp_so3((np.asarray(imu[k + 1][2], float) - gyro_bias) * dt) @ M[k + 1]
    f = np.mean([M[k].T @ np.asarray(imu[k][1], float) for k in range(n)], axis=0)
    return f, M


def course_yaw(al: Alignment) -> Alignment:
    """Replace the yaw by the course over ground (nose along the horizontal velocity)."""
    roll, pitch, _ = R_to_euler_zyx(R_NED_ENU @ al.R_enu_body_0)
    course = float(np.arctan2(al.v_enu_0[0], al.v_enu_0[1]))  # from north towards east
    R0 = R_ENU_NED @ euler_zyx_to_R(roll, pitch, course)
    return Alignment(R0, al.p_enu_0, al.v_enu_0, np.radians(15.0), al.residual_rms_m, "course", al.accel_bias_mps2)


@dataclass
class InitialState:
    """The state at the last fix of an alignment window, ready to start an estimator."""

    t: float
    R_enu_body: np.ndarray
    p_enu: np.ndarray
    v_enu: np.ndarray
    alignment: Alignment
    imu_after: list  # (t, accel, gyro) samples after ``t``, to be replayed
    gyro_bias_radps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gyro_bias_sigma_radps: Optional[float] = None  # known from a still period, else None


class AlignmentWindow:
    """Collect IMU samples and fixes from the first fix on; :meth:`add_fix` returns an InitialState when ready.

    While the vehicle is still (:func:`navfuse.fusion.imu.static_window` over
    ``still_s``), the mean gyro reading is its bias (the Earth's rate included):
    the alignment preintegrates with it removed, and the estimator starts from it.

    With the magnetometer's samples (:meth:`add_mag`) and the declination
    (``declination_rad``, set once the place is known), ready at the first fix
    whose last ``still_s`` are still (method ``static_mag``) or, with the
    receiver's velocity, hover (``level_mag``: it changed by less than
    ``level_accel_mps2 * still_s``): the specific force and the field over that
    window, each turned into the body frame at its end by the gyro, averaged;
    roll and pitch from the mean force (gravity: the mean acceleration is
    small), yaw from the mean field's heading (sigma ``mag_yaw_sigma_rad``).

    Else ready means: at least ``window_s`` and 5 fixes, and a yaw standard deviation
    below ``max_yaw_sigma_rad``. Past ``max_window_s`` a moving vehicle falls
    back on the course over ground (``course_fallback``: cars, fixed wings; not
    multirotors, which fly sideways); a still one keeps a bounded window and waits.

    Until then, from ``provisional_after_s`` (None: never) of fixes on, each fit that starts nothing (once a
    second) and knows the yaw to ``provisional_max_yaw_sigma_rad`` (``provisional``: both) leaves the
    window's state at its last fix as :attr:`provisional`, with the fit's attitude covariance. The fit has
    the receiver's velocities where it gives them, even when ``use_velocity`` is off: this state starts
    nothing, so their cost to the first keyframes does not apply. It is an output the caller may publish,
    as sure as the fit says, while the alignment waits for a turn.
    """

    def __init__(self, window_s: float = 5.0, max_window_s: float = 60.0, max_yaw_sigma_rad: float = np.radians(5.0),
                 min_speed_mps: float = 2.0, gravity_mps2: float = G0_MPS2, course_fallback: bool = True,
                 accel_bias_prior_mps2: Optional[float] = None, mag_yaw_sigma_rad: float = np.radians(5.0),
                 use_velocity: bool = True, provisional: tuple = (2.0, np.radians(20.0))):
        self.window_s = window_s
        self.provisional_after_s, self.provisional_max_yaw_sigma_rad = provisional
        self.provisional: Optional[InitialState] = None
        self._last_provisional_t = -np.inf
        self.mag_yaw_sigma_rad = mag_yaw_sigma_rad
        self.declination_rad: Optional[float] = None
        self._mags: deque = deque()  # (t, field FRD) over the last still_s
        self._vels: deque = deque()  # (t, v_enu) of the fixes over the last still_s
        self.level_accel_mps2 = 0.25
        self.accel_bias_prior_mps2 = accel_bias_prior_mps2
        self.max_window_s = max_window_s
        self.max_yaw_sigma_rad = max_yaw_sigma_rad
        self.min_speed_mps = min_speed_mps
        self.gravity_mps2 = gravity_mps2
        self.course_fallback = course_fallback
        self.bias_window_s = 15.0
        self.imu: list = []
        self.fixes: list = []  # (t, p_enu, sigma_h, v_enu: NaN where the receiver gave none)
        self._last_try_t = -np.inf
        self.still_s = 2.0
        self._recent: deque = deque()
        self._last_still_check_t = -np.inf
        self.gyro_bias = np.zeros(3)
        self.gyro_bias_sigma: Optional[float] = None
        self.use_velocity = use_velocity
        self.sigma_v_mps = 0.5
        self._still_n = 0
        self._still_sum = self._still_sq = 0.0
        self._moving = False  # the fixes show the vehicle moving (over at least 1 s)

    def add_imu(self, t: float, accel, gyro, filled: bool = False) -> None:
        """One IMU sample. ``filled``: made up by the source (``ImuSample.filled``).

        The window's model is noise-free preintegration between fixes, so it
        never spans made-up samples: one drops the window, and it starts again
        at the first fix after them.
        """
        if filled:
            self.imu, self.fixes = [], []
            self.provisional = None
            self._recent.clear()
            self._still_n = 0
            return
        if self.fixes or not self.imu:
            self.imu.append((t, accel, gyro))
        else:
            self.imu[-1] = (t, accel, gyro)  # before the first fix only the latest sample matters
        self._watch_stillness(t, accel, gyro)

    def _watch_stillness(self, t: float, accel, gyro) -> None:
        """Every 0.5 s: is the last ``still_s`` still? Average the gyro over the whole still period."""

        self._recent.append((t, accel, gyro))
        while self._recent and self._recent[0][0] < t - self.still_s:
            self._recent.popleft()
        if t - self._last_still_check_t < 0.5 or t - self._recent[0][0] < 0.9 * self.still_s:
            return
        t_prev_check, self._last_still_check_t = self._last_still_check_t, t
        acc = np.array([r[1] for r in self._recent])
        gyr = np.array([r[2] for r in self._recent])
        # Steady flight in a gentle turn looks still to an IMU (the rotation hides in the noise); the fixes
        # say otherwise, and a "bias" averaged there would be the turn rate.
        if self._moving or not static_window(acc, gyr):
            self._still_n = 0
            return
        if self._still_n == 0:  # a still period begins: its first window
            new = gyr
            self._still_sum = self._still_sq = 0.0
        else:  # it goes on: the samples since the last check
            new = np.array([r[2] for r in self._recent if r[0] > t_prev_check])
        self._still_n += len(new)
        self._still_sum = self._still_sum + new.sum(axis=0)
        self._still_sq = self._still_sq + (new**2).sum(axis=0)
        n = self._still_n
        self.gyro_bias = self._still_sum / n
        std = np.sqrt(np.maximum(self._still_sq / n - self.gyro_bias**2, 0.0))
        # The mean's uncertainty, floored: a still period also holds slow bias drift.
        self.gyro_bias_sigma = max(float(std.max()) / np.sqrt(n), 5e-5)

    def add_mag(self, t: float, field_frd) -> None:
        self._mags.append((t, np.asarray(field_frd, float)))
        while self._mags and self._mags[0][0] < t - self.still_s:
            self._mags.popleft()

    def add_fix(self, t: float, p_enu, sigma_h_m: float, v_enu=None, sigma_v_mps: float = 0.5) -> Optional[InitialState]:
        """A fix (``v_enu``: the receiver's velocity, when it gives one, at ``sigma_v_mps``); the start when ready
        (class doc)."""
        if not self.imu:
            return None
        v = np.full(3, np.nan) if v_enu is None else np.asarray(v_enu, dtype=float)
        self.fixes.append((t, np.asarray(p_enu, dtype=float), float(sigma_h_m), v))
        self.sigma_v_mps = float(sigma_v_mps)
        if v_enu is not None and np.all(np.isfinite(np.asarray(v_enu, float)[:2])):
            self._vels.append((t, np.asarray(v_enu, float)))
        while self._vels and self._vels[0][0] < t - self.still_s:
            self._vels.popleft()
        self._note_motion()
        if self.declination_rad is not None:
            state = self._level_mag(t)
            if state is not None:
                return state
        if len(self.fixes) < 5 or self.fixes[-1][0] - self.fixes[0][0] < self.window_s:
            self._early_provisional(t)
            return None
        if t - self._last_try_t < 1.0:  # a try costs a window's preintegration: once a second
            return None
        self._last_try_t = t
        return self._try()

    def _early_provisional(self, t: float) -> None:
        """Before the window is full: a provisional state once a second from ``provisional_after_s`` on."""
        if self.provisional_after_s is None or len(self.fixes) < 5 or t - self._last_provisional_t < 1.0 or \
                self.fixes[-1][0] - self.fixes[0][0] < self.provisional_after_s:
            return
        rows = self._preintegrate()
        if len(rows) >= 5 and rows[-1][0] >= self.provisional_after_s:  # a fit was tried: the next in 1 s
            self._last_provisional_t = t
            self._note_provisional(rows, None)

    def _level_mag(self, t: float) -> Optional[InitialState]:
        """The start from a still or hovering window and the magnetometer (class docstring), or None."""
        still = self._still_n > 0 and t - self._last_still_check_t < 1.0 and not self._moving
        hover = len(self._vels) >= 3 and self._vels[-1][0] - self._vels[0][0] >= 0.5 * self.still_s and \
            float(np.linalg.norm((self._vels[-1][1] - self._vels[0][1])[:2])) < self.level_accel_mps2 * self.still_s
        imu = [r for r in self._recent if r[0] <= t]
        mags = [(tm, m) for tm, m in self._mags if imu and imu[0][0] <= tm <= t]
        if not (still or hover) or len(mags) < 3 or len(imu) < 5 or imu[-1][0] - imu[0][0] < 0.75 * self.still_s:
            return None
        f_end, turn = to_last_body_frame(imu, self.gyro_bias)
        if abs(float(np.linalg.norm(f_end)) - self.gravity_mps2) > 0.5:
            return None
        roll, pitch = roll_pitch_from_accel(f_end)
        t_imu = np.array([r[0] for r in imu])
        m_end = np.mean([turn[min(np.searchsorted(t_imu, tm), len(turn) - 1)].T @ m for tm, m in mags], axis=0)
        yaw = heading_rad(m_end, roll, pitch, self.declination_rad)
        R = R_ENU_NED @ euler_zyx_to_R(roll, pitch, yaw)
        p, sigma_h = self.fixes[-1][1], self.fixes[-1][2]
        v = np.nan_to_num(self._vels[-1][1]) if self._vels else np.zeros(3)
        al = Alignment(R, p, v, self.mag_yaw_sigma_rad, sigma_h, "static_mag" if still else "level_mag")
        state = InitialState(imu[-1][0], R, p, v, al, [s for s in self.imu if s[0] > imu[-1][0]],
                             self.gyro_bias.copy(), self.gyro_bias_sigma if still else None)
        self.imu, self.fixes = [], []
        return state

    def _note_motion(self) -> None:
        """Moving: the newest fix and the latest one at least 1 s before it are ``min_speed_mps`` apart or more.

        A still period that is going on when motion shows was no still period: its bias is dropped.
        """
        t, p, s = self.fixes[-1][:3]
        for t0, p0, s0, _ in reversed(self.fixes[:-1]):
            if t - t0 >= 1.0:
                d = float(np.linalg.norm((p - p0)[:2])) - 3.0 * math.hypot(s, s0)
                self._moving = d / (t - t0) > self.min_speed_mps
                break
        if self._moving and self._still_n > 0:
            self._still_n = 0
            self.gyro_bias = np.zeros(3)
            self.gyro_bias_sigma = None

    def _preintegrate(self):
        import gtsam

        pim = gtsam.PreintegratedImuMeasurements(gtsam.PreintegrationParams.MakeSharedU(self.gravity_mps2),
                                                 gtsam.imuBias.ConstantBias(np.zeros(3), self.gyro_bias))
        t0 = self.fixes[0][0]
        rows = []  # (t - t0, p, sigma, dP, dV, dR, dP/dba, dV/dba, v_enu)
        j, t_cur = 0, t0
        # d(dP)/d(b_a) and d(dV)/d(b_a): dV += -dR dt, dP += dV_ba dt - dR dt^2 / 2 per step.
        Jp, Jv = np.zeros((3, 3)), np.zeros((3, 3))

        def step(acc, gyr, dt):
            nonlocal Jp, Jv
            dR = pim.deltaRij().matrix()
            Jp = Jp + Jv * dt - 0.5 * dR * dt * dt
            Jv = Jv - dR * dt
            pim.integrateMeasurement(acc, gyr, dt)

        for t, acc, gyr in self.imu:  # each sample holds over (t_prev, t]
            if t <= t0:
                continue
            while j < len(self.fixes) and self.fixes[j][0] <= t:
                tf, p, s, v = self.fixes[j]
                if tf > t_cur:
                    step(acc, gyr, tf - t_cur)
                    t_cur = tf
                rows.append((tf - t0, p, s, np.array(pim.deltaPij()), np.array(pim.deltaVij()),
                             pim.deltaRij().matrix(), Jp.copy(), Jv.copy(), v))
                j += 1
            if t > t_cur:
                step(acc, gyr, t - t_cur)
                t_cur = t
        return rows

    def _fit(self, rows: list, use_velocity: bool) -> Optional[Alignment]:
        """The alignment over the window's ``rows`` (:meth:`_preintegrate`), or None if degenerate."""
        ts = np.array([r[0] for r in rows])
        p = np.array([r[1] for r in rows])
        dP_all = np.array([r[3] for r in rows])
        sigma = float(np.median([r[2] for r in rows]))
        vel = {}
        if use_velocity:
            vel = {"dV_body": np.array([r[4] for r in rows]), "v_enu": np.array([r[8] for r in rows]),
                   "sigma_v_mps": self.sigma_v_mps}
        al = align_from_positions(ts, p, dP_all, sigma_m=sigma, gravity_mps2=self.gravity_mps2, **vel)
        # Over a long window an accelerometer bias bends the track by b t^2 / 2: when the
        # plain fit does not explain the fixes (residual above 2 sigma), estimate the bias too.
        if ts[-1] > self.bias_window_s and len(rows) >= 7 and (al is None or al.residual_rms_m > 2.0 * sigma):
            al_b = align_from_positions(ts, p, dP_all, sigma_m=sigma, gravity_mps2=self.gravity_mps2,
                                        dP_dba=np.array([r[6] for r in rows]),
                                        accel_bias_prior_mps2=self.accel_bias_prior_mps2,
                                        dV_dba=np.array([r[7] for r in rows]) if vel else None, **vel)
            if al_b is not None and (al is None or al_b.yaw_sigma_rad <= max(al.yaw_sigma_rad, self.max_yaw_sigma_rad)):
                al = al_b
        return al

    def _state_at_end(self, al: Alignment, rows: list) -> InitialState:
        """The alignment's state carried to the window's last fix, with the IMU samples after it."""
        tj, _, _, dP, dV, dR, Jp, Jv, _ = rows[-1]
        dP, dV = dP + Jp @ al.accel_bias_mps2, dV + Jv @ al.accel_bias_mps2
        g = np.array([0.0, 0.0, -self.gravity_mps2])
        t_end = self.fixes[0][0] + tj
        return InitialState(
            t=t_end,
            R_enu_body=al.R_enu_body_0 @ dR,
            p_enu=al.p_enu_0 + al.v_enu_0 * tj + 0.5 * g * tj**2 + al.R_enu_body_0 @ dP,
            v_enu=al.v_enu_0 + g * tj + al.R_enu_body_0 @ dV,
            alignment=al,
            imu_after=[s for s in self.imu if s[0] > t_end],
            gyro_bias_radps=self.gyro_bias.copy(),
            gyro_bias_sigma_radps=self.gyro_bias_sigma,
        )

    def _note_provisional(self, rows: list, al: Optional[Alignment]) -> bool:
        """Keep the window's best state so far as :attr:`provisional` (class doc): the fit ``al`` when it had the
        receiver's velocities, else one with them (they sharpen the attitude; this state starts nothing)."""
        if self.provisional_after_s is None or not rows or rows[-1][0] < self.provisional_after_s:
            return False
        has_v = any(np.isfinite(r[8][:2]).all() for r in rows)
        if al is None or (has_v and not self.use_velocity):
            al = self._fit(rows, has_v)
        if al is None or not np.all(np.isfinite(al.att_cov_enu)) or \
                al.yaw_sigma_rad > self.provisional_max_yaw_sigma_rad:
            return False
        self.provisional = self._state_at_end(al, rows)
        return True

    def take_provisional(self) -> Optional[InitialState]:
        """The provisional state noted since the last call (:attr:`provisional`), or None; it is taken once."""
        st, self.provisional = self.provisional, None
        return st

    def _try(self) -> Optional[InitialState]:
        rows = self._preintegrate()
        if len(rows) < 5:
            return None
        al = self._fit(rows, self.use_velocity)
        if al is None:
            self._note_provisional(rows, al)
            return None
        span = self.fixes[-1][0] - self.fixes[0][0]
        if al.yaw_sigma_rad > self.max_yaw_sigma_rad:
            self._note_provisional(rows, al)
            if span < self.max_window_s or not self.course_fallback:
                # Wait for a turn or a speed change. A multirotor may fly sideways:
                # its course says nothing of its heading, so it only ever waits.
                if span > self.max_window_s:
                    self.fixes = self.fixes[-int(max(5, len(self.fixes) // 2)):]
                    self.imu = [s for s in self.imu if s[0] >= self.fixes[0][0] - 1.0]
                return None
            if np.linalg.norm(al.v_enu_0[:2]) < self.min_speed_mps:
                self.fixes = self.fixes[-5:]  # still: keep waiting, bounded
                self.imu = [s for s in self.imu if s[0] >= self.fixes[0][0] - 1.0]
                return None
            al = course_yaw(al)
        state = self._state_at_end(al, rows)
        self.imu, self.fixes = [], []
        self.provisional = None
        return state
