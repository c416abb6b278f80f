"""Options shared by several commands, declared once (as rasterio's ``rio`` does): each decorator adds
the same flags, names and help to every command that produces that kind of output."""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable

import click

from ptc.core.atomic import check_targets


def result_outputs(schema: str) -> Callable:
    """``--json``, ``-o/--output``, ``--report`` and ``--force`` for a command whose result is one
    ``schema`` JSON document (the parameters ``as_json``, ``output``, ``report_dir``, ``force``)."""
    options = [
        click.option("--json", "as_json", is_flag=True, help=f"Print the {schema} JSON object on stdout (nothing else)."),
        click.option("-o", "--output", type=click.Path(), default=None,
                     help="Also write the JSON result to this file (atomically)."),
        click.option("--report", "report_dir", type=click.Path(), default=None,
                     help="Also write plots and a self-contained HTML report into this folder."),
        click.option("--force", is_flag=True,
                     help="Overwrite an existing output file (or reuse a non-empty report folder)."),
    ]

    def decorate(command: Callable) -> Callable:
        for option in reversed(options):
            command = option(command)
        return command
    return decorate


def progress_options(command: Callable) -> Callable:
    """``-q/--quiet`` (no progress bar) and ``-v/--verbose`` (one line per stage or group on stderr)."""
    command = click.option("-v", "--verbose", is_flag=True,
                           help="One line per stage on stderr: what ran, what was skipped and why.")(command)
    return click.option("-q", "--quiet", is_flag=True, help="No progress bar.")(command)


class Size(click.ParamType):
    """A memory size: ``2G``, ``500M``, ``1.5GiB``, ``64k`` (binary units: K = 1024 bytes); a bare number
    is in ``default_unit`` (``""``: bytes); 0 only with ``allow_zero``. Converts to bytes (int)."""

    name = "size"
    UNITS = {"": 1, "K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}

    def __init__(self, default_unit: str = "", allow_zero: bool = False) -> None:
        self.default_unit, self.allow_zero = default_unit, allow_zero

    def convert(self, value, param, ctx) -> int:
        if isinstance(value, int):
            return value
        match = re.fullmatch(r"\s*(\d+(?:\.\d*)?|\.\d+)\s*([kKmMgGtT]?)(?:i?[bB])?\s*", str(value))
        if match is None:
            self.fail(f"{value!r} is not a size such as 2G, 500M or 64k", param, ctx)
        number, unit = match.groups()
        size = int(float(number) * self.UNITS[(unit or self.default_unit).upper()])
        if size < 0 or (size == 0 and not self.allow_zero):
            self.fail(f"{value!r} is not a positive size", param, ctx)
        return size


def max_memory_option(command: Callable) -> Callable:
    """``--max-memory SIZE`` (the parameter ``max_memory``, bytes or None): the run is refused before
    decoding when its estimated memory exceeds it (or what the process may use, when less)."""
    return click.option("--max-memory", "max_memory", type=Size(), default=None, metavar="SIZE",
                        help="Refuse, before decoding, a run whose estimated memory exceeds this (e.g. 2G, 500M); "
                             "the process's own limits (ulimit -v, cgroup, available memory) apply too.")(command)


def check_outputs(output: str | None, report_dir: str | None, force: bool, *files: str | None,
                  inputs: Iterable[str] = ()) -> None:
    """Refuse, before any work, an output file, report folder or extra file that exists without
    ``force``, cannot be a target (not a regular file, an unwritable folder), is one of ``inputs`` or
    shares its name with another output: the run must not end with nowhere to put its result."""
    inputs = list(inputs)
    check_targets([output, *files], force, inputs)
    if report_dir:
        from ptc.report.html import check_folder  # matplotlib only when a report is wanted
        check_folder(report_dir, force, inputs)
