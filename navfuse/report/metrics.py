"""Navigation accuracy metrics: pure functions on arrays (no files, no plots).

Conventions: positions ``(N, 3)`` in one local ENU frame (m), times ``(N,)`` s,
covariances ``(N, 3, 3)`` of the ENU position. Errors are *absolute*: estimate
minus reference, no alignment, because a navigation system must be right in
the world. :func:`umeyama` alignment exists only to compare with tools (evo)
that align by default.

* horizontal / vertical error: ``e_h = |(p - p_ref)_EN|``, ``e_v = |(p - p_ref)_U|``;
* CEP_q: the q-quantile of ``e_h`` (CEP50, CEP95);
* ATE RMSE: ``sqrt(mean |p - p_ref|^2)`` (3-D), after an optional alignment;
* RPE over a time step ``d``: ``|(p(t+d) - p(t)) - (p_ref(t+d) - p_ref(t))|``;
* NEES: ``e^T P^-1 e`` per sample, chi-square(3) when honest; its *coverage* is
  the fraction below the chi-square quantile (0.99 -> should be ~99 %);
* error against time since the last trusted absolute fix: the GPS-denied drift curve;
* yaw error: ``wrap(yaw - yaw_ref)`` in (-180, 180] deg, the reference interpolated on its unwrapped angle.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from navfuse.stats import chi2_quantile


def interp_positions(t_src: np.ndarray, p_src: np.ndarray, t_query: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``p_src`` at ``t_query``; NaN outside ``t_src``'s span."""
    t_src = np.asarray(t_src, dtype=float)
    p_src = np.asarray(p_src, dtype=float)
    t_query = np.asarray(t_query, dtype=float)
    out = np.stack([np.interp(t_query, t_src, p_src[:, i]) for i in range(p_src.shape[1])], axis=1)
    out[(t_query < t_src[0]) | (t_query > t_src[-1])] = np.nan
    return out


