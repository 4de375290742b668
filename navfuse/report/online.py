"""Online figures of a run as it goes: the newest output against the log's references.

Errors are *online*: each truth (or onboard-estimate) record is compared with
the newest output at that moment, extrapolated by its velocity over the at most
one IMU interval between them. No alignment of any kind: a navigation system
must be right in the world. The attitude is compared with the autopilot's own
(a check of the alignment, not truth) and with the truth's where it has one.

:class:`OnlineMetrics` is a pipeline sink (:class:`navfuse.pipeline.run.Sink`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from navfuse.geo import euler_from_R_enu_frd, wrap_pi
from navfuse.pipeline.run import Sink
from navfuse.types import AttitudeRef, NavSolution, Truth


@dataclass
class ErrorTrack:
    """Online errors of the newest output against reference records (truth or the onboard estimate)."""

    source: Optional[str] = None
    t: list = field(default_factory=list)
    err_h: list = field(default_factory=list)
    err_v: list = field(default_factory=list)

    def add(self, ref, sol: NavSolution, frame) -> None:
        dt = ref.t - sol.t
        if dt < -0.05 or dt > 0.5:
            return
        p = sol.p_enu + sol.v_enu * dt
        # A reference without heights (SIMSTATE) is put at the estimate's: a point's east and north move with
        # its height by h / R of its distance from the origin (a height of 0 m put SITL's truth up to 1.8 cm off).
        alt = ref.alt_m if math.isfinite(ref.alt_m) else frame.alt0_m + float(p[2])
        p_ref = frame.lla_to_enu(ref.lat_deg, ref.lon_deg, alt)
        self.source = ref.source
        self.t.append(ref.t)
        self.err_h.append(float(np.hypot(*(p - p_ref)[:2])))
        self.err_v.append(float(p[2] - p_ref[2]) if math.isfinite(ref.alt_m) else math.nan)

    def window_summary(self, t0: float, t1: float) -> dict:
        """Horizontal error inside ``[t0, t1)`` and in the 30 s after it (empty without a reference)."""
        t, h = np.array(self.t), np.array(self.err_h)
        if not len(t):
            return {}
        inside, after = (t >= t0) & (t < t1), (t >= t1) & (t < t1 + 30.0)
        out = {}
        if inside.any():
            out["max_error_in_window_m"] = round(float(h[inside].max()), 3)
            out["rmse_in_window_m"] = round(float(np.sqrt(np.mean(h[inside] ** 2))), 3)
        if after.any():
            out["error_30s_after_end_m"] = round(float(h[after][-1]), 3)
        return out

    def summary(self, remove_height_offset: bool = False) -> Optional[dict]:
        """Error statistics; ``remove_height_offset`` for references on another height datum
        (autopilots log heights above home, MSL or the ellipsoid): the median offset is reported
        and the RMSE is of what is left."""
        if not self.err_h:
            return None
        h = np.array(self.err_h)
        v = np.array(self.err_v)
        v = v[np.isfinite(v)]
        offset = None
        if remove_height_offset and len(v):
            offset = float(np.median(v))
            v = v - offset
        return {
            "source": self.source, "n": int(len(h)),
            "horizontal_rmse_m": round(float(np.sqrt(np.mean(h**2))), 3),
            "horizontal_median_m": round(float(np.median(h)), 3),
            "horizontal_p95_m": round(float(np.percentile(h, 95)), 3),
            "horizontal_max_m": round(float(h.max()), 3),
            "vertical_rmse_m": round(float(np.sqrt(np.mean(v**2))), 3) if len(v) else None,
            **({"vertical_datum_offset_m": round(offset, 3)} if offset is not None else {}),
        }


@dataclass
class AttitudeTrack:
    """Attitude against the autopilot's own (ATTITUDE / ATT): a check of the alignment, not truth."""

    by_source: dict = field(default_factory=dict)  # source -> list of (d_roll, d_pitch, d_yaw) deg
    PREFERRED = ("ATTITUDE", "DF:ATT")

    pending: list = field(default_factory=list)

    def match(self, sol: NavSolution) -> None:
        """Compare the pending references stamped at or just before ``sol`` (within 20 ms)."""
        if not self.pending or self.pending[0].t > sol.t:
            return
        rpy = None
        while self.pending and self.pending[0].t <= sol.t:
            ref = self.pending.pop(0)
            if sol.t - ref.t < 0.02:
                if rpy is None:
                    rpy = np.array(euler_from_R_enu_frd(sol.R_enu_body))
                self.by_source.setdefault(ref.source, []).append(np.degrees(wrap_pi(rpy - ref.rpy_rad)))

    def summary(self) -> Optional[dict]:
        if not self.by_source:
            return None
        source = next((s for s in self.PREFERRED if s in self.by_source), next(iter(self.by_source)))
        d = np.array(self.by_source[source])
        rms = np.sqrt(np.mean(d**2, axis=0))
        return {"source": source, "n": int(len(d)), "roll_rms_deg": round(float(rms[0]), 3),
                "pitch_rms_deg": round(float(rms[1]), 3), "yaw_rms_deg": round(float(rms[2]), 3)}


class OnlineMetrics(Sink):
    """Errors against truth and against the onboard estimate, attitude against the autopilot's and the truth's."""

    def __init__(self):
        self.truth, self.onboard, self.attitude = ErrorTrack(), ErrorTrack(), AttitudeTrack()
        self.attitude_truth = AttitudeTrack()

    def on_reference(self, rec, latest: Optional[NavSolution], est) -> None:
        if isinstance(rec, AttitudeRef):
            self.attitude.pending.append(rec)  # compared with the first output at or after it
            return
        if isinstance(rec, Truth) and rec.rpy_rad is not None and np.all(np.isfinite(rec.rpy_rad)):
            self.attitude_truth.pending.append(AttitudeRef(rec.t, np.asarray(rec.rpy_rad, float), rec.source))
        if latest is not None and est.frame is not None:
            (self.truth if isinstance(rec, Truth) else self.onboard).add(rec, latest, est.frame)

    def on_solution(self, sol: NavSolution) -> None:
        self.attitude.match(sol)
        self.attitude_truth.match(sol)
