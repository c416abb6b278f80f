"""Read a burst of files as a stream of Frames: decoded in a thread pool, in order, O(threads) in memory.

Every format is decoded ``threads`` frames at a time (LibRaw, flashraw, astropy and Pillow release the
GIL). A raw burst of a format the test suite proved flashraw on is read by flashraw alone
(:func:`read_tested`). Otherwise the first frame is read by the normal readers (:func:`ptc.ingest.read_frame`:
LibRaw for raws); the rest of a raw burst goes through a fast path (:mod:`ptc.ingest.decoders`: the strips of an
uncompressed DNG, or flashraw) once that path has proven bit-identical to LibRaw on the first frame,
and every file it does not take through the normal readers.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

import numpy as np

from ptc.core.buffers import BufferPool
from ptc.core.errors import InputError
from ptc.core.findings import Finding
from ptc.core.frame import FrameInfo
from ptc.ingest import Frame, Overrides, prefetch, read_frame
from ptc.ingest.decoders import (
    FastPath,
    OnFinding,
    StripPath,
    fast_reader,
    layout_pixels,
    proven,
    speculation,
    tested_path,
)
from ptc.ingest.dng_strips import StripLayout
from ptc.ingest.duplicates import Fingerprints
from ptc.ingest.isolate import IsolatedReader
from ptc.ingest.metadata import apply_overrides, check_levels

T = TypeVar("T")
R = TypeVar("R")
# Frames a consumer holds besides those in flight: the accumulator's pending half-pair, the shift
# measurement's queue (2) and the one being accumulated.
FRAMES_HELD = 4


def read_burst(paths: list[str], overrides: Overrides = Overrides(), threads: int = 2,
               on_error: Callable[[InputError], None] | None = None, isolate: bool = False,
               buffers: BufferPool | None = None, on_finding: OnFinding | None = None) -> Iterator[Frame]:
    """Yield the frames of ``paths`` in order, with at most ``threads + 1`` decoded frames in flight.

    A frame whose pixels repeat an earlier one's (a copy under another name, :mod:`ptc.ingest.duplicates`)
    is an InputError like an unreadable file.

    A file that cannot be read raises its InputError, or, with ``on_error``, is handed to it and skipped.
    With ``isolate`` every file is decoded in a child process, one at a time (:mod:`ptc.ingest.isolate`).
    Fast-path frames are read into ``buffers`` (a pool of its own when None; see :func:`burst_reader`).
    ``on_finding`` is told, once per file, of what reading it found that the result must say: a frame
    whose LJ92 streams are damaged, decoded by LibRaw instead of the fast path (``stream_inconsistent``,
    :mod:`ptc.ingest.lj92_check`).
    """
    copies = Fingerprints()
    for frame in _read_burst(paths, overrides, threads, on_error, isolate, buffers, once_per_file(on_finding)):
        try:
            copies.check(frame.info.path, frame.pixels, frame_settings(frame.info))
        except InputError as err:
            skip_or_raise(err, on_error)
            continue
        yield frame


def frame_settings(info: FrameInfo) -> tuple:
    """What a copy of a frame shares with it besides the pixels: camera, size, CFA, ISO, exposure, levels."""
    return (info.camera, info.width, info.height, info.cfa_pattern, info.iso, info.exposure_s,
            info.black_level_dn, info.white_level_dn)


def once_per_file(on_finding: OnFinding | None) -> OnFinding | None:
    """``on_finding``, told of each file's finding once (a file may be read twice: a proof, a second pass)."""
    if on_finding is None:
        return None
    told: set[tuple[str, str]] = set()
    lock = threading.Lock()

    def tell(finding: Finding) -> None:
        key = (finding.code, str(finding.evidence.get("path")))
        with lock:
            if key in told:
                return
            told.add(key)
        on_finding(finding)

    return tell


