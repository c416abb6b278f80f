"""A fast path for grayscale PNGs (EMVA 1288 series): the pixels OpenImageIO would return, sooner.

A machine-vision PNG series is hundreds of small frames; decoding them through libpng (OpenImageIO, Pillow)
costs more than all the statistics after it. Most of that is zlib's inflate: libdeflate (through
imagecodecs, already a dependency) inflates the same stream 2–3× faster. :func:`gray_png_pixels` takes an
8- or 16-bit grayscale PNG, not interlaced, without a transparency chunk, every chunk's CRC right, the
inflated size exactly height × (1 + row bytes). Rows stored with filter type 0 (None, as EMVA 1288
reference set 001 stores them) need nothing more; filtered rows (libpng's adaptive filters, OpenImageIO's
writer) are reconstructed by a compiled kernel where numba is installed (:mod:`ptc.ingest.png_kernels`).
Anything else — filtered rows without numba, colour, palettes, a damaged file — returns None and the
caller decodes the file with OpenImageIO as before, so errors are reported exactly as they were. The
samples equal OpenImageIO's bit for bit (tests/test_png.py): big-endian 16-bit samples in native order, no sBIT shift (OpenImageIO ignores sBIT, :mod:`ptc.ingest.image`).
"""

from __future__ import annotations

import functools
import struct
import zlib

import numpy as np

from ptc.ingest.limits import DEFAULT_MAX_FRAME_PIXELS, check_frame_size

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: Grayscale colour type of the IHDR chunk.
GRAY = 0
#: Sample dtypes by bit depth (PNG stores 16-bit samples big-endian).
SAMPLE_DTYPES = {8: np.dtype(np.uint8), 16: np.dtype(">u2")}


def gray_png_pixels(path: str, max_pixels: int = DEFAULT_MAX_FRAME_PIXELS) -> np.ndarray | None:
    """The (height, width) samples of an 8/16-bit grayscale PNG (uint8/uint16, native order), or
    None when the file is anything else (module docstring). Raises InputError, as OpenImageIO's path does,
    for a header claiming a frame above ``max_pixels`` or the memory at hand (:func:`check_frame_size`)."""
    with open(path, "rb") as handle:
        data = handle.read(len(PNG_SIGNATURE))
        if data != PNG_SIGNATURE:  # another format: not worth reading whole here
            return None
        data += handle.read()
    chunks = _chunks(data)
    if chunks is None or not chunks or chunks[0][0] != b"IHDR" or len(chunks[0][1]) != 13:
        return None
    width, height, depth, colour, compression, filtering, interlace = struct.unpack(">IIBBBBB", chunks[0][1])
    kinds = {kind for kind, _ in chunks}
    if (colour != GRAY or depth not in SAMPLE_DTYPES or (compression, filtering, interlace) != (0, 0, 0)
            or width == 0 or height == 0 or b"tRNS" in kinds
            or any(kind[0:1].isupper() and kind not in (b"IHDR", b"IDAT", b"IEND") for kind in kinds)):
        return None
    dtype = SAMPLE_DTYPES[depth]
    check_frame_size(path, width, height, dtype.itemsize, max_pixels)
    row_bytes = 1 + width * dtype.itemsize
    raw = _inflate(b"".join(body for kind, body in chunks if kind == b"IDAT"), height * row_bytes)
    if raw is None:
        return None
    rows = np.frombuffer(raw, np.uint8).reshape(height, row_bytes)
    if rows[:, 0].any():  # filtered rows: undone by the compiled kernel, else libpng's job
        unfilter = _unfilter_kernel()
        rows = rows.copy()
        if unfilter is None or not unfilter(rows, dtype.itemsize):
            return None
    samples = rows[:, 1:].view(dtype)
    return samples.astype(dtype.newbyteorder("="))  # a contiguous copy in native byte order


@functools.cache
def _unfilter_kernel():
    """:func:`ptc.ingest.png_kernels.unfilter`, or None when numba is not installed."""
    try:
        from ptc.ingest.png_kernels import unfilter
    except Exception:  # noqa: BLE001 — no numba (or a broken one): OpenImageIO decodes filtered rows
        return None
    return unfilter


def _chunks(data: bytes) -> list[tuple[bytes, memoryview]] | None:
    """The PNG's chunks up to IEND as (type, data), or None for no PNG signature, a truncated chunk, a bad CRC
    or a missing IEND."""
    if not data.startswith(PNG_SIGNATURE):
        return None
    view, at, chunks = memoryview(data), len(PNG_SIGNATURE), []
    while at + 12 <= len(data):
        length, kind = struct.unpack_from(">I4s", data, at)
        end = at + 12 + length
        if end > len(data) or zlib.crc32(view[at + 4:end - 4]) != struct.unpack_from(">I", data, end - 4)[0]:
            return None
        chunks.append((kind, view[at + 8:end - 4]))
        if kind == b"IEND":
            return chunks
        at = end
    return None


def _inflate(stream: bytes, size: int) -> bytes | None:
    """The zlib stream inflated by libdeflate (its Adler-32 checked), or None unless it holds exactly ``size`` bytes."""
    import imagecodecs

    try:
        out = imagecodecs.deflate_decode(stream, out=size)
    except Exception:  # noqa: BLE001 — any damage: OpenImageIO decodes the file and reports it
        return None
    return out if len(out) == size else None
