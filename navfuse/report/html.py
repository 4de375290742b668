"""One self-contained HTML page (images and plotly.js embedded, no CDN, nothing fetched) from the report's figures
and numbers."""
from __future__ import annotations

import base64
import html

from navfuse.report.interactive import figure_div


def _img(png: bytes, alt: str) -> str:
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{base64.b64encode(png).decode()}">'


def _fmt(x) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.2f}"
    return html.escape(str(x))


def page(title: str, reference: str, rows: list[dict], columns: list[tuple[str, str]], figures: list[tuple],
         notes: list[str], warnings: list[str] = (), interactive: list[tuple] = (), script: str = "") -> str:
    """``rows``: one dict per run; ``columns``: (key, heading); ``figures``: (caption, png bytes);
    ``warnings``: shown first; ``interactive``: (caption, div id, plotly figure), drawn by ``script`` (plotly.js)."""
    head = "".join(f"<th>{html.escape(h)}</th>" for _, h in columns)
    body = "".join("<tr>" + "".join(f"<td>{_fmt(r.get(k))}</td>" for k, _ in columns) + "</tr>" for r in rows)
    figs = "".join(f"<figure>{_img(png, cap)}<figcaption>{html.escape(cap)}</figcaption></figure>"
                   for cap, png in figures)
    note = "".join(f"<li>{html.escape(n)}</li>" for n in notes)
    warn = ("<div class=\"warn\"><b>Warnings</b><ul>" + "".join(f"<li>{html.escape(w)}</li>" for w in warnings)
            + "</ul></div>") if warnings else ""
    plots = "".join(f"<figure>{figure_div(div, fig)}<figcaption>{html.escape(cap)}</figcaption></figure>"
                    for cap, div, fig in interactive)
    js = f"<script>{script}</script>" if interactive else ""
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>
body {{ font-family: sans-serif; margin: 1.5em; max-width: 1100px; color: #222; }}
table {{ border-collapse: collapse; margin: 1em 0; }}
td, th {{ border: 1px solid #ccc; padding: 4px 8px; text-align: right; }}
th {{ background: #f0f0f0; }} td:first-child, th:first-child {{ text-align: left; }}
figure {{ margin: 1em 0; }} img {{ max-width: 100%; }} figcaption {{ color: #555; font-size: 90%; }}
.ref {{ background: #fff6d5; padding: 0.5em; border-left: 4px solid #e0b000; }}
.warn {{ background: #fde2e2; padding: 0.5em; border-left: 4px solid #c00000; }}
.plot {{ width: 100%; }}
</style>{js}</head><body>
<h1>{html.escape(title)}</h1>
{warn}
<p class="ref">Reference: {html.escape(reference)}</p>
<table><tr>{head}</tr>{body}</table>
<ul>{note}</ul>
{plots}
{figs}
</body></html>
"""
