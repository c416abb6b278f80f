"""The compiled accumulation kernel (numba) gives exactly the numpy path's integers (issue 16)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from bursts import write_burst

from ptc.accumulate import kernels, probe
from ptc.accumulate.moments import ExactMoments
from ptc.align import shift
from ptc.estimate import bins


@pytest.fixture(scope="module", autouse=True)
def compiled():
    assert kernels.wait_until_loaded(), "numba is in the test extras: install .[test]"


@pytest.mark.parametrize("frame_dtype, sx, sx2, k", kernels.PRELOADED)
def test_compiled_sums_equal_numpy_bit_for_bit(frame_dtype, sx, sx2, k):
    rng = np.random.default_rng(hash((frame_dtype, sx, sx2, k)) % 2 ** 32)
    top = np.iinfo(frame_dtype).max
    # the contract (ExactMoments.add keeps it): one call's squares sum below 2³² per pixel
    peak = top if k == 1 else int(np.sqrt((2 ** 32 - 1) / k))
    size = 3 * kernels.TILE_PIXELS + 17  # several numpy tiles and a ragged end
    frames = [rng.integers(0, min(peak, top), size, endpoint=True).astype(frame_dtype) for _ in range(k)]
    frames[0][:3] = [0, min(peak, top), 1]
    start_x = rng.integers(0, 2 ** 20, size).astype(sx)
    start_x2 = rng.integers(0, 2 ** 20, size).astype(sx2)
    ours, theirs = (start_x.copy(), start_x2.copy()), (start_x.copy(), start_x2.copy())
    kernel = kernels.compiled_kernel(*ours, frames)
    assert kernel is not None
    kernel(*ours, *frames)
    kernels.numpy_frame_sums(*theirs, frames)
    np.testing.assert_array_equal(ours[0], theirs[0])
    np.testing.assert_array_equal(ours[1], theirs[1])
    assert ours[0].dtype == np.dtype(sx) and ours[1].dtype == np.dtype(sx2)


@pytest.mark.parametrize("peak", [4095, 16383, 65535])
def test_exact_moments_are_the_same_with_and_without_the_compiled_kernel(monkeypatch, peak):
    rng = np.random.default_rng(peak)
    frames = [rng.integers(0, peak, (61, 67), endpoint=True).astype(np.uint16) for _ in range(21)]
    frames[3][0, 0] = peak
    groups = [frames[:2], frames[2:3], frames[3:5], frames[5:6]] + [frames[i:i + 2] for i in range(6, 21, 2)]

    def run() -> ExactMoments:
        moments = ExactMoments(frames[0].shape)
        for group in groups:
            moments.add(*group)
        return moments

    compiled = run()
    monkeypatch.setattr(kernels, "_ready", {})
    plain = run()
    np.testing.assert_array_equal(compiled.sum_x, plain.sum_x)
    np.testing.assert_array_equal(compiled.sum_x2, plain.sum_x2)
    stack = np.stack(frames).astype(np.int64)
    np.testing.assert_array_equal(plain.sum_x, stack.sum(axis=0))
    np.testing.assert_array_equal(plain.sum_x2, (stack * stack).sum(axis=0))


@pytest.mark.parametrize("dtype", kernels.LINE_SUMS_PRELOADED)
@pytest.mark.parametrize("shape, period", [((101, 97), (2, 2)), ((64, 48), (2, 2)), ((61, 67), (1, 1)),
                                           ((37, 71), (6, 6)), ((40, 30), (2, 3)), ((9, 9), (2, 2)), ((3, 200), (2, 2))])
def test_compiled_line_sums_equal_numpy_bit_for_bit(dtype, shape, period):
    rng = np.random.default_rng(sum(shape) + period[0])
    pixels = rng.integers(0, np.iinfo(dtype).max, shape, endpoint=True).astype(dtype)
    pixels[0, :2] = np.iinfo(dtype).max
    assert kernels.compiled_line_sums(pixels) is not None
    for ours, theirs in zip(probe.line_sums(pixels, period), probe.numpy_line_sums(pixels, period)):
        assert ours.dtype == theirs.dtype == np.int64
        np.testing.assert_array_equal(ours, theirs)


def test_long_segments_take_the_numpy_path():
    pixels = np.full((2, (probe.MAX_SEGMENT_PIXELS + 1) * probe.LINE_SEGMENTS), 65535, dtype=np.uint16)
    pixels[1, ::3] = 7
    assert kernels.compiled_line_sums(pixels) is not None  # loaded, but a segment's uint32 sum could wrap
    for ours, theirs in zip(probe.line_sums(pixels, (1, 1)), probe.numpy_line_sums(pixels, (1, 1))):
        np.testing.assert_array_equal(ours, theirs)
    assert probe.line_sums(pixels, (1, 1))[0][0, 0, 0] == 65535 * (probe.MAX_SEGMENT_PIXELS + 1)


def numpy_code_counts(sample: np.ndarray, period: tuple[int, int]) -> list[np.ndarray]:
    """The probe's histograms by ``np.bincount`` per CFA position (the compiled counts' twin)."""
    rows, cols = period
    return [np.bincount(sample[:, r::rows, c::cols].reshape(-1)) for r in range(rows) for c in range(cols)]


@pytest.mark.parametrize("dtype", kernels.CODE_COUNTS_PRELOADED)
@pytest.mark.parametrize("shape, period", [((2000, 1501), (2, 2)), ((101, 97), (2, 2)), ((61, 67), (1, 1)),
                                           ((1200, 1003), (1, 1)), ((37, 71), (6, 6)), ((40, 31), (2, 3)),
                                           ((9, 9), (2, 2))])
def test_compiled_code_counts_equal_bincount_bit_for_bit(monkeypatch, dtype, shape, period):
    rng = np.random.default_rng(sum(shape) * period[1])
    top = np.iinfo(dtype).max
    pixels = rng.integers(0, 4095 if dtype == "uint16" else top, shape, endpoint=True).astype(dtype)
    pixels[period[0]:, -1] = top  # the last column of one position only: its histogram ends later
    pixels[:, 0] = 0
    reference = probe.FrameProbe(pixels, period)
    sample = probe.sampled_blocks(pixels, period)
    assert kernels.compiled_code_counts(sample) is not None
    compiled = probe.FrameProbe(pixels, period)
    for _ in range(2):
        compiled._count_codes(sample)
    monkeypatch.setattr(kernels, "_code_counts_ready", {})
    for _ in range(2):
        reference._count_codes(sample)
    expected = numpy_code_counts(sample, period)
    assert len(compiled.histograms) == len(reference.histograms) == period[0] * period[1]
    for ours, theirs, once in zip(compiled.histograms, reference.histograms, expected):
        assert ours.dtype == theirs.dtype == np.int64 and ours.size == theirs.size == once.size
        np.testing.assert_array_equal(ours, theirs)
        np.testing.assert_array_equal(ours, 2 * once)


def test_code_counts_of_an_empty_position_and_a_fortran_frame():
    pixels = np.zeros((64, 48), dtype=np.uint16)
    ours, theirs = probe.FrameProbe(pixels, (2, 2)), numpy_code_counts(probe.sampled_blocks(pixels, (2, 2)), (2, 2))
    ours._count_codes(probe.sampled_blocks(pixels, (2, 2)))
    for a, b in zip(ours.histograms, theirs):
        np.testing.assert_array_equal(a, b)
    fortran = np.asfortranarray(np.arange(4 * 6, dtype=np.uint16).reshape(4, 6))[None]
    assert not fortran.flags.c_contiguous and kernels.compiled_code_counts(fortran) is None


@pytest.mark.parametrize("dtype", kernels.CODE_COUNTS_PRELOADED)
@pytest.mark.parametrize("shape, period", [((2000, 1501), (2, 2)), ((301, 257), (2, 2)), ((200, 131), (1, 1)),
                                           ((1100, 1001), (1, 1)), ((400, 301), (6, 6)), ((97, 61), (2, 3)),
                                           ((9, 9), (2, 2)), ((40, 5), (2, 2)), ((64, 20001), (1, 1))])
@pytest.mark.parametrize("limits", [(300.0, 3500.0), (-np.inf, np.inf), (5000.0, 6000.0)])
def test_compiled_pair_products_equal_numpy_bit_for_bit(dtype, shape, period, limits):
    rng = np.random.default_rng(sum(shape) + period[1])
    top = 4095 if dtype == "uint16" else 255
    first = rng.integers(0, top, shape, endpoint=True).astype(dtype)
    later = np.clip(first + rng.integers(-40, 40, shape, endpoint=True), 0, top).astype(dtype)
    later[:, :3] = first[:, :3]  # differences of zero, and rows with no pixel within the limits
    later[5:8] = top
    first[5:8] = top
    sample, other = probe.sampled_blocks(later, period), probe.sampled_blocks(first, period)
    assert kernels.compiled_pair_products(sample, other) is not None
    ours = probe.pair_products(sample, other, period, limits)
    theirs = probe.numpy_pair_products(sample, other, period, limits)
    for a, b in zip(ours, theirs):
        assert a.dtype == b.dtype == np.float64 and a.shape == b.shape == (sample.shape[0], period[0] * period[1], 7)
        np.testing.assert_array_equal(a, b)
        assert np.array_equal(np.signbit(a), np.signbit(b))


def test_probe_records_are_the_same_with_and_without_the_compiled_kernels(monkeypatch):
    rng = np.random.default_rng(16)
    frames = [rng.integers(200, 3000, (301, 203), endpoint=True).astype(np.uint16) for _ in range(5)]

    def record() -> probe.ProbeRecord:
        accumulated = probe.FrameProbe(frames[0], (2, 2), probe.probe_limits(256.0, 4095.0))
        for frame in frames:
            accumulated.add(frame)
        return accumulated.record()

    compiled = record()
    for ready in ("_line_sums_ready", "_code_counts_ready", "_pair_products_ready"):
        monkeypatch.setattr(kernels, ready, {})
    plain = record()
    for name, value in vars(compiled).items():
        if isinstance(value, list):
            for a, b in zip(value, vars(plain)[name], strict=True):
                np.testing.assert_array_equal(a, b)
        elif isinstance(value, np.ndarray):
            assert value.dtype == vars(plain)[name].dtype
            np.testing.assert_array_equal(value, vars(plain)[name])
        else:
            assert value == vars(plain)[name]


def test_line_sums_of_a_view_take_the_numpy_path():
    pixels = np.arange(40 * 50, dtype=np.uint16).reshape(40, 50)[2:, 4:]
    assert kernels.compiled_line_sums(pixels) is None
    for ours, theirs in zip(probe.line_sums(pixels, (2, 2)), probe.numpy_line_sums(pixels, (2, 2))):
        np.testing.assert_array_equal(ours, theirs)


@pytest.mark.parametrize("peak, n, flush", [(4095, 3, False), (16383, 16, False), (16383, 40, True), (65535, 9, True)])
def test_compiled_variance_equals_numpy_bit_for_bit(monkeypatch, peak, n, flush):
    rng = np.random.default_rng(peak + n)
    moments = ExactMoments((37, 54))
    for _ in range(n):
        moments.add(rng.integers(0, peak, (37, 54), endpoint=True).astype(np.uint16))
    if flush:
        moments._flush_block()
        moments.add(rng.integers(0, peak, (37, 54), endpoint=True).astype(np.uint16))
        moments.add(rng.integers(0, peak, (37, 54), endpoint=True).astype(np.uint16))
    views = [moments, moments.subset(np.s_[1::2, ::2]), moments.subset(np.s_[3:20, 5:41]), moments.subset(np.s_[3:9])]
    assert all(kernels.compiled_variance(v.sum_x, v._block_x2, v._total_x2) is not None for v in views)
    compiled = [v.variance() for v in views]
    monkeypatch.setattr(kernels, "_variance_ready", {})
    for ours, view in zip(compiled, views):
        theirs = view.variance()
        assert ours.dtype == theirs.dtype == np.float64 and ours.shape == theirs.shape
        np.testing.assert_array_equal(ours, theirs)


@pytest.mark.parametrize("n_bins", [7, 200, 300])
def test_compiled_bin_sums_equal_numpy_bit_for_bit(monkeypatch, n_bins):
    rng = np.random.default_rng(n_bins)
    size = 2 * bins.CHUNK_PIXELS + 1234  # several chunks and a ragged end
    index = rng.integers(0, n_bins, size, endpoint=True).astype(bins.index_dtype(n_bins))
    weights = [rng.normal(1e3, 300.0, size) for _ in range(3)]
    weights[2][::7] *= 1e-9  # sums whose order matters
    assert kernels.compiled_bin_sums(index, tuple(weights)) is not None
    ours = bins.bin_sums(index, n_bins, *weights)
    monkeypatch.setattr(kernels, "_bin_sums_ready", {})
    theirs = bins.bin_sums(index, n_bins, *weights)
    for a, b in zip(ours, theirs):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("dtype", kernels.BLOCK_MEANS_PRELOADED)
@pytest.mark.parametrize("shape, bin_px", [((64, 96), 8), ((101, 203), 8), ((50, 70), 2), ((130, 260), 16)])
def test_compiled_block_plane_equals_numpy_bit_for_bit(monkeypatch, dtype, shape, bin_px):
    rng = np.random.default_rng(shape[0] + bin_px)
    pixels = rng.integers(0, np.iinfo(dtype).max, shape, endpoint=True).astype(dtype)
    assert kernels.compiled_block_means(pixels) is not None
    ours = shift.block_plane(pixels, bin_px)
    monkeypatch.setattr(kernels, "_block_means_ready", {})
    theirs = shift.block_plane(pixels, bin_px)
    assert ours.dtype == theirs.dtype == np.float32
    np.testing.assert_array_equal(ours, theirs)


@pytest.mark.parametrize("shape", [(64, 96), (101, 203), (2000 // 8, 3000 // 8)])
def test_block_means_equal_nanmean_bit_for_bit(shape):
    from ptc.estimate.rowcol import block_means

    rng = np.random.default_rng(shape[0])
    variance = rng.gamma(2.0, 50.0, shape) * rng.uniform(0.5, 1.5, shape)
    blocks = 8
    h, w = shape[0] // blocks, shape[1] // blocks
    cells = variance[:h * blocks, :w * blocks].reshape(blocks, h, blocks, w)
    np.testing.assert_array_equal(block_means(cells), np.nanmean(cells, axis=(1, 3)))


def test_read_only_arrays_take_the_numpy_path():
    pixels = np.arange(48 * 64, dtype=np.uint16).reshape(48, 64)
    pixels.setflags(write=False)  # e.g. a frame over a read-only buffer: no kernel of that type is loaded
    assert kernels.compiled_line_sums(pixels) is None and kernels.compiled_block_means(pixels) is None
    assert kernels.compiled_code_counts(probe.sampled_blocks(pixels, (2, 2))) is None
    writeable = probe.sampled_blocks(pixels.copy(), (2, 2))
    assert kernels.compiled_pair_products(probe.sampled_blocks(pixels, (2, 2)), writeable) is None
    for ours, theirs in zip(probe.pair_products(writeable, probe.sampled_blocks(pixels, (2, 2)), (2, 2)),
                            probe.numpy_pair_products(writeable, probe.sampled_blocks(pixels, (2, 2)), (2, 2))):
        np.testing.assert_array_equal(ours, theirs)
    counted = probe.FrameProbe(pixels, (2, 2))
    counted._count_codes(probe.sampled_blocks(pixels, (2, 2)))
    for ours, theirs in zip(counted.histograms, numpy_code_counts(probe.sampled_blocks(pixels, (2, 2)), (2, 2))):
        np.testing.assert_array_equal(ours, theirs)
    assert kernels.compiled_kernel(np.zeros(pixels.size, np.uint32), np.zeros(pixels.size, np.uint32),
                                   [pixels.reshape(-1)]) is None
    for ours, theirs in zip(probe.line_sums(pixels, (2, 2)), probe.numpy_line_sums(pixels, (2, 2))):
        np.testing.assert_array_equal(ours, theirs)
    moments = ExactMoments(pixels.shape)
    moments.add(pixels, pixels[::-1].copy())
    frozen = moments.subset(np.s_[:])
    frozen.sum_x = frozen.sum_x.copy()
    frozen.sum_x.setflags(write=False)
    assert kernels.compiled_variance(frozen.sum_x, frozen._block_x2, frozen._total_x2) is None
    np.testing.assert_array_equal(frozen.variance(), moments.variance())


@pytest.mark.parametrize("d", [(0.0, 0.0), (0.37, -1.62), (-2.5, 3.999), (1e-9, -0.5)])
def test_compiled_resampling_equals_numpy_bit_for_bit(monkeypatch, d):
    rng = np.random.default_rng(7)
    plane = rng.normal(1e3, 50.0, (61, 83)) * np.linspace(0.5, 2.0, 83)
    plane[3, :5] = -0.0
    margin = int(np.ceil(np.abs(d).max())) + 2
    assert kernels.compiled_resample(plane) is not None
    ours = shift.resampled(plane, np.array(d), margin)
    monkeypatch.setattr(kernels, "_resample_ready", [])
    theirs = shift.resampled(plane, np.array(d), margin)
    assert ours.shape == theirs.shape
    np.testing.assert_array_equal(ours, theirs)
    assert np.array_equal(np.signbit(ours), np.signbit(theirs))


def test_a_kernel_that_orders_its_sums_otherwise_is_not_used():
    from ptc.accumulate.fused import pair_products_of

    def reordered(sample, other, *args):
        pair_products_of(sample, other, *args)
        args[-2][:, :, 0] = np.nextafter(args[-2][:, :, 0], np.inf)  # one rounding apart: not the numpy path's sums

    assert kernels._pair_products_agree(pair_products_of, "uint16")
    assert not kernels._pair_products_agree(reordered, "uint16")


@pytest.mark.parametrize("dtype", kernels.TILE_SUMS_PRELOADED)
@pytest.mark.parametrize("shape, pattern, target", [((301, 257), "RGGB", 10_000), ((1003, 1501), "GRBG", 200_000),
                                                    ((97, 131), "mono", 1_000_000), ((2000, 3001), "mono", 500_000)])
def test_compiled_tile_sums_equal_bincount_bit_for_bit(monkeypatch, dtype, shape, pattern, target):
    from ptc.accumulate.burst import DriftParameters, channel_signal, drift_reference
    from ptc.core.frame import Frame, FrameInfo, bayer_layout

    rng = np.random.default_rng(shape[1])
    top = np.iinfo(dtype).max
    pixels = rng.integers(0, top, shape, endpoint=True).astype(dtype)
    layout = ((((0,),), ("L",)) if pattern == "mono" else bayer_layout(pattern))
    period = (len(layout[0]), len(layout[0][0]))
    black = tuple(tuple(float(7 + r + c) for c in range(period[1])) for r in range(period[0]))
    info = FrameInfo("sim#0", "raw", shape[1], shape[0], pattern, layout[0], layout[1], black, float(top))
    frame = Frame(info, pixels)
    reference = drift_reference(frame, DriftParameters(target_pixels=target))
    assert all(kernels.compiled_tile_sums(pixels, labels) is not None
               for channel in reference.planes for _, _, labels, _, _ in channel)
    ours = channel_signal(frame, reference)
    monkeypatch.setattr(kernels, "_tile_sums_ready", {})
    theirs = channel_signal(frame, reference)
    for a, b in zip(ours, theirs, strict=True):
        assert a.dtype == b.dtype and a.shape == b.shape
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("dtype", kernels.LINE_SUMS_PRELOADED)
@pytest.mark.parametrize("shape, period, where", [((64, 48), (2, 2), (63, 47)), ((101, 97), (2, 2), (100, 96)),
                                                  ((101, 98), (2, 2), (0, 97)), ((37, 71), (6, 6), (36, 70)),
                                                  ((40, 30), (2, 3), (20, 15)), ((9, 9), (2, 2), (8, 0)),
                                                  ((3, 200), (2, 2), (2, 199)), ((61, 67), (1, 1), (30, 30))])
@pytest.mark.parametrize("peak", ["top", "zero", "random"])
def test_line_sums_pass_finds_the_frames_largest_value(dtype, shape, period, where, peak):
    """The compiled line sums return the frame's largest value from their pass (the moments then need no pass
    of their own): wherever it lies — in a row or column left out of the segments too — for frames at the
    type's top code, all zero, or random; the sums stay the numpy path's."""
    rng = np.random.default_rng(shape[0] * shape[1])
    top = np.iinfo(dtype).max
    pixels = {"top": np.zeros(shape, dtype), "zero": np.zeros(shape, dtype),
              "random": rng.integers(0, top // 2, shape).astype(dtype)}[peak]
    if peak != "zero":
        pixels[where] = top if peak == "top" else top // 2 + 7
    rows, columns, found = probe.line_sums_and_peak(pixels, period)
    assert found == int(pixels.max())
    for ours, theirs in zip((rows, columns), probe.numpy_line_sums(pixels, period), strict=True):
        np.testing.assert_array_equal(ours, theirs)


def test_line_sums_of_a_view_find_no_peak():
    pixels = np.arange(40 * 50, dtype=np.uint16).reshape(40, 50)[2:, 4:]
    assert probe.line_sums_and_peak(pixels, (2, 2))[2] is None


@pytest.mark.parametrize("plane_rows, width, period", [(1, 50, (2, 2)), (2, 33, (2, 2)), (3, 40, (1, 1)),
                                                       (5, 31, (6, 6)), (6, 2001, (2, 3)), (7, 600, (1, 1)),
                                                       (9, 1025, (2, 2))])
@pytest.mark.parametrize("limits", [(300.0, 3500.0), (-np.inf, np.inf)])
def test_compiled_pair_products_of_short_blocks_equal_numpy_bit_for_bit(plane_rows, width, period, limits):
    """Blocks of 1–9 plane rows (the probe's are 16): the row lags' runs, four rows at a time, leave some rows
    single, and the column lags beyond the block's rows take no run (their slots run over lag 0, dropped)."""
    rng = np.random.default_rng(width)
    shape = (3, plane_rows * period[0], width)
    first = rng.integers(0, 4095, shape, endpoint=True).astype(np.uint16)
    later = np.clip(first + rng.integers(-40, 40, shape, endpoint=True), 0, 4095).astype(np.uint16)
    later[0, 0, :5] = 0
    sums, counts = np.zeros((3, period[0] * period[1], 7)), np.zeros((3, period[0] * period[1], 7))
    kernel = kernels.compiled_pair_products(later, first)
    assert kernel is not None
    kernel(later, first, *period, 2.0 * limits[0], 2.0 * limits[1], probe.FAR_LAG, sums, counts)
    for a, b in zip((sums, counts), probe.numpy_pair_products(later, first, period, limits), strict=True):
        np.testing.assert_array_equal(a, b)
        assert np.array_equal(np.signbit(a), np.signbit(b))


@pytest.mark.parametrize("shape, period", [((30, 2001), (2, 3)), ((60, 2001), (2, 2)), ((32, 1025), (2, 2)),
                                           ((14, 50), (2, 2))])
def test_pair_products_of_one_block_are_the_numpy_paths(shape, period):
    """A one-block sample (a frame under two blocks tall): numpy's einsum adds its runs of more than 8192
    values chunk by chunk there, so it takes the numpy path (the kernel alone differed in the last bit)."""
    rng = np.random.default_rng(shape[1])
    first = rng.integers(0, 4095, shape, endpoint=True).astype(np.uint16)
    later = np.clip(first + rng.integers(-40, 40, shape, endpoint=True), 0, 4095).astype(np.uint16)
    sample, other = probe.sampled_blocks(later, period), probe.sampled_blocks(first, period)
    assert sample.shape[0] == 1 and kernels.compiled_pair_products(sample, other) is not None
    for a, b in zip(probe.pair_products(sample, other, period), probe.numpy_pair_products(sample, other, period),
                    strict=True):
        np.testing.assert_array_equal(a, b)


def test_exact_moments_with_known_peaks_equal_found_ones():
    rng = np.random.default_rng(7)
    frames = [rng.integers(0, 65535, (33, 41), endpoint=True).astype(np.uint16) for _ in range(5)]
    frames[1][3, 4] = 65535
    found, given = ExactMoments(frames[0].shape), ExactMoments(frames[0].shape)
    for group in (frames[:2], frames[2:3], frames[3:5]):
        found.add(*group)
        given.add(*group, peaks=[int(f.max()) if i else None for i, f in enumerate(group)])
    np.testing.assert_array_equal(found.sum_x, given.sum_x)
    np.testing.assert_array_equal(found.sum_x2, given.sum_x2)
    assert found.max_value == given.max_value == 65535 and found.n_frames == given.n_frames == 5


def _burst(shape: tuple[int, int], pattern: str, dtype: str, n: int, seed: int, top: int | None = None):
    from ptc.core.frame import Frame, FrameInfo, bayer_layout

    rng = np.random.default_rng(seed)
    top = np.iinfo(dtype).max if top is None else top
    layout = ((((0,),), ("L",)) if pattern == "mono" else bayer_layout(pattern))
    period = (len(layout[0]), len(layout[0][0]))
    black = tuple(tuple(float(5 + r + c) for c in range(period[1])) for r in range(period[0]))
    info = FrameInfo("sim#0", "raw", shape[1], shape[0], pattern, layout[0], layout[1], black, float(top))
    scene = rng.integers(top // 8, top // 2, shape)
    frames = []
    for i in range(n):
        pixels = np.clip(scene + rng.integers(-top // 50, top // 50, shape, endpoint=True), 0, top).astype(dtype)
        pixels[:2, :3] = top  # saturated codes
        pixels[-1, -3:] = 0  # and zero ones
        frames.append(Frame(info.with_changes(path=f"sim#{i}"), pixels))
    return frames


@pytest.mark.parametrize("shape, pattern, dtype, top", [((301, 257), "RGGB", "uint16", None),
                                                        ((130, 203), "GBRG", "uint8", None),
                                                        ((97, 66), "mono", "uint16", None),
                                                        ((200, 300), "BGGR", "uint16", None),
                                                        ((202, 300), "RGGB", "uint16", 16383),
                                                        ((97, 66), "mono", "uint16", 4095)])
@pytest.mark.parametrize("n", [2, 5, 8])
def test_burst_statistics_are_the_same_with_and_without_the_compiled_kernels(monkeypatch, shape, pattern, dtype,
                                                                             top, n):
    """The whole per-frame accumulation (moments, probe, drift signal; the peaks the probe's pass hands the
    moments; two frames' sums and line sums in one pass, where their squares fit the block) gives the numpy
    path's statistics bit for bit: odd sizes, CFA periods, saturated and zero codes, an odd number of frames
    (one held at the end)."""
    from ptc.accumulate.burst import accumulate

    frames = _burst(shape, pattern, dtype, n, sum(shape) + n, top)
    paired = []
    add_pair_in = ExactMoments.add_pair_in
    monkeypatch.setattr(ExactMoments, "add_pair_in", lambda self, *args: paired.append(add_pair_in(self, *args))
                        or paired[-1])
    compiled = accumulate(frames)
    peak = np.iinfo(dtype).max if top is None else top
    assert sum(found is not None for found in paired) == ((n - 2) // 2 if 2 * peak ** 2 < 2 ** 31 else 0)
    for ready in ("_ready", "_line_sums_ready", "_code_counts_ready", "_pair_products_ready", "_tile_sums_ready",
                  "_variance_ready", "_pair_sums_lines_ready"):
        monkeypatch.setattr(kernels, ready, {})
    monkeypatch.setattr(kernels, "_line_residuals_ready", [])
    plain = accumulate(frames)
    np.testing.assert_array_equal(compiled.moments.sum_x, plain.moments.sum_x)
    np.testing.assert_array_equal(compiled.moments.sum_x2, plain.moments.sum_x2)
    np.testing.assert_array_equal(compiled.moments.variance(), plain.moments.variance())
    np.testing.assert_array_equal(compiled.frame_signal_dn, plain.frame_signal_dn)
    assert compiled.moments.max_value == plain.moments.max_value == (np.iinfo(dtype).max if top is None else top)
    stack = np.stack([f.pixels for f in frames]).astype(np.int64)
    np.testing.assert_array_equal(plain.moments.sum_x2, (stack * stack).sum(axis=0))
    for name, value in vars(compiled.probe).items():
        other = vars(plain.probe)[name]
        if isinstance(value, list):
            for a, b in zip(value, other, strict=True):
                np.testing.assert_array_equal(a, b)
        elif isinstance(value, np.ndarray):
            assert value.dtype == other.dtype
            np.testing.assert_array_equal(value, other)
        else:
            assert value == other


@pytest.mark.parametrize("shape, period", [((301, 203), (2, 2)), ((97, 66), (1, 1)), ((12, 40), (6, 6)),
                                           ((1003, 31), (2, 3))])
def test_compiled_line_residuals_equal_numpy_bit_for_bit(monkeypatch, shape, period):
    """The probe's row/column noise sums (:class:`probe.LineMoments`): totals, cell residuals' sums and squares,
    and the load that decides when the squares go float — the same integers with and without the kernel
    (lines beyond the last whole group, and groups of no line: a frame under 8 plane rows of a 6-row period)."""
    rng = np.random.default_rng(sum(shape))
    frames = [rng.integers(0, 65535, shape, endpoint=True).astype(np.uint16) for _ in range(4)]
    frames[2][:, :] = 65535
    frames[3][:, :] = 0

    def moments() -> probe.LineMoments:
        lines = [probe.numpy_line_sums(f, period) for f in frames]
        accumulated = probe.LineMoments(*lines[0])
        for rows, columns in lines:
            accumulated.add(rows, columns)
        return accumulated

    compiled = moments()
    assert kernels.compiled_line_residuals(*compiled.first) is not None
    monkeypatch.setattr(kernels, "_line_residuals_ready", [])
    plain = moments()
    assert compiled.load == plain.load and (compiled.load[0] > 0) == (shape[0] // period[0] >= probe.LINE_SEGMENTS)
    for name in ("totals", "sums", "squares"):
        for a, b in zip(getattr(compiled, name), getattr(plain, name), strict=True):
            assert a.dtype == b.dtype == np.int64
            np.testing.assert_array_equal(a, b)
    for which in (0, 1):
        np.testing.assert_array_equal(compiled.scatter(which), plain.scatter(which))


def test_line_sums_of_a_frame_not_aligned_to_pixel_pairs():
    """A contiguous frame whose first pixel is not on a 4-byte boundary (a buffer at an odd offset) is summed
    pixel by pixel (its pairs would be unaligned words): the numpy path's sums and the frame's largest value."""
    rng = np.random.default_rng(3)
    pixels = np.zeros(64 * 48 + 1, dtype=np.uint16)[1:].reshape(64, 48)
    pixels[:] = rng.integers(0, 65535, pixels.shape, endpoint=True)
    assert pixels.flags.c_contiguous and pixels.ctypes.data % 4 == 2
    rows, columns, peak = probe.line_sums_and_peak(pixels, (2, 2))
    assert peak == int(pixels.max())
    for ours, theirs in zip((rows, columns), probe.numpy_line_sums(pixels, (2, 2)), strict=True):
        np.testing.assert_array_equal(ours, theirs)


def test_per_frame_kernels_are_loaded_first_and_waited_for():
    assert kernels.per_frame_loaded.is_set() and kernels.wait_for_kernels(0.0)
    for dtype in kernels.FRAME_DTYPES:
        assert kernels._ready[(dtype, "uint32", "uint32", 2)] is not None
        assert kernels._pair_sums_lines_ready[dtype] is not None
        assert all((dtype, *layouts) in kernels._pair_products_ready
                   for layouts in (("C", "C"), ("C", "A"), ("A", "C"), ("A", "A")))


@pytest.mark.parametrize("dtype", kernels.CODE_COUNTS_PRELOADED)
def test_compiled_pair_products_of_mixed_layouts_equal_numpy_bit_for_bit(dtype):
    """A frame's whole sample (C-contiguous blocks) against every other block of a taller frame (strided),
    both ways round: each layout pair has its own compiled specialization."""
    rng = np.random.default_rng(7)
    top = 4000 if dtype == "uint16" else 250
    tall = rng.integers(0, top, (256, 301), endpoint=True).astype(dtype)
    strided = tall.reshape(8, 32, 301)[::2]
    whole = np.clip(strided + rng.integers(-5, 5, strided.shape), 0, top).astype(dtype)
    assert whole.flags.c_contiguous and not strided.flags.c_contiguous
    for sample, other in ((whole, strided), (strided, whole)):
        assert kernels.compiled_pair_products(sample, other) is not None
        ours = probe.pair_products(sample, other, (2, 2), (0.05 * top, 0.9 * top))
        theirs = probe.numpy_pair_products(sample, other, (2, 2), (0.05 * top, 0.9 * top))
        for a, b in zip(ours, theirs):
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("dtype", kernels.LINE_SUMS_PRELOADED)
@pytest.mark.parametrize("shape, period", [((301, 257), (2, 2)), ((130, 200), (2, 2)), ((61, 67), (1, 1)),
                                           ((97, 61), (2, 3)), ((12, 40), (6, 6)), ((37, 2), (2, 2))])
def test_paired_pass_equals_the_separate_passes_bit_for_bit(dtype, shape, period):
    """Two frames' sums and line sums in one pass (compiled) equal the moments' numpy sums and each frame's numpy
    line sums: odd widths (no pixel words), columns and rows beyond the last whole segment, CFA periods;
    the largest values too. Squares of full-scale values wrap the uint32 block alike (the caller's check)."""
    rng = np.random.default_rng(sum(shape) + period[1])
    top = np.iinfo(dtype).max
    a, b = (rng.integers(0, top, shape, endpoint=True).astype(dtype) for _ in range(2))
    b = np.minimum(b, top - 1)
    a[-1, -1], b[0, 0] = top, top - 1
    start = [rng.integers(0, 2 ** 31, shape).astype(np.uint32) for _ in range(2)]
    summing = probe.paired_line_sums(a, b, period)
    assert summing is not None
    ours = [x.copy() for x in start]
    peaks, lines = summing(*ours)
    theirs = [x.copy().reshape(-1) for x in start]
    kernels.numpy_frame_sums(*theirs, [a.reshape(-1), b.reshape(-1)])
    for x, y in zip(ours, theirs):
        np.testing.assert_array_equal(x.reshape(-1), y)
    assert peaks == (top, top - 1)
    for pixels, (rows, columns, peak) in zip((a, b), lines):
        expected_rows, expected_columns = probe.numpy_line_sums(pixels, period)
        np.testing.assert_array_equal(rows, expected_rows)
        np.testing.assert_array_equal(columns, expected_columns)
        assert peak == int(pixels.max())


def test_a_paired_pass_whose_peaks_did_not_fit_is_taken_back_exactly():
    """The pass is tried when two frames of the largest value so far fit the block of squares; a frame brighter
    than that would overflow it: the pass is subtracted again and the pair added after a flush — the exact
    integers, and the pass's line sums still returned."""
    rng = np.random.default_rng(3)
    shape = (64, 48)
    frames = [rng.integers(0, 16383, shape, endpoint=True).astype(np.uint16) for _ in range(16)]
    for frame in frames[:14]:
        frame[0, 0] = 16383
    frames[15][5, 5] = 30000  # 14 · 16383² + 16383² + 30000² ≥ 2³²
    moments = ExactMoments(shape)
    for i in range(0, 14, 2):
        moments.add(*frames[i:i + 2])
    assert moments.add_pair_in(frames[14], frames[15], probe.paired_line_sums(frames[14], frames[15], (2, 2)))
    assert moments._total_x2 is not None  # flushed before the pair, as add does it
    stack = np.stack(frames).astype(np.int64)
    np.testing.assert_array_equal(moments.sum_x, stack.sum(axis=0))
    np.testing.assert_array_equal(moments.sum_x2, (stack * stack).sum(axis=0))
    assert moments.n_frames == 16 and moments.max_value == 30000


def test_a_paired_pass_is_not_tried_without_a_largest_value_or_room():
    frames = [np.full((8, 8), v, dtype=np.uint16) for v in (40000, 40000)]
    moments = ExactMoments((8, 8))

    def summing(sum_x, sum_x2):
        raise AssertionError("not to be called")

    assert moments.add_pair_in(*frames, summing) is None  # no frame yet: no largest value to go by
    moments.add(frames[0])
    assert moments.add_pair_in(*frames, summing) is None  # 2 · 40000² ≥ 2³¹: the squares go to the uint64 total
    assert moments.n_frames == 1


def test_paired_pass_of_a_frame_not_aligned_to_pixel_pairs():
    """One frame on a 4-byte boundary (summed as pixel words), the other not (pixel by pixel), in one pass:
    the numpy sums and each frame's numpy line sums."""
    rng = np.random.default_rng(4)
    aligned = rng.integers(0, 16383, (64, 48), endpoint=True).astype(np.uint16)
    shifted = np.zeros(64 * 48 + 1, dtype=np.uint16)[1:].reshape(64, 48)
    shifted[:] = rng.integers(0, 16383, shifted.shape, endpoint=True)
    assert aligned.ctypes.data % 4 == 0 and shifted.ctypes.data % 4 == 2
    for first, second in ((aligned, shifted), (shifted, aligned)):
        sums = [np.zeros((64, 48), np.uint32) for _ in range(2)]
        peaks, lines = probe.paired_line_sums(first, second, (2, 2))(*sums)
        expected = [np.zeros(64 * 48, np.uint32) for _ in range(2)]
        kernels.numpy_frame_sums(*expected, [first.reshape(-1), second.reshape(-1)])
        for ours, theirs in zip(sums, expected):
            np.testing.assert_array_equal(ours.reshape(-1), theirs)
        for pixels, (rows, columns, peak) in zip((first, second), lines):
            assert peak == int(pixels.max())
            for ours, theirs in zip((rows, columns), probe.numpy_line_sums(pixels, (2, 2)), strict=True):
                np.testing.assert_array_equal(ours, theirs)


def _in_a_fresh_process(code: str) -> str:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          check=True).stdout.strip()


def test_small_frames_never_import_numba(tmp_path):
    """A `ptc fit` of a burst of frames under COMPILED_MIN_PIXELS loads no kernel and does not import numba
    (its ~0.2–0.35 s of CPU would cost a small burst more than the kernels save)."""
    paths = write_burst(tmp_path, n=4)
    code = ("import sys; from click.testing import CliRunner; from ptc.cli import main; "
            f"run = CliRunner().invoke(main, ['fit', *{[str(p) for p in paths]!r}, '--json', '-q']); "
            "assert run.exit_code == 0, run.output; print('numba' in sys.modules)")
    assert _in_a_fresh_process(code) == "False"


def test_the_early_import_waits_for_nothing_it_knows_of():
    code = ("from ptc.accumulate import kernels; kernels.start_loading(1000, 'uint16'); kernels.start_importing(); "
            "small = kernels._importer is None and kernels._loader is None; "
            "kernels.start_loading(None, 'uint16'); kernels.start_importing(); "
            "print(small, kernels._importer is None and kernels._loader is not None)")
    assert _in_a_fresh_process(code) == "True True"


def test_a_run_loads_at_the_start_only_what_every_large_burst_uses_and_the_rest_on_first_use():
    """The load for uint16 frames holds the specializations every large burst uses (each costs ~10–15 ms of CPU
    to load); another allowed one, asked for, is None at once (the numpy twin runs: no compile or load on the
    caller's thread) and loaded in the background for the next call."""
    code = ("import numpy as np; from ptc.accumulate import kernels; kernels.start_loading(None, 'uint16'); "
            "kernels._loader.join(); "
            "start = (sorted(kernels._ready), sorted(kernels._variance_ready), sorted(kernels._code_counts_ready), "
            "sorted(kernels._pair_products_ready), sorted(kernels._bin_sums_ready)); "
            "sums = (np.zeros((8, 8), np.uint64), np.zeros((8, 8), np.uint32)); "
            "frames = [np.zeros(8, np.uint16)]; flat = (np.zeros(8, np.uint32), np.zeros(8, np.uint32)); "
            "asked = (kernels.compiled_variance(*sums, None), kernels.compiled_kernel(*flat, frames), "
            "kernels.compiled_bin_sums(np.zeros(4, np.intp), tuple(np.zeros(4) for _ in range(3)))); "
            "kernels.finish_loading(); "
            "later = (kernels.compiled_variance(*sums, None), kernels.compiled_kernel(*flat, frames), "
            "kernels.compiled_bin_sums(np.zeros(4, np.intp), tuple(np.zeros(4) for _ in range(3)))); "
            "print(start, all(k is None for k in asked), all(k is not None for k in later), len(kernels._demanded))")
    expected = (str(([("uint16", "uint32", "uint32", 2)], sorted(kernels.VARIANCE_FIRST), [("uint16", "A")],
                     [("uint16", "A", "A")], [])) + " True True 3")
    assert _in_a_fresh_process(code) == expected


def test_a_kernel_asked_for_without_a_load_loads_nothing():
    """Without a load begun (small frames, or none asked for), a miss takes the numpy twin and imports nothing."""
    code = ("import sys, numpy as np; from ptc.accumulate import kernels; "
            "kernel = kernels.compiled_variance(np.zeros((8, 8), np.uint32), np.zeros((8, 8), np.uint32), None); "
            "print(kernel is None, 'numba' in sys.modules, len(kernels._demanded))")
    assert _in_a_fresh_process(code) == "True False 0"
