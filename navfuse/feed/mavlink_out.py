"""MAVLink ODOMETRY out: navfuse's pose for a ground station or an autopilot's external navigation input.

ODOMETRY (#331) from its own system/component id, so a ground station shows it
beside the autopilot's estimate: ``frame_id`` MAV_FRAME_LOCAL_NED about the
navigator's origin (``x = n, y = e, z = -u``), ``child_frame_id``
MAV_FRAME_BODY_FRD (the attitude quaternion ``R_ned_frd``, the velocity in the
body), the pose covariance (x, y, z, roll, pitch, yaw) and the velocity
covariance as the upper triangles MAVLink asks for (21 values, row-major).
Sent at ``rate_hz`` of log time (default 10 Hz; ArduPilot wants >= 4 Hz).
"""
from __future__ import annotations

import numpy as np

from navfuse.geo import R_ENU_NED, R_to_quat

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
            "estimator_type": MAV_ESTIMATOR_TYPE_VIO, "quality": 100 if sol.gnss_state == "trusted" else 50}


class OdometrySender:
    """Sends ODOMETRY to a pymavlink URL (``udpout:HOST:PORT``, ...) at ``rate_hz`` of message time."""

    def __init__(self, url: str, rate_hz: float = 10.0, system_id: int = 42, component_id: int = 197):
        from pymavlink import mavutil
        from pymavlink.dialects.v20 import common as mavlink2

        self.conn = mavutil.mavlink_connection(url, source_system=system_id, source_component=component_id,
                                               autoreconnect=True)
        # ODOMETRY (#331) is a MAVLink 2 message: encode with the v2 dialect whatever mavutil was set to.
        self.conn.mav = mavlink2.MAVLink(self.conn, srcSystem=system_id, srcComponent=component_id)
        self.rate_hz = rate_hz
        self._last_t = None
        self.sent = 0
        self.errors = 0

    def offer(self, sol) -> bool:
        if self._last_t is not None and sol.t - self._last_t < 1.0 / self.rate_hz - 1e-9:
            return False
        self._last_t = sol.t
        f = odometry_fields(sol)
        try:
            self.conn.mav.odometry_send(f["time_usec"], f["frame_id"], f["child_frame_id"], f["x"], f["y"], f["z"],
                                        f["q"], f["vx"], f["vy"], f["vz"], f["rollspeed"], f["pitchspeed"],
                                        f["yawspeed"], f["pose_covariance"], f["velocity_covariance"],
                                        f["reset_counter"], f["estimator_type"], f["quality"])
        except OSError:
            self.errors += 1  # a receiver that is not there yet: the feed goes on
            return False
        self.sent += 1
        return True

    def close(self) -> None:
        self.conn.close()
