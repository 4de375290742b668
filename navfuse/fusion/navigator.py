"""The Navigator: a GTSAM fixed-lag smoother over IMU, GNSS, barometer and pose fixes.

Keyframes and the smoother are :mod:`navfuse.fusion.smoother`'s; the IMU
propagation between them and its covariance :mod:`navfuse.fusion.propagation`'s;
the receiver velocity's gate :mod:`navfuse.gnss.velocity`'s; the output's glide
after a re-admission :mod:`navfuse.fusion.glide`'s. This module decides what
each measurement does.

State and graph
---------------
Consecutive keyframes are tied by a ``CombinedImuFactor`` (IMU preintegrated
between them; bias random walk scaled by the real interval, see
:mod:`navfuse.fusion.imu`). A keyframe is made at every GNSS fix (at most
``keyframe_max_hz``), at every pose fix, and at least every
``1 / keyframe_min_hz`` seconds. A new keyframe's initial value is the IMU
prediction from the previous one, never the measurement, so a robust kernel
later sees the real residual.

Measurements
------------
* GNSS position (:mod:`navfuse.fusion.gnss_fixes`): ``GPSFactorArm`` (lever arm in the body frame) or
  ``GPSFactor``, sigmas = the receiver's h/v accuracy with floors, the horizontal one times the accuracy
  scale its fix-to-fix steps show where its claim is short (:mod:`navfuse.gnss.accuracy`: the factors and
  the monitor's tests alike); GNSS velocity, when the
  receiver gives it, as a prior on ``V(k)`` (a missing vertical component gets
  a huge sigma), gated on the IMU's prediction.
* Every GNSS fix is judged first by the integrity monitor
  (:mod:`navfuse.gnss.integrity`): fused, fused with inflated sigmas, or kept out.
* Barometer: ``BarometricFactor`` on ``X(k).z`` and ``Z(k)``, the offset random-walking.
* Pose fix (:class:`navfuse.types.PoseFix`): a Huber-robust ``PriorFactorPose3``
  (6-DoF) or ``GPSFactor`` (position only); late fixes go onto the keyframe
  kept at their frame's time (:meth:`Navigator.anchor`, :meth:`Navigator.fuse_late`).
* Ground vehicles only (``nonholonomic_sigma_mps``): no sideways or vertical
  body-frame velocity, a ``CustomFactor`` at each keyframe.

Output
------
At IMU rate, ``predict(t)``: the newest keyframe's estimate propagated by the
running preintegration, with its covariance (:mod:`navfuse.fusion.propagation`)
plus the GNSS's shared error the estimate carries (:mod:`navfuse.fusion.gnss_error`:
the receiver's error is correlated over minutes, the graph fuses its fixes as
independent; the GNSS's own gate sees the graph's covariance alone, the fix
carrying the same error). A pose fix's factor takes its covariance times its
``fusion_scale`` (consecutive fixes that share their error).

Initialisation
--------------
:mod:`navfuse.fusion.align` over the first ``align_window_s`` of GNSS and IMU:
the full attitude without a magnetometer or stillness (roll and pitch from
gravity, yaw from horizontal accelerations; the accelerometer bias too over
long windows). A still period before it gives the gyro bias (static
alignment). If the yaw is not observable yet (straight, steady motion) it
waits; past ``align_max_window_s`` a profile may allow the course over ground
as heading (cars, fixed wings; never by default, since a multirotor flies
sideways).

Restarts
--------
A spoof the camera caught has been pulling the estimate until then: its
position, velocity and their tight covariance are not to be trusted, and a
Huber factor against a confident wrong estimate pulls only weakly, so the
smoother restarts with weak priors (attitude and biases kept). A spoof the
GNSS monitor caught has too, unless it opened on a jump (a step, caught at
once): a ramp caught by the gate has been fused for the fixes before (a
10 Hz receiver whose velocity follows the fake track pulls the estimate
within a second), so those fixes are taken back out of the smoother
(``gnss_retracted``), or, where they are marginalised already, the smoother
restarts from the dead reckoning of a probe started before the doubt
(:mod:`navfuse.fusion.rollback`).
After a jump, no restart, or the loosened prediction would let the spoofer
straight back in. A GNSS in probation after a rejection has
passed the monitor against the dead reckoning's covariance: its first fix
would move a tight estimate only partway and the next would look inconsistent
again, so the smoother restarts weakly there too and the fix is taken whole
(the published output glides, :mod:`navfuse.fusion.glide`).

IMU noise
---------
Fitted to the log (:mod:`navfuse.fusion.noise_fit`): floors from the samples
at the start, each interval's noise grown by what its samples change by
(:class:`~navfuse.fusion.propagation.SampleDifferences`), and a variance scale
from dead-reckoning probes scored against the fixes fused with full trust.
Each change is an ``imu_noise_calibrated`` event; the GNSS's split into white and
shared error is a ``gnss_noise_calibrated`` one, the sigma it delivers (its accuracy's scale and floor) a
``gnss_accuracy_scaled`` one, the shared error its track shows against its own velocity a
``gnss_shared_error_measured`` one, its latency against the gyro (:mod:`navfuse.fusion.gnss_latency`:
measured, and taken out of each fix only with ``latency_apply``) a ``gnss_latency_measured`` one.

Never dies
----------
Non-finite or absurd IMU samples are dropped and counted; a sample that goes
back in time is dropped; a gap longer than ``imu_gap_s`` re-initialises (the
old state cannot be propagated through a gap); an exception from the smoother
(an indeterminant system) resets it at the last good estimate with weak priors.
Each of these leaves an event in :attr:`Navigator.events`.
"""
from __future__ import annotations

