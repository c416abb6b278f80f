"""What a whole ``ptc fit`` run of a burst needs in memory, from the first file's header, before decoding.

The per-frame guard (:func:`ptc.ingest.limits.check_frame_size`) asks whether one frame can be decoded;
a run holds much more: the frames in flight, the exact accumulators, the shift measurement, a second
(aligned) pass with its masks, the binning buffers, the report's maps, the calibration sets. A run that
cannot fit is refused before the first frame is decoded, with the figures: what it needs, what it may
use and what sets that limit (``--max-memory``, the address-space or cgroup limit, the available memory).

The parts are bytes per frame pixel, measured with tracemalloc on simulated 1200×800 bursts of 8
frames (``fullframe-base``, 16-bit samples; docs/robustness.md):

* statistics (accumulators, camera probe, binning, fit): 75 B/px with ``--align off``;
* the shift measurement of ``--align auto``: 62 B/px more (137 B/px for a static burst);
* a burst that moved (second pass: aligned accumulators, misalignment and motion masks, the corrected
  variance): 64 B/px more (201 B/px). Whether it moved is known only after pass 1, so ``--align auto``
  counts it;
* the report's per-pixel maps and samples: 14 B/px;
* each dark, flat or bias set: taken as one more burst's statistics (75 B/px; not measured apart);
* the frames in flight: the reader's buffer pool plus the decode copies of one frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ptc.core.errors import InputError
from ptc.core.frame import FrameSize
from ptc.ingest import Overrides, read_size
from ptc.ingest.burst import pool_capacity
from ptc.ingest.isolate import read_each
from ptc.ingest.limits import DECODE_COPIES, MIB, memory_available

#: Measured bytes per frame pixel of each part of a burst run (module docstring).
STATISTICS_BYTES_PER_PIXEL = 75
ALIGNMENT_BYTES_PER_PIXEL = 62
SECOND_PASS_BYTES_PER_PIXEL = 64
REPORT_BYTES_PER_PIXEL = 14


@dataclass(frozen=True)
class RunMemory:
    """The memory a run needs, by part (bytes)."""

    parts: dict[str, int] = field(default_factory=dict)

    @property
    def total_bytes(self) -> int:
        return sum(self.parts.values())

    def text(self) -> str:
        """``statistics 69 MiB, alignment 57 MiB, ...`` (the non-zero parts)."""
        return ", ".join(f"{name} {size / MIB:.3g} MiB" for name, size in self.parts.items() if size)


def burst_run_memory(size: FrameSize, threads: int, align: bool, report: bool = False, n_sets: int = 0) -> RunMemory:
    """The memory a burst run needs for frames of ``size``, by part.

    ``threads`` frames decoded at once, ``align``: ``--align auto`` (the shift measurement and, in case
    the burst moved, the second pass), ``report``: the report's maps, ``n_sets``: dark/flat/bias sets given.
    """
    pixels = size.pixels
    return RunMemory({
        "frames in flight": (pool_capacity(threads) + DECODE_COPIES) * pixels * size.sample_bytes,
        "statistics": STATISTICS_BYTES_PER_PIXEL * pixels,
        "shift measurement": ALIGNMENT_BYTES_PER_PIXEL * pixels if align else 0,
        "second (aligned) pass": SECOND_PASS_BYTES_PER_PIXEL * pixels if align else 0,
        "report": REPORT_BYTES_PER_PIXEL * pixels if report else 0,
        "calibration sets": n_sets * STATISTICS_BYTES_PER_PIXEL * pixels,
    })


def memory_limit(max_memory_bytes: int | None) -> tuple[int | None, str]:
    """What the run may use (bytes) and what sets it: ``--max-memory`` or the process's limits
    (:func:`ptc.ingest.limits.memory_available`), the smaller; (None, "") when nothing is known."""
    available, source = memory_available()
    if max_memory_bytes is not None and (available is None or max_memory_bytes <= available):
        return max_memory_bytes, f"--max-memory {max_memory_bytes / MIB:.3g} MiB"
    return available, source


def check_run_memory(path: str, size: FrameSize, needed: RunMemory, max_memory_bytes: int | None) -> None:
    """Raise InputError (one line: needed, allowed, the limit's source, the parts) when the run would not fit."""
    allowed, source = memory_limit(max_memory_bytes)
    if allowed is not None and needed.total_bytes > allowed:
        raise InputError(path, f"the run needs about {needed.total_bytes / MIB:.3g} MiB for {size.width}×{size.height} "
                               f"px frames ({needed.text()}), more than the {allowed / MIB:.3g} MiB it may use "
                               f"({source})")


def check_burst_memory(paths: list[str], overrides: Overrides, threads: int, align: bool,
                       max_memory_bytes: int | None, isolate: bool = False, report: bool = False,
                       sets: tuple[list[str], ...] = ()) -> FrameSize | None:
    """Refuse, from the first file's header (nothing decoded), a burst run that would not fit in memory
    (``threads``, ``align``, ``report`` as :func:`burst_run_memory` takes them; ``max_memory_bytes``:
    ``--max-memory``; ``sets``: the dark, flat and bias files given, each non-empty list one set); the first
    frame's size, or None for a file whose header cannot be read (left to the reader to name)."""
    try:
        size = read_each(paths[:1], read_size, overrides, isolate)[0]
    except InputError:
        return None
    needed = burst_run_memory(size, threads, align, report, n_sets=sum(bool(files) for files in sets))
    check_run_memory(paths[0], size, needed, max_memory_bytes)
    return size
