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
import threading

import numpy as np

from ptc.core.numba_cache import call_cached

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
        ROWS_PER_STRIP,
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


#: The ``inputs.findings`` code of a frame whose LJ92 streams are not intact (:mod:`ptc.core.findings`).
FINDING = "stream_inconsistent"


class StreamInconsistent(OSError):
    """A frame's LJ92 streams are not intact: ``reason`` says where and how (:func:`stream_problem`)."""

    def __init__(self, path: str, reason: str):
        super().__init__(f"{path}: {reason}")
        self.path, self.reason = path, reason

    def finding(self):
        """The ``inputs.findings`` entry: the file, the reason and the decoder that read the frame instead."""
        from ptc.core.findings import Finding

        return Finding(FINDING, f"{self.path}: {self.reason}; decoded by LibRaw (the reference) instead of flashraw",
                       {"path": self.path, "reason": self.reason, "decoder": "libraw"})


def check_available() -> bool:
    """Whether the compiled walk can be loaded (numba is installed), without importing it."""
    import importlib.util

    return importlib.util.find_spec("numba") is not None


def check_stream(path: str) -> None:
    """Raise :class:`StreamInconsistent` unless the LJ92 streams of the DNG ``path`` are intact; LookupError
    when the compiled walk is not available (numba not installed or broken): the file cannot be checked."""
    problem = stream_problem(path)
    if problem is not None:
        raise StreamInconsistent(path, problem)


def check_decoded_range(path: str, pixels: np.ndarray, bits: int) -> None:
    """Raise :class:`StreamInconsistent` when the values decoded from ``bits``-bit LJ92 samples exceed
    2**bits − 1 DN: an intact stream decodes to the samples it was made of, and a changed extra bit that
    leaves the stream well formed (which :func:`stream_problem` cannot see) may push them out of range."""
    top = int(pixels.max()) if pixels.size else 0
    if bits < 16 and top > (1 << bits) - 1:
        raise StreamInconsistent(path, f"its LJ92 data decode to values up to {top} DN, above what {bits}-bit "
                                       f"samples hold ({(1 << bits) - 1} DN): a coded difference is damaged")


def stream_problem(path: str, tags: dict | None = None) -> str | None:
    """Why the LJ92 tiles (or strips) of the DNG ``path`` are not intact streams (one line: tile, byte offset,
    what), or None when every one is; ``tags``: its raw-IFD tags when already read. Raises LookupError when
    the compiled walk is not available (numba not installed)."""
    from ptc.ingest.dng_tags import dng_raw_tags

    walk = walk_kernel()
    if walk is None:
        raise LookupError(f"{path}: no LJ92 stream check (numba is not installed)")
    geometry = tile_geometry(tags if tags is not None else dng_raw_tags(path) or {})
    if geometry is None:
        return "its DNG tags do not describe lossless-JPEG tiles or strips (Compression, BitsPerSample, offsets)"
    offsets, counts, rows, width_samples, bits = geometry
    out = np.zeros(len(OUT_FIELDS), np.int64)
    with open(path, "rb") as handle:
        try:
            mapped = mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ)
        except (OSError, ValueError):  # a file that cannot be mapped (a pipe's filesystem, empty): read it
            call_cached(walk, np.frombuffer(handle.read(), np.uint8), offsets, counts, rows, width_samples, bits, out)
        else:
            with mapped:
                data = np.frombuffer(mapped, np.uint8)
                try:
                    call_cached(walk, data, offsets, counts, rows, width_samples, bits, out)
                finally:
                    del data  # the map cannot close while a view of it lives
    return reason(out) if out[0] != INTACT else None


def wait_until_loaded() -> bool:
    """Load the compiled walk for the argument types :func:`stream_problem` passes (compiling it into numba's
    cache when it is not there: a fresh checkout, ~10 s); whether it is available (benchmarks, tests)."""
    walk = walk_kernel()
    if walk is None:
        return False
    empty = np.zeros(0, np.int64)
    call_cached(walk, np.frombuffer(b"", np.uint8), empty, empty, empty, 1, 16, np.zeros(len(OUT_FIELDS), np.int64))
    return True


#: The background load of the compiled walk (:func:`start_loading`), once started.
_loader: threading.Thread | None = None
_loader_lock = threading.Lock()


def start_loading() -> None:
    """Begin loading the compiled walk (:func:`wait_until_loaded`) in a background thread, once per process: a
    burst's first frames then decode while it loads (~0.2–0.4 s of CPU holding the GIL from numba's cache)."""
    global _loader
    with _loader_lock:
        if _loader is None:
            _loader = threading.Thread(target=_load_quietly, name="ptc-lj92-walk", daemon=True)
            _loader.start()


