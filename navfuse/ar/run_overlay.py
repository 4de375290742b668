"""`navfuse overlay RUN_DIR --out FILE.mp4`: the augmented video of a replay run, its primitives and stills.

Per frame of the run (config.json's ``frames_source``, or ``--frames``): the
estimated position at the frame's time (trajectory.csv, the online output, in
the world's ENU), the camera attitude from the frame's gimbal report (an
earth-frame gimbal: the vehicle's attitude does not enter), the position
sigmas as the uncertainty; the route and targets from the run's world. Writes
the MP4, ``overlay.jsonl`` beside it (one primitives dict per frame) and a few
PNG stills (the frames showing the most targets, spread over the flight).
"""
from __future__ import annotations

import bisect
import csv
import json
import time
from pathlib import Path
from typing import Optional

import numpy as np
from tqdm import tqdm

from navfuse.ar.klv_out import frame_packet
from navfuse.ar.overlay import LineOfSight, View, draw, primitives
from navfuse.ar.scene import RouteProgress, scene_from_files
from navfuse.ar.ts_out import Stanag4609Writer
from navfuse.ar.video_out import H264Writer
from navfuse.console import interactive
from navfuse.geo import R_enu_cam_of_gimbal, euler_zyx_to_R
from navfuse.io.frames import load_image, read_frames
from navfuse.io.logs import LogReader
from navfuse.io.route import read_route, read_targets, route_from_mission_items
from navfuse.report.runio import load_fixes, load_innovations, load_run
from navfuse.rundir import manifest_problem
from navfuse.terrain.world import load_world
from navfuse.types import MissionItem

HUD_STATE = {"trusted": "trusted", "probation": "probation", "suspect": "SUSPECT", "rejected": "SPOOFED"}


class OverlayError(ValueError):
    pass


class OverlayStage:
    """The AR stage of one world: a camera frame and the estimate at its time -> the primitives to draw.

    The camera pose is the estimated position (world ENU) with the attitude of
    the frame's own gimbal report (an earth-frame gimbal); the position sigmas
    are the uncertainty. The route's progress advances with each call, so
    frames go in time order. Used by the overlay video and by the live feed.
    """

    def __init__(self, world, route=None, targets=()):
        self.scene = scene_from_files(world, route, list(targets))
        self.progress = RouteProgress(self.scene)
        self.los = LineOfSight(world.reference_renderer.scene)

    def primitives(self, frame, p_enu: np.ndarray, sigma_enu: np.ndarray, hud: Optional[dict] = None) -> dict:
        p_enu, sigma_enu = np.asarray(p_enu, float), np.asarray(sigma_enu, float)
        view = View(frame.intrinsics.K, frame.intrinsics.width, frame.intrinsics.height,
                    R_enu_cam_of_gimbal(frame.gimbal), p_enu, np.diag(sigma_enu ** 2))
        self.progress.update(p_enu)
        return primitives(view, self.scene, self.progress, self.los, hud, t=frame.t)


def hud_of(t: float, gnss_state: str, gnss_denied: bool, last_fix: Optional[tuple], sigma_enu) -> dict:
    """The HUD lines: GNSS integrity (or denied: no fix in 2 s), the last accepted visual fix
    ``(t, front end)``, and the 95 % horizontal error radius of the estimate (``2.45 sigma_h``)."""
    s = np.asarray(sigma_enu, float)
    return {"GNSS": "denied" if gnss_denied else HUD_STATE.get(gnss_state, gnss_state),
            "fix": f"{last_fix[1]} {t - last_fix[0]:.1f} s ago" if last_fix is not None else "none",
            "est. error": f"{2.45 * float(np.hypot(s[0], s[1]) / np.sqrt(2)):.1f} m (95 %)"}


