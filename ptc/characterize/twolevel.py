"""Gain without a burst or a series: one flat level with biases (or darks), or darks at several exposures.

``ptc fit --flat F... --bias B...`` — Janesick's two-flats-two-biases method, with all frames: per CFA
channel, K = (μ_flat − μ_bias) / (s²_flat − s²_bias), the means over frames and pixels, s² the pixel-averaged
temporal variance (ddof = 1) of each set with the illumination's variance removed (global drift, or row
bands when the flats carry rolling-shutter flicker, :mod:`ptc.estimate.flicker`; the bias then gets the same
row-band treatment so that row-wise read noise cancels in the difference). A dark at the flat's exposure
serves instead of the bias when given (it also removes the dark signal). Read noise from the biases.
Standard errors: delta method with Var(s²) from :func:`ptc.estimate.fit.point_variance` (2σ⁴/(N−1) per pixel,
Poisson κ₄, pooled over P pixels) and the temporal noise of the means.

``ptc fit --dark D... --bias B...`` — the dark-shot transfer curve: dark charge q = İ·t adds q/K DN to the
mean and q/K² DN² to the variance, so K = (slope of the mean vs exposure) / (slope of the variance vs
exposure), per channel, when the variance slope is at least ``min_dark_slope_sigma`` standard errors above
zero; otherwise the gain is withheld (NaN, flag ``not_measured``, the reason in ``stages.skipped``).

Both then run the dark/flat/bias analysis (:mod:`ptc.characterize.calsets`) with that gain and merge it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ptc.characterize.assumed import exposure_assumptions
from ptc.characterize.calsets import Reduced
from ptc.characterize.series import Planes, channel_statistics
from ptc.core.results import AffineFit, ChannelResult, Estimate, FitResult, TransferPoint, estimate
from ptc.core.version import __version__
from ptc.estimate.codes import doubled_code_gain
from ptc.estimate.fit import (
    QUANTIZATION_VARIANCE_DN2,
    FitParameters,
    combine_fits,
    derived_estimates,
    misfit_scale,
    point_variance,
    weighted_line,
)
from ptc.estimate.flicker import RowFlickerParameters, channel_rows, drift_free_variance


@dataclass(frozen=True)
class TwoLevelParameters:
    """Thresholds of the burst-free gain methods, recorded in the result.

    min_dark_slope_sigma : the dark-shot gain needs the variance slope this many σ above zero.
    row_flicker : the row-band test of the flats.
    fit : misfit test and quantization limit of the derived figures.
    """

    min_dark_slope_sigma: float = 5.0
    row_flicker: RowFlickerParameters = RowFlickerParameters()
    fit: FitParameters = FitParameters()


@dataclass(frozen=True)
class ChannelLevels:
    """One channel's flat and reference (bias or dark) statistics: means (DN), variances (DN²), counts."""

    flat_dn: float
    flat_var_dn2: float
    ref_dn: float
    ref_var_dn2: float
    n_pixels: int
    n_flat: int
    n_ref: int
    row_bands: dict | None


def channel_levels(flat: Reduced, ref: Reduced, planes: Planes, channel: int,
                   params: TwoLevelParameters) -> ChannelLevels:
    """Flat and reference statistics of one channel, the illumination's variance removed (module doc)."""
    ref_mean = float(np.mean(planes.image(ref.stats.mean_image, channel), dtype=np.float64))
    f = channel_statistics(flat.stats, planes, channel, params.row_flicker, black_dn=ref_mean)
    by_rows = bool(f.row_bands and f.row_bands.detected and params.row_flicker.correct)
    ref_image = planes.image(ref.stats.variance_image, channel)
    ref_rows = channel_rows(ref.stats.row_means, list(planes.positions[channel]), planes.period[0])
    width = ref_image.shape[1] // len(planes.positions[channel])
    ref_var, _ = drift_free_variance(float(np.mean(ref_image, dtype=np.float64)), ref_rows, width, ref_image.size,
                                     by_rows)
    return ChannelLevels(f.mean_dn, f.variance_dn2, ref_mean, ref_var, f.n_pixels, f.n_frames, ref.stats.n_frames,
                         f.row_bands.to_dict() if f.row_bands else None)


