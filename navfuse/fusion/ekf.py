"""Baseline: a loosely coupled INS/GNSS error-state EKF (15 states) on filterpy.

The comparison every benchmark and report runs beside the Navigator: what a
classic autopilot-style filter does with the same data. Same input records,
same alignment (:class:`navfuse.fusion.align.AlignmentWindow`), same output.

Nominal state: ``p_enu, v_enu, R_enu_body, b_a, b_g``, propagated by strapdown
integration of each IMU sample (held over the interval before it)::

    a = R (f - b_a) + g,   p += v dt + a dt^2 / 2,   v += a dt,   R <- R Exp((w - b_g) dt)

Error state ``dx = [dp, dv, dtheta (body), db_a, db_g]`` with
``R_true = R Exp(dtheta)``; its transition for one step, to first order::

    dp' = dv
    dv' = -R [f - b_a]x dtheta - R db_a
    dtheta' = -[w - b_g]x dtheta - db_g
    db' = random walk

``Phi = I + F dt`` and ``Q`` from the noise densities (``sigma^2 dt``); filterpy's
``KalmanFilter`` carries ``P`` (predict with ``F, Q``; update with ``H, R`` on
the GNSS position and, when given, velocity). After each update the error is
injected into the nominal state and reset to zero.
"""
from __future__ import annotations

import math
import time
from collections import deque
from typing import Optional

import numpy as np

from navfuse.fusion.align import AlignmentWindow
from navfuse.fusion.config import NavigatorConfig, fill_noise, gnss_sigmas
from navfuse.fusion.filter_base import WithoutSmoother
from navfuse.geo import G0_MPS2, LocalFrame, skew
from navfuse.stats import nis
from navfuse.types import GnssFix, GnssState, ImuSample, NavSolution

GRAVITY_ENU = np.array([0.0, 0.0, -G0_MPS2])


def exp_so3(w: np.ndarray) -> np.ndarray:
    """Rodrigues: ``Exp(w) = I + sin(t)/t K + (1 - cos(t))/t^2 K^2``, ``K = [w]x``, ``t = |w|``."""
    th = float(np.linalg.norm(w))
    K = skew(w)
    if th < 1e-9:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + math.sin(th) / th * K + (1.0 - math.cos(th)) / th**2 * (K @ K)


