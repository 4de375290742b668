"""The GNSS's latency against the gyro: measured on a slalom with known latency, refused where it cannot be seen,
and taken out of the fixes in the Navigator (error against the scenario's truth)."""
import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scenario import FRAME, Wobble

from navfuse.fusion.config import GnssErrorConfig, NavigatorConfig
from navfuse.fusion.navigator import Navigator
from navfuse.geo import R_ENU_NED, euler_zyx_to_R, rot_z
from navfuse.gnss.latency import LatencyFit, accel_latency_fit, clocks_agree, latency_fit, parabola_offset, span_pairs
from navfuse.sim.scenario import iter_records
from navfuse.types import GnssFix

SPEED_MPS, SWAY_M, SWAY_RADPS = 12.0, 15.0, 2 * math.pi / 20.0


class Slalom(Wobble):
    """A car's slalom: ``p(t) = (12 t, 15 sin(2 pi t / 20), 100)`` ENU, level, heading along the velocity (so the
    course turns with the gyro), the IMU by central differences (:class:`Wobble`)."""

    def p(self, t):
        return np.array([SPEED_MPS * t, SWAY_M * math.sin(SWAY_RADPS * t), 100.0])

    def R(self, t):
        v_e, v_n = SPEED_MPS, SWAY_M * SWAY_RADPS * math.cos(SWAY_RADPS * t)
        return R_ENU_NED @ euler_zyx_to_R(0.0, 0.0, math.pi / 2 - math.atan2(v_n, v_e))


class Yawing(Slalom):
    """The slalom flown by a multirotor that yaws first and follows with its velocity: its heading leads its
    course by ``LEAD_S`` (the simulated Turku flight's 0.3 s). The fixes are on time; the gyro alone reads them
    late."""

    def R(self, t):
        return Slalom.R(self, t + LEAD_S)


LEAD_S = 0.3


class Crab(Slalom):
    """The slalom's track flown by a multirotor that yaws on its own (a full turn every 25 s): the heading says
    nothing of the course."""

    def R(self, t):
        return R_ENU_NED @ euler_zyx_to_R(0.0, 0.0, 2 * math.pi * t / 25.0)


def _late(recs, late_s):
    """The records with every fix stamped ``late_s`` later, in time order."""
    moved = [(r.t + late_s if isinstance(r, GnssFix) else r.t, i, r) for i, r in enumerate(recs)]
    out = []
    for t, _, r in sorted(moved, key=lambda x: (x[0], x[1])):
        out.append(dataclasses.replace(r, t=t) if isinstance(r, GnssFix) else r)
    return out


def _yaw_and_fixes(sc, late_s, gnss_hz=5, sigma_m=0.5, duration_s=120.0, seed=1):
    """The gyro's true yaw about up at 200 Hz, and fixes (positions, velocities) stamped ``late_s`` late."""
    rng = np.random.default_rng(seed)
    t_imu = np.arange(0.0, duration_s, 0.005)
    psi = np.unwrap([math.atan2(*(sc.R(t)[:, 0][[1, 0]])) for t in t_imu])
    t_true = np.arange(1.0, duration_s - 1.0, 1.0 / gnss_hz)
    p = np.array([sc.p(t) for t in t_true]) + rng.normal(0.0, sigma_m, (len(t_true), 3))
    v = np.array([sc.velocity_n(t) for t in t_true]) + rng.normal(0.0, 0.1, (len(t_true), 3))
    return t_imu, psi, t_true + late_s, p, v


@pytest.mark.parametrize("late_s", [0.0, 0.15, 0.4, -0.1])
@pytest.mark.parametrize("positions", [True, False])
def test_the_latency_of_a_slalom_is_read_within_its_standard_error(late_s, positions):
    # The course from the positions of a 5 cm receiver at 1 Hz (KITTI's), or from the velocities of a 0.5 m one
    # at 5 Hz (0.1 m/s): the track's own courses are only as good as the positions over their spacing.
    t_imu, psi, t_fix, p, v = _yaw_and_fixes(Slalom(), late_s, *((1, 0.05) if positions else (5, 0.5)))
    fit = latency_fit(t_fix, p if positions else v, t_imu, psi, positions, 1.5, 2.0)
    assert fit is not None and fit.explained > 0.9
    assert abs(fit.latency_s - late_s) <= 3.0 * fit.se_s + 0.005
    assert fit.se_s < 0.05  # a 15 m slalom at 12 m/s times its fixes to a few hundredths of a second


