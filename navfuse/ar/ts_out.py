"""STANAG 4609 motion imagery out: H.264 with MISB ST 0604 time stamps and synchronous ST 0601 KLV in MPEG-2 TS.

What FMV tools (QGIS FMV, ArcGIS FMV, VLC for the picture) open, as a file
or as a UDP stream. The layout, and why:

- **Video**: H.264 by libx264 (PyAV) on PID 0x100, zero-latency (no
  B-frames: PTS = DTS, and a frame leaves the encoder when it enters, so a
  live stream lags by one frame), a key frame every second (a receiver that
  joins late shows pictures within a second). Each access unit carries an
  ST 0604 ``user_data_unregistered`` SEI (``MISPmicrosectime``) with the
  frame's precision time stamp in microseconds, before its first slice.
  The time status says "not locked": the stamps are the log's clock, not a
  UTC reference navfuse can vouch for.
- **Transport**: FFmpeg's mpegts muxer writes PAT/PMT (resent) and the PCR
  (every 20 ms of stream packets). PTS start at 1 s, so the PCR, which runs
  ahead of them, never has to be negative.
- **Metadata**: stanag4609's ``LiveTransportTransformer`` adds a synchronous
  KLVA stream (ST 1402: stream type 0x15 with its metadata descriptors) to the
  program, and writes each camera frame's ST 0601 packet as a metadata access
  unit whose PTS is that frame's. It goes in *ahead of* the frame's video
  bytes: the T-STD metadata buffer must hold it by its PTS, and one written
  after the frame arrives late (the verifier's ``main_buffer_underflow``).
- **Frame rate**: ST 1402 wants a PCR at least every 100 ms and PAT/PMT more
  than four times a second, and the muxer writes them only with packets. So
  frames go on a grid of at least ``min_rate_hz`` (10): the picture is
  repeated on the grid's ticks until the next frame, whose tick is its time
  rounded to the grid (a 2 Hz camera: each frame shown five times, its KLV
  sent with the first). A repeated picture's ST 0604 stamp is its tick's time
  (the stamps must increase, ST 0603), and the newest KLV packet is sent
  again once 0.5 s have passed without one (ST 1402 wants successive
  metadata PTS at most 0.7 s apart). A gap longer than ``max_fill_s`` is not
  filled (counted in ``gaps``): the stream then jumps, as the camera did.

The tests check what it writes with ``stanag4609-verify --profile structural``.
"""
from __future__ import annotations

import io
import math
from fractions import Fraction
from typing import Optional

import cv2
import numpy as np

from navfuse.io.addresses import ByteSink

VIDEO_PID = 0x100  # FFmpeg's first elementary PID
KLV_PID = 0x1F1
PTS_HZ = 90_000
START_PTS = PTS_HZ  # 1 s
TS_PACKET = 188


class TsOutError(ValueError):
    pass


class _Tap(io.RawIOBase):
    """The file object PyAV's muxer writes into: keeps the bytes for the transformer."""

    def __init__(self):
        super().__init__()
        self.chunks: list[bytes] = []

    def writable(self) -> bool:
        return True

    def write(self, b) -> int:
        self.chunks.append(bytes(b))
        return len(b)

    def take(self) -> bytes:
        data = b"".join(self.chunks)
        self.chunks.clear()
        return data


def insert_before_first_slice(access_unit: bytes, nal: bytes) -> bytes:
    """``nal`` (Annex B, with its start code) inserted before the first slice NAL unit (types 1 and 5) of an
    Annex B access unit; an SEI must precede the access unit's first VCL NAL unit (H.264 7.4.1.2.3)."""
    k = 0
    while True:
        k = access_unit.find(b"\x00\x00\x01", k)
        if k < 0 or k + 3 >= len(access_unit):
            raise TsOutError("an H.264 access unit without a slice")
        if access_unit[k + 3] & 0x1F in (1, 5):
            start = k - 1 if k > 0 and access_unit[k - 1] == 0 else k  # a 4-byte start code keeps its zero
            return access_unit[:start] + nal + access_unit[start:]
        k += 3


