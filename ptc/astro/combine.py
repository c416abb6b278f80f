"""Per-pixel combination of N frames with outlier rejection (the kernel of master darks, :mod:`ptc.astro.masters`).

Combination methods (``CombineParameters.method``)
--------------------------------------------------
Every rejecting method works on each pixel's N values sorted, so the values kept are always one
contiguous run ``[lo, hi)`` of the sorted values; the interval's mean and sample variance come from
prefix sums, its median from two look-ups. Rejected values are counted per pixel.

``winsorized`` (default)
    Repeat until no value is rejected: centre m = median of the kept values; scale σ from the kept
    values winsorized at m ± 1.5σ, iterated σ ← 1.134·std(winsorized, ddof=1) from the sample std
    until it changes by less than 5·10⁻⁴ relative (the PixInsight/Siril recipe, but the clip always
    starts from the kept values rather than the previous winsorized copy); reject values with
    ``m − x > sigma_low·σ`` or ``x − m > sigma_high·σ``. The scale is never taken below
    ``min_sigma_dn`` (1/√12 DN for integer data: the rounding noise), so quantized low-noise data
    do not lose legitimate values. The result is the mean of the kept values. A single cosmic ray is
    rejected at N = 5: the winsorization shrinks σ by ×0.76 per step until it reaches the inliers' scale.
``sigma-clip``
    Siril's ``rej s`` (``SIGMA`` in its rejection_float.c): centre = median of the kept values,
    scale = their sample standard deviation (ddof = 1, about their mean), reject beyond
    ``sigma_low``/``sigma_high`` scales from the median, iterate until nothing changes. Siril stops
    rejecting in frame order once four values would remain; here, order-independently, the values
    farthest from the median go first and at least ``min_kept`` (4) values stay. With one outlier its
    z-score from the median is at most √N, so at N = 5 a cosmic ray survives a 3σ clip (as in Siril).
``mean`` and ``median``
    No rejection (NaN values are skipped by every method).

Layout and cost
---------------
A chunk of P pixels is an (N, P) array sorted along axis 0 (row j holds every pixel's j-th smallest
value), so the frames' rows are sorted where they lie and every whole-chunk step is a run of
contiguous row operations. The first rejection round is decided for every pixel from the median,
the extremes and the sample moments; only pixels that may lose a value go on, as a compacted subset
with prefix sums (or, where numba is installed, one pixel at a time in a compiled loop without numpy
round trips: :func:`ptc.astro.combine_kernels.reject_rounds`, equal bit for bit). For ``winsorized`` the iteration is not run on pixels it cannot change:
h(σ) = max(1.134·std(values clipped at m ± 1.5σ), floor) never decreases when σ grows (a wider clip
moves each clipped value away from the clipped mean), so if the start σ₀ and one evaluation h(s)
are ≥ s, every iterate stays ≥ s; with s just above the scale the extremes need (``SCREEN_MARGIN``),
such a pixel keeps all its values whatever the iteration would give. The others run it exactly.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from ptc.core.errors import InputError

METHODS = ("winsorized", "sigma-clip", "mean", "median")
WINSOR_CLIP = 1.5  # winsorization bound, in current scales
WINSOR_CORRECTION = 1.134  # std of a normal winsorized at ±1.5σ is σ/1.134
WINSOR_TOLERANCE = 5e-4  # relative change of σ at which the winsorization has converged
QUANTIZATION_SIGMA_DN = 12 ** -0.5
IQR_PER_SIGMA = 1.349  # interquartile range of a normal distribution, in σ
#: Relative margin of the winsorized screen (far above the float32 rounding of the clipped values, ~1e-7):
#: a pixel whose scale may lie this close to the one its extremes need runs the full iteration.
SCREEN_MARGIN = 1e-3
_BUFFERS = threading.local()  # per-thread work arrays (:func:`_scratch`)
_KERNELS: dict[str, object] = {}  # "module": ptc.astro.combine_kernels, or None without numba (:func:`kernels`)
_KERNELS_LOCK = threading.Lock()


def kernels():
    """The compiled kernel module (:mod:`ptc.astro.combine_kernels`: the column sort), or None when numba is
    not installed; the numpy sort it equals bit for bit is used then."""
    with _KERNELS_LOCK:
        if "module" not in _KERNELS:
            try:
                import ptc.astro.combine_kernels as module
            except Exception:  # noqa: BLE001 — numba absent or broken: the numpy path does the work
                module = None
            _KERNELS["module"] = module
        return _KERNELS["module"]


def _compiled_for(stack: np.ndarray):
    """The kernel module if it takes this (N, P) stack (integers, C-contiguous, 2 ≤ N ≤ its limit), else None."""
    module = kernels()
    if module is None or stack.dtype.kind not in "ui" or not stack.flags.c_contiguous:
        return None
    return module if 2 <= stack.shape[0] <= module.MAX_FRAMES else None


@dataclass(frozen=True)
class CombineParameters:
    """How N values per pixel are combined.

    method : ``"winsorized"``, ``"sigma-clip"``, ``"mean"`` or ``"median"`` (module docstring).
    sigma_low, sigma_high : rejection thresholds below/above the centre, in scales (σ).
    min_kept : fewest values a pixel keeps (rejection stops there; Siril's limit is 4).
    max_iterations : cap on rejection rounds.
    winsor_steps : cap on winsorization steps per round (quantized data can oscillate between two
        scales instead of converging; from the interquartile start a few steps suffice).
    min_sigma_dn : floor of the winsorized scale, DN (``None``: 1/√12 for integer data, 0 for float).
    """

    method: str = "winsorized"
    sigma_low: float = 3.0
    sigma_high: float = 3.0
    min_kept: int = 4
    max_iterations: int = 100
    winsor_steps: int = 5
    min_sigma_dn: float | None = None

    def __post_init__(self):
        if self.method not in METHODS:
            raise InputError(None, f"unknown combination method {self.method!r} (expected {', '.join(METHODS)})")
        if not (self.sigma_low > 0 and self.sigma_high > 0 and self.min_kept >= 1 and self.max_iterations >= 1):
            raise InputError(None, "need sigma_low, sigma_high > 0, min_kept ≥ 1 and max_iterations ≥ 1")


@dataclass
class Columns:
    """One chunk of pixels' values, sorted per pixel along axis 0, relative to a per-pixel reference.

    d : (N, P) float32, sorted values minus ``ref`` (missing values +inf, last).
    ref : (P,) float64 reference value per pixel (a middle value), DN.
    s1, s2 : (N + 1, P) float64 prefix sums of d and d² over axis 0 (made on demand: :meth:`with_sums`).
    """

    d: np.ndarray
    ref: np.ndarray
    s1: np.ndarray | None = None
    s2: np.ndarray | None = None

    def take(self, pixels: np.ndarray) -> Columns:
        """The pixels ``pixels`` (sorted, distinct indices) only, with their prefix sums if this chunk has them."""
        if pixels.size == self.d.shape[1]:
            return self
        if self.s1 is None:
            return Columns(self.d[:, pixels], self.ref[pixels])
        return Columns(self.d[:, pixels], self.ref[pixels], self.s1[:, pixels], self.s2[:, pixels])

    def with_sums(self) -> Columns:
        """This chunk with its prefix sums."""
        d = _finite_values(self.d)
        s1 = np.zeros((d.shape[0] + 1, d.shape[1]))
        s2 = np.zeros_like(s1)
        for j, row in enumerate(d):  # row by row: numpy's cumsum over axis 0 is ~10× slower
            np.add(s1[j], row, out=s1[j + 1])
            np.add(s2[j], np.square(row, dtype=np.float64), out=s2[j + 1])
        return Columns(self.d, self.ref, s1, s2)

    def at(self, index: np.ndarray) -> np.ndarray:
        """Per pixel p, the sorted value ``d[index[p], p]`` (float32)."""
        return _at(self.d, index)


def _at(table: np.ndarray, index: np.ndarray) -> np.ndarray:
    """Per column p, ``table[index[p], p]``; one row when every index is the same."""
    if index.size and (index == index[0]).all():
        return table[index[0]]
    return np.take_along_axis(table, index[None, :], axis=0)[0]


def _sorted_copy(stack: np.ndarray, overwrite: bool) -> np.ndarray:
    """``stack`` (N, P) sorted along axis 0 (float data as float32, NaN last; integers in their own type,
    faster than float32 and in the same order), in place when ``overwrite`` allows."""
    if stack.dtype.kind == "f":
        values = stack.astype(np.float32, copy=not overwrite)
    else:
        values = stack if overwrite else stack.copy()
    compiled = _compiled_for(values)
    if compiled is not None:
        compiled.sort_columns(values)  # numpy sorts each of the P short columns with a per-column overhead
    else:
        values.sort(axis=0)
    return values


def sorted_columns(stack: np.ndarray, overwrite: bool = False) -> tuple[Columns, np.ndarray]:
    """Sorted per-pixel values of an (N, P) stack, and per pixel the count of finite values.

    overwrite : ``stack``'s contents may be overwritten (sorted in place) instead of copied.
    """
    n = stack.shape[0]
    floating = stack.dtype.kind == "f"
    values = _sorted_copy(stack, overwrite)
    finite = n - np.count_nonzero(np.isnan(values), axis=0) if floating else np.full(stack.shape[1], n)
    ref = _at(values, np.maximum(finite - 1, 0) // 2).astype(np.float64)
    ref[finite == 0] = 0.0
    d = values if floating else values.astype(np.float32)
    d -= ref.astype(np.float32)
    if floating:
        d[np.isnan(d)] = np.inf  # stays last in the sort; never inside a kept interval
    return Columns(d, ref), finite


def _finite_values(d: np.ndarray) -> np.ndarray:
    """``d`` with its ±inf (missing values) as 0, for sums; ``d`` itself when all are finite."""
    return d if np.isfinite(d[-1]).all() else np.where(np.isfinite(d), d, np.float32(0.0))


def _mean_and_std(sum1: np.ndarray, sum2: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and sample std (ddof = 1; 0 for one value) of n values from their sum and sum of squares."""
    n = np.maximum(n, 1)
    mean = sum1 / n
    return mean, np.sqrt(np.maximum(sum2 - sum1 * mean, 0.0) / np.maximum(n - 1, 1))


def _sums(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per column, the float64 sum and sum of squares of float32 ``values`` (N, P) (no float64 copy made)."""
    return values.sum(axis=0, dtype=np.float64), np.einsum("ij,ij->j", values, values, dtype=np.float64)


def column_moments(c: Columns, finite: np.ndarray, integer: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Mean (relative to ``ref``) and sample std (ddof = 1) of all finite values, without prefix sums.

    integer : the values are whole numbers; then columns whose N·max(d²) < 2²⁴ are summed in float32,
        ~3× faster and exact (every partial sum is an integer float32 holds), the others in float64.
    """
    d = _finite_values(c.d)
    if not integer:
        return _mean_and_std(*_sums(d), finite)
    sum1, sum2 = d.sum(axis=0), np.einsum("ij,ij->j", d, d)
    wide = np.flatnonzero(d.shape[0] * np.maximum(np.square(d[0]), np.square(d[-1])) >= 2.0 ** 24)
    if wide.size:
        sum1, sum2 = sum1.astype(np.float64), sum2.astype(np.float64)
        sum1[wide], sum2[wide] = _sums(d[:, wide])
    return _mean_and_std(sum1, sum2, finite)


def interval_moments(c: Columns, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean (relative to ``ref``) and sample std (ddof = 1; 0 for one value) of the values in [lo, hi)."""
    return _mean_and_std(_at(c.s1, hi) - _at(c.s1, lo), _at(c.s2, hi) - _at(c.s2, lo), hi - lo)


def interval_median(c: Columns, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Median (relative to ``ref``) of the values in [lo, hi) (mean of the two middle ones when even)."""
    last = np.maximum(hi - 1, lo)
    return 0.5 * (c.at((lo + last) // 2).astype(np.float64) + c.at((lo + last + 1) // 2))


def _count_below(d: np.ndarray, limit: np.ndarray, inclusive: bool) -> np.ndarray:
    """Per column of sorted ``d``, how many values are < limit (≤ with ``inclusive``)."""
    compare = np.less_equal if inclusive else np.less
    return np.count_nonzero(compare(d, limit.astype(np.float32)), axis=0)


def _scratch(size: int) -> np.ndarray:
    """A float32 work array of ``size`` values, owned by the calling thread and reused by its later calls
    (no fresh pages to fault in per band); grown when a call needs more."""
    buffer = getattr(_BUFFERS, "float32", None)
    if buffer is None or buffer.size < size:
        buffer = _BUFFERS.float32 = np.empty(size, np.float32)
    return buffer[:size]


def _compiled_float(d: np.ndarray):
    """The kernel module if it takes this (N, P) array (float32, any strides: a column subset ``d[:, pixels]``
    is laid out column-major), else None."""
    return kernels() if d.dtype == np.float32 and d.ndim == 2 else None


def _per_column(values, columns: int, dtype) -> np.ndarray:
    """``values`` (a scalar or one per column) as a new writable array of ``columns`` values of ``dtype``: the
    kernels are compiled for writable contiguous arrays only (a read-only broadcast would compile another
    specialization)."""
    out = np.empty(columns, dtype)
    out[...] = values
    return out


def winsorized_step(d: np.ndarray, centre: np.ndarray, sigma: np.ndarray, n: np.ndarray, floor: float,
                    lo: np.ndarray | None = None, hi: np.ndarray | None = None) -> np.ndarray:
    """max(1.134 · std(ddof = 1) of each column's values clipped at centre ± 1.5·sigma, floor), DN.

    Only the values of rows [lo, hi) of each column count (``None``: all); n is their number (≥ 2).
    Compiled in one pass where numba is installed (:func:`ptc.astro.combine_kernels.winsorized_step`, equal
    bit for bit); numpy's clipped copy goes to the thread's :func:`_scratch` array.
    """
    compiled = _compiled_float(d)
    if compiled is not None:
        columns = d.shape[1]
        lo = 0 if lo is None else lo
        hi = d.shape[0] if hi is None else hi
        return compiled.winsorized_step(d, _per_column(centre, columns, np.float32),
                                        _per_column(sigma, columns, np.float64), _per_column(n, columns, np.int64),
                                        float(floor), _per_column(lo, columns, np.int64),
                                        _per_column(hi, columns, np.int64), WINSOR_CLIP, WINSOR_CORRECTION)
    inside = None if lo is None else _inside(d, lo, hi)
    bound = (WINSOR_CLIP * sigma).astype(np.float32)
    centre32 = centre.astype(np.float32)
    # np.clip, ~3× faster as two passes
    clipped = np.maximum(d, centre32 - bound, out=_scratch(d.size).reshape(d.shape))
    np.minimum(clipped, centre32 + bound, out=clipped)
    if inside is not None:
        clipped *= inside  # clipped values are finite, so 0 outside
    sum1, sum2 = _sums(clipped)
    return np.maximum(WINSOR_CORRECTION * np.sqrt(np.maximum(sum2 - sum1 ** 2 / n, 0.0) / (n - 1)), floor)


def _inside(d: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray | None:
    """1 for the values in [lo, hi) of each column, else 0 (float32), or None when every interval is the whole column."""
    if not ((lo > 0) | (hi < d.shape[0])).any():
        return None
    rows = np.arange(d.shape[0])[:, None]
    return ((rows >= lo) & (rows < hi)).astype(np.float32)


def winsorized_sigma(d: np.ndarray, lo, hi, centre, sigma, params: CombineParameters, floor: float,
                     enough: np.ndarray | None = None) -> np.ndarray:
    """The winsorized scale (DN) of each column's sorted values in [lo, hi) around ``centre``, from ``sigma``.

    enough : per column, a scale (DN) at which the column may stop early, because every later step is
        known to stay above it (:func:`_winsorized_screen`); ``None``: none stops early.
    The columns still iterating are kept compacted: a column leaves the working arrays at the step
    where it converges (or reaches ``enough``), so each step clips and sums only the moving columns.
    """
    compiled = _compiled_float(d)
    if compiled is not None:  # each column's whole iteration in one compiled loop, equal bit for bit
        columns = d.shape[1]
        return compiled.winsorized_iterations(d, _per_column(lo, columns, np.int64), _per_column(hi, columns, np.int64),
                                              _per_column(centre, columns, np.float32),
                                              _per_column(sigma, columns, np.float64), float(floor),
                                              _per_column(np.inf if enough is None else enough, columns, np.float64),
                                              enough is not None, params.winsor_steps, WINSOR_TOLERANCE, WINSOR_CLIP,
                                              WINSOR_CORRECTION)
    sigma = np.maximum(sigma, floor)
    pixels = np.flatnonzero(hi - lo > 1)
    part = d if pixels.size == d.shape[1] else d[:, pixels]
    lo, hi = lo[pixels], hi[pixels]
    n, part_centre, old = hi - lo, centre[pixels].astype(np.float32), sigma[pixels]
    stop = None if enough is None else enough[pixels]
    for _ in range(params.winsor_steps):
        if not pixels.size:
            break
        new = winsorized_step(part, part_centre, old, n, floor, lo, hi)
        sigma[pixels] = new
        moving = np.abs(new - old) > WINSOR_TOLERANCE * old
        if stop is not None:
            moving &= new < stop
        if not moving.all():
            keep = np.flatnonzero(moving)
            pixels, part, n, part_centre, new = pixels[keep], part[:, keep], n[keep], part_centre[keep], new[keep]
            stop = None if stop is None else stop[keep]
            lo, hi = lo[keep], hi[keep]
        old = new
    return sigma


def _start_sigma(c: Columns, lo: np.ndarray, hi: np.ndarray, sample_sigma: np.ndarray) -> np.ndarray:
    """Where the winsorization starts: the sample std, or the interquartile scale when smaller.

    An outlier inflates the sample std (the winsorization then needs ~25 steps to shrink it); the
    interquartile range of the sorted values ignores it, so the iteration starts near its fixed point.
    """
    n = np.maximum(hi - lo, 1)
    with np.errstate(invalid="ignore"):  # pixels without finite values: inf − inf
        quartile = c.at(lo + (3 * (n - 1)) // 4).astype(np.float64) - c.at(lo + (n - 1) // 4)
    return np.minimum(sample_sigma, np.maximum(quartile / IQR_PER_SIGMA, 0.0) + 1e-12)


def _keep_nearest(c: Columns, lo, hi, new_lo, new_hi, centre, need) -> None:
    """Give back rejected values, nearest the centre first, until [new_lo, new_hi) holds ``need`` (in place)."""
    last = c.d.shape[0] - 1
    short = np.flatnonzero(new_hi - new_lo < need)
    while short.size:
        part = c.d[:, short]
        below_ok, above_ok = new_lo[short] > lo[short], new_hi[short] < hi[short]
        below = np.where(below_ok, centre[short] - _at(part, np.maximum(new_lo[short] - 1, 0)), np.inf)
        above = np.where(above_ok, _at(part, np.minimum(new_hi[short], last)) - centre[short], np.inf)
        take_below = below <= above
        new_lo[short[take_below]] -= 1
        new_hi[short[~take_below]] += 1
        short = short[new_hi[short] - new_lo[short] < need[short]]


def _thresholds(c: Columns, lo, hi, centre, sigma, params: CombineParameters) -> tuple[np.ndarray, np.ndarray]:
    """The interval [lo', hi') ⊆ [lo, hi) of values within the rejection thresholds, at least ``min_kept`` long."""
    new_lo = np.maximum(_count_below(c.d, centre - params.sigma_low * sigma, False), lo)
    new_hi = np.maximum(np.minimum(_count_below(c.d, centre + params.sigma_high * sigma, True), hi), new_lo)
    _keep_nearest(c, lo, hi, new_lo, new_hi, centre, np.minimum(params.min_kept, hi - lo))
    return new_lo, new_hi


def _within(c: Columns, lo, hi, centre, sigma, params: CombineParameters) -> np.ndarray:
    """Whether the extremes of each pixel's values in [lo, hi) lie within the rejection thresholds."""
    low_ok = c.at(lo) >= centre - params.sigma_low * sigma
    return low_ok & (c.at(np.maximum(hi - 1, lo)) <= centre + params.sigma_high * sigma)


def _winsorized_screen(c: Columns, lo, hi, centre, start, params: CombineParameters,
                       floor: float) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel, whether its winsorized scale from ``start`` certainly keeps all its values in [lo, hi),
    and a scale s' (DN; inf where none was shown) such that once any step reaches s', all values are kept.

    The scale the extremes need is s = max((m − min)/sigma_low, (max − m)/sigma_high); with
    s' = s·(1 + margin) and h(s') ≥ s'·(1 + margin), every step after one ≥ s' stays ≥ s' (module
    docstring); σ₀ ≥ s' settles the pixel before any step.
    """
    with np.errstate(invalid="ignore"):  # pixels without finite values (never candidates): inf − inf
        need = np.maximum((centre - c.at(lo)) / params.sigma_low,
                          (c.at(np.maximum(hi - 1, lo)) - centre) / params.sigma_high) * (1 + SCREEN_MARGIN)
        holds = winsorized_step(c.d, centre, need, np.maximum(hi - lo, 2), floor, lo, hi)
        enough = np.where(holds >= need * (1 + SCREEN_MARGIN), need, np.inf)
    return np.maximum(start, floor) >= enough, enough


def _round_scale(c: Columns, lo, hi, centre, sample_sigma, params: CombineParameters,
                 floor: float) -> tuple[np.ndarray, np.ndarray]:
    """Which pixels a rejection round on [lo, hi) (``centre``: its median) rejects values from, and their scale.

    sigma-clip: the sample std. winsorized: :func:`winsorized_sigma`, run only on the pixels that
    :func:`_winsorized_screen` cannot settle (the others keep all their values: their scale is not needed);
    compiled in one pass where numba is installed (:func:`ptc.astro.combine_kernels.winsorized_round`).
    """
    if params.method != "winsorized":
        return ~_within(c, lo, hi, centre, sample_sigma, params), sample_sigma
    compiled = _compiled_float(c.d)
    if compiled is None:
        return _winsorized_round(c, lo, hi, centre, sample_sigma, params, floor)
    columns = c.d.shape[1]
    return compiled.winsorized_round(c.d, _per_column(lo, columns, np.int64), _per_column(hi, columns, np.int64),
                                     _per_column(centre, columns, np.float64),
                                     _per_column(sample_sigma, columns, np.float64), float(floor),
                                     float(params.sigma_low), float(params.sigma_high), SCREEN_MARGIN, IQR_PER_SIGMA,
                                     params.winsor_steps, WINSOR_TOLERANCE, WINSOR_CLIP, WINSOR_CORRECTION)


def _winsorized_round(c: Columns, lo, hi, centre, sample_sigma, params: CombineParameters,
                      floor: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_round_scale` for ``winsorized`` in numpy steps (the twin of
    :func:`ptc.astro.combine_kernels.winsorized_round`): the start scale, the screen, the iteration of the
    pixels it cannot settle, the threshold test of their extremes."""
    start = _start_sigma(c, lo, hi, sample_sigma)
    keeps, enough = _winsorized_screen(c, lo, hi, centre, start, params, floor)
    unsure = np.flatnonzero(~keeps)
    part, u_lo, u_hi, u_centre = Columns(c.d[:, unsure], c.ref[unsure]), lo[unsure], hi[unsure], centre[unsure]
    sigma = np.full(len(lo), np.nan)
    sigma[unsure] = winsorized_sigma(part.d, u_lo, u_hi, u_centre, start[unsure], params, floor, enough[unsure])
    rejecting = np.zeros(len(lo), bool)
    rejecting[unsure] = ~_within(part, u_lo, u_hi, u_centre, sigma[unsure], params)
    return rejecting, sigma


def reject(c: Columns, finite: np.ndarray, centre: np.ndarray, sample_sigma: np.ndarray,
           params: CombineParameters, floor: float) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray], np.ndarray]:
    """The pixels that lose values in iterated rejection, their kept intervals [lo, hi), and the mean of the
    values kept (relative to ``ref``).

    ``centre`` and ``sample_sigma`` are every pixel's median and sample std: the first round runs on every
    pixel at once; the later rounds only on the pixels that lost values, compiled per pixel where numba is
    installed (:func:`ptc.astro.combine_kernels.reject_rounds`, equal bit for bit), else :func:`_reject_rounds`.
    """
    rejecting, sigma = _round_scale(c, np.zeros_like(finite), finite, centre, sample_sigma, params, floor)
    pixels = np.flatnonzero(rejecting & (finite > params.min_kept))
    compiled = _compiled_float(c.d)
    if compiled is None:
        return pixels, *_reject_rounds(c, pixels, finite, centre[pixels], sigma[pixels], params, floor)
    lo, hi, mean = compiled.reject_rounds(c.d, pixels, np.ascontiguousarray(finite, np.int64), centre[pixels],
                                          sigma[pixels], params.method == "winsorized", float(floor),
                                          float(params.sigma_low), float(params.sigma_high), params.min_kept,
                                          params.max_iterations, SCREEN_MARGIN, IQR_PER_SIGMA, params.winsor_steps,
                                          WINSOR_TOLERANCE, WINSOR_CLIP, WINSOR_CORRECTION)
    return pixels, (lo, hi), mean


def _reject_rounds(c: Columns, pixels: np.ndarray, finite: np.ndarray, centre: np.ndarray, sigma: np.ndarray,
                   params: CombineParameters, floor: float) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray]:
    """The rounds of :func:`reject` after the first (which rejects values from ``pixels`` with its ``centre`` and
    scale ``sigma``, one per pixel), in numpy steps on the pixels still losing values, compacted as they drop
    out (with prefix sums): their kept intervals [lo, hi) and the mean of the values kept."""
    part = c.take(pixels).with_sums()
    lo, hi = np.zeros(pixels.size, dtype=np.int64), finite[pixels].astype(np.int64)
    active, sub, a_centre, a_sigma = np.arange(pixels.size), part, centre, sigma
    for round_ in range(params.max_iterations):
        if round_:
            a_lo, a_hi = lo[active], hi[active]
            a_centre = interval_median(sub, a_lo, a_hi)
            rejecting, a_sigma = _round_scale(sub, a_lo, a_hi, a_centre, interval_moments(sub, a_lo, a_hi)[1],
                                              params, floor)
            going = np.flatnonzero(rejecting)
            active, sub, a_centre, a_sigma = active[going], sub.take(going), a_centre[going], a_sigma[going]
        if not active.size:
            break
        a_lo, a_hi = lo[active], hi[active]
        new_lo, new_hi = _thresholds(sub, a_lo, a_hi, a_centre, a_sigma, params)
        lo[active], hi[active] = new_lo, new_hi
        # unchanged although a round rejects: the float32 limit of the count rounded onto a value
        going = np.flatnonzero(((new_lo != a_lo) | (new_hi != a_hi)) & (new_hi - new_lo > params.min_kept))
        active, sub = active[going], sub.take(going)
    return (lo, hi), interval_moments(part, lo, hi)[0]


def integer_median(flat: np.ndarray, overwrite: bool = False) -> np.ndarray:
    """Per column of an (N, P) integer stack, the median as float64 (mean of the two middle values for even N):
    the columns sorted by the compiled network (:mod:`ptc.astro.combine_kernels`, ~10× faster than numpy's
    selection at N = 30), else by selection (numpy's introselect puts the two middle values in place);
    ``overwrite``: ``flat`` may be reordered."""
    n = flat.shape[0]
    values = flat if overwrite else flat.copy()
    compiled = _compiled_for(values)
    if compiled is not None:
        compiled.sort_columns(values)
    else:
        values.partition(sorted({(n - 1) // 2, n // 2}), axis=0)
    return 0.5 * (values[(n - 1) // 2].astype(np.float64) + values[n // 2])


def combine_stack(stack: np.ndarray, params: CombineParameters = CombineParameters(),
                  overwrite: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Combine an (N, ...) stack of frames (or bands) along axis 0.

    Returns the combined values (float32, DN, shape ``stack.shape[1:]``; NaN where a pixel had no
    finite value) and the number of values rejected per pixel (uint16, NaNs not counted).
    ``overwrite``: the stack's contents may be reordered in place (saves a copy of it).
    """
    n, shape = stack.shape[0], stack.shape[1:]
    flat = stack.reshape(n, -1)
    rejected = np.zeros(flat.shape[1], np.uint16)
    if flat.dtype.kind in "ui" and params.method in ("mean", "median"):  # exact without the float32 copy
        if params.method == "mean":
            value = flat.sum(axis=0, dtype=np.float64) / n
        else:
            value = integer_median(flat, overwrite)
        return value.astype(np.float32).reshape(shape), rejected.reshape(shape)
    c, finite = sorted_columns(flat, overwrite)
    lo = np.zeros_like(finite)
    if params.method == "median":
        value = interval_median(c, lo, finite)
    else:
        value, sample_sigma = column_moments(c, finite, integer=stack.dtype.kind in "ui")
        if params.method != "mean":
            floor = params.min_sigma_dn
            if floor is None:
                floor = QUANTIZATION_SIGMA_DN if stack.dtype.kind in "ui" else 0.0
            centre = interval_median(c, lo, finite)
            pixels, (kept_lo, kept_hi), value[pixels] = reject(c, finite, centre, sample_sigma, params, floor)
            rejected[pixels] = finite[pixels] - (kept_hi - kept_lo)
    value = value + c.ref
    value[finite == 0] = np.nan
    return value.astype(np.float32).reshape(shape), rejected.reshape(shape)
