"""The simulator against its own truth: bounds derived from the statistics, invariances, round trips."""

from __future__ import annotations

import json
import math
import re
from dataclasses import replace

import exifread
import numpy as np
import pytest
import rawpy
from click.testing import CliRunner

from ptc.cli.simulate import command
from ptc.core.errors import InputError
from ptc.core.frame import BAYER_PATTERNS
from ptc.simulate import Profile, load_profile, profile_names, sensor_pattern, simulate_burst, write_dng
from ptc.simulate.capture import dark_electrons
from ptc.simulate.profiles import black_map_dn, normalized_affine, saturation_capacity_e
from ptc.simulate.scene import ramp

N_FRAMES = 16
FLAT_LEVEL = 0.5
CHAPTER_AB = {  # the chapter's (a, b) for a signal in [0, 1]
    "fullframe-base": (1e-5, 1e-9), "fullframe-high-iso": (1e-3, 1e-7),
    "phone-base": (1e-4, 1e-8), "phone-high-iso": (1e-2, 1e-6),
}


def small(name: str, **changes) -> Profile:
    """A shipped profile shrunk to 64×48 (plus other changes) for fast file tests."""
    return replace(load_profile(name), width=64, height=48, **changes)


def stack(frames) -> np.ndarray:
    """All frames of a burst as one float64 array (frames, height, width)."""
    return np.stack([frame.pixels for frame in frames]).astype(np.float64)


