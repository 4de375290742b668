"""MAVLink out: navfuse's pose for a ground station, an autopilot's external navigation input, or a tlog.

Messages from navfuse's own system/component id (42/197, MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY), so a ground
station lists it beside the autopilot:

* HEARTBEAT at 1 Hz (MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID): QGroundControl lists navfuse.
* ODOMETRY (#331): ``frame_id`` MAV_FRAME_LOCAL_NED about the navigator's origin (``x = n, y = e, z = -u``),
  ``child_frame_id`` MAV_FRAME_BODY_FRD (the attitude quaternion ``R_ned_frd``, the velocity in the body),
  the pose and velocity covariances as the upper triangles MAVLink asks for (21 values, row-major);
  ``reset_counter`` counts the estimator's resets (:data:`RESET_EVENTS`), ``quality`` is
  :func:`quality_percent` of the horizontal sigma. ArduPilot takes it with VISO_TYPE, PX4 with EKF2_EV_CTRL.
* GLOBAL_POSITION_INT (#33) with ODOMETRY: a ground station draws navfuse as a vehicle of its own.
* GPS_INPUT (#232), on request: the pose as a GNSS receiver would give it, for ArduPilot's GPS_TYPE 14
  (MAVLink) or MAVProxy's GPSInput: latitude, longitude, MSL altitude (the log's GNSS datum), NED velocity,
  1-sigma horizontal, vertical and speed accuracies from the covariance, the fix type from the horizontal
  sigma (:func:`fix_type_of`), GPS week and milliseconds from the clock (:func:`gps_week_ms`), the yaw
  (centidegrees, 36000 for north as the message asks), satellites 255 ("unknown": navfuse sees none).

Sent at ``rate_hz`` of log time (default 10 Hz; ArduPilot wants >= 4 Hz for ODOMETRY and 5 Hz for GPS_INPUT).
:class:`TlogWriter` writes the same messages into a tlog stamped with the solutions' own times, for
MAVExplorer, mavkml or QGroundControl's replay.
"""
from __future__ import annotations

import math
import struct
import time
from collections import Counter
from typing import Optional

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from navfuse.geo import R_ENU_NED, R_to_quat
from navfuse.pipeline.run import Sink

MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_FRD = 12
MAV_ESTIMATOR_TYPE_VIO = 3
ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def upper_triangle(C: np.ndarray) -> list[float]:
    """The 21 upper-triangle entries of a 6x6 matrix, row-major (MAVLink's covariance layout)."""
    return [float(C[i, j]) for i in range(6) for j in range(i, 6)]


def odometry_fields(sol) -> dict:
    """ODOMETRY's fields from a NavSolution (navigator ENU, 9x9 covariance [attitude body, p ENU, v ENU])."""
    R_ned_frd = R_ENU_NED.T @ sol.R_enu_body
    p_ned = ENU_TO_NED @ np.asarray(sol.p_enu, float)
    v_body = R_ned_frd.T @ (ENU_TO_NED @ np.asarray(sol.v_enu, float))
    P = np.asarray(sol.covariance, float)
    C_pose = np.zeros((6, 6))
    C_pose[:3, :3] = ENU_TO_NED @ P[3:6, 3:6] @ ENU_TO_NED.T
    C_pose[3:, 3:] = P[0:3, 0:3]  # small rotation errors in the body frame: roll, pitch, yaw about FRD axes
    C_pose[:3, 3:] = ENU_TO_NED @ P[3:6, 0:3]
    C_pose[3:, :3] = C_pose[:3, 3:].T
    R_b = R_ned_frd.T @ ENU_TO_NED
    C_vel = np.zeros((6, 6))
    C_vel[:3, :3] = R_b @ P[6:9, 6:9] @ R_b.T
    C_vel[3:, 3:] = np.eye(3) * np.nan  # angular rates are not estimated
    return {"time_usec": int(round(sol.t * 1e6)), "frame_id": MAV_FRAME_LOCAL_NED,
            "child_frame_id": MAV_FRAME_BODY_FRD, "x": float(p_ned[0]), "y": float(p_ned[1]), "z": float(p_ned[2]),
            "q": [float(x) for x in R_to_quat(R_ned_frd)], "vx": float(v_body[0]), "vy": float(v_body[1]),
            "vz": float(v_body[2]), "rollspeed": float("nan"), "pitchspeed": float("nan"),
            "yawspeed": float("nan"), "pose_covariance": upper_triangle(C_pose),
            "velocity_covariance": upper_triangle(C_vel), "reset_counter": 0,
            "estimator_type": MAV_ESTIMATOR_TYPE_VIO, "quality": 0}


