"""The ``ptc`` console script: imports the CLI inside a guard, so Ctrl-C during start-up is one line, exit 130.

(Importing the CLI and then a subcommand loads numpy, scipy, astropy and LibRaw — matplotlib for the
report commands: up to a second in which an interrupt would otherwise end in a traceback.)
"""

from __future__ import annotations

from ptc.interrupt import exit_interrupted


def run() -> None:
    """Start ``ptc``."""
    try:
        from ptc.cli import main
    except KeyboardInterrupt:
        exit_interrupted()
    main()
