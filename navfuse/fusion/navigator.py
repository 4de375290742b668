"""The Navigator: a GTSAM fixed-lag smoother over IMU, GNSS, barometer and pose fixes.

State and graph
---------------
Keyframes ``k`` carry ``X(k)`` (gtsam ``Pose3`` T_enu_body), ``V(k)`` (velocity,
ENU, m/s) and ``B(k)`` (accelerometer and gyro biases), plus ``Z(k)`` (the
barometer's offset, m) once the log has a barometer. Consecutive keyframes are
tied by a ``CombinedImuFactor`` (IMU preintegrated between them; bias random
walk scaled by the real interval, see :mod:`navfuse.fusion.imu`). A keyframe is
made at every GNSS fix (at most ``keyframe_max_hz``), at every pose fix, and at
least every ``1 / keyframe_min_hz`` seconds. A new keyframe's initial value is
the IMU prediction from the previous one, never the measurement, so a robust
kernel later sees the real residual.

Measurements
------------
* GNSS position: ``GPSFactorArm`` (lever arm in the body frame) or ``GPSFactor``,
  sigmas = the receiver's h/v accuracy with floors; GNSS velocity, when the
  receiver gives it, as a prior on ``V(k)`` (a missing vertical component gets
  a huge sigma).
* Barometer: ``BarometricFactor`` on ``X(k).z`` and ``Z(k)``, the offset random-walking.
* Pose fix (:class:`navfuse.types.PoseFix`): a Huber-robust ``PriorFactorPose3``.
* Ground vehicles only (``nonholonomic_sigma_mps``): no sideways or vertical
  body-frame velocity, a ``CustomFactor`` at each keyframe.

Smoother and output
-------------------
``IncrementalFixedLagSmoother`` (iSAM2 underneath) with lag ``lag_s``: keys older
than the lag are marginalised, so memory is bounded. The online output at IMU
rate is ``predict(t)``: the newest keyframe's estimate propagated by the running
preintegration; its covariance is the keyframe's marginal ``P`` (pose and
velocity marginals, cross terms dropped) propagated by the linearised
preintegration, ``P_t = F P F^T + T Q T^T`` with::

    F = [[dR^T,          0,  0   ],      state order: [attitude (body), p_enu, v_enu]
         [-R [dP]x,      I,  I dt],
         [-R [dV]x,      0,  I   ]]

where ``dR, dP, dV`` are the preintegrated deltas, ``Q`` their covariance from
GTSAM and ``T = diag(I, R, R)``.

Initialisation
--------------
:mod:`navfuse.fusion.align` over the first ``align_window_s`` of GNSS and IMU:
the full attitude without a magnetometer or stillness (roll and pitch from
gravity, yaw from horizontal accelerations; the accelerometer bias too over
long windows). A still period before it gives the gyro bias (static
alignment). If the yaw is not observable yet (straight, steady motion) it
waits; past ``align_max_window_s`` a profile may allow the course over ground
as heading (cars, fixed wings; never by default, since a multirotor flies
sideways).

Maintenance
-----------
iSAM2 keeps a null slot for every factor it marginalises: when the container is
mostly empty the smoother is rebuilt from its live factors (same information),
so update latency does not creep over hours.

Never dies
----------
Non-finite or absurd IMU samples are dropped and counted; a sample that goes
back in time is dropped; a gap longer than ``imu_gap_s`` re-initialises (the
old state cannot be propagated through a gap); an exception from the smoother
(an indeterminant system) resets it at the last good estimate with weak priors.
Each of these leaves an event in :attr:`Navigator.events`.
"""
from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass
from typing import Optional

import numpy as np

from navfuse.fusion.align import AlignmentWindow, InitialState
from navfuse.fusion.config import NavigatorConfig, fill_noise, gnss_sigmas
from navfuse.fusion.imu import preint_params
from navfuse.geo import LocalFrame, skew
from navfuse.gnss.integrity import IntegrityMonitor
from navfuse.stats import chi2_threshold
from navfuse.stats import nis as nis_of
from navfuse.types import BaroSample, GnssFix, GnssState, ImuSample, NavSolution, PoseFix


def X(k):
    import gtsam

    return gtsam.symbol("x", k)


def V(k):
    import gtsam

    return gtsam.symbol("v", k)


VELOCITY_ALPHA = 1e-4  # the receiver velocity's gate: chi-square(dof) at this false-alarm probability
VELOCITY_RUN = 3  # this many disagreeing velocities in a row: the prediction is off, not the receiver
VELOCITY_SOFT_BAND = 4.0  # ... if they are within this many times the gate
BLEND_MIN_M = 0.5  # a re-admission moving the estimate less than this is not glided
READMIT_ITERATIONS = 3  # more Gauss-Newton steps for the first fix after a gap (it is far from the prediction)


def B(k):
    import gtsam

    return gtsam.symbol("b", k)


def Z(k):
    import gtsam

    return gtsam.symbol("z", k)


def pressure_kpa_for_height(h_m: float) -> float:
    """Inverse of GTSAM BarometricFactor's height model, so the factor sees ``h_m`` exactly.

    ``h = (288.08 (n / 101.29)^(1/5.256) - 273.1 - 15.04) / -0.00649`` (n in kPa).
    """
    return 101.29 * ((h_m * -0.00649 + 273.1 + 15.04) / 288.08) ** 5.256


def propagate_covariance(R_kf: np.ndarray, P_kf: np.ndarray, snapshot: tuple) -> np.ndarray:
    """``F P F^T + T Q T^T`` of the module docstring, from a keyframe's attitude and 9x9 P.

    ``snapshot = (dR, dP, dV, dt, Q)``: the preintegrated deltas since the
    keyframe and their 9x9 covariance (GTSAM order: rotation, position, velocity).
    """
    dR, dP, dV, dt, Q = snapshot
    F = np.eye(9)
    F[0:3, 0:3] = dR.T
    F[3:6, 0:3] = -R_kf @ skew(dP)
    F[6:9, 0:3] = -R_kf @ skew(dV)
    F[3:6, 6:9] = np.eye(3) * dt
    T = np.eye(9)
    T[3:6, 3:6] = R_kf
    T[6:9, 6:9] = R_kf
    return F @ P_kf @ F.T + T @ Q @ T.T


def nonholonomic_factor(pose_key: int, vel_key: int, sigma_mps: float):
    """``e = S R^T v``, ``S`` picking body y and z: no sideways or vertical motion in the body frame.

    Jacobians (right perturbation ``R Exp(d)``): ``de/dd = S [R^T v]x``, none for the
    translation, ``de/dv = S R^T``.
    """
    import gtsam

    def error(this, values, H):
        pose = values.atPose3(this.keys()[0])
        v = values.atVector(this.keys()[1])
        R = pose.rotation().matrix()
        vb = R.T @ v
        if H is not None:
            Hp = np.zeros((2, 6))
            Hp[:, 0:3] = skew(vb)[1:3]
            H[0] = Hp
            H[1] = R.T[1:3]
        return vb[1:3]

    return gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(2, sigma_mps), [pose_key, vel_key], error)


