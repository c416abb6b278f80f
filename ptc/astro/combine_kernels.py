"""Compiled (numba) kernel of :mod:`ptc.astro.combine` for integer stacks; importing this module imports numba.

``sort_columns`` sorts every column of an (N, P) stack (row j: frame j, column p: pixel p) in place with a
sorting network: Batcher's odd–even merge sort for the next power of two above N, the comparators that
reach past N dropped (:func:`network`; ~180 comparators for N = 30). Each comparator (i, j) puts
min/max of rows i and j into rows i and j for a block of :data:`BLOCK_PIXELS` columns at a time (the
block's N rows stay in cache), a loop without branches that the compiler vectorizes across pixels —
~10× faster than sorting each short column on its own (numpy's ``sort(axis=0)``, or insertion sort).
Integers have one sorted order, so the result is exactly numpy's (tests/test_combine_kernels.py holds them
equal for every N from 2 to :data:`MAX_FRAMES`).

The winsorization kernels (``winsorized_step``, ``winsorized_iterations``) run a rejection round on every
pixel of a chunk, vectorized across pixels; ``reject_rounds`` runs the later rounds of the few pixels that
lose values, one pixel at a time (each round there is a handful of operations on ≤ N values, which numpy
spent most of its time dispatching: ~12 → ~4 ms per 30 × 68 000-pixel band, winsorized). Every kernel
repeats its numpy twin's operations in the same order and types, so the results are equal bit for bit
(tests/test_combine_kernels.py).
"""

from __future__ import annotations

from functools import cache

import numba
import numpy as np

#: Largest N the kernel takes (543 comparators at N = 64); larger stacks use numpy.
MAX_FRAMES = 64
#: Columns sorted together: 30 frames × 4096 columns of uint16 are 240 KiB, within a core's L2 cache.
BLOCK_PIXELS = 4096
#: Columns winsorized together (:func:`winsorized_iterations`): their values and weights, 30 × 1024 × 8 bytes.
ITERATION_BLOCK = 1024


@cache
def network(n: int) -> np.ndarray:
    """The comparators (i < j) of Batcher's odd–even merge sort for ``n`` values, in order, shape (K, 2):
    the network for the next power of two, with the comparators touching an index ≥ n left out (as if those
    values were +∞, which no comparator moves)."""
    size = 1 << max(n - 1, 0).bit_length()
    pairs = []
    p = 1
    while p < size:
        k = p
        while k >= 1:
            for j in range(k % p, size - k, 2 * k):
                for i in range(min(k, size - j - k)):
                    if (i + j) // (2 * p) == (i + j + k) // (2 * p) and i + j + k < n:
                        pairs.append((i + j, i + j + k))
            k //= 2
        p *= 2
    return np.array(pairs, np.int64).reshape(-1, 2)


def sort_columns(values: np.ndarray) -> None:
    """Sort each column of the C-contiguous (N, P) integer array ``values`` in place (2 ≤ N ≤ MAX_FRAMES)."""
    _network_sort(values, network(values.shape[0]), BLOCK_PIXELS)


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _network_sort(values, pairs, block):  # pragma: no cover — compiled; tested against np.sort
    """Apply the comparators ``pairs`` to every column of ``values``, ``block`` columns at a time."""
    p = values.shape[1]
    for start in range(0, p, block):
        stop = min(start + block, p)
        for k in range(pairs.shape[0]):
            low = values[pairs[k, 0], start:stop]
            high = values[pairs[k, 1], start:stop]
            for q in range(stop - start):
                a = low[q]
                b = high[q]
                low[q] = min(a, b)
                high[q] = max(a, b)


@numba.njit(inline="always")
def _maximum(a, b):  # pragma: no cover — compiled
    """numpy's ``maximum`` for one pair: ``a`` when ``a ≥ b`` or ``a`` is NaN, else ``b``."""
    return a if (a >= b or a != a) else b


@numba.njit(inline="always")
def _minimum(a, b):  # pragma: no cover — compiled
    """numpy's ``minimum`` for one pair: ``a`` when ``a ≤ b`` or ``a`` is NaN, else ``b``."""
    return a if (a <= b or a != a) else b


