"""``navfuse locate`` on the real Brighton photos, two speed-ups and one cost, each against its own baseline, in one process.

    python tools/bench_locate.py [--data ../shared/data/real] [--rounds 5] [--json OUT]

* ``search``: the global search (coarse and fine passes, every heading within three sigmas) of the photos inside
  the map, from priors 10 m and 1-5 deg off (``navfuse bench real``'s priors), with
  :class:`navfuse.register.global_search.MaskedNCC` reused for every heading of a window (what the search does)
  against a scorer built for each heading (the baseline: what a per-template correlation costs); per search.
* ``fix``: the whole ``locate`` from priors 10 and 20 m off, the direct registration and its basin test's three
  restarts sharing one :class:`navfuse.register.ortho.Pyramids` (what the front end does) against the pyramids
  and the template's levels made again for each of the four registrations (the baseline: the code before);
  per accepted fix.
* ``heights``: the same ``locate`` with the search over the ground's height (the default) against the terrain
  model's ground alone: its cost per accepted fix, and the fixes each gives (they differ: that is its point).

In each, the two alternate within a round, so that the machine's drift falls on both; the figures are medians
over rounds and their ratio. Both give the same places and fixes (checked, to the bit; exit 1 otherwise).
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from navfuse.bench import real  # noqa: E402
from navfuse.io.camera_csv import Intrinsics  # noqa: E402
from navfuse.register import fix, global_search, ortho  # noqa: E402
from navfuse.register.locate import LocateConfig, PhotoLocator, yaw_hypotheses  # noqa: E402

SHARED_NCC = global_search.MaskedNCC  # the search's own scorer (the module attributes are swapped below)
SHARED_PYRAMIDS = ortho.register_pyramids  # the front end's registration on pyramids made once


class _PerHeading:
    """The search's baseline: the image's spectra taken again for every template."""

    def __init__(self, image, image_mask):
        self.image, self.image_mask = image, image_mask

    def scores(self, template, template_mask, min_cover):
        return SHARED_NCC(self.image, self.image_mask).scores(template, template_mask, min_cover)


def _fresh_pyramids(pyr, H0=None, cfg=ortho.RegisterConfig()):
    """The fix's baseline: the pyramids and levels made again for this registration alone."""
    return SHARED_PYRAMIDS(ortho.Pyramids(pyr.t[0], pyr.i[0], pyr.tm[0], pyr.im[0], cfg), H0, cfg)


def _use_ncc(cls) -> None:
    global_search.MaskedNCC = cls


def _use_register(register) -> None:
    ortho.register_pyramids = fix.register_pyramids = register


def _alternate(rounds: int, variants: dict, run) -> tuple[dict, dict]:
    """``run()`` -> (ms, outputs) under each of ``variants = {key: switch}`` (``switch()`` selects it), the
    variants alternating within each round; the medians over rounds and the last outputs of each."""
    ms, outs = {k: [] for k in variants}, {}
    for _ in range(rounds):
        for key, switch in variants.items():
            switch()
            t, outs[key] = run()
            ms[key].append(t)
    return {k: round(statistics.median(v), 1) for k, v in ms.items()}, outs


def _search_part(loc, world, inside, data: Path, rounds: int) -> dict:
    import cv2

    calls = []
    for name, meta, truth in inside:
        prior = real.perturbed_prior(world, truth, 10.0, np.random.default_rng([real.hash_name(name), 1, 0]))
        p = world.frame.lla_to_enu(prior.lat_deg, prior.lon_deg, prior.alt_m)
        photo = cv2.imread(str(data / "brighton_beach" / "images" / name),
                           cv2.IMREAD_GRAYSCALE).astype(np.float32) / 255.0
        calls.append((photo, meta.K(), p, prior, yaw_hypotheses(prior, loc.cfg), float(world.height_reference(p[0], p[1])),
                      loc._front_end(prior.sigma_ang_deg)))

    def run():
        t0 = time.perf_counter()
        found = [loc._search(*c) for c in calls]
        return (time.perf_counter() - t0) / len(calls) * 1e3, [np.round(f.p_enu, 6).tolist() + [f.yaw_deg] for f in found]

    try:
        ms, outs = _alternate(rounds, {"per_heading": lambda: _use_ncc(_PerHeading),
                                       "reused": lambda: _use_ncc(SHARED_NCC)}, run)
    finally:
        _use_ncc(SHARED_NCC)
    return {"photos": len(calls), "ms_per_search_median": ms, "speedup": round(ms["per_heading"] / ms["reused"], 2),
            "same_places": outs["reused"] == outs["per_heading"]}


