"""What every log reader shares: the error, the statistics, byte chunks, the vehicle's clock state, ordering.

A reader never raises on damage inside a log: a region that does not frame
is skipped, counted in ``stats.skipped_bytes`` and reading resumes at the next
valid message. Input unusable as a whole raises :class:`LogError`, whose text
names the file and the problem (the CLI prints it as one line, exit 2).
Every value a record carries is finite and physically possible, or it is left
out and counted (:mod:`.validate`). Records leave a reader in time order on one clock (:func:`order_records`,
:mod:`navfuse.io.clock`), an IMU sample before anything else of its time.
"""
from __future__ import annotations

import io
import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator, Optional

import numpy as np

from navfuse.io.clock import BootClock, ClockStats, ReorderBuffer
from navfuse.io.logs.validate import screen
from navfuse.types import (
    ImuSample,
    StreamEvent,
)

UINT16_MAX = 65535


CHUNK_BYTES = 1 << 20


UNIX_US_MIN = 10**15  # stamps above ~2001-09 in microseconds are Unix time, not boot time


FORMAT_TLOG = "tlog"


FORMAT_DATAFLASH = "dataflash"


FORMAT_DATAFLASH_TEXT = "dataflash-text"


FORMAT_ULOG = "ulog"


class LogError(Exception):
    """Unusable input. ``str(err)`` is one line naming the file and the problem."""

    def __init__(self, path: str, problem: str):
        super().__init__(f"{path}: {problem}")
        self.path = path
        self.problem = problem


@dataclass
class ReaderStats:
    """What the reader saw and did, for ``navfuse inspect`` and the run's report."""

    format: str = ""
    messages: Counter = field(default_factory=Counter)
    first_t: dict = field(default_factory=dict)  # name -> first time (s) on the vehicle clock
    last_t: dict = field(default_factory=dict)
    systems: Counter = field(default_factory=Counter)
    skipped_bytes: int = 0
    bad_regions: int = 0
    truncated_tail_bytes: int = 0
    decode_errors: int = 0
    untimed: int = 0
    records: Counter = field(default_factory=Counter)  # record kind/source -> count
    record_first_t: dict = field(default_factory=dict)
    record_last_t: dict = field(default_factory=dict)
    sysid: Optional[int] = None
    imu_source: Optional[str] = None
    gnss_source: Optional[str] = None
    clock: ClockStats = field(default_factory=ClockStats)
    invalid: Counter = field(default_factory=Counter)  # "Type.field" -> values left out (:mod:`.validate`)
    warnings: list = field(default_factory=list)

    def count_message(self, name: str, t: Optional[float]) -> None:
        self.messages[name] += 1
        if t is not None:
            if name not in self.first_t:
                self.first_t[name] = t
            self.last_t[name] = t

    def count_record(self, key: str, t: float) -> None:
        self.records[key] += 1
        if key not in self.record_first_t:
            self.record_first_t[key] = t
        self.record_last_t[key] = t

    def rate_hz(self, name: str) -> float:
        return _rate(self.messages.get(name, 0), self.first_t.get(name), self.last_t.get(name))

    def record_rate_hz(self, key: str) -> float:
        return _rate(self.records.get(key, 0), self.record_first_t.get(key), self.record_last_t.get(key))


def _rate(n: int, t0: Optional[float], t1: Optional[float]) -> float:
    if n < 2 or t0 is None or t1 is None or t1 <= t0:
        return 0.0
    return (n - 1) / (t1 - t0)


