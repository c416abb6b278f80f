"""Illumination that changes from frame to frame, globally (drift) or by row band (rolling-shutter flicker).

A rolling shutter exposes the rows one after another; under mains-powered light (100/120 Hz) each frame
sees bands of brighter and darker rows, placed differently in every frame. Each pixel's temporal variance
then holds μ²·Var(band factor of its row), which a global per-frame factor cannot remove: on the shared
ZWO ASI120MC-S flats the row-wise frame-to-frame ratios run from 0.75 to 1.33 and a global pair
difference gives a gain 150× too low.

Per frame *i*, row *y* and CFA column phase *p* the mean of the row's pixels r_i(y, p) is kept (an
(N, H, period) array, O(N·H) memory). For the pixels of one CFA channel (width W per row, P in all):

* global drift: the variance of the frame means, v_f, is what the frames' illumination adds to every
  pixel's temporal variance (plus the noise of a mean of P pixels): s² = (s²_pooled − v_f)·P/(P − 1);
* row bands: the variance of each row's mean over the frames, averaged over the rows, v_r, holds the row
  factor's variance (and the noise of a mean of W pixels): s² = (s²_pooled − v_r)·W/(W − 1). It removes the
  global drift too, and any row-wise temporal noise of the sensor with it (documented where used).

The row factor multiplies the light of every pixel of the row, so a pixel's share is (μ − black)²·Var(f):
averaged over the row that is the row mean's (m − black)²·Var(f) times 1 + (spatial variance of the row's
light)/(its mean light)², the PRNU (and colour) spread along the row. That factor, from the per-pixel mean
image, multiplies each row's variance before it is subtracted (:func:`row_spread_factors`); without it a
1 % PRNU under 5 % row flicker left 0.5 % of the variance in (a gain 3–4 σ low).

Detection: without row bands v_r − v_f is the noise of W-pixel means beyond that of P-pixel means,
s²_pooled·(1/W − 1/P), with standard error ≈ (s²_pooled/W)·√(2/((N − 1)·H)); the excess in units of that
error is ``z``, and row bands are named (``row_flicker``) when z exceeds ``detect_sigma``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RowFlickerParameters:
    """Thresholds of the row-band flicker test, recorded in the result.

    detect_sigma : row bands are detected (and corrected) when the row means' variance exceeds what
        pixel noise explains by this many standard errors.
    correct : remove the row-band variance when detected (False: only report it).
    """

    detect_sigma: float = 5.0
    correct: bool = True


@dataclass(frozen=True)
class RowBands:
    """What the row-band test found for one channel of one step.

    z : excess of the row means' variance over pixel noise, in standard errors.
    amplitude_percent : rms relative row-band factor beyond the global drift (√(excess)/μ), %.
    ratio_min, ratio_max : extreme row-wise ratios of a frame's row mean to that row's mean over frames.
    detected : z above ``detect_sigma``.
    """

    z: float
    amplitude_percent: float
    ratio_min: float
    ratio_max: float
    detected: bool

    def to_dict(self) -> dict:
        return {"z": self.z, "amplitude_percent": self.amplitude_percent, "ratio_min": self.ratio_min,
                "ratio_max": self.ratio_max, "detected": self.detected}


def frame_row_means(pixels: np.ndarray, period_cols: int) -> np.ndarray:
    """Mean of each row's pixels per CFA column phase, shape (rows, period_cols), float64."""
    rows, cols = pixels.shape
    usable = cols - cols % period_cols
    return pixels[:, :usable].reshape(rows, usable // period_cols, period_cols).mean(axis=1, dtype=np.float64)


def channel_rows(row_means: np.ndarray, positions: list[tuple[int, int]], period_rows: int) -> np.ndarray:
    """The row means (N frames × rows) of one channel's CFA positions, the positions' rows side by side."""
    return np.concatenate([row_means[:, r::period_rows, c] for r, c in positions], axis=1)


def row_spread_factors(mean_image: np.ndarray, positions: list[tuple[int, int]], period: tuple[int, int],
                       black_dn: float) -> np.ndarray:
    """Per row of one channel (in :func:`channel_rows` order): 1 + spatial variance / mean² of the row's
    light (temporal mean image − ``black_dn``), 1 where the row has no light."""
    factors = []
    for r, c in positions:
        light = mean_image[r::period[0], c::period[1]].astype(np.float64) - black_dn
        mean = light.mean(axis=1)
        spread = light.var(axis=1)
        factors.append(np.where(mean > 0, 1.0 + spread / np.where(mean > 0, mean, 1.0) ** 2, 1.0))
    return np.concatenate(factors)


def row_band_variance(rows: np.ndarray, factors: np.ndarray | None = None) -> tuple[float, float]:
    """Average over rows of the variance (ddof = 1) of a row's mean over the frames (each times its row's
    spread factor, when given), and the variance of the frame means (both DN²), from an (N frames × rows)
    array of row means of equal-width rows."""
    per_row = np.var(rows, axis=0, ddof=1)
    if factors is not None:
        per_row = per_row * factors
    return float(np.mean(per_row)), float(np.var(rows.mean(axis=1), ddof=1))


def assess_rows(rows: np.ndarray, pooled_dn2: float, width: int, n_pixels: int,
                params: RowFlickerParameters) -> RowBands:
    """The row-band test of the module for one channel: ``rows`` (N × rows), its pixels' pooled temporal
    variance (DN², drift included), the width of a row (pixels) and the channel's pixel count."""
    n_frames, n_rows = rows.shape
    row_var, frame_var = row_band_variance(rows)
    expected = pooled_dn2 * (1.0 / width - 1.0 / n_pixels)
    se = pooled_dn2 / width * math.sqrt(2.0 / max((n_frames - 1) * n_rows, 1))
    excess = row_var - frame_var - expected
    z = excess / se if se > 0 else 0.0
    level = float(np.mean(rows))
    ratios = rows / np.where(rows.mean(axis=0) == 0, 1.0, rows.mean(axis=0))
    amplitude = 100.0 * math.sqrt(max(excess, 0.0)) / level if level > 0 else math.nan
    return RowBands(float(z), amplitude, float(ratios.min()), float(ratios.max()), bool(z > params.detect_sigma))


def drift_free_variance(pooled_dn2: float, rows: np.ndarray, width: int, n_pixels: int,
                        by_rows: bool, factors: np.ndarray | None = None) -> tuple[float, float]:
    """The pooled temporal variance (DN²) with the illumination's part removed, by frame (global drift) or
    by row band (module doc; ``factors`` from :func:`row_spread_factors`); and the variance of the frame
    means beyond pixel noise (DN², the drift)."""
    row_var, frame_var = row_band_variance(rows, factors)
    if by_rows:
        variance = (pooled_dn2 - row_var) * width / (width - 1)
    else:
        variance = (pooled_dn2 - frame_var) * n_pixels / (n_pixels - 1)
    return variance, max(frame_var - variance / n_pixels, 0.0)
