"""End to end on simulated bursts: truth recovered within bounds derived from the statistics."""

import math

import numpy as np
import pytest

from ptc.characterize.burst import Parameters, characterize_frames
from ptc.core.errors import InputError
from ptc.estimate.bins import BinningParameters
from ptc.simulate import load_profile, simulate_burst

DONE_WHEN_SENSORS = ["phone-high-iso", "fullframe-base", "astro-cooled"]


def _fit(profile_name, n_frames=16, seed=0, params=Parameters(), **kwargs):
    frames, truth = simulate_burst(load_profile(profile_name), "ramp", n_frames=n_frames, seed=seed, **kwargs)
    return characterize_frames(frames, params), truth


@pytest.mark.parametrize("name", DONE_WHEN_SENSORS)
def test_truth_recovered_within_tolerance_and_four_standard_errors(name):
    result, truth = _fit(name)
    gain, read = result.summary["gain_e_per_dn"], result.summary["read_noise_e"]
    assert abs(gain.value / truth.gain_e_per_dn - 1) < 0.01
    assert abs(gain.value - truth.gain_e_per_dn) < 4 * gain.stderr
    assert abs(read.value / truth.read_noise_e - 1) < 0.05
    assert abs(read.value - truth.read_noise_e) < 4 * read.stderr
    assert result.inputs["width"] * result.inputs["height"] >= 300_000
    for channel in result.channels:
        g = channel.estimates["gain_e_per_dn"]
        assert abs(g.value - truth.gain_e_per_dn) < 4 * g.stderr, channel.name


def test_channels_and_black_levels_follow_the_cfa():
    result, truth = _fit("fullframe-high-iso", n_frames=4)
    assert [c.name for c in result.channels] == ["R", "Gr", "Gb", "B"]
    black = {c.name: c.black_level_dn for c in result.channels}
    # GRBG: Gr at (0,0), R at (0,1), B at (1,0), Gb at (1,1)
    (gr, r), (b, gb) = truth.black_level_dn
    assert black == {"R": r, "Gr": gr, "Gb": gb, "B": b}


@pytest.mark.slow
def test_standard_errors_are_honest_over_seeds():
    """Spread of estimates over seeds matches the reported standard error within ±30 %."""
    profile = load_profile("phone-base")
    small = type(profile)(**{**profile.__dict__, "width": 256, "height": 192})
    gains, gain_errs, reads, read_errs = [], [], [], []
    for seed in range(40):
        frames, truth = simulate_burst(small, "ramp", n_frames=8, seed=seed)
        s = characterize_frames(frames).summary
        gains.append(s["gain_e_per_dn"].value)
        gain_errs.append(s["gain_e_per_dn"].stderr)
        reads.append(s["read_noise_e"].value)
        read_errs.append(s["read_noise_e"].stderr)
    for values, errors, true in ((gains, gain_errs, truth.gain_e_per_dn), (reads, read_errs, truth.read_noise_e)):
        spread, reported = np.std(values, ddof=1), np.sqrt(np.mean(np.square(errors)))
        assert 0.7 < spread / reported < 1.3
        assert abs(np.mean(values) - true) < 4 * spread / math.sqrt(len(values))


def test_illumination_drift_is_measured_and_corrected():
    corrected, truth = _fit("fullframe-base", n_frames=12, drift=0.005)
    naive, _ = _fit("fullframe-base", n_frames=12, drift=0.005, params=Parameters(correct_drift=False))
    g, g_naive = corrected.summary["gain_e_per_dn"], naive.summary["gain_e_per_dn"]
    assert abs(g.value - truth.gain_e_per_dn) < 4 * g.stderr
    assert g_naive.value < truth.gain_e_per_dn * 0.97  # drift inflates variance: gain biased low
    drift = corrected.inputs["illumination"]["drift_percent"]
    true_drift = 100 * np.std(truth.illumination_factors / np.mean(truth.illumination_factors), ddof=1)
    assert abs(drift["value"] - true_drift) < 0.05 * true_drift + 4 * drift["stderr"] * 0.1
    assert "drift_correction" in corrected.stages["ran"]


