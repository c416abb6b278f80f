"""Dark, flat and bias sets given with a burst: dark current, DSNU, read noise, PRNU, hot and dead pixels.

``ptc fit BURST... --dark DARKS... --flat FLATS... [--bias BIAS...]``. Each set is split into groups of
equal settings (camera, size, CFA, ISO, exposure; temperatures within ``temperature_spread_c``) from the
files' metadata; every group is streamed once into exact per-pixel accumulators
(:func:`ptc.characterize.series.step_statistics`) and kept as two float32 images (temporal mean and variance), so
memory is O(one frame) per group whatever its number of frames. From those images:

* **defects** first, so no figure below is spoilt by them: hot pixels from the dark-current rate map
  (longest − shortest dark, DN/s; one dark exposure: the dark level, bias subtracted when given), dead
  pixels from the dark-subtracted flat (below the false-alarm threshold *and* below
  ``dead_response_fraction`` of the channel's median), both per CFA colour by :func:`ptc.estimate.defects.find_defects`;
* **dark current** (e-/s): weighted line of the mean dark signal of the good pixels against exposure,
  per temperature, times K (:func:`ptc.characterize.series._dark_current`); cross-checked with the slope of the
  temporal variance (shot noise of the dark charge, × K²); with ≥ 2 temperatures, the doubling
  temperature from a weighted line of ln(dark current) against temperature;
* **read noise** (DN, e-): the per-pixel temporal variance of the good pixels, averaged, of the bias
  frames, else of the darks extrapolated to zero exposure (:func:`ptc.characterize.series.dark_variance_at_zero`),
  quantization removed; compared with the burst's photon-transfer intercept (z-score);
* **black level**: mean of the bias (or shortest darks), per channel;
* **DSNU** (e-) of the longest darks and **PRNU** (%) of the flat group with most frames: EMVA 1288
  spatial variance of the averaged stack with the temporal part (variance/N) removed
  (:func:`ptc.characterize.series.spatial_variance`), per CFA channel and combined; PRNU from the flat minus the
  nearest dark pixel by pixel, optionally high-passed (``prnu_highpass_px``); both also split into their
  row, column and pixel parts (EMVA 1288 Release 4, :mod:`ptc.estimate.nonuniformity`).

Standard errors: analytic (weighted fits, delta method) for dark current, doubling temperature, read
noise and black level; block bootstrap over square pixel blocks (:func:`ptc.characterize.series.block_bootstrap`)
for DSNU and PRNU, analytic for their parts; K's error is propagated into every figure in electrons.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from ptc.accumulate.group import check_distinct_files, group_infos
from ptc.astro.masters import MAX_TEMPERATURE_SPREAD_C
from ptc.characterize.series import (
    SeriesParameters,
    StepStatistics,
    _dark_current,
    _root_or_limit,
    add_gain_error,
    block_bootstrap,
    block_moments,
    bootstrap_block_side,
    dark_variance_at_zero,
    spatial_variance,
    split_estimates,
    step_statistics,
)
from ptc.core.cfa import channel_positions
from ptc.core.errors import InputError
from ptc.core.findings import Finding
from ptc.core.frame import FrameInfo
from ptc.core.quantities import DSNU_SPLIT_KEYS, PRNU_SPLIT_KEYS
from ptc.core.quantization import noise_without_quantization_dn
from ptc.core.results import Estimate, FitResult, estimate
from ptc.estimate.censored import latent_normal, latent_variance_slope
from ptc.estimate.defects import DEAD, GOOD, HOT, DefectParameters, Defects, defect_table, find_defects
from ptc.estimate.fit import misfit_scale, point_variance, propagate, weighted_line
from ptc.estimate.nonuniformity import VarianceSplit, pooled, split_variance
from ptc.estimate.pixel_maps import prnu_maps
from ptc.estimate.rowcol import RowColumnParameters, band_finding, row_bands_of
from ptc.ingest import Overrides, read_info

#: The settings every group of every set must share (the exposure may differ, the temperature too).
SHARED_FIELDS = ("camera", "width", "height", "cfa_pattern", "iso")
QUANTIZATION_LIMIT_DN = 0.5  # read noise below this is flagged quantization_limited (as the burst fit)


@dataclass(frozen=True)
class CalsetParameters:
    """Thresholds of the dark/flat/bias analysis, each recorded in the result.

    prnu_highpass_px : side (pixels of one CFA plane) of the box filter subtracted from the flat before
        PRNU, removing illumination fall-off; None: no high-pass.
    false_alarm : expected normal pixels flagged hot (or dead) by chance (:mod:`ptc.estimate.defects`).
    defect_tail_fit_z, defect_tail_refit_z : the quantile ranges (normal units) the defect cuts' tail
        models are fitted over, first and second pass (:class:`ptc.estimate.defects.DefectParameters`).
    dead_response_fraction : a dead pixel also responds below this fraction of its channel's median.
    temperature_spread_c : frames whose temperatures lie within this span (°C) form one group.
    threads : frames decoded in parallel.
    series : bootstrap blocks and replicates, upper-limit and disagreement thresholds, misfit test.
    bands : the per-frame row-band check of every group (``frame_inconsistent``, :mod:`ptc.estimate.rowcol`).
    """

    prnu_highpass_px: int | None = None
    false_alarm: float = 1.0
    defect_tail_fit_z: float = DefectParameters.tail_fit_z
    defect_tail_refit_z: float = DefectParameters.tail_refit_z
    dead_response_fraction: float = 0.5
    temperature_spread_c: float = MAX_TEMPERATURE_SPREAD_C
    threads: int = 2
    series: SeriesParameters = field(default_factory=SeriesParameters)
    bands: RowColumnParameters = field(default_factory=RowColumnParameters)


@dataclass(frozen=True)
class FrameGroup:
    """The frames of one set at one setting: kind (``dark``/``flat``/``bias``), their infos, and a
    zero-argument callable yielding their pixels (2-D arrays, DN) one at a time."""

    kind: str
    infos: tuple[FrameInfo, ...]
    frames: Callable[[], Iterable[np.ndarray]]

    @property
    def exposure_s(self) -> float:
        """Exposure time, s (0 when the files do not say: bias frames)."""
        return float(self.infos[0].exposure_s or 0.0)

    @property
    def temperature_c(self) -> float | None:
        """Mean sensor temperature of the frames, °C, or None when unknown."""
        known = [i.temperature_c for i in self.infos if i.temperature_c is not None]
        return float(np.mean(known)) if known else None

    @property
    def label(self) -> str:
        """E.g. ``dark 10 s −10 °C (8 × a.dng …)``."""
        temperature = "" if self.temperature_c is None else f" {self.temperature_c:g} °C"
        name = os.path.basename(self.infos[0].path)
        return f"{self.kind} {self.exposure_s:g} s{temperature} ({len(self.infos)} × {name} …)"


@dataclass(frozen=True)
class Reduced:
    """A group and its statistics (``mean_image``/``variance_image`` float32, DN and DN²)."""

    group: FrameGroup
    stats: StepStatistics


@dataclass
class CalibrationSets:
    """What the dark/flat/bias sets measured, as plain data to merge into a burst's ``FitResult``.

    summary : figures by registry key.  channels : per CFA channel name, figures by key.
    inputs : the ``inputs.calibration_sets`` fragment (groups found, what each figure came from).
    stages : ``{"ran", "skipped", "checks"}`` fragments.  parameters : the parameters used.
    defect_mask : uint8 per pixel (0 good, 1 hot, 2 dead) or None.  defects : one record per defect
        (row, column, channel, kind, value_dn — DN/s on the rate map, DN on the dark or flat — z).
    """

    summary: dict[str, Estimate]
    channels: dict[str, dict[str, Estimate]]
    inputs: dict
    stages: dict
    parameters: dict
    defect_mask: np.ndarray | None = None
    defects: list[dict] = field(default_factory=list)
    prnu_maps: dict | None = None  # block maps of the flat's response for the report (ptc.estimate.pixel_maps.prnu_maps)
    findings: list[dict] = field(default_factory=list)  # camera-raw findings of the sets (inputs.findings)


# ---------------------------------------------------------------------------------------------
# Grouping and reduction.

def temperature_clusters(temperatures: list[float | None], spread_c: float) -> list[list[int]]:
    """Indices grouped so each group's temperatures span at most ``spread_c`` °C (unknown: one group)."""
    known = sorted((t, i) for i, t in enumerate(temperatures) if t is not None)
    clusters: list[list[int]] = []
    start = None
    for t, i in known:
        if start is None or t - start > spread_c:
            clusters.append([])
            start = t
        clusters[-1].append(i)
    unknown = [i for i, t in enumerate(temperatures) if t is None]
    return clusters + ([unknown] if unknown else [])


