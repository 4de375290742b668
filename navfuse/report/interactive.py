"""The report's interactive figures: plotly figures as JSON, drawn by plotly.js embedded once in the page.

Nothing is fetched: plotly.js is inlined (``plotly.offline.get_plotlyjs``), the
map's orthophoto is a PNG data URI, and MathJax and the mode bar's links to
plotly's site are off. Two figures:

- **time**: one column of panels sharing the time axis, so a zoom on one is a
  zoom on all: horizontal error with the 3-sigma envelope; east/north/up
  error; roll/pitch/yaw error against the attitude reference; NEES against
  time with its two-sided 99 % chi-square bounds (the covariance is honest when
  the points stay between them, 98 % of the time); horizontal and vertical
  speed; the NIS of each absolute source with its 95 % bound. Behind every
  panel, the GNSS state (suspect, probation, rejected) as coloured bands and
  the attack windows hatched.
- **map**: east/north in the run's frame over its orthophoto (when it has
  one), the estimate coloured by its horizontal error, the reference, the GNSS
  as received and the accepted camera fixes; equal axes.

Tracks are thinned to at most :data:`MAX_POINTS` samples a trace (the page
stays a few MB); the thinning keeps every sample's neighbourhood maximum of
the error, so a spike is never thinned away.
"""
from __future__ import annotations

import base64
import json
from dataclasses import dataclass
from typing import Optional

import numpy as np

from navfuse.stats import chi2_quantile

MAX_POINTS = 4000
STATE_COLOURS = {"suspect": "rgba(255,165,0,0.18)", "probation": "rgba(230,210,0,0.16)",
                 "rejected": "rgba(220,0,0,0.16)"}
PLOTLY_CONFIG = {"displaylogo": False, "responsive": True, "scrollZoom": True,
                 "modeBarButtonsToRemove": ["sendDataToCloud"]}


@dataclass
class ErrorSeries:
    """One run's errors against the reference at the reference's times.

    ``e_enu``: estimate minus reference (m); ``sigma3``: 3-sigma horizontal
    radius (``3 sqrt((s_e^2 + s_n^2) / 2)``); ``nees`` with ``nees_dof`` degrees
    of freedom (2 when the reference has no usable height).
    """

    name: str
    t: np.ndarray
    e_enu: np.ndarray
    e_h: np.ndarray
    sigma3: Optional[np.ndarray] = None
    nees: Optional[np.ndarray] = None
    nees_dof: int = 3


def thin_index(y: np.ndarray, n_max: int = MAX_POINTS) -> np.ndarray:
    """Indices of at most about ``2 n_max`` samples: per bucket of ``len(y) / n_max`` consecutive samples, its
    first and the one with the largest ``|y|`` (so peaks survive), in order. All of them when few."""
    y = np.asarray(y, float)
    n = len(y)
    if n <= n_max:
        return np.arange(n)
    edges = np.linspace(0, n, n_max + 1).astype(int)
    keep = set()
    a = np.where(np.isfinite(y), np.abs(y), -np.inf)
    for lo, hi in zip(edges[:-1], edges[1:]):
        if hi > lo:
            keep.add(lo)
            keep.add(lo + int(np.argmax(a[lo:hi])))
    keep.add(n - 1)
    return np.array(sorted(keep))


def state_bands(t: np.ndarray, states: Optional[list]) -> list[tuple[float, float, str]]:
    """``(start, end, state)`` of every stretch whose GNSS state is not "trusted"."""
    if states is None or len(t) == 0:
        return []
    out, k0 = [], 0
    for k in range(1, len(t) + 1):
        if k == len(t) or states[k] != states[k0]:
            if states[k0] != "trusted":
                out.append((float(t[k0]), float(t[min(k, len(t) - 1)]), states[k0]))
            k0 = k
    return out


def nees_bounds(dof: int, p: float = 0.99) -> tuple[float, float]:
    """The two-sided ``p`` interval of chi-square(``dof``)."""
    return chi2_quantile(dof, (1.0 - p) / 2.0), chi2_quantile(dof, (1.0 + p) / 2.0)


def _line(x, y, name, **kw) -> dict:
    """A trace of ``y`` against time (thinned); its axis is set when the panels are stacked."""
    idx = thin_index(y)
    x, y = np.asarray(x)[idx], np.asarray(y)[idx]
    return {"type": "scattergl" if len(x) > 1000 else "scatter", "mode": kw.pop("mode", "lines"),
            "x": _list(x), "y": _list(y), "name": name, **kw}


