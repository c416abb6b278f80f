"""The compiled (numba) walk of lossless-JPEG (LJ92, ITU T.81 process 14) tile streams for
:mod:`ptc.ingest.lj92_check`; importing this module imports numba.

:func:`walk_streams` checks, for every tile (or strip) of a DNG, that its stream is what an intact one
is: SOI, the marker segments (SOF3, DHT, DRI, APPn/COM skipped), SOS, then Huffman-coded data holding
exactly the samples the tile needs, with restart markers where the restart interval puts them, and after
the last sample only the 1-bits padding its byte, 0xFF fill bytes and EOI, at the end of the tile's byte
count. No pixel is reconstructed: per sample the Huffman code gives SSSS, and SSSS extra bits are skipped
(SSSS = 16 has none, as in DNG). The codes are looked up 12 bits at a time (a table per DHT), longer
ones by the canonical code limits of T.81 Annex F.2.2.3. The outcome is written to ``out``
(:data:`OUT_FIELDS`); :func:`ptc.ingest.lj92_check.python_walk` is the pure-python twin it is tested
equal to.
"""

from __future__ import annotations

import numba
import numpy as np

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

#: Bits of a code looked up at once (longer codes: the slow path).
FAST_BITS = 12


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _fail(out, status, tile, offset, sample, a, b):  # pragma: no cover — compiled; tested against the twin
    """Write a failure to ``out`` and return its status."""
    out[0], out[1], out[2], out[3], out[4], out[5] = status, tile, offset, sample, a, b
    return status


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _build_table(data, at, counts_at, fast, maxcode, valoff, mincode, values, table):  # pragma: no cover
    """Fill the lookup arrays of Huffman table ``table`` from the 16 BITS counts at ``counts_at`` and the
    values after them; False for an over-full code or a value above 16."""
    values_at = counts_at + 16
    code, k = 0, 0
    for length in range(1, 17):
        n = data[counts_at + length - 1]
        mincode[table, length] = code
        valoff[table, length] = k
        for _ in range(n):
            value = data[values_at + k]
            if value > 16:
                return False
            values[table, k] = value
            k += 1
            code += 1
        if code > (1 << length):
            return False
        maxcode[table, length] = code - 1 if n else -1
        code <<= 1
    fast[table, :] = 0
    code, k = 0, 0
    for length in range(1, FAST_BITS + 1):
        for _ in range(data[counts_at + length - 1]):
            value = values[table, k]
            total = length + (value if value < 16 else 0)
            first = code << (FAST_BITS - length)
            for entry in range(first, first + (1 << (FAST_BITS - length))):
                fast[table, entry] = total
            k += 1
            code += 1
        code <<= 1
    return True


