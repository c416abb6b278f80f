"""Accumulate a burst: per-pixel temporal moments plus per-frame, per-channel mean signal.

Frames arrive one at a time (any order); memory stays O(one frame). The per-frame means, taken over
fixed tiles of a sampled set of pixels, measure illumination drift (flicker) across the burst. Which
tiles count (the well-exposed ones) is decided from the burst's mean when the statistics are taken,
not from any one frame, so the result does not depend on the order of the frames.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from ptc.accumulate.group import group_key
from ptc.accumulate.kernels import (
    COMPILED_MIN_PIXELS,
    compiled_tile_sums,
    start_importing,
    start_loading,
    wait_for_kernels,
)
from ptc.accumulate.moments import (
    ExactMoments,
    FloatMoments,
    moments_for,
)
from ptc.accumulate.probe import FrameProbe, ProbeRecord, paired_line_sums, probe_limits
from ptc.core.cfa import channel_positions
from ptc.core.errors import InputError
from ptc.core.frame import Frame, FrameInfo
from ptc.core.quantization import QUANTIZATION_VARIANCE_DN2, quantization_variance_dn2


@dataclass(frozen=True)
class DriftParameters:
    """How the per-frame illumination (drift) reference is built, and which frames are not of the burst.

    low_fraction, high_fraction : a sampled pixel is well exposed when its value lies between these
        fractions of the range (black to white) — 0.02 and 0.90.
    tile_share : a reference tile counts when at least this share of its sampled pixels is well exposed
        in the burst's mean (0.99) ...
    min_share : ... unless the tiles that count hold fewer than this share of all sampled pixels (0.25;
        a dark scene with a few bright objects, e.g. stars, whose tiles would make the reference track
        the objects rather than the light): then every tile counts.
    target_pixels : the reference uses every k-th row of each CFA plane, k chosen to keep about this many
        pixels (1,000,000): a mean whose noise is far below any measurable drift.
    grid, tile_pixels : each channel's reference is split into up to grid × grid tiles (16 × 16) of at
        least tile_pixels sampled pixels (1024); a frame's illumination factor is the median over tiles
        of its tile means relative to theirs over the burst, so a moving object, a star or a passing
        cloud in a few tiles does not pass for flicker.
    illumination_ratio : a frame whose illumination is outside [1/r, r] × the first frame's (r = 2) is
        not part of the burst (a lens-cap frame, a saturated or mis-exposed one).
    """

    low_fraction: float = 0.02
    high_fraction: float = 0.90
    tile_share: float = 0.99
    min_share: float = 0.25
    target_pixels: int = 1_000_000
    grid: int = 16
    tile_pixels: int = 1024
    illumination_ratio: float = 2.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.low_fraction < self.high_fraction <= 1.0:
            raise ValueError("drift reference: need 0 <= low_fraction < high_fraction <= 1")
        if not (0.0 < self.tile_share <= 1.0 and 0.0 <= self.min_share <= 1.0):
            raise ValueError("drift reference: tile_share must be in (0, 1], min_share in [0, 1]")
        if self.target_pixels < 1 or self.grid < 1 or self.tile_pixels < 1 or self.illumination_ratio <= 1.0:
            raise ValueError("drift reference: target_pixels, grid, tile_pixels >= 1 and illumination_ratio > 1")


class MixedSettings(InputError):
    """A frame's capture settings (camera, size, CFA, ISO, exposure) differ from the first frame's."""


@dataclass
class BurstStatistics:
    """What the estimate stage needs from a burst.

    info : FrameInfo of the first frame (all frames were checked to agree with it).
    moments : per-pixel temporal moments.
    frame_signal_dn : array (n_frames, n_channels, n_tiles), mean black-subtracted signal of each
        frame per channel and reference tile, in DN (NaN for a tile without reference pixels), in the
        order the frames arrived.
    reference_pixels : number of pixels in the drift reference.
    paths : source of each frame, in arrival order.
    quantization_variance_dn2 : what rounding to whole DN adds to each value's variance (1/12 DN² for
        integer data, 0 for continuous float data; :func:`ptc.core.quantization.quantization_variance_dn2`).
    probe : what the per-frame firmware probes gathered (:mod:`ptc.accumulate.probe`), None when not taken.
    """

    info: FrameInfo
    moments: ExactMoments | FloatMoments
    frame_signal_dn: np.ndarray
    reference_pixels: int
    paths: list[str]
    quantization_variance_dn2: float = QUANTIZATION_VARIANCE_DN2
    probe: ProbeRecord | None = None

    @property
    def n_frames(self) -> int:
        return self.moments.n_frames


@dataclass
class DriftReference:
    """Per channel, the sampled CFA-plane pixels whose mean tracks the illumination, in tiles.

    planes[channel] is a list of (row, col, labels, counts, black_dn): CFA tile position; for each
    pixel of that plane's sampled rows, its tile (``n_tiles`` for a pixel left out); the number of
    sampled pixels per tile; and the position's black level.
    first_share : fraction of the first frame's sampled pixels within the well-exposed range (0–1),
        for planning only (how many pixels a precision target can count on).
    """

    row_step: int
    n_tiles: int
    planes: list[list[tuple[int, int, np.ndarray, np.ndarray, float]]]
    first_share: float

    def index(self, r: int, c: int, period: tuple[int, int]) -> tuple[slice, slice]:
        """Where the sampled pixels of CFA position (r, c) lie in a frame (or its per-pixel sums)."""
        return sample_index(r, c, period, self.row_step)


def sample_index(r: int, c: int, period: tuple[int, int], row_step: int) -> tuple[slice, slice]:
    """The sampled pixels of CFA position (r, c): every ``row_step``-th row of its plane."""
    return np.s_[r::period[0] * row_step, c::period[1]]


@dataclass
class BurstHead:
    """What every frame of a burst is checked and measured against: the first frame, its drift reference,
    its per-tile signal (DN) and the drift parameters they were made with. Parts of one burst accumulated
    apart share it (:meth:`BurstAccumulator.following`)."""

    first: Frame
    reference: DriftReference
    first_signal: list[np.ndarray]
    params: DriftParameters


@dataclass
class BurstPart:
    """Consecutive frames of a burst accumulated on their own (e.g. by one task on a cluster).

    moments : their per-pixel sums (merge only exact ones: float moments do not merge bit-exactly).
    signals, paths : per frame, in arrival order, as in :class:`BurstAccumulator`.
    probe : the camera-raw probes of these frames (:mod:`ptc.accumulate.probe`), relative to the burst's
        first frame, so they merge exactly too.

    Parts merged in frame order give the burst's statistics bit for bit, whatever the split: the sums
    are exact integers and the per-frame lists are concatenated in order.
    """

    moments: ExactMoments | FloatMoments
    signals: list[list[np.ndarray]]
    paths: list[str]
    probe: FrameProbe | None = None

    def merge(self, later: BurstPart) -> BurstPart:
        """Fold the part of the frames that follow this one's into it (exact); returns self.

        Raises ValueError for float data: Chan's merge of float moments is not the one-pass sum bit for bit."""
        if not isinstance(self.moments, ExactMoments) or not isinstance(later.moments, ExactMoments):
            raise ValueError("only exact (integer) moments merge bit-exactly")
        self.moments.merge(later.moments)
        self.probe = None if self.probe is None or later.probe is None else self.probe.merge(later.probe)
        self.signals += later.signals
        self.paths += later.paths
        return self


