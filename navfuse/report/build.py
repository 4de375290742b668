"""``navfuse report``: the numbers (:mod:`metrics`) and figures (:mod:`interactive`, :mod:`plots`) of one or more
runs, as one self-contained HTML page + JSON.

At the top of the page, the warnings a reader must not miss (:func:`warnings_of`):
a run that never recovered after an attack, a covariance that is not honest
(the error inside the 99 % NEES bound less than 90 % of the time), a run that
diverged (worst horizontal error over 1 km)."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import numpy as np

from navfuse.report import export as ex
from navfuse.report import interactive as ia
from navfuse.report import metrics as m
from navfuse.report import plots
from navfuse.report.html import page
from navfuse.report.runio import (
    Run,
    Track,
    load_fixes,
    load_innovations,
    load_run,
    load_yaw,
    log_references,
    reference_from_csv,
)
from navfuse.terrain.world import load_world

COLUMNS = [("run", "run"), ("estimator", "estimator"), ("h_rmse", "horizontal RMSE (m)"), ("cep50", "CEP50 (m)"),
           ("cep95", "CEP95 (m)"), ("h_max", "max (m)"), ("v_rmse", "vertical RMSE (m)"),
           ("rpe100", "RPE per 100 m, RMSE (m)"), ("nees99", "NEES coverage at 99 %"),
           ("smoothed_h_rmse", "smoothed horizontal RMSE (m)"),
           ("max_in_attack", "max error in attack windows (m)"), ("yaw_rms", "yaw RMS (deg)")]


def _errors(track: Track, ref: Track):
    p = m.interp_positions(track.t, track.p_enu, ref.t)
    ok = np.all(np.isfinite(p), axis=1)
    e_h, e_v = m.split_errors(p[ok], ref.p_enu[ok])
    return ref.t[ok], e_h, e_v, p[ok], ok


def _run_row(run: Run, ref: Optional[Track], label: str) -> tuple[dict, Optional[ia.ErrorSeries]]:
    row = {"run": run.path.name, "estimator": run.config.get("estimator", "?")}
    if ref is None:
        return row, None
    t, e_h, e_v, p, ok = _errors(run.online, ref)
    s = m.percentile_summary(e_h)
    row.update({"h_rmse": s.get("rmse"), "cep50": s.get("cep50"), "cep95": s.get("cep95"), "h_max": s.get("max")})
    vertical_valid = label.startswith("truth") and ref.has_height  # onboard estimates use other height datums
    row["v_rmse"] = m.percentile_summary(e_v)["rmse"] if vertical_valid and len(e_v) else None
    rpe = m.rpe_per_distance(p[:, :2], ref.p_enu[ok][:, :2], 100.0)
    row["rpe100"] = float(np.sqrt(np.mean(rpe ** 2))) if len(rpe) else None
    sigma3 = nees = None
    if run.online.sigma_enu is not None:
        sig = m.interp_positions(run.online.t, run.online.sigma_enu, t)
        cov = np.zeros((len(t), 3, 3))
        for i in range(3):
            cov[:, i, i] = np.maximum(sig[:, i], 1e-6) ** 2
        err = p - ref.p_enu[ok]
        if not vertical_valid:
            cov[:, 2, 2], err[:, 2] = 1.0, 0.0  # only the horizontal part is referenced
        nees = m.nees(err, cov)
        row["nees99"] = m.nees_coverage(nees, 0.99)
        sigma3 = 3.0 * np.hypot(sig[:, 0], sig[:, 1]) / np.sqrt(2.0)
    if run.smoothed is not None and len(run.smoothed.t) > 1:
        _, sh, _, _, _ = _errors(run.smoothed, ref)
        row["smoothed_h_rmse"] = m.percentile_summary(sh).get("rmse")
    worst = [float(e_h[(t >= w["start_t"]) & (t < w["end_t"])].max()) for w in run.attacks
             if ((t >= w["start_t"]) & (t < w["end_t"])).any()]
    row["max_in_attack"] = max(worst) if worst else None
    # A clean run too: its alarms are the false ones (the campaign's false-alarm rate counts them).
    row["integrity"] = m.integrity_figures(run.attacks, run.events, t, e_h)
    row["visual_fixes"] = _fix_rows(run, ref)
    inn = load_innovations(run)
    row["nis"] = None if inn is None else {src: m.nis_summary(v[1], int(v[2][0])) for src, v in inn.items()}
    e_enu = p - ref.p_enu[ok]
    if not vertical_valid:
        e_enu[:, 2] = np.nan
    return row, ia.ErrorSeries(run.online.name, t, e_enu, e_h, sigma3, nees, 3 if vertical_valid else 2)


def run_figures(run_dir) -> dict:
    """The report's figures of one run against its log's reference, without a page (a campaign's row)."""
    run = load_run(run_dir)
    refs = log_references(run)
    row, _ = _run_row(run, refs.position, refs.label)
    row["reference"] = refs.label
    return row


def _attitude_errors(run: Run, rpy_ref: Optional[tuple]) -> Optional[tuple]:
    """``(name, t, (N, 3) roll/pitch/yaw error deg)`` of the run's online output against the log's attitude."""
    tr = run.online
    if rpy_ref is None or tr.rpy_deg is None:
        return None
    _, t_ref, rpy = rpy_ref
    e = np.stack([m.yaw_errors_deg(tr.t, np.radians(tr.rpy_deg[:, i]), t_ref, rpy[:, i]) for i in range(3)], -1)
    ok = np.isfinite(e).any(axis=1)
    return (tr.name, tr.t[ok], e[ok]) if ok.any() else None


def warnings_of(rows: list[dict]) -> list[str]:
    """What must be read first, per run: never recovered after an attack, a dishonest covariance, divergence."""
    out = []
    for row in rows:
        for w in (row.get("integrity") or {}).get("windows", []):
            if w.get("recovered_after_end_s") is None:
                out.append(f"{row['run']}: never recovered after the attack {w['spec']} (the error did not come back "
                           f"under 5 m)")
        c = row.get("nees99")
        if c is not None and np.isfinite(c) and c < 0.90:
            out.append(f"{row['run']}: the covariance is not honest: the error was inside its 99 % NEES bound only "
                       f"{100 * c:.0f} % of the time (expected about 99 %, 90 % at least)")
        if row.get("h_max") is not None and row["h_max"] > 1000.0:
            out.append(f"{row['run']}: diverged: {row['h_max']:.0f} m off at worst")
    return out


def fused_fix_times(run: Run) -> np.ndarray:
    """Times of the absolute position fixes the estimator fused: GNSS (innovations.csv ``used``) and the
    accepted camera fixes (fixes.csv)."""
    inn = load_innovations(run) or {}
    t = [inn["gnss"][0][inn["gnss"][3] == 1]] if "gnss" in inn else []
    fx = load_fixes(run, run.frame)
    if fx is not None:
        t.append(fx["t"][fx["accepted"] == 1])
    return np.sort(np.concatenate(t)) if t else np.array([])


def _yaw_errors(run: Run, yaw_ref: Optional[tuple]) -> Optional[tuple]:
    """``(name, t, yaw error deg)`` of the run's online output against the log's yaw reference, where both
    exist and overlap."""
    yaw = load_yaw(run) if yaw_ref is not None else None
    if yaw is None:
        return None
    e = m.yaw_errors_deg(yaw[0], yaw[1], yaw_ref[1], yaw_ref[2])
    ok = np.isfinite(e)
    return (run.online.name, yaw[0][ok], e[ok]) if ok.any() else None


def _background(run: Run, ref: Optional[Track] = None):
    """The run's orthophoto (from the world it was replayed with) around its track and the reference."""
    w = run.config.get("world")
    if not w or not w.get("manifest") or not Path(w["manifest"]).is_file():
        return None

    try:
        world = load_world(w["manifest"])
    except ValueError:
        return None
    p = run.online.p_enu[:, :2] if ref is None else np.vstack([run.online.p_enu[:, :2], ref.p_enu[:, :2]])
    lo, hi = p.min(axis=0) - 300.0, p.max(axis=0) + 300.0
    lat, lon, _ = run.frame.enu_to_lla(np.array([[lo[0], lo[1], 0.0], [hi[0], hi[1], 0.0]]))
    crop = world.ortho.crop(float(lon.min()), float(lat.min()), float(lon.max()), float(lat.max()))
    if crop.rgb.size == 0:
        return None
    west, south, east, north = crop.grid.bounds
    c = run.frame.lla_to_enu(np.array([south, north]), np.array([west, east]), np.zeros(2))
    step = max(1, int(max(crop.rgb.shape[:2]) / 1500))  # keep the embedded figure small
    return crop.rgb[::step, ::step], (c[0, 0], c[1, 0], c[0, 1], c[1, 1])


def _fmt_s(x) -> str:
    return "never" if x is None else f"{x:.1f} s"


def _integrity_notes(row: dict) -> list[str]:
    ig = row.get("integrity")
    if not ig or not (ig["windows"] or ig["false_alarms"]):
        return []
    out = [f"{row['run']}: {w['spec']}: suspected after {_fmt_s(w['suspected_after_s'])}, confirmed after "
           f"{_fmt_s(w['confirmed_after_s'])}, error back under 5 m {_fmt_s(w['recovered_after_end_s'])} after its end"
           for w in ig["windows"]]
    return out + [f"{row['run']}: {ig['false_alarms']} false alarm(s) outside the attack windows"]


def _fix_notes(row: dict) -> list[str]:
    vf = row.get("visual_fixes") or {}
    return [f"{row['run']}: {src} front end took {100 * f['share']:.0f} % of the frames; "
            f"fixes for {f['fixes']} of its {f['frames']} frames ({100 * f['availability']:.0f} %)"
            + (f", horizontal error median {f['h_err_median_m']:.2f} m, p90 {f['h_err_p90_m']:.2f} m"
               if "h_err_median_m" in f else "") for src, f in vf.items()]


def _nis_notes(row: dict) -> list[str]:
    return [f"{row['run']}: {src} NIS mean {v['mean']:.2f} for {v['dof']} dof, {100 * v['within']:.0f} % under the "
            f"95 % bound ({v['n']} measurements)" for src, v in (row.get("nis") or {}).items() if v["n"]]


def _fix_rows(run: Run, ref: Track) -> Optional[dict]:
    """Per front end: availability and the horizontal error of the accepted fixes against the reference."""
    fx = load_fixes(run, run.frame)
    if fx is None:
        return None
    out = {}
    n_all = len(fx["source"])
    for src in sorted(set(fx["source"]) - {"-"}):  # "-": frames before the estimator had a prior
        sel = np.array([s == src for s in fx["source"]])
        p_ref = m.interp_positions(ref.t, ref.p_enu, fx["t"][sel])
        err = np.hypot(*(fx["p_enu"][sel][:, :2] - p_ref[:, :2]).T)
        out[src] = dict(m.fix_figures(fx["accepted"][sel], err), share=float(sel.sum()) / n_all)
    return out


def build_report(run_dir, out_dir, truth: Optional[str] = None, vs: tuple = (), extra_figures: tuple = ()) -> dict:
    """Write ``out_dir/report.html`` and ``report.json``; return the JSON.

    ``extra_figures``: ``(caption, PNG file)`` pairs appended to the page (the overlay's stills).
    """
    run = load_run(run_dir)
    refs = log_references(run)
    ref, gnss, label = refs.position, refs.gnss, refs.label
    if truth:
        ref, label = reference_from_csv(truth, run.frame), f"truth file {truth}"
    runs = [run] + [load_run(v) for v in vs]
    rows, series, attitude = [], [], []
    for r in runs:
        row, ser = _run_row(r, ref, label)
        yaw = _yaw_errors(r, refs.yaw)
        row["yaw_rms"] = float(np.sqrt(np.nanmean(yaw[2] ** 2))) if yaw is not None else None
        rows.append(row)
        if ser is not None:
            series.append(ser)
        att = _attitude_errors(r, refs.rpy)
        if att is not None:
            attitude.append(att)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    drift = m.error_vs_time_since_fix(series[0].t, series[0].e_h, fused_fix_times(run)) if series else []
    fx = load_fixes(run, run.frame)
    fixes_en = fx["p_enu"][fx["accepted"] == 1][:, :2] if fx is not None else None
    interactive = _interactive_figures(run, runs, ref, gnss, refs, series, attitude, fixes_en)
    figures = []
    if series:
        figures.append(("error distribution", plots.cdf_png([(s.name, s.e_h) for s in series])))
    if run.events:
        t_ev = [e["t"] for e in run.events]
        figures.append(("events", plots.timeline_png(run.events, min(t_ev + [float(run.online.t[0])]) - 1.0,
                                                     max(t_ev + [float(run.online.t[-1])]) + 1.0)))
    figures += [(cap, Path(png).read_bytes()) for cap, png in extra_figures]
    notes = [f"{run.summary.get('duration_s', 0):.1f} s of log in {run.summary.get('wall_s', 0):.1f} s "
             f"({run.summary.get('realtime_factor')}x real time)"]
    notes += [f"warning from the reader: {w}" for w in run.summary.get("reader", {}).get("warnings", [])]
    notes += [f"attack {w['spec']} from {w['start_t']:.1f} to {w['end_t']:.1f} s" for w in run.attacks]
    for row in rows:
        notes += _integrity_notes(row) + _fix_notes(row) + _nis_notes(row)
    warnings = warnings_of(rows)
    result = {"reference": label, "runs": rows, "warnings": warnings, "drift_curve": drift,
              "drift_curve_by": "time since the last fused absolute fix (GNSS used, camera fix accepted)",
              "attacks": run.attacks,
              "events": {k: sum(1 for e in run.events if e["kind"] == k) for k in {e["kind"] for e in run.events}}}
    (out / "report.json").write_text(json.dumps(result, indent=2, default=float) + "\n")
    (out / "report.html").write_text(page(f"navfuse report: {run.path.name}", label, rows, COLUMNS, figures, notes,
                                          warnings, interactive, ia.plotly_js()))
    _write_exports(out, run, runs, ref, gnss, fx)
    return result


def _interactive_figures(run: Run, runs: list, ref, gnss, refs, series: list, attitude: list, fixes_en) -> list:
    """``(caption, div id, figure)`` of the linked time panels and the map."""
    velocity = [(r.online.name, r.online.t, r.online.v_enu) for r in runs if r.online.v_enu is not None]
    time_fig, titles = ia.time_figure(series, run.attacks, ia.state_bands(run.online.t, run.online.gnss_state),
                                      (refs.rpy[0], attitude) if attitude else None, velocity, load_innovations(run))
    out = [("time, linked (zoom or pan one panel, all follow; GNSS suspect/probation/rejected as orange/yellow/red "
            "bands, attack windows outlined): " + "; ".join(titles), "time", time_fig)]
    main = series[0] if series else None
    p_est = m.interp_positions(run.online.t, run.online.p_enu, main.t)[:, :2] if main is not None else None
    tracks = [r.online for r in runs[1:]] + [ref, gnss]
    if main is None:
        tracks = [run.online] + tracks
    out.append(("map: the estimate coloured by its horizontal error, the reference, the GNSS as received and the "
                "camera fixes" + (", over the run's orthophoto" if run.config.get("world") else ""), "map",
                ia.map_figure(main, tracks, _background(run, ref), fixes_en, p_est)))
    return out


def _write_exports(out: Path, run: Run, runs: list, ref: Optional[Track], gnss: Optional[Track], fx) -> None:
    """GeoJSON and KML of the run; TUM (ENU and UTM, with attitude) of every run and the reference, and the
    origin that places them (:mod:`navfuse.report.export`)."""
    layers = ex.layers_of(run.frame, [("estimate", run.online), ("reference", ref), ("gnss", gnss)], run.attacks,
                          fx)
    (out / "track.geojson").write_text(json.dumps(ex.geojson(layers)) + "\n")
    (out / "track.kml").write_text(ex.kml(layers, f"navfuse run {run.path.name}"))
    f = run.frame
    epsg = ex.utm_epsg(f.lat0_deg, f.lon0_deg)
    for name, tr in [(r.path.name, r.online) for r in runs] + ([("reference", ref)] if ref is not None else []):
        q = ex.quats_wxyz(tr.rpy_deg) if tr.rpy_deg is not None else None
        m.write_tum(out / f"{name}.tum", tr.t, tr.p_enu, q)
        p_utm, convergence = ex.to_utm(f, tr.p_enu, epsg)
        m.write_tum(out / f"{name}.utm.tum", tr.t, p_utm,
                    ex.utm_quats_wxyz(tr.rpy_deg, convergence) if tr.rpy_deg is not None else None)
    (out / "origin.json").write_text(json.dumps(
        {"lat": f.lat0_deg, "lon": f.lon0_deg, "alt": f.alt0_m, "tum": "x east, y north, z up (m) from the origin",
         "utm_tum": f"x easting, y northing (EPSG:{epsg}), z height (m)", "utm_epsg": epsg,
         "evo": f"evo_traj tum NAME.utm.tum --plot --plot_mode xy --map_tile EPSG:{epsg}"}, indent=1) + "\n")
