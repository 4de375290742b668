"""The live feed's camera frames: per frame, the visual fix, the overlay primitives and a KLV packet.

A frame is handled when the stream reaches its time (as ``navfuse replay``
does, with the same :class:`~navfuse.replay.FrameFeed`, so the fixes fused and
the poses that follow are the replay's): it is registered against the world at
the estimator's prediction and the fix fused or refused (a ``fix`` message
with its verdict); then the AR stage draws the scene at the newest output (the
pose ``navfuse overlay`` would use for that frame: the last one at or before
the frame's time) into a ``frame`` message keyed by the frame's timestamp, with
the URL of its image; and one MISB ST 0601 packet goes to the KLV sink.

With a fix delay (``serve --fix-delay``, the default there) the registration
runs in a worker process instead, so the estimator's loop goes on publishing
poses meanwhile; the fix is fused, and the frame's messages sent, when the
stream reaches the frame's time plus the delay (:class:`~navfuse.replay.LateFixes`:
the same record as ``navfuse replay --fix-delay``, whatever the worker's speed).
"""
from __future__ import annotations

import asyncio
import socket
from concurrent.futures import Future
from dataclasses import replace
from pathlib import Path
from typing import Optional
from urllib.parse import urlparse

import numpy as np

from navfuse.feed.hub import SCHEMA_VERSION
from navfuse.geo import R_NED_ENU


class KlvSink:
    """ST 0601 packets to ``udp://HOST:PORT`` (one datagram each) or appended to a file."""

    def __init__(self, target: str):
        self.target = target
        self.sent = 0
        u = urlparse(target)
        if u.scheme == "udp":
            if not u.hostname or not u.port:
                raise ValueError(f"{target}: expected udp://HOST:PORT")
            self._addr = (u.hostname, u.port)
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._file = None
        else:
            Path(target).parent.mkdir(parents=True, exist_ok=True)
            self._sock = None
            self._file = open(target, "wb")

    def send(self, packet: bytes) -> None:
        if self._sock is not None:
            self._sock.sendto(packet, self._addr)
        else:
            self._file.write(packet)
        self.sent += 1

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
        if self._file is not None:
            self._file.close()


_FRONTS: Optional[dict] = None  # the worker process's front ends


def _worker_init(world_dir: str) -> None:
    global _FRONTS
    from navfuse.register.fix import OrthoFrontEnd
    from navfuse.register.render3d2d import RenderFrontEnd
    from navfuse.sim.world import load_world

    world = load_world(world_dir)
    _FRONTS = {"ortho": OrthoFrontEnd(world), "render": RenderFrontEnd(world)}


def _worker_ready() -> bool:
    return _FRONTS is not None


def _worker_register(job):
    from navfuse.replay import register_job

    return register_job(_FRONTS, job)


