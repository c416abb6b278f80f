"""Estimate photon-transfer points: per channel, bins of pixels by mean signal with their mean variance.

Bins are spaced evenly in √signal (equal-width bins cost about 2× in read-noise precision).

A pixel is assigned to a bin by the mean of its two same-colour neighbours along the row, not by its
own mean: selecting pixels on their own noisy mean and then averaging that same mean is regression to
the mean where the pixel density is steep (it biased read noise by +0.6 % at 4 frames). The
neighbours' noise is independent of the pixel's, so the bin's average of the pixel's own mean and
variance is unbiased. Within a bin, pixels are rejected when their variance is improbably large for
the bin (chi-square tail probability below ``outlier_tail_probability``: RTS pixels, defects) or when
their own mean departs from their neighbours' by more than ``texture_sigma`` σ of that departure (edges,
texture: their neighbours do not predict them). That σ is the larger of the temporal one, which shrinks as
1/√N, and the spread the bin's departures show (:func:`departure_spread`): the fixed pattern (PRNU·signal,
DSNU, the scene's own curvature) that no number of frames averages away. A cut on the temporal σ alone
rejected ever more honest pixels as frames were added (1 % PRNU, 96×96 px: no fit from 256 frames on).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from scipy import special

from ptc.accumulate.burst import BurstStatistics
from ptc.accumulate.kernels import compiled_bin_sums
from ptc.core.buffers import BufferPool
from ptc.core.cfa import channel_positions, mean_channel_black_dn
from ptc.core.quantization import QUANTIZATION_VARIANCE_DN2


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
        difference (the temporal σ or the bins' fixed-pattern spread, the larger) is left out of its bin.
    texture_min_sample : a bin sets that spread only when at least this many of its pixels were sampled
        (:func:`departure_spread`); the median absolute deviation of fewer is too rough a scale.
    max_pixels : when set, each channel keeps at most about this many pixels, drawn with a fixed seed
        and stratified by signal (each bin keeps the same share of its quota), to save time.
    seed : the seed of that subsample.
    """

    n_bins: int = 64
    min_pixels_per_bin: int = 200
    outlier_tail_probability: float = 1e-6
    low_quantile: float = 1e-4
    texture_sigma: float = 6.0
    texture_min_sample: int = 50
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
    quantization_variance_dn2 : variance rounding adds to each value (1/12 DN² for integer data, 0 for
        continuous float data).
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
    quantization_variance_dn2: float = QUANTIZATION_VARIANCE_DN2


