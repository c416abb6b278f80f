"""Accumulate a burst: per-pixel temporal moments plus per-frame, per-channel mean signal.

Frames arrive one at a time (any order); memory stays O(one frame). The per-frame means, taken over
a fixed reference set of well-exposed pixels, measure illumination drift (flicker) across the burst.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterable

import numpy as np

from ptc.cfa import channel_positions
from ptc.errors import InputError
from ptc.group import group_key
from ptc.ingest.frame import Frame, FrameInfo
from ptc.stats import ExactMoments, FloatMoments, moments_for

# The drift reference keeps pixels of the first frame between these fractions of the range,
# unless fewer than REFERENCE_MIN_SHARE of all pixels qualify (a dark scene with a few bright
# objects, e.g. stars, which would make the reference track the objects rather than the light).
REFERENCE_LOW_FRACTION = 0.02
REFERENCE_HIGH_FRACTION = 0.90
REFERENCE_MIN_SHARE = 0.25
# The reference uses every k-th row of each CFA plane, k chosen to keep about this many pixels:
# plenty for a mean whose noise is far below any measurable drift.
REFERENCE_TARGET_PIXELS = 1_000_000


class MixedSettings(InputError):
    """A frame's capture settings (camera, size, CFA, ISO, exposure) differ from the first frame's."""


@dataclass
class BurstStatistics:
    """What the estimate stage needs from a burst.

    info : FrameInfo of the first frame (all frames were checked to agree with it).
    moments : per-pixel temporal moments.
    frame_signal_dn : array (n_frames, n_channels), mean black-subtracted signal of each frame per
        channel over the drift reference pixels, in DN, in the order the frames arrived.
    reference_pixels : number of pixels in the drift reference.
    paths : source of each frame, in arrival order.
    """

    info: FrameInfo
    moments: ExactMoments | FloatMoments
    frame_signal_dn: np.ndarray
    reference_pixels: int
    paths: list[str]

    @property
    def n_frames(self) -> int:
        return self.moments.n_frames


@dataclass
class DriftReference:
    """Per channel, the sampled CFA-plane pixels whose mean tracks the illumination.

    planes[channel] is a list of (row, col, mask, count, black_dn): tile position, boolean mask over
    that plane's sampled rows, its number of True pixels, and the position's black level.
    """

    row_step: int
    planes: list[list[tuple[int, int, np.ndarray, int, float]]]

    @property
    def n_pixels(self) -> int:
        return sum(count for channel in self.planes for _, _, _, count, _ in channel)


def accumulate(frames: Iterable[Frame], on_frame: Callable[[Frame], None] | None = None) -> BurstStatistics:
    """Stream ``frames`` into per-pixel moments and per-frame channel means.

    Raises MixedSettings when a frame's settings differ from the first one's, InputError naming the
    file when its levels or pixel type differ, or when the first frame is saturated everywhere.
    """
    first: Frame | None = None
    moments = reference = None
    signals: list[list[float]] = []
    paths: list[str] = []
    for frame in frames:
        if first is None:
            first = frame
            _check_not_all_saturated(frame)
            moments = moments_for(frame.pixels)
            reference = drift_reference(frame)
        else:
            check_compatible(first, frame)
        moments.add(frame.pixels)
        signals.append(channel_signal(frame, reference))
        paths.append(frame.info.path)
        if on_frame is not None:
            on_frame(frame)
    if first is None:
        raise InputError(None, "no frames given")
    return BurstStatistics(first.info, moments, np.asarray(signals, dtype=np.float64), reference.n_pixels, paths)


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


def drift_reference(frame: Frame) -> DriftReference:
    """The pixels of ``frame`` well inside the range (not near black, not near clipping), sampled.

    Falls back to all finite (sampled) pixels when fewer than ``REFERENCE_MIN_SHARE`` qualify.
    """
    info = frame.info
    rows, cols = info.period
    step = max(1, int(frame.pixels.size // REFERENCE_TARGET_PIXELS))
    positions = channel_positions(info)

    def plane(r: int, c: int) -> np.ndarray:
        return frame.pixels[r::rows, c::cols][::step]

    def in_range(r: int, c: int) -> np.ndarray:
        black = info.black_level_dn[r][c]
        span = info.white_level_dn - black
        with np.errstate(invalid="ignore"):
            return (plane(r, c) > black + REFERENCE_LOW_FRACTION * span) & \
                   (plane(r, c) < black + REFERENCE_HIGH_FRACTION * span)

    masks = {(r, c): in_range(r, c) for channel in positions for r, c in channel}
    chosen = sum(int(np.count_nonzero(m)) for m in masks.values())
    if chosen < REFERENCE_MIN_SHARE * sum(m.size for m in masks.values()):
        masks = {rc: np.isfinite(plane(*rc)) for rc in masks}
    return DriftReference(step, [[(r, c, masks[r, c], int(np.count_nonzero(masks[r, c])), info.black_level_dn[r][c])
                                  for r, c in channel] for channel in positions])


def channel_signal(frame: Frame, reference: DriftReference) -> list[float]:
    """Mean black-subtracted signal (DN) of each channel over the reference pixels of ``frame``."""
    rows, cols = frame.info.period
    integer = frame.pixels.dtype.kind in "ui"
    out = []
    for channel in reference.planes:
        total, count = 0.0, 0
        for r, c, mask, n, black in channel:
            plane = frame.pixels[r::rows, c::cols][::reference.row_step]
            if integer:
                total += float(np.sum(plane, where=mask, dtype=np.int64)) - black * n
                count += n
            else:
                valid = mask & np.isfinite(plane)
                m = int(np.count_nonzero(valid))
                total += float(np.sum(plane, where=valid, dtype=np.float64)) - black * m
                count += m
        out.append(total / count if count else float("nan"))
    return out


def _check_not_all_saturated(frame: Frame) -> None:
    pixels = frame.pixels
    finite_min = np.nanmin(pixels) if pixels.dtype.kind == "f" else pixels.min()
    if finite_min >= frame.info.white_level_dn:
        raise InputError(frame.info.path, f"every pixel is saturated (at or above the white level "
                                          f"{frame.info.white_level_dn:g} DN)")
