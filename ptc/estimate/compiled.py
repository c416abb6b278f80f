"""The compiled (numba) binning of a channel (:mod:`ptc.estimate.fused`), loaded in the background.

Three passes over a channel's exact integer sums replace the numpy path's per-pixel float64 buffers and its
passes over them (:class:`ptc.estimate.bins.SumsChannel`); each does the numpy path's floating-point
operations in the same order, so the same floats, and tests hold them equal bit for bit. numba is optional
(``ptc[fast]``): without it, for frames smaller than :data:`ptc.accumulate.kernels.COMPILED_MIN_PIXELS`
(loading costs more than it saves), and until the background load has finished, the numpy path runs.
Either way every result is the same. Only the argument types loaded in the background take the kernels
(compilation is then disabled), so a compilation never runs on the caller's thread. The load is for uint32 Σx
(:data:`SUM_X_FIRST`: every burst of up to 65 537 frames); the kernels for another Σx dtype are loaded in the
background when first asked for (:func:`ptc.accumulate.kernels.load_on_demand`), the numpy path running meanwhile.
"""

from __future__ import annotations

import threading
from typing import NamedTuple

import numpy as np

from ptc.accumulate.kernels import COMPILED_MIN_PIXELS, NO_TOTAL, load_on_demand
from ptc.accumulate.moments import ExactMoments
from ptc.core.numba_cache import call_cached

#: Σx dtypes loaded (Σx² is a uint32 block plus a uint64 total or none; whole frames, C-contiguous).
SUM_X_PRELOADED = ("uint32", "uint64")
#: The Σx dtype loaded when the load begins (the others on demand): Σx is uint32 up to 65 537 frames.
SUM_X_FIRST = "uint32"
#: The bin index the kernels keep per pixel, with :data:`SURE_BIT` marking a pixel the outlier pass keeps for sure
#: (:func:`ptc.estimate.fused.bins_of`; so at most 32,766 bins).
INDEX_DTYPE = np.uint16
SURE_BIT = 1 << 15


class ChannelKernels(NamedTuple):
    """The passes of :class:`ptc.estimate.bins.SumsChannel` (:mod:`ptc.estimate.fused`)."""

    screen: object
    bins: object
    group: object
    rejects: object
    spread: object
    sample_bins: object


_lock = threading.Lock()
_demand_lock = threading.Lock()  # an on-demand load enables the kernels' compilation for its own load only
_loader: threading.Thread | None = None
_ready: dict[str, ChannelKernels] = {}  # Σx dtype → kernels
_block_variances: dict[str, object] = {}  # Σx dtype → block variances (:func:`ptc.estimate.rowcol.block_variances`)
#: Widest plane the kernels take (their row buffers); 0 until loaded.
max_width = 0


def _load() -> None:
    """Import numba and load (or compile once) the kernels for :data:`SUM_X_FIRST`, then disable compilation
    (other types take the numpy path, and another Σx dtype is loaded on demand: :func:`_demand`); then import
    scipy.special, which the estimate's outlier cut takes (:func:`ptc.estimate.bins.outlier_ratios`: ~0.14 s of
    import, here beside the reading rather than on the estimate's threads or at start-up)."""
    global max_width
    try:
        from ptc.estimate import fused

        _load_sum_x(fused, SUM_X_FIRST)
        one, which, counts = np.zeros(1), np.zeros(1, dtype=np.int64), np.zeros(2, dtype=np.int64)
        call_cached(fused.group_by_bin, which, one, one, 1, counts, one.copy(), one.copy())
        call_cached(fused.spread_of, np.array([0, 1, 1]), one, one, 1, 1.0, one.copy(), one.copy(), one.copy())
        call_cached(fused.sample_bins, one, 0.0, 1.0, 1.0, 1, np.zeros(1, np.bool_), which, which.copy())
        for kernel in (*_per_sum_x(fused), fused.group_by_bin, fused.spread_of, fused.sample_bins):
            kernel.disable_compile()
        max_width = fused.MAX_WIDTH
    except Exception:  # noqa: BLE001 — no numba (or a broken one): the numpy path does the work
        _ready.clear()
        _block_variances.clear()
    import scipy.special  # noqa: F401


def _per_sum_x(fused) -> tuple:
    """The kernels specialized per Σx dtype."""
    return fused.screen_of, fused.bins_of, fused.rejects_of, fused.block_variances_of


def _load_sum_x(fused, sx: str) -> None:
    """Load the kernels for Σx of dtype ``sx`` (:data:`SUM_X_PRELOADED`); the shared ones after the first."""
    planes, blacks = np.array([[0, 0, 1, 3]], dtype=np.int64), np.zeros(1)
    one, counts = np.zeros(1), np.zeros(2, dtype=np.int64)
    index, at, none = np.zeros(3, INDEX_DTYPE), np.arange(2.0), np.zeros(0, np.int64)
    sums = (np.zeros((1, 3), sx), np.zeros((1, 3), np.uint32), NO_TOTAL, 2, planes, 1, 1, blacks, 0.0, True)
    rows = (np.zeros(1, np.bool_), np.zeros((1, 2), np.int64))  # per row: a pixel not marked; the marked bins
    call_cached(fused.bins_of, *sums, 0.0, 1.0, 1.0, 1, 1, index, counts, np.zeros(2), np.zeros(2),
                np.zeros((6, 0)), np.zeros(3, np.int64), np.zeros(3), *rows, np.zeros((1, 0, 0)))
    call_cached(fused.rejects_of, *sums, index, 1, np.ones(2), at, at, one, at, at, one, at, one, none, 0.0, 1.0,
                1.0, np.zeros((8, 0)), np.zeros(2, np.bool_), *rows, 1, counts, np.zeros(2), np.zeros(2))
    call_cached(fused.screen_of, *sums[:5], 1, 1, blacks, 0.0, 1, np.zeros(3), np.zeros(3), np.zeros(3),
                np.zeros(3, np.bool_))
    call_cached(fused.block_variances_of, *sums[:3], 2, True, 0, 0, 1, 1, 1, 3, np.zeros((1, 1)))
    _block_variances[sx] = fused.block_variances_of
    _ready[sx] = ChannelKernels(fused.screen_of, fused.bins_of, fused.group_by_bin, fused.rejects_of, fused.spread_of,
                                fused.sample_bins)