import math
from typing import Optional

import gtsam
import numpy as np

from navfuse.fusion.aiding import AttitudeSources
from navfuse.fusion.align import AlignmentWindow, InitialState
from navfuse.fusion.attitude_aid import AttitudeAid
from navfuse.fusion.config import NavigatorConfig
from navfuse.fusion.gnss_error import InheritedGnssError
from navfuse.fusion.glide import Glide
from navfuse.fusion.gnss_fixes import GnssFixes
from navfuse.fusion.gnss_latency import GnssLatency
from navfuse.fusion.keyframes import Keyframes
from navfuse.fusion.mag_aid import MagAid
from navfuse.fusion.noise_fit import NoiseFit
from navfuse.fusion.pose_fixes import LateFixes, fix_position, nis_against, pose_fix_factors
from navfuse.fusion.propagation import Propagator, propagate_covariance
from navfuse.fusion.provisional import START_ATT_SIGMA_RAD, ProvisionalOutput
from navfuse.geo import LocalFrame
from navfuse.gnss.accuracy import ReceiverAccuracy
from navfuse.gnss.admission import GnssAdmission
from navfuse.gnss.integrity import IntegrityMonitor
from navfuse.stats import chi2_threshold
from navfuse.types import AttitudeRef, BaroSample, GnssFix, GnssState, ImuSample, MagSample, NavSolution, PoseFix

READMIT_ITERATIONS = 3  # more Gauss-Newton steps for the first fix after a gap (it is far from the prediction)


