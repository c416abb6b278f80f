"""Precision-targeted reading: read only as many frames as the requested gain precision needs.

The relative standard error of the gain from N frames of P usable pixels is close to the bound
√(2/((N−1)·P)) (measured 1.04–1.14× it, see docs/numerics.md). So after the first frame, whose
well-exposed pixel count is known, the frames a target needs follow; after a fit, if the achieved
error is still above the target, the shortfall says how many more to read.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

from ptc.accumulate.burst import BurstAccumulator
from ptc.core.frame import Frame


@dataclass(frozen=True)
class PrecisionParameters:
    """How a precision target is planned (recorded in the JSON under ``parameters.precision_planning``).

    bound_inflation : the achieved gain error is a little above the bound (pixels in clipped or excluded
        bins, weights): the first plan assumes this factor times the bound (1.15; measured 1.04–1.14).
    top_up_margin : when a fit falls short, the frames added assume the error falls as 1/√(N−1), times
        this margin (1.05) so that one top-up usually suffices.
    min_frames : never fewer frames than this (2: a temporal variance needs two).
    """

    bound_inflation: float = 1.15
    top_up_margin: float = 1.05
    min_frames: int = 2

    def __post_init__(self) -> None:
        if self.bound_inflation < 1.0 or self.top_up_margin < 1.0 or self.min_frames < 2:
            raise ValueError("precision planning: bound_inflation, top_up_margin >= 1 and min_frames >= 2")


def frames_needed(usable_pixels: float, target_relative_stderr: float | None,
                  params: PrecisionParameters = PrecisionParameters()) -> float:
    """Frames for the gain's relative standard error to reach the target (inf without a target)."""
    if target_relative_stderr is None:
        return math.inf
    if usable_pixels <= 0:
        return math.inf
    n = 1.0 + 2.0 * params.bound_inflation ** 2 / (usable_pixels * target_relative_stderr ** 2)
    return float(max(params.min_frames, math.ceil(n)))


def more_frames(n_frames: int, achieved: float, target: float,
                params: PrecisionParameters = PrecisionParameters()) -> int:
    """Frames to add when ``n_frames`` gave relative error ``achieved`` but ``target`` was asked (≥ 1)."""
    wanted = 1.0 + (n_frames - 1) * (achieved / target) ** 2 * params.top_up_margin
    return max(1, math.ceil(wanted) - n_frames)


def read_frames(frames: Iterator[Frame], accumulator: BurstAccumulator, count: float) -> bool:
    """Add up to ``count`` accepted frames from ``frames``; False when the frames ran out first."""
    while count > 0:
        frame = next(frames, None)
        if frame is None:
            return False
        if accumulator.add(frame):
            count -= 1
    return True
