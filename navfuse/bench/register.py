"""`navfuse bench register`: the seed thesis's registration protocol on real aerial images.

Protocol (after Baker & Matthews 2004 and Evangelidis & Psarakis 2008, as the
thesis uses it): from a real image ``B`` a 512x512 template ``T(x) = B(x + o)``
is cut; its four corners are displaced by ``N(0, sigma^2)`` px each, which
defines the true homography ``H`` (template -> image); the image is
``I(y) = f(B(o + H^-1 y)) + n`` with a photometric change ``f`` (none; affine
``0.6 I + 0.25``; gamma ``I^2.5``; a sigmoid ``1 / (1 + exp(-10 (I - 0.5)))``
rescaled to [0, 1]) and Gaussian noise of sigma 0.01. Every method starts from
the undisplaced placement ``H0 = translation(o)``. Scores: mean corner error
(px) against ``H``, success (error < 1 px), median time (ms). Seeded.

Methods in the same run: ``navfuse`` (register.ortho, L1 with the monotone
photometric map), ``ecc`` (OpenCV ``findTransformECC``, homography, 3-level
pyramid), ``lk_gain_bias`` (inverse-compositional Lucas-Kanade with an L2
gain-and-bias model: register.ortho with ``photometric="affine", norm="l2"``),
``sift_magsac`` and ``orb_magsac`` (features, ratio test, ``cv2.USAC_MAGSAC``).
"""
from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from navfuse.register.features import feature_homography
from navfuse.register.ortho import RegisterConfig, corner_error, register
from navfuse.terrain.ortho import read_geotiff_rgb

SIZE = 512
SIGMAS = (2, 4, 8, 16, 24, 32)
PHOTOMETRIC = ("none", "affine", "gamma", "sigmoid")
METHODS = ("navfuse", "ecc", "lk_gain_bias", "sift_magsac", "orb_magsac")


def photometric_change(x: np.ndarray, kind: str) -> np.ndarray:
    if kind == "none":
        return x
    if kind == "affine":
        return 0.6 * x + 0.25
    if kind == "gamma":
        return np.power(np.clip(x, 0, 1), 2.5)
    if kind == "sigmoid":
        s = 1.0 / (1.0 + np.exp(-10.0 * (x - 0.5)))
        lo, hi = 1.0 / (1.0 + math.exp(5.0)), 1.0 / (1.0 + math.exp(-5.0))
        return (s - lo) / (hi - lo)
    raise ValueError(kind)


def make_trial(base: np.ndarray, sigma: float, kind: str, rng: np.random.Generator, noise: float = 0.01):
    """``(T, I, H_true, H0)`` for one trial; ``base`` is float32 gray in [0, 1], at least 2*SIZE square."""
    import cv2

    o = (base.shape[1] - SIZE) / 2.0, (base.shape[0] - SIZE) / 2.0
    ox, oy = int(o[0]), int(o[1])
    T = np.ascontiguousarray(base[oy:oy + SIZE, ox:ox + SIZE])
    c = np.array([[0, 0], [SIZE - 1, 0], [SIZE - 1, SIZE - 1], [0, SIZE - 1]], np.float32)
    d = c + np.float32([ox, oy]) + rng.normal(0.0, sigma, (4, 2)).astype(np.float32)
    H_true = cv2.getPerspectiveTransform(c, d).astype(np.float64)
    M = np.array([[1, 0, ox], [0, 1, oy], [0, 0, 1.0]]) @ np.linalg.inv(H_true)
    warped = cv2.warpPerspective(base, M, (base.shape[1], base.shape[0]), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                 borderMode=cv2.BORDER_REFLECT)
    I = photometric_change(warped, kind) + rng.normal(0.0, noise, warped.shape)
    H0 = np.array([[1, 0, ox], [0, 1, oy], [0, 0, 1.0]])
    return T, np.clip(I, 0, 1).astype(np.float32), H_true, H0


def run_navfuse(T, I, H0):
    return register(T, I, H0).H


def run_lk_gain_bias(T, I, H0):
    return register(T, I, H0, cfg=RegisterConfig(photometric="affine", norm="l2", levels=3)).H


def run_ecc(T, I, H0, levels: int = 3):
    import cv2

    H = H0.astype(np.float32).copy()
    pt, pi = [T], [I]
    for _ in range(levels - 1):
        pt.append(cv2.pyrDown(pt[-1]))
        pi.append(cv2.pyrDown(pi[-1]))
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-5)
    for lvl in range(levels - 1, -1, -1):
        S = np.diag([0.5 ** lvl, 0.5 ** lvl, 1.0]).astype(np.float32)
        Hl = S @ H @ np.linalg.inv(S)
        try:
            _, Hl = cv2.findTransformECC(pt[lvl], pi[lvl], Hl.astype(np.float32), cv2.MOTION_HOMOGRAPHY, crit, None, 1)
        except cv2.error:
            pass  # ECC throws when it diverges; keep the last estimate (scored as it is)
        H = np.linalg.inv(S) @ Hl @ S
    return H.astype(np.float64)