def track_world_enu(run_dir: Path, world):
    """(t, p_enu world, sigma_enu, gnss_state) of trajectory.csv."""
    with open(run_dir / "trajectory.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise OverlayError(f"{run_dir / 'trajectory.csv'}: no rows")
    t = np.array([float(r["t"]) for r in rows])
    p = world.frame.lla_to_enu(np.array([float(r["lat"]) for r in rows]), np.array([float(r["lon"]) for r in rows]),
                               np.array([float(r["alt"]) for r in rows]))
    s = np.array([[float(r[c]) for c in ("sigma_e", "sigma_n", "sigma_u")] for r in rows])
    return t, p, s, [r["gnss_state"] for r in rows]


def provisional_spans(run_dir: Path) -> list[tuple[float, float]]:
    """``[(t_from, t_to)]``: where the run's outputs were provisional (an ``aligning`` event to the next
    ``initialised``; :mod:`navfuse.fusion.provisional`). An overlay draws none of them: the attitude is still
    a fit's, its yaw known to 20 deg at best, too loose to place a route on a picture."""
    spans, t_from = [], None
    path = run_dir / "events.jsonl"
    for line in (path.read_text().splitlines() if path.exists() else []):
        try:
            e = json.loads(line)
        except json.JSONDecodeError:
            continue
        if e.get("kind") == "aligning" and t_from is None:
            t_from = float(e["t"])
        elif e.get("kind") == "initialised" and t_from is not None:
            spans.append((t_from, float(e["t"])))
            t_from = None
    return spans + ([(t_from, np.inf)] if t_from is not None else [])


def track_attitudes(run_dir: Path) -> np.ndarray:
    """(N, 3, 3) ``R_ned_body`` of trajectory.csv (its roll, pitch, yaw: ZYX in NED, degrees)."""

    with open(run_dir / "trajectory.csv", newline="") as f:
        return np.array([euler_zyx_to_R(*(np.radians(float(r[c])) for c in ("roll", "pitch", "yaw")))
                         for r in csv.DictReader(f)])


def route_for(world, config: dict, route_file: Optional[str] = None):
    """The route to draw: ``route_file``, else the world's, else the MISSION_ITEM_INT the run's log carries."""

    if route_file:
        return read_route(route_file)
    if world.route_path:
        return read_route(world.route_path)
    if config.get("log"):
        items = [r for r in LogReader(config["log"]) if isinstance(r, MissionItem)]
        return route_from_mission_items(items) if items else None
    return None


def overlay_run(run_dir, out_mp4, frames_dir: Optional[str] = None, n_stills: int = 4,
                progress: Optional[bool] = None, route_file: Optional[str] = None,
                targets_file: Optional[str] = None, klv_out: Optional[str] = None,
                ts_out: Optional[str] = None) -> dict:
    """``klv_out``: also write one MISB ST 0601 packet per frame there (navfuse's pose, the gimbal's
    attitude, the frame centre and corners on the reference DEM; time stamps on the log's clock).
    ``ts_out`` (a file or ``udp://HOST:PORT``): also the STANAG 4609 MPEG-TS, the overlay video with those
    packets multiplexed, frame by frame (:mod:`navfuse.ar.ts_out`)."""

    run_dir = Path(run_dir)
    config, world, frames = _run_world_frames(run_dir, frames_dir)
    route = route_for(world, config, route_file)
    targets_path = targets_file or world.targets_path
    targets = read_targets(targets_path) if targets_path else []
    stage = OverlayStage(world, route, targets)
    t_tr, p_tr, s_tr, states = track_world_enu(run_dir, world)
    klv_file = None
    R_body = track_attitudes(run_dir) if klv_out or ts_out else None
    if klv_out:
        Path(klv_out).parent.mkdir(parents=True, exist_ok=True)
        klv_file = open(klv_out, "wb")
    t_gnss, fixes = _gnss_times_and_fixes(run_dir, world)
    t_fix = [f[0] for f in fixes]
    provisional = provisional_spans(run_dir)
    out_mp4 = Path(out_mp4)
    out_mp4.parent.mkdir(parents=True, exist_ok=True)
    fps = max(1.0, 1.0 / max(np.median(np.diff([f.t for f in frames[:20]])), 1e-3)) if len(frames) > 1 else 1.0
    ts = Stanag4609Writer(ts_out, rate_hz=fps) if ts_out else None  # a bad target is refused before any work
    writer = None
    prims_all, ms = [], []
    it = frames
    if progress if progress is not None else interactive():
        it = tqdm(frames, desc="overlay", unit="frame", leave=False)
    for fr in it:
        k = int(np.searchsorted(t_tr, fr.t, side="right")) - 1
        if k < 0 or any(a <= t_tr[k] < b for a, b in provisional):
            continue
        img = load_image(fr)
        if img is None:
            continue
        j = bisect.bisect_right(t_fix, fr.t) - 1
        denied = len(t_gnss) == 0 or not np.any((t_gnss <= fr.t) & (t_gnss > fr.t - 2.0))
        hud = hud_of(fr.t, states[k], denied, fixes[j] if j >= 0 else None, s_tr[k])
        t0 = time.perf_counter()
        prims = stage.primitives(fr, p_tr[k], s_tr[k], hud)
        drawn = draw(img, prims)
        ms.append((time.perf_counter() - t0) * 1e3)
        if writer is None:
            writer = H264Writer(out_mp4, fps)
        writer.write(drawn)
        prims_all.append(prims)
        packet = None if R_body is None else frame_packet(
            world, fr, tuple(float(x) for x in world.frame.enu_to_lla(p_tr[k])), R_body[k])
        if klv_file is not None:
            klv_file.write(packet)
        if ts is not None:
            ts.write(drawn, fr.t, packet)
    if writer is None:
        if ts is not None:
            ts.abort()
        raise OverlayError(f"{run_dir}: no frame overlaps the run's trajectory")
    writer.close()
    ts_stats = ts.close() if ts is not None else None
    if klv_file is not None:
        klv_file.close()
    (out_mp4.with_suffix(".jsonl")).write_text("".join(json.dumps(p) + "\n" for p in prims_all))
    still_paths = _write_stills(out_mp4, prims_all, frames, n_stills)
    return {"video": str(out_mp4), "primitives": str(out_mp4.with_suffix(".jsonl")), "frames": len(prims_all),
            "klv": klv_out, "ts": ts_stats,
            "stills": still_paths, "overlay_ms": {"median": float(np.median(ms)), "p95": float(np.percentile(ms, 95))}}


def _run_world_frames(run_dir: Path, frames_dir: Optional[str]):
    """The run's config.json, its world and its frames (``frames_dir`` instead of the run's own)."""
    mixed = manifest_problem(run_dir)
    if mixed is not None:
        raise OverlayError(mixed)
    try:
        config = json.loads((run_dir / "config.json").read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise OverlayError(f"{run_dir}: not a run directory of navfuse replay ({e})") from None
    src = frames_dir or config.get("frames_source")
    if not src:
        raise OverlayError(f"{run_dir}: the run has no frames (replay it with --frames, or give --frames DIR)")
    manifest = (config.get("world") or {}).get("manifest")
    world = load_world(Path(manifest).parent if manifest else src)
    frames, _ = read_frames(src)
    return config, world, frames


def _gnss_times_and_fixes(run_dir: Path, world) -> tuple[np.ndarray, list]:
    """The times of the GNSS fixes the run judged, and ``(t, front end)`` of its accepted camera fixes."""
    run = load_run(run_dir)
    inn = load_innovations(run) or {}
    t_gnss = inn["gnss"][0] if "gnss" in inn else np.zeros(0)
    fx = load_fixes(run, world.frame)
    fixes = [] if fx is None else [(t, src) for t, a, src in zip(fx["t"], fx["accepted"], fx["source"]) if a == 1]
    return t_gnss, fixes


def _write_stills(out_mp4: Path, prims_all: list, frames, n: int) -> list:
    """PNG stills of the ``n`` frames chosen by :func:`_stills`, beside the video."""
    import cv2

    out = []
    for i in _stills(prims_all, frames, n):
        fr = next(f for f in frames if f.t == prims_all[i]["t"])
        path = out_mp4.parent / f"{out_mp4.stem}_still_{i:04d}.png"
        cv2.imwrite(str(path), draw(load_image(fr), prims_all[i]))
        out.append({"path": str(path), "t": prims_all[i]["t"]})
    return out


def _stills(prims_all: list, frames, n: int) -> list:
    """Frames spread over the flight, each the one showing the most targets (then legs) in its part."""
    if not prims_all:
        return []
    parts = np.array_split(np.arange(len(prims_all)), max(1, n))
    out = []
    for part in parts:
        if len(part):
            score = [len(prims_all[i]["targets"]) * 10 + len(prims_all[i]["legs"]) + len(prims_all[i]["arrows"])
                     for i in part]
            out.append(int(part[int(np.argmax(score))]))
    return out
