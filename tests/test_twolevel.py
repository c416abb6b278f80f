"""Gain without a burst (ptc.characterize.twolevel): one flat level + biases (Janesick), darks at several
exposures + biases (dark-shot transfer curve), row-band flicker in the flats; on simulated truth."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from ptc.cli import main
from ptc.simulate import load_profile, write_dng
from ptc.simulate import profiles as pr
from ptc.simulate.capture import capture, frame_info, sensor_pattern, stream_rng

SENSOR = replace(pr.resized(load_profile("fullframe-base"), 320, 240), read_noise_e=6.0, dark_current_e_per_s=0.0,
                 dsnu_fraction=0.0, hot_pixel_fraction=0.0, prnu_fraction=0.01)
LIGHT_E = 20000.0


def write_set(folder, kind, profile, n, seed, light_e=0.0, row_flicker=0.0, dark_rate=None):
    """``n`` DNG frames of one sensor (pattern seed 0): flat light (× 1 + PRNU), optional per-frame row bands
    (relative sd ``row_flicker`` in bands of 16 rows), dark charge at ``dark_rate`` e-/s × exposure."""
    pattern = sensor_pattern(profile, 0)
    shape = (profile.height, profile.width)
    light = light_e * (1.0 + pattern.prnu)
    dark = np.full(shape, (dark_rate or 0.0) * profile.exposure_s)
    paths = []
    for i in range(n):
        rng = stream_rng(seed, 2, i)
        bands = 1.0 + row_flicker * np.repeat(stream_rng(seed, 1, i).standard_normal(shape[0] // 16 + 1), 16)[:shape[0]]
        pixels = capture(profile, light * bands[:, None] + dark, rng)
        path = folder / f"{kind}-{profile.exposure_s:g}-{i:02d}.dng"
        write_dng(path, pixels, frame_info(profile, kind, i))
        paths.append(str(path))
    return paths


def run_fit(*args):
    run = CliRunner().invoke(main, ["fit", *map(str, args), "-q", "--json"])
    assert run.exit_code == 0, run.output
    return json.loads(run.output)


@pytest.fixture(scope="module")
def bias(tmp_path_factory):
    return write_set(tmp_path_factory.mktemp("bias"), "bias", replace(SENSOR, exposure_s=1e-4), 8, 30)


def z(entry, truth):
    return (entry["value"] - truth) / entry["stderr"]


def test_one_flat_level_and_biases_give_the_gain_within_4_sigma(tmp_path, bias):
    flats = write_set(tmp_path, "flat", replace(SENSOR, exposure_s=0.01), 8, 20, LIGHT_E)
    data = run_fit("--flat", *flats, "--bias", *bias)
    gain = data["summary"]["gain_e_per_dn"]
    assert abs(z(gain, SENSOR.gain_e_per_dn)) < 4 and gain["stderr"] / gain["value"] < 0.01
    assert "two_level" in gain["flags"] and data["inputs"]["method"]["gain_e_per_dn"].startswith("two levels")
    assert abs(z(data["summary"]["dark_read_noise_e"], SENSOR.read_noise_e)) < 4
    assert abs(z(data["summary"]["prnu_percent"], 100 * SENSOR.prnu_fraction)) < 4
    assert not data["inputs"]["row_flicker"]["detected"]


def test_row_band_flicker_is_named_and_removed(tmp_path, bias):
    flats = write_set(tmp_path, "flat", replace(SENSOR, exposure_s=0.01), 8, 21, LIGHT_E, row_flicker=0.05)
    data = run_fit("--flat", *flats, "--bias", *bias)
    gain = data["summary"]["gain_e_per_dn"]
    assert abs(gain["value"] / SENSOR.gain_e_per_dn - 1) < 0.02
    assert "row_flicker" in gain["flags"] and data["inputs"]["row_flicker"]["detected"]
    run = CliRunner().invoke(main, ["fit", "--flat", *flats, "--bias", *bias, "-q"])
    assert "row_flicker: row bands varying from frame to frame" in run.output


def test_darks_at_several_exposures_and_biases_give_dark_current_read_noise_and_gain(tmp_path, bias):
    darks = []
    for t in (10.0, 40.0, 80.0):
        darks += write_set(tmp_path, "dark", replace(SENSOR, exposure_s=t), 6, int(t), dark_rate=200.0)
    data = run_fit("--dark", *darks, "--bias", *bias)
    s = data["summary"]
    assert abs(z(s["gain_e_per_dn"], SENSOR.gain_e_per_dn)) < 4
    assert abs(z(s["dark_current_dn_per_s"], 200.0 / SENSOR.gain_e_per_dn)) < 4
    assert abs(z(s["dark_current_e_per_s"], 200.0)) < 4 and abs(z(s["dark_read_noise_e"], SENSOR.read_noise_e)) < 4
    assert data["inputs"]["method"]["gain_e_per_dn"].startswith("dark-shot transfer curve")


def test_darks_too_faint_for_a_dark_shot_gain_withhold_it(tmp_path, bias):
    darks = []
    for t in (1.0, 2.0):
        darks += write_set(tmp_path, "dark", replace(SENSOR, exposure_s=t), 4, int(t), dark_rate=0.5)
    data = run_fit("--dark", *darks, "--bias", *bias)
    assert data["summary"]["gain_e_per_dn"]["value"] is None
    assert "not_measured" in data["summary"]["gain_e_per_dn"]["flags"]
    assert any(s["stage"] == "gain" for s in data["stages"]["skipped"])
    assert data["summary"]["dark_read_noise_dn"]["value"] > 0
    assert data["summary"]["dark_current_dn_per_s"]["value"] > 0  # in DN/s without a gain
    text = CliRunner().invoke(main, ["fit", "--dark", *darks, "--bias", *bias, "-q"])
    assert text.exit_code == 0 and "withheld" in text.output, text.output


def test_report_of_darks_whose_gain_is_withheld_draws_what_it_can(tmp_path, bias):
    darks = []
    for t in (1.0, 2.0):
        darks += write_set(tmp_path, "dark", replace(SENSOR, exposure_s=t), 3, 10 + int(t), dark_rate=0.5)
    run = CliRunner().invoke(main, ["fit", "--dark", *darks, "--bias", *bias, "-q", "--report", str(tmp_path / "r")])
    assert run.exit_code == 0, run.output
    assert (tmp_path / "r" / "index.html").is_file()


ZWO = Path(__file__).resolve().parents[2] / "shared" / "data" / "zwo-asi120mcs-fits"


@pytest.mark.shared_data
def test_real_zwo_flats_carry_row_bands_named_and_removed():
    """The shared ASI120MC-S flats under mains light: row-wise frame ratios ~0.77–1.25. Without the
    row-band correction the two-level gain is > 50× too low (the issue's "150×"); with it, 0.2–0.3 e-/DN
    (3–5 e- per 12-bit DN, stored ×16), and the banding is named."""
    from ptc.characterize.twolevel import TwoLevelParameters, characterize_without_burst
    from ptc.estimate.flicker import RowFlickerParameters

    flats, biases = sorted(map(str, ZWO.glob("Flat_*.fit"))), sorted(map(str, ZWO.glob("Bias_*.fit")))
    assert flats and biases, f"shared data missing: {ZWO}"
    result, _ = characterize_without_burst([], flats, biases)
    found = result.inputs["row_flicker"]
    assert found["detected"] and all(s["detected"] for s in found["steps"])
    assert min(s["ratio_min"] for s in found["steps"]) < 0.85 and max(s["ratio_max"] for s in found["steps"]) > 1.15
    gain = result.summary["gain_e_per_dn"]
    assert "row_flicker" in gain.flags and 0.2 < gain.value < 0.3
    uncorrected, _ = characterize_without_burst(
        [], flats, biases, params=TwoLevelParameters(row_flicker=RowFlickerParameters(correct=False)))
    assert gain.value > 50 * uncorrected.summary["gain_e_per_dn"].value


def test_flats_given_as_files_with_biases_fall_back_to_the_two_level_gain(tmp_path, bias):
    """`ptc fit FLATS --bias B`: a burst of flats at one level has no signal range for a curve ("only 0
    usable photon-transfer points"); with biases given it is Janesick's measurement, and the result says so."""
    flats = write_set(tmp_path, "flat", replace(SENSOR, exposure_s=0.01), 8, 22, LIGHT_E)
    data = run_fit(*flats, "--bias", *bias)
    gain = data["summary"]["gain_e_per_dn"]
    assert abs(z(gain, SENSOR.gain_e_per_dn)) < 4 and "two_level" in gain["flags"]
    assert "no signal range for a photon-transfer curve" in data["inputs"]["method"]["burst"]


def scaled_set(folder, kind, profile, n, seed, light_e=0.0, factor=0.9):
    """``n`` DNG frames whose R and B channels the camera scaled by ``factor`` (< 1: a white balance
    applied to the raw) before writing: value → round(black + factor·(value − black))."""
    pattern = sensor_pattern(profile, 0)
    shape = (profile.height, profile.width)
    info = frame_info(profile, kind, 0)
    black = info.black_frame()
    scaled = np.zeros(shape, dtype=bool)
    for r, row in enumerate(info.cfa_channels):
        for c, channel in enumerate(row):
            scaled[r::2, c::2] = info.channel_names[channel] in ("R", "B")
    paths = []
    for i in range(n):
        pixels = capture(profile, np.full(shape, light_e) * (1.0 + pattern.prnu), stream_rng(seed, 2, i))
        pixels = np.where(scaled, np.floor(black + factor * (pixels - black) + 0.5), pixels).astype(np.uint16)
        path = folder / f"{kind}-scaled-{i:02d}.dng"
        write_dng(path, pixels, frame_info(profile, kind, i))
        paths.append(str(path))
    return paths


def test_channels_scaled_in_the_camera_are_named_with_their_gains_before_the_scaling(tmp_path):
    """The ZWO ASI120MC-S's channels disagree (R 0.248, G 0.223, B 0.251 e-/DN) because R and B were
    scaled by ≈0.906 in the camera (issue 12): the scaling is found in the code histogram and the gains
    before it agree."""
    flats = scaled_set(tmp_path, "flat", replace(SENSOR, exposure_s=0.01), 8, 40, LIGHT_E)
    bias = scaled_set(tmp_path, "bias", replace(SENSOR, exposure_s=1e-4), 8, 41)
    data = run_fit("--flat", *flats, "--bias", *bias)
    gains = {c["name"]: c["gain_e_per_dn"]["value"] for c in data["channels"]}
    assert gains["R"] / gains["Gr"] == pytest.approx(1 / 0.9, rel=0.02)
    scaling = data["inputs"]["channel_scaling"]
    assert scaling["digital_gain"]["R"] == pytest.approx(0.9, abs=0.01) and scaling["digital_gain"]["Gr"] is None
    for name, value in scaling["gain_e_per_dn_unscaled"].items():
        assert value == pytest.approx(SENSOR.gain_e_per_dn, rel=0.02), name
    assert data["inputs"]["method"]["channel_scaling"].startswith("R ×0.") and "B ×0." in data["inputs"]["method"]["channel_scaling"]
    plain = run_fit("--flat", *write_set(tmp_path, "flat", replace(SENSOR, exposure_s=0.01), 4, 42, LIGHT_E),
                    "--bias", *bias[:4])
    assert "channel_scaling" not in plain["inputs"]


@pytest.mark.shared_data
def test_zwo_red_and_blue_are_scaled_in_the_camera():
    flats = sorted(str(p) for p in ZWO.glob("Flat_*.fit"))
    data = run_fit("--flat", *flats, "--bias", *sorted(str(p) for p in ZWO.glob("Bias_*.fit")))
    scaling = data["inputs"]["channel_scaling"]
    assert scaling["digital_gain"]["R"] == pytest.approx(0.906, abs=0.005)
    assert scaling["digital_gain"]["B"] == pytest.approx(0.906, abs=0.005)
    assert scaling["digital_gain"]["Gr"] is None and scaling["digital_gain"]["Gb"] is None
    unscaled = list(scaling["gain_e_per_dn_unscaled"].values())
    assert max(unscaled) / min(unscaled) < 1.025  # R 0.2250, Gr 0.2227, Gb 0.2224, B 0.2273 (raw: 0.248/0.223/0.251)


def test_a_set_frame_that_disagrees_in_a_row_band_is_named(tmp_path, bias):
    """Issue 14's per-frame band check runs on --dark/--flat/--bias sets too (the ZWO darks: frames 1, 3, 5
    of the 5–100 s groups lack dark signal in rows 780–960)."""
    darks = []
    for t in (10.0, 40.0):
        darks += write_set(tmp_path, "dark", replace(SENSOR, exposure_s=t), 5, 60 + int(t), dark_rate=200.0)
    odd = Path(darks[-3])  # one 40 s frame without dark signal in rows 100–140 (the black level there)
    raw = rawpy_pixels(odd)
    raw[100:140] = np.asarray(SENSOR.black_level_dn, dtype=np.uint16)[0][0]
    write_dng(odd, raw, frame_info(replace(SENSOR, exposure_s=40.0), "dark", 2), force=True)
    data = run_fit("--dark", *darks, "--bias", *bias)
    found = [f for f in data["inputs"]["findings"] if f["code"] == "frame_inconsistent"]
    assert len(found) == 1 and found[0]["evidence"]["bands"][0]["path"] == str(odd)
    rows = found[0]["evidence"]["bands"][0]["rows"]
    assert 96 <= rows[0] <= 104 and 136 <= rows[1] <= 144
    assert "frame_bands" in data["stages"]["ran"]
    text = CliRunner().invoke(main, ["fit", "--dark", *darks, "--bias", *bias, "-q"])
    assert "disagree with dark 40 s" in text.output


def rawpy_pixels(path):
    """The raw values of a DNG written by the simulator (visible area)."""
    import rawpy

    with rawpy.imread(str(path)) as raw:
        return raw.raw_image_visible.copy()
