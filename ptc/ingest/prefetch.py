"""Decode a burst's first frames while the rest of ptc starts up.

``ptc fit`` knows its files long before it can read them: importing the estimation stages (scipy, the
pipeline) takes 0.3–0.5 s of GIL-bound work, and loading the compiled kernels more, while a core sits
idle. :func:`start` hands the first frames to a decoder thread pool at once; the burst reader then takes
their pixels (:func:`take`) instead of decoding them again.

What is prefetched is exactly what the reader would decode first: only for a burst whose first file is of
a format the test suite proved the fast path on (:func:`ptc.ingest.decoders.tested_path`), through that
path with that first file's layout, and only as many frames as the reader's buffer pool holds
(:func:`ptc.ingest.burst.pool_capacity`: the frames in flight and those a consumer holds, no more memory
than the run counts, :mod:`ptc.characterize.memory`) — enough to keep the decoders busy through the start-up. A prefetched decode is used only by
a reader of the same fast path and layout signature; one that failed is decoded again by the reader, which
meets and reports the problem as without prefetching. So prefetching changes when frames are decoded,
never which pixels a frame has.
"""

from __future__ import annotations

import threading
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from ptc.core.frame import FrameInfo
from ptc.ingest import Overrides
from ptc.ingest.decoders import FastPath, layout_pixels, tested_path


@dataclass
class Prefetch:
    """The decodes started for one burst: what :func:`~ptc.ingest.decoders.tested_path` answered for its first
    file (``asked``: the file, decoder and frame-size cap it was asked with) and the per-path futures."""

    asked: tuple[str, str, int]
    tested: tuple[FastPath, object, FrameInfo]
    futures: dict[str, Future]

    @property
    def key(self) -> tuple[str, object]:
        """The fast path's name and the layout signature its decodes are of."""
        fast, layout, _ = self.tested
        return fast.name, layout.signature


#: The dtype name of the frames a prefetch decodes: the fast paths give raw uint16 samples.
PREFETCH_DTYPE = "uint16"

_current: Prefetch | None = None
_lock = threading.Lock()


def start(paths: list[str], overrides: Overrides = Overrides(), threads: int = 2) -> bool:
    """Start decoding the first ``pool_capacity(threads)`` of ``paths`` in the background when the burst's first file is
    of a tested format (module docstring); whether anything was started. Replaces an earlier prefetch."""
    global _current
    discard()
    if len(paths) < 2 or threads < 1:
        return False
    asked = (paths[0], overrides.decoder, overrides.max_frame_pixels)
    tested = tested_path(*asked)
    if tested is None:
        return False
    fast, layout, _ = tested
    read = layout_pixels(fast, layout, None)
    pool = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="ptc-prefetch")
    from ptc.ingest.burst import pool_capacity  # (ingest.burst takes from this module)

    futures = {path: pool.submit(read, path) for path in dict.fromkeys(paths[:pool_capacity(threads)])}
    pool.shutdown(wait=False)
    with _lock:
        _current = Prefetch(asked, tested, futures)
    return True


def tested_answer(first_path: str, decoder: str, max_pixels: int) -> tuple[FastPath, object, FrameInfo] | None:
    """What :func:`~ptc.ingest.decoders.tested_path` answered the running prefetch for the same question (its
    first file's metadata, DNG tags and EXIF, read once); None when no prefetch asked it."""
    with _lock:
        if _current is None or _current.asked != (first_path, decoder, max_pixels):
            return None
        return _current.tested


def take(path: str, fast_name: str, signature: object) -> np.ndarray | None:
    """The prefetched pixels of ``path`` (waiting for its decode to end) when a prefetch through fast path
    ``fast_name`` of layout ``signature`` holds it, once; None otherwise, and when that decode failed."""
    with _lock:
        if _current is None or _current.key != (fast_name, signature):
            return None
        future = _current.futures.pop(path, None)
    return decoded(future)


def decoded(future: Future | None) -> np.ndarray | None:
    """The pixels a prefetched decode gave (waiting for it), or None: no such decode, or it failed."""
    if future is None:
        return None
    try:
        return future.result()
    except Exception:  # noqa: BLE001 — the reader decodes the file again and reports what fails
        return None


def first_decoded() -> tuple[tuple[FastPath, object, FrameInfo], np.ndarray] | None:
    """The running prefetch's tested answer and its first file's pixels (waiting for that decode; they stay to
    be taken by the reader), or None: no prefetch, or that decode failed."""
    with _lock:
        if _current is None:
            return None
        current = _current
        future = current.futures.get(current.asked[0])
    pixels = decoded(future)
    return None if pixels is None else (current.tested, pixels)


def discard() -> None:
    """Drop what no reader took: decodes not yet begun are cancelled, decoded frames freed."""
    global _current
    with _lock:
        current, _current = _current, None
    if current is not None:
        for future in current.futures.values():
            future.cancel()
