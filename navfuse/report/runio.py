"""Reading a run directory and the reference it is judged against (the I/O side of the report)."""
from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from navfuse.geo import LocalFrame
from navfuse.gnss.attacks import apply_attacks, parse_spec
from navfuse.io.logs import LogReader
from navfuse.rundir import manifest_problem
from navfuse.types import AttitudeRef, GnssFix, OnboardEstimate, Truth


class RunError(ValueError):
    """A run directory or truth file that cannot be read; the text names the file and the problem."""


@dataclass
class Track:
    """A trajectory in the run's local ENU frame."""

    name: str
    t: np.ndarray
    p_enu: np.ndarray
    sigma_enu: Optional[np.ndarray] = None  # (N, 3) 1-sigma, when the source gives it
    gnss_state: Optional[list] = None
    has_height: bool = True  # False for references without heights (ArduPilot's SIMSTATE)
    rpy_deg: Optional[np.ndarray] = None  # (N, 3) roll, pitch, yaw of R_enu_body (MAVLink's), when given
    v_enu: Optional[np.ndarray] = None  # (N, 3) velocity (m/s), when given


@dataclass
class Run:
    path: Path
    frame: LocalFrame
    online: Track
    smoothed: Optional[Track]
    events: list
    summary: dict
    config: dict
    attacks: list = field(default_factory=list)


def _read_csv(path: Path) -> tuple[list[str], list[list[str]]]:
    if not path.is_file():
        raise RunError(f"{path}: no such file")
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        raise RunError(f"{path}: empty, expected a header line")
    return rows[0], rows[1:]


def _track(path: Path, name: str) -> Optional[Track]:
    header, rows = _read_csv(path)
    need = ["t", "e", "n", "u"]
    missing = [c for c in need if c not in header]
    if missing:
        raise RunError(f"{path}: missing columns {missing} in the header")
    if not rows:
        return None
    ix = {c: header.index(c) for c in header}
    try:
        a = np.array([[float(r[ix[c]]) for c in ("t", "e", "n", "u")] for r in rows])
        sig = (np.array([[float(r[ix[c]]) for c in ("sigma_e", "sigma_n", "sigma_u")] for r in rows])
               if "sigma_e" in ix else None)
        rpy = (np.array([[float(r[ix[c]]) for c in ("roll", "pitch", "yaw")] for r in rows])
               if "yaw" in ix else None)
        vel = (np.array([[float(r[ix[c]]) for c in ("ve", "vn", "vu")] for r in rows])
               if "ve" in ix else None)
    except (ValueError, IndexError) as e:
        raise RunError(f"{path}: a row is not numeric where it must be ({e})") from None
    states = [r[ix["gnss_state"]] for r in rows] if "gnss_state" in ix else None
    return Track(name, a[:, 0], a[:, 1:4], sig, states, rpy_deg=rpy, v_enu=vel)


def load_run(run_dir) -> Run:
    d = Path(run_dir)
    if not d.is_dir():
        raise RunError(f"{d}: not a run directory")
    mixed = manifest_problem(d)
    if mixed is not None:
        raise RunError(mixed)
    try:
        summary = json.loads((d / "summary.json").read_text())
        config = json.loads((d / "config.json").read_text())
    except FileNotFoundError as e:
        raise RunError(f"{e.filename}: no such file (is {d} a run directory written by navfuse replay?)") from None
    except json.JSONDecodeError as e:
        raise RunError(f"{d}: summary.json or config.json is not valid JSON ({e.msg}, line {e.lineno})") from None
    if not summary.get("origin"):
        raise RunError(f"{d}: the run never initialised (no origin in summary.json)")
    o = summary["origin"]
    frame = LocalFrame(o["lat"], o["lon"], o["alt"])
    label = f"{config.get('estimator', 'navfuse')} {d.name}"
    online = _track(d / "trajectory.csv", f"{label} online")
    if online is None:
        raise RunError(f"{d / 'trajectory.csv'}: no rows")
    smoothed = _track(d / "smoothed.csv", f"{label} smoothed") if (d / "smoothed.csv").is_file() else None
    events = []
    if (d / "events.jsonl").is_file():
        for k, line in enumerate(open(d / "events.jsonl"), 1):
            try:
                events.append(json.loads(line))
            except json.JSONDecodeError:
                raise RunError(f"{d / 'events.jsonl'}: line {k} is not JSON") from None
    return Run(d, frame, online, smoothed, events, summary, config, summary.get("attacks", []))


@dataclass
class LogReferences:
    """What the run's log holds to judge the run by, from one pass over it."""

    position: Optional[Track]
    gnss: Optional[Track]
    label: str
    yaw: Optional[tuple] = None  # (label, t, yaw rad): the truth's attitude, else the autopilot's
    rpy: Optional[tuple] = None  # (label, t, (N, 3) roll, pitch, yaw rad) of the same source


def reference_from_log(run: Run) -> tuple[Optional[Track], Optional[Track], str]:
    """``(reference, gnss_as_received, label)`` from the run's log: Truth, else the onboard estimate."""
    r = log_references(run)
    return r.position, r.gnss, r.label


