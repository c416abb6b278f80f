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

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from ptc.accumulate.burst import BurstStatistics
from ptc.accumulate.kernels import compiled_bin_sums
from ptc.accumulate.moments import ExactMoments
from ptc.core.buffers import BufferPool
from ptc.core.cfa import channel_positions, mean_channel_black_dn
from ptc.core.quantization import QUANTIZATION_VARIANCE_DN2
from ptc.estimate.compiled import INDEX_DTYPE, SURE_BIT, ChannelKernels, channel_kernels, exact_sums, in_float
from ptc.estimate.parameters import BinningParameters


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
    """Photon-transfer points for every channel of a burst (:func:`points_and_line_blocks` without the blocks)."""
    return points_and_line_blocks(burst, params, correct_drift, threads, drop, workspace)[0]


def points_and_line_blocks(burst: BurstStatistics, params: BinningParameters, correct_drift: bool = True,
                           threads: int = 2, drop: np.ndarray | None = None, workspace: BufferPool | None = None,
                           blocks: int = 0) -> tuple[list[ChannelPoints], np.ndarray | None]:
    """Photon-transfer points for every channel of a burst, and with ``blocks`` each CFA position's mean temporal
    variance (DN², before any drift correction) in ``blocks`` × ``blocks`` blocks of its plane, as
    :func:`ptc.estimate.rowcol.block_variances` gives them, where the binning pass measured them for every position
    (positions in probe order, r·columns + c); else None.

    Exact integer sums without ``drop`` are binned straight from the sums where the compiled passes are
    loaded (:class:`SumsChannel`); otherwise each channel's black-subtracted mean, binning key and variance
    fill three buffers of ``workspace`` (e.g. the pool the frames were read into; a new pool when None),
    and everything else works on chunks of ``CHUNK_PIXELS`` (:class:`ArrayChannel`). Both give the same
    floats. With ``correct_drift`` the variance added by frame-to-frame illumination drift,
    signal² · Var(illumination factor), is subtracted per pixel before binning. ``drop`` (bool,
    frame-shaped) marks pixels to leave out (e.g. moving or misaligned ones).
    """
    info = burst.info
    rows, cols = info.period
    drift = drift_variance(illumination_factors(burst.frame_signal_dn)) if correct_drift \
        else np.zeros(len(info.channel_names))
    workspace = workspace or BufferPool(capacity=3 * threads)
    scratch = BufferPool(capacity=SumsChannel.BUFFERS * threads)  # a channel's arrays, taken again by the next

    def one_channel(channel: int) -> tuple[ChannelPoints, dict]:
        positions = channel_positions(info)[channel]
        common = (params, burst.n_frames, mean_channel_black_dn(info, channel), info.white_level_dn,
                  burst.quantization_variance_dn2)
        sums = SumsChannel.of(burst.moments, positions, info, float(drift[channel]), params,
                              burst.quantization_variance_dn2, scratch, blocks) \
            if drop is None and params.max_pixels is None else None
        if sums is not None:
            return _bin_channel(info.channel_names[channel], sums, *common), sums.line_blocks()
        planes = [burst.moments.subset(np.s_[r::rows, c::cols]) for r, c in positions]
        signal, key, var, constant = plane_arrays(planes, positions, info, drop, float(drift[channel]), workspace)
        return _bin_channel(info.channel_names[channel],
                            ArrayChannel(key, signal, var, constant, one_sided_positions([p.shape for p in planes])),
                            *common), {}

    # numpy and the compiled passes release the GIL: two channels at a time use both cores
    with ThreadPoolExecutor(max_workers=threads) as pool:
        found = list(pool.map(one_channel, range(len(info.channel_names))))
    measured = {position: block for _, of_channel in found for position, block in of_channel.items()}
    order = [(r, c) for r in range(rows) for c in range(cols)]
    line_blocks = np.array([measured[p] for p in order]) if blocks and all(p in measured for p in order) else None
    return [points for points, _ in found], line_blocks


