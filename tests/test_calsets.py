"""Dark/flat/bias sets (ptc.characterize.calsets): truth recovered from simulated sets within 4 standard errors,
hot and dead pixels found, skip reasons, grouping of files by exposure, merging into a burst result."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from ptc.characterize.burst import Parameters, characterize_frames
from ptc.characterize.calsets import CalsetParameters, FrameGroup, characterize_groups, characterize_sets, merge_into
from ptc.core.errors import InputError
from ptc.core.results import Estimate
from ptc.simulate import load_profile, simulate_burst, write_dng
from ptc.simulate import profiles as pr
from ptc.simulate.capture import Burst, dark_electrons, frame_info, sensor_pattern
from ptc.simulate.scene import scene_electrons

#: Read noise 1 DN (6 e-, K = 6): well above the quantization step, so σ² + 1/12 holds to 1e-9.
BASE = replace(load_profile("fullframe-base"), read_noise_e=6.0, dark_current_e_per_s=2.0, dsnu_fraction=0.05,
               hot_pixel_fraction=5e-4, hot_pixel_rate_e_per_s=500.0, prnu_fraction=0.01)
GAIN = Estimate(6.0, 0.006, "e-/DN")
SIGMA = 4.0


def burst_of(profile, n_frames, noise_seed, light_e=None, scene="dark", transform=None) -> Burst:
    """Frames of the sensor ``(profile, seed 0)`` with their own noise stream (``noise_seed``)."""
    pattern = sensor_pattern(profile, 0)
    light = np.zeros((profile.height, profile.width)) if light_e is None else light_e * (1.0 + pattern.prnu)
    return Burst(profile, scene, noise_seed, light, dark_electrons(profile, pattern), np.ones(n_frames))


def group_of(kind, profile, n_frames, noise_seed, light_e=None, transform=lambda p: p) -> FrameGroup:
    """A FrameGroup of simulated frames; ``transform`` edits each frame's pixels (e.g. dead pixels)."""
    scene = "dark" if light_e is None else "flat"
    burst = burst_of(profile, n_frames, noise_seed, light_e, scene)
    infos = tuple(frame_info(profile, scene, i) for i in range(n_frames))
    return FrameGroup(kind, infos, lambda: (transform(f.pixels) for f in burst))


def flat_light(profile, falloff=0.0) -> np.ndarray:
    """Half the saturation capacity, darkening by ``falloff`` (relative) towards the corners."""
    light = scene_electrons("flat", (profile.height, profile.width), pr.saturation_capacity_e(profile))
    y, x = np.mgrid[0:profile.height, 0:profile.width]
    r2 = ((y - profile.height / 2) / profile.height) ** 2 + ((x - profile.width / 2) / profile.width) ** 2
    return light * (1.0 - falloff * r2 / r2.max())


def within(estimate: Estimate, truth: float, sigma: float = SIGMA) -> bool:
    return abs(estimate.value - truth) <= sigma * estimate.stderr


@pytest.fixture(scope="module")
def full():
    """Darks at 2, 10 and 20 s, flats, bias: 8 frames each of a 640×480 RGGB sensor."""
    darks = [group_of("dark", replace(BASE, exposure_s=t), 8, 10 + i) for i, t in enumerate((2.0, 10.0, 20.0))]
    flats = [group_of("flat", replace(BASE, exposure_s=0.01), 8, 20, flat_light(BASE))]
    bias = [group_of("bias", replace(BASE, exposure_s=1e-4), 8, 30)]
    return characterize_groups(darks, flats, bias, GAIN, CalsetParameters())


def test_dark_current_matches_the_sensors_mean(full):
    pattern = sensor_pattern(BASE, 0)
    good = np.ones((BASE.height, BASE.width), bool)
    good[tuple(pattern.hot_pixels.T)] = False
    truth = BASE.dark_current_e_per_s * float(np.mean(1.0 + pattern.dsnu[good]))
    assert within(full.summary["dark_current_e_per_s"], truth)
    check = next(c for c in full.stages["checks"] if c["check"] == "dark_current_mean_vs_variance_slope")
    assert check["agrees"]


