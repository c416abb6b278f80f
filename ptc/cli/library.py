"""``ptc library DIR``: what a master library holds (its index refreshed from the headers when stale)."""

from __future__ import annotations

import click

from ptc.astro.library import Master, open_library, save_index
from ptc.cli.common import handle_errors
from ptc.core.errors import InputError
from ptc.report.text import align_rows


def _number(value: float | None) -> str:
    return "-" if value is None else f"{value:g}"


#: The listing's columns: header and how an entry shows in it.
COLUMNS = (
    ("kind", lambda m: m.kind),
    ("file", lambda m: m.file),
    ("camera", lambda m: m.settings.camera or "-"),
    ("size", lambda m: f"{m.settings.width}×{m.settings.height}"),
    ("CFA", lambda m: m.settings.cfa_pattern),
    ("ISO/gain/offset", lambda m: m.settings.describe_gain()),
    ("exposure s", lambda m: _number(m.exposure_s)),
    ("CCD-TEMP °C", lambda m: _number(m.temperature_c)),
    ("SET-TEMP °C", lambda m: _number(m.set_temperature_c)),
    ("BIASSUB", lambda m: "T" if m.bias_subtracted else "F"),
    ("frames", lambda m: _number(m.n_frames)),
    ("filter", lambda m: m.filter or "-"),
)


def listing(masters: list[Master], skipped: dict[str, str]) -> str:
    """The masters as a table (by kind, then file), then one line per FITS file not indexed."""
    rows = [tuple(label for label, _ in COLUMNS)]
    rows += [tuple(show(m) for _, show in COLUMNS) for m in sorted(masters, key=lambda m: (m.kind, m.file))]
    lines = [align_rows(rows) if masters else "no masters"]
    lines += [f"not indexed: {name}: {reason}" for name, reason in sorted(skipped.items())]
    return "\n".join(lines) + "\n"


@click.command("library")
@click.argument("folder", type=click.Path(file_okay=False))
@handle_errors
def command(folder):
    """List the masters in FOLDER (ptc darkframe --library, or copied in) and the files it cannot index."""
    library = open_library(folder)
    if not library.index_current:
        try:
            save_index(library)
        except InputError as err:
            click.echo(f"ptc: warning: index not updated: {err}", err=True)
    click.echo(listing(list(library.masters.values()), library.skipped), nl=False)
