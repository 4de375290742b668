"""The fixed-lag smoother under the Navigator: keys, factors for a (re)start, updates, marginals, upkeep.

Keyframe ``k`` has ``X(k)`` (``Pose3`` T_enu_body), ``V(k)`` (ENU velocity,
m/s), ``B(k)`` (accelerometer and gyro biases) and, once the log has a
barometer, ``Z(k)`` (the barometer's offset, m). ``IncrementalFixedLagSmoother``
(iSAM2 underneath, QR by default) or ``BatchFixedLagSmoother`` with lag
``lag_s``: keys older than the lag are marginalised, so memory is bounded.

Factors for the next update may be queued (an anchored keyframe waits for the
next update, so the output's path has one update, not two).

Factors may be *marked* with a time (the GNSS's): the smoother keeps their
indices, so that those newer than some time can be taken out again while no
key of theirs is marginalised yet (:meth:`Smoother.marked_since`; a carry-off
caught after it was fused is undone this way, and what is left is the
smoother's own dead reckoning from before it, with every other factor it has).
Only ``IncrementalFixedLagSmoother`` reports the indices of new factors; the
batch smoother keeps no marks.

iSAM2 keeps a null
slot for every factor it marginalises: when the container is mostly empty the
smoother is rebuilt from its live factors (the same information), so update
latency does not creep over hours (measured: +4 % per 5 minutes without it).
"""
from __future__ import annotations

import math
from typing import Optional

import gtsam
import numpy as np

from navfuse.fusion.config import NavigatorConfig
from navfuse.geo import skew


def X(k):
    return gtsam.symbol("x", k)


def V(k):
    return gtsam.symbol("v", k)


def B(k):
    return gtsam.symbol("b", k)


def Z(k):
    return gtsam.symbol("z", k)


def pressure_kpa_for_height(h_m: float) -> float:
    """Inverse of GTSAM BarometricFactor's height model, so the factor sees ``h_m`` exactly.

    ``h = (288.08 (n / 101.29)^(1/5.256) - 273.1 - 15.04) / -0.00649`` (n in kPa). The model ends at 44.4 km
    (the base reaches 0, then a complex power): a height beyond it gets the model's last, tiny pressure, a
    measurement far off that the barometer's gate leaves out.
    """
    return 101.29 * max((h_m * -0.00649 + 273.1 + 15.04) / 288.08, 1e-6) ** 5.256


def prior_graph(k: int, t: float, pose, vel, bias, sig_pose: np.ndarray, sig_vel_mps: float,
                sig_bias: np.ndarray) -> tuple:
    """``(graph, values, stamps)`` starting keyframe ``k`` at ``t``: Gaussian priors on its pose (rotation
    then translation sigmas), velocity and biases at the given values."""
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.PriorFactorPose3(X(k), pose, gtsam.noiseModel.Diagonal.Sigmas(sig_pose)))
    graph.add(gtsam.PriorFactorVector(V(k), vel, gtsam.noiseModel.Isotropic.Sigma(3, sig_vel_mps)))
    graph.add(gtsam.PriorFactorConstantBias(B(k), bias, gtsam.noiseModel.Diagonal.Sigmas(sig_bias)))
    values = gtsam.Values()
    values.insert(X(k), pose)
    values.insert(V(k), vel)
    values.insert(B(k), bias)
    return graph, values, {X(k): t, V(k): t, B(k): t}


def baro_offset_prior(graph, values, stamps, k: int, offset_m: float) -> None:
    """The barometer's offset key on keyframe ``k`` with a broad prior (it absorbs the weather and the
    MSL/ellipsoid difference)."""
    graph.add(gtsam.PriorFactorDouble(Z(k), offset_m, gtsam.noiseModel.Isotropic.Sigma(1, 50.0)))
    values.insert(Z(k), offset_m)
    stamps[Z(k)] = stamps[X(k)]


