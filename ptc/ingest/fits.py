"""FITS frames via astropy: the first HDU holding a 2-D image.

Conventions
-----------
* Pixels are returned in the file's storage order (array row 0 = the first row stored); they are
  never flipped. Integer data keep their true values: ``BITPIX=16`` with ``BZERO=32768`` comes back
  as uint16, float data as float32/float64 (NaN/Inf kept; later stages mask them).
* ``BAYERPAT`` and the ``XBAYROFF``/``YBAYROFF`` shifts describe the sensor in readout (top-down)
  order, as ASCOM/N.I.N.A. write them. With ``ROWORDER = 'BOTTOM-UP'`` the first stored row is the
  sensor's last row, so for an even height the pattern's two rows swap on the stored array.
* Black level: ``BLKLEVEL`` or ``PEDESTAL`` in DN (MaxIm DL writes PEDESTAL as the value to *add*,
  i.e. negative, so its magnitude is used). A ZWO-style ``OFFSET`` is a register setting, not DN: it
  is recorded in ``notes`` and never used as the black level; without BLKLEVEL/PEDESTAL the black
  level is 0 (noted) and ``--black`` or dark frames should supply it.
* White level: ``DATAMAX`` or ``SATURATE``, else the largest value the integer type holds; float
  data without either have no known clip level (``inf``, noted).
* ``GAIN`` is the camera's gain setting; it also serves as ``iso`` unless ``ISOSPEED``/``ISO`` is given.
"""

from __future__ import annotations

from contextlib import contextmanager

import numpy as np
from astropy.io import fits

from ptc.errors import InputError
from ptc.ingest.frame import FrameInfo
from ptc.ingest.metadata import known_number, known_positive, layout_for, uniform_black

#: Header keywords in order of preference, per quantity.
KEYWORDS = {
    "exposure_s": ("EXPTIME", "EXPOSURE"),
    "temperature_c": ("CCD-TEMP", "CCD_TEMP", "TEMPERAT"),
    "gain_setting": ("GAIN",),
    "iso": ("ISOSPEED", "ISO"),
    "black_dn": ("BLKLEVEL", "PEDESTAL"),
    "white_dn": ("DATAMAX", "SATURATE"),
    "camera": ("INSTRUME", "TELESCOP"),
    "timestamp": ("DATE-OBS",),
}


@contextmanager
def opened(path: str):
    """Yield the first 2-D image HDU of ``path`` (data not yet read); astropy's failures become InputError."""
    try:
        with fits.open(path, memmap=False, lazy_load_hdus=True) as hdus:
            yield _image_hdu(hdus, path)
    except (OSError, ValueError, TypeError, KeyError, IndexError) as err:
        raise InputError(path, f"cannot read FITS ({err})") from None


def _image_hdu(hdus, path: str):
    """The first HDU whose header declares a 2-D image."""
    shapes = []
    for hdu in hdus:
        if isinstance(hdu, (fits.PrimaryHDU, fits.ImageHDU, fits.CompImageHDU)) and hdu.header.get("NAXIS", 0):
            if hdu.header["NAXIS"] == 2:
                return hdu
            shapes.append(hdu.header["NAXIS"])
    if shapes:
        raise InputError(path, f"FITS image has {shapes[0]} axes; expected a 2-D single-channel frame")
    raise InputError(path, "FITS file holds no image data")


def header_value(header, quantity: str):
    """Return ``(value, keyword)`` for the first keyword of ``quantity`` present, or ``(None, None)``.

    Text values come back stripped; empty ones count as absent.
    """
    for keyword in KEYWORDS[quantity]:
        value = header.get(keyword)
        if isinstance(value, str):
            value = value.strip() or None
        if value is not None:
            return value, keyword
    return None, None


def header_number(header, quantity: str) -> tuple[float | None, str | None]:
    """Return ``(number, keyword)`` like :func:`header_value`, skipping non-numeric values."""
    for keyword in KEYWORDS[quantity]:
        number = known_number(header.get(keyword))
        if number is not None:
            return number, keyword
    return None, None


def integer_white_dn(bitpix: int, bzero: float, bscale: float) -> float:
    """Return the largest value (DN) integer FITS data can hold after ``BSCALE``/``BZERO`` scaling.

    ``BITPIX=8`` is unsigned; other integer widths are signed, so ``BITPIX=16, BZERO=32768`` gives 65535.
    """
    stored_max = 255 if bitpix == 8 else 2 ** (bitpix - 1) - 1
    return stored_max * bscale + bzero


