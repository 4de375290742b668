"""The overlay video as H.264 in MP4: what Chromium, Firefox and every player open.

OpenCV's ``VideoWriter`` with ``mp4v`` writes MPEG-4 part 2, which browsers
refuse (Chromium: ``DEMUXER_ERROR_NO_SUPPORTED_STREAMS``), so the report could
not play its own overlay. :class:`H264Writer` encodes through PyAV (FFmpeg's
libx264 in its wheel): yuv420p (the profile browsers decode), ``+faststart``
(the index first, so a page plays it while it loads), constant frame rate,
one encoder thread (the same frames give the same bytes). A frame whose width or
height is odd (yuv420p needs even ones) loses its last column or row.
"""
from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np


class H264Writer:
    def __init__(self, path, fps: float, crf: int = 20):
        import av

        self.path = Path(path)
        self._av = av
        self._container = av.open(str(self.path), mode="w", format="mp4", options={"movflags": "+faststart"})
        self._fps = Fraction(fps).limit_denominator(1000)
        self._crf = crf
        self._stream = None
        self.frames = 0

    def write(self, bgr: np.ndarray) -> None:
        h, w = (bgr.shape[0] // 2) * 2, (bgr.shape[1] // 2) * 2
        if self._stream is None:
            s = self._container.add_stream("libx264", rate=self._fps)
            s.width, s.height, s.pix_fmt = w, h, "yuv420p"
            s.options = {"crf": str(self._crf), "preset": "veryfast", "threads": "1"}
            s.thread_count = 1
            self._stream = s
        frame = self._av.VideoFrame.from_ndarray(np.ascontiguousarray(bgr[:h, :w]), format="bgr24")
        frame.pts = self.frames
        for packet in self._stream.encode(frame):
            self._container.mux(packet)
        self.frames += 1

    def close(self) -> None:
        if self._stream is not None:
            for packet in self._stream.encode():  # flush the encoder's delayed frames
                self._container.mux(packet)
        self._container.close()
