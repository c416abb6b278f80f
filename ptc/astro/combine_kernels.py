"""Compiled (numba) kernel of :mod:`ptc.astro.combine` for integer stacks; importing this module imports numba.

``sort_columns`` sorts every column of an (N, P) stack (row j: frame j, column p: pixel p) in place with a
sorting network: Batcher's odd–even merge sort for the next power of two above N, the comparators that
reach past N dropped (:func:`network`; ~180 comparators for N = 30). Each comparator (i, j) puts
min/max of rows i and j into rows i and j for a block of :data:`BLOCK_PIXELS` columns at a time (the
block's N rows stay in cache), a loop without branches that the compiler vectorizes across pixels —
~10× faster than sorting each short column on its own (numpy's ``sort(axis=0)``, or insertion sort).
Integers have one sorted order, so the result is exactly numpy's (tests/test_combine_kernels.py holds them
equal for every N from 2 to :data:`MAX_FRAMES`).
"""

from __future__ import annotations

from functools import lru_cache

import numba
import numpy as np

#: Largest N the kernel takes (543 comparators at N = 64); larger stacks use numpy.
MAX_FRAMES = 64
#: Columns sorted together: 30 frames × 4096 columns of uint16 are 240 KiB, within a core's L2 cache.
BLOCK_PIXELS = 4096


@lru_cache(maxsize=None)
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
