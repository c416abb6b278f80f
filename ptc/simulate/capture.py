"""Capture: turn a scene into raw frames in capture order, and record the exact truth.

Per pixel and frame, in electrons then DN (the chapter's recipe, with the fixed patterns added):

1. expected e- = scene · (1 + PRNU) · illumination factor of the frame
   + (dark current · (1 + DSNU) + hot-pixel rate) · exposure;
2. Poisson shot noise on that total;  3. clip at the full well;  4. Gaussian read noise (e-);
5. divide by K (e-/DN), add the black level of the CFA position, round half up, clip to
   [0, white]; uint16.

Random streams are independent and reproducible: the fixed pattern from ``(seed, PATTERN)`` (its row and
column parts from ``(seed, LINE_PATTERN)``, so a sensor without them is drawn as before), the
illumination factor of frame *i* from ``(seed, ILLUMINATION, i)`` and its noise from
``(seed, NOISE, i)`` — so frame *i* is the same whatever the burst length or generation order.
"""

from __future__ import annotations

import datetime as dt
import json
import math
import operator
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from ptc.core.errors import InputError
from ptc.core.frame import Frame, FrameInfo
from ptc.core.quantization import QUANTIZATION_VARIANCE_DN2
from ptc.simulate import profiles as pr
from ptc.simulate.firmware import Firmware, apply_firmware, file_levels
from ptc.simulate.scene import scene_electrons

PATTERN_STREAM, ILLUMINATION_STREAM, NOISE_STREAM, LINE_PATTERN_STREAM = 0, 1, 2, 3
MAX_DRIFT = 0.1
FIRST_FRAME_TIME = dt.datetime(2024, 1, 1, 12, 0, 0)


