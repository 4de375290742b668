"""A campaign's runs as Ray tasks: one run = one RunSpec in, one run directory and one results row out.

The task itself (replay, then score) is the caller's (``navfuse.bench.campaign.run_one``: the benches compose
the pipeline; this room only schedules, records and prunes).

Ray is the engine (the ``campaign`` extra): local by default (``ray.init`` with
``--workers`` CPUs), a cluster by ``--address`` (``auto`` or
``ray://HOST:PORT``). Each run is a task of one CPU with ``max_retries``
for a lost worker (a killed process, a lost node); workers are reused from
run to run (a fresh process a run cost a 2 s KITTI run 25 % more,
``tools/bench_campaign.py``), each row's peak RSS still its own run's
(:func:`reset_peak_rss`); a run that raises is not
retried (a replay is deterministic: it would fail again) but recorded as a
failed row with its error, and the others go on. Rows are appended to
``results.jsonl`` as they come (so an interrupted campaign loses no finished
run, and ``--resume`` skips every key already there); ``results.parquet`` is
written from them at the end (:mod:`navfuse.campaign.results`).

Run directories go under ``DIR/runs/KEY``; at the end only the worst
``keep_runs`` by error and the failures are kept (disk stays bounded), the
others' rows keep their figures with ``run_dir`` empty.
"""
from __future__ import annotations

import json
import resource
import shutil
import sys
from pathlib import Path
from typing import Callable, Optional

from navfuse.campaign.results import append_row, read_rows, write_parquet
from navfuse.campaign.spec import Campaign, RunSpec

MAX_RETRIES = 2  # a lost worker's task runs again this many times


def reset_peak_rss() -> None:
    """Start this process's peak RSS again from its current RSS (Linux: ``clear_refs`` 5, proc(5)), so that a
    worker running many tasks reports each run's own peak. Elsewhere a no-op: the peak is the worker's."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        pass


def _rss_mb() -> float:
    """Peak RSS of this process since :func:`reset_peak_rss` (``VmHWM``; the process's lifetime peak where
    there is no ``/proc``)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return round(int(line.split()[1]) / 1024.0, 1)
    except OSError:
        pass
    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return round(kb / 1024.0 if sys.platform != "darwin" else kb / 1024.0 / 1024.0, 1)


def _with_own_peak_rss(task_fn: Callable[[RunSpec, str], dict]) -> Callable[[RunSpec, str], dict]:
    """``task_fn`` with the peak RSS reset before it (the row's ``rss_mb`` is then its own run's)."""
    def task(spec: RunSpec, runs_dir: str) -> dict:
        reset_peak_rss()
        return task_fn(spec, runs_dir)
    return task


def row_of(spec: RunSpec, summary: dict, figures: dict, run_dir: str, wall_s: float,
           dr_bound_m: Optional[float] = None) -> dict:
    """The results row of a replay: the run's identity, its figures flattened (the first attack window's)."""
    windows = (figures.get("integrity") or {}).get("windows") or [{}]
    w = windows[0]
    integ = summary.get("integrity") or {}
    fixes = integ.get("fixes") or 0
    return scored_row(spec, {
        "duration_s": summary.get("duration_s"),
        "h_rmse_m": figures.get("h_rmse"), "h_max_m": figures.get("h_max"), "cep95_m": figures.get("cep95"),
        "nees99_coverage": figures.get("nees99"), "max_error_in_attack_m": figures.get("max_in_attack"),
        "error_30s_after_end_m": w.get("error_30s_after_end_m"), "dr_bound_m": dr_bound_m,
        "suspected_after_s": w.get("suspected_after_s"), "confirmed_after_s": w.get("confirmed_after_s"),
        "recovered_after_end_s": w.get("recovered_after_end_s"),
        "false_alarms": (figures.get("integrity") or {}).get("false_alarms"),
        "gnss_rejected_fraction": (integ.get("rejected", 0) / fixes) if fixes else None,
        "reference": figures.get("reference"),
    }, run_dir, wall_s)


def scored_row(spec: RunSpec, columns: dict, run_dir: Optional[str], wall_s: float) -> dict:
    """A finished run's row: its identity, ``columns`` (of :data:`~navfuse.campaign.results.COLUMNS`), its
    wall time and peak RSS."""
    return {**_identity(spec), "status": "ok", "error": None, "run_dir": run_dir, "wall_s": round(wall_s, 3),
            "rss_mb": _rss_mb(), **columns}


def failed_row(spec: RunSpec, error: str, wall_s: float = 0.0) -> dict:
    return {**_identity(spec), "status": "failed", "error": error[-2000:], "run_dir": None,
            "wall_s": round(wall_s, 3), "rss_mb": _rss_mb()}


def _identity(spec: RunSpec) -> dict:
    """The columns that name a run, in every row, failed or not."""
    return {"key": spec.key, "input": spec.input_name, "scenario": spec.scenario, "family": spec.family,
            "settings": spec.settings, "seed": spec.seed}


