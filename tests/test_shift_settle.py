"""The gradient method settles a static frame on its own (issue 16: the shift measurement at < 10 % of a
decode): the correlation search runs only when the gradient estimate is not conclusive or the frame moved;
the pieces that changed for speed give the same numbers as before, bit for bit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import ndimage

from ptc.align import shift as al
from ptc.simulate import load_profile
from ptc.simulate.motion import handheld_burst
from ptc.simulate.profiles import resized

PARAMS = al.AlignParameters()


@pytest.mark.parametrize("shape", [(500, 750), (251, 375), (125, 187), (62, 93), (31, 46), (16, 17), (9, 8)])
def test_block_means_2x2_is_numpys_mean_bit_for_bit(shape):
    rng = np.random.default_rng(shape[0])
    plane = rng.normal(1000.0, 300.0, shape) * rng.uniform(0.1, 10.0, shape)
    h, w = shape[0] // 2, shape[1] // 2
    expected = plane[:2 * h, :2 * w].reshape(h, 2, w, 2).mean(axis=(1, 3))
    assert np.array_equal(al.block_means_2x2(plane), expected)


def _burst(max_shift: float, n: int = 3):
    burst, truth = handheld_burst(load_profile("fullframe-base"), n_frames=n, seed=5, max_shift=max_shift, scene="smooth",
                                  object_fraction=0.0)
    return [burst[i] for i in range(n)], truth.motion.shifts_px - truth.motion.shifts_px[0]


@pytest.fixture(scope="module")
def static():
    return _burst(0.0)


@pytest.fixture(scope="module")
def moved():
    return _burst(6.0)


def _chain(reference, frame, finest=None):
    """This frame's planes and the gradient refinement down to plane ``finest`` (None: :func:`coarse_gradient`)."""
    plane = al.block_plane(frame.pixels, reference.bin_px)
    planes = al.pyramid(plane, reference.bin_px, PARAMS.gradient_min_side_px)
    if finest is None:
        return planes, al.coarse_gradient(reference.levels, planes, PARAMS)
    return planes, al.gradient_shift(reference.levels, planes, PARAMS, finest=finest)


@pytest.mark.slow
@pytest.mark.parametrize("burst", ["static", "moved"])
def test_the_gradient_refinement_resumed_on_the_finest_plane_is_one_refinement_over_all(burst, request):
    frames, _ = request.getfixturevalue(burst)
    reference = al.make_reference(frames[0].pixels, frames[0].info, PARAMS)
    for frame in frames[1:]:
        planes, whole = _chain(reference, frame, 0)
        for coarse in (_chain(reference, frame, 1)[1], al.coarse_gradient(reference.levels, planes, PARAMS)):
            resumed = al.gradient_shift(reference.levels, planes, PARAMS, chain=coarse)
            assert whole.best is not None and resumed.best is not None
            assert whole.best[2] == resumed.best[2] and whole.stopped == resumed.stopped
            assert np.array_equal(whole.best[0], resumed.best[0]) and np.array_equal(whole.best[1], resumed.best[1])


@pytest.mark.slow
def test_a_static_smooth_frame_is_settled_by_the_gradient_method_with_an_honest_error(static):
    frames, _ = static
    reference = al.make_reference(frames[0].pixels, frames[0].info, PARAMS)
    for frame in frames[1:]:
        shift = al.estimate_shift(reference, frame.pixels, frame.info, PARAMS)
        assert shift.method == "gradient" and math.isnan(shift.match_error)   # no correlation search ran
        assert not shift.significant(PARAMS.shift_significance_sigma)
        assert PARAMS.shift_floor_px <= shift.dy_stderr < 0.1 and PARAMS.shift_floor_px <= shift.dx_stderr < 0.1
        assert abs(shift.dy) < 3 * shift.dy_stderr and abs(shift.dx) < 3 * shift.dx_stderr   # truth: 0


@pytest.mark.slow
def test_a_moved_frame_is_not_settled_and_is_measured_as_before(moved):
    frames, true = moved
    reference = al.make_reference(frames[0].pixels, frames[0].info, PARAMS)
    for frame, (dy, dx) in zip(frames[1:], true[1:]):
        planes, coarse = _chain(reference, frame)
        assert not al.settled_by_gradient(reference.levels[0], planes[0][0], coarse, PARAMS)
        shift = al.estimate_shift(reference, frame.pixels, frame.info, PARAMS)
        assert shift.significant(PARAMS.shift_significance_sigma)
        assert abs(shift.dy - dy) < 4 * shift.dy_stderr and abs(shift.dx - dx) < 4 * shift.dx_stderr