def test_quantization_limited_sensor_is_flagged():
    profile = load_profile("phone-base")
    eight_bit = type(profile)(**{**profile.__dict__, "bits": 8, "white_level_dn": 255,
                                 "black_level_dn": ((16, 16), (16, 16)), "gain_e_per_dn": 40.0,
                                 "read_noise_e": 6.0, "width": 320, "height": 240})
    frames, _ = simulate_burst(eight_bit, "ramp", n_frames=8, seed=1)
    result = characterize_frames(frames)
    assert "quantization_limited" in result.summary["read_noise_dn"].flags


def test_one_frame_is_refused():
    frames, _ = simulate_burst(load_profile("phone-base"), "ramp", n_frames=1)
    with pytest.raises(InputError, match="at least 2 frames"):
        characterize_frames(frames)


def test_json_contract_keys():
    result, _ = _fit("phone-base", n_frames=4)
    data = result.to_dict()
    assert data["schema"] == "ptc.fit/1"
    for key in ("gain_e_per_dn", "read_noise_e", "read_noise_dn", "full_well_e", "dynamic_range_stops",
                "dynamic_range_db", "snr_18pct_db"):
        entry = data["summary"][key]
        assert set(entry) == {"value", "stderr", "unit", "flags"} and entry["value"] is not None
    assert {"name", "gain_e_per_dn", "points", "fit"} <= set(data["channels"][0])
    assert {"ran", "skipped"} == set(data["stages"])
    assert all({"stage", "reason"} == set(s) for s in data["stages"]["skipped"])


def test_precision_target_reads_only_the_frames_it_needs():
    profile = load_profile("phone-base")
    small = type(profile)(**{**profile.__dict__, "width": 320, "height": 240})
    frames, truth = simulate_burst(small, "ramp", n_frames=48, seed=4)
    full = characterize_frames(frames)
    target = 3.0 * full.summary["gain_e_per_dn"].stderr / full.summary["gain_e_per_dn"].value
    quick = characterize_frames(frames, Parameters(precision=target))
    gain, used = quick.summary["gain_e_per_dn"], quick.inputs["precision"]
    assert used["stopped_early"] and used["frames_used"] < 48 / 4  # (3×)² fewer frames, about
    assert gain.stderr / gain.value <= target and "precision_stop" in quick.stages["ran"]
    assert abs(gain.value - truth.gain_e_per_dn) < 4 * gain.stderr
    assert full.inputs["precision"]["frames_used"] == 48 and not full.inputs["precision"]["stopped_early"]


def test_max_pixels_subsample_is_deterministic_and_costs_the_expected_precision():
    frames, truth = simulate_burst(load_profile("phone-base"), "ramp", n_frames=6, seed=2)
    frames = list(frames)
    full = characterize_frames(frames).summary["gain_e_per_dn"]
    params = Parameters(binning=BinningParameters(max_pixels=20_000))
    a, b = (characterize_frames(frames, params).summary["gain_e_per_dn"] for _ in range(2))
    assert (a.value, a.stderr) == (b.value, b.stderr)
    pixels_per_channel = 640 * 480 / 4
    assert 0.7 < a.stderr / (full.stderr * math.sqrt(pixels_per_channel / 20_000)) < 1.3
    assert abs(a.value - truth.gain_e_per_dn) < 4 * a.stderr


def test_a_channel_without_signal_range_is_skipped_not_fatal():
    frames, truth = simulate_burst(load_profile("phone-base"), "ramp", n_frames=4, seed=5)
    dark_red = []
    for frame in frames:
        pixels = frame.pixels.copy()
        pixels[1::2, 1::2] = 257  # BGGR: red at (1, 1); the black level there
        dark_red.append(type(frame)(frame.info, pixels))
    result = characterize_frames(dark_red)
    assert [c.name for c in result.channels] == ["Gr", "Gb", "B"]
    skipped = {s["stage"]: s["reason"] for s in result.stages["skipped"]}
    assert "signal range" in skipped["fit:R"]
    gain = result.summary["gain_e_per_dn"]
    assert abs(gain.value - truth.gain_e_per_dn) < 4 * gain.stderr


