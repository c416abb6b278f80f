"""Property-based numerical invariants of the whole pipeline (see docs/numerics.md for the numbers).

Examples are kept small and few (hypothesis deadlines off) so the file runs in well under 40 s.
"""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ptc.accumulate.moments import ExactMoments, FloatMoments
from ptc.characterize.burst import Parameters, characterize_frames
from ptc.core.frame import Frame
from ptc.simulate import load_profile, simulate_burst
from ptc.simulate.profiles import resized

FEW = settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _frames(width=128, height=96, n_frames=6, seed=0, name="phone-base", **scene):
    burst, truth = simulate_burst(resized(load_profile(name), width, height), "ramp", n_frames=n_frames,
                                  seed=seed, **scene)
    return [burst[i] for i in range(n_frames)], truth


def _summary(result):
    return {key: (e.value, e.stderr, tuple(e.flags)) for key, e in result.summary.items()}


# --- frame order ---------------------------------------------------------------------------------

ORDER_FRAMES, _ = _frames()
ORDER_STATIC = _summary(characterize_frames(ORDER_FRAMES, Parameters(correct_drift=False)))
ORDER_DEFAULT = _summary(characterize_frames(ORDER_FRAMES))


@FEW
@given(st.permutations(range(len(ORDER_FRAMES))))
def test_frame_order_leaves_the_result_bit_identical_without_drift_correction(order):
    """The sums are exact integers, so every summary value and stderr must be the same bits."""
    result = characterize_frames([ORDER_FRAMES[i] for i in order], Parameters(correct_drift=False))
    assert _summary(result) == ORDER_STATIC


@FEW
@given(st.permutations(range(len(ORDER_FRAMES))))
def test_frame_order_leaves_the_default_result_bit_identical(order):
    """With drift correction on too: the drift tiles are chosen from the burst's mean, the factors'
    mean and variance summed in sorted order."""
    result = characterize_frames([ORDER_FRAMES[i] for i in order])
    assert _summary(result) == ORDER_DEFAULT


# --- merging partial statistics ----------------------------------------------------------------------

def _random_burst(seed, n, shape=(5, 7), high=65535):
    rng = np.random.default_rng(seed)
    return [rng.integers(0, high + 1, shape).astype(np.uint16) for _ in range(n)]


def _split(draw_labels, frames, make):
    parts = {}
    for label, frame in zip(draw_labels, frames):
        parts.setdefault(label, make(frame.shape)).add(frame)
    pieces = list(parts.values())
    merged = pieces[0]
    for piece in pieces[1:]:
        merged.merge(piece)
    return merged


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2 ** 16), data=st.data())
def test_merging_random_splits_equals_one_pass(seed, data):
    n = data.draw(st.integers(2, 12), label="n_frames")
    labels = data.draw(st.lists(st.integers(0, 3), min_size=n, max_size=n), label="part of each frame")
    frames = _random_burst(seed, n)
    # ExactMoments: integer sums, so the merge is exact — bit-identical sums, mean and variance
    whole = ExactMoments(frames[0].shape)
    for f in frames:
        whole.add(f)
    merged = _split(labels, frames, ExactMoments)
    np.testing.assert_array_equal(merged.sum_x.astype(np.uint64), whole.sum_x.astype(np.uint64))
    np.testing.assert_array_equal(merged.sum_x2, whole.sum_x2)
    assert merged.n_frames == whole.n_frames
    np.testing.assert_array_equal(merged.variance(), whole.variance())
    # FloatMoments: Chan's formula around different shifts — equal within float64 rounding
    floats = [f.astype(np.float64) for f in frames]
    if data.draw(st.booleans(), label="with NaN/Inf"):
        rng = np.random.default_rng(seed + 1)
        for f in floats:
            f.reshape(-1)[rng.integers(0, f.size)] = rng.choice([np.nan, np.inf, -np.inf])
    one = FloatMoments(floats[0].shape)
    for f in floats:
        one.add(f)
    parts = _split(labels, floats, FloatMoments)
    np.testing.assert_array_equal(parts.count(), one.count())
    assert parts.n_nonfinite == one.n_nonfinite
    np.testing.assert_allclose(parts.mean(), one.mean(), rtol=1e-13, atol=1e-9, equal_nan=True)
    np.testing.assert_allclose(parts.variance(), one.variance(), rtol=1e-10, atol=1e-6, equal_nan=True)


