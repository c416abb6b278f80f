"""The ``ptc fit`` data flow: ingest → group → accumulate → estimate → fit → result.

Each stage is a module of its own; this one only connects them and records what ran.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Callable, Iterable

import numpy as np

from ptc import __version__
from ptc.accumulate import BurstStatistics, MixedSettings, accumulate
from ptc.errors import InputError
from ptc.estimate import BinningParameters, channel_points, drift_variance, illumination_factors
from ptc.fit import FitParameters, combine_fits, derived_estimates, fit_points
from ptc.group import check_distinct_files, single_group
from ptc.ingest import Frame, Overrides, read_info
from ptc.ingest.burst import read_burst
from ptc.ingest.emva import is_emva_descriptor, read_descriptor
from ptc.series import SeriesParameters, characterize_series
from ptc.results import ChannelResult, Estimate, FitResult, TransferPoint


@dataclass(frozen=True)
class Parameters:
    """Everything that shapes a result; recorded in the JSON under ``parameters``.

    correct_drift : remove the variance added by frame-to-frame illumination drift.
    threads : frames decoded in parallel (LibRaw releases the GIL).
    """

    binning: BinningParameters = field(default_factory=BinningParameters)
    fit: FitParameters = field(default_factory=FitParameters)
    correct_drift: bool = True
    threads: int = 2


def characterize(paths: list[str], overrides: Overrides = Overrides(), params: Parameters = Parameters(),
                 on_frame: Callable[[Frame], None] | None = None, series: SeriesParameters | None = None,
                 exposure_unit: str = "auto") -> FitResult:
    """Characterize a sensor from files: one EMVA 1288 descriptor (a flat/dark series), or a burst."""
    if len(paths) == 1 and is_emva_descriptor(paths[0]):
        series = series or SeriesParameters(fit=params.fit)
        return characterize_series(read_descriptor(paths[0], exposure_unit), series)
    return characterize_files(paths, overrides, params, on_frame)


def characterize_files(paths: list[str], overrides: Overrides = Overrides(), params: Parameters = Parameters(),
                       on_frame: Callable[[Frame], None] | None = None) -> FitResult:
    """Read a burst of files, check they form one group, and characterize the sensor.

    Each file is decoded once; settings are checked frame by frame as they stream in. When a frame's
    settings differ, every file's metadata is read to name all the groups in the error.
    """
    check_distinct_files(paths)
    if len(paths) < 2:
        raise InputError(paths[0] if paths else None,
                         "only 1 frame: a burst needs at least 2 frames of the same scene")
    try:
        burst = accumulate(read_burst(paths, overrides, params.threads), on_frame)
    except MixedSettings:
        single_group([read_info(p, overrides) for p in paths])
        raise
    return characterize_burst(burst, params)


def characterize_frames(frames: Iterable[Frame], params: Parameters = Parameters()) -> FitResult:
    """Characterize the sensor from in-memory frames (e.g. from the simulator)."""
    return characterize_burst(accumulate(frames), params)


def characterize_burst(burst: BurstStatistics, params: Parameters = Parameters()) -> FitResult:
    """Estimate photon-transfer points per channel, fit them, and assemble the result."""
    if burst.n_frames < 2:
        raise InputError(burst.paths[0], "only 1 frame: a burst needs at least 2 frames of the same scene")
    points = channel_points(burst, params.binning, params.correct_drift, params.threads)
    channels = []
    for p in points:
        fit, used, stderr = fit_points(p, params.fit)
        estimates = derived_estimates(np.array([fit.a, fit.b]), np.asarray(fit.cov), p.clip_high_dn,
                                      p.white_dn - p.black_dn, params.fit, fit.flags)
        channels.append(ChannelResult(
            name=p.name, estimates=estimates, black_level_dn=p.black_dn,
            clip_level_dn=p.clip_high_dn + p.black_dn, n_pixels=p.total_pixels, fit=fit,
            points=[TransferPoint(float(x), float(v), float(s), int(n), int(r), float(lo), float(hi), bool(u))
                    for x, v, s, n, r, lo, hi, u in zip(p.signal_dn, p.variance_dn2, stderr, p.n_pixels,
                                                       p.n_rejected, p.bin_low_dn, p.bin_high_dn, used)],
        ))
    theta, cov, flags = combine_fits([c.fit for c in channels], params.fit.misfit_sigma)
    clip_signal = float(np.mean([p.clip_high_dn for p in points]))
    white_signal = float(np.mean([p.white_dn - p.black_dn for p in points]))
    summary = derived_estimates(theta, cov, clip_signal, white_signal, params.fit,
                                flags + sorted({f for c in channels for f in c.fit.flags}))
    return FitResult(summary=summary, channels=channels, inputs=describe_inputs(burst, params),
                     parameters=asdict(params), stages=stages_record(burst, params), ptc_version=__version__)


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


def stages_record(burst: BurstStatistics, params: Parameters) -> dict:
    """Which stages ran and which were skipped, with the reason."""
    ran = ["ingest", "group", "accumulate", "estimate", "fit"]
    skipped = [
        {"stage": "align", "reason": "burst treated as static (tripod): alignment is not part of this version"},
        {"stage": "dark_current", "reason": "no dark frames given"},
        {"stage": "prnu", "reason": "no flat fields given"},
    ]
    if params.correct_drift:
        ran.insert(3, "drift_correction")
    else:
        skipped.insert(0, {"stage": "drift_correction", "reason": "disabled by the user"})
    return {"ran": ran, "skipped": skipped}