def two_level_fit(levels: ChannelLevels) -> AffineFit:
    """Janesick's gain as a two-point affine fit: a = 1/K = Δvariance/Δmean, b = the reference's variance,
    with the delta-method covariance of (a, b)."""
    signal = levels.flat_dn - levels.ref_dn
    dvar = levels.flat_var_dn2 - levels.ref_var_dn2
    a = dvar / signal
    var_flat = point_variance(np.array([signal]), levels.n_pixels, levels.n_flat, max(a, 0.0),
                              levels.ref_var_dn2)[0]
    var_ref = point_variance(np.zeros(1), levels.n_pixels, levels.n_ref, 0.0, levels.ref_var_dn2)[0]
    var_signal = (levels.flat_var_dn2 / levels.n_flat + levels.ref_var_dn2 / levels.n_ref) / levels.n_pixels
    var_a = (var_flat + var_ref) / signal ** 2 + a * a * var_signal / signal ** 2
    cov_ab = -var_ref / signal
    return AffineFit(a=float(a), b=float(levels.ref_var_dn2), cov=[[float(var_a), float(cov_ab)],
                                                                  [float(cov_ab), float(var_ref)]],
                     chi2=0.0, dof=0, signal_range_dn=(0.0, float(signal)), flags=["two_level"])


def janesick_result(flat: Reduced, ref: Reduced, planes: Planes, white_dn: float, params: TwoLevelParameters,
                    inputs: dict) -> FitResult:
    """The ``ptc.fit/1`` result of the two-flats-two-biases gain (per channel and combined)."""
    channels, fits, bands = [], [], []
    for c, name in enumerate(planes.names):
        levels = channel_levels(flat, ref, planes, c, params)
        fit = two_level_fit(levels)
        signal = levels.flat_dn - levels.ref_dn
        estimates = derived_estimates(np.array([fit.a, fit.b]), np.asarray(fit.cov), white_dn - levels.ref_dn,
                                      white_dn - levels.ref_dn, params.fit, fit.flags, QUANTIZATION_VARIANCE_DN2)
        points = [TransferPoint(0.0, levels.ref_var_dn2, math.sqrt(fit.cov[1][1]), levels.n_pixels, 0, 0.0, 0.0, True),
                  TransferPoint(signal, levels.flat_var_dn2, math.sqrt(point_variance(
                      np.array([signal]), levels.n_pixels, levels.n_flat, max(fit.a, 0.0), fit.b)[0]),
                      levels.n_pixels, 0, signal, signal, True)]
        channels.append(ChannelResult(name=name, estimates=estimates, black_level_dn=levels.ref_dn,
                                      clip_level_dn=white_dn, n_pixels=levels.n_pixels, fit=fit, points=points))
        fits.append(fit)
        if levels.row_bands:
            bands.append({"label": flat.group.label, "channel": name, **levels.row_bands})
    theta, cov, flags = combine_fits(fits, params.fit.misfit_sigma)
    black = float(np.mean([c.black_level_dn for c in channels]))
    summary = derived_estimates(theta, cov, white_dn - black, white_dn - black, params.fit, flags + ["two_level"],
                                QUANTIZATION_VARIANCE_DN2)
    summary["gain_e_per_dn"].flags.append("two_level")
    detected = any(b["detected"] for b in bands)
    if detected:
        for e in [summary[k] for k in ("gain_e_per_dn", "read_noise_dn", "read_noise_e", "noise_floor_e")] + \
                 [c.estimates[k] for c in channels for k in ("gain_e_per_dn", "read_noise_e")]:
            e.flags.append("row_flicker")
    record = dict(inputs)
    record["method"] = {"gain_e_per_dn": f"two levels (Janesick): (μ_flat − μ_ref)/(s²_flat − s²_ref), "
                                         f"{flat.group.label} against {ref.group.label}",
                        "read_noise_e": f"temporal variance of {ref.group.label} (the fit's b), × K"}
    record["row_flicker"] = {"detected": detected, "corrected": params.row_flicker.correct, "steps": bands}
    stages = {"ran": ["ingest", "group", "accumulate", "two_level_gain", *(["row_flicker"] if bands else [])],
              "skipped": [{"stage": "fit", "reason": "one flat level: gain from two levels (flat and "
                                                     "bias/dark), no photon-transfer curve to fit"}],
              "checks": []}
    return FitResult(summary=summary, channels=channels, inputs=record,
                     parameters={"two_level": {"min_dark_slope_sigma": params.min_dark_slope_sigma,
                                               "row_flicker": vars(params.row_flicker)}},
                     stages=stages, ptc_version=__version__)