RESET_EVENTS = ("initialised", "reinitialise", "smoother_reset", "imu_gap", "gnss_reset")
SYSTEM_ID, COMPONENT_ID = 42, 197
GPS_EPOCH_UNIX_S = 315_964_800  # 1980-01-06T00:00:00Z
GPS_LEAP_S = 18  # GPS time ahead of UTC since 2017-01-01


def sigma_h_m(sol) -> float:
    """The horizontal 1-sigma (m) of a NavSolution: the RMS of its east and north sigmas."""
    P = np.asarray(sol.covariance, float)
    return math.sqrt(max(P[3, 3] + P[4, 4], 0.0) / 2.0)


def yaw_deg_of(sol) -> float:
    """The heading in [0, 360) degrees, clockwise from north (MAVLink's yaw of ``R_ned_frd``)."""
    R_ned_frd = R_ENU_NED.T @ np.asarray(sol.R_enu_body, float)
    return math.degrees(math.atan2(R_ned_frd[1, 0], R_ned_frd[0, 0])) % 360.0


def quality_percent(sigma_h_m: float) -> int:
    """ODOMETRY's quality: ``100 / sigma_h`` (m), in [1, 100]: 1 m or better is 100, 10 m is 10, 100 m is 1
    (0 is "unknown" and -1 "failed" in the message; a finite estimate is neither)."""
    if not math.isfinite(sigma_h_m):
        return -1
    return int(min(100, max(1, round(100.0 / max(sigma_h_m, 1e-3)))))


def fix_type_of(sigma_h_m: float, fix_3d_m: float = 10.0, fix_2d_m: float = 50.0) -> int:
    """GPS_FIX_TYPE for GPS_INPUT: 3D within ``fix_3d_m`` (1 sigma horizontal), 2D within ``fix_2d_m``, else
    1 (no fix): an autopilot must not fly on a pose navfuse itself does not know."""
    if not math.isfinite(sigma_h_m) or sigma_h_m > fix_2d_m:
        return 1
    return 3 if sigma_h_m <= fix_3d_m else 2


