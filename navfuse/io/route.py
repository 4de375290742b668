"""Routes and targets from the files ground stations use, as one small set of records.

Routes
------
* QGroundControl ``.plan`` (JSON: ``mission.items[]``, ``SimpleItem`` with
  ``command`` and ``params = [p1..p4, lat, lon, alt]``; ``ComplexItem`` survey
  patterns are not expanded and are reported), home from ``plannedHomePosition``;
* QGC WPL 110 text (``QGC WPL 110`` then tab-separated ``seq current frame
  command p1 p2 p3 p4 lat lon alt autocontinue``; item 0 is home);
* a plain JSON list of ``{"lat", "lon", "alt"}`` (or ``{"waypoints": [...]}``);
* the MISSION_ITEM_INT records of a log (:class:`navfuse.types.MissionItem`).

Only navigation items that carry a position are kept: waypoint (16), loiter
(17, 18, 19, 31), land (21), takeoff (22). Heights: ``frame`` says against what
(MAVLink's MAV_FRAME: 0 global/AMSL, 3 relative to home, 10 terrain), kept as
given; :func:`Route.amsl` resolves relative heights against home.

Targets
-------
GeoJSON ``FeatureCollection`` of ``Point`` features with ``id``, ``label``,
``class`` and ``state`` (``reported`` or ``unreported``) properties, as the AR
stage draws them (reported: red with a yellow label; not reported: blue with a red label).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

NAV_COMMANDS = {16: "waypoint", 17: "loiter_unlimited", 18: "loiter_turns", 19: "loiter_time", 21: "land",
                22: "takeoff", 31: "loiter_to_alt"}
FRAME_NAMES = {0: "amsl", 3: "relative", 10: "terrain", 5: "amsl", 6: "relative", 11: "terrain"}


class RouteError(ValueError):
    """A route or targets file that cannot be read; the text names the file, the position and what was expected."""


@dataclass
class Waypoint:
    seq: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    frame: str = "relative"
    command: int = 16


@dataclass
class Route:
    waypoints: list = field(default_factory=list)
    home: Optional[Waypoint] = None
    skipped: list = field(default_factory=list)  # (position, why) of items not used
    source: str = ""

    def amsl(self) -> list[tuple[float, float, float]]:
        """``(lat, lon, alt AMSL)`` per waypoint (terrain-relative heights need a DEM: left as given)."""
        base = self.home.alt_m if self.home is not None else 0.0
        return [(w.lat_deg, w.lon_deg, w.alt_m + (base if w.frame == "relative" else 0.0)) for w in self.waypoints]


@dataclass
class Target:
    id: str
    lat_deg: float
    lon_deg: float
    alt_m: Optional[float]
    label: str = ""
    cls: str = ""
    reported: bool = False


def _check_position(path, where: str, lat, lon) -> None:
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise RouteError(f"{path}: {where}: latitude/longitude {lat}, {lon} out of range")


def _nav_item(route: Route, path, where: str, seq: int, frame: int, command: int, lat, lon, alt) -> None:
    if command not in NAV_COMMANDS:
        route.skipped.append((where, f"command {command} is not a navigation item with a position"))
        return
    if lat == 0 and lon == 0:
        route.skipped.append((where, "no position (0, 0)"))
        return
    _check_position(path, where, lat, lon)
    route.waypoints.append(Waypoint(seq, float(lat), float(lon), float(alt), FRAME_NAMES.get(frame, "amsl"), command))


def _load_json(path):
    """The file's JSON, or a RouteError naming the file and where the JSON breaks."""
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise RouteError(f"{path}: no such file") from None
    except json.JSONDecodeError as e:
        raise RouteError(f"{path}: line {e.lineno}, column {e.colno}: not JSON ({e.msg})") from None


def read_qgc_plan(path) -> Route:
    doc = _load_json(path)
    mission = doc.get("mission") if isinstance(doc, dict) else None
    if not isinstance(mission, dict) or not isinstance(mission.get("items"), list):
        raise RouteError(f"{path}: not a QGroundControl plan (expected a mission.items list)")
    route = Route(source=str(path))
    home = mission.get("plannedHomePosition")
    if isinstance(home, list) and len(home) >= 3:
        route.home = Waypoint(0, float(home[0]), float(home[1]), float(home[2]), "amsl", 16)
    for i, item in enumerate(mission["items"]):
        where = f"mission item {i}"
        if not isinstance(item, dict):
            raise RouteError(f"{path}: {where}: expected an object")
        if item.get("type") != "SimpleItem":
            route.skipped.append((where, f"{item.get('type')} (complex items are not expanded)"))
            continue
        params = item.get("params")
        if not isinstance(params, list) or len(params) != 7:
            raise RouteError(f"{path}: {where}: expected params as a list of 7 numbers")
        lat, lon, alt = (float(x) if x is not None else 0.0 for x in params[4:7])
        _nav_item(route, path, where, int(item.get("doJumpId", i)), int(item.get("frame", 3)),
                  int(item.get("command", 0)), lat, lon, alt)
    return route