@numba.njit(inline="always")
def _scale(sum1, sum2, n, floor, correction):  # pragma: no cover — compiled
    """max(correction · sqrt(max(Σx² − (Σx)²/n, 0)/(n − 1)), floor), in :func:`ptc.astro.combine.winsorized_step`'s
    operation order."""
    return _maximum(correction * np.sqrt(_maximum(sum2 - sum1 * sum1 / n, 0.0) / (n - 1)), floor)


@numba.njit(cache=True, nogil=True, boundscheck=False)
def winsorized_step(d, centre, sigma, n, floor, lo, hi, clip, correction):  # pragma: no cover — compiled
    """:func:`ptc.astro.combine.winsorized_step` in one pass over the float32 (N, P) ``d``: per column every value
    clipped at centre ± float32(clip·sigma) (float32 ``centre``) and multiplied by 1 inside rows [lo, hi), 0
    outside (float32, as numpy's ``clipped *= inside``), their float64 sums taken row by row (numpy's order
    along axis 0), the scale as :func:`_scale`."""
    rows, p = d.shape
    low = np.empty(p, np.float32)
    high = np.empty(p, np.float32)
    for q in range(p):
        bound = np.float32(clip * sigma[q])
        low[q] = centre[q] - bound
        high[q] = centre[q] + bound
    sum1 = np.zeros(p)
    sum2 = np.zeros(p)
    for i in range(rows):
        row = d[i]
        for q in range(p):
            inside = np.float32(1.0) if (lo[q] <= i and i < hi[q]) else np.float32(0.0)
            x = np.float64(_minimum(_maximum(row[q], low[q]), high[q]) * inside)  # as numpy: 0 · ∞ is NaN
            sum1[q] += x
            sum2[q] += x * x
    out = np.empty(p)
    for q in range(p):
        out[q] = _scale(sum1[q], sum2[q], n[q], floor, correction)
    return out


@numba.njit(nogil=True, boundscheck=False)
def _iterate_block(values, inside, m, count, centre, old, stop, use_stop, steps, tolerance, clip, correction, floor,
                   out):  # pragma: no cover — compiled
    """Up to ``steps`` winsorization steps of the first ``m`` columns of a block (``values`` and their weights
    ``inside``: (N, block) float32; per column k its ``count`` of values, float32 ``centre`` and start scale
    ``old``, overwritten), all columns together (vectorized across them): each column's scale ``out[k]`` is kept
    from the step where it moved by no more than ``tolerance`` relative or (``use_stop``) reached ``stop[k]``;
    a column of one value keeps its start."""
    rows = values.shape[0]
    low = np.empty(m, np.float32)
    high = np.empty(m, np.float32)
    active = np.empty(m, np.bool_)
    sum1 = np.empty(m)
    sum2 = np.empty(m)
    moving = 0
    for k in range(m):
        out[k] = old[k]
        active[k] = count[k] > 1
        moving += active[k]
    for _ in range(steps):
        if moving == 0:
            break
        for k in range(m):
            bound = np.float32(clip * old[k])
            low[k] = centre[k] - bound
            high[k] = centre[k] + bound
            sum1[k] = 0.0
            sum2[k] = 0.0
        for i in range(rows):
            for k in range(m):
                x = np.float64(_minimum(_maximum(values[i, k], low[k]), high[k]) * inside[i, k])
                sum1[k] += x
                sum2[k] += x * x
        for k in range(m):
            if not active[k]:
                continue
            new = _scale(sum1[k], sum2[k], count[k], floor, correction)
            out[k] = new
            if not (abs(new - old[k]) > tolerance * old[k]) or (use_stop and not (new < stop[k])):
                active[k] = False
                moving -= 1
            else:
                old[k] = new


