"""``navfuse bench ar --klv FILE``: the camera chain checked against a real MISB stream.

For each packet (omitted values carried over from earlier ones), the line of
sight from the platform and sensor angles (:mod:`navfuse.ar.camera`) meets the
ground four ways, and is compared with the frame centre the packet reports
(tags 23-25): at the slant range (tag 21) and the frame-centre elevation (tag
25) in the line of sight's vertical plane (the angles give the azimuth, range
and height the depression: the headline figure); along the slant range; on the
reported frame-centre elevation; on a flat plane at that elevation (the
baseline the issue quotes: 5.0 m median / 14.5 m p90). The four image corners
(rays through the corners of the HFOV x VFOV image) on the raised ellipsoid are
compared with the packet's corners (frame centre + offsets, tags 26-33, or
full corners 82-89). Heights are used as the packet gives them (MSL) on both
ends: a geoid offset common to sensor and ground moves the result by
centimetres.
"""
from __future__ import annotations

import time

import numpy as np

from navfuse.ar.camera import R_ned_sensor_st0601, ground_point, pixel_ray_sensor, range_height_point
from navfuse.geo import LocalFrame
from navfuse.io.klv import KlvState, read_klv

CORNERS_UV = {1: (-1.0, -1.0), 2: (1.0, -1.0), 3: (1.0, 1.0), 4: (-1.0, 1.0)}  # upper-left, clockwise
NEEDED = ("platform_heading_deg", "sensor_latitude_deg", "sensor_longitude_deg", "sensor_true_altitude_m",
          "sensor_relative_azimuth_deg", "sensor_relative_elevation_deg", "frame_center_latitude_deg",
          "frame_center_longitude_deg", "frame_center_elevation_m")


def _angle(v: dict, full: str, short: str) -> float:
    x = v.get(full)
    if x is None:
        x = v.get(short)
    return 0.0 if x is None else x


def _flat_point(v: dict, R: np.ndarray, ground_h: float):
    frame = LocalFrame(v["sensor_latitude_deg"], v["sensor_longitude_deg"], v["sensor_true_altitude_m"])
    d_ned = R @ np.array([1.0, 0.0, 0.0])
    if d_ned[2] <= 0:
        return None
    s = (v["sensor_true_altitude_m"] - ground_h) / d_ned[2]
    p_enu = np.array([d_ned[1], d_ned[0], -d_ned[2]]) * s
    la, lo, h = frame.enu_to_lla(p_enu)
    return float(la), float(lo), float(h)


def _err_m(p, lat, lon, h=0.0) -> float:
    f = LocalFrame(lat, lon, h)
    e = f.lla_to_enu(p[0], p[1], h)
    return float(np.hypot(e[0], e[1]))


def _stats(x) -> dict:
    x = np.asarray(x, dtype=float)
    if not len(x):
        return {"n": 0}
    return {"n": int(len(x)), "median": round(float(np.median(x)), 3), "p90": round(float(np.percentile(x, 90)), 3),
            "max": round(float(x.max()), 3)}


def run_ar_klv(path: str) -> dict:
    pkts, stats = read_klv(path)
    state = KlvState()
    fc = {"slant": [], "range_height": [], "ellipsoid": [], "flat": []}
    corners = []
    slant_ranges = []
    t0 = time.perf_counter()
    for p in pkts:
        v = state.update(p)
        if any(v.get(k) is None for k in NEEDED):
            continue
        R = R_ned_sensor_st0601(v["platform_heading_deg"], _angle(v, "platform_pitch_full_deg", "platform_pitch_deg"),
                                _angle(v, "platform_roll_full_deg", "platform_roll_deg"),
                                v["sensor_relative_azimuth_deg"], v["sensor_relative_elevation_deg"],
                                v.get("sensor_relative_roll_deg") or 0.0)
        lat, lon, alt = v["sensor_latitude_deg"], v["sensor_longitude_deg"], v["sensor_true_altitude_m"]
        flat, fclat, fclon, fch = None, v["frame_center_latitude_deg"], v["frame_center_longitude_deg"], \
            v["frame_center_elevation_m"]
        bore = np.array([1.0, 0.0, 0.0])
        if v.get("slant_range_m"):
            q = ground_point(lat, lon, alt, R, bore, fch, slant_m=v["slant_range_m"])
            fc["slant"].append(_err_m(q, fclat, fclon))
            slant_ranges.append(v["slant_range_m"])
            q = range_height_point(lat, lon, alt, R @ bore, v["slant_range_m"], fch)
            if q is not None:
                fc["range_height"].append(_err_m(q, fclat, fclon))
        q = ground_point(lat, lon, alt, R, bore, fch)
        if q is not None:
            fc["ellipsoid"].append(_err_m(q, fclat, fclon))
        flat = _flat_point(v, R, fch)
        if flat is not None:
            fc["flat"].append(_err_m(flat, fclat, fclon))
        if v.get("sensor_hfov_deg") and v.get("sensor_vfov_deg"):
            for k, (u, w) in CORNERS_UV.items():
                clat = v.get(f"corner_latitude_{k}_deg")
                clon = v.get(f"corner_longitude_{k}_deg")
                if clat is None and v.get(f"offset_corner_latitude_{k}_deg") is not None:
                    clat = fclat + v[f"offset_corner_latitude_{k}_deg"]
                    clon = fclon + v[f"offset_corner_longitude_{k}_deg"]
                if clat is None or clon is None:
                    continue
                q = ground_point(lat, lon, alt, R, pixel_ray_sensor(u, w, v["sensor_hfov_deg"], v["sensor_vfov_deg"]),
                                 fch)
                if q is not None:
                    corners.append(_err_m(q, clat, clon))
    ms = (time.perf_counter() - t0) * 1e3 / max(1, len(pkts))
    return {
        "klv_file": path, "klv_packets": len(pkts), "skipped_bytes": stats.skipped_bytes,
        "bad_checksums": stats.bad_checksum,
        "slant_range_m": _stats(slant_ranges),
        "frame_centre_error_m": _stats(fc["range_height"] or fc["slant"] or fc["ellipsoid"]),
        "frame_centre_error_by_method_m": {k: _stats(x) for k, x in fc.items()},
        "corner_error_m": _stats(corners),
        "ms_per_packet": round(ms, 3),
        "method": "frame centre at the slant range (tag 21) and the frame-centre elevation (tag 25), in the "
                  "vertical plane of the line of sight (its azimuth from the angles); corners on the ellipsoid "
                  "raised to the frame-centre elevation",
    }


__all__ = ["run_ar_klv"]
