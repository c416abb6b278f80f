"""Shared CLI plumbing: error → exit code mapping, options defined once, the progress bar."""

from __future__ import annotations

import functools
import sys

import click

from ptc.errors import PtcError
from ptc.ingest import Overrides

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130


def fail(message: str, code: int) -> "NoReturn":  # noqa: F821
    """Print one line ``ptc: error: <message>`` on stderr and exit with ``code``."""
    click.echo(f"ptc: error: {message}", err=True)
    sys.exit(code)


def handle_errors(command):
    """Wrap a command body: PtcError → one line + exit 2; Ctrl-C → exit 130; bugs → exit 1.

    With ``--debug`` on the root group the traceback is shown instead.
    """

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        debug = bool(click.get_current_context().find_root().params.get("debug"))
        try:
            return command(*args, **kwargs)
        except PtcError as err:  # InputError and the other typed errors: bad input
            if debug:
                raise
            fail(str(err), EXIT_BAD_INPUT)
        except KeyboardInterrupt:
            fail("interrupted", EXIT_INTERRUPTED)
        except Exception as err:  # a bug: say so in one line unless --debug
            if debug:
                raise
            fail(f"internal error: {type(err).__name__}: {err} (rerun with --debug for the traceback)",
                 EXIT_INTERNAL)

    return wrapper


def override_options(command):
    """Options that supply metadata a file lacks: --black, --white, --pattern, --exposure."""
    command = click.option("--exposure", "exposure_s", type=float, default=None,
                           help="Exposure time in seconds, for files that lack it.")(command)
    command = click.option("--pattern", type=str, default=None,
                           help="CFA pattern (RGGB, BGGR, GRBG, GBRG or mono), for files that lack it.")(command)
    command = click.option("--white", "white_dn", type=float, default=None,
                           help="White (clip) level in DN, overriding the file's.")(command)
    command = click.option("--black", "black_dn", type=float, default=None,
                           help="Black level in DN (all channels), overriding the file's.")(command)
    return command


def overrides_from(black_dn, white_dn, pattern, exposure_s) -> Overrides:
    """Build the ingest Overrides from the shared CLI options."""
    return Overrides(black_dn=black_dn, white_dn=white_dn, pattern=pattern, exposure_s=exposure_s)


def progress_bar(total: int, unit: str, enabled: bool = True):
    """A tqdm bar on stderr, shown only when enabled and stderr is a terminal."""
    from tqdm import tqdm

    return tqdm(total=total, unit=f" {unit}", file=sys.stderr, leave=False,
                disable=not (enabled and sys.stderr.isatty()))
