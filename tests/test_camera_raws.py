"""Camera firmware effects (issue 14): each simulated behaviour is measured right or named.

Bounds: gains within 1.5 %, read noise within 5 %, row noise within 15 %, multipliers within 1 % (the
issue's), each far outside the statistical error of these bursts (gain ±0.1–0.2 %, read noise ±1 %).
"""

import math
from dataclasses import replace

import numpy as np
import pytest

from ptc.characterize.burst import Parameters, characterize_frames
from ptc.core.findings import FINDING_CODES, Finding, finding_codes
from ptc.report.budget import budget_report, noise_budget, spec_from_result
from ptc.report.html import render_html
from ptc.report.text import full_report
from ptc.simulate import load_profile, simulate_burst
from ptc.simulate.firmware import Firmware, lossy_levels
from ptc.simulate.profiles import resized

STATIC = Parameters(align_mode="off")


def _run(name="fullframe-base", firmware=Firmware(), n_frames=8, size=(640, 480), scene="ramp", seed=1,
         scene_params=None, **changes):
    profile = replace(resized(load_profile(name), *size), **changes)
    burst, truth = simulate_burst(profile, scene, n_frames, seed, firmware=firmware, **(scene_params or {}))
    frames = [burst[i] for i in range(n_frames)]
    return characterize_frames(frames, STATIC), truth


def _codes(result):
    return finding_codes(result.inputs["findings"])


def _finding(result, code):
    return next(f for f in result.inputs["findings"] if f["code"] == code)


def _close(value, truth, tolerance):
    return abs(value / truth - 1.0) <= tolerance


# --- the registry ------------------------------------------------------------------------------------

ISSUE_CODES = ("black_clipped", "black_clamped", "bit_depth_scaled", "frame_inconsistent", "white_clipped_early",
               "missing_codes", "digital_gain", "noise_filtered", "row_noise", "column_noise")


def test_every_issue_code_is_registered_and_documented():
    schema = open("docs/schema.md", encoding="utf-8").read()
    for code in ISSUE_CODES:
        assert code in FINDING_CODES
        assert f"`{code}`" in schema
    with pytest.raises(ValueError):
        Finding("no_such_code", "x")


def test_clean_burst_has_no_findings():
    result, _ = _run()
    assert result.inputs["findings"] == []


# --- clipped black -----------------------------------------------------------------------------------

def test_clipped_black_is_found_and_read_noise_stays_right():
    result, truth = _run(firmware=Firmware(black_clip=True))
    assert "black_clipped" in _codes(result)
    assert _finding(result, "black_clipped")["evidence"]["clip_code_dn"] == [0, 0, 0, 0]
    assert _close(result.summary["read_noise_e"].value, truth.read_noise_e, 0.05)
    assert _close(result.summary["gain_e_per_dn"].value, truth.gain_e_per_dn, 0.015)


# --- lossy curve -------------------------------------------------------------------------------------

def test_lossy_curve_gain_within_1_5_percent_and_missing_codes():
    levels = lossy_levels(16383 - 514)
    assert 650 <= len(levels) <= 750  # Nikon-style: ~700 codes for 14 bits
    for name, seed in (("fullframe-base", 1), ("phone-base", 2)):
        result, truth = _run(name, Firmware(lossy=True), seed=seed)
        assert "missing_codes" in _codes(result) and "black_clipped" not in _codes(result), name
        steps = _finding(result, "missing_codes")["evidence"]["step_dn"][0]
        assert steps[-1] > 3 * steps[0]  # the step grows with level
        assert _close(result.summary["gain_e_per_dn"].value, truth.gain_e_per_dn, 0.015), name


# --- digital gain ------------------------------------------------------------------------------------

@pytest.mark.parametrize("multiplier", [2.0, 4.0, 2.5])
def test_digital_gain_found_with_its_multiplier(multiplier):
    result, truth = _run(firmware=Firmware(digital_gain=multiplier))
    assert "digital_gain" in _codes(result)
    assert _close(_finding(result, "digital_gain")["evidence"]["multiplier"], multiplier, 0.01)
    assert _close(result.summary["gain_e_per_dn"].value, truth.file_gain_e_per_dn, 0.015)
    assert _close(result.summary["read_noise_e"].value, truth.read_noise_e, 0.05)


# --- bit-depth scaling -------------------------------------------------------------------------------

