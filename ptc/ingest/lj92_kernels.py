"""The compiled (numba) walk of lossless-JPEG (LJ92, ITU T.81 process 14) tile streams for
:mod:`ptc.ingest.lj92_check`; importing this module imports numba.

:func:`walk_streams` checks, for every tile (or strip) of a DNG, that its stream is what an intact one
is: SOI, the marker segments (SOF3, DHT, DRI; APPn and COM skipped), SOS, then Huffman-coded data
holding exactly the samples the tile needs, with the restart markers where the restart interval puts
them, and after the last sample only the bits padding its byte, 0xFF fill bytes and EOI, at the end of
the tile's byte count. No pixel is reconstructed: per sample the Huffman code gives SSSS, and SSSS extra
bits are skipped (SSSS = 16 has none, as in DNG). Codes are looked up :data:`FAST_BITS` bits at a time (a
table per DHT), longer ones by the canonical code limits of T.81 Annex F.2.2.3.

Two walks of the coded data give the same verdict (intact or not) on every stream:

* :func:`_walk_exact`, one tile at a time, finds the first problem and where it is (``out``,
  :data:`ptc.ingest.lj92_check.OUT_FIELDS`); :func:`ptc.ingest.lj92_check.python_walk`, bit by bit, is
  its pure-python twin, tested equal.
* :func:`_walk_group` walks up to :data:`GROUP` tiles side by side (their dependency chains overlap in the
  CPU; spare lanes walk the first tile again): each tile's coded data unstuffed into a scratch, then per
  lane only a bit position, one 8-byte load giving two samples' lookups (:func:`_two`). It only says which
  tiles are intact; a tile it finds damaged is walked again by :func:`_walk_exact` for the reason. It takes
  the tiles without a restart interval whose scan components share one Huffman table (the DNGs of ``ptc
  simulate`` and most writers); others go to :func:`_walk_exact` alone.
"""

from __future__ import annotations

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from ptc.ingest.lj92_check import (
    BAD_DHT,
    BAD_MARKER,
    BAD_RESTART,
    BAD_SOF,
    BAD_SOS,
    DATA_END,
    EOI_EARLY,
    EOI_SLACK_BYTES,
    INTACT,
    INVALID_CODE,
    NO_EOI,
    NO_SOI,
    NOT_LOSSLESS,
    PADDING,
    SEGMENT,
    SOF_MISMATCH,
    TRAILING_DATA,
)

#: Bits of a code looked up at once (longer codes: :func:`_long_code`).
FAST_BITS = 12
#: Tiles walked side by side by :func:`_walk_group`, the lanes of :func:`_lanes` (eight bit positions and two
#: base pointers fit the x86-64 registers).
GROUP = 8
#: The most coded bytes, and samples, a tile (or strip) may have to be walked in a group (its lane of the
#: scratch, and 4 bytes a sample after the last lane); a larger one (or tags saying so) is walked by
#: :func:`_walk_exact` alone, which needs no scratch.
MAX_LANE_BYTES = 1 << 22
#: Entries of one lookup table (:data:`FAST_BITS` bits).
TABLE_SIZE = 1 << FAST_BITS
#: Huffman table slots (T.81: table ids 0–3) per stream of a group.
TABLES = 4
LOW_BYTES = np.uint64(0x0101010101010101)
HIGH_BITS = np.uint64(0x8080808080808080)


@intrinsic
def load_be64(typingctx, data, at):  # pragma: no cover — compiled
    """The 8 bytes ``data[at:at + 8]`` (uint8, C-contiguous; the caller keeps ``at + 8 <= data.size``) as a
    big-endian uint64, in one unaligned load."""
    def codegen(context, builder, signature, args):
        array = context.make_array(signature.args[0])(context, builder, args[0])
        pointer = builder.bitcast(builder.gep(array.data, [args[1]]), ir.IntType(64).as_pointer())
        swap = builder.module.declare_intrinsic("llvm.bswap", [ir.IntType(64)])
        return builder.call(swap, [builder.load(pointer, align=1)])
    return types.uint64(data, types.int64), codegen


@intrinsic
def load_word(typingctx, data, at):  # pragma: no cover — compiled
    """The 8 bytes ``data[at:at + 8]`` as a uint64 in the machine's byte order, in one unaligned load."""
    def codegen(context, builder, signature, args):
        array = context.make_array(signature.args[0])(context, builder, args[0])
        pointer = builder.bitcast(builder.gep(array.data, [args[1]]), ir.IntType(64).as_pointer())
        return builder.load(pointer, align=1)
    return types.uint64(data, types.int64), codegen


