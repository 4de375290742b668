"""A live MAVLink link as a record stream: the same typed records as :class:`navfuse.io.logs.LogReader`.

``LiveReader("udpin:0.0.0.0:14550")`` (any pymavlink URL: ``udpin:``, ``tcp:``,
a serial device) opens the link and yields records as the vehicle sends them.
The first messages are held back until the sources can be chosen as a log's
prescan chooses them (:func:`~navfuse.io.logs.tlog.choose_mav_sources`: the
first ``warmup_imu`` IMU messages of a stream that is alive, or ``warmup_s``
of wall time), then decoded by the same :class:`~navfuse.io.logs.tlog.MavDecoder`
and ordered by the same clock and re-ordering buffer, with a short window
(a link does not deliver minutes late; the window is latency).

A message that fails its CRC is counted (``stats.decode_errors``) and skipped.
The stream ends when :meth:`stop` is called or after ``idle_timeout_s``
without a message (None: never).
"""
from __future__ import annotations

import socket
import sys
import threading
import time
from collections import Counter
from typing import Any, Callable, Iterator, Optional

from navfuse.io.logs.base import PRESCAN_IMU_FRAMES, ReaderStats, ordered_stream
from navfuse.io.logs.tlog import MAV_GNSS_TYPES, MAV_IMU_TYPES, MavDecoder, _dialect, choose_mav_sources

FORMAT_LIVE = "mavlink-live"


def is_live_url(source: str) -> bool:
    """True for a pymavlink link URL (``udpin:``, ``udp:``, ``tcp:``, ``tcpin:``, ``serial:``), not a file."""
    return source.split(":", 1)[0] in ("udpin", "udp", "udpout", "tcp", "tcpin", "serial")


SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33 if sys.platform.startswith("linux") else None)  # Python lacks it


def enlarge_receive_buffer(sock, n_bytes: int = 8 << 20) -> Optional[int]:
    """Ask for a UDP socket's receive buffer of ``n_bytes`` and return what the kernel gave (None: not a UDP
    socket). An IMU burst while the estimator holds the interpreter must wait in the kernel, not be dropped:
    the default (about 200 KB, some 500 datagrams) holds a quarter of a second at 2 000 messages/s.
    SO_RCVBUFFORCE passes ``net.core.rmem_max`` where the process may (CAP_NET_ADMIN); otherwise SO_RCVBUF,
    which the kernel caps there."""
    if not isinstance(sock, socket.socket) or sock.type != socket.SOCK_DGRAM:
        return None
    for opt in (SO_RCVBUFFORCE, socket.SO_RCVBUF):
        if opt is None:
            continue
        try:
            sock.setsockopt(socket.SOL_SOCKET, opt, n_bytes)
            break
        except OSError:
            continue
    return int(sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))


MAX_WARMUP_FRAMES = 20_000  # frames held while no IMU has been heard


