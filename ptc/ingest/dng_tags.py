"""The tags of a DNG's raw image, read by tifffile (not by a raw decoder), and the checks made on them
before any decoder reads the file: LibRaw tolerates absurd levels and sizes by substituting its own, and
flashraw is only given files these checks passed."""

from __future__ import annotations

import logging
import os

import numpy as np

from ptc.core.errors import InputError
from ptc.ingest.limits import DEFAULT_MAX_FRAME_PIXELS, check_frame_size

# tifffile logs a WARNING for every odd tag of a damaged file; with no handler configured Python
# would print it on stderr next to ptc's one-line message. What matters is reported by dng_problem.
logging.getLogger("tifffile").addHandler(logging.NullHandler())

#: Bytes per pixel LibRaw holds for a CFA raw (16-bit samples).
RAW_BYTES_PER_PIXEL = 2

#: TIFF/DNG tags read by :func:`dng_raw_tags`.
DNG_VERSION, NEW_SUBFILE_TYPE, PHOTOMETRIC, CFA_PATTERN = 50706, 254, 262, 33422
WIDTH, HEIGHT, BITS, COMPRESSION, SAMPLES, SAMPLE_FORMAT = 256, 257, 258, 259, 277, 339
STRIP_OFFSETS, ROWS_PER_STRIP, STRIP_BYTE_COUNTS, LINEARIZATION_TABLE = 273, 278, 279, 50712
TILE_WIDTH, TILE_LENGTH, TILE_OFFSETS, TILE_BYTE_COUNTS = 322, 323, 324, 325
BLACK_LEVEL, WHITE_LEVEL = 50714, 50717
CFA_PHOTOMETRIC, LINEAR_RAW_PHOTOMETRIC = 32803, 34892
#: DNG CFAPattern colour codes: red, green, blue, cyan, magenta, yellow, white.
DNG_CFA_COLOURS = range(7)


def _numbers(tag) -> list[float]:
    """A TIFF tag's values as floats; RATIONAL values (stored by tifffile as numerator, denominator
    pairs) divided out."""
    value = tag.value
    values = list(value) if isinstance(value, (tuple, list, bytes)) else [value]
    if int(tag.dtype) in (5, 10):  # RATIONAL, SRATIONAL
        values = [n / d if d else float("inf") for n, d in zip(values[::2], values[1::2])]
    return [float(v) for v in values]


def dng_raw_tags(path: str) -> dict | None:
    """The tags of a DNG's raw IFD (IFD 0 or a SubIFD holding the CFA or linear raw image), as
    ``{tag: [numbers]}``; None when ``path`` is not a DNG tifffile can parse."""
    import tifffile

    try:
        with tifffile.TiffFile(path) as tif:
            first = tif.pages.first
            if DNG_VERSION not in first.tags:
                return None
            candidates = [first] + list(first.pages or ()) + list(tif.pages[1:])
            for page in candidates:
                tags = page.tags
                photometric = tags.valueof(PHOTOMETRIC)
                if photometric in (CFA_PHOTOMETRIC, LINEAR_RAW_PHOTOMETRIC) and not tags.valueof(NEW_SUBFILE_TYPE, 0):
                    wanted = (WIDTH, HEIGHT, BITS, COMPRESSION, SAMPLES, SAMPLE_FORMAT, STRIP_OFFSETS,
                              ROWS_PER_STRIP, STRIP_BYTE_COUNTS, TILE_WIDTH, TILE_LENGTH, TILE_OFFSETS, TILE_BYTE_COUNTS, LINEARIZATION_TABLE, BLACK_LEVEL, WHITE_LEVEL, CFA_PATTERN,
                              PHOTOMETRIC)
                    found = {code: _numbers(tags[code]) for code in wanted if code in tags}
                    # DNG lets IFD 0 hold levels that apply to the raw SubIFD
                    for code in (BLACK_LEVEL, WHITE_LEVEL):
                        if code not in found and code in first.tags:
                            found[code] = _numbers(first.tags[code])
                    return found
    except Exception:  # noqa: BLE001 — tifffile cannot parse it: LibRaw decides and reports
        return None
    return None


