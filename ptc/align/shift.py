"""Align a handheld burst without resampling, and mask the pixels that motion still corrupts.

The photon-transfer statistics need every pixel's frames to see the same scene point. This module

1. **detects** the camera's displacement of each frame against the first, with its standard error, by
   two methods: cross-correlation of binned planes refined on a central full-resolution window (scenes
   with edges, star fields), and least squares on the image gradient over the whole frame, coarse to
   fine (smooth scenes: a defocused wall, a diffuser, vignetting). The one that matches the frames
   better is kept; its standard error comes from the scene's own gradient content and the noise
   (:func:`gradient_fit`). A shift counts as motion only when it is significant
   (:func:`detection_plane`, :func:`estimate_shift`, :func:`is_static`);
2. **aligns** by whole CFA periods only — a crop, never an interpolation, so no pixel's noise is mixed
   with its neighbours' (interpolation shrinks variance) and every pixel keeps its colour
   (:func:`integer_cfa_shift`, :func:`common_crop` / :func:`burst_crop`, :func:`aligned_view`);
3. **predicts** what is left: the residual sub-pixel shift δ adds ≈ (δ·∇I)² of variance where the
   scene has gradients (:func:`misalignment_variance`, :func:`misalignment_mask`), and the sensor's
   fixed pattern, now seen through different pixels in different frames, adds κ·σ²_PRNU·μ²
   (:func:`fixed_pattern_factor`);
4. **masks local motion** (moving objects) by a χ² test of each pixel's variance against the model
   (:func:`motion_mask`).

Conventions: a shift ``(dy, dx)`` is the displacement of the scene in a frame relative to the first
frame, in full-resolution pixels: scene content at ``(y, x)`` in the first frame lies at
``(y + dy, x + dx)`` in this one. Arrays are full-resolution mosaics (``Frame.pixels`` layout); signals
are black-subtracted DN, variances DN².

scipy.fft, scipy.ndimage and scikit-image's registration are imported where they are used (0.1 s of
start-up together, which a static burst measured by the gradient method never needs).
"""

from __future__ import annotations

import math
import threading
import warnings
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from functools import lru_cache

import numpy as np
from threadpoolctl import threadpool_limits

from ptc.accumulate.kernels import compiled_block_means, compiled_resample, wait_for_kernels
from ptc.core.cfa import channel_positions
from ptc.core.frame import Frame, FrameInfo
from ptc.estimate.bins import outlier_ratios

GREEN_CHANNELS = ("Gr", "Gb")
TAPER = 0.25  # Tukey taper of the detection planes: the outer 12.5 % of each side
SIGNAL_GRID = 64  # signal levels at which the motion test's non-Gaussian threshold is computed
# The shift's covariance is cluster-robust over this many × this many tiles of the plane: a misfit that
# is correlated in space (a moving object, a changing sky) widens it, as independent noise would not.
COVARIANCE_TILES = 8


@dataclass(frozen=True)
class AlignParameters:
    """Every threshold of alignment, with its default; record it in the result.

    detection_px : the coarse detection plane is binned until its long side is about this many pixels.
    fine_window_px : side of the central refinement window, in fine-plane pixels (one CFA period each).
    upsample_factor : refinement of the fine window's correlation peak, 1/upsample_factor of a
        fine-plane pixel (one CFA period).
    static_threshold_px : a burst whose every shift component is below this (full-resolution pixels)
        is static (tripod): alignment and the misalignment mask are skipped.
    max_shift_px : largest camera shift accepted (full-resolution pixels); frames beyond it are dropped.
    max_match_error : recorded for compatibility only: whether a frame was measured is now decided by
        its shift's standard error (a star field on a noisy sky has a match error near 0.9 and a shift
        known to 0.05 px), not by the correlation's match error, which the result still records.
    misalignment_fraction : a pixel is masked where the predicted misalignment variance exceeds this
        fraction of its predicted shot + read variance.
    motion_tail_probability : a pixel is masked as moving where its variance is this improbable
        (χ² upper tail, N−1 degrees of freedom) under the model.
    motion_dilation_px : radius (full-resolution pixels) by which the motion mask is grown, to catch
        the fringes of a moving object whose excess variance is below the threshold.
    shift_significance_sigma : a shift is motion only where a component exceeds this many of its
        standard errors (and ``static_threshold_px``); an insignificant shift gets the whole-period shift 0.
    shift_floor_px : systematic error of either estimate, added in quadrature to its statistical
        standard error (correlation on sharp edges aliased in the 2-px green plane: rms 0.05 px; the
        gradient method on smooth scenes: errors to 0.08 px, mean −0.04 px, measured on the simulator).
    gradient_min_side_px : the gradient method's coarsest plane has about this many pixels on its long side.
    gradient_iterations : most Gauss–Newton steps per plane of the gradient method.
    gradient_tolerance : the iteration stops when a step is below this fraction of a plane pixel.
    gradient_noise_share : a plane is not used when more than this share of its gradient power is noise
        (the estimate would be dominated by the noise correction).
    rigid_tolerance_px : a burst that moved is reported as not moving as one translation (rotation,
        distortion, or too little to align on) when a moved frame's shift has a standard error above this.
    row_gain_sigma : a significant shift is taken for a per-row gain change (rolling-shutter flicker
        bands, which move from frame to frame like a vertical shift of stripes) when a gain and offset per
        row match the frame to the first one better than the shift does by more than this many standard
        errors of the mismatch (:func:`row_gain_explains`); the shift is then measured again on planes
        whose rows are each divided by their mean (:func:`rows_normalized`).
    """

    detection_px: int = 768
    fine_window_px: int = 512
    upsample_factor: int = 50
    static_threshold_px: float = 0.1
    max_shift_px: float = 16.0
    max_match_error: float = 0.5
    misalignment_fraction: float = 0.05
    motion_tail_probability: float = 1e-6
    motion_dilation_px: int = 3
    shift_significance_sigma: float = 4.0
    shift_floor_px: float = 0.05
    gradient_min_side_px: int = 24
    gradient_iterations: int = 12
    gradient_tolerance: float = 1e-3
    gradient_noise_share: float = 0.05
    rigid_tolerance_px: float = 0.25
    row_gain_sigma: float = 2.0


@dataclass(frozen=True, slots=True)
class Shift:
    """The displacement of one frame against the first, with its standard error.

    dy, dx : full-resolution pixels (sub-pixel).
    match_error : scikit-image's translation-invariant normalized RMS error of the correlation match
        (dimensionless; 0 = identical planes, near 1 = nothing in common).
    dy_stderr, dx_stderr : standard errors of dy, dx, full-resolution pixels (0 for the reference frame
        and for shifts given exactly; NaN when the scene holds no information on the shift).
    method : ``"correlation"`` or ``"gradient"`` (which estimate was kept), ``"reference"`` for the first frame.
    row_gain : the frame differed from the first by a gain per row (flicker bands), so the shift was
        measured on planes whose rows are each divided by their mean (:func:`estimate_shift`).
    """

    dy: float
    dx: float
    match_error: float
    dy_stderr: float = 0.0
    dx_stderr: float = 0.0
    method: str = "correlation"
    row_gain: bool = False

    def as_array(self) -> np.ndarray:
        return np.array([self.dy, self.dx])

    @property
    def known(self) -> bool:
        """True when both standard errors are finite (the scene told something about the shift)."""
        return math.isfinite(self.dy_stderr) and math.isfinite(self.dx_stderr)

    def significant(self, sigma: float) -> bool:
        """True when a component exceeds ``sigma`` of its standard error (False when not known)."""
        return self.known and (abs(self.dy) > sigma * self.dy_stderr or abs(self.dx) > sigma * self.dx_stderr)


REFERENCE_SHIFT = Shift(0.0, 0.0, 0.0, 0.0, 0.0, "reference")


@dataclass(frozen=True)
class Crop:
    """The region every aligned frame is cut to: rows ``y0 + dy … y0 + dy + height`` (same for x).

    y0, x0 are multiples of the CFA period, so an aligned frame keeps the first frame's CFA layout.
    """

    y0: int
    x0: int
    height: int
    width: int


# --- detection -------------------------------------------------------------------------------------------

def detection_bin_px(shape: tuple[int, int], period: tuple[int, int], target_px: int) -> int:
    """Full-resolution pixels per detection-plane pixel: a multiple of the CFA period (the larger side)."""
    step = max(period)
    return step * max(1, round(max(shape) / (step * target_px)))


