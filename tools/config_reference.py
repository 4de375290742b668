"""docs/CONFIG.md: every settings key, its type, default and allowed values, from the schema itself.

    python tools/config_reference.py          # write docs/CONFIG.md
    python tools/config_reference.py --check  # exit 1 if docs/CONFIG.md is not what the schema gives
"""
import argparse
import json
import sys
from pathlib import Path

from navfuse.config import schema
from navfuse.pipeline.config import RunConfig

OUT = Path(__file__).resolve().parents[1] / "docs" / "CONFIG.md"
HEAD = """# Settings reference

Every key a `--config` file (JSON or TOML) may set, nested as written here
(`navigator.smoother.lag_s` is `{"navigator": {"smoother": {"lag_s": ...}}}`,
or `[navigator.smoother]` then `lag_s = ...` in TOML). A key left out keeps its
default; an unknown key, a value of the wrong type or outside its allowed
values is refused with one line naming the file and the key. Rules across keys:
`align.window_s <= align.max_window_s`, `smoother.keyframe_min_hz <= keyframe_max_hz`,
`monitor.lag_min_s < monitor.lag_max_s`, `gnss_error.min_fixes <= gnss_error.window`,
and every `spoof` entry must parse as `--spoof` takes it. `navigator.imu` may also
be a grade's name (`consumer`, `industrial`, `tactical`, `perfect`).

Written by `tools/config_reference.py` from the settings classes (do not edit by hand).

| key | type | default | allowed |
|---|---|---|---|
"""


def text() -> str:
    rows = [f"| `{r['key']}` | {r['type']} | `{json.dumps(r['default'])}` | {r['allowed'] or '-'} |"
            for r in schema(RunConfig)]
    return HEAD + "\n".join(rows) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true")
    a = ap.parse_args()
    if a.check:
        if not OUT.exists() or OUT.read_text() != text():
            print(f"{OUT} is not what the schema gives: run python tools/config_reference.py", file=sys.stderr)
            return 1
        return 0
    OUT.write_text(text())
    print(f"written: {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
