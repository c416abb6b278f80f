"""Ingest: read frames and their metadata from files; every reader returns a Frame (see frame.py)."""

from __future__ import annotations

from dataclasses import dataclass

from ptc.ingest.frame import Frame, FrameInfo, bayer_layout, mono_layout


@dataclass(frozen=True)
class Overrides:
    """Metadata given on the command line that replaces (or supplies) what a file says.

    black_dn : black level in DN for every channel.
    white_dn : white (clip) level in DN.
    pattern : CFA pattern, ``RGGB``/``BGGR``/``GRBG``/``GBRG``/``mono``.
    exposure_s : exposure time in seconds.
    """

    black_dn: float | None = None
    white_dn: float | None = None
    pattern: str | None = None
    exposure_s: float | None = None


__all__ = ["Frame", "FrameInfo", "Overrides", "bayer_layout", "mono_layout", "read_info", "read_frame"]
