"""The one shape every reader returns: a Frame (pixels + FrameInfo).

All readers (camera raws via rawpy, FITS via astropy, PNG/TIFF via OpenImageIO, the simulator)
produce the same objects, so every later stage is independent of the file format.

CFA layout convention
---------------------
``cfa_channels`` is a small 2-D tuple (the pattern's period, e.g. 2×2 for Bayer, 1×1 for mono)
giving, for each position of the repeating tile *as it lies on ``pixels[0, 0]``*, an index into
``channel_names``. Bayer channels are named ``R``, ``Gr`` (the green on red rows), ``Gb`` and ``B``;
a monochrome sensor has one channel named ``mono``. ``black_level_dn`` has the same shape as
``cfa_channels``: the black level of each tile position, in DN.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

BAYER_PATTERNS = ("RGGB", "BGGR", "GRBG", "GBRG")


@dataclass(frozen=True)
class FrameInfo:
    """What was read about one frame: geometry, CFA, levels and capture settings.

    Attributes
    ----------
    path : source file (or a synthetic label such as ``"sim:ramp#3"``).
    format : reader that produced it: ``"raw"`` (rawpy), ``"fits"``, ``"image"`` (OpenImageIO),
        ``"sim"``.
    width, height : size of ``pixels`` (the visible area, no margins), in pixels.
    cfa_pattern : ``"RGGB"``, ``"BGGR"``, ``"GRBG"``, ``"GBRG"``, ``"mono"``, or another
        LibRaw pattern written as its colour letters row by row (e.g. X-Trans, 36 letters).
    cfa_channels : per tile position, index into ``channel_names`` (see module docstring).
    channel_names : names of the CFA channels, e.g. ``("R", "Gr", "Gb", "B")``.
    black_level_dn : per tile position, the black level in DN.
    white_level_dn : the clip level in DN (largest value the data can hold).
    bits_per_sample : ADC bit depth when known.
    iso : ISO speed (or the camera's gain setting for astro cameras), when known.
    exposure_s : exposure time in seconds, when known.
    temperature_c : sensor temperature in °C, when known.
    camera : ``"Make Model"`` when known.
    timestamp : capture time as an ISO 8601 string, when known.
    gain_setting : a camera's own gain register value (FITS ``GAIN``), when known.
    notes : free-form facts the reader wants to pass on (e.g. which header gave the black level).
    """

    path: str
    format: str
    width: int
    height: int
    cfa_pattern: str
    cfa_channels: tuple[tuple[int, ...], ...]
    channel_names: tuple[str, ...]
    black_level_dn: tuple[tuple[float, ...], ...]
    white_level_dn: float
    bits_per_sample: int | None = None
    iso: float | None = None
    exposure_s: float | None = None
    temperature_c: float | None = None
    camera: str | None = None
    timestamp: str | None = None
    gain_setting: float | None = None
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def period(self) -> tuple[int, int]:
        """(rows, columns) of the repeating CFA tile."""
        return len(self.cfa_channels), len(self.cfa_channels[0])

    def black_map(self) -> np.ndarray:
        """Black level per tile position as a float64 array of shape ``period``, in DN."""
        return np.asarray(self.black_level_dn, dtype=np.float64)

    def black_frame(self) -> np.ndarray:
        """Black level of every pixel as a float64 array of shape (height, width), in DN."""
        rows, cols = self.period
        tiles = (-(-self.height // rows), -(-self.width // cols))
        return np.tile(self.black_map(), tiles)[:self.height, :self.width]

    def with_changes(self, **changes) -> FrameInfo:
        """A copy with some fields replaced."""
        return replace(self, **changes)


@dataclass(frozen=True)
class FrameSize:
    """What a frame occupies once decoded: visible ``width`` × ``height`` pixels of ``sample_bytes`` each."""

    width: int
    height: int
    sample_bytes: int

    @classmethod
    def of(cls, info: FrameInfo) -> FrameSize:
        """The size of frames like ``info``: 8 bytes a sample for float data (no finite white level), else 2."""
        return cls(int(info.width), int(info.height), 8 if info.white_level_dn == float("inf") else 2)

    @property
    def pixels(self) -> int:
        return self.width * self.height


@dataclass
class Frame:
    """One decoded frame: the visible pixels in their native dtype (uint16/uint8 or float32/64)."""

    info: FrameInfo
    pixels: np.ndarray


def bayer_layout(pattern: str) -> tuple[tuple[tuple[int, ...], ...], tuple[str, ...]]:
    """Return ``(cfa_channels, channel_names)`` for a 2×2 Bayer pattern string such as ``"GRBG"``.

    Channels are numbered in the order R, Gr, Gb, B; ``Gr`` is the green that shares a row with red.
    """
    pattern = pattern.upper()
    if pattern not in BAYER_PATTERNS:
        raise ValueError(f"not a Bayer pattern: {pattern!r} (expected one of {', '.join(BAYER_PATTERNS)})")
    names = ("R", "Gr", "Gb", "B")
    rows = (pattern[:2], pattern[2:])
    red_row = 0 if "R" in rows[0] else 1
    layout = []
    for r, row in enumerate(rows):
        layout.append(tuple(
            names.index("R") if c == "R" else names.index("B") if c == "B"
            else names.index("Gr") if r == red_row else names.index("Gb")
            for c in row
        ))
    return tuple(layout), names


def mono_layout() -> tuple[tuple[tuple[int, ...], ...], tuple[str, ...]]:
    """Return ``(cfa_channels, channel_names)`` for a monochrome sensor."""
    return ((0,),), ("mono",)
