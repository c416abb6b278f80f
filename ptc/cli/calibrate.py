"""``ptc calibrate LIGHTS... --dark master_dark.fits | --library DIR [--flat F] [--bias B] -o OUT``:
dark-subtract and flat-field lights."""

from __future__ import annotations

import warnings
from pathlib import Path

import click

from ptc.astro.calibrate import calibrate_frame, calibrated_bytes, read_calibration
from ptc.astro.library import TEMPERATURE_TOLERANCE_C, light_entry, open_library, select_masters
from ptc.cli.common import (
    check_regular_file,
    expand_paths,
    handle_errors,
    override_options,
    overrides_from,
    progress_bar,
    say,
    warn,
)
from ptc.core.atomic import check_targets, write_atomically
from ptc.core.errors import InputError
from ptc.core.printable import printable


@click.command("calibrate")
@click.argument("lights", nargs=-1, required=True)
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
            exposure_s, max_frame_pixels, quiet):
    """Subtract the master dark from each light (scaled by exposure), divide by the normalised flat.

    With --library DIR each light gets the matching masters (the choice is logged and recorded in
    DARKSEL/DARKTEMP); a light without a matching dark stops the run before any output.
    """
    from ptc.ingest import read_frame

    if (dark is None) == (library_dir is None):
        raise InputError(None, "give either --dark FILE or --library DIR")
    overrides = overrides_from(black_dn, white_dn, pattern, exposure_s, max_frame_pixels)
    lights = expand_paths(lights, "light frame")
    given = {role: check_regular_file(path, f"master {role}")
             for role, path in (("dark", dark), ("flat", flat), ("bias", bias)) if path}
    folder = Path(out_dir)
    targets = output_names(lights, folder)
    if folder.is_dir():
        check_targets(targets, force, [*lights, *given.values()])
    selections = [None] * len(lights)
    if library_dir is not None:
        library = open_library(library_dir)
        selections = [select_masters(library, light_entry(path, overrides), tolerance_c, bias_given="bias" in given,
                                     flat_given="flat" in given) for path in lights]
    masters = {}
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise InputError(out_dir, f"cannot create the output folder: {err.strerror or err}") from None
    with progress_bar(len(lights), "frames", enabled=not quiet, label="calibrating") as bar:
        for path, selection, target in zip(lights, selections, targets):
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
                    say(printable(selection.describe()))
            for note in notes if not quiet else ():
                warn(note)
            write_atomically(target, calibrated_bytes(pixels, light, cards), force, [*lights, *given.values()])
            bar.update(1)
    if not quiet:
        say(f"calibrated {len(lights)} light{'s' * (len(lights) != 1)} into {printable(folder)} "
            f"({printable(targets[0].name)}{' …' if len(targets) > 1 else ''})")


def output_names(lights: list[str], folder: Path) -> list[Path]:
    """``<folder>/<stem>_cal.fits`` per light; InputError when two lights would share one (two
    ``light_001.fits`` from different folders would silently overwrite each other)."""
    targets, seen = [], {}
    for path in lights:
        target = folder / f"{Path(path).stem}_cal.fits"
        if target.name in seen:
            raise InputError(path, f"its output {target.name} would overwrite that of {seen[target.name]} "
                                   "(lights of the same name: calibrate them into separate folders)")
        seen[target.name] = path
        targets.append(target)
    return targets
