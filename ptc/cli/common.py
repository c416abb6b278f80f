"""Shared CLI plumbing: error → exit code mapping, file arguments, options defined once, the
progress bar, and the one way to print for a person (control characters escaped)."""

from __future__ import annotations

import contextlib
import errno
import functools
import glob
import io
import math
import os
import stat
import sys
import warnings
from collections.abc import Iterable
from pathlib import Path
from typing import NoReturn

import click

from ptc.core.errors import InputError, PtcError
from ptc.core.printable import printable
from ptc.ingest import DEFAULT_MAX_FRAME_PIXELS, Overrides, is_frame_candidate
from ptc.ingest.decoders import DECODERS
from ptc.interrupt import describe as describe_interrupt
from ptc.interrupt import exit_code as interrupt_exit_code
from ptc.interrupt import terminating_signals_raise

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130


#: errno values that are the run's environment, not a bug: a full disk or quota, a read-only file
#: system, a permission, too many open files. Reported in one line with exit 2 (like bad input).
ENVIRONMENT_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM,
                                errno.EMFILE, errno.ENFILE, errno.EIO, errno.ENOMEM, errno.EFBIG})


def fail(message: str, code: int) -> NoReturn:
    """Print one line ``ptc: error: <message>`` on stderr (control characters escaped) and exit with ``code``."""
    click.echo(f"ptc: error: {printable(message)}", err=True)
    sys.exit(code)


def warn(message: str) -> None:
    """Print one line ``ptc: warning: <message>`` on stderr, control characters escaped."""
    click.echo(f"ptc: warning: {printable(message)}", err=True)


def say(text: str, err: bool = False, nl: bool = True) -> None:
    """Print text for a person: line breaks kept, every other control character escaped (values that
    may hold line breaks of their own, such as file names, are escaped where the text is built)."""
    click.echo(printable(text, keep_newlines=True), err=err, nl=nl)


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
    """Wrap a command body: PtcError → one line + exit 2; click's usage errors → click's message + exit 2;
    Ctrl-C → exit 130; bugs → exit 1.

    With ``--debug`` on the root group the traceback is shown instead (and LibRaw's own messages).
    """

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        debug = bool(click.get_current_context().find_root().params.get("debug"))
        try:
            with native_stderr_silenced(enabled=not debug and _stderr_is_a_real_file()), \
                    terminating_signals_raise(), warnings.catch_warnings():
                if not debug:  # Python's warning text (source paths, code lines) is not ptc's output
                    warnings.simplefilter("ignore")
                return command(*args, **kwargs)
        except PtcError as err:  # InputError and the other typed errors: bad input
            if debug:
                raise
            fail(str(err), EXIT_BAD_INPUT)
        except (click.ClickException, click.exceptions.Exit, click.Abort):  # click's own: usage errors exit 2
            raise
        except KeyboardInterrupt as err:  # Ctrl-C (130), SIGTERM/SIGHUP (128 + N)
            fail(describe_interrupt(err), interrupt_exit_code(err))
        except MemoryError:
            if debug:
                raise
            fail("out of memory: the run needs more memory than this process may use (fewer --threads, "
                 "--max-pixels, or a machine with more memory)", EXIT_BAD_INPUT)
        except RecursionError:
            if debug:
                raise
            fail("input nested too deeply to be read", EXIT_BAD_INPUT)
        except OSError as err:
            if debug:
                raise
            if err.errno in ENVIRONMENT_ERRNOS:
                where = f"{err.filename}: " if err.filename else ""
                fail(f"{where}{err.strerror or err}", EXIT_BAD_INPUT)
            fail(f"internal error: {type(err).__name__}: {err} (rerun with --debug for the traceback)",
                 EXIT_INTERNAL)
        except Exception as err:  # a bug: say so in one line unless --debug
            if debug:
                raise
            fail(f"internal error: {type(err).__name__}: {err} (rerun with --debug for the traceback)",
                 EXIT_INTERNAL)

    return wrapper


