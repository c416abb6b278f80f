"""Figures from per-pixel data, which the ``ptc.fit/1`` JSON does not hold: mean, temporal variance and
SNR over the scene; a few pixels' values across the frames with a fitted Gaussian; hot and dead pixels;
the PRNU of a flat field over the sensor.

The arrays come from :mod:`ptc.estimate.pixel_maps` (block maps of a burst, a few pixels' samples, flat-field
maps) and the dark/flat sets (defect mask). :func:`render_pixel_plots` draws whatever a
:class:`~ptc.estimate.pixel_maps.PixelData` holds and says why it skipped the rest. Figures are built without pyplot and encoded
by :func:`ptc.report.plots.figure_bytes` (same input, same bytes).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from ptc.estimate.defects import DEAD, HOT
from ptc.estimate.pixel_maps import PixelData
from ptc.report.plots import DN, MODEL_COLOUR, _new_figure, channel_colour, figure_bytes

MAP_FIGURE_SIZE_IN = (12.0, 4.2)
SQUARE_FIGURE_SIZE_IN = (9.0, 6.0)
#: Colour limits of a map: these percentiles of its values, so a few hot pixels do not wash it out.
COLOUR_PERCENTILES = (0.5, 99.5)
MISSING_COLOUR = "#d9d9d9"
HOT_COLOUR, DEAD_COLOUR = "#ff7f0e", "#000000"


# ---------------------------------------------------------------------------------------------
# Block reduction.


# ---------------------------------------------------------------------------------------------
# Maps of a burst.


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
