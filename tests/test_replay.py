"""``navfuse replay``: the run directory on real logs, against the truth or the autopilot they carry."""
import csv
import io
import json

import numpy as np
import pytest
from conftest import BUNDLED_PX4LOG
from tqdm import tqdm

from navfuse.apps.replay import ProgressSink, replay
from navfuse.cli import main
from navfuse.gnss.attacks import parse_spec
from navfuse.rundir import TRAJECTORY_COLUMNS


@pytest.fixture(scope="module")
def px4log_run(tmp_path_factory):
    """The bundled px4log replayed with the defaults: ``(run directory, summary)``; tests read it, never write."""
    out = tmp_path_factory.mktemp("px4log") / "run"
    return out, replay(str(BUNDLED_PX4LOG), str(out))


def test_px4log_run_directory(tmp_path):
    out = tmp_path / "run"
    log_tty = io.StringIO()
    with tqdm(total=BUNDLED_PX4LOG.stat().st_size, file=log_tty) as bar:  # what a terminal would show
        s = replay(str(BUNDLED_PX4LOG), str(out), progress=bar.update, sinks=[ProgressSink(bar, every_s=0.0)])
    for name in ("trajectory.csv", "smoothed.csv", "events.jsonl", "fixes.csv", "config.json", "summary.json"):
        assert (out / name).is_file(), name
    rows = list(csv.DictReader(open(out / "trajectory.csv")))
    assert list(rows[0].keys()) == TRAJECTORY_COLUMNS
    assert len(rows) > 3000  # IMU rate output after alignment
    t = [float(r["t"]) for r in rows]
    assert t == sorted(t)
    shown = log_tty.getvalue()  # the bar's postfix followed the log's time to its last output
    assert f"log t {t[0]:.1f} s" in shown and f"log t {t[-1]:.1f} s" in shown and "100%" in shown
    # No truth in a real log: the autopilot's own estimate is the reference, and we agree with it.
    assert s["truth"] is None
    assert s["vs_onboard_estimate"]["source"] == "DF:GPOS"
    assert s["vs_onboard_estimate"]["horizontal_rmse_m"] < 2.0
    assert json.loads((out / "config.json").read_text())["navigator"]["smoother"]["lag_s"] == 10.0
    kinds = [json.loads(line)["kind"] for line in open(out / "events.jsonl")]
    assert "initialised" in kinds
    inn = list(csv.DictReader(open(out / "innovations.csv")))
    nis = np.array([float(r["nis"]) for r in inn if r["source"] == "gnss"])
    assert len(nis) > 200 and np.isfinite(nis).all()
    # chi-square(2) has median 1.39; against the receiver's whole EPH (1.6 m) the median was 0.16, its error
    # being slow (shared by consecutive fixes); against the covariance the log's own fixes measured (integrity.py,
    # "Measured S") it is 0.7. Below 5: nothing is grossly inconsistent.
    assert 0.05 < np.median(nis) < 5.0


def test_px4log_with_the_monitor_rejects_nothing_and_costs_at_most_10_percent(px4log_run, tmp_path):
    """The monitor is on by default. On this real flight it rejects no position fix. In the fast turn at
    619-621 s the IMU prediction drifts beyond its own covariance (the receiver's velocity NIS climbs 11, 14,
    32, ... 71): the velocity gate's learnt scale follows it, so every receiver velocity is still fused, and
    issue 20's rule for a clean log holds: the RMSE with the monitor at most 1.1x the one without it (it was
    0.58 against 0.46 m when the gate left the turn's velocities out)."""
    from navfuse.fusion.config import NavigatorConfig

    s = px4log_run[1]
    c = s["estimator_counters"]
    assert "gnss_rejected" not in c and "gnss_velocity_rejected" not in c, c
    plain = replay(str(BUNDLED_PX4LOG), str(tmp_path / "plain"), NavigatorConfig(integrity=False))
    assert s["vs_onboard_estimate"]["horizontal_rmse_m"] <= 1.10 * plain["vs_onboard_estimate"]["horizontal_rmse_m"]


