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

import itertools
import math
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field

import numpy as np

from ptc.accumulate.moments import moments_for
from ptc.characterize.assumed import descriptor_lines
from ptc.core.errors import InputError
from ptc.core.quantities import DSNU_SPLIT_KEYS, PRNU_SPLIT_KEYS
from ptc.core.quantization import (
    QUANTIZATION_VARIANCE_DN2,
    noise_without_quantization_dn,
    quantization_variance_dn2,
)
from ptc.core.results import ChannelResult, Estimate, FitResult, TransferPoint, estimate
from ptc.core.version import __version__
from ptc.estimate.bins import ChannelPoints
from ptc.estimate.fit import (
    FitParameters,
    combine_fits,
    derived_estimates,
    fit_points,
    misfit_scale,
    point_variance,
    propagate,
    weighted_design_fit,
    weighted_line,
    weighted_slope_through_origin,
)
from ptc.estimate.flicker import (
    RowBands,
    RowFlickerParameters,
    assess_rows,
    channel_rows,
    drift_free_variance,
    frame_row_means,
    row_spread_factors,
)
from ptc.estimate.linearity import Response, ResponseParameters, fit_response, linear_signal
from ptc.estimate.misfit import range_spread, widen_for_misfit, withhold_dependents
from ptc.estimate.nonuniformity import VarianceSplit, split_variance
from ptc.estimate.saturation import LevelData, SaturationParameters, VariancePeak, variance_peak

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
    row_flicker : the row-band (rolling-shutter flicker) test of the bright steps of raw-file series
        (:mod:`ptc.estimate.flicker`); EMVA descriptors' steps are corrected for global drift only.
    response : the response-curve measurement and correction before the fit (:mod:`ptc.estimate.linearity`).
    saturation : the model that locates the variance peak between the levels (:mod:`ptc.estimate.saturation`).
    misfit_withhold_fraction : under ``model_misfit``, a figure whose model error (half the spread between
        fits of the lower and upper half of the levels fitted, :mod:`ptc.estimate.misfit`) exceeds this
        fraction of its value is withheld.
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
    row_flicker: RowFlickerParameters = field(default_factory=RowFlickerParameters)
    response: ResponseParameters = field(default_factory=ResponseParameters)
    saturation: SaturationParameters = field(default_factory=SaturationParameters)
    misfit_withhold_fraction: float = 1.0


@dataclass(frozen=True)
class Planes:
    """The pixels of each CFA channel: channel names, each channel's tile positions (row, col), the tile
    period. A channel's image is its positions' planes side by side (:meth:`image`)."""

    names: tuple[str, ...]
    positions: tuple[tuple[tuple[int, int], ...], ...]
    period: tuple[int, int]

    @classmethod
    def of(cls, info) -> Planes:
        """The planes of a :class:`ptc.core.frame.FrameInfo`'s CFA layout."""
        from ptc.core.cfa import channel_positions

        return cls(tuple(info.channel_names), tuple(tuple(p) for p in channel_positions(info)), tuple(info.period))

    def image(self, image: np.ndarray, channel: int) -> np.ndarray:
        """The pixels of one channel as a 2-D array (its CFA planes side by side)."""
        rows, cols = self.period
        return np.hstack([image[r::rows, c::cols] for r, c in self.positions[channel]])


