"""Where in the map a photo lies, from a coarse prior: the global stage before the direct registration.

The direct registration (:mod:`navfuse.register.ortho`) has a basin of a few
map pixels; a real photo's prior (the receiver's fix, the gimbal's report) is
tens of metres and degrees off. This stage searches the prior's whole
uncertainty exhaustively and hands the direct method a seed inside its basin.

**Predicted orthophoto.** For a camera at ``C`` (ENU) with attitude
``R_enu_cam`` over flat ground at height ``h0``, the ground point ``(e, n, h0)``
is seen at the pixel ``x ~ K R_cam_enu [e - C_e, n - C_n, h0 - C_u]^T``, i.e.
through the plane homography

    H_ground_to_image = K R_cam_enu [[1, 0, -C_e], [0, 1, -C_n], [0, 0, h0 - C_u]],

and a grid of map pixels reaches the ground by the local affine ``A`` (map
pixel -> ``(e, n, 1)``). Warping the photo by ``(H A)^-1`` gives the photo as
the map would show it from the prior's pose: one warp per yaw hypothesis.

**Search.** Each warp is slid over the map around the prior (grown by three
prior sigmas) and scored by :func:`masked_ncc`, the normalised
cross-correlation over the pixels both masks cover (the photo's footprint,
the map's valid area), for every offset at once. The best offset and yaw
move the prior; the best score elsewhere (at any yaw, beyond a quarter of the
footprint from the best place) says how distinctive it is. Offsets where
less than ``min_cover`` of the footprint lies on the map are not scored: a
match over the map's edge is a match of a part.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np


def masked_ncc(image: np.ndarray, image_mask: np.ndarray, template: np.ndarray, template_mask: np.ndarray,
               min_cover: float) -> np.ndarray:
    """Normalised cross-correlation of ``template`` at every offset of ``image``, over the overlap of masks.

    At offset ``x`` the weights are ``W(u) = M_T(u) M_I(x + u)`` (``n = sum W``); with the sums
    ``S_T = sum W T``, ``S_I = sum W I``, ``S_TI``, ``S_TT``, ``S_II`` (each a correlation of the masked
    arrays, so every offset costs one FFT per sum)::

        ncc(x) = (S_TI - S_T S_I / n) / sqrt((S_TT - S_T^2 / n) (S_II - S_I^2 / n)).

    Offsets where ``n`` is below ``min_cover`` of the template's mask get -1. The result has the shape of
    OpenCV's ``matchTemplate`` ("valid" offsets: image minus template plus one).
    """
    import cv2

    def corr(a, b):
        return cv2.matchTemplate(np.ascontiguousarray(a, np.float32), np.ascontiguousarray(b, np.float32),
                                 cv2.TM_CCORR)

    Mi = np.asarray(image_mask, np.float32)
    Mt = np.asarray(template_mask, np.float32)
    # NCC ignores offsets: centring both first keeps the float32 sums from cancelling.
    I0 = np.asarray(image, np.float64)
    T0 = np.asarray(template, np.float64)
    Iv = ((I0 - (I0 * Mi).sum() / max(float(Mi.sum()), 1.0)) * Mi).astype(np.float32)
    Tm = ((T0 - (T0 * Mt).sum() / max(float(Mt.sum()), 1.0)) * Mt).astype(np.float32)
    n = corr(Mi, Mt)
    s_t, s_i = corr(Mi, Tm), corr(Iv, Mt)
    s_ti, s_tt, s_ii = corr(Iv, Tm), corr(Mi, Tm * Tm), corr(Iv * Iv, Mt)
    nn = np.maximum(n, 1.0)
    v_t = np.maximum(s_tt - s_t * s_t / nn, 1e-12)
    v_i = np.maximum(s_ii - s_i * s_i / nn, 1e-12)
    out = (s_ti - s_t * s_i / nn) / np.sqrt(v_t * v_i)
    out[n < min_cover * float(Mt.sum())] = -1.0
    return out


def highpass(a: np.ndarray, mask: np.ndarray, sigma_px: float) -> np.ndarray:
    """``a`` less its mask-normalised Gaussian mean, ``a - G(a m) / G(m)`` (zero off the mask): the structure
    that tells one place from another, without the slow changes of brightness (shadow, season, exposure) and
    without the ring a plain blur draws at the mask's edge. ``sigma_px`` 0: ``a`` itself."""
    import cv2

    if sigma_px <= 0:
        return a
    m = np.asarray(mask, np.float32)
    num = cv2.GaussianBlur(np.asarray(a, np.float32) * m, (0, 0), sigma_px)
    den = cv2.GaussianBlur(m, (0, 0), sigma_px)
    return np.where(m > 0, a - num / np.maximum(den, 1e-6), 0.0).astype(np.float32)


def ground_to_image(K: np.ndarray, R_enu_cam: np.ndarray, C_enu: np.ndarray, h0_m: float) -> np.ndarray:
    """The plane homography from ground ``(e, n, 1)`` at height ``h0_m`` to image pixels (module doc)."""
    C = np.asarray(C_enu, float)
    return K @ np.asarray(R_enu_cam, float).T @ np.array([[1.0, 0.0, -C[0]], [0.0, 1.0, -C[1]], [0.0, 0.0, h0_m - C[2]]])


@dataclass
class SearchResult:
    """The best place: the prior moved by the best offset (``p_enu``, height kept), its yaw, its score, the best
    score elsewhere and the number of yaw hypotheses tried."""

    p_enu: np.ndarray
    yaw_deg: float
    ncc: float
    second_ncc: float
    hypotheses: int


