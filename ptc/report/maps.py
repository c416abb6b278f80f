"""Figures from per-pixel data, which the ``ptc.fit/1`` JSON does not hold: mean, temporal variance and
SNR over the scene; a few pixels' values across the frames with a fitted Gaussian; hot and dead pixels;
the PRNU of a flat field over the sensor.

The caller keeps the arrays beside the result (never in the JSON): :func:`maps_from_burst` reduces a
burst's per-pixel moments to small block-mean maps of one CFA channel; a :class:`PixelSampler` records
a few pixels' raw values while the frames stream by (the accumulators keep only sums); the defect mask
and the flat-field map come from the dark/flat sets. :func:`render_pixel_plots` draws whatever a
:class:`PixelData` holds and says why it skipped the rest. Figures are built without pyplot and encoded
by :func:`ptc.report.plots.figure_bytes` (same input, same bytes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from ptc.accumulate import BurstStatistics
from ptc.cfa import channel_positions
from ptc.defects import DEAD, HOT
from ptc.ingest.frame import Frame, FrameInfo
from ptc.report.plots import DN, MODEL_COLOUR, _new_figure, channel_colour, figure_bytes

#: Channels a scene map prefers, in order (a green one: the most pixels and the best SNR of a Bayer sensor).
PREFERRED_CHANNELS = ("Gr", "G", "Gb", "mono")
MAP_FIGURE_SIZE_IN = (12.0, 4.2)
SQUARE_FIGURE_SIZE_IN = (9.0, 6.0)
#: Colour limits of a map: these percentiles of its values, so a few hot pixels do not wash it out.
COLOUR_PERCENTILES = (0.5, 99.5)
#: Single-pixel samples: how many pixels, the quantiles of the first frame's signal they are picked at,
#: and the fraction of the range above black below which (and above which) none is picked.
DEFAULT_SAMPLED_PIXELS = 6
SAMPLE_QUANTILES = (0.1, 0.9)
SAMPLE_RANGE_FRACTION = (0.02, 0.9)
#: Pixels whose temporal mean lies above this fraction of the range above black, or within this many
#: of their σ of it, are clipped in some frames: their variance shrinks, so the variance and SNR maps
#: leave them out (drawn grey).
CLIP_FRACTION = 0.98
CLIP_SIGMA = 4.0
MISSING_COLOUR = "#d9d9d9"
#: A PRNU block holds at least this many pixels on a side (its local spread needs pixels).
MIN_PRNU_BLOCK_PX = 8
HOT_COLOUR, DEAD_COLOUR = "#ff7f0e", "#000000"


# ---------------------------------------------------------------------------------------------
# Block reduction.

def block_factor(shape: tuple[int, int], max_side_px: int, minimum: int = 1) -> int:
    """The block side (pixels of ``shape``) that brings the longer side to at most ``max_side_px``."""
    return max(minimum, math.ceil(max(shape) / max(max_side_px, 1)))


def blocks(image: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """``image`` as (block row, row in block, block column, column in block); edge pixels that do not
    fill a whole block are left out."""
    h, w = (image.shape[0] // rows) * rows, (image.shape[1] // cols) * cols
    return image[:h, :w].reshape(h // rows, rows, w // cols, cols)


def block_mean(image: np.ndarray, rows: int, cols: int | None = None) -> np.ndarray:
    """Mean of each ``rows`` × ``cols`` block of ``image`` (NaN pixels ignored; NaN for an all-NaN block)."""
    view = blocks(np.asarray(image, dtype=np.float64), rows, cols or rows)
    finite = np.isfinite(view)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(finite, view, 0.0).sum(axis=(1, 3)) / finite.sum(axis=(1, 3))


# ---------------------------------------------------------------------------------------------
# Maps of a burst.

def map_channel(info: FrameInfo, channel: str | None = None) -> int:
    """Index of the channel a map shows: ``channel`` by name, else the first of PREFERRED_CHANNELS present,
    else the first channel. Raises ValueError for a name the sensor does not have."""
    names = list(info.channel_names)
    if channel is not None:
        if channel not in names:
            raise ValueError(f"no channel {channel!r} (the sensor has {', '.join(names)})")
        return names.index(channel)
    return next((names.index(n) for n in PREFERRED_CHANNELS if n in names), 0)


def maps_from_burst(burst: BurstStatistics, max_side_px: int = 512, channel: str | None = None) -> dict[str, np.ndarray]:
    """Downsampled maps of one CFA channel of a burst (a green one unless ``channel`` names another).

    The channel's CFA planes (black subtracted) are averaged, then reduced to block means so the longer
    side has at most ``max_side_px`` blocks. Keys: ``mean_dn`` (temporal mean above black, DN),
    ``variance_dn2`` (temporal variance, DN²), ``snr`` (mean / √variance of each block, ratio),
    ``block_px`` (rows, columns of sensor pixels per map pixel) and ``channel`` (its name, 0-d str).
    A block with a pixel near clipping (:func:`unclipped`) is NaN in the variance and SNR maps.
    """
    info = burst.info
    index = map_channel(info, channel)
    rows, cols = info.period
    means, variances = [], []
    for r, c in channel_positions(info)[index]:
        part, black = burst.moments.subset(np.s_[r::rows, c::cols]), info.black_level_dn[r][c]
        means.append(part.mean() - black)
        # the clip level: the white level, or lower where the well fills first (the highest mean seen)
        clip_dn = min(info.white_level_dn - black, float(np.nanmax(means[-1])))
        variances.append(unclipped(means[-1], part.variance(), clip_dn))
    h, w = min(m.shape[0] for m in means), min(m.shape[1] for m in means)
    mean = np.mean([m[:h, :w] for m in means], axis=0)
    variance = np.mean([v[:h, :w] for v in variances], axis=0)
    factor = block_factor((h, w), max_side_px)
    mean_map = block_mean(mean, factor)
    clear = block_mean(np.isnan(variance), factor) == 0  # a block touching clipping is left out whole
    variance_map = np.where(clear, block_mean(variance, factor), np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        snr = np.where(variance_map > 0, mean_map / np.sqrt(variance_map), np.nan)
    return {"mean_dn": mean_map, "variance_dn2": variance_map, "snr": snr,
            "block_px": np.array([factor * rows, factor * cols]), "channel": np.array(info.channel_names[index])}


def unclipped(mean_dn: np.ndarray, variance_dn2: np.ndarray, range_dn: float) -> np.ndarray:
    """``variance_dn2`` where a pixel is clear of clipping (mean below CLIP_FRACTION of ``range_dn`` and
    CLIP_SIGMA of its σ below ``range_dn``, all DN above black), NaN elsewhere."""
    with np.errstate(invalid="ignore"):
        clear = (mean_dn < CLIP_FRACTION * range_dn) & (mean_dn + CLIP_SIGMA * np.sqrt(variance_dn2) < range_dn)
    return np.where(clear, variance_dn2, np.nan)


def colour_limits(values: np.ndarray) -> tuple[float, float]:
    """The COLOUR_PERCENTILES of the finite values (0, 1 when there are none; widened when equal)."""
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return 0.0, 1.0
    low, high = (float(v) for v in np.percentile(finite, COLOUR_PERCENTILES))
    return (low, high) if high > low else (low - 0.5, high + 0.5)


def _map_panel(fig: Figure, ax: Axes, image: np.ndarray, block_px: Sequence[int], cmap: str, label: str,
               title: str, limits: tuple[float, float] | None = None) -> None:
    """One map on sensor-pixel axes (origin top left) with its colour bar labelled ``label``."""
    extent = (0, image.shape[1] * block_px[1], image.shape[0] * block_px[0], 0)
    low, high = limits or colour_limits(image)
    palette = matplotlib.colormaps[cmap].with_extremes(bad=MISSING_COLOUR)
    shown = ax.imshow(image, cmap=palette, vmin=low, vmax=high, extent=extent, interpolation="nearest")
    fig.colorbar(shown, ax=ax, shrink=0.85).set_label(label)
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("Column (px)")
    ax.set_ylabel("Row (px)")


def scene_maps_figure(maps: dict[str, np.ndarray]) -> Figure:
    """Mean signal (DN), temporal variance (DN²) and SNR over the scene, side by side, for one CFA channel.

    Each map pixel is the block mean of the channel's per-pixel temporal mean and variance over the
    burst; SNR is mean / √variance of the block. Axes are sensor pixels; colour limits span the 0.5–99.5th
    percentiles, so a few hot pixels do not wash the maps out; grey blocks are clipped (no variance).
    """
    name, block = str(maps["channel"]), [int(b) for b in maps["block_px"]]
    fig = _new_figure(MAP_FIGURE_SIZE_IN)
    axes = fig.subplots(1, 3)
    panels = (("mean_dn", "viridis", f"Mean signal above black ({DN})", "Mean"),
              ("variance_dn2", "magma", f"Temporal variance ({DN}²)", "Temporal variance"),
              ("snr", "cividis", "SNR (mean / σ)", "SNR"))
    for ax, (key, cmap, label, title) in zip(axes, panels):
        _map_panel(fig, ax, maps[key], block, cmap, label, title)
    fig.suptitle(f"Scene maps — channel {name}, blocks of {block[0]} × {block[1]} px", fontsize=11,
                 color=channel_colour(name))
    return fig


# ---------------------------------------------------------------------------------------------
# Single-pixel samples.

def sample_positions(frame: Frame, n: int = DEFAULT_SAMPLED_PIXELS, channel: str | None = None) -> list[tuple[int, int]]:
    """``n`` pixels (row, column) of one channel (a green one by default) chosen on ``frame``: the pixels
    whose values lie nearest to ``n`` evenly spaced quantiles (SAMPLE_QUANTILES) of the channel's values
    within SAMPLE_RANGE_FRACTION of the range above black, so they span the scene's signal levels.
    Deterministic: the same frame gives the same pixels."""
    info = frame.info
    (r, c), rows, cols = channel_positions(info)[map_channel(info, channel)][0], *info.period
    plane = np.asarray(frame.pixels[r::rows, c::cols], dtype=np.float64)
    black = info.black_level_dn[r][c]
    low, high = (black + f * (info.white_level_dn - black) for f in SAMPLE_RANGE_FRACTION)
    flat = plane.reshape(-1)
    usable = np.nonzero(np.isfinite(flat) & (flat > low) & (flat < high))[0]
    if usable.size == 0:
        usable = np.nonzero(np.isfinite(flat))[0]
    ordered = usable[np.argsort(flat[usable], kind="stable")]
    picks = np.unique(np.round(np.linspace(*SAMPLE_QUANTILES, n) * (ordered.size - 1)).astype(int))
    return [(int(i // plane.shape[1]) * rows + r, int(i % plane.shape[1]) * cols + c) for i in ordered[picks]]


class PixelSampler:
    """Records the raw values (DN) of a few pixels in every frame it is given, while frames stream.

    ``PixelSampler(positions)`` samples the given (row, column) pixels; ``PixelSampler()`` picks
    :data:`DEFAULT_SAMPLED_PIXELS` on the first frame (:func:`sample_positions`). Pass ``sampler.add``
    as the pipeline's ``on_frame`` callback: it takes a :class:`Frame` (or a bare 2-D array once the
    positions are known) and keeps O(pixels × frames) numbers. Sensor positions are fixed, so the samples
    mean what they say for a static burst only.
    """

    def __init__(self, positions: Sequence[tuple[int, int]] | None = None, n: int = DEFAULT_SAMPLED_PIXELS,
                 channel: str | None = None):
        self.positions = None if positions is None else [(int(r), int(c)) for r, c in positions]
        self.n, self.channel = n, channel
        self.channels: list[str] | None = None
        self.black_dn: list[float] | None = None
        self._rows: list[np.ndarray] = []

    def add(self, frame: Frame | np.ndarray) -> None:
        """Record the sampled pixels of one frame (a Frame, or its pixels once positions are set)."""
        if isinstance(frame, Frame):
            if self.positions is None:
                self.positions = sample_positions(frame, self.n, self.channel)
            if self.channels is None:
                self._describe(frame.info)
            pixels = frame.pixels
        elif self.positions is None:
            raise ValueError("a PixelSampler without positions needs Frames (it picks the pixels on the first)")
        else:
            pixels = frame
        rows, cols = np.array(self.positions).T
        self._rows.append(np.asarray(pixels[rows, cols], dtype=np.float64))

    def _describe(self, info: FrameInfo) -> None:
        """Each sampled pixel's channel name and black level (DN), from its CFA tile position."""
        rows, cols = info.period
        self.channels = [info.channel_names[info.cfa_channels[r % rows][c % cols]] for r, c in self.positions]
        self.black_dn = [float(info.black_level_dn[r % rows][c % cols]) for r, c in self.positions]

    def values(self) -> np.ndarray:
        """The recorded values, shape (frames, pixels), in DN as read (black included)."""
        return np.array(self._rows, dtype=np.float64).reshape(len(self._rows), len(self.positions or []))