def illumination_factors(frame_signal_dn: np.ndarray) -> np.ndarray:
    """Per-frame illumination relative to the burst, per channel: array (n_frames, n_channels).

    ``frame_signal_dn`` is (n_frames, n_channels, n_tiles). Each tile's signal is divided by its mean
    over the burst; a frame's factor is the median of those ratios over the tiles with signal
    (mean > 1 DN), so a few tiles with motion do not pass for illumination drift. Channels without
    such tiles get factors of exactly 1 (no drift can be measured).
    """
    finite = np.isfinite(frame_signal_dn)
    # summed in sorted order, so the mean (and every factor) does not depend on the frames' order
    total = np.sort(np.where(finite, frame_signal_dn, 0.0), axis=0).sum(axis=0, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = total / finite.sum(axis=0, keepdims=True)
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
    return np.var(np.sort(factors, axis=0), axis=0, ddof=1)  # sorted: independent of the frames' order


# Pixels per chunk of the per-pixel passes: a chunk's float64 temporaries (8 MB) stay below glibc's
# mmap threshold (32 MB), so they come from the heap and are reused; a frame-sized temporary would
# be fresh pages for the kernel to fault in and zero every time (measured: a quarter of the CPU).
CHUNK_PIXELS = 1 << 20


def channel_points(burst: BurstStatistics, params: BinningParameters, correct_drift: bool = True,
                   threads: int = 2, drop: np.ndarray | None = None,
                   workspace: BufferPool | None = None) -> list[ChannelPoints]:
    """Photon-transfer points for every channel of a burst.

    Each channel's black-subtracted mean, binning key and variance fill three buffers of ``workspace``
    (e.g. the pool the frames were read into; a new pool when None); everything else works on chunks of
    ``CHUNK_PIXELS``. With ``correct_drift`` the variance added by frame-to-frame illumination drift,
    signal² · Var(illumination factor), is subtracted per pixel before binning. ``drop`` (bool,
    frame-shaped) marks pixels to leave out (e.g. moving or misaligned ones).
    """
    info = burst.info
    rows, cols = info.period
    drift = drift_variance(illumination_factors(burst.frame_signal_dn)) if correct_drift \
        else np.zeros(len(info.channel_names))
    workspace = workspace or BufferPool(capacity=3 * threads)

    def one_channel(channel: int) -> ChannelPoints:
        positions = channel_positions(info)[channel]
        planes = [burst.moments.subset(np.s_[r::rows, c::cols]) for r, c in positions]
        size = sum(int(np.prod(plane.shape)) for plane in planes)
        signal, key, var = (workspace.take((size,), np.float64) for _ in range(3))
        constant = np.empty(size, dtype=bool)
        start = 0
        for plane, (r, c) in zip(planes, positions):
            part = np.s_[start:start + int(np.prod(plane.shape))]
            plane_statistics(plane, info.black_level_dn[r][c], None if drop is None else drop[r::rows, c::cols],
                             *(a[part].reshape(plane.shape) for a in (signal, key, var, constant)),
                             drift[channel])
            start = part.stop
        black_mean = mean_channel_black_dn(info, channel)
        return _bin_channel(info.channel_names[channel], key, signal, var, constant, params, burst.n_frames,
                            black_mean, info.white_level_dn, burst.quantization_variance_dn2,
                            one_sided_positions([plane.shape for plane in planes]))

    # numpy releases the GIL in these array passes: two channels at a time use both cores
    with ThreadPoolExecutor(max_workers=threads) as pool:
        return list(pool.map(one_channel, range(len(info.channel_names))))


def plane_statistics(moments, black_dn: float, drop: np.ndarray | None, signal: np.ndarray, key: np.ndarray,
                     var: np.ndarray, constant: np.ndarray, drift_variance: float = 0.0) -> None:
    """Fill, for one CFA plane (arrays of its shape), the black-subtracted mean (DN), the neighbours'
    mean (the binning key, DN), the variance (DN²) less signal²·``drift_variance``, and whether the
    pixel had the same value in every frame (judged before the drift correction).

    Pixels marked in ``drop`` get a NaN variance, so binning leaves them out. Works in row chunks.
    """
    step = max(1, CHUNK_PIXELS // max(signal.shape[1], 1))
    for r0 in range(0, signal.shape[0], step):
        rows = np.s_[r0:r0 + step]
        part = moments.subset(rows)
        np.subtract(part.mean(), black_dn, out=signal[rows])
        neighbour_mean(signal[rows], out=key[rows])
        v = var[rows]
        v[...] = part.variance()
        np.equal(v, 0.0, out=constant[rows])
        if drift_variance:
            v -= signal[rows] * signal[rows] * drift_variance
        if drop is not None:
            v[drop[rows]] = np.nan


def neighbour_mean(plane: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """For each pixel of a single-colour plane, the mean of its two neighbours along the row.

    Edge pixels take their one neighbour; planes narrower than three pixels use the column instead.
    """
    if plane.shape[1] < 3:
        return neighbour_mean(plane.T, None if out is None else out.T).T
    key = np.empty_like(plane) if out is None else out
    np.add(plane[:, :-2], plane[:, 2:], out=key[:, 1:-1])
    key[:, 1:-1] *= 0.5
    key[:, 0] = plane[:, 1]
    key[:, -1] = plane[:, -2]
    return key


def one_sided_positions(shapes: list[tuple[int, int]]) -> np.ndarray:
    """Positions, in the concatenation of planes of ``shapes`` (each flattened row-major), of the pixels
    whose key is one neighbour (:func:`neighbour_mean`: the first and last column), sorted."""
    found, start = [], 0
    for height, width in shapes:
        rows = start + width * np.arange(height)
        found += [rows, rows + width - 1]
        start += height * width
    return np.unique(np.concatenate(found)) if found else np.zeros(0, dtype=np.intp)


def chunks(size: int) -> list[slice]:
    """Consecutive slices of at most ``CHUNK_PIXELS`` covering ``range(size)``."""
    return [np.s_[start:min(start + CHUNK_PIXELS, size)] for start in range(0, size, CHUNK_PIXELS)]


def _bin_channel(name: str, key: np.ndarray, signal: np.ndarray, var: np.ndarray, constant: np.ndarray,
                 params: BinningParameters, n_frames: int, black_dn: float, white_dn: float,
                 quantization_dn2: float, one_sided: np.ndarray | None = None) -> ChannelPoints:
    one_sided = np.zeros(0, dtype=np.intp) if one_sided is None else one_sided
    parts = chunks(key.size)
    finite = np.empty(key.size, dtype=bool)
    for part in parts:
        np.isfinite(signal[part], out=finite[part])
        finite[part] &= np.isfinite(key[part])
        finite[part] &= np.isfinite(var[part])
    usable = int(np.count_nonzero(finite))
    low = low_cut(key, finite, params.low_quantile)
    peak = max((float(np.max(signal[part][finite[part]])) for part in parts if finite[part].any()), default=0.0)
    high = min(white_dn - black_dn, peak) if usable else 0.0
    n_bins = bins_for(usable, params)
    root_step = np.sqrt(max(high - low, 1e-12)) / n_bins
    trash = n_bins  # pixels outside [low, high], non-finite, rejected and unsampled pixels go to this extra bin
    index = np.empty(key.size, dtype=index_dtype(n_bins))
    for part in parts:
        index[part] = bin_index(key[part], low, high, root_step, n_bins)
        index[part][~finite[part]] = trash
    if params.max_pixels is not None and usable > params.max_pixels:
        subsample(index, n_bins, params.max_pixels, params.seed)
    counts, sum_key, sum_signal, sum_var = bin_sums(index, n_bins, key, signal, var)
    level, mean_var = bin_means(counts, sum_signal, sum_var)
    ratios = np.full(n_bins + 1, np.inf)  # the trash bin's pixels are out already
    ratios[np.flatnonzero(counts > 0)] = outlier_ratios(n_frames, params.outlier_tail_probability,
                                                        shot_noise_slope(level, mean_var, high), level, mean_var)
    pattern = departure_spread(index, n_bins, key, signal, one_sided, params.texture_min_sample)
    rejected = [np.zeros(n_bins, dtype=np.int64), np.zeros(n_bins), np.zeros(n_bins)]
    for part in parts:
        first, last = np.searchsorted(one_sided, (part.start, part.stop))
        outlier = outliers(key[part], signal[part], var[part], constant[part], level, mean_var,
                           ratios[index[part]], n_frames, params, quantization_dn2, pattern,
                           one_sided[first:last] - part.start)
        outlier &= index[part] != trash
        for total, part_total in zip(rejected, bin_sums(index[part][outlier], n_bins, signal[part][outlier],
                                                        var[part][outlier])):
            total += part_total
        index[part][outlier] = trash
    # the kept pixels' sums: all the bin's pixels less the (few) rejected ones
    n_kept, sum_signal, sum_var = counts - rejected[0], sum_signal - rejected[1], sum_var - rejected[2]
    edges = low + (np.arange(n_bins + 1) * root_step) ** 2
    full = n_kept >= params.min_pixels_per_bin
    n = np.maximum(n_kept[full], 1)
    return ChannelPoints(
        name=name,
        signal_dn=sum_signal[full] / n,
        variance_dn2=sum_var[full] / n,
        n_pixels=n_kept[full],
        n_rejected=(counts - n_kept)[full],
        bin_low_dn=edges[:-1][full],
        bin_high_dn=edges[1:][full],
        clip_low_dn=-black_dn,
        clip_high_dn=high,
        black_dn=black_dn,
        white_dn=white_dn,
        n_frames=n_frames,
        total_pixels=key.size,
        quantization_variance_dn2=quantization_dn2,
    )


def outliers(key: np.ndarray, signal: np.ndarray, var: np.ndarray, constant: np.ndarray, level: np.ndarray,
             mean_var: np.ndarray, ratio: np.ndarray, n_frames: int, params: BinningParameters,
             quantization_dn2: float, pattern: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
             one_sided: np.ndarray | None = None) -> np.ndarray:
    """Pixels (of a chunk) to reject from their bins: variance above ``ratio`` (per pixel, its bin's) ×
    the expected variance (the bins' (``level``, ``mean_var``) at the pixel's own mean), improbably
    constant, or own mean too far from the neighbours' (texture, edges).

    The last test takes the departure (own mean − neighbours') less the bins' median departure against
    ``texture_sigma`` × the larger of its temporal σ and the bins' robust spread of departures (both
    interpolated at the key from ``pattern``, :func:`departure_spread`). It spares the ``one_sided``
    pixels (positions in the chunk): a key of one neighbour carries the scene's gradient, which the bins'
    spread does not describe (at 10,000 frames of a steep 96-px ramp it rejected the whole first column).
    """
    expected = expected_variance(signal, level, mean_var)
    outlier = var > expected * ratio
    outlier |= improbably_constant(constant, expected, n_frames, params.outlier_tail_probability, quantization_dn2)
    # own mean − neighbours' mean has noise variance v/N + v/(2N) = 1.5·v/N (and at least rounding's)
    np.maximum(expected, quantization_dn2, out=expected)
    expected *= 1.5 / n_frames
    np.sqrt(expected, out=expected)
    departure = np.subtract(signal, key)
    if pattern is not None and pattern[0].size:
        at, offset, spread = pattern
        np.maximum(expected, np.interp(key, at, spread), out=expected)
        departure -= np.interp(key, at, offset)
    expected *= params.texture_sigma
    np.abs(departure, out=departure)
    texture = departure > expected
    if one_sided is not None:
        texture[one_sided] = False
    outlier |= texture
    return outlier


#: Normal standard deviation per median absolute deviation.
MAD_TO_SIGMA = 1.482602218505602


def departure_spread(index: np.ndarray, n_bins: int, key: np.ndarray, signal: np.ndarray,
                     one_sided: np.ndarray | None = None, min_sample: int = 50, max_sample: int = 1_000_000
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fixed pattern of the pixels' departures from their neighbours (``signal − key``, DN), per bin:
    arrays of the bins' median key (DN), median departure (DN) and its robust standard deviation
    (MAD_TO_SIGMA · median absolute deviation, DN), for the bins with at least ``min_sample`` pixels in a
    regular subsample of at most about ``max_sample`` (a cut, not a statistic), without the
    ``one_sided`` pixels (positions, :func:`one_sided_positions`).

    The spread holds the temporal noise (√(1.5·v/N)) and what frames do not average away: PRNU·signal,
    DSNU, the scene's curvature over the two-pixel step. The medians keep it to the bulk of each bin,
    so edges and texture (a minority) stand out against it.
    """
    step = max(1, index.size // max_sample)
    which = index[::step].astype(np.intp)
    if one_sided is not None:
        which[one_sided[one_sided % step == 0] // step] = n_bins
    departure, sampled_key = signal[::step] - key[::step], key[::step]
    inside = which < n_bins
    which, departure, sampled_key = which[inside], departure[inside], sampled_key[inside]
    # grouped by bin (a stable radix sort of the small bin numbers): a median, and so each figure, depends
    # only on the values of its bin, not on their order
    order = np.argsort(which.astype(np.int16 if n_bins < np.iinfo(np.int16).max else np.intp), kind="stable")
    which, departure, sampled_key = which[order], departure[order], sampled_key[order]
    bounds = np.searchsorted(which, np.arange(n_bins + 1))
    found = []
    for b in range(n_bins):
        values = departure[bounds[b]:bounds[b + 1]]
        if values.size >= max(min_sample, 1):
            centre = float(np.median(values))
            found.append((float(np.median(sampled_key[bounds[b]:bounds[b + 1]])), centre,
                          MAD_TO_SIGMA * float(np.median(np.abs(values - centre)))))
    at, offset, spread = (np.array(column, dtype=np.float64) for column in zip(*found)) if found \
        else (np.zeros(0) for _ in range(3))
    return at, offset, spread


def bin_sums(index: np.ndarray, n_bins: int, *weights: np.ndarray) -> list[np.ndarray]:
    """Per bin (the trash bin ``n_bins`` left out): the pixel count, then the sum of each of ``weights``.

    Chunk by chunk, each weight summed in pixel order (``np.bincount``); for three weights one compiled
    pass where numba has loaded it (:func:`ptc.accumulate.kernels.compiled_bin_sums`: the same additions in
    the same order, so the same floats)."""
    totals = [np.zeros(n_bins + 1, dtype=np.int64)] + [np.zeros(n_bins + 1) for _ in weights]
    kernel = compiled_bin_sums(index, weights)
    if kernel is not None and index.size and int(index.max()) <= n_bins:
        kernel(index, CHUNK_PIXELS, totals[0], *weights, *totals[1:])
        return [total[:n_bins] for total in totals]
    for part in chunks(index.size):
        which = index[part].astype(np.intp)  # np.bincount would convert it for every call
        totals[0] += np.bincount(which, minlength=n_bins + 1)
        for total, weight in zip(totals[1:], weights):
            total += np.bincount(which, weight[part], minlength=n_bins + 1)
    return [total[:n_bins] for total in totals]


def low_cut(key: np.ndarray, finite: np.ndarray, quantile: float) -> float:
    """The ``quantile`` of the finite keys, from a regular subsample of at most ~10⁶ values (a cut, not a
    statistic)."""
    step = max(1, key.size // 1_000_000)
    sample = key[::step][finite[::step]]
    return float(np.quantile(sample, quantile)) if sample.size else 0.0


def index_dtype(n_bins: int) -> type:
    """The smallest type for bin indices 0…``n_bins`` (the last one the trash bin)."""
    return np.uint8 if n_bins <= np.iinfo(np.uint8).max else np.intp


def bin_index(key: np.ndarray, low: float, high: float, root_step: float, n_bins: int) -> np.ndarray:
    """Bin of each pixel for bins evenly spaced in √(key − low); ``n_bins`` for keys outside [low, high]."""
    root = np.subtract(key, low)
    np.maximum(root, 0.0, out=root)
    np.sqrt(root, out=root)
    root /= root_step
    np.minimum(root, n_bins - 1, out=root)
    index = root.astype(index_dtype(n_bins))
    index[(key < low) | (key > high)] = n_bins
    return index


def subsample(index: np.ndarray, n_bins: int, max_pixels: int, seed: int) -> None:
    """Send pixels to the trash bin so that each bin keeps about ``max_pixels / n_bins`` (in place).

    Stratified by signal: a bin with fewer pixels than its quota keeps them all. Deterministic for a
    given ``seed`` (the draws come in chunks of one stream, the same numbers as one draw).
    """
    counts = bin_sums(index, n_bins)[0]
    keep_share = np.ones(n_bins + 1)
    keep_share[:n_bins] = np.minimum(1.0, (max_pixels / n_bins) / np.maximum(counts, 1))
    rng = np.random.default_rng(seed)
    for part in chunks(index.size):
        draw = rng.random(part.stop - part.start)
        index[part][draw > keep_share[index[part]]] = n_bins


def bin_means(counts: np.ndarray, sum_key: np.ndarray, sum_var: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mean key (DN) and mean variance (DN²) of the bins that hold pixels."""
    filled = counts > 0
    return sum_key[filled] / counts[filled], sum_var[filled] / counts[filled]


def expected_variance(signal: np.ndarray, level: np.ndarray, mean_var: np.ndarray) -> np.ndarray:
    """Each pixel's expected variance (DN²): the bins' mean variance, made :func:`rising`, interpolated
    at the pixel's own mean ``signal`` over the bins' mean signal ``level`` (the variance follows the
    pixel's own signal, which PRNU and the scene's curvature move away from its key).

    Interpolating, rather than taking the bin's mean, matters at large N, where the outlier cut sits
    only a few % above the expected value while the variance changes by more across a wide bin. Temporal
    variance rises with signal until the data clip, and clipping only lowers it: a partly clipped top bin
    must not pull the expectation of the unclipped pixels below it down (at 10,000 frames that rejected a
    third of the last unclipped bin, whose variance was right).
    """
    if level.size == 0:
        return np.zeros_like(signal)
    return np.interp(signal, level, rising(level, mean_var))


def rising(level: np.ndarray, mean_var: np.ndarray) -> np.ndarray:
    """The bins' mean variance (DN²) against their mean signal ``level`` (DN), continued past its peak
    along the line through the peak bin and the one before it (at least level): temporal variance rises
    with signal until the data clip, and only clipping makes it fall at the top, so the bins beyond the
    peak (partly clipped) do not pull the expectation of the pixels below them down. Dips below the
    peak are kept (motion or texture raises some bins: their neighbours must not inherit it)."""
    out = np.array(mean_var, dtype=np.float64)
    if out.size < 2:
        return out
    peak = int(np.argmax(out))
    slope = max((out[peak] - out[peak - 1]) / (level[peak] - level[peak - 1]), 0.0) if peak >= 1 else 0.0
    out[peak + 1:] = out[peak] + slope * (level[peak + 1:] - level[peak])
    return out


def improbably_constant(constant: np.ndarray, expected: np.ndarray, n_frames: int,
                        tail_probability: float, quantization_dn2: float = QUANTIZATION_VARIANCE_DN2) -> np.ndarray:
    """Of the ``constant`` pixels (the same value in every frame), those whose expected variance makes
    that improbable.

    For integer data with noise σ ≳ 0.5 DN, N equal readings have probability ≈ (2πσ²)^−(N−1)/2 / √N
    (about 0.28 for σ = 1 DN at N = 2, so honest dark pixels stay); below ``tail_probability`` the pixel
    is stuck or clamped, not noisy (a constant patch would pull its bin's variance down). For continuous
    (float) data, ``quantization_dn2`` = 0, equal readings have probability 0: every constant pixel is.
    """
    zero = constant.copy()
    if not zero.any() or quantization_dn2 == 0.0:
        return zero
    log_p = -0.5 * (n_frames - 1) * np.log(2.0 * np.pi * np.maximum(expected[zero], quantization_dn2)) \
        - 0.5 * np.log(n_frames)
    zero[zero] = log_p < np.log(tail_probability)
    return zero


def bins_for(n_pixels: int, params: BinningParameters) -> int:
    """The number of bins for a channel of ``n_pixels``: ``n_bins``, or fewer (at least 8) for small frames."""
    affordable = n_pixels // (2 * params.min_pixels_per_bin)
    return int(max(8, min(params.n_bins, affordable)))


def shot_noise_slope(centre_dn: np.ndarray, mean_var_dn2: np.ndarray, high_dn: float) -> float:
    """A robust upper estimate of the shot-noise slope a (DN per e-) from the bins: the smallest v/x of
    the bins between 5 % and 60 % of ``high_dn``. v/x = a + b/x ≥ a for shot + read noise, and any
    other variance (texture, motion, misalignment) only raises it; 0 when no bin is there."""
    middle = (centre_dn >= 0.05 * high_dn) & (centre_dn <= 0.6 * high_dn) & (centre_dn > 0)
    return max(float(np.min(mean_var_dn2[middle] / centre_dn[middle])), 0.0) if middle.any() else 0.0


def outlier_ratios(n_frames: int, tail_probability: float, slope_dn_per_e: float = 0.0,
                   signal_dn: np.ndarray | float = 0.0, variance_dn2: np.ndarray | float = 1.0) -> np.ndarray:
    """Upper quantile of s²/v at ``tail_probability`` for N frames of Poisson electrons (``slope_dn_per_e``
    DN each, mean ``signal_dn``) plus Gaussian noise, total variance v = ``variance_dn2``.

    The sample variance s² (the k-statistic k₂) has mean κ₂ = v, variance κ₄/N + 2κ₂²/(N−1) and third
    cumulant κ₆/N² + 12κ₄κ₂/(N(N−1)) + 4(N−2)κ₃²/(N(N−1)²) + 8κ₂³/(N−1)², with the Poisson cumulants
    κₙ = aⁿ⁻¹·x (DN). A gamma distribution (Pearson III) with those three moments gives the quantile;
    for Gaussian data (a = 0) it is exactly the scaled χ²(N−1). Where few electrons carry many DN
    (high ISO) the values' excess kurtosis reaches ~3 and a Gaussian cut rejects honest pixels many
    times the nominal rate; this match keeps it within ~1–2.4× (measured for N = 2–16).
    """
    n = float(max(n_frames, 2))
    x = np.maximum(np.asarray(signal_dn, dtype=np.float64), 0.0)
    k2 = np.maximum(np.asarray(variance_dn2, dtype=np.float64), np.finfo(float).tiny)
    a = max(slope_dn_per_e, 0.0)
    k3, k4, k6 = a ** 2 * x, a ** 3 * x, a ** 5 * x
    var = k4 / n + 2.0 * k2 ** 2 / (n - 1.0)
    third = (k6 / n ** 2 + 12.0 * k4 * k2 / (n * (n - 1.0)) + 4.0 * (n - 2.0) * k3 ** 2 / (n * (n - 1.0) ** 2)
             + 8.0 * k2 ** 3 / (n - 1.0) ** 2)
    shape = 4.0 * var ** 3 / third ** 2  # 4 / skewness²
    scale = np.sqrt(var / shape)
    return (k2 - shape * scale + scale * special.gammainccinv(shape, tail_probability)) / k2
