"""GNSS fixes in the Navigator (a mixin): each one judged by the integrity monitor, then fused.

A fix's horizontal sigma is the one the receiver delivers at its claim (``h_acc``, defaults and floors:
:func:`gnss_sigmas`), the scale and floor the log's own fix-to-fix steps show (:mod:`navfuse.gnss.accuracy`),
in the monitor's tests and in the factors alike. The monitor's verdict (:mod:`navfuse.gnss.admission`) keeps
the fix out, or fuses it with its sigma scaled (probation, a borderline fix); its events may undo a carry-off's pull
(:mod:`navfuse.fusion.rollback`) or restart the smoother weakly (the Navigator's module doc, "Restarts").
"""
from __future__ import annotations

import math
from typing import Optional

import gtsam
import numpy as np

from navfuse.fusion.config import gnss_sigmas
from navfuse.fusion.pose_fixes import nis_against
from navfuse.fusion.rollback import undo_pull
from navfuse.fusion.smoother import V, X
from navfuse.geo import LocalFrame
from navfuse.gnss.velocity import velocity_enu, velocity_sigma
from navfuse.types import GnssFix, GnssState, NavSolution


class GnssFixes:
    """The Navigator's GNSS fixes (uses its graph, monitor, admission, delivered accuracy, prediction and events)."""

    def _gnss_usable(self, g: GnssFix) -> bool:
        ok = gnss_fix_usable(g, self.cfg.gnss.min_fix_type)
        if not ok:
            self.counters["gnss_unused"] += 1
        return ok

    def _on_gnss(self, g: GnssFix) -> None:
        if not self._gnss_usable(g):
            return
        if self.frame is None:
            self.frame = LocalFrame(g.lat_deg, g.lon_deg, g.alt_m)
            self._event(g.t, "origin", f"local ENU origin at {g.lat_deg:.7f}, {g.lon_deg:.7f}, {g.alt_m:.2f} m")
        if self.cfg.earth_rotation and self._prop.lat_deg is None:
            self._prop.with_earth_rotation(self.frame.lat0_deg)
        self._place_mag(g)
        p_g = self.frame.lla_to_enu(g.lat_deg, g.lon_deg, g.alt_m)
        claimed = gnss_sigmas(g, self.cfg)[0]
        if self.mode != "running":
            self.mode = "aligning"
            init = self._aligner.add_fix(g.t, p_g, self._accuracy.sigma_m(claimed), velocity_enu(g),
                                         self._gnss_velocity_sigma(g))
            if init is not None:
                self._start_from(init, g)
            return
        if g.t < self._t_last_gnss_kf + 1.0 / self.cfg.smoother.keyframe_max_hz - 1e-9 or g.t < self._graph.kf.t - 1e-9:
            self.counters["gnss_unused"] += 1  # faster than keyframe_max_hz (decimated), or late
            return
        if g.t > self._last_imu[0] + 0.5:
            self.counters["gnss_unused"] += 1  # ahead of the IMU: the IMU stream stalled
            return
        pred = self._estimate(g.t)  # not the published one: the fix carries the same shared error
        raw, p_raw = g, p_g
        g = self._latency.corrected(raw, self.frame, p_raw, pred.v_enu)
        if g is not raw:
            p_g, claimed = self.frame.lla_to_enu(g.lat_deg, g.lon_deg, g.alt_m), gnss_sigmas(g, self.cfg)[0]
        before = self._accuracy.sigma_m(claimed)
        scaled = self._accuracy.observe(g.t, p_g, claimed, pred.p_enu, pred.covariance[3:5, 3:5])
        sh = self._accuracy.sigma_m(claimed)
        if scaled:
            self._event(g.t, "gnss_accuracy_scaled", scaled, gnss_claimed_sigma_m=round(claimed, 3),
                        gnss_delivered_sigma_m=round(sh, 3), **self._accuracy.figures)
        if self._monitor is not None and sh != before:
            self._monitor.accuracy_rescaled(g.t, sh / before)
        trusted = self._judge_and_fuse(g, p_g, sh, pred)
        walked = self._inherited.track(g.t, p_g, velocity_enu(g), trusted)
        timed = self._latency.fix(raw.t, p_raw, raw) if trusted else None
        if timed:
            self._event(g.t, "gnss_latency_measured", timed, **self._latency.figures)
        if walked:
            self._event(g.t, "gnss_shared_error_measured", walked, **self._inherited.figures)
        post = self._estimate(g.t)  # None: the fix re-initialised the estimator
        if post is None:
            self._accuracy.interrupt()
        else:
            self._accuracy.settle(g.t, p_g, claimed, post.p_enu, post.covariance[3:5, 3:5],
                                  self.gnss_state == GnssState.TRUSTED,
                                  settling=self._monitor is not None and self._monitor.settling)

    def _judge_and_fuse(self, g: GnssFix, p_g: np.ndarray, sh: float, pred: NavSolution) -> bool:
        """The monitor's verdict on a fix of horizontal sigma ``sh`` (the receiver's delivered sigma at its claim)
        against the prediction ``pred``, and the fix fused if admitted; True if it was trusted (fused whole,
        nothing building up against the GNSS)."""
        if self._admission is None:
            self.innovations.append((g.t, "gnss", nis_against(pred, p_g, np.eye(2) * sh ** 2, slice(0, 2)), 2, True))
            scale, vel_scale = 1.0, 1.0
        else:
            self._monitor.cusum_armed = self._accuracy.checked
            self._monitor.walk_m2 = self._inherited.walk_variance
            scale = self._admission.position(g, p_g, sh, pred, self._inherited.test, self._gnss_velocity_sigma(g))
            self._absorb_monitor_events(g.t, nis_against(pred, p_g, np.eye(2) * sh ** 2, slice(0, 2)))
            if scale is None:
                return False
            vel_scale = self._admission.velocity(g, self._gnss_velocity_enu(g), self._estimate(g.t),
                                                 self._gnss_velocity_sigma(g, scale))
        # The first fix after a gap: the smoother iterates on it, the output glides over the step it makes.
        self._after_gap = g.t - self._t_gnss_fused >= self.cfg.gnss.readmit_gap_s
        self._measurement_at(g.t, lambda k: self._gnss_factors(g, k, scale, vel_scale), marked=True)
        self._t_last_gnss_kf = self._t_gnss_fused = g.t
        trusted = scale == 1.0 and (self._monitor is None or self._monitor.quiet)  # the probes measure no attack
        applied = self._fit.after_fusion(g.t, p_g, sh, trusted, self._graph.kf, self._prop)
        if applied:
            self._event(g.t, "imu_noise_calibrated", applied, **self._fit.figures)
        split = self._inherited.observe((p_g - pred.p_enu)[:2], pred.covariance[3:5, 3:5], sh) if trusted else None
        if split:
            self._event(g.t, "gnss_noise_calibrated", split, **self._inherited.figures)
        self._inherited.gnss_fused(g.t, sh)
        return trusted

    def _gnss_velocity_sigma(self, g: GnssFix, scale: float = 1.0) -> float:
        return velocity_sigma(g, self.cfg.gnss.vel_sigma_default_mps, self.cfg.gnss.vel_sigma_floor_mps, scale)

    def _gnss_velocity_enu(self, g: GnssFix) -> Optional[np.ndarray]:
        return velocity_enu(g) if self.cfg.gnss.use_velocity else None

    def _gnss_factors(self, g: GnssFix, k: int, scale: float = 1.0, velocity_scale: Optional[float] = 1.0) -> list:
        """GNSS factors on keyframe ``k``, sigmas times ``scale`` (the velocity's also times ``velocity_scale``;
        None: no velocity factor)."""
        v_enu = self._gnss_velocity_enu(g) if velocity_scale is not None else None
        h, v = gnss_sigmas(g, self.cfg)
        return gnss_factors(k, self.frame.lla_to_enu(g.lat_deg, g.lon_deg, g.alt_m),
                            [self._accuracy.sigma_m(h) * scale, v * scale], self._lever, v_enu,
                            None if v_enu is None else self._gnss_velocity_sigma(g, scale * velocity_scale))

    def _absorb_monitor_events(self, t: float, gnss_nis: float = math.inf) -> None:
        """Pass the monitor's events on; a spoof confirmed by the camera, or the GNSS's probation after a
        rejection, restarts the smoother weakly (module doc, "Restarts"); the probation only where the
        estimate's covariance does not cover the GNSS (``gnss_nis``, the fix's against it, above the
        chi-square gate): where it does, the fixes pull it honestly and the restart would only throw away
        the correlations the dead reckoning built between position, attitude and biases."""
        confirmed = any(e["kind"] == "spoof_confirmed" and e.get("by") == "camera" for e in self._monitor.events)
        by_gnss = any(e["kind"] == "spoof_confirmed" and e.get("by") != "camera" for e in self._monitor.events)
        probation = any(e["kind"] == "gnss_probation" for e in self._monitor.events)
        self.events.extend(self._monitor.events)
        self._monitor.events.clear()
        # A carry-off caught by the CUSUM, or by the gate only after some fixes, has been pulling the estimate
        # (a 10 Hz receiver whose velocity follows the fake track pulls it within a second); a jump has not.
        pulled = by_gnss and not self._monitor.jumped and self.mode == "running"
        if pulled and undo_pull(t, self._graph, self._fit, self._monitor, self._estimate(t), self._event):
            return
        if confirmed and self.mode == "running":
            self._graph.restart(t, "GNSS rejected as spoofed: restarting with weak priors on position and velocity",
                                keep_attitude_bias=True)
            self._monitor.estimate_restarted()
        elif probation and self.mode == "running" and gnss_nis <= self._covered_gate:
            self._event(t, "gnss_probation_fused", f"the estimate's covariance covers the GNSS back in probation "
                                                   f"(NIS {gnss_nis:.1f} <= {self._covered_gate:.1f}): fused, no restart")
        elif probation and self.mode == "running":
            self._graph.restart(t, "GNSS back in probation: restarting with weak priors on position and velocity, "
                                   "so that its fixes pull the dead reckoning all the way (the output glides)",
                                keep_attitude_bias=True)


