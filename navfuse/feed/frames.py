"""The live feed's camera frames: per frame, the visual fix, the overlay primitives and a KLV packet.

A frame is handled when the stream reaches its time (as ``navfuse replay``
does, with the same :class:`~navfuse.replay.FrameFeed`, so the fixes fused and
the poses that follow are the replay's): it is registered against the world at
the estimator's prediction and the fix fused or refused (a ``fix`` message
with its verdict); then the AR stage draws the scene at the newest output (the
pose ``navfuse overlay`` would use for that frame: the last one at or before
the frame's time) into a ``frame`` message keyed by the frame's timestamp, with
the URL of its image; and one MISB ST 0601 packet goes to the KLV sink.
"""
from __future__ import annotations

import socket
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


class FrameOutputs:
    def __init__(self, frames, world, route=None, targets=(), klv: Optional[KlvSink] = None):
        from navfuse.ar.run_overlay import OverlayStage
        from navfuse.replay import FrameFeed

        self.world = world
        self.feed = FrameFeed(frames, world)
        self.stage = OverlayStage(world, route, targets)
        self.klv = klv
        self.served: list = []  # the CameraFrames sent, by sequence number, for the page's image requests
        self.last_fix: Optional[tuple] = None  # (t, front end) of the newest accepted fix
        self.t_gnss: Optional[float] = None  # time of the newest GNSS fix offered to the estimator

    @classmethod
    def open(cls, frames_source, world_dir=None, route_file: Optional[str] = None,
             targets_file: Optional[str] = None, log: Optional[str] = None, klv: Optional[KlvSink] = None):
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
                   read_targets(targets_path) if targets_path else [], klv)

    def due(self, t: float):
        return self.feed.due(t)

    def on_frame(self, est, frame, latest) -> list[dict]:
        """The ``fix`` and ``frame`` messages of ``frame``; ``latest``: the newest output (a NavSolution) or None."""
        from navfuse.ar.run_overlay import hud_of

        row = self.feed.process(est, frame)
        out = [{"type": "fix", "v": SCHEMA_VERSION, **row}]
        if row["accepted"]:
            self.last_fix = (row["t"], row["source"])
        if latest is None:
            return out
        p_enu = self.world.frame.lla_to_enu(*latest.lla)
        sigma = np.asarray(latest.sigma_enu_m, float)
        denied = self.t_gnss is None or not (frame.t - 2.0 < self.t_gnss <= frame.t)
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