def group_set(kind: str, infos: list[FrameInfo], open_frames: Callable[[list[str]], Iterable[np.ndarray]],
              spread_c: float) -> list[FrameGroup]:
    """Split one set's frames by settings (:func:`ptc.accumulate.group.group_infos`) and then by temperature."""
    groups = []
    for settings in group_infos(infos):
        members = settings.infos
        for cluster in temperature_clusters([i.temperature_c for i in members], spread_c):
            chosen = tuple(members[i] for i in cluster)
            paths = [i.path for i in chosen]
            groups.append(FrameGroup(kind, chosen, lambda paths=paths: open_frames(paths)))
    return groups


def check_shared_settings(groups: list[FrameGroup], burst: FitResult | None = None) -> None:
    """InputError unless every group (and the burst) shares camera, size, CFA pattern and ISO."""
    keys = {tuple(getattr(g.infos[0], f) for f in SHARED_FIELDS): g for g in groups}
    if burst is not None:
        keys.setdefault(tuple(burst.inputs.get(f) for f in SHARED_FIELDS), None)
    if len(keys) > 1:
        listing = "; ".join(f"{g.label if g else 'the burst'}: {', '.join(map(str, key))}" for key, g in keys.items())
        raise InputError(None, f"dark/flat/bias sets must share camera, size, CFA and ISO with each other and "
                               f"the burst: {listing}")


def reduce_group(group: FrameGroup) -> Reduced:
    """Stream a group's frames into its statistics, images kept as float32; InputError for < 2 frames."""
    if len(group.infos) < 2:
        raise InputError(group.infos[0].path, f"only 1 frame in {group.label}: each exposure group needs at "
                                              f"least 2 frames for a temporal variance")
    stats = step_statistics(group.frames(), keep_images=True, row_period=group.infos[0].period[1])
    return Reduced(group, replace(stats, mean_image=stats.mean_image.astype(np.float32),
                                  variance_image=stats.variance_image.astype(np.float32)))


# ---------------------------------------------------------------------------------------------
# Pixel bookkeeping per CFA channel.

def channel_slices(info: FrameInfo) -> list[list[tuple[slice, slice]]]:
    """For each channel, the slices of its CFA planes (one per tile position)."""
    rows, cols = info.period
    return [[np.s_[r::rows, c::cols] for r, c in positions] for positions in channel_positions(info)]


def channel_means(image: np.ndarray, keep: np.ndarray, slices) -> tuple[np.ndarray, np.ndarray]:
    """Per channel, the mean of ``image`` over the kept pixels and their number."""
    sums = np.array([sum(float(image[s][keep[s]].sum(dtype=np.float64)) for s in ch) for ch in slices])
    counts = np.array([sum(int(np.count_nonzero(keep[s])) for s in ch) for ch in slices])
    return sums / np.maximum(counts, 1), counts


def pooled_variance(reduced: Reduced, keep: np.ndarray, slices) -> tuple[np.ndarray, np.ndarray]:
    """Per channel, the drift-free temporal variance (DN²) averaged over kept pixels, and their number."""
    variance, counts = channel_means(reduced.stats.variance_image, keep, slices)
    return variance - reduced.stats.drift_variance_dn2, counts


def overall(values: np.ndarray, counts: np.ndarray) -> float:
    """The pixel-weighted mean of per-channel values."""
    return float(np.sum(values * counts) / np.sum(counts))


def masked_blocks(image: np.ndarray, variance: np.ndarray, keep: np.ndarray, side: int,
                  reference: float) -> np.ndarray:
    """Block moments (:func:`ptc.characterize.series.block_moments`) of the kept pixels of one plane, ``image`` taken
    relative to ``reference`` (float64, so the spatial variance does not cancel away)."""
    moments = block_moments(np.where(keep, image.astype(np.float64) - reference, 0.0),
                            np.where(keep, variance.astype(np.float64), 0.0), side)
    moments[:, 0] = block_moments(keep.astype(np.float64), np.zeros(keep.shape), side)[:, 1]
    return moments


def highpass(plane: np.ndarray, keep: np.ndarray, side: int) -> np.ndarray:
    """``plane`` minus its box-filtered (``side`` px) version over the kept pixels (normalized)."""
    from scipy.ndimage import uniform_filter

    weight = uniform_filter(keep.astype(np.float64), side, mode="reflect")
    smooth = uniform_filter(np.where(keep, plane, 0.0), side, mode="reflect")
    return plane - smooth / np.maximum(weight, 1e-12)


