"""Metadata shared by the readers: EXIF settings, overrides, level checks.

Every function here is pure except :func:`exif_settings`, which reads a file's EXIF tags.
"""

from __future__ import annotations

import logging
import math

import exifread
import numpy as np

from ptc.core.errors import InputError
from ptc.core.frame import BAYER_PATTERNS, FrameInfo, bayer_layout, mono_layout

# exifread logs "File format not recognized." for every raw it cannot parse; that is an
# expected outcome here (we fall back to LibRaw's values), not something to show the user.
logging.getLogger("exifread").addHandler(logging.NullHandler())

#: EXIF tag names in the order they are trusted; each may sit in the EXIF IFD or in IFD0.
EXIF_TAGS = {
    "exposure_s": ("ExposureTime",),
    "iso": ("ISOSpeedRatings", "PhotographicSensitivity"),
    "timestamp": ("DateTimeOriginal", "DateTime"),
}


def one_line(text: str) -> str:
    """``text`` with every run of line breaks and other whitespace made one space: the CLI promises
    one line per error, and C libraries (libpng, libtiff, astropy) put newlines in their messages."""
    return " ".join(str(text).split())


def known_number(value) -> float | None:
    """Return ``value`` as a float if it is a finite number, else None (unknown)."""
    try:
        number = float(value)
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return number if math.isfinite(number) else None


def known_positive(value) -> float | None:
    """Return ``value`` as a float if it is a finite number > 0, else None (0 means unknown)."""
    number = known_number(value)
    return number if number is not None and number > 0 else None


def exif_timestamp(text: str) -> str | None:
    """Return an EXIF ``YYYY:MM:DD HH:MM:SS`` date as ISO 8601 ``YYYY-MM-DDTHH:MM:SS``, or None."""
    text = text.strip().strip("\x00")
    if len(text) < 19 or text.startswith("0000"):
        return None
    return f"{text[:10].replace(':', '-')}T{text[11:19]}"


def camera_name(make: str | None, model: str | None) -> str | None:
    """Return ``"Make Model"``, dropping the make when the model already starts with its first word.

    ``("Canon", "Canon EOS 350D")`` gives ``"Canon EOS 350D"``; ``("NIKON CORPORATION", "NIKON D70")``
    gives ``"NIKON D70"``; ``("Panasonic", "DMC-LX3")`` gives ``"Panasonic DMC-LX3"``.
    """
    make = (make or "").strip()
    model = (model or "").strip()
    if not model:
        return make or None
    if not make or model.split()[0].casefold() == make.split()[0].casefold():
        return model
    return f"{make} {model}"


def _tag_value(tag):
    """The value of an exifread tag: its string, or its first number (int or Ratio)."""
    values = tag.values
    if isinstance(values, str):
        return values
    return values[0] if len(values) else None


def _find_tag(tags: dict, *names: str):
    """The first of the tags ``names`` present, each looked up in the EXIF IFD then in IFD0; or None."""
    for name in names:
        for ifd in ("EXIF", "Image"):
            if f"{ifd} {name}" in tags:
                return tags[f"{ifd} {name}"]
    return None


def exif_settings(path: str) -> dict:
    """Return the capture settings found in a file's EXIF/TIFF tags.

    Returns
    -------
    dict with a key for each setting whose tag is present: ``exposure_s`` (s), ``iso``,
    ``timestamp`` (ISO 8601) and ``camera``. A tag that is present but 0 or empty maps to
    None, so the caller knows the file *said* "unknown" and does not fall back elsewhere.
    A file exifread cannot parse gives an empty dict.
    """
    try:
        with open(path, "rb") as handle:
            tags = exifread.process_file(handle, details=False)
    except Exception:  # exifread raises many kinds on odd files; metadata is best effort
        return {}
    found = {}
    for key, names in EXIF_TAGS.items():
        tag = _find_tag(tags, *names)
        if tag is None:
            continue
        value = _tag_value(tag)
        found[key] = exif_timestamp(str(value)) if key == "timestamp" else known_positive(value)
    make, model = _find_tag(tags, "Make"), _find_tag(tags, "Model")
    if make is not None or model is not None:
        found["camera"] = camera_name(make and str(make), model and str(model))
    return found


def layout_for(pattern: str, path: str):
    """Return ``(cfa_pattern, cfa_channels, channel_names)`` for a Bayer pattern string or ``mono``.

    Raises InputError naming ``path`` for anything else.
    """
    if pattern.lower() == "mono":
        return ("mono", *mono_layout())
    if pattern.upper() in BAYER_PATTERNS:
        return (pattern.upper(), *bayer_layout(pattern))
    raise InputError(path, f"CFA pattern {pattern!r} is not one of {', '.join(BAYER_PATTERNS)} or mono")


def uniform_black(black_dn: float, period: tuple[int, int]) -> tuple[tuple[float, ...], ...]:
    """Return the same black level (DN) for every position of a CFA tile of shape ``period``."""
    return tuple((float(black_dn),) * period[1] for _ in range(period[0]))


def _black_for_period(info: FrameInfo, period: tuple[int, int]) -> tuple[tuple[float, ...], ...]:
    """The file's black levels re-shaped for a new CFA period; uniform blacks fit any period."""
    black = info.black_map()
    if black.shape == period:
        return info.black_level_dn
    if np.all(black == black.flat[0]):
        return uniform_black(black.flat[0], period)
    raise InputError(info.path, "the pattern override changes the CFA period but the file's black levels "
                                "differ per position; give --black as well")


def apply_overrides(info: FrameInfo, overrides) -> FrameInfo:
    """Return ``info`` with the command-line overrides applied and noted in ``notes``.

    ``overrides`` is a :class:`ptc.ingest.Overrides`; the pattern is applied first so that the
    black level (one value for every tile position) is laid out on the final CFA period.
    """
    changes, notes = {}, []
    period = info.period
    if overrides.pattern is not None:
        cfa_pattern, channels, names = layout_for(overrides.pattern, info.path)
        changes.update(cfa_pattern=cfa_pattern, cfa_channels=channels, channel_names=names)
        period = (len(channels), len(channels[0]))
        if overrides.black_dn is None:
            changes["black_level_dn"] = _black_for_period(info, period)
        notes.append(f"pattern {cfa_pattern} from override (file: {info.cfa_pattern})")
    if overrides.black_dn is not None:
        changes["black_level_dn"] = uniform_black(overrides.black_dn, period)
        notes.append(f"black level {overrides.black_dn:g} DN from override")
    if overrides.white_dn is not None:
        changes["white_level_dn"] = float(overrides.white_dn)
        notes.append(f"white level {overrides.white_dn:g} DN from override (file: {info.white_level_dn:g})")
    if overrides.exposure_s is not None:
        changes["exposure_s"] = float(overrides.exposure_s)
        notes.append(f"exposure {overrides.exposure_s:g} s from override")
    if not changes:
        return info
    return info.with_changes(**changes, notes=info.notes + tuple(notes))


def check_levels(info: FrameInfo) -> FrameInfo:
    """Return ``info`` unchanged if its size and levels are usable, else raise InputError."""
    if info.width <= 0 or info.height <= 0:
        raise InputError(info.path, f"image has zero size ({info.width}×{info.height} px)")
    black = info.black_map()
    if not np.all(np.isfinite(black)) or black.min() < 0:
        raise InputError(info.path, f"black level {black.tolist()} DN is not a non-negative number")
    if not info.white_level_dn > black.max():
        raise InputError(info.path, f"white level {info.white_level_dn:g} DN is not above the black level "
                                    f"{black.max():g} DN (use --white/--black)")
    return info
