"""Absolute position fixes from a frame registered to the orthophoto (the 2D front end).

``OrthoFrontEnd.register(frame, prior) -> FixResult`` (a ``PoseFix`` or None
with a reason, and quality figures either way):

1. **Prediction.** The camera attitude is the gimbal's (``R_enu_cam =
   R_ENU_NED R_ned_gimbal R_SENSOR_CV``), its position the prior's. Rays of a
   grid of frame pixels meet the *reference* DEM (terrain.los): their map
   pixels give the predicted homography frame -> map (least squares).
2. **Registration.** The frame, reduced to about the map's ground resolution,
   is registered to a crop of the map around the predicted footprint
   (register.ortho: L1, monotone photometric map, coarse to fine).
3. **Pose.** A grid of frame pixels is carried to the map by the registered
   homography, to 3-D by the reference DEM's heights, and the camera pose
   solved by PnP (SQPnP, then Levenberg-Marquardt). The fix is the camera
   position (the camera is at the vehicle: no lever arm). The PnP carries the
   gimbal's attitude as a prior (``pnp_with_attitude_prior``): over flat ground
   tilt and shift are nearly interchangeable. The covariance is that of the
   whitened Gauss-Newton problem (``sigma_px`` the larger of the reprojection
   RMS and the registration's expected error, ``reg_sigma_map_px`` map pixels
   seen in the frame), attitude marginalised, plus floors for the map's and
   the DEM's own errors.
4. **Gates** (a confident wrong fix is the worst outcome): the view is not
   nadir enough or misses the ground; too little texture; registration not
   converged, small overlap, low correlation after the photometric map;
   a registration that is not a stable minimum (restarted a few pixels off, it
   does not come back: :func:`navfuse.register.ortho.restart_spread`; on
   simulated Turku frames every fix that failed it was 0.6-15 m wrong, every
   one that passed within 0.1 m); implausible scale change against the
   prediction; a homography no camera over this terrain makes (the PnP's
   reprojection RMS); PnP attitude far from the gimbal's; Mahalanobis distance
   to the prior (:func:`navfuse.register.base.gated`).

It serves near-nadir views over gentle ground (``suits``): the reference
terrain's height spread (standard deviation) under the view, within one height
above ground of the nadir point, at most ``max_relief_ratio`` of that height;
beyond it, relief displacement (``dh r / H``) breaks the single homography
between frame and map.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Annotated, Optional

import numpy as np

from navfuse.config import NonNegative, Positive, Range
from navfuse.io.frames import load_image
from navfuse.register.base import (
    FixResult,
    GateConfig,
    R_enu_cam_of,
    Refusal,
    gated,
    off_nadir_deg,
    settled,
    with_floors,
)
from navfuse.register.features import feature_homography
from navfuse.register.ortho import (
    Pyramids,
    RegisterConfig,
    apply_photometric,
    ncc,
    register_pyramids,
    restart_spread,
)
from navfuse.terrain.los import ray_terrain
from navfuse.types import PoseFix

SOURCE = "ortho"


@dataclass
class FixConfig(GateConfig):
    suits_max_off_nadir_deg: Annotated[float, Range(0.0, 90.0)] = 30.0  # the views this front end is chosen for (``suits``) ...
    suits_max_relief_ratio: NonNegative = 0.02  # ... and the relief it is chosen over
    max_off_nadir_deg: Annotated[float, Range(0.0, 90.0)] = 35.0  # beyond this a view it was given is refused
    max_scale_change: Positive = 0.25  # registered vs predicted footprint size
    max_attitude_deg: Annotated[float, Range(0.0, 180.0, lo_open=True)] = 3.0
    max_reprojection_px: Positive = 8.0  # a gross failure (water: 18-37 px); relief gives up to 4 px, in the sigma
    # The basin test: restarts this fraction of the template's width off must end within basin_tol_px of it.
    basin_shift: Annotated[float, Range(0.0, 1.0)] = 0.03
    basin_tol_px: Positive = 0.5
    gimbal_sigma_deg: Annotated[float, Range(0.0, 180.0, lo_open=True)] = 0.5  # the prior on the camera attitude from the gimbal's report
    reg_sigma_map_px: Positive = 0.3
    template_min_side: Annotated[int, Range(8)] = 96
    search_margin: NonNegative = 0.5  # map crop: the footprint's box grown by this fraction ...
    search_sigmas: NonNegative = 3.0  # ... and by this many prior sigmas
    # Nadir with the gimbal's attitude: a position error moves and scales the image (a similarity);
    # the full homography's perspective terms are poorly held by a small, low-texture footprint.
    register: RegisterConfig = field(default_factory=lambda: RegisterConfig(levels=4, max_pixels=40_000,
                                                                            motion="similarity"))


def frame_gray(frame) -> Optional[np.ndarray]:
    """The frame as float32 gray in [0, 1] (in memory, from its file or its video); None if unreadable."""
    img = load_image(frame, color=False)
    return None if img is None else img.astype(np.float32) / 255.0


class OrthoFrontEnd:
    """Registers frames to the world's orthophoto with its reference DEM; never uses the truth terrain."""

    name = SOURCE

    def __init__(self, world, cfg: Optional[FixConfig] = None):
        self.world = world
        self.cfg = cfg or FixConfig()
        self.map_gray = world.ortho.gray().astype(np.float32)
        self.map_valid = world.ortho.valid
        self.gsd_m = float(np.mean(world.ortho.grid.metres_per_pixel()))

    def suits(self, frame, p_enu: np.ndarray) -> tuple[bool, str]:
        """Near nadir over gentle ground (the module docstring), with the reason either way."""
        off_nadir = off_nadir_deg(R_enu_cam_of(frame))
        if off_nadir > self.cfg.suits_max_off_nadir_deg:
            return False, f"oblique ({off_nadir:.0f} deg off nadir)"
        world = self.world
        h0 = float(world.height_reference(p_enu[0], p_enu[1]))
        agl = max(p_enu[2] - h0, 1.0)
        g = np.linspace(-agl, agl, 5)
        ge, gn = np.meshgrid(p_enu[0] + g, p_enu[1] + g)
        ratio = float(np.std(world.height_reference(ge, gn))) / agl
        if ratio > self.cfg.suits_max_relief_ratio:
            return False, f"relief {100 * ratio:.1f} % of the height above ground"
        return True, f"nadir over gentle ground ({100 * ratio:.1f} % relief)"

    # -- geometry helpers --------------------------------------------------------------------------
    def _map_px(self, p_enu: np.ndarray) -> np.ndarray:
        lat, lon, _ = self.world.frame.enu_to_lla(p_enu)
        c, r = self.world.ortho.grid.colrow(lat, lon)
        return np.stack([c, r], axis=-1)

    def _enu_of_map_px(self, px: np.ndarray) -> np.ndarray:
        lat, lon = self.world.ortho.grid.latlon(px[:, 0], px[:, 1])
        h = self.world.dem_reference.height(lat, lon)
        return self.world.frame.lla_to_enu(lat, lon, h)

    def register(self, frame, prior_p_enu: np.ndarray, prior_cov_p: Optional[np.ndarray] = None,
                 gate: bool = True) -> FixResult:
        """``gate=False`` skips the Mahalanobis test (when the prior itself is in doubt: GNSS suspect)."""
        q: dict = {}
        try:
            view = self._predict(frame, prior_p_enu, q)
            tpl = self._template(frame, view, prior_cov_p, q)
            H_frame_map = self._register(tpl, q)
            return self._pose(frame, view, H_frame_map, prior_p_enu, prior_cov_p, gate, q)
        except Refusal as r:
            return FixResult(frame.t, None, str(r), q)

    def _predict(self, frame, prior_p_enu: np.ndarray, q: dict) -> SimpleNamespace:
        """1. The predicted footprint: frame-grid rays on the reference DEM, their map pixels, the homography."""
        import cv2

        K, width, height = frame.intrinsics.K, frame.intrinsics.width, frame.intrinsics.height
        R_enu_cam = R_enu_cam_of(frame)
        off_nadir = off_nadir_deg(R_enu_cam)
        q["off_nadir_deg"] = round(off_nadir, 2)
        if off_nadir > self.cfg.max_off_nadir_deg:
            raise Refusal(f"view {off_nadir:.0f} deg off nadir (the rendering front end's case)")
        gu, gv = np.meshgrid(np.linspace(0.05, 0.95, 6) * (width - 1), np.linspace(0.05, 0.95, 5) * (height - 1))
        uv = np.stack([gu.ravel(), gv.ravel()], axis=1)
        rays_cam = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(uv))], 1)
        ground = ray_terrain(self.world.frame, self.world.dem_reference, prior_p_enu, rays_cam @ R_enu_cam.T)
        if not np.isfinite(ground).all():
            raise Refusal("part of the view misses the terrain model")
        map_pts = self._map_px(ground)
        H_pred, _ = cv2.findHomography(uv, map_pts, 0)
        if H_pred is None:
            raise Refusal("no predicted homography (degenerate footprint)")
        return SimpleNamespace(K=K, width=width, height=height, R_enu_cam=R_enu_cam, ground=ground, map_pts=map_pts,
                               H_pred=H_pred)

    def _template(self, frame, view: SimpleNamespace, prior_cov_p: Optional[np.ndarray], q: dict) -> SimpleNamespace:
        """2. The frame reduced to about the map's resolution, and the map crop around the predicted footprint
        (grown by the prior's sigmas)."""
        import cv2

        cfg, width, height, map_pts = self.cfg, view.width, view.height, view.map_pts
        footprint_m = np.linalg.norm(view.ground[0] - view.ground[5])  # across the top row of the grid
        frame_gsd = footprint_m / (0.9 * (width - 1))
        scale = template_scale(frame_gsd, self.gsd_m, cfg.template_min_side, width, height)
        tw, th = int(round(width * scale)), int(round(height * scale))
        img = frame_gray(frame)
        if img is None:
            raise Refusal(f"cannot read the frame {frame.path}")
        T = cv2.resize(img, (tw, th), interpolation=cv2.INTER_AREA)
        gx, gy = cv2.Sobel(T, cv2.CV_32F, 1, 0, ksize=3, scale=0.125), cv2.Sobel(T, cv2.CV_32F, 0, 1, ksize=3, scale=0.125)
        q["texture"] = round(float(np.mean(np.hypot(gx, gy))), 5)
        if q["texture"] < cfg.min_texture:
            raise Refusal("too little texture in the frame")
        sx, sy = width / tw, height / th
        S_inv = np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5], [0, 0, 1.0]])  # template px -> frame px
        sigma_px = 0.0 if prior_cov_p is None else math.sqrt(max(float(np.trace(prior_cov_p[:2, :2])) / 2, 0.0))
        margin = cfg.search_margin * np.ptp(map_pts, axis=0) + cfg.search_sigmas * sigma_px / self.gsd_m + 8
        lo = np.floor(map_pts.min(axis=0) - margin).astype(int)
        hi = np.ceil(map_pts.max(axis=0) + margin).astype(int)
        mh, mw = self.map_gray.shape
        lo, hi = np.maximum(lo, 0), np.minimum(hi, [mw - 1, mh - 1])
        if np.any(hi - lo < 16):
            raise Refusal("the predicted footprint is outside the map")
        shift = np.array([[1, 0, -lo[0]], [0, 1, -lo[1]], [0, 0, 1.0]])
        return SimpleNamespace(T=T, S_inv=S_inv, shift=shift, H0=shift @ view.H_pred @ S_inv,
                               crop=self.map_gray[lo[1]:hi[1] + 1, lo[0]:hi[0] + 1],
                               crop_valid=self.map_valid[lo[1]:hi[1] + 1, lo[0]:hi[0] + 1])

    def _register(self, tpl: SimpleNamespace, q: dict) -> np.ndarray:
        """The direct registration of the template to the crop (seeded by features when it does not settle),
        gated; the homography frame px -> map px."""
        import cv2

        cfg, T, crop, crop_valid = self.cfg, tpl.T, tpl.crop, tpl.crop_valid
        th, tw = T.shape
        rc = cfg.register
        levels = max(1, min(rc.levels, int(math.floor(math.log2(min(tw, th) / 20.0))) + 1))
        reg_cfg = RegisterConfig(**{**rc.__dict__, "levels": levels})
        pyr = Pyramids(T, crop, image_mask=crop_valid, cfg=reg_cfg)
        reg = register_pyramids(pyr, tpl.H0, reg_cfg)
        if cfg.feature_seed and not settled(reg, cfg):
            # Beyond the direct basin (a prior far off): seed with features, then refine directly.
            H_seed, inliers = feature_homography(T, crop, "sift")
            q["feature_inliers"] = inliers
            if H_seed is not None and inliers >= cfg.min_feature_inliers:
                reg = register_pyramids(pyr, H_seed, reg_cfg)
                q["seeded"] = True
        q.update(registration_iterations=reg.iterations, overlap=round(reg.overlap, 3),
                 residual=round(reg.residual_scale, 4) if np.isfinite(reg.residual_scale) else None)
        if reg.reason:
            raise Refusal(f"registration failed: {reg.reason}")
        q["last_step_px"] = round(reg.last_step_px, 4) if np.isfinite(reg.last_step_px) else None
        if not settled(reg, cfg):
            raise Refusal("registration did not converge")
        if reg.overlap < cfg.min_overlap:
            raise Refusal(f"overlap {reg.overlap:.2f} too small")
        Iw = cv2.warpPerspective(crop, reg.H, (tw, th), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
        corr = ncc(apply_photometric(reg.phi, Iw), T)
        q["ncc"] = round(corr, 3)
        if corr < cfg.min_ncc:
            raise Refusal(f"correlation {corr:.2f} after the photometric map is too low")
        if cfg.basin_tol_px < math.inf:
            spread = restart_spread(pyr, reg.H, cfg.basin_shift * tw, reg_cfg, cfg.basin_tol_px)
            q["restart_spread_px"] = round(spread, 3) if math.isfinite(spread) else None
            if spread > cfg.basin_tol_px:
                raise Refusal(f"not a stable match: restarted {cfg.basin_shift * tw:.1f} px off, the registration "
                              f"ends {spread:.1f} px away")
        return np.linalg.inv(tpl.shift) @ reg.H @ np.linalg.inv(tpl.S_inv)

    def _pose(self, frame, view: SimpleNamespace, H_frame_map: np.ndarray, prior_p_enu: np.ndarray,
              prior_cov_p: Optional[np.ndarray], gate: bool, q: dict) -> FixResult:
        """3. 2-D/3-D correspondences through the registered homography and the DEM, PnP with the gimbal's
        attitude as a prior, the gates, the covariance."""
        import cv2

        cfg, K, width, height, R_enu_cam = self.cfg, view.K, view.width, view.height, view.R_enu_cam
        gu, gv = np.meshgrid(np.linspace(0.08, 0.92, 8) * (width - 1), np.linspace(0.08, 0.92, 6) * (height - 1))
        uv = np.stack([gu.ravel(), gv.ravel()], axis=1)
        mp = cv2.perspectiveTransform(uv[None].astype(np.float64), H_frame_map)[0]
        X = self._enu_of_map_px(mp)
        corners = np.array([[[0, 0], [width - 1, 0], [width - 1, height - 1], [0, height - 1]]], np.float64)
        area_reg = _quad_area(cv2.perspectiveTransform(corners, H_frame_map)[0])
        area_pred = _quad_area(cv2.perspectiveTransform(corners, view.H_pred)[0])
        q["scale_change"] = round(math.sqrt(area_reg / area_pred) - 1.0, 4)
        if abs(q["scale_change"]) > cfg.max_scale_change:
            raise Refusal(f"implausible scale change {q['scale_change']:+.2f} against the prediction")
        frame_px_per_map_px = math.sqrt((width - 1) * (height - 1) / area_reg)
        origin = X.mean(axis=0)
        obj = (X - origin).astype(np.float64)
        R_cam_enu0 = R_enu_cam.T
        rvec0, _ = cv2.Rodrigues(R_cam_enu0)
        tvec0 = -R_cam_enu0 @ (prior_p_enu - origin)
        rvec, tvec, cov_pose, rms = pnp_with_attitude_prior(obj, uv, K, rvec0.ravel(), tvec0.ravel(),
                                                             math.radians(cfg.gimbal_sigma_deg),
                                                             cfg.reg_sigma_map_px * frame_px_per_map_px)
        if rvec is None:
            raise Refusal("PnP failed")
        R_cam_enu = cv2.Rodrigues(rvec)[0]
        C = -R_cam_enu.T @ tvec + origin
        dR = R_cam_enu @ R_enu_cam
        att_err = math.degrees(math.acos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))
        q["attitude_vs_gimbal_deg"] = round(att_err, 3)
        q["reprojection_rms_px"] = round(rms, 4)
        if att_err > cfg.max_attitude_deg:
            raise Refusal(f"PnP attitude {att_err:.1f} deg from the gimbal's")
        if rms > cfg.max_reprojection_px:
            raise Refusal(f"reprojection RMS {rms:.1f} px: the registered view is not a camera's over this terrain")
        cov_C = with_floors(camera_position_covariance(cov_pose, R_cam_enu, tvec), cfg, q)
        camera_fix = PoseFix(frame.t, *pose_covariance_T_enu_cam(rvec, tvec, cov_pose, origin), SOURCE, q)
        return gated(frame.t, PoseFix(frame.t, C, cov_C, SOURCE, q), prior_p_enu, prior_cov_p, gate, cfg, q,
                     camera_fix)


