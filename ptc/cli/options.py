"""Options shared by several commands, declared once (as rasterio's ``rio`` does): each decorator adds
the same flags, names and help to every command that produces that kind of output."""

from __future__ import annotations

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
