"""Row bands read straight from FITS files equal astropy's pixels; files that need astropy get no layout."""

import numpy as np
import pytest
from astropy.io import fits

from ptc.core.errors import InputError
from ptc.ingest import read_frame
from ptc.ingest.fits_rows import read_rows, row_layout

TYPES = [np.uint8, np.int16, np.uint16, np.int32, np.uint32, np.int64, np.float32, np.float64]


def frame_of(dtype, shape=(37, 23), seed=0):
    """Values spanning the type's range (floats: with a NaN)."""
    rng = np.random.default_rng(seed)
    if np.dtype(dtype).kind == "f":
        values = rng.normal(0, 1e3, shape).astype(dtype)
        values[3, 4] = np.nan
        return values
    info = np.iinfo(dtype)
    return rng.integers(info.min, info.max, shape, dtype=dtype, endpoint=True)


@pytest.mark.parametrize("dtype", TYPES)
def test_rows_equal_astropy(tmp_path, dtype):
    path = str(tmp_path / "f.fits")
    fits.HDUList([fits.PrimaryHDU(frame_of(dtype)), fits.ImageHDU(np.zeros((2, 2), np.int16))]).writeto(path)
    layout = row_layout(path)
    assert layout is not None and layout.dtype == np.dtype(dtype)
    whole = read_frame(path).pixels
    for r0, r1 in [(0, 37), (5, 6), (30, 37)]:
        rows = np.empty((r1 - r0, 23), layout.dtype)
        read_rows(layout, r0, r1, rows)
        np.testing.assert_array_equal(rows, whole[r0:r1])


def test_image_in_an_extension(tmp_path):
    path = str(tmp_path / "x.fits")
    data = frame_of(np.uint16)
    fits.HDUList([fits.PrimaryHDU(), fits.ImageHDU(data)]).writeto(path)
    layout = row_layout(path)
    rows = np.empty((4, 23), np.uint16)
    read_rows(layout, 10, 14, rows)
    np.testing.assert_array_equal(rows, data[10:14])


def scaled(path):
    hdu = fits.PrimaryHDU(frame_of(np.int16).astype(np.float32) / 4)
    hdu.scale("int16", bscale=0.5, bzero=10)
    hdu.writeto(path)


def compressed(path):
    fits.HDUList([fits.PrimaryHDU(), fits.CompImageHDU(frame_of(np.uint16))]).writeto(path)


def blank(path):
    hdu = fits.PrimaryHDU(frame_of(np.int16))
    hdu.header["BLANK"] = -32768
    hdu.writeto(path)


def png(path):
    with open(path, "wb") as handle:
        handle.write(b"\x89PNG\r\n\x1a\n" + bytes(100))


@pytest.mark.parametrize("make", [scaled, compressed, blank, png])
def test_no_layout_where_astropy_is_needed(tmp_path, make):
    path = str(tmp_path / "f.fits")
    make(path)
    assert row_layout(path) is None


def test_a_file_truncated_after_the_scan_is_named(tmp_path):
    path = tmp_path / "t.fits"
    fits.PrimaryHDU(frame_of(np.uint16)).writeto(path)
    layout = row_layout(str(path))
    path.write_bytes(path.read_bytes()[:2880 + 46 * 30])  # header + 30 of 37 rows
    rows = np.empty((7, 23), np.uint16)
    read_rows(layout, 0, 7, rows)  # still there
    with pytest.raises(InputError, match=r"t\.fits.*truncated FITS: rows 30–37"):
        read_rows(layout, 30, 37, rows)
