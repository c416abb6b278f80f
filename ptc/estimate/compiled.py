"""The compiled (numba) binning of a channel (:mod:`ptc.estimate.fused`), loaded in the background.

Three passes over a channel's exact integer sums replace the numpy path's per-pixel float64 buffers and its
passes over them (:class:`ptc.estimate.bins.SumsChannel`); each does the numpy path's floating-point
operations in the same order, so the same floats, and tests hold them equal bit for bit. numba is optional
(``ptc[fast]``): without it, for frames smaller than :data:`ptc.accumulate.kernels.COMPILED_MIN_PIXELS`
(loading costs more than it saves), and until the background load has finished, the numpy path runs.
Either way every result is the same. Only the argument types loaded in the background take the kernels
(compilation is then disabled), so a compilation never runs on the caller's thread.
"""

from __future__ import annotations

import threading
from typing import NamedTuple

import numpy as np

from ptc.accumulate.kernels import COMPILED_MIN_PIXELS, NO_TOTAL

#: Σx dtypes loaded (Σx² is a uint32 block plus a uint64 total or none; whole frames, C-contiguous).
SUM_X_PRELOADED = ("uint32", "uint64")
#: The bin index the kernels keep per pixel (so at most 65,535 bins).
INDEX_DTYPE = np.uint16


class ChannelKernels(NamedTuple):
    """The passes of :class:`ptc.estimate.bins.SumsChannel` (:mod:`ptc.estimate.fused`)."""

    screen: object
    bins: object
    group: object
    rejects: object
    spread: object


_lock = threading.Lock()
_loader: threading.Thread | None = None
_ready: dict[str, ChannelKernels] = {}  # Σx dtype → kernels
#: Widest plane the kernels take (their row buffers); 0 until loaded.
max_width = 0


def _load() -> None:
    """Import numba and load (or compile once) the kernels for every Σx dtype of :data:`SUM_X_PRELOADED`, then
    disable compilation (other types take the numpy path)."""
    global max_width
    try:
        from ptc.estimate import fused

        planes, blacks = np.array([[0, 0, 1, 3]], dtype=np.int64), np.zeros(1)
        one, which, counts = np.zeros(1), np.zeros(1, dtype=np.int64), np.zeros(2, dtype=np.int64)
        index, at, none = np.zeros(3, INDEX_DTYPE), np.arange(2.0), np.zeros(0, np.int64)
        for sx in SUM_X_PRELOADED:
            sums = (np.zeros((1, 3), sx), np.zeros((1, 3), np.uint32), NO_TOTAL, 2, planes, 1, 1, blacks, 0.0)
            fused.screen_of(sums[0], 2, planes, 1, 1, blacks, 1, np.zeros(3))
            fused.bins_of(*sums, 0.0, 1.0, 1.0, 1, 1, index, counts, np.zeros(2), np.zeros(2), 1, np.zeros(3, np.int64),
                          np.zeros(3), np.zeros(3), np.zeros(3, np.int64), np.zeros(3))
            fused.rejects_of(*sums, index, 1, np.ones(2), at, at, one, at, at, one, at, one, none, 0.0, 1.0, 1.0,
                             np.zeros((8, 0)), 1, counts, np.zeros(2), np.zeros(2))
            _ready[sx] = ChannelKernels(fused.screen_of, fused.bins_of, fused.group_by_bin, fused.rejects_of,
                                        fused.spread_of)
        fused.group_by_bin(which, one, one, 1, counts, one.copy(), one.copy())
        fused.spread_of(np.array([0, 1, 1]), one, one, 1, 1.0, one.copy(), one.copy(), one.copy())
        for kernel in (fused.screen_of, fused.bins_of, fused.group_by_bin, fused.rejects_of, fused.spread_of):
            kernel.disable_compile()
        max_width = fused.MAX_WIDTH
    except Exception:  # noqa: BLE001 — no numba (or a broken one): the numpy path does the work
        _ready.clear()
        return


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


def wait_until_loaded() -> bool:
    """Block until the background load has finished; whether the kernels are available (tests, benchmarks)."""
    start_loading()
    assert _loader is not None
    _loader.join()
    return bool(_ready)


def channel_kernels(sum_x: np.ndarray, block_x2: np.ndarray, total_x2: np.ndarray | None, width: int
                    ) -> ChannelKernels | None:
    """The kernels for these whole-frame sums (2-D, C-contiguous and writeable: Σx of a loaded dtype, a uint32
    block and a uint64 total of squares or none) and planes of ``width`` pixels (3 or more, at most the row
    buffers'), once loaded; else None."""
    arrays = (sum_x, block_x2) + (() if total_x2 is None else (total_x2,))
    if not all(a.ndim == 2 and a.flags.c_contiguous and a.flags.writeable for a in arrays):
        return None
    if block_x2.dtype != np.uint32 or (total_x2 is not None and total_x2.dtype != np.uint64):
        return None
    if not 3 <= width <= max_width:
        return None
    return _ready.get(sum_x.dtype.name)
