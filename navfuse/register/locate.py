"""One real photo against a map: global search, then the direct registration, then the gates.

``locate(photo, intrinsics, prior, world) -> Located``: the camera's position
with its covariance and its attitude, or a refusal that says why.

1. **Global** (:mod:`navfuse.register.global_search`): the prior's whole
   uncertainty (three horizontal sigmas, and the yaw within three sigmas or
   all round when it is unknown) searched for the place whose map best
   correlates with the photo warped to the ground, both high-passed at
   ``highpass_m`` (the structure that tells places apart, not the brightness of
   sand against trees). Refused when less than ``min_cover`` of the footprint
   lies on the map, when nothing correlates (``min_search_ncc``), or when a
   second place correlates nearly as well (best over the best elsewhere under
   ``min_distinct_ratio``, Lowe's ratio test): an ambiguous match is not a fix.
   On the Brighton photos (EXIF position, yaw unknown) the photos inside the map
   scored 0.28-0.33 against 0.14-0.20 elsewhere; those over its edge 0.10-0.14
   against 0.10-0.12. The ground's height is searched too (``agl_search``):
   where the terrain model is a guess (flat at the take-off height, without a
   DEM), the photo's scale is its height above the real ground. On the Brighton
   photos from their true poses the correlation peaks with the ground 2-4 m
   above take-off (0.42-0.61 against 0.34-0.37 at it).
2. **Local**: the seed is handed to the orthophoto front end
   (:class:`navfuse.register.fix.OrthoFrontEnd`: the seed thesis's direct,
   joint geometric and photometric registration, then PnP), with all of its
   gates. The camera's tilt is the prior's, with the prior's angular sigma:
   over flat ground a tilt ``dtheta`` and a shift ``h dtheta`` look alike, so
   the registration (a similarity) cannot tell them apart, and the covariance
   carries the tilt's share; and the basin's, the distance at which restarts
   of the registration end from it (``restart_spread``), in metres. (Tried: a
   free 6-DoF direct fit of the pose on the real photos put the tilt 3-5 deg
   off and the position 2-3 m off with a sigma of 5 cm: the trees' relief,
   which a flat-ground model cannot follow, pulled it. The prior's tilt is the
   honest choice.)
3. **Prior gate**: a fix further from the prior than the prior's and the fix's
   covariances allow (chi-square, ``fix.prior_gate_alpha``) is refused, and so
   is one that did not move from the prior at all (no measurement).

Attitudes are the camera's in the MAVLink gimbal convention: ``R_ned_gimbal =
Rz(yaw) Ry(pitch) Rx(roll)`` of the sensor frame (x along the boresight),
pitch -90 deg looking straight down.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Annotated, Optional

import numpy as np

from navfuse.config import Positive, Range
from navfuse.geo import R_NED_ENU, R_SENSOR_CV, R_enu_cam_of_gimbal, R_to_euler_zyx, euler_zyx_to_R
from navfuse.io.camera_csv import Intrinsics
from navfuse.register.base import gated
from navfuse.register.fix import FixConfig, OrthoFrontEnd, template_scale
from navfuse.register.global_search import SearchResult, downsampled, search
from navfuse.types import CameraFrame


@dataclass
class PhotoPrior:
    """Where the photo was taken, roughly: the position (WGS84, m) and the camera's attitude (deg, module doc;
    ``yaw_deg`` None when unknown), with a horizontal sigma (m) and an angular one (deg)."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    yaw_deg: Optional[float] = None
    pitch_deg: float = -90.0
    roll_deg: float = 0.0
    sigma_h_m: float = 30.0
    sigma_ang_deg: float = 5.0


def _default_fix() -> FixConfig:
    # A real photo's direct minimum is flatter than a rendered frame's: restarted 3 % of the template off, the
    # Brighton photos come back within 0.5-4 map px. The spread goes into the covariance (_refine); beyond
    # 6 px (3 m on a 0.5 m map) the match is not one place.
    return FixConfig(basin_tol_px=6.0, feature_seed=False)


