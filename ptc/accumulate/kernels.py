"""The fused per-pixel sums of :class:`~ptc.accumulate.moments.ExactMoments`, compiled (numba) where available.

``frame_sums(sum_x, sum_x2, frames)`` adds Σx and Σx² of one or two same-shape integer frames (more go
through the numpy path) to two flat
accumulators in one pass over memory: each pixel's values are read once, summed in registers and
added to the accumulators, which are read and written once per call. The numpy twin
(:func:`numpy_frame_sums`) does the same in cache-sized tiles with separate array operations; both
give identical integers (the caller guarantees no accumulator overflows), and a test holds them
equal bit for bit.

numba is optional (the extra ``ptc[fast]``). Importing it (~0.15 s of CPU) and loading the compiled kernels
from its cache (:func:`ptc.core.numba_cache.call_cached`: without numba's registry set-up, which cost ~0.25 s
more) costs ~0.3 s of CPU, so :func:`start_loading` does it in a background thread; until the kernel is
ready (or when numba is absent) the numpy twin runs. Either way the sums, and so every result, are the
same. Only argument types loaded in the background (:data:`PRELOADED`) take the compiled kernel, so a
compilation never runs on the caller's thread.

Each cached specialization costs ~3–8 ms of CPU to load (holding the GIL), so a load begins with
those every large burst of its frame dtype uses (:func:`_load_per_frame`, :func:`_load_later`); any other
allowed one (wider sums, odd frame counts, other layouts, the bin sums) is loaded in the background when it
is first asked for (:func:`load_on_demand`), the numpy twin doing the calls until it is ready.
"""

from __future__ import annotations

import threading

import numpy as np

from ptc.core.numba_cache import call_cached

# Pixels per tile of the numpy path: x, x² and the sums of a tile stay in cache.
TILE_PIXELS = 1 << 16
#: The frame dtypes the compiled kernels exist for.
FRAME_DTYPES = ("uint16", "uint8")
#: (frame dtype, Σx dtype, Σx² dtype, frames per call) the compiled sums take: the cases a burst meets
#: (:data:`SUMS_FIRST` loaded at the start, the others on demand).
PRELOADED = tuple((frame, sx, sx2, k) for frame in FRAME_DTYPES for sx, sx2 in
                  (("uint32", "uint32"), ("uint32", "uint64"), ("uint64", "uint32"), ("uint64", "uint64"))
                  for k in (1, 2))

_lock = threading.Lock()
_loader: threading.Thread | None = None
_importer: threading.Thread | None = None
#: Whether the last :func:`start_loading` was told of frames too small to load the kernels for.
_small_frames = False
#: Set once the kernels every frame of a burst runs are loaded (or the load failed): what a burst waits for.
per_frame_loaded = threading.Event()
#: Seconds the first frame of a large burst waits for the kernels it is about to use
#: (:func:`wait_for_kernels`): loading them from numba's cache takes ~0.1 s of CPU, while the numpy twin
#: of one 24 MP frame's line sums, moments and drift sums costs ~0.25 s more than the kernels — so waiting
#: for them (the decoding threads go on meanwhile) is cheaper than starting without them. A load that
#: takes longer (a first run, compiling into the cache: tens of seconds) is not waited for.
KERNEL_WAIT_S = 2.0
#: Frame dtypes (2-D, C-contiguous) whose line sums (:func:`ptc.accumulate.probe.line_sums`) are loaded too.
LINE_SUMS_PRELOADED = FRAME_DTYPES
#: The word of two pixels the line sums read a 2-column CFA row as (:func:`ptc.accumulate.fused.line_sums_of`).
PIXEL_PAIRS = {"uint16": "uint32", "uint8": "uint16"}
_ready: dict[tuple, object] = {}  # PRELOADED key → compiled kernel
_line_sums_ready: dict[str, object] = {}  # frame dtype → compiled line sums
_pair_sums_lines_ready: dict[str, object] = {}  # frame dtype → the compiled pass of two frames' sums and line sums
#: Frame dtypes (2-D, C-contiguous) whose drift-tile sums (:func:`ptc.accumulate.burst.channel_signal`) are loaded.
TILE_SUMS_PRELOADED = FRAME_DTYPES
_tile_sums_ready: dict[str, object] = {}  # frame dtype → compiled tile sums
#: Frame dtypes whose code counts (:meth:`ptc.accumulate.probe.FrameProbe._count_codes`) are loaded, for the
#: probe's sample: a strided 3-D view (blocks, rows, columns) of a C-contiguous frame.
CODE_COUNTS_PRELOADED = FRAME_DTYPES
_code_counts_ready: dict[tuple, object] = {}  # (frame dtype, layout) → compiled code counts
_pair_products_ready: dict[tuple, object] = {}  # (frame dtype, layout, layout) → compiled neighbour products
_pair_products_agreed: dict[str, bool] = {}  # frame dtype → whether the kernel orders its sums as numpy does
#: (Σx dtype, contiguous, with a uint64 Σx² total) of the variance kernel: whole frames and row chunks are
#: contiguous, CFA planes strided views; the Σx² block and total share Σx's layout.
VARIANCE_PRELOADED = tuple((sx, contiguous, total) for sx in ("uint32", "uint64") for contiguous in (True, False)
                           for total in (False, True))
