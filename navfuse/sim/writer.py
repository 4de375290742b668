"""Write a simulated flight as the field would record it: a MAVLink 2 .tlog, frames, truth.

The .tlog (pymavlink packing, ``io.tlog_writer``) holds, from the autopilot
(system 1, component 1) unless said:

============================  =======  ==============================================
message                       rate     content
============================  =======  ==============================================
HEARTBEAT                     1 Hz     vehicle type, armed, auto mode
SYSTEM_TIME                   1 Hz     Unix time and boot time
HIGHRES_IMU                   200 Hz   measured specific force (m/s^2), rate (rad/s)
GPS_RAW_INT                   5 Hz     fix, lat/lon (1e-7 deg), alt (mm), speed/course, h_acc/v_acc
SCALED_PRESSURE               20 Hz    static pressure (hPa), temperature
ATTITUDE                      50 Hz    true attitude (a perfect onboard estimator)
GLOBAL_POSITION_INT           10 Hz    true position and velocity (a perfect onboard estimator)
SIM_STATE                     50 Hz    truth (attitude, lat/lon, altitude, NED velocity)
GIMBAL_DEVICE_ATTITUDE_STATUS 10 Hz    gimbal (component 154) attitude in NED, earth-frame yaw
CAMERA_FEEDBACK               per frame  vehicle position and attitude at the exposure
MISSION_ITEM_INT              once     the route (home is sequence 0), heights as the route gives them
============================  =======  ==============================================

Times: boot time is the simulation time plus ``BOOT_OFFSET_S``; the tlog's
arrival stamps and SYSTEM_TIME put boot time 0 at ``UNIX_EPOCH0_S``.

Beside the tlog: ``truth.csv`` (400 Hz, DESIGN.md's columns, heights MSL as
the rest of navfuse), ``frames/`` (JPEG named by boot time ``t0000123.500.jpg``),
``frames.csv`` (time, file, gimbal attitude, intrinsics) and ``world.json`` (a
manifest of the world the navigator should use: the reference DEM and the
orthophotos, with absolute paths; pass the run directory as ``--world``).
"""
from __future__ import annotations

import csv
import heapq
import json
import math
from pathlib import Path

import numpy as np

from navfuse.geo import R_ENU_NED, R_to_euler_zyx, R_to_quat
from navfuse.io.tlog_writer import TlogWriter

BOOT_OFFSET_S = 5.0
UNIX_EPOCH0_S = 1767225600.0  # 2026-01-01T00:00:00Z
GIMBAL_COMPID = 154
CAMERA_COMPID = 100
RATES_HZ = {"ATTITUDE": 50.0, "GLOBAL_POSITION_INT": 10.0, "SIM_STATE": 50.0, "GIMBAL": 10.0}


def _every(traj_dt: float, rate_hz: float) -> int:
    return max(int(round(1.0 / (rate_hz * traj_dt))), 1)


def enu_to_lla_arrays(frame, p_enu: np.ndarray):
    """``(lat_deg, lon_deg, alt_m)`` arrays of ENU points in ``frame``."""
    lat, lon, alt = frame.enu_to_lla(p_enu)
    return np.asarray(lat), np.asarray(lon), np.asarray(alt)


def _frd_rpy(R_enu_frd: np.ndarray) -> tuple[float, float, float]:
    return R_to_euler_zyx(R_ENU_NED @ R_enu_frd)


