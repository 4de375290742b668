"""The install without and with the vision extra, in fresh venvs: their sizes, and a replay + report + export of a
log in the one without Open3D (what ``pip install navfuse`` gives a ground-station laptop).

    .venv/bin/python tools/venv_sizes.py [--log LOG] [--json docs/bench_venv_sizes.json]

Minutes (pip installs everything twice); not part of ``make test`` (tests/test_extras.py checks the same
commands with Open3D blocked).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_LOG = REPO.parent / "shared" / "data" / "logs" / "arducopter_sitl_autotest.tlog"


def du_mb(path: Path) -> float:
    total = 0
    for root, _, files in os.walk(path):
        for f in files:
            p = Path(root) / f
            if not p.is_symlink():
                total += p.stat().st_size
    return total / 1e6


def make_venv(where: Path, spec: str) -> dict:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "venv", str(where)], check=True)
    py = where / "bin" / "python"
    subprocess.run([str(py), "-m", "pip", "install", "-q", "--disable-pip-version-check", spec], check=True,
                   cwd=REPO)
    return {"spec": spec, "size_mb": round(du_mb(where), 1), "install_s": round(time.perf_counter() - t0, 1),
            "has_open3d": subprocess.run([str(py), "-c", "import open3d"], capture_output=True).returncode == 0}


def use_it(venv: Path, log: Path, work: Path) -> dict:
    """replay, EKF replay, report with exports, in the venv; each command's exit code."""
    nf = venv / "bin" / "navfuse"
    steps = {"replay": [nf, "replay", log, "--out", work / "run"],
             "replay_ekf": [nf, "replay", log, "--out", work / "ekf", "--estimator", "ekf"],
             "report": [nf, "report", work / "run", "--out", work / "rep", "--vs", work / "ekf"]}
    out = {k: subprocess.run([str(a) for a in cmd], capture_output=True, text=True).returncode
           for k, cmd in steps.items()}
    out["exports"] = sorted(p.name for p in (work / "rep").glob("*") if p.suffix in (".kml", ".geojson", ".tum"))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", default=str(DEFAULT_LOG if DEFAULT_LOG.is_file() else REPO / "logs" /
                                         "px4_octo_2015-06-11.px4log"))
    ap.add_argument("--json")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="navfuse-venvs-"))
    try:
        base = make_venv(tmp / "base", ".")
        base["use"] = use_it(tmp / "base", Path(args.log), tmp / "work")
        vision = make_venv(tmp / "vision", ".[vision]")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    result = {"log": args.log, "without_extra": base, "with_vision": vision,
              "ratio": round(base["size_mb"] / vision["size_mb"], 3)}
    print(json.dumps(result, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1) + "\n")
    ok = (not base["has_open3d"] and vision["has_open3d"] and all(v == 0 for k, v in base["use"].items()
                                                                   if k != "exports"))
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
