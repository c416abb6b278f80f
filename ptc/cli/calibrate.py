"""``ptc calibrate LIGHTS... --dark master_dark.fits | --library DIR [--flat F] [--bias B] -o OUT``:
dark-subtract and flat-field lights."""

from __future__ import annotations

import warnings
from pathlib import Path

import click

from ptc.astro.calibrate import calibrate_frame, calibrated_bytes, read_calibration
from ptc.astro.library import TEMPERATURE_TOLERANCE_C, light_entry, open_library, select_masters
from ptc.cli.common import handle_errors, override_options, overrides_from, progress_bar
from ptc.core.atomic import write_atomically
from ptc.core.errors import InputError


@click.command("calibrate")
@click.argument("lights", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--dark", type=click.Path(dir_okay=False), default=None, help="Master dark (ptc darkframe).")
@click.option("--library", "library_dir", type=click.Path(file_okay=False), default=None,
              help="Master library (ptc darkframe --library): per light the matching dark, bias and flat.")
@click.option("--temperature-tolerance", "tolerance_c", type=click.FloatRange(min=0), default=TEMPERATURE_TOLERANCE_C,
              show_default=True, help="°C: warn when the library's nearest dark is farther from a light's temperature.")
@click.option("--flat", type=click.Path(dir_okay=False), default=None, help="Master flat FITS (over the library's).")
@click.option("--bias", type=click.Path(dir_okay=False), default=None,
              help="Master bias FITS (required with a bias-subtracted master dark; over the library's).")
@click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False), required=True,
              help="Folder for the calibrated frames (<name>_cal.fits).")
@click.option("--force", is_flag=True, help="Overwrite existing outputs.")
@override_options
@click.option("-q", "--quiet", is_flag=True, help="No progress bar, no log, no warnings.")
@handle_errors
def command(lights, dark, library_dir, tolerance_c, flat, bias, out_dir, force, black_dn, white_dn, pattern,
            exposure_s, quiet):
    """Subtract the master dark from each light (scaled by exposure), divide by the normalised flat.

    With --library DIR each light gets the matching masters (the choice is logged and recorded in
    DARKSEL/DARKTEMP); a light without a matching dark stops the run before any output.
    """
    from ptc.ingest import read_frame

    if (dark is None) == (library_dir is None):
        raise InputError(None, "give either --dark FILE or --library DIR")
    overrides = overrides_from(black_dn, white_dn, pattern, exposure_s)
    given = {role: path for role, path in (("dark", dark), ("flat", flat), ("bias", bias)) if path}
    selections = [None] * len(lights)
    if library_dir is not None:
        library = open_library(library_dir)
        selections = [select_masters(library, light_entry(path, overrides), tolerance_c, bias_given="bias" in given,
                                     flat_given="flat" in given) for path in lights]
    masters = {}
    folder = Path(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    with progress_bar(len(lights), "frames", enabled=not quiet) as bar:
        for path, selection in zip(lights, selections):
            chosen = {**(selection.paths() if selection else {}), **given}
            for master_path in set(chosen.values()) - set(masters):
                masters[master_path] = read_calibration(master_path)
            dark_frame, flat_frame, bias_frame = (masters.get(chosen.get(role)) for role in ("dark", "flat", "bias"))
            light = read_frame(path, overrides)
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                pixels, cards = calibrate_frame(light, dark_frame, flat_frame, bias_frame)
            notes = [str(w.message) for w in caught]
            if selection is not None:
                cards.update(selection.cards())
                notes = selection.warnings() + notes
                if not quiet:
                    click.echo(selection.describe())
            for note in notes if not quiet else ():
                click.echo(f"ptc: warning: {note}", err=True)
            target = folder / f"{Path(path).stem}_cal.fits"
            if target.resolve() == Path(path).resolve():
                raise InputError(path, "output would overwrite the input")
            write_atomically(target, calibrated_bytes(pixels, light, cards), force)
            bar.update(1)
