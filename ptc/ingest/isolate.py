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

from ptc.core.errors import InputError
from ptc.ingest import Frame, Overrides, read_frame


class IsolatedReader:
    """A callable ``path -> Frame`` that runs ``read(path, overrides)`` in a child process."""

    def __init__(self, overrides: Overrides = Overrides(), read: Callable[[str, Overrides], Frame] = read_frame):
        self.overrides, self.read = overrides, read
        self._pool: ProcessPoolExecutor | None = None

    def __call__(self, path: str) -> Frame:
        if self._pool is None:
            self._pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"))
        try:
            return self._pool.submit(self.read, path, self.overrides).result()
        except BrokenProcessPool:
            self.close()
            raise InputError(path, "the decoder crashed on this file (it was decoded in an isolated process; "
                                   "the run goes on without it only with --skip-bad)") from None

    def close(self) -> None:
        """Stop the child process."""
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None
