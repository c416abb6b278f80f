"""``ptc fit FILES...``: characterize a sensor from a burst of raw frames of one static scene."""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING

import click

from ptc.accumulate.kernels import COMPILED_MIN_PIXELS, start_loading
from ptc.characterize.memory import check_burst_memory
from ptc.cli.common import (
    GreedyOption,
    expand_paths,
    handle_errors,
    override_options,
    overrides_from,
    progress_bar,
    say,
    warn,
)
from ptc.cli.options import check_outputs, max_memory_option, progress_options, result_outputs
from ptc.core.atomic import write_atomically
from ptc.core.printable import printable
from ptc.estimate.parameters import BinningParameters, FitParameters
from ptc.ingest import prefetch
from ptc.ingest.prefetch import PREFETCH_DTYPE

if TYPE_CHECKING:
    from ptc.characterize.calsets import CalsetParameters
    from ptc.characterize.series import SeriesParameters


@click.command("fit")
@click.argument("files", nargs=-1, required=False)
@result_outputs("ptc.fit/1")
@override_options
@click.option("--bins", "n_bins", type=click.IntRange(8, 1000), default=BinningParameters.n_bins, show_default=True,
              help="Photon-transfer bins, spaced evenly in √signal.")
@click.option("--min-bin-pixels", type=click.IntRange(10), default=BinningParameters.min_pixels_per_bin,
              show_default=True, help="Fewest pixels in a usable bin.")
@click.option("--clip-sigma", type=click.FloatRange(0), default=FitParameters.clip_sigma, show_default=True,
              help="Drop bins within this many temporal σ of the black or white clip point.")
@click.option("--dark", "darks", cls=GreedyOption, multiple=True,
              help="Dark frames (files, folders or quoted globs; all words up to the next option): dark current, "
                   "DSNU, read noise, hot pixels.")
@click.option("--flat", "flats", cls=GreedyOption, multiple=True, help="Flat fields (likewise): PRNU, dead pixels.")
@click.option("--bias", "biases", cls=GreedyOption, multiple=True, help="Bias frames (likewise): black level, read noise.")
@click.option("--prnu-highpass", type=click.IntRange(3), default=None,
              help="Remove illumination fall-off before PRNU: subtract a box filter of this side (CFA-plane px).")
@click.option("--defect-false-alarm", type=click.FloatRange(min=0, min_open=True), default=1.0, show_default=True,
              help="Expected normal pixels flagged hot or dead by chance (sets the threshold).")
@click.option("--defects-csv", type=click.Path(), default=None, help="Write the hot/dead pixel list as CSV.")
@click.option("--exposure-unit", type=click.Choice(["auto", "ns", "us"]), default="auto", show_default=True,
              help="EMVA 1288 descriptors only: unit of the exposure column (auto decides by plausibility).")
@click.option("--fit-range", type=(click.FloatRange(0, 100), click.FloatRange(0, 100)), default=None,
              help="EMVA 1288 descriptors only: levels fitted, in % of saturation.  [default: 0 70]")
@click.option("--align", "align_mode", type=click.Choice(["auto", "off"]), default="auto", show_default=True,
              help="auto: measure each frame's shift; a burst that moved is aligned by whole CFA periods "
                   "(read twice) and moving/misaligned pixels are masked. off: assume a tripod burst.")
@click.option("--no-drift-correction", is_flag=True, help="Do not remove illumination drift (flicker) variance.")
@click.option("--threads", type=click.IntRange(1, 64), default=2, show_default=True, help="Frames decoded in parallel.")
@click.option("--precision", type=str, default=None,
              help="Target relative standard error of the gain, e.g. 0.5% or 0.005: read frames only until it "
                   "is reached (the JSON records frames used and the precision achieved).")
@click.option("--max-pixels", type=click.IntRange(1000), default=None,
              help="Use at most about this many pixels per channel (a seeded subsample stratified by signal).")