def _vignetted_texture(width: int, height: int, depth: float, light: float, contrast: float, seed: int):
    """A phone-base frame's info, and ``frame(dy, dx)``: fine texture (0.7 px, relative ``contrast``) moved by
    whole pixels under a vignette of ``depth`` that stays put, ``light`` e- at the centre, Poisson noise."""
    info = handheld_burst(resized(load_profile("phone-base"), width, height), n_frames=1, max_shift=0.0,
                          object_fraction=0.0)[0][0].info
    rng = np.random.default_rng(seed)
    margin = 20
    texture = ndimage.gaussian_filter(rng.normal(size=(height + 2 * margin, width + 2 * margin)), 0.7)
    texture /= texture.std()
    y, x = np.mgrid[0:height, 0:width]
    vignette = 1.0 - depth * (((y - height / 2) / height) ** 2 + ((x - width / 2) / width) ** 2)
    black = float(np.mean(info.black_level_dn))

    def frame(dy: int, dx: int) -> np.ndarray:
        moved = texture[margin - dy:margin - dy + height, margin - dx:margin - dx + width]
        return (black + rng.poisson(np.maximum(light * vignette * (1.0 + contrast * moved), 0.0))).astype(np.uint16)

    return info, frame


def test_motion_only_the_finest_plane_sees_overrules_a_coarse_estimate_of_zero():
    """Fine texture that moved under a coarse pattern that stays put (a lens's vignetting): the coarse
    planes see no motion, the finest one does, so the frame goes on to the correlation search."""
    info, frame = _vignetted_texture(768, 512, depth=0.8, light=2000.0, contrast=0.3, seed=7)

    reference = al.make_reference(frame(0, 0), info, PARAMS)
    static = al.GradientChain((np.zeros(2), np.eye(2) * 1e-6, 1), False, 1)   # "the coarse planes say 0 ± 0.001 px"
    for (dy, dx), settled in (((0, 0), True), ((2, 0), False), ((0, 2), False)):
        plane = al.block_plane(frame(dy, dx), reference.bin_px)
        assert al.settled_by_gradient(reference.levels[0], np.asarray(plane, np.float64), static, PARAMS) is settled
        shift = al.estimate_shift(reference, frame(dy, dx), info, PARAMS)
        assert shift.significant(PARAMS.shift_significance_sigma) is not settled
        assert round(shift.dy) == dy and round(shift.dx) == dx


@pytest.mark.slow
def test_a_disagreement_between_planes_is_never_settled(static):
    frames, _ = static
    reference = al.make_reference(frames[0].pixels, frames[0].info, PARAMS)
    planes, coarse = _chain(reference, frames[1])
    assert al.settled_by_gradient(reference.levels[0], planes[0][0], coarse, PARAMS)
    stopped = al.GradientChain(coarse.best, True, coarse.tried)
    assert not al.settled_by_gradient(reference.levels[0], planes[0][0], stopped, PARAMS)
    assert not al.settled_by_gradient(reference.levels[0], planes[0][0], al.GradientChain(), PARAMS)


@pytest.mark.parametrize("shift_px", [(2, 0), (0, 2), (1, 1)])
def test_faint_fine_texture_that_moved_is_seen_through_the_24_mp_binning(shift_px):
    """Texture of 0.3 % contrast at a 0.7 px scale, under a vignette that stays put, binned 8 × 8 as a 24 MP
    frame is (``detection_px`` 192 on a 1536-px frame): the move is measured, never settled as static."""
    params = al.AlignParameters(detection_px=192)
    info, frame = _vignetted_texture(1536, 1024, depth=0.5, light=8000.0, contrast=0.003, seed=0)

    reference = al.make_reference(frame(0, 0), info, params)
    assert reference.bin_px == 8
    pixels = frame(*shift_px)
    planes = al.pyramid(al.block_plane(pixels, reference.bin_px), reference.bin_px, params.gradient_min_side_px)
    assert not al.settled_by_gradient(reference.levels[0], planes[0][0],
                                      al.coarse_gradient(reference.levels, planes, params), params)
    shift = al.estimate_shift(reference, pixels, info, params)
    assert shift.significant(params.shift_significance_sigma)
    assert abs(shift.dy - shift_px[0]) < 0.4 and abs(shift.dx - shift_px[1]) < 0.4
