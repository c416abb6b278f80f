"""Alignment of handheld bursts (ptc.align.shift) against the handheld simulator's truth (ptc.simulate.motion)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ptc.accumulate.burst import BurstStatistics
from ptc.accumulate.moments import ExactMoments
from ptc.align import shift as al
from ptc.characterize.handheld import robust_model
from ptc.core.frame import bayer_layout
from ptc.core.quantization import QUANTIZATION_VARIANCE_DN2
from ptc.estimate.bins import BinningParameters, channel_points
from ptc.estimate.fit import FitParameters, combine_fits, fit_points
from ptc.simulate import load_profile
from ptc.simulate.motion import disk_cover, handheld_burst

N_FRAMES = 16
PARAMS = al.AlignParameters()
# The chart's edges are sharp (σ 0.8 px) and aliased in the 2-px green plane: measured rms error
# 0.05–0.06 px per axis, max 0.15 px, over 3 seeds × 11 frames (0.00 px without motion or object).
SHIFT_RMS_PX, SHIFT_MAX_PX = 0.1, 0.25


def sensor(prnu_fraction: float = 0.0):
    """fullframe-base without PRNU: the fixed pattern that alignment turns into temporal variance
    (κ·σ_p²·μ², see ``al.fixed_pattern_factor``) is a separate term, left out of the gain test."""
    return replace(load_profile("fullframe-base"), prnu_fraction=prnu_fraction)


def true_relative_shifts(truth) -> np.ndarray:
    return truth.motion.shifts_px - truth.motion.shifts_px[0]


@pytest.fixture(scope="module")
def handheld():
    burst, truth = handheld_burst(sensor(), n_frames=N_FRAMES, seed=3)
    return [burst[i] for i in range(N_FRAMES)], truth


@pytest.fixture(scope="module")
def aligned(handheld):
    frames, _ = handheld
    meter = al.ShiftMeter(PARAMS)
    for _ in meter.stream(frames):
        pass
    record = meter.record
    crop = al.burst_crop(frames[0].pixels.shape, record, frames[0].info.period)
    moments = None
    for frame in al.apply_shifts(frames, record, crop):
        if moments is None:
            moments, info = ExactMoments(frame.pixels.shape), frame.info
        moments.add(frame.pixels)
    return moments, info, record, crop


@pytest.mark.slow
def test_shifts_recovered_within_stated_precision():
    errors = []
    for seed in (1, 2):
        burst, truth = handheld_burst(sensor(), n_frames=8, seed=seed)
        shifts = al.estimate_shifts([burst[i] for i in range(8)], PARAMS)
        errors.append(np.array([s.as_array() for s in shifts]) - true_relative_shifts(truth))
    errors = np.concatenate(errors)
    assert np.all(errors[0] == 0.0)
    assert np.sqrt(np.mean(errors ** 2)) < SHIFT_RMS_PX
    assert np.abs(errors).max() < SHIFT_MAX_PX


def test_static_burst_is_static_and_handheld_is_not(handheld):
    burst, _ = handheld_burst(sensor(), n_frames=6, seed=4, max_shift=0.0)
    static = al.estimate_shifts([burst[i] for i in range(6)], PARAMS)
    assert al.is_static(static, PARAMS.static_threshold_px)  # measured ≤ 0.08 px: the moving object pulls
    assert not al.is_static(al.estimate_shifts(handheld[0][:4], PARAMS), PARAMS.static_threshold_px)


@pytest.mark.parametrize("pattern", ["RGGB", "GBRG", "mono"])
def test_whole_period_shifts_keep_every_pixels_channel(pattern):
    layout = ((0,),) if pattern == "mono" else bayer_layout(pattern)[0]
    period = (len(layout), len(layout[0]))
    channel = np.tile(np.asarray(layout), (24 // period[0], 30 // period[1]))
    rng = np.random.default_rng(0)
    whole = [al.integer_cfa_shift(rng.uniform(-5, 5, 2), period) for _ in range(6)]
    assert all(dy % period[0] == 0 and dx % period[1] == 0 for dy, dx in whole)
    crop = al.common_crop(channel.shape, [(0, 0)] + whole, period)
    for shift in whole:
        assert np.array_equal(al.aligned_view(channel, crop, shift), channel[:crop.height, :crop.width])


def test_integer_cfa_shift_rounds_to_the_nearest_period():
    assert al.integer_cfa_shift((2.9, -3.1), (2, 2)) == (2, -4)
    assert al.integer_cfa_shift(al.Shift(0.6, -0.4, 0.0), (1, 1)) == (1, 0)


def test_common_crop_is_the_overlap_and_views_hold_the_same_content():
    scene = np.arange(60 * 80).reshape(60, 80)
    whole = [(0, 0), (2, -4), (-6, 2)]
    frames = [scene[10 - dy:50 - dy, 10 - dx:70 - dx] for dy, dx in whole]  # frame(q) = scene(q − shift)
    crop = al.common_crop(frames[0].shape, whole, (2, 2))
    assert crop == al.Crop(y0=6, x0=4, height=40 - 8, width=60 - 6)
    views = [al.aligned_view(f, crop, s) for f, s in zip(frames, whole)]
    assert all(np.shares_memory(v, f) for v, f in zip(views, frames))
    assert all(np.array_equal(v, views[0]) for v in views)
    with pytest.raises(ValueError):
        al.common_crop((10, 10), [(0, 0), (12, 0)], (2, 2))


def test_burst_crop_covers_the_used_frames_only():
    record = [al.FrameAlignment(f"f{i}", al.Shift(dy, dx, 0.0), (dy, dx), used)
              for i, (dy, dx, used) in enumerate([(0, 0, True), (8, -8, True), (-4, 2, True), (40, 0, False)])]
    crop = al.burst_crop((480, 640), record, (2, 2))
    assert crop == al.Crop(y0=4, x0=8, height=468, width=630)
    assert all(al.fits_crop(crop, (480, 640), r.integer_shift) for r in record if r.used)


def test_fixed_pattern_factor():
    assert al.fixed_pattern_factor([(0, 0)] * 5) == 0.0
    assert al.fixed_pattern_factor([(0, 0), (2, 0), (0, 2), (2, 2)]) == 1.0
    assert al.fixed_pattern_factor([(0, 0), (0, 0), (2, 0), (2, 0)]) == pytest.approx((4 - 8 / 4) / 3)


def test_misalignment_variance_is_exact_on_a_linear_ramp_and_masks_edges():
    y, x = np.mgrid[0:40, 0:60].astype(np.float64)
    rng = np.random.default_rng(1)
    residuals = rng.uniform(-1, 1, (12, 2))
    ramp = 3.0 * y - 2.0 * x
    predicted = al.misalignment_variance(ramp, (2, 2), residuals)
    expected = np.var((3.0 * residuals[:, 0] - 2.0 * residuals[:, 1]), ddof=1)
    assert np.allclose(predicted, expected, rtol=1e-12)
    edge = np.where(x < 30, 100.0, 4000.0)  # a step between two flat areas
    extra = al.misalignment_variance(edge, (2, 2), residuals)
    mask = al.misalignment_mask(extra, al.model_variance(edge, 1 / 6, 1.0, QUANTIZATION_VARIANCE_DN2), 0.05)
    assert mask[:, 28:32].all() and not mask[:, :26].any() and not mask[:, 34:].any()


def fitted_model(moments, info, drop=None) -> tuple[np.ndarray, np.ndarray]:
    """(a, b) and their covariance from the estimate/fit stages, pixels in ``drop`` left out."""
    variance = moments.variance()
    if drop is not None:
        variance[drop] = np.nan
    burst = BurstStatistics(info, _Moments(moments.n_frames, moments.mean(), variance),
                            np.ones((moments.n_frames, len(info.channel_names))), 0, [])
    fits = [fit_points(p, FitParameters())[0] for p in channel_points(burst, BinningParameters(), correct_drift=False)]
    theta, cov, _ = combine_fits(fits, FitParameters().misfit_sigma)
    return theta, cov


def fitted_gain(moments, info, drop=None) -> tuple[float, float]:
    """Gain K = 1/a (e-/DN) and its standard error."""
    theta, cov = fitted_model(moments, info, drop)
    return 1.0 / theta[0], float(np.sqrt(cov[0][0])) / theta[0] ** 2


class _Moments:
    """Precomputed mean and variance behind the accumulator interface the estimate stage reads."""

    def __init__(self, n_frames, mean, variance):
        self.n_frames, self._mean, self._variance = n_frames, mean, variance
        self.shape = mean.shape

    def subset(self, index):
        return _Moments(self.n_frames, self._mean[index], self._variance[index])

    def mean(self):
        return self._mean.copy()

    def variance(self):
        return self._variance.copy()


def alignment_masks(moments, info, record, iterations: int = 3):
    """The misalignment and motion masks, refined with the model they let through (as the lead would)."""
    black = np.tile(info.black_map(), (info.height // info.period[0], info.width // info.period[1]))
    mean, variance = moments.mean(), moments.variance()
    signal = mean - black
    residuals = al.residual_shifts([r.shift for r in record if r.used], [r.integer_shift for r in record if r.used])
    # first pass, without a model: compare the predicted misalignment term with the observed variance
    drop = al.misalignment_mask(al.misalignment_variance(mean, info.period, residuals), np.maximum(variance, 1.0),
                                PARAMS.misalignment_fraction)
    for _ in range(iterations):
        a, b, _ = robust_model(signal, variance, drop, info, moments.n_frames)
        model = al.model_variance(signal, a, b, QUANTIZATION_VARIANCE_DN2)
        extra = al.misalignment_variance(mean, info.period, residuals, model / moments.n_frames)
        misaligned = al.misalignment_mask(extra, model, PARAMS.misalignment_fraction)
        moving = al.motion_mask(signal, variance, moments.n_frames, a, b, PARAMS.motion_tail_probability,
                                PARAMS.motion_dilation_px, np.maximum(extra, 0.0),
                                floor_dn2=QUANTIZATION_VARIANCE_DN2)
        drop = misaligned | moving
    return misaligned, moving


@pytest.fixture(scope="module")
def masks(aligned):
    return alignment_masks(*aligned[:3])


def test_naive_gain_is_biased_and_aligned_masked_gain_is_right(handheld, aligned, masks):
    frames, truth = handheld
    naive = ExactMoments(frames[0].pixels.shape)
    for frame in frames:
        naive.add(frame.pixels)
    k_true = truth.sensor.gain_e_per_dn
    gain, stderr = fitted_gain(naive, frames[0].info)
    assert abs(gain - k_true) > 10 * stderr and abs(gain / k_true - 1) > 0.2
    moments, info, record, crop = aligned
    assert all(r.used for r in record)
    gain, stderr = fitted_gain(moments, info, masks[0] | masks[1])
    assert abs(gain - k_true) < 4 * stderr
    assert stderr / k_true < 0.002


def test_motion_mask_catches_the_moving_object(handheld, aligned, masks):
    _, truth = handheld
    moments, info, record, crop = aligned
    motion = truth.motion
    origin = np.array([crop.y0, crop.x0])
    cover = np.array([disk_cover((info.height, info.width), c + s - origin - np.asarray(r.integer_shift),
                                 motion.object_radius_px)
                      for c, s, r in zip(motion.object_centres_px, motion.shifts_px, record)])
    moved = cover.max(axis=0) - cover.min(axis=0) > 0.5   # the object came or went here
    near = cover.max(axis=0) > 0.0 + 1e-3                 # the object was ever here (soft edge included)
    misaligned, moving = masks
    recall = np.count_nonzero(moving & moved) / np.count_nonzero(moved)
    # beyond the object it flags the sharpest chart edges (curvature the gradient term misses); among
    # the pixels the misalignment mask keeps, nearly all it flags are the object's
    extra = moving & ~misaligned
    precision = np.count_nonzero(extra & near) / np.count_nonzero(extra)
    print(f"motion mask: recall {recall:.4f}, precision {precision:.4f} outside the misalignment mask, "
          f"{np.count_nonzero(moving & near) / np.count_nonzero(moving):.4f} overall; flagged {moving.mean():.4f}, "
          f"misaligned {misaligned.mean():.4f}, object region {near.mean():.4f}")
    assert recall > 0.99
    assert precision > 0.8  # measured 0.87 (seed 3): the 3-px dilation reaches past the object


@pytest.mark.parametrize("n", [1, 2, 3, 10, 511, 768])
@pytest.mark.parametrize("alpha", [0.0, 0.25, 0.5, 1.0])
def test_tukey_window_is_scipys(n, alpha):
    from scipy.signal import windows

    np.testing.assert_allclose(al.tukey_1d(n, alpha), windows.tukey(n, alpha), atol=1e-12)


def _streamed_record(meter: al.ShiftMeter, frames) -> list:
    for _ in meter.stream(frames):
        pass
    return meter.record


def test_a_head_built_ahead_is_taken_by_the_meter_of_that_first_frame_only_with_the_same_record(handheld):
    """start_head (the CLI builds the first frame's reference while ptc imports) changes when the reference is
    built, never what is measured; a meter whose first frame or parameters differ builds its own."""
    frames = handheld[0][:4]
    expected = _streamed_record(al.ShiftMeter(PARAMS), frames)
    for first, params, taken in ((frames[0], PARAMS, True), (frames[1], PARAMS, False),
                                 (frames[0], replace(PARAMS, max_shift_px=PARAMS.max_shift_px + 1), False)):
        al.start_head(lambda first=first: first, params)
        meter = al.ShiftMeter(PARAMS)
        ahead = al._ahead[0]
        assert _streamed_record(meter, frames) == expected
        assert not al._ahead and (meter.head is ahead.head.result()) == taken
