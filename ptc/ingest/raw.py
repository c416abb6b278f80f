"""Camera raws (every format LibRaw reads, DNG included) via rawpy.

Reader interface (see :mod:`ptc.ingest`): :func:`opened`, :func:`describe`, :func:`pixels`.
Pixels are LibRaw's ``raw_image_visible``: the undemosaiced sensor values without the masked
margins. LibRaw settles black and white levels only while unpacking, so :func:`opened` unpacks
even when only the metadata is wanted. ``bits_per_sample`` is the bit length of the white level
(LibRaw does not report the ADC depth; 15000 gives 14, 4095 gives 12). Every :func:`opened` makes
its own ``RawPy`` object, never shared, so frames can be decoded from a thread pool (rawpy
releases the GIL while decoding).
"""

from __future__ import annotations

import logging
import os
from contextlib import contextmanager
from datetime import datetime

import numpy as np
import rawpy

from ptc.core.errors import InputError
from ptc.core.frame import BAYER_PATTERNS, FrameInfo, bayer_layout, mono_layout
from ptc.ingest.limits import DEFAULT_MAX_FRAME_PIXELS, check_frame_size
from ptc.ingest.metadata import exif_settings, known_positive, one_line

# tifffile logs a WARNING for every odd tag of a damaged file; with no handler configured Python
# would print it on stderr next to ptc's one-line message. What matters is reported by dng_problem.
logging.getLogger("tifffile").addHandler(logging.NullHandler())

#: Bytes per pixel LibRaw holds for a CFA raw (16-bit samples).
RAW_BYTES_PER_PIXEL = 2
#: Order in which non-Bayer CFA colours are numbered as channels.
COLOUR_ORDER = "RGBCMYEW"


#: What each LibRaw failure means for the user; others are reported with LibRaw's own text.
LIBRAW_REASONS = {
    rawpy.LibRawFileUnsupportedError: "not a raw format LibRaw can decode",
    rawpy.LibRawIOError: "LibRaw cannot decode it: the raw data is truncated or missing",
    rawpy.LibRawDataError: "LibRaw cannot decode it: the raw data is corrupt or in an unsupported variant",
    rawpy.LibRawTooBigError: "LibRaw cannot decode it: its header gives an implausible image size",
}


def libraw_reason(err: Exception) -> str:
    """A short reason for a LibRaw failure, ending with LibRaw's own text."""
    message = err.args[0] if err.args else type(err).__name__
    text = message.decode("utf-8", "replace") if isinstance(message, bytes) else str(message)
    return one_line(f"{LIBRAW_REASONS.get(type(err), 'LibRaw cannot decode it')} (LibRaw: {text})")


#: TIFF/DNG tags read by :func:`dng_raw_tags`.
DNG_VERSION, NEW_SUBFILE_TYPE, PHOTOMETRIC, CFA_PATTERN = 50706, 254, 262, 33422
WIDTH, HEIGHT, BITS, COMPRESSION, SAMPLES, SAMPLE_FORMAT = 256, 257, 258, 259, 277, 339
STRIP_OFFSETS, STRIP_BYTE_COUNTS, LINEARIZATION_TABLE = 273, 279, 50712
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
                              STRIP_BYTE_COUNTS, TILE_WIDTH, TILE_LENGTH, TILE_OFFSETS, TILE_BYTE_COUNTS, LINEARIZATION_TABLE, BLACK_LEVEL, WHITE_LEVEL, CFA_PATTERN,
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


@contextmanager
def opened(path: str, max_pixels: int = DEFAULT_MAX_FRAME_PIXELS):
    """Yield an open, unpacked RawPy for ``path``; absurd DNG tags and LibRaw failures become InputError,
    and so does a frame above ``max_pixels`` or the memory at hand (checked before LibRaw unpacks it)."""
    tags = checked_dng_tags(path, max_pixels)
    try:
        with rawpy.imread(path) as raw:
            check_frame_size(path, raw.sizes.raw_width, raw.sizes.raw_height, RAW_BYTES_PER_PIXEL, max_pixels)
            raw.unpack()
            if raw.raw_type != rawpy.RawType.Flat:
                raise InputError(path, "LibRaw decodes it as full-colour data (Foveon, sRAW or linear DNG), "
                                       "not a CFA mosaic")
            if tags is not None and tags.get(PHOTOMETRIC, [0])[0] == CFA_PHOTOMETRIC and raw.raw_pattern is None:
                raise InputError(path, "DNG says CFA mosaic but LibRaw finds no usable colour pattern in it")
            yield raw
    except rawpy.LibRawError as err:
        raise InputError(path, libraw_reason(err)) from None
    except NotImplementedError as err:  # rawpy: a CFA layout it has no pattern for
        raise InputError(path, one_line(f"unsupported CFA layout ({err})")) from None