@pytest.mark.parametrize(("name", "factor"), [("fullframe-base", 4), ("phone-base", 16)])
def test_bit_depth_scaling_found_gain_in_file_and_native_units(name, factor):
    result, truth = _run(name, Firmware(bit_scale=factor))
    codes = _codes(result)
    assert "bit_depth_scaled" in codes and "digital_gain" not in codes and "missing_codes" not in codes
    assert _finding(result, "bit_depth_scaled")["evidence"]["factor"] == factor
    assert _close(result.summary["gain_e_per_dn"].value, truth.file_gain_e_per_dn, 0.015)
    assert _close(result.summary["gain_e_per_native_dn"].value, truth.gain_e_per_dn, 0.015)
    assert _close(result.summary["read_noise_e"].value, truth.read_noise_e, 0.05)  # factor²/12 removed


# --- in-camera noise reduction -----------------------------------------------------------------------

@pytest.mark.parametrize(("name", "weight", "n_frames"), [("fullframe-base", 0.15, 4), ("fullframe-base", 0.5, 16),
                                                          ("phone-high-iso", 0.3, 8), ("astro-cooled", 0.2, 4)])
def test_raw_noise_reduction_is_named_and_figures_disowned(name, weight, n_frames):
    result, _ = _run(name, Firmware(raw_nr=weight), n_frames=n_frames, size=(320, 240))
    assert "noise_filtered" in _codes(result)
    assert not {"digital_gain", "missing_codes", "black_clipped"} & set(_codes(result))  # filtering is not those
    assert "not_sensor_figure" in result.summary["gain_e_per_dn"].flags
    assert "not_sensor_figure" in result.summary["read_noise_e"].flags
    assert "NOT sensor figures" in full_report(result)


@pytest.mark.parametrize("n_frames", [4, 16, 64])
@pytest.mark.parametrize("size", [(128, 96), (320, 240)])
@pytest.mark.parametrize("name", ["fullframe-base", "phone-high-iso"])
def test_no_noise_filtered_false_alarm_on_clean_bursts(name, size, n_frames):
    result, _ = _run(name, n_frames=n_frames, size=size, seed=n_frames)
    assert "noise_filtered" not in _codes(result)


def test_no_noise_filtered_false_alarm_on_a_small_frame_with_prnu():
    """96×96 px, 1 % PRNU, 16 frames, seed 1: flagged at 7.9 σ (excess 0.030 ± 0.0038) while the excess
    spreads 3.2× its analytic error over seeds on frames of few blocks; the error now comes from the blocks'
    pooled spread."""
    result, _ = _run("phone-base", n_frames=16, size=(96, 96), seed=1)
    assert "noise_filtered" not in _codes(result)
    assert "not_sensor_figure" not in result.summary["gain_e_per_dn"].flags


def test_filtered_noise_error_matches_its_spread_over_seeds_on_small_frames():
    from ptc.accumulate.burst import BurstAccumulator
    from ptc.estimate.correlation import neighbour_correlation

    profile = resized(load_profile("phone-base"), 96, 96)
    values, errors = [], []
    for seed in range(24):
        burst, _ = simulate_burst(profile, "ramp", 16, seed)
        accumulator = BurstAccumulator()
        for i in range(16):
            accumulator.add(burst[i])
        correlation = neighbour_correlation(accumulator.statistics().probe)
        values.append(correlation.combined)
        errors.append(correlation.combined_stderr)
    ratio = np.std(values, ddof=1) / np.sqrt(np.mean(np.square(errors)))
    assert 0.6 < ratio < 1.5, ratio  # was 3.2: a 6 σ threshold then stood at ~2 σ of the real spread


def test_raw_noise_reduction_is_named_on_a_small_frame():
    result, _ = _run("phone-base", Firmware(raw_nr=0.3), n_frames=16, size=(96, 96), seed=1)
    assert "noise_filtered" in _codes(result)


def test_no_noise_filtered_false_alarm_with_drift():
    profile = resized(load_profile("fullframe-base"), 128, 96)
    burst, _ = simulate_burst(profile, "ramp", 64, 3, drift=0.01)
    result = characterize_frames([burst[i] for i in range(64)], STATIC)
    assert "noise_filtered" not in _codes(result)


# --- row and column noise ----------------------------------------------------------------------------

