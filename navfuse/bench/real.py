"""``navfuse bench real``: real photos and a real video located against real maps.

**Photos** (scored against structure from motion):

``DIR/brighton_beach/`` (the layout of ``../shared/data/real``): ``images/*.JPG``, ``photos.csv`` (the
photos' XMP fields: GPS position, absolute and relative altitude, gimbal yaw), ``shots.geojson`` (each
photo's structure-from-motion camera: position in lon/lat/alt, rotation as OpenCV's camera-from-world
angle-axis in a local east-north-up frame) and ``orthophoto_0p5m.tif``.

**Priors** (seeded): the true position moved ``d`` = 5, 10, 20, 30 m along a random bearing, the true
attitude turned by a random 1-5 deg about a random axis; given with sigmas 30 m and 5 deg (``navfuse bench
real --offsets``, ``--turn``, ``--prior-sigma`` widen them: the issue's 50 m and 10 deg). The ground is
flat at the take-off point's altitude (absolute less relative altitude, the photos' median).

**Inside**: a photo whose footprint from its own XMP prior (position, nadir, its height above the take-off
point) lies at least 75 % on the map's valid pixels. The success rate counts only those; every other photo
must be fixed or refused with a reason.

Figures: success rate, horizontal error (median, the largest accepted), the accepted fixes inside their own
3-sigma (``d^T P^-1 d <= chi2(2, 0.9973)``), the attitude error (it includes the ~0.7 deg between the
reconstruction's frame and true north if that frame is UTM grid north), time per photo.

**Video** (``DIR/aerial_template_matching/``: a nadir video and an orthomosaic of another flight, no camera
model and no per-frame truth; :mod:`navfuse.register.video_track`, as ``navfuse locate --video`` runs it):
frames at 2 Hz searched as similarities of the map (scale, heading, place), the first over the whole map, each
later one within 30 m of the previous fix, 5 % of its scale, and the heading a multirotor turns to at 30 deg/s
since it (the video's drone turns more than 6 deg between two samples at the roundabout); a frame is fixed
when its best match beats the best one more than 15 m away by Lowe's ratio. Figures: the fixed fraction, each
fix's distance from a smoothed track (p95), and the largest speed between consecutive fixes over the track's.

**Either set alone**: ``DIR`` may hold only one of the two folders (another set of photos in the same layout,
scored the same way); the other is skipped, and the JSON's ``skipped`` says why. A folder that is there but
lacks a file is an error naming it.

**The simulated benches in the same run** (:mod:`navfuse.bench.sim_guard`; ``--no-sim`` leaves them out):
``bench register``, ``bench render`` and the camera fixes end to end, so a change made for real photos shows
what it costs on the simulated frames.
"""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from navfuse.geo import rot_axis
from navfuse.io.camera_csv import Intrinsics
from navfuse.io.photo_meta import PhotoError, read_photo_meta
from navfuse.register.locate import LocateConfig, PhotoLocator, PhotoPrior, R_enu_cam_of_angles, angles_of_R_enu_cam
from navfuse.register.video_track import TrackConfig, track_figures, track_video
from navfuse.stats import chi2_threshold
from navfuse.terrain.ortho import read_projected_map
from navfuse.terrain.world import world_from_geotiff

OFFSETS_M = (5.0, 10.0, 20.0, 30.0)
TURN_DEG = (1.0, 5.0)  # the prior's attitude turned by a uniform angle in this range
PRIOR_SIGMA = (30.0, 5.0)  # the sigmas the prior is given with: horizontal m, attitude deg
INSIDE_FRACTION = 0.75
PHOTOS_DIR, VIDEO_DIR = "brighton_beach", "aerial_template_matching"


class RealDataError(ValueError):
    pass


def _truth(shots_path: Path) -> dict:
    """``name -> (lat, lon, alt, R_enu_cam)`` from shots.geojson (module doc); :class:`RealDataError` naming the
    feature that lacks what is expected."""
    import cv2

    try:
        features = json.loads(shots_path.read_text())["features"]
    except (ValueError, KeyError, TypeError) as exc:
        raise RealDataError(f"{shots_path}: expected GeoJSON with a 'features' list ({exc})") from None
    out = {}
    for i, f in enumerate(features):
        try:
            lon, lat, alt = f["geometry"]["coordinates"]
            R_cam_world = cv2.Rodrigues(np.asarray(f["properties"]["rotation"], float).reshape(3))[0]
            out[f["properties"]["filename"]] = (float(lat), float(lon), float(alt), R_cam_world.T)
        except (KeyError, TypeError, ValueError) as exc:
            raise RealDataError(f"{shots_path}: feature {i}: expected geometry.coordinates [lon, lat, alt] and "
                                f"properties filename and rotation (3 angle-axis values) ({exc!r})") from None
    return out