def cfa_tile(raw: rawpy.RawPy) -> np.ndarray:
    """Return the colour indices of one CFA period as it lies on the visible area's (0, 0).

    Equal to ``raw.raw_colors_visible[:n, :n]`` (which can differ from ``raw_pattern`` when the
    margins are odd) without building the full-frame colour map.
    """
    period = raw.raw_pattern.shape[0]
    top, left = raw.sizes.top_margin, raw.sizes.left_margin
    return np.array([[raw.raw_color(top + y, left + x) for x in range(period)] for y in range(period)])


def cfa_layout(tile: np.ndarray, color_desc: str):
    """Return ``(cfa_pattern, cfa_channels, channel_names)`` for a tile of LibRaw colour indices.

    ``color_desc`` is LibRaw's colour letters per index (e.g. ``"RGBG"``: index 3 is the second
    green); the layout is :func:`letters_layout` of the tile's letters.
    """
    letters = "" if tile.size == 1 else "".join(color_desc[index] for index in tile.flat)
    return letters_layout(letters, tile.shape[1])


def letters_layout(letters: str, period_width: int):
    """Return ``(cfa_pattern, cfa_channels, channel_names)`` for one CFA period's colour letters, row by
    row (``period_width`` letters a row; one letter: monochrome). A 2×2 Bayer tile gets channels
    R/Gr/Gb/B; any other CFA (X-Trans 6×6, CMYG, …) keeps its own period with one channel per colour
    letter (R, G, B, …)."""
    if len(letters) <= 1:
        return ("mono", *mono_layout())
    if letters in BAYER_PATTERNS:
        return (letters, *bayer_layout(letters))
    names = tuple(sorted(set(letters), key=COLOUR_ORDER.find))
    rows = [letters[start:start + period_width] for start in range(0, len(letters), period_width)]
    return letters, tuple(tuple(names.index(letter) for letter in row) for row in rows), names


def black_per_position(tile: np.ndarray, black_per_colour: list[int]) -> tuple[tuple[float, ...], ...]:
    """Return the black level (DN) of each tile position.

    LibRaw's ``black_level_per_channel`` is indexed by *colour index* (the values in ``tile``), not
    by position in the 2×2 tile; a monochrome tile (index beyond the list) uses the first entry.
    """
    lookup = np.asarray(black_per_colour, dtype=np.float64)
    return tuple(tuple(float(lookup[i] if i < lookup.size else lookup[0]) for i in row) for row in tile)


def _libraw_timestamp(value: datetime) -> str | None:
    """LibRaw's capture time as ISO 8601, or None for its 'unknown' (the Unix epoch)."""
    return value.isoformat() if value.timestamp() > 86400 else None


#: The capture settings a raw's FrameInfo takes from EXIF, else from the decoder.
SETTINGS = ("iso", "exposure_s", "timestamp", "camera")


def _settings(raw: rawpy.RawPy, path: str) -> tuple[dict, tuple[str, ...]]:
    """Capture settings: EXIF first (a present-but-zero tag means unknown), then LibRaw's values."""
    exif = exif_settings(path)
    other = raw.other
    libraw = {"iso": known_positive(other.iso_speed), "exposure_s": known_positive(other.shutter_speed),
              "timestamp": _libraw_timestamp(other.timestamp), "camera": None}
    settings = {key: exif.get(key, libraw[key]) for key in SETTINGS}
    from_libraw = [key for key in SETTINGS if key not in exif and settings[key] is not None]
    notes = (f"{', '.join(from_libraw)} from LibRaw (no EXIF tag)",) if from_libraw else ()
    return settings, notes


def describe(raw: rawpy.RawPy, path: str) -> FrameInfo:
    """Return the FrameInfo of an unpacked raw."""
    tile = cfa_tile(raw)
    settings, notes = _settings(raw, path)
    return raw_frame_info(path, (raw.sizes.width, raw.sizes.height),
                          cfa_layout(tile, raw.color_desc.decode("ascii", "replace")),
                          black_per_position(tile, raw.black_level_per_channel), int(raw.white_level),
                          settings, notes)


def raw_frame_info(path: str, size: tuple[int, int], layout: tuple, black_dn: tuple[tuple[float, ...], ...],
                   white_dn: int, settings: dict, notes: tuple[str, ...] = ()) -> FrameInfo:
    """The FrameInfo of a camera raw: ``size`` (width, height) of the visible area in pixels, ``layout``
    (:func:`letters_layout`), black level per CFA position and white level in DN, ``settings`` (every key
    of :data:`SETTINGS`). ``bits_per_sample`` is the white level's bit length (module docstring)."""
    cfa_pattern, channels, names = layout
    return FrameInfo(
        path=str(path), format="raw", width=size[0], height=size[1],
        cfa_pattern=cfa_pattern, cfa_channels=channels, channel_names=names, black_level_dn=black_dn,
        white_level_dn=float(white_dn), bits_per_sample=white_dn.bit_length() or None, notes=notes, **settings,
    )


def pixels(raw: rawpy.RawPy, info: FrameInfo) -> np.ndarray:
    """Return a copy of the visible raw pixels (uint16, no margins), usable after ``raw`` is closed."""
    return np.array(raw.raw_image_visible, dtype=np.uint16, copy=True)
