"""Photon transfer from a flat/dark series (EMVA 1288): steps → per-level points → fit → result.

Each bright step (a flat field at one exposure and illumination) becomes one level:

* signal = mean of the flat frames − mean of the dark frames at the same exposure (DN);
* temporal variance = pixel average of the per-pixel variance over the step's frames (all of them,
  ddof = 1), minus the variance of the frame means (illumination drift; for a pair this is EMVA's
  (μ₁ − μ₂)²/2), scaled by P/(P − 1). Fixed pattern cancels because each pixel is compared with itself.

Saturation is the level where the variance peaks before it collapses (:func:`saturation_index`).
Gain and read noise come from the weighted affine fit of ``ptc.estimate.fit`` over ``fit_range`` of saturation;
linearity, responsivity, quantum efficiency, dark noise, DSNU and PRNU follow EMVA 1288 (Release 3.0/4.0
definitions), DSNU and PRNU also split into row, column and pixel parts (Release 4, :mod:`ptc.estimate.nonuniformity`).
Standard errors: analytic (delta method) everywhere except the PRNU and DSNU totals, which are
bootstrapped over square pixel blocks (spatial correlation such as column patterns is kept); their parts'
errors are analytic (sample-variance errors from the rows', columns' and pixels' own kurtosis).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field

import numpy as np

from ptc.accumulate.moments import moments_for
from ptc.core.errors import InputError
from ptc.core.quantities import DSNU_SPLIT_KEYS, PRNU_SPLIT_KEYS
from ptc.core.results import ChannelResult, Estimate, FitResult, TransferPoint, estimate
from ptc.core.version import __version__
from ptc.estimate.bins import ChannelPoints
from ptc.estimate.fit import (
    QUANTIZATION_VARIANCE_DN2,
    FitParameters,
    derived_estimates,
    fit_points,
    misfit_scale,
    point_variance,
    propagate,
    weighted_line,
    weighted_slope_through_origin,
)
from ptc.estimate.nonuniformity import VarianceSplit, split_variance

#: EMVA 1288's floor for the dark variance (DN²): below it quantization dominates.
EMVA_DARK_VARIANCE_FLOOR_DN2 = 0.24


@dataclass(frozen=True)
class SeriesParameters:
    """Thresholds of the series analysis, each recorded in the result.

    fit_range : (low, high) fractions of the saturation signal whose levels enter the gain fit
        (EMVA 1288: 0–70 %).
    linearity_range : fractions of the saturation signal for the linearity fit (EMVA: 5–95 %).
    collapse_fraction : saturation is the variance peak before the first level whose variance falls
        below this fraction of the highest variance so far.
    block_pixels : side (pixels) of the square blocks the PRNU/DSNU bootstrap resamples.
    bootstrap_replicates : bootstrap replicates for PRNU and DSNU.
    seed : seed of the bootstrap.
    limit_sigma : a non-uniformity whose variance is not this many standard errors above 0 is
        reported as an upper limit (value + this many σ, flagged ``upper_limit``).
    disagreement_sigma : fit intercept and dark-frame variance differing by more than this many
        combined σ flag ``dark_noise_disagrees_with_fit``.
    fit : the affine fit's own thresholds (clip guard, misfit test, quantization limit).
    """

    fit_range: tuple[float, float] = (0.0, 0.7)
    linearity_range: tuple[float, float] = (0.05, 0.95)
    collapse_fraction: float = 0.5
    block_pixels: int = 32
    bootstrap_replicates: int = 200
    seed: int = 0
    limit_sigma: float = 2.0
    disagreement_sigma: float = 4.0
    fit: FitParameters = field(default_factory=FitParameters)


@dataclass(frozen=True)
class SeriesStep:
    """One step of a series, as plain data: kind (``"bright"``/``"dark"``), exposure (s), mean photons
    per pixel (0 for darks, NaN if unknown), a label, and a zero-argument callable yielding its frames
    (2-D integer or float arrays, DN)."""

    kind: str
    exposure_s: float
    photons: float
    label: str
    frames: Callable[[], Iterable[np.ndarray]]


@dataclass(frozen=True)
class StepStatistics:
    """Pixel-averaged statistics of one step (DN, DN²); the images only when asked for.

    mean_dn : mean over pixels and frames.  variance_dn2 : drift-free temporal variance (module doc).
    drift_variance_dn2 : variance of the frame means beyond what temporal noise explains.
    mean_image, variance_image : per-pixel temporal mean and variance (ddof = 1), or None.
    """

    n_frames: int
    n_pixels: int
    mean_dn: float
    variance_dn2: float
    drift_variance_dn2: float
    mean_image: np.ndarray | None = None
    variance_image: np.ndarray | None = None


@dataclass(frozen=True)
class Level:
    """One photon-transfer level: a bright step and its dark, reduced."""

    step: SeriesStep
    bright: StepStatistics
    dark: StepStatistics
    dark_label: str

    @property
    def signal_dn(self) -> float:
        """Mean signal above the dark at the same exposure, DN."""
        return self.bright.mean_dn - self.dark.mean_dn

    @property
    def signal_variance_dn2(self) -> float:
        """Variance of ``signal_dn`` from temporal noise (bright and dark means), DN²."""
        return (self.bright.variance_dn2 / self.bright.n_frames
                + self.dark.variance_dn2 / self.dark.n_frames) / self.bright.n_pixels


def step_statistics(frames: Iterable[np.ndarray], keep_images: bool = False) -> StepStatistics:
    """Statistics of one step's frames (at least 2), accumulated exactly frame by frame (ptc.accumulate.moments)."""
    moments, frame_means = None, []
    for pixels in frames:
        moments = moments or moments_for(pixels)
        moments.add(pixels)
        frame_means.append(float(np.mean(pixels, dtype=np.float64)))
    if moments is None or moments.n_frames < 2:
        raise InputError(None, "a step needs at least 2 frames for a temporal variance")
    n, pixels_per_frame = moments.n_frames, int(np.prod(moments.shape))
    variance_image = moments.variance()
    pooled = float(np.mean(variance_image))
    frame_mean_variance = float(np.var(frame_means, ddof=1))
    variance = (pooled - frame_mean_variance) * pixels_per_frame / (pixels_per_frame - 1)
    mean_image = moments.mean()
    return StepStatistics(n, pixels_per_frame, float(np.mean(mean_image)), variance,
                          max(frame_mean_variance - variance / pixels_per_frame, 0.0),
                          mean_image if keep_images else None, variance_image if keep_images else None)


