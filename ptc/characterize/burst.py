"""The ``ptc fit`` data flow: ingest → group → accumulate → estimate → fit → result.

Each stage is a module of its own; this one only connects them and records what ran.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from ptc.accumulate.burst import (
    BurstAccumulator,
    BurstStatistics,
    DriftParameters,
    MixedSettings,
    accumulate,
    of_burst_size,
)
from ptc.accumulate.group import check_distinct_files, group_infos, single_group
from ptc.accumulate.rowbands import RowRegression
from ptc.align.shift import AlignParameters, FrameAlignment, ShiftMeter, apply_shifts, burst_crop, needs_second_read
from ptc.astro.frametypes import sort_by_frame_type
from ptc.characterize.assumed import exposure_assumptions
from ptc.characterize.fileseries import ExposureSeries, characterize_file_series, is_exposure_series, refuse_mixed
from ptc.characterize.handheld import Alignment, CorrectedMoments, assess
from ptc.characterize.memory import check_burst_memory
from ptc.core.buffers import BufferPool
from ptc.core.errors import InputError
from ptc.core.frame import FrameInfo
from ptc.core.results import Estimate, FitResult
from ptc.core.version import __version__
from ptc.estimate.bins import BinningParameters, drift_variance, illumination_factors, points_and_line_blocks
from ptc.estimate.camera import (
    CameraAnalysis,
    CameraParameters,
    adjust_points,
    analyse_camera,
    line_block_count,
    line_blocks,
    line_figures,
)
from ptc.estimate.compiled import start_loading as start_binning_kernels
from ptc.estimate.fit import (
    FitError,
    FitParameters,
    clip_reached,
    combine_fits,
    combined_signal2_term,
    derived_estimates,
    fit_channel,
    holds_no_light,
)
from ptc.estimate.flicker import BurstRowBands, RowFlickerParameters, burst_row_bands
from ptc.estimate.misfit import range_spread, widen_for_misfit, withhold_dependents
from ptc.estimate.precision import PrecisionParameters, frames_needed, more_frames, read_frames
from ptc.estimate.rowcol import band_finding
from ptc.ingest import Frame, Overrides, read_info
from ptc.ingest.burst import pool_capacity, read_burst
from ptc.ingest.emva import is_emva_descriptor, read_descriptor
from ptc.ingest.isolate import read_infos

if TYPE_CHECKING:  # the dark/flat/bias and series analyses are imported where used: a plain burst needs neither
    from ptc.characterize.calsets import CalibrationSets, CalsetParameters
    from ptc.characterize.series import SeriesParameters


@dataclass(frozen=True)
class Parameters:
    """Everything that shapes a result; recorded in the JSON under ``parameters``.

    correct_drift : remove the variance added by frame-to-frame illumination drift.
    drift : how the drift reference is built and which frames are too far from the first one's light.
    threads : frames decoded in parallel (LibRaw releases the GIL).
    align_mode : ``"auto"`` measures each frame's shift, aligns a burst that moved (whole CFA periods)
        and masks what alignment leaves; ``"off"`` treats the burst as static without looking.
    align : alignment thresholds.
    camera : thresholds of the camera-raw findings (:mod:`ptc.estimate.camera`).
    precision : target relative standard error of the gain (e.g. 0.005); frames are read only until it
        is reached (None: read every frame).
    misfit_withhold_fraction : under ``model_misfit``, a figure whose model error (half the spread between
        fits of the lower and upper half of the bins) exceeds this fraction of its value is withheld.
    precision_planning : how many frames a precision target is planned to need.
    max_memory_bytes : a burst run whose estimated memory (:mod:`ptc.characterize.memory`) exceeds this, or
        what the process may use when less, is refused before decoding (None: the process's limits only).
    row_flicker : the row-band (rolling-shutter flicker) test and correction (:mod:`ptc.estimate.flicker`).
    """

    binning: BinningParameters = field(default_factory=BinningParameters)
    fit: FitParameters = field(default_factory=FitParameters)
    correct_drift: bool = True
    drift: DriftParameters = field(default_factory=DriftParameters)
    threads: int = 2
    align_mode: str = "auto"
    align: AlignParameters = field(default_factory=AlignParameters)
    precision: float | None = None
    precision_planning: PrecisionParameters = field(default_factory=PrecisionParameters)
    misfit_withhold_fraction: float = 1.0
    camera: CameraParameters = field(default_factory=CameraParameters)
    max_memory_bytes: int | None = None
    row_flicker: RowFlickerParameters = field(default_factory=RowFlickerParameters)


@dataclass(frozen=True)
class CalibrationInputs:
    """Dark, flat and bias files given with a burst, and how to analyse them (:mod:`ptc.characterize.calsets`;
    ``params`` None: its defaults)."""

    darks: list[str] = field(default_factory=list)
    flats: list[str] = field(default_factory=list)
    bias: list[str] = field(default_factory=list)
    params: CalsetParameters | None = None

    def __bool__(self) -> bool:
        return bool(self.darks or self.flats or self.bias)

    def parameters(self) -> CalsetParameters:
        """``params``, or the defaults."""
        from ptc.characterize.calsets import CalsetParameters

        return self.params or CalsetParameters()


def characterize(paths: list[str], overrides: Overrides = Overrides(), params: Parameters = Parameters(),
                 on_frame: Callable[[Frame], None] | None = None, series: SeriesParameters | None = None,
                 exposure_unit: str = "auto", skip_bad: bool = False, isolate: bool = False,
                 sets: CalibrationInputs = CalibrationInputs()) -> FitResult:
    """Characterize a sensor from files: one EMVA 1288 descriptor (a flat/dark series), or a burst,
    with optional dark, flat and bias sets."""
    return characterize_with_sets(paths, overrides, params, on_frame, series, exposure_unit, skip_bad, isolate,
                                  sets)[0]


#: Told before the frames are read again (label, frames): returns the per-frame callback of that pass, or None.
OnReread = Callable[[str, int], Callable[[Frame], None] | None]


def characterize_with_sets(paths: list[str], overrides: Overrides = Overrides(), params: Parameters = Parameters(),
                           on_frame: Callable[[Frame], None] | None = None, series: SeriesParameters | None = None,
                           exposure_unit: str = "auto", skip_bad: bool = False, isolate: bool = False,
                           sets: CalibrationInputs = CalibrationInputs(),
                           on_burst: Callable[[BurstStatistics], None] | None = None,
                           on_reread: OnReread | None = None) -> tuple[FitResult, CalibrationSets | None]:
    """As :func:`characterize`, also returning the dark/flat/bias record (defects, PRNU maps) when sets
    were given; ``on_burst`` receives the burst's final per-pixel statistics (e.g. for report maps);
    ``on_reread`` is told of a second pass over the frames (:func:`characterize_source`)."""
    if len(paths) == 1 and is_emva_descriptor(paths[0]):
        if sets:
            raise InputError(paths[0], "an EMVA 1288 descriptor names its own darks: --dark/--flat/--bias do not apply")
        from ptc.characterize.series import characterize_series

        return characterize_series(read_descriptor(paths[0], exposure_unit), series_parameters(series, params.fit),
                                   params.threads), None
    typed = sort_by_frame_type(paths) if len(paths) > 1 else None
    if typed is not None:  # a folder of mixed calibration frames: FILES sorted into the burst and the sets
        sets = replace(sets, flats=sets.flats + typed.flats, darks=sets.darks + typed.darks,
                       bias=sets.bias + typed.bias)
        result, analysed = characterize_with_sets(typed.lights, overrides, params, on_frame, series, exposure_unit,
                                                  skip_bad, isolate, sets, on_burst, on_reread)
        result.inputs.setdefault("method", {})["frame_types"] = typed.describe()
        return result, analysed
    if not paths:
        if len(group_infos([read_info(p, overrides) for p in sets.flats])) > 1:
            return characterize_file_series(sets.flats, sets.darks, sets.bias, overrides,
                                            series_parameters(series, params.fit), params.threads), None
        from ptc.characterize.twolevel import characterize_without_burst

        return characterize_without_burst(sets.darks, sets.flats, sets.bias, overrides, sets.parameters())
    check_burst_memory(paths, overrides, params.threads, params.align_mode != "off", params.max_memory_bytes,
                       isolate, report=on_burst is not None, sets=(sets.darks, sets.flats, sets.bias))
    try:
        return with_sets(characterize_files(paths, overrides, params, on_frame, skip_bad, isolate, on_burst, on_reread),
                         sets,
                         overrides)
    except FitError as err:
        if sets.flats or not (sets.bias or sets.darks):
            raise
        from ptc.characterize.twolevel import characterize_without_burst

        result, analysed = characterize_without_burst(sets.darks, paths, sets.bias, overrides, sets.parameters())
        result.inputs["method"]["burst"] = (f"the files as a burst: {err} — no signal range for a photon-transfer "
                                            f"curve, so they were taken as one flat level against the biases/darks")
        return result, analysed
    except ExposureSeries as found:
        if sets.flats:
            raise InputError(None, "the files form a flat-field series: give the flats either as FILES or with "
                                   "--flat, not both") from None
        return characterize_file_series([i.path for i in found.infos], sets.darks, sets.bias, overrides,
                                        series_parameters(series, params.fit), params.threads, infos=found.infos), None


def series_parameters(series: SeriesParameters | None, fit: FitParameters) -> SeriesParameters:
    """``series``, or the series analysis's defaults with the burst's fit thresholds ``fit``."""
    from ptc.characterize.series import SeriesParameters

    return series or SeriesParameters(fit=fit)


def with_sets(result: FitResult, sets: CalibrationInputs, overrides: Overrides = Overrides()
              ) -> tuple[FitResult, CalibrationSets | None]:
    """Analyse the dark/flat/bias sets with the burst's gain and merge them into ``result``.

    Returns the result and the sets' own record (defect list and mask, which stay out of the JSON).
    """
    if not sets:
        return result, None
    from ptc.characterize.calsets import characterize_sets, merge_into

    analysed = characterize_sets(sets.darks, sets.flats, sets.bias, result.summary["gain_e_per_dn"], overrides,
                                 sets.parameters(), burst=result)
    return merge_into(result, analysed), analysed


def characterize_files(paths: list[str], overrides: Overrides = Overrides(), params: Parameters = Parameters(),
                       on_frame: Callable[[Frame], None] | None = None, skip_bad: bool = False,
                       isolate: bool = False, on_burst: Callable[[BurstStatistics], None] | None = None,
                       on_reread: OnReread | None = None) -> FitResult:
    """Read a burst of files, check they form one group, and characterize the sensor.

    Each file is decoded once; settings are checked frame by frame as they stream in. When a frame's
    settings differ, every file's metadata is read to name all the groups in the error. With
    ``skip_bad`` a file that cannot be read or does not belong (other settings, levels, light) is
    left out and listed in ``inputs.skipped`` instead. With ``isolate`` files are decoded in a child
    process, so a decoder crash is reported as that file's error.
    """
    check_burst_files(paths)
    skipped: dict[str, str] = {}
    read_findings: dict[tuple, dict] = {}  # (code, file) → what reading a file found (e.g. stream_inconsistent)

    def found(finding) -> None:
        read_findings.setdefault((finding.code, finding.evidence.get("path")), finding.to_dict())

    def skip(err: InputError) -> None:
        skipped.setdefault(err.path or "", err.reason)

    on_error = skip if skip_bad else None
    buffers = BufferPool(max(pool_capacity(params.threads), 3 * params.threads))  # frames, then planes
    try:
        result = characterize_source(lambda: read_burst(paths, overrides, params.threads, on_error, isolate, buffers,
                                                        on_finding=found),
                                     params, on_frame, on_reject=on_error, on_burst=on_burst, workspace=buffers,
                                     on_reread=on_reread)
    except MixedSettings:
        infos = read_infos(paths, overrides, isolate)
        if is_exposure_series(infos):
            raise ExposureSeries(infos) from None
        groups = group_infos(infos)
        if len(groups) > 1:
            refuse_mixed(groups)
        single_group(infos)
        raise
    except InputError as err:
        if skipped and err.path is None:  # every file was left out: say which and why
            raise InputError(None, f"{err.reason}: {skipped_listing(skipped)}") from None
        raise
    result.inputs.setdefault("findings", []).extend(read_findings.values())
    return record_files(result, skipped, len(paths))


def check_burst_files(paths: list[str]) -> None:
    """Raise InputError unless ``paths`` are at least 2 distinct files."""
    check_distinct_files(paths)
    if len(paths) < 2:
        raise InputError(paths[0] if paths else None,
                         "only 1 frame: a burst needs at least 2 frames of the same scene")


def record_files(result: FitResult, skipped: dict[str, str], n_files: int) -> FitResult:
    """Record in ``result.inputs`` the files left out (file → reason) and how many were given."""
    result.inputs["skipped"] = [{"file": path, "reason": reason} for path, reason in skipped.items()]
    result.inputs["precision"]["frames_available"] = n_files
    return result


def skipped_listing(skipped: dict[str, str], shown: int = 5) -> str:
    """``a.dng: reason; b.dng: reason … and N more`` for a message."""
    items = [f"{path}: {reason}" for path, reason in skipped.items()]
    more = f" … and {len(items) - shown} more" if len(items) > shown else ""
    return f"all {len(items)} files left out by --skip-bad ({'; '.join(items[:shown])}{more})"


def characterize_frames(frames: Iterable[Frame], params: Parameters = Parameters(),
                        on_frame: Callable[[Frame], None] | None = None) -> FitResult:
    """Characterize the sensor from in-memory frames (e.g. the simulator's).

    A burst that moved is read twice (measure, then align), so ``frames`` should be a sequence;
    a one-shot iterator works for static bursts only.
    """
    one_shot = iter(frames) is frames
    return characterize_source(lambda: frames, params, on_frame, one_shot)


def characterize_source(open_frames: Callable[[], Iterable[Frame]], params: Parameters = Parameters(),
                        on_frame: Callable[[Frame], None] | None = None, one_shot: bool = False,
                        on_reject: Callable[[InputError], None] | None = None,
                        on_burst: Callable[[BurstStatistics], None] | None = None,
                        workspace: BufferPool | None = None, on_reread: OnReread | None = None) -> FitResult:
    """The burst flow for frames that ``open_frames()`` yields, in the same order each time it is called.

    ``workspace`` lends the estimate stage its per-channel buffers (e.g. the pool the frames came in).
    ``on_frame`` sees each frame of the first pass; before the frames are read again (aligning a burst
    that moved, or leaving out inconsistent frames) ``on_reread(label, frames)`` is told, and the
    callback it returns sees each frame of that pass (a progress bar of its own).

    With alignment on, pass 1 accumulates the frames as they are while measuring each one's shift. When
    every whole-period shift is zero and no frame is left out (a static burst, or one that moved by less
    than a CFA period) pass 1's statistics are the aligned ones: done after that one pass (masks only
    when it moved). Otherwise the frames are read again (pass 2), each cut to its whole-CFA-period
    aligned view of the common crop.
    """
    meter = None if params.align_mode == "off" else ShiftMeter(params.align)
    frames = iter(of_burst_size(open_frames()) if meter is None else meter.stream(of_burst_size(open_frames())))
    accumulator = BurstAccumulator(on_frame, on_reject, params.drift)
    try:
        read_frames(frames, accumulator, 1)
        if accumulator.first is not None:
            start_binning_kernels(accumulator.first.pixels.size)  # loaded beside the decoding, ready for the estimate
        pixels = accumulator.reference_share * (accumulator.first.pixels.size if accumulator.first else 0)
        needed = frames_needed(pixels, params.precision, params.precision_planning)
        exhausted = not read_frames(frames, accumulator, needed - 1)
        if meter is None or not needs_second_read(meter.record):
            try:
                result = characterize_burst(accumulator.statistics(), params, alignment_record(meter), workspace)
            except RowBandsFound as found:
                if one_shot:
                    raise
                first = accumulator.statistics()
                result, burst = debanded_pass(open_frames, first, found.bands, alignment_record(meter), params,
                                              workspace, reread(on_reread, "removing row bands (pass 2)",
                                                                first.n_frames))
                if on_burst is not None:
                    on_burst(burst)
                return with_precision(result, params.precision, exhausted)
            while not exhausted and precision_short(result, params.precision):
                achieved = relative_gain_error(result)
                exhausted = not read_frames(frames, accumulator,
                                            more_frames(accumulator.n_frames, achieved, params.precision,
                                                        params.precision_planning))
                result = characterize_burst(accumulator.statistics(), params, alignment_record(meter), workspace)
            burst = accumulator.statistics()
            bad = inconsistent_paths(result)
            if bad and not one_shot:  # read again without the frames that disagree (exact sums, no subtraction)
                kept = (f for f in open_frames() if f.info.path not in bad)
                burst = accumulate(itertools.islice(kept, burst.n_frames - len(bad)),
                                   reread(on_reread, f"re-reading without {len(bad)} inconsistent frames",
                                          burst.n_frames - len(bad)), on_reject=on_reject, params=params.drift)
                result = with_left_out(characterize_burst(burst, params, alignment_record(meter), workspace), result)
            if on_burst is not None:
                on_burst(burst)
            return with_precision(result, params.precision, exhausted)
    finally:
        close = getattr(frames, "close", None)
        if close is not None:
            close()  # stop the decoding threads of frames not needed
    if one_shot:
        raise InputError(None, "the burst moved: aligning it needs frames that can be read twice (a sequence)")
    result, burst = aligned_pass(open_frames, accumulator.statistics().info, meter.record, params, on_reject,
                                 workspace, reread(on_reread, "aligning (pass 2)", sum(r.used for r in meter.record)))
    if on_burst is not None:
        on_burst(burst)
    return with_precision(result, params.precision, exhausted)


def aligned_pass(open_frames: Callable[[], Iterable[Frame]], info: FrameInfo, record: list[FrameAlignment],
                 params: Parameters = Parameters(), on_reject: Callable[[InputError], None] | None = None,
                 workspace: BufferPool | None = None, on_frame: Callable[[Frame], None] | None = None
                 ) -> tuple[FitResult, BurstStatistics]:
    """Pass 2 of a burst that moved: the frames again, each cut to its whole-CFA-period aligned view of the
    common crop (``record`` is pass 1's alignment, ``info`` the first frame's), accumulated (``on_frame``
    sees each aligned frame) and characterized. Returns the result (before the precision record) and the
    aligned burst's statistics."""
    crop = burst_crop((info.height, info.width), record, info.period)
    burst = accumulate(apply_shifts(open_frames(), record, crop), on_frame, on_reject=on_reject, params=params.drift)
    return characterize_burst(burst, params, record, workspace, second_read=True), burst


def reread(on_reread: OnReread | None, label: str, n_frames: int) -> Callable[[Frame], None] | None:
    """The per-frame callback of a pass that reads the frames again (None without ``on_reread``)."""
    return None if on_reread is None else on_reread(label, n_frames)


def debanded_pass(open_frames: Callable[[], Iterable[Frame]], burst: BurstStatistics, bands: BurstRowBands,
                  record: list[FrameAlignment] | None, params: Parameters = Parameters(),
                  workspace: BufferPool | None = None, on_frame: Callable[[Frame], None] | None = None
                  ) -> tuple[FitResult, BurstStatistics]:
    """Pass 2 of a static burst with row bands: its frames again (those pass 1 accepted), each pixel's values
    regressed on its row's mean (:mod:`ptc.accumulate.rowbands`), characterized (``on_frame``: progress).
    Returns the result (before the precision record) and the burst's statistics with the regressed moments."""
    accepted = set(burst.paths)
    regression = RowRegression(burst.info.period[1])
    for frame in open_frames():
        if frame.info.path in accepted:
            regression.add(frame)
            if on_frame is not None:
                on_frame(frame)
    debanded = replace(burst, moments=regression.moments(burst.info.black_frame()), paths=regression.paths)
    result = characterize_burst(debanded, params, record, workspace, bands=bands)
    result.inputs["n_frames"] = regression.n_frames
    result.stages["ran"].append("row_band_regression")
    return result, debanded


def inconsistent_paths(result: FitResult) -> set[str]:
    """The files of the frames a ``frame_inconsistent`` finding names."""
    return {band["path"] for f in result.inputs.get("findings", []) if f["code"] == "frame_inconsistent"
            for band in f["evidence"]["bands"]}


def with_left_out(result: FitResult, before: FitResult) -> FitResult:
    """``result`` (the burst read again without the disagreeing frames) with the finding of ``before``
    saying they were left out."""
    bands = next(f for f in before.inputs["findings"] if f["code"] == "frame_inconsistent")["evidence"]["bands"]
    result.inputs["findings"].append(band_finding(bands, left_out=True).to_dict())
    result.stages["ran"].append("leave_out_inconsistent_frames")
    return result


def alignment_record(meter: ShiftMeter | None) -> list[FrameAlignment] | None:
    """The shifts measured so far (None with alignment off)."""
    return None if meter is None else meter.record


def relative_gain_error(result: FitResult) -> float:
    """The summary gain's standard error relative to its value."""
    gain = result.summary["gain_e_per_dn"]
    return gain.stderr / gain.value


def precision_short(result: FitResult, target: float | None) -> bool:
    """True when a precision target is set and the gain's relative error is still above it."""
    return target is not None and relative_gain_error(result) > target


def with_precision(result: FitResult, target: float | None, exhausted: bool) -> FitResult:
    """Record the precision target and what was achieved (``inputs.precision``, a stage entry)."""
    achieved = relative_gain_error(result)
    result.inputs["precision"] = {
        "target_percent": None if target is None else 100.0 * target,
        "achieved_percent": 100.0 * achieved,
        "frames_used": result.inputs["n_frames"],
        "stopped_early": target is not None and not exhausted,
    }
    if target is None:
        result.stages["skipped"].append({"stage": "precision_stop", "reason": "no --precision target: every frame read"})
    else:
        result.stages["ran"].append("precision_stop")
        if achieved > target:
            result.summary["gain_e_per_dn"].flags.append("precision_target_not_reached")
    return result


def characterize_burst(burst: BurstStatistics, params: Parameters = Parameters(),
                       record: list[FrameAlignment] | None = None, workspace: BufferPool | None = None,
                       second_read: bool = False, bands: BurstRowBands | None = None) -> FitResult:
    """Estimate photon-transfer points per channel, fit them, and assemble the result.

    ``record`` is what alignment measured per frame (None when alignment was off); ``workspace`` lends
    the estimate its buffers; ``second_read``: ``burst`` comes from pass 2 (aligned views).
    A burst that moved and cannot be fitted after alignment is refused naming the motion.
    A static burst with row bands (rolling-shutter flicker) raises :class:`RowBandsFound` (when they are
    to be corrected) unless ``bands`` says they were: ``burst`` then holds the regressed moments.
    """
    if burst.n_frames < 2:
        raise InputError(burst.paths[0], "only 1 frame: a burst needs at least 2 frames of the same scene")
    alignment = None if record is None else assess_or_refuse(burst, record, params.align, second_read)
    moved = alignment is not None and not alignment.static
    fit_params = replace(params.fit, fixed_pattern_term=True) if moved else params.fit
    with ThreadPoolExecutor(max_workers=1) as beside:  # the camera findings beside the binning (both release the GIL)
        # the line noise's block variances are measured by the binning pass over the sums, unless it bins aligned sums
        analysed = beside.submit(analyse_camera, burst, params.camera, measure_blocks=moved)
        corrected = replace(burst, moments=CorrectedMoments(burst.moments, alignment.extra_variance_dn2)) if moved \
            else burst
        removed = bands is not None
        if not removed and not moved:  # an aligned burst's rows move: not tested
            bands = burst_row_bands(burst, params.row_flicker)
            if bands is not None and bands.detected and params.row_flicker.correct and not analysed.result().bands:
                raise RowBandsFound(bands)
        binned, blocks = points_and_line_blocks(corrected, params.binning, params.correct_drift and not removed,
                                                params.threads, drop=alignment.drop if moved else None,
                                                workspace=workspace, blocks=0 if moved else line_block_count(burst))
        camera = analysed.result()
        if not moved:  # the binning's blocks, else (the numpy path) measured now
            camera = replace(camera, line_blocks=blocks if blocks is not None else line_blocks(burst))
    points = adjust_points(binned, camera, burst.info)
    try:
        channels, unfit = fit_channels(points, fit_params)
    except FitError as err:
        if moved:
            raise FitError(f"{alignment.motion_text()}; after alignment and masking: {err}") from err
        if removed:
            raise FitError(f"{bands.text()}, removed per row band; {err}") from err
        raise
    fitted = [p for p in points if p.name in {c.name for c in channels}]
    theta, cov, flags = combine_fits([c.fit for c in channels], params.fit.misfit_sigma)
    clip_signal = float(np.mean([p.clip_high_dn for p in fitted]))
    white_signal = float(np.mean([p.white_dn - p.black_dn for p in fitted]))
    quantization = float(np.mean([p.quantization_variance_dn2 for p in fitted]))  # the ADC step's (codes.py)
    summary = derived_estimates(theta, cov, clip_signal, white_signal, params.fit,
                                flags + sorted({f for c in channels for f in c.fit.flags}), quantization)
    if "from_highest_signal" in summary["full_well_e"].flags and not all(
            clip_reached(p, c.fit, fit_params) for p, c in zip(fitted, channels)):
        for key in CLIP_FIGURES:
            summary[key].flags.append("clip_not_reached")
    misfit = None
    if any("model_misfit" in e.flags for e in summary.values()):
        spread = range_spread(fitted, [np.array([tp.used for tp in c.points]) for c in channels], fit_params,
                              clip_signal, white_signal, quantization, summary)
        misfit = widen_for_misfit(summary, spread, params.misfit_withhold_fraction)
    inputs = describe_inputs(burst, params)
    inputs["findings"] = [f.to_dict() for f in camera_figures(burst, camera, summary, channels, params)]
    if alignment is not None:
        inputs["alignment"] = alignment.describe(params.align)
    inputs["assumptions"] = assumptions(burst.info) + exposure_assumptions([burst.info])
    if misfit is not None:
        withhold_dependents(summary, misfit)  # figures the camera findings built on a withheld gain
        inputs["misfit"] = misfit
    flag_assumptions(summary, inputs["assumptions"], moved)
    if bands is not None:
        record_row_bands(summary, channels, inputs, bands, removed)
    if moved:
        inputs["alignment"]["fixed_pattern"] = fixed_pattern_term([c.fit for c in channels], alignment.kappa)
    stages = stages_record(burst, params, alignment)
    stages["skipped"] += [{"stage": f"fit:{name}", "reason": reason} for name, reason in unfit]
    if bands is not None:
        stages["ran"].append("row_flicker")
    return FitResult(summary=summary, channels=channels, inputs=inputs, parameters=asdict(params),
                     stages=stages, ptc_version=__version__)


class RowBandsFound(FitError):
    """A static burst carries row bands (rolling-shutter flicker): read it again with them projected out
    (:func:`debanded_pass`); a burst that cannot be read twice is refused with this message."""

    def __init__(self, bands: BurstRowBands):
        super().__init__(f"{bands.text()}, not motion: removing them needs a second read of the frames "
                         f"(a sequence or files), or give flat frames with --flat and --bias")
        self.bands = bands


#: Figures the row bands touch (flag ``row_flicker``): the fit's, and the row noise, since what the probe
#: measures as row-to-row variance holds the bands.
ROW_FLICKER_KEYS = ("gain_e_per_dn", "read_noise_e", "read_noise_dn", "noise_floor_e", "row_noise_e")


def record_row_bands(summary: dict[str, Estimate], channels: list, inputs: dict, bands: BurstRowBands,
                     removed: bool) -> None:
    """Record the burst's row-band test (``inputs.row_flicker``, ``corrected``: ``removed``) and, when bands
    were found, flag ``row_flicker`` on the figures they touch (:data:`ROW_FLICKER_KEYS`)."""
    inputs["row_flicker"] = bands.record(removed)
    if not bands.detected:
        return
    for table in [summary] + [c.estimates for c in channels]:
        for key in ROW_FLICKER_KEYS:
            if key in table:
                table[key].flags.append("row_flicker")


def assess_or_refuse(burst: BurstStatistics, record: list[FrameAlignment], align: AlignParameters,
                     second_read: bool) -> Alignment:
    """:func:`assess`, with a model that cannot be fitted to the aligned burst refused naming the motion."""
    try:
        return assess(burst, record, align, second_read)
    except FitError as err:
        alignment = Alignment(record, static=False)
        raise FitError(f"{alignment.motion_text()}; after alignment: {err}") from err


#: Figures built on the clip level: flagged ``clip_not_reached`` when the data never show it
#: (:func:`ptc.estimate.fit.clip_reached`; the full well is then the highest signal seen, a lower limit).
CLIP_FIGURES = ("full_well_e", "dynamic_range_stops", "dynamic_range_db", "snr_18pct_db")


#: Figures that depend on the black level (read noise and everything built on it, the full well above black).
BLACK_DEPENDENT = ("read_noise_e", "read_noise_dn", "noise_floor_e", "full_well_e", "dynamic_range_stops",
                   "dynamic_range_db", "snr_18pct_db")


def assumptions(info: FrameInfo) -> list[str]:
    """What the reader assumed because the file did not say (its notes that say "assumed"), except an
    assumed black level that an override replaced."""
    overridden = any("black level" in note and "from override" in note for note in info.notes)
    return [note for note in info.notes
            if "assumed" in note and not (overridden and "black level" in note)]


def flag_assumptions(summary: dict[str, Estimate], assumed: list[str], moved: bool) -> None:
    """Flag the summary figures that rest on an assumption: ``black_level_assumed`` on those that depend
    on the black level, ``aligned_burst`` on all when the burst moved (measured after alignment and masks)."""
    black = any("black level" in note for note in assumed)
    for key, estimate in summary.items():
        if black and key in BLACK_DEPENDENT:
            estimate.flags.append("black_level_assumed")
        if moved:
            estimate.flags.append("aligned_burst")


#: Figures that are not the sensor's when the raw is noise-filtered (flag ``not_sensor_figure``).
FILTERED_KEYS = ("gain_e_per_dn", "read_noise_e", "read_noise_dn", "noise_floor_e", "full_well_e",
                 "dynamic_range_stops", "dynamic_range_db", "snr_18pct_db", "gain_e_per_native_dn", "row_noise_e",
                 "column_noise_e")


def camera_figures(burst: BurstStatistics, camera: CameraAnalysis, summary: dict, channels: list,
                   params: Parameters) -> list:
    """Add the camera-raw figures to ``summary`` and the channels (row/column noise, native-unit gain),
    mark or withhold the figures the findings make untrustworthy, and return every finding.

    Noise filtered: the fit's figures are flagged ``not_sensor_figure``. Black clamped: the means are
    not signal, so the fit's figures are withheld (NaN, flag ``withheld_black_clamped``).
    """
    findings = list(camera.findings)
    if camera.bands:
        findings.append(band_finding(camera.bands, left_out=False))
    gain = summary["gain_e_per_dn"]
    verdict = camera.verdict
    if verdict is not None and verdict.factor > 1:
        summary["gain_e_per_native_dn"] = Estimate(gain.value * verdict.factor, gain.stderr * verdict.factor,
                                                   "e-/native DN", list(gain.flags))
    lines = line_figures(burst, {c.name: c.estimates["gain_e_per_dn"].value for c in channels}, gain.value,
                         summary["read_noise_e"].value, params.camera.rowcol, camera.line_blocks)
    if lines is not None:
        summary.update(lines.summary)
        for c in channels:
            c.estimates.update(lines.channels[c.name])
        findings += lines.findings
    tables = [summary] + [c.estimates for c in channels]
    if camera.has("noise_filtered"):  # filtering makes line noise out of pixel noise: no line findings either
        findings = [f for f in findings if f.code not in ("row_noise", "column_noise")]
        for table in tables:
            for key in FILTERED_KEYS:
                if key in table:
                    table[key].flags.append("not_sensor_figure")
    if camera.has("black_clamped"):
        for table in tables:
            for e in table.values():
                e.value, e.stderr = math.nan, math.nan
                e.flags.append("withheld_black_clamped")
    return findings


def fit_channels(points: list, fit_params: FitParameters) -> tuple[list, list[tuple[str, str]]]:
    """Fit every channel that can be fitted; returns (channel results, [(channel, why not)]).

    A channel with too little signal range (e.g. a red channel under blue light) is skipped and said
    so; only when no channel can be fitted is that an error.
    """
    channels, unfit = [], []
    for p in points:
        try:
            channels.append(fit_channel(p, fit_params))
        except FitError as err:
            unfit.append((p.name, str(err)))
    if not channels:
        reasons = unfit[0][1] if len(unfit) == 1 else "; ".join(reason for _, reason in unfit)
        if all(holds_no_light(p, fit_params.dark_signal_sigma) for p in points):
            raise FitError(f"too little signal range in every channel: the frames hold no light (every bin within "
                           f"{fit_params.dark_signal_sigma:g} temporal σ of black; {unfit[0][1]}) — a burst needs a "
                           f"scene from shadows to highlights; dark frames go with --dark and --bias, or to "
                           f"`ptc darkframe`")
        raise FitError(reasons)
    return channels, unfit


def fixed_pattern_term(fits: list, kappa: float) -> dict:
    """The fitted c·signal² term of an aligned burst and the PRNU it suggests, σ_p = √(c/κ).

    Indicative only: c also takes up whatever misalignment the masks left, which its standard error
    (statistical only) does not cover; flat fields measure PRNU properly.
    """
    c, c_se = combined_signal2_term(fits)
    prnu = 100.0 * math.sqrt(c / kappa) if kappa > 0 and c > 0 else None
    return {"signal2_coefficient": c, "signal2_coefficient_stderr": c_se, "prnu_percent_indicative": prnu,
            "note": "c·signal² absorbs PRNU seen through the frame shifts (κ·σ_p²) and any unmasked "
                    "misalignment; use flat fields for a PRNU measurement"}


def describe_inputs(burst: BurstStatistics, params: Parameters) -> dict:
    """The inputs section of the result: files, settings, levels, illumination drift."""
    info = burst.info
    factors = illumination_factors(burst.frame_signal_dn)
    drift = math.sqrt(float(np.mean(drift_variance(factors))))
    n = burst.n_frames
    return {
        "files": burst.paths,
        "n_frames": n,
        "camera": info.camera,
        "format": info.format,
        "width": info.width,
        "height": info.height,
        "cfa_pattern": info.cfa_pattern,
        "channel_names": list(info.channel_names),
        "iso": info.iso,
        "exposure_s": info.exposure_s,
        "temperature_c": info.temperature_c,
        "black_level_dn": [list(row) for row in info.black_level_dn],
        "white_level_dn": info.white_level_dn,
        "bits_per_sample": info.bits_per_sample,
        "illumination": {
            "drift_percent": Estimate(100.0 * drift, 100.0 * drift / math.sqrt(2.0 * max(n - 1, 1)), "%",
                                      [] if params.correct_drift else ["not_corrected"]).to_dict(),
            "frame_factors": np.mean(factors, axis=1).tolist(),
            "reference_pixels": burst.reference_pixels,
        },
        "nonfinite_values": int(getattr(burst.moments, "n_nonfinite", 0)),
    }


def stages_record(burst: BurstStatistics, params: Parameters, alignment: Alignment | None = None) -> dict:
    """Which stages ran and which were skipped, with the reason."""
    ran = ["ingest", "group", "accumulate", "estimate", "fit"]
    skipped = [
        {"stage": "dark_current", "reason": "no dark frames given"},
        {"stage": "prnu", "reason": "no flat fields given"},
    ]
    if params.correct_drift:
        ran.insert(3, "drift_correction")
    else:
        skipped.insert(0, {"stage": "drift_correction", "reason": "disabled by the user"})
    if alignment is None:
        skipped.insert(0, {"stage": "align", "reason": "disabled by the user (--align off): burst treated as static"})
    elif alignment.unmatched:
        skipped.insert(0, {"stage": "align", "reason": "no structure to measure shifts on (flat or dark scene): "
                                                       "treated as static"})
    elif alignment.static:
        skipped.insert(0, {"stage": "align", "reason": f"static burst: largest shift {alignment.largest_shift_px:.3f} ± "
                                                       f"{alignment.largest_shift_stderr_px:.3f} px, not significant "
                                                       f"({params.align.shift_significance_sigma:g} σ) or below the "
                                                       f"{params.align.static_threshold_px:g} px threshold"})
    else:
        ran[3:3] = ["align", "misalignment_mask", "motion_mask"]
        if not alignment.second_read:
            skipped.insert(0, {"stage": "second_read", "reason": "every whole-period shift is zero: the first pass's "
                                                                 "statistics are the aligned ones (masks only)"})
    return {"ran": ran, "skipped": skipped}
