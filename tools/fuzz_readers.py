"""Seeded mutation fuzzing of the log readers: what a damaged log may make them do.

Each case takes a slice of a real log (the shared logs and the bundled ones), damages it with one seeded
recipe of mutations (bit flips, runs overwritten with random bytes or with inf/NaN/1e30/1e-45/4e9 as float
or double, truncation, a chunk duplicated, deleted or swapped, garbage inserted, the header zeroed, a
length field made huge), and reads it through ``LogReader`` and ``navfuse inspect --json``. Counted:

* tracebacks: any exception but ``LogError`` (the one-line refusal), or an inspect exit other than 0/2,
  or ``--json`` output that is not JSON;
* bad values: a record the reader's screen would change (:mod:`navfuse.io.logs.validate`);
* time: a record earlier than the one before it, or a step over an hour with no clock event before it;
* hangs: a case over ``--timeout`` seconds.

    .venv/bin/python tools/fuzz_readers.py --cases 20000 --json docs/bench_fuzz_readers.json
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import signal
import struct
import sys
import tempfile
import time
import traceback
from collections import Counter
from pathlib import Path

import numpy as np

from navfuse.cli import main as cli_main
from navfuse.io.logs import LogError, LogReader
from navfuse.io.logs.validate import screen
from navfuse.types import StreamEvent

REPO = Path(__file__).resolve().parents[1]
SLICE_BYTES = 300_000
VALUES = [math.inf, -math.inf, math.nan, 1e30, -1e38, 1e-45, 4e9]


def dataflash_seeds(tmp: Path) -> list[Path]:
    """ArduPilot DataFlash logs, binary and text (none is among the shared logs): written by the tests'
    log factory, 60 s of IMU, GPS, BARO and ATT records."""
    sys.path.insert(0, str(REPO / "tests"))
    from logfactory import write_dataflash

    paths = [tmp / "dataflash.bin", tmp / "dataflash_text.log"]
    write_dataflash(paths[0], duration_s=60.0)
    write_dataflash(paths[1], duration_s=60.0, text=True)
    return paths


def corpus(logs_dir: Path, extra=(), only=None) -> list[tuple[str, bytes]]:
    files = sorted(p for p in logs_dir.glob("*") if p.is_file()) + sorted((REPO / "logs").glob("*.*log")) + \
        sorted((REPO / "logs").glob("*.ulg")) + list(extra)
    files = [p for p in files if only is None or only in p.name]
    seen, out = set(), []
    for p in files:
        if p.name not in seen and p.suffix in (".tlog", ".px4log", ".ulg", ".bin", ".log"):
            seen.add(p.name)
            out.append((p.name, p.read_bytes()[:SLICE_BYTES]))
    return out


def mutate(data: bytes, rng: np.random.Generator) -> tuple[bytes, str]:
    """One seeded recipe of 1-4 mutations; ``(bytes, what was done)``."""
    b = bytearray(data)
    done = []
    for _ in range(int(rng.integers(1, 5))):
        kind = str(rng.choice(["flip", "overwrite", "values", "truncate", "dup", "delete", "swap", "garbage",
                               "zero_header", "huge_length"]))
        n = len(b)
        if n < 64:
            break
        i = int(rng.integers(0, n - 32))
        if kind == "flip":
            for j in rng.integers(0, n, int(rng.integers(1, 200))):
                b[int(j)] ^= 1 << int(rng.integers(0, 8))
        elif kind == "overwrite":
            k = int(rng.integers(1, 2000))
            b[i:i + k] = rng.integers(0, 256, k, dtype=np.uint8).tobytes()
        elif kind == "values":
            for j in rng.integers(0, n - 8, int(rng.integers(1, 200))):
                v = VALUES[int(rng.integers(0, len(VALUES)))]
                p = struct.pack("<d", v) if rng.random() < 0.5 else struct.pack("<f", v)
                b[int(j):int(j) + len(p)] = p
        elif kind == "truncate":
            b = b[:i]
        elif kind == "dup":
            k = int(rng.integers(1, 20000))
            b[i:i] = b[i:i + k]
        elif kind == "delete":
            del b[i:i + int(rng.integers(1, 20000))]
        elif kind == "swap":
            k = int(rng.integers(1, min(5000, n // 2)))
            j = int(rng.integers(0, n - k))
            b[i:i + k], b[j:j + k] = b[j:j + k], b[i:i + k]
        elif kind == "garbage":
            k = int(rng.integers(1, 5000))
            b[i:i] = rng.integers(0, 256, k, dtype=np.uint8).tobytes()
        elif kind == "zero_header":
            b[0:int(rng.integers(1, 64))] = bytes(int(rng.integers(1, 64)))
        elif kind == "huge_length":
            b[i:i + 4] = struct.pack("<I", int(rng.integers(2**20, 2**32)))
        done.append(kind)
    return bytes(b), "+".join(done)


class _Timeout(Exception):
    pass


def _alarm(_sig, _frame):
    raise _Timeout()


def read_case(path: Path) -> dict:
    """Read one damaged file; the counts of what went wrong."""
    out = Counter()
    try:
        reader = LogReader(str(path))
        # A step over an hour must have a clock event beside it in the stream: since the record before, or
        # as the very next item (the clock reports a gap when the stamp after it confirms it).
        last_t, evented, pending = -math.inf, False, False
        for r in reader:
            if isinstance(r, StreamEvent):
                evented, pending = True, False
                continue
            if pending:
                out["jump_without_event"] += 1
            pending = False
            if screen(r, Counter()) is not r:
                out["bad_values"] += 1
            if r.t < last_t:
                out["time_backwards"] += 1
            elif last_t > -math.inf and r.t - last_t > 3600.0 and not evented:
                pending = True
            last_t, evented = max(last_t, r.t), False
        if pending:
            out["jump_without_event"] += 1
    except LogError:
        out["refused"] += 1
    return out


def inspect_case(path: Path) -> Counter:
    out = Counter()
    buf, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(err):
        code = cli_main(["inspect", str(path), "--json"])
    if code not in (0, 2):
        out["inspect_bad_exit"] += 1
    if code == 0:
        try:
            json.loads(buf.getvalue())
        except ValueError:
            out["inspect_not_json"] += 1
    elif len(err.getvalue().strip().splitlines()) != 1:
        out["inspect_not_one_line"] += 1
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--logs", default=str(REPO.parent / "shared" / "data" / "logs"))
    ap.add_argument("--timeout", type=float, default=20.0, help="seconds a case may take (default 20)")
    ap.add_argument("--json", default=None)
    ap.add_argument("--dataflash", action="store_true", help="add binary and text DataFlash logs to the corpus")
    ap.add_argument("--only", metavar="TEXT", help="only the corpus files whose name holds TEXT")
    a = ap.parse_args(argv)
    if a.cases < 1:
        print(f"fuzz_readers: error: --cases {a.cases}: expected a positive number", file=sys.stderr)
        return 2
    seeds_dir = tempfile.TemporaryDirectory()
    logs = corpus(Path(a.logs), dataflash_seeds(Path(seeds_dir.name)) if a.dataflash else (), a.only)
    if not logs:
        print(f"fuzz_readers: error: no log in the corpus{' holds ' + repr(a.only) if a.only else ''}",
              file=sys.stderr)
        return 2
    rng = np.random.default_rng(a.seed)
    totals, examples, per_log = Counter(), {}, Counter()
    signal.signal(signal.SIGALRM, _alarm)
    t0 = time.perf_counter()
    progress = None
    if sys.stderr.isatty():
        from tqdm import tqdm
        progress = tqdm(total=a.cases, unit="case")
    with tempfile.TemporaryDirectory() as tmp:
        for case in range(a.cases):
            name, data = logs[case % len(logs)]
            damaged, recipe = mutate(data, rng)
            path = Path(tmp) / f"case{Path(name).suffix}"
            path.write_bytes(damaged)
            signal.setitimer(signal.ITIMER_REAL, a.timeout)
            try:
                got = read_case(path) + inspect_case(path)
            except _Timeout:
                got = Counter(hangs=1)
            except Exception:  # noqa: BLE001: a traceback is what this counts
                got = Counter(tracebacks=1)
                examples.setdefault(traceback.format_exc().strip().splitlines()[-1][:200], f"{name} {recipe} "
                                                                                          f"case {case}")
            finally:
                signal.setitimer(signal.ITIMER_REAL, 0)
            per_log[name] += 1
            for k, v in got.items():
                totals[k] += v
                if k != "refused" and v:
                    examples.setdefault(k, f"{name} {recipe} case {case}")
            if progress is not None:
                progress.update(1)
                progress.set_postfix({k: v for k, v in totals.items() if k != "refused"}, refresh=False)
    if progress is not None:
        progress.close()
    result = {"cases": a.cases, "seed": a.seed, "wall_s": round(time.perf_counter() - t0, 1),
              "logs": dict(per_log), "slice_bytes": SLICE_BYTES,
              **{k: totals.get(k, 0) for k in ("tracebacks", "hangs", "bad_values", "time_backwards",
                                               "jump_without_event", "inspect_bad_exit", "inspect_not_json",
                                               "inspect_not_one_line", "refused")},
              "examples": examples}
    print(json.dumps(result, indent=1))
    if a.json:
        Path(a.json).write_text(json.dumps(result, indent=1) + "\n")
    failed = sum(result[k] for k in ("tracebacks", "hangs", "bad_values", "time_backwards", "jump_without_event",
                                     "inspect_bad_exit", "inspect_not_json", "inspect_not_one_line"))
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
