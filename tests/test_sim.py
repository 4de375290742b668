"""The simulator: flights, IMU synthesis, the written log, rendered frames, the CLI."""
from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
from conftest import SHARED_DATA, need_shared
from hypothesis import given, settings
from hypothesis import strategies as st

from navfuse.ar.camera import R_ned_sensor_st0601
from navfuse.fusion.imu import strapdown
from navfuse.geo import R_ENU_NED, R_SENSOR_CV, LocalFrame, R_enu_cam_of_gimbal, R_to_euler_zyx, euler_zyx_to_R
from navfuse.io.logs import read_log
from navfuse.io.logs.base import _pressure_altitude_m
from navfuse.register.ortho import ncc as _ncc
from navfuse.sim import flight as F
from navfuse.sim.camera import CameraModel, SensorLook
from navfuse.sim.checks import frame_map_agreement
from navfuse.sim.simulate import SimConfig, Simulation, simulate
from navfuse.sim.writer import BOOT_OFFSET_S
from navfuse.terrain.dem import Dem, GeoGrid
from navfuse.terrain.world import load_world
from navfuse.types import BaroSample, GnssFix, ImuSample, MissionItem, Truth


@pytest.fixture(scope="module")
def world():
    return load_world()


@pytest.fixture(scope="module")
def sim_short(world, tmp_path_factory):
    """20 s of flight written to disk, no frames (sensor and log checks)."""
    out = tmp_path_factory.mktemp("sim")
    cfg = SimConfig(duration_s=20.0, frames=False, seed=4)
    simulate(cfg, out, world=world, progress=False)
    sim = Simulation(cfg, world)  # the same seed and configuration: the same synthesised values
    return out, sim


def _legs(world):
    sim = Simulation(SimConfig(frames=False), world)
    return sim.legs, sim.terrain_grid, sim.home_u


@pytest.mark.parametrize("vehicle", ["fixedwing", "multirotor"])
def test_ideal_imu_integrates_back_to_truth_over_ten_minutes(world, vehicle):
    legs, grid, home_u = _legs(world)
    fly = F.fly_fixed_wing if vehicle == "fixedwing" else F.fly_multirotor
    tr = fly(legs, grid, 600.0, home_u=home_u)
    t, acc, gyr = F.ideal_imu(tr, 2)
    tr2 = tr.decimate(2)
    assert np.linalg.norm(tr2.p_enu[-1] - tr2.p_enu[0]) > 1000.0  # it went somewhere
    R, p, v = strapdown(tr2.R_enu_frd[0], tr2.p_enu[0], tr2.v_enu[0], np.diff(tr2.t), acc, gyr)
    assert np.linalg.norm(p - tr2.p_enu[-1]) < 1.0  # the bound; measured: 1e-5 m
    assert np.linalg.norm(v - tr2.v_enu[-1]) < 0.01
    dR = R.T @ tr2.R_enu_frd[-1]
    assert math.acos(np.clip((np.trace(dR) - 1) / 2, -1, 1)) < 1e-5


def test_gtsam_preintegration_of_the_ideal_imu_stays_on_truth(world):
    """GTSAM's own integrator (first order in rotation) in 0.1 s windows, as the navigator's keyframes."""
    import gtsam

    legs, grid, home_u = _legs(world)
    tr = F.fly_fixed_wing(legs, grid, 600.0, home_u=home_u)
    t, acc, gyr = F.ideal_imu(tr, 2)
    tr2 = tr.decimate(2)
    params = gtsam.PreintegrationParams.MakeSharedU(F.G0_MPS2)
    for setter in (params.setAccelerometerCovariance, params.setGyroscopeCovariance,
                   params.setIntegrationCovariance):
        setter(np.eye(3) * 1e-8)
    bias = gtsam.imuBias.ConstantBias()
    state = gtsam.NavState(gtsam.Rot3(tr2.R_enu_frd[0]), tr2.p_enu[0], tr2.v_enu[0])
    pim = gtsam.PreintegratedImuMeasurements(params, bias)
    dts = np.diff(tr2.t)
    for k in range(len(t)):
        pim.integrateMeasurement(acc[k], gyr[k], dts[k])
        if (k + 1) % 20 == 0:
            state = pim.predict(state, bias)
            pim.resetIntegration()
    assert np.linalg.norm(state.position() - tr2.p_enu[len(t)]) < 1.0


