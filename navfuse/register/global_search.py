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
prior sigmas) and scored by :class:`MaskedNCC`, the normalised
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


class MaskedNCC:
    """The normalised cross-correlation of templates at every offset of one ``image``, over the overlap of masks.

    At offset ``x`` the weights are ``W(u) = M_T(u) M_I(x + u)`` (``n = sum W``); with the sums
    ``S_T = sum W T``, ``S_I = sum W I``, ``S_TI``, ``S_TT``, ``S_II`` (each a correlation of the masked
    arrays)::

        ncc(x) = (S_TI - S_T S_I / n) / sqrt((S_TT - S_T^2 / n) (S_II - S_I^2 / n)).

    Every sum is a correlation ``A * B``, done as ``IDFT(DFT(A) conj(DFT(B)))`` on a grid at least as large
    as the image, where the "valid" offsets (image minus template plus one: OpenCV's ``matchTemplate``
    shape) never wrap. The image's three spectra (``M_I``, ``M_I I``, ``M_I I^2``) are taken once, here:
    a search scores many templates (one per heading) against the same map window, and each template then
    costs its own three transforms and six inverse ones (1.25x on the Brighton searches against taking the
    image's again for each: tools/bench_locate.py).
    """

    def __init__(self, image: np.ndarray, image_mask: np.ndarray):
        import cv2

        Mi = np.asarray(image_mask, np.float32)
        I0 = np.asarray(image, np.float64)
        # NCC ignores offsets: centring first keeps the float32 sums from cancelling.
        Iv = ((I0 - (I0 * Mi).sum() / max(float(Mi.sum()), 1.0)) * Mi).astype(np.float32)
        self.shape = Mi.shape
        self.grid = (cv2.getOptimalDFTSize(Mi.shape[0]), cv2.getOptimalDFTSize(Mi.shape[1]))
        self._F_m, self._F_i, self._F_ii = (self._dft(a) for a in (Mi, Iv, Iv * Iv))

    def _dft(self, a: np.ndarray) -> np.ndarray:
        import cv2

        out = np.zeros(self.grid, np.float32)
        out[:a.shape[0], :a.shape[1]] = a
        return cv2.dft(out)  # packed real spectrum (CCS)

    def _corr(self, F_a: np.ndarray, F_b: np.ndarray, valid: tuple) -> np.ndarray:
        import cv2

        c = cv2.idft(cv2.mulSpectrums(F_a, F_b, 0, conjB=True), flags=cv2.DFT_REAL_OUTPUT | cv2.DFT_SCALE)
        return c[:valid[0], :valid[1]]

    def scores(self, template: np.ndarray, template_mask: np.ndarray, min_cover: float) -> np.ndarray:
        """The NCC at every valid offset; offsets where ``n`` is below ``min_cover`` of the template's mask
        get -1."""
        Mt = np.asarray(template_mask, np.float32)
        T0 = np.asarray(template, np.float64)
        Tm = ((T0 - (T0 * Mt).sum() / max(float(Mt.sum()), 1.0)) * Mt).astype(np.float32)
        valid = (self.shape[0] - Mt.shape[0] + 1, self.shape[1] - Mt.shape[1] + 1)
        F_mt, F_t, F_tt = self._dft(Mt), self._dft(Tm), self._dft(Tm * Tm)
        n = self._corr(self._F_m, F_mt, valid)
        s_t, s_i = self._corr(self._F_m, F_t, valid), self._corr(self._F_i, F_mt, valid)
        s_ti, s_tt, s_ii = (self._corr(self._F_i, F_t, valid), self._corr(self._F_m, F_tt, valid),
                            self._corr(self._F_ii, F_mt, valid))
        nn = np.maximum(n, 1.0)
        v_t = np.maximum(s_tt - s_t * s_t / nn, 1e-12)
        v_i = np.maximum(s_ii - s_i * s_i / nn, 1e-12)
        out = (s_ti - s_t * s_i / nn) / np.sqrt(v_t * v_i)
        out[n < min_cover * float(Mt.sum())] = -1.0
        return out