# ---------------------------------------------------------------------------------------------
# Defects.

def channel_map(info: FrameInfo, shape: tuple[int, int]) -> np.ndarray:
    """The channel index of every pixel."""
    rows, cols = info.period
    layout = np.asarray(info.cfa_channels, dtype=np.uint8)
    return layout[np.arange(shape[0])[:, None] % rows, np.arange(shape[1])[None, :] % cols]


def defect_parameters(params: CalsetParameters) -> DefectParameters:
    """The :mod:`ptc.estimate.defects` parameters of the sets' analysis."""
    return DefectParameters(params.false_alarm, params.defect_tail_fit_z, params.defect_tail_refit_z)


def hot_pixels(darks: list[Reduced], bias: Reduced | None, info: FrameInfo,
               params: CalsetParameters) -> tuple[Defects, np.ndarray, str]:
    """Hot pixels (mask values 1) of the dark-rate map (DN/s) per CFA colour; the map; what it is."""
    by_exposure = sorted(darks, key=lambda r: r.group.exposure_s)
    short, long = by_exposure[0], by_exposure[-1]
    if long.group.exposure_s > short.group.exposure_s:
        rate = (long.stats.mean_image - short.stats.mean_image) / (long.group.exposure_s - short.group.exposure_s)
        source = f"dark-current rate map (DN/s): ({long.group.label} − {short.group.label}) / Δt"
    else:
        rate = long.stats.mean_image - (bias.stats.mean_image if bias else 0.0)
        source = f"dark level (DN) of {long.group.label}" + (f" − {bias.group.label}" if bias else "")
    defects = find_defects(rate, info, defect_parameters(params))
    defects.mask[defects.mask != HOT] = GOOD
    return defects, rate, source


def dead_pixels(signal: np.ndarray, info: FrameInfo, params: CalsetParameters) -> Defects:
    """Dead pixels (mask values 2) of a dark-subtracted flat (DN): below the false-alarm threshold and
    below ``dead_response_fraction`` of their channel's median response."""
    defects = find_defects(signal, info, defect_parameters(params))
    centre = np.array([lv.centre_dn for lv in defects.levels])[channel_map(info, signal.shape)]
    dead = (defects.mask == DEAD) & ~(signal >= params.dead_response_fraction * centre)
    defects.mask[:] = np.where(dead, DEAD, GOOD)
    return defects


# ---------------------------------------------------------------------------------------------
# Figures.

def count_estimate(key: str, count: int, false_alarm: float) -> Estimate:
    """A defect count; its standard error is the Poisson spread of the expected chance hits, √false_alarm."""
    return estimate(key, count, math.sqrt(false_alarm))


def with_gain(key: str, value_dn: float, stderr_dn: float, gain: Estimate, flags: list[str]) -> Estimate:
    """``value_dn · K`` with the errors of both propagated."""
    value, se = propagate(lambda v, k: v * k, np.array([value_dn, gain.value]),
                          np.diag([stderr_dn ** 2, gain.stderr ** 2]))
    return estimate(key, value, se, flags)


def read_noise(variance_dn2: float, variance_se: float, gain: Estimate, flags: list[str],
               quantization_dn2: float) -> dict[str, Estimate]:
    """Read noise √(σ² − q) in DN and e- from a temporal variance (DN²) and its error, q the frames' own
    quantization variance (DN²)."""
    dn = noise_without_quantization_dn(variance_dn2, quantization_dn2)
    flags = flags + (["quantization_limited"] if dn < QUANTIZATION_LIMIT_DN else [])
    se = variance_se / (2.0 * dn) if dn > 0 else math.nan
    return {"dark_read_noise_dn": estimate("dark_read_noise_dn", dn, se, flags),
            "dark_read_noise_e": with_gain("dark_read_noise_e", dn, se, gain, list(flags))}


def zero_exposure_variance(points: list[Reduced], keep: np.ndarray, slices, misfit_sigma: float):
    """Per channel and overall: temporal variance at zero exposure (DN²) and its error, from the groups'
    pooled variances (a weighted line in exposure, or their weighted mean at one exposure)."""
    exposure = np.array([r.group.exposure_s for r in points])
    frames = np.array([r.stats.n_frames for r in points])
    per_group = [pooled_variance(r, keep, slices) for r in points]
    variances = np.array([v for v, _ in per_group])
    counts = per_group[0][1]
    channels = [dark_variance_at_zero(exposure, variances[:, c], frames, np.full(len(points), counts[c]),
                                      misfit_sigma)[:2] for c in range(len(counts))]
    total = dark_variance_at_zero(exposure, variances @ counts / counts.sum(), frames,
                                  np.full(len(points), counts.sum()), misfit_sigma)[:2]
    return channels, total


def variance_slope_dark_current(darks: list[Reduced], keep: np.ndarray, slices, gain: Estimate,
                                misfit_sigma: float) -> Estimate:
    """Dark current (e-/s) from the slope of the temporal variance against exposure: shot noise of the
    dark charge, var = q/K², so q̇ = slope · K²."""
    exposure = np.array([r.group.exposure_s for r in darks])
    variance = np.array([overall(*pooled_variance(r, keep, slices)) for r in darks])
    n = int(np.count_nonzero(keep))
    var_y = np.array([point_variance(np.zeros(1), n, r.stats.n_frames, 0.0, v)[0] for r, v in zip(darks, variance)])
    theta, cov, chi2 = weighted_line(exposure, variance, var_y)
    cov = cov * misfit_scale(chi2, len(darks) - 2, misfit_sigma)
    value, se = propagate(lambda s, k: s * k * k, np.array([theta[0], gain.value]),
                          np.diag([cov[0, 0], gain.stderr ** 2]))
    return estimate("dark_current_e_per_s", value, se)


def mean_slope_dark_current(darks: list[Reduced], keep: np.ndarray, slices, gain: Estimate,
                            misfit_sigma: float) -> Estimate:
    """Dark current (e-/s): weighted slope of the good pixels' mean dark signal against exposure, × K."""
    means = [channel_means(r.stats.mean_image, keep, slices) for r in darks]
    variances = [pooled_variance(r, keep, slices) for r in darks]
    n = int(np.count_nonzero(keep))
    return _dark_current(np.array([r.group.exposure_s for r in darks]), np.array([overall(*m) for m in means]),
                         np.array([overall(*v) / r.stats.n_frames / n for v, r in zip(variances, darks)]),
                         gain, misfit_sigma)


