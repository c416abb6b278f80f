"""FILES that mix frame types (bias, dark, flat, light — from FITS IMAGETYP or the file names) are sorted
into the burst and the calibration sets, as if given with --bias/--dark/--flat."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from astropy.io import fits
from click.testing import CliRunner
from shared import SHARED_DATA

from ptc.astro.frametypes import frame_type, header_type, name_type, sort_by_frame_type
from ptc.characterize.burst import CalibrationInputs, characterize_with_sets
from ptc.cli import main
from ptc.simulate import load_profile, simulate_burst, write_dng
from ptc.simulate import profiles as pr
from ptc.simulate.capture import Burst, dark_electrons, sensor_pattern

ZWO = SHARED_DATA / "zwo-asi120mcs-fits"


@pytest.mark.parametrize(("name", "kind"), [
    ("Bias_ASIImg_frame0001.fit", "bias"), ("Dark_ASIImg_0.1sec_frame0001.fit", "dark"),
    ("flat-0.01-2.dng", "flat"), ("Light_M_94_10.0s_IRCUT.fit", "light"), ("offsets_003.fits", "bias"),
    ("IMG_0042.CR2", None), ("darkflat_01.fit", None), ("flatdark-1.fit", None), ("Darkroom.dng", None),
])
def test_type_from_the_file_name(name, kind):
    assert name_type(f"/some/flats/{name}") == kind  # only the file's own name counts, not its folder


@pytest.mark.parametrize(("value", "kind"), [
    ("Bias Frame", "bias"), ("Dark Frame", "dark"), ("Flat Field", "flat"), ("Light", "light"),
    ("Object", "light"), ("Master Dark", "dark"), ("Dark Flat", None), ("Focus", None),
])
def test_type_from_the_header(value, kind):
    assert header_type(value) == kind


def test_header_wins_over_the_name(tmp_path):
    path = tmp_path / "dark_0001.fits"
    fits.PrimaryHDU(np.zeros((4, 4), np.uint16), fits.Header({"IMAGETYP": "Flat Field"})).writeto(path)
    assert frame_type(str(path)) == ("flat", "header")
    plain = tmp_path / "dark_0002.fits"
    fits.PrimaryHDU(np.zeros((4, 4), np.uint16)).writeto(plain)
    assert frame_type(str(plain)) == ("dark", "file name")


def test_files_of_one_type_are_left_as_given():
    assert sort_by_frame_type(["flat-1.dng", "flat-2.dng"]) is None
    assert sort_by_frame_type(["IMG_1.dng", "IMG_2.dng"]) is None
    found = sort_by_frame_type(["IMG_1.dng", "IMG_2.dng", "dark_1.dng", "dark_2.dng"])
    assert found.lights == ["IMG_1.dng", "IMG_2.dng"] and found.darks == ["dark_1.dng", "dark_2.dng"]
    assert "2 light, 2 dark" in found.describe() and "the rest as the burst" in found.describe()


def test_a_burst_and_its_darks_in_one_list(tmp_path):
    """`ptc fit IMG_*.dng dark_*.dng` gives what `ptc fit IMG_*.dng --dark dark_*.dng` gives."""
    profile = replace(pr.resized(load_profile("fullframe-base"), 160, 120), exposure_s=2.0)
    burst = []
    for i, frame in enumerate(simulate_burst(profile, "ramp", 4, seed=3)[0]):
        burst.append(str(tmp_path / f"IMG_{i:04d}.dng"))
        write_dng(burst[-1], frame.pixels, frame.info)
    pattern = sensor_pattern(profile, 3)
    darks = []
    for i, frame in enumerate(Burst(profile, "dark", 7, np.zeros((profile.height, profile.width)),
                                    dark_electrons(profile, pattern), np.ones(3))):
        darks.append(str(tmp_path / f"dark_{i:04d}.dng"))
        write_dng(darks[-1], frame.pixels, frame.info)
    together, _ = characterize_with_sets(burst + darks)
    apart, _ = characterize_with_sets(burst, sets=CalibrationInputs(darks=darks))
    assert json.loads(together.to_json())["summary"] == json.loads(apart.to_json())["summary"]
    assert "dsnu_e" in together.summary and "calibration_sets" in together.inputs
    assert "4 light, 3 dark" in together.inputs["method"]["frame_types"]


@pytest.mark.shared_data
def test_a_folder_of_mixed_calibration_frames(tmp_path):
    """The real ZWO set as one folder (biases, darks at nine exposures, flats at one level, typed only by
    their file names) was taken for an 11-level flat series (gain 0.11 ± 0.04, model_misfit); sorted,
    it is the two-level measurement `--flat/--dark/--bias` gives, and the table says how it sorted."""
    run = CliRunner().invoke(main, ["fit", str(ZWO), "-q", "--json"])
    assert run.exit_code == 0, run.output
    data = json.loads(run.output)
    explicit = CliRunner().invoke(main, ["fit", "--flat", *map(str, sorted(ZWO.glob("Flat_*"))),
                                         "--dark", *map(str, sorted(ZWO.glob("Dark_*"))),
                                         "--bias", *map(str, sorted(ZWO.glob("Bias_*"))), "-q", "--json"])
    assert explicit.exit_code == 0, explicit.output
    apart = json.loads(explicit.output)
    assert data["summary"]["gain_e_per_dn"] == apart["summary"]["gain_e_per_dn"]
    assert data["summary"]["dark_current_e_per_s"] == apart["summary"]["dark_current_e_per_s"]
    assert "two_level" in data["summary"]["gain_e_per_dn"]["flags"]
    assert data["inputs"]["method"]["frame_types"].startswith("frame types from the file names: 10 flat, 45 dark, "
                                                              "15 bias")
    table = CliRunner().invoke(main, ["fit", str(ZWO), "-q"])
    assert "frame types from the file names" in table.output
