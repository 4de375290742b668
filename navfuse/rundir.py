"""The run directory that ``navfuse replay`` writes: its files, their columns, and the writer.

::

    trajectory.csv    the online estimate at IMU rate   TRAJECTORY_COLUMNS (angles in degrees)
    smoothed.csv      fixed-lag smoothed keyframes      TRAJECTORY_COLUMNS
    fixes.csv         every camera frame's verdict      FIXES_COLUMNS (world ENU)
    innovations.csv   NIS of every absolute measurement INNOVATION_COLUMNS
    events.jsonl      one event a line, in time order   {"t", "kind", "detail", ..., "from"}
    config.json       every setting, to run it again    (navfuse.pipeline.config.RunConfig, plus the inputs)
    summary.json      the figures of the run
    estimate.tlog     the estimate as MAVLink (--tlog-out) navfuse.feed.mavlink_out.TlogSink
    manifest.json     the SHA-256 of each file above     {"files": {name: hex digest}}

The manifest makes a run one thing: ``replay`` moves a finished run in over
an old one by putting the new manifest in place first, then each file, so a
replay stopped half-way leaves files that disagree with the manifest, and
:func:`manifest_problem` (``report``, ``overlay``) refuses them rather than
mixing two runs.

:class:`RunDirWriter` is a pipeline sink (:class:`navfuse.pipeline.run.Sink`)
that streams the CSVs as the run goes (memory stays bounded on long logs);
``navfuse.report.runio`` reads them back.
"""
from __future__ import annotations

import csv
import hashlib
import json
import math
from pathlib import Path
from typing import Optional

import numpy as np

from navfuse.geo import euler_from_R_enu_frd
from navfuse.types import NavSolution

TRAJECTORY_COLUMNS = ["t", "lat", "lon", "alt", "e", "n", "u", "ve", "vn", "vu", "roll", "pitch", "yaw",
                      "sigma_e", "sigma_n", "sigma_u", "gnss_state"]
INNOVATION_COLUMNS = ["t", "source", "nis", "dof", "used"]
FIXES_COLUMNS = ["t", "source", "accepted", "reason", "e", "n", "u", "sigma_h", "prior_e", "prior_n", "prior_u",
                 "quality"]


def state_row(t, lla, p_enu, v_enu, R_enu_body, sigma_enu, gnss_state) -> list:
    """One row of trajectory.csv / smoothed.csv (angles in degrees at the file boundary)."""
    roll, pitch, yaw = euler_from_R_enu_frd(R_enu_body)
    lat, lon, alt = lla
    return [f"{t:.6f}", f"{lat:.9f}", f"{lon:.9f}", f"{alt:.3f}",
            *(f"{x:.4f}" for x in p_enu), *(f"{x:.4f}" for x in v_enu),
            *(f"{math.degrees(a):.4f}" for a in (roll, pitch, yaw)), *(f"{x:.4f}" for x in sigma_enu),
            str(gnss_state)]


def solution_row(s: NavSolution) -> list:
    return state_row(s.t, s.lla, s.p_enu, s.v_enu, s.R_enu_body, s.sigma_enu_m, s.gnss_state)


def fix_row(row: dict) -> list:
    """One row of fixes.csv from a frame's verdict (:meth:`navfuse.pipeline.frames.FrameFeed.finish`)."""
    nan3 = [math.nan] * 3
    p = row["enu"] if row["enu"] is not None else nan3
    pp = row["prior_enu"] if row["prior_enu"] is not None else nan3
    sig = row["sigma_h_m"] if row["sigma_h_m"] is not None else math.nan
    return [f"{row['t']:.4f}", row["source"], int(row["accepted"]), row["reason"], *(f"{x:.3f}" for x in p),
            f"{sig:.3f}", *(f"{x:.3f}" for x in pp), json.dumps(row["quality"], sort_keys=True)]


def innovation_row(item: tuple) -> list:
    t, source, nis, dof, used = item
    return [f"{t:.4f}", source, f"{nis:.4f}", dof, int(used)]


