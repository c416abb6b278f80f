"""Align a handheld burst without resampling, and mask the pixels that motion still corrupts.

The photon-transfer statistics need every pixel's frames to see the same scene point. This module

1. **detects** the camera's displacement of each frame against the first by phase correlation on a
   small detection plane (green for Bayer, the pixels themselves for mono, binned), in full-resolution
   pixels with sub-pixel precision (:func:`detection_plane`, :func:`estimate_shift`, :func:`is_static`);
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
"""

from __future__ import annotations

import math
import warnings
from collections import deque
from collections.abc import Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy import fft as sp_fft
from scipy import ndimage
from skimage.registration import phase_cross_correlation
from threadpoolctl import threadpool_limits

from ptc.core.cfa import channel_positions
from ptc.core.frame import Frame, FrameInfo
from ptc.estimate.bins import outlier_ratios

GREEN_CHANNELS = ("Gr", "Gb")
TAPER = 0.25  # Tukey taper of the detection planes: the outer 12.5 % of each side
SIGNAL_GRID = 64  # signal levels at which the motion test's non-Gaussian threshold is computed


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
    max_match_error : a frame whose match error (0 identical … 1 nothing in common) exceeds this is
        not measurable: a flat or dark scene has nothing to align on.
    misalignment_fraction : a pixel is masked where the predicted misalignment variance exceeds this
        fraction of its predicted shot + read variance.
    motion_tail_probability : a pixel is masked as moving where its variance is this improbable
        (χ² upper tail, N−1 degrees of freedom) under the model.
    motion_dilation_px : radius (full-resolution pixels) by which the motion mask is grown, to catch
        the fringes of a moving object whose excess variance is below the threshold.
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


@dataclass(frozen=True, slots=True)
class Shift:
    """The displacement of one frame against the first, from phase correlation.

    dy, dx : full-resolution pixels (sub-pixel).
    match_error : scikit-image's translation-invariant normalized RMS error of the match
        (dimensionless; 0 = identical planes, near 1 = nothing in common).
    """

    dy: float
    dx: float
    match_error: float

    def as_array(self) -> np.ndarray:
        return np.array([self.dy, self.dx])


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


def coarse_plane(pixels: np.ndarray, info: FrameInfo, bin_px: int) -> np.ndarray:
    """The coarse detection plane: the green (or every) pixels of one tile per ``bin_px`` block, float32, DN.

    Decimated, not binned: it reads 1/bin_px² of the frame (a few ms at 24 MP), and only has to be
    right to about one of its pixels — the fine window makes the sub-pixel estimate.
    """
    h, w = pixels.shape[0] // bin_px, pixels.shape[1] // bin_px
    plane = np.zeros((h, w), dtype=np.float32)
    for r, c in detection_positions(info):
        plane += finite_or_nan(pixels[r:h * bin_px:bin_px, c:w * bin_px:bin_px])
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
    return sp_fft.fft2(tapered(plane), workers=1)


def coarse_spectrum(plane: np.ndarray) -> np.ndarray:
    """Real-input FFT (half spectrum: half the work) of a :func:`tapered` coarse plane."""
    return sp_fft.rfft2(tapered(plane), workers=1)