def read_wpl(path) -> Route:
    try:
        lines = Path(path).read_text().splitlines()
    except FileNotFoundError:
        raise RouteError(f"{path}: no such file") from None
    if not lines or not lines[0].startswith("QGC WPL"):
        raise RouteError(f"{path}: line 1: expected 'QGC WPL 110'")
    route = Route(source=str(path))
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        parts = line.split("\t") if "\t" in line else line.split()
        if len(parts) != 12:
            raise RouteError(f"{path}: line {n}: expected 12 fields, found {len(parts)}")
        try:
            seq, _, frame, command = (int(x) for x in parts[:4])
            lat, lon, alt = (float(x) for x in parts[8:11])
        except ValueError as e:
            raise RouteError(f"{path}: line {n}: not a number ({e})") from None
        if seq == 0:
            _check_position(path, f"line {n}", lat, lon)
            route.home = Waypoint(0, lat, lon, alt, "amsl", command)
            continue
        _nav_item(route, path, f"line {n}", seq, frame, command, lat, lon, alt)
    return route


def read_json_list(path) -> Route:
    doc = _load_json(path)
    items = doc.get("waypoints") if isinstance(doc, dict) else doc
    if not isinstance(items, list):
        raise RouteError(f"{path}: expected a list of waypoints or {{\"waypoints\": [...]}}")
    route = Route(source=str(path))
    for i, w in enumerate(items):
        try:
            lat, lon, alt = float(w["lat"]), float(w["lon"]), float(w.get("alt", 0.0))
        except (KeyError, TypeError, ValueError):
            raise RouteError(f"{path}: waypoint {i}: expected an object with lat, lon[, alt]") from None
        _check_position(path, f"waypoint {i}", lat, lon)
        route.waypoints.append(Waypoint(i + 1, lat, lon, alt, w.get("frame", "relative"), 16))
    return route


def read_route(path) -> Route:
    """Any of the route formats, told apart by content."""
    p = Path(path)
    if not p.is_file():
        raise RouteError(f"{path}: no such file")
    head = p.read_text(errors="replace")[:200].lstrip()
    if head.startswith("QGC WPL"):
        return read_wpl(p)
    if head.startswith("{") and '"mission"' in p.read_text(errors="replace"):
        return read_qgc_plan(p)
    if head.startswith("[") or head.startswith("{"):
        return read_json_list(p)
    raise RouteError(f"{path}: not a QGC .plan, a QGC WPL file or a JSON waypoint list")


def route_from_mission_items(items) -> Route:
    """The route a log carries: the latest MISSION_ITEM_INT of each sequence number (0 is home)."""
    latest = {}
    for it in items:
        latest[it.seq] = it
    route = Route(source="log")
    for seq in sorted(latest):
        it = latest[seq]
        if seq == 0:
            route.home = Waypoint(0, it.lat_deg, it.lon_deg, it.alt_m, "amsl", it.command)
            continue
        _nav_item(route, "log", f"mission item {seq}", seq, it.frame, it.command, it.lat_deg, it.lon_deg, it.alt_m)
    return route


def read_targets(path) -> list[Target]:
    doc = _load_json(path)
    if not isinstance(doc, dict) or doc.get("type") != "FeatureCollection":
        raise RouteError(f"{path}: expected a GeoJSON FeatureCollection")
    out = []
    for i, f in enumerate(doc.get("features", [])):
        geom = (f or {}).get("geometry") or {}
        if geom.get("type") != "Point":
            raise RouteError(f"{path}: feature {i}: expected a Point geometry, found {geom.get('type')}")
        c = geom.get("coordinates", [])
        if len(c) < 2:
            raise RouteError(f"{path}: feature {i}: a Point needs [lon, lat(, alt)]")
        lon, lat = float(c[0]), float(c[1])  # GeoJSON order: longitude first
        _check_position(path, f"feature {i}", lat, lon)
        props = f.get("properties") or {}
        state = str(props.get("state", "unreported")).lower()
        if state not in ("reported", "unreported"):
            raise RouteError(f"{path}: feature {i}: state must be reported or unreported, not {state!r}")
        out.append(Target(str(props.get("id", i)), lat, lon, float(c[2]) if len(c) > 2 else None,
                          str(props.get("label", "")), str(props.get("class", "")), state == "reported"))
    return out