def run_features(T, I, H0, kind: str):
    H, _ = feature_homography(T, I, kind)
    return H0 if H is None else H


RUNNERS: dict[str, Callable] = {
    "navfuse": run_navfuse, "ecc": run_ecc, "lk_gain_bias": run_lk_gain_bias,
    "sift_magsac": lambda T, I, H0: run_features(T, I, H0, "sift"),
    "orb_magsac": lambda T, I, H0: run_features(T, I, H0, "orb"),
}


def bench_images(shared_data: Optional[Path] = None) -> dict[str, np.ndarray]:
    """1024x1024 gray crops: the bundled Swellendam farmland, and a Turku tile when the data is here."""
    import cv2


    repo = Path(__file__).resolve().parents[2]
    sw = read_geotiff_rgb(repo / "logs" / "world_swellendam" / "ortho_south_3420B.tif")
    g = sw.gray()
    out = {"swellendam": np.ascontiguousarray(g[1400:2424, 37:1061])}
    shared = shared_data or repo.parent / "shared" / "data"
    tile = shared / "world" / "turku" / "sat_map_03.png"
    if tile.is_file():
        img = cv2.imread(str(tile), cv2.IMREAD_GRAYSCALE).astype(np.float32) / 255.0
        h, w = img.shape
        s = 1024 / min(h, w)
        img = cv2.resize(img, (int(round(w * s)), int(round(h * s))), interpolation=cv2.INTER_AREA)
        y0, x0 = (img.shape[0] - 1024) // 2, (img.shape[1] - 1024) // 2
        out["turku"] = np.ascontiguousarray(img[y0:y0 + 1024, x0:x0 + 1024])
    return out


def run_register_bench(trials: int = 8, seed: int = 1, methods=METHODS, sigmas=SIGMAS, kinds=PHOTOMETRIC,
                       progress=None) -> dict:
    images = bench_images()
    cells = []
    for name, base in images.items():
        for kind in kinds:
            for sigma in sigmas:
                rng = np.random.default_rng([seed, int(sigma), PHOTOMETRIC.index(kind), len(name)])
                cases = [make_trial(base, sigma, kind, rng) for _ in range(trials)]
                for method in methods:
                    errs, times = [], []
                    for T, I, H_true, H0 in cases:
                        t0 = time.perf_counter()
                        H = RUNNERS[method](T, I, H0)
                        times.append(time.perf_counter() - t0)
                        e = corner_error(H, H_true, SIZE, SIZE)
                        errs.append(e if np.isfinite(e) else 1e6)
                    errs = np.array(errs)
                    cells.append({"image": name, "photometric": kind, "sigma": sigma, "method": method,
                                  "mce_px": float(np.mean(errs)), "mce_px_converged": float(np.mean(errs[errs < 1]))
                                  if (errs < 1).any() else None,
                                  "success": float(np.mean(errs < 1.0)), "time_ms": 1e3 * float(np.median(times)),
                                  "trials": trials})
                    if progress:
                        progress(cells[-1])
    return {"protocol": {"size": SIZE, "sigmas": list(sigmas), "photometric": list(kinds), "noise": 0.01,
                         "trials": trials, "seed": seed, "images": list(images)}, "cells": cells}


def markdown_table(result: dict, max_sigma_for_error: float = 24) -> str:
    """Per image and photometric change: each method's mean corner error of the converged trials
    (sigma <= ``max_sigma_for_error``), its lowest success rate over all sigmas, its median time."""
    cells = result["cells"]
    rows = ["| image | photometric | " + " | ".join(METHODS) + " |", "|---|---|" + "---|" * len(METHODS)]
    for img in result["protocol"]["images"]:
        for kind in result["protocol"]["photometric"]:
            out = []
            for m in METHODS:
                cs = [c for c in cells if c["image"] == img and c["photometric"] == kind and c["method"] == m]
                if not cs:
                    out.append("-")
                    continue
                errs = [c["mce_px_converged"] for c in cs if c["sigma"] <= max_sigma_for_error
                        and c["mce_px_converged"] is not None]
                mce = f"{np.mean(errs):.4f}" if errs else "-"
                out.append(f"{mce} / {min(c['success'] for c in cs):.2f} / {np.median([c['time_ms'] for c in cs]):.0f}")
            rows.append(f"| {img} | {kind} | " + " | ".join(out) + " |")
    return "\n".join(rows)
