"""``ptc export``: a saved result as a darktable noise profile or as CSV tables."""

from __future__ import annotations

import contextlib
import os

import click

from ptc.cli.common import handle_errors, read_json_file
from ptc.cli.report import read_result_file
from ptc.core.atomic import write_atomically
from ptc.core.errors import InputError
from ptc.report.export import (
    darktable_document,
    darktable_json,
    darktable_profile,
    merge_darktable,
    points_csv,
    summary_csv,
)
from ptc.report.sweep import DARKTABLE_CAVEAT, darktable_sweep_document, read_sweep_file


@contextlib.contextmanager
def naming(path: str):
    """Give an InputError raised without a file the name ``path``."""
    try:
        yield
    except InputError as err:
        if err.path is not None:
            raise
        raise InputError(path, err.reason) from None


def darktable_text(result_json: str, merge_into: str | None, maker, model, iso) -> str:
    """The darktable document: the result's one entry, or ``merge_into``'s profiles with it added."""
    with naming(result_json):
        entry = darktable_profile(read_result_file(result_json), maker, model, iso)
    if merge_into is None:
        return darktable_json(darktable_document(entry))
    with naming(merge_into):
        return darktable_json(merge_darktable(read_json_file(merge_into, "darktable noiseprofiles.json"), entry))


def same_file(a: str, b: str) -> bool:
    """True when both paths name one existing file."""
    with contextlib.suppress(OSError):
        return os.path.samefile(a, b)
    return False


def sweep_export(sweep: dict, path: str, fmt: str, merge_into: str | None, maker, model, iso) -> str:
    """A sweep's export: darktable profiles for every ISO of the camera (the domain caveat printed)."""
    if fmt != "darktable":
        raise InputError(path, "a ptc.sweep/1 result exports as --darktable (one profile per ISO); "
                               "export one ISO's ptc.fit/1 result for CSV")
    if iso is not None:
        raise InputError(None, "--iso does not apply to a sweep: every ISO of it is exported")
    into = None
    if merge_into is not None:
        into = read_json_file(merge_into)
    with naming(path):
        document = darktable_sweep_document(sweep, maker, model, into)
    click.echo(DARKTABLE_CAVEAT, err=True)
    return darktable_json(document)


@click.command("export")
@click.argument("result_json", type=click.Path())
@click.option("--darktable", "fmt", flag_value="darktable",
              help="A darktable noiseprofiles.json entry (a, b per R, G, B; signal normalized to [0, 1]).")
@click.option("--csv", "fmt", flag_value="csv", help="The photon-transfer points of every channel as CSV.")
@click.option("--summary-csv", "fmt", flag_value="summary-csv",
              help="The summary and per-channel figures with standard errors as CSV.")
@click.option("-o", "--output", type=click.Path(), default=None, help="Write here (atomically) instead of stdout.")
@click.option("--force", is_flag=True, help="Overwrite the output file.")
@click.option("--merge", "merge_into", type=click.Path(), default=None,
              help="With --darktable: add or replace this camera and ISO in a copy of this noiseprofiles.json "
                   "(the file itself is never changed).")
@click.option("--maker", default=None, help="With --darktable: the maker [default: the camera name's first word].")
@click.option("--model", default=None, help="With --darktable: the model [default: the rest of the camera name].")
@click.option("--iso", type=click.IntRange(min=1), default=None, help="With --darktable: the ISO [default: the result's].")
@handle_errors
def command(result_json, fmt, output, force, merge_into, maker, model, iso):
    """Export RESULT_JSON (a ptc.fit/1 file) for other tools: --darktable, --csv or --summary-csv."""
    if fmt is None:
        raise InputError(None, "choose what to export: --darktable, --csv or --summary-csv")
    if fmt != "darktable" and (merge_into or maker or model or iso):
        raise InputError(None, "--merge, --maker, --model and --iso go with --darktable only")
    if output is not None and merge_into is not None and same_file(output, merge_into):
        raise InputError(output, "is the --merge input; write the merged copy elsewhere")
    sweep = read_sweep_file(result_json)
    if sweep is not None:
        text = sweep_export(sweep, result_json, fmt, merge_into, maker, model, iso)
    elif fmt == "darktable":
        text = darktable_text(result_json, merge_into, maker, model, iso)
    else:
        result = read_result_file(result_json)
        text = points_csv(result) if fmt == "csv" else summary_csv(result)
    if output is None:
        click.echo(text, nl=False)
    else:
        write_atomically(output, text, force, [result_json, *([merge_into] if merge_into else [])])
