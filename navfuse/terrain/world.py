"""A World: terrain and imagery of one real place, in one local ENU frame.

Described by a small ``world.json`` manifest beside its files::

    {
      "name": "swellendam",
      "origin": {"lat": -34.02, "lon": 20.51, "alt": 0.0},      # optional: the map's centre, 0 m
      "dem": "srtm90.tif",                                       # GeoTIFF/DTED; or null with "flat_height_m"
      "orthophotos": ["ortho_north.tif", "ortho_south.tif"],     # GeoTIFFs, or {"tiles": "map.csv"}
      "truth_terrain": {"step_m": 5.0, "detail_rms_m": 1.5, "detail_longest_m": 150.0, "seed": 7},
      "route": "route.plan",                                     # optional defaults for `simulate`
      "targets": "targets.geojson"
    }

Two terrains (the seed thesis's "terrain model outdated or low-resolution"):

- the **reference** DEM, handed to the navigator: the DEM file as it is
  (90 m SRTM for the bundled world), cropped to the map;
- the **truth** terrain, used to render frames: the reference interpolated
  bilinearly on a ``step_m`` grid plus seeded fractal relief of
  ``detail_rms_m`` (``detail_rms_m: 0`` makes the two agree).

Paths are relative to the manifest. Errors name the manifest and the key.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, Optional

import numpy as np

from navfuse.geo import LocalFrame
from navfuse.terrain.dem import Dem, GeoGrid, TerrainError, fractal_detail, read_dem
from navfuse.terrain.ortho import Orthophoto, mosaic, read_geotiff_rgb, read_tiles_csv

DEFAULT_WORLD_DIR = Path(__file__).resolve().parents[2] / "logs" / "world_swellendam"
REFERENCE_MESH_STEP_M = 15.0
MAX_MESH_NODES = 4_000_000
DEFAULT_TRUTH_TERRAIN = {"step_m": 5.0, "detail_rms_m": 1.5, "detail_longest_m": 150.0, "seed": 7}


class WorldError(TerrainError):
    pass


@dataclass
class World:
    name: str
    frame: LocalFrame
    ortho: Orthophoto
    dem_reference: Dem
    truth_terrain: dict = field(default_factory=lambda: dict(DEFAULT_TRUTH_TERRAIN))
    manifest_path: Optional[Path] = None
    route_path: Optional[Path] = None
    targets_path: Optional[Path] = None
    manifest_resolved: dict = field(default_factory=dict)  # the manifest with absolute paths
    warnings: list = field(default_factory=list)  # what was skipped while loading (absent tiles)

    @cached_property
    def dem_truth(self) -> Dem:
        """The rendering terrain: the reference on a fine grid plus seeded fractal detail."""
        tt = self.truth_terrain
        step = float(tt["step_m"])
        fine = self._fine(self.dem_reference, step)
        rms = float(tt.get("detail_rms_m", 0.0))
        if rms > 0:
            fine.h_m = fine.h_m + fractal_detail(fine.h_m.shape, step, rms, int(tt.get("seed", 0)),
                                                 longest_m=float(tt.get("detail_longest_m", 150.0)))
        fine.source = f"{self.dem_reference.source} + {rms} m fractal detail at {step} m"
        return fine

    @cached_property
    def renderer(self):
        """The ray-casting scene of the truth terrain, textured by the map (built once)."""
        return textured_renderer(self.dem_truth, self.frame, self.ortho)

    @cached_property
    def reference_renderer(self):
        """The navigator's view of the world: the reference DEM textured by the map (built once).

        The mesh samples the DEM's bilinear surface every ``REFERENCE_MESH_STEP_M``
        (the surface ``Dem.height`` and the line-of-sight code use): two flat
        triangles per 90 m cell would differ from it by up to a quarter of the
        cell's twist, tens of metres in mountains.
        """
        return textured_renderer(self._fine(self.dem_reference, REFERENCE_MESH_STEP_M), self.frame, self.ortho)

    def _fine(self, dem: Dem, step_m: float) -> Dem:
        """``dem`` resampled bilinearly to about ``step_m`` (itself if it is already that fine)."""
        m_per_deg = math.pi / 180.0 * 6378137.0
        dlon = step_m / (m_per_deg * math.cos(math.radians(self.frame.lat0_deg)))
        dlat = step_m / m_per_deg
        # A large DEM stays a mesh Open3D builds in seconds: at most MAX_MESH_NODES nodes.
        grow = math.sqrt(dem.grid.width * dem.grid.height * (dem.grid.dlat_deg / dlat) * (dem.grid.dlon_deg / dlon)
                         / MAX_MESH_NODES)
        if grow > 1.0:
            dlon, dlat = dlon * grow, dlat * grow
        return dem if dlat >= dem.grid.dlat_deg else dem.resampled(dlon, dlat)

    def height_truth(self, e_m, n_m) -> np.ndarray:
        return self.dem_truth.height_enu(self.frame, e_m, n_m)

    def height_reference(self, e_m, n_m) -> np.ndarray:
        return self.dem_reference.height_enu(self.frame, e_m, n_m)

    def map_bounds_enu(self) -> tuple[float, float, float, float]:
        """(e_min, n_min, e_max, n_max) of the map's valid area, metres."""
        w, s, e, n = self.ortho.grid.bounds
        corners = self.frame.lla_to_enu(np.array([s, s, n, n]), np.array([w, e, w, e]), np.zeros(4))
        return (corners[:, 0].min(), corners[:, 1].min(), corners[:, 0].max(), corners[:, 1].max())

    def describe(self) -> dict:
        """What a run directory records about the world (the navigator's reference, the truth's recipe)."""
        return {"name": self.name, "manifest": str(self.manifest_path.resolve()) if self.manifest_path else None,
                "origin": {"lat": self.frame.lat0_deg, "lon": self.frame.lon0_deg, "alt": self.frame.alt0_m},
                "reference_dem": self.dem_reference.source, "orthophotos": list(self.ortho.sources),
                "truth_terrain": dict(self.truth_terrain)}


