"""Benchmark ``ptc fit`` on a 32-frame burst of a 24 MP sensor against the floors it cannot beat.

Run by ``make bench`` (``.venv/bin/python bench/bench_fit.py``). Not a test: it measures, prints a
Markdown table, writes a CSV under ``--out`` and (with ``--docs``) the report ``docs/benchmarks.md``.

What is measured, each in its own subprocess under ``/usr/bin/time -v`` (so the peak RSS is that
measurement's alone), ``--repeat`` times, median wall time of the work itself (interpreter start and
imports excluded; the CLI row is end to end):

* ``read_bytes``   — read every file's bytes into one reused buffer (``readinto``), after a warm-up
  read of all files so they are in the page cache: the I/O floor.
* ``decode_seq``   — ``rawpy.imread(p).raw_image_visible`` copied to uint16, file after file.
* ``decode_2t``    — the same from a 2-thread pool (rawpy releases the GIL while decoding).
* ``ptc_fit``      — ``ptc.pipeline.characterize_files`` (what ``ptc fit`` runs), default threads,
  at N = 8, 16 and 32 frames (first N files) to show memory flat in N.
* ``ptc_cli``      — ``ptc fit FILES --json -q`` end to end (startup, imports, JSON included).
* ``naive_numpy``  — ``np.stack`` of all decoded frames and ``.var(axis=0, ddof=1)``: the approach
  ptc avoids, for its memory.
* ``memmap_read``  — the decode floor of an uncompressed DNG read straight from its strips with
  ``numpy.memmap`` (checked bit-exact against rawpy first): what ptc could do instead of LibRaw.

One ``--profile`` run of ``characterize_files`` (threads = 1 and a timer around every stage, since
cProfile sees only the main thread) shows where ptc's time goes.

The burst (``fullframe-base`` resized to 6000×4000, ramp scene, seed 0) is simulated once into
``--workdir`` and reused while the folder holds the right number of frames and its truth.json.
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import json
import math
import os
import platform
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
PROFILE = "fullframe-base"
WIDTH, HEIGHT = 6000, 4000
N_FRAMES = 32
SEED = 0
SCENE = "ramp"
FRAME_NAME = "frame_{:04d}.dng"
TIME_BINARY = "/usr/bin/time"
TARGET_RATIO = 1.3  # the target: ptc within 1.3× bare decode


# ----------------------------------------------------------------------------------------------
# The burst


def burst_folder(workdir: Path) -> Path:
    return workdir / f"{PROFILE}-{WIDTH}x{HEIGHT}-{SCENE}-seed{SEED}"


def burst_files(folder: Path, n: int = N_FRAMES) -> list[str]:
    return [str(folder / FRAME_NAME.format(i)) for i in range(n)]


def burst_is_complete(folder: Path) -> bool:
    """Whether ``folder`` holds exactly the burst's frames (right count and size) and truth.json."""
    frames = sorted(folder.glob("frame_[0-9][0-9][0-9][0-9].dng"))
    if len(frames) != N_FRAMES or not (folder / "truth.json").is_file():
        return False
    sizes = {f.stat().st_size for f in frames}
    return len(sizes) == 1 and sizes.pop() > 2 * WIDTH * HEIGHT


def ensure_burst(workdir: Path) -> Path:
    """Simulate the burst into the work dir unless it is already there; returns its folder.

    Frames are drawn and written one at a time (the simulator keeps only its expected-signal
    maps), so memory stays O(one frame).
    """
    folder = burst_folder(workdir)
    if burst_is_complete(folder):
        print(f"burst: reusing {N_FRAMES} frames in {folder}", flush=True)
        return folder
    from ptc.simulate import load_profile, simulate_burst, write_dng
    from ptc.simulate.profiles import resized

    folder.mkdir(parents=True, exist_ok=True)
    for stale in folder.glob("frame_*.dng"):
        stale.unlink()
    sensor = resized(load_profile(PROFILE), WIDTH, HEIGHT)
    frames, truth = simulate_burst(sensor, SCENE, N_FRAMES, SEED)
    start = time.perf_counter()
    for index, frame in enumerate(frames):
        write_dng(folder / FRAME_NAME.format(index), frame.pixels, frame.info, force=True)
        print(f"burst: wrote frame {index + 1}/{N_FRAMES} ({time.perf_counter() - start:.0f} s)", flush=True)
    (folder / "truth.json").write_text(truth.to_json(), encoding="utf-8")
    return folder


# ----------------------------------------------------------------------------------------------
# Measurements: each runs in a child process (``--child KIND``) and reports JSON to ``--result``.


def warm_page_cache(paths: list[str]) -> None:
    """Read every file once (untimed) so the timed pass reads from the page cache."""
    for p in paths:
        with open(p, "rb") as handle:
            while handle.read(1 << 24):
                pass


def decode_rawpy(path: str):
    """The bare LibRaw decode: ``raw_image_visible`` copied to an owned uint16 array."""
    import numpy as np
    import rawpy

    with rawpy.imread(path) as raw:
        return np.array(raw.raw_image_visible, dtype=np.uint16, copy=True)


def dng_strip_layout(path: str) -> tuple[int, tuple[int, int]]:
    """(byte offset, (height, width)) of an uncompressed, little-endian 16-bit DNG whose strips are
    contiguous; ValueError for anything else (compressed, tiled, other bit depth, gaps)."""
    import tifffile

    with tifffile.TiffFile(path) as tif:
        page = tif.pages.first
        offsets, counts = page.dataoffsets, page.databytecounts
        if (page.compression != 1 or page.bitspersample != 16 or tif.byteorder != "<"
                or page.is_tiled or page.samplesperpixel != 1):
            raise ValueError(f"{path}: not an uncompressed little-endian 16-bit mosaic")
        if any(offsets[i] + counts[i] != offsets[i + 1] for i in range(len(offsets) - 1)):
            raise ValueError(f"{path}: strips are not contiguous")
        height, width = page.shape[:2]
        if sum(counts) != 2 * height * width:
            raise ValueError(f"{path}: strip bytes do not match the image size")
        return offsets[0], (height, width)


