"""Photon-transfer series from raw files (ptc.characterize.fileseries): flat pairs at several exposures
given as `ptc fit FILES` or `--flat`, with or without darks; mixed settings still refused."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from click.testing import CliRunner

from ptc.characterize.burst import CalibrationInputs, characterize_with_sets
from ptc.cli import main
from ptc.core.errors import InputError
from ptc.simulate import load_profile, write_dng
from ptc.simulate import profiles as pr
from ptc.simulate.capture import Burst, dark_electrons, sensor_pattern
from ptc.simulate.peak import variance_peak_e

#: 12-bit RGGB sensor, K = 2 e-/DN, full well 7000 e- filling before the ADC clips, 1 % PRNU.
SENSOR = replace(pr.resized(load_profile("fullframe-base"), 192, 128), bits=12, white_level_dn=4095,
                 black_level_dn=((128, 128), (128, 128)), gain_e_per_dn=2.0, read_noise_e=4.0, full_well_e=7000.0,
                 dark_current_e_per_s=0.0, dsnu_fraction=0.0, prnu_fraction=0.01, hot_pixel_fraction=0.0)
#: 12 levels from 2 % to 110 % of the full well, as exposure times (s) under steady light.
LEVELS = np.linspace(0.02, 1.10, 12)
RATE_E_PER_S = 7000.0  # light: full well in 1 s


def flat_pair_series(folder, profile=SENSOR, frames=2, seed=0, transform=lambda pixels, i: pixels):
    """DNG files of flat pairs at the LEVELS' exposures; returns their paths."""
    pattern = sensor_pattern(profile, seed)
    paths = []
    for n, level in enumerate(LEVELS):
        exposure = round(float(level), 4)
        p = replace(profile, exposure_s=exposure)
        light = np.full((p.height, p.width), RATE_E_PER_S * exposure) * (1.0 + pattern.prnu)
        burst = Burst(p, "flat", 100 + n, light, dark_electrons(p, pattern), np.ones(frames))
        for i, frame in enumerate(burst):
            path = folder / f"flat-{n:02d}-{i}.dng"
            write_dng(path, transform(frame.pixels, i), frame.info)
            paths.append(str(path))
    return paths


def true_variance_peak_e(seed: int, profile=SENSOR) -> float:
    """The mean signal (e-) where this simulated sensor's temporal variance peaks (EMVA's saturation capacity)."""
    light = 1.0 + sensor_pattern(profile, seed).prnu
    return variance_peak_e(light, np.zeros_like(light), profile.full_well_e)[1]


@pytest.fixture(scope="module")
def series(tmp_path_factory):
    folder = tmp_path_factory.mktemp("series")
    paths = flat_pair_series(folder)
    result, _ = characterize_with_sets(paths)
    return result, paths


def test_flat_pair_series_gives_gain_saturation_and_prnu(series):
    result, _ = series
    s = result.summary
    assert result.inputs["format"] == "raw_series" and len(result.inputs["levels"]) == 12
    assert abs(s["gain_e_per_dn"].value / SENSOR.gain_e_per_dn - 1) < 0.01
    assert abs(s["gain_e_per_dn"].value - SENSOR.gain_e_per_dn) < 4 * s["gain_e_per_dn"].stderr
    # the clip point (full well, from the levels past saturation) within 5 %; EMVA's saturation capacity
    # (the mean signal where the variance peaks, between the 10 % grid's levels) within 5 % and 3 of its σ
    # of this sensor's own variance peak (exact, ptc/simulate/peak.py), not of the clip point
    assert abs(s["full_well_e"].value / SENSOR.full_well_e - 1) < 0.05
    capacity = s["saturation_capacity_e"]
    assert "variance_peak_model" in capacity.flags and result.inputs["saturation_model"]["channels"]
    peak = true_variance_peak_e(0)
    assert abs(capacity.value / peak - 1) < 0.05
    assert abs(capacity.value - peak) < 3 * capacity.stderr
    assert abs(s["prnu_percent"].value / (100 * SENSOR.prnu_fraction) - 1) < 0.10
    assert "linearity_error_percent" in s and "against_exposure" in s["linearity_error_percent"].flags
    assert [c.name for c in result.channels] == ["R", "Gr", "Gb", "B"]
    assert not result.inputs["row_flicker"]["detected"]