def _list(a) -> list:
    """JSON-safe numbers (NaN and inf as gaps)."""
    return [float(v) if np.isfinite(v) else None for v in np.asarray(a, float)]


def time_figure(series: list[ErrorSeries], windows: list, bands: list, attitude: Optional[tuple] = None,
                velocity: Optional[list] = None, nis: Optional[dict] = None) -> tuple[dict, list[str]]:
    """The linked time panels; returns ``(figure, panel titles)``.

    ``attitude``: ``(reference label, [(name, t, err_deg (N, 3) roll/pitch/yaw)])``; ``velocity``: ``[(name,
    t, v_enu (N, 3))]``; ``nis``: ``{source: (t, nis, dof, used)}``.
    """
    panels: list[tuple[str, list]] = []
    if series:
        tr = []
        for s in series:
            tr.append(_line(s.t, s.e_h, f"{s.name} horizontal"))
            if s.sigma3 is not None:
                tr.append(_line(s.t, s.sigma3, f"{s.name} 3-sigma", line={"dash": "dot", "width": 1}))
        panels.append(("horizontal error (m)", tr))
        main = series[0]
        panels.append(("east / north / up error (m)", [_line(main.t, main.e_enu[:, i], f"{main.name} {ax}")
                                                       for i, ax in enumerate(("east", "north", "up"))
                                                       if i < 2 or main.nees_dof == 3]))
    if attitude is not None and attitude[1]:
        label, rows = attitude
        panels.append((f"attitude error against the {label} (deg)",
                       [_line(t, e[:, i], f"{name} {ax}") for name, t, e in rows
                        for i, ax in enumerate(("roll", "pitch", "yaw")) if np.isfinite(e[:, i]).any()]))
    nees_series = [s for s in series if s.nees is not None]
    if nees_series:
        tr = []
        for s in nees_series:
            lo, hi = nees_bounds(s.nees_dof)
            tr.append(_line(s.t, np.maximum(s.nees, 1e-6), f"{s.name} NEES ({s.nees_dof} dof)", mode="markers",
                            marker={"size": 3}))
            for b, which in ((lo, "0.5 %"), (hi, "99.5 %")):
                tr.append({"type": "scatter", "mode": "lines", "x": [float(s.t[0]), float(s.t[-1])], "y": [b, b],
                           "name": f"chi-square({s.nees_dof}) {which}", "line": {"dash": "dash", "width": 1,
                                                                                 "color": "black"}})
        panels.append(("NEES (log)", tr))
    if velocity:
        panels.append(("speed (m/s)", [
            tr for name, t, v in velocity
            for tr in (_line(t, np.hypot(v[:, 0], v[:, 1]), f"{name} horizontal"),
                       _line(t, v[:, 2], f"{name} vertical"))]))
    if nis:
        tr = []
        for src, (t, v, dof, _used) in nis.items():
            k = int(dof[0])
            tr.append(_line(t, np.maximum(v, 1e-6), f"{src} NIS ({k} dof)", mode="markers", marker={"size": 3}))
            b = chi2_quantile(k, 0.95)
            tr.append({"type": "scatter", "mode": "lines", "x": [float(t[0]), float(t[-1])], "y": [b, b],
                       "name": f"{src} chi-square 95 %", "line": {"dash": "dash", "width": 1}})
        panels.append(("NIS of the absolute measurements (log)", tr))
    return _stack(panels, windows, bands), [p[0] for p in panels]


def _stack(panels: list, windows: list, bands: list) -> dict:
    """The panels one under the other, on one shared time axis."""
    n = len(panels)
    gap = 0.04
    h = (1.0 - gap * (n - 1)) / max(n, 1)
    layout = {"height": 230 * n + 80, "margin": {"l": 70, "r": 20, "t": 30, "b": 40}, "hovermode": "x",
              "legend": {"font": {"size": 10}}, "xaxis": {"title": {"text": "time (s)"}, "anchor": f"y{n if n > 1 else ''}"},
              "shapes": [], "annotations": []}
    data = []
    for k, (title, traces) in enumerate(panels, start=1):
        top = 1.0 - (k - 1) * (h + gap)
        name = f"yaxis{k if k > 1 else ''}"
        layout[name] = {"domain": [top - h, top], "title": {"text": title, "font": {"size": 11}},
                        "type": "log" if "(log)" in title else "linear"}
        for tr in traces:
            tr["yaxis"] = f"y{k if k > 1 else ''}"
            tr["xaxis"] = "x"
            data.append(tr)
    for t0, t1, state in bands:
        layout["shapes"].append({"type": "rect", "xref": "x", "yref": "paper", "x0": t0, "x1": t1, "y0": 0, "y1": 1,
                                 "fillcolor": STATE_COLOURS.get(state, "rgba(128,128,128,0.15)"), "line": {"width": 0},
                                 "layer": "below"})
    for w in windows:
        layout["shapes"].append({"type": "rect", "xref": "x", "yref": "paper", "x0": w["start_t"], "x1": w["end_t"],
                                 "y0": 0, "y1": 1, "fillcolor": "rgba(120,0,160,0.07)",
                                 "line": {"width": 1, "color": "rgba(120,0,160,0.5)", "dash": "dot"}, "layer": "below"})
        layout["annotations"].append({"x": w["start_t"], "y": 1.0, "xref": "x", "yref": "paper", "text": w["kind"],
                                      "showarrow": False, "xanchor": "left", "font": {"size": 10}})
    return {"data": data, "layout": layout}


