"""navfuse without the vision extra (Open3D): what a ground-station laptop with ``pip install navfuse`` can do.

Open3D is blocked in a child interpreter (``sys.modules["open3d"] = None``:
every import of it raises ImportError, as on a machine without it); the
commands then run as a user would. The real install without the extra, in a
fresh venv, is measured by ``tools/venv_sizes.py`` (docs/BENCHMARKS.md).
"""
from __future__ import annotations

import json
import subprocess
import sys

import pytest
from conftest import BUNDLED_PX4LOG

from navfuse.extras import ExtraMissing, have, missing_reason, require

WITHOUT_OPEN3D = ("import sys; sys.modules['open3d'] = None\n"
                  "from navfuse.cli import main\n"
                  "sys.exit(main(sys.argv[1:]))\n")


def navfuse_without_open3d(*argv) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", WITHOUT_OPEN3D, *map(str, argv)], capture_output=True, text=True,
                          timeout=300)


def test_the_missing_extra_is_named_with_its_install_line(monkeypatch):
    monkeypatch.setitem(sys.modules, "open3d", None)
    assert not have("open3d") and have("numpy")
    with pytest.raises(ExtraMissing, match=r"occlusion needs open3d, which is not installed \(pip install 'navfuse\[vision\]'\)"):
        require("open3d", "occlusion")
    assert "pip install 'navfuse[vision]'" in missing_reason("open3d", "x")


def test_replay_report_exports_and_the_ekf_work_without_open3d(tmp_path):
    log = BUNDLED_PX4LOG  # tools/venv_sizes.py does the same with the SITL tlog in a fresh venv
    for est in ("navfuse", "ekf"):
        r = navfuse_without_open3d("replay", log, "--out", tmp_path / est, "--estimator", est)
        assert r.returncode == 0, r.stderr
        s = json.loads((tmp_path / est / "summary.json").read_text())
        assert s["outputs"] > 100
    r = navfuse_without_open3d("report", tmp_path / "navfuse", "--out", tmp_path / "rep", "--vs", tmp_path / "ekf")
    assert r.returncode == 0, r.stderr
    for f in ("report.html", "report.json", "track.kml", "track.geojson", "origin.json", "navfuse.utm.tum"):
        assert (tmp_path / "rep" / f).stat().st_size > 100, f


def test_frames_without_open3d_the_orthophoto_fixes_still_come_and_occlusion_says_what_to_install(
        nadir_flight, tmp_path):
    r = navfuse_without_open3d("replay", nadir_flight / "flight.tlog", "--frames", nadir_flight, "--out", tmp_path / "r")
    assert r.returncode == 0, r.stderr
    rows = (tmp_path / "r" / "fixes.csv").read_text().splitlines()[1:]
    assert sum(1 for x in rows if x.split(",")[2] == "1") >= 20  # the nadir frames' orthophoto fixes
    r = navfuse_without_open3d("overlay", tmp_path / "r", "--out", tmp_path / "ov" / "o.mp4")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "pip install 'navfuse[vision]'" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "ov" / "o.mp4").exists()