def dng_problem(tags: dict, file_size: int) -> str | None:
    """Why a DNG's raw-IFD tags cannot describe a usable frame, or None.

    LibRaw tolerates absurd levels by substituting its own (a WhiteLevel of 0 becomes 65535, a
    BlackLevel above the white level becomes 0) and reads uncompressed strips without looking at
    their declared lengths; each of these would give a frame with silently wrong levels or data.
    """
    def first(code, default=None):
        return tags[code][0] if tags.get(code) else default

    width, height = int(first(WIDTH, 0)), int(first(HEIGHT, 0))
    if width <= 0 or height <= 0:
        return f"DNG raw image size is {width}×{height} px (ImageWidth×ImageLength)"
    bits = [int(b) for b in tags.get(BITS, [])]
    is_float = first(SAMPLE_FORMAT, 1) == 3
    if bits and not is_float and not all(1 <= b <= 16 for b in bits):
        return f"DNG BitsPerSample {bits[0] if len(set(bits)) == 1 else bits} is not a raw sample depth (1–16 bits)"
    white = tags.get(WHITE_LEVEL) or None  # a tag with count 0 says nothing
    black = tags.get(BLACK_LEVEL) or None
    if white is not None:
        if not all(np.isfinite(white)) or min(white) <= 0:
            return f"DNG WhiteLevel {_show(white)} DN is not a positive level"
        if bits and not is_float and LINEARIZATION_TABLE not in tags and max(white) > 2 ** max(bits) - 1:
            return (f"DNG WhiteLevel {_show(white)} DN exceeds what {max(bits)}-bit samples hold "
                    f"({2 ** max(bits) - 1} DN)")
    if black is not None:
        if not all(np.isfinite(black)) or min(black) < 0:
            return f"DNG BlackLevel {_show(black)} DN is not a non-negative level"
        if white is not None and max(black) >= min(white):
            return f"DNG BlackLevel {_show(black)} DN is not below the WhiteLevel {_show(white)} DN"
    colours = tags.get(CFA_PATTERN)
    if first(PHOTOMETRIC) == CFA_PHOTOMETRIC and colours and not all(int(c) in DNG_CFA_COLOURS for c in colours):
        return f"DNG CFAPattern {[int(c) for c in colours]} holds colour codes outside 0–6"
    offsets, counts = tags.get(STRIP_OFFSETS, []), tags.get(STRIP_BYTE_COUNTS, [])
    for kind, at, lengths in (("strip", offsets, counts),
                              ("tile", tags.get(TILE_OFFSETS, []), tags.get(TILE_BYTE_COUNTS, []))):
        for offset, count in zip(at, lengths):  # compressed or not, the data must lie inside the file
            if offset + count > file_size:
                return (f"truncated or damaged DNG: its raw data ({kind} at byte {int(offset)}, {int(count)} bytes) "
                        f"runs past the end of the {file_size}-byte file")
    tiles, tile_width, tile_length = tags.get(TILE_OFFSETS, []), int(first(TILE_WIDTH, 0)), int(first(TILE_LENGTH, 0))
    if not offsets and not tiles:
        return "DNG raw image has no data (no strips or tiles)"
    if tiles and tile_width > 0 and tile_length > 0:
        needed = -(-width // tile_width) * -(-height // tile_length)
        if len(tiles) < needed:
            return (f"damaged DNG: {len(tiles)} tile(s) of {tile_width}×{tile_length} px for a {width}×{height} px "
                    f"image that needs {needed} (image data stripped or truncated)")
    if first(COMPRESSION, 1) == 1 and offsets and len(offsets) == len(counts):
        if bits:
            row_bytes = -(-width * int(first(SAMPLES, 1)) * max(bits) // 8)
            if sum(counts) < row_bytes * height:
                return (f"DNG StripByteCounts total {int(sum(counts))} bytes, but {width}×{height} px of "
                        f"{max(bits)} bits need {row_bytes * height}")
    return None


def _show(values: list[float]) -> str:
    """One level, or the list of them when they differ."""
    shown = [int(v) if float(v).is_integer() else v for v in values]
    return str(shown[0]) if len(set(shown)) == 1 else str(shown)


def checked_dng_tags(path: str, max_pixels: int = DEFAULT_MAX_FRAME_PIXELS) -> dict | None:
    """A DNG's raw-IFD tags (:func:`dng_raw_tags`; None for a file that is not a DNG) once they passed the
    checks made before any decoder reads the file: absurd tags (:func:`dng_problem`) and a frame above
    ``max_pixels`` or the memory at hand are an InputError."""
    tags = dng_raw_tags(path)
    if tags is not None:
        problem = dng_problem(tags, os.path.getsize(path))
        if problem:
            raise InputError(path, problem)
        check_frame_size(path, int(tags[WIDTH][0]), int(tags[HEIGHT][0]), RAW_BYTES_PER_PIXEL, max_pixels)
    return tags
