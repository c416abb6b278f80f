"""Per-frame probes of what camera firmware does to a raw, gathered while the frames stream past.

One call per accepted frame (:meth:`FrameProbe.add`, from :class:`ptc.accumulate.burst.BurstAccumulator`),
vectorised over the frame, memory O(one frame) whatever the number of frames:

* code histograms per CFA position (exact integer counts) of a regular sample of the frame
  (blocks of whole CFA rows, about ``PROBE_TARGET_PIXELS`` in all): which codes are used;
* per CFA position, the sums of each plane row and column over ``LINE_SEGMENTS`` segments (exact
  integers for integer data), taken relative to the first frame's; within cells of consecutive lines
  and one segment, each frame's mean offset is removed and the residuals' Σ and Σ² over frames kept
  (float64, a few values per line), with the first frame's sums (to remove illumination drift at the
  end): temporal row/column noise, measured best in the darker cells of a scene (:mod:`ptc.estimate.rowcol`);
* the whole-row sums of the first frames (as many as one frame's memory allows,
  :data:`ROW_RECORD_SHARE`): row bands of a frame that disagree with the rest;
* for each frame but the first, per sampled block: sums of its difference from the first frame squared
  and multiplied with same-colour neighbours at lag 1 and at a far lag, along rows and along columns
  (float64 per frame, summed at the end in frame order; the difference less its drift, see
  :func:`pair_products`): the spatial correlation of temporal noise (the fixed pattern cancels).

The estimate stage turns these into findings (:mod:`ptc.estimate.codes`, :mod:`ptc.estimate.correlation`,
:mod:`ptc.estimate.rowcol`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ptc.accumulate.kernels import (
    PIXEL_PAIRS,
    compiled_code_counts,
    compiled_line_residuals,
    compiled_line_sums,
    compiled_pair_products,
    compiled_pair_sums_lines,
)

#: Pixels sampled per frame for the code histograms and the neighbour correlations.
PROBE_TARGET_PIXELS = 1 << 20
#: Height of a sampled block, in rows of one CFA plane (vertical lags are taken inside a block).
PROBE_BLOCK_ROWS = 16
#: The far lag (pixels of one CFA plane) whose correlation is subtracted from the lag-1 one: variance
#: common to many neighbours (illumination drift on a smooth scene, row or column offsets) is seen at
#: both lags, a small-kernel filter only at lag 1.
FAR_LAG = 6
#: The compiled line sums add a segment's pixels in uint32 (exact for ≤ 16-bit values up to this many
#: pixels per segment of a frame row or a plane column); longer segments take the numpy path.
MAX_SEGMENT_PIXELS = 1 << 16
#: Row sums are kept for this many segments of the row (column sums alike), so row noise can be
#: measured where the pixels' own noise is least (the darkest part of a scene).
LINE_SEGMENTS = 8
#: The per-frame row sums kept (for row bands that disagree) use at most this share of one frame's bytes.
ROW_RECORD_SHARE = 1.0
#: The products summed per CFA position: lag 0, then lag 1 and the far lag along rows, then along columns,
#: then lag 2 along rows and along columns.
LAGS = ("zero", "row_1", "row_far", "column_1", "column_far", "row_2", "column_2")


@dataclass
class ProbeRecord:
    """What the probes gathered over a burst (plain arrays; see the module).

    period : the CFA period (rows, columns); positions are numbered r·columns + c.
    histograms : per position, counts of each code (index = code) in the sampled pixels, int64.
    row_scatter, column_scatter : (n_positions, lines, LINE_SEGMENTS) Σ over frames of the squared
        deviations of the segment sums' cell residuals from their mean (see the module), rows and
        columns; row_mean, column_mean : the segment sums' means over frames; segment_pixels : pixels
        per segment of a row and of a column; n_frames : frames behind them.
    row_sums : (frames kept, n_positions, plane rows) whole-row sums of the first frames (int64 for
        integer data); paths of those frames are the burst's first ones.
    pair_sums : (n_blocks, n_positions, len(LAGS)) products of the differences from the first frame,
        summed over frames and the pixels of each sampled block, and pair_counts the number of products.
    n_pairs : differences (frames) behind them.
    sampled_pixels : pixels in each frame's sample.
    limits : raw levels (DN) clear of clipping (:func:`probe_limits`).
    """

    period: tuple[int, int]
    histograms: list[np.ndarray]
    row_scatter: np.ndarray
    column_scatter: np.ndarray
    row_mean: np.ndarray
    column_mean: np.ndarray
    segment_pixels: tuple[int, int]
    n_frames: int
    row_sums: np.ndarray
    pair_sums: np.ndarray
    pair_counts: np.ndarray
    n_pairs: int
    sampled_pixels: int
    limits: tuple[float, float] = (-np.inf, np.inf)


class FrameProbe:
    """Accumulates a :class:`ProbeRecord` frame by frame; :meth:`add` is the one per-frame call.

    ``reference`` is the burst's first frame (every part of a burst accumulated apart shares it, so
    parts :meth:`merge` exactly: integer sums add, per-frame records concatenate in frame order).
    ``limits`` (DN, raw) bound the pair means whose differences enter the neighbour correlation
    (:func:`probe_limits`). The per-frame records (whole-row sums, neighbour products) are kept for the
    first frames only, as many as one frame's bytes allow (``ROW_RECORD_SHARE``).
    """

    def __init__(self, reference: np.ndarray, period: tuple[int, int],
                 limits: tuple[float, float] = (-np.inf, np.inf)):
        self.period, self.limits = period, limits
        self.nonfinite = reference.dtype.kind == "f" and not np.isfinite(reference).all()
        self.reference = reference
        self.reference_sample = sampled_blocks(reference, period)
        self.sampled_pixels = int(self.reference_sample.size)
        self.histograms: list[np.ndarray] = []
        self._reference_lines: tuple | None = line_sums_and_peak(reference, period)  # for the reference's own add
        rows, columns, _ = self._reference_lines
        self.lines = LineMoments(rows, columns)
        self.max_records = max(3, int(ROW_RECORD_SHARE * reference.nbytes // max(rows[..., 0].nbytes, 1)))
        self.rows: list[np.ndarray] = []
        self.products: list[tuple[np.ndarray, np.ndarray]] = []

    def add(self, pixels: np.ndarray, lines: tuple | None = None) -> int | None:
        """Probe one frame (2-D, DN); returns its largest value (DN) when the compiled line sums found it in
        their pass (:func:`line_sums_and_peak`), else None. ``lines``: the frame's (rows, columns, largest
        value) where a pass over it already took them (:func:`paired_line_sums`).

        Float frames with non-finite values end the probing (line sums over missing values would not be
        comparable between frames): :meth:`record` then returns None."""
        if self.nonfinite or (pixels.dtype.kind == "f" and not np.isfinite(pixels).all()):
            self.nonfinite = True
            return None
        sample = sampled_blocks(pixels, self.period)
        if lines is not None:
            rows, columns, peak = lines
        elif pixels is self.reference and self._reference_lines is not None:  # its line sums were taken at __init__
            (rows, columns, peak), self._reference_lines = self._reference_lines, None
        else:
            rows, columns, peak = line_sums_and_peak(pixels, self.period)
        self.lines.add(rows, columns)
        if len(self.rows) < self.max_records:
            self.rows.append(rows.sum(axis=2))
        if pixels.dtype.kind in "ui":
            self._count_codes(sample)
        if pixels is not self.reference and len(self.products) < self.max_records:
            self.products.append(pair_products(sample, self.reference_sample, self.period, self.limits))
        return peak

    def merge(self, later: FrameProbe) -> FrameProbe:
        """Fold the probe of the frames that follow into this one (exact); returns self."""
        self.nonfinite |= later.nonfinite
        for index, counts in enumerate(later.histograms):
            self._add_counts(index, counts)
        self.lines.merge(later.lines)
        self.rows = (self.rows + later.rows)[:self.max_records]
        self.products = (self.products + later.products)[:self.max_records]
        return self

    def _count_codes(self, sample: np.ndarray) -> None:
        """Add the sample's code counts per CFA position to the histograms: one compiled pass where
        numba has loaded it for the sample's type (:func:`ptc.accumulate.kernels.compiled_code_counts`),
        else ``np.bincount`` per position (the same integers; each position's counts end at its largest code)."""
        rows, cols = self.period
        kernel = compiled_code_counts(sample)
        if kernel is not None:
            counts = np.zeros((rows * cols, int(sample.max(initial=0)) + 1), dtype=np.int64)
            kernel(sample, rows, cols, counts)
            for index, position in enumerate(counts):
                used = np.flatnonzero(position)
                self._add_counts(index, position[:used[-1] + 1 if used.size else 0])
            return
        for index, (r, c) in enumerate((r, c) for r in range(rows) for c in range(cols)):
            self._add_counts(index, np.bincount(sample[:, r::rows, c::cols].reshape(-1)))

    def _add_counts(self, index: int, counts: np.ndarray) -> None:
        if index == len(self.histograms):
            self.histograms.append(np.zeros(0, dtype=np.int64))
        total = self.histograms[index]
        if counts.size > total.size:
            total = np.concatenate([total, np.zeros(counts.size - total.size, dtype=np.int64)])
        total[:counts.size] += counts
        self.histograms[index] = total

    def record(self) -> ProbeRecord | None:
        """What was gathered so far (None after a float frame with non-finite values)."""
        if self.nonfinite or self.lines.n_frames == 0:
            return None
        lines = self.lines
        if self.products:
            sums = np.sum([s for s, _ in self.products], axis=0)
            counts = np.sum([c for _, c in self.products], axis=0)
        else:
            sums = counts = np.zeros((0, self.period[0] * self.period[1], len(LAGS)))
        return ProbeRecord(self.period, list(self.histograms), lines.scatter(0), lines.scatter(1),
                           lines.mean(0), lines.mean(1), lines.segment_pixels, lines.n_frames, np.asarray(self.rows),
                           sums, counts, len(self.products), self.sampled_pixels, self.limits)


class LineMoments:
    """Exact sums over frames of the line sums and of their cell residuals (see the module), rows and columns.

    For integer data everything is integer: a frame's residual in a cell of ``size`` lines is
    e' = size·D − Σ_cell D with D its line sums less the first frame's, so Σe' and Σe'² are exact
    int64 (while Σ of each frame's largest e'² stays below 2⁶², else float64 from then on) and the
    scatter N·Σe'² − (Σe')² is formed in exact integers: the result does not depend on the order of
    the frames (the first frame's reference cancels exactly).
    """

    def __init__(self, rows: np.ndarray, columns: np.ndarray):
        self.first = (rows.copy(), columns.copy())
        self.integer = rows.dtype.kind in "ui"
        kind = np.int64 if self.integer else np.float64
        self.totals = [np.zeros(a.shape, dtype=kind) for a in self.first]
        shapes = [cell_residuals(np.zeros(a.shape, dtype=kind)).shape for a in self.first]
        self.sums = [np.zeros(shape, dtype=kind) for shape in shapes]
        self.squares = [np.zeros(shape, dtype=kind) for shape in shapes]
        self.load = [0, 0]
        self.n_frames = 0
        self.segment_pixels = (columns.shape[1] // LINE_SEGMENTS, rows.shape[1] // LINE_SEGMENTS)

    def add(self, rows: np.ndarray, columns: np.ndarray) -> None:
        for which, (now, first) in enumerate(zip((rows, columns), self.first)):
            e, largest = self._residuals(which, now, first)
            if self.integer:
                peak = largest ** 2
                self.load[which] += peak
                if self.load[which] >= 2 ** 62 and self.squares[which].dtype == np.int64:
                    self.squares[which] = self.squares[which].astype(np.float64)
                if self.squares[which].dtype == np.float64:
                    e = e.astype(np.float64)
            self.squares[which] += e * e
        self.n_frames += 1

    def _residuals(self, which: int, now: np.ndarray, first: np.ndarray) -> tuple[np.ndarray, int]:
        """Add a frame's line sums ``now`` to the totals and its cell residuals e to the sums; returns e and
        the largest |e| (0 for float data, which does not need it). One compiled pass for integer data where
        numba has loaded it (:func:`ptc.accumulate.kernels.compiled_line_residuals`), else numpy: the same
        integers."""
        residuals = np.empty_like(self.sums[which])
        kernel = compiled_line_residuals(now, first, self.totals[which], self.sums[which], residuals) \
            if self.integer else None
        if kernel is not None:
            return residuals, int(kernel(now, first, LINE_SEGMENTS, self.totals[which], self.sums[which], residuals))
        self.totals[which] += now
        e = cell_residuals(now - first)
        self.sums[which] += e
        return e, int(np.abs(e).max(initial=0)) if self.integer else 0

    def merge(self, later: LineMoments) -> None:
        """Add the sums of a probe sharing this one's reference frame (exact for integer data)."""
        for which in (0, 1):
            self.totals[which] += later.totals[which]
            self.sums[which] += later.sums[which]
            if later.squares[which].dtype != self.squares[which].dtype:
                self.squares[which] = self.squares[which].astype(np.float64)
            self.squares[which] += later.squares[which]
            self.load[which] += later.load[which]
        self.n_frames += later.n_frames

    def scatter(self, which: int) -> np.ndarray:
        """Per line and segment, Σ over frames of (e − ē)² in (line sum)² units (float64 of exact integers)."""
        n, sums, squares = self.n_frames, self.sums[which], self.squares[which]
        size = self.first[which].shape[1] // LINE_SEGMENTS
        if self.integer and squares.dtype == np.int64:
            exact = n * squares.astype(object) - sums.astype(object) ** 2
            return exact.astype(np.float64) / (n * size * size)
        return (squares - sums.astype(np.float64) ** 2 / n) / (size * size)

    def mean(self, which: int) -> np.ndarray:
        """The lines' mean sums over frames (float64)."""
        return self.totals[which] / max(self.n_frames, 1)


def cells(lines: np.ndarray) -> np.ndarray:
    """(positions, lines, segments) → (positions, groups, lines per group, segments), LINE_SEGMENTS groups
    of consecutive lines (lines beyond the last whole group left out)."""
    size = lines.shape[1] // LINE_SEGMENTS
    return lines[:, :size * LINE_SEGMENTS].reshape(lines.shape[0], LINE_SEGMENTS, size, lines.shape[2])


def cell_residuals(deviation: np.ndarray) -> np.ndarray:
    """``size`` × a frame's line sums less the first frame's, less their sum within each cell (size ×
    the frame's offset removed; integers stay integers); shape (positions, groups·size, segments)."""
    d = cells(deviation)
    d = d.shape[2] * d - d.sum(axis=2, keepdims=True)
    return d.reshape(d.shape[0], -1, d.shape[3])


def probe_limits(black_dn: float, white_dn: float) -> tuple[float, float]:
    """Pair means counted in the neighbour correlation (raw DN): from 2 % of the white level above raw 0
    (clear of clipping at 0: a pedestal black level lies above it, so darks count) to 90 % of the range
    above black; unbounded for data without a finite white level (float data)."""
    if not np.isfinite(white_dn):
        return -np.inf, np.inf
    return 0.02 * white_dn, black_dn + 0.9 * (white_dn - black_dn)


def sampled_blocks(pixels: np.ndarray, period: tuple[int, int]) -> np.ndarray:
    """A view (n_blocks, block rows, width) of every k-th block of ``PROBE_BLOCK_ROWS`` CFA rows, k chosen
    so the blocks hold about ``PROBE_TARGET_PIXELS`` (the whole frame when it is smaller)."""
    height = PROBE_BLOCK_ROWS * period[0]
    n_blocks = pixels.shape[0] // height
    if n_blocks == 0:
        usable = pixels.shape[0] // period[0] * period[0]
        return pixels[None, :usable]
    step = max(1, pixels.size // PROBE_TARGET_PIXELS)
    return pixels[:n_blocks * height].reshape(n_blocks, height, pixels.shape[1])[::step]


def line_sums(pixels: np.ndarray, period: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Per CFA position, the sums of each plane row's and each plane column's ``LINE_SEGMENTS`` segments:
    arrays (n_positions, plane rows, segments) and (n_positions, plane columns, segments); exact int64 for
    integer data. Pixels beyond the last whole segment are left out (:func:`line_sums_and_peak`)."""
    rows, columns, _ = line_sums_and_peak(pixels, period)
    return rows, columns


def line_sums_and_peak(pixels: np.ndarray, period: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, int | None]:
    """:func:`line_sums`, and the frame's largest value (DN) when the compiled pass found it (else None).

    One compiled pass over the frame where numba has loaded the kernel for its type
    (:func:`ptc.accumulate.kernels.compiled_line_sums`), else :func:`numpy_line_sums`: the same integers."""
    kernel = compiled_line_sums(pixels)
    if kernel is None or not _segments_fit(pixels.shape, period):
        return *numpy_line_sums(pixels, period), None
    pairs, along_rows, along_cols = _line_arrays(pixels, period)
    peak = int(kernel(pixels, pairs, *period, LINE_SEGMENTS, along_rows, along_cols))
    return along_rows, _columns(along_cols, period), peak


def paired_line_sums(first: np.ndarray, second: np.ndarray, period: tuple[int, int]):
    """The compiled pass (:func:`ptc.accumulate.fused.pair_sums_lines_of`) that adds Σx and Σx² of two frames to
    a burst's uint32 sums and takes both frames' :func:`line_sums_and_peak` while each row is in cache, as a
    function of (Σx, Σx²) returning ((both largest values), (each frame's rows, columns, largest value)) — for
    :meth:`ptc.accumulate.moments.ExactMoments.add_pair_in`; None where it is not loaded for these frames."""
    if compiled_pair_sums_lines(first, second) is None or not _segments_fit(first.shape, period):
        return None

    def summing(sum_x: np.ndarray, sum_x2: np.ndarray) -> tuple[tuple[int, int], tuple]:
        kernel = compiled_pair_sums_lines(first, second, sum_x, sum_x2)
        assert kernel is not None  # ExactMoments.add_pair_in passes uint32 sums of the frames' shape
        (pairs_a, rows_a, cols_a), (pairs_b, rows_b, cols_b) = _line_arrays(first, period), _line_arrays(second, period)
        peaks = tuple(int(peak) for peak in kernel(sum_x, sum_x2, first, second, pairs_a, pairs_b, *period,
                                                   LINE_SEGMENTS, rows_a, cols_a, rows_b, cols_b))
        return peaks, ((rows_a, _columns(cols_a, period), peaks[0]), (rows_b, _columns(cols_b, period), peaks[1]))

    return summing


def _segments_fit(shape: tuple[int, ...], period: tuple[int, int]) -> bool:
    """Whether the compiled line sums' uint32 segment sums cannot wrap for frames of ``shape``
    (:data:`MAX_SEGMENT_PIXELS`)."""
    plane_rows, plane_cols = shape[0] // period[0], shape[1] // period[1]
    return max(plane_rows // LINE_SEGMENTS, plane_cols // LINE_SEGMENTS * period[1]) <= MAX_SEGMENT_PIXELS


def _line_arrays(pixels: np.ndarray, period: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The compiled line sums' inputs for ``pixels``: the frame as words of two pixels (for a 2-column period, an
    even width and aligned words; else empty: no new specialization), and the zeroed row and column sums."""
    rows, cols = period
    plane_rows, plane_cols = pixels.shape[0] // rows, pixels.shape[1] // cols
    words = np.dtype(PIXEL_PAIRS[pixels.dtype.name])
    paired = cols == 2 and pixels.shape[1] % 2 == 0 and pixels.ctypes.data % words.itemsize == 0
    pairs = pixels.view(words) if paired else np.zeros((0, 0), words)
    return (pairs, np.zeros((rows * cols, plane_rows, LINE_SEGMENTS), dtype=np.int64),
            np.zeros((LINE_SEGMENTS, rows, plane_cols * cols), dtype=np.int64))


def _columns(along_cols: np.ndarray, period: tuple[int, int]) -> np.ndarray:
    """The compiled pass's column sums (segments, period rows, plane columns · period columns) as (positions,
    plane columns, segments), the layout of :func:`numpy_line_sums`."""
    rows, cols = period
    plane_cols = along_cols.shape[2] // cols
    return np.ascontiguousarray(along_cols.reshape(LINE_SEGMENTS, rows, plane_cols, cols)
                                .transpose(1, 3, 2, 0).reshape(rows * cols, plane_cols, LINE_SEGMENTS))


def numpy_line_sums(pixels: np.ndarray, period: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """:func:`line_sums` by numpy reductions (the compiled kernel's twin, and its fallback)."""
    rows, cols = period
    plane_rows, plane_cols = pixels.shape[0] // rows, pixels.shape[1] // cols
    seg_r, seg_c = plane_rows // LINE_SEGMENTS, plane_cols // LINE_SEGMENTS
    tiles = pixels[:plane_rows * rows, :plane_cols * cols].reshape(plane_rows, rows, plane_cols, cols)
    dtype = np.int64 if pixels.dtype.kind in "ui" else np.float64
    along_rows = tiles[:, :, :seg_c * LINE_SEGMENTS].reshape(plane_rows, rows, LINE_SEGMENTS, seg_c, cols) \
        .sum(axis=3, dtype=dtype)
    along_cols = tiles[:seg_r * LINE_SEGMENTS].reshape(LINE_SEGMENTS, seg_r, rows, plane_cols, cols) \
        .sum(axis=1, dtype=dtype)
    return (along_rows.transpose(1, 3, 0, 2).reshape(rows * cols, plane_rows, LINE_SEGMENTS),
            along_cols.transpose(1, 3, 2, 0).reshape(rows * cols, plane_cols, LINE_SEGMENTS))


def pair_products(sample: np.ndarray, other: np.ndarray, period: tuple[int, int],
                  limits: tuple[float, float] = (-np.inf, np.inf)) -> tuple[np.ndarray, np.ndarray]:
    """Sums per sampled block, CFA position and lag (:data:`LAGS`) of products of the pair difference with
    itself shifted within the block's plane, and how many products each holds: arrays (n_blocks,
    n_positions, len(LAGS)).

    Only pixels whose pair mean lies within ``limits`` (DN) count: near a clip point the difference
    is squeezed, which a drift would turn into a spatial pattern. The difference ``sample − other`` is
    taken less, row by row, its mean and its least-squares line in the pair's sum (illumination drift
    between the two frames, and a rolling shutter's flicker bands, move each row by its signal: on a
    steep scene that alone would correlate neighbours); the fixed pattern cancels in it.

    One compiled pass where numba has loaded it for the blocks' type
    (:func:`ptc.accumulate.kernels.compiled_pair_products`), else :func:`numpy_pair_products`: the same floats.
    A sample of one block takes the numpy path: einsum then reduces each lag to one number and adds a run of
    more than its buffer (8192 values) chunk by chunk, an order the kernel does not follow (one block is a
    small frame: the numpy path costs little there).
    """
    kernel = compiled_pair_products(sample, other)
    if kernel is None or sample.shape[0] == 1:
        return numpy_pair_products(sample, other, period, limits)
    shape = (sample.shape[0], period[0] * period[1], len(LAGS))
    sums, counts = np.zeros(shape), np.zeros(shape)
    kernel(sample, other, period[0], period[1], 2.0 * limits[0], 2.0 * limits[1], FAR_LAG, sums, counts)
    return sums, counts


def numpy_pair_products(sample: np.ndarray, other: np.ndarray, period: tuple[int, int],
                        limits: tuple[float, float] = (-np.inf, np.inf)) -> tuple[np.ndarray, np.ndarray]:
    """:func:`pair_products` by numpy array operations (the compiled kernel's twin, and its fallback)."""
    rows, cols = period
    shape = (sample.shape[0], rows * cols, len(LAGS))
    sums, counts = np.zeros(shape), np.zeros(shape)
    pairs = (np.s_[:, :, :], np.s_[:, :, :]), (np.s_[:, :, 1:], np.s_[:, :, :-1]), \
        (np.s_[:, :, FAR_LAG:], np.s_[:, :, :-FAR_LAG]), (np.s_[:, 1:], np.s_[:, :-1]), \
        (np.s_[:, FAR_LAG:], np.s_[:, :-FAR_LAG]), (np.s_[:, :, 2:], np.s_[:, :, :-2]), (np.s_[:, 2:], np.s_[:, :-2])
    for index, (r, c) in enumerate((r, c) for r in range(rows) for c in range(cols)):
        a = sample[:, r::rows, c::cols].astype(np.float64)
        b = other[:, r::rows, c::cols]
        d, m = a - b, a + b
        valid = (m > 2.0 * limits[0]) & (m < 2.0 * limits[1])
        invalid = ~valid
        d[invalid] = 0.0  # the pixels outside the limits count nowhere
        m[invalid] = 0.0
        # per row of each block: the difference less its least-squares line in the pair's sum (drift,
        # and row-wise flicker bands of a rolling shutter, move a row by its signal)
        n = np.maximum(np.count_nonzero(valid, axis=2, keepdims=True), 1).astype(np.float64)
        d -= d.sum(axis=2, keepdims=True) / n
        m -= m.sum(axis=2, keepdims=True) / n
        d[invalid] = 0.0
        m[invalid] = 0.0
        norm = np.sum(m * m, axis=2, keepdims=True)
        slope = np.divide(np.sum(d * m, axis=2, keepdims=True), norm, out=np.zeros_like(norm), where=norm > 0)
        d -= slope * m
        for lag, (x, y) in enumerate(pairs):
            sums[:, index, lag] = np.einsum("ijk,ijk->i", d[x], d[y])
            counts[:, index, lag] = np.count_nonzero(valid[x] & valid[y], axis=(1, 2))  # exact: counts of pairs
    return sums, counts
