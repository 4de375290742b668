"""``navfuse campaign SPEC --out DIR``: many replays (logs x attacks x settings x repeats) on Ray.

Here rather than in ``apps``: a run is a replay or a KITTI bench run, so the task composes both rooms.
"""
from __future__ import annotations

import json
import shutil
import sys
import time
import traceback
from pathlib import Path
from typing import Optional

from navfuse.apps.replay import replay
from navfuse.bench.kitti import kitti_scored_run
from navfuse.bench.quadrotor import quadrotor_scored_run
from navfuse.campaign.run import failed_row, row_of, run_campaign, scored_row, sim_path
from navfuse.campaign.spec import CLEAN, KITTI, QUADROTOR, CampaignError, RunSpec, load_campaign
from navfuse.config import from_dict
from navfuse.console import UsageError, examples, interactive, number
from navfuse.extras import require
from navfuse.gnss.attacks import parse_spec
from navfuse.io.frames import read_frames_csv
from navfuse.report.build import run_figures
from navfuse.sim.simulate import SimConfig, simulate
from navfuse.terrain.world import load_world


def run_one(spec: RunSpec, runs_dir: str) -> dict:
    """One campaign run (a Ray task): replay ``spec`` into ``runs_dir/KEY`` and score it against the log's
    reference (KITTI, a quadrotor path: the bench's own scored run, no directory); never raises (a failure is
    a row saying why, and its directory is removed)."""
    t0 = time.perf_counter()
    out = Path(runs_dir) / spec.key[:16]
    try:
        columns = _held_data_set_run(spec)
        if columns is not None:
            return scored_row(spec, columns, None, time.perf_counter() - t0)
        log, inputs = _log_and_frames(spec, runs_dir)
        summary = replay(log, str(out), spec.run_config(), **inputs)
        gnss_attack = not spec.family.startswith("cam")  # a camera fault leaves the GNSS alone: no DR bound
        dr = (_dr_bound(spec, log, inputs, Path(runs_dir) / f"{spec.key[:16]}.dr") if spec.dr_bound and gnss_attack
              else None)
        return row_of(spec, summary, run_figures(out), str(out), time.perf_counter() - t0, dr)
    except Exception as e:  # every failure of one run is that run's row, never the campaign's end
        shutil.rmtree(out, ignore_errors=True)
        return failed_row(spec, f"{type(e).__name__}: {e}\n{traceback.format_exc(limit=3)}", time.perf_counter() - t0)


def _held_data_set_run(spec: RunSpec) -> Optional[dict]:
    """The columns of a run on KITTI or a quadrotor path (the benches' scored run); None for a log or a flight."""
    scenario = None if spec.scenario == CLEAN else spec.scenario
    if spec.input == KITTI:
        return kitti_scored_run(scenario, spec.config, spec.dr_bound)
    if spec.input.startswith(QUADROTOR):
        return quadrotor_scored_run(spec.input[len(QUADROTOR):], scenario, spec.config, spec.dr_bound)
    return None


def _log_and_frames(spec: RunSpec, runs_dir: str) -> tuple[str, dict]:
    """The log a run replays and, for a simulated input, its frames and world (the flight in the cache)."""
    if not spec.sim:
        return spec.input, {}
    d = sim_path(runs_dir, spec)
    inputs = {"world": load_world(d)}
    if (d / "frames.csv").is_file():
        inputs.update(frames=read_frames_csv(d)[0], frames_source=str(d))
    return str(d / "flight.tlog"), inputs


def prepare_sim(sim: dict, dest: str) -> Optional[str]:
    """A simulated input's flight written to ``dest`` (a Ray task, once per flight); kept if already there.
    Returns None, or the error that stopped it (its partial directory removed)."""
    d = Path(dest)
    if (d / "simulation.json").is_file():
        return None
    tmp = d.with_name(d.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        simulate(from_dict(SimConfig, sim, "simulated"), tmp, progress=False)
        tmp.rename(d)
        return None
    except Exception as e:  # a flight that cannot be made fails its runs, not the campaign
        shutil.rmtree(tmp, ignore_errors=True)
        return f"{type(e).__name__}: {e}"


def _dr_bound(spec: RunSpec, log: str, inputs: dict, scratch: Path) -> Optional[float]:
    """The dead-reckoning bound of ``spec``'s attack: the largest error in its window denied, monitor off,
    against the log's reference (a replay into ``scratch``, removed)."""
    a = parse_spec(spec.scenario)
    cfg = spec.run_config()
    cfg.spoof, cfg.navigator.integrity = (f"denial:start={a.start_s:g},dur={a.dur_s:g}",), False
    try:
        replay(log, str(scratch), cfg, **inputs)
        return run_figures(scratch).get("max_in_attack")
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def command(args) -> int:
    try:
        campaign = load_campaign(args.spec)
    except CampaignError as e:
        raise UsageError(str(e)) from None
    require("ray", "navfuse campaign")
    require("pyarrow", "navfuse campaign")
    bar = None
    if interactive():
        from tqdm import tqdm

        bar = tqdm(total=len(campaign.runs), desc="campaign", unit="run")

    def progress(done: int, failed: int, total: int) -> None:
        if bar is not None:
            bar.total = total
            bar.update(1)
            bar.set_postfix_str(f"{failed} failed")

    print(f"{campaign.name}: {len(campaign.runs)} runs ({args.spec})", file=sys.stderr)
    result = run_campaign(campaign, args.out, run_one, args.address, args.workers, args.resume, progress, prepare_sim)
    if bar is not None:
        bar.close()
    print(json.dumps(result))
    return 0


def add_parser(sub) -> None:
    sp = sub.add_parser("campaign", help="many replays (logs x attacks x settings x repeats) as Ray tasks",
                        **examples("navfuse campaign campaigns/quick.toml --out out/quick",
                                   "navfuse campaign campaigns/integrity.toml --out out/integrity --resume",
                                   "navfuse campaign campaigns/integrity.toml --out /shared/out --address auto"))
    sp.add_argument("spec", help="the campaign's TOML (navfuse/campaign/spec.py shows its tables)")
    sp.add_argument("--out", required=True, help="results.parquet, results.jsonl and the kept run directories")
    sp.add_argument("--address", help="a Ray cluster: auto (this machine's) or ray://HOST:PORT (default: a local "
                                      "Ray of --workers CPUs)")
    sp.add_argument("--workers", type=number(int, 1), default=2, help="CPUs of the local Ray (default 2)")
    sp.add_argument("--resume", action="store_true", help="skip the runs already in --out's results")
    sp.set_defaults(func=command)
