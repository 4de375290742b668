"""Sample frames of each world for docs/: what the simulated camera sees (after the sensor look).

    python tools/sample_frames.py [--turku ../shared/data/world/turku] --out docs

Swellendam (bundled): a nadir frame over farmland and an oblique view of the
mountain front (relief and real shadows); Turku (if given): a nadir frame at
120 m over the 0.14 m/px satellite tiles.
"""
import argparse
import math
from pathlib import Path

import cv2
import numpy as np

from navfuse.geo import R_enu_cam_of_gimbal, euler_zyx_to_R
from navfuse.sim.camera import CameraModel, SensorLook, SensorLookState
from navfuse.terrain.world import load_world, world_from_manifest


def shoot(world, e, n, agl, pitch_deg, yaw_deg, path, seed=1):
    cam = CameraModel()
    R = R_enu_cam_of_gimbal(euler_zyx_to_R(0.0, math.radians(pitch_deg), math.radians(yaw_deg)))
    p = np.array([e, n, float(world.height_truth(e, n)) + agl])
    r = world.renderer.render(R, p, cam.K, cam.width, cam.height)
    img = SensorLookState(SensorLook(), seed).apply(r, 30.0)
    cv2.imwrite(str(path), img[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 88])
    print(path, f"valid {r.valid.mean():.3f}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--turku")
    ap.add_argument("--out", default="docs")
    a = ap.parse_args()
    out = Path(a.out)
    w = load_world()
    shoot(w, -300.0, -2600.0, 350.0, -90.0, 0.0, out / "sample_frame_swellendam_nadir.jpg")
    shoot(w, 300.0, 1200.0, 350.0, -22.0, 10.0, out / "sample_frame_swellendam_oblique.jpg")
    if a.turku:
        t = world_from_manifest({"name": "turku", "orthophotos": [{"tiles": "map.csv"}], "flat_height_m": 20.0,
                                 "truth_terrain": {"step_m": 2.0, "detail_rms_m": 0.3}}, a.turku)
        shoot(t, 0.0, 0.0, 120.0, -90.0, 0.0, out / "sample_frame_turku_nadir.jpg")


if __name__ == "__main__":
    main()
