"""The compiled (numba) kernels of :mod:`ptc.accumulate.kernels`; importing this module imports numba.

One kernel per number of frames (an explicit body is twice as fast as a loop over a tuple of frames).
Each pixel's values are read once, summed in uint64 registers and added to the accumulators (stored
in their own dtype: the caller keeps every uint32 sum below 2³²).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, boundscheck=False)
def sums_of_one(sum_x, sum_x2, a):  # pragma: no cover — compiled; tested against the numpy twin
    """Add x and x² of the flat frame ``a`` to the flat accumulators."""
    for i in range(sum_x.size):
        x = np.uint64(a[i])
        sum_x[i] += x
        sum_x2[i] += x * x


@numba.njit(cache=True, nogil=True, boundscheck=False)
def sums_of_two(sum_x, sum_x2, a, b):  # pragma: no cover — compiled; tested against the numpy twin
    """Add x + y and x² + y² of the flat frames ``a`` and ``b`` to the flat accumulators."""
    for i in range(sum_x.size):
        x = np.uint64(a[i])
        y = np.uint64(b[i])
        sum_x[i] += x + y
        sum_x2[i] += x * x + y * y


#: Kernel by number of frames.
KERNELS = {1: sums_of_one, 2: sums_of_two}




@numba.njit(cache=True, nogil=True, boundscheck=False)
def line_sums_of(pixels, pairs, period_rows, period_cols, segments, along_rows, along_cols):  # pragma: no cover
    """Add, per CFA position, the exact int64 sums of each plane row's and plane column's ``segments``
    segments of the integer frame ``pixels`` (2-D, C-contiguous, ≤ 16 bits) to ``along_rows`` (positions,
    plane rows, segments) and to ``along_cols``, laid out (segments, period rows, plane columns · period
    columns) so that each frame row adds to one contiguous line (:func:`ptc.accumulate.probe.line_sums`
    reorders it); return the frame's largest value. One pass, rows read in order; pixels beyond the last
    whole segment are left out of the sums as the numpy twin leaves them (not out of the largest value).

    The column sums within a segment run in uint32 (half the traffic of int64, twice the vector width): the
    caller keeps a segment's pixels below 2¹⁶ (:data:`ptc.accumulate.probe.MAX_SEGMENT_PIXELS`), so no
    partial sum of ≤ 16-bit values wraps; each is added to its int64 total once per segment
    (:func:`end_column_segment`); the row segments by :func:`row_segments`."""
    plane_cols = pixels.shape[1] // period_cols
    seg_r = pixels.shape[0] // period_rows // segments
    width = plane_cols * period_cols
    peak = np.uint32(0)
    partial = np.zeros((period_rows, width), dtype=np.uint32)  # column sums within the current segment
    for i in range(pixels.shape[0]):
        row = pixels[i]
        m = np.uint32(0)
        if i // period_rows < seg_r * segments:
            part = partial[i % period_rows]
            for j in range(width):
                x = np.uint32(row[j])
                part[j] += x
                m = max(m, x)
            for j in range(width, row.shape[0]):
                m = max(m, np.uint32(row[j]))
            end_column_segment(i, period_rows, seg_r, partial, along_cols)
        else:
            for j in range(row.shape[0]):
                m = max(m, np.uint32(row[j]))
        peak = max(peak, m)
        row_segments(pixels, pairs, i, period_rows, period_cols, segments, along_rows)
    return peak


@numba.njit(cache=True, nogil=True, boundscheck=False)
def end_column_segment(i, period_rows, seg_r, partial, along_cols):  # pragma: no cover — compiled; tested
    """After frame row ``i`` of :func:`line_sums_of`: at the last plane row of a column segment, its uint32 column
    sums (``partial``) into their int64 totals, and emptied."""
    pr = i // period_rows
    if (pr + 1) % seg_r == 0:
        part = partial[i % period_rows]
        column = along_cols[pr // seg_r, i % period_rows]
        for j in range(part.shape[0]):
            column[j] += np.int64(part[j])
            part[j] = 0


@numba.njit(cache=True, nogil=True, boundscheck=False)
def row_segments(pixels, pairs, i, period_rows, period_cols, segments, along_rows):  # pragma: no cover — compiled
    """Add frame row ``i``'s plane-row segment sums (:func:`line_sums_of`) to ``along_rows``, nothing for a row
    beyond the last whole plane row. A row segment is summed in int64 registers (numba's own integer width:
    narrower sums cost conversions). ``pairs`` is the frame seen as words of two pixels (uint32 for uint16
    pixels, uint16 for uint8) for a 2-column period and an even width, else empty: a segment's odd pixels are
    then the sum of the words' high halves and its even ones the words' sum less those, in one unit-stride loop."""
    pr = i // period_rows
    if pr >= pixels.shape[0] // period_rows:
        return
    r = i % period_rows
    seg_c = pixels.shape[1] // period_cols // segments
    if pairs.shape[0] > 0:
        half = 8 * pixels.itemsize
        for s in range(segments):
            pair = pairs[i, s * seg_c:(s + 1) * seg_c]
            total = 0
            odd = 0
            for k in range(seg_c):
                w = np.int64(pair[k])
                total += w
                odd += w >> half
            along_rows[2 * r, pr, s] += total - (odd << half)
            along_rows[2 * r + 1, pr, s] += odd
    else:
        row = pixels[i]
        span = seg_c * period_cols
        for s in range(segments):
            start = s * span
            for c in range(period_cols):
                total = 0
                for k in range(seg_c):
                    total += np.int64(row[start + k * period_cols + c])
                along_rows[r * period_cols + c, pr, s] += total


@numba.njit(cache=True, nogil=True, boundscheck=False)
def pair_sums_lines_of(sum_x, sum_x2, a, b, pairs_a, pairs_b, period_rows, period_cols, segments,
                       rows_a, cols_a, rows_b, cols_b):  # pragma: no cover — compiled; tested against numpy
    """:func:`sums_of_two` of the frames ``a`` and ``b`` into the 2-D accumulators ``sum_x``, ``sum_x2`` (their
    shape), and :func:`line_sums_of` of each frame (into ``rows_a``, ``cols_a`` and ``rows_b``, ``cols_b``), in
    one pass: each row of both frames is read once, its sums, column sums and largest values taken in one loop,
    its row segments while it is in cache. Returns both frames' largest values (the caller checks after the
    pass that no sum could wrap: :meth:`ptc.accumulate.moments.ExactMoments.add_pair_in`)."""
    seg_r = a.shape[0] // period_rows // segments
    width = (a.shape[1] // period_cols) * period_cols
    partial_a = np.zeros((period_rows, width), dtype=np.uint32)
    partial_b = np.zeros((period_rows, width), dtype=np.uint32)
    peak_a = np.uint32(0)
    peak_b = np.uint32(0)
    for i in range(a.shape[0]):
        row_a = a[i]
        row_b = b[i]
        sx = sum_x[i]
        sx2 = sum_x2[i]
        done = 0
        if i // period_rows < seg_r * segments:
            part_a = partial_a[i % period_rows]
            part_b = partial_b[i % period_rows]
            for j in range(width):
                x = np.uint32(row_a[j])
                y = np.uint32(row_b[j])
                wx = np.uint64(x)
                wy = np.uint64(y)
                sx[j] += wx + wy
                sx2[j] += wx * wx + wy * wy
                part_a[j] += x
                part_b[j] += y
                peak_a = max(peak_a, x)
                peak_b = max(peak_b, y)
            end_column_segment(i, period_rows, seg_r, partial_a, cols_a)
            end_column_segment(i, period_rows, seg_r, partial_b, cols_b)
            done = width
        for j in range(done, row_a.shape[0]):
            x = np.uint32(row_a[j])
            y = np.uint32(row_b[j])
            wx = np.uint64(x)
            wy = np.uint64(y)
            sx[j] += wx + wy
            sx2[j] += wx * wx + wy * wy
            peak_a = max(peak_a, x)
            peak_b = max(peak_b, y)
        row_segments(a, pairs_a, i, period_rows, period_cols, segments, rows_a)
        row_segments(b, pairs_b, i, period_rows, period_cols, segments, rows_b)
    return peak_a, peak_b


@numba.njit(cache=True, nogil=True, boundscheck=False)
def code_counts_of(sample, period_rows, period_cols, counts):  # pragma: no cover — compiled; tested against numpy
    """Add, per CFA position r·period_cols + c, the count of each code of the integer ``sample`` (blocks,
    rows, columns; any strides; rows a multiple of the period) to ``counts`` (positions, codes up to the
    sample's largest), int64:
    the integers of ``np.bincount`` per position (:meth:`ptc.accumulate.probe.FrameProbe._count_codes`)."""
    for b in range(sample.shape[0]):
        for i in range(sample.shape[1]):
            row = sample[b, i]
            line = (i % period_rows) * period_cols
            for c in range(period_cols):
                position = counts[line + c]
                for j in range(c, row.shape[0], period_cols):
                    position[row[j]] += 1


@numba.njit(cache=True, nogil=True, boundscheck=False)
def variance_of(sum_x, block_x2, total_x2, n, out):  # pragma: no cover — compiled; tested against the numpy twin
    """Per-pixel (N·Σx² − (Σx)²) / (N·(N − 1)) into ``out`` (float64), the integers exact in int64 (the
    caller checks N²·max² < 2⁶²); Σx² is ``block_x2`` plus ``total_x2`` (the same shape, or 0-by-0 for
    none). 2-D arrays of any strides (CFA-plane views)."""
    has_total = total_x2.shape[0] > 0
    denominator = np.float64(n * (n - 1))
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            s2 = np.int64(block_x2[i, j])
            if has_total:
                s2 += np.int64(total_x2[i, j])
            s1 = np.int64(sum_x[i, j])
            out[i, j] = np.float64(s2 * n - s1 * s1) / denominator



@numba.njit(cache=True, nogil=True, boundscheck=False)
def bin_sums_of_three(index, chunk, counts, a, b, c, sum_a, sum_b, sum_c):  # pragma: no cover — compiled
    """Per bin, the count of the pixels of ``index`` and the sums of the weights ``a``, ``b``, ``c``, added to
    ``counts`` (int64) and ``sum_a``…``sum_c`` as :func:`ptc.estimate.bins.bin_sums` adds them: per ``chunk``
    of pixels a fresh partial sum, each weight added in pixel order (as ``np.bincount`` does), then the
    partial added to the total — the same floating-point operations in the same order."""
    bins = counts.size
    partial_counts = np.zeros(bins, dtype=np.int64)
    partial_a = np.zeros(bins)
    partial_b = np.zeros(bins)
    partial_c = np.zeros(bins)
    for start in range(0, index.size, chunk):
        partial_counts[:] = 0
        partial_a[:] = 0.0
        partial_b[:] = 0.0
        partial_c[:] = 0.0
        for i in range(start, min(start + chunk, index.size)):
            k = index[i]
            partial_counts[k] += 1
            partial_a[k] += a[i]
            partial_b[k] += b[i]
            partial_c[k] += c[i]
        for k in range(bins):
            counts[k] += partial_counts[k]
            sum_a[k] += partial_a[k]
            sum_b[k] += partial_b[k]
            sum_c[k] += partial_c[k]


@numba.njit(cache=True, nogil=True, boundscheck=False)
def block_means_of(pixels, bin_px, out):  # pragma: no cover — compiled; tested against the numpy twin
    """The mean of each ``bin_px`` × ``bin_px`` block of the integer frame ``pixels`` into ``out`` (float32,
    (height // bin_px, width // bin_px)) as :func:`ptc.align.shift.block_plane` forms it: per block row, the
    frame rows added in order in float32, then the columns of that sum in order, then ÷ bin_px² in float32
    — the same float32 operations in the same order."""
    h, w = out.shape
    rows = np.empty(w * bin_px, dtype=np.float32)
    scale = np.float32(bin_px * bin_px)
    for i in range(h):
        first = pixels[i * bin_px]
        for j in range(w * bin_px):
            rows[j] = np.float32(first[j])
        for k in range(1, bin_px):
            row = pixels[i * bin_px + k]
            for j in range(w * bin_px):
                rows[j] += np.float32(row[j])
        for j in range(w):
            total = rows[j * bin_px]
            for k in range(1, bin_px):
                total += rows[j * bin_px + k]
            out[i, j] = total / scale


@numba.njit(cache=True, nogil=True, boundscheck=False)
def cubic_resample_of(plane, top, left, wy, wx, out):  # pragma: no cover — compiled; tested against the numpy twin
    """``out[i, j]`` = Σ_b wx[b]·(Σ_a wy[a]·plane[top + i + a, left + j + b]), a, b = 0…3, each sum started from
    0 and added term by term in that order, rows first over the whole width — the float64 operations of
    :func:`ptc.align.shift.resampled` (Python's ``sum`` over numpy arrays) in the same order."""
    h, w = out.shape
    width = plane.shape[1]
    rows = np.empty(width)
    for i in range(h):
        for c in range(width):
            acc = 0.0 + wy[0] * plane[top + i, c]
            acc = acc + wy[1] * plane[top + i + 1, c]
            acc = acc + wy[2] * plane[top + i + 2, c]
            rows[c] = acc + wy[3] * plane[top + i + 3, c]
        for j in range(w):
            acc = 0.0 + wx[0] * rows[left + j]
            acc = acc + wx[1] * rows[left + j + 1]
            acc = acc + wx[2] * rows[left + j + 2]
            out[i, j] = acc + wx[3] * rows[left + j + 3]


@numba.njit(cache=True, nogil=True, boundscheck=False)
def block_sums(a, b, start, n):  # pragma: no cover — compiled; tested against numpy
    """Σ a[start:start + n] and Σ b[start:start + n] for n ≤ 128, each as numpy's pairwise summation forms it:
    below 8 terms one by one; else eight running sums, combined pairwise, then the rest one by one. The two
    sums side by side (independent chains of additions the processor overlaps); unsigned indices into the
    runs: no negative-index checks."""
    x = a[start:start + n]
    y = b[start:start + n]
    if n < 8:
        sx = 0.0
        sy = 0.0
        for i in range(n):
            sx += x[i]
            sy += y[i]
        return sx, sy
    r0, r1, r2, r3, r4, r5, r6, r7 = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7]
    q0, q1, q2, q3, q4, q5, q6, q7 = y[0], y[1], y[2], y[3], y[4], y[5], y[6], y[7]
    one = np.uint64(1)
    for step in range(1, n // 8):
        i = np.uint64(8 * step)
        r0 += x[i]
        r1 += x[i + one]
        r2 += x[i + 2 * one]
        r3 += x[i + 3 * one]
        r4 += x[i + 4 * one]
        r5 += x[i + 5 * one]
        r6 += x[i + 6 * one]
        r7 += x[i + 7 * one]
        q0 += y[i]
        q1 += y[i + one]
        q2 += y[i + 2 * one]
        q3 += y[i + 3 * one]
        q4 += y[i + 4 * one]
        q5 += y[i + 5 * one]
        q6 += y[i + 6 * one]
        q7 += y[i + 7 * one]
    sx = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    sy = ((q0 + q1) + (q2 + q3)) + ((q4 + q5) + (q6 + q7))
    for i in range(n - n % 8, n):
        sx += x[i]
        sy += y[i]
    return sx, sy


@numba.njit(cache=True, nogil=True, boundscheck=False)
def pairwise_sums(a, b, start, n, nodes, values):  # pragma: no cover — compiled; tested against numpy
    """Σ a[start:start + n] and Σ b[start:start + n] (float64), each as numpy's ``add.reduce`` forms it over a
    contiguous run (its pairwise summation: runs of up to 128 by :func:`block_sums`; a longer run as the sum
    of its halves, split at a multiple of 8), the two walked together. The recursion walked with explicit
    stacks (``nodes``: (64, 3) int64, ``values``: (64, 2) float64 scratch), as numba cannot cache a
    recursive function."""
    if n <= 128:
        return block_sums(a, b, start, n)
    nodes[0, 0] = start
    nodes[0, 1] = n
    nodes[0, 2] = 0
    depth = 1
    filled = 0
    while depth > 0:
        s = nodes[depth - 1, 0]
        m = nodes[depth - 1, 1]
        if m <= 128:
            depth -= 1
            values[filled, 0], values[filled, 1] = block_sums(a, b, s, m)
            filled += 1
            continue
        half = m // 2
        half -= half % 8
        state = nodes[depth - 1, 2]
        nodes[depth - 1, 2] = state + 1
        if state < 2:  # the left half, then the right half
            nodes[depth, 0] = s if state == 0 else s + half
            nodes[depth, 1] = half if state == 0 else m - half
            nodes[depth, 2] = 0
            depth += 1
        else:
            depth -= 1
            values[filled - 2, 0] = values[filled - 2, 0] + values[filled - 1, 0]
            values[filled - 2, 1] = values[filled - 2, 1] + values[filled - 1, 1]
            filled -= 1
    return values[0, 0], values[0, 1]


@numba.njit(cache=True, nogil=True, boundscheck=False)
def lane_step(x, y, k, acc):  # pragma: no cover — compiled; tested against numpy
    """One lane's part of a step of :func:`dot_sse`: x[k + j]·y[k + j] for j = 6, 4, 2, 0 added to ``acc`` in
    that order. ``k`` is unsigned (numba then indexes without a negative-index check)."""
    two = np.uint64(2)
    return x[k] * y[k] + (x[k + two] * y[k + two] + (x[k + 2 * two] * y[k + 2 * two]
                                                     + (x[k + 3 * two] * y[k + 3 * two] + acc)))


@numba.njit(cache=True, nogil=True, boundscheck=False)
def dot_sse(a, ia, b, ib, count, acc0=0.0, acc1=0.0):  # pragma: no cover — compiled; tested against numpy
    """Σ a[ia + k]·b[ib + k], k < count, as numpy's ``einsum`` forms it for two contiguous runs on its x86-64
    baseline (two float64 lanes, four vectors a step, each product added to the lane's sum from the last
    vector to the first, the ragged end zero-filled, then lane 0 + lane 1; no fused multiply-add). ``acc0``,
    ``acc1``: the lane sums to continue from (:func:`dot_sse_steps4` ran the first steps)."""
    x = a[ia:]
    y = b[ib:]
    steps = max(count, 0) // 8
    for step in range(steps):
        k = np.uint64(8 * step)
        acc0 = lane_step(x, y, k, acc0)
        acc1 = lane_step(x, y, k + np.uint64(1), acc1)
    done = 8 * steps
    count -= done
    ia += done
    ib += done
    while count > 0:
        acc0 = a[ia] * b[ib] + acc0
        if count >= 2:
            acc1 = a[ia + 1] * b[ib + 1] + acc1
        else:
            acc1 = 0.0 * 0.0 + acc1
        count -= 2
        ia += 2
        ib += 2
    return acc0 + acc1


@numba.njit(cache=True, nogil=True, boundscheck=False)
def dot_sse_steps4(d, starts, steps, lanes):  # pragma: no cover — compiled; tested against numpy
    """The first ``steps`` steps of eight of four :func:`dot_sse` runs over ``d`` at once: run q multiplies
    d[starts[2q] + k] by d[starts[2q + 1] + k]. Each run's two lane sums go into ``lanes[2q]``, ``lanes[2q +
    1]`` (from 0), each added in its own order as :func:`dot_sse` adds it: the four runs' chains of additions
    are independent, so the processor overlaps them (one run's chain waits on each addition's latency)."""
    x0, y0, x1, y1 = d[starts[0]:], d[starts[1]:], d[starts[2]:], d[starts[3]:]
    x2, y2, x3, y3 = d[starts[4]:], d[starts[5]:], d[starts[6]:], d[starts[7]:]
    one = np.uint64(1)
    p0 = p1 = q0 = q1 = r0 = r1 = s0 = s1 = 0.0
    for step in range(steps):
        k = np.uint64(8 * step)
        p0 = lane_step(x0, y0, k, p0)
        p1 = lane_step(x0, y0, k + one, p1)
        q0 = lane_step(x1, y1, k, q0)
        q1 = lane_step(x1, y1, k + one, q1)
        r0 = lane_step(x2, y2, k, r0)
        r1 = lane_step(x2, y2, k + one, r1)
        s0 = lane_step(x3, y3, k, s0)
        s1 = lane_step(x3, y3, k + one, s1)
    lanes[0], lanes[1], lanes[2], lanes[3] = p0, p1, q0, q1
    lanes[4], lanes[5], lanes[6], lanes[7] = r0, r1, s0, s1


@numba.njit(cache=True, nogil=True, boundscheck=False)
def dots4(d, starts, counts, lanes, out):  # pragma: no cover — compiled; tested against numpy
    """Four :func:`dot_sse` runs over ``d`` (run q: from d[starts[2q]] times d[starts[2q + 1]], counts[q]
    terms, each > 0) into ``out[q]``: their common whole steps at once (:func:`dot_sse_steps4`), then each
    run's own rest — every run's additions exactly as :func:`dot_sse` makes them."""
    steps = min(min(counts[0], counts[1]), min(counts[2], counts[3])) // 8
    dot_sse_steps4(d, starts, steps, lanes)
    for q in range(4):
        done = 8 * steps
        out[q] = dot_sse(d, starts[2 * q] + done, d, starts[2 * q + 1] + done, counts[q] - done,
                         lanes[2 * q], lanes[2 * q + 1])


@numba.njit(cache=True, nogil=True, boundscheck=False)
def count_pairs(a, ia, b, ib, count):  # pragma: no cover — compiled; tested against numpy
    """How many k < count have both a[ia + k] and b[ib + k] set (uint8 flags), summed in uint32 (vector
    lanes; count < 2³² here: the flags of one sampled block)."""
    x = a[ia:ia + count]
    y = b[ib:ib + count]
    total = np.uint32(0)
    for k in range(count):
        total += np.uint32(x[k] & y[k])
    return np.int64(total)


@numba.njit(cache=True, nogil=True, boundscheck=False)
def pair_products_of(sample, other, period_rows, period_cols, low, high, far, sums, counts):  # pragma: no cover
    """:func:`ptc.accumulate.probe.pair_products` of the integer blocks ``sample`` and ``other`` (blocks, rows,
    columns; any strides) in one pass per CFA position and block, into ``sums`` and ``counts`` (blocks,
    positions, 7 lags, float64): pair sums ``low`` < a + b < ``high`` count; per plane row the difference
    less its mean and its least-squares line in the pair's sum; then the products at lags 0, 1 and ``far``
    along rows, 1 and ``far`` along columns, 2 along rows and columns — every float64 operation the numpy
    path does, in its order (:func:`pairwise_sums`, :func:`dot_sse`; per row-lag the rows' sums added in row
    order, as einsum's iterator adds them), so the results are equal bit for bit (tests/test_kernels.py)."""
    n_blocks, block_rows, width = sample.shape
    pr = block_rows // period_rows
    for r in range(period_rows):
        for c in range(period_cols):
            p = r * period_cols + c
            pw = (width - c + period_cols - 1) // period_cols
            d = np.zeros(pr * pw)
            m = np.zeros(pr * pw)
            t = np.zeros(pw)
            u = np.zeros(pw)
            valid = np.zeros(pr * pw, dtype=np.uint8)
            nodes = np.zeros((64, 3), dtype=np.int64)
            values = np.zeros((64, 2))
            starts = np.zeros(8, dtype=np.int64)
            run_counts = np.zeros(4, dtype=np.int64)
            lanes = np.zeros(8)
            found = np.zeros(4)
            row_valid = np.zeros(pr, dtype=np.int64)  # per plane row of a block, its pixels within the limits
            for blk in range(n_blocks):
                for i in range(pr):
                    xa = sample[blk, r + i * period_rows, c::period_cols]
                    xb = other[blk, r + i * period_rows, c::period_cols]
                    o = i * pw
                    dv, mv, vv = d[o:o + pw], m[o:o + pw], valid[o:o + pw]
                    nv = 0
                    for k in range(pw):
                        x = np.float64(xa[k])
                        y = np.float64(xb[k])
                        mm = x + y
                        v = (mm > low) & (mm < high)
                        vv[k] = np.uint8(v)
                        nv += np.int64(v)
                        dv[k] = x - y if v else 0.0
                        mv[k] = mm if v else 0.0
                    row_valid[i] = nv
                    n = np.float64(max(nv, 1))
                    sd, sm = pairwise_sums(d, m, o, pw, nodes, values)
                    md = (0.0 + sd) / n
                    mmn = (0.0 + sm) / n
                    for k in range(pw):
                        v = vv[k] != 0
                        dk = dv[k] - md if v else 0.0
                        mk = mv[k] - mmn if v else 0.0
                        dv[k] = dk
                        mv[k] = mk
                        t[k] = mk * mk
                        u[k] = dk * mk
                    norm, dm = pairwise_sums(t, u, 0, pw, nodes, values)
                    norm = 0.0 + norm
                    dm = 0.0 + dm
                    slope = dm / norm if norm > 0 else 0.0
                    for k in range(pw):
                        dv[k] = dv[k] - slope * mv[k]
                # lags: zero, row_1, row_far, column_1, column_far, row_2, column_2
                s = np.zeros(7)
                cnt = np.zeros(7, dtype=np.int64)
                # the zero lag and the column lags, each one run over the plane's rows (a lag not inside the
                # block runs over lag 0 in its slot, its sum dropped)
                for q, lag in enumerate((0, 1, far, 2)):
                    inside = pr > lag
                    starts[2 * q] = lag * pw if inside else 0
                    starts[2 * q + 1] = 0
                    run_counts[q] = (pr - lag) * pw if inside else pr * pw
                dots4(d, starts, run_counts, lanes, found)
                s[0] = 0.0 + found[0]
                for q, lag_index, lag in ((1, 3, 1), (2, 4, far), (3, 6, 2)):
                    if pr > lag:
                        s[lag_index] = 0.0 + found[q]
                # the row lags: per lag, one run per plane row, four rows at once, added in row order
                for lag_index, lag in ((1, 1), (2, far), (5, 2)):
                    total = 0.0
                    if pw > lag:
                        i = 0
                        while i + 4 <= pr:
                            for q in range(4):
                                starts[2 * q] = (i + q) * pw + lag
                                starts[2 * q + 1] = (i + q) * pw
                                run_counts[q] = pw - lag
                            dots4(d, starts, run_counts, lanes, found)
                            for q in range(4):
                                total = total + found[q]
                            i += 4
                        while i < pr:
                            total = total + dot_sse(d, i * pw + lag, d, i * pw, pw - lag)
                            i += 1
                    s[lag_index] = total
                # the pairs' counts, whole integers (any order): a row with every pixel valid is counted, not read
                for i in range(pr):
                    cnt[0] += row_valid[i]
                for lag_index, lag in ((1, 1), (2, far), (5, 2)):
                    for i in range(pr):
                        if pw > lag:
                            cnt[lag_index] += (pw - lag if row_valid[i] == pw
                                               else count_pairs(valid, i * pw + lag, valid, i * pw, pw - lag))
                for lag_index, lag in ((3, 1), (4, far), (6, 2)):
                    for i in range(pr - lag):
                        cnt[lag_index] += (pw if row_valid[i] == pw and row_valid[i + lag] == pw
                                           else count_pairs(valid, (i + lag) * pw, valid, i * pw, pw))
                for q in range(7):
                    sums[blk, p, q] = s[q]
                    counts[blk, p, q] = np.float64(cnt[q])


@numba.njit(cache=True, nogil=True, boundscheck=False)
def tile_sums_of(pixels, row, row_step, column, column_step, labels, partial):  # pragma: no cover — compiled
    """Add each value of the plane ``pixels[row::row_step, column::column_step]`` (integer, 2-D), taken in
    row-major order, to ``partial[labels[k]]`` (float64; k its index in that order): the sums of
    ``np.bincount(labels, weights=plane.reshape(-1))``, bit for bit. Those are integers below 2⁵³ (fewer than
    2³⁷ values of ≤ 16 bits), so float64 adds them exactly in any order: each run of one label along a row
    is summed in int64 first, then added once."""
    n_rows = (pixels.shape[0] - row + row_step - 1) // row_step
    n_cols = (pixels.shape[1] - column + column_step - 1) // column_step
    for i in range(n_rows):
        line = pixels[row + i * row_step, column::column_step]
        tiles = labels[i * n_cols:(i + 1) * n_cols]
        current = tiles[0] if n_cols > 0 else 0
        run = np.int64(0)
        for j in range(n_cols):
            label = tiles[j]
            if label != current:
                partial[current] += np.float64(run)
                run = np.int64(0)
                current = label
            run += np.int64(line[j])
        partial[current] += np.float64(run)


@numba.njit(cache=True, nogil=True, boundscheck=False)
def line_residuals_of(now, first, groups, totals, sums, residuals):  # pragma: no cover — compiled; tested
    """One frame's part of :class:`ptc.accumulate.probe.LineMoments` for integer line sums, in one pass: ``now``
    (positions, lines, segments, int64) added to ``totals``; its cell residuals e (lines in ``groups`` groups
    of ``size`` = lines // groups, lines beyond the last whole group left out: e = size·D − Σ_cell D, D = now −
    ``first``) written to ``residuals`` (positions, groups·size, segments) and added to ``sums``; returns the
    largest |e|. The integers of :func:`ptc.accumulate.probe.cell_residuals` and the numpy additions."""
    positions, lines, segments = now.shape
    size = lines // groups
    largest = np.int64(0)
    cell = np.zeros(segments, dtype=np.int64)
    for p in range(positions):
        for i in range(lines):
            for s in range(segments):
                totals[p, i, s] += now[p, i, s]
        for g in range(groups):
            cell[:] = 0
            for k in range(g * size, (g + 1) * size):
                for s in range(segments):
                    cell[s] += now[p, k, s] - first[p, k, s]
            for k in range(g * size, (g + 1) * size):
                for s in range(segments):
                    e = size * (now[p, k, s] - first[p, k, s]) - cell[s]
                    residuals[p, k, s] = e
                    sums[p, k, s] += e
                    largest = max(largest, abs(e))
    return largest
