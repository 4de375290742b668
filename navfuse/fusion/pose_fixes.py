"""Pose fixes in the smoother: their factors, and the late ones (a fix registered after its frame's time).

A fix is a Huber-robust ``PriorFactorPose3`` (6-DoF) or ``GPSFactor`` (position
only) on the keyframe of its frame's time. A late fix goes onto the keyframe
kept at that time (:meth:`LateFixes.anchor`, :meth:`LateFixes.fuse_late`), or,
when that keyframe has left the smoother, onto the newest, moved by the
predicted motion since and its covariance grown (:func:`moved_fix`).
"""
from __future__ import annotations

import math
from dataclasses import replace
from typing import Optional

import gtsam
import numpy as np

from navfuse.fusion.smoother import X
from navfuse.stats import nis as nis_of
from navfuse.types import GnssState, NavSolution, PoseFix


class LateFixes:
    """The Navigator's late pose fixes (a mixin: it uses the Navigator's graph, propagator and monitor)."""

    def anchor(self, t: float) -> Optional[tuple]:
        """A keyframe at ``t`` (now, or the newest) for a fix that will come later: a handle for :meth:`fuse_late`.

        The fix belongs to the state at the frame's time, which this keyframe
        holds in the smoothing window until then; it goes into the smoother with
        the next update (no update of its own on the output's path). None when
        not running.
        """
        if self.mode != "running" or self._last_imu is None or t < self._graph.kf.t - 1e-9:
            return None
        return self._graph.anchor(t, (self._last_imu[1], self._last_imu[2]))

    def fuse_late(self, fix: PoseFix, handle: Optional[tuple], prior: Optional[NavSolution]) -> bool:
        """Fuse ``fix`` (taken at ``handle``'s keyframe, ``prior`` the prediction then) into the smoother now.

        The factor goes on the anchored keyframe: with the next GNSS update
        when the GNSS is trusted and updating (within 0.5 s), else in an update
        now (waiting for a keyframe at 1 Hz costs accuracy without GNSS). If
        that keyframe has left the smoother (a restart, or older than the lag),
        the fix is moved by the predicted motion since (``p_kf - prior.p``) onto
        the newest keyframe, its covariance grown by the velocity's over that
        time. Returns whether it was taken.
        """
        if self.mode != "running" or prior is None or handle is None:
            self.counters["pose_fix_late_dropped"] += 1
            return False
        self.observe_fix(fix)
        cov = np.asarray(fix.covariance)
        if cov.shape == (3, 3):  # its innovation against the prediction the registration started from
            self.innovations.append((fix.t, fix.source, nis_against(prior, fix_position(fix), cov, slice(0, 3)),
                                     3, True))
        k = handle[1]
        if self.mode != "running":  # the monitor's verdict on the fix restarted nothing usable
            self.counters["pose_fix_late_dropped"] += 1
            return False
        if self._graph.holds(handle):
            make = self._pose_fix_factors(fix)
        else:
            k, make = self._graph.kf.k, self._moved_fix(fix, prior)
            self.counters["pose_fix_late_moved"] += make is not None
        if make is None:
            return False
        if self.gnss_state == GnssState.TRUSTED and self._prop.t_integrated - self._t_last_gnss_kf < 0.5:
            self._graph.queue(make(k))  # a GNSS update is due within its interval: ride on it
        else:
            self._measurement_at(self._prop.t_integrated, lambda _newest: make(k))  # on keyframe k, now
        self._accuracy.interrupt()  # the next GNSS fix-to-fix step is not the IMU's alone
        self._carried_after(fix, prior)
        return True

    def _carried_after(self, fix: PoseFix, prior: Optional[NavSolution]) -> None:
        """The GNSS error the estimate carries after ``fix`` (independent of the GNSS) pulled it from ``prior``
        (:mod:`navfuse.fusion.gnss_error`)."""
        if prior is None:
            return
        inherited = self._inherited.at(prior.t)
        P_graph = float(np.mean(np.diag(prior.covariance)[3:5])) - inherited
        R_fused = float(np.mean(np.diag(position_covariance(fix))[:2])) * fix.fusion_scale
        self._inherited.fix_fused(fix.t, max(P_graph, 0.0), R_fused)

    def _moved_fix(self, fix: PoseFix, prior: NavSolution):
        """The factors of a late fix moved onto the newest keyframe (:func:`moved_fix`)."""
        return self._pose_fix_factors(*moved_fix(fix, self._graph.kf, prior))