class GreedyOption(click.Option):
    """A repeatable option that also takes the values after it, up to the next option or folder change.

    So ``--dark darks/*.dng`` (expanded by the shell into many words) gives all the darks to
    ``--dark`` rather than the first to ``--dark`` and the rest to the burst. The values after the
    first belong to the option while they are not an option (``-x``, ``--x``, ``--``) and lie in the
    same folder as the first: ``--dark darks/*.dng burst/*.dng`` leaves the burst to the burst.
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
            folder = _folder_of(value)
            while state.rargs and not state.rargs[0].startswith("-") and _folder_of(state.rargs[0]) == folder:
                values.append(state.rargs.pop(0))
            for one in values:
                process(one, state)
        return take_all


def _folder_of(value: str) -> str:
    """The folder a file argument lies in (a folder argument is its own), for :class:`GreedyOption`."""
    path = Path(value)
    return os.path.normpath(path if path.is_dir() else path.parent)


GLOB_CHARACTERS = "*?["


def expand_paths(values: Iterable[str], what: str = "file") -> list[str]:
    """The files named by command-line values: files, folders or quoted globs, the same for every
    file argument of every command.

    A folder gives its files that can be frames, sorted (:func:`ptc.ingest.is_frame_candidate`: not
    hidden, not text such as a simulator's ``truth.json`` or a sidecar, not a JPEG preview); a quoted
    glob its matches, sorted. Raises InputError, naming the value, for a missing file, a glob that
    matches nothing, a folder without frames, and anything that is not a regular file (a FIFO would
    block the run forever, a device is not a frame).
    """
    out: list[str] = []
    for value in values:
        if os.path.isdir(value):
            found = [str(p) for p in sorted(Path(value).iterdir())
                     if not p.name.startswith(".") and is_frame_candidate(p)]
            if not found:
                raise InputError(value, f"folder holds no {what}s ptc can read")
            out += found
        elif any(ch in value for ch in GLOB_CHARACTERS) and not os.path.lexists(value):
            matches = sorted(glob.glob(value))
            if not matches:
                raise InputError(value, f"no {what} matches this pattern")
            out += expand_paths(matches, what)
        else:
            out.append(check_regular_file(value, what))
    return out


def check_regular_file(path: str, what: str = "file") -> str:
    """``path`` if it names an existing regular file (through links); InputError saying what it is otherwise."""
    from ptc.core.atomic import file_kind

    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise InputError(path, "no such file") from None
    except OSError as err:
        raise InputError(path, f"cannot read ({err.strerror or err})") from None
    if stat.S_ISDIR(mode):
        raise InputError(path, f"is a directory, expected a {what}")
    if not stat.S_ISREG(mode):
        raise InputError(path, f"is not a regular file (a {file_kind(mode)}), expected a {what}")
    return path


#: Largest JSON document read (bytes); a ptc.fit/1 result is a few hundred kB.
MAX_JSON_BYTES = 256 * 2 ** 20


def read_json_file(path: str, what: str = "JSON file", not_json: str = "not JSON"):
    """The JSON document in the regular file ``path``; InputError naming the file when it is not one, is
    unreadable, not UTF-8, too large, not JSON (``not_json`` says so), or nested too deeply for the parser."""
    import json

    try:
        mode = os.stat(path).st_mode
    except OSError as err:
        raise InputError(path, f"cannot read ({err.strerror or err})") from None
    if stat.S_ISDIR(mode):
        raise InputError(path, f"cannot read ({os.strerror(errno.EISDIR)})")
    check_regular_file(path, what)
    try:
        if os.path.getsize(path) > MAX_JSON_BYTES:
            raise InputError(path, f"is larger than {MAX_JSON_BYTES // 2 ** 20} MiB, not a {what}")
        text = Path(path).read_text(encoding="utf-8")
    except OSError as err:
        raise InputError(path, f"cannot read ({err.strerror or err})") from None
    except UnicodeDecodeError:
        raise InputError(path, f"not UTF-8 text, expected a {what}") from None
    try:
        return json.loads(text, parse_constant=_not_a_json_number, parse_float=_finite_float)
    except json.JSONDecodeError as err:
        raise InputError(path, f"{not_json} ({err.msg} at line {err.lineno})") from None
    except ValueError as err:  # NaN, Infinity, 1e999: not JSON numbers
        raise InputError(path, f"{not_json} ({err})") from None
    except RecursionError:
        raise InputError(path, "JSON nested too deeply to be read") from None


def _not_a_json_number(name: str):
    raise ValueError(f"{name} is not a JSON number")


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"{text} is beyond the range of a number")
    return value


def _stderr_is_a_real_file() -> bool:
    """True when sys.stderr is the process's fd 2 (not a test runner's capture buffer)."""
    try:
        return sys.stderr.fileno() == 2
    except (AttributeError, ValueError, io.UnsupportedOperation):
        return False


class FiniteFloat(click.ParamType):
    """A finite number, at least ``low`` (or above it, when ``low_open``): ``nan``, ``inf`` and
    out-of-range values are usage errors, never recorded."""

    name = "number"

    def __init__(self, low: float | None = None, low_open: bool = False):
        self.low, self.low_open = low, low_open

    def convert(self, value, param, ctx):
        try:
            number = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number", param, ctx)
        if not math.isfinite(number):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        if self.low is not None and (number <= self.low if self.low_open else number < self.low):
            self.fail(f"{value!r} must be {'above' if self.low_open else 'at least'} {self.low:g}", param, ctx)
        return number


#: Where ``--decoder`` keeps its value (``click.Context.meta``), for :func:`overrides_from`.
DECODER_KEY = "ptc.decoder"


def _keep_decoder(ctx: click.Context, param: click.Parameter, value: str) -> str:
    ctx.meta[DECODER_KEY] = value
    return value


def override_options(command):
    """Options that supply metadata a file lacks (--black, --white, --pattern, --exposure), the frame-size
    guard --max-frame-pixels, and how frames are decoded (--decoder, read back by :func:`overrides_from`)."""
    command = click.option("--decoder", type=click.Choice(DECODERS), default="auto",
                           show_default=True, expose_value=False, callback=_keep_decoder,
                           help="Raw decoder for a burst's frames after the first: flashraw (pip install "
                                "'ptc[fast]') where it is installed and bit-identical to LibRaw on the first "
                                "frame (auto), LibRaw always, or flashraw always (an error where it cannot be "
                                "used). LibRaw decodes the first frame and describes every file.")(command)
    command = click.option("--max-frame-pixels", "max_frame_pixels", type=click.IntRange(min=1),
                           default=DEFAULT_MAX_FRAME_PIXELS, show_default=True,
                           help="Refuse frames whose header claims more pixels than this (a decompression-bomb "
                                "guard, far above any real sensor).")(command)
    command = click.option("--exposure", "exposure_s", type=FiniteFloat(0, low_open=True), default=None,
                           help="Exposure time in seconds, for files that lack it.")(command)
    command = click.option("--pattern", type=str, default=None,
                           help="CFA pattern (RGGB, BGGR, GRBG, GBRG or mono), for files that lack it.")(command)
    command = click.option("--white", "white_dn", type=FiniteFloat(0, low_open=True), default=None,
                           help="White (clip) level in DN, overriding the file's.")(command)
    command = click.option("--black", "black_dn", type=FiniteFloat(0), default=None,
                           help="Black level in DN (all channels), overriding the file's.")(command)
    return command


def overrides_from(black_dn, white_dn, pattern, exposure_s, max_frame_pixels=DEFAULT_MAX_FRAME_PIXELS) -> Overrides:
    """Build the ingest Overrides from the shared CLI options (``--decoder`` from the current context)."""
    context = click.get_current_context(silent=True)
    decoder = context.meta.get(DECODER_KEY, "auto") if context is not None else "auto"
    return Overrides(black_dn=black_dn, white_dn=white_dn, pattern=pattern, exposure_s=exposure_s,
                     max_frame_pixels=max_frame_pixels, decoder=decoder)


def progress_bar(total: int, unit: str, enabled: bool = True, label: str = "reading"):
    """A tqdm bar on stderr labelled with what is being done, shown only when enabled and stderr is a terminal."""
    from tqdm import tqdm

    return tqdm(total=total, unit=f" {unit}", desc=label, file=sys.stderr, leave=False,
                disable=not (enabled and sys.stderr.isatty()))
