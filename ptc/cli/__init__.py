"""The ``ptc`` command: one small module per subcommand, all thin layers over the library."""

from __future__ import annotations

import importlib

import click

from ptc.core.version import __version__
from ptc.interrupt import exit_interrupted

#: Subcommand name → the one-line summary ``ptc --help`` lists. Each equals the first sentence of the
#: command's docstring (a test checks it), so the listing needs no import: the commands' modules load
#: numpy, LibRaw, astropy or matplotlib, seconds on a busy machine.
SUMMARIES = {
    "fit": "Fit var = a·signal + b per CFA channel and report gain, read noise, full well, DR and SNR.",
    "sweep": "Characterize a camera across its ISOs: FILES (frames, folders walked recursively, quoted globs) are "
             "grouped by ISO, each group is fitted as `ptc fit` fits a burst, and the sweep is modelled: two-stage "
             "read noise per conversion-gain segment, the switch ISO, digital ISOs, ISO invariance, unity gain and "
             "dynamic range per ISO (docs/sweep.md).",
    "info": "Show what ptc reads from each FILE: size, CFA pattern, levels and capture settings.",
    "simulate": "Simulate a raw burst of PROFILE (a shipped name or a JSON file) into a folder of DNGs.",
    "compare": "Compare every {value, stderr, unit} figure of the summary and of each channel (matched by name) "
               "in two ptc.fit/1 results.",
    "report": "Draw the photon transfer curve, variance vs mean and SNR, and write one HTML page, from RESULT_JSON "
              "(a ptc.fit/1 result; a ptc.sweep/1 result gets the sweep report).",
    "budget": "Noise in e-, SNR and each source's share of the variance (photon, read, dark current, quantization) "
              "at black, 18 % grey and saturation; the affine model; dynamic range two ways.",
    "export": "Export RESULT_JSON (a ptc.fit/1 file) for other tools: --darktable, --csv or --summary-csv.",
    "darkframe": "Combine DARKS into a master dark (float32 FITS with BADPIX and NREJECT extensions).",
    "calibrate": "Subtract the master dark from each light (scaled by exposure), divide by the normalised flat.",
    "library": "List the masters in FOLDER (ptc darkframe --library, or copied in) and the files it cannot index.",
    "bench": "Benchmark ptc on simulated bursts and flat series; print the summary tables.",
    "fleet": "Characterize each UNIT as `ptc fit` would, spread over a Dask cluster.",
}
#: Subcommand name → module (imported only when that subcommand runs, so ``ptc fit`` does not load
#: matplotlib or the benchmark code).
COMMANDS = {name: f"ptc.cli.{name}" for name in SUMMARIES}


def shortened(text: str, limit: int) -> str:
    """``text`` cut at a word boundary to at most ``limit`` characters, "..." marking the cut."""
    if len(text) <= limit:
        return text
    return text[:max(limit - 3, 1)].rsplit(" ", 1)[0].rstrip(",;:") + "..."


class LazyGroup(click.Group):
    """A group whose subcommands are imported on first use; its help lists them from :data:`SUMMARIES`."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return list(COMMANDS)

    def make_context(self, *args, **kwargs) -> click.Context:
        """Parse the command line (``--help`` prints here); Ctrl-C is the one-line exit 130, not click's "Aborted!"."""
        try:
            return super().make_context(*args, **kwargs)
        except KeyboardInterrupt:
            exit_interrupted()

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except KeyboardInterrupt:
            exit_interrupted()

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        """The command list of ``ptc --help``, as click lays it out, without importing a command."""
        limit = formatter.width - 6 - max(len(name) for name in SUMMARIES)
        rows = [(name, shortened(SUMMARIES[name], limit)) for name in SUMMARIES]
        with formatter.section("Commands"):
            formatter.write_dl(rows)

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
