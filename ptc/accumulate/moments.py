"""Streaming per-pixel temporal statistics: memory O(one frame) whatever the number of frames.

Two accumulators with one interface (``add``, ``merge``, ``mean``, ``variance``):

* :class:`ExactMoments` for uint8/uint16 data: integer sums of x and x², exact (uint32 where they
  cannot overflow, uint64 beyond). x² is formed in uint32 (``x*x`` on uint16 wraps).
* :class:`FloatMoments` for float (or wide integer) data: Chan/Welford in float64 around a shift
  (the first frame), with a per-pixel count so NaN/Inf pixels are skipped, not propagated.

Partial accumulators merge exactly, so frames may be decoded and accumulated in parallel.
"""

from __future__ import annotations

import mmap
from collections.abc import Callable, Sequence

import numpy as np

from ptc.accumulate.kernels import NO_TOTAL, compiled_variance, frame_sums, numpy_frame_sums, start_loading


class ExactMoments:
    """Exact per-pixel sums of x and x² over frames of unsigned integer data (≤ 16 bits).

    Σx is kept in uint32 (half the memory traffic of int64) while it cannot overflow, i.e. while
    frames · 65535 < 2³², and promoted to uint64 once before it could. Σx² is the sum of a uint32
    *block* and a uint64 total: squares go into the block while the sum of the frames' peak² since
    the last flush stays below 2³² (16 frames of 14-bit data, 256 of 12-bit), then the block is added
    to the uint64 total (allocated at the first flush) and emptied. So the frame-sized sums a frame
    touches are two uint32 arrays, not a uint32 and a uint64 one. Frames whose peak² exceeds 2³¹
    (values above 46 340 DN) add their squares to the uint64 total directly.
    """

    def __init__(self, shape: tuple[int, int]):
        self.shape = tuple(shape)
        start_loading(self.shape[0] * self.shape[1])  # the compiled sums, if numba is installed and the frames large
        self.n_frames = 0
        self.sum_x = populated_zeros(self.shape, np.uint32)
        self._block_x2 = populated_zeros(self.shape, np.uint32)
        self._block_load = 0  # Σ peak² of the frames in the block: an upper bound of its largest value
        self._total_x2: np.ndarray | None = None  # uint64, flushed blocks
        self.max_value = 0  # the largest value seen, DN

    @property
    def sum_x2(self) -> np.ndarray:
        """Per-pixel Σx², uint64 (a new array)."""
        total = self._block_x2.astype(np.uint64)
        if self._total_x2 is not None:
            total += self._total_x2
        return total

    @sum_x2.setter
    def sum_x2(self, value: np.ndarray) -> None:
        self._total_x2 = np.asarray(value, dtype=np.uint64)
        self._block_x2 = np.zeros(self._total_x2.shape, dtype=np.uint32)
        self._block_load = 0

    def subset(self, index) -> ExactMoments:
        """The moments of a part of the frame (e.g. one CFA plane ``np.s_[r::2, c::2]``), as views."""
        part = ExactMoments.__new__(ExactMoments)
        part.sum_x, part._block_x2 = self.sum_x[index], self._block_x2[index]
        part._total_x2 = None if self._total_x2 is None else self._total_x2[index]
        part.shape, part.n_frames, part.max_value = part.sum_x.shape, self.n_frames, self.max_value
        part._block_load = self._block_load
        return part

    def add(self, *frames: np.ndarray, peaks: Sequence[int | None] | None = None) -> None:
        """Add one or more frames (uint8 or uint16, same shape) to the sums.

        Frames given together are summed per pixel first (:func:`~ptc.accumulate.kernels.frame_sums`:
        one fused pass, compiled where numba is installed), so the frame-sized sums are read and written
        once per call: two frames per call move ~40 % less memory than two calls. ``peaks``: each frame's
        largest value where already known (e.g. from the probe's pass over it,
        :meth:`ptc.accumulate.probe.FrameProbe.add`), None where not: it is then found here.
        """
        for pixels in frames:
            _check_frame(pixels, self.shape)
        known = [None] * len(frames) if peaks is None else list(peaks)
        peaks = [(int(pixels.max()) if pixels.size else 0) if peak is None else int(peak)
                 for pixels, peak in zip(frames, known, strict=True)]
        load = sum(peak * peak for peak in peaks)
        if len(frames) > 1 and load >= 2 ** 32:  # their squares' sum could overflow a uint32 tile
            for pixels, peak in zip(frames, peaks):
                self.add(pixels, peaks=[peak])
            return
        direct = load >= 2 ** 31  # the block would need a flush every frame: add squares to the total
        if direct and self._total_x2 is None:
            self._total_x2 = populated_zeros(self.shape, np.uint64)
        elif not direct and self._block_load + load >= 2 ** 32:
            self._flush_block()
        if self.sum_x.dtype == np.uint32 and (self.n_frames + len(frames)) * 65535 >= 2 ** 32:
            self.sum_x = self.sum_x.astype(np.uint64)
        flats = [np.ascontiguousarray(pixels).reshape(-1) for pixels in frames]
        squares = self._total_x2 if direct else self._block_x2
        frame_sums(self.sum_x.reshape(-1), squares.reshape(-1), flats)
        if not direct:
            self._block_load += load
        self.n_frames += len(frames)
        self.max_value = max([self.max_value] + peaks)

    def add_pair_in(self, first: np.ndarray, second: np.ndarray, summing: Callable[[np.ndarray, np.ndarray], tuple]):
        """Add two frames through ``summing(sum_x, sum_x2)``, a pass that adds their Σx and Σx² to the two uint32
        arrays as :func:`~ptc.accumulate.kernels.frame_sums` does (values wrap modulo 2³²) and returns ((their
        largest values), anything) — e.g. :func:`ptc.accumulate.probe.paired_line_sums`, which takes the frames'
        line sums in the same pass. Returns that anything, or None (nothing called, nothing added) unless the
        sums are uint32 and the block of squares has room for two more frames of the largest value seen so far.

        The frames' own largest values are known only after the pass: where they would not have fit (the block
        needed a flush first), the pass is taken back exactly (the same values subtracted modulo 2³²) and the
        frames added by :meth:`add` with those values, so the sums are :meth:`add`'s integers either way."""
        for pixels in (first, second):
            _check_frame(pixels, self.shape)
        guess = 2 * self.max_value ** 2  # the next frames' largest values are most likely within the burst's so far
        if (self.sum_x.dtype != np.uint32 or self.max_value == 0 or (self.n_frames + 2) * 65535 >= 2 ** 32
                or guess >= 2 ** 31 or self._block_load + guess >= 2 ** 32):
            return None
        peaks, found = summing(self.sum_x, self._block_x2)
        load = sum(peak * peak for peak in peaks)
        if load >= 2 ** 31 or self._block_load + load >= 2 ** 32:
            flats = [pixels.reshape(-1) for pixels in (first, second)]
            numpy_frame_sums(self.sum_x.reshape(-1), self._block_x2.reshape(-1), flats, subtract=True)
            self.add(first, second, peaks=peaks)
            return found
        self._block_load += load
        self.n_frames += 2
        self.max_value = max(self.max_value, *peaks)
        return found

    def _flush_block(self) -> None:
        """Move the uint32 block of squares into the uint64 total."""
        if self._total_x2 is None:
            self._total_x2 = populated_zeros(self.shape, np.uint64)
        self._total_x2 += self._block_x2
        self._block_x2.fill(0)
        self._block_load = 0

    def _sum_x2_int64(self) -> np.ndarray:
        """Per-pixel Σx² as a new int64 array (Σx² < 2⁶³ for any N below ~2·10⁹ frames)."""
        total = self._block_x2.astype(np.int64)
        if self._total_x2 is not None:
            total += self._total_x2.view(np.int64)
        return total

    def merge(self, other: ExactMoments) -> ExactMoments:
        """Fold another accumulator of the same shape into this one (exact); returns self."""
        if other.shape != self.shape:
            raise ValueError(f"cannot merge moments of shape {other.shape} into {self.shape}")
        if self.sum_x.dtype == np.uint32 and (self.n_frames + other.n_frames) * 65535 >= 2 ** 32:
            self.sum_x = self.sum_x.astype(np.uint64)
        self.sum_x += other.sum_x
        self._flush_block()
        self._total_x2 += other.sum_x2
        self.n_frames += other.n_frames
        self.max_value = max(self.max_value, other.max_value)
        return self

    def count(self) -> np.ndarray | int:
        """Frames contributing to each pixel (the same for all pixels here)."""
        return self.n_frames

    def mean(self) -> np.ndarray:
        """Per-pixel temporal mean, float64, in DN."""
        return self.sum_x / float(self.n_frames)

    def variance(self) -> np.ndarray:
        """Per-pixel unbiased temporal variance (ddof = 1), float64, in DN², to float64 precision.

        Exact integers throughout: N·Σx² − (Σx)² in int64 while it fits (N < 32,768 frames of 16-bit
        data); beyond, with Σx = q·N + r, Σ(x − mean)² = Σx² − q·(Σx + r) − r²/N, whose integer part is
        exact in int64 for any N below ~2·10⁹ frames (Σx² < 2⁶³). Nothing cancels in floating point.
        """
        n = self.n_frames
        if n < 2:
            raise ValueError("the variance needs at least 2 frames")
        fits = float(n) * float(n) * float(self.max_value) ** 2 < 2.0 ** 62  # N·Σx² − (Σx)² fits int64: faster
        kernel = compiled_variance(self.sum_x, self._block_x2, self._total_x2) if fits else None
        if kernel is not None:  # the same integers and the same division, in one pass
            out = np.empty(self.shape)
            kernel(self.sum_x, self._block_x2, NO_TOTAL if self._total_x2 is None else self._total_x2, n, out)
            return out
        s1 = self.sum_x.astype(np.int64)
        if fits:
            numerator = self._sum_x2_int64()
            numerator *= n
            numerator -= np.multiply(s1, s1, out=s1)
            return numerator / float(n * (n - 1))
        q, r = np.divmod(s1, n)
        s1 += r
        s1 *= q
        deviations = self._sum_x2_int64()
        deviations -= s1
        return (deviations - (r * r) / n) / (n - 1)


