"""Campaigns (navfuse.campaign): the spec's expansion, and a real local Ray running one end to end, a failing
run and a resume included, then the campaign report."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import BUNDLED_PX4LOG

from navfuse.campaign.spec import CampaignError, expand_grid, load_campaign

SPEC = """
name = "t"
seed = 3
[inputs]
logs = ["{log}"]
[scenarios]
spoof = ["clean", "ramp:start=20,dur=30,rate={{rate}}"]
grid = {{ rate = [1, 2] }}
[[scenarios.random]]
n = 2
spoof = "step:start={{start}},dur=10,north=50"
start = [10, 30]
[[settings]]
name = "on"
[[settings]]
name = "off"
config = {{ navigator = {{ integrity = false }} }}
"""


def _write(tmp_path, text: str, name="c.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_the_spec_expands_grids_and_seeded_draws(tmp_path):
    c = load_campaign(_write(tmp_path, SPEC.format(log=BUNDLED_PX4LOG)))
    scen = sorted({r.scenario for r in c.runs})
    assert len(c.runs) == 5 * 2 and scen[:3] == ["clean", "ramp:start=20,dur=30,rate=1", "ramp:start=20,dur=30,rate=2"]
    steps = [s for s in scen if s.startswith("step")]
    assert len(steps) == 2 and all(10 <= float(s.split("start=")[1].split(",")[0]) <= 30 for s in steps)
    again = load_campaign(_write(tmp_path, SPEC.format(log=BUNDLED_PX4LOG), "d.toml"))
    assert [r.key for r in again.runs] == [r.key for r in c.runs]  # same seed, same runs, same keys
    assert len({r.key for r in c.runs}) == len(c.runs)
    assert expand_grid("clean", {}) == ["clean"]


def test_kitti_and_the_dr_bound_are_inputs_and_options(tmp_path):
    """``kitti = true`` adds the gtsam wheel's drive (stamped with the wheel's version); ``dr_bound = true`` marks
    the attacked runs only; without the option the keys are those of campaigns from before it."""
    from dataclasses import replace

    text = SPEC.format(log=BUNDLED_PX4LOG).replace("[inputs]\n", "dr_bound = true\n[inputs]\nkitti = true\n")
    c = load_campaign(_write(tmp_path, text))
    kitti = [r for r in c.runs if r.input == "kitti"]
    assert len(kitti) == len(c.runs) // 2 and kitti[0].input_stamp.startswith("gtsam ")
    assert all(r.dr_bound == (r.scenario != "clean") for r in c.runs)
    plain = load_campaign(_write(tmp_path, SPEC.format(log=BUNDLED_PX4LOG), "p.toml")).runs[1]
    assert replace(plain, dr_bound=True).key != plain.key
    import hashlib
    from dataclasses import asdict

    legacy = {k: v for k, v in asdict(plain).items() if k not in ("dr_bound", "sim")}
    assert plain.key == hashlib.sha256(json.dumps(legacy, sort_keys=True, separators=(",", ":")).encode()).hexdigest()
    with pytest.raises(CampaignError, match="kitti"):
        load_campaign(_write(tmp_path, '[inputs]\nkitti = "yes"\n', "k.toml"))


@pytest.mark.parametrize("bad, where", [
    ('spoof = ["ramp:start=5,rate=abc"]', "rate"),
    ('spoof = ["ramp:start=5,rate={r}"]', "no grid values for r"),
    ('spoof = ["warp:x=1"]', "warp"),
])
def test_a_bad_scenario_is_named(tmp_path, bad, where):
    text = f'[inputs]\nlogs = ["{BUNDLED_PX4LOG}"]\n[scenarios]\n{bad}\n'
    with pytest.raises(CampaignError, match=where):
        load_campaign(_write(tmp_path, text))


def test_bad_settings_inputs_and_keys_are_named(tmp_path):
    base = f'[inputs]\nlogs = ["{BUNDLED_PX4LOG}"]\n'
    with pytest.raises(CampaignError, match="lag_s"):
        load_campaign(_write(tmp_path, base + '[[settings]]\nname = "x"\nconfig = { navigator = { smoother = '
                                              '{ lag_s = -1 } } }\n'))
    with pytest.raises(CampaignError, match="matches no file"):
        load_campaign(_write(tmp_path, '[inputs]\nlogs = ["nothing*.tlog"]\n'))
    with pytest.raises(CampaignError, match="unknown keys"):
        load_campaign(_write(tmp_path, base + 'speed = 3\n'))
    with pytest.raises(CampaignError, match=r"simulated\[0\]\.seeds"):
        load_campaign(_write(tmp_path, '[[inputs.simulated]]\nseeds = ["a"]\n'))
    with pytest.raises(CampaignError, match=r"simulated\[0\]\.config\.duration_s"):
        load_campaign(_write(tmp_path, '[[inputs.simulated]]\nconfig = { duration_s = 0 }\n'))


@pytest.fixture(scope="module")
def e2e(tmp_path_factory):
    """The px4log, KITTI and a simulated flight clean and under a 50 m step (each step with its dead-reckoning
    bound), a damaged tlog and a flight that cannot be simulated (their runs fail with the reason), on
    ray.init(num_cpus=2); then --resume runs only the failures again; then the same spec again from scratch
    into another directory; then the campaign report of the first."""
    pytest.importorskip("ray", reason="the campaign extra (make test installs it)")
    import ray

    from navfuse.bench.campaign import prepare_sim, run_one
    from navfuse.campaign.run import run_campaign
    from navfuse.report.campaign import build_campaign_report

    tmp_path = tmp_path_factory.mktemp("e2e")
    bad = tmp_path / "damaged.tlog"
    bad.write_bytes(bytes(range(256)) * 40)
    spec = _write(tmp_path, f'name = "e2e"\nkeep_runs = 1\ndr_bound = true\n[inputs]\nkitti = true\n'
                            f'logs = ["{BUNDLED_PX4LOG}", "{bad}"]\n'
                            '[[inputs.simulated]]\nname = "tiny"\nseeds = [4]\n'
                            'config = { duration_s = 45, frames = false }\n'
                            '[[inputs.simulated]]\nname = "bad"\nconfig = { duration_s = 45, vehicle = "boat" }\n'
                            f'[scenarios]\nspoof = ["clean", "step:start=20,dur=20,north=50"]\n')
    c = load_campaign(spec)
    # Run again from scratch: the bundled log and the damaged one, clean (the same keys as theirs in the first);
    # KITTI, the simulated flight and the step are left out of it for time (replays' determinism, attacked ones
    # too, has its own tests).
    c_again = load_campaign(_write(tmp_path, spec.read_text().replace("kitti = true\n", "").split(
        "[[inputs.simulated]]")[0] + '[scenarios]\nspoof = ["clean"]\n', "again.toml"))
    out, again = tmp_path / "out", tmp_path / "again"
    seen = []
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)  # one local Ray for the three campaigns
    try:
        r = run_campaign(c, out, run_one, workers=2, progress=lambda d, f, t: seen.append((d, f, t)),
                         prepare_fn=prepare_sim)
        r2 = run_campaign(c, out, run_one, workers=2, resume=True, prepare_fn=prepare_sim)
        run_campaign(c_again, again, run_one, workers=2, prepare_fn=prepare_sim)
    finally:
        ray.shutdown()
    fig = build_campaign_report(out, tmp_path / "rep")
    return {"out": out, "again": again, "rep": tmp_path / "rep", "r": r, "r2": r2, "seen": seen, "fig": fig}


def test_a_campaign_on_a_real_local_ray_with_a_failure_and_a_resume(e2e):
    """The rows of every run, the failures with their reasons, the resume, the report's figures (fixture e2e)."""
    import pyarrow.parquet as pq

    out, r, r2, seen, tmp_path = e2e["out"], e2e["r"], e2e["r2"], e2e["seen"], e2e["rep"].parent
    assert r == {"runs": 10, "ran": 10, "skipped": 0, "failed": 4, "results": str(out / "results.parquet")}
    assert seen[-1] == (10, 4, 10)
    rows = pq.read_table(out / "results.parquet").to_pylist()
    by = {(row["input"], row["scenario"]): row for row in rows}
    assert {k: v["status"] for k, v in by.items()} == {
        (BUNDLED_PX4LOG.name, "clean"): "ok", (BUNDLED_PX4LOG.name, "step:start=20,dur=20,north=50"): "ok",
        ("damaged.tlog", "clean"): "failed", ("damaged.tlog", "step:start=20,dur=20,north=50"): "failed",
        ("kitti", "clean"): "ok", ("kitti", "step:start=20,dur=20,north=50"): "ok",
        ("sim:tiny:seed4", "clean"): "ok", ("sim:tiny:seed4", "step:start=20,dur=20,north=50"): "ok",
        ("sim:bad:seed1", "clean"): "failed", ("sim:bad:seed1", "step:start=20,dur=20,north=50"): "failed"}
    clean, step = by[(BUNDLED_PX4LOG.name, "clean")], by[(BUNDLED_PX4LOG.name, "step:start=20,dur=20,north=50")]
    assert clean["h_rmse_m"] < 2.0 and clean["false_alarms"] == 0  # a clean replay counts its alarms (it gave None)
    assert step["suspected_after_s"] is not None and step["suspected_after_s"] < 2.0  # a 50 m step: at once
    # dr_bound = true: the attacked runs' windows dead-reckoned, monitor off; a step caught at once costs no more
    kitti_clean, kitti_step = by[("kitti", "clean")], by[("kitti", "step:start=20,dur=20,north=50")]
    assert kitti_clean["h_rmse_m"] < 0.5 and kitti_clean["false_alarms"] == 0 and kitti_clean["dr_bound_m"] is None
    assert kitti_step["suspected_after_s"] <= 1.0 and kitti_step["run_dir"] is None
    # a simulated input: flown once (cached in DIR/sims), scored against its truth; one that cannot be flown
    # fails its runs with the simulator's reason
    sim_step = by[("sim:tiny:seed4", "step:start=20,dur=20,north=50")]
    assert by[("sim:tiny:seed4", "clean")]["reference"].startswith("truth") and len(list((out / "sims").iterdir())) == 1
    assert "the simulated input failed" in by[("sim:bad:seed1", "clean")]["error"] and "boat" in by[("sim:bad:seed1", "clean")]["error"]
    for row in (step, kitti_step, sim_step):
        assert row["max_error_in_attack_m"] <= 1.1 * row["dr_bound_m"] and row["error_30s_after_end_m"] <= 5.0, row
    assert "damaged.tlog" in by[("damaged.tlog", "clean")]["error"]
    kept = [row for row in rows if row["run_dir"]]
    assert len(kept) == 1 and kept[0]["key"] == step["key"]  # keep_runs = 1: the worst
    # (the resume ran in the same Ray session, before these checks: it re-ran only the failures)

    assert r2["ran"] == 4 and r2["skipped"] == 6 and r2["failed"] == 4  # the failures again, nothing else
    assert len(pq.read_table(out / "results.parquet")) == 10

    fig = e2e["fig"]
    assert fig["per_settings"][0]["runs"] == 10 and fig["per_settings"][0]["failed"] == 4
    assert len(fig["failures"]) == 4 and fig["worst"][0]["key"] == step["key"]
    bounds = {(b["input"], b["scenario"]): b["dr_bound_m"] for b in fig["by_scenario"]}
    assert bounds[("kitti", kitti_step["scenario"])] == kitti_step["dr_bound_m"] and bounds[("kitti", "clean")] is None
    page = (tmp_path / "rep" / "campaign.html").read_text()
    assert f'href="runs/{step["key"][:16]}/report.html"' in page and (tmp_path / "rep" / "runs").is_dir()
    assert 'id="onoff"' in page  # integrity on against off, the dead-reckoning bound beside
    assert json.loads((tmp_path / "rep" / "campaign.json").read_text())["failures"][0]["input"] == "damaged.tlog"