def _load_sum_x_now(sx: str) -> None:
    """:func:`_load_sum_x` with the per-Σx kernels' compilation enabled for that load only."""
    from ptc.estimate import fused

    with _demand_lock:
        kernels = _per_sum_x(fused)
        for kernel in kernels:
            kernel.disable_compile(False)
        try:
            _load_sum_x(fused, sx)
        finally:
            for kernel in kernels:
                kernel.disable_compile()


def _demand(sx: str) -> None:
    """Ask for the kernels of Σx dtype ``sx`` (loaded in the background, once) when this process's load found
    numba and ``sx`` is one of :data:`SUM_X_PRELOADED`; else nothing."""
    if _ready and sx in SUM_X_PRELOADED and sx not in _ready:
        load_on_demand(("estimate", sx), lambda: _load_sum_x_now(sx), _loader)


def start_loading(pixels: int | None = None) -> None:
    """Start loading the kernels in a background thread (once per process), unless the frames are known
    (``pixels`` per frame) to be smaller than :data:`~ptc.accumulate.kernels.COMPILED_MIN_PIXELS`."""
    global _loader
    if pixels is not None and pixels < COMPILED_MIN_PIXELS:
        return
    with _lock:
        if _loader is None:
            _loader = threading.Thread(target=_load, name="ptc-estimate-kernels", daemon=True)
            _loader.start()


def still_loading() -> bool:
    """Whether the background load this process started is still running."""
    return _loader is not None and _loader.is_alive()


def finish_loading() -> None:
    """Wait for the background load this process started, if it is still running (it may be compiling into
    numba's cache: :func:`ptc.accumulate.kernels.finish_loading`)."""
    if _loader is not None:
        _loader.join()


def wait_until_loaded() -> bool:
    """Block until the background load has finished; whether the kernels are available (tests, benchmarks)."""
    start_loading()
    assert _loader is not None
    _loader.join()
    for sx in SUM_X_PRELOADED:
        if _ready and sx not in _ready:
            _load_sum_x_now(sx)
    return bool(_ready)


def _plain_sums(sum_x: np.ndarray, block_x2: np.ndarray, total_x2: np.ndarray | None) -> bool:
    """Whether whole-frame sums have the layout and types the kernels take (2-D, C-contiguous, writeable; a
    uint32 block and a uint64 total of squares or none)."""
    arrays = (sum_x, block_x2) + (() if total_x2 is None else (total_x2,))
    return all(a.ndim == 2 and a.flags.c_contiguous and a.flags.writeable for a in arrays) \
        and block_x2.dtype == np.uint32 and (total_x2 is None or total_x2.dtype == np.uint64)


def exact_sums(moments) -> tuple | None:
    """(Σx, Σx² block, Σx² total or :data:`~ptc.accumulate.kernels.NO_TOTAL`, N) of ``moments`` when they are exact
    integer sums (:class:`~ptc.accumulate.moments.ExactMoments`) of at least 2 frames whose variance fits int64 as
    :meth:`~ptc.accumulate.moments.ExactMoments.variance` forms it, in the layout the kernels take; else None."""
    if type(moments) is not ExactMoments or moments.n_frames < 2 \
            or float(moments.n_frames) ** 2 * float(moments.max_value) ** 2 >= 2.0 ** 62:
        return None
    total = moments._total_x2  # the sums as ExactMoments keeps them: Σx² = block + total
    if not _plain_sums(moments.sum_x, moments._block_x2, total):
        return None
    return moments.sum_x, moments._block_x2, NO_TOTAL if total is None else total, moments.n_frames


def in_float(moments: ExactMoments) -> bool:
    """Whether Σx² of ``moments`` is one block and N²·max² < 2⁵³: every N·Σx² and (Σx)² is then an integer float64
    holds exactly, so the kernels may form the variance's numerator in float64 (:func:`ptc.estimate.fused.plane_row`)."""
    return moments._total_x2 is None and float(moments.n_frames) ** 2 * float(moments.max_value) ** 2 < 2.0 ** 53


def block_variance_kernel(sums: tuple):
    """:func:`ptc.estimate.fused.block_variances_of` for :func:`exact_sums` once loaded, else None (and it is
    loaded on demand)."""
    kernel = _block_variances.get(sums[0].dtype.name)
    if kernel is None:
        _demand(sums[0].dtype.name)
    return kernel


def channel_kernels(sums: tuple, widths: set[int]) -> ChannelKernels | None:
    """The binning kernels for :func:`exact_sums` and planes of ``widths`` pixels (3 or more, at most the row
    buffers'), once loaded; else None."""
    if not 3 <= min(widths) <= max(widths) <= max_width:
        return None
    kernels = _ready.get(sums[0].dtype.name)
    if kernels is None:
        _demand(sums[0].dtype.name)
    return kernels
