"""Absolute pose fixes from a frame registered to a rendering of the terrain model (the 3-D front end).

``RenderFrontEnd.register(frame, prior) -> FixResult``, for the views the
orthophoto front end cannot serve: oblique, or over relief, where one
homography between the frame and the map is wrong.

Render and compare, repeated (``passes``, 3 by default):

1. **Prediction.** The *reference* terrain (the navigator's DEM, textured by
   the orthophoto; never the truth terrain) is rendered at the current pose
   estimate by ``terrain.render``: image, depth and the ENU point of every
   pixel, at ``scale`` of the frame's resolution (a coarse fix needs no more).
   DEM voids and the area outside the map are masked; so are depth edges
   (occlusion boundaries, where a bilinear 3-D point would float in the air).
2. **Registration** of the frame to the prediction: direct (register.ortho,
   L1 with the monotone photometric map, homography, coarse to fine, from the
   identity); on the first pass, when it does not settle, seeded by SIFT +
   MAGSAC. Between two views a few metres apart the homography is a local
   warp: what it cannot absorb (parallax of the relief) shrinks with each pass,
   because each pass renders from the previous pass's pose.
3. **Pose.** A grid of frame pixels is carried into the prediction by the
   homography; the prediction's 3-D points under them are the 2-D/3-D
   correspondences. EPnP inside RANSAC (from the current pose) rejects the
   outliers; the inliers are refined by Gauss-Newton with a weak prior on the
   attitude (``pnp_with_attitude_prior``, ``attitude_sigma_deg``).

The covariance is that of the whitened Gauss-Newton problem (pixel sigma the
larger of the reprojection RMS and the registration's expected error), plus the
floors for the map's and the DEM's own errors, as in the orthophoto front end.

What the navigator receives is the **camera position** (``PoseFix`` with a 3x3
covariance; the camera is at the vehicle). The full camera pose is in
``FixResult.camera_fix`` (a 6-DoF ``PoseFix`` of ``T_enu_cam``, covariance in
gtsam's ``Pose3`` tangent order): the frames give the gimbal's earth-frame
attitude, not its angles relative to the airframe, so the camera's attitude
says nothing the navigator can use about the body's.

Gates (each with a reason): no texture in the map or the frame; the predicted
view shows too little measured, mapped terrain (voids, outside the map, sky);
registration not settled, small overlap, low correlation; too few RANSAC
inliers; a reprojection RMS beyond what the registration explains (relief one
homography cannot follow); attitude far from the prior; Mahalanobis distance to
the prior.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Annotated, Optional

import numpy as np

from navfuse.config import Count, Items, NonNegative, NonNegativeInt, Positive, Range
from navfuse.extras import have, missing_reason
from navfuse.register.base import FixResult, GateConfig, R_enu_cam_of, gated, settled, with_floors
from navfuse.register.features import feature_homography
from navfuse.register.fix import (
    camera_position_covariance,
    frame_gray,
    pnp_with_attitude_prior,
    pose_covariance_T_enu_cam,
)
from navfuse.register.ortho import RegisterConfig, apply_photometric, ncc, register
from navfuse.types import PoseFix

SOURCE = "render"


@dataclass
class RenderFixConfig(GateConfig):
    scale: Annotated[float, Range(0.0, 1.0, lo_open=True)] = 0.5  # prediction and template resolution, fraction of the frame's
    passes: Count = 3  # render-register-PnP passes
    converged_m: Positive = 0.3  # stop early once a pass moves the camera less than this
    min_valid: Annotated[float, Range(0.0, 1.0)] = 0.4  # fraction of the predicted view that is measured, mapped terrain
    # Mean |grad| of the frame (intensity per pixel). Lower than the orthophoto front end's 0.004: after the
    # local contrast normalisation hazy oblique frames at 0.003 still gave fixes within 1.5 m (measured on
    # the mountain flight of tools/bench_render_flight.py); the correlation and reprojection gates stay.
    min_texture: NonNegative = 0.002
    min_overlap: Annotated[float, Range(0.0, 1.0)] = 0.4
    min_ncc: Annotated[float, Range(0.0, 1.0)] = 0.5
    direct_basin_px: Positive = 12.0  # a prior moving the view (3 sigma, template px) beyond this starts with features
    grid: Annotated[tuple, Items(Range(2, 1000), n=2, whole=True)] = (24, 18)  # correspondence grid over the frame
    depth_edge: Positive = 0.15  # a pixel whose 3x3 depth range exceeds this fraction of its depth is an edge
    contrast_sigma_px: NonNegative = 6.0  # local contrast normalisation of both images (0: off)
    template_margin_px: NonNegativeInt = 4  # frame pixels this close to the predicted terrain's border are not used
    ransac_px: Positive = 3.0  # full-resolution pixels
    min_inliers: Annotated[int, Range(4)] = 40
    max_reprojection_px: Positive = 0.5  # full-resolution px; bench seed 0: fixes beyond it were 7-13 m off
    attitude_sigma_deg: Annotated[float, Range(0.0, 180.0, lo_open=True)] = 0.5  # prior on the camera attitude (the gimbal report), 1 sigma
    max_attitude_deg: Annotated[float, Range(0.0, 180.0, lo_open=True)] = 6.0
    reg_sigma_px: Positive = 0.3  # registration error, template pixels
    # Sub-pixel stopping (0.01 px) is ample: the next pass re-renders and registers again.
    register: RegisterConfig = field(default_factory=lambda: RegisterConfig(
        levels=3, max_pixels=10_000, motion="homography", max_iter=(30, 20, 12), tol_px=0.01))
    refine_register: RegisterConfig = field(default_factory=lambda: RegisterConfig(
        levels=2, max_pixels=10_000, motion="homography", max_iter=(12, 10), tol_px=0.01))


def local_contrast(img: np.ndarray, sigma_px: float) -> np.ndarray:
    """``(x - mean) / std`` over a Gaussian window, mapped to [0, 1]: haze and vignetting vary slowly; gone.

    Haze blends the frame towards a colour by depth, vignetting darkens its
    corners: both are smooth over the image, which one global photometric map
    cannot follow; a local normalisation removes them from both images.
    """
    import cv2

    if sigma_px <= 0:
        return img
    x = img.astype(np.float32)
    m = cv2.GaussianBlur(x, (0, 0), sigma_px)
    v = cv2.GaussianBlur(x * x, (0, 0), sigma_px) - m * m
    z = (x - m) / np.sqrt(np.maximum(v, 1e-6) + 1e-4)
    return np.clip(0.5 + z / 6.0, 0.0, 1.0).astype(np.float32)


def scaled_intrinsics(K: np.ndarray, s: float) -> np.ndarray:
    """``K`` of the image resized by ``s`` (pixel centres: ``u_s = s (u + 1/2) - 1/2``)."""
    A = np.array([[s, 0.0, 0.5 * s - 0.5], [0.0, s, 0.5 * s - 0.5], [0.0, 0.0, 1.0]])
    return A @ K


def smooth_depth_mask(depth_m: np.ndarray, valid: np.ndarray, rel: float) -> np.ndarray:
    """Valid pixels whose 3x3 neighbourhood is valid and free of depth edges (``(max - min) / d < rel``)."""
    import cv2

    d = np.where(valid, depth_m, np.nan).astype(np.float32)
    k = np.ones((3, 3), np.uint8)
    big = np.where(np.isfinite(d), d, np.float32(1e9))
    small = np.where(np.isfinite(d), d, np.float32(-1e9))
    dmax, dmin = cv2.dilate(big, k), cv2.erode(small, k)
    ok = cv2.erode(valid.astype(np.uint8), k) > 0
    with np.errstate(invalid="ignore"):
        return ok & ((dmax - dmin) < rel * np.abs(d))


@dataclass
class PnpSolution:
    R_enu_cam: Optional[np.ndarray]
    p_enu: Optional[np.ndarray]
    inliers: int
    rms_px: float = math.nan
    rvec: Optional[np.ndarray] = None  # OpenCV camera-from-world, about ``origin``
    tvec: Optional[np.ndarray] = None
    cov_x: Optional[np.ndarray] = None  # 6x6 of (rvec, tvec)
    origin: Optional[np.ndarray] = None


def pnp_pose(X_enu: np.ndarray, uv: np.ndarray, K: np.ndarray, R_start: np.ndarray, p_start: np.ndarray,
             R_prior: np.ndarray, attitude_sigma_rad: float, sigma_px: float, ransac_px: float) -> PnpSolution:
    """Camera pose from 2-D/3-D correspondences: EPnP in RANSAC from a start pose, then MAP refinement.

    The points are taken about their centroid (``origin``) for conditioning;
    the refinement (``pnp_with_attitude_prior``) holds the attitude near
    ``R_prior`` with ``attitude_sigma_rad``, over the RANSAC inliers.
    """
    import cv2

    origin = X_enu.mean(axis=0).astype(float)
    obj = (X_enu - origin).astype(np.float64)
    img = np.asarray(uv, np.float64)
    rvec_c = cv2.Rodrigues(R_start.T)[0]
    tvec_c = (-R_start.T @ (p_start - origin)).reshape(3, 1)
    ok, rv, tv, inl = cv2.solvePnPRansac(obj, img, K, None, rvec_c.copy(), tvec_c.copy(), useExtrinsicGuess=True,
                                         iterationsCount=200, reprojectionError=ransac_px, confidence=0.999,
                                         flags=cv2.SOLVEPNP_EPNP)
    if not ok or inl is None:
        return PnpSolution(None, None, 0)
    inl = inl.ravel()
    rvec0 = cv2.Rodrigues(R_prior.T)[0].ravel()
    rvec, tvec, cov_x, rms = pnp_with_attitude_prior(obj[inl], img[inl], K, rvec0, tv.ravel(), attitude_sigma_rad,
                                                     sigma_px, rvec_start=rv.ravel())
    if rvec is None:
        return PnpSolution(None, None, len(inl))
    R = cv2.Rodrigues(rvec)[0].T
    return PnpSolution(R, -R @ tvec + origin, len(inl), rms, rvec, tvec, cov_x, origin)


def _correspondences(uv_s: np.ndarray, H: np.ndarray, r, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """2-D/3-D: frame grid -> prediction pixel (through ``H``) -> the prediction's ENU point there; and which
    of them lie inside the prediction, on measured terrain away from depth edges."""
    import cv2

    hs, ws = mask.shape
    xy = cv2.perspectiveTransform(uv_s[None], H)[0].astype(np.float32)
    pts = r.points_enu().astype(np.float32)
    X = cv2.remap(pts, xy[:, 0], xy[:, 1], cv2.INTER_LINEAR, borderValue=(np.nan,) * 3).reshape(-1, 3)
    xi, yi = np.round(xy[:, 0]).astype(int), np.round(xy[:, 1]).astype(int)
    inside = (xi >= 0) & (xi < ws) & (yi >= 0) & (yi < hs)
    use = inside & np.isfinite(X).all(axis=1)
    use[inside] &= mask[yi[inside], xi[inside]]
    return X, use


class RenderFrontEnd:
    """Registers frames to renderings of the world's reference terrain; never uses the truth terrain."""

    name = SOURCE

    def __init__(self, world, cfg: Optional[RenderFixConfig] = None):
        self.world = world
        self.cfg = cfg or RenderFixConfig()

    @property
    def renderer(self):
        return self.world.reference_renderer  # built at the first use (Open3D, the vision extra)

    def suits(self, frame, p_enu: np.ndarray) -> tuple[bool, str]:
        """Any view: rendering the terrain model follows obliquity and relief alike; not without Open3D."""
        if not have("open3d"):
            return False, missing_reason("open3d", "the rendering front end")
        return True, ""

    def register(self, frame, prior_p_enu: np.ndarray, prior_cov_p: Optional[np.ndarray] = None,
                 gate: bool = True, R_enu_cam_prior: Optional[np.ndarray] = None) -> FixResult:
        """``R_enu_cam_prior`` defaults to the frame's gimbal attitude; ``gate=False`` skips the Mahalanobis test."""
        import cv2

        cfg = self.cfg
        q: dict = {}
        if not have("open3d"):
            return FixResult(frame.t, None, missing_reason("open3d", "the rendering front end"), q)
        if self.renderer.ortho is None:
            return FixResult(frame.t, None, "no orthophoto: shaded relief cannot be registered", q)
        K, width, height = frame.intrinsics.K, frame.intrinsics.width, frame.intrinsics.height
        R0 = R_enu_cam_of(frame) if R_enu_cam_prior is None else np.asarray(R_enu_cam_prior, float)
        img = frame_gray(frame)
        if img is None:
            return FixResult(frame.t, None, f"cannot read the frame {frame.path}", q)
        ws, hs = int(round(width * cfg.scale)), int(round(height * cfg.scale))
        Ks = scaled_intrinsics(K, ws / width)
        T0 = cv2.resize(img, (ws, hs), interpolation=cv2.INTER_AREA)
        T = local_contrast(T0, cfg.contrast_sigma_px)
        gx, gy = cv2.Sobel(T0, cv2.CV_32F, 1, 0, ksize=3, scale=0.125), cv2.Sobel(T0, cv2.CV_32F, 0, 1, ksize=3, scale=0.125)
        q["texture"] = round(float(np.mean(np.hypot(gx, gy))), 5)
        if q["texture"] < cfg.min_texture:
            return FixResult(frame.t, None, "too little texture in the frame", q)
        gu, gv = np.meshgrid(np.linspace(0.04, 0.96, cfg.grid[0]) * (ws - 1),
                             np.linspace(0.04, 0.96, cfg.grid[1]) * (hs - 1))
        uv_s = np.stack([gu.ravel(), gv.ravel()], axis=1)
        uv_full = (uv_s + 0.5) * (width / ws) - 0.5
        p_cur, R_cur = np.asarray(prior_p_enu, float), R0
        q["passes"] = 0
        ms = q["ms"] = {"render": 0.0, "renders": 0, "register": 0.0, "pnp": 0.0}
        for k in range(cfg.passes):
            t0 = time.perf_counter()
            r = self.renderer.render(R_cur, p_cur, Ks, ws, hs)
            t1 = time.perf_counter()
            ms["render"] += (t1 - t0) * 1e3
            ms["renders"] += 1
            q["valid"] = round(float(r.valid.mean()), 3)
            if q["valid"] < cfg.min_valid:
                return FixResult(frame.t, None, "the predicted view shows too little measured, mapped terrain "
                                                 "(DEM void, outside the map or sky)", q)
            mask = smooth_depth_mask(r.depth_m, r.valid, cfg.depth_edge)
            I = local_contrast(cv2.cvtColor(r.rgb, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0,
                               cfg.contrast_sigma_px)
            # Pass 1 starts from the identity (a tight prior) or from features (beyond the direct basin:
            # tens of pixels, with parallax), and tries the other when the first fails; later passes
            # start at the identity (the pose is within metres by then).
            starts = ["identity"]
            if k == 0 and cfg.feature_seed:
                starts = ["identity", "features"] if self._prior_is_tight(prior_cov_p, r, Ks) else \
                    ["features", "identity"]
            for start in starts:
                reg, why = self._register_once(T, I, r.valid, mask, start, cfg.register if k == 0
                                               else cfg.refine_register, q)
                if not why:
                    break
            ms["register"] += (time.perf_counter() - t1) * 1e3
            if why:
                return FixResult(frame.t, None, why, q)
            t2 = time.perf_counter()
            X, use = _correspondences(uv_s, reg.H, r, mask)
            if use.sum() < cfg.min_inliers:
                return FixResult(frame.t, None, f"only {use.sum()} correspondences on measured terrain", q)
            sol = pnp_pose(X[use], uv_full[use], K, R_cur, p_cur, R0, math.radians(cfg.attitude_sigma_deg),
                           cfg.reg_sigma_px * width / ws, cfg.ransac_px)
            q["inliers"] = sol.inliers
            if sol.inliers < cfg.min_inliers:
                return FixResult(frame.t, None, f"only {sol.inliers} PnP inliers", q)
            if sol.rvec is None:
                return FixResult(frame.t, None, "PnP failed", q)
            ms["pnp"] += (time.perf_counter() - t2) * 1e3
            step = float(np.linalg.norm(sol.p_enu - p_cur))
            p_cur, R_cur = sol.p_enu, sol.R_enu_cam
            q["passes"] = k + 1
            if step < cfg.converged_m:
                break
        q["ms"] = {k: round(v, 2) for k, v in ms.items()}
        return self._judge(frame, sol, R0, prior_p_enu, prior_cov_p, gate, q)

    def _judge(self, frame, sol: "PnpSolution", R0: np.ndarray, prior_p_enu: np.ndarray,
               prior_cov_p: Optional[np.ndarray], gate: bool, q: dict) -> FixResult:
        """The last pass's pose through the reprojection and attitude gates, with its covariance."""
        cfg = self.cfg
        q["reprojection_rms_px"] = round(sol.rms_px, 4)
        if sol.rms_px > cfg.max_reprojection_px:
            # Relief the homography between the frame and the prediction cannot follow (a steep valley
            # seen from close): the pose it gives is biased, and its covariance does not know it.
            return FixResult(frame.t, None, f"reprojection RMS {sol.rms_px:.1f} px: more relief than one warp "
                                             f"follows", q)
        dR = R0.T @ sol.R_enu_cam
        att = math.degrees(math.acos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))
        q["attitude_vs_prior_deg"] = round(att, 3)
        if att > cfg.max_attitude_deg:
            return FixResult(frame.t, None, f"attitude {att:.1f} deg from the prior's", q)
        cov_C = with_floors(camera_position_covariance(sol.cov_x, sol.R_enu_cam.T, sol.tvec), cfg, q)
        T_enu_cam, cov_T = pose_covariance_T_enu_cam(sol.rvec, sol.tvec, sol.cov_x, sol.origin)
        camera_fix = PoseFix(frame.t, T_enu_cam, cov_T, SOURCE, q)
        return gated(frame.t, PoseFix(frame.t, sol.p_enu, cov_C, SOURCE, q), prior_p_enu, prior_cov_p, gate, cfg,
                     q, camera_fix)

    def _prior_is_tight(self, prior_cov_p: Optional[np.ndarray], r, Ks: np.ndarray) -> bool:
        """True when 3 sigma of the prior position moves the view by less than ``direct_basin_px``."""
        if prior_cov_p is None:
            return False
        depth = float(np.nanmedian(r.depth_m[r.valid])) if r.valid.any() else math.inf
        sigma_m = math.sqrt(float(np.trace(prior_cov_p)))
        return 3.0 * sigma_m / depth * Ks[0, 0] + 3.0 * math.radians(self.cfg.attitude_sigma_deg) * Ks[0, 0] \
            < self.cfg.direct_basin_px

    def _register_once(self, T, I, valid, mask, start: str, rcfg: RegisterConfig, q: dict):
        """``(Registration, "")`` when the frame registers to the prediction from ``start``, else ``(reg, reason)``."""
        import cv2

        cfg = self.cfg
        hs, ws = T.shape
        H_start = np.eye(3)
        if start == "features":
            H_seed, inliers = feature_homography(T, np.where(mask, I, 0).astype(np.float32), "sift")
            q["feature_inliers"] = inliers
            if H_seed is None or inliers < cfg.min_feature_inliers:
                return None, f"only {inliers} feature matches with the prediction"
            H_start = H_seed
        q["start"] = start
        # Only the part of the frame the prediction says shows mapped terrain (not the sky, not
        # beyond the map): at coarse levels a bright sky next to masked pixels drags the warp away.
        tmask = cv2.warpPerspective(valid.astype(np.uint8), H_start, (ws, hs),
                                    flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP)
        tmask = cv2.erode(tmask, np.ones((2 * cfg.template_margin_px + 1,) * 2, np.uint8)) > 0
        reg = register(T, I, H_start, template_mask=tmask, image_mask=mask, cfg=rcfg)
        q["overlap"] = round(reg.overlap, 3)
        q.setdefault("registration_iterations", []).append(reg.iterations)
        if reg.reason:
            return reg, f"registration failed: {reg.reason}"
        if not settled(reg, cfg):
            return reg, "registration did not converge"
        if reg.overlap < cfg.min_overlap:
            return reg, f"overlap {reg.overlap:.2f} too small"
        Iw = cv2.warpPerspective(I, reg.H, (ws, hs), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
        okw = tmask & (cv2.warpPerspective(mask.astype(np.uint8), reg.H, (ws, hs),
                                           flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP) > 0)
        q["ncc"] = round(ncc(apply_photometric(reg.phi, Iw[okw]), T[okw]), 3) if okw.sum() > 100 else 0.0
        if q["ncc"] < cfg.min_ncc:
            return reg, f"correlation {q['ncc']:.2f} after the photometric map is too low"
        return reg, ""
