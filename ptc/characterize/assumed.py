"""What a result assumed about the exposure time: where it was read and in which unit, one line each.

Every result kind (burst, flat/dark/bias sets, raw-file series, EMVA 1288 descriptor) puts these lines in
``inputs.assumptions``; the table prints them as ``assumed:`` lines. The lines carry no numbers, so the files
of a set (one exposure each) share them and a set of several exposures still gets one line of each.
"""

from __future__ import annotations

import re
from collections.abc import Iterable

from ptc.core.frame import FrameInfo

#: The exposure note of the FITS reader: ``exposure <s> s from <KEYWORD> (<unit>)[: <passed over>]``.
FITS_NOTE = re.compile(r"^exposure \S+ s from (?P<keyword>[A-Z0-9_-]+) \((?P<unit>µs|ms|s)\)(?P<rest>.*)$")
#: The FITS reader's note when only a keyword with a decimal comma held the exposure.
FITS_COMMA_NOTE = re.compile(r"^exposure \S+ s from (?P<keyword>[A-Z0-9_-]+) = .* read with a decimal comma")
#: Units of the FITS exposure keywords (the standard's EXPTIME and EXPOSURE are in seconds).
FITS_UNITS = {"EXPOINUS": "µs", "EXPOINMS": "ms"}


def exposure_lines(info: FrameInfo) -> list[str]:
    """Where ``info``'s exposure time came from, and its unit (two lines; one when there is none)."""
    if info.exposure_s is None:
        return ["exposure time: none in the file (figures per second are not given)"]
    if any(note.startswith("exposure ") and note.endswith("from override") for note in info.notes):
        return ["exposure time from --exposure (not the file's)", "exposure unit s (--exposure is in seconds)"]
    if info.format == "fits":
        return fits_lines(info.notes)
    if info.format == "raw":
        return ["exposure time from the raw file's metadata (EXIF ExposureTime, else LibRaw's shutter speed)",
                "exposure unit s (EXIF ExposureTime is a rational number of seconds)"]
    return ["exposure time from the image's EXIF ExposureTime", "exposure unit s (EXIF ExposureTime)"]


def fits_lines(notes: Iterable[str]) -> list[str]:
    """The two lines of a FITS file, from its reader's exposure note (:func:`ptc.ingest.fits.header_exposure`)."""
    for note in notes:
        comma = FITS_COMMA_NOTE.match(note)
        if comma:
            keyword = comma.group("keyword")
            return [f"exposure time from FITS {keyword} read with a decimal comma (not valid FITS; no other "
                    f"exposure keyword)", f"exposure unit s ({keyword}, as the FITS standard defines it)"]
        match = FITS_NOTE.match(note)
        if match:
            keyword, unit = match.group("keyword"), match.group("unit")
            passed = re.findall(r"([A-Z0-9_-]+) = \S+ has a decimal comma", match.group("rest"))
            over = f", not {', '.join(passed)} (written with a decimal comma: not valid FITS)" if passed else ""
            why = f"{keyword} is in {unit}" if keyword in FITS_UNITS else f"{keyword}, as the FITS standard defines it"
            return [f"exposure time from FITS {keyword}{over}", f"exposure unit {unit} ({why})"]
    return ["exposure time from FITS EXPTIME", "exposure unit s (EXPTIME, as the FITS standard defines it)"]


def exposure_assumptions(infos: Iterable[FrameInfo]) -> list[str]:
    """The exposure lines of all ``infos``, each distinct line once, in order of first appearance."""
    lines: list[str] = []
    for info in infos:
        lines += [line for line in exposure_lines(info) if line not in lines]
    return lines


def descriptor_lines(unit: str, reason: str) -> list[str]:
    """The two lines of an EMVA 1288 descriptor whose exposure column was taken in ``unit`` for ``reason``."""
    return ["exposure time from the EMVA 1288 descriptor's exposure column",
            f"exposure unit {'µs' if unit == 'us' else unit} for the descriptor's exposure column: {reason}"]