@pytest.mark.parametrize("late_s", [0.0, 0.3])
def test_the_accelerometer_times_the_velocity_not_the_heading(late_s):
    # The level slalom's horizontal specific force integrates to its velocity (plus a constant, and a bias the
    # fit takes out). Against it the fixes are read late by what they are, whether the heading leads the course
    # or not; the gyro reads the lead as well.
    for sc, lead_s in ((Slalom(), 0.0), (Yawing(), LEAD_S)):
        t_imu, psi, t_fix, p, v = _yaw_and_fixes(sc, late_s)
        f_int = np.array([sc.velocity_n(t)[:2] for t in t_imu]) + 0.05 * t_imu[:, None]  # a 0.05 m/s^2 bias
        accel = accel_latency_fit(t_fix, v, t_imu, f_int, False, 1.5, 2.0)
        gyro = latency_fit(t_fix, v, t_imu, psi, False, 1.5, 2.0)
        assert accel is not None and accel.explained > 0.9 and accel.se_s < 0.05
        assert abs(accel.latency_s - late_s) <= 3.0 * accel.se_s + 0.005
        assert abs(gyro.latency_s - late_s - lead_s) <= 3.0 * gyro.se_s + 0.005
        assert clocks_agree(gyro, accel, 0.9, 0.1) == (lead_s == 0.0)


def test_the_grid_costed_in_blocks_is_the_grid_costed_at_once(monkeypatch):
    # The grid's costs are taken in blocks of GRID_CELLS latencies x pairs (bounded memory at any fix rate):
    # each latency's cost is its own, so blocks of one latency, of a few or all at once give the same fits, to the bit.
    import navfuse.gnss.latency as L

    t_imu, psi, t_fix, p, v = _yaw_and_fixes(Slalom(), 0.15)
    f_int = np.array([Slalom().velocity_n(t)[:2] for t in t_imu])
    fits = []
    for cells in (10 ** 9, 7 * 500, 1):
        monkeypatch.setattr(L, "GRID_CELLS", cells)
        fits.append((latency_fit(t_fix, v, t_imu, psi, False, 1.5, 2.0),
                     accel_latency_fit(t_fix, v, t_imu, f_int, False, 1.5, 2.0)))
    assert fits[0][0] is not None and fits[0][1] is not None
    assert fits[1] == fits[0] and fits[2] == fits[0]


def _fit(d, se=0.01, explained=0.99):
    return LatencyFit(d, se, 100, 0.1, explained)


def test_the_clocks_agree_within_the_tolerance_and_their_errors():
    assert clocks_agree(_fit(0.2), _fit(0.15), 0.9, 0.1)  # KITTI's accelerometer, 0.05 s behind its gyro
    assert not clocks_agree(_fit(0.36), _fit(-0.01), 0.9, 0.1)  # the Turku multirotor's course behind its yaw
    assert clocks_agree(_fit(0.36), _fit(0.0, se=0.2), 0.9, 0.1)  # an accelerometer that cannot tell...
    assert not clocks_agree(_fit(0.36), _fit(0.0, se=math.inf), 0.9, 0.1)  # ...or has no error at all
    assert not clocks_agree(_fit(0.2), _fit(0.2, explained=0.5), 0.9, 0.1)  # nor one that does not explain
    assert not clocks_agree(_fit(0.2), None, 0.9, 0.1)


def test_a_straight_drive_shows_no_latency():
    class Straight(Slalom):
        def p(self, t):
            return np.array([SPEED_MPS * t, 0.0, 100.0])

        def R(self, t):
            return R_ENU_NED @ euler_zyx_to_R(0.0, 0.0, math.pi / 2)

    t_imu, psi, t_fix, p, _ = _yaw_and_fixes(Straight(), 0.3, 1, 0.05)
    fit = latency_fit(t_fix, p, t_imu, psi, True, 1.5, 2.0)
    assert fit is None or abs(fit.latency_s) < 3.0 * fit.se_s or fit.explained < 0.9