def prune(rows: list[dict], keep: int) -> list[dict]:
    """Keep the run directories of the failures and the ``keep`` worst runs (by the error in the attack
    window, else the largest error); remove the others' and clear their ``run_dir``."""
    ok = [r for r in rows if r["status"] == "ok" and r.get("run_dir")]
    score = lambda r: r.get("max_error_in_attack_m") or r.get("h_max_m") or 0.0  # noqa: E731
    worst = {r["key"] for r in sorted(ok, key=score, reverse=True)[:keep]}
    for r in ok:
        if r["key"] not in worst:
            shutil.rmtree(r["run_dir"], ignore_errors=True)
            r["run_dir"] = None
    return rows


def sim_path(runs_dir, spec: RunSpec) -> Path:
    """Where a simulated input's flight is cached: ``DIR/sims/SIM_KEY`` beside ``DIR/runs``."""
    return Path(runs_dir).parent / "sims" / spec.sim_key


def _prepare(todo: list, runs_dir: Path, prepare_fn) -> dict:
    """Each simulated input of ``todo`` made once, as Ray tasks: ``{sim_key: error}`` of those that failed."""
    import ray

    sims = {s.sim_key: s for s in todo if s.sim}
    if not sims:
        return {}
    if prepare_fn is None:
        return {k: "no simulator was given for the simulated inputs" for k in sims}
    task = ray.remote(num_cpus=1, max_retries=MAX_RETRIES)(prepare_fn)
    refs = {k: task.remote(s.sim, str(sim_path(runs_dir, s))) for k, s in sims.items()}
    errors = {}
    for k, ref in refs.items():
        try:
            err = ray.get(ref)
        except Exception as e:  # the worker was lost more than MAX_RETRIES times
            err = f"{type(e).__name__}: {e}"
        if err:
            errors[k] = err
    return errors


def run_campaign(campaign: Campaign, out_dir, task_fn: Callable[[RunSpec, str], dict], address: Optional[str] = None,
                 workers: int = 2, resume: bool = False,
                 progress: Optional[Callable[[int, int, int], None]] = None,
                 prepare_fn: Optional[Callable[[dict, str], Optional[str]]] = None) -> dict:
    """Every run of ``campaign`` not yet in ``out_dir``'s results (all of them without ``resume``), on Ray;
    ``task_fn(spec, runs_dir) -> row`` is one run (it must not raise: a failure is a :func:`failed_row`).
    ``prepare_fn(sim, dest) -> error or None`` makes a simulated input's flight in ``dest`` (:func:`sim_path`;
    kept there for a resume), once before the runs that replay it; a run whose flight failed is a failed row.

    ``progress(done, failed, total)`` after each run. Returns ``{"runs", "ran", "skipped", "failed",
    "results"}``."""
    import ray  # the campaign extra (pip install 'navfuse[campaign]')

    out = Path(out_dir)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    jsonl = out / "results.jsonl"
    if not resume and jsonl.exists():
        jsonl.unlink()
    have = {r["key"] for r in read_rows(jsonl) if r["status"] == "ok"} if resume else set()
    todo = [s for s in campaign.runs if s.key not in have]
    (out / "campaign.json").write_text(json.dumps({"name": campaign.name, "spec": str(campaign.path),
                                                   "runs": len(campaign.runs)}, indent=1) + "\n")
    ours = not ray.is_initialized()  # a caller's own Ray (a notebook, a test) is used as it is, and left up
    if ours and address:
        ray.init(address=address, log_to_driver=False)
    elif ours:
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    # Workers are reused (a fresh process a run cost a KITTI run more than the run itself: imports, the drive's
    # read); each run's peak RSS is its own all the same (reset_peak_rss).
    task = ray.remote(num_cpus=1, max_retries=MAX_RETRIES)(_with_own_peak_rss(task_fn))
    done = failed = 0
    try:
        sim_errors = _prepare(todo, out / "runs", prepare_fn)
        for spec in [s for s in todo if s.sim and s.sim_key in sim_errors]:
            append_row(jsonl, failed_row(spec, f"the simulated input failed: {sim_errors[spec.sim_key]}"))
            done, failed = done + 1, failed + 1
            if progress is not None:
                progress(done, failed, len(todo))
        pending = {task.remote(s, str(out / "runs")): s for s in todo if not (s.sim and s.sim_key in sim_errors)}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            spec = pending.pop(ready[0])
            try:
                row = ray.get(ready[0])
            except Exception as e:  # the task's worker was lost more than MAX_RETRIES times
                row = failed_row(spec, f"{type(e).__name__}: {e}")
            append_row(jsonl, row)
            done += 1
            failed += row["status"] != "ok"
            if progress is not None:
                progress(done, failed, len(todo))
    finally:
        if ours:
            ray.shutdown()
    rows = {r["key"]: r for r in read_rows(jsonl)}  # the last row of a key wins (a resumed failure)
    ordered = [rows[s.key] for s in campaign.runs if s.key in rows]
    prune(ordered, campaign.keep_runs)
    write_parquet(out / "results.parquet", ordered)
    jsonl.write_text("".join(json.dumps(r) + "\n" for r in ordered))
    return {"runs": len(campaign.runs), "ran": len(todo), "skipped": len(campaign.runs) - len(todo),
            "failed": sum(r["status"] != "ok" for r in ordered), "results": str(out / "results.parquet")}
