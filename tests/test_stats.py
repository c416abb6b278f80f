"""Streaming accumulators: exact for integers, stable for floats, mergeable, order-free."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ptc.accumulate.moments import ExactMoments, FloatMoments, moments_for


def _burst(n, shape=(6, 8), high=65535, seed=0, dtype=np.uint16):
    rng = np.random.default_rng(seed)
    return [rng.integers(0, high + 1, shape).astype(dtype) for _ in range(n)]


def _reference(frames):
    stack = np.stack([f.astype(np.float64) for f in frames])  # test reference only: small data
    return stack.mean(axis=0), stack.var(axis=0, ddof=1)


def test_exact_moments_match_reference_at_full_16_bit_range():
    frames = _burst(20)
    m = ExactMoments(frames[0].shape)
    for f in frames:
        m.add(f)
    mean, var = _reference(frames)
    np.testing.assert_array_equal(m.mean(), mean)
    np.testing.assert_allclose(m.variance(), var, rtol=1e-12)


def test_squares_do_not_wrap_for_uint16():
    frames = [np.full((3, 3), 65535, np.uint16), np.full((3, 3), 65534, np.uint16)]
    m = ExactMoments((3, 3))
    for f in frames:
        m.add(f)
    np.testing.assert_array_equal(m.variance(), np.full((3, 3), 0.5))


def test_exact_variance_survives_large_black_level():
    """Black level 60000 with σ ≈ 1 DN: float32 sums would fail; exact integers do not."""
    rng = np.random.default_rng(3)
    frames = [(60000 + rng.integers(-2, 3, (50, 50))).astype(np.uint16) for _ in range(200)]
    m = ExactMoments((50, 50))
    for f in frames:
        m.add(f)
    _, var = _reference(frames)
    np.testing.assert_allclose(m.variance(), var, rtol=1e-12)


def test_merge_equals_one_pass_for_both_accumulators():
    frames = _burst(9, high=4095)
    for make in (ExactMoments, FloatMoments):
        whole, left, right = make((6, 8)), make((6, 8)), make((6, 8))
        for i, f in enumerate(frames):
            whole.add(f)
            (left if i < 4 else right).add(f)
        left.merge(right)
        np.testing.assert_allclose(left.mean(), whole.mean(), rtol=1e-12)
        np.testing.assert_allclose(left.variance(), whole.variance(), rtol=1e-10)


@settings(max_examples=30, deadline=None)
@given(st.permutations(list(range(7))))
def test_frame_order_does_not_change_exact_results(order):
    frames = _burst(7, high=16383, seed=11)
    a, b = ExactMoments((6, 8)), ExactMoments((6, 8))
    for f in frames:
        a.add(f)
    for i in order:
        b.add(frames[i])
    np.testing.assert_array_equal(a.sum_x, b.sum_x)
    np.testing.assert_array_equal(a.sum_x2, b.sum_x2)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.integers(1, 4), st.sampled_from([255, 4095, 16383, 46340, 46341, 65535])),
                min_size=1, max_size=40))
@pytest.mark.slow
def test_sums_are_exact_however_frames_are_grouped_and_whatever_their_peaks(calls):
    """Frames added singly or several per call, with peaks that fill the uint32 block of squares at
    different rates (12/14-bit: many frames per block; > 46 340 DN: straight to the uint64 total),
    give exactly the integer sums; tiles are smaller than the frame so the tile loop runs."""
    rng = np.random.default_rng(len(calls))
    shape = (301, 700)  # 210 700 pixels: more than three tiles, the last one partial
    m = ExactMoments(shape)
    expected_x = np.zeros(shape, dtype=object)
    expected_x2 = np.zeros(shape, dtype=object)
    frames = 0
    for count, peak in calls:
        group = [rng.integers(0, peak + 1, shape).astype(np.uint16) for _ in range(count)]
        for frame in group:
            frame.flat[rng.integers(frame.size)] = peak  # the peak is reached
            expected_x += frame.astype(object)
            expected_x2 += frame.astype(object) ** 2
        m.add(*group)
        frames += count
    assert m.n_frames == frames and m.max_value == max(peak for _, peak in calls)
    np.testing.assert_array_equal(m.sum_x.astype(object), expected_x)
    np.testing.assert_array_equal(m.sum_x2.astype(object), expected_x2)
    if frames > 1:
        exact = (frames * expected_x2 - expected_x * expected_x) / (frames * (frames - 1))
        np.testing.assert_allclose(m.variance(), exact.astype(np.float64), rtol=1e-13)


def test_float_moments_tiny_variance_around_large_mean():
    rng = np.random.default_rng(5)
    frames = [1e6 + 1e-3 * rng.standard_normal((20, 20)) for _ in range(64)]
    m = FloatMoments((20, 20))
    for f in frames:
        m.add(f)
    _, var = _reference(frames)
    np.testing.assert_allclose(m.variance(), var, rtol=1e-6)
    assert abs(np.mean(m.variance()) - 1e-6) < 4 * 1e-6 * np.sqrt(2 / 63) / 20


def test_float_moments_skip_nonfinite_pixels_and_count_them():
    frames = [np.ones((4, 4)) * v for v in (1.0, 2.0, 3.0)]
    frames[1][0, 0] = np.nan
    frames[2][1, 1] = np.inf
    m = FloatMoments((4, 4))
    for f in frames:
        m.add(f)
    assert m.n_nonfinite == 2
    assert m.count()[0, 0] == 2 and m.mean()[0, 0] == 2.0
    assert m.variance()[0, 0] == pytest.approx(2.0)
    assert m.variance()[2, 2] == pytest.approx(1.0)


def test_moments_for_picks_exact_only_for_small_unsigned_ints():
    assert isinstance(moments_for(np.zeros((2, 2), np.uint16)), ExactMoments)
    assert isinstance(moments_for(np.zeros((2, 2), np.uint8)), ExactMoments)
    assert isinstance(moments_for(np.zeros((2, 2), np.int32)), FloatMoments)
    assert isinstance(moments_for(np.zeros((2, 2), np.float32)), FloatMoments)


def test_variance_needs_two_frames():
    m = ExactMoments((2, 2))
    m.add(np.zeros((2, 2), np.uint16))
    with pytest.raises(ValueError):
        m.variance()


def test_populated_sums_are_zeroed_writable_arrays_of_their_shape():
    from ptc.accumulate.moments import POPULATE_MIN_BYTES, populated_zeros

    for shape, dtype in (((2048, 1024), np.uint32), ((3, 5), np.uint32), ((1024, 1024), np.uint64)):
        a = populated_zeros(shape, dtype)
        assert a.shape == shape and a.dtype == dtype and a.flags.writeable and a.flags.c_contiguous
        assert not a.any()
        assert (a.base is not None) == (a.nbytes >= POPULATE_MIN_BYTES)  # mapped once large, else np.zeros
        a[-1, -1] = 7
        assert a.sum() == 7


def test_exact_moments_in_populated_sums_equal_the_reference(monkeypatch):
    """Sums mapped by populated_zeros (every array here, the threshold lowered), flushed into a mapped
    uint64 total and added there directly, are the exact integers."""
    import ptc.accumulate.moments as moments

    monkeypatch.setattr(moments, "POPULATE_MIN_BYTES", 0)
    frames = _burst(12, shape=(37, 41), high=46341, seed=5) + _burst(3, shape=(37, 41), high=65535, seed=6)
    m = ExactMoments((37, 41))
    for i in range(0, len(frames), 2):
        m.add(*frames[i:i + 2])
    assert m.sum_x.base is not None and m._total_x2 is not None and m._total_x2.base is not None
    stack = np.stack(frames).astype(np.int64)
    np.testing.assert_array_equal(m.sum_x, stack.sum(axis=0))
    np.testing.assert_array_equal(m.sum_x2, (stack * stack).sum(axis=0))


def test_populated_sums_fall_back_to_numpy_where_the_mapping_fails(monkeypatch):
    import mmap

    from ptc.accumulate.moments import populated_zeros

    def refuse(*args, **kwargs):
        raise OSError(12, "Cannot allocate memory")

    monkeypatch.setattr(mmap, "mmap", refuse)
    a = populated_zeros((2048, 1024), np.uint32)
    assert a.base is None and a.shape == (2048, 1024) and not a.any()