#: Smallest frame side (px) a burst is analysed on: the shift measurement needs a 16-px window inside
#: 16-px margins, and the photon-transfer bins need thousands of pixels per channel.
MIN_BURST_SIDE_PX = 48


def of_burst_size(frames: Iterable[Frame]) -> Iterator[Frame]:
    """``frames``, after an InputError naming the first when it is too small (or too thin) for a burst
    analysis: under :data:`MIN_BURST_SIDE_PX` a side (checked before the shift measurement sees it)."""
    for index, frame in enumerate(frames):
        info = frame.info
        if index == 0 and min(info.width, info.height) < MIN_BURST_SIDE_PX:
            raise InputError(info.path, f"frame is {info.width}×{info.height} px: a burst analysis needs at least "
                                        f"{MIN_BURST_SIDE_PX} px on each side")
        yield frame


def load_kernels_for(pixels: np.ndarray) -> None:
    """Load the compiled kernels for a burst of frames like ``pixels`` (its dtype only, and none for a frame
    under :data:`~ptc.accumulate.kernels.COMPILED_MIN_PIXELS`) and wait for them, up to
    :data:`~ptc.accumulate.kernels.KERNEL_WAIT_S` (:mod:`ptc.accumulate.kernels`: the sums are the same
    integers with or without them)."""
    start_loading(pixels.size, pixels.dtype.name)
    if pixels.size >= COMPILED_MIN_PIXELS:
        wait_for_kernels()


