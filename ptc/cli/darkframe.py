"""``ptc darkframe DARKS... -o master_dark.fits``: combine dark frames into a master dark with a defect map."""

from __future__ import annotations

import click

from ptc.astro.calibrate import write_master
from ptc.astro.combine import METHODS, CombineParameters
from ptc.astro.library import open_library, plan_darks, store_master
from ptc.astro.masters import build_master
from ptc.cli.common import expand_paths, handle_errors, override_options, overrides_from, progress_bar, say
from ptc.cli.options import Size
from ptc.core.atomic import check_targets, write_atomically
from ptc.core.errors import InputError
from ptc.core.printable import printable
from ptc.estimate.defects import DefectParameters, defect_table, defects_text, find_defects


def summary(master, defects) -> str:
    """Readable lines: what was combined, values rejected, defects found."""
    n_pixels = master.rejected.size
    lost = int((master.rejected > 0).sum())
    lines = [f"master dark      {master.n_frames} frames, {master.params.method}"
             f"{'' if master.params.method in ('mean', 'median') else f' {master.params.sigma_high:g}σ'}"
             f"{f', bias-subtracted ({master.bias_frames} bias frames)' if master.bias_subtracted else ''}",
             f"rejected values  {int(master.rejected.sum(dtype='int64'))} "
             f"({lost} pixels lost ≥ 1 value, {100 * lost / n_pixels:.3f} %; max {int(master.rejected.max())} per pixel)",
             f"hot pixels       {defects.hot_count}",
             f"dead pixels      {defects.dead_count}"]
    for level in defects.levels:
        lines.append(f"  {level.channel:5s} centre {level.centre_dn:.3f} DN, hot above {level.hot_threshold_dn:.3f} DN, "
                     f"dead below {level.dead_threshold_dn:.3f} DN (z = ±{level.k:.2f} of each side's tail model)")
    return "\n".join(lines) + "\n"


@click.command("darkframe")
@click.argument("darks", nargs=-1, required=True)
@click.option("-o", "--output", type=click.Path(dir_okay=False), default=None,
              help="Master dark FITS to write (darks of one group of settings).")
@click.option("--library", "library_dir", type=click.Path(file_okay=False), default=None,
              help="Master library folder: one master per group of settings, named from them and indexed.")
@click.option("--bias", "bias", multiple=True,
              help="Bias frame(s), a folder or a quoted glob; their combination is subtracted (BIASSUB=T). "
                   "Repeat the option per value.")
@click.option("--method", type=click.Choice(METHODS), default=CombineParameters.method, show_default=True,
              help="How each pixel's values are combined.")
@click.option("--sigma", type=click.FloatRange(min=0, min_open=True), default=CombineParameters.sigma_high,
              show_default=True, help="Rejection threshold (both sides), in scales from the median.")
@click.option("--false-alarm", type=click.FloatRange(min=0, min_open=True), default=DefectParameters.false_alarm,
              show_default=True, help="Expected number of normal pixels flagged hot (and dead) by chance.")
@click.option("--hot-pixels", "hot_pixels", type=click.Path(dir_okay=False), default=None,
              help="Also write the hot/dead pixel list (.json, else CSV).")
@click.option("--max-memory", type=Size("M", allow_zero=True), default="1024", show_default=True, metavar="SIZE",
              help="Hold frames that are not uncompressed FITS in memory up to this (2G, 500M; a bare number is "
                   "MiB), else in a scratch file.")
@click.option("--scratch-dir", type=click.Path(file_okay=False), default=None, help="Folder of the scratch file.")
@click.option("--force", is_flag=True, help="Overwrite existing output files.")
@override_options
@click.option("--threads", type=click.IntRange(1, 64), default=2, show_default=True, help="Decode/combine threads.")
@click.option("-q", "--quiet", is_flag=True, help="No progress bar, no summary.")
@handle_errors
def command(darks, output, library_dir, bias, method, sigma, false_alarm, hot_pixels, max_memory, scratch_dir, force,
            black_dn, white_dn, pattern, exposure_s, max_frame_pixels, threads, quiet):
    """Combine DARKS into a master dark (float32 FITS with BADPIX and NREJECT extensions).

    With --library DIR: one master per group of settings (camera, size, CFA, gain/ISO, offset, exposure,
    temperature), each written into DIR under a name made from its settings and indexed.
    """
    if (output is None) == (library_dir is None):
        raise InputError(None, "give either -o FILE (one master) or --library DIR (one master per group)")
    if library_dir is not None and hot_pixels:
        raise InputError(None, "--hot-pixels needs -o FILE (one master)")
    params = CombineParameters(method=method, sigma_low=sigma, sigma_high=sigma)
    overrides = overrides_from(black_dn, white_dn, pattern, exposure_s, max_frame_pixels)
    darks, bias = expand_paths(darks, "dark frame"), expand_paths(bias, "bias frame")
    check_targets([output, hot_pixels], force, [*darks, *bias])
    if library_dir is None:
        groups = [(None, list(darks), list(bias))]
    else:
        library = open_library(library_dir, missing_ok=True)
        groups = [(plan, plan.darks, plan.biases) for plan in plan_darks(library, darks, bias, overrides, force)]
    with progress_bar(sum(len(d) + len(b) for _, d, b in groups), "frames", enabled=not quiet) as bar:
        for plan, dark_paths, bias_paths in groups:
            master = build_master(dark_paths, overrides, params, bias_paths, threads, max_memory,
                                  scratch_dir, on_frames=bar.update)
            defects = find_defects(master.data, master.info, DefectParameters(false_alarm=false_alarm))
            if plan is None:
                write_master(output, master, defects, force, [*darks, *bias])
                if hot_pixels:
                    records = defect_table(defects, master.data, master.info)
                    write_atomically(hot_pixels, defects_text(records, hot_pixels.lower().endswith(".json")), force,
                                     [*darks, *bias])
                heading = ""
            else:
                library, entry = store_master(library, plan, master, defects)
                heading = printable(library.path(entry)) + (f" (replaces {printable(plan.replaces.file)})"
                                                             if plan.replaces else "") + "\n"
            if not quiet:
                say(heading + summary(master, defects), nl=False)