@numba.njit(cache=True, nogil=True, boundscheck=False)
def winsorized_iterations(d, lo, hi, centre, sigma, floor, stop, use_stop, steps, tolerance, clip,
                          correction):  # pragma: no cover — compiled
    """:func:`ptc.astro.combine.winsorized_sigma` in blocks of :data:`ITERATION_BLOCK` columns: the block's values
    gathered once (weighted 1 inside [lo, hi), 0 outside, as :func:`winsorized_step`), then
    :func:`_iterate_block`. Returns the scales (float64)."""
    rows, p = d.shape
    block = ITERATION_BLOCK
    out = np.empty(p)
    values = np.empty((rows, block), np.float32)
    inside = np.empty((rows, block), np.float32)
    count = np.empty(block, np.int64)
    old = np.empty(block)
    scales = np.empty(block)
    for start in range(0, p, block):
        m = min(block, p - start)
        for k in range(m):
            old[k] = _maximum(sigma[start + k], floor)
            count[k] = hi[start + k] - lo[start + k]
        for i in range(rows):
            for k in range(m):
                values[i, k] = d[i, start + k]
                inside[i, k] = 1.0 if (lo[start + k] <= i and i < hi[start + k]) else 0.0
        _iterate_block(values, inside, m, count, centre[start:start + m], old, stop[start:start + m], use_stop, steps,
                       tolerance, clip, correction, floor, scales)
        out[start:start + m] = scales[:m]
    return out


