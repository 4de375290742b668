"""The one loop: a time-ordered record stream through an estimator, camera fixes on the way, into sinks.

For each record (:meth:`Pipeline.push`), in this order:

1. a reader's :class:`~navfuse.types.StreamEvent` becomes an event (from ``"reader"``);
2. a reference record (:class:`~navfuse.types.Truth`, ``OnboardEstimate``,
   ``AttitudeRef``) goes to the sinks with the newest output; the autopilot's
   attitude also to the estimator, which fuses it only where the IMU is too
   slow (:mod:`navfuse.fusion.attitude_aid`, an ``attitude_aided`` event);
3. camera frames whose time has come are registered at the estimator's
   prediction and their fixes fused (:mod:`navfuse.pipeline.frames`), then the
   late fixes whose time has come;
4. the record goes to the estimator; its outputs, the smoothed keyframes that
   left the window, the innovations and the new events go to the sinks.

``replay`` (the run directory), ``serve`` (the live feed) and the benches drive
this same class: ``run`` for a plain iterable, the live feed's event loop by
awaiting :meth:`Pipeline.ready` before each push (a registration in a worker
process), so both fuse every fix at the same record and give the same poses.

A sink implements any of the methods of :class:`Sink` (the others are no-ops).
"""
from __future__ import annotations

import asyncio
import math
from concurrent.futures import Future
from typing import Iterable, Optional

from navfuse.fusion.estimator import Estimator
from navfuse.pipeline.config import FixesConfig
from navfuse.pipeline.frames import FrameFeed, InlineRegistrar, LateFixes, register_job
from navfuse.types import AttitudeRef, CameraFrame, Event, GnssFix, NavSolution, OnboardEstimate, StreamEvent, Truth

REFERENCES = (Truth, OnboardEstimate, AttitudeRef)


class Sink:
    """What the pipeline hands on; override what you need."""

    def on_reference(self, rec, latest: Optional[NavSolution], est: Estimator) -> None:
        """A truth / onboard estimate / autopilot attitude record, with the newest output (None before one)."""

    def on_solution(self, sol: NavSolution) -> None:
        """Each output of the estimator, in order."""

    def on_fix(self, frame: CameraFrame, row: dict, context: tuple) -> None:
        """A camera frame's verdict (fixes.csv's row); ``context``: (newest output, newest GNSS fix time) at
        the frame's time."""

    def on_smoothed(self, est: Estimator, keyframes: list) -> None:
        """Keyframes that left the smoothing window, ``(t, p_enu, v_enu, R_enu_body, P)``."""

    def on_innovations(self, items: list) -> None:
        """``(t, source, NIS, dof, used)`` per absolute measurement."""

    def on_events(self, events: list) -> None:
        """New :class:`~navfuse.types.Event` records (reader, estimator), in the order they happened."""

    def close(self, pipeline: "Pipeline") -> None:
        """The stream ended and the estimator finished."""


class Pipeline:
    """One run's loop state: the estimator, the camera frames, the sinks (module docstring)."""

    def __init__(self, est: Estimator, name: str, sinks: Iterable[Sink] = (), frames=None, world=None,
                 fixes: Optional[FixesConfig] = None, registrar=None, faults=None):
        self.est, self.name = est, name
        self.sinks = list(sinks)
        fixes = fixes or FixesConfig()
        self.feed = FrameFeed(frames, world, fixes, faults=faults) if frames and world is not None else None
        self.late = None
        if self.feed is not None and fixes.delay_s > 0:
            self.late = LateFixes(self.feed, fixes.delay_s, registrar or InlineRegistrar(self.feed.sources))
        self.latest: Optional[NavSolution] = None
        self.t_gnss: Optional[float] = None  # the newest GNSS fix offered to the estimator
        self.t_first = self.t_last = None
        self.outputs = 0
        self._n_events = 0

    def push(self, rec) -> int:
        """One record through the loop; the number of outputs it produced."""
        if self.t_first is None:
            self.t_first = rec.t
            if self.feed is not None:
                self.feed.faults.t0 = rec.t  # the camera faults' windows count from here, as the GNSS attacks'
        self.t_last = rec.t
        if isinstance(rec, StreamEvent):
            self._emit([Event(round(rec.t, 6), rec.kind, rec.detail, "reader")])
            return 0
        if isinstance(rec, REFERENCES):
            for s in self.sinks:
                s.on_reference(rec, self.latest, self.est)
            if isinstance(rec, AttitudeRef):  # a measurement too, where the IMU is too slow (fusion/attitude_aid.py)
                self.est.step(rec)
                self._drain()
            return 0
        if self.feed is not None:
            self._frames_due(rec.t)
        if isinstance(rec, GnssFix):
            self.t_gnss = rec.t
            if self.feed is not None:
                self.feed.t_gnss = rec.t
        sols = self.est.step(rec)
        for sol in sols:
            self.latest = sol
            self.outputs += 1
            for s in self.sinks:
                s.on_solution(sol)
        self._drain()
        return len(sols)

    async def ready(self, t: float) -> None:
        """Await the worker's registrations due by ``t`` (a live feed's loop, before :meth:`push`)."""
        if self.late is None:
            return
        for h in self.late.waiting(t):
            if isinstance(h, Future):
                try:
                    await asyncio.wrap_future(h)
                except Exception:  # the registrar turns it into the frame's reason
                    pass

    def close(self) -> None:
        """The stream ended: the late fixes left, the estimator's last outputs, the sinks closed."""
        if self.late is not None:
            self._late_due(math.inf)
        self.est.finish()
        self._drain()
        for s in self.sinks:
            s.close(self)

    def _frames_due(self, t: float) -> None:
        feed, context = self.feed, (self.latest, self.t_gnss)
        for frame in feed.due(t):
            if self.late is None:
                job = feed.begin(self.est, frame)
                row = job if isinstance(job, dict) else feed.finish(self.est, job, register_job(feed.sources, job))
                self._fix(frame, row, context)
            else:
                row = self.late.start(self.est, frame, context)
                if row is not None:
                    self._fix(frame, row, context)
        if self.late is not None:
            self._late_due(t)

    def _late_due(self, t: float) -> None:
        for job, handle, context in self.late.due(t):
            res = self.late.registrar.result(job, handle)
            self._fix(job.frame, self.feed.finish(self.est, job, res, late=True), context)

    def _fix(self, frame, row: dict, context: tuple) -> None:
        for s in self.sinks:
            s.on_fix(frame, row, context)
        said = self.feed.trust.events
        if said:
            self._emit([Event(round(t, 6), kind, detail, self.name) for t, kind, detail in said])
            said.clear()

    def _drain(self) -> None:
        est = self.est
        smoothed = est.drain_smoothed()
        if smoothed:
            for s in self.sinks:
                s.on_smoothed(est, smoothed)
        innovations = est.drain_innovations()
        if innovations:
            for s in self.sinks:
                s.on_innovations(innovations)
        if self._n_events < len(est.events):
            new = [Event.of(e, self.name) for e in est.events[self._n_events:]]
            self._n_events = len(est.events)
            self._emit(new)

    def _emit(self, events: list) -> None:
        for s in self.sinks:
            s.on_events(events)


def run(pipeline: Pipeline, records: Iterable) -> Pipeline:
    """Every record of ``records`` through ``pipeline``, then close it."""
    for rec in records:
        pipeline.push(rec)
    pipeline.close()
    return pipeline
