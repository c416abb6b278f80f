"""Decode untrusted files in a separate process, so that a decoder crash is that file's error.

LibRaw is C: a hostile file could crash the whole process. With ``--isolate`` every file is decoded
in a child process (started with ``spawn``, never ``fork``, which is unsafe with LibRaw's threads);
when the child dies, the file that killed it is reported as an InputError and a new child takes the
next file. The cost is one process start per run (~1 s) and a copy of each frame between processes.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import TypeVar

from ptc.core.errors import InputError
from ptc.ingest import Frame, FrameInfo, FrameSize, Overrides, read_frame, read_info

T = TypeVar("T")


class IsolatedReader:
    """A callable ``path -> Frame`` (or FrameInfo, with ``read=read_info``) that runs ``read(path,
    overrides)`` in a child process."""

    def __init__(self, overrides: Overrides = Overrides(),
                 read: Callable[[str, Overrides], Frame | FrameInfo | FrameSize] = read_frame):
        self.overrides, self.read = overrides, read
        self._pool: ProcessPoolExecutor | None = None

    def __call__(self, path: str):
        if self._pool is None:
            self._pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"))
        try:
            return self._pool.submit(self.read, path, self.overrides).result()
        except BrokenProcessPool:
            self.close()
            raise InputError(path, "the decoder crashed on this file (it was decoded in an isolated process; "
                                   "the run goes on without it only with --skip-bad)") from None

    def close(self) -> None:
        """Stop the child process now (also mid-decode, e.g. on Ctrl-C or SIGTERM): a decoder left
        running would outlive the run, and so would the resource tracker it holds open."""
        if self._pool is None:
            return
        pool, self._pool = self._pool, None
        workers = list((getattr(pool, "_processes", None) or {}).values())
        for worker in workers:
            worker.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        for worker in workers:
            worker.join(timeout=5)


def read_infos(paths: list[str], overrides: Overrides = Overrides(), isolate: bool = False) -> list[FrameInfo]:
    """The FrameInfo of every file; with ``isolate`` each is read in a child process (metadata is
    decoded by the same C libraries as pixels, so ``--isolate`` must cover it too)."""
    return read_each(paths, read_info, overrides, isolate)


def read_each(paths: list[str], read: Callable[[str, Overrides], T], overrides: Overrides = Overrides(),
              isolate: bool = False) -> list[T]:
    """``read(path, overrides)`` of every file (e.g. :func:`ptc.ingest.read_size`), each in a child
    process with ``isolate``."""
    if not isolate:
        return [read(p, overrides) for p in paths]
    reader = IsolatedReader(overrides, read)
    try:
        return [reader(p) for p in paths]
    finally:
        reader.close()
