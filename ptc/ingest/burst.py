"""Read a burst of files as a stream of Frames: decoded in a thread pool, in order, O(threads) in memory.

For uncompressed 16-bit DNGs the strips are read directly (:mod:`ptc.ingest.dng_strips`) once the
first frame has shown that path bit-exact against LibRaw; every other file goes through the normal
readers (:func:`ptc.ingest.read_frame`).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ptc.core.buffers import BufferPool
from ptc.core.errors import InputError
from ptc.core.frame import FrameInfo
from ptc.ingest import Frame, Overrides, read_frame
from ptc.ingest.dng_strips import StripLayout, read_visible, strip_layout
from ptc.ingest.duplicates import Fingerprints
from ptc.ingest.isolate import IsolatedReader

# Frames a consumer holds besides those in flight: the accumulator's pending half-pair, the shift
# measurement's queue (2) and the one being accumulated.
FRAMES_HELD = 4


def read_burst(paths: list[str], overrides: Overrides = Overrides(), threads: int = 2,
               on_error: Callable[[InputError], None] | None = None, isolate: bool = False,
               buffers: BufferPool | None = None) -> Iterator[Frame]:
    """Yield the frames of ``paths`` in order, with at most ``threads + 1`` decoded frames in flight.

    A frame whose pixels repeat an earlier one's (a copy under another name, :mod:`ptc.ingest.duplicates`)
    is an InputError like an unreadable file.

    A file that cannot be read raises its InputError, or, with ``on_error``, is handed to it and skipped.
    With ``isolate`` every file is decoded in a child process, one at a time (:mod:`ptc.ingest.isolate`).
    Fast-path frames are read into ``buffers`` (a pool of its own when None; see :func:`strip_reader`).
    """
    copies = Fingerprints()
    for frame in _read_burst(paths, overrides, threads, on_error, isolate, buffers):
        try:
            copies.check(frame.info.path, frame.pixels, frame_settings(frame.info))
        except InputError as err:
            if on_error is None:
                raise
            on_error(err)
            continue
        yield frame


def frame_settings(info: FrameInfo) -> tuple:
    """What a copy of a frame shares with it besides the pixels: camera, size, CFA, ISO, exposure, levels."""
    return (info.camera, info.width, info.height, info.cfa_pattern, info.iso, info.exposure_s,
            info.black_level_dn, info.white_level_dn)


def _read_burst(paths: list[str], overrides: Overrides, threads: int,
                on_error: Callable[[InputError], None] | None, isolate: bool,
                buffers: BufferPool | None) -> Iterator[Frame]:
    """:func:`read_burst` without the duplicate and size checks."""
    if isolate:
        yield from read_isolated(paths, overrides, on_error)
        return

    def tolerant(read: Callable[[str], Frame]) -> Callable[[str], Frame | None]:
        def attempt(path: str) -> Frame | None:
            try:
                return read(path)
            except InputError as err:
                if on_error is None:
                    raise
                on_error(err)
                return None
        return attempt

    remaining = list(paths)
    first = None
    while first is None and remaining:
        first = tolerant(lambda path: read_frame(path, overrides))(remaining.pop(0))
    if first is None:
        return
    yield first
    buffers = buffers or BufferPool(pool_capacity(threads))
    reader = tolerant(strip_reader(first, overrides, buffers) or (lambda path: read_frame(path, overrides)))
    with ThreadPoolExecutor(max_workers=max(threads, 1)) as pool:
        pending: deque = deque()
        for path in remaining:
            pending.append(pool.submit(reader, path))
            if len(pending) > threads:
                frame = pending.popleft().result()
                if frame is not None:
                    yield frame
        while pending:
            frame = pending.popleft().result()
            if frame is not None:
                yield frame


def pool_capacity(threads: int) -> int:
    """Buffers a burst's pool keeps: the frames in flight plus those a consumer holds, so that steady
    state allocates nothing."""
    return threads + 1 + FRAMES_HELD


def strip_reader(first: Frame, overrides: Overrides, buffers: BufferPool) -> Callable[[str], Frame] | None:
    """A fast reader for files laid out like ``first``'s DNG, or None when that path is not exact.

    Frames are read into reused ``buffers`` (:class:`~ptc.core.buffers.BufferPool`).

    The strips of the first file must reproduce LibRaw's pixels exactly (:func:`exact_strip_layout`);
    then see :func:`layout_reader`.
    """
    layout = exact_strip_layout(first)
    return None if layout is None else layout_reader(first.info, layout, overrides, buffers)


def exact_strip_layout(first: Frame) -> StripLayout | None:
    """The strip layout of ``first``'s file when reading its strips reproduces its decoded pixels exactly."""
    layout = strip_layout(first.info.path)
    if layout is None or not np.array_equal(read_visible(first.info.path, layout), first.pixels):
        return None
    return layout


def layout_reader(first_info: FrameInfo, layout: StripLayout, overrides: Overrides, buffers: BufferPool
                  ) -> Callable[[str], Frame]:
    """A reader of files whose strips are laid out as ``layout`` (the first file's, checked exact): their
    pixels straight from the strips, their info the first file's with their path. A file whose layout
    signature differs (other size, levels, CFA, camera or settings) falls back to ``read_frame``, so its
    own metadata is read and checked as usual."""

    def read(path: str) -> Frame:
        mine = strip_layout(path)
        if mine is None or mine.signature != layout.signature:
            return read_frame(path, overrides)
        try:
            pixels = read_visible(path, mine, buffers)
        except OSError:
            return read_frame(path, overrides)  # let the normal reader name the problem
        return Frame(first_info.with_changes(path=path, timestamp=None), pixels)

    return read


def read_isolated(paths: list[str], overrides: Overrides, on_error: Callable[[InputError], None] | None
                  ) -> Iterator[Frame]:
    """The frames of ``paths`` decoded one by one in a child process; a crash is that file's InputError."""
    reader = IsolatedReader(overrides)
    try:
        for path in paths:
            try:
                frame = reader(path)
            except InputError as err:
                if on_error is None:
                    raise
                on_error(err)
                continue
            yield frame
    finally:
        reader.close()
