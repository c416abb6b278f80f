"""Benchmark ``ptc fit`` on 16-frame bursts of a 24 MP sensor against the floors it cannot beat.

Run by ``make bench`` (``.venv/bin/python bench/bench_fit.py``). Not a test: it measures, prints
Markdown tables, writes CSVs under ``--out`` and (unless ``--no-docs``) the generated part of
``docs/benchmarks.md`` (a hand-written ``## Analysis`` section already there is kept).

Two bursts of the same simulated frames (``fullframe-base`` resized to 6000×4000, the smooth scene, seed
0, static) are written once into ``--workdir``: ``lj92`` (lossless-JPEG tiled DNG, as phones and DNG
converters write) and ``plain`` (uncompressed DNG). On each, every measurement runs in its own subprocess
under ``/usr/bin/time -v`` (so the peak RSS, CPU times and page faults are that measurement's alone),
``--repeat`` times in interleaved rounds, median wall time of the work itself (interpreter start and
imports excluded; the CLI row is end to end):

* ``read_bytes``   — read every file's bytes into one reused buffer (``readinto``): the I/O floor.
* ``decode_seq``   — (plain) ``rawpy.imread(p).raw_image_visible`` copied to uint16, file after file: LibRaw.
* ``decode_2t``    — the same from a 2-thread pool (rawpy releases the GIL while decoding).
* ``flashraw_2t``  — flashraw (one thread per frame, ptc's options) from a 2-thread pool; checked
  bit-identical to LibRaw on every file first.
* ``strip_read``   — (plain) ptc's strip reader for uncompressed DNGs, sequential (checked bit-exact).
* ``ptc_fit_N``    — ``ptc.characterize.burst.characterize_files`` (what ``ptc fit`` runs), default
  parameters, at N = 16 (and 8 on lj92: memory must be flat in N).
* ``ptc_fit_16_align_off`` — the same with ``align_mode="off"``.
* ``ptc_cli_16``   — ``ptc fit FILES --json -q`` end to end as a process (start-up, imports, JSON included),
  held against the same decode as a whole process:
* ``flashraw_2t_process`` / ``decode_seq_process`` — the least program that decodes the burst
  (``python -c``: import flashraw, 2 threads; or import rawpy, sequential): process wall time.
* ``accumulate``   — ``ExactMoments.add`` alone, frames two at a time as the burst adds them: ms per frame.

Every process first reads all its files once, untimed, so the timed pass reads from the page cache.
``ptc --help`` and ``ptc fit --help`` are timed as processes (``--repeat`` + 2 runs each).

One ``profile`` run of ``characterize_files`` (LJ92 burst) with ``threads=1`` and a timer around each
stage shows where the time goes.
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
N_FRAMES = 16
SEED = 0
SCENE = "smooth"
FRAME_NAME = "frame_{:04d}.dng"
TIME_BINARY = "/usr/bin/time"
FRAME_BYTES = WIDTH * HEIGHT * 2
#: Burst name → DNG compression (``ptc.simulate.write_dng``).
BURSTS = {"lj92": "lj92", "plain": None}
#: Burst → (the floor ptc fit is held against, the target ratio): issue 16's targets.
TARGETS = {"lj92": ("fastest_2t", 1.5), "plain": ("decode_seq", 1.3)}
#: Burst → the floor of the CLI row: the same decode as a whole process (start-up and imports included, as
#: the CLI's are), so that ``ptc fit`` as users run it is held against the same target.
PROCESS_FLOORS = {"lj92": "flashraw_2t_process", "plain": "decode_seq_process"}
#: The figures before this work (issue 16, 16 × 24 MP smooth scene, one run each, quiet machine).
PREVIOUS = {"lj92": "ptc fit 22.3 s = 18× flashraw 2-thread decode (1.24 s), 4.4× LibRaw 2-thread (5.05 s); "
                    "--align off 7.5 s; the last run (2026-12-18 09:50 UTC, load 7–9): 5.42× flashraw 2-thread, "
                    "--align off 4.40×, ExactMoments.add 71.6 ms per frame (wall)",
            "plain": "ptc fit 12.5 s, 2.5 GB peak (LibRaw sequential 1.9 s: 6.6×); --align off 2.7 s, 0.7 GB; the last "
                     "run (2026-12-18 09:50 UTC, load 7–9): 2.69× LibRaw sequential, --align off 1.70×, 970 MB",
            "help": "ptc --help 1.0–1.5 s, ptc fit --help 0.7 s"}


# ----------------------------------------------------------------------------------------------
# The burst


def burst_folder(workdir: Path, burst: str) -> Path:
    return workdir / f"{PROFILE}-{WIDTH}x{HEIGHT}-{SCENE}-{burst}-seed{SEED}"


def burst_files(folder: Path, n: int = N_FRAMES) -> list[str]:
    return [str(folder / FRAME_NAME.format(i)) for i in range(n)]


def burst_is_complete(folder: Path) -> bool:
    """Whether ``folder`` holds exactly the burst's frames (right count, non-trivial sizes) and truth.json."""
    frames = sorted(folder.glob("frame_[0-9][0-9][0-9][0-9].dng"))
    if len(frames) != N_FRAMES or not (folder / "truth.json").is_file():
        return False
    return all(f.stat().st_size > WIDTH * HEIGHT // 8 for f in frames)


def ensure_bursts(workdir: Path) -> dict[str, Path]:
    """Simulate the bursts into the work dir unless they are already there; returns their folders.

    Frames are drawn one at a time and each is written in every compression, so memory stays O(one frame).
    """
    folders = {burst: burst_folder(workdir, burst) for burst in BURSTS}
    if all(burst_is_complete(folder) for folder in folders.values()):
        print(f"bursts: reusing {N_FRAMES} frames in " + ", ".join(map(str, folders.values())), flush=True)
        return folders
    from ptc.simulate import load_profile, simulate_burst, write_dng
    from ptc.simulate.profiles import resized

    for folder in folders.values():
        folder.mkdir(parents=True, exist_ok=True)
        for stale in folder.glob("frame_*.dng"):
            stale.unlink()
    sensor = resized(load_profile(PROFILE), WIDTH, HEIGHT)
    frames, truth = simulate_burst(sensor, SCENE, N_FRAMES, SEED)
    start = time.perf_counter()
    for index, frame in enumerate(frames):
        for burst, folder in folders.items():
            write_dng(folder / FRAME_NAME.format(index), frame.pixels, frame.info, force=True,
                      compression=BURSTS[burst])
        print(f"bursts: wrote frame {index + 1}/{N_FRAMES} ({time.perf_counter() - start:.0f} s)", flush=True)
    for folder in folders.values():
        (folder / "truth.json").write_text(truth.to_json(), encoding="utf-8")
    return folders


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


def decode_strips(path: str):
    """ptc's fast path for uncompressed DNGs: parse the strip layout, read the visible area."""
    from ptc.ingest.dng_strips import read_visible, strip_layout

    layout = strip_layout(path)
    if layout is None:
        raise ValueError(f"{path}: not an uncompressed 16-bit CFA DNG")
    return read_visible(path, layout)


def decode_flashraw(path: str):
    """flashraw with ptc's options (``ptc.ingest.decoders.FLASHRAW_OPTIONS``: active area, no opcodes,
    strict, one thread per frame)."""
    import flashraw

    from ptc.ingest.decoders import FLASHRAW_OPTIONS

    with flashraw.open(path) as raw:
        return raw.decode("raw-u16", **FLASHRAW_OPTIONS).array


def bounded_pool_map(function, items, threads: int):
    """``function`` over ``items`` in a thread pool, in order, at most ``threads + 1`` results in flight
    (the scheme of ``ptc.ingest.burst.read_burst``)."""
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


def process_cpu() -> float:
    """CPU seconds (user + system) of this process so far, every thread included."""
    import resource

    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def child_read_bytes(paths: list[str]) -> dict:
    size = max(os.path.getsize(p) for p in paths)
    view = memoryview(bytearray(size))
    start, cpu = time.perf_counter(), process_cpu()
    total = 0
    for p in paths:
        with open(p, "rb", buffering=0) as handle:
            total += handle.readinto(view)
    return {"seconds": time.perf_counter() - start, "cpu_s": process_cpu() - cpu, "bytes": total}


def child_decode(paths: list[str], threads: int, decoder) -> dict:
    start, cpu = time.perf_counter(), process_cpu()
    checksum = 0
    if threads <= 1:
        for p in paths:
            checksum += int(decoder(p)[0, 0])
    else:
        for pixels in bounded_pool_map(decoder, paths, threads):
            checksum += int(pixels[0, 0])
    return {"seconds": time.perf_counter() - start, "cpu_s": process_cpu() - cpu, "checksum": checksum}


def child_verify(paths: list[str]) -> dict:
    """Whether flashraw (and, where it applies, ptc's strip reader) gives exactly rawpy's
    ``raw_image_visible`` for every file."""
    import numpy as np

    from ptc.ingest.dng_strips import strip_layout

    flashraw_differs, strips_differ, strips = [], [], strip_layout(paths[0]) is not None
    for p in paths:
        reference = decode_rawpy(p)
        if not np.array_equal(decode_flashraw(p), reference):
            flashraw_differs.append(p)
        if strips and not np.array_equal(decode_strips(p), reference):
            strips_differ.append(p)
    return {"seconds": 0.0, "files": len(paths), "flashraw_bit_exact": not flashraw_differs,
            "strips_bit_exact": (not strips_differ) if strips else None,
            "mismatched": flashraw_differs + strips_differ}


def child_accumulate(paths: list[str]) -> dict:
    """``ExactMoments.add`` alone on decoded frames, two at a time (as the burst adds them), the compiled
    kernel loaded first: seconds for all frames, and whether the compiled kernel ran."""
    from ptc.accumulate import kernels
    from ptc.accumulate.moments import ExactMoments

    compiled = kernels.wait_until_loaded()
    frames = [decode_flashraw(p) for p in paths[:4]]  # 4 distinct frames, reused: the sums do not care
    moments = ExactMoments(frames[0].shape)
    start, cpu = time.perf_counter(), process_cpu()
    for i in range(0, len(paths), 2):
        moments.add(frames[i % 4], frames[(i + 1) % 4])
    return {"seconds": time.perf_counter() - start, "cpu_s": process_cpu() - cpu, "compiled": compiled,
            "frames": len(paths)}


def child_accumulate_burst(paths: list[str]) -> dict:
    """``BurstAccumulator.add`` — all the per-frame work after decode: moments, the camera-raw probe, the
    drift signal and checks — on decoded frames (the first, then 3 others in turn; the sums do not care),
    the compiled kernels loaded first: seconds for the frames after the first (the first builds the
    drift reference and the probe's reference)."""
    from ptc.accumulate import kernels
    from ptc.accumulate.burst import BurstAccumulator
    from ptc.ingest import Overrides, read_frame

    compiled = kernels.wait_until_loaded()
    first = read_frame(paths[0], Overrides())
    frames = [first] + [type(first)(first.info.with_changes(path=p), decode_flashraw(p)) for p in paths[1:4]]
    accumulator = BurstAccumulator()
    accumulator.add(first)
    start, cpu = time.perf_counter(), process_cpu()
    for i in range(1, len(paths)):
        accumulator.add(frames[1 + (i - 1) % 3])
    accumulator.part()  # the pair still held
    return {"seconds": time.perf_counter() - start, "cpu_s": process_cpu() - cpu, "compiled": compiled,
            "frames": len(paths) - 1}


def child_naive(paths: list[str]) -> dict:
    import numpy as np

    start, cpu = time.perf_counter(), process_cpu()
    frames = [decode_rawpy(p) for p in paths]
    stack = np.stack(frames)
    del frames
    variance = stack.var(axis=0, ddof=1)
    return {"seconds": time.perf_counter() - start, "cpu_s": process_cpu() - cpu,
            "mean_variance": float(variance.mean())}


def child_ptc_fit(paths: list[str], align_mode: str, result_json: str | None) -> dict:
    from ptc.characterize.burst import Parameters, characterize_files

    params = Parameters(align_mode=align_mode)
    start, cpu = time.perf_counter(), process_cpu()
    result = characterize_files(paths, params=params)
    seconds, cpu = time.perf_counter() - start, process_cpu() - cpu
    text = result.to_json()
    if result_json:
        Path(result_json).write_text(text, encoding="utf-8")
    return {"seconds": seconds, "cpu_s": cpu, **accuracy(json.loads(text))}


def accuracy(result: dict) -> dict:
    """Gain and read noise from a ptc.fit/1 result, and the pixels behind the used points."""
    summary = result["summary"]
    pixels_used = sum(p["n_pixels"] for c in result["channels"] for p in c["points"] if p["used"])
    alignment = result["inputs"].get("alignment") or {}
    return {"gain_e_per_dn": summary["gain_e_per_dn"]["value"],
            "gain_stderr": summary["gain_e_per_dn"]["stderr"],
            "read_noise_e": summary["read_noise_e"]["value"],
            "read_noise_stderr": summary["read_noise_e"]["stderr"],
            "pixels_used": pixels_used, "n_frames": result["inputs"]["n_frames"],
            "static": alignment.get("static"), "largest_shift_px": alignment.get("largest_shift_px")}


# --- where ptc's time goes ---


class StageTimer:
    """Wall and CPU seconds (the calling thread's ``time.thread_time``, so other processes' load does not
    count) spent inside wrapped functions, summed per label (thread-safe; a nested call counts in its own
    label and in its caller's)."""

    def __init__(self):
        import threading

        self.seconds: dict[str, float] = {}
        self.cpu: dict[str, float] = {}
        self.calls: dict[str, int] = {}
        self._lock = threading.Lock()

    def record(self, label: str, seconds: float, cpu: float = 0.0) -> None:
        with self._lock:
            self.seconds[label] = self.seconds.get(label, 0.0) + seconds
            self.cpu[label] = self.cpu.get(label, 0.0) + cpu
            self.calls[label] = self.calls.get(label, 0) + 1

    def wrap(self, owner, name: str, label: str) -> None:
        import functools

        function = getattr(owner, name)

        @functools.wraps(function)
        def timed(*args, **kwargs):
            start, cpu = time.perf_counter(), time.thread_time()
            try:
                return function(*args, **kwargs)
            finally:
                self.record(label, time.perf_counter() - start, time.thread_time() - cpu)

        setattr(owner, name, timed)

    def wrap_generator(self, owner, name: str, label: str) -> None:
        """Time spent in each ``next()`` of a generator function (the consumer waiting on it)."""
        function = getattr(owner, name)

        def timed(*args, **kwargs):
            iterator = iter(function(*args, **kwargs))
            while True:
                start, cpu = time.perf_counter(), time.thread_time()
                try:
                    item = next(iterator)
                except StopIteration:
                    self.record(label, time.perf_counter() - start, time.thread_time() - cpu)
                    return
                self.record(label, time.perf_counter() - start, time.thread_time() - cpu)
                yield item

        setattr(owner, name, timed)


#: (label, module, attribute, generator?) — the stages of one characterize_files run. The module
#: is where the caller looks the name up (``from x import y`` binds y in the caller's module).
PROFILE_STAGES = [
    ("read: main thread waiting for the next frame (pipeline.read_burst)", "ptc.characterize.burst", "read_burst", True),
    ("read:   tested format? flashraw metadata, DNG tags, EXIF (decoders.tested_path)", "ptc.ingest.burst",
     "tested_path", False),
    ("read:   first frame, LibRaw (burst.read_frame; not called on a tested format)", "ptc.ingest.burst",
     "read_frame", False),
    ("read:   proof of the fast path on the first frame (decoders.proven)", "ptc.ingest.decoders", "proven", False),
    ("read:   flashraw layout (metadata, reader thread)", "ptc.ingest.decoders", "FlashrawPath.layout", False),
    ("read:   flashraw decode (reader thread)", "ptc.ingest.decoders", "FlashrawPath.read", False),
    ("read:   strip read (reader thread)", "ptc.ingest.decoders", "StripPath.read", False),
    ("read:   duplicate fingerprint", "ptc.ingest.duplicates", "fingerprint", False),
    ("align: make_reference (first frame)", "ptc.align.shift", "make_reference", False),
    ("align: estimate_shift (ShiftMeter worker thread, frames 2…N)", "ptc.align.shift", "estimate_shift", False),
    ("align:   block_plane (binned detection plane)", "ptc.align.shift", "block_plane", False),
    ("align:   gradient_shift (gradient method, coarse to fine)", "ptc.align.shift", "gradient_shift", False),
    ("align:   correlation_shift (coarse peak, fine window, quadrants)", "ptc.align.shift", "correlation_shift", False),
    ("align:     quadrant_spread", "ptc.align.shift", "quadrant_spread", False),
    ("align:   gradient_fit (every call)", "ptc.align.shift", "gradient_fit", False),
    ("accumulate: BurstAccumulator.add (all per-frame work after decode)", "ptc.accumulate.burst",
     "BurstAccumulator.add", False),
    ("accumulate:   ExactMoments.add", "ptc.accumulate.moments", "ExactMoments.add", False),
    ("accumulate:   ExactMoments.add_pair_in (two frames' sums and line sums, one pass)", "ptc.accumulate.moments",
     "ExactMoments.add_pair_in", False),
    ("accumulate:   FrameProbe.add (issue 14 probe)", "ptc.accumulate.probe", "FrameProbe.add", False),
    ("accumulate:     line_sums (with the frame's largest value)", "ptc.accumulate.probe", "line_sums_and_peak", False),
    ("accumulate:     pair_products", "ptc.accumulate.probe", "pair_products", False),
    ("accumulate:     code histograms", "ptc.accumulate.probe", "FrameProbe._count_codes", False),
    ("accumulate:   drift_reference (first frame)", "ptc.accumulate.burst", "drift_reference", False),
    ("accumulate:   channel_signal", "ptc.accumulate.burst", "channel_signal", False),
    ("estimate: characterize_burst (total)", "ptc.characterize.burst", "characterize_burst", False),
    ("estimate:   assess (static burst: returns at once)", "ptc.characterize.burst", "assess", False),
    ("estimate:   analyse_camera (findings before binning)", "ptc.characterize.burst", "analyse_camera", False),
    ("estimate:     below_black_share", "ptc.estimate.camera", "below_black_share", False),
    ("estimate:     line_blocks (the line noise's block variances)", "ptc.estimate.camera", "line_blocks", False),
    ("estimate:       block_variances", "ptc.estimate.camera", "block_variances", False),
    ("estimate:   points_and_line_blocks (total: the points and the line noise's block variances)",
     "ptc.characterize.burst", "points_and_line_blocks", False),
    ("estimate:     plane_statistics (mean, key, variance per CFA plane)", "ptc.estimate.bins", "plane_statistics", False),
    ("estimate:     _bin_channel (cut, bins, outliers, bincounts)", "ptc.estimate.bins", "_bin_channel", False),
    ("estimate:       SumsChannel.screen (compiled: the low cut's keys, the peak)", "ptc.estimate.bins",
     "SumsChannel.screen", False),
    ("estimate:       SumsChannel.bin (pattern, marking bounds, compiled bin sums and marks)", "ptc.estimate.bins",
     "SumsChannel.bin", False),
    ("estimate:         SumsChannel.grouped_pattern (departure medians)", "ptc.estimate.bins",
     "SumsChannel.grouped_pattern", False),
    ("estimate:       SumsChannel.rejected (compiled: outliers)", "ptc.estimate.bins", "SumsChannel.rejected", False),
    ("estimate:   line_figures (row/column noise)", "ptc.characterize.burst", "line_figures", False),
    ("fit: fit_channel", "ptc.characterize.burst", "fit_channel", False),
    ("fit: derived_estimates", "ptc.characterize.burst", "derived_estimates", False),
]


def child_warm_kernels() -> dict:
    """Load every compiled kernel, compiling into numba's cache what is not there yet (a fresh checkout, or
    a kernel's source changed): untimed, before the measurements, so that each measured process loads the
    kernels from the cache as a user's second and later runs do (a first run compiles them in the background
    for tens of seconds of CPU, taking the numpy twins meanwhile)."""
    from ptc.accumulate import kernels
    from ptc.estimate import compiled
    from ptc.ingest import lj92_check

    return {"accumulate": kernels.wait_until_loaded(), "estimate": compiled.wait_until_loaded(),
            "lj92_check": lj92_check.wait_until_loaded()}


def child_profile(paths: list[str], threads: int) -> dict:
    """One characterize_files run with a timer around every stage of PROFILE_STAGES (wall, and CPU of the
    thread that ran it), and the process's CPU time (user + system) over the run."""
    import importlib

    import ptc.characterize.burst as pipeline

    timer = StageTimer()
    for label, module_name, attribute, generator in PROFILE_STAGES:
        owner = importlib.import_module(module_name)
        *classes, name = attribute.split(".")
        for cls in classes:
            owner = getattr(owner, cls, None)
        if owner is None or not hasattr(owner, name):
            continue  # a stage renamed since this table was written: left out of the profile
        (timer.wrap_generator if generator else timer.wrap)(owner, name, label)
    params = pipeline.Parameters(threads=threads)
    start, cpu = time.perf_counter(), process_cpu()
    result = pipeline.characterize_files(paths, params=params)
    total, total_cpu = time.perf_counter() - start, process_cpu() - cpu
    start, cpu = time.perf_counter(), time.thread_time()
    result.to_json()
    timer.record("fit: result.to_json", time.perf_counter() - start, time.thread_time() - cpu)
    return {"seconds": total, "cpu_seconds": total_cpu, "threads": threads, "n_frames": len(paths),
            "burst": Path(paths[0]).parent.name.split("-")[-2],
            "stages": timer.seconds, "stage_cpu": timer.cpu, "calls": timer.calls}


def run_child(args: argparse.Namespace) -> None:
    paths = burst_files(Path(args.folder), args.n)
    warm_page_cache(paths)
    import numpy  # noqa: F401 — the decoders' imports stay outside every timed region
    import rawpy  # noqa: F401

    from ptc.ingest.decoders import flashraw_module

    flashraw_module()

    kind = args.child
    if kind == "read_bytes":
        out = child_read_bytes(paths)
    elif kind == "decode_seq":
        out = child_decode(paths, 1, decode_rawpy)
    elif kind == "decode_2t":
        out = child_decode(paths, 2, decode_rawpy)
    elif kind == "flashraw_2t":
        out = child_decode(paths, 2, decode_flashraw)
    elif kind == "strip_read":
        out = child_decode(paths, 1, decode_strips)
    elif kind == "verify":
        out = child_verify(paths)
    elif kind == "warm_kernels":
        out = child_warm_kernels()
    elif kind == "accumulate":
        out = child_accumulate(paths)
    elif kind == "accumulate_burst":
        out = child_accumulate_burst(paths)
    elif kind == "naive_numpy":
        out = child_naive(paths)
    elif kind == "ptc_fit":
        out = child_ptc_fit(paths, "auto", args.result_json)
    elif kind == "ptc_fit_align_off":
        out = child_ptc_fit(paths, "off", args.result_json)
    elif kind == "profile":
        out = child_profile(paths, 1)
    elif kind == "profile_2t":
        out = child_profile(paths, 2)
    else:
        raise SystemExit(f"unknown child {kind}")
    Path(args.result).write_text(json.dumps(out), encoding="utf-8")


# ----------------------------------------------------------------------------------------------
# The parent: run every measurement in its own process under /usr/bin/time -v


#: (key, label, child kind, frames, bursts it runs on)
MEASUREMENTS = [
    ("read_bytes", "read bytes (page cache, readinto)", "read_bytes", 16, ("lj92", "plain")),
    ("decode_seq", "LibRaw decode (rawpy), sequential", "decode_seq", 16, ("plain",)),
    ("decode_2t", "LibRaw decode (rawpy), 2 threads", "decode_2t", 16, ("lj92", "plain")),
    ("flashraw_2t", "flashraw decode, 2 threads", "flashraw_2t", 16, ("lj92", "plain")),
    ("strip_read", "strip read (dng_strips), sequential", "strip_read", 16, ("plain",)),
    ("accumulate", "ExactMoments.add alone (pairs)", "accumulate", 16, ("lj92",)),
    ("accumulate_burst", "BurstAccumulator.add (all per-frame work after decode)", "accumulate_burst", 16,
     ("lj92",)),
    ("ptc_fit_8", "ptc fit (characterize_files), N = 8", "ptc_fit", 8, ("lj92",)),
    ("ptc_fit_16", "ptc fit (characterize_files), N = 16", "ptc_fit", 16, ("lj92", "plain")),
    ("ptc_fit_16_align_off", "ptc fit --align off, N = 16", "ptc_fit_align_off", 16, ("lj92", "plain")),
    # whole processes: the CLI end to end, and the floors it is held against
    ("ptc_cli_16", "`ptc fit --json -q` CLI end to end, N = 16", "ptc_cli", 16, ("lj92", "plain")),
    ("flashraw_2t_process", "flashraw decode, 2 threads, whole process", "flashraw_2t_process", 16, ("lj92", "plain")),
    ("decode_seq_process", "LibRaw decode, sequential, whole process", "decode_seq_process", 16, ("plain",)),
    # with --only (it costs minutes on the shared machine): the naive numpy stack
    ("naive_numpy", "naive np.stack + var(axis=0, ddof=1)", "naive_numpy", 16, ()),
]
FLOORS = ("read_bytes", "decode_seq", "decode_2t", "flashraw_2t", "strip_read", "flashraw_2t_process",
          "decode_seq_process")
#: The whole-process floors: the least program that decodes the burst (``python -c``, the decoder's import,
#: the decodes), run as ``python -c SCRIPT ARGS``; its wall time is the process's.
PROCESS_SCRIPTS = {
    "flashraw_2t_process": (
        "import json, sys\n"
        "from concurrent.futures import ThreadPoolExecutor\n"
        "import flashraw\n"
        "options = json.loads(sys.argv[1])\n"
        "def decode(path):\n"
        "    with flashraw.open(path) as raw:\n"
        "        return int(raw.decode('raw-u16', **options).array[0, 0])\n"
        "with ThreadPoolExecutor(max_workers=2) as pool:\n"
        "    print(sum(pool.map(decode, sys.argv[2:])))\n"),
    "decode_seq_process": (
        "import sys\n"
        "import rawpy\n"
        "total = 0\n"
        "for path in sys.argv[2:]:\n"
        "    with rawpy.imread(path) as raw:\n"
        "        total += int(raw.raw_image_visible[0, 0])\n"
        "print(total)\n"),
}


def ensure_time_binary() -> None:
    if Path(TIME_BINARY).exists():
        return
    print(f"{TIME_BINARY} missing: installing the 'time' package", flush=True)
    subprocess.run(["apt-get", "install", "-y", "time"], check=False, stdout=subprocess.DEVNULL)
    if not Path(TIME_BINARY).exists():
        raise SystemExit(f"{TIME_BINARY} is needed for peak memory (apt-get install -y time)")


def parse_time_v(text: str) -> dict:
    """Wall seconds, max RSS (MB), user/system CPU seconds and minor page faults from GNU time -v."""
    def grab(pattern: str) -> str:
        match = re.search(pattern, text)
        if not match:
            raise RuntimeError(f"cannot parse /usr/bin/time -v output ({pattern}):\n{text[-2000:]}")
        return match.group(1)

    seconds = 0.0
    for part in grab(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): ([\d:.]+)").split(":"):
        seconds = seconds * 60 + float(part)
    return {"process_wall_s": seconds,
            "max_rss_mb": int(grab(r"Maximum resident set size \(kbytes\): (\d+)")) / 1024.0,
            "user_s": float(grab(r"User time \(seconds\): ([\d.]+)")),
            "system_s": float(grab(r"System time \(seconds\): ([\d.]+)")),
            "minor_faults": int(grab(r"Minor \(reclaiming a frame\) page faults: (\d+)"))}


def run_measurement(kind: str, n: int, folder: Path, scratch: Path) -> dict:
    """Run one measurement in a fresh process; returns the child's JSON plus the time -v figures."""
    result = scratch / f"{kind}-{n}.json"
    result.unlink(missing_ok=True)
    if kind in PROCESS_SCRIPTS:
        from ptc.ingest.decoders import FLASHRAW_OPTIONS

        files = burst_files(folder, n)
        warm_page_cache(files)
        command = [TIME_BINARY, "-v", sys.executable, "-c", PROCESS_SCRIPTS[kind], json.dumps(FLASHRAW_OPTIONS),
                   *files]
        proc = subprocess.run(command, capture_output=True, text=True)
        if proc.returncode:
            raise RuntimeError(f"{kind} failed:\n{proc.stderr[-3000:]}")
        measured = parse_time_v(proc.stderr)
        return {"seconds": measured["process_wall_s"], "cpu_s": measured["user_s"] + measured["system_s"],
                **measured}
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
        measured = parse_time_v(proc.stderr)
        return {"seconds": measured["process_wall_s"], "cpu_s": measured["user_s"] + measured["system_s"], **measured,
                **accuracy(json.loads(fit_json.read_text(encoding="utf-8")))}
    command = [TIME_BINARY, "-v", sys.executable, str(Path(__file__).resolve()), "--child", kind,
               "--folder", str(folder), "--n", str(n), "--result", str(result)]
    if kind.startswith("ptc_fit"):
        command += ["--result-json", str(scratch / f"{kind}-result-{n}.json")]
    proc = subprocess.run(command, capture_output=True, text=True)
    if proc.returncode:
        raise RuntimeError(f"child {kind} failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}")
    out = json.loads(result.read_text(encoding="utf-8"))
    out.update(parse_time_v(proc.stderr))
    return out


def time_help(runs: int) -> dict[str, dict]:
    """``ptc --help`` and ``ptc fit --help`` as processes: median and range of the wall time, ``runs`` runs each
    (interleaved), and the CPU time of the median run."""
    ptc = Path(sys.executable).with_name("ptc")
    out: dict[str, dict] = {}
    for _ in range(runs):
        for name, args in (("ptc --help", ["--help"]), ("ptc fit --help", ["fit", "--help"])):
            proc = subprocess.run([TIME_BINARY, "-v", str(ptc), *args], capture_output=True, text=True)
            measured = parse_time_v(proc.stderr)
            out.setdefault(name, []).append(measured)
    return {name: {"median_s": median([m["process_wall_s"] for m in rows]),
                   "min_s": min(m["process_wall_s"] for m in rows), "max_s": max(m["process_wall_s"] for m in rows),
                   "cpu_s": median([m["user_s"] + m["system_s"] for m in rows]), "runs": len(rows)}
            for name, rows in out.items()}


def help_table(helps: dict[str, dict]) -> str:
    lines = ["| command | runs | median wall s | min–max s | CPU s (user + sys) |", "|---|---:|---:|---:|---:|"]
    for name, row in helps.items():
        lines.append(f"| `{name}` | {row['runs']} | {row['median_s']:.2f} | {row['min_s']:.2f}–{row['max_s']:.2f} "
                     f"| {row['cpu_s']:.2f} |")
    lines += ["", f"Target: `ptc --help` under 0.3 s. Before this work: {PREVIOUS['help']}. A bare "
              "`python -c pass` on the same machine is the floor of any process."]
    return "\n".join(lines)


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
        "flashraw": optional_version("flashraw"),
        "numba": optional_version("numba"),
        "commit": git_commit(),
    }