def test_dsnu_prnu_read_noise_and_black_per_channel(full):
    dsnu_truth = BASE.dark_current_e_per_s * 20.0 * BASE.dsnu_fraction
    for figures in [full.summary, *full.channels.values()]:
        assert within(figures["dsnu_e"], dsnu_truth)
        assert within(figures["prnu_percent"], 100.0 * BASE.prnu_fraction)
        assert within(figures["dark_read_noise_e"], BASE.read_noise_e)
        assert within(figures["dark_read_noise_dn"], BASE.read_noise_e / BASE.gain_e_per_dn)
    for (name, figures), black in zip(full.channels.items(), (512, 510, 511, 514)):
        assert within(figures["measured_black_level_dn"], black + 2e-4 / 6.0), name  # 1e-4 s of dark current
    assert full.summary["measured_black_level_dn"].flags == ["from_bias"]
    assert full.summary["prnu_percent"].flags == ["no_highpass", "dark_exposure_differs"]
    assert full.inputs["prnu_from"]["dark"].startswith("bias")  # nearer the flat's 0.01 s than the 2 s darks


def test_hot_pixels_recall_and_precision(full):
    truth = {tuple(p) for p in sensor_pattern(BASE, 0).hot_pixels.tolist()}
    found = {(d["row"], d["column"]) for d in full.defects if d["kind"] == "hot"}
    assert len(truth) == 154
    assert len(truth & found) / len(truth) >= 0.99 and len(truth & found) / len(found) >= 0.99
    assert full.summary["hot_pixel_count"].value == len(found)
    assert np.count_nonzero(full.defect_mask == 1) == len(found)
    assert full.summary["dead_pixel_count"].value == 0


def test_highpass_removes_illumination_falloff():
    small = pr.resized(BASE, 320, 240)
    light = flat_light(small, falloff=0.2)
    flats = [group_of("flat", replace(small, exposure_s=0.01), 6, 40, light)]
    darks = [group_of("dark", replace(small, exposure_s=0.01), 6, 41)]
    plain = characterize_groups(darks, flats, [], GAIN).summary["prnu_percent"]
    filtered = characterize_groups(darks, flats, [], GAIN, CalsetParameters(prnu_highpass_px=7)).summary["prnu_percent"]
    assert plain.value > 3.0 * 100.0 * small.prnu_fraction
    assert within(filtered, 100.0 * small.prnu_fraction) and "highpass_7px" in filtered.flags


def test_dead_pixels_from_flats():
    small = pr.resized(BASE, 320, 240)
    rng = np.random.default_rng(5)
    dead = np.unravel_index(rng.choice(small.width * small.height, 40, replace=False), (small.height, small.width))

    def kill(pixels):
        pixels = pixels.copy()
        pixels[dead] = 520  # black level + a little: no response
        return pixels

    flats = [group_of("flat", replace(small, exposure_s=0.01), 4, 50, flat_light(small), kill)]
    result = characterize_groups([], flats, [group_of("bias", small, 4, 51)], GAIN)
    found = {(d["row"], d["column"]) for d in result.defects if d["kind"] == "dead"}
    assert found == set(zip(*(d.tolist() for d in dead)))
    assert within(result.summary["prnu_percent"], 100.0 * small.prnu_fraction)  # the dead pixels excluded


def test_doubling_temperature():
    small = pr.resized(BASE, 320, 240)
    darks = []
    for i, t in enumerate((-10.0, 0.0, 10.0)):
        warm = replace(small, temperature_c=t, dark_current_e_per_s=2.0 * 2.0 ** (t / 6.5))
        darks += [group_of("dark", replace(warm, exposure_s=s), 4, 60 + 2 * i + j) for j, s in enumerate((5.0, 30.0))]
    result = characterize_groups(darks, [], [], GAIN)
    assert within(result.summary["dark_current_doubling_c"], 6.5)
    assert [d["temperature_c"] for d in result.inputs["dark_current"]] == [-10.0, 0.0, 10.0]
    assert "dark_current_doubling" in result.stages["ran"]


