"""``navfuse replay``: a log through an estimator into a run directory.

The run directory (DESIGN.md): ``trajectory.csv`` (the online estimate at IMU
rate), ``smoothed.csv`` (the fixed-lag smoothed keyframes), ``events.jsonl``
(the reader's and the estimator's events), ``fixes.csv`` (visual fixes; empty
until a registration front end runs), ``config.json`` (everything needed to run
it again) and ``summary.json`` (error against truth when the log has it, against
the autopilot's own estimate otherwise; the realtime factor).

Errors are *online*: each truth record is compared with the newest output at
that moment, extrapolated by its velocity over the at most one IMU interval
between them. No alignment of any kind: a navigation system must be right in
the world.
"""
from __future__ import annotations

import csv
import json
import math
import re
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from navfuse.fusion.config import NavigatorConfig
from navfuse.geo import euler_from_R_enu_frd, wrap_pi
from navfuse.io.mavlink import LogError, LogReader
from navfuse.types import AttitudeRef, CameraFrame, NavSolution, OnboardEstimate, StreamEvent, Truth

TRAJECTORY_COLUMNS = ["t", "lat", "lon", "alt", "e", "n", "u", "ve", "vn", "vu", "roll", "pitch", "yaw",
                      "sigma_e", "sigma_n", "sigma_u", "gnss_state"]
INNOVATION_COLUMNS = ["t", "source", "nis", "dof", "used"]
FIXES_COLUMNS = ["t", "source", "accepted", "reason", "e", "n", "u", "sigma_h", "prior_e", "prior_n", "prior_u",
                 "quality"]


@dataclass
class FrameJob:
    """A frame to register: what the estimator said at its time (the prior, world ENU) and the front end chosen."""

    frame: CameraFrame
    prior: NavSolution
    p_world: np.ndarray
    P_world: np.ndarray
    gate: bool
    source: str
    why: str
    R_w_n: np.ndarray  # navigator ENU -> world ENU
    anchor: Optional[tuple] = None  # the estimator's keyframe handle for a late fix


def register_job(fronts: dict, job: FrameJob):
    """The registration itself (pure work on the job's inputs; a worker process may run it): a FixResult."""
    res = fronts[job.source].register(job.frame, job.p_world, job.P_world, gate=job.gate)
    res.quality["front_end_choice"] = job.why
    return res


class LateFixes:
    """Frames registered off the estimator's path: each fix fused ``delay_s`` of log time after its frame.

    The delay is fixed in log time, not "when the worker is done", so a replay
    and a live feed fuse every fix at the same record and give the same poses.
    ``start`` takes what the frame's time decides (:meth:`FrameFeed.begin`, an
    anchored keyframe) and the handle of its registration (a value, or a
    future the caller awaits); ``due(t)`` gives back the jobs whose time came.
    """

    def __init__(self, feed: "FrameFeed", delay_s: float):
        self.feed, self.delay_s = feed, float(delay_s)
        self._pending = deque()

    def start(self, est, frame, submit: Callable) -> Optional[dict]:
        """``submit(job)`` starts the registration; the row now when there is nothing to register."""
        job = self.feed.begin(est, frame, anchor=True)
        if isinstance(job, dict):
            return job
        self._pending.append((frame.t + self.delay_s, job, submit(job)))
        return None

    def due(self, t: float):
        """``(job, handle)`` of every fix due at or before ``t`` (``inf``: all that are left)."""
        while self._pending and self._pending[0][0] <= t:
            _, job, handle = self._pending.popleft()
            yield job, handle