def dark_transfer_gain(darks: list[Reduced], planes: Planes, params: TwoLevelParameters
                       ) -> tuple[Estimate, list[dict], str | None]:
    """K from the dark-shot transfer curve (module doc), combined over channels; per channel records; and the
    reason it is withheld (None when measured)."""
    exposure = np.array([r.group.exposure_s for r in darks])
    records, values, errors = [], [], []
    for c, name in enumerate(planes.names):
        means, variances, n = [], [], 0
        for r in darks:
            image = planes.image(r.stats.variance_image, c)
            rows = channel_rows(r.stats.row_means, list(planes.positions[c]), planes.period[0])
            width = image.shape[1] // len(planes.positions[c])
            v, _ = drift_free_variance(float(np.mean(image, dtype=np.float64)), rows, width, image.size, False)
            means.append(float(np.mean(planes.image(r.stats.mean_image, c), dtype=np.float64)))
            variances.append(v)
            n = image.size
        frames = np.array([r.stats.n_frames for r in darks])
        var_v = np.array([point_variance(np.zeros(1), n, int(f), 0.0, v)[0] for f, v in zip(frames, variances)])
        var_m = np.array(variances) / frames / n
        (vs, _), vcov, vchi2 = weighted_line(exposure, np.array(variances), var_v)
        (ms, _), mcov, mchi2 = weighted_line(exposure, np.array(means), var_m)
        vse = math.sqrt(vcov[0, 0] * misfit_scale(vchi2, len(darks) - 2, params.fit.misfit_sigma))
        mse = math.sqrt(mcov[0, 0] * misfit_scale(mchi2, len(darks) - 2, params.fit.misfit_sigma))
        k = ms / vs if vs != 0 else math.nan
        k_se = abs(k) * math.hypot(mse / ms, vse / vs) if vs != 0 and ms != 0 else math.nan
        records.append({"channel": name, "mean_slope_dn_per_s": ms, "mean_slope_stderr": mse,
                        "variance_slope_dn2_per_s": vs, "variance_slope_stderr": vse,
                        "gain_e_per_dn": k, "gain_stderr": k_se,
                        "points": [{"exposure_s": float(t), "mean_dn": m, "variance_dn2": v,
                                    "variance_stderr_dn2": math.sqrt(e), "n_pixels": n}
                                   for t, m, v, e in zip(exposure, means, variances, var_v)]})
        if vs > params.min_dark_slope_sigma * vse and ms > 0:
            values.append(k)
            errors.append(k_se)
    if len(values) < len(planes.names):
        return (estimate("gain_e_per_dn", math.nan, math.nan, ["not_measured"]), records,
                f"the dark signal's shot noise is not {params.min_dark_slope_sigma:g} σ above zero in every channel "
                f"(variance slope vs exposure): no dark-shot gain; figures in e- withheld")
    w = 1.0 / np.array(errors) ** 2
    mean = float(np.sum(w * np.array(values)) / np.sum(w))
    chi2 = float(np.sum(w * (np.array(values) - mean) ** 2))
    scale = misfit_scale(chi2, len(values) - 1, params.fit.misfit_sigma)
    return (estimate("gain_e_per_dn", mean, math.sqrt(scale / np.sum(w)),
                     ["dark_shot_transfer"] + (["channels_disagree"] if scale > 1 else [])), records, None)