def test_skip_reasons():
    small = pr.resized(BASE, 160, 120)
    one_exposure = characterize_groups([group_of("dark", small, 3, 70)], [], [], GAIN)
    reasons = {s["stage"]: s["reason"] for s in one_exposure.stages["skipped"]}
    assert reasons["dark_current"] == "no dark-current slope with one exposure time"
    assert reasons["prnu"] == "no PRNU without flats"
    assert reasons["dead_pixels"] == "no dead pixels without flats"
    assert reasons["dark_current_doubling"] == "no temperature in the darks' metadata"
    assert "includes_dark_shot_noise" in one_exposure.summary["dark_read_noise_dn"].flags
    flats_only = characterize_groups([], [group_of("flat", small, 3, 71, flat_light(small))], [], GAIN)
    reasons = {s["stage"]: s["reason"] for s in flats_only.stages["skipped"]}
    assert reasons["dark_current"] == "no dark frames given"
    assert reasons["dsnu"] == "no DSNU without darks or bias frames"
    assert "black_level_from_metadata" in flats_only.summary["prnu_percent"].flags


def test_refusals():
    small = pr.resized(BASE, 160, 120)
    with pytest.raises(InputError, match="at least 2 frames"):
        characterize_groups([group_of("dark", small, 1, 80)], [], [], GAIN)
    with pytest.raises(InputError, match="share camera, size, CFA and ISO"):
        characterize_groups([group_of("dark", small, 2, 81)], [group_of("flat", replace(small, iso=800), 2, 82)], [],
                            GAIN)


def test_files_grouped_by_exposure_and_merged_into_a_burst(tmp_path):
    small = pr.resized(BASE, 160, 120)
    paths = {"dark": [], "flat": []}
    for kind, exposure, seed, light in (("dark", 5.0, 90, None), ("dark", 30.0, 91, None),
                                        ("flat", 0.01, 92, flat_light(small))):
        profile = replace(small, exposure_s=exposure)
        for i, frame in enumerate(burst_of(profile, 3, seed, light)):
            path = tmp_path / f"{kind}-{exposure:g}-{i}.dng"
            write_dng(path, frame.pixels, frame.info)
            paths[kind].append(str(path))
    ramp, _ = simulate_burst(small, "ramp", 4, seed=1)
    burst = characterize_frames(ramp, Parameters(align_mode="off"))
    sets = characterize_sets(paths["dark"], paths["flat"], [], burst.summary["gain_e_per_dn"], burst=burst)
    assert [g["exposure_s"] for g in sets.inputs["groups"]] == [5.0, 30.0, 0.01]
    assert "dark_current" in sets.stages["ran"]
    check = next(c for c in sets.stages["checks"] if c["check"] == "dark_read_noise_vs_burst_intercept")
    assert check["agrees"]
    merged = merge_into(burst, sets)
    stages = {s["stage"] for s in merged.stages["skipped"]}
    assert "prnu" not in stages and "dark_current" not in stages  # the burst's placeholders replaced
    data = json.loads(merged.to_json())
    assert data["summary"]["dark_current_e_per_s"]["unit"] == "e-/s"
    assert "dsnu_e" in data["channels"][0] and data["inputs"]["calibration_sets"]["prnu_from"]


@pytest.mark.slow
def test_hot_pixels_and_dsnu_on_a_skewed_dark_current():
    """fullframe-base's 40 % gamma DSNU (a long right tail of ordinary pixels) with 0.05 % hot pixels:
    recall and precision ≥ 99 % (1 MP: 500 hot pixels, so ≤ 5 chance hits, P(Poisson(1) > 5) < 1e-3), and
    the DSNU, with the flagged pixels left out, is the realized pattern's."""
    wide = replace(pr.resized(BASE, 1000, 1000), dsnu_fraction=0.4)
    darks = [group_of("dark", replace(wide, exposure_s=t), 4, 100 + i) for i, t in enumerate((2.0, 20.0))]
    result = characterize_groups(darks, [], [], GAIN)
    pattern = sensor_pattern(wide, 0)
    truth = {tuple(p) for p in pattern.hot_pixels.tolist()}
    found = {(d["row"], d["column"]) for d in result.defects if d["kind"] == "hot"}
    assert len(truth) == 500
    assert len(truth & found) / len(truth) >= 0.99 and len(truth & found) / len(found) >= 0.99
    good = np.ones(pattern.dsnu.shape, bool)
    good[tuple(pattern.hot_pixels.T)] = False
    signal_e = wide.dark_current_e_per_s * 20.0 * pattern.dsnu
    for (name, figures), (r, c) in zip(result.channels.items(), ((0, 0), (0, 1), (1, 0), (1, 1))):
        plane, keep = signal_e[r::2, c::2], good[r::2, c::2]
        assert within(figures["dsnu_e"], float(np.std(plane[keep], ddof=1))), name


