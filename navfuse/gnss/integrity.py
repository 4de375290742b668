"""GNSS integrity monitoring: is this fix consistent with where the IMU says we are?

Per fix, the horizontal innovation against the estimator's prediction at the
fix time, ``nu = p_gnss - p_pred`` (ENU, 2-D), with covariance
``S = P_pred + R_fix`` (the prediction's position covariance and the fix's
reported accuracy; once the log's clean fixes have shown what of that accuracy
reaches the innovation, the covariance they measured: "Measured S" below),
gives the normalised innovation squared ``NIS = nu^T S^-1 nu``, chi-square
with 2 degrees of freedom when all is well.

Two tests, one state machine:

* a gate: ``NIS > chi2_2(1 - alpha)`` (``alpha = 1e-4``: 18.4) rejects the fix at
  once: a step, a jump back, a meaconing lag;
* a CUSUM for slow carry-off: ``g <- max(0, g + w (NIS - 2 - drift))``, alarm
  when ``g > h``; a ramp that the gate lets through one fix at a time keeps its
  NIS above the chi-square mean and accumulates. ``w = min(1, dt /
  cusum_step_s)``, ``dt`` the time since the fix before: a receiver's error is
  shared by fixes close in time, so evidence is counted per second, not per
  fix (counted per fix, px4_sitl_events.ulg's 10 Hz receiver with 2 m of slow
  error beyond its claim was convicted six times in 20 s; a 1 Hz receiver is
  summed as before). It sums from the time the
  receiver's claimed accuracy has been checked against its own fix-to-fix
  steps (:mod:`navfuse.gnss.accuracy`, which scales the claim where it is
  short; before that the baseline, the claim, is a guess, and a receiver short
  of it by half adds 4 a fix), and once the log's trusted fixes have measured
  their innovations ("Measured S") it reads the NIS against the whole sigma
  over their tail's scale ``k_w >= 1`` (a receiver whose slow error exceeds
  its claim: the estimate, held by the IMU, does not follow all of it). Armed
  only when the split is measured, it was not there for KITTI's 1 m/s
  carry-off from 56 s (the split measured at 59 s, with the carry-off's fixes
  in it): followed, where the CUSUM armed at 10 s had kept them out of the split.

States ``trusted -> suspect -> rejected -> probation -> trusted`` with
hysteresis: one inconsistent fix makes the GNSS *suspect* (not fused);
``confirm_n`` in a row *reject* it (``spoof_confirmed``); ``probation_n``
consistent fixes in a row start *probation*, in which fixes are fused with their
sigma inflated ``probation_inflation`` times, and ``trust_n`` more make it
*trusted* again (``gnss_readmitted``). A gap of ``lost_s`` without fixes is
``gnss_lost``, reported when the gap reaches ``lost_s`` (:meth:`IntegrityMonitor.tick`,
called at every IMU sample) or, failing that, at the next fix. The receiver's
own jamming/spoofing flags count as evidence: a flag "detected" makes a
borderline fix suspect, it does not reject a good one. So does a sudden change
in what the receiver says of itself, for ``quality_memory_s`` after it: its
accuracy (``h_acc``) halved or doubled from one fix to the next, or its
satellite count changed by ``quality_sats_jump`` or more (a spoofer's strong
signals lock more satellites at once; a jammer loses them).

A lone borderline fix (``gate < NIS <= soft_band * gate`` while trusted) is
fused with its sigma scaled by ``sqrt(NIS / gate)``, a Huber weight, instead of
dropped: a turn's model error reaches that band, and two seconds of dead
reckoning in a turn cost more than the fix's excess (KITTI: one such drop
took the clean run's online error from 0.22 to 0.29 m). For the first
``settle_fixes`` fixes after the estimator starts (:meth:`IntegrityMonitor.estimator_started`)
a misfit up to ``jump_factor * gate`` is fused at the fix's own sigma and the
CUSUM does not sum: the start was fitted to the same receiver, so a misfit
there is the new estimate's, not the GNSS's (KITTI with its IMU halved: 2-4 m
off against a 0.4-0.7 m sigma 2 s after the start, a spoof confirmed, the GNSS
out for 15 s and the output gliding 7 m). Down-weighted, such a fix left the
start's own error in place: a ULog aligned at a first fix three times worse
than its claim started 15 m off and came in at 7 m against 3 m with no
monitor. A jump beyond the band is still a jump.

Jumps: an episode opened by ``NIS > jump_factor * gate`` (a step, a meaconing
lag) remembers its innovation ``J``. While rejected, the dead reckoning's
covariance grows and would soon cover the step (a 50 m step passes the gate
against 12 m of sigma); so a fix earns credit only if "no offset" explains it
at least as well as "the jump persists": ``nu^T S^-1 nu < (nu - J)^T S^-1 (nu - J)``.
The jump back at the step's end passes that test at once. A meaconer (a replayed
signal) looks like a jump at its onset too, but its offset follows the
vehicle: the fix is where the vehicle was ``lag`` seconds ago. When the
estimator's own recent track (:meth:`IntegrityMonitor.record`) explains the
opening fix at some lag in ``[lag_min_s, lag_max_s]``, that lag is remembered
as well, and a later fix is credited only if "no offset" explains it at least
as well as each remembered fault: ``p_track(t - lag) - p_pred(t)`` for the lag.
Every episode also remembers "the fix holds" (a frozen receiver), judged once
the prediction has moved away from where it was at the opening. A fault that
explains a fix worse than the best one by more than the gate is forgotten: a
freeze's first stale fix also reads as a one-second lag, and that reading,
kept, would hold out the truth when the receiver thaws.
A jump is read against the receiver's sigma as then known: when the log's own steps show that it delivers more
than was taken at the opening (:mod:`navfuse.gnss.accuracy`, :meth:`IntegrityMonitor.accuracy_rescaled`), an
opening within ``jump_factor`` times the gate of the sigma so scaled (with the prediction's covariance at the
opening) was no jump, and the jump and the lag tried with it are forgotten (``gnss_jump_reread``): KITTI with 2 m
of error over 3 s against its 5 cm claim opened a "jump" of NIS 672 on its second fix, one of 1-2 m, and held the
receiver out for 25 s on it. Only that scale re-reads it, not the sigma a later fix claims: a spoofer that raises
its ``h_acc`` after its step does not talk the step away.
The memory lasts ``jump_memory_s`` at most: after a carry-off that was never
detected, the GNSS's return to the truth also looks like a jump, and
remembering it forever would lock the GNSS out for good.
A hold is told at once, whatever the gate says, while the receiver repeats
the opening fix to the centimetre (``STALE_M``) and the estimate has moved
beyond the fixes' noise: a slow vehicle's displacement may never pass the gate
against a dead reckoning's growing covariance.
A frozen receiver may also tell on itself before the estimate has moved at
all: it repeats its position *and its velocity*, so over a run of repeated
fixes its own velocity says it moved. Where that displacement is beyond the
velocity's sigma over the run (:meth:`IntegrityMonitor._frozen`), the fix is
inconsistent at once, and the episode counts as caught before it pulled the
estimate, as a jump does (no rollback: the px4log's freeze, told 0.2 s in this
way instead of 3.0 s by the dead reckoning, stays within its dead-reckoning
bound, 116 m against 118; rolled back to a pure-IMU probe it was 202 m).

Ramps: an episode not opened on a jump may be a carry-off the gate caught
early. Its fixes' innovations against the dead reckoning are fitted with a
line (:mod:`navfuse.gnss.ramp`); a rate that stands out from the dead
reckoning's velocity error (``NIS_b`` over the gate) is remembered like a jump
(``gnss_carry_off``), for ``ramp_memory_s``: without it the covariance soon
covers the offset and the ramp is let back in and followed. The truth coming
back is a jump, not a ramp, so this memory can be long. And so a remembered
ramp is not judged as a jump is, on "no offset" against "the line" alone:
after tens of seconds out the dead reckoning's own drift can go the line's
way, and the two then explain a fix equally (the SITL tlog's 1 m/s carry-off
at 45 deg, 52 s out: NIS 1.28 against 1.33, and the GNSS was let back in and
followed). What tells a carry-off's end is the step of the fixes off the line
from one fix to the next, ``delta = (nu_k - J(t_k)) - (nu_{k-1} - J(t_{k-1}))``
(``J`` the line), which the dead reckoning's drift reaches only through its
velocity error over one fix interval: against ``2 sigma_h^2 I + dt^2 P_v``
(the receiver's whole sigma at both fixes, as the jump test: a carry-off's
end is a jump back; the smoother's own re-estimates move the prediction
between fixes by more than the measured white share). A fix within the gate
of the line going on is the ramp's, however well "no offset" explains it; a
step nearer the jump back to no offset (``delta = -J``) than to the line
going on is the carry-off's end, and the ramp is forgotten; any other step
(the estimate moved on its own: KITTI's prediction in a turn, 1.8 m in a
second against the receiver's 5 cm) leaves the ramp to the comparison with
"no offset", as before. After the jump back the truth's fixes are as
continuous against the line as the fake ones were (only ``b dt`` a step):
the end is told at the jump or not at all. The step is told between
consecutive fixes with nothing else moving the estimate (a camera fix, a
restart start it again). A carry-off ramped back down slowly leaves no step:
it is forgotten once the line misses a fix by more than the gate, or after
``ramp_memory_s``.

Cross-check with independent absolute fixes (the camera's, ``check_fix``): the
GNSS track, carried to the fix time with its own velocity, against the fix,
``d = p_gnss(t) - p_fix``, ``NIS_x = d^T (P_fix + sigma_gnss^2 I)^-1 d``. The
same gate and a CUSUM of its own; ``confirm_n`` disagreeing fixes in a row
(or the CUSUM) *reject* the GNSS at once (``spoof_confirmed``): two
independent sensors that agree with each other and not with the GNSS are
stronger evidence than the GNSS's innovation against an estimate it has itself
been pulling. Re-admission then follows the usual probation path; the camera's
disagreement holds the GNSS out for ``camera_memory_s`` after the last
disagreeing fix, so a camera that goes quiet (its registrations lost to the
drift) does not lock the GNSS out. Which camera stream is heard at all is
:mod:`navfuse.gnss.crosscheck`'s call.

Measured S: most of a receiver's error is shared by consecutive fixes
(:mod:`navfuse.fusion.gnss_error`), and the estimate, which follows the GNSS,
carries it; the fix-to-fix innovation holds only its white share ``f``. With
the receiver's whole sigma in ``S`` a carry-off's per-fix pull stays far under
the gate (the shared logs: clean NIS per dof 0.005-0.044). Once the log's own
trusted fixes have measured ``f``, a trusted (or suspect) fix is tested with
``S = k (P_pred + f sigma_h^2 I) + (sigma_b - sqrt(C))^2 I``, ``k >= 1``
scaling it so that the clean NIS's 99th percentile is chi-square's (a receiver
whose tail is heavier than Gauss's raises ``k``, so the gate keeps its
false-alarm rate); ``sigma_b^2 = (1 - f) sigma_h^2`` the shared part and ``C``
what of it the estimate still carries (an independent camera fix pulls the
estimate off the receiver's shared error, and the innovation sees the rest;
with the GNSS alone ``C = sigma_b^2`` and the term is nil). The CUSUM and the
jump test keep the whole sigma: the CUSUM's drift is a mean shift that the
measured test's modest optimism in a turn reaches (NIS 3-6 over a dozen fixes
on a simulated fixed wing with camera fixes: the honest GNSS convicted), and a
jump is an offset beyond the receiver's whole error. Out (rejected,
probation), the receiver's shared error walks on while the estimate keeps the
one it had: ``2 sigma_b^2 (1 - exp(-dt / shared_tau_s)) I`` more, ``dt`` since
the last clean fix, so a long outage is judged on the whole error (a tight
test there would lock the GNSS out) and a short one on what the log showed (the
whole sigma at once would let a frozen receiver back in a second after it was
caught, to be caught again, fused in between). The caller scales ``k`` by the
velocity gate's learnt ``lambda`` (:mod:`navfuse.gnss.velocity`): in a
manoeuvre an IMU whose noise the log has not yet shown drifts beyond its
covariance, and the velocities say so before the positions convict the GNSS
(the px4log's turn at 40 s: NIS 63 against ``P`` alone, none rejected with it).
While out, a fix that repeats the previous one to the centimetre earns no
credit towards re-admission: a frozen receiver in a hover is consistent with
any dead reckoning (the shared logs' honest receivers repeat a fix at most 3
times in a row).

Before the innovations are measured (the first trusted fixes of a log), a fix is tested against the receiver's
whole sigma: the one it delivers at its claim, which its fix-to-fix steps scale (:mod:`navfuse.gnss.accuracy`),
or, where it is larger, the shared error its own track shows against its own velocity
(:mod:`navfuse.gnss.walk`, ``walk_m2``, set by the caller): the steps see only the white share and what of the
shared error moves within one interval. A receiver wandering 2 m over 3 s beyond a 0.3 m claim (the SITL tlog
made so, seed 1) was convicted 10 s after the walk had read 1.47 m, with 0.72 m delivered. Once measured, the
innovations' own covariance rules and the walk is not read: an attack that moves the fixes but not the
receiver's velocity reads as a walk too, so it loosens the test only over the log's first trusted fixes.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from functools import partial
from typing import Annotated, NamedTuple, Optional

import numpy as np

from navfuse.config import Count, NonNegative, NonNegativeInt, Positive, Probability, Range
from navfuse.gnss.faults import Fault, FaultJudgement
from navfuse.gnss.motion import STALE_M, MotionCheck, StaleRun, track_at
from navfuse.gnss.quality import QualityWatch
from navfuse.gnss.ramp import fit_ramp
from navfuse.stats import chi2_threshold
from navfuse.stats import nis as nis_of
from navfuse.types import GnssState


@dataclass
class IntegrityConfig:
    alpha: Probability = 1e-4  # per-fix false-rejection probability of the gate
    cusum_drift: NonNegative = 2.0
    cusum_h: Positive = 40.0
    # Each fix adds to the CUSUM in proportion to the time since the one before, one full step per this many s:
    # fixes faster than it share their error, and evidence must not grow with the receiver's rate.
    cusum_step_s: NonNegative = 1.0
    confirm_n: Count = 3
    probation_n: Count = 5
    trust_n: Count = 10
    probation_inflation: Annotated[float, Range(1.0)] = 3.0
    lost_s: Positive = 3.0
    jump_factor: Annotated[float, Range(1.0)] = 10.0  # an episode opened by NIS > jump_factor * gate is a jump, remembered
    jump_memory_s: NonNegative = 60.0  # for this long at most: a jump back to the truth after an undetected carry-off
    # A carry-off's rate (ramp.py) is remembered this long: the truth coming back is a jump, not a ramp, so the
    # lock-out that limits a jump's memory does not arise; an episode opened on a jump remembers no ramp.
    ramp_memory_s: NonNegative = 300.0
    soft_band: Annotated[float, Range(1.0)] = 2.0  # a trusted fix with gate < NIS <= soft_band * gate is fused down-weighted
    settle_fixes: NonNegativeInt = 10  # ... up to jump_factor * gate for this many fixes after the estimator starts
    lag_min_s: Positive = 0.2  # a jump is also tried as meaconing: the fix where the track was this long ago ...
    lag_max_s: Positive = 5.0  # ... up to this long
    track_dt_s: Positive = 0.1  # the recent track is kept at this spacing (record)
    quality_h_ratio: Annotated[float, Range(1.0, lo_open=True)] = 2.0  # h_acc changing by this factor from one fix to the next is evidence ...
    quality_sats_jump: Count = 4  # ... and so is the satellite count changing by this many
    quality_memory_s: NonNegative = 10.0  # ... for this long
    motion_window_s: Positive = 10.0  # while out, the GNSS must move as the IMU does over this window (motion.py) ...
    motion_readmit_s: Positive = 10.0  # ... and moving so this long re-admits it however far off the dead reckoning is,
    # unless a remembered fault explains it and opened over this long after the last re-admission (an attack)
    unvouched_s: Positive = 300.0
    # A camera fix's disagreement holds the GNSS out for this long after it (a camera gone quiet, its basin
    # lost to the drift, must not lock the GNSS out).
    camera_memory_s: NonNegative = 20.0
    # Trusted (and suspect), a fix is tested against the innovation covariance the log's own clean fixes show
    # (module doc, "Measured S"; measured by navigator.gnss_error, so only while that is enabled); false:
    # against the receiver's whole sigma always.
    measured_test: bool = True
    shared_tau_s: Positive = 60.0  # ... and out, the receiver's shared error is taken to decorrelate over this time

    def config_problems(self) -> list:
        return [("lag_min_s", f"expected less than lag_max_s ({self.lag_max_s:g}), got {self.lag_min_s:g}")] \
            if self.lag_min_s >= self.lag_max_s else []


MEASURED_STATES = (GnssState.TRUSTED, GnssState.SUSPECT)  # where the measured S tests a fix (module doc)


class InnovationStats(NamedTuple):
    """What the log's trusted fixes measured (module doc, "Measured S"; :mod:`navfuse.fusion.gnss_error`)."""

    k: float  # the covariance scale that brings the clean NIS's tail to chi-square's (>= 1)
    f: float  # the white share of the receiver's claimed variance
    C: float  # what of its shared variance the estimate carries (m^2, each horizontal axis)
    kw: float = 1.0  # the same scale against the receiver's whole sigma: the CUSUM's baseline (>= 1)

    def scaled(self, lam: float) -> "InnovationStats":
        """``k`` times ``lam`` (the velocity gate's learnt scale)."""
        return self._replace(k=self.k * lam)


