"""Report figures (matplotlib, Agg): each function draws one figure and returns PNG bytes."""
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


def _shade(ax, windows):
    for w in windows:
        ax.axvspan(w["start_t"], w["end_t"], color="tab:red", alpha=0.12, lw=0)
        ax.text(w["start_t"], ax.get_ylim()[1], " " + w["kind"], va="top", fontsize=8, color="tab:red")


def map_png(tracks: list, windows=(), background=None, fixes=None) -> bytes:
    """East/North of every track (the first is drawn on top); GNSS as received as dots.

    ``background``: ``(rgb, (e_min, e_max, n_min, n_max))``, an orthophoto crop
    in the run's ENU; ``fixes``: (N, 2) ENU of the accepted camera fixes.
    """
    fig, ax = _fig(6.5, 6.0)
    if background is not None:
        rgb, extent = background
        ax.imshow(rgb, extent=extent, origin="upper", alpha=0.85, zorder=0)
    if fixes is not None and len(fixes):
        ax.plot(fixes[:, 0], fixes[:, 1], "+", ms=4, color="tab:cyan", alpha=0.8, label="camera fixes (accepted)",
                zorder=3)
    for tr in reversed(tracks):
        if tr is None:
            continue
        if tr.name.startswith("GNSS"):
            ax.plot(tr.p_enu[:, 0], tr.p_enu[:, 1], ".", ms=3, color="tab:red", alpha=0.35, label=tr.name)
        else:
            ax.plot(tr.p_enu[:, 0], tr.p_enu[:, 1], lw=1.2, label=tr.name)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _png(fig)


def nis_png(sources: dict, windows=()) -> bytes:
    """NIS against time per source ``{name: (t, nis, dof, used)}``, with each chi-square 95 % bound."""
    from scipy.stats import chi2

    fig, ax = _fig()
    for name, (t, nis, dof, used) in sources.items():
        pts, = ax.plot(t, np.maximum(nis, 1e-3), ".", ms=2, alpha=0.6, label=f"{name} NIS ({int(dof[0])} dof)")
        ax.axhline(chi2.ppf(0.95, int(dof[0])), color=pts.get_color(), lw=1, ls="--",
                   label=f"{name} chi-square 95 %")
    ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("normalised innovation squared")
    ax.grid(alpha=0.3)
    _shade(ax, windows)
    ax.legend(fontsize=8)
    return _png(fig)


def error_time_png(series: list, windows=()) -> bytes:
    """Horizontal error against time per series ``(name, t, e_h, sigma3_or_None)``, attack windows shaded."""
    fig, ax = _fig()
    for name, t, e, s3 in series:
        line, = ax.plot(t, e, lw=1.0, label=f"{name}")
        if s3 is not None:
            ax.fill_between(t, 0, s3, color=line.get_color(), alpha=0.15, lw=0, label=f"{name} 3-sigma")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("horizontal error (m)")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    _shade(ax, windows)
    ax.legend(fontsize=8)
    return _png(fig)


def yaw_error_png(series: list, reference: str, windows=()) -> bytes:
    """Yaw error (deg) against time per series ``(name, t, err_deg)`` against ``reference``, windows shaded."""
    fig, ax = _fig(8.0, 3.2)
    for name, t, e in series:
        ax.plot(t, e, lw=1.0, label=name)
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"yaw - {reference} (deg)")
    ax.grid(alpha=0.3)
    _shade(ax, windows)
    ax.legend(fontsize=8)
    return _png(fig)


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
