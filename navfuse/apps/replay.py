"""``navfuse replay``: a log through an estimator into a run directory (:mod:`navfuse.rundir`).

The log's records (spoof scenarios applied on the way in) go through the one
loop (:class:`navfuse.pipeline.run.Pipeline`) with two sinks: the run directory
writer and the online figures (:mod:`navfuse.report.online`: error against
truth when the log has it, against the autopilot's own estimate otherwise;
attitude against the autopilot's). ``config.json`` holds the whole
:class:`~navfuse.pipeline.config.RunConfig`: replaying with it gives the same
bytes.
"""
from __future__ import annotations

import errno
import math
import os
import shutil
import time
from pathlib import Path
from typing import Callable, Optional, Union

import numpy as np

from navfuse.apps.common import attacks_of, frames_and_world, run_config, video_as_frames, warn_damage
from navfuse.console import UsageError, examples, number, progress_bar
from navfuse.feed.mavlink_out import TlogSink
from navfuse.fusion.config import NavigatorConfig
from navfuse.fusion.estimator import make_estimator
from navfuse.gnss.attacks import apply_attacks, attack_windows, parse_spec
from navfuse.register.faults import CameraFaults
from navfuse.io.logs import LogError, LogReader
from navfuse.pipeline.config import RunConfig
from navfuse.pipeline.run import Pipeline, Sink, run
from navfuse.report.online import OnlineMetrics
from navfuse.rundir import MANIFEST, OPTIONAL_RUN_FILES, RUN_FILES, TLOG, RunDirWriter, write_manifest
from navfuse.types import Event


def replay(log: str, out_dir: str, config: Union[RunConfig, NavigatorConfig, None] = None,
           estimator: Optional[str] = None, progress: Optional[Callable[[int], None]] = None,
           config_path: Optional[str] = None, attacks: Optional[list] = None, frames: Optional[list] = None,
           world=None, frames_source: Optional[str] = None, fix_delay_s: Optional[float] = None,
           tlog: bool = False, sinks: tuple = ()) -> dict:
    """Run ``log`` through the estimator; write the run directory; return the summary.

    ``config`` gives every setting; ``estimator``, ``attacks`` (parsed
    :mod:`navfuse.gnss.attacks` scenarios) and ``fix_delay_s`` override its
    ``estimator``, ``spoof`` and ``fixes.delay_s`` when given. ``frames`` and
    ``world``: the camera frames to register and the world to register them
    against; ``frames_source`` (a frames.csv or its directory) is recorded in
    config.json for the overlay video. ``tlog``: the estimate also as ``estimate.tlog`` (MAVLink, for
    MAVExplorer, mavkml, QGroundControl; :class:`~navfuse.feed.mavlink_out.TlogSink`). ``sinks``: more
    pipeline sinks (the command line's :class:`ProgressSink`).
    """
    cfg = RunConfig.of(config)
    if estimator is not None:
        cfg.estimator = estimator
    if attacks is not None:
        cfg.spoof = tuple(a.spec for a in attacks)
    if fix_delay_s is not None:
        cfg.fixes.delay_s = float(fix_delay_s)
    attacks = [parse_spec(s) for s in cfg.spoof]
    out = Path(out_dir)
    if out.exists() and not out.is_dir():  # before the replay, not after it: the run could not be moved in
        raise NotADirectoryError(errno.ENOTDIR, "exists and is not a directory (expected an output directory)",
                                 str(out))
    reader = LogReader(log, progress=progress)
    est = make_estimator(cfg.estimator, cfg.navigator)
    # Written beside ``out`` and moved in when complete: a failed or interrupted replay leaves the run that
    # was there (or nothing), never a mix of two runs or a half-written one.
    partial = out.parent / f".{out.name}.partial-{os.getpid()}"
    shutil.rmtree(partial, ignore_errors=True)
    try:
        writer, online = RunDirWriter(partial), OnlineMetrics()
        all_sinks = [writer, online] + ([TlogSink(partial / TLOG, cfg.estimator)] if tlog else []) + list(sinks)
        pipe = Pipeline(est, cfg.estimator, all_sinks, frames, world, cfg.fixes,
                        faults=CameraFaults(attacks))
        t0 = time.perf_counter()
        run(pipe, apply_attacks(reader, attacks))
        wall = time.perf_counter() - t0
        reason = unnavigable(reader.stats, pipe.outputs)
        if reason is not None:
            raise LogError(str(log), reason)
        windows = attack_windows(attacks, pipe.t_first) if pipe.t_first is not None else []
        scenario = [Event(round(w[k], 6), kind, w["spec"], "scenario") for w in windows
                    for k, kind in (("start_t", "attack_start"), ("end_t", "attack_end"))]
        by = writer.events_by_origin
        events = writer.write_events([by.get("reader", []), scenario, by.get(cfg.estimator, [])])
        summary = _summary(log, cfg, reader, est, pipe, online, events, windows, wall)
        writer.write_json("summary.json", summary)
        writer.write_json("config.json", _config_json(log, cfg, config_path, world, frames, frames_source, reader))
        _move_in(partial, out)
    finally:
        shutil.rmtree(partial, ignore_errors=True)
    return summary


