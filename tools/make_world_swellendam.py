"""Build the bundled default world (logs/world_swellendam) from the QGIS training data.

    python tools/make_world_swellendam.py ../shared/data/world/swellendam logs/world_swellendam

The two orthophotos are re-encoded as RGB GeoTIFFs with JPEG compression
(quality 88, YCbCr), same pixels grid; the SRTM DEM is cropped to the maps plus
0.02 deg. The manifest, route and targets are written by hand (see logs/README.md).
"""
import sys
from pathlib import Path

import numpy as np
import rasterio
from rasterio.windows import from_bounds


def main(src: Path, dst: Path) -> None:
    dst.mkdir(parents=True, exist_ok=True)
    for name in ("ortho_north_3320D.tif", "ortho_south_3420B.tif"):
        with rasterio.open(src / name) as ds:
            rgb = ds.read([1, 2, 3])
            prof = ds.profile.copy()
        prof.update(count=3, compress="JPEG", jpeg_quality=88, photometric="YCBCR", tiled=True,
                    blockxsize=256, blockysize=256, interleave="pixel")
        prof.pop("nodata", None)
        with rasterio.open(dst / name, "w", **prof) as out:
            out.write(rgb)
    with rasterio.open(src / "srtm90_4326.tif") as ds:
        w = from_bounds(20.4789, -34.0949, 20.5463, -33.9534, ds.transform).round_offsets().round_lengths()
        h = ds.read(1, window=w).astype(np.float32)
        prof = ds.profile.copy()
        prof.update(width=w.width, height=w.height, transform=ds.window_transform(w), compress="DEFLATE",
                    predictor=3, tiled=False)
        prof.pop("blockxsize", None), prof.pop("blockysize", None)
        with rasterio.open(dst / "srtm90_crop.tif", "w", **prof) as out:
            out.write(h, 1)


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]))
