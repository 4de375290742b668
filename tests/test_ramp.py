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


def test_a_shared_error_that_wanders_slowly_tells_the_slope_better_than_independent_fixes():
    """A receiver whose 0.3 m error is all shared, Gauss-Markov over 60 s (the SITL tlog's, 0 % white), 5 s of 5 Hz
    fixes. With no carry-off the slope's NIS with the measured split stays a chi-square's or under (mean <= 2, none
    over the gate: the floor is no optimist under its own model); a 0.5 m/s carry-off against a 0.09 m/s velocity
    sigma stands over the gate in most draws, where fixes taken as independent at the ends keep it under."""
    import math

    rng = np.random.default_rng(5)
    t, sig, tau = np.arange(0.0, 5.0, 0.2), 0.3, 60.0
    rho = math.exp(-0.2 / tau)
    var, P_v = [sig**2] * len(t), np.eye(2) * 0.09**2
    quiet, split, whole = [], [], []
    for _ in range(300):
        e = np.empty((len(t), 2))
        e[0] = rng.normal(0.0, sig, 2)
        for k in range(1, len(t)):
            e[k] = rho * e[k - 1] + rng.normal(0.0, sig * math.sqrt(1 - rho**2), 2)
        quiet.append(fit_ramp(t, list(e), var, np.zeros((2, 2)), 0.0, tau).nis_rate)
        ramp = list(e + np.outer(t, [0.5 / math.sqrt(2)] * 2))
        split.append(fit_ramp(t, ramp, var, P_v, 0.0, tau).nis_rate)
        whole.append(fit_ramp(t, ramp, var, P_v).nis_rate)
    assert np.mean(quiet) <= 2.0 and max(quiet) < GATE
    assert np.median(split) > GATE > np.median(whole)
    # measured all white, the floor is the two independent fixes' as before
    line = [np.array([0.5 * ti, 0.0]) for ti in t]
    assert fit_ramp(t, line, var, P_v, 1.0, tau).P_rate[0, 0] == fit_ramp(t, line, var, P_v).P_rate[0, 0]
