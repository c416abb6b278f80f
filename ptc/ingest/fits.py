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
* Exposure: ``EXPTIME``, ``EXPOSURE`` (s), ``EXPOINUS`` (µs), ``EXPOINMS`` (ms), the first valid one. A
  value written with a decimal comma (``EXPTIME = 6,4E-05``, not FITS, as ZWO's ASIImg writes it) is passed
  over for a later valid keyword, and read with the comma only when there is none; the note says which
  keyword gave the exposure. Other numeric cards with a decimal comma are read with it (noted).
* ``GAIN`` is the camera's gain setting; it also serves as ``iso`` unless ``ISOSPEED``/``ISO`` is given.
"""

from __future__ import annotations

import math
import os
import re
import threading
import warnings
from contextlib import contextmanager

import numpy as np
from astropy.io import fits

from ptc.core.errors import InputError
from ptc.core.frame import FrameInfo
from ptc.ingest.limits import DEFAULT_MAX_FRAME_PIXELS, check_frame_size
from ptc.ingest.metadata import known_number, known_positive, layout_for, one_line, uniform_black

#: Header keywords in order of preference, per quantity.
KEYWORDS = {
    "exposure_s": ("EXPTIME", "EXPOSURE", "EXPOINUS", "EXPOINMS"),
    "temperature_c": ("CCD-TEMP", "CCD_TEMP", "TEMPERAT"),
    "gain_setting": ("GAIN",),
    "iso": ("ISOSPEED", "ISO"),
    "black_dn": ("BLKLEVEL", "PEDESTAL"),
    "white_dn": ("DATAMAX", "SATURATE"),
    "camera": ("INSTRUME", "TELESCOP"),
    "timestamp": ("DATE-OBS",),
}
#: Seconds per unit of the exposure keywords that are not in seconds (ZWO's ASIImg writes EXPOINUS in µs).
EXPOSURE_SCALE_S = {"EXPOINUS": 1e-6, "EXPOINMS": 1e-3}
#: A number written with a decimal comma (``6,4E-05``): not FITS, but what some camera software writes.
_COMMA_DECIMAL = re.compile(r"^\s*'?\s*([+-]?\d+),(\d*(?:[eE][+-]?\d+)?)\s*'?\s*$")
#: Every other keyword :func:`describe` reads.
OTHER_KEYWORDS = ("BITPIX", "NAXIS1", "NAXIS2", "BZERO", "BSCALE", "BAYERPAT", "ROWORDER", "XBAYROFF", "YBAYROFF",
                  "OFFSET")

BLOCK, CARD = 2880, 80
BITPIX_VALUES = (8, 16, 32, 64, -32, -64)
MAX_AXES = 999  # the FITS standard's limit
MAX_HDUS = 1000
_STRUCTURAL = re.compile(r"^(SIMPLE|XTENSION|BITPIX|NAXIS\d*|PCOUNT|GCOUNT|ZIMAGE|ZBITPIX|ZNAXIS\d*|BZERO|BSCALE)$")
_INTEGER = re.compile(r"^\s*([+-]?\d+)\s*(/.*)?$")

#: astropy's warnings (truncated file, non-standard cards, null padding) would reach the CLI's stderr
#: next to its one-line message; the pre-scan reports what matters, so they are silenced while
#: astropy runs. ``warnings.catch_warnings`` changes process-wide state, hence one FITS read at a time.
_ASTROPY_LOCK = threading.Lock()


@contextmanager
def quiet_astropy():
    """Silence astropy's warnings (under a lock: warning filters are process-wide) while reading FITS."""
    with _ASTROPY_LOCK, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


def _card_integer(cards: dict, key: str, path: str, hdu: int) -> int:
    """An integer card the FITS structure depends on (BITPIX, NAXISn, ...); InputError if absent or not an integer."""
    if key not in cards:
        raise InputError(path, f"FITS header {hdu} has no {key} card")
    match = _INTEGER.match(cards[key])
    if not match:
        raise InputError(path, f"FITS header {hdu}: {key} = {one_line(cards[key].split('/')[0]).strip()!r} "
                               "is not an integer")
    return int(match.group(1))


def scan_hdus(path: str) -> list[dict]:
    """The structure of every HDU from the raw header cards, checked before astropy reads anything.

    astropy hangs on ``NAXIS = 9223372036854775808``, pads a truncated data unit with zeros (with a
    warning only) and allocates whatever ``NAXISn`` ask for; this scan refuses such files first.
    Returns per HDU ``{"index", "image_axes", "shape", "data_start", "data_bytes"}`` up to and
    including the first HDU holding an image. Later HDUs are not looked at.
    """
    size = os.path.getsize(path)
    hdus, offset = [], 0
    with open(path, "rb") as handle:
        while offset < size and len(hdus) < MAX_HDUS:
            index = len(hdus)
            handle.seek(offset)
            cards, ended = {}, False
            while not ended:
                block = handle.read(BLOCK)
                if len(block) < BLOCK:
                    if index == 0 or cards:
                        raise InputError(path, f"truncated FITS: header {index} ends without an END card "
                                               f"(file is {size} bytes)")
                    return hdus  # trailing bytes after the last HDU: ignored
                offset += BLOCK
                for at in range(0, BLOCK, CARD):
                    card = block[at:at + CARD].decode("ascii", "replace")
                    key = card[:8].strip()
                    if key == "END":
                        ended = True
                        break
                    if card[8:10] != "= ":
                        continue
                    if key in cards and _STRUCTURAL.match(key):  # astropy would use the other one (or hang)
                        raise InputError(path, f"FITS header {index} repeats the {key} card")
                    cards.setdefault(key, card[10:])
                if len(cards) > 100_000:
                    raise InputError(path, f"FITS header {index} has no END card")
            if index == 0 and "SIMPLE" not in cards:
                raise InputError(path, "not a FITS file: the first header has no SIMPLE card")
            if index > 0 and "XTENSION" not in cards:
                return hdus  # not an extension: trailing data after the last HDU
            bitpix = _card_integer(cards, "BITPIX", path, index)
            if bitpix not in BITPIX_VALUES:
                raise InputError(path, f"FITS BITPIX = {bitpix} is not a FITS data type "
                                       f"({', '.join(map(str, BITPIX_VALUES))})")
            naxis = _card_integer(cards, "NAXIS", path, index)
            if not 0 <= naxis <= MAX_AXES:
                raise InputError(path, f"FITS NAXIS = {naxis} is not a number of axes (0–{MAX_AXES})")
            axes = [_card_integer(cards, f"NAXIS{n}", path, index) for n in range(1, naxis + 1)]
            if any(a < 0 for a in axes):
                raise InputError(path, f"FITS header {index}: negative axis length in NAXISn = {axes}")
            pcount = _card_integer(cards, "PCOUNT", path, index) if "PCOUNT" in cards else 0
            gcount = _card_integer(cards, "GCOUNT", path, index) if "GCOUNT" in cards else 1
            data_bytes = abs(bitpix) // 8 * max(gcount, 0) * (max(pcount, 0) + (math.prod(axes) if axes else 0))
            xtension = cards.get("XTENSION", "").split("/")[0].strip().strip("'").strip().upper()
            compressed = xtension == "BINTABLE" and cards.get("ZIMAGE", "").split("/")[0].strip() == "T"
            is_image = (index == 0 or xtension == "IMAGE") and naxis > 0 and math.prod(axes) > 0
            if compressed:
                znaxis = _card_integer(cards, "ZNAXIS", path, index)
                if not 0 < znaxis <= MAX_AXES:
                    raise InputError(path, f"FITS ZNAXIS = {znaxis} is not a number of axes (1–{MAX_AXES})")
                axes = [_card_integer(cards, f"ZNAXIS{n}", path, index) for n in range(1, znaxis + 1)]
                is_image = all(a > 0 for a in axes)
            hdus.append({"index": index, "image_axes": len(axes) if is_image else 0, "bitpix_bytes": abs(bitpix) // 8,
                         "shape": tuple(reversed(axes)), "data_start": offset, "data_bytes": data_bytes})
            if offset + data_bytes > size:
                raise InputError(path, f"truncated FITS: HDU {index} declares {data_bytes} bytes of data, "
                                       f"the file holds {max(size - offset, 0)} after its header")
            if is_image:
                return hdus
            offset += -(-data_bytes // BLOCK) * BLOCK
    return hdus


@contextmanager
def opened(path: str, max_pixels: int = DEFAULT_MAX_FRAME_PIXELS):
    """Yield the first 2-D image HDU of ``path`` (data not yet read); astropy's failures become InputError.

    A frame above ``max_pixels`` or the memory at hand is refused from the header (:func:`check_frame_size`).
    """
    hdus = scan_hdus(path)
    images = [h for h in hdus if h["image_axes"]]
    if not images:
        raise InputError(path, "FITS file holds no image data")
    image = images[0]
    if image["image_axes"] != 2:
        raise InputError(path, f"FITS image has {image['image_axes']} axes {image['shape']}; expected a 2-D "
                               "single-channel frame")
    check_frame_size(path, image["shape"][1], image["shape"][0], max(image["bitpix_bytes"], 4), max_pixels)
    try:
        with quiet_astropy():
            hdulist = fits.open(path, memmap=False, lazy_load_hdus=True)
    except Exception as err:  # noqa: BLE001 — astropy raises many kinds (OSError, VerifyError, …) on bad files
        raise InputError(path, one_line(f"cannot read FITS ({err})")) from None
    try:
        try:
            with quiet_astropy():
                hdu = hdulist[image["index"]]
                if not isinstance(hdu, (fits.PrimaryHDU, fits.ImageHDU, fits.CompImageHDU)):
                    raise InputError(path, f"FITS HDU {image['index']} is a {type(hdu).__name__}, not an image")
        except InputError:
            raise
        except Exception as err:  # noqa: BLE001
            raise InputError(path, one_line(f"cannot read FITS ({err})")) from None
        yield hdu
    finally:
        with quiet_astropy():
            try:
                hdulist.close()
            except Exception:  # noqa: BLE001 — closing a damaged file must not hide the real error
                pass


def header_cards(hdu, path: str) -> tuple[dict, tuple[str, ...]]:
    """The keywords :func:`describe` uses, as a plain dict, and notes on cards that were unparsable.

    astropy raises ``VerifyError`` when a card's value is read, not when the header is parsed; an
    unreadable metadata card counts as absent (and is noted), an unreadable structural card
    (BITPIX, NAXISn, BZERO, BSCALE) makes the file unusable.
    """
    values, notes = {}, []
    with quiet_astropy():
        header = hdu.header
        for key in {k for keys in KEYWORDS.values() for k in keys} | set(OTHER_KEYWORDS):
            try:
                value = header.get(key)
            except Exception:  # noqa: BLE001 — astropy's VerifyError and friends
                if key in ("BITPIX", "NAXIS1", "NAXIS2", "BZERO", "BSCALE"):
                    raise InputError(path, f"FITS header card {key} is unparsable") from None
                raw = raw_card_value(header, key)
                if comma_decimal(raw) is not None:
                    values[key] = CommaDecimal(raw, comma_decimal(raw))
                    if key not in KEYWORDS["exposure_s"]:  # the exposure's note says which keyword was used
                        notes.append(f"FITS card {key} = {raw} read with a decimal comma (not FITS)")
                    continue
                notes.append(f"FITS card {key} is unparsable: ignored")
                continue
            if value is not None:
                values[key] = value
    return values, tuple(sorted(notes))


class CommaDecimal(str):
    """A card value written with a decimal comma (``'6,4E-05'``): its text, and ``number`` as read."""

    def __new__(cls, text: str, number: float):
        self = super().__new__(cls, text)
        self.number = number
        return self


def raw_card_value(header, key: str) -> str:
    """The value text of a card as stored (between ``= `` and the comment), without astropy parsing it."""
    image = getattr(header.cards[key], "_image", None) or ""
    return image[10:].split("/")[0].strip()


def comma_decimal(text: str) -> float | None:
    """``6,4E-05`` → 6.4e-05: a number with a decimal comma, or None when ``text`` is not one."""
    match = _COMMA_DECIMAL.match(text or "")
    return known_number(f"{match.group(1)}.{match.group(2)}") if match else None


def header_exposure(header) -> tuple[float | None, tuple[str, ...]]:
    """Exposure time (s) from the first exposure keyword holding a positive number, and notes on the choice.

    The keywords are tried in :data:`KEYWORDS` order, each in its unit (:data:`EXPOSURE_SCALE_S`; the
    rest in seconds). A card written with a decimal comma (not FITS) is passed over when a later keyword
    holds a valid number, and read with the comma as decimal point only when none does. The note always
    names the keyword used and its unit (and any passed over): results state it (``inputs.assumptions``).
    """
    keys = KEYWORDS["exposure_s"]
    commas = [k for k in keys if isinstance(header.get(k), CommaDecimal)]
    for keyword in keys:
        value = header.get(keyword)
        number = None if isinstance(value, CommaDecimal) else known_positive(value)
        if number is None:
            continue
        number *= EXPOSURE_SCALE_S.get(keyword, 1.0)
        unit = {"EXPOINUS": " (µs)", "EXPOINMS": " (ms)"}.get(keyword, " (s)")
        passed = "; ".join(f"{k} = {header[k]!s} has a decimal comma (not FITS)" for k in commas)
        return number, (f"exposure {number:g} s from {keyword}{unit}" + (f": {passed}" if passed else ""),)
    for keyword in commas:
        number = known_positive(header[keyword].number)
        if number is not None:
            return number, (f"exposure {number:g} s from {keyword} = {header[keyword]!s} read with a decimal comma "
                            f"(not FITS; no other exposure keyword)",)
    return None, ()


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
        value = header.get(keyword)
        number = known_number(value.number if isinstance(value, CommaDecimal) else value)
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
    header, card_notes = header_cards(hdu, path)
    for key in ("BZERO", "BSCALE"):
        if key in header and (known_number(header[key]) is None or abs(known_number(header[key])) > 1e30):
            raise InputError(path, f"FITS {key} = {header[key]!r} is not a usable scaling")
    if known_number(header.get("BSCALE", 1)) == 0:
        raise InputError(path, "FITS BSCALE = 0 maps every pixel to BZERO")
    shape = getattr(hdu, "shape", None) or ()
    if len(shape) != 2:
        raise InputError(path, f"FITS image has shape {tuple(shape)}; expected a 2-D single-channel frame")
    height, width = (int(n) for n in shape)
    cfa_pattern, pattern_notes = _pattern(header, height, path)
    _, channels, names = layout_for(cfa_pattern, path)
    black_dn, black_notes = _black(header)
    white_dn, bits, white_notes = _white(header)
    gain, _ = header_number(header, "gain_setting")
    iso, _ = header_number(header, "iso")
    camera, _ = header_value(header, "camera")
    timestamp, _ = header_value(header, "timestamp")
    gain_notes = ("iso is the GAIN setting (no ISOSPEED/ISO)",) if iso is None and gain is not None else ()
    exposure_s, exposure_notes = header_exposure(header)
    return FrameInfo(
        path=str(path), format="fits", width=width, height=height,
        cfa_pattern=cfa_pattern, cfa_channels=channels, channel_names=names,
        black_level_dn=uniform_black(black_dn, (len(channels), len(channels[0]))),
        white_level_dn=white_dn, bits_per_sample=bits,
        iso=known_positive(iso if iso is not None else gain),
        exposure_s=exposure_s,
        temperature_c=header_number(header, "temperature_c")[0],
        camera=None if camera is None else str(camera), timestamp=None if timestamp is None else str(timestamp),
        gain_setting=gain, notes=pattern_notes + black_notes + white_notes + gain_notes + exposure_notes + card_notes,
    )


def pixels(hdu, info: FrameInfo) -> np.ndarray:
    """Return the HDU's pixels at their true values (BZERO/BSCALE applied), in native byte order.

    Integer data that scale to non-finite values (an absurd BZERO/BSCALE) are refused; float data
    keep their NaN/Inf (the statistics count and skip them).
    """
    path = info.path
    try:
        with quiet_astropy():
            data = hdu.data
            integer_file = int(hdu.header["BITPIX"]) > 0
    except Exception as err:  # noqa: BLE001 — astropy on a damaged data unit
        raise InputError(path, one_line(f"cannot read FITS data ({err})")) from None
    if data is None or not isinstance(data, np.ndarray) or data.ndim != 2:
        raise InputError(path, "FITS image HDU holds no 2-D pixel data")
    if data.dtype.kind not in "uif":
        raise InputError(path, f"FITS pixel type {data.dtype} is not a number")
    with np.errstate(all="ignore"):
        out = np.ascontiguousarray(data, dtype=data.dtype.newbyteorder("="))
    if integer_file and out.dtype.kind == "f" and not np.all(np.isfinite(out)):
        raise InputError(path, "FITS BZERO/BSCALE scale the integer pixels beyond the float range")
    return out
