"""`navfuse simulate`: a flight over a World, its sensors and camera, written as a log directory.

``simulate(cfg, out_dir)`` flies the route (flight.py), synthesises the IMU,
GNSS, barometer and gimbal, renders the frames (camera.py over the world's
truth terrain) and writes everything (writer.py). Seeded: the same
configuration and seed give the same files, byte for byte except the tlog's
nothing-dependent parts (there are none: arrival stamps are simulated too).
"""
from __future__ import annotations

import json
import math
import sys
from dataclasses import asdict, dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Optional

import numpy as np

from navfuse.geo import R_enu_cam_of_gimbal
from navfuse.io.route import Route, Target, read_route, read_targets
from navfuse.sim import flight as F
from navfuse.sim import writer
from navfuse.sim.camera import CameraModel, SensorLook, SensorLookState
from navfuse.sim.writer import enu_to_lla_arrays
from navfuse.terrain.world import World, load_world

FRAME_CODES = {"amsl": 0, "relative": 3, "terrain": 10}
TRUTH_RATE_HZ = 400
IMU_RATE_HZ = 200


class SimError(ValueError):
    pass


@dataclass
class SimConfig:
    world: Optional[str] = None  # directory with world.json; None: the bundled world
    route: Optional[str] = None  # None: the world's route
    targets: Optional[str] = None
    vehicle: str = "fixedwing"
    imu_grade: str = "consumer"
    duration_s: float = 600.0
    seed: int = 1
    gimbal: str = "auto"
    frames: bool = True
    camera: CameraModel = field(default_factory=CameraModel)
    look: SensorLook = field(default_factory=SensorLook)
    gnss: F.GnssModel = field(default_factory=F.GnssModel)
    baro: F.BaroModel = field(default_factory=F.BaroModel)
    sensor_noise: bool = True  # GNSS and barometer noise (the IMU's errors come with its grade)

    def to_dict(self) -> dict:
        return asdict(self)


def route_legs(route: Route, world: World) -> tuple[list[F.RouteLeg], float]:
    """Waypoints in the world's ENU frame, and home's U (for heights relative to home)."""
    if len(route.waypoints) < 2:
        raise SimError(f"{route.source}: a route needs at least two waypoints with positions, found "
                       f"{len(route.waypoints)}")
    frame = world.frame
    if route.home is not None:
        home_u = float(frame.lla_to_enu(route.home.lat_deg, route.home.lon_deg, route.home.alt_m)[2])
    else:
        w0 = route.waypoints[0]
        p0 = frame.lla_to_enu(w0.lat_deg, w0.lon_deg, 0.0)
        home_u = float(world.height_reference(p0[0], p0[1]))
    legs = []
    for w in route.waypoints:
        p = frame.lla_to_enu(w.lat_deg, w.lon_deg, w.alt_m if w.frame == "amsl" else 0.0)
        h = float(p[2]) if w.frame == "amsl" else w.alt_m
        legs.append(F.RouteLeg(float(p[0]), float(p[1]), h, w.frame))
    return legs, home_u


