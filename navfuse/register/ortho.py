"""Direct registration of an image to a map: a homography and a non-linear photometric map, jointly.

The seed thesis's method (chapter 4), written from its maths.

Model
-----
A template ``T`` (the frame, or a map patch predicted in the frame's geometry)
and an image ``I`` (the map) are related by a homography ``H`` (template pixel
``x`` -> image pixel ``H x``, homogeneous) and an unknown intensity map ``phi``:
``T(x) ~ phi(I(H x))``. The data term is the L1 norm of the difference,

    E(H, phi) = sum_x | T(x) - phi(I(H x)) |.

Why L1, and the closed form of ``phi``
--------------------------------------
By the co-area (layer-cake) formula, for any two images ``f``, ``g``,
``int |f - g| dx = int_lambda | {f > lambda} (sym. diff.) {g > lambda} | d lambda``:
the L1 norm is the area mismatch between corresponding isophotes (level-set
contours), summed over levels. For a fixed warp, ``E`` separates over the
levels of ``I``: the pixels where ``I(Hx)`` falls in level ``l`` contribute
``sum |T(x) - phi_l|``, whose minimiser (the optimality condition
``#{T < phi_l} = #{T > phi_l}``, zero subgradient) is the **median of T over
that level**: the conditional median, read off the joint histogram of the two
images (the comparagram). This is the closed form. If it is monotone it is
also the optimum under the constraint that ``phi`` is monotone, the case where
isophotes map to isophotes; where sampling makes the medians cross, the
constrained optimum is the L1 isotonic regression of the same histogram,
solved exactly by pool-adjacent-violators with *weighted medians* of the
pooled levels (not means: that would be the L2 answer). ``photometric="monotone"``
(default) does that; ``"median"`` keeps the raw conditional medians;
``"affine"`` is the L2 gain-and-bias model (least squares), ``"none"`` the
identity — the baselines.

Geometric step
--------------
With ``phi`` fixed, the geometric parameters are updated by forward-compositional
Gauss-Newton with iteratively reweighted least squares for the L1 term
(weights ``w = 1 / max(|r|, delta)``, ``delta`` a small floor): the image is
warped into the template grid, ``I_w(x) = I(Hx)``, the residual is
``r = phi(I_w) - T``, and its Jacobian at ``p = 0`` of
``W(x; p) = (I + [[p1 p2 p3] [p4 p5 p6] [p7 p8 0]]) x`` (normalised template
coordinates) is ``J = phi'(I_w) grad(I_w) dW/dp``;
``dp = -(J^T W J)^-1 J^T W r`` and ``H <- H N^-1 W(dp) N``. Because ``phi'``
enters the Jacobian, a photometric map flattened by a poor start shrinks the
steps instead of sending them astray (the failure of the inverse-compositional
form with a fitted photometric model, which we measured first). Nested
iterations: the closed-form ``phi`` is solved again inside every geometric step.
Coarse to fine over a Gaussian pyramid (``cv2.pyrDown``: coarse pixel ``i`` is
fine pixel ``2 i``, so ``H_coarse = S H S^-1``, ``S = diag(1/2, 1/2, 1)``); at
each level only the ``max_pixels`` template pixels of largest gradient are used.

Polish: once the pyramid is done, ``polish_iter`` more iterations at full
resolution on ``polish_pixels`` pixels with Huber weights
(``w = 1 / max(|r|, k s)``, ``s = 1.4826 MAD(r)``, ``k = 1.345``). The L1 data term
keeps the basin robust; at the end, under noise that is near Gaussian, its
64 % efficiency and the 50 000-pixel subset cost accuracy that Huber (95 %)
on three times the pixels wins back: on the thesis's protocol, with no or an
affine photometric change, the error goes from 1.3-1.4x ECC's (L2 on every
pixel) to 0.76-1.09x, the time from 1.0-1.4x ECC's to 0.94-1.43x (the
pyramid now stops at 0.02 px, the polish refines).

Masks: pixels outside the image, masked in either image, or saturated (>= 0.98)
are left out; ``overlap`` reports the fraction used.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Annotated, Optional

import numpy as np

from navfuse.config import Items, NonNegative, NonNegativeInt, OneOf, Positive, Range

PHOTOMETRIC = ("monotone", "median", "affine", "none")


# --------------------------------------------------------------------------
# Photometric closed forms (pure functions)
# --------------------------------------------------------------------------

def joint_histogram(i_vals: np.ndarray, t_vals: np.ndarray, n_i: int, n_t: int) -> np.ndarray:
    """Counts ``h[a, b]`` of pixels with ``I`` in bin ``a`` and ``T`` in bin ``b`` (values in [0, 1])."""
    a = np.clip((i_vals * n_i).astype(np.int32), 0, n_i - 1)
    b = np.clip((t_vals * n_t).astype(np.int32), 0, n_t - 1)
    return np.bincount(a * n_t + b, minlength=n_i * n_t).reshape(n_i, n_t).astype(np.float64)


def histogram_median(counts: np.ndarray) -> float:
    """Median of values binned on [0, 1] (``len(counts)`` equal bins), linear inside the bin."""
    total = counts.sum()
    if total <= 0:
        return math.nan
    c = np.cumsum(counts)
    half = 0.5 * total
    k = int(np.searchsorted(c, half))
    below = c[k - 1] if k > 0 else 0.0
    frac = (half - below) / counts[k] if counts[k] > 0 else 0.5
    return (k + frac) / len(counts)


def conditional_medians(hist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per ``I`` level: the median of ``T`` (NaN for an empty level) and the level's count."""
    counts = hist.sum(axis=1)
    med = np.array([histogram_median(row) if n > 0 else math.nan for row, n in zip(hist, counts)])
    return med, counts


