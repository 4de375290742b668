"""Report metrics: hand-computed cases, and ATE equal to evo's on the same TUM files."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from navfuse.geo import euler_zyx_to_R
from navfuse.report import metrics as m


def test_hand_computed_errors():
    ref = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]])
    est = ref + np.array([[3.0, 4, 0], [0, 0, 2], [0, 0, 0], [6, 8, 1]])
    e_h, e_v = m.split_errors(est, ref)
    np.testing.assert_allclose(e_h, [5, 0, 0, 10])
    np.testing.assert_allclose(e_v, [0, 2, 0, 1])
    s = m.percentile_summary(e_h)
    assert s["rmse"] == pytest.approx(np.sqrt((25 + 100) / 4)) and s["max"] == 10 and s["cep50"] == pytest.approx(2.5)
    assert m.ate_rmse(est, ref) == pytest.approx(np.sqrt((25 + 4 + 0 + 101) / 4))


def test_rpe_and_drift_curve():
    t = np.arange(0.0, 10.0, 1.0)
    ref = np.stack([t, np.zeros(10), np.zeros(10)], axis=1)
    est = ref + np.stack([0.1 * t, np.zeros(10), np.zeros(10)], axis=1)  # 0.1 m/s drift
    np.testing.assert_allclose(m.rpe_translation(t, est, ref, 2.0), 0.2)
    age = m.time_since_last_fix(t, [0.0, 5.0])
    np.testing.assert_allclose(age, [0, 1, 2, 3, 4, 0, 1, 2, 3, 4])
    curve = m.error_vs_time_since_fix(t, np.abs(age) * 0.5, [0.0, 5.0], edges_s=(0, 1, 2, 5))
    assert [c["max"] for c in curve] == [0.0, 0.5, 2.0]


def test_nees_coverage_of_an_honest_and_a_dishonest_covariance():
    rng = np.random.default_rng(0)
    P = np.diag([1.0, 4.0, 9.0])
    err = rng.multivariate_normal(np.zeros(3), P, 20000)
    covs = np.tile(P, (len(err), 1, 1))
    v = m.nees(err, covs)
    assert np.mean(v) == pytest.approx(3.0, rel=0.03)
    assert m.nees_coverage(v, 0.99) == pytest.approx(0.99, abs=0.003)
    assert m.nees_coverage(m.nees(err, covs / 4.0), 0.99) < 0.8  # overconfident by 2x in sigma


@settings(max_examples=20, deadline=None)
@given(st.floats(-3, 3), st.floats(-1, 1), st.floats(-1, 1), st.floats(-50, 50))
def test_umeyama_recovers_a_rigid_motion(y, p, r, tx):
    rng = np.random.default_rng(1)
    src = rng.normal(0, 10, (50, 3))
    R = euler_zyx_to_R(r, p, y)
    dst = src @ R.T + [tx, 2.0, -3.0]
    R2, t2, s2 = m.umeyama(src, dst)
    np.testing.assert_allclose(R2, R, atol=1e-9)
    assert m.ate_rmse(src, dst, align="se3") < 1e-9


def test_ate_equals_evo(tmp_path):
    evo_file = pytest.importorskip("evo.tools.file_interface", reason="evo (dev extra) is the oracle")
    from evo.core import metrics as evo_metrics
    from evo.core import sync

    rng = np.random.default_rng(2)
    t = np.arange(0, 60, 0.1)
    ref = np.stack([10 * np.cos(t / 10), 10 * np.sin(t / 10), 0.1 * t], axis=1)
    est = ref + rng.normal(0, 0.3, ref.shape) + [1.0, -0.5, 0.2]
    m.write_tum(tmp_path / "ref.tum", t, ref)
    m.write_tum(tmp_path / "est.tum", t, est)
    traj_ref = evo_file.read_tum_trajectory_file(str(tmp_path / "ref.tum"))
    traj_est = evo_file.read_tum_trajectory_file(str(tmp_path / "est.tum"))
    traj_ref, traj_est = sync.associate_trajectories(traj_ref, traj_est)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((traj_ref, traj_est))
    assert m.ate_rmse(est, ref) == pytest.approx(ape.get_statistic(evo_metrics.StatisticsType.rmse), abs=1e-6)
    traj_est.align(traj_ref)
    ape.process_data((traj_ref, traj_est))
    assert m.ate_rmse(est, ref, align="se3") == pytest.approx(ape.get_statistic(evo_metrics.StatisticsType.rmse),
                                                             abs=1e-6)


def test_integrity_figures_by_hand():
    from navfuse.report.metrics import integrity_figures

    windows = [{"spec": "ramp", "start_t": 10.0, "end_t": 20.0}]
    events = [{"t": 5.0, "kind": "spoof_suspected"}, {"t": 12.5, "kind": "spoof_suspected"},
              {"t": 13.0, "kind": "spoof_confirmed"}, {"t": 25.0, "kind": "spoof_suspected"},
              {"t": 40.0, "kind": "spoof_confirmed"}]
    t = np.arange(0.0, 50.0, 0.5)
    e = np.where((t >= 10) & (t < 23), 20.0, 1.0)  # back under 5 m at 23 s, and it stays
    f = integrity_figures(windows, events, t, e, recover_m=5.0, hold_s=5.0, grace_s=10.0)
    w = f["windows"][0]
    assert w["suspected_after_s"] == 2.5 and w["confirmed_after_s"] == 3.0
    assert w["recovered_after_end_s"] == 3.0
    assert f["false_alarms"] == 2 and f["false_alarm_times"] == [5.0, 40.0]  # 25 s is inside the grace
    never = integrity_figures(windows, [], t, np.full_like(t, 20.0))
    assert never["windows"][0]["confirmed_after_s"] is None and never["windows"][0]["recovered_after_end_s"] is None


def test_fix_figures_by_hand():
    from navfuse.report.metrics import fix_figures

    f = fix_figures(np.array([1, 0, 1, 1]), np.array([1.0, np.nan, 3.0, 2.0]))
    assert f["availability"] == 0.75 and f["fixes"] == 3
    assert f["h_err_median_m"] == 2.0 and f["h_err_max_m"] == 3.0


def test_rpe_per_distance_by_hand():
    from navfuse.report.metrics import rpe_per_distance

    ref = np.stack([np.arange(0.0, 500.0, 10.0), np.zeros(50)], axis=1)  # straight east, 10 m steps
    est = ref * [1.01, 0.0]  # 1 % scale error: 1 m per 100 m
    e = rpe_per_distance(est, ref, 100.0)
    assert len(e) == 40 and np.allclose(e, 1.0)
    assert np.allclose(rpe_per_distance(ref + 7.0, ref, 100.0), 0.0)  # a constant offset is not relative error


def test_nis_summary_of_chi_square_samples():
    from navfuse.report.metrics import nis_summary

    rng = np.random.default_rng(0)
    x = rng.chisquare(3, 20000)
    s = nis_summary(x, 3)
    assert abs(s["mean"] - 3.0) < 0.05 and abs(s["within"] - 0.95) < 0.01
    assert nis_summary(x * 4, 3)["within"] < 0.6  # an overconfident filter


@settings(max_examples=50, deadline=None)
@given(yaw0=st.floats(-3.0, 3.0), rate=st.floats(-0.5, 0.5), err_deg=st.floats(-170, 170))
def test_yaw_error_is_wrapped_and_interpolated_across_180(yaw0, rate, err_deg):
    """A reference turning through +-180 deg, sampled at 10 Hz and wrapped; an estimate off it by a constant
    ``err_deg`` sampled in between: the error is that constant everywhere (no sweep through 0 at the wrap)."""
    t_ref = np.arange(0.0, 20.0, 0.1)
    yaw_ref = np.angle(np.exp(1j * (yaw0 + rate * t_ref)))
    t = np.arange(0.05, 19.9, 0.1)
    yaw = np.angle(np.exp(1j * (yaw0 + rate * t + np.radians(err_deg))))
    e = m.yaw_errors_deg(t, yaw, t_ref, yaw_ref)
    assert np.allclose(e, err_deg, atol=1e-6)
    assert np.isnan(m.yaw_errors_deg(np.array([25.0]), np.array([0.0]), t_ref, yaw_ref)).all()
