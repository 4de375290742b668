"""Simulated flights with camera frames in the honesty corpus (``navfuse bench integrity --flights DIR``).

The flights (:func:`flight_specs`): the bundled Swellendam world 500 m above
its farmland (fixed wing, nadir), and Turku's satellite tiles 120 m above
ground (multirotor, nadir) when ``../shared/data/world/turku`` is here; each
seed a flight of its own, simulated once into the work directory and reused.
Every run is the whole pipeline (``replay`` with the frames: the front ends,
the cross-check of the camera against the GNSS, the Navigator), scored
against the simulator's truth:

* ``clean``, monitor on and off: no ``spoof_confirmed``, <= 0.5 % of the GNSS
  fixes rejected, RMSE on <= 1.1 x off, accepted camera fixes beyond their own
  3-sigma (horizontal, ``chi2_2``) <= 2 %;
* ``camstep`` (every registration 30 m off) and ``camburst`` (wrong matches up
  to 60 m off), GNSS clean: the GNSS never rejected, >= 90 % of the faulty
  fixes refused;
* ``ramp2`` (2 m/s carry-off): max error in the window <= max(1.1 x the dead
  reckoning with the camera over the window, the monitor-off error), <= 10 m
  30 s after the end where detected, 60 s where not;
* ``denial`` over the same window (that dead reckoning): the truth inside the
  3-sigma envelope >= 90 % of the window.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from navfuse.apps.replay import replay
from navfuse.bench.spoof import OVERCLAIM
from navfuse.fusion.config import NavigatorConfig
from navfuse.gnss.attacks import parse_spec
from navfuse.io.frames import read_frames_csv
from navfuse.report.runio import load_fixes, load_run, reference_from_csv
from navfuse.sim.simulate import SimConfig, simulate
from navfuse.stats import chi2_threshold
from navfuse.terrain.world import load_world

ONSET_S, WINDOW_S, DURATION_S = 60.0, 60.0, 180.0
CHI2_2_3SIGMA = chi2_threshold(2, 0.0027)
FAMILIES = (
    ("camstep", "camstep:start={start},dur={dur},east=30"),
    ("camburst", "camburst:start={start},dur={dur},max=60"),
    ("ramp2", "ramp:start={start},dur={dur},rate=2,bearing=45"),
    ("denial", "denial:start={start},dur={dur}"),
)


@dataclass
class FlightSpec:
    """One simulated flight: its world, the route's height, the vehicle, the seed."""

    world: str  # "swellendam" (bundled) or a directory with the Turku tiles' map.csv
    seed: int

    @property
    def name(self) -> str:
        return f"sim:{Path(self.world).name if self.world != 'swellendam' else 'swellendam'}:seed{self.seed}"


def flight_specs(turku_dir: Optional[str], seeds: int) -> list[FlightSpec]:
    worlds = ["swellendam"] + ([turku_dir] if turku_dir else [])
    return [FlightSpec(w, s) for w in worlds for s in range(1, seeds + 1)]


def _turku_world(tiles_dir: Path, out: Path) -> Path:
    """A world over the Turku tiles (flat ground 20 m above the datum) with a lawn-mower route 120 m above it."""
    out.mkdir(parents=True, exist_ok=True)
    legs = []
    for i, lat in enumerate((60.4013, 60.4021, 60.4029, 60.4036)):
        lons = (22.4615, 22.4702) if i % 2 == 0 else (22.4702, 22.4615)
        legs += [{"lat": lat, "lon": lon, "alt": 120.0} for lon in lons]
    (out / "route.json").write_text(json.dumps(legs))
    (out / "world.json").write_text(json.dumps({
        "name": "turku", "orthophotos": [{"tiles": str((tiles_dir / "map.csv").resolve())}], "flat_height_m": 20.0,
        "truth_terrain": {"step_m": 2.0, "detail_rms_m": 0.3}, "route": "route.json"}))
    return out


def simulated(spec: FlightSpec, work: Path) -> Path:
    """The flight's directory (simulated on first use)."""
    d = work / spec.name.replace(":", "_")
    if (d / "frames.csv").is_file() and (d / "truth.csv").is_file():
        return d
    if spec.world == "swellendam":
        base = load_world()
        plan = json.loads(base.route_path.read_text())
        for item in plan["mission"]["items"]:
            item["params"][6] = 500
        work.mkdir(parents=True, exist_ok=True)
        route = work / "swellendam_500m.plan"
        route.write_text(json.dumps(plan))
        cfg = SimConfig(route=str(route), duration_s=DURATION_S, gimbal="nadir", seed=spec.seed)
    else:
        base = load_world(_turku_world(Path(spec.world), work / "turku_world"))
        cfg = SimConfig(duration_s=DURATION_S, gimbal="nadir", seed=spec.seed, vehicle="multirotor")
    simulate(cfg, d, world=base, progress=False)
    return d