RUN_FILES = ("trajectory.csv", "smoothed.csv", "fixes.csv", "innovations.csv", "events.jsonl", "summary.json",
             "config.json")
MANIFEST = "manifest.json"
TLOG = "estimate.tlog"  # the estimate as MAVLink, when asked for (replay --tlog-out)
OPTIONAL_RUN_FILES = (TLOG,)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def write_manifest(run_dir) -> None:
    """``manifest.json``: the digest of each run file in ``run_dir``."""
    d = Path(run_dir)
    files = {name: _sha256(d / name) for name in RUN_FILES + OPTIONAL_RUN_FILES if (d / name).is_file()}
    (d / MANIFEST).write_text(json.dumps({"files": files}, indent=1) + "\n")


def manifest_problem(run_dir) -> Optional[str]:
    """Why the run files in ``run_dir`` are not the one run its manifest names (None: they are, or the run
    predates manifests)."""
    d = Path(run_dir)
    if not (d / MANIFEST).is_file():
        return None
    try:
        files = json.loads((d / MANIFEST).read_text())["files"]
    except (ValueError, KeyError, TypeError):
        return f"{d / MANIFEST}: not a manifest written by navfuse replay"
    for name, digest in files.items():
        if name not in RUN_FILES + OPTIONAL_RUN_FILES:
            continue
        if not (d / name).is_file():
            return f"{d / name}: missing, though the run's manifest names it (an interrupted replay?)"
        if _sha256(d / name) != digest:
            return (f"{d / name}: not the file of the run its manifest describes (files from two runs: an "
                    f"interrupted replay?); replay it again")
    return None


class RunDirWriter:
    """Streams a run's CSVs into ``out`` and keeps its events (written, sorted, by :meth:`write_events`)."""

    def __init__(self, out):
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self._files = {name: open(self.out / name, "w", newline="") for name in
                       ("trajectory.csv", "smoothed.csv", "fixes.csv", "innovations.csv")}
        self._w = {name: csv.writer(f) for name, f in self._files.items()}
        for name, cols in (("fixes.csv", FIXES_COLUMNS), ("innovations.csv", INNOVATION_COLUMNS),
                           ("trajectory.csv", TRAJECTORY_COLUMNS), ("smoothed.csv", TRAJECTORY_COLUMNS)):
            self._w[name].writerow(cols)
        self.events_by_origin: dict[str, list] = {}

    def on_reference(self, rec, latest, est) -> None:
        pass

    def on_solution(self, sol: NavSolution) -> None:
        self._w["trajectory.csv"].writerow(solution_row(sol))

    def on_fix(self, frame, row: dict, context) -> None:
        self._w["fixes.csv"].writerow(fix_row(row))

    def on_smoothed(self, est, keyframes: list) -> None:
        w = self._w["smoothed.csv"]
        for t, p, v, R, P in sorted(keyframes, key=lambda s: s[0]):
            w.writerow(state_row(t, est.frame.enu_to_lla(p), p, v, R, np.sqrt(np.diag(P)[3:6]), "trusted"))

    def on_innovations(self, items: list) -> None:
        w = self._w["innovations.csv"]
        for item in items:
            w.writerow(innovation_row(item))

    def on_events(self, events: list) -> None:
        for e in events:
            self.events_by_origin.setdefault(e.origin, []).append(e)

    def close(self, pipeline=None) -> None:
        for f in self._files.values():
            f.close()

    def write_events(self, groups: list) -> list:
        """events.jsonl: the lists of :class:`~navfuse.types.Event` in ``groups``, sorted by time (ties keep the
        groups' order); returns them as dicts."""
        events = sorted((e.as_dict() for g in groups for e in g), key=lambda e: e["t"])
        with open(self.out / "events.jsonl", "w") as f:
            for e in events:
                f.write(json.dumps(e) + "\n")
        return events

    def write_json(self, name: str, data: dict) -> None:
        (self.out / name).write_text(json.dumps(data, indent=2) + "\n")