def _rows(csv_path: Path) -> dict:
    """``name -> row`` of photos.csv; :class:`RealDataError` naming the line whose altitudes are not numbers."""
    with open(csv_path, newline="") as f:
        rows = {}
        for line, r in enumerate(csv.DictReader(f), start=2):
            try:
                for key in ("lat", "lon", "abs_alt", "rel_alt", "gimbal_yaw"):
                    float(r[key])
            except (KeyError, TypeError, ValueError):
                raise RealDataError(f"{csv_path}: line {line}: expected numbers in name, lat, lon, abs_alt, "
                                    f"rel_alt, gimbal_yaw, got {dict(r)}") from None
            rows[r["name"]] = r
    if not rows:
        raise RealDataError(f"{csv_path}: no photos in it")
    return rows


def footprint_inside(world, lat: float, lon: float, alt: float, agl_m: float, K: np.ndarray, width: int,
                     height: int, yaw_deg: float) -> float:
    """The fraction of a nadir footprint (a 9 x 9 grid of its pixels on flat ground ``agl_m`` below) that lands
    on valid map pixels."""
    p = world.frame.lla_to_enu(lat, lon, alt)
    R = R_enu_cam_of_angles(yaw_deg, -90.0, 0.0)
    u, v = np.meshgrid(np.linspace(0, width - 1, 9), np.linspace(0, height - 1, 9))
    rays = R @ np.linalg.solve(K, np.stack([u.ravel(), v.ravel(), np.ones(u.size)]))
    g = p[:, None] + rays * (agl_m / -rays[2])
    la, lo, _ = world.frame.enu_to_lla(g.T)
    c, r = world.ortho.grid.colrow(la, lo)
    c, r = np.round(c).astype(int), np.round(r).astype(int)
    ok = (c >= 0) & (r >= 0) & (c < world.ortho.grid.width) & (r < world.ortho.grid.height)
    inside = np.zeros(c.shape, bool)
    inside[ok] = world.ortho.valid[r[ok], c[ok]]
    return float(inside.mean())


def perturbed_prior(world, truth: tuple, d_m: float, rng: np.random.Generator, sigma_h_m: float = 30.0,
                    sigma_ang_deg: float = 5.0, turn_deg: tuple = TURN_DEG) -> PhotoPrior:
    """The truth moved ``d_m`` along a random bearing and turned by a uniform ``turn_deg`` (from, to) about a
    random axis (module doc)."""
    lat, lon, alt, R_enu_cam = truth
    b = rng.uniform(0.0, 2.0 * math.pi)
    p = world.frame.lla_to_enu(lat, lon, alt) + np.array([d_m * math.sin(b), d_m * math.cos(b), 0.0])
    axis = rng.normal(size=3)
    R = rot_axis(axis, math.radians(rng.uniform(*turn_deg))) @ R_enu_cam
    yaw, pitch, roll = angles_of_R_enu_cam(R)
    la, lo, al = world.frame.enu_to_lla(p)
    return PhotoPrior(float(la), float(lo), float(al), yaw, pitch, roll, sigma_h_m, sigma_ang_deg)


def _load_brighton(data: Path) -> tuple:
    """``(d, rows, truth, world)`` of the Brighton set under ``data`` (module doc): its folder, the XMP rows by
    name, the structure-from-motion truth by name, and the map with the ground flat at the take-off altitude."""
    d = Path(data) / PHOTOS_DIR
    need = [d / "images", d / "photos.csv", d / "shots.geojson", d / "orthophoto_0p5m.tif"]
    missing = [str(p) for p in need if not p.exists()]
    if missing:
        raise RealDataError(f"{d}: missing {', '.join(missing)} (the layout of ../shared/data/real/brighton_beach)")
    rows = _rows(d / "photos.csv")
    ground = float(np.median([float(r["abs_alt"]) - float(r["rel_alt"]) for r in rows.values()]))
    return d, rows, _truth(d / "shots.geojson"), world_from_geotiff(d / "orthophoto_0p5m.tif", ground)