def _median_of_cumulative(c: np.ndarray) -> float:
    """:func:`histogram_median` of the counts whose running sum is ``c`` (bin counts are whole numbers, so
    differences of running sums are exact)."""
    half = 0.5 * c[-1]
    k = int(np.searchsorted(c, half))
    below = c[k - 1] if k > 0 else 0.0
    n_k = c[k] - below
    return (k + ((half - below) / n_k if n_k > 0 else 0.5)) / len(c)


def _row_medians(c: np.ndarray) -> np.ndarray:
    """:func:`_median_of_cumulative` of every row of ``c`` at once (the same arithmetic)."""
    half = 0.5 * c[:, -1]
    k = np.sum(c < half[:, None], axis=1)  # searchsorted, left side, per row
    r = np.arange(len(c))
    below = np.where(k > 0, c[r, np.maximum(k - 1, 0)], 0.0)
    n_k = c[r, k] - below
    frac = np.divide(half - below, n_k, out=np.full(len(c), 0.5), where=n_k > 0)
    return (k + frac) / c.shape[1]


def isotonic_l1(hist: np.ndarray) -> np.ndarray:
    """Monotone non-decreasing ``phi`` per ``I`` level minimising the L1 cost of the joint histogram.

    Pool-adjacent-violators: levels are merged into blocks while a block's
    weighted median exceeds its successor's; a block's value is the median of
    its pooled distribution (the L1 optimum for a constant on the block).
    Empty levels take the value of their block. A block's pooled running sum
    is the sum of its levels' running sums (exact: the counts are whole numbers).
    """
    c = np.cumsum(np.asarray(hist, np.float64), axis=1)  # each level's running sum over the T bins

    rows = np.flatnonzero(c[:, -1] > 0)
    blocks: list[list] = []  # [first_level, last_level, median, pooled running sum (None: the level's own)]
    for i, m in zip(rows.tolist(), _row_medians(c[rows]).tolist()):
        blocks.append([i, i, m, None])
        while len(blocks) > 1 and blocks[-2][2] > blocks[-1][2]:
            b = blocks.pop()
            a = blocks[-1]
            a[3] = (c[a[0]] if a[3] is None else a[3]) + (c[b[0]] if b[3] is None else b[3])
            a[1] = b[1]
            a[2] = _median_of_cumulative(a[3])
    phi = np.full(hist.shape[0], math.nan)
    for first, last, m, _ in blocks:
        phi[first:last + 1] = m
    return _fill_nan_levels(phi)


