"""Black clamped by the camera: pixel means below black that dark current cannot explain.

A sensor's pixel never reads, on average, below its black level: dark current only adds. A camera that
re-centres black frame by frame (subtracting a measured dark or optical-black mean) moves every pixel
down by the mean dark signal, so with any dark-signal non-uniformity a large share of pixels sits
significantly below black, and the mean is no longer signal. Test: the share of pixels whose temporal
mean lies more than ``z`` standard errors (√(s²/N)) below their position's black level. Clipped black
cannot show it (nothing is below the clip), nor can clean data (a normal tail: ~3·10⁻⁷ at z = 5).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ptc.core.findings import Finding

#: Pixels sampled per CFA position (every k-th plane row).
CLAMP_SAMPLE_PIXELS = 250_000


@dataclass(frozen=True)
class ClampParameters:
    """Thresholds (recorded in the result).

    z : a pixel mean below black by more than this many standard errors is significantly below it …
    min_share : … and black is clamped when at least this share of the pixels is.
    """

    z: float = 5.0
    min_share: float = 0.01


def below_black_share(moments, black_dn: list[list[float]], period: tuple[int, int], z: float) -> float:
    """Share of (sampled) pixels whose temporal mean lies more than ``z`` standard errors below black."""
    rows, cols = period
    below = total = 0
    for r in range(rows):
        for c in range(cols):
            part = moments.subset(np.s_[r::rows * sample_row_step(moments.shape, period), c::cols])
            mean, variance = part.mean(), part.variance()
            limit = black_dn[r][c] - z * np.sqrt(np.maximum(variance, 1.0 / 12.0) / moments.n_frames)
            below += int(np.count_nonzero(mean < limit))
            total += int(np.count_nonzero(np.isfinite(mean)))
    return below / max(total, 1)


def sample_row_step(shape: tuple[int, int], period: tuple[int, int]) -> int:
    """Every how many plane rows a CFA position's sample takes, so it holds about ``CLAMP_SAMPLE_PIXELS``
    (1: every row of a plane that holds fewer)."""
    plane_rows, plane_cols = shape[0] // period[0], max(shape[1] // period[1], 1)
    return max(1, plane_rows // max(1, -(-CLAMP_SAMPLE_PIXELS // plane_cols)))


def clamp_finding(share: float, params: ClampParameters) -> Finding | None:
    """``black_clamped`` when the share below black reaches ``min_share``."""
    if share < params.min_share:
        return None
    return Finding("black_clamped",
                   f"{100 * share:.3g} % of the pixels' means lie more than {params.z:g} σ below black: the camera "
                   f"re-centres black, the mean is not signal (no gain or full well from these means)",
                   {"share_below_black": share, "z": params.z})