@dataclass
class _Keyframe:
    k: int
    t: float
    state: object  # gtsam.NavState
    bias: object  # gtsam.imuBias.ConstantBias
    P: np.ndarray  # 9x9 over [attitude body, p_enu, v_enu]
    has_baro: bool = False


class Navigator:
    """Feed time-ordered measurements to :meth:`step`; read NavSolutions and :attr:`events`.

    An :class:`~navfuse.fusion.estimator.Estimator` with every optional capability.
    """

    capabilities = frozenset({"late_fixes", "soften", "observe_fix", "pose_fixes"})

    def __init__(self, config: Optional[NavigatorConfig] = None, frame: Optional[LocalFrame] = None):
        import gtsam

        self.gtsam = gtsam
        self.cfg = config or NavigatorConfig()
        self.frame = frame
        self.events: list[dict] = []
        self.counters = {"imu_bad": 0, "imu_backwards": 0, "gnss_unused": 0, "smoother_resets": 0,
                         "reinitialisations": 0, "keyframes": 0, "imu_filled": 0, "pose_fix_late_dropped": 0,
                         "pose_fix_late_moved": 0}
        self._epoch = 0  # which smoother: a restart or a re-initialisation takes a new one (anchor handles)
        # Keyframes that left the smoothing window: (t, p_enu, v_enu, R_enu_body, P). A
        # long run drains them (drain_smoothed) so memory stays bounded.
        self.smoothed: list[tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self.update_ms: deque = deque(maxlen=100_000)  # the latest keyframe-update latencies
        self._params = preint_params(self.cfg.imu)
        self._params_have_earth = False
        self._rate_params: dict = {}  # preintegration parameters per turn-rate level (gyro_rate_noise_rthz)
        self._fill_params = None  # and for made-up samples (imu_fill_*)
        self._monitor = None
        if self.cfg.integrity:
            self._monitor = IntegrityMonitor(self.cfg.monitor)
        # (t, state, NIS, reason) of the fixes the monitor kept out, the latest 10 000 (counters: all of them)
        self.rejected_fixes: deque = deque(maxlen=10_000)
        self.innovations: list = []  # (t, source, NIS, dof, used) per absolute measurement; drained by the caller
        self._amax2 = self.cfg.imu_max_accel_mps2**2
        self._wmax2 = self.cfg.imu_max_gyro_radps**2
        self._lever = np.asarray(self.cfg.gnss_lever_arm_m, dtype=float)
        self._reset_runtime()
        self._k_next = 0

    # ------------------------------------------------------------------ state
    def _reset_runtime(self) -> None:
        self._epoch += 1
        self.mode = "waiting"  # waiting -> aligning -> running
        self._last_imu: Optional[tuple[float, np.ndarray, np.ndarray]] = None
        c = self.cfg
        self._aligner = AlignmentWindow(c.align_window_s, c.align_max_window_s,
                                        math.radians(c.align_max_yaw_sigma_deg), c.align_min_speed_mps,
                                        course_fallback=c.align_course_fallback,
                                        accel_bias_prior_mps2=c.imu.accel_bias_prior_mps2)
        self._kf: Optional[_Keyframe] = None
        self._t_last_gnss_kf = -math.inf
        self._pim = None
        self._smoother = None
        self._window: deque = deque()
        self._estimate_cache: dict = {}
        self._baro: Optional[BaroSample] = None
        self._imu_count = 0
        self._bad_burst = False
        self._rate_max = 0.0  # the largest body rate (rad/s) since the newest keyframe
        self._queued = None  # (graph, values, stamps) waiting for the next smoother update (an anchored keyframe)
        self._t_updated = -math.inf  # the newest smoother update's time
        self._filling = False  # integrating samples the source made up (ImuSample.filled)
        self._gyro_bias = np.zeros(3)
        self._t_tracked = -math.inf  # when the monitor's track was last recorded
        self._vel_bad_run = 0  # receiver velocities in a row that disagreed with the prediction
        self._t_gnss_fused = -math.inf  # the newest fused GNSS fix
        self._blend: Optional[tuple] = None  # (t0, dp_enu, t_end): the output's offset at t0, gliding to 0 at t_end
        self._after_gap = False  # the newest fused fix came after readmit_gap_s without one
        self._raw_prev: Optional[tuple] = None  # (t, p_enu, v_enu) of the latest output, before any glide

    def _event(self, t: float, kind: str, detail: str = "", **extra) -> None:
        ev = {"t": round(float(t), 6), "kind": kind, "detail": detail}
        ev.update(extra)
        self.events.append(ev)

    # ------------------------------------------------------------------ entry
    def step(self, m) -> list[NavSolution]:
        """Consume one measurement; return the NavSolutions it produced (IMU samples produce them)."""
        if isinstance(m, ImuSample):
            return self._on_imu(m)
        if isinstance(m, GnssFix):
            self._on_gnss(m)
        elif isinstance(m, BaroSample):
            if m.alt_m is not None and math.isfinite(m.alt_m):
                self._baro = m
        elif isinstance(m, PoseFix):
            self._on_pose_fix(m)
        return []

    def drain_smoothed(self) -> list:
        """Take the smoothed keyframes produced so far (they are not kept)."""
        out, self.smoothed = self.smoothed, []
        return out

    def drain_innovations(self) -> list:
        """Take the normalised innovations recorded so far (they are not kept)."""
        out, self.innovations = self.innovations, []
        return out

    def _nis(self, t: float, p_meas: np.ndarray, R_meas: np.ndarray, dims: slice) -> float:
        """``nu^T (P_pred + R)^-1 nu`` of a position measurement against the prediction at ``t``."""
        sol = self.predict(t)
        return math.nan if sol is None else _nis_against(sol, p_meas, R_meas, dims)

    def finish(self) -> None:
        """End of data: what waited is fused; the keyframes still in the window become smoothed output."""
        if self._queued is not None and self.mode == "running":
            self._update(self.gtsam.NonlinearFactorGraph(), self.gtsam.Values(), {}, self._t_integrated)
        for k, t in list(self._window):
            self._emit_smoothed(k, t)
        self._window.clear()

    # ------------------------------------------------------------------ IMU
    def _imu_ok(self, m: ImuSample) -> bool:
        a, w = m.accel_mps2, m.gyro_radps
        # NaN and inf fail these comparisons too.
        ok = (a.shape == (3,) and w.shape == (3,) and float(a @ a) < self._amax2 and float(w @ w) < self._wmax2
              and math.isfinite(m.t))
        if not ok:
            self.counters["imu_bad"] += 1
            if not self._bad_burst:
                self._event(m.t if math.isfinite(m.t) else -1.0, "imu_rejected",
                            "non-finite or out-of-range IMU sample(s) dropped")
                self._bad_burst = True
        else:
            self._bad_burst = False
        return ok

    def _on_imu(self, m: ImuSample) -> list[NavSolution]:
        if not self._imu_ok(m):
            return []
        if self._last_imu is not None:
            dt = m.t - self._last_imu[0]
            if dt <= 0:
                self.counters["imu_backwards"] += 1
                return []
            if dt > self.cfg.imu_gap_s:
                self._on_gap(m.t, dt)
        if self.mode != "running":  # the aligner keeps only the latest sample until a first fix
            self._aligner.add_imu(m.t, m.accel_mps2, m.gyro_radps, m.filled)
            self._last_imu = (m.t, m.accel_mps2, m.gyro_radps)
            return []
        if m.filled != self._filling:
            self._switch_fill(m.filled)
        self._integrate_to(m.t, m.accel_mps2, m.gyro_radps)
        self._last_imu = (m.t, m.accel_mps2, m.gyro_radps)
        if self.cfg.imu.gyro_rate_noise_rthz > 0.0:
            w = m.gyro_radps - self._gyro_bias
            self._rate_max = max(self._rate_max, math.sqrt(float(w @ w)))
        if self._monitor is not None:
            if m.t >= self._t_tracked + self._monitor.cfg.track_dt_s:  # the recent track, for the lag test
                self._t_tracked = m.t
                self._monitor.record(m.t, np.asarray(self._pim.predict(self._kf.state, self._kf.bias).position()))
        if self._monitor is not None and not self._monitor.lost_reported:
            self._monitor.tick(m.t)
            if self._monitor.events:
                self._absorb_monitor_events(m.t)
        # At least keyframe_min_hz smoother updates (an anchored keyframe waits for one: it does not count).
        if m.t - self._t_updated >= 1.0 / self.cfg.keyframe_min_hz and m.t > self._kf.t + 1e-9:
            self._add_keyframe(m.t, [])
        self._imu_count += 1
        if self._imu_count % self.cfg.output_every:
            return []
        return [self._publish(self._solution(m.t))]

    def _integrate_to(self, t: float, acc: np.ndarray, gyr: np.ndarray) -> None:
        """Preintegrate from the last integrated time to ``t`` holding the measurement given."""
        t0 = self._t_integrated
        if t > t0:
            self._pim.integrateMeasurement(acc, gyr, t - t0)
            self._t_integrated = t

    def _switch_fill(self, filled: bool) -> None:
        """Made-up samples start or stop: a keyframe at the switch, the interval after it with its own noise.

        A preintegration has one noise model, so an interval is either sensed
        or filled; the keyframe at the switch closes the one before.
        """
        if filled:
            self.counters["imu_filled"] += 1
        self._filling = filled
        if self._t_integrated > self._kf.t + 1e-6:
            self._add_keyframe(self._t_integrated, [])
        else:
            self._reset_pim(self._kf.bias)

    def _on_gap(self, t: float, dt: float) -> None:
        self._event(t, "imu_gap", f"no IMU for {dt:.2f} s; re-initialising")
        self.counters["reinitialisations"] += 1
        self.finish()
        frame = self.frame
        self._reset_runtime()
        self.frame = frame

    # ------------------------------------------------------------------ GNSS
    def _gnss_usable(self, g: GnssFix) -> bool:
        ok = (g.fix_type >= self.cfg.gnss_min_fix_type and math.isfinite(g.lat_deg) and math.isfinite(g.lon_deg)
              and math.isfinite(g.alt_m) and not (g.lat_deg == 0.0 and g.lon_deg == 0.0))
        if not ok:
            self.counters["gnss_unused"] += 1
        return ok

    def _on_gnss(self, g: GnssFix) -> None:
        if not self._gnss_usable(g):
            return
        if self.frame is None:
            self.frame = LocalFrame(g.lat_deg, g.lon_deg, g.alt_m)
            self._event(g.t, "origin", f"local ENU origin at {g.lat_deg:.7f}, {g.lon_deg:.7f}, {g.alt_m:.2f} m")
        if self.cfg.earth_rotation and not self._params_have_earth:
            self._params = preint_params(self.cfg.imu, lat_deg=self.frame.lat0_deg)
            self._params_have_earth = True
            self._rate_params = {}
            self._fill_params = None
        if self.mode != "running":
            self.mode = "aligning"
            init = self._aligner.add_fix(g.t, self.frame.lla_to_enu(g.lat_deg, g.lon_deg, g.alt_m),
                                         gnss_sigmas(g, self.cfg)[0])
            if init is not None:
                self._start_from(init, g)
            return
        if g.t < self._t_last_gnss_kf + 1.0 / self.cfg.keyframe_max_hz - 1e-9 or g.t < self._kf.t - 1e-9:
            self.counters["gnss_unused"] += 1  # faster than keyframe_max_hz (decimated), or late
            return
        if g.t > self._last_imu[0] + 0.5:
            self.counters["gnss_unused"] += 1  # ahead of the IMU: the IMU stream stalled
            return
        scale = 1.0
        p_g = self.frame.lla_to_enu(g.lat_deg, g.lon_deg, g.alt_m)
        sh = gnss_sigmas(g, self.cfg)[0]
        if self._monitor is None:
            self.innovations.append((g.t, "gnss", self._nis(g.t, p_g, np.eye(2) * sh ** 2, slice(0, 2)), 2, True))
        if self._monitor is not None:
            v_g = None if g.vel_ned_mps is None else np.asarray(g.vel_ned_mps, float)[[1, 0, 2]] * [1, 1, -1]
            self._monitor.observe_gnss(g.t, p_g, v_g, gnss_sigmas(g, self.cfg)[0])
            decision = self._judge(g)
            self.innovations.append((g.t, "gnss", decision.nis, 2, bool(decision.use)))
            self._absorb_monitor_events(g.t)
            if not decision.use:
                self.counters["gnss_rejected"] = self.counters.get("gnss_rejected", 0) + 1
                self.rejected_fixes.append((g.t, decision.state, decision.nis, decision.reason))
                self._vel_bad_run = 0  # "in a row" counts admitted fixes
                return
            scale = decision.sigma_scale
        vel_scale = self._velocity_weight(g, scale) if self._monitor is not None else 1.0
        # The first fix after a gap: the smoother iterates on it, the output glides over the step it makes.
        self._after_gap = g.t - self._t_gnss_fused >= self.cfg.readmit_gap_s
        self._measurement_at(g.t, lambda k: self._gnss_factors(g, k, scale, vel_scale))
        self._t_last_gnss_kf = self._t_gnss_fused = g.t

    def _velocity_weight(self, g: GnssFix, scale: float) -> Optional[float]:
        """Gate the receiver's velocity on the IMU prediction (chi-square NIS under its 1e-4 quantile, 2 or 3 dof):
        None leaves it out, a number scales its sigma.

        A spoofer's velocity jumps where the inertial one cannot (the onset of a
        carry-off: 2 m/s in one fix); fused as a tight factor against the camera's
        positions, that conflict is cheapest to explain by turning the attitude,
        tens of degrees in a second. The velocity is left out, not the position.
        A jump is one fix, though: when the velocity disagrees ``VELOCITY_RUN`` times
        in a row, within ``VELOCITY_SOFT_BAND`` times the gate, while the positions
        are admitted and the monitor has nothing else against the GNSS
        (:attr:`IntegrityMonitor.quiet`), it is the prediction that is off (the real
        PX4 log: a yaw error in a turn, eight fixes at NIS 25-63, 3 times the gate,
        and 0.66 -> 0.96 m against the autopilot with them all left out), so it is
        fused with its sigma scaled to bring its NIS to the gate (a Huber weight).
        A spoofer's velocity step is far outside that band (the demo's 2 m/s
        carry-off: NIS 330-400, ten fixes in a row, all left out).
        """
        v_g = self._gnss_velocity_enu(g)
        sol = self.predict(g.t)
        if v_g is None or sol is None:
            return 1.0
        s = self._gnss_velocity_sigma(g, scale)
        n = 3 if np.isfinite(v_g[2]) else 2  # GPS_RAW_INT has no vertical velocity
        d = (v_g - sol.v_enu)[:n]
        S = (np.asarray(sol.covariance)[6:9, 6:9] + np.diag([s * s, s * s, (1.5 * s) ** 2]))[:n, :n]
        nis = nis_of(d, S)
        if not math.isfinite(nis):
            return 1.0
        gate = chi2_threshold(n, VELOCITY_ALPHA)
        ok = nis <= gate
        self._vel_bad_run = 0 if ok else self._vel_bad_run + 1
        run = (self._vel_bad_run >= VELOCITY_RUN and nis <= VELOCITY_SOFT_BAND * gate
               and self._monitor.quiet)  # no other evidence against the GNSS
        weight = 1.0 if ok else math.sqrt(nis / gate) if run else None
        self.innovations.append((g.t, "gnss_velocity", nis, n, weight is not None))
        if weight is None:
            self.counters["gnss_velocity_rejected"] = self.counters.get("gnss_velocity_rejected", 0) + 1
        elif not ok:
            self.counters["gnss_velocity_downweighted"] = self.counters.get("gnss_velocity_downweighted", 0) + 1
        return weight

    def _gnss_velocity_sigma(self, g: GnssFix, scale: float = 1.0) -> float:
        """Horizontal 1-sigma of the receiver's velocity: its own figure, else the default, floored, times ``scale``."""
        s = g.vel_acc_mps if g.vel_acc_mps and math.isfinite(g.vel_acc_mps) else self.cfg.gnss_vel_sigma_default_mps
        return max(s, self.cfg.gnss_vel_sigma_floor_mps) * scale

    def _gnss_velocity_enu(self, g: GnssFix) -> Optional[np.ndarray]:
        """The receiver's velocity in ENU (vertical NaN when it gives none); None when not used or not given."""
        if not self.cfg.use_gnss_velocity or g.vel_ned_mps is None:
            return None
        v_ned = np.asarray(g.vel_ned_mps, dtype=float)
        if not np.all(np.isfinite(v_ned[:2])):
            return None
        return np.array([v_ned[1], v_ned[0], -v_ned[2]])

    def _judge(self, g: GnssFix):
        """The integrity monitor's verdict on a fix, from the IMU prediction at its time."""
        sol = self.predict(g.t)
        p = self.frame.lla_to_enu(g.lat_deg, g.lon_deg, g.alt_m)
        return self._monitor.check(g.t, (p - sol.p_enu)[:2], sol.covariance[3:5, 3:5], gnss_sigmas(g, self.cfg)[0],
                                   spoof_flag=g.spoofing_state == 3 or g.jamming_state == 3, p_pred_en=sol.p_enu[:2],
                                   quality=(g.h_acc_m, g.n_sats))

    def _measurement_at(self, t: float, make_factors) -> None:
        """Factors ``make_factors(k)`` on a keyframe at ``t``: the newest if it is at ``t``, else a new one."""
        if t <= self._kf.t + 1e-9:
            self._add_to_current(t, make_factors(self._kf.k))
        else:
            self._integrate_to(t, self._last_imu[1], self._last_imu[2])
            self._add_keyframe(t, make_factors(self._k_next))

    def _gnss_factors(self, g: GnssFix, k: int, scale: float = 1.0, velocity_scale: Optional[float] = 1.0) -> list:
        """GNSS position (and velocity) factors on keyframe ``k``, sigmas times ``scale`` (the velocity's also times
        ``velocity_scale``; None: no velocity factor)."""
        gtsam = self.gtsam
        p = self.frame.lla_to_enu(g.lat_deg, g.lon_deg, g.alt_m)
        sh, sv = (s * scale for s in gnss_sigmas(g, self.cfg))
        noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([sh, sh, sv]))
        if np.any(self._lever != 0):
            factors = [gtsam.GPSFactorArm(X(k), p, self._lever, noise)]
        else:
            factors = [gtsam.GPSFactor(X(k), p, noise)]
        v_enu = self._gnss_velocity_enu(g) if velocity_scale is not None else None
        if v_enu is not None:
            s = self._gnss_velocity_sigma(g, scale * velocity_scale)
            su = s * 1.5 if math.isfinite(v_enu[2]) else 1e3
            v_enu = np.array([v_enu[0], v_enu[1], v_enu[2] if math.isfinite(v_enu[2]) else 0.0])
            factors.append(gtsam.PriorFactorVector(V(k), v_enu, gtsam.noiseModel.Diagonal.Sigmas(np.array([s, s, su]))))
        return factors

    # ------------------------------------------------------------------ alignment
    def _start_from(self, init: InitialState, last_fix: GnssFix) -> None:
        self._start(init.t, init.R_enu_body, init.p_enu, init.v_enu, init.alignment, last_fix,
                    init.gyro_bias_radps, init.gyro_bias_sigma_radps)
        # Replay the IMU samples after the window's end so the output catches up.
        for s in init.imu_after:
            self._integrate_to(s[0], s[1], s[2])
            self._last_imu = s

    def _start(self, t, R, p, v, al, last_fix: GnssFix, gyro_bias=None, gyro_bias_sigma=None) -> None:
        gtsam = self.gtsam
        c = self.cfg
        k = self._k_next
        self._smoother = self._new_smoother()
        att_sigma = np.array([0.02, 0.02, max(al.yaw_sigma_rad, 0.01)])
        pos_sigma = max(al.residual_rms_m, c.init_pos_sigma_floor_m)
        pose = gtsam.Pose3(gtsam.Rot3(R), gtsam.Point3(*p))
        bg = np.zeros(3) if gyro_bias is None else np.asarray(gyro_bias, dtype=float)
        bias = gtsam.imuBias.ConstantBias(np.asarray(al.accel_bias_mps2, dtype=float), bg)
        sg = c.imu.gyro_bias_prior_radps if gyro_bias_sigma is None else min(gyro_bias_sigma, c.imu.gyro_bias_prior_radps)
        bias_sigma = np.r_[np.full(3, c.imu.accel_bias_prior_mps2), np.full(3, sg)]
        graph = gtsam.NonlinearFactorGraph()
        graph.add(gtsam.PriorFactorPose3(X(k), pose, gtsam.noiseModel.Diagonal.Sigmas(np.r_[att_sigma, np.full(3, pos_sigma)])))
        graph.add(gtsam.PriorFactorVector(V(k), v, gtsam.noiseModel.Isotropic.Sigma(3, c.init_vel_sigma_mps)))
        graph.add(gtsam.PriorFactorConstantBias(B(k), bias, gtsam.noiseModel.Diagonal.Sigmas(bias_sigma)))
        for f in self._gnss_factors(last_fix, k):
            graph.add(f)
        values = gtsam.Values()
        values.insert(X(k), pose)
        values.insert(V(k), v)
        values.insert(B(k), bias)
        stamps = {X(k): t, V(k): t, B(k): t}
        has_baro = self._baro_start(graph, values, stamps, k, p[2])
        self._pim = gtsam.PreintegratedCombinedMeasurements(self._params, bias)
        self._t_integrated = self._t_updated = t
        P0 = np.diag(np.r_[att_sigma, np.full(3, pos_sigma), np.full(3, c.init_vel_sigma_mps)] ** 2)
        self._kf = _Keyframe(k, t, gtsam.NavState(pose, v), bias, P0, has_baro)
        self._k_next = k + 1
        self.mode = "running"
        self._t_gnss_fused = last_fix.t
        if not self._update(graph, values, stamps, t):
            return
        self._window.append((k, t))
        still = "" if gyro_bias_sigma is None else f"; gyro bias from a still period {np.round(bg, 5).tolist()} rad/s"
        self._event(t, "initialised", f"alignment {al.method}: yaw sigma {math.degrees(al.yaw_sigma_rad):.2f} deg, "
                                      f"residual {al.residual_rms_m:.2f} m{still}")

    def _baro_start(self, graph, values, stamps, k, z_enu) -> bool:
        if self._baro is None:
            return False
        gtsam = self.gtsam
        offset = float(self._baro.alt_m - (self.frame.alt0_m + z_enu)) if self.frame else 0.0
        # The offset absorbs the weather and the MSL/ellipsoid difference; its prior is broad.
        graph.add(gtsam.PriorFactorDouble(Z(k), offset, gtsam.noiseModel.Isotropic.Sigma(1, 50.0)))
        values.insert(Z(k), offset)
        stamps[Z(k)] = stamps[X(k)]
        return True

    def _new_smoother(self):
        gtsam = self.gtsam
        if self.cfg.smoother == "batch":
            lm = gtsam.LevenbergMarquardtParams()
            return gtsam.BatchFixedLagSmoother(self.cfg.lag_s, lm)
        params = gtsam.ISAM2Params()
        # QR: a navigation-grade gyro's bias random walk over a short keyframe
        # interval has an information ~1e12 beside position's ~1e2; Cholesky
        # of that normal matrix fails as "indeterminant" where QR does not.
        params.setFactorization(self.cfg.factorization)
        params.setRelinearizeThreshold(self.cfg.relinearize_threshold)
        params.relinearizeSkip = 1
        return gtsam.IncrementalFixedLagSmoother(self.cfg.lag_s, params)

    # ------------------------------------------------------------------ keyframes
    def _add_keyframe(self, t: float, factors: list, defer: bool = False) -> None:
        """A keyframe at ``t`` (the IMU integrated to it) with ``factors``; ``defer``: its update waits for the next
        one (:meth:`_queue`), the keyframe holding its predicted state and covariance until then."""
        gtsam = self.gtsam
        kf = self._kf
        k = self._k_next
        pred = self._pim.predict(kf.state, kf.bias)
        graph = gtsam.NonlinearFactorGraph()
        graph.add(gtsam.CombinedImuFactor(X(kf.k), V(kf.k), X(k), V(k), B(kf.k), B(k), self._pim))
        for f in factors:
            graph.add(f)
        if self.cfg.nonholonomic_sigma_mps:
            graph.add(nonholonomic_factor(X(k), V(k), self.cfg.nonholonomic_sigma_mps))
        values = gtsam.Values()
        values.insert(X(k), pred.pose())
        values.insert(V(k), pred.velocity())
        values.insert(B(k), kf.bias)
        stamps = {X(k): t, V(k): t, B(k): t}
        has_baro = kf.has_baro
        if has_baro or self._baro is not None:
            if not has_baro:
                has_baro = self._baro_start(graph, values, stamps, k, pred.position()[2])
            else:
                dt = max(t - kf.t, 1e-3)
                graph.add(gtsam.BetweenFactorDouble(Z(kf.k), Z(k), 0.0, gtsam.noiseModel.Isotropic.Sigma(
                    1, self.cfg.baro_offset_rw_m_rts * math.sqrt(dt))))
                values.insert(Z(k), self._estimate_cache.get(Z(kf.k), 0.0))
                stamps[Z(k)] = t
            if self._baro is not None and abs(self._baro.t - t) < 0.5:
                graph.add(gtsam.BarometricFactor(X(k), Z(k), pressure_kpa_for_height(
                    self._baro.alt_m - self.frame.alt0_m), gtsam.noiseModel.Isotropic.Sigma(1, self.cfg.baro_sigma_m)))
        self._k_next = k + 1
        P_pred = self._propagated_cov()
        self._kf = _Keyframe(k, t, pred, kf.bias, P_pred, has_baro)
        if defer:
            self._queue(graph, values, stamps)
            self._window.append((k, t))
            self._estimate_cache[k] = (t, pred.pose(), pred.velocity(), P_pred)
            self._reset_pim(kf.bias)
            self._t_integrated = t
            return
        if self._update(graph, values, stamps, t):
            self._window.append((k, t))
            # Keys older than the lag at the *next* update (at most one keyframe
            # interval away) are marginalised by it: read them out now, smoothed.
            horizon = t + 1.0 / self.cfg.keyframe_min_hz - self.cfg.lag_s
            while self._window and self._window[0][1] < horizon:
                self._emit_smoothed(*self._window.popleft())

    def _add_to_current(self, t: float, factors: list) -> None:
        """Measurement factors on the newest keyframe (a measurement at its exact time)."""
        gtsam = self.gtsam
        graph = gtsam.NonlinearFactorGraph()
        for f in factors:
            graph.add(f)
        self._update(graph, gtsam.Values(), {}, t)

    def _queue(self, graph, values=None, stamps=None) -> None:
        """Factors (and new keys) for the next smoother update: one update instead of two on the output's path."""
        if self._queued is None:
            self._queued = (self.gtsam.NonlinearFactorGraph(), self.gtsam.Values(), {})
        qg, qv, qs = self._queued
        qg.push_back(graph)
        if values is not None:
            qv.insert(values)
        qs.update(stamps or {})

    def _update(self, graph, values, stamps, t) -> bool:
        gtsam = self.gtsam
        if self._queued is not None:  # what waited goes first, in the same update
            qg, qv, qs = self._queued
            self._queued = None
            qg.push_back(graph)
            qv.insert(values)
            graph, values, stamps = qg, qv, {**qs, **stamps}
        k = self._kf.k
        t0 = time.perf_counter()
        try:
            self._smoother.update(graph, values, stamps)
            # iSAM2 takes one Gauss-Newton step per update; a fix after a long
            # dead-reckoning stretch is far from the prediction, so iterate.
            for _ in range(self.cfg.extra_iterations + (READMIT_ITERATIONS if self._after_gap else 0)):
                self._smoother.update()
            pose = self._smoother.calculateEstimatePose3(X(k))
            vel = self._smoother.calculateEstimateVector(V(k))
            bias = self._smoother.calculateEstimateConstantBias(B(k))
            Pp, Pv = self._marginals(k)
            if self._kf.has_baro:
                self._estimate_cache[Z(k)] = self._smoother.calculateEstimateDouble(Z(k))
        except RuntimeError as e:
            self._recover(t, f"{type(e).__name__}: {str(e).strip().splitlines()[0][:200] if str(e).strip() else 'no message'}")
            return False
        finally:
            self.update_ms.append((time.perf_counter() - t0) * 1e3)
        if not (np.all(np.isfinite(pose.translation())) and np.all(np.isfinite(vel))):
            self._recover(t, "non-finite estimate")
            return False
        self.counters["keyframes"] += 1
        self._maybe_rebase()
        R = pose.rotation().matrix()
        P = np.zeros((9, 9))
        P[0:3, 0:3] = Pp[0:3, 0:3]
        P[3:6, 3:6] = R @ Pp[3:6, 3:6] @ R.T
        P[0:3, 3:6] = Pp[0:3, 3:6] @ R.T
        P[3:6, 0:3] = P[0:3, 3:6].T
        P[6:9, 6:9] = Pv
        self._kf = _Keyframe(k, t, gtsam.NavState(pose, vel), bias, P, self._kf.has_baro)
        self._estimate_cache[k] = (t, pose, vel, P)
        self._reset_pim(bias)
        self._t_integrated = self._t_updated = t
        return True

    def _reset_pim(self, bias) -> None:
        """A fresh preintegration from the newest keyframe, its gyro noise for the rate now.

        With ``gyro_rate_noise_rthz`` the interval's gyro density is that of
        the largest rate over the interval just closed and now (a turn goes on
        for seconds); parameters are cached per 0.02 rad/s.
        """
        rate_noise = self.cfg.imu.gyro_rate_noise_rthz
        self._gyro_bias = np.asarray(bias.gyroscope(), dtype=float)
        if self._filling:
            if self._fill_params is None:
                lat = self.frame.lat0_deg if self._params_have_earth else None
                self._fill_params = preint_params(fill_noise(self.cfg), lat_deg=lat)
            self._rate_max = 0.0
            self._pim = self.gtsam.PreintegratedCombinedMeasurements(self._fill_params, bias)
            return
        if rate_noise <= 0.0:
            self._pim.resetIntegrationAndSetBias(bias)
            return
        w_now = np.asarray(self._last_imu[2], float) - self._gyro_bias if self._last_imu is not None else np.zeros(3)
        level = math.ceil(max(self._rate_max, float(np.linalg.norm(w_now))) / 0.02)
        self._rate_max = 0.0
        if level not in self._rate_params:
            lat = self.frame.lat0_deg if self._params_have_earth else None
            self._rate_params[level] = preint_params(self.cfg.imu.at_rate(level * 0.02), lat_deg=lat)
        self._pim = self.gtsam.PreintegratedCombinedMeasurements(self._rate_params[level], bias)

    def _maybe_rebase(self) -> None:
        """Rebuild the smoother from its live factors when its factor container is mostly (75 %) empty slots.

        iSAM2 leaves a null slot for every factor it marginalises out; the
        container grows without bound and every update slows with it (measured:
        +4 % latency per 5 minutes). A new smoother given the live factors (the
        marginal ``LinearContainerFactor``s included), the current estimate and the
        same time stamps holds exactly the same information.
        """
        sm = self._smoother
        if not hasattr(sm, "getFactors"):
            return
        factors = sm.getFactors()
        if factors.size() < self.cfg.rebase_min_slots or factors.size() < 4 * max(factors.nrFactors(), 1):
            return
        gtsam = self.gtsam
        graph = gtsam.NonlinearFactorGraph()
        for i in range(factors.size()):
            f = factors.at(i)
            if f is not None:
                graph.add(f)
        fresh = self._new_smoother()
        fresh.update(graph, sm.calculateEstimate(), dict(sm.timestamps()))
        self._smoother = fresh
        self.counters["smoother_rebases"] = self.counters.get("smoother_rebases", 0) + 1

    def _marginals(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Marginal covariances of X(k) (6x6, gtsam tangent) and V(k) (3x3)."""
        sm = self._smoother
        if hasattr(sm, "marginalCovariance"):
            return sm.marginalCovariance(X(k)), sm.marginalCovariance(V(k))
        m = self.gtsam.Marginals(sm.getFactors(), sm.calculateEstimate())
        return m.marginalCovariance(X(k)), m.marginalCovariance(V(k))

    def _bias_sigma(self, k: int) -> np.ndarray:
        """1-sigma of B(k) (accelerometer, gyro) from the smoother's marginal, at most the a-priori sigmas."""
        c = self.cfg
        prior = np.r_[np.full(3, c.imu.accel_bias_prior_mps2), np.full(3, c.imu.gyro_bias_prior_radps)]
        try:
            sm = self._smoother
            cov_b = sm.marginalCovariance(B(k)) if hasattr(sm, "marginalCovariance") else \
                self.gtsam.Marginals(sm.getFactors(), sm.calculateEstimate()).marginalCovariance(B(k))
        except (RuntimeError, IndexError):
            return prior
        return np.minimum(prior, np.sqrt(np.maximum(np.diag(cov_b), 0.0)))

    def _recover(self, t: float, why: str, keep_attitude_bias: bool = False) -> None:
        """Restart the smoother at ``t`` from the latest good state with weak priors.

        The state is the newest keyframe's propagated to ``t`` by the IMU
        integrated since (a restart called between keyframes, at a fix, must
        not throw that motion away: up to a second of it).
        ``keep_attitude_bias``: only position and velocity are in doubt (a
        spoof pulled them, or camera fixes found them off): attitude and IMU
        bias keep their own uncertainty, twice their marginal sigmas, instead
        of the a-priori ones. After a weak restart with position fixes only,
        yaw and the gyro's z bias are unobservable in straight flight: a
        gyro-bias prior of 0.6 deg/s lets the yaw wander by 180 deg in minutes.
        """
        gtsam = self.gtsam
        c = self.cfg
        self.counters["smoother_resets"] += 1
        self._epoch += 1
        self._queued = None  # what waited for the old smoother goes with it (a late fix then moves, see fuse_late)
        self._event(t, "smoother_reset", why)
        kf = self._kf
        # After a failed keyframe update the keyframe is already the prediction at t.
        moved = self._t_integrated > kf.t + 1e-9
        state = self._pim.predict(kf.state, kf.bias) if moved else kf.state
        P_t = self._propagated_cov() if moved else kf.P
        att_sigma = np.full(3, c.reset_att_sigma_rad)
        bias_sigma = np.r_[np.full(3, c.imu.accel_bias_prior_mps2), np.full(3, c.imu.gyro_bias_prior_radps)]
        if keep_attitude_bias:
            bias_sigma = np.minimum(bias_sigma, 2.0 * self._bias_sigma(kf.k))
            att_sigma = np.minimum(att_sigma, 2.0 * np.sqrt(np.maximum(np.diag(P_t)[:3], 0.0)))
        self.finish()
        k = self._k_next
        self._k_next = k + 1
        self._smoother = self._new_smoother()
        pose, vel, bias = state.pose(), state.velocity(), kf.bias
        sig_pose = np.r_[att_sigma, np.full(3, c.reset_pos_sigma_m)]
        graph = gtsam.NonlinearFactorGraph()
        graph.add(gtsam.PriorFactorPose3(X(k), pose, gtsam.noiseModel.Diagonal.Sigmas(sig_pose)))
        graph.add(gtsam.PriorFactorVector(V(k), vel, gtsam.noiseModel.Isotropic.Sigma(3, c.reset_vel_sigma_mps)))
        graph.add(gtsam.PriorFactorConstantBias(B(k), bias, gtsam.noiseModel.Diagonal.Sigmas(bias_sigma)))
        values = gtsam.Values()
        values.insert(X(k), pose)
        values.insert(V(k), vel)
        values.insert(B(k), bias)
        stamps = {X(k): t, V(k): t, B(k): t}
        has_baro = self._baro_start(graph, values, stamps, k, pose.translation()[2])
        try:
            self._smoother.update(graph, values, stamps)
        except RuntimeError as e:  # nothing more to try: start over from GNSS
            self._event(t, "reinitialise", f"reset failed too ({str(e).splitlines()[0][:120]})")
            self.counters["reinitialisations"] += 1
            frame, last = self.frame, self._last_imu
            self._reset_runtime()
            self.frame, self._last_imu = frame, last
            return
        P = np.diag(np.r_[sig_pose, np.full(3, c.reset_vel_sigma_mps)] ** 2)
        self._kf = _Keyframe(k, t, state, bias, P, has_baro)
        self._reset_pim(bias)
        self._t_integrated = self._t_updated = t
        self._window.clear()
        self._window.append((k, t))

    def _emit_smoothed(self, k: int, t: float) -> None:
        est = self._estimate_cache.pop(k, None)
        if self._kf is not None and self._kf.has_baro:
            self._estimate_cache.pop(Z(k), None)
        if est is None:
            return
        _, pose, vel, P = est
        try:
            if self._smoother is not None:
                pose = self._smoother.calculateEstimatePose3(X(k))
                vel = self._smoother.calculateEstimateVector(V(k))
        except (RuntimeError, IndexError):
            pass  # already marginalised: the last estimate it had stands
        self.smoothed.append((t, np.asarray(pose.translation()), np.asarray(vel), pose.rotation().matrix(), P))

    # ------------------------------------------------------------------ pose fixes
    def observe_fix(self, fix: PoseFix) -> None:
        """An absolute fix used as integrity evidence only (the front end would not have it fused)."""
        if self._monitor is None or self.mode != "running":
            return
        p = np.asarray(fix.T_enu_body.translation()) if hasattr(fix.T_enu_body, "translation") else \
            np.asarray(fix.T_enu_body, dtype=float)
        cov = np.asarray(fix.covariance, float)
        self._monitor.check_fix(fix.t, p, cov[3:6, 3:6] if cov.shape == (6, 6) else cov)
        self._absorb_monitor_events(fix.t)

    def _absorb_monitor_events(self, t: float) -> None:
        """Pass the monitor's events on; a spoof confirmed by the camera restarts the smoother weakly.

        A spoof the camera caught has been pulling the estimate until then: its
        position, velocity and their tight covariance are not to be trusted, and
        a Huber factor against a confident wrong estimate pulls only weakly. (A
        spoof the GNSS gate caught at once has not: no restart, or the loosened
        prediction would let the spoofer straight back in.)
        """
        confirmed = any(e["kind"] == "spoof_confirmed" and e.get("by") == "camera" for e in self._monitor.events)
        self.events.extend(self._monitor.events)
        self._monitor.events.clear()
        if confirmed and self.mode == "running":
            self._recover(t, "GNSS rejected as spoofed: restarting with weak priors on position and velocity",
                          keep_attitude_bias=True)

    def soften(self, t: float, why: str) -> None:
        """Restart the smoother at the current state with weak priors (an estimate found overconfident)."""
        if self.mode == "running":
            self._recover(t, why, keep_attitude_bias=True)

    @property
    def integrity_stats(self) -> Optional[dict]:
        """The integrity monitor's counters (fixes judged, rejected, ...); None without a monitor."""
        return None if self._monitor is None else dict(self._monitor.stats)

    @property
    def gnss_state(self) -> str:
        return self._monitor.state if self._monitor is not None else GnssState.TRUSTED

    def _on_pose_fix(self, fix: PoseFix) -> None:
        if self.mode != "running" or self._last_imu is None or fix.t < self._kf.t - 1e-9:
            return
        self.observe_fix(fix)
        if np.asarray(fix.covariance).shape == (3, 3):
            self.innovations.append((fix.t, fix.source, self._nis(fix.t, _fix_position(fix), fix.covariance,
                                                                  slice(0, 3)), 3, True))
        make = self._pose_fix_factors(fix)
        if make is not None:
            self._measurement_at(fix.t, make)

    def _pose_fix_factors(self, fix: PoseFix, shift_enu=None):
        """``k -> [factor]`` of a fix (position-only or 6-DoF, Huber), or None with an event if it is malformed.

        ``shift_enu``: moved by this much (m), for a fix fused at a later keyframe.
        """
        gtsam = self.gtsam
        cov = np.asarray(fix.covariance, dtype=float)
        if cov.shape not in ((6, 6), (3, 3)) or not np.all(np.isfinite(cov)):
            self._event(fix.t, "pose_fix_rejected", f"covariance of shape {cov.shape} or not finite")
            return None
        # Huber, not a redescending kernel: a fix far from a drifted estimate still pulls.
        noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(self.cfg.pose_fix_huber_k),
                                               gtsam.noiseModel.Gaussian.Covariance(cov))
        shift = np.zeros(3) if shift_enu is None else np.asarray(shift_enu, float)
        if cov.shape == (3, 3):  # a position-only fix (covariance of the ENU position)
            p = _fix_position(fix) + shift
            return lambda k: [gtsam.GPSFactor(X(k), p, noise)]
        T = fix.T_enu_body if shift_enu is None else \
            gtsam.Pose3(fix.T_enu_body.rotation(), np.asarray(fix.T_enu_body.translation()) + shift)
        return lambda k: [gtsam.PriorFactorPose3(X(k), T, noise)]

    # ------------------------------------------------------------------ late pose fixes
    def anchor(self, t: float) -> Optional[tuple]:
        """A keyframe at ``t`` (now, or the newest) for a fix that will come later: a handle for :meth:`fuse_late`.

        A frame registered in a worker gives its fix some time after the frame:
        the fix belongs to the state at the frame's time, which this keyframe
        holds in the smoothing window until then. The keyframe goes into the
        smoother with the next update (no update of its own on the output's
        path). None when not running.
        """
        if self.mode != "running" or self._last_imu is None or t < self._kf.t - 1e-9:
            return None
        if t > self._kf.t + 1e-9:
            self._integrate_to(t, self._last_imu[1], self._last_imu[2])
            self._add_keyframe(t, [], defer=True)
        return self._epoch, self._kf.k, self._kf.t

    def fuse_late(self, fix: PoseFix, handle: Optional[tuple], prior: Optional[NavSolution]) -> bool:
        """Fuse ``fix`` (taken at ``handle``'s keyframe, ``prior`` the prediction then) into the smoother now.

        The factor goes on the anchored keyframe: with the next GNSS update
        when the GNSS is trusted and updating (within 0.5 s), else in an update
        now (waiting for a keyframe at 1 Hz costs accuracy without GNSS: 2.08
        against 1.81 m in tests/test_feed.py's denial). If that keyframe has left the smoother (a
        restart, or older than the lag), the fix is moved by the predicted
        motion since (``p_kf - prior.p``) onto the newest keyframe, its
        covariance grown by the velocity's over that time. Returns whether it was taken.
        """
        if self.mode != "running" or prior is None or handle is None:
            self.counters["pose_fix_late_dropped"] += 1
            return False
        self.observe_fix(fix)
        cov = np.asarray(fix.covariance)
        if cov.shape == (3, 3):  # its innovation against the prediction the registration started from
            self.innovations.append((fix.t, fix.source, _nis_against(prior, _fix_position(fix), cov, slice(0, 3)),
                                     3, True))
        epoch, k, t_k = handle
        if self.mode != "running":  # the monitor's verdict on the fix restarted nothing usable
            self.counters["pose_fix_late_dropped"] += 1
            return False
        if epoch == self._epoch and self._t_integrated - t_k < self.cfg.lag_s - 1.0 / self.cfg.keyframe_min_hz:
            make = self._pose_fix_factors(fix)
        else:
            kf = self._kf
            k, dt = kf.k, abs(kf.t - fix.t)
            Pv = kf.P[6:9, 6:9] * dt * dt
            if cov.shape != (3, 3):  # a Pose3 fix's translation block is in its body frame
                R = fix.T_enu_body.rotation().matrix()
                Pv = _pad6(R.T @ Pv @ R)
            grown = PoseFix(fix.t, fix.T_enu_body, cov + Pv, fix.source, fix.quality)
            make = self._pose_fix_factors(grown, np.asarray(kf.state.position()) - prior.p_enu)
            self.counters["pose_fix_late_moved"] += make is not None
        if make is None:
            return False
        if self.gnss_state == GnssState.TRUSTED and self._t_integrated - self._t_last_gnss_kf < 0.5:
            graph = self.gtsam.NonlinearFactorGraph()  # a GNSS update is due within its interval: ride on it
            for f in make(k):
                graph.add(f)
            self._queue(graph)
        else:
            self._measurement_at(self._t_integrated, lambda _newest: make(k))  # on keyframe k, now
        return True

    # ------------------------------------------------------------------ output
    def _propagated_cov(self) -> np.ndarray:
        return propagate_covariance(self._kf.state.attitude().matrix(), self._kf.P, self._pim_snapshot())

    def _pim_snapshot(self) -> tuple:
        pim = self._pim
        return (pim.deltaRij().matrix(), np.asarray(pim.deltaPij()), np.asarray(pim.deltaVij()), pim.deltaTij(),
                np.asarray(pim.preintMeasCov())[0:9, 0:9])

    def predict(self, t: float) -> Optional[NavSolution]:
        """The online estimate at ``t`` (not before the newest keyframe; held IMU beyond the last sample)."""
        if self.mode != "running" or self._last_imu is None or t < self._kf.t:
            return None
        if t > self._t_integrated:
            self._integrate_to(t, self._last_imu[1], self._last_imu[2])
        return self._solution(t)

    def _publish(self, sol: NavSolution) -> NavSolution:
        """The estimate as published: after a re-admission, gliding to the estimate instead of jumping.

        A fix fused after ``readmit_gap_s`` without one (a denial, a rejection)
        arms the glide. The next output that jumps off the estimate's own motion
        (``p - (p_prev + v_prev dt)``) by more than ``BLEND_MIN_M`` starts it: the
        published position is ``p + dp (t_end - t) / (t_end - t0)`` until
        ``t_end = t0 + readmit_blend_s``, ``dp`` making the output continuous at
        ``t0``. A jump during a glide (the next fixes, the smoother converging
        after a long dead reckoning) re-anchors it the same way, ending no sooner
        than ``readmit_blend_s / 2`` later. The published covariance grows by
        ``dp dp^T`` so it still covers the estimate; the estimate (``predict``)
        is not blended.
        """
        prev, self._raw_prev = self._raw_prev, (sol.t, sol.p_enu, sol.v_enu)
        if prev is not None and self.cfg.readmit_blend_s > 0 and (self._after_gap or self._blend is not None):
            jump = sol.p_enu - (prev[1] + prev[2] * (sol.t - prev[0]))
            if float(np.linalg.norm(jump)) > BLEND_MIN_M:
                off = self._blend_offset(sol.t)
                dp = (np.zeros(3) if off is None else off) - jump
                T = self.cfg.readmit_blend_s
                if self._blend is None:
                    self._event(sol.t, "gnss_blend", f"the output glides {np.linalg.norm(dp):.1f} m to the estimate "
                                                     f"over {T:g} s")
                t_end = sol.t + T if self._blend is None else max(self._blend[2], sol.t + T / 2)
                self._blend = (sol.t, dp, t_end)
        self._after_gap = False
        dp = self._blend_offset(sol.t)
        return sol if dp is None else self._solution(sol.t, dp)

    def _blend_offset(self, t: float) -> Optional[np.ndarray]:
        """The published position's offset from the estimate at ``t`` (None outside a glide)."""
        if self._blend is None:
            return None
        t0, dp, t_end = self._blend
        if t >= t_end:
            self._blend = None
            return None
        return dp * min((t_end - t) / (t_end - t0), 1.0)

    def _solution(self, t: float, dp: Optional[np.ndarray] = None) -> NavSolution:
        """The estimate at ``t``; ``dp``: published that far off it (:meth:`_publish`), its covariance grown by it."""
        st = self._pim.predict(self._kf.state, self._kf.bias)
        p = np.asarray(st.position())
        frame, R_kf, P_kf, snap = self.frame, self._kf.state.attitude().matrix(), self._kf.P, self._pim_snapshot()
        if dp is not None:
            p = p + dp

        def derive():
            P = propagate_covariance(R_kf, P_kf, snap)
            if dp is not None:
                P[3:6, 3:6] += np.outer(dp, dp)
            return frame.enu_to_lla(p), P

        flags = (() if self._imu_count > 0 else ("initial",)) + (() if dp is None else ("blending",))
        state = self._monitor.state if self._monitor is not None else GnssState.TRUSTED
        return NavSolution(t, p, np.asarray(st.velocity()), st.attitude().matrix(), state, flags, derive=derive)


def _fix_position(fix: PoseFix) -> np.ndarray:
    """A fix's ENU position: a Pose3's translation, or the position vector of a position-only fix."""
    T = fix.T_enu_body
    return np.asarray(T.translation()) if hasattr(T, "translation") else np.asarray(T, dtype=float)


def _nis_against(sol: NavSolution, p_meas: np.ndarray, R_meas: np.ndarray, dims: slice) -> float:
    """``nu^T (P_pred + R)^-1 nu`` of a position measurement against the prediction ``sol``."""
    nu = (np.asarray(p_meas, float) - sol.p_enu)[dims]
    S = sol.covariance[3:6, 3:6][dims, dims] + np.asarray(R_meas, float)
    v = nis_of(nu, S)
    return v if math.isfinite(v) else math.nan


def _pad6(P_pos: np.ndarray) -> np.ndarray:
    """A 3x3 position covariance in a 6x6 ``(rotation, translation)`` block, as Pose3 factors order them."""
    P = np.zeros((6, 6))
    P[3:6, 3:6] = P_pos
    return P
