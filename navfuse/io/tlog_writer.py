"""Write real MAVLink telemetry logs (.tlog) with pymavlink.

A tlog record is an 8-byte big-endian Unix time stamp in microseconds (the
ground station's arrival time) followed by one MAVLink 1 or 2 frame, exactly as
pymavlink packs it. The simulator and the tests use this writer, so what they
produce is read back by the same code path as a log from the field.
"""
from __future__ import annotations

import struct
from typing import BinaryIO


class TlogWriter:
    """``with TlogWriter(path) as w: w.write(w.mav.heartbeat_encode(...), arrival_s)``."""

    def __init__(self, path, sysid: int = 1, compid: int = 1):
        from pymavlink.dialects.v20 import all as mavlink

        self.mavlink = mavlink
        self._f: BinaryIO = open(path, "wb")
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._others: dict[tuple[int, int], object] = {(sysid, compid): self.mav}

    def sender(self, sysid: int, compid: int):
        """A MAVLink instance packing for another system/component (own sequence numbers)."""
        key = (sysid, compid)
        if key not in self._others:
            self._others[key] = self.mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        return self._others[key]

    def write(self, msg, arrival_s: float, sender=None, mavlink1: bool = False) -> bytes:
        """Pack ``msg`` (from ``*_encode``) and append it; returns the record's bytes."""
        mav = sender if sender is not None else self.mav
        frame = msg.pack(mav, force_mavlink1=mavlink1)
        mav.seq = (mav.seq + 1) % 256  # as MAVLink.send does: receivers count losses from the gaps
        record = struct.pack(">Q", int(round(arrival_s * 1e6))) + frame
        self._f.write(record)
        return record

    def write_raw(self, data: bytes) -> None:
        """Append bytes as they are (for fault injection in tests)."""
        self._f.write(data)

    def close(self) -> None:
        self._f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
