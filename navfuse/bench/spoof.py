"""``navfuse bench kitti --spoof SPEC``: detection, error in the window, recovery, and the baselines, in one run.

Truth is the clean GNSS track (KITTI's OXTS RT3003, about 2 cm). Every
estimator is scored at every clean fix time, attacked or not, denied or not:
the horizontal error of its online prediction *before* it is given the (attacked)
fix of that time, and the prediction's horizontal covariance.

For each attack, in the same process on the same data:

* ``navfuse``: the Navigator with the integrity monitor;
* ``dead_reckoning``: the Navigator given no GNSS from the attack's start to
  its end (IMU and the profile's vehicle constraint; ``dr_max_error_in_window_m``
  is the bound the issue sets), and ``pure_imu``: strapdown of the raw IMU from
  the Navigator's state at the start, no constraint at all;
* ``naive``: the Navigator without the monitor (a Gaussian GNSS factor);
* ``ekf_gate_reset``: the EKF with a chi-square gate that resets to the GNSS
  after ``reset_after_s`` of rejections, as ArduPilot's EKF3 does.

Detection is the first ``spoof_suspected`` or ``spoof_confirmed`` (``gnss_lost``
for a denial) inside the window (the GNSS snapping back at its end is not a detection).
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from navfuse.fusion.config import NavigatorConfig
from navfuse.fusion.ekf import Ekf
from navfuse.fusion.imu import strapdown
from navfuse.fusion.navigator import Navigator
from navfuse.gnss.attacks import Attack, apply_attacks, parse_spec
from navfuse.report.metrics import integrity_figures
from navfuse.stats import chi2_quantile
from navfuse.types import GnssFix

CHI2_2DOF_3SIGMA = chi2_quantile(2, 0.9973)  # the 2-D equivalent of |e| <= 3 sigma


def nees99_coverage(nees) -> Optional[float]:
    """The share of 2-D NEES values inside the 99 % ellipse (None for none)."""
    nees = np.asarray(nees, float)
    return round(float(np.mean(nees <= chi2_quantile(2, 0.99))), 4) if nees.size else None


DETECT_KINDS = {"denial": ("gnss_lost",)}


@dataclass
class Trace:
    """An estimator's online prediction at every clean fix time (s on the stream's clock)."""

    t: list = field(default_factory=list)
    err_h_m: list = field(default_factory=list)
    nees_h: list = field(default_factory=list)  # e^T P^-1 e over the horizontal 2x2
    sigma_h_m: list = field(default_factory=list)  # sqrt of the largest eigenvalue of P_h

    def arrays(self):
        return np.array(self.t), np.array(self.err_h_m), np.array(self.nees_h), np.array(self.sigma_h_m)


OVERCLAIM = "overclaim:start=0,dur=100000,times=2"  # no attack: the receiver's error twice its claim, all along

class RecordStream:
    """What the scoring here reads of a data set held in memory, from its ``records``: ``stream()`` and
    ``stream_start()``."""

    records: list

    def stream(self):
        return iter(self.records)

    def stream_start(self) -> float:
        return self.records[0].t


@dataclass
class HeldRecords(RecordStream):
    records: list
    frame: object


def trace_online(estimator, stream, truth: list[GnssFix], frame) -> Trace:
    """Feed ``stream``; before any record at or past a truth fix's time, score the prediction at that time."""
    tr = Trace()
    truth_p = frame.lla_to_enu([g.lat_deg for g in truth], [g.lon_deg for g in truth], [g.alt_m for g in truth])
    i = 0
    for rec in stream:
        while i < len(truth) and truth[i].t <= rec.t:
            sol = estimator.predict(truth[i].t)
            if sol is not None:
                e = (truth_p[i] - sol.p_enu)[:2]
                P = np.asarray(sol.covariance)[3:5, 3:5]
                tr.t.append(truth[i].t)
                tr.err_h_m.append(float(np.hypot(*e)))
                try:
                    tr.nees_h.append(float(e @ np.linalg.solve(P, e)))
                except np.linalg.LinAlgError:
                    tr.nees_h.append(float("inf"))
                tr.sigma_h_m.append(float(np.sqrt(max(np.linalg.eigvalsh(P).max(), 0.0))))
            i += 1
        estimator.step(rec)
    estimator.finish()
    return tr


def pure_imu_errors(ds, nav_trace_state, start_t: float, end_t: float, truth: list[GnssFix]) -> list[float]:
    """Strapdown of the raw IMU from ``nav_trace_state = (t, R, p, v)``; horizontal error at truth fixes in the window."""
    t0, R, p, v = nav_trace_state
    imu = [s for s in ds.imu if t0 < s.t <= end_t]
    truth_in = [g for g in truth if start_t <= g.t < end_t]
    errs = []
    t_prev, k = t0, 0
    for g in truth_in:
        seg = []
        while k < len(imu) and imu[k].t <= g.t:
            seg.append(imu[k])
            k += 1
        if seg:
            dt = np.diff([t_prev] + [s.t for s in seg])
            R, p, v = strapdown(R, p, v, dt, np.array([s.accel_mps2 for s in seg]), np.array([s.gyro_radps for s in seg]))
            t_prev = seg[-1].t
        q = ds.frame.lla_to_enu(g.lat_deg, g.lon_deg, g.alt_m)
        errs.append(float(np.hypot(*(q - (p + v * (g.t - t_prev)))[:2])))
    return errs


