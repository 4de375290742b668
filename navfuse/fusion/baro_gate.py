"""The barometer's gate: one bad sample (a glitch, a damaged value) never moves the estimate.

Each sample's innovation against the prediction is

    nu = h_baro - (z_pred + h0 + b),   S = P_zz + P_bb + sigma^2

(``z_pred`` the keyframe's predicted ENU height, ``h0`` the frame's origin height, ``b`` the offset's
estimate, ``P_zz`` and ``P_bb`` their variances, ``sigma`` the sample's). A sample with
``nu^2 / S > chi2_1(1 - alpha)`` is left out; a run of them is one ``baro_rejected`` event with its
reason. A barometer that stays off for ``rejoin_s`` has not glitched: the weather, a datum change, or
the estimate's height is what moved. Its offset then starts again where the samples are (``baro_rejoined``),
so it is never locked out.
"""
from __future__ import annotations

import math
from typing import Optional

from navfuse.stats import chi2_threshold


class BaroGate:
    def __init__(self, alpha: float = 1e-4, rejoin_s: float = 10.0):
        self.gate = chi2_threshold(1, alpha)
        self.rejoin_s = rejoin_s
        self.t_first_rejected: Optional[float] = None
        self.rejected = 0

    def judge(self, t: float, nu_m: float, S_m2: float) -> tuple[str, Optional[str]]:
        """``("use" | "reject" | "rejoin", event text or None)`` for a sample at ``t`` with innovation ``nu_m``
        and variance ``S_m2``."""
        nis = nu_m * nu_m / S_m2 if S_m2 > 0 else math.inf
        if nis <= self.gate:
            self.t_first_rejected = None
            return "use", None
        self.rejected += 1
        if self.t_first_rejected is None:
            self.t_first_rejected = t
            return "reject", (f"barometer left out from {t:.1f} s: {nu_m:+.1f} m off the predicted height "
                              f"(NIS {nis:.0f} > {self.gate:.1f})")
        if t - self.t_first_rejected >= self.rejoin_s:
            self.t_first_rejected = None
            return "rejoin", (f"barometer {nu_m:+.1f} m off the estimate for {self.rejoin_s:g} s: not a glitch; "
                              f"its offset starts again there")
        return "reject", None