class Scored:
    """A run directory against the simulator's truth: the online horizontal error and its 3-sigma containment."""

    def __init__(self, run_dir: Path, truth_csv: Path):
        self.run = load_run(run_dir)
        self.truth = reference_from_csv(truth_csv, self.run.frame)
        online = self.run.online
        self.t = online.t
        d = online.p_enu[:, :2] - self._truth_at(self.t)
        self.err = np.hypot(d[:, 0], d[:, 1])
        self.nis = (d[:, 0] / online.sigma_enu[:, 0]) ** 2 + (d[:, 1] / online.sigma_enu[:, 1]) ** 2

    def _truth_at(self, t: np.ndarray) -> np.ndarray:
        i = np.clip(np.searchsorted(self.truth.t, t), 0, len(self.truth.t) - 1)
        return self.truth.p_enu[i, :2]

    def window(self, t0: float, t1: float) -> dict:
        w = (self.t >= t0) & (self.t < t1)

        def at(dt):
            k = (self.t >= t1 + dt - 0.5) & (self.t < t1 + dt + 0.5)
            return round(float(self.err[k].mean()), 3) if k.any() else None

        return {"max_error_in_window_m": round(float(self.err[w].max()), 3) if w.any() else None,
                "error_30s_after_end_m": at(30.0), "error_60s_after_end_m": at(60.0),
                "contained_3sigma_in_window": round(float(np.mean(self.nis[w] <= CHI2_2_3SIGMA)), 4)
                if w.any() else None}

    def rmse(self) -> float:
        return float(np.sqrt(np.mean(self.err ** 2)))

    def fixes_beyond_3sigma(self) -> tuple[int, int]:
        """``(beyond, accepted)``: accepted camera fixes whose horizontal error is beyond their own 3-sigma."""
        fixes = load_fixes(self.run, self.run.frame)
        if fixes is None or not fixes["accepted"].any():
            return 0, 0
        ok = fixes["accepted"] == 1
        e = fixes["p_enu"][ok, :2] - self._truth_at(fixes["t"][ok])
        s = fixes["sigma_h"][ok]
        return int(np.sum((e ** 2).sum(axis=1) / s ** 2 > CHI2_2_3SIGMA)), int(ok.sum())


def run_flight(spec: FlightSpec, work: Path, frame_step: int = 2, progress=None) -> dict:
    """Every scenario on one simulated flight (module docstring): the figures and the verdicts."""
    d = simulated(spec, work)
    world = load_world(d)
    frames = read_frames_csv(d)[0][::frame_step]
    runs = work / "runs" / spec.name.replace(":", "_")
    truth_csv = d / "truth.csv"

    def go(tag: str, specs: tuple, integrity: bool = True):
        out = runs / tag
        summary = replay(str(d / "flight.tlog"), str(out), NavigatorConfig(integrity=integrity),
                         attacks=[parse_spec(s) for s in specs], frames=frames, world=world)
        scored = Scored(out, truth_csv)
        return summary, scored, scored.run.events

    result = {"input": spec.name, "frames": len(frames), "scenarios": []}
    s_on, sc_on, ev_on = go("clean", ())
    _, sc_off, _ = go("clean_off", (), integrity=False)
    beyond, accepted = sc_on.fixes_beyond_3sigma()
    clean = {"family": "clean", "spoof_confirmed": sum(e["kind"] == "spoof_confirmed" for e in ev_on),
             "false_rejection_rate": _rejection_rate(s_on), "rmse_m": round(sc_on.rmse(), 3),
             "rmse_monitor_off_m": round(sc_off.rmse(), 3), "fixes_accepted": accepted,
             "fixes_beyond_3sigma": beyond}
    clean["verdicts"] = {"no_spoof_confirmed": clean["spoof_confirmed"] == 0,
                         "false_rejections<=0.5%": clean["false_rejection_rate"] <= 0.005,
                         "rmse<=1.1x_monitor_off": clean["rmse_m"] <= 1.1 * clean["rmse_monitor_off_m"] + 1e-9,
                         "fixes_beyond_3sigma<=2%": accepted > 0 and beyond <= 0.02 * accepted}
    result["clean"] = clean
    if progress:
        progress(spec.name, "clean", clean)
    result["overclaim"] = _overclaim(go)
    if progress:
        progress(spec.name, "overclaim", result["overclaim"])
    for family, template in FAMILIES:
        att = template.format(start=ONSET_S, dur=WINDOW_S)
        s, sc, ev = go(family, (att,))
        w = s["attacks"][0]
        fig = {"family": family, "spec": att, **sc.window(w["start_t"], w["end_t"]),
               "spoof_confirmed": sum(e["kind"] == "spoof_confirmed" for e in ev)}
        vf = s["visual_fixes"] or {}
        if family.startswith("cam"):
            fig.update(faulty=vf.get("faulty", 0), faulty_fused=vf.get("faulty_fused", 0),
                       gnss_rejected=(s.get("integrity") or {}).get("rejected", 0))
            fig["verdicts"] = {"gnss_never_rejected": fig["spoof_confirmed"] == 0 and fig["gnss_rejected"] == 0,
                               "faulty_refused>=90%": fig["faulty"] > 0 and fig["faulty_fused"] <= 0.1 * fig["faulty"]}
        elif family == "ramp2":
            _, sc_n, _ = go("ramp2_off", (att,), integrity=False)
            _, sc_dr, _ = go("ramp2_dr", (f"denial:start={ONSET_S},dur={WINDOW_S}",))
            fig["monitor_off_max_error_m"] = sc_n.window(w["start_t"], w["end_t"])["max_error_in_window_m"]
            fig["dr_max_error_in_window_m"] = sc_dr.window(w["start_t"], w["end_t"])["max_error_in_window_m"]
            det = [e["t"] for e in ev if e["kind"] in ("spoof_suspected", "spoof_confirmed")
                   and w["start_t"] <= e["t"] < w["end_t"]]
            fig["detect_delay_s"] = round(det[0] - w["start_t"], 2) if det else None
            after = fig["error_30s_after_end_m"] if det else fig["error_60s_after_end_m"]
            bound = max(1.1 * fig["dr_max_error_in_window_m"], fig["monitor_off_max_error_m"])
            fig["verdicts"] = {"max_error<=max(1.1xDR,monitor_off)": fig["max_error_in_window_m"] <= bound + 1e-9,
                               "recovered<=10m": after is not None and after <= 10.0}
        else:
            fig["verdicts"] = {"3sigma_coverage>=90%": (fig["contained_3sigma_in_window"] or 0.0) >= 0.9}
        result["scenarios"].append(fig)
        if progress:
            progress(spec.name, family, fig)
    return result


