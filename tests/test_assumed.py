"""Everything a result assumed about the exposure time is in it and on screen: which keyword or field gave
it (a FITS ``EXPTIME = '6,4E-05'`` passed over for EXPOINUS) and its unit (s, µs from the keyword, ns/µs of
an EMVA descriptor by plausibility), one line each, for every result kind (burst, sets, series)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from astropy.io import fits
from click.testing import CliRunner
from shared import SHARED_DATA
from test_fileseries import flat_pair_series

from ptc.characterize.assumed import fits_lines
from ptc.cli import main
from ptc.simulate import load_profile, simulate_burst, write_dng
from ptc.simulate import profiles as pr
from ptc.simulate.capture import frame_info

PROFILE = pr.resized(load_profile("fullframe-base"), 320, 240)


def fit(*args):
    """``ptc fit … --json`` and the table (``-q``) of the same run."""
    data = CliRunner().invoke(main, ["fit", *map(str, args), "-q", "--json"])
    assert data.exit_code == 0, data.output
    table = CliRunner().invoke(main, ["fit", *map(str, args), "-q"])
    assert table.exit_code == 0, table.output
    return json.loads(data.output), table.output


def dng_burst(folder, profile, n=6, seed=0, scene="ramp", **kwargs):
    frames, _ = simulate_burst(profile, scene, n_frames=n, seed=seed, **kwargs)
    paths = []
    for i, frame in enumerate(frames):
        path = folder / f"{scene}-{profile.exposure_s:g}-{seed}-{i:02d}.dng"
        write_dng(path, frame.pixels, frame_info(profile, scene, i))
        paths.append(path)
    return paths


def comma_fits_burst(folder, n=6):
    """A ramp burst as ZWO's ASIImg writes FITS: ``EXPTIME = 6,4E-05`` (a decimal comma, not FITS) beside
    EXPOINUS in µs."""
    frames, _ = simulate_burst(PROFILE, "ramp", n_frames=n, seed=1)
    paths = []
    for i, frame in enumerate(frames):
        hdu = fits.PrimaryHDU(frame.pixels.astype(np.uint16))
        hdu.header.update(EXPTIME=1.0, EXPOINUS=5000, BAYERPAT=PROFILE.cfa_pattern,
                          BLKLEVEL=float(np.mean(PROFILE.black_level_dn)))
        path = folder / f"light-{i:02d}.fits"
        hdu.writeto(path)
        data = bytearray(path.read_bytes())
        at = bytes(data[:2880]).index(b"EXPTIME = ")
        data[at:at + 80] = f"{'EXPTIME':<8}= {'6,4E-05':>20} / as the camera wrote it".ljust(80).encode()
        path.write_bytes(bytes(data))
        paths.append(path)
    return paths


def test_a_fits_burst_says_which_exposure_keyword_and_unit_it_used(tmp_path):
    data, table = fit(*comma_fits_burst(tmp_path))
    assumed = data["inputs"]["assumptions"]
    assert "exposure time from FITS EXPOINUS, not EXPTIME (written with a decimal comma: not valid FITS)" in assumed
    assert "exposure unit µs (EXPOINUS is in µs)" in assumed
    assert data["inputs"]["exposure_s"] == pytest.approx(5e-3)
    assert "assumed: exposure time from FITS EXPOINUS" in table and "assumed: exposure unit µs" in table


def test_a_raw_burst_names_its_exposure_field_and_unit(tmp_path):
    data, table = fit(*dng_burst(tmp_path, PROFILE))
    assumed = data["inputs"]["assumptions"]
    assert any(a.startswith("exposure time from the raw file's metadata") for a in assumed)
    assert any(a.startswith("exposure unit s (EXIF") for a in assumed)
    assert "assumed: exposure unit s" in table


def test_sets_and_raw_series_carry_the_exposure_lines(tmp_path):
    flats = dng_burst(tmp_path, replace(PROFILE, exposure_s=0.01), n=4, scene="flat")
    bias = dng_burst(tmp_path, replace(PROFILE, exposure_s=1e-4), n=4, scene="dark")
    data, table = fit("--flat", *flats, "--bias", *bias)
    assert data["inputs"]["format"] == "calibration_sets"
    assert sum(a.startswith("exposure unit s") for a in data["inputs"]["assumptions"]) == 1  # one line per kind
    assert "assumed: exposure time from the raw file's metadata" in table
    (tmp_path / "series").mkdir()
    data, table = fit(*flat_pair_series(tmp_path / "series"))
    assert data["inputs"]["format"] == "raw_series"
    assert any(a.startswith("exposure unit s") for a in data["inputs"]["assumptions"])
    assert "assumed: exposure unit s" in table


@pytest.mark.shared_data
def test_an_emva_descriptor_says_the_unit_it_assumed_and_why():
    data, table = fit(SHARED_DATA / "emva1288-ref001-ccd12" / "EMVA1288_Data.txt")
    unit = next(a for a in data["inputs"]["assumptions"] if a.startswith("exposure unit"))
    assert unit.startswith("exposure unit ns for the descriptor's exposure column: EMVA 1288 reference unit")
    assert "assumed: exposure unit ns" in table


def test_the_fits_lines_cover_every_case_of_the_reader():
    assert fits_lines(["exposure 2 s from EXPTIME (s)"]) == [
        "exposure time from FITS EXPTIME", "exposure unit s (EXPTIME, as the FITS standard defines it)"]
    assert fits_lines(["exposure 0.002 s from EXPOINMS (ms)"])[1] == "exposure unit ms (EXPOINMS is in ms)"
    only_comma = fits_lines(["exposure 2.5 s from EXPTIME = 2,5 read with a decimal comma (not FITS; no other "
                             "exposure keyword)"])
    assert only_comma[0].startswith("exposure time from FITS EXPTIME read with a decimal comma")