def bayer_on_array(bayerpat: str, x_offset: int, y_offset: int, height: int, bottom_up: bool) -> str:
    """Return the 2×2 Bayer pattern as it lies on the stored array's (0, 0).

    ``bayerpat`` is given in readout (top-down) order, shifted by ``x_offset``/``y_offset`` pixels;
    a bottom-up file stores readout row ``height - 1`` first.
    """
    tile = (bayerpat[:2], bayerpat[2:4])
    first_row = height - 1 if bottom_up else 0
    step = -1 if bottom_up else 1
    return "".join(tile[(first_row + step * r + y_offset) % 2][(c + x_offset) % 2] for r in (0, 1) for c in (0, 1))


def _pattern(header, height: int, path: str) -> tuple[str, tuple[str, ...]]:
    """CFA pattern on the stored array, and notes on how it was found."""
    bayerpat = str(header.get("BAYERPAT", "")).strip().upper()
    if not bayerpat:
        return "mono", ()
    layout_for(bayerpat, path)  # rejects anything but a 2×2 Bayer pattern
    bottom_up = str(header.get("ROWORDER", "TOP-DOWN")).strip().upper() == "BOTTOM-UP"
    x_offset, y_offset = (int(known_number(header.get(key)) or 0) for key in ("XBAYROFF", "YBAYROFF"))
    pattern = bayer_on_array(bayerpat, x_offset, y_offset, height, bottom_up)
    if pattern == bayerpat:
        return pattern, ()
    return pattern, (f"BAYERPAT {bayerpat} is {pattern} on the stored rows "
                     f"(XBAYROFF={x_offset}, YBAYROFF={y_offset}, ROWORDER={'BOTTOM-UP' if bottom_up else 'TOP-DOWN'})",)


def _black(header) -> tuple[float, tuple[str, ...]]:
    """Black level (DN) and notes saying where it came from."""
    value, keyword = header_number(header, "black_dn")
    offset = header.get("OFFSET")
    notes = (f"OFFSET={offset} is a camera register setting, not used as the black level",) if offset is not None else ()
    if value is None:
        return 0.0, notes + ("no BLKLEVEL/PEDESTAL: black level 0 DN assumed (use --black or dark frames)",)
    return abs(value), notes + (f"black level from {keyword}",)


def _white(header) -> tuple[float, int | None, tuple[str, ...]]:
    """White level (DN), bits per sample and notes, from the header alone."""
    bitpix = int(header["BITPIX"])
    value, keyword = header_number(header, "white_dn")
    bits = bitpix if bitpix > 0 else None
    if value is not None:
        return value, bits, (f"white level from {keyword}",)
    if bitpix < 0:
        return float("inf"), bits, ("float data without DATAMAX/SATURATE: no known clip level (use --white)",)
    bzero, bscale = known_number(header.get("BZERO")) or 0.0, known_number(header.get("BSCALE")) or 1.0
    return integer_white_dn(bitpix, bzero, bscale), bits, ()


def describe(hdu, path: str) -> FrameInfo:
    """Return the FrameInfo of a 2-D image HDU, from its header alone."""
    header = hdu.header
    width, height = int(header["NAXIS1"]), int(header["NAXIS2"])
    cfa_pattern, pattern_notes = _pattern(header, height, path)
    _, channels, names = layout_for(cfa_pattern, path)
    black_dn, black_notes = _black(header)
    white_dn, bits, white_notes = _white(header)
    gain, _ = header_number(header, "gain_setting")
    iso, _ = header_number(header, "iso")
    camera, _ = header_value(header, "camera")
    timestamp, _ = header_value(header, "timestamp")
    gain_notes = ("iso is the GAIN setting (no ISOSPEED/ISO)",) if iso is None and gain is not None else ()
    return FrameInfo(
        path=str(path), format="fits", width=width, height=height,
        cfa_pattern=cfa_pattern, cfa_channels=channels, channel_names=names,
        black_level_dn=uniform_black(black_dn, (len(channels), len(channels[0]))),
        white_level_dn=white_dn, bits_per_sample=bits,
        iso=known_positive(iso if iso is not None else gain),
        exposure_s=known_positive(header_number(header, "exposure_s")[0]),
        temperature_c=header_number(header, "temperature_c")[0],
        camera=None if camera is None else str(camera), timestamp=None if timestamp is None else str(timestamp),
        gain_setting=gain, notes=pattern_notes + black_notes + white_notes + gain_notes,
    )


def pixels(hdu, info: FrameInfo) -> np.ndarray:
    """Return the HDU's pixels at their true values (BZERO/BSCALE applied), in native byte order."""
    data = hdu.data
    return np.ascontiguousarray(data, dtype=data.dtype.newbyteorder("="))
