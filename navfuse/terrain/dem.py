"""Digital elevation models and geographic rasters: reading, voids, heights, meshes.

A raster here is a regular grid in *geographic* coordinates (EPSG:4326, the
CRS of SRTM, DTED and the bundled orthophotos), north up:

    lon = lon0_deg + (col + 0.5) * dlon_deg,   lat = lat0_deg - (row + 0.5) * dlat_deg

with ``(lon0_deg, lat0_deg)`` the outer corner of pixel (0, 0) (its north-west
corner) and pixel centres half a step inside, as GDAL's affine transform says.
Rasters in a projected CRS are warped to this form on reading (rasterio).

Heights are metres above mean sea level, as the DEM gives them; navfuse uses
them as ellipsoidal heights inside one run (geo.py's convention: a constant
geoid offset cancels in the local frame).

Meshes are built with *exact* geodetic -> ENU conversion of every node
``(lat, lon, h)``, so the curvature of the Earth (2 m at 5 km from the origin)
is in the vertices and not approximated. Each vertex carries its geodetic
coordinates, so a texture in any other geographic raster is looked up by
barycentric interpolation of the hit triangle (render.py), without converting
hit points back to geodetic coordinates.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from navfuse.geo import LocalFrame


class TerrainError(ValueError):
    """A terrain or image file that cannot be used, with the file and the reason."""


@dataclass(frozen=True)
class GeoGrid:
    """A north-up geographic pixel grid (see the module docstring for the affine map)."""

    lon0_deg: float
    lat0_deg: float
    dlon_deg: float
    dlat_deg: float
    width: int
    height: int

    def colrow(self, lat_deg, lon_deg) -> tuple[np.ndarray, np.ndarray]:
        """Fractional (col, row) of geographic points; pixel centres are integers."""
        col = (np.asarray(lon_deg) - self.lon0_deg) / self.dlon_deg - 0.5
        row = (self.lat0_deg - np.asarray(lat_deg)) / self.dlat_deg - 0.5
        return col, row

    def latlon(self, col, row) -> tuple[np.ndarray, np.ndarray]:
        lon = self.lon0_deg + (np.asarray(col) + 0.5) * self.dlon_deg
        lat = self.lat0_deg - (np.asarray(row) + 0.5) * self.dlat_deg
        return lat, lon

    def affine_to(self, other: "GeoGrid") -> tuple[float, float, float, float]:
        """``(sx, tx, sy, ty)``: ``col' = sx col + tx``, ``row' = sy row + ty`` in ``other``'s pixels.

        Two north-up geographic grids are related by a scale and a shift per axis.
        """
        sx, sy = self.dlon_deg / other.dlon_deg, self.dlat_deg / other.dlat_deg
        tx = (self.lon0_deg + 0.5 * self.dlon_deg - other.lon0_deg) / other.dlon_deg - 0.5
        ty = (other.lat0_deg - self.lat0_deg + 0.5 * self.dlat_deg) / other.dlat_deg - 0.5
        return sx, tx, sy, ty

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(west, south, east, north) in degrees, outer edges."""
        return (self.lon0_deg, self.lat0_deg - self.height * self.dlat_deg,
                self.lon0_deg + self.width * self.dlon_deg, self.lat0_deg)

    def crop(self, r0: int, r1: int, c0: int, c1: int) -> "GeoGrid":
        return GeoGrid(self.lon0_deg + c0 * self.dlon_deg, self.lat0_deg - r0 * self.dlat_deg,
                       self.dlon_deg, self.dlat_deg, c1 - c0, r1 - r0)

    def window(self, west: float, south: float, east: float, north: float, pad: int = 1):
        """Row/column slice bounds covering a box, clipped to the grid."""
        c0, r0 = self.colrow(north, west)
        c1, r1 = self.colrow(south, east)
        c0, r0 = max(int(math.floor(c0)) - pad, 0), max(int(math.floor(r0)) - pad, 0)
        c1, r1 = min(int(math.ceil(c1)) + 1 + pad, self.width), min(int(math.ceil(r1)) + 1 + pad, self.height)
        return r0, r1, c0, c1

    def metres_per_pixel(self) -> tuple[float, float]:
        """(east, north) ground size of one pixel at the grid's centre latitude."""
        lat = math.radians(self.lat0_deg - 0.5 * self.height * self.dlat_deg)
        m_per_deg = math.pi / 180.0 * 6378137.0
        return self.dlon_deg * m_per_deg * math.cos(lat), self.dlat_deg * m_per_deg


def bilinear(grid: np.ndarray, col, row) -> np.ndarray:
    """Bilinear interpolation of a 2-D array at fractional (col, row), clamped at the edges."""
    col = np.clip(np.asarray(col, dtype=np.float64), 0.0, grid.shape[1] - 1.0)
    row = np.clip(np.asarray(row, dtype=np.float64), 0.0, grid.shape[0] - 1.0)
    c0 = np.minimum(np.floor(col).astype(np.int64), grid.shape[1] - 2)
    r0 = np.minimum(np.floor(row).astype(np.int64), grid.shape[0] - 2)
    fc, fr = col - c0, row - r0
    g = grid
    return ((g[r0, c0] * (1 - fc) + g[r0, c0 + 1] * fc) * (1 - fr)
            + (g[r0 + 1, c0] * (1 - fc) + g[r0 + 1, c0 + 1] * fc) * fr)


