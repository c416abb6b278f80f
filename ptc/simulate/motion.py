"""Handheld bursts: the scene moves against the sensor between frames, and an object moves in it.

Each frame sees the scene displaced by its own shift ``(dy, dx)`` (full-resolution pixels, random
with sub-pixel parts, up to ``±max_shift``): frame *i* records ``scene(y − dy_i, x − dx_i)``. The scene
is a chart of flat patches with soft edges under a gentle vignette, plus a disk (``object_fraction`` of
the frame's area) moving across it at constant speed. Both are *rendered analytically* at the shifted
coordinates, in expected electrons — no noisy data is ever resampled. The fixed pattern (PRNU, DSNU,
hot pixels) stays with the sensor, and noise, clipping and quantization follow
:func:`ptc.simulate.capture.capture` exactly as for a static burst.

Random streams: the sensor pattern, illumination and noise are those of
:func:`ptc.simulate.capture.simulate_burst` for the same seed; the camera shift of frame *i* comes from
``(seed, MOTION_STREAM, i)`` and the chart's patch order and the object's path from
``(seed, SCENE_STREAM)`` — so frame *i* is the same whatever the burst length.
"""

from __future__ import annotations

import operator
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.special import erf

from ptc.core.errors import InputError
from ptc.core.frame import Frame
from ptc.simulate import profiles as pr
from ptc.simulate.capture import (
    NOISE_STREAM,
    Truth,
    burst_truth,
    capture,
    dark_electrons,
    frame_info,
    illumination_factors,
    sensor_pattern,
    stream_rng,
)

MOTION_STREAM, SCENE_STREAM = 3, 4
SCENE_NAME = "handheld-chart"
EDGE_SIGMA_PX = 0.8          # blur of the patch and object edges (Gaussian σ), full-resolution pixels
PATCH_PX = 80                # patch pitch of the chart, pixels
CHART_LEVELS = (0.002, 1.1)  # darkest and brightest patch, fractions of the saturation capacity
VIGNETTE = 0.05              # relative fall-off of the light at the frame corners
OBJECT_LEVEL = 0.35          # the moving object's brightness, fraction of the saturation capacity
OBJECT_SPEED_PX = 5.0        # object speed across the scene, pixels per frame
OBJECT_MID_FRAME = 8         # the object crosses the frame centre at this frame


@dataclass(frozen=True)
class Motion:
    """How a handheld burst moves.

    shifts_px : array (n_frames, 2), displacement (dy, dx) of the scene in each frame, full-resolution
        pixels (content at scene position p appears at sensor position p + shift).
    object_centres_px : array (n_frames, 2), the object's centre (y, x) in scene coordinates (add the
        frame's shift for sensor coordinates), pixels.
    object_radius_px : the object's radius, pixels.
    """

    shifts_px: np.ndarray
    object_centres_px: np.ndarray
    object_radius_px: float


@dataclass(frozen=True)
class HandheldTruth:
    """The truth of a handheld burst: the static truth (sensor, levels) plus the motion."""

    sensor: Truth
    motion: Motion


def smooth_step(t: np.ndarray, sigma: float = EDGE_SIGMA_PX) -> np.ndarray:
    """A unit step at 0 blurred by a Gaussian of ``sigma`` pixels (0 → 1 as t rises), dimensionless."""
    return 0.5 * (1.0 + erf(np.asarray(t, dtype=np.float64) / (np.sqrt(2.0) * sigma)))


def band_weights(coords: np.ndarray, pitch: float, n_bands: int) -> np.ndarray:
    """Soft membership of each coordinate in bands ``[k·pitch, (k+1)·pitch)``: array (len, n_bands).

    The outer bands extend to ±∞, so the weights of every coordinate sum to 1.
    """
    edges = pitch * np.arange(1, n_bands)
    steps = smooth_step(coords[:, None] - edges[None, :])
    upper = np.column_stack([np.ones(len(coords)), steps])
    lower = np.column_stack([steps, np.zeros(len(coords))])
    return upper - lower


def chart_levels(n_rows: int, n_cols: int, rng: np.random.Generator) -> np.ndarray:
    """Patch levels (fractions of the saturation capacity) spaced evenly in √level, in random order."""
    low, high = CHART_LEVELS
    roots = np.linspace(np.sqrt(low), np.sqrt(high), n_rows * n_cols)
    return rng.permutation(roots ** 2).reshape(n_rows, n_cols)


def chart_e(shape: tuple[int, int], shift: np.ndarray, levels: np.ndarray, capacity_e: float) -> np.ndarray:
    """The patch chart under the vignette, seen displaced by ``shift`` (pixels), in e- per pixel."""
    height, width = shape
    y = np.arange(height) - shift[0]
    x = np.arange(width) - shift[1]
    chart = band_weights(y, PATCH_PX, levels.shape[0]) @ levels @ band_weights(x, PATCH_PX, levels.shape[1]).T
    radius2 = ((y[:, None] - height / 2) ** 2 + (x[None, :] - width / 2) ** 2) / ((height / 2) ** 2 + (width / 2) ** 2)
    return capacity_e * chart * (1.0 - VIGNETTE * radius2)