@numba.njit(cache=True, nogil=True, boundscheck=False)
def winsorized_round(d, lo, hi, centre, sample_sigma, floor, sigma_low, sigma_high, margin, iqr_per_sigma, steps,
                     tolerance, clip, correction):  # pragma: no cover — compiled
    """A winsorized rejection round of every column of the sorted float32 (N, P) ``d`` on [lo, hi) (the twin of
    :func:`ptc.astro.combine._winsorized_round`), :data:`ITERATION_BLOCK` columns at a time and without numpy
    round trips: the start scale, the screen (one :func:`winsorized_step` at the scale the extremes need), the
    iteration (:func:`_iterate_block`) of the block's columns the screen does not settle, gathered, and the
    threshold test of their extremes — each in numpy's operation order. Returns per column whether the round
    rejects values, and the scale (float64; NaN where the screen settles the column)."""
    rows, p = d.shape
    block = ITERATION_BLOCK
    rejecting = np.zeros(p, np.bool_)
    sigma = np.full(p, np.nan)
    low = np.empty(block, np.float32)
    high = np.empty(block, np.float32)
    sum1 = np.empty(block)
    sum2 = np.empty(block)
    start = np.empty(block)
    need = np.empty(block)
    unsure = np.empty(block, np.int64)
    values = np.empty((rows, block), np.float32)
    inside = np.empty((rows, block), np.float32)
    count = np.empty(block, np.int64)
    u_centre = np.empty(block, np.float32)
    old = np.empty(block)
    stop = np.empty(block)
    scales = np.empty(block)
    for first in range(0, p, block):
        m = min(block, p - first)
        b_lo, b_hi = lo[first:first + m], hi[first:first + m]  # the block's slices: the loops below vectorize
        for k in range(m):
            q = first + k
            n = max(b_hi[k] - b_lo[k], 1)
            quartile = np.float64(d[b_lo[k] + (3 * (n - 1)) // 4, q]) - np.float64(d[b_lo[k] + (n - 1) // 4, q])
            start[k] = _minimum(sample_sigma[q], _maximum(quartile / iqr_per_sigma, 0.0) + 1e-12)
            need[k] = _maximum((centre[q] - d[b_lo[k], q]) / sigma_low,
                               (d[max(b_hi[k] - 1, b_lo[k]), q] - centre[q]) / sigma_high) * (1 + margin)
            bound = np.float32(clip * need[k])
            low[k] = np.float32(centre[q]) - bound
            high[k] = np.float32(centre[q]) + bound
            sum1[k] = 0.0
            sum2[k] = 0.0
        for i in range(rows):
            row = d[i, first:first + m]
            for k in range(m):
                weight = np.float32(1.0) if (b_lo[k] <= i and i < b_hi[k]) else np.float32(0.0)
                x = np.float64(_minimum(_maximum(row[k], low[k]), high[k]) * weight)
                sum1[k] += x
                sum2[k] += x * x
        u = 0
        for k in range(m):
            holds = _scale(sum1[k], sum2[k], max(b_hi[k] - b_lo[k], 2), floor, correction)
            enough = need[k] if holds >= need[k] * (1 + margin) else np.inf
            if not (_maximum(start[k], floor) >= enough):
                unsure[u] = k
                stop[u] = enough
                old[u] = _maximum(start[k], floor)
                count[u] = b_hi[k] - b_lo[k]
                u_centre[u] = np.float32(centre[first + k])
                u += 1
        for i in range(rows):
            row = d[i, first:first + m]
            for j in range(u):
                k = unsure[j]
                values[i, j] = row[k]
                inside[i, j] = 1.0 if (b_lo[k] <= i and i < b_hi[k]) else 0.0
        _iterate_block(values, inside, u, count, u_centre, old, stop, True, steps, tolerance, clip, correction, floor,
                       scales)
        for j in range(u):
            k = unsure[j]
            q = first + k
            sigma[q] = scales[j]
            top = max(b_hi[k] - 1, b_lo[k])
            within = d[b_lo[k], q] >= centre[q] - sigma_low * scales[j] and d[top, q] <= centre[q] + sigma_high * scales[j]
            rejecting[q] = not within
    return rejecting, sigma


#: Pixels gathered together by :func:`reject_rounds`: their values, one contiguous row per pixel (30 × 1024 × 4 bytes).
REJECT_BLOCK = 1024


@numba.njit(inline="always")
def _weight(i, lo, hi):  # pragma: no cover — compiled
    """1 for row ``i`` inside [lo, hi), else 0 (float32): the weight of the clipped values in a winsorization step."""
    return np.float32(1.0) if (lo <= i and i < hi) else np.float32(0.0)


@numba.njit(nogil=True, boundscheck=False)
def _column_step(col, lo, hi, centre32, sigma, count, floor, clip, correction):  # pragma: no cover — compiled
    """:func:`winsorized_step` for one column ``col`` (N float32): its values clipped at centre32 ± float32(clip·sigma),
    weighted by :func:`_weight`, summed in float64 in row order, the scale of ``count`` values."""
    bound = np.float32(clip * sigma)
    low = centre32 - bound
    high = centre32 + bound
    sum1 = 0.0
    sum2 = 0.0
    for i in range(col.shape[0]):
        x = np.float64(_minimum(_maximum(col[i], low), high) * _weight(i, lo, hi))
        sum1 += x
        sum2 += x * x
    return _scale(sum1, sum2, count, floor, correction)


@numba.njit(nogil=True, boundscheck=False)
def _column_round(col, lo, hi, centre, sample_sigma, winsorized, floor, sigma_low, sigma_high, margin, iqr_per_sigma,
                  steps, tolerance, clip, correction):  # pragma: no cover — compiled
    """:func:`ptc.astro.combine._round_scale` for one column: whether the round on [lo, hi) rejects values, and the
    scale. sigma-clip: the sample std. winsorized: the start scale (:func:`ptc.astro.combine._start_sigma`), the
    screen (:func:`ptc.astro.combine._winsorized_screen`), and for a column it does not settle the iteration
    (:func:`winsorized_iterations`: the step where it moves by ≤ ``tolerance`` or reaches the screen's scale)."""
    top = max(hi - 1, lo)
    if not winsorized:
        sigma = sample_sigma
    else:
        n = max(hi - lo, 1)
        quartile = np.float64(col[lo + (3 * (n - 1)) // 4]) - np.float64(col[lo + (n - 1) // 4])
        start = _minimum(sample_sigma, _maximum(quartile / iqr_per_sigma, 0.0) + 1e-12)
        need = _maximum((centre - col[lo]) / sigma_low, (col[top] - centre) / sigma_high) * (1 + margin)
        centre32 = np.float32(centre)
        holds = _column_step(col, lo, hi, centre32, need, max(hi - lo, 2), floor, clip, correction)
        enough = need if holds >= need * (1 + margin) else np.inf
        old = _maximum(start, floor)
        if old >= enough:
            return False, np.nan
        sigma = old
        if hi - lo > 1:
            for _ in range(steps):
                sigma = _column_step(col, lo, hi, centre32, old, hi - lo, floor, clip, correction)
                if not (abs(sigma - old) > tolerance * old) or not (sigma < enough):
                    break
                old = sigma
    within = col[lo] >= centre - sigma_low * sigma and col[top] <= centre + sigma_high * sigma
    return not within, sigma


@numba.njit(nogil=True, boundscheck=False)
def _count_below(col, limit, inclusive):  # pragma: no cover — compiled
    """How many of the sorted column's values are < limit (≤ with ``inclusive``), limit a float32."""
    count = 0
    for i in range(col.shape[0]):
        count += (col[i] <= limit) if inclusive else (col[i] < limit)
    return count


@numba.njit(nogil=True, boundscheck=False)
def _column_thresholds(col, lo, hi, centre, sigma, sigma_low, sigma_high, min_kept):  # pragma: no cover — compiled
    """:func:`ptc.astro.combine._thresholds` for one column: the kept interval within the rejection thresholds
    (limits rounded to float32), values given back nearest the centre first until ``min_kept`` remain."""
    new_lo = max(_count_below(col, np.float32(centre - sigma_low * sigma), False), lo)
    new_hi = max(min(_count_below(col, np.float32(centre + sigma_high * sigma), True), hi), new_lo)
    need = min(min_kept, hi - lo)
    last = col.shape[0] - 1
    while new_hi - new_lo < need:
        below = centre - col[max(new_lo - 1, 0)] if new_lo > lo else np.inf
        above = col[min(new_hi, last)] - centre if new_hi < hi else np.inf
        if below <= above:
            new_lo -= 1
        else:
            new_hi += 1
    return new_lo, new_hi


@numba.njit(cache=True, nogil=True, boundscheck=False)
def reject_rounds(d, pixels, finite, centre, sigma, winsorized, floor, sigma_low, sigma_high, min_kept, max_iterations,
                  margin, iqr_per_sigma, steps, tolerance, clip, correction):  # pragma: no cover — compiled
    """The rejection rounds of :func:`ptc.astro.combine.reject` after the first, per pixel and without numpy round
    trips: for each column ``pixels[j]`` of the sorted float32 (N, P) ``d`` (``finite`` values; the first round's
    ``centre`` and scale ``sigma``, which rejects), the thresholds, then rounds of median, sample std (from prefix
    sums, float64, in row order, missing values as 0), :func:`_column_round` and :func:`_column_thresholds` until
    the interval stops changing or holds ``min_kept`` values. The pixels are gathered :data:`REJECT_BLOCK` at a time
    (rows of ``d`` read in order). Returns per pixel the kept interval [lo, hi) and the mean of its values."""
    rows = d.shape[0]
    count = pixels.shape[0]
    out_lo = np.empty(count, np.int64)
    out_hi = np.empty(count, np.int64)
    mean = np.empty(count)
    block = np.empty((REJECT_BLOCK, rows), np.float32)
    s1 = np.zeros(rows + 1)
    s2 = np.zeros(rows + 1)
    for first in range(0, count, REJECT_BLOCK):
        m = min(REJECT_BLOCK, count - first)
        for i in range(rows):
            row = d[i]
            for k in range(m):
                block[k, i] = row[pixels[first + k]]
        for k in range(m):
            j = first + k
            col = block[k]
            for i in range(rows):
                x = np.float64(col[i]) if np.isfinite(col[i]) else 0.0
                s1[i + 1] = s1[i] + x
                s2[i + 1] = s2[i] + x * x
            lo = 0
            hi = finite[pixels[j]]
            c = centre[j]
            s = sigma[j]
            for round_ in range(max_iterations):
                if round_:
                    last = max(hi - 1, lo)
                    c = 0.5 * (np.float64(col[(lo + last) // 2]) + col[(lo + last + 1) // 2])
                    n = max(hi - lo, 1)
                    total = s1[hi] - s1[lo]
                    spread = _maximum((s2[hi] - s2[lo]) - total * (total / n), 0.0) / max(n - 1, 1)
                    rejecting, s = _column_round(col, lo, hi, c, np.sqrt(spread), winsorized, floor, sigma_low,
                                                 sigma_high, margin, iqr_per_sigma, steps, tolerance, clip, correction)
                    if not rejecting:
                        break
                new_lo, new_hi = _column_thresholds(col, lo, hi, c, s, sigma_low, sigma_high, min_kept)
                changed = new_lo != lo or new_hi != hi
                lo, hi = new_lo, new_hi
                if not (changed and hi - lo > min_kept):  # unchanged: the float32 limit rounded onto a value
                    break
            out_lo[j] = lo
            out_hi[j] = hi
            mean[j] = (s1[hi] - s1[lo]) / max(hi - lo, 1)
    return out_lo, out_hi, mean