def decode_memmap(path: str):
    """An uncompressed DNG's pixels read straight from its strips (numpy.memmap, then copied)."""
    import numpy as np

    offset, shape = dng_strip_layout(path)
    return np.array(np.memmap(path, dtype="<u2", mode="r", offset=offset, shape=shape), dtype=np.uint16)


def bounded_pool_map(function, items, threads: int):
    """``function`` over ``items`` in a thread pool, in order, at most ``threads + 1`` results in flight
    (the same scheme as ``ptc.pipeline.decode_frames``)."""
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=threads) as pool:
        pending: deque = deque()
        for item in items:
            pending.append(pool.submit(function, item))
            if len(pending) > threads:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()


def child_read_bytes(paths: list[str]) -> dict:
    size = max(os.path.getsize(p) for p in paths)
    buffer = bytearray(size)
    view = memoryview(buffer)
    start = time.perf_counter()
    total = 0
    for p in paths:
        with open(p, "rb", buffering=0) as handle:
            total += handle.readinto(view)
    return {"seconds": time.perf_counter() - start, "bytes": total}


def child_decode(paths: list[str], threads: int, decoder) -> dict:
    start = time.perf_counter()
    checksum = 0
    if threads <= 1:
        for p in paths:
            checksum += int(decoder(p)[0, 0])
    else:
        for pixels in bounded_pool_map(decoder, paths, threads):
            checksum += int(pixels[0, 0])
    return {"seconds": time.perf_counter() - start, "checksum": checksum}


def child_verify_memmap(paths: list[str]) -> dict:
    """Whether the strip reader gives exactly rawpy's ``raw_image_visible`` for every file."""
    import numpy as np

    mismatched = [p for p in paths if not np.array_equal(decode_memmap(p), decode_rawpy(p))]
    return {"seconds": 0.0, "files": len(paths), "bit_exact": not mismatched, "mismatched": mismatched}


def child_naive(paths: list[str]) -> dict:
    import numpy as np

    start = time.perf_counter()
    frames = [decode_rawpy(p) for p in paths]
    stack = np.stack(frames)
    del frames
    variance = stack.var(axis=0, ddof=1)
    return {"seconds": time.perf_counter() - start, "mean_variance": float(variance.mean())}


def child_ptc_fit(paths: list[str], result_json: str | None) -> dict:
    from ptc.pipeline import characterize_files

    start = time.perf_counter()
    result = characterize_files(paths)
    seconds = time.perf_counter() - start
    text = result.to_json()
    if result_json:
        Path(result_json).write_text(text, encoding="utf-8")
    return {"seconds": seconds, **accuracy(json.loads(text))}


def accuracy(result: dict) -> dict:
    """Gain and read noise from a ptc.fit/1 result, and the pixels behind the used points."""
    summary = result["summary"]
    pixels_used = sum(p["n_pixels"] for c in result["channels"] for p in c["points"] if p["used"])
    return {"gain_e_per_dn": summary["gain_e_per_dn"]["value"],
            "gain_stderr": summary["gain_e_per_dn"]["stderr"],
            "read_noise_e": summary["read_noise_e"]["value"],
            "read_noise_stderr": summary["read_noise_e"]["stderr"],
            "pixels_used": pixels_used, "n_frames": result["inputs"]["n_frames"]}


# --- what-if prototypes: ptc's own pipeline with one stage swapped, to measure a proposed fix ---


def patch_info_once() -> None:
    """Prototype: do not unpack every file up front just for its metadata (``read_info``).

    ptc.pipeline.characterize_files calls ``read_info`` (a full LibRaw unpack) on every file before
    decoding it again. Here only the first file is opened; the others reuse its FrameInfo (the
    grouping check would then run on the infos of the decoded frames instead).
    """
    import dataclasses

    import ptc.pipeline as pipeline

    real, cache = pipeline.read_info, {}

    def read_info_once(path, overrides=None):
        if "info" not in cache:
            cache["info"] = real(path) if overrides is None else real(path, overrides)
        return dataclasses.replace(cache["info"], path=str(path))

    pipeline.read_info = read_info_once


def patch_memmap_frames() -> None:
    """Prototype: read uncompressed DNG pixels straight from the strips (metadata parsed once)."""
    import dataclasses

    import ptc.pipeline as pipeline
    from ptc.ingest import Frame

    real, cache = pipeline.read_frame, {}

    def read_frame_memmap(path, overrides=None):
        if "info" not in cache:
            cache["info"] = (real(path) if overrides is None else real(path, overrides)).info
        return Frame(info=dataclasses.replace(cache["info"], path=str(path)), pixels=decode_memmap(str(path)))

    pipeline.read_frame = read_frame_memmap


