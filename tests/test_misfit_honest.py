"""Honest uncertainty under misfit (issue 12): on every simulated case of the test suite where the noise model
does not fit (``model_misfit``), each figure with a known truth is within 3 of its standard errors of the
truth, or withheld with the reason (ptc.estimate.misfit). Clean fits keep their statistical errors."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from ptc.characterize.burst import Parameters, characterize_frames
from ptc.characterize.series import SeriesParameters, SeriesStep, characterize_steps
from ptc.core.frame import Frame
from ptc.estimate.fit import FitParameters, combine_fits, derived_estimates
from ptc.estimate.linearity import ResponseParameters
from ptc.simulate import load_profile, simulate_burst
from ptc.simulate.firmware import Firmware
from ptc.simulate.motion import handheld_burst
from ptc.simulate.profiles import resized

STATIC = Parameters(align_mode="off")


def burst_truth(truth) -> dict[str, float]:
    """The figures a burst should give: file gain, read noise (with the dark signal's shot noise), the noise
    floor (the ADC's rounding at the native gain), the clip point in e- of the file, DR and SNR at 18 %."""
    k = truth.file_gain_e_per_dn or truth.gain_e_per_dn
    read = math.sqrt(truth.read_noise_e ** 2 + truth.dark_signal_e)
    floor = math.sqrt(read ** 2 + truth.gain_e_per_dn ** 2 / 12.0)
    full = min(truth.saturation_capacity_e, (truth.white_level_dn - float(np.mean(truth.black_level_dn))) * k)
    s = 0.18 * full
    return {"gain_e_per_dn": k, "read_noise_e": read, "read_noise_dn": read / k, "noise_floor_e": floor,
            "full_well_e": full, "dynamic_range_stops": math.log2(full / floor),
            "snr_18pct_db": 20.0 * math.log10(s / math.sqrt(s + floor ** 2))}


def simulated(name="fullframe-base", firmware=Firmware(), n_frames=8, size=(640, 480), seed=1, drift=0.0,
              params=STATIC, uint8=False, scene_level=None, **changes):
    profile = replace(resized(load_profile(name), *size), **changes)
    level = {} if scene_level is None else {"level": scene_level}
    burst, truth = simulate_burst(profile, "ramp", n_frames, seed, drift=drift, firmware=firmware, **level)
    frames = [burst[i] for i in range(n_frames)]
    if uint8:
        frames = [Frame(f.info, f.pixels.astype(np.uint8)) for f in frames]
    return characterize_frames(frames, params), burst_truth(truth)


def handheld(seed, max_shift, object_fraction, scene=None, align=True):
    kwargs = {"scene": scene} if scene else {}
    burst, truth = handheld_burst(load_profile("fullframe-base"), n_frames=16, seed=seed, max_shift=max_shift,
                                  object_fraction=object_fraction, **kwargs)
    params = Parameters() if align else Parameters(align_mode="off")
    return characterize_frames([burst[i] for i in range(16)], params), burst_truth(truth.sensor)


def unlinearized_series():
    """tests/test_linearity.py's set with the response correction off: K = 10 e-/DN, 20 e- read noise, 3 %
    cubic compression at the full well."""
    import test_linearity as tl

    prnu = 0.005 * np.random.default_rng(1001).standard_normal(tl.SHAPE)
    top = 1.15 * tl.FULL_WELL_E / tl.QE
    steps = [SeriesStep("dark", 1e-3, 0.0, "dark", tl.frames_of(0.0, 1, 0.03, prnu))]
    steps += [SeriesStep("bright", 1e-3, float(p), f"level {i}", tl.frames_of(float(p), 11 + i, 0.03, prnu))
              for i, p in enumerate(np.linspace(0.02, 1.0, 24) * top)]
    params = replace(SeriesParameters(), response=ResponseParameters(enabled=False))
    truth = {"gain_e_per_dn": tl.GAIN_E_PER_DN, "read_noise_e": tl.READ_NOISE_E, "dark_noise_e": tl.READ_NOISE_E}
    return characterize_steps(steps, tl.WHITE_DN, params), truth


#: Every simulated case of the suite where the fit raises model_misfit (found by logging each result's flags
#: over the whole suite), and the test that makes it.
CASES = {
    "lossy-fullframe": lambda: simulated(firmware=Firmware(lossy=True)),  # test_camera_raws
    "lossy-phone": lambda: simulated("phone-base", Firmware(lossy=True), seed=2),
    "digital-gain-2.5": lambda: simulated(firmware=Firmware(digital_gain=2.5)),
    "drift-1-percent-64-frames": lambda: simulated(size=(128, 96), n_frames=64, seed=3, drift=0.01),
    "8-bit-6e": lambda: simulated("phone-base", size=(256, 192), seed=0, params=Parameters(), uint8=True, bits=8,
                                  white_level_dn=255, black_level_dn=16, gain_e_per_dn=20.0, read_noise_e=6.0,
                                  full_well_e=9000),  # test_extremes
    "8-bit-40e-per-dn": lambda: simulated("phone-base", size=(320, 240), params=Parameters(), bits=8,
                                          white_level_dn=255, black_level_dn=((16, 16), (16, 16)),
                                          gain_e_per_dn=40.0, read_noise_e=6.0),  # test_pipeline
    "drift-0.5-percent": lambda: simulated(n_frames=12, seed=0, drift=0.005, params=Parameters()),  # test_pipeline
    "drift-0.5-percent-uncorrected": lambda: simulated(n_frames=12, seed=0, drift=0.005,
                                                       params=Parameters(correct_drift=False)),
    "handheld-chart": lambda: handheld(3, 8.0, 0.05, "chart"),  # test_shift_uncertainty, test_handheld
    "handheld-smooth": lambda: handheld(7, 6.0, 0.0, "smooth"),
    "handheld-unaligned": lambda: handheld(3, 8.0, 0.05, align=False),  # test_handheld (naive)
    "series-not-linearized": unlinearized_series,  # test_linearity
}

def test_an_ideal_burst_the_normal_approximation_called_a_misfit_is_clean_and_within_3_sigma():
    """A 6-frame 128 × 96 phone burst of test_properties: its χ² lay beyond 1 + 3·√(2/dof) (a 0.8 % tail at
    14 degrees of freedom, the criterion before) but not 3 σ into the χ² tail, so it is no longer flagged;
    its figures are within 3 of their (unscaled) standard errors of the truth."""
    result, truth = simulated("phone-base", n_frames=6, size=(128, 96), params=Parameters())
    assert not any("model_misfit" in e.flags for e in result.summary.values()) and "misfit" not in result.inputs
    for key, true in truth.items():
        if key in result.summary and math.isfinite(result.summary[key].value):
            e = result.summary[key]
            assert abs(e.value - true) <= 3 * e.stderr, f"{key}: {e.value:.5g} ± {e.stderr:.2g}, truth {true:.5g}"


def checked(case: str):
    result, truth = CASES[case]()
    assert any("model_misfit" in e.flags for e in result.summary.values()), "the case no longer misfits"
    misfit = result.inputs["misfit"]
    out = []
    for key, true in truth.items():
        if key not in result.summary:
            continue
        e = result.summary[key]
        if "withheld_model_misfit" in e.flags:
            assert math.isnan(e.value) and key in misfit["withheld"] and misfit["reasons"][key], key
            continue
        out.append((key, e.value, e.stderr, true))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_under_misfit_every_figure_within_3_sigma_or_withheld_with_the_reason(case):
    for key, value, stderr, true in checked(case):
        assert abs(value - true) <= 3 * stderr, f"{case} {key}: {value:.5g} ± {stderr:.2g}, truth {true:.5g}"


def test_a_scene_that_never_clips_gives_no_full_well_under_misfit_and_a_lower_limit_flag_without():
    """The aligned smooth handheld burst never reaches the clip (highest pixel mean 13 904 DN above black, the
    clip 15 333 DN): under misfit its full well (81 240 e- for 92 000, −8.8 σ before) is withheld with the
    reason; a clean ramp below the clip is flagged ``clip_not_reached``, a ramp that clips is not."""
    result, _ = CASES["handheld-smooth"]()
    full = result.summary["full_well_e"]
    assert math.isnan(full.value) and "clip_not_reached" in full.flags
    assert "never show the clip" in result.inputs["misfit"]["reasons"]["full_well_e"]
    dim, _ = simulated(size=(320, 240), scene_level=0.5)
    assert "clip_not_reached" in dim.summary["full_well_e"].flags and "misfit" not in dim.inputs
    clipped, truth = simulated(size=(320, 240))
    assert "clip_not_reached" not in clipped.summary["full_well_e"].flags
    assert abs(clipped.summary["full_well_e"].value / truth["full_well_e"] - 1) < 0.01


def test_a_clean_fit_keeps_its_statistical_errors():
    """No misfit: no range spread, nothing withheld, the errors those of the fit (combined over channels)."""
    result, truth = simulated(size=(320, 240))
    assert "misfit" not in result.inputs
    theta, cov, flags = combine_fits([c.fit for c in result.channels], FitParameters().misfit_sigma)
    clip = float(np.mean([c.clip_level_dn - c.black_level_dn for c in result.channels]))
    white = truth["full_well_e"] / truth["gain_e_per_dn"]
    plain = derived_estimates(theta, cov, clip, white, FitParameters(), flags)
    for key in ("gain_e_per_dn", "read_noise_dn", "full_well_e"):
        e = result.summary[key]
        assert "misfit_range_spread" not in e.flags and "model_misfit" not in e.flags
        assert e.stderr == pytest.approx(plain[key].stderr, rel=1e-9), key


def test_a_series_whose_gain_is_withheld_withholds_every_figure_built_on_it_with_the_reason():
    """The unlinearized series with a withhold fraction no model error passes: the gain is withheld, and so is
    every figure in e- or built on K (saturation capacity, dark noise, DSNU, η …), each with its reason; the
    result stays JSON and the table prints n/a."""
    import test_linearity as tl

    from ptc.report.text import full_report

    prnu = 0.005 * np.random.default_rng(1001).standard_normal(tl.SHAPE)
    top = 1.15 * tl.FULL_WELL_E / tl.QE
    steps = [SeriesStep("dark", 1e-3, 0.0, "dark", tl.frames_of(0.0, 1, 0.03, prnu))]
    steps += [SeriesStep("bright", 1e-3, float(p), f"level {i}", tl.frames_of(float(p), 11 + i, 0.03, prnu))
              for i, p in enumerate(np.linspace(0.02, 1.0, 24) * top)]
    params = replace(SeriesParameters(), response=ResponseParameters(enabled=False), misfit_withhold_fraction=1e-4)
    result = characterize_steps(steps, tl.WHITE_DN, params)
    reasons = result.inputs["misfit"]["reasons"]
    for key in ("gain_e_per_dn", "read_noise_e", "full_well_e", "saturation_capacity_e", "dark_noise_e", "dsnu_e",
                "quantum_efficiency"):
        e = result.summary[key]
        assert math.isnan(e.value) and "withheld_model_misfit" in e.flags and reasons[key], key
    assert reasons["saturation_capacity_e"] == "built on gain_e_per_dn, withheld"
    assert math.isfinite(result.summary["prnu_percent"].value)  # relative: not built on K
    assert result.to_json() and "n/a" in full_report(result)
