"""A campaign's results: one row per run, appended as JSON lines while it runs, Parquet when it ends.

Why these: JSON lines survive an interrupted campaign row by row (``--resume``
reads them back); Parquet (pyarrow) is the columnar table every tool reads.
The campaign report (:mod:`navfuse.report.campaign`) queries it with DuckDB:
SQL straight on the file, no DataFrame layer, one wheel with no dependencies
of its own (polars would do the same; SQL is what the people who ask these
questions of a campaign write).
"""
from __future__ import annotations

import json
from pathlib import Path

COLUMNS = ["key", "input", "scenario", "family", "settings", "seed", "status", "error", "run_dir", "wall_s",
           "rss_mb", "duration_s", "h_rmse_m", "h_max_m", "cep95_m", "nees99_coverage", "max_error_in_attack_m",
           "error_30s_after_end_m", "dr_bound_m", "suspected_after_s", "confirmed_after_s", "recovered_after_end_s",
           "false_alarms", "gnss_rejected_fraction", "reference"]


def append_row(path: Path, row: dict) -> None:
    with open(path, "a") as f:
        f.write(json.dumps(row, default=float) + "\n")


def read_rows(path: Path) -> list[dict]:
    """The rows of ``results.jsonl`` (none when it does not exist); a torn last line (a kill mid-write) is
    left out."""
    if not Path(path).is_file():
        return []
    rows = []
    for line in Path(path).read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


def write_parquet(path: Path, rows: list[dict]) -> None:
    """``rows`` as a Parquet table with :data:`COLUMNS` (a missing figure is null)."""
    import pyarrow as pa  # the campaign extra
    import pyarrow.parquet as pq

    table = pa.table({c: [r.get(c) for r in rows] for c in COLUMNS})
    pq.write_table(table, path)

