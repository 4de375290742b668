"""The magnetometer: the World Magnetic Model, the heading's maths, the start from stillness, the gate."""
import math

import gtsam
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scenario import FRAME, circle_records

from navfuse.fusion.config import NavigatorConfig
from navfuse.fusion.magnetic import earth_field, heading_rad, yaw_jacobian, yaw_of
from navfuse.fusion.navigator import Navigator
from navfuse.fusion.mag_aid import _mean_angle
from navfuse.geo import R_enu_frd_from_euler, euler_zyx_to_R, rot_axis, rot_z
from navfuse.types import ImuSample, MagSample
from navfuse.gnss.attacks import apply_attacks, parse_spec


def test_wmm_known_values():
    """NOAA's calculator (WMM2020, 2024.2, Zurich, sea level): declination +3.4 deg, inclination 63.5 deg,
    48 300 nT; WMM2015 at Purdue in mid-2015: declination -4.1 deg, inclination 68 deg."""
    d, i, f, model = earth_field(47.3977, 8.5456, 0.0, 2024.2)
    assert model == "WMM_2020" and math.degrees(d) == pytest.approx(3.43, abs=0.1)
    assert math.degrees(i) == pytest.approx(63.5, abs=0.3) and f == pytest.approx(48300, rel=0.01)
    d, i, _, model = earth_field(40.466, -86.970, 200.0, 2015.44)
    assert model == "WMM_2015v2" and math.degrees(d) == pytest.approx(-4.1, abs=0.2)
    assert math.degrees(i) == pytest.approx(68.2, abs=0.3)


angles = st.floats(-1.2, 1.2)


@settings(max_examples=50, deadline=None)
@given(roll=angles, pitch=angles, yaw=st.floats(-3.1, 3.1), dec=st.floats(-0.4, 0.4), inc=st.floats(-1.3, 1.3))
def test_heading_of_a_field_in_the_body_frame_is_the_yaw(roll, pitch, yaw, dec, inc):
    m_ned = np.array([math.cos(inc) * math.cos(dec), math.cos(inc) * math.sin(dec), math.sin(inc)])
    m_frd = euler_zyx_to_R(roll, pitch, yaw).T @ m_ned
    err = heading_rad(m_frd, roll, pitch, dec) - yaw
    assert abs(math.atan2(math.sin(err), math.cos(err))) < 1e-9


@settings(max_examples=30, deadline=None)
@given(roll=angles, pitch=angles, yaw=st.floats(-3.1, 3.1))
def test_yaw_jacobian_matches_differences(roll, pitch, yaw):
    R = R_enu_frd_from_euler(roll, pitch, yaw)
    assert yaw_of(R) == pytest.approx(yaw, abs=1e-9)
    J = yaw_jacobian(R)
    for i in range(3):
        d = np.zeros(3)
        d[i] = 1e-6
        num = (yaw_of(R @ gtsam.Rot3.Expmap(d).matrix()) - yaw_of(R @ gtsam.Rot3.Expmap(-d).matrix())) / 2e-6
        assert J[i] == pytest.approx(num, abs=1e-5)


def _still_run(attacks=(), cfg=None, duration_s=60.0):
    """A still vehicle (yaw 57 deg) with GNSS and a 10 Hz magnetometer: first output time, yaw errors (deg)."""
    recs, sc = circle_records(duration_s=duration_s, imu_hz=100, static=True, mag_hz=10, seed=2)
    recs = list(apply_attacks(recs, [parse_spec(a) for a in attacks], t0=0.0))
    nav = Navigator(cfg or NavigatorConfig(), frame=FRAME)
    t_first, errs = None, []
    for r in recs:
        for sol in nav.step(r):
            t_first = sol.t if t_first is None else t_first
            if int(round(sol.t * 100)) % 10 == 0:
                d = yaw_of(sol.R_enu_body) - yaw_of(sc.pose(sol.t).rotation().matrix())
                errs.append((sol.t, math.degrees(math.atan2(math.sin(d), math.cos(d)))))
    nav.finish()
    return t_first, np.array(errs), nav


def test_still_start_from_the_magnetometer():
    """Still, so no motion to align on: the magnetometer's heading starts the estimator at once, the yaw held."""
    t_first, errs, nav = _still_run()
    assert t_first is not None and t_first <= 3.0
    assert any(e["kind"] == "initialised" and "_mag" in e["detail"] for e in nav.events)
    assert np.sqrt(np.mean(errs[:, 1] ** 2)) < 1.0


