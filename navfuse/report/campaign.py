"""``navfuse report --campaign DIR``: the fleet-level page of a campaign's results (HTML + JSON).

Read from ``DIR/results.parquet`` with DuckDB (SQL on the file; the table is
``runs``, one row per run, columns as :mod:`navfuse.campaign.results` writes
them). What it shows, per settings table (a gate level, the monitor on or off,
an estimator):

- **detection delay against false alarms**: the median delay from an attack's
  start to ``spoof_suspected`` over the attacked runs it detected, against the
  false alarms per hour of the clean runs (an alarm after an attack's end is
  the attack's doing: the true GNSS snapping back): one point per settings
  table, the ROC of the campaign;
- **detection probability against the ramp rate** (ramps only);
- **the error's distribution per scenario family** (the largest error in the
  attack window; the whole run's for clean runs), as CDFs;
- **integrity on against off**: every scenario's worst error under each
  settings table side by side (bars), with its dead-reckoning bound (the
  largest error of the window denied, monitor off) when the campaign has
  ``dr_bound = true``, and the error 30 s after the attack's end;
- **the worst runs**, each with its own run report, and **every failure** with
  its error.
"""
from __future__ import annotations

import html
import json
import re
from pathlib import Path

import numpy as np

from navfuse.report import interactive as ia
from navfuse.report.build import build_report


class CampaignReportError(ValueError):
    pass


def _query(con, sql: str) -> list[dict]:
    cur = con.execute(sql)
    names = [d[0] for d in cur.description]
    return [dict(zip(names, r)) for r in cur.fetchall()]


def _rate(scenario: str):
    m = re.search(r"(?:^|[:,])rate=([-0-9.eE]+)", scenario)
    return float(m.group(1)) if m else None


def figures_of(con) -> dict:
    """The campaign's aggregates (the JSON), from the ``runs`` view of ``con``."""
    per_settings = _query(con, """
        SELECT settings, count(*) AS runs, sum(CASE WHEN status = 'ok' THEN 0 ELSE 1 END) AS failed,
               3600.0 * sum(CASE WHEN status = 'ok' AND family = 'clean' THEN false_alarms END)
                 / nullif(sum(CASE WHEN status = 'ok' AND family = 'clean' AND false_alarms IS NOT NULL
                                   THEN duration_s END), 0) AS false_alarms_per_hour,
               median(CASE WHEN family <> 'clean' THEN suspected_after_s END) AS median_detection_delay_s,
               avg(CASE WHEN family <> 'clean' AND status = 'ok'
                        THEN CASE WHEN suspected_after_s IS NULL THEN 0.0 ELSE 1.0 END END) AS detection_probability,
               max(max_error_in_attack_m) AS worst_error_in_attack_m, median(h_rmse_m) AS median_rmse_m,
               avg(nees99_coverage) AS mean_nees99_coverage
        FROM runs GROUP BY settings ORDER BY settings""")
    ramps = [r for r in _query(con, """SELECT settings, scenario, suspected_after_s FROM runs
                                       WHERE family = 'ramp' AND status = 'ok'""")]
    by_rate: dict = {}
    for r in ramps:
        k = (r["settings"], _rate(r["scenario"]))
        by_rate.setdefault(k, []).append(r["suspected_after_s"] is not None)
    detection_vs_rate = [{"settings": s, "rate_mps": rate, "runs": len(v), "detected": float(np.mean(v))}
                         for (s, rate), v in sorted(by_rate.items(), key=lambda kv: (kv[0][0], kv[0][1] or 0))]
    errors = _query(con, """SELECT settings, family, coalesce(max_error_in_attack_m, h_max_m) AS err FROM runs
                            WHERE status = 'ok'""")
    on_off = _query(con, """SELECT scenario, input, settings, max(coalesce(max_error_in_attack_m, h_max_m)) AS err,
                                   max(dr_bound_m) AS dr_bound_m, max(error_30s_after_end_m) AS err_30s_after_m
                            FROM runs WHERE status = 'ok' GROUP BY scenario, input, settings
                            ORDER BY input, scenario, settings""")
    worst = _query(con, """SELECT key, input, scenario, settings, coalesce(max_error_in_attack_m, h_max_m) AS err,
                                  dr_bound_m, error_30s_after_end_m, recovered_after_end_s, run_dir
                           FROM runs WHERE status = 'ok' ORDER BY err DESC NULLS LAST LIMIT 10""")
    failures = _query(con, "SELECT key, input, scenario, settings, error FROM runs WHERE status <> 'ok'")
    return {"per_settings": per_settings, "detection_vs_ramp_rate": detection_vs_rate, "errors": errors,
            "by_scenario": on_off, "worst": worst, "failures": failures}


