"""Flights along a route and the sensors aboard: truth at 400 Hz, IMU, GNSS, barometer, gimbal.

Kinematics
----------
The vehicle moves in the world's local ENU frame, treated as inertial with
constant gravity ``g_enu = (0, 0, -g0)`` (g0 = 9.80665 m/s^2): the model of the
navigator itself, so a perfect IMU integrates back to the truth. Truth states
(position, velocity, attitude ``R_enu_frd``) are stepped at 400 Hz; position by
the trapezoid rule on velocity.

- **Fixed wing**: constant airspeed ``Va``, constant wind; heading ``psi``,
  bank ``phi`` and flight-path angle ``gamma``. Air velocity
  ``Va (cos g cos psi, cos g sin psi, -sin g)`` in NED; coordinated turns
  ``psi_dot = g0 tan(phi) / Va``; bank and path angle follow their commands as
  first-order lags with rate limits; bank and climb angle are limited. Path
  following is the straight-line vector field of Beard & McLain (Small
  Unmanned Aircraft, 2012, ch. 10): ``chi_c = chi_q - chi_inf (2/pi) atan(k e_py)``;
  the attitude is ``Rz(psi) Ry(gamma + alpha_trim) Rx(phi)``.
- **Multirotor**: velocity towards the active waypoint limited in speed and by a
  braking profile ``sqrt(2 a_brake d)``, acceleration limited, and a jerk-limited
  first-order lag on acceleration (so the attitude, which follows the thrust
  direction ``a - g_enu``, is continuous); yaw slews towards the leg's bearing.

Heights are commanded above mean sea level, above home, or above the terrain
(``terrain`` frame: the highest reference-DEM height over the next 450 m plus the
waypoint's height).

IMU synthesis
-------------
An integrating IMU: each sample stamped ``t_k+1`` reports the interval
``[t_k, t_k+1]``:

    gyro_k  = Log(R_k^T R_k+1) / dt                      (coning-compensated delta angle / dt)
    accel_k = R_k^T ((v_k+1 - v_k) / dt - g_enu)         (sculling-compensated delta velocity / dt,
                                                          in the body frame at the start)

which is exactly what GTSAM's preintegration (and any strapdown integrator
holding the sample over its interval, rotation applied at the start) inverts:
with the errors off, integration reproduces the truth to rounding. Errors per
axis, for a named grade: turn-on bias, bias instability as a first-order
Gauss-Markov process, bias random walk, scale factor and axis misalignment
(a fixed matrix ``I + S + M``), white noise ``density / sqrt(dt)``.

GNSS and barometer
------------------
GNSS at 5 Hz: truth plus a first-order Gauss-Markov error (atmosphere,
multipath: sigma 0.8 m horizontal, 1.5 m vertical, tau 120 s) plus white noise;
velocity with white noise; the reported accuracies are the process sigmas. The
barometer gives the ISA pressure of the true height plus a random-walk drift
and white noise.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence

import numpy as np

from navfuse.geo import G0_MPS2, R_ENU_NED, euler_zyx_to_R, wrap_pi

G_ENU = np.array([0.0, 0.0, -G0_MPS2])


# --------------------------------------------------------------------------
# IMU grades
# --------------------------------------------------------------------------

@dataclass(frozen=True)
class ImuGrade:
    """Error model of one IMU class; densities per sqrt(Hz), instabilities 1-sigma."""

    name: str
    gyro_arw_radps_rthz: float
    accel_vrw_mps2_rthz: float
    gyro_bias_instability_radps: float
    accel_bias_instability_mps2: float
    bias_tau_s: float
    gyro_bias_rw_radps2_rthz: float
    accel_bias_rw_mps3_rthz: float
    gyro_turn_on_radps: float
    accel_turn_on_mps2: float
    scale_factor_ppm: float
    misalignment_rad: float

    @property
    def perfect(self) -> bool:
        return all(getattr(self, f) == 0.0 for f in self.__dataclass_fields__ if f != "name")


_DPH = math.radians(1.0) / 3600.0  # deg/h in rad/s
_MG = 1e-3 * G0_MPS2
# Typical data-sheet figures of each class (not one particular part):
# consumer MEMS: InvenSense ICM-20602 / Bosch BMI088 class, 0.004-0.01 deg/s/rtHz,
#   100-200 ug/rtHz, run-in bias ~10 deg/h, scale factor +-0.5 %, cross-axis 1-2 %
#   (after a factory or boot calibration the residuals below remain);
# industrial MEMS: Analog Devices ADIS16470 class, 0.34 deg/rth ARW, 8 deg/h
#   in-run bias, 0.037 m/s/rth VRW, 13 ug in-run accel bias;
# tactical: Honeywell HG1700 class, 0.125 deg/rth ARW, 1 deg/h bias, 1 mg accel bias.
IMU_GRADES = {
    "perfect": ImuGrade("perfect", 0, 0, 0, 0, 300.0, 0, 0, 0, 0, 0, 0),
    "consumer": ImuGrade("consumer", math.radians(0.007), 150e-6 * G0_MPS2, 10 * _DPH, 0.05 * _MG, 300.0,
                         2.0e-5, 3.0e-4, math.radians(0.05), 5 * _MG, 2000.0, math.radians(0.1)),
    "industrial": ImuGrade("industrial", math.radians(0.34) / 60.0, 0.037 / 60.0, 8 * _DPH, 0.013 * _MG, 300.0,
                           2.0e-6, 5.0e-5, math.radians(0.01), 1 * _MG, 500.0, math.radians(0.05)),
    "tactical": ImuGrade("tactical", math.radians(0.125) / 60.0, 0.03 / 60.0, 1 * _DPH, 1.0 * _MG * 0.1, 600.0,
                         3.0e-7, 1.0e-5, 1 * _DPH, 1 * _MG, 150.0, math.radians(0.01)),
}


# --------------------------------------------------------------------------
# Trajectories
# --------------------------------------------------------------------------

@dataclass
class Trajectory:
    """Truth on a uniform time grid: ``t`` (N,), ``p_enu``/``v_enu`` (N,3), ``R_enu_frd`` (N,3,3)."""

    t: np.ndarray
    p_enu: np.ndarray
    v_enu: np.ndarray
    R_enu_frd: np.ndarray
    waypoint_index: np.ndarray  # the active route leg's end waypoint per sample

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest-sample state (the grid is 400 Hz)."""
        k = int(np.clip(round((t - self.t[0]) / (self.t[1] - self.t[0])), 0, len(self.t) - 1))
        return self.p_enu[k], self.v_enu[k], self.R_enu_frd[k]

    def decimate(self, every: int) -> "Trajectory":
        s = slice(None, None, every)
        return Trajectory(self.t[s], self.p_enu[s], self.v_enu[s], self.R_enu_frd[s], self.waypoint_index[s])