def masked_ncc(image: np.ndarray, image_mask: np.ndarray, template: np.ndarray, template_mask: np.ndarray,
               min_cover: float) -> np.ndarray:
    """:class:`MaskedNCC` of one template: the NCC of ``template`` at every offset of ``image``."""
    return MaskedNCC(image, image_mask).scores(template, template_mask, min_cover)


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
    score elsewhere, the number of hypotheses tried, and the best height above the ground over the prior's
    (``agl_factor``, :func:`search`)."""

    p_enu: np.ndarray
    yaw_deg: float
    ncc: float
    second_ncc: float
    hypotheses: int
    agl_factor: float = 1.0


def padded_window(a: np.ndarray, c0: int, r0: int, w: int, h: int) -> np.ndarray:
    """``a[r0:r0+h, c0:c0+w]`` with zeros where the window runs off the array."""
    out = np.zeros((h, w), np.float32)
    rs, cs = max(r0, 0), max(c0, 0)
    re, ce = min(r0 + h, a.shape[0]), min(c0 + w, a.shape[1])
    if re > rs and ce > cs:
        out[rs - r0:re - r0, cs - c0:ce - c0] = a[rs:re, cs:ce]
    return out


@dataclass
class Slide:
    """The best hypothesis of :func:`slide`, its map-pixel offset ``(d_col, d_row)`` from where it was put,
    its score, the best score elsewhere, and the number of hypotheses."""

    hypothesis: object
    offset_px: np.ndarray
    ncc: float
    second_ncc: float
    hypotheses: int


def slide(photo: np.ndarray, hypotheses: Sequence, H_of: Callable, map_gray: np.ndarray, map_valid: np.ndarray,
          centre_px: tuple, half_px: int, radius_px: int, min_cover: float, highpass_px: float = 0.0) -> Slide:
    """Each hypothesis's view of the photo on a map window, slid over the map around ``centre_px``.

    The template is the map window of ``2 half_px + 1`` pixels square centred on ``centre_px``;
    ``H_of(hypothesis, T)`` is the homography from template pixels to photo pixels, given ``T`` the shift from
    template to map pixels. The photo is warped onto the template by it (its footprint is the mask) and
    scored by :class:`MaskedNCC` at every offset up to ``radius_px`` either way. "Elsewhere" is the best score
    of any hypothesis beyond a quarter of the window (at most half the radius) from the best place (the same
    place under a neighbouring hypothesis is the same match).
    """
    import cv2

    c, r = int(round(centre_px[0])), int(round(centre_px[1]))
    hi = half_px + radius_px
    img_ok = padded_window(map_valid.astype(np.float32), c - hi, r - hi, 2 * hi + 1, 2 * hi + 1)
    img = highpass(padded_window(map_gray, c - hi, r - hi, 2 * hi + 1, 2 * hi + 1), img_ok, highpass_px)
    T_shift = np.array([[1.0, 0.0, c - half_px], [0.0, 1.0, r - half_px], [0.0, 0.0, 1.0]])
    size = (2 * half_px + 1, 2 * half_px + 1)
    ones = np.ones(photo.shape, np.uint8)
    scorer = MaskedNCC(img, img_ok)
    tried = []
    for hyp in hypotheses:
        H = H_of(hyp, T_shift)
        T = cv2.warpPerspective(photo, H, size, flags=cv2.INTER_AREA | cv2.WARP_INVERSE_MAP)
        M = cv2.warpPerspective(ones, H, size, flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP)
        S = scorer.scores(highpass(T, M, highpass_px), M, min_cover)
        k = np.unravel_index(int(np.argmax(S)), S.shape)
        tried.append((float(S[k]), hyp, k, S))
    best = max(range(len(tried)), key=lambda i: tried[i][0])
    score, hyp, k, _ = tried[best]
    excl = max(min(int(0.25 * half_px), radius_px // 2), 1)  # never the whole search: then nothing is elsewhere
    elsewhere = -1.0
    for _, _, _, S in tried:
        S2 = S.copy()
        S2[max(k[0] - excl, 0):k[0] + excl + 1, max(k[1] - excl, 0):k[1] + excl + 1] = -1.0
        elsewhere = max(elsewhere, float(S2.max()))
    # Offset (radius, radius) is the template where it was put.
    return Slide(hyp, np.array([k[1] - radius_px, k[0] - radius_px], float), score, elsewhere, len(tried))


def search(photo: np.ndarray, K: np.ndarray, prior_p_enu: np.ndarray, R_enu_cam_for_yaw: Callable[[float], np.ndarray],
           yaws_deg: Sequence[float], h0_m: float, map_gray: np.ndarray, map_valid: np.ndarray,
           px_to_en: np.ndarray, gsd_m: float, radius_m: float, min_cover: float,
           highpass_m: float = 0.0, agl_factors: Sequence[float] = (1.0,)) -> SearchResult:
    """The camera search of the module doc: :func:`slide` over yaw and height hypotheses of a calibrated camera.

    ``photo`` float32 gray; ``R_enu_cam_for_yaw(yaw)`` the prior's attitude turned to ``yaw`` (deg);
    ``px_to_en`` the 2x3 affine from map pixels ``(col, row, 1)`` to ground ``(e, n)`` (local to the prior),
    ``gsd_m`` the map's pixel size; ``radius_m`` how far from the prior to look; ``highpass_m`` > 0 correlates
    the structure finer than it (:func:`highpass`) instead of the intensities. ``agl_factors``: the ground
    planes tried, each at ``f`` times the prior's height above ``h0_m`` below the camera (the ground under
    the photo where the terrain model is only a guess: a nadir view's scale is its height above the ground).
    """
    A_map = np.vstack([px_to_en, [0.0, 0.0, 1.0]])
    centre = np.linalg.solve(A_map, [prior_p_enu[0], prior_p_enu[1], 1.0])[:2]
    agl = prior_p_enu[2] - h0_m
    half = int(math.ceil(_footprint_half_m(photo.shape, K, max(agl_factors) * agl) / gsd_m))

    def H_of(hyp, T_shift):  # template px -> map px -> ground -> photo px
        yaw, f = hyp
        return ground_to_image(K, R_enu_cam_for_yaw(yaw), prior_p_enu, prior_p_enu[2] - f * agl) @ A_map @ T_shift

    hyps = [(float(y), float(f)) for f in agl_factors for y in yaws_deg]
    found = slide(photo, hyps, H_of, map_gray, map_valid, tuple(centre), half,
                  int(math.ceil(radius_m / gsd_m)), min_cover, highpass_m / gsd_m)
    d_en = px_to_en[:, :2] @ found.offset_px
    p = np.array([prior_p_enu[0] + d_en[0], prior_p_enu[1] + d_en[1], prior_p_enu[2]])
    yaw, f = found.hypothesis
    return SearchResult(p, yaw, found.ncc, found.second_ncc, found.hypotheses, f)


def similarity_of(centre_px, scale: float, yaw_deg: float, photo_shape: tuple) -> np.ndarray:
    """Photo pixels -> map pixels: the photo's centre onto ``centre_px``, ``scale`` map pixels per photo pixel,
    the photo's top edge turned ``yaw_deg`` clockwise from the map's north (map rows grow southwards)."""
    h, w = photo_shape[:2]
    a = math.radians(yaw_deg)
    R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]) * scale
    S = np.eye(3)
    S[:2, :2] = R
    S[:2, 2] = np.asarray(centre_px, float) - R @ np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    return S


def similarity_search(photo: np.ndarray, centre_px, scales: Sequence[float], yaws_deg: Sequence[float],
                      map_gray: np.ndarray, map_valid: np.ndarray, radius_px: int, min_cover: float,
                      highpass_px: float = 0.0) -> tuple:
    """For a photo with no camera model (a video frame): :func:`slide` over (scale, yaw) similarities, one
    slide per scale (its template just covers the photo at that scale). Returns ``(S photo px -> map px,
    Slide)``; the Slide's "elsewhere" also counts another scale's best when it lies beyond a quarter of the
    best's window."""
    h, w = photo.shape[:2]
    c = np.asarray(centre_px, float)
    per_scale = []
    for sc in scales:
        half = int(math.ceil(0.5 * math.hypot(w, h) * float(sc)))

        def H_of(yaw, T_shift, sc=float(sc)):
            return np.linalg.inv(similarity_of(c, sc, yaw, photo.shape)) @ T_shift

        found = slide(photo, [float(y) for y in yaws_deg], H_of, map_gray, map_valid, tuple(c), half, radius_px,
                      min_cover, highpass_px)
        per_scale.append((float(sc), half, found))
    sc, half, best = max(per_scale, key=lambda x: x[2].ncc)
    others = [f.ncc for s2, _, f in per_scale if f is not best and np.hypot(*(f.offset_px - best.offset_px)) > 0.25 * half]
    second = max([best.second_ncc] + others)
    out = Slide((sc, best.hypothesis), best.offset_px, best.ncc, second, sum(f.hypotheses for _, _, f in per_scale))
    return similarity_of(c + best.offset_px, sc, best.hypothesis, photo.shape), out