def test_the_same_spec_twice_gives_the_same_table(e2e):
    """Run again from scratch (the logs' clean runs of the campaign, fixture e2e), the rows are those of the
    first run but for the timing and memory columns and where the run directories went."""
    def table(out):
        rows = [json.loads(x) for x in (out / "results.jsonl").read_text().splitlines()]
        return {r["key"]: {k: v for k, v in r.items() if k not in ("wall_s", "rss_mb", "run_dir")} for r in rows}

    first, second = table(e2e["out"]), table(e2e["again"])
    assert len(first) == 10 and len(second) == 2
    assert {k: first[k] for k in second} == second
    assert sum(r["status"] == "ok" for r in second.values()) == 1  # the bundled log's clean run, compared whole


def test_the_campaign_page_draws_in_chromium(e2e):
    """In headless Chromium the campaign page draws its four figures (the ROC, detection against ramp rate, the
    error CDFs, integrity on against off) with their data (the CDFs: clean and step; on against off: the
    settings and the DR bounds), says why the ramp panel is empty, and logs no script error."""
    from selenium.webdriver.support.ui import WebDriverWait
    from test_web import _browser

    driver = _browser()
    try:
        driver.get((e2e["rep"] / "campaign.html").as_uri())
        ids = ["roc", "pd", "cdf", "onoff"]
        WebDriverWait(driver, 60).until(lambda d: d.execute_script(
            "return arguments[0].every(i => { var g = document.getElementById(i); return g && g._fullLayout; });",
            ids))
        traces = driver.execute_script("return arguments[0].map(i => document.getElementById(i).data.length);", ids)
        assert dict(zip(ids, traces)) == {"roc": 1, "pd": 0, "cdf": 2, "onoff": 2}  # one settings table, no ramp
        note = driver.execute_script("return document.getElementById('pd')._fullLayout.annotations.map(a => a.text);")
        assert note == ["no ramp scenario in this campaign"]  # not an empty plot that reads "nothing detected"
        errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
        assert not errors, errors
    finally:
        driver.quit()