def gaussian_fit(values: np.ndarray) -> tuple[float, float]:
    """Maximum-likelihood normal fit of the finite values: (mean, standard deviation with ddof = 1)."""
    finite = values[np.isfinite(values)]
    return float(np.mean(finite)), float(np.std(finite, ddof=1))


def histogram_edges(values: np.ndarray, mu: float, sigma: float) -> np.ndarray:
    """Bin edges half-way between whole DN (raw values are integers) spanning the values and μ ± 3σ, in
    whole-DN steps wide enough for about 2√N bins (5 to 30) over the N values."""
    finite = values[np.isfinite(values)]
    spread = 3.0 * sigma if sigma > 0 else 0.0
    low, high = math.floor(min(np.min(finite), mu - spread)), math.ceil(max(np.max(finite), mu + spread))
    n_bins = min(30, max(5, math.ceil(2.0 * math.sqrt(finite.size))))
    step = max(1, math.ceil((high - low + 1) / n_bins))
    return np.arange(low - 0.5, high + step + 0.5, step, dtype=np.float64)


def pixel_histograms_figure(values: np.ndarray, positions: Sequence[tuple[int, int]],
                            channels: Sequence[str] | None = None, black_dn: Sequence[float] | None = None) -> Figure:
    """Single-pixel histograms: each sampled pixel's values across the frames (DN above black) with the
    fitted Gaussian (mean μ, standard deviation σ), one panel per pixel in its channel's colour.

    A pixel's temporal noise is the σ of its own values; with few frames the histogram is coarse and σ
    uncertain by about σ/√(2(N − 1)).
    """
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 2 or values.shape[0] < 2 or values.shape[1] != len(positions) or not positions:
        raise ValueError("pixel histograms need values of shape (frames ≥ 2, pixels) for the given positions")
    n = len(positions)
    ncols = min(3, n)
    fig = _new_figure(SQUARE_FIGURE_SIZE_IN)
    axes = np.atleast_1d(fig.subplots(math.ceil(n / ncols), ncols, squeeze=False)).reshape(-1)
    for i, ax in enumerate(axes):
        if i >= n:
            ax.set_axis_off()
            continue
        name = channels[i] if channels else "mono"
        _histogram_panel(ax, values[:, i] - (black_dn[i] if black_dn else 0.0), positions[i], name)
    fig.suptitle(f"Single-pixel values across {values.shape[0]} frames, with fitted Gaussians", fontsize=11)
    return fig