@dataclass(frozen=True)
class RouteLeg:
    """A waypoint in ENU with its height and what the height is measured from."""

    e_m: float
    n_m: float
    h_m: float
    frame: str  # "amsl" (U of the world frame), "relative" (above home), "terrain" (above the ground)


@dataclass
class FixedWing:
    airspeed_mps: float = 22.0
    wind_enu_mps: tuple = (4.0, 1.5, 0.0)
    max_bank_rad: float = math.radians(30.0)
    max_roll_rate_radps: float = math.radians(30.0)
    roll_tau_s: float = 0.6
    max_gamma_rad: float = math.radians(8.0)
    gamma_tau_s: float = 1.5
    alpha_trim_rad: float = math.radians(3.0)
    chi_inf_rad: float = math.radians(60.0)
    k_path_1pm: float = 0.01
    k_course_1ps: float = 0.35
    k_height_1ps: float = 0.15


@dataclass
class Multirotor:
    max_speed_mps: float = 12.0
    max_accel_mps2: float = 3.0
    brake_mps2: float = 1.5
    max_jerk_mps3: float = 6.0
    accel_tau_s: float = 0.3
    max_climb_mps: float = 3.0
    max_yaw_rate_radps: float = math.radians(40.0)
    k_vel_1ps: float = 1.2
    k_height_1ps: float = 0.5
    k_yaw_1ps: float = 1.0
    accept_radius_m: float = 8.0