def matching_dark(step: SeriesStep, darks: list[SeriesStep]) -> SeriesStep:
    """The dark step at the same exposure as ``step`` (the nearest one when none matches exactly)."""
    if not darks:
        raise InputError(None, "no dark ('d') step: the series needs darks to subtract")
    return min(darks, key=lambda d: abs(d.exposure_s - step.exposure_s))


def saturation_index(variance: np.ndarray, collapse_fraction: float = 0.5) -> tuple[int, bool]:
    """Index of the saturation level and whether the variance collapsed after it.

    The levels are in order of illumination (photons or exposure). The first level whose variance falls below
    ``collapse_fraction`` × the highest variance so far marks the collapse; saturation is the
    variance maximum before it. Variance that creeps up again after the collapse (smear, blooming,
    hot pixels) cannot move it, unlike "the last local maximum". With no collapse, the highest
    variance is returned and ``False``: saturation was not reached (a lower limit).
    """
    running = np.maximum.accumulate(variance)
    collapsed = np.nonzero(variance < collapse_fraction * running)[0]
    end = int(collapsed[0]) if collapsed.size else len(variance)
    return int(np.argmax(variance[:end])), bool(collapsed.size)


def last_local_maximum(variance: np.ndarray) -> int:
    """Index of the saturation level as the EMVA 1288 reference implementation picks it
    (``Results1288.index_u_ysat``): the last local maximum, scanning down from the top level.

    Kept for comparison only (tests, bench): variance creeping up past saturation moves it."""
    best, best_i = 0.0, 0
    for i in range(len(variance) - 1, -1, -1):
        if variance[i] >= best or variance[abs(i - 1)] >= best:
            best, best_i = variance[i], i
        else:
            break
    return best_i