def moved_fix(fix: PoseFix, kf, prior: NavSolution) -> tuple:
    """``(fix, shift_enu)``: a late fix for keyframe ``kf`` instead of its own, moved by the motion predicted
    since its frame (``p_kf - prior.p``), its covariance grown by the velocity's over that time."""
    cov = np.asarray(fix.covariance)
    dt = abs(kf.t - fix.t)
    Pv = kf.P[6:9, 6:9] * dt * dt
    if cov.shape != (3, 3):  # a Pose3 fix's translation block is in its body frame
        R = fix.T_enu_body.rotation().matrix()
        Pv = pad6(R.T @ Pv @ R)
    grown = replace(fix, covariance=cov + Pv)
    return grown, np.asarray(kf.state.position()) - prior.p_enu



def pose_fix_factors(fix: PoseFix, huber_k: float, shift_enu=None):
    """``k -> [factor]`` of a fix, its covariance times its ``fusion_scale``, Huber-robust (a fix far from a
    drifted estimate still pulls: not a redescending kernel); None when its covariance is malformed.

    Position-only (3x3 covariance of the ENU position): a ``GPSFactor``; 6-DoF: a
    ``PriorFactorPose3``. ``shift_enu``: moved by this much (m), for a fix fused
    at a later keyframe.
    """
    cov = np.asarray(fix.covariance, dtype=float) * fix.fusion_scale
    if cov.shape not in ((6, 6), (3, 3)) or not np.all(np.isfinite(cov)):
        return None
    noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(huber_k),
                                           gtsam.noiseModel.Gaussian.Covariance(cov))
    shift = np.zeros(3) if shift_enu is None else np.asarray(shift_enu, float)
    if cov.shape == (3, 3):
        p = fix_position(fix) + shift
        return lambda k: [gtsam.GPSFactor(X(k), p, noise)]
    T = fix.T_enu_body if shift_enu is None else \
        gtsam.Pose3(fix.T_enu_body.rotation(), np.asarray(fix.T_enu_body.translation()) + shift)
    return lambda k: [gtsam.PriorFactorPose3(X(k), T, noise)]


def position_covariance(fix: PoseFix) -> np.ndarray:
    """A fix's 3x3 ENU position covariance (a Pose3 fix's translation block is in its body frame)."""
    cov = np.asarray(fix.covariance, float)
    if cov.shape == (3, 3):
        return cov
    R = fix.T_enu_body.rotation().matrix()
    return R @ cov[3:6, 3:6] @ R.T


def fix_position(fix: PoseFix) -> np.ndarray:
    """A fix's ENU position: a Pose3's translation, or the position vector of a position-only fix."""
    T = fix.T_enu_body
    return np.asarray(T.translation()) if hasattr(T, "translation") else np.asarray(T, dtype=float)


def nis_against(sol: NavSolution, p_meas: np.ndarray, R_meas: np.ndarray, dims: slice) -> float:
    """``nu^T (P_pred + R)^-1 nu`` of a position measurement against the prediction ``sol``."""
    nu = (np.asarray(p_meas, float) - sol.p_enu)[dims]
    S = sol.covariance[3:6, 3:6][dims, dims] + np.asarray(R_meas, float)
    v = nis_of(nu, S)
    return v if math.isfinite(v) else math.nan


def pad6(P_pos: np.ndarray) -> np.ndarray:
    """A 3x3 position covariance in a 6x6 ``(rotation, translation)`` block, as Pose3 factors order them."""
    P = np.zeros((6, 6))
    P[3:6, 3:6] = P_pos
    return P