def nonholonomic_factor(pose_key: int, vel_key: int, sigma_mps: float):
    """``e = S R^T v``, ``S`` picking body y and z: no sideways or vertical motion in the body frame.

    Jacobians (right perturbation ``R Exp(d)``): ``de/dd = S [R^T v]x``, none for the
    translation, ``de/dv = S R^T``.
    """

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


class Smoother:
    """One fixed-lag smoother (a restart makes a new one) and the factors queued for its next update."""

    def __init__(self, cfg: NavigatorConfig, counters: dict):
        self.cfg, self.counters = cfg, counters
        self.sm = self._new()
        self._queued: Optional[tuple] = None  # (graph, values, stamps) waiting for the next update
        self._queued_marks: list[tuple[int, float]] = []  # (position in the queued graph, time) of marked factors
        self._marked: list[tuple[float, int]] = []  # (time, factor index) of the marked factors in the smoother
        self._t_lost = -math.inf  # the newest marked factor marginalised so far
        self._n_pruned = 0  # how many marks were left at the last pruning

    def _new(self):
        c = self.cfg
        if c.smoother.kind == "batch":
            return gtsam.BatchFixedLagSmoother(c.smoother.lag_s, gtsam.LevenbergMarquardtParams())
        params = gtsam.ISAM2Params()
        # QR: a navigation-grade gyro's bias random walk over a short keyframe
        # interval has an information ~1e12 beside position's ~1e2; Cholesky
        # of that normal matrix fails as "indeterminant" where QR does not.
        params.setFactorization(c.smoother.factorization)
        params.setRelinearizeThreshold(c.smoother.relinearize_threshold)
        params.relinearizeSkip = 1
        return gtsam.IncrementalFixedLagSmoother(c.smoother.lag_s, params)

    def discard_queue(self) -> None:
        """Drop what waited for the next update (the smoother is being replaced)."""
        self._queued = None
        self._queued_marks = []

    @property
    def has_queue(self) -> bool:
        return self._queued is not None

    def queue(self, graph, values=None, stamps=None, marks=()) -> None:
        """Factors (and new keys) for the next update; ``marks``: ``(position in graph, time)`` of marked ones."""
        if self._queued is None:
            self._queued = (gtsam.NonlinearFactorGraph(), gtsam.Values(), {})
        qg, qv, qs = self._queued
        self._queued_marks += [(qg.size() + i, t) for i, t in marks]
        qg.push_back(graph)
        if values is not None:
            qv.insert(values)
        qs.update(stamps or {})

    def update(self, graph, values, stamps, iterations: int = 0, marks=(), remove=()) -> None:
        """One update with what was queued first, then ``iterations`` more Gauss-Newton steps. ``marks``:
        ``(position in graph, time)`` of the factors to mark; ``remove``: indices of factors to take out. Raises
        RuntimeError (an indeterminant system...)."""
        marks = list(marks)
        if self._queued is not None:  # what waited goes first, in the same update
            qg, qv, qs = self._queued
            self._queued = None
            marks = self._queued_marks + [(qg.size() + i, t) for i, t in marks]
            self._queued_marks = []
            qg.push_back(graph)
            qv.insert(values)
            graph, values, stamps = qg, qv, {**qs, **stamps}
        self.sm.update(graph, values, stamps, list(remove))
        if remove:
            gone = set(remove)
            self._marked = [m for m in self._marked if m[1] not in gone]
        if marks and hasattr(self.sm, "getISAM2Result"):
            new = self.sm.getISAM2Result().getNewFactorsIndices()
            self._marked += [(t, int(new[i])) for i, t in marks]
            if len(self._marked) > 2 * self._n_pruned + 100:  # the marginalised ones go, now and then
                self._prune()
        for _ in range(iterations):
            self.sm.update()

    def marked_since(self, t_from: float) -> Optional[list[tuple[float, int]]]:
        """``(time, index)`` of the marked factors newer than ``t_from``; None when one of them is marginalised
        already (it can no longer be taken out) or the smoother keeps no marks."""
        if not hasattr(self.sm, "getISAM2Result"):
            return None
        self._prune()
        return None if self._t_lost > t_from else [m for m in self._marked if m[0] > t_from]

    def _prune(self) -> None:
        """Forget the marks of factors marginalised since (their slots are empty), remembering the newest one's time."""
        factors = self.sm.getFactors()
        self._t_lost = max([self._t_lost] + [t for t, i in self._marked if factors.at(i) is None])
        self._marked = [m for m in self._marked if factors.at(m[1]) is not None]
        self._n_pruned = len(self._marked)

    def estimate(self, k: int, has_baro: bool) -> tuple:
        """``(pose, vel, bias, P_pose 6x6, P_vel 3x3, (z, var z) or None)`` of keyframe ``k``."""
        sm = self.sm
        pose, vel = sm.calculateEstimatePose3(X(k)), sm.calculateEstimateVector(V(k))
        bias = sm.calculateEstimateConstantBias(B(k))
        Pp, Pv = self._marginal(X(k)), self._marginal(V(k))
        z = (sm.calculateEstimateDouble(Z(k)), float(self._marginal(Z(k))[0, 0])) if has_baro else None
        return pose, vel, bias, Pp, Pv, z

    def _marginal(self, key) -> np.ndarray:
        sm = self.sm
        if hasattr(sm, "marginalCovariance"):
            return sm.marginalCovariance(key)
        return gtsam.Marginals(sm.getFactors(), sm.calculateEstimate()).marginalCovariance(key)

    def bias_sigma(self, k: int, prior: np.ndarray) -> np.ndarray:
        """1-sigma of B(k) (accelerometer, gyro) from the marginal, at most the a-priori ``prior``."""
        try:
            cov_b = self._marginal(B(k))
        except (RuntimeError, IndexError):
            return prior
        return np.minimum(prior, np.sqrt(np.maximum(np.diag(cov_b), 0.0)))

    def pose_vel(self, k: int):
        """The current estimate of keyframe ``k``'s pose and velocity; None once it is marginalised."""
        try:
            return self.sm.calculateEstimatePose3(X(k)), self.sm.calculateEstimateVector(V(k))
        except (RuntimeError, IndexError):
            return None

    def maybe_rebase(self) -> None:
        """Rebuild from the live factors when the factor container is mostly (75 %) empty slots.

        The new smoother, given the live factors (the marginal
        ``LinearContainerFactor``s included), the current estimate and the same
        time stamps, holds exactly the same information.
        """
        sm = self.sm
        if not hasattr(sm, "getFactors"):
            return
        factors = sm.getFactors()
        if factors.size() < self.cfg.smoother.rebase_min_slots or factors.size() < 4 * max(factors.nrFactors(), 1):
            return
        graph = gtsam.NonlinearFactorGraph()
        moved = {}  # old index -> new: the live factors keep their order
        for i in range(factors.size()):
            f = factors.at(i)
            if f is not None:
                moved[i] = graph.size()
                graph.add(f)
        fresh = self._new()
        fresh.update(graph, sm.calculateEstimate(), dict(sm.timestamps()))
        self.sm = fresh
        self._t_lost = max([self._t_lost] + [t for t, i in self._marked if i not in moved])
        self._marked = [(t, moved[i]) for t, i in self._marked if i in moved]
        self.counters["smoother_rebases"] = self.counters.get("smoother_rebases", 0) + 1


def baro_between(graph, k_prev: int, k: int, dt_s: float, rw_m_rts: float) -> None:
    """The barometer offset's random walk from keyframe ``k_prev`` to ``k``."""
    graph.add(gtsam.BetweenFactorDouble(Z(k_prev), Z(k), 0.0, gtsam.noiseModel.Isotropic.Sigma(
        1, rw_m_rts * math.sqrt(max(dt_s, 1e-3)))))