class Navigator(GnssFixes, LateFixes, AttitudeSources, ProvisionalOutput):
    """Feed time-ordered measurements to :meth:`step`; read NavSolutions and :attr:`events`.

    An :class:`~navfuse.fusion.estimator.Estimator` with every optional capability.
    """

    capabilities = frozenset({"late_fixes", "soften", "observe_fix", "pose_fixes"})

    def __init__(self, config: Optional[NavigatorConfig] = None, frame: Optional[LocalFrame] = None):
        self.cfg = c = config or NavigatorConfig()
        self.events: list[dict] = []
        self.counters = {"imu_bad": 0, "imu_backwards": 0, "gnss_unused": 0, "smoother_resets": 0,
                         "reinitialisations": 0, "keyframes": 0, "imu_filled": 0, "pose_fix_late_dropped": 0,
                         "pose_fix_late_moved": 0}
        self.innovations: list = []  # (t, source, NIS, dof, used) per absolute measurement; drained by the caller
        self._prop = Propagator(c)
        self._fit = NoiseFit(c.noise_fit, c.imu)  # the log's IMU, kept across re-initialisations
        self._aid = AttitudeAid(c.attitude_aid)
        self._mag = MagAid(c.mag)
        self._inherited = InheritedGnssError(c.gnss_error, c.smoother.lag_s + 5.0,
                                             c.monitor.shared_tau_s)  # the log's receiver: kept
        ge = c.gnss_error
        self._latency = GnssLatency(ge)  # the log's receiver: kept
        self._accuracy = ReceiverAccuracy(ge.accuracy_scale, ge.accuracy_min_values, ge.accuracy_window,
                                          ge.accuracy_max_gap_s, ge.accuracy_max)  # the log's receiver too
        self._graph = Keyframes(c, self._prop, self.counters, self._event,
                                lambda: c.smoother.extra_iterations + (READMIT_ITERATIONS if self._after_gap else 0),
                                lambda: self._last_imu[2] if self._last_imu is not None else None,
                                self._reinitialise)
        self._monitor = IntegrityMonitor(c.monitor) if c.integrity else None
        self._admission = GnssAdmission(self._monitor, self.counters, self.innovations.append,
                                        c.gnss_error) if self._monitor else None
        self._screen = ImuScreen(c.imu_checks, self.counters, self._event)
        self._lever = np.asarray(c.gnss.lever_arm_m, dtype=float)
        self._covered_gate = chi2_threshold(2, c.monitor.alpha)  # the monitor's own position gate
        self.frame = frame
        self._reset_runtime()

    @property
    def frame(self) -> Optional[LocalFrame]:
        return self._frame

    @frame.setter
    def frame(self, frame: Optional[LocalFrame]) -> None:
        self._frame = frame
        self._graph.alt0_m = None if frame is None else frame.alt0_m

    # ------------------------------------------------------------------ state
    def _reset_runtime(self) -> None:
        self.mode = "waiting"  # waiting -> aligning -> running
        self._provisional_said = False
        self._last_imu: Optional[tuple[float, np.ndarray, np.ndarray]] = None
        c = self.cfg
        self._aligner = AlignmentWindow(c.align.window_s, c.align.max_window_s,
                                        math.radians(c.align.max_yaw_sigma_deg), c.align.min_speed_mps,
                                        course_fallback=c.align.course_fallback,
                                        accel_bias_prior_mps2=c.imu.accel_bias_prior_mps2,
                                        mag_yaw_sigma_rad=math.radians(c.mag.align_yaw_sigma_deg),
                                        use_velocity=c.align.use_velocity and c.gnss.use_velocity,
                                        provisional=(c.align.provisional_after_s or None,
                                                     math.radians(c.align.provisional_max_yaw_sigma_deg)))
        self._aligner.declination_rad = self._mag.declination_rad
        self._graph.reset()
        self._accuracy.interrupt()
        self._latency.interrupt()
        self._prop.clear()
        self._fit.abandon()
        self._t_last_gnss_kf = -math.inf
        self._imu_count = 0
        self._screen.burst = False
        self._t_tracked = -math.inf  # when the monitor's track was last recorded
        if self._admission is not None:
            self._admission.reset()
        self._t_gnss_fused = -math.inf  # the newest fused GNSS fix
        self._glide = Glide(c.gnss.readmit_blend_s)
        self._after_gap = False  # the newest fused fix came after readmit_gap_s without one

    def _reinitialise(self) -> None:
        """A restart that failed: start over from the GNSS (the frame and the newest IMU sample kept)."""
        frame, last = self.frame, self._last_imu
        self._reset_runtime()
        self.frame, self._last_imu = frame, last

    def _event(self, t: float, kind: str, detail: str = "", **extra) -> None:
        self.events.append({"t": round(float(t), 6), "kind": kind, "detail": detail, **extra})

    @property
    def smoothed(self) -> list:
        return self._graph.smoothed

    @property
    def update_ms(self):
        return self._graph.update_ms

    @property
    def rejected_fixes(self):
        """(t, state, NIS, reason) of the fixes the monitor kept out, the latest 10 000."""
        return self._admission.rejected if self._admission is not None else ()

    # ------------------------------------------------------------------ entry
    def step(self, m) -> list[NavSolution]:
        """Consume one measurement; return the NavSolutions it produced (IMU samples produce them)."""
        if isinstance(m, ImuSample):
            return self._on_imu(m)
        if isinstance(m, GnssFix):
            self._on_gnss(m)
            return self._provisional()
        elif isinstance(m, BaroSample):
            if m.alt_m is not None and math.isfinite(m.alt_m):
                self._graph.baro = m
        elif isinstance(m, PoseFix):
            self._on_pose_fix(m)
        elif isinstance(m, AttitudeRef):
            self._on_attitude(m)
        elif isinstance(m, MagSample):
            self._on_mag(m)
        return []

    def drain_smoothed(self) -> list:
        """Take the smoothed keyframes produced so far (they are not kept), with the GNSS error they carry."""
        out, self._graph.smoothed = self._graph.smoothed, []
        return [(t, p, v, R, with_inherited(P, self._inherited.at(t))) for t, p, v, R, P in out]

    def drain_innovations(self) -> list:
        """Take the normalised innovations recorded so far (they are not kept)."""
        out = list(self.innovations)
        self.innovations.clear()  # the same list: the admission appends to it
        return out

    def finish(self) -> None:
        """End of data: what waited is fused; the keyframes still in the window become smoothed output."""
        self._graph.finish(running=self.mode == "running")

    # ------------------------------------------------------------------ IMU
    def _on_imu(self, m: ImuSample) -> list[NavSolution]:
        if not self._screen.ok(m):
            return []
        if self._last_imu is not None:
            dt = m.t - self._last_imu[0]
            if dt <= 0:
                self.counters["imu_backwards"] += 1
                return []
            if dt > self.cfg.imu_checks.gap_s:
                self._on_gap(m.t, dt)
        if self.mode != "running":  # the aligner keeps only the latest sample until a first fix
            self._aligner.add_imu(m.t, m.accel_mps2, m.gyro_radps, m.filled)
            if not m.filled:
                self._fit.add_sample(m.t, m.accel_mps2, m.gyro_radps)
            self._last_imu = (m.t, m.accel_mps2, m.gyro_radps)
            return []
        if m.filled != self._prop.filling:
            self._switch_fill(m.filled)
        self._fit.integrate(m.t - self._last_imu[0], m.accel_mps2, m.gyro_radps)
        self._prop.integrate_to(m.t, m.accel_mps2, m.gyro_radps)
        if self._latency.enabled:
            self._latency.imu(m.t, m.t - self._last_imu[0], *self._in_enu(m.gyro_radps, m.accel_mps2))
        self._last_imu = (m.t, m.accel_mps2, m.gyro_radps)
        self._prop.note_rate(m.t, m.accel_mps2, m.gyro_radps)
        if self._monitor is not None:
            self._tick_monitor(m.t)
        # At least keyframe_min_hz smoother updates (an anchored keyframe waits for one: it does not count).
        if m.t - self._graph.t_updated >= 1.0 / self.cfg.smoother.keyframe_min_hz and m.t > self._graph.kf.t + 1e-9:
            self._graph.add(m.t, [])
        self._imu_count += 1
        if self._imu_count % self.cfg.output_every:
            return []
        return [self._publish(m.t)]

    def _in_enu(self, gyro_radps: np.ndarray, accel_mps2: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """The sample's rate about ENU up and its horizontal specific force in ENU at the propagated attitude
        (raw: the biases are the latency fit's own), and the propagated velocity."""
        state = self._prop.predict(self._graph.kf)
        R_enu_body = state.attitude().matrix()
        return float(R_enu_body[2] @ gyro_radps), R_enu_body[:2] @ accel_mps2, np.asarray(state.velocity())

    def _tick_monitor(self, t: float) -> None:
        """The monitor's recent track (for the lag test) and its clock (a GNSS gap is reported as it passes)."""
        if t >= self._t_tracked + self._monitor.cfg.track_dt_s:
            self._t_tracked = t
            self._monitor.record(t, np.asarray(self._prop.predict(self._graph.kf).position()))
        if not self._monitor.lost_reported:
            self._monitor.tick(t)
            if self._monitor.events:
                self._absorb_monitor_events(t)

    def _switch_fill(self, filled: bool) -> None:
        """Made-up samples start or stop: a keyframe at the switch, the interval after it with its own noise."""
        if filled:
            self.counters["imu_filled"] += 1
        self._prop.filling = filled
        if self._prop.t_integrated > self._graph.kf.t + 1e-6:
            self._graph.add(self._prop.t_integrated, [])
        else:
            self._graph.reset_pim(self._graph.kf.bias)

    def _on_gap(self, t: float, dt: float) -> None:
        self._event(t, "imu_gap", f"no IMU for {dt:.2f} s; re-initialising")
        self.counters["reinitialisations"] += 1
        self.finish()
        self._reinitialise()

    @property
    def noise_fit(self) -> dict:
        """The IMU noise in use and where it came from (:class:`~navfuse.fusion.noise_fit.NoiseFit`), and the
        GNSS's white fractions (:mod:`~navfuse.fusion.gnss_error`, :mod:`~navfuse.gnss.admission`)."""
        return {**self._fit.figures, **self._inherited.figures, **self._accuracy.figures, **self._latency.figures,
                **(self._admission.figures if self._admission else {})}

    def _measurement_at(self, t: float, make_factors, marked: bool = False) -> None:
        self._graph.at(t, make_factors, (self._last_imu[1], self._last_imu[2]), marked)

    # ------------------------------------------------------------------ alignment
    def _start_from(self, init: InitialState, last_fix: GnssFix) -> None:
        """The smoother started at the alignment's state, then the IMU samples after the window replayed (the
        output catches up)."""
        al, (pose, bias, sig_pose, sig_bias) = init.alignment, start_priors(init, self.cfg)
        self.mode = "running"
        self._t_gnss_fused = last_fix.t
        floors = self._fit.start(self._prop)
        if floors:
            self._event(init.t, "imu_noise_calibrated", floors, **self._fit.figures)
        aided = self._aid.decide(self._fit.figures.get("imu_rate_hz", 0.0)) if not self._aid.on else None
        if aided:
            self._event(init.t, "attitude_aided", aided)
        if self._graph.start(init.t, pose, init.v_enu, bias, sig_pose, self.cfg.align.init_vel_sigma_mps, sig_bias,
                             self._gnss_factors(last_fix, self._graph.k_next)):
            still = "" if init.gyro_bias_sigma_radps is None else \
                f"; gyro bias from a still period {np.round(bias.gyroscope(), 5).tolist()} rad/s"
            self._event(init.t, "initialised", f"alignment {al.method}: yaw sigma "
                                               f"{math.degrees(al.yaw_sigma_rad):.2f} deg, residual "
                                               f"{al.residual_rms_m:.2f} m{still}")
        for s in init.imu_after:
            self._prop.integrate_to(s[0], s[1], s[2])
            self._last_imu = s
        if self._monitor is not None:
            self._monitor.estimator_started()

    # ------------------------------------------------------------------ pose fixes
    def observe_fix(self, fix: PoseFix) -> None:
        """An absolute fix as integrity evidence (fused or not); a stream not vouched for is not heard
        (:mod:`navfuse.gnss.crosscheck`)."""
        if self._monitor is None or self.mode != "running" or fix.quality.get("unvouched"):
            return
        cov = np.asarray(fix.covariance, float)
        self._monitor.check_fix(fix.t, fix_position(fix), cov[3:6, 3:6] if cov.shape == (6, 6) else cov)
        self._absorb_monitor_events(fix.t)

    def soften(self, t: float, why: str) -> None:
        """Restart the smoother at the current state with weak priors (an estimate found overconfident)."""
        if self.mode == "running":
            self._graph.restart(t, why, keep_attitude_bias=True)
            self._accuracy.interrupt()

    @property
    def integrity_stats(self) -> Optional[dict]:
        """The integrity monitor's counters (fixes judged, rejected, ...); None without a monitor."""
        return None if self._monitor is None else dict(self._monitor.stats)

    @property
    def gnss_quiet(self) -> bool:
        return self._monitor is None or self._monitor.quiet

    @property
    def gnss_state(self) -> str:
        return self._monitor.state if self._monitor is not None else GnssState.TRUSTED

    def _on_pose_fix(self, fix: PoseFix) -> None:
        if self.mode != "running" or self._last_imu is None or fix.t < self._graph.kf.t - 1e-9:
            return
        self.observe_fix(fix)
        prior = self.predict(fix.t)
        if np.asarray(fix.covariance).shape == (3, 3):
            self.innovations.append((fix.t, fix.source, nis_against(prior, fix_position(fix), fix.covariance,
                                                                    slice(0, 3)), 3, True))
        make = self._pose_fix_factors(fix)
        if make is not None:
            self._measurement_at(fix.t, make)
            self._accuracy.interrupt()  # the next GNSS fix-to-fix step is not the IMU's alone
            self._carried_after(fix, prior)

    def _pose_fix_factors(self, fix: PoseFix, shift_enu=None):
        """``k -> [factor]`` of a fix (:func:`pose_fix_factors`), or None with an event if it is malformed."""
        make = pose_fix_factors(fix, self.cfg.pose_fix_huber_k, shift_enu)
        if make is None:
            self._event(fix.t, "pose_fix_rejected",
                        f"covariance of shape {np.asarray(fix.covariance).shape} or not finite")
        return make

    # ------------------------------------------------------------------ output
    def predict(self, t: float) -> Optional[NavSolution]:
        """The online estimate at ``t`` (not before the newest keyframe; held IMU beyond the last sample), its
        covariance with the GNSS error it carries (:mod:`.gnss_error`)."""
        return self._estimate(t, self._inherited.published)

    def _estimate(self, t: float, inherited_m2: float = 0.0) -> Optional[NavSolution]:
        if self.mode != "running" or self._last_imu is None or t < self._graph.kf.t:
            return None
        if t > self._prop.t_integrated:
            self._prop.integrate_to(t, self._last_imu[1], self._last_imu[2])
        return self._solution(t, inherited_m2=inherited_m2)

    def _publish(self, t: float) -> NavSolution:
        """The estimate at ``t`` as published: with the GNSS error it carries; after a re-admission, gliding to it
        instead of jumping (:mod:`.glide`)."""
        sol = self._solution(t, inherited_m2=self._inherited.published)
        started = self._glide.observe(sol.t, sol.p_enu, sol.v_enu, self._after_gap)
        if started is not None:
            self._event(sol.t, "gnss_blend", f"the output glides {started:.1f} m to the estimate over "
                                             f"{self.cfg.gnss.readmit_blend_s:g} s")
        self._after_gap = False
        dp = self._glide.offset(t)
        return sol if dp is None else self._solution(t, dp, self._inherited.published)

    def _solution(self, t: float, dp: Optional[np.ndarray] = None, inherited_m2: float = 0.0) -> NavSolution:
        """The estimate at ``t``; ``dp``: published that far off it (:meth:`_publish`), its covariance grown by it;
        ``inherited_m2``: the GNSS error it carries, added to each horizontal axis."""
        return solution_at(t, self._prop, self._graph.kf, self.frame, self.gnss_state, self._imu_count == 0, dp,
                           inherited_m2)


class ImuScreen:
    """Drops non-finite or out-of-range IMU samples (:func:`imu_sample_ok`), counted, one event per burst."""

    def __init__(self, checks, counters: dict, event):
        self.amax2, self.wmax2 = checks.max_accel_mps2**2, checks.max_gyro_radps**2
        self.counters, self.event = counters, event
        self.burst = False

    def ok(self, m: ImuSample) -> bool:
        good = imu_sample_ok(m, self.amax2, self.wmax2)
        if not good:
            self.counters["imu_bad"] += 1
            if not self.burst:
                self.event(m.t if math.isfinite(m.t) else -1.0, "imu_rejected",
                           "non-finite or out-of-range IMU sample(s) dropped")
        self.burst = not good
        return good


def solution_at(t: float, prop: Propagator, kf, frame: LocalFrame, gnss_state, initial: bool,
                dp: Optional[np.ndarray] = None, inherited_m2: float = 0.0) -> NavSolution:
    """The output at ``t``: keyframe ``kf`` propagated; ``dp``: published that far off it (the glide), its
    covariance grown by ``dp dp^T``; ``inherited_m2`` added to the horizontal axes (:mod:`.gnss_error`).
    Position and covariance in geodetic form are derived when first read."""
    st = prop.predict(kf)
    p = np.asarray(st.position())
    state_kf, P_kf, snap = kf.state, kf.P, prop.snapshot()
    if dp is not None:
        p = p + dp

    def derive():
        P = propagate_covariance(state_kf.attitude().matrix(), P_kf, snap)
        if dp is not None:
            P[3:6, 3:6] += np.outer(dp, dp)
        return frame.enu_to_lla(p), with_inherited(P, inherited_m2, copy=False)

    flags = (("initial",) if initial else ()) + (() if dp is None else ("blending",))
    return NavSolution(t, p, np.asarray(st.velocity()), st.attitude().matrix(), gnss_state, flags, derive=derive)


def with_inherited(P: np.ndarray, inherited_m2: float, copy: bool = True) -> np.ndarray:
    """The 9x9 ``P`` with ``inherited_m2`` added to the east and north variances."""
    if not inherited_m2:
        return P
    P = np.array(P, float) if copy else P
    P[3, 3] += inherited_m2
    P[4, 4] += inherited_m2
    return P


def start_priors(init: InitialState, c: NavigatorConfig) -> tuple:
    """``(pose, bias, sig_pose, sig_bias)`` of the first keyframe from the alignment: its attitude (roll and
    pitch 0.02 rad, yaw as the alignment knows it), its position (the fit's residual, floored), its biases
    (the accelerometer's from the fit; the gyro's from a still period, when there was one, with its sigma)."""
    al = init.alignment
    att_sigma = np.r_[START_ATT_SIGMA_RAD[:2], max(al.yaw_sigma_rad, START_ATT_SIGMA_RAD[2])]
    pos_sigma = max(al.residual_rms_m, c.align.init_pos_sigma_floor_m)
    pose = gtsam.Pose3(gtsam.Rot3(init.R_enu_body), gtsam.Point3(*init.p_enu))
    gb, gb_sigma = init.gyro_bias_radps, init.gyro_bias_sigma_radps
    bg = np.zeros(3) if gb is None else np.asarray(gb, dtype=float)
    bias = gtsam.imuBias.ConstantBias(np.asarray(al.accel_bias_mps2, dtype=float), bg)
    sg = c.imu.gyro_bias_prior_radps if gb_sigma is None else min(gb_sigma, c.imu.gyro_bias_prior_radps)
    return (pose, bias, np.r_[att_sigma, np.full(3, pos_sigma)],
            np.r_[np.full(3, c.imu.accel_bias_prior_mps2), np.full(3, sg)])


def imu_sample_ok(m: ImuSample, amax2: float, wmax2: float) -> bool:
    """A sample with 3-vectors whose squared norms are under the bounds, at a finite time (NaN and inf fail
    these comparisons too)."""
    a, w = m.accel_mps2, m.gyro_radps
    return a.shape == (3,) and w.shape == (3,) and float(a @ a) < amax2 and float(w @ w) < wmax2 and math.isfinite(m.t)
