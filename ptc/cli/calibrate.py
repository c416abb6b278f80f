"""``ptc calibrate LIGHTS... --dark master_dark.fits [--flat F] -o DIR``: dark-subtract and flat-field lights."""

from __future__ import annotations

import warnings
from pathlib import Path

import click

from ptc.atomic import write_atomically
from ptc.calibrate import calibrate_frame, calibrated_bytes, read_calibration
from ptc.cli.common import handle_errors, override_options, overrides_from, progress_bar
from ptc.errors import InputError


@click.command("calibrate")
@click.argument("lights", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--dark", type=click.Path(dir_okay=False), required=True, help="Master dark (ptc darkframe).")
@click.option("--flat", type=click.Path(dir_okay=False), default=None, help="Master flat FITS.")
@click.option("--bias", type=click.Path(dir_okay=False), default=None,
              help="Master bias FITS (required with a bias-subtracted master dark).")
@click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False), required=True,
              help="Folder for the calibrated frames (<name>_cal.fits).")
@click.option("--force", is_flag=True, help="Overwrite existing outputs.")
@override_options
@click.option("-q", "--quiet", is_flag=True, help="No progress bar, no warnings.")
@handle_errors
def command(lights, dark, flat, bias, out_dir, force, black_dn, white_dn, pattern, exposure_s, quiet):
    """Subtract the master dark from each light (scaled by exposure), divide by the normalised flat."""
    from ptc.ingest import read_frame

    masters = {role: read_calibration(path) if path else None for role, path in
               (("dark", dark), ("flat", flat), ("bias", bias))}
    folder = Path(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    overrides = overrides_from(black_dn, white_dn, pattern, exposure_s)
    with progress_bar(len(lights), "frames", enabled=not quiet) as bar:
        for path in lights:
            light = read_frame(path, overrides)
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                pixels, cards = calibrate_frame(light, masters["dark"], masters["flat"], masters["bias"])
            for warning in caught if not quiet else ():
                click.echo(f"ptc: warning: {warning.message}", err=True)
            target = folder / f"{Path(path).stem}_cal.fits"
            if target.resolve() == Path(path).resolve():
                raise InputError(path, "output would overwrite the input")
            write_atomically(target, calibrated_bytes(pixels, light, cards), force)
            bar.update(1)
