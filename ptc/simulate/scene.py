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
SMOOTH_PEAK_LEVEL = 1.1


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


def smooth_fraction(y: np.ndarray, x: np.ndarray, shape: tuple[int, int], level: float = SMOOTH_PEAK_LEVEL
                    ) -> np.ndarray:
    """A smooth scene without edges (a defocused wall under a lamp, a diffuser with fall-off), as a
    fraction of the saturation capacity at positions ``y``, ``x`` (pixels, broadcastable; any real
    values, so a displaced scene is rendered exactly).

    ``level · t²`` with ``t`` rising across the frame (¾ along x, ¼ along y) plus a low ripple of one
    period per frame: levels from 0 to ``level`` (the brightest corner clips when ``level`` > 1),
    evenly spread in √signal like :func:`ramp`; the gradient is a few 10⁻⁴ of the capacity per pixel
    at 24 MP, ten times that at 0.3 MP.
    """
    height, width = shape
    u, v = (np.asarray(x, dtype=np.float64) + 0.5) / width, (np.asarray(y, dtype=np.float64) + 0.5) / height
    t = 0.05 + 0.68 * u + 0.22 * v + 0.04 * np.sin(2 * np.pi * (1.3 * u + 0.4)) * np.cos(2 * np.pi * (0.9 * v + 0.2))
    return level * np.clip(t, 0.0, None) ** 2


def smooth(shape: tuple[int, int], capacity_e: float, level: float = SMOOTH_PEAK_LEVEL) -> np.ndarray:
    """The :func:`smooth_fraction` scene, in e-."""
    y, x = np.arange(shape[0])[:, None], np.arange(shape[1])[None, :]
    return capacity_e * smooth_fraction(y, x, shape, level)


SCENES = {"ramp": ramp, "flat": flat, "dark": dark, "smooth": smooth}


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