_variance_ready: dict[tuple, object] = {}
#: Bin-index dtypes of the bin sums (:func:`ptc.estimate.bins.bin_sums` of three weights), 1-D contiguous.
BIN_SUMS_PRELOADED = ("uint8", "intp")
_bin_sums_ready: dict[str, object] = {}
_BIN_SUMS_NAMES = {np.dtype(index).name: index for index in BIN_SUMS_PRELOADED}  # dtype name → its entry
#: Frame dtypes (2-D, C-contiguous) of the block means (:func:`ptc.align.shift.block_plane`).
BLOCK_MEANS_PRELOADED = FRAME_DTYPES
_block_means_ready: dict[str, object] = {}
_line_residuals_ready: list = []  # the probe's line-sum residuals (:class:`ptc.accumulate.probe.LineMoments`), once loaded
_resample_ready: list = []  # the cubic resampling of float64 planes (:func:`ptc.align.shift.resampled`), once loaded
#: The variance kernel's Σx² total when there is none (an empty contiguous array).
NO_TOTAL = np.zeros((0, 0), dtype=np.uint64)
#: The specializations every large burst uses, loaded when the load begins; the rest of :data:`PRELOADED`,
#: :data:`VARIANCE_PRELOADED`, the code counts' and neighbour products' layouts and :data:`BIN_SUMS_PRELOADED`
#: are loaded on demand (:func:`load_on_demand`). Pairs of frames with uint32 sums (a burst's first 65 536
#: frames, values up to 46 340 DN); the probe's sample of a large frame (every k-th block: a strided layout);
#: the variance of CFA planes (strided) with uint32 Σx, with or without a uint64 Σx² total.
SUMS_FIRST = ("uint32", "uint32", 2)
SAMPLE_FIRST = "A"
VARIANCE_FIRST = (("uint32", False, False), ("uint32", False, True))
#: Held by an on-demand load, which enables its kernel's compilation for its own load only (a call with other
#: types takes the numpy path: the accessors).
_demand_lock = threading.Lock()
_demanded: dict[object, threading.Thread] = {}  # key → the background thread loading it on demand
#: Whether this process's load found numba and loaded the per-frame kernels (on-demand loads wait for it).
_available = False


def _load(frames: tuple[str, ...] = FRAME_DTYPES) -> None:
    """Import numba and load (or compile once) the specializations every large burst uses, the per-frame ones
    for the frame dtypes ``frames`` only (each cached specialization costs ~3–8 ms of CPU to load): first what
    every frame of a burst uses (:func:`_load_per_frame`), then :data:`per_frame_loaded` is set, then what the
    estimate uses (:func:`_load_later`). Any other is loaded on first use (:func:`_demand`)."""
    importer = _importer
    if importer is not None:
        importer.join()  # numba's first load, begun before the frames were known
    global _available
    try:
        _load_per_frame(frames)
        _available = True
        per_frame_loaded.set()
        _load_later()
    except Exception:  # noqa: BLE001 — no numba (or a broken one): the numpy twin does the work
        return
    finally:
        per_frame_loaded.set()


