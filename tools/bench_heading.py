"""The magnetometer's heading and the fast start on every shared log, with the magnetometer on and off.

Per log: the first output's delay after the first good fix, the horizontal RMSE against the log's truth (or the
onboard estimate), the yaw RMS against the truth and the autopilot; and a 30 deg magnetometer bias for 20 s
(``magbias``) from 10 s after the first fix, scored by the largest yaw error against the reference in it.

    .venv/bin/python tools/bench_heading.py --logs ../shared/data/logs --json docs/bench_heading.json
"""
from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from navfuse.apps.replay import replay
from navfuse.fusion.config import NavigatorConfig
from navfuse.gnss.attacks import parse_spec
from navfuse.io.logs import LogError, LogReader
from navfuse.report.runio import load_run
from navfuse.types import AttitudeRef, Truth

REPO = Path(__file__).resolve().parents[1]


def _reference_yaw(log: str) -> tuple[str, np.ndarray, np.ndarray]:
    """``(source, t, yaw rad)`` of the truth's attitude when the log has one, else the autopilot's."""
    truth, att = [], []
    for r in LogReader(log):
        if isinstance(r, Truth) and r.rpy_rad is not None:
            truth.append((r.t, r.rpy_rad[2], r.source))
        elif isinstance(r, AttitudeRef):
            att.append((r.t, r.rpy_rad[2], r.source))
    ref = truth or att
    return ref[0][2], np.array([x[0] for x in ref]), np.array([x[1] for x in ref])


def _yaw_errors(run_dir: Path, ref) -> tuple[np.ndarray, np.ndarray]:
    """``(t, |yaw error| deg)`` of the online output (trajectory.csv) at the reference's times (within 60 ms)."""
    tr = np.genfromtxt(run_dir / "trajectory.csv", delimiter=",", names=True, usecols=("t", "yaw"))
    _, t_ref, yaw_ref = ref
    k = np.clip(np.searchsorted(tr["t"], t_ref), 0, len(tr) - 1)
    ok = np.abs(tr["t"][k] - t_ref) < 0.06
    d = np.degrees(np.angle(np.exp(1j * (np.radians(tr["yaw"][k[ok]]) - yaw_ref[ok]))))
    return t_ref[ok], np.abs(d)


def _event_t(run, kind: str) -> float:
    return next(e["t"] for e in run.events if e["kind"] == kind)


def one(log: str, out: Path, mag: bool, attack: str = "") -> dict:
    cfg = NavigatorConfig()
    cfg.mag.enabled = mag
    s = replay(log, str(out), cfg, attacks=[parse_spec(attack)] if attack else [])
    run = load_run(out)
    ref = _reference_yaw(log)
    t, e = _yaw_errors(out, ref)
    pos = s.get("truth") or s.get("vs_onboard_estimate") or {}
    init = next(x["detail"] for x in run.events if x["kind"] == "initialised")
    row = {"mag": mag, "first_output_after_fix_s": round(float(run.online.t[0]) - _event_t(run, "origin"), 2),
           "horizontal_rmse_m": pos.get("horizontal_rmse_m"), "position_reference": pos.get("source"),
           "yaw_reference": ref[0], "yaw_rms_deg": round(float(np.sqrt(np.mean(e ** 2))), 2) if len(e) else None,
           "alignment": init.split(":")[0].removeprefix("alignment ")}
    if attack:
        w = s["attacks"][0]
        inside = (t >= w["start_t"]) & (t < w["end_t"])
        row["attack"] = attack
        row["max_yaw_error_in_window_deg"] = round(float(e[inside].max()), 2) if inside.any() else None
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", default=str(REPO.parent / "shared" / "data" / "logs"))
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    logs = sorted(Path(a.logs).glob("*")) + [REPO / "logs" / "px4_octo_2015-06-11.px4log"]
    seen, results = set(), []
    with tempfile.TemporaryDirectory() as tmp:
        for log in logs:
            if log.name in seen or not log.is_file():
                continue
            seen.add(log.name)
            entry = {"log": log.name, "runs": []}
            for mag in (True, False):
                try:
                    entry["runs"].append(one(str(log), Path(tmp) / f"{log.stem}_{mag}", mag))
                except LogError as e:
                    entry["runs"].append({"mag": mag, "refused": e.problem})
            if "refused" not in entry["runs"][0]:
                run = load_run(Path(tmp) / f"{log.stem}_True")
                t_log0 = next(iter(LogReader(str(log)))).t
                start = max(float(run.online.t[0]) + 5.0, _event_t(run, "origin") + 10.0) - t_log0
                if float(run.online.t[-1]) - t_log0 >= start + 20.0:
                    spec = f"magbias:start={start:.1f},dur=20,deg=30"
                    entry["runs"].append(one(str(log), Path(tmp) / f"{log.stem}_bias", True, spec))
            print(json.dumps(entry))
            results.append(entry)
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
