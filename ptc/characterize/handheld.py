"""Handheld bursts: remove what alignment leaves behind before the final fit.

Alignment (:mod:`ptc.align.shift`) shifts frames by whole CFA periods, never resampling. Three things remain
and are handled here, after accumulation:

* residual sub-pixel shifts add (δ·∇I)² of variance where the scene has gradients: pixels where that
  predicted term exceeds a fraction of the model variance are dropped (the misalignment mask), and
  where it is below, it is subtracted from the pixel's variance (:class:`CorrectedMoments`) — on a
  smooth scene every pixel carries a little of it, which masking alone would leave in the gain;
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

from ptc.accumulate.burst import BurstStatistics
from ptc.align.shift import (
    AlignParameters,
    FrameAlignment,
    fixed_pattern_factor,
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
    static : no frame moved significantly (every shift below the static threshold or within
        ``shift_significance_sigma`` of its standard error) and none was left out: nothing else to do.
    second_read : the frames were read again, cut to their whole-period aligned views (False when
        every whole-period shift is zero: the first pass's statistics were the aligned ones).
    drop : frame-shaped bool mask of pixels left out (None when static).
    extra_variance_dn2 : frame-shaped predicted misalignment variance of the kept pixels, DN² (None
        when static), subtracted before binning.
    removed : pixels removed by the misalignment mask, the motion mask, and by both.
    kappa : fixed-pattern factor κ of the whole-period shifts (0 when all frames share one shift).
    """

    record: list[FrameAlignment]
    static: bool
    second_read: bool = False
    drop: np.ndarray | None = None
    extra_variance_dn2: np.ndarray | None = None
    removed: dict[str, int] | None = None
    kappa: float = 0.0

    @property
    def unmatched(self) -> bool:
        """No frame could be matched to the first (nothing to align on)."""
        return nothing_to_match(self.record)

    @property
    def largest_shift_px(self) -> float:
        return max((max(abs(r.shift.dy), abs(r.shift.dx)) for r in self.record if r.used), default=0.0)

    @property
    def largest_shift_stderr_px(self) -> float:
        """The standard error of the largest used shift's larger component, pixels."""
        used = [r.shift for r in self.record if r.used]
        if not used:
            return 0.0
        s = max(used, key=lambda s: max(abs(s.dy), abs(s.dx)))
        return s.dy_stderr if abs(s.dy) >= abs(s.dx) else s.dx_stderr

    def rigid(self, params: AlignParameters) -> bool:
        """False when a significantly moved frame's shift is known to worse than ``rigid_tolerance_px``:
        the frames do not move as one translation (the correlation's quadrants disagree: field rotation,
        distortion) or hold little to align on, and whole-period alignment leaves misalignment."""
        return all(max(r.shift.dy_stderr, r.shift.dx_stderr) <= params.rigid_tolerance_px
                   for r in self.record if r.significant)

    def motion_text(self) -> str:
        """One phrase naming the motion, e.g. 'the scene moved by up to 4.1 ± 0.1 px between frames'."""
        return (f"the scene moved by up to {self.largest_shift_px:.2f} ± {self.largest_shift_stderr_px:.2f} px "
                f"between frames ({sum(r.significant for r in self.record)} of {len(self.record)} frames "
                f"moved significantly)")

    def describe(self, params: AlignParameters) -> dict:
        """The ``inputs.alignment`` section of the result."""
        return {
            "static": self.static,
            "matchable": not self.unmatched,
            "second_read": self.second_read,
            "largest_shift_px": self.largest_shift_px,
            "largest_shift_stderr_px": self.largest_shift_stderr_px,
            "static_threshold_px": params.static_threshold_px,
            "significance_sigma": params.shift_significance_sigma,
            "rigid": self.rigid(params),
            "fixed_pattern_factor": self.kappa,
            "pixels_removed": self.removed or {"misalignment": 0, "motion": 0, "both": 0},
            "frames": [{"path": r.path, "dy_px": r.shift.dy, "dx_px": r.shift.dx, "match_error": r.shift.match_error,
                        "whole_period_shift_px": list(r.integer_shift), "used": r.used, "measured": r.measured,
                        "dy_stderr_px": finite_or_none(r.shift.dy_stderr),
                        "dx_stderr_px": finite_or_none(r.shift.dx_stderr),
                        "method": r.shift.method, "significant": r.significant, "row_gain": r.shift.row_gain}
                       for r in self.record],
        }


class CorrectedMoments:
    """Per-pixel moments with a predicted extra variance (DN², frame-shaped) taken off the variance:
    what the estimate stage reads (``subset``, ``mean``, ``variance``, ``n_frames``, ``shape``)."""

    def __init__(self, moments, extra_variance_dn2: np.ndarray):
        self.moments, self.extra = moments, extra_variance_dn2
        self.n_frames, self.shape = moments.n_frames, moments.shape

    def subset(self, index) -> CorrectedMoments:
        return CorrectedMoments(self.moments.subset(index), self.extra[index])

    def mean(self) -> np.ndarray:
        return self.moments.mean()

    def variance(self) -> np.ndarray:
        return self.moments.variance() - self.extra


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
    from scipy import special  # imported where used: a static burst's run does not need it here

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


def finite_or_none(value: float) -> float | None:
    """``value``, or None (JSON null) when it is not finite."""
    return value if np.isfinite(value) else None


def burst_moved(record: list[FrameAlignment], align: AlignParameters) -> bool:
    """True when a frame was left out or a frame's shift is motion: significant and at least the static
    threshold (False when no frame could be matched at all: then the burst is taken as static)."""
    if nothing_to_match(record):
        return False
    return any(not r.used or (r.significant and max(abs(r.shift.dy), abs(r.shift.dx)) >= align.static_threshold_px)
               for r in record)


def assess(burst: BurstStatistics, record: list[FrameAlignment], align: AlignParameters,
           second_read: bool = False) -> Alignment:
    """For a burst that moved, build the drop mask with the iterated model. ``burst`` holds the aligned
    statistics: from the second read (``second_read``), or from the first when every whole-period
    shift is zero."""
    if not burst_moved(record, align):
        return Alignment(record, static=True, second_read=second_read)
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
    return Alignment(record, static=False, second_read=second_read, drop=drop, extra_variance_dn2=extra,
                     removed=removed,
                     kappa=fixed_pattern_factor([r.integer_shift for r in used]))
