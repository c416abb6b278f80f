"""Estimate photon-transfer points: per channel, bins of pixels by mean signal with their mean variance.

Bins are spaced evenly in √signal (equal-width bins cost about 2× in read-noise precision).

A pixel is assigned to a bin by the mean of its two same-colour neighbours along the row, not by its
own mean: selecting pixels on their own noisy mean and then averaging that same mean is regression to
the mean where the pixel density is steep (it biased read noise by +0.6 % at 4 frames). The
neighbours' noise is independent of the pixel's, so the bin's average of the pixel's own mean and
variance is unbiased. Within a bin, pixels are rejected when their variance is improbably large for
the bin (chi-square tail probability below ``outlier_tail_probability``: RTS pixels, defects) or when
their own mean departs from their neighbours' by more than ``texture_sigma`` noise σ (edges, texture:
their neighbours do not predict them).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from scipy import stats as sps

from ptc.accumulate import BurstStatistics
from ptc.cfa import channel_positions, mean_channel_black_dn


@dataclass(frozen=True)
class BinningParameters:
    """How pixels are binned into photon-transfer points.

    n_bins : number of bins spaced evenly in √signal between the lowest and highest pixel mean;
        fewer when a channel has too few pixels to give each bin ``2·min_pixels_per_bin`` on average.
    min_pixels_per_bin : bins with fewer pixels are dropped.
    outlier_tail_probability : a pixel is rejected from its bin when its variance exceeds the bin
        mean by more than the chi-square(N−1) quantile at this upper-tail probability.
    low_quantile : pixel means below this quantile of a channel are left out (dead pixels).
    texture_sigma : a pixel whose mean differs from its neighbours' by more than this many σ of that
        difference is left out of its bin.
    max_pixels : when set, each channel keeps at most about this many pixels, drawn with a fixed seed
        and stratified by signal (each bin keeps the same share of its quota), to save time.
    seed : the seed of that subsample.
    """

    n_bins: int = 64
    min_pixels_per_bin: int = 200
    outlier_tail_probability: float = 1e-6
    low_quantile: float = 1e-4
    texture_sigma: float = 6.0
    max_pixels: int | None = None
    seed: int = 0


@dataclass
class ChannelPoints:
    """Photon-transfer points of one channel (arrays over bins) and the levels they relate to.

    signal_dn, variance_dn2 : bin means of black-subtracted pixel means and of temporal variances.
    n_pixels, n_rejected : pixels kept / rejected as outliers in each bin.
    bin_low_dn, bin_high_dn : bin edges in black-subtracted DN.
    clip_low_dn : black-subtracted value where the data clips at the bottom (raw 0), DN.
    clip_high_dn : black-subtracted value where the data clips at the top: the lower of the white
        level and the highest pixel mean seen, DN.
    black_dn : mean black level of the channel, DN.
    n_frames : frames behind each pixel's statistics.
    """

    name: str
    signal_dn: np.ndarray
    variance_dn2: np.ndarray
    n_pixels: np.ndarray
    n_rejected: np.ndarray
    bin_low_dn: np.ndarray
    bin_high_dn: np.ndarray
    clip_low_dn: float
    clip_high_dn: float
    black_dn: float
    white_dn: float
    n_frames: int
    total_pixels: int


def illumination_factors(frame_signal_dn: np.ndarray) -> np.ndarray:
    """Per-frame illumination relative to the burst, per channel: array (n_frames, n_channels).

    ``frame_signal_dn`` is (n_frames, n_channels, n_tiles). Each tile's signal is divided by its mean
    over the burst; a frame's factor is the median of those ratios over the tiles with signal
    (mean > 1 DN), so a few tiles with motion do not pass for illumination drift. Channels without
    such tiles get factors of exactly 1 (no drift can be measured).
    """
    finite = np.isfinite(frame_signal_dn)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(finite, frame_signal_dn, 0.0).sum(axis=0, keepdims=True) / finite.sum(axis=0, keepdims=True)
        ratio = np.where(mean > 1.0, frame_signal_dn / mean, np.nan)
    usable = np.isfinite(ratio).any(axis=(0, 2))
    factors = np.ones(frame_signal_dn.shape[:2])
    if usable.any():
        factors[:, usable] = np.nanmedian(ratio[:, usable, :], axis=2)
    return factors


def drift_variance(factors: np.ndarray) -> np.ndarray:
    """Sample variance (ddof = 1) of the illumination factors, per channel (dimensionless)."""
    if factors.shape[0] < 2:
        return np.zeros(factors.shape[1])
    return np.var(factors, axis=0, ddof=1)


def channel_points(burst: BurstStatistics, params: BinningParameters, correct_drift: bool = True,
                   threads: int = 2, drop: np.ndarray | None = None) -> list[ChannelPoints]:
    """Photon-transfer points for every channel of a burst.

    Works one CFA plane at a time (a strided view of the sums), so the float64 temporaries are a
    plane's size, not the frame's. With ``correct_drift`` the variance added by frame-to-frame
    illumination drift, signal² · Var(illumination factor), is subtracted per pixel before binning.
    ``drop`` (bool, frame-shaped) marks pixels to leave out (e.g. moving or misaligned ones).
    """
    info = burst.info
    rows, cols = info.period
    drift = drift_variance(illumination_factors(burst.frame_signal_dn)) if correct_drift \
        else np.zeros(len(info.channel_names))

    def one_channel(channel: int) -> ChannelPoints:
        parts = [plane_statistics(burst.moments.subset(np.s_[r::rows, c::cols]), info.black_level_dn[r][c],
                                  None if drop is None else drop[r::rows, c::cols])
                 for r, c in channel_positions(info)[channel]]
        signal, key, var = (p[0] if len(parts) == 1 else np.concatenate(p) for p in zip(*parts))
        constant = var == 0.0  # the same value in every frame (judged before the drift correction)
        var -= signal * signal * drift[channel]
        finite = np.isfinite(signal) & np.isfinite(var) & np.isfinite(key)
        total = int(finite.size)
        if not finite.all():
            signal, key, var, constant = signal[finite], key[finite], var[finite], constant[finite]
        black_mean = mean_channel_black_dn(info, channel)
        clip_high = min(info.white_level_dn - black_mean, float(np.max(signal))) if signal.size else 0.0
        return _bin_channel(info.channel_names[channel], key, signal, var, constant, params, burst.n_frames,
                            black_mean, info.white_level_dn, clip_high, total)

    # numpy releases the GIL in these array passes: two channels at a time use both cores
    with ThreadPoolExecutor(max_workers=threads) as pool:
        return list(pool.map(one_channel, range(len(info.channel_names))))


def plane_statistics(moments, black_dn: float, drop: np.ndarray | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Black-subtracted mean, neighbours' mean (the binning key) and variance of one CFA plane, 1-D.

    Pixels marked in ``drop`` get a NaN variance, so binning leaves them out.
    """
    mean = moments.mean()
    mean -= black_dn
    key = neighbour_mean(mean)
    var = moments.variance()
    if drop is not None:
        var[drop] = np.nan
    return mean.reshape(-1), key.reshape(-1), var.reshape(-1)


