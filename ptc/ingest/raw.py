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

from contextlib import contextmanager
from datetime import datetime

import numpy as np
import rawpy

from ptc.core.errors import InputError
from ptc.core.frame import FrameInfo, FrameSize
from ptc.ingest.dng_tags import CFA_PHOTOMETRIC, PHOTOMETRIC, RAW_BYTES_PER_PIXEL, checked_dng_tags
from ptc.ingest.limits import DEFAULT_MAX_FRAME_PIXELS, check_frame_size
from ptc.ingest.metadata import exif_settings, known_positive, one_line
from ptc.ingest.raw_info import SETTINGS, letters_layout, raw_frame_info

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


#: The dtype of the decoded pixels (LibRaw's ``raw_image_visible``).
PIXEL_DTYPE = np.uint16


@contextmanager
def opened(path: str, max_pixels: int = DEFAULT_MAX_FRAME_PIXELS):
    """Yield an open, unpacked RawPy for ``path``; absurd DNG tags and LibRaw failures become InputError,
    and so does a frame above ``max_pixels`` or the memory at hand (checked before LibRaw unpacks it)."""
    tags = checked_dng_tags(path, max_pixels)
    with libraw_errors(path), rawpy.imread(path) as raw:
        check_frame_size(path, raw.sizes.raw_width, raw.sizes.raw_height, RAW_BYTES_PER_PIXEL, max_pixels)
        raw.unpack()
        if raw.raw_type != rawpy.RawType.Flat:
            raise InputError(path, "LibRaw decodes it as full-colour data (Foveon, sRAW or linear DNG), "
                                   "not a CFA mosaic")
        if tags is not None and tags.get(PHOTOMETRIC, [0])[0] == CFA_PHOTOMETRIC and raw.raw_pattern is None:
            raise InputError(path, "DNG says CFA mosaic but LibRaw finds no usable colour pattern in it")
        yield raw


def header_size(path: str, max_pixels: int = DEFAULT_MAX_FRAME_PIXELS) -> FrameSize:
    """The visible frame size as LibRaw reads it from the header, nothing unpacked: milliseconds, where
    :func:`opened` (the unpack that settles the levels) decodes the whole frame. Refuses what
    :func:`opened` refuses before unpacking."""
    checked_dng_tags(path, max_pixels)
    with libraw_errors(path), rawpy.imread(path) as raw:
        check_frame_size(path, raw.sizes.raw_width, raw.sizes.raw_height, RAW_BYTES_PER_PIXEL, max_pixels)
        return FrameSize(int(raw.sizes.width), int(raw.sizes.height), np.dtype(PIXEL_DTYPE).itemsize)


@contextmanager
def libraw_errors(path: str):
    """Turn LibRaw's failures inside the block into InputError naming ``path``."""
    try:
        yield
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


def pixels(raw: rawpy.RawPy, info: FrameInfo) -> np.ndarray:
    """Return a copy of the visible raw pixels (uint16, no margins), usable after ``raw`` is closed."""
    return np.array(raw.raw_image_visible, dtype=PIXEL_DTYPE, copy=True)