def test_flights_respect_their_limits(world):
    legs, grid, home_u = _legs(world)
    fw = F.fly_fixed_wing(legs, grid, 300.0, home_u=home_u)
    p = F.FixedWing()
    air = fw.v_enu - np.array(p.wind_enu_mps)
    assert np.allclose(np.linalg.norm(air, axis=1), p.airspeed_mps, atol=1e-6)
    rpy = np.array([R_to_euler_zyx(R_ENU_NED @ R) for R in fw.R_enu_frd[::40]])
    assert np.abs(rpy[:, 0]).max() <= p.max_bank_rad + 1e-6
    agl = fw.p_enu[::400, 2] - np.array([grid(e, n) for e, n in fw.p_enu[::400, :2]])
    assert agl.min() > 250.0  # the route asks for 350 m above the terrain
    mr = F.fly_multirotor(legs, grid, 300.0, home_u=home_u)
    m = F.Multirotor()
    assert np.linalg.norm(mr.v_enu[:, :2], axis=1).max() <= m.max_speed_mps + 0.05
    acc = np.diff(mr.v_enu, axis=0) * 400.0
    assert np.linalg.norm(acc, axis=1).max() <= m.max_accel_mps2 + 0.05


def test_imu_errors_follow_the_grade():
    n, dt = 200 * 600, 0.005
    t = np.arange(1, n + 1) * dt
    zero = np.zeros((n, 3))
    g = F.IMU_GRADES["consumer"]
    s = F.corrupt_imu(t, zero, zero, g, seed=3)
    white = np.diff(s.gyro_radps - s.gyro_bias_radps, axis=0) / math.sqrt(2)
    assert np.std(white) == pytest.approx(g.gyro_arw_radps_rthz / math.sqrt(dt), rel=0.02)
    assert np.std(s.accel_mps2 - s.accel_bias_mps2) == pytest.approx(g.accel_vrw_mps2_rthz / math.sqrt(dt), rel=0.02)
    p = F.corrupt_imu(t, zero + 1.0, zero, F.IMU_GRADES["perfect"], seed=3)
    assert np.array_equal(p.accel_mps2, zero + 1.0)
    again = F.corrupt_imu(t, zero, zero, g, seed=3)
    assert np.array_equal(again.gyro_radps, s.gyro_radps)  # seeded


def test_written_log_reads_back_as_synthesised(sim_short):
    out, sim = sim_short
    records, stats = read_log(str(out / "flight.tlog"))
    imu = [r for r in records if isinstance(r, ImuSample)]
    assert len(imu) == len(sim.imu.t)
    t = np.array([r.t for r in imu])
    assert np.allclose(t, sim.imu.t + BOOT_OFFSET_S, atol=1e-6)
    acc = np.array([r.accel_mps2 for r in imu])
    gyr = np.array([r.gyro_radps for r in imu])
    # float32 on the wire: relative precision 6e-8
    assert np.allclose(acc, sim.imu.accel_mps2, rtol=1e-6, atol=1e-6)
    assert np.allclose(gyr, sim.imu.gyro_radps, rtol=1e-6, atol=1e-7)
    gnss = [r for r in records if isinstance(r, GnssFix)]
    assert len(gnss) == len(sim.gnss.t)
    lat, lon, alt = sim.world.frame.enu_to_lla(sim.gnss.p_enu)
    assert np.abs(np.array([g.lat_deg for g in gnss]) - lat).max() <= 0.51e-7
    assert np.abs(np.array([g.lon_deg for g in gnss]) - lon).max() <= 0.51e-7
    assert np.abs(np.array([g.alt_m for g in gnss]) - alt).max() <= 0.51e-3
    assert np.allclose([g.h_acc_m for g in gnss], sim.gnss.h_acc_m, atol=1e-3)
    baro = [r for r in records if isinstance(r, BaroSample)]
    tb, pb = sim.baro
    assert len(baro) == len(tb)
    assert np.abs(np.array([b.alt_m for b in baro]) - [_pressure_altitude_m(p) for p in pb]).max() < 0.01
    truth = [r for r in records if isinstance(r, Truth)]
    la, lo, al = sim.truth_lla
    k = np.round((np.array([r.t for r in truth]) - BOOT_OFFSET_S) * 400).astype(int)
    assert np.abs(np.array([r.lat_deg for r in truth]) - la[k]).max() <= 0.51e-7
    assert np.abs(np.array([r.alt_m for r in truth]) - al[k]).max() < 1e-3
    mission = [r for r in records if isinstance(r, MissionItem)]
    assert len(mission) == len(sim.route.waypoints) + 1


