"""The IMU noise fitted to the data: known answers for the pure estimators, and the lock-out they end on a real log."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from navfuse.fusion.noise_fit import sample_densities, scaled
from navfuse.stats import fit_variance_scale
from navfuse.fusion.imu import imu_grade
from navfuse.fusion.propagation import SampleDifferences


def test_sample_densities_of_white_noise():
    """White samples of std s at rate 1/dt have density s sqrt(dt) (the data-sheet conversion)."""
    rng = np.random.default_rng(3)
    dt, s_a, s_g = 0.01, 0.05, 0.002
    t = np.arange(20000) * dt
    a = rng.normal(0, s_a, (len(t), 3)) + [0, 0, -9.8]
    g = rng.normal(0, s_g, (len(t), 3))
    da, dg = sample_densities(t, a, g)
    assert da == pytest.approx(s_a * math.sqrt(dt), rel=0.05)
    assert dg == pytest.approx(s_g * math.sqrt(dt), rel=0.05)


def test_sample_differences_density():
    """Holding each of white samples (std s) over dt misses by (dx dt/2): density s sqrt(dt / 2)."""
    rng = np.random.default_rng(4)
    d = SampleDifferences()
    dt, s = 0.1, 0.3
    for i in range(5000):
        d.add(i * dt, rng.normal(0, s, 3), rng.normal(0, s / 10, 3))
    qa, qg = d.densities()
    assert qa == pytest.approx(s * math.sqrt(dt / 2), rel=0.05)
    assert qg == pytest.approx(s / 10 * math.sqrt(dt / 2), rel=0.05)


@settings(max_examples=15, deadline=None)
@given(k_true=st.floats(20.0, 3000.0), seed=st.integers(0, 1000))
def test_fit_variance_scale_recovers_the_scale(k_true, seed):
    """Innovations drawn from A + k B + R: the fitted k is the true one (500 samples: within 25 %) where k B is
    at least the rest of S (below that k hardly moves S, and is not identifiable from 500 samples)."""
    rng = np.random.default_rng(seed)
    samples = []
    for _ in range(500):
        A = np.diag(rng.uniform(0.01, 0.1, 2))
        B = np.diag(rng.uniform(0.5, 2.0, 2)) * 1e-2
        R = np.eye(2) * 0.09
        S = A + k_true * B + R
        samples.append((rng.multivariate_normal(np.zeros(2), S), A, B, R))
    k = fit_variance_scale(samples, 2, 1e4)
    assert k == pytest.approx(k_true, rel=0.25)


def test_fit_variance_scale_never_below_one_and_bounded():
    A, B, R = np.eye(2) * 0.01, np.eye(2) * 0.01, np.eye(2) * 0.01
    assert fit_variance_scale([(np.zeros(2), A, B, R)] * 10) == 1.0
    assert fit_variance_scale([(np.full(2, 1e6), A, B, R)] * 10, k_max=100.0) == 100.0
    assert fit_variance_scale([]) == 1.0


def test_scaled_scales_every_variance():
    n = imu_grade("consumer")
    m = scaled(n, 4.0)
    assert m.accel_noise_mps2_rthz == pytest.approx(2 * n.accel_noise_mps2_rthz)
    assert m.gyro_bias_rw_radps2_rthz == pytest.approx(2 * n.gyro_bias_rw_radps2_rthz)
    assert m.accel_bias_prior_mps2 == n.accel_bias_prior_mps2