def _histogram_panel(ax: Axes, samples: np.ndarray, position: tuple[int, int], name: str) -> None:
    """One pixel's histogram (frames per bin) and its fitted Gaussian scaled to the counts."""
    colour = channel_colour(name)
    mu, sigma = gaussian_fit(samples)
    edges = histogram_edges(samples, mu, sigma)
    ax.hist(samples[np.isfinite(samples)], bins=edges, color=colour, alpha=0.55, edgecolor=colour)
    if sigma > 0:
        x = np.linspace(edges[0], edges[-1], 200)
        scale = np.count_nonzero(np.isfinite(samples)) * (edges[1] - edges[0])
        ax.plot(x, scale * np.exp(-0.5 * ((x - mu) / sigma) ** 2) / (sigma * math.sqrt(2 * math.pi)), "-",
                color=MODEL_COLOUR, lw=1.3)
    ax.set_title(f"{name} pixel (row {position[0]}, col {position[1]})\nμ = {mu:.4g} {DN}, σ = {sigma:.3g} {DN}",
                 fontsize=9, color=colour)
    ax.set_xlabel(f"Value above black ({DN})")
    ax.set_ylabel("Frames")
    ax.grid(True, alpha=0.25)


# ---------------------------------------------------------------------------------------------
# Defects and PRNU.

