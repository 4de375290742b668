"""A run in the formats other tools read: GeoJSON and KML (QGIS, Google Earth), TUM with attitude (evo).

Pure builders over a run's tracks (:class:`~navfuse.report.runio.Track`, in
the run's local ENU ``frame``); ``navfuse report`` writes what they return.

Layers, each a named line: the estimate, the reference (truth, or the
autopilot's estimate), the GNSS as received; each attack window as the
estimate's stretch inside it; each camera fix as a point (accepted or not,
with its source and 1-sigma). Coordinates are WGS-84 longitude, latitude and
height (GeoJSON's ``[lon, lat, alt]`` order; KML ``lon,lat,alt`` with
``altitudeMode absolute``). A line keeps at most :data:`MAX_POINTS` points,
evenly spaced in its samples (the first and the last kept): a 30-minute
estimate at IMU rate would otherwise be hundreds of thousands.

TUM (``t x y z qx qy qz qw``): the position in the run's ENU frame, and the
attitude ``R_enu_body`` (body FRD) from trajectory.csv's roll, pitch, yaw
(:func:`navfuse.geo.R_enu_frd_from_euler`), so evo's rotation errors are the
estimate's. The same poses in UTM (:func:`utm_epsg`: the zone of the origin,
no Norway/Svalbard exceptions) for ``evo_traj --map_tile EPSG:CODE``, the
attitude turned by the UTM grid's convergence at the origin (under 0.1 deg
for a flight of a few km, whose change across the flight is ignored).
"""
from __future__ import annotations

import math
from typing import Optional
from xml.sax.saxutils import escape

import numpy as np

from navfuse.geo import LocalFrame, R_enu_frd_from_euler, R_to_quat, rot_z

MAX_POINTS = 5000
KML_COLOURS = {"estimate": "ff0000ff", "reference": "ff00ff00", "gnss": "ffffff00", "attack": "ff00a5ff",
               "fix_accepted": "ffff00ff", "fix_refused": "ff808080"}  # aabbggrr


def decimated(n: int, max_points: int = MAX_POINTS) -> np.ndarray:
    """Indices of at most ``max_points`` of ``n`` samples, evenly spread, the first and the last included."""
    if n <= max_points:
        return np.arange(n)
    return np.unique(np.round(np.linspace(0, n - 1, max_points)).astype(int))


def _lla(frame: LocalFrame, p_enu: np.ndarray) -> np.ndarray:
    lat, lon, alt = frame.enu_to_lla(np.asarray(p_enu, float))
    return np.column_stack([np.atleast_1d(lon), np.atleast_1d(lat), np.atleast_1d(alt)])


def layers_of(frame: LocalFrame, tracks: list, attacks: list, fixes: Optional[dict]) -> list[dict]:
    """The run as layers: ``{"name", "kind", "lla": (N, 3) lon/lat/alt, "t"}`` lines for ``tracks`` (``(kind,
    Track)``; kind ``estimate``, ``reference`` or ``gnss``), one ``attack`` line per window (the first
    estimate's stretch inside it), and ``fix`` points with their properties."""
    out = []
    for kind, tr in tracks:
        if tr is None or len(tr.t) == 0:
            continue
        keep = decimated(len(tr.t))
        out.append({"name": tr.name, "kind": kind, "t": tr.t[keep], "lla": _lla(frame, tr.p_enu[keep])})
    estimate = next((tr for kind, tr in tracks if kind == "estimate" and tr is not None), None)
    for w in attacks if estimate is not None else []:
        sel = (estimate.t >= w["start_t"]) & (estimate.t <= w["end_t"])
        if sel.sum() >= 2:
            idx = np.flatnonzero(sel)[decimated(int(sel.sum()))]
            out.append({"name": f"attack {w['spec']}", "kind": "attack", "t": estimate.t[idx],
                        "lla": _lla(frame, estimate.p_enu[idx])})
    if fixes is not None:
        ok = np.all(np.isfinite(fixes["p_enu"]), axis=1)
        for i in np.flatnonzero(ok):
            out.append({"name": f"{fixes['source'][i]} fix at {fixes['t'][i]:.2f} s", "kind": "fix",
                        "t": fixes["t"][i:i + 1], "lla": _lla(frame, fixes["p_enu"][i:i + 1]),
                        "accepted": bool(fixes["accepted"][i]), "source": str(fixes["source"][i]),
                        "sigma_h_m": float(fixes["sigma_h"][i])})
    return out


