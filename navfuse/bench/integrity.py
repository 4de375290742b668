"""``navfuse bench integrity``: the honesty corpus, every input under every scenario, judged by the done-when rules.

Inputs (:func:`corpus`): every log in a directory that :class:`~navfuse.io.logs.LogReader`
can navigate (a log it refuses is listed with its reason), KITTI from the
gtsam wheel, and the quadrotor paths with RTK truth. Truth is the simulator's
own where the log carries it (ArduPilot's SIMSTATE, PX4's ground-truth topics:
:func:`log_truth`), else the input's clean GNSS track (the log's own receiver
before any attack is applied; KITTI's OXTS; the quadrotor's synthesised fixes
around its RTK truth). A receiver's own fixes, taken as truth, hide what it
gets wrong (the SITL tlog's are 0.074 s late: its RMSE against them is 0.13 m,
against SIMSTATE 0.08 m). One rule scores every input: the horizontal error of
the online prediction at each truth time, *before* the record at that time is
given, and its 3-sigma containment (:mod:`navfuse.bench.spoof`).

Scenarios (:func:`scenarios`): clean; a 50 m step; carry-off ramps at 0.5, 1
and 2 m/s; a freeze; a 2 s meaconing delay; a 60 s denial. Each is placed
after the clean run's first output (``onset``), and shortened to fit the input
with 30 s to spare when it can. Per scenario, in this process, on the same
records: the Navigator with the monitor, without it (``naive``), the dead
reckoning (GNSS denied over the window: the bound), the EKF with a gate
and reset.

Simulated flights with camera frames (:mod:`navfuse.bench.flights`, with
``flights``): the whole pipeline, the GNSS attacks beside faults of the camera
fixes.

Verdicts (:func:`verdicts`) are the issue's rules, each a named boolean with
the figures it compares:

* clean: no ``spoof_confirmed``, <= 0.5 % of fixes rejected, RMSE with the
  monitor <= 1.1 x without;
* attack: max error in the window <= max(1.1 x the dead-reckoning bound, the
  monitor-off error); <= 10 m 30 s after the end where detected (60 s where not);
* denial: the truth inside the 3-sigma envelope >= 90 % of the window.

And one that is no attack, judged by the clean rules (:func:`overclaim_run`): the receiver short of its
claimed accuracy from the start (``OVERCLAIM``: its white error twice its ``h_acc``, its quality reported as
before), where its fixes claim one. Real receivers often claim less error than they make; a monitor that
believes the claim convicts them (:mod:`navfuse.gnss.accuracy`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Optional

from navfuse.bench.flights import flight_specs, flight_table_rows, run_flight
from navfuse.bench.kitti import kitti_config
from navfuse.bench.quadrotor import build_records, calibrate, quadrotor_config
from navfuse.bench.spoof import OVERCLAIM, RecordStream, clean_run, run_attack
from navfuse.fusion.config import NavigatorConfig
from navfuse.fusion.ekf import Ekf
from navfuse.fusion.gnss_fixes import gnss_fix_usable
from navfuse.fusion.navigator import Navigator
from navfuse.geo import LocalFrame
from navfuse.gnss.attacks import apply_attacks, parse_spec
from navfuse.io.datasets import read_kitti, read_quadrotor
from navfuse.io.logs import read_log
from navfuse.io.logs.base import LogError
from navfuse.stats import chi2_threshold
from navfuse.types import GnssFix, ImuSample, Truth

# (family, spec template with {start} and {dur}, nominal duration s)
FAMILIES = (
    ("step", "step:start={start},dur={dur},north=50", 60.0),
    ("ramp0.5", "ramp:start={start},dur={dur},rate=0.5,bearing=45", 120.0),
    ("ramp1", "ramp:start={start},dur={dur},rate=1,bearing=45", 120.0),
    ("ramp2", "ramp:start={start},dur={dur},rate=2,bearing=45", 120.0),
    ("freeze", "freeze:start={start},dur={dur}", 30.0),
    ("delay", "delay:start={start},dur={dur},lag=2", 60.0),
    ("denial", "denial:start={start},dur={dur}", 60.0),
)
AFTER_S = 30.0  # an attack's window ends this long before the input does, where it can
RECOVERED_M = 10.0


@dataclass
class FlightsConfig:
    """The simulated flights of the corpus (:mod:`navfuse.bench.flights`): where they and their runs go, the
    Turku tiles (None: Swellendam only), seeds per world, every ``frame_step``-th frame registered."""

    work: Path
    turku_dir: Optional[str] = None
    seeds: int = 3
    frame_step: int = 2


@dataclass
class LogRecords(RecordStream):
    """A log read into memory, in the shape :mod:`navfuse.bench.spoof` scores (``stream``, ``frame``, ``imu``)."""

    name: str
    records: list
    frame: LocalFrame
    imu: list


@dataclass
class AttackedRecords:
    """An input with scenarios applied to its stream, in the shape :func:`~navfuse.bench.spoof.clean_run` reads."""

    ds: object
    attacks: list

    @property
    def frame(self):
        return self.ds.frame

    def stream_start(self) -> float:
        return self.ds.stream_start()

    def stream(self):
        return apply_attacks(self.ds.stream(), self.attacks, self.ds.stream_start())


@dataclass
class Case:
    """One input: its records, its truth, how to make each estimator, its extra scenarios. ``fixes``: its clean
    GNSS fixes (None: ``truth`` is them), which place the scenarios and tell whether the receiver claims an
    accuracy; ``truth_source`` says what the truth is."""

    name: str
    ds: object
    truth: list
    make_nav: Callable[[bool], object]
    make_ekf: Callable[[], object]
    extra_specs: tuple = ()
    families: Optional[tuple] = None  # None: every family
    fixes: Optional[list] = None
    truth_source: str = "the clean GNSS"

    def __post_init__(self):
        if self.fixes is None:
            self.fixes = self.truth


def usable_fix(g) -> bool:
    return isinstance(g, GnssFix) and gnss_fix_usable(g)


def _makers(cfg_of: Callable[[], NavigatorConfig], frame: LocalFrame):
    gate = chi2_threshold(2, 1e-4)

    def make_nav(integrity: bool) -> Navigator:
        cfg = cfg_of()
        cfg.integrity = integrity
        return Navigator(cfg, frame=frame)

    def make_ekf() -> Ekf:
        return Ekf(cfg_of(), frame=frame, gate_nis=gate)

    return make_nav, make_ekf


def log_truth(records: list, frame: LocalFrame) -> list[Truth]:
    """The log's own truth records (a simulator's: ArduPilot's SIMSTATE, PX4's ground truth), an unknown height
    (SIMSTATE has none) at the frame's origin's: only the horizontal is scored, and a height ``dh`` off moves it
    by about ``dh / R`` times the distance from the origin (under a millimetre on the shared logs). Empty where
    the log carries none."""
    return [r if math.isfinite(r.alt_m) else replace(r, alt_m=frame.alt0_m) for r in records if isinstance(r, Truth)]


def log_case(path: Path, cfg_of: Callable[[], NavigatorConfig] = NavigatorConfig) -> Case:
    """A log as a Case (its own truth if it carries one, else its clean GNSS: :func:`log_truth`); LogError if it
    cannot be read or navigated."""
    records, _ = read_log(str(path))
    fixes = [r for r in records if usable_fix(r)]
    imu = [r for r in records if isinstance(r, ImuSample)]
    if not fixes or not imu:
        raise LogError(str(path), "no usable GNSS fix" if not fixes else "no IMU samples")
    frame = LocalFrame(fixes[0].lat_deg, fixes[0].lon_deg, fixes[0].alt_m)
    make_nav, make_ekf = _makers(cfg_of, frame)
    extra = ("ramp:start=60,dur=120,rate=2",) if "sitl" in path.name and path.suffix == ".tlog" else ()
    truth = log_truth(records, frame)
    source = ", ".join(sorted({r.source for r in truth})) if truth else "the clean GNSS"
    return Case(path.name, LogRecords(path.name, records, frame, imu), truth or fixes, make_nav, make_ekf, extra,
                fixes=fixes, truth_source=source)


def kitti_case() -> Case:
    ds = read_kitti()
    make_nav, _ = _makers(kitti_config, ds.frame)
    _, make_ekf = _makers(lambda: kitti_config(nonholonomic=False), ds.frame)
    return Case("kitti", ds, list(ds.gnss), make_nav, make_ekf)


def quadrotor_case(gt_csv: Path, imu_csv: Path) -> Case:
    ds = read_quadrotor(gt_csv, imu_csv)
    recs = build_records(ds, calibrate(ds), deny_after=math.inf)
    truth = [r for r in recs if isinstance(r, GnssFix)]
    make_nav, make_ekf = _makers(quadrotor_config, ds.frame)
    imu = [r for r in recs if isinstance(r, ImuSample)]
    return Case(f"quadrotor:{imu_csv.stem}", LogRecords(imu_csv.stem, recs, ds.frame, imu), truth, make_nav, make_ekf,
                families=("denial",))


def corpus(logs_dir: Optional[Path], kitti: bool, quadrotor_dir: Optional[Path]) -> tuple[list, list]:
    """``(cases, refused)``: every input that can be navigated, and ``(name, reason)`` of those that cannot."""
    cases, refused = [], []
    for p in sorted(logs_dir.iterdir()) if logs_dir is not None and logs_dir.is_dir() else ():
        try:
            cases.append(log_case(p))
        except LogError as e:
            refused.append((p.name, e.problem))
    if kitti:
        cases.append(kitti_case())
    if quadrotor_dir is not None and quadrotor_dir.is_dir():
        for gt in sorted(quadrotor_dir.glob("*_GT.csv")):
            for imu in sorted(quadrotor_dir.glob(gt.name.replace("_GT.csv", "_IMU_*.csv"))):
                cases.append(quadrotor_case(gt, imu))
    return cases, refused


def scenarios(case: Case, t_first_out: float) -> list[tuple[str, str]]:
    """``(family, spec)`` of every scenario for ``case``: each family after the clean run's first output
    (``t_first_out``, s from the stream's start), shortened to fit with :data:`AFTER_S` to spare where it can."""
    ds = case.ds
    span = case.fixes[-1].t - ds.stream_start()
    onset = t_first_out + max(10.0, 0.1 * (span - t_first_out))
    room = span - onset
    out = []
    for family, template, dur in FAMILIES:
        if case.families is not None and family not in case.families:
            continue
        d = min(dur, room - AFTER_S) if room - AFTER_S >= 10.0 else min(dur, 0.5 * room)
        if d >= 5.0:
            out.append((family, template.format(start=round(onset, 1), dur=round(d, 1))))
    return out + [(parse_spec(s).kind + "(fixed)", s) for s in case.extra_specs]


def attack_figures(case: Case, spec: str) -> dict:
    """:func:`navfuse.bench.spoof.run_attack`, and whether the GNSS was re-admitted after the attack's end."""
    a = run_attack(case.ds, spec, case.make_nav, case.make_ekf, case.truth)
    end = case.ds.stream_start() + parse_spec(spec).end_s
    events = a.pop("events")
    a["readmitted_after_end"] = any(ev["kind"] == "gnss_readmitted" and ev["t"] >= end for ev in events)
    a["rejected_at_end"] = _state_at_end(events, end)
    return a


def _state_at_end(events: list, end: float) -> bool:
    """Whether the monitor's newest state change at or before ``end`` + 60 s left the GNSS out."""
    last = None
    for ev in events:
        if ev.get("state") is not None and ev["t"] <= end + 60.0:
            last = ev["state"]
    return last in ("rejected", "suspect")


def verdicts(family: str, fig: dict) -> dict:
    """The issue's rules on one scenario's figures: ``{rule: bool}`` (a rule without its figures is absent)."""
    out = {}
    if family == "clean":
        out["no_spoof_confirmed"] = not any(e["kind"] == "spoof_confirmed" for e in fig["clean_events"])
        out["false_rejections<=0.5%"] = (fig["false_rejection_rate"] or 0.0) <= 0.005
        out["rmse<=1.1x_monitor_off"] = fig["clean_online_rmse_m"] <= 1.1 * fig["clean_online_rmse_no_monitor_m"] + 1e-9
        return out
    if family.startswith("denial"):
        c = fig.get("contained_3sigma_in_window")
        if c is not None:
            out["3sigma_coverage>=90%"] = c >= 0.9
        return out
    naive = fig["baselines"]["naive"]["max_error_in_window_m"] or 0.0
    bound = max(1.1 * (fig["dr_max_error_in_window_m"] or 0.0), naive)
    if fig["max_error_in_window_m"] is not None:
        out["max_error<=max(1.1xDR,monitor_off)"] = fig["max_error_in_window_m"] <= bound + 1e-9
    after = fig["error_30s_after_end_m"] if fig["detect_delay_s"] is not None else fig["error_60s_after_end_m"]
    if after is not None:
        out["recovered<=10m"] = after <= RECOVERED_M
    return out


def overclaim_run(case: Case) -> Optional[dict]:
    """The clean rules with the receiver short of its claim (``OVERCLAIM``), scored against the case's truth (its
    clean fixes as recorded, or the simulator's); None where its fixes claim no accuracy (KITTI's OXTS)."""
    if not any(g.h_acc_m for g in case.fixes[:100]):
        return None
    fig = clean_run(AttackedRecords(case.ds, [parse_spec(OVERCLAIM)]), case.make_nav, case.truth)
    fig.pop("first_scored_t", None)
    fig["spec"] = OVERCLAIM
    fig["verdicts"] = verdicts("clean", fig)
    return fig


def run_case(case: Case, progress=None) -> dict:
    """Every scenario on one input."""
    clean = clean_run(case.ds, case.make_nav, case.truth)
    t0 = case.ds.stream_start()
    t_first = (clean.pop("first_scored_t") or t0) - t0  # the clean run's first prediction, s from the start
    clean["verdicts"] = verdicts("clean", clean)
    out = {"input": case.name, "truth": case.truth_source, "first_output_s": round(t_first, 2), "clean": clean,
           "scenarios": []}
    if progress is not None:
        progress(case.name, "clean", clean)
    over = overclaim_run(case)
    if over is not None:
        out["overclaim"] = over
        if progress is not None:
            progress(case.name, "overclaim", over)
    for family, spec in scenarios(case, t_first):
        fig = attack_figures(case, spec)
        fig["family"] = family
        fig["verdicts"] = verdicts(family, fig)
        out["scenarios"].append(fig)
        if progress is not None:
            progress(case.name, family, fig)
    return out


def run_integrity(logs_dir: Optional[Path], kitti: bool = True, quadrotor_dir: Optional[Path] = None,
                  only: Optional[str] = None, progress=None, flights: Optional[FlightsConfig] = None) -> dict:
    """The whole corpus: ``{"cases": [...], "flights": [...], "refused": [...], "failed_rules": [...]}``."""
    cases, refused = corpus(logs_dir, kitti, quadrotor_dir)
    specs = [] if flights is None else flight_specs(flights.turku_dir, flights.seeds)
    if only:
        cases = [c for c in cases if only in c.name]
        specs = [f for f in specs if only in f.name]
    results = [run_case(c, progress) for c in cases]
    flown = [run_flight(f, flights.work, flights.frame_step, progress) for f in specs]
    everything = results + flown
    failed = [(r["input"], "clean", k) for r in everything for k, ok in r["clean"]["verdicts"].items() if not ok]
    failed += [(r["input"], OVERCLAIM, k) for r in everything if "overclaim" in r
               for k, ok in r["overclaim"]["verdicts"].items() if not ok]
    failed += [(r["input"], s["spec"], k) for r in everything for s in r["scenarios"] for k, ok in s["verdicts"].items()
               if not ok]
    n_rules = sum(len(r["clean"]["verdicts"]) + len(r.get("overclaim", {}).get("verdicts", {}))
                  + sum(len(s["verdicts"]) for s in r["scenarios"]) for r in everything)
    return {"cases": results, "flights": flown, "refused": [{"input": n, "reason": why} for n, why in refused],
            "rules_checked": n_rules, "rules_failed": len(failed),
            "failed_rules": [{"input": i, "scenario": s, "rule": k} for i, s, k in failed]}


def table(result: dict) -> str:
    """One Markdown row per (input, scenario): the figures the verdicts compare, and the failed rules."""
    rows = ["| input | scenario | detected after s | max err in window m | DR bound m | monitor off m | "
            "err +30 s m | err +60 s m | 3-sigma in window | failed |", "|" + "---|" * 10]

    def f(x, nd=1):
        return "-" if x is None else f"{x:.{nd}f}"

    for r in result["cases"]:
        c = r["clean"]
        bad = [k for k, ok in c["verdicts"].items() if not ok]
        truth = "" if r.get("truth", "the clean GNSS") == "the clean GNSS" else f"; truth {r['truth']}"
        rows.append(f"| {r['input']} | clean (rejected {c['false_rejections']}/{c['fixes_judged']}, RMSE "
                    f"{f(c['clean_online_rmse_m'], 2)} vs {f(c['clean_online_rmse_no_monitor_m'], 2)} off{truth}) "
                    f"| | | | | | | | {', '.join(bad)} |")
        o = r.get("overclaim")
        if o is not None:
            rows.append(f"| {r['input']} | `{o['spec']}` (no attack: rejected {o['false_rejections']}/{o['fixes_judged']}, "
                        f"RMSE {f(o['clean_online_rmse_m'], 2)} vs {f(o['clean_online_rmse_no_monitor_m'], 2)} off, "
                        f"{sum(e['kind'] == 'spoof_confirmed' for e in o['clean_events'])} spoof_confirmed) "
                        f"| | | | | | | | {', '.join(k for k, ok in o['verdicts'].items() if not ok)} |")
        for s in r["scenarios"]:
            bad = [k for k, ok in s["verdicts"].items() if not ok]
            rows.append(f"| {r['input']} | `{s['spec']}` | {f(s['detect_delay_s'])} | {f(s['max_error_in_window_m'])} "
                        f"| {f(s['dr_max_error_in_window_m'])} | {f(s['baselines']['naive']['max_error_in_window_m'])} "
                        f"| {f(s['error_30s_after_end_m'])} | {f(s['error_60s_after_end_m'])} "
                        f"| {f(s['contained_3sigma_in_window'], 2)} | {', '.join(bad)} |")
    for r in result.get("flights", []):
        rows += flight_table_rows(r)
    for x in result["refused"]:
        rows.append(f"| {x['input']} | refused: {x['reason']} | | | | | | | | |")
    return "\n".join(rows)


__all__ = ["run_integrity", "table", "verdicts", "scenarios", "corpus", "log_case", "FAMILIES"]