def gps_week_ms(unix_s: float) -> tuple[int, int]:
    """GPS week and milliseconds of the week of a UTC time (leap seconds: :data:`GPS_LEAP_S`)."""
    gps_s = unix_s - GPS_EPOCH_UNIX_S + GPS_LEAP_S
    week = int(gps_s // 604_800)
    return week, int(round((gps_s - week * 604_800) * 1e3))


def global_position_fields(sol) -> dict:
    """GLOBAL_POSITION_INT's fields (a ground station draws navfuse as a vehicle of its own): ``time_boot_ms``
    the solution's time, the altitude and its height above the navigator's origin in mm, NED velocity in
    cm/s, heading in centidegrees."""
    lat, lon, alt = sol.lla
    v_ned = ENU_TO_NED @ np.asarray(sol.v_enu, float)
    return {"time_boot_ms": int(round(sol.t * 1e3)) % 2**32, "lat": int(round(lat * 1e7)),
            "lon": int(round(lon * 1e7)), "alt": int(round(alt * 1e3)), "relative_alt": int(round(sol.p_enu[2] * 1e3)),
            "vx": int(round(v_ned[0] * 100)), "vy": int(round(v_ned[1] * 100)), "vz": int(round(v_ned[2] * 100)),
            "hdg": int(round(yaw_deg_of(sol) * 100)) % 36000}


def gps_input_fields(sol, unix_s: float) -> dict:
    """GPS_INPUT's fields from a NavSolution at UTC ``unix_s``."""
    lat, lon, alt = sol.lla
    P = np.asarray(sol.covariance, float)
    sigma_h = sigma_h_m(sol)
    sigma_v = math.sqrt(max(P[5, 5], 0.0))
    sigma_vel = math.sqrt(max(np.trace(P[6:9, 6:9]), 0.0) / 3.0)
    v_ned = ENU_TO_NED @ np.asarray(sol.v_enu, float)
    week, week_ms = gps_week_ms(unix_s)
    yaw_deg = yaw_deg_of(sol)
    return {"time_usec": int(round(unix_s * 1e6)), "gps_id": 0, "time_week_ms": week_ms, "time_week": week,
            "ignore_flags": mavlink2.GPS_INPUT_IGNORE_FLAG_HDOP | mavlink2.GPS_INPUT_IGNORE_FLAG_VDOP,
            "fix_type": fix_type_of(sigma_h), "lat": int(round(lat * 1e7)), "lon": int(round(lon * 1e7)),
            "alt": float(alt), "hdop": 0.0, "vdop": 0.0, "vn": float(v_ned[0]), "ve": float(v_ned[1]),
            "vd": float(v_ned[2]), "speed_accuracy": sigma_vel, "horiz_accuracy": sigma_h,
            "vert_accuracy": sigma_v, "satellites_visible": 255, "yaw": int(round(yaw_deg * 100)) or 36000}


class MavlinkOut:
    """navfuse's messages (module docstring) to a pymavlink URL (``udpout:HOST:PORT``, ...), or, given
    ``tlog``, written into that file with the solutions' times. ``gps_input``: GPS_INPUT besides ODOMETRY.
    ``clock``: the UTC time of a solution (GPS_INPUT's time; default: now, for a live autopilot)."""

    def __init__(self, url: Optional[str] = None, rate_hz: float = 10.0, gps_input: bool = False,
                 tlog: Optional[str] = None, clock=None):
        self.conn = None
        self._file = None
        if tlog is not None:
            self._file = open(tlog, "wb")
        else:
            self.conn = mavutil.mavlink_connection(url, source_system=SYSTEM_ID, source_component=COMPONENT_ID,
                                                   autoreconnect=True)
        # ODOMETRY (#331) is a MAVLink 2 message: encode with the v2 dialect whatever mavutil was set to.
        self.mav = mavlink2.MAVLink(self.conn, srcSystem=SYSTEM_ID, srcComponent=COMPONENT_ID)
        self.rate_hz, self.gps_input = rate_hz, gps_input
        self.clock = clock or (lambda t: time.time())
        self._last_t = self._last_heartbeat_t = None
        self.reset_counter = 0
        self.sent = Counter()
        self.errors = 0

    def on_events(self, events: list) -> None:
        """Count the estimator's resets for ODOMETRY's ``reset_counter`` (wrapping at 255)."""
        self.reset_counter = (self.reset_counter + sum(e.kind in RESET_EVENTS for e in events)) % 256

    def offer(self, sol) -> bool:
        """Send what is due at ``sol.t``; True if ODOMETRY went."""
        if self._last_heartbeat_t is None or sol.t - self._last_heartbeat_t >= 1.0 - 1e-9:
            self._last_heartbeat_t = sol.t
            self._send(sol.t, self.mav.heartbeat_encode(mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
                                                        mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
                                                        mavlink2.MAV_STATE_ACTIVE))
        if self._last_t is not None and sol.t - self._last_t < 1.0 / self.rate_hz - 1e-9:
            return False
        self._last_t = sol.t
        f = odometry_fields(sol)
        f["reset_counter"] = self.reset_counter
        f["quality"] = quality_percent(sigma_h_m(sol))
        sent = self._send(sol.t, self.mav.odometry_encode(**f))
        self._send(sol.t, self.mav.global_position_int_encode(**global_position_fields(sol)))
        if self.gps_input:
            self._send(sol.t, self.mav.gps_input_encode(**gps_input_fields(sol, self.clock(sol.t))))
        return sent

    def _send(self, t: float, msg) -> bool:
        buf = msg.pack(self.mav)
        try:
            if self._file is not None:
                self._file.write(struct.pack(">Q", int(round(t * 1e6))) + buf)
            else:
                self.conn.write(buf)
        except OSError:
            self.errors += 1  # a receiver that is not there yet: the feed goes on
            return False
        self.sent[msg.get_type()] += 1
        return True

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
        if self.conn is not None:
            self.conn.close()


class TlogSink(Sink):
    """A pipeline sink writing the estimate as a tlog (HEARTBEAT, ODOMETRY, GLOBAL_POSITION_INT at 10 Hz of
    log time), stamped with the solutions' times."""

    def __init__(self, path, estimator: str):
        self.out, self.estimator = MavlinkOut(tlog=str(path)), estimator

    def on_solution(self, sol) -> None:
        self.out.offer(sol)

    def on_events(self, events: list) -> None:
        self.out.on_events([e for e in events if e.origin == self.estimator])

    def close(self, pipeline=None) -> None:
        self.out.close()