def png_data_uri(rgb: np.ndarray) -> str:
    import cv2

    ok, buf = cv2.imencode(".png", cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR))
    return "data:image/png;base64," + base64.b64encode(buf.tobytes()).decode()


def map_figure(estimate: Optional[ErrorSeries], tracks: list, background=None, fixes_en: Optional[np.ndarray] = None,
               p_est: Optional[np.ndarray] = None) -> dict:
    """``estimate`` with ``p_est (N, 2)`` its positions at ``estimate.t``, coloured by ``estimate.e_h``;
    ``tracks``: other Tracks (lines; GNSS as dots); ``background``: ``(rgb, (e_min, e_max, n_min, n_max))``."""
    data = []
    for tr in tracks:
        if tr is None:
            continue
        idx = thin_index(np.arange(len(tr.t)))
        style = ({"mode": "markers", "marker": {"size": 3, "color": "rgba(220,0,0,0.4)"}}
                 if tr.name.startswith("GNSS") else {"mode": "lines", "line": {"width": 1.5}})
        data.append({"type": "scattergl", "name": tr.name, "x": _list(tr.p_enu[idx, 0]), "y": _list(tr.p_enu[idx, 1]),
                     **style})
    if p_est is not None and len(p_est):
        idx = thin_index(estimate.e_h)
        data.append({"type": "scattergl", "mode": "markers", "name": f"{estimate.name} (colour: horizontal error)",
                     "x": _list(p_est[idx, 0]), "y": _list(p_est[idx, 1]), "text": _list(estimate.t[idx]),
                     "hovertemplate": "t %{text:.1f} s<br>error %{marker.color:.2f} m<extra></extra>",
                     "marker": {"size": 4, "color": _list(estimate.e_h[idx]), "colorscale": "Viridis",
                                "colorbar": {"title": {"text": "error (m)"}}, "showscale": True}})
    if fixes_en is not None and len(fixes_en):
        data.append({"type": "scattergl", "mode": "markers", "name": "camera fixes (accepted)",
                     "x": _list(fixes_en[:, 0]), "y": _list(fixes_en[:, 1]),
                     "marker": {"symbol": "cross-thin", "size": 6, "line": {"width": 1, "color": "cyan"}}})
    layout = {"height": 640, "margin": {"l": 60, "r": 20, "t": 20, "b": 50}, "legend": {"font": {"size": 10}},
              "xaxis": {"title": {"text": "east (m)"}}, "yaxis": {"title": {"text": "north (m)"}, "scaleanchor": "x"},
              "images": []}
    if background is not None:
        rgb, (e0, e1, n0, n1) = background
        layout["images"].append({"source": png_data_uri(rgb), "xref": "x", "yref": "y", "x": e0, "y": n1,
                                 "sizex": e1 - e0, "sizey": n1 - n0, "sizing": "stretch", "layer": "below",
                                 "opacity": 0.85})
    return {"data": data, "layout": layout}


def plotly_js() -> str:
    """plotly.js itself, to inline once per page."""
    from plotly.offline import get_plotlyjs

    return get_plotlyjs()


def figure_div(div_id: str, figure: dict) -> str:
    """A ``<div>`` and the script that draws ``figure`` into it (plotly.js must be loaded before)."""
    payload = json.dumps(figure, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")
    return (f'<div id="{div_id}" class="plot"></div>\n<script>(function(){{var f={payload};'
            f'Plotly.newPlot("{div_id}",f.data,f.layout,{json.dumps(PLOTLY_CONFIG)});}})();</script>')
