"""The ``ptc`` command: one small module per subcommand, all thin layers over the library."""

from __future__ import annotations

import click

from ptc import __version__


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="ptc")
@click.option("--debug", is_flag=True, help="Show tracebacks instead of one-line errors.")
def main(debug: bool) -> None:
    """Characterize image sensors with the photon transfer method.

    Exit codes: 0 success, 1 internal error, 2 bad input, 130 interrupted.
    """


def _register() -> None:
    from ptc.cli import bench, budget, calibrate, compare, darkframe, export, fit, info, library, report, simulate

    for module in (fit, info, simulate, compare, report, budget, export, darkframe, calibrate, library, bench):
        main.add_command(module.command)


_register()