def test_inspect_reports_the_intended_rates(sim_short):
    from navfuse.io.inspect import summarize

    out, _ = sim_short
    s = summarize(str(out / "flight.tlog"))["sensors"]
    assert s["imu"]["rate_hz"] == pytest.approx(200.0, rel=1e-3)
    assert s["gnss"]["rate_hz"] == pytest.approx(5.0, rel=1e-2)
    assert s["baro"]["rate_hz"] == pytest.approx(20.0, rel=1e-2)


def test_truth_csv_matches_the_trajectory(sim_short):
    out, sim = sim_short
    with open(out / "truth.csv") as f:
        header = f.readline().strip().split(",")
    assert header == ["t", "lat", "lon", "alt", "e", "n", "u", "ve", "vn", "vu", "qw", "qx", "qy", "qz"]
    rows = np.loadtxt(out / "truth.csv", delimiter=",", skiprows=1)
    assert len(rows) == len(sim.traj.t)
    assert np.abs(rows[:, 4:7] - sim.traj.p_enu).max() < 1e-4
    # The stored geodetic position is the ENU position, converted exactly.
    back = sim.world.frame.lla_to_enu(rows[:, 1], rows[:, 2], rows[:, 3])
    assert np.abs(back - rows[:, 4:7]).max() < 2e-3


def test_simulation_is_deterministic(world, tmp_path):
    cfg = SimConfig(duration_s=6.0, seed=9, camera=CameraModel(160, 120, 60.0, 1.0))
    a, b = tmp_path / "a", tmp_path / "b"
    simulate(cfg, a, world=world, progress=False)
    simulate(cfg, b, world=world, progress=False)
    for name in ("flight.tlog", "truth.csv", "frames.csv"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    fa = sorted((a / "frames").iterdir())
    assert fa and all(f.read_bytes() == (b / "frames" / f.name).read_bytes() for f in fa)


@pytest.mark.parametrize("pitch_deg", [-90.0, -35.0])
def test_frame_rendered_at_the_truth_pose_matches_the_map(world, pitch_deg):
    """Map points projected by the camera model land where the frame shows them (<= 0.5 px), NCC >= 0.9."""
    e0, n0 = -600.0, -2500.0
    p_cam = np.array([e0, n0, float(world.height_truth(e0, n0)) + 350.0])
    cam = CameraModel()
    # The ST 0601 chain of the AR stage: platform level facing north-east, the sensor pitched down.
    R_enu_cam = R_ENU_NED @ R_ned_sensor_st0601(40.0, 0.0, 0.0, 0.0, pitch_deg, 0.0) @ R_SENSOR_CV
    a = frame_map_agreement(world, R_enu_cam, p_cam, cam.K, cam.width, cam.height)
    assert a["valid_fraction"] > 0.95 and a["points"] > 30
    assert a["error_px_p95"] <= 0.5
    assert a["ncc"] >= 0.9


def test_sensor_look_changes_the_photometry_not_the_geometry(world):
    from navfuse.sim.camera import SensorLookState

    cam = CameraModel()
    R = R_enu_cam_of_gimbal(F.gimbal_R_ned("nadir", np.eye(3), np.zeros(3)))
    p = np.array([200.0, -3000.0, float(world.height_truth(200.0, -3000.0)) + 400.0])
    r = world.renderer.render(R, p, cam.K, cam.width, cam.height)
    img = SensorLookState(SensorLook(), seed=1).apply(r, 10.0)
    a = r.rgb.mean(axis=2)
    b = img.astype(float).mean(axis=2)
    assert np.abs(a - b).mean() > 3.0  # a different look ...
    assert _ncc(a, b) > 0.6  # ... of the same scene
    assert _ncc(a, np.roll(b, 8, axis=1)) < _ncc(a, b)


def test_gimbal_modes_point_where_asked():
    R_enu_frd = R_ENU_NED @ euler_zyx_to_R(0.1, 0.05, 0.7)
    nadir = F.gimbal_R_ned("nadir", R_enu_frd, np.zeros(3))
    assert np.allclose(nadir[:, 0], [0, 0, 1], atol=1e-9)  # boresight straight down (NED)
    target = np.array([300.0, 400.0, -350.0])
    track = F.gimbal_R_ned("track", R_enu_frd, np.zeros(3), target)
    d_ned = R_ENU_NED @ (target / np.linalg.norm(target))
    assert np.allclose(track[:, 0], d_ned, atol=1e-9)
    assert F.GimbalProgramme.parse("auto").mode_at(65.0) == "oblique"
    with pytest.raises(ValueError, match="unknown mode"):
        F.GimbalProgramme.parse("sideways")


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 5), st.integers(0, 6), st.booleans(), st.floats(0, 1), st.floats(0, 1))
def test_mesh_hit_position_is_the_barycentric_interpolation(r, c, second, b1, b2):
    if b1 + b2 > 1:
        b1, b2 = 1 - b1, 1 - b2
    grid = GeoGrid(20.0, -34.0, 1e-3, 1e-3, 8, 7)
    dem = Dem(grid, np.zeros((7, 8)), np.ones((7, 8), bool))
    _, tris, _ = dem.mesh(LocalFrame(-34.0, 20.0, 0.0))
    ncell = 6 * 7
    k = (ncell if second else 0) + r * 7 + c
    corners = np.array([divmod(int(i), 8) for i in tris[k]], float)  # (row, col) of the three vertices
    expect = (1 - b1 - b2) * corners[0] + b1 * corners[1] + b2 * corners[2]
    col, row = dem.mesh_hit_colrow(np.array([k]), np.array([[b1, b2]]))
    assert row[0] == pytest.approx(expect[0], abs=1e-9) and col[0] == pytest.approx(expect[1], abs=1e-9)


