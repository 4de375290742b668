"""The set-up installed working native parts: Open3D ray casting and GDAL through rasterio."""
import numpy as np
import pytest


def test_open3d_ray_cast_hits_a_plane_at_the_known_distance():
    o3d = pytest.importorskip("open3d", reason="open3d not importable: run `make setup` (system libraries)")
    # Two triangles spanning z = 0 over [-10, 10]^2; a ray from (1, 2, 50) straight down.
    verts = np.array([[-10, -10, 0], [10, -10, 0], [10, 10, 0], [-10, 10, 0]], dtype=np.float32)
    tris = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(verts), o3d.core.Tensor(tris))
    rays = o3d.core.Tensor(np.array([[1, 2, 50, 0, 0, -1], [1, 2, 50, 0, 0, 1]], dtype=np.float32))
    hit = scene.cast_rays(rays)["t_hit"].numpy()
    assert hit[0] == pytest.approx(50.0) and np.isinf(hit[1])


def test_rasterio_reads_a_geotiff_it_wrote(tmp_path):
    rasterio = pytest.importorskip("rasterio")
    from rasterio.transform import from_origin

    z = np.arange(12, dtype=np.float32).reshape(3, 4)
    path = tmp_path / "dem.tif"
    with rasterio.open(path, "w", driver="GTiff", height=3, width=4, count=1, dtype="float32",
                       crs="EPSG:4326", transform=from_origin(20.0, -34.0, 0.01, 0.01)) as ds:
        ds.write(z, 1)
    with rasterio.open(path) as ds:
        np.testing.assert_array_equal(ds.read(1), z)
        assert ds.xy(0, 0) == pytest.approx((20.005, -34.005))
