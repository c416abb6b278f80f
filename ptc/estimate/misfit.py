"""Errors that stay honest when the noise model does not fit (``model_misfit``).

A misfit's √(χ²/dof) scaling widens a statistical error but does not cover the model error: a curved or
distorted photon-transfer curve moves the fitted slope and intercept by a fixed amount however many pixels
there are. That model error shows as a dependence of the figures on the range fitted, so every figure is
also derived from a fit of the lower and one of the upper half (by signal) of each channel's points used
(:func:`range_spread`); half the difference (for the intercept's figures: the whole fit's difference from the
lower half's) is added to its error in quadrature (flag ``misfit_range_spread``). A figure is withheld (value and error NaN, flag ``withheld_model_misfit``, listed
with the reason in ``inputs.misfit``) when that spread exceeds ``withhold_fraction`` of its value, when a
half cannot be fitted, when it is no measurement (a read noise at 0: clamped, or the intercept below the
rounding's variance), when a full well is only the highest signal of data that never clip
(``clip_not_reached``), or when a figure it is built on is withheld (:data:`DEPENDS_ON`).

Measured on the simulated cases of the test suite that raise ``model_misfit`` (docs/accuracy.md,
tests/test_misfit_honest.py).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from ptc.core.results import Estimate
from ptc.estimate.fit import FitError, FitParameters, combine_fits, derived_estimates, fit_points

#: The figures the half fits give (those of :func:`ptc.estimate.fit.derived_estimates`).
MISFIT_BOUNDED = ("gain_e_per_dn", "read_noise_dn", "read_noise_e", "noise_floor_e", "full_well_e",
                  "dynamic_range_stops", "dynamic_range_db", "snr_18pct_db")

#: What each figure is built on: withheld with it.
DEPENDS_ON = {
    "read_noise_e": ("gain_e_per_dn", "read_noise_dn"),
    "noise_floor_e": ("gain_e_per_dn", "read_noise_dn"),
    "full_well_e": ("gain_e_per_dn",),
    "dynamic_range_stops": ("full_well_e", "noise_floor_e"),
    "dynamic_range_db": ("dynamic_range_stops",),
    "snr_18pct_db": ("full_well_e", "noise_floor_e"),
}

#: The figures of the intercept (read noise and what is built on it).
INTERCEPT_KEYS = ("read_noise_dn", "read_noise_e", "noise_floor_e", "dynamic_range_stops", "dynamic_range_db")

#: Read-noise figures that are no measurement at 0 (clamped, or the intercept below rounding's variance).
READ_NOISE_KEYS = ("read_noise_dn", "read_noise_e")


def bins_subset(points, keep: np.ndarray):
    """The channel's points with only the bins ``keep`` marks (every per-bin array cut alike)."""
    n = len(keep)
    return replace(points, **{name: value[keep] for name, value in vars(points).items()
                              if isinstance(value, np.ndarray) and value.shape[:1] == (n,)})


def model_error(low: Estimate, high: Estimate) -> float:
    """Half the difference of the two fits' values (the model error a misfit makes shows as a dependence
    on the range fitted; their statistical errors are not subtracted: the misfit test already says the
    scatter is more than statistical)."""
    return abs(low.value - high.value) / 2.0


