"""Fast path for uncompressed DNGs: read the CFA strips straight from the file, without LibRaw.

An uncompressed 16-bit CFA DNG stores its raw values as plain strips, so reading them is as fast as
reading the bytes (LibRaw's decode of the same file costs ~6× more). The path is only ever used after
:func:`ptc.ingest.burst.read_burst` has proved it bit-exact against LibRaw on the burst's first frame,
and only for files whose layout tags (:attr:`StripLayout.signature`) equal the first file's.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import tifffile

from ptc.core.buffers import BufferPool

# tifffile logs a WARNING for every odd tag of a damaged file; with no handler configured Python would
# print it on stderr next to ptc's one-line message (as in ptc.ingest.raw, which may not be loaded yet).
logging.getLogger("tifffile").addHandler(logging.NullHandler())

PHOTOMETRIC_CFA = 32803
ACTIVE_AREA = 50829
# Tags that decide how LibRaw turns the strips into raw_image_visible and its levels, plus the
# capture settings a burst groups by: two files may share a layout only when all of these agree.
SIGNATURE_TAGS = (
    33421,  # CFARepeatPatternDim
    33422,  # CFAPattern
    50710,  # CFAPlaneColor
    50711,  # CFALayout
    50712,  # LinearizationTable
    50713,  # BlackLevelRepeatDim
    50714,  # BlackLevel
    50715,  # BlackLevelDeltaH
    50716,  # BlackLevelDeltaV
    50717,  # WhiteLevel
    50829,  # ActiveArea
    271, 272,  # Make, Model
    33434, 34855,  # ExposureTime, ISOSpeedRatings (when in the raw IFD)
)


@dataclass(frozen=True)
class StripLayout:
    """Where a DNG's raw strips lie and how to cut the visible area out of them.

    offsets, byte_counts : file offset and length of each strip, in bytes.
    shape : stored raw size (rows, columns).
    dtype : numpy dtype of a stored sample (``"<u2"`` or ``">u2"``).
    crop : (top, left, bottom, right) of the visible area (the DNG ActiveArea, else the whole image).
    signature : shape, byte order and the values of :data:`SIGNATURE_TAGS` (and of the EXIF settings).
    """

    offsets: tuple[int, ...]
    byte_counts: tuple[int, ...]
    shape: tuple[int, int]
    dtype: str
    crop: tuple[int, int, int, int]
    signature: tuple


def strip_layout(path: str) -> StripLayout | None:
    """The strip layout of ``path`` when it is an uncompressed 16-bit CFA DNG, else None."""
    try:
        with tifffile.TiffFile(path) as tif:
            page = _raw_page(tif)
            if page is None or not _is_plain_16bit(page):
                return None
            shape = (int(page.imagelength), int(page.imagewidth))
            area = page.tags.get(ACTIVE_AREA)
            crop = tuple(int(v) for v in area.value) if area is not None else (0, 0, *shape)
            exif = tif.pages[0].tags.get("ExifTag")
            settings = tuple(sorted((k, _plain(v)) for k, v in (exif.value if exif else {}).items()
                                    if k in ("ExposureTime", "ISOSpeedRatings", "PhotographicSensitivity")))
            ifd0 = tif.pages[0].tags
            signature = (shape, tif.byteorder, crop, settings,
                         tuple(_plain(ifd0[t].value) if t in ifd0 else None for t in (271, 272)),
                         tuple(_plain(page.tags[t].value) if t in page.tags else None for t in SIGNATURE_TAGS))
            return StripLayout(tuple(int(o) for o in page.dataoffsets), tuple(int(c) for c in page.databytecounts),
                               shape, f"{tif.byteorder}u2", crop, signature)
    except Exception:  # any parse failure only means "no fast path": the normal reader names the problem
        return None


def read_visible(path: str, layout: StripLayout, buffers: BufferPool | None = None) -> np.ndarray:
    """The visible raw values of ``path`` as a C-contiguous native uint16 array (rows, columns).

    With ``buffers`` the strips are read into (and the visible area copied into) reused buffers.
    """
    rows, cols = layout.shape
    take = buffers.take if buffers is not None else lambda shape, dtype: np.empty(shape, dtype=dtype)
    raw = take((rows * cols,), layout.dtype)
    view = memoryview(raw).cast("B")
    position = 0
    with open(path, "rb") as handle:
        for offset, count in zip(layout.offsets, layout.byte_counts):
            count = min(count, view.nbytes - position)
            handle.seek(offset)
            if handle.readinto(view[position:position + count]) != count:
                raise OSError(f"{path}: strip at offset {offset} is truncated")
            position += count
    del view
    if position != raw.nbytes:
        raise OSError(f"{path}: strips hold {position} of {raw.nbytes} bytes")
    top, left, bottom, right = layout.crop
    visible = raw.reshape(rows, cols)[top:bottom, left:right]
    if visible.flags.c_contiguous and visible.dtype == np.uint16:
        return visible
    pixels = take(visible.shape, np.uint16)
    np.copyto(pixels, visible)
    return pixels


def _raw_page(tif: tifffile.TiffFile):
    """The full-resolution CFA IFD: the first page, or one of its SubIFDs (where most DNGs keep it)."""
    first = tif.pages[0]
    if first.photometric == PHOTOMETRIC_CFA:
        return first
    for offset in first.subifds or ():
        tif.filehandle.seek(offset)
        page = tifffile.TiffPage(tif, index=0)
        if page.photometric == PHOTOMETRIC_CFA:
            return page
    return None


def _is_plain_16bit(page) -> bool:
    return (page.compression == 1 and page.bitspersample == 16 and page.samplesperpixel == 1
            and not page.is_tiled and page.planarconfig == 1 and len(page.dataoffsets) > 0)


def _plain(value):
    """Tag values as hashable plain data (tuples, numbers, strings)."""
    if isinstance(value, (list, tuple, np.ndarray)):
        return tuple(_plain(v) for v in value)
    if isinstance(value, dict):
        return tuple(sorted((k, _plain(v)) for k, v in value.items()))
    if hasattr(value, "item"):
        return value.item()
    return value