def measured_S(P_pred_en: np.ndarray, sigma_h_m: float, measured: Optional[InnovationStats], out_s: float = 0.0,
               tau_s: float = math.inf) -> np.ndarray:
    """The innovation covariance a fix is tested with: ``P + sigma_h^2 I`` (the receiver's whole sigma), or,
    with the log's measured ``(k, f, C)``, ``k (P + f sigma_h^2 I) + (sigma_b - sqrt(C))^2 I
    + 2 sigma_b^2 (1 - exp(-out_s / tau_s)) I``, ``out_s`` since the last clean fix (module doc, "Measured S")."""
    P = np.asarray(P_pred_en, dtype=float)
    if measured is None:
        return P + np.eye(2) * sigma_h_m ** 2
    k, f, C = measured.k, measured.f, measured.C
    shared = max(1.0 - f, 0.0) * sigma_h_m ** 2
    uncarried = (math.sqrt(shared) - math.sqrt(max(C, 0.0))) ** 2
    moved = 2.0 * shared * -math.expm1(-max(out_s, 0.0) / tau_s)  # the shared error's walk since the last clean fix
    return k * (P + np.eye(2) * (f * sigma_h_m ** 2)) + np.eye(2) * (uncarried + moved)


@dataclass
class Decision:
    use: bool
    sigma_scale: float
    state: str
    nis: float
    reason: str = ""