@dataclass
class LocateConfig:
    min_cover: Annotated[float, Range(0.0, 1.0, lo_open=True)] = 0.75  # of the footprint on the map's valid area
    yaw_step_deg: Positive = 2.0  # yaw hypotheses around a known yaw ...
    unknown_yaw_step_deg: Positive = 6.0  # ... and all round when it is unknown
    min_search_ncc: Annotated[float, Range(-1.0, 1.0)] = 0.1
    min_distinct_ratio: Annotated[float, Range(1.0, 100.0)] = 1.25  # best correlation over the best elsewhere (Lowe's 0.8)
    min_agl_m: Positive = 5.0
    highpass_m: Annotated[float, Range(0.0, 1000.0)] = 4.0  # correlate the structure finer than this (0: intensities)
    coarse_factor: Annotated[int, Range(1, 8)] = 2  # the first pass of the search on a map this much coarser
    # The ground under the photo is the terrain model's guess (flat at the take-off height without a DEM):
    # heights above it within this fraction of the prior's are searched, in steps of agl_step (module doc).
    agl_search: Annotated[float, Range(0.0, 0.9)] = 0.1
    agl_step: Annotated[float, Range(0.0, 0.5, lo_open=True)] = 0.1
    fix: FixConfig = field(default_factory=_default_fix)


@dataclass
class Located:
    """The answer for one photo: accepted or not (``reason``), the camera position and attitude, the 3x3 ENU
    covariance of the position, what the gates saw (``quality``) and the time taken."""

    accepted: bool
    reason: str
    p_enu: Optional[np.ndarray] = None
    cov_enu: Optional[np.ndarray] = None
    lat_deg: Optional[float] = None
    lon_deg: Optional[float] = None
    alt_m: Optional[float] = None
    yaw_deg: Optional[float] = None
    pitch_deg: Optional[float] = None
    roll_deg: Optional[float] = None
    sigma_h_m: Optional[float] = None
    quality: dict = field(default_factory=dict)
    ms: float = 0.0


