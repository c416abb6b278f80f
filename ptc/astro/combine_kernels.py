"""Compiled (numba) kernel of :mod:`ptc.astro.combine` for integer stacks; importing this module imports numba.

``sort_columns`` sorts every column of an (N, P) stack (row j: frame j, column p: pixel p) in place, each
column copied into a small buffer of N values and insertion-sorted there (for the N ≤ :data:`MAX_FRAMES`
of a dark stack); numpy's ``sort(axis=0)`` pays a per-column overhead on the P short columns. Integers
have one sorted order, so the result is exactly numpy's (tests/test_combine_kernels.py holds them equal).
"""

from __future__ import annotations

import numba
import numpy as np

#: Largest N the kernel takes (insertion sort is quadratic in N); larger stacks use numpy.
MAX_FRAMES = 64


@numba.njit(cache=True, nogil=True, boundscheck=False)
def sort_columns(values):  # pragma: no cover — compiled; tested against np.sort
    """Sort each column of the (N, P) integer array ``values`` in place."""
    n, p = values.shape
    buffer = np.empty(n, values.dtype)
    for j in range(p):
        for i in range(n):
            buffer[i] = values[i, j]
        for i in range(1, n):
            x = buffer[i]
            k = i - 1
            while k >= 0 and buffer[k] > x:
                buffer[k + 1] = buffer[k]
                k -= 1
            buffer[k + 1] = x
        for i in range(n):
            values[i, j] = buffer[i]
