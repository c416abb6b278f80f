"""The LJ92 stream check (ptc.ingest.lj92_check): the compiled walk equals its pure-python twin on intact and
damaged streams, passes every intact file the simulator writes, and a damaged later frame of a burst is
decoded by LibRaw and named."""

from __future__ import annotations

import json
import random
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from ptc.cli import main
from ptc.core.errors import InputError
from ptc.ingest import Overrides, read_frame
from ptc.ingest.burst import read_burst
from ptc.ingest.lj92_check import (
    BAD_SOF,
    INTACT,
    OUT_FIELDS,
    SOF_MISMATCH,
    python_walk,
    reason,
    stream_problem,
    walk_kernel,
)
from ptc.simulate import load_profile, simulate_burst, write_dng
from ptc.simulate.dng import lj92_tiles
from ptc.simulate.profiles import resized

walk = walk_kernel()
pytestmark = pytest.mark.skipif(walk is None, reason="numba is not installed: no compiled walk to test")


def concatenated(tiles: list[bytes]) -> tuple[bytes, np.ndarray, np.ndarray]:
    """The tiles one after the other, with their offsets and byte counts."""
    counts = np.array([len(t) for t in tiles], np.int64)
    return b"".join(tiles), np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64), counts


def compiled(data: bytes, offsets, counts, rows, width_samples, precision) -> tuple[int, ...]:
    out = np.zeros(len(OUT_FIELDS), np.int64)
    status = walk(np.frombuffer(data, np.uint8), offsets, counts, rows, width_samples, precision, out)
    assert status == out[0]
    return tuple(int(v) for v in out)


def damaged(data: bytes, rng: random.Random) -> bytes:
    """``data`` with one to four random bytes changed, and one in five times a byte dropped."""
    out = bytearray(data)
    for _ in range(rng.choice([1, 1, 2, 4])):
        out[rng.randrange(len(out))] = rng.randrange(256)
    if rng.random() < 0.2:
        del out[rng.randrange(len(out))]
    return bytes(out)


#: Code lengths of SSSS 0–16 (T.81 BITS): 0–6 of 3 bits, 7–16 of 9 bits (at most 24 bits a sample).
SHORT_CODES = [0, 0, 7, 0, 0, 0, 0, 0, 10, 0, 0, 0, 0, 0, 0, 0]
#: Codes of 2 to 16 bits (SSSS 11–16 longer than the 12-bit lookup; up to 31 bits a sample with its extra bits).
LONG_CODES = [0, 2, 2, 2, 0, 2, 0, 0, 0, 3, 0, 0, 3, 0, 0, 3]
#: Codes of 2 to 11 bits: a group's lookups 11 bits wide where other tiles' codes need 9 (SHORT_CODES).
MID_CODES = [0, 2, 2, 2, 2, 2, 2, 2, 1, 1, 1, 0, 0, 0, 0, 0]


