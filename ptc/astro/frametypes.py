"""What kind of calibration frame a file is: ``bias``, ``dark``, ``flat`` or ``light``.

The FITS header says it when it has IMAGETYP or FRAMETYP ('Bias Frame', 'Dark', 'Flat Field', 'Light',
'Master Dark', 'Offset', ...); capture programs that write none (ZWO ASIStudio, SharpCap, most raw
cameras) put it in the file name instead (``Bias_ASIImg_frame0001.fit``, ``dark-300s-001.cr2``,
``flats/…`` does not count: only the file's own name). ``ptc fit`` uses this to sort a folder of mixed
calibration frames given as FILES into its bias, dark and flat sets (:func:`sort_by_frame_type`).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

#: File-name words (lower case, split at anything that is not a letter) that name a frame type.
NAME_WORDS = {"bias": {"bias", "biases", "offset", "offsets"}, "dark": {"dark", "darks"},
              "flat": {"flat", "flats"}, "light": {"light", "lights"}}


def frame_kind(image_type: str) -> str | None:
    """``dark``, ``bias`` or ``flat`` from an IMAGETYP value ('Master Dark', 'Bias Frame', 'Offset', ...)."""
    text = image_type.lower()
    if any(word in text for word in ("bias", "offset", "zero")):
        return "bias"
    if "dark" in text and "flat" in text:  # a dark flat: ptc calibrate has no use for it
        return None
    return next((kind for kind in ("flat", "dark") if kind in text), None)


def header_type(image_type: str) -> str | None:
    """The frame type an IMAGETYP/FRAMETYP value names (``light`` for 'Light', 'Object', 'Science')."""
    kind = frame_kind(image_type)
    if kind is None and any(word in image_type.lower() for word in ("light", "object", "science")):
        return "light"
    return kind


def name_type(path: str) -> str | None:
    """The frame type the file's own name names (exactly one of :data:`NAME_WORDS`), else None."""
    words = set(re.split(r"[^a-z]+", Path(path).stem.lower()))
    found = [kind for kind, names in NAME_WORDS.items() if words & names]
    return found[0] if len(found) == 1 else None


def frame_type(path: str) -> tuple[str | None, str]:
    """``(type, source)``: the type from the FITS IMAGETYP/FRAMETYP when present, else from the file name;
    ``source`` is ``"header"``, ``"file name"`` or ``""`` (type None: not said)."""
    from ptc.astro.masters import fits_cards

    cards = {}
    if os.path.isfile(path):  # never open a FIFO or device here; the reader reports what is wrong with it
        try:
            cards = fits_cards(path, {"IMAGETYP": ("IMAGETYP", "FRAMETYP")})
        except Exception:  # noqa: BLE001 — an unreadable header leaves the type to the name; the reader says why
            cards = {}
    if "IMAGETYP" in cards:
        kind = header_type(str(cards["IMAGETYP"]).strip())
        if kind is not None:
            return kind, "header"
    kind = name_type(path)
    return kind, ("file name" if kind else "")


#: The frame types in the order a listing names them, and the SortedFrames field of each.
FRAME_TYPE_FIELDS = {"light": "lights", "flat": "flats", "dark": "darks", "bias": "bias"}


@dataclass
class SortedFrames:
    """FILES sorted by frame type: ``lights`` (typed light or untyped: the burst) and the calibration sets."""

    lights: list[str] = field(default_factory=list)
    flats: list[str] = field(default_factory=list)
    darks: list[str] = field(default_factory=list)
    bias: list[str] = field(default_factory=list)
    sources: set[str] = field(default_factory=set)

    def of(self, kind: str) -> list[str]:
        """The files of frame type ``kind`` (a key of :data:`FRAME_TYPE_FIELDS`)."""
        return getattr(self, FRAME_TYPE_FIELDS[kind])

    def describe(self) -> str:
        """E.g. ``frame types from the file names: 10 flat, 45 dark, 15 bias frames among FILES, taken as
        --flat/--dark/--bias``."""
        counts = [f"{len(self.of(kind))} {kind}" for kind in FRAME_TYPE_FIELDS if self.of(kind)]
        taken = [f"--{kind}" for kind in FRAME_TYPE_FIELDS if kind != "light" and self.of(kind)]
        sources = " and ".join(f"{source}s" for source in sorted(self.sources))
        return (f"frame types from the {sources}: {', '.join(counts)} frames among "
                f"FILES, taken as {'/'.join(taken)}" + (" (the rest as the burst)" if self.lights else ""))


def sort_by_frame_type(paths: list[str]) -> SortedFrames | None:
    """Split FILES into lights and bias/dark/flat sets when they hold frames of two or more types (by
    :func:`frame_type`; an untyped file counts as a light); None when they are all of one type, so a burst
    of flats, a burst named ``dark-…`` or a flat-pair series is analysed as given."""
    typed = [(path, *frame_type(path)) for path in paths]
    if len({kind or "light" for _, kind, _ in typed}) < 2:
        return None
    found = SortedFrames(sources={source for _, kind, source in typed if kind})
    for path, kind, _ in typed:
        found.of(kind or "light").append(path)
    return found
