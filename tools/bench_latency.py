#!/usr/bin/env python3
"""The GNSS latency taken out (:mod:`navfuse.fusion.gnss_latency`), measured against the truth: KITTI (its OXTS
RTK fixes are the truth) and the ArduCopter SITL tlog (the simulator's SIMSTATE is), their fixes as recorded and
made 0.1, 0.2 and 0.5 s later still.

    python tools/bench_latency.py [--late 0,0.1,0.2,0.5] [--json OUT]

Per run, the Navigator as the integrity bench builds it (monitor on), with the latency fit and taken out of the
fixes (``gnss_error.latency`` and ``latency_apply``, the defaults) and without the fit: the latency it read at the
end against the gyro (its standard error, the share of the course's turning the gyro explained) and against the
accelerometer, whether it was counted, the online horizontal RMSE against the truth from 60 s into the run (the
fit needs turns before it can speak), and how often the truth lies inside the prediction's 99 % ellipse there.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench_receivers import Transformed, gnss_late  # noqa: E402

from navfuse.bench.integrity import kitti_case, log_case  # noqa: E402
from navfuse.bench.spoof import trace_online  # noqa: E402
from navfuse.bench.kitti import kitti_config  # noqa: E402
from navfuse.fusion.config import NavigatorConfig  # noqa: E402
from navfuse.fusion.navigator import Navigator  # noqa: E402

SITL = ROOT.parent / "shared" / "data" / "logs" / "arducopter_sitl_autotest.tlog"
SCORED_AFTER_S = 60.0
CHI2_2_99 = 9.2103


def _inputs():
    """``(name, case, config, truth)``: KITTI against its own fixes, the SITL tlog against SIMSTATE (the case's
    truth: :func:`navfuse.bench.integrity.log_truth`)."""
    k = kitti_case()
    yield "kitti", k, kitti_config, k.truth
    s = log_case(SITL)
    yield "arducopter_sitl_autotest.tlog", s, NavigatorConfig, s.truth


def run(case, config_of, truth, late_s: float, latency: bool) -> dict:
    cfg = config_of()
    cfg.gnss_error = dataclasses.replace(cfg.gnss_error, latency=latency, latency_apply=latency)
    nav = Navigator(cfg, frame=case.ds.frame)
    ds = Transformed(case.ds, gnss_late(late_s)) if late_s else case.ds
    tr = trace_online(nav, ds.stream(), truth, ds.frame)
    t, err, nees = (np.asarray(x) for x in (tr.t, tr.err_h_m, tr.nees_h))
    keep = t >= t[0] + SCORED_AFTER_S
    fit = nav.noise_fit
    return {"rmse_m": round(float(np.sqrt(np.mean(err[keep] ** 2))), 3),
            "coverage99": round(float(np.mean(nees[keep] < CHI2_2_99)), 3),
            **({"latency_s": fit.get("gnss_latency_s"), "se_s": fit.get("gnss_latency_se_s"),
                "explained": fit.get("gnss_latency_explained"), "counted": fit.get("gnss_latency_counted"),
                "accel_s": fit.get("gnss_latency_accel_s"), "accel_se_s": fit.get("gnss_latency_accel_se_s")}
               if latency else {})}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--late", default="0,0.1,0.2,0.5", help="seconds added to every fix's time stamp")
    ap.add_argument("--json")
    a = ap.parse_args()
    rows = []
    for name, case, config_of, truth in _inputs():
        for late_s in (float(x) for x in a.late.split(",")):
            on, off = run(case, config_of, truth, late_s, True), run(case, config_of, truth, late_s, False)
            rows.append({"input": name, "late_s": late_s, "on": on, "off": off})
            print(f"{name:30s} +{late_s:.1f} s: read {on['latency_s']} s (se {on['se_s']}, explained "
                  f"{on['explained']}, accelerometer {on['accel_s']} se {on['accel_se_s']}, counted {on['counted']}); "
                  f"RMSE {on['rmse_m']} m (off {off['rmse_m']}), "
                  f"99% {on['coverage99']} (off {off['coverage99']})", flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps({"command": " ".join(sys.argv), "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
