"""Row bands of uncompressed FITS images read straight from the file: no astropy, no whole-frame copy.

A master dark needs rows ``[r0, r1)`` of every frame at a time (:mod:`ptc.astro.masters`). For an
uncompressed image HDU whose values need no scaling beyond the unsigned-integer offsets, those rows
are one contiguous run of bytes, so each band of each file is read once with ``preadv`` into the
caller's array and converted in place: big-endian to native order, and for ``BZERO = 2^(BITPIX-1)``
(unsigned data, e.g. BITPIX 16 + BZERO 32768) the sign bit flipped. The values equal what
:func:`ptc.ingest.fits.pixels` (astropy) returns; anything else (compressed, BSCALE ≠ 1, other BZERO,
BLANK) has no row layout and is read whole by the normal readers.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass

import numpy as np
from astropy.io import fits

from ptc.core.errors import InputError
from ptc.ingest import FITS_MAGIC
from ptc.ingest.fits import opened, quiet_astropy, scan_hdus

#: (BITPIX, BZERO) → (the values' type, bits XOR-ed into each stored value); BSCALE must be 1.
ROW_TYPES = {
    (8, 0): ("u1", 0),
    (16, 0): ("i2", 0),
    (16, 2 ** 15): ("u2", 2 ** 15),
    (32, 0): ("i4", 0),
    (32, 2 ** 31): ("u4", 2 ** 31),
    (64, 0): ("i8", 0),
    (-32, 0): ("f4", 0),
    (-64, 0): ("f8", 0),
}


@dataclass(frozen=True)
class RowLayout:
    """Where an image's rows lie in its file.

    path : the file; data_start : byte offset of row 0; shape : (height, width), px;
    dtype : the values' native type; flip : bits XOR-ed into each stored value (the unsigned offset).
    """

    path: str
    data_start: int
    shape: tuple[int, int]
    dtype: np.dtype
    flip: int

    @property
    def row_bytes(self) -> int:
        """Bytes per stored row."""
        return self.shape[1] * self.dtype.itemsize


def row_layout(path: str) -> RowLayout | None:
    """The row layout of a FITS file's first 2-D image, or None when its rows cannot be read directly
    (not FITS, compressed, scaled).

    Raises InputError for a FITS file that is not a readable image (as :func:`ptc.ingest.read_info`).
    """
    with open(path, "rb") as handle:
        if not handle.read(len(FITS_MAGIC)).startswith(FITS_MAGIC):
            return None
    image = next(h for h in scan_hdus(path) if h["image_axes"])
    with opened(path) as hdu, quiet_astropy():
        header = hdu.header
        compressed = isinstance(hdu, fits.CompImageHDU)
        key = (int(header["BITPIX"]), header.get("BZERO", 0))
        plain = header.get("BSCALE", 1) == 1 and "BLANK" not in header
    if compressed or not plain or key not in ROW_TYPES:
        return None
    native, flip = ROW_TYPES[key]
    return RowLayout(path, image["data_start"], image["shape"], np.dtype(native), flip)


def read_rows(layout: RowLayout, r0: int, r1: int, out: np.ndarray) -> None:
    """Fill ``out`` ((r1 − r0, width), C-contiguous, ``layout.dtype``) with rows [r0, r1) of the file.

    Raises InputError when the file no longer holds those rows (truncated since it was scanned).
    """
    view = memoryview(out).cast("B")
    fd = os.open(layout.path, os.O_RDONLY)
    try:
        got = os.preadv(fd, [view], layout.data_start + r0 * layout.row_bytes)
    except OSError as err:
        raise InputError(layout.path, f"cannot read rows {r0}–{r1} ({err.strerror or err})") from None
    finally:
        os.close(fd)
    if got != view.nbytes:
        raise InputError(layout.path, f"truncated FITS: rows {r0}–{r1} end after {got} of {view.nbytes} bytes")
    if layout.dtype.itemsize > 1 and sys.byteorder == "little":  # FITS stores big-endian
        out.byteswap(inplace=True)
    if layout.flip:
        out ^= out.dtype.type(layout.flip)
