"""Accumulate a burst: per-pixel temporal moments plus per-frame, per-channel mean signal.

Frames arrive one at a time (any order); memory stays O(one frame). The per-frame means, taken over
a fixed reference mask of well-exposed pixels, measure illumination drift (flicker) across the burst.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterable

import numpy as np

from ptc.cfa import channel_positions
from ptc.errors import InputError
from ptc.ingest.frame import Frame, FrameInfo
from ptc.stats import ExactMoments, FloatMoments, moments_for

# The drift reference mask keeps pixels of the first frame between these fractions of the range,
# unless fewer than REFERENCE_MIN_SHARE of all pixels qualify (a dark scene with a few bright
# objects, e.g. stars, which would make the mask track the objects rather than the light).
REFERENCE_LOW_FRACTION = 0.02
REFERENCE_HIGH_FRACTION = 0.90
REFERENCE_MIN_SHARE = 0.25


@dataclass
class BurstStatistics:
    """What the estimate stage needs from a burst.

    info : FrameInfo of the first frame (all frames were checked to agree with it).
    moments : per-pixel temporal moments.
    frame_signal_dn : array (n_frames, n_channels), mean black-subtracted signal of each frame per
        channel over the reference mask, in DN, in the order the frames arrived.
    reference_pixels : number of pixels in the drift reference mask.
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


def accumulate(frames: Iterable[Frame], on_frame: Callable[[Frame], None] | None = None) -> BurstStatistics:
    """Stream ``frames`` into per-pixel moments and per-frame channel means.

    Raises InputError naming the file when a frame disagrees with the first one (size, CFA, levels)
    or when the first frame is saturated everywhere.
    """
    first: FrameInfo | None = None
    moments = None
    mask = None
    signals: list[list[float]] = []
    paths: list[str] = []
    for frame in frames:
        if first is None:
            first = frame.info
            _check_not_all_saturated(frame)
            first_dtype = frame.pixels.dtype
            moments = moments_for(frame.pixels)
            mask = reference_mask(frame)
        else:
            check_compatible(first, frame.info)
            if frame.pixels.dtype != first_dtype:
                raise InputError(frame.info.path, f"pixel type {frame.pixels.dtype} differs from the "
                                                  f"first frame's {first_dtype} ({first.path})")
        moments.add(frame.pixels)
        signals.append(masked_channel_signal(frame, mask))
        paths.append(frame.info.path)
        if on_frame is not None:
            on_frame(frame)
    if first is None:
        raise InputError(None, "no frames given")
    return BurstStatistics(first, moments, np.asarray(signals, dtype=np.float64),
                           int(np.count_nonzero(mask)), paths)


def check_compatible(first: FrameInfo, info: FrameInfo) -> None:
    """Raise InputError unless ``info`` has the same geometry, CFA and levels as ``first``."""
    checks = (
        ((info.width, info.height), (first.width, first.height), "size",
         lambda v: f"{v[0]}×{v[1]}"),
        (info.cfa_pattern, first.cfa_pattern, "CFA pattern", str),
        (info.black_level_dn, first.black_level_dn, "black level", lambda v: str(np.asarray(v).tolist())),
        (info.white_level_dn, first.white_level_dn, "white level", str),
    )
    for mine, theirs, what, show in checks:
        if mine != theirs:
            raise InputError(info.path, f"{what} {show(mine)} differs from the first frame's "
                                        f"{show(theirs)} ({first.path})")


def reference_mask(frame: Frame) -> np.ndarray:
    """Pixels of ``frame`` well inside the range (not near black, not near clipping), as a bool array.

    Falls back to all finite pixels when fewer than ``REFERENCE_MIN_SHARE`` of them qualify.
    """
    info = frame.info
    black = np.tile(info.black_map(), _tiles(info))[:info.height, :info.width]
    span = info.white_level_dn - black
    signal = frame.pixels - black
    with np.errstate(invalid="ignore"):
        mask = (signal > REFERENCE_LOW_FRACTION * span) & (signal < REFERENCE_HIGH_FRACTION * span)
    if np.count_nonzero(mask) < REFERENCE_MIN_SHARE * mask.size:
        mask = np.isfinite(frame.pixels)
    return mask


def masked_channel_signal(frame: Frame, mask: np.ndarray) -> list[float]:
    """Mean black-subtracted signal (DN) of each channel over ``mask`` (finite pixels only)."""
    info = frame.info
    rows, cols = info.period
    out = []
    for positions in channel_positions(info):
        total = 0.0
        count = 0
        for r, c in positions:
            view = frame.pixels[r::rows, c::cols]
            m = mask[r::rows, c::cols]
            if view.dtype.kind == "f":
                m = m & np.isfinite(view)
            total += float(np.sum(view, where=m, dtype=np.float64)) - info.black_level_dn[r][c] * np.count_nonzero(m)
            count += int(np.count_nonzero(m))
        out.append(total / count if count else float("nan"))
    return out


def _check_not_all_saturated(frame: Frame) -> None:
    pixels = frame.pixels
    finite_min = np.nanmin(pixels) if pixels.dtype.kind == "f" else pixels.min()
    if finite_min >= frame.info.white_level_dn:
        raise InputError(frame.info.path, f"every pixel is saturated (at or above the white level "
                                          f"{frame.info.white_level_dn:g} DN)")


def _tiles(info: FrameInfo) -> tuple[int, int]:
    rows, cols = info.period
    return -(-info.height // rows), -(-info.width // cols)
