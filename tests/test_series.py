"""Flat/dark series (EMVA 1288): truth recovery on simulated series, and the saturation pick."""

import math
from dataclasses import replace

import numpy as np
import pytest

from ptc.characterize.series import (
    SeriesParameters,
    SeriesStep,
    characterize_steps,
    last_local_maximum,
    linearity_error,
    nonuniformity,
    saturation_index,
    step_statistics,
)
from ptc.core.errors import InputError
from ptc.core.results import Estimate
from ptc.simulate import load_profile, simulate_burst
from ptc.simulate.capture import dark_electrons, sensor_pattern
from ptc.simulate.peak import variance_peak_e

#: Well-filling levels (fractions of the saturation capacity) and post-saturation levels.
LEVELS = (0.05, 0.15, 0.25, 0.35, 0.45, 0.55, 0.65, 0.75, 0.85, 0.95, 1.05, 1.15, 1.25)
FRAMES, STACK_FRAMES, STACK_LEVEL = 4, 16, 0.45


def _profile():
    """A 12-bit mono sensor whose well (7000 e-) fills before the ADC clips, with dark signal and DSNU."""
    return replace(load_profile("astro-cooled"), width=128, height=128, bits=12, white_level_dn=4095,
                   black_level_dn=((100,),), gain_e_per_dn=2.0, read_noise_e=5.0, full_well_e=7000.0,
                   exposure_s=1.0, dark_current_e_per_s=30.0, dsnu_fraction=0.3, prnu_fraction=0.01,
                   hot_pixel_fraction=0.0)


def _frames(profile, scene, start, count, **level):
    """Frames ``start … start+count−1`` of one sensor (seed 7): same fixed pattern, independent noise."""
    burst, _ = simulate_burst(profile, scene=scene, n_frames=start + count, seed=7, **level)
    return lambda: (burst[i].pixels for i in range(start, start + count))


@pytest.fixture(scope="module")
def simulated():
    profile = _profile()
    _, truth = simulate_burst(profile, scene="dark", n_frames=1, seed=7)
    steps = [SeriesStep("dark", 1.0, 0.0, "dark", _frames(profile, "dark", 0, STACK_FRAMES))]
    start = STACK_FRAMES
    for level in LEVELS:
        count = STACK_FRAMES if level == STACK_LEVEL else FRAMES
        steps.append(SeriesStep("bright", 1.0, level * truth.saturation_capacity_e, f"level {level}",
                                _frames(profile, "flat", start, count, level=level)))
        start += count
    return characterize_steps(steps, float(profile.white_level_dn)), truth


def _z(result, key, expected):
    e = result.summary[key]
    return (e.value - expected) / e.stderr


def test_gain_and_read_noise_recovered_within_4_sigma(simulated):
    result, truth = simulated
    dark_noise_e = math.sqrt(truth.read_noise_e ** 2 + truth.dark_signal_e)  # read + dark shot noise
    assert abs(_z(result, "gain_e_per_dn", truth.gain_e_per_dn)) < 4
    assert abs(_z(result, "read_noise_e", dark_noise_e)) < 4
    assert abs(_z(result, "dark_noise_e", dark_noise_e)) < 4
    assert result.stages["checks"][0]["agrees"]


def test_nonuniformity_recovered_within_4_sigma(simulated):
    result, truth = simulated
    assert abs(_z(result, "prnu_percent", 100.0 * truth.prnu_fraction)) < 4
    assert abs(_z(result, "dsnu_e", truth.dsnu_fraction * truth.dark_signal_e)) < 4
    assert result.inputs["nonuniformity_stacks"] == {"flat": f"level {STACK_LEVEL}", "dark": "dark"}


def test_saturation_quantum_efficiency_and_linearity(simulated):
    result, truth = simulated
    assert result.inputs["saturation_level"]["label"] == "level 0.95"
    # EMVA's saturation capacity is the mean signal where the variance peaks (this sensor's, exact:
    # ptc/simulate/peak.py), below the clip point truth.saturation_capacity_e
    profile, pattern = _profile(), sensor_pattern(_profile(), 7)
    _, peak = variance_peak_e(1.0 + pattern.prnu, dark_electrons(profile, pattern), profile.full_well_e)
    assert abs(_z(result, "saturation_capacity_e", peak)) < 4
    assert "variance_peak_model" in result.summary["saturation_capacity_e"].flags
    assert abs(_z(result, "quantum_efficiency", 1.0)) < 4  # photons were given as electrons: η = 1
    assert result.summary["linearity_error_percent"].value < 0.2
    assert result.summary["dark_current_e_per_s"].flags == ["not_measured"]  # one exposure only
    assert result.to_json()  # JSON-safe (no NaN)



