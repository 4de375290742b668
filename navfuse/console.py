"""The terminal side of every command: user mistakes, and progress shown only to a person.

A :class:`UsageError` is a mistake in what the user asked for; the CLI prints
it as one line (``navfuse: error: ...``) and exits 2, never a traceback.
Progress bars go to a terminal and stay quiet in CI (``CI`` set) and pipes.
"""
from __future__ import annotations

import argparse
import math
import os
import shutil
import sys
from contextlib import contextmanager
from pathlib import Path

from tqdm import tqdm

from navfuse.config import Range


class UsageError(Exception):
    """A mistake in what the user asked for (the CLI prints it, exit 2)."""


class OneLineParser(argparse.ArgumentParser):
    """argparse whose mistakes are one line, as every other error of the CLI: ``navfuse: error: COMMAND:
    what; see navfuse COMMAND --help``, exit 2 (argparse's own prints the usage block first)."""

    def error(self, message: str):
        command = self.prog.removeprefix("navfuse").strip()
        self.exit(2, f"navfuse: error: {command + ': ' if command else ''}{message}; see {self.prog} --help\n")


def number(kind=float, lo: float = -math.inf, hi: float = math.inf, lo_open: bool = False, hi_open: bool = False):
    """An argparse ``type`` for a number of ``kind`` in the given interval: ``--fps 0`` is refused as
    ``argument --fps: expected more than 0, got '0'`` before anything runs."""
    allowed = Range(lo, hi, lo_open, hi_open)

    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {'a whole number' if kind is int else 'a number'}, "
                                             f"got {text!r}") from None
        if isinstance(v, float) and not math.isfinite(v) or allowed.problem(v) is not None:
            raise argparse.ArgumentTypeError(f"expected {allowed.text()}, got {text!r}")
        return v

    parse.__name__ = kind.__name__  # what argparse names in its messages
    return parse


def numbers(count: tuple = (1, math.inf), lo: float = -math.inf, hi: float = math.inf, lo_open: bool = False):
    """An argparse ``type`` for ``count[0]`` to ``count[1]`` comma-separated numbers, each as :func:`number`
    checks it: ``--offsets 30,50``; ``--turn 5,x`` is refused as ``argument --turn: expected a number, got 'x'``."""
    one = number(float, lo, hi, lo_open)

    def parse(text: str):
        parts = text.split(",")
        if not count[0] <= len(parts) <= count[1]:
            n = f"{count[0]}" if count[0] == count[1] else f"{count[0]} or more" if count[1] == math.inf else \
                f"{count[0]} to {count[1]}"
            raise argparse.ArgumentTypeError(f"expected {n} comma-separated numbers, got {text!r}")
        return tuple(one(p.strip()) for p in parts)

    parse.__name__ = "numbers"
    return parse


@contextmanager
def output_dir(path):
    """``path`` as a command's output directory: made if absent, and removed again when the command fails
    or is interrupted before it finishes, so a failed command leaves nothing behind; a directory that was
    already there is left in place. A file of that name is a UsageError."""
    p = Path(path)
    existed = p.exists()
    if existed and not p.is_dir():
        raise UsageError(f"{p}: exists and is not a directory (expected an output directory)")
    try:
        yield p
    except BaseException:
        if not existed:
            shutil.rmtree(p, ignore_errors=True)
        raise


def interactive() -> bool:
    """A person is watching: stderr is a terminal and this is not CI."""
    return sys.stderr.isatty() and not os.environ.get("CI")


@contextmanager
def progress_bar(total_bytes: int, desc: str):
    """A byte-count progress bar on a terminal, with its ETA (yields the tqdm bar: ``update(n_bytes)``, and a
    postfix such as the log time); None in CI or a pipe."""
    if not interactive() or total_bytes <= 0:
        yield None
        return
    with tqdm(total=total_bytes, unit="B", unit_scale=True, desc=desc, leave=False) as bar:
        yield bar


def examples(*commands: str) -> dict:
    """``add_parser`` keywords for a help that ends with worked examples (kept as written)."""
    return {"epilog": "examples:\n" + "\n".join(f"  {c}" for c in commands),
            "formatter_class": argparse.RawDescriptionHelpFormatter}