def _loaded(dtypes: tuple[str, ...], frames: tuple[str, ...]) -> list[str]:
    """Those of a kernel's frame ``dtypes`` a load for ``frames`` is for."""
    return [dtype for dtype in dtypes if dtype in frames]


def _load_per_frame(frames: tuple[str, ...]) -> None:
    """The kernels each frame of a large burst of ``frames`` dtypes runs (the moments' sums of a pair of frames
    into a burst's first accumulators, :data:`SUMS_FIRST`; the probe's line sums, line residuals, and code counts
    and neighbour products of its strided sample, :data:`SAMPLE_FIRST`; the drift-tile sums; the shift
    measurement's block means)."""
    from ptc.accumulate.fused import (
        KERNELS,
        block_means_of,
        code_counts_of,
        line_sums_of,
        pair_products_of,
        pair_sums_lines_of,
        tile_sums_of,
    )

    for frame in frames:
        _load_sums(KERNELS, (frame, *SUMS_FIRST))
    for frame in _loaded(LINE_SUMS_PRELOADED, frames):
        call_cached(line_sums_of, np.zeros((2, 2), frame), np.zeros((0, 0), PIXEL_PAIRS[frame]), 2, 2, 1,
                    np.zeros((4, 1, 1), np.int64), np.zeros((1, 2, 2), np.int64))
        _line_sums_ready[frame] = line_sums_of
        lines = [np.zeros((4, 1, 1), np.int64), np.zeros((1, 2, 2), np.int64)]
        call_cached(pair_sums_lines_of, np.zeros((2, 2), np.uint32), np.zeros((2, 2), np.uint32),
                    np.zeros((2, 2), frame), np.zeros((2, 2), frame),
                    *(np.zeros((0, 0), PIXEL_PAIRS[frame]) for _ in range(2)), 2, 2, 1,
                    *lines, *(line.copy() for line in lines))
        _pair_sums_lines_ready[frame] = pair_sums_lines_of
    _load_line_residuals()
    for frame in _loaded(CODE_COUNTS_PRELOADED, frames):
        _load_code_counts(code_counts_of, frame, SAMPLE_FIRST)
        _load_pair_products(pair_products_of, frame, (SAMPLE_FIRST, SAMPLE_FIRST))
    code_counts_of.disable_compile()  # another layout takes the numpy path: never compile on a caller's thread
    pair_products_of.disable_compile()
    for frame in _loaded(TILE_SUMS_PRELOADED, frames):
        call_cached(tile_sums_of, np.zeros((2, 2), frame), 0, 2, 0, 2, np.zeros(1, np.intp), np.zeros(2))
        _tile_sums_ready[frame] = tile_sums_of
    for frame in _loaded(BLOCK_MEANS_PRELOADED, frames):
        call_cached(block_means_of, np.zeros((2, 2), frame), 2, np.zeros((1, 1), np.float32))
        _block_means_ready[frame] = block_means_of


def _load_later() -> None:
    """The kernels a burst needs after its frames: the variance of its CFA planes (:data:`VARIANCE_FIRST`) and
    the cubic resampling of the shift measurement (its iterations resample the planes of every aligned burst)."""
    from ptc.accumulate.fused import cubic_resample_of, variance_of

    for key in VARIANCE_FIRST:
        _load_variance(variance_of, key)
    variance_of.disable_compile()  # any other layout takes the numpy twin: never compile on a caller's thread
    call_cached(cubic_resample_of, np.zeros((4, 4)), 0, 0, np.zeros(4), np.zeros(4), np.zeros((1, 1)))
    _resample_ready.append(cubic_resample_of)


def _load_variance(kernel, key: tuple) -> None:
    """Load the variance for one :data:`VARIANCE_PRELOADED` case."""
    sx, contiguous, total = key
    view = np.s_[::1, ::1] if contiguous else np.s_[::2, ::2]  # a strided view: the layout of a CFA plane
    call_cached(kernel, np.zeros((4, 4), sx)[view], np.zeros((4, 4), np.uint32)[view],
                np.zeros((4, 4), np.uint64)[view] if total else NO_TOTAL, 2, np.zeros((2, 2)))
    _variance_ready[key] = kernel


