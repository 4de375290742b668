"""Camera fixes from the orthophoto, and their use: fusion under GNSS denial, the cross-check against a spoof."""
from __future__ import annotations

import json

import numpy as np
import pytest

from navfuse.gnss.integrity import IntegrityMonitor
from navfuse.io.frames import read_frames_csv
from navfuse.register.fix import OrthoFrontEnd
from navfuse.sim.simulate import SimConfig, simulate
from navfuse.terrain.world import load_world
from navfuse.types import CameraFrame


@pytest.fixture(scope="module")
def sim500(tmp_path_factory):
    """75 s of fixed-wing flight 500 m above the farmland, nadir frames at 2 Hz."""
    base = load_world()
    plan = json.loads(base.route_path.read_text())
    for item in plan["mission"]["items"]:
        item["params"][6] = 500
    out = tmp_path_factory.mktemp("sim500")
    (out / "route.plan").write_text(json.dumps(plan))
    cfg = SimConfig(route=str(out / "route.plan"), duration_s=75.0, gimbal="nadir", seed=2)
    simulate(cfg, out / "sim", world=base, progress=False)
    truth = np.loadtxt(out / "sim" / "truth.csv", delimiter=",", skiprows=1)
    return out / "sim", truth


def test_fixes_from_the_truth_neighbourhood_are_accurate(sim500):
    d, truth = sim500
    world = load_world(d)
    frames, warnings = read_frames_csv(d)
    assert len(frames) == 149 and not warnings
    fe = OrthoFrontEnd(world)
    rng = np.random.default_rng(0)
    errs, nis, n = [], [], 0
    for fr in frames[::6]:
        p_true = truth[np.argmin(np.abs(truth[:, 0] - fr.t)), 4:7]
        res = fe.register(fr, p_true + rng.normal(0, 10.0, 3), np.eye(3) * 100.0)
        n += 1
        if res.fix is not None:
            d = res.fix.T_enu_body[:2] - p_true[:2]
            errs.append(np.linalg.norm(d))
            nis.append(d @ np.linalg.solve(res.fix.covariance[:2, :2], d))
            assert res.fix.covariance.shape == (3, 3)
    # 21 of 25 before the basin test; of the two it refuses, one was 9.1 m off (sigma 1.5 m)
    assert len(errs) >= 0.75 * n
    assert np.mean(np.array(nis) <= 11.83) >= 0.95  # inside their own 3-sigma (chi-square 2, 99.73 %)
    assert np.median(errs) <= 2.5  # measured 1.6 m over a 200 s flight (docs/BENCHMARKS.md)


def test_no_confident_wrong_fix(sim500):
    d, truth = sim500
    world = load_world(d)
    frames, _ = read_frames_csv(d)
    fe = OrthoFrontEnd(world)
    fr = frames[60]
    p_true = truth[np.argmin(np.abs(truth[:, 0] - fr.t)), 4:7]
    # A prior 400 m off, claimed to 5 m: out of the direct basin; whatever comes back must not be a fix far off.
    res = fe.register(fr, p_true + [400.0, -250.0, 0.0], np.eye(3) * 25.0)
    if res.fix is not None:
        assert np.linalg.norm(res.fix.T_enu_body[:2] - p_true[:2]) < 10.0
    flat = CameraFrame(fr.t, np.full((480, 640), 128, np.uint8), None, fr.gimbal, fr.intrinsics)
    res = fe.register(flat, p_true, np.eye(3))
    assert res.fix is None and "texture" in res.reason
    side = CameraFrame(fr.t, None, fr.path, np.array([[0, 0, 1.0], [1, 0, 0], [0, 1, 0]]) @ fr.gimbal, fr.intrinsics)
    res = fe.register(side, p_true, np.eye(3))
    assert res.fix is None and "nadir" in res.reason


