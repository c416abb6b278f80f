"""Handheld bursts: remove what alignment leaves behind before the final fit.

Alignment (:mod:`ptc.align.shift`) shifts frames by whole CFA periods, never resampling. Three things remain
and are handled here, after accumulation:

* residual sub-pixel shifts add (δ·∇I)² of variance at edges: pixels where that predicted term
  exceeds a fraction of the model variance are dropped (the misalignment mask);
* local motion (a moving object) makes variance improbably large for the model: dropped (the motion
  mask, dilated);
* each scene point is seen by different sensor pixels, so their sensitivity spread (PRNU) becomes
  temporal variance κ·σ_p²·signal²: the fit gains a c·signal² term (FitParameters.fixed_pattern_term),
  and σ_p = √(c/κ) is reported as a by-product.

Model and masks depend on each other, so they are iterated: masks without a model first, then
fit → masks, ``MASK_ITERATIONS`` times.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import special

from ptc.accumulate.burst import BurstStatistics
from ptc.align.shift import (
    AlignParameters,
    FrameAlignment,
    fixed_pattern_factor,
    is_static,
    misalignment_mask,
    misalignment_variance,
    model_variance,
    motion_mask,
    residual_shifts,
)
from ptc.estimate.fit import FitError

MASK_ITERATIONS = 3
ROBUST_BINS = 48
ROBUST_MAX_PIXELS = 400_000


@dataclass
class Alignment:
    """What alignment found and removed, for the fit and the JSON.

    record : one entry per frame (arrival order), used or not.
    static : every used shift below the static threshold: nothing else to do.
    drop : frame-shaped bool mask of pixels left out (None when static).
    removed : pixels removed by the misalignment mask, the motion mask, and by both.
    kappa : fixed-pattern factor κ of the whole-period shifts (0 when all frames share one shift).
    """

    record: list[FrameAlignment]
    static: bool
    drop: np.ndarray | None = None
    removed: dict[str, int] | None = None
    kappa: float = 0.0

    @property
    def unmatched(self) -> bool:
        """No frame could be matched to the first (nothing to align on)."""
        return nothing_to_match(self.record)

    @property
    def largest_shift_px(self) -> float:
        used = [r.shift for r in self.record if r.used]
        return max((max(abs(s.dy), abs(s.dx)) for s in used), default=0.0)

    def describe(self, params: AlignParameters) -> dict:
        """The ``inputs.alignment`` section of the result."""
        return {
            "static": self.static,
            "matchable": not self.unmatched,
            "largest_shift_px": self.largest_shift_px,
            "static_threshold_px": params.static_threshold_px,
            "fixed_pattern_factor": self.kappa,
            "pixels_removed": self.removed or {"misalignment": 0, "motion": 0, "both": 0},
            "frames": [{"path": r.path, "dy_px": r.shift.dy, "dx_px": r.shift.dx, "match_error": r.shift.match_error,
                        "whole_period_shift_px": list(r.integer_shift), "used": r.used, "measured": r.measured}
                       for r in self.record],
        }


def robust_model(signal: np.ndarray, variance: np.ndarray, drop: np.ndarray, info, n_frames: int,
                 n_bins: int = ROBUST_BINS, max_pixels: int = ROBUST_MAX_PIXELS) -> tuple[float, float, float]:
    """(a, b, c) of var = a·signal + b + c·signal² from per-bin medians: robust to the moving and
    misaligned pixels the masks have not caught yet (a minority in every bin), unlike bin means.

    Pixels not in ``drop`` are put in equal-count bins by signal; the median variance of a bin,
    divided by the median of χ²(N−1)/(N−1), estimates its variance. A subsample of at most
    ``max_pixels`` pixels is used (the model only steers the masks).
    """
    keep = ~drop & np.isfinite(variance) & np.isfinite(signal)
    step = max(1, int(np.count_nonzero(keep) // max_pixels))
    x, v = signal[keep][::step], variance[keep][::step]
    order = np.argsort(x, kind="stable")
    x, v = x[order], v[order]
    groups = np.array_split(np.arange(x.size), n_bins)
    centre = np.array([np.median(x[g]) for g in groups if g.size])
    median_var = np.array([np.median(v[g]) for g in groups if g.size])
    dof = max(n_frames - 1, 1)
    median_var /= special.chdtri(dof, 0.5) / dof
    clipped = (centre > 0.02 * centre.max()) & (centre < 0.9 * centre.max()) if centre.size else centre > 0
    if np.count_nonzero(clipped) < 3:
        raise FitError(f"the aligned burst has too little signal range for a noise model "
                       f"({np.count_nonzero(clipped)} usable signal levels)")
    c, a, b = np.polyfit(centre[clipped], median_var[clipped], 2, w=1.0 / np.maximum(median_var[clipped], 1.0))
    return float(a), float(b), float(c)


def nothing_to_match(record: list[FrameAlignment]) -> bool:
    """True when no frame after the first could be matched: a flat or dark scene, nothing to align on."""
    return len(record) > 1 and not any(r.measured for r in record[1:])


def burst_moved(record: list[FrameAlignment], align: AlignParameters) -> bool:
    """True unless every frame was matched, is usable and has a shift below the static threshold
    (or no frame could be matched at all: then the burst is taken as static)."""
    if nothing_to_match(record):
        return False
    return not (all(r.used for r in record) and is_static([r.shift for r in record], align.static_threshold_px))


def assess(burst: BurstStatistics, record: list[FrameAlignment], align: AlignParameters) -> Alignment:
    """For a burst that moved (and was aligned), build the drop mask with the iterated model."""
    if not burst_moved(record, align):
        return Alignment(record, static=True)
    used = [r for r in record if r.used]
    info = burst.info
    residuals = residual_shifts([r.shift for r in used], [r.integer_shift for r in used])
    mean = burst.moments.mean()
    variance = burst.moments.variance()
    signal = mean - info.black_frame()
    n = burst.n_frames
    drop = misalignment_mask(misalignment_variance(mean, info.period, residuals), np.maximum(variance, 1.0),
                             align.misalignment_fraction)
    for _ in range(MASK_ITERATIONS):
        a, b, c = robust_model(signal, variance, drop, info, n)
        model = model_variance(signal, a, b, burst.quantization_variance_dn2) + c * signal * signal
        extra = misalignment_variance(mean, info.period, residuals, model / n)
        misaligned = misalignment_mask(extra, model, align.misalignment_fraction)
        moving = motion_mask(signal, variance, n, a, b, align.motion_tail_probability, align.motion_dilation_px,
                             extra_variance_dn2=np.maximum(extra, 0.0) + c * signal * signal,
                             floor_dn2=burst.quantization_variance_dn2)
        drop = misaligned | moving
    removed = {"misalignment": int(np.count_nonzero(misaligned)), "motion": int(np.count_nonzero(moving)),
               "both": int(np.count_nonzero(misaligned & moving))}
    return Alignment(record, static=False, drop=drop, removed=removed,
                     kappa=fixed_pattern_factor([r.integer_shift for r in used]))