def test_a_disturbed_magnetometer_is_gated():
    """A 30 deg heading bias for 20 s: its step caught by the innovation gate and held as an offset until it
    ends (yaw error <= 5 deg); with the gate opened the Huber factor alone lets it pull the yaw further (the
    defect the gate answers)."""
    _, errs, nav = _still_run(["magbias:start=20,dur=20,deg=30"])
    assert np.abs(errs[:, 1]).max() <= 5.0
    offsets = [e for e in nav.events if e["kind"] == "mag_offset"]
    assert len(offsets) == 2 and "dropped" in offsets[1]["detail"]
    step = float(offsets[0]["detail"].split("stepped ")[1].split(" deg")[0])
    onset = float(offsets[0]["detail"].split(" deg at ")[1].split(" s")[0])
    assert abs(step - 30.0) <= 2.0  # the disturbance, measured over four headings
    assert 20.0 <= onset <= 21.0 and offsets[0]["t"] <= onset + 2.0 and 40.0 <= offsets[1]["t"] <= 41.5
    open_gate = NavigatorConfig()
    open_gate.mag.alpha = 1e-300
    _, errs_open, _ = _still_run(["magbias:start=20,dur=20,deg=30"], open_gate)
    assert np.abs(errs_open[:, 1]).max() > 10.0


def test_a_one_heading_glitch_is_a_transient_not_a_step():
    """One disturbed heading (0.5 s of a 30 deg bias between two 2 Hz headings): measured over the next
    four it is no step, so no offset is held and the headings are fused again."""
    _, errs, nav = _still_run(["magbias:start=20.2,dur=0.3,deg=30"])
    offsets = [e for e in nav.events if e["kind"] == "mag_offset"]
    assert len(offsets) == 1 and "transient" in offsets[0]["detail"]
    assert np.abs(errs[:, 1]).max() <= 2.0


@settings(max_examples=40, deadline=None)
@given(roll=angles, pitch=angles, yaw=st.floats(-3.1, 3.1), deg=st.floats(-60, 60))
def test_magbias_is_a_heading_bias_at_any_tilt(roll, pitch, yaw, deg):
    """The fault turns the field about the vertical the accelerometer senses: levelled with the true roll
    and pitch, the heading reads ``deg`` more at any attitude (a turn about the body's z would not, tilted
    in a field 68 deg steep)."""
    R_ned_frd = euler_zyx_to_R(roll, pitch, yaw)
    inc = math.radians(68.0)
    m_frd = R_ned_frd.T @ np.array([math.cos(inc), 0.0, math.sin(inc)])
    imu = [ImuSample(t=0.01 * k, accel_mps2=R_ned_frd.T @ np.array([0.0, 0.0, -9.81]), gyro_radps=np.zeros(3))
           for k in range(300)]
    recs = imu + [MagSample(t=3.0, field_frd=m_frd)]
    out = list(apply_attacks(recs, [parse_spec(f"magbias:start=0,dur=10,deg={deg}")], t0=0.0))[-1]
    err = heading_rad(out.field_frd, roll, pitch, 0.0) - yaw - math.radians(deg)
    assert abs(math.atan2(math.sin(err), math.cos(err))) < 1e-3


@given(axis=st.lists(st.floats(-1, 1), min_size=3, max_size=3).filter(lambda v: np.linalg.norm(v) > 0.1),
       a=st.floats(-3.1, 3.1))
def test_rot_axis_is_a_rotation_about_its_axis(axis, a):
    R = rot_axis(axis, a)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.linalg.det(R) == pytest.approx(1.0)
    assert np.allclose(R @ np.asarray(axis), axis, atol=1e-12)
    assert np.allclose(rot_axis([0, 0, 2.0], a), rot_z(a), atol=1e-12)


@given(c=st.floats(-3.1, 3.1), spread=st.floats(0.0, 0.5))
def test_mean_angle_across_the_wrap(c, spread):
    """The circular mean of angles symmetric about ``c`` is ``c``, also where they straddle +-pi."""
    got = _mean_angle([c - spread, c, c + spread])
    assert abs(math.atan2(math.sin(got - c), math.cos(got - c))) < 1e-9


def _turned_fields(R_list, c, seed, sigma=0.002):
    """Readings ``R^T m_earth + c + noise`` of the default frame's Earth field (gauss) at the rotations."""
    rng = np.random.default_rng(seed)
    m_earth = np.array([0.08, 0.21, -0.42])
    return np.array([R.T @ m_earth for R in R_list]) + c + rng.normal(0.0, sigma, (len(R_list), 3))


def _tumbling(n, seed):
    rng = np.random.default_rng(seed)
    return [euler_zyx_to_R(*rng.uniform([-0.6, -0.6, -np.pi], [0.6, 0.6, np.pi])) for _ in range(n)]


