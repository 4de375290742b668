"""Routes and targets: the ground stations' formats, the log's mission, and clear errors."""
import json

import pytest

from navfuse.io.logs import read_log
from navfuse.io.route import RouteError, read_route, read_targets, route_from_mission_items
from navfuse.types import MissionItem

PLAN = {
    "fileType": "Plan", "version": 1,
    "mission": {
        "plannedHomePosition": [-34.0, 20.5, 150.0],
        "items": [
            {"type": "SimpleItem", "command": 22, "frame": 3, "doJumpId": 1, "params": [0, 0, 0, None, -34.0, 20.5, 50]},
            {"type": "SimpleItem", "command": 16, "frame": 3, "doJumpId": 2, "params": [0, 0, 0, None, -34.01, 20.51, 120]},
            {"type": "ComplexItem", "complexItemType": "survey"},
            {"type": "SimpleItem", "command": 178, "frame": 2, "doJumpId": 3, "params": [1, 15, -1, 0, 0, 0, 0]},
            {"type": "SimpleItem", "command": 21, "frame": 3, "doJumpId": 4, "params": [0, 0, 0, None, -34.0, 20.5, 0]},
        ],
    },
}


def test_qgc_plan(tmp_path):
    p = tmp_path / "m.plan"
    p.write_text(json.dumps(PLAN))
    r = read_route(p)
    assert [w.command for w in r.waypoints] == [22, 16, 21]
    assert r.home.alt_m == 150.0 and r.waypoints[1].lat_deg == -34.01
    assert r.amsl()[1] == (-34.01, 20.51, 270.0)  # relative to home
    assert [why for _, why in r.skipped][0].startswith("ComplexItem") and len(r.skipped) == 2


def test_wpl(tmp_path):
    p = tmp_path / "m.waypoints"
    p.write_text("QGC WPL 110\n"
                 "0\t1\t0\t16\t0\t0\t0\t0\t-34.0\t20.5\t150.0\t1\n"
                 "1\t0\t3\t22\t0\t0\t0\t0\t-34.0\t20.5\t50.0\t1\n"
                 "2\t0\t3\t16\t0\t0\t0\t0\t-34.02\t20.52\t100.0\t1\n")
    r = read_route(p)
    assert r.home.lat_deg == -34.0 and [w.seq for w in r.waypoints] == [1, 2]
    p.write_text("QGC WPL 110\n0\t1\t0\t16\t0\t0\n")
    with pytest.raises(RouteError, match="line 2: expected 12 fields"):
        read_route(p)


def test_json_list_and_errors(tmp_path):
    p = tmp_path / "w.json"
    p.write_text(json.dumps([{"lat": 1.0, "lon": 2.0, "alt": 30}, {"lat": 1.001, "lon": 2.0}]))
    r = read_route(p)
    assert len(r.waypoints) == 2 and r.waypoints[1].alt_m == 0.0
    p.write_text(json.dumps([{"lat": 100.0, "lon": 2.0}]))
    with pytest.raises(RouteError, match="waypoint 0: latitude/longitude"):
        read_route(p)
    p.write_text("hello")
    with pytest.raises(RouteError, match="not a QGC"):
        read_route(p)
    with pytest.raises(RouteError, match="no such file"):
        read_route(tmp_path / "missing.plan")


def test_route_from_a_log(tmp_path):
    from logfactory import write_vehicle_tlog

    path = tmp_path / "v.tlog"
    write_vehicle_tlog(path, duration_s=1.0)
    recs, _ = read_log(str(path))
    r = route_from_mission_items([x for x in recs if isinstance(x, MissionItem)])
    assert r.home is not None and r.home.lat_deg == pytest.approx(47.4)


def test_targets(tmp_path):
    p = tmp_path / "t.geojson"
    p.write_text(json.dumps({"type": "FeatureCollection", "features": [
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": [20.51, -34.0, 200.0]},
         "properties": {"id": "T1", "label": "truck", "class": "vehicle", "state": "reported"}},
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": [20.52, -34.01]},
         "properties": {"id": "T2", "label": "hut"}}]}))
    t = read_targets(p)
    assert (t[0].lat_deg, t[0].lon_deg, t[0].reported) == (-34.0, 20.51, True)  # GeoJSON is lon, lat
    assert t[1].alt_m is None and not t[1].reported
    p.write_text(json.dumps({"type": "FeatureCollection", "features": [
        {"type": "Feature", "geometry": {"type": "LineString", "coordinates": []}}]}))
    with pytest.raises(RouteError, match="feature 0: expected a Point"):
        read_targets(p)