def _load_code_counts(kernel, frame: str, layout: str) -> None:
    """Load the code counts for a probe's sample of ``frame`` dtype in this numba ``layout`` ("C": a whole
    frame's blocks, "A": every k-th block)."""
    sample = np.zeros((4, 2, 2), frame) if layout == "C" else np.zeros((4, 2, 2), frame)[::2]
    call_cached(kernel, sample, 2, 2, np.zeros((4, 1), np.int64))
    _code_counts_ready[(frame, layout)] = kernel


def _load_bin_sums(kernel, index: str) -> None:
    """Load the bin sums of three weights for a bin index of ``index`` dtype (:data:`BIN_SUMS_PRELOADED`)."""
    call_cached(kernel, np.zeros(1, index), 1,
                *(np.zeros(1, np.int64) if i == 0 else np.zeros(1) for i in range(7)))
    _bin_sums_ready[np.dtype(index).name] = kernel


def _load_everything() -> None:
    """Load every allowed specialization of :data:`FRAME_DTYPES` frames now, on this thread (tests, benchmarks:
    a fresh checkout compiles them all into numba's cache)."""
    from ptc.accumulate import fused

    for kernel, load, keys in _demand_cases(fused):
        for key in keys:
            _loaded_on_demand(kernel, load, key)


def _demand_cases(fused) -> tuple:
    """(kernel, load, keys) of the specializations loaded on demand."""
    layouts = [(a, b) for a in "CA" for b in "CA"]
    return ((fused.sums_of_one, lambda _, key: _load_sums(fused.KERNELS, key), [k for k in PRELOADED if k[3] == 1]),
            (fused.sums_of_two, lambda _, key: _load_sums(fused.KERNELS, key), [k for k in PRELOADED if k[3] == 2]),
            (fused.code_counts_of, lambda kernel, key: _load_code_counts(kernel, *key),
             [(f, layout) for f in CODE_COUNTS_PRELOADED for layout in "CA"]),
            (fused.pair_products_of, lambda kernel, key: _load_pair_products(kernel, key[0], key[1:]),
             [(f, *pair) for f in CODE_COUNTS_PRELOADED for pair in layouts]),
            (fused.variance_of, _load_variance, VARIANCE_PRELOADED),
            (fused.bin_sums_of_three, _load_bin_sums, BIN_SUMS_PRELOADED))


def _loaded_on_demand(kernel, load, key) -> None:
    """``load(kernel, key)`` with the kernel's compilation enabled for that load only (from numba's cache, or
    compiled into it once), then disabled again: another call's types take the numpy twin."""
    with _demand_lock:
        kernel.disable_compile(False)
        try:
            load(kernel, key)
        finally:
            kernel.disable_compile()


def load_on_demand(key: object, load, after: threading.Thread | None = None) -> None:
    """Run ``load()`` in a background thread once per ``key`` (after the thread ``after`` has ended), when a
    kernel's specialization not loaded at the start is first asked for: its caller takes the numpy twin (the
    same integers or floats) until it is loaded, and a run loads only the specializations it uses."""
    with _lock:
        if key in _demanded:
            return
        thread = threading.Thread(target=_run_demand, args=(load, after), name="ptc-kernels-demand", daemon=True)
        _demanded[key] = thread
    thread.start()


def _run_demand(load, after: threading.Thread | None) -> None:
    """:func:`load_on_demand`'s thread: wait for ``after``, then ``load()`` (a failure leaves the numpy twin)."""
    if after is not None:
        after.join()
    try:
        load()
    except Exception:  # noqa: BLE001 — a broken numba: the numpy twin does the work
        return


def _demand(name: str, key: object) -> None:
    """Ask for the specialization ``key`` of the kernel ``name`` of :mod:`ptc.accumulate.fused` (one of
    :func:`_demand_cases`), when this process's load found numba (:data:`_available`); else nothing."""
    if not _available or (name, key) in _demanded:
        return

    def load() -> None:
        from ptc.accumulate import fused

        for kernel, loader, keys in _demand_cases(fused):
            if kernel is getattr(fused, name) and key in keys:
                _loaded_on_demand(kernel, loader, key)

    load_on_demand((name, key), load, _loader)


