"""The FixSource seam: a camera frame and a prior in, an absolute fix with its covariance (or a reason) out.

A fix source registers one :class:`~navfuse.types.CameraFrame` against the
world (orthophoto, terrain model, ...) starting from the estimator's prediction
and answers with a :class:`FixResult`:

- ``fix``: a :class:`~navfuse.types.PoseFix` of the camera position in the
  *world's* ENU frame with a 3x3 covariance (m^2), or None;
- ``reason``: ``"accepted"``, or why there is no fix (one line a person reads);
- ``quality``: the figures the gates looked at (JSON-serialisable);
- ``candidate``: a good registration refused only for disagreeing with the
  prior (integrity evidence, and the pipeline's "two in a row" overrule);
- ``camera_fix``: the 6-DoF camera pose when the source solves it fully.

A source says which views it serves (``suits``); the pipeline asks the
sources in the order the run configuration lists them and takes the first that
does (:func:`choose`). The table of sources is :mod:`navfuse.register.registry`:
a new matcher is one class in one module plus an entry there.

Shared gates (:class:`GateConfig`; a confident wrong fix is the worst outcome):
texture, settled registration, overlap, correlation after the photometric map,
the map's and the DEM's own error floors added to the covariance, and the
Mahalanobis gate against the prior,

    m^2 = (p_fix - p_prior)^T (P_fix + P_prior)^-1 (p_fix - p_prior) > chi2(3, 1 - alpha),

which refuses only gross disagreements (``alpha`` = 1e-6 by default).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, ClassVar, Optional, Protocol

import numpy as np

from navfuse.config import NonNegative, Positive, Probability, Range
from navfuse.geo import R_enu_cam_of_gimbal
from navfuse.stats import chi2_threshold
from navfuse.types import PoseFix


@dataclass
class FixResult:
    t: float
    fix: Optional[PoseFix]
    reason: str
    quality: dict
    candidate: Optional[PoseFix] = None  # a good registration refused only for disagreeing with the prior
    camera_fix: Optional[PoseFix] = None  # the 6-DoF camera pose, when the front end solves it fully


class Refusal(Exception):
    """Raised by a stage of a front end to refuse the fix; the text is the reason (caught into a FixResult)."""


@dataclass
class GateConfig:
    """The gates and error floors every fix source has (each source's config extends it)."""

    min_texture: NonNegative = 0.004  # mean |grad| of the template (intensity per pixel)
    min_overlap: Annotated[float, Range(0.0, 1.0)] = 0.7
    min_ncc: Annotated[float, Range(0.0, 1.0)] = 0.4
    max_last_step_px: Positive = 0.5  # a registration still moving this much (template px) is not settled
    feature_seed: bool = True  # SIFT + MAGSAC when the direct registration does not settle
    min_feature_inliers: Annotated[int, Range(4)] = 15
    map_floor_m: Positive = 1.0  # the map's own georeferencing error (1 sigma, horizontal)
    dem_sigma_m: Positive = 3.0  # the reference DEM's height error (1 sigma)
    prior_gate_alpha: Probability = 1e-6  # Mahalanobis gate against the prior: only a gross disagreement is refused

    @property
    def chi2_gate(self) -> float:
        return chi2_threshold(3, self.prior_gate_alpha)


class FixSource(Protocol):
    """A registration front end (module docstring). ``name`` is its key in the registry and in fixes.csv."""

    name: ClassVar[str]
    cfg: GateConfig

    def suits(self, frame, p_enu: np.ndarray) -> tuple[bool, str]:
        """Whether this source serves ``frame`` seen from ``p_enu`` (world ENU), and why (or why not)."""
        ...

    def register(self, frame, prior_p_enu: np.ndarray, prior_cov_p: Optional[np.ndarray] = None,
                 gate: bool = True) -> FixResult:
        """The fix of ``frame`` from the prior; ``gate=False`` skips the Mahalanobis test (prior in doubt)."""
        ...


def choose(sources: dict, frame, p_enu: np.ndarray) -> tuple[str, str]:
    """``(name, why)`` of the first source (in the dict's order) that suits the view.

    ``why`` is the chosen source's own reason, or, when earlier sources refused,
    the last refusal (what made the choice). The last source takes the frame
    when none suits it.
    """
    why = ""
    for name, src in sources.items():
        ok, reason = src.suits(frame, p_enu)
        if ok:
            return name, reason or why
        why = reason
    return name, why


def R_enu_cam_of(frame) -> np.ndarray:
    """The camera attitude of a frame from its gimbal report (:func:`navfuse.geo.R_enu_cam_of_gimbal`)."""
    return R_enu_cam_of_gimbal(frame.gimbal)


def off_nadir_deg(R_enu_cam: np.ndarray) -> float:
    """Angle between the boresight (camera z) and straight down."""
    return math.degrees(math.acos(float(np.clip(-R_enu_cam[2, 2], -1.0, 1.0))))


def settled(reg, cfg: GateConfig) -> bool:
    """A registration without failure that converged or whose last step was below ``max_last_step_px``."""
    return not reg.reason and (reg.converged or reg.last_step_px < cfg.max_last_step_px)


def with_floors(cov_C: np.ndarray, cfg: GateConfig, q: dict) -> np.ndarray:
    """The camera position's covariance plus the map's (horizontal) and the DEM's (vertical) error floors;
    its horizontal 1-sigma into ``q["sigma_h_m"]``."""
    cov_C = np.array(cov_C, dtype=float)
    cov_C[:2, :2] += np.eye(2) * cfg.map_floor_m ** 2
    cov_C[2, 2] += cfg.dem_sigma_m ** 2
    q["sigma_h_m"] = round(math.sqrt(0.5 * (cov_C[0, 0] + cov_C[1, 1])), 3)
    return cov_C


def gated(t: float, fix: PoseFix, prior_p_enu: np.ndarray, prior_cov_p: Optional[np.ndarray], gate: bool,
          cfg: GateConfig, q: dict, camera_fix: Optional[PoseFix] = None) -> FixResult:
    """The Mahalanobis gate against the prior (module docstring): accepted, or refused with the fix as candidate."""
    if prior_cov_p is not None:
        d = np.asarray(fix.T_enu_body, float) - np.asarray(prior_p_enu, float)
        m2 = float(d @ np.linalg.solve(fix.covariance + prior_cov_p, d))
        q["mahalanobis2"] = round(m2, 3)
        if gate and m2 > cfg.chi2_gate:
            return FixResult(t, None, f"disagrees with the prior (Mahalanobis^2 {m2:.0f})", q, fix, camera_fix)
    return FixResult(t, fix, "accepted", q, camera_fix=camera_fix)


def rejudged(res: FixResult, found: PoseFix, prior_p_enu: np.ndarray, prior_cov_p: Optional[np.ndarray],
             gate: bool, cfg: GateConfig) -> FixResult:
    """``res`` with its registration replaced by ``found`` (moved by a fault, its covariance calibrated), judged
    again against the prior (:func:`gated`)."""
    return gated(res.t, found, prior_p_enu, prior_cov_p, gate, cfg, found.quality, res.camera_fix)


def rescaled(res: FixResult, k: float, prior_p_enu: np.ndarray, prior_cov_p: Optional[np.ndarray], gate: bool,
             cfg: GateConfig) -> FixResult:
    """``res`` with its registration's covariance scaled by ``k`` (a calibration of the source), judged again
    against the prior; as it was when there is no registration or ``k`` is 1."""
    found = res.fix if res.fix is not None else res.candidate
    if found is None or k == 1.0:
        return res
    q = dict(res.quality, sigma_scale=round(float(k), 3))
    grown = PoseFix(found.t, found.T_enu_body, np.asarray(found.covariance, float) * k, found.source, q)
    return rejudged(res, grown, prior_p_enu, prior_cov_p, gate, cfg)
