"""Ingest: real files from ../shared/data and small synthetic files written in tmp_path."""

from __future__ import annotations

import struct
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest
import rawpy
import tifffile
from astropy.io import fits
from shared import SHARED_DATA as DATA

from ptc.core.errors import InputError
from ptc.ingest import Overrides, read_frame, read_info
from ptc.ingest.fits import bayer_on_array
from ptc.ingest.metadata import camera_name

RAWS = DATA / "single-raws"
STUBS = sorted((DATA / "exiftool-stubs").glob("*"))
SEESTAR = sorted((DATA / "seestar-s50-fits").glob("*.fit"))
EMVA_PNG = DATA / "emva1288-ref001-ccd12" / "images" / "b_030_snap_001.png"



def write_dng(path: Path, pixels: np.ndarray, cfa: tuple[int, int, int, int], black_per_position,
              white_dn: int, exposure: tuple[int, int] = (1, 100), iso: int = 400) -> Path:
    """Write a minimal uncompressed CFA DNG (CFAPattern colours: 0 R, 1 G, 2 B) with settings in IFD0."""
    tifffile.imwrite(path, pixels, photometric=32803, extratags=[
        (33421, "H", 2, (2, 2)), (33422, "B", 4, cfa), (50706, "B", 4, (1, 4, 0, 0)),
        (50713, "H", 2, (2, 2)), (50714, "H", 4, tuple(black_per_position)), (50717, "H", 1, white_dn),
        (33434, "2I", 1, exposure), (34855, "H", 1, iso),
        (271, "s", 0, "Acme"), (272, "s", 0, "Acme Sensor 1"), (306, "s", 0, "2024:01:02 03:04:05"),
    ])
    return path


def write_tiff_12bit(path: Path, values: np.ndarray) -> Path:
    """Write a one-channel uncompressed TIFF with 12-bit packed samples (big-endian bit order)."""
    height, width = values.shape
    flat = values.astype(np.uint32).reshape(height, width // 2, 2)
    packed = np.stack([flat[..., 0] >> 4, (flat[..., 0] & 15) << 4 | flat[..., 1] >> 8, flat[..., 1] & 255], -1)
    strip = packed.astype(np.uint8).tobytes()
    entries = [(256, 3, width), (257, 3, height), (258, 3, 12), (259, 3, 1), (262, 3, 1),
               (273, 4, 8), (277, 3, 1), (278, 3, height), (279, 4, len(strip))]
    ifd = struct.pack("<H", len(entries)) + b"".join(
        struct.pack("<HHI", tag, kind, 1) + (struct.pack("<HH", value, 0) if kind == 3 else struct.pack("<I", value))
        for tag, kind, value in entries) + struct.pack("<I", 0)
    path.write_bytes(b"II*\x00" + struct.pack("<I", 8 + len(strip)) + strip + ifd)
    return path


def write_fits(path: Path, data: np.ndarray, **header) -> Path:
    """Write ``data`` as a primary-HDU FITS file with extra header cards."""
    hdu = fits.PrimaryHDU(data)
    for key, value in header.items():
        hdu.header[key] = value
    hdu.writeto(path)
    return path


def write_image(path: Path, pixels: np.ndarray) -> Path:
    """Write an image with OpenImageIO (channels last if 3-D)."""
    pixels = pixels.reshape(pixels.shape[0], pixels.shape[1], -1)  # OIIO misreads 2-D arrays
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(pixels.shape[1], pixels.shape[0], pixels.shape[2], str(pixels.dtype)))
    out.write_image(pixels)
    out.close()
    return path


# --- real raws -------------------------------------------------------------------------------

@pytest.mark.shared_data
def test_tinydng_levels_pattern_and_margins_excluded():
    frame = read_frame(RAWS / "tinydng_colorchart.dng")
    info = frame.info
    assert (info.width, info.height) == (1734, 1156)
    assert frame.pixels.shape == (1156, 1734) and frame.pixels.dtype == np.uint16
    with rawpy.imread(str(RAWS / "tinydng_colorchart.dng")) as raw:
        assert raw.raw_image.shape != frame.pixels.shape  # the file has margins…
        assert np.array_equal(raw.raw_image_visible, frame.pixels)  # …and they are not in the frame
    assert info.cfa_pattern == "RGGB" and info.channel_names == ("R", "Gr", "Gb", "B")
    assert info.black_level_dn == ((2056, 2056), (2056, 2056))
    assert info.white_level_dn == 15000 and info.bits_per_sample == 14
    assert info.iso is None and info.exposure_s is None  # zeroed in EXIF: unknown, not 0 (nor LibRaw's 1 s)
    assert info.camera == "Canon EOS Kiss X4"


