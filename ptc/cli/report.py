"""``ptc report RESULT.json -o DIR``: figures and one self-contained HTML page from a saved result."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click

from ptc.cli.common import handle_errors
from ptc.core.errors import InputError
from ptc.core.results import SCHEMA, load_result
from ptc.report.html import write_report
from ptc.report.plots import FORMATS

#: What a report reads from a result; a document without them cannot be drawn.
REQUIRED_KEYS = ("summary", "channels", "inputs", "parameters", "stages")
REQUIRED_CHANNEL_KEYS = ("name", "fit", "points", "black_level_dn", "clip_level_dn")


def read_result_file(path: str) -> dict[str, Any]:
    """The ``ptc.fit/1`` result in the JSON file ``path``, as plain data.

    Raises
    ------
    InputError : the file is missing or unreadable, is not JSON, or is not a complete ``ptc.fit/1`` result.
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(path, f"cannot read: {getattr(err, 'strerror', None) or err}") from None
    try:
        result = load_result(text)
    except json.JSONDecodeError as err:
        raise InputError(path, f"not JSON ({err.msg} at line {err.lineno})") from None
    except ValueError:
        raise InputError(path, f"not a {SCHEMA} result (no \"schema\": \"{SCHEMA}\")") from None
    missing = missing_keys(result)
    if missing:
        raise InputError(path, f"incomplete {SCHEMA} result (missing {', '.join(missing)})")
    return result


def missing_keys(result: dict[str, Any]) -> list[str]:
    """The keys a report needs that ``result`` lacks (``channels`` when there is no channel at all)."""
    missing = [k for k in REQUIRED_KEYS if k not in result]
    channels = result.get("channels")
    if not isinstance(channels, list) or not channels:
        return sorted(set(missing) | {"channels"}, key=REQUIRED_KEYS.index)
    return missing + [f"channels[{i}].{k}" for i, c in enumerate(channels)
                      for k in REQUIRED_CHANNEL_KEYS if not isinstance(c, dict) or k not in c]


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
        index = write_report(read_result_file(result_json), folder, fmt, force)
    click.echo(str(index))
