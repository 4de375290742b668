"""Camera frames in the loop: each frame registered at the estimator's prediction, its fix judged and fused.

When the stream reaches a frame's time (:meth:`FrameFeed.due`), the prior is
the estimator's own prediction there (so a drifted or spoofed estimate is what
the front end must correct), moved from the navigator's ENU frame into the
world's through ECEF. The first fix source that suits the view
(:func:`navfuse.register.base.choose`) registers the frame; the pipeline then

- fuses an accepted fix (moved back into the navigator's frame);
- hands a good registration refused only for disagreeing with the prior to the
  integrity monitor as evidence (``observe_fix``);
- overrules the prior when two good registrations within
  ``overrule_window_s`` agree with each other and not with it (an
  overconfident drift): the estimator is softened and the fix taken.

Neither the camera nor the GNSS convicts the other alone
(:mod:`navfuse.gnss.crosscheck`): a camera stream is evidence against the GNSS
and may overrule the prior only once vouched for (its fixes agreed with a
trusted GNSS and have not jumped since against the IMU's motion); a fix that
jumps while the GNSS is trusted is refused. Faults of the camera fixes
(``camstep``, ``camburst``: :mod:`navfuse.register.faults`) are made here, before
the front end's gate against the prior. Each source's covariance is scaled by
what its fixes showed against the trusted GNSS (``CameraTrust.scale``).

With the GNSS in doubt (suspect, rejected) the prior is too: the Mahalanobis
gate is off and the navigator's robust factor decides.

Every frame gives a row of fixes.csv (positions in the *world's* ENU frame):
the fix, or the reason there is none.

Late fixes (:class:`LateFixes`): with ``delay_s > 0`` each registration may run
off the estimator's path (a worker process, :class:`PoolRegistrar`) and its fix
is fused ``delay_s`` of *log* time after the frame, into a keyframe the
estimator kept at the frame's time, so a replay and a live feed fuse every
fix at the same record and give the same poses, whatever the worker's speed.
"""
from __future__ import annotations

import math
import re
from collections import deque
from concurrent.futures import Future
from dataclasses import dataclass, replace
from typing import Optional

import numpy as np

from navfuse.fusion.estimator import LATE_FIXES, OBSERVE_FIX, SOFTEN, has
from navfuse.gnss.crosscheck import CameraTrust
from navfuse.pipeline.config import FixesConfig
from navfuse.register.base import FixResult, choose, rescaled
from navfuse.register.faults import CameraFaults
from navfuse.terrain.world import load_world  # in the worker process only
from navfuse.types import CameraFrame, GnssState, NavSolution


GNSS_HELD_S = 2.0  # a trusted GNSS holds the prediction while its newest fix is at most this old


@dataclass
class FrameJob:
    """A frame to register: what the estimator said at its time (the prior, world ENU) and the source chosen."""

    frame: CameraFrame
    prior: NavSolution
    p_world: np.ndarray
    P_world: np.ndarray
    gate: bool
    source: str
    why: str
    R_w_n: np.ndarray  # navigator ENU -> world ENU
    anchor: Optional[tuple] = None  # the estimator's keyframe handle for a late fix


def register_job(sources: dict, job: FrameJob) -> FixResult:
    """The registration itself (pure work on the job's inputs; a worker process may run it)."""
    res = sources[job.source].register(job.frame, job.p_world, job.P_world, gate=job.gate)
    res.quality["front_end_choice"] = job.why
    return res


class InlineRegistrar:
    """Registers each job at once, on the caller's path."""

    def __init__(self, sources: dict):
        self.sources = sources
        self.failures = 0

    def submit(self, job: FrameJob):
        return register_job(self.sources, job)

    def result(self, job: FrameJob, handle) -> FixResult:
        return handle


_WORKER_SOURCES: Optional[dict] = None  # a worker process's fix sources


def _worker_init(world_dir: str, fixes: FixesConfig) -> None:
    global _WORKER_SOURCES

    world = load_world(world_dir)
    _WORKER_SOURCES = fixes.build(world)


def _worker_ready() -> bool:
    return _WORKER_SOURCES is not None


def _worker_register(job: FrameJob) -> FixResult:
    return register_job(_WORKER_SOURCES, job)


class PoolRegistrar:
    """Registers jobs in one worker process (its own world and sources), so the estimator's loop never waits.

    ``submit`` returns a future; a caller on an event loop awaits it
    (:meth:`navfuse.pipeline.run.Pipeline.ready`) before :meth:`result` takes it. A worker that fails on a
    frame gives that frame no fix, with the reason in its row.
    """

    def __init__(self, world_dir: str, fixes: FixesConfig):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        self._pool = ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"), initializer=_worker_init,
                                         initargs=(world_dir, fixes))
        self._pool.submit(_worker_ready).result()
        self.failures = 0

    def submit(self, job: FrameJob) -> Future:
        try:
            return self._pool.submit(_worker_register, replace(job, prior=None, anchor=None))
        except Exception as e:  # a broken pool (its process died): this frame gets no fix, the run goes on
            future: Future = Future()
            future.set_exception(e)
            return future

    def result(self, job: FrameJob, future: Future) -> FixResult:
        try:
            return future.result()
        except Exception as e:
            self.failures += 1
            return FixResult(job.frame.t, None, f"registration failed in the worker ({type(e).__name__}: {e})", {})

    def close(self) -> None:
        self._pool.shutdown(cancel_futures=True)