class Simulation:
    """Everything one run synthesises, before it is written."""

    def __init__(self, cfg: SimConfig, world: Optional[World] = None):
        self.cfg = cfg
        self.world = world or load_world(cfg.world)
        route_path = cfg.route or self.world.route_path
        if route_path is None:
            raise SimError(f"{self.world.manifest_path}: the world has no default route; give --route")
        self.route = read_route(route_path)
        tpath = cfg.targets or self.world.targets_path
        self.targets: list[Target] = read_targets(tpath) if tpath else []
        if cfg.vehicle not in ("fixedwing", "multirotor"):
            raise SimError(f"--vehicle must be fixedwing or multirotor, not {cfg.vehicle!r}")
        if cfg.imu_grade not in F.IMU_GRADES:
            raise SimError(f"--imu-grade must be one of {', '.join(F.IMU_GRADES)}, not {cfg.imu_grade!r}")
        if not cfg.duration_s > 1.0:
            raise SimError(f"--duration must be more than 1 s, not {cfg.duration_s}")
        self.vehicle = cfg.vehicle
        self.camera = cfg.camera
        self.programme = F.GimbalProgramme.parse(cfg.gimbal)
        self.legs, self.home_u = route_legs(self.route, self.world)
        self.frames: list[dict] = []

    # --- truth and sensors ------------------------------------------------------------------------
    @cached_property
    def terrain_grid(self) -> F.HeightGrid:
        return F.HeightGrid(self.world.height_reference, self.world.map_bounds_enu())

    @cached_property
    def traj(self) -> F.Trajectory:
        fly = F.fly_fixed_wing if self.vehicle == "fixedwing" else F.fly_multirotor
        return fly(self.legs, self.terrain_grid, self.cfg.duration_s, rate_hz=TRUTH_RATE_HZ, home_u=self.home_u)

    @cached_property
    def truth_lla(self):
        return enu_to_lla_arrays(self.world.frame, self.traj.p_enu)

    def synthesize(self) -> None:
        """Compute the flight and every sensor now (they are otherwise computed on first use)."""
        for name in ("traj", "imu", "gnss", "baro", "truth_lla"):
            getattr(self, name)

    @property
    def home_alt_m(self) -> float:
        return self.world.frame.alt0_m + self.home_u

    @cached_property
    def imu(self) -> F.ImuSeries:
        t, acc, gyr = F.ideal_imu(self.traj, TRUTH_RATE_HZ // IMU_RATE_HZ)
        return F.corrupt_imu(t, acc, gyr, F.IMU_GRADES[self.cfg.imu_grade], self.cfg.seed)

    @cached_property
    def gnss(self) -> F.GnssSeries:
        return F.synthesize_gnss(self.traj, self.cfg.gnss, self.cfg.seed, noise=self.cfg.sensor_noise)

    @cached_property
    def baro(self):
        return F.synthesize_baro(self.traj, self.truth_lla[2], self.cfg.baro, self.cfg.seed,
                                 noise=self.cfg.sensor_noise)

    def body_rate_at(self, k: int) -> np.ndarray:
        i = min(max(k // (TRUTH_RATE_HZ // IMU_RATE_HZ), 0), len(self.imu.t) - 1)
        return self.imu.gyro_true_radps[i]

    @cached_property
    def targets_enu(self) -> np.ndarray:
        f = self.world.frame
        pts = []
        for tg in self.targets:
            p = f.lla_to_enu(tg.lat_deg, tg.lon_deg, 0.0)
            u = tg.alt_m if tg.alt_m is not None else float(self.world.height_truth(p[0], p[1]))
            pts.append(f.lla_to_enu(tg.lat_deg, tg.lon_deg, u))
        return np.array(pts).reshape(-1, 3)

    def gimbal_at(self, k: int) -> tuple[np.ndarray, str]:
        """``(R_ned_gimbal, mode)`` at trajectory sample ``k``; ``track`` takes the nearest target in 3 km."""
        tr = self.traj
        mode = self.programme.mode_at(float(tr.t[k]))
        target = None
        if mode == "track":
            if len(self.targets_enu):
                d = np.linalg.norm(self.targets_enu[:, :2] - tr.p_enu[k, :2], axis=1)
                j = int(np.argmin(d))
                target = self.targets_enu[j] if d[j] < 3000.0 else None
            if target is None:
                mode = "oblique"
        return F.gimbal_R_ned(mode, tr.R_enu_frd[k], tr.p_enu[k], target), mode

    def gimbal_series(self):
        every = TRUTH_RATE_HZ // 10
        for k in range(0, len(self.traj.t), every):
            yield float(self.traj.t[k]), self.gimbal_at(k)[0]

    @property
    def route_items(self) -> list[tuple[int, int, float, float, float]]:
        """(command, MAV_FRAME, lat, lon, alt) with home first, for MISSION_ITEM_INT."""
        lat, lon, _ = self.world.frame.enu_to_lla(np.array([self.legs[0].e_m, self.legs[0].n_m, 0.0]))
        home = self.route.home
        items = [(16, 0, home.lat_deg, home.lon_deg, home.alt_m) if home else
                 (16, 0, float(lat), float(lon), self.home_alt_m)]
        items += [(w.command, FRAME_CODES.get(w.frame, 3), w.lat_deg, w.lon_deg, w.alt_m) for w in self.route.waypoints]
        return items

    # --- frames -----------------------------------------------------------------------------------
    def frame_times(self) -> np.ndarray:
        if not self.cfg.frames or self.camera.fps <= 0:
            return np.zeros(0)
        return np.arange(0.5, self.traj.t[-1], 1.0 / self.camera.fps)

    def render_frame(self, k: int):
        """``(Rendering, R_ned_gimbal, mode)`` at trajectory sample ``k``: the map as seen, before the look."""
        R_ned_gimbal, mode = self.gimbal_at(k)
        cam = self.camera
        r = self.world.renderer.render(R_enu_cam_of_gimbal(R_ned_gimbal), self.traj.p_enu[k], cam.K,
                                       cam.width, cam.height)
        return r, R_ned_gimbal, mode


    def image_motion_px(self, k: int, r) -> tuple[float, float]:
        """Image motion during the exposure from the camera's translation over the median depth (px)."""
        R_enu_cam = R_enu_cam_of_gimbal(self.gimbal_at(k)[0])
        v_cam = R_enu_cam.T @ self.traj.v_enu[k]
        depth = float(np.nanmedian(r.depth_m)) if np.isfinite(r.depth_m).any() else math.inf
        scale = self.camera.K[0, 0] * self.cfg.look.exposure_time_s / depth
        return -v_cam[0] * scale, -v_cam[1] * scale


def _progress(iterable, total: int, desc: str, enabled: Optional[bool]):
    if enabled is None:
        enabled = sys.stderr.isatty()
    if not enabled:
        return iterable
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=desc, unit="frame", leave=False)


def simulate(cfg: SimConfig, out_dir, world: Optional[World] = None, progress: Optional[bool] = None) -> dict:
    """Run and write one simulation; returns the summary written to ``simulation.json``."""
    import time

    import cv2


    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sim = Simulation(cfg, world)
    timings = {}
    t0 = time.perf_counter()
    sim.synthesize()
    timings["flight_and_sensors_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    if cfg.frames:
        sim.world.renderer.cast(np.eye(3), np.zeros(3), cfg.camera.K, 2, 2)  # the BVH is built on the first cast
    timings["scene_build_s"] = time.perf_counter() - t0
    frames_dir = out / "frames"
    times = sim.frame_times()
    render_s = []
    if len(times):
        frames_dir.mkdir(exist_ok=True)
        look = SensorLookState(cfg.look, cfg.seed)
        params = [cv2.IMWRITE_JPEG_QUALITY, int(cfg.camera.jpeg_quality)]
        for t in _progress(times, len(times), "rendering frames", progress):
            k = int(round(t * TRUTH_RATE_HZ))
            t1 = time.perf_counter()
            r, R_ned_gimbal, mode = sim.render_frame(k)
            render_s.append(time.perf_counter() - t1)
            img = look.apply(r, t, sim.image_motion_px(k, r) if cfg.look.motion_blur else (0.0, 0.0))
            name = f"t{t + writer.BOOT_OFFSET_S:011.3f}.jpg"
            cv2.imwrite(str(frames_dir / name), img[:, :, ::-1], params)
            sim.frames.append({"t": float(sim.traj.t[k]), "k": k, "file": f"frames/{name}",
                               "R_ned_gimbal": R_ned_gimbal, "mode": mode})
    t0 = time.perf_counter()
    counts = writer.write_tlog(out / "flight.tlog", sim)
    writer.write_truth_csv(out / "truth.csv", sim)
    writer.write_frames_csv(out / "frames.csv", sim)
    writer.write_world_reference(out / "world.json", sim.world)
    timings["write_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - t_start
    tr = sim.traj
    agl = tr.p_enu[::TRUTH_RATE_HZ, 2] - sim.world.height_truth(tr.p_enu[::TRUTH_RATE_HZ, 0],
                                                                tr.p_enu[::TRUTH_RATE_HZ, 1])
    summary = {
        "config": cfg.to_dict(), "world": sim.world.describe(), "route": str(sim.route.source),
        "messages": counts, "frames": len(sim.frames),
        "distance_m": float(np.sum(np.linalg.norm(np.diff(tr.p_enu[::40], axis=0), axis=1))),
        "height_above_truth_terrain_m": {"min": float(agl.min()), "max": float(agl.max())},
        "render_ms": {"median": float(np.median(render_s) * 1e3) if render_s else None,
                      "p95": float(np.percentile(render_s, 95) * 1e3) if render_s else None},
        "timings": timings,
    }
    (out / "simulation.json").write_text(json.dumps(summary, indent=2, default=str))
    return summary
