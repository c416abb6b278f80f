"""The ``ptc`` console script: imports the CLI inside a guard, so Ctrl-C during start-up is one line, exit 130.

(Importing the CLI and then a subcommand loads numpy, scipy, astropy and LibRaw — matplotlib for the
report commands: up to a second in which an interrupt would otherwise end in a traceback.)
"""

from __future__ import annotations

from ptc.interrupt import exit_interrupted


def run() -> None:
    """Start ``ptc`` (with the allocator kept from returning freed memory, :mod:`ptc.core.memory`)."""
    try:
        from ptc.core.memory import keep_freed_memory

        keep_freed_memory()
        from ptc.cli import main
    except KeyboardInterrupt:
        exit_interrupted()
    main()