def test_row_noise_measured_and_total_read_noise_right():
    row_e = 2.0
    result, truth = _run(firmware=Firmware(row_noise_e=row_e), n_frames=16)
    assert "row_noise" in _codes(result)
    row = result.summary["row_noise_e"]
    assert _close(row.value, row_e, 0.15) and abs(row.value - row_e) < 3 * row.stderr + 0.02 * row_e
    total = math.hypot(truth.read_noise_e, row_e)
    assert _close(result.summary["read_noise_e"].value, total, 0.05)
    for channel in result.channels:
        assert _close(channel.estimates["row_noise_e"].value, row_e, 0.3)  # per channel: a quarter of the data


def test_column_noise_measured():
    result, _ = _run(firmware=Firmware(column_noise_e=2.0), n_frames=16)
    assert "column_noise" in _codes(result) and "row_noise" not in _codes(result)
    assert _close(result.summary["column_noise_e"].value, 2.0, 0.15)


# --- frames that disagree ----------------------------------------------------------------------------

def test_frame_with_a_band_of_missing_signal_is_named_and_left_out():
    n = 8
    result, truth = _run(firmware=Firmware(dropout_frame=3, dropout_rows=(300, 360)), n_frames=n)
    finding = _finding(result, "frame_inconsistent")
    band = finding["evidence"]["bands"][0]
    assert band["path"].endswith("#3") and abs(band["rows"][0] - 300) <= 2 and abs(band["rows"][1] - 360) <= 2
    assert finding["evidence"]["left_out"] is True
    assert result.inputs["n_frames"] == n - 1 and not any(f.endswith("#3") for f in result.inputs["files"])
    assert _close(result.summary["gain_e_per_dn"].value, truth.gain_e_per_dn, 0.015)
    assert "noise_filtered" not in _codes(result)


# --- clamped black -----------------------------------------------------------------------------------

def test_clamped_black_dark_burst_gives_no_gain_from_dark_means():
    result, _ = _run("astro-cooled", Firmware(black_clamp=1.2), scene="dark", size=(320, 240),
                     dark_current_e_per_s=1.0, dsnu_fraction=0.3, exposure_s=100.0)
    assert "black_clamped" in _codes(result)
    gain = result.summary["gain_e_per_dn"]
    assert math.isnan(gain.value) and "withheld_black_clamped" in gain.flags
    assert "withheld" in full_report(result)


# --- shown everywhere --------------------------------------------------------------------------------

def test_findings_in_table_html_and_budget():
    result, _ = _run(firmware=Firmware(digital_gain=2.0, row_noise_e=3.0), n_frames=8)
    data = result.to_dict()
    assert [f["code"] for f in data["inputs"]["findings"]] == _codes(result)
    text = full_report(result)
    assert "digital_gain" in text and "row_noise" in text
    page = render_html(data, {})
    assert "Findings (camera raw)" in page and "digital_gain" in page
    budget = budget_report(noise_budget(spec_from_result(data)))
    assert "digital_gain" in budget and "Row noise" in budget


def test_truth_records_the_firmware():
    _, truth = simulate_burst(resized(load_profile("fullframe-base"), 64, 48), "ramp", 2, 0,
                              firmware=Firmware(digital_gain=2.0))
    data = truth.to_dict()
    assert data["firmware"]["digital_gain"] == 2.0 and data["file_gain_e_per_dn"] == pytest.approx(3.0)
    assert np.isfinite(data["file_read_noise_dn"])


# --- dark and bias sets: clipped black, clamped black (ptc.characterize.calsets) ----------------------

def _group(kind, profile, n_frames, seed, firmware):
    from ptc.characterize.calsets import FrameGroup
    from ptc.simulate.capture import Burst, dark_electrons, frame_info, sensor_pattern
    pattern = sensor_pattern(profile, 0)
    burst = Burst(profile, "dark", seed, np.zeros((profile.height, profile.width)), dark_electrons(profile, pattern),
                  np.ones(n_frames), firmware)
    infos = tuple(frame_info(profile, "dark", i, firmware) for i in range(n_frames))
    return FrameGroup(kind, infos, lambda: (f.pixels for f in burst))


@pytest.mark.parametrize("read_noise_e", [3.0, 6.0])
def test_clipped_black_bias_read_noise_within_5_percent(read_noise_e):
    from ptc.characterize.calsets import characterize_groups
    from ptc.core.results import Estimate
    profile = replace(resized(load_profile("fullframe-base"), 320, 240), read_noise_e=read_noise_e, exposure_s=1e-4)
    bias = _group("bias", profile, 8, 5, Firmware(black_clip=True))
    sets = characterize_groups([], [], [bias], Estimate(6.0, 0.006, "e-/DN"))
    assert "black_clipped" in [f["code"] for f in sets.findings]
    rn = sets.summary["dark_read_noise_e"]
    assert _close(rn.value, read_noise_e, 0.05) and "censored_model" in rn.flags


