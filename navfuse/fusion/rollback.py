"""Undoing a carry-off's pull: what the GNSS monitor confirmed had been fused is taken back out.

A carry-off caught by the CUSUM, or by the gate only after some fixes, has
been fused for those fixes (a 10 Hz receiver whose velocity follows the fake
track pulls the estimate within a second). When it is confirmed, the pull is
undone, in this order:

1. **Retraction** (:meth:`navfuse.fusion.keyframes.Keyframes.retract`): the
   GNSS factors fused since ``ROLLBACK_MARGIN_S`` before the newest clean fix
   are taken out of the smoother, where none of them is marginalised yet. What
   is left is exactly the smoother's own dead reckoning from before the doubt,
   with every other factor it holds (the IMU's, the barometer's, a car's
   non-holonomic prior) and the marginal covariance of that: the same
   estimate as if those fixes had never come (tests/test_navigator.py). The
   episode's innovations stay the monitor's (they were taken against a
   prediction that took in nothing after the doubt but what is now gone), so a
   carry-off it had begun to fit is still remembered by its rate.
2. **A dead-reckoning probe** (:meth:`navfuse.fusion.noise_fit.NoiseFit.rollback`),
   where the doubt is older than the smoother's lag: the smoother restarts from
   the IMU-only dead reckoning of a probe started before the doubt, if there is
   one no older than ``ROLLBACK_MAX_AGE_S`` before it (unless the CUSUM caught
   a slow pull) and no further from the estimate than the GNSS pulled it
   (:func:`rollback_plausible`); ``rollback_refused`` says why not otherwise.

Measured against the probe alone (docs/BENCHMARKS.md, issue 20): KITTI's
2 m/s carry-off, caught at its first fix with nothing of it fused, had been
rolled back to a pure-IMU probe whose covariance (3.2 m a second later, where
the smoother with the car's prior holds 10 m over 60 s) soon covered the ramp,
and it was followed to 240 m; retracted, the smoother keeps its own dead
reckoning and the ramp its memory: 33.8 m, the DR bound 34.8.
"""
from __future__ import annotations

from typing import Callable, Optional

import numpy as np

from navfuse.types import NavSolution

ROLLBACK_MARGIN_S = 1.0  # a rejected GNSS's last clean fix may already carry the spoofer's velocity
ROLLBACK_MAX_AGE_S = 4.0  # a gate-caught carry-off rolls back to a probe at most this much older (two probes)


def rollback_plausible(p_rb_enu, P_rb_h, p_est_enu, P_est_h, pull_m: float) -> bool:
    """Whether a rollback's position is one the spoofer's pull explains: the horizontal distance from the
    current estimate is at most the pull (``pull_m``, how far the GNSS was off when confirmed: the estimate
    moved towards it by less) plus three sigma of the two positions' combined covariance,

        |p_rb - p_est| <= pull + 3 sqrt(lambda_max(P_rb + P_est)).

    A dead reckoning from the IMU alone that is further off is the IMU's error, not the spoofer's undone
    (the px4log's: 10 m/s off after 2.8 s, where the smoother's own dead reckoning, with the barometer and the
    magnetometer, held).
    """
    d = np.asarray(p_rb_enu, float)[:2] - np.asarray(p_est_enu, float)[:2]
    lam = float(np.linalg.eigvalsh(np.asarray(P_rb_h, float) + np.asarray(P_est_h, float)).max())
    return bool(np.hypot(*d) <= pull_m + 3.0 * np.sqrt(max(lam, 0.0)))


def _usable_rollback(fit, monitor, est: Optional[NavSolution]) -> tuple[Optional[tuple], str]:
    """The dead reckoning a carry-off the monitor confirmed rolls back to (module doc, 2.): the newest
    probe from before the GNSS was first in doubt, or None and why not ("" where there is no probe at all).
    Caught by the gate, the pull was short, so a probe from much longer before it (none starts at rest) would be
    the IMU's alone over that long; and one further from the estimate than the pull is the IMU's error."""
    t_before = monitor.t_clean - ROLLBACK_MARGIN_S
    rb = fit.rollback(t_before)
    if rb is None:
        return None, ""
    if not monitor.crept and t_before - rb[2] > ROLLBACK_MAX_AGE_S:
        return None, (f"the newest dead reckoning from before the doubt started {t_before - rb[2]:.1f} s before it: "
                      f"the IMU alone over that long is not trusted")
    state, P9, t0 = rb
    pull_m = float(np.hypot(*monitor.episode[-1][1])) if monitor.episode else None  # the confirming fix's offset
    if est is not None and pull_m is not None and not rollback_plausible(
            np.asarray(state.position()), P9[3:5, 3:5], est.p_enu, est.covariance[3:5, 3:5], pull_m):
        return None, (f"the dead reckoning of {t0:.1f} s is further from the estimate than the GNSS pulled it: "
                      f"the IMU alone is not trusted")
    return rb, ""


def undo_pull(t: float, graph, fit, monitor, est: Optional[NavSolution], event: Callable) -> bool:
    """Undo what a carry-off the monitor just confirmed had pulled (module doc): retract the GNSS's factors since
    before the doubt, else restart from a probe's dead reckoning; False where neither could be done. ``graph`` the
    :class:`~navfuse.fusion.keyframes.Keyframes`, ``fit`` the :class:`~navfuse.fusion.noise_fit.NoiseFit`,
    ``monitor`` the :class:`~navfuse.gnss.integrity.IntegrityMonitor`, ``est`` the estimate now, ``event`` the
    Navigator's ``(t, kind, detail)``."""
    t_from = monitor.t_clean - ROLLBACK_MARGIN_S
    n = graph.retract(t_from)
    if n is not None:
        event(t, "gnss_retracted", f"GNSS rejected: its {n} fixes fused since {t_from:.1f} s taken out of the "
                                   f"smoother, which dead-reckons from there with all its other factors")
        monitor.estimate_restarted(keep_episode=True)
        return True
    rollback, refused = _usable_rollback(fit, monitor, est)
    if refused:
        event(t, "rollback_refused", refused)
    if rollback is None:
        return False
    graph.restart(t, f"GNSS rejected: restarting from the dead reckoning of {rollback[2]:.1f} s, before the GNSS "
                     f"was first in doubt", keep_attitude_bias=True, rollback=rollback[:2])
    monitor.estimate_restarted()
    return True