def unnavigable(stats, outputs: int) -> Optional[str]:
    """Why a replay produced nothing worth a run directory (as ``inspect`` says it), or None."""
    if stats.imu_source is None:
        return "no IMU messages found; the log cannot be navigated"
    if stats.gnss_source is None:
        return "no GNSS fix found; navfuse needs one to place the estimate (the log cannot be navigated)"
    if outputs == 0:
        return "no navigation output: the estimator never aligned (too little GNSS or IMU data)"
    return None


def _move_in(partial: Path, out: Path) -> None:
    """The complete run's files into ``out`` (made if new), each replacing its namesake atomically; what else
    ``out`` holds (an overlay, a report) stays. The manifest goes first: stopped half-way, the files left
    disagree with it and are refused, never read as one run."""
    write_manifest(partial)
    out.mkdir(parents=True, exist_ok=True)
    for name in (MANIFEST, *RUN_FILES, *OPTIONAL_RUN_FILES):
        if (partial / name).is_file():
            os.replace(partial / name, out / name)
        elif name in OPTIONAL_RUN_FILES and (out / name).is_file():
            os.remove(out / name)  # the old run's: not this run's


def _summary(log, cfg: RunConfig, reader, est, pipe: Pipeline, online: OnlineMetrics, events, windows,
             wall: float) -> dict:
    stats, feed = reader.stats, pipe.feed
    duration = (pipe.t_last - pipe.t_first) if pipe.t_first is not None else 0.0
    summary = {
        "log": str(log), "estimator": cfg.estimator,
        "duration_s": round(duration, 3), "wall_s": round(wall, 3),
        "realtime_factor": round(duration / wall, 1) if wall > 0 else None,
        "outputs": pipe.outputs,
        "origin": None if est.frame is None else {"lat": est.frame.lat0_deg, "lon": est.frame.lon0_deg,
                                                   "alt": est.frame.alt0_m},
        "reader": {"format": stats.format, "imu_source": stats.imu_source, "gnss_source": stats.gnss_source,
                   "imu_rate_hz": round(reader.imu_rate_hz(), 2), "skipped_bytes": stats.skipped_bytes,
                   "warnings": stats.warnings, "clock": stats.clock.as_dict()},
        "estimator_counters": est.counters,
        "imu_noise": est.noise_fit,
        "integrity": getattr(est, "integrity_stats", None),
        "events": _count_kinds(events),
        "truth": online.truth.summary(),
        "vs_onboard_estimate": online.onboard.summary(remove_height_offset=True),
        "attitude_vs_autopilot": online.attitude.summary(),
        "attitude_vs_truth": online.attitude_truth.summary(),
        "attacks": [dict(w, **online.truth.window_summary(w["start_t"], w["end_t"])) for w in windows],
        "visual_fixes": None if feed is None else dict(feed.counts, reasons=feed.reasons,
                                                       sigma_scale=dict(feed.trust.scales)),
    }
    if est.update_ms:
        u = np.asarray(est.update_ms)
        summary["update_ms"] = {q: round(float(np.percentile(u, int(q[1:]))), 3) for q in ("p50", "p95", "p99")}
    return summary


def _config_json(log, cfg: RunConfig, config_path, world, frames, frames_source, reader) -> dict:
    """The RunConfig in full, with the run's inputs (what the reader chose, where the frames came from)."""
    d = cfg.to_dict()
    stats = reader.stats
    return {"log": str(Path(log).resolve()), "estimator": d["estimator"], "config_file": config_path,
            "spoof": d["spoof"], "world": None if world is None else world.describe(), "frames": len(frames or []),
            "frames_source": None if frames_source is None else str(Path(frames_source).resolve()),
            "navigator": d["navigator"], "fixes": d["fixes"],
            "reader": {"sysid": stats.sysid, "imu_source": stats.imu_source, "gnss_source": stats.gnss_source}}


def _count_kinds(events: list) -> dict:
    out: dict = {}
    for e in events:
        out[e["kind"]] = out.get(e["kind"], 0) + 1
    return out



class ProgressSink(Sink):
    """The replay's place on its progress bar's postfix: the log time of the newest output and, with frames,
    the camera fixes accepted of those tried (at most four refreshes a second)."""

    def __init__(self, bar, every_s: float = 0.25):
        self.bar, self.every_s = bar, every_s
        self.t: Optional[float] = None
        self.frames = self.fixes = 0
        self._shown = -math.inf

    def on_solution(self, sol) -> None:
        self.t = sol.t
        self._show()

    def on_fix(self, frame, row: dict, context: tuple) -> None:
        self.frames += 1
        self.fixes += int(bool(row["accepted"]))
        self._show()

    def text(self) -> str:
        out = f"log t {self.t:.1f} s" if self.t is not None else "aligning"
        return out + (f", camera fixes {self.fixes}/{self.frames}" if self.frames else "")

    def _show(self) -> None:
        now = time.monotonic()
        if now - self._shown >= self.every_s:
            self._shown = now
            self.bar.set_postfix_str(self.text())

    def close(self, pipeline) -> None:
        self.bar.set_postfix_str(self.text())