def textured_renderer(dem: Dem, frame: LocalFrame, ortho: Optional[Orthophoto]):
    """A ``TerrainRenderer`` of a DEM's mesh, texture read from ``ortho``, void cells never hit as terrain."""
    # Optional heavy dependency: terrain.render loads Open3D, which a replay or a report without camera
    # frames never needs (only the renderers and the occlusion rays do).
    from navfuse.terrain.render import TerrainRenderer

    vertices, triangles, _ = dem.mesh(frame)
    grid = ortho.grid if ortho is not None else dem.grid
    sx, tx, sy, ty = dem.grid.affine_to(grid)

    def hit_texcoord(ids, uvs):
        col, row = dem.mesh_hit_colrow(ids, uvs)
        return col * np.float32(sx) + np.float32(tx), row * np.float32(sy) + np.float32(ty)

    node_valid = dem.valid.ravel()
    triangle_valid = None if node_valid.all() else node_valid[triangles].all(axis=1)
    return TerrainRenderer(vertices, triangles, hit_texcoord, ortho, triangle_valid)


def _flat_dem(grid: GeoGrid, height_m: float) -> Dem:
    shape = (max(grid.height // 20, 2), max(grid.width // 20, 2))
    g = GeoGrid(grid.lon0_deg, grid.lat0_deg, grid.dlon_deg * grid.width / shape[1],
                grid.dlat_deg * grid.height / shape[0], shape[1], shape[0])
    return Dem(g, np.full(shape, float(height_m)), np.ones(shape, bool), f"flat {height_m} m")


def _read_orthos(manifest: Path, base: Path, spec: Any, warnings: list) -> Orthophoto:
    if not isinstance(spec, list) or not spec:
        raise WorldError(f"{manifest}: 'orthophotos' must be a non-empty list")
    parts: list[Orthophoto] = []
    for i, item in enumerate(spec):
        if isinstance(item, str):
            parts.append(read_geotiff_rgb(base / item))
        elif isinstance(item, dict) and "tiles" in item:
            parts.extend(read_tiles_csv(base / item["tiles"], warnings))
        else:
            raise WorldError(f"{manifest}: orthophotos[{i}] must be a file name or {{\"tiles\": CSV}}")
    return mosaic(parts)


def world_from_manifest(manifest: dict, base_dir, manifest_path: Optional[Path] = None) -> World:
    """A World from a manifest dictionary whose paths are relative to ``base_dir``."""
    base = Path(base_dir)
    where = manifest_path or base / "world.json"
    if "orthophotos" not in manifest:
        raise WorldError(f"{where}: missing 'orthophotos'")
    warnings: list = []
    ortho = _read_orthos(where, base, manifest["orthophotos"], warnings)
    w, s, e, n = ortho.grid.bounds
    if manifest.get("dem"):
        margin = 0.01  # degrees: a kilometre of terrain around the map for oblique views
        dem = read_dem(base / manifest["dem"], (w - margin, s - margin, e + margin, n + margin))
    elif "flat_height_m" in manifest:
        dem = _flat_dem(ortho.grid, float(manifest["flat_height_m"]))
    else:
        raise WorldError(f"{where}: give 'dem' (a file) or 'flat_height_m'")
    o = manifest.get("origin") or {}
    try:
        frame = LocalFrame(float(o.get("lat", 0.5 * (s + n))), float(o.get("lon", 0.5 * (w + e))),
                           float(o.get("alt", 0.0)))
    except (TypeError, ValueError):
        raise WorldError(f"{where}: 'origin' must hold numbers lat, lon, alt") from None
    truth = dict(DEFAULT_TRUTH_TERRAIN, **(manifest.get("truth_terrain") or {}))
    if float(truth["step_m"]) <= 0:
        raise WorldError(f"{where}: truth_terrain.step_m must be positive")

    def opt(key):
        return base / manifest[key] if manifest.get(key) else None

    resolved = _resolve_paths(manifest, base)
    resolved["truth_terrain"] = truth
    return World(str(manifest.get("name", base.name)), frame, ortho, dem, truth, manifest_path,
                 opt("route"), opt("targets"), resolved, warnings)


def _resolve_paths(manifest: dict, base: Path) -> dict:
    out = dict(manifest)
    for key in ("dem", "route", "targets"):
        if out.get(key):
            out[key] = str((base / out[key]).resolve())
    out["orthophotos"] = [str((base / o).resolve()) if isinstance(o, str)
                          else {"tiles": str((base / o["tiles"]).resolve())} for o in manifest["orthophotos"]]
    return out


def world_from_geotiff(path, ground_alt_m: float) -> World:
    """A World of one orthophoto GeoTIFF over flat ground at ``ground_alt_m`` (no terrain model)."""
    p = Path(path)
    return world_from_manifest({"name": p.stem, "orthophotos": [p.name], "flat_height_m": float(ground_alt_m)},
                               p.parent, p)


def load_world(path=None) -> World:
    """A World from a directory holding ``world.json`` (or the manifest itself); default: the bundled one."""
    p = Path(path) if path is not None else DEFAULT_WORLD_DIR
    manifest_path = p / "world.json" if p.is_dir() else p
    if not manifest_path.is_file():
        raise WorldError(f"{manifest_path}: no world manifest (world.json) here")
    try:
        manifest = json.loads(manifest_path.read_text())
    except json.JSONDecodeError as exc:
        raise WorldError(f"{manifest_path}:{exc.lineno}:{exc.colno}: not valid JSON ({exc.msg})") from None
    if not isinstance(manifest, dict):
        raise WorldError(f"{manifest_path}: the manifest must be a JSON object")
    return world_from_manifest(manifest, manifest_path.parent, manifest_path)
