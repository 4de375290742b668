"""The carry-off fit (navfuse.gnss.ramp): a line through the episode's innovations, judged against the drift."""
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from navfuse.gnss.ramp import MIN_SPAN_S, fit_ramp
from navfuse.stats import chi2_threshold

GATE = chi2_threshold(2, 1e-4)


@settings(max_examples=60, deadline=None)
@given(a=st.tuples(st.floats(-100, 100), st.floats(-100, 100)), b=st.tuples(st.floats(-10, 10), st.floats(-10, 10)),
       n=st.integers(3, 50), dt=st.floats(0.1, 1.0), sig=st.floats(0.05, 3.0))
def test_a_line_without_noise_is_recovered_exactly(a, b, n, dt, sig):
    t = 100.0 + dt * np.arange(n)
    if t[-1] - t[0] < MIN_SPAN_S:
        assert fit_ramp(t, [np.zeros(2)] * n, [sig**2] * n, np.eye(2)) is None
        return
    a, b = np.array(a), np.array(b)
    nu = [a + b * (ti - t[0]) for ti in t]
    fit = fit_ramp(t, nu, [sig**2] * n, np.eye(2) * 0.01)
    assert np.allclose(fit.rate_enps, b, atol=1e-7)
    assert np.allclose(fit.at(t[0]), a, atol=1e-6) and np.allclose(fit.at(t[-1]), nu[-1], atol=1e-6)
    # equal weights: t_ref is the mean time, and the slope is known no better than from the two ends
    assert abs(fit.t_ref - t.mean()) < 1e-9
    assert fit.P_rate[0, 0] >= 2 * sig**2 / (t[-1] - t[0]) ** 2 - 1e-12


def test_a_rate_is_a_fault_only_against_a_dead_reckoning_that_cannot_drift_so_fast():
    """2 m/s over 4 s of 10 Hz fixes (0.3 m): beyond a velocity sigma of 0.1 m/s (NIS ~ 30), not beyond 1 m/s."""
    rng = np.random.default_rng(3)
    t = np.arange(0, 4.0, 0.1)
    nu = [np.array([2.0 * ti, 0.0]) + rng.normal(0, 0.3, 2) for ti in t]
    tight = fit_ramp(t, nu, [0.09] * len(t), np.eye(2) * 0.1**2)
    loose = fit_ramp(t, nu, [0.09] * len(t), np.eye(2) * 1.0**2)
    assert abs(tight.rate_enps[0] - 2.0) < 0.3 and abs(tight.rate_enps[1]) < 0.3
    assert tight.nis_rate > GATE > loose.nis_rate


def test_a_curved_error_widens_the_slope():
    """Residuals beyond the fixes' noise (a dead reckoning's quadratic error) scale the slope's variance up."""
    t = np.arange(0, 10.0, 0.1)
    line = fit_ramp(t, [np.array([ti, 0.0]) for ti in t], [0.01] * len(t), np.zeros((2, 2)))
    bent = fit_ramp(t, [np.array([ti + 0.5 * ti**2, 0.0]) for ti in t], [0.01] * len(t), np.zeros((2, 2)))
    assert bent.P_rate[0, 0] > 20 * line.P_rate[0, 0]  # 85x here: residuals of 3.7 m against 0.1 m of noise