def dark_transfer_result(darks: list[Reduced], bias: Reduced | None, planes: Planes, white_dn: float,
                         params: TwoLevelParameters, inputs: dict) -> FitResult:
    """The ``ptc.fit/1`` result of darks at several exposures (+ biases): the dark-shot gain, or withheld."""
    gain, records, withheld = dark_transfer_gain(darks, planes, params)
    reference = bias or min(darks, key=lambda r: r.group.exposure_s)
    channels = []
    for c, name in enumerate(planes.names):
        k = records[c]["gain_e_per_dn"]
        variance = float(np.mean(planes.image(reference.stats.variance_image, c), dtype=np.float64))
        black = float(np.mean(planes.image(reference.stats.mean_image, c), dtype=np.float64))
        span = max((p["mean_dn"] - black for p in records[c]["points"]), default=0.0)
        fit = AffineFit(a=1.0 / k if withheld is None else math.nan, b=variance,
                        cov=[[(records[c]["gain_stderr"] / k ** 2) ** 2 if withheld is None else math.nan, 0.0],
                             [0.0, 0.0]], chi2=0.0, dof=0, signal_range_dn=(0.0, float(span)),
                        flags=["dark_shot_transfer"])
        points = [TransferPoint(p["mean_dn"] - black, p["variance_dn2"], p["variance_stderr_dn2"], p["n_pixels"], 0,
                                p["mean_dn"] - black, p["mean_dn"] - black, True) for p in records[c]["points"]]
        channels.append(ChannelResult(name=name, estimates=dark_figures(fit, white_dn - black, params, gain.flags),
                                      black_level_dn=black, clip_level_dn=white_dn,
                                      n_pixels=int(planes.image(reference.stats.mean_image, c).size), fit=fit,
                                      points=points))
    record = dict(inputs)
    record["method"] = {"gain_e_per_dn": ("dark-shot transfer curve: slope of the dark mean / slope of the dark "
                                          "variance against exposure" if withheld is None else f"withheld: {withheld}"),
                        "read_noise_e": "temporal variance of the biases (else the darks at zero exposure), "
                                        "calibration sets' dark_read_noise_e"}
    record["dark_transfer"] = records
    skipped = [{"stage": "fit", "reason": "no flats: gain from the darks' shot noise (dark-shot transfer curve)"}]
    if withheld:
        skipped.append({"stage": "gain", "reason": withheld})
    b = float(np.mean([ch.fit.b for ch in channels]))
    black = float(np.mean([ch.black_level_dn for ch in channels]))
    combined = AffineFit(a=1.0 / gain.value, b=b, cov=[[(gain.stderr / gain.value ** 2) ** 2, 0.0], [0.0, 0.0]],
                         chi2=0.0, dof=0, signal_range_dn=(0.0, 0.0), flags=["dark_shot_transfer"])
    summary = dark_figures(combined, white_dn - black, params, gain.flags)
    summary["gain_e_per_dn"] = gain
    return FitResult(summary=summary, channels=channels, inputs=record,
                     parameters={"two_level": {"min_dark_slope_sigma": params.min_dark_slope_sigma,
                                               "row_flicker": vars(params.row_flicker)}},
                     stages={"ran": ["ingest", "group", "accumulate", *(["dark_shot_gain"] if not withheld else [])],
                             "skipped": skipped, "checks": []}, ptc_version=__version__)


def dark_figures(fit: AffineFit, span_dn: float, params: TwoLevelParameters, flags: list[str]) -> dict[str, Estimate]:
    """The burst figures (gain, read noise, floor, full well, DR, SNR) of a dark-shot (a, b), the read noise
    from the biases' variance b (no error of its own here: the sets' ``dark_read_noise`` has it); all NaN and
    ``not_measured`` when the gain is withheld."""
    from ptc.core.quantities import SUMMARY_KEYS

    if not math.isfinite(fit.a):
        return {key: estimate(key, math.nan, math.nan, ["not_measured"]) for key in SUMMARY_KEYS}
    out = derived_estimates(np.array([fit.a, fit.b]), np.asarray(fit.cov), span_dn, span_dn, params.fit, fit.flags,
                            QUANTIZATION_VARIANCE_DN2)
    out["gain_e_per_dn"].flags.extend(f for f in flags if f not in out["gain_e_per_dn"].flags)
    return out


def channel_scaling(pixels: np.ndarray, planes: Planes) -> dict[str, float | None]:
    """Per channel the digital gain below 1 its code histogram in one frame shows (None: none found;
    :func:`ptc.estimate.codes.doubled_code_gain`; integer data only)."""
    if pixels.dtype.kind not in "ui":
        return {name: None for name in planes.names}
    rows, cols = planes.period
    found: dict[str, float | None] = {}
    for name, positions in zip(planes.names, planes.positions):
        counts = sum(np.bincount(pixels[r::rows, c::cols].ravel()) for r, c in positions)
        found[name] = doubled_code_gain(np.asarray(counts))
    return found


