"""Shared fixtures. Real-data tests skip with a reason when ../shared/data is absent."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("NAVFUSE_SHARED_DATA", REPO.parent / "shared" / "data"))
BUNDLED_PX4LOG = REPO / "logs" / "px4_octo_2015-06-11.px4log"
SITL_TLOG = SHARED_DATA / "logs" / "arducopter_sitl_autotest.tlog"
QUAD_DIR = SHARED_DATA / "imu" / "quadrotor_rtk"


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
