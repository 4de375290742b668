"""``navfuse inspect``: what a log holds, at what rates, and what navfuse will use from it."""
from __future__ import annotations

import math
from typing import Callable, Optional

from navfuse.io.logs import LogReader

# Record kinds that make up each sensor entry of the summary.
SENSOR_KINDS = {
    "imu": "ImuSample",
    "gnss": "GnssFix",
    "baro": "BaroSample",
    "mag": "MagSample",
    "truth": "Truth",
    "onboard_estimate": "OnboardEstimate",
    "camera": "CameraEvent",
    "attitude": "AttitudeRef",
    "gimbal": "GimbalAttitude",
    "mission": "MissionItem",
}
MIN_PREINTEGRATION_RATE_HZ = 50.0


def summarize(path: str, progress: Optional[Callable[[int], None]] = None, **reader_kw) -> dict:
    """Read the whole log once and describe it (the JSON of ``navfuse inspect --json``)."""
    reader = LogReader(path, progress=progress, **reader_kw)
    t_min, t_max = math.inf, -math.inf
    for rec in reader:
        if type(rec).__name__ != "StreamEvent":
            t_min = min(t_min, rec.t)
            t_max = max(t_max, rec.t)
    s = reader.stats
    messages = {name: {"count": n, "rate_hz": round(s.rate_hz(name), 3)}
                for name, n in sorted(s.messages.items())}
    sensors = {}
    for key, kind in SENSOR_KINDS.items():
        entries = [(k, n) for k, n in s.records.items() if k.split(":", 1)[0] == kind]
        if not entries:
            sensors[key] = None
            continue
        # The primary entry is the most frequent source; others listed beside it.
        entries.sort(key=lambda kn: -kn[1])
        main_key, main_n = entries[0]
        sensors[key] = {
            "source": main_key.split(":", 1)[1],
            "rate_hz": round(s.record_rate_hz(main_key), 3),
            "count": main_n,
        }
        if len(entries) > 1:
            sensors[key]["others"] = {k.split(":", 1)[1]: n for k, n in entries[1:]}
    duration = (t_max - t_min) if t_max >= t_min else 0.0
    return {
        "file": str(path),
        "format": s.format,
        "duration_s": round(duration, 3),
        "start_s": None if math.isinf(t_min) else round(t_min, 6),
        "messages": messages,
        "sensors": sensors,
        "warnings": list(s.warnings),
        "skipped_bytes": s.skipped_bytes,
        "damaged_regions": s.bad_regions,
        "decode_errors": s.decode_errors,
        "systems": {str(k): v for k, v in sorted(s.systems.items())},
        "vehicle_sysid": s.sysid,
        "clock": s.clock.as_dict(),
    }


def format_summary(summary: dict) -> str:
    """A person's view of :func:`summarize`."""
    lines = [f"{summary['file']}  ({summary['format']}, {summary['duration_s']:.1f} s)"]
    if summary.get("vehicle_sysid") is not None and len(summary.get("systems", {})) > 1:
        lines.append(f"  vehicle: system {summary['vehicle_sysid']} of {', '.join(summary['systems'])}")
    lines.append("  sensors:")
    for key, entry in summary["sensors"].items():
        if entry is None:
            lines.append(f"    {key:<17} -")
            continue
        extra = ""
        if entry.get("others"):
            extra = "  (also " + ", ".join(f"{k} x{n}" for k, n in entry["others"].items()) + ")"
        lines.append(f"    {key:<17} {entry['source']:<30} {entry['rate_hz']:8.2f} Hz  x{entry['count']}{extra}")
    lines.append(f"  messages: {sum(m['count'] for m in summary['messages'].values())} "
                 f"of {len(summary['messages'])} types")
    top = sorted(summary["messages"].items(), key=lambda kv: -kv[1]["count"])[:12]
    for name, m in top:
        lines.append(f"    {name:<30} {m['count']:8d}  {m['rate_hz']:8.2f} Hz")
    if summary["skipped_bytes"]:
        lines.append(f"  skipped bytes: {summary['skipped_bytes']} in {summary['damaged_regions']} region(s)")
    for w in summary["warnings"]:
        lines.append(f"  warning: {w}")
    return "\n".join(lines)
