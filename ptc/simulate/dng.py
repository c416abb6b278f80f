"""Write simulated frames as DNG files that LibRaw (rawpy) reads back bit-exactly: uncompressed strips
(the default) or lossless-JPEG (LJ92, DNG compression 7) tiles of 256 × 256 pixels, as phones and DNG
converters write them (``compression="lj92"``; each tile one single-component LJ92 image of the tile's
samples in raster order, predictor 1, edge tiles padded by repeating the last row and column; encoded
by ``imagecodecs.ljpeg_encode``).

Bayer frames are CFA DNGs (photometric 32803) with the pattern, per-position black levels and
white level in the DNG tags. Monochrome frames are LinearRaw DNGs (photometric 34892) with one
sample per pixel, which LibRaw 0.22 also returns unchanged in ``raw_image_visible``.

ISO and exposure time are written twice: in IFD 0 (``Image ISOSpeedRatings`` / ``Image
ExposureTime`` for exifread) and in an EXIF sub-IFD (``EXIF ISOSpeedRatings`` / ``EXIF
ExposureTime``), which is where LibRaw looks for the ISO (``raw.other.iso_speed``). tifffile writes
neither an EXIF IFD nor a one-sample LinearRaw image, so both are patched into its output: the EXIF
IFD is appended and IFD 0's pointer to it filled in; the photometric tag is rewritten in place.
"""

from __future__ import annotations

import datetime as dt
import io
import os
import struct
from fractions import Fraction

import numpy as np
import tifffile

from ptc.core.atomic import write_atomically
from ptc.core.frame import FrameInfo
from ptc.core.version import __version__

CFA_PHOTOMETRIC, LINEAR_RAW_PHOTOMETRIC, MINISBLACK_PHOTOMETRIC = 32803, 34892, 1
PHOTOMETRIC_TAG, EXIF_IFD_TAG = 262, 34665
EXPOSURE_TIME_TAG, ISO_TAG, DATETIME_ORIGINAL_TAG = 33434, 34855, 36867
TIFF_ASCII, TIFF_SHORT, TIFF_RATIONAL = 2, 3, 5
DNG_VERSION = (1, 4, 0, 0)
D65_ILLUMINANT = 21
CFA_COLOUR_CODES = {"R": 0, "G": 1, "B": 2}
IDENTITY_COLOR_MATRIX = (1, 1, 0, 1, 0, 1, 0, 1, 1, 1, 0, 1, 0, 1, 0, 1, 1, 1)
#: How the raw samples may be stored: ``None`` uncompressed strips, ``"lj92"`` lossless-JPEG tiles.
COMPRESSIONS = (None, "lj92")
LJ92_COMPRESSION_TAG_VALUE = 7  # DNG/TIFF Compression: JPEG (lossless JPEG in a DNG raw IFD)
LJ92_TILE = 256  # tile side, px (a multiple of every CFA period ptc writes)


def _exif_datetime(info: FrameInfo) -> str:
    """The frame's timestamp (now if unknown) as a TIFF ``YYYY:MM:DD HH:MM:SS`` string."""
    moment = dt.datetime.fromisoformat(info.timestamp) if info.timestamp else dt.datetime.now()
    return moment.strftime("%Y:%m:%d %H:%M:%S")


def _exposure_fraction(exposure_s: float) -> Fraction:
    """Exposure time as a TIFF rational (1/125 stays 1/125)."""
    return Fraction(exposure_s).limit_denominator(1_000_000)


def _ifd0_tags(info: FrameInfo, make: str, model: str, mono: bool) -> list[tuple]:
    """tifffile ``extratags`` of IFD 0: DNG, CFA, levels, camera and capture settings."""
    exposure = _exposure_fraction(info.exposure_s)
    black = [int(v) for row in info.black_level_dn for v in row]
    rows, cols = info.period
    tags = [
        (50706, "B", 4, DNG_VERSION, True),
        (50707, "B", 4, DNG_VERSION, True),
        (50708, "s", 0, f"{make} {model}", True),
        (50713, "H", 2, (rows, cols), True),
        (50714, "I", len(black), black, True),
        (50717, "I", 1, int(info.white_level_dn), True),
        (271, "s", 0, make, True),
        (272, "s", 0, model, True),
        (EXPOSURE_TIME_TAG, "2I", 1, (exposure.numerator, exposure.denominator), True),
        (ISO_TAG, "H", 1, int(round(info.iso)), True),
        (DATETIME_ORIGINAL_TAG, "s", 0, _exif_datetime(info), True),
        ("ExifTag", "I", 1, 0, True),  # by name: tifffile filters this code; filled in later
    ]
    if not mono:
        tags += [
            (33421, "H", 2, (rows, cols), True),
            (33422, "B", rows * cols, [CFA_COLOUR_CODES[c] for c in info.cfa_pattern], True),
            (50710, "B", 3, (0, 1, 2), True),
            (50711, "H", 1, 1, True),
            (50721, "2i", 9, IDENTITY_COLOR_MATRIX, True),
            (50778, "H", 1, D65_ILLUMINANT, True),
        ]
    return tags