def symbol_stream(rows: int, width: int, components: int, restart: int, rng: random.Random,
                  pad_bit: int = 1, lengths: list[int] = SHORT_CODES) -> bytes:
    """An LJ92 image of random samples (codes and extra bits of random SSSS; no pixels behind them), with two
    Huffman tables of code ``lengths`` (component c uses table c % 2), a restart interval of ``restart`` MCUs
    (0: none), 0xFF bytes stuffed, padding of ``pad_bit`` before each marker: what the walk must accept."""
    codes, code = {}, 0
    for length, count in enumerate(lengths, 1):
        for _ in range(count):
            codes[len(codes)] = (code, length)
            code += 1
        code <<= 1
    bits: list[int] = []
    out = bytearray(b"\xff\xd8")
    for table in (0, 1):
        out += b"\xff\xc4" + (19 + 17).to_bytes(2, "big") + bytes([table]) + bytes(lengths) + bytes(range(17))
    out += b"\xff\xc3" + (8 + 3 * components).to_bytes(2, "big") + bytes([14]) + rows.to_bytes(2, "big")
    out += width.to_bytes(2, "big") + bytes([components]) + b"".join(bytes([c, 0x11, 0]) for c in range(components))
    if restart:
        out += b"\xff\xdd\x00\x04" + restart.to_bytes(2, "big")
    out += b"\xff\xda" + (6 + 2 * components).to_bytes(2, "big") + bytes([components])
    out += b"".join(bytes([c, (c % 2) << 4]) for c in range(components)) + b"\x01\x00\x00"

    def flush(marker: int) -> None:
        nonlocal bits
        bits += [pad_bit] * (-len(bits) % 8)
        for i in range(0, len(bits), 8):
            byte = int("".join(map(str, bits[i:i + 8])), 2)
            out.extend(b"\xff\x00" if byte == 0xFF else bytes([byte]))
        bits = []
        out.extend(bytes([0xFF, marker]))

    for mcu in range(rows * width):
        for _ in range(components):
            ssss = min(int(rng.expovariate(0.3)), 16)
            code, length = codes[ssss]
            bits += [int(b) for b in format(code, f"0{length}b")]
            bits += [rng.randrange(2) for _ in range(ssss if ssss < 16 else 0)]
        if restart and (mcu + 1) % restart == 0 and mcu + 1 < rows * width:
            flush(0xD0 + ((mcu + 1) // restart - 1) % 8)
    flush(0xD9)
    return bytes(out)


def streams() -> list[tuple[str, list[bytes], int, int, int]]:
    """(name, tiles, rows per tile, samples per tile row, precision) of intact streams of several kinds."""
    rng = np.random.default_rng(7)
    kinds = []
    for bits, tile, shape in ((14, 16, (40, 72)), (10, 32, (64, 64)), (16, 8, (20, 36))):
        pixels = rng.normal(0.4 * 2 ** bits, 0.05 * 2 ** bits, shape).clip(0, 2 ** bits - 1).astype(np.uint16)
        kinds.append((f"imagecodecs {bits}-bit {tile}px tiles", lj92_tiles(pixels, bits, tile), tile, tile, bits))
    pick = random.Random(3)
    for components, restart in ((1, 5), (2, 3), (2, 0), (4, 7)):
        tiles = [symbol_stream(6, 10, components, restart, pick) for _ in range(5)]
        kinds.append((f"{components} components, restart {restart}", tiles, 6, 10 * components, 14))
    kinds.append(("0-bit padding", [symbol_stream(6, 10, 1, 4, pick, pad_bit=0) for _ in range(4)], 6, 10, 14))
    kinds.append(("8 tiles side by side, then 1 in a group of its own",
                  [symbol_stream(6, 10, 1, 0, pick) for _ in range(9)], 6, 10, 14))
    kinds.append(("an odd number of samples, 3 tiles in a group", [symbol_stream(5, 9, 1, 0, pick) for _ in range(3)],
                  5, 9, 14))
    kinds.append(("codes above 12 bits (walked one tile at a time)",
                  [symbol_stream(6, 10, 1, 0, pick, lengths=LONG_CODES) for _ in range(9)], 6, 10, 14))
    kinds.append(("a group of tables with codes of up to 9 and 11 bits",
                  [symbol_stream(6, 10, 1, 0, pick, lengths=(SHORT_CODES, MID_CODES)[i % 2]) for i in range(8)],
                  6, 10, 14))
    return kinds


@pytest.mark.parametrize("name, tiles, rows, width, bits", streams(), ids=lambda v: v if isinstance(v, str) else "")
def test_the_compiled_walk_equals_its_twin_on_intact_and_damaged_streams(name, tiles, rows, width, bits):
    data, offsets, counts = concatenated(tiles)
    heights = np.full(len(tiles), rows, np.int64)
    assert compiled(data, offsets, counts, heights, width, bits) == (INTACT, 0, 0, 0, 0, 0)
    assert python_walk(data, offsets, counts, heights, width, bits) == (INTACT, 0, 0, 0, 0, 0)
    rng, outcomes = random.Random(len(data)), set()
    for _ in range(150):
        bad = damaged(data, rng)
        ours = compiled(bad, offsets, counts, heights, width, bits)
        assert ours == python_walk(bad, offsets, counts, heights, width, bits), reason(ours)
        outcomes.add(ours[0])
    assert len(outcomes) >= 5, outcomes  # the damage reached headers and coded data alike


def group_verdicts(data: bytes, offsets, counts, rows, width_samples: int, precision: int) -> list[int]:
    """What the side-by-side walk (``_walk_group``) alone says of each group of GROUP intact tiles (bit i set:
    tile i looks damaged and is walked again one tile at a time)."""
    from ptc.ingest import lj92_kernels as kernels

    slots, data = kernels.TABLES * kernels.GROUP, np.frombuffer(data, np.uint8)
    fast, longest = np.zeros((slots, kernels.TABLE_SIZE), np.uint8), np.zeros(slots, np.int64)
    maxcode, valoff, mincode = np.full((slots, 17), -1, np.int64), np.zeros((slots, 17), np.int64), \
        np.zeros((slots, 17), np.int64)
    values, scans, out = np.zeros((slots, 256), np.int64), np.zeros((kernels.GROUP, 8), np.int64), np.zeros(6, np.int64)
    region, ends, verdicts = int(counts.max()) + 16, offsets + counts, []
    scratch = np.empty(kernels.GROUP * region + 4 * int(rows.max()) * width_samples + 16, np.uint8)
    table = np.zeros(kernels.GROUP * kernels.TABLE_SIZE, np.uint8)
    for first in range(0, len(offsets), kernels.GROUP):
        tiles = min(kernels.GROUP, len(offsets) - first)
        for i in range(tiles):
            tile = first + i
            assert kernels._header(data, offsets[tile], ends[tile], rows[tile], width_samples, precision, fast, longest,
                                   maxcode, valoff, mincode, values, kernels.TABLES * i, scans[i], out, tile) == INTACT
        verdicts.append(kernels._walk_group(data, ends[first:first + kernels.GROUP], scans, fast, longest, scratch,
                                            region, table, tiles))
    return verdicts


def grouped_streams() -> list[tuple[str, list[bytes], int, int, int]]:
    """Intact streams the side-by-side walk takes: imagecodecs' tiles (0-padded), and 11 tiles (a group of 8 and
    one of 3) of 45 samples each, their tables' codes of up to 9 and 11 bits in one group, 1- and 0-padded."""
    pick = random.Random(5)
    mixed = [[symbol_stream(5, 9, 1, 0, pick, pad_bit=pad, lengths=(SHORT_CODES, MID_CODES)[i % 2]) for i in range(11)]
             for pad in (1, 0)]
    return [*streams()[:3], *(kind for kind in streams() if "side by side" in kind[0] or "odd" in kind[0]),
            *((f"odd samples, mixed table widths, {pad}-padding", tiles, 5, 9, 14) for pad, tiles in zip((1, 0), mixed))]


@pytest.mark.parametrize("name, tiles, rows, width, bits", grouped_streams(),
                         ids=lambda v: v if isinstance(v, str) else "")
def test_the_side_by_side_walk_finds_intact_tiles_intact(name, tiles, rows, width, bits):
    """Its verdict on intact tiles is what keeps the check fast: none of them walked again (a lane's last sample is
    looked up before the end is checked, so 1-bit padding that is no code of the table is seen as padding)."""
    data, offsets, counts = concatenated(tiles)
    assert group_verdicts(data, offsets, counts, np.full(len(tiles), rows, np.int64), width, bits) == \
        [0] * -(-len(tiles) // 8)


def test_a_stream_is_checked_against_the_tile_it_fills():
    tiles = lj92_tiles(np.full((32, 32), 100, np.uint16), 12, 16)
    data, offsets, counts = concatenated(tiles)
    rows = np.full(len(tiles), 16, np.int64)
    for width, bits, status in ((16, 12, INTACT), (32, 12, SOF_MISMATCH), (16, 14, BAD_SOF)):
        assert compiled(data, offsets, counts, rows, width, bits)[0] == status
    huge = np.full(len(tiles), 1 << 40, np.int64)  # damaged tags: no scratch is sized by them
    assert compiled(data, offsets, counts, huge, 1 << 20, 12) == python_walk(data, offsets, counts, huge, 1 << 20, 12)
    assert compiled(data, offsets, counts, huge, 1 << 20, 12)[0] == SOF_MISMATCH
    cut = counts.copy()
    cut[2] -= 3  # the last tile bytes of tile 2 are not its
    assert compiled(data, offsets, cut, rows, 16, 12)[:2] == python_walk(data, offsets, cut, rows, 16, 12)[:2]
    assert compiled(data, offsets, cut, rows, 16, 12)[1] == 2


def simulated(folder: Path, profile: str, width: int, height: int, n: int = 1, scene: str = "ramp") -> list[str]:
    frames, _ = simulate_burst(resized(load_profile(profile), width, height), scene, n_frames=n, seed=5)
    paths = []
    for i, frame in enumerate(frames):
        paths.append(str(folder / f"{profile}-{width}x{height}-{i}.dng"))
        write_dng(paths[-1], frame.pixels, frame.info, compression="lj92")
    return paths


@pytest.mark.parametrize("profile", ["fullframe-base", "phone-base", "phone-high-iso", "astro-cooled"])
@pytest.mark.parametrize("size", [(300, 200), (514, 262), (256, 256), (40, 30)])
def test_every_intact_simulated_lj92_file_passes(tmp_path, profile, size):
    """Bayer (10-, 12-, 14-bit) and monochrome (16-bit) files, whole tiles and edge tiles padded."""
    (path,) = simulated(tmp_path, profile, *size)
    assert stream_problem(path) is None


def damaged_second_frame(tmp_path) -> tuple[list[str], np.ndarray]:
    """A 3-frame 300×200 LJ92 burst whose second file has a byte changed in a tile, such that the check sees it
    and LibRaw accepts it (the same pixels on two decodes); the files and LibRaw's pixels of that frame."""
    paths = simulated(tmp_path, "fullframe-base", 300, 200, n=3, scene="smooth")
    data, rng = Path(paths[1]).read_bytes(), random.Random(11)
    target = tmp_path / "damaged.dng"
    for _ in range(200):
        bad = bytearray(data)
        bad[rng.randrange(4096, len(data) - 64)] = rng.randrange(256)
        target.write_bytes(bytes(bad))
        try:
            reference = [read_frame(str(target), Overrides(decoder="libraw")).pixels for _ in range(2)]
        except InputError:
            continue
        if stream_problem(str(target)) is not None and np.array_equal(*reference):
            return [paths[0], str(target), paths[2]], reference[0]
    pytest.fail("no damage that LibRaw accepts and the check sees")


def test_a_damaged_later_frame_is_named_and_its_pixels_are_libraws(tmp_path):
    """A byte changed in a tile of the second frame: the check finds it, LibRaw decodes that frame (it
    accepts this damage) and the finding names the file and the tile."""
    files, reference = damaged_second_frame(tmp_path)
    target = files[1]
    found = []
    frames = list(read_burst(files, Overrides(decoder="auto"), on_finding=found.append))
    assert [f.info.path for f in frames] == files
    np.testing.assert_array_equal(frames[1].pixels, reference)
    assert [f.code for f in found] == ["stream_inconsistent"]
    assert found[0].evidence["path"] == target and found[0].evidence["decoder"] == "libraw"
    assert found[0].evidence["reason"] == stream_problem(target)
    assert target in found[0].message and "LJ92 tile" in found[0].message
    for frame, path in zip(frames[::2], files[::2]):  # the intact frames: flashraw's, LibRaw's pixels
        np.testing.assert_array_equal(frame.pixels, read_frame(path, Overrides(decoder="libraw")).pixels)


def test_ptc_fit_names_the_damaged_frame_in_the_result_and_on_screen(tmp_path):
    """The finding reaches ``inputs.findings`` and the text report; the figures are those of the reference run
    (``--decoder libraw``), which reads the same damaged frame the same way."""
    files, _ = damaged_second_frame(tmp_path)
    result = json.loads(CliRunner().invoke(main, ["fit", *files, "--json", "-q"], catch_exceptions=False).output)
    named = [f for f in result["inputs"]["findings"] if f["code"] == "stream_inconsistent"]
    assert [f["evidence"]["path"] for f in named] == [files[1]]
    reference = json.loads(CliRunner().invoke(main, ["fit", *files, "--json", "-q", "--decoder", "libraw"],
                                              catch_exceptions=False).output)
    assert result["summary"] == reference["summary"]
    screen = CliRunner().invoke(main, ["fit", *files], catch_exceptions=False).output
    assert "Stream inconsistent (stream_inconsistent)" in screen and Path(files[1]).name in screen


def test_decoded_values_above_the_bit_depth_are_a_damaged_stream():
    from ptc.ingest.lj92_check import StreamInconsistent, check_decoded_range

    pixels = np.full((4, 6), 16383, np.uint16)
    check_decoded_range("a.dng", pixels, 14)
    check_decoded_range("a.dng", np.full((4, 6), 65535, np.uint16), 16)
    pixels[2, 3] = 16384
    with pytest.raises(StreamInconsistent, match="a.dng: its LJ92 data decode to values up to 16384 DN, above "
                                                 "what 14-bit samples hold"):
        check_decoded_range("a.dng", pixels, 14)


def test_the_warm_up_loads_the_specialization_the_check_uses(tmp_path):
    """bench_fit warms numba's cache with wait_until_loaded: the check must then compile nothing more."""
    from ptc.ingest.lj92_check import wait_until_loaded

    assert wait_until_loaded()
    loaded = list(walk.signatures)
    (path,) = simulated(tmp_path, "phone-base", 40, 30)
    assert stream_problem(path) is None
    assert walk.signatures == loaded


def test_strips_are_as_tall_as_rows_per_strip_says_the_last_one_what_is_left():
    from ptc.ingest.dng_tags import BITS, COMPRESSION, HEIGHT, ROWS_PER_STRIP, STRIP_BYTE_COUNTS, STRIP_OFFSETS, WIDTH
    from ptc.ingest.lj92_check import tile_geometry

    tags = {WIDTH: [100.0], HEIGHT: [250.0], BITS: [12.0], COMPRESSION: [7.0], ROWS_PER_STRIP: [100.0],
            STRIP_OFFSETS: [10.0, 500.0, 900.0], STRIP_BYTE_COUNTS: [490.0, 400.0, 300.0]}
    offsets, counts, rows, width_samples, bits = tile_geometry(tags)
    assert offsets.tolist() == [10, 500, 900] and counts.tolist() == [490, 400, 300]
    assert rows.tolist() == [100, 100, 50] and (width_samples, bits) == (100, 12)
    assert tile_geometry({**tags, COMPRESSION: [1.0]}) is None  # not LJ92: the check does not apply


def test_without_the_compiled_walk_lj92_is_not_proven_and_libraw_decodes_every_frame(tmp_path, monkeypatch):
    """No numba: an LJ92 file cannot be checked, so flashraw does not decode it (LibRaw does, every frame)."""
    import ptc.ingest.lj92_check as check
    import ptc.ingest.raw as raw
    from ptc.ingest import decoders as dec
    from ptc.ingest.limits import DEFAULT_MAX_FRAME_PIXELS

    paths = simulated(tmp_path, "phone-base", 300, 200, n=3, scene="smooth")
    reference = [read_frame(p, Overrides(decoder="libraw")).pixels for p in paths]
    monkeypatch.setattr(check, "walk_kernel", lambda: None)
    monkeypatch.setattr(check, "check_available", lambda: False)
    assert dec.tested_path(paths[0], "auto", DEFAULT_MAX_FRAME_PIXELS) is None
    opened, calls = raw.opened, []
    monkeypatch.setattr(raw, "opened", lambda *a, **k: calls.append(a[0]) or opened(*a, **k))
    frames = list(read_burst(paths, Overrides(decoder="auto")))
    assert sorted(set(calls)) == sorted(paths)
    for frame, pixels in zip(frames, reference):
        np.testing.assert_array_equal(frame.pixels, pixels)


def test_a_file_that_cannot_be_mapped_is_read(tmp_path, monkeypatch):
    import mmap

    from ptc.ingest.dng_tags import dng_raw_tags
    from ptc.ingest.lj92_check import tile_geometry

    (path,) = simulated(tmp_path, "phone-base", 40, 30)
    offsets, counts = tile_geometry(dng_raw_tags(path))[:2]
    data = bytearray(Path(path).read_bytes())
    data[offsets[0] + counts[0] - 3] ^= 0x5A  # the tile's last data byte
    Path(path).write_bytes(bytes(data))
    mapped = stream_problem(path)

    def refused(*args, **kwargs):
        raise OSError("no mmap here")

    monkeypatch.setattr(mmap, "mmap", refused)
    assert stream_problem(path) == mapped and mapped is not None
