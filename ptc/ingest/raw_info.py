"""A camera raw's FrameInfo, from what its decoder read: the visible area, the CFA letters, the levels and
the capture settings (LibRaw's :mod:`ptc.ingest.raw`, or flashraw on a format the test suite proved it
on, :func:`ptc.ingest.decoders.tested_path`): one definition for both, so both give the same FrameInfo."""

from __future__ import annotations

from ptc.core.frame import BAYER_PATTERNS, FrameInfo, bayer_layout, mono_layout

#: Order in which non-Bayer CFA colours are numbered as channels.
COLOUR_ORDER = "RGBCMYEW"

#: The capture settings a raw's FrameInfo takes from EXIF, else from the decoder.
SETTINGS = ("iso", "exposure_s", "timestamp", "camera")


def letters_layout(letters: str, period_width: int):
    """Return ``(cfa_pattern, cfa_channels, channel_names)`` for one CFA period's colour letters, row by
    row (``period_width`` letters a row; none or one: monochrome). A 2×2 Bayer tile gets channels
    R/Gr/Gb/B; any other CFA (X-Trans 6×6, CMYG, …) keeps its own period with one channel per colour
    letter (R, G, B, …)."""
    if len(letters) <= 1:
        return ("mono", *mono_layout())
    if letters in BAYER_PATTERNS:
        return (letters, *bayer_layout(letters))
    names = tuple(sorted(set(letters), key=COLOUR_ORDER.find))
    rows = [letters[start:start + period_width] for start in range(0, len(letters), period_width)]
    return letters, tuple(tuple(names.index(letter) for letter in row) for row in rows), names


def raw_frame_info(path: str, size: tuple[int, int], layout: tuple, black_dn: tuple[tuple[float, ...], ...],
                   white_dn: int, settings: dict, notes: tuple[str, ...] = ()) -> FrameInfo:
    """The FrameInfo of a camera raw: ``size`` (width, height) of the visible area in pixels, ``layout``
    (:func:`letters_layout`), black level per CFA position and white level in DN, ``settings`` (every key
    of :data:`SETTINGS`). ``bits_per_sample`` is the white level's bit length (module docstring)."""
    cfa_pattern, channels, names = layout
    return FrameInfo(
        path=str(path), format="raw", width=size[0], height=size[1],
        cfa_pattern=cfa_pattern, cfa_channels=channels, channel_names=names, black_level_dn=black_dn,
        white_level_dn=float(white_dn), bits_per_sample=white_dn.bit_length() or None, notes=notes, **settings,
    )
