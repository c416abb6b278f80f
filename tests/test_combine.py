"""The combination kernel against per-pixel references written from the documented definitions."""

import numpy as np
import pytest

from ptc.astro.combine import (
    QUANTIZATION_SIGMA_DN,
    WINSOR_CLIP,
    WINSOR_CORRECTION,
    WINSOR_TOLERANCE,
    CombineParameters,
    column_moments,
    combine_stack,
    sorted_columns,
    winsorized_step,
)


def give_back_nearest(keep, ok, centre, min_kept):
    """The values with ``ok``, plus rejected ones nearest ``centre`` until ``min_kept`` remain."""
    new = keep[ok]
    if len(new) < min_kept:
        rejected = keep[~ok]
        new = np.sort(np.concatenate([new, rejected[np.argsort(np.abs(rejected - centre))[:min_kept - len(new)]]]))
    return new


def winsorized_reference(values, k=3.0, min_kept=4, steps=5, floor=QUANTIZATION_SIGMA_DN):
    """The winsorized clip of ptc.astro.combine's docstring, one pixel at a time in float64: (mean kept, rejected)."""
    keep = np.sort(values[np.isfinite(values)])
    finite = len(keep)
    while len(keep) > min_kept:
        n, m = len(keep), np.median(keep)
        quartile = keep[(3 * (n - 1)) // 4] - keep[(n - 1) // 4]
        sigma = max(min(np.std(keep, ddof=1), max(quartile / 1.349, 0.0) + 1e-12), floor)
        for _ in range(steps):
            new = max(WINSOR_CORRECTION * np.std(np.clip(keep, m - WINSOR_CLIP * sigma, m + WINSOR_CLIP * sigma),
                                                 ddof=1), floor)
            converged = abs(new - sigma) <= WINSOR_TOLERANCE * sigma
            sigma = new
            if converged:
                break
        new = give_back_nearest(keep, (m - keep <= k * sigma) & (keep - m <= k * sigma), m, min_kept)
        if len(new) == len(keep):
            break
        keep = new
    return (keep.mean() if len(keep) else np.nan), finite - len(keep)


def stack_with_outliers(n, integer, seed):
    """(n, 600) values: normal noise (σ = 3 DN, rounded for ``integer``), cosmic rays (pixels 0–199), low
    outliers, constant pixels and, for float data, NaNs."""
    rng = np.random.default_rng(seed)
    stack = rng.normal(1000, 3, (n, 600))
    stack[rng.integers(0, n, 200), np.arange(200)] += rng.uniform(30, 3000, 200)  # ≥ 10σ
    stack[rng.integers(0, n, 100), np.arange(200, 300)] -= rng.uniform(5, 40, 100)
    stack[:, 300:320] = 1000  # constant pixels
    if integer:
        return np.round(stack).astype(np.uint16)
    stack = stack.astype(np.float32)
    stack[rng.integers(0, n, 100), rng.integers(0, 600, 100)] = np.nan
    stack[:, 320:325] = np.nan  # pixels without any value
    stack[1:, 325:330] = np.nan  # one value each
    return stack


@pytest.mark.parametrize("n", [3, 5, 10, 30])
@pytest.mark.parametrize("integer", [True, False])
def test_winsorized_matches_the_reference(n, integer):
    stack = stack_with_outliers(n, integer, seed=n)
    floor = QUANTIZATION_SIGMA_DN if integer else 0.0
    value, rejected = combine_stack(stack)
    reference = np.array([winsorized_reference(stack[:, i].astype(np.float64), floor=floor)
                          for i in range(stack.shape[1])])
    np.testing.assert_array_equal(rejected, reference[:, 1])
    np.testing.assert_allclose(value, reference[:, 0], rtol=1e-6, equal_nan=True)  # float32 output: 6e-8 rel.
    full = np.isfinite(stack[:, :200]).all(axis=0)  # pixels left with ≤ min_kept values reject nothing
    assert n < 5 or rejected[:200][full].min() >= 1  # every cosmic ray rejected


@pytest.mark.parametrize("n", [6, 15])
def test_winsorized_matches_the_reference_on_heavy_tails(n):
    # Student t (3 dof): many pixels near the rejection limit, where the screen must hand over to the iteration
    stack = (np.random.default_rng(n).standard_t(3, (n, 3000)) * 4).astype(np.float32)
    value, rejected = combine_stack(stack)
    reference = np.array([winsorized_reference(stack[:, i].astype(np.float64), floor=0.0) for i in range(3000)])
    np.testing.assert_array_equal(rejected, reference[:, 1])
    np.testing.assert_allclose(value, reference[:, 0], rtol=1e-6, atol=1e-5)
    assert 0.05 < (rejected > 0).mean() < 0.9


@pytest.mark.parametrize("method, reference", [("median", np.nanmedian), ("mean", np.nanmean)])
def test_median_and_mean_skip_nans(method, reference):
    stack = stack_with_outliers(10, integer=False, seed=3)
    value, rejected = combine_stack(stack, CombineParameters(method=method))
    with np.errstate(invalid="ignore"), pytest.warns(RuntimeWarning):  # numpy warns on the all-NaN pixels
        expected = reference(stack.astype(np.float64), axis=0)
    np.testing.assert_allclose(value, expected, rtol=1e-6, equal_nan=True)
    assert rejected.max() == 0


def test_winsorized_scale_never_falls_when_the_clip_widens():
    # the bound that lets combine skip the iteration: h(σ) = max(1.134·std(clip(x, m ± 1.5σ)), floor) is non-decreasing
    rng = np.random.default_rng(5)
    stack = rng.standard_t(2, (12, 2000)) * rng.uniform(0.5, 50, 2000)
    columns, finite = sorted_columns(stack.astype(np.float32))
    centre = np.median(columns.d, axis=0).astype(np.float64)
    grid = np.geomspace(1e-3, 1e3, 60)
    h = np.array([winsorized_step(columns.d, centre, np.full(2000, s), finite, 0.1) for s in grid])
    assert (np.diff(h, axis=0) >= -1e-6 * h[1:]).all()  # float32 clipping: 1e-7 relative


def test_sorting_in_the_native_type_gives_the_float_order():
    stack = np.random.default_rng(2).integers(0, 2 ** 16, (7, 5000)).astype(np.uint16)
    columns, finite = sorted_columns(stack)
    np.testing.assert_array_equal(columns.d + columns.ref.astype(np.float32), np.sort(stack.astype(np.float32), axis=0))
    assert (finite == 7).all()


def test_float32_moments_of_whole_numbers_equal_float64():
    stack = np.random.default_rng(4).integers(400, 700, (30, 5000)).astype(np.uint16)
    stack[0, :50] = 65535  # N·d² ≥ 2²⁴: these columns take the float64 sums
    columns, finite = sorted_columns(stack)
    for fast, exact in zip(column_moments(columns, finite, integer=True), column_moments(columns, finite)):
        np.testing.assert_array_equal(fast, exact)


def test_concurrent_threads_give_the_results_of_one():
    # the winsorized steps clip into a work array kept per thread and reused (ptc.astro.combine._scratch)
    from concurrent.futures import ThreadPoolExecutor

    stacks = [stack_with_outliers(n, integer, seed=n) for n in (5, 10, 30) for integer in (True, False)]
    alone = [combine_stack(stack) for stack in stacks]
    with ThreadPoolExecutor(max_workers=3) as pool:
        together = list(pool.map(combine_stack, stacks * 4))
    for (value, rejected), (value_t, rejected_t) in zip(alone * 4, together):
        np.testing.assert_array_equal(value_t, value)
        np.testing.assert_array_equal(rejected_t, rejected)