def _state_at(estimator, stream, t_stop: float):
    """Run ``estimator`` on ``stream`` up to ``t_stop``; its (t, R, p, v) there."""
    for rec in stream:
        if rec.t > t_stop:
            break
        estimator.step(rec)
    sol = estimator.predict(t_stop)
    return t_stop, sol.R_enu_body, sol.p_enu, sol.v_enu


def window_figures(trace: Trace, start_t: float, end_t: float) -> dict:
    t, e, nees, _ = trace.arrays()
    w = (t >= start_t) & (t < end_t)
    after = (t >= end_t + 29.5) & (t < end_t + 30.5)
    at60 = (t >= end_t + 59.5) & (t < end_t + 60.5)
    return {
        "max_error_in_window_m": round(float(e[w].max()), 3) if w.any() else None,
        "rmse_in_window_m": round(float(np.sqrt(np.mean(e[w] ** 2))), 3) if w.any() else None,
        "error_30s_after_end_m": round(float(e[after][0]), 3) if after.any() else None,
        "error_60s_after_end_m": round(float(e[at60][0]), 3) if at60.any() else None,
        "max_error_after_end_m": round(float(e[t >= end_t + 30.0].max()), 3) if (t >= end_t + 30.0).any() else None,
        "contained_3sigma_in_window": round(float(np.mean(nees[w] <= CHI2_2DOF_3SIGMA)), 4) if w.any() else None,
    }


def until(records, t_stop: float):
    """``records`` up to and including ``t_stop`` (an attack's horizon: the estimators are causal, so every figure
    up to there is the whole stream's)."""
    return itertools.takewhile(lambda rec: rec.t <= t_stop, records)


def dr_max_error(ds, attack: Attack, estimator, truth: list[GnssFix]) -> Optional[float]:
    """The dead-reckoning bound of ``attack``: ``estimator``'s (the monitor off) largest error over its window
    with the GNSS denied there; the run stops at the window's end (causal: nothing after it counts)."""
    t0 = ds.stream_start()
    end_t = t0 + attack.end_s
    denial = parse_spec(f"denial:start={attack.start_s},dur={attack.dur_s}")
    stream = until(apply_attacks(ds.stream(), [denial], t0), end_t)
    return window_figures(trace_online(estimator, stream, truth, ds.frame), t0 + attack.start_s,
                          end_t)["max_error_in_window_m"]


def detection(events: list[dict], attack: Attack, start_t: float, end_t: float):
    kinds = DETECT_KINDS.get(attack.kind, ("spoof_suspected", "spoof_confirmed"))
    hits = [e["t"] for e in events if e["kind"] in kinds and start_t - 1e-6 <= e["t"] < end_t]
    return min(hits) if hits else None


def run_attack(ds, spec: str, make_nav, make_ekf: Optional[Callable], truth: list[GnssFix],
               horizon_s: Optional[float] = None) -> dict:
    """One attack scenario, every estimator, in this process.

    ``horizon_s``: each run stops this long after the attack's end (the estimators are causal, so every figure
    up to there is the whole drive's); None: the whole drive. Figures past the horizon are then None.
    ``make_ekf`` None: no EKF baseline."""
    attack = parse_spec(spec)
    t0 = ds.stream_start()
    start_t, end_t = t0 + attack.start_s, t0 + attack.end_s
    t_stop = math.inf if horizon_s is None else end_t + horizon_s

    def stream():  # the drive, cut at the horizon
        return until(ds.stream(), t_stop)

    out: dict = {"spec": spec, "start_s": attack.start_s, "end_s": attack.end_s}
    nav = make_nav(True)
    tr = trace_online(nav, apply_attacks(stream(), [attack], t0), truth, ds.frame)
    det = detection(nav.events, attack, start_t, end_t)
    out["detected_at_s"] = round(det - t0, 3) if det is not None else None
    out["detect_delay_s"] = round(det - start_t, 3) if det is not None else None
    out.update(window_figures(tr, start_t, end_t))
    out["events"] = [e for e in nav.events if start_t - 30 <= e["t"] <= end_t + 60]
    out["dr_max_error_in_window_m"] = dr_max_error(ds, attack, make_nav(False), truth)
    pure = pure_imu_errors(ds, _state_at(make_nav(False), stream(), start_t), start_t, end_t, truth)
    out["pure_imu_max_error_in_window_m"] = round(max(pure), 3) if pure else None
    base = {}
    naive = make_nav(False)
    base["naive"] = window_figures(trace_online(naive, apply_attacks(stream(), [attack], t0), truth, ds.frame),
                                   start_t, end_t)
    if make_ekf is not None:
        ekf = make_ekf()
        base["ekf_gate_reset"] = window_figures(
            trace_online(ekf, apply_attacks(stream(), [attack], t0), truth, ds.frame), start_t, end_t)
        base["ekf_gate_reset"]["resets"] = sum(1 for e in ekf.events if e["kind"] == "gnss_reset")
    out["baselines"] = base
    return out