def split_errors(p_est: np.ndarray, p_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(e_h, e_v)``: horizontal and vertical absolute errors."""
    d = np.asarray(p_est, dtype=float) - np.asarray(p_ref, dtype=float)
    return np.hypot(d[:, 0], d[:, 1]), np.abs(d[:, 2])


def percentile_summary(e: np.ndarray) -> dict:
    """RMSE, CEP50, CEP95 and max of an error series (NaNs ignored)."""
    e = np.asarray(e, dtype=float)
    e = e[np.isfinite(e)]
    if not len(e):
        return {"n": 0}
    return {"n": int(len(e)), "rmse": float(np.sqrt(np.mean(e**2))), "cep50": float(np.percentile(e, 50)),
            "cep95": float(np.percentile(e, 95)), "max": float(e.max())}


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = False) -> tuple[np.ndarray, np.ndarray, float]:
    """``(R, t, s)`` minimising ``sum |dst - (s R src + t)|^2`` (Umeyama 1991), det R = +1."""
    src = np.asarray(src, dtype=float)
    dst = np.asarray(dst, dtype=float)
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / len(src)
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    s = float(np.trace(np.diag(D) @ S) / np.mean(np.sum(xs**2, axis=1))) if with_scale else 1.0
    t = mu_d - s * R @ mu_s
    return R, t, s


def ate_rmse(p_est: np.ndarray, p_ref: np.ndarray, align: Optional[str] = None) -> float:
    """3-D absolute trajectory error RMSE; ``align`` None, ``"se3"`` or ``"sim3"``."""
    p_est = np.asarray(p_est, dtype=float)
    if align in ("se3", "sim3"):
        R, t, s = umeyama(p_est, p_ref, with_scale=(align == "sim3"))
        p_est = (s * (R @ p_est.T)).T + t
    d = p_est - np.asarray(p_ref, dtype=float)
    return float(np.sqrt(np.mean(np.sum(d**2, axis=1))))


def rpe_translation(t: np.ndarray, p_est: np.ndarray, p_ref: np.ndarray, delta_s: float) -> np.ndarray:
    """Relative translation error over ``delta_s`` for each sample that has a partner ``delta_s`` later."""
    t = np.asarray(t, dtype=float)
    j = np.searchsorted(t, t + delta_s - 1e-9)
    ok = j < len(t)
    i, j = np.nonzero(ok)[0], j[ok]
    d = (p_est[j] - p_est[i]) - (p_ref[j] - p_ref[i])
    return np.linalg.norm(d, axis=1)


def nees(err: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """``e^T P^-1 e`` for each sample (``err (N, 3)``, ``cov (N, 3, 3)``)."""
    err = np.asarray(err, dtype=float)
    return np.einsum("ni,ni->n", err, np.linalg.solve(np.asarray(cov, dtype=float), err[:, :, None])[:, :, 0])


def nees_coverage(nees_values: np.ndarray, q: float = 0.99) -> float:
    """Fraction of samples below the chi-square(3) ``q`` quantile (honest covariance: about ``q``)."""
    v = np.asarray(nees_values, dtype=float)
    v = v[np.isfinite(v)]
    return float(np.mean(v < chi2_quantile(3, q))) if len(v) else float("nan")


def time_since_last_fix(t: np.ndarray, fix_times: np.ndarray) -> np.ndarray:
    """Seconds from each ``t`` back to the latest fix at or before it (inf before the first)."""
    fix_times = np.sort(np.asarray(fix_times, dtype=float))
    k = np.searchsorted(fix_times, t, side="right") - 1
    out = np.full(len(t), np.inf)
    ok = k >= 0
    out[ok] = np.asarray(t, dtype=float)[ok] - fix_times[k[ok]]
    return out


def error_vs_time_since_fix(t: np.ndarray, e: np.ndarray, fix_times: np.ndarray,
                            edges_s=(0, 1, 2, 5, 10, 20, 30, 60, 120, 300)) -> list[dict]:
    """The drift curve: error statistics per bin of time since the last trusted absolute fix."""
    age = time_since_last_fix(t, fix_times)
    out = []
    for lo, hi in zip(edges_s[:-1], edges_s[1:]):
        sel = (age >= lo) & (age < hi) & np.isfinite(e)
        if sel.any():
            out.append({"from_s": lo, "to_s": hi, **percentile_summary(np.asarray(e)[sel])})
    return out


def write_tum(path, t: np.ndarray, p_enu: np.ndarray, q_wxyz: Optional[np.ndarray] = None) -> None:
    """TUM trajectory format (``t x y z qx qy qz qw``) for evo; identity attitude when none is given."""
    p_enu = np.asarray(p_enu, dtype=float)
    q = np.tile([1.0, 0.0, 0.0, 0.0], (len(p_enu), 1)) if q_wxyz is None else np.asarray(q_wxyz, dtype=float)
    with open(path, "w") as f:
        for ti, p, qi in zip(t, p_enu, q):
            f.write(f"{ti:.6f} {p[0]:.6f} {p[1]:.6f} {p[2]:.6f} {qi[1]:.9f} {qi[2]:.9f} {qi[3]:.9f} {qi[0]:.9f}\n")


ALARM_KINDS = ("spoof_suspected", "spoof_confirmed")


def integrity_figures(windows: list, events: list, t: np.ndarray, e_h: np.ndarray, recover_m: float = 5.0,
                      hold_s: float = 5.0, grace_s: float = 10.0) -> dict:
    """Detection delay, false alarms and time to recover for attack windows.

    Per window ``[start, end)``: the delay from ``start`` to the first
    ``spoof_suspected`` and to the first ``spoof_confirmed`` event inside it
    (None if never); the largest horizontal error ``e_h`` in it, and the last
    one in the 30 s after its end; the time from ``end`` until the error
    (at times ``t``) is below ``recover_m`` and stays there for ``hold_s``
    (0 if it never left; None if it never comes back). False alarms: alarm
    events outside every window and its ``grace_s`` after the end.
    """
    out = []
    for w in windows:
        s, e = w["start_t"], w["end_t"]
        inside = [ev for ev in events if s <= ev["t"] < e]
        first = {k: next((ev["t"] - s for ev in inside if ev["kind"] == k), None) for k in ALARM_KINDS}
        after = t >= e
        rec = None
        if after.any():
            ta, ea = t[after], e_h[after]
            bad = ea > recover_m
            if not bad.any():
                rec = 0.0
            else:
                for i in range(len(ta)):
                    good = (ta >= ta[i]) & (ta < ta[i] + hold_s)
                    if ta[-1] - ta[i] >= hold_s and not bad[good].any():
                        rec = float(ta[i] - e)
                        break
        in_w, after30 = (t >= s) & (t < e), (t >= e) & (t < e + 30.0)
        out.append({"spec": w.get("spec"), "suspected_after_s": first["spoof_suspected"],
                    "confirmed_after_s": first["spoof_confirmed"], "recovered_after_end_s": rec,
                    "max_error_in_window_m": float(e_h[in_w].max()) if in_w.any() else None,
                    "error_30s_after_end_m": float(e_h[after30][-1]) if after30.any() else None})
    def covered(x):
        return any(w["start_t"] <= x < w["end_t"] + grace_s for w in windows)
    false_alarms = [ev for ev in events if ev["kind"] in ALARM_KINDS and not covered(ev["t"])]
    return {"windows": out, "false_alarms": len(false_alarms),
            "false_alarm_times": [round(ev["t"], 3) for ev in false_alarms]}


def fix_figures(accepted: np.ndarray, err_h: np.ndarray) -> dict:
    """Availability of a front end's fixes and the horizontal error of those accepted (NaN-free ``err_h``)."""
    n = len(accepted)
    ok = accepted.astype(bool)
    e = err_h[ok & np.isfinite(err_h)]
    return {"frames": int(n), "fixes": int(ok.sum()), "availability": float(ok.mean()) if n else None,
            **({f"h_err_{k}_m": float(v) for k, v in (("median", np.median(e)), ("p90", np.percentile(e, 90)),
                                                     ("max", e.max()))} if len(e) else {})}


def nis_summary(nis: np.ndarray, dof: int, q: float = 0.95) -> dict:
    """Mean NIS (``dof`` when consistent) and the share under the chi-square(``dof``) ``q`` bound."""
    x = np.asarray(nis, float)
    x = x[np.isfinite(x)]
    bound = chi2_quantile(dof, q)
    return {"n": int(len(x)), "dof": int(dof), "mean": float(x.mean()) if len(x) else None,
            "bound": bound, "within": float(np.mean(x <= bound)) if len(x) else None}


def rpe_per_distance(p_est: np.ndarray, p_ref: np.ndarray, delta_m: float) -> np.ndarray:
    """Relative position error over path segments of ``delta_m`` metres of reference travel.

    For each sample ``i``, ``j`` is the first later sample at which the
    reference has travelled ``delta_m`` along its path; the error is
    ``|(p_est[j] - p_est[i]) - (p_ref[j] - p_ref[i])|``.
    """
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p_ref, axis=0), axis=1))])
    j = np.searchsorted(s, s + delta_m)
    ok = j < len(s)
    i = np.nonzero(ok)[0]
    j = j[ok]
    return np.linalg.norm((p_est[j] - p_est[i]) - (p_ref[j] - p_ref[i]), axis=1)