def level_dark_current(darks: list[Reduced], bias: Reduced | None, keep: np.ndarray, slices, info: FrameInfo,
                       gain: Estimate) -> Estimate:
    """Dark current (e-/s) from darks of one exposure t: (good pixels' mean dark − the bias's mean) / t × K,
    flagged ``above_bias``; without a bias the metadata black level is subtracted (``above_metadata_black``).
    Error: the temporal noise of both means, and K's. The bias's mean is taken as the black level at
    every temperature (a black level that moves with temperature moves this figure)."""
    dark = max(darks, key=lambda r: r.stats.n_frames)
    n = int(np.count_nonzero(keep))
    level = overall(*channel_means(dark.stats.mean_image, keep, slices))
    noise_var = overall(*pooled_variance(dark, keep, slices)) / dark.stats.n_frames / n
    if bias is None:
        black, flags = overall(*channel_means(info.black_frame(), keep, slices)), ["above_metadata_black"]
    else:
        black, flags = overall(*channel_means(bias.stats.mean_image, keep, slices)), ["above_bias"]
        noise_var += overall(*pooled_variance(bias, keep, slices)) / bias.stats.n_frames / n
    t = dark.group.exposure_s
    return with_gain("dark_current_e_per_s", (level - black) / t, math.sqrt(noise_var) / t, gain, flags)


def doubling_temperature(temperatures: np.ndarray, currents: list[Estimate], misfit_sigma: float) -> Estimate:
    """°C per doubling of the dark current: ln 2 / slope of a weighted line of ln(current) vs temperature."""
    value = np.array([c.value for c in currents])
    var = (np.array([c.stderr for c in currents]) / value) ** 2
    theta, cov, chi2 = weighted_line(temperatures, np.log(value), var)
    cov = cov * misfit_scale(chi2, len(value) - 2, misfit_sigma)
    slope, slope_se = float(theta[0]), math.sqrt(cov[0, 0])
    return estimate("dark_current_doubling_c", math.log(2.0) / slope, math.log(2.0) * slope_se / slope ** 2)


def z_check(name: str, mine: Estimate, other: Estimate, limit: float) -> dict:
    """A cross-check record: both values, the z-score of their difference and whether |z| ≤ ``limit``."""
    z = (mine.value - other.value) / math.hypot(mine.stderr, other.stderr)
    return {"check": name, "value": mine.value, "stderr": mine.stderr, "other": other.value,
            "other_stderr": other.stderr, "z": z, "agrees": bool(abs(z) <= limit)}


def spatial_figure(blocks: list[np.ndarray], statistic: Callable[..., np.ndarray],
                   params: SeriesParameters) -> tuple[float, float]:
    """A spatial variance ``statistic`` of paired block moments and its block-bootstrap standard error."""
    value = float(statistic(*(m[None] for m in blocks))[0])
    spread = float(np.std(block_bootstrap(blocks, statistic, params.bootstrap_replicates, params.seed), ddof=1))
    return value, spread


def nonuniformity_estimates(key: str, per_channel: list[tuple[float, float, int]], names: tuple[str, ...],
                            scale: float, params: SeriesParameters) -> tuple[dict[str, Estimate], Estimate]:
    """Per-channel and combined root of spatial variances (value, bootstrap error, pixels) × ``scale``.

    Combined: the channels' variances averaged with weights n − 1 (each channel about its own mean, so
    black-level or colour differences between channels do not count), errors taken independent."""
    out = {name: _root_or_limit(key, v, se, scale, params.limit_sigma) for name, (v, se, _) in zip(names, per_channel)}
    w = np.array([n - 1.0 for _, _, n in per_channel])
    v = np.array([v for v, _, _ in per_channel])
    se = np.array([s for _, s, _ in per_channel])
    combined = _root_or_limit(key, float(w @ v / w.sum()), float(np.sqrt(w ** 2 @ se ** 2) / w.sum()), scale,
                              params.limit_sigma)
    return out, combined


def dsnu(dark: Reduced, keep: np.ndarray, slices, info: FrameInfo, gain: Estimate,
         params: SeriesParameters) -> tuple[dict[str, Estimate], Estimate]:
    """DSNU (e-) of the averaged dark stack per channel and combined, bootstrap errors, K's error added."""
    n_frames = dark.stats.n_frames
    per_channel = []
    for ch in slices:
        side = bootstrap_block_side(dark.stats.mean_image[ch[0]].shape, params.block_pixels)
        reference = float(np.median(dark.stats.mean_image[ch[0]]))
        blocks = np.concatenate([masked_blocks(dark.stats.mean_image[s], dark.stats.variance_image[s], keep[s],
                                               side, reference) for s in ch])
        value, spread = spatial_figure([blocks], lambda d: spatial_variance(d, n_frames), params)
        per_channel.append((value, spread, int(blocks[:, 0].sum())))
    channels, combined = nonuniformity_estimates("dsnu_e", per_channel, info.channel_names, gain.value, params)
    add_gain_error([*channels.values(), combined], gain)
    return channels, combined


def channel_splits(image: np.ndarray, temporal: np.ndarray, n_frames: int, keep: np.ndarray, slices,
                   relative: bool) -> tuple[list[VarianceSplit], VarianceSplit]:
    """Row/column/pixel splits (:func:`ptc.estimate.nonuniformity.split_variance`) of an averaged image per channel
    (its CFA planes pooled) and of the whole frame with each channel taken about its own mean — relative to
    it (``relative``, for PRNU) or in DN (DSNU), so black-level and colour differences do not count and the
    rows shared by the channels are counted once. ``temporal``: per-pixel temporal variance of the average."""
    means, _ = channel_means(image, keep, slices)
    factors = 1.0 / means if relative else np.ones(len(slices))
    per_channel = [pooled([split_variance(image[s], temporal[s], n_frames, keep[s]) for s in ch]).scaled(f)
                   for ch, f in zip(slices, factors)]
    centred, scaled_temporal = np.empty(image.shape), np.empty(image.shape)
    for ch, mean, f in zip(slices, means, factors):
        for s in ch:
            centred[s] = (image[s] - mean) * f
            scaled_temporal[s] = temporal[s] * f * f
    return per_channel, split_variance(centred, scaled_temporal, n_frames, keep)


def split_figures(keys: tuple[str, ...], per_channel: list[VarianceSplit], whole: VarianceSplit,
                  names: tuple[str, ...], scale: float, limit_sigma: float) -> dict[str, tuple[Estimate, dict]]:
    """For each part's key: the whole frame's estimate and the channels' (``scale·sqrt(variance)``)."""
    channels = [split_estimates(keys, split, scale, limit_sigma) for split in per_channel]
    combined = split_estimates(keys, whole, scale, limit_sigma)
    return {key: (combined[key], {name: c[key] for name, c in zip(names, channels)}) for key in keys}


