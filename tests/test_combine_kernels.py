"""The compiled column sort equals numpy's bit for bit, the median by selection the sorted median (issue 16)."""

from __future__ import annotations

import numpy as np
import pytest

from ptc.astro import combine
from ptc.astro.combine import CombineParameters, combine_stack


@pytest.fixture(scope="module")
def compiled():
    module = combine.kernels()
    assert module is not None, "numba is in the test extras: install .[test]"
    return module


def _stacks():
    rng = np.random.default_rng(16)
    for n in (2, 3, 4, 5, 10, 29, 30, 64):
        for dtype, high in ((np.uint16, 65535), (np.uint8, 255), (np.int32, 2 ** 31 - 1), (np.uint16, 3)):
            stack = rng.integers(0, high, (n, 1537), endpoint=True).astype(dtype)  # high = 3: many ties
            stack[:, :5] = stack[0, 0]  # constant columns
            yield stack


def test_sort_columns_equals_numpy_sort(compiled):
    for stack in _stacks():
        ours = stack.copy()
        compiled.sort_columns(ours)
        np.testing.assert_array_equal(ours, np.sort(stack, axis=0))


def test_sorting_network_sorts_every_frame_count(compiled):
    """Every N the kernel takes, on values with many ties, a block boundary inside the columns."""
    rng = np.random.default_rng(2)
    for n in range(2, compiled.MAX_FRAMES + 1):
        stack = rng.integers(0, 7, (n, compiled.BLOCK_PIXELS + 3)).astype(np.uint16)
        ours = stack.copy()
        compiled.sort_columns(ours)
        np.testing.assert_array_equal(ours, np.sort(stack, axis=0))


