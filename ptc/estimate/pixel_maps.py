"""Per-pixel data a report draws beside a result, which the ``ptc.fit/1`` JSON does not hold.

:func:`maps_from_burst` reduces a burst's per-pixel moments to small block-mean maps of one CFA channel;
a :class:`PixelSampler` records a few pixels' raw values while the frames stream by (the accumulators
keep only sums); :func:`prnu_maps` reduces a flat field. :class:`PixelData` carries them (with the
defect mask) to :mod:`ptc.report.maps`, which draws them. No plotting here, so the analysis modules
that make these arrays do not load matplotlib.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ptc.accumulate.burst import BurstStatistics
from ptc.core.cfa import channel_positions
from ptc.core.frame import Frame, FrameInfo

#: Channels a scene map prefers, in order (a green one: the most pixels and the best SNR of a Bayer sensor).
PREFERRED_CHANNELS = ("Gr", "G", "Gb", "mono")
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
#: A PRNU block holds at least this many pixels on a side (its local spread needs pixels).
MIN_PRNU_BLOCK_PX = 8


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