def dsnu_split(dark: Reduced, keep: np.ndarray, slices, info: FrameInfo, gain: Estimate,
               params: SeriesParameters) -> dict[str, tuple[Estimate, dict]]:
    """Row, column and pixel DSNU (e-) of the averaged dark stack, per channel and combined, + K's error."""
    stats = dark.stats
    figures = split_figures(DSNU_SPLIT_KEYS, *channel_splits(stats.mean_image, stats.variance_image / stats.n_frames,
                                                             stats.n_frames, keep, slices, relative=False),
                            info.channel_names, gain.value, params.limit_sigma)
    add_gain_error([e for combined, channels in figures.values() for e in (combined, *channels.values())], gain)
    return figures


def flat_signal(flat: Reduced, dark: Reduced | None, info: FrameInfo) -> tuple[np.ndarray, np.ndarray]:
    """The flat minus its dark, pixel by pixel (DN), and the temporal variance that difference's mean
    carries, expressed per flat frame (DN²: var_flat + var_dark·N_flat/N_dark). Without a dark the
    metadata black level is subtracted."""
    if dark is None:
        return flat.stats.mean_image - info.black_frame(), flat.stats.variance_image.astype(np.float64)
    ratio = flat.stats.n_frames / dark.stats.n_frames
    return (flat.stats.mean_image.astype(np.float64) - dark.stats.mean_image,
            flat.stats.variance_image + ratio * dark.stats.variance_image.astype(np.float64))


def prnu(signal: np.ndarray, variance: np.ndarray, n_frames: int, keep: np.ndarray, slices, info: FrameInfo,
         params: CalsetParameters) -> tuple[dict[str, Estimate], Estimate]:
    """PRNU (%) per channel and combined: spatial variance of the dark-subtracted averaged flat, temporal
    part removed, over its mean squared; with ``prnu_highpass_px`` the spatial part is taken of the flat
    minus its box-filtered version, divided by (1 − 1/w²), the share of white noise a w × w box leaves."""
    side_hp = params.prnu_highpass_px
    leave = 1.0 - 1.0 / side_hp ** 2 if side_hp else 1.0
    per_channel = []
    for ch in slices:
        side = bootstrap_block_side(signal[ch[0]].shape, params.series.block_pixels)
        reference = float(np.median(signal[ch[0]]))
        raw = np.concatenate([masked_blocks(signal[s], variance[s], keep[s], side, reference) for s in ch])
        filtered = raw if not side_hp else np.concatenate(
            [masked_blocks(highpass(signal[s], keep[s], side_hp), leave * variance[s], keep[s], side, 0.0)
             for s in ch])

        def relative_variance(r, f, reference=reference):
            mean = r[..., 1].sum(-1) / r[..., 0].sum(-1) + reference
            return spatial_variance(f, n_frames) / leave / mean ** 2

        value, spread = spatial_figure([raw, filtered], relative_variance, params.series)
        per_channel.append((value, spread, int(raw[:, 0].sum())))
    return nonuniformity_estimates("prnu_percent", per_channel, info.channel_names, 100.0, params.series)


# ---------------------------------------------------------------------------------------------
# The whole analysis.

class _Record:
    """Collects figures, per-channel figures, stages and the inputs fragment as the analysis runs."""

    def __init__(self, names: tuple[str, ...]):
        self.summary: dict[str, Estimate] = {}
        self.channels: dict[str, dict[str, Estimate]] = {name: {} for name in names}
        self.ran: list[str] = []
        self.skipped: list[dict] = []
        self.checks: list[dict] = []
        self.inputs: dict = {}
        self.prnu_maps: dict | None = None
        self.findings: list[dict] = []  # camera-raw findings (ptc.core.findings), JSON form

    def put(self, key: str, combined: Estimate, per_channel: dict[str, Estimate] | None = None) -> None:
        """Store a figure and, when given, its per-channel values."""
        self.summary[key] = combined
        for name, e in (per_channel or {}).items():
            self.channels[name][key] = e

    def skip(self, stage: str, reason: str) -> None:
        """Record a stage that did not run, and why."""
        self.skipped.append({"stage": stage, "reason": reason})


def describe_group(r: Reduced) -> dict:
    """One group in the inputs fragment."""
    g = r.group
    return {"kind": g.kind, "label": g.label, "files": [i.path for i in g.infos], "n_frames": r.stats.n_frames,
            "exposure_s": g.exposure_s, "temperature_c": g.temperature_c, "mean_dn": r.stats.mean_dn,
            "variance_dn2": r.stats.variance_dn2}


def main_cluster(darks: list[Reduced], spread_c: float) -> tuple[list[list[Reduced]], list[Reduced]]:
    """The darks split by temperature, and the cluster with most frames (where single figures come from)."""
    clusters = [[darks[i] for i in c]
                for c in temperature_clusters([r.group.temperature_c for r in darks], spread_c)]
    return clusters, max(clusters, key=lambda c: sum(r.stats.n_frames for r in c)) if clusters else []


def characterize_sets(darks: list[str], flats: list[str], bias: list[str], gain: Estimate,
                      overrides: Overrides = Overrides(), params: CalsetParameters = CalsetParameters(),
                      burst: FitResult | None = None) -> CalibrationSets:
    """Characterize dark, flat and bias files given with a burst (any of the three lists may be empty).

    Each list is grouped by exposure and temperature from the files' metadata. ``gain`` (e-/DN) is the
    burst's; ``burst`` (optional) is checked for shared settings and files and gives the photon-transfer
    read noise the darks are compared with. Raises InputError for unreadable files, mixed camera/size/CFA/
    ISO, a file given twice, or a group of one frame.
    """
    return characterize_sets_with(darks, flats, bias, gain, overrides, params, burst)


def characterize_sets_with(darks: list[str], flats: list[str], bias: list[str],
                           gain: Estimate | Callable[[list[Reduced], list[Reduced], list[Reduced]], Estimate],
                           overrides: Overrides = Overrides(), params: CalsetParameters = CalsetParameters(),
                           burst: FitResult | None = None) -> CalibrationSets:
    """As :func:`characterize_sets`; ``gain`` may also be a function of the reduced dark, flat and bias
    groups (a gain measured from the sets themselves, :mod:`ptc.characterize.twolevel`)."""
    from ptc.ingest.burst import read_burst

    sets = {"dark": [str(p) for p in darks], "flat": [str(p) for p in flats], "bias": [str(p) for p in bias]}
    check_distinct_files([p for files in sets.values() for p in files] + list(burst.inputs["files"] if burst else []))

    def open_frames(paths: list[str]) -> Iterable[np.ndarray]:
        return (frame.pixels for frame in read_burst(paths, overrides, params.threads))

    groups = {kind: group_set(kind, [read_info(p, overrides) for p in files], open_frames,
                              params.temperature_spread_c) for kind, files in sets.items()}
    return characterize_groups(groups["dark"], groups["flat"], groups["bias"], gain, params, burst)