class _TlogStreams:
    """The simulated flight's MAVLink messages, one time-ordered generator of ``(t, msg, sender)`` per kind."""

    def __init__(self, sim, w):
        L = w.mavlink
        tr = sim.traj
        lat, lon, alt = sim.truth_lla
        vtype = L.MAV_TYPE_FIXED_WING if sim.vehicle == "fixedwing" else L.MAV_TYPE_QUADROTOR
        self.L, self.mav, self.gimbal, self.sim, self.tr, self.frame = \
            L, w.mav, w.sender(1, GIMBAL_COMPID), sim, tr, sim.world.frame
        self.dt, self.lat, self.lon, self.alt, self.vtype = float(tr.t[1] - tr.t[0]), lat, lon, alt, vtype

    @staticmethod
    def boot_us(t):
        return int(round((t + BOOT_OFFSET_S) * 1e6))

    @staticmethod
    def boot_ms(t):
        return int(round((t + BOOT_OFFSET_S) * 1e3))

    def heartbeats(self):
        L, mav, tr, vtype = self.L, self.mav, self.tr, self.vtype
        for t in np.arange(0.0, tr.t[-1] + 1e-9, 1.0):
            yield t, mav.heartbeat_encode(vtype, L.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                          L.MAV_MODE_FLAG_SAFETY_ARMED | L.MAV_MODE_FLAG_AUTO_ENABLED, 10,
                                          L.MAV_STATE_ACTIVE), mav
            yield t, mav.system_time_encode(int(round((UNIX_EPOCH0_S + t + BOOT_OFFSET_S) * 1e6)), self.boot_ms(t)), mav

    def mission(self):
        mav, sim = self.mav, self.sim
        items = sim.route_items
        for seq, (cmd, frm, la, lo, al) in enumerate(items):
            yield 0.05, mav.mission_item_int_encode(255, 0, seq, frm, cmd, 0, 1, 0, 0, 0, 0,
                                                   int(round(la * 1e7)), int(round(lo * 1e7)), float(al)), mav

    def imu(self):
        mav, sim = self.mav, self.sim
        s = sim.imu
        for k in range(len(s.t)):
            a, g = s.accel_mps2[k], s.gyro_radps[k]
            yield s.t[k], mav.highres_imu_encode(self.boot_us(s.t[k]), a[0], a[1], a[2], g[0], g[1], g[2],
                                                 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 25.0, 0x3F, 0), mav

    def gnss(self):
        L, mav, sim, frame = self.L, self.mav, self.sim, self.frame
        g = sim.gnss
        glat, glon, galt = enu_to_lla_arrays(frame, g.p_enu)
        for k in range(len(g.t)):
            vn, ve = g.v_enu[k, 1], g.v_enu[k, 0]
            course = math.degrees(math.atan2(ve, vn)) % 360.0
            yield g.t[k], mav.gps_raw_int_encode(
                self.boot_us(g.t[k]), L.GPS_FIX_TYPE_3D_FIX, int(round(glat[k] * 1e7)), int(round(glon[k] * 1e7)),
                int(round(galt[k] * 1e3)), 80, 120, int(round(math.hypot(vn, ve) * 100)),
                int(round(course * 100)) % 36000, int(g.n_sats[k]), int(round(galt[k] * 1e3)),
                int(round(g.h_acc_m[k] * 1e3)), int(round(g.v_acc_m[k] * 1e3)),
                int(round(g.vel_acc_mps[k] * 1e3)), 0, 0), mav

    def baro(self):
        mav, sim = self.mav, self.sim
        for t, p in zip(*sim.baro):
            yield t, mav.scaled_pressure_encode(self.boot_ms(t), float(p), 0.0, 2000, 0), mav

    def states(self):
        mav, sim, tr, dt, lat, lon, alt = self.mav, self.sim, self.tr, self.dt, self.lat, self.lon, self.alt
        e_att, e_gpi, e_sim = (_every(dt, RATES_HZ[k]) for k in ("ATTITUDE", "GLOBAL_POSITION_INT", "SIM_STATE"))
        step = math.gcd(e_att, math.gcd(e_gpi, e_sim))
        v_ned = tr.v_enu[:, [1, 0, 2]] * [1, 1, -1]
        for k in range(0, len(tr.t), step):
            t = tr.t[k]
            if k % e_att == 0 or k % e_sim == 0:
                roll, pitch, yaw = _frd_rpy(tr.R_enu_frd[k])
            if k % e_att == 0:
                w_b = sim.body_rate_at(k)
                yield t, mav.attitude_encode(self.boot_ms(t), roll, pitch, yaw, w_b[0], w_b[1], w_b[2]), mav
            if k % e_gpi == 0:
                yield t, mav.global_position_int_encode(
                    self.boot_ms(t), int(round(lat[k] * 1e7)), int(round(lon[k] * 1e7)), int(round(alt[k] * 1e3)),
                    int(round((alt[k] - sim.home_alt_m) * 1e3)), int(round(v_ned[k, 0] * 100)),
                    int(round(v_ned[k, 1] * 100)), int(round(v_ned[k, 2] * 100)),
                    int(round(math.degrees(yaw) % 360.0 * 100)) % 36000), mav
            if k % e_sim == 0:
                q = R_to_quat(R_ENU_NED @ tr.R_enu_frd[k])
                yield t, mav.sim_state_encode(
                    q[0], q[1], q[2], q[3], roll, pitch, yaw, 0.0, 0.0, -9.81, 0.0, 0.0, 0.0,
                    math.radians(lat[k]), math.radians(lon[k]), float(alt[k]), 0.0, 0.0,
                    v_ned[k, 0], v_ned[k, 1], v_ned[k, 2],
                    int(round(lat[k] * 1e7)), int(round(lon[k] * 1e7))), mav

    def gimbal_msgs(self):
        L, gimbal, sim = self.L, self.gimbal, self.sim
        flags = L.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME | L.GIMBAL_DEVICE_FLAGS_YAW_LOCK
        for t, R_ned_gimbal in sim.gimbal_series():
            q = R_to_quat(R_ned_gimbal)
            yield t, gimbal.gimbal_device_attitude_status_encode(
                0, 0, self.boot_ms(t), flags, [float(x) for x in q], math.nan, math.nan, math.nan, 0), gimbal

    def camera_feedback(self):
        mav, sim, tr, lat, lon, alt = self.mav, self.sim, self.tr, self.lat, self.lon, self.alt
        for i, fr in enumerate(sim.frames):
            k = fr["k"]
            roll, pitch, yaw = _frd_rpy(tr.R_enu_frd[k])
            yield fr["t"], mav.camera_feedback_encode(
                self.boot_us(fr["t"]), 0, 0, i, int(round(lat[k] * 1e7)), int(round(lon[k] * 1e7)), float(alt[k]),
                float(alt[k] - sim.home_alt_m), math.degrees(roll), math.degrees(pitch), math.degrees(yaw),
                float(sim.camera.K[0, 0]), 0, i + 1), mav

    def all(self) -> list:
        return [self.mission(), self.heartbeats(), self.imu(), self.gnss(), self.baro(), self.states(),
                self.gimbal_msgs(), self.camera_feedback()]