def _ifd0_entry_value_offset(data: bytes, tag: int) -> int:
    """Byte offset of the value field of ``tag``'s entry in IFD 0 of a little-endian TIFF."""
    (ifd,) = struct.unpack_from("<I", data, 4)
    (count,) = struct.unpack_from("<H", data, ifd)
    for entry in range(ifd + 2, ifd + 2 + 12 * count, 12):
        if struct.unpack_from("<H", data, entry)[0] == tag:
            return entry + 8
    raise ValueError(f"tag {tag} not in IFD 0")


def _ifd_bytes(entries: list[tuple[int, int, int, bytes]], start: int) -> bytes:
    """A little-endian TIFF IFD placed at ``start``: (tag, type, count, value bytes) entries."""
    data_offset = start + 2 + 12 * len(entries) + 4
    head, extra = [struct.pack("<H", len(entries))], b""
    for tag, kind, count, value in sorted(entries):
        if len(value) <= 4:
            head.append(struct.pack("<HHI", tag, kind, count) + value.ljust(4, b"\0"))
        else:
            head.append(struct.pack("<HHII", tag, kind, count, data_offset + len(extra)))
            extra += value + b"\0" * (len(value) % 2)
    return b"".join(head) + struct.pack("<I", 0) + extra


def _exif_entries(info: FrameInfo) -> list[tuple[int, int, int, bytes]]:
    """EXIF sub-IFD entries: exposure time, ISO, original date."""
    exposure = _exposure_fraction(info.exposure_s)
    when = _exif_datetime(info).encode("ascii") + b"\0"
    return [
        (EXPOSURE_TIME_TAG, TIFF_RATIONAL, 1, struct.pack("<II", exposure.numerator, exposure.denominator)),
        (ISO_TAG, TIFF_SHORT, 1, struct.pack("<H", int(round(info.iso)))),
        (DATETIME_ORIGINAL_TAG, TIFF_ASCII, len(when), when),
    ]


def lj92_tiles(pixels: np.ndarray, bits: int, tile: int = LJ92_TILE) -> list[bytes]:
    """``pixels`` (uint16, height × width) as LJ92 images of ``tile`` × ``tile`` samples of ``bits`` bits,
    in row-major tile order; the edge tiles padded by repeating the last row and column."""
    import imagecodecs  # only the LJ92 writer needs it

    height, width = pixels.shape
    padded = np.pad(pixels, ((0, -height % tile), (0, -width % tile)), mode="edge")
    return [imagecodecs.ljpeg_encode(np.ascontiguousarray(padded[top:top + tile, left:left + tile]),
                                     bitspersample=bits)
            for top in range(0, padded.shape[0], tile) for left in range(0, padded.shape[1], tile)]


def dng_bytes(pixels: np.ndarray, info: FrameInfo, compression: str | None = None) -> bytes:
    """The bytes of a DNG holding ``pixels`` (uint16, height × width) and ``info``.

    ``info`` must give the CFA pattern (Bayer or ``"mono"``), integer black levels per position,
    the white level, ISO, exposure time and ``camera`` as ``"Make Model"`` (split at the first
    space). ``compression``: one of :data:`COMPRESSIONS` (module docstring); LJ92 samples are
    ``bits_per_sample`` bits wide (else the white level's bit length).
    """
    if pixels.dtype != np.uint16 or pixels.shape != (info.height, info.width):
        raise ValueError(f"expected uint16 pixels of shape {(info.height, info.width)}, "
                         f"got {pixels.dtype} {pixels.shape}")
    if compression not in COMPRESSIONS:
        raise ValueError(f"unknown DNG compression {compression!r} (expected one of {COMPRESSIONS})")
    make, _, model = (info.camera or "ptc simulated").partition(" ")
    mono = info.cfa_pattern == "mono"
    if compression == "lj92":
        bits = max(info.bits_per_sample or 0, int(info.white_level_dn).bit_length(), int(pixels.max()).bit_length())
        layout = {"data": iter(lj92_tiles(pixels, bits)), "shape": pixels.shape, "dtype": np.uint16,
                  "tile": (LJ92_TILE, LJ92_TILE), "compression": LJ92_COMPRESSION_TAG_VALUE, "bitspersample": bits}
    else:
        layout = {"data": pixels, "compression": None}
    buffer = io.BytesIO()
    tifffile.imwrite(buffer, **layout, byteorder="<", metadata=None,
                     photometric=MINISBLACK_PHOTOMETRIC if mono else CFA_PHOTOMETRIC,
                     software=f"ptc {__version__}", datetime=_exif_datetime(info),
                     extratags=_ifd0_tags(info, make, model, mono))
    data = bytearray(buffer.getvalue())
    if mono:
        struct.pack_into("<H", data, _ifd0_entry_value_offset(data, PHOTOMETRIC_TAG), LINEAR_RAW_PHOTOMETRIC)
    data += b"\0" * (len(data) % 2)
    exif_start = len(data)
    data += _ifd_bytes(_exif_entries(info), exif_start)
    struct.pack_into("<I", data, _ifd0_entry_value_offset(data, EXIF_IFD_TAG), exif_start)
    return bytes(data)


def write_dng(path: str | os.PathLike, pixels: np.ndarray, info: FrameInfo, force: bool = False,
              compression: str | None = None) -> None:
    """Write ``pixels`` and ``info`` as a DNG at ``path`` (``compression``: :func:`dng_bytes`), atomically
    (temporary file + rename).

    Raises
    ------
    InputError : ``path`` exists and ``force`` is false, or the folder is not writable.
    """
    write_atomically(path, dng_bytes(pixels, info, compression), force)
