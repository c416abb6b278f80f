"""The ``ptc`` command: one small module per subcommand, all thin layers over the library."""

from __future__ import annotations

import importlib

import click

from ptc.core.version import __version__
from ptc.interrupt import exit_interrupted

#: Subcommand name → module (imported only when that subcommand runs, so ``ptc fit`` does not load
#: matplotlib or the benchmark code).
COMMANDS = {name: f"ptc.cli.{name}" for name in
            ("fit", "sweep", "info", "simulate", "compare", "report", "budget", "export", "darkframe", "calibrate",
             "library", "bench", "fleet")}


class LazyGroup(click.Group):
    """A group whose subcommands are imported on first use."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return list(COMMANDS)

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name not in COMMANDS:
            return None
        try:
            return importlib.import_module(COMMANDS[name]).command
        except KeyboardInterrupt:
            exit_interrupted()


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="ptc")
@click.option("--debug", is_flag=True, help="Show tracebacks instead of one-line errors.")
def main(debug: bool) -> None:
    """Characterize image sensors with the photon transfer method.

    Exit codes: 0 success, 1 internal error, 2 bad input, 130 interrupted.
    """
