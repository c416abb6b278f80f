"""``ptc report RESULT.json -o DIR``: figures and one self-contained HTML page from a saved result."""

from __future__ import annotations

from typing import Any

import click

from ptc.cli.common import handle_errors, read_json_file, say
from ptc.core.errors import InputError
from ptc.core.printable import printable
from ptc.core.results import result_problem
from ptc.report.html import write_report
from ptc.report.plots import FORMATS


def read_result_file(path: str) -> dict[str, Any]:
    """The ``ptc.fit/1`` result in the JSON file ``path``, as plain data.

    Raises
    ------
    InputError : the file is missing, not a regular file or unreadable, is not JSON, or is not a complete,
        well-typed ``ptc.fit/1`` result (:func:`ptc.core.results.result_problem` names the key).
    """
    result = read_json_file(path, "ptc.fit/1 JSON file")
    problem = result_problem(result)
    if problem:
        raise InputError(path, problem)
    return result


@click.command("report")
@click.argument("result_json", type=click.Path())
@click.option("-o", "--output", "folder", type=click.Path(), required=True,
              help="Folder for index.html and the figures (created if missing).")
@click.option("--format", "fmt", type=click.Choice(FORMATS), default="png", show_default=True,
              help="Figure format; index.html embeds the same images.")
@click.option("--force", is_flag=True, help="Write into a non-empty folder, replacing the report's files.")
@handle_errors
def command(result_json, folder, fmt, force):
    """Draw the photon transfer curve, variance vs mean and SNR, and write one HTML page, from RESULT_JSON
    (a ptc.fit/1 result; a ptc.sweep/1 result gets the sweep report)."""
    from ptc.report.sweep import read_sweep_file, write_sweep_report

    sweep = read_sweep_file(result_json)
    if sweep is not None:
        index = write_sweep_report(sweep, folder, fmt, force)
    else:
        index = write_report(read_result_file(result_json), folder, fmt, force, inputs=[result_json])
    say(printable(index))