def fill_voids(h: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Voids take the height of the nearest valid node (sea and radar shadow in SRTM/DTED)."""
    if valid.all():
        return h
    from scipy import ndimage

    _, (ri, ci) = ndimage.distance_transform_edt(~valid, return_indices=True)
    return h[ri, ci]


@dataclass
class Dem:
    """Heights (m) on a geographic grid, with the mask of nodes that were measured."""

    grid: GeoGrid
    h_m: np.ndarray
    valid: np.ndarray
    source: str = ""

    def height(self, lat_deg, lon_deg) -> np.ndarray:
        """Bilinear height at geographic points (clamped at the DEM's border)."""
        col, row = self.grid.colrow(lat_deg, lon_deg)
        return bilinear(self.h_m, col, row)

    def height_enu(self, frame: LocalFrame, e_m, n_m) -> np.ndarray:
        """Terrain height above the ellipsoid under ENU points, as a local U coordinate.

        The geodetic point under ``(e, n, 0)`` is found, its DEM height taken and
        that surface point converted back: ``u = U(lat, lon, h_dem)``. The
        horizontal shift between the local vertical and the ENU up axis
        (``h * d / R``, under a metre at 1 km height and 6 km from the origin)
        is left out.
        """
        e, n = np.broadcast_arrays(np.asarray(e_m, float), np.asarray(n_m, float))
        lat, lon, _ = frame.enu_to_lla(np.stack([e, n, np.zeros_like(e)], axis=-1))
        h = self.height(lat, lon)
        return frame.lla_to_enu(lat, lon, h)[..., 2]

    def crop(self, west: float, south: float, east: float, north: float, pad: int = 1) -> "Dem":
        r0, r1, c0, c1 = self.grid.window(west, south, east, north, pad)
        if r1 - r0 < 2 or c1 - c0 < 2:
            raise TerrainError(f"{self.source}: the box {west},{south},{east},{north} is outside the DEM")
        return Dem(self.grid.crop(r0, r1, c0, c1), self.h_m[r0:r1, c0:c1].copy(),
                   self.valid[r0:r1, c0:c1].copy(), self.source)

    def resampled(self, dlon_deg: float, dlat_deg: float) -> "Dem":
        """The same area on a finer or coarser grid, by bilinear interpolation."""
        w, s, e, n = self.grid.bounds
        width, height = int(round((e - w) / dlon_deg)), int(round((n - s) / dlat_deg))
        g = GeoGrid(w, n, dlon_deg, dlat_deg, width, height)
        rows, cols = np.mgrid[0:height, 0:width]
        lat, lon = g.latlon(cols, rows)
        c, r = self.grid.colrow(lat, lon)
        valid = bilinear(self.valid.astype(np.float32), c, r) > 0.5
        return Dem(g, bilinear(self.h_m, c, r), valid, self.source)

    def mesh(self, frame: LocalFrame, stride: int = 1):
        """``(vertices_enu float32 (N,3), triangles int32 (M,3), latlon_deg float64 (N,2))``.

        Two triangles per grid cell over the nodes ``[::stride, ::stride]``;
        vertices are exact ENU positions of ``(lat, lon, h)``; ``latlon_deg`` is
        each vertex's geodetic position (for texture coordinates in any map).
        """
        rows = np.arange(0, self.grid.height, stride)
        cols = np.arange(0, self.grid.width, stride)
        rr, cc = np.meshgrid(rows, cols, indexing="ij")
        lat, lon = self.grid.latlon(cc, rr)
        v = frame.lla_to_enu(lat, lon, self.h_m[rr, cc]).reshape(-1, 3)
        nr, nc = len(rows), len(cols)
        idx = np.arange(nr * nc).reshape(nr, nc)
        a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
        # Counter-clockwise seen from above (rows run south): normals point up.
        tris = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([b, c, d], -1).reshape(-1, 3)])
        return v.astype(np.float32), tris.astype(np.int32), np.stack([lat.ravel(), lon.ravel()], axis=-1)

    def mesh_hit_colrow(self, triangle_ids: np.ndarray, barycentric: np.ndarray, stride: int = 1):
        """Grid (col, row) of ray hits on ``mesh(stride)``, from triangle ids and barycentrics.

        Triangle ``k < C`` (``C`` cells) is ``(a, c, b)`` of cell ``k``, so a hit
        at ``(b1, b2)`` lies at ``(row, col) = (r + b1, c + b2)``; triangle
        ``C + k`` is ``(b, c, d)``, at ``(r + b1 + b2, c + 1 - b1)``. Pure
        arithmetic: no per-vertex gathers, so it costs a few ms per frame.
        """
        nc = len(range(0, self.grid.width, stride)) - 1
        nr = len(range(0, self.grid.height, stride)) - 1
        ncell = nr * nc
        k = np.asarray(triangle_ids).astype(np.int64, copy=False)
        second = k >= ncell
        r, c = np.divmod(k - second * ncell, nc)
        b1 = barycentric[:, 0]
        b2 = barycentric[:, 1]
        s = second.astype(np.float32)
        row = r.astype(np.float32) + b1 + s * b2
        col = c.astype(np.float32) + b2 + s * (1.0 - b1 - b2)
        return col * stride, row * stride