@numba.njit(cache=True, nogil=True, boundscheck=False)
def walk_streams(data, offsets, counts, rows, width_samples, precision, out):  # pragma: no cover — compiled
    """Check the LJ92 stream of every tile (``offsets``/``counts``: its bytes in ``data``, ``rows``: its
    height, ``width_samples``: its width × samples per pixel, ``precision``: the DNG's BitsPerSample);
    returns the status of the first problem (and writes it, :data:`OUT_FIELDS`, to ``out``), or INTACT."""
    fast = np.zeros((4, 1 << FAST_BITS), np.uint8)
    maxcode = np.full((4, 17), -1, np.int64)
    valoff = np.zeros((4, 17), np.int64)
    mincode = np.zeros((4, 17), np.int64)
    values = np.zeros((4, 256), np.int64)
    ring = np.zeros(16, np.int64)
    size = data.size
    for tile in range(offsets.size):
        start = offsets[tile]
        end = min(start + counts[tile], size)
        defined = np.zeros(4, np.bool_)
        if end - start < 2 or data[start] != 0xFF or data[start + 1] != 0xD8:
            return _fail(out, NO_SOI, tile, start, 0, 0, 0)
        p = start + 2
        width, height, components, restart = 0, 0, 0, 0
        tables = np.zeros(4, np.int64)
        while True:  # the marker segments up to SOS
            while p + 1 < end and data[p] == 0xFF and data[p + 1] == 0xFF:
                p += 1
            if p + 3 >= end:
                return _fail(out, SEGMENT, tile, p, 0, 0, 0)
            marker = data[p + 1]
            if data[p] != 0xFF:
                return _fail(out, BAD_MARKER, tile, p, 0, data[p], 0)
            length = (np.int64(data[p + 2]) << 8) | data[p + 3]
            body = p + 4
            next_p = p + 2 + length
            if length < 2 or next_p > end:
                return _fail(out, SEGMENT, tile, p, 0, marker, length)
            if marker == 0xC3:
                if components or length < 8:
                    return _fail(out, BAD_SOF, tile, p, 0, 0, 0)
                bits = data[body]
                height = (np.int64(data[body + 1]) << 8) | data[body + 2]
                width = (np.int64(data[body + 3]) << 8) | data[body + 4]
                components = data[body + 5]
                if components < 1 or components > 4 or length != 8 + 3 * components or bits != precision:
                    return _fail(out, BAD_SOF, tile, p, 0, bits, components)
                if width * components != width_samples or height != rows[tile]:
                    return _fail(out, SOF_MISMATCH, tile, p, 0, width * components, height)
                for c in range(components):
                    if data[body + 8 + 3 * c] != 0:  # quantization table selector: 0 in a lossless frame
                        return _fail(out, BAD_SOF, tile, p, 0, bits, components)
            elif marker == 0xC4:
                q = body
                while q < next_p:
                    table = data[q] & 0x0F
                    if data[q] >> 4 > 1 or table > 3 or q + 17 > next_p:
                        return _fail(out, BAD_DHT, tile, p, 0, 0, 0)
                    n = 0
                    for i in range(16):
                        n += data[q + 1 + i]
                    if q + 17 + n > next_p or not _build_table(data, q, q + 1, fast, maxcode, valoff, mincode,
                                                              values, table):
                        return _fail(out, BAD_DHT, tile, p, 0, 0, 0)
                    defined[table] = True
                    q += 17 + n
            elif marker == 0xDD:
                if length != 4:
                    return _fail(out, SEGMENT, tile, p, 0, marker, length)
                restart = (np.int64(data[body]) << 8) | data[body + 1]
            elif marker == 0xDA:
                ns = data[body]
                if components == 0 or ns != components or length != 6 + 2 * ns:
                    return _fail(out, BAD_SOS, tile, p, 0, ns, components)
                for c in range(ns):
                    table = data[body + 2 + 2 * c] >> 4
                    if table > 3 or not defined[table]:
                        return _fail(out, BAD_SOS, tile, p, 0, ns, components)
                    tables[c] = table
                predictor, point = data[body + 1 + 2 * ns], data[body + 3 + 2 * ns] & 0x0F
                if predictor < 1 or predictor > 7 or point >= precision:
                    return _fail(out, BAD_SOS, tile, p, 0, ns, components)
                p = next_p
                break
            elif (0xC0 <= marker <= 0xCF) and marker not in (0xC4, 0xC8, 0xCC):
                return _fail(out, NOT_LOSSLESS, tile, p, 0, marker, 0)
            elif not (0xE0 <= marker <= 0xEF or marker == 0xFE):
                return _fail(out, BAD_MARKER, tile, p, 0, marker, 0)
            p = next_p
        # the entropy-coded data
        bitbuf, nbits, fake, loaded = np.uint64(0), 0, 0, 0
        stopped, stop_at = False, end
        mcus = width * height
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
                        byte = data[p]
                        here = p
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
                table = tables[c]
                total = np.int64(fast[table, np.int64(bitbuf >> np.uint64(nbits - FAST_BITS)) & 0xFFF])
                if total == 0:
                    peek = np.int64(bitbuf >> np.uint64(nbits - 16)) & 0xFFFF
                    for length in range(FAST_BITS + 1, 17):
                        code = peek >> (16 - length)
                        if code <= maxcode[table, length]:
                            value = values[table, valoff[table, length] + code - mincode[table, length]]
                            total = length + (value if value < 16 else 0)
                            break
                    if total == 0:
                        return _fail(out, INVALID_CODE, tile, _at(ring, loaded, nbits, fake, stop_at), sample, 0, 0)
                if nbits - total < fake:
                    return _fail(out, DATA_END, tile, _at(ring, loaded, nbits, fake, stop_at), sample, 0, 0)
                nbits -= total
                sample += 1
            last = mcu + 1 == mcus
            if last or (restart and (mcu + 1) % restart == 0):
                expected = 0xD9 if last else 0xD0 + ((mcu + 1) // restart - 1) % 8
                real = nbits - fake
                pad = real % 8
                mask = np.uint64((1 << pad) - 1)
                padding = (bitbuf >> np.uint64(fake)) & mask
                if padding != mask and padding != 0:
                    return _fail(out, PADDING, tile, _at(ring, loaded, nbits, fake, stop_at), sample, 0, 0)
                q = stop_at if stopped else p
                if real >= 8 or (q < end and data[q] != 0xFF):
                    return _fail(out, TRAILING_DATA if last else BAD_RESTART, tile,
                                 _at(ring, loaded, nbits - pad, fake, stop_at), sample, expected, 0)
                while q + 1 < end and data[q] == 0xFF and data[q + 1] == 0xFF:
                    q += 1
                if q + 1 >= end or data[q + 1] != expected:
                    return _fail(out, NO_EOI if last else BAD_RESTART, tile, q, sample, expected, 0)
                if last:
                    if end - (q + 2) > EOI_SLACK_BYTES:
                        return _fail(out, EOI_EARLY, tile, q, sample, end - (q + 2), 0)
                else:
                    p = q + 2
                    bitbuf, nbits, fake, stopped, stop_at = np.uint64(0), 0, 0, False, end
    out[:] = 0
    return INTACT


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _at(ring, loaded, nbits, fake, stop_at):  # pragma: no cover — compiled; tested against the twin
    """The file offset of the byte holding the next unconsumed bit (``stop_at`` when it is past the data)."""
    real = nbits - fake
    if real <= 0:
        return stop_at
    return ring[(loaded - (real + 7) // 8) & 15]