def downsampled(map_gray: np.ndarray, map_valid: np.ndarray, px_to_en: np.ndarray, f: int) -> tuple:
    """The map ``f`` times coarser (area mean; valid where every fine pixel was) and its pixel->ground affine:
    coarse pixel ``c`` covers fine pixels ``f c .. f c + f - 1``, centre ``f c + (f - 1) / 2``."""
    import cv2

    h, w = (map_gray.shape[0] // f) * f, (map_gray.shape[1] // f) * f
    g = cv2.resize(map_gray[:h, :w], (w // f, h // f), interpolation=cv2.INTER_AREA)
    v = cv2.resize(map_valid[:h, :w].astype(np.float32), (w // f, h // f), interpolation=cv2.INTER_AREA) > 0.999
    S = np.array([[f, 0.0, 0.5 * (f - 1)], [0.0, f, 0.5 * (f - 1)], [0.0, 0.0, 1.0]])
    return g, v, (np.vstack([px_to_en, [0.0, 0.0, 1.0]]) @ S)[:2]


def _footprint_half_m(shape: tuple, K: np.ndarray, agl_m: float) -> float:
    """Half the diagonal of a nadir view's ground footprint (m)."""
    h, w = shape[:2]
    return math.hypot(0.5 * w / K[0, 0], 0.5 * h / K[1, 1]) * max(agl_m, 1.0)