def _inside_fraction(world, row: dict, meta) -> float:
    """How much of a photo's footprint from its own XMP prior lies on the map (module doc, "Inside")."""
    return footprint_inside(world, float(row["lat"]), float(row["lon"]), float(row["abs_alt"]), float(row["rel_alt"]),
                            meta.K(), meta.width, meta.height, float(row["gimbal_yaw"]))


def brighton_inside(data: Path) -> tuple:
    """``(world, [(name, PhotoMeta, truth)])``: the Brighton map (ground flat at the photos' take-off altitude)
    and the photos whose footprint is at least ``INSIDE_FRACTION`` on it, for the tools that time them."""
    d, rows, truth, world = _load_brighton(data)
    inside = []
    for name in sorted(truth):
        meta = read_photo_meta(d / "images" / name)
        if _inside_fraction(world, rows[name], meta) >= INSIDE_FRACTION:
            inside.append((name, meta, truth[name]))
    return world, inside


def _open_photo(d: Path, name: str, rows: dict):
    """``(PhotoMeta, grey image)`` of a shot, or the reason it cannot be scored (a str)."""
    import cv2

    if name not in rows:
        return "no row in photos.csv"
    try:
        meta = read_photo_meta(d / "images" / name)
    except PhotoError as exc:
        return str(exc)
    img = cv2.imread(str(d / "images" / name), cv2.IMREAD_GRAYSCALE)
    return (meta, img) if img is not None else f"{d / 'images' / name}: not an image OpenCV can read"


def _scored(res, truth: tuple, p_true: np.ndarray, gate: float) -> dict:
    """An accepted fix's error against the truth: horizontal, attitude, and whether inside its own 3 sigma."""
    e = (res.p_enu - p_true)[:2]
    dR = R_enu_cam_of_angles(res.yaw_deg, res.pitch_deg, res.roll_deg).T @ truth[3]
    return {"error_h_m": round(float(np.hypot(*e)), 3), "sigma_h_m": round(res.sigma_h_m, 3),
            "within_3sigma": bool(e @ np.linalg.solve(res.cov_enu[:2, :2], e) <= gate),
            "attitude_error_deg": round(math.degrees(math.acos(np.clip((np.trace(dR) - 1) / 2, -1, 1))), 3)}


def run_brighton(data: Path, seeds: int = 2, offsets=OFFSETS_M, cfg: Optional[LocateConfig] = None,
                 progress: Optional[Callable] = None, turn_deg: tuple = TURN_DEG, prior_sigma: tuple = PRIOR_SIGMA) -> dict:
    """The Brighton photos (module doc): ``seeds`` priors per offset per photo, turned by ``turn_deg`` and given
    with ``prior_sigma`` (m, deg). A shot whose photo is missing or unreadable, or has no row in photos.csv, is
    listed with the reason and not scored."""
    d, rows, truth, world = _load_brighton(data)
    loc = PhotoLocator(world, cfg)
    gate = chi2_threshold(2, 1.0 - 0.9973)
    photos, trials = [], []
    for name in sorted(truth):
        opened = _open_photo(d, name, rows)
        if isinstance(opened, str):
            photos.append({"file": name, "skipped": opened, "inside": False})
            continue
        meta, img = opened
        K = meta.K()
        frac = _inside_fraction(world, rows[name], meta)
        t = truth[name]
        p_true = world.frame.lla_to_enu(t[0], t[1], t[2])
        photos.append({"file": name, "footprint_inside": round(frac, 3), "inside": frac >= INSIDE_FRACTION})
        for k, off in enumerate(offsets):
            for s in range(seeds):
                rng = np.random.default_rng([hash_name(name), k, s])
                prior = perturbed_prior(world, t, off, rng, *prior_sigma, turn_deg)
                res = loc.locate(img, Intrinsics(K, meta.width, meta.height), prior)
                row = {"file": name, "inside": frac >= INSIDE_FRACTION, "offset_m": off, "seed": s,
                       "accepted": res.accepted, "reason": res.reason, "ms": res.ms}
                if res.accepted:
                    row.update(_scored(res, t, p_true, gate))
                trials.append(row)
                if progress:
                    progress(row)
    if not trials:
        raise RealDataError(f"{d}: no photo could be scored ({'; '.join(p['file'] + ': ' + p['skipped'] for p in photos)})")
    priors = {"offsets_m": list(offsets), "turn_deg": list(turn_deg), "sigma_h_m": prior_sigma[0],
              "sigma_ang_deg": prior_sigma[1], "seeds": seeds}
    return {"brighton": summarize(photos, trials), "priors": priors, "photos": photos, "trials": trials}