def correlate(reference: np.ndarray, moving: np.ndarray, upsample_factor: int) -> tuple[np.ndarray, float]:
    """Displacement (dy, dx) of ``moving``'s content against ``reference``'s, in their pixels, and the match error.

    Either argument may be a precomputed :func:`plane_spectrum` (complex) or a real plane.
    """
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
    product = moving_spectrum * reference_spectrum.conj()
    correlation = np.abs(sp_fft.irfft2(product, s=shape, workers=1))
    peak = np.array(np.unravel_index(np.argmax(correlation), correlation.shape), dtype=np.float64)
    size = np.array(correlation.shape)
    return np.where(peak > size // 2, peak - size, peak)


@dataclass(frozen=True)
class Reference:
    """What shift estimation keeps of the first frame (a few MB whatever the frame size).

    bin_px, spectrum, coarse_shape : the coarse plane's decimation, its :func:`coarse_spectrum` and shape.
    fine_origin, fine_plane : the refinement window — the detection plane at the finest binning
        (one CFA period) of a central region starting at full-resolution pixel ``fine_origin`` —
        kept as its :func:`plane_spectrum`, computed once.
    fine_bin_px : full-resolution pixels per fine-plane pixel.
    """

    bin_px: int
    spectrum: np.ndarray
    coarse_shape: tuple[int, int]
    fine_origin: tuple[int, int]
    fine_bin_px: int
    fine_plane: np.ndarray


def make_reference(pixels: np.ndarray, info: FrameInfo, params: AlignParameters) -> Reference:
    """The first frame's coarse spectrum and central refinement window."""
    bin_px = detection_bin_px(pixels.shape, info.period, params.detection_px)
    fine_bin = max(info.period)
    margin = 2 * math.ceil(params.max_shift_px + bin_px)  # room for the displaced window of any accepted frame
    size = [_round_down(min(params.fine_window_px * fine_bin, n - margin), fine_bin) for n in pixels.shape]
    origin = tuple(_round_down((n - s) // 2, fine_bin) for n, s in zip(pixels.shape, size))
    window = pixels[origin[0]:origin[0] + size[0], origin[1]:origin[1] + size[1]]
    coarse = coarse_plane(pixels, info, bin_px)
    return Reference(bin_px, coarse_spectrum(coarse), coarse.shape, origin, fine_bin,
                     plane_spectrum(detection_plane(window, info, fine_bin)))


def estimate_shift(reference: Reference, pixels: np.ndarray, info: FrameInfo, upsample_factor: int = 50) -> Shift:
    """The displacement (full-resolution pixels) of this frame's content against the reference frame's.

    Coarse: cross-correlation of the whole decimated planes (:func:`coarse_plane`). Fine: the reference's central
    window against the same-size window of this frame displaced by the coarse shift (rounded to whole
    fine-plane pixels), so the two windows hold the same content and the taper cannot pull the
    estimate towards zero. Falls back to the coarse shift when the displaced window leaves the frame.
    """
    coarse = correlation_peak(reference.spectrum, coarse_spectrum(coarse_plane(pixels, info, reference.bin_px)),
                              reference.coarse_shape)
    coarse = coarse * reference.bin_px
    error = math.nan
    step = reference.fine_bin_px
    whole = np.round(coarse / step).astype(np.int64) * step
    top = np.asarray(reference.fine_origin) + whole
    size = np.asarray(reference.fine_plane.shape) * step
    if np.any(top < 0) or np.any(top + size > np.asarray(pixels.shape)):
        return Shift(float(coarse[0]), float(coarse[1]), error)
    window = pixels[top[0]:top[0] + size[0], top[1]:top[1] + size[1]]
    fine, error = correlate(reference.fine_plane, detection_plane(window, info, step), upsample_factor)
    total = whole + fine * step
    return Shift(float(total[0]), float(total[1]), error)


def estimate_shifts(frames: Iterable[Frame], params: AlignParameters) -> list[Shift]:
    """Shifts of every frame against the first (whose shift is exactly zero)."""
    out: list[Shift] = []
    reference = None
    for frame in frames:
        if reference is None:
            reference = make_reference(frame.pixels, frame.info, params)
            out.append(Shift(0.0, 0.0, 0.0))
        else:
            out.append(estimate_shift(reference, frame.pixels, frame.info, params.upsample_factor))
    return out


def is_static(shifts: Iterable[Shift], threshold_px: float) -> bool:
    """True when every shift component is below ``threshold_px`` (full-resolution pixels) in magnitude."""
    return all(abs(s.dy) < threshold_px and abs(s.dx) < threshold_px for s in shifts)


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

    ``measured`` is False when the frame could not be matched to the first (no structure to match on,
    or a match error above ``max_match_error``); its shift is then recorded as 0.
    """

    path: str
    shift: Shift
    integer_shift: tuple[int, int]
    used: bool
    measured: bool = True


@dataclass(frozen=True)
class MeterHead:
    """What shift measurement keeps of a burst's first frame: its :class:`Reference`, pixel shape and CFA period."""

    reference: Reference
    shape: tuple[int, int]
    period: tuple[int, int]


class ShiftMeter:
    """Pass 1's shift measurement, in a worker thread beside the accumulation.

    :meth:`stream` yields every frame unchanged as soon as it arrives and hands its shift estimate
    to the worker (FFTs and array passes release the GIL, so it runs on the second core); at most
    ``max_pending`` frames wait there, so memory stays a few frames. :attr:`record` waits for the
    pending estimates and returns one :class:`FrameAlignment` per measured frame, in arrival order.
    Frames whose shift exceeds ``params.max_shift_px`` are marked unused; frames of another size or
    CFA period are passed on unmeasured (the accumulation that consumes them names the mismatch).

    With ``head`` (another meter's :attr:`head`) the frames are the later ones of a burst measured in
    parts: each is measured against that first frame, and the record holds only these frames.
    """

    def __init__(self, params: AlignParameters, max_pending: int = 2, head: MeterHead | None = None):
        self.params, self.max_pending, self.head = params, max_pending, head
        self._record: list[FrameAlignment] = []
        self._pending: deque = deque()  # (frame info, future of its Shift)

    @property
    def record(self) -> list[FrameAlignment]:
        """The alignment of every frame streamed so far (waits for the worker)."""
        while self._pending:
            self._settle_oldest()
        return self._record

    def stream(self, frames: Iterable[Frame]) -> Iterator[Frame]:
        # The refinement's small matrix products (scikit-image's upsampled DFT) gain nothing from BLAS
        # threads, whose spin-waiting took ~15 % of the CPU beside the accumulation: one thread.
        with threadpool_limits(limits=1, user_api="blas"), ThreadPoolExecutor(max_workers=1) as worker:
            for frame in frames:
                if self.head is None:
                    self.head = MeterHead(make_reference(frame.pixels, frame.info, self.params), frame.pixels.shape,
                                          frame.info.period)
                    self._record.append(self._entry(frame.info, Shift(0.0, 0.0, 0.0)))
                elif frame.pixels.shape != self.head.shape or frame.info.period != self.head.period:
                    yield frame
                    continue
                else:
                    self._pending.append((frame.info, worker.submit(
                        estimate_shift, self.head.reference, frame.pixels, frame.info, self.params.upsample_factor)))
                    while len(self._pending) > self.max_pending:
                        self._settle_oldest()
                yield frame

    def _settle_oldest(self) -> None:
        info, future = self._pending.popleft()
        self._record.append(self._entry(info, future.result()))

    def _entry(self, info: FrameInfo, shift: Shift) -> FrameAlignment:
        measured = shift.match_error <= self.params.max_match_error  # False for NaN too
        if not measured:
            shift = Shift(0.0, 0.0, shift.match_error)
        used = measured and max(abs(shift.dy), abs(shift.dx)) <= self.params.max_shift_px
        return FrameAlignment(info.path, shift, integer_cfa_shift(shift, info.period), used, measured)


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
    y, x = np.ogrid[-dilation_px:dilation_px + 1, -dilation_px:dilation_px + 1]
    return ndimage.binary_dilation(flagged, structure=(y * y + x * x) <= dilation_px * dilation_px)