class BurstAccumulator:
    """Frames in, :class:`BurstStatistics` out, one frame at a time (so a caller may stop early).

    The accumulator keeps a reference to the pixels of the first frame and of up to one more, so
    frames given to it must not be modified afterwards.

    A frame is refused (InputError naming it) when its settings differ from the first frame's
    (MixedSettings), its levels or pixel type differ, its illumination is far from the first frame's,
    or (first frame) it is saturated everywhere. With ``on_reject`` such a frame is handed to it and
    left out instead; otherwise the error is raised.
    """

    def __init__(self, on_frame: Callable[[Frame], None] | None = None,
                 on_reject: Callable[[InputError], None] | None = None, params: DriftParameters = DriftParameters()):
        self.on_frame, self.on_reject, self.params = on_frame, on_reject, params
        start_importing()  # numba's import beside the first frame's decode (the kernels load at the first frame)
        self.first: Frame | None = None
        self.moments = self.reference = self.first_signal = None
        self.held: np.ndarray | None = None  # an accepted frame not yet probed nor in the moments
        self.probe: FrameProbe | None = None
        self.signals: list[list[np.ndarray]] = []
        self.paths: list[str] = []

    @classmethod
    def following(cls, head: BurstHead, with_first: bool = False, on_frame: Callable[[Frame], None] | None = None,
                  on_reject: Callable[[InputError], None] | None = None) -> BurstAccumulator:
        """An accumulator for one part of a burst accumulated in parts: its frames are checked against
        ``head``'s first frame as if it had been added; with ``with_first`` that frame is this part's first
        (summed and listed, as :meth:`add` would), otherwise it belongs to another part."""
        accumulator = cls(on_frame, on_reject, head.params)
        accumulator.first, accumulator.reference, accumulator.first_signal = head.first, head.reference, head.first_signal
        accumulator.moments = moments_for(head.first.pixels)
        accumulator.probe = new_probe(head.first)
        if with_first:
            accumulator._add_pixels(head.first.pixels)
            accumulator.signals.append(head.first_signal)
            accumulator.paths.append(head.first.info.path)
        return accumulator

    @property
    def head(self) -> BurstHead:
        """The first frame and what was derived from it (after at least one frame was added)."""
        return BurstHead(self.first, self.reference, self.first_signal, self.params)

    @property
    def n_frames(self) -> int:
        return len(self.paths)

    @property
    def reference_share(self) -> float:
        """Fraction of the first frame's pixels inside the drift reference range (well exposed), 0–1."""
        return 0.0 if self.reference is None else self.reference.first_share

    def add(self, frame: Frame) -> bool:
        """Add one frame; returns False when it was refused and handed to ``on_reject``."""
        try:
            if self.first is None:
                load_kernels_for(frame.pixels)
                _check_not_all_saturated(frame)
                self.reference = drift_reference(frame, self.params)
                signal = self.first_signal = channel_signal(frame, self.reference)
                self.moments = moments_for(frame.pixels)
                self.probe = new_probe(frame)
                self.first = frame
            else:
                check_compatible(self.first, frame)
                signal = channel_signal(frame, self.reference)
                check_illumination(frame, signal, self.first, self.first_signal, self.params.illumination_ratio)
        except InputError as err:
            if self.on_reject is None:
                raise
            self.on_reject(err)
            return False
        self._add_pixels(frame.pixels)
        self.signals.append(signal)
        self.paths.append(frame.info.path)
        if self.on_frame is not None:
            self.on_frame(frame)
        return True

    def _add_pixels(self, pixels: np.ndarray) -> None:
        """Probe frames and fold them into the moments two at a time (half the passes over the frame-sized sums):
        the first of a pair waits in ``held`` until the second arrives or the statistics are taken. Then one
        compiled pass adds both to the sums and takes their line sums while each row is in cache where it can
        (:func:`~ptc.accumulate.probe.paired_line_sums`, :meth:`ExactMoments.add_pair_in`); else each frame is
        probed (its line sums with its largest value) and the two are added (the same integers either way)."""
        if not isinstance(self.moments, ExactMoments):
            self.probe.add(pixels)
            self.moments.add(pixels)
            return
        if self.held is None:
            self.held = pixels
            return
        held, self.held = self.held, None
        summing = paired_line_sums(held, pixels, self.probe.period)
        lines = None if summing is None else self.moments.add_pair_in(held, pixels, summing)
        if lines is None:
            self.moments.add(held, pixels, peaks=[self.probe.add(held), self.probe.add(pixels)])
            return
        for frame_pixels, found in zip((held, pixels), lines):
            self.probe.add(frame_pixels, found)

    def statistics(self) -> BurstStatistics:
        """The burst so far. It shares the accumulator's sums, which estimating only reads, so more frames
        may be added afterwards and the statistics taken again."""
        if self.first is None:
            raise InputError(None, "no usable frames given")
        return burst_statistics(self.head, self.part())

    def part(self) -> BurstPart:
        """The frames added so far as a :class:`BurstPart` (sharing this accumulator's sums)."""
        if self.held is not None:
            self.moments.add(self.held, peaks=[self.probe.add(self.held)])
            self.held = None
        return BurstPart(self.moments, self.signals, self.paths, self.probe)