class FrameFeed:
    """Camera frames in time order, registered against the world when the replay reaches their time.

    fixes.csv positions (fix and prior) are in the *world's* ENU frame.

    The prior is the estimator's own prediction at the frame's time (so a
    drifted or spoofed estimate is what the front end must correct); every
    frame gives a row in fixes.csv, a fix or the reason there is none
    (``on_row``: called with each row; ``process`` also returns it as a dict,
    the live feed's ``fix`` message).
    """

    def __init__(self, frames, world, on_row: Optional[Callable[[list], None]] = None):
        from navfuse.register.fix import OrthoFrontEnd
        from navfuse.register.render3d2d import RenderFrontEnd

        self.frames = list(frames)
        self.k = 0
        self.world = world
        self.fronts = {"ortho": OrthoFrontEnd(world), "render": RenderFrontEnd(world)}
        self.on_row = on_row
        self.counts = {"frames": 0, "fixes": 0, "no_prior": 0, "prior_overruled": 0,
                       "by_source": {k: {"frames": 0, "fixes": 0} for k in self.fronts}}
        self.reasons: dict[str, int] = {}
        self._last_offset = None  # (t, candidate - prior) of the last fix refused for disagreeing

    def due(self, t: float):
        while self.k < len(self.frames) and self.frames[self.k].t <= t:
            self.k += 1
            yield self.frames[self.k - 1]

    def process(self, est, frame) -> dict:
        """Register ``frame`` at the estimator's prediction, fuse the fix if it passes; the fixes.csv row."""
        job = self.begin(est, frame)
        return job if isinstance(job, dict) else self.finish(est, job, register_job(self.fronts, job))

    def begin(self, est, frame, anchor: bool = False):
        """What happens at the frame's time: the prior (the prediction) and the front end, as a :class:`FrameJob`
        for :func:`register_job`; or the row, when there is no prior. ``anchor``: the fix will be fused later
        (:meth:`finish` with ``late``), so the estimator keeps a keyframe at the frame's time for it."""
        self.counts["frames"] += 1
        prior = est.predict(frame.t)
        if prior is None or est.frame is None:
            self.counts["no_prior"] += 1
            return self._row(frame.t, "-", None, "the estimator is not initialised", None, {})
        # The navigator's ENU frame (its first fix) and the world's differ: go through ECEF.
        wf, nf = self.world.frame, est.frame
        R_w_n = wf.R_enu_ecef @ nf.R_enu_ecef.T
        p_world = wf.ecef_to_enu(nf.enu_to_ecef(prior.p_enu))
        P = R_w_n @ np.asarray(prior.covariance)[3:6, 3:6] @ R_w_n.T
        # With the GNSS in doubt the prior is too: no Mahalanobis gate, the navigator's robust factor decides.
        in_doubt = getattr(est, "gnss_state", "trusted") in ("suspect", "rejected")
        source, why = choose_front_end(self.world, frame, p_world)
        self.counts["by_source"][source]["frames"] += 1
        handle = est.anchor(frame.t) if anchor and hasattr(est, "anchor") else None
        return FrameJob(frame, prior, p_world, P, not in_doubt, source, why, R_w_n, handle)

    def finish(self, est, job: "FrameJob", res, late: bool = False) -> dict:
        """Judge the registration ``res`` of ``job`` and fuse its fix (``late``: into the keyframe anchored then)."""
        frame, p_world, source = job.frame, job.p_world, job.source
        wf, nf, R_w_n = self.world.frame, est.frame, job.R_w_n

        def to_nav(f):
            p_nav = nf.ecef_to_enu(wf.enu_to_ecef(f.T_enu_body))
            return type(f)(f.t, p_nav, R_w_n.T @ f.covariance @ R_w_n, f.source, f.quality)

        good = res.fix if res.fix is not None else res.candidate
        chi2_gate = self.fronts[source].cfg.chi2_gate
        far = good is not None and res.quality.get("mahalanobis2", 0.0) > chi2_gate
        overrule = False
        if far:
            # Two good registrations in a row that agree with each other and not with the prior: the
            # prior is the one that is wrong (an overconfident drift). Loosen it, take the fix.
            offset = good.T_enu_body - p_world
            sig = math.sqrt(float(np.trace(good.covariance[:2, :2])))
            last = self._last_offset
            self._last_offset = (frame.t, offset)
            overrule = last is not None and frame.t - last[0] < 3.0 and \
                np.linalg.norm(offset[:2] - last[1][:2]) < 3 * sig
            if overrule:
                if hasattr(est, "soften"):
                    est.soften(frame.t, f"camera fixes {np.linalg.norm(offset[:2]):.0f} m from the prediction, "
                                        f"twice in a row")
                self.counts["prior_overruled"] += 1
                self._last_offset = None
                if res.fix is None:
                    res = type(res)(res.t, res.candidate, "accepted: overruled the prior", res.quality)
        else:
            self._last_offset = None
        if res.fix is not None:
            if late and hasattr(est, "fuse_late"):
                est.fuse_late(to_nav(res.fix), job.anchor, job.prior)
            else:
                est.step(to_nav(res.fix))
            self.counts["fixes"] += 1
            self.counts["by_source"][source]["fixes"] += 1
        elif res.candidate is not None and hasattr(est, "observe_fix"):
            est.observe_fix(to_nav(res.candidate))  # evidence for the integrity monitor, not fused
        key = re.sub(r"[-+]?\d+(\.\d+)?", "N", res.reason.split(" (")[0]) if res.fix is None else res.reason
        self.reasons[key] = self.reasons.get(key, 0) + 1
        return self._row(frame.t, source, res.fix, res.reason, p_world, res.quality)

    def _row(self, t, source, fix, reason, prior_p, quality) -> dict:
        p = fix.T_enu_body if fix is not None else [math.nan] * 3
        pp = prior_p if prior_p is not None else [math.nan] * 3
        sig = math.sqrt(0.5 * (fix.covariance[0, 0] + fix.covariance[1, 1])) if fix is not None else math.nan
        if self.on_row is not None:
            self.on_row([f"{t:.4f}", source, int(fix is not None), reason, *(f"{x:.3f}" for x in p), f"{sig:.3f}",
                         *(f"{x:.3f}" for x in pp), json.dumps(quality, sort_keys=True)])
        return {"t": float(t), "source": source, "accepted": fix is not None, "reason": reason,
                "enu": None if fix is None else [float(x) for x in p],
                "sigma_h_m": None if fix is None else float(sig),
                "prior_enu": None if prior_p is None else [float(x) for x in pp]}


