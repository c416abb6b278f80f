"""An exact integrity check of a DNG's lossless-JPEG (LJ92) tiles, without decoding a pixel.

flashraw 0.3.1's strict corruption policy misses damage inside a tile's entropy-coded data (it decodes
such a tile to wrong pixels without a warning; docs/decoders.md). LJ92 has no checksum, but its
structure is tight: a tile's Huffman codes must be valid, hold exactly the tile's height × width ×
components samples, put the restart markers where the restart interval says, and end — after the 1-bits
padding the last byte, 0xFF fill bytes and EOI — at the tile's byte count. Damage that changes how the
codes are cut (a changed code, a lost or an extra byte, a broken stuffing or marker) breaks that; a
changed bit of a sample's extra bits does not (it changes that one difference and nothing else, as it
would in LibRaw, which has no way to see it either).

:func:`stream_problem` reads the tile offsets and byte counts from the DNG tags (tifffile,
:func:`ptc.ingest.dng_tags.dng_raw_tags`, not flashraw's own parse), maps the file and walks every tile
with the compiled kernel :func:`ptc.ingest.lj92_kernels.walk_streams` (the GIL released); it returns None
for an intact file and a one-line reason (tile, byte offset) otherwise. :func:`python_walk` is the kernel's
pure-python twin (tested equal on intact and damaged tiles): bit by bit, the Huffman codes from a
dictionary built by T.81 Annex C.
"""

from __future__ import annotations

import functools
import mmap

import numpy as np

#: Outcomes of a walk (``out[0]``; :func:`reason` words them).
INTACT, NO_SOI, BAD_MARKER, SEGMENT, NOT_LOSSLESS, BAD_SOF, SOF_MISMATCH, BAD_DHT, BAD_SOS = range(9)
INVALID_CODE, DATA_END, BAD_RESTART, PADDING, TRAILING_DATA, NO_EOI, EOI_EARLY = range(9, 16)
#: What a walk writes to its ``out`` array (int64): the outcome, the tile index, the file offset of the
#: problem (bytes), the sample (index in the tile's scan) at which it was found, and two details.
OUT_FIELDS = ("status", "tile", "offset", "sample", "a", "b")
#: Bytes a tile may hold after its EOI marker (writers may pad a tile to an even or word-aligned length);
#: a format rule, not a tolerance: more is a tile whose stream ends early.
EOI_SLACK_BYTES = 3
#: The DNG Compression tag's value for lossless JPEG.
LJ92_COMPRESSION = 7
#: TIFF RowsPerStrip (strips of an LJ92 DNG are as tall as it says, the last one what is left).
ROWS_PER_STRIP = 278


def reason(out) -> str:
    """One line saying what ``out`` (a walk's :data:`OUT_FIELDS`) found."""
    status, tile, offset, sample, a, b = (int(v) for v in out)
    where = f"LJ92 tile {tile} (byte {offset})"
    return where + ": " + {
        NO_SOI: "does not start with a JPEG SOI marker",
        BAD_MARKER: f"holds 0x{a:02X} where a JPEG marker must be",
        SEGMENT: f"a marker segment (0x{a:02X}, length {b}) is cut off or malformed",
        NOT_LOSSLESS: f"its frame is not lossless JPEG (SOF marker 0x{a:02X}, not SOF3)",
        BAD_SOF: f"its SOF3 header is malformed (precision {a} bits, {b} components; DNG BitsPerSample differs "
                 "or a field is out of range)",
        SOF_MISMATCH: f"its SOF3 size ({a} samples × {b} rows) is not the tile's",
        BAD_DHT: "its Huffman table (DHT) is malformed",
        BAD_SOS: f"its SOS header is malformed or names an undefined table ({a} components, SOF3 {b})",
        INVALID_CODE: f"sample {sample}: not a code of its Huffman table",
        DATA_END: f"the coded data end at sample {sample}",
        BAD_RESTART: f"no restart marker RST{max(a - 0xD0, 0)} after sample {sample}",
        PADDING: f"the bits after sample {sample} are not the 1-bits that pad a byte",
        TRAILING_DATA: f"coded data continue after the last sample ({sample})",
        NO_EOI: "no EOI marker after the last sample",
        EOI_EARLY: f"its EOI marker is followed by {a} more bytes of the tile",
    }.get(status, f"walk outcome {status}")


def tile_geometry(tags: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int] | None:
    """(offsets, byte counts, rows of each tile, samples per tile row, BitsPerSample) of an LJ92 DNG's
    raw IFD (``tags``: :func:`ptc.ingest.dng_tags.dng_raw_tags`), or None when it is not LJ92-compressed
    tiles or strips."""
    from ptc.ingest.dng_tags import (
        BITS,
        COMPRESSION,
        HEIGHT,
        SAMPLES,
        STRIP_BYTE_COUNTS,
        STRIP_OFFSETS,
        TILE_BYTE_COUNTS,
        TILE_LENGTH,
        TILE_OFFSETS,
        TILE_WIDTH,
        WIDTH,
    )

    def first(code, default=0):
        return int(tags[code][0]) if tags.get(code) else default

    bits = {int(b) for b in tags.get(BITS, [])}
    if first(COMPRESSION) != LJ92_COMPRESSION or len(bits) != 1:
        return None
    samples, height = first(SAMPLES, 1), first(HEIGHT)
    if TILE_OFFSETS in tags:
        offsets, counts = tags[TILE_OFFSETS], tags.get(TILE_BYTE_COUNTS, [])
        rows = [first(TILE_LENGTH)] * len(offsets)
        width = first(TILE_WIDTH)
    else:
        offsets, counts = tags.get(STRIP_OFFSETS, []), tags.get(STRIP_BYTE_COUNTS, [])
        step = first(ROWS_PER_STRIP, height) or height
        rows = [max(min(step, height - i * step), 0) for i in range(len(offsets))]
        width = first(WIDTH)
    if not offsets or len(counts) != len(offsets):
        return None
    as_int = functools.partial(np.array, dtype=np.int64)
    return as_int(offsets), as_int(counts), as_int(rows), width * samples, bits.pop()


def stream_problem(path: str, tags: dict | None = None) -> str | None:
    """Why the LJ92 tiles of the DNG ``path`` are not intact streams (one line: tile, byte offset, what),
    or None when every tile is; ``tags``: its raw-IFD tags when already read. Raises LookupError when the
    file is not an LJ92 DNG, or the compiled kernel is not available (numba not installed)."""
    from ptc.ingest.dng_tags import dng_raw_tags

    walk = walk_kernel()
    geometry = tile_geometry(tags if tags is not None else dng_raw_tags(path) or {})
    if walk is None or geometry is None:
        raise LookupError(f"{path}: no LJ92 tile check ({'not an LJ92 DNG' if walk else 'numba not installed'})")
    offsets, counts, rows, width_samples, bits = geometry
    out = np.zeros(len(OUT_FIELDS), np.int64)
    with open(path, "rb") as handle, mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ) as mapped:
        data = np.frombuffer(mapped, np.uint8)
        try:
            walk(data, offsets, counts, rows, width_samples, bits, out)
        finally:
            del data  # the map cannot close while a view of it lives
    return reason(out) if out[0] != INTACT else None


@functools.cache
def walk_kernel():
    """:func:`ptc.ingest.lj92_kernels.walk_streams`, or None when numba is not installed."""
    try:
        from ptc.ingest.lj92_kernels import walk_streams
    except Exception:  # noqa: BLE001 — no numba (or a broken one): no check, LJ92 is not a proven class
        return None
    return walk_streams
