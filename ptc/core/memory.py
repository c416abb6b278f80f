"""The process's memory allocator, tuned for frame-sized temporaries (the ``ptc`` command sets it at start).

numpy takes every array from the C allocator. glibc's allocator hands arrays above its mmap threshold
(dynamic, 128 KiB at start) fresh pages from the kernel and returns freed memory at the top of its heap
to the kernel once more than its trim threshold (twice the mmap threshold) is free; a loop that makes
and drops a few frame-sized temporaries per step (an EMVA 1288 series: ~100 steps of 0.3 MP frames,
each with ~15 MB of temporaries) then takes a page fault for every 4 KiB it touches, again in each step.
On this project's 2-core VM a fault costs ~1.5 µs, a quarter of the series' CPU time. With
:func:`keep_freed_memory` arrays up to :data:`MMAP_THRESHOLD_BYTES` come from the heap and freed memory
is kept for the next step (up to :data:`TRIM_THRESHOLD_BYTES` of it), so the temporaries reuse pages
already mapped (EMVA set 001: 616 k faults → 47 k, CPU 1.52 → 1.15 s). Peak memory rises a little (the
heaps of the threads keep their free memory: 282 → 316 MB peak RSS on set 001); memory freed after the
peak is held until the process ends (``ptc`` commands are one run each). Larger arrays (24 MP
frames, 48 MB) are still mapped and unmapped whole. Nothing changes on other C libraries.
"""

from __future__ import annotations

import ctypes
import ctypes.util

#: mallopt parameters (glibc's malloc.h).
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
#: Arrays below this size (bytes) come from the heap: glibc's largest allowed value on 64-bit systems.
MMAP_THRESHOLD_BYTES = 32 << 20
#: Free memory (bytes) kept at the top of the heap instead of being returned to the kernel.
TRIM_THRESHOLD_BYTES = 1 << 30

_applied: list[bool] = []


def keep_freed_memory() -> bool:
    """Set glibc's mmap and trim thresholds (module docstring) once per process; whether they were set
    (False on other C libraries)."""
    if not _applied:
        _applied.append(_set_thresholds())
    return _applied[0]


def _set_thresholds() -> bool:
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))