def optional_version(module: str) -> str:
    try:
        return __import__(module).__version__
    except Exception:  # noqa: BLE001 — not installed
        return "not installed"


def git_commit() -> str:
    try:
        out = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "?"
    return out


def load_average() -> str:
    try:
        return " / ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:
        return "?"


def median(values: list[float]) -> float:
    return statistics.median(values) if values else math.nan


def summarize(runs: dict[str, list[dict]], burst: str) -> dict[str, dict]:
    """Per measurement of ``burst`` (``runs`` keyed ``burst:key``): medians, extremes, peak memory."""
    out = {}
    for key, label, kind, n, _bursts in MEASUREMENTS:
        rows = runs.get(f"{burst}:{key}")
        if not rows:
            continue
        seconds = [r["seconds"] for r in rows]
        out[key] = {"label": label, "kind": kind, "n_frames": n, "runs": len(rows),
                    "median_s": median(seconds), "min_s": min(seconds), "max_s": max(seconds),
                    "median_process_s": median([r["process_wall_s"] for r in rows]),
                    "median_user_s": median([r["user_s"] for r in rows]),
                    "median_system_s": median([r["system_s"] for r in rows]),
                    "median_cpu_s": median([r.get("cpu_s", math.nan) for r in rows]),
                    "median_minor_faults": median([r["minor_faults"] for r in rows]),
                    "peak_rss_mb": max(r["max_rss_mb"] for r in rows),
                    "median_rss_mb": median([r["max_rss_mb"] for r in rows])}
    two_thread = [k for k in ("decode_2t", "flashraw_2t") if k in out]
    if two_thread:
        fastest = min(two_thread, key=lambda k: out[k]["median_s"])
        out["fastest_2t"] = {**out[fastest], "label": f"fastest bit-identical 2-thread decode ({fastest})"}
    return out