def tiled_black_dn(profile: Profile) -> np.ndarray:
    """The black level of every pixel, DN."""
    rows, cols = profile.period
    return np.tile(black_map_dn(profile), (profile.height // rows, profile.width // cols))


def temporal_variance_dn2(profile: Profile, electrons: np.ndarray) -> np.ndarray:
    """Model variance per pixel, DN²: shot + read + quantization."""
    return (electrons + profile.read_noise_e ** 2) / profile.gain_e_per_dn ** 2 + 1 / 12


def expected_flat_electrons(profile: Profile, seed: int, level: float) -> np.ndarray:
    """Expected e- per pixel of a steady flat burst: light × (1 + PRNU) + dark."""
    pattern = sensor_pattern(profile, seed)
    light_e = level * saturation_capacity_e(profile) * (1 + pattern.prnu)
    return light_e + dark_electrons(profile, pattern)


# --- profiles -------------------------------------------------------------------------------

def test_shipped_profiles_load_and_describe_their_a_and_b():
    assert set(profile_names()) >= {"phone-base", "phone-high-iso", "fullframe-base", "fullframe-high-iso",
                                    "astro-cooled"}
    for name in profile_names():
        profile = load_profile(name)
        stated = re.search(r"a = ([0-9.e+-]+), b = ([0-9.e+-]+)", profile.description)
        a, b = normalized_affine(profile)
        assert stated, name
        assert float(stated[1]) == pytest.approx(a, rel=5e-3)
        assert float(stated[2]) == pytest.approx(b, rel=5e-3)
        assert profile.width * profile.height >= 300_000


@pytest.mark.parametrize("name", sorted(CHAPTER_AB))
def test_profiles_sit_in_the_chapters_ranges(name):
    a, b = normalized_affine(load_profile(name))
    chapter_a, chapter_b = CHAPTER_AB[name]
    assert chapter_a / 2 < a < chapter_a * 2
    assert chapter_b / 10 < b < chapter_b * 10


def test_profiles_vary_patterns_and_black_levels():
    profiles = [load_profile(name) for name in profile_names()]
    assert {p.cfa_pattern for p in profiles} == set(BAYER_PATTERNS) | {"mono"}
    for p in profiles:
        if p.cfa_pattern != "mono":
            assert len({v for row in p.black_level_dn for v in row}) > 1, p.name


def test_profile_loads_from_a_path_and_rejects_bad_ones(tmp_path):
    good = tmp_path / "mine.json"
    good.write_text(json.dumps(load_profile("phone-base").to_dict()))
    assert load_profile(good) == load_profile("phone-base")
    bad = tmp_path / "odd.json"
    bad.write_text(json.dumps({**load_profile("phone-base").to_dict(), "width": 641}))
    with pytest.raises(InputError, match="multiples of the CFA period"):
        load_profile(bad)
    with pytest.raises(InputError, match="no such profile"):
        load_profile("no-such-sensor")


# --- scene ----------------------------------------------------------------------------------

def test_ramp_fills_sqrt_signal_bins_evenly_and_clips_the_top():
    height, width, level = 10, 1000, 1.15
    signal = ramp((height, width), 1.0, level)
    counts, _ = np.histogram(np.sqrt(signal / level), bins=10, range=(0, 1))
    assert np.all(np.abs(counts - height * width / 10) <= height)
    assert np.mean(signal > 1.0) == pytest.approx(1 - 1 / math.sqrt(level), abs=1 / width)


# --- statistics of the frames ---------------------------------------------------------------

@pytest.fixture(scope="module", params=["fullframe-base", "phone-high-iso", "astro-cooled"])
def flat_burst(request):
    """A 16-frame flat burst at half the saturation capacity: (profile, seed, stack)."""
    profile, seed = load_profile(request.param), 1
    frames, _ = simulate_burst(profile, "flat", N_FRAMES, seed, level=FLAT_LEVEL)
    return profile, seed, stack(frames)


def test_flat_burst_variance_follows_the_affine_model(flat_burst):
    profile, _, data = flat_burst
    mean_dn = data.mean(axis=0) - tiled_black_dn(profile)
    variance_dn2 = data.var(axis=0, ddof=1)
    a = 1 / profile.gain_e_per_dn
    predicted_dn2 = a * mean_dn + (profile.read_noise_e * a) ** 2 + 1 / 12
    # Var(s²) ≈ 2σ⁴/(N−1) per pixel, plus the noise of the mean used on the x-axis (a²σ²/N)
    standard_error = math.sqrt(np.sum(2 * predicted_dn2 ** 2 / (N_FRAMES - 1)
                                      + a ** 2 * predicted_dn2 / N_FRAMES)) / predicted_dn2.size
    assert abs(variance_dn2.mean() - predicted_dn2.mean()) < 4 * standard_error


def test_flat_burst_mean_tracks_prnu_and_dark_signal_pixel_by_pixel(flat_burst):
    profile, seed, data = flat_burst
    expected_e = expected_flat_electrons(profile, seed, FLAT_LEVEL)
    expected_dn = expected_e / profile.gain_e_per_dn + tiled_black_dn(profile)
    z = (data.mean(axis=0) - expected_dn) / np.sqrt(temporal_variance_dn2(profile, expected_e) / N_FRAMES)
    assert abs(z.mean()) < 4 / math.sqrt(z.size)
    assert abs(z.std() - 1) < 4 / math.sqrt(2 * z.size)


def test_well_limited_sensor_clips_at_saturation_dn():
    profile = load_profile("fullframe-base")  # full well / K + black < white
    frames, truth = simulate_burst(profile, "flat", 4, level=1.3)
    data = stack(frames)
    read_noise_dn = truth.read_noise_dn
    for r, row in enumerate(truth.saturation_dn):
        for c, saturation in enumerate(row):
            values = data[:, r::2, c::2]
            standard_error = math.sqrt((read_noise_dn ** 2 + 1 / 12) / values.size)
            # + rounding bias of a Gaussian of sd σ, below exp(−2π²σ²)/π ≈ 0.001 DN here
            assert abs(values.mean() - saturation) < 4 * standard_error + 0.002
            assert np.abs(values - saturation).max() < 6 * read_noise_dn + 1
    assert saturation < profile.white_level_dn


def test_adc_limited_sensor_clips_at_white():
    profile = load_profile("fullframe-high-iso")
    frames, truth = simulate_burst(profile, "flat", 2, level=1.3)
    assert np.all(stack(frames) == profile.white_level_dn)
    assert np.all(np.asarray(truth.saturation_dn) == profile.white_level_dn)


def test_black_level_per_cfa_position():
    profile = load_profile("fullframe-high-iso")
    seed = 2
    frames, truth = simulate_burst(profile, "dark", 8, seed)
    data = stack(frames)
    dark_e = dark_electrons(profile, sensor_pattern(profile, seed))
    for r, row in enumerate(profile.black_level_dn):
        for c, black in enumerate(row):
            values = data[:, r::2, c::2]
            electrons = dark_e[r::2, c::2]
            expected = black + electrons.mean() / profile.gain_e_per_dn
            standard_error = math.sqrt(temporal_variance_dn2(profile, electrons).mean() / values.size)
            assert abs(values.mean() - expected) < 4 * standard_error
    assert frames[0].info.black_level_dn == truth.black_level_dn == tuple(
        tuple(float(v) for v in row) for row in profile.black_level_dn)


def test_prnu_is_fixed_across_frames_and_set_by_the_seed():
    profile = load_profile("fullframe-base")
    frames, _ = simulate_burst(profile, "flat", 8, seed=3, level=0.8)
    data = stack(frames) - tiled_black_dn(profile)
    prnu = sensor_pattern(profile, 3).prnu
    # shot noise of a 4-frame mean at 73 600 e- is 0.18 %, against 0.5 % PRNU: r ≈ 0.94 expected
    for half in (data[:4], data[4:]):
        assert np.corrcoef(half.mean(axis=0).ravel(), prnu.ravel())[0, 1] > 0.85
    other = sensor_pattern(profile, 4).prnu
    assert abs(np.corrcoef(prnu.ravel(), other.ravel())[0, 1]) < 4 / math.sqrt(prnu.size)


def test_frames_are_reproducible_per_seed_and_index_in_any_order():
    profile = small("phone-base")
    frames, _ = simulate_burst(profile, "ramp", 5, seed=7)
    forward = [frame.pixels for frame in frames]
    backward = [frames[i].pixels for i in reversed(range(5))][::-1]
    assert all(np.array_equal(f, b) for f, b in zip(forward, backward))
    longer, _ = simulate_burst(profile, "ramp", 9, seed=7)
    assert np.array_equal(longer[3].pixels, forward[3])
    assert np.array_equal(frames[-1].pixels, forward[4])
    other, _ = simulate_burst(profile, "ramp", 5, seed=8)
    assert not np.array_equal(other[0].pixels, forward[0])
    with pytest.raises(IndexError):
        frames[5]


def test_frame_noise_is_independent_between_frames():
    profile = load_profile("phone-base")
    frames, _ = simulate_burst(profile, "flat", 4, seed=5)
    data = stack(frames)
    r = np.corrcoef((data[0] - data[1]).ravel(), (data[2] - data[3]).ravel())[0, 1]
    assert abs(r) < 4 / math.sqrt(data[0].size)


def test_illumination_drift_scales_each_frame_as_recorded():
    profile = load_profile("fullframe-base")
    seed, drift = 6, 0.01
    frames, truth = simulate_burst(profile, "flat", 8, seed, drift=drift, level=FLAT_LEVEL)
    pattern = sensor_pattern(profile, seed)
    light_e = FLAT_LEVEL * saturation_capacity_e(profile) * (1 + pattern.prnu)
    dark_dn = dark_electrons(profile, pattern) / profile.gain_e_per_dn
    for frame, factor in zip(frames, truth.illumination_factors):
        light_dn = frame.pixels - tiled_black_dn(profile) - dark_dn
        expected_dn = light_e.mean() / profile.gain_e_per_dn
        standard_error = math.sqrt(temporal_variance_dn2(profile, light_e * factor).mean() / light_dn.size)
        assert abs(light_dn.mean() - factor * expected_dn) < 4 * standard_error
    assert len(set(truth.illumination_factors)) == 8
    assert 0.3 * drift < np.std(truth.illumination_factors) < 3 * drift
    assert simulate_burst(profile, n_frames=3)[1].illumination_factors == (1.0, 1.0, 1.0)


def test_truth_round_trips_through_json_and_states_the_derived_levels():
    profile = load_profile("fullframe-base")
    _, truth = simulate_burst(profile, "ramp", 2, seed=9)
    data = json.loads(truth.to_json())
    assert Profile.from_dict(data["profile"]) == profile
    assert data["read_noise_dn"] == pytest.approx(3.2 / 6.0)
    assert data["saturation_capacity_e"] == 92000
    assert data["saturation_dn"][0][0] == pytest.approx(512 + 92000 / 6.0)
    assert data["dynamic_range_stops"] == pytest.approx(math.log2(92000 / math.sqrt(3.2 ** 2 + 6.0 ** 2 / 12)))
    assert data["hot_pixel_count"] == len(data["hot_pixel_positions"]) == round(2e-5 * 640 * 480)


# --- DNG files ------------------------------------------------------------------------------

@pytest.mark.parametrize("pattern", [*BAYER_PATTERNS, "mono"])
def test_dng_round_trips_bit_exactly_through_rawpy_with_metadata(tmp_path, pattern):
    profile = small("astro-cooled") if pattern == "mono" else small("phone-base", cfa_pattern=pattern)
    frame = simulate_burst(profile, "ramp", 1)[0][0]
    path = tmp_path / "frame.dng"
    write_dng(path, frame.pixels, frame.info)
    with rawpy.imread(str(path)) as raw:
        assert np.array_equal(raw.raw_image_visible, frame.pixels)
        assert raw.white_level == profile.white_level_dn
        assert raw.other.iso_speed == profile.iso
        assert raw.other.shutter_speed == pytest.approx(profile.exposure_s, rel=1e-6)
        if pattern == "mono":
            assert raw.num_colors == 1
            assert raw.black_level_per_channel[0] == profile.black_level_dn[0][0]
        else:
            colours = raw.raw_pattern
            letters = "".join(raw.color_desc.decode()[colours[r, c]] for r in range(2) for c in range(2))
            assert letters == pattern
            for r in range(2):
                for c in range(2):
                    assert raw.black_level_per_channel[colours[r, c]] == profile.black_level_dn[r][c]
    with open(path, "rb") as handle:
        tags = exifread.process_file(handle, details=False)
    assert tags["EXIF ISOSpeedRatings"].values[0] == profile.iso
    exposure = tags["EXIF ExposureTime"].values[0]
    assert exposure.num / exposure.den == pytest.approx(profile.exposure_s, rel=1e-6)
    assert str(tags["Image Make"]) == profile.camera_make
    assert str(tags["Image Model"]) == profile.camera_model


def test_write_dng_refuses_to_overwrite_without_force(tmp_path):
    frame = simulate_burst(small("phone-base"), "dark", 1)[0][0]
    path = tmp_path / "frame.dng"
    write_dng(path, frame.pixels, frame.info)
    with pytest.raises(InputError, match="already exists"):
        write_dng(path, frame.pixels, frame.info)
    write_dng(path, frame.pixels, frame.info, force=True)
    assert [p.name for p in tmp_path.iterdir()] == ["frame.dng"]


# --- command line ---------------------------------------------------------------------------

def test_cli_writes_frames_and_truth_and_refuses_to_overwrite(tmp_path):
    folder = tmp_path / "burst"
    args = ["phone-high-iso", "-o", str(folder), "--width", "64", "--height", "48", "--seed", "4"]
    result = CliRunner().invoke(command, [*args, "--frames", "3", "--scene", "flat", "--level", "0.3"])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in folder.iterdir()) == ["frame_0000.dng", "frame_0001.dng", "frame_0002.dng",
                                                          "truth.json"]
    truth = json.loads((folder / "truth.json").read_text())
    assert (truth["n_frames"], truth["scene"], truth["scene_params"], truth["seed"]) == (3, "flat", {"level": 0.3}, 4)
    expected, _ = simulate_burst(small("phone-high-iso"), "flat", 3, 4, level=0.3)
    with rawpy.imread(str(folder / "frame_0002.dng")) as raw:
        assert np.array_equal(raw.raw_image_visible, expected[2].pixels)

    refused = CliRunner().invoke(command, [*args, "--frames", "2"])
    assert refused.exit_code == 2
    assert "not empty" in refused.output
    assert len(list(folder.iterdir())) == 4

    forced = CliRunner().invoke(command, [*args, "--frames", "2", "--force"])
    assert forced.exit_code == 0, forced.output
    assert sorted(p.name for p in folder.iterdir()) == ["frame_0000.dng", "frame_0001.dng", "truth.json"]


def test_cli_reports_bad_input_in_one_line(tmp_path):
    result = CliRunner().invoke(command, ["phone-base", "-o", str(tmp_path / "x"), "--width", "63"])
    assert result.exit_code == 2
    assert "multiples of the CFA period" in result.output
    assert not (tmp_path / "x").exists()
