"""``ptc info``: one block (or JSON object) per good file, one error line per bad file, exit 2 if any."""

from __future__ import annotations

import json

import numpy as np
import pytest
from astropy.io import fits
from click.testing import CliRunner

from ptc.cli import main
from ptc.cli.info import black_by_channel, command
from ptc.ingest import read_info


@pytest.fixture()
def fits_frame(tmp_path):
    """A small GRBG uint16 FITS frame with a full set of header settings."""
    hdu = fits.PrimaryHDU(np.full((4, 6), 1000, dtype=np.uint16))
    hdu.header.update(EXPTIME=2.0, GAIN=120, BAYERPAT="GRBG", BLKLEVEL=256, INSTRUME="ZWO ASI294MC")
    hdu.header["CCD-TEMP"] = -5.0
    hdu.header["DATE-OBS"] = "2024-05-01T10:00:00"
    path = tmp_path / "frame.fits"
    hdu.writeto(path)
    return path


def run(*args):
    """Invoke ``ptc info`` through the root group, as a user would."""
    return CliRunner().invoke(main, ["info", *map(str, args)])


def test_text_block_shows_every_setting(fits_frame):
    result = run(fits_frame)
    assert result.exit_code == 0, result.output
    for expected in ("6 × 4 px", "GRBG", "R 256, Gr 256, Gb 256, B 256 DN", "65535 DN", "2 s", "-5 °C",
                     "ZWO ASI294MC", "2024-05-01T10:00:00", "gain setting  120"):
        assert expected in result.stdout


def test_json_is_a_list_of_frameinfo_objects(fits_frame):
    result = run("--json", fits_frame, fits_frame)
    assert result.exit_code == 0
    objects = json.loads(result.stdout)
    assert len(objects) == 2
    assert objects[0]["cfa_pattern"] == "GRBG" and objects[0]["black_level_dn"] == [[256, 256], [256, 256]]
    assert objects[0]["exposure_s"] == 2.0 and objects[0]["temperature_c"] == -5.0


def test_bad_files_reported_one_per_line_and_exit_2(fits_frame, tmp_path):
    empty = tmp_path / "empty.cr2"
    empty.write_bytes(b"")
    result = run(tmp_path / "missing.nef", fits_frame, empty)
    assert result.exit_code == 2
    errors = result.stderr.strip().splitlines()
    assert errors == [f"ptc: error: {tmp_path / 'missing.nef'}: no such file",
                      f"ptc: error: {empty}: empty file (0 bytes)"]
    assert str(fits_frame) in result.stdout  # the good file is still described


def test_overrides_reach_the_output(fits_frame):
    result = CliRunner().invoke(command, ["--json", "--black", "10", "--white", "4000", "--pattern", "mono",
                                          "--exposure", "0.5", str(fits_frame)])
    assert result.exit_code == 0, result.output
    (info,) = json.loads(result.stdout)
    assert info["black_level_dn"] == [[10.0]] and info["white_level_dn"] == 4000
    assert info["cfa_pattern"] == "mono" and info["exposure_s"] == 0.5
    assert sum("override" in note for note in info["notes"]) == 4


def test_unknown_clip_level_is_json_null(tmp_path):
    path = tmp_path / "float.fits"
    fits.PrimaryHDU(np.zeros((4, 6), dtype=np.float32)).writeto(path)
    (info,) = json.loads(run("--json", path).stdout)
    assert info["white_level_dn"] is None


def test_black_by_channel_keeps_distinct_levels(fits_frame):
    info = read_info(fits_frame).with_changes(black_level_dn=((1.0, 2.0), (3.0, 4.0)))
    assert black_by_channel(info) == {"R": [2.0], "Gr": [1.0], "Gb": [4.0], "B": [3.0]}
