"""Spatially correlated temporal noise: in-camera raw noise reduction and "star eater" filters.

Sensor noise is independent from pixel to pixel. A filter that blends each pixel with its neighbours
correlates the temporal noise of same-colour neighbours and lowers its variance, which the photon
transfer method reads as a higher gain. From the pair-difference products of
:mod:`ptc.accumulate.probe` (the fixed pattern cancels in a difference of two frames):

    excess = ½·[(ρ_row(1) − ρ_row(far)) + (ρ_column(1) − ρ_column(far))]

ρ(lag) the correlation at a lag of same-colour pixels (per sampled block; the median over blocks). Variance common to many neighbours (row or
column offsets, illumination drift over a smooth scene) correlates the far lag as much as lag 1 and
cancels; a small-kernel filter correlates lag 1 only. For independent noise the excess is 0; its standard
error comes from the spread over the sampled blocks (at least the analytic 1/√products, which alone is
too small: :func:`pooled_median_stderr`) — the threshold (``min_excess`` and ``z``, both met) was
calibrated on clean simulated bursts (docs/camera-raws.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ptc.accumulate.probe import FAR_LAG, LAGS, ProbeRecord
from ptc.core.findings import Finding


@dataclass(frozen=True)
class CorrelationParameters:
    """Thresholds of the filtered-noise test (recorded in the result).

    min_excess : the neighbour-correlation excess must exceed this …
    z : … and this many of its standard errors.
    """

    min_excess: float = 0.02
    z: float = 6.0


@dataclass
class NeighbourCorrelation:
    """Per CFA position and over all: the excess neighbour correlation (dimensionless) and its standard error."""

    excess: list[float]
    stderr: list[float]
    combined: float
    combined_stderr: float


def neighbour_correlation(probe: ProbeRecord) -> NeighbourCorrelation | None:
    """The excess correlation of temporal noise between neighbouring same-colour pixels (None without pairs
    or without temporal noise).

    Computed per sampled block and position; a position's value is the median over its blocks (a
    frame that differs in a few blocks, e.g. a band without signal, does not pass for filtering), its
    standard error 1.2533 × the blocks' spread / √blocks (analytic, ≈ 1/√products, with one block).
    """
    sums, counts = probe.pair_sums, np.maximum(probe.pair_counts, 1)
    zero = LAGS.index("zero")
    if probe.n_pairs == 0 or not np.all(sums[:, :, zero] > 0):
        return None
    means = sums / counts
    rho = means / means[:, :, zero:zero + 1]
    block = 0.5 * sum(local_excess(rho[..., LAGS.index(f"{axis}_1")], rho[..., LAGS.index(f"{axis}_2")],
                                   rho[..., LAGS.index(f"{axis}_far")]) for axis in ("row", "column"))
    excess = np.median(block, axis=0)
    n_blocks = block.shape[0]
    # each ρ has variance ≈ 1/n for independent noise, nearly independent of each other; weights of the
    # lags in the excess: 1 (lag 1), (far − 1)/(far − 2) (lag 2), 1 − (far − 1)/(far − 2) (far lag)
    c = (FAR_LAG - 1) / (FAR_LAG - 2)
    weight = {"row_1": 1.0, "column_1": 1.0, "row_2": c * c, "column_2": c * c,
              "row_far": (1 - c) ** 2, "column_far": (1 - c) ** 2}
    analytic = 0.5 * np.sqrt(sum(w / counts[..., LAGS.index(k)].sum(axis=0) for k, w in weight.items()))
    if n_blocks >= MIN_BLOCKS_OWN_SPREAD:
        spread = MEDIAN_SE_FACTOR * np.std(block, axis=0, ddof=1) / math.sqrt(n_blocks)
    else:
        spread = np.full(block.shape[1], pooled_median_stderr(block))
    stderr = np.maximum(spread, analytic)
    combined = float(np.mean(excess))
    return NeighbourCorrelation(excess.tolist(), stderr.tolist(), combined,
                                float(math.sqrt(np.mean(stderr ** 2) / len(stderr))))


#: Blocks a CFA position needs for the standard error from its own blocks' spread.
MIN_BLOCKS_OWN_SPREAD = 8
#: Standard error of a median of n normal values over σ/√n, large n (√(π/2)).
MEDIAN_SE_FACTOR = 1.2533


def pooled_median_stderr(block: np.ndarray) -> float:
    """Standard error of a position's median over its few blocks (fewer than :data:`MIN_BLOCKS_OWN_SPREAD`:
    a frame under ~256 rows), from the spread of every block of every position about its position's mean
    (one block: the spread across positions). The analytic 1/√products alone is several times too small
    there: every difference shares the first frame, and the noise varies from pixel to pixel (dark shot
    noise over DSNU), so the products are far fewer independent ones than their count (96×96 px, 16
    frames: the excess spread 3.2× its analytic error over 30 seeds; a clean burst was flagged at 7.9 σ)."""
    n_blocks, n_positions = block.shape
    if n_blocks >= 2:
        residual = block - block.mean(axis=0)
        sd = math.sqrt(float(np.sum(residual ** 2)) / (n_blocks * n_positions - n_positions))
    else:
        sd = float(np.std(block[0], ddof=1)) if n_positions > 1 else 0.0
    return (MEDIAN_SE_FACTOR if n_blocks >= 3 else 1.0) * sd / math.sqrt(n_blocks)


def local_excess(rho_1: np.ndarray, rho_2: np.ndarray, rho_far: np.ndarray) -> np.ndarray:
    """The correlation at lag 1 beyond what a smooth pattern explains: ρ(1) − ρ(far) less the part that
    grows linearly with the lag, (far − 1)/(far − 2)·(ρ(2) − ρ(far)). A structure smooth over a few
    pixels (drift on a steep scene, what is left of it) falls off linearly with the lag and cancels; a
    3×3 filter correlates lag 1 and barely lag 2 (its kernels shifted by 2 share one column)."""
    return (rho_1 - rho_far) - (FAR_LAG - 1) / (FAR_LAG - 2) * (rho_2 - rho_far)


def filtered_finding(correlation: NeighbourCorrelation | None, params: CorrelationParameters) -> Finding | None:
    """``noise_filtered`` when the combined excess is above both thresholds, else None."""
    if correlation is None:
        return None
    value, se = correlation.combined, correlation.combined_stderr
    if value < params.min_excess or value < params.z * se:
        return None
    return Finding("noise_filtered",
                   f"temporal noise of neighbouring same-colour pixels is correlated (excess {value:.3f} ± {se:.3f} "
                   f"over lag {FAR_LAG}): the raw is noise-filtered; gain and read noise are not sensor figures",
                   {"excess_correlation": value, "stderr": se, "per_position": correlation.excess,
                    "threshold": max(params.min_excess, params.z * se)})
