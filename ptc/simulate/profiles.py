"""Sensor profiles: the fixed description of a simulated camera, and the levels it implies.

A profile is a frozen dataclass stored as JSON. Named profiles ship in ``ptc/profiles/*.json``;
:func:`load_profile` takes such a name or the path of a JSON file of the same shape.

The derived quantities below (saturation, dynamic range, the chapter's affine constants) are the
ground truth a photon-transfer fit should recover; they are pure functions of the profile.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, replace
from importlib import resources
from pathlib import Path

import numpy as np

from ptc.core.errors import InputError
from ptc.core.frame import BAYER_PATTERNS, bayer_layout, mono_layout
from ptc.core.quantization import QUANTIZATION_VARIANCE_DN2

MONO = "mono"


@dataclass(frozen=True)
class Profile:
    """A simulated sensor and the settings it is read out at.

    Attributes
    ----------
    name : short identifier, e.g. ``"fullframe-base"``.
    description : what the profile models, and the chapter's ``a``, ``b`` it implies.
    width, height : frame size in pixels (multiples of the CFA period).
    bits : ADC bit depth.
    white_level_dn : largest value the ADC outputs, in DN.
    black_level_dn : black level per CFA tile position (2×2 for Bayer, 1×1 for mono), in DN;
        a scalar in the JSON is broadcast to every position.
    cfa_pattern : ``"RGGB"``, ``"BGGR"``, ``"GRBG"``, ``"GBRG"`` or ``"mono"``.
    gain_e_per_dn : conversion gain K, electrons per DN.
    read_noise_e : Gaussian read noise, electrons rms.
    full_well_e : charge a pixel holds before it saturates, electrons.
    iso : ISO speed (an astro camera's gain setting).
    exposure_s : exposure time, seconds.
    dark_current_e_per_s : mean dark current, electrons per second.
    dsnu_fraction : pixel-to-pixel spread of dark current, relative to its mean (standard deviation).
    prnu_fraction : pixel-to-pixel spread of sensitivity, relative (standard deviation).
    hot_pixel_fraction : fraction of pixels that are hot.
    hot_pixel_rate_e_per_s : extra dark current of a hot pixel, electrons per second.
    camera_make, camera_model : what the files say made them (the make has no spaces).
    temperature_c : sensor temperature in °C, when regulated (cooled cameras), else ``None``.
    dsnu_row_fraction, dsnu_column_fraction : spread of dark current from row to row and from column to
        column, relative to its mean (standard deviation; EMVA 1288 Release 4's row and column DSNU),
        added to the pixel spread; 0 (the default) leaves the sensor as without them.
    prnu_row_fraction, prnu_column_fraction : the same for the sensitivity (row and column PRNU).
    """

    name: str
    description: str
    width: int
    height: int
    bits: int
    white_level_dn: int
    black_level_dn: tuple[tuple[int, ...], ...]
    cfa_pattern: str
    gain_e_per_dn: float
    read_noise_e: float
    full_well_e: float
    iso: float
    exposure_s: float
    dark_current_e_per_s: float
    dsnu_fraction: float
    prnu_fraction: float
    hot_pixel_fraction: float
    hot_pixel_rate_e_per_s: float
    camera_make: str
    camera_model: str
    temperature_c: float | None = None
    dsnu_row_fraction: float = 0.0
    dsnu_column_fraction: float = 0.0
    prnu_row_fraction: float = 0.0
    prnu_column_fraction: float = 0.0

    def __post_init__(self):
        pattern = MONO if self.cfa_pattern.lower() == MONO else self.cfa_pattern.upper()
        object.__setattr__(self, "cfa_pattern", pattern)
        object.__setattr__(self, "black_level_dn", _black_tile(self.black_level_dn, pattern))
        problem = _first_problem(self)
        if problem:
            raise InputError(f"profile {self.name!r}", problem)

    @property
    def period(self) -> tuple[int, int]:
        """(rows, columns) of the CFA tile."""
        return len(self.black_level_dn), len(self.black_level_dn[0])

    def to_dict(self) -> dict:
        """The profile as plain JSON-ready data."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> Profile:
        """A profile from :meth:`to_dict`'s shape; unknown or missing keys raise ``TypeError``."""
        return cls(**data)


def _black_tile(black, pattern: str) -> tuple[tuple[int, ...], ...]:
    """Black levels as a tuple tile of the pattern's period (a scalar is broadcast)."""
    period = (1, 1) if pattern == MONO else (2, 2)
    tile = np.broadcast_to(np.asarray(black), period)
    return tuple(tuple(int(v) if float(v).is_integer() else float(v) for v in row) for row in tile)


def _first_problem(p: Profile) -> str | None:
    """The first reason the profile is unusable, or ``None``."""
    rows, cols = p.period
    checks = [
        (p.cfa_pattern in BAYER_PATTERNS or p.cfa_pattern == MONO,
         f"cfa_pattern {p.cfa_pattern!r} is not one of {', '.join(BAYER_PATTERNS)}, mono"),
        (p.width > 0 and p.height > 0 and p.width % cols == 0 and p.height % rows == 0,
         f"size {p.width}×{p.height} must be positive multiples of the CFA period {rows}×{cols}"),
        (1 <= p.bits <= 16, f"bits {p.bits} outside 1…16"),
        (0 < p.white_level_dn <= 2 ** p.bits - 1, f"white level {p.white_level_dn} does not fit {p.bits} bits"),
        (all(isinstance(v, int) and 0 <= v < p.white_level_dn for row in p.black_level_dn for v in row),
         "black levels must be integers in [0, white level)"),
        (p.gain_e_per_dn > 0 and p.full_well_e > 0 and p.exposure_s > 0 and p.iso > 0,
         "gain, full well, exposure and ISO must be positive"),
        (min(p.read_noise_e, p.dark_current_e_per_s, p.dsnu_fraction, p.prnu_fraction,
             p.hot_pixel_rate_e_per_s, p.dsnu_row_fraction, p.dsnu_column_fraction, p.prnu_row_fraction,
             p.prnu_column_fraction) >= 0, "noise and dark-current parameters must be ≥ 0"),
        (0 <= p.hot_pixel_fraction < 1, "hot_pixel_fraction must be in [0, 1)"),
        (" " not in p.camera_make, "camera_make must not contain spaces"),
    ]
    return next((message for ok, message in checks if not ok), None)


def layout(profile: Profile) -> tuple[tuple[tuple[int, ...], ...], tuple[str, ...]]:
    """``(cfa_channels, channel_names)`` of the profile, as in :class:`ptc.ingest.FrameInfo`."""
    return mono_layout() if profile.cfa_pattern == MONO else bayer_layout(profile.cfa_pattern)


def black_map_dn(profile: Profile) -> np.ndarray:
    """Black level per tile position, float64 array of shape ``period``, in DN."""
    return np.asarray(profile.black_level_dn, dtype=np.float64)


def saturation_dn(profile: Profile) -> np.ndarray:
    """Where the output clips, per tile position, in DN: ``min(white, black + full_well / K)``."""
    return np.minimum(profile.white_level_dn, black_map_dn(profile) + profile.full_well_e / profile.gain_e_per_dn)


def saturation_capacity_e(profile: Profile) -> float:
    """Electrons at which the output clips: ``min(full_well, (white − black) · K)``, in e-.

    With uneven black levels the ADC range differs per position; the smallest is returned, so
    every position has clipped above it.
    """
    adc_range_dn = profile.white_level_dn - black_map_dn(profile).max()
    return float(min(profile.full_well_e, adc_range_dn * profile.gain_e_per_dn))


def noise_floor_e(profile: Profile) -> float:
    """Temporal noise with no light, in e-: ``sqrt(read_noise² + K²/12)`` (read + quantization)."""
    return math.sqrt(profile.read_noise_e ** 2 + profile.gain_e_per_dn ** 2 * QUANTIZATION_VARIANCE_DN2)


def dynamic_range_stops(profile: Profile) -> float:
    """``log2(saturation capacity / noise floor)``, both in e-, the floor as in :func:`noise_floor_e`."""
    return math.log2(saturation_capacity_e(profile) / noise_floor_e(profile))


def normalized_affine(profile: Profile) -> tuple[float, float]:
    """The chapter's ``(a, b)`` for a signal I in [0, 1], I = 1 at saturation (var = a·I + b).

    ``a = 1 / saturation capacity`` and ``b = (read noise / saturation capacity)²``, both from
    electrons; quantization is left out of ``b``.
    """
    capacity_e = saturation_capacity_e(profile)
    return 1.0 / capacity_e, (profile.read_noise_e / capacity_e) ** 2


def resized(profile: Profile, width: int | None, height: int | None) -> Profile:
    """The profile with another frame size (``None`` keeps the profile's)."""
    return replace(profile, width=width or profile.width, height=height or profile.height)


def profile_names() -> list[str]:
    """Names of the profiles shipped with ptc."""
    folder = resources.files("ptc") / "profiles"
    return sorted(entry.name[:-5] for entry in folder.iterdir() if entry.name.endswith(".json"))


def load_profile(name_or_path: str | Path) -> Profile:
    """The profile shipped under this name, or read from this JSON file.

    Raises
    ------
    InputError : no such profile, unreadable JSON, or values that do not describe a sensor.
    """
    text_name = str(name_or_path)
    if text_name in profile_names():
        source = resources.files("ptc") / "profiles" / f"{text_name}.json"
    elif Path(text_name).is_file():
        source = Path(text_name)
    else:
        raise InputError(text_name, f"no such profile file or name (shipped: {', '.join(profile_names())})")
    try:
        data = json.loads(source.read_text(encoding="utf-8"))
        return Profile.from_dict(data)
    except InputError as err:
        raise InputError(text_name, f"not a valid profile: {err.reason}") from None
    except (TypeError, ValueError) as err:  # JSONDecodeError is a ValueError
        raise InputError(text_name, f"not a valid profile: {err}") from None

