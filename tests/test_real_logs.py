"""The reader on real logs recorded by others, and on real logs damaged at random."""
import math
import struct
from collections import Counter

import numpy as np
import pytest
from conftest import BUNDLED_PX4LOG, BUNDLED_ULOG, SITL_TLOG
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from navfuse.io.inspect import summarize
from navfuse.io.logs import LogError, LogReader
from navfuse.io.logs.validate import screen
from navfuse.types import AttitudeRef, BaroSample, GnssFix, ImuSample, Truth

HORIZON_S = 31.0  # an attack's runs stop this long after its end: every figure asserted is then final (causal)


def _attacked(case, attack):
    """The log's stream under ``attack``, cut ``HORIZON_S`` after the attack's end."""
    from navfuse.bench.spoof import until
    from navfuse.gnss.attacks import apply_attacks

    t0 = case.ds.stream_start()
    return until(apply_attacks(case.ds.stream(), [attack], t0), t0 + attack.end_s + HORIZON_S)


def test_px4log_summary():
    s = summarize(str(BUNDLED_PX4LOG))
    assert s["format"] == "dataflash"
    assert 75 <= s["sensors"]["imu"]["rate_hz"] <= 90
    assert 4 <= s["sensors"]["gnss"]["rate_hz"] <= 6
    assert 65 <= s["duration_s"] <= 75
    assert s["sensors"]["onboard_estimate"]["source"] == "DF:GPOS"
    assert s["skipped_bytes"] == 0 and not s["warnings"]


def test_px4log_physics():
    """On the ground at the start, the accelerometer reads ~1 g; fixes sit near Purdue (40.47 N, 86.97 W)."""
    imu, gps = [], []
    for r in LogReader(str(BUNDLED_PX4LOG)):
        if isinstance(r, ImuSample):
            imu.append(r)
        elif isinstance(r, GnssFix):
            gps.append(r)
    norms = np.array([np.linalg.norm(r.accel_mps2) for r in imu[:200]])
    assert abs(np.median(norms) - 9.81) < 0.3
    assert np.median([r.accel_mps2[2] for r in imu[:200]]) < -9.0  # FRD: z down, specific force up
    assert all(abs(g.lat_deg - 40.466) < 0.01 and abs(g.lon_deg + 86.970) < 0.01 for g in gps if g.fix_type >= 3)


def test_sitl_tlog_summary(sitl_tlog):
    s = summarize(str(sitl_tlog))
    assert s["format"] == "tlog"
    assert s["sensors"]["imu"] is not None and s["sensors"]["gnss"] is not None
    assert s["sensors"]["truth"]["source"] == "SIMSTATE"
    assert s["sensors"]["onboard_estimate"]["source"] == "GLOBAL_POSITION_INT"
    assert any("too low for good preintegration" in w for w in s["warnings"])
    assert 8 <= s["sensors"]["imu"]["rate_hz"] <= 12
    # 301.7 s simulated after the autotest's reboot, plus the 6 s before it: one clock, both segments.
    assert 300 <= s["duration_s"] <= 310 and s["clock"]["jumps_back"] == 1


def test_sitl_truth_and_gnss_agree(sitl_tlog):
    """SIMSTATE and a 3D GPS fix at the same time are metres apart (SITL's GPS is near-perfect)."""
    from navfuse.geo import LocalFrame

    truth, gps = [], []
    for r in LogReader(str(sitl_tlog)):
        if isinstance(r, Truth):
            truth.append(r)
        elif isinstance(r, GnssFix) and r.fix_type >= 3:
            gps.append(r)
    frame = LocalFrame(truth[0].lat_deg, truth[0].lon_deg, 0.0)
    tt = np.array([r.t for r in truth])
    pt = frame.lla_to_enu([r.lat_deg for r in truth], [r.lon_deg for r in truth], np.zeros(len(truth)))
    errs = []
    for g in gps[::10]:
        k = np.searchsorted(tt, g.t)
        if 0 < k < len(tt):
            pg = frame.lla_to_enu(g.lat_deg, g.lon_deg, 0.0)
            errs.append(np.linalg.norm((pg - pt[k])[:2]))
    assert len(errs) > 50 and np.median(errs) < 2.0


