"""A receiver whose error is known: fixes on a circle with a Gauss-Markov shared error and white noise.

The shared error's walk (:mod:`navfuse.gnss.walk`) is tested and measured on
these: ``e = b + w`` per axis, ``b`` Gauss-Markov of variance ``sigma_b^2``
(stationary from the first fix: ``b_0 ~ N(0, sigma_b^2)``, then
``b_k = phi b_{k-1} + sqrt(1 - phi^2) sigma_b n_k``, ``phi = exp(-dt / tau)``),
``w`` white of ``white_m``; the velocity is the truth's plus white ``vel_sigma``.
:func:`white_receiver` draws ``w`` alone, Gaussian or with outliers.
"""
from __future__ import annotations

import math

import numpy as np


def circle_receiver(duration_s: float = 240.0, hz: float = 5.0, sigma_b: float = 2.0, tau_s: float = 60.0,
                    white_m: float = 0.3, vel_sigma: float = 0.05, seed: int = 0) -> tuple:
    """``(t, p_en, v_en)`` of a receiver on a 60 m circle at 6 m/s (module doc), ``p_en`` and ``v_en`` (n, 2)."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, 1.0 / hz)
    rate_radps = 0.1
    p = 60.0 * np.c_[np.cos(rate_radps * t), np.sin(rate_radps * t)]
    v = 6.0 * np.c_[-np.sin(rate_radps * t), np.cos(rate_radps * t)]
    b = np.zeros((len(t), 2))
    b[0] = rng.normal(0.0, sigma_b, 2)
    phi = math.exp(-1.0 / (hz * tau_s))
    for k in range(1, len(t)):
        b[k] = phi * b[k - 1] + rng.normal(0.0, sigma_b * math.sqrt(1.0 - phi * phi), 2)
    return t, p + b + rng.normal(0.0, white_m, p.shape), v + rng.normal(0.0, vel_sigma, v.shape)


def white_receiver(white_m: float, seed: int, outliers: bool = False) -> tuple:
    """``(t, p_en, v_en)`` of :func:`circle_receiver` with no shared error and white noise of ``white_m`` per
    axis drawn from ``seed + 1``: Gaussian, or (``outliers``) with 5 % of fixes four times as far off, scaled
    back to ``white_m``'s variance."""
    t, p, v = circle_receiver(sigma_b=0.0, white_m=0.0, seed=seed)
    g = np.random.default_rng(seed + 1)
    noise = g.normal(0.0, 1.0, p.shape)
    if outliers:
        noise *= np.where(g.random(p.shape) < 0.05, 4.0, 1.0) / math.sqrt(0.95 + 0.05 * 16.0)
    return t, p + white_m * noise, v