def stream_rng(seed: int, stream: int, index: int = 0) -> np.random.Generator:
    """The generator of one random stream (pattern, illumination or noise) of one frame."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(stream, index)))


@dataclass(frozen=True)
class SensorPattern:
    """Fixed per-pixel deviations of one simulated sensor, the same in every frame.

    Attributes
    ----------
    prnu : relative sensitivity deviation per pixel (Gaussian, mean 0, sd ``prnu_fraction``), plus a
        Gaussian deviation per row (sd ``prnu_row_fraction``) and per column (``prnu_column_fraction``).
    dsnu : relative dark-current deviation per pixel (gamma-distributed dark current of mean 1 and
        sd ``dsnu_fraction`` minus 1), plus Gaussian row and column deviations (``dsnu_row_fraction``,
        ``dsnu_column_fraction``); at least −1, so the dark current is never negative.
    hot_pixels : ``(n, 2)`` int array of the hot pixels' (row, column).
    """

    prnu: np.ndarray
    dsnu: np.ndarray
    hot_pixels: np.ndarray


def sensor_pattern(profile: pr.Profile, seed: int) -> SensorPattern:
    """The fixed pattern of the sensor ``(profile, seed)``."""
    rng = stream_rng(seed, PATTERN_STREAM)
    shape = (profile.height, profile.width)
    prnu = profile.prnu_fraction * rng.standard_normal(shape)
    spread = profile.dsnu_fraction
    dsnu = rng.gamma(spread ** -2, spread ** 2, shape) - 1.0 if spread > 0 else np.zeros(shape)
    count = round(profile.hot_pixel_fraction * profile.width * profile.height)
    flat_index = np.sort(rng.choice(profile.width * profile.height, size=count, replace=False))
    hot_pixels = np.column_stack(np.unravel_index(flat_index, shape)).astype(np.int64)
    lines = stream_rng(seed, LINE_PATTERN_STREAM)
    dsnu = np.maximum(dsnu + line_pattern(lines, shape, profile.dsnu_row_fraction, profile.dsnu_column_fraction), -1.0)
    prnu = prnu + line_pattern(lines, shape, profile.prnu_row_fraction, profile.prnu_column_fraction)
    return SensorPattern(prnu=prnu, dsnu=dsnu, hot_pixels=hot_pixels.reshape(count, 2))


def line_pattern(rng: np.random.Generator, shape: tuple[int, int], row_sd: float, column_sd: float) -> np.ndarray:
    """A relative deviation per row (Gaussian, sd ``row_sd``) plus one per column (``column_sd``), as a frame."""
    rows = row_sd * rng.standard_normal(shape[0])
    columns = column_sd * rng.standard_normal(shape[1])
    return rows[:, None] + columns[None, :]


def dark_electrons(profile: pr.Profile, pattern: SensorPattern) -> np.ndarray:
    """Expected dark signal per pixel over one exposure, in e- (hot pixels included)."""
    rate_e_per_s = profile.dark_current_e_per_s * (1.0 + pattern.dsnu)
    rate_e_per_s[pattern.hot_pixels[:, 0], pattern.hot_pixels[:, 1]] += profile.hot_pixel_rate_e_per_s
    return rate_e_per_s * profile.exposure_s


def illumination_factors(seed: int, n_frames: int, drift: float) -> np.ndarray:
    """Per-frame illumination factors ``1 + drift · N(0, 1)`` (flicker / lamp drift)."""
    return np.array([1.0 + drift * stream_rng(seed, ILLUMINATION_STREAM, i).standard_normal()
                     for i in range(n_frames)])


def capture(profile: pr.Profile, expected_e: np.ndarray, rng: np.random.Generator,
            firmware: Firmware = Firmware(), dark_mean_e: float = 0.0) -> np.ndarray:
    """One raw frame (uint16 DN) from the expected electrons per pixel: steps 2–5 of the module, then
    the firmware's row/column noise (drawn after the pixel noise, so frames without it are unchanged)
    and its processing (:func:`ptc.simulate.firmware.apply_firmware`; ``dark_mean_e`` is the frame's
    expected mean dark signal, for black clamping)."""
    electrons = rng.poisson(expected_e).astype(np.float64)
    np.minimum(electrons, profile.full_well_e, out=electrons)
    electrons += rng.normal(0.0, profile.read_noise_e, electrons.shape)
    if firmware.row_noise_e > 0.0:
        electrons += rng.normal(0.0, firmware.row_noise_e, (electrons.shape[0], 1))
    if firmware.column_noise_e > 0.0:
        electrons += rng.normal(0.0, firmware.column_noise_e, (1, electrons.shape[1]))
    rows, cols = profile.period
    black_dn = np.tile(pr.black_map_dn(profile), (profile.height // rows, profile.width // cols))
    signal_dn = electrons / profile.gain_e_per_dn + black_dn
    np.floor(signal_dn + 0.5, out=signal_dn)
    np.clip(signal_dn, 0, profile.white_level_dn, out=signal_dn)
    if firmware.active:
        signal_dn = apply_firmware(signal_dn, firmware, black_dn, profile.period, profile.white_level_dn,
                                   dark_mean_e / profile.gain_e_per_dn)
    return signal_dn.astype(np.uint16)


def frame_info(profile: pr.Profile, scene: str, index: int, firmware: Firmware = Firmware()) -> FrameInfo:
    """The FrameInfo of frame ``index`` of a burst; frames are one exposure (at least 1 s) apart. The
    levels and bit depth are the file's (after ``firmware``)."""
    cfa_channels, channel_names = pr.layout(profile)
    interval_s = max(1, math.ceil(profile.exposure_s))
    black, white = file_levels(firmware, pr.black_map_dn(profile), float(profile.white_level_dn))
    return FrameInfo(
        path=f"sim:{profile.name}:{scene}#{index}",
        format="sim",
        width=profile.width,
        height=profile.height,
        cfa_pattern=profile.cfa_pattern,
        cfa_channels=cfa_channels,
        channel_names=channel_names,
        black_level_dn=tuple(tuple(float(v) for v in row) for row in black),
        white_level_dn=float(white),
        bits_per_sample=min(16, profile.bits + int(math.ceil(math.log2(firmware.bit_scale)))),
        iso=float(profile.iso),
        exposure_s=float(profile.exposure_s),
        temperature_c=profile.temperature_c,
        camera=f"{profile.camera_make} {profile.camera_model}",
        timestamp=(FIRST_FRAME_TIME + dt.timedelta(seconds=index * interval_s)).isoformat(),
        notes=("simulated by ptc.simulate",),
    )