# --- a constant added to the raw data and to the black level ----------------------------------------

SHIFT_FRAMES, SHIFT_TRUTH = _frames(seed=1)
SHIFT_BASE = characterize_frames(SHIFT_FRAMES)


def _shifted(frames, c):
    out = []
    for f in frames:
        black = tuple(tuple(v + c for v in row) for row in f.info.black_level_dn)
        info = f.info.with_changes(black_level_dn=black, white_level_dn=f.info.white_level_dn + c)
        out.append(Frame(info, (f.pixels.astype(np.int64) + c).astype(np.uint16)))
    return out


@FEW
@given(st.integers(1, 65535 - 4095))
def test_constant_offset_on_data_and_black_leaves_gain_and_read_noise_unchanged(c):
    """Within float rounding, not bit-identical: the per-pixel variances are exact integers ratios
    (bit-identical), but the black-subtracted means (Σx + N·c)/N − (black + c) round differently."""
    shifted = characterize_frames(_shifted(SHIFT_FRAMES, c))
    for key in ("gain_e_per_dn", "read_noise_e", "read_noise_dn", "full_well_e", "noise_floor_e"):
        before, after = SHIFT_BASE.summary[key], shifted.summary[key]
        assert after.value == pytest.approx(before.value, rel=1e-11), key
        assert after.stderr == pytest.approx(before.stderr, rel=1e-9), key
        assert after.flags == before.flags


def test_constant_offset_leaves_per_pixel_variance_bit_identical():
    a, b = ExactMoments(SHIFT_FRAMES[0].pixels.shape), ExactMoments(SHIFT_FRAMES[0].pixels.shape)
    for f, g in zip(SHIFT_FRAMES, _shifted(SHIFT_FRAMES, 60000)):
        a.add(f.pixels)
        b.add(g.pixels)
    np.testing.assert_array_equal(a.variance(), b.variance())


# --- more light scales the signal, not the gain ---------------------------------------------------------

LIGHT_BASE_LEVEL = 0.9
LIGHT_FRAMES, LIGHT_TRUTH = _frames(192, 144, n_frames=8, seed=5, level=LIGHT_BASE_LEVEL)
LIGHT_BASE = characterize_frames(LIGHT_FRAMES).summary


@settings(max_examples=4, deadline=None)
@given(st.floats(0.25, 0.85))
def test_more_light_scales_signal_not_gain(level):
    frames, _ = _frames(192, 144, n_frames=8, seed=5, level=level)
    s = characterize_frames(frames).summary
    g, g0 = s["gain_e_per_dn"], LIGHT_BASE["gain_e_per_dn"]
    assert abs(g.value - g0.value) < 4 * math.hypot(g.stderr, g0.stderr)
    # the ramp stays below white: the full well is the highest pixel signal, which scales with the light
    full_well = s["full_well_e"]
    assert "from_highest_signal" in full_well.flags
    if "model_misfit" in full_well.flags:
        # A chance misfit (χ² beyond misfit_sigma = 3: ~0.1 % of channel fits, ~2 % of this test's runs; e.g.
        # level 0.78947, channel B: χ² 46 on 14 dof; 484 fits over levels 0.25…0.85 were calibrated, none
        # flagged): a highest signal that never clips is then withheld, as documented (ptc.estimate.misfit).
        assert "withheld_model_misfit" in full_well.flags and math.isnan(full_well.value)
        return
    ratio = full_well.value / LIGHT_BASE["full_well_e"].value
    assert ratio == pytest.approx(level / LIGHT_BASE_LEVEL, rel=0.03)


# --- the standard error shrinks with N and P as the statistics say ---------------------------------

@pytest.mark.parametrize("width,height", [(192, 144), (256, 192), (384, 288)])
@pytest.mark.parametrize("n_frames", [2, 4, 8, 16])
def test_gain_stderr_follows_sqrt_2_over_n_minus_1_p(width, height, n_frames):
    frames, truth = _frames(width, height, n_frames=n_frames, seed=2)
    gain = characterize_frames(frames).summary["gain_e_per_dn"]
    predicted = math.sqrt(2.0 / ((n_frames - 1) * width * height))
    assert 0.7 < (gain.stderr / gain.value) / predicted < 1.3