def record_channel_scaling(result: FitResult, path: str, planes: Planes, overrides) -> None:
    """When some channels of the first flat frame (``path``) were scaled by a digital gain below 1 in the
    camera (a white balance applied to the raw: their e-/DN is 1/g times the others'), say so with each
    channel's gain before that scaling (``inputs.channel_scaling``, a ``method`` line): it explains a
    ``channels_disagree``."""
    from ptc.ingest.burst import read_burst

    frame = next(iter(read_burst([path], overrides)))
    scaling = channel_scaling(frame.pixels, planes)
    if not any(g is not None for g in scaling.values()):
        return
    gains = {c.name: c.estimates["gain_e_per_dn"].value for c in result.channels}
    unscaled = {name: gains[name] * (g or 1.0) for name, g in scaling.items() if name in gains}
    result.inputs["channel_scaling"] = {"file": path, "digital_gain": scaling, "gain_e_per_dn_unscaled": unscaled}
    scaled = ", ".join(f"{name} ×{g:.3f}" for name, g in scaling.items() if g is not None)
    result.inputs["method"]["channel_scaling"] = (
        f"{scaled} in the camera (a digital gain below 1: doubly filled codes in {path}'s histogram), so those "
        f"channels' e-/DN are higher; before it: " + ", ".join(f"{n} {v:.4f}" for n, v in unscaled.items()) + " e-/DN")


def characterize_without_burst(darks: list[str], flats: list[str], bias: list[str], overrides=None,
                               calsets=None, params: TwoLevelParameters | None = None):
    """``ptc fit --flat F --bias B`` / ``--dark D --bias B`` without FILES (module doc): the gain from one
    flat level against the biases (or a dark at its exposure), or from the darks' shot noise; then the
    dark/flat/bias analysis with that gain, merged. Returns (result, the sets' record)."""
    from ptc.characterize.calsets import CalsetParameters, characterize_sets_with, merge_into
    from ptc.core.errors import InputError
    from ptc.ingest import Overrides

    params = params or TwoLevelParameters()
    calsets = calsets or CalsetParameters()

    def gain_from(dark_r: list[Reduced], flat_r: list[Reduced], bias_r: list[Reduced]) -> tuple[Estimate, FitResult]:
        info = (flat_r or dark_r or bias_r)[0].group.infos[0]
        planes = Planes.of(info)
        inputs = describe_sets(info, dark_r + flat_r + bias_r)
        bias_one = max(bias_r, key=lambda r: r.stats.n_frames) if bias_r else None
        if flat_r:
            flat = max(flat_r, key=lambda r: r.stats.n_frames)
            same = [d for d in dark_r if d.group.exposure_s == flat.group.exposure_s]
            ref = max(same, key=lambda r: r.stats.n_frames) if same else bias_one
            if ref is None:
                raise InputError(flat.group.infos[0].path, "one flat level needs biases (--bias) or darks at its "
                                                            "exposure (--dark) for a two-level gain")
            result = janesick_result(flat, ref, planes, info.white_level_dn, params, inputs)
            record_channel_scaling(result, flat.group.infos[0].path, planes, overrides or Overrides())
        elif len({r.group.exposure_s for r in dark_r}) >= 2:
            result = dark_transfer_result(dark_r, bias_one, planes, info.white_level_dn, params, inputs)
        else:
            raise InputError((dark_r or bias_r)[0].group.infos[0].path,
                             "without a burst, give flats (--flat: one level with --bias, or several exposures) "
                             "or darks at two or more exposures (--dark) with --bias")
        return result.summary["gain_e_per_dn"], result

    made: dict = {}

    def gain_and_keep(dark_r, flat_r, bias_r):
        gain, result = gain_from(dark_r, flat_r, bias_r)
        made["result"] = result
        return gain

    sets = characterize_sets_with(darks, flats, bias, gain_and_keep, overrides or Overrides(), calsets)
    return merge_into(made["result"], sets), sets


def describe_sets(info, groups: list[Reduced]) -> dict:
    """The ``ptc.fit/1`` input keys of a burst-free set, from its first frame and its groups."""
    n = sum(r.stats.n_frames for r in groups)
    return {"files": [i.path for r in groups for i in r.group.infos], "n_frames": n, "camera": info.camera,
            "format": "calibration_sets", "width": info.width, "height": info.height,
            "cfa_pattern": info.cfa_pattern, "channel_names": list(info.channel_names), "iso": info.iso,
            "exposure_s": None, "temperature_c": info.temperature_c,
            "black_level_dn": [list(row) for row in info.black_level_dn], "white_level_dn": info.white_level_dn,
            "bits_per_sample": info.bits_per_sample,
            "illumination": {"drift_percent": Estimate(math.nan, math.nan, "%").to_dict(), "frame_factors": [],
                             "reference_pixels": 0},
            "nonfinite_values": 0, "notes": sorted({note for r in groups for i in r.group.infos for note in i.notes
                                                    if note.startswith("exposure")}),
            "assumptions": exposure_assumptions(i for r in groups for i in r.group.infos)}
