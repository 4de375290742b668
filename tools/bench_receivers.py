"""Clean runs of every shared log and KITTI with the receiver or the IMU made unlike the recording: is the
integrity monitor still quiet on honest GNSS it did not see?

    python tools/bench_receivers.py [--logs ../shared/data/logs] [--variants A,B] [--seeds N] [--no-kitti] [--json OUT]

Variants (each a transform of the input's stream; the truth stays the input's: the simulator's where the log
carries it, else the recorded fixes, :func:`navfuse.bench.integrity.log_truth`):

* ``white1.5``, ``white2``, ``white3``: white noise added so that the receiver's error is that many times its
  claimed ``h_acc`` (the ``overclaim`` scenario of :mod:`navfuse.gnss.attacks`; quality kept);
* ``white2_slow3``: the same at 2, and a Gauss-Markov error of 3 x the claim (tau 30 s): slow error beyond
  the claim, which no fix-to-fix step shows;
* ``slow2m_optimistic``: 2 m of Gauss-Markov error (tau 30 s) and 0.6 m white whatever the claim (the
  ``wander`` scenario of :mod:`navfuse.gnss.attacks`);
* ``slow2m_honest``: the same with ``h_acc`` raised to cover it;
* ``slow2m_fast``: 2 m of Gauss-Markov error over 3 s (and 0.6 m white), twenty times faster than the monitor's
  model of a shared error (``shared_tau_s``, 60 s): where a carry-off's rate would be read against too small a
  slope (:mod:`navfuse.gnss.ramp`); ``carry_offs`` counts the rates remembered on this honest GNSS;
* ``gnss_1hz``: one fix a second; ``imu_half``: every other IMU sample; ``gnss_late0.2``: every fix 0.2 s late.

``--seeds N`` runs each variant that draws noise with seeds 0..N-1 (one seed is one draw of the noise: a
short log's RMSE ratio moves by more than the rule's 10 % between draws).

Per run the clean rules of ``navfuse bench integrity``: no ``spoof_confirmed``, <= 0.5 % of the fixes
rejected, RMSE with the monitor <= 1.1 x without (:func:`navfuse.bench.spoof.clean_run`); beside them, not a
rule, how often the truth lies inside the prediction's 99 % ellipse (its 2-D NEES), monitor on and off.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from navfuse.bench.integrity import kitti_case, log_case  # noqa: E402
from navfuse.bench.spoof import clean_run  # noqa: E402
from navfuse.geo import LocalFrame  # noqa: E402
from navfuse.gnss.attacks import apply_attacks, gauss_markov_step, parse_spec  # noqa: E402
from navfuse.io.logs.base import LogError  # noqa: E402
from navfuse.types import GnssFix, ImuSample  # noqa: E402


class Transformed:
    """An input whose stream goes through ``fn`` (the shape clean_run reads)."""

    def __init__(self, ds, fn):
        self.ds, self.fn, self.frame = ds, fn, ds.frame

    def stream(self):
        return self.fn(self.ds.stream())

    def stream_start(self):
        return self.ds.stream_start()


def _moved(fix: GnssFix, e: float, n: float, h_acc=None) -> GnssFix:
    lat, lon, alt = LocalFrame(fix.lat_deg, fix.lon_deg, fix.alt_m).enu_to_lla(np.array([e, n, 0.0]))
    return dataclasses.replace(fix, lat_deg=float(lat), lon_deg=float(lon), alt_m=float(alt),
                               h_acc_m=fix.h_acc_m if h_acc is None else h_acc)


def slow_error(sigma_of, white_of, tau_s=30.0, honest=False, seed=0):
    """A Gauss-Markov error of ``sigma_of(fix)`` m and white ``white_of(fix)`` m per axis (``honest``: h_acc
    raised to cover both)."""
    def fn(stream):
        rng, b, t_last = np.random.default_rng(seed), np.zeros(2), -math.inf
        for r in stream:
            if isinstance(r, GnssFix) and sigma_of(r) is not None:
                b = gauss_markov_step(b, r.t - t_last, tau_s, sigma_of(r), rng)
                t_last = r.t
                e, n = b + rng.normal(0.0, white_of(r), 2)
                cover = math.hypot(sigma_of(r), white_of(r))
                r = _moved(r, e, n, max(r.h_acc_m or 0.0, cover) if honest else None)
            yield r
    return fn


def gnss_every(sec: float):
    def fn(stream):
        last = -math.inf
        for r in stream:
            if isinstance(r, GnssFix):
                if r.t - last < sec - 1e-3:
                    continue
                last = r.t
            yield r
    return fn


def imu_every(k: int):
    def fn(stream):
        i = 0
        for r in stream:
            if isinstance(r, ImuSample):
                i += 1
                if i % k:
                    continue
            yield r
    return fn


def gnss_late(d_s: float):
    def fn(stream):
        held = []
        for r in stream:
            if isinstance(r, GnssFix):
                held.append(dataclasses.replace(r, t=r.t + d_s))
                continue
            while held and held[0].t <= r.t:
                yield held.pop(0)
            yield r
        yield from held
    return fn


def _claim(r):
    return r.h_acc_m if r.h_acc_m and math.isfinite(r.h_acc_m) else None


WANDER_2M = "wander:start=0,dur=100000,sigma=2,tau=30,white=0.6"
WANDER_2M_FAST = "wander:start=0,dur=100000,sigma=2,tau=3,white=0.6"
# name -> (a scenario spec seeded with ",seed=K", a transform of the stream made from a seed, a fixed transform
# for a variant that draws nothing): one of the three
VARIANTS = {
    "white1.5": ("overclaim:start=0,dur=100000,times=1.5", None, None),
    "white2": ("overclaim:start=0,dur=100000,times=2", None, None),
    "white3": ("overclaim:start=0,dur=100000,times=3", None, None),
    "white2_slow3": (None, lambda seed: slow_error(lambda r: None if _claim(r) is None else 3.0 * _claim(r),
                                                   lambda r: math.sqrt(3.0) * _claim(r), seed=seed), None),
    "slow2m_optimistic": (WANDER_2M, None, None),
    "slow2m_honest": (None, lambda seed: slow_error(lambda r: 2.0, lambda r: 0.6, honest=True, seed=seed), None),
    "slow2m_fast": (WANDER_2M_FAST, None, None),
    "gnss_1hz": (None, None, gnss_every(1.0)),
    "imu_half": (None, None, imu_every(2)),
    "gnss_late0.2": (None, None, gnss_late(0.2)),
}


def _transform(case, name: str, seed: int):
    """The variant's transform of the case's stream for one seed (module doc)."""
    spec, make, fixed = VARIANTS[name]
    if fixed is not None:
        return fixed
    if make is not None:
        return make(seed)
    attacks, t0 = [parse_spec(f"{spec},seed={seed}")], case.ds.stream_start()
    return lambda stream: apply_attacks(stream, attacks, t0)


def seeded(name: str) -> bool:
    """Does the variant draw random numbers (so that another seed is another run)?"""
    return VARIANTS[name][2] is None


def run_variant(case, name: str, seed: int = 0) -> dict:
    ds = Transformed(case.ds, _transform(case, name, seed))
    c = clean_run(ds, case.make_nav, case.truth)
    confirmed = sum(1 for e in c["clean_events"] if e["kind"] == "spoof_confirmed")
    carry_offs = sum(1 for e in c["clean_events"] if e["kind"] == "gnss_carry_off")
    scaled = [e for e in c["clean_events"] if e["kind"] == "gnss_accuracy_scaled"]
    ok = (confirmed == 0 and (c["false_rejection_rate"] or 0.0) <= 0.005
          and c["clean_online_rmse_m"] <= 1.1 * c["clean_online_rmse_no_monitor_m"] + 1e-9)
    return {"input": case.name, "variant": name, "seed": seed, "ok": ok, "spoof_confirmed": confirmed,
            "carry_offs": carry_offs,
            "rejected": c["false_rejections"], "fixes": c["fixes_judged"], "rmse_m": c["clean_online_rmse_m"],
            "rmse_monitor_off_m": c["clean_online_rmse_no_monitor_m"], "coverage99": c["clean_nees99_coverage"],
            "coverage99_monitor_off": c["clean_nees99_coverage_no_monitor"],
            # the last measure of the receiver: the sigma it delivers over its claim there, and the floor beside q
            "accuracy_scale": round(scaled[-1]["gnss_delivered_sigma_m"] / scaled[-1]["gnss_claimed_sigma_m"], 3)
            if scaled else 1.0, "accuracy_floor_m": scaled[-1]["gnss_accuracy_floor_m"] if scaled else 0.0}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--logs", default=str(ROOT.parent / "shared" / "data" / "logs"))
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--no-kitti", action="store_true")
    ap.add_argument("--seeds", type=int, default=1, help="seeds 0..N-1 of each variant that draws noise (default 1)")
    ap.add_argument("--json")
    a = ap.parse_args()
    names = [v for v in a.variants.split(",") if v]
    unknown = [v for v in names if v not in VARIANTS]
    if unknown:
        ap.error(f"--variants: unknown {', '.join(unknown)} (expected some of {', '.join(VARIANTS)})")
    cases = []
    for p in sorted(Path(a.logs).glob("*")):
        try:
            cases.append(log_case(p))
        except LogError as exc:
            print(f"{p.name}: skipped ({exc})", flush=True)
    if not a.no_kitti:
        cases.append(kitti_case())
    rows = []
    for case in cases:
        for name, seed in ((n, k) for n in names for k in range(a.seeds if seeded(n) else 1)):
            r = run_variant(case, name, seed)
            rows.append(r)
            print(f"{r['input']:32s} {name:18s} {seed:2d} {'ok ' if r['ok'] else 'BAD'} confirmed {r['spoof_confirmed']} "
                  f"carry-offs {r['carry_offs']} "
                  f"rejected {r['rejected']}/{r['fixes']} rmse {r['rmse_m']} (off {r['rmse_monitor_off_m']}) "
                  f"99% {r['coverage99']} (off {r['coverage99_monitor_off']}) "
                  f"delivered/claimed {r['accuracy_scale']:.2f} floor {r['accuracy_floor_m']:.2f} m", flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps({"command": " ".join(sys.argv), "rows": rows,
                                            "failed": sum(not r["ok"] for r in rows)}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
