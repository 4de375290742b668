"""``navfuse report``: the page and its numbers from real replays; the reference is stated."""
import json

import numpy as np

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
    assert html.count("<img ") >= 2 and "no truth in this log" in html  # the CDF and the events
    assert 'id="time"' in html and 'id="map"' in html and "Plotly.newPlot" in html  # the interactive figures
    assert "<script src" not in html and "<link" not in html  # self-contained: no external resources
    assert (out / "reference.tum").is_file() and (out / f"{px4_run.name}.tum").is_file()
    # The heading against the autopilot's ATT: the magnetometer holds it within the 5 deg RMS.
    assert row["yaw_rms"] is not None and row["yaw_rms"] <= 5.0
    assert "attitude error against the autopilot&#x27;s attitude (DF:ATT)" in html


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


def test_exports_open_in_evo_pyproj_and_an_xml_parser(px4_run, tmp_path):
    """The report's exports, read back by the tools they are for: evo reads both TUM files with the estimate's
    attitude (its yaw is trajectory.csv's), the UTM poses project back to trajectory.csv's latitude and
    longitude, GeoJSON and KML hold the estimate from its first row to its last."""
    import csv
    import math
    import xml.etree.ElementTree as ET

    import numpy as np
    from evo.tools import file_interface
    from pyproj import Proj, Transformer

    from navfuse.geo import euler_from_R_enu_frd, quat_to_R

    out = tmp_path / "rep"
    assert main(["report", str(px4_run), "--out", str(out)]) == 0
    with open(px4_run / "trajectory.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    enu = file_interface.read_tum_trajectory_file(str(out / f"{px4_run.name}.tum"))
    utm = file_interface.read_tum_trajectory_file(str(out / f"{px4_run.name}.utm.tum"))
    assert enu.num_poses == utm.num_poses == len(rows)
    for k in (0, len(rows) // 2, len(rows) - 1):
        r = rows[k]
        assert np.allclose(enu.positions_xyz[k], [float(r[c]) for c in "enu"], atol=1e-6)
        roll, pitch, yaw = euler_from_R_enu_frd(quat_to_R(enu.orientations_quat_wxyz[k]))
        assert math.degrees(yaw) == pytest.approx(float(r["yaw"]), abs=1e-3)
        assert math.degrees(roll) == pytest.approx(float(r["roll"]), abs=1e-3)
    origin = json.loads((out / "origin.json").read_text())
    back = Transformer.from_crs(f"EPSG:{origin['utm_epsg']}", "EPSG:4326", always_xy=True)
    lon, lat = back.transform(utm.positions_xyz[:, 0], utm.positions_xyz[:, 1])
    lat_csv = np.array([float(r["lat"]) for r in rows])
    lon_csv = np.array([float(r["lon"]) for r in rows])
    assert np.max(np.abs(lat - lat_csv)) < 2e-7 and np.max(np.abs(lon - lon_csv)) < 2e-7  # the CSV's 7 decimals
    # The UTM attitude is the ENU one turned about the vertical by the grid's meridian convergence, as PROJ
    # gives it at the origin.
    turn = quat_to_R(utm.orientations_quat_wxyz[0]) @ quat_to_R(enu.orientations_quat_wxyz[0]).T
    convergence = Proj(f"EPSG:{origin['utm_epsg']}").get_factors(origin["lon"], origin["lat"]).meridian_convergence
    assert np.allclose(turn[2], [0, 0, 1], atol=1e-7)
    assert math.degrees(math.atan2(turn[1, 0], turn[0, 0])) == pytest.approx(convergence, abs=2e-5)
    gj = json.loads((out / "track.geojson").read_text())
    est = next(f for f in gj["features"] if f["properties"]["kind"] == "estimate")
    first, last = est["geometry"]["coordinates"][0], est["geometry"]["coordinates"][-1]
    assert first[:2] == pytest.approx([lon_csv[0], lat_csv[0]], abs=1e-7)
    assert last[:2] == pytest.approx([lon_csv[-1], lat_csv[-1]], abs=1e-7)
    assert {f["properties"]["kind"] for f in gj["features"]} >= {"estimate", "reference", "gnss"}
    ns = {"k": "http://www.opengis.net/kml/2.2"}
    doc = ET.parse(out / "track.kml").getroot()
    marks = doc.findall(".//k:Placemark", ns)
    assert len(marks) == len(gj["features"])
    coords = marks[0].find(".//k:coordinates", ns).text.split()
    assert [float(x) for x in coords[0].split(",")[:2]] == pytest.approx([lon_csv[0], lat_csv[0]], abs=1e-7)


def test_the_page_zooms_all_time_panels_together_and_fetches_nothing(px4_run, tmp_path):
    """In headless Chromium: a drag across the first time panel zooms the shared time axis of every panel (the
    error, attitude, NEES, speed and NIS panels all sit on it); every request the page made is the file itself
    or a data: URI (plotly.js and the images are inline)."""
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait
    from test_web import _browser

    out = tmp_path / "rep"
    assert main(["report", str(px4_run), "--out", str(out)]) == 0
    driver = _browser(network_log=True)
    try:
        driver.get((out / "report.html").as_uri())
        WebDriverWait(driver, 60).until(lambda d: d.execute_script(
            "var g = document.getElementById('time'); return g && g._fullLayout && g._fullLayout.xaxis != null;"))
        layout = driver.execute_script("""var L = document.getElementById('time')._fullLayout;
            return {range: L.xaxis.range.slice(), subplots: L._subplots.cartesian.slice(),
                    titles: Object.keys(L).filter(k => /^yaxis[0-9]*$/.test(k)).map(k => L[k].title.text)};""")
        assert len(layout["subplots"]) >= 5 and all(sp.startswith("xy") for sp in layout["subplots"])
        assert any("NEES" in t for t in layout["titles"]) and any("attitude" in t for t in layout["titles"])
        drag = driver.find_elements(By.CSS_SELECTOR, "#time .nsewdrag")[0]
        w = drag.size["width"]
        ActionChains(driver).move_to_element_with_offset(drag, int(-0.3 * w), 0).click_and_hold() \
            .move_by_offset(int(0.2 * w), 0).release().perform()
        WebDriverWait(driver, 10).until(lambda d: d.execute_script(
            "return document.getElementById('time')._fullLayout.xaxis.range[1]") != layout["range"][1])
        zoomed = driver.execute_script("return document.getElementById('time')._fullLayout.xaxis.range.slice();")
        span0, span1 = layout["range"][1] - layout["range"][0], zoomed[1] - zoomed[0]
        assert 0.1 * span0 < span1 < 0.35 * span0, (layout["range"], zoomed)
        assert layout["range"][0] < zoomed[0] < zoomed[1] < layout["range"][1]
        requests = [json.loads(e["message"])["message"] for e in driver.get_log("performance")]
        urls = [r["params"]["request"]["url"] for r in requests if r["method"] == "Network.requestWillBeSent"]
        assert urls and all(u.startswith(("file://", "data:")) for u in urls), urls
        assert driver.execute_script("return document.querySelector('.warn') === null;")  # a clean run: no warning
    finally:
        driver.quit()


def test_warnings_name_what_a_reader_must_see_first():
    from navfuse.report.build import warnings_of

    ok = {"run": "a", "nees99": 0.97, "h_max": 3.0, "integrity": {"windows": [{"spec": "ramp:start=5",
                                                                                "recovered_after_end_s": 4.0}]}}
    assert warnings_of([ok]) == []
    bad = {"run": "b", "nees99": 0.42, "h_max": 3400.0,
           "integrity": {"windows": [{"spec": "ramp:start=60,dur=120,rate=2", "recovered_after_end_s": None}]}}
    w = warnings_of([ok, bad])
    assert len(w) == 3 and all(x.startswith("b: ") for x in w)
    assert "never recovered after the attack ramp:start=60,dur=120,rate=2" in w[0]
    assert "42 %" in w[1] and "3400 m" in w[2]


def test_the_drift_curve_counts_only_fused_fixes(tmp_path):
    """GNSS fixes the monitor refused (used 0) do not reset the time since the last fix."""
    from navfuse.geo import LocalFrame
    from navfuse.report.build import fused_fix_times
    from navfuse.report.runio import Run

    rows = ["t,source,nis,dof,used"] + [f"{t},gnss,1.0,2,{int(t < 10 or t >= 20)}" for t in range(30)] + \
           [f"{t}.5,gnss_velocity,1.0,3,1" for t in range(30)]
    (tmp_path / "innovations.csv").write_text("\n".join(rows) + "\n")
    run = Run(tmp_path, LocalFrame(60.0, 22.0, 0.0), None, None, [], {}, {})
    assert fused_fix_times(run).tolist() == [float(t) for t in range(30) if t < 10 or t >= 20]


def test_thinning_keeps_every_peak_and_bands_cover_each_untrusted_stretch():
    from navfuse.report.interactive import state_bands, thin_index

    rng = np.random.default_rng(3)
    y = rng.normal(size=100_000)
    y[[777, 55_555]] = [50.0, -60.0]
    idx = thin_index(y, 1000)
    assert len(idx) <= 2001 and 777 in idx and 55_555 in idx and idx[0] == 0 and idx[-1] == len(y) - 1
    assert np.all(np.diff(idx) > 0)
    assert thin_index(y[:10], 1000).tolist() == list(range(10))
    t = np.arange(8.0)
    states = ["trusted", "suspect", "suspect", "rejected", "rejected", "probation", "trusted", "trusted"]
    assert state_bands(t, states) == [(1.0, 3.0, "suspect"), (3.0, 5.0, "rejected"), (5.0, 6.0, "probation")]
    assert state_bands(t, ["rejected"] * 8) == [(0.0, 7.0, "rejected")]
