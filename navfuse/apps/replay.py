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

import time
from pathlib import Path
from typing import Callable, Optional, Union

import numpy as np

from navfuse.fusion.config import NavigatorConfig
from navfuse.fusion.estimator import make_estimator
from navfuse.gnss.attacks import apply_attacks, attack_windows, parse_spec
from navfuse.io.mavlink import LogReader
from navfuse.pipeline.config import RunConfig
from navfuse.pipeline.run import Pipeline, run
from navfuse.report.online import OnlineMetrics
from navfuse.rundir import RunDirWriter
from navfuse.types import Event


def replay(log: str, out_dir: str, config: Union[RunConfig, NavigatorConfig, None] = None,
           estimator: Optional[str] = None, progress: Optional[Callable[[int], None]] = None,
           config_path: Optional[str] = None, attacks: Optional[list] = None, frames: Optional[list] = None,
           world=None, frames_source: Optional[str] = None, fix_delay_s: Optional[float] = None) -> dict:
    """Run ``log`` through the estimator; write the run directory; return the summary.

    ``config`` gives every setting; ``estimator``, ``attacks`` (parsed
    :mod:`navfuse.gnss.attacks` scenarios) and ``fix_delay_s`` override its
    ``estimator``, ``spoof`` and ``fixes.delay_s`` when given. ``frames`` and
    ``world``: the camera frames to register and the world to register them
    against; ``frames_source`` (a frames.csv or its directory) is recorded in
    config.json for the overlay video.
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
    reader = LogReader(log, progress=progress)
    est = make_estimator(cfg.estimator, cfg.navigator)
    writer, online = RunDirWriter(out), OnlineMetrics()
    pipe = Pipeline(est, cfg.estimator, [writer, online], frames, world, cfg.fixes)
    t0 = time.perf_counter()
    run(pipe, apply_attacks(reader, attacks))
    wall = time.perf_counter() - t0
    windows = attack_windows(attacks, pipe.t_first) if pipe.t_first is not None else []
    scenario = [Event(round(w[k], 6), kind, w["spec"], "scenario") for w in windows
                for k, kind in (("start_t", "attack_start"), ("end_t", "attack_end"))]
    by = writer.events_by_origin
    events = writer.write_events([by.get("reader", []), scenario, by.get(cfg.estimator, [])])
    summary = _summary(log, cfg, reader, est, pipe, online, events, windows, wall)
    writer.write_json("summary.json", summary)
    writer.write_json("config.json", _config_json(log, cfg, config_path, world, frames, frames_source, reader))
    return summary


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
        "events": _count_kinds(events),
        "truth": online.truth.summary(),
        "vs_onboard_estimate": online.onboard.summary(remove_height_offset=True),
        "attitude_vs_autopilot": online.attitude.summary(),
        "attacks": [dict(w, **online.truth.window_summary(w["start_t"], w["end_t"])) for w in windows],
        "visual_fixes": None if feed is None else dict(feed.counts, reasons=feed.reasons),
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