def ratio(summary: dict, top: str, bottom: str, field: str = "median_s") -> float:
    """``top``'s median (wall, or ``field``: ``median_cpu_s`` for the work's CPU) over ``bottom``'s."""
    if top in summary and bottom in summary and summary[bottom][field] > 0:
        return summary[top][field] / summary[bottom][field]
    return math.nan


def accuracy_rows(runs: dict[str, list[dict]], truth: dict) -> list[dict]:
    rows = []
    for burst in BURSTS:
        for key, _label, kind, _n, _bursts in MEASUREMENTS:
            if kind.startswith("ptc_") and runs.get(f"{burst}:{key}"):
                rows.append(accuracy_row(f"{burst}:{key}", runs[f"{burst}:{key}"][0], truth))
    return rows


def accuracy_row(key: str, r: dict, truth: dict) -> dict:
    """One run's gain and read noise against the truth and the bound √(2/((N−1)P))."""
    gain, k_true = r["gain_e_per_dn"], truth["gain_e_per_dn"]
    noise, noise_true = r["read_noise_e"], truth["read_noise_e"]
    bound = math.sqrt(2.0 / ((r["n_frames"] - 1) * r["pixels_used"]))
    return {"key": key, "n_frames": r["n_frames"], "pixels_used": r["pixels_used"],
            "gain": gain, "gain_rel_err": gain / k_true - 1, "gain_rel_stderr": r["gain_stderr"] / gain,
            "gain_bound": bound, "gain_err_over_bound": (gain / k_true - 1) / bound,
            "read_noise": noise, "read_noise_rel_err": noise / noise_true - 1,
            "read_noise_rel_stderr": r["read_noise_stderr"] / noise,
            "read_noise_err_over_stderr": (noise - noise_true) / r["read_noise_stderr"],
            "static": r.get("static"), "largest_shift_px": r.get("largest_shift_px")}