@click.option("--skip-bad", is_flag=True,
              help="Leave out files that cannot be read or do not belong (other settings, levels or light), "
                   "with a warning each, instead of stopping.")
@click.option("--isolate", is_flag=True,
              help="Decode each file in a separate process: a decoder crash on a hostile file becomes that "
                   "file's error instead of ending the run (slower).")
@max_memory_option
@progress_options
@handle_errors
def command(files, as_json, output, report_dir, force, darks, flats, biases, prnu_highpass, defect_false_alarm,
            defects_csv, black_dn, white_dn, pattern, exposure_s, max_frame_pixels, n_bins, min_bin_pixels,
            clip_sigma, exposure_unit, fit_range, align_mode, no_drift_correction, threads, precision, max_pixels,
            skip_bad, isolate, max_memory, quiet, verbose):
    """Fit var = a·signal + b per CFA channel and report gain, read noise, full well, DR and SNR.

    FILES (files, folders or quoted globs) is a burst of raw frames of one static scene, flat fields at
    several exposure times (a photon-transfer series: pairs or bursts per level), or one EMVA 1288
    descriptor (EMVA1288_Data.txt).
    Without FILES: --flat at several exposures (a series), --flat with --bias or --dark (one level:
    Janesick's two-flats-two-biases gain), or --dark at several exposures with --bias.
    """
    if not files and not (darks or flats or biases):
        raise click.UsageError("give FILES (a burst, a flat-field series or an EMVA 1288 descriptor) or "
                               "--flat/--dark/--bias sets")
    target_precision = parse_fraction(precision, "--precision")  # a usage error before anything is read
    overrides = overrides_from(black_dn, white_dn, pattern, exposure_s, max_frame_pixels)
    check_outputs(output, report_dir, force, defects_csv)  # before anything is read
    files = expand_paths(files, "frame file")
    darks, flats, biases = (expand_paths(darks, "dark frame"), expand_paths(flats, "flat field"),
                            expand_paths(biases, "bias frame"))
    inputs = [*files, *darks, *flats, *biases]
    check_outputs(output, report_dir, force, defects_csv, inputs=inputs)
    if len(files) > 1 and not isolate:  # the first frames decode while the stages below are imported
        size = check_burst_memory(files, overrides, threads, align_mode != "off", max_memory,
                                  report=bool(report_dir), sets=(darks, flats, biases))
        prefetched = prefetch.start(files, overrides, threads)
        if prefetched:
            click.get_current_context().call_on_close(prefetch.discard)
            if align_mode != "off":  # the first frame's shift reference is built beside the imports too
                from ptc.align.shift import AlignParameters, discard_ahead, start_head
                from ptc.ingest.burst import prefetched_first

                start_head(lambda: prefetched_first(overrides), AlignParameters())
                click.get_current_context().call_on_close(discard_ahead)
        if size is not None and (prefetched or size.pixels < COMPILED_MIN_PIXELS):
            start_loading(size.pixels, PREFETCH_DTYPE)  # the kernels load (or, small frames, never) meanwhile too
    # The pipeline's modules are imported only now, while the prefetch decodes (ptc.ingest.prefetch); those of
    # the dark/flat/bias sets, series, pixel maps, defect list and text report only when they are used.
    from ptc.characterize.burst import CalibrationInputs, Parameters, characterize_with_sets

    params = Parameters(
        binning=BinningParameters(n_bins=n_bins, min_pixels_per_bin=min_bin_pixels, max_pixels=max_pixels),
        fit=FitParameters(clip_sigma=clip_sigma),
        correct_drift=not no_drift_correction,
        threads=threads,
        align_mode=align_mode,
        precision=target_precision,
        max_memory_bytes=max_memory,
    )
    sets = CalibrationInputs(darks, flats, biases,
                             calset_parameters(prnu_highpass, defect_false_alarm, threads)
                             if darks or flats or biases else None)
    series = None if fit_range is None else series_for_fit_range(params.fit, fit_range)
    sampler, grabbed, on_burst = None, {}, None
    if report_dir:
        from ptc.estimate.pixel_maps import PixelSampler, maps_from_burst

        sampler = PixelSampler()

        def on_burst(burst) -> None:
            grabbed.update(maps=maps_from_burst(burst))

    def on_frame(frame) -> None:
        bar.update(1)
        if sampler is not None:
            sampler.add(frame)

    with progress_bar(len(files), "frames", enabled=not (as_json or quiet)) as bar:
        result, analysed = characterize_with_sets(
            list(files), overrides, params, on_frame=on_frame, series=series, exposure_unit=exposure_unit,
            skip_bad=skip_bad, isolate=isolate, sets=sets,
            on_burst=on_burst,
            on_reread=lambda label, n_frames: next_pass(bar, label, n_frames))
    for skipped in result.inputs.get("skipped", []):
        warn(f"{skipped['file']}: {skipped['reason']} (skipped)")
    if verbose:
        for stage in result.stages["ran"]:
            say(f"ptc: stage {printable(stage)}: ran", err=True)
        for stage in result.stages["skipped"]:
            say(f"ptc: stage {printable(stage['stage'])}: skipped — {printable(stage['reason'])}", err=True)
    text = result.to_json()
    if output:
        write_atomically(output, text, force, inputs)
    if defects_csv:
        from ptc.estimate.defects import defects_text

        write_atomically(defects_csv, defects_text(analysed.defects if analysed else [], as_json=False), force, inputs)
    if report_dir:
        from ptc.estimate.pixel_maps import PixelData
        from ptc.report.html import write_report
        if not (as_json or quiet):
            say(f"writing the report to {printable(report_dir)} …", err=True)
        static = result.inputs.get("alignment", {}).get("static", True)
        index = write_report(result.to_dict(), report_dir, force=force,
                             pixels=PixelData(grabbed.get("maps"),
                                              sampler if static and sampler.positions is not None else None,
                                              analysed.defect_mask if analysed else None,
                                              analysed.prnu_maps if analysed else None))
        if not (as_json or quiet):
            say(f"report: {printable(index)}", err=True)
    if as_json:
        sys.stdout.write(text)
    else:
        from ptc.report.text import full_report

        say(full_report(result), nl=False)