class HeightGrid:
    """Terrain heights (world U) on a coarse ENU grid, bilinear in pure Python for the guidance loop."""

    def __init__(self, height_fn: Callable, bounds_enu: Sequence[float], step_m: float = 30.0):
        e0, n0, e1, n1 = bounds_enu
        self.e0, self.n0, self.step = e0 - 2000.0, n0 - 2000.0, step_m
        ne = int((e1 - e0 + 4000.0) / step_m) + 2
        nn = int((n1 - n0 + 4000.0) / step_m) + 2
        ee, nn_ = np.meshgrid(self.e0 + step_m * np.arange(ne), self.n0 + step_m * np.arange(nn))
        self.h = np.asarray(height_fn(ee, nn_), float)
        self.rows, self.cols = self.h.shape
        self._h = self.h.tolist()

    def __call__(self, e: float, n: float) -> float:
        x = min(max((e - self.e0) / self.step, 0.0), self.cols - 1.001)
        y = min(max((n - self.n0) / self.step, 0.0), self.rows - 1.001)
        i, j = int(y), int(x)
        fy, fx = y - i, x - j
        r0, r1 = self._h[i], self._h[i + 1]
        return (r0[j] * (1 - fx) + r0[j + 1] * fx) * (1 - fy) + (r1[j] * (1 - fx) + r1[j + 1] * fx) * fy


def _target_height(leg: RouteLeg, e: float, n: float, ce: float, cn: float, terrain: HeightGrid,
                   home_u: float) -> float:
    if leg.frame == "terrain":
        return max(terrain(e + ce * d, n + cn * d) for d in (0.0, 150.0, 300.0, 450.0)) + leg.h_m
    if leg.frame == "relative":
        return home_u + leg.h_m
    return leg.h_m


def _leg_geometry(legs, i):
    a, b = legs[i - 1], legs[i]
    de, dn = b.e_m - a.e_m, b.n_m - a.n_m
    L = math.hypot(de, dn) or 1.0
    return a, b, de / L, dn / L


def _next_leg(i: int, n_legs: int, loop: bool) -> int:
    """The leg after ``i``; a looped route closes on itself (``close_loop`` repeats the first waypoint)."""
    if i + 1 < n_legs:
        return i + 1
    return 1 if loop else i


def close_loop(legs: Sequence[RouteLeg]) -> list[RouteLeg]:
    legs = list(legs)
    if len(legs) > 2 and (legs[0].e_m, legs[0].n_m) != (legs[-1].e_m, legs[-1].n_m):
        legs.append(legs[0])
    return legs