def padded_window(a: np.ndarray, c0: int, r0: int, w: int, h: int) -> np.ndarray:
    """``a[r0:r0+h, c0:c0+w]`` with zeros where the window runs off the array."""
    out = np.zeros((h, w), np.float32)
    rs, cs = max(r0, 0), max(c0, 0)
    re, ce = min(r0 + h, a.shape[0]), min(c0 + w, a.shape[1])
    if re > rs and ce > cs:
        out[rs - r0:re - r0, cs - c0:ce - c0] = a[rs:re, cs:ce]
    return out


def search(photo: np.ndarray, K: np.ndarray, prior_p_enu: np.ndarray, R_enu_cam_for_yaw: Callable[[float], np.ndarray],
           yaws_deg: Sequence[float], h0_m: float, map_gray: np.ndarray, map_valid: np.ndarray,
           px_to_en: np.ndarray, gsd_m: float, radius_m: float, min_cover: float,
           highpass_m: float = 0.0) -> SearchResult:
    """The exhaustive search of the module doc.

    ``photo`` float32 gray; ``R_enu_cam_for_yaw(yaw)`` the prior's attitude turned to ``yaw`` (deg);
    ``px_to_en`` the 2x3 affine from map pixels ``(col, row, 1)`` to ground ``(e, n)`` (local to the prior),
    ``gsd_m`` the map's pixel size; ``radius_m`` how far from the prior to look; ``highpass_m`` > 0 correlates
    the structure finer than it (:func:`highpass`) instead of the intensities.
    """
    import cv2

    A_map = np.vstack([px_to_en, [0.0, 0.0, 1.0]])
    c, r = (np.linalg.solve(A_map, [prior_p_enu[0], prior_p_enu[1], 1.0])[:2]).round().astype(int)
    ht = int(math.ceil(_footprint_half_m(photo.shape, K, prior_p_enu[2] - h0_m) / gsd_m))
    rs = int(math.ceil(radius_m / gsd_m))
    hi = ht + rs
    img = padded_window(map_gray, c - hi, r - hi, 2 * hi + 1, 2 * hi + 1)
    img_ok = padded_window(map_valid.astype(np.float32), c - hi, r - hi, 2 * hi + 1, 2 * hi + 1)
    hp_px = highpass_m / gsd_m
    img = highpass(img, img_ok, hp_px)
    A_tpl = A_map @ np.array([[1.0, 0.0, c - ht], [0.0, 1.0, r - ht], [0.0, 0.0, 1.0]])  # template px -> (e, n, 1)
    size = (2 * ht + 1, 2 * ht + 1)
    ones = np.ones(photo.shape, np.uint8)
    tried = []
    for yaw in yaws_deg:
        H = ground_to_image(K, R_enu_cam_for_yaw(float(yaw)), prior_p_enu, h0_m) @ A_tpl  # template px -> photo px
        T = cv2.warpPerspective(photo, H, size, flags=cv2.INTER_AREA | cv2.WARP_INVERSE_MAP)
        M = cv2.warpPerspective(ones, H, size, flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP)
        S = masked_ncc(img, img_ok, highpass(T, M, hp_px), M, min_cover)
        k = np.unravel_index(int(np.argmax(S)), S.shape)
        tried.append((float(S[k]), float(yaw), k, S))
    tried.sort(key=lambda b: -b[0])
    score, yaw, k, _ = tried[0]
    # Elsewhere: the best score of any yaw beyond a quarter footprint from the best place (the same place at
    # a neighbouring yaw is the same match).
    excl = max(int(0.25 * ht), 1)
    elsewhere = -1.0
    for _, _, _, S in tried:
        S2 = S.copy()
        S2[max(k[0] - excl, 0):k[0] + excl + 1, max(k[1] - excl, 0):k[1] + excl + 1] = -1.0
        elsewhere = max(elsewhere, float(S2.max()))
    # Offset (rs, rs) is the template where the prior put it; the best one moves it by (k - rs) map pixels.
    d_en = px_to_en[:, :2] @ np.array([k[1] - rs, k[0] - rs], float)
    p = np.array([prior_p_enu[0] + d_en[0], prior_p_enu[1] + d_en[1], prior_p_enu[2]])
    return SearchResult(p, yaw, score, elsewhere, len(tried))


def _footprint_half_m(shape: tuple, K: np.ndarray, agl_m: float) -> float:
    """Half the diagonal of a nadir view's ground footprint (m)."""
    h, w = shape[:2]
    return math.hypot(0.5 * w / K[0, 0], 0.5 * h / K[1, 1]) * max(agl_m, 1.0)


def downsampled(map_gray: np.ndarray, map_valid: np.ndarray, px_to_en: np.ndarray, f: int) -> tuple:
    """The map ``f`` times coarser (area mean; valid where every fine pixel was) and its pixel->ground affine:
    coarse pixel ``c`` covers fine pixels ``f c .. f c + f - 1``, centre ``f c + (f - 1) / 2``."""
    import cv2

    h, w = (map_gray.shape[0] // f) * f, (map_gray.shape[1] // f) * f
    g = cv2.resize(map_gray[:h, :w], (w // f, h // f), interpolation=cv2.INTER_AREA)
    v = cv2.resize(map_valid[:h, :w].astype(np.float32), (w // f, h // f), interpolation=cv2.INTER_AREA) > 0.999
    S = np.array([[f, 0.0, 0.5 * (f - 1)], [0.0, f, 0.5 * (f - 1)], [0.0, 0.0, 1.0]])
    return g, v, (np.vstack([px_to_en, [0.0, 0.0, 1.0]]) @ S)[:2]