def choose_front_end(world, frame, p_enu: np.ndarray, max_off_nadir_deg: float = 30.0,
                     max_relief_ratio: float = 0.02) -> tuple[str, str]:
    """``("ortho" | "render", why)``: one homography for a near-nadir view over gentle ground, else the rendering.

    Gentle: the reference terrain's height spread (standard deviation) under
    the view, within one height above ground of the nadir point, is at most
    ``max_relief_ratio`` of that height; beyond it, relief displacement
    (``dh r / H``) breaks the single homography between frame and map.
    """
    from navfuse.register.fix import R_enu_cam_of

    R = R_enu_cam_of(frame)
    off_nadir = math.degrees(math.acos(float(np.clip(-R[2, 2], -1.0, 1.0))))
    if off_nadir > max_off_nadir_deg:
        return "render", f"oblique ({off_nadir:.0f} deg off nadir)"
    h0 = float(world.height_reference(p_enu[0], p_enu[1]))
    agl = max(p_enu[2] - h0, 1.0)
    g = np.linspace(-agl, agl, 5)
    ge, gn = np.meshgrid(p_enu[0] + g, p_enu[1] + g)
    ratio = float(np.std(world.height_reference(ge, gn))) / agl
    if ratio > max_relief_ratio:
        return "render", f"relief {100 * ratio:.1f} % of the height above ground"
    return "ortho", f"nadir over gentle ground ({100 * ratio:.1f} % relief)"


def state_row(t, lla, p_enu, v_enu, R_enu_body, sigma_enu, gnss_state) -> list:
    """One row of trajectory.csv / smoothed.csv (angles in degrees at the file boundary)."""
    roll, pitch, yaw = euler_from_R_enu_frd(R_enu_body)
    lat, lon, alt = lla
    return [f"{t:.6f}", f"{lat:.9f}", f"{lon:.9f}", f"{alt:.3f}",
            *(f"{x:.4f}" for x in p_enu), *(f"{x:.4f}" for x in v_enu),
            *(f"{math.degrees(a):.4f}" for a in (roll, pitch, yaw)), *(f"{x:.4f}" for x in sigma_enu), gnss_state]


def solution_row(s: NavSolution) -> list:
    return state_row(s.t, s.lla, s.p_enu, s.v_enu, s.R_enu_body, s.sigma_enu_m, s.gnss_state)