class Burst(Sequence):
    """A burst whose frames are made on demand, one at a time, in any order.

    Only the expected light and dark signal maps are held (two float64 frames); ``burst[i]``
    draws frame *i* from its own random stream, so it is the same each time it is asked for.
    """

    def __init__(self, profile: pr.Profile, scene: str, seed: int, light_e: np.ndarray,
                 dark_e: np.ndarray, factors: np.ndarray, firmware: Firmware = Firmware()):
        self.profile, self.scene, self.seed, self.firmware = profile, scene, seed, firmware
        self._light_e, self._dark_e, self._factors = light_e, dark_e, factors
        self._dark_mean_e = float(np.mean(dark_e))

    def __len__(self) -> int:
        return len(self._factors)

    def __getitem__(self, index: int) -> Frame:
        position = range(len(self))[operator.index(index)]
        expected_e = self._light_e * self._factors[position] + self._dark_e
        if position == self.firmware.dropout_frame:
            start, stop = self.firmware.dropout_rows
            expected_e[start:stop] = 0.0
        pixels = capture(self.profile, expected_e, stream_rng(self.seed, NOISE_STREAM, position), self.firmware,
                         self._dark_mean_e)
        return Frame(info=frame_info(self.profile, self.scene, position, self.firmware), pixels=pixels)


@dataclass(frozen=True)
class Truth:
    """What a burst was made from: the values a photon-transfer analysis should recover.

    Attributes
    ----------
    gain_e_per_dn : K, e-/DN.
    read_noise_e, read_noise_dn : analog read noise, e- rms and DN rms (= read_noise_e / K,
        quantization excluded).
    quantization_variance_dn2 : 1/12 DN², the variance rounding adds.
    full_well_e : the well's capacity, e-.
    saturation_dn : where the data clip, per CFA position: ``min(white, black + full_well / K)``.
    saturation_capacity_e : electrons at which the output clips: ``min(full_well, (white − black)·K)``
        (smallest over CFA positions).
    noise_floor_e : ``sqrt(read_noise_e² + K²/12)``, the no-light temporal noise in e-.
    dynamic_range_stops : ``log2(saturation_capacity_e / noise_floor_e)``.
    normalized_a, normalized_b : the chapter's affine constants for a signal in [0, 1]
        (1 at saturation): ``1 / saturation_capacity_e`` and ``(read_noise_e / saturation_capacity_e)²``.
    dark_current_e_per_s, dark_signal_e : mean dark current of normal pixels and its charge per
        exposure (e-).
    dsnu_fraction, prnu_fraction : relative sd of dark current and of sensitivity.
    hot_pixel_rate_e_per_s, hot_pixel_count, hot_pixel_positions : the hot pixels' extra dark
        current and where they are, as (row, column).
    illumination_factors, drift : per-frame illumination factor (capture order) and its sd.
    black_level_dn, white_level_dn, cfa_pattern, exposure_s, iso : as written into every frame.
    scene, scene_params, n_frames, seed : how the burst was made.
    profile : the whole profile.
    firmware : what the camera's firmware did (:class:`ptc.simulate.firmware.Firmware`, all off by default).
    file_gain_e_per_dn : electrons per DN of the file, K / (digital gain · bit scale).
    file_read_noise_dn : read noise in file DN (quantization excluded), before raw NR.
    """

    gain_e_per_dn: float
    read_noise_e: float
    read_noise_dn: float
    quantization_variance_dn2: float
    full_well_e: float
    saturation_dn: tuple[tuple[float, ...], ...]
    saturation_capacity_e: float
    noise_floor_e: float
    dynamic_range_stops: float
    normalized_a: float
    normalized_b: float
    dark_current_e_per_s: float
    dark_signal_e: float
    dsnu_fraction: float
    prnu_fraction: float
    hot_pixel_rate_e_per_s: float
    hot_pixel_count: int
    hot_pixel_positions: tuple[tuple[int, int], ...]
    illumination_factors: tuple[float, ...]
    drift: float
    black_level_dn: tuple[tuple[float, ...], ...]
    white_level_dn: float
    cfa_pattern: str
    exposure_s: float
    iso: float
    scene: str
    scene_params: dict
    n_frames: int
    seed: int
    profile: pr.Profile
    firmware: Firmware = field(default_factory=Firmware)
    file_gain_e_per_dn: float = 0.0
    file_read_noise_dn: float = 0.0

    def to_dict(self) -> dict:
        """The truth as plain JSON-ready data (the profile as a nested object)."""
        return asdict(self)

    def to_json(self) -> str:
        """The truth as indented JSON text."""
        return json.dumps(self.to_dict(), indent=2, ensure_ascii=False) + "\n"


