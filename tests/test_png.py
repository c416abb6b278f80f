"""The unfiltered-PNG fast path equals OpenImageIO's samples bit for bit, and declines every other PNG."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from shared import SHARED_DATA

from ptc.core.memory import keep_freed_memory
from ptc.ingest import Overrides, read_frame
from ptc.ingest.emva import read_descriptor, step_frames
from ptc.ingest.png import gray_png_pixels
from ptc.qa.bench import write_png16


def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def unfiltered_png(pixels: np.ndarray, extra: tuple[tuple[bytes, bytes], ...] = (), colour: int = 0,
                   idat_parts: int = 1, claimed_height: int | None = None) -> bytes:
    """A grayscale PNG of ``pixels`` (uint8 or uint16) with every row stored with filter type 0 (the IHDR
    saying ``claimed_height`` rows when given)."""
    height, width = pixels.shape
    depth = 8 * pixels.dtype.itemsize
    rows = np.ascontiguousarray(pixels, dtype=pixels.dtype.newbyteorder(">")).view(np.uint8).reshape(height, -1)
    stream = zlib.compress(np.hstack([np.zeros((height, 1), np.uint8), rows]).tobytes())
    cut = np.linspace(0, len(stream), idat_parts + 1).astype(int)
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", struct.pack(">IIBBBBB", width, claimed_height or height, depth, colour, 0, 0, 0))
            + b"".join(_chunk(k, b) for k, b in extra)
            + b"".join(_chunk(b"IDAT", stream[a:b]) for a, b in zip(cut[:-1], cut[1:])) + _chunk(b"IEND", b""))


def oiio_pixels(path: Path) -> np.ndarray:
    return read_frame(path, Overrides(white_dn=65535.0)).pixels


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
@pytest.mark.parametrize("parts", [1, 3])
def test_unfiltered_png_equals_openimageio(tmp_path, dtype, parts):
    rng = np.random.default_rng(3)
    pixels = rng.integers(0, np.iinfo(dtype).max + 1, size=(37, 53)).astype(dtype)
    path = tmp_path / "frame.png"
    path.write_bytes(unfiltered_png(pixels, ((b"gAMA", struct.pack(">I", 45455)), (b"tIME", bytes(7))),
                                    idat_parts=parts))
    ours = gray_png_pixels(str(path))
    reference = oiio_pixels(path)
    assert ours is not None and ours.dtype == reference.dtype and ours.flags.c_contiguous
    np.testing.assert_array_equal(ours, reference)
    np.testing.assert_array_equal(ours, pixels)


def _corrupt_crc(data: bytes) -> bytes:
    at = data.index(b"IDAT") - 4
    length = struct.unpack(">I", data[at:at + 4])[0]
    end = at + 8 + length
    return data[:end] + bytes([data[end] ^ 1]) + data[end + 1:]


def _write_oiio(path: Path, pixels: np.ndarray) -> None:
    """A grayscale PNG by OpenImageIO (libpng: adaptive filters, every filter type on random data)."""
    import OpenImageIO as oiio

    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(pixels.shape[1], pixels.shape[0], 1,
                                       oiio.UINT8 if pixels.dtype == np.uint8 else oiio.UINT16))
    out.write_image(np.ascontiguousarray(pixels[:, :, None]))
    out.close()


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
@pytest.mark.parametrize("kind", ["random", "smooth"])
def test_filtered_png_equals_openimageio(tmp_path, dtype, kind):
    """OpenImageIO's own (filtered) PNGs: the compiled unfiltering gives its samples bit for bit."""
    rng = np.random.default_rng(4)
    high = np.iinfo(dtype).max
    pixels = (rng.integers(0, high + 1, (61, 47)) if kind == "random" else
              np.add.outer(np.arange(61) * 37, np.arange(47) * 11) % (high + 1)).astype(dtype)
    path = tmp_path / "frame.png"
    _write_oiio(path, pixels)
    stream = b"".join(body for chunk, body in _png_chunks(path.read_bytes()) if chunk == b"IDAT")
    filters = set(np.frombuffer(zlib.decompress(stream), np.uint8).reshape(61, -1)[:, 0].tolist())
    assert filters - {0}  # the writer filtered the rows
    ours = gray_png_pixels(str(path))
    assert ours is not None
    np.testing.assert_array_equal(ours, oiio_pixels(path))
    np.testing.assert_array_equal(ours, pixels)


