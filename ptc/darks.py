"""Master darks: per-pixel combination of N frames with outlier rejection, streamed in row bands.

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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ptc.errors import InputError
from ptc.ingest.frame import FrameInfo

METHODS = ("winsorized", "sigma-clip", "mean", "median")
WINSOR_CLIP = 1.5  # winsorization bound, in current scales
WINSOR_CORRECTION = 1.134  # std of a normal winsorized at ±1.5σ is σ/1.134
WINSOR_TOLERANCE = 5e-4  # relative change of σ at which the winsorization has converged
QUANTIZATION_SIGMA_DN = 12 ** -0.5
IQR_PER_SIGMA = 1.349  # interquartile range of a normal distribution, in σ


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
class _Sorted:
    """One chunk of pixels' values, sorted per pixel, relative to a per-pixel reference.

    d : (P, N) float32, sorted values minus ``ref`` (NaN last).
    ref : (P,) float64 reference value per pixel (a middle value), DN.
    s1, s2 : (P, N + 1) float64 prefix sums of d and d² (made on demand: :meth:`with_sums`).
    """

    d: np.ndarray
    ref: np.ndarray
    s1: np.ndarray | None = None
    s2: np.ndarray | None = None

    def take(self, rows: np.ndarray) -> "_Sorted":
        """The pixels ``rows`` only, with their prefix sums."""
        part = _Sorted(self.d[rows], self.ref[rows])
        return part.with_sums() if self.s1 is None else _Sorted(part.d, part.ref, self.s1[rows], self.s2[rows])

    def with_sums(self) -> "_Sorted":
        """This chunk with its prefix sums."""
        d = _finite_values(self.d).astype(np.float64)
        s1 = np.zeros((len(d), d.shape[1] + 1))
        s2 = np.zeros_like(s1)
        np.cumsum(d, axis=1, out=s1[:, 1:])
        np.cumsum(d * d, axis=1, out=s2[:, 1:])
        return _Sorted(self.d, self.ref, s1, s2)


def _sorted(stack: np.ndarray) -> tuple[_Sorted, np.ndarray]:
    """Sorted per-pixel values of an (N, P) stack, and per pixel the count of finite values."""
    n = stack.shape[0]
    d = np.ascontiguousarray(stack.T, dtype=np.float32)
    d.sort(axis=1)
    finite = n - np.count_nonzero(np.isnan(d), axis=1) if stack.dtype.kind == "f" else np.full(len(d), n)
    ref = d[np.arange(len(d)), np.maximum(finite - 1, 0) // 2].astype(np.float64)
    ref[finite == 0] = 0.0
    d -= ref[:, None].astype(np.float32)
    if stack.dtype.kind == "f":
        d[np.isnan(d)] = np.inf  # stays last in the sort; never inside a kept interval
    return _Sorted(d, ref), finite


def _finite_values(d: np.ndarray) -> np.ndarray:
    """``d`` with its ±inf (missing values) as 0, for sums; ``d`` itself when all are finite."""
    return d if np.isfinite(d[:, -1]).all() else np.where(np.isfinite(d), d, 0.0).astype(np.float32)


def row_moments(s: _Sorted, finite: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean (relative to ``ref``) and sample std (ddof = 1) of all finite values, without prefix sums."""
    d = _finite_values(s.d)
    n = np.maximum(finite, 1)
    sum1 = d.sum(axis=1, dtype=np.float64)
    sum2 = np.einsum("ij,ij->i", d, d, dtype=np.float64)
    mean = sum1 / n
    return mean, np.sqrt(np.maximum(sum2 - sum1 * mean, 0.0) / np.maximum(n - 1, 1))


def _at(table: np.ndarray, index: np.ndarray) -> np.ndarray:
    """Per row, ``table[row, index[row]]``."""
    return np.take_along_axis(table, index[:, None], axis=1)[:, 0]