def fmt(x: float, digits: int = 2) -> str:
    return "–" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{digits}f}"


def results_table(summary: dict, burst: str) -> str:
    floors = [f for f in FLOORS if f in summary]
    lines = ["| measurement | N | runs | median s | min–max s | " + " | ".join(f"× {f}" for f in floors)
             + " | work CPU s | peak RSS MB | RSS / frame | user s | sys s | minor faults |",
             "|---|---:|---:|---:|---:|" + "---:|" * len(floors) + "---:|---:|---:|---:|---:|---:|"]
    for key, row in summary.items():
        if key == "fastest_2t":
            continue
        ratios = " | ".join(fmt(ratio(summary, key, floor), 2) for floor in floors)
        lines.append(
            f"| {row['label']} | {row['n_frames']} | {row['runs']} | {fmt(row['median_s'])} "
            f"| {fmt(row['min_s'])}–{fmt(row['max_s'])} | {ratios} | {fmt(row.get('median_cpu_s', math.nan))} "
            f"| {row['peak_rss_mb']:.0f} | {row['peak_rss_mb'] * 2 ** 20 / FRAME_BYTES:.1f} "
            f"| {row['median_user_s']:.1f} | {row['median_system_s']:.1f} | {row['median_minor_faults']:,.0f} |")
    lines += ["", f"Burst `{burst}`: {N_FRAMES} × {WIDTH}×{HEIGHT} uint16 frames of {FRAME_BYTES / 2 ** 20:.1f} MiB "
              "decoded; 'work CPU s' = median CPU time (user + system, every thread) of the timed work alone "
              "(`getrusage`, the same region as the wall time: what the load of other processes does not "
              "inflate); 'RSS / frame' = peak RSS (max over the runs) in frames; a bare Python + numpy process is "
              "included in every peak. 'user s', 'sys s', 'minor faults': medians for the whole process from "
              "`/usr/bin/time -v` (imports and the untimed page-cache warm-up included)."]
    return "\n".join(lines)


