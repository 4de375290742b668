"""The terminal side of every command: user mistakes, and progress shown only to a person.

A :class:`UsageError` is a mistake in what the user asked for; the CLI prints
it as one line (``navfuse: error: ...``) and exits 2, never a traceback.
Progress bars go to a terminal and stay quiet in CI (``CI`` set) and pipes.
"""
from __future__ import annotations

import os
import sys
from contextlib import contextmanager

from tqdm import tqdm


class UsageError(Exception):
    """A mistake in what the user asked for (the CLI prints it, exit 2)."""


def interactive() -> bool:
    """A person is watching: stderr is a terminal and this is not CI."""
    return sys.stderr.isatty() and not os.environ.get("CI")


@contextmanager
def progress_bar(total_bytes: int, desc: str):
    """A byte-count progress bar on a terminal (yields its ``update``); None in CI or a pipe."""
    if not interactive() or total_bytes <= 0:
        yield None
        return
    with tqdm(total=total_bytes, unit="B", unit_scale=True, desc=desc, leave=False) as bar:
        yield bar.update