@settings(max_examples=50, deadline=None)
@given(st.floats(-400.0, 5000.0))
def test_isa_pressure_inverts_the_readers_altitude(alt):
    assert _pressure_altitude_m(float(F.isa_pressure_hpa(alt))) == pytest.approx(alt, abs=1e-6)


def test_simulate_cli_defaults_and_bad_input(tmp_path, capsys):
    from navfuse.cli import main

    assert main(["simulate", "--duration", "4", "--fps", "1", "--size", "160x120", "--out", str(tmp_path / "s")]) == 0
    for name in ("flight.tlog", "truth.csv", "frames.csv", "world.json", "simulation.json"):
        assert (tmp_path / "s" / name).is_file()
    with open(tmp_path / "s" / "frames.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 and (tmp_path / "s" / rows[0]["file"]).is_file()
    ref = json.loads((tmp_path / "s" / "world.json").read_text())
    assert ref["dem"].endswith("srtm90_crop.tif")
    assert load_world(tmp_path / "s").name == "swellendam"  # the run directory is a usable --world
    bad = tmp_path / "bad.plan"
    bad.write_text("{not json")
    assert main(["simulate", "--route", str(bad), "--out", str(tmp_path / "x")]) == 2
    assert "bad.plan" in capsys.readouterr().err
    assert main(["simulate", "--world", str(tmp_path / "nowhere"), "--out", str(tmp_path / "y")]) == 2
    assert main(["simulate", "--imu-grade", "magic", "--out", str(tmp_path / "z")]) == 2


def test_turku_tiles_world_renders(tmp_path):
    turku = need_shared(SHARED_DATA / "world" / "turku")
    from navfuse.terrain.world import world_from_manifest

    w = world_from_manifest({"name": "turku", "orthophotos": [{"tiles": "map.csv"}], "flat_height_m": 20.0,
                             "truth_terrain": {"step_m": 2.0, "detail_rms_m": 0.3}}, turku)
    assert w.ortho.grid.metres_per_pixel()[0] < 0.2
    assert w.ortho.valid.mean() > 0.95  # six tiles, one complete 3x2 block
    assert len(w.warnings) == 9 and "sat_map_06.png" in w.warnings[0]  # listed, not shipped
    cam = CameraModel()
    R = R_ENU_NED @ F.gimbal_R_ned("nadir", np.eye(3), np.zeros(3)) @ R_SENSOR_CV
    r = w.renderer.render(R, np.array([0.0, 0.0, 120.0]), cam.K, cam.width, cam.height)
    assert r.valid.mean() > 0.99 and r.rgb.std() > 10


def test_dted_voids_are_filled_and_masked():
    from navfuse.terrain.dem import read_dem

    dem = read_dem(need_shared(SHARED_DATA / "dem" / "n00_e006_3arc_v2.dt1"))
    assert dem.h_m.shape == (1201, 1201)
    assert 0.001 < (~dem.valid).mean() < 0.01  # the -32767 voids (the sea itself is 0 m in this tile)
    assert np.isfinite(dem.h_m).all() and dem.h_m.max() == pytest.approx(1979, abs=5)
    assert dem.h_m.min() > -50.0  # no -32767 left (SRTM has a few metres below 0 at the coast)
