"""``ptc budget``: the noise budget of a measured result, or of a sensor described by its numbers."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import click

from ptc.cli.common import handle_errors, say
from ptc.cli.report import read_result_file
from ptc.core.atomic import write_atomically
from ptc.core.errors import InputError
from ptc.report.budget import (
    DEFAULT_BITS,
    DEFAULT_MIN_SNR_DB,
    SensorSpec,
    budget_figure,
    budget_report,
    noise_budget,
    spec_from_result,
)
from ptc.report.plots import FORMATS, figure_bytes

#: The options that describe a sensor: SensorSpec field → (flag, type, help).
SPEC_OPTIONS = {
    "full_well_e": ("--full-well-e", float, "Full well at base ISO, e- (or estimate it with --pixel-pitch-um)."),
    "read_noise_e": ("--read-noise-e", float, "Read noise, e- rms, quantization excluded."),
    "gain_e_per_dn": ("--gain-e-per-dn", float, "Conversion gain at base ISO, e-/DN "
                                                "[default: the ADC range spans the full well]."),
    "bits": ("--bits", int, f"ADC bits [default: {DEFAULT_BITS}, or the result's]."),
    "iso_gain": ("--iso-gain", float, "Analog gain over base ISO (×2 per stop); the saturation falls with it "
                                      "[default: 1]."),
    "exposure_s": ("--exposure-s", float, "Exposure time, s [default: the result's]."),
    "dark_current_e_per_s": ("--dark-current-e-per-s", float, "Mean dark current, e-/s [default: 0]."),
    "pixel_pitch_um": ("--pixel-pitch-um", float, "Pixel pitch, µm: estimates the full well when it is not given."),
    "qe": ("--qe", float, "Quantum efficiency in (0, 1], to show the signals in photons."),
}


def spec_options(command):
    """Add one option per SensorSpec field of SPEC_OPTIONS (all default to None: not given)."""
    for field_name, (flag, kind, text) in reversed(SPEC_OPTIONS.items()):
        command = click.option(flag, field_name, type=kind, default=None, help=text)(command)
    return command


def build_spec(result_json: str | None, given: dict) -> SensorSpec:
    """The spec of the result file (when given) with every option that was given replacing its value."""
    given = {k: v for k, v in given.items() if v is not None}
    if result_json is not None:
        spec = spec_from_result(read_result_file(result_json), result_json, given.get("exposure_s"))
        return dataclasses.replace(spec, **given)
    if "read_noise_e" not in given:
        raise InputError(None, "give a ptc.fit/1 RESULT_JSON, or at least --read-noise-e and --full-well-e")
    return SensorSpec(**{"full_well_e": None, "bits": DEFAULT_BITS, **given})


@click.command("budget")
@click.argument("result_json", type=click.Path(), required=False)
@spec_options
@click.option("--min-snr-db", type=float, default=DEFAULT_MIN_SNR_DB, show_default=True,
              help="Lowest usable SNR, for the second dynamic range (0 dB: SNR 1; 14 dB: Rose's SNR 5).")
@click.option("--json", "as_json", is_flag=True, help="Print one ptc.budget/1 JSON object instead of the tables.")
@click.option("--figure", "figure_path", type=click.Path(), default=None,
              help="Also write the stacked-bar figure of the shares (.png or .svg).")
@click.option("--force", is_flag=True, help="Overwrite the figure file.")
@handle_errors
def command(result_json, min_snr_db, as_json, figure_path, force, **given):
    """Noise in e-, SNR and each source's share of the variance (photon, read, dark current, quantization)
    at black, 18 % grey and saturation; the affine model; dynamic range two ways.

    From RESULT_JSON (a ptc.fit/1 file: gain, read noise, full well, bits, exposure) or from the options
    alone; options given with RESULT_JSON replace its values (what if the exposure were 30 s?).
    """
    budget = noise_budget(build_spec(result_json, given), min_snr_db)
    if figure_path is not None:
        fmt = Path(figure_path).suffix.lstrip(".").lower()
        if fmt not in FORMATS:
            raise InputError(figure_path, f"unknown figure format (expected .{' or .'.join(FORMATS)})")
        write_atomically(figure_path, figure_bytes(budget_figure(budget), fmt), force)
    if as_json:
        document = {**budget.to_dict(), "inputs": {"result": result_json}}
        sys.stdout.write(json.dumps(document, indent=2, allow_nan=False, ensure_ascii=False) + "\n")
    else:
        say(budget_report(budget), nl=False)
