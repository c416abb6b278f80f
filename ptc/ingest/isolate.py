"""Decode untrusted files in a separate process, so that a decoder crash is that file's error.

LibRaw is C: a hostile file could crash the whole process. With ``--isolate`` every file is decoded
in a child process (started with ``spawn``, never ``fork``, which is unsafe with LibRaw's threads);
when the child dies, the file that killed it is reported as an InputError and a new child takes the
next file. The cost is one process start per run (~1 s) and a copy of each frame between processes.
"""

from __future__ import annotations

import multiprocessing
import pickle
import signal
from collections.abc import Callable
from typing import TypeVar

from ptc.core.errors import InputError
from ptc.ingest import Frame, FrameInfo, FrameSize, Overrides, read_frame, read_info

T = TypeVar("T")

#: Seconds a stopped child is given to end after SIGTERM before it is killed.
STOP_TIMEOUT_S = 5.0


class IsolatedReader:
    """A callable ``path -> Frame`` (or FrameInfo, with ``read=read_info``) that runs ``read(path,
    overrides)`` in a child process.

    The child is one ``spawn``-ed process and one pipe of which the parent holds only its own end, so a child
    that dies (mid-decode, or mid-way through sending a frame) is seen at once as the end of that pipe. (A
    ``ProcessPoolExecutor`` was used before: when its worker was stopped while a result was on its way, the
    pool's manager thread waited on the result pipe forever, and so did the process's exit.)
    """

    def __init__(self, overrides: Overrides = Overrides(),
                 read: Callable[[str, Overrides], Frame | FrameInfo | FrameSize] = read_frame):
        self.overrides, self.read = overrides, read
        self._child: multiprocessing.process.BaseProcess | None = None
        self._conn = None

    def __call__(self, path: str):
        if self._child is None:
            self._start()
        try:
            self._conn.send((self.read, path, self.overrides))
            ok, value = self._conn.recv()
        except (EOFError, OSError):  # the child died: the decoder crashed on this file
            self.close()
            raise InputError(path, "the decoder crashed on this file (it was decoded in an isolated process; "
                                   "the run goes on without it only with --skip-bad)") from None
        if not ok:
            raise value
        return value

    def _start(self) -> None:
        context = multiprocessing.get_context("spawn")
        mine, theirs = context.Pipe()
        child = context.Process(target=serve, args=(theirs,), name="ptc-isolated-decoder", daemon=True)
        child.start()
        theirs.close()  # the child's end lives in the child only: its death closes the pipe
        self._child, self._conn = child, mine

    def close(self) -> None:
        """Stop the child process now (also mid-decode, e.g. on Ctrl-C or SIGTERM): a decoder left
        running would outlive the run, and so would the resource tracker it holds open."""
        child, conn = self._child, self._conn
        self._child = self._conn = None
        if conn is not None:
            conn.close()
        if child is None:
            return
        child.terminate()
        child.join(timeout=STOP_TIMEOUT_S)
        if child.is_alive():
            child.kill()
            child.join()


def serve(conn) -> None:
    """The child's loop: for each ``(read, path, overrides)`` received, send back ``(True, read(path,
    overrides))`` or ``(False, the exception)``; ends when the parent's end closes. Ctrl-C is the parent's to
    handle (the terminal sends it to the child too): the parent stops the child."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    while True:
        try:
            read, path, overrides = conn.recv()
        except (EOFError, OSError):
            return
        try:
            answer = (True, read(path, overrides))
        except Exception as err:  # noqa: BLE001 — the parent raises it: the file's own error
            answer = (False, err)
        try:
            conn.send(answer)
        except (TypeError, AttributeError, ValueError, pickle.PicklingError) as err:  # an answer that cannot cross
            conn.send((False, InputError(path, f"its result cannot be sent from the isolated decoder ({err})")))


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