def _grid_from_transform(path: Path, transform, width: int, height: int) -> GeoGrid:
    if abs(transform.b) > 1e-12 or abs(transform.d) > 1e-12 or transform.e >= 0:
        raise TerrainError(f"{path}: a rotated or south-up raster is not supported (transform {tuple(transform)[:6]})")
    return GeoGrid(transform.c, transform.f, transform.a, -transform.e, width, height)


def open_geographic(path):
    """Open a raster with rasterio and return ``(dataset-in-EPSG:4326, GeoGrid)``.

    A raster in a projected CRS is read through a ``WarpedVRT`` to EPSG:4326.
    Errors name the file.
    """
    import rasterio
    from rasterio.vrt import WarpedVRT

    path = Path(path)
    if not path.is_file():
        raise TerrainError(f"{path}: no such file")
    try:
        ds = rasterio.open(path)
    except rasterio.errors.RasterioIOError as exc:
        raise TerrainError(f"{path}: not a raster GDAL can read ({exc})") from None
    if ds.crs is None:
        raise TerrainError(f"{path}: the raster has no coordinate reference system")
    if not ds.crs.is_geographic:
        ds = WarpedVRT(ds, crs="EPSG:4326")
    grid = _grid_from_transform(path, ds.transform, ds.width, ds.height)
    w, s, e, n = grid.bounds
    if not (-180.0 - 1e-6 <= w < e <= 360.0 + 1e-6 and -90.0 - 1e-6 <= s < n <= 90.0 + 1e-6) or grid.dlon_deg > 1.0:
        ds.close()
        raise TerrainError(f"{path}: the raster is tagged {ds.crs} (degrees) but its transform spans "
                           f"{w:.6g}..{e:.6g} by {s:.6g}..{n:.6g} with {grid.dlon_deg:.6g} per pixel: not longitudes "
                           f"and latitudes (metres tagged as degrees?); fix its CRS")
    return ds, grid


def read_dem(path, bounds: Optional[tuple[float, float, float, float]] = None) -> Dem:
    """A DEM (GeoTIFF, DTED, anything GDAL reads), optionally cropped to (west, south, east, north).

    Voids (the nodata value, NaN, and the DTED/SRTM void -32767) are filled from
    the nearest valid node and recorded in ``valid``.
    """
    ds, grid = open_geographic(path)
    with ds:
        r0, r1, c0, c1 = (0, grid.height, 0, grid.width) if bounds is None else grid.window(*bounds)
        if r1 - r0 < 2 or c1 - c0 < 2:
            raise TerrainError(f"{path}: the box {bounds} does not overlap the DEM {grid.bounds}")
        from rasterio.windows import Window

        h = ds.read(1, window=Window(c0, r0, c1 - c0, r1 - r0)).astype(np.float64)
        nodata = ds.nodata
    valid = np.isfinite(h) & (h > -1000.0) & (h < 9000.0)
    if nodata is not None:
        valid &= h != nodata
    if not valid.any():
        raise TerrainError(f"{path}: no valid height in the area read")
    return Dem(grid.crop(r0, r1, c0, c1), fill_voids(np.where(valid, h, 0.0), valid), valid, str(path))


def fractal_detail(shape: tuple[int, int], pixel_m: float, rms_m: float, seed: int,
                   beta: float = 2.2, longest_m: float = 200.0) -> np.ndarray:
    """Seeded fractal (1/f^beta) relief of a given RMS, wavelengths from 2 pixels to ``longest_m``.

    White Gaussian noise filtered in the Fourier domain by ``|k|^(-beta/2)``
    between ``1/longest_m`` and the Nyquist frequency, then scaled to ``rms_m``.
    This is the metre-scale detail a 90 m DEM cannot hold (banks, hedges, gullies).
    """
    rng = np.random.default_rng(seed)
    noise = rng.standard_normal(shape)
    ky = np.fft.fftfreq(shape[0], d=pixel_m)[:, None]
    kx = np.fft.rfftfreq(shape[1], d=pixel_m)[None, :]
    k = np.hypot(kx, ky)
    k_min = 1.0 / longest_m
    amp = np.where(k >= k_min, np.maximum(k, k_min) ** (-beta / 2.0), 0.0)
    field = np.fft.irfft2(np.fft.rfft2(noise) * amp, s=shape)
    std = field.std()
    return field * (rms_m / std) if std > 0 else field
