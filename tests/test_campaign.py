"""Campaigns (navfuse.campaign): the spec's expansion, and a real local Ray running one end to end, a failing
run and a resume included, then the campaign report."""
from __future__ import annotations

import json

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


def test_a_campaign_on_a_real_local_ray_with_a_failure_and_a_resume(tmp_path):
    """The px4log clean and under a 50 m step, and a damaged tlog (its two runs fail with the reader's reason),
    on ray.init(num_cpus=2); then --resume runs only the failures again; then the campaign report."""
    pytest.importorskip("ray", reason="the campaign extra (make test installs it)")
    import pyarrow.parquet as pq

    from navfuse.apps.campaign import run_one
    from navfuse.campaign.run import run_campaign
    from navfuse.report.campaign import build_campaign_report

    bad = tmp_path / "damaged.tlog"
    bad.write_bytes(bytes(range(256)) * 40)
    spec = _write(tmp_path, f'name = "e2e"\nkeep_runs = 1\n[inputs]\nlogs = ["{BUNDLED_PX4LOG}", "{bad}"]\n'
                            f'[scenarios]\nspoof = ["clean", "step:start=20,dur=20,north=50"]\n')
    c = load_campaign(spec)
    out = tmp_path / "out"
    seen = []
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)  # one local Ray for both campaigns
    try:
        r = run_campaign(c, out, run_one, workers=2, progress=lambda d, f, t: seen.append((d, f, t)))
        r2 = run_campaign(c, out, run_one, workers=2, resume=True)
    finally:
        ray.shutdown()
    assert r == {"runs": 4, "ran": 4, "skipped": 0, "failed": 2, "results": str(out / "results.parquet")}
    assert seen[-1] == (4, 2, 4)
    rows = pq.read_table(out / "results.parquet").to_pylist()
    by = {(row["input"], row["scenario"]): row for row in rows}
    assert {k: v["status"] for k, v in by.items()} == {
        (BUNDLED_PX4LOG.name, "clean"): "ok", (BUNDLED_PX4LOG.name, "step:start=20,dur=20,north=50"): "ok",
        ("damaged.tlog", "clean"): "failed", ("damaged.tlog", "step:start=20,dur=20,north=50"): "failed"}
    clean, step = by[(BUNDLED_PX4LOG.name, "clean")], by[(BUNDLED_PX4LOG.name, "step:start=20,dur=20,north=50")]
    assert clean["h_rmse_m"] < 2.0 and clean["false_alarms"] in (0, None)
    assert step["suspected_after_s"] is not None and step["suspected_after_s"] < 2.0  # a 50 m step: at once
    assert "damaged.tlog" in by[("damaged.tlog", "clean")]["error"]
    kept = [row for row in rows if row["run_dir"]]
    assert len(kept) == 1 and kept[0]["key"] == step["key"]  # keep_runs = 1: the worst
    # (the resume ran in the same Ray session, before these checks: it re-ran only the failures)

    assert r2["ran"] == 2 and r2["skipped"] == 2 and r2["failed"] == 2  # the failures again, nothing else
    assert len(pq.read_table(out / "results.parquet")) == 4

    fig = build_campaign_report(out, tmp_path / "rep")
    assert fig["per_settings"][0]["runs"] == 4 and fig["per_settings"][0]["failed"] == 2
    assert len(fig["failures"]) == 2 and fig["worst"][0]["key"] == step["key"]
    page = (tmp_path / "rep" / "campaign.html").read_text()
    assert f'href="runs/{step["key"][:16]}/report.html"' in page and (tmp_path / "rep" / "runs").is_dir()
    assert json.loads((tmp_path / "rep" / "campaign.json").read_text())["failures"][0]["input"] == "damaged.tlog"
