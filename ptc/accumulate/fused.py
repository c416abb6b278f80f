"""The compiled (numba) kernels of :mod:`ptc.accumulate.kernels`; importing this module imports numba.

One kernel per number of frames (an explicit body is twice as fast as a loop over a tuple of frames).
Each pixel's values are read once, summed in uint64 registers and added to the accumulators (stored
in their own dtype: the caller keeps every uint32 sum below 2³²).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, boundscheck=False)
def sums_of_one(sum_x, sum_x2, a):  # pragma: no cover — compiled; tested against the numpy twin
    """Add x and x² of the flat frame ``a`` to the flat accumulators."""
    for i in range(sum_x.size):
        x = np.uint64(a[i])
        sum_x[i] += x
        sum_x2[i] += x * x


@numba.njit(cache=True, nogil=True, boundscheck=False)
def sums_of_two(sum_x, sum_x2, a, b):  # pragma: no cover — compiled; tested against the numpy twin
    """Add x + y and x² + y² of the flat frames ``a`` and ``b`` to the flat accumulators."""
    for i in range(sum_x.size):
        x = np.uint64(a[i])
        y = np.uint64(b[i])
        sum_x[i] += x + y
        sum_x2[i] += x * x + y * y


#: Kernel by number of frames.
KERNELS = {1: sums_of_one, 2: sums_of_two}