def _fill_nan_levels(phi: np.ndarray) -> np.ndarray:
    ok = np.isfinite(phi)
    if not ok.any():
        return np.linspace(0.0, 1.0, len(phi))
    idx = np.arange(len(phi))
    return np.interp(idx, idx[ok], phi[ok])


def solve_photometric(i_vals: np.ndarray, t_vals: np.ndarray, model: str, n_i: int = 64,
                      n_t: int = 256) -> np.ndarray:
    """Lookup table ``phi`` at the centres of ``n_i`` levels of ``I`` (apply with ``apply_photometric``)."""
    centres = (np.arange(n_i) + 0.5) / n_i
    if model == "none":
        return centres
    if model == "affine":
        A = np.stack([i_vals, np.ones_like(i_vals)], axis=1)
        gain, bias = np.linalg.lstsq(A, t_vals, rcond=None)[0]
        return gain * centres + bias
    hist = joint_histogram(i_vals, t_vals, n_i, n_t)
    if model == "median":
        return _fill_nan_levels(conditional_medians(hist)[0])
    if model == "monotone":
        return isotonic_l1(hist)
    raise ValueError(f"photometric model must be one of {PHOTOMETRIC}, not {model!r}")


def apply_photometric(phi: np.ndarray, i_vals: np.ndarray) -> np.ndarray:
    """``phi`` interpolated linearly between level centres (constant beyond the end centres)."""
    n = len(phi)
    return np.interp(i_vals, (np.arange(n) + 0.5) / n, phi)


# --------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------

# Motion models as subspaces of the homography increment (p1..p8 of ``warp_from_params``):
# ``p = B q``. Similarity: q = (a, b, tx, ty), W = [[1 + a, -b, tx], [b, 1 + a, ty]].
MOTION_BASES = {
    "homography": np.eye(8),
    "affine": np.eye(8)[:, :6],
    "similarity": np.array([[1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 1, 0], [0, 1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 1],
                            [0, 0, 0, 0], [0, 0, 0, 0]], float),
    "translation": np.eye(8)[:, [2, 5]],
}


def warp_from_params(p: np.ndarray) -> np.ndarray:
    return np.array([[1.0 + p[0], p[1], p[2]], [p[3], 1.0 + p[4], p[5]], [p[6], p[7], 1.0]])


def ncc(a: np.ndarray, b: np.ndarray) -> float:
    """Normalised cross-correlation of two equally shaped arrays (0 when either is constant)."""
    a = np.asarray(a, np.float64) - np.mean(a)
    b = np.asarray(b, np.float64) - np.mean(b)
    d = math.sqrt(float((a * a).sum() * (b * b).sum()))
    return float((a * b).sum() / d) if d > 0 else 0.0


def corner_error(H_est: np.ndarray, H_true: np.ndarray, width: int, height: int) -> float:
    """Mean distance (image px) between the template's four corners mapped by the two homographies."""
    c = np.array([[0, 0, 1], [width - 1, 0, 1], [width - 1, height - 1, 1], [0, height - 1, 1]], float).T
    a, b = H_est @ c, H_true @ c
    return float(np.mean(np.linalg.norm(a[:2] / a[2] - b[:2] / b[2], axis=0)))


@dataclass
class Registration:
    H: np.ndarray  # template pixel -> image pixel
    phi: np.ndarray  # the photometric lookup (I levels -> T intensity)
    cost: float  # mean |r| over the pixels used, full resolution
    overlap: float  # fraction of template pixels used at full resolution
    iterations: int
    converged: bool
    hessian: np.ndarray = field(repr=False, default=None)  # J^T W J at the end (normalised parameters)
    residual_scale: float = math.nan  # robust sigma of the residual (1.4826 MAD)
    reason: str = ""
    last_step_px: float = math.nan  # corner motion of the last iteration at full resolution


