"""The receiver's own velocity: in ENU, its sigma, and the gate that decides whether it is fused.

The gate is a chi-square test of ``d = v_gnss - v_pred`` with
``S = P_v + diag(s^2, s^2, (1.5 s)^2)`` (2 dof when the receiver gives no
vertical velocity, as GPS_RAW_INT; else 3) at false-alarm probability
``VELOCITY_ALPHA``. Its answer is a weight: 1 (fused), None (left out), or
``sqrt(NIS / gate)`` (fused with its sigma scaled to bring the NIS to the gate,
a Huber weight).

Why a gate: a spoofer's velocity jumps where the inertial one cannot (the
onset of a carry-off: 2 m/s in one fix); fused as a tight factor against the
camera's positions, that conflict is cheapest to explain by turning the
attitude, tens of degrees in a second. The velocity is left out, not the
position. A jump is one fix, though: when the velocity disagrees
``VELOCITY_RUN`` times in a row, within ``VELOCITY_SOFT_BAND`` times the gate,
while the positions are admitted and the monitor has nothing else against the
GNSS (``quiet``), it is the prediction that is off (a yaw error in a turn), so
it is fused Huber-weighted; so is a lone one within ``VELOCITY_LONE_BAND``
times the gate, as a lone borderline position is (the monitor's ``soft_band``).
A spoofer's velocity step is far outside those bands.

The gate also learns how far the prediction's covariance can be trusted: ``S``
is scaled by ``lambda``, an exponential mean (weight ``VELOCITY_NIS_MEMORY``)
of ``NIS / dof`` over the velocities it admitted, bounded to ``[1,
VELOCITY_SCALE_MAX]``. Where the prediction is as good as its covariance says,
``lambda`` stays 1 and the gate is the chi-square one; in a manoeuvre the
inertial prediction drifts beyond its covariance over several fixes (NIS 11,
14, 32, ... on the real px4log's turn), ``lambda`` follows, and the receiver
keeps correcting it instead of being left out; a single jump after a quiet
stretch still meets ``lambda`` near 1. Only the test is scaled: an admitted
velocity is fused at its own sigma (the prediction is what is off).

Measured S: as with its positions (:mod:`navfuse.gnss.integrity`), most of a
receiver's velocity error is shared by consecutive fixes, and the estimate,
which follows it, carries that part: on every shared log the trusted
velocities' split (:mod:`navfuse.gnss.split`) is 0 % white, and with the
default 0.5 m/s sigma in ``S`` the clean NIS per dof is 0.01 on the SITL tlog,
so a carry-off's 1 m/s onset step reads 4 against the gate's 18.4 and is
fused. Once the log's trusted velocities have measured the white fraction
``f`` and the tail scale ``k``, the horizontal block is tested with
``k (P_v + f s^2 I)`` (the vertical keeps its whole sigma: the receiver's
vertical velocity is the worse one, where it gives any): the same step then
reads 870, and a prediction whose covariance is too tight in a turn (the
px4log's: p99 NIS 150 per dof against ``P_v``) raises ``k`` instead.
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np

from navfuse.gnss.integrity import InnovationStats
from navfuse.stats import chi2_threshold, nis
from navfuse.types import GnssFix

VELOCITY_ALPHA = 1e-4  # the gate: chi-square(dof) at this false-alarm probability
VELOCITY_RUN = 3  # this many disagreeing velocities in a row: the prediction is off, not the receiver
VELOCITY_SOFT_BAND = 4.0  # ... if they are within this many times the gate
VELOCITY_LONE_BAND = 2.0  # a lone one within this many times the gate, as a position (the monitor's soft_band)
VELOCITY_NIS_MEMORY = 0.3  # weight of the newest admitted velocity in the running NIS / dof
VELOCITY_SCALE_MAX = 4.0  # the gate's covariance scale lambda at most


def velocity_enu(g: GnssFix) -> Optional[np.ndarray]:
    """The receiver's velocity in ENU (vertical NaN when it gives none); None when it gives no horizontal one."""
    if g.vel_ned_mps is None:
        return None
    v_ned = np.asarray(g.vel_ned_mps, dtype=float)
    if not np.all(np.isfinite(v_ned[:2])):
        return None
    return np.array([v_ned[1], v_ned[0], -v_ned[2]])