class FrameFeed:
    """Camera frames in time order, registered against the world when the stream reaches their time.

    :meth:`begin` and :meth:`finish` give each frame's fixes.csv row as a dict
    (also the live feed's ``fix`` message, less ``quality``).
    """

    def __init__(self, frames, world, fixes: FixesConfig, sources: Optional[dict] = None,
                 faults: Optional[CameraFaults] = None):
        self.frames = list(frames)
        self.k = 0
        self.world = world
        self.fixes = fixes
        self.sources = sources if sources is not None else fixes.build(world)
        self.faults = faults or CameraFaults([])
        self.trust = CameraTrust()
        self.t_gnss = -math.inf  # the newest GNSS fix the estimator was given (the pipeline sets it)
        self.counts = {"frames": 0, "fixes": 0, "no_prior": 0, "prior_overruled": 0, "jumps_refused": 0,
                       "faulty": 0, "faulty_fused": 0,
                       "by_source": {k: {"frames": 0, "fixes": 0} for k in self.sources}}
        self.reasons: dict[str, int] = {}
        self._last_offset = None  # (t, candidate - prior) of the last fix refused for disagreeing

    def due(self, t: float):
        while self.k < len(self.frames) and self.frames[self.k].t <= t:
            self.k += 1
            yield self.frames[self.k - 1]

    def begin(self, est, frame, anchor: bool = False):
        """What happens at the frame's time: the prior (the prediction) and the source, as a :class:`FrameJob`;
        or, when there is no prior, the frame's row. ``anchor``: the fix will be fused later (:meth:`finish`
        with ``late``), so the estimator keeps a keyframe at the frame's time for it."""
        self.counts["frames"] += 1
        prior = est.predict(frame.t)
        if prior is None or est.frame is None:
            self.counts["no_prior"] += 1
            return self._row(frame, "-", None, "the estimator is not initialised", None, {})
        # The navigator's ENU frame (its first fix) and the world's differ: go through ECEF.
        wf, nf = self.world.frame, est.frame
        R_w_n = wf.R_enu_ecef @ nf.R_enu_ecef.T
        p_world = wf.ecef_to_enu(nf.enu_to_ecef(prior.p_enu))
        P = R_w_n @ np.asarray(prior.covariance)[3:6, 3:6] @ R_w_n.T
        in_doubt = est.gnss_state in (GnssState.SUSPECT, GnssState.REJECTED)
        source, why = choose(self.sources, frame, p_world)
        self.counts["by_source"][source]["frames"] += 1
        handle = est.anchor(frame.t) if anchor and has(est, LATE_FIXES) else None
        return FrameJob(frame, prior, p_world, P, not in_doubt, source, why, R_w_n, handle)

    def finish(self, est, job: FrameJob, res: FixResult, late: bool = False) -> dict:
        """Judge the registration ``res`` of ``job``, fuse its fix (``late``: into the keyframe anchored then);
        the frame's row."""
        frame, source = job.frame, job.source
        if self.faults:
            res = self.faults.apply(res, job.p_world, job.P_world, job.gate, self.sources[source].cfg)
        res, vouched = self._cross_check(est, job, res)
        if vouched or est.gnss_state != GnssState.TRUSTED:
            res = self._maybe_overrule(est, job, res)
        else:
            self._last_offset = None
        faulty = "fault_enu" in res.quality
        self.counts["faulty"] += faulty
        if res.fix is not None:
            self.counts["faulty_fused"] += faulty
            fix = self._to_nav(est, job, res.fix)
            fix.fusion_scale = self.trust.fusion_scale(source, frame.t)
            res.quality["fusion_scale"] = round(fix.fusion_scale, 2)
            if not vouched:  # the monitor's cross-check hears only a vouched stream
                fix.quality["unvouched"] = True
            if late and has(est, LATE_FIXES):
                est.fuse_late(fix, job.anchor, job.prior)
            else:
                est.step(fix)
            self.counts["fixes"] += 1
            self.counts["by_source"][source]["fixes"] += 1
        elif res.candidate is not None and vouched and has(est, OBSERVE_FIX):
            est.observe_fix(self._to_nav(est, job, res.candidate))  # evidence for the integrity monitor, not fused
        key = re.sub(r"[-+]?\d+(\.\d+)?", "N", res.reason.split(" (")[0]) if res.fix is None else res.reason
        self.reasons[key] = self.reasons.get(key, 0) + 1
        return self._row(frame, source, res.fix, res.reason, job.p_world, res.quality)

    def _cross_check(self, est, job: FrameJob, res: FixResult) -> tuple:
        """``(res, vouched)``: the registration judged by :class:`CameraTrust` (module docstring), its covariance
        scaled by the source's calibration; a fix that jumped while the GNSS is trusted becomes a refusal."""
        found = res.fix if res.fix is not None else res.candidate
        # The prediction is the GNSS's only while its fixes are coming in (a denial leaves the state trusted).
        trusted = est.gnss_state == GnssState.TRUSTED and job.frame.t - self.t_gnss <= GNSS_HELD_S
        if found is None:
            return res, self.trust.vouched(job.source, job.frame.t)
        nav = self._to_nav(est, job, found)
        P_pred = np.asarray(job.prior.covariance)[3:6, 3:6]
        v = self.trust.judge(job.frame.t, job.source, nav.T_enu_body, nav.covariance, job.prior.p_enu, P_pred,
                             trusted, getattr(est, "gnss_quiet", trusted))
        res = rescaled(res, self.trust.scale(job.source), job.p_world, job.P_world, job.gate,
                       self.sources[job.source].cfg)
        res.quality["camera_vouched"] = v.vouched
        if v.nis_continuity is not None:
            res.quality["continuity_nis"] = round(v.nis_continuity, 2)
        if v.jump and res.fix is not None:
            self.counts["jumps_refused"] += 1
            res = replace(res, fix=None, candidate=res.fix,
                          reason=f"jumped against the IMU's motion (continuity NIS {v.nis_continuity:.0f}) while "
                                 f"the GNSS agrees with it")
        return res, v.vouched

    def _maybe_overrule(self, est, job: FrameJob, res: FixResult) -> FixResult:
        """Two good registrations in a row that agree with each other and not with the prior: the prior is the
        one that is wrong (an overconfident drift). Loosen it, take the fix."""
        good = res.fix if res.fix is not None else res.candidate
        far = good is not None and res.quality.get("mahalanobis2", 0.0) > self.sources[job.source].cfg.chi2_gate
        if not far:
            self._last_offset = None
            return res
        t = job.frame.t
        offset = good.T_enu_body - job.p_world
        sig = math.sqrt(float(np.trace(good.covariance[:2, :2])))
        last, self._last_offset = self._last_offset, (t, offset)
        if last is None or t - last[0] >= self.fixes.overrule_window_s or \
                np.linalg.norm(offset[:2] - last[1][:2]) >= 3 * sig:
            return res
        if has(est, SOFTEN):
            est.soften(t, f"camera fixes {np.linalg.norm(offset[:2]):.0f} m from the prediction, twice in a row")
        self.counts["prior_overruled"] += 1
        self._last_offset = None
        if res.fix is None:
            res = replace(res, fix=res.candidate, reason="accepted: overruled the prior")
        return res

    def _to_nav(self, est, job: FrameJob, fix):
        """A fix in the world's ENU moved into the navigator's."""
        wf, nf, R_w_n = self.world.frame, est.frame, job.R_w_n
        p_nav = nf.ecef_to_enu(wf.enu_to_ecef(fix.T_enu_body))
        return type(fix)(fix.t, p_nav, R_w_n.T @ fix.covariance @ R_w_n, fix.source, fix.quality)

    def _row(self, frame, source, fix, reason, prior_p, quality) -> dict:
        sig = math.sqrt(0.5 * (fix.covariance[0, 0] + fix.covariance[1, 1])) if fix is not None else math.nan
        row = {"t": float(frame.t), "source": source, "accepted": fix is not None, "reason": reason,
               "enu": None if fix is None else [float(x) for x in fix.T_enu_body],
               "sigma_h_m": None if fix is None else float(sig),
               "prior_enu": None if prior_p is None else [float(x) for x in prior_p], "quality": quality}
        return row