@dataclass
class RegisterConfig:
    photometric: Annotated[str, OneOf(*PHOTOMETRIC)] = "monotone"
    norm: Annotated[str, OneOf("l1", "l2")] = "l1"  # "l1" (IRLS) or "l2"
    motion: Annotated[str, OneOf(*MOTION_BASES)] = "homography"  # or "affine", "similarity", "translation" (a subspace of the increment)
    levels: Annotated[int, Range(1, 12)] = 5
    max_iter: Annotated[tuple, Items(Range(0, 10_000), min_n=1, whole=True)] = (40, 30, 20, 12, 8, 8)  # coarsest level first
    tol_px: Positive = 0.02  # finest level: stop when the corners move less than this (pixels); the polish refines
    tol_coarse_px: Positive = 0.03  # coarser levels (the next level refines anyway)
    delta: Positive = 2e-3  # IRLS floor on |r|
    huber_k: NonNegative = 0.0  # > 0: floor at k robust sigmas of the residual (Huber-like IRLS)
    n_levels_i: Annotated[int, Range(2, 4096)] = 64
    saturation: Annotated[float, Range(0.0, 1.0)] = 0.98
    min_overlap: Annotated[float, Range(0.0, 1.0)] = 0.3
    max_pixels: Annotated[int, Range(16)] = 50_000  # per level: the strongest-gradient template pixels
    # Polish at full resolution after the pyramid: up to polish_iter iterations on polish_pixels
    # pixels with Huber weights (k robust sigmas). 0: none.
    polish_pixels: NonNegativeInt = 150_000
    polish_iter: NonNegativeInt = 1
    polish_huber_k: Positive = 1.345


def _gradient(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    import cv2

    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3, scale=1.0 / 8.0)
    gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3, scale=1.0 / 8.0)
    return gx, gy


class _Level:
    """A template at one pyramid level: its pixels, normalised coordinates, gradient and Jacobian."""

    def __init__(self, T: np.ndarray, mask: np.ndarray, saturation: float, max_pixels: int):
        h, w = T.shape
        self.shape = (h, w)
        gx, gy = _gradient(T)
        ys, xs = np.nonzero(mask & (T < saturation))
        if len(ys) > max_pixels:
            # Keep the pixels that carry the geometry: the largest template gradients. Flat pixels
            # add little to J^T W J and their cost is the same.
            g2 = gx[ys, xs] ** 2 + gy[ys, xs] ** 2
            keep = np.sort(np.argpartition(g2, len(g2) - max_pixels)[-max_pixels:])
            ys, xs = ys[keep], xs[keep]
        self.idx = (ys, xs)
        self.t = T[ys, xs].astype(np.float32)
        c, s = np.array([(w - 1) / 2.0, (h - 1) / 2.0]), max(w, h) / 2.0
        self.N = np.array([[1 / s, 0, -c[0] / s], [0, 1 / s, -c[1] / s], [0, 0, 1.0]])
        self.s = s
        self.xn = ((xs - c[0]) / s).astype(np.float32)
        self.yn = ((ys - c[1]) / s).astype(np.float32)
        self.n_all = len(ys)


def _warp_to_template(image: np.ndarray, image_mask: Optional[np.ndarray], H: np.ndarray, shape,
                      src_ok: Optional[np.ndarray] = None):
    """``I(Hx)`` on the template grid and where it is defined (inside the image and unmasked).

    ``src_ok``: the image's validity as uint8 (made once per level by the caller).
    """
    import cv2

    h, w = shape
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    Iw = cv2.warpPerspective(image, H, (w, h), flags=flags, borderMode=cv2.BORDER_REPLICATE)
    if image_mask is None:
        c = H @ np.array([[0, w - 1, w - 1, 0], [0, 0, h - 1, h - 1], [1, 1, 1, 1]], float)
        u, v = c[0] / c[2], c[1] / c[2]
        if (c[2] > 0).all() and (u >= 0).all() and (u <= image.shape[1] - 1).all() and (v >= 0).all() \
                and (v <= image.shape[0] - 1).all():
            return Iw, None  # the template's quadrilateral lies inside the image: every pixel is defined
    if src_ok is None:
        src_ok = np.ones(image.shape, np.uint8) if image_mask is None else image_mask.astype(np.uint8)
    ok = cv2.warpPerspective(src_ok, H, (w, h), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                             borderMode=cv2.BORDER_CONSTANT, borderValue=0) > 0
    return Iw, ok


def photometric_slope(phi: np.ndarray, i_vals: np.ndarray) -> np.ndarray:
    """``d phi / d I`` of the piecewise-linear lookup at ``i_vals``."""
    n = len(phi)
    slopes = np.diff(phi) * n
    k = np.clip(np.floor(i_vals * n - 0.5).astype(np.int32), 0, n - 2)
    return slopes[k].astype(np.float32)


