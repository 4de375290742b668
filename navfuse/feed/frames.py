"""The live feed's camera frames: per frame, the visual fix, the overlay primitives and a KLV packet.

A frame is handled when the stream reaches its time, by the same loop as
``navfuse replay`` (:mod:`navfuse.pipeline.run`), so the fixes fused and the
poses that follow are the replay's: it is registered against the world at
the estimator's prediction and the fix fused or refused (a ``fix`` message
with its verdict); then the AR stage draws the scene at the newest output (the
pose ``navfuse overlay`` would use for that frame: the last one at or before
the frame's time) into a ``frame`` message keyed by the frame's timestamp, with
the URL of its image; one MISB ST 0601 packet goes to the KLV sink; and
with a STANAG 4609 writer (``serve --ts-out``) the drawn frame and that packet
go out as MPEG-TS (:mod:`navfuse.ar.ts_out`).

With a fix delay (``serve --fix-delay``, the default there) the registration
runs in a worker process instead, so the estimator's loop goes on publishing
poses meanwhile; the fix is fused, and the frame's messages sent, when the
stream reaches the frame's time plus the delay (:class:`~navfuse.pipeline.frames.LateFixes`:
the same record as ``navfuse replay --fix-delay``, whatever the worker's speed).
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np

from navfuse.ar.klv_out import frame_packet
from navfuse.ar.overlay import draw
from navfuse.ar.run_overlay import OverlayStage, hud_of, route_for
from navfuse.ar.ts_out import Stanag4609Writer
from navfuse.io.addresses import ByteSink
from navfuse.feed.hub import SCHEMA_VERSION
from navfuse.geo import R_NED_ENU
from navfuse.io.frames import load_image, read_frames
from navfuse.io.route import read_targets
from navfuse.pipeline.config import FixesConfig
from navfuse.pipeline.frames import PoolRegistrar
from navfuse.pipeline.run import Sink
from navfuse.terrain.world import load_world


class FrameOutputs(Sink):
    """A pipeline sink (:class:`navfuse.pipeline.run.Sink`): each frame's ``fix`` and ``frame`` messages, its KLV.

    ``publish(msg)`` is set by the feed's producer (the hub, with the record's
    arrival time). With ``fixes.delay_s > 0`` the registrations run in a worker
    process (:meth:`registrar`, started by :meth:`warm_up`).
    """

    def __init__(self, frames, world, route=None, targets=(), klv: Optional[ByteSink] = None,
                 fixes: Optional[FixesConfig] = None, world_dir: Optional[str] = None,
                 ts: Optional[Stanag4609Writer] = None):
        self.frames = list(frames)
        self.world = world
        self.fixes = fixes or FixesConfig()
        self.world_dir = world_dir
        self._pool: Optional[PoolRegistrar] = None
        self.stage = OverlayStage(world, route, targets)
        self.klv = klv
        self.ts = ts
        self.ts_stats: Optional[dict] = None
        self.publish = None  # set by the producer
        self.served: list = []  # the CameraFrames sent, by sequence number, for the page's image requests
        self.last_fix: Optional[tuple] = None  # (t, front end) of the newest accepted fix
        self.n_frames = 0

    @classmethod
    def open(cls, frames_source, world_dir=None, route_file: Optional[str] = None,
             targets_file: Optional[str] = None, log: Optional[str] = None, klv: Optional[ByteSink] = None,
             fixes: Optional[FixesConfig] = None, ts: Optional[Stanag4609Writer] = None):
        """From a frames.csv (or its directory) and the world (default: the frames' directory); the route to
        draw is ``route_file``, else the world's, else ``log``'s mission; the targets ``targets_file`` or the
        world's. Raises FramesError, TerrainError or RouteError naming the file."""
        frames, _ = read_frames(frames_source)
        fdir = Path(frames_source) if Path(frames_source).is_dir() else Path(frames_source).parent
        world = load_world(world_dir or fdir)
        targets_path = targets_file or world.targets_path
        return cls(frames, world, route_for(world, {"log": log}, route_file),
                   read_targets(targets_path) if targets_path else [], klv, fixes, str(world_dir or fdir), ts)

    @property
    def worker_failures(self) -> int:
        return self._pool.failures if self._pool is not None else 0

    def warm_up(self) -> None:
        """Warm up before the feed starts: the occlusion rays' scene (Open3D builds it at its first cast,
        0.2 s), and with a fix delay the registration worker, its world loaded, when this returns."""
        self.stage.los.visible(np.zeros(3), np.array([[0.0, 0.0, -1.0]]))
        if self.fixes.delay_s > 0 and self._pool is None:
            self._pool = PoolRegistrar(self.world_dir, self.fixes)

    def registrar(self):
        """The worker's registrar (None: register inline)."""
        return self._pool

    def stop_worker(self) -> None:
        if self._pool is not None:
            self._pool.close()

    def close_outputs(self) -> None:
        """Close the KLV sink and finish the MPEG-TS (its counts in ``ts_stats``)."""
        if self.klv is not None:
            self.klv.close()
        if self.ts is not None:
            self.ts_stats = self.ts.close()

    def on_fix(self, frame, row: dict, context: tuple) -> None:
        """The ``fix`` and ``frame`` messages of ``frame``; ``context``: (newest output, newest GNSS fix time)."""
        latest, t_gnss = context
        denied = t_gnss is None or not (frame.t - 2.0 < t_gnss <= frame.t)
        for msg in self._messages(frame, row, latest, denied):
            self.n_frames += msg["type"] == "frame"
            self.publish(msg)

    def _messages(self, frame, row: dict, latest, denied: bool) -> list[dict]:
        out = [{"type": "fix", "v": SCHEMA_VERSION, **{k: v for k, v in row.items() if k != "quality"}}]
        if row["accepted"]:
            self.last_fix = (row["t"], row["source"])
        if latest is None or "aligning" in latest.flags:  # no overlay on a provisional pose (run_overlay.py)
            return out
        p_enu = self.world.frame.lla_to_enu(*latest.lla)
        sigma = np.asarray(latest.sigma_enu_m, float)
        hud = hud_of(frame.t, latest.gnss_state, denied, self.last_fix, sigma)
        prims = self.stage.primitives(frame, p_enu, sigma, hud)
        seq = len(self.served)
        self.served.append(frame)
        out.append({"type": "frame", "v": SCHEMA_VERSION, "t": float(frame.t), "seq": seq,
                    "image": f"/frames/{seq}.jpg", "pose_t": float(latest.t), "prims": prims})
        if self.klv is not None or self.ts is not None:
            packet = frame_packet(self.world, frame, tuple(float(x) for x in latest.lla), R_NED_ENU @ latest.R_enu_body)
            if self.klv is not None:
                self.klv.send(packet)
            img = load_image(frame) if self.ts is not None else None
            if img is not None:
                self.ts.write(draw(img, prims), frame.t, packet)
        return out