def disk_cover(shape: tuple[int, int], centre: np.ndarray, radius: float) -> np.ndarray:
    """Soft coverage (0…1) of each pixel by a disk of ``radius`` pixels centred at ``centre`` (y, x)."""
    if radius <= 0:
        return np.zeros(shape)
    y = np.arange(shape[0])[:, None] - centre[0]
    x = np.arange(shape[1])[None, :] - centre[1]
    return 1.0 - smooth_step(np.hypot(y, x) - radius)


def object_path(shape: tuple[int, int], n_frames: int, object_fraction: float,
                rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """The object's centres (n_frames, 2) in scene pixels and its radius: a straight path at constant speed,
    through the frame centre at frame ``OBJECT_MID_FRAME``."""
    radius = float(np.sqrt(object_fraction * shape[0] * shape[1] / np.pi))
    angle = rng.uniform(0.0, 2.0 * np.pi)
    velocity = OBJECT_SPEED_PX * np.array([np.sin(angle), np.cos(angle)])
    start = np.array(shape, dtype=np.float64) / 2 - velocity * OBJECT_MID_FRAME
    return start + np.arange(n_frames)[:, None] * velocity, radius


def camera_shifts(seed: int, n_frames: int, max_shift: float) -> np.ndarray:
    """Per-frame scene displacement (n_frames, 2), uniform in ±``max_shift`` pixels, its own stream per frame."""
    return np.array([stream_rng(seed, MOTION_STREAM, i).uniform(-max_shift, max_shift, 2) for i in range(n_frames)])


class HandheldBurst(Sequence):
    """A handheld burst made on demand, one frame at a time, in any order (like :class:`capture.Burst`)."""

    def __init__(self, profile: pr.Profile, seed: int, motion: Motion, levels: np.ndarray,
                 prnu: np.ndarray, dark_e: np.ndarray, factors: np.ndarray):
        self.profile, self.seed, self.motion = profile, seed, motion
        self._levels, self._prnu, self._dark_e, self._factors = levels, prnu, dark_e, factors

    def __len__(self) -> int:
        return len(self._factors)

    def light_e(self, index: int) -> np.ndarray:
        """Expected light signal of frame ``index`` per sensor pixel, e- (PRNU and illumination included)."""
        shape = (self.profile.height, self.profile.width)
        capacity = pr.saturation_capacity_e(self.profile)
        shift = self.motion.shifts_px[index]
        cover = disk_cover(shape, self.motion.object_centres_px[index] + shift, self.motion.object_radius_px)
        scene = chart_e(shape, shift, self._levels, capacity) * (1.0 - cover) + OBJECT_LEVEL * capacity * cover
        return scene * (1.0 + self._prnu) * self._factors[index]

    def __getitem__(self, index: int) -> Frame:
        position = range(len(self))[operator.index(index)]
        expected_e = self.light_e(position) + self._dark_e
        pixels = capture(self.profile, expected_e, stream_rng(self.seed, NOISE_STREAM, position))
        return Frame(info=frame_info(self.profile, SCENE_NAME, position), pixels=pixels)


def handheld_burst(profile: pr.Profile, n_frames: int = 16, seed: int = 0, max_shift: float = 8.0,
                   object_fraction: float = 0.05, drift: float = 0.0) -> tuple[HandheldBurst, HandheldTruth]:
    """A lazily generated handheld burst of a patch chart with a moving object, and its truth.

    Parameters
    ----------
    profile : the sensor and its settings.
    n_frames : frames in the burst.
    seed : non-negative integer; the sensor, the motion and every frame derive from it.
    max_shift : largest camera displacement along each axis, full-resolution pixels (0 = tripod).
    object_fraction : the moving disk's area as a fraction of the frame (0 = no object).
    drift : relative sd of the per-frame illumination factor, as in ``simulate_burst``.

    Raises
    ------
    InputError : n_frames < 1, negative seed, negative max_shift, object_fraction outside [0, 0.5].
    """
    if n_frames < 1 or seed < 0 or max_shift < 0 or not 0 <= object_fraction <= 0.5:
        raise InputError(None, f"need n_frames ≥ 1, seed ≥ 0, max_shift ≥ 0 and 0 ≤ object_fraction ≤ 0.5 "
                               f"(got {n_frames}, {seed}, {max_shift}, {object_fraction})")
    shape = (profile.height, profile.width)
    scene_rng = stream_rng(seed, SCENE_STREAM)
    levels = chart_levels(-(-shape[0] // PATCH_PX), -(-shape[1] // PATCH_PX), scene_rng)
    centres, radius = object_path(shape, n_frames, object_fraction, scene_rng)
    motion = Motion(camera_shifts(seed, n_frames, max_shift), centres, radius)
    pattern = sensor_pattern(profile, seed)
    factors = illumination_factors(seed, n_frames, drift)
    burst = HandheldBurst(profile, seed, motion, levels, pattern.prnu, dark_electrons(profile, pattern), factors)
    params = {"max_shift": max_shift, "object_fraction": object_fraction}
    return burst, HandheldTruth(burst_truth(profile, SCENE_NAME, params, seed, drift, factors, pattern), motion)