def _load_line_residuals() -> None:
    """Load the probe's line residuals: int64 only, the same for every burst, so also the first kernel the
    import loads (numba's first load initializes its runtime, ~20 ms of CPU, beside the first frame's decode)."""
    from ptc.accumulate.fused import line_residuals_of

    if not _line_residuals_ready:
        lines = np.zeros((1, 2, 1), np.int64)
        call_cached(line_residuals_of, lines, lines.copy(), 1, lines.copy(), lines.copy(), lines.copy())
        _line_residuals_ready.append(line_residuals_of)


def _load_pair_products(kernel, frame: str, layouts: tuple[str, ...]) -> None:
    """Load the neighbour products for blocks of ``frame`` dtype in these numba ``layouts`` ("C": C-contiguous,
    "A": strided) — when the kernel orders its sums as this numpy build does (:func:`_pair_products_agree`)."""
    whole, strided = np.zeros((2, 2, 8), frame), np.zeros((4, 2, 8), frame)[::2]  # a frame, every k-th block
    first, second = (whole if layout == "C" else strided for layout in layouts)
    call_cached(kernel, first, second, 2, 2, 0.0, 1.0, 6, np.zeros((2, 4, 7)), np.zeros((2, 4, 7)))
    if frame not in _pair_products_agreed:
        _pair_products_agreed[frame] = _pair_products_agree(kernel, frame)
    if _pair_products_agreed[frame]:
        _pair_products_ready[(frame, *layouts)] = kernel


def _load_sums(kernels: dict, key: tuple) -> None:
    """Load the moments' sums for one :data:`PRELOADED` case."""
    frame, sx, sx2, k = key
    call_cached(kernels[k], np.zeros(1, sx), np.zeros(1, sx2), *(np.zeros(1, frame) for _ in range(k)))
    _ready[key] = kernels[k]


def _pair_products_agree(kernel, frame: str) -> bool:
    """Whether the compiled neighbour products equal :func:`ptc.accumulate.probe.numpy_pair_products` bit for
    bit on a random sample of ``frame`` dtype: the kernel does einsum's float64 additions in the order of
    numpy's x86-64 baseline build (two lanes, no fused multiply-add); on a build that orders them otherwise
    the numpy path runs (the order is the kernel's source, whatever the blocks' layout)."""
    from ptc.accumulate.probe import FAR_LAG, numpy_pair_products

    rng = np.random.default_rng(16)
    first = rng.integers(0, 200, (4, 32, 301)).astype(frame)
    later = (first + rng.integers(0, 50, first.shape)).astype(frame)
    first, later = first[::2], later[::2]  # every other block: the layout a large frame's sample has
    sums, counts = np.zeros((2, 4, 7)), np.zeros((2, 4, 7))
    call_cached(kernel, later, first, 2, 2, 20.0, 480.0, FAR_LAG, sums, counts)
    expected = numpy_pair_products(later, first, (2, 2), (10.0, 240.0))
    return all(np.array_equal(a, b) for a, b in zip((sums, counts), expected))


#: Frames smaller than this (pixels) do not start the background load: loading costs ~0.3 s of CPU in a
#: fresh process (numba's import and the cached kernels; ~0.5 s when this threshold was measured), more than the compiled sums save on small frames
#: (EMVA 1288 set 001, 300 frames of 0.3 MP: 1.87 s → 1.40 s for the series in a fresh process).
COMPILED_MIN_PIXELS = 2_000_000


def start_loading(pixels: int | None = None, dtype: str | None = None) -> None:
    """Start loading the compiled kernels in a background thread (once per process), unless the frames
    are known (``pixels`` per frame) to be smaller than :data:`COMPILED_MIN_PIXELS`. With ``dtype`` (the
    frames' dtype name) the per-frame kernels are loaded for that dtype only; the first call decides, and
    frames of a dtype not loaded take the numpy twins (the same integers)."""
    global _loader, _small_frames
    _small_frames = pixels is not None and pixels < COMPILED_MIN_PIXELS
    if _small_frames:
        return
    frames = FRAME_DTYPES if dtype is None else tuple(name for name in FRAME_DTYPES if name == dtype)
    with _lock:
        if _loader is None:
            _loader = threading.Thread(target=_load, args=(frames,), name="ptc-kernels", daemon=True)
            _loader.start()