@pytest.mark.shared_data
def test_crw_black_mapped_per_position_through_colour_index():
    info = read_info(RAWS / "imagemeta_CRW.CRW")
    with rawpy.imread(str(RAWS / "imagemeta_CRW.CRW")) as raw:
        colours = raw.raw_colors_visible[:2, :2]
        expected = np.array(raw.black_level_per_channel)[colours]
    assert np.array_equal(info.black_map(), expected)
    assert sorted(info.black_map().ravel()) == [127, 128, 128, 128]
    assert info.camera is None  # neither exifread nor rawpy gives a CRW's make/model
    assert info.iso == 100 and any("LibRaw" in note for note in info.notes)


@pytest.mark.shared_data
def test_gopro_gpr_is_a_clear_input_error():
    with pytest.raises(InputError, match="LibRaw") as caught:
        read_frame(RAWS / "imagemeta_Hero8.GPR")
    assert caught.value.path.endswith("imagemeta_Hero8.GPR")


@pytest.mark.shared_data
@pytest.mark.parametrize("stub", STUBS, ids=lambda p: p.name)
def test_exiftool_stub_decodes_or_fails_clearly(stub):
    try:
        frame = read_frame(stub)
    except InputError as err:
        assert err.path == str(stub) and err.reason
    else:
        assert frame.pixels.shape == (frame.info.height, frame.info.width)
        assert frame.info.white_level_dn > frame.info.black_map().max()


# --- synthetic DNGs --------------------------------------------------------------------------

def test_synthetic_dng_round_trip_with_uneven_grbg_blacks(tmp_path):
    pixels = np.random.default_rng(1).integers(0, 4096, (32, 48), dtype=np.uint16)
    path = write_dng(tmp_path / "grbg.dng", pixels, cfa=(1, 0, 2, 1), black_per_position=(10, 20, 30, 40),
                     white_dn=4095)
    frame = read_frame(path)
    assert np.array_equal(frame.pixels, pixels)
    info = frame.info
    assert info.cfa_pattern == "GRBG"
    assert info.cfa_channels == ((1, 0), (3, 2))  # Gr R / B Gb
    # per position, as written; indexing black_level_per_channel by position would give 20, 10, …
    assert info.black_level_dn == ((10, 20), (30, 40))
    assert info.white_level_dn == 4095
    assert info.exposure_s == pytest.approx(0.01) and info.iso == 400
    assert info.camera == "Acme Sensor 1" and info.timestamp == "2024-01-02T03:04:05"


def test_concurrent_reads_agree(tmp_path):
    pixels = np.random.default_rng(2).integers(0, 4096, (64, 96), dtype=np.uint16)
    path = write_dng(tmp_path / "t.dng", pixels, cfa=(2, 1, 1, 0), black_per_position=(1, 2, 3, 4), white_dn=4095)
    with ThreadPoolExecutor(max_workers=4) as pool:
        frames = list(pool.map(read_frame, [path] * 8))
    assert all(np.array_equal(frame.pixels, pixels) and frame.info == frames[0].info for frame in frames)


def test_dng_with_tif_extension_goes_to_libraw(tmp_path):
    pixels = np.full((32, 48), 500, dtype=np.uint16)
    path = write_dng(tmp_path / "renamed.tif", pixels, cfa=(0, 1, 1, 2), black_per_position=(64,) * 4,
                     white_dn=1023)
    info = read_info(path)
    assert info.format == "raw" and info.cfa_pattern == "RGGB" and info.white_level_dn == 1023


def test_overrides_replace_levels_pattern_and_exposure_and_are_noted(tmp_path):
    pixels = np.full((32, 48), 500, dtype=np.uint16)
    path = write_dng(tmp_path / "o.dng", pixels, cfa=(0, 1, 1, 2), black_per_position=(64,) * 4, white_dn=1023)
    info = read_info(path, Overrides(black_dn=100, white_dn=900, pattern="bggr", exposure_s=2.5))
    assert info.black_level_dn == ((100, 100), (100, 100))
    assert info.white_level_dn == 900 and info.exposure_s == 2.5
    assert info.cfa_pattern == "BGGR" and info.cfa_channels == ((3, 2), (1, 0))
    assert len(info.notes) == 4 and all("override" in note for note in info.notes)


def test_mono_override_on_uneven_blacks_needs_black(tmp_path):
    pixels = np.full((32, 48), 500, dtype=np.uint16)
    path = write_dng(tmp_path / "u.dng", pixels, cfa=(0, 1, 1, 2), black_per_position=(60, 61, 62, 63),
                     white_dn=1023)
    with pytest.raises(InputError, match="--black"):
        read_info(path, Overrides(pattern="mono"))
    assert read_info(path, Overrides(pattern="mono", black_dn=61)).black_level_dn == ((61,),)