def _read_burst(paths: list[str], overrides: Overrides, threads: int,
                on_error: Callable[[InputError], None] | None, isolate: bool,
                buffers: BufferPool | None, on_finding: OnFinding | None = None) -> Iterator[Frame]:
    """:func:`read_burst` without the duplicate and size checks."""
    if isolate:
        yield from read_isolated(paths, overrides, on_error)
        return
    buffers = buffers or BufferPool(pool_capacity(threads))
    asked = (paths[0], overrides.decoder, overrides.max_frame_pixels) if paths else None
    tested = None if asked is None else prefetch.tested_answer(*asked) or tested_path(*asked)
    if tested is not None:
        yield from read_tested(paths, overrides, threads, on_error, buffers, tested, on_finding)
        return
    guess = speculation(paths[0], overrides.decoder) if paths else None
    if guess is not None:
        yield from read_ahead(paths, overrides, threads, on_error, buffers, guess, on_finding)
        return
    remaining = list(paths)
    first = None
    while first is None and remaining:
        first = tolerant(lambda path: read_frame(path, overrides), on_error)(remaining.pop(0))
    if first is None:
        return
    yield first
    reader = tolerant(burst_reader(first, overrides, buffers, on_finding=on_finding)[0], on_error)
    for frame in in_order(reader, remaining, threads):
        if frame is not None:
            yield frame


def tolerant(read: Callable[[str], Frame], on_error: Callable[[InputError], None] | None
             ) -> Callable[[str], Frame | None]:
    """``read``, but a file's InputError goes to ``on_error`` (and the file gives None) when there is one."""
    def attempt(path: str) -> Frame | None:
        try:
            return read(path)
        except InputError as err:
            skip_or_raise(err, on_error)
            return None
    return attempt


def skip_or_raise(err: InputError, on_error: Callable[[InputError], None] | None) -> None:
    """Hand a file's ``err`` to ``on_error`` (the file is left out), or raise it when there is none."""
    if on_error is None:
        raise err
    on_error(err)


def read_ahead(paths: list[str], overrides: Overrides, threads: int, on_error: Callable[[InputError], None] | None,
               buffers: BufferPool, guess: tuple[FastPath, object], on_finding: OnFinding | None = None
               ) -> Iterator[Frame]:
    """:func:`read_burst` for a burst whose first file a fast path can read (``guess``: the path and its layout
    of that file, :func:`ptc.ingest.decoders.speculation`): while LibRaw decodes the first frame, the pool's
    other threads decode it through that path too (the proof's other side, compared once LibRaw is done)
    and already the next frames. Those pixels are used only if the first frame then proves the same path
    (:func:`burst_reader`); otherwise they are dropped and the files read again as usual. The frames and
    their order are the same as without reading ahead. ``on_finding``: see :func:`read_burst`.
    """
    fast, layout = guess
    ahead = layout_pixels(fast, layout, buffers, on_finding)
    first_path, rest = paths[0], paths[1:]
    with ThreadPoolExecutor(max_workers=max(threads, 1)) as pool:
        reference = pool.submit(read_frame, first_path, overrides)
        fast_first = pool.submit(layout_pixels(fast, layout, None, on_finding), first_path)  # the proof's other side
        pending: deque = deque((path, True, pool.submit(ahead, path)) for path in rest[:threads + 1])
        first = tolerant(lambda _: reference.result(), on_error)(first_path)
        if first is None:  # the first file is unusable and on_error took it: start again from the next
            for _, _, future in (*pending, (None, None, fast_first)):
                future.cancel()
            yield from _read_burst(rest, overrides, threads, on_error, False, buffers, on_finding)
            return
        yield first
        decoded = fast_first.result()
        reader, proven_path = burst_reader(first, overrides, buffers,
                                           None if decoded is None else {fast.name: decoded}, on_finding)
        attempt, valid = tolerant(reader, on_error), proven_path == fast.name
        queue = iter(rest[len(pending):])
        while pending:
            path, guessed, future = pending.popleft()
            following = next(queue, None)
            if following is not None:
                pending.append((following, False, pool.submit(attempt, following)))
            if not guessed:
                frame = future.result()
            else:
                pixels = future.result() if valid else None
                frame = attempt(path) if pixels is None else Frame(first.info.with_changes(path=path, timestamp=None),
                                                                   pixels)
            if frame is not None:
                yield frame


