"""Checks that a rendered frame and the map agree (used by the tests and bench_sim).

``frame_map_agreement`` renders the world at a camera pose and takes DEM nodes
in view (exact mesh vertices). Each is projected to a pixel with the pinhole
model; the renderer's per-pixel map coordinate, interpolated at that pixel,
must be the node's own map position. The difference is turned into frame
pixels through the local Jacobian ``d(map)/d(u, v)`` of the rendering.
Nodes hidden behind relief (more than 5 map pixels off) are counted apart.
The NCC compares the frame (before the sensor look) with the map, both sampled
at the projected nodes.
"""
from __future__ import annotations

import numpy as np

from navfuse.register.ortho import ncc
from navfuse.terrain.render import project


def frame_map_agreement(world, R_enu_cam: np.ndarray, p_enu_cam: np.ndarray, K: np.ndarray, width: int,
                        height: int, n_points: int = 3000, seed: int = 0) -> dict:
    import cv2

    dem = world.dem_truth
    r = world.renderer.render(R_enu_cam, p_enu_cam, K, width, height)
    lat_c, lon_c, _ = world.frame.enu_to_lla(p_enu_cam)
    c, rr = dem.grid.colrow(lat_c, lon_c)
    rng = np.random.default_rng(seed)
    span = 150
    cols = np.clip(np.round(c + rng.uniform(-span, span, n_points)), 0, dem.grid.width - 1).astype(int)
    rows = np.clip(np.round(rr + rng.uniform(-span, span, n_points)), 0, dem.grid.height - 1).astype(int)
    lat, lon = dem.grid.latlon(cols, rows)
    uv, z = project(K, R_enu_cam, p_enu_cam, world.frame.lla_to_enu(lat, lon, dem.h_m[rows, cols]))
    inside = (z > 0) & (uv[:, 0] > 2) & (uv[:, 0] < width - 3) & (uv[:, 1] > 2) & (uv[:, 1] < height - 3)
    uv, lat, lon = uv[inside], lat[inside], lon[inside]

    def map_at(du: float, dv: float) -> np.ndarray:
        return cv2.remap(r.map_colrow, (uv[:, 0:1] + du).astype(np.float32), (uv[:, 1:2] + dv).astype(np.float32),
                         cv2.INTER_LINEAR)[:, 0, :]

    mx = map_at(0, 0)
    mc, mr = world.ortho.grid.colrow(lat, lon)
    d_map = np.stack([mc - mx[:, 0], mr - mx[:, 1]], axis=1)
    J = np.stack([(map_at(1, 0) - map_at(-1, 0)) / 2, (map_at(0, 1) - map_at(0, -1)) / 2], axis=2)
    ok = np.hypot(*d_map.T) <= 5.0
    err_px = np.linalg.norm(np.linalg.solve(J[ok], d_map[ok][:, :, None])[:, :, 0], axis=1)
    frame_gray = cv2.cvtColor(r.rgb, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
    g_frame = cv2.remap(frame_gray, uv[ok, 0:1].astype(np.float32), uv[ok, 1:2].astype(np.float32),
                        cv2.INTER_LINEAR)[:, 0]
    g_map = cv2.remap(world.ortho.gray(), mc[ok].astype(np.float32)[:, None], mr[ok].astype(np.float32)[:, None],
                      cv2.INTER_LINEAR)[:, 0]
    return {"points": int(ok.sum()), "hidden": int((~ok).sum()), "valid_fraction": float(r.valid.mean()),
            "error_px_median": float(np.median(err_px)) if ok.any() else None,
            "error_px_p95": float(np.percentile(err_px, 95)) if ok.any() else None,
            "ncc": ncc(g_frame, g_map) if ok.sum() > 2 else None}
