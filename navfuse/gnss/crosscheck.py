"""Which camera stream may speak against the GNSS: trust earned from its own consistency.

A camera fix that disagrees with the GNSS does not say which of the two is
wrong. Alone, neither may convict the other; the IMU between the frames
decides. While the GNSS is trusted the prediction is held by it, so a camera
stream's *offset* from the prediction at each fix,

    o_k = p_fix,k - p_pred(t_k)                      (ENU, horizontal),

is noise about zero for an honest pair, and a smooth function of time while a
carry-off pulls the estimate (the GNSS's offset grows at its rate, the IMU feels
no jump). A registration that lands in the wrong place (a wrong map, a wrong
match) makes ``o`` *jump*. The continuity test extrapolates the last offset
linearly from an earlier one ``j`` (one offset alone: held) and gates the newest,

    nu = o_k - o_hat(t_k),   S = C_k + (1 + r)^2 C_{k-1} + r^2 C_j,
    r = (t_k - t_{k-1}) / (t_{k-1} - t_j),   C = R_fix + P_pred,

``nu^T S^-1 nu > chi2_2(1 - alpha)`` being a jump. ``j`` is the latest of the
recent offsets whose baseline is at least the gap being bridged (``r <= 1``),
else the oldest: after a gap of a few seconds (registrations refused over
water, low texture), two offsets half a second apart would multiply their
noise by ``r`` ~ 10 and let a 30 m jump through. The linear extrapolation
cancels a constant velocity error of the prediction, which is what a ramp
gives. A stream is *vouched* once ``vouch_n`` fixes in a row agreed with the
prediction (``o^T C^-1 o <= chi2_2(1 - alpha)``) while the GNSS was trusted and
quiet, and loses it at a jump or after ``window_s`` without a fix (a fault may
have begun unseen). Only a vouched stream is evidence against the GNSS (the
monitor's ``check_fix``) and may overrule the prior; an unvouched one's fixes
that disagree with a trusted GNSS are refused, and a fix that jumps while the
GNSS is trusted is refused too: the stream is the one that disagrees with the
rest.

With the GNSS not trusted, or silent (a denial: the caller says "not trusted"
when its newest fix is old), the prediction rests on the dead reckoning and the
fixes themselves (every fused fix moves it): the offsets are not comparable
across fixes, and the history restarts.

Each vouched stream's fixes also calibrate its covariance: while the GNSS is
trusted and quiet, the offsets that did not jump are samples
``(o, P_pred, R_fix)``, and the scale ``k >= 1`` of ``R_fix`` is the one at
which the 90 % quantile of ``o^T (P_pred + k R_fix)^-1 o`` is chi-square's
(:func:`navfuse.stats.fit_variance_scale`, over the newest
``scale_samples``, from ``min_samples`` on). A front end whose sigmas are too
small (a real camera, a map from another season) is then fused with the
spread it shows against the GNSS, not the one it claims.

The same offsets say how long a stream's error lasts: consecutive
registrations on one stretch of map share it (measured on the simulated
flights: lag-1 correlation 0.95 at 1 Hz over farmland). Their correlation time
``T = tau dt`` (``tau`` the integrated autocorrelation of the offsets,
:func:`navfuse.stats.integrated_autocorrelation`, ``dt`` their median spacing)
sets each fused fix's ``fusion_scale = T / (t - t_previous fused)``, at least
1: the factor carries the information of the independent fixes the stream
really gives, while the gates and the NIS keep the one fix's covariance. The
offsets also hold the GNSS's own slow wander, so ``T`` errs long: honest
rather than tight.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Optional

import numpy as np

from navfuse.stats import chi2_threshold, fit_variance_scale, integrated_autocorrelation
from navfuse.stats import nis as nis_of


HISTORY_N = 8  # recent offsets kept per stream: the baselines the continuity test can choose from


@dataclass
class CrossCheckConfig:
    alpha: float = 1e-4  # false-alarm probability of the agreement and continuity gates, per fix
    vouch_n: int = 3  # agreeing fixes in a row that vouch for a stream
    window_s: float = 20.0  # offsets older than this are not extrapolated; a gap this long unvouches
    scale_samples: int = 60  # the covariance scale: over this many of the newest samples ...
    min_samples: int = 8  # ... once there are this many
    k_max: float = 100.0
    corr_min_samples: int = 20  # offsets before the correlation time is measured
    max_fusion_scale: float = 30.0


@dataclass
class Verdict:
    """What the cross-check says of one fix: ``jump`` (refuse it), ``vouched`` (it may speak against the GNSS)."""

    jump: bool
    vouched: bool
    nis_continuity: Optional[float]
    nis_agreement: float


def extrapolated(ts: list, offsets: list, covs: list, t: float) -> tuple[np.ndarray, np.ndarray]:
    """``(o_hat, C_hat)``: the offset at ``t`` from the last one and the earlier one of the module docstring
    (the last one alone: held), its covariance; ``ts`` ascending."""
    gap = t - ts[-1]
    j = next((i for i in range(len(ts) - 2, -1, -1) if ts[-1] - ts[i] >= gap), 0)
    if len(ts) < 2 or ts[-1] - ts[j] < 1e-3:
        return np.asarray(offsets[-1]), np.asarray(covs[-1])
    r = gap / (ts[-1] - ts[j])
    o_hat = offsets[-1] + r * (offsets[-1] - offsets[j])
    return o_hat, (1 + r) ** 2 * covs[-1] + r ** 2 * covs[j]


class CameraTrust:
    """Per camera source, the offsets of its fixes from a GNSS-held prediction and whether it is vouched."""

    def __init__(self, cfg: Optional[CrossCheckConfig] = None):
        self.cfg = cfg or CrossCheckConfig()
        self.gate = chi2_threshold(2, self.cfg.alpha)
        self._hist: dict = {}  # source -> deque of (t, offset 2, C 2x2)
        self._vouched: dict = {}
        self._agree: dict = {}
        self._t_last: dict = {}
        self._samples: dict = {}  # source -> deque of (o, P_pred, R_fix, 0)
        self.scales: dict = {}  # source -> the covariance scale of its fixes
        self.corr_s: dict = {}  # source -> the correlation time of its fixes' error (s)
        self._t_fused: dict = {}
        self.events: list = []  # (t, kind, detail)

    def scale(self, source: str) -> float:
        """The covariance scale of ``source``'s fixes (module docstring); 1 until calibrated."""
        return self.scales.get(source, 1.0)

    def fusion_scale(self, source: str, t: float) -> float:
        """The covariance factor of ``source``'s fix fused at ``t`` (module docstring); records ``t`` as its last."""
        last, self._t_fused[source] = self._t_fused.get(source), t
        T = self.corr_s.get(source, 0.0)
        if last is None or not T or t - last <= 0:
            return 1.0
        return float(min(max(T / (t - last), 1.0), self.cfg.max_fusion_scale))

    def vouched(self, source: str, t: float) -> bool:
        """Vouched, and heard from within ``window_s`` of ``t``."""
        return self._vouched.get(source, False) and t - self._t_last.get(source, -np.inf) <= self.cfg.window_s

    def judge(self, t: float, source: str, p_fix_en: np.ndarray, R_fix_en: np.ndarray, p_pred_en: np.ndarray,
              P_pred_en: np.ndarray, gnss_trusted: bool, gnss_quiet: bool) -> Verdict:
        """One fix (horizontal ENU position and covariance) against the prediction at its time."""
        o = np.asarray(p_fix_en, float)[:2] - np.asarray(p_pred_en, float)[:2]
        C = self.scale(source) * np.asarray(R_fix_en, float)[:2, :2] + np.asarray(P_pred_en, float)[:2, :2]
        nis_a = nis_of(o, C)
        hist = self._hist.setdefault(source, deque(maxlen=HISTORY_N))
        if t - self._t_last.get(source, -np.inf) > self.cfg.window_s:  # unheard for long: start again
            self._vouched[source], self._agree[source] = False, 0
            hist.clear()
        self._t_last[source] = t
        if not gnss_trusted or not np.isfinite(nis_a):
            hist.clear()
            self._agree[source] = 0
            return Verdict(False, self.vouched(source, t), None, nis_a)
        nis_c = None
        if hist:
            o_hat, C_hat = extrapolated([h[0] for h in hist], [h[1] for h in hist], [h[2] for h in hist], t)
            nis_c = nis_of(o - o_hat, C + C_hat)
        jump = nis_c is not None and nis_c > self.gate
        hist.append((t, o, C))
        if jump:
            hist.clear()
            hist.append((t, o, C))
            self._agree[source] = 0
            if self._vouched.get(source):
                self.events.append((t, "camera_unvouched", f"{source} fixes jumped {np.linalg.norm(o):.1f} m "
                                                           f"off the prediction (continuity NIS {nis_c:.0f}): "
                                                           f"not evidence against the GNSS until they agree again"))
            self._vouched[source] = False
        elif gnss_quiet:
            if self._vouched.get(source):
                self._calibrate(t, source, o, np.asarray(P_pred_en, float)[:2, :2],
                                np.asarray(R_fix_en, float)[:2, :2])
            if nis_a <= self.gate:
                self._agree[source] = self._agree.get(source, 0) + 1
                if not self._vouched.get(source) and self._agree[source] >= self.cfg.vouch_n:
                    self._vouched[source] = True
                    self.events.append((t, "camera_vouched", f"{source} fixes agree with the trusted GNSS "
                                                             f"({self._agree[source]} in a row)"))
            else:
                self._agree[source] = 0
        return Verdict(jump, self.vouched(source, t), nis_c, nis_a)

    def _calibrate(self, t: float, source: str, o, P_pred, R_fix) -> None:
        samples = self._samples.setdefault(source, deque(maxlen=self.cfg.scale_samples))
        samples.append((o, P_pred, R_fix, np.zeros((2, 2)), t))
        self._correlation(t, source, samples)
        if len(samples) < self.cfg.min_samples:
            return
        k = fit_variance_scale([s[:4] for s in samples], dof=2, k_max=self.cfg.k_max)
        old = self.scales.get(source, 1.0)
        if max(k, old) / min(k, old) >= 1.25:
            self.events.append((t, "camera_noise_calibrated", f"{source} fixes' covariance x{k:.2f} (was x{old:.2f}): "
                                                              f"the 90 % quantile of their NIS against the trusted "
                                                              f"GNSS over {len(samples)} fixes is chi-square's"))
        self.scales[source] = k

    def _correlation(self, t: float, source: str, samples) -> None:
        if len(samples) < self.cfg.corr_min_samples:
            return
        ts = np.array([s[4] for s in samples])
        T = integrated_autocorrelation(np.array([s[0] for s in samples])) * float(np.median(np.diff(ts)))
        old = self.corr_s.get(source)
        if old is None or max(T, old) / max(min(T, old), 1e-9) >= 1.25:
            self.events.append((t, "camera_noise_calibrated", f"{source} fixes' error lasts {T:.1f} s (was "
                                                              f"{'-' if old is None else f'{old:.1f}'} s): their "
                                                              f"offsets from the trusted GNSS over {len(samples)} "
                                                              f"fixes; consecutive fixes are fused as that many "
                                                              f"seconds' worth of one"))
        self.corr_s[source] = T
