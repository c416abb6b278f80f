"""Extreme inputs: each gives the right answer or a clear InputError/FitError — never a crash or a
silent NaN. Measured numbers are in docs/numerics.md."""

import dataclasses
import json
import math
import tracemalloc
from fractions import Fraction

import numpy as np
import pytest

from ptc.accumulate.burst import BurstAccumulator, accumulate
from ptc.accumulate.moments import ExactMoments, FloatMoments
from ptc.characterize.burst import Parameters, characterize_burst, characterize_frames
from ptc.core.errors import InputError, PtcError
from ptc.core.frame import Frame, FrameInfo, mono_layout
from ptc.estimate.bins import BinningParameters
from ptc.estimate.fit import FitError
from ptc.simulate import load_profile, simulate_burst
from ptc.simulate.profiles import resized

PHONE = resized(load_profile("phone-base"), 256, 192)  # K = 2 e-/DN, 1.6 e- read noise, 12-bit


def _frames(profile=PHONE, n_frames=8, seed=3, scene="ramp"):
    burst, truth = simulate_burst(profile, scene, n_frames=n_frames, seed=seed)
    return [burst[i] for i in range(n_frames)], truth


def _assert_finite(result):
    for key, e in result.summary.items():
        assert math.isfinite(e.value) and math.isfinite(e.stderr), key


def _assert_gain_right(result, truth_gain, tolerance=0.01):
    gain = result.summary["gain_e_per_dn"]
    assert abs(gain.value / truth_gain - 1) < tolerance
    assert abs(gain.value - truth_gain) < 4 * gain.stderr


# --- levels --------------------------------------------------------------------------------------

def test_black_level_60000_in_16_bit_data():
    profile = dataclasses.replace(PHONE, bits=16, white_level_dn=65535, black_level_dn=60000,
                                  gain_e_per_dn=1.5, full_well_e=9000)
    frames, truth = _frames(profile, seed=2)
    assert frames[0].pixels.dtype == np.uint16 and frames[0].pixels.max() == 65535
    result = characterize_frames(frames)
    _assert_finite(result)
    _assert_gain_right(result, truth.gain_e_per_dn)
    read = result.summary["read_noise_e"]
    assert abs(read.value - truth.read_noise_e) < 4 * read.stderr


def test_white_level_infinite_for_float_data():
    frames, truth = _frames(seed=4)
    floats = [Frame(f.info.with_changes(format="fits", white_level_dn=math.inf), f.pixels.astype(np.float64))
              for f in frames]
    result = characterize_frames(floats)
    _assert_finite(result)
    _assert_gain_right(result, truth.gain_e_per_dn)
    assert "from_highest_signal" in result.summary["full_well_e"].flags
    json.loads(result.to_json(), parse_constant=lambda c: pytest.fail(f"{c} in the JSON"))


# --- zero-variance pixels -----------------------------------------------------------------------------

def test_isolated_stuck_pixels_do_not_move_the_answer():
    frames, truth = _frames()
    clean = characterize_frames(frames).summary["gain_e_per_dn"]
    rng = np.random.default_rng(0)
    where = rng.choice(PHONE.width * PHONE.height, 300, replace=False)
    values = np.concatenate([np.zeros(50), np.full(50, 4095), rng.integers(256, 4095, 200)]).astype(np.uint16)
    for f in frames:
        f.pixels.reshape(-1)[where] = values  # the same value in every frame: variance exactly 0
    result = characterize_frames(frames)
    _assert_finite(result)
    _assert_gain_right(result, truth.gain_e_per_dn)
    assert abs(result.summary["gain_e_per_dn"].value - clean.value) < clean.stderr


def test_constant_patch_does_not_bias_the_gain():
    frames, truth = _frames()
    for f in frames:
        f.pixels[40:80, 60:100] = 1500
    result = characterize_frames(frames)
    _assert_finite(result)
    _assert_gain_right(result, truth.gain_e_per_dn)


# --- no light ------------------------------------------------------------------------------------------