def plane_arrays(planes: list, positions: list[tuple[int, int]], info, drop: np.ndarray | None, drift: float,
                 workspace: BufferPool | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A channel's :func:`plane_statistics` (mean, key, variance, constant), its CFA ``planes`` (moments at
    ``positions``) concatenated flat, in buffers of ``workspace`` (new arrays when None)."""
    rows, cols = info.period
    size = sum(int(np.prod(plane.shape)) for plane in planes)
    signal, key, var = (np.empty(size) if workspace is None else workspace.take((size,), np.float64)
                        for _ in range(3))
    constant = np.empty(size, dtype=bool)
    start = 0
    for plane, (r, c) in zip(planes, positions):
        part = np.s_[start:start + int(np.prod(plane.shape))]
        plane_statistics(plane, info.black_level_dn[r][c], None if drop is None else drop[r::rows, c::cols],
                         *(a[part].reshape(plane.shape) for a in (signal, key, var, constant)), drift)
        start = part.stop
    return signal, key, var, constant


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


#: Largest regular subsample of a channel for its cuts (:func:`low_cut`, :func:`departure_spread`): a cut, not a statistic.
MAX_SAMPLE = 1_000_000


def _bin_channel(name: str, pixels: ArrayChannel | SumsChannel, params: BinningParameters, n_frames: int,
                 black_dn: float, white_dn: float, quantization_dn2: float) -> ChannelPoints:
    """The photon-transfer points of one channel's ``pixels``: the low cut, bins in √signal up to the clip,
    each bin's pixels less the outliers (:func:`outliers`)."""
    usable, peak, low = pixels.screen(params.low_quantile)
    high = min(white_dn - black_dn, peak) if usable else 0.0
    n_bins = bins_for(usable, params)
    root_step = np.sqrt(max(high - low, 1e-12)) / n_bins
    grid = (low, high, root_step)
    counts, sum_signal, sum_var = pixels.bin(grid, n_bins, params if params.max_pixels is not None
                                             and usable > params.max_pixels else None)
    level, mean_var = bin_means(counts, sum_signal, sum_var)
    ratios = np.full(n_bins + 1, np.inf)  # the trash bin's pixels are out already
    ratios[np.flatnonzero(counts > 0)] = outlier_ratios(n_frames, params.outlier_tail_probability,
                                                        shot_noise_slope(level, mean_var, high), level, mean_var)
    pattern = pixels.pattern(n_bins, params.texture_min_sample)
    rejected = pixels.rejected(n_bins, (level, mean_var, ratios), n_frames, params, quantization_dn2, pattern)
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
        total_pixels=pixels.size,
        quantization_variance_dn2=quantization_dn2,
    )


#: (bins' mean signal, their mean variance, every bin's variance-ratio cut with the trash bin's last).
Bins = tuple[np.ndarray, np.ndarray, np.ndarray]
#: (the bins' median key, median departure, robust spread of departures): :func:`departure_spread`.
Pattern = tuple[np.ndarray, np.ndarray, np.ndarray]