def test_ulog_summary():
    s = summarize(str(BUNDLED_ULOG))
    assert s["format"] == "ulog"
    assert 180 <= s["sensors"]["imu"]["rate_hz"] <= 195 and s["sensors"]["imu"]["source"] == "ULG:sensor_combined"
    assert 18 <= s["sensors"]["gnss"]["rate_hz"] <= 20
    assert s["sensors"]["truth"]["source"] == "ULG:vehicle_global_position_groundtruth"
    assert 10 <= s["duration_s"] <= 11.5 and not s["warnings"]


def test_ulog_physics():
    """SITL still on the ground: the accelerometer reads 1 g up (FRD z), the gyro nothing; the GNSS within
    2 m of the simulator's truth; the EKF2's attitude within 2 deg of the truth's; the barometer steady."""
    from navfuse.geo import LocalFrame

    recs = list(LogReader(str(BUNDLED_ULOG)))
    imu = [r for r in recs if isinstance(r, ImuSample)]
    acc = np.array([r.accel_mps2 for r in imu])
    assert abs(np.median(np.linalg.norm(acc, axis=1)) - 9.81) < 0.2 and np.median(acc[:, 2]) < -9.5
    assert np.max(np.abs([r.gyro_radps for r in imu])) < 0.05
    truth = [r for r in recs if isinstance(r, Truth)]
    gps = [r for r in recs if isinstance(r, GnssFix) and r.fix_type >= 3]
    frame = LocalFrame(truth[0].lat_deg, truth[0].lon_deg, 0.0)
    tt = np.array([r.t for r in truth])

    def truth_at(t):
        r = truth[min(np.searchsorted(tt, t), len(tt) - 1)]
        return frame.lla_to_enu(r.lat_deg, r.lon_deg, 0.0)

    errs = [np.linalg.norm((frame.lla_to_enu(g.lat_deg, g.lon_deg, 0.0) - truth_at(g.t))[:2]) for g in gps]
    assert len(errs) >= 25 and np.median(errs) < 2.0  # the 3-D fix comes 9 s in
    assert all(g.h_acc_m and g.vel_ned_mps is not None for g in gps)
    att = [r for r in recs if isinstance(r, AttitudeRef)]
    t_att = np.array([a.t for a in att])
    d = []
    for r in truth:
        a = att[min(np.searchsorted(t_att, r.t), len(att) - 1)]
        d.append(np.degrees(np.angle(np.exp(1j * (a.rpy_rad - r.rpy_rad)))))
    assert np.sqrt(np.mean(np.square(d))) < 2.0
    baro = np.array([r.alt_m for r in recs if isinstance(r, BaroSample)])
    assert len(baro) > 150 and np.std(baro) < 1.0