def hot_pixel_map_figure(mask: np.ndarray) -> Figure:
    """Hot and dead pixels over the sensor: every flagged pixel of the defect mask (0 good, 1 hot, 2 dead)
    drawn at its position in sensor pixels (origin top left), with the counts."""
    mask = np.asarray(mask)
    fig = _new_figure(SQUARE_FIGURE_SIZE_IN)
    ax = fig.add_subplot()
    for value, colour, marker, what in ((HOT, HOT_COLOUR, "s", "hot"), (DEAD, DEAD_COLOUR, "x", "dead")):
        rows, cols = np.nonzero(mask == value)
        ax.plot(cols + 0.5, rows + 0.5, marker, ms=3, color=colour, ls="none", label=f"{what}: {rows.size} pixels")
    ax.set_xlim(0, mask.shape[1])
    ax.set_ylim(mask.shape[0], 0)
    ax.set_aspect("equal")
    ax.set_xlabel("Column (px)")
    ax.set_ylabel("Row (px)")
    ax.set_title(f"Hot and dead pixels — {mask.shape[1]} × {mask.shape[0]} px sensor", fontsize=10)
    ax.grid(True, alpha=0.25)
    ax.legend(fontsize=8, loc="upper right", framealpha=0.9)
    return fig


def channel_median_map(flat_dn: np.ndarray, cfa_channels: Sequence[Sequence[int]]) -> np.ndarray:
    """For every pixel of a dark-subtracted flat, the median (DN) of its CFA channel's pixels."""
    flat = np.asarray(flat_dn, dtype=np.float64)
    layout = np.asarray(cfa_channels)
    channel = layout[np.arange(flat.shape[0])[:, None] % layout.shape[0],
                     np.arange(flat.shape[1])[None, :] % layout.shape[1]]
    medians = np.array([np.nanmedian(flat[channel == k]) for k in range(int(layout.max()) + 1)])
    return medians[channel]


