"""The ``ptc`` console script: imports the CLI inside a guard, so Ctrl-C during start-up is one line, exit 130.

(Importing the CLI loads numpy, scipy, astropy, matplotlib and LibRaw: about a second in which an
interrupt would otherwise end in a traceback.)
"""

from __future__ import annotations

import sys


def run() -> None:
    """Start ``ptc``."""
    try:
        from ptc.cli import main
    except KeyboardInterrupt:
        sys.stderr.write("ptc: error: interrupted\n")
        sys.exit(130)
    main()
