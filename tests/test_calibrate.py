"""Calibration of lights: dark subtraction (exposure-scaled), per-channel flat normalisation, refusals."""

import numpy as np
import pytest
from astropy.io import fits
from click.testing import CliRunner
from test_darks import fits_darks, write_fits

from ptc.astro.calibrate import calibrate_frame, normalized_flat, read_calibration, write_master
from ptc.astro.masters import build_master
from ptc.core.errors import InputError
from ptc.ingest import Overrides, read_frame


@pytest.fixture
def master(tmp_path):
    path = tmp_path / "master.fits"
    write_master(str(path), build_master(fits_darks(tmp_path, 5), Overrides()), None)
    return read_calibration(str(path))


def test_light_minus_dark_keeps_negatives(tmp_path, master):
    light = read_frame(write_fits(tmp_path / "l.fits", np.full((48, 64), 400, np.uint16), EXPTIME=120.0, BLKLEVEL=500))
    out, cards = calibrate_frame(light, master)
    np.testing.assert_allclose(out, 400 - master.data, rtol=1e-6)
    assert out.dtype == np.float32 and (out < 0).all() and cards["PTCCAL"] == "DARK" and cards["DARKSCAL"] == 1


def test_other_exposure_scales_the_dark_current_only(tmp_path, master):
    light = read_frame(write_fits(tmp_path / "l.fits", np.full((48, 64), 600, np.uint16), EXPTIME=60.0, BLKLEVEL=500))
    with pytest.warns(UserWarning, match="scaled by 0.5"):
        out, cards = calibrate_frame(light, master)
    np.testing.assert_allclose(out, 600 - (500 + 0.5 * (master.data - 500)), rtol=1e-5)


def test_flat_is_normalised_per_channel(tmp_path):
    flat = np.empty((4, 6), np.float32)
    flat[0::2, 0::2], flat[0::2, 1::2], flat[1::2, 0::2], flat[1::2, 1::2] = 2000, 4000, 4000, 1000
    flat[0, 0] = 3000
    frame = read_calibration(write_fits(tmp_path / "f.fits", flat, BAYERPAT="RGGB", BIASSUB=True))
    norm = normalized_flat(frame)
    assert norm[0, 0] == 1.5 and norm[0, 2] == 1 and norm[0, 1] == 1 and norm[1, 1] == 1


def test_refusals(tmp_path, master):
    small = read_frame(write_fits(tmp_path / "s.fits", np.zeros((10, 10), np.uint16), EXPTIME=120.0))
    with pytest.raises(InputError, match="is 10×10"):
        calibrate_frame(small, master)
    bayer = read_frame(write_fits(tmp_path / "b.fits", np.zeros((48, 64), np.uint16), BAYERPAT="RGGB"))
    with pytest.raises(InputError, match="CFA"):
        calibrate_frame(bayer, master)
    biassub = fits.open(master.path)
    biassub[0].header["BIASSUB"] = True
    biassub.writeto(tmp_path / "bs.fits")
    light = read_frame(write_fits(tmp_path / "l.fits", np.zeros((48, 64), np.uint16), EXPTIME=120.0))
    with pytest.raises(InputError, match="give the master bias"):
        calibrate_frame(light, read_calibration(str(tmp_path / "bs.fits")))


def test_cli_writes_float32_with_history(tmp_path, master):
    import click

    from ptc.cli import calibrate

    @click.group()
    @click.option("--debug", is_flag=True)
    def main(debug):
        pass

    main.add_command(calibrate.command)
    light = write_fits(tmp_path / "l.fits", np.full((48, 64), 700, np.uint16), EXPTIME=120.0, OBJECT="M31")
    result = CliRunner().invoke(main, ["calibrate", light, "--dark", master.path, "-o", str(tmp_path / "out"), "-q"])
    assert result.exit_code == 0, result.output
    with fits.open(tmp_path / "out" / "l_cal.fits") as hdus:
        assert hdus[0].data.dtype == np.dtype(">f4") and hdus[0].header["OBJECT"] == "M31"
        assert hdus[0].header["PTCCAL"] == "DARK" and "ptc calibrate" in str(hdus[0].header["HISTORY"])
    again = CliRunner().invoke(main, ["calibrate", str(tmp_path / "out" / "l_cal.fits"), "--dark", master.path,
                                      "-o", str(tmp_path / "out2")])
    assert again.exit_code == 2 and "already calibrated" in again.output
