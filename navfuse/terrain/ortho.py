"""Orthophotos: georeferenced RGB maps, read from GeoTIFF or PNG tiles, mosaicked on one grid.

The map is a north-up geographic raster (dem.GeoGrid) of RGB ``uint8`` with a
``valid`` mask (outside every source, or an alpha of zero). Sources:

- a GeoTIFF in any CRS (read through rasterio, warped to EPSG:4326 if projected);
- PNG/JPEG tiles listed in a CSV of corner coordinates, one row per tile:
  ``file, top_left_lat, top_left_lon, bottom_right_lat, bottom_right_lon``
  (the form of turku/map.csv), the corners being the outer edges of the tile.

A mosaic is built on the finest source resolution over the union of the
sources; where sources overlap, the first one listed wins. Resampling is an
affine warp (both grids are affine in longitude and latitude) with bilinear
interpolation.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from navfuse.terrain.dem import GeoGrid, TerrainError, open_geographic


@dataclass
class Orthophoto:
    grid: GeoGrid
    rgb: np.ndarray  # (H, W, 3) uint8
    valid: np.ndarray  # (H, W) bool
    sources: tuple[str, ...] = ()

    def gray(self) -> np.ndarray:
        """Luma (BT.601) as float32 in [0, 1]."""
        return (self.rgb @ np.array([0.299, 0.587, 0.114], dtype=np.float32)) / 255.0

    def crop(self, west: float, south: float, east: float, north: float) -> "Orthophoto":
        r0, r1, c0, c1 = self.grid.window(west, south, east, north, pad=0)
        return Orthophoto(self.grid.crop(r0, r1, c0, c1), self.rgb[r0:r1, c0:c1].copy(),
                          self.valid[r0:r1, c0:c1].copy(), self.sources)


def _palette(path) -> Optional[np.ndarray]:
    """The (256, 4) RGBA colour table of a one-band palette raster, or None."""
    import rasterio
    from rasterio.enums import ColorInterp

    with rasterio.open(path) as src:
        if src.count != 1 or src.colorinterp[0] != ColorInterp.palette:
            return None
        table = src.colormap(1)
    lut = np.zeros((256, 4), np.uint8)
    for i, rgba in table.items():
        if 0 <= i < 256:
            lut[i] = rgba
    return lut


def read_geotiff_rgb(path) -> Orthophoto:
    """An orthophoto from a GeoTIFF of 3 or 4 bands (RGB[A]), or of one palette band (its colour table)."""
    lut = _palette(path) if Path(path).is_file() else None
    ds, grid = open_geographic(path)
    with ds:
        if ds.count < 3 and lut is None:
            raise TerrainError(f"{path}: an orthophoto needs 3 or 4 bands (RGB[A]) or a palette band; it has "
                               f"{ds.count}")
        bands = ds.read()
        valid = ds.read_masks(1) > 0
    if lut is not None and bands.dtype == np.uint8:
        bands = np.transpose(lut[bands[0]], (2, 0, 1))
    if bands.dtype != np.uint8:
        raise TerrainError(f"{path}: 8-bit bands expected, found {bands.dtype}")
    rgb = np.ascontiguousarray(np.transpose(bands[:3], (1, 2, 0)))
    if bands.shape[0] >= 4:
        valid &= bands[3] > 0
    return Orthophoto(grid, rgb, valid, (str(path),))


def read_tiles_csv(csv_path, warnings: Optional[list] = None) -> list[Orthophoto]:
    """Image tiles with corner coordinates (see the module docstring), one Orthophoto each.

    A listed tile whose image file is absent is skipped with a line appended to
    ``warnings`` (tile sets are often shipped in part); a file that exists but
    cannot be decoded is an error.
    """
    import cv2

    csv_path = Path(csv_path)
    if not csv_path.is_file():
        raise TerrainError(f"{csv_path}: no such file")
    tiles = []
    with open(csv_path, newline="") as f:
        rows = list(csv.reader(f, skipinitialspace=True))
    for line, row in enumerate(rows[1:], start=2):
        if not row or not "".join(row).strip():
            continue
        if len(row) < 5:
            raise TerrainError(f"{csv_path}:{line}: expected file,top_left_lat,top_left_lon,"
                               f"bottom_right_lat,bottom_right_lon; got {len(row)} fields")
        try:
            lat_tl, lon_tl, lat_br, lon_br = (float(x) for x in row[1:5])
        except ValueError:
            raise TerrainError(f"{csv_path}:{line}: corner coordinates must be numbers, got {row[1:5]}") from None
        if not (lat_br < lat_tl and lon_br > lon_tl):
            raise TerrainError(f"{csv_path}:{line}: the bottom-right corner must be south-east of the top-left")
        image_path = csv_path.parent / row[0].strip().strip('"')
        if not image_path.is_file():
            if warnings is not None:
                warnings.append(f"{csv_path}:{line}: tile {image_path.name} is listed but absent; skipped")
            continue
        bgr = cv2.imread(str(image_path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise TerrainError(f"{csv_path}:{line}: cannot read the image {image_path}")
        h, w = bgr.shape[:2]
        grid = GeoGrid(lon_tl, lat_tl, (lon_br - lon_tl) / w, (lat_tl - lat_br) / h, w, h)
        tiles.append(Orthophoto(grid, np.ascontiguousarray(bgr[:, :, ::-1]), np.ones((h, w), bool),
                                (str(image_path),)))
    if not tiles:
        raise TerrainError(f"{csv_path}: no readable tile listed")
    return tiles


def mosaic(parts: list[Orthophoto], max_pixels: int = 60_000_000) -> Orthophoto:
    """All parts on one grid at the finest resolution; the first part wins where they overlap."""
    import cv2

    if len(parts) == 1:
        return parts[0]
    dlon = min(p.grid.dlon_deg for p in parts)
    dlat = min(p.grid.dlat_deg for p in parts)
    w = min(p.grid.bounds[0] for p in parts)
    s = min(p.grid.bounds[1] for p in parts)
    e = max(p.grid.bounds[2] for p in parts)
    n = max(p.grid.bounds[3] for p in parts)
    width, height = int(math.ceil((e - w) / dlon)), int(math.ceil((n - s) / dlat))
    if width * height > max_pixels:
        raise TerrainError(f"mosaic of {len(parts)} images would be {width}x{height} pixels; too large")
    grid = GeoGrid(w, n, dlon, dlat, width, height)
    rgb = np.zeros((height, width, 3), np.uint8)
    valid = np.zeros((height, width), bool)
    for p in parts:
        # Destination pixel (c, r) -> source pixel: affine through longitude/latitude.
        sx, sy = grid.dlon_deg / p.grid.dlon_deg, grid.dlat_deg / p.grid.dlat_deg
        tx = (grid.lon0_deg - p.grid.lon0_deg) / p.grid.dlon_deg + 0.5 * sx - 0.5
        ty = (p.grid.lat0_deg - grid.lat0_deg) / p.grid.dlat_deg + 0.5 * sy - 0.5
        M = np.array([[sx, 0.0, tx], [0.0, sy, ty]])
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        warped = cv2.warpAffine(p.rgb, M, (width, height), flags=flags, borderMode=cv2.BORDER_CONSTANT)
        # A pixel is valid only if every source pixel it blends from is valid.
        ok = cv2.warpAffine((p.valid * 255).astype(np.uint8), M, (width, height), flags=flags,
                            borderMode=cv2.BORDER_CONSTANT) == 255
        take = ok & ~valid
        rgb[take] = warped[take]
        valid |= take
    return Orthophoto(grid, rgb, valid, tuple(s for p in parts for s in p.sources))


@dataclass
class ProjectedMap:
    """A map kept in its own projected CRS (square metres): gray in [0, 1], the valid mask, and the affine
    ``(x, y) = A (col + 0.5, row + 0.5)`` of pixel centres (rasterio's transform, as a 2x3 matrix)."""

    gray: np.ndarray
    valid: np.ndarray
    px_to_xy: np.ndarray
    crs: str
    source: str

    @property
    def gsd_m(self) -> float:
        return float(math.sqrt(abs(np.linalg.det(self.px_to_xy[:, :2]))))

    def xy(self, col, row) -> np.ndarray:
        """Map coordinates (m) of fractional pixel centres ``(col, row)``."""
        return (self.px_to_xy @ np.stack([np.asarray(col, float) + 0.5, np.asarray(row, float) + 0.5,
                                          np.ones(np.shape(col))]))


def _corner_fill(rgb: np.ndarray) -> np.ndarray:
    """Where a raster with no mask of its own holds its fill: the colour of all four corners when they agree
    and it is pure black or pure white (orthomosaics written without nodata or alpha); else nothing."""
    corners = rgb[[0, 0, -1, -1], [0, -1, 0, -1]]
    c = corners[0]
    if not (corners == c).all() or not (c.max() == 0 or c.min() == 255):
        return np.zeros(rgb.shape[:2], bool)
    return (rgb == c).all(axis=2)


def read_projected_map(path) -> ProjectedMap:
    """A GeoTIFF in a projected CRS (RGB[A] or a palette band) as a :class:`ProjectedMap`; TerrainError naming
    the file when it is geographic, rotated or unreadable."""
    import rasterio

    p = Path(path)
    if not p.is_file():
        raise TerrainError(f"{p}: no such file")
    lut = _palette(p)
    try:
        with rasterio.open(p) as ds:
            if ds.crs is None or ds.crs.is_geographic:
                raise TerrainError(f"{p}: a projected CRS (metres) is needed here; it has {ds.crs}")
            t = ds.transform
            if abs(t.b) > 1e-12 or abs(t.d) > 1e-12 or abs(abs(t.a) - abs(t.e)) > 1e-6 * abs(t.a):
                raise TerrainError(f"{p}: a north-up raster with square pixels is needed (transform {tuple(t)[:6]})")
            bands = ds.read()
            valid = ds.read_masks(1) > 0
            crs = str(ds.crs)
    except rasterio.errors.RasterioIOError as exc:
        raise TerrainError(f"{p}: not a raster GDAL can read ({exc})") from None
    if lut is not None:
        rgba = lut[bands[0]]
        rgb, valid = rgba[..., :3], valid & (rgba[..., 3] > 0)
    elif bands.shape[0] >= 3:
        rgb = np.transpose(bands[:3], (1, 2, 0))
        if bands.shape[0] >= 4:
            valid &= bands[3] > 0
    else:
        raise TerrainError(f"{p}: 3 or 4 bands (RGB[A]) or a palette band expected; it has {bands.shape[0]}")
    if valid.all():
        valid &= ~_corner_fill(rgb)
    gray = (rgb.astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)) / 255.0
    A = np.array([[t.a, t.b, t.c], [t.d, t.e, t.f]], float)
    return ProjectedMap(gray, valid, A, crs, str(p))