@pytest.mark.slow
def test_row_column_and_pixel_parts_of_dsnu_and_prnu():
    """EMVA 1288 Release 4 split on a sensor with row and column patterns in its dark current and its
    sensitivity: each part, per channel and combined, within 4 standard errors of the population value."""
    lines = replace(BASE, dsnu_row_fraction=0.02, dsnu_column_fraction=0.03, prnu_row_fraction=0.003,
                    prnu_column_fraction=0.005)
    darks = [group_of("dark", replace(lines, exposure_s=20.0), 8, 110)]
    flats = [group_of("flat", replace(lines, exposure_s=0.01), 8, 111, flat_light(lines))]
    bias = [group_of("bias", replace(lines, exposure_s=1e-4), 8, 112)]
    result = characterize_groups(darks, flats, bias, GAIN)
    signal_e = lines.dark_current_e_per_s * 20.0
    truth = {"dsnu_row_e": signal_e * 0.02, "dsnu_column_e": signal_e * 0.03, "dsnu_pixel_e": signal_e * 0.05,
             "prnu_row_percent": 0.3, "prnu_column_percent": 0.5, "prnu_pixel_percent": 1.0}
    for figures in [result.summary, *result.channels.values()]:
        for key, value in truth.items():
            assert within(figures[key], value), (key, figures[key])
        for total, parts in (("dsnu_e", ("dsnu_row_e", "dsnu_column_e", "dsnu_pixel_e")),
                             ("prnu_percent", ("prnu_row_percent", "prnu_column_percent", "prnu_pixel_percent"))):
            # the parts add up to the total variance, far inside the total's own error
            assert abs(sum(figures[k].value ** 2 for k in parts) - figures[total].value ** 2) \
                <= 2.0 * figures[total].value * figures[total].stderr, total
    assert result.summary["prnu_row_percent"].flags == ["no_highpass", "dark_exposure_differs"]
    plain = characterize_groups([], [group_of("flat", replace(BASE, exposure_s=0.01), 4, 113, flat_light(BASE))],
                                [group_of("bias", BASE, 4, 114)], GAIN).summary
    assert plain["prnu_row_percent"].flags[0] == "upper_limit"  # no row pattern: an upper limit, and a small one
    assert plain["prnu_row_percent"].value < 0.1


@pytest.mark.parametrize("with_bias", [True, False])
def test_doubling_temperature_from_one_exposure_per_temperature(with_bias):
    """One 30 s dark group at each of −10, 0, 10 °C: each temperature's dark current is its level above
    the bias (or the metadata black level) over 30 s; the sensor's pattern mean cancels in the slope."""
    small = pr.resized(BASE, 320, 240)
    darks = [group_of("dark", replace(small, temperature_c=t, exposure_s=30.0,
                                      dark_current_e_per_s=2.0 * 2.0 ** (t / 6.5)), 4, 120 + i)
             for i, t in enumerate((-10.0, 0.0, 10.0))]
    bias = [group_of("bias", replace(small, exposure_s=1e-4), 4, 125)] if with_bias else []
    result = characterize_groups(darks, [], bias, GAIN)
    assert within(result.summary["dark_current_doubling_c"], 6.5)
    assert [d["method"] for d in result.inputs["dark_current"]] == ["one_exposure"] * 3
    flag = "above_bias" if with_bias else "above_metadata_black"
    assert all(d["flags"] == [flag] for d in result.inputs["dark_current"])
    assert {s["stage"]: s["reason"] for s in result.stages["skipped"]}["dark_current"] == \
        "no dark-current slope with one exposure time"  # the summary figure still needs a slope
