"""The terrain as a camera sees it: Open3D ray casting of the textured DEM mesh.

One ``TerrainRenderer`` is built per world (the BVH of the mesh is the costly
part) and serves every frame: the simulator's camera and the rendering front
end of the registration both call ``render``.

Pinhole model, OpenCV camera frame (x right, y down, z forward)::

    [u, v, 1]^T ~ K p_cam,      p_cam = R_enu_cam^T (p_enu - p_enu_cam)

The ray of pixel centre ``(u, v)`` (integer coordinates, as OpenCV) is
``d_cam = K^-1 [u, v, 1]^T``, scaled so that ``d_cam.z = 1``: the ray
parameter at the hit is then the *depth* (z in the camera frame), which is what
the returned depth map holds (NaN where no terrain is hit). The bundle
``K^-1 [u, v, 1]`` is cached per (K, size) and only rotated per frame.

Texture: a function of the mesh gives the map position (col, row) of each hit
from its triangle id and barycentric coordinates (for a DEM grid mesh,
``Dem.mesh_hit_colrow`` followed by the affine map between the two geographic
grids); the map is then read with bilinear interpolation.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from navfuse.extras import require
from navfuse.terrain.ortho import Orthophoto


def intrinsics_from_fov(width: int, height: int, hfov_deg: float) -> np.ndarray:
    """``K`` of a distortion-free camera with square pixels and the principal point at the centre."""
    f = 0.5 * width / np.tan(np.radians(hfov_deg) / 2.0)
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def project(K: np.ndarray, R_enu_cam: np.ndarray, p_enu_cam: np.ndarray, p_enu: np.ndarray):
    """Pixels ``(N, 2)`` and depths ``(N,)`` of ENU points; depth <= 0 means behind the camera."""
    p_cam = (np.asarray(p_enu, float) - p_enu_cam) @ R_enu_cam
    z = p_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (p_cam[:, :2] / z[:, None]) * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    return uv, z


@dataclass
class Rendering:
    rgb: np.ndarray  # (H, W, 3) uint8, zero where invalid
    depth_m: np.ndarray  # (H, W) float32, NaN where no terrain
    valid: np.ndarray  # (H, W) bool: measured terrain hit (not a DEM void) and inside the map
    rays_enu: np.ndarray  # (H*W, 3) float32, z_cam = 1 scaling
    p_enu_cam: np.ndarray
    map_colrow: np.ndarray  # (H, W, 2) float32: where in the map each pixel was read (-1 where no terrain)

    def points_enu(self) -> np.ndarray:
        """(H, W, 3) ENU point of every pixel (NaN where no terrain)."""
        h, w = self.depth_m.shape
        return (self.p_enu_cam + self.rays_enu * self.depth_m.reshape(-1, 1)).reshape(h, w, 3)


class TerrainRenderer:
    """A ray-casting scene of one textured terrain mesh."""

    def __init__(self, vertices_enu: np.ndarray, triangles: np.ndarray,
                 hit_texcoord: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]],
                 ortho: Optional[Orthophoto], triangle_valid: Optional[np.ndarray] = None):
        """``triangle_valid`` (M,) marks triangles of measured terrain; a hit elsewhere (a DEM void) is not valid.
        ExtraMissing without Open3D."""
        o3d = require("open3d", "ray casting on the terrain (rendering, occlusion)")
        self._o3d = o3d
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(vertices_enu, np.float32)),
                                 o3d.core.Tensor(np.ascontiguousarray(triangles, np.uint32)))
        self.n_triangles = len(triangles)
        self.hit_texcoord = hit_texcoord
        self.ortho = ortho
        self._ortho_valid = None if ortho is None else ortho.valid.astype(np.uint8)
        self.triangle_valid = None if triangle_valid is None else np.asarray(triangle_valid, bool)
        self._bundles: dict = {}

    def _bundle(self, K: np.ndarray, width: int, height: int) -> np.ndarray:
        key = (width, height, tuple(np.round(K.ravel(), 9)))
        if key not in self._bundles:
            u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
            d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
            # One camera at a time (memory stays flat): the bundle and a ray buffer for it.
            self._bundles = {key: (d.reshape(-1, 3).astype(np.float32), np.empty((width * height, 6), np.float32))}
        return self._bundles[key]

    def cast(self, R_enu_cam: np.ndarray, p_enu_cam: np.ndarray, K: np.ndarray, width: int, height: int):
        """Raw hits: ``(depth (H*W,), triangle ids (H*W,), barycentric (H*W, 2), rays_enu)``."""
        bundle, rays = self._bundle(K, width, height)
        d_enu = bundle @ np.asarray(R_enu_cam, np.float32).T
        rays[:, :3] = np.asarray(p_enu_cam, np.float32)
        rays[:, 3:] = d_enu
        hit = self.scene.cast_rays(self._o3d.core.Tensor.from_numpy(rays))
        return hit["t_hit"].numpy(), hit["primitive_ids"].numpy(), hit["primitive_uvs"].numpy(), d_enu

    def render(self, R_enu_cam: np.ndarray, p_enu_cam: np.ndarray, K: np.ndarray, width: int,
               height: int) -> Rendering:
        """The textured image and depth seen by a camera at ``(R_enu_cam, p_enu_cam)``."""
        import cv2

        t, ids, uvs, d_enu = self.cast(R_enu_cam, p_enu_cam, K, width, height)
        hit = np.isfinite(t)
        all_hit = bool(hit.all())
        depth = (t if all_hit else np.where(hit, t, np.float32(np.nan))).reshape(height, width)
        map_xy = np.full((t.shape[0], 2), -1.0, np.float32)
        if all_hit:
            map_xy[:, 0], map_xy[:, 1] = self.hit_texcoord(ids, uvs)
        elif hit.any():
            col, row = self.hit_texcoord(ids[hit], uvs[hit])
            map_xy[hit, 0], map_xy[hit, 1] = col, row
        map_xy = map_xy.reshape(height, width, 2)
        valid = hit.reshape(height, width)
        if self.triangle_valid is not None and hit.any():
            measured = np.zeros(t.shape[0], bool)
            measured[hit] = self.triangle_valid[ids[hit]]
            valid &= measured.reshape(height, width)
        if self.ortho is None:
            rgb = np.zeros((height, width, 3), np.uint8)
        else:
            rgb = cv2.remap(self.ortho.rgb, map_xy, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
            inside = cv2.remap(self._ortho_valid, map_xy, None, cv2.INTER_NEAREST,
                               borderMode=cv2.BORDER_CONSTANT) > 0
            valid &= inside
            if not valid.all():
                rgb[~valid] = 0
        return Rendering(rgb, depth, valid, d_enu, np.asarray(p_enu_cam, float), map_xy)
