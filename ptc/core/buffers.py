"""Frame-sized buffers reused across a burst, so decoding a frame does not fault in fresh memory.

A new 48 MB array is fresh address space: the kernel maps and zeroes its pages on first touch
(measured at 24 MP: ~30 % of ``ptc fit``'s CPU went to ``clear_page`` under the strip reads). A
:class:`BufferPool` hands out a buffer it made before once nothing outside the pool refers to it
any more — no frame, view or pending task — which CPython's reference count tells exactly. A
buffer still in use is never handed out again, so reuse cannot change a frame someone holds.
"""

from __future__ import annotations

import sys
import threading

import numpy as np

# References to a pooled buffer while the pool checks it: the pool's list, the loop variable and
# getrefcount's own argument. More means someone else still holds it (or a view of it).
_POOL_ONLY_REFERENCES = 3
# A free-threaded interpreter (no GIL) does not promise exact reference counts: no reuse there.
_REFCOUNTS_EXACT = getattr(sys, "_is_gil_enabled", lambda: True)()


class BufferPool:
    """Up to ``capacity`` reusable uninitialized buffers (thread-safe), handed out by size in bytes, so
    one pool can serve the frames (uint16) and later the estimate's planes (float64, a quarter as many
    values for a 2×2 CFA: the same bytes)."""

    def __init__(self, capacity: int):
        self.capacity = capacity
        self._buffers: list[np.ndarray] = []  # uint8
        self._lock = threading.Lock()

    def take(self, shape: tuple[int, ...], dtype) -> np.ndarray:
        """An uninitialized array of ``shape`` and ``dtype``: a view of a free pooled buffer of the same
        size in bytes, else of a new one (pooled while there is room)."""
        dtype = np.dtype(dtype)
        nbytes = int(np.prod(shape)) * dtype.itemsize
        if not _REFCOUNTS_EXACT:
            return np.empty(shape, dtype=dtype)
        with self._lock:
            for buffer in self._buffers:
                if buffer.size == nbytes and sys.getrefcount(buffer) == _POOL_ONLY_REFERENCES:
                    return buffer.view(dtype).reshape(shape)
            buffer = np.empty(nbytes, dtype=np.uint8)
            if len(self._buffers) < self.capacity:
                self._buffers.append(buffer)
            return buffer.view(dtype).reshape(shape)