def neighbour_mean(plane: np.ndarray) -> np.ndarray:
    """For each pixel of a single-colour plane, the mean of its two neighbours along the row.

    Edge pixels take their one neighbour; planes narrower than three pixels use the column instead.
    """
    if plane.shape[1] < 3:
        return neighbour_mean(plane.T).T
    key = np.empty_like(plane)
    np.add(plane[:, :-2], plane[:, 2:], out=key[:, 1:-1])
    key[:, 1:-1] *= 0.5
    key[:, 0] = plane[:, 1]
    key[:, -1] = plane[:, -2]
    return key


def _bin_channel(name: str, key: np.ndarray, signal: np.ndarray, var: np.ndarray, constant: np.ndarray,
                 params: BinningParameters,
                 n_frames: int, black_dn: float, white_dn: float, clip_high_dn: float,
                 total_pixels: int) -> ChannelPoints:
    low = low_cut(key, params.low_quantile)
    high = float(clip_high_dn)
    n_bins = bins_for(key.size, params)
    root_step = np.sqrt(max(high - low, 1e-12)) / n_bins
    index = bin_index(key, low, high, root_step, n_bins)
    trash = n_bins  # pixels outside [low, high], rejected and unsampled pixels go to this extra bin
    if params.max_pixels is not None and key.size > params.max_pixels:
        subsample(index, n_bins, params.max_pixels, params.seed)
    counts = np.bincount(index, minlength=n_bins + 1)
    expected = expected_variance(key, index, var, counts, n_bins)
    outlier = var > expected * _outlier_ratio(n_frames, params.outlier_tail_probability)
    outlier |= improbably_constant(constant, expected, n_frames, params.outlier_tail_probability)
    # own mean − neighbours' mean has noise variance v/N + v/(2N) = 1.5·v/N
    np.maximum(expected, 1.0 / 12.0, out=expected)
    expected *= 1.5 / n_frames
    np.sqrt(expected, out=expected)
    expected *= params.texture_sigma
    departure = np.subtract(signal, key)
    np.abs(departure, out=departure)
    outlier |= departure > expected
    index[outlier] = trash
    n_kept = np.bincount(index, minlength=n_bins + 1)[:n_bins]
    sum_signal = np.bincount(index, signal, minlength=n_bins + 1)[:n_bins]
    sum_var = np.bincount(index, var, minlength=n_bins + 1)[:n_bins]
    edges = low + (np.arange(n_bins + 1) * root_step) ** 2
    full = n_kept >= params.min_pixels_per_bin
    n = np.maximum(n_kept[full], 1)
    return ChannelPoints(
        name=name,
        signal_dn=sum_signal[full] / n,
        variance_dn2=sum_var[full] / n,
        n_pixels=n_kept[full],
        n_rejected=(counts[:n_bins] - n_kept)[full],
        bin_low_dn=edges[:-1][full],
        bin_high_dn=edges[1:][full],
        clip_low_dn=-black_dn,
        clip_high_dn=high,
        black_dn=black_dn,
        white_dn=white_dn,
        n_frames=n_frames,
        total_pixels=total_pixels,
    )