def start_importing() -> None:
    """Start importing numba and the kernels' module in a background thread (once per process), before the
    frames' size and type are known (e.g. while the first frame decodes): ~0.2 s of CPU, most of a load
    (:func:`start_loading` then loads the specializations for the frames' type only). Nothing when the load
    has begun already, or the frames are known to be small (the last :func:`start_loading` said so)."""
    global _importer
    with _lock:
        if _importer is None and _loader is None and not _small_frames:
            _importer = threading.Thread(target=_import_fused, name="ptc-kernels-import", daemon=True)
            _importer.start()


def _import_fused() -> None:
    """Import numba and the kernels' module, and load the line residuals (:func:`_load_line_residuals`)."""
    try:
        _load_line_residuals()
    except Exception:  # noqa: BLE001 — no numba (or a broken one): the numpy twins do the work
        return


def wait_for_kernels(timeout_s: float = KERNEL_WAIT_S) -> bool:
    """Wait up to ``timeout_s`` for a started background load to have loaded the per-frame kernels
    (:data:`per_frame_loaded`); whether it has (False at once when none was started)."""
    if _loader is None:
        return False
    return per_frame_loaded.wait(timeout_s)


def still_loading() -> bool:
    """Whether a background load this process started (at the start or on demand) is still running."""
    return any(thread is not None and thread.is_alive() for thread in _threads())


def _threads() -> list[threading.Thread | None]:
    """The background loads this process started."""
    with _lock:
        return [_importer, _loader, *_demanded.values()]


def finish_loading() -> None:
    """Wait for the background loads this process started, if any are still running: on a fresh install (or
    after a kernel's source changed) they are compiling into numba's cache, which a process that ended first
    would never fill (its loads are daemon threads)."""
    for thread in _threads():
        if thread is not None:
            thread.join()


def wait_until_loaded() -> bool:
    """Block until the background load has finished, then load every specialization loaded on demand too;
    whether the compiled kernels are available (tests, benchmarks)."""
    start_loading()
    assert _loader is not None
    _loader.join()
    if not _available:
        return False
    _load_everything()
    return bool(_ready)


def compiled_kernel(sum_x: np.ndarray, sum_x2: np.ndarray, frames: list[np.ndarray]):
    """The compiled kernel for these argument types if it is loaded, else None."""
    if len({f.dtype for f in frames}) != 1 or not all(f.flags.writeable for f in frames):
        return None  # mixed types, or a read-only frame (numba would compile another specialization)
    key = (frames[0].dtype.name, sum_x.dtype.name, sum_x2.dtype.name, len(frames))
    kernel = _ready.get(key)
    if kernel is None and key in PRELOADED and all(a.ndim == 1 and a.flags.c_contiguous and a.flags.writeable
                                                   for a in (sum_x, sum_x2, *frames)):
        _demand("sums_of_one" if len(frames) == 1 else "sums_of_two", key)
    return kernel


def compiled_line_sums(pixels: np.ndarray):
    """The compiled line sums (:func:`ptc.accumulate.fused.line_sums_of`) for ``pixels`` if loaded for its
    type (a 2-D C-contiguous integer frame), else None."""
    if pixels.ndim != 2 or not pixels.flags.c_contiguous or not pixels.flags.writeable:
        return None
    return _line_sums_ready.get(pixels.dtype.name)


def compiled_pair_sums_lines(first: np.ndarray, second: np.ndarray, sum_x: np.ndarray | None = None,
                             sum_x2: np.ndarray | None = None):
    """The compiled pass of two frames' sums and line sums (:func:`ptc.accumulate.fused.pair_sums_lines_of`) for
    frames the line sums are loaded for (:func:`compiled_line_sums`), of one dtype and shape, and (when given)
    writeable 2-D C-contiguous uint32 sums of their shape; else None."""
    if first.dtype != second.dtype or first.shape != second.shape or compiled_line_sums(second) is None:
        return None
    for sums in (s for s in (sum_x, sum_x2) if s is not None):
        if sums.dtype != np.uint32 or sums.shape != first.shape or not sums.flags.c_contiguous or not sums.flags.writeable:
            return None
    return _pair_sums_lines_ready.get(first.dtype.name) if compiled_line_sums(first) is not None else None