def _load_quietly() -> None:
    """:func:`wait_until_loaded`; a failure is left to the first check, which meets and reports it."""
    try:
        wait_until_loaded()
    except Exception:  # noqa: BLE001 — the check itself raises it where it matters
        pass


@functools.cache
def walk_kernel():
    """:func:`ptc.ingest.lj92_kernels.walk_streams`, or None when numba is not installed."""
    try:
        from ptc.ingest.lj92_kernels import walk_streams
    except Exception:  # noqa: BLE001 — no numba (or a broken one): no check, LJ92 is not a proven class
        return None
    return walk_streams


def python_walk(data: bytes, offsets, counts, rows, width_samples: int, precision: int) -> tuple[int, ...]:
    """The outcome (:data:`OUT_FIELDS`) of the compiled walk, :func:`ptc.ingest.lj92_kernels.walk_streams`,
    computed bit by bit in Python: its twin, written apart from it (tests hold them equal). Slow: for tests."""
    for tile, (start, count, height) in enumerate(zip(offsets, counts, rows)):
        end = min(int(start) + int(count), len(data))
        problem = _tile_problem(data, int(start), end, int(height), width_samples, precision, tile)
        if problem is not None:
            return problem
    return (INTACT, 0, 0, 0, 0, 0)


class _Problem(Exception):
    """A tile's first problem, as the tuple :func:`python_walk` returns."""


def _tile_problem(data: bytes, start: int, end: int, height: int, width_samples: int, precision: int,
                  tile: int) -> tuple[int, ...] | None:
    """The first problem of one tile's stream, or None."""
    def fail(status, offset, sample=0, a=0, b=0):
        raise _Problem((status, tile, offset, sample, a, b))

    try:
        scan = _twin_header(data, start, end, height, width_samples, precision, fail)
        _twin_data(data, end, *scan, fail)
    except _Problem as found:
        return found.args[0]
    return None


def _twin_header(data: bytes, start: int, end: int, height: int, width_samples: int, precision: int, fail):
    """(first byte of the coded data, MCUs, the Huffman code of each scan component, restart interval)."""
    if end - start < 2 or data[start:start + 2] != b"\xff\xd8":
        fail(NO_SOI, start)
    p, frame, restart, tables = start + 2, None, 0, {}
    while True:
        while p + 1 < end and data[p] == 0xFF and data[p + 1] == 0xFF:
            p += 1
        if p + 3 >= end:
            fail(SEGMENT, p)
        marker = data[p + 1]
        if data[p] != 0xFF:
            fail(BAD_MARKER, p, a=data[p])
        length = int.from_bytes(data[p + 2:p + 4], "big")
        body, following = data[p + 4:p + 2 + length], p + 2 + length
        if length < 2 or following > end:
            fail(SEGMENT, p, a=marker, b=length)
        if marker == 0xC3:
            if frame is not None or length < 8:
                fail(BAD_SOF, p)
            bits, rows, width, components = body[0], int.from_bytes(body[1:3], "big"), \
                int.from_bytes(body[3:5], "big"), body[5]
            if not 1 <= components <= 4 or length != 8 + 3 * components or bits != precision \
                    or any(body[8 + 3 * c] for c in range(components)):
                fail(BAD_SOF, p, a=bits, b=components)
            if width * components != width_samples or rows != height:
                fail(SOF_MISMATCH, p, a=width * components, b=rows)
            frame = (width * rows, components)
        elif marker == 0xC4:
            q = 0
            while q < len(body):
                kind, table = body[q] >> 4, body[q] & 0x0F
                lengths = body[q + 1:q + 17]
                codes = _twin_codes(lengths, body[q + 17:q + 17 + sum(lengths)])
                if kind > 1 or table > 3 or q + 17 > len(body) or q + 17 + sum(lengths) > len(body) or codes is None:
                    fail(BAD_DHT, p)
                tables[table] = codes
                q += 17 + sum(lengths)
        elif marker == 0xDD:
            if length != 4:
                fail(SEGMENT, p, a=marker, b=length)
            restart = int.from_bytes(body[0:2], "big")
        elif marker == 0xDA:
            ns = body[0] if length > 2 else 0
            components = frame[1] if frame else 0
            if not components or ns != components or length != 6 + 2 * ns:
                fail(BAD_SOS, p, a=ns, b=components)
            chosen = [body[2 + 2 * c] >> 4 for c in range(ns)]
            if any(t not in tables for t in chosen) or not 1 <= body[1 + 2 * ns] <= 7 \
                    or body[3 + 2 * ns] & 0x0F >= precision:
                fail(BAD_SOS, p, a=ns, b=components)
            return following, frame[0], [tables[t] for t in chosen], restart
        elif 0xC0 <= marker <= 0xCF and marker not in (0xC8, 0xCC):
            fail(NOT_LOSSLESS, p, a=marker)
        elif not (0xE0 <= marker <= 0xEF or marker == 0xFE):
            fail(BAD_MARKER, p, a=marker)
        p = following