def low_cut(key: np.ndarray, quantile: float) -> float:
    """The ``quantile`` of ``key``, from a regular subsample of at most ~10⁶ values (a cut, not a statistic)."""
    if key.size == 0:
        return 0.0
    step = max(1, key.size // 1_000_000)
    return float(np.quantile(key[::step], quantile))


def bin_index(key: np.ndarray, low: float, high: float, root_step: float, n_bins: int) -> np.ndarray:
    """Bin of each pixel for bins evenly spaced in √(key − low); ``n_bins`` for keys outside [low, high]."""
    root = np.subtract(key, low)
    np.maximum(root, 0.0, out=root)
    np.sqrt(root, out=root)
    root /= root_step
    index = root.astype(np.intp)
    np.minimum(index, n_bins - 1, out=index)
    index[(key < low) | (key > high)] = n_bins
    return index


def subsample(index: np.ndarray, n_bins: int, max_pixels: int, seed: int) -> None:
    """Send pixels to the trash bin so that each bin keeps about ``max_pixels / n_bins`` (in place).

    Stratified by signal: a bin with fewer pixels than its quota keeps them all. Deterministic for a
    given ``seed``.
    """
    counts = np.bincount(index, minlength=n_bins + 1)[:n_bins]
    keep_share = np.ones(n_bins + 1)
    keep_share[:n_bins] = np.minimum(1.0, (max_pixels / n_bins) / np.maximum(counts, 1))
    draw = np.random.default_rng(seed).random(index.size)
    index[draw > keep_share[index]] = n_bins


def expected_variance(key: np.ndarray, index: np.ndarray, var: np.ndarray, counts: np.ndarray,
                      n_bins: int) -> np.ndarray:
    """Each pixel's expected variance (DN²): the bins' mean variance interpolated at the pixel's key.

    Interpolating, rather than taking the bin's mean, matters at large N, where the outlier cut sits
    only a few % above the expected value while the variance changes by more across a wide bin.
    """
    filled = counts[:n_bins] > 0
    if not filled.any():
        return np.zeros_like(var)
    centre = np.bincount(index, key, minlength=n_bins + 1)[:n_bins][filled] / counts[:n_bins][filled]
    mean_var = np.bincount(index, var, minlength=n_bins + 1)[:n_bins][filled] / counts[:n_bins][filled]
    return np.interp(key, centre, mean_var)


def improbably_constant(constant: np.ndarray, expected: np.ndarray, n_frames: int,
                        tail_probability: float) -> np.ndarray:
    """Of the ``constant`` pixels (the same value in every frame), those whose expected variance makes
    that improbable.

    For integer data with noise σ ≳ 0.5 DN, N equal readings have probability ≈ (2πσ²)^−(N−1)/2 / √N
    (about 0.28 for σ = 1 DN at N = 2, so honest dark pixels stay); below ``tail_probability`` the pixel
    is stuck or clamped, not noisy (a constant patch would pull its bin's variance down).
    """
    zero = constant.copy()
    if not zero.any():
        return zero
    log_p = -0.5 * (n_frames - 1) * np.log(2.0 * np.pi * np.maximum(expected[zero], 1.0 / 12.0)) - 0.5 * np.log(n_frames)
    zero[zero] = log_p < np.log(tail_probability)
    return zero


def bins_for(n_pixels: int, params: BinningParameters) -> int:
    """The number of bins for a channel of ``n_pixels``: ``n_bins``, or fewer (at least 8) for small frames."""
    affordable = n_pixels // (2 * params.min_pixels_per_bin)
    return int(max(8, min(params.n_bins, affordable)))


def _outlier_ratio(n_frames: int, tail_probability: float) -> float:
    """Upper chi-square quantile of s²/σ² with N−1 degrees of freedom at ``tail_probability``."""
    dof = max(n_frames - 1, 1)
    return float(sps.chi2.isf(tail_probability, dof) / dof)