def velocity_sigma(g: GnssFix, default_mps: float, floor_mps: float, scale: float = 1.0) -> float:
    """Horizontal 1-sigma of the receiver's velocity: its own figure, else the default, floored, times ``scale``."""
    s = g.vel_acc_mps if g.vel_acc_mps and math.isfinite(g.vel_acc_mps) else default_mps
    return max(s, floor_mps) * scale


def velocity_S(P_v: np.ndarray, sigma_mps: float, measured: Optional[InnovationStats] = None) -> np.ndarray:
    """The 3x3 covariance a receiver velocity is tested with: ``P_v + diag(s^2, s^2, (1.5 s)^2)``; with the log's
    measured ``(k, f, _)`` the horizontal block ``k (P_v,h + f s^2 I)`` instead (module doc, "Measured S"). Either
    is at least ``P_v``, so positive definite with it."""
    s = sigma_mps
    S = np.asarray(P_v, dtype=float) + np.diag([s * s, s * s, (1.5 * s) ** 2])
    if measured is not None:
        S[:2, :2] = measured.k * (np.asarray(P_v, dtype=float)[:2, :2] + measured.f * s * s * np.eye(2))
    return S


def velocity_nis(v_gnss: np.ndarray, v_pred: np.ndarray, P_v: np.ndarray, sigma_mps: float,
                 measured: Optional[InnovationStats] = None) -> tuple[float, int]:
    """``(NIS, dof)`` of ``v_gnss - v_pred`` against :func:`velocity_S` (2 dof where the receiver gives no
    vertical velocity, as GPS_RAW_INT; NaN where it cannot be formed)."""
    n = 3 if np.isfinite(v_gnss[2]) else 2
    return nis((v_gnss - v_pred)[:n], velocity_S(P_v, sigma_mps, measured)[:n, :n]), n


class VelocityGate:
    """The gate of the module docstring, with its memory of disagreements in a row."""

    def __init__(self):
        self.bad_run = 0  # receiver velocities in a row that disagreed with the prediction
        self.nis_per_dof = 1.0  # running mean over the admitted velocities
        self.scale = 1.0  # lambda: the gate's covariance scale

    def reset(self) -> None:
        """A fix left out altogether: "in a row" counts admitted fixes."""
        self.bad_run = 0

    def _learn(self, x: float, n: int) -> None:
        self.nis_per_dof += VELOCITY_NIS_MEMORY * (x / n - self.nis_per_dof)
        self.scale = min(max(self.nis_per_dof, 1.0), VELOCITY_SCALE_MAX)

    def weigh(self, v_gnss: np.ndarray, v_pred: np.ndarray, P_v: np.ndarray, sigma_mps: float,
              quiet: bool, measured: Optional[InnovationStats] = None) -> tuple[Optional[float], float, int]:
        """``(weight, NIS, dof)`` of a receiver velocity against the prediction; ``quiet``: nothing else counts
        against the GNSS; ``measured``: the log's trusted velocities' ``(k, f, _)`` for the measured S. A NIS that
        cannot be formed gives weight 1 and NIS NaN."""
        x, n = velocity_nis(v_gnss, v_pred, P_v, sigma_mps, measured)
        if not math.isfinite(x):
            return 1.0, math.nan, n
        gate = chi2_threshold(n, VELOCITY_ALPHA) * self.scale
        ok = x <= gate
        self.bad_run = 0 if ok else self.bad_run + 1
        run = quiet and (x <= VELOCITY_LONE_BAND * gate or self.bad_run >= VELOCITY_RUN and x <= VELOCITY_SOFT_BAND * gate)
        weight = 1.0 if ok else math.sqrt(x / gate) if run else None
        if weight is not None:
            self._learn(x, n)
        return weight, x, n