class FloatMoments:
    """Per-pixel mean and M2 in float64 by Chan/Welford updates around a shift; skips non-finite values."""

    def __init__(self, shape: tuple[int, int]):
        self.shape = tuple(shape)
        self.n_frames = 0
        self.shift: np.ndarray | None = None
        self.n = np.zeros(self.shape, dtype=np.int64)
        self.mean_dev = np.zeros(self.shape, dtype=np.float64)  # mean of (x − shift)
        self.m2 = np.zeros(self.shape, dtype=np.float64)
        self.n_nonfinite = 0

    def subset(self, index) -> FloatMoments:
        """The moments of a part of the frame (e.g. one CFA plane ``np.s_[r::2, c::2]``), as views."""
        part = FloatMoments.__new__(FloatMoments)
        part.n, part.mean_dev, part.m2 = self.n[index], self.mean_dev[index], self.m2[index]
        part.shift = None if self.shift is None else self.shift[index]
        part.shape, part.n_frames, part.n_nonfinite = part.n.shape, self.n_frames, self.n_nonfinite
        return part

    def add(self, *frames: np.ndarray) -> None:
        """Add frames (any real dtype, same shape) one by one; NaN/Inf pixels are counted and skipped."""
        for pixels in frames:
            self._add_one(pixels)

    def _add_one(self, pixels: np.ndarray) -> None:
        _check_frame(pixels, self.shape)
        x = pixels.astype(np.float64, copy=False)
        finite = np.isfinite(x)
        self.n_nonfinite += int(finite.size - np.count_nonzero(finite))
        if self.shift is None:
            self.shift = np.where(finite, x, 0.0)
        dev = np.where(finite, x - self.shift, 0.0)
        self.n += finite
        delta = dev - self.mean_dev
        with np.errstate(invalid="ignore", divide="ignore"):
            self.mean_dev += np.where(finite, delta / np.maximum(self.n, 1), 0.0)
        self.m2 += np.where(finite, delta * (dev - self.mean_dev), 0.0)
        self.n_frames += 1

    def merge(self, other: FloatMoments) -> FloatMoments:
        """Fold another accumulator into this one with Chan's parallel formula; returns self."""
        if other.shape != self.shape:
            raise ValueError(f"cannot merge moments of shape {other.shape} into {self.shape}")
        if other.shift is None:
            return self
        if self.shift is None:
            self.__dict__.update({k: (v.copy() if isinstance(v, np.ndarray) else v)
                                  for k, v in other.__dict__.items()})
            return self
        other_mean = other.mean_dev + (other.shift - self.shift)
        n = self.n + other.n
        delta = other_mean - self.mean_dev
        with np.errstate(invalid="ignore", divide="ignore"):
            frac = np.where(n > 0, other.n / np.maximum(n, 1), 0.0)
        self.mean_dev = self.mean_dev + delta * frac
        self.m2 = self.m2 + other.m2 + delta * delta * self.n * frac
        self.n = n
        self.n_frames += other.n_frames
        self.n_nonfinite += other.n_nonfinite
        return self

    def count(self) -> np.ndarray:
        """Finite values seen per pixel."""
        return self.n

    def mean(self) -> np.ndarray:
        """Per-pixel temporal mean, float64 (NaN where no finite value was seen)."""
        with np.errstate(invalid="ignore"):
            return np.where(self.n > 0, self.mean_dev + self.shift, np.nan)

    def variance(self) -> np.ndarray:
        """Per-pixel unbiased temporal variance (ddof = 1), float64 (NaN where fewer than 2 values)."""
        if self.n_frames < 2:
            raise ValueError("the variance needs at least 2 frames")
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.n > 1, self.m2 / (self.n - 1), np.nan)




