"""The compiled (numba) passes of :mod:`ptc.estimate.compiled`; importing this module imports numba.

A channel is binned in three passes over its CFA planes' exact integer sums (:class:`~ptc.accumulate.moments.
ExactMoments`), each pixel's mean, key and variance formed again in every pass from Σx and Σx² (a few
operations on two integers, cheaper than storing and re-reading three float64 arrays): :func:`screen_of`,
:func:`bins_of` and :func:`rejects_of`. They do :mod:`ptc.estimate.bins`' numpy floating-point operations
in the same order (no fused multiply-add, no reassociation; the bin sums in the same chunks, each in pixel
order), so the same floats; tests hold them equal bit for bit. The screen samples the pixels the departure
pattern is measured on, so the pattern and estimates of the outlier bounds are known before the binning pass,
which marks the pixels those bounds keep at once; the outlier pass reads again only the rows that hold a pixel
not marked, or marked in a bin whose final bounds do not hold the marking's (a change of speed, not of result).

Planes are given as rows of ``planes`` (r, c, height, width): the plane ``[r::row_step, c::column_step]``,
at least three pixels wide (the key is the mean of the row neighbours), concatenated in that order as
the numpy path concatenates them.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ptc.accumulate.fused import pairwise_sums
from ptc.estimate.compiled import SURE_BIT

#: Pixels of a row of a plane the kernels keep in cache (wider planes are refused by the caller).
MAX_WIDTH = 1 << 16


@numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def plane_row(sum_x, block_x2, total_x2, n, y, column, column_step, black, drift, in_float, signal, var,
              constant, raw):  # pragma: no cover — compiled; tested against numpy
    """One row (frame row ``y``, from ``column`` every ``column_step``) of :func:`ptc.estimate.bins.plane_statistics`
    into ``signal`` (black-subtracted mean, DN), ``var`` (variance less signal²·``drift``, DN²) and ``constant``
    (variance 0 before that), all of the row's width, and the variance before the drift's part into ``raw``: the mean
    as Σx / N − black, the variance as
    (N·Σx² − (Σx)²) / (N·(N − 1)) exact in int64 (the caller checks N²·max² < 2⁶²). With ``in_float`` and Σx² in one
    block (:func:`ptc.estimate.compiled.in_float`: N²·max² < 2⁵³) the numerator is formed in float64: N·Σx² and (Σx)²
    are then integers below 2⁵³, exact, and their difference rounds once, as the exact int64 difference does when
    converted (the same float; faster: that loop vectorizes)."""
    has_total = total_x2.shape[0] > 0
    frames = np.float64(n)
    denominator = np.float64(n * (n - 1))
    if in_float and not has_total:
        sums, squares = sum_x[y], block_x2[y]
        for j in range(signal.size):
            x = column + j * column_step
            s1 = np.float64(sums[x])
            level = s1 / frames - black
            v = (np.float64(squares[x]) * frames - s1 * s1) / denominator
            constant[j] = v == 0.0
            signal[j] = level
            raw[j] = v
            var[j] = v - level * level * drift if drift != 0.0 else v
        return
    for j in range(signal.size):
        x = column + j * column_step
        s1 = np.int64(sum_x[y, x])
        s2 = np.int64(block_x2[y, x])
        if has_total:
            s2 += np.int64(total_x2[y, x])
        level = np.float64(sum_x[y, x]) / frames - black
        v = np.float64(s2 * n - s1 * s1) / denominator
        constant[j] = v == 0.0
        raw[j] = v
        if drift != 0.0:
            v = v - level * level * drift
        signal[j] = level
        var[j] = v


@numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def row_keys(signal, key):  # pragma: no cover — compiled; tested against numpy
    """:func:`ptc.estimate.bins.neighbour_mean` of one row (at least three pixels)."""
    width = signal.size
    key[0] = signal[1]
    for j in range(1, width - 1):
        key[j] = (signal[j - 1] + signal[j + 1]) * 0.5
    key[width - 1] = signal[width - 2]


@numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def row_bins(key, low, high, root_step, n_bins, index):  # pragma: no cover — compiled; tested against numpy
    """Each pixel's bin into ``index`` by :func:`ptc.estimate.bins.bin_index`'s operations (√max(key − low, 0) /
    ``root_step``, at most ``n_bins`` − 1, truncated; ``n_bins`` for a key outside [low, high]): correctly rounded
    square root and division, so the same bins. Every key formed from exact sums is finite
    (:meth:`ptc.estimate.bins.SumsChannel.of`); one loop with no branch on the data, so it vectorizes."""
    top = np.float64(n_bins - 1)
    for j in range(key.size):
        value = key[j]
        root = min(np.sqrt(max(value - low, 0.0)) / root_step, top)
        index[j] = n_bins if (value < low or value > high) else np.int64(root)


@numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def sample_bins(key, low, high, root_step, n_bins, edge, index, pattern_index
                ):  # pragma: no cover — compiled; tested against numpy
    """:func:`row_bins` of the sampled keys into ``index``, and into ``pattern_index`` the same with ``n_bins`` where
    ``edge`` (a one-sided key: left out of the departure pattern, :meth:`ptc.estimate.bins.SumsChannel.bin`)."""
    row_bins(key, low, high, root_step, n_bins, index)
    for j in range(key.size):
        pattern_index[j] = n_bins if edge[j] else index[j]


@numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def screen_of(sum_x, block_x2, total_x2, n, planes, row_step, column_step, blacks, drift, step, sample, sample_signal,
              sample_var, sample_edge):  # pragma: no cover — compiled; tested against numpy
    """For a channel of exact sums (every pixel finite, :meth:`ptc.estimate.bins.SumsChannel.of`): its largest mean
    (Σx / N − black rises with Σx, so the mean of the largest Σx), and of every ``step``-th pixel (in the planes'
    concatenation) the key (:func:`row_keys`) into ``sample`` (:func:`ptc.estimate.bins.low_cut`'s subsample), the
    mean into ``sample_signal`` (as :func:`plane_row` forms it: :func:`ptc.estimate.bins.departure_spread`'s
    subsample), the variance less signal²·``drift`` into ``sample_var`` (in float64: an estimate, for
    :meth:`ptc.estimate.bins.SumsChannel.bin`'s bounds) and whether it is a first or last pixel of a row (a one-sided
    key) into ``sample_edge``; returns (largest mean, pixels sampled)."""
    has_total = total_x2.shape[0] > 0
    frames = np.float64(n)
    denominator = np.float64(n * (n - 1))
    peak = -np.inf
    sampled = 0
    p = 0  # the next sampled pixel's position
    start = 0  # the row's first position
    for q in range(planes.shape[0]):
        r, c, height, width = planes[q, 0], planes[q, 1], planes[q, 2], planes[q, 3]
        black = blacks[q]
        top = np.int64(0)
        for i in range(height):
            y = r + i * row_step
            for j in range(width):
                value = np.int64(sum_x[y, c + j * column_step])
                if value > top:
                    top = value
            while p < start + width:
                j = p - start
                if j == 0:
                    key = np.float64(sum_x[y, c + column_step]) / frames - black
                elif j == width - 1:
                    key = np.float64(sum_x[y, c + (width - 2) * column_step]) / frames - black
                else:
                    left = np.float64(sum_x[y, c + (j - 1) * column_step]) / frames - black
                    right = np.float64(sum_x[y, c + (j + 1) * column_step]) / frames - black
                    key = (left + right) * 0.5
                x = c + j * column_step
                s1 = np.float64(sum_x[y, x])
                level = s1 / frames - black
                sample[sampled] = key
                sample_signal[sampled] = level
                s2 = np.float64(block_x2[y, x]) + (np.float64(total_x2[y, x]) if has_total else 0.0)
                sample_var[sampled] = (s2 * frames - s1 * s1) / denominator - level * level * drift
                sample_edge[sampled] = j == 0 or j == width - 1
                sampled += 1
                p += step
            start += width
        if height * width > 0:
            level = np.float64(top) / frames - black
            if level > peak:
                peak = level
    return peak, sampled


#: The bit of a pixel's bin index (:data:`ptc.estimate.compiled.INDEX_DTYPE`) that marks it kept for sure
#: (:func:`bins_of`); bins are numbered below it.
SURE = SURE_BIT


@numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def flush_partials(counts, sum_signal, sum_var, partial_counts, partial_signal, partial_var):  # pragma: no cover
    """Add one chunk's partial bin sums to the totals and empty them: the chunked summation order of the
    numpy path's bin sums, shared by :func:`bins_of` and :func:`rejects_of`."""
    for b in range(counts.size):
        counts[b] += partial_counts[b]
        sum_signal[b] += partial_signal[b]
        sum_var[b] += partial_var[b]
    partial_counts[:] = 0
    partial_signal[:] = 0.0
    partial_var[:] = 0.0


@numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def bins_of(sum_x, block_x2, total_x2, n, planes, row_step, column_step, blacks, drift, in_float, low, high,
            root_step, n_bins, chunk, index, counts, sum_signal, sum_var, sure, constant_at, constant_signal,
            row_unmarked, row_marked, line_blocks):  # pragma: no cover — compiled; tested against numpy
    """Bin a channel's pixels (:func:`row_bins`) into ``index`` (flat, the planes' concatenation) and add, per bin
    (``n_bins`` + 1 with the trash bin), the count, Σmean and Σvariance to ``counts``, ``sum_signal``, ``sum_var``
    as :func:`ptc.estimate.bins.bin_sums` adds them (per ``chunk`` of pixels a fresh partial sum in pixel order,
    then added to the totals; a bin's running sums held while the pixels stay in it, the same additions). The
    position and mean of each constant pixel in a bin go to ``constant_at``, ``constant_signal`` while they have
    room; returns how many constant pixels are in bins.

    ``sure`` (rows per bin: the interval's low and high, a variance, a texture threshold, the offset range's low
    and high; none: no marks) marks with :data:`SURE` in ``index`` each pixel that is not constant, whose mean and
    key lie in its bin's interval, whose variance is at most the bin's and (unless one-sided) whose departure
    from its key, less any offset in the range, is within the texture threshold: :func:`rejects_of` keeps such a
    pixel without looking at it again where its bin's final bounds hold these (:meth:`ptc.estimate.bins.
    SumsChannel.rejected`). Per row (of the planes' concatenation) ``row_unmarked`` is set when a pixel in a bin is
    not marked, and ``row_marked`` the lowest and highest bin of its pixels in bins (``n_bins``, −1: none; the marked
    pixels' bins lie between), so that the outlier pass knows the rows it must read without reading the index.

    ``line_blocks`` (planes, blocks down, blocks across; none: no blocks) gets each plane's Σ of the variances before
    the drift's part in each block, as :func:`block_variances_of` sums them (the line noise's, measured here so that
    no other pass reads the sums for them)."""
    signal = np.empty(MAX_WIDTH)
    var = np.empty(MAX_WIDTH)
    raw = np.empty(MAX_WIDTH)
    key = np.empty(MAX_WIDTH)
    constant = np.empty(MAX_WIDTH, dtype=np.bool_)
    row_index = np.empty(MAX_WIDTH, dtype=np.int64)
    marking = sure.shape[1] > 0
    nodes = np.zeros((64, 3), dtype=np.int64)
    values = np.zeros((64, 2))
    line_blocks[:, :, :] = 0.0
    bins = counts.size
    partial_counts = np.zeros(bins, dtype=np.int64)
    partial_signal = np.zeros(bins)
    partial_var = np.zeros(bins)
    constants = 0
    p = 0
    flush = chunk
    held = n_bins  # the bin whose running sums are held in held_count, held_signal, held_var
    held_count = 0
    held_signal = 0.0
    held_var = 0.0
    lowest, highest, variance, texture, least, most = np.inf, -np.inf, -np.inf, -np.inf, 0.0, 0.0  # held bin's marks
    row = 0
    for q in range(planes.shape[0]):
        r, c, height, width = planes[q, 0], planes[q, 1], planes[q, 2], planes[q, 3]
        for i in range(height):
            plane_row(sum_x, block_x2, total_x2, n, r + i * row_step, c, column_step, blacks[q], drift,
                      in_float, signal[:width], var[:width], constant[:width], raw[:width])
            row_blocks(raw, i, height, width, line_blocks[q], nodes, values)
            row_keys(signal[:width], key[:width])
            row_bins(key[:width], low, high, root_step, n_bins, row_index[:width])
            unmarked = False
            first_bin = last_bin = held  # the row's bins lie within: its first pixel's is the held one or a new one
            for j in range(width):
                k = row_index[j]
                if p == flush or k != held:
                    partial_counts[held] = held_count
                    partial_signal[held] = held_signal
                    partial_var[held] = held_var
                    if p == flush:
                        flush_partials(counts, sum_signal, sum_var, partial_counts, partial_signal, partial_var)
                        flush += chunk
                    held = k
                    first_bin, last_bin = min(first_bin, k), max(last_bin, k)
                    held_count = partial_counts[k]
                    held_signal = partial_signal[k]
                    held_var = partial_var[k]
                    if marking:  # the held bin's marking bounds (none for the trash bin)
                        lowest, highest, variance, texture, least, most = \
                            (sure[0, k], sure[1, k], sure[2, k], sure[3, k], sure[4, k], sure[5, k]) if k < n_bins \
                            else (np.inf, -np.inf, -np.inf, -np.inf, 0.0, 0.0)
                s, x, v = signal[j], key[j], var[j]
                held_count += 1
                held_signal += s
                held_var += v
                mark = 0
                if marking and not constant[j]:
                    departure = s - x
                    if (lowest <= s) & (s <= highest) & (lowest <= x) & (x <= highest) & (v <= variance) \
                            & ((not 0 < j < width - 1) | (max(abs(departure - most), abs(departure - least)) <= texture)):
                        mark = SURE
                if mark == 0 and k < n_bins:
                    unmarked = True
                index[p] = k | mark
                if constant[j] and k < n_bins:
                    if constants < constant_at.size:
                        constant_at[constants] = p
                        constant_signal[constants] = s
                    constants += 1
                p += 1
            row_unmarked[row] = unmarked
            row_marked[row, 0] = first_bin if first_bin < n_bins else n_bins
            row_marked[row, 1] = min(last_bin, n_bins - 1) if first_bin < n_bins else -1
            row += 1
    partial_counts[held] = held_count
    partial_signal[held] = held_signal
    partial_var[held] = held_var
    for b in range(bins):
        counts[b] += partial_counts[b]
        sum_signal[b] += partial_signal[b]
        sum_var[b] += partial_var[b]
    return constants


@numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def row_blocks(raw, i, height, width, out, nodes, values):  # pragma: no cover — compiled; tested against numpy
    """Add row ``i`` of a plane (``height`` × ``width``) to its blocks' sums ``out`` (blocks down, blocks across;
    none: nothing) as :func:`block_variances_of` does: each block's segment of ``raw`` by numpy's pairwise summation
    (two blocks side by side), rows past the last whole block left out."""
    down_blocks, across_blocks = out.shape[0], out.shape[1]
    if down_blocks == 0 or across_blocks == 0:
        return
    block_height, block_width = height // down_blocks, width // across_blocks
    if block_height == 0 or block_width == 0 or i >= block_height * down_blocks:
        return
    down = i // block_height
    for first in range(0, across_blocks, 2):
        pair = min(2, across_blocks - first)
        left_start = first * block_width
        right_start = (first + pair - 1) * block_width
        left, right = pairwise_sums(raw[left_start:left_start + block_width], raw[right_start:right_start + block_width],
                                    0, block_width, nodes, values)
        out[down, first] += left
        if pair == 2:
            out[down, first + 1] += right


@numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def group_by_bin(which, key, signal, n_bins, bounds, departure, grouped_key):  # pragma: no cover — compiled; tested
    """The values with ``which`` below ``n_bins`` grouped by it in their order: bin b's departures (signal − key)
    and keys go to ``departure`` and ``grouped_key`` [bounds[b]:bounds[b + 1]]."""
    bounds[:] = 0
    for s in range(which.size):
        if which[s] < n_bins:
            bounds[which[s] + 1] += 1
    for k in range(n_bins):
        bounds[k + 1] += bounds[k]
    fill = bounds[:n_bins].copy()
    held = n_bins  # the bin whose next place is held in ``at`` (neighbouring values share a bin)
    at = 0
    for s in range(which.size):
        k = which[s]
        if k < n_bins:
            if k != held:
                if held < n_bins:
                    fill[held] = at
                held = k
                at = fill[k]
            departure[at] = signal[s] - key[s]
            grouped_key[at] = key[s]
            at += 1


@numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def interp_into(x, xp, fp, slopes, out):  # pragma: no cover — compiled; tested against numpy
    """``out = np.interp(x, xp, fp)`` for a non-decreasing ``xp`` of at least two points, with ``slopes[j]`` =
    (fp[j+1] − fp[j]) / (xp[j+1] − xp[j]) as numpy forms them: per value the last j with xp[j] ≤ x (looked
    for beside the previous value's first: neighbours are alike; else by bisection), then numpy's formula
    and its fallbacks (left fp[0], right and at the end fp[−1], NaN for NaN)."""
    last = xp.size - 1
    j = 0
    for i in range(x.size):
        v = x[i]
        if v != v or v < xp[0] or v >= xp[last]:
            out[i] = v if v != v else (fp[0] if v < xp[0] else fp[last])
            continue
        # xp[0] <= v < xp[last]: one j in [0, last) with xp[j] <= v < xp[j + 1]
        if xp[j] <= v:
            if v >= xp[j + 1]:
                j = j + 1 if v < xp[j + 2] else bisect(xp, v)
        else:
            j = j - 1 if v >= xp[j - 1] else bisect(xp, v)
        if xp[j] == v:
            out[i] = fp[j]
            continue
        r = slopes[j] * (v - xp[j]) + fp[j]
        if r != r:  # numpy: NaN one way, try the other
            r = slopes[j] * (v - xp[j + 1]) + fp[j + 1]
            if r != r and fp[j] == fp[j + 1]:
                r = fp[j]
        out[i] = r


@numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def bisect(xp, v):  # pragma: no cover — compiled; tested against numpy
    """The j with xp[j] <= v < xp[j + 1] of a non-decreasing ``xp`` with xp[0] <= v < xp[−1]."""
    lo, hi = 0, xp.size - 1
    while hi - lo > 1:
        mid = (lo + hi) >> 1
        if v < xp[mid]:
            hi = mid
        else:
            lo = mid
    return lo


@numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def nan_maximum(a, b):  # pragma: no cover — compiled; tested against numpy
    """``np.maximum(a, b)`` of two floats: NaN when either is."""
    return a if (a >= b or a != a) else b


@numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def rejects_of(sum_x, block_x2, total_x2, n, planes, row_step, column_step, blacks, drift, in_float, index, n_bins,
               ratio, level, rise, rise_slopes, at, spread, spread_slopes, offset, offset_slopes, stuck, floor, temporal,
               texture_sigma, bounds, trusted, row_unmarked, row_marked, chunk, counts, sum_signal, sum_var
               ):  # pragma: no cover — compiled; tested
    """:func:`ptc.estimate.bins.outliers` of every pixel of a channel in a bin (``index``: :func:`bins_of`), and the
    bin sums of the rejected ones (count, mean, variance; per ``chunk`` a fresh partial sum in pixel order, then
    added to ``counts``, ``sum_signal``, ``sum_var``). ``ratio`` per bin (the trash bin's last); the expected
    variance interpolated at the mean over (``level``, ``rise``); the texture pattern at the key over ``at``
    (``spread``, ``offset``; none when ``at`` is empty); slopes as :func:`interp_into` takes them; ``stuck`` the
    sorted positions of the improbably constant pixels; ``floor`` the quantization variance, ``temporal`` 1.5/N.
    The first and last pixel of a row (a one-sided key) are spared the texture test.

    ``bounds`` (rows of :func:`ptc.estimate.bins.outlier_bounds`, per bin; none: every pixel interpolated)
    decide most pixels without interpolating: for a pixel whose mean and key lie in its bin's interval, the
    tests' thresholds lie between the bounds (each formed by the same rising operations from bounds of the
    interpolated values), so a variance at or below the lower one, or above the upper one, and a departure
    within the lower texture threshold, decide as the interpolated values would; any other pixel is
    interpolated. A pixel that is not constant (so not stuck) and not one-sided, inside its bin's interval, with a
    variance at or below the lower bound and a departure within the lower texture threshold is kept at once (the
    same decision, tested without a branch per bound). A pixel :func:`bins_of` marked (:data:`SURE`) in a bin whose
    ``trusted`` is set (its final bounds hold the marking's) is kept without being looked at again, and a row of such
    pixels (and the trash bin's) without being read (its partial sums flushed as they would have been): a row
    without ``row_unmarked`` whose bins (``row_marked``: lowest, highest) are all trusted."""
    signal = np.empty(MAX_WIDTH)
    var = np.empty(MAX_WIDTH)
    raw = np.empty(MAX_WIDTH)  # the variances before the drift's part: not used here
    key = np.empty(MAX_WIDTH)
    constant = np.empty(MAX_WIDTH, dtype=np.bool_)
    scratch = np.empty(1)
    textured = at.size > 0
    bounded = bounds.shape[1] > 0
    bins = counts.size
    partial_counts = np.zeros(bins, dtype=np.int64)
    partial_signal = np.zeros(bins)
    partial_var = np.zeros(bins)
    next_stuck = 0
    p = 0
    flush = chunk
    untrusted_below = np.zeros(n_bins + 1, dtype=np.int64)  # how many of the bins below b are not trusted
    for b in range(n_bins):
        untrusted_below[b + 1] = untrusted_below[b] + (0 if trusted[b] else 1)
    row = -1
    for q in range(planes.shape[0]):
        r, c, height, width = planes[q, 0], planes[q, 1], planes[q, 2], planes[q, 3]
        for i in range(height):
            row += 1
            first_marked, last_marked = row_marked[row, 0], row_marked[row, 1]
            looked = row_unmarked[row] or (first_marked <= last_marked
                                           and untrusted_below[last_marked + 1] > untrusted_below[first_marked])
            if not looked:
                while flush < p + width:
                    flush_partials(counts, sum_signal, sum_var, partial_counts, partial_signal, partial_var)
                    flush += chunk
                p += width
                continue
            plane_row(sum_x, block_x2, total_x2, n, r + i * row_step, c, column_step, blacks[q], drift,
                      in_float, signal[:width], var[:width], constant[:width], raw[:width])
            row_keys(signal[:width], key[:width])
            for j in range(width):
                if p == flush:
                    flush_partials(counts, sum_signal, sum_var, partial_counts, partial_signal, partial_var)
                    flush += chunk
                k = np.int64(index[p])
                if (k & SURE) != 0 and trusted[k & (SURE - 1)]:
                    p += 1
                    continue
                k &= SURE - 1
                if k < n_bins:
                    s, x, v = signal[j], key[j], var[j]
                    if bounded and not constant[j] and 0 < j < width - 1:  # most pixels: kept, as decided below
                        departure = s - x
                        above = departure - bounds[7, k]
                        below = departure - bounds[6, k]
                        if (bounds[0, k] <= s) & (s <= bounds[1, k]) & (bounds[0, k] <= x) & (x <= bounds[1, k]) \
                                & (v <= bounds[2, k]) & (max(abs(above), abs(below)) <= bounds[4, k]):
                            p += 1
                            continue
                    while next_stuck < stuck.size and stuck[next_stuck] < p:
                        next_stuck += 1
                    is_stuck = next_stuck < stuck.size and stuck[next_stuck] == p
                    spared = not (0 < j < width - 1)
                    decided = False
                    outlier = False
                    if bounded and bounds[0, k] <= s <= bounds[1, k] and bounds[0, k] <= x <= bounds[1, k]:
                        if v > bounds[3, k]:
                            outlier = decided = True
                        elif v <= bounds[2, k]:
                            if is_stuck:
                                outlier = decided = True
                            elif spared:
                                decided = True
                            else:
                                departure = s - x
                                above = departure - bounds[7, k]  # the largest offset: the lowest departure
                                below = departure - bounds[6, k]
                                if max(abs(above), abs(below)) <= bounds[4, k]:
                                    decided = True
                                elif not (above <= 0.0 <= below) and min(abs(above), abs(below)) > bounds[5, k]:
                                    outlier = decided = True
                    if not decided:
                        interp_into(signal[j:j + 1], level, rise, rise_slopes, scratch)
                        e = scratch[0]
                        outlier = v > e * ratio[k] or is_stuck
                        if not outlier and not spared:
                            sigma = math.sqrt(nan_maximum(e, floor) * temporal)
                            departure = s - x
                            if textured:
                                interp_into(key[j:j + 1], at, spread, spread_slopes, scratch)
                                sigma = nan_maximum(sigma, scratch[0])
                                interp_into(key[j:j + 1], at, offset, offset_slopes, scratch)
                                departure -= scratch[0]
                            outlier = abs(departure) > sigma * texture_sigma
                    if outlier:
                        partial_counts[k] += 1
                        partial_signal[k] += s
                        partial_var[k] += v
                p += 1
    for b in range(bins):
        counts[b] += partial_counts[b]
        sum_signal[b] += partial_signal[b]
        sum_var[b] += partial_var[b]


#: Buckets of :func:`kth`'s search.
BUCKETS = 1024


@numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def kth(values, k, scratch):  # pragma: no cover — compiled; tested against numpy
    """The k-th smallest (0-based) of the finite ``values``: the values are counted into 1024 buckets spaced
    evenly between their least and largest (a bucket's number rises with the value: each bucket's values lie
    above the lower buckets'), and the search goes on among the values of the bucket that holds the k-th;
    once they are few, or all equal, it ends by sorting them. ``scratch`` holds as many values."""
    n = values.size
    source = values
    while True:
        least = source[0]
        most = source[0]
        for i in range(1, n):
            least = min(least, source[i])
            most = max(most, source[i])
        scale = BUCKETS / (most - least) if most > least else 0.0
        if least == most or n <= 32 or not (0.0 < scale < np.inf):
            for i in range(n):
                scratch[i] = source[i]
            return least if least == most else np.sort(scratch[:n])[k]
        counts = np.zeros(BUCKETS + 1, dtype=np.int64)
        for i in range(n):
            counts[min(int((source[i] - least) * scale), BUCKETS)] += 1
        below = 0
        chosen = 0
        while below + counts[chosen] <= k:
            below += counts[chosen]
            chosen += 1
        kept = 0
        for i in range(n):
            if min(int((source[i] - least) * scale), BUCKETS) == chosen:
                scratch[kept] = source[i]
                kept += 1
        k -= below
        n = kept
        source = scratch[:n].copy()


@numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def median_of(values, scratch):  # pragma: no cover — compiled; tested against numpy
    """``np.median(values)`` of finite values (at least one): the middle value, or the mean of the two middle
    ones, summed from 0.0 as numpy's mean sums them. ``scratch`` holds as many values."""
    n = values.size
    k = n // 2
    if n % 2:
        return (0.0 + kth(values, k, scratch)) / 1.0
    lower = kth(values, k - 1, scratch)
    upper = np.inf  # the k-th: lower again when more than k values are at most lower, else the next larger value
    at_most = 0
    for i in range(n):
        if values[i] <= lower:
            at_most += 1
        elif values[i] < upper:
            upper = values[i]
    if at_most > k:
        upper = lower
    return ((0.0 + lower) + upper) / 2.0


@numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def spread_of(bounds, departure, grouped_key, min_sample, scale, at, offset, spread
              ):  # pragma: no cover — compiled; tested against numpy
    """:func:`ptc.estimate.bins.departure_spread` of grouped values (:func:`group_by_bin`): for each bin with at
    least ``min_sample`` values, in order, the median key, the median departure and ``scale`` × the median
    absolute deviation from it into ``at``, ``offset``, ``spread``; returns how many bins."""
    largest = 0
    for b in range(bounds.size - 1):
        largest = max(largest, bounds[b + 1] - bounds[b])
    scratch = np.empty(largest)
    deviation = np.empty(largest)
    found = 0
    for b in range(bounds.size - 1):
        first, last = bounds[b], bounds[b + 1]
        if last - first < max(min_sample, 1):
            continue
        values = departure[first:last]
        centre = median_of(values, scratch)
        at[found] = median_of(grouped_key[first:last], scratch)
        for i in range(last - first):
            deviation[i] = abs(values[i] - centre)
        offset[found] = centre
        spread[found] = scale * median_of(deviation[:last - first], scratch)
        found += 1
    return found


@numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def block_variances_of(sum_x, block_x2, total_x2, n, in_float, row, column, row_step, column_step, height, width, out
                       ):  # pragma: no cover — compiled; tested against numpy
    """Σ of the temporal variances (as :func:`plane_row` forms them, before any drift correction; with ``in_float``
    its numerator in float64) in each ``height`` × ``width`` block of the plane ``[row::row_step, column::column_step]``
    into ``out`` (blocks down, blocks across), as :func:`ptc.estimate.rowcol.block_means` sums them: per block, each
    of its rows' segment by numpy's pairwise summation (two blocks' segments side by side), added row by row to 0.0."""
    has_total = total_x2.shape[0] > 0
    frames = np.float64(n)
    denominator = np.float64(n * (n - 1))
    segments = np.empty((2, width))
    nodes = np.zeros((64, 3), dtype=np.int64)
    values = np.zeros((64, 2))
    across_blocks = out.shape[1]
    out[:, :] = 0.0
    for down in range(out.shape[0]):
        for i in range(height):
            y = row + (down * height + i) * row_step
            for first in range(0, across_blocks, 2):
                pair = min(2, across_blocks - first)
                for side in range(pair):
                    if in_float and not has_total:  # exact as in plane_row, and this loop vectorizes
                        sums, squares = sum_x[y], block_x2[y]
                        for j in range(width):
                            x = column + ((first + side) * width + j) * column_step
                            s = np.float64(sums[x])
                            segments[side, j] = (np.float64(squares[x]) * frames - s * s) / denominator
                        continue
                    for j in range(width):
                        x = column + ((first + side) * width + j) * column_step
                        s1 = np.int64(sum_x[y, x])
                        s2 = np.int64(block_x2[y, x])
                        if has_total:
                            s2 += np.int64(total_x2[y, x])
                        segments[side, j] = np.float64(s2 * n - s1 * s1) / denominator
                left, right = pairwise_sums(segments[0], segments[pair - 1], 0, width, nodes, values)
                out[down, first] += left
                if pair == 2:
                    out[down, first + 1] += right