def log_references(run: Run) -> LogReferences:
    """The position reference (Truth, else the onboard estimate, else the GNSS), the GNSS as received (with
    the run's attacks), and the yaw reference (Truth's attitude, else the autopilot's AttitudeRef)."""
    log = run.config.get("log")
    if not log or not Path(log).is_file():
        return LogReferences(None, None, "no reference (the run's log is not here)")
    truth, onboard, gnss, yaw_truth, yaw_att = [], [], [], [], []
    attacks = [parse_spec(s) for s in run.config.get("spoof", [])]
    for rec in apply_attacks(LogReader(log), attacks):
        if isinstance(rec, Truth):
            truth.append(rec)
            if rec.rpy_rad is not None:
                yaw_truth.append((rec.t, tuple(rec.rpy_rad), rec.source))
        elif isinstance(rec, AttitudeRef):
            yaw_att.append((rec.t, tuple(rec.rpy_rad), rec.source))
        elif isinstance(rec, OnboardEstimate):
            onboard.append(rec)
        elif isinstance(rec, GnssFix) and rec.fix_type >= 3:
            gnss.append(rec)

    def track(recs, name):
        if not recs:
            return None
        alt = np.array([r.alt_m if math.isfinite(r.alt_m) else run.frame.alt0_m for r in recs])
        p = run.frame.lla_to_enu([r.lat_deg for r in recs], [r.lon_deg for r in recs], alt)
        return Track(name, np.array([r.t for r in recs]), p, has_height=any(math.isfinite(r.alt_m) for r in recs))

    att_src = yaw_truth or yaw_att
    yaw = rpy = None
    if att_src:
        kind = "truth" if yaw_truth else "autopilot's attitude"
        label = f"{kind} ({att_src[0][2]})"
        t_att, rpy_rad = np.array([x[0] for x in att_src]), np.array([x[1] for x in att_src], float)
        yaw, rpy = (label, t_att, rpy_rad[:, 2]), (label, t_att, rpy_rad)
    g = track(gnss, "GNSS as received")
    if truth:
        return LogReferences(track(truth, f"truth ({truth[0].source})"), g, f"truth: {truth[0].source} from the log",
                             yaw, rpy)
    if onboard:
        return LogReferences(track(onboard, f"onboard estimate ({onboard[0].source})"), g,
                             f"no truth in this log: the autopilot's own estimate ({onboard[0].source}) is the "
                             f"reference", yaw, rpy)
    return LogReferences(g, g, "no truth and no onboard estimate: GNSS as received is the reference", yaw, rpy)


def load_yaw(run: Run) -> Optional[tuple]:
    """``(t, yaw rad)`` of the online output (trajectory.csv's ``yaw`` in degrees), or None without one."""
    header, rows = _read_csv(run.path / "trajectory.csv")
    if "yaw" not in header or not rows:
        return None
    it, iy = header.index("t"), header.index("yaw")
    try:
        a = np.array([[float(r[it]), float(r[iy])] for r in rows])
    except (ValueError, IndexError) as e:
        raise RunError(f"{run.path / 'trajectory.csv'}: a yaw is not numeric ({e})") from None
    return a[:, 0], np.radians(a[:, 1])


def reference_from_csv(path, frame: LocalFrame) -> Track:
    """A truth file as ``navfuse simulate`` writes it (``t,lat,lon,alt,...``)."""
    header, rows = _read_csv(Path(path))
    need = ["t", "lat", "lon", "alt"]
    missing = [c for c in need if c not in header]
    if missing:
        raise RunError(f"{path}: missing columns {missing}; expected t,lat,lon,alt,...")
    ix = [header.index(c) for c in need]
    try:
        a = np.array([[float(r[i]) for i in ix] for r in rows])
    except (ValueError, IndexError) as e:
        raise RunError(f"{path}: a row is not numeric ({e})") from None
    return Track("truth", a[:, 0], frame.lla_to_enu(a[:, 1], a[:, 2], a[:, 3]))


def load_fixes(run: Run, frame: LocalFrame) -> Optional[dict]:
    """The run's camera fixes (fixes.csv, world ENU) in ``frame``'s ENU: ``{t, accepted, source, p_enu, sigma_h}``."""
    path = run.path / "fixes.csv"
    world = (run.config.get("world") or {}).get("origin")
    if not path.is_file() or not world:
        return None
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return None
    wf = LocalFrame(world["lat"], world["lon"], world["alt"])
    try:
        t = np.array([float(r["t"]) for r in rows])
        acc = np.array([int(r["accepted"]) for r in rows])
        p_w = np.array([[float(r[c]) for c in ("e", "n", "u")] for r in rows])
        sigma_h = np.array([float(r["sigma_h"]) for r in rows])
    except (KeyError, ValueError) as e:
        raise RunError(f"{path}: not a fixes.csv written by navfuse replay ({e})") from None
    p = np.full_like(p_w, np.nan)
    ok = np.all(np.isfinite(p_w), axis=1)
    if ok.any():
        p[ok] = frame.ecef_to_enu(wf.enu_to_ecef(p_w[ok]))
    return {"t": t, "accepted": acc, "source": [r["source"] for r in rows], "p_enu": p, "sigma_h": sigma_h}


def load_innovations(run: Run) -> Optional[dict]:
    """innovations.csv as ``{source: (t, nis, dof, used)}``, or None when the run has none."""
    path = run.path / "innovations.csv"
    if not path.is_file():
        return None
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    out: dict = {}
    for r in rows:
        try:
            out.setdefault(r["source"], []).append((float(r["t"]), float(r["nis"]), int(r["dof"]), int(r["used"])))
        except (KeyError, ValueError) as e:
            raise RunError(f"{path}: not an innovations.csv written by navfuse replay ({e})") from None
    return {k: tuple(np.array(c) for c in zip(*v)) for k, v in out.items()} or None
