"""The true variance peak of a simulated sensor (EMVA 1288's saturation capacity), from its known parameters.

The simulator (ptc.simulate.capture) draws e- = Poisson(expected), clips them at the full well, then adds
read noise. For each pixel the mean and variance of min(Poisson(λ), c) are exact sums of the Poisson
distribution function (E[min] = λ·F(c−1) + c·(1 − F(c)), E[min²] = λ²·F(c−2) + λ·F(c−1) + c²·(1 − F(c))),
so the sensor's pooled temporal variance at an illumination is exact over its own fixed pattern, with no
model of the estimator's. The truth is the pixels' mean signal (above their dark) where that variance
peaks, in e-; the clip point (the full well) is a different figure. Valid where the well fills before the
ADC clips (full well < (white − black)·K); an ADC clip after the read noise is not modelled here.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.stats import poisson


def clipped_poisson_moments(expected_e: np.ndarray, full_well_e: float) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel, the exact mean and variance of min(Poisson(expected), full well), e- and e-²."""
    c = float(full_well_e)
    f0, f1, f2 = (poisson.cdf(c - k, expected_e) for k in (0, 1, 2))
    mean = expected_e * f1 + c * (1.0 - f0)
    second = expected_e ** 2 * f2 + expected_e * f1 + c * c * (1.0 - f0)
    return mean, second - mean * mean


def variance_peak_e(light_e: np.ndarray, dark_e: np.ndarray, full_well_e: float) -> tuple[float, float]:
    """(illumination scale t at the peak, mean signal above dark there, e-) for pixels whose expected charge
    is t·``light_e`` + ``dark_e``: t maximizes the pixels' mean temporal variance (read noise adds a constant
    and does not move it)."""
    light, dark = np.ravel(light_e), np.ravel(dark_e)
    scale = full_well_e / float(np.mean(light))

    def pooled(t: float) -> tuple[float, float]:
        mean, var = clipped_poisson_moments(t * light + dark, full_well_e)
        return float(np.mean(mean) - np.mean(dark)), float(np.mean(var))

    found = minimize_scalar(lambda t: -pooled(t)[1], bounds=(0.8 * scale, 1.05 * scale), method="bounded",
                            options={"xatol": 1e-7 * scale})
    return float(found.x), pooled(float(found.x))[0]
