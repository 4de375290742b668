"""``LogReader(path)``: any log navfuse reads as time-ordered typed records, in constant memory.

The format is detected from the content (:mod:`.detect`) and read by its module
(:data:`FORMATS`: each gives ``prescan(reader)``, which chooses the vehicle and
the IMU/GNSS instances, and ``records(reader, vehicle)``, which yields
``(arrival_s, record)`` in file order); the records leave on one clock, in time
order (:func:`.base.order_records`). A new format is a module with those two
functions, a line in :func:`.detect.detect_format` and an entry in ``FORMATS``.
"""
from __future__ import annotations

import os
from typing import Any, Callable, Iterator, Optional, Protocol

from navfuse.io.logs import dataflash, tlog, ulog
from navfuse.io.logs.base import (
    FORMAT_DATAFLASH,
    FORMAT_DATAFLASH_TEXT,
    FORMAT_TLOG,
    FORMAT_ULOG,
    ReaderStats,
    ordered_stream,
)
from navfuse.io.logs.detect import detect_format
from navfuse.io.logs.validate import invalid_warning


class LogFormat(Protocol):
    """What a format module gives the reader (the module docstring)."""

    def prescan(self, reader: "LogReader") -> None: ...

    def records(self, reader: "LogReader", vehicle) -> Iterator[tuple[float, Any]]: ...


FORMATS: dict[str, LogFormat] = {FORMAT_TLOG: tlog, FORMAT_DATAFLASH: dataflash, FORMAT_DATAFLASH_TEXT: dataflash,
                                  FORMAT_ULOG: ulog}


class LogReader:
    """Iterate a log's typed records in time order (see the module docstring).

    Parameters
    ----------
    path: the log file; its format is read from its content.
    sysid: the vehicle to read in a tlog with several systems (default: the one with IMU data).
    imu_source / gnss_source: force one message type (e.g. ``"SCALED_IMU2"``, ``"IMU"``).
    reorder_window_s: how late a record may arrive and still be put in order.
    raw_imu_scale: RAW_IMU counts -> milli-g / milli-rad/s (1.0 for ArduPilot).
    progress: called with the number of bytes read, chunk by chunk (for a progress bar).

    After iteration ``stats`` holds counts, rates, the choices made and warnings.
    """

    def __init__(self, path: str, sysid: Optional[int] = None, imu_source: Optional[str] = None,
                 gnss_source: Optional[str] = None, reorder_window_s: float = 0.5,
                 raw_imu_scale: float = 1.0, progress: Optional[Callable[[int], None]] = None):
        self.path = str(path)
        self.size_bytes = os.path.getsize(self.path) if os.path.isfile(self.path) else 0
        self.progress = progress
        self.format = detect_format(self.path)
        self.stats = ReaderStats(format=self.format)
        self.sysid, self.compid = sysid, None
        self.imu_source, self.gnss_source = imu_source, gnss_source
        self._reorder_window_s = reorder_window_s
        self._raw_imu_scale = raw_imu_scale
        FORMATS[self.format].prescan(self)
        s = self.stats
        s.sysid, s.imu_source, s.gnss_source = self.sysid, self.imu_source, self.gnss_source

    def __iter__(self) -> Iterator[Any]:
        yield from ordered_stream(lambda vehicle: FORMATS[self.format].records(self, vehicle), self._raw_imu_scale,
                                  self._reorder_window_s, self.stats)
        self._finish_warnings()

    def _finish_warnings(self) -> None:
        s = self.stats
        w = s.warnings
        if not s.imu_source:
            w.append("no IMU messages found (navfuse needs HIGHRES_IMU, SCALED_IMU*, RAW_IMU, DataFlash IMU/ACC+GYR "
                     "or ULog sensor_combined)")
        else:
            rate = self.imu_rate_hz()
            if rate < 50.0:
                w.append(f"IMU rate {rate:.1f} Hz ({s.imu_source}) is too low for good preintegration "
                         "(>= 50 Hz wanted); expect a degraded estimate")
            if s.imu_source == "RAW_IMU":
                w.append("IMU from RAW_IMU: units assume ArduPilot's scaled milli-g/milli-rad/s "
                         f"(raw_imu_scale={self._raw_imu_scale})")
        if not s.gnss_source:
            w.append("no GNSS messages found")
        if s.truncated_tail_bytes:
            w.append(f"log ends inside a message: last {s.truncated_tail_bytes} bytes skipped")
        if s.skipped_bytes - s.truncated_tail_bytes > 0:
            w.append(f"{s.bad_regions} damaged region(s), {s.skipped_bytes - s.truncated_tail_bytes} bytes skipped")
        bad_values = invalid_warning(s.invalid)
        if bad_values:
            w.append(bad_values)
        c = s.clock
        if c.jumps_back:
            w.append(f"vehicle clock jumped back {c.jumps_back} time(s) (reboot?); continued on one clock")
        if c.out_of_order_dropped:
            w.append(f"{c.out_of_order_dropped} message(s) arrived too late to be put in order and were dropped")

    def imu_rate_hz(self) -> float:
        keys = [k for k in self.stats.records if k.startswith("ImuSample:")]
        return max((self.stats.record_rate_hz(k) for k in keys), default=0.0)


def read_log(path: str, **kw) -> tuple[list, ReaderStats]:
    """Read a whole log into memory (for tests and small logs): ``(records, stats)``."""
    reader = LogReader(path, **kw)
    return list(reader), reader.stats
