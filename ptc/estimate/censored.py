"""Clipped black: the moments of a censored (clipped) normal, and the latent mean and σ behind them.

When a camera subtracts black and clips at 0 (or clips at any code c), a pixel of latent mean μ and
temporal σ reads Y = max(round(X), c): the plain standard deviation of Y is 0.58 σ at μ = c. Given the
observed mean and variance of Y (e.g. a dark channel's mean of pixel means and mean of temporal
variances) the two moment equations are solved for (μ, σ), the method of moments for the censored
normal — rounding to whole steps of ``step`` DN included exactly (the probabilities of each code).
"""

from __future__ import annotations

import math

import numpy as np


def censored_moments(mu: float, sigma: float, clip_dn: float = 0.0, step_dn: float = 1.0) -> tuple[float, float]:
    """Mean and variance (DN, DN²) of max(step·round(X/step), clip) for X ~ N(μ, σ²)."""
    from scipy import special  # not at start-up: needed only where black is clipped

    sigma = max(sigma, 1e-9)
    top = max(mu + 12.0 * sigma, clip_dn + step_dn)
    codes = clip_dn + step_dn * np.arange(0, int(math.ceil((top - clip_dn) / step_dn)) + 2)
    upper = special.ndtr((codes + 0.5 * step_dn - mu) / sigma)
    p = np.diff(np.concatenate([[0.0], upper]))
    mean = float(np.dot(p, codes))
    return mean, float(np.dot(p, (codes - mean) ** 2))


def latent_normal(mean_dn: float, variance_dn2: float, clip_dn: float = 0.0,
                  step_dn: float = 1.0) -> tuple[float, float, float]:
    """(μ, σ, clipped share) of the normal whose censored moments are ``mean_dn`` and ``variance_dn2``."""
    def residual(theta):
        m, v = censored_moments(theta[0], math.exp(theta[1]), clip_dn, step_dn)
        return [(m - mean_dn) / math.sqrt(variance_dn2), (v - variance_dn2) / variance_dn2]

    from scipy import optimize, special  # 0.2–0.3 s of start-up, needed only where black is clipped

    start = [mean_dn, 0.5 * math.log(max(variance_dn2, 1e-12))]
    solution = optimize.least_squares(residual, start, xtol=1e-12, ftol=1e-12)
    mu, sigma = float(solution.x[0]), float(math.exp(solution.x[1]))
    return mu, sigma, float(special.ndtr((clip_dn + 0.5 * step_dn - mu) / sigma))


def latent_variance_slope(mean_dn: float, variance_dn2: float, clip_dn: float = 0.0, step_dn: float = 1.0) -> float:
    """d(σ²)/d(observed variance) at fixed observed mean: how an error of the observed variance carries
    into the latent one (numerical)."""
    h = 1e-4 * variance_dn2
    up = latent_normal(mean_dn, variance_dn2 + h, clip_dn, step_dn)[1] ** 2
    down = latent_normal(mean_dn, variance_dn2 - h, clip_dn, step_dn)[1] ** 2
    return (up - down) / (2.0 * h)