def spoof_detection_timing(events: list, start_t: float, sigma_fix_m: float, rate_mps: float) -> dict:
    """When a ramp spoof was confirmed against when its offset first exceeded 3 sigma of the camera fixes.

    The ramp's offset is ``rate (t - start)``, so it reaches ``3 sigma`` at
    ``start + 3 sigma / rate``; a negative delay means confirmed before that.
    """
    confirmed = [e["t"] for e in events if e["kind"] == "spoof_confirmed"]
    t_3sigma = start_t + 3.0 * sigma_fix_m / rate_mps
    return {"confirmed_t": confirmed[0] if confirmed else None, "offset_3sigma_t": t_3sigma,
            "delay_after_3sigma_s": (confirmed[0] - t_3sigma) if confirmed else None}


def yaw_errors_deg(t: np.ndarray, yaw_rad: np.ndarray, t_ref: np.ndarray, yaw_ref_rad: np.ndarray) -> np.ndarray:
    """``wrap(yaw - yaw_ref(t))`` in degrees at each ``t``; the reference interpolated linearly on its unwrapped
    angle (so across +-180 deg it does not sweep through 0); NaN outside its span."""
    t_ref = np.asarray(t_ref, float)
    ref = np.interp(t, t_ref, np.unwrap(np.asarray(yaw_ref_rad, float)), left=np.nan, right=np.nan)
    d = np.asarray(yaw_rad, float) - ref
    return np.degrees(np.arctan2(np.sin(d), np.cos(d)))
