"""Hot and dead pixels of a master dark, with thresholds set by a false-alarm rate.

For P pixels of Gaussian noise, a one-sided cut at k robust σ flags P·(1 − Φ(k)) pixels by chance;
ptc chooses k = Φ⁻¹(1 − FA/P) so that the expected number of false hits is FA (``false_alarm``,
default 1) on each side. On 24 MP that is k ≈ 5.4 (a fixed 3σ cut would flag ~32 000 good pixels).
Centre and scale are robust and per CFA channel: the median and 1.4826 × the median absolute
deviation of the channel's pixels. Hot pixels lie above centre + k·scale, dead pixels below
centre − k·scale. Non-finite pixels of the master are reported as dead.
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass

import numpy as np
from scipy.stats import norm

from ptc.ingest.frame import FrameInfo

MAD_TO_SIGMA = 1.4826  # σ of a normal distribution per unit of median absolute deviation
GOOD, HOT, DEAD = 0, 1, 2  # mask values


@dataclass(frozen=True)
class DefectParameters:
    """false_alarm : expected number of normal pixels flagged by chance, per side (hot, dead)."""

    false_alarm: float = 1.0


@dataclass(frozen=True)
class ChannelLevels:
    """Robust level of one CFA channel of a master: centre and scale (DN), threshold k (in scales)."""

    channel: str
    centre_dn: float
    scale_dn: float
    k: float


@dataclass
class Defects:
    """mask : uint8 per pixel (0 good, 1 hot, 2 dead); levels : per channel; positions in (row, col)."""

    mask: np.ndarray
    levels: list[ChannelLevels]

    @property
    def hot_count(self) -> int:
        """Number of hot pixels."""
        return int(np.count_nonzero(self.mask == HOT))

    @property
    def dead_count(self) -> int:
        """Number of dead pixels."""
        return int(np.count_nonzero(self.mask == DEAD))


def threshold_k(n_pixels: int, false_alarm: float) -> float:
    """The one-sided cut k (in σ) at which ``n_pixels`` Gaussian pixels give ``false_alarm`` hits on average."""
    return float(norm.isf(min(false_alarm / max(n_pixels, 1), 0.5)))


def robust_level(values: np.ndarray) -> tuple[float, float]:
    """Median and MAD-based σ (DN) of the finite values."""
    values = values[np.isfinite(values)]
    if not values.size:
        return float("nan"), float("nan")
    centre = float(np.median(values))
    return centre, MAD_TO_SIGMA * float(np.median(np.abs(values - centre)))


def find_defects(master: np.ndarray, info: FrameInfo, params: DefectParameters = DefectParameters()) -> Defects:
    """Hot and dead pixels of a master frame (DN), per CFA channel of ``info``."""
    mask = np.zeros(master.shape, np.uint8)
    k = threshold_k(master.size, params.false_alarm)
    rows, cols = info.period
    levels = []
    for channel, name in enumerate(info.channel_names):
        tiles = [(r, c) for r in range(rows) for c in range(cols) if info.cfa_channels[r][c] == channel]
        values = np.concatenate([master[r::rows, c::cols].ravel() for r, c in tiles])
        centre, scale = robust_level(values)
        levels.append(ChannelLevels(name, centre, scale, k))
        for r, c in tiles:
            plane = master[r::rows, c::cols]
            view = mask[r::rows, c::cols]
            view[plane > centre + k * scale] = HOT
            view[(plane < centre - k * scale) | ~np.isfinite(plane)] = DEAD
    return Defects(mask, levels)


def defect_table(defects: Defects, master: np.ndarray, info: FrameInfo) -> list[dict]:
    """One record per defect: row, column, channel, kind (hot/dead), value_dn, z (scales from the centre)."""
    rows, cols = np.nonzero(defects.mask)
    period_rows, period_cols = info.period
    channels = np.asarray(info.cfa_channels)[rows % period_rows, cols % period_cols]
    centre = np.array([lv.centre_dn for lv in defects.levels])[channels]
    scale = np.array([lv.scale_dn for lv in defects.levels])[channels]
    values = master[rows, cols].astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = (values - centre) / scale
    return [{"row": int(r), "column": int(c), "channel": info.channel_names[ch],
             "kind": "hot" if defects.mask[r, c] == HOT else "dead",
             "value_dn": round(float(v), 3) if np.isfinite(v) else None,
             "z": round(float(s), 2) if np.isfinite(s) else None}
            for r, c, ch, v, s in zip(rows, cols, channels, values, z)]


def defects_text(records: list[dict], as_json: bool) -> str:
    """The defect records as JSON (a list of objects) or CSV with a header row."""
    if as_json:
        return json.dumps(records, indent=1) + "\n"
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=["row", "column", "channel", "kind", "value_dn", "z"], lineterminator="\n")
    writer.writeheader()
    writer.writerows(records)
    return out.getvalue()