class FrameOutputs:
    def __init__(self, frames, world, route=None, targets=(), klv: Optional[KlvSink] = None,
                 fix_delay_s: float = 0.0, world_dir: Optional[str] = None):
        from navfuse.ar.run_overlay import OverlayStage
        from navfuse.replay import FrameFeed, LateFixes

        self.world = world
        self.feed = FrameFeed(frames, world)
        self.late = LateFixes(self.feed, fix_delay_s) if fix_delay_s > 0 else None
        self.world_dir = world_dir
        self._pool = None
        self.worker_failures = 0
        self.stage = OverlayStage(world, route, targets)
        self.klv = klv
        self.served: list = []  # the CameraFrames sent, by sequence number, for the page's image requests
        self.last_fix: Optional[tuple] = None  # (t, front end) of the newest accepted fix
        self.t_gnss: Optional[float] = None  # time of the newest GNSS fix offered to the estimator

    @classmethod
    def open(cls, frames_source, world_dir=None, route_file: Optional[str] = None,
             targets_file: Optional[str] = None, log: Optional[str] = None, klv: Optional[KlvSink] = None,
             fix_delay_s: float = 0.0):
        """From a frames.csv (or its directory) and the world (default: the frames' directory); the route to
        draw is ``route_file``, else the world's, else ``log``'s mission; the targets ``targets_file`` or the
        world's. Raises FramesError, TerrainError or RouteError naming the file."""
        from navfuse.ar.run_overlay import route_for
        from navfuse.io.frames import read_frames
        from navfuse.sim.route import read_targets
        from navfuse.sim.world import load_world

        frames, _ = read_frames(frames_source)
        fdir = Path(frames_source) if Path(frames_source).is_dir() else Path(frames_source).parent
        world = load_world(world_dir or fdir)
        targets_path = targets_file or world.targets_path
        return cls(frames, world, route_for(world, {"log": log}, route_file),
                   read_targets(targets_path) if targets_path else [], klv, fix_delay_s, str(world_dir or fdir))

    def due(self, t: float):
        return self.feed.due(t)

    def warm_up(self) -> None:
        """Warm up before the feed starts: the occlusion rays' scene (Open3D builds it at its first cast,
        0.2 s), and with a fix delay the registration worker, its world loaded, when this returns."""
        self.stage.los.visible(np.zeros(3), np.array([[0.0, 0.0, -1.0]]))
        if self.late is None or self._pool is not None:
            return
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        self._pool = ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"), initializer=_worker_init,
                                         initargs=(self.world_dir,))
        self._pool.submit(_worker_ready).result()

    def stop_worker(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None

    def on_frame(self, est, frame, latest) -> list[dict]:
        """The ``fix`` and ``frame`` messages of ``frame``; ``latest``: the newest output (a NavSolution) or None.

        With a fix delay, the registration is started instead and the messages come from :meth:`due_frames`.
        """
        denied = self.t_gnss is None or not (frame.t - 2.0 < self.t_gnss <= frame.t)
        if self.late is None:
            return self._messages(frame, self.feed.process(est, frame), latest, denied)

        def submit(job):
            try:
                future = self._pool.submit(_worker_register, replace(job, prior=None, anchor=None))
            except Exception as e:  # a broken pool (its process died): this frame gets no fix, the feed goes on
                future = Future()
                future.set_exception(e)
            return future, latest, denied

        row = self.late.start(est, frame, submit)
        return [] if row is None else self._messages(frame, row, latest, denied)

    async def due_frames(self, est, t: float) -> list[dict]:
        """The messages of the frames whose fix is due at ``t``: their registration awaited, the fix fused."""
        out = []
        if self.late is None:
            return out
        from navfuse.register.fix import FixResult

        for job, (future, latest, denied) in self.late.due(t):
            try:
                res = await asyncio.wrap_future(future)
            except Exception as e:  # the worker failed on this frame: no fix, said so in its row
                self.worker_failures += 1
                res = FixResult(job.frame.t, None, f"registration failed in the worker ({type(e).__name__}: {e})", {})
            out += self._messages(job.frame, self.feed.finish(est, job, res, late=True), latest, denied)
        return out

    def _messages(self, frame, row: dict, latest, denied: bool) -> list[dict]:
        from navfuse.ar.run_overlay import hud_of

        out = [{"type": "fix", "v": SCHEMA_VERSION, **row}]
        if row["accepted"]:
            self.last_fix = (row["t"], row["source"])
        if latest is None:
            return out
        p_enu = self.world.frame.lla_to_enu(*latest.lla)
        sigma = np.asarray(latest.sigma_enu_m, float)
        hud = hud_of(frame.t, latest.gnss_state, denied, self.last_fix, sigma)
        prims = self.stage.primitives(frame, p_enu, sigma, hud)
        seq = len(self.served)
        self.served.append(frame)
        out.append({"type": "frame", "v": SCHEMA_VERSION, "t": float(frame.t), "seq": seq,
                    "image": f"/frames/{seq}.jpg", "pose_t": float(latest.t), "prims": prims})
        if self.klv is not None:
            from navfuse.feed.klv_out import frame_packet

            self.klv.send(frame_packet(self.world, frame, tuple(float(x) for x in latest.lla),
                                       R_NED_ENU @ latest.R_enu_body))
        return out
