"""``navfuse report``: the page and its numbers from real replays; the reference is stated."""
import json

import pytest
from conftest import BUNDLED_PX4LOG

from navfuse.apps.replay import replay
from navfuse.cli import main


@pytest.fixture(scope="module")
def px4_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("px4") / "run"
    replay(str(BUNDLED_PX4LOG), str(d))
    return d


def test_report_without_truth_states_its_reference(px4_run, tmp_path, capsys):
    out = tmp_path / "rep"
    assert main(["report", str(px4_run), "--out", str(out)]) == 0
    rep = json.loads((out / "report.json").read_text())
    assert "no truth in this log" in rep["reference"] and "DF:GPOS" in rep["reference"]
    (row,) = rep["runs"]
    # The same figure the replay's own summary gives, computed the other way (interpolating the estimate).
    s = json.loads((px4_run / "summary.json").read_text())
    assert row["h_rmse"] == pytest.approx(s["vs_onboard_estimate"]["horizontal_rmse_m"], abs=0.15)
    assert row["v_rmse"] is None  # another height datum: not compared
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 3 and "no truth in this log" in html
    assert "<script src" not in html and "<link" not in html  # self-contained: no external resources
    assert (out / "reference.tum").is_file() and (out / f"{px4_run.name}.tum").is_file()
    # The heading against the autopilot's ATT: the magnetometer holds it within the 5 deg RMS.
    assert row["yaw_rms"] is not None and row["yaw_rms"] <= 5.0
    assert "yaw error against the autopilot&#x27;s attitude (DF:ATT)" in html


def test_report_compares_runs(px4_run, tmp_path):
    ekf = tmp_path / "ekf"
    replay(str(BUNDLED_PX4LOG), str(ekf), estimator="ekf")
    out = tmp_path / "rep"
    assert main(["report", str(px4_run), "--vs", str(ekf), "--out", str(out)]) == 0
    rep = json.loads((out / "report.json").read_text())
    assert [r["estimator"] for r in rep["runs"]] == ["navfuse", "ekf"]


def test_report_on_a_non_run_is_one_line(tmp_path, capsys):
    assert main(["report", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "summary.json" in err[0]


def test_page_renders_in_headless_chromium(px4_run, tmp_path):
    """A real browser draws the page: the screenshot holds the plots (many coloured pixels), not a blank page."""
    import shutil
    import subprocess

    import numpy as np

    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        pytest.skip("Debian's chromium is not installed (apt-get install chromium)")
    out = tmp_path / "rep"
    assert main(["report", str(px4_run), "--out", str(out)]) == 0
    shot = tmp_path / "shot.png"
    subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                    "--disable-background-networking", "--disable-component-update", "--disable-sync",
                    f"--user-data-dir={tmp_path / 'profile'}", "--window-size=1000,1800",
                    f"--screenshot={shot}", (out / "report.html").as_uri()],
                   capture_output=True, timeout=120, check=False)
    assert shot.is_file()
    import matplotlib.image as mpimg

    img = mpimg.imread(str(shot))[:, :, :3]
    coloured = np.mean((img.max(axis=2) - img.min(axis=2)) > 0.2)  # saturated pixels: plot lines, not text
    assert coloured > 0.002, coloured
