"""Log readers: one module per format, one reader over them (:class:`navfuse.io.logs.reader.LogReader`)."""
from navfuse.io.logs.base import LogError, ReaderStats
from navfuse.io.logs.reader import LogReader, read_log

__all__ = ["LogError", "LogReader", "ReaderStats", "read_log"]
