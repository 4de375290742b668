"""The overlay video as H.264 in MP4: what Chromium, Firefox and every player open.

OpenCV's ``VideoWriter`` with ``mp4v`` writes MPEG-4 part 2, which browsers
refuse (Chromium: ``DEMUXER_ERROR_NO_SUPPORTED_STREAMS``), so the report could
not play its own overlay. :class:`H264Writer` encodes through PyAV (FFmpeg's
libx264 in its wheel): yuv420p (the profile browsers decode), ``+faststart``
(the index first, so a page plays it while it loads), constant frame rate,
one encoder thread. The bytes are not yet reproducible: now and then one of
several writers of the same frames in one process gives a stream one byte
longer (a different rate-control decision); not understood yet. A frame whose
width or height is odd (yuv420p needs even ones) loses its last column or row.
"""
from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import cv2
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
            # One thread everywhere (x264's own, its lookahead, FFmpeg's frame threads).
            s.thread_type = "NONE"
            s.thread_count = 1
            s.options = {"crf": str(self._crf), "preset": "veryfast", "threads": "1",
                         "x264-params": "threads=1:lookahead-threads=1:sliced-threads=0"}
            self._stream = s
        # BGR to I420 by OpenCV, not by FFmpeg's swscale inside PyAV, whose output varied from one writer to
        # the next in one process (every decoded frame different).
        yuv = cv2.cvtColor(np.ascontiguousarray(bgr[:h, :w]), cv2.COLOR_BGR2YUV_I420)
        frame = self._av.VideoFrame.from_ndarray(yuv, format="yuv420p")
        frame.pts = self.frames
        for packet in self._stream.encode(frame):
            self._container.mux(packet)
        self.frames += 1

    def close(self) -> None:
        if self._stream is not None:
            for packet in self._stream.encode():  # flush the encoder's delayed frames
                self._container.mux(packet)
        self._container.close()