def test_replay_is_deterministic(px4log_run, tmp_path):
    """The same log replayed again in the same process (other replays between them): the same bytes."""
    replay(str(BUNDLED_PX4LOG), str(tmp_path / "b"))
    for name in ("trajectory.csv", "smoothed.csv", "innovations.csv"):
        assert (px4log_run[0] / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name


def test_sitl_tlog_against_simstate(sitl_tlog, tmp_path):
    s = replay(str(sitl_tlog), str(tmp_path / "run"))
    assert s["truth"]["source"] == "SIMSTATE"
    assert s["truth"]["horizontal_rmse_m"] <= 3.0
    assert s["truth"]["n"] > 2000


def test_ekf_replay(tmp_path):
    s = replay(str(BUNDLED_PX4LOG), str(tmp_path / "ekf"), estimator="ekf")
    assert s["vs_onboard_estimate"]["horizontal_rmse_m"] < 3.0


@pytest.mark.parametrize("content, problem", [
    ("{not json", "not valid JSON"),
    ('{"lag_s": 5, "bogus": 1}', "navigator.bogus: unknown setting"),
    ('{"navigator": {"smoother": {"lag_s": "ten"}}}', "navigator.smoother.lag_s: expected a number, got the string"),
    ('{"lag_s": "ten"}', "navigator.smoother.lag_s: expected a number"),  # a flat name, read into its group
    ('{"navigator": {"monitor": {"alpha": "x"}}}', "navigator.monitor.alpha: expected a number"),
    ('{"fixes": {"ortho": {"min_ncc": true}}}', "fixes.ortho.min_ncc: expected a number, got true"),
    ('{"fixes": {"sources": ["sift"]}}', "fixes.sources: entry 0: expected one of ortho, render, got 'sift'"),
    ('{"navigator": {"smoother": {"lag_s": -1}}}', "navigator.smoother.lag_s: expected in (0, 3600], got -1"),
    ('{"navigator": {"align": {"window_s": 90}}}', "navigator.align.window_s: expected at most max_window_s (60)"),
    ('{"spoof": ["ramp:start=5,rate=oops"]}', "spoof[0]: "),
    ('{"estimator": "kalman"}', "estimator: expected one of navfuse, ekf, gnss, got 'kalman'"),
    ("[1, 2]", "expected a table of settings at the top, got a list")])
def test_bad_config_one_line(tmp_path, capsys, content, problem):
    cfg = tmp_path / "cfg.json"
    cfg.write_text(content)
    assert main(["replay", str(BUNDLED_PX4LOG), "--out", str(tmp_path / "r"), "--config", str(cfg)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and problem in err[0] and str(cfg) in err[0]


def test_replay_of_unusable_log_exits_2(tmp_path, capsys):
    bad = tmp_path / "bad.tlog"
    bad.write_bytes(b"\x00" * 100)
    assert main(["replay", str(bad), "--out", str(tmp_path / "r")]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_replay_with_a_spoof_scenario(tmp_path):
    """Without the integrity monitor (the next issue) the estimate follows a step: the scenario is really applied."""
    from navfuse.gnss.attacks import parse_spec

    s = replay(str(BUNDLED_PX4LOG), str(tmp_path / "run"), attacks=[parse_spec("step:start=40,dur=10,east=30")])
    kinds = [json.loads(line)["kind"] for line in open(tmp_path / "run" / "events.jsonl")]
    assert kinds.count("attack_start") == 1 and kinds.count("attack_end") == 1
    (w,) = s["attacks"]
    assert w["kind"] == "step" and w["end_t"] - w["start_t"] == pytest.approx(10.0)
    assert s["vs_onboard_estimate"]["horizontal_max_m"] > 10.0  # it was pulled towards the fake fixes
    cfg = json.loads((tmp_path / "run" / "config.json").read_text())
    assert cfg["spoof"] == ["step:start=40,dur=10,east=30"]


def test_bad_spoof_spec_one_line(tmp_path, capsys):
    assert main(["replay", str(BUNDLED_PX4LOG), "--out", str(tmp_path / "r"), "--spoof", "ramp:start=1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "ramp needs dur, rate" in err[0]


def test_the_estimate_as_a_tlog_reads_back_with_pymavlink(tmp_path):
    """replay --tlog-out: estimate.tlog, parsed by pymavlink, holds navfuse's HEARTBEAT (1 Hz), ODOMETRY and
    GLOBAL_POSITION_INT (10 Hz) stamped with the solutions' times, at trajectory.csv's positions; the manifest
    names it."""
    from pymavlink import mavutil

    run = tmp_path / "run"
    assert main(["replay", str(BUNDLED_PX4LOG), "--out", str(run), "--tlog-out"]) == 0
    with open(run / "trajectory.csv", newline="") as f:
        rows = {round(float(r["t"]), 4): r for r in csv.DictReader(f)}
    log = mavutil.mavlink_connection(str(run / "estimate.tlog"), dialect="common")
    msgs = []
    while (m := log.recv_msg()) is not None:
        msgs.append(m)
    kinds = {m.get_type() for m in msgs}
    assert kinds == {"HEARTBEAT", "ODOMETRY", "GLOBAL_POSITION_INT"}
    pos = [m for m in msgs if m.get_type() == "GLOBAL_POSITION_INT"]
    span = pos[-1]._timestamp - pos[0]._timestamp
    gaps = np.diff([m._timestamp for m in pos])
    assert gaps.min() >= 0.1 - 1e-6 and 9.0 <= (len(pos) - 1) / span <= 10.0  # 10 Hz, on the IMU's instants
    beats = [m for m in msgs if m.get_type() == "HEARTBEAT"]
    assert len(beats) == pytest.approx(span, abs=2)
    for m in pos[::50]:
        r = rows[round(m._timestamp, 4)]
        assert m.lat * 1e-7 == pytest.approx(float(r["lat"]), abs=1e-7)
        assert m.lon * 1e-7 == pytest.approx(float(r["lon"]), abs=1e-7)
        assert m.relative_alt * 1e-3 == pytest.approx(float(r["u"]), abs=2e-3)
        assert m.time_boot_ms == round(m._timestamp * 1e3)
    assert "estimate.tlog" in json.loads((run / "manifest.json").read_text())["files"]
    # the same directory: refused without --force; replayed with it but without --tlog-out, no tlog of the run
    # before is left
    assert main(["replay", str(BUNDLED_PX4LOG), "--out", str(run)]) == 2
    assert main(["replay", str(BUNDLED_PX4LOG), "--out", str(run), "--force"]) == 0
    assert not (run / "estimate.tlog").exists()


def test_files_of_two_runs_are_refused_not_mixed(px4log_run, tmp_path, capsys):
    """A run directory whose trajectory.csv is another run's (what a replay stopped between two of its moves
    leaves): report and overlay refuse it, naming the file; the manifest of a whole run passes."""
    import json
    import shutil

    shutil.copytree(px4log_run[0], tmp_path / "a")
    replay(str(BUNDLED_PX4LOG), str(tmp_path / "b"), attacks=[parse_spec("step:start=20,dur=20,north=50")])
    manifest = json.loads((tmp_path / "a" / "manifest.json").read_text())["files"]
    assert set(manifest) == {p.name for p in (tmp_path / "a").iterdir()} - {"manifest.json"}
    assert main(["report", str(tmp_path / "a"), "--out", str(tmp_path / "rep")]) == 0
    capsys.readouterr()
    shutil.copy(tmp_path / "b" / "trajectory.csv", tmp_path / "a" / "trajectory.csv")
    for argv in (["report", str(tmp_path / "a"), "--out", str(tmp_path / "rep2")],
                 ["overlay", str(tmp_path / "a"), "--out", str(tmp_path / "ov")]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "trajectory.csv" in err[0] and "two runs" in err[0]
    assert not (tmp_path / "rep2").exists() and not (tmp_path / "ov").exists()


def _writing(folder) -> bool:
    """A replay's partial run directory in ``folder`` has rows in its trajectory.csv."""
    for p in folder.iterdir():
        try:
            if p.name.startswith(".run.partial") and (p / "trajectory.csv").stat().st_size > 0:
                return True
        except OSError:  # not there (yet, or any more)
            continue
    return False


def test_an_interrupted_replay_leaves_the_run_that_was_there(tmp_path):
    """SIGINT to a replay into an existing run directory, while it writes: the old run is there, whole, byte for
    byte (it is written beside and moved in only when complete), and nothing half-written is left."""
    import signal
    import subprocess
    import sys
    import time

    run = tmp_path / "run"
    replay(str(BUNDLED_PX4LOG), str(run))
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    codes = []
    for _ in range(3):  # a replay that ends before the signal reaches it was not interrupted: again
        proc = subprocess.Popen([sys.executable, "-m", "navfuse.cli", "replay", str(BUNDLED_PX4LOG), "--out", str(run),
                                 "--force", "--spoof", "step:start=20,dur=20,north=50"], stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        deadline = time.time() + 60
        while time.time() < deadline and proc.poll() is None and not _writing(tmp_path):
            time.sleep(0.01)
        proc.send_signal(signal.SIGINT)  # its files are being written
        codes.append(proc.wait(timeout=60))
        if codes[-1] != 0:
            break
        before = {p.name: p.read_bytes() for p in run.iterdir()}  # it finished: that run is the one to keep
    assert codes[-1] == 130, codes
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".run.partial")]
    assert main(["report", str(run), "--out", str(tmp_path / "rep")]) == 0
