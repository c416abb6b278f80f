"""Calibration frames on disk (master darks as FITS) and the calibration of light frames.

A master dark is a float32 FITS image (DN) whose header says what it is and how it was made
(``IMAGETYP = 'Master Dark'``, ``PTCCAL = 'DARK'``, ``BIASSUB``, ``NCOMBINE``, ``EXPTIME``, ...), with
two image extensions: ``BADPIX`` (uint8: 0 good, 1 hot, 2 dead) and ``NREJECT`` (values rejected per
pixel). A calibrated light is light − dark (the dark scaled by exposure time when the times differ,
bias-subtracted part only), divided by the flat normalised per CFA channel; float32, negatives kept.
"""

from __future__ import annotations

import io
import math
import warnings
from dataclasses import dataclass

import numpy as np

from ptc.astro.masters import MasterDark
from ptc.core.atomic import write_atomically
from ptc.core.errors import InputError
from ptc.core.frame import Frame, FrameInfo
from ptc.estimate.defects import Defects

MASTER_DARK_TYPE = "Master Dark"
EXPOSURE_RTOL = 1e-3  # relative difference below which a light's and a dark's exposures count as equal
HEADER_SKIP = {"SIMPLE", "BITPIX", "NAXIS", "NAXIS1", "NAXIS2", "EXTEND", "BZERO", "BSCALE", "END", "DATAMAX",
               "SATURATE", "BLKLEVEL", "PEDESTAL", "COMMENT", "HISTORY", ""}


def _info_cards(info: FrameInfo) -> dict:
    """FITS keywords describing a frame's settings (only those known)."""
    cards = {"EXPTIME": info.exposure_s, "CCD-TEMP": info.temperature_c, "INSTRUME": info.camera,
             "DATE-OBS": info.timestamp}
    if info.gain_setting is not None:
        cards["GAIN"] = info.gain_setting
    if info.iso is not None and info.iso != info.gain_setting:
        cards["ISOSPEED"] = info.iso
    if info.cfa_pattern != "mono":
        cards.update(BAYERPAT=info.cfa_pattern, XBAYROFF=0, YBAYROFF=0)
    cards["ROWORDER"] = "TOP-DOWN"
    return {k: v for k, v in cards.items() if v is not None}


def master_header_cards(master: MasterDark, defects: Defects | None) -> dict:
    """Every keyword of a master dark's primary header."""
    cards = {"IMAGETYP": MASTER_DARK_TYPE, "FRAMETYP": MASTER_DARK_TYPE, **_info_cards(master.info),
             **{k: v for k, v in (master.cards or {}).items() if k not in ("PTCCAL", "BIASSUB")}}
    cards.update(PTCCAL="DARK", BIASSUB=master.bias_subtracted, NCOMBINE=master.n_frames,
                 BLKLEVEL=0.0 if master.bias_subtracted else float(master.info.black_map().mean()),
                 PTCMETH=master.params.method, PTCSIGL=master.params.sigma_low, PTCSIGH=master.params.sigma_high,
                 NREJECT=int(master.rejected.sum(dtype=np.int64)))
    if master.bias_subtracted:
        cards["NBIAS"] = master.bias_frames
    if defects is not None:
        cards.update(HOTPIX=defects.hot_count, DEADPIX=defects.dead_count,
                     DEFECTK=round(defects.levels[0].k, 4) if defects.levels else None)
    return {k: v for k, v in cards.items() if v is not None}


def master_bytes(master: MasterDark, defects: Defects | None) -> bytes:
    """The master dark as FITS file bytes (primary float32 image, BADPIX and NREJECT extensions)."""
    from astropy.io import fits

    primary = fits.PrimaryHDU(master.data.astype(np.float32))
    for key, value in master_header_cards(master, defects).items():
        primary.header[key] = value
    primary.header.add_history(f"ptc darkframe: {master.n_frames} darks, {master.params.method}")
    counts = master.rejected.astype(np.uint8 if master.n_frames <= 255 else np.uint16)
    hdus = [primary, fits.ImageHDU(counts, name="NREJECT")]
    if defects is not None:
        hdus.insert(1, fits.ImageHDU(defects.mask, name="BADPIX"))
    out = io.BytesIO()
    fits.HDUList(hdus).writeto(out)
    return out.getvalue()