def test_bad_pattern_override_and_white_below_black(tmp_path):
    path = write_fits(tmp_path / "f.fits", np.zeros((4, 6), dtype=np.uint16))
    with pytest.raises(InputError, match="pattern"):
        read_info(path, Overrides(pattern="RGBW"))
    with pytest.raises(InputError, match="white level"):
        read_info(path, Overrides(black_dn=1000, white_dn=1000))


# --- FITS ------------------------------------------------------------------------------------

@pytest.mark.shared_data
def test_seestar_fits_metadata_and_true_uint16_values():
    frame = read_frame(SEESTAR[0])
    info = frame.info
    assert (info.width, info.height) == (1080, 1920) and info.cfa_pattern == "GRBG"
    assert info.exposure_s == 10 and info.gain_setting == 80 and info.iso == 80
    assert info.temperature_c == pytest.approx(25, abs=1) and info.camera == "Seestar S50"
    assert info.timestamp.startswith("2025-03-27T01:20") and info.white_level_dn == 65535
    with fits.open(SEESTAR[0], do_not_scale_image_data=True) as hdus:
        stored = hdus[0].data.astype(np.int32) + int(hdus[0].header["BZERO"])
    assert frame.pixels.dtype == np.uint16 and np.array_equal(frame.pixels, stored)


def test_fits_bzero_uint16_round_trip(tmp_path):
    values = np.array([[0, 1, 32767], [32768, 40000, 65535]], dtype=np.uint16)
    path = write_fits(tmp_path / "u16.fits", values, EXPOSURE=0.5, TEMPERAT=-10.0, PEDESTAL=-100, OFFSET=30)
    frame = read_frame(path)
    assert frame.pixels.dtype == np.uint16 and np.array_equal(frame.pixels, values)
    info = frame.info
    assert info.exposure_s == 0.5 and info.temperature_c == -10 and info.white_level_dn == 65535
    assert info.black_level_dn == ((100.0,),) and info.cfa_pattern == "mono"  # |PEDESTAL|, never OFFSET
    assert any("OFFSET=30" in note for note in info.notes)


def test_float_fits_keeps_nan_and_has_no_clip_level(tmp_path):
    values = np.array([[1.5, np.nan], [np.inf, 2.0]], dtype=np.float32)
    frame = read_frame(write_fits(tmp_path / "f32.fits", values, DATAMAX=60000.0))
    assert frame.pixels.dtype == np.float32
    assert np.isnan(frame.pixels[0, 1]) and np.isinf(frame.pixels[1, 0]) and frame.pixels[0, 0] == 1.5
    assert frame.info.white_level_dn == 60000 and frame.info.bits_per_sample is None
    assert read_info(write_fits(tmp_path / "nomax.fits", values)).white_level_dn == np.inf


def test_bottom_up_fits_swaps_pattern_rows_only_for_even_height(tmp_path):
    even = read_info(write_fits(tmp_path / "e.fits", np.zeros((4, 6), np.uint16), BAYERPAT="RGGB", ROWORDER="BOTTOM-UP"))
    odd = read_info(write_fits(tmp_path / "o.fits", np.zeros((5, 6), np.uint16), BAYERPAT="RGGB", ROWORDER="BOTTOM-UP"))
    assert even.cfa_pattern == "GBRG" and odd.cfa_pattern == "RGGB"
    assert bayer_on_array("RGGB", x_offset=1, y_offset=0, height=4, bottom_up=False) == "GRBG"
    assert bayer_on_array("RGGB", x_offset=0, y_offset=1, height=4, bottom_up=False) == "GBRG"


def test_fits_cube_is_rejected(tmp_path):
    with pytest.raises(InputError, match="3 axes"):
        read_info(write_fits(tmp_path / "rgb.fits", np.zeros((3, 4, 6), np.uint16)))


# --- PNG / TIFF via OpenImageIO --------------------------------------------------------------

@pytest.mark.shared_data
def test_emva_png_is_mono_uint16_with_12_bit_values():
    frame = read_frame(EMVA_PNG)
    assert frame.info.cfa_pattern == "mono" and frame.info.format == "image"
    assert frame.pixels.dtype == np.uint16 and frame.pixels.shape == (480, 640)
    assert 0 < frame.pixels.max() <= 4095


def test_12_bit_tiff_comes_back_at_true_values(tmp_path):
    values = (np.arange(32 * 48, dtype=np.uint16).reshape(32, 48) * 7) % 4096
    frame = read_frame(write_tiff_12bit(tmp_path / "twelve.tif", values))
    assert frame.info.bits_per_sample == 12 and frame.info.white_level_dn == 4095
    assert np.array_equal(frame.pixels, values)


def test_uint8_png_and_pattern_override(tmp_path):
    pixels = np.arange(24, dtype=np.uint8).reshape(4, 6)
    frame = read_frame(write_image(tmp_path / "m.png", pixels), Overrides(pattern="RGGB"))
    assert frame.pixels.dtype == np.uint8 and np.array_equal(frame.pixels, pixels)
    assert frame.info.white_level_dn == 255 and frame.info.cfa_pattern == "RGGB"