def burst_truth(profile: pr.Profile, scene: str, scene_params: dict, seed: int, drift: float,
                factors: np.ndarray, pattern: SensorPattern, firmware: Firmware = Firmware()) -> Truth:
    """The :class:`Truth` of a burst made by :func:`simulate_burst`."""
    a, b = pr.normalized_affine(profile)
    file_gain = profile.gain_e_per_dn / (firmware.digital_gain * firmware.bit_scale)
    return Truth(
        gain_e_per_dn=profile.gain_e_per_dn,
        read_noise_e=profile.read_noise_e,
        read_noise_dn=profile.read_noise_e / profile.gain_e_per_dn,
        quantization_variance_dn2=QUANTIZATION_VARIANCE_DN2,
        full_well_e=profile.full_well_e,
        saturation_dn=tuple(tuple(float(v) for v in row) for row in pr.saturation_dn(profile)),
        saturation_capacity_e=pr.saturation_capacity_e(profile),
        noise_floor_e=pr.noise_floor_e(profile),
        dynamic_range_stops=pr.dynamic_range_stops(profile),
        normalized_a=a,
        normalized_b=b,
        dark_current_e_per_s=profile.dark_current_e_per_s,
        dark_signal_e=profile.dark_current_e_per_s * profile.exposure_s,
        dsnu_fraction=profile.dsnu_fraction,
        prnu_fraction=profile.prnu_fraction,
        hot_pixel_rate_e_per_s=profile.hot_pixel_rate_e_per_s,
        hot_pixel_count=len(pattern.hot_pixels),
        hot_pixel_positions=tuple((int(r), int(c)) for r, c in pattern.hot_pixels),
        illumination_factors=tuple(float(f) for f in factors),
        drift=drift,
        black_level_dn=tuple(tuple(float(v) for v in row) for row in profile.black_level_dn),
        white_level_dn=float(profile.white_level_dn),
        cfa_pattern=profile.cfa_pattern,
        exposure_s=profile.exposure_s,
        iso=profile.iso,
        scene=scene,
        scene_params=dict(scene_params),
        n_frames=len(factors),
        seed=seed,
        profile=profile,
        firmware=firmware,
        file_gain_e_per_dn=file_gain,
        file_read_noise_dn=profile.read_noise_e / file_gain,
    )


def simulate_burst(profile: pr.Profile, scene: str = "ramp", n_frames: int = 16, seed: int = 0,
                   drift: float = 0.0, firmware: Firmware = Firmware(), **scene_params) -> tuple[Burst, Truth]:
    """A lazily generated burst of ``n_frames`` raw frames of a static scene, and its truth.

    Parameters
    ----------
    profile : the sensor and its settings.
    scene : ``"ramp"``, ``"flat"`` or ``"dark"`` (see :mod:`ptc.simulate.scene`).
    n_frames : frames in the burst.
    seed : non-negative integer; the sensor's fixed pattern and every frame derive from it.
    drift : relative sd of the per-frame illumination factor (0 = steady light), at most 0.1.
    firmware : what the camera does to the ADC's output (:class:`ptc.simulate.firmware.Firmware`).
    **scene_params : passed to the scene, e.g. ``level`` (fraction of the saturation capacity).

    Raises
    ------
    InputError : unknown scene or parameter, n_frames < 1, negative seed, drift out of range.
    """
    if n_frames < 1 or seed < 0 or not 0 <= drift <= MAX_DRIFT:
        raise InputError(None, f"need n_frames ≥ 1, seed ≥ 0 and 0 ≤ drift ≤ {MAX_DRIFT} "
                               f"(got {n_frames}, {seed}, {drift})")
    shape = (profile.height, profile.width)
    pattern = sensor_pattern(profile, seed)
    light_e = scene_electrons(scene, shape, pr.saturation_capacity_e(profile), **scene_params) * (1.0 + pattern.prnu)
    factors = illumination_factors(seed, n_frames, drift)
    burst = Burst(profile, scene, seed, light_e, dark_electrons(profile, pattern), factors, firmware)
    return burst, burst_truth(profile, scene, scene_params, seed, drift, factors, pattern, firmware)
