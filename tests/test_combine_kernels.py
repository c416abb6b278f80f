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
