"""Local features, hand-made and learned, matching the real Brighton photos to their orthophoto with no prior but
the altitude: the comparison behind ``navfuse locate``'s global stage (a masked correlation, not features).

    python tools/bench_features_real.py [--data ../shared/data/real] [--up 2] [--json OUT]

Each photo (all 12) is scaled to the map's ground resolution from its EXIF altitude and focal length (the map
upsampled ``--up`` times, cubic), the two are matched by detector + descriptor (brute force, Lowe's ratio 0.85),
and a homography is fitted by ``cv2.USAC_MAGSAC`` (3 px). Scored: where the photo's principal point lands on
the ground against the structure-from-motion camera's principal ray on the same flat ground, in metres, and
the inliers. A photo counts as *right* with at least 12 inliers and under 5 m.

The learned descriptors (BEBLID and TEBLID, boosted; VGG, convex-optimised; BoostDesc) ship with their weights
inside ``opencv-contrib-python-headless``; where ``cv2.xfeatures2d`` is missing they are skipped (to run them
without changing the venv: ``pip install --no-deps --target /tmp/cvc opencv-contrib-python-headless`` and
``PYTHONPATH=/tmp/cvc``). CNN matchers (LoFTR, SuperPoint/LightGlue through kornia) fetch their weights from the
web at first use, which this machine cannot reach; no wheel in the registry carries them.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from navfuse.bench import real  # noqa: E402
from navfuse.io.photo_meta import read_photo_meta  # noqa: E402
from navfuse.register.locate import PhotoLocator  # noqa: E402

RIGHT_M, RIGHT_INLIERS = 5.0, 12


def _combos(cv2) -> dict:
    """``name -> (detector, descriptor, norm)`` factories."""
    out = {"sift+sift": (lambda: cv2.SIFT_create(4000), cv2.SIFT_create, cv2.NORM_L2),
           "orb+orb": (lambda: cv2.ORB_create(4000), cv2.ORB_create, cv2.NORM_HAMMING)}
    x = getattr(cv2, "xfeatures2d", None)
    if x is not None:
        out.update({"orb+teblid": (lambda: cv2.ORB_create(4000), lambda: x.TEBLID_create(1.0), cv2.NORM_HAMMING),
                    "sift+teblid": (lambda: cv2.SIFT_create(4000), lambda: x.TEBLID_create(1.0), cv2.NORM_HAMMING),
                    "orb+beblid": (lambda: cv2.ORB_create(4000), lambda: x.BEBLID_create(1.0), cv2.NORM_HAMMING),
                    "sift+beblid": (lambda: cv2.SIFT_create(4000), lambda: x.BEBLID_create(1.0), cv2.NORM_HAMMING),
                    "sift+vgg": (lambda: cv2.SIFT_create(4000), x.VGG_create, cv2.NORM_L2),
                    "sift+boostdesc": (lambda: cv2.SIFT_create(4000), x.BoostDesc_create, cv2.NORM_HAMMING)})
    return out


def _match(cv2, small, M, V, make) -> tuple:
    """``(H photo-small px -> map-up px or None, inliers)``."""
    detector, descriptor, norm = make
    det, desc = detector(), descriptor()
    k1, d1 = desc.compute(small, det.detect(small, None))
    k2, d2 = desc.compute(M, det.detect(M, V))
    if d1 is None or d2 is None or len(k1) < 4 or len(k2) < 4:
        return None, 0
    pairs = cv2.BFMatcher(norm).knnMatch(d1, d2, k=2)
    good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < 0.85 * p[1].distance]
    if len(good) < 4:
        return None, len(good)
    P1 = np.float32([k1[g.queryIdx].pt for g in good])
    P2 = np.float32([k2[g.trainIdx].pt for g in good])
    H, inl = cv2.findHomography(P1, P2, cv2.USAC_MAGSAC, 3.0)
    return (None, 0) if H is None else (H, int(inl.sum()))


def main() -> int:
    import cv2

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data" / "real"))
    ap.add_argument("--up", type=float, default=2.0, help="the map upsampled this many times")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    d, rows, truth, world = real._load_brighton(Path(a.data))
    names_inside = {n for n in truth if real._inside_fraction(world, rows[n], read_photo_meta(d / "images" / n))
                    >= real.INSIDE_FRACTION}
    loc = PhotoLocator(world)
    fe = loc._front_end(5.0)
    M = cv2.resize((np.clip(fe.map_gray, 0, 1) * 255).astype(np.uint8), None, fx=a.up, fy=a.up,
                   interpolation=cv2.INTER_CUBIC)
    V = cv2.resize(fe.map_valid.astype(np.uint8), None, fx=a.up, fy=a.up, interpolation=cv2.INTER_NEAREST)
    A = loc._px_to_en(world.frame.lla_to_enu(*truth[sorted(truth)[0]][:3]))  # map px -> (e, n): one small map
    combos = _combos(cv2)
    table = {k: [] for k in combos}
    for name in sorted(truth):
        meta, r = read_photo_meta(d / "images" / name), rows[name]
        K = meta.K()
        s = float(r["rel_alt"]) / K[0, 0] / (fe.gsd_m / a.up)  # photo px per map-up px
        small = cv2.resize(cv2.imread(str(d / "images" / name), cv2.IMREAD_GRAYSCALE), None, fx=s, fy=s,
                           interpolation=cv2.INTER_AREA)
        lat, lon, alt, R = truth[name]
        p = world.frame.lla_to_enu(lat, lon, alt)
        ray = R @ np.array([0.0, 0.0, 1.0])
        gt = (p + (float(world.height_reference(p[0], p[1])) - p[2]) / ray[2] * ray)[:2]
        for key, make in combos.items():
            t0 = time.perf_counter()
            H, n = _match(cv2, small, M, V, make)
            ms = (time.perf_counter() - t0) * 1e3
            err = None
            if H is not None:
                c = H @ np.array([K[0, 2] * s, K[1, 2] * s, 1.0])
                err = round(float(np.hypot(*(A @ np.r_[c[:2] / c[2] / a.up, 1.0] - gt))), 2)
            table[key].append({"file": name, "inside": name in names_inside, "inliers": n, "error_m": err,
                               "ms": round(ms, 1)})
    summary = {k: {"right": sum(1 for t in v if t["error_m"] is not None and t["error_m"] < RIGHT_M
                               and t["inliers"] >= RIGHT_INLIERS),
                   "right_inside": sum(1 for t in v if t["inside"] and t["error_m"] is not None
                                       and t["error_m"] < RIGHT_M and t["inliers"] >= RIGHT_INLIERS),
                   "inliers_max": max(t["inliers"] for t in v),
                   "ms_median": round(float(np.median([t["ms"] for t in v])), 1)} for k, v in table.items()}
    out = {"up": a.up, "photos": len(truth), "photos_inside": len(names_inside), "learned": "xfeatures2d" in dir(cv2),
           "summary": summary, "per_photo": table}
    for k, v in summary.items():
        print(f"{k:15s} right {v['right']:2d}/{len(truth)} (inside {v['right_inside']}/{len(names_inside)}), "
              f"inliers at most {v['inliers_max']:3d}, {v['ms_median']:.0f} ms")
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