def write_tlog(path, sim) -> dict:
    """The .tlog of a ``Simulation`` result; returns message counts per type."""
    w = TlogWriter(path, sysid=1, compid=1)
    counts: dict[str, int] = {}

    def keyed(i, stream):  # (time, stream, position) orders ties deterministically
        for n, (t, msg, snd) in enumerate(stream):
            yield t, i, n, msg, snd

    merged = heapq.merge(*[keyed(i, s) for i, s in enumerate(_TlogStreams(sim, w).all())])
    with w:
        for t, _, _, msg, snd in merged:
            w.write(msg, UNIX_EPOCH0_S + t + BOOT_OFFSET_S, sender=snd)
            name = msg.get_type()
            counts[name] = counts.get(name, 0) + 1
    return counts


def write_truth_csv(path, sim) -> None:
    """``t,lat,lon,alt,e,n,u,ve,vn,vu,qw,qx,qy,qz`` at the trajectory rate; t is boot time, q is R_enu_frd."""
    tr = sim.traj
    lat, lon, alt = sim.truth_lla
    q = np.array([R_to_quat(R) for R in tr.R_enu_frd])
    cols = np.column_stack([tr.t + BOOT_OFFSET_S, lat, lon, alt, tr.p_enu, tr.v_enu, q])
    fmt = ["%.4f", "%.9f", "%.9f", "%.4f"] + ["%.4f"] * 6 + ["%.8f"] * 4
    np.savetxt(path, cols, fmt=fmt, delimiter=",", header="t,lat,lon,alt,e,n,u,ve,vn,vu,qw,qx,qy,qz", comments="")


FRAMES_HEADER = ["t", "file", "qw", "qx", "qy", "qz", "gimbal_roll_deg", "gimbal_pitch_deg", "gimbal_yaw_deg",
                 "gimbal_frame", "mode", "fx", "fy", "cx", "cy", "width", "height"]


def write_frames_csv(path, sim) -> None:
    """One row per frame: boot time, file (relative), ``R_ned_gimbal`` as a quaternion and ZYX angles, intrinsics."""
    K = sim.camera.K
    with open(path, "w", newline="") as f:
        wr = csv.writer(f)
        wr.writerow(FRAMES_HEADER)
        for fr in sim.frames:
            q = R_to_quat(fr["R_ned_gimbal"])
            r, p, y = (math.degrees(a) for a in R_to_euler_zyx(fr["R_ned_gimbal"]))
            wr.writerow([f"{fr['t'] + BOOT_OFFSET_S:.4f}", fr["file"], *(f"{x:.8f}" for x in q),
                         f"{r:.4f}", f"{p:.4f}", f"{y:.4f}", "earth_ned", fr["mode"],
                         f"{K[0, 0]:.4f}", f"{K[1, 1]:.4f}", f"{K[0, 2]:.4f}", f"{K[1, 2]:.4f}",
                         sim.camera.width, sim.camera.height])


def write_world_reference(path, world) -> None:
    """A world manifest for the navigator (the world's own, with absolute paths)."""
    man = dict(world.manifest_resolved)
    man["origin"] = {"lat": world.frame.lat0_deg, "lon": world.frame.lon0_deg, "alt": world.frame.alt0_m}
    man["note"] = ("the navigator uses the reference DEM and the orthophotos; the frames were rendered "
                   "from the truth terrain (truth_terrain)")
    Path(path).write_text(json.dumps(man, indent=2))