def geojson(layers: list[dict]) -> dict:
    """A GeoJSON FeatureCollection of the layers (lines as LineString, fixes as Point)."""
    features = []
    for layer in layers:
        coords = [[round(float(x), 8), round(float(y), 8), round(float(z), 3)] for x, y, z in layer["lla"]]
        props = {k: v for k, v in layer.items() if k not in ("lla", "t")}
        props["t_start"], props["t_end"] = float(layer["t"][0]), float(layer["t"][-1])
        geometry = {"type": "Point", "coordinates": coords[0]} if layer["kind"] == "fix" else \
            {"type": "LineString", "coordinates": coords}
        features.append({"type": "Feature", "geometry": geometry, "properties": props})
    return {"type": "FeatureCollection", "features": features}


def kml(layers: list[dict], title: str) -> str:
    """A KML document of the layers, each a Placemark styled by its kind."""
    styles = "".join(f'<Style id="{k}"><LineStyle><color>{c}</color><width>2</width></LineStyle>'
                     f'<IconStyle><color>{c}</color></IconStyle></Style>' for k, c in KML_COLOURS.items())
    marks = []
    for layer in layers:
        coords = " ".join(f"{x:.8f},{y:.8f},{z:.3f}" for x, y, z in layer["lla"])
        if layer["kind"] == "fix":
            style = "fix_accepted" if layer["accepted"] else "fix_refused"
            geometry = f"<Point><altitudeMode>absolute</altitudeMode><coordinates>{coords}</coordinates></Point>"
            desc = f"{'accepted' if layer['accepted'] else 'refused'}, sigma_h {layer['sigma_h_m']:.2f} m"
        else:
            style = layer["kind"]
            geometry = (f"<LineString><altitudeMode>absolute</altitudeMode><coordinates>{coords}</coordinates>"
                        f"</LineString>")
            desc = f"{layer['t'][0]:.2f} to {layer['t'][-1]:.2f} s"
        marks.append(f"<Placemark><name>{escape(layer['name'])}</name><description>{escape(desc)}</description>"
                     f"<styleUrl>#{style}</styleUrl>{geometry}</Placemark>")
    return ('<?xml version="1.0" encoding="UTF-8"?>\n<kml xmlns="http://www.opengis.net/kml/2.2"><Document>'
            f"<name>{escape(title)}</name>{styles}{''.join(marks)}</Document></kml>\n")


def quats_wxyz(rpy_deg: np.ndarray) -> np.ndarray:
    """``R_enu_body`` as unit quaternions (w, x, y, z) from roll, pitch, yaw in degrees (trajectory.csv's)."""
    r = np.radians(np.asarray(rpy_deg, float))
    return np.array([R_to_quat(R_enu_frd_from_euler(*row)) for row in r])


def utm_epsg(lat_deg: float, lon_deg: float) -> int:
    """The EPSG code of the WGS-84 UTM zone holding the point (326zz north, 327zz south)."""
    zone = int((lon_deg + 180.0) // 6.0) % 60 + 1
    return (32600 if lat_deg >= 0.0 else 32700) + zone


def to_utm(frame: LocalFrame, p_enu: np.ndarray, epsg: int) -> tuple[np.ndarray, float]:
    """ENU positions as UTM ``(easting, northing, height)`` in ``epsg``, and the grid convergence (rad) at the
    origin: the angle from true north to grid north, the turn an ENU attitude needs to be a UTM one."""
    from pyproj import Transformer

    to = Transformer.from_crs("EPSG:4326", f"EPSG:{epsg}", always_xy=True)
    lat, lon, alt = frame.enu_to_lla(np.asarray(p_enu, float))
    x, y = to.transform(np.atleast_1d(lon), np.atleast_1d(lat))
    # Grid north at the origin: the direction in which a step north moves the UTM coordinates.
    x0, y0 = to.transform(frame.lon0_deg, frame.lat0_deg)
    x1, y1 = to.transform(frame.lon0_deg, frame.lat0_deg + 1e-4)
    convergence = math.atan2(x1 - x0, y1 - y0)
    return np.column_stack([x, y, np.atleast_1d(alt)]), convergence


def utm_quats_wxyz(rpy_deg: np.ndarray, convergence_rad: float) -> np.ndarray:
    """The ENU attitudes as attitudes in the UTM grid (x easting, y northing, z up). A step north in ENU,
    ``(0, 1)``, is ``(sin c, cos c)`` on the grid: ``R_utm_enu = Rz(-c)``."""
    R_utm_enu = rot_z(-convergence_rad)
    r = np.radians(np.asarray(rpy_deg, float))
    return np.array([R_to_quat(R_utm_enu @ R_enu_frd_from_euler(*row)) for row in r])
