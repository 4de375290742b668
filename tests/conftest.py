"""Shared fixtures. Real-data tests skip with a reason when ../shared/data is absent."""
from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("NAVFUSE_SHARED_DATA", REPO.parent / "shared" / "data"))
BUNDLED_PX4LOG = REPO / "logs" / "px4_octo_2015-06-11.px4log"
BUNDLED_ULOG = REPO / "logs" / "px4_sitl_groundtruth.ulg"
SITL_TLOG = SHARED_DATA / "logs" / "arducopter_sitl_autotest.tlog"
QUAD_DIR = SHARED_DATA / "imu" / "quadrotor_rtk"


def free_port(kind=socket.SOCK_STREAM) -> int:
    """A loopback port free at the time of asking (TCP, or UDP with ``socket.SOCK_DGRAM``)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def need_shared(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"real data not available: {path} (../shared/data is absent on this machine)")
    return path


@pytest.fixture
def sitl_tlog() -> Path:
    return need_shared(SITL_TLOG)


@pytest.fixture
def quad_dir() -> Path:
    return need_shared(QUAD_DIR)


@pytest.fixture(scope="session")
def nadir_flight(tmp_path_factory):
    """40 s over the bundled world, nadir camera at 2 Hz (320x240), and a route drawn on the ground along its
    track (``ground_route.json``: a waypoint every 8 s, 5 m above the terrain, so a nadir view shows its legs)."""
    import csv
    import json

    from navfuse.sim.camera import CameraModel
    from navfuse.sim.simulate import SimConfig, simulate

    out = tmp_path_factory.mktemp("nadir_flight")
    cfg = SimConfig(duration_s=40.0, gimbal="nadir", seed=11, camera=CameraModel(width=320, height=240))
    simulate(cfg, out, progress=False)
    with open(out / "truth.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    wps = [{"lat": float(r["lat"]), "lon": float(r["lon"]), "alt": 5.0, "frame": "terrain"}
           for r in rows[::int(8.0 / (float(rows[1]["t"]) - float(rows[0]["t"])))]]
    (out / "ground_route.json").write_text(json.dumps(wps))
    return out