class Ekf(WithoutSmoother):
    """An :class:`~navfuse.fusion.estimator.Estimator` (IMU and GNSS only; no optional capability; every fix is
    taken, or gated by ``gate_nis`` and then reset to)."""

    def __init__(self, config: Optional[NavigatorConfig] = None, frame: Optional[LocalFrame] = None,
                 gate_nis: Optional[float] = None, reset_after_s: float = 10.0):
        """``gate_nis``: reject a fix whose horizontal NIS exceeds it; after ``reset_after_s`` of rejections
        reset the position to the GNSS, as ArduPilot's EKF3 does after a GPS glitch.
        """
        from filterpy.kalman import KalmanFilter

        self.gate_nis = gate_nis
        self.reset_after_s = reset_after_s
        self._t_rejecting: Optional[float] = None
        self.cfg = config or NavigatorConfig()
        self.frame = frame
        self.events: list[dict] = []
        self.counters = {"imu_bad": 0, "gnss_unused": 0, "updates": 0}
        self.update_ms: deque = deque(maxlen=100_000)
        self.smoothed: list = []  # a filter has no smoothed output
        self.kf = KalmanFilter(dim_x=15, dim_z=3)
        self.mode = "waiting"
        self._aligner = self._new_aligner()
        self._last_imu: Optional[tuple] = None
        self._last_filled = False  # the latest sample was made up by the source (ImuSample.filled)
        self._fill_imu = fill_noise(self.cfg)
        self.p = self.v = None
        self.R = np.eye(3)
        self.ba = np.zeros(3)
        self.bg = np.zeros(3)
        self._t = None

    def _new_aligner(self) -> AlignmentWindow:
        c = self.cfg
        return AlignmentWindow(c.align.window_s, c.align.max_window_s, math.radians(c.align.max_yaw_sigma_deg),
                               c.align.min_speed_mps, course_fallback=c.align.course_fallback,
                               accel_bias_prior_mps2=c.imu.accel_bias_prior_mps2)

    def _event(self, t, kind, detail=""):
        self.events.append({"t": round(float(t), 6), "kind": kind, "detail": detail})

    # ------------------------------------------------------------------
    def step(self, m) -> list[NavSolution]:
        if isinstance(m, ImuSample):
            return self._on_imu(m)
        if isinstance(m, GnssFix):
            self._on_gnss(m)
        return []

    def _on_imu(self, m: ImuSample) -> list[NavSolution]:
        a, w = m.accel_mps2, m.gyro_radps
        checks = self.cfg.imu_checks
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(w)) and math.isfinite(m.t)) or \
                float(a @ a) > checks.max_accel_mps2**2 or float(w @ w) > checks.max_gyro_radps**2:
            self.counters["imu_bad"] += 1  # past any sensor's range: one such sample would throw the state
            return []
        if self._last_imu is not None and m.t <= self._last_imu[0]:
            return []
        if self._last_imu is not None and m.t - self._last_imu[0] > self.cfg.imu_checks.gap_s:
            self._event(m.t, "imu_gap", f"no IMU for {m.t - self._last_imu[0]:.2f} s; re-initialising")
            self.mode, self._aligner = "waiting", self._new_aligner()
        self._last_imu = (m.t, a, w)
        self._last_filled = m.filled
        if self.mode != "running":
            self._aligner.add_imu(m.t, a, w, m.filled)
            return []
        self._propagate(m.t, a, w)
        return [self._solution(m.t)]

    def _propagate(self, t: float, f: np.ndarray, w: np.ndarray) -> None:
        dt = t - self._t
        if dt <= 0:
            return
        c = self._fill_imu if self._last_filled else self.cfg.imu
        fb = f - self.ba
        wb = w - self.bg
        a_n = self.R @ fb + GRAVITY_ENU
        F = np.zeros((15, 15))
        F[0:3, 3:6] = np.eye(3)
        F[3:6, 6:9] = -self.R @ skew(fb)
        F[3:6, 9:12] = -self.R
        F[6:9, 6:9] = -skew(wb)
        F[6:9, 12:15] = -np.eye(3)
        q = np.r_[np.zeros(3), np.full(3, c.accel_noise_mps2_rthz**2), np.full(3, c.gyro_noise_radps_rthz**2),
                  np.full(3, c.accel_bias_rw_mps3_rthz**2), np.full(3, c.gyro_bias_rw_radps2_rthz**2)] * dt
        q[0:3] = (c.integration_sigma**2) * dt
        self.kf.F = np.eye(15) + F * dt
        self.kf.Q = np.diag(q)
        self.kf.predict()
        self.p = self.p + self.v * dt + 0.5 * a_n * dt * dt
        self.v = self.v + a_n * dt
        self.R = self.R @ exp_so3(wb * dt)
        self._t = t

    def _on_gnss(self, g: GnssFix) -> None:
        c = self.cfg
        if g.fix_type < c.gnss.min_fix_type or not all(x is not None and math.isfinite(x)
                                                       for x in (g.lat_deg, g.lon_deg, g.alt_m)):
            self.counters["gnss_unused"] += 1
            return
        if self.frame is None:
            self.frame = LocalFrame(g.lat_deg, g.lon_deg, g.alt_m)
        p = self.frame.lla_to_enu(g.lat_deg, g.lon_deg, g.alt_m)
        sh, sv = gnss_sigmas(g, c)
        if self.mode != "running":
            self.mode = "aligning"
            init = self._aligner.add_fix(g.t, p, sh)
            if init is not None:
                self._start(init)
            return
        if self._last_imu is not None and g.t > self._t:
            self._propagate(g.t, self._last_imu[1], self._last_imu[2])
        t0 = time.perf_counter()
        if self.gate_nis is not None and not self._gate(g.t, p, sh, sv):
            return
        H = np.zeros((3, 15))
        H[:, 0:3] = np.eye(3)
        # filterpy does not reshape z when H is given: it must be a column.
        self.kf.update((p - self.p).reshape(3, 1), R=np.diag([sh**2, sh**2, sv**2]), H=H)
        if c.gnss.use_velocity and g.vel_ned_mps is not None and np.all(np.isfinite(g.vel_ned_mps)):
            s = max(g.vel_acc_mps or c.gnss.vel_sigma_default_mps, c.gnss.vel_sigma_floor_mps)
            v_enu = np.array([g.vel_ned_mps[1], g.vel_ned_mps[0], -g.vel_ned_mps[2]])
            Hv = np.zeros((3, 15))
            Hv[:, 3:6] = np.eye(3)
            self.kf.update((v_enu - self.v).reshape(3, 1), R=np.eye(3) * s**2, H=Hv)
        self._inject()
        self.update_ms.append((time.perf_counter() - t0) * 1e3)
        self.counters["updates"] += 1

    def _gate(self, t: float, p: np.ndarray, sh: float, sv: float) -> bool:
        """Chi-square gate on the horizontal innovation; True to fuse. A long rejection resets to the GNSS."""
        nu = (p - self.p)[:2]
        S = self.kf.P[0:2, 0:2] + np.eye(2) * sh**2
        if nis(nu, S) <= self.gate_nis:
            self._t_rejecting = None
            return True
        self.counters["gnss_rejected"] = self.counters.get("gnss_rejected", 0) + 1
        if self._t_rejecting is None:
            self._t_rejecting = t
        elif t - self._t_rejecting >= self.reset_after_s:
            self.p = p.copy()
            P = self.kf.P
            P[0:3, :] = 0.0
            P[:, 0:3] = 0.0
            P[0:3, 0:3] = np.diag([sh**2, sh**2, sv**2])
            self._t_rejecting = None
            self._event(t, "gnss_reset", f"GNSS rejected for {self.reset_after_s:.0f} s: position reset to it")
        return False

    def _inject(self) -> None:
        dx = self.kf.x.reshape(-1)
        self.p = self.p + dx[0:3]
        self.v = self.v + dx[3:6]
        self.R = self.R @ exp_so3(dx[6:9])
        self.ba = self.ba + dx[9:12]
        self.bg = self.bg + dx[12:15]
        self.kf.x = np.zeros((15, 1))

    def _start(self, init) -> None:
        c = self.cfg
        self.p, self.v, self.R = init.p_enu.copy(), init.v_enu.copy(), init.R_enu_body.copy()
        self.ba = np.asarray(init.alignment.accel_bias_mps2, dtype=float).copy()
        self.bg = np.asarray(init.gyro_bias_radps, dtype=float).copy()
        self._t = init.t
        pos = max(init.alignment.residual_rms_m, c.align.init_pos_sigma_floor_m)
        sg = c.imu.gyro_bias_prior_radps
        if init.gyro_bias_sigma_radps is not None:
            sg = min(sg, init.gyro_bias_sigma_radps)
        sig = np.r_[np.full(3, pos), np.full(3, c.align.init_vel_sigma_mps), 0.02, 0.02, max(init.alignment.yaw_sigma_rad, 0.01),
                    np.full(3, c.imu.accel_bias_prior_mps2), np.full(3, sg)]
        self.kf.x = np.zeros((15, 1))
        self.kf.P = np.diag(sig**2)
        self.mode = "running"
        self._event(init.t, "initialised", f"alignment {init.alignment.method}")
        for t, a, w in init.imu_after:
            self._propagate(t, a, w)

    def predict(self, t: float) -> Optional[NavSolution]:
        if self.mode != "running" or self._last_imu is None or t < self._t:
            return None
        self._propagate(t, self._last_imu[1], self._last_imu[2])
        return self._solution(t)

    def _solution(self, t: float) -> NavSolution:
        P = self.kf.P
        idx = np.r_[6:9, 0:3, 3:6]  # to [attitude, position, velocity]
        return NavSolution(t, self.p.copy(), self.v.copy(), self.R.copy(), GnssState.TRUSTED, (),
                           _lla=self.frame.enu_to_lla(self.p), _covariance=P[np.ix_(idx, idx)])