#: One channel holding every pixel (monochrome sensors, EMVA 1288 data sets).
MONO = Planes(("mono",), (((0, 0),),), (1, 1))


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
    row_means : per frame, row and CFA column phase the mean of the row's pixels (N × rows × period),
        when asked for (:mod:`ptc.estimate.flicker`).  row_bands : the row-band test, when it was made.
    quantization_variance_dn2 : what rounding adds to each value's variance, from the frames themselves
        (:func:`ptc.core.quantization.quantization_variance_dn2`).
    """

    n_frames: int
    n_pixels: int
    mean_dn: float
    variance_dn2: float
    drift_variance_dn2: float
    mean_image: np.ndarray | None = None
    variance_image: np.ndarray | None = None
    row_means: np.ndarray | None = None
    row_bands: RowBands | None = None
    quantization_variance_dn2: float = QUANTIZATION_VARIANCE_DN2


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


def step_statistics(frames: Iterable[np.ndarray], keep_images: bool = False,
                    row_period: int | None = None) -> StepStatistics:
    """Statistics of one step's frames (at least 2), accumulated exactly frame by frame (ptc.accumulate.moments).

    ``row_period`` (the CFA's column period): also keep every frame's row means per column phase."""
    moments, frame_means, row_means, quantization_dn2 = None, [], [], QUANTIZATION_VARIANCE_DN2
    for pixels in frames:
        if moments is None:
            moments, quantization_dn2 = moments_for(pixels), quantization_variance_dn2(pixels)
        moments.add(pixels)
        frame_means.append(float(np.mean(pixels, dtype=np.float64)))
        if row_period:
            row_means.append(frame_row_means(pixels, row_period))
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
                          mean_image if keep_images else None, variance_image if keep_images else None,
                          np.array(row_means) if row_period else None, quantization_variance_dn2=quantization_dn2)


def channel_statistics(stats: StepStatistics, planes: Planes, channel: int, rows: RowFlickerParameters | None,
                       keep_images: bool = False, black_dn: float | None = None) -> StepStatistics:
    """One channel's statistics from a step's images and row means (``step_statistics(..., True, period)``).

    The illumination's variance is removed by frame (global drift), or by row band when ``rows`` is given
    and its test detects bands (:mod:`ptc.estimate.flicker`; the test is recorded in ``row_bands``);
    ``black_dn`` (the dark under the light) for the rows' spread factors of the row-band correction."""
    mean_image, variance_image = (planes.image(i, channel) for i in (stats.mean_image, stats.variance_image))
    n_pixels, width = mean_image.size, mean_image.shape[1] // len(planes.positions[channel])
    pooled = float(np.mean(variance_image))
    row_means = channel_rows(stats.row_means, list(planes.positions[channel]), planes.period[0])
    bands = None if rows is None else assess_rows(row_means, pooled, width, n_pixels, rows)
    by_rows = bool(bands and bands.detected and rows.correct)
    factors = (row_spread_factors(stats.mean_image, list(planes.positions[channel]), planes.period, black_dn)
               if by_rows and black_dn is not None else None)
    variance, drift = drift_free_variance(pooled, row_means, width, n_pixels, by_rows, factors)
    return StepStatistics(stats.n_frames, n_pixels, float(np.mean(mean_image)), variance, drift,
                          mean_image if keep_images else None, variance_image if keep_images else None,
                          row_means, bands, quantization_variance_dn2=stats.quantization_variance_dn2)


def constant_dark(black_dn: float, shape: tuple[int, int]) -> StepStatistics:
    """A stand-in dark when no dark frames were given: the metadata black level, no variance (counted as
    2 frames so that variance formulas divide by N − 1 = 1, and 0 frames in the record)."""
    return StepStatistics(2, int(np.prod(shape)), black_dn, 0.0, 0.0, np.full(shape, black_dn), np.zeros(shape))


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
    end = collapse_index(variance, collapse_fraction)
    return int(np.argmax(variance[:end])), end < len(variance)


def collapse_index(variance: np.ndarray, collapse_fraction: float = 0.5) -> int:
    """Index of the first level whose variance falls below ``collapse_fraction`` × the highest variance
    so far (:func:`saturation_index`); the number of levels when none does."""
    running = np.maximum.accumulate(variance)
    collapsed = np.nonzero(variance < collapse_fraction * running)[0]
    return int(collapsed[0]) if collapsed.size else len(variance)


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


def reduce_step(step: SeriesStep, planes: Planes, rows: RowFlickerParameters | None,
                keep_images: bool = False, black_dn: list[float] | None = None) -> list[StepStatistics]:
    """A step's statistics per channel; monochrome steps without the row-band test as one whole frame.
    ``black_dn``: the dark level per channel under the step's light (for the row-band correction)."""
    if planes == MONO and rows is None:
        return [step_statistics(step.frames(), keep_images)]
    stats = step_statistics(step.frames(), True, planes.period[1])
    return [channel_statistics(stats, planes, c, rows, keep_images, None if black_dn is None else black_dn[c])
            for c in range(len(planes.names))]


def reduce_levels(steps: list[SeriesStep], planes: Planes = MONO, rows: RowFlickerParameters | None = None,
                  black_dn: list[float] | None = None, threads: int = 1
                  ) -> list[tuple[list[Level], list[tuple[SeriesStep, StepStatistics]]]]:
    """Per channel: every bright step paired with its dark, reduced, in :func:`series_order`; and every
    dark, reduced. Without dark steps, ``black_dn`` (per channel) stands in for the dark.

    ``threads`` steps are reduced at a time (decoding and numpy release the GIL; each step's statistics
    are its own, so the result is the same for any number)."""
    from ptc.ingest.burst import in_order

    def each(reduce, items):  # one thread: in the caller's (an interrupt stops it at once)
        return in_order(reduce, items, threads) if threads > 1 else map(reduce, items)

    darks = [s for s in steps if s.kind == "dark"]
    dark_stats = dict(zip(map(id, darks), each(lambda d: reduce_step(d, planes, None), darks)))
    brights = [s for s in steps if s.kind == "bright"]

    def bright_stats(step: SeriesStep) -> list[StepStatistics]:
        if darks or black_dn is None:
            return reduce_step(step, planes, rows, black_dn=[d.mean_dn for d in dark_stats[id(matching_dark(step, darks))]])
        return reduce_step(step, planes, rows, black_dn=black_dn)

    levels: list[list[Level]] = [[] for _ in planes.names]
    for step, stats in zip(brights, each(bright_stats, brights)):
        if darks or black_dn is None:
            dark = matching_dark(step, darks)
            dark_of, label = dark_stats[id(dark)], dark.label
        else:
            dark_of = [constant_dark(b, (1, st.n_pixels)) for b, st in zip(black_dn, stats)]
            label = BLACK_FROM_METADATA
        for c, channel_levels in enumerate(levels):
            channel_levels.append(Level(step, stats[c], dark_of[c], label))
    for channel_levels in levels:
        channel_levels.sort(key=series_order)
    return [(channel_levels, [(d, dark_stats[id(d)][c]) for d in darks]) for c, channel_levels in enumerate(levels)]


#: The dark of a level when no dark frames were given.
BLACK_FROM_METADATA = "metadata black level"


def stack_pair(levels: list[Level], darks: list[tuple[SeriesStep, StepStatistics]], saturation_dn: float):
    """(flat step, dark step or None) for PRNU/DSNU: the level with most frames (ties: nearest 50 % of
    saturation), and the dark with most frames at its exposure (None without darks)."""
    flat = max(levels, key=lambda lv: (lv.bright.n_frames, -abs(lv.signal_dn - 0.5 * saturation_dn))).step
    if not darks:
        return flat, None
    same = [d for d in darks if d[0].exposure_s == flat.exposure_s] or darks
    dark = max(same, key=lambda d: (d[1].n_frames, -abs(d[0].exposure_s - flat.exposure_s)))[0]
    return flat, dark


@dataclass
class ChannelSeries:
    """One channel's series analysed: its levels and darks, saturation, fit and figures."""

    name: str
    levels: list[Level]
    darks: list[tuple[SeriesStep, StepStatistics]]
    saturation: int
    summary: dict[str, Estimate]
    result: ChannelResult
    checks: list[dict]
    response: Response | None = None
    saturation_model: dict = field(default_factory=dict)
    peak: VariancePeak | None = None
    points: ChannelPoints | None = None
    used: np.ndarray | None = None
    misfit: dict | None = None


def analyse_channel(name: str, levels: list[Level], darks, white_dn: float, params: SeriesParameters) -> ChannelSeries:
    """Saturation, the photon-transfer fit (on the linearized levels when the response curves,
    :mod:`ptc.estimate.linearity`), linearity, dark noise and current of one channel's levels."""
    signal = np.array([lv.signal_dn for lv in levels])
    variance = np.array([lv.bright.variance_dn2 for lv in levels]) - dark_shot_variance(levels, darks, params)
    sat, collapsed = saturation_index(variance, params.collapse_fraction)
    black_dn = float(np.mean([lv.dark.mean_dn for lv in levels]))
    response = measured_response(levels, signal, sat, params)
    fit_signal, fit_variance, clip_dn = signal, variance, float(signal.max())
    if response is not None and response.applied:
        fit_signal, fit_variance = linearized_levels(response, signal, variance)
        clip_dn = linear_signal(response, clip_dn)
    points = _channel_points(levels, fit_signal[sat], black_dn, white_dn, params, name, fit_signal, fit_variance)
    fit, used, stderr = fit_points(points, params.fit)
    theta, cov = np.array([fit.a, fit.b]), np.asarray(fit.cov)
    if response is not None and response.applied:
        cov = cov + response_covariance(response, levels, signal, variance, sat, black_dn, white_dn, params, name)
        fit.cov = cov.tolist()
        fit.flags.append("linearized")
    summary = derived_estimates(theta, cov, clip_dn, white_dn - black_dn, params.fit, fit.flags)
    if response is not None and response.applied:
        for key in ("gain_e_per_dn", "read_noise_e", "noise_floor_e", "full_well_e"):
            summary[key].flags.append("linearized")
    misfit = None
    if "model_misfit" in fit.flags:
        spread = range_spread([points], [used], params.fit, clip_dn, white_dn - black_dn, QUANTIZATION_VARIANCE_DN2,
                              summary)
        misfit = widen_for_misfit(summary, spread, params.misfit_withhold_fraction)
    gain = summary["gain_e_per_dn"]
    peak, peak_how = model_variance_peak(levels, signal, variance, sat, fit, response, params)
    summary.update(saturation_estimates(signal, sat, collapsed, gain, _illumination(levels), peak))
    summary["linearity_error_percent"] = _linearity(levels, signal, signal[sat], params)
    checks = []
    if darks:
        dark_fig, check = dark_estimates(darks, levels, fit, gain, params)
        summary.update(dark_fig)
        checks.append(check)
    photons = np.array([lv.step.photons for lv in levels])
    if darks and photons_known(photons[signal <= signal[sat]]):
        summary.update(photon_estimates(levels, signal, photons, signal[sat], summary, params))
    channel = ChannelResult(
        name=name, estimates=summary, black_level_dn=black_dn, clip_level_dn=float(signal.max()) + black_dn,
        n_pixels=levels[0].bright.n_pixels, fit=fit,
        points=[TransferPoint(float(x), float(v), float(s), lv.bright.n_pixels, 0, float(x), float(x), bool(u))
                for lv, x, v, s, u in zip(levels, fit_signal, fit_variance, stderr,
                                          _used_mask(levels, used, fit_signal[sat], params, fit_signal))])
    model = {"method": "variance_peak_model" if peak is not None else "level_grid", "how": peak_how,
             **(peak.to_dict() if peak is not None else {})}
    return ChannelSeries(name, levels, darks, sat, summary, channel, checks, response, model, peak, points, used,
                         misfit)


def dark_shot_variance(levels: list[Level], darks, params: SeriesParameters) -> np.ndarray:
    """Per level, the dark signal's shot variance at its dark's exposure (DN²): the slope of the darks'
    temporal variance against exposure (:func:`dark_variance_at_zero`) times that exposure; 0 with darks
    at one exposure (or none). The bright variance holds it too while the signal (bright − dark) does not:
    with dark current growing with exposure it would take the place of light (2000 e-/s of dark current
    beside 7000 e-/s of light gave a gain 22 % low). EMVA 1288 subtracts the dark variance level by level;
    the fitted line keeps the read-noise variance in the intercept and adds no noise of its own worth
    counting."""
    exposures = np.array([d.exposure_s for d, _ in darks])
    if exposures.size < 2 or np.ptp(exposures) == 0:
        return np.zeros(len(levels))
    stats = [st for _, st in darks]
    _, _, slope = dark_variance_at_zero(exposures, np.array([st.variance_dn2 for st in stats]),
                                        np.array([st.n_frames for st in stats]), np.array([st.n_pixels for st in stats]),
                                        params.fit.misfit_sigma)
    dark_exposure = {label: d.exposure_s for label, d in ((d.label, d) for d, _ in darks)}
    return np.array([slope * dark_exposure.get(lv.dark_label, 0.0) for lv in levels])


def measured_response(levels: list[Level], signal: np.ndarray, sat: int, params: SeriesParameters) -> Response | None:
    """The response curve over the levels up to ``response.top_fraction`` of saturation (None when the
    levels' illumination is unknown or too few levels lie below saturation)."""
    x = _illumination(levels)
    pick = ((np.arange(len(levels)) <= sat) & (signal <= params.response.top_fraction * signal[sat]) & (signal > 0)
            & (x > 0))
    if np.count_nonzero(pick) < 6:
        return None
    mean_var = np.array([lv.signal_variance_dn2 for lv in levels])
    return fit_response(x[pick], signal[pick], mean_var[pick], params.fit.misfit_sigma, params.response)


def linearized_levels(response: Response, signal: np.ndarray, variance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every level's signal taken back to the linear response, s = f⁻¹(μ), and its variance var/f'(s)²."""
    linear = np.array([linear_signal(response, float(mu)) for mu in signal])
    return linear, variance / response.slope(linear) ** 2


def response_covariance(response: Response, levels: list[Level], signal: np.ndarray, variance: np.ndarray, sat: int,
                        black_dn: float, white_dn: float, params: SeriesParameters, name: str) -> np.ndarray:
    """The covariance the response coefficients' uncertainty adds to (a, b): numerical Jacobian of the
    whole fit with respect to (r, c₂, c₃), each moved by its standard error."""
    from dataclasses import replace as moved

    base = np.asarray(response.cov)
    jac = np.zeros((2, 3))
    for i, key in enumerate(("r", "c2", "c3")):
        h = math.sqrt(base[i, i]) or 1e-9
        ends = []
        for sign in (1.0, -1.0):
            other = moved(response, **{key: getattr(response, key) + sign * h})
            s, v = linearized_levels(other, signal, variance)
            fit, _, _ = fit_points(_channel_points(levels, s[sat], black_dn, white_dn, params, name, s, v), params.fit)
            ends.append(np.array([fit.a, fit.b]))
        jac[:, i] = (ends[0] - ends[1]) / (2.0 * h)
    return jac @ base @ jac.T


def characterize_steps(steps: list[SeriesStep], white_dn: float, params: SeriesParameters = SeriesParameters(),
                       inputs: dict | None = None, planes: Planes = MONO, black_dn: list[float] | None = None,
                       row_test: bool = False, threads: int = 1) -> FitResult:
    """Characterize a sensor from a flat/dark series given as in-memory steps.

    ``white_dn`` is the raw clip level (DN). ``inputs`` is merged into the result's inputs section.
    ``planes``: the CFA channels, each analysed as a series of its own (gain and read noise combined as
    for a burst, the other figures as inverse-variance weighted means). ``black_dn`` (per channel) stands in
    for the dark when there are no dark steps. ``row_test``: test the bright steps for row-band flicker
    and remove it where found (raw-file series). ``threads``: steps reduced at a time (:func:`reduce_levels`).
    Raises InputError when the series cannot support the analysis (no dark, too few levels).
    """
    reduced = reduce_levels(steps, planes, params.row_flicker if row_test else None, black_dn, threads)
    n_levels = len(reduced[0][0])
    if n_levels < params.fit.min_points:
        raise InputError(None, f"only {n_levels} bright steps: a series needs at least {params.fit.min_points}")
    channels = [analyse_channel(name, levels, darks, white_dn, params)
                for name, (levels, darks) in zip(planes.names, reduced)]
    first = channels[0]
    saturation_dn = first.levels[first.saturation].signal_dn
    flat, dark = stack_pair(first.levels, first.darks, saturation_dn)
    bright_stack = reduce_step(flat, planes, params.row_flicker if row_test else None, keep_images=True,
                               black_dn=[ch.levels[0].dark.mean_dn for ch in channels])
    dark_stack = (reduce_step(dark, planes, None, keep_images=True) if dark is not None else
                  [constant_dark(ch.levels[0].dark.mean_dn, b.mean_image.shape) for ch, b in zip(channels, bright_stack)])
    for ch, b, d in zip(channels, bright_stack, dark_stack):
        figures = nonuniformity(b, d, ch.summary["gain_e_per_dn"], params)
        if dark is None:  # no dark frames: no DSNU (the stand-in dark has none)
            figures = {k: v for k, v in figures.items() if not k.startswith("dsnu")}
        ch.summary.update(figures)
    summary, misfit = ((channels[0].summary, channels[0].misfit) if len(channels) == 1
                       else combined_summary(channels, white_dn, params))
    if len(channels) > 1 and any(ch.response is not None and ch.response.applied for ch in channels):
        for key in ("gain_e_per_dn", "read_noise_e", "noise_floor_e", "full_well_e"):
            summary[key].flags.append("linearized")
    if row_test:
        bands = [dict(label=lv.step.label, channel=ch.name, **lv.bright.row_bands.to_dict())
                 for ch in channels for lv in ch.levels if lv.bright.row_bands is not None]
        if any(b["detected"] for b in bands):
            for key in ("gain_e_per_dn", "read_noise_dn", "read_noise_e", "noise_floor_e"):
                for e in [summary[key]] + [ch.summary[key] for ch in channels]:
                    if ROW_FLICKER_FLAG not in e.flags:
                        e.flags.append(ROW_FLICKER_FLAG)
    skipped = []
    if "quantum_efficiency" not in summary:
        skipped.append({"stage": "quantum_efficiency", "reason": "no photon counts in the bright steps"})
    if not first.darks:
        skipped += [{"stage": stage, "reason": "no dark frames: the metadata black level stands in for the dark"}
                    for stage in ("dark_noise", "dsnu")]
    record = describe_series(first.levels, first.darks, (flat, dark), float(np.mean([c.result.black_level_dn
                                                                                     for c in channels])),
                             white_dn, first.saturation, inputs or {})
    if len(channels) > 1:
        record["channel_names"] = list(planes.names)
    responses = {ch.name: ch.response.to_dict() for ch in channels if ch.response is not None}
    if responses:
        record["response"] = (responses[planes.names[0]] | {"applied": any(r["applied"] for r in responses.values())}
                              if len(channels) == 1 else {"applied": any(r["applied"] for r in responses.values()),
                                                          "channels": responses})
    if misfit is not None:
        withhold_dependents(summary, misfit)
        for ch in channels:
            if ch.misfit is not None:
                withhold_dependents(ch.summary, ch.misfit)
        record["misfit"] = misfit
    record["saturation_model"] = (channels[0].saturation_model if len(channels) == 1 else
                                  {"channels": {ch.name: ch.saturation_model for ch in channels}})
    if row_test:
        record["row_flicker"] = {"detected": any(b["detected"] for b in bands), "steps": bands,
                                 "corrected": params.row_flicker.correct}
    ran = ["ingest", "levels", "saturation", "fit", "linearity", *(["row_flicker"] if row_test else []),
           *(["dark_noise"] if first.darks else []), *(["quantum_efficiency"] if "quantum_efficiency" in summary else []),
           "nonuniformity"]
    stages = {"ran": ran, "skipped": skipped, "checks": [c for ch in channels for c in ch.checks]}
    return FitResult(summary=summary, channels=[ch.result for ch in channels], inputs=record,
                     parameters={"series": asdict(params)}, stages=stages, ptc_version=__version__)


#: Flag on the gain and noise figures of a series whose flats carried row-band flicker (removed).
ROW_FLICKER_FLAG = "row_flicker"


def combined_summary(channels: list[ChannelSeries], white_dn: float,
                     params: SeriesParameters) -> tuple[dict[str, Estimate], dict | None]:
    """The summary of several channels: gain and read noise figures from their fits combined
    (:func:`ptc.estimate.fit.combine_fits`; under ``model_misfit`` widened or withheld,
    :mod:`ptc.estimate.misfit`), every other figure their inverse-variance weighted mean; and the misfit
    record (None without a misfit)."""
    fits = [ch.result.fit for ch in channels]
    theta, cov, flags = combine_fits(fits, params.fit.misfit_sigma)
    clip = float(np.mean([ch.result.clip_level_dn - ch.result.black_level_dn for ch in channels]))
    black = float(np.mean([ch.result.black_level_dn for ch in channels]))
    summary = derived_estimates(theta, cov, clip, white_dn - black, params.fit,
                                flags + sorted({f for fit in fits for f in fit.flags}))
    misfit = None
    if any("model_misfit" in e.flags for e in summary.values()):
        spread = range_spread([ch.points for ch in channels], [ch.used for ch in channels], params.fit, clip,
                              white_dn - black, QUANTIZATION_VARIANCE_DN2, summary)
        misfit = widen_for_misfit(summary, spread, params.misfit_withhold_fraction)
    if all(ch.peak is not None for ch in channels):
        summary.update(combined_capacity([ch.peak for ch in channels], summary["gain_e_per_dn"],
                                         params.fit.misfit_sigma))
    for key in channels[0].summary:
        if key not in summary and all(key in ch.summary for ch in channels):
            summary[key] = mean_estimate(key, [ch.summary[key] for ch in channels], params.fit.misfit_sigma)
    return summary, misfit


def mean_estimate(key: str, estimates: list[Estimate], misfit_sigma: float) -> Estimate:
    """Inverse-variance weighted mean of per-channel estimates, flags every channel carries kept.

    Its error is the channels' errors averaged alike, as if fully correlated: they share the gain and the
    levels' grid (saturation), so they do not average down (conservative for what is independent); scaled
    (and ``channels_disagree`` flagged) when the channels scatter beyond their errors."""
    values = np.array([e.value for e in estimates])
    se = np.array([e.stderr for e in estimates])
    flags = [f for f in estimates[0].flags if all(f in e.flags for e in estimates)]
    if not np.all(np.isfinite(values)):
        return estimate(key, math.nan, math.nan, flags or ["not_measured"])
    if not np.all(np.isfinite(se) & (se > 0)):
        return estimate(key, float(np.mean(values)), math.nan, flags)
    w = 1.0 / se ** 2
    mean = float(np.sum(w * values) / np.sum(w))
    chi2 = float(np.sum(w * (values - mean) ** 2))
    scale = misfit_scale(chi2, len(values) - 1, misfit_sigma)
    if scale > 1.0:
        flags.append("channels_disagree")
    return estimate(key, mean, math.sqrt(scale) * float(np.sum(w * se) / np.sum(w)), flags)


def _fit_selection(signal: np.ndarray, saturation_dn: float, params: SeriesParameters) -> np.ndarray:
    """Levels inside the fit range (fractions of the saturation signal)."""
    lo, hi = params.fit_range
    return (signal >= lo * saturation_dn) & (signal <= hi * saturation_dn)


def _channel_points(levels: list[Level], saturation_dn: float, black_dn: float, white_dn: float,
                    params: SeriesParameters, name: str = "mono", signal: np.ndarray | None = None,
                    variance: np.ndarray | None = None) -> ChannelPoints:
    """The levels inside the fit range as photon-transfer points for :func:`ptc.estimate.fit.fit_points`.

    Every level is weighted with the fewest frames any level has (conservative for larger steps);
    the clip points are raw 0 (below the dark) and the saturation signal. ``signal``/``variance``: the
    levels' values to fit instead of the measured ones (linearized, :mod:`ptc.estimate.linearity`)."""
    signal = np.array([lv.signal_dn for lv in levels]) if signal is None else signal
    variance = np.array([lv.bright.variance_dn2 for lv in levels]) if variance is None else variance
    pick = _fit_selection(signal, saturation_dn, params)
    chosen = [lv for lv, p in zip(levels, pick) if p]
    x = signal[pick]
    n = np.array([lv.bright.n_pixels for lv in chosen])
    return ChannelPoints(name, x, variance[pick], n, np.zeros(len(x), int),
                         x, x, -black_dn, saturation_dn, black_dn, white_dn,
                         min(lv.bright.n_frames for lv in chosen), int(n[0]))


def _used_mask(levels, used_in_fit: np.ndarray, saturation_dn: float, params: SeriesParameters,
               signal: np.ndarray | None = None) -> np.ndarray:
    """The fit's mask over the selected levels, spread back over all levels."""
    mask = np.zeros(len(levels), bool)
    signal = np.array([lv.signal_dn for lv in levels]) if signal is None else signal
    mask[np.nonzero(_fit_selection(signal, saturation_dn, params))[0]] = used_in_fit
    return mask


def saturation_estimates(signal: np.ndarray, sat: int, collapsed: bool, gain: Estimate,
                         x: np.ndarray | None = None, peak: VariancePeak | None = None) -> dict[str, Estimate]:
    """Saturation capacity (e-) and SNR max (dB).

    The value is EMVA 1288's: the mean signal where the variance peaks. With ``peak`` (the clipped-normal
    model of the levels around it, :func:`model_variance_peak`) it is the model's continuous peak, its
    error the model's and the gain's. Without it (the model could not be fitted: flagged
    ``saturation_from_level_grid``) it is the mean of the level where the variance peaks, and the standard
    error combines the gain's with the rms distance of a point spread uniformly over [signal below, signal
    above] from the level's signal (levels far apart near saturation widen it honestly). With ``x``
    (photons or exposure of every level, all positive) the level above counts at the signal its
    illumination would give unclipped, signal[sat]·x[sat+1]/x[sat]: its measured mean is compressed."""
    if peak is not None:
        mean_dn, mean_var, flags = peak.peak_mean_dn, peak.peak_mean_se_dn ** 2, ["variance_peak_model"]
        if peak.misfit:
            flags.append("model_misfit")
    else:
        below = signal[max(sat - 1, 0)]
        above = signal[min(sat + 1, len(signal) - 1)]
        if x is not None and sat + 1 < len(signal) and x[sat] > 0 and x[sat + 1] > 0:
            above = max(above, signal[sat] * x[sat + 1] / x[sat])
        low, high = max(signal[sat] - below, 0.0), max(above - signal[sat], 0.0)
        spacing_se = math.sqrt((low ** 3 + high ** 3) / (3.0 * (low + high))) if low + high > 0 else 0.0
        mean_dn, mean_var = signal[sat], spacing_se ** 2
        flags = ["saturation_from_level_grid"] + ([] if collapsed else ["lower_limit"])
    return capacity_estimates(float(mean_dn), math.sqrt(mean_var), gain, flags)


def capacity_estimates(mean_dn: float, mean_se_dn: float, gain: Estimate, flags: list[str]) -> dict[str, Estimate]:
    """Saturation capacity (e-) = the mean signal at the variance peak (DN) × K, and SNR max = √capacity (dB),
    errors from both (independent)."""
    value, se = propagate(lambda mu, k: mu * k, np.array([mean_dn, gain.value]),
                          np.diag([mean_se_dn ** 2, gain.stderr ** 2]))
    snr = 10.0 * math.log10(value)
    return {"saturation_capacity_e": estimate("saturation_capacity_e", value, se, list(flags)),
            "snr_max_db": estimate("snr_max_db", snr, 10.0 / math.log(10.0) * se / value, list(flags))}


def combined_capacity(peaks: list[VariancePeak], gain: Estimate, misfit_sigma: float) -> dict[str, Estimate]:
    """Saturation capacity of several channels: their peak means (DN, independent pixels) inverse-variance
    averaged, times the combined gain; the mean's error scaled (``channels_disagree``) when they scatter
    beyond their errors."""
    mean = np.array([p.peak_mean_dn for p in peaks])
    w = 1.0 / np.array([p.peak_mean_se_dn for p in peaks]) ** 2
    average = float(np.sum(w * mean) / np.sum(w))
    scale = misfit_scale(float(np.sum(w * (mean - average) ** 2)), len(peaks) - 1, misfit_sigma)
    flags = ["variance_peak_model"] + (["model_misfit"] if any(p.misfit for p in peaks) else [])
    flags += ["channels_disagree"] if scale > 1.0 else []
    return capacity_estimates(average, math.sqrt(scale / np.sum(w)), gain, flags)


def model_variance_peak(levels: list[Level], signal: np.ndarray, variance: np.ndarray, sat: int, fit,
                        response: Response | None, params: SeriesParameters) -> tuple[VariancePeak | None, str]:
    """The variance peak located by the clipped-normal model (:mod:`ptc.estimate.saturation`) and how it
    was found; (None, the reason) when the model is off, saturation was not reached, the illumination
    cannot predict the levels' unclipped means, or the model does not fit them."""
    sp = params.saturation
    end = collapse_index(variance, params.collapse_fraction)
    if not sp.model:
        return None, "the variance-peak model is off (parameters.series.saturation.model)"
    if end >= len(levels):
        return None, "saturation not reached: no level past the variance peak"
    window = np.arange(max(sat - sp.levels_below, 0), min(end + sp.levels_past_collapse, len(levels) - 1) + 1)
    x = _illumination(levels)
    pick = ((np.arange(len(levels)) <= sat) & (signal <= params.response.top_fraction * signal[sat]) & (signal > 0)
            & (x > 0))
    if np.count_nonzero(pick) < 3 or np.any(x[window] <= 0) or np.ptp(x[pick]) == 0:
        return None, "too few levels below saturation with a known illumination to predict the unclipped means"
    curved = response is not None and response.applied
    mean_var = np.array([lv.signal_variance_dn2 for lv in levels])

    def design(xs: np.ndarray) -> np.ndarray:
        u = xs / (response.x_top if curved else 1.0)
        return np.column_stack([xs, xs * u, xs * u * u, np.ones_like(xs)] if curved else [xs, np.ones_like(xs)])

    theta, cov, chi2 = weighted_design_fit(design(x[pick]), signal[pick], mean_var[pick])
    cov = cov * misfit_scale(chi2, int(np.count_nonzero(pick)) - len(theta), params.fit.misfit_sigma)
    rows = design(x[window])
    unclipped = rows @ theta
    linear = theta[0] * x[window]
    kappa = (linear * response.slope(linear) ** 2 / unclipped) if curved else np.ones(len(window))
    data = LevelData(signal[window], mean_var[window], variance[window], unclipped,
                     np.einsum("ij,jk,ik->i", rows, cov, rows), kappa,
                     np.array([levels[i].bright.n_pixels for i in window], float),
                     np.array([levels[i].bright.n_frames for i in window], float))
    try:
        peak = variance_peak(data, fit.a, float(np.asarray(fit.cov)[0][0]), fit.b, sp, params.fit.misfit_sigma)
    except (ValueError, np.linalg.LinAlgError, FloatingPointError) as err:
        return None, f"the variance-peak model could not be used: {err}"
    if not peak.peak_mean_se_dn <= sp.max_relative_stderr * peak.peak_mean_dn:
        return None, (f"the variance-peak model is too loosely constrained by the levels "
                      f"(±{100 * peak.peak_mean_se_dn / peak.peak_mean_dn:.1f} %)")
    return peak, f"clipped-normal model of levels {int(window[0])}–{int(window[-1])}"


def photons_known(photons: np.ndarray) -> bool:
    """True when every level's photon count is known (finite, ≥ 0: a zero-light step counts) and some
    level had light."""
    return bool(photons.size and np.all(np.isfinite(photons)) and np.all(photons >= 0) and np.any(photons > 0))


def _illumination(levels: list[Level]) -> np.ndarray:
    """Photons per pixel of every level when all are known (:func:`photons_known`), else the exposure times."""
    photons = np.array([lv.step.photons for lv in levels])
    return photons if photons_known(photons) else np.array([lv.step.exposure_s for lv in levels])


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
    quantization_dn2 = max(s.quantization_variance_dn2 for s in stats)
    noise_e, noise_e_se = propagate(lambda v, k: noise_without_quantization_dn(v, quantization_dn2) * k,
                                    np.array([v0, gain.value]), np.diag([v0_se ** 2, gain.stderr ** 2]))
    out = {"dark_noise_dn": estimate("dark_noise_dn", math.sqrt(v0), v0_se / (2.0 * math.sqrt(v0)), flags),
           "dark_noise_e": estimate("dark_noise_e", noise_e, noise_e_se, list(flags)),
           "dark_current_e_per_s": _dark_current(exposure, np.array([s.mean_dn for s in stats]),
                                                 np.array([s.variance_dn2 / s.n_frames / s.n_pixels for s in stats]),
                                                 gain, params.fit.misfit_sigma)}
    check = intercept_check(fit, darks, levels, params.disagreement_sigma, params.fit.misfit_sigma)
    if not check["agrees"]:
        for e in (out["dark_noise_dn"], out["dark_noise_e"]):
            e.flags.append("dark_noise_disagrees_with_fit")
    return out, check


def intercept_check(fit, darks, levels: list[Level], disagreement_sigma: float, misfit_sigma: float) -> dict:
    """Compare the fit intercept b (DN²) with the dark frames' temporal variance at the fitted levels, or,
    with darks at several exposures (whose dark shot variance the fit had removed, :func:`dark_shot_variance`),
    with the darks' variance extrapolated to zero exposure."""
    exposures = np.array([d.exposure_s for d, _ in darks])
    if exposures.size >= 2 and np.ptp(exposures) > 0:
        stats = [s for _, s in darks]
        dark, dark_se, _ = dark_variance_at_zero(exposures, np.array([s.variance_dn2 for s in stats]),
                                                 np.array([s.n_frames for s in stats]),
                                                 np.array([s.n_pixels for s in stats]), misfit_sigma)
        z = (fit.b - dark) / math.sqrt(fit.cov[1][1] + dark_se ** 2)
        return {"check": "fit_intercept_vs_dark_variance", "fit_intercept_dn2": fit.b, "dark_variance_dn2": dark,
                "z": z, "agrees": bool(abs(z) <= disagreement_sigma)}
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


def describe_series(levels: list[Level], darks, stacks: tuple[SeriesStep, SeriesStep | None], black_dn: float,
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
        "nonuniformity_stacks": {"flat": stacks[0].label,
                                 "dark": stacks[1].label if stacks[1] is not None else BLACK_FROM_METADATA},
        "levels": [{"label": lv.step.label, "dark": lv.dark_label, "exposure_s": lv.step.exposure_s,
                    "photons": lv.step.photons, "n_frames": lv.bright.n_frames, "n_dark_frames": 0 if lv.dark_label == BLACK_FROM_METADATA else lv.dark.n_frames,
                    "signal_dn": lv.signal_dn, "variance_dn2": lv.bright.variance_dn2,
                    "dark_dn": lv.dark.mean_dn, "dark_variance_dn2": lv.dark.variance_dn2} for lv in levels],
    }
    record.update(inputs)
    return record


#: Most decoded frames (bytes) an EMVA series keeps for its non-uniformity stacks' second read (:class:`KeptFrames`).
KEPT_FRAME_BYTES = 256 << 20


class KeptFrames:
    """A step's frames, decoded once and kept for one later read (the non-uniformity stacks are reduced twice:
    with the levels, then with their images, :func:`characterize_steps`), then dropped. Frames beyond
    ``max_bytes`` are not kept: the step is decoded again."""

    def __init__(self, decode: Callable[[], Iterable[np.ndarray]], max_bytes: int):
        self.decode, self.max_bytes, self.frames = decode, max_bytes, None

    def __call__(self) -> Iterable[np.ndarray]:
        if self.frames is not None:
            frames, self.frames = self.frames, None
            return iter(frames)
        frames, held, decoding = [], 0, iter(self.decode())
        for pixels in decoding:
            frames.append(pixels)
            held += pixels.nbytes
            if held > self.max_bytes:  # too large to keep: stream the rest, decode again next time
                return itertools.chain(frames, decoding)
        self.frames = frames
        return iter(frames)


def stack_candidates(dataset) -> set[int]:
    """Descriptor lines of the steps whose frames are worth keeping for the stacks' second read: of each kind,
    the step with the most images when no other step of its kind has as many (set 001: the 50-image flat and
    dark; :func:`stack_pair` picks the most frames)."""
    kept = set()
    for kind in ("bright", "dark"):
        counts = [(len(s.paths), s.line) for s in dataset.steps if s.kind == kind]
        tied = [line for n, line in counts if counts and n == max(counts)[0]]
        if len(tied) == 1:
            kept.add(tied[0])
    return kept


def characterize_series(dataset, params: SeriesParameters = SeriesParameters(), threads: int = 2) -> FitResult:
    """Characterize a sensor from an EMVA 1288 data set (:func:`ptc.ingest.emva.read_descriptor`).

    ``threads`` steps are read and reduced at a time, each step's images decoded in its own thread (the
    steps are many and small: one step per thread keeps both the decoding and the statistics parallel); the
    likely non-uniformity stacks' frames are decoded once (:func:`stack_candidates`).
    Returns a ``ptc.fit/1`` result; ``inputs`` describes the data set and the exposure-unit assumption.
    Raises InputError for unreadable images or a series that cannot support the analysis.
    """
    from ptc.ingest.duplicates import Fingerprints
    from ptc.ingest.emva import step_frames

    copies = Fingerprints()  # one for the whole descriptor: an image copied into another step is refused too
    kept = stack_candidates(dataset)
    share = KEPT_FRAME_BYTES // max(len(kept), 1)
    steps = [SeriesStep(s.kind, s.exposure_s, s.photons, f"{s.kind} line {s.line}",
                        KeptFrames(lambda s=s: step_frames(dataset, s, threads=1, copies=copies), share)
                        if s.line in kept else (lambda s=s: step_frames(dataset, s, threads=1, copies=copies)))
             for s in dataset.steps]
    inputs = {
        "files": [dataset.path] + [p for s in dataset.steps for p in s.paths],
        "format": "emva1288", "width": dataset.width, "height": dataset.height,
        "bits_per_sample": dataset.bits, "white_level_dn": dataset.white_dn,
        "descriptor": {"path": dataset.path, "version": dataset.version, "n_steps": len(dataset.steps),
                       "exposure_unit": dataset.exposure_unit, "exposure_unit_reason": dataset.exposure_unit_reason},
        "assumptions": descriptor_lines(dataset.exposure_unit, dataset.exposure_unit_reason),
    }
    try:
        return characterize_steps(steps, dataset.white_dn, params, inputs, threads=threads)
    except InputError as err:
        if err.path is None:
            raise InputError(dataset.path, err.reason) from None
        raise
