"""The estimation stages' thresholds (binning, fit), apart from the code that uses them: the CLI takes its
option defaults from here without importing the stages (scipy.special and the accumulators: 0.3 s of a
``ptc fit`` start-up).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class BinningParameters:
    """How pixels are binned into photon-transfer points.

    n_bins : number of bins spaced evenly in √signal between the lowest and highest pixel mean;
        fewer when a channel has too few pixels to give each bin ``2·min_pixels_per_bin`` on average.
    min_pixels_per_bin : bins with fewer pixels are dropped.
    outlier_tail_probability : a pixel is rejected from its bin when its variance exceeds the bin
        mean by more than the chi-square(N−1) quantile at this upper-tail probability.
    low_quantile : pixel means below this quantile of a channel are left out (dead pixels).
    texture_sigma : a pixel whose mean differs from its neighbours' by more than this many σ of that
        difference (the temporal σ or the bins' fixed-pattern spread, the larger) is left out of its bin.
    texture_min_sample : a bin sets that spread only when at least this many of its pixels were sampled
        (:func:`departure_spread`); the median absolute deviation of fewer is too rough a scale.
    max_pixels : when set, each channel keeps at most about this many pixels, drawn with a fixed seed
        and stratified by signal (each bin keeps the same share of its quota), to save time.
    seed : the seed of that subsample.
    """

    n_bins: int = 64
    min_pixels_per_bin: int = 200
    outlier_tail_probability: float = 1e-6
    low_quantile: float = 1e-4
    texture_sigma: float = 6.0
    texture_min_sample: int = 50
    max_pixels: int | None = None
    seed: int = 0


@dataclass(frozen=True)
class FitParameters:
    """Thresholds of the fit, each recorded in the result.

    clip_sigma : bins whose pixels come within this many temporal σ of a clip point are dropped.
    preliminary_range : (low, high) fractions of the clip level for the first, guard-setting fit.
    min_points : fewest usable bins for a fit.
    irls_iterations : reweighting passes (weights from the current model).
    quantization_limit_dn : read noise below this (DN) is flagged ``quantization_limited``.
    misfit_sigma : when χ² lies as far in its distribution's upper tail as misfit_sigma standard
        deviations of a normal (:func:`misfit_scale`), standard errors are scaled by √(χ²/dof) and the
        fit is flagged ``model_misfit``.
    snr_reference_fraction : fraction of full well at which SNR is reported.
    fixed_pattern_term : also fit c·signal² (var = a·signal + b + c·signal²): after aligning a
        handheld burst, each scene point is seen by different sensor pixels, so their sensitivity
        spread (PRNU) becomes temporal variance proportional to signal².
    min_slope_sigma : the shot-noise slope a must exceed this many of its standard errors, else the
        channel has too little signal range to measure gain (a dark burst's points, all within a
        fraction of a DN of black, give a slope of either sign by chance).
    clip_collapse_fraction : the data show their clip (:func:`clip_reached`) when a bin within
        ``clip_sigma`` temporal σ of the clip level has a variance below this fraction of the model's.
    dark_signal_sigma : a channel whose every bin lies within this many temporal σ (per frame) of black
        holds no light (:func:`holds_no_light`): a dark burst, said so when no channel can be fitted.
    """

    clip_sigma: float = 4.0
    preliminary_range: tuple[float, float] = (0.05, 0.6)
    min_points: int = 3
    irls_iterations: int = 4
    quantization_limit_dn: float = 0.5
    misfit_sigma: float = 3.0
    snr_reference_fraction: float = 0.18
    fixed_pattern_term: bool = False
    min_slope_sigma: float = 3.0
    clip_collapse_fraction: float = 0.5
    dark_signal_sigma: float = 5.0
