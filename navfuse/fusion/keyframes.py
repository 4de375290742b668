"""The Navigator's keyframes in the fixed-lag smoother: start, add, update, restart, read out.

Consecutive keyframes are tied by a ``CombinedImuFactor`` (the IMU
preintegrated between them by :class:`~navfuse.fusion.propagation.Propagator`).
A new keyframe's initial value is the IMU prediction from the previous one,
never a measurement, so a robust kernel later sees the real residual. The
barometer's offset ``Z(k)`` random-walks from keyframe to keyframe once the
log has a barometer; a sample within 0.5 s of a keyframe is a
``BarometricFactor`` on it.

After each update the newest keyframe holds the smoother's estimate and its
9x9 marginal covariance (attitude [body], position [ENU], velocity [ENU]).
Keyframes about to be marginalised are read out, smoothed, into ``smoothed``.

Never dies: an exception from the smoother (an indeterminant system) or a
non-finite estimate restarts it at the newest state with weak priors
(:meth:`Keyframes.restart`); if that fails too, the owner re-initialises.
"""
from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable, Optional

import gtsam
import numpy as np

from navfuse.fusion.config import NavigatorConfig
from navfuse.fusion.propagation import Propagator
from navfuse.fusion.baro_gate import BaroGate
from navfuse.fusion.smoother import (
    B,
    Smoother,
    V,
    X,
    Z,
    baro_between,
    baro_offset_prior,
    nonholonomic_factor,
    pressure_kpa_for_height,
    prior_graph,
)
from navfuse.types import BaroSample


@dataclass
class Keyframe:
    k: int
    t: float
    state: object  # gtsam.NavState
    bias: object  # gtsam.imuBias.ConstantBias
    P: np.ndarray  # 9x9 over [attitude body, p_enu, v_enu]
    has_baro: bool = False