def grid_tick(t_s: float, t0_s: float, rate_hz: float, last_tick: Optional[int]) -> int:
    """The grid tick of a frame at ``t_s``: its time since ``t0_s`` rounded to the grid, and always after
    ``last_tick`` (two frames never share a tick; a clock that steps back does not reorder the video)."""
    tick = int(round((t_s - t0_s) * rate_hz))
    return tick if last_tick is None or tick > last_tick else last_tick + 1


class Stanag4609Writer:
    """``write(bgr, t_s, klv)`` per camera frame, then ``close()``; ``target``: a file or ``udp://HOST:PORT``.

    ``time_us`` of a frame is its ST 0604 stamp (default ``t_s`` in µs);
    ``klv`` its ST 0601 packet (None: none for this frame). ``rate_hz``: the
    camera's rate when known (the grid is then its smallest multiple of at
    least ``min_rate_hz``); else the grid is ``min_rate_hz``.
    """

    def __init__(self, target: str, rate_hz: Optional[float] = None, min_rate_hz: float = 10.0,
                 max_fill_s: float = 10.0, crf: int = 23):
        # Imported here, once: the stanag4609 package takes a second to import, which every command would pay
        import av
        from stanag4609.st0604 import encode_avc_timestamp_sei, encode_time_status
        from stanag4609.transport.metadata import synchronous_klv_stream
        from stanag4609.transport.processor import TimedKLVPacket
        from stanag4609.transport.psi import KLVCarriage
        from stanag4609.transport.transformer import LiveTransportTransformer

        self._av = av
        self._sei_of = encode_avc_timestamp_sei
        self._time_status = encode_time_status(locked=False)  # the log's clock, not a UTC reference
        self._klv_event = lambda packet, program, pts: TimedKLVPacket.from_bytes(
            packet, program_number=program, pid=KLV_PID, carriage=KLVCarriage.SYNCHRONOUS, pts=pts,
            metadata_service_id=0, random_access=True)
        base = rate_hz if rate_hz and rate_hz > 0 else min_rate_hz
        self.rate_hz = base * max(1, math.ceil(min_rate_hz / base - 1e-9))
        self.max_fill_s = max_fill_s
        self._crf = crf
        try:
            self._sink = ByteSink(target, datagram=7 * TS_PACKET)
        except (ValueError, OSError) as e:
            raise TsOutError(f"--ts-out {e}") from None
        self._tap = _Tap()
        self._container = av.open(self._tap, mode="w", format="mpegts",
                                  options={"mpegts_flags": "resend_headers", "pcr_period": "20",
                                           "flush_packets": "1"})
        # ST 1402 T-STD figures for the metadata stream, as stanag4609's own multiplexer declares them
        self._transformer = LiveTransportTransformer(additional_metadata_stream=synchronous_klv_stream(
            KLV_PID, metadata_input_leak_rate=1_000, metadata_buffer_size=200_000))
        self._stream = None
        self._t0: Optional[float] = None
        self._tick: Optional[int] = None
        self._last: Optional[tuple] = None  # (yuv, time_us, tick) of the newest camera frame
        self._klv: Optional[tuple] = None  # (packet, pts) of the newest KLV sent
        self.frames = 0  # camera frames written
        self.access_units = 0  # pictures encoded, repeats included
        self.klv_packets = 0
        self.gaps = 0
        self.bytes = 0

    def _open_stream(self, w: int, h: int) -> None:
        s = self._container.add_stream("libx264", rate=Fraction(self.rate_hz).limit_denominator(1000))
        s.width, s.height, s.pix_fmt = w, h, "yuv420p"
        s.time_base = s.codec_context.time_base = Fraction(1, PTS_HZ)
        s.thread_type, s.thread_count = "NONE", 1
        s.options = {"crf": str(self._crf), "preset": "veryfast", "tune": "zerolatency", "bf": "0",
                     "g": str(max(1, round(self.rate_hz))), "threads": "1"}
        self._stream = s

    def write(self, bgr: np.ndarray, t_s: float, klv: Optional[bytes] = None, time_us: Optional[int] = None) -> None:
        if not math.isfinite(t_s):
            raise TsOutError(f"a frame time of {t_s}")
        h, w = (bgr.shape[0] // 2) * 2, (bgr.shape[1] // 2) * 2
        if self._stream is None:
            self._open_stream(w, h)
            self._t0 = t_s
        elif (w, h) != (self._stream.width, self._stream.height):
            raise TsOutError(f"frame size changed from {self._stream.width}x{self._stream.height} to {w}x{h}")
        tick = grid_tick(t_s, self._t0, self.rate_hz, self._tick)
        if self._last is not None:
            fill = tick - self._tick - 1
            if fill > self.max_fill_s * self.rate_hz:
                self.gaps += 1
            else:
                yuv0, stamp0, tick0 = self._last
                for k in range(self._tick + 1, tick):
                    self._encode(yuv0, stamp0 + int(round((k - tick0) * 1e6 / self.rate_hz)), k, None)
        yuv = cv2.cvtColor(np.ascontiguousarray(bgr[:h, :w]), cv2.COLOR_BGR2YUV_I420)
        stamp = int(round(t_s * 1e6)) if time_us is None else int(time_us)
        self._last = (yuv, stamp, tick)
        self._encode(yuv, stamp, tick, klv)
        self.frames += 1

    def _pts(self, tick: int) -> int:
        return START_PTS + int(round(tick * PTS_HZ / self.rate_hz))

    def _encode(self, yuv: np.ndarray, time_us: int, tick: int, klv: Optional[bytes]) -> None:
        pts = self._pts(tick)
        frame = self._av.VideoFrame.from_ndarray(yuv, format="yuv420p")
        frame.pts, frame.time_base = pts, Fraction(1, PTS_HZ)
        sei = self._sei_of(time_us, time_status=self._time_status)
        if klv is None and self._klv is not None and pts - self._klv[1] >= PTS_HZ // 2:
            klv = self._klv[0]  # ST 1402: metadata PTS at most 0.7 s apart
        for packet in self._stream.encode(frame):
            self._mux(packet, sei)
        self._pump(klv, pts)
        if klv is not None:
            self._klv = (klv, pts)
        self._tick = tick
        self.access_units += 1

    def _mux(self, packet, sei: bytes) -> None:
        stamped = self._av.Packet(insert_before_first_slice(bytes(packet), sei))
        stamped.pts, stamped.dts, stamped.time_base = packet.pts, packet.dts, packet.time_base
        stamped.is_keyframe = packet.is_keyframe
        stamped.stream = self._stream
        self._container.mux(stamped)

    def _pump(self, klv: Optional[bytes], pts: Optional[int]) -> None:
        """The muxer's new bytes through the transformer, the frame's KLV ahead of its video."""
        data, out = self._tap.take(), []
        k = 0
        while self._transformer.program is None and k < len(data):  # the first PAT/PMT, before any video
            out.append(self._transformer.feed(data[k:k + TS_PACKET]).transport)
            k += TS_PACKET
        if klv is not None and self._transformer.program is not None:
            event = self._klv_event(klv, self._transformer.program.program_number, pts)
            out.append(self._transformer.emit_metadata(event).transport)
            self.klv_packets += 1
        if k < len(data):
            out.append(self._transformer.feed(data[k:]).transport)
        self._send(b"".join(out))

    def _send(self, data: bytes) -> None:
        if data:
            self._sink.send(data)
            self.bytes += len(data)

    def close(self) -> dict:
        """Flush the encoder and the transport; the writer's counts."""
        if self._stream is not None:
            for packet in self._stream.encode():
                self._mux(packet, b"")
        self._container.close()
        self._pump(None, None)
        self._send(self._transformer.finish().transport)
        self._sink.close()
        return {"target": self._sink.target, "frames": self.frames, "access_units": self.access_units,
                "klv_packets": self.klv_packets, "rate_hz": self.rate_hz, "gaps": self.gaps, "bytes": self.bytes}

    def abort(self) -> None:
        """Stop without a stream: nothing left behind (a file target is removed)."""
        self._sink.close()
        self._sink.remove()
