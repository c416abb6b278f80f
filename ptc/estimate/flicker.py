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

from ptc.accumulate.burst import BurstStatistics
from ptc.accumulate.probe import LINE_SEGMENTS
from ptc.core.cfa import channel_positions


@dataclass(frozen=True)
class RowFlickerParameters:
    """Thresholds of the row-band flicker test, recorded in the result.

    detect_sigma : row bands are detected (and corrected) when the row means' variance exceeds what
        pixel noise explains by this many standard errors.
    correct : remove the row-band variance when detected (False: only report it).
    burst_lag_rows : a burst's test takes the covariance of rows this many plane rows apart
        (:func:`assess_burst_rows`): beyond the reach of a camera's noise filter (which correlates
        neighbouring rows), within a band (the shared ZWO flats keep 85 % of the variance at lag 3).
    """

    detect_sigma: float = 5.0
    correct: bool = True
    burst_lag_rows: int = 4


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


# --- the burst path: row bands from the probe's per-frame row sums -------------------------------------------
#
# Detection must not take a sensor's row noise (an offset per row, independent from row to row) for flicker:
# it uses the covariance of the relative deviations of rows a few rows apart, with each frame's global factor
# and vertical jitter removed (:func:`relative_deviations`, :func:`assess_burst_rows`). Pixel noise, white
# row noise and a noise filter's small kernel have none; flicker bands, which span many rows, keep most of
# their variance there.
#
# A static burst with bands is read again with each pixel regressed on its row's mean
# (:mod:`ptc.accumulate.rowbands`): subtracting signal²·Var(row factor) from the variance instead leaves each
# pixel's cross term 2·signal·cov(row factor, its noise), whose scatter (several times the shot variance
# under strong bands) the bins' one-sided outlier rejection turned into a bias (a gain 2–9 % high).


def relative_deviations(rows: np.ndarray, black_dn: float) -> np.ndarray:
    """(frames, rows) light of each frame's row relative to that row's mean over the frames, less 1, each
    frame's mean over the rows (its global factor) and its least-squares multiple of the rows' log-light
    gradient (a vertical sub-pixel jitter of the scene moves a row by that much) removed; rows without
    light left out (columns dropped)."""
    light = rows - black_dn
    mean = light.mean(axis=0)
    lit = mean > 0
    e = light[:, lit] / mean[lit] - 1.0
    e = e - e.mean(axis=1, keepdims=True)
    if e.shape[1] < 3:
        return e
    slope = np.gradient(np.log(mean[lit]))
    slope -= slope.mean()
    norm = float(slope @ slope)
    return e - np.outer(e @ slope / norm, slope) if norm > 0 else e


def assess_burst_rows(planes: list[np.ndarray], blacks: list[float], params: RowFlickerParameters) -> RowBands:
    """The burst's row-band test for one channel: ``planes`` are its CFA positions' (frames, plane rows)
    row means (DN), ``blacks`` their black levels. The statistic is the mean over pairs of plane rows
    ``params.burst_lag_rows`` apart of the sample covariance over frames of their relative deviations
    (:func:`relative_deviations`), in units of its standard error (the spread of the per-row covariances /
    √rows; under no bands they are uncorrelated with mean 0);
    ``amplitude_percent`` is its square root (the bands' rms, %)."""
    products, ratios = [], []
    for rows, black in zip(planes, blacks):
        e = relative_deviations(rows, black)
        lag = params.burst_lag_rows
        if e.shape[0] < 3 or e.shape[1] < lag + 2:
            continue
        products.append(np.sum(e[:, :-lag] * e[:, lag:], axis=0) / (e.shape[0] - 1))
        light = rows - black
        mean = light.mean(axis=0)
        ratios.append((light / np.where(mean > 0, mean, np.nan))[:, mean > 0])
    if not products:
        return RowBands(0.0, 0.0, math.nan, math.nan, False)
    p = np.concatenate(products)
    se = float(np.std(p, ddof=1)) / math.sqrt(p.size) if p.size > 1 else math.inf
    mean = float(np.mean(p))
    z = mean / se if se > 0 else 0.0
    every = np.concatenate([r.ravel() for r in ratios])
    return RowBands(float(z), 100.0 * math.sqrt(max(mean, 0.0)), float(np.min(every)), float(np.max(every)),
                    bool(z > params.detect_sigma))


@dataclass(frozen=True)
class BurstRowBands:
    """The row-band test of a burst: per channel its :class:`RowBands`; ``n_frames``: frames whose row
    sums the probe kept (the first ones)."""

    names: list[str]
    bands: list[RowBands]
    n_frames: int

    @property
    def detected(self) -> bool:
        return any(b.detected for b in self.bands)

    def record(self, corrected: bool) -> dict:
        """The ``inputs.row_flicker`` section (the same keys as the flat sets')."""
        return {"detected": self.detected, "corrected": corrected, "frames": self.n_frames,
                "steps": [{"label": "burst", "channel": n, **b.to_dict()} for n, b in zip(self.names, self.bands)]}

    def text(self) -> str:
        """One line naming what was found (for messages)."""
        found = [b for b in self.bands if b.detected]
        return (f"row bands varying from frame to frame (rolling-shutter flicker) in {len(found)} of {len(self.bands)} "
                f"channels (row-wise frame ratios {min(b.ratio_min for b in found):.3f}–"
                f"{max(b.ratio_max for b in found):.3f})")


def burst_row_bands(burst: BurstStatistics, params: RowFlickerParameters) -> BurstRowBands | None:
    """The row-band test of a burst from its probe's whole-row sums (None when the probe kept fewer than 3
    frames' rows, or none was taken)."""
    probe = burst.probe
    if probe is None or probe.row_sums.ndim != 3 or probe.row_sums.shape[0] < 3:
        return None
    info = burst.info
    cols = info.period[1]
    width = probe.segment_pixels[0] * LINE_SEGMENTS
    bands = []
    for positions in channel_positions(info):
        planes = [probe.row_sums[:, r * cols + c, :].astype(np.float64) / width for r, c in positions]
        blacks = [float(info.black_level_dn[r][c]) for r, c in positions]
        bands.append(assess_burst_rows(planes, blacks, params))
    return BurstRowBands(list(info.channel_names), bands, int(probe.row_sums.shape[0]))