def test_a_quadrotor_path_is_an_input_scored_against_its_rtk_truth(quad_dir, tmp_path):
    """``inputs.quadrotor``: each IMU file beside its RTK truth (the GNSS synthesised around it) is an input; a
    run of a 50 m step on it is caught at once, held to its dead-reckoning bound, and back within 5 s."""
    from navfuse.bench.campaign import run_one

    spec = _write(tmp_path, f'dr_bound = true\n[inputs]\nquadrotor = "{quad_dir}"\n'
                            '[scenarios]\nspoof = ["step:start=20,dur=15,north=50"]\n')
    runs = load_campaign(spec).runs
    assert sorted(r.input_name for r in runs) == ["quadrotor:h11_IMU_1", "quadrotor:h11_IMU_2"]
    row = run_one(runs[0], str(tmp_path / "runs"))
    assert row["status"] == "ok" and row["input"] == "quadrotor:h11_IMU_1" and row["run_dir"] is None, row
    assert row["suspected_after_s"] < 0.5 and row["max_error_in_attack_m"] <= 1.1 * row["dr_bound_m"]
    assert row["recovered_after_end_s"] is not None and row["recovered_after_end_s"] <= 5.0 and row["false_alarms"] == 0
    with pytest.raises(CampaignError, match="quadrotor"):
        load_campaign(_write(tmp_path, f'[inputs]\nquadrotor = "{tmp_path}"\n', "q.toml"))


def test_a_reused_worker_reports_each_runs_own_peak_memory():
    """Workers run many tasks: the peak RSS starts again at each (Linux clear_refs), so a run after a big one
    does not report the big one's peak."""
    import numpy as np

    from navfuse.campaign.run import _rss_mb, reset_peak_rss

    if not Path("/proc/self/clear_refs").exists():
        pytest.skip("no /proc here: the peak is the worker's lifetime one")
    big = np.ones(40_000_000)  # 320 MB
    big[::4096] = 2.0
    peak = _rss_mb()
    del big
    reset_peak_rss()
    assert _rss_mb() < peak - 250.0, (peak, _rss_mb())