def run_video(data: Path, cfg: Optional[TrackConfig] = None, progress: Optional[Callable] = None) -> dict:
    """``DIR/aerial_template_matching/``: the video's frames against the orthomosaic of another flight, tracked
    by :func:`navfuse.register.video_track.track_video` (module doc), and the track's figures."""
    d = Path(data) / VIDEO_DIR
    video, ortho = d / "flight_nadir.mp4", d / "orthomosaic_0p5m.tif"
    missing = [str(p) for p in (video, ortho) if not p.exists()]
    if missing:
        raise RealDataError(f"{d}: missing {', '.join(missing)}")
    m = read_projected_map(ortho)
    rows = track_video(str(video), m, cfg, progress)
    return {"video": track_figures(rows), "video_frames": rows, "video_map_crs": m.crs}


def sets_present(data: Path, video: bool = True) -> tuple[list, dict]:
    """``(sets to run, {set: why skipped})`` of ``DIR`` (module doc): ``"photos"`` where ``DIR/brighton_beach/``
    exists, ``"video"`` where ``DIR/aerial_template_matching/`` does (and ``video``), so that another set of
    photos in the same layout is scored alone; a folder that exists is checked for its files when it runs.
    :class:`RealDataError` when neither is there."""
    data = Path(data)
    if not (data / PHOTOS_DIR).is_dir() and not (data / VIDEO_DIR).is_dir():
        raise RealDataError(f"{data}: neither {PHOTOS_DIR}/ nor {VIDEO_DIR}/ in it (the layout of ../shared/data/real)")
    run, skipped = [], {}
    for name, sub, wanted in (("photos", PHOTOS_DIR, True), ("video", VIDEO_DIR, video)):
        if not wanted:
            skipped[name] = "left out (--no-video)"
        elif not (data / sub).is_dir():
            skipped[name] = f"no {data / sub}"
        else:
            run.append(name)
    return run, skipped


def hash_name(name: str) -> int:
    """A stable seed from a file name (Python's ``hash`` of a string changes between runs)."""
    return int.from_bytes(name.encode()[:8].ljust(8, b"\0"), "little")


def summarize(photos: list, trials: list) -> dict:
    """The issue's figures over the trials (module doc)."""
    inside = [t for t in trials if t["inside"]]
    acc = [t for t in trials if t["accepted"]]
    acc_in = [t for t in inside if t["accepted"]]
    errs = [t["error_h_m"] for t in acc]
    by_offset = {}
    for t in inside:
        b = by_offset.setdefault(f"{t['offset_m']:g}", [0, 0])
        b[0] += 1
        b[1] += t["accepted"]
    reasons: dict = {}
    for t in trials:
        if not t["accepted"]:
            key = t["reason"].split(":")[0].split("(")[0].strip()
            reasons[key] = reasons.get(key, 0) + 1
    return {"photos": len(photos), "photos_inside": sum(p["inside"] for p in photos),
            "photos_skipped": sum(1 for p in photos if "skipped" in p), "trials": len(trials),
            "success_rate": round(len(acc_in) / len(inside), 3) if inside else None,
            "success_by_offset_m": {k: round(v[1] / v[0], 3) for k, v in by_offset.items()},
            "accepted_outside": sum(1 for t in acc if not t["inside"]),
            "horizontal_error_median_m": round(float(np.median(errs)), 3) if errs else None,
            "horizontal_error_p90_m": round(float(np.percentile(errs, 90)), 3) if errs else None,
            "inside_3sigma": round(float(np.mean([t["within_3sigma"] for t in acc])), 3) if acc else None,
            "sigma_h_median_m": round(float(np.median([t["sigma_h_m"] for t in acc])), 3) if acc else None,
            "max_accepted_error_m": round(max(errs), 3) if errs else None,
            "attitude_error_median_deg": round(float(np.median([t["attitude_error_deg"] for t in acc])), 3)
            if acc else None,
            "ms_median": round(float(np.median([t["ms"] for t in trials])), 1) if trials else None,
            "ms_median_accepted": round(float(np.median([t["ms"] for t in acc])), 1) if acc else None,
            "refusals": reasons}