def test_the_hard_iron_fit_finds_the_offset_and_only_a_real_one():
    """Turns about every axis (roll and pitch within 35 deg, any yaw): the fit finds the offset, within its own
    3-sigma (NEES of chi-square(3) below 14.2, its 99.7 % point, in 19 of 20 runs), and calls an offset of 0
    insignificant (at most 1 of 20 at alpha 1e-3). Turns about the vertical only: an axis is unseen, no offset."""
    from navfuse.fusion.hard_iron import sphere_fit

    c = np.array([0.06, -0.04, 0.03])
    nees, false = [], 0
    for seed in range(20):
        R = _tumbling(300, seed)
        fit = sphere_fit(_turned_fields(R, c, seed))
        assert fit.observable == 3 and fit.significant
        e = fit.offset_frd - c
        nees.append(float(e @ np.linalg.solve(fit.cov, e)))
        assert abs(fit.radius - np.linalg.norm([0.08, 0.21, -0.42])) < 0.002
        false += sphere_fit(_turned_fields(R, np.zeros(3), seed + 100)).significant
    assert sum(n < 14.2 for n in nees) >= 19, nees
    assert false <= 1
    yaw_only = [rot_z(a) for a in np.linspace(-np.pi, np.pi, 300)]
    fit = sphere_fit(_turned_fields(yaw_only, c, 1))
    assert fit.observable == 2 and not fit.significant
    # A motor's current bends a tenth of the readings: rejected as outliers, the offset still found.
    R = _tumbling(300, 5)
    m = _turned_fields(R, c, 5)
    m[::10] *= 1.3
    fit = sphere_fit(m)
    assert fit.significant and np.linalg.norm(fit.offset_frd - c) < 0.003 and fit.n < 285


def test_a_hard_iron_offset_is_found_in_flight_and_the_headings_fit_again():
    """A vehicle turning about all three axes, a hard-iron offset of a fifth of the field on its magnetometer.
    Uncorrected, the yaw is some 30 deg off and many headings fail the gate; with the fit on, the offset is
    found (within its 3-sigma, chi-square(3)), the estimate restarts at the corrected heading, and after 60 s
    the headings pass and the yaw is within 3 deg RMS."""
    from scenario import wobble_records

    c = np.array([0.07, -0.06, 0.04])
    recs, sc = wobble_records(90.0, imu_hz=100)
    recs = [MagSample(r.t, r.field_frd + c, r.source) if isinstance(r, MagSample) else r for r in recs]
    out = {}
    for on in (False, True):
        cfg = NavigatorConfig()
        cfg.mag.hard_iron = on
        nav = Navigator(cfg, frame=FRAME)
        yaw_err = []
        for r in recs:
            for sol in nav.step(r):
                if sol.t > 60.0 and int(round(sol.t * 100)) % 50 == 0:
                    d = yaw_of(sol.R_enu_body) - yaw_of(sc.pose(sol.t).rotation().matrix())
                    yaw_err.append(math.degrees(math.atan2(math.sin(d), math.cos(d))))
        nav.finish()
        found = [e for e in nav.events if e["kind"] == "mag_hard_iron" and "read less it" in e["detail"]]
        t_cal = found[0]["t"] if found else 0.0
        nis = [n for t, src, n, _, _ in nav.innovations if src == "mag" and t > max(t_cal, 60.0)]
        out[on] = (found, np.array(nis), np.sqrt(np.mean(np.square(yaw_err))), nav)
    found, nis, yaw_rms, nav = out[True]
    assert len(found) == 1 and found[0]["t"] < 60.0
    e = nav._mag.hard_iron_frd - c
    assert float(e @ np.linalg.solve(nav._mag.hard_iron_cov, e)) < 14.16, e
    assert any(x["kind"] == "smoother_reset" and "corrected heading" in x["detail"] for x in nav.events)
    assert np.mean(nis < 10.83) > 0.95 and yaw_rms < 3.0, (np.mean(nis < 10.83), yaw_rms)
    assert not out[False][0] and np.mean(out[False][1] < 10.83) < 0.9 and out[False][2] > 10.0, out[False][1:3]


@pytest.mark.parametrize("stamp", [1.3332088881895668e13, float("nan"), -5.0, 1.0e8])
def test_a_damaged_or_boot_clock_time_stamp_is_no_date(stamp):
    """The declination's date comes from the receiver's time only where it can be one (a damaged DataFlash log's
    GPS time read as the year 424447 and crashed the replay); otherwise the model's own epoch, said so."""
    from navfuse.fusion.config import MagConfig
    from navfuse.fusion.mag_aid import MagAid
    from navfuse.types import GnssFix

    text = MagAid(MagConfig()).place(GnssFix(stamp, 46.0, 8.0, 400.0, None, 1.0, 1.0, 3, 10, gps_time_s=stamp))
    assert "the log gives no date" in text
    dated = MagAid(MagConfig()).place(GnssFix(5.0, 46.0, 8.0, 400.0, None, 1.0, 1.0, 3, 10, gps_time_s=1.7e9))
    assert "2023.87" in dated