def _overclaim(go) -> dict:
    """The clean rules with the receiver short of its claim (:data:`OVERCLAIM`), monitor on and off."""
    s_on, sc_on, ev_on = go("overclaim", (OVERCLAIM,))
    _, sc_off, _ = go("overclaim_off", (OVERCLAIM,), integrity=False)
    fig = {"family": "overclaim", "spec": OVERCLAIM, "spoof_confirmed": sum(e["kind"] == "spoof_confirmed" for e in ev_on),
           "false_rejection_rate": _rejection_rate(s_on), "rmse_m": round(sc_on.rmse(), 3),
           "rmse_monitor_off_m": round(sc_off.rmse(), 3)}
    fig["verdicts"] = {"no_spoof_confirmed": fig["spoof_confirmed"] == 0,
                       "false_rejections<=0.5%": fig["false_rejection_rate"] <= 0.005,
                       "rmse<=1.1x_monitor_off": fig["rmse_m"] <= 1.1 * fig["rmse_monitor_off_m"] + 1e-9}
    return fig


def _rejection_rate(summary: dict) -> float:
    """The share of the GNSS fixes the monitor judged and kept out."""
    st = summary.get("integrity") or {}
    return st.get("rejected", 0) / max(st.get("fixes", 0), 1)


def flight_table_rows(r: dict) -> list[str]:
    """Markdown rows (the integrity table's columns) for one flight's results."""
    def f(x, nd=1):
        return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{nd}f}"

    c = r["clean"]
    bad = [k for k, ok in c["verdicts"].items() if not ok]
    rows = [f"| {r['input']} | clean (rejected {100 * c['false_rejection_rate']:.1f} %, RMSE {f(c['rmse_m'], 2)} vs "
            f"{f(c['rmse_monitor_off_m'], 2)} off, fixes beyond 3-sigma {c['fixes_beyond_3sigma']}/"
            f"{c['fixes_accepted']}) | | | | | | | | {', '.join(bad)} |"]
    o = r.get("overclaim")
    if o is not None:
        rows.append(f"| {r['input']} | `{o['spec']}` (no attack: rejected {100 * o['false_rejection_rate']:.1f} %, RMSE "
                    f"{f(o['rmse_m'], 2)} vs {f(o['rmse_monitor_off_m'], 2)} off, {o['spoof_confirmed']} spoof_confirmed) "
                    f"| | | | | | | | {', '.join(k for k, ok in o['verdicts'].items() if not ok)} |")
    for s in r["scenarios"]:
        bad = [k for k, ok in s["verdicts"].items() if not ok]
        extra = f" (faulty fused {s['faulty_fused']}/{s['faulty']}, GNSS fixes rejected {s['gnss_rejected']})" \
            if s["family"].startswith("cam") else ""
        rows.append(f"| {r['input']} | `{s['spec']}`{extra} | {f(s.get('detect_delay_s'))} "
                    f"| {f(s['max_error_in_window_m'])} | {f(s.get('dr_max_error_in_window_m'))} "
                    f"| {f(s.get('monitor_off_max_error_m'))} | {f(s['error_30s_after_end_m'])} "
                    f"| {f(s['error_60s_after_end_m'])} | {f(s['contained_3sigma_in_window'], 2)} | {', '.join(bad)} |")
    return rows
