"""The global search of ``navfuse locate`` on the real Brighton photos: the map window's spectra taken once per
search, against taken again for every heading, in one process.

    python tools/bench_locate_search.py [--data ../shared/data/real] [--rounds 5] [--json OUT]

Each round runs the search (coarse and fine passes, every heading within three sigmas) of the photos inside
the map, from priors 10 m and 1-5 deg off (``navfuse bench real``'s priors), once with
:class:`navfuse.register.global_search.MaskedNCC` reused for every heading of a window (what the search
does) and once with a scorer built for each heading (the baseline: what a per-template correlation costs).
The two alternate within a round, so that the machine's drift falls on both; the figure is the ratio of the
medians over rounds. Both give the same places (checked).
"""
from __future__ import annotations

import argparse
import csv
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from navfuse.bench import real  # noqa: E402
from navfuse.io.photo_meta import read_photo_meta  # noqa: E402
from navfuse.register import global_search  # noqa: E402
from navfuse.register.locate import PhotoLocator, yaw_hypotheses  # noqa: E402

SHARED = global_search.MaskedNCC  # the search's own scorer (the module attribute is swapped below)
from navfuse.terrain.world import world_from_geotiff  # noqa: E402


class _PerHeading:
    """The baseline: the image's spectra taken again for every template."""

    def __init__(self, image, image_mask):
        self.image, self.image_mask = image, image_mask

    def scores(self, template, template_mask, min_cover):
        return SHARED(self.image, self.image_mask).scores(template, template_mask, min_cover)


def main() -> int:
    import cv2

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data" / "real"))
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    d = Path(a.data) / "brighton_beach"
    rows = {r["name"]: r for r in csv.DictReader(open(d / "photos.csv", newline=""))}
    truth = real._truth(d / "shots.geojson")
    ground = float(np.median([float(r["abs_alt"]) - float(r["rel_alt"]) for r in rows.values()]))
    world = world_from_geotiff(d / "orthophoto_0p5m.tif", ground)
    loc = PhotoLocator(world)
    calls = []
    for name in sorted(truth):
        meta = read_photo_meta(d / "images" / name)
        r = rows[name]
        if real.footprint_inside(world, float(r["lat"]), float(r["lon"]), float(r["abs_alt"]), float(r["rel_alt"]),
                                 meta.K(), meta.width, meta.height, float(r["gimbal_yaw"])) < real.INSIDE_FRACTION:
            continue
        prior = real.perturbed_prior(world, truth[name], 10.0, np.random.default_rng([real.hash_name(name), 1, 0]))
        p = world.frame.lla_to_enu(prior.lat_deg, prior.lon_deg, prior.alt_m)
        photo = cv2.imread(str(d / "images" / name), cv2.IMREAD_GRAYSCALE).astype(np.float32) / 255.0
        calls.append((photo, meta.K(), p, prior, yaw_hypotheses(prior, loc.cfg), float(world.height_reference(p[0], p[1])),
                      loc._front_end(prior.sigma_ang_deg)))
    ms = {"reused": [], "per_heading": []}
    places = {}
    try:
        for _ in range(a.rounds):
            for key, cls in (("per_heading", _PerHeading), ("reused", SHARED)):
                global_search.MaskedNCC = cls
                t0 = time.perf_counter()
                found = [loc._search(*c) for c in calls]
                ms[key].append((time.perf_counter() - t0) / len(calls) * 1e3)
                places[key] = [np.round(f.p_enu, 6).tolist() + [f.yaw_deg] for f in found]
    finally:
        global_search.MaskedNCC = SHARED
    out = {"photos": len(calls), "rounds": a.rounds,
           "ms_per_search_median": {k: round(statistics.median(v), 1) for k, v in ms.items()},
           "speedup": round(statistics.median(ms["per_heading"]) / statistics.median(ms["reused"]), 2),
           "same_places": places["reused"] == places["per_heading"]}
    print(json.dumps(out, indent=1))
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0 if out["same_places"] else 1


if __name__ == "__main__":
    sys.exit(main())