#: Arrays of at least this many bytes are mapped and populated by :func:`populated_zeros` (smaller ones come
#: from the heap, whose freed memory the ``ptc`` command keeps for reuse: :mod:`ptc.core.memory`).
POPULATE_MIN_BYTES = 4 << 20


def populated_zeros(shape: tuple[int, ...], dtype) -> np.ndarray:
    """A new zeroed array whose pages are mapped in one system call (Linux ``MAP_POPULATE``), else ``np.zeros``.

    ``np.zeros`` maps a frame-sized array lazily: the kernel zeroes each page on its first touch, a page fault
    per page (or per 2 MB huge page). On this project's 2-core VM, the first pass of a 24 MP burst's sums over
    their two fresh 96 MB arrays took 0.24 s of CPU (mostly in the kernel, on huge pages freshly backed by the
    host; 0.12 s with 4 KiB pages) against 15 ms for every later pass; populated in one call they cost 0.04 s.
    The memory is the same (the sums touch every page at once anyway)."""
    dtype = np.dtype(dtype)
    nbytes = int(np.prod(shape)) * dtype.itemsize
    populate = getattr(mmap, "MAP_POPULATE", None)
    if nbytes < POPULATE_MIN_BYTES or populate is None:
        return np.zeros(shape, dtype=dtype)
    try:
        mapped = mmap.mmap(-1, nbytes, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS | populate)
    except OSError:  # no such mapping here (or no memory for it now): numpy's own, as before
        return np.zeros(shape, dtype=dtype)
    return np.frombuffer(mapped, dtype=dtype).reshape(shape)


def moments_for(pixels: np.ndarray) -> ExactMoments | FloatMoments:
    """The right (empty) accumulator for frames like ``pixels``: exact for ≤16-bit unsigned ints."""
    if pixels.dtype in (np.uint8, np.uint16):
        return ExactMoments(pixels.shape)
    return FloatMoments(pixels.shape)


def _check_frame(pixels: np.ndarray, shape: tuple[int, ...]) -> None:
    if pixels.shape != shape:
        raise ValueError(f"frame of shape {pixels.shape} does not match {shape}")
