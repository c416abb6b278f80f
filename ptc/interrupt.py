"""The one-line exit for Ctrl-C, shared by the console script and the CLI (standard library only, so it is importable before anything heavy)."""

from __future__ import annotations

import sys
from typing import NoReturn


def exit_interrupted() -> NoReturn:
    """Say the run was interrupted, in one line, and exit 130."""
    sys.stderr.write("ptc: error: interrupted\n")
    sys.exit(130)