@dataclass
class IntegrityMonitor(FaultJudgement):
    cfg: IntegrityConfig = field(default_factory=IntegrityConfig)
    state: GnssState = GnssState.TRUSTED
    events: list = field(default_factory=list)
    g: float = 0.0
    n_bad: int = 0
    n_good: int = 0
    t_last: Optional[float] = None
    lost_reported: bool = False
    stats: dict = field(default_factory=lambda: {"fixes": 0, "rejected": 0, "nis_sum": 0.0, "cross_checks": 0})
    last_gnss: Optional[tuple] = None  # (t, p_en, v_en, sigma_h)
    gx: float = 0.0
    n_fix_bad: int = 0
    t_fix_bad: float = -np.inf  # the newest camera fix that disagreed
    faults: tuple = ()  # the Faults the episode opened with, less those its fixes ruled out
    t_jump: float = 0.0
    track: deque = field(default_factory=lambda: deque(maxlen=256))  # (t, p_en) of the estimate, recent
    quality: Optional[QualityWatch] = None  # the receiver's own figures (quality.py)
    motion: Optional[MotionCheck] = None
    t_moving: Optional[float] = None  # since when the GNSS, held out, has moved as the IMU does
    t_clean: float = -np.inf  # the newest fix judged trusted with nothing building up against the GNSS
    t_readmitted: float = -np.inf  # the newest re-admission (probation) from a rejection
    jump_S_en: Optional[tuple] = None  # (the prediction's covariance, the fix's sigma) at the opening: a jump re-read
    last_fix_en: Optional[np.ndarray] = None  # the previous fix's position (a repeated fix is no evidence)
    last_nu: Optional[tuple] = None  # (t, nu_en) of the latest fix, None once the estimate moved on its own
    stale: StaleRun = field(default_factory=StaleRun)  # the current run of repeated fixes (motion.py)
    step_from: Optional[tuple] = None  # the fix before this one, as last_nu was: where a ramp's continuity is told
    crept: bool = False  # the episode opened on the CUSUM alone (a carry-off that had been pulling the estimate)
    jumped: bool = False  # the episode opened on a jump (NIS > jump_factor * gate): caught before it pulled the estimate
    episode: deque = field(default_factory=lambda: deque(maxlen=1200))  # (t, nu_en, sigma_h^2) of the episode's fixes
    ramp_fitted: bool = False  # the episode has had its ramp (kept or since ruled out): one per episode
    dr_clean: bool = False  # the dead reckoning of this episode started before the GNSS was in doubt
    # False until the receiver's claimed accuracy is checked against its steps (navfuse.gnss.accuracy): a CUSUM of
    # NIS against an unchecked claim has no baseline (short of it by half: 4 a fix); the gate still acts.
    cusum_armed: bool = True
    # The variance (m^2, each axis) of the shared error the receiver's track shows against its own velocity
    # (navfuse.gnss.walk), set by the caller: until the innovations are measured, the whole sigma is at least it.
    walk_m2: float = 0.0
    settle_left: int = 0  # fixes left in the settling after the estimator's start (module doc)

    def __post_init__(self):
        c = self.cfg
        self.motion = MotionCheck(c.motion_window_s)
        self.quality = QualityWatch(c.quality_h_ratio, c.quality_sats_jump, c.quality_memory_s)

    def record(self, t: float, p_en: np.ndarray) -> None:
        """The estimator's position at ``t`` (called as it runs): the recent track that a lag is tried against."""
        if not self.track or t >= self.track[-1][0] + self.cfg.track_dt_s:
            self.track.append((float(t), np.asarray(p_en, float)[:2].copy()))

    def observe_gnss(self, t: float, p_en: np.ndarray, v_en: Optional[np.ndarray], sigma_h_m: float,
                     vel_sigma_mps: float = math.nan) -> None:
        """The latest GNSS fix as received (fused or not): cross-checks, and :meth:`_frozen` (``vel_sigma_mps``)."""
        self.last_gnss = (t, np.asarray(p_en, float)[:2], None if v_en is None else np.asarray(v_en, float)[:2],
                          sigma_h_m, vel_sigma_mps)

    def check_fix(self, t: float, p_fix_en: np.ndarray, P_fix_en: np.ndarray, max_age_s: float = 1.0) -> Optional[float]:
        """Cross-check the GNSS with an independent fix; returns its NIS (None without a recent GNSS fix)."""
        if self.last_gnss is None or t - self.last_gnss[0] > max_age_s or t < self.last_gnss[0] - max_age_s:
            return None
        tg, pg, vg, sg = self.last_gnss[:4]
        self.last_nu = None  # the fix may move the estimate: the next GNSS innovation steps with it
        p_g = pg + (vg * (t - tg) if vg is not None else 0.0)
        d = p_g - np.asarray(p_fix_en, float)[:2]
        S = np.asarray(P_fix_en, float)[:2, :2] + np.eye(2) * sg ** 2
        nis = nis_of(d, S)
        if not np.isfinite(nis):
            return None
        c = self.cfg
        self.stats["cross_checks"] += 1
        # One fix of either sensor can be the wrong one: a disagreement adds at most the gate, so the camera
        # convicts the GNSS on three fixes at least, never on one (a wrong map, a misregistration).
        self.gx = max(0.0, self.gx + min(nis, self.gate) - 2.0 - c.cusum_drift)
        bad = nis > self.gate or self.gx > c.cusum_h
        self.n_fix_bad = self.n_fix_bad + 1 if bad else 0
        if bad:
            self.t_fix_bad = t
        if self.state != GnssState.REJECTED and (self.n_fix_bad >= c.confirm_n or self.gx > c.cusum_h):
            self.state = GnssState.REJECTED
            self.n_good = 0
            self.g = self.gx = 0.0
            self._event(t, "spoof_confirmed", f"camera fixes disagree with the GNSS by {np.linalg.norm(d):.1f} m "
                                              f"(NIS {nis:.1f}, {self.n_fix_bad} in a row)", by="camera")
        return nis

    def tick(self, t: float) -> None:
        """The clock without a fix: ``gnss_lost`` once the gap since the last fix passes ``lost_s``."""
        if self.t_last is not None and not self.lost_reported and t - self.t_last > self.cfg.lost_s:
            self.lost_reported = True
            self._event(t, "gnss_lost", f"no fix for {t - self.t_last:.1f} s")

    @property
    def quiet(self) -> bool:
        """Trusted with nothing building up against the GNSS: both CUSUMs under half their threshold, no camera
        fix disagreeing."""
        h = self.cfg.cusum_h / 2
        return self.state == GnssState.TRUSTED and self.g < h and self.gx < h and self.n_fix_bad == 0

    @property
    def settling(self) -> bool:
        """In the settling after the estimator's start: fixes left of its first ``settle_fixes`` (module doc)."""
        return self.settle_left > 0

    @property
    def gate(self) -> float:
        return chi2_threshold(2, self.cfg.alpha)

    def _event(self, t: float, kind: str, reason: str, **extra) -> None:
        self.events.append({"t": round(float(t), 6), "kind": kind, "detail": reason, "state": self.state, **extra})

    def check(self, t: float, nu_en: np.ndarray, P_pred_en: np.ndarray, sigma_h_m: float,
              spoof_flag: bool = False, p_pred_en: Optional[np.ndarray] = None,
              quality: Optional[tuple] = None, P_vel_en: Optional[np.ndarray] = None,
              measured: Optional[InnovationStats] = None) -> Decision:
        """Decide on one fix: ``nu_en`` its 2-D innovation, ``P_pred_en`` the prediction's 2x2 covariance,
        ``p_pred_en`` the prediction itself (for the lag test; without it a jump is only a jump), ``quality``
        the receiver's ``(h_acc_m, n_sats)`` as reported (for the sudden-change evidence), ``P_vel_en`` the
        prediction's 2x2 velocity covariance (with ``p_pred_en``: the motion test while the GNSS is out),
        ``measured`` the log's own innovation statistics ``(k, f, C)`` once measured (module doc, "Measured S")."""
        c = self.cfg
        t_prev = self._clock(t)
        nu = np.asarray(nu_en, dtype=float)
        if p_pred_en is not None:
            p_pred_en = np.asarray(p_pred_en, float)[:2]
        S, nis, nis_whole, repeated, frozen = self._test(t, nu, P_pred_en, sigma_h_m, p_pred_en, measured)
        jumped = nis_whole > c.jump_factor * self.gate
        self.stats["fixes"] += 1
        gate = self.gate
        changed = self.quality.evidence(t, *quality) if quality is not None else ""
        evidence = spoof_flag or bool(changed)
        settling, self.settle_left = self.settle_left > 0, max(self.settle_left - 1, 0)
        if self.state != GnssState.REJECTED and self.cusum_armed and not settling:  # rejected: the gate decides
            kw = measured.kw if measured is not None else 1.0
            w = 1.0 if t_prev is None or c.cusum_step_s <= 0.0 else min(1.0, (t - t_prev) / c.cusum_step_s)
            self.g = max(0.0, self.g + w * (min(nis_whole / kw, 10 * gate) - 2.0 - c.cusum_drift))
        # A slow carry-off passes the per-fix test against an estimate it drags along; while the
        # camera's fixes still disagree, the GNSS earns no credit towards re-admission.
        camera_disagrees = (self.n_fix_bad > 0 and t - self.t_fix_bad <= c.camera_memory_s
                            and self.state in (GnssState.REJECTED, GnssState.PROBATION))
        # A step the gate caught at once stays a step while the dead reckoning's covariance grows to
        # cover it: the fix is credited only if "no offset" explains it better than each remembered fault.
        if self.faults and t - self.t_jump > c.jump_memory_s:
            # The GNSS may have jumped back to the truth after fooling us: do not lock out.
            self.faults = tuple(f for f in self.faults if f.kind == "ramp" and t - self.t_jump <= c.ramp_memory_s)
        if self.state in (GnssState.SUSPECT, GnssState.REJECTED) and P_vel_en is not None:
            self._remember_ramp(t, P_vel_en, measured.f if measured is not None and c.measured_test else 1.0)
        persists = self._persisting(t, nu, S, nis, p_pred_en, sigma_h_m, P_vel_en) \
            if self.state != GnssState.TRUSTED else None
        motion, stale = self._motion_nis(t, nu, p_pred_en, sigma_h_m, P_vel_en) or (None, False)
        apart = motion is not None and motion > gate
        if stale and not apart:
            motion = None  # a repeated fix passed: no evidence for re-admission (motion.py)
        inconsistent = (nis > gate or self.g > c.cusum_h or (evidence and nis > chi2_threshold(2, 1e-2))
                        or camera_disagrees or persists is not None or apart or bool(frozen))
        if self.state == GnssState.TRUSTED and not inconsistent and self.g == 0.0 and self.n_fix_bad == 0:
            self.t_clean = t
        attack = persists is not None and self.t_jump - self.t_readmitted > c.unvouched_s
        if self._moving_long_enough(t, inconsistent and not attack, motion, apart, camera_disagrees):
            return self._readmit_moving(t, nis, motion, nu)
        if inconsistent and self.state == GnssState.TRUSTED:
            self.faults = self._open_faults(t, nu, S, p_pred_en, jump=jumped)
            self.t_jump = t
            self.jump_S_en = (np.asarray(P_pred_en, float)[:2, :2].copy(), float(sigma_h_m))
            self.crept = nis <= gate
            self.jumped = jumped or bool(frozen)  # told by the receiver itself at once: nothing was fused
            self.episode.clear()
            self.ramp_fitted = False
            # Opened right after a clean fix, the estimate took nothing doubtful in (a later rollback also cleans it).
            self.dr_clean = t_prev is not None and t - self.t_clean <= 2.0 * (t - t_prev) + 1e-6
        if self.state in (GnssState.SUSPECT, GnssState.REJECTED) or self.t_jump == t:
            self.episode.append((t, nu.copy(), sigma_h_m ** 2))
        fused = self._fused_anyway(nis, settling) if inconsistent and not evidence else None
        if fused is not None:
            return fused
        why = frozen or (f"NIS {nis:.1f} > gate {gate:.1f}" if nis > gate else
                         f"CUSUM {self.g:.1f} > {c.cusum_h:.1f}" if self.g > c.cusum_h else
                         "camera fixes still disagree" if camera_disagrees else
                         f"the GNSS moves unlike the IMU over {c.motion_window_s:g} s (NIS {motion:.1f})" if apart else
                         f"{persists.describe()} explains the fix better than none" if persists is not None else
                         "receiver jamming/spoofing flag with a borderline innovation" if inconsistent and spoof_flag else
                         f"receiver quality changed ({changed}) with a borderline innovation" if inconsistent else "")
        opened_lag = [f for f in self.faults if f.kind == "lag"] if self.t_jump == t and self.state == GnssState.TRUSTED else []
        if opened_lag:
            why += f"; the fix is where the track was {opened_lag[0].lag_s:.2f} s ago (meaconing?)"
        return self._advance(t, inconsistent, nis, why, repeated)

    def _fused_anyway(self, nis: float, settling: bool) -> Optional[Decision]:
        """A trusted fix over the gate, with nothing else against the GNSS, that is fused all the same (module
        doc): in the settling after a start up to ``jump_factor`` x the gate, at its own sigma; otherwise
        borderline (``soft_band``) and alone, down-weighted. None: it is not."""
        c, gate = self.cfg, self.gate
        if self.state != GnssState.TRUSTED or nis <= gate:
            return None
        if settling and nis <= c.jump_factor * gate:
            # The start was fitted to this receiver: the misfit is the new estimate's, so the fix is fused at
            # its own sigma and pulls the estimate in; down-weighted, it left the start's error in place.
            kind, scale, why = "settling_fused", 1.0, "settling: fused"
        elif nis <= c.soft_band * gate and self.g <= c.cusum_h:
            # Borderline and alone: fused with its sigma scaled so that its NIS is the gate's (a Huber
            # weight). Dropping it would leave two seconds of dead reckoning, which in a turn costs more
            # than the fix's excess.
            kind, scale, why = "downweighted", float(np.sqrt(nis / gate)), "borderline: down-weighted"
        else:
            return None
        self.stats[kind] = self.stats.get(kind, 0) + 1
        self.n_good = 0
        return Decision(True, scale, self.state, nis, why)

    def _clock(self, t: float) -> Optional[float]:
        """A fix at ``t``: ``gnss_lost`` for the gap before it where :meth:`tick` has not said so; the time of the
        fix before."""
        if self.t_last is not None and t - self.t_last > self.cfg.lost_s and not self.lost_reported:
            self._event(self.t_last, "gnss_lost", f"no fix for {t - self.t_last:.1f} s")
        t_prev, self.t_last = self.t_last, t
        self.lost_reported = False
        return t_prev

    def _test(self, t: float, nu: np.ndarray, P_pred_en: np.ndarray, sigma_h_m: float,
              p_pred_en: Optional[np.ndarray], measured: Optional[InnovationStats]) -> tuple:
        """``(S, NIS, NIS against the whole sigma, repeated, frozen)`` of one fix (module doc, "Measured S" and
        "Before the innovations are measured"; ``frozen``
        the reason when the receiver contradicts itself, :meth:`_frozen`, else ""). A jump is one
        beyond what the receiver's whole error could do (the measured S would make every snap back of an
        undetected carry-off one, and its memory would hold the truth out); the CUSUM reads the same NIS.
        ``repeated``: the fix is the previous one to the centimetre."""
        c = self.cfg
        S_whole = measured_S(P_pred_en, sigma_h_m if measured is not None else
                             max(sigma_h_m, math.sqrt(max(self.walk_m2, 0.0))), None)
        S = S_whole if measured is None or not c.measured_test else measured_S(
            P_pred_en, sigma_h_m, measured, 0.0 if self.state in MEASURED_STATES else t - self.t_clean, c.shared_tau_s)
        nis_whole = nis_of(nu, S_whole)
        fix = None if p_pred_en is None else p_pred_en + nu
        repeated = fix is not None and self.last_fix_en is not None and \
            float(np.hypot(*(fix - self.last_fix_en))) < STALE_M
        self.last_fix_en = fix
        self.step_from, self.last_nu = self.last_nu, (t, nu.copy())
        return S, nis_of(nu, S), nis_whole, repeated, self._frozen(t, repeated)

    def _frozen(self, t: float, repeated: bool) -> str:
        """Why the receiver contradicts itself (motion.py's :class:`StaleRun` over the gate), or ""."""
        g = self.last_gnss if self.last_gnss is not None and self.last_gnss[0] == t else None
        x = self.stale.add(t, None if g is None else g[2], math.nan if g is None else g[4], repeated)
        return "" if x is None or not x > self.gate else (
            f"the receiver repeats its fix while its own velocity moves it {np.hypot(*self.stale.D):.2f} m in "
            f"{self.stale.T:.1f} s (NIS {x:.1f} > gate {self.gate:.1f}): frozen")

    def accuracy_rescaled(self, t: float, ratio: float) -> None:
        """The receiver's delivered sigma was rescaled by ``ratio`` (:mod:`navfuse.gnss.accuracy`, from its own
        steps): a remembered jump is re-read at the opening's sigma times it, and forgotten with the lag tried with
        it when ``J^T (P_open + (ratio sigma_open)^2 I)^-1 J`` is within ``jump_factor`` times the gate (module doc,
        "Jumps")."""
        jump = next((f for f in self.faults if f.kind == "jump"), None)
        if jump is None or self.jump_S_en is None or not ratio > 0.0:
            return
        P_open, sigma_open = self.jump_S_en[0], self.jump_S_en[1] * ratio
        self.jump_S_en = (P_open, sigma_open)
        x = nis_of(jump.offset_en, measured_S(P_open, sigma_open, None))
        if x > self.cfg.jump_factor * self.gate:
            return
        self.faults = tuple(f for f in self.faults if f.kind not in ("jump", "lag"))
        self._event(t, "gnss_jump_reread", f"the episode's opening, {np.hypot(*jump.offset_en):.2f} m off, is within "
                                           f"what the receiver's {sigma_open:.2f} m could do, its sigma as "
                                           f"its steps show it (NIS {x:.1f} <= {self.cfg.jump_factor * self.gate:.0f}): "
                                           f"no jump, forgotten")

    def _remember_ramp(self, t: float, P_vel_en: np.ndarray, white_fraction: float) -> None:
        """The carry-off the episode's fixes so far show, when its rate stands out from the dead reckoning's
        velocity error (:mod:`navfuse.gnss.ramp`; ``white_fraction`` the receiver's measured ``f``, 1 before it is
        measured), joins the remembered faults: once, fitted while ``jump_memory_s``
        lasts, kept for ``ramp_memory_s``; not after a jump (the jump's own memory covers the episode), and only
        against a clean dead reckoning: the episode opened right after a clean fix, or the estimate was rolled back
        to before it. An estimate the GNSS had been pulling for a while dead-reckons with the pull in its velocity,
        and its divergence is a line too (the px4log's delay: 9 m/s, remembered, locked the truth out after the
        attack's end)."""
        if (self.jumped or self.ramp_fitted or not self.dr_clean or t - self.t_jump > self.cfg.jump_memory_s
                or not self.episode):
            return
        ts, nus, variances = zip(*self.episode)
        fit = fit_ramp(ts, nus, variances, P_vel_en, white_fraction, self.cfg.shared_tau_s)
        if fit is None or fit.nis_rate <= self.gate:
            return
        self.faults += (Fault("ramp", offset_en=fit.offset_en, rate_enps=fit.rate_enps, t_ref=fit.t_ref),)
        self.ramp_fitted = True
        e, n = fit.rate_enps
        self._event(t, "gnss_carry_off", f"over {len(ts)} fixes since the episode opened the GNSS moves off the dead "
                                         f"reckoning at {np.hypot(e, n):.2f} m/s towards {np.degrees(np.arctan2(e, n)) % 360:.0f} "
                                         f"deg (rate NIS {fit.nis_rate:.1f} > {self.gate:.1f}): kept out while the "
                                         f"carry-off explains its fixes")

    def _motion_nis(self, t, nu, p_pred_en, sigma_h_m, P_vel_en) -> Optional[tuple[float, bool]]:
        """The motion test's NIS and whether the GNSS repeated its fix, ``(NIS_d, stale)``
        (:mod:`navfuse.gnss.motion`), while the GNSS is out; None when trusted, or without the prediction, or
        before its window is covered."""
        if p_pred_en is None:
            return None
        self.motion.add(t, p_pred_en + nu)
        if self.state not in (GnssState.REJECTED, GnssState.PROBATION) or P_vel_en is None:
            return None
        return self.motion.nis(t, p_pred_en + nu, p_pred_en, partial(track_at, self.track), sigma_h_m, P_vel_en)

    def _moving_long_enough(self, t, inconsistent, motion, apart, camera_disagrees) -> bool:
        """Rejected on its offset alone, the GNSS has moved as the IMU does for ``motion_readmit_s``.

        Not for a remembered fault (a jump, a lag) that persists when it opened long after any re-admission (the
        caller passes ``inconsistent`` False then): from a long-trusted estimate it is an attack, while after a
        re-admission the dead reckoning could not vouch for (a carry-off let back in once its covariance covered
        it, and followed since) the jump is as likely the truth coming back."""
        if (self.state != GnssState.REJECTED or not inconsistent or motion is None or apart or camera_disagrees):
            self.t_moving = None
            return False
        if self.t_moving is None:
            self.t_moving = t
        return t - self.t_moving >= self.cfg.motion_readmit_s

    def _readmit_moving(self, t: float, nis: float, motion: float, nu: np.ndarray) -> Decision:
        """Probation for a GNSS that moves as the IMU does, however far off: the dead reckoning is the one taken
        to be wrong (the estimator restarts on it; its output glides)."""
        self._enter_probation(t, f"the GNSS has moved as the IMU does for {self.cfg.motion_readmit_s:g} s (motion "
                                 f"NIS {motion:.1f}) though {np.hypot(*nu):.1f} m off the dead reckoning: the dead "
                                 f"reckoning is taken to be wrong")
        self.stats["nis_sum"] += nis
        return Decision(True, self.cfg.probation_inflation, self.state, nis, "re-admitted on its motion")

    def estimate_restarted(self, keep_episode: bool = False) -> None:
        """The estimator restarted (rolled back, or weak priors): its track jumps, so the motion window and the recent
        track start again against a dead reckoning from before the doubt, and so do the episode's fixes for the ramp
        fit unless ``keep_episode`` (only what was fused since before the doubt was taken out: fusion/rollback.py)."""
        self.dr_clean = True
        self.motion.clear()
        self.track.clear()
        if not keep_episode:
            self.episode.clear()
        self.last_nu = None

    def estimator_started(self) -> None:
        """The estimator (re)started from an alignment fitted to this receiver: its first fixes settle it."""
        self.settle_left = self.cfg.settle_fixes

    def _enter_probation(self, t: float, why: str) -> None:
        self.t_readmitted = t
        self.state = GnssState.PROBATION
        self.n_good = 0
        self.g = 0.0
        self.faults = ()
        self.t_moving = None
        self.estimate_restarted()  # the estimator restarts on the GNSS (or is pulled to it): its track jumps
        self._event(t, "gnss_probation", why)

    def _advance(self, t: float, inconsistent: bool, nis: float, why: str, repeated: bool = False) -> Decision:
        """The state machine's step (module doc); a ``repeated`` fix (the previous one to the centimetre) earns
        no credit towards re-admission: a frozen receiver in a hover is consistent with any dead reckoning."""
        c = self.cfg
        if inconsistent:
            self.n_good = 0
            self.n_bad += 1
            self.stats["rejected"] += 1
            if self.state in (GnssState.TRUSTED, GnssState.PROBATION):
                self.state = GnssState.SUSPECT
                self._event(t, "spoof_suspected", why)
            elif self.state == GnssState.SUSPECT and self.n_bad >= c.confirm_n:
                self.state = GnssState.REJECTED
                self.g = 0.0
                self._event(t, "spoof_confirmed", why)
            return Decision(False, 1.0, self.state, nis, why)
        self.n_bad = 0
        if not (repeated and self.state in (GnssState.REJECTED, GnssState.PROBATION)):
            self.n_good += 1
        if self.state == GnssState.SUSPECT:
            self.state = GnssState.TRUSTED  # a lone outlier
            self.g = 0.0
            self.faults = ()
        elif self.state == GnssState.REJECTED and self.n_good >= c.probation_n:
            self._enter_probation(t, f"{c.probation_n} consistent fixes")
        elif self.state == GnssState.PROBATION and self.n_good >= c.trust_n:
            self.state = GnssState.TRUSTED
            self.faults = ()
            self._event(t, "gnss_readmitted", f"{c.trust_n} consistent fixes in probation")
        if self.state == GnssState.REJECTED:
            return Decision(False, 1.0, self.state, nis, "waiting for consistency")
        self.stats["nis_sum"] += nis
        return Decision(True, c.probation_inflation if self.state == GnssState.PROBATION else 1.0, self.state, nis)