def test_camera_fixes_confirm_a_spoof_and_block_readmission():
    mon = IntegrityMonitor()
    P_fix = np.eye(3) * 1.5 ** 2
    P_pred = np.eye(2) * 0.5 ** 2
    for k in range(10):  # agreeing sensors: nothing happens
        mon.observe_gnss(k, np.array([k * 20.0, 0.0, 0.0]), np.array([20.0, 0, 0]), 0.8)
        assert mon.check_fix(k + 0.1, np.array([k * 20.0 + 2.0 + 0.5, 0.5, 0.0]), P_fix) < 18.4
    assert mon.state == "trusted"
    for j, k in enumerate(range(10, 16)):  # the GNSS walks away from the camera
        mon.observe_gnss(k, np.array([k * 20.0 + 10.0 * (j + 1), 0.0, 0.0]), np.array([30.0, 0, 0]), 0.8)
        mon.check_fix(k, np.array([k * 20.0, 0.0, 0.0]), P_fix)
    assert mon.state == "rejected"
    assert [e for e in mon.events if e["kind"] == "spoof_confirmed"][0]["by"] == "camera"
    # The spoofed GNSS agrees with a prediction it dragged along, but the camera still disagrees: no credit.
    for k in range(20):
        d = mon.check(16 + k, np.zeros(2), P_pred, 0.8)
        assert not d.use
    # The camera then falls silent (its registrations lost): its disagreement is forgotten, the GNSS comes back.
    used = [mon.check(36 + k, np.zeros(2), P_pred, 0.8).use for k in range(10)]
    assert any(used) and mon.state in ("probation", "trusted")


def test_replay_with_frames_holds_the_position_without_gnss(sim500, tmp_path):
    from navfuse.apps.replay import replay

    d, truth = sim500
    frames, _ = read_frames_csv(d)
    from navfuse.gnss.attacks import parse_spec

    denial = [parse_spec("denial:start=40,dur=100")]
    with_fixes = replay(str(d / "flight.tlog"), str(tmp_path / "a"), attacks=denial, frames=frames, world=load_world(d))
    alone = replay(str(d / "flight.tlog"), str(tmp_path / "b"), attacks=denial)
    w_a, w_b = with_fixes["attacks"][0], alone["attacks"][0]
    assert with_fixes["visual_fixes"]["fixes"] >= 60
    # The denial starts 15 s after the alignment here (measured 2.9 m; dead reckoning 5.0 m over these
    # 35 s, 79 m before the aligner stopped taking a gentle turn for a still period); the 5 m is
    # for a denial from 60 s of a longer flight, measured by tools/bench_fixes.py.
    assert w_a["rmse_in_window_m"] <= 5.0
    assert w_b["rmse_in_window_m"] > 1.5 * w_a["rmse_in_window_m"]  # dead reckoning alone drifts
    rows = (tmp_path / "a" / "fixes.csv").read_text().splitlines()
    assert len(rows) == 1 + len(frames) and rows[0].startswith("t,source,accepted,reason")


def test_a_faulty_camera_does_not_convict_a_clean_gnss(sim500, tmp_path):
    """Issue 20: every registration 30 m off for 30 s (a wrong map), the GNSS clean. Before, two such fixes in a
    row overruled the prior and the camera convicted the GNSS; now the stream jumps against the IMU's
    motion, loses its voice, and its fixes are refused."""
    from navfuse.apps.replay import replay
    from navfuse.gnss.attacks import parse_spec

    d, _ = sim500
    frames, _ = read_frames_csv(d)
    r = replay(str(d / "flight.tlog"), str(tmp_path / "f"), attacks=[parse_spec("camstep:start=30,dur=30,east=30")],
               frames=frames[::2], world=load_world(d))
    vf = r["visual_fixes"]
    assert vf["faulty"] >= 8 and vf["faulty_fused"] <= 0.1 * vf["faulty"]
    assert r["integrity"]["rejected"] == 0 and "spoof_confirmed" not in r["events"]
    assert r["events"].get("camera_unvouched") == 1 and r["events"].get("camera_vouched", 0) >= 1
    assert r["attacks"][0]["max_error_in_window_m"] < 5.0