def gnss_fix_usable(g: GnssFix, min_fix_type: int = 3) -> bool:
    """A fix of at least ``min_fix_type`` with a finite position that is not the receiver's 0/0 placeholder."""
    return (g.fix_type >= min_fix_type and math.isfinite(g.lat_deg) and math.isfinite(g.lon_deg)
            and math.isfinite(g.alt_m) and not (g.lat_deg == 0.0 and g.lon_deg == 0.0))


def gnss_factors(k: int, p_enu: np.ndarray, sigmas_hv: list, lever_m: np.ndarray, v_enu: Optional[np.ndarray],
                 sigma_v_mps: Optional[float]) -> list:
    """A GNSS position factor on keyframe ``k`` (``GPSFactorArm`` with a lever arm in the body frame), sigmas
    (h, h, v); and its velocity as a prior on ``V(k)`` (sigmas (s, s, 1.5 s); a huge vertical one when the
    receiver gives no vertical velocity)."""
    sh, sv = sigmas_hv
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([sh, sh, sv]))
    factors = [gtsam.GPSFactorArm(X(k), p_enu, lever_m, noise) if np.any(lever_m != 0) else
               gtsam.GPSFactor(X(k), p_enu, noise)]
    if v_enu is not None:
        s = sigma_v_mps
        su = s * 1.5 if math.isfinite(v_enu[2]) else 1e3
        v = np.array([v_enu[0], v_enu[1], v_enu[2] if math.isfinite(v_enu[2]) else 0.0])
        factors.append(gtsam.PriorFactorVector(V(k), v, gtsam.noiseModel.Diagonal.Sigmas(np.array([s, s, su]))))
    return factors