def characterize_groups(darks: list[FrameGroup], flats: list[FrameGroup], bias: list[FrameGroup], gain,
                        params: CalsetParameters = CalsetParameters(),
                        burst: FitResult | None = None) -> CalibrationSets:
    """Characterize already grouped dark, flat and bias frames (e.g. the simulator's); see the module.

    ``gain``: an Estimate (e-/DN), or a function of the reduced dark, flat and bias groups giving one."""
    everything = darks + flats + bias
    if not everything:
        raise InputError(None, "no dark, flat or bias frames given")
    check_shared_settings(everything, burst)
    info = everything[0].infos[0]
    dark_r, flat_r, bias_r = ([reduce_group(g) for g in groups] for groups in (darks, flats, bias))
    if callable(gain):
        gain = gain(dark_r, flat_r, bias_r)
    record = _Record(info.channel_names)
    record.inputs["groups"] = [describe_group(r) for r in dark_r + flat_r + bias_r]
    band_stage(record, dark_r + flat_r + bias_r, params.bands)
    clusters, main = main_cluster(dark_r, params.temperature_spread_c)
    bias_one = max(bias_r, key=lambda r: r.stats.n_frames) if bias_r else None
    flat_one = max(flat_r, key=lambda r: r.stats.n_frames) if flat_r else None
    references = main + ([bias_one] if bias_one else [])
    flat_dark = min(references, key=lambda r: abs(r.group.exposure_s - flat_one.group.exposure_s)) \
        if references and flat_one else None
    mask = np.zeros((info.height, info.width), np.uint8)
    found = defect_stages(record, main, bias_one, flat_one, flat_dark, info, mask, params)
    keep = mask == GOOD
    slices = channel_slices(info)
    black_stage(record, bias_one, main, keep, slices)
    read_noise_stage(record, bias_one, main, keep, slices, gain, burst, params)
    dark_current_stages(record, clusters, main, bias_one, keep, slices, info, gain, params)
    dsnu_source = max(main, key=lambda r: r.group.exposure_s) if main else bias_one
    if dsnu_source is None:
        record.skip("dsnu", "no DSNU without darks or bias frames")
    else:
        channels, combined = dsnu(dsnu_source, keep, slices, info, gain, params.series)
        record.put("dsnu_e", combined, channels)
        for key, (combined, channels) in dsnu_split(dsnu_source, keep, slices, info, gain, params.series).items():
            record.put(key, combined, channels)
        record.ran.append("dsnu")
        record.inputs["dsnu_from"] = dsnu_source.group.label
    prnu_stage(record, flat_one, flat_dark, keep, slices, info, params)
    record.inputs["stderr_methods"] = stderr_methods(params.series)
    return CalibrationSets(record.summary, record.channels, record.inputs,
                           {"ran": record.ran, "skipped": record.skipped, "checks": record.checks},
                           asdict(params), mask if found else None, found, record.prnu_maps, findings=record.findings)


def defect_stages(record: _Record, main: list[Reduced], bias: Reduced | None, flat: Reduced | None,
                  flat_dark: Reduced | None, info: FrameInfo, mask: np.ndarray, params: CalsetParameters) -> list[dict]:
    """Hot pixels from the darks, dead pixels from the flat, written into ``mask``; the defect records."""
    records: list[dict] = []
    if main:
        hot, rate, source = hot_pixels(main, bias, info, params)
        mask[hot.mask == HOT] = HOT
        records += defect_table(hot, rate, info)
        record.put("hot_pixel_count", count_estimate("hot_pixel_count", hot.hot_count, params.false_alarm))
        record.inputs["hot_pixels_from"] = source
        record.inputs["defect_threshold_k"] = hot.levels[0].k
        record.inputs["hot_pixel_levels"] = [asdict(level) for level in hot.levels]
        record.ran.append("hot_pixels")
    else:
        record.skip("hot_pixels", "no hot pixels without dark frames")
    if flat:
        signal, _ = flat_signal(flat, flat_dark, info)
        dead = dead_pixels(signal, info, params)
        mask[dead.mask == DEAD] = DEAD
        records += defect_table(dead, signal, info)
        record.put("dead_pixel_count", count_estimate("dead_pixel_count", dead.dead_count, params.false_alarm))
        record.inputs["dead_pixel_levels"] = [asdict(level) for level in dead.levels]
        record.ran.append("dead_pixels")
    else:
        record.skip("dead_pixels", "no dead pixels without flats")
    return records


def black_stage(record: _Record, bias: Reduced | None, main: list[Reduced], keep: np.ndarray, slices) -> None:
    """Black level per channel from the bias, else the shortest darks (flagged so)."""
    source = bias or (min(main, key=lambda r: r.group.exposure_s) if main else None)
    if source is None:
        record.skip("black_level", "no bias or dark frames")
        return
    flags = ["from_bias"] if source is bias else ["from_shortest_darks"]
    means, counts = channel_means(source.stats.mean_image, keep, slices)
    variances, _ = pooled_variance(source, keep, slices)
    se = np.sqrt(variances / source.stats.n_frames / counts)
    names = list(record.channels)
    record.put("measured_black_level_dn",
               estimate("measured_black_level_dn", overall(means, counts),
                        math.sqrt(float(np.sum((se * counts) ** 2))) / counts.sum(), flags),
               {n: estimate("measured_black_level_dn", m, s, flags) for n, m, s in zip(names, means, se)})
    record.ran.append("black_level")
    record.inputs["black_level_from"] = source.group.label


def band_stage(record: _Record, groups: list[Reduced], params: RowColumnParameters) -> None:
    """The burst's per-frame row-band check (:func:`ptc.estimate.rowcol.row_bands_of`) on every group of 3
    or more frames: a ``frame_inconsistent`` finding per group whose frames disagree in a row band (the
    frames stay in: the finding names them)."""
    for r in groups:
        means = r.stats.row_means
        if means is None or r.stats.n_frames < 3:
            continue
        rows, cols = r.group.infos[0].period
        height = means.shape[1] // rows
        whole_rows = np.stack([means[:, y:height * rows:rows, c] for y in range(rows) for c in range(cols)], axis=1)
        bands = row_bands_of(whole_rows, (rows, cols), 1, [i.path for i in r.group.infos], params)
        finding = band_finding(bands, left_out=False, within=r.group.label,
                               kept="a set's frames are kept: remove the files named to leave them out")
        if finding is not None:
            record.findings.append(finding.to_dict())
    record.ran.append("frame_bands")