def write_master(path: str, master: MasterDark, defects: Defects | None, force: bool = False,
                 inputs: tuple[str, ...] | list[str] = ()) -> None:
    """Write a master dark FITS atomically (refuses to overwrite unless ``force``, and never one of ``inputs``)."""
    write_atomically(path, master_bytes(master, defects), force, inputs)


@dataclass
class CalibrationFrame:
    """A master read back: data (float32, DN), header (dict of keywords), path."""

    path: str
    data: np.ndarray
    header: dict

    @property
    def exposure_s(self) -> float | None:
        """EXPTIME (or EXPOSURE), s."""
        value = self.header.get("EXPTIME", self.header.get("EXPOSURE"))
        return float(value) if value is not None else None


def read_calibration(path: str) -> CalibrationFrame:
    """Read a master (dark or flat) FITS: its primary image and header keywords."""
    from ptc.ingest import read_frame

    frame = read_frame(path)
    if frame.info.format != "fits":
        raise InputError(path, "a master must be a FITS file")
    from astropy.io import fits

    from ptc.ingest.fits import quiet_astropy

    with quiet_astropy():
        header = dict(fits.getheader(path))
    header["_pattern"] = frame.info.cfa_pattern
    header["_info"] = frame.info
    return CalibrationFrame(path, frame.pixels.astype(np.float32), header)


def normalized_flat(flat: CalibrationFrame) -> np.ndarray:
    """The flat (black level subtracted unless BIASSUB) divided by each CFA channel's median; NaN where ≤ 0."""
    info: FrameInfo = flat.header["_info"]
    data = flat.data.astype(np.float64)
    if not flat.header.get("BIASSUB", False):
        data = data - info.black_frame()
    out = np.full(data.shape, np.nan, np.float32)
    rows, cols = info.period
    for channel in range(len(info.channel_names)):
        tiles = [(r, c) for r in range(rows) for c in range(cols) if info.cfa_channels[r][c] == channel]
        level = np.median(np.concatenate([data[r::rows, c::cols].ravel() for r, c in tiles]))
        if not level > 0:
            raise InputError(flat.path, f"flat channel {info.channel_names[channel]} has median {level:g} DN ≤ 0")
        for r, c in tiles:
            plane = data[r::rows, c::cols] / level
            out[r::rows, c::cols] = np.where(plane > 0, plane, np.nan)
    return out


def check_master_fits(light: FrameInfo, master: CalibrationFrame, role: str) -> None:
    """InputError when a master does not match a light's size or CFA pattern."""
    height, width = master.data.shape
    if (width, height) != (light.width, light.height):
        raise InputError(light.path, f"is {light.width}×{light.height}, the {role} {master.path} {width}×{height}")
    if master.header["_pattern"] != light.cfa_pattern:
        raise InputError(light.path, f"has CFA {light.cfa_pattern}, the {role} {master.path} "
                                     f"{master.header['_pattern']}")


def exposure_scale(light_exposure_s: float | None, dark_exposure_s: float | None) -> float:
    """Light / dark exposure: the dark-current scale (1 when equal within EXPOSURE_RTOL or either is unknown)."""
    if not (light_exposure_s and dark_exposure_s) or math.isclose(light_exposure_s, dark_exposure_s,
                                                                  rel_tol=EXPOSURE_RTOL):
        return 1.0
    return light_exposure_s / dark_exposure_s