def _sample_layout(sample: np.ndarray) -> str | None:
    """The numba layout of the probe's sampled blocks ("C": C-contiguous, "A": strided) when the kernels take
    them (a writeable 3-D array of a :data:`CODE_COUNTS_PRELOADED` dtype, not Fortran-ordered), else None."""
    if (sample.ndim != 3 or not sample.flags.writeable or sample.dtype.name not in CODE_COUNTS_PRELOADED
            or (sample.flags.f_contiguous and not sample.flags.c_contiguous)):
        return None
    return "C" if sample.flags.c_contiguous else "A"


def compiled_code_counts(sample: np.ndarray):
    """The compiled code counts (:func:`ptc.accumulate.fused.code_counts_of`) for the probe's ``sample`` (a
    writeable 3-D array of a loaded dtype, C-contiguous or strided but not Fortran-ordered) once loaded, else None
    (and that layout is loaded on demand)."""
    layout = _sample_layout(sample)
    if layout is None:
        return None
    key = (sample.dtype.name, layout)
    kernel = _code_counts_ready.get(key)
    if kernel is None:
        _demand("code_counts_of", key)
    return kernel


def compiled_pair_products(sample: np.ndarray, other: np.ndarray):
    """The compiled neighbour products (:func:`ptc.accumulate.fused.pair_products_of`) for the probe's sampled
    blocks of two frames (writeable 3-D arrays of one loaded dtype and shape, C-contiguous or strided but not
    Fortran-ordered) once loaded, else None."""
    layouts = (_sample_layout(sample), _sample_layout(other))
    if sample.dtype != other.dtype or sample.shape != other.shape or None in layouts:
        return None
    key = (sample.dtype.name, *layouts)
    kernel = _pair_products_ready.get(key)
    if kernel is None and _pair_products_agreed.get(sample.dtype.name, True):
        _demand("pair_products_of", key)
    return kernel


def compiled_tile_sums(pixels: np.ndarray, labels: np.ndarray):
    """The compiled drift-tile sums (:func:`ptc.accumulate.fused.tile_sums_of`) for a writeable 2-D C-contiguous
    frame of a loaded dtype and contiguous writeable intp ``labels``, else None."""
    if (pixels.ndim != 2 or not pixels.flags.c_contiguous or not pixels.flags.writeable or labels.dtype != np.intp
            or labels.ndim != 1 or not labels.flags.c_contiguous or not labels.flags.writeable):
        return None
    return _tile_sums_ready.get(pixels.dtype.name)


def compiled_variance(sum_x: np.ndarray, block_x2: np.ndarray, total_x2: np.ndarray | None):
    """The compiled variance (:func:`ptc.accumulate.fused.variance_of`) for these sums if loaded for their
    types and layouts (:data:`VARIANCE_PRELOADED`; pass :data:`NO_TOTAL` for a missing total), else None."""
    contiguous = sum_x.flags.c_contiguous
    if not all(a.flags.writeable for a in (sum_x, block_x2) + (() if total_x2 is None else (total_x2,))):
        return None
    if (sum_x.ndim != 2 or block_x2.dtype != np.uint32 or block_x2.flags.c_contiguous != contiguous
            or (total_x2 is not None and (total_x2.dtype != np.uint64 or total_x2.flags.c_contiguous != contiguous))):
        return None
    key = (sum_x.dtype.name, contiguous, total_x2 is not None)
    kernel = _variance_ready.get(key)
    if kernel is None and key in VARIANCE_PRELOADED:
        _demand("variance_of", key)
    return kernel


def compiled_bin_sums(index: np.ndarray, weights: tuple[np.ndarray, ...]):
    """The compiled bin sums of three weights (:func:`ptc.accumulate.fused.bin_sums_of_three`) for a 1-D
    contiguous ``index`` of a loaded dtype and three contiguous float64 weights, else None."""
    if (len(weights) != 3 or index.ndim != 1 or not index.flags.c_contiguous or not index.flags.writeable
            or any(w.dtype != np.float64 or w.ndim != 1 or not w.flags.c_contiguous or not w.flags.writeable
                   for w in weights)):
        return None
    kernel = _bin_sums_ready.get(index.dtype.name)
    if kernel is None and index.dtype.name in _BIN_SUMS_NAMES:
        _demand("bin_sums_of_three", _BIN_SUMS_NAMES[index.dtype.name])
    return kernel


