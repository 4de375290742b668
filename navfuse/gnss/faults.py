"""The faults an integrity episode remembers, and how a later fix is judged against them.

:mod:`navfuse.gnss.integrity`'s module doc ("Jumps", "Ramps") states the tests; this module holds what they
remember (:class:`Fault`) and the judgement (:class:`FaultJudgement`, a part of
:class:`~navfuse.gnss.integrity.IntegrityMonitor`: it reads the monitor's ``faults``, ``track``,
``step_from``, ``cfg`` and ``gate``).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from navfuse.gnss.motion import STALE_M, track_at
from navfuse.gnss.ramp import step_off_line_nis
from navfuse.stats import nis as nis_of


@dataclass(frozen=True)
class Fault:
    """What opened an episode, kept to judge the fixes after it: does it explain them better than no fault?

    ``jump``: the GNSS moved by ``offset_en`` at once (a step); its innovation stays that offset.
    ``lag``: the fix is where the vehicle was ``lag_s`` ago (meaconing); its innovation at ``t`` is
    ``p_track(t - lag_s) - p_pred(t)``, from the estimator's own recent track.
    ``ramp``: the GNSS is carried off at ``rate_enps`` (m/s); its innovation is
    ``offset_en + rate_enps (t - t_ref)``, the line fitted to the episode's first fixes (:mod:`navfuse.gnss.ramp`).
    ``hold``: the fix stays at ``fix_en``, the fix that opened the episode (a frozen receiver); its
    innovation is ``fix_en - p_pred(t)``. It is evidence only once the prediction has moved away from
    where it was at the opening, ``pred_en``, by more than the gate (a vehicle at rest holds still too).
    """

    kind: str
    offset_en: Optional[np.ndarray] = None
    lag_s: float = 0.0
    fix_en: Optional[np.ndarray] = None
    pred_en: Optional[np.ndarray] = None
    rate_enps: Optional[np.ndarray] = None
    t_ref: float = 0.0

    def describe(self) -> str:
        return {"jump": lambda: f"the jump of {np.hypot(*self.offset_en):.1f} m",
                "lag": lambda: f"a lag of {self.lag_s:.2f} s (meaconing)",
                "ramp": lambda: f"a carry-off at {np.hypot(*self.rate_enps):.2f} m/s",
                "hold": lambda: "the fix held where it was (a frozen receiver)"}[self.kind]()


class FaultJudgement:
    """The monitor's judgement of a fix against the faults its episode remembers (module doc)."""

    def _fault_nu(self, f: Fault, t: float, p_pred_en: Optional[np.ndarray]) -> Optional[np.ndarray]:
        """The innovation fault ``f`` predicts for a fix at ``t``; None when the track does not reach back."""
        if f.kind == "jump":
            return f.offset_en
        if f.kind == "ramp":
            return f.offset_en + f.rate_enps * (t - f.t_ref)
        if f.kind == "hold":
            return None if p_pred_en is None else f.fix_en - p_pred_en
        past = track_at(self.track, t - f.lag_s) if p_pred_en is not None else None
        return None if past is None else past - p_pred_en

    def _persisting(self, t: float, nu: np.ndarray, S: np.ndarray, nis: float, p_pred_en: Optional[np.ndarray],
                    sigma_h_m: float, P_vel_en: Optional[np.ndarray] = None) -> Optional[Fault]:
        """The remembered fault that explains this fix at least as well as no fault does, if any; or a ramp the
        fixes go on along (module doc, "Ramps": :meth:`_ramp_step`), however well no fault explains it.

        A hold persists outright while the receiver repeats the opening fix (to ``STALE_M``) and the estimate has
        moved more than the fixes' own noise since (``3 sqrt(2) sigma_h``): a repetition is no noise, and
        waiting for the displacement to pass the gate against a dead reckoning's growing covariance would let a
        slow vehicle's frozen receiver back in.

        Faults that explain it worse than the best one by more than the gate are forgotten (a ramp also when it
        misses the fix by more than the gate): they were the wrong reading of the opening (a freeze first looks like a lag of one second, then like none).
        A fault whose innovation cannot be formed here (the track does not reach back) persists.
        """
        repeating = next((f for f in self.faults if f.kind == "hold" and p_pred_en is not None
                          and np.hypot(*(p_pred_en + nu - f.fix_en)) < STALE_M
                          and np.hypot(*(p_pred_en - f.pred_en)) > 3.0 * np.sqrt(2.0) * sigma_h_m), None)
        unjudged, untold, scored, followed = [], [], [], None
        for f in self.faults:
            if f.kind == "hold" and f is not repeating and (p_pred_en is None
                                                            or nis_of(p_pred_en - f.pred_en, S) <= self.gate):
                untold.append(f)  # the vehicle has not moved enough since the opening to tell a hold from none
                continue
            j = self._fault_nu(f, t, p_pred_en)
            step = self._ramp_step(f, t, nu, j, sigma_h_m, P_vel_en) if f.kind == "ramp" and j is not None else None
            if j is None:
                unjudged.append(f)
            elif step is not None and step[1] < step[0]:
                continue  # the fixes jumped back off the line: the carry-off ended
            else:
                scored.append((f, nis_of(nu - j, S)))
                followed = f if step is not None and step[0] <= self.gate else followed
        # A ramp is a line extrapolated: once it misses a fix by more than the gate it is no explanation (a dead
        # reckoning diverging against an overconfident velocity covariance first looked like one, then curves away).
        scored = [(f, n) for f, n in scored if f.kind != "ramp" or n <= self.gate]
        best = min((n for _, n in scored), default=None)
        self.faults = tuple(unjudged + untold + [f for f, n in scored if n <= best + self.gate])
        if repeating is not None and repeating in self.faults:
            return repeating
        if followed is not None and followed in self.faults:
            return followed
        if unjudged:
            return unjudged[0]
        return next((f for f, n in scored if n == best), None) if best is not None and best <= nis else None

    def _ramp_step(self, f: Fault, t: float, nu: np.ndarray, j: np.ndarray, sigma_h_m: float,
                   P_vel_en: Optional[np.ndarray]) -> Optional[tuple]:
        """This fix's step off ramp ``f`` (line ``j`` now) since the fix before (ramp.py); None where untold."""
        if self.step_from is None or P_vel_en is None:
            return None
        return step_off_line_nis(f.rate_enps, j, nu, self.step_from[1], t - self.step_from[0], sigma_h_m, P_vel_en)

    def _open_faults(self, t: float, nu: np.ndarray, S: np.ndarray, p_pred_en: Optional[np.ndarray],
                     jump: bool) -> tuple:
        """The faults an episode opens with: a hold (with the prediction); for a jump, the jump itself and the lag
        that best explains the fix, if one does."""
        faults = [] if p_pred_en is None else [Fault("hold", fix_en=p_pred_en + nu, pred_en=p_pred_en.copy())]
        if not jump:
            return tuple(faults)
        faults.append(Fault("jump", nu.copy()))
        c = self.cfg
        if p_pred_en is not None:
            best = None
            for lag in np.arange(c.lag_min_s, c.lag_max_s + 1e-9, c.track_dt_s / 2):
                f = Fault("lag", lag_s=round(float(lag), 3))
                j = self._fault_nu(f, t, p_pred_en)
                if j is not None:
                    n = nis_of(nu - j, S)
                    if best is None or n < best[0]:
                        best = (n, f)
            if best is not None and best[0] <= self.gate:
                faults.append(best[1])
        return tuple(faults)