def test_rgb_png_is_rejected(tmp_path):
    path = write_image(tmp_path / "rgb.png", np.zeros((4, 6, 3), dtype=np.uint8))
    with pytest.raises(InputError, match="3 channels"):
        read_frame(path)


def test_jpeg_is_rejected(tmp_path):
    path = write_image(tmp_path / "photo.jpg", np.zeros((4, 6), dtype=np.uint8))
    with pytest.raises(InputError, match="JPEG"):
        read_info(path)


# --- unusable paths --------------------------------------------------------------------------

def _written(path: Path, content: bytes) -> Path:
    """``path`` after writing ``content`` to it."""
    path.write_bytes(content)
    return path


@pytest.mark.parametrize("make, reason", [
    (lambda d: d / "missing.dng", "no such file"),
    (lambda d: d, "directory"),
    (lambda d: _written(d / "empty.dng", b""), "empty"),
    (lambda d: _written(d / "notes.dng", b"not a raw\n"), "text file"),
    (lambda d: _written(d / "notes.fits", b"not a fits\n"), "text file"),
    (lambda d: _written(d / "junk.fits", b"\x00\x01junk"), "FITS"),
    (lambda d: _written(d / "junk.png", b"\x00\x01junk"), "cannot read image"),
], ids=["missing", "directory", "zero-byte", "text-as-dng", "text-as-fits", "junk-fits", "junk-png"])
def test_unusable_paths_raise_input_error(tmp_path, make, reason):
    path = make(tmp_path)
    for read in (read_info, read_frame):
        with pytest.raises(InputError, match=reason) as caught:
            read(path)
        assert caught.value.path == str(path)


def test_camera_name_drops_repeated_make():
    assert camera_name("Canon", "Canon EOS 350D") == "Canon EOS 350D"
    assert camera_name("NIKON CORPORATION", "NIKON D70") == "NIKON D70"
    assert camera_name("Panasonic", "DMC-LX3") == "Panasonic DMC-LX3"
    assert camera_name(None, "") is None


def _with_raw_cards(path: Path, cards: dict[str, str]) -> Path:
    """Rewrite the value text of header cards in place, as camera software writes them (not FITS)."""
    data = bytearray(path.read_bytes())
    for key, text in cards.items():
        at = bytes(data[:2880 * 4]).index(f"{key:<8}= ".encode())
        data[at:at + 80] = f"{key:<8}= {text:>20} / as the camera wrote it".ljust(80).encode()
    path.write_bytes(bytes(data))
    return path


def test_fits_exposure_with_a_decimal_comma_is_taken_from_expoinus_and_noted(tmp_path):
    """ZWO ASIImg writes ``EXPTIME = 6,4E-05`` (not FITS) beside a valid EXPOINUS in µs: the valid
    keyword is used, in its unit, and the note names it and the card passed over."""
    path = write_fits(tmp_path / "bias.fits", np.zeros((4, 4), np.uint16), EXPTIME=1.0, EXPOSURE=1.0, EXPOINUS=64)
    info = read_info(_with_raw_cards(path, {"EXPTIME": "6,4E-05", "EXPOSURE": "6,4E-05"}))
    assert info.exposure_s == pytest.approx(64e-6)
    note = next(n for n in info.notes if n.startswith("exposure"))
    assert "EXPOINUS (µs)" in note and "EXPTIME = 6,4E-05 has a decimal comma" in note


def test_fits_exposure_with_only_a_decimal_comma_is_read_with_it_and_noted(tmp_path):
    path = write_fits(tmp_path / "dark.fits", np.zeros((4, 4), np.uint16),
                      **{"EXPTIME": 1.0, "CCD-TEMP": 1.0})
    info = read_info(_with_raw_cards(path, {"EXPTIME": "2,5", "CCD-TEMP": "-10,5"}))
    assert info.exposure_s == 2.5 and info.temperature_c == -10.5
    assert any("EXPTIME = 2,5 read with a decimal comma" in n for n in info.notes)
    assert any("CCD-TEMP = -10,5 read with a decimal comma" in n for n in info.notes)


def test_fits_expoinus_alone_is_microseconds(tmp_path):
    info = read_info(write_fits(tmp_path / "flat.fits", np.zeros((4, 4), np.uint16), EXPOINUS=5000))
    assert info.exposure_s == pytest.approx(0.005) and any("from EXPOINUS (µs)" in n for n in info.notes)


@pytest.mark.shared_data
def test_zwo_bias_exposure_from_expoinus():
    info = read_info(str(DATA / "zwo-asi120mcs-fits" / "Bias_ASIImg_frame0001.fit"))
    assert info.exposure_s == pytest.approx(64e-6) and any("EXPOINUS" in n for n in info.notes)