def compiled_block_means(pixels: np.ndarray):
    """The compiled block means (:func:`ptc.accumulate.fused.block_means_of`) for a 2-D C-contiguous integer
    frame of a loaded dtype, else None."""
    if pixels.ndim != 2 or not pixels.flags.c_contiguous or not pixels.flags.writeable:
        return None
    return _block_means_ready.get(pixels.dtype.name)


def compiled_line_residuals(*arrays: np.ndarray):
    """The compiled line-sum residuals (:func:`ptc.accumulate.fused.line_residuals_of`) for 3-D C-contiguous
    writeable int64 ``arrays`` once loaded, else None."""
    if not all(a.ndim == 3 and a.dtype == np.int64 and a.flags.c_contiguous and a.flags.writeable for a in arrays):
        return None
    return _line_residuals_ready[0] if _line_residuals_ready else None


def compiled_resample(plane: np.ndarray):
    """The compiled cubic resampling (:func:`ptc.accumulate.fused.cubic_resample_of`) for a 2-D C-contiguous
    writeable float64 plane once loaded, else None."""
    if plane.ndim != 2 or plane.dtype != np.float64 or not plane.flags.c_contiguous or not plane.flags.writeable:
        return None
    return _resample_ready[0] if _resample_ready else None


def numpy_frame_sums(sum_x: np.ndarray, sum_x2: np.ndarray, frames: list[np.ndarray], subtract: bool = False) -> None:
    """Add Σx and Σx² of flat ``frames`` to flat ``sum_x`` and ``sum_x2`` (in place), tile by tile in cache;
    with ``subtract``, take them off again (modulo 2³² in uint32 sums: exactly what an addition that wrapped
    added, :meth:`ExactMoments.add_pair_in`).

    x*x on uint16 would wrap, so squares are formed in uint32: the caller keeps one call's Σx² per pixel
    below 2³², and every uint32 accumulator's sums below 2³² (:meth:`ExactMoments.add` does).
    """
    scratch = [np.empty(min(TILE_PIXELS, sum_x.size), dtype=np.uint32) for _ in range(3)]
    operation = np.subtract if subtract else np.add
    for start in range(0, sum_x.size, TILE_PIXELS):
        stop = min(start + TILE_PIXELS, sum_x.size)
        tile_x, tile_x2 = _tile_sums([flat[start:stop] for flat in frames], *(a[:stop - start] for a in scratch))
        operation(sum_x[start:stop], tile_x, out=sum_x[start:stop])
        operation(sum_x2[start:stop], tile_x2, out=sum_x2[start:stop])


def _tile_sums(tiles: list[np.ndarray], tile_x: np.ndarray, tile_x2: np.ndarray, square: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """Σx and Σx² over same-size tiles of several frames, in the uint32 scratch arrays given (or the
    tile itself for one frame)."""
    np.multiply(tiles[0], tiles[0], out=tile_x2, dtype=np.uint32)
    if len(tiles) == 1:
        return tiles[0], tile_x2
    np.copyto(tile_x, tiles[0])
    for tile in tiles[1:]:
        np.multiply(tile, tile, out=square, dtype=np.uint32)
        tile_x += tile
        tile_x2 += square
    return tile_x, tile_x2


def frame_sums(sum_x: np.ndarray, sum_x2: np.ndarray, frames: list[np.ndarray]) -> None:
    """Add Σx and Σx² of flat ``frames`` to flat ``sum_x`` and ``sum_x2`` in place: the compiled kernel
    when it is loaded for these types, else :func:`numpy_frame_sums` (the same integers)."""
    kernel = compiled_kernel(sum_x, sum_x2, frames)
    if kernel is None:
        numpy_frame_sums(sum_x, sum_x2, frames)
    else:
        kernel(sum_x, sum_x2, *frames)
