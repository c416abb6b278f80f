"""Handheld bursts: the scene moves against the sensor between frames, and an object moves in it.

Each frame sees the scene displaced by its own shift ``(dy, dx)`` (full-resolution pixels, random
with sub-pixel parts, up to ``±max_shift``, or along a straight track): frame *i* records
``scene(y − dy_i, x − dx_i)``. The scene is a chart of flat patches with soft edges under a gentle
vignette (``"chart"``), a smooth scene without edges (``"smooth"``, :func:`ptc.simulate.scene.smooth_fraction`)
or a star field on a flat sky (``"stars"``), plus a disk (``object_fraction`` of the frame's area) moving
across it at constant speed. All are *rendered analytically* at the shifted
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
from ptc.simulate.scene import smooth_fraction

MOTION_STREAM, SCENE_STREAM = 3, 4
HANDHELD_SCENES = ("chart", "smooth", "stars")
STAR_SIGMA_PX = 1.3          # the stars' Gaussian PSF σ, full-resolution pixels
STAR_AREA_PX = 2000          # one star per this many pixels of sky
STAR_PEAKS = (0.01, 1.5)     # faintest and brightest star's peak (log-uniform), fractions of the capacity
SKY_LEVEL = 0.03             # the sky's level, fraction of the saturation capacity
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


def star_list(shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """Stars (n, 3): scene position y, x (pixels, uniform over the frame) and peak (fraction of the capacity)."""
    n = max(1, round(shape[0] * shape[1] / STAR_AREA_PX))
    peaks = np.exp(rng.uniform(np.log(STAR_PEAKS[0]), np.log(STAR_PEAKS[1]), n))
    return np.column_stack([rng.uniform(0, shape[0], n), rng.uniform(0, shape[1], n), peaks])


def stars_e(shape: tuple[int, int], shift: np.ndarray, stars: np.ndarray, capacity_e: float) -> np.ndarray:
    """The star field on its flat sky, seen displaced by ``shift`` (pixels), in e- per pixel: each star a
    Gaussian of σ ``STAR_SIGMA_PX`` evaluated at the pixel centres within 6 σ."""
    field = np.full(shape, SKY_LEVEL * capacity_e)
    reach = int(np.ceil(6 * STAR_SIGMA_PX))
    for y, x, peak in stars:
        cy, cx = y + shift[0], x + shift[1]
        y0, y1 = max(0, int(cy) - reach), min(shape[0], int(cy) + reach + 1)
        x0, x1 = max(0, int(cx) - reach), min(shape[1], int(cx) + reach + 1)
        if y0 >= y1 or x0 >= x1:
            continue
        gy = np.exp(-0.5 * ((np.arange(y0, y1) - cy) / STAR_SIGMA_PX) ** 2)
        gx = np.exp(-0.5 * ((np.arange(x0, x1) - cx) / STAR_SIGMA_PX) ** 2)
        field[y0:y1, x0:x1] += peak * capacity_e * np.outer(gy, gx)
    return field


def smooth_e(shape: tuple[int, int], shift: np.ndarray, capacity_e: float) -> np.ndarray:
    """The smooth scene (:func:`ptc.simulate.scene.smooth_fraction`) seen displaced by ``shift``, in e-."""
    y = np.arange(shape[0])[:, None] - shift[0]
    x = np.arange(shape[1])[None, :] - shift[1]
    return capacity_e * smooth_fraction(y, x, shape)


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


def track_shifts(n_frames: int, track_px: tuple[float, float]) -> np.ndarray:
    """Per-frame displacement (n_frames, 2) along a straight track: 0 at the first frame, ``track_px``
    (dy, dx, pixels) at the last (an unguided mount's drift)."""
    steps = np.arange(n_frames, dtype=np.float64) / max(n_frames - 1, 1)
    return steps[:, None] * np.asarray(track_px, dtype=np.float64)[None, :]


class HandheldBurst(Sequence):
    """A handheld burst made on demand, one frame at a time, in any order (like :class:`capture.Burst`)."""

    def __init__(self, profile: pr.Profile, seed: int, motion: Motion, levels: np.ndarray,
                 prnu: np.ndarray, dark_e: np.ndarray, factors: np.ndarray, scene: str = "chart",
                 stars: np.ndarray | None = None):
        self.profile, self.seed, self.motion, self.scene = profile, seed, motion, scene
        self._levels, self._prnu, self._dark_e, self._factors = levels, prnu, dark_e, factors
        self._stars = stars

    def __len__(self) -> int:
        return len(self._factors)

    def light_e(self, index: int) -> np.ndarray:
        """Expected light signal of frame ``index`` per sensor pixel, e- (PRNU and illumination included)."""
        shape = (self.profile.height, self.profile.width)
        capacity = pr.saturation_capacity_e(self.profile)
        shift = self.motion.shifts_px[index]
        cover = disk_cover(shape, self.motion.object_centres_px[index] + shift, self.motion.object_radius_px)
        if self.scene == "smooth":
            background = smooth_e(shape, shift, capacity)
        elif self.scene == "stars":
            background = stars_e(shape, shift, self._stars, capacity)
        else:
            background = chart_e(shape, shift, self._levels, capacity)
        scene = background * (1.0 - cover) + OBJECT_LEVEL * capacity * cover
        return scene * (1.0 + self._prnu) * self._factors[index]

    def __getitem__(self, index: int) -> Frame:
        position = range(len(self))[operator.index(index)]
        expected_e = self.light_e(position) + self._dark_e
        pixels = capture(self.profile, expected_e, stream_rng(self.seed, NOISE_STREAM, position))
        return Frame(info=frame_info(self.profile, f"handheld-{self.scene}", position), pixels=pixels)


def handheld_burst(profile: pr.Profile, n_frames: int = 16, seed: int = 0, max_shift: float = 8.0,
                   object_fraction: float = 0.05, drift: float = 0.0, scene: str = "chart",
                   track_px: tuple[float, float] | None = None) -> tuple[HandheldBurst, HandheldTruth]:
    """A lazily generated handheld burst of a scene (a patch chart by default) with a moving object, and its truth.

    Parameters
    ----------
    profile : the sensor and its settings.
    n_frames : frames in the burst.
    seed : non-negative integer; the sensor, the motion and every frame derive from it.
    max_shift : largest camera displacement along each axis, full-resolution pixels (0 = tripod).
    object_fraction : the moving disk's area as a fraction of the frame (0 = no object).
    drift : relative sd of the per-frame illumination factor, as in ``simulate_burst``.
    scene : ``"chart"`` (patches with soft edges), ``"smooth"`` (no edges) or ``"stars"`` (a star field
        on a flat sky).
    track_px : when given, the camera moves along a straight track from 0 to this (dy, dx) in pixels
        at the last frame instead of at random (``max_shift`` is then not used).

    Raises
    ------
    InputError : n_frames < 1, negative seed, negative max_shift, object_fraction outside [0, 0.5],
        unknown scene.
    """
    if n_frames < 1 or seed < 0 or max_shift < 0 or not 0 <= object_fraction <= 0.5:
        raise InputError(None, f"need n_frames ≥ 1, seed ≥ 0, max_shift ≥ 0 and 0 ≤ object_fraction ≤ 0.5 "
                               f"(got {n_frames}, {seed}, {max_shift}, {object_fraction})")
    if scene not in HANDHELD_SCENES:
        raise InputError(None, f"unknown handheld scene {scene!r} (expected one of {', '.join(HANDHELD_SCENES)})")
    shape = (profile.height, profile.width)
    scene_rng = stream_rng(seed, SCENE_STREAM)
    levels = chart_levels(-(-shape[0] // PATCH_PX), -(-shape[1] // PATCH_PX), scene_rng)
    centres, radius = object_path(shape, n_frames, object_fraction, scene_rng)
    shifts = camera_shifts(seed, n_frames, max_shift) if track_px is None else track_shifts(n_frames, track_px)
    motion = Motion(shifts, centres, radius)
    stars = star_list(shape, scene_rng) if scene == "stars" else None
    pattern = sensor_pattern(profile, seed)
    factors = illumination_factors(seed, n_frames, drift)
    burst = HandheldBurst(profile, seed, motion, levels, pattern.prnu, dark_electrons(profile, pattern), factors,
                          scene, stars)
    params = {"max_shift": max_shift, "object_fraction": object_fraction}
    if scene != "chart" or track_px is not None:
        params.update(scene=scene, track_px=None if track_px is None else list(track_px))
    truth = burst_truth(profile, f"handheld-{scene}", params, seed, drift, factors, pattern)
    return burst, HandheldTruth(truth, motion)
