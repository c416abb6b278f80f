"""The ``ptc`` console script: imports the CLI inside a guard, so Ctrl-C during start-up is one line, exit 130.

(Importing the CLI and then a subcommand loads numpy, scipy, astropy and LibRaw — matplotlib for the
report commands: up to a second in which an interrupt would otherwise end in a traceback.)
"""

from __future__ import annotations

import sys


def run() -> None:
    """Start ``ptc``."""
    try:
        from ptc.cli import main
    except KeyboardInterrupt:
        exit_interrupted()
    main()


def exit_interrupted() -> None:
    """Say the run was interrupted, in one line, and exit 130."""
    sys.stderr.write("ptc: error: interrupted\n")
    sys.exit(130)
