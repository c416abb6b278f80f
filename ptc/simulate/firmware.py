"""What camera firmware does to the ADC's output before it reaches the raw file (simulated).

A :class:`Firmware` (frozen, recorded in truth.json) lists the behaviours; :func:`apply_firmware` turns
one frame of ADC codes into the file's values, in this order:

1. raw noise reduction: each CFA plane blended with its 3×3 box blur, ``(1 − w)·x + w·blur(x)``, rounded;
2. black clamping: the frame's expected mean dark signal × ``black_clamp`` subtracted (the camera
   re-centres black; above 1 the dark mean falls as the exposure grows);
3. digital gain: ``black + round(m·(x − black))`` (an ISO above the analog maximum);
4. black clipping: black subtracted and the result clipped at 0 (black level 0 in the file);
5. a lossy tone curve: each value's signal above black replaced by the nearest of ~700 levels (14-bit)
   whose steps grow like √level, 1 DN up to ~17 DN (Nikon-style lossy NEF);
6. bit-depth scaling: every value (and the levels) multiplied by ``bit_scale`` (12-bit data in 16 bits);
7. early white clipping at ``white_clip_dn`` (file DN).

Row and column noise (per-frame offsets, e-) are added to the electrons in :func:`ptc.simulate.capture.capture`;
a dropout band (rows of one frame without signal) in :class:`ptc.simulate.capture.Burst`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from ptc.core.errors import InputError

#: Step of the lossy curve at level L: max(1, round(LOSSY_STEP_SCALE·√L)) — about 700 levels over 14 bits.
LOSSY_STEP_SCALE = 0.366


@dataclass(frozen=True)
class Firmware:
    """The firmware behaviours of a simulated camera (all off by default).

    raw_nr : weight w of the 3×3 box blur blended into each CFA plane (0 = off, ≤ 1).
    black_clamp : fraction of the frame's expected mean dark signal the camera subtracts (0 = off).
    digital_gain : multiplier of the signal above black after the ADC (1 = off).
    black_clip : subtract black and clip at 0; the file's black level is 0.
    lossy : replace values by the levels of a lossy tone curve (:data:`LOSSY_STEP_SCALE`).
    bit_scale : integer factor the file's values (and levels) are multiplied by (1 = off).
    white_clip_dn : the file's values clip here (file DN, below its white level; None = off).
    row_noise_e, column_noise_e : sd of the per-frame offset of each row / column, e-.
    dropout_frame, dropout_rows : in this frame (index), the rows [start, stop) carry no signal (light
        and dark current), only read noise.
    """

    raw_nr: float = 0.0
    black_clamp: float = 0.0
    digital_gain: float = 1.0
    black_clip: bool = False
    lossy: bool = False
    bit_scale: int = 1
    white_clip_dn: int | None = None
    row_noise_e: float = 0.0
    column_noise_e: float = 0.0
    dropout_frame: int | None = None
    dropout_rows: tuple[int, int] = (0, 0)

    def __post_init__(self):
        checks = [(0.0 <= self.raw_nr <= 1.0, f"raw_nr {self.raw_nr} outside [0, 1]"),
                  (self.black_clamp >= 0.0, "black_clamp must be ≥ 0"),
                  (self.digital_gain >= 1.0, f"digital_gain {self.digital_gain} below 1"),
                  (self.bit_scale >= 1, "bit_scale must be ≥ 1"),
                  (self.row_noise_e >= 0.0 and self.column_noise_e >= 0.0, "row/column noise must be ≥ 0"),
                  (self.white_clip_dn is None or self.white_clip_dn > 0, "white_clip_dn must be positive")]
        problem = next((message for ok, message in checks if not ok), None)
        if problem:
            raise InputError("firmware", problem)

    @property
    def active(self) -> bool:
        return self != Firmware()


def lossy_levels(white_dn: int) -> np.ndarray:
    """The levels (DN) of the lossy curve up to ``white_dn``: steps max(1, round(s·√level))."""
    levels = [0]
    while True:
        step = max(1, round(LOSSY_STEP_SCALE * np.sqrt(levels[-1])))
        if levels[-1] + step > white_dn:
            return np.asarray(levels, dtype=np.float64)
        levels.append(levels[-1] + step)


def nearest_level(values: np.ndarray, levels: np.ndarray) -> np.ndarray:
    """Each value replaced by the nearest of ``levels`` (sorted)."""
    upper = np.clip(np.searchsorted(levels, values), 1, len(levels) - 1)
    low, high = levels[upper - 1], levels[upper]
    return np.where(values - low <= high - values, low, high)


def blended_planes(values: np.ndarray, period: tuple[int, int], weight: float) -> np.ndarray:
    """Each CFA plane blended with its 3×3 box blur (edges reflected), rounded to whole DN."""
    out = np.empty_like(values)
    rows, cols = period
    for r in range(rows):
        for c in range(cols):
            plane = values[r::rows, c::cols]
            out[r::rows, c::cols] = (1.0 - weight) * plane + weight * ndimage.uniform_filter(plane, 3, mode="reflect")
    return np.floor(out + 0.5)


def file_levels(firmware: Firmware, black_dn: np.ndarray, white_dn: float) -> tuple[np.ndarray, float]:
    """The black level per CFA position and the white level the file declares (file DN)."""
    black = np.zeros_like(black_dn) if firmware.black_clip else black_dn
    white = white_dn - (black_dn.max() if firmware.black_clip else 0.0)
    if firmware.lossy:
        top = float(black.max())
        white = top + float(lossy_levels(int(white - top))[-1])
    return black * firmware.bit_scale, white * firmware.bit_scale


def apply_firmware(adc_dn: np.ndarray, firmware: Firmware, black_map_dn: np.ndarray, period: tuple[int, int],
                   white_dn: float, dark_mean_dn: float) -> np.ndarray:
    """The file's values (float64, whole DN) of one frame of ADC codes ``adc_dn`` (black included).

    ``black_map_dn`` is the frame-sized black level, ``dark_mean_dn`` the frame's expected mean dark
    signal (for black clamping).
    """
    x = adc_dn
    if firmware.raw_nr > 0.0:
        x = blended_planes(x, period, firmware.raw_nr)
    if firmware.black_clamp > 0.0:
        x = x - np.floor(firmware.black_clamp * dark_mean_dn + 0.5)
    if firmware.digital_gain != 1.0:
        x = black_map_dn + np.floor(firmware.digital_gain * (x - black_map_dn) + 0.5)
    np.clip(x, 0, white_dn, out=x)
    black = black_map_dn
    if firmware.black_clip:
        x = np.maximum(x - black_map_dn, 0.0)
        white_dn = white_dn - float(black_map_dn.max())
        black = np.zeros_like(black_map_dn)
    if firmware.lossy:
        top = float(black.max())
        below = np.arange(-top, 0.0)  # values below black keep their 1-DN steps (the curve starts at black)
        x = black + nearest_level(x - black, np.concatenate([below, lossy_levels(int(white_dn - top))]))
    x = x * firmware.bit_scale
    if firmware.white_clip_dn is not None:
        np.minimum(x, firmware.white_clip_dn, out=x)
    return x