@pytest.mark.parametrize("westward", [False, True])
def test_a_heading_that_is_not_the_course_is_refused(westward):
    # westward: the course crosses +-pi at every sway, which must not count as turning
    t_imu, psi, t_fix, _, v = _yaw_and_fixes(Crab(), 0.3)
    fit = latency_fit(t_fix, -v if westward else v, t_imu, psi, False, 1.5, 2.0)
    assert fit is None or fit.explained < 0.5


@settings(max_examples=50, deadline=None)
@given(st.floats(-0.5, 0.5), st.floats(0.1, 100.0), st.floats(-10.0, 10.0))
def test_the_parabolas_vertex_is_found(vertex, curvature, floor):
    c = [floor + curvature * (x - vertex) ** 2 for x in (-1.0, 0.0, 1.0)]
    assert parabola_offset(*c, 0.01) == pytest.approx(vertex * 0.01, abs=1e-9)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(0.01, 2.5), min_size=2, max_size=60))
def test_a_span_pair_is_the_first_a_second_on_with_no_gap_between(steps):
    t = np.concatenate([[0.0], np.cumsum(steps)])
    i, j = span_pairs(t, 1.5, 1.0)
    for a, b in zip(i, j):
        first = next((k for k in range(a + 1, len(t)) if t[k] >= t[a] + 1.0 - 1e-9), None)
        assert b == max(first, a + 1)
        assert all(0 < t[k + 1] - t[k] <= 1.5 for k in range(a, b))
    # every sample with such a partner has one
    starts = {int(a) for a in i}
    for a in range(len(t) - 1):
        first = next((k for k in range(a + 1, len(t)) if t[k] >= t[a] + 1.0 - 1e-9), None)
        if first is not None and all(0 < t[k + 1] - t[k] <= 1.5 for k in range(a, first)):
            assert a in starts


def test_turned_east_by_a_right_angle_is_north():
    # the sense the correction turns a velocity by (counter-clockwise seen from above)
    assert rot_z(math.pi / 2) @ np.array([3.0, 0.0, -1.0]) == pytest.approx([0.0, 3.0, -1.0], abs=1e-12)


def _navigate(recs, sc, latency: bool, apply: bool = True):
    """``(errors after 60 s, 2-D NEES after 60 s, latency events)`` of the Navigator against the truth; the
    noise record's figures at the end in the last event's ``at_end``."""
    nav = Navigator(NavigatorConfig(gnss_error=GnssErrorConfig(latency=latency, latency_apply=apply)), frame=FRAME)
    err, nees = [], []
    for r in recs:
        for sol in nav.step(r):
            if sol.t >= 60.0 and int(round(sol.t * 200)) % 20 == 7:
                e = (sol.p_enu - sc.p(sol.t))[:2]
                err.append(float(np.hypot(*e)))
                nees.append(float(e @ np.linalg.solve(sol.covariance[3:5, 3:5], e)))
    nav.finish()
    events = [dict(e) for e in nav.events if e["kind"] == "gnss_latency_measured"]
    if events:
        events[-1]["at_end"] = nav.noise_fit
    return np.array(err), np.array(nees), events


@pytest.fixture(scope="module")
def slalom():
    sc = Slalom(seed=5)
    return list(iter_records(sc, sc, 120.0, 200, 5, 0.5, frame=FRAME, seed=5)), sc


@pytest.fixture(scope="module")
def late_slalom(slalom):
    """The slalom's fixes 0.3 s late, and the Navigator's run on them without the latency fit (``_navigate``)."""
    recs, sc = slalom
    late = _late(recs, 0.3)
    return late, _navigate(late, sc, False)