def read_noise_stage(record: _Record, bias: Reduced | None, main: list[Reduced], keep: np.ndarray, slices,
                     gain: Estimate, burst: FitResult | None, params: CalsetParameters) -> None:
    """Read noise from the bias, else the darks at zero exposure; the z-score against the burst."""
    points = [bias] if bias else main
    if not points:
        record.skip("dark_read_noise", "no bias or dark frames")
        return
    exposures = {r.group.exposure_s for r in points}
    flags = ["from_bias"] if bias else (["extrapolated_to_zero_exposure"] if len(exposures) > 1
                                        else ["from_shortest_darks", "includes_dark_shot_noise"])
    channels, total = zero_exposure_variance(points, keep, slices, params.series.fit.misfit_sigma)
    quantization_dn2 = max(r.stats.quantization_variance_dn2 for r in points)
    clipped = clipped_black(min(points, key=lambda r: r.group.exposure_s), keep, slices, quantization_dn2,
                            list(record.channels))
    if clipped is not None:
        channels, total, finding = clipped
        flags = flags + ["censored_model"]
        record.findings.append(finding.to_dict())
    figures = read_noise(*total, gain, flags, quantization_dn2)
    for key, combined in figures.items():
        record.put(key, combined, {n: read_noise(*c, gain, flags, quantization_dn2)[key]
                                   for n, c in zip(record.channels, channels)})
    record.ran.append("dark_read_noise")
    record.inputs["read_noise_from"] = [r.group.label for r in points]
    if burst is not None and "read_noise_dn" in burst.summary:
        check = z_check("dark_read_noise_vs_burst_intercept", figures["dark_read_noise_dn"],
                        burst.summary["read_noise_dn"], params.series.disagreement_sigma)
        record.checks.append(check)
        if not check["agrees"]:
            for e in figures.values():
                e.flags.append("disagrees_with_burst_intercept")


#: A channel whose mean lies within this many temporal σ of a black level of 0 reaches the clip at 0.
CLIPPED_BLACK_SIGMA = 3.0


def clipped_black(reduced: Reduced, keep: np.ndarray, slices, quantization_dn2: float, names: list[str]):
    """Read-noise variances of frames clipped at black, from a censored-normal model, or None.

    The frames are clipped when their black level is 0 (black subtracted in the camera) and a channel's
    mean comes within ``CLIPPED_BLACK_SIGMA`` temporal σ of it: the plain variance of max(round(X), 0)
    is then far below σ² (0.34 σ² at μ = 0). Per channel the mean of the pixel means and the mean
    variance are solved for the latent (μ, σ) (:func:`ptc.estimate.censored.latent_normal`, rounding
    steps of √(12 q)); σ² + q replaces the variance (so √(· − q) is σ) and its error is carried
    through d(σ²)/d(variance). Returns (channels, total, finding) in :func:`zero_exposure_variance`'s shape.
    """
    info = reduced.group.infos[0]
    if max(max(row) for row in info.black_level_dn) > 0.5:
        return None
    means, counts = channel_means(reduced.stats.mean_image, keep, slices)
    variances, _ = pooled_variance(reduced, keep, slices)
    if not np.any(means < CLIPPED_BLACK_SIGMA * np.sqrt(np.maximum(variances, quantization_dn2))):
        return None
    step = math.sqrt(12.0 * quantization_dn2) if quantization_dn2 > 0 else 1.0
    n = int(np.count_nonzero(keep)) / max(len(means), 1)
    channels, evidence = [], {"channels": names, "mean_dn": [], "latent_sigma_dn": [], "clipped_share": []}
    for mean, variance in zip(means, variances):
        mu, sigma, share = latent_normal(float(mean), float(variance), 0.0, step)
        se = float(point_variance(np.zeros(1), n, reduced.stats.n_frames, 0.0, float(variance))[0]) ** 0.5
        slope = latent_variance_slope(float(mean), float(variance), 0.0, step)
        channels.append((sigma * sigma + quantization_dn2, abs(slope) * se))
        evidence["mean_dn"].append(float(mean))
        evidence["latent_sigma_dn"].append(sigma)
        evidence["clipped_share"].append(share)
    weights = counts / counts.sum()
    total = (float(np.sum(weights * [v for v, _ in channels])),
             float(math.sqrt(np.sum((weights * [e for _, e in channels]) ** 2))))
    finding = Finding("black_clipped", f"{reduced.group.label}: black level 0 with the channels' means "
                                       f"{', '.join(f'{m:.2f}' for m in evidence['mean_dn'])} DN, "
                                       f"{100 * max(evidence['clipped_share']):.3g} % of the values at 0: read noise "
                                       f"from a censored-normal model", evidence)
    return channels, total, finding


def dark_current_stages(record: _Record, clusters: list[list[Reduced]], main: list[Reduced], bias: Reduced | None,
                        keep: np.ndarray, slices, info: FrameInfo, gain: Estimate, params: CalsetParameters) -> None:
    """Dark current per temperature (the main one's slope in the summary), its variance cross-check, the
    temperature of the darks and the doubling temperature — from the slope where a temperature has ≥ 2
    exposure times, else from its one exposure's level above the bias (:func:`level_dark_current`)."""
    misfit = params.series.fit.misfit_sigma
    if not main:
        record.skip("dark_current", "no dark frames given")
        return
    measured, levels = [], []
    for cluster in clusters:
        if len({r.group.exposure_s for r in cluster}) > 1:
            measured.append((cluster, mean_slope_dark_current(cluster, keep, slices, gain, misfit)))
        elif cluster[0].group.exposure_s > 0:
            levels.append((cluster, level_dark_current(cluster, bias, keep, slices, info, gain)))
    record.inputs["dark_current"] = [{"temperature_c": temperature(c), "exposures_s": sorted({r.group.exposure_s for r in c}),
                                      "method": method, **current.to_dict()}
                                     for method, found in (("slope", measured), ("one_exposure", levels))
                                     for c, current in found]
    temperatures = [r.group.temperature_c for r in main if r.group.temperature_c is not None]
    if temperatures:
        record.put("dark_temperature_c", estimate("dark_temperature_c", float(np.mean(temperatures)),
                                                  float(np.std(temperatures)) / math.sqrt(len(temperatures))))
    main_current = next((current for c, current in measured if c is main), None)
    if main_current is None:
        record.skip("dark_current", "no dark-current slope with one exposure time")
    else:
        in_dn = mean_slope_dark_current(main, keep, slices, Estimate(1.0, 0.0, "e-/DN"), misfit)
        dn_current = estimate("dark_current_dn_per_s", in_dn.value, in_dn.stderr)
        variance_dn = variance_slope_dark_current(main, keep, slices, Estimate(1.0, 0.0, "e-/DN"), misfit)
        clamped = clamped_series(in_dn, variance_dn, params.series.disagreement_sigma)
        if clamped is not None:
            record.findings.append(clamped.to_dict())
            for e in (main_current, dn_current):
                e.value, e.stderr = math.nan, math.nan
                e.flags.append("withheld_black_clamped")
        record.put("dark_current_e_per_s", main_current)
        record.put("dark_current_dn_per_s", dn_current)
        record.ran.append("dark_current")
        record.checks.append(z_check("dark_current_mean_vs_variance_slope", main_current,
                                     variance_slope_dark_current(main, keep, slices, gain, misfit),
                                     params.series.disagreement_sigma))
    warm = [(temperature(c), current) for c, current in measured + levels
            if temperature(c) is not None and current.value > 0]
    if len(warm) < 2:
        reason = ("no temperature in the darks' metadata" if not temperatures else
                  "dark current measured at fewer than 2 temperatures")
        record.skip("dark_current_doubling", reason)
        return
    record.put("dark_current_doubling_c", doubling_temperature(np.array([t for t, _ in warm]), [c for _, c in warm],
                                                               misfit))
    record.ran.append("dark_current_doubling")