def fly_fixed_wing(legs: Sequence[RouteLeg], terrain: HeightGrid, duration_s: float, p: FixedWing = FixedWing(),
                   rate_hz: int = 400, home_u: float = 0.0, loop: bool = True) -> Trajectory:
    """Fly the legs (from the first waypoint towards the second) for ``duration_s`` seconds."""
    legs = close_loop(legs) if loop else list(legs)
    dt = 1.0 / rate_hz
    n = int(round(duration_s * rate_hz)) + 1
    we, wn, wu = p.wind_enu_mps
    Va, g = p.airspeed_mps, G0_MPS2
    i = 1
    a, b, qe, qn = _leg_geometry(legs, i)
    e, nn = a.e_m, a.n_m
    psi = math.atan2(qe, qn)  # heading, from north towards east
    phi = gamma = 0.0
    u = h_cmd = _target_height(a, e, nn, qe, qn, terrain, home_u)
    state = np.empty((n, 7))  # t, e, n, u, ve, vn, vu
    att = np.empty((n, 3))  # roll, pitch, yaw
    wp = np.empty(n, np.int32)
    guidance_every = max(rate_hz // 4, 1)
    turn_radius = Va * Va / (g * math.tan(p.max_bank_rad))

    def air_to_ground(psi_, gamma_):
        cg = math.cos(gamma_)
        return Va * cg * math.sin(psi_) + we, Va * cg * math.cos(psi_) + wn, Va * math.sin(gamma_) + wu

    ve, vn, vu = air_to_ground(psi, gamma)
    for k in range(n):
        # Leg switching: past the half-plane at the end waypoint, less the turn anticipation.
        if (e - b.e_m) * qe + (nn - b.n_m) * qn > -turn_radius:
            i = _next_leg(i, len(legs), loop)
            a, b, qe, qn = _leg_geometry(legs, i)
        if k % guidance_every == 0:
            sp = math.hypot(ve, vn) or 1.0
            h_cmd = _target_height(b, e, nn, ve / sp, vn / sp, terrain, home_u)
        chi_q = math.atan2(qe, qn)
        e_py = math.cos(chi_q) * (e - a.e_m) - math.sin(chi_q) * (nn - a.n_m)  # right of the path > 0
        chi_c = chi_q - p.chi_inf_rad * (2.0 / math.pi) * math.atan(p.k_path_1pm * e_py)
        rate_c = p.k_course_1ps * float(wrap_pi(chi_c - math.atan2(ve, vn)))
        phi_c = max(-p.max_bank_rad, min(p.max_bank_rad, math.atan(Va * rate_c / g)))
        phi_dot = max(-p.max_roll_rate_radps, min(p.max_roll_rate_radps, (phi_c - phi) / p.roll_tau_s))
        gamma_c = max(-p.max_gamma_rad, min(p.max_gamma_rad, p.k_height_1ps * (h_cmd - u) / Va))
        state[k] = (k * dt, e, nn, u, ve, vn, vu)
        att[k] = (phi, gamma + p.alpha_trim_rad, psi)
        wp[k] = i
        # Angles by Euler, position by the trapezoid on the new velocity.
        psi += g * math.tan(phi) / Va * dt
        phi += phi_dot * dt
        gamma += (gamma_c - gamma) / p.gamma_tau_s * dt
        ve1, vn1, vu1 = air_to_ground(psi, gamma)
        e += 0.5 * (ve + ve1) * dt
        nn += 0.5 * (vn + vn1) * dt
        u += 0.5 * (vu + vu1) * dt
        ve, vn, vu = ve1, vn1, vu1
    R = _R_enu_frd_from_euler(att[:, 0], att[:, 1], att[:, 2])
    return Trajectory(state[:, 0], state[:, 1:4].copy(), state[:, 4:7].copy(), R, wp)


def _R_enu_frd_from_euler(roll, pitch, yaw) -> np.ndarray:
    """Vectorised ``R_ENU_NED Rz(yaw) Ry(pitch) Rx(roll)``, (N, 3, 3)."""
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    R = np.empty((len(roll), 3, 3))
    R[:, 0, 0] = cy * cp
    R[:, 0, 1] = cy * sp * sr - sy * cr
    R[:, 0, 2] = cy * sp * cr + sy * sr
    R[:, 1, 0] = sy * cp
    R[:, 1, 1] = sy * sp * sr + cy * cr
    R[:, 1, 2] = sy * sp * cr - cy * sr
    R[:, 2, 0] = -sp
    R[:, 2, 1] = cp * sr
    R[:, 2, 2] = cp * cr
    return np.einsum("ij,njk->nik", R_ENU_NED, R)


def fly_multirotor(legs: Sequence[RouteLeg], terrain: HeightGrid, duration_s: float, p: Multirotor = Multirotor(),
                   rate_hz: int = 400, home_u: float = 0.0, loop: bool = True) -> Trajectory:
    legs = close_loop(legs) if loop else list(legs)
    dt = 1.0 / rate_hz
    n = int(round(duration_s * rate_hz)) + 1
    i = 1
    a, b, qe, qn = _leg_geometry(legs, i)
    pos = np.array([a.e_m, a.n_m, _target_height(a, a.e_m, a.n_m, qe, qn, terrain, home_u)])
    vel = np.zeros(3)
    acc = np.zeros(3)
    psi = math.atan2(qe, qn)
    out = np.empty((n, 11))
    wp = np.empty(n, np.int32)
    guidance_every = max(rate_hz // 4, 1)
    h_cmd = pos[2]
    for k in range(n):
        de, dn = b.e_m - pos[0], b.n_m - pos[1]
        d = math.hypot(de, dn)
        if d < p.accept_radius_m:
            i = _next_leg(i, len(legs), loop)
            a, b, qe, qn = _leg_geometry(legs, i)
            de, dn = b.e_m - pos[0], b.n_m - pos[1]
            d = math.hypot(de, dn)
        if k % guidance_every == 0:
            h_cmd = _target_height(b, pos[0], pos[1], qe, qn, terrain, home_u)
        speed = min(p.max_speed_mps, math.sqrt(2.0 * p.brake_mps2 * max(d - 0.5 * p.accept_radius_m, 0.0)))
        v_des = np.array([de / (d or 1.0) * speed, dn / (d or 1.0) * speed,
                          max(-p.max_climb_mps, min(p.max_climb_mps, p.k_height_1ps * (h_cmd - pos[2])))])
        a_cmd = p.k_vel_1ps * (v_des - vel)
        na = math.sqrt(a_cmd @ a_cmd)
        if na > p.max_accel_mps2:
            a_cmd *= p.max_accel_mps2 / na
        jerk = (a_cmd - acc) / p.accel_tau_s
        nj = math.sqrt(jerk @ jerk)
        if nj > p.max_jerk_mps3:
            jerk *= p.max_jerk_mps3 / nj
        psi_dot = max(-p.max_yaw_rate_radps, min(p.max_yaw_rate_radps,
                                                 p.k_yaw_1ps * float(wrap_pi(math.atan2(qe, qn) - psi))))
        out[k, 0] = k * dt
        out[k, 1:4] = pos
        out[k, 4:7] = vel
        out[k, 7:10] = acc
        out[k, 10] = psi
        wp[k] = i
        acc_new = acc + jerk * dt
        vel_new = vel + 0.5 * (acc + acc_new) * dt
        pos = pos + 0.5 * (vel + vel_new) * dt
        acc, vel = acc_new, vel_new
        psi += psi_dot * dt
    R = _R_enu_frd_from_thrust(out[:, 7:10], out[:, 10])
    return Trajectory(out[:, 0], out[:, 1:4].copy(), out[:, 4:7].copy(), R, wp)


def _R_enu_frd_from_thrust(a_enu: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Attitude whose -z (FRD) axis is the thrust ``a - g_enu`` and whose heading is ``yaw`` (from north)."""
    f = a_enu - G_ENU
    z = -f / np.linalg.norm(f, axis=1, keepdims=True)
    xc = np.stack([np.sin(yaw), np.cos(yaw), np.zeros_like(yaw)], axis=1)
    y = np.cross(z, xc)
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=2)


# --------------------------------------------------------------------------
# Sensors
# --------------------------------------------------------------------------

def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vectors of (N, 3, 3) rotation matrices (accurate near 0 and below pi)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_rotvec()


@dataclass
class ImuSeries:
    """IMU samples: ``t[k]`` stamps the end of the interval the sample holds."""

    t: np.ndarray
    accel_mps2: np.ndarray
    gyro_radps: np.ndarray
    accel_true_mps2: np.ndarray
    gyro_true_radps: np.ndarray
    gyro_bias_radps: np.ndarray
    accel_bias_mps2: np.ndarray
    grade: str


def ideal_imu(traj: Trajectory, every: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t_end, accel, gyro)`` of an ideal integrating IMU at ``rate / every`` (module docstring)."""
    tr = traj.decimate(every)
    dt = np.diff(tr.t)
    R0 = tr.R_enu_frd[:-1]
    dR = np.einsum("nji,njk->nik", R0, tr.R_enu_frd[1:])
    gyro = so3_log(dR) / dt[:, None]
    dv = np.diff(tr.v_enu, axis=0) / dt[:, None] - G_ENU
    accel = np.einsum("nji,nj->ni", R0, dv)
    return tr.t[1:], accel, gyro


def _gauss_markov(rng, n: int, dt: float, sigma: float, tau: float, dims: int = 3) -> np.ndarray:
    if sigma == 0.0:
        return np.zeros((n, dims))
    from scipy.signal import lfilter

    phi = math.exp(-dt / tau)
    w = rng.standard_normal((n, dims)) * sigma * math.sqrt(1.0 - phi * phi)
    x0 = rng.standard_normal(dims) * sigma
    y, _ = lfilter([1.0], [1.0, -phi], w, axis=0, zi=(phi * x0)[None, :])
    return y


def corrupt_imu(t: np.ndarray, accel: np.ndarray, gyro: np.ndarray, grade: ImuGrade, seed: int) -> ImuSeries:
    """Measured samples from true ones with the grade's errors (seeded)."""
    rng = np.random.default_rng(seed)
    n = len(t)
    dt = float(np.median(np.diff(t))) if n > 1 else 0.005

    def fixed_matrix(ppm: float, mis: float) -> np.ndarray:
        S = np.diag(rng.normal(0.0, ppm * 1e-6, 3))
        M = rng.normal(0.0, mis, (3, 3))
        np.fill_diagonal(M, 0.0)
        return np.eye(3) + S + M

    out = {}
    for name, x, arw, bi, rw, on in (
            ("gyro", gyro, grade.gyro_arw_radps_rthz, grade.gyro_bias_instability_radps,
             grade.gyro_bias_rw_radps2_rthz, grade.gyro_turn_on_radps),
            ("accel", accel, grade.accel_vrw_mps2_rthz, grade.accel_bias_instability_mps2,
             grade.accel_bias_rw_mps3_rthz, grade.accel_turn_on_mps2)):
        A = fixed_matrix(grade.scale_factor_ppm, grade.misalignment_rad)
        bias = (rng.normal(0.0, on, 3)[None, :] + _gauss_markov(rng, n, dt, bi, grade.bias_tau_s)
                + np.cumsum(rng.standard_normal((n, 3)) * rw * math.sqrt(dt), axis=0))
        white = rng.standard_normal((n, 3)) * (arw / math.sqrt(dt))
        out[name] = (x @ A.T + bias + white, bias)
    return ImuSeries(t, out["accel"][0], out["gyro"][0], accel, gyro, out["gyro"][1], out["accel"][1], grade.name)


@dataclass
class GnssSeries:
    t: np.ndarray
    p_enu: np.ndarray  # measured antenna position
    v_enu: np.ndarray
    h_acc_m: np.ndarray
    v_acc_m: np.ndarray
    vel_acc_mps: np.ndarray
    n_sats: np.ndarray


@dataclass
class GnssModel:
    rate_hz: float = 5.0
    sigma_h_m: float = 0.8
    sigma_v_m: float = 1.5
    tau_s: float = 120.0
    white_m: float = 0.2
    vel_sigma_mps: float = 0.05
    enabled: bool = True


def synthesize_gnss(traj: Trajectory, model: GnssModel, seed: int, noise: bool = True) -> GnssSeries:
    rate = traj.t[1] - traj.t[0]
    every = max(int(round(1.0 / (model.rate_hz * rate))), 1)
    tr = traj.decimate(every)
    rng = np.random.default_rng(seed + 1000)
    n = len(tr.t)
    dt = every * rate
    if noise:
        err = _gauss_markov(rng, n, dt, 1.0, model.tau_s) * [model.sigma_h_m, model.sigma_h_m, model.sigma_v_m]
        err += rng.standard_normal((n, 3)) * model.white_m
        verr = rng.standard_normal((n, 3)) * model.vel_sigma_mps * [1, 1, 1.5]
    else:
        err = verr = np.zeros((n, 3))
    h_acc = np.full(n, math.hypot(model.sigma_h_m, model.white_m))
    v_acc = np.full(n, math.hypot(model.sigma_v_m, model.white_m))
    sats = np.clip(np.round(14 + np.cumsum(rng.normal(0, 0.05, n))), 9, 20).astype(int) if noise else np.full(n, 14)
    return GnssSeries(tr.t, tr.p_enu + err, tr.v_enu + verr, h_acc, v_acc, np.full(n, model.vel_sigma_mps), sats)


@dataclass
class BaroModel:
    rate_hz: float = 20.0
    drift_m_per_rts: float = 0.03  # random walk: ~0.7 m after 10 minutes
    white_m: float = 0.25


def isa_pressure_hpa(alt_m) -> np.ndarray:
    """ISA pressure at a height: the inverse of ``44330.77 (1 - (p / 1013.25)^0.190263)``."""
    return 1013.25 * (1.0 - np.asarray(alt_m) / 44330.77) ** (1.0 / 0.190263)


def synthesize_baro(traj: Trajectory, alt_m: np.ndarray, model: BaroModel, seed: int,
                    noise: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """``(t, pressure_hpa)`` from the true altitudes ``alt_m`` (one per trajectory sample)."""
    rate = traj.t[1] - traj.t[0]
    every = max(int(round(1.0 / (model.rate_hz * rate))), 1)
    t, alt = traj.t[::every], np.asarray(alt_m)[::every]
    if noise:
        rng = np.random.default_rng(seed + 2000)
        dt = every * rate
        alt = alt + np.cumsum(rng.standard_normal(len(t))) * model.drift_m_per_rts * math.sqrt(dt) \
            + rng.standard_normal(len(t)) * model.white_m
    return t, isa_pressure_hpa(alt)


# --------------------------------------------------------------------------
# Gimbal programme
# --------------------------------------------------------------------------

def gimbal_R_ned(mode: str, R_enu_frd: np.ndarray, p_enu: np.ndarray, target_enu: Optional[np.ndarray] = None,
                 oblique_pitch_rad: float = math.radians(-35.0)) -> np.ndarray:
    """Earth-frame attitude ``R_ned_gimbal`` of a stabilised gimbal (x = boresight, FRD axes).

    ``nadir``: boresight down, image top towards the vehicle's heading;
    ``oblique``: the vehicle's heading at ``oblique_pitch_rad``;
    ``track``: boresight on ``target_enu``, no roll.
    """
    R_ned_frd = R_ENU_NED @ R_enu_frd
    yaw = math.atan2(R_ned_frd[1, 0], R_ned_frd[0, 0])
    if mode == "nadir":
        return euler_zyx_to_R(0.0, -math.pi / 2.0, yaw)
    if mode == "oblique":
        return euler_zyx_to_R(0.0, oblique_pitch_rad, yaw)
    if mode == "track" and target_enu is not None:
        d = np.asarray(target_enu) - p_enu
        yaw_t = math.atan2(d[0], d[1])
        pitch_t = math.atan2(d[2], math.hypot(d[0], d[1]))
        return euler_zyx_to_R(0.0, pitch_t, yaw_t)
    raise ValueError(f"unknown gimbal mode {mode!r} (nadir, oblique, track with a target)")


@dataclass
class GimbalProgramme:
    """Cycle of (mode, seconds); ``track`` points at the nearest target (or falls back to oblique)."""

    cycle: list = field(default_factory=lambda: [("nadir", 60.0), ("oblique", 30.0), ("track", 30.0)])

    @classmethod
    def parse(cls, spec: str) -> "GimbalProgramme":
        """``nadir`` | ``oblique`` | ``track`` | ``auto`` | ``nadir:60,oblique:30,...``."""
        if spec == "auto":
            return cls()
        cycle = []
        for part in spec.split(","):
            mode, _, secs = part.partition(":")
            if mode not in ("nadir", "oblique", "track"):
                raise ValueError(f"gimbal programme {spec!r}: unknown mode {mode!r} (nadir, oblique, track)")
            try:
                cycle.append((mode, float(secs) if secs else 1e9))
            except ValueError:
                raise ValueError(f"gimbal programme {spec!r}: {secs!r} is not a duration in seconds") from None
        return cls(cycle)

    def mode_at(self, t: float) -> str:
        period = sum(d for _, d in self.cycle)
        x = t % period
        for mode, d in self.cycle:
            if x < d:
                return mode
            x -= d
        return self.cycle[-1][0]

