"""One clock per run: the vehicle's boot time, made monotone and gap-aware.

Logs carry three kinds of time stamp: the autopilot's boot time in the message
itself (``time_boot_ms`` uint32 ms, ``time_usec``/``TimeUS`` uint64 us), the
ground station's arrival time (a tlog's 8-byte Unix-us prefix), and Unix/GPS time
(GPS_RAW_INT, CAMERA_FEEDBACK). :class:`BootClock` maps all three onto one
float64 boot-time axis in seconds:

* ``uint32`` millisecond counters are unwrapped (``+2^32 ms`` each time the raw
  value falls by more than half its range);
* a boot stamp that falls back by more than ``jump_tolerance_s`` and is
  confirmed by the next one (a reboot, a reset clock) starts a new *segment*:
  later stamps are shifted so the output continues just after the last one
  (``t = raw + segment_offset``), counted in ``jumps_back``; a lone stamp that
  falls back is a late message, dropped and counted;
* a forward step larger than ``gap_s`` is likewise held until the next stamp
  follows it: then it is kept (the vehicle really was silent or the logger
  dropped data) and counted in ``gaps``; a lone one (one damaged stamp 100 000 s
  ahead) is dropped, so it cannot shift every later record;
* messages with no boot stamp of their own (SIMSTATE, AHRS2, a gimbal's
  messages on its own clock) get :meth:`BootClock.now`, the latest boot time the
  vehicle sent. The ground station's arrival stamps are *not* used for this:
  a simulator running faster than real time (ArduPilot's autotest does) or a
  buffering link makes them run at another rate than the vehicle's clock;
* Unix stamps map through SYSTEM_TIME's ``(time_unix_usec, time_boot_ms)`` pair.

:class:`ReorderBuffer` then turns slightly out-of-order records into one
time-ordered stream, with a bounded window, dropping (and counting) records
older than what it already emitted.
"""
from __future__ import annotations

import heapq
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator, Optional

UINT32_MS_RANGE_S = 2**32 * 1e-3


@dataclass
class ClockStats:
    wraps: int = 0
    jumps_back: int = 0
    gaps: int = 0
    out_of_order_dropped: int = 0
    duplicates: int = 0

    def as_dict(self) -> dict:
        return dict(self.__dict__)