@intrinsic
def store_word(typingctx, data, at, word):  # pragma: no cover — compiled
    """Store the uint64 ``word`` (machine byte order, as :func:`load_word` gives it) to ``data[at:at + 8]``."""
    def codegen(context, builder, signature, args):
        array = context.make_array(signature.args[0])(context, builder, args[0])
        pointer = builder.bitcast(builder.gep(array.data, [args[1]]), ir.IntType(64).as_pointer())
        builder.store(args[2], pointer, align=1)
        return context.get_dummy_value()
    return types.void(data, types.int64, types.uint64), codegen


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _fail(out, status, tile, offset, sample, a, b):  # pragma: no cover — compiled; tested against the twin
    """Write a problem to ``out`` and return its status."""
    out[0], out[1], out[2], out[3], out[4], out[5] = status, tile, offset, sample, a, b
    return status


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _build_table(data, counts_at, fast, longest, maxcode, valoff, mincode, values, slot):  # pragma: no cover
    """Fill the lookup arrays of table ``slot`` from the 16 BITS counts at ``counts_at`` and the values after
    them (T.81 Annex C; a fast entry is the bits its sample takes, code and extra bits: at most FAST_BITS + 15,
    0 for a code longer than FAST_BITS or none; ``longest``: its longest code, bits); False for an over-full
    code or a value above 16."""
    values_at = counts_at + 16
    code, k = 0, 0
    fast[slot, :] = 0
    longest[slot] = 0
    for length in range(1, 17):
        n = np.int64(data[counts_at + length - 1])
        mincode[slot, length] = code
        valoff[slot, length] = k
        for _ in range(n):
            value = np.int64(data[values_at + k])
            if value > 16:
                return False
            values[slot, k] = value
            if length <= FAST_BITS:
                first = code << (FAST_BITS - length)
                total = length + (value if value < 16 else 0)
                fast[slot, first:first + (1 << (FAST_BITS - length))] = total
            k += 1
            code += 1
        if code > (1 << length):
            return False
        maxcode[slot, length] = code - 1 if n else -1
        longest[slot] = length if n else longest[slot]
        code <<= 1
    return True


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _long_code(peek, maxcode, valoff, mincode, values, slot):  # pragma: no cover — compiled
    """Bits taken by the sample whose code is longer than FAST_BITS bits, from the next 16 bits ``peek``:
    code and extra bits; 0 when they start no code of the table."""
    for length in range(FAST_BITS + 1, 17):
        code = peek >> (16 - length)
        if code <= maxcode[slot, length]:
            value = values[slot, valoff[slot, length] + code - mincode[slot, length]]
            return length + (value if value < 16 else 0)
    return 0


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _header(data, start, end, rows, width_samples, precision, fast, longest, maxcode, valoff, mincode, values, base,
            scan, out, tile):  # pragma: no cover — compiled; tested against the twin
    """Parse a tile's markers up to SOS, building its Huffman tables in slots ``base`` … ``base + 3``;
    returns INTACT with ``scan`` = (first byte of coded data, MCUs, components, restart interval, table slot
    of each component …), or the problem's status (written to ``out``)."""
    defined = np.zeros(TABLES, np.bool_)
    if end - start < 2 or data[start] != 0xFF or data[start + 1] != 0xD8:
        return _fail(out, NO_SOI, tile, start, 0, 0, 0)
    p = start + 2
    width, height, components, restart = 0, 0, 0, 0
    while True:
        while p + 1 < end and data[p] == 0xFF and data[p + 1] == 0xFF:
            p += 1
        if p + 3 >= end:
            return _fail(out, SEGMENT, tile, p, 0, 0, 0)
        marker = np.int64(data[p + 1])
        if data[p] != 0xFF:
            return _fail(out, BAD_MARKER, tile, p, 0, data[p], 0)
        length = (np.int64(data[p + 2]) << 8) | data[p + 3]
        body, following = p + 4, p + 2 + length
        if length < 2 or following > end:
            return _fail(out, SEGMENT, tile, p, 0, marker, length)
        if marker == 0xC3:
            if components or length < 8:
                return _fail(out, BAD_SOF, tile, p, 0, 0, 0)
            bits = np.int64(data[body])
            height = (np.int64(data[body + 1]) << 8) | data[body + 2]
            width = (np.int64(data[body + 3]) << 8) | data[body + 4]
            components = np.int64(data[body + 5])
            if components < 1 or components > 4 or length != 8 + 3 * components or bits != precision:
                return _fail(out, BAD_SOF, tile, p, 0, bits, components)
            for c in range(components):
                if data[body + 8 + 3 * c] != 0:  # quantization table selector: 0 in a lossless frame
                    return _fail(out, BAD_SOF, tile, p, 0, bits, components)
            if width * components != width_samples or height != rows:
                return _fail(out, SOF_MISMATCH, tile, p, 0, width * components, height)
        elif marker == 0xC4:
            q = body
            while q < following:
                table = data[q] & 0x0F
                if data[q] >> 4 > 1 or table >= TABLES or q + 17 > following:
                    return _fail(out, BAD_DHT, tile, p, 0, 0, 0)
                n = 0
                for i in range(16):
                    n += np.int64(data[q + 1 + i])
                if q + 17 + n > following or not _build_table(data, q + 1, fast, longest, maxcode, valoff, mincode,
                                                              values, base + table):
                    return _fail(out, BAD_DHT, tile, p, 0, 0, 0)
                defined[table] = True
                q += 17 + n
        elif marker == 0xDD:
            if length != 4:
                return _fail(out, SEGMENT, tile, p, 0, marker, length)
            restart = (np.int64(data[body]) << 8) | data[body + 1]
        elif marker == 0xDA:
            ns = np.int64(data[body]) if length > 2 else 0
            if components == 0 or ns != components or length != 6 + 2 * ns:
                return _fail(out, BAD_SOS, tile, p, 0, ns, components)
            for c in range(ns):
                table = data[body + 2 + 2 * c] >> 4
                if table >= TABLES or not defined[table]:
                    return _fail(out, BAD_SOS, tile, p, 0, ns, components)
                scan[4 + c] = base + table
            predictor, point = data[body + 1 + 2 * ns], data[body + 3 + 2 * ns] & 0x0F
            if predictor < 1 or predictor > 7 or point >= precision:
                return _fail(out, BAD_SOS, tile, p, 0, ns, components)
            scan[0], scan[1], scan[2], scan[3] = following, width * height, components, restart
            return INTACT
        elif 0xC0 <= marker <= 0xCF and marker != 0xC4 and marker != 0xC8 and marker != 0xCC:
            return _fail(out, NOT_LOSSLESS, tile, p, 0, marker, 0)
        elif not (0xE0 <= marker <= 0xEF or marker == 0xFE):
            return _fail(out, BAD_MARKER, tile, p, 0, marker, 0)
        p = following


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _end_status(data, q, end, real, padding_uniform, last, expected):  # pragma: no cover — compiled
    """After a scan's (or restart interval's) last sample: INTACT, or the problem and the byte it is at (-1:
    the caller knows). ``q``: the first byte not read into the bit buffer; ``real``: bits read and not
    consumed; ``padding_uniform``: whether the bits left in the last sample's byte are all 1s or all 0s."""
    if not padding_uniform:
        return PADDING, -1
    more = TRAILING_DATA if last else BAD_RESTART
    if real >= 8:
        return more, -1
    if q < end and (data[q] != 0xFF or (q + 1 < end and data[q + 1] == 0)):  # a data byte (or a stuffed 0xFF)
        return more, q
    while q + 1 < end and data[q] == 0xFF and data[q + 1] == 0xFF:
        q += 1
    if q + 1 >= end or data[q + 1] != expected:
        return (NO_EOI if last else BAD_RESTART), q
    if last and end - (q + 2) > EOI_SLACK_BYTES:
        return EOI_EARLY, q
    return INTACT, q


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _at(ring, loaded, real, stop_at):  # pragma: no cover — compiled; tested against the twin
    """The file offset of the byte holding the first of the ``real`` unconsumed bits (``stop_at``: none)."""
    if real <= 0:
        return stop_at
    return ring[(loaded - (real + 7) // 8) & 15]


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _walk_exact(data, end, scan, fast, maxcode, valoff, mincode, values, out, tile):  # pragma: no cover
    """Walk one tile's coded data (``scan``: :func:`_header`'s), restarts included; INTACT, or the first
    problem's status (written to ``out`` with the byte offset of the bit where it was found)."""
    ring = np.zeros(16, np.int64)  # file offsets of the last 16 bytes read: where a bit came from
    p, mcus, components, restart = scan[0], scan[1], scan[2], scan[3]
    bitbuf, nbits, fake, loaded = np.uint64(0), 0, 0, 0
    stopped, stop_at = False, end
    sample = 0
    for mcu in range(mcus):
        for c in range(components):
            if nbits < 32:
                while nbits <= 56:
                    if stopped:
                        bitbuf <<= np.uint64(8)
                        nbits += 8
                        fake += 8
                        continue
                    if p >= end:
                        stopped, stop_at = True, p
                        continue
                    byte, here = data[p], p
                    if byte == 0xFF:
                        if p + 1 < end and data[p + 1] == 0:
                            p += 2
                        else:
                            stopped, stop_at = True, p
                            continue
                    else:
                        p += 1
                    bitbuf = (bitbuf << np.uint64(8)) | np.uint64(byte)
                    nbits += 8
                    ring[loaded & 15] = here
                    loaded += 1
            slot = scan[4 + c]
            total = np.int64(fast[slot, np.int64(bitbuf >> np.uint64(nbits - FAST_BITS)) & 0xFFF])
            if total == 0:
                total = _long_code(np.int64(bitbuf >> np.uint64(nbits - 16)) & 0xFFFF, maxcode, valoff, mincode,
                                   values, slot)
                if total == 0:
                    return _fail(out, INVALID_CODE, tile, _at(ring, loaded, nbits - fake, stop_at), sample, 0, 0)
            if nbits - total < fake:
                return _fail(out, DATA_END, tile, _at(ring, loaded, nbits - fake, stop_at), sample, 0, 0)
            nbits -= total
            sample += 1
        last = mcu + 1 == mcus
        if last or (restart and (mcu + 1) % restart == 0):
            expected = 0xD9 if last else 0xD0 + ((mcu + 1) // restart - 1) % 8
            real = nbits - fake
            pad = real % 8
            mask = np.uint64((1 << pad) - 1)
            padding = (bitbuf >> np.uint64(nbits - pad)) & mask  # the rest of the last sample's byte
            status, q = _end_status(data, stop_at if stopped else p, end, real, padding == mask or padding == 0,
                                    last, expected)
            if status != INTACT:
                where = q if q >= 0 else _at(ring, loaded, real if status == PADDING else real - pad, stop_at)
                detail = expected if status == BAD_RESTART else (end - q - 2 if status == EOI_EARLY else 0)
                return _fail(out, status, tile, where, sample, detail, 0)
            if not last:
                p = q + 2
                bitbuf, nbits, fake, stopped, stop_at = np.uint64(0), 0, 0, False, end
    return INTACT


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _unstuff(data, p, end, scratch, k):  # pragma: no cover — compiled
    """Copy the coded data from byte ``p`` up to the first marker (or ``end``) to ``scratch[k:]``, each 0xFF 0x00
    as one 0xFF, clean 8-byte words at once; returns (end of the copy in ``scratch``, the marker's offset)."""
    while True:
        while p + 8 <= end:
            word = load_word(data, p)
            x = ~word  # 0x00 where a byte is 0xFF
            if ((x - LOW_BYTES) & ~x & HIGH_BITS) != 0:
                break
            store_word(scratch, k, word)
            p += 8
            k += 8
        while p < end and data[p] != 0xFF:
            scratch[k] = data[p]
            p += 1
            k += 1
        if p + 1 < end and data[p + 1] == 0:
            scratch[k] = 0xFF
            p += 2
            k += 1
            continue
        return k, p


@numba.njit(cache=True, nogil=True, boundscheck=False, inline="always")
def _two(scratch, table, row, shift, pos):  # pragma: no cover — compiled
    """A :func:`_walk_group` lane's bit position (from the start of ``scratch``) after two samples, by the lookup
    table at ``row`` of ``table``, indexed by the top 64 − ``shift`` bits: one 8-byte load holds both (shifted
    to the bit, at least 57 bits; a sample takes at most FAST_BITS + 15 = 27 bits by the table). An invalid or
    a long code (entry 0) takes nothing, so the lane stays on it to the end, where it is seen."""
    window, at = load_be64(scratch, pos >> 3) << np.uint64(pos & 7), np.uint64(row)  # unsigned: no wraparound
    first = np.int64(table[at + (window >> shift)])
    return pos + first + np.int64(table[at + ((window << np.uint64(first)) >> shift)])


@numba.njit(cache=True, nogil=True, boundscheck=False, inline="always")
def _one(scratch, table, row, shift, pos):  # pragma: no cover — compiled
    """A :func:`_walk_group` lane's bit position after one sample (:func:`_two`)."""
    window = load_be64(scratch, pos >> 3) << np.uint64(pos & 7)
    return pos + np.int64(table[np.uint64(row) + (window >> shift)])


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _lanes(scratch, table, shift, positions, samples):  # pragma: no cover — compiled
    """The bit positions of GROUP lanes (``positions``, in ``scratch``; lane ``i`` looks up row ``i`` of
    ``table`` by the top 64 − ``shift`` bits) after ``samples`` samples each, walked side by side: each lane's
    position one register."""
    p0, p1, p2, p3, p4, p5, p6, p7 = positions
    for _ in range(samples // 2):
        p0 = _two(scratch, table, 0 * TABLE_SIZE, shift, p0)
        p1 = _two(scratch, table, 1 * TABLE_SIZE, shift, p1)
        p2 = _two(scratch, table, 2 * TABLE_SIZE, shift, p2)
        p3 = _two(scratch, table, 3 * TABLE_SIZE, shift, p3)
        p4 = _two(scratch, table, 4 * TABLE_SIZE, shift, p4)
        p5 = _two(scratch, table, 5 * TABLE_SIZE, shift, p5)
        p6 = _two(scratch, table, 6 * TABLE_SIZE, shift, p6)
        p7 = _two(scratch, table, 7 * TABLE_SIZE, shift, p7)
    if samples % 2:
        p0 = _one(scratch, table, 0 * TABLE_SIZE, shift, p0)
        p1 = _one(scratch, table, 1 * TABLE_SIZE, shift, p1)
        p2 = _one(scratch, table, 2 * TABLE_SIZE, shift, p2)
        p3 = _one(scratch, table, 3 * TABLE_SIZE, shift, p3)
        p4 = _one(scratch, table, 4 * TABLE_SIZE, shift, p4)
        p5 = _one(scratch, table, 5 * TABLE_SIZE, shift, p5)
        p6 = _one(scratch, table, 6 * TABLE_SIZE, shift, p6)
        p7 = _one(scratch, table, 7 * TABLE_SIZE, shift, p7)
    return p0, p1, p2, p3, p4, p5, p6, p7


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _stream_intact(data, table, row, shift, start, length, q, end, pos, last, scratch):  # pragma: no cover
    """Whether a :func:`_walk_group` lane that took all its samples but the last (``last``: whether there is
    one), now ``pos`` bits into its ``length`` unstuffed bytes from ``start`` in ``scratch`` (the marker after
    them at ``q`` in ``data``), ends as an intact stream: its last sample a code of its table (a lane stuck
    on an invalid or long code earlier is stuck there too), inside its data, then padding and EOI."""
    if last:
        after = _one(scratch, table, row, shift, 8 * start + pos) - 8 * start
        if after == pos:  # entry 0: an invalid or a long code
            return False
        pos = after
    window = load_be64(scratch, start + (pos >> 3)) << np.uint64(pos & 7)
    real = 8 * length - pos  # bits of the data not consumed
    if real < 0:
        return False
    pad = real % 8
    padding = np.int64(window >> np.uint64(64 - pad)) if pad else 0  # the rest of the last sample's byte
    status, _ = _end_status(data, q, end, real, padding == 0 or padding == (1 << pad) - 1, True, 0xD9)
    return status == INTACT


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _walk_group(data, ends, scans, fast, longest, scratch, region, table, tiles):  # pragma: no cover — compiled
    """Which of ``tiles`` ≤ GROUP tiles (coded data from ``scans[i, 0]`` to ``ends[i]``, one table slot each, the
    same number of samples, no restarts) are not intact: bit ``i`` of the result set when tile ``i`` is not.

    Each tile's data is unstuffed into its ``region`` bytes of ``scratch`` (its length and 16 zero bytes; after
    the last region 4 bytes per sample more: a damaged stream may take up to 27 bits a sample past its end)
    and its table copied to row ``i`` of ``table``, as wide as the group's longest code (at most FAST_BITS: the
    fewer bits, the less cache the lookups take); lanes past ``tiles`` walk tile 0 again (verdict unused)."""
    starts = np.arange(GROUP) * region
    lengths, markers = np.zeros(GROUP, np.int64), np.zeros(GROUP, np.int64)
    bits = 1
    for i in range(tiles):
        bits = max(bits, min(longest[scans[i, 4]], FAST_BITS))
    shift, step = np.uint64(64 - bits), FAST_BITS - bits
    for i in range(GROUP):
        lane = i if i < tiles else 0
        stop, markers[i] = _unstuff(data, scans[lane, 0], ends[lane], scratch, starts[i])
        lengths[i] = stop - starts[i]
        scratch[stop:stop + 16] = 0
        for j in range(1 << bits):  # a code of at most ``bits`` bits has the same entry for every longer index
            table[i * TABLE_SIZE + j] = fast[scans[lane, 4], j << step]
    samples = scans[0, 1] * scans[0, 2]
    positions = _lanes(scratch, table, shift, (8 * starts[0], 8 * starts[1], 8 * starts[2], 8 * starts[3], 8 * starts[4],
                                        8 * starts[5], 8 * starts[6], 8 * starts[7]), max(samples - 1, 0))
    damaged = 0
    for i in range(tiles):
        if not _stream_intact(data, table, i * TABLE_SIZE, shift, starts[i], lengths[i], markers[i], ends[i],
                              positions[i] - 8 * starts[i], samples > 0, scratch):
            damaged |= 1 << i
    return damaged


@numba.njit(cache=True, nogil=True, boundscheck=False)
def walk_streams(data, offsets, counts, rows, width_samples, precision, out):  # pragma: no cover — compiled
    """Check the LJ92 stream of every tile (``offsets``/``counts``: its bytes in ``data``; ``rows``: its
    height; ``width_samples``: its width × samples per pixel; ``precision``: the DNG's BitsPerSample);
    returns INTACT (``out`` zeroed), or the status of the lowest-numbered tile's first problem (written
    with where it is to ``out``, :data:`ptc.ingest.lj92_check.OUT_FIELDS`). Tiles are taken GROUP at a time:
    their headers (tables in slots of their own), then their coded data."""
    slots = TABLES * GROUP
    fast = np.zeros((slots, TABLE_SIZE), np.uint8)
    table = np.zeros(GROUP * TABLE_SIZE, np.uint8)
    longest = np.zeros(slots, np.int64)
    maxcode = np.full((slots, 17), -1, np.int64)
    valoff = np.zeros((slots, 17), np.int64)
    mincode = np.zeros((slots, 17), np.int64)
    values = np.zeros((slots, 256), np.int64)
    scans = np.zeros((GROUP, 8), np.int64)
    ends = np.minimum(offsets + counts, data.size)
    out[:] = 0
    region = np.max(ends - offsets) + 16 if offsets.size else 0
    lanes = 0 < region <= MAX_LANE_BYTES and np.max(rows) <= MAX_LANE_BYTES // max(width_samples, 1)
    scratch = np.empty(GROUP * region + 4 * np.max(rows) * width_samples + 16 if lanes else 0, np.uint8)
    for first in range(0, offsets.size, GROUP):
        parsed, grouped = 0, True
        for i in range(min(GROUP, offsets.size - first)):
            tile = first + i
            if _header(data, offsets[tile], ends[tile], rows[tile], width_samples, precision, fast, longest, maxcode, valoff,
                       mincode, values, TABLES * i, scans[i], out, tile) != INTACT:
                break
            parsed += 1
            for c in range(1, scans[i, 2]):
                grouped = grouped and scans[i, 4 + c] == scans[i, 4]
            grouped = grouped and (scans[i, 3] == 0 or scans[i, 3] >= scans[i, 1]) and (
                scans[i, 1] * scans[i, 2] == scans[0, 1] * scans[0, 2])
        damaged = (1 << GROUP) - 1
        if parsed and grouped and lanes:
            damaged = _walk_group(data, ends[first:first + GROUP], scans, fast, longest, scratch, region, table, parsed)
        for i in range(parsed):
            if damaged >> i & 1 and _walk_exact(data, ends[first + i], scans[i], fast, maxcode, valoff, mincode,
                                                values, out, first + i) != INTACT:
                return out[0]
        if out[0] != INTACT:  # a header's problem, every tile before it intact
            return out[0]
    return INTACT