def test_inspect_json_of_a_damaged_ulog_is_json(tmp_path, capsys):
    """pyulog prints what it finds damaged; ``inspect --json`` must stay JSON, the damage a warning."""
    import json

    from navfuse.cli import main

    data = bytearray(BUNDLED_ULOG.read_bytes())
    rng = np.random.default_rng(4)
    for i in rng.integers(len(data) // 3, len(data), 300):
        data[i] ^= 0xFF
    bad = tmp_path / "bad.ulg"
    bad.write_bytes(bytes(data))
    code = main(["inspect", str(bad), "--json"])
    out = capsys.readouterr().out
    if code == 0:
        s = json.loads(out)
        assert any("damaged" in w for w in s["warnings"])
    else:
        assert code == 2 and not out.strip().startswith("{")


def _corpus():
    out = [BUNDLED_PX4LOG.read_bytes()[:400_000], BUNDLED_ULOG.read_bytes()[:400_000]]
    if SITL_TLOG.exists():
        out.append(SITL_TLOG.read_bytes()[:400_000])
    return out


CORPUS = _corpus()


@st.composite
def damaged(draw):
    data = bytearray(draw(st.sampled_from(CORPUS)))
    for _ in range(draw(st.integers(0, 20))):  # bit flips
        i = draw(st.integers(0, len(data) - 1))
        data[i] ^= 1 << draw(st.integers(0, 7))
    for _ in range(draw(st.integers(0, 80))):  # a value no sensor gives, written over a field's bytes
        i = draw(st.integers(0, len(data) - 8))
        v = draw(st.sampled_from([math.inf, -math.inf, math.nan, 1e30, -1e38, 1e-45, 4e9]))
        packed = struct.pack("<d", v) if draw(st.booleans()) else struct.pack("<f", v)
        data[i:i + len(packed)] = packed
    if draw(st.booleans()):  # splice: a copy of one region over another
        a, b = sorted(draw(st.lists(st.integers(0, len(data) - 1), min_size=2, max_size=2)))
        c = draw(st.integers(0, len(data) - 1))
        data[c:c] = data[a:min(b, a + 5000)]
    if draw(st.booleans()):  # truncation
        data = data[:draw(st.integers(0, len(data)))]
    return bytes(data)


def _open_damaged(tmp_path_factory, data):
    """A LogReader on the damaged bytes, or None when the whole file is (clearly) unusable."""
    path = tmp_path_factory.mktemp("dmg") / "damaged.bin"
    path.write_bytes(data)
    try:
        return LogReader(str(path))
    except LogError as e:
        assert str(path) in str(e)  # unusable as a whole: a clear error, nothing else
        return None


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(damaged())
def test_damaged_real_logs_never_raise(tmp_path_factory, data):
    reader = _open_damaged(tmp_path_factory, data)
    if reader is None:
        return
    try:
        recs = list(reader)
    except LogError as e:
        assert reader.path in str(e)
        return
    t = [r.t for r in recs]
    assert t == sorted(t)
    assert all(math.isfinite(x) for x in t)
    for r in recs:
        if isinstance(r, ImuSample):
            assert r.accel_mps2.shape == (3,) and r.gyro_radps.shape == (3,)
        assert screen(r, Counter()) is r  # every value finite and physically possible (io/logs/validate.py)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(damaged())
def test_navigator_survives_damaged_real_logs(tmp_path_factory, data):
    """Whatever the reader lets through, the Navigator takes without an exception."""
    from navfuse.fusion.navigator import Navigator

    reader = _open_damaged(tmp_path_factory, data)
    if reader is None:
        return
    nav = Navigator()
    for rec in reader:
        for sol in nav.step(rec):
            assert np.all(np.isfinite(sol.p_enu))
    nav.finish()



@pytest.mark.skipif(not SITL_TLOG.is_file(), reason="shared SITL log not present")
def test_a_simulators_log_is_scored_against_the_simulators_truth():
    """The benches' truth for the SITL tlog is SIMSTATE, not its own receiver, whose fixes are the simulator's
    track 0.074 s late (the latency fit's reading): 0.15 m RMS off SIMSTATE at their stamps, under 3 cm once
    moved back by it. A log without a simulator's truth is scored against its clean fixes."""
    from navfuse.bench.integrity import log_case

    case = log_case(SITL_TLOG)
    assert case.truth_source == "SIMSTATE" and len(case.truth) > len(case.fixes) > 1000
    frame = case.ds.frame
    t = np.array([r.t for r in case.truth])
    p = frame.lla_to_enu([r.lat_deg for r in case.truth], [r.lon_deg for r in case.truth],
                         [r.alt_m for r in case.truth])
    assert np.all(np.isfinite(p))  # SIMSTATE's missing heights are the origin's
    tf = np.array([g.t for g in case.fixes])
    q = frame.lla_to_enu([g.lat_deg for g in case.fixes], [g.lon_deg for g in case.fixes],
                         [g.alt_m for g in case.fixes])
    inside = (tf > t[0] + 1.0) & (tf < t[-1] - 1.0)

    def rms_off(lag_s):
        d = [np.interp(tf[inside] - lag_s, t, p[:, k]) - q[inside, k] for k in (0, 1)]
        return float(np.sqrt(np.mean(d[0] ** 2 + d[1] ** 2)))

    assert rms_off(0.0) > 0.1 and rms_off(0.074) < 0.03
    px4 = log_case(BUNDLED_PX4LOG)
    assert px4.truth_source == "the clean GNSS" and px4.truth is px4.fixes


@pytest.mark.skipif(not SITL_TLOG.is_file(), reason="shared SITL log not present")
def test_sitl_denial_is_covered_and_the_gnss_comes_back():
    """A 60 s denial on the 10 Hz SITL telemetry log: the dead reckoning's 3-sigma holds most of the truth, and the
    GNSS is re-admitted when it returns (before issue 20 it was locked out: 661 m off 30 s after, sigma 10x short)."""
    from navfuse.bench.integrity import log_case
    from navfuse.bench.spoof import trace_online, window_figures
    from navfuse.gnss.attacks import parse_spec

    case = log_case(SITL_TLOG)
    attack, t0 = parse_spec("denial:start=78.3,dur=60"), case.ds.stream_start()
    nav = case.make_nav(True)
    tr = trace_online(nav, _attacked(case, attack), case.truth, case.ds.frame)
    fig = window_figures(tr, t0 + attack.start_s, t0 + attack.end_s)
    assert fig["error_30s_after_end_m"] < 1.0
    assert fig["contained_3sigma_in_window"] >= 0.6
    assert any(e["kind"] == "imu_noise_calibrated" for e in nav.events)


@pytest.mark.skipif(not SITL_TLOG.is_file(), reason="shared SITL log not present")
def test_a_sitl_ramp_caught_early_is_kept_out_for_its_whole_length():
    """The issue's 2 m/s carry-off on the 10 Hz SITL log, 120 s: caught 1.4 s in, remembered by its rate, the
    fixes it had pulled with retracted (the receiver's velocity follows the fake track): the error stays
    within 1.1 x the dead-reckoning bound for the whole ramp and the GNSS is back 30 s after its end (before: let
    back in once the dead reckoning's covariance covered the offset, and followed to 240 m)."""
    from navfuse.bench.integrity import log_case
    from navfuse.bench.spoof import dr_max_error, trace_online, window_figures
    from navfuse.gnss.attacks import parse_spec

    case = log_case(SITL_TLOG)
    attack, t0 = parse_spec("ramp:start=60,dur=120,rate=2"), case.ds.stream_start()
    nav = case.make_nav(True)
    tr = trace_online(nav, _attacked(case, attack), case.truth, case.ds.frame)
    fig = window_figures(tr, t0 + attack.start_s, t0 + attack.end_s)
    bound = dr_max_error(case.ds, attack, case.make_nav(False), case.truth)
    assert any(e["kind"] == "gnss_carry_off" for e in nav.events)
    assert any(e["kind"] == "gnss_retracted" for e in nav.events)  # its 6 fused fixes taken out of the smoother
    assert fig["max_error_in_window_m"] <= 1.1 * bound, (fig, bound)
    assert fig["error_30s_after_end_m"] <= 1.0, fig


@pytest.mark.skipif(not SITL_TLOG.is_file(), reason="shared SITL log not present")
@pytest.mark.parametrize("measured", [True, False])
def test_a_slow_sitl_carry_off_is_caught_against_the_innovations_the_log_measured(measured):
    """A 0.5 m/s carry-off at 45 deg on the 10 Hz SITL log, 120 s. The receiver's error is all shared by
    consecutive fixes (the log's split: 0 % white), so against the receiver's whole sigma its per-fix pull is
    invisible (largest NIS 3.0, the gate 18.4) and the estimate follows it (``measured_test`` off: never
    detected, 60 m off at the end, 76 m 30 s after). Against the covariance the log's clean fixes measured
    (integrity.py, "Measured S") it is caught within 5 s of its onset (2.2 s measured), its rate stands out
    against a slope the shared error cannot make (ramp.py) so it is kept out to its end (before, let back in 13 s
    later and followed to 60 m, the truth inside the 3-sigma 0.13 of the window), and 30 s after its end the
    estimate is within 1 m of the truth (SIMSTATE)."""
    from navfuse.bench.integrity import log_case
    from navfuse.bench.spoof import trace_online, window_figures
    from navfuse.fusion.config import NavigatorConfig
    from navfuse.gnss.attacks import parse_spec

    def cfg():
        c = NavigatorConfig()
        c.monitor.measured_test = measured
        return c

    case = log_case(SITL_TLOG, cfg)
    attack, t0 = parse_spec("ramp:start=43,dur=120,rate=0.5,bearing=45"), case.ds.stream_start()
    nav = case.make_nav(True)
    tr = trace_online(nav, _attacked(case, attack), case.truth, case.ds.frame)
    fig = window_figures(tr, t0 + attack.start_s, t0 + attack.end_s)
    caught = [e["t"] - t0 - attack.start_s for e in nav.events if e["kind"] == "spoof_suspected"
              and e["t"] >= t0 + attack.start_s]
    if measured:
        assert caught and caught[0] <= 5.0, caught
        assert any(e["kind"] == "gnss_carry_off" for e in nav.events)
        assert fig["contained_3sigma_in_window"] >= 0.9 and fig["max_error_in_window_m"] <= 0.7 * 60.0, fig
        assert fig["error_30s_after_end_m"] <= 1.0, fig
    else:  # the defect this answers
        assert not caught or caught[0] > attack.dur_s, caught
        assert fig["error_30s_after_end_m"] > 10.0, fig


@pytest.mark.skipif(not SITL_TLOG.is_file(), reason="shared SITL log not present")
def test_a_sitl_carry_off_whose_way_the_dead_reckoning_drifts_is_kept_out_to_its_end():
    """A 1 m/s carry-off at 45 deg on the 10 Hz SITL log, 120 s; the dead reckoning's own drift goes its way (the
    denial's: 26 m towards 56 deg after 52 s). Before: its onset velocity passed the velocity gate against the
    default 0.5 m/s sigma (NIS 4) and was fused; caught 0.8 s in and remembered as a ramp, the GNSS was let back
    in at 96 s, when "no offset" explained a fix as well as the line (NIS 1.28 against 1.33), and followed to
    120 m. Now the onset's velocity is left out (the measured velocity test, NIS 870), and the ramp persists while
    the fixes follow its line (integrity.py, "Ramps"): the GNSS stays out to the end, the error stays under half
    the carry-off's 120 m (41 m, where the dead reckoning from its onset makes 34 m: 0.8 s of its positions were
    fused before it was caught), and the line's end, a jump back, lets the GNSS back within 30 s."""
    from navfuse.bench.integrity import log_case
    from navfuse.bench.spoof import trace_online, window_figures
    from navfuse.gnss.attacks import parse_spec

    case = log_case(SITL_TLOG)
    attack, t0 = parse_spec("ramp:start=43,dur=120,rate=1,bearing=45"), case.ds.stream_start()
    start, end = t0 + attack.start_s, t0 + attack.end_s
    nav = case.make_nav(True)
    innovations = []
    stream = _attacked(case, attack)
    tr = trace_online(nav, (innovations.extend(nav.innovations) or nav.innovations.clear() or r for r in stream),
                      case.truth, case.ds.frame)
    fig = window_figures(tr, start, end)
    calibrated = [e for e in nav.events if e["kind"] == "gnss_velocity_calibrated" and e["t"] < start]
    assert calibrated and calibrated[0]["gnss_velocity_white_fraction"] <= 0.1  # the log's velocity: 0 % white
    onset = [used for t, src, _, _, used in innovations if src == "gnss_velocity" and start <= t < start + 0.5]
    assert onset and not any(onset), onset
    assert not any(e["kind"] == "gnss_probation" for e in nav.events if start <= e["t"] < end)
    assert fig["max_error_in_window_m"] <= 0.5 * attack.params["rate"] * attack.dur_s, fig
    assert fig["error_30s_after_end_m"] <= 1.0, fig


def test_px4log_step_readmitted_then_its_end_too():
    """A 50 m step on the real px4log's hover, 28.6 s: caught at once; 18 s in, the dead reckoning's honest
    covariance covers it and the GNSS is fused again without a restart (the smoother keeps what the dead
    reckoning built between position, attitude and biases); the step's end is then a jump that is itself
    re-admitted: within 10 m of the clean GNSS 30 s after it (before: a restart at the re-admission left the
    biases wrong and tight, 405 m off 30 s after the end)."""
    from navfuse.bench.integrity import log_case
    from navfuse.bench.spoof import trace_online, window_figures
    from navfuse.gnss.attacks import apply_attacks, parse_spec

    case = log_case(BUNDLED_PX4LOG)
    attack, t0 = parse_spec("step:start=11.8,dur=28.6,north=50"), case.ds.stream_start()
    nav = case.make_nav(True)
    tr = trace_online(nav, apply_attacks(case.ds.stream(), [attack], t0), case.truth, case.ds.frame)
    fig = window_figures(tr, t0 + attack.start_s, t0 + attack.end_s)
    kinds = [e["kind"] for e in nav.events]
    assert "gnss_probation_fused" in kinds and kinds.count("gnss_readmitted") == 2
    assert fig["error_30s_after_end_m"] <= 10.0


@pytest.fixture(scope="module")
def px4log_clean():
    """The px4log's case and its clean run's trace, monitor on (the glitch tests' reference, run once)."""
    from navfuse.bench.integrity import log_case
    from navfuse.bench.spoof import trace_online

    case = log_case(BUNDLED_PX4LOG)
    return case, trace_online(case.make_nav(True), case.ds.stream(), case.truth, case.ds.frame)


@pytest.mark.parametrize("glitch_s", [0.0, 1.6, 2.0])
def test_a_barometer_glitch_on_the_px4log_moves_nothing(glitch_s, px4log_clean):
    """One barometer sample (0 s: the first in the window only), or 1.6 s of them, reading 0 m (about 200 m below
    the vehicle) 30 s into the real px4log: left out by the barometer's gate, no spoof declared, the error within
    2x the clean run's (issue 25; before the gate: spoof declared, 174 fixes rejected, 1.7 km off)."""
    import dataclasses

    from navfuse.bench.spoof import trace_online, window_figures

    case, clean_trace = px4log_clean
    t0 = case.ds.stream_start()
    a, b = t0 + 30.0, t0 + 30.0 + max(glitch_s, 1e-3)

    def glitched(stream):
        hit = 0
        for r in stream:
            if isinstance(r, BaroSample) and a <= r.t < b + (0.2 if glitch_s == 0.0 and hit == 0 else 0.0):
                hit += 1
                r = dataclasses.replace(r, alt_m=0.0, pressure_pa=None)
            yield r

    nav = case.make_nav(True)
    bad = window_figures(trace_online(nav, glitched(case.ds.stream()), case.truth, case.ds.frame), a, b)
    clean = window_figures(clean_trace, a, b)
    kinds = [e["kind"] for e in nav.events]
    assert "spoof_confirmed" not in kinds and "baro_rejected" in kinds
    assert bad["max_error_after_end_m"] <= 2.0 * clean["max_error_after_end_m"]


def test_a_ulog_parse_that_reads_the_same_bytes_for_ever_is_stopped(tmp_path):
    """pyulog 1.3 can step back over a truncated message at a damaged file's end and read the same bytes for
    ever (found by tools/fuzz_readers.py: a 200 KB px4_sample_no_gps.ulg cut, 9 minutes without an end). The
    file pyulog reads through refuses to read more than 20 times its size; a healthy parse stays far below."""
    from navfuse.io.logs.ulog import _BoundedReads

    p = tmp_path / "x.bin"
    p.write_bytes(bytes(1000))
    with _BoundedReads(str(p)) as f, pytest.raises(OSError, match="does not progress"):
        for _ in range(100_000):  # what the loop does: seek back, read again
            f.seek(0)
            f.read(1000)
    with _BoundedReads(str(BUNDLED_ULOG)) as f:  # a whole healthy file, read once
        assert len(f.read()) == BUNDLED_ULOG.stat().st_size