@pytest.mark.parametrize("n_frames", [2, 4, 16])
def test_outlier_cut_allows_for_the_skew_of_few_electrons(n_frames):
    """Sample variances of Poisson electrons at ~0.5 e- (0.15 e-/DN, 2 DN read noise) are skewed and
    heavy-tailed: a Gaussian χ² cut at tail p rejects 8–30× p of honest pixels, the three-moment
    (gamma) match ~1.3–2.2× p."""
    from ptc.estimate.bins import outlier_ratios

    rng = np.random.default_rng(n_frames)
    pixels, a, b, electrons, p = 400_000, 1 / 0.15, 4.0, 0.5, 1e-4
    values = a * rng.poisson(electrons, (n_frames, pixels)) + rng.normal(0.0, 2.0, (n_frames, pixels))
    variance = values.var(axis=0, ddof=1)
    signal = a * electrons
    v = a * signal + b
    expected = p * pixels
    assert np.count_nonzero(variance > v * outlier_ratios(n_frames, p)) > 8 * expected
    assert np.count_nonzero(variance > v * outlier_ratios(n_frames, p, a, signal, v)) < 3 * expected


def test_outlier_ratio_is_the_chi_square_one_for_gaussian_data():
    from scipy import special

    from ptc.estimate.bins import outlier_ratios

    for n_frames in (2, 3, 16, 10_000):
        for p in (1e-6, 1e-3):
            assert outlier_ratios(n_frames, p) == pytest.approx(special.chdtri(n_frames - 1, p) / (n_frames - 1),
                                                                rel=1e-9)


@pytest.mark.parametrize("seed", [0, 1])
def test_high_iso_read_noise_does_not_move_with_the_outlier_cut(seed):
    """At 0.15 e-/DN and 0.3 e- read noise the Gaussian cut biased read noise by −1…−1.3 % (about one
    standard error, seeds 0–2); with the cut matched to the electrons' skew and kurtosis the result
    stays within 0.3 standard errors of what no cut at all gives."""
    burst, truth = simulate_burst(load_profile("phone-high-iso"), "ramp", n_frames=16, seed=seed)
    frames = [burst[i] for i in range(16)]
    results = [characterize_frames(frames, Parameters(binning=BinningParameters(outlier_tail_probability=tail),
                                                      align_mode="off")).summary["read_noise_e"]
               for tail in (1e-6, 1e-30)]
    assert abs(results[0].value - results[1].value) < 0.3 * results[0].stderr


def test_drift_thresholds_are_parameters_recorded_in_the_json():
    """The drift reference's thresholds are fields of DriftParameters, recorded under parameters.drift,
    and they act: a frame at 1.6× the first one's light is part of the burst at the default ratio (2)
    and refused at 1.5."""
    from ptc.accumulate.burst import DriftParameters, accumulate
    from ptc.core.frame import Frame

    result, _ = _fit("phone-base", n_frames=4)
    assert result.to_dict()["parameters"]["drift"] == {
        "low_fraction": 0.02, "high_fraction": 0.9, "tile_share": 0.99, "min_share": 0.25,
        "target_pixels": 1_000_000, "grid": 16, "tile_pixels": 1024, "illumination_ratio": 2.0}
    frames, _ = simulate_burst(load_profile("phone-base"), "flat", n_frames=3, seed=3, level=0.3)
    frames = list(frames)
    black = frames[2].info.black_frame()
    brighter = Frame(frames[2].info, np.rint(black + (frames[2].pixels - black) * 1.6).astype(frames[2].pixels.dtype))
    assert accumulate([frames[0], frames[1], brighter]).n_frames == 3
    with pytest.raises(InputError, match="illumination|light"):
        accumulate([frames[0], frames[1], brighter], params=DriftParameters(illumination_ratio=1.5))
    with pytest.raises(ValueError):
        DriftParameters(low_fraction=0.5, high_fraction=0.4)


def test_precision_planning_is_a_recorded_parameter_that_acts():
    """A larger bound inflation plans more frames for the same target; the factors are in the JSON."""
    from ptc.estimate.precision import PrecisionParameters, frames_needed

    assert frames_needed(1e4, 0.005, PrecisionParameters(bound_inflation=1.5)) > frames_needed(1e4, 0.005)
    assert frames_needed(10.0, 0.5, PrecisionParameters(min_frames=5)) == 5
    result, _ = _fit("phone-base", n_frames=4)
    assert result.to_dict()["parameters"]["precision_planning"] == {
        "bound_inflation": 1.15, "top_up_margin": 1.05, "min_frames": 2}
    with pytest.raises(ValueError):
        PrecisionParameters(min_frames=1)