def detection_positions(info: FrameInfo) -> list[tuple[int, int]]:
    """Tile positions the detection planes use: the greens of a Bayer tile, else every position."""
    green = [ch for ch, name in enumerate(info.channel_names) if name in GREEN_CHANNELS]
    wanted = green or range(len(info.channel_names))
    return [p for ch in wanted for p in channel_positions(info)[ch]]


def detection_plane(pixels: np.ndarray, info: FrameInfo, bin_px: int) -> np.ndarray:
    """The fine detection plane: float32, shape ``(height // bin_px, width // bin_px)``, DN.

    Each plane pixel is the sum over the tile positions used (greens for Bayer, all for mono and other
    CFAs) of their mean in a ``bin_px × bin_px`` block (non-finite values left out); ``bin_px`` must
    be a multiple of the CFA period. Black is not subtracted (the correlation ignores the mean).
    """
    rows, cols = info.period
    if bin_px % rows or bin_px % cols:
        raise ValueError(f"bin of {bin_px} px is not a multiple of the CFA period {rows}×{cols}")
    h, w = pixels.shape[0] // bin_px, pixels.shape[1] // bin_px
    blocks = finite_or_nan(pixels[:h * bin_px, :w * bin_px]).reshape(h, bin_px // rows, rows, w, bin_px // cols, cols)
    positions = detection_positions(info)
    plane = np.zeros((h, w), dtype=np.float32)
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN block: filled below
        for r, c in positions:
            part = blocks[:, :, r, :, :, c]
            plane += np.nanmean(part, axis=(1, 3), dtype=np.float32) if part.dtype.kind == "f" \
                else part.sum(axis=(1, 3), dtype=np.float32) / (part.shape[1] * part.shape[3])
    return filled(plane)


def block_plane(pixels: np.ndarray, bin_px: int) -> np.ndarray:
    """Mean of every pixel of each ``bin_px × bin_px`` block, float32, DN, shape ``(height // bin_px,
    width // bin_px)``; non-finite values are filled from their neighbours (:func:`filled`).

    ``bin_px`` is a multiple of the CFA period, so every block holds the same CFA positions: a
    luminance plane whose content moves with the scene (the whole frame's light, stars included). Rows
    are summed first (contiguous reads), then columns. An integer frame takes one compiled pass where
    numba has loaded it (:func:`ptc.accumulate.kernels.compiled_block_means`: the same float32 sums).
    """
    h, w = pixels.shape[0] // bin_px, pixels.shape[1] // bin_px
    kernel = compiled_block_means(pixels)
    if kernel is not None:
        plane = np.empty((h, w), dtype=np.float32)
        kernel(pixels, bin_px, plane)
        return plane
    source = finite_or_nan(pixels[:h * bin_px, :w * bin_px])
    rows = source[0::bin_px].astype(np.float32)
    for k in range(1, bin_px):
        rows += source[k::bin_px]
    plane = rows[:, 0::bin_px].copy()
    for k in range(1, bin_px):
        plane += rows[:, k::bin_px]
    plane /= bin_px * bin_px
    return filled(plane)


def finite_or_nan(pixels: np.ndarray) -> np.ndarray:
    """``pixels`` with ±Inf made NaN (float data; integer data is returned as it is)."""
    if pixels.dtype.kind != "f":
        return pixels
    return np.where(np.isinf(pixels), np.nan, pixels)


def filled(plane: np.ndarray) -> np.ndarray:
    """A detection plane with its NaN pixels (non-finite raw values) set to the mean of their finite
    neighbours (3 × 3, normalized convolution; the plane's mean where none is), so a bad pixel is no
    spike for the correlation to lock on (all 0 when nothing is finite)."""
    missing = np.isnan(plane)
    if not missing.any():
        return plane
    if missing.all():
        return np.zeros_like(plane)
    valid = (~missing).astype(np.float32)
    values = np.where(missing, 0.0, plane).astype(np.float32)
    from scipy import ndimage

    with np.errstate(invalid="ignore", divide="ignore"):
        local = ndimage.uniform_filter(values, 3, mode="nearest") / ndimage.uniform_filter(valid, 3, mode="nearest")
    plane[missing] = np.where(np.isfinite(local), local, np.nanmean(plane))[missing]
    return plane


def tukey_window(shape: tuple[int, int], alpha: float = TAPER) -> np.ndarray:
    """A 2-D Tukey window: flat inside, cosine-tapered over ``alpha``/2 of each side (dimensionless)."""
    return _tukey(tuple(shape), alpha)


@lru_cache(maxsize=8)
def _tukey(shape: tuple[int, int], alpha: float) -> np.ndarray:
    return np.outer(tukey_1d(shape[0], alpha), tukey_1d(shape[1], alpha)).astype(np.float32)


def tukey_1d(n: int, alpha: float) -> np.ndarray:
    """The symmetric Tukey (tapered cosine) window of ``n`` points, as ``scipy.signal.windows.tukey``
    defines it (written out here: importing scipy.signal costs ``ptc fit`` 0.4 s of start-up)."""
    if n <= 1 or alpha <= 0:
        return np.ones(max(n, 0))
    x = np.linspace(0.0, 1.0, n)
    edge = alpha / 2.0
    window = np.ones(n)
    rising, falling = x < edge, x > 1.0 - edge
    window[rising] = 0.5 * (1.0 + np.cos(np.pi * (x[rising] / edge - 1.0)))
    window[falling] = 0.5 * (1.0 + np.cos(np.pi * ((x[falling] - 1.0) / edge + 1.0)))
    return window


def tapered(plane: np.ndarray) -> np.ndarray:
    """A detection plane less its mean, its borders tapered (no wrap-around edges in the FFT)."""
    return (plane - plane.mean()) * tukey_window(plane.shape)


def plane_spectrum(plane: np.ndarray) -> np.ndarray:
    """FFT of a :func:`tapered` detection plane (the full complex spectrum scikit-image's
    refinement works on)."""
    from scipy import fft

    return fft.fft2(tapered(plane), workers=1)


def coarse_spectrum(plane: np.ndarray) -> np.ndarray:
    """Real-input FFT (half spectrum: half the work) of a :func:`tapered` coarse plane."""
    from scipy import fft

    return fft.rfft2(tapered(plane), workers=1)


def correlate(reference: np.ndarray, moving: np.ndarray, upsample_factor: int) -> tuple[np.ndarray, float]:
    """Displacement (dy, dx) of ``moving``'s content against ``reference``'s, in their pixels, and the match error.

    Either argument may be a precomputed :func:`plane_spectrum` (complex) or a real plane.
    """
    from skimage.registration import phase_cross_correlation

    spectra = [p if np.iscomplexobj(p) else plane_spectrum(p) for p in (reference, moving)]
    # Cross-correlation, not phase normalization: whitening lifts the noisy, aliased high frequencies.
    shift, error, _ = phase_cross_correlation(*spectra, space="fourier", upsample_factor=upsample_factor,
                                              normalization=None)
    # scikit-image returns the shift that registers the moving plane onto the reference: minus ours.
    return -np.asarray(shift, dtype=np.float64), float(error)


def correlation_peak(reference_spectrum: np.ndarray, moving_spectrum: np.ndarray, shape: tuple[int, int]
                     ) -> np.ndarray:
    """Whole-pixel displacement (dy, dx) of the moving plane's content: the cross-correlation maximum.

    The spectra are :func:`coarse_spectrum` half spectra of planes of ``shape``."""
    from scipy import fft

    product = moving_spectrum * reference_spectrum.conj()
    correlation = np.abs(fft.irfft2(product, s=shape, workers=1))
    peak = np.array(np.unravel_index(np.argmax(correlation), correlation.shape), dtype=np.float64)
    size = np.array(correlation.shape)
    return np.where(peak > size // 2, peak - size, peak)


# --- the gradient method: least squares on the image gradient ----------------------------------------

@dataclass(frozen=True)
class GradientLevel:
    """One plane of the reference frame for the gradient method.

    bin_px : full-resolution pixels per plane pixel.
    plane : the reference plane, float64, DN.
    gy, gx : its gradient (central differences), DN per plane pixel.
    """

    bin_px: int
    plane: np.ndarray
    gy: np.ndarray
    gx: np.ndarray
    _designs: dict = field(default_factory=dict, repr=False, compare=False)

    def design(self, margin: int) -> tuple[np.ndarray, np.ndarray]:
        """The design matrix of :func:`gradient_fit` as 4 contiguous columns (4, h·w) over the interior
        ``margin`` plane pixels in from each side, and its normal matrix (4 × 4); computed once per margin."""
        if margin not in self._designs:
            inner = (slice(margin, self.plane.shape[0] - margin), slice(margin, self.plane.shape[1] - margin))
            reference = self.plane[inner]
            columns = np.stack([self.gy[inner].ravel(), self.gx[inner].ravel(), (reference.mean() - reference).ravel(),
                                -np.ones(reference.size)])
            self._designs[margin] = (columns, columns @ columns.T)
        return self._designs[margin]


@dataclass(frozen=True)
class GradientFit:
    """A translation from least squares on the gradient of one plane, in that plane's pixels.

    shift : (dy, dx), plane pixels. cov : its 2 × 2 covariance, plane pixels² (cluster-robust over
    tiles: counts spatially correlated misfit, such as a moving object that pulls a least-squares fit).
    independent_cov : the same for independent residuals (the precision the scene's gradient content
    and the noise allow an estimator that is not pulled by the misfit, such as the correlation peak).
    residual_variance : variance per plane pixel of the frames' difference after the fit, DN².
    noise_share : the share of the reference gradient's power (smaller eigenvalue) that is noise.
    mismatch : variance per plane pixel of the frames' difference at ``shift`` itself (only gain and
        offset fitted), DN²: how well this shift matches the frames.
    """

    shift: np.ndarray
    cov: np.ndarray
    independent_cov: np.ndarray
    residual_variance: float
    noise_share: float
    mismatch: float


def gradient_level(plane: np.ndarray, bin_px: int) -> GradientLevel:
    """A reference plane and its gradient."""
    plane = np.asarray(plane, dtype=np.float64)
    gy, gx = np.gradient(plane)
    return GradientLevel(bin_px, plane, gy, gx)


def pyramid(plane: np.ndarray, bin_px: int, min_side_px: int) -> list[tuple[np.ndarray, int]]:
    """``(plane, bin_px)`` of a plane and its 2 × 2 means, finest first, down to ``min_side_px`` on the long side."""
    levels = [(np.asarray(plane, dtype=np.float64), bin_px)]
    while max(levels[-1][0].shape) // 2 >= min_side_px and min(levels[-1][0].shape) // 2 >= 8:
        top, b = levels[-1]
        levels.append((block_means_2x2(top), 2 * b))
    return levels


def block_means_2x2(plane: np.ndarray) -> np.ndarray:
    """Means of the 2 × 2 blocks of a float64 plane (odd last row and column left out), DN:
    ``(top-left + top-right + (bottom-left + bottom-right)) / 4`` with the top pair added first — bit for bit
    ``plane.reshape(h, 2, w, 2).mean(axis=(1, 3))`` (numpy adds each row pair, then the two rows; tested),
    in a tenth of its time (strided slices, no reduction over two axes)."""
    h, w = plane.shape[0] // 2, plane.shape[1] // 2
    top, bottom = plane[0:2 * h:2, :2 * w], plane[1:2 * h:2, :2 * w]
    return ((top[:, 0::2] + top[:, 1::2]) + (bottom[:, 0::2] + bottom[:, 1::2])) / 4


def gradient_fit(level: GradientLevel, moving: np.ndarray, start: np.ndarray, iterations: int,
                 tolerance: float = 1e-3) -> GradientFit | None:
    """The translation of ``moving``'s content against the reference plane by Gauss–Newton least squares.

    Model: ``moving(x + d) = (1 + α)·reference(x) + β`` over the plane's interior (a gain α and an
    offset β take up illumination drift, which would otherwise pull the shift of a smooth scene).
    Each step linearizes in ``d`` with the reference's gradient; ``moving`` is resampled at ``x + d``
    (:func:`resampled`). The normal matrix is corrected for the noise in the gradient (errors in
    variables: central differences carry ½ of the plane's noise variance, the noise taken from the
    median tile's residual variance), so a noisy plane is not pulled towards zero shift. The covariance
    is the sandwich ``H_c⁻¹ M H_c⁻¹`` with ``M`` the sum over tiles of each tile's score product
    (cluster-robust: spatially correlated misfit counts), and also with ``M = σ² H`` (independent
    residuals). ``iterations`` steps are taken from ``start`` (plane pixels; 0: only evaluate there),
    fewer when a step is below ``tolerance`` plane pixels; the result is evaluated where they end.

    Returns None when the interior is too small for the shift or the plane holds no information on it
    (the noise-corrected normal matrix is not positive definite).
    """
    d = np.asarray(start, dtype=np.float64).copy()
    moving = np.asarray(moving, dtype=np.float64)
    for _ in range(iterations):
        solved = _gradient_step(level, moving, d, final=False)
        if solved is None:
            return None
        d = d + solved[0]
        if float(np.abs(solved[0]).max()) < tolerance:
            break
    solved = _gradient_step(level, moving, d, final=True)
    if solved is None:
        return None
    _, cov, independent, residual, share, mismatch = solved
    return GradientFit(d, cov, independent, residual, share, mismatch)


def _gradient_step(level: GradientLevel, moving: np.ndarray, d: np.ndarray, final: bool
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float, float] | None:
    """One linearized solve at ``d``: (step, cluster-robust and independent covariance of d, residual
    variance, noise share, mismatch). Unless ``final``: the step, the independent covariance with the
    noise taken from the whole plane's residual (not the median tile's), the residual, and NaN for the rest."""
    margin = int(math.ceil(float(np.abs(d).max()))) + 2
    shape = level.plane.shape
    if min(shape) - 2 * margin < 2 * COVARIANCE_TILES:
        return None
    columns, normal = level.design(margin)
    inner_shape = (shape[0] - 2 * margin, shape[1] - 2 * margin)
    e = (resampled(moving, d, margin) - level.plane[margin:shape[0] - margin, margin:shape[1] - margin]).ravel()
    rhs = columns @ e
    n = e.size
    try:
        first = -np.linalg.solve(normal, rhs)
    except np.linalg.LinAlgError:
        return None
    fitted = e + first @ columns
    residual = float(fitted @ fitted) / max(n - 4, 1)
    noise = residual
    if final:
        # the noise (≈ 2 σ², both planes) from the median tile: a misfit in a few tiles (a moving object) is no noise
        square = (fitted * fitted).reshape(inner_shape)
        noise = float(np.median(tile_sums(square) / tile_counts(inner_shape))) * n / max(n - 4, 1)
    plane_noise = noise / 2.0
    corrected = normal - n * np.diag([plane_noise / 2.0, plane_noise / 2.0, plane_noise, 0.0])
    if not np.all(np.isfinite(corrected)) or np.linalg.eigvalsh(corrected[:2, :2]).min() <= 0:
        return None
    try:
        inverse = np.linalg.inv(corrected)
    except np.linalg.LinAlgError:
        return None
    step = -(inverse @ rhs)[:2]
    independent = inverse @ (noise * normal) @ inverse
    if not final:
        return step, np.full((2, 2), math.nan), independent[:2, :2], residual, math.nan, math.nan
    at_d = e - np.linalg.solve(normal[2:, 2:], rhs[2:]) @ columns[2:]
    mismatch = float(at_d @ at_d) / max(n - 2, 1)
    # per tile Jᵀ·residual, column by column (contiguous: the same sums as over a (h, w, 4) array, faster)
    scores = np.stack([tile_sums((column * fitted).reshape(inner_shape)) for column in columns], axis=1)
    g = scores.shape[0]
    cov = inverse @ (g / (g - 1) * scores.T @ scores) @ inverse
    share = n * plane_noise / 2.0 / max(float(np.linalg.eigvalsh(normal[:2, :2]).min()), 1e-300)
    return step, cov[:2, :2], independent[:2, :2], residual, min(share, 1.0), mismatch


def cubic_weights(t: float) -> tuple[float, float, float, float]:
    """Keys' cubic convolution weights (a = −½) of the samples at −1, 0, 1, 2 for a point ``t`` ∈ [0, 1)
    past sample 0: interpolating, exact for quadratics, 4 taps per axis."""
    t2, t3 = t * t, t * t * t
    return (-0.5 * t3 + t2 - 0.5 * t, 1.5 * t3 - 2.5 * t2 + 1.0, -1.5 * t3 + 2.0 * t2 + 0.5 * t, 0.5 * t3 - 0.5 * t2)


def resampled(plane: np.ndarray, d: np.ndarray, margin: int) -> np.ndarray:
    """``plane`` sampled at ``x + d`` (plane pixels) for the ``x`` at least ``margin`` pixels in from
    each side (``margin`` ≥ ⌈|d|⌉ + 2), by separable cubic convolution (:func:`cubic_weights`)."""
    wy, wx = (cubic_weights(float(v) - math.floor(v)) for v in d)
    ky, kx = (math.floor(v) for v in d)
    h, w = plane.shape[0] - 2 * margin, plane.shape[1] - 2 * margin
    kernel = compiled_resample(plane)
    if kernel is not None:  # one compiled pass, the same float64 operations in the same order
        out = np.empty((h, w))
        kernel(plane, margin + ky - 1, margin + kx - 1, np.array(wy), np.array(wx), out)
        return out
    rows = sum(wj * plane[margin + ky + j:margin + ky + j + h] for j, wj in zip((-1, 0, 1, 2), wy))
    return sum(wj * rows[:, margin + kx + j:margin + kx + j + w] for j, wj in zip((-1, 0, 1, 2), wx))


def tile_sums(values: np.ndarray, tiles: int = COVARIANCE_TILES) -> np.ndarray:
    """Sums of ``values`` (shape (h, w, ...)) over a ``tiles × tiles`` grid of the plane: (tiles², ...)."""
    h, w = values.shape[:2]
    rows = np.add.reduceat(values, tile_starts(h, tiles), axis=0)
    both = np.add.reduceat(rows, tile_starts(w, tiles), axis=1)
    return both.reshape(tiles * tiles, *values.shape[2:])


@lru_cache(maxsize=64)
def tile_starts(n: int, tiles: int) -> np.ndarray:
    """First index of each of ``tiles`` near-equal tiles of ``n`` (read-only; computed once per size)."""
    starts = np.linspace(0, n, tiles, endpoint=False).astype(np.int64)
    starts.flags.writeable = False
    return starts


@lru_cache(maxsize=64)
def tile_counts(shape: tuple[int, int], tiles: int = COVARIANCE_TILES) -> np.ndarray:
    """Pixels in each tile of :func:`tile_sums` for a plane of ``shape``, float64 (read-only; computed once per shape)."""
    counts = tile_sums(np.ones(shape), tiles)
    counts.flags.writeable = False
    return counts


@dataclass(frozen=True)
class GradientChain:
    """The gradient method's coarse-to-fine state (:func:`gradient_shift`).

    best : the estimate so far — shift (full-resolution pixels), its covariance (pixels²) and the index of
        the plane that gave it — or None when no plane could be used yet.
    stopped : a finer plane disagreed with ``best``: the refinement ended there (finer planes are not tried).
    tried : the index of the finest plane tried (None before any).
    """

    best: tuple[np.ndarray, np.ndarray, int] | None = None
    stopped: bool = False
    tried: int | None = None


def gradient_shift(levels: list[GradientLevel], planes: list[tuple[np.ndarray, int]], params: AlignParameters,
                   finest: int = 0, chain: GradientChain = GradientChain()) -> GradientChain:
    """Shift (full-resolution pixels), its covariance and the index of the plane that gave it, by the
    gradient method, coarse to fine from 0 (``chain.best`` None when no plane could be used).

    ``levels`` (the reference's) and ``planes`` (this frame's :func:`pyramid`) are finest first. A plane
    whose gradient is mostly noise (``params.gradient_noise_share``) or that cannot hold the shift is
    passed over. The refinement stops at the first finer plane whose estimate disagrees with the coarser
    one (:func:`agree`): there the sensor's fixed pattern (PRNU), which stays put while the scene moves,
    pulls the estimate towards zero. Only the planes down to index ``finest`` are tried; ``chain`` (an
    earlier call's result on the coarser planes) continues that refinement on the finer ones — the same
    result as one call over all planes.
    """
    if chain.stopped:
        return chain
    best, tried = chain.best, chain.tried
    d = np.zeros(2) if best is None else best[0]
    for index in range(len(levels) - 1 if tried is None else tried - 1, finest - 1, -1):
        level, plane, tried = levels[index], planes[index][0], index
        fit = gradient_fit(level, plane, d / level.bin_px, params.gradient_iterations, params.gradient_tolerance)
        if fit is None or fit.noise_share > params.gradient_noise_share:
            continue
        estimate = (fit.shift * level.bin_px, fit.cov * level.bin_px ** 2, index)
        if best is not None and not agree(best[0], best[1], estimate[0], estimate[1], params.shift_significance_sigma):
            return GradientChain(best, True, index)
        d, best = estimate[0], estimate
    return GradientChain(best, False, tried)


# --- the correlation method and the choice ---------------------------------------------------------------

@dataclass(frozen=True)
class Reference:
    """What shift estimation keeps of the first frame (some 20 MB whatever the frame size).

    bin_px, spectrum, coarse_shape : the detection plane's binning (:func:`block_plane`), its
        :func:`coarse_spectrum` and shape.
    fine_origin, fine_plane : the refinement window — the detection plane at the finest binning
        (one CFA period) of a central region starting at full-resolution pixel ``fine_origin`` —
        kept as its :func:`plane_spectrum`, computed once; ``fine_level`` the same window for the
        gradient method (its standard error).
    fine_bin_px : full-resolution pixels per fine-plane pixel.
    levels : the detection plane and its coarser means for the gradient method, finest first.
    fine_quadrants : the :func:`plane_spectrum` of each quadrant of the refinement window (:func:`quadrants`),
        computed once for :func:`quadrant_spread`.
    """

    bin_px: int
    spectrum: np.ndarray
    coarse_shape: tuple[int, int]
    fine_origin: tuple[int, int]
    fine_bin_px: int
    fine_plane: np.ndarray
    fine_level: GradientLevel
    levels: list[GradientLevel]
    fine_quadrants: tuple[np.ndarray, ...] = ()
    _rows: dict = field(default_factory=dict, repr=False, compare=False)

    def rows_normalized(self, info: FrameInfo, min_side_px: int) -> Reference:
        """The same reference made from planes whose rows are each divided by their light
        (:func:`rows_normalized`); computed once."""
        if not self._rows:
            self._rows["reference"] = reference_of(
                rows_normalized(self.levels[0].plane, block_black_dn(info)),
                rows_normalized(self.fine_level.plane, window_black_dn(info)),
                self.bin_px, self.fine_origin, self.fine_bin_px, min_side_px)
        return self._rows["reference"]


def make_reference(pixels: np.ndarray, info: FrameInfo, params: AlignParameters) -> Reference:
    """The first frame's detection planes (correlation spectrum, gradient pyramid) and central refinement window."""
    bin_px = detection_bin_px(pixels.shape, info.period, params.detection_px)
    fine_bin = max(info.period)
    margin = 2 * math.ceil(params.max_shift_px + bin_px)  # room for the displaced window of any accepted frame
    size = [_round_down(min(params.fine_window_px * fine_bin, n - margin), fine_bin) for n in pixels.shape]
    origin = tuple(_round_down((n - s) // 2, fine_bin) for n, s in zip(pixels.shape, size))
    window = detection_plane(pixels[origin[0]:origin[0] + size[0], origin[1]:origin[1] + size[1]], info, fine_bin)
    return reference_of(block_plane(pixels, bin_px), window, bin_px, origin, fine_bin, params.gradient_min_side_px)


def reference_of(plane: np.ndarray, window: np.ndarray, bin_px: int, fine_origin: tuple[int, int], fine_bin_px: int,
                 min_side_px: int) -> Reference:
    """The :class:`Reference` of a block plane (``bin_px``) and a fine window (``fine_bin_px``, at ``fine_origin``)."""
    levels = [gradient_level(p, b) for p, b in pyramid(plane, bin_px, min_side_px)]
    fine_level = gradient_level(window, fine_bin_px)
    return Reference(bin_px, coarse_spectrum(plane), plane.shape, fine_origin, fine_bin_px, plane_spectrum(window),
                     fine_level, levels, tuple(plane_spectrum(q) for q in quadrants(fine_level.plane)))


# --- flicker bands: a gain per row, not a shift ------------------------------------------------------------

def block_black_dn(info: FrameInfo) -> float:
    """The black level of a :func:`block_plane` (the mean over the CFA positions), DN."""
    return float(np.mean(info.black_level_dn))


def window_black_dn(info: FrameInfo) -> float:
    """The black level of a :func:`detection_plane` (the sum over the positions it uses), DN."""
    return float(sum(info.black_level_dn[r][c] for r, c in detection_positions(info)))


def rows_normalized(plane: np.ndarray, black_dn: float) -> np.ndarray:
    """A detection plane with each row's light (above ``black_dn``) divided by its mean over the row, float64:
    a gain per row (a rolling shutter's flicker bands) cancels; rows without light are left as they are.
    Clipped highlights follow no gain: the bands stay in them (docs/method.md)."""
    light = np.asarray(plane, dtype=np.float64) - black_dn
    mean = light.mean(axis=1, keepdims=True)
    return light / np.where(mean > 0, mean, 1.0)


def affine_residual_variance(values: np.ndarray, regressor: np.ndarray, by_rows: bool) -> float:
    """Residual variance (per value and degree of freedom) of ``values`` after least squares on
    ``regressor`` and a constant — one fit for the whole plane, or one per row (``by_rows``) — fitted
    again without the values beyond 4 robust σ of the first fit (clipped highlights follow no gain) and
    taken over the values kept."""
    axis = 1 if by_rows else None
    keep = np.ones(values.shape, dtype=bool)
    for _ in range(2):
        w = keep.astype(np.float64)
        n = np.maximum(w.sum(axis=axis, keepdims=True), 1.0)
        x = regressor - (w * regressor).sum(axis=axis, keepdims=True) / n
        y = values - (w * values).sum(axis=axis, keepdims=True) / n
        sxx = (w * x * x).sum(axis=axis, keepdims=True)
        residual = y - (w * x * y).sum(axis=axis, keepdims=True) / np.where(sxx > 0, sxx, 1.0) * x
        scale = 1.4826 * float(np.median(np.abs(residual[keep])))
        keep = np.abs(residual) <= 4.0 * scale
    fitted = 2 * values.shape[0] if by_rows else 4  # gain and offset per row, or with the shift for the plane
    return float(np.sum(residual[keep] ** 2)) / max(int(keep.sum()) - fitted, 1)


def row_gain_explains(reference_plane: np.ndarray, plane: np.ndarray, shift_px: np.ndarray, bin_px: int,
                      sigma: float) -> bool:
    """True when ``plane`` differs from ``reference_plane`` (block planes, DN) by a gain and offset per row
    rather than by the shift ``shift_px`` (full-resolution pixels): the per-row fit of the unshifted planes
    leaves less residual variance (its noise scaled as resampling scales the shifted plane's) than the
    shifted one's gain and offset by more than ``sigma`` standard errors (σ²·√(2/n) for n plane pixels;
    :func:`affine_residual_variance`). False for a shift that is not finite."""
    d = np.asarray(shift_px, dtype=np.float64) / bin_px
    if not np.all(np.isfinite(d)):
        return False
    margin = int(math.ceil(float(np.abs(d).max()))) + 2
    if min(plane.shape) - 2 * margin < 2:
        return False
    inner = np.s_[margin:plane.shape[0] - margin, margin:plane.shape[1] - margin]
    reference = np.asarray(reference_plane[inner], dtype=np.float64)
    moved = affine_residual_variance(resampled(np.asarray(plane, dtype=np.float64), d, margin), reference, False)
    rows = affine_residual_variance(np.asarray(plane[inner], dtype=np.float64), reference, True)
    # resampling averages the moving plane's noise (variance × Σw² per axis): the unshifted planes' noise
    # (both planes' in full) is scaled alike before the comparison
    shrink = math.prod(sum(w * w for w in cubic_weights(float(v) - math.floor(v))) for v in d)
    rows *= (1.0 + shrink) / 2.0
    return rows < moved - sigma * rows * math.sqrt(2.0 / reference.size)


def correlation_shift(reference: Reference, pixels: np.ndarray, info: FrameInfo, coarse_plane: np.ndarray,
                      params: AlignParameters, rows: bool = False) -> tuple[np.ndarray, float, np.ndarray | None]:
    """The correlation estimate (full-resolution pixels), its match error and covariance (None if unknown).

    Coarse: cross-correlation of the whole binned planes. Fine: the reference's central window against
    the same-size window of this frame displaced by the coarse shift (rounded to whole fine-plane
    pixels), so the two windows hold the same content and the taper cannot pull the estimate towards
    zero. Its variance per axis is the larger of the gradient method's evaluated there (:func:`gradient_fit`,
    no step; the independent-residual one: the correlation peak is not pulled by a moving object as least
    squares is) and the estimate's scatter over the window's quadrants (:func:`quadrant_spread`).
    Falls back to the coarse shift when the displaced window leaves the frame. ``rows``: the window's
    rows are normalized (:func:`rows_normalized`), as the reference's and ``coarse_plane`` are.
    """
    coarse = correlation_peak(reference.spectrum, coarse_spectrum(coarse_plane), reference.coarse_shape)
    coarse = coarse * reference.bin_px
    step = reference.fine_bin_px
    whole = np.round(coarse / step).astype(np.int64) * step
    top = np.asarray(reference.fine_origin) + whole
    size = np.asarray(reference.fine_plane.shape) * step
    if np.any(top < 0) or np.any(top + size > np.asarray(pixels.shape)):
        return coarse, math.nan, None
    window = detection_plane(pixels[top[0]:top[0] + size[0], top[1]:top[1] + size[1]], info, step)
    if rows:
        window = rows_normalized(window, window_black_dn(info))
    fine, error = correlate(reference.fine_plane, window, params.upsample_factor)
    fit = gradient_fit(reference.fine_level, window, fine, 0)
    if fit is None:
        return whole + fine * step, error, None
    spread = quadrant_spread(reference.fine_level.plane, window, params.upsample_factor, reference.fine_quadrants)
    cov = fit.independent_cov + np.diag(np.maximum(spread - np.diag(fit.independent_cov), 0.0))
    return whole + fine * step, error, cov * step * step


def quadrants(plane: np.ndarray) -> list[np.ndarray]:
    """The four quadrants of a plane (views; odd last rows and columns left out), row by row."""
    h, w = plane.shape[0] // 2, plane.shape[1] // 2
    return [plane[r:r + h, c:c + w] for r in (0, h) for c in (0, w)]


def quadrant_spread(reference_plane: np.ndarray, moving_plane: np.ndarray, upsample_factor: int,
                    reference_spectra: tuple[np.ndarray, ...] = ()) -> np.ndarray:
    """Variance (per axis, plane pixels²) of the correlation estimate from its scatter over the four
    quadrants of the window: the sample variance of the four quadrant estimates divided by 4. It sees
    what the gradient formula cannot: a peak placed by noise along a direction the scene does not
    constrain (a ramp along one axis), one pulled by fixed-pattern spikes (hot pixels), or frames that do
    not move as one translation (field rotation). ``reference_spectra``: the reference quadrants'
    :func:`plane_spectrum` when already computed (:attr:`Reference.fine_quadrants`)."""
    references = reference_spectra or quadrants(reference_plane)
    estimates = [correlate(ref, moving, upsample_factor)[0] for ref, moving in zip(references, quadrants(moving_plane))]
    return np.var(np.array(estimates), axis=0, ddof=1) / len(estimates)


def estimate_shift(reference: Reference, pixels: np.ndarray, info: FrameInfo,
                   params: AlignParameters = AlignParameters(), rows: bool = False) -> Shift:
    """The displacement (full-resolution pixels) of this frame's content against the reference frame's,
    with its standard error.

    Two estimates: the correlation one (:func:`correlation_shift`; edges, stars) and the gradient one
    (:func:`gradient_shift`; smooth scenes). The correlation estimate is kept when it agrees with the
    gradient one (:func:`agree`) or the gradient method found nothing; when they disagree, the one
    under which the frames' detection planes differ less; the gradient one when the correlation's
    standard error is unknown. Both standard errors include ``params.shift_floor_px``.
    NaN standard errors: the scene told nothing about the shift.

    Flicker bands: a significant or unknown shift that a gain per row explains better
    (:func:`row_gain_explains`) is measured again with every plane's rows normalized (``rows``;
    :func:`rows_normalized`); that estimate (marked ``row_gain``) is kept when it is known and not
    significant: the frame did not move, its rows changed. Otherwise the first is kept (a smooth scene that
    moved is close to a gain per row too, and normalized rows measure its shift worse); bands and motion
    together are measured as motion.
    """
    plane = block_plane(pixels, reference.bin_px)
    if rows:
        plane = rows_normalized(plane, block_black_dn(info))
    planes = pyramid(plane, reference.bin_px, params.gradient_min_side_px)
    floor = np.eye(2) * params.shift_floor_px ** 2
    coarse = coarse_gradient(reference.levels, planes, params)
    if settled_by_gradient(reference.levels[0], planes[0][0], coarse, params):
        (dy, dx), cov = coarse.best[0], coarse.best[1] + floor
        se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        return Shift(float(dy), float(dx), math.nan, float(se[0]), float(se[1]), "gradient", rows)
    correlated, error, correlated_cov = correlation_shift(reference, pixels, info, plane, params, rows)
    gradient = gradient_shift(reference.levels, planes, params, chain=coarse).best

    def mismatch(d: np.ndarray, index: int) -> float:
        level = reference.levels[index]
        fit = gradient_fit(level, planes[index][0], d / level.bin_px, 0)
        return math.inf if fit is None else fit.mismatch

    cov_c = np.full((2, 2), math.nan) if correlated_cov is None else correlated_cov + floor
    locked = all(abs(v) <= params.shift_significance_sigma * params.shift_floor_px for v in correlated)
    judge = gradient[2] if gradient is not None and locked else 0
    use_gradient = gradient is not None and (
        not np.all(np.isfinite(cov_c))
        or (not agree(correlated, cov_c, gradient[0], gradient[1] + floor, params.shift_significance_sigma)
            and mismatch(gradient[0], judge) < mismatch(correlated, judge)))
    if use_gradient:
        (dy, dx), cov, method = gradient[0], gradient[1] + floor, "gradient"
    else:
        (dy, dx), cov, method = correlated, cov_c, "correlation"
    se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    shift = Shift(float(dy), float(dx), error, float(se[0]), float(se[1]), method, rows)
    if rows or (shift.known and not shift.significant(params.shift_significance_sigma)) or not row_gain_explains(
            reference.levels[0].plane, planes[0][0], shift.as_array(), reference.bin_px, params.row_gain_sigma):
        return shift
    normalized = estimate_shift(reference.rows_normalized(info, params.gradient_min_side_px), pixels, info, params,
                                rows=True)
    if not normalized.known or normalized.significant(params.shift_significance_sigma):
        return shift  # it moved (a smooth scene shifted is close to a gain per row too; rows normalized, worse)
    return normalized


def coarse_gradient(levels: list[GradientLevel], planes: list[tuple[np.ndarray, int]], params: AlignParameters
                    ) -> GradientChain:
    """:func:`gradient_shift` over the planes coarser than the finest, coarse to fine, stopped at the first
    plane whose estimate lies in the static band (:func:`in_static_band`): what :func:`settled_by_gradient`
    judges. The refinement resumed from it (``gradient_shift(..., chain=...)``) is the whole one."""
    chain = GradientChain()
    for finest in range(len(levels) - 1, 0, -1):
        chain = gradient_shift(levels, planes, params, finest=finest, chain=chain)
        if chain.stopped or (chain.best is not None and in_static_band(chain.best[0], np.diag(chain.best[1]), params)):
            break
    return chain


def in_static_band(shift: np.ndarray, variance: np.ndarray, params: AlignParameters) -> bool:
    """True when on both axes ``shift`` (full-resolution pixels) ± σ = ``shift_significance_sigma`` of its
    statistical standard errors (``variance``, pixels²) lies within ± σ·``shift_floor_px``: where no estimate
    of either method can be significant, every shift's standard error including the floor."""
    sigma = params.shift_significance_sigma
    return bool(np.all(np.abs(shift) + sigma * np.sqrt(variance) <= sigma * params.shift_floor_px))


def settled_by_gradient(level: GradientLevel, plane: np.ndarray, chain: GradientChain, params: AlignParameters
                        ) -> bool:
    """True when the gradient method alone settles that the frame did not move, so that no correlation
    search is needed (:func:`estimate_shift`); ``chain`` is :func:`coarse_gradient`'s, ``level`` the
    reference's finest plane and ``plane`` this frame's.

    All of: the coarse estimate is known, no plane disagreed with a coarser one on the way (a disagreement
    is the fixed pattern pulling against the scene: inconclusive) and it lies in the static band
    (:func:`in_static_band`), so neither method could call the frame moved; and so does the finest plane's
    estimate one linearized step from it (its standard error for independent residuals:
    :func:`gradient_fit`'s noise-corrected solve) — the finest plane holds every scale the coarser ones
    do and finer ones, so motion they do not see (fine texture that moved under a coarse pattern that
    stays put, such as a lens's vignetting) shows there. A frame that fails any of them is measured by
    both methods, as before.
    """
    if chain.best is None or chain.stopped:
        return False
    shift, cov, _ = chain.best
    if not in_static_band(shift, np.diag(cov), params):
        return False
    step = _gradient_step(level, np.asarray(plane, dtype=np.float64), shift / level.bin_px, final=False)
    return step is not None and in_static_band(shift + step[0] * level.bin_px, np.diag(step[2]) * level.bin_px ** 2,
                                               params)


def agree(a: np.ndarray, cov_a: np.ndarray, b: np.ndarray, cov_b: np.ndarray, sigma: float) -> bool:
    """True when two shift estimates differ by at most ``sigma`` combined standard errors on each axis."""
    spread = np.sqrt(np.diag(cov_a) + np.diag(cov_b))
    return bool(np.all(np.abs(np.asarray(a) - np.asarray(b)) <= sigma * spread))


def estimate_shifts(frames: Iterable[Frame], params: AlignParameters) -> list[Shift]:
    """Shifts of every frame against the first (whose shift is exactly zero)."""
    out: list[Shift] = []
    reference = None
    for frame in frames:
        if reference is None:
            reference = make_reference(frame.pixels, frame.info, params)
            out.append(REFERENCE_SHIFT)
        else:
            out.append(estimate_shift(reference, frame.pixels, frame.info, params))
    return out


def is_static(shifts: Iterable[Shift], threshold_px: float, sigma: float | None = None) -> bool:
    """True when no shift is motion: every component below ``threshold_px`` (full-resolution pixels) in
    magnitude, or (with ``sigma``) the shift not significant at ``sigma`` standard errors."""
    return all((abs(s.dy) < threshold_px and abs(s.dx) < threshold_px)
               or (sigma is not None and not s.significant(sigma)) for s in shifts)


# --- alignment by whole CFA periods ---------------------------------------------------------------------

def integer_cfa_shift(shift: Shift | np.ndarray | tuple[float, float], period: tuple[int, int]) -> tuple[int, int]:
    """The whole-period shift (dy, dx) nearest to ``shift``: multiples of the CFA period, in pixels."""
    dy, dx = (shift.dy, shift.dx) if isinstance(shift, Shift) else shift
    rows, cols = period
    return int(rows * round(dy / rows)), int(cols * round(dx / cols))


def residual_shifts(shifts: Iterable[Shift], integer_shifts: Iterable[tuple[int, int]]) -> np.ndarray:
    """Array (n_frames, 2): what the whole-period shifts leave, (dy, dx) − integer part, in pixels."""
    return np.array([s.as_array() - np.asarray(i) for s, i in zip(shifts, integer_shifts)], dtype=np.float64)


def _round_down(value: int, step: int) -> int:
    return value - value % step


def common_crop(shape: tuple[int, int], integer_shifts: Iterable[tuple[int, int]],
                period: tuple[int, int]) -> Crop:
    """The largest region, in whole CFA tiles, that every frame covers after its whole-period shift.

    ``integer_shifts`` are those of :func:`integer_cfa_shift` (multiples of ``period``; the first
    frame's is (0, 0)). Raises ValueError when the frames have no overlap.
    """
    shifts = np.asarray(list(integer_shifts), dtype=np.int64).reshape(-1, 2)
    low, high = np.minimum(shifts.min(axis=0), 0), np.maximum(shifts.max(axis=0), 0)
    size = [_round_down(n - int(hi - lo), p) for n, lo, hi, p in zip(shape, low, high, period)]
    if min(size) <= 0:
        raise ValueError(f"frames shifted by {low.tolist()}…{high.tolist()} px do not overlap in a {shape} frame")
    return Crop(y0=int(-low[0]), x0=int(-low[1]), height=size[0], width=size[1])


def fits_crop(crop: Crop, shape: tuple[int, int], integer_shift: tuple[int, int]) -> bool:
    """True when the frame shifted by ``integer_shift`` covers the whole crop."""
    dy, dx = integer_shift
    return (0 <= crop.y0 + dy and crop.y0 + dy + crop.height <= shape[0]
            and 0 <= crop.x0 + dx and crop.x0 + dx + crop.width <= shape[1])


def aligned_view(pixels: np.ndarray, crop: Crop, integer_shift: tuple[int, int]) -> np.ndarray:
    """``pixels[y0+dy : y0+dy+height, x0+dx : x0+dx+width]``: a view (no copy) of the aligned frame."""
    dy, dx = integer_shift
    if not fits_crop(crop, pixels.shape, integer_shift):
        raise ValueError(f"a frame shifted by ({dy}, {dx}) px does not cover the crop {crop}")
    return pixels[crop.y0 + dy:crop.y0 + dy + crop.height, crop.x0 + dx:crop.x0 + dx + crop.width]


def aligned_frame(frame: Frame, crop: Crop, integer_shift: tuple[int, int]) -> Frame:
    """The frame cut to ``crop`` after its whole-period shift; same CFA layout and levels, smaller size."""
    info = frame.info.with_changes(width=crop.width, height=crop.height)
    return Frame(info=info, pixels=aligned_view(frame.pixels, crop, integer_shift))


@dataclass(frozen=True, slots=True)
class FrameAlignment:
    """What alignment did to one frame: its shift, the whole-period shift applied, whether used.

    ``measured`` is False when the scene told too little about the frame's shift (standard error
    unknown or above ``max_shift_px``: a flat or dark scene). ``significant``: the shift is motion
    (:meth:`Shift.significant` at ``shift_significance_sigma``); an insignificant one gets the
    whole-period shift (0, 0).
    """

    path: str
    shift: Shift
    integer_shift: tuple[int, int]
    used: bool
    measured: bool = True
    significant: bool = True


@dataclass(frozen=True)
class MeterHead:
    """What shift measurement keeps of a burst's first frame: its :class:`Reference`, pixel shape and CFA period."""

    reference: Reference
    shape: tuple[int, int]
    period: tuple[int, int]


class ShiftMeter:
    """Pass 1's shift measurement, in a worker thread beside the accumulation.

    :meth:`stream` yields every frame unchanged as soon as it arrives and hands its shift estimate
    to the worker (FFTs and array passes release the GIL, so it runs on the second core) — the first
    frame's :class:`Reference` too, so the accumulation starts at once; at most ``max_pending`` frames
    wait there, so memory stays a few frames. :attr:`record` waits for the pending estimates and returns
    one :class:`FrameAlignment` per measured frame, in arrival order. Frames whose shift exceeds
    ``params.max_shift_px`` are marked unused; frames of another size or CFA period are passed on
    unmeasured (the accumulation that consumes them names the mismatch).

    With ``head`` (another meter's :attr:`head`) the frames are the later ones of a burst measured in
    parts: each is measured against that first frame, and the record holds only these frames.
    """

    def __init__(self, params: AlignParameters, max_pending: int = 2, head: MeterHead | None = None):
        self.params, self.max_pending = params, max_pending
        self._head: Future[MeterHead] | None = None if head is None else finished(head)
        self._geometry = None if head is None else (head.shape, head.period)  # the measured frames' shape, period
        self._record: list[FrameAlignment] = []
        self._pending: deque = deque()  # (frame info, future of its Shift)

    @property
    def head(self) -> MeterHead | None:
        """What the frames are measured against (waits for the worker to build it); None before the first frame."""
        return None if self._head is None else self._head.result()

    @property
    def record(self) -> list[FrameAlignment]:
        """The alignment of every frame streamed so far (waits for the worker), :func:`settled`."""
        while self._pending:
            self._settle_oldest()
        if self._head is not None:
            self._head.result()  # the first frame's reference failing is an error even when nothing was measured
        return self._record if self._geometry is None else settled(self._record, self._geometry[1], self.params)

    def stream(self, frames: Iterable[Frame]) -> Iterator[Frame]:
        # The refinement's small matrix products (scikit-image's upsampled DFT) gain nothing from BLAS
        # threads, whose spin-waiting took ~15 % of the CPU beside the accumulation: one thread.
        with threadpool_limits(limits=1, user_api="blas"), ThreadPoolExecutor(max_workers=1) as worker:
            for frame in frames:
                if self._head is None:
                    self._head = taken_ahead(frame, self.params) or worker.submit(meter_head, frame, self.params)
                    self._geometry = (frame.pixels.shape, frame.info.period)
                    self._record.append(self._entry(frame.info, REFERENCE_SHIFT))
                elif (frame.pixels.shape, frame.info.period) != self._geometry:
                    yield frame
                    continue
                else:
                    self._pending.append((frame.info, worker.submit(
                        measured_against, self._head, frame, self.params)))
                    while len(self._pending) > self.max_pending:
                        self._settle_oldest()
                yield frame

    def _settle_oldest(self) -> None:
        info, future = self._pending.popleft()
        self._record.append(self._entry(info, future.result()))

    def _entry(self, info: FrameInfo, shift: Shift) -> FrameAlignment:
        return frame_alignment(info, shift, self.params)


@dataclass
class HeadAhead:
    """A first frame's :class:`MeterHead` being built before its burst is streamed (:func:`start_head`): the
    frame (once known) and the head, as futures, for these alignment parameters."""

    params: AlignParameters
    frame: Future[Frame | None]
    head: Future[MeterHead]


_ahead: list[HeadAhead] = []  # the one head built ahead, if any
_ahead_lock = threading.Lock()


def start_head(first: Callable[[], Frame | None], params: AlignParameters) -> None:
    """Build the :class:`MeterHead` of a burst's first frame in a background thread now — ``first()`` gives that
    frame (e.g. waiting for its prefetched decode; None: nothing to build) — so that it is done while the rest
    of ptc starts up, on a core otherwise idle (its block means: the numpy twin when the compiled kernels have
    not loaded yet, the same float32 sums). A :class:`ShiftMeter` of equal ``params`` whose first frame is
    that frame (the same pixel array, an equal FrameInfo) takes it (:func:`taken_ahead`); replaces an earlier one."""
    ahead = HeadAhead(params, Future(), Future())

    def build() -> None:
        try:
            frame = first()
        except Exception:  # noqa: BLE001 — no frame to build on: the meter builds its own head
            frame = None
        ahead.frame.set_result(frame)
        if frame is None:
            return
        try:
            ahead.head.set_result(head_of(frame, params))
        except Exception as err:  # noqa: BLE001 — the meter that takes it raises it, as its own build would
            ahead.head.set_exception(err)

    with _ahead_lock:
        _ahead[:] = [ahead]
    threading.Thread(target=build, name="ptc-shift-reference", daemon=True).start()


def taken_ahead(first: Frame, params: AlignParameters) -> Future[MeterHead] | None:
    """The head :func:`start_head` builds for ``first`` under ``params`` (once; it may still be building), else None."""
    with _ahead_lock:
        ahead = _ahead.pop() if _ahead else None
    if ahead is None or ahead.params != params:
        return None
    frame = ahead.frame.result()
    if frame is None or frame.pixels is not first.pixels or frame.info != first.info:
        return None
    return ahead.head


def discard_ahead() -> None:
    """Drop a head built ahead that no meter took."""
    with _ahead_lock:
        _ahead.clear()


def finished(head: MeterHead) -> Future[MeterHead]:
    """A future already holding ``head``."""
    future: Future[MeterHead] = Future()
    future.set_result(head)
    return future


def meter_head(first: Frame, params: AlignParameters) -> MeterHead:
    """The :class:`MeterHead` of a burst's first frame (its :func:`make_reference`), once a background load of the
    compiled kernels has ended (as the accumulation waits for it): the compiled block means take a third of
    the numpy twin's time (the same float32 sums), and the load's GIL-bound work is not slowed meanwhile."""
    wait_for_kernels()
    return head_of(first, params)


def head_of(first: Frame, params: AlignParameters) -> MeterHead:
    """The :class:`MeterHead` of a burst's first frame: its :func:`make_reference`, shape and CFA period."""
    return MeterHead(make_reference(first.pixels, first.info, params), first.pixels.shape, first.info.period)


def measured_against(head: Future[MeterHead], frame: Frame, params: AlignParameters) -> Shift:
    """:func:`estimate_shift` of ``frame`` against the head that ``head`` holds (built earlier by the same worker)."""
    return estimate_shift(head.result().reference, frame.pixels, frame.info, params)


def frame_alignment(info: FrameInfo, shift: Shift, params: AlignParameters) -> FrameAlignment:
    """One frame's record: measured, significant, its whole-period shift and whether it is used.

    A frame whose shift is significant and beyond ``max_shift_px`` is left out; an unmeasured frame is
    not used (unless no frame could be measured: then the burst is taken as static by the caller).
    """
    measured = shift.known and max(shift.dy_stderr, shift.dx_stderr) <= params.max_shift_px
    significant = measured and shift.significant(params.shift_significance_sigma)
    used = measured and (not significant or max(abs(shift.dy), abs(shift.dx)) <= params.max_shift_px)
    whole = integer_cfa_shift(shift, info.period) if significant else (0, 0)
    return FrameAlignment(info.path, shift, whole, used, measured, significant)


def settled(record: list[FrameAlignment], period: tuple[int, int], params: AlignParameters) -> list[FrameAlignment]:
    """The burst's record with the whole-period shifts decided for the burst as a whole.

    When some frame moved (significant and at least ``static_threshold_px``), every measured frame takes
    the whole-period shift nearest its measured shift, whether or not it is significant on its own (the
    first frames of a slow drift are not), and is used when within ``max_shift_px``; otherwise every
    frame keeps (0, 0). Idempotent, so records of parts of a burst can be merged and settled again.
    """
    if not any(r.significant and max(abs(r.shift.dy), abs(r.shift.dx)) >= params.static_threshold_px
               for r in record):
        return record
    return [replace(r, integer_shift=integer_cfa_shift(r.shift, period),
                    used=max(abs(r.shift.dy), abs(r.shift.dx)) <= params.max_shift_px) if r.measured else r
            for r in record]


def needs_second_read(record: list[FrameAlignment]) -> bool:
    """True when pass 1's statistics are not the aligned ones: a used frame has a whole-period shift,
    or a frame must be left out. False when nothing could be measured (the burst is taken as static)."""
    if len(record) > 1 and not any(r.measured for r in record[1:]):
        return False
    return any(not r.used or r.integer_shift != (0, 0) for r in record)


def burst_crop(shape: tuple[int, int], record: list[FrameAlignment], period: tuple[int, int]) -> Crop:
    """The common crop of the used frames after their whole-period shifts (pass 2's geometry)."""
    return common_crop(shape, [r.integer_shift for r in record if r.used], period)


def apply_shifts(frames: Iterable[Frame], record: list[FrameAlignment], crop: Crop) -> Iterator[Frame]:
    """Pass 2: the same frames again, in the same order, each cut to its aligned view; unused ones skipped."""
    for frame, entry in zip(frames, record):
        if entry.path != frame.info.path:
            raise ValueError(f"frame order changed between passes: {frame.info.path} where {entry.path} was")
        if entry.used:
            yield aligned_frame(frame, crop, entry.integer_shift)


# --- what alignment leaves ------------------------------------------------------------------------------

def fixed_pattern_factor(integer_shifts: Iterable[tuple[int, int]]) -> float:
    """κ: the fixed pattern's share in the aligned temporal variance, dimensionless in [0, 1].

    After alignment a scene point is seen by a different sensor pixel in each frame that has another
    whole-period shift, so sensitivity variation (PRNU, relative sd σ_p) becomes temporal variance:
    E[s²] gains κ·σ_p²·μ² (μ the signal, DN), with κ = (N − Σ n_g²/N)/(N − 1) for n_g frames sharing
    shift g (0 when all frames share one shift, 1 when all differ). Dark-signal non-uniformity adds
    κ·(dark signal · σ_DSNU)² the same way.
    """
    shifts = [tuple(s) for s in integer_shifts]
    n = len(shifts)
    if n < 2:
        return 0.0
    _, counts = np.unique(np.asarray(shifts), axis=0, return_counts=True)
    return float((n - np.sum(counts.astype(np.float64) ** 2) / n) / (n - 1))


def misalignment_variance(mean_dn: np.ndarray, period: tuple[int, int], residuals: np.ndarray,
                          mean_noise_variance_dn2: np.ndarray | float | None = None) -> np.ndarray:
    """Predicted variance (DN², per pixel) added by the residual sub-pixel shifts: gᵀ·S_δ·g.

    Parameters
    ----------
    mean_dn : the aligned burst's per-pixel temporal mean (full-resolution mosaic), DN.
    period : CFA tile (rows, columns); gradients g are taken within each CFA plane (same-colour
        neighbours one period apart) and expressed in DN per full-resolution pixel.
    residuals : array (n_frames, 2) of residual shifts (dy, dx) after the whole-period shifts, pixels;
        S_δ is their sample covariance (ddof = 1), matching the ddof = 1 temporal variance.
    mean_noise_variance_dn2 : variance of each pixel's mean (≈ model variance / N), DN²; when given,
        the part of g² that is the noise of the gradient estimate is removed, so the prediction is
        unbiased (it can then be slightly negative on flat areas).
    """
    if len(residuals) < 2:
        return np.zeros_like(mean_dn, dtype=np.float64)
    s = np.cov(np.asarray(residuals, dtype=np.float64).T, ddof=1)
    rows, cols = period
    out = np.empty(mean_dn.shape, dtype=np.float64)
    for r in range(rows):
        for c in range(cols):
            plane = np.asarray(mean_dn[r::rows, c::cols], dtype=np.float64)
            gy = np.gradient(plane, axis=0) / rows if plane.shape[0] > 1 else np.zeros_like(plane)
            gx = np.gradient(plane, axis=1) / cols if plane.shape[1] > 1 else np.zeros_like(plane)
            out[r::rows, c::cols] = s[0, 0] * gy * gy + s[1, 1] * gx * gx + 2.0 * s[0, 1] * gx * gy
    if mean_noise_variance_dn2 is not None:
        # a central difference (m₊ − m₋)/(2·period) has noise variance σ_m²/(2·period²)
        out -= mean_noise_variance_dn2 * (s[0, 0] / (2.0 * rows * rows) + s[1, 1] / (2.0 * cols * cols))
    return out


def model_variance(signal_dn: np.ndarray, a: float, b: float, floor_dn2: float) -> np.ndarray:
    """Shot + read variance a·signal + b (DN²) of a preliminary fit, floored at the data's quantization
    variance ``floor_dn2`` (:func:`ptc.core.quantization.quantization_variance_dn2`; kept above zero)."""
    return np.maximum(a * signal_dn + b, positive_floor(floor_dn2))


def positive_floor(floor_dn2: float) -> float:
    """The variance floor (DN²), kept above zero so that ratios to the model stay finite (continuous
    float data has no quantization variance)."""
    return max(floor_dn2, np.finfo(np.float64).tiny)


def misalignment_mask(extra_variance_dn2: np.ndarray, model_variance_dn2: np.ndarray,
                      fraction: float = 0.05) -> np.ndarray:
    """True where the predicted misalignment variance exceeds ``fraction`` of the model variance."""
    return extra_variance_dn2 > fraction * model_variance_dn2


def motion_mask(signal_dn: np.ndarray, variance_dn2: np.ndarray, n_frames: int, a: float, b: float,
                tail_probability: float = 1e-6, dilation_px: int = 3,
                extra_variance_dn2: np.ndarray | float = 0.0, *, floor_dn2: float) -> np.ndarray:
    """True where a pixel's temporal variance is too large for the model: local motion, grown by dilation.

    Parameters
    ----------
    signal_dn : per-pixel black-subtracted temporal mean, DN.
    variance_dn2 : per-pixel temporal variance (ddof = 1), DN².
    n_frames : N, frames behind each pixel.
    a, b : the (preliminary) model var = a·signal + b, DN and DN².
    tail_probability : pixels whose s²/v exceeds the quantile at this upper-tail probability are flagged
        (about ``tail_probability`` × pixels false alarms): the χ²(N−1) quantile for Gaussian noise,
        widened for the skewness and kurtosis of Poisson electrons (:func:`ptc.estimate.bins.outlier_ratios`,
        computed on a grid of signal levels of the model and interpolated).
    dilation_px : the flagged set is grown by a disk of this radius, full-resolution pixels.
    extra_variance_dn2 : variance the model should include besides shot and read noise (e.g. the
        predicted misalignment or fixed-pattern variance), DN².
    floor_dn2 : the data's quantization variance, DN² (the model's floor; see :func:`model_variance`).
    """
    expected = np.maximum(a * signal_dn + b + extra_variance_dn2, positive_floor(floor_dn2))
    # the threshold ratio is smooth in the signal: computed on a grid of the model, interpolated (the
    # extra variance, Gaussian, only lowers the values' kurtosis: leaving it out errs towards leniency)
    grid = np.linspace(0.0, max(float(np.nanmax(signal_dn, initial=0.0)), 1e-9), SIGNAL_GRID)
    model = model_variance(grid, a, b, floor_dn2)
    ratio = np.interp(signal_dn, grid, outlier_ratios(n_frames, tail_probability, a, grid, model))
    with np.errstate(invalid="ignore"):
        flagged = variance_dn2 > expected * ratio
    if dilation_px <= 0:
        return flagged
    from scipy import ndimage

    y, x = np.ogrid[-dilation_px:dilation_px + 1, -dilation_px:dilation_px + 1]
    return ndimage.binary_dilation(flagged, structure=(y * y + x * x) <= dilation_px * dilation_px)
