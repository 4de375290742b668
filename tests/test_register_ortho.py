"""Direct registration: the closed-form photometric solve and the whole method on known homographies."""
from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from navfuse.bench.register import bench_images, make_trial, photometric_change
from navfuse.register.ortho import (
    RegisterConfig,
    apply_photometric,
    conditional_medians,
    corner_error,
    histogram_median,
    isotonic_l1,
    joint_histogram,
    register,
    solve_photometric,
)


def _l1_cost(hist: np.ndarray, phi: np.ndarray) -> float:
    """Sum over pixels of |T - phi(level)|, T at its bin centre."""
    centres = (np.arange(hist.shape[1]) + 0.5) / hist.shape[1]
    return float(sum(hist[a] @ np.abs(centres - phi[a]) for a in range(hist.shape[0])))


@settings(max_examples=30, deadline=None)
@given(st.lists(st.integers(0, 6), min_size=12 * 4, max_size=12 * 4))
def test_isotonic_l1_matches_a_brute_force_monotone_fit(counts):
    """PAVA with weighted medians = the best monotone lookup over all candidates (4 levels, 12 T bins)."""
    hist = np.array(counts, float).reshape(4, 12)
    hist[:, 0] += 1  # no empty level
    phi = isotonic_l1(hist)
    assert np.all(np.diff(phi) >= -1e-12)
    # The L1 optimum over bin-centred data lies at bin centres (medians of discrete data) or between
    # two; every monotone choice of centres is enumerated.
    centres = (np.arange(12) + 0.5) / 12
    best = min(_l1_cost(hist, np.array(c)) for c in itertools.combinations_with_replacement(centres, 4))
    assert _l1_cost(hist, _snap(hist, phi)) <= best + 1e-9


def _snap(hist, phi):
    """The L1 cost of a histogram is flat between the data values around a median: evaluate at bin centres."""
    centres = (np.arange(hist.shape[1]) + 0.5) / hist.shape[1]
    return np.array([centres[np.argmin(np.abs(centres - p))] for p in phi])


def test_conditional_median_is_the_per_level_median():
    rng = np.random.default_rng(0)
    i_vals = rng.uniform(0, 1, 20000)
    t_vals = np.clip(i_vals ** 2.5 + rng.normal(0, 0.02, i_vals.shape), 0, 0.999)
    hist = joint_histogram(i_vals, t_vals, 16, 1024)
    med, n = conditional_medians(hist)
    for a in (0, 5, 15):
        sel = (np.clip((i_vals * 16).astype(int), 0, 15) == a)
        assert med[a] == pytest.approx(np.median(t_vals[sel]), abs=2e-3)
        assert n[a] == sel.sum()
    assert histogram_median(np.array([0, 0, 4, 0.0])) == pytest.approx(0.625)


def test_photometric_solve_recovers_non_linear_maps():
    rng = np.random.default_rng(1)
    i_vals = rng.uniform(0, 1, 50000)
    for kind in ("gamma", "sigmoid", "affine"):
        t_true = photometric_change(i_vals, kind)
        t_vals = np.clip(t_true + rng.normal(0, 0.01, i_vals.shape), 0, 0.9999)
        phi = solve_photometric(i_vals, t_vals, "monotone")
        err = apply_photometric(phi, i_vals) - t_true
        assert np.percentile(np.abs(err), 95) < 0.03, kind
    affine = solve_photometric(i_vals, 0.6 * i_vals + 0.25, "affine")
    assert apply_photometric(affine, np.array([0.5]))[0] == pytest.approx(0.55, abs=1e-9)


@pytest.fixture(scope="module")
def base():
    return bench_images()["swellendam"]


@pytest.mark.parametrize("kind,sigma", [("gamma", 8), ("sigmoid", 16), ("none", 24), ("affine", 4)])
def test_registration_recovers_known_homographies(base, kind, sigma):
    rng = np.random.default_rng(sigma)
    for _ in range(2):
        T, I, H_true, H0 = make_trial(base, sigma, kind, rng)
        assert corner_error(H0, H_true, 512, 512) > 1.0
        r = register(T, I, H0)
        assert r.converged
        assert corner_error(r.H, H_true, 512, 512) < 0.1
        assert r.overlap > 0.9 and r.residual_scale < 0.03