def burst_statistics(head: BurstHead, part: BurstPart) -> BurstStatistics:
    """The statistics of a burst from its head and all its frames' part (one, or several merged in order).
    A part with no frames (every frame refused) is an InputError."""
    if not part.paths:
        raise InputError(None, "no usable frames given")
    usable, n_pixels = well_exposed_tiles(head.reference, part.moments, head.first.info, head.params)
    signals = np.asarray(part.signals, dtype=np.float64)
    signals[:, ~usable] = np.nan
    return BurstStatistics(head.first.info, part.moments, signals, n_pixels, list(part.paths),
                           quantization_variance_dn2(head.first.pixels),
                           None if part.probe is None else part.probe.record())


def new_probe(first: Frame) -> FrameProbe:
    """The camera-raw probe of a burst whose first frame is ``first``."""
    info = first.info
    return FrameProbe(first.pixels, info.period, probe_limits(float(np.max(info.black_level_dn)), info.white_level_dn))


def accumulate(frames: Iterable[Frame], on_frame: Callable[[Frame], None] | None = None,
               on_reject: Callable[[InputError], None] | None = None,
               params: DriftParameters = DriftParameters()) -> BurstStatistics:
    """Stream ``frames`` into per-pixel moments and per-frame channel means (see :class:`BurstAccumulator`)."""
    accumulator = BurstAccumulator(on_frame, on_reject, params)
    for frame in frames:
        accumulator.add(frame)
    return accumulator.statistics()