def range_spread(points: list, used: list[np.ndarray], fit_params: FitParameters, clip_signal_dn: float,
                 white_signal_dn: float, quantization_dn2: float,
                 whole: dict[str, Estimate] | None = None) -> dict[str, float] | None:
    """The model error of each figure from a fit of the lower and one of the upper half (by signal) of every
    channel's points used (``used``: a mask over each channel's points), the halves' fits combined over the
    channels as the whole fit is; units of each figure. None when a half is too small to fit.

    The figures of the intercept (:data:`INTERCEPT_KEYS`) take, with ``whole`` (the whole fit's figures), the
    difference between the whole fit and the lower half instead: the upper half's intercept is an
    extrapolation over the whole range whose noise alone would swamp them (it withheld the read noise of 2 of
    40 static phone-base ramps with a chance misfit); the lower half is where the intercept is measured."""
    halves = []
    fit_half = replace(fit_params, preliminary_range=(0.0, 1.0))  # a half is its own preliminary range
    for lower in (True, False):
        fits = []
        for p, mask in zip(points, used):
            index = np.flatnonzero(mask)
            if index.size < 2 * fit_params.min_points:
                return None
            keep = np.zeros(len(mask), dtype=bool)
            keep[index[:index.size // 2] if lower else index[index.size // 2:]] = True
            try:
                fits.append(fit_points(bins_subset(p, keep), fit_half)[0])
            except FitError:
                return None
        theta, cov, _ = combine_fits(fits, fit_params.misfit_sigma)
        halves.append(derived_estimates(theta, cov, clip_signal_dn, white_signal_dn, fit_params, [], quantization_dn2))
    low, high = halves
    spread = {key: model_error(low[key], high[key]) for key in low
              if key in high and math.isfinite(low[key].value) and math.isfinite(high[key].value)}
    if whole is not None:  # the intercept's figures: the whole fit against its least extrapolated half
        for key in INTERCEPT_KEYS:
            if key in whole and key in low and math.isfinite(whole[key].value) and math.isfinite(low[key].value):
                spread[key] = abs(whole[key].value - low[key].value)
    return spread


def no_measurement(key: str, estimate: Estimate) -> bool:
    """A read noise at 0 (clamped, or the intercept below the rounding's variance) is no measurement."""
    return "read_noise_clamped_at_zero" in estimate.flags or (key in READ_NOISE_KEYS and estimate.value <= 0.0)


def widen_for_misfit(summary: dict[str, Estimate], spread: dict[str, float] | None, withhold_fraction: float) -> dict:
    """Under ``model_misfit``: add the range spread to the standard error of each figure of ``MISFIT_BOUNDED``
    in quadrature (flag ``misfit_range_spread``), or withhold it (module doc). Returns the ``inputs.misfit``
    record (the spread, the figures withheld and why)."""
    reasons: dict[str, str] = {}
    for key in MISFIT_BOUNDED:
        estimate = summary.get(key)
        if estimate is None or "model_misfit" not in estimate.flags or math.isnan(estimate.value):
            continue
        s = None if spread is None else spread.get(key)
        built_on = [k for k in DEPENDS_ON.get(key, ()) if k in reasons]
        if built_on:
            reasons[key] = f"built on {', '.join(built_on)}, withheld"
        elif no_measurement(key, estimate):
            reasons[key] = "read noise at 0 (clamped or below the rounding's variance): no measurement"
        elif key == "full_well_e" and "clip_not_reached" in estimate.flags:
            reasons[key] = "the data never show the clip: the highest signal seen is a lower limit"
        elif s is None:
            reasons[key] = "the halves of the range could not be fitted: the model error is unknown"
        elif s > withhold_fraction * abs(estimate.value):
            reasons[key] = f"the model error ({s:.3g}) exceeds {withhold_fraction:g} of the value"
        else:
            estimate.stderr = math.hypot(estimate.stderr, s)
            estimate.flags.append("misfit_range_spread")
            continue
        estimate.value, estimate.stderr = math.nan, math.nan
        estimate.flags.append("withheld_model_misfit")
    return {"range_spread": spread, "withheld": list(reasons), "reasons": reasons,
            "withhold_fraction": withhold_fraction,
            "note": "the model does not fit (χ²/dof too large): each figure's error includes half the difference "
                    "between fits of the lower and upper half of the points; figures whose model error exceeds "
                    "the withhold fraction of their value, that are no measurement, or that are built on a "
                    "withheld figure are withheld"}


def withhold_dependents(estimates: dict[str, Estimate], record: dict, basis: str = "gain_e_per_dn") -> None:
    """After ``basis`` was withheld (:func:`widen_for_misfit`): flag every other figure that became NaN through
    it (in e-, or built on K: saturation capacity, dark noise, DSNU, quantum efficiency …) as withheld and
    give the reason in ``record`` (the ``inputs.misfit`` record; in place). Figures not measured keep their
    own flag."""
    if basis not in record["reasons"]:
        return
    for key, estimate in estimates.items():
        if (key in record["reasons"] or not math.isnan(estimate.value) or "not_measured" in estimate.flags
                or "withheld_model_misfit" in estimate.flags):
            continue
        estimate.flags.append("withheld_model_misfit")
        record["reasons"][key] = f"built on {basis}, withheld"
        record["withheld"].append(key)