def read_tested(paths: list[str], overrides: Overrides, threads: int, on_error: Callable[[InputError], None] | None,
                buffers: BufferPool, tested: tuple[FastPath, object, FrameInfo], on_finding: OnFinding | None = None
                ) -> Iterator[Frame]:
    """:func:`read_burst` for a burst whose first file is of a format the test suite proved the fast path on
    (``tested``: the path, its layout of the first file and the FrameInfo it gives,
    :func:`ptc.ingest.decoders.tested_path`): every frame, the first one included, is decoded by that path,
    ``threads`` at a time; a later file of another layout, or one the path fails on, goes to ``read_frame``.
    When the first file's levels fail the checks, or the path fails on it, the burst is read as usual
    (:func:`read_ahead`), which reports the problem (and, through ``on_finding``, damaged LJ92 streams)."""
    fast, layout, described = tested
    try:
        info = tested_info(described, overrides)
    except InputError:
        yield from read_ahead(paths, overrides, threads, on_error, buffers, (fast, layout), on_finding)
        return
    later = tolerant(frames_from(info, prefetched(layout_pixels(fast, layout, buffers, on_finding), fast, layout),
                                 overrides), on_error)
    first_pixels = prefetched(layout_pixels(fast, layout, None, on_finding), fast, layout)  # not a pool buffer: kept

    def read(index_path: tuple[int, str]) -> Frame | None:
        index, path = index_path
        if index:
            return later(path)
        pixels = first_pixels(path)
        return None if pixels is None or pixels.shape != (info.height, info.width) else Frame(info, pixels)

    frames = in_order(read, list(enumerate(paths)), threads)
    first = next(frames)
    if first is None:
        frames.close()
        yield from read_ahead(paths, overrides, threads, on_error, buffers, (fast, layout), on_finding)
        return
    yield first
    for frame in frames:
        if frame is not None:
            yield frame


def tested_info(described: FrameInfo, overrides: Overrides) -> FrameInfo:
    """The FrameInfo of every frame :func:`read_tested` reads through a tested fast path: the one the path
    ``described`` for the first file, with ``overrides`` applied, levels checked (InputError when they fail)."""
    return check_levels(apply_overrides(described, overrides))


def prefetched_first(overrides: Overrides = Overrides()) -> Frame | None:
    """The running prefetch's first frame (:func:`ptc.ingest.prefetch.first_decoded`, waiting for its decode) as
    :func:`read_tested` will yield it — the same pixel array, an equal FrameInfo — or None when there is none or
    the reader would not take it (levels failing their checks, another shape)."""
    found = prefetch.first_decoded()
    if found is None:
        return None
    (_, _, described), pixels = found
    try:
        info = tested_info(described, overrides)
    except InputError:
        return None
    return Frame(info, pixels) if pixels.shape == (info.height, info.width) else None


def prefetched(read: Callable[[str], np.ndarray | None], fast: FastPath, layout) -> Callable[[str], np.ndarray | None]:
    """``read``, except that a file's pixels already decoded by a prefetch through the same fast path and
    layout (:mod:`ptc.ingest.prefetch`) are taken instead of decoded again."""
    def pixels(path: str) -> np.ndarray | None:
        taken = prefetch.take(path, fast.name, layout.signature)
        return taken if taken is not None else read(path)
    return pixels


def in_order(read: Callable[[T], R], items: list[T], threads: int) -> Iterator[R]:
    """``read(item)`` for each item, yielded in order, ``threads`` at a time in a thread pool, with at most
    ``threads + 1`` results in flight (O(threads) in memory); the first failure raises in its place."""
    with ThreadPoolExecutor(max_workers=max(threads, 1)) as pool:
        pending: deque = deque()
        for item in items:
            pending.append(pool.submit(read, item))
            if len(pending) > threads:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()


