"""The one-line exit for Ctrl-C, SIGTERM and SIGHUP, shared by the console script and the CLI
(standard library only, so it is importable before anything heavy)."""

from __future__ import annotations

import contextlib
import signal
import sys
from typing import NoReturn

#: Signals that end a run like Ctrl-C does: the same clean-up (no partial or temporary file, isolated
#: decoders stopped), then exit 128 + the signal's number.
TERMINATING_SIGNALS = tuple(s for s in (getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None)) if s)


class Terminated(KeyboardInterrupt):
    """Raised in the main thread when SIGTERM or SIGHUP arrives; a KeyboardInterrupt, so every
    clean-up that handles Ctrl-C handles it too."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _raise_terminated(signum, frame) -> NoReturn:
    raise Terminated(signum)


@contextlib.contextmanager
def terminating_signals_raise():
    """While inside, SIGTERM and SIGHUP raise :class:`Terminated` (main thread only; elsewhere a no-op)."""
    try:
        saved = {s: signal.signal(s, _raise_terminated) for s in TERMINATING_SIGNALS}
    except ValueError:  # not the main thread: signals cannot be caught here
        yield
        return
    try:
        yield
    finally:
        for s, handler in saved.items():
            signal.signal(s, handler)


def exit_code(err: KeyboardInterrupt) -> int:
    """130 for Ctrl-C, 128 + N for signal N."""
    return 128 + err.signum if isinstance(err, Terminated) else 130


def describe(err: KeyboardInterrupt) -> str:
    """``interrupted`` or ``terminated by SIGTERM``."""
    return f"terminated by {signal.Signals(err.signum).name}" if isinstance(err, Terminated) else "interrupted"


def exit_interrupted(err: KeyboardInterrupt | None = None) -> NoReturn:
    """Say the run was interrupted (or terminated), in one line, and exit 130 (128 + the signal)."""
    err = err if err is not None else KeyboardInterrupt()
    sys.stderr.write(f"ptc: error: {describe(err)}\n")
    sys.exit(exit_code(err))