def dark_to_subtract(light: FrameInfo, dark: CalibrationFrame, bias: CalibrationFrame | None) -> tuple[np.ndarray, float]:
    """The frame (DN) to subtract from ``light`` and the dark's exposure scale factor.

    The dark current scales with exposure time; the bias does not. With a bias-subtracted master the
    bias must be given; otherwise the bias part of the master is its BLKLEVEL (or the given bias).
    """
    if dark.header.get("PTCCAL") not in (None, "DARK"):
        raise InputError(dark.path, f"is not a master dark (PTCCAL='{dark.header.get('PTCCAL')}')")
    bias_subtracted = bool(dark.header.get("BIASSUB", False))
    if bias_subtracted and bias is None:
        raise InputError(dark.path, "master dark is bias-subtracted (BIASSUB=T): give the master bias with --bias")
    if bias is not None and bias.header.get("PTCCAL") == "DARK":
        raise InputError(bias.path, "is a master dark, not a bias")
    ratio = exposure_scale(light.exposure_s, dark.exposure_s)
    if ratio != 1.0:
        warnings.warn(f"{light.path}: exposure {light.exposure_s:g} s, master dark {dark.exposure_s:g} s: "
                      f"dark current scaled by {ratio:.4g}", stacklevel=2)
    if bias_subtracted:
        return bias.data + ratio * dark.data, ratio
    offset = bias.data if bias is not None else np.float32(dark.header.get("BLKLEVEL", 0.0))
    return offset + ratio * (dark.data - offset), ratio


def calibrate_frame(light: Frame, dark: CalibrationFrame, flat: CalibrationFrame | None = None,
                    bias: CalibrationFrame | None = None) -> tuple[np.ndarray, dict]:
    """A calibrated light (float32, DN, black removed, negatives kept) and its calibration keywords."""
    if light.info.format == "fits" and dark.header.get("PTCCAL") and _fits_state(light.info.path):
        raise InputError(light.info.path, f"is already calibrated (PTCCAL='{_fits_state(light.info.path)}')")
    for master, role in ((dark, "master dark"), (flat, "master flat"), (bias, "master bias")):
        if master is not None:
            check_master_fits(light.info, master, role)
    subtract, ratio = dark_to_subtract(light.info, dark, bias)
    out = light.pixels.astype(np.float32) - subtract
    state = ["BIAS"] * (bias is not None) + ["DARK"]
    if flat is not None:
        out /= normalized_flat(flat)
        state.append("FLAT")
    cards = {"PTCCAL": ",".join(state), "BIASSUB": True, "DARKSCAL": ratio, "BLKLEVEL": 0.0,
             "DARKFILE": _short(dark.path), "FLATFILE": _short(flat.path) if flat else None,
             "BIASFILE": _short(bias.path) if bias else None}
    return out.astype(np.float32), {k: v for k, v in cards.items() if v is not None}


def _short(path: str) -> str:
    import os

    return os.path.basename(path)[:68]


def _fits_state(path: str):
    from ptc.astro.masters import fits_cards

    return fits_cards(path, {}).get("PTCCAL")


def light_header(light: Frame) -> dict:
    """The light's own header keywords to carry over (FITS: its cards; other files: its settings)."""
    if light.info.format != "fits":
        return _info_cards(light.info)
    from astropy.io import fits

    from ptc.ingest.fits import quiet_astropy

    with quiet_astropy():
        header = fits.getheader(light.info.path)
        return {k: v for k, v in header.items() if k not in HEADER_SKIP and not k.startswith("NAXIS")}


def calibrated_bytes(pixels: np.ndarray, light: Frame, cards: dict) -> bytes:
    """A calibrated light as float32 FITS bytes: its header carried over plus the calibration keywords."""
    from astropy.io import fits

    hdu = fits.PrimaryHDU(pixels)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for key, value in {**light_header(light), **cards}.items():
            hdu.header[key] = value
    hdu.header.add_history(f"ptc calibrate: {cards['PTCCAL']} (dark x{cards['DARKSCAL']:.6g})")
    out = io.BytesIO()
    hdu.writeto(out)
    return out.getvalue()