def _twin_codes(lengths: bytes, values: bytes) -> dict | None:
    """A Huffman table as {(code length, code): SSSS} (T.81 Annex C), or None when it is over-full or holds a
    value above 16."""
    if len(lengths) < 16:
        return None
    codes, code, k = {}, 0, 0
    for length in range(1, 17):
        for _ in range(lengths[length - 1]):
            if k >= len(values) or values[k] > 16:
                return None
            codes[(length, code)] = values[k]
            code, k = code + 1, k + 1
        if code > 1 << length:
            return None
        code <<= 1
    return codes


class _TwinBits:
    """The coded data from byte ``at``, one bit at a time (0xFF 0x00 is one 0xFF byte); past a marker or the
    data's end, zero bits, counted in ``fake``."""

    def __init__(self, data: bytes, at: int, end: int):
        self.data, self.at, self.end = data, at, end
        self.byte, self.left, self.offset, self.stop, self.fake = 0, 0, at, None, 0

    def _next_byte(self) -> tuple[int, int] | None:
        """(the next data byte, its offset), or None at a marker or the end (``at`` stays there)."""
        at, data = self.at, self.data
        if at >= self.end or (data[at] == 0xFF and not (at + 1 < self.end and data[at + 1] == 0)):
            return None
        return data[at], at

    def next_offset(self) -> int:
        """The offset of the byte holding the next bit (the marker or end when it is past the data)."""
        if self.left:
            return self.offset
        following = self._next_byte()
        return following[1] if following else self.at

    def bit(self) -> int:
        if not self.left:
            following = self._next_byte()
            if following is None:
                self.fake += 1
                return 0
            self.byte, self.offset = following
            self.at += 2 if self.byte == 0xFF else 1
            self.left = 8
        self.left -= 1
        return (self.byte >> self.left) & 1


def _twin_data(data: bytes, end: int, at: int, mcus: int, tables: list, restart: int, fail) -> None:
    """Walk the coded data (:func:`_twin_header`'s scan), restart intervals included."""
    bits, sample = _TwinBits(data, at, end), 0
    for mcu in range(mcus):
        for codes in tables:
            where, fake, code = bits.next_offset(), bits.fake, 0
            for length in range(1, 17):
                code = 2 * code + bits.bit()
                if (length, code) in codes:
                    break
            else:
                fail(INVALID_CODE, where, sample)
            extra = codes[(length, code)]
            for _ in range(extra if extra < 16 else 0):
                bits.bit()
            if bits.fake > fake:
                fail(DATA_END, where, sample)
            sample += 1
        last = mcu + 1 == mcus
        if last or (restart and (mcu + 1) % restart == 0):
            expected = 0xD9 if last else 0xD0 + ((mcu + 1) // restart - 1) % 8
            _twin_marker(bits, data, end, sample, last, expected, fail)
            bits = _TwinBits(data, bits.at + 2, end) if not last else bits


def _twin_marker(bits: _TwinBits, data: bytes, end: int, sample: int, last: bool, expected: int, fail) -> None:
    """Check what follows a scan's (or restart interval's) last sample; leaves ``bits.at`` on the marker."""
    rest = [(bits.byte >> i) & 1 for i in range(bits.left)]
    if len(set(rest)) > 1:
        fail(PADDING, bits.offset, sample)
    if bits._next_byte() is not None:
        fail(TRAILING_DATA if last else BAD_RESTART, bits.at, sample, 0 if last else expected)
    q = bits.at
    while q + 1 < end and data[q] == 0xFF and data[q + 1] == 0xFF:
        q += 1
    if q + 1 >= end or data[q + 1] != expected:
        fail(NO_EOI if last else BAD_RESTART, q, sample, 0 if last else expected)
    if last and end - (q + 2) > EOI_SLACK_BYTES:
        fail(EOI_EARLY, q, sample, end - q - 2)
    bits.at = q
