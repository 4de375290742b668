"""A log's format from its content, not its name (a .bin renamed .tlog is still read right)."""
from __future__ import annotations

import os

from navfuse.io.logs.base import FORMAT_DATAFLASH, FORMAT_DATAFLASH_TEXT, FORMAT_TLOG, FORMAT_ULOG, LogError
from navfuse.io.logs.tlog import _find_tlog_frames, _frame_len_at

DF_HEAD = b"\xa3\x95"


ULOG_MAGIC = b"ULog"


def detect_format(path: str) -> str:
    """Return the log format from the file's content (not its name), or raise LogError."""
    if not os.path.exists(path):
        raise LogError(path, "no such file")
    if os.path.isdir(path):
        raise LogError(path, "is a directory, expected a log file")
    try:
        with open(path, "rb") as f:
            head = f.read(1 << 16)
    except OSError as e:
        raise LogError(path, f"cannot be read ({e.strerror})") from None
    if not head:
        raise LogError(path, "empty file")
    if head.startswith(ULOG_MAGIC):
        return FORMAT_ULOG
    if head.startswith(DF_HEAD + b"\x80"):
        return FORMAT_DATAFLASH
    if head.lstrip().startswith(b"FMT,") or head.lstrip().startswith(b"FMT, "):
        return FORMAT_DATAFLASH_TEXT
    if _find_tlog_frames(head, need=2) is not None:
        return FORMAT_TLOG
    if len(head) < 8 + 8:
        raise LogError(path, f"too short to hold one message ({len(head)} bytes)")
    n = _frame_len_at(head, 0)
    if n is not None and n > len(head):
        raise LogError(path, f"not a MAVLink telemetry log or DataFlash log with a complete message: "
                             f"truncated inside its first message ({len(head)} of {n} bytes)")
    if _find_tlog_frames(head, need=1) is not None and len(head) < (1 << 16):
        return FORMAT_TLOG  # a tiny tlog with a single message
    k = head.find(DF_HEAD + b"\x80")
    if k >= 0 and _plausible_df_fmt(head, k):
        return FORMAT_DATAFLASH
    raise LogError(path, "not a MAVLink telemetry log (.tlog) or DataFlash log: "
                         f"no valid message in the first {len(head)} bytes")


def _plausible_df_fmt(buf: bytes, k: int) -> bool:
    if len(buf) < k + 89:
        return False
    name = buf[k + 5:k + 9].rstrip(b"\x00")
    return bool(name) and name.isalnum() and buf[k + 4] >= 3