def linearity_error(x: np.ndarray, signal_dn: np.ndarray, signal_variance_dn2: np.ndarray) -> tuple[float, float, np.ndarray]:
    """Linearity error (%) and its standard error, and the relative deviations (%) of every point.

    A straight line (with offset) is fitted to signal vs ``x`` (photons or exposure) with weights
    1/signal² (relative deviations, as EMVA 1288); the error is half the spread max − min of the
    deviations. Its standard error comes from the temporal noise of the two extreme points only
    (photon-count calibration errors are not known here).
    """
    theta, _, _ = weighted_line(x, signal_dn, signal_dn ** 2)
    line = theta[0] * x + theta[1]
    deviation = 100.0 * (signal_dn - line) / line
    hi, lo = int(np.argmax(deviation)), int(np.argmin(deviation))
    se_points = 100.0 * np.sqrt(signal_variance_dn2) / line
    return (0.5 * float(deviation[hi] - deviation[lo]), 0.5 * math.hypot(se_points[hi], se_points[lo]),
            deviation)


def dark_variance_at_zero(exposure_s: np.ndarray, variance_dn2: np.ndarray, n_frames: np.ndarray,
                          n_pixels: np.ndarray, misfit_sigma: float) -> tuple[float, float, float]:
    """Dark temporal variance extrapolated to zero exposure (DN²), its standard error, and the
    slope (DN²/s): a weighted line in exposure, or a weighted mean when all exposures are equal."""
    var_y = np.array([point_variance(np.zeros(1), n, int(f), 0.0, v)[0]
                      for v, f, n in zip(variance_dn2, n_frames, n_pixels)])
    if np.ptp(exposure_s) == 0:
        w = 1.0 / var_y
        return float(np.sum(w * variance_dn2) / np.sum(w)), math.sqrt(1.0 / np.sum(w)), 0.0
    theta, cov, chi2 = weighted_line(exposure_s, variance_dn2, var_y)
    cov = cov * misfit_scale(chi2, len(variance_dn2) - 2, misfit_sigma)
    return float(theta[1]), math.sqrt(cov[1, 1]), float(theta[0])


