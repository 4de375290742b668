"""Online-accuracy evaluation shared by the benchmarks: feed a stream, score predictions before each fix.

"Online" is what a live overlay sees: at each GNSS fix time, the estimator's
prediction *before* it is given that fix (if it is given it at all). Fixes held
out (all but one in ``gps_every``) are the truth the estimator never sees.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from navfuse.types import GnssFix


@dataclass
class OnlineResult:
    t: list = field(default_factory=list)  # fix times scored
    err_h_m: list = field(default_factory=list)
    held_out: list = field(default_factory=list)
    since_fix_s: list = field(default_factory=list)
    wall_s: float = 0.0
    data_s: float = 0.0


def run_online(estimator, stream, truth_enu, gps_every: int = 1, deny=None) -> OnlineResult:
    """Drive ``estimator`` (``step``/``predict``) with ``stream``; score against ``truth_enu(fix) -> p_enu``.

    ``deny(t) -> bool`` withholds fixes (GNSS denial) without scoring changes.
    """
    res = OnlineResult()
    k = 0
    t_last_used = None
    t_first = t_last = None
    t0 = time.perf_counter()
    for rec in stream:
        if t_first is None:
            t_first = rec.t
        t_last = rec.t
        if isinstance(rec, GnssFix):
            use = (k % gps_every == 0) and not (deny is not None and deny(rec.t))
            sol = estimator.predict(rec.t)
            if sol is not None and t_last_used is not None:
                p = truth_enu(rec)
                res.t.append(rec.t)
                res.err_h_m.append(float(np.hypot(*(sol.p_enu[:2] - p[:2]))))
                res.held_out.append(not use)
                res.since_fix_s.append(rec.t - t_last_used)
            if use:
                estimator.step(rec)
                t_last_used = rec.t
            k += 1
        else:
            estimator.step(rec)
    estimator.finish()
    res.wall_s = time.perf_counter() - t0
    res.data_s = (t_last - t_first) if t_first is not None else 0.0
    return res


def rmse(x) -> float | None:
    x = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(x**2))) if len(x) else None


def heldout_rmse_at(res: OnlineResult, times) -> float | None:
    """The held-out RMSE over the fixes of ``res`` scored at ``times`` (another estimator's scored fixes)."""
    keep = {round(t, 6) for t in times}
    e = [err for t, err, held in zip(res.t, res.err_h_m, res.held_out) if held and round(t, 6) in keep]
    return round(rmse(e), 3) if e else None


def summarize_online(res: OnlineResult, update_ms) -> dict:
    e = np.array(res.err_h_m)
    held = np.array(res.held_out, dtype=bool)
    since = np.array(res.since_fix_s)
    by_age, by_age_median = {}, {}
    for age in range(1, 10):
        sel = np.abs(since - age) < 0.5
        if sel.any():
            by_age[str(age)] = round(rmse(e[sel]), 3)
            by_age_median[str(age)] = round(float(np.median(e[sel])), 3)
    u = np.asarray(update_ms, dtype=float)
    return {
        "online_rmse_m": round(rmse(e), 3) if len(e) else None,
        "online_heldout_rmse_m": round(rmse(e[held]), 3) if held.any() else None,
        "online_heldout_median_m": round(float(np.median(e[held])), 3) if held.any() else None,
        "online_error_vs_time_since_fix_m": by_age,  # RMSE per whole second since the last used fix
        "online_error_vs_time_since_fix_median_m": by_age_median,
        "update_ms": ({"p50": round(float(np.percentile(u, 50)), 3), "p95": round(float(np.percentile(u, 95)), 3),
                       "p99": round(float(np.percentile(u, 99)), 3)} if len(u) else None),
        "realtime_factor": round(res.data_s / res.wall_s, 1) if res.wall_s > 0 else None,
        "scored_fixes": int(len(e)),
    }