def accuracy_table(acc: list[dict], truth: dict) -> str:
    lines = [f"Truth: gain {truth['gain_e_per_dn']:.5f} e-/DN, read noise {truth['read_noise_e']:.4f} e-.", "",
             "| run | N | pixels used P | gain e-/DN | gain err | ptc stderr | bound √(2/((N−1)P)) "
             "| err / bound | read noise e- | read-noise err | ptc stderr | err / stderr | static |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for a in acc:
        static = "–" if a["static"] is None else f"{'yes' if a['static'] else 'no'} ({a['largest_shift_px']:.3f} px)"
        lines.append(
            f"| {a['key']} | {a['n_frames']} | {a['pixels_used']:,} | {a['gain']:.5f} | {100 * a['gain_rel_err']:+.3f} % "
            f"| {100 * a['gain_rel_stderr']:.3f} % | {100 * a['gain_bound']:.3f} % | {a['gain_err_over_bound']:+.1f} "
            f"| {a['read_noise']:.4f} | {100 * a['read_noise_rel_err']:+.3f} % | {100 * a['read_noise_rel_stderr']:.3f} % "
            f"| {a['read_noise_err_over_stderr']:+.1f} | {static} |")
    return "\n".join(lines)


def ratio_lines(summary: dict, burst: str) -> str:
    """The verdict lines of one burst: ptc fit against its target floor, the align cost, memory in N."""
    lines = []
    for key in ("ptc_fit_16", "ptc_fit_16_align_off", "ptc_cli_16"):
        floor, target = (PROCESS_FLOORS[burst] if key == "ptc_cli_16" else TARGETS[burst][0]), TARGETS[burst][1]
        if key in summary and floor in summary:
            r = ratio(summary, key, floor)
            verdict = "met" if r <= target else "NOT met"
            others = ", ".join(f"{ratio(summary, key, f):.2f}× {f}" for f in FLOORS if f in summary)
            cpu = ratio(summary, key, floor, "median_cpu_s")
            lines.append(f"- {summary[key]['label']}: {summary[key]['median_s']:.2f} s = **{r:.2f}× "
                         f"{summary[floor]['label']}** (target ≤ {target}×: {verdict}); {others}; work CPU "
                         f"{fmt(summary[key]['median_cpu_s'])} s = {fmt(cpu)}× the floor's "
                         f"{fmt(summary[floor]['median_cpu_s'])} s")
    if "ptc_fit_16" in summary and "ptc_fit_16_align_off" in summary:
        extra = summary["ptc_fit_16"]["median_s"] - summary["ptc_fit_16_align_off"]["median_s"]
        extra_cpu = summary["ptc_fit_16"]["median_cpu_s"] - summary["ptc_fit_16_align_off"]["median_cpu_s"]
        line = (f"- default − `--align off`: {extra:+.2f} s wall = {1e3 * extra / (N_FRAMES - 1):+.0f} ms per frame; "
                f"{extra_cpu:+.2f} s CPU = {1e3 * extra_cpu / (N_FRAMES - 1):+.0f} ms CPU per frame")
        shares = [f"{100 * extra_cpu / (N_FRAMES - 1) / (summary[k]['median_cpu_s'] / N_FRAMES):.0f} % of a "
                  f"frame's {k} CPU ({1e3 * summary[k]['median_cpu_s'] / N_FRAMES:.0f} ms)"
                  for k in ("flashraw_2t", "strip_read", "decode_seq") if k in summary]
        if shares:
            line += " = " + ", ".join(shares) + " (target < 10 % of a frame's decode)"
        lines.append(line)
    fits = [k for k in ("ptc_fit_8", "ptc_fit_16") if k in summary]
    if fits:
        lines.append("- ptc fit peak RSS, N = " + " / ".join(str(summary[k]["n_frames"]) for k in fits) + ": "
                     + " / ".join(f"{summary[k]['peak_rss_mb']:.0f} MB "
                                  f"({summary[k]['peak_rss_mb'] * 2 ** 20 / FRAME_BYTES:.1f} frames)" for k in fits))
    if "ptc_fit_8" in summary and "ptc_fit_16" in summary:
        s8, s16 = summary["ptc_fit_8"]["median_s"], summary["ptc_fit_16"]["median_s"]
        per_frame = (s16 - s8) / 8
        lines.append(f"- marginal cost per frame (N = 8 → 16): {1e3 * per_frame:.0f} ms/frame; "
                     f"fixed part (extrapolated to N = 0): {s8 - 8 * per_frame:.2f} s")
    if "accumulate" in summary:
        lines.append(f"- accumulation alone (ExactMoments.add, pairs): "
                     f"{1e3 * summary['accumulate']['median_s'] / N_FRAMES:.1f} ms wall, "
                     f"{1e3 * summary['accumulate']['median_cpu_s'] / N_FRAMES:.1f} ms CPU per 24 MP frame")
    if "accumulate_burst" in summary:
        row = summary["accumulate_burst"]
        lines.append(f"- per-frame work after decode (BurstAccumulator.add: moments, probe, drift signal): "
                     f"{1e3 * row['median_s'] / (N_FRAMES - 1):.1f} ms wall, "
                     f"{1e3 * row['median_cpu_s'] / (N_FRAMES - 1):.1f} ms CPU per 24 MP frame (target ≤ 15 ms)")
    lines.append(f"- before this work: {PREVIOUS[burst]}")
    return "\n".join(lines)


def profile_table(profile: dict) -> str:
    total, n, cpu = profile["seconds"], profile["n_frames"], profile.get("cpu_seconds", math.nan)
    lines = [f"One `characterize_files` run, N = {n}, `Parameters(threads={profile.get('threads', 1)})`: "
             f"**{total:.2f} s** wall, **{cpu:.2f} s** CPU (user + system, the whole process). Burst `{profile.get('burst', 'lj92')}`. "
             "The main thread accumulates and estimates; the decodes run in the reader threads and the shift "
             "estimates in their worker thread, beside the accumulation. 'CPU s' is the CPU time of the thread "
             "that ran the stage (`time.thread_time`: load from other processes does not inflate it; native "
             "threads a stage starts, e.g. BLAS, are not in it). Indented rows are part of the row above; "
             "per-call figures are CPU ms / calls.",
             "", "| stage | wall s | CPU s | calls | CPU ms per call | CPU share |",
             "|---|---:|---:|---:|---:|---:|"]
    for label, _module_name, _attribute, _generator in PROFILE_STAGES + [("fit: result.to_json", "", "", False)]:
        if label not in profile["stages"]:
            continue
        seconds, calls = profile["stages"][label], profile["calls"][label]
        stage_cpu = profile.get("stage_cpu", {}).get(label, math.nan)
        lines.append(f"| {label} | {seconds:.2f} | {stage_cpu:.2f} | {calls} | {1e3 * stage_cpu / calls:.1f} "
                     f"| {100 * stage_cpu / cpu:.0f} % |")
    return "\n".join(lines)


ANALYSIS_HEADING = "## Analysis"
#: EMVA 1288 before issue 16 (set 001, one run each): ptc 3.5 s, emva1288 3.4 s.
PREVIOUS_EMVA = "ptc 3.5 s, emva1288 3.4 s (0.97×: equal), one run each"


def other_benchmarks(out: Path) -> list[tuple[str, str]]:
    """The sections of the benchmarks ``make bench`` runs before this one (EMVA 1288 timing, ``ptc darkframe``
    against Siril, the darkframe methods' MSE), from their JSON in ``out``, each with the time it was written."""
    sections = []
    emva = out / "bench_emva_timing.json"
    if emva.exists():
        timed = json.loads(emva.read_text(encoding="utf-8"))
        runs = timed["runs"]
        sections.append(("EMVA 1288 set 001: ptc against emva1288", "\n".join([
            f"`bench/bench_emva.py --timing {len(runs['ptc'])}` ({written(emva)}): both programs "
            f"{len(runs['ptc'])}× each in fresh processes, interleaved, imports and a warm-up run excluded, "
            f"images in the page cache; load before the runs {min(timed['load_before_runs']):.1f}–"
            f"{max(timed['load_before_runs']):.1f}.", "",
            "| program | runs s | median s |", "|---|---|---:|",
            f"| ptc `characterize_series` | {', '.join(f'{v:.2f}' for v in runs['ptc'])} | {timed['median_s']['ptc']:.2f} |",
            f"| emva1288 `Results1288` | {', '.join(f'{v:.2f}' for v in runs['reference'])} | "
            f"{timed['median_s']['reference']:.2f} |", "",
            f"emva1288 takes **{timed['reference_over_ptc']:.2f}×** ptc's time (target ≥ 2×: "
            f"{'met' if timed['reference_over_ptc'] >= 2 else 'NOT met'})"
            + (f"; CPU time (process, all threads, medians): ptc {timed['cpu_median_s']['ptc']:.2f} s, emva1288 "
               f"{timed['cpu_median_s']['reference']:.2f} s ({timed['reference_over_ptc_cpu']:.2f}×)"
               if "cpu_median_s" in timed else "")
            + ". Before: " + ("; ".join(f"{v:.2f}× {k}" for k, v in timed["previous_reference_over_ptc"].items())
                              if "previous_reference_over_ptc" in timed else PREVIOUS_EMVA) + "."])))
    sys.path.insert(0, str(HERE))
    import bench_darkframe

    for path in sorted(out.glob("bench_darkframe_*x*.json")):
        result = json.loads(path.read_text(encoding="utf-8"))
        sections.append((f"`ptc darkframe` against Siril: {result['frames']} × {result['width']}×{result['height']}",
                         f"`bench/bench_darkframe.py` ({written(path)}; {result['machine'].get('siril') or 'Siril'}); "
                         "uint16 FITS darks in the page cache, each command under `/usr/bin/time -v`, interleaved "
                         "rounds.\n\n" + bench_darkframe.markdown(result)))
    mse = out / "bench_darkframe_mse.json"
    if mse.exists():
        data = json.loads(mse.read_text(encoding="utf-8"))
        methods = [k for k in data["rows"][0] if k not in ("cosmics", "n")]
        lines = [f"`bench/bench_darkframe_mse.py` ({written(mse)}): simulated astro-cooled darks, {data['size']}² px, "
                 f"{data['seeds']} seeds; cosmic rays on {100 * data['cosmic_fraction']:.2f} % of each frame's pixels, "
                 f"{data['cosmic_dn'][0]:.0f}–{data['cosmic_dn'][1]:.0f} DN. MSE of the master against the truth "
                 "(hot pixels left out) in units of σ²/N (1 = the mean of clean data), mean over seeds (worst):", "",
                 "| cosmic rays | N | " + " | ".join(methods) + " |", "|---|---:|" + "---:|" * len(methods)]
        for row in data["rows"]:
            lines.append(f"| {'yes' if row['cosmics'] else 'no'} | {row['n']} | "
                         + " | ".join(f"{row[m]['mean']:.3f} ({row[m]['worst']:.3f})" for m in methods) + " |")
        sections.append(("Darkframe default method: MSE against the truth", "\n".join(lines)))
    return sections


def written(path: Path) -> str:
    """When a file was written, UTC, to the minute."""
    moment = dt.datetime.fromtimestamp(path.stat().st_mtime, dt.timezone.utc)
    return f"written {moment:%Y-%m-%d %H:%M} UTC"


def write_docs(path: Path, info: dict, command: str, repeat: int, loads: tuple[str, str], checks: dict,
               tables: list[tuple[str, str]]) -> None:
    """Write the benchmark report; a hand-written ``## Analysis`` section already there is kept."""
    analysis = f"{ANALYSIS_HEADING}\n\n(not written yet)\n"
    if path.exists():
        old = path.read_text(encoding="utf-8")
        if ANALYSIS_HEADING in old:
            analysis = old[old.index(ANALYSIS_HEADING):]
    machine = (f"- machine: {info['nproc']} CPUs available (nproc), {info['ram_gb']} GB RAM, {info['cpu']}, "
               f"Linux {info['kernel']}\n"
               f"- Python {info['python']}, numpy {info['numpy']}, rawpy {info['rawpy']} (LibRaw {info['libraw']}), "
               f"flashraw {info['flashraw']}, numba {info['numba']}; ptc at commit {info['commit']} "
               "(plus any uncommitted work in the tree)\n"
               f"- date: {info['date']}\n"
               f"- command: `{command}`\n"
               f"- load average (1 / 5 / 15 min, `uptime`): {loads[0]} at start, {loads[1]} at end (the machine's "
               "2 cores are shared with the other engineers' sessions: absolute times are noisy, the ratios to "
               "floors measured in the same interleaved rounds are what to read)\n"
               f"- runs: each measurement {repeat}× in a fresh process (rounds interleaved), median wall time of "
               "the work (process start and imports excluded, except the CLI row); peak memory, CPU times and "
               "page faults from `/usr/bin/time -v`.\n"
               f"- data: two bursts of the same {N_FRAMES} frames, {WIDTH}×{HEIGHT} (24 MP) 14-bit RGGB, simulated "
               f"from the `{PROFILE}` profile ({SCENE} scene: a smooth field without edges, `ptc.simulate.scene.smooth`, seed {SEED}, a static "
               "burst): `lj92` = lossless-JPEG tiled DNG (256 × 256 tiles, `ptc simulate --compression lj92`), "
               "`plain` = uncompressed DNG; read from the page cache (every process reads all its files once, "
               "untimed, before it starts the clock).\n"
               f"- checks: flashraw bit-identical to LibRaw on every file: **{checks.get('flashraw')}**; "
               f"ptc's strip reader bit-exact on every plain file: **{checks.get('strips')}**.\n")
    text = [f"# Benchmarks: `ptc fit` on {N_FRAMES} × 24 MP, LJ92-compressed and uncompressed DNG", "",
            "Made by `bench/bench_fit.py` (`make bench`); everything above the Analysis section is rewritten "
            "by each run.", "", "## Setup", "", machine]
    for heading, body in tables:
        text += [f"## {heading}", "", body, ""]
    path.write_text("\n".join(text) + "\n" + analysis, encoding="utf-8")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/ptc-bench"),
                        help="where the simulated bursts are cached (default /tmp/ptc-bench)")
    parser.add_argument("--out", type=Path, default=HERE / "out", help="folder for the CSVs (default bench/out/)")
    parser.add_argument("--repeat", type=int, default=3, help="runs of each measurement (default 3)")
    parser.add_argument("--docs", type=Path, default=REPO / "docs" / "benchmarks.md",
                        help="report to write (default docs/benchmarks.md)")
    parser.add_argument("--no-docs", action="store_true", help="do not write the report")
    parser.add_argument("--only", nargs="*", default=None,
                        help="measurement keys to run (default all): " + ", ".join(m[0] for m in MEASUREMENTS))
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

    unknown = set(args.only or ()) - {m[0] for m in MEASUREMENTS}
    if unknown:
        parser.error(f"unknown measurement(s) {', '.join(sorted(unknown))}")
    command = " ".join([Path(sys.executable).as_posix(), *sys.argv])
    load_start = load_average()
    print(f"load average at start: {load_start}", flush=True)
    ensure_time_binary()
    folders = ensure_bursts(args.workdir)
    truth = json.loads((folders["lj92"] / "truth.json").read_text(encoding="utf-8"))
    args.out.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix="run-", dir=args.workdir))
    selected = [(burst, m) for m in MEASUREMENTS for burst in BURSTS
                if (burst in m[4] and args.only is None) or (args.only is not None and m[0] in args.only
                                                              and (burst in m[4] or not m[4]))]

    print("check: flashraw and ptc's strip reader vs rawpy on every frame …", flush=True)
    checks = {}
    for burst, folder in folders.items():
        verify = run_measurement("verify", N_FRAMES, folder, scratch)
        checks.setdefault("flashraw", "yes")
        if not verify["flashraw_bit_exact"]:
            checks["flashraw"] = f"NO ({burst}: {len(verify['mismatched'])} files differ)"
        if verify["strips_bit_exact"] is not None:
            checks["strips"] = "yes" if verify["strips_bit_exact"] else "NO"
    print(f"checks: {checks}", flush=True)
    print(f"compiled kernels in numba's cache (untimed): {run_measurement('warm_kernels', 1, folders['lj92'], scratch)}",
          flush=True)

    runs: dict[str, list[dict]] = {}
    for round_ in range(args.repeat):
        for burst, (key, label, kind, n, _bursts) in selected:
            out = run_measurement(kind, n, folders[burst], scratch)
            runs.setdefault(f"{burst}:{key}", []).append(out)
            print(f"[{round_ + 1}/{args.repeat}] {burst}: {label}: {out['seconds']:.2f} s, peak RSS "
                  f"{out['max_rss_mb']:.0f} MB, load {load_average()}", flush=True)
    helps = time_help(args.repeat + 2)
    profile = None if args.no_profile else run_measurement("profile_2t", N_FRAMES, folders["lj92"], scratch)
    load_end = load_average()
    print(f"load average at end: {load_end}", flush=True)

    summaries = {burst: summarize(runs, burst) for burst in BURSTS}
    acc = accuracy_rows(runs, truth)
    with open(args.out / "bench_fit_runs.csv", "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(["key", "run", "seconds", "process_wall_s", "max_rss_mb", "user_s", "system_s",
                         "minor_faults"])
        for key, rows in runs.items():
            for i, r in enumerate(rows):
                writer.writerow([key, i, f"{r['seconds']:.4f}", f"{r['process_wall_s']:.2f}",
                                 f"{r['max_rss_mb']:.1f}", r["user_s"], r["system_s"], r["minor_faults"]])
    (args.out / "bench_fit_summary.json").write_text(json.dumps({"summaries": summaries, "help": helps,
                                                                 "checks": checks}, indent=2), encoding="utf-8")
    if acc:
        with open(args.out / "bench_fit_accuracy.csv", "w", newline="", encoding="utf-8") as handle:
            writer = csv.DictWriter(handle, fieldnames=list(acc[0]))
            writer.writeheader()
            writer.writerows(acc)
    if profile:
        (args.out / "bench_fit_profile.json").write_text(json.dumps(profile, indent=2), encoding="utf-8")

    tables = []
    for burst in BURSTS:
        if summaries[burst]:
            tables += [(f"Results: `{burst}`", results_table(summaries[burst], burst)),
                       (f"Ratios: `{burst}`", ratio_lines(summaries[burst], burst))]
    tables.append(("Start-up: `ptc --help`", help_table(helps)))
    tables += other_benchmarks(args.out)
    if acc:
        tables.append(("Accuracy", accuracy_table(acc, truth)))
    if profile:
        tables.append(("Where ptc's time goes", profile_table(profile)))
    for heading, body in tables:
        print(f"\n## {heading}\n\n{body}")
    if not args.no_docs:
        write_docs(args.docs, machine_info(), command, args.repeat, (load_start, load_end), checks, tables)
        print(f"\nwrote {args.docs}")
    shutil.rmtree(scratch, ignore_errors=True)


if __name__ == "__main__":
    main()