def bootstrap_block_side(shape: tuple[int, int], block_pixels: int, min_blocks: int = 64) -> int:
    """Side (pixels) of the bootstrap blocks: ``block_pixels``, smaller on frames too small for
    ``min_blocks`` blocks of that size."""
    return max(1, min(block_pixels, math.isqrt(int(shape[0] * shape[1]) // min_blocks)))


def block_moments(image: np.ndarray, variance_image: np.ndarray, block: int) -> np.ndarray:
    """Per square block: (pixel count, Σ mean, Σ mean², Σ temporal variance), shape (n_blocks, 4).

    Pixels beyond the last whole block are kept in partial blocks at the edges."""
    rows, cols = image.shape
    labels = (np.arange(rows)[:, None] // block) * (-(-cols // block)) + np.arange(cols)[None, :] // block
    flat = labels.ravel()
    sums = [np.bincount(flat, weights=w.ravel()) for w in (np.ones_like(image), image, image * image,
                                                           variance_image)]
    return np.column_stack(sums)


def spatial_variance(moments: np.ndarray, n_frames: int) -> np.ndarray:
    """EMVA spatial variance of the averaged stack, temporal part removed (DN²), from block moments.

    ``moments`` has shape (..., n_blocks, 4) as from :func:`block_moments`; the blocks are summed.
    s² = s²(mean image, ddof = 1) − mean temporal variance / L.
    """
    n, s1, s2, sv = np.moveaxis(moments.sum(axis=-2), -1, 0)
    return (s2 - s1 * s1 / n) / (n - 1) - sv / n / n_frames


def block_bootstrap(moments: list[np.ndarray], statistic: Callable[..., np.ndarray], replicates: int,
                    seed: int) -> np.ndarray:
    """Bootstrap replicates of ``statistic(*resampled)``: blocks resampled with replacement, the same
    blocks for every array in ``moments`` (so a flat and its dark stay paired)."""
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, moments[0].shape[0], size=(replicates, moments[0].shape[0]))
    return statistic(*(m[picks] for m in moments))


def nonuniformity(bright: StepStatistics, dark: StepStatistics, gain: Estimate,
                  params: SeriesParameters) -> dict[str, Estimate]:
    """PRNU (%) and DSNU (e-) from the averaged flat and dark stacks, bootstrap standard errors; and their
    row, column and pixel parts (:mod:`ptc.estimate.nonuniformity`: PRNU's as the flat's parts less the dark's)."""
    side = bootstrap_block_side(bright.mean_image.shape, params.block_pixels)
    blocks = [block_moments(s.mean_image, s.variance_image, side) for s in (bright, dark)]

    def dsnu_variance(b, d):
        return spatial_variance(d, dark.n_frames)

    def prnu_variance(b, d):
        signal = (b[..., 1].sum(-1) / b[..., 0].sum(-1)) - (d[..., 1].sum(-1) / d[..., 0].sum(-1))
        return (spatial_variance(b, bright.n_frames) - spatial_variance(d, dark.n_frames)) / signal ** 2

    out = {}
    for key, stat, scale in (("dsnu_e", dsnu_variance, gain.value), ("prnu_percent", prnu_variance, 100.0)):
        value = float(stat(*(m[None] for m in blocks))[0])
        spread = float(np.std(block_bootstrap(blocks, stat, params.bootstrap_replicates, params.seed), ddof=1))
        out[key] = _root_or_limit(key, value, spread, scale, params.limit_sigma)
    dark_split, bright_split = (split_variance(s.mean_image, s.variance_image / s.n_frames, s.n_frames)
                                for s in (dark, bright))
    dsnu_parts = split_estimates(DSNU_SPLIT_KEYS, dark_split, gain.value, params.limit_sigma)
    add_gain_error([out["dsnu_e"], *dsnu_parts.values()], gain)
    prnu_split = bright_split.minus(dark_split).scaled(1.0 / (bright.mean_dn - dark.mean_dn))
    return out | dsnu_parts | split_estimates(PRNU_SPLIT_KEYS, prnu_split, 100.0, params.limit_sigma)


def split_estimates(keys: tuple[str, ...], split: VarianceSplit, scale: float, limit_sigma: float) -> dict[str, Estimate]:
    """The row, column and pixel parts of a split as ``scale·sqrt(variance)`` estimates (or upper limits)."""
    return {key: _root_or_limit(key, v, se, scale, limit_sigma)
            for key, v, se in zip(keys, split.variance, split.stderr)}


def add_gain_error(estimates: Iterable[Estimate], gain: Estimate) -> None:
    """Add K's relative error to figures that are proportional to K (in place)."""
    for e in estimates:
        e.stderr = math.hypot(e.stderr, e.value * gain.stderr / gain.value)


def _root_or_limit(key: str, variance: float, variance_se: float, scale: float, limit_sigma: float) -> Estimate:
    """``scale·sqrt(variance)`` with its standard error, or an upper limit when the variance is not
    ``limit_sigma`` standard errors above zero."""
    if variance > limit_sigma * variance_se:
        root = math.sqrt(variance)
        return estimate(key, scale * root, scale * variance_se / (2.0 * root))
    bound = math.sqrt(max(variance, 0.0) + limit_sigma * variance_se)
    stderr = scale * variance_se / (2.0 * bound) if bound > 0 else math.nan
    return estimate(key, scale * bound, stderr, ["upper_limit"])


def series_order(level: Level) -> tuple[float, float, float]:
    """Sort key of a level: photons, then exposure, then signal. Past saturation the signal is flat,
    so ordering by it would be ordering by noise."""
    photons = level.step.photons if level.step.photons > 0 else 0.0
    return photons, level.step.exposure_s, level.signal_dn


def reduce_levels(steps: list[SeriesStep]) -> tuple[list[Level], list[tuple[SeriesStep, StepStatistics]]]:
    """Every bright step paired with its dark, reduced, in :func:`series_order`; and every dark, reduced."""
    darks = [s for s in steps if s.kind == "dark"]
    dark_stats = {id(d): step_statistics(d.frames()) for d in darks}
    levels = []
    for step in (s for s in steps if s.kind == "bright"):
        dark = matching_dark(step, darks)
        levels.append(Level(step, step_statistics(step.frames()), dark_stats[id(dark)], dark.label))
    levels.sort(key=series_order)
    return levels, [(d, dark_stats[id(d)]) for d in darks]


def stack_pair(levels: list[Level], darks: list[tuple[SeriesStep, StepStatistics]], saturation_dn: float):
    """(flat step, dark step) for PRNU/DSNU: the level with most frames (ties: nearest 50 % of
    saturation), and the dark with most frames at its exposure."""
    flat = max(levels, key=lambda lv: (lv.bright.n_frames, -abs(lv.signal_dn - 0.5 * saturation_dn))).step
    same = [d for d in darks if d[0].exposure_s == flat.exposure_s] or darks
    dark = max(same, key=lambda d: (d[1].n_frames, -abs(d[0].exposure_s - flat.exposure_s)))[0]
    return flat, dark


def characterize_steps(steps: list[SeriesStep], white_dn: float, params: SeriesParameters = SeriesParameters(),
                       inputs: dict | None = None) -> FitResult:
    """Characterize a sensor from a flat/dark series given as in-memory steps.

    ``white_dn`` is the raw clip level (DN). ``inputs`` is merged into the result's inputs section.
    Raises InputError when the series cannot support the analysis (no dark, too few levels).
    """
    levels, darks = reduce_levels(steps)
    if len(levels) < params.fit.min_points:
        raise InputError(None, f"only {len(levels)} bright steps: a series needs at least {params.fit.min_points}")
    signal = np.array([lv.signal_dn for lv in levels])
    variance = np.array([lv.bright.variance_dn2 for lv in levels])
    sat, collapsed = saturation_index(variance, params.collapse_fraction)
    black_dn = float(np.mean([lv.dark.mean_dn for lv in levels]))
    fit, used, stderr = fit_points(_channel_points(levels, signal[sat], black_dn, white_dn, params), params.fit)
    theta, cov = np.array([fit.a, fit.b]), np.asarray(fit.cov)
    summary = derived_estimates(theta, cov, float(signal.max()), white_dn - black_dn, params.fit, fit.flags)
    gain = summary["gain_e_per_dn"]
    summary.update(saturation_estimates(signal, sat, collapsed, gain))
    summary["linearity_error_percent"] = _linearity(levels, signal, signal[sat], params)
    dark_fig, check = dark_estimates(darks, levels, fit, gain, params)
    summary.update(dark_fig)
    photons = np.array([lv.step.photons for lv in levels])
    skipped = []
    if np.all(photons[signal <= signal[sat]] > 0):
        summary.update(photon_estimates(levels, signal, photons, signal[sat], summary, params))
    else:
        skipped.append({"stage": "quantum_efficiency", "reason": "no photon counts in the bright steps"})
    flat, dark = stack_pair(levels, darks, signal[sat])
    summary.update(nonuniformity(step_statistics(flat.frames(), True), step_statistics(dark.frames(), True),
                                 gain, params))
    channel = ChannelResult(
        name="mono", estimates=dict(summary), black_level_dn=black_dn, clip_level_dn=float(signal.max()) + black_dn,
        n_pixels=levels[0].bright.n_pixels, fit=fit,
        points=[TransferPoint(float(lv.signal_dn), float(lv.bright.variance_dn2), float(s), lv.bright.n_pixels, 0,
                              float(lv.signal_dn), float(lv.signal_dn), bool(u))
                for lv, s, u in zip(levels, stderr, _used_mask(levels, used, signal[sat], params))])
    record = describe_series(levels, darks, (flat, dark), black_dn, white_dn, sat, inputs or {})
    stages = {"ran": ["ingest", "levels", "saturation", "fit", "linearity", "dark_noise",
                      *(["quantum_efficiency"] if not skipped else []), "nonuniformity"],
              "skipped": skipped, "checks": [check]}
    return FitResult(summary=summary, channels=[channel], inputs=record,
                     parameters={"series": asdict(params)}, stages=stages, ptc_version=__version__)


def _fit_selection(signal: np.ndarray, saturation_dn: float, params: SeriesParameters) -> np.ndarray:
    """Levels inside the fit range (fractions of the saturation signal)."""
    lo, hi = params.fit_range
    return (signal >= lo * saturation_dn) & (signal <= hi * saturation_dn)


def _channel_points(levels: list[Level], saturation_dn: float, black_dn: float, white_dn: float,
                    params: SeriesParameters) -> ChannelPoints:
    """The levels inside the fit range as photon-transfer points for :func:`ptc.estimate.fit.fit_points`.

    Every level is weighted with the fewest frames any level has (conservative for larger steps);
    the clip points are raw 0 (below the dark) and the saturation signal."""
    signal = np.array([lv.signal_dn for lv in levels])
    pick = _fit_selection(signal, saturation_dn, params)
    chosen = [lv for lv, p in zip(levels, pick) if p]
    x = signal[pick]
    n = np.array([lv.bright.n_pixels for lv in chosen])
    return ChannelPoints("mono", x, np.array([lv.bright.variance_dn2 for lv in chosen]), n, np.zeros(len(x), int),
                         x, x, -black_dn, saturation_dn, black_dn, white_dn,
                         min(lv.bright.n_frames for lv in chosen), int(n[0]))


def _used_mask(levels, used_in_fit: np.ndarray, saturation_dn: float, params: SeriesParameters) -> np.ndarray:
    """The fit's mask over the selected levels, spread back over all levels."""
    mask = np.zeros(len(levels), bool)
    mask[np.nonzero(_fit_selection(np.array([lv.signal_dn for lv in levels]), saturation_dn, params))[0]] = used_in_fit
    return mask


def saturation_estimates(signal: np.ndarray, sat: int, collapsed: bool, gain: Estimate) -> dict[str, Estimate]:
    """Saturation capacity (e-) and SNR max (dB).

    The standard error combines the gain's with the level spacing: the true peak lies within half
    a step of its neighbours, taken as uniform (spacing/√12)."""
    below = signal[max(sat - 1, 0)]
    above = signal[min(sat + 1, len(signal) - 1)]
    spacing_se = 0.5 * (above - below) / math.sqrt(12.0)
    value, se = propagate(lambda mu, k: mu * k, np.array([signal[sat], gain.value]),
                          np.diag([spacing_se ** 2, gain.stderr ** 2]))
    flags = [] if collapsed else ["lower_limit"]
    snr = 10.0 * math.log10(value)
    return {"saturation_capacity_e": estimate("saturation_capacity_e", value, se, flags),
            "snr_max_db": estimate("snr_max_db", snr, 10.0 / math.log(10.0) * se / value, flags)}


def _linearity(levels: list[Level], signal: np.ndarray, saturation_dn: float, params: SeriesParameters) -> Estimate:
    """Linearity error over ``linearity_range`` of saturation, against photons (or exposure)."""
    lo, hi = params.linearity_range
    pick = (signal >= lo * saturation_dn) & (signal <= hi * saturation_dn)
    photons = np.array([lv.step.photons for lv in levels])
    x = photons if np.all(photons[pick] > 0) else np.array([lv.step.exposure_s for lv in levels])
    if np.count_nonzero(pick) < 3 or np.ptp(x[pick]) == 0:
        return estimate("linearity_error_percent", math.nan, math.nan, ["not_measured"])
    var = np.array([lv.signal_variance_dn2 for lv in levels])
    value, se, _ = linearity_error(x[pick], signal[pick], var[pick])
    return estimate("linearity_error_percent", value, se, [] if x is photons else ["against_exposure"])


def dark_estimates(darks, levels: list[Level], fit, gain: Estimate, params: SeriesParameters):
    """Dark noise (e-, DN), dark current (e-/s) and the cross-check of the fit intercept with the darks."""
    exposure = np.array([d.exposure_s for d, _ in darks])
    stats = [s for _, s in darks]
    v0, v0_se, _ = dark_variance_at_zero(exposure, np.array([s.variance_dn2 for s in stats]),
                                         np.array([s.n_frames for s in stats]),
                                         np.array([s.n_pixels for s in stats]), params.fit.misfit_sigma)
    flags = []
    if v0 < EMVA_DARK_VARIANCE_FLOOR_DN2:
        v0, flags = EMVA_DARK_VARIANCE_FLOOR_DN2, ["quantization_limited", "upper_limit"]
    noise_e, noise_e_se = propagate(lambda v, k: math.sqrt(max(v - QUANTIZATION_VARIANCE_DN2, 0.0)) * k,
                                    np.array([v0, gain.value]), np.diag([v0_se ** 2, gain.stderr ** 2]))
    out = {"dark_noise_dn": estimate("dark_noise_dn", math.sqrt(v0), v0_se / (2.0 * math.sqrt(v0)), flags),
           "dark_noise_e": estimate("dark_noise_e", noise_e, noise_e_se, list(flags)),
           "dark_current_e_per_s": _dark_current(exposure, np.array([s.mean_dn for s in stats]),
                                                 np.array([s.variance_dn2 / s.n_frames / s.n_pixels for s in stats]),
                                                 gain, params.fit.misfit_sigma)}
    check = intercept_check(fit, darks, levels, params.disagreement_sigma)
    if not check["agrees"]:
        for e in (out["dark_noise_dn"], out["dark_noise_e"]):
            e.flags.append("dark_noise_disagrees_with_fit")
    return out, check


def intercept_check(fit, darks, levels: list[Level], disagreement_sigma: float) -> dict:
    """Compare the fit intercept b (DN²) with the dark frames' temporal variance at the fitted levels."""
    used_darks = {lv.dark_label for lv in levels}
    stats = [s for d, s in darks if d.label in used_darks]
    var = np.array([point_variance(np.zeros(1), s.n_pixels, s.n_frames, 0.0, s.variance_dn2)[0] for s in stats])
    w = 1.0 / var
    dark = float(np.sum(w * np.array([s.variance_dn2 for s in stats])) / np.sum(w))
    z = (fit.b - dark) / math.sqrt(fit.cov[1][1] + 1.0 / np.sum(w))
    return {"check": "fit_intercept_vs_dark_variance", "fit_intercept_dn2": fit.b, "dark_variance_dn2": dark,
            "z": z, "agrees": bool(abs(z) <= disagreement_sigma)}


def _dark_current(exposure: np.ndarray, mean_dn: np.ndarray, mean_var: np.ndarray, gain: Estimate,
                  misfit_sigma: float) -> Estimate:
    """Slope of the dark mean vs exposure (DN/s) times K, e-/s; not measured with one exposure."""
    if np.unique(exposure).size < 2:
        return estimate("dark_current_e_per_s", math.nan, math.nan, ["not_measured"])
    theta, cov, chi2 = weighted_line(exposure, mean_dn, mean_var)
    cov = cov * misfit_scale(chi2, len(exposure) - 2, misfit_sigma)
    value, se = propagate(lambda s, k: s * k, np.array([theta[0], gain.value]),
                          np.diag([cov[0, 0], gain.stderr ** 2]))
    return estimate("dark_current_e_per_s", value, se)


def photon_estimates(levels: list[Level], signal: np.ndarray, photons: np.ndarray, saturation_dn: float,
                     summary: dict[str, Estimate], params: SeriesParameters) -> dict[str, Estimate]:
    """Quantum efficiency η = R·K and the absolute sensitivity threshold (σ_y.dark·K + ½)/η, photons.

    R (DN/photon) is the weighted slope through the origin of signal vs photons over the fit range,
    its error scaled by √(χ²/dof) when the points scatter beyond their temporal noise."""
    pick = _fit_selection(signal, saturation_dn, params)
    var = np.array([lv.signal_variance_dn2 for lv in levels])[pick]
    r, r_var = weighted_slope_through_origin(photons[pick], signal[pick], var)
    chi2 = float(np.sum((signal[pick] - r * photons[pick]) ** 2 / var))
    r_var *= misfit_scale(chi2, int(np.count_nonzero(pick)) - 1, params.fit.misfit_sigma)
    gain, dark = summary["gain_e_per_dn"], summary["dark_noise_dn"]
    cov = np.diag([r_var, gain.stderr ** 2])
    qe, qe_se = propagate(lambda r_, k: r_ * k, np.array([r, gain.value]), cov)
    threshold, threshold_se = propagate(lambda r_, k: (dark.value * k + 0.5) / (r_ * k), np.array([r, gain.value]), cov)
    threshold_se = math.hypot(threshold_se, dark.stderr / r)
    return {"quantum_efficiency": estimate("quantum_efficiency", qe, qe_se),
            "absolute_sensitivity_threshold_photons": estimate("absolute_sensitivity_threshold_photons", threshold,
                                                               threshold_se, list(dark.flags))}


def describe_series(levels: list[Level], darks, stacks: tuple[SeriesStep, SeriesStep], black_dn: float,
                    white_dn: float, sat: int, inputs: dict) -> dict:
    """The inputs section: the ``ptc.fit/1`` input keys, the series' levels and the stacks used."""
    drift = [lv.bright.drift_variance_dn2 / lv.bright.mean_dn ** 2 for lv in levels[:sat + 1] if lv.bright.mean_dn > 0]
    drift_percent = 100.0 * math.sqrt(float(np.mean(drift))) if drift else math.nan
    record = {
        "files": [], "n_frames": sum(lv.bright.n_frames for lv in levels) + sum(s.n_frames for _, s in darks), "camera": None, "format": "series",
        "width": None, "height": None, "cfa_pattern": "mono", "channel_names": ["mono"], "iso": None,
        "exposure_s": None, "temperature_c": None, "black_level_dn": [[black_dn]], "white_level_dn": white_dn,
        "bits_per_sample": None,
        "illumination": {"drift_percent": Estimate(drift_percent, drift_percent / math.sqrt(2.0 * max(len(drift), 1)),
                                                   "%").to_dict(), "frame_factors": [], "reference_pixels": 0},
        "nonfinite_values": 0,
        "saturation_level": {"label": levels[sat].step.label, "signal_dn": levels[sat].signal_dn},
        "nonuniformity_stacks": {"flat": stacks[0].label, "dark": stacks[1].label},
        "levels": [{"label": lv.step.label, "dark": lv.dark_label, "exposure_s": lv.step.exposure_s,
                    "photons": lv.step.photons, "n_frames": lv.bright.n_frames, "n_dark_frames": lv.dark.n_frames,
                    "signal_dn": lv.signal_dn, "variance_dn2": lv.bright.variance_dn2,
                    "dark_dn": lv.dark.mean_dn, "dark_variance_dn2": lv.dark.variance_dn2} for lv in levels],
    }
    record.update(inputs)
    return record


def characterize_series(dataset, params: SeriesParameters = SeriesParameters()) -> FitResult:
    """Characterize a sensor from an EMVA 1288 data set (:func:`ptc.ingest.emva.read_descriptor`).

    Returns a ``ptc.fit/1`` result; ``inputs`` describes the data set and the exposure-unit assumption.
    Raises InputError for unreadable images or a series that cannot support the analysis.
    """
    from ptc.ingest.emva import step_frames

    steps = [SeriesStep(s.kind, s.exposure_s, s.photons, f"{s.kind} line {s.line}",
                        (lambda s=s: step_frames(dataset, s))) for s in dataset.steps]
    inputs = {
        "files": [dataset.path] + [p for s in dataset.steps for p in s.paths],
        "format": "emva1288", "width": dataset.width, "height": dataset.height,
        "bits_per_sample": dataset.bits, "white_level_dn": dataset.white_dn,
        "descriptor": {"path": dataset.path, "version": dataset.version, "n_steps": len(dataset.steps),
                       "exposure_unit": dataset.exposure_unit, "exposure_unit_reason": dataset.exposure_unit_reason},
    }
    try:
        return characterize_steps(steps, dataset.white_dn, params, inputs)
    except InputError as err:
        if err.path is None:
            raise InputError(dataset.path, err.reason) from None
        raise