def test_clamped_black_over_a_dark_series_is_named_and_no_dark_current_from_means():
    from ptc.characterize.calsets import characterize_groups
    from ptc.core.results import Estimate
    base = replace(resized(load_profile("fullframe-base"), 320, 240), dark_current_e_per_s=20.0, dsnu_fraction=0.1)
    darks = [_group("dark", replace(base, exposure_s=t), 4, 10 + i, Firmware(black_clamp=1.2))
             for i, t in enumerate((1.0, 10.0, 30.0))]
    sets = characterize_groups(darks, [], [], Estimate(6.0, 0.006, "e-/DN"))
    assert "black_clamped" in [f["code"] for f in sets.findings]
    current = sets.summary["dark_current_e_per_s"]
    assert math.isnan(current.value) and "withheld_black_clamped" in current.flags
    clean = characterize_groups([_group("dark", replace(base, exposure_s=t), 4, 10 + i, Firmware())
                                 for i, t in enumerate((1.0, 10.0, 30.0))], [], [], Estimate(6.0, 0.006, "e-/DN"))
    assert clean.findings == [] and _close(clean.summary["dark_current_e_per_s"].value, 20.0, 0.05)


def test_band_frames_named_when_most_frames_lack_the_signal():
    """As in the real ASI120 darks: 3 of 5 frames have bottom rows without dark signal; those are named."""
    profile = replace(resized(load_profile("fullframe-base"), 320, 240), dark_current_e_per_s=200.0, exposure_s=10.0)
    frames = []
    for i in range(5):
        burst, _ = simulate_burst(profile, "ramp", 5, 7,
                                  firmware=Firmware(dropout_frame=i if i % 2 == 0 else None, dropout_rows=(200, 240)))
        frames.append(burst[i])
    result = characterize_frames(frames, STATIC)
    finding = _finding(result, "frame_inconsistent")
    assert sorted(b["frame"] for b in finding["evidence"]["bands"]) == [0, 2, 4]
    assert result.inputs["n_frames"] == 2


def test_no_filtered_noise_in_a_tiny_drifting_burst():
    """The worst clean case of the calibration (tools/calibrate_noise_filtered.py): 64×48, 16 frames, 0.3 %
    drift on the astro profile gave excess 0.046 at z 8 before the lag-2 term."""
    from ptc.accumulate.burst import accumulate
    from ptc.estimate.correlation import CorrelationParameters, filtered_finding, neighbour_correlation
    burst, _ = simulate_burst(resized(load_profile("astro-cooled"), 64, 48), "ramp", 16, 80, drift=0.003)
    assert filtered_finding(neighbour_correlation(accumulate(burst).probe), CorrelationParameters()) is None


@pytest.mark.parametrize("seed", range(4))
def test_lattice_residue_sums_equal_bincount(seed):
    # lattice_of sums the used codes' counts by residue as rows of m codes; np.bincount by residue is the reference
    from ptc.estimate.codes import CodeParameters, lattice_of

    rng = np.random.default_rng(seed)
    counts = np.zeros(int(rng.integers(50, 20_000)), dtype=np.int64)
    step = int(rng.integers(1, 9))
    counts[int(rng.integers(0, step))::step] = rng.integers(0, 5000, counts[::step].size)
    counts[rng.integers(0, counts.size, 20)] += rng.integers(1, 3, 20)  # a few codes off the lattice
    used = np.flatnonzero(counts)
    params = CodeParameters()
    expected = (1, 0)
    for m in range(params.max_lattice, 1, -1):
        shares = np.bincount(used % m, weights=counts[used], minlength=m)
        if shares.max() >= params.lattice_share * counts[used].sum():
            expected = (m, int(np.argmax(shares)))
            break
    assert lattice_of(counts, used, params) == expected
    inner = used[1:-1]
    for m in (64, 7, 2):
        shares = np.bincount(inner % m, weights=counts[inner], minlength=m)
        weights = np.zeros(counts.size)
        weights[inner] = counts[inner]
        assert np.array_equal(np.concatenate([weights, np.zeros(-counts.size % m)]).reshape(-1, m).sum(axis=0), shares)
