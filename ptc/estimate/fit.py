"""Fit the affine noise model var = a·signal + b to photon-transfer points, and derive the figures.

Weighted least squares with weights 1/Var(bin variance), where for N frames and n pixels

    Var(bin variance) ≈ [2 v²/(N−1) + κ₄/N + a²·v/N] / n,   v = a·x + b (model, floored at 1/12 DN²),

κ₄ = a³·x is the Poisson fourth cumulant in DN⁴ and a²·v/N the effect of the noisy bin mean (x-error).
Weights come from the model, iterated (IRLS), not from the noisy observed variances, which would
bias the fit. Bins whose pixels come within ``clip_sigma`` temporal σ of a clip point (raw 0 below,
the clip level above) are excluded: clipping biases both mean and variance.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from ptc.core.errors import PtcError
from ptc.core.printable import whole
from ptc.core.quantization import QUANTIZATION_VARIANCE_DN2, noise_without_quantization_dn
from ptc.core.results import AffineFit, ChannelResult, Estimate, TransferPoint, estimate
from ptc.estimate.bins import ChannelPoints
from ptc.estimate.parameters import FitParameters

# A variance floor for model weights when the data has no rounding floor (continuous float data), DN².
VARIANCE_FLOOR_DN2 = 1e-30


class FitError(PtcError):
    """The data cannot support a fit (too few usable points, no signal range)."""


def point_variance(x: np.ndarray, n_pixels: np.ndarray, n_frames: int, a: float, b: float,
                   c: float = 0.0, floor_dn2: float = QUANTIZATION_VARIANCE_DN2) -> np.ndarray:
    """Variance (DN⁴) of each bin's mean temporal variance under the model var = a·x + b (+ c·x²),
    the model floored at ``floor_dn2`` (rounding's variance: no variance can be below it)."""
    v = np.maximum(a * x + b + c * x * x, max(floor_dn2, VARIANCE_FLOOR_DN2))
    kappa4 = max(a, 0.0) ** 3 * np.maximum(x, 0.0)
    return (2.0 * v * v / max(n_frames - 1, 1) + kappa4 / n_frames + a * a * v / n_frames) / n_pixels


def weighted_line(x: np.ndarray, y: np.ndarray, var_y: np.ndarray,
                  quadratic: bool = False) -> tuple[np.ndarray, np.ndarray, float]:
    """Weighted least squares of y = a·x + b (+ c·x²); returns ((a, b[, c]), covariance, χ²)."""
    columns = [x, np.ones_like(x)] + ([x * x] if quadratic else [])
    return weighted_design_fit(np.column_stack(columns), y, var_y)


def weighted_design_fit(design: np.ndarray, y: np.ndarray, var_y: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Weighted linear least squares y ≈ design·θ; returns (θ, covariance of θ, χ²)."""
    w = 1.0 / var_y
    normal = design.T @ (design * w[:, None])
    cov = np.linalg.inv(normal)
    theta = cov @ (design.T @ (w * y))
    chi2 = float(np.sum(w * (y - design @ theta) ** 2))
    return theta, cov, chi2


def weighted_slope_through_origin(x: np.ndarray, y: np.ndarray, var_y: np.ndarray) -> tuple[float, float]:
    """Weighted least-squares slope of y = a·x; returns (a, variance of a)."""
    theta, cov, _ = weighted_design_fit(x[:, None], y, var_y)
    return float(theta[0]), float(cov[0, 0])


def fit_points(points: ChannelPoints, params: FitParameters) -> tuple[AffineFit, np.ndarray, np.ndarray]:
    """Fit one channel; returns (fit, mask of bins used, model standard error of each bin's variance)."""
    x, y, n = points.signal_dn, points.variance_dn2, points.n_pixels
    lo, hi = params.preliminary_range
    prelim = (x >= lo * points.clip_high_dn) & (x <= hi * points.clip_high_dn)
    if np.count_nonzero(prelim) < params.min_points:
        prelim = x <= hi * points.clip_high_dn
    if np.count_nonzero(prelim) < params.min_points:
        raise FitError(f"channel {points.name}: only {np.count_nonzero(prelim)} usable photon-transfer points "
                       f"({_signal_span(points)}): too little signal range to fit; the scene needs shadows "
                       f"to highlights (a ramp, a chart) or use a flat-field series")
    floor = points.quantization_variance_dn2
    theta, _, _ = _irls(x[prelim], y[prelim], n[prelim], points.n_frames, params, floor)
    used = prelim
    for _ in range(3):  # the guard depends on the fit, the fit on the guard: settle both
        used = unclipped_bins(points, theta[0], theta[1], params.clip_sigma, _c(theta))
        if np.count_nonzero(used) < params.min_points:
            raise FitError(f"channel {points.name}: only {np.count_nonzero(used)} photon-transfer points clear "
                           f"of clipping ({_signal_span(points)}): too little signal range to fit")
        theta, cov, chi2 = _irls(x[used], y[used], n[used], points.n_frames, params, floor)
    a, b, c = float(theta[0]), float(theta[1]), _c(theta)
    if a <= 0.0:
        raise FitError(f"channel {points.name}: too little signal range to measure gain: no positive "
                       f"shot-noise slope (a = {a:.3g} DN per e-, {_signal_span(points)})")
    if a <= params.min_slope_sigma * math.sqrt(cov[0, 0]):  # the statistical error: misfit is judged below
        raise FitError(f"channel {points.name}: too little signal range to measure gain: the shot-noise slope "
                       f"a = {a:.3g} ± {math.sqrt(cov[0, 0]):.2g} DN per e- is not "
                       f"{params.min_slope_sigma:g} standard errors above 0 ({_signal_span(points)})")
    dof = int(np.count_nonzero(used)) - len(theta)
    flags: list[str] = []
    scale = misfit_scale(chi2, dof, params.misfit_sigma)
    if scale > 1.0:
        flags.append("model_misfit")
        cov = cov * scale
    if b < 0.0:  # refit with b fixed at 0: drop the constant column
        xu = x[used]
        var_y = point_variance(xu, n[used], points.n_frames, a, 0.0, c, floor)
        design = np.column_stack([xu] + ([xu * xu] if params.fixed_pattern_term else []))
        refit, refit_cov, _ = weighted_design_fit(design, y[used], var_y)
        a, b, c = float(refit[0]), 0.0, float(refit[1]) if params.fixed_pattern_term else 0.0
        b_var = cov[1, 1]
        cov = np.zeros_like(cov)
        cov[0, 0], cov[1, 1] = refit_cov[0, 0] * scale, b_var
        if params.fixed_pattern_term:
            cov[2, 2] = refit_cov[1, 1] * scale
        flags.append("read_noise_clamped_at_zero")
    stderr = np.sqrt(point_variance(x, n, points.n_frames, a, b, c, floor))
    fit = AffineFit(a=a, b=b, cov=cov[:2, :2].tolist(), chi2=chi2, dof=dof,
                    signal_range_dn=(float(points.bin_low_dn[used].min()), float(points.bin_high_dn[used].max())),
                    flags=flags, c=c, c_stderr=float(np.sqrt(cov[2, 2])) if len(theta) == 3 else 0.0)
    return fit, used, stderr


def _c(theta: np.ndarray) -> float:
    """The signal² coefficient of a fit (0 for the plain affine model)."""
    return float(theta[2]) if len(theta) == 3 else 0.0


def _signal_span(points: ChannelPoints) -> str:
    """For messages: where the binned signal lies relative to the clip level."""
    if points.signal_dn.size == 0:
        return "no bin has enough pixels"
    return (f"binned signal {whole(points.signal_dn.min())}–{whole(points.signal_dn.max())} DN above black, "
            f"clip level {whole(points.clip_high_dn)} DN")


def holds_no_light(points: ChannelPoints, sigmas: float) -> bool:
    """True when every bin's signal lies within ``sigmas`` temporal σ (per frame, the bins' median) of black."""
    if points.signal_dn.size == 0:
        return False
    sigma = math.sqrt(max(float(np.median(points.variance_dn2)), QUANTIZATION_VARIANCE_DN2))
    return float(np.max(np.abs(points.signal_dn))) < sigmas * sigma


def unclipped_bins(points: ChannelPoints, a: float, b: float, clip_sigma: float, c: float = 0.0) -> np.ndarray:
    """Bins whose whole pixel range stays ``clip_sigma`` temporal σ (per frame) inside both clip points."""
    def sigma(s: np.ndarray) -> np.ndarray:
        return np.sqrt(np.maximum(a * s + b + c * s * s, points.quantization_variance_dn2))

    low_ok = points.bin_low_dn - clip_sigma * sigma(points.bin_low_dn) > points.clip_low_dn
    high_ok = points.bin_high_dn + clip_sigma * sigma(points.bin_high_dn) < points.clip_high_dn
    return low_ok & high_ok


def clip_reached(points: ChannelPoints, fit: AffineFit, params: FitParameters) -> bool:
    """Whether the channel's data show their clip: some bin within ``clip_sigma`` temporal σ (per frame) of
    the clip level whose variance collapsed below ``clip_collapse_fraction`` of the fitted model (clipped
    pixels keep at most the noise added after the clip). When the clip level is only the highest pixel
    mean seen and no bin collapsed, the scene never reached the clip: the full well is a lower limit."""
    def model(s: np.ndarray) -> np.ndarray:
        return np.maximum(fit.a * s + fit.b + fit.c * s * s, points.quantization_variance_dn2)

    top = points.clip_high_dn
    near = points.bin_high_dn + params.clip_sigma * np.sqrt(model(points.bin_high_dn)) >= top
    return bool(np.any(near & (points.variance_dn2 < params.clip_collapse_fraction * model(points.signal_dn))))


def _irls(x, y, n, n_frames, params: FitParameters, floor_dn2: float):
    quadratic = params.fixed_pattern_term
    theta, cov, chi2 = weighted_line(x, y, np.maximum(y, max(floor_dn2, VARIANCE_FLOOR_DN2)) ** 2 / n, quadratic)
    for _ in range(params.irls_iterations):
        theta, cov, chi2 = weighted_line(x, y, point_variance(x, n, n_frames, theta[0], theta[1], _c(theta),
                                                              floor_dn2), quadratic)
    return theta, cov, chi2


def misfit_scale(chi2: float, dof: int, misfit_sigma: float) -> float:
    """χ²/dof when a fit's χ² (``dof`` degrees of freedom) lies as far in the upper tail of the χ²
    distribution as ``misfit_sigma`` standard deviations do in a normal's (its survival probability below
    Φ(−misfit_sigma): 0.135 % for 3), else 1 — the factor by which the fit's covariance is scaled. The
    tail itself, not the normal approximation χ²/dof > 1 + σ·√(2/dof): at 14 degrees of freedom that
    approximation is a 0.8 % tail, and four channels' fits flagged 5 % of ideal simulated bursts."""
    if dof <= 0:
        return 1.0
    from scipy.special import chdtrc, ndtr  # not at start-up (:func:`ptc.estimate.bins.outlier_ratios`)

    return chi2 / dof if float(chdtrc(dof, chi2)) < float(ndtr(-misfit_sigma)) else 1.0


def combine_fits(fits: list[AffineFit], misfit_sigma: float) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Inverse-covariance weighted mean of several channels' (a, b); returns (θ, cov, flags).

    When the channels disagree beyond their errors (χ² test as in :class:`FitParameters`),
    the covariance is scaled by χ²/dof and ``channels_disagree`` is flagged.
    """
    thetas = [np.array([f.a, f.b]) for f in fits]
    infos = [np.linalg.inv(np.asarray(f.cov)) for f in fits]
    cov = np.linalg.inv(sum(infos))
    theta = cov @ sum(i @ t for i, t in zip(infos, thetas))
    flags: list[str] = []
    if len(fits) > 1:
        chi2 = float(sum((t - theta) @ i @ (t - theta) for i, t in zip(infos, thetas)))
        scale = misfit_scale(chi2, 2 * (len(fits) - 1), misfit_sigma)
        if scale > 1.0:
            cov = cov * scale
            flags.append("channels_disagree")
    return theta, cov, flags


def propagate(func: Callable[[float, float], float], theta: np.ndarray, cov: np.ndarray) -> tuple[float, float]:
    """Value and delta-method standard error of ``func(a, b)`` given (a, b) and their covariance."""
    value = func(theta[0], theta[1])
    grad = np.zeros(2)
    for i in range(2):
        h = 1e-6 * max(abs(theta[i]), math.sqrt(abs(cov[i][i])), 1e-12)
        up, down = np.array(theta, dtype=float), np.array(theta, dtype=float)
        up[i] += h
        down[i] -= h
        grad[i] = (func(*up) - func(*down)) / (2.0 * h)
    with np.errstate(invalid="ignore"):  # a figure undefined here (e.g. DR of a clamped read noise): NaN error
        variance = float(grad @ np.asarray(cov) @ grad)
    return float(value), math.sqrt(max(variance, 0.0)) if math.isfinite(variance) else math.nan


def derived_estimates(theta: np.ndarray, cov: np.ndarray, clip_signal_dn: float, white_signal_dn: float,
                      params: FitParameters, fit_flags: list[str] = (),
                      quantization_dn2: float = QUANTIZATION_VARIANCE_DN2) -> dict[str, Estimate]:
    """Gain, read noise, noise floor, full well, dynamic range and SNR from (a, b) and the clip level.

    ``clip_signal_dn`` is the black-subtracted level where the data clips; ``white_signal_dn`` the
    black-subtracted white level (used only to say where the clip level came from). Read noise is
    √(b − ``quantization_dn2``): rounding's variance (1/12 DN² for integer data, 0 for float) removed;
    only data with rounding can be ``quantization_limited``.
    """
    def read_dn(a, b):
        return noise_without_quantization_dn(b, quantization_dn2)

    def floor_e(a, b):
        return math.sqrt(max(b, 0.0)) / a

    def full_well(a, b):
        return clip_signal_dn / a

    def dr_stops(a, b):
        return math.log2(full_well(a, b) / floor_e(a, b)) if b > 0 else math.inf

    def snr_db(a, b):
        s = params.snr_reference_fraction * full_well(a, b)
        return 20.0 * math.log10(s / math.sqrt(s + floor_e(a, b) ** 2))

    formulas = {
        "gain_e_per_dn": lambda a, b: 1.0 / a,
        "read_noise_dn": read_dn,
        "read_noise_e": lambda a, b: read_dn(a, b) / a,
        "noise_floor_e": floor_e,
        "full_well_e": full_well,
        "dynamic_range_stops": dr_stops,
        "dynamic_range_db": lambda a, b: 20.0 * math.log10(2.0) * dr_stops(a, b),
        "snr_18pct_db": snr_db,
    }
    shared = [f for f in fit_flags if f in ("model_misfit", "channels_disagree")]
    flags: dict[str, list[str]] = {key: list(shared) for key in formulas}
    if quantization_dn2 > 0.0 and read_dn(*theta) < params.quantization_limit_dn:
        for key in ("read_noise_dn", "read_noise_e"):
            flags[key].append("quantization_limited")
    if "read_noise_clamped_at_zero" in fit_flags:
        for key in ("read_noise_dn", "read_noise_e", "noise_floor_e", "dynamic_range_stops", "dynamic_range_db"):
            flags[key].append("read_noise_clamped_at_zero")
    flags["full_well_e"].append("from_white_level" if clip_signal_dn >= white_signal_dn - 0.5
                                else "from_highest_signal")
    out = {}
    for key, func in formulas.items():
        value, stderr = propagate(func, theta, cov)
        out[key] = estimate(key, value, stderr, flags[key])
    return out


def fit_channel(points: ChannelPoints, params: FitParameters) -> ChannelResult:
    """Fit one channel's points and derive its figures: the per-channel part of a result."""
    fit, used, stderr = fit_points(points, params)
    estimates = derived_estimates(np.array([fit.a, fit.b]), np.asarray(fit.cov), points.clip_high_dn,
                                  points.white_dn - points.black_dn, params, fit.flags,
                                  points.quantization_variance_dn2)
    return ChannelResult(
        name=points.name, estimates=estimates, black_level_dn=points.black_dn,
        clip_level_dn=points.clip_high_dn + points.black_dn, n_pixels=points.total_pixels, fit=fit,
        points=[TransferPoint(float(x), float(v), float(s), int(n), int(r), float(lo), float(hi), bool(u))
                for x, v, s, n, r, lo, hi, u in zip(points.signal_dn, points.variance_dn2, stderr, points.n_pixels,
                                                   points.n_rejected, points.bin_low_dn, points.bin_high_dn, used)],
    )


def combined_signal2_term(fits: list[AffineFit]) -> tuple[float, float]:
    """The channels' c (signal² coefficient) together, inverse-variance weighted, and its standard error.

    (0, NaN) when no channel fitted the term.
    """
    fitted = [f for f in fits if f.c_stderr > 0]
    if not fitted:
        return 0.0, math.nan
    weights = [1.0 / f.c_stderr ** 2 for f in fitted]
    return sum(w * f.c for w, f in zip(weights, fitted)) / sum(weights), 1.0 / math.sqrt(sum(weights))
