"""Guards against frames that would exhaust memory: a pixel cap and a memory estimate, from the header alone.

A 1.7 MB compressed TIFF can claim 30000×30000 px (a decompression bomb); decoding it would take
gigabytes before anything could object. Every reader calls :func:`check_frame_size` as soon as the
header gives the frame's size, before it decodes a pixel:

* the **pixel cap** (like Pillow's ``MAX_IMAGE_PIXELS``): :data:`DEFAULT_MAX_FRAME_PIXELS` is 500
  million pixels, more than three times the largest camera sensors (150 MP) and five times the largest
  astronomical CCDs in one frame; ``--max-frame-pixels`` raises or lowers it;
* the **memory estimate**: decoding holds about :data:`DECODE_COPIES` copies of the frame (the
  decoder's buffer, the visible-area copy, one conversion); when that exceeds what the process may
  still allocate (:func:`memory_available`: its address-space limit, its cgroup's limit, the
  machine's available memory), the frame is refused with both figures.

Both refusals are InputErrors (exit 2): the file or the environment, not a bug.
"""

from __future__ import annotations

import contextlib
import resource
from pathlib import Path

from ptc.core.errors import InputError

#: Largest frame accepted by default, in pixels (see the module docstring).
DEFAULT_MAX_FRAME_PIXELS = 500_000_000
#: Copies of a frame alive while it is decoded (decoder buffer, visible-area copy, a conversion).
DECODE_COPIES = 3
MIB = 2 ** 20


def check_frame_size(path: str, width: int, height: int, bytes_per_sample: int,
                     max_pixels: int | None = DEFAULT_MAX_FRAME_PIXELS) -> None:
    """Raise InputError when a ``width × height`` frame is above the pixel cap or would not fit in memory."""
    pixels = int(width) * int(height)
    cap = DEFAULT_MAX_FRAME_PIXELS if max_pixels is None else max_pixels
    if pixels > cap:
        raise InputError(path, f"header claims {int(width)}×{int(height)} px = {pixels / 1e6:.0f} Mpx, above the "
                               f"{cap / 1e6:g} Mpx frame-size cap (a damaged or hostile header; "
                               "--max-frame-pixels raises the cap)")
    run_memory_check(path, width, height, max(int(bytes_per_sample), 1) * DECODE_COPIES, "decoding the frame")


def memory_available() -> tuple[int | None, str]:
    """Bytes this process may still allocate and what limits it, or (None, "") when nothing is known.

    The smallest of: the address-space limit (``RLIMIT_AS``) less the current address space, the
    cgroup's memory limit less its usage (v2 ``memory.max``, v1 ``memory.limit_in_bytes``), and the
    machine's ``MemAvailable``.
    """
    candidates = []
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft != resource.RLIM_INFINITY:
        candidates.append((soft - _proc_status_bytes("VmSize"), "address-space limit (ulimit -v)"))
    cgroup = _cgroup_room()
    if cgroup is not None:
        candidates.append((cgroup, "cgroup memory limit"))
    meminfo = _meminfo_bytes("MemAvailable")
    if meminfo is not None:
        candidates.append((meminfo, "available memory"))
    if not candidates:
        return None, ""
    return min(candidates)


def _read_int(path: str) -> int | None:
    with contextlib.suppress(OSError, ValueError):
        return int(Path(path).read_text().split()[0])
    return None


def _proc_status_bytes(field: str) -> int:
    with contextlib.suppress(OSError, ValueError, IndexError):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1]) * 1024
    return 0


def _meminfo_bytes(field: str) -> int | None:
    with contextlib.suppress(OSError, ValueError, IndexError):
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1]) * 1024
    return None


def _cgroup_room() -> int | None:
    """The cgroup's memory limit less its usage, in bytes; None without a limit."""
    for limit_file, usage_file in (("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
                                   ("/sys/fs/cgroup/memory/memory.limit_in_bytes",
                                    "/sys/fs/cgroup/memory/memory.usage_in_bytes")):
        limit = _read_int(limit_file)  # "max" (no limit) does not parse
        if limit is not None and limit < 2 ** 60:
            return limit - (_read_int(usage_file) or 0)
    return None


def run_memory_check(path: str, width: int, height: int, bytes_per_pixel: float, what: str) -> None:
    """Raise InputError when a run holding ``bytes_per_pixel`` for each of ``width × height`` pixels
    would not fit in the memory the process may use; ``what`` says what holds it (for the message)."""
    needed = int(width) * int(height) * bytes_per_pixel
    available, source = memory_available()
    if available is not None and needed > available:
        raise InputError(path, f"{what} for {int(width)}×{int(height)} px needs about {needed / MIB:.0f} MiB, "
                               f"the process may use {available / MIB:.0f} MiB more ({source})")