def pool_capacity(threads: int) -> int:
    """Buffers a burst's pool keeps: the frames in flight plus those a consumer holds, so that steady
    state allocates nothing."""
    return threads + 1 + FRAMES_HELD


def burst_reader(first: Frame, overrides: Overrides, buffers: BufferPool, decoded: dict[str, np.ndarray] | None = None,
                 on_finding: OnFinding | None = None) -> tuple[Callable[[str], Frame], str | None]:
    """The reader of the files after ``first``, and the name of its fast path (None: LibRaw's readers only):
    the fast path ``overrides.decoder`` allows and the first frame proves (:func:`ptc.ingest.decoders.fast_reader`;
    its frames read into the reused ``buffers`` where it can), else ``read_frame``. A file the fast path does
    not take (another layout signature: size, levels, CFA, camera or settings; or a failure) goes to
    ``read_frame``, so its own metadata is read and checked as usual. ``decoded``: fast path name → its
    pixels of the first file, decoded beside LibRaw (:func:`read_ahead`), for the proof. ``on_finding``: see
    :func:`read_burst`.
    """
    def normal(path: str) -> Frame:
        return read_frame(path, overrides)

    if first.info.format != "raw":
        if overrides.decoder == "flashraw":
            raise InputError(first.info.path, "--decoder flashraw decodes camera raws only")
        return normal, None
    compare = {"black": overrides.black_dn is None, "white": overrides.white_dn is None,
               "pattern": overrides.pattern is None}
    fast = fast_reader(first.info.path, first.pixels, first.info, overrides.decoder, compare, buffers, decoded,
                       on_finding)
    return (normal, None) if fast is None else (frames_from(first.info, fast[0], overrides), fast[1])


def frames_from(first_info: FrameInfo, pixels_of: Callable[[str], np.ndarray | None], overrides: Overrides
                ) -> Callable[[str], Frame]:
    """A reader of Frames: the pixels from ``pixels_of`` (a fast path) with the first file's info and their
    own path, or, for a file it does not take (None), ``read_frame`` with its own metadata."""
    def read(path: str) -> Frame:
        pixels = pixels_of(path)
        if pixels is None:
            return read_frame(path, overrides)
        return Frame(first_info.with_changes(path=path, timestamp=None), pixels)

    return read


def exact_strip_layout(first: Frame) -> StripLayout | None:
    """The strip layout of ``first``'s file when reading its strips reproduces its decoded pixels exactly
    (the strips path of :mod:`ptc.ingest.decoders`, proven on that frame; the levels are in its signature)."""
    layout, _ = proven(StripPath(), first.info.path, first.pixels, first.info,
                       {"black": False, "white": False, "pattern": False})
    return layout


def layout_reader(first_info: FrameInfo, layout: StripLayout, overrides: Overrides, buffers: BufferPool | None
                  ) -> Callable[[str], Frame]:
    """A reader of files whose strips are laid out as ``layout`` (the first file's, checked exact by
    :func:`exact_strip_layout`): their pixels straight from the strips, their info the first file's with their
    path; a file of another layout signature (size, levels, CFA, camera or settings) or one the strips fail
    on goes to ``read_frame``, so its own metadata is read and checked as usual."""
    return frames_from(first_info, layout_pixels(StripPath(), layout, buffers), overrides)


def read_isolated(paths: list[str], overrides: Overrides, on_error: Callable[[InputError], None] | None
                  ) -> Iterator[Frame]:
    """The frames of ``paths`` decoded one by one in a child process; a crash is that file's InputError."""
    reader = IsolatedReader(overrides)
    attempt = tolerant(reader, on_error)
    try:
        for path in paths:
            frame = attempt(path)
            if frame is not None:
                yield frame
    finally:
        reader.close()