def test_l1_model_beats_the_l2_gain_bias_model_under_a_strong_tone_curve(base):
    """A non-monotone-in-gain change (an S-curve then a gamma): affine photometry cannot follow it."""
    rng = np.random.default_rng(7)
    errs = {"navfuse": [], "gain_bias": []}
    for _ in range(3):
        T, I, H_true, H0 = make_trial(base, 6, "sigmoid", rng)
        I = np.power(I, 3.0).astype(np.float32)
        errs["navfuse"].append(corner_error(register(T, I, H0).H, H_true, 512, 512))
        gb = register(T, I, H0, cfg=RegisterConfig(photometric="affine", norm="l2"))
        errs["gain_bias"].append(corner_error(gb.H, H_true, 512, 512))
    assert np.mean(errs["navfuse"]) < 0.1
    assert np.mean(errs["navfuse"]) < np.mean(errs["gain_bias"])


def test_masks_and_hopeless_input_are_handled(base):
    rng = np.random.default_rng(3)
    T, I, H_true, H0 = make_trial(base, 4, "gamma", rng)
    mask = np.ones(T.shape, bool)
    mask[:, :200] = False  # a third of the template unusable (e.g. water, glare)
    r = register(T, I, H0, template_mask=mask)
    assert corner_error(r.H, H_true, 512, 512) < 0.15
    flat = np.full_like(I, 0.5)
    r = register(T, flat, H0)  # no texture in the map: no crash, no confident answer
    assert not r.converged or r.reason


def test_the_huber_polish_reaches_ecc_accuracy_under_gaussian_noise(base):
    """No photometric change, Gaussian noise: the L1 pyramid alone is ~1.3x ECC's corner error (64 % efficiency,
    50 000 pixels); the full-resolution Huber polish brings it within 10 % of ECC's (L2 on every pixel)."""
    from navfuse.bench.register import run_ecc

    rng = np.random.default_rng(11)
    errs = {"polish": [], "no_polish": [], "ecc": []}
    for _ in range(6):
        T, I, H_true, H0 = make_trial(base, 8, "none", rng)
        errs["polish"].append(corner_error(register(T, I, H0).H, H_true, 512, 512))
        errs["no_polish"].append(corner_error(register(T, I, H0, cfg=RegisterConfig(polish_pixels=0, tol_px=2e-3)).H,
                                              H_true, 512, 512))
        errs["ecc"].append(corner_error(run_ecc(T, I, H0), H_true, 512, 512))
    m = {k: float(np.mean(v)) for k, v in errs.items()}
    assert max(errs["ecc"]) < 0.1, m  # ECC converged in every trial: a fair reference
    assert m["polish"] <= 1.1 * m["ecc"] and m["no_polish"] > 1.15 * m["ecc"], m


def test_a_true_match_is_a_stable_minimum_and_a_wrong_place_is_not():
    """restart_spread (the ortho front end's basin test): restarted 6 px off, a true registration comes back
    to within a few hundredths of a pixel; the same test from a place 40 px off the truth wanders. The restarts
    share the registration's pyramids, and a registration on pyramids used before is the one on fresh ones, to
    the bit."""
    from navfuse.register.ortho import Pyramids, register_pyramids, restart_spread

    base = bench_images()["swellendam"]
    T, I, H_true, H0 = make_trial(base, 2.0, "gamma", np.random.default_rng(3))
    reg = register(T, I, H0)
    assert corner_error(reg.H, H_true, T.shape[1], T.shape[0]) < 0.2
    pyr = Pyramids(T, I)
    assert restart_spread(pyr, reg.H, 6.0) < 0.1
    wrong = np.array([[1, 0, 40.0], [0, 1, -25.0], [0, 0, 1]]) @ reg.H
    assert restart_spread(pyr, wrong, 6.0, tol_px=0.5) > 0.5
    assert np.array_equal(register_pyramids(pyr, H0).H, reg.H)