def prnu_maps(flat_dn: np.ndarray, cfa_channels: Sequence[Sequence[int]], max_side_px: int = 512,
              noise_variance_dn2: np.ndarray | float | None = None) -> dict[str, np.ndarray]:
    """Block maps of a dark-subtracted flat (DN), each pixel taken relative to its CFA channel's median:
    ``shading_percent``, the block mean of the relative response − 1 (illumination fall-off, large-scale
    non-uniformity), and ``prnu_percent``, its rms spread within each block (pixel-scale PRNU), with the
    temporal noise of the averaged flat removed when ``noise_variance_dn2`` (per-pixel variance of the
    mean, DN²: temporal variance / frames) is given. Blocks span whole CFA periods and at least
    MIN_PRNU_BLOCK_PX pixels; ``block_px`` gives their size (rows, columns).
    """
    median = channel_median_map(flat_dn, cfa_channels)
    relative = 100.0 * (np.asarray(flat_dn, dtype=np.float64) / median - 1.0)
    period = np.asarray(cfa_channels).shape
    side = block_factor(relative.shape, max_side_px, MIN_PRNU_BLOCK_PX)
    rows, cols = (math.ceil(side / p) * p for p in period)
    shading = block_mean(relative, rows, cols)
    spread = block_mean(relative ** 2, rows, cols) - shading ** 2
    if noise_variance_dn2 is not None:
        spread = spread - block_mean(noise_variance_dn2 * (100.0 / median) ** 2, rows, cols)
    return {"shading_percent": shading, "prnu_percent": np.sqrt(np.maximum(spread, 0.0)),
            "block_px": np.array([rows, cols])}