class BootClock:
    """Maps raw boot, arrival and Unix stamps to one monotone boot-time axis (s)."""

    def __init__(self, jump_tolerance_s: float = 2.0, gap_s: float = 5.0):
        self.jump_tolerance_s = jump_tolerance_s
        self.gap_s = gap_s
        self.stats = ClockStats()
        self._segment_offset_s = 0.0
        self._last_raw_s: Optional[float] = None  # latest raw boot stamp, unwrapped
        self._last_out_s: Optional[float] = None
        self._ms_state: dict[Any, tuple[int, int]] = {}  # key -> (last raw ms, wraps)
        self._unix_offset_s: Optional[float] = None  # unix - boot
        self._pending_jump_s: Optional[float] = None
        self._pending_leap_s: Optional[float] = None
        self._events: list[tuple[float, str, str]] = []

    # -- raw stamp helpers ------------------------------------------------
    def unwrap_ms(self, key: Any, raw_ms: int) -> float:
        """Seconds from a uint32 ms counter, unwrapped per ``key`` (one per field).

        A value more than half the range *ahead* of the latest is late from before a wrap when there was one;
        otherwise (a damaged 4294967295 after 100 000) it is not taken as the latest, so the next good value
        is not mistaken for a wrap: :meth:`boot` then judges the leap like any forward one."""
        if key not in self._ms_state:
            self._ms_state[key] = (raw_ms, 0)
            return raw_ms * 1e-3
        last, wraps = self._ms_state[key]
        if raw_ms < last - 2**31:
            wraps += 1
            self.stats.wraps += 1
            self._ms_state[key] = (raw_ms, wraps)
        elif raw_ms > last + 2**31:
            return (raw_ms + (wraps - 1 if wraps > 0 else 0) * 2**32) * 1e-3
        elif raw_ms >= last:
            self._ms_state[key] = (raw_ms, wraps)
        return (raw_ms + wraps * 2**32) * 1e-3

    # -- the mapping ----------------------------------------------------------
    def boot(self, raw_s: float) -> Optional[float]:
        """Map a boot stamp (s, unwrapped) to the run clock, tracking jumps and gaps.

        A stamp more than ``jump_tolerance_s`` behind the latest is either a late
        message or a restarted clock. It is held as a candidate and dropped
        (``None``, counted as out of order); when the next stamp agrees with it,
        the restart is confirmed and a new segment begins.
        """
        last = self._last_raw_s
        if last is not None and raw_s - last > self.gap_s and (
                self._pending_leap_s is None or abs(raw_s - self._pending_leap_s) > self.gap_s):
            self._pending_leap_s = raw_s  # a leap forward: real only if the next stamp follows it
            self.stats.out_of_order_dropped += 1
            return None
        self._pending_leap_s = None
        if last is None or raw_s >= last - self.jump_tolerance_s:
            self._pending_jump_s = None
            if last is None or raw_s > last:
                if last is not None and raw_s - last > self.gap_s:
                    self.stats.gaps += 1
                    self._events.append((raw_s + self._segment_offset_s, "time_gap",
                                         f"no boot-stamped message for {raw_s - last:.3f} s"))
                self._last_raw_s = raw_s
        elif self._pending_jump_s is None or abs(raw_s - self._pending_jump_s) > self.gap_s:
            self._pending_jump_s = raw_s
            self.stats.out_of_order_dropped += 1
            return None
        else:
            # Two stamps agree on a restarted clock: continue just after the last output.
            resume = self._last_out_s if self._last_out_s is not None else 0.0
            self._segment_offset_s = resume + 1e-3 - self._pending_jump_s
            self.stats.jumps_back += 1
            self._events.append((resume + 1e-3, "clock_jump_back",
                                 f"boot time fell by {last - raw_s:.3f} s; new clock segment"))
            self._unix_offset_s = None
            self._pending_jump_s = None
            self._last_raw_s = raw_s
        t = raw_s + self._segment_offset_s
        if self._last_out_s is None or t > self._last_out_s:
            self._last_out_s = t
        return t

    def now(self) -> Optional[float]:
        """The latest run-clock time the vehicle has stamped (None before the first)."""
        return self._last_out_s

    def observe_unix(self, unix_s: float, boot_raw_s: float) -> None:
        """SYSTEM_TIME: remember ``unix - boot`` to map Unix stamps."""
        if unix_s > 0:
            self._unix_offset_s = unix_s - (boot_raw_s + self._segment_offset_s)

    def from_unix(self, unix_s: float) -> Optional[float]:
        if self._unix_offset_s is None or unix_s <= 0:
            return None
        return unix_s - self._unix_offset_s

    def pop_events(self) -> list[tuple[float, str, str]]:
        ev, self._events = self._events, []
        return ev


@dataclass(order=True)
class _Item:
    t: float
    rank: int
    seq: int
    record: Any = field(compare=False)


class ReorderBuffer:
    """Bounded re-ordering: emit records once they are ``window_s`` older than the newest.

    A record older than the last one emitted cannot be placed any more: it is
    dropped and counted (``stats.out_of_order_dropped``). Memory is bounded by the
    number of records inside one window.

    Records at the same time come out by ``rank(record)`` (lower first), then in
    arrival order.
    """

    def __init__(self, stats: ClockStats, window_s: float = 0.5, rank: Optional[Callable[[Any], int]] = None):
        self.window_s = window_s
        self.stats = stats
        self._rank = rank
        self._heap: list[_Item] = []
        self._seq = 0
        self._newest = float("-inf")
        self._last_out = float("-inf")

    def push(self, t: float, record: Any) -> Iterator[Any]:
        if t < self._last_out:
            self.stats.out_of_order_dropped += 1
            return
        heapq.heappush(self._heap, _Item(t, self._rank(record) if self._rank else 0, self._seq, record))
        self._seq += 1
        if t > self._newest:
            self._newest = t
        horizon = self._newest - self.window_s
        heap = self._heap
        while heap and heap[0].t <= horizon:
            item = heapq.heappop(heap)
            self._last_out = item.t
            yield item.record

    def flush(self) -> Iterator[Any]:
        while self._heap:
            item = heapq.heappop(self._heap)
            self._last_out = item.t
            yield item.record