def interval_moments(s: _Sorted, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean (relative to ``ref``) and sample std (ddof = 1; 0 for one value) of the values in [lo, hi)."""
    n = np.maximum(hi - lo, 1)
    sum1 = _at(s.s1, hi) - _at(s.s1, lo)
    sum2 = _at(s.s2, hi) - _at(s.s2, lo)
    mean = sum1 / n
    var = np.maximum(sum2 - sum1 * mean, 0.0) / np.maximum(n - 1, 1)
    return mean, np.sqrt(var)


def interval_median(s: _Sorted, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Median (relative to ``ref``) of the values in [lo, hi) (mean of the two middle ones when even)."""
    last = np.maximum(hi - 1, lo)
    return 0.5 * (_at(s.d, (lo + last) // 2).astype(np.float64) + _at(s.d, (lo + last + 1) // 2))


def _count_below(d: np.ndarray, limit: np.ndarray, inclusive: bool) -> np.ndarray:
    """Per row of sorted ``d``, how many values are < limit (≤ with ``inclusive``)."""
    compare = np.less_equal if inclusive else np.less
    return np.count_nonzero(compare(d, limit[:, None].astype(np.float32)), axis=1)


def winsorized_sigma(d: np.ndarray, lo, hi, centre, sigma, params: CombineParameters, floor: float) -> np.ndarray:
    """The winsorized scale (DN) of each row's sorted values in [lo, hi) around ``centre``, from ``sigma``.

    Converged rows leave the iteration; the others are compacted, so later steps cost little.
    """
    sigma = np.maximum(sigma, floor)
    rows = np.flatnonzero(hi - lo > 1)
    part = d if rows.size == len(d) else d[rows]
    columns = np.arange(d.shape[1])
    partial = (lo[rows] > 0) | (hi[rows] < d.shape[1])
    inside = ((columns >= lo[rows, None]) & (columns < hi[rows, None])) if partial.any() else None
    n = (hi - lo)[rows]
    for _ in range(params.winsor_steps):
        if not rows.size:
            break
        m, old = centre[rows], sigma[rows]
        bound = (WINSOR_CLIP * old).astype(np.float32)[:, None]
        centre32 = m.astype(np.float32)[:, None]
        clipped = np.clip(part, centre32 - bound, centre32 + bound)
        if inside is not None:
            clipped = np.where(inside, clipped, np.float32(0.0))
        sum1 = clipped.sum(axis=1, dtype=np.float64)
        sum2 = np.einsum("ij,ij->i", clipped, clipped, dtype=np.float64)
        new = np.maximum(WINSOR_CORRECTION * np.sqrt(np.maximum(sum2 - sum1 ** 2 / n, 0.0) / (n - 1)), floor)
        sigma[rows] = new
        going = np.abs(new - old) > WINSOR_TOLERANCE * old
        rows, part, n = rows[going], part[going], n[going]
        inside = None if inside is None else inside[going]
    return sigma


def _keep_nearest(s: _Sorted, lo, hi, new_lo, new_hi, centre, need) -> None:
    """Give back rejected values, nearest the centre first, until [new_lo, new_hi) holds ``need`` (in place)."""
    short = np.flatnonzero(new_hi - new_lo < need)
    while short.size:
        below_ok, above_ok = new_lo[short] > lo[short], new_hi[short] < hi[short]
        below = np.where(below_ok, centre[short] - _at(s.d[short], np.maximum(new_lo[short] - 1, 0)), np.inf)
        above = np.where(above_ok, _at(s.d[short], np.minimum(new_hi[short], s.d.shape[1] - 1)) - centre[short],
                         np.inf)
        take_below = below <= above
        new_lo[short[take_below]] -= 1
        new_hi[short[~take_below]] += 1
        short = short[new_hi[short] - new_lo[short] < need[short]]


def _thresholds(s: _Sorted, lo, hi, centre, sigma, params: CombineParameters) -> tuple[np.ndarray, np.ndarray]:
    """The interval [lo', hi') ⊆ [lo, hi) of values within the rejection thresholds, at least ``min_kept`` long."""
    new_lo = np.maximum(_count_below(s.d, centre - params.sigma_low * sigma, False), lo)
    new_hi = np.maximum(np.minimum(_count_below(s.d, centre + params.sigma_high * sigma, True), hi), new_lo)
    _keep_nearest(s, lo, hi, new_lo, new_hi, centre, np.minimum(params.min_kept, hi - lo))
    return new_lo, new_hi


def _first_round(s: _Sorted, finite, params: CombineParameters, floor: float) -> tuple[np.ndarray, np.ndarray]:
    """Centre and scale of every pixel's first rejection round (all its finite values)."""
    lo = np.zeros_like(finite)
    centre = interval_median(s, lo, finite)
    if params.method != "winsorized":
        return centre, row_moments(s, finite)[1]
    start = _start_sigma(s, lo, finite, row_moments(s, finite)[1])
    return centre, winsorized_sigma(s.d, lo, finite, centre, start, params, floor)


def _start_sigma(s: _Sorted, lo: np.ndarray, hi: np.ndarray, sample_sigma: np.ndarray) -> np.ndarray:
    """Where the winsorization starts: the sample std, or the interquartile scale when smaller.

    An outlier inflates the sample std (the winsorization then needs ~25 steps to shrink it); the
    interquartile range of the sorted values ignores it, so the iteration starts near its fixed point.
    """
    n = np.maximum(hi - lo, 1)
    with np.errstate(invalid="ignore"):  # pixels without finite values: inf − inf
        quartile = _at(s.d, lo + (3 * (n - 1)) // 4).astype(np.float64) - _at(s.d, lo + (n - 1) // 4)
    return np.minimum(sample_sigma, np.maximum(quartile / IQR_PER_SIGMA, 0.0) + 1e-12)


def reject(s: _Sorted, finite: np.ndarray, params: CombineParameters, floor: float) -> tuple[np.ndarray, np.ndarray]:
    """The kept interval [lo, hi) of each pixel's sorted values after iterated rejection.

    The first round runs on every pixel; later rounds only on pixels that lost values (with prefix sums).
    """
    lo, hi = np.zeros(len(finite), dtype=np.int64), finite.astype(np.int64)
    centre, sigma = _first_round(s, finite, params, floor)
    low_ok = s.d[:, 0] >= centre - params.sigma_low * sigma
    high_ok = _at(s.d, np.maximum(hi - 1, 0)) <= centre + params.sigma_high * sigma
    active = np.flatnonzero(~(low_ok & high_ok) & (hi - lo > params.min_kept))
    first = True
    for _ in range(params.max_iterations):
        if not active.size:
            break
        part, a_lo, a_hi = s.take(active), lo[active], hi[active]
        if first:
            a_centre, a_sigma = centre[active], sigma[active]
        else:
            a_centre = interval_median(part, a_lo, a_hi)
            a_sigma = interval_moments(part, a_lo, a_hi)[1]
            if params.method == "winsorized":
                start = _start_sigma(part, a_lo, a_hi, a_sigma)
                a_sigma = winsorized_sigma(part.d, a_lo, a_hi, a_centre, start, params, floor)
        new_lo, new_hi = _thresholds(part, a_lo, a_hi, a_centre, a_sigma, params)
        changed = (new_lo != a_lo) | (new_hi != a_hi)
        lo[active], hi[active] = new_lo, new_hi
        active = active[changed & (new_hi - new_lo > params.min_kept)]
        first = False
    return lo, hi


def combine_stack(stack: np.ndarray, params: CombineParameters = CombineParameters()) -> tuple[np.ndarray, np.ndarray]:
    """Combine an (N, ...) stack of frames (or bands) along axis 0.

    Returns the combined values (float32, DN, shape ``stack.shape[1:]``; NaN where a pixel had no
    finite value) and the number of values rejected per pixel (uint16, NaNs not counted).
    """
    n, shape = stack.shape[0], stack.shape[1:]
    flat = stack.reshape(n, -1)
    if params.method == "mean" and flat.dtype.kind in "ui":
        return (flat.sum(axis=0, dtype=np.float64) / n).astype(np.float32).reshape(shape), np.zeros(shape, np.uint16)
    s, finite = _sorted(flat)
    if params.method in ("mean", "median"):
        lo, hi = np.zeros_like(finite), finite
    else:
        floor = params.min_sigma_dn
        if floor is None:
            floor = QUANTIZATION_SIGMA_DN if stack.dtype.kind in "ui" else 0.0
        lo, hi = reject(s, finite, params, floor)
    if params.method == "median":
        value = interval_median(s, lo, hi)
    else:
        value = row_moments(s, finite)[0]
        clipped = np.flatnonzero((lo > 0) | (hi < finite))
        if clipped.size:
            value[clipped] = interval_moments(s.take(clipped), lo[clipped], hi[clipped])[0]
    value = value + s.ref
    value[hi <= lo] = np.nan
    rejected = (finite - (hi - lo)).astype(np.uint16)
    return value.astype(np.float32).reshape(shape), rejected.reshape(shape)


# ---------------------------------------------------------------------------------------------
# Streaming: frames → a band-major stack (in memory or in a scratch file) → combined row bands.

class BandStack:
    """N frames of one size, stored band-major so that one row band of all frames is one read.

    Frames are written once each (:meth:`put`); :meth:`band` returns rows ``[r0, r1)`` of all N frames
    as an (N, r1 − r0, width) array in the frames' dtype. Held in memory when ``N × frame bytes`` fits
    ``max_memory_bytes``, else in an unlinked scratch file under ``scratch_dir`` (written with
    ``pwrite``, read with ``pread``: the page cache holds it, not the process).
    """

    def __init__(self, n_frames: int, shape: tuple[int, int], dtype, rows_per_band: int,
                 max_memory_bytes: int, scratch_dir: str | None = None):
        import tempfile

        self.n, self.shape, self.dtype, self.rows = n_frames, shape, np.dtype(dtype), rows_per_band
        self.row_bytes = shape[1] * self.dtype.itemsize
        total = n_frames * shape[0] * self.row_bytes
        self.memory = np.empty((n_frames,) + shape, self.dtype) if total <= max_memory_bytes else None
        self.file = None if self.memory is not None else tempfile.TemporaryFile(dir=scratch_dir, prefix="ptc-dark-")

    def bands(self) -> list[tuple[int, int]]:
        """The row bands ``(r0, r1)`` in order."""
        return [(r0, min(r0 + self.rows, self.shape[0])) for r0 in range(0, self.shape[0], self.rows)]

    def _offset(self, index: int, r0: int) -> int:
        return (r0 * self.n + index * (min(r0 + self.rows, self.shape[0]) - r0)) * self.row_bytes

    def put(self, index: int, pixels: np.ndarray) -> None:
        """Store frame ``index`` (converted to the stack's dtype)."""
        import os

        pixels = np.ascontiguousarray(pixels, dtype=self.dtype)
        if self.memory is not None:
            self.memory[index] = pixels
            return
        for r0, r1 in self.bands():
            os.pwrite(self.file.fileno(), pixels[r0:r1].tobytes(), self._offset(index, r0))

    def band(self, r0: int, r1: int) -> np.ndarray:
        """Rows [r0, r1) of every frame, shape (N, r1 − r0, width)."""
        import os

        if self.memory is not None:
            return self.memory[:, r0:r1]
        size = self.n * (r1 - r0) * self.row_bytes
        data = os.pread(self.file.fileno(), size, self._offset(0, r0))
        return np.frombuffer(data, self.dtype).reshape(self.n, r1 - r0, self.shape[1])

    def close(self) -> None:
        """Release the scratch file."""
        if self.file is not None:
            self.file.close()


def band_rows(n_frames: int, width: int, period_rows: int, values_per_band: int = 2 ** 21) -> int:
    """Rows per band: about ``values_per_band`` values of all frames, a multiple of the CFA period."""
    rows = max(values_per_band // max(n_frames * width, 1), 1)
    return max(rows - rows % period_rows, period_rows)


def combine_bands(stack: BandStack, params: CombineParameters, threads: int = 2,
                  on_band=None) -> tuple[np.ndarray, np.ndarray]:
    """Combine a :class:`BandStack` band by band (``threads`` bands at a time; numpy releases the GIL).

    Returns the combined frame (float32, DN) and the per-pixel count of rejected values (uint16).
    """
    from concurrent.futures import ThreadPoolExecutor

    combined = np.empty(stack.shape, np.float32)
    rejected = np.empty(stack.shape, np.uint16)

    def work(band: tuple[int, int]) -> None:
        r0, r1 = band
        combined[r0:r1], rejected[r0:r1] = combine_stack(stack.band(r0, r1), params)
        if on_band is not None:
            on_band(r1 - r0)

    with ThreadPoolExecutor(max_workers=max(threads, 1)) as pool:
        list(pool.map(work, stack.bands()))
    return combined, rejected


# ---------------------------------------------------------------------------------------------
# Master darks from files.

#: Extra FITS keywords carried from the first dark into the master, with their synonyms.
CARRIED_CARDS = {"SET-TEMP": ("SET-TEMP", "SET_TEMP"), "OFFSET": ("OFFSET",), "GAIN": ("GAIN",),
                 "INSTRUME": ("INSTRUME",), "XBINNING": ("XBINNING",), "YBINNING": ("YBINNING",)}
MAX_TEMPERATURE_SPREAD_C = 2.0


@dataclass
class MasterDark:
    """A combined dark frame and how it was made.

    data : float32 (H, W), DN (the black level included unless ``bias_subtracted``).
    rejected : uint16 (H, W), values rejected per pixel.
    info : the first dark's FrameInfo (``temperature_c`` is the mean over the darks).
    n_frames : darks combined; params : the combination; bias_frames : bias frames subtracted (0: none).
    cards : FITS keywords carried from the first dark (SET-TEMP, OFFSET, GAIN, …).
    """

    data: np.ndarray
    rejected: np.ndarray
    info: FrameInfo
    n_frames: int
    params: CombineParameters
    bias_frames: int = 0
    cards: dict | None = None

    @property
    def bias_subtracted(self) -> bool:
        """Whether a master bias was subtracted."""
        return self.bias_frames > 0


def fits_cards(path: str, keys: dict = CARRIED_CARDS) -> dict:
    """The keywords ``keys`` (first synonym present) and PTCCAL/BIASSUB of a FITS file; {} for other files."""
    from ptc.ingest import FITS_MAGIC

    with open(path, "rb") as handle:
        if not handle.read(len(FITS_MAGIC)).startswith(FITS_MAGIC):
            return {}
    from astropy.io import fits

    from ptc.ingest.fits import quiet_astropy

    with quiet_astropy():
        header = fits.getheader(path)
    found = {}
    for name, synonyms in {**keys, "PTCCAL": ("PTCCAL",), "BIASSUB": ("BIASSUB",)}.items():
        present = [k for k in synonyms if k in header]
        if present:
            found[name] = header[present[0]]
    return found


def check_dark_settings(infos: list[FrameInfo], max_temperature_spread_c: float = MAX_TEMPERATURE_SPREAD_C) -> None:
    """Refuse darks of mixed settings (camera, size, CFA, ISO/gain, exposure) or temperatures.

    ptc makes one master per call: mixed groups are listed so each can be passed on its own.
    """
    from ptc.group import single_group

    single_group(infos, minimum_frames=1)
    temperatures = [i.temperature_c for i in infos if i.temperature_c is not None]
    if temperatures and max(temperatures) - min(temperatures) > max_temperature_spread_c:
        raise InputError(None, f"darks span {min(temperatures):g}–{max(temperatures):g} °C, more than "
                               f"{max_temperature_spread_c:g} °C: make one master per temperature")


def _refuse_calibrated(paths: list[str]) -> None:
    """InputError for a file that is already a ptc master or calibrated frame (never combine it again)."""
    for path in paths:
        state = fits_cards(path, {}).get("PTCCAL")
        if state:
            raise InputError(path, f"is already a ptc calibration product (PTCCAL='{state}'); give raw frames")


def stack_files(paths: list[str], overrides, params: CombineParameters, threads: int, max_memory_bytes: int,
                scratch_dir: str | None, on_frame=None) -> tuple[np.ndarray, np.ndarray, list[FrameInfo]]:
    """Combine the frames of ``paths`` (each decoded once) → (combined, rejected, their infos)."""
    from ptc.ingest.burst import read_burst

    frames = read_burst(paths, overrides, threads=threads)
    first = next(frames)
    shape = first.pixels.shape
    rows = band_rows(len(paths), shape[1], first.info.period[0])
    stack = BandStack(len(paths), shape, first.pixels.dtype, rows, max_memory_bytes, scratch_dir)
    infos = []
    try:
        for index, frame in enumerate(_chain(first, frames)):
            if frame.pixels.shape != shape or frame.pixels.dtype != first.pixels.dtype:
                raise InputError(frame.info.path, f"is {frame.pixels.shape} {frame.pixels.dtype}, the first frame "
                                                  f"{shape} {first.pixels.dtype}")
            stack.put(index, frame.pixels)
            infos.append(frame.info)
            if on_frame is not None:
                on_frame(frame.info)
        combined, rejected = combine_bands(stack, params, threads)
    finally:
        stack.close()
    return combined, rejected, infos


def _chain(first, rest):
    yield first
    yield from rest


def build_master(paths: list[str], overrides, params: CombineParameters = CombineParameters(),
                 bias_paths: list[str] = (), threads: int = 2, max_memory_bytes: int = 2 ** 30,
                 scratch_dir: str | None = None, on_frame=None) -> MasterDark:
    """Combine dark frames (and, when given, bias frames, subtracted after combination) into a master.

    Raises InputError for mixed settings, mixed sizes between darks and biases, or inputs that are
    already calibration products.
    """
    from ptc.group import check_distinct_files
    from ptc.ingest import read_info

    paths, bias_paths = [str(p) for p in paths], [str(p) for p in bias_paths]
    check_distinct_files(paths + bias_paths)
    _refuse_calibrated(paths + bias_paths)
    infos = [read_info(p, overrides) for p in paths]
    check_dark_settings(infos)
    data, rejected, infos = stack_files(paths, overrides, params, threads, max_memory_bytes, scratch_dir, on_frame)
    if bias_paths:
        bias_infos = [read_info(p, overrides) for p in bias_paths]
        first = infos[0]
        for info in bias_infos:
            if (info.width, info.height, info.cfa_pattern) != (first.width, first.height, first.cfa_pattern):
                raise InputError(info.path, f"bias is {info.width}×{info.height} {info.cfa_pattern}, the darks "
                                            f"{first.width}×{first.height} {first.cfa_pattern}")
        bias, _, _ = stack_files(bias_paths, overrides, params, threads, max_memory_bytes, scratch_dir, on_frame)
        data -= bias
    temperatures = [i.temperature_c for i in infos if i.temperature_c is not None]
    info = infos[0].with_changes(temperature_c=float(np.mean(temperatures)) if temperatures else None)
    return MasterDark(data, rejected, info, len(paths), params, len(bias_paths), fits_cards(paths[0]))