@pytest.mark.parametrize("use_kernel", [True, False])
def test_integer_median_equals_the_sorted_median(compiled, monkeypatch, use_kernel):
    if not use_kernel:
        monkeypatch.setitem(combine._KERNELS, "module", None)
    for stack in _stacks():
        n = stack.shape[0]
        ordered = np.sort(stack, axis=0)
        before = stack.copy()
        expected = 0.5 * (ordered[(n - 1) // 2].astype(np.float64) + ordered[n // 2])
        np.testing.assert_array_equal(combine.integer_median(stack), expected)
        np.testing.assert_array_equal(stack, before)  # not overwritten unless allowed


@pytest.mark.parametrize("method", combine.METHODS)
def test_combine_stack_is_the_same_with_and_without_the_kernels(compiled, monkeypatch, method):
    rng = np.random.default_rng(5)
    for n in (3, 5, 10, 30):
        stack = rng.normal(500, 4, (n, 40, 61)).round().astype(np.uint16)
        stack[rng.integers(0, n), rng.integers(0, 40, 30), rng.integers(0, 61, 30)] = 5000  # cosmic rays
        params = CombineParameters(method=method)
        with_kernels = combine_stack(stack, params)
        monkeypatch.setitem(combine._KERNELS, "module", None)
        without = combine_stack(stack, params)
        monkeypatch.setitem(combine._KERNELS, "module", compiled)
        np.testing.assert_array_equal(with_kernels[0], without[0])
        np.testing.assert_array_equal(with_kernels[1], without[1])


def _float_columns(rng, n, p, missing):
    """Sorted float32 columns relative to their middle value, +inf where values are missing (as combine makes)."""
    stack = rng.normal(500, 3, (n, p)).astype(np.float32)
    stack[rng.integers(0, n, p // 7), rng.integers(0, p, p // 7)] = 3000.0  # outliers
    if missing:
        stack[rng.random((n, p)) < 0.2] = np.nan
        stack[:, :3] = np.nan  # pixels without a value
    columns, finite = combine.sorted_columns(stack)
    return columns.d, finite


def _sub_intervals(rng, n, missing):
    """:func:`_float_columns` of 3001 pixels (column-major for n = 5, as a column subset ``d[:, pixels]`` is) and
    a sub-interval [lo, hi) of each pixel's finite values, one value off either end at random."""
    d, finite = _float_columns(rng, n, 3001, missing)
    if n == 5:
        d = np.asfortranarray(d)
    p = d.shape[1]
    lo = rng.integers(0, 2, p).clip(max=np.maximum(finite - 1, 0))
    hi = np.maximum(finite - rng.integers(0, 2, p), lo)
    return d, lo, hi


@pytest.mark.parametrize("missing", [False, True])
def test_winsorized_kernels_equal_the_numpy_path(compiled, monkeypatch, missing):
    """One winsorization step and the whole iteration, compiled and in numpy, on sub-intervals, with +inf
    (missing) values, early stops and non-finite scales: equal bit for bit."""
    rng = np.random.default_rng(7)
    for n in (2, 5, 30):
        d, lo, hi = _sub_intervals(rng, n, missing)
        p = d.shape[1]
        centre = rng.normal(0, 1, p)
        sigma = np.abs(rng.normal(2, 1, p))
        sigma[:5] = [np.inf, np.nan, 0.0, 1e-9, 1e9]
        enough = np.where(rng.random(p) < 0.5, np.abs(rng.normal(2, 1, p)), np.inf)
        params = CombineParameters()
        runs = []
        for module in (compiled, None):
            monkeypatch.setitem(combine._KERNELS, "module", module)
            with np.errstate(invalid="ignore"):  # the infinite and NaN scales given
                runs.append([combine.winsorized_step(d, centre, sigma, np.maximum(hi - lo, 2), 0.29, lo, hi),
                             combine.winsorized_step(d, centre, sigma, np.full(p, n), 0.29),
                             combine.winsorized_sigma(d, lo, hi, centre, sigma.copy(), params, 0.29, enough),
                             combine.winsorized_sigma(d, lo, hi, centre, sigma.copy(), params, 0.29)])
        for ours, reference in zip(*runs):
            np.testing.assert_array_equal(ours, reference)


def _rejection_stack(rng, n, p, floating):
    """(n, p) frames where a fifth of the pixels hold 1–4 outliers of graded heights on both sides (so that
    rejection takes several rounds), with ties; float32 with 20 % missing values when ``floating``."""
    stack = rng.normal(500, 4, (n, p))
    hit = rng.random(p) < 0.2
    for k in range(4):
        rows = rng.integers(0, n, p)
        heights = rng.choice([-1, 1], p) * rng.uniform(8, 400, p) / (k + 1)
        stack[rows[hit], np.flatnonzero(hit)] += heights[hit]
    if not floating:
        return stack.round().clip(0, None).astype(np.uint16)
    stack = stack.astype(np.float32)
    stack[rng.random((n, p)) < 0.2] = np.nan
    stack[:, :3] = np.nan  # pixels without a value
    return stack


@pytest.mark.parametrize("method", ["winsorized", "sigma-clip"])
@pytest.mark.parametrize("floating", [False, True])
def test_compiled_rejection_rounds_equal_the_numpy_rounds(compiled, monkeypatch, method, floating):
    """reject() with the compiled rounds (:func:`combine_kernels.reject_rounds`) and in numpy steps: the same
    pixels, kept intervals and means, bit for bit, over frame counts, thresholds and kept minimums; pixels that
    lose several values in several rounds are among them."""
    rng = np.random.default_rng(16)
    several = 0  # pixels that lost ≥ 3 values
    for n in (5, 6, 10, 30, 64):
        for params in (CombineParameters(method=method),
                       CombineParameters(method=method, sigma_low=2.0, sigma_high=2.5, min_kept=2, max_iterations=3)):
            stack = _rejection_stack(rng, n, 3001, floating)
            floor = 0.0 if floating else combine.QUANTIZATION_SIGMA_DN
            runs = []
            for module in (compiled, None):
                monkeypatch.setitem(combine._KERNELS, "module", module)
                c, finite = combine.sorted_columns(stack)
                _, sample_sigma = combine.column_moments(c, finite, integer=not floating)
                centre = combine.interval_median(c, np.zeros_like(finite), finite)
                with np.errstate(invalid="ignore"):  # pixels without values
                    pixels, (lo, hi), mean = combine.reject(c, finite, centre, sample_sigma, params, floor)
                runs.append((pixels, lo, hi, mean))
            for ours, reference in zip(*runs):
                np.testing.assert_array_equal(ours, reference)
            pixels, lo, hi, _ = runs[0]
            several += int((finite[pixels] - (hi - lo) >= 3).sum())
    assert several > 1000


@pytest.mark.parametrize("missing", [False, True])
def test_compiled_winsorized_round_equals_the_numpy_round(compiled, monkeypatch, missing):
    """A whole winsorized rejection round (start scale, screen, iteration of the unsettled pixels, threshold test),
    compiled in one pass (:func:`combine_kernels.winsorized_round`) and in numpy steps, on sub-intervals, with
    missing values, thresholds of both kinds and non-finite start scales: equal bit for bit, rejecting or not."""
    rng = np.random.default_rng(9)
    for n in (2, 5, 30, 64):
        d, lo, hi = _sub_intervals(rng, n, missing)
        p = d.shape[1]
        columns = combine.Columns(d, np.zeros(p))
        centre = combine.interval_median(columns, lo, hi)
        sample_sigma = np.abs(rng.normal(3, 1, p))
        sample_sigma[:5] = [np.inf, np.nan, 0.0, 1e-9, 1e9]
        for params in (CombineParameters(), CombineParameters(sigma_low=2.0, sigma_high=4.0, winsor_steps=2)):
            runs = []
            for module in (compiled, None):
                monkeypatch.setitem(combine._KERNELS, "module", module)
                with np.errstate(invalid="ignore"):  # the infinite and NaN scales given, pixels without values
                    runs.append(combine._round_scale(columns, lo, hi, centre, sample_sigma, params, 0.29))
            (rejecting, sigma), (expected_rejecting, expected_sigma) = runs
            np.testing.assert_array_equal(rejecting, expected_rejecting)
            np.testing.assert_array_equal(sigma, expected_sigma)
            assert 0 < rejecting.sum() < p and np.isfinite(sigma).sum() > rejecting.sum()