class Keyframes:
    """The keyframe graph of one Navigator (module docstring).

    ``event(t, kind, detail)`` reports; ``iterations()`` gives the extra
    Gauss-Newton steps the next update takes; ``last_gyro()`` the latest
    sample's rate (the next interval's gyro noise); ``reinitialise()`` is
    called when a restart fails.
    """

    def __init__(self, cfg: NavigatorConfig, prop: Propagator, counters: dict, event: Callable,
                 iterations: Callable[[], int], last_gyro: Callable, reinitialise: Callable[[], None]):
        self.cfg, self.prop, self.counters = cfg, prop, counters
        self._event, self._iterations, self._last_gyro, self._reinitialise = event, iterations, last_gyro, reinitialise
        # Keyframes that left the smoothing window: (t, p_enu, v_enu, R_enu_body, P). A
        # long run drains them so memory stays bounded.
        self.smoothed: list = []
        self.update_ms: deque = deque(maxlen=100_000)  # the latest keyframe-update latencies
        self.k_next = 0
        self.epoch = 0  # which smoother: a restart or a re-initialisation takes a new one (anchor handles)
        self.alt0_m: Optional[float] = None  # the navigation frame's origin height (the barometer's datum)
        self.reset()

    def reset(self) -> None:
        """No keyframe, no smoother (a re-initialisation); key numbers go on."""
        self.epoch += 1
        self.kf: Optional[Keyframe] = None
        self.smoother: Optional[Smoother] = None
        self.window: deque = deque()  # (k, t) of the keyframes in the smoother
        self._estimate_cache: dict = {}
        self.baro: Optional[BaroSample] = None  # the newest barometer sample
        self.baro_gate = BaroGate(self.cfg.baro.alpha, self.cfg.baro.rejoin_s)
        self._z_var = 0.0  # the offset's variance at the newest keyframe
        self.t_updated = -math.inf  # the newest smoother update's time

    # ------------------------------------------------------------------ start
    def start(self, t: float, pose, v, bias, sig_pose: np.ndarray, sig_vel_mps: float, sig_bias: np.ndarray,
              factors: list) -> bool:
        """The first keyframe at ``t`` with priors and ``factors`` (the fix that ended the alignment)."""
        k = self.k_next
        self.smoother = Smoother(self.cfg, self.counters)
        graph, values, stamps = prior_graph(k, t, pose, v, bias, sig_pose, sig_vel_mps, sig_bias)
        for f in factors:
            graph.add(f)
        has_baro = self._baro_start(graph, values, stamps, k, pose.translation()[2])
        self.prop.start(bias, t)
        self.t_updated = t
        P0 = np.diag(np.r_[sig_pose, np.full(3, sig_vel_mps)] ** 2)
        self.kf = Keyframe(k, t, gtsam.NavState(pose, v), bias, P0, has_baro)
        self.k_next = k + 1
        if not self.update(graph, values, stamps, t):
            return False
        self.window.append((k, t))
        return True

    def _baro_start(self, graph, values, stamps, k, z_enu) -> bool:
        if self.baro is None:
            return False
        offset = float(self.baro.alt_m - (self.alt0_m + z_enu)) if self.alt0_m is not None else 0.0
        baro_offset_prior(graph, values, stamps, k, offset)
        return True

    # ------------------------------------------------------------------ add
    def at(self, t: float, make_factors, imu_hold: tuple, marked: bool = False) -> None:
        """Factors ``make_factors(k)`` on a keyframe at ``t``: the newest if it is at ``t``, else a new one
        (the IMU integrated to ``t`` holding ``imu_hold = (accel, gyro)``); ``marked``: they may be taken out
        again (:meth:`retract`)."""
        if t <= self.kf.t + 1e-9:
            self._add_to_current(t, make_factors(self.kf.k), marked)
        else:
            self.prop.integrate_to(t, *imu_hold)
            self.add(t, make_factors(self.k_next), marked=marked)

    def add(self, t: float, factors: list, defer: bool = False, marked: bool = False, remove=()) -> None:
        """A keyframe at ``t`` (the IMU integrated to it) with ``factors``; ``defer``: its update waits for the next
        one (queued), the keyframe holding its predicted state and covariance until then; ``marked``: the factors
        may be taken out again; ``remove``: factors taken out in the same update."""
        kf = self.kf
        k = self.k_next
        pred = self.prop.predict(kf)
        graph = gtsam.NonlinearFactorGraph()
        graph.add(gtsam.CombinedImuFactor(X(kf.k), V(kf.k), X(k), V(k), B(kf.k), B(k), self.prop.pim))
        for f in factors:
            graph.add(f)
        if self.cfg.nonholonomic_sigma_mps:
            graph.add(nonholonomic_factor(X(k), V(k), self.cfg.nonholonomic_sigma_mps))
        values = gtsam.Values()
        values.insert(X(k), pred.pose())
        values.insert(V(k), pred.velocity())
        values.insert(B(k), kf.bias)
        stamps = {X(k): t, V(k): t, B(k): t}
        P_pred = self.prop.covariance(kf)
        has_baro = self._baro_factors(graph, values, stamps, kf, k, t, pred, P_pred)
        marks = [(1 + i, t) for i in range(len(factors))] if marked else []  # after the IMU factor
        self.k_next = k + 1
        self.kf = Keyframe(k, t, pred, kf.bias, P_pred, has_baro)
        if defer:
            self.smoother.queue(graph, values, stamps, marks)
            self.window.append((k, t))
            self._estimate_cache[k] = (t, pred.pose(), pred.velocity(), P_pred)
            self.reset_pim(kf.bias)
            self.prop.t_integrated = t
            return
        if self.update(graph, values, stamps, t, marks, remove):
            self.window.append((k, t))
            # Keys older than the lag at the *next* update (at most one keyframe
            # interval away) are marginalised by it: read them out now, smoothed.
            horizon = t + 1.0 / self.cfg.smoother.keyframe_min_hz - self.cfg.smoother.lag_s
            while self.window and self.window[0][1] < horizon:
                self._emit_smoothed(*self.window.popleft())

    def _baro_factors(self, graph, values, stamps, kf: Keyframe, k: int, t: float, pred, P_pred) -> bool:
        """The barometer's offset on keyframe ``k`` (started, or random-walking from ``kf``'s) and the newest
        sample's factor when it is within 0.5 s; whether ``k`` has the offset."""
        has_baro = kf.has_baro
        if not (has_baro or self.baro is not None):
            return False
        if not has_baro:
            has_baro = self._baro_start(graph, values, stamps, k, pred.position()[2])
        else:
            baro_between(graph, kf.k, k, t - kf.t, self.cfg.baro.offset_rw_m_rts)
            values.insert(Z(k), self._estimate_cache.get(Z(kf.k), 0.0))
            stamps[Z(k)] = t
        if self.baro is not None and abs(self.baro.t - t) < 0.5 and self._baro_admitted(kf, k, t, pred, P_pred,
                                                                                             graph, values):
            graph.add(gtsam.BarometricFactor(X(k), Z(k), pressure_kpa_for_height(
                self.baro.alt_m - self.alt0_m), gtsam.noiseModel.Isotropic.Sigma(1, self.cfg.baro.sigma_m)))
        return has_baro

    def _baro_admitted(self, kf: Keyframe, k: int, t: float, pred, P_pred, graph, values) -> bool:
        """The newest sample through the gate (:mod:`.baro_gate`); a rejoin starts the offset again at it."""
        if not kf.has_baro or Z(kf.k) not in self._estimate_cache:
            return True
        b = self._estimate_cache[Z(kf.k)]
        nu = float(self.baro.alt_m - (pred.position()[2] + self.alt0_m + b))
        S = float(P_pred[5, 5]) + self._z_var + self.cfg.baro.sigma_m ** 2
        verdict, text = self.baro_gate.judge(self.baro.t, nu, S)
        if verdict == "reject":
            self.counters["baro_rejected"] = self.counters.get("baro_rejected", 0) + 1
            if text:
                self._event(t, "baro_rejected", text)
            return False
        if verdict == "rejoin":
            self._event(t, "baro_rejoined", text)
            graph.add(gtsam.PriorFactorDouble(Z(k), b + nu, gtsam.noiseModel.Isotropic.Sigma(1, 1.0)))
            values.update(Z(k), b + nu)
        return True

    def _add_to_current(self, t: float, factors: list, marked: bool = False) -> None:
        """Measurement factors on the newest keyframe (a measurement at its exact time)."""
        graph = gtsam.NonlinearFactorGraph()
        for f in factors:
            graph.add(f)
        self.update(graph, gtsam.Values(), {}, t, [(i, t) for i in range(len(factors))] if marked else [])

    def anchor(self, t: float, imu_hold: tuple) -> tuple:
        """A keyframe kept at ``t`` for a fix that comes later (its update waits for the next one); the
        handle ``(epoch, k, t_k)``."""
        if t > self.kf.t + 1e-9:
            self.prop.integrate_to(t, *imu_hold)
            self.add(t, [], defer=True)
        return self.epoch, self.kf.k, self.kf.t

    def holds(self, handle: tuple) -> bool:
        """Whether the anchored keyframe is still in this smoother, and not about to be marginalised."""
        epoch, _, t_k = handle
        return epoch == self.epoch and self.prop.t_integrated - t_k < self.cfg.smoother.lag_s - 1.0 / self.cfg.smoother.keyframe_min_hz

    def queue(self, factors: list) -> None:
        """Factors for the next update (they ride on it)."""
        graph = gtsam.NonlinearFactorGraph()
        for f in factors:
            graph.add(f)
        self.smoother.queue(graph)

    # ------------------------------------------------------------------ update
    def update(self, graph, values, stamps, t, marks=(), remove=()) -> bool:
        """One smoother update (``marks``, ``remove``: :meth:`Smoother.update`'s); the newest keyframe becomes its
        estimate. False (restarted) when it failed."""
        k = self.kf.k
        t0 = time.perf_counter()
        try:
            # iSAM2 takes one Gauss-Newton step per update; a fix after a long
            # dead-reckoning stretch is far from the prediction, so iterate.
            self.smoother.update(graph, values, stamps, self._iterations(), marks, remove)
            pose, vel, bias, Pp, Pv, z = self.smoother.estimate(k, self.kf.has_baro)
            if z is not None:
                self._estimate_cache[Z(k)], self._z_var = z
        except RuntimeError as e:
            first = str(e).strip().splitlines()[0][:200] if str(e).strip() else "no message"
            self.restart(t, f"{type(e).__name__}: {first}")
            return False
        finally:
            self.update_ms.append((time.perf_counter() - t0) * 1e3)
        if not (np.all(np.isfinite(pose.translation())) and np.all(np.isfinite(vel))):
            self.restart(t, "non-finite estimate")
            return False
        self.counters["keyframes"] += 1
        self.smoother.maybe_rebase()
        P = state_covariance(pose.rotation().matrix(), Pp, Pv)
        self.kf = Keyframe(k, t, gtsam.NavState(pose, vel), bias, P, self.kf.has_baro)
        self._estimate_cache[k] = (t, pose, vel, P)
        self.reset_pim(bias)
        self.prop.t_integrated = self.t_updated = t
        return True

    def reset_pim(self, bias) -> None:
        self.prop.reset(bias, self._last_gyro())

    def retract(self, t_from: float) -> Optional[int]:
        """Take the marked factors (the GNSS's) newer than ``t_from`` out of the smoother: its estimate becomes its
        own dead reckoning from then, with every other factor it holds (the IMU's, the barometer's, a
        non-holonomic prior), and the marginal covariance of that. The IMU integrated since the newest keyframe
        becomes a keyframe of its own, in the same update. Returns at how many times factors were taken out (how
        many fixes); None (nothing done) where one of them is marginalised already."""
        marked = self.smoother.marked_since(t_from)
        if marked is None:
            return None
        idx = [i for _, i in marked]
        if idx and self.prop.t_integrated > self.kf.t + 1e-9:
            self.add(self.prop.t_integrated, [], remove=idx)
        elif idx:
            self.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), {}, self.kf.t, remove=idx)
        if idx:  # the estimate moves back by what the factors pulled: Gauss-Newton steps on, as after a gap
            self.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), {}, self.kf.t)
        return len({t for t, _ in marked})

    def restart(self, t: float, why: str, keep_attitude_bias: bool = False, rollback: Optional[tuple] = None,
                attitude: Optional[tuple] = None) -> None:
        """Restart the smoother at ``t`` from the latest good state with weak priors.

        ``rollback = (NavState, P9)``: from this state instead, with its own covariance as the priors (a dead
        reckoning from before a spoof pulled the estimate, :meth:`navfuse.fusion.noise_fit.NoiseFit.rollback`).

        The state is the newest keyframe's propagated to ``t`` by the IMU
        integrated since (a restart called between keyframes, at a fix, must
        not throw that motion away: up to a second of it).
        ``attitude = (R_enu_body, yaw_sigma_rad)``: start from this attitude instead, its yaw that well known
        (the magnetometer's heading, once a hard-iron offset found makes the yaw held before doubtful).
        ``keep_attitude_bias``: only position and velocity are in doubt (a
        spoof pulled them, or camera fixes found them off): attitude and IMU
        bias keep their own uncertainty, twice their marginal sigmas, instead
        of the a-priori ones. After a weak restart with position fixes only,
        yaw and the gyro's z bias are unobservable in straight flight: a
        gyro-bias prior of 0.6 deg/s lets the yaw wander by 180 deg in minutes.
        """
        c = self.cfg
        self.counters["smoother_resets"] += 1
        self.epoch += 1
        self._event(t, "smoother_reset", why)
        kf = self.kf
        # After a failed keyframe update the keyframe is already the prediction at t.
        moved = self.prop.t_integrated > kf.t + 1e-9
        state = self.prop.predict(kf) if moved else kf.state
        P_t = self.prop.covariance(kf) if moved else kf.P
        if rollback is not None:
            state, P_t = rollback
        att_sigma = np.full(3, c.smoother.reset_att_sigma_rad)
        bias_sigma = np.r_[np.full(3, c.imu.accel_bias_prior_mps2), np.full(3, c.imu.gyro_bias_prior_radps)]
        if keep_attitude_bias:
            bias_sigma = np.minimum(bias_sigma, 2.0 * self.smoother.bias_sigma(kf.k, bias_sigma))
            att_sigma = np.minimum(att_sigma, 2.0 * np.sqrt(np.maximum(np.diag(P_t)[:3], 0.0)))
        if attitude is not None:
            state = gtsam.NavState(gtsam.Rot3(attitude[0]), state.position(), state.velocity())
            att_sigma = np.r_[att_sigma[:2], attitude[1]]
        self.smoother.discard_queue()  # what waited goes with the old smoother (a late fix then moves)
        self.finish(running=False)
        k = self.k_next
        self.k_next = k + 1
        self.smoother = Smoother(c, self.counters)
        pose, vel, bias = state.pose(), state.velocity(), kf.bias
        sd = np.sqrt(np.maximum(np.diag(P_t), 1e-12))
        if rollback is not None:  # the dead reckoning's own uncertainty, not the weak priors
            sig_pos, sig_vel = np.maximum(sd[3:6], 0.05), float(max(sd[6:9].max(), 0.02))
        else:  # weak, and never tighter than what the estimate itself knows (a long dead reckoning knows less)
            sig_pos = np.maximum(np.full(3, c.smoother.reset_pos_sigma_m), sd[3:6])
            sig_vel = float(max(c.smoother.reset_vel_sigma_mps, sd[6:9].max()))
        sig_pose = np.r_[att_sigma, sig_pos]
        graph, values, stamps = prior_graph(k, t, pose, vel, bias, sig_pose, sig_vel, bias_sigma)
        has_baro = self._baro_start(graph, values, stamps, k, pose.translation()[2])
        try:
            self.smoother.update(graph, values, stamps)
        except RuntimeError as e:  # nothing more to try: start over from GNSS
            self._event(t, "reinitialise", f"reset failed too ({str(e).splitlines()[0][:120]})")
            self.counters["reinitialisations"] += 1
            self._reinitialise()
            return
        P = np.diag(np.r_[sig_pose, np.full(3, sig_vel)] ** 2)
        self.kf = Keyframe(k, t, state, bias, P, has_baro)
        self.reset_pim(bias)
        self.prop.t_integrated = self.t_updated = t
        self.window.clear()
        self.window.append((k, t))

    # ------------------------------------------------------------------ read out
    def finish(self, running: bool = True) -> None:
        """What waited is fused (``running``); the keyframes still in the window become smoothed output."""
        if running and self.smoother is not None and self.smoother.has_queue:
            self.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), {}, self.prop.t_integrated)
        for k, t in list(self.window):
            self._emit_smoothed(k, t)
        self.window.clear()

    def _emit_smoothed(self, k: int, t: float) -> None:
        est = self._estimate_cache.pop(k, None)
        if self.kf is not None and self.kf.has_baro:
            self._estimate_cache.pop(Z(k), None)
        if est is None:
            return
        _, pose, vel, P = est
        now = self.smoother.pose_vel(k) if self.smoother is not None else None
        if now is not None:  # else already marginalised: the last estimate it had stands
            pose, vel = now
        self.smoothed.append((t, np.asarray(pose.translation()), np.asarray(vel), pose.rotation().matrix(), P))


def state_covariance(R: np.ndarray, P_pose: np.ndarray, P_vel: np.ndarray) -> np.ndarray:
    """The 9x9 [attitude body, p_enu, v_enu] covariance from the pose marginal (gtsam tangent: rotation, then
    translation in the body frame) and the velocity's; pose-velocity cross terms dropped."""
    P = np.zeros((9, 9))
    P[0:3, 0:3] = P_pose[0:3, 0:3]
    P[3:6, 3:6] = R @ P_pose[3:6, 3:6] @ R.T
    P[0:3, 3:6] = P_pose[0:3, 3:6] @ R.T
    P[3:6, 0:3] = P[0:3, 3:6].T
    P[6:9, 6:9] = P_vel
    return P
