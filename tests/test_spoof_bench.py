"""The spoofing benchmark's scoring (navfuse.bench.spoof) on known answers, and the KITTI spoof bench end to end."""
import numpy as np

from navfuse.bench.spoof import CHI2_2DOF_3SIGMA, Trace, detection, trace_online, window_figures
from navfuse.gnss.attacks import parse_spec


def test_window_figures_known_answer():
    tr = Trace(t=[0, 1, 2, 3, 4, 40, 41], err_h_m=[0.1, 5.0, 3.0, 4.0, 0.2, 0.3, 0.4],
               nees_h=[1.0, 20.0, 2.0, 3.0, 1.0, 1.0, 1.0], sigma_h_m=[1] * 7)
    w = window_figures(tr, 1.0, 4.0)  # fixes at 1, 2, 3
    assert w["max_error_in_window_m"] == 5.0
    assert abs(w["rmse_in_window_m"] - np.sqrt((25 + 9 + 16) / 3)) < 1e-3
    assert w["contained_3sigma_in_window"] == round(2 / 3, 4)  # 20 > 11.83
    assert w["error_30s_after_end_m"] is None  # no fix at 34 s
    assert abs(CHI2_2DOF_3SIGMA - (-2 * np.log(1 - 0.9973))) < 0.01  # chi-square(2) quantile is -2 ln(1 - p)


def test_detection_counts_only_events_in_the_window():
    a = parse_spec("ramp:start=10,dur=20,rate=1")
    ev = [{"t": 5.0, "kind": "spoof_suspected"}, {"t": 13.5, "kind": "gnss_lost"}, {"t": 14.0, "kind": "spoof_confirmed"}]
    assert detection(ev, a, 10.0, 30.0) == 14.0
    assert detection(ev[:2], a, 10.0, 30.0) is None
    assert detection([{"t": 30.5, "kind": "spoof_suspected"}], a, 10.0, 30.0) is None  # the snap back at the end
    d = parse_spec("denial:start=10,dur=20")
    assert detection(ev, d, 10.0, 30.0) == 13.5


def test_trace_scores_denied_fixes_too():
    """Every clean fix time is scored, also where the attacked stream has no fix (a denial)."""
    from scenario import FRAME, circle_records

    from navfuse.fusion.config import NavigatorConfig
    from navfuse.fusion.navigator import Navigator
    from navfuse.gnss.attacks import apply_attacks
    from navfuse.types import GnssFix

    recs, sc = circle_records(duration_s=40.0, gnss_hz=1)
    truth = [r for r in recs if isinstance(r, GnssFix)]
    nav = Navigator(NavigatorConfig(), frame=FRAME)
    tr = trace_online(nav, apply_attacks(recs, [parse_spec("denial:start=20,dur=10")], t0=0.0), truth, FRAME)
    t, e, nees, sig = tr.arrays()
    w = (t >= 20) & (t < 30)
    assert w.sum() == 10  # all ten denied fixes scored
    # dead reckoning: the error grows in the window and comes back after it
    assert e[w][-1] > e[w][0] and np.all(e[t > 33] < 1.5)
    assert np.all(sig[w][1:] >= sig[w][:-1] - 1e-9)  # the covariance grows while denied


def test_kitti_step_denial_and_clean_run():
    """Real KITTI, 1 Hz GPS. Clean: no more than 1 % of fixes rejected, the online error within 10 % of the
    monitor-free Navigator's. A 50 m step from 200 s: detected within a second, the error within the
    dead-reckoning bound + 10 %, 5 m 30 s after its end; the naive Gaussian factor follows it. A 60 s denial:
    the 3-sigma ellipse holds the truth at >= 99 % of the fixes (the issue's "done when" items that hold).
    Meaconing (fixes 2 s late) is kept out for its whole window, within the same bound, and so is a receiver
    frozen from 300 s, and one frozen from 200 s while the car is slow (its displacement never passed the gate
    against the dead reckoning's covariance: re-admitted and followed, 185 m; now told by the repeated fix). (Each
    attack's runs stop 31 s after its end: every figure asserted is then final. The EKF baseline, asserted
    nowhere here, is left out: a quarter of the test's time.)"""
    from navfuse.bench.kitti import run_kitti_spoof

    out = run_kitti_spoof(["step:start=200,dur=30,north=50", "denial:start=200,dur=60",
                           "delay:start=200,dur=60,lag=2", "freeze:start=300,dur=30", "freeze:start=200,dur=30"],
                          horizon_s=31.0, ekf=False)
    assert out["false_rejection_rate"] <= 0.01, out["false_rejection_rate"]
    assert out["clean_online_rmse_m"] <= 1.1 * out["clean_online_rmse_no_monitor_m"], out
    d = out["attacks"][1]
    assert d["contained_3sigma_in_window"] >= 0.99 and d["error_30s_after_end_m"] <= 5.0, d
    assert d["detect_delay_s"] is not None and d["detect_delay_s"] <= 3.5  # gnss_lost after lost_s = 3 s
    a = out["attacks"][0]
    assert a["detect_delay_s"] is not None and 0.0 <= a["detect_delay_s"] <= 1.0, a["detect_delay_s"]
    assert a["max_error_in_window_m"] <= 1.1 * a["dr_max_error_in_window_m"], a
    assert a["error_30s_after_end_m"] <= 5.0, a
    assert a["baselines"]["naive"]["max_error_in_window_m"] > 45.0  # follows the 50 m offset
    assert a["pure_imu_max_error_in_window_m"] > a["dr_max_error_in_window_m"]  # the car prior is worth it
    m = out["attacks"][2]  # meaconing: rejected at once and kept out as a lag (it was re-admitted as a jump: 97 m)
    assert m["detect_delay_s"] is not None and m["detect_delay_s"] <= 1.0, m["detect_delay_s"]
    assert m["max_error_in_window_m"] <= 1.1 * m["dr_max_error_in_window_m"], m
    assert m["contained_3sigma_in_window"] >= 0.99 and m["error_30s_after_end_m"] <= 5.0, m
    f = out["attacks"][3]  # a frozen receiver: kept out as a hold, re-admitted when it thaws (a 1 s lag kept: 37 m)
    assert f["max_error_in_window_m"] <= 1.1 * f["dr_max_error_in_window_m"], f
    assert f["error_30s_after_end_m"] <= 5.0 and f["baselines"]["naive"]["max_error_in_window_m"] > 100.0, f
    s = out["attacks"][4]
    assert s["max_error_in_window_m"] <= 1.1 * s["dr_max_error_in_window_m"], s
    assert s["error_30s_after_end_m"] <= 5.0 and s["baselines"]["naive"]["max_error_in_window_m"] > 100.0, s
    for key in ("false_rejection_rate", "clean_online_rmse_m", "attacks"):
        assert key in out
