"""Nonlinearity-aware gain for series (ptc.estimate.linearity): a simulated EMVA-style series with known
photon counts, K = 0.100 DN/e- (10 e-/DN) and a small cubic compression near saturation."""

from __future__ import annotations

import numpy as np
import pytest

from ptc.characterize.series import SeriesParameters, SeriesStep, characterize_steps

GAIN_E_PER_DN = 10.0
QE = 0.5
READ_NOISE_E = 20.0
BLACK_DN = 64.0
WHITE_DN = 4095.0
FULL_WELL_E = 36000.0  # 3600 DN: the well fills before the 12-bit ADC clips
SHAPE = (192, 192)
FRAMES = 2


def compressed(s_dn: np.ndarray, strength: float) -> np.ndarray:
    """The simulated response: s·(1 − strength·(s/s_full)²), s the linear signal (DN), a cubic compression
    of ``strength`` (relative) at the full well."""
    return s_dn * (1.0 - strength * (s_dn / (FULL_WELL_E / GAIN_E_PER_DN)) ** 2)


def frames_of(photons: float, seed: int, strength: float, prnu: np.ndarray):
    def frames():
        rng = np.random.default_rng(seed)
        for _ in range(FRAMES):
            electrons = np.minimum(rng.poisson(photons * QE * (1.0 + prnu)), FULL_WELL_E).astype(np.float64)
            electrons += rng.normal(0.0, READ_NOISE_E, SHAPE)
            dn = compressed(electrons / GAIN_E_PER_DN, strength) + BLACK_DN
            yield np.clip(np.floor(dn + 0.5), 0, WHITE_DN).astype(np.uint16)
    return frames


def series(strength: float, seed: int, n_levels: int = 24):
    prnu = 0.005 * np.random.default_rng(1000 + seed).standard_normal(SHAPE)
    top = 1.15 * FULL_WELL_E / QE
    steps = [SeriesStep("dark", 1e-3, 0.0, "dark", frames_of(0.0, seed, strength, prnu))]
    for i, photons in enumerate(np.linspace(0.02, 1.0, n_levels) * top):
        steps.append(SeriesStep("bright", 1e-3, float(photons), f"level {i}",
                                frames_of(float(photons), 10 * seed + i + 1, strength, prnu)))
    return characterize_steps(steps, WHITE_DN, SeriesParameters())


@pytest.mark.parametrize("seed", [1, 2])
def test_cubic_compression_gain_within_half_a_percent_and_honest(seed):
    result = series(0.03, seed)
    gain = result.summary["gain_e_per_dn"]
    assert abs(gain.value / GAIN_E_PER_DN - 1) < 0.005, gain
    assert abs(gain.value - GAIN_E_PER_DN) <= 3 * gain.stderr, gain
    assert "linearized" in gain.flags and result.inputs["response"]["applied"]


def test_without_the_linearization_the_same_set_is_biased():
    """The uncorrected analysis of the same set (today's) is off by more than 1 % — what the test above fixes."""
    from dataclasses import replace

    from ptc.estimate.linearity import ResponseParameters

    prnu = 0.005 * np.random.default_rng(1001).standard_normal(SHAPE)
    top = 1.15 * FULL_WELL_E / QE
    steps = [SeriesStep("dark", 1e-3, 0.0, "dark", frames_of(0.0, 1, 0.03, prnu))]
    steps += [SeriesStep("bright", 1e-3, float(p), f"level {i}", frames_of(float(p), 11 + i, 0.03, prnu))
              for i, p in enumerate(np.linspace(0.02, 1.0, 24) * top)]
    params = replace(SeriesParameters(), response=ResponseParameters(enabled=False))
    gain = characterize_steps(steps, WHITE_DN, params).summary["gain_e_per_dn"]
    assert abs(gain.value / GAIN_E_PER_DN - 1) > 0.01 and "linearized" not in gain.flags


def test_a_linear_sensor_is_left_alone():
    result = series(0.0, 3)
    gain = result.summary["gain_e_per_dn"]
    assert not result.inputs["response"]["applied"] and "linearized" not in gain.flags
    assert abs(gain.value - GAIN_E_PER_DN) <= 4 * gain.stderr


def test_a_zero_light_step_at_exposure_zero_is_a_level_and_photons_still_count():
    """A real 8-bit CMOS set starts with a zero-light step (exposure 0, 0 photons): it is a level near zero
    signal, and the photon counts of the other steps still give the response, QE and saturation."""
    prnu = 0.005 * np.random.default_rng(5).standard_normal(SHAPE)
    top = 1.15 * FULL_WELL_E / QE
    steps = [SeriesStep("dark", 0.0, 0.0, "dark 0", frames_of(0.0, 1, 0.0, prnu)),
             SeriesStep("dark", 1e-3, 0.0, "dark", frames_of(0.0, 2, 0.0, prnu)),
             SeriesStep("bright", 0.0, 0.0, "zero-light step", frames_of(0.0, 3, 0.0, prnu))]
    steps += [SeriesStep("bright", 1e-3, float(p), f"level {i}", frames_of(float(p), 11 + i, 0.0, prnu))
              for i, p in enumerate(np.linspace(0.02, 1.0, 20) * top)]
    result = characterize_steps(steps, WHITE_DN, SeriesParameters())
    assert result.inputs["levels"][0]["label"] == "zero-light step"
    qe, gain = result.summary["quantum_efficiency"], result.summary["gain_e_per_dn"]
    assert abs(qe.value - QE) <= 4 * qe.stderr and abs(gain.value - GAIN_E_PER_DN) <= 4 * gain.stderr
    assert "response" in result.inputs and not result.inputs["response"]["applied"]
