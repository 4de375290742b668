"""Calibration: a known time shift and a known mounting are recovered; the real quadrotor agrees with itself."""
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from navfuse.fusion.calib import body_rates, log_so3, mounting_rotation, time_offset
from navfuse.geo import euler_zyx_to_R


@settings(max_examples=20, deadline=None)
@given(st.floats(-0.8, 0.8))
def test_time_offset_recovers_a_shift(shift):
    t = np.arange(0, 30, 0.01)
    x = np.sin(0.7 * t) + 0.5 * np.sin(2.3 * t + 1.0) + 0.2 * np.sin(5.1 * t)
    t_b = np.arange(2, 28, 0.1)
    x_b = np.interp(t_b - shift, t, x)  # b sees a's signal late by shift: a(t - shift) = b(t)
    lag, ncc = time_offset(t, x, t_b, x_b, max_lag_s=1.0)
    assert abs(lag - (-shift)) < 0.003 and ncc > 0.99


@settings(max_examples=20, deadline=None)
@given(st.floats(-3, 3), st.floats(-1.4, 1.4), st.floats(-3, 3))
def test_mounting_recovers_a_rotation(r, p, y):
    R_bs = euler_zyx_to_R(r, p, y)
    rng = np.random.default_rng(0)
    w_s = rng.normal(0, 1, (200, 3))
    w_b = w_s @ R_bs.T + rng.normal(0, 1e-3, (200, 3))
    np.testing.assert_allclose(mounting_rotation(w_s, w_b), R_bs, atol=1e-3)


def test_body_rates_of_a_constant_spin():
    t = np.arange(0, 2, 0.1)
    w = np.array([0.1, -0.2, 0.3])
    R = np.array([euler_zyx_to_R(0, 0, 0) @ _exp(w * tk) for tk in t])
    _, wb = body_rates(t, R)
    np.testing.assert_allclose(wb, np.tile(w, (len(t) - 1, 1)), atol=1e-9)
    np.testing.assert_allclose(log_so3(_exp(np.array([0, 0, np.pi - 1e-6]))), [0, 0, np.pi - 1e-6], atol=1e-6)


def _exp(v):
    from navfuse.fusion.ekf import exp_so3

    return exp_so3(v)


def test_quadrotor_bench(quad_dir):
    from navfuse.bench.quadrotor import run_quadrotor

    r = run_quadrotor(quad_dir / "h11_GT.csv", quad_dir / "h11_IMU_1.csv")
    assert 0.3 < r["time_offset_s"] < 0.5  # the data set's own note: about 0.4 s
    assert r["time_offset_difference_s"] <= 0.05
    assert r["navfuse"]["final_horizontal_error_m"] < r["ekf"]["final_horizontal_error_m"]
    assert r["navfuse"]["rmse_before_denial_m"] < 3.0  # 1.5 m GNSS noise, fused
