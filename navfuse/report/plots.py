"""The report's static figures (matplotlib, Agg): each function draws one figure and returns PNG bytes. The time
plots and the map are interactive (:mod:`navfuse.report.interactive`)."""
from __future__ import annotations

import io

import numpy as np


def _fig(w=8.0, h=4.0):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(figsize=(w, h), dpi=100)


def _png(fig) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def cdf_png(series: list) -> bytes:
    """Empirical CDF of the horizontal error per series ``(name, e_h)``."""
    fig, ax = _fig(6.0, 4.0)
    for name, e in series:
        e = np.sort(np.asarray(e)[np.isfinite(e)])
        if len(e):
            ax.plot(e, np.arange(1, len(e) + 1) / len(e), label=name)
    ax.set_xscale("log")
    ax.set_xlabel("horizontal error (m)")
    ax.set_ylabel("fraction of time")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    return _png(fig)


def timeline_png(events: list, t0: float, t1: float) -> bytes:
    """Events as a timeline, one row per kind."""
    kinds = sorted({e["kind"] for e in events})
    fig, ax = _fig(8.0, max(1.5, 0.35 * len(kinds) + 0.8))
    for i, k in enumerate(kinds):
        ts = [e["t"] for e in events if e["kind"] == k]
        ax.plot(ts, [i] * len(ts), "|", ms=12)
    ax.set_yticks(range(len(kinds)), kinds, fontsize=8)
    ax.set_xlim(t0, t1)
    ax.set_xlabel("time (s)")
    ax.grid(alpha=0.3, axis="x")
    return _png(fig)