def check_illumination(frame: Frame, signal: list[np.ndarray], first: Frame, first_signal: list[np.ndarray],
                       illumination_ratio: float) -> None:
    """Raise InputError when ``frame``'s light differs from the first frame's by more than ``illumination_ratio``.

    The ratio is the median over channels and reference tiles (with signal > 1 DN in the first frame).
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        ratios = np.concatenate([np.where(f > 1.0, s / f, np.nan) for s, f in zip(signal, first_signal)])
    if not np.isfinite(ratios).any():
        return  # no light in the first frame: nothing to compare
    ratio = float(np.nanmedian(ratios))
    if not 1.0 / illumination_ratio <= ratio <= illumination_ratio:
        raise InputError(frame.info.path, f"illumination {ratio:.3g}× the first frame's ({first.info.path}): "
                                          f"a black, saturated or mis-exposed frame does not belong in the burst")


def check_compatible(first: Frame, frame: Frame) -> None:
    """Raise unless ``frame`` has the settings, levels and pixel type of ``first``."""
    mine, theirs = frame.info, first.info
    if group_key(mine) != group_key(theirs):
        raise MixedSettings(mine.path, f"settings differ from the first frame's ({theirs.path})")
    checks = (
        (mine.black_level_dn, theirs.black_level_dn, "black level", lambda v: str(np.asarray(v).tolist())),
        (mine.white_level_dn, theirs.white_level_dn, "white level", str),
        (frame.pixels.dtype, first.pixels.dtype, "pixel type", str),
    )
    for value, expected, what, show in checks:
        if value != expected:
            raise InputError(mine.path, f"{what} {show(value)} differs from the first frame's "
                                        f"{show(expected)} ({theirs.path})")


def in_range(values: np.ndarray, black_dn: float, white_dn: float, params: DriftParameters) -> np.ndarray:
    """Values (DN, black included) well inside the range: above ``params.low_fraction`` and below
    ``params.high_fraction`` of it."""
    span = white_dn - black_dn
    with np.errstate(invalid="ignore"):
        return (values > black_dn + params.low_fraction * span) & (values < black_dn + params.high_fraction * span)


def drift_reference(frame: Frame, params: DriftParameters) -> DriftReference:
    """The sampled pixels of each CFA plane of ``frame`` (every k-th row, about ``params.target_pixels`` in
    all), in up to ``params.grid`` × ``params.grid`` tiles per channel: geometry only, so any first frame
    gives the same reference (a float frame's non-finite values are left out frame by frame, in
    :func:`channel_signal`)."""
    info = frame.info
    step = max(1, int(frame.pixels.size // params.target_pixels))
    positions = channel_positions(info)
    planes = {(r, c): frame.pixels[sample_index(r, c, info.period, step)] for channel in positions for r, c in channel}
    smallest = min(p.size for p in planes.values())
    grid = int(max(1, min(params.grid, np.sqrt(smallest / params.tile_pixels))))
    n_tiles = grid * grid

    def labelled(plane: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rows_idx = np.arange(plane.shape[0]) * grid // plane.shape[0]
        cols_idx = np.arange(plane.shape[1]) * grid // plane.shape[1]
        labels = (rows_idx[:, None] * grid + cols_idx[None, :]).astype(np.intp).reshape(-1)
        return labels, np.bincount(labels, minlength=n_tiles + 1)[:n_tiles]

    exposed = sum(int(np.count_nonzero(in_range(p, info.black_level_dn[r][c], info.white_level_dn, params)))
                  for (r, c), p in planes.items())
    return DriftReference(step, n_tiles, [[(r, c, *labelled(planes[r, c]), info.black_level_dn[r][c])
                                           for r, c in channel] for channel in positions],
                          exposed / max(sum(p.size for p in planes.values()), 1))


def well_exposed_tiles(reference: DriftReference, moments: ExactMoments | FloatMoments, info: FrameInfo,
                       params: DriftParameters) -> tuple[np.ndarray, int]:
    """Which reference tiles count for drift, (n_channels, n_tiles) bool, and how many sampled pixels
    they hold: the tiles with at least ``params.tile_share`` of their pixels well exposed in the burst's
    per-pixel temporal mean (of the sampled pixels only) — or, when those hold fewer than
    ``params.min_share`` of all sampled pixels, every tile. Depends on the burst's sums only, not on the
    order of its frames."""
    usable = np.zeros((len(reference.planes), reference.n_tiles), dtype=bool)
    totals = np.zeros_like(usable, dtype=np.int64)
    for channel, planes in enumerate(reference.planes):
        good = np.zeros(reference.n_tiles + 1, dtype=np.int64)
        for r, c, labels, counts, black in planes:
            sampled_mean = moments.subset(reference.index(r, c, info.period)).mean().reshape(-1)
            exposed = in_range(sampled_mean, black, info.white_level_dn, params)
            good += np.bincount(labels[exposed], minlength=reference.n_tiles + 1)
            totals[channel] += counts
        usable[channel] = good[:reference.n_tiles] >= params.tile_share * np.maximum(totals[channel], 1)
    if totals[usable].sum() < params.min_share * totals.sum():
        usable[:] = totals > 0
    return usable, int(totals[usable].sum())


def channel_signal(frame: Frame, reference: DriftReference) -> list[np.ndarray]:
    """Per channel, the mean black-subtracted signal (DN) of each reference tile of ``frame`` (NaN if empty).

    Integer frames are summed per tile in one compiled pass over the sampled rows where numba has loaded it
    (:func:`ptc.accumulate.kernels.compiled_tile_sums`; the same float64 additions as ``np.bincount``)."""
    rows, cols = frame.info.period
    out = []
    for channel in reference.planes:
        total = np.zeros(reference.n_tiles)
        count = np.zeros(reference.n_tiles)
        for r, c, labels, counts, black in channel:
            kernel = compiled_tile_sums(frame.pixels, labels)
            if kernel is not None:  # the same additions in the same order as the bincount below
                sums = np.zeros(reference.n_tiles + 1)
                kernel(frame.pixels, r, rows * reference.row_step, c, cols, labels, sums)
            else:
                values = frame.pixels[reference.index(r, c, (rows, cols))].reshape(-1)
                if values.dtype.kind == "f":
                    finite = np.isfinite(values)
                    labels = np.where(finite, labels, reference.n_tiles)
                    values = np.where(finite, values, 0.0)
                    counts = np.bincount(labels, minlength=reference.n_tiles + 1)[:reference.n_tiles]
                sums = np.bincount(labels, weights=values, minlength=reference.n_tiles + 1)
            total += sums[:reference.n_tiles]
            total -= black * counts
            count += counts
        with np.errstate(invalid="ignore", divide="ignore"):
            out.append(np.where(count > 0, total / count, np.nan))
    return out


def _check_not_all_saturated(frame: Frame) -> None:
    pixels = frame.pixels
    finite_min = np.nanmin(pixels) if pixels.dtype.kind == "f" else pixels.min()
    if finite_min >= frame.info.white_level_dn:
        raise InputError(frame.info.path, f"every pixel is saturated (at or above the white level "
                                          f"{frame.info.white_level_dn:g} DN)")