def command(args) -> int:
    config = run_config(args.config)
    attacks = attacks_of(args.spoof) if args.spoof else None  # else the config's
    video_as_frames(args)
    if not args.force and any((Path(args.out) / name).is_file() for name in (MANIFEST, "summary.json")):
        raise UsageError(f"{args.out}: already holds a run; --force replaces it (whole: a replay that fails or is "
                         f"interrupted leaves the old one)")
    frames, world = frames_and_world(args)
    size = os.path.getsize(args.log) if os.path.isfile(args.log) else 0
    with progress_bar(size, "replay") as bar:
        summary = replay(args.log, args.out, config, args.estimator, bar.update if bar is not None else None,
                         args.config, attacks, frames, world, frames_source=args.frames, fix_delay_s=args.fix_delay,
                         tlog=args.tlog_out, sinks=[ProgressSink(bar)] if bar is not None else ())
    print_replay(summary, args.out)
    warn_damage(args.log, summary["reader"]["warnings"], summary["reader"]["skipped_bytes"])
    return 0


def print_replay(summary: dict, out) -> None:
    print(f"{summary['log']}: {summary['duration_s']:.1f} s in {summary['wall_s']:.1f} s "
          f"({summary['realtime_factor']}x real time), estimator {summary['estimator']}")
    for key, label in (("truth", "truth"), ("vs_onboard_estimate", "onboard estimate")):
        m = summary.get(key)
        if m:
            print(f"  horizontal error vs {label} ({m['source']}): RMSE {m['horizontal_rmse_m']:.2f} m, "
                  f"median {m['horizontal_median_m']:.2f} m, max {m['horizontal_max_m']:.2f} m")
    vf = summary.get("visual_fixes")
    if vf:
        print(f"  visual fixes: {vf['fixes']} of {vf['frames']} frames; "
              + ", ".join(f"{k} x{n}" for k, n in sorted(vf["reasons"].items(), key=lambda kv: -kv[1])[:4]))
    for a in summary.get("attacks", []):
        extra = ""
        if "max_error_in_window_m" in a:
            extra = f": max error in the window {a['max_error_in_window_m']:.1f} m"
        print(f"  attack {a['spec']} from t = {a['start_t']:.1f} to {a['end_t']:.1f} s{extra}")
    for w in summary["reader"]["warnings"]:
        print(f"  warning: {w}")
    if summary["events"]:
        print("  events: " + ", ".join(f"{k} x{n}" for k, n in sorted(summary["events"].items())))
    print(f"  run directory: {out}")


def add_parser(sub) -> None:
    sp = sub.add_parser("replay", help="run a log through the estimator into a run directory",
                        **examples('navfuse replay logs/px4_octo_2015-06-11.px4log --out out/px4', 'navfuse replay flight.tlog --out out/ramp --spoof ramp:start=60,dur=120,rate=2', 'navfuse replay flight.tlog --frames frames/ --out out/fixes --estimator ekf --force'))
    sp.add_argument("log")
    sp.add_argument("--out", required=True, help="run directory to write")
    sp.add_argument("--estimator", choices=["navfuse", "ekf", "gnss"], default=None,
                    help="navfuse (default), the EKF baseline, or the GNSS fixes alone (default: the config's)")
    sp.add_argument("--config", help="JSON or TOML settings (a run's config.json reruns it; see README)")
    sp.add_argument("--spoof", action="append", metavar="SPEC",
                    help="spoof/jam scenario, e.g. ramp:start=200,dur=60,rate=1,bearing=90 (repeatable)")
    g = sp.add_mutually_exclusive_group()
    g.add_argument("--frames", help="directory with frames.csv (or the CSV): register each frame for a fix")
    g.add_argument("--video", metavar="FILE", help="a video whose frames to register; camera data per frame in the "
                                                   "sidecar FILE.csv (frames.csv's columns, 'frame' for 'file')")
    sp.add_argument("--fix-delay", type=number(float, 0, 5), default=None, metavar="S",
                    help="fuse each frame's fix S seconds (log time) after the frame, as serve does "
                         "(default: the config's fixes.delay_s, 0)")
    sp.add_argument("--world", help="world directory (world.json) for --frames; default: the frames' directory")
    sp.add_argument("--force", action="store_true", help="replace the run already in --out")
    sp.add_argument("--tlog-out", action="store_true",
                    help="also write the estimate as RUN/estimate.tlog (HEARTBEAT, ODOMETRY, GLOBAL_POSITION_INT "
                         "at 10 Hz of log time: MAVExplorer, mavkml, QGroundControl's replay)")
    sp.set_defaults(func=command)
