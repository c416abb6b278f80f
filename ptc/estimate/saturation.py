"""The variance peak of a photon-transfer series near saturation, located between the levels.

EMVA 1288's saturation capacity is the mean signal where the temporal variance peaks. Picked on the
measured levels it is limited by their spacing: 12 levels from 2 % to 110 % of the full well put the peak
between the levels at 90 % and 100 %, and the level at 90 % gave 6330 e- for a variance peak at 6706 e-
(−5.6 %). Here the levels around the peak are modelled and the peak is the model's continuous maximum.

The model of one level (signal above dark, DN): its pixels' unclipped means are μ·(1 + w·z), z standard
normal (w: the relative spread of the pixels' distance to the clip — PRNU and the full well's own
spread), μ = the unclipped mean the illumination predicts (the response measured below saturation). Each
pixel's signal before the clip is normal with variance κ·a·m + (b − f) (a, b: the photon-transfer fit's
slope and intercept, κ the response's variance factor, 1 on a linear sensor) and is clipped at c; f of the
intercept's variance is added after the clip (read noise after a full-well clip: f = b; an ADC clip: f = 0).
The mean and variance of a clipped normal are closed forms (:func:`clipped_normal_moments`), averaged over
z by Gauss–Hermite quadrature. (c, w, f) are fitted by weighted least squares to the levels' means and
variances; the peak is the maximum over μ of the modelled variance, the figure the modelled mean there.

Standard error: delta method over (c, w, f) (their covariance from the fit, scaled by χ²/dof on misfit) and
over the slope a (refitted at a ± its error), the weights of the means and variances from the model: the
temporal noise of the mean and of the pooled variance and the pixel-to-pixel spread of both (a finite set
of pixels), the predicted μ's own error from the response fit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SaturationParameters:
    """Thresholds of the variance-peak model, recorded in the result.

    model : locate the variance peak with the clipped-normal model (False: the level grid's pick).
    levels_below : levels below the grid's variance peak that enter the model fit.
    levels_past_collapse : levels past the first collapsed level that enter the model fit.
    quadrature_nodes : Gauss–Hermite nodes for the pixels' spread.
    max_relative_stderr : a model peak whose standard error exceeds this fraction of the figure is not used
        (the grid's pick is reported instead, flagged).
    """

    model: bool = True
    levels_below: int = 1
    levels_past_collapse: int = 1
    quadrature_nodes: int = 40
    max_relative_stderr: float = 0.05


@dataclass(frozen=True)
class LevelData:
    """The levels the model is fitted to (DN above dark, DN²): measured mean and its variance, pooled
    temporal variance, predicted unclipped mean and its variance, response variance factor κ, pixels and
    frames per level."""

    mean_dn: np.ndarray
    mean_var_dn4: np.ndarray
    variance_dn2: np.ndarray
    unclipped_dn: np.ndarray
    unclipped_var_dn2: np.ndarray
    kappa: np.ndarray
    n_pixels: np.ndarray
    n_frames: np.ndarray


@dataclass(frozen=True)
class VariancePeak:
    """The fitted model and its peak: clip c (DN), spread w, floor f (DN²) with covariance; the unclipped
    mean, the mean (DN) and the variance (DN²) at the peak; the peak mean's standard error (DN, without the
    gain); χ², degrees of freedom, whether the misfit scaling was applied."""

    clip_dn: float
    spread: float
    floor_dn2: float
    cov: np.ndarray
    peak_unclipped_dn: float
    peak_mean_dn: float
    peak_mean_se_dn: float
    peak_variance_dn2: float
    chi2: float
    dof: int
    misfit: bool

    def to_dict(self) -> dict:
        return {"model": "clipped normal, pixel spread w, floor f after the clip", "clip_dn": self.clip_dn,
                "spread": self.spread, "floor_dn2": self.floor_dn2, "covariance": np.asarray(self.cov).tolist(),
                "peak_unclipped_dn": self.peak_unclipped_dn, "peak_mean_dn": self.peak_mean_dn,
                "peak_mean_stderr_dn": self.peak_mean_se_dn, "peak_variance_dn2": self.peak_variance_dn2,
                "chi2": self.chi2, "dof": self.dof, "model_misfit": self.misfit}


def clipped_normal_moments(m: np.ndarray, s: np.ndarray, c: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean and variance of min(X, c), X ~ N(m, s²) (closed forms, any shapes that broadcast)."""
    from scipy.special import ndtr

    alpha = (c - m) / s
    phi = np.exp(-0.5 * alpha * alpha) / math.sqrt(2.0 * math.pi)
    below = ndtr(alpha)
    mean = m * below - s * phi + c * (1.0 - below)
    second = (m * m + s * s) * below - (2.0 * m * s + s * s * alpha) * phi + c * c * (1.0 - below)
    return mean, np.maximum(second - mean * mean, 0.0)


def quadrature(nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss–Hermite nodes and weights (summing to 1) for the expectation over a standard normal."""
    z, w = np.polynomial.hermite_e.hermegauss(nodes)
    return z, w / w.sum()


def pixel_moments(unclipped_dn: np.ndarray, kappa: np.ndarray, theta: np.ndarray, a: float, b: float,
                  nodes: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, ...]:
    """Per level, over the pixels (quadrature): mean and variance of the pixels' means, mean and variance of
    the pixels' temporal variances, and the mean of the squared temporal variances."""
    c, w, f = theta
    z, weight = nodes
    m = unclipped_dn[:, None] * (1.0 + w * z[None, :])
    s = np.sqrt(np.maximum(kappa[:, None] * a * m + max(b - f, 0.0), 1e-12))
    mean, var = clipped_normal_moments(m, s, c)
    var = var + f
    mean_avg, var_avg = mean @ weight, var @ weight
    return (mean_avg, (mean * mean) @ weight - mean_avg ** 2, var_avg, (var * var) @ weight - var_avg ** 2,
            (var * var) @ weight)


def level_model(unclipped_dn: np.ndarray, kappa: np.ndarray, theta: np.ndarray, a: float, b: float,
                nodes: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Modelled mean (DN) and pooled temporal variance (DN²) of levels with these unclipped means."""
    mean, _, var, _, _ = pixel_moments(unclipped_dn, kappa, theta, a, b, nodes)
    return mean, var


def _residuals(theta: np.ndarray, data: LevelData, a: float, b: float, nodes) -> np.ndarray:
    """Normalized residuals of the levels' means and variances under the model (weights from the model)."""
    mean, mean_spread, var, var_spread, var_sq = pixel_moments(data.unclipped_dn, data.kappa, theta, a, b, nodes)
    eps = 1e-4 * max(abs(theta[0]), 1.0)
    slope = (level_model(data.unclipped_dn + eps, data.kappa, theta, a, b, nodes)[0]
             - level_model(data.unclipped_dn - eps, data.kappa, theta, a, b, nodes)[0]) / (2.0 * eps)
    n, frames = data.n_pixels, data.n_frames
    mean_se2 = data.mean_var_dn4 + mean_spread / n + slope ** 2 * data.unclipped_var_dn2
    var_se2 = (2.0 * var_sq / np.maximum(frames - 1, 1) + var_spread) / n
    floor = 1e-12 * max(float(np.max(var)), 1.0) ** 2
    return np.concatenate([(data.mean_dn - mean) / np.sqrt(mean_se2), (data.variance_dn2 - var) / np.sqrt(var_se2 + floor)])


def fit_levels(data: LevelData, a: float, b: float, params: SaturationParameters, misfit_sigma: float,
               start: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, float, int, bool]:
    """(c, w, f) by weighted least squares; their covariance (scaled on misfit), χ², dof, misfit.

    Raises ValueError when the fit does not converge or its covariance is singular."""
    from scipy.optimize import least_squares

    from ptc.estimate.fit import misfit_scale

    nodes = quadrature(params.quadrature_nodes)
    top = float(np.max(data.mean_dn))
    x0 = start if start is not None else np.array([top, 0.01, 0.5 * max(b, 0.0)])
    upper_floor = 2.0 * max(b, 0.0) + 1.0
    x0 = np.clip(x0, [0.5 * top, 1e-5, 0.0], [2.0 * top, 0.5, upper_floor])
    fit = least_squares(_residuals, x0, args=(data, a, b, nodes), bounds=([0.5 * top, 1e-6, 0.0], [2.0 * top, 0.5, upper_floor]),
                        x_scale=np.array([max(0.001 * top, 1e-3), 0.001, 0.1 * upper_floor]), method="trf")
    if not fit.success:
        raise ValueError(f"the saturation model did not converge ({fit.message})")
    jac = fit.jac
    active = fit.active_mask != 0  # a parameter at its bound (the floor at 0 or at the intercept): held fixed
    cov = np.zeros((3, 3))
    free = ~active
    normal = jac[:, free].T @ jac[:, free]
    if np.linalg.cond(normal) > 1e14:
        raise ValueError("the saturation model is not constrained by these levels")
    chi2 = float(np.sum(fit.fun ** 2))
    dof = int(fit.fun.size - np.count_nonzero(free))
    scale = misfit_scale(chi2, dof, misfit_sigma)
    cov[np.ix_(free, free)] = np.linalg.inv(normal) * scale
    return fit.x, cov, chi2, dof, scale > 1.0


def peak_of(theta: np.ndarray, a: float, b: float, kappa: float, bounds: tuple[float, float],
            nodes) -> tuple[float, float, float]:
    """The unclipped mean where the modelled variance peaks, and the mean and variance there.

    Raises ValueError when the maximum lies at an end of ``bounds`` (no peak between the levels)."""
    from scipy.optimize import minimize_scalar

    def minus_variance(mu: float) -> float:
        return -float(level_model(np.array([mu]), np.array([kappa]), theta, a, b, nodes)[1][0])

    lo, hi = bounds
    found = minimize_scalar(minus_variance, bounds=(lo, hi), method="bounded",
                            options={"xatol": 1e-7 * hi})
    mu = float(found.x)
    if not lo + 1e-4 * (hi - lo) < mu < hi - 1e-4 * (hi - lo):
        raise ValueError("the modelled variance has no peak between the levels")
    mean, var = level_model(np.array([mu]), np.array([kappa]), theta, a, b, nodes)
    return mu, float(mean[0]), float(var[0])


def variance_peak(data: LevelData, a: float, a_var: float, b: float, params: SaturationParameters,
                  misfit_sigma: float) -> VariancePeak:
    """The model fitted to ``data`` and its variance peak with the peak mean's standard error (module doc).

    Raises ValueError when the levels cannot constrain the model or the model has no peak between them."""
    nodes = quadrature(params.quadrature_nodes)
    theta, cov, chi2, dof, misfit = fit_levels(data, a, b, params, misfit_sigma)
    kappa = float(np.interp(theta[0], data.unclipped_dn, data.kappa))
    bounds = (float(np.min(data.unclipped_dn)), float(np.max(data.unclipped_dn)))
    mu, mean, var = peak_of(theta, a, b, kappa, bounds, nodes)

    def peak_mean(t: np.ndarray, slope: float = a) -> float:
        return peak_of(t, slope, b, kappa, bounds, nodes)[1]

    grad = np.zeros(3)
    for i in range(3):
        h = math.sqrt(cov[i, i]) if cov[i, i] > 0 else 0.0
        if h == 0.0:
            continue
        h = min(h, 0.1 * max(abs(theta[i]), 1e-6)) if i != 2 else h
        up, down = theta.copy(), theta.copy()
        up[i] += h
        down[i] -= h
        grad[i] = (peak_mean(up) - peak_mean(down)) / (2.0 * h)
    variance = float(grad @ cov @ grad)
    if a_var > 0:
        h = math.sqrt(a_var)
        ends = [peak_mean(fit_levels(data, a + s * h, b, params, misfit_sigma, theta)[0], a + s * h) for s in (1, -1)]
        variance += ((ends[0] - ends[1]) / 2.0) ** 2
    return VariancePeak(float(theta[0]), float(theta[1]), float(theta[2]), cov, mu, mean, math.sqrt(variance),
                        var, chi2, dof, misfit)
