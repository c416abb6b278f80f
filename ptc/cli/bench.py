"""``ptc bench``: accuracy, run time and memory of ptc on simulated sensors, against truth, the
statistical bound, a naive numpy approach and the EMVA 1288 reference implementation (see ptc.qa.bench)."""

from __future__ import annotations

import shlex
from pathlib import Path

import click

from ptc.cli.common import handle_errors
from ptc.core.errors import InputError
from ptc.qa.bench import DEFAULT_GRID, QUICK_GRID, SUMMARY_NAME, run_bench


@click.command("bench")
@click.option("-o", "--output", "folder", type=click.Path(file_okay=False, path_type=Path), default=Path("ptc-bench"),
              show_default=True, help="Folder for accuracy.csv, emva.csv, accuracy.png and summary.md (replaced).")
@click.option("--quick", is_flag=True, help="A tiny grid (2 sensors, N = 2 and 4, one small size, one seed): seconds.")
@handle_errors
def command(folder, quick):
    """Benchmark ptc on simulated bursts and flat series; print the summary tables."""
    if folder.exists() and not folder.is_dir():
        raise InputError(str(folder), "exists and is not a folder")
    argv = ["ptc", "bench", "-o", str(folder)] + (["--quick"] if quick else [])
    written = run_bench(folder, QUICK_GRID if quick else DEFAULT_GRID, shlex.join(argv),
                        progress=lambda line: click.echo(line, err=True))
    click.echo(written[SUMMARY_NAME].read_text(encoding="utf-8"), nl=False)
    click.echo(f"wrote {', '.join(sorted(written))} to {folder}", err=True)