def test_the_navigator_takes_a_late_receivers_latency_out(slalom, late_slalom):
    sc = slalom[1]
    late, (err_off, nees_off, none) = late_slalom
    err_on, nees_on, events = _navigate(late, sc, True)
    # The first fits are refused: the accelerometer, rotated to ENU by an attitude the late fixes pull, reads them
    # near on time at first (gnss_latency's module doc); the gyro's reading counts once the two clocks agree.
    assert not none and events and events[-1]["gnss_latency_taken_out"]
    fit = events[-1]
    assert abs(fit["gnss_latency_s"] - 0.3) <= 3.0 * fit["gnss_latency_se_s"] + 0.005
    # Uncorrected the estimate follows the fixes 0.3 s behind: 3.6 m off at 12 m/s, claiming about 0.2 m.
    assert np.sqrt(np.mean(err_off ** 2)) > 2.0 and np.mean(nees_off < 9.21) < 0.5
    # Corrected it is within the receiver's 0.5 m white noise, and its 99 % ellipse holds the truth.
    assert np.sqrt(np.mean(err_on ** 2)) < 0.5 and np.mean(nees_on < 9.21) > 0.9


def test_a_receiver_on_time_is_left_alone(slalom):
    recs, sc = slalom
    err, _, events = _navigate(recs, sc, True)
    assert not events
    assert np.sqrt(np.mean(err ** 2)) < 0.5


def test_a_heading_that_leads_the_course_is_not_taken_for_latency():
    # The Turku failure (gnss_latency's module doc): the gyro reads the heading's lead as a late receiver, the
    # accelerometer reads the fixes on time; the fixes are left alone, and the event says why.
    sc = Yawing(seed=5)
    recs = list(iter_records(sc, sc, 120.0, 200, 5, 0.5, frame=FRAME, seed=5))
    err_on, _, events = _navigate(recs, sc, True)
    err_off, _, _ = _navigate(recs, sc, False)
    assert events and "lags the heading" in events[0]["detail"]
    assert not any(e["gnss_latency_counted"] for e in events)
    # Read through the estimator's attitude, whose tilt trails the slalom's manoeuvre by a few mrad, the
    # accelerometer reads on-time fixes about 0.1 s early (0.00 s through the true attitude: 4 mrad in quadrature
    # with a 1.5 m/s^2 lateral acceleration at 0.31 rad/s is a 0.1 s shift); the gyro reads the lead.
    end = events[-1]["at_end"]
    assert abs(end["gnss_latency_s"] - LEAD_S) < 0.05 and abs(end["gnss_latency_accel_s"]) < 0.15
    assert end["gnss_latency_s"] - end["gnss_latency_accel_s"] > LEAD_S
    np.testing.assert_array_equal(err_on, err_off)


def test_without_latency_apply_the_latency_is_reported_and_the_fixes_left(slalom, late_slalom):
    sc = slalom[1]
    late, (err_off, _, _) = late_slalom
    err_default, _, events = _navigate(late, sc, True, apply=False)
    counted = [e for e in events if e["gnss_latency_counted"]]
    assert counted and "not taken out" in counted[0]["detail"] and not counted[0]["gnss_latency_taken_out"]
    assert abs(events[-1]["gnss_latency_s"] - 0.3) <= 3.0 * events[-1]["gnss_latency_se_s"] + 0.005
    np.testing.assert_array_equal(err_default, err_off)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 3.0), st.floats(-1e3, 1e3)), min_size=1, max_size=300),
       st.floats(0.5, 20.0))
def test_the_sample_rows_keep_what_a_deque_would(steps, window_s):
    """The latency's sample store (one array, rows dropped from the front, the room doubled or reused when full)
    holds exactly the rows a deque appended and popped at the same times would."""
    from collections import deque

    from navfuse.fusion.gnss_latency import SampleRows

    rows, model, t = SampleRows(3, capacity=4), deque(), 0.0
    for dt, x in steps:
        t += dt + 1e-3
        row = (t, x, -x)
        rows.append(row)
        model.append(row)
        rows.drop_before(t - window_s)
        while model[0][0] < t - window_s:
            model.popleft()
        assert len(rows) == len(model)
    assert np.array_equal(rows.rows, np.array(model))