class _Chunks:
    """A sliding window over a binary file: ``buf[pos:]`` with at least ``n`` bytes on request."""

    def __init__(self, f: io.BufferedReader, progress: Optional[Callable[[int], None]] = None):
        self.f = f
        self.progress = progress
        self.buf = b""
        self.pos = 0
        self.base = 0  # file offset of buf[0]
        self.eof = False

    def ensure(self, n: int) -> bool:
        if self.pos + n <= len(self.buf):
            return True
        while not self.eof and self.pos + n > len(self.buf):
            more = self.f.read(max(CHUNK_BYTES, n))
            if not more:
                self.eof = True
                break
            if self.progress is not None:
                self.progress(len(more))
            self.base += self.pos
            self.buf = self.buf[self.pos:] + more
            self.pos = 0
        return self.pos + n <= len(self.buf)

    @property
    def offset(self) -> int:
        return self.base + self.pos

    def remaining(self) -> int:
        return len(self.buf) - self.pos

    def skip_byte(self, stats: "ReaderStats", resyncing: bool) -> bool:
        """Step over one byte that starts no valid record; a new damaged region is counted."""
        if not resyncing:
            stats.bad_regions += 1
        stats.skipped_bytes += 1
        self.pos += 1
        return True

    def skip_tail(self, stats: "ReaderStats") -> None:
        """The file ends inside a record: count what is left as skipped."""
        rest = self.remaining()
        stats.truncated_tail_bytes += rest
        stats.skipped_bytes += rest
        self.pos = len(self.buf)


def _pressure_altitude_m(p_hpa: float) -> float:
    """ISA pressure altitude: ``44330.77 (1 - (p / 1013.25)^0.190263)`` metres."""
    return 44330.77 * (1.0 - (p_hpa / 1013.25) ** 0.190263)


def _vel_from_speed_course(speed_mps: float, course_rad: float, vd_mps: float) -> np.ndarray:
    return np.array([speed_mps * math.cos(course_rad), speed_mps * math.sin(course_rad), vd_mps])


class _Vehicle:
    """Per-reader state that the message mappers need (clock, chosen sources, latest flags)."""

    def __init__(self, clock: BootClock, raw_imu_scale: float):
        self.clock = clock
        self.raw_imu_scale = raw_imu_scale
        self.gnss_flags: dict[int, tuple[Optional[int], Optional[int]]] = {}
        self.gpa: dict[int, dict] = {}
        self.acc: dict[int, tuple[float, np.ndarray]] = {}
        self.px4_time_s: Optional[float] = None
        self.imu_mag = None  # the newest magnetometer values an IMU message carried
        self.pending: list = []  # more (t, record) from the message just mapped


def _record_key(rec) -> str:
    return f"{type(rec).__name__}:{rec.source}" if hasattr(rec, "source") else type(rec).__name__


PRESCAN_IMU_FRAMES = 50


PRESCAN_MAX_BYTES = 4 << 20


def imu_first(record) -> int:
    """Tie order of the re-ordering buffer: an IMU sample before the other records of its time.

    The Navigator integrates the interval up to an IMU sample's time with that
    sample; a fix at the same time, taken first, would integrate it with the
    previous sample instead. IMU first also sends that sample's output before
    the smoother's update for the fix (a live feed's latency).
    """
    return 0 if isinstance(record, ImuSample) else 1


def ordered_stream(records_of, raw_imu_scale: float, reorder_window_s: float, stats: ReaderStats) -> Iterator[Any]:
    """The records of ``records_of(vehicle)`` (``(arrival_s, record)``, file order) on one clock, in time order."""
    clock = BootClock()
    stats.clock = clock.stats
    vehicle = _Vehicle(clock, raw_imu_scale)
    reorder = ReorderBuffer(clock.stats, reorder_window_s, rank=imu_first)
    yield from order_records(records_of(vehicle), clock, reorder, stats)


def order_records(records, clock: "BootClock", reorder: "ReorderBuffer", stats: "ReaderStats") -> Iterator[Any]:
    """``(t, record)`` pairs -> records in time order, with the clock's events (resets, jumps) among them."""
    for t, rec in records:
        for ev_t, kind, detail in clock.pop_events():
            for out in reorder.push(ev_t, StreamEvent(ev_t, kind, detail)):
                stats.count_record(_record_key(out), out.t)
                yield out
        if not math.isfinite(t):
            stats.decode_errors += 1
            continue
        rec = screen(rec, stats.invalid)
        if rec is None:
            continue
        for out in reorder.push(t, rec):
            stats.count_record(_record_key(out), out.t)
            yield out
    for out in reorder.flush():
        stats.count_record(_record_key(out), out.t)
        yield out