class BlockedExactMoments:
    """Prototype of a faster ExactMoments: the same exact sums with half the memory traffic.

    Σx in uint32 (exact while N·max < 2³²: 262 143 frames at 14 bit) and Σx² in a uint32 block
    that is flushed into the uint64 total every ``block`` frames (block = ⌊(2³²−1)/max²⌋: 16 frames
    at 14 bit, 1 at 16 bit), in 64 Ki-pixel tiles. Per frame it touches 2 + 4·2 + 4·2 bytes per
    pixel instead of 2 + 8·2 + 8·2; the uint64 pass happens once per block.
    """

    def __init__(self, shape, max_value=(1 << 14) - 1, tile=1 << 16):
        import numpy as np

        self.shape = tuple(shape)
        self.n_frames = 0
        self.max_value = max_value
        self.block = max(1, (2 ** 32 - 1) // max(max_value, 1) ** 2)
        self.tile = tile
        self.sum_x32 = np.zeros(self.shape, np.uint32)
        self.sum_x2_block = np.zeros(self.shape, np.uint32)
        self.sum_x2_total = np.zeros(self.shape, np.uint64)
        self.in_block = 0
        self._square = np.empty(tile, np.uint32)

    def add(self, pixels) -> None:
        import numpy as np

        if int(pixels.max()) > self.max_value:
            raise ValueError("prototype assumes ≤ 14-bit data")
        flat = np.ascontiguousarray(pixels).reshape(-1)
        s1, s2 = self.sum_x32.reshape(-1), self.sum_x2_block.reshape(-1)
        for start in range(0, flat.size, self.tile):
            tile = flat[start:start + self.tile]
            sq = self._square[:tile.size]
            np.multiply(tile, tile, out=sq, dtype=np.uint32)
            part1, part2 = s1[start:start + tile.size], s2[start:start + tile.size]
            np.add(part1, tile, out=part1, casting="unsafe")
            np.add(part2, sq, out=part2)
        self.n_frames += 1
        self.in_block += 1
        if self.in_block == self.block:
            self._flush()

    def _flush(self) -> None:
        import numpy as np

        total, block = self.sum_x2_total.reshape(-1), self.sum_x2_block.reshape(-1)
        for start in range(0, total.size, self.tile):
            part = total[start:start + self.tile]
            np.add(part, block[start:start + self.tile], out=part, casting="unsafe")
        self.sum_x2_block[...] = 0
        self.in_block = 0

    @property
    def sum_x(self):
        import numpy as np

        return self.sum_x32.astype(np.int64)

    @property
    def sum_x2(self):
        if self.in_block:
            self._flush()
        return self.sum_x2_total

    def count(self):
        return self.n_frames

    def mean(self):
        return self.sum_x32 / float(self.n_frames)

    def variance(self):
        import numpy as np

        n = self.n_frames
        s1 = self.sum_x
        return (n * self.sum_x2.astype(np.int64) - s1 * s1) / float(n * (n - 1))


def patch_blocked_moments() -> None:
    """Prototype: accumulate with :class:`BlockedExactMoments` (checked exact against ExactMoments)."""
    import ptc.accumulate as acc

    real = acc.moments_for

    def moments_for(pixels):
        if pixels.dtype == "uint16":
            return BlockedExactMoments(pixels.shape)
        return real(pixels)

    acc.moments_for = moments_for


def cached_channel_signal():
    """Prototype of ``ptc.accumulate.masked_channel_signal`` for integer frames: the mask is the
    same for every frame, so its per-position counts are computed once, and the masked sums are
    exact int64 sums instead of float64 (same result, to the last bit, on this burst)."""
    import numpy as np

    from ptc.cfa import channel_positions

    cache: dict = {}

    def masked_channel_signal(frame, mask):
        info = frame.info
        if frame.pixels.dtype.kind == "f":
            return real(frame, mask)
        rows, cols = info.period
        if cache.get("mask") is not mask:
            cache["mask"] = mask
            cache["counts"] = {(r, c): int(np.count_nonzero(mask[r::rows, c::cols]))
                               for r in range(rows) for c in range(cols)}
        counts = cache["counts"]
        out = []
        for positions in channel_positions(info):
            total = sum(int(np.sum(frame.pixels[r::rows, c::cols], where=mask[r::rows, c::cols], dtype=np.int64))
                        - info.black_level_dn[r][c] * counts[r, c] for r, c in positions)
            count = sum(counts[r, c] for r, c in positions)
            out.append(total / count if count else float("nan"))
        return out

    import ptc.accumulate as acc

    real = acc.masked_channel_signal
    return masked_channel_signal


def patch_channel_signal() -> None:
    import ptc.accumulate as acc

    acc.masked_channel_signal = cached_channel_signal()


WHATIFS = {
    "whatif_info_once": (patch_info_once,),
    "whatif_memmap": (patch_info_once, patch_memmap_frames),
    "whatif_memmap_blocked": (patch_info_once, patch_memmap_frames, patch_blocked_moments),
    "whatif_all": (patch_info_once, patch_memmap_frames, patch_blocked_moments, patch_channel_signal),
}


def child_whatif(kind: str, paths: list[str]) -> dict:
    for patch in WHATIFS[kind]:
        patch()
    return child_ptc_fit(paths, None)


def child_check_blocked(paths: list[str]) -> dict:
    """Whether BlockedExactMoments gives exactly ExactMoments' sums on the first 20 frames
    (one flush at 16 plus a partial block)."""
    import numpy as np

    from ptc.stats import ExactMoments

    frames = paths[:20]
    first = decode_rawpy(frames[0])
    exact, blocked = ExactMoments(first.shape), BlockedExactMoments(first.shape)
    for p in frames:
        pixels = decode_rawpy(p)
        exact.add(pixels)
        blocked.add(pixels)
    same = bool(np.array_equal(exact.sum_x, blocked.sum_x) and np.array_equal(exact.sum_x2, blocked.sum_x2)
                and np.array_equal(exact.variance(), blocked.variance()))
    return {"seconds": 0.0, "frames": len(frames), "exact": same}


def child_add_tiles(paths: list[str]) -> dict:
    """ms per 24 MP frame of ExactMoments.add at several TILE_PIXELS, and of the blocked prototype
    (4 decoded frames added twice, best pass; the first pass pays the page faults of new sums)."""
    import ptc.stats as stats

    frames = [decode_rawpy(p) for p in paths[:4]]
    out = {}

    def best_ms(make):
        moments, times = make(), []
        for _ in range(2):
            start = time.perf_counter()
            for pixels in frames:
                moments.add(pixels)
            times.append((time.perf_counter() - start) / len(frames) * 1e3)
        return {"first_pass_ms": times[0], "best_ms": min(times)}

    default = stats.TILE_PIXELS
    for tile in (1 << 12, 1 << 14, 1 << 16, 1 << 18, 1 << 20, frames[0].size):
        stats.TILE_PIXELS = tile
        out[f"ExactMoments.add tile={tile}"] = best_ms(lambda: stats.ExactMoments(frames[0].shape))
    stats.TILE_PIXELS = default
    out["BlockedExactMoments.add tile=65536"] = best_ms(lambda: BlockedExactMoments(frames[0].shape))

    from ptc.accumulate import masked_channel_signal, reference_mask
    from ptc.ingest import read_frame

    decoded = [read_frame(p) for p in paths[:4]]
    mask = reference_mask(decoded[0])
    fast = cached_channel_signal()
    for name, function in (("masked_channel_signal (ptc)", masked_channel_signal),
                           ("masked_channel_signal, cached counts + int64 sums", fast)):
        times = []
        for _ in range(2):
            start = time.perf_counter()
            values = [function(f, mask) for f in decoded]
            times.append((time.perf_counter() - start) / len(decoded) * 1e3)
        out[name] = {"first_pass_ms": times[0], "best_ms": min(times)}
    same = [masked_channel_signal(f, mask) for f in decoded] == [fast(f, mask) for f in decoded]
    return {"seconds": 0.0, "add_ms": out, "channel_signal_identical": same, "values": values[0]}


# --- where ptc's time goes ---


class StageTimer:
    """Seconds spent inside wrapped functions, summed per label (thread-safe; nested calls count
    in both labels)."""

    def __init__(self):
        import threading

        self.seconds: dict[str, float] = {}
        self.calls: dict[str, int] = {}
        self._lock = threading.Lock()

    def record(self, label: str, seconds: float) -> None:
        with self._lock:
            self.seconds[label] = self.seconds.get(label, 0.0) + seconds
            self.calls[label] = self.calls.get(label, 0) + 1

    def wrap(self, owner, name: str, label: str) -> None:
        import functools

        function = getattr(owner, name)

        @functools.wraps(function)
        def timed(*args, **kwargs):
            start = time.perf_counter()
            try:
                return function(*args, **kwargs)
            finally:
                self.record(label, time.perf_counter() - start)

        setattr(owner, name, timed)

    def wrap_generator(self, owner, name: str, label: str) -> None:
        """Time spent in each ``next()`` of a generator function (the main thread waiting on it)."""
        function = getattr(owner, name)

        def timed(*args, **kwargs):
            iterator = function(*args, **kwargs)
            while True:
                start = time.perf_counter()
                try:
                    item = next(iterator)
                except StopIteration:
                    self.record(label, time.perf_counter() - start)
                    return
                self.record(label, time.perf_counter() - start)
                yield item

        setattr(owner, name, timed)


class TimedRaw:
    """A RawPy stand-in that times ``unpack`` (LibRaw's decode) and delegates everything else."""

    def __init__(self, raw, timer: StageTimer):
        self._raw, self._timer = raw, timer

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._raw.close()
        return False

    def unpack(self):
        start = time.perf_counter()
        try:
            return self._raw.unpack()
        finally:
            self._timer.record("LibRaw unpack (rawpy, any thread)", time.perf_counter() - start)

    def __getattr__(self, name):
        return getattr(self._raw, name)


def child_profile(paths: list[str]) -> dict:
    """One characterize_files run with a timer around every stage, plus cProfile of the main thread."""
    import cProfile
    import io
    import pstats
    import types

    import rawpy

    import ptc.accumulate as acc
    import ptc.estimate as est
    import ptc.ingest as ingest
    import ptc.ingest.raw as raw_reader
    import ptc.pipeline as pipeline
    from ptc.stats import ExactMoments

    timer = StageTimer()
    real_imread = rawpy.imread
    proxy = types.SimpleNamespace(**{k: getattr(rawpy, k) for k in dir(rawpy) if not k.startswith("__")})
    proxy.imread = lambda path: TimedRaw(real_imread(path), timer)
    raw_reader.rawpy = proxy

    timer.wrap(pipeline, "read_info", "1 read_info: every file, before decoding (main thread)")
    timer.wrap_generator(pipeline, "decode_frames", "2 main thread waiting for the next decoded frame")
    timer.wrap(pipeline, "read_frame", "2a read_frame (decode threads, summed)")
    timer.wrap(ingest, "_is_dng", "   ingest._is_dng: tifffile opens the file (any thread)")
    timer.wrap(raw_reader, "exif_settings", "   exif_settings: exifread (any thread)")
    timer.wrap(raw_reader, "pixels", "   raw.pixels: copy of raw_image_visible (any thread)")
    timer.wrap(raw_reader, "cfa_tile", "   raw.cfa_tile (any thread)")
    timer.wrap(ExactMoments, "add", "3 accumulate: ExactMoments.add")
    timer.wrap(acc, "reference_mask", "3 accumulate: reference_mask (first frame)")
    timer.wrap(acc, "masked_channel_signal", "3 accumulate: masked_channel_signal")
    timer.wrap(acc, "_check_not_all_saturated", "3 accumulate: _check_not_all_saturated")
    timer.wrap(pipeline, "channel_points", "4 estimate: channel_points (total)")
    timer.wrap(ExactMoments, "mean", "4 estimate: moments.mean (full frame float64)")
    timer.wrap(ExactMoments, "variance", "4 estimate: moments.variance (full frame float64)")
    timer.wrap(est, "neighbour_mean", "4 estimate: neighbour_mean (full frame float64)")
    timer.wrap(est, "channel_values", "4 estimate: channel_values (strided copies)")
    timer.wrap(est, "channel_black_dn", "4 estimate: channel_black_dn")
    timer.wrap(est, "_bin_channel", "4 estimate: _bin_channel (quantile, bincount, masks)")
    timer.wrap(pipeline, "fit_points", "5 fit: fit_points")
    timer.wrap(pipeline, "describe_inputs", "5 describe_inputs")

    profiler = cProfile.Profile()
    start = time.perf_counter()
    profiler.enable()
    result = pipeline.characterize_files(paths)
    profiler.disable()
    total = time.perf_counter() - start
    start = time.perf_counter()
    result.to_json()
    timer.record("6 result.to_json", time.perf_counter() - start)
    stream = io.StringIO()
    pstats.Stats(profiler, stream=stream).sort_stats("tottime").print_stats(18)
    return {"seconds": total, "stages": timer.seconds, "calls": timer.calls,
            "cprofile_main_thread": stream.getvalue()}


def run_child(args: argparse.Namespace) -> None:
    paths = burst_files(Path(args.folder), args.n)
    warm_page_cache(paths)
    kind = args.child
    if kind == "read_bytes":
        out = child_read_bytes(paths)
    elif kind == "decode_seq":
        out = child_decode(paths, 1, decode_rawpy)
    elif kind == "decode_2t":
        out = child_decode(paths, 2, decode_rawpy)
    elif kind == "memmap_read":
        out = child_decode(paths, 1, decode_memmap)
    elif kind == "verify_memmap":
        out = child_verify_memmap(paths)
    elif kind == "check_blocked":
        out = child_check_blocked(paths)
    elif kind == "add_tiles":
        out = child_add_tiles(paths)
    elif kind == "naive_numpy":
        out = child_naive(paths)
    elif kind == "ptc_fit":
        out = child_ptc_fit(paths, args.result_json)
    elif kind in WHATIFS:
        out = child_whatif(kind, paths)
    elif kind == "profile":
        out = child_profile(paths)
    else:
        raise SystemExit(f"unknown child {kind}")
    Path(args.result).write_text(json.dumps(out), encoding="utf-8")


# ----------------------------------------------------------------------------------------------
# The parent: run every measurement in its own process under /usr/bin/time -v


#: (key, label, child kind, frames)
MEASUREMENTS = [
    ("read_bytes", "read bytes (page cache, readinto)", "read_bytes", 32),
    ("decode_seq", "bare decode rawpy, sequential", "decode_seq", 32),
    ("decode_2t", "bare decode rawpy, 2 threads", "decode_2t", 32),
    ("memmap_read", "strip read numpy.memmap, sequential", "memmap_read", 32),
    ("ptc_fit_8", "ptc fit (characterize_files), N = 8", "ptc_fit", 8),
    ("ptc_fit_16", "ptc fit (characterize_files), N = 16", "ptc_fit", 16),
    ("ptc_fit_32", "ptc fit (characterize_files), N = 32", "ptc_fit", 32),
    ("ptc_cli_32", "`ptc fit --json` CLI end to end, N = 32", "ptc_cli", 32),
    ("naive_numpy", "naive np.stack + var(axis=0, ddof=1)", "naive_numpy", 32),
    ("whatif_info_once", "what-if: ptc without the up-front read_info unpack", "whatif_info_once", 32),
    ("whatif_memmap", "what-if: + strip reader instead of LibRaw", "whatif_memmap", 32),
    ("whatif_memmap_blocked", "what-if: + uint32 blocked sums", "whatif_memmap_blocked", 32),
    ("whatif_all", "what-if: + cached-count int64 channel means", "whatif_all", 32),
]

FRAME_BYTES = WIDTH * HEIGHT * 2


def ensure_time_binary() -> None:
    if Path(TIME_BINARY).exists():
        return
    print(f"{TIME_BINARY} missing: installing the 'time' package", flush=True)
    subprocess.run(["apt-get", "install", "-y", "time"], check=False, stdout=subprocess.DEVNULL)
    if not Path(TIME_BINARY).exists():
        raise SystemExit(f"{TIME_BINARY} is needed for peak memory (apt-get install -y time)")


def parse_time_v(text: str) -> tuple[float, float]:
    """(elapsed wall seconds, max RSS in MB) from GNU time -v output."""
    rss = re.search(r"Maximum resident set size \(kbytes\): (\d+)", text)
    elapsed = re.search(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): ([\d:.]+)", text)
    if not rss or not elapsed:
        raise RuntimeError(f"cannot parse /usr/bin/time -v output:\n{text[-2000:]}")
    seconds = 0.0
    for part in elapsed.group(1).split(":"):
        seconds = seconds * 60 + float(part)
    return seconds, int(rss.group(1)) / 1024.0


def run_measurement(kind: str, n: int, folder: Path, scratch: Path) -> dict:
    """Run one measurement in a fresh process; returns the child's JSON plus wall and peak RSS."""
    result = scratch / f"{kind}-{n}.json"
    result.unlink(missing_ok=True)
    if kind == "ptc_cli":
        files = burst_files(folder, n)
        warm_page_cache(files)
        ptc = Path(sys.executable).with_name("ptc")
        fit_json = scratch / "cli-result.json"
        command = [TIME_BINARY, "-v", str(ptc) if ptc.exists() else "ptc", "fit", *files, "--json", "-q"]
        with open(fit_json, "w", encoding="utf-8") as stdout:
            proc = subprocess.run(command, stdout=stdout, stderr=subprocess.PIPE, text=True)
        if proc.returncode:
            raise RuntimeError(f"ptc fit failed:\n{proc.stderr[-3000:]}")
        wall, rss = parse_time_v(proc.stderr)
        return {"seconds": wall, "process_wall_s": wall, "max_rss_mb": rss,
                **accuracy(json.loads(fit_json.read_text(encoding="utf-8")))}
    command = [TIME_BINARY, "-v", sys.executable, str(Path(__file__).resolve()), "--child", kind,
               "--folder", str(folder), "--n", str(n), "--result", str(result)]
    if kind == "ptc_fit":
        command += ["--result-json", str(scratch / f"ptc-result-{n}.json")]
    proc = subprocess.run(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    if proc.returncode:
        raise RuntimeError(f"child {kind} failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}")
    wall, rss = parse_time_v(proc.stderr)
    out = json.loads(result.read_text(encoding="utf-8"))
    out.update(process_wall_s=wall, max_rss_mb=rss)
    return out


def machine_info() -> dict:
    import numpy
    import rawpy

    def first(pattern: str, path: str) -> str:
        try:
            match = re.search(pattern, Path(path).read_text(encoding="utf-8", errors="replace"), re.M)
        except OSError:
            return "?"
        return match.group(1).strip() if match else "?"

    mem_kb = first(r"^MemTotal:\s+(\d+)", "/proc/meminfo")
    return {
        "date": dt.datetime.now().astimezone().isoformat(timespec="seconds"),
        "nproc": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
        "ram_gb": round(int(mem_kb) / 1024 ** 2, 1) if mem_kb.isdigit() else "?",
        "cpu": first(r"^model name\s*:\s*(.+)$", "/proc/cpuinfo"),
        "kernel": platform.release(),
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "rawpy": rawpy.__version__,
        "libraw": ".".join(map(str, rawpy.libraw_version)),
        "openblas_coretype": os.environ.get("OPENBLAS_CORETYPE", "(not set)"),
    }


def median(values: list[float]) -> float:
    return statistics.median(values) if values else math.nan


def summarize(runs: dict[str, list[dict]]) -> dict[str, dict]:
    out = {}
    for key, label, kind, n in MEASUREMENTS:
        if key not in runs:
            continue
        rows = runs[key]
        seconds = [r["seconds"] for r in rows]
        out[key] = {"label": label, "kind": kind, "n_frames": n, "runs": len(rows),
                    "median_s": median(seconds), "min_s": min(seconds), "max_s": max(seconds),
                    "median_process_s": median([r["process_wall_s"] for r in rows]),
                    "peak_rss_mb": max(r["max_rss_mb"] for r in rows),
                    "median_rss_mb": median([r["max_rss_mb"] for r in rows])}
    return out


def ratio(summary: dict, top: str, bottom: str) -> float:
    if top in summary and bottom in summary and summary[bottom]["median_s"] > 0:
        return summary[top]["median_s"] / summary[bottom]["median_s"]
    return math.nan


def accuracy_rows(runs: dict[str, list[dict]], truth: dict) -> list[dict]:
    rows = []
    for key, label, kind, n in MEASUREMENTS:
        if kind not in ("ptc_fit", "ptc_cli") and not kind.startswith("whatif") or key not in runs:
            continue
        r = runs[key][0]
        gain, k_true = r["gain_e_per_dn"], truth["gain_e_per_dn"]
        noise, noise_true = r["read_noise_e"], truth["read_noise_e"]
        bound = math.sqrt(2.0 / ((r["n_frames"] - 1) * r["pixels_used"]))
        rows.append({"key": key, "n_frames": r["n_frames"], "pixels_used": r["pixels_used"],
                     "gain": gain, "gain_rel_err": gain / k_true - 1, "gain_rel_stderr": r["gain_stderr"] / gain,
                     "gain_bound": bound, "gain_err_over_bound": (gain / k_true - 1) / bound,
                     "read_noise": noise, "read_noise_rel_err": noise / noise_true - 1,
                     "read_noise_rel_stderr": r["read_noise_stderr"] / noise,
                     "read_noise_err_over_stderr": (noise - noise_true) / r["read_noise_stderr"]})
    return rows


def fmt(x: float, digits: int = 2) -> str:
    return "–" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{digits}f}"


def markdown_tables(summary: dict, acc: list[dict], extras: dict) -> str:
    lines = ["| measurement | N | runs | median s | min–max s | × read bytes | × decode seq | × decode 2t "
             "| peak RSS MB | RSS / frame |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for key, row in summary.items():
        lines.append(
            f"| {row['label']} | {row['n_frames']} | {row['runs']} | {fmt(row['median_s'])} "
            f"| {fmt(row['min_s'])}–{fmt(row['max_s'])} | {fmt(ratio(summary, key, 'read_bytes'), 1)} "
            f"| {fmt(ratio(summary, key, 'decode_seq'))} | {fmt(ratio(summary, key, 'decode_2t'))} "
            f"| {row['peak_rss_mb']:.0f} | {row['peak_rss_mb'] * 2 ** 20 / FRAME_BYTES:.1f} |")
    lines += ["", f"Frame = {WIDTH}×{HEIGHT} uint16 = {FRAME_BYTES / 2 ** 20:.1f} MiB; 'RSS / frame' = peak RSS in "
              "frames (a bare Python + numpy + rawpy process is included in every peak).", ""]
    lines += ["| run | N | pixels used P | gain e-/DN | gain err | ptc stderr | bound √(2/((N−1)P)) "
              "| err / bound | read noise e- | read-noise err | ptc stderr | err / stderr |",
              "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for a in acc:
        lines.append(
            f"| {a['key']} | {a['n_frames']} | {a['pixels_used']:,} | {a['gain']:.5f} | {100 * a['gain_rel_err']:+.3f} % "
            f"| {100 * a['gain_rel_stderr']:.3f} % | {100 * a['gain_bound']:.3f} % | {a['gain_err_over_bound']:+.1f} "
            f"| {a['read_noise']:.4f} | {100 * a['read_noise_rel_err']:+.3f} % | {100 * a['read_noise_rel_stderr']:.3f} % "
            f"| {a['read_noise_err_over_stderr']:+.1f} |")
    if extras.get("add_ms"):
        lines += ["", "| per-frame accumulate step (24 MP frame, 4 frames × 2 passes) | first pass ms/frame "
                  "| best pass ms/frame |",
                  "|---|---:|---:|"]
        for name, v in extras["add_ms"].items():
            lines.append(f"| {name} | {v['first_pass_ms']:.0f} | {v['best_ms']:.0f} |")
    return "\n".join(lines)


def profile_table(profile: dict) -> str:
    total = profile["seconds"]
    lines = [f"One `characterize_files` run, N = 32, default 2 decode threads: **{total:.2f} s** wall. "
             "Stages numbered 1–6 run in the main thread in that order (their shares add up to about the "
             "wall time); 2a and the indented rows run in the decode threads and are summed over threads.",
             "", "| stage | seconds | calls | share of wall |", "|---|---:|---:|---:|"]
    for label, seconds in sorted(profile["stages"].items(), key=lambda kv: kv[0]):
        lines.append(f"| {label.strip()} | {seconds:.2f} | {profile['calls'][label]} | {100 * seconds / total:.0f} % |")
    return "\n".join(lines)


ANALYSIS_HEADING = "## Analysis"


def write_docs(path: Path, info: dict, command: str, repeat: int, table: str, ratios: str, profile: dict | None,
               checks: dict) -> None:
    """Write the benchmark report; a hand-written ``## Analysis`` section already there is kept."""
    analysis = f"{ANALYSIS_HEADING}\n\n(not written yet)\n"
    if path.exists():
        old = path.read_text(encoding="utf-8")
        if ANALYSIS_HEADING in old:
            analysis = old[old.index(ANALYSIS_HEADING):]
    machine = (f"- machine: {info['nproc']} CPUs available (nproc), {info['ram_gb']} GB RAM, {info['cpu']}, "
               f"Linux {info['kernel']}\n"
               f"- Python {info['python']}, numpy {info['numpy']}, rawpy {info['rawpy']} (LibRaw {info['libraw']}), "
               f"OPENBLAS_CORETYPE {info['openblas_coretype']}\n"
               f"- date: {info['date']}\n"
               f"- command: `{command}`\n"
               f"- runs: each measurement {repeat}× in a fresh process (rounds interleaved), median wall time of "
               "the work (process start and imports excluded, except the CLI row); peak memory from "
               "`/usr/bin/time -v` (maximum resident set size). The machine is shared and noisy: compare the "
               "medians and ratios of one run, not across runs.\n"
               f"- data: {N_FRAMES} uncompressed DNGs, {WIDTH}×{HEIGHT} (24 MP) 14-bit RGGB, simulated from the "
               f"`{PROFILE}` profile (ramp scene, seed {SEED}), {FRAME_BYTES / 1e6:.0f} MB each, read from the page "
               "cache: every process reads all its files once, untimed, before it starts the clock.\n"
               f"- checks: strip reader bit-exact against rawpy on all {N_FRAMES} files: "
               f"**{checks.get('memmap_bit_exact')}**; uint32 blocked sums equal ExactMoments' on 20 frames: "
               f"**{checks.get('blocked_exact')}**; cached-count channel means identical to ptc's: "
               f"**{checks.get('channel_signal_identical')}**.\n")
    text = ["# Benchmarks: `ptc fit` on 32 × 24 MP", "",
            "Made by `bench/bench_fit.py` (`make bench`); everything above the Analysis section is rewritten "
            "by each run.", "", "## Setup", "", machine, "## Results", "", table, "", "## Ratios", "", ratios, ""]
    if profile:
        text += ["## Where ptc's time goes", "", profile_table(profile), "",
                 "cProfile, main thread only (the decode threads are invisible to it), top functions by own time:",
                 "", "```", "\n".join(profile["cprofile_main_thread"].strip().splitlines()[:40]), "```", ""]
    path.write_text("\n".join(text) + "\n" + analysis, encoding="utf-8")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/ptc-bench"),
                        help="where the simulated burst is cached (default /tmp/ptc-bench)")
    parser.add_argument("--out", type=Path, default=HERE / "out", help="folder for the CSVs (default bench/out/)")
    parser.add_argument("--repeat", type=int, default=3, help="runs of each measurement (default 3)")
    parser.add_argument("--docs", type=Path, default=REPO / "docs" / "benchmarks.md",
                        help="report to write (default docs/benchmarks.md)")
    parser.add_argument("--no-docs", action="store_true", help="do not write the report")
    parser.add_argument("--only", nargs="*", default=None, help="measurement keys to run (default all)")
    parser.add_argument("--no-profile", action="store_true", help="skip the stage profile run")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    parser.add_argument("--folder", help=argparse.SUPPRESS)
    parser.add_argument("--n", type=int, default=N_FRAMES, help=argparse.SUPPRESS)
    parser.add_argument("--result", help=argparse.SUPPRESS)
    parser.add_argument("--result-json", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        run_child(args)
        return

    command = " ".join([sys.executable, *sys.argv])
    ensure_time_binary()
    folder = ensure_burst(args.workdir)
    truth = json.loads((folder / "truth.json").read_text(encoding="utf-8"))
    args.out.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix="run-", dir=args.workdir))
    selected = [m for m in MEASUREMENTS if args.only is None or m[0] in args.only]

    checks = {}
    print("check: strip reader vs rawpy on every frame …", flush=True)
    verify = run_measurement("verify_memmap", N_FRAMES, folder, scratch)
    checks["memmap_bit_exact"] = "yes" if verify["bit_exact"] else f"NO ({len(verify['mismatched'])} files differ)"
    blocked = run_measurement("check_blocked", N_FRAMES, folder, scratch)
    checks["blocked_exact"] = "yes" if blocked["exact"] else "NO"
    print(f"check: memmap bit-exact {checks['memmap_bit_exact']}, blocked sums exact {checks['blocked_exact']}",
          flush=True)
    extras = run_measurement("add_tiles", N_FRAMES, folder, scratch)
    checks["channel_signal_identical"] = "yes" if extras["channel_signal_identical"] else "NO"

    runs: dict[str, list[dict]] = {}
    for round_ in range(args.repeat):
        for key, label, kind, n in selected:
            if kind.startswith("whatif") and not verify["bit_exact"]:
                continue
            out = run_measurement(kind, n, folder, scratch)
            runs.setdefault(key, []).append(out)
            print(f"[{round_ + 1}/{args.repeat}] {label}: {out['seconds']:.2f} s, peak RSS "
                  f"{out['max_rss_mb']:.0f} MB", flush=True)
    profile = None if args.no_profile else run_measurement("profile", N_FRAMES, folder, scratch)

    summary = summarize(runs)
    acc = accuracy_rows(runs, truth)
    with open(args.out / "bench_fit_runs.csv", "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(["key", "run", "n_frames", "seconds", "process_wall_s", "max_rss_mb"])
        for key, rows in runs.items():
            n = next(m[3] for m in MEASUREMENTS if m[0] == key)
            for i, r in enumerate(rows):
                writer.writerow([key, i, n, f"{r['seconds']:.4f}", f"{r['process_wall_s']:.2f}", f"{r['max_rss_mb']:.1f}"])
    with open(args.out / "bench_fit_summary.csv", "w", newline="", encoding="utf-8") as handle:
        fields = ["key", "label", "n_frames", "runs", "median_s", "min_s", "max_s", "median_process_s",
                  "peak_rss_mb", "ratio_read_bytes", "ratio_decode_seq", "ratio_decode_2t"]
        writer = csv.DictWriter(handle, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        for key, row in summary.items():
            writer.writerow({"key": key, **row, "ratio_read_bytes": ratio(summary, key, "read_bytes"),
                             "ratio_decode_seq": ratio(summary, key, "decode_seq"),
                             "ratio_decode_2t": ratio(summary, key, "decode_2t")})
    if acc:
        with open(args.out / "bench_fit_accuracy.csv", "w", newline="", encoding="utf-8") as handle:
            writer = csv.DictWriter(handle, fieldnames=list(acc[0]))
            writer.writeheader()
            writer.writerows(acc)
    if profile:
        (args.out / "bench_fit_profile.json").write_text(json.dumps(profile, indent=2), encoding="utf-8")

    table = markdown_tables(summary, acc, extras)
    ptc = summary.get("ptc_fit_32")
    ratio_lines = []
    if ptc:
        ratio_lines = [
            f"- ptc fit (N = 32) / read bytes: **{ratio(summary, 'ptc_fit_32', 'read_bytes'):.1f}×**",
            f"- ptc fit / bare decode, sequential: **{ratio(summary, 'ptc_fit_32', 'decode_seq'):.2f}×**; "
            f"/ bare decode, 2 threads: **{ratio(summary, 'ptc_fit_32', 'decode_2t'):.2f}×** "
            f"(target ≤ {TARGET_RATIO}×)",
            f"- ptc fit peak RSS: N = 8 / 16 / 32: "
            + " / ".join(f"{summary[k]['peak_rss_mb']:.0f} MB ({summary[k]['peak_rss_mb'] * 2 ** 20 / FRAME_BYTES:.1f} frames)"
                         for k in ("ptc_fit_8", "ptc_fit_16", "ptc_fit_32") if k in summary),
        ]
        if "naive_numpy" in summary:
            ratio_lines.append(f"- naive numpy peak RSS {summary['naive_numpy']['peak_rss_mb']:.0f} MB = "
                               f"{summary['naive_numpy']['peak_rss_mb'] / ptc['peak_rss_mb']:.1f}× ptc's")
        for key in ("whatif_info_once", "whatif_memmap", "whatif_memmap_blocked", "whatif_all"):
            if key in summary:
                ratio_lines.append(f"- {summary[key]['label']}: {summary[key]['median_s']:.2f} s = "
                                   f"{ratio(summary, key, 'decode_2t'):.2f}× decode 2t, "
                                   f"{ratio(summary, 'ptc_fit_32', key):.2f}× faster than ptc today")
    ratios = "\n".join(ratio_lines)
    print("\n" + table + "\n\n" + ratios)
    if profile:
        print("\n" + profile_table(profile))
    if not args.no_docs:
        write_docs(args.docs, machine_info(), command, args.repeat, table, ratios, profile, checks)
        print(f"\nwrote {args.docs}")
    shutil.rmtree(scratch, ignore_errors=True)


if __name__ == "__main__":
    main()