@dataclass
class _ErrorTrack:
    """Online errors of the newest output against reference records (truth or the onboard estimate)."""

    source: Optional[str] = None
    t: list = field(default_factory=list)
    err_h: list = field(default_factory=list)
    err_v: list = field(default_factory=list)

    def add(self, ref, sol: NavSolution, frame) -> None:
        dt = ref.t - sol.t
        if dt < -0.05 or dt > 0.5:
            return
        p_ref = frame.lla_to_enu(ref.lat_deg, ref.lon_deg, ref.alt_m if math.isfinite(ref.alt_m) else 0.0)
        p = sol.p_enu + sol.v_enu * dt
        self.source = ref.source
        self.t.append(ref.t)
        self.err_h.append(float(np.hypot(*(p - p_ref)[:2])))
        self.err_v.append(float(p[2] - p_ref[2]) if math.isfinite(ref.alt_m) else math.nan)

    def window_summary(self, t0: float, t1: float) -> dict:
        """Horizontal error inside ``[t0, t1)`` and in the 30 s after it (empty without a reference)."""
        t, h = np.array(self.t), np.array(self.err_h)
        if not len(t):
            return {}
        inside, after = (t >= t0) & (t < t1), (t >= t1) & (t < t1 + 30.0)
        out = {}
        if inside.any():
            out["max_error_in_window_m"] = round(float(h[inside].max()), 3)
            out["rmse_in_window_m"] = round(float(np.sqrt(np.mean(h[inside] ** 2))), 3)
        if after.any():
            out["error_30s_after_end_m"] = round(float(h[after][-1]), 3)
        return out

    def summary(self, remove_height_offset: bool = False) -> Optional[dict]:
        """Error statistics; ``remove_height_offset`` for references on another height datum
        (autopilots log heights above home, MSL or the ellipsoid): the median offset is reported
        and the RMSE is of what is left."""
        if not self.err_h:
            return None
        h = np.array(self.err_h)
        v = np.array(self.err_v)
        v = v[np.isfinite(v)]
        offset = None
        if remove_height_offset and len(v):
            offset = float(np.median(v))
            v = v - offset
        return {
            "source": self.source, "n": int(len(h)),
            "horizontal_rmse_m": round(float(np.sqrt(np.mean(h**2))), 3),
            "horizontal_median_m": round(float(np.median(h)), 3),
            "horizontal_p95_m": round(float(np.percentile(h, 95)), 3),
            "horizontal_max_m": round(float(h.max()), 3),
            "vertical_rmse_m": round(float(np.sqrt(np.mean(v**2))), 3) if len(v) else None,
            **({"vertical_datum_offset_m": round(offset, 3)} if offset is not None else {}),
        }


@dataclass
class _AttitudeTrack:
    """Attitude against the autopilot's own (ATTITUDE / ATT): a check of the alignment, not truth."""

    by_source: dict = field(default_factory=dict)  # source -> list of (d_roll, d_pitch, d_yaw) deg
    PREFERRED = ("ATTITUDE", "DF:ATT")

    pending: list = field(default_factory=list)

    def match(self, sol: NavSolution) -> None:
        """Compare the pending references stamped at or just before ``sol`` (within 20 ms)."""
        if not self.pending or self.pending[0].t > sol.t:
            return
        rpy = None
        while self.pending and self.pending[0].t <= sol.t:
            ref = self.pending.pop(0)
            if sol.t - ref.t < 0.02:
                if rpy is None:
                    rpy = np.array(euler_from_R_enu_frd(sol.R_enu_body))
                self.by_source.setdefault(ref.source, []).append(np.degrees(wrap_pi(rpy - ref.rpy_rad)))

    def summary(self) -> Optional[dict]:
        if not self.by_source:
            return None
        source = next((s for s in self.PREFERRED if s in self.by_source), next(iter(self.by_source)))
        d = np.array(self.by_source[source])
        rms = np.sqrt(np.mean(d**2, axis=0))
        return {"source": source, "n": int(len(d)), "roll_rms_deg": round(float(rms[0]), 3),
                "pitch_rms_deg": round(float(rms[1]), 3), "yaw_rms_deg": round(float(rms[2]), 3)}