def R_enu_cam_of_angles(yaw_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """The OpenCV camera's attitude in ENU from gimbal angles (module doc)."""
    return R_enu_cam_of_gimbal(euler_zyx_to_R(math.radians(roll_deg), math.radians(pitch_deg), math.radians(yaw_deg)))


def angles_of_R_enu_cam(R_enu_cam: np.ndarray) -> tuple[float, float, float]:
    """``(yaw, pitch, roll)`` in degrees of a camera attitude: the inverse of :func:`R_enu_cam_of_angles`.

    Near nadir ``(yaw, pitch, roll)`` and ``(yaw + 180, -180 - pitch, roll - 180)`` are one rotation; the one
    with ``|roll| <= 90`` is returned (its pitch may pass -90 by a little), so that the yaw stays the heading
    of the image's top edge instead of flipping by 180 deg with the sign of a tiny tilt.
    """
    roll, pitch, yaw = (math.degrees(a) for a in R_to_euler_zyx(R_NED_ENU @ np.asarray(R_enu_cam, float)
                                                                  @ R_SENSOR_CV.T))
    if abs(roll) > 90.0:
        yaw, pitch, roll = yaw + 180.0, math.copysign(180.0, pitch) - pitch, roll - math.copysign(180.0, roll)
    return (yaw + 180.0) % 360.0 - 180.0, pitch, roll


def agl_factors(cfg: LocateConfig) -> np.ndarray:
    """The heights above the ground tried, as factors of the prior's: ``1 +- k agl_step`` within ``agl_search``."""
    k = math.floor(cfg.agl_search / cfg.agl_step + 1e-9)
    return 1.0 + cfg.agl_step * np.arange(-k, k + 1)


def yaw_hypotheses(prior: PhotoPrior, cfg: LocateConfig) -> np.ndarray:
    """The yaws to try: within three angular sigmas of a known yaw, or all round."""
    if prior.yaw_deg is None or 3.0 * prior.sigma_ang_deg >= 180.0:
        return np.arange(0.0, 360.0, cfg.unknown_yaw_step_deg)
    half = cfg.yaw_step_deg * math.ceil(3.0 * prior.sigma_ang_deg / cfg.yaw_step_deg)
    return prior.yaw_deg + np.arange(-half, half + 1e-9, cfg.yaw_step_deg)


class PhotoLocator:
    """Locates photos against one world (its orthophoto and reference terrain; module doc)."""

    def __init__(self, world, cfg: Optional[LocateConfig] = None):
        self.world, self.cfg = world, cfg or LocateConfig()
        self._fronts: dict = {}

    def _front_end(self, sigma_ang_deg: float) -> OrthoFrontEnd:
        """The direct front end with the prior's tilt sigma (one per sigma seen)."""
        fe = self._fronts.get(sigma_ang_deg)
        if fe is None:
            fc = self.cfg.fix
            fc = replace(fc, gimbal_sigma_deg=sigma_ang_deg, max_attitude_deg=max(fc.max_attitude_deg, 3.0 * sigma_ang_deg))
            fe = self._fronts[sigma_ang_deg] = OrthoFrontEnd(self.world, fc)
        return fe

    def _px_to_en(self, p_enu: np.ndarray) -> np.ndarray:
        """The 2x3 affine from map pixels to ground ``(e, n)`` near ``p_enu`` (from three pixels 50 apart)."""
        import cv2

        w = self.world
        lat, lon, _ = w.frame.enu_to_lla(np.asarray(p_enu, float))
        c, r = w.ortho.grid.colrow(lat, lon)
        px = np.array([[c, r], [c + 50.0, r], [c, r + 50.0]], float)
        la, lo = w.ortho.grid.latlon(px[:, 0], px[:, 1])
        en = w.frame.lla_to_enu(la, lo, np.zeros(3))[:, :2]
        return cv2.getAffineTransform(px.astype(np.float32), en.astype(np.float32)).astype(np.float64)

    def locate(self, photo_gray: np.ndarray, intrinsics: Intrinsics, prior: PhotoPrior) -> Located:
        """``photo_gray`` uint8; the answer (module doc)."""
        t0 = time.perf_counter()
        out = self._locate(photo_gray, intrinsics, prior)
        out.ms = round((time.perf_counter() - t0) * 1e3, 1)
        return out

    def _locate(self, photo_gray: np.ndarray, intrinsics: Intrinsics, prior: PhotoPrior) -> Located:
        cfg, w = self.cfg, self.world
        q: dict = {}
        p_prior = w.frame.lla_to_enu(prior.lat_deg, prior.lon_deg, prior.alt_m)
        h0 = float(w.height_reference(p_prior[0], p_prior[1]))
        q["agl_m"] = round(float(p_prior[2] - h0), 2)
        if p_prior[2] - h0 < cfg.min_agl_m:
            return Located(False, f"the prior is {q['agl_m']:.1f} m above the terrain model (at least "
                                  f"{cfg.min_agl_m:g} m expected: is the altitude or the ground height wrong?)", quality=q)
        fe = self._front_end(prior.sigma_ang_deg)
        yaws = yaw_hypotheses(prior, cfg)
        found = self._search(photo_gray.astype(np.float32) / 255.0, intrinsics.K, p_prior, prior, yaws, h0, fe)
        q.update(search_ncc=round(found.ncc, 3), search_elsewhere=round(found.second_ncc, 3),
                 search_yaws=found.hypotheses, search_shift_m=round(float(np.hypot(*(found.p_enu - p_prior)[:2])), 2))
        if found.ncc <= -1.0:
            return Located(False, f"less than {100 * cfg.min_cover:.0f} % of the photo's footprint lies on the map "
                                  f"anywhere within {3 * prior.sigma_h_m:.0f} m of the prior", quality=q)
        if found.ncc < cfg.min_search_ncc:
            return Located(False, f"no place in the map matches (best correlation {found.ncc:.2f} < "
                                  f"{cfg.min_search_ncc:g})", quality=q)
        if found.ncc < cfg.min_distinct_ratio * max(found.second_ncc, 0.0):
            return Located(False, f"ambiguous: another place or heading matches nearly as well (correlation "
                                  f"{found.ncc:.2f} against {found.second_ncc:.2f})", quality=q)
        q["search_agl_factor"] = round(found.agl_factor, 3)
        return self._refine(photo_gray, intrinsics, prior, p_prior, found, fe, q)

    def _search(self, photo, K, p_prior, prior, yaws, h0, fe):
        """The global search, coarse to fine: every yaw over three sigmas and every height (:func:`agl_factors`)
        on a map ``coarse_factor`` times coarser, then the best yaw and its neighbours at the best height, a few
        coarse pixels around the best place, on the map itself: the place and yaw of the fine pass, the scores
        of the coarse one (it saw the whole area). (A fine pass over heights half a step either way too: the
        same fixes on the Brighton photos, to 0.05 m in their p90, at a third more time.)"""
        cfg = self.cfg
        R_of = lambda yaw: R_enu_cam_of_angles(yaw, prior.pitch_deg, prior.roll_deg)  # noqa: E731
        A = self._px_to_en(p_prior)
        radius = 3.0 * prior.sigma_h_m + 2.0 * fe.gsd_m
        f, heights = cfg.coarse_factor, agl_factors(cfg)
        if f > 1:
            g, v, Ac = downsampled(fe.map_gray, fe.map_valid, A, f)
            coarse = search(photo, K, p_prior, R_of, yaws, h0, g, v, Ac, f * fe.gsd_m, radius, cfg.min_cover,
                            cfg.highpass_m, heights)
            if coarse.ncc <= -1.0:
                return coarse
            step = float(np.min(np.diff(yaws))) if len(yaws) > 1 else cfg.yaw_step_deg
            fine_yaws = coarse.yaw_deg + np.arange(-step, step + 1e-9, cfg.yaw_step_deg)
            fine = search(photo, K, coarse.p_enu, R_of, fine_yaws, h0, fe.map_gray, fe.map_valid,
                          self._px_to_en(coarse.p_enu), fe.gsd_m, 2.0 * f * fe.gsd_m, cfg.min_cover, cfg.highpass_m,
                          (coarse.agl_factor,))
            return SearchResult(fine.p_enu, fine.yaw_deg, coarse.ncc, coarse.second_ncc,
                                coarse.hypotheses + fine.hypotheses, fine.agl_factor)
        return search(photo, K, p_prior, R_of, yaws, h0, fe.map_gray, fe.map_valid, A, fe.gsd_m, radius, cfg.min_cover,
                      cfg.highpass_m, heights)

    def _refine(self, photo_gray, intrinsics, prior, p_prior, found, fe, q) -> Located:
        """2. and 3. of the module doc."""
        frame = CameraFrame(0.0, image=photo_gray, intrinsics=intrinsics, gimbal=euler_zyx_to_R(
            math.radians(prior.roll_deg), math.radians(prior.pitch_deg), math.radians(found.yaw_deg)))
        seed_sigma_m = 2.0 * fe.gsd_m  # the search's grid: the direct basin's crop is grown by it
        res = fe.register(frame, found.p_enu, np.diag([seed_sigma_m ** 2, seed_sigma_m ** 2, 100.0]), gate=False)
        q.update({k: v for k, v in res.quality.items() if k != "mahalanobis2"})
        if res.fix is None or res.camera_fix is None:
            return Located(False, f"direct registration: {res.reason}", quality=q)
        p = np.asarray(res.fix.T_enu_body, float)
        cov = np.asarray(res.fix.covariance, float)
        # The registration is a similarity, which any tilt near the prior's explains with a shift (module doc):
        # the PnP's attitude sigma does not reach the position, so the tilt's share is added here.
        agl = float(p[2] - float(self.world.height_reference(p[0], p[1])))
        tilt_m = max(agl, 0.0) * math.tan(math.radians(prior.sigma_ang_deg))
        # How far restarts of the registration ended from it is how flat its minimum is: its share, in metres.
        frame_gsd_m = max(agl, 0.0) / intrinsics.K[0, 0]
        tpl_gsd_m = frame_gsd_m / template_scale(frame_gsd_m, fe.gsd_m, fe.cfg.template_min_side, intrinsics.width,
                                                 intrinsics.height)
        basin_m = float(q.get("restart_spread_px") or 0.0) * tpl_gsd_m  # the spread is in template pixels
        cov = cov + np.diag([tilt_m ** 2 + basin_m ** 2, tilt_m ** 2 + basin_m ** 2, 0.0])
        q["tilt_share_m"], q["basin_share_m"] = round(tilt_m, 3), round(basin_m, 3)
        if float(np.linalg.norm(p - p_prior)) < 1e-6:
            return Located(False, "the fix is the prior itself: no measurement", quality=q)
        sv = max(prior.sigma_h_m, 10.0)  # a receiver's altitude is no better than its horizontal position
        judged = gated(0.0, replace(res.fix, covariance=cov), p_prior, np.diag([prior.sigma_h_m ** 2, prior.sigma_h_m ** 2, sv ** 2]), True,
                       fe.cfg, q)
        if judged.fix is None:
            return Located(False, judged.reason, quality=q)
        lat, lon, alt = self.world.frame.enu_to_lla(p)
        yaw, pitch, roll = angles_of_R_enu_cam(res.camera_fix.T_enu_body.rotation().matrix())
        return Located(True, "accepted", p, cov, float(lat), float(lon), float(alt), yaw, pitch, roll,
                       float(math.sqrt(0.5 * (cov[0, 0] + cov[1, 1]))), q)