def template_scale(frame_gsd_m: float, map_gsd_m: float, min_side: int, width: int, height: int) -> float:
    """Template pixels per frame pixel: the frame reduced to the map's resolution, never below ``min_side``
    pixels on its short side and never enlarged."""
    return max(min(1.0, frame_gsd_m / map_gsd_m), min_side / min(width, height))


def _quad_area(pts: np.ndarray) -> float:
    x, y = pts[:, 0], pts[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def pnp_with_attitude_prior(obj: np.ndarray, uv: np.ndarray, K: np.ndarray, rvec0: np.ndarray, tvec0: np.ndarray,
                            sigma_att_rad: float, sigma_px_floor: float, iterations: int = 10,
                            rvec_start: Optional[np.ndarray] = None):
    """MAP camera pose: reprojection errors plus a prior on the attitude (the gimbal's), Gauss-Newton.

    Minimises ``sum |pi(R X + t) - uv|^2 / s^2 + |rvec - rvec0|^2 / sigma_att^2``
    over ``(rvec, tvec)`` (OpenCV's camera-from-world), ``s`` the larger of the
    reprojection RMS and ``sigma_px_floor``. Over flat ground a homography
    leaves tilt and shift nearly interchangeable (``h dtheta``); the prior
    resolves it. Returns ``(rvec, tvec, covariance 6x6, rms)``, covariance
    ``(J^T J)^-1`` of the whitened problem. The iteration starts at
    ``(rvec_start or rvec0, tvec0)``.
    """
    import cv2

    x = np.concatenate([rvec0 if rvec_start is None else rvec_start, tvec0]).astype(np.float64)
    prior_w = 1.0 / sigma_att_rad
    s_px = sigma_px_floor
    rms = math.inf
    for _ in range(iterations):
        proj, J = cv2.projectPoints(obj, x[:3], x[3:], K, None)
        r = (proj[:, 0, :] - uv).ravel()
        rms = float(np.sqrt(np.mean(r.reshape(-1, 2) ** 2) * 2))
        s_px = max(rms, sigma_px_floor)
        Jp = J[:, :6] / s_px
        Jall = np.vstack([Jp, np.hstack([np.eye(3) * prior_w, np.zeros((3, 3))])])
        rall = np.concatenate([r / s_px, (x[:3] - rvec0) * prior_w])
        try:
            dx = -np.linalg.solve(Jall.T @ Jall, Jall.T @ rall)
        except np.linalg.LinAlgError:
            return None, None, None, rms
        x += dx
        if np.linalg.norm(dx) < 1e-9:
            break
    proj, J = cv2.projectPoints(obj, x[:3], x[3:], K, None)
    Jall = np.vstack([J[:, :6] / s_px, np.hstack([np.eye(3) * prior_w, np.zeros((3, 3))])])
    return x[:3], x[3:], np.linalg.pinv(Jall.T @ Jall), rms


def camera_position_covariance(cov_pose: np.ndarray, R_cam_enu: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    """Covariance of the camera position ``C = -R^T t`` from that of OpenCV's (rvec, tvec)."""
    import cv2

    rvec = cv2.Rodrigues(R_cam_enu)[0].ravel()
    eps = 1e-6
    dC_dr = np.zeros((3, 3))
    for k in range(3):
        dr = np.zeros(3)
        dr[k] = eps
        Rp = cv2.Rodrigues(rvec + dr)[0]
        Rm = cv2.Rodrigues(rvec - dr)[0]
        dC_dr[:, k] = (-Rp.T @ tvec + Rm.T @ tvec) / (2 * eps)
    G = np.hstack([dC_dr, -R_cam_enu.T])
    return G @ cov_pose @ G.T


def pose_covariance_T_enu_cam(rvec: np.ndarray, tvec: np.ndarray, cov_x: np.ndarray, origin: np.ndarray):
    """``(Pose3 T_enu_cam, 6x6 covariance in its tangent)`` from OpenCV's ``(rvec, tvec)`` and its covariance.

    ``T_enu_cam = [R^T | origin - R^T t]`` with ``R = Rodrigues(rvec)``; the
    Jacobian of ``Log(T0^-1 T(x))`` is taken by central differences.
    """
    import cv2
    import gtsam

    def pose(x):
        R = cv2.Rodrigues(x[:3])[0]
        return gtsam.Pose3(gtsam.Rot3(R.T), -R.T @ x[3:] + origin)

    x0 = np.concatenate([rvec, tvec]).astype(float)
    T0 = pose(x0)
    J = np.zeros((6, 6))
    eps = 1e-6
    for k in range(6):
        dx = np.zeros(6)
        dx[k] = eps
        J[:, k] = (T0.localCoordinates(pose(x0 + dx)) - T0.localCoordinates(pose(x0 - dx))) / (2 * eps)
    return T0, J @ cov_x @ J.T
