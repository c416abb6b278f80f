"""The ``ptc`` console script: imports the CLI inside a guard, so Ctrl-C during start-up is one line, exit 130.

(Importing the CLI and then a subcommand loads numpy, scipy, astropy and LibRaw — matplotlib for the
report commands: up to a second in which an interrupt would otherwise end in a traceback.)

The process ends without the interpreter's teardown (:func:`skip_teardown`): once the command has
returned, its threads are joined and the atexit handlers have run, nothing is left to do but collect
every module and shut numba's LLVM down — 0.12 s of a run on the demo burst, more on large frames. A
background load of the compiled kernels still running is waited for first (:func:`finish_kernel_loads`).
"""

from __future__ import annotations

import atexit
import os
import sys

from ptc.interrupt import exit_interrupted

#: The status the command exited with (set once ``main`` has raised SystemExit).
_exit_status: list[int] = []


def run() -> None:
    """Start ``ptc`` (with the allocator kept from returning freed memory, :mod:`ptc.core.memory`)."""
    atexit.register(skip_teardown)  # registered first, so it runs after every other handler
    try:
        from ptc.core.memory import keep_freed_memory

        keep_freed_memory()
        from ptc.cli import main
    except KeyboardInterrupt:
        exit_interrupted()
    try:
        main()
    except SystemExit as done:
        _exit_status.append(exit_status(done.code))
        raise


def exit_status(code: object) -> int:
    """The process status ``sys.exit(code)`` gives: 0 for None, the number, else 1 (a message)."""
    if code is None:
        return 0
    return code if isinstance(code, int) else 1


#: The modules that load compiled kernels in background threads (each offers ``still_loading`` and
#: ``finish_loading``).
KERNEL_LOADERS = ("ptc.accumulate.kernels", "ptc.estimate.compiled")


def finish_kernel_loads() -> None:
    """Let the kernels' background loads this run started end: a first run compiles them into numba's cache
    (tens of seconds of CPU, the numpy twins doing the work meanwhile), and a process ending before they
    are written would leave every later run to compile them again. Said on a terminal when it is a wait."""
    loaders = [sys.modules[name] for name in KERNEL_LOADERS if name in sys.modules]
    if not any(module.still_loading() for module in loaders):
        return
    if sys.stderr is not None and sys.stderr.isatty():
        sys.stderr.write("ptc: compiling its numeric kernels into numba's cache (once per installation)...\n")
        sys.stderr.flush()
    for module in loaders:
        module.finish_loading()


def skip_teardown() -> None:
    """The last atexit handler: flush the streams and end the process with the command's status, skipping
    the interpreter's teardown (module docstring). Without a status (an uncaught error) the normal exit goes on."""
    if not _exit_status:
        return
    finish_kernel_loads()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe or stream: nothing more can reach it
            pass
    os._exit(_exit_status[0])