def test_all_pixels_at_black_is_a_clear_signal_range_error():
    info = _frames(n_frames=1)[0][0].info
    black = np.tile(np.array([[256, 258], [255, 257]], np.uint16), (PHONE.height // 2, PHONE.width // 2))
    with pytest.raises(FitError, match="signal range"):
        characterize_frames([Frame(info, black.copy()) for _ in range(4)])


def test_dark_burst_is_a_clear_signal_range_error():
    frames, _ = _frames(n_frames=4, scene="dark")
    with pytest.raises(FitError, match="signal range"):
        characterize_frames(frames)


# --- frame counts --------------------------------------------------------------------------------------

def test_two_frames_only():
    frames, truth = _frames(n_frames=2)
    result = characterize_frames(frames)
    _assert_finite(result)
    gain = result.summary["gain_e_per_dn"]
    assert abs(gain.value - truth.gain_e_per_dn) < 4 * gain.stderr
    assert gain.stderr / gain.value < 3 * math.sqrt(2 / (PHONE.width * PHONE.height))
    assert result.inputs["n_frames"] == 2


def test_one_frame_is_an_input_error():
    frames, _ = _frames(n_frames=1)
    with pytest.raises(InputError, match="at least 2 frames"):
        characterize_frames(frames)


# --- 10,000 small frames -------------------------------------------------------------------------------

SMALL_H, SMALL_W, SMALL_N, SMALL_K, SMALL_READ_E, SMALL_BLACK = 32, 48, 10_000, 2.0, 3.2, 64
_CH, _NAMES = mono_layout()
SMALL_INFO = FrameInfo("sim:small", "sim", SMALL_W, SMALL_H, "mono", _CH, _NAMES, ((float(SMALL_BLACK),),), 4095.0)
# a ramp over the whole frame (row-major), evenly spaced in √signal, 0…3500 DN, no clipping
SMALL_LIGHT_E = (7000.0 * ((np.arange(SMALL_H * SMALL_W) + 0.5) / (SMALL_H * SMALL_W)) ** 2).reshape(SMALL_H, SMALL_W)


def _small_frames(seed, totals=None):
    rng = np.random.default_rng(seed)
    for _ in range(SMALL_N):
        e = rng.poisson(SMALL_LIGHT_E) + rng.normal(0.0, SMALL_READ_E, SMALL_LIGHT_E.shape)
        pixels = np.clip(np.floor(e / SMALL_K + SMALL_BLACK + 0.5), 0, 4095).astype(np.uint16)
        if totals is not None:
            x = pixels.astype(np.int64)
            totals[0] += x
            totals[1] += x * x
        yield Frame(SMALL_INFO, pixels)


@pytest.fixture(scope="module")
def many_small_frames():
    totals = [np.zeros((SMALL_H, SMALL_W), np.int64), np.zeros((SMALL_H, SMALL_W), np.int64)]
    tracemalloc.start()
    burst = accumulate(_small_frames(0, totals))
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return burst, totals, peak


@pytest.mark.slow
def test_ten_thousand_small_frames_accumulate_exactly_in_bounded_memory(many_small_frames):
    burst, (sum_x, sum_x2), peak = many_small_frames
    m = burst.moments
    assert isinstance(m, ExactMoments) and m.n_frames == SMALL_N
    assert m.sum_x.dtype == np.uint32 and m.sum_x2.dtype == np.uint64  # 10⁴ · 65535 < 2³²
    np.testing.assert_array_equal(m.sum_x, sum_x)
    np.testing.assert_array_equal(m.sum_x2, sum_x2)
    frame_bytes = SMALL_H * SMALL_W * 2
    # nothing like the stack (30.7 MB): a few frames' worth of temporaries plus the per-frame
    # record (one signal per channel and a path per frame: ~200 B/frame, measured 1.97 MB in all)
    assert peak < 64 * frame_bytes + 400 * SMALL_N
    assert burst.frame_signal_dn.shape == (SMALL_N, 1, 1)  # frames, channels, reference tiles


def test_ten_thousand_small_frames_give_the_gain(many_small_frames):
    burst, _, _ = many_small_frames
    result = characterize_burst(burst, Parameters(binning=BinningParameters(min_pixels_per_bin=50)))
    _assert_finite(result)
    rejected = sum(p.n_rejected for p in result.channels[0].points)
    assert rejected <= 2 * SMALL_H + 20  # the first/last column (one-sided neighbour key) + a few
    _assert_gain_right(result, SMALL_K)


# --- more frames never make the estimator fail (issue 13, problem 12) -----------------------------------

PRNU_SENSOR = dataclasses.replace(resized(load_profile("phone-base"), 96, 96), prnu_fraction=0.01)
CHECKPOINTS = (2, 4, 16, 256, 1024, 10_000)


def _fits_at_checkpoints(profile, checkpoints, seed=1):
    """One burst of max(checkpoints) frames, fitted after each checkpoint's number of frames:
    [(n_frames, gain, its stderr, pixels in the fitted points, pixels rejected from them)] and the truth."""
    burst, truth = simulate_burst(profile, "ramp", n_frames=checkpoints[-1], seed=seed)
    accumulator, fits = BurstAccumulator(), []
    for i in range(checkpoints[-1]):
        accumulator.add(burst[i])
        if accumulator.n_frames in checkpoints:
            result = characterize_burst(accumulator.statistics())
            gain = result.summary["gain_e_per_dn"]
            used = [p for c in result.channels for p in c.points if p.used]
            fits.append((accumulator.n_frames, gain.value, gain.stderr, sum(p.n_pixels for p in used),
                         sum(p.n_rejected for p in used)))
    return fits, truth


@pytest.mark.slow
def test_more_frames_only_improve_the_fit_of_a_small_sensor_with_prnu():
    """96×96 px, 1 % PRNU, N = 2 … 10,000: the texture cut used to shrink as 1/√N while PRNU·signal does
    not average down; from 256 frames on no bin kept enough pixels ('only 2 usable points')."""
    fits, truth = _fits_at_checkpoints(PRNU_SENSOR, CHECKPOINTS)
    assert [n for n, *_ in fits] == list(CHECKPOINTS)  # a fit at every N (a FitError would have raised)
    pixels = PRNU_SENSOR.width * PRNU_SENSOR.height
    for i, (n, gain, stderr, used, rejected) in enumerate(fits):
        assert abs(gain - truth.gain_e_per_dn) < 4 * stderr, n
        assert rejected <= 0.001 * pixels, n  # defects at most, not honest pixels
        if i:
            assert stderr <= fits[i - 1][2], n
            # the bins' edges move by a few pixels as the keys' noise shrinks; nothing more is lost
            assert used >= max(f[3] for f in fits[:i]) - 0.005 * pixels, n
    assert fits[-1][3] > 0.8 * pixels


def test_a_dark_burst_is_said_to_hold_no_light():
    """Four channels' identical 'only 0 points … binned signal -0–0 DN' reasons became one line that says
    what the frames are and where dark frames go."""
    frames, _ = _frames(n_frames=8, scene="dark", seed=2)
    with pytest.raises(FitError, match="signal range") as err:
        characterize_frames(frames)
    assert "hold no light" in str(err.value) and "--dark" in str(err.value) and "-0" not in str(err.value)


def test_a_dark_burst_is_refused_at_every_frame_count():
    """No light: the points sit within a fraction of a DN of black, and their slope has either sign by
    chance; a positive one must not pass for a gain (it gave 45.8 e-/DN, exit 0, before the slope had
    to be significant)."""
    for n_frames, seed in ((2, 1), (4, 3), (16, 5), (64, 7)):
        frames, _ = _frames(n_frames=n_frames, scene="dark", seed=seed)
        with pytest.raises(FitError, match="signal range"):
            characterize_frames(frames)


# --- Σx promotion past 65,537 frames, constructed state (no 65,537 real frames needed) -------------

def _constant_state(n_frames, value=65535, shape=(2, 3)):
    m = ExactMoments(shape)
    m.n_frames, m.max_value = n_frames, 65535
    m.sum_x = np.full(shape, n_frames * value, dtype=np.uint32 if n_frames * value < 2 ** 32 else np.uint64)
    m.sum_x2 = np.full(shape, n_frames * value * value, dtype=np.uint64)
    return m


def test_sum_x_stays_uint32_up_to_65537_frames_then_promotes_to_uint64():
    m = _constant_state(65536)
    m.add(np.full((2, 3), 65535, np.uint16))
    assert m.sum_x.dtype == np.uint32 and int(m.sum_x[0, 0]) == 2 ** 32 - 1  # 65537 · 65535, the largest
    m.add(np.full((2, 3), 65535, np.uint16))
    assert m.sum_x.dtype == np.uint64 and int(m.sum_x[0, 0]) == 65538 * 65535
    assert int(m.sum_x2[0, 0]) == 65538 * 65535 ** 2
    np.testing.assert_array_equal(m.mean(), np.full((2, 3), 65535.0))
    np.testing.assert_array_equal(m.variance(), np.zeros((2, 3)))


def test_merge_promotes_before_the_sum_could_wrap():
    left, right = _constant_state(40000), _constant_state(40000)
    assert left.sum_x.dtype == np.uint32
    left.merge(right)
    assert left.sum_x.dtype == np.uint64 and int(left.sum_x[0, 0]) == 80000 * 65535
    np.testing.assert_array_equal(left.variance(), np.zeros((2, 3)))


def _state_with_counts(counts, base=60000):
    """ExactMoments of one pixel seen counts[d] times at value base + d, and its exact variance."""
    n = sum(counts.values())
    s1 = sum(c * (base + d) for d, c in counts.items())
    s2 = sum(c * (base + d) ** 2 for d, c in counts.items())
    m = ExactMoments((1, 1))
    m.n_frames, m.max_value = n, 65535
    m.sum_x, m.sum_x2 = np.full((1, 1), s1, np.uint64), np.full((1, 1), s2, np.uint64)
    return m, Fraction(n * s2 - s1 * s1, n * (n - 1))


def test_variance_is_exact_while_the_int64_numerator_fits():
    n = 32767  # n² · 65535² < 2⁶²: the exact integer path
    m, exact = _state_with_counts({-3: n // 10, 0: n - n // 5, 3: n // 10 + 1})
    assert Fraction(float(m.variance()[0, 0])) == Fraction(float(exact))


@pytest.mark.parametrize("n", [40_000, 70_000])
def test_variance_stays_exact_beyond_the_int64_numerator(n):
    m, exact = _state_with_counts({-3: n // 10, 0: n - n // 5, 3: n // 10 + 1})
    assert float(m.variance()[0, 0]) == pytest.approx(float(exact), rel=1e-12)
    m, exact = _state_with_counts({0: n - 1, 1: 1})
    assert float(m.variance()[0, 0]) == pytest.approx(float(exact), rel=1e-12)


# --- float data ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("offset", [1e3, 1e6, 1e8])
def test_float_moments_variance_of_1e_minus_6_around_a_large_mean(offset):
    rng = np.random.default_rng(8)
    frames = [offset + 1e-3 * rng.standard_normal((3, 4)) for _ in range(40)]
    m = FloatMoments((3, 4))
    for f in frames:
        m.add(f)
    values = [[Fraction(float(f[i, j])) for f in frames] for i in range(3) for j in range(4)]
    exact = []
    for xs in values:
        mean = sum(xs) / len(xs)
        exact.append(float(sum((x - mean) ** 2 for x in xs) / (len(xs) - 1)))
    np.testing.assert_allclose(m.variance().reshape(-1), exact, rtol=1e-12)  # measured ≤ 6e-16


def _tiny_float_burst(n_frames=8, gain_e_per_dn=7e4, read_e=3.0, black=1000.0, seed=1):
    """Float frames in units where 1 DN = 70,000 e-: signal 0…0.14 DN, variance ~1e-6 DN², mean ~1000."""
    ch, names = mono_layout()
    info = FrameInfo("float:tiny", "fits", 256, 192, "mono", ch, names, ((black,),), math.inf)
    light = np.broadcast_to(10000.0 * ((np.arange(256) + 0.5) / 256) ** 2, (192, 256))
    rng = np.random.default_rng(seed)
    return [Frame(info, black + (rng.poisson(light) + rng.normal(0.0, read_e, light.shape)) / gain_e_per_dn)
            for _ in range(n_frames)]


def test_rounding_variance_follows_the_data_not_its_type():
    from ptc.core.quantization import quantization_variance_dn2

    whole = np.arange(12.0).reshape(3, 4)
    assert quantization_variance_dn2(whole.astype(np.uint16)) == quantization_variance_dn2(whole) == 1.0 / 12.0
    whole[0, 0] = np.nan  # non-finite values do not count
    assert quantization_variance_dn2(whole.astype(np.float32)) == 1.0 / 12.0
    assert quantization_variance_dn2(whole + 0.25) == 0.0


def test_float_data_in_electron_units_are_fine():
    """The same burst as below, 1 DN = 1 e-: variances of 10…10⁴ DN² — works."""
    frames = [Frame(f.info, 1000.0 + (f.pixels - 1000.0) * 7e4) for f in _tiny_float_burst()]
    result = characterize_frames(frames)
    _assert_finite(result)
    _assert_gain_right(result, 1.0)
    assert abs(result.summary["read_noise_e"].value / 3.0 - 1) < 0.05


def test_float_data_with_variance_1e_minus_6_dn2_around_a_large_mean():
    """Continuous float data has no rounding floor (1/12 DN² is integer data's): nothing is floored at
    it, subtracted or flagged quantization-limited."""
    result = characterize_frames(_tiny_float_burst())
    _assert_finite(result)
    assert result.channels[0].fit.flags == [] and "quantization_limited" not in result.summary["read_noise_e"].flags
    _assert_gain_right(result, 7e4)
    assert abs(result.summary["read_noise_e"].value / 3.0 - 1) < 0.1


def test_float_frames_with_nan_and_inf_pixels():
    frames, truth = _frames(seed=4)
    reference = characterize_frames(frames).summary["gain_e_per_dn"]
    rng = np.random.default_rng(7)
    floats, planted = [], 0
    for f in frames:
        x = f.pixels.astype(np.float32)
        where = rng.choice(x.size, 300, replace=False)
        x.reshape(-1)[where[:150]] = np.nan
        x.reshape(-1)[where[150:250]] = np.inf
        x.reshape(-1)[where[250:]] = -np.inf
        planted += 300
        floats.append(Frame(f.info.with_changes(format="fits"), x))
    result = characterize_frames(floats)
    _assert_finite(result)
    assert result.inputs["nonfinite_values"] == planted
    _assert_gain_right(result, truth.gain_e_per_dn)
    assert abs(result.summary["gain_e_per_dn"].value - reference.value) < reference.stderr
    json.loads(result.to_json(), parse_constant=lambda c: pytest.fail(f"{c} in the JSON"))


def test_a_pixel_nonfinite_in_every_frame_is_left_out():
    frames, truth = _frames(seed=4)
    floats = []
    for f in frames:
        x = f.pixels.astype(np.float64)
        x[10, 10:20] = np.nan
        floats.append(Frame(f.info.with_changes(format="fits"), x))
    result = characterize_frames(floats)
    _assert_finite(result)
    _assert_gain_right(result, truth.gain_e_per_dn)


# --- 8-bit data, read noise below one DN ---------------------------------------------------------------

@pytest.mark.parametrize("read_noise_e,flagged", [(6.0, True), (16.0, False)])  # 0.3 DN, 0.8 DN
def test_eight_bit_data_with_read_noise_below_one_dn(read_noise_e, flagged):
    profile = dataclasses.replace(PHONE, bits=8, white_level_dn=255, black_level_dn=16, gain_e_per_dn=20.0,
                                  read_noise_e=read_noise_e, full_well_e=9000)
    frames, truth = _frames(profile, seed=0)
    frames = [Frame(f.info, f.pixels.astype(np.uint8)) for f in frames]
    result = characterize_frames(frames)
    _assert_finite(result)
    _assert_gain_right(result, truth.gain_e_per_dn)
    read = result.summary["read_noise_dn"]
    assert ("quantization_limited" in read.flags) == flagged
    if not flagged:  # above 0.5 DN the noise dithers the ADC: σ² + 1/12 holds and the value is right
        assert abs(read.value - truth.read_noise_dn) < 4 * read.stderr


def test_errors_are_ptc_errors():
    """The clear errors above are typed: the CLI maps them to exit code 2 with one line."""
    assert issubclass(FitError, PtcError) and issubclass(InputError, PtcError)
