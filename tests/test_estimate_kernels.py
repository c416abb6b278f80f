"""The compiled binning (ptc.estimate.compiled / fused) gives exactly the numpy path's points (issue 16)."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

from ptc.accumulate.burst import accumulate
from ptc.core.cfa import channel_positions
from ptc.estimate import bins, compiled, fused
from ptc.simulate import load_profile, simulate_burst
from ptc.simulate.profiles import resized


@pytest.fixture(scope="module", autouse=True)
def loaded():
    assert compiled.wait_until_loaded(), "numba is in the test extras: install .[test]"


def burst_of(n=6, width=160, height=120, seed=0, drift=0.0, scene="ramp", defects=True, profile="phone-base"):
    """A simulated burst accumulated, with (``defects``) stuck, saturated, hot and flickering pixels and an edge."""
    sensor = resized(load_profile(profile), width, height)
    frames, _ = simulate_burst(sensor, scene, n_frames=n, seed=seed, drift=drift)
    rng = np.random.default_rng(seed)
    hot = rng.integers(0, height * width, 40)

    def altered(frame):
        if not defects:
            return frame
        pixels = frame.pixels.copy()
        white = int(frame.info.white_level_dn)
        pixels[10:14, 20:40] = 900  # stuck: the same value in every frame
        pixels[30:34, :] = white  # clipped
        pixels[:, width // 2:] = np.minimum(pixels[:, width // 2:].astype(np.int64) + 300, white)  # an edge
        flat = pixels.reshape(-1)
        flat[hot] = np.minimum(flat[hot].astype(np.int64) + rng.integers(0, 4000, hot.size), white)  # RTS, hot
        return dataclasses.replace(frame, pixels=pixels)

    return accumulate(altered(f) for f in frames)


def points_equal(ours: list[bins.ChannelPoints], theirs: list[bins.ChannelPoints]) -> None:
    assert len(ours) == len(theirs)
    for a, b in zip(ours, theirs):
        for field in dataclasses.fields(a):
            x, y = getattr(a, field.name), getattr(b, field.name)
            if isinstance(x, np.ndarray):
                assert x.dtype == y.dtype and np.array_equal(x, y), (a.name, field.name)
            else:
                assert x == y or (x != x and y != y), (a.name, field.name, x, y)


DEFAULT = bins.BinningParameters()


def both_paths(monkeypatch, burst, params=DEFAULT, correct_drift=True):
    info = burst.info
    assert all(bins.SumsChannel.of(burst.moments, positions, info, 0.0, params, burst.quantization_variance_dn2) is not None
               for positions in channel_positions(info))
    ours = bins.channel_points(burst, params, correct_drift)
    with monkeypatch.context() as patch:
        patch.setattr(compiled, "_ready", {})
        theirs = bins.channel_points(burst, params, correct_drift)
    points_equal(ours, theirs)
    return ours


@pytest.mark.parametrize("n, drift, seed, profile", [(2, 0.0, 0, "phone-base"), (6, 0.0, 1, "phone-high-iso"),
                                                    (6, 0.02, 2, "phone-base"), (40, 0.01, 3, "fullframe-base")])
def test_compiled_points_equal_numpy_bit_for_bit(monkeypatch, n, drift, seed, profile):
    burst = burst_of(n=n, drift=drift, seed=seed, profile=profile)
    if n == 40:
        assert burst.moments._total_x2 is not None  # Σx² in a block and a total
    points = both_paths(monkeypatch, burst)
    assert sum(int(p.n_rejected.sum()) for p in points) > 0  # the outlier tests had work to do
    both_paths(monkeypatch, burst, correct_drift=False)


@pytest.mark.parametrize("layout", ["rgb", "mono"])
def test_compiled_points_of_other_layouts_equal_numpy(monkeypatch, layout):
    burst = burst_of(n=5, seed=4)
    if layout == "rgb":  # G from two positions: planes concatenated
        info = dataclasses.replace(burst.info, channel_names=("R", "G", "B"), cfa_channels=((0, 1), (1, 2)))
    else:
        info = dataclasses.replace(burst.info, channel_names=("Y",), cfa_channels=((0,),))
    both_paths(monkeypatch, dataclasses.replace(burst, info=info))


def test_compiled_points_of_a_smooth_scene_and_few_bins_equal_numpy(monkeypatch):
    burst = burst_of(n=8, scene="smooth", defects=False, seed=5, width=200, height=150)
    both_paths(monkeypatch, burst, bins.BinningParameters(n_bins=16, min_pixels_per_bin=20, texture_sigma=3.0))


def test_pixels_interpolated_one_by_one_give_the_same_points(monkeypatch):
    # the bounds decide most pixels; without them every pixel is interpolated
    burst = burst_of(n=6, seed=6)
    ours = bins.channel_points(burst, bins.BinningParameters())
    monkeypatch.setattr(bins, "outlier_bounds", lambda *args: np.zeros((8, 0)))
    points_equal(ours, bins.channel_points(burst, bins.BinningParameters()))


def test_a_falling_grid_takes_the_arrays_and_gives_the_same_points(monkeypatch):
    burst = burst_of(n=6, seed=7)
    ours = bins.channel_points(burst, bins.BinningParameters())
    monkeypatch.setattr(bins, "rises", lambda grid: False)
    points_equal(ours, bins.channel_points(burst, bins.BinningParameters()))


def test_many_constant_pixels_get_room(monkeypatch):
    monkeypatch.setattr(bins.SumsChannel, "CONSTANT_ROOM", 3)
    both_paths(monkeypatch, burst_of(n=4, seed=8))


def test_interp_equals_numpy_bit_for_bit():
    rng = np.random.default_rng(16)
    for size in (2, 3, 17, 64):
        xp = np.sort(rng.normal(100.0, 50.0, size))
        xp[size // 2] = xp[size // 2 - 1]  # a repeated grid point
        fp = rng.normal(0.0, 10.0, size)
        x = np.concatenate([rng.normal(100.0, 80.0, 5000), np.sort(rng.uniform(xp[0], xp[-1], 5000)), xp,
                            [np.nan, xp[0] - 1.0, xp[-1] + 1.0, -0.0, np.inf, -np.inf]])
        values, slopes = bins.interpolation_table(xp, fp)
        out = np.empty_like(x)
        fused.interp_into(x, xp, values, slopes, out)
        np.testing.assert_array_equal(out, np.interp(x, xp, fp))


def test_median_equals_numpy_bit_for_bit():
    rng = np.random.default_rng(17)
    for size in (1, 2, 3, 4, 7, 8, 101, 1000):
        for values in (rng.normal(0.0, 1.0, size), np.round(rng.normal(0.0, 3.0, size)) / 16.0,
                       np.full(size, -0.0), np.sort(rng.normal(0.0, 1.0, size))[::-1].copy()):
            ours = fused.median_of(values, np.empty(size))
            theirs = np.median(values)
            assert ours == theirs and np.signbit(ours) == np.signbit(theirs)


def test_grouped_spread_equals_numpy_bit_for_bit():
    rng = np.random.default_rng(18)
    n_bins, size = 12, 20_000
    index = rng.integers(0, n_bins + 1, size).astype(np.uint8)
    key = rng.normal(50.0, 20.0, size)
    signal = key + np.round(rng.normal(0.0, 2.0, size) * 8) / 8
    one_sided = np.sort(rng.choice(size, 300, replace=False)).astype(np.intp)
    arrays = bins.ArrayChannel(key, signal, signal, np.zeros(size, dtype=bool), one_sided)
    arrays.index = index
    theirs = arrays.pattern(n_bins, 50)
    which = index.astype(np.int64)
    which[one_sided] = n_bins
    bounds = np.zeros(n_bins + 1, dtype=np.int64)
    departure, grouped = np.empty(size), np.empty(size)
    fused.group_by_bin(which, key, signal, n_bins, bounds, departure, grouped)
    found = [np.empty(n_bins) for _ in range(3)]
    count = fused.spread_of(bounds, departure, grouped, 50, bins.MAD_TO_SIGMA, *found)
    for a, b in zip(found, theirs):
        np.testing.assert_array_equal(a[:count], b)


def test_interpolated_range_holds_every_interpolated_value():
    rng = np.random.default_rng(19)
    xp = np.sort(rng.uniform(0.0, 100.0, 20))
    fp = rng.normal(0.0, 5.0, 20)
    low = rng.uniform(-10.0, 110.0, 200)
    high = low + rng.uniform(0.0, 30.0, 200)
    least, most = bins.interpolated_range(xp, fp, low, high)
    for a, b, lo, hi in zip(low, high, least, most):
        values = np.interp(np.linspace(a, b, 500), xp, fp)
        assert lo <= values.min() and values.max() <= hi


@pytest.mark.parametrize("n, profile, blocks, width", [(3, "phone-base", 4, 1100), (40, "fullframe-base", 7, 330)])
def test_compiled_block_variances_equal_numpy_bit_for_bit(monkeypatch, n, profile, blocks, width):
    from ptc.estimate.rowcol import block_variances

    moments = burst_of(n=n, profile=profile, seed=9, width=width, height=140).moments
    assert compiled.block_variance_kernel(compiled.exact_sums(moments)) is not None
    assert compiled.in_float(moments) == (n == 3)  # the numerator in float64, and in int64 (Σx² block + total)
    ours = block_variances(moments, (2, 2), blocks)
    monkeypatch.setattr(compiled, "_block_variances", {})
    np.testing.assert_array_equal(ours, block_variances(moments, (2, 2), blocks))


@pytest.mark.parametrize("low, high, n_bins", [(-3.0, 10000.0, 64), (0.0, 1.0, 8), (-1e6, 1e-3, 200), (5.0, 5.0, 16),
                                               (2.5, 4000.0, 300)])
def test_row_and_sample_bins_equal_bin_index(low, high, n_bins):
    root_step = np.sqrt(max(high - low, 1e-12)) / n_bins
    edges = low + (np.arange(n_bins + 1) * root_step) ** 2  # where the bins change, and the floats beside them
    rng = np.random.default_rng(20)
    key = np.concatenate([rng.uniform(low - 1.0, high + 1.0, 20_000), edges, np.nextafter(edges, -np.inf),
                          np.nextafter(edges, np.inf), [low, high, np.nextafter(low, -np.inf), np.nextafter(high, np.inf)]])
    out = np.empty(key.size, dtype=np.int64)
    fused.row_bins(key, low, high, root_step, n_bins, out)
    expected = bins.bin_index(key, low, high, root_step, n_bins)
    np.testing.assert_array_equal(out, expected)
    edge = rng.random(key.size) < 0.1  # the sample's one-sided keys: the trash bin in the pattern's bins
    sampled, pattern = np.empty(key.size, dtype=np.int64), np.empty(key.size, dtype=np.int64)
    fused.sample_bins(key, low, high, root_step, n_bins, edge, sampled, pattern)
    np.testing.assert_array_equal(sampled, expected)
    np.testing.assert_array_equal(pattern, np.where(edge, n_bins, expected))


def test_pixels_marked_kept_skip_the_outlier_pass_and_give_the_same_points(monkeypatch):
    # bins_of marks the pixels the final bounds keep at once; rejects_of skips them (and whole rows of them)
    burst = burst_of(n=6, seed=10, width=400, height=300)
    found = []
    trusted_marks = bins.trusted_marks
    monkeypatch.setattr(bins, "trusted_marks", lambda *args: found.append(trusted_marks(*args)) or found[-1])
    both_paths(monkeypatch, burst)
    assert found and all(t[:-1].any() and not t[-1] for t in found)  # marks counted in bins, never in the trash bin


@pytest.mark.parametrize("margin", [1.5, 0.2])
def test_marks_beyond_the_final_bounds_are_not_trusted_and_give_the_same_points(monkeypatch, margin):
    # marking bounds above the final ones (margin > 1) are not trusted: every pixel is tested again; far below
    # them (0.2) few pixels are marked: both give the numpy path's points
    burst = burst_of(n=6, seed=11, width=400, height=300)
    monkeypatch.setattr(bins, "SURE_MARGIN", margin)
    found = []
    trusted_marks = bins.trusted_marks
    monkeypatch.setattr(bins, "trusted_marks", lambda *args: found.append(trusted_marks(*args)) or found[-1])
    both_paths(monkeypatch, burst)
    assert found and (margin < 1.0 or not any(t.any() for t in found))


def test_the_kernels_of_another_sum_dtype_load_on_first_use():
    """The load holds the kernels for uint32 Σx (every burst of up to 65 537 frames); uint64 Σx, asked for, takes
    the numpy path at once (None: nothing loads or compiles on the caller's thread) and is loaded in the
    background for the next call."""
    code = ("import numpy as np; from ptc.accumulate import kernels; from ptc.estimate import compiled; "
            "compiled.start_loading(); compiled._loader.join(); start = sorted(compiled._ready); "
            "sums = (np.zeros((2, 8), np.uint64),); "
            "asked = (compiled.channel_kernels(sums, {8}), compiled.block_variance_kernel(sums)); "
            "kernels.finish_loading(); "
            "later = (compiled.channel_kernels(sums, {8}), compiled.block_variance_kernel(sums)); "
            "print(start, asked == (None, None), None not in later)")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert run.stdout.strip() == "['uint32'] True True"


@pytest.mark.parametrize("n, profile, blocks, layout", [(3, "phone-base", 4, "bayer"), (6, "phone-base", 7, "rgb"),
                                                        (40, "fullframe-base", 5, "bayer")])
def test_the_binning_pass_measures_the_line_blocks_as_block_variances(n, profile, blocks, layout):
    from ptc.estimate.rowcol import block_variances

    burst = burst_of(n=n, profile=profile, seed=12, width=166, height=138, drift=0.01)  # blocks leave rows, columns out
    if layout == "rgb":  # G from two positions: its planes binned in one pass
        burst = dataclasses.replace(burst, info=dataclasses.replace(burst.info, channel_names=("R", "G", "B"),
                                                                    cfa_channels=((0, 1), (1, 2))))
    points, measured = bins.points_and_line_blocks(burst, DEFAULT, blocks=blocks)
    assert measured is not None
    np.testing.assert_array_equal(measured, block_variances(burst.moments, burst.info.period, blocks))
    points_equal(points, bins.channel_points(burst, DEFAULT))


def test_line_blocks_are_left_to_block_variances_where_the_binning_does_not_measure_them(monkeypatch):
    burst = burst_of(n=4, seed=13)
    assert bins.points_and_line_blocks(burst, DEFAULT, blocks=200)[1] is None  # blocks narrower than a pixel
    assert bins.points_and_line_blocks(burst, DEFAULT)[1] is None  # none asked for
    monkeypatch.setattr(compiled, "_ready", {})  # the numpy path
    assert bins.points_and_line_blocks(burst, DEFAULT, blocks=4)[1] is None
