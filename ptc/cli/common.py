"""Shared CLI plumbing: error → exit code mapping, options defined once, the progress bar."""

from __future__ import annotations

import contextlib
import functools
import io
import os
import sys
from typing import NoReturn

import click

from ptc.core.errors import PtcError
from ptc.ingest import Overrides

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130


def fail(message: str, code: int) -> NoReturn:
    """Print one line ``ptc: error: <message>`` on stderr and exit with ``code``."""
    click.echo(f"ptc: error: {message}", err=True)
    sys.exit(code)


@contextlib.contextmanager
def native_stderr_silenced(enabled: bool = True):
    """Send what C libraries write to file descriptor 2 (LibRaw's "Unexpected end of file"...) to
    /dev/null, while Python's ``sys.stderr`` keeps writing to the real stderr.

    ptc reports every decode failure itself, in one line naming the file; LibRaw's own messages
    would only add unlabelled noise. ``--debug`` keeps them.
    """
    if not enabled:
        yield
        return
    sys.stderr.flush()
    saved_fd = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    python_stderr = sys.stderr
    try:
        os.dup2(devnull, 2)
        sys.stderr = io.TextIOWrapper(os.fdopen(os.dup(saved_fd), "wb", buffering=0), write_through=True,
                                      errors="backslashreplace")
        yield
    finally:
        sys.stderr.flush()
        sys.stderr.close()
        sys.stderr = python_stderr
        os.dup2(saved_fd, 2)
        os.close(saved_fd)
        os.close(devnull)


def handle_errors(command):
    """Wrap a command body: PtcError → one line + exit 2; Ctrl-C → exit 130; bugs → exit 1.

    With ``--debug`` on the root group the traceback is shown instead (and LibRaw's own messages).
    """

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        debug = bool(click.get_current_context().find_root().params.get("debug"))
        try:
            with native_stderr_silenced(enabled=not debug and _stderr_is_a_real_file()):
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


class GreedyOption(click.Option):
    """A repeatable option that also takes the values after it, up to the next option.

    So ``--dark darks/*.dng`` (expanded by the shell into many words) gives all the darks to
    ``--dark`` rather than the first to ``--dark`` and the rest to the burst. Values before the next
    ``-x``/``--x`` word (or ``--``) belong to the option.
    """

    def add_to_parser(self, parser, ctx):
        result = super().add_to_parser(parser, ctx)
        for name in self.opts:
            option = parser._long_opt.get(name) or parser._short_opt.get(name)
            if option is not None:
                option.process = self._greedy(option.process)
        return result

    @staticmethod
    def _greedy(process):
        def take_all(value, state):
            values = [value]
            while state.rargs and not state.rargs[0].startswith("-"):
                values.append(state.rargs.pop(0))
            for one in values:
                process(one, state)
        return take_all


def expand_paths(values: tuple[str, ...]) -> list[str]:
    """Files from option values that may be files, folders (their files, sorted) or quoted globs."""
    import glob
    import os

    out: list[str] = []
    for value in values:
        if os.path.isdir(value):
            out += sorted(os.path.join(value, f) for f in os.listdir(value) if not f.startswith("."))
        elif any(ch in value for ch in "*?[") and not os.path.exists(value):
            out += sorted(glob.glob(value)) or [value]
        else:
            out.append(value)
    return out


def _stderr_is_a_real_file() -> bool:
    """True when sys.stderr is the process's fd 2 (not a test runner's capture buffer)."""
    try:
        return sys.stderr.fileno() == 2
    except (AttributeError, ValueError, io.UnsupportedOperation):
        return False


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