def _fix_calls(world, inside, data: Path) -> list:
    """``(photo, intrinsics, prior, p_true)`` of each photo inside the map from priors 10 and 20 m off."""
    import cv2

    calls = []
    for name, meta, truth in inside:
        img = cv2.imread(str(data / "brighton_beach" / "images" / name), cv2.IMREAD_GRAYSCALE)
        for k, off in enumerate(real.OFFSETS_M[1:3], start=1):  # 10 and 20 m
            prior = real.perturbed_prior(world, truth, off, np.random.default_rng([real.hash_name(name), k, 0]))
            calls.append((img, Intrinsics(meta.K(), meta.width, meta.height), prior,
                          world.frame.lla_to_enu(truth[0], truth[1], truth[2])))
    return calls


def _locate_all(loc, calls) -> tuple:
    """``(median ms per accepted fix, [(accepted, p_enu or None, horizontal error or None)])``."""
    times, out = [], []
    for img, intr, prior, p_true in calls:
        t0 = time.perf_counter()
        res = loc.locate(img, intr, prior)
        if res.accepted:
            times.append((time.perf_counter() - t0) * 1e3)
        p = None if res.p_enu is None else np.asarray(res.p_enu)
        out.append((res.accepted, None if p is None else p.tolist(),
                    None if p is None else round(float(np.hypot(*(p - p_true)[:2])), 3)))
    return statistics.median(times), out


def _fix_part(loc, world, inside, data: Path, rounds: int) -> dict:
    calls = _fix_calls(world, inside, data)

    def run():
        return _locate_all(loc, calls)

    try:
        ms, outs = _alternate(rounds, {"per_registration": lambda: _use_register(_fresh_pyramids),
                                       "shared": lambda: _use_register(SHARED_PYRAMIDS)}, run)
    finally:
        _use_register(SHARED_PYRAMIDS)
    return {"trials": len(calls), "accepted": sum(x[0] for x in outs["shared"]), "ms_per_accepted_fix_median": ms,
            "speedup": round(ms["per_registration"] / ms["shared"], 2),
            "same_fixes": outs["shared"] == outs["per_registration"]}


def _heights_part(world, inside, data: Path, rounds: int) -> dict:
    """The search over the ground's height (``LocateConfig.agl_search``) against the terrain model's ground alone:
    what it costs per accepted fix, and what it finds (not the same fixes: that is its point)."""
    calls = _fix_calls(world, inside, data)
    locs = {"model_ground": PhotoLocator(world, LocateConfig(agl_search=0.0)), "heights": PhotoLocator(world)}
    use = {}

    def run():
        return _locate_all(use["loc"], calls)

    ms, outs = _alternate(rounds, {k: (lambda k=k: use.update(loc=locs[k])) for k in locs}, run)
    summary = {}
    for k, out in outs.items():
        errs = [e for ok, _, e in out if ok]
        summary[k] = {"accepted": len(errs), "error_h_median_m": round(statistics.median(errs), 3) if errs else None}
    return {"trials": len(calls), "ms_per_accepted_fix_median": ms,
            "cost": round(ms["heights"] / ms["model_ground"], 2), "fixes": summary}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data" / "real"))
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    data = Path(a.data)
    world, inside = real.brighton_inside(data)
    loc = PhotoLocator(world)
    out = {"rounds": a.rounds, "search": _search_part(loc, world, inside, data, a.rounds),
           "fix": _fix_part(loc, world, inside, data, a.rounds), "heights": _heights_part(world, inside, data, a.rounds)}
    print(json.dumps(out, indent=1))
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0 if out["search"]["same_places"] and out["fix"]["same_fixes"] else 1


if __name__ == "__main__":
    sys.exit(main())
