"""Compiled (numba) PNG row unfiltering for :mod:`ptc.ingest.png`; importing this module imports numba.

``unfilter`` undoes the five PNG filter types (ISO/IEC 15948 §9: None, Sub, Up, Average, Paeth) row by row
in place, on the inflated rows (each row's filter-type byte, then its bytes). Every reconstruction is an
integer operation modulo 256 that the standard defines exactly, so the bytes equal libpng's (and so
OpenImageIO's samples) bit for bit (tests/test_png.py holds them equal on OpenImageIO-written files,
which use every filter type).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, boundscheck=False)
def unfilter(rows, bpp):  # pragma: no cover — compiled; tested against OpenImageIO
    """Reconstruct the (height, 1 + row bytes) uint8 ``rows`` in place (``bpp``: bytes per pixel, ≥ 1);
    False (the rows partly reconstructed) for a filter type above 4."""
    height, width = rows.shape
    for y in range(height):
        kind = rows[y, 0]
        if kind == 0:
            continue
        if kind > 4:
            return False
        for x in range(1, width):
            a = np.int32(rows[y, x - bpp]) if x > bpp else np.int32(0)
            b = np.int32(rows[y - 1, x]) if y > 0 else np.int32(0)
            if kind == 1:
                predicted = a
            elif kind == 2:
                predicted = b
            elif kind == 3:
                predicted = (a + b) >> 1
            else:
                c = np.int32(rows[y - 1, x - bpp]) if (y > 0 and x > bpp) else np.int32(0)
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                predicted = a if (pa <= pb and pa <= pc) else (b if pb <= pc else c)
            rows[y, x] = np.uint8((np.int32(rows[y, x]) + predicted) & 0xFF)
    return True
