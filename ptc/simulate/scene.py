"""Scenes: the expected light signal per pixel, in electrons collected during one exposure.

Levels are fractions of the sensor's saturation capacity (the electrons at which its output
clips, :func:`ptc.simulate.profiles.saturation_capacity_e`), so one scene means the same thing on
every profile. Scenes are static and noiseless; sensitivity variation (PRNU), dark signal and
noise are applied later, in capture order, by :mod:`ptc.simulate.capture`.
"""

from __future__ import annotations

import inspect

import numpy as np

from ptc.core.errors import InputError

RAMP_PEAK_LEVEL = 1.15
FLAT_LEVEL = 0.5


def ramp(shape: tuple[int, int], capacity_e: float, level: float = RAMP_PEAK_LEVEL) -> np.ndarray:
    """A horizontal ramp, in e-: ``level · capacity · ((x + ½) / width)²`` along the columns.

    The square makes the columns evenly spaced in √signal, so photon-transfer bins evenly spaced
    in √signal are evenly filled from deep shadow up; with ``level`` > 1 the right-most
    ``1 − 1/√level`` of the columns clip (6.7 % at the default 1.15).
    """
    width = shape[1]
    position = (np.arange(width, dtype=np.float64) + 0.5) / width
    return np.broadcast_to(level * capacity_e * position ** 2, shape)


def flat(shape: tuple[int, int], capacity_e: float, level: float = FLAT_LEVEL) -> np.ndarray:
    """A uniform field of ``level · capacity`` e-."""
    return np.full(shape, level * capacity_e)


def dark(shape: tuple[int, int], capacity_e: float) -> np.ndarray:
    """No light: zero e- everywhere (the frames hold dark signal and noise only)."""
    return np.zeros(shape)


SCENES = {"ramp": ramp, "flat": flat, "dark": dark}


def scene_electrons(name: str, shape: tuple[int, int], capacity_e: float, **params) -> np.ndarray:
    """The named scene's expected light signal per pixel, in e-, shape ``(height, width)``.

    Raises
    ------
    InputError : unknown scene, or a parameter the scene does not take.
    """
    if name not in SCENES:
        raise InputError(None, f"unknown scene {name!r} (expected one of {', '.join(SCENES)})")
    function = SCENES[name]
    accepted = set(inspect.signature(function).parameters) - {"shape", "capacity_e"}
    unknown = sorted(set(params) - accepted)
    if unknown:
        raise InputError(None, f"scene {name!r} takes no {', '.join(unknown)}")
    return function(shape, capacity_e, **params)
