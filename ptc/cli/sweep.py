"""``ptc sweep FILES...``: a camera across its ISOs (one burst per ISO) → ``ptc.sweep/1``."""

from __future__ import annotations

import os
import sys

import click

from ptc.characterize.burst import Parameters
from ptc.characterize.sweep import SweepProgress, characterize_sweep, sweep_files
from ptc.cli.common import expand_paths, handle_errors, override_options, overrides_from, progress_bar, say
from ptc.cli.options import check_outputs, max_memory_option, progress_options, result_outputs
from ptc.core.atomic import write_atomically
from ptc.core.printable import printable
from ptc.estimate.sweep_model import SweepParameters


def parse_pair(text: str | None, option: str, kind: type) -> tuple | None:
    """``"36x24"`` → (36.0, 24.0) (``kind`` float) or (9504, 6336) (int); None stays None; anything
    else is a usage error (exit 2)."""
    if text is None:
        return None
    words = text.lower().replace("×", "x").split("x")
    try:
        pair = tuple(kind(w) for w in words)
    except ValueError:
        pair = ()
    if len(pair) != 2 or min(pair) <= 0:
        raise click.BadParameter(f"{text!r} is not WIDTHxHEIGHT with two positive numbers", param_hint=option)
    return pair


@click.command("sweep")
@click.argument("files", nargs=-1, required=True)
@result_outputs("ptc.sweep/1")
@override_options
@click.option("--sensor-size", default=None, callback=lambda ctx, p, v: parse_pair(v, "--sensor-size", float),
              help="Sensor size in mm, WIDTHxHEIGHT (e.g. 35.9x23.9): needed for the photographic DR.")
@click.option("--sensor-pixels", default=None, callback=lambda ctx, p, v: parse_pair(v, "--sensor-pixels", int),
              help="The sensor's full size in pixels, WIDTHxHEIGHT, when the files are crops [default: the files'].")
@click.option("--threads", type=click.IntRange(1, 64), default=2, show_default=True, help="Frames decoded in parallel.")
@max_memory_option
@progress_options
@handle_errors
def command(files, as_json, output, report_dir, force, black_dn, white_dn, pattern, exposure_s, max_frame_pixels,
            sensor_size, sensor_pixels, threads, max_memory, quiet, verbose):
    """Characterize a camera across its ISOs: FILES (frames, folders walked recursively, quoted globs) are
    grouped by ISO, each group is fitted as `ptc fit` fits a burst, and the sweep is modelled: two-stage
    read noise per conversion-gain segment, the switch ISO, digital ISOs, ISO invariance, unity gain and
    dynamic range per ISO (docs/sweep.md)."""

    size_mm, pixels = sensor_size, sensor_pixels
    check_outputs(output, report_dir, force)
    paths = sweep_files([p for value in files for p in ([value] if os.path.isdir(value) else expand_paths((value,)))])
    with progress_bar(len(paths), "frames", enabled=not (as_json or quiet)) as bar:
        iso = [""]  # the group being read, for the bar's label

        def started(index, total, group):
            iso[0] = f"ISO {group.iso:g}"
            bar.set_description(f"{iso[0]}: group {index + 1}/{total}")

        def done(group, setting, reason):
            if not verbose:
                return
            if setting is None:
                say(f"ptc: ISO {group.iso:g}: {len(group.paths)} frames — not fitted: {printable(reason)}", err=True)
                return
            s = setting.result.summary
            say(f"ptc: ISO {group.iso:g}: {len(group.paths)} frames, gain {s['gain_e_per_dn'].value:.4g} ± "
                f"{s['gain_e_per_dn'].stderr:.2g} e-/DN, read noise {s['read_noise_e'].value:.4g} ± "
                f"{s['read_noise_e'].stderr:.2g} e- ({s['read_noise_dn'].value:.4g} DN)", err=True)

        def reread(label, n_frames):
            bar.total += n_frames  # the group's second pass: more frames to read, said on the bar
            bar.set_description(f"{iso[0]}: {label}")
            return lambda frame: bar.update(1)

        result = characterize_sweep(paths, overrides_from(black_dn, white_dn, pattern, exposure_s, max_frame_pixels),
                                    Parameters(threads=threads, max_memory_bytes=max_memory), SweepParameters(),
                                    pixels, size_mm,
                                    SweepProgress(started, lambda frame: bar.update(1), done, reread))
    data = result.to_dict()
    text = result.to_json()
    if output:
        write_atomically(output, text, force)
    if report_dir:
        from ptc.report.sweep import write_sweep_report
        write_sweep_report(data, report_dir, force=force)
    if as_json:
        sys.stdout.write(text)
    else:
        from ptc.report.sweep import sweep_text
        say(sweep_text(data), nl=False)