class Pyramids:
    """The template's and the image's Gaussian pyramids (``cfg.levels``), and the template's levels with their
    warp derivatives, made once for every registration of the same pair (the basin test restarts it three times;
    measured on the real photos, tools/bench_locate.py: 1.04x per accepted fix)."""

    def __init__(self, template: np.ndarray, image: np.ndarray, template_mask: Optional[np.ndarray] = None,
                 image_mask: Optional[np.ndarray] = None, cfg: RegisterConfig = RegisterConfig()):
        import cv2

        T0 = np.ascontiguousarray(template, np.float32)
        I0 = np.ascontiguousarray(image, np.float32)
        tm0 = np.ones(T0.shape, bool) if template_mask is None else template_mask.astype(bool)
        im0 = None if image_mask is None else image_mask.astype(bool)
        self.t, self.i, self.tm, self.im = [T0], [I0], [tm0], [im0]
        for _ in range(cfg.levels - 1):
            self.t.append(cv2.pyrDown(self.t[-1]))
            self.i.append(cv2.pyrDown(self.i[-1]))
            h, w = self.t[-1].shape
            self.tm.append(cv2.resize(self.tm[-1].astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0)
            if self.im[-1] is not None:
                hi, wi = self.i[-1].shape
                self.im.append(cv2.resize(self.im[-1].astype(np.uint8), (wi, hi), interpolation=cv2.INTER_NEAREST) > 0)
            else:
                self.im.append(None)
        self.levels = cfg.levels
        self._made: dict = {}

    def level(self, lvl: int, saturation: float, max_pixels: int, motion: str) -> tuple:
        """``(_Level, Gx, Gy)`` of the template at pyramid level ``lvl`` (:func:`warp_derivatives`), made once."""
        key = (lvl, saturation, max_pixels, motion)
        if key not in self._made:
            L = _Level(self.t[lvl], self.tm[lvl], saturation, max_pixels)
            B = None if motion == "homography" else MOTION_BASES[motion].astype(np.float32)
            self._made[key] = (L, *warp_derivatives(L.xn, L.yn, B))
        return self._made[key]


def _check(cfg: RegisterConfig) -> None:
    if cfg.photometric not in PHOTOMETRIC:
        raise ValueError(f"photometric model must be one of {PHOTOMETRIC}, not {cfg.photometric!r}")
    if cfg.motion not in MOTION_BASES:
        raise ValueError(f"motion model must be one of {tuple(MOTION_BASES)}, not {cfg.motion!r}")


def register(template: np.ndarray, image: np.ndarray, H0: Optional[np.ndarray] = None,
             template_mask: Optional[np.ndarray] = None, image_mask: Optional[np.ndarray] = None,
             cfg: RegisterConfig = RegisterConfig()) -> Registration:
    """Register ``template`` to ``image`` (float32 gray in [0, 1]) from the initial homography ``H0``."""
    _check(cfg)
    return register_pyramids(Pyramids(template, image, template_mask, image_mask, cfg), H0, cfg)


def register_pyramids(pyr: Pyramids, H0: Optional[np.ndarray] = None,
                      cfg: RegisterConfig = RegisterConfig()) -> Registration:
    """:func:`register` on pyramids made already (``pyr.levels`` must be ``cfg.levels``)."""
    _check(cfg)
    if pyr.levels != cfg.levels:
        raise ValueError(f"the pyramids have {pyr.levels} levels, the configuration {cfg.levels}")
    H = np.eye(3) if H0 is None else np.asarray(H0, float).copy()
    total_iter = 0
    converged = False
    reg = None
    for lvl in range(cfg.levels - 1, -1, -1):
        S = np.diag([0.5 ** lvl, 0.5 ** lvl, 1.0])
        Hl = S @ H @ np.linalg.inv(S)
        made = pyr.level(lvl, cfg.saturation, cfg.max_pixels, cfg.motion)
        max_iter = cfg.max_iter[min(cfg.levels - 1 - lvl, len(cfg.max_iter) - 1)]
        tol = cfg.tol_px if lvl == 0 else cfg.tol_coarse_px
        Hl, it, conv, reg = _solve_level(made, pyr.i[lvl], pyr.im[lvl], Hl, max_iter, tol, cfg)
        total_iter += it
        converged = conv
        H = np.linalg.inv(S) @ Hl @ S
        if reg is None:
            return Registration(H, np.linspace(0, 1, cfg.n_levels_i), math.nan, 0.0, total_iter, False,
                                reason=f"too little overlap at pyramid level {lvl}")
    if cfg.polish_pixels > cfg.max_pixels and cfg.polish_iter > 0 and cfg.norm == "l1":
        # L1 costs a third of the efficiency of L2 under Gaussian noise (64 %), and the strongest
        # pixels are not all of them: a Huber iteration on more pixels, from the pyramid's
        # estimate, takes the error to ECC's (L2 on all pixels) where the noise is Gaussian.
        made = pyr.level(0, cfg.saturation, cfg.polish_pixels, cfg.motion)
        fine = replace(cfg, huber_k=cfg.polish_huber_k)
        Hp, it, conv, rp = _solve_level(made, pyr.i[0], pyr.im[0], H, cfg.polish_iter, cfg.tol_px, fine)
        total_iter += it
        if rp is not None:
            H, reg, converged = Hp, rp, converged or conv
    phi, cost, overlap, hess, scale, last_step = reg
    return Registration(H / H[2, 2], phi, cost, overlap, total_iter, converged, hess, scale, "", last_step)


def restart_spread(pyr: Pyramids, H: np.ndarray, shift_px: float, cfg: RegisterConfig = RegisterConfig(),
                   tol_px: float = math.inf, directions: int = 3) -> float:
    """How far registrations restarted ``shift_px`` template pixels off ``H`` end from it: a basin test.

    A true match is a fixed point of the registration with a basin around it:
    started from ``H @ Tr(shift_px * (cos a, sin a))`` at ``directions`` angles
    ``a``, it comes back. A wrong match that the pyramid stalled on (a slope the
    iterations ran out on, a shallow local minimum of the wrong place) does not:
    the restarts wander off or fall to another minimum. Returns the largest mean
    displacement of the template's corners (in template pixels, through the
    local scale of ``H``) between a restart's result and ``H``; stops at the first
    restart beyond ``tol_px``; infinity when a restart fails. ``pyr``: the pair's :class:`Pyramids` (those of the
    registration that gave ``H``).
    """
    h, w = pyr.t[0].shape
    corners = np.array([[0, 0, 1], [w - 1, 0, 1], [w - 1, h - 1, 1], [0, h - 1, 1]], float).T

    def mapped(M):
        p = M @ corners
        return p[:2] / p[2]

    ref = mapped(H)
    scale = math.sqrt(abs(np.linalg.det((H / H[2, 2])[:2, :2])))  # image px per template px near the template
    worst = 0.0
    for k in range(directions):
        a = 2 * math.pi * k / directions
        start = H @ np.array([[1, 0, shift_px * math.cos(a)], [0, 1, shift_px * math.sin(a)], [0, 0, 1.0]])
        reg = register_pyramids(pyr, start, cfg)
        if reg.reason:
            return math.inf
        worst = max(worst, float(np.mean(np.linalg.norm(mapped(reg.H) - ref, axis=0))) / max(scale, 1e-9))
        if worst > tol_px:
            break
    return worst


def warp_derivatives(xn: np.ndarray, yn: np.ndarray, B: Optional[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """``(Gx, Gy)``, ``(N, m)``: the derivatives of the normalised warp's x and y at ``(xn, yn)`` by p1..p8 at
    ``p = 0``, in the motion's subspace ``p = B q`` (``B`` None: all eight). The Jacobian of a residual is
    then ``J = tx Gx + ty Gy`` with ``(tx, ty)`` the image gradient scaled by the photometric slope."""
    one, zero = np.ones_like(xn), np.zeros_like(xn)
    Gx = np.stack([xn, yn, one, zero, zero, zero, -xn * xn, -xn * yn], axis=1)
    Gy = np.stack([zero, zero, zero, xn, yn, one, -xn * yn, -yn * yn], axis=1)
    return (Gx, Gy) if B is None else (Gx @ B, Gy @ B)


def _solve_level(made: tuple, image, image_mask, H, max_iter: int, tol_px: float, cfg: RegisterConfig):
    """Forward-compositional IRLS Gauss-Newton at one level: ``H <- H N^-1 W(dp) N``; ``made`` the template's
    ``(_Level, Gx, Gy)`` there (:meth:`Pyramids.level`).

    ``r = phi(I(Hx)) - T(x)``, ``J = phi'(I_w) grad(I_w) dW/dp`` with the
    gradient of the image *warped into the template grid* (so the Jacobian
    is taken at ``p = 0`` of the composed warp) and ``phi`` solved again in
    every iteration. When ``phi`` is nearly flat (far from alignment) the
    Jacobian shrinks with it and the steps stay honest.
    """
    import cv2

    L, Gx, Gy = made
    corners = np.array([[0, 0, 1], [L.shape[1] - 1, 0, 1], [L.shape[1] - 1, L.shape[0] - 1, 1],
                        [0, L.shape[0] - 1, 1]], float).T
    Ninv = np.linalg.inv(L.N)
    B = None if cfg.motion == "homography" else MOTION_BASES[cfg.motion].astype(np.float32)
    ys, xs = L.idx
    conv = False
    it = 0
    state = None
    src_ok = np.ones(image.shape, np.uint8) if image_mask is None else image_mask.astype(np.uint8)
    for it in range(1, max_iter + 1):
        Iw, okw = _warp_to_template(image, image_mask, H, L.shape, src_ok)
        vals = Iw[ys, xs]
        ok = vals < cfg.saturation
        if okw is not None:
            ok &= okw[ys, xs]
        n_ok = int(ok.sum())
        if n_ok < max(cfg.min_overlap * L.n_all, 50):
            return H, it, False, None
        all_ok = n_ok == len(ok)
        t_ok, i_ok = (L.t, vals) if all_ok else (L.t[ok], vals[ok])
        phi = solve_photometric(i_ok, t_ok, cfg.photometric, cfg.n_levels_i)
        r = (apply_photometric(phi, vals) - L.t).astype(np.float32)
        gx = cv2.Sobel(Iw, cv2.CV_32F, 1, 0, ksize=3, scale=1.0 / 8.0)[ys, xs]
        gy = cv2.Sobel(Iw, cv2.CV_32F, 0, 1, ksize=3, scale=1.0 / 8.0)[ys, xs]
        d = photometric_slope(phi, vals) * np.float32(L.s)
        tx, ty = gx * d, gy * d
        J = tx[:, None] * Gx + ty[:, None] * Gy
        if cfg.norm == "l1":
            delta = cfg.delta
            if cfg.huber_k > 0:
                delta = max(delta, cfg.huber_k * 1.4826 * float(np.median(np.abs(r[ok] if not all_ok else r))))
            w = 1.0 / np.maximum(np.abs(r), np.float32(delta))
        else:
            w = np.ones_like(r)
        if not all_ok:
            w[~ok] = 0.0
            r[~ok] = 0.0
        Jw = J * w[:, None]
        A = (Jw.T @ J).astype(np.float64)
        b = (Jw.T @ r).astype(np.float64)
        try:
            dp = -np.linalg.solve(A, b)
        except np.linalg.LinAlgError:
            return H, it, False, None
        if B is not None:
            dp = B @ dp
        state = (phi, r, ok, n_ok / L.n_all, A)
        H_new = H @ Ninv @ warp_from_params(dp) @ L.N
        H_new /= H_new[2, 2]
        a, c = H @ corners, H_new @ corners
        step = float(np.max(np.linalg.norm(a[:2] / a[2] - c[:2] / c[2], axis=0)))
        H = H_new
        if not np.isfinite(step):
            return H, it, False, None
        if step < tol_px:
            conv = True
            break
    if state is not None:
        phi, r, ok, overlap, A = state
        abs_r = np.abs(r[ok])
        state = (phi, float(abs_r.mean()), overlap, A, 1.4826 * float(np.median(abs_r)), step)
    return H, it, conv, state