def test_saturation_pick_ignores_variance_creeping_up_after_the_collapse():
    mean = np.linspace(50.0, 5000.0, 60)
    variance = 0.25 * mean + 9.0
    saturated = mean > 4000.0
    variance[saturated] = 20.0 + 3.0 * np.arange(saturated.sum())  # smear/blooming: creeps up again
    true_index = int(np.nonzero(~saturated)[0][-1])
    index, collapsed = saturation_index(variance)
    assert (index, collapsed) == (true_index, True)
    reference = last_local_maximum(variance)
    assert mean[reference] / mean[true_index] - 1 > 0.19  # the last local maximum lands past saturation


def test_saturation_not_reached_is_a_lower_limit():
    variance = np.linspace(10.0, 1000.0, 20)
    assert saturation_index(variance) == (19, False)


def test_linearity_error_of_a_straight_line_is_zero_and_of_a_kink_is_half_its_spread():
    x = np.linspace(1000.0, 20000.0, 20)
    assert linearity_error(x, 0.1 * x + 3.0, np.full(20, 1e-4))[0] == pytest.approx(0.0, abs=1e-9)
    value, se, deviation = linearity_error(x, 0.1 * x * (1 + 0.01 * (x > 10000)), np.full(20, 1e-4))
    assert value == pytest.approx(0.5 * (deviation.max() - deviation.min()))
    assert 0 < se < 0.01  # 100·σ(signal)/signal of the two extreme points, combined


def test_step_statistics_removes_frame_mean_drift_and_fixed_pattern():
    rng = np.random.default_rng(1)
    pattern = rng.normal(0.0, 30.0, (64, 64))
    frames = [np.rint(1000 + pattern + offset + rng.normal(0.0, 4.0, (64, 64))).astype(np.uint16)
              for offset in (0.0, 25.0, -10.0, 40.0)]
    stats = step_statistics(frames)
    assert stats.variance_dn2 == pytest.approx(16.0 + 1.0 / 12.0, rel=0.05)
    assert stats.drift_variance_dn2 == pytest.approx(np.var([0.0, 25.0, -10.0, 40.0], ddof=1), rel=0.05)


def test_one_frame_per_step_is_refused():
    with pytest.raises(InputError, match="at least 2 frames"):
        step_statistics([np.zeros((4, 4), np.uint16)])


def test_series_without_darks_is_refused():
    step = SeriesStep("bright", 1.0, 100.0, "b", lambda: [np.zeros((4, 4), np.uint16)] * 2)
    with pytest.raises(InputError, match="no dark"):
        characterize_steps([step] * 3, 4095.0, SeriesParameters())


def test_row_column_and_pixel_parts_of_the_stacks():
    """EMVA 1288 Release 4 split of the averaged dark (DSNU) and flat (PRNU, the flat's parts less the
    dark's) on a sensor with row and column patterns: each part within 4 standard errors of the truth."""
    profile = replace(_profile(), width=256, height=256, dsnu_row_fraction=0.1, dsnu_column_fraction=0.15,
                      prnu_row_fraction=0.003, prnu_column_fraction=0.005)
    dark = step_statistics(_frames(profile, "dark", 0, STACK_FRAMES)(), keep_images=True)
    flat = step_statistics(_frames(profile, "flat", STACK_FRAMES, STACK_FRAMES, level=STACK_LEVEL)(), keep_images=True)
    figures = nonuniformity(flat, dark, Estimate(profile.gain_e_per_dn, 1e-4, "e-/DN"), SeriesParameters())
    dark_e = profile.dark_current_e_per_s * profile.exposure_s
    truth = {"dsnu_row_e": 0.1 * dark_e, "dsnu_column_e": 0.15 * dark_e, "dsnu_pixel_e": 0.3 * dark_e,
             "prnu_row_percent": 0.3, "prnu_column_percent": 0.5, "prnu_pixel_percent": 1.0}
    for key, value in truth.items():
        e = figures[key]
        assert abs(e.value - value) <= 4 * e.stderr and not e.flags, (key, e)