def test_cli_says_it_analysed_a_series(series, tmp_path):
    _, paths = series
    out = tmp_path / "r.json"
    run = CliRunner().invoke(main, ["fit", *paths, "-q", "-o", str(out)])
    assert run.exit_code == 0, run.output
    assert "photon-transfer series" in run.output and "12 levels" in run.output
    data = json.loads(out.read_text())
    assert data["inputs"]["method"]["gain_e_per_dn"].startswith("photon-transfer series")
    flat = CliRunner().invoke(main, ["fit", "--flat", *paths, "-q", "--json"])
    assert flat.exit_code == 0, flat.output
    assert json.loads(flat.output)["summary"]["gain_e_per_dn"]["value"] == data["summary"]["gain_e_per_dn"]["value"]


def test_iso_groups_still_refused_with_the_groups_and_a_pointer_to_sweep(tmp_path):
    paths = []
    for iso, seed in ((100, 1), (400, 2)):
        p = replace(SENSOR, iso=iso)
        burst = Burst(p, "flat", seed, np.full((p.height, p.width), 2000.0), np.zeros((p.height, p.width)),
                      np.ones(2))
        for i, frame in enumerate(burst):
            write_dng(tmp_path / f"iso{iso}-{i}.dng", frame.pixels, frame.info)
            paths.append(str(tmp_path / f"iso{iso}-{i}.dng"))
    with pytest.raises(InputError, match="ptc sweep") as err:
        characterize_with_sets(paths)
    assert "ISO 100" in str(err.value) and "ISO 400" in str(err.value)


def test_series_with_darks_per_level_gives_dark_current_and_dark_noise(tmp_path):
    """Flat pairs plus a dark pair at every exposure (dark current 2000 e-/s): each level has its own dark."""
    warm = replace(SENSOR, dark_current_e_per_s=2000.0)
    flats = flat_pair_series(tmp_path, warm)
    pattern = sensor_pattern(warm, 0)
    darks = []
    for n, level in enumerate(LEVELS):
        p = replace(warm, exposure_s=round(float(level), 4))
        burst = Burst(p, "dark", 500 + n, np.zeros((p.height, p.width)), dark_electrons(p, pattern), np.ones(2))
        for i, frame in enumerate(burst):
            path = tmp_path / f"dark-{n:02d}-{i}.dng"
            write_dng(path, frame.pixels, frame.info)
            darks.append(str(path))
    result, _ = characterize_with_sets(flats, sets=CalibrationInputs(darks=darks))
    s = result.summary
    assert result.inputs["method"]["darks"] == "dark frames matched by exposure"
    assert abs(s["gain_e_per_dn"].value / warm.gain_e_per_dn - 1) < 0.01
    assert abs(s["dark_current_e_per_s"].value - 2000.0) < 4 * s["dark_current_e_per_s"].stderr
    assert "dark_noise" in result.stages["ran"]


@pytest.mark.slow
def test_saturation_capacity_over_seeds_within_5_percent_and_its_error_matches_the_spread(tmp_path):
    """Over seeds: every saturation capacity within 5 % and 4 σ of its own sensor's variance peak, the
    clip point within 4 σ of the full well; the errors' scale matches the spread (rms z of the 4 channels'
    figures, 24 values, between 0.5 and 1.6), and a clean model fit is not flagged."""
    z = []
    for seed in (1, 2, 3, 4, 5, 6):
        folder = tmp_path / f"seed{seed}"
        folder.mkdir()
        result, _ = characterize_with_sets(flat_pair_series(folder, seed=seed))
        peak = true_variance_peak_e(seed)
        capacity, full_well = result.summary["saturation_capacity_e"], result.summary["full_well_e"]
        assert abs(capacity.value / peak - 1) < 0.05 and abs(capacity.value - peak) < 4 * capacity.stderr
        assert abs(full_well.value - SENSOR.full_well_e) < 4 * full_well.stderr
        assert "model_misfit" not in capacity.flags
        z += [(c.estimates["saturation_capacity_e"].value - peak) / c.estimates["saturation_capacity_e"].stderr
              for c in result.channels]
    assert 0.5 < float(np.sqrt(np.mean(np.square(z)))) < 1.6, z