def make_estimator(kind: str, config: NavigatorConfig):
    if kind == "navfuse":
        from navfuse.fusion.navigator import Navigator

        return Navigator(config)
    if kind == "ekf":
        from navfuse.fusion.ekf import Ekf

        return Ekf(config)
    if kind == "gnss":
        from navfuse.fusion.gnss_only import GnssOnly

        return GnssOnly(config)
    raise ValueError(f"unknown estimator {kind!r} (navfuse, ekf or gnss)")


def load_config(path: Optional[str]) -> NavigatorConfig:
    if path is None:
        return NavigatorConfig()
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise LogError(str(p), "no such file") from None
    except json.JSONDecodeError as e:
        raise LogError(str(p), f"not valid JSON (line {e.lineno}, column {e.colno}: {e.msg})") from None
    try:
        return NavigatorConfig.from_dict(data.get("navigator", data))
    except (TypeError, ValueError) as e:
        raise LogError(str(p), f"bad navigator settings: {e}") from None


def replay(log: str, out_dir: str, config: Optional[NavigatorConfig] = None, estimator: str = "navfuse",
           progress: Optional[Callable[[int], None]] = None, config_path: Optional[str] = None,
           attacks: Optional[list] = None, frames: Optional[list] = None, world=None,
           frames_source: Optional[str] = None, fix_delay_s: float = 0.0) -> dict:
    """Run ``log`` through the estimator; write the run directory; return the summary.

    ``frames_source``: where the frames came from (a frames.csv or its
    directory), recorded in config.json for the overlay video. ``fix_delay_s``:
    each frame's fix is fused that long (log time) after the frame, as
    ``navfuse serve --fix-delay`` does with the registration in a worker (0: at
    the frame's time).

    ``attacks`` (:mod:`navfuse.gnss.attacks`) transform the log's GNSS on the way
    in; their windows go to events.jsonl and, with truth, the error inside each
    window to summary.json.
    """
    from navfuse.gnss.attacks import apply_attacks, attack_windows

    config = config or NavigatorConfig()
    attacks = list(attacks or [])
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    reader = LogReader(log, progress=progress)
    est = make_estimator(estimator, config)
    truth, onboard, attitude = _ErrorTrack(), _ErrorTrack(), _AttitudeTrack()
    reader_events = []
    latest: Optional[NavSolution] = None
    n_out = 0
    t0 = time.perf_counter()
    t_first = t_last = None
    with open(out / "trajectory.csv", "w", newline="") as f, open(out / "smoothed.csv", "w", newline="") as fs, \
            open(out / "fixes.csv", "w", newline="") as ff, open(out / "innovations.csv", "w", newline="") as fi:
        wf = csv.writer(ff)
        wf.writerow(FIXES_COLUMNS)
        wi = csv.writer(fi)
        wi.writerow(INNOVATION_COLUMNS)
        feed = FrameFeed(frames, world, wf.writerow) if frames and world is not None else None
        late = LateFixes(feed, fix_delay_s) if feed is not None and fix_delay_s > 0 else None
        w = csv.writer(f)
        w.writerow(TRAJECTORY_COLUMNS)
        ws = csv.writer(fs)
        ws.writerow(TRAJECTORY_COLUMNS)
        for rec in apply_attacks(reader, attacks):
            if t_first is None:
                t_first = rec.t
            t_last = rec.t
            if isinstance(rec, StreamEvent):
                reader_events.append({"t": round(rec.t, 6), "kind": rec.kind, "detail": rec.detail, "from": "reader"})
                continue
            if isinstance(rec, (Truth, OnboardEstimate)):
                if latest is not None and est.frame is not None:
                    (truth if isinstance(rec, Truth) else onboard).add(rec, latest, est.frame)
                continue
            if isinstance(rec, AttitudeRef):
                attitude.pending.append(rec)  # compared with the first output at or after it
                continue
            if feed is not None:
                for fr in feed.due(rec.t):
                    if late is None:
                        feed.process(est, fr)
                    else:
                        late.start(est, fr, lambda job: register_job(feed.fronts, job))
                for job, res in late.due(rec.t) if late is not None else ():
                    feed.finish(est, job, res, late=True)
            for sol in est.step(rec):
                latest = sol
                attitude.match(sol)
                w.writerow(solution_row(sol))
                n_out += 1
            if est.smoothed:
                _write_smoothed(ws, est)
            if getattr(est, "innovations", None):
                _write_innovations(wi, est)
        for job, res in late.due(math.inf) if late is not None else ():
            feed.finish(est, job, res, late=True)
        est.finish()
        _write_smoothed(ws, est)
        if hasattr(est, "drain_innovations"):
            _write_innovations(wi, est)
    wall = time.perf_counter() - t0
    windows = attack_windows(attacks, t_first) if t_first is not None else []
    scenario_events = [ev for w in windows for ev in (
        {"t": round(w["start_t"], 6), "kind": "attack_start", "detail": w["spec"], "from": "scenario"},
        {"t": round(w["end_t"], 6), "kind": "attack_end", "detail": w["spec"], "from": "scenario"})]
    events = sorted(reader_events + scenario_events + [dict(e, **{"from": estimator}) for e in est.events],
                    key=lambda e: e["t"])
    with open(out / "events.jsonl", "w") as f:
        for e in events:
            f.write(json.dumps(e) + "\n")
    stats = reader.stats
    duration = (t_last - t_first) if t_first is not None else 0.0
    summary = {
        "log": str(log), "estimator": estimator,
        "duration_s": round(duration, 3), "wall_s": round(wall, 3),
        "realtime_factor": round(duration / wall, 1) if wall > 0 else None,
        "outputs": n_out,
        "origin": None if est.frame is None else {"lat": est.frame.lat0_deg, "lon": est.frame.lon0_deg,
                                                   "alt": est.frame.alt0_m},
        "reader": {"format": stats.format, "imu_source": stats.imu_source, "gnss_source": stats.gnss_source,
                   "imu_rate_hz": round(reader.imu_rate_hz(), 2), "skipped_bytes": stats.skipped_bytes,
                   "warnings": stats.warnings, "clock": stats.clock.as_dict()},
        "estimator_counters": est.counters,
        "events": _count_kinds(events),
        "truth": truth.summary(),
        "vs_onboard_estimate": onboard.summary(remove_height_offset=True),
        "attitude_vs_autopilot": attitude.summary(),
        "attacks": [dict(w, **truth.window_summary(w["start_t"], w["end_t"])) for w in windows],
        "visual_fixes": None if feed is None else dict(feed.counts, reasons=feed.reasons),
    }
    if est.update_ms:
        u = np.asarray(est.update_ms)
        summary["update_ms"] = {q: round(float(np.percentile(u, int(q[1:]))), 3) for q in ("p50", "p95", "p99")}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    cfg = {"log": str(Path(log).resolve()), "estimator": estimator, "config_file": config_path,
           "spoof": [a.spec for a in attacks],
           "world": None if world is None else world.describe(), "frames": len(frames or []),
           "frames_source": None if frames_source is None else str(Path(frames_source).resolve()),
           "fix_delay_s": fix_delay_s,
           "navigator": config.to_dict(),
           "reader": {"sysid": stats.sysid, "imu_source": stats.imu_source, "gnss_source": stats.gnss_source}}
    (out / "config.json").write_text(json.dumps(cfg, indent=2) + "\n")
    return summary


def _write_smoothed(writer, est) -> None:
    """Stream the keyframes that left the smoothing window (memory stays bounded on long logs)."""
    for t, p, v, R, P in sorted(est.drain_smoothed(), key=lambda s: s[0]):
        writer.writerow(state_row(t, est.frame.enu_to_lla(p), p, v, R, np.sqrt(np.diag(P)[3:6]), "trusted"))


def _write_innovations(writer, est) -> None:
    for t, source, nis, dof, used in est.drain_innovations():
        writer.writerow([f"{t:.4f}", source, f"{nis:.4f}", dof, int(used)])


def _count_kinds(events: list) -> dict:
    out: dict = {}
    for e in events:
        out[e["kind"]] = out.get(e["kind"], 0) + 1
    return out