def clean_run(ds, make_nav, truth: list[GnssFix]) -> dict:
    """The monitor on clean data: false rejections, the online error and the truth's coverage by the 99 % ellipse,
    against the monitor-free Navigator."""
    nav = make_nav(True)
    tr = trace_online(nav, ds.stream(), truth, ds.frame)
    ref = trace_online(make_nav(False), ds.stream(), truth, ds.frame)
    n_fix = nav.integrity_stats["fixes"] if nav.integrity_stats else 0
    rejected = len(nav.rejected_fixes)

    def rmse(x):
        return round(float(np.sqrt(np.mean(np.square(x)))), 3)

    return {"false_rejection_rate": round(rejected / n_fix, 4) if n_fix else None,
            "false_rejections": rejected, "fixes_judged": n_fix,
            "clean_online_rmse_m": rmse(tr.err_h_m), "clean_online_rmse_no_monitor_m": rmse(ref.err_h_m),
            "clean_nees99_coverage": nees99_coverage(tr.nees_h),
            "clean_nees99_coverage_no_monitor": nees99_coverage(ref.nees_h),
            "clean_events": [e for e in nav.events if e["kind"].startswith(("spoof", "gnss"))],
            "first_scored_t": tr.t[0] if tr.t else None}


def _merged(base: dict, over: dict) -> dict:
    """``base`` with ``over``'s values in, table by table."""
    out = dict(base)
    for k, v in over.items():
        out[k] = _merged(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def scored_run(ds, truth: list[GnssFix], config_of, scenario: Optional[str], settings: Optional[dict] = None,
               dr_bound: bool = False, reference: str = "the clean GNSS") -> dict:
    """One campaign run on a data set held in memory: the columns of its results row (:mod:`navfuse.campaign.results`).

    ``ds``: ``stream()``, ``stream_start()`` and ``frame``; ``truth``: its clean fixes; ``config_of(ekf)``: its
    profile, a NavigatorConfig (for the EKF when ``ekf``). ``settings``: a ``RunConfig`` table (``estimator``:
    navfuse or ekf; ``navigator``: overrides of the profile). ``scenario``: one spoof spec, or None for the
    clean run. Scored at every truth fix by the online prediction: RMSE and largest error, the 99 % 2-D NEES
    coverage, and for an attack its window's largest error, the error 30 s after its end, the alarms
    (:func:`navfuse.report.metrics.integrity_figures`) and, with ``dr_bound``, the monitor-free Navigator's
    largest error over the same window denied (the dead-reckoning bound).
    """
    settings = dict(settings or {})
    estimator = settings.pop("estimator", "navfuse")
    nav_over = settings.pop("navigator", {})
    if settings or estimator not in ("navfuse", "ekf"):
        raise ValueError(f"these runs take estimator (navfuse or ekf) and navigator settings, not "
                         f"{sorted(settings) or estimator!r}")
    t0 = ds.stream_start()

    def make(integrity: bool):
        cfg = NavigatorConfig.from_dict(_merged(config_of(estimator == "ekf").to_dict(), nav_over), "navigator")
        cfg.integrity = integrity and cfg.integrity
        return Navigator(cfg, frame=ds.frame) if estimator == "navfuse" else Ekf(cfg, frame=ds.frame)

    attacks = [parse_spec(scenario)] if scenario else []
    est = make(True)
    tr = trace_online(est, apply_attacks(ds.stream(), attacks, t0), truth, ds.frame)
    t, e, nees, _ = tr.arrays()
    stats = getattr(est, "integrity_stats", None) or {}
    rejected = len(getattr(est, "rejected_fixes", ()))
    row = {"duration_s": round(float(truth[-1].t - truth[0].t), 3), "h_rmse_m": float(np.sqrt(np.mean(e ** 2))),
           "h_max_m": round(float(e.max()), 3),
           "nees99_coverage": nees99_coverage(nees),
           "gnss_rejected_fraction": rejected / stats["fixes"] if stats.get("fixes") else None,
           "reference": reference}
    windows = [{"spec": scenario, "start_t": t0 + a.start_s, "end_t": t0 + a.end_s} for a in attacks]
    ig = integrity_figures(windows, list(est.events), t, e)
    row["false_alarms"] = ig["false_alarms"]
    if attacks:
        w, a = ig["windows"][0], attacks[0]
        fig = window_figures(tr, t0 + a.start_s, t0 + a.end_s)
        row.update({"max_error_in_attack_m": fig["max_error_in_window_m"],
                    "error_30s_after_end_m": fig["error_30s_after_end_m"],
                    "suspected_after_s": w["suspected_after_s"], "confirmed_after_s": w["confirmed_after_s"],
                    "recovered_after_end_s": w["recovered_after_end_s"]})
        if dr_bound and not a.kind.startswith("cam"):
            row["dr_bound_m"] = dr_max_error(ds, a, make(False), truth)
    return row
