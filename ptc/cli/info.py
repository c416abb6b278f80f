"""``ptc info FILE...``: what ptc reads from each file (size, CFA, levels, capture settings)."""

from __future__ import annotations

import dataclasses
import json
import math
import sys

import click

from ptc.cli.common import EXIT_BAD_INPUT, expand_paths, handle_errors, override_options, overrides_from, say
from ptc.core.errors import InputError
from ptc.core.printable import printable
from ptc.ingest import FrameInfo, read_info


def black_by_channel(info: FrameInfo) -> dict[str, list[float]]:
    """Return, per channel name, the distinct black levels (DN) of its tile positions, in tile order."""
    levels: dict[str, list[float]] = {name: [] for name in info.channel_names}
    for channel_row, black_row in zip(info.cfa_channels, info.black_level_dn):
        for channel, black_dn in zip(channel_row, black_row):
            if black_dn not in levels[info.channel_names[channel]]:
                levels[info.channel_names[channel]].append(black_dn)
    return levels


def _number(value: float | None, unit: str = "") -> str:
    """A number for the table, ``-`` when unknown."""
    if value is None:
        return "-"
    return f"{value:g}{' ' + unit if unit else ''}"


def _text(value: str | None) -> str:
    """A text value for the table, ``-`` when unknown."""
    return printable(value) if value else "-"


#: The rows of one file's block: label and how to show it.
ROWS = (
    ("format", lambda i: i.format),
    ("size", lambda i: f"{i.width} × {i.height} px"),
    ("pattern", lambda i: i.cfa_pattern),
    ("black", lambda i: ", ".join(f"{name} {'/'.join(f'{v:g}' for v in values)}"
                                  for name, values in black_by_channel(i).items()) + " DN"),
    ("white", lambda i: _number(i.white_level_dn, "DN")),
    ("bits", lambda i: _number(i.bits_per_sample)),
    ("ISO", lambda i: _number(i.iso)),
    ("gain setting", lambda i: _number(i.gain_setting)),
    ("exposure", lambda i: _number(i.exposure_s, "s")),
    ("temperature", lambda i: _number(i.temperature_c, "°C")),
    ("camera", lambda i: _text(i.camera)),
    ("timestamp", lambda i: _text(i.timestamp)),
)


def format_block(info: FrameInfo) -> str:
    """Return one file's description as an indented block of ``label  value`` lines."""
    width = max(len(label) for label, _ in ROWS)
    lines = [printable(info.path)] + [f"  {label:<{width}}  {show(info)}" for label, show in ROWS]
    lines += [f"  {'note':<{width}}  {printable(note)}" for note in info.notes]
    return "\n".join(lines)


def as_plain(info: FrameInfo) -> dict:
    """Return ``info`` as JSON-ready plain data; a non-finite level (unknown clip level) becomes null."""
    plain = dataclasses.asdict(info)
    plain["white_level_dn"] = info.white_level_dn if math.isfinite(info.white_level_dn) else None
    return plain


@click.command("info")
@click.argument("files", nargs=-1, required=True)
@click.option("--json", "as_json", is_flag=True, help="Print a JSON list with one object per file.")
@override_options
@handle_errors
def command(files, as_json, black_dn, white_dn, pattern, exposure_s, max_frame_pixels):
    """Show what ptc reads from each FILE: size, CFA pattern, levels and capture settings.

    Bad files are reported one per line on stderr; the others are still shown, and the exit
    code is 2 if any file was bad.
    """
    overrides = overrides_from(black_dn, white_dn, pattern, exposure_s, max_frame_pixels)
    infos, bad = [], 0
    for path in expand_each(files):
        try:
            if isinstance(path, InputError):
                raise path
            infos.append(read_info(path, overrides))
        except InputError as err:
            bad += 1
            say(f"ptc: error: {printable(err)}", err=True)
    if as_json:
        click.echo(json.dumps([as_plain(info) for info in infos], indent=2))
    elif infos:
        say("\n\n".join(format_block(info) for info in infos))
    if bad:
        sys.exit(EXIT_BAD_INPUT)


def expand_each(values) -> list:
    """Every value's files (:func:`expand_paths`), or its InputError in its place, so that one bad
    argument is reported and the others are still shown."""
    out: list = []
    for value in values:
        try:
            out += expand_paths([value], "frame file")
        except InputError as err:
            out.append(err)
    return out
