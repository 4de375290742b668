"""``navfuse bench real``'s reading of a data folder (navfuse.bench.real): either set alone, a clear error for
a malformed file, shots without a photo listed and not scored; the simulated benches' headline
(navfuse.bench.sim_guard)."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from navfuse.bench.real import PHOTOS_DIR, VIDEO_DIR, RealDataError, _rows, _truth, run_brighton, sets_present
from navfuse.bench.register import run_register_bench
from navfuse.bench.sim_guard import headline

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / PHOTOS_DIR
needs_real = pytest.mark.skipif(not REAL.is_dir(), reason="../shared/data/real/brighton_beach is not here")


def test_either_set_alone_runs_and_the_other_is_skipped_with_its_reason(tmp_path):
    with pytest.raises(RealDataError, match="neither"):
        sets_present(tmp_path)
    (tmp_path / PHOTOS_DIR).mkdir()
    assert sets_present(tmp_path) == (["photos"], {"video": f"no {tmp_path / VIDEO_DIR}"})
    (tmp_path / VIDEO_DIR).mkdir()
    assert sets_present(tmp_path) == (["photos", "video"], {})
    assert sets_present(tmp_path, video=False) == (["photos"], {"video": "left out (--no-video)"})


def test_a_malformed_shot_or_row_is_named(tmp_path):
    shots = tmp_path / "shots.geojson"
    shots.write_text(json.dumps({"features": [{"geometry": {"coordinates": [1, 2, 3]},
                                               "properties": {"filename": "a.jpg", "rotation": [0, 0, 0]}},
                                              {"geometry": {"coordinates": [1, 2]}, "properties": {}}]}))
    with pytest.raises(RealDataError, match="feature 1: expected geometry.coordinates"):
        _truth(shots)
    shots.write_text("[1, 2]")
    with pytest.raises(RealDataError, match="expected GeoJSON"):
        _truth(shots)
    rows = tmp_path / "photos.csv"
    rows.write_text("name,lat,lon,abs_alt,rel_alt,gimbal_yaw\na.jpg,46.7,-92.1,230,40,10\nb.jpg,46.7,-92.1,high,40,10\n")
    with pytest.raises(RealDataError, match="line 3: expected numbers"):
        _rows(rows)


@needs_real
def test_a_set_with_one_photo_scores_it_and_lists_the_shots_without_one(tmp_path):
    """The Brighton set with one photo left (DJI_0026, wholly on the map): the other shots are listed with the
    reason, and the photo, 5 m from a prior, is fixed within 2 m of its structure-from-motion position and
    inside its own 3 sigma."""
    d = tmp_path / PHOTOS_DIR
    (d / "images").mkdir(parents=True)
    for f in ("photos.csv", "shots.geojson", "orthophoto_0p5m.tif"):
        shutil.copy(REAL / f, d / f)
    shutil.copy(REAL / "images" / "DJI_0026.JPG", d / "images")
    out = run_brighton(tmp_path, seeds=1, offsets=(5.0,))
    skipped = [p for p in out["photos"] if "skipped" in p]
    assert len(skipped) == len(out["photos"]) - 1 and all("no such file" in p["skipped"] for p in skipped)
    (trial,) = out["trials"]
    assert trial["file"] == "DJI_0026.JPG" and trial["accepted"], trial
    assert trial["error_h_m"] < 2.0 and trial["within_3sigma"]
    assert out["brighton"]["photos_skipped"] == len(skipped) and out["brighton"]["success_rate"] == 1.0


def test_the_simulated_headline_is_each_methods_worst_cell():
    """One small cell set of the thesis's registration protocol: the headline's success per method is its
    lowest over the cells, and navfuse's own method registers a 2 px shift to within a pixel."""
    sim = {"register": run_register_bench(trials=2, sigmas=(2, 8), kinds=("none",))}
    h = headline(sim)["register"]
    cells = sim["register"]["cells"]
    for m, fig in h.items():
        assert fig["success_min"] == min(c["success"] for c in cells if c["method"] == m)
    assert h["navfuse"]["success_min"] == 1.0 and h["navfuse"]["mce_px_median"] < 1.0