def clamped_series(mean_slope: Estimate, variance_slope: Estimate, sigma: float) -> Finding | None:
    """``black_clamped`` when over the dark series the mean falls (slope below −``sigma`` errors, DN/s)
    while the variance rises (above +``sigma`` errors, DN²/s): dark current only adds to both, so the
    camera re-centres black and the means are not signal."""
    if not (mean_slope.value < -sigma * mean_slope.stderr and variance_slope.value > sigma * variance_slope.stderr):
        return None
    return Finding("black_clamped", f"over the darks the mean falls ({mean_slope.value:.3g} ± {mean_slope.stderr:.2g} DN/s) "
                                    f"while the variance rises ({variance_slope.value:.3g} ± {variance_slope.stderr:.2g} "
                                    f"DN²/s): the camera clamps black; no dark current from the means",
                   {"mean_slope_dn_per_s": mean_slope.value, "mean_slope_stderr": mean_slope.stderr,
                    "variance_slope_dn2_per_s": variance_slope.value, "variance_slope_stderr": variance_slope.stderr})


def temperature(cluster: list[Reduced]) -> float | None:
    """Mean temperature of a cluster of groups, °C, or None."""
    known = [r.group.temperature_c for r in cluster if r.group.temperature_c is not None]
    return float(np.mean(known)) if known else None


def prnu_stage(record: _Record, flat: Reduced | None, dark: Reduced | None, keep: np.ndarray, slices,
               info: FrameInfo, params: CalsetParameters) -> None:
    """PRNU from the flat with most frames, its nearest dark (or bias, or the metadata black) subtracted."""
    if flat is None:
        record.skip("prnu", "no PRNU without flats")
        return
    signal, variance = flat_signal(flat, dark, info)
    dark_flags = (["black_level_from_metadata"] if dark is None else
                  ["dark_exposure_differs"] if dark.group.exposure_s != flat.group.exposure_s else [])
    n = flat.stats.n_frames
    figures = {"prnu_percent": prnu(signal, variance, n, keep, slices, info, params)[::-1]}
    figures.update(split_figures(PRNU_SPLIT_KEYS, *channel_splits(signal, variance / n, n, keep, slices, relative=True),
                                 info.channel_names, 100.0, params.series.limit_sigma))
    for key, (combined, channels) in figures.items():
        highpass = params.prnu_highpass_px if key == "prnu_percent" else None  # the parts are never high-passed
        for e in (*channels.values(), combined):
            e.flags.extend([f"highpass_{highpass}px" if highpass else "no_highpass", *dark_flags])
        record.put(key, combined, channels)
    record.ran.append("prnu")
    record.inputs["prnu_from"] = {"flat": flat.group.label, "dark": dark.group.label if dark else "metadata black level",
                                  "highpass_px": params.prnu_highpass_px}
    record.prnu_maps = prnu_maps(signal, info.cfa_channels, noise_variance_dn2=variance / flat.stats.n_frames)


def stderr_methods(params: SeriesParameters) -> dict[str, str]:
    """How each figure's standard error was made."""
    bootstrap = f"block bootstrap ({params.block_pixels} px blocks, {params.bootstrap_replicates} replicates) + K"
    return {"dark_current_e_per_s": "analytic: weighted line, temporal noise, misfit-scaled, + K",
            "dark_current_doubling_c": "analytic: weighted line of ln(dark current) vs temperature",
            "dark_read_noise_dn": "analytic: Var(s²) = 2σ⁴/(N−1) per pixel", "dark_read_noise_e": "analytic + K",
            "measured_black_level_dn": "analytic: temporal noise of the mean", "dsnu_e": bootstrap,
            "prnu_percent": bootstrap.removesuffix(" + K"),
            "hot_pixel_count": "√(expected false alarms)", "dead_pixel_count": "√(expected false alarms)",
            **{key: "analytic: sample-variance errors of the row means, column means and residuals (kurtosis)"
                    + (" + K" if key in DSNU_SPLIT_KEYS else "") for key in DSNU_SPLIT_KEYS + PRNU_SPLIT_KEYS}}


def merge_into(result: FitResult, sets: CalibrationSets) -> FitResult:
    """Merge the sets' figures, per-channel figures, inputs, parameters and stages into a burst result.

    The burst's placeholder "skipped" entries for stages the sets ran or skipped are replaced."""
    result.summary.update(sets.summary)
    for channel in result.channels:
        channel.estimates.update(sets.channels.get(channel.name, {}))
    result.inputs["calibration_sets"] = sets.inputs
    result.inputs.setdefault("findings", []).extend(sets.findings)
    result.parameters["calibration_sets"] = sets.parameters
    mine = set(sets.stages["ran"]) | {s["stage"] for s in sets.stages["skipped"]}
    result.stages["ran"] = result.stages["ran"] + sets.stages["ran"]
    result.stages["skipped"] = [s for s in result.stages["skipped"] if s["stage"] not in mine] + sets.stages["skipped"]
    result.stages["checks"] = result.stages.get("checks", []) + sets.stages["checks"]
    return result