class LateFixes:
    """Frames whose fix is fused ``delay_s`` of log time after the frame (module docstring).

    ``start`` takes what the frame's time decides (:meth:`FrameFeed.begin`, an
    anchored keyframe) and submits its registration; ``due(t)`` gives back the
    jobs whose time came with their registrar handles.
    """

    def __init__(self, feed: FrameFeed, delay_s: float, registrar):
        self.feed, self.delay_s, self.registrar = feed, float(delay_s), registrar
        self._pending: deque = deque()

    def start(self, est, frame, context=None) -> Optional[dict]:
        """Begin ``frame``; the row now when there is nothing to register. ``context`` comes back with it."""
        job = self.feed.begin(est, frame, anchor=True)
        if isinstance(job, dict):
            return job
        self._pending.append((frame.t + self.delay_s, job, self.registrar.submit(job), context))
        return None

    def waiting(self, t: float) -> list:
        """The handles of the registrations due at or before ``t`` (an event loop awaits the futures among them)."""
        return [h for due, _, h, _ in self._pending if due <= t]

    def due(self, t: float):
        """``(job, handle, context)`` of every fix due at or before ``t`` (``inf``: all that are left)."""
        while self._pending and self._pending[0][0] <= t:
            _, job, handle, context = self._pending.popleft()
            yield job, handle, context