def _figures(fig: dict) -> list[tuple[str, str, dict]]:
    roc = {"data": [{"type": "scatter", "mode": "markers+text", "name": s["settings"], "text": [s["settings"]],
                     "textposition": "top center", "x": [s["false_alarms_per_hour"]], "y": [s["median_detection_delay_s"]]}
                    for s in fig["per_settings"]],
           "layout": {"height": 420, "xaxis": {"title": {"text": "false alarms per hour of the clean runs"}},
                      "yaxis": {"title": {"text": "median detection delay (s)"}}, "showlegend": False}}
    names = sorted({d["settings"] for d in fig["detection_vs_ramp_rate"]})
    pd = {"data": [{"type": "scatter", "mode": "lines+markers", "name": n,
                    "x": [d["rate_mps"] for d in fig["detection_vs_ramp_rate"] if d["settings"] == n],
                    "y": [d["detected"] for d in fig["detection_vs_ramp_rate"] if d["settings"] == n]} for n in names],
          "layout": {"height": 380, "xaxis": {"title": {"text": "ramp rate (m/s)"}},
                     "yaxis": {"title": {"text": "detection probability"}, "range": [0, 1.05]}}}
    if not names:  # an empty plot would read as "nothing detected"
        pd["layout"]["annotations"] = [{"text": "no ramp scenario in this campaign", "showarrow": False,
                                        "xref": "paper", "yref": "paper", "x": 0.5, "y": 0.5}]
    groups: dict = {}
    for e in fig["errors"]:
        if e["err"] is not None:
            groups.setdefault(f"{e['family']} / {e['settings']}", []).append(e["err"])
    cdf = {"data": [{"type": "scatter", "mode": "lines+markers", "line": {"shape": "hv"}, "name": k,
                     "x": sorted(v), "y": [(i + 1) / len(v) for i in range(len(v))]} for k, v in sorted(groups.items())],
           "layout": {"height": 420, "xaxis": {"title": {"text": "error (m)"}, "type": "log"},
                      "yaxis": {"title": {"text": "fraction of runs"}}}}
    cases = list(dict.fromkeys(f"{r['input']} {r['scenario']}" for r in fig["by_scenario"]))
    tables = sorted({r["settings"] for r in fig["by_scenario"]})
    worst = {(f"{r['input']} {r['scenario']}", r["settings"]): r["err"] for r in fig["by_scenario"]}
    dr = {f"{r['input']} {r['scenario']}": r["dr_bound_m"] for r in fig["by_scenario"] if r["dr_bound_m"] is not None}
    bars = {"data": [{"type": "bar", "name": n, "y": cases, "x": [worst.get((c, n)) for c in cases], "orientation": "h"}
                     for n in tables]
                    + ([{"type": "scatter", "mode": "markers", "name": "dead-reckoning bound", "y": list(dr),
                         "x": list(dr.values()), "marker": {"symbol": "line-ns-open", "size": 14, "color": "black"}}]
                       if dr else []),
            "layout": {"height": max(300, 22 * len(cases) * max(len(tables), 1) + 120), "barmode": "group",
                       "xaxis": {"title": {"text": "largest error (m): in the attack window, the whole run's when clean"},
                                 "type": "log"}, "yaxis": {"automargin": True, "autorange": "reversed"}}}
    return [("detection delay against false alarms, one point per settings table", "roc", roc),
            ("every scenario under every settings table side by side (integrity on against off), with the "
             "dead-reckoning bound where the campaign measured it", "onoff", bars),
            ("detection probability against the ramp rate", "pd", pd),
            ("error per scenario family and settings: the largest in the attack window (the whole run's when "
             "clean)", "cdf", cdf)]


def _table(rows: list[dict], cols: list[str]) -> str:
    def cell(v):
        if isinstance(v, float):
            return f"{v:.3g}"
        return html.escape("-" if v is None else str(v))
    head = "".join(f"<th>{html.escape(c)}</th>" for c in cols)
    body = "".join("<tr>" + "".join(f"<td>{cell(r.get(c))}</td>" for c in cols) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def build_campaign_report(campaign_dir, out_dir, run_reports: bool = True) -> dict:
    """``out_dir/campaign.html`` and ``campaign.json`` from ``campaign_dir/results.parquet``; each kept worst
    run's own report under ``out_dir/runs/KEY/`` (linked)."""
    import duckdb  # the campaign extra

    src = Path(campaign_dir) / "results.parquet"
    if not src.is_file():
        raise CampaignReportError(f"{campaign_dir}: no results.parquet (expected the --out of navfuse campaign)")
    con = duckdb.connect()
    con.execute(f"CREATE VIEW runs AS SELECT * FROM read_parquet('{src.as_posix()}')")
    fig = figures_of(con)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for w in fig["worst"]:
        w["report"] = None
        if run_reports and w["run_dir"] and Path(w["run_dir"]).is_dir():
            build_report(w["run_dir"], out / "runs" / w["key"][:16])
            w["report"] = f"runs/{w['key'][:16]}/report.html"
    (out / "campaign.json").write_text(json.dumps(fig, indent=1, default=float) + "\n")
    worst_html = _table(fig["worst"], ["input", "scenario", "settings", "err", "dr_bound_m", "error_30s_after_end_m",
                                       "recovered_after_end_s", "report"])
    for w in fig["worst"]:  # the report's cell as a link
        if w["report"]:
            worst_html = worst_html.replace(f"<td>{html.escape(w['report'])}</td>",
                                            f'<td><a href="{html.escape(w["report"])}">report</a></td>', 1)
    plots = "".join(f"<figure>{ia.figure_div(div, f)}<figcaption>{html.escape(cap)}</figcaption></figure>"
                    for cap, div, f in _figures(fig))
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>navfuse campaign: {html.escape(str(campaign_dir))}</title>
<style>body {{ font-family: sans-serif; margin: 1.5em; max-width: 1100px; }} table {{ border-collapse: collapse; }}
td, th {{ border: 1px solid #ccc; padding: 3px 6px; }} th {{ background: #f0f0f0; }}</style>
<script>{ia.plotly_js()}</script></head><body>
<h1>navfuse campaign</h1>
<h2>Per settings table</h2>{_table(fig["per_settings"], list(fig["per_settings"][0]) if fig["per_settings"] else [])}
{plots}
<h2>Worst error per scenario and settings</h2>{_table(fig["by_scenario"], ["input", "scenario", "settings", "err",
                                                                                "dr_bound_m", "err_30s_after_m"])}
<h2>The worst runs</h2>{worst_html}
<h2>Failures ({len(fig["failures"])})</h2>{_table(fig["failures"], ["input", "scenario", "settings", "error"])}
</body></html>
"""
    (out / "campaign.html").write_text(page)
    return fig