class ArrayChannel:
    """A channel's pixels as flat arrays (black-subtracted mean, key, variance, constant; ``one_sided`` the sorted
    positions of the pixels whose key is one neighbour), binned by numpy in chunks of ``CHUNK_PIXELS``."""

    def __init__(self, key: np.ndarray, signal: np.ndarray, var: np.ndarray, constant: np.ndarray,
                 one_sided: np.ndarray | None = None):
        self.key, self.signal, self.var, self.constant = key, signal, var, constant
        self.one_sided = np.zeros(0, dtype=np.intp) if one_sided is None else one_sided
        self.size = key.size
        self.finite = np.zeros(0, dtype=bool)
        self.index = np.zeros(0, dtype=np.uint8)

    def screen(self, quantile: float) -> tuple[int, float, float]:
        """The finite pixels (key, mean and variance finite): their number, their largest mean (0.0 without
        any) and the ``quantile`` of their keys (:func:`low_cut`)."""
        self.finite = np.empty(self.size, dtype=bool)
        parts = chunks(self.size)
        for part in parts:
            np.isfinite(self.signal[part], out=self.finite[part])
            self.finite[part] &= np.isfinite(self.key[part])
            self.finite[part] &= np.isfinite(self.var[part])
        peak = max((float(np.max(self.signal[part][self.finite[part]])) for part in parts if self.finite[part].any()),
                   default=0.0)
        return int(np.count_nonzero(self.finite)), peak, low_cut(self.key, self.finite, quantile)

    def bin(self, grid: tuple[float, float, float], n_bins: int, subsampled: BinningParameters | None = None
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Each pixel's bin (:func:`bin_index` on ``grid`` = (low, high, root step); the trash bin ``n_bins`` for
        pixels not finite, and for those :func:`subsample` leaves out when ``subsampled`` gives its
        parameters); returns the bins' pixel count, Σmean and Σvariance."""
        self.index = np.empty(self.size, dtype=index_dtype(n_bins))
        for part in chunks(self.size):
            self.index[part] = bin_index(self.key[part], *grid, n_bins)
            self.index[part][~self.finite[part]] = n_bins
        if subsampled is not None:
            subsample(self.index, n_bins, subsampled.max_pixels, subsampled.seed)
        counts, _, sum_signal, sum_var = bin_sums(self.index, n_bins, self.key, self.signal, self.var)
        return counts, sum_signal, sum_var

    def departures(self, n_bins: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every ``step``-th pixel (at most about :data:`MAX_SAMPLE`) in a bin below ``n_bins``, without the
        one-sided ones, grouped by bin in pixel order: (bounds, departures mean − key, keys), bin b's values
        at [bounds[b]:bounds[b + 1]]."""
        step = max(1, self.size // MAX_SAMPLE)
        which = self.index[::step].astype(np.intp)
        which[self.one_sided[self.one_sided % step == 0] // step] = n_bins
        departure, sampled_key = self.signal[::step] - self.key[::step], self.key[::step]
        inside = which < n_bins
        which, departure, sampled_key = which[inside], departure[inside], sampled_key[inside]
        # grouped by bin (a stable radix sort of the small bin numbers): a median, and so each figure, depends
        # only on the values of its bin, not on their order
        order = np.argsort(which.astype(np.int16 if n_bins < np.iinfo(np.int16).max else np.intp), kind="stable")
        which, departure, sampled_key = which[order], departure[order], sampled_key[order]
        return np.searchsorted(which, np.arange(n_bins + 1)), departure, sampled_key

    def pattern(self, n_bins: int, min_sample: int) -> Pattern:
        """:func:`departure_spread` of :meth:`departures`."""
        return departure_spread(*self.departures(n_bins), n_bins, min_sample)

    def rejected(self, n_bins: int, bins: Bins, n_frames: int, params: BinningParameters, quantization_dn2: float,
                 pattern: Pattern) -> list[np.ndarray]:
        """Per bin, the count, Σmean and Σvariance of the pixels :func:`outliers` rejects."""
        level, mean_var, ratios = bins
        rejected = [np.zeros(n_bins, dtype=np.int64), np.zeros(n_bins), np.zeros(n_bins)]
        for part in chunks(self.size):
            first, last = np.searchsorted(self.one_sided, (part.start, part.stop))
            outlier = outliers(self.key[part], self.signal[part], self.var[part], self.constant[part], level,
                               mean_var, ratios[self.index[part]], n_frames, params, quantization_dn2, pattern,
                               self.one_sided[first:last] - part.start)
            outlier &= self.index[part] != n_bins
            for total, part_total in zip(rejected, bin_sums(self.index[part][outlier], n_bins,
                                                            self.signal[part][outlier], self.var[part][outlier])):
                total += part_total
        return rejected


class SumsChannel:
    """A channel's CFA planes of exact integer sums (:class:`~ptc.accumulate.moments.ExactMoments`), binned by
    compiled passes over the sums (:mod:`ptc.estimate.compiled`) without per-pixel float buffers: the same
    floats as :class:`ArrayChannel` on the planes' :func:`plane_statistics`. Every pixel is finite (integer
    sums, a finite drift), so screening needs only the sampled keys and the largest Σx."""

    #: Room for the constant pixels' positions at first (a pass again with room for all when more are found).
    CONSTANT_ROOM = 4096
    #: The channel's large arrays (the sample's 4, its 2 bin indices, the grouped departures and keys, the pixels'
    #: bin index), taken from its scratch pool: a fresh 8 MB array is pages the kernel faults in and zeroes (measured:
    #: 9 of the 24 ms of a 6 MP channel's screen), a pooled one another channel has let go of is not.
    BUFFERS = 9

    def __init__(self, moments: ExactMoments, sums: tuple, positions: list[tuple[int, int]], info, drift: float,
                 kernels: ChannelKernels, params: BinningParameters, quantization_dn2: float,
                 scratch: BufferPool | None = None, blocks: int = 0):
        rows, cols = info.period
        shapes = [moments.subset(np.s_[r::rows, c::cols]).shape for r, c in positions]
        self.moments, self.positions, self.info, self.drift, self.kernels = moments, positions, info, drift, kernels
        self.params, self.quantization_dn2 = params, quantization_dn2
        self.scratch = scratch or BufferPool(capacity=self.BUFFERS)
        self.planes = np.array([[r, c, h, w] for (r, c), (h, w) in zip(positions, shapes)], dtype=np.int64)
        self.blacks = np.array([float(info.black_level_dn[r][c]) for r, c in positions])
        self.size = sum(h * w for h, w in shapes)
        # the line noise's blocks of each plane (:meth:`line_blocks`), when each is at least a pixel
        self.block_sums = np.zeros((len(positions), blocks, blocks) if blocks and min(
            min(h, w) for h, w in shapes) >= blocks else (len(positions), 0, 0))
        self.sums = (*sums, self.planes, rows, cols, self.blacks, drift, in_float(moments))
        self.grid = (0.0, 0.0, 1.0)
        self.index = np.zeros(0, dtype=INDEX_DTYPE)
        self.rows = (np.zeros(0, dtype=np.bool_), np.zeros((0, 2), dtype=np.int64))  # per row: unmarked; marked bins
        self.sampled = (np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.bool_))  # key, mean, var, edge
        self.sample = (np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0))
        self.sure = np.zeros((6, 0))
        self.found_pattern: Pattern = (np.zeros(0), np.zeros(0), np.zeros(0))
        self.constant = (np.zeros(0, dtype=np.int64), np.zeros(0))

    @classmethod
    def of(cls, moments, positions: list[tuple[int, int]], info, drift: float, params: BinningParameters,
           quantization_dn2: float, scratch: BufferPool | None = None, blocks: int = 0) -> SumsChannel | None:
        """The channel, when ``moments`` are exact integer sums the kernels take (:func:`~ptc.estimate.compiled.
        exact_sums`), signal²·``drift`` is finite (so is then every pixel's mean, key and variance), the bins fit
        the kernels' index (and :data:`~ptc.estimate.fused.SURE` above it) and the kernels are loaded for the sums
        and the planes' width; else None."""
        sums = exact_sums(moments)
        if sums is None or params.n_bins >= SURE_BIT - 1:
            return None
        largest = float(moments.max_value) + max(abs(float(b)) for row in info.black_level_dn for b in row)
        if not math.isfinite(abs(drift) * largest ** 2 * 2.0):  # a bound of signal²·drift
            return None
        rows, cols = info.period
        kernels = channel_kernels(sums, {moments.subset(np.s_[r::rows, c::cols]).shape[1] for r, c in positions})
        return None if kernels is None else cls(moments, sums, positions, info, drift, kernels, params,
                                                quantization_dn2, scratch, blocks)

    def screen(self, quantile: float) -> tuple[int, float, float]:
        """As :meth:`ArrayChannel.screen`; keeps the sampled pixels (key, mean, variance, one-sided) for
        :meth:`bin`."""
        step = max(1, self.size // MAX_SAMPLE)
        size = -(-self.size // step)
        sample = (*(self.scratch.take((size,), np.float64) for _ in range(3)), self.scratch.take((size,), np.bool_))
        sum_x, block_x2, total_x2, n = self.sums[:4]
        peak, sampled = self.kernels.screen(sum_x, block_x2, total_x2, n, self.planes, *self.info.period, self.blacks,
                                            self.drift, step, *sample)
        self.sampled = tuple(a[:sampled] for a in sample)
        return self.size, (peak if self.size else 0.0), float(np.quantile(sample[0][:sampled], quantile)) if sampled \
            else 0.0

    def bin(self, grid: tuple[float, float, float], n_bins: int, subsampled: BinningParameters | None = None
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """As :meth:`ArrayChannel.bin` (without a subsample: :func:`channel_points` takes the arrays for one). The
        departure pattern comes first, from the pixels :meth:`screen` sampled (the same pixels, keys and means as
        :meth:`ArrayChannel.departures`' subsample, in bins by :func:`bin_index`), and with it the marks of the
        pixels the outlier pass will keep for sure (:func:`sure_bounds`)."""
        assert subsampled is None
        self.grid = tuple(float(g) for g in grid)  # the kernels' argument types
        key, signal, var, edge = self.sampled
        which, pattern_bins = (self.scratch.take((key.size,), np.int64) for _ in range(2))
        self.kernels.sample_bins(key, *self.grid, n_bins, edge, which, pattern_bins)
        self.sample = (pattern_bins, key, signal)  # the one-sided keys left out of the pattern
        self.found_pattern = self.grouped_pattern(n_bins, self.params.texture_min_sample)
        self.sure = sure_bounds(which, signal, var, self.grid, n_bins, self.moments.n_frames, self.params,
                                self.quantization_dn2, self.found_pattern)
        self.index = self.scratch.take((self.size,), INDEX_DTYPE)
        n_rows = int(self.planes[:, 2].sum())
        self.rows = (np.empty(n_rows, dtype=np.bool_), np.empty((n_rows, 2), dtype=np.int64))
        room = self.CONSTANT_ROOM
        while True:
            totals = (np.zeros(n_bins + 1, dtype=np.int64), np.zeros(n_bins + 1), np.zeros(n_bins + 1))
            constant = (np.empty(room, dtype=np.int64), np.empty(room))
            constants = self.kernels.bins(*self.sums, *self.grid, n_bins, CHUNK_PIXELS, self.index, *totals, self.sure,
                                          *constant, *self.rows, self.block_sums)
            if constants <= room:
                break
            room = constants
        self.constant = tuple(a[:constants] for a in constant)
        return totals[0][:n_bins], totals[1][:n_bins], totals[2][:n_bins]

    def line_blocks(self) -> dict[tuple[int, int], np.ndarray]:
        """Each plane's (position's) mean temporal variance (DN², before any drift correction) in the blocks
        :meth:`bin` measured (:func:`ptc.estimate.rowcol.position_block_variances`' floats); none without blocks."""
        _, down, across = self.block_sums.shape
        return {} if not down else {(int(r), int(c)): sums / ((h // down) * (w // across))
                                    for (r, c, h, w), sums in zip(self.planes, self.block_sums)}

    def grouped_pattern(self, n_bins: int, min_sample: int) -> Pattern:
        """:func:`departure_spread` of the sample (compiled)."""
        bounds = np.zeros(n_bins + 1, dtype=np.int64)
        departure, grouped_key = (self.scratch.take((self.sample[0].size,), np.float64) for _ in range(2))
        self.kernels.group(*self.sample, n_bins, bounds, departure, grouped_key)
        at, offset, spread = (np.empty(n_bins) for _ in range(3))
        found = self.kernels.spread(bounds, departure, grouped_key, int(min_sample), MAD_TO_SIGMA, at, offset, spread)
        return at[:found].copy(), offset[:found].copy(), spread[:found].copy()

    def pattern(self, n_bins: int, min_sample: int) -> Pattern:
        """As :meth:`ArrayChannel.pattern` (found by :meth:`bin`)."""
        return self.found_pattern if min_sample == self.params.texture_min_sample \
            else self.grouped_pattern(n_bins, min_sample)

    def rejected(self, n_bins: int, bins: Bins, n_frames: int, params: BinningParameters, quantization_dn2: float,
                 pattern: Pattern) -> list[np.ndarray]:
        """As :meth:`ArrayChannel.rejected`. The compiled pass interpolates one value per pixel as ``np.interp``
        does for grids that never fall; for any other grid the pixels' arrays are formed and numpy does it."""
        level, mean_var, ratios = bins
        at, offset, spread = pattern
        if not (rises(level) and (at.size == 0 or rises(at))):
            return self.arrays(n_bins).rejected(n_bins, bins, n_frames, params, quantization_dn2, pattern)
        where, signal = self.constant
        stuck = where[improbably_constant(np.ones(where.size, dtype=bool), expected_variance(signal, level, mean_var),
                                          n_frames, params.outlier_tail_probability, quantization_dn2)] \
            if where.size else where
        rejected = [np.zeros(n_bins, dtype=np.int64), np.zeros(n_bins), np.zeros(n_bins)]
        tables = (level, *interpolation_table(level, rising(level, mean_var)), at, *interpolation_table(at, spread),
                  *interpolation_table(at, offset))
        cuts = (float(quantization_dn2), 1.5 / n_frames, float(params.texture_sigma))
        low, _, root_step = self.grid
        edges = low + (np.arange(n_bins + 1) * root_step) ** 2
        bounds = outlier_bounds(edges, ratios[:n_bins], tables, *cuts)
        self.kernels.rejects(*self.sums, self.index, n_bins, ratios, *tables, stuck, *cuts, bounds,
                             trusted_marks(self.sure, bounds, n_bins), *self.rows, CHUNK_PIXELS, *rejected)
        return rejected

    def arrays(self, n_bins: int) -> ArrayChannel:
        """The channel as :class:`ArrayChannel`, screened and binned on this channel's grid."""
        rows, cols = self.info.period
        planes = [self.moments.subset(np.s_[r::rows, c::cols]) for r, c in self.positions]
        signal, key, var, constant = plane_arrays(planes, self.positions, self.info, None, self.drift)
        pixels = ArrayChannel(key, signal, var, constant, one_sided_positions([p.shape for p in planes]))
        pixels.screen(0.0)
        pixels.bin(self.grid, n_bins)
        return pixels


#: How far below the bins' estimated variance cut (and the variance under the texture cut) a pixel is marked kept
#: for sure (:func:`sure_bounds`): estimates from the sample lie within a fraction of a percent of the final values.
SURE_MARGIN = 0.98
#: About how many of the sampled pixels estimate the bins for :func:`sure_bounds` (all of a smaller sample).
SURE_SAMPLE = 250_000


def sure_bounds(which: np.ndarray, signal: np.ndarray, var: np.ndarray, grid: tuple[float, float, float], n_bins: int,
                n_frames: int, params: BinningParameters, quantization_dn2: float, pattern: Pattern) -> np.ndarray:
    """Per bin, the bounds :func:`ptc.estimate.fused.bins_of` marks the pixels it keeps for sure by (rows: the
    interval's low and high, a variance, a texture threshold, the offset range's low and high; an empty array
    when none can be estimated): :func:`outlier_bounds` of the bins estimated from a sample of pixels (bins
    ``which``, means ``signal``, variances ``var``; about :data:`SURE_SAMPLE` of them, evenly spaced) with their
    variances lowered by :data:`SURE_MARGIN`, on the final ``pattern``. Only where the final bounds hold these do the marks count (:func:`trusted_marks`), so the
    estimate decides how many pixels the outlier pass skips, never which are rejected."""
    step = max(1, which.size // SURE_SAMPLE)
    which, signal, var = which[::step], signal[::step], var[::step]
    counts = np.bincount(which, minlength=n_bins + 1)[:n_bins]
    filled = counts > 0
    if np.count_nonzero(filled) < 2:
        return np.zeros((6, 0))
    level = np.bincount(which, signal, minlength=n_bins + 1)[:n_bins][filled] / counts[filled]
    mean_var = np.bincount(which, var, minlength=n_bins + 1)[:n_bins][filled] / counts[filled]
    if not rises(level):
        return np.zeros((6, 0))
    low, high, root_step = grid
    ratios = np.full(n_bins, np.inf)
    ratios[filled] = SURE_MARGIN * outlier_ratios(n_frames, params.outlier_tail_probability,
                                                  shot_noise_slope(level, mean_var, high), level, mean_var)
    at, offset, spread = pattern
    tables = (level, *interpolation_table(level, SURE_MARGIN * rising(level, mean_var)), at,
              *interpolation_table(at, spread), *interpolation_table(at, offset))
    edges = low + (np.arange(n_bins + 1) * root_step) ** 2
    bounds = outlier_bounds(edges, ratios, tables, float(quantization_dn2), 1.5 / n_frames, float(params.texture_sigma))
    return np.ascontiguousarray(bounds[[0, 1, 2, 4, 6, 7]]) if bounds.shape[1] else np.zeros((6, 0))


def trusted_marks(sure: np.ndarray, bounds: np.ndarray, n_bins: int) -> np.ndarray:
    """Per bin (and the trash bin, last: never), whether the final :func:`outlier_bounds` ``bounds`` hold the marking
    bounds ``sure`` (:func:`sure_bounds`): its interval within theirs, its variance and texture threshold at most
    theirs, its offset range around theirs, so that a marked pixel is one the final tests keep at once."""
    trusted = np.zeros(n_bins + 1, dtype=np.bool_)
    if sure.shape[1] == n_bins and bounds.shape[1] == n_bins:
        trusted[:n_bins] = (sure[0] >= bounds[0]) & (sure[1] <= bounds[1]) & (sure[2] <= bounds[2]) \
            & (sure[3] <= bounds[4]) & (sure[4] <= bounds[6]) & (sure[5] >= bounds[7])
    return trusted


def interpolation_table(xp: np.ndarray, fp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The values ``fp`` over the grid ``xp`` and their slopes between grid points as ``np.interp`` forms them,
    (fp[j+1] − fp[j]) / (xp[j+1] − xp[j]), for :func:`ptc.estimate.fused.interp_into`."""
    values = np.ascontiguousarray(fp, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):  # a repeated grid point: its slope is never used
        return values, (values[1:] - values[:-1]) / (xp[1:] - xp[:-1])


#: Relative width added to the bounds of interpolated values (:func:`interpolated_range`): far above the few
#: ulps numpy's interpolation rounds by, far below any cut's resolution.
INTERPOLATION_SLACK = 1e-9


def interpolated_range(xp: np.ndarray, fp: np.ndarray, low: np.ndarray, high: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of ``np.interp(x, xp, fp)`` for x in each interval [low, high] (a piecewise linear function: the
    values at the ends and at the grid points between them), widened by :data:`INTERPOLATION_SLACK` × the
    largest |fp| for rounding."""
    ends = np.interp(low, xp, fp), np.interp(high, xp, fp)
    least, most = np.minimum(*ends), np.maximum(*ends)
    first, stop = np.searchsorted(xp, low, side="right"), np.searchsorted(xp, high, side="left")
    for shift in range(int(np.max(stop - first, initial=0))):
        inside = first + shift < stop
        values = fp[np.minimum(first + shift, fp.size - 1)]
        least = np.where(inside, np.minimum(least, values), least)
        most = np.where(inside, np.maximum(most, values), most)
    slack = INTERPOLATION_SLACK * float(np.max(np.abs(fp)))
    return least - slack, most + slack


def outlier_bounds(edges: np.ndarray, ratio: np.ndarray, tables: tuple, floor: float, temporal: float,
                   texture_sigma: float) -> np.ndarray:
    """Per bin, for the pixels whose mean and key lie in [edges[k − 1], edges[k + 2]] (rows 0, 1), bounds of the
    variance cut (rows 2, 3), of the texture cut (4, 5) and of the texture offset (6, 7) of :func:`outliers`,
    each formed from bounds of the interpolated values (:func:`interpolated_range`) by the cut's own rising
    operations (so the cut lies between them): :func:`ptc.estimate.fused.rejects_of` decides most pixels by
    them. An empty array (every pixel interpolated) when a table is not finite."""
    level, rise, rise_slopes, at, spread, spread_slopes, offset, offset_slopes = tables
    if not all(np.isfinite(a).all() for a in tables) or not (texture_sigma >= 0.0 and math.isfinite(texture_sigma)):
        return np.zeros((8, 0))
    n_bins = edges.size - 1
    k = np.arange(n_bins)
    low, high = edges[np.maximum(k - 1, 0)], edges[np.minimum(k + 2, n_bins)]
    least, most = interpolated_range(level, rise, low, high)
    spread_range = interpolated_range(at, spread, low, high) if at.size else (np.full(n_bins, -np.inf),) * 2
    offset_range = interpolated_range(at, offset, low, high) if at.size else (np.zeros(n_bins),) * 2
    with np.errstate(invalid="ignore", over="ignore"):
        cuts = least * ratio, most * ratio
    known = np.isfinite(ratio)
    variance = (np.where(known, np.minimum(*cuts), -np.inf), np.where(known, np.maximum(*cuts), np.inf))
    texture = [texture_sigma * np.maximum(np.sqrt(np.maximum(e, floor) * temporal), p)
               for e, p in zip((least, most), spread_range)]
    return np.ascontiguousarray(np.stack([low, high, *variance, *texture, *offset_range]))


def rises(grid: np.ndarray) -> bool:
    """Whether an interpolation grid has at least two points and never falls."""
    return grid.size >= 2 and bool(np.all(grid[1:] >= grid[:-1]))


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


def departure_spread(bounds: np.ndarray, departure: np.ndarray, sampled_key: np.ndarray, n_bins: int,
                     min_sample: int = 50) -> Pattern:
    """The fixed pattern of the pixels' departures from their neighbours (``signal − key``, DN), per bin:
    arrays of the bins' median key (DN), median departure (DN) and its robust standard deviation
    (MAD_TO_SIGMA · median absolute deviation, DN), for the bins with at least ``min_sample`` pixels in a
    regular subsample grouped by bin (``departure`` and ``sampled_key`` at [bounds[b]:bounds[b + 1]]:
    :meth:`ArrayChannel.departures`), the pixels whose key is one neighbour left out.

    The spread holds the temporal noise (√(1.5·v/N)) and what frames do not average away: PRNU·signal,
    DSNU, the scene's curvature over the two-pixel step. The medians keep it to the bulk of each bin,
    so edges and texture (a minority) stand out against it.
    """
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
    step = max(1, key.size // MAX_SAMPLE)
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
    from scipy import special  # ~0.14 s of import: not at start-up (the kernels' loader imports it beside the reading)

    shape = 4.0 * var ** 3 / third ** 2  # 4 / skewness²
    scale = np.sqrt(var / shape)
    return (k2 - shape * scale + scale * special.gammainccinv(shape, tail_probability)) / k2