class LiveReader:
    def __init__(self, url: str, sysid: Optional[int] = None, imu_source: Optional[str] = None,
                 gnss_source: Optional[str] = None, reorder_window_s: float = 0.05,
                 idle_timeout_s: Optional[float] = None, warmup_imu: int = PRESCAN_IMU_FRAMES, warmup_s: float = 5.0,
                 raw_imu_scale: float = 1.0):
        self.url = url
        self.stats = ReaderStats(format=FORMAT_LIVE)
        self._sysid, self._imu_source, self._gnss_source = sysid, imu_source, gnss_source
        self._reorder_window_s = reorder_window_s
        self._idle_timeout_s = idle_timeout_s
        self._warmup_imu, self._warmup_s = warmup_imu, warmup_s
        self._raw_imu_scale = raw_imu_scale
        self._stop = threading.Event()
        self._conn = None
        self.bad_frames = 0
        self.receive_buffer_bytes: Optional[int] = None

    def open(self) -> None:
        """Open the link now (a ``udpin:`` socket is bound when this returns)."""
        from pymavlink import mavutil

        if self._conn is None:
            self._conn = mavutil.mavlink_connection(self.url)
            self._conn.mav = _dialect().MAVLink(self._conn)  # MAVLink 1 and 2, every message we know
            self._conn.mav.robust_parsing = True
            self.receive_buffer_bytes = enlarge_receive_buffer(getattr(self._conn, "port", None))
            if self.receive_buffer_bytes is not None and self.receive_buffer_bytes < 1 << 20:
                self.stats.warnings.append(
                    f"the link's UDP receive buffer is {self.receive_buffer_bytes // 1024} KB (net.core.rmem_max): "
                    "messages that arrive while the estimator is busy may be lost (raise rmem_max)")

    @property
    def lost(self) -> int:
        """Messages the link lost, from the gaps in MAVLink's per-sender sequence numbers."""
        return int(getattr(self._conn, "mav_loss", 0) or 0)

    def stop(self) -> None:
        self._stop.set()

    def _frames(self) -> Iterator[tuple]:
        """``(arrival_s, sysid, compid, msgid, name, msg, payload)`` as the link delivers them."""
        self.open()
        conn = self._conn
        last = time.monotonic()
        while not self._stop.is_set():
            msg = conn.recv_match(blocking=True, timeout=0.05)
            now = time.monotonic()
            if msg is None:
                if self._idle_timeout_s is not None and now - last > self._idle_timeout_s:
                    return
                continue
            last = now
            name = msg.get_type()
            if name == "BAD_DATA":
                self.bad_frames += 1
                self.stats.decode_errors += 1
                continue
            yield time.time(), msg.get_srcSystem(), msg.get_srcComponent(), msg.get_msgId(), name, msg, \
                msg.get_payload() or b""

    def _choose(self, held: list) -> None:
        imu_count: Counter = Counter()
        alive: set = set()
        gnss_seen: Counter = Counter()
        for _a, sid, cid, _id, name, msg, _p in held:
            if name in MAV_IMU_TYPES:
                imu_count[(sid, cid, name)] += 1
                if (msg.xacc ** 2 + msg.yacc ** 2 + msg.zacc ** 2) > 0:
                    alive.add((sid, cid, name))
            elif name in MAV_GNSS_TYPES:
                gnss_seen[(sid, name)] += 1
        self._sysid, self._compid, self._imu_source, self._gnss_source = choose_mav_sources(
            imu_count, alive, gnss_seen, self._sysid, self._imu_source, self._gnss_source)
        s = self.stats
        s.sysid, s.imu_source, s.gnss_source = self._sysid, self._imu_source, self._gnss_source

    def __iter__(self) -> Iterator[Any]:
        yield from ordered_stream(self._decoded, self._raw_imu_scale, self._reorder_window_s, self.stats)

    def _decoded(self, vehicle) -> Iterator[tuple]:
        frames = self._frames()
        # The warm-up counts from the first frame, and ends only once an IMU is alive: a link that comes up
        # after navfuse (a vehicle powered later, a sender slow to start) must not be judged on its silence,
        # and a choice made on nothing would stand for the whole link.
        held, t0, alive_n = [], None, Counter()
        for fr in frames:
            held.append(fr)
            t0 = time.monotonic() if t0 is None else t0
            name, msg = fr[4], fr[5]
            if name in MAV_IMU_TYPES and (msg.xacc ** 2 + msg.yacc ** 2 + msg.zacc ** 2) > 0:
                alive_n[(fr[1], fr[2], name)] += 1
            n_alive = max(alive_n.values(), default=0)
            if n_alive >= self._warmup_imu or (n_alive and time.monotonic() - t0 > self._warmup_s):
                break
            if len(held) > MAX_WARMUP_FRAMES:  # no IMU yet: keep the newest half (bounded memory)
                del held[:MAX_WARMUP_FRAMES // 2]
        self._choose(held)
        dec = MavDecoder(vehicle, self.stats, self._sysid, self._compid, self._imu_source, self._gnss_source)
        for fr in held:
            yield from dec.records_of(*fr)
        for fr in frames:
            yield from dec.records_of(*fr)


def paced_messages(path, speed: float = 1.0, due: Optional[Callable[[float], float]] = None
                   ) -> Iterator[tuple[float, bytes]]:
    """A tlog's messages as ``(log time since the first, raw bytes)``, each yielded when ``due(log time) /
    speed`` seconds of wall time have passed since the first (``due``: the identity, the recorded arrival
    times; a sender that stalls holds messages back with it). Damaged stretches are skipped."""
    from pymavlink import mavutil

    src = mavutil.mavlink_connection(str(path), dialect="all", robust_parsing=True)
    t0 = w0 = None
    while (m := src.recv_msg()) is not None:
        if m.get_type() == "BAD_DATA":
            continue
        if t0 is None:
            t0, w0 = m._timestamp, time.monotonic()
        t_log = m._timestamp - t0
        delay = (due(t_log) if due is not None else t_log) / speed - (time.monotonic() - w0)
        if delay > 0:
            time.sleep(delay)
        yield t_log, m.get_msgbuf()


def play_tlog(path, url: str, speed: float = 1.0) -> int:
    """Send a tlog's messages to ``url`` (``udpout:HOST:PORT``), each at its recorded arrival time over
    ``speed``: a recorded vehicle as a live link, for a ground station or ``serve udpin:``. Returns the count."""
    from pymavlink import mavutil

    out = mavutil.mavlink_connection(url, dialect="all")
    n = 0
    for _, buf in paced_messages(path, speed):
        out.write(buf)
        n += 1
    out.close()
    return n