def _png_chunks(data: bytes):
    at = 8
    while at < len(data):
        length, kind = struct.unpack(">I4s", data[at:at + 8])
        yield kind, data[at + 8:at + 8 + length]
        at += 12 + length


def test_filtered_png_without_numba_is_declined(tmp_path, monkeypatch):
    from ptc.ingest import png

    _write_oiio(tmp_path / "frame.png", np.random.default_rng(0).integers(0, 4096, (48, 64)).astype(np.uint16))
    monkeypatch.setattr(png, "_unfilter_kernel", lambda: None)
    assert gray_png_pixels(str(tmp_path / "frame.png")) is None


@pytest.mark.parametrize("case", ["bad_filter", "trns", "rgb", "bad_crc", "truncated", "short_stream", "not_png",
                                  "no_iend"])
def test_other_pngs_are_declined(tmp_path, case):
    pixels = np.arange(12 * 10, dtype=np.uint16).reshape(10, 12)
    path = tmp_path / "frame.png"
    if case == "bad_filter":  # a filter type above 4
        height, width = pixels.shape
        rows = np.hstack([np.full((height, 1), 5, np.uint8), pixels.astype(">u2").view(np.uint8).reshape(height, -1)])
        data = unfiltered_png(pixels)
        good = zlib.compress(np.hstack([np.zeros((height, 1), np.uint8), rows[:, 1:]]).tobytes())
        bad = zlib.compress(rows.tobytes())
        path.write_bytes(data.replace(_chunk(b"IDAT", good), _chunk(b"IDAT", bad)))
        assert _chunk(b"IDAT", bad) in path.read_bytes()
    else:
        data = {"trns": lambda: unfiltered_png(pixels, ((b"tRNS", b"\x00\x07"),)),
                "rgb": lambda: unfiltered_png(pixels, colour=2),
                "bad_crc": lambda: _corrupt_crc(unfiltered_png(pixels)),
                "truncated": lambda: unfiltered_png(pixels)[:-30],
                "short_stream": lambda: unfiltered_png(pixels[:9], claimed_height=10),
                "not_png": lambda: b"II*\x00" + bytes(100),
                "no_iend": lambda: unfiltered_png(pixels)[:-12]}[case]()
        path.write_bytes(data)
    assert gray_png_pixels(str(path)) is None


def test_filtered_series_decodes_like_openimageio(tmp_path):
    """A step of OpenImageIO-written (filtered) PNGs yields their pixels, with one or two threads."""
    rng = np.random.default_rng(1)
    frames = [rng.integers(0, 4096, (24, 32)).astype(np.uint16) for _ in range(2)]
    for i, frame in enumerate(frames):
        write_png16(tmp_path / f"f{i}.png", frame)
    (tmp_path / "d.txt").write_text("n 12 32 24\nb 1000 50\ni f0.png\ni f1.png\n")
    dataset = read_descriptor(tmp_path / "d.txt")
    for threads in (1, 2):
        got = list(step_frames(dataset, dataset.steps[0], threads))
        for ours, frame in zip(got, frames):
            np.testing.assert_array_equal(ours, frame)


@pytest.mark.shared_data
def test_reference_set_decodes_like_openimageio():
    """Every image of EMVA 1288 reference set 001 through the fast path: equal to OpenImageIO's pixels."""
    descriptor = SHARED_DATA / "emva1288-ref001-ccd12" / "EMVA1288_Data.txt"
    images = [p for step in read_descriptor(descriptor).steps for p in step.paths]
    assert len(images) == 300
    for image in images:
        ours = gray_png_pixels(image)
        assert ours is not None, image
        np.testing.assert_array_equal(ours, oiio_pixels(Path(image)))


def test_keep_freed_memory_is_idempotent():
    assert keep_freed_memory() == keep_freed_memory()


def test_kept_frames_are_decoded_once_and_dropped_after_the_second_read():
    from ptc.characterize.series import KeptFrames

    calls = []

    def decode():
        calls.append(1)
        return iter([np.full((2, 2), i, np.uint16) for i in range(3)])

    kept = KeptFrames(decode, max_bytes=1 << 20)
    first, second = list(kept()), list(kept())
    assert len(calls) == 1 and kept.frames is None
    for a, b in zip(first, second):
        np.testing.assert_array_equal(a, b)
    small = KeptFrames(decode, max_bytes=10)  # over budget: streamed, decoded again for the second read
    assert [int(f[0, 0]) for f in small()] == [0, 1, 2] and [int(f[0, 0]) for f in small()] == [0, 1, 2]
    assert len(calls) == 3 and small.frames is None