def prnu_map_figure(maps: dict[str, np.ndarray]) -> Figure:
    """PRNU over the sensor from a dark-subtracted flat field: the relative response per block (%, each
    pixel against its CFA channel's median) and the pixel-to-pixel spread within each block (PRNU, %).

    ``maps`` is :func:`prnu_maps` output. The block spread includes the temporal noise of the averaged
    flat unless its variance was given there.
    """
    block = [int(b) for b in maps["block_px"]]
    fig = _new_figure((9.0, 4.2))
    left, right = fig.subplots(1, 2)
    low, high = colour_limits(maps["shading_percent"])
    reach = max(abs(low), abs(high))
    _map_panel(fig, left, maps["shading_percent"], block, "RdBu_r", "Response − channel median (%)",
               "Relative response (block mean)", (-reach, reach))
    _map_panel(fig, right, maps["prnu_percent"], block, "viridis", "PRNU (rms %, within block)",
               "PRNU (spread within block)")
    fig.suptitle(f"Flat-field non-uniformity — blocks of {block[0]} × {block[1]} px", fontsize=11)
    return fig


# ---------------------------------------------------------------------------------------------
# The report's per-pixel figures.

@dataclass
class PixelData:
    """Per-pixel data a report can draw beside a result; every field optional.

    maps : :func:`maps_from_burst` output.  sampler : a :class:`PixelSampler` fed the burst's frames.
    defect_mask : uint8 per pixel, 0 good, 1 hot, 2 dead (``CalibrationSets.defect_mask``).
    prnu : :func:`prnu_maps` of the dark-subtracted flat (small block maps: the full flat need not be kept).
    """

    maps: dict[str, np.ndarray] | None = None
    sampler: PixelSampler | None = None
    defect_mask: np.ndarray | None = None
    prnu: dict[str, np.ndarray] | None = None


def _scene_maps(data: PixelData) -> Figure | str:
    return scene_maps_figure(data.maps) if data.maps is not None else "no per-pixel moments (maps_from_burst)"


def _pixel_histograms(data: PixelData) -> Figure | str:
    sampler = data.sampler
    if sampler is None or sampler.positions is None or sampler.values().shape[0] < 2:
        return "no single-pixel samples (PixelSampler fed ≥ 2 frames)"
    return pixel_histograms_figure(sampler.values(), sampler.positions, sampler.channels, sampler.black_dn)


def _defect_map(data: PixelData) -> Figure | str:
    return hot_pixel_map_figure(data.defect_mask) if data.defect_mask is not None else "no defect mask (needs --dark)"


def _prnu_map(data: PixelData) -> Figure | str:
    return prnu_map_figure(data.prnu) if data.prnu is not None else "no flat-field map (needs --flat)"


#: The per-pixel figures by file stem: the figure function (its docstring is the caption) and how to
#: make it from PixelData (a Figure, or the reason it cannot be drawn).
PIXEL_PLOTS: dict[str, tuple[Callable[..., Figure], Callable[[PixelData], Figure | str]]] = {
    "scene-maps": (scene_maps_figure, _scene_maps),
    "pixel-histograms": (pixel_histograms_figure, _pixel_histograms),
    "defect-map": (hot_pixel_map_figure, _defect_map),
    "prnu-map": (prnu_map_figure, _prnu_map),
}


def render_pixel_plots(data: PixelData | None, fmt: str = "png") -> tuple[dict[str, bytes], list[dict[str, str]]]:
    """The per-pixel figures ``data`` has arrays for, keyed by file name (``scene-maps.png``...), and one
    ``{"figure", "reason"}`` record for each one skipped (all of them when ``data`` is None: a saved
    result holds no per-pixel data)."""
    images, skipped = {}, []
    for stem, (_, make) in PIXEL_PLOTS.items():
        made = make(data) if data is not None else "per-pixel data is not saved in the result JSON"
        if isinstance(made, str):
            skipped.append({"figure": stem, "reason": made})
        else:
            images[f"{stem}.{fmt}"] = figure_bytes(made, fmt)
    return images, skipped
