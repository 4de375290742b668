"""Camera fixes end to end on a simulated flight 500 m above the bundled world's farmland
(:mod:`navfuse.bench.fixes`; ``navfuse bench real`` runs the same beside the real photos).

    python tools/bench_fixes.py --json docs/bench_fixes.json [--duration 300] [--out /tmp/bench_fixes]
"""
import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from navfuse.bench.fixes import run_fixes_bench  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json")
    ap.add_argument("--duration", type=float, default=300.0)
    ap.add_argument("--out", default="/tmp/bench_fixes")
    a = ap.parse_args()
    result = run_fixes_bench(a.out, a.duration, progress=lambda part, fig: print(part, fig, flush=True))
    if a.json:
        Path(a.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
