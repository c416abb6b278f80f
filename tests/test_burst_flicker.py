"""Row-band (rolling-shutter) flicker in a burst: banding is a gain per row, not a shift, so the motion test
does not take it for motion; the burst path names it and reads the frames again with each pixel regressed
on its row's mean; flat sets remove it per row band (tests/test_twolevel.py)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from click.testing import CliRunner
from shared import SHARED_DATA

from ptc.align.shift import AlignParameters, estimate_shifts
from ptc.characterize.burst import characterize_frames
from ptc.cli import main
from ptc.core.frame import Frame
from ptc.estimate.fit import FitError
from ptc.simulate import load_profile, simulate_burst
from ptc.simulate import profiles as pr
from ptc.simulate.capture import capture, frame_info, sensor_pattern, stream_rng
from ptc.simulate.firmware import Firmware
from ptc.simulate.scene import scene_electrons

PROFILE = pr.resized(load_profile("fullframe-base"), 640, 480)


def banded_burst(n: int, seed: int, amplitude: float, period_rows: float = 64.0) -> list[Frame]:
    """A static ramp (90 % of saturation at the right) whose rows carry sinusoidal bands of relative
    amplitude ``amplitude`` and period ``period_rows``, at a random phase in each frame (a rolling shutter
    under mains light: the bands move from frame to frame like a vertical shift of stripes)."""
    shape = (PROFILE.height, PROFILE.width)
    light = scene_electrons("ramp", shape, pr.saturation_capacity_e(PROFILE), level=0.9) \
        * (1.0 + sensor_pattern(PROFILE, seed).prnu)
    y = np.arange(shape[0])[:, None]
    frames = []
    for i in range(n):
        phase = 2.0 * math.pi * stream_rng(seed, 7, i).random()
        bands = 1.0 + amplitude * np.sin(2.0 * math.pi * y / period_rows + phase)
        frames.append(Frame(frame_info(PROFILE, "ramp", i), capture(PROFILE, light * bands, stream_rng(seed, 2, i))))
    return frames


def test_bands_are_measured_as_a_gain_per_row_not_as_motion():
    frames = banded_burst(6, 0, 0.05)
    shifts = estimate_shifts(frames, AlignParameters())
    assert all(s.row_gain for s in shifts[1:])
    assert not any(s.significant(AlignParameters().shift_significance_sigma) for s in shifts[1:])
    assert max(max(abs(s.dy), abs(s.dx)) for s in shifts) < 0.1


@pytest.mark.parametrize("seed, amplitude", [(1, 0.05), (2, 0.12)])
def test_a_banded_burst_gives_the_gain_within_2_percent_and_names_the_bands(seed, amplitude):
    """Regressed on its rows' means, read again (issue 12: "gain within 2 %, the banding named"); measured
    over seeds 0–7 at 5 %: gain within 0.17 %, |z| ≤ 2.3 (tests/test_burst_flicker.py)."""
    result = characterize_frames(banded_burst(12, seed, amplitude))
    gain = result.summary["gain_e_per_dn"]
    assert abs(gain.value / PROFILE.gain_e_per_dn - 1) < 0.02 and abs(gain.value - PROFILE.gain_e_per_dn) < 4 * gain.stderr
    assert "row_flicker" in gain.flags and "aligned_burst" not in gain.flags
    assert result.inputs["row_flicker"]["detected"] and result.inputs["row_flicker"]["corrected"]
    assert "row_band_regression" in result.stages["ran"]
    read = result.summary["read_noise_e"]
    assert abs(read.value / PROFILE.read_noise_e - 1) < 0.05


def test_a_banded_burst_that_cannot_be_read_twice_is_refused_naming_the_bands():
    with pytest.raises(FitError) as err:
        characterize_frames(iter(banded_burst(12, 1, 0.05)))
    text = str(err.value)
    assert "row bands" in text and "rolling-shutter flicker" in text and "scene moved" not in text


@pytest.mark.parametrize("firmware", [Firmware(), Firmware(row_noise_e=2.0)], ids=["clean", "row-noise"])
def test_neither_pixel_noise_nor_row_noise_nor_drift_is_taken_for_bands(firmware):
    frames, truth = simulate_burst(PROFILE, "ramp", n_frames=12, seed=3, drift=0.01, firmware=firmware)
    result = characterize_frames(frames)
    record = result.inputs["row_flicker"]
    assert not record["detected"] and all(abs(s["z"]) < 5 for s in record["steps"])
    assert "row_flicker" not in result.summary["gain_e_per_dn"].flags
    gain = result.summary["gain_e_per_dn"]
    assert abs(gain.value - truth.gain_e_per_dn) < 4 * gain.stderr


ZWO = SHARED_DATA / "zwo-asi120mcs-fits"


@pytest.mark.shared_data
def test_zwo_flats_as_a_burst_name_the_flicker_never_motion():
    """The banded ZWO ASI120MC-S flats were read as 14.8 px motion and refused as moved."""
    flats = sorted(str(p) for p in ZWO.glob("Flat_*.fit"))
    run = CliRunner().invoke(main, ["fit", *flats, "-q"])
    assert run.exit_code == 2, run.output
    assert "rolling-shutter flicker" in run.output and "scene moved" not in run.output
    run = CliRunner().invoke(main, ["fit", *flats, "--bias", *sorted(str(p) for p in ZWO.glob("Bias_*.fit")),
                                    "--dark", *sorted(str(p) for p in ZWO.glob("Dark_*10sec_*.fit")), "-q", "--json"])
    assert run.exit_code == 0, run.output
    data = json.loads(run.output)
    gain = data["summary"]["gain_e_per_dn"]
    assert abs(gain["value"] - 0.2367) < 3 * gain["stderr"] and "row_flicker" in gain["flags"]
    assert "rolling-shutter flicker" in data["inputs"]["method"]["burst"] \
        and "scene moved" not in data["inputs"]["method"]["burst"]


def test_the_table_names_the_bands_and_their_removal(tmp_path):
    from ptc.simulate import write_dng

    paths = []
    for i, frame in enumerate(banded_burst(8, 4, 0.05)):
        paths.append(str(tmp_path / f"banded-{i:02d}.dng"))
        write_dng(paths[-1], frame.pixels, frame.info)
    run = CliRunner().invoke(main, ["fit", *paths, "-q"])
    assert run.exit_code == 0, run.output
    assert "row_flicker: row bands varying from frame to frame" in run.output
    assert "removed per row band before the variance" in run.output and "scene moved" not in run.output