def calset_parameters(prnu_highpass: int | None, false_alarm: float, threads: int) -> CalsetParameters:
    """The dark/flat/bias analysis's parameters from the options (importing that analysis: only sets need it)."""
    from ptc.characterize.calsets import CalsetParameters

    return CalsetParameters(prnu_highpass_px=prnu_highpass, false_alarm=false_alarm, threads=threads)


def series_for_fit_range(fit: FitParameters, fit_range: tuple[float, float]) -> SeriesParameters:
    """The series analysis's parameters for ``--fit-range`` (percent of saturation) and the fit thresholds ``fit``
    (importing that analysis: only a series needs it)."""
    from ptc.characterize.series import SeriesParameters

    return SeriesParameters(fit=fit, fit_range=(fit_range[0] / 100.0, fit_range[1] / 100.0))


def next_pass(bar, label: str, n_frames: int):
    """Start the bar over for another pass over the frames (``label``: what it does); its per-frame callback."""
    bar.reset(total=n_frames)
    bar.set_description(label)
    return lambda frame: bar.update(1)


def parse_fraction(text: str | None, option: str) -> float | None:
    """``"0.5%"`` → 0.005, ``"0.005"`` → 0.005; a value outside (0, 1) is a usage error."""
    if text is None:
        return None
    try:
        value = float(text[:-1]) / 100.0 if text.endswith("%") else float(text)
    except ValueError:
        raise click.BadParameter(f"{text!r} is not a number or a percentage", param_hint=option) from None
    if not 0.0 < value < 1.0:
        raise click.BadParameter(f"{text!r} must be between 0 and 100 %", param_hint=option)
    return value
