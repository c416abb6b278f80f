"""CFA geometry: which pixels of a frame belong to which colour channel, and their black levels."""

from __future__ import annotations

import numpy as np

from ptc.core.frame import FrameInfo


def channel_positions(info: FrameInfo) -> list[list[tuple[int, int]]]:
    """For each channel (in ``info.channel_names`` order), the tile positions (row, col) it occupies."""
    positions: list[list[tuple[int, int]]] = [[] for _ in info.channel_names]
    for r, row in enumerate(info.cfa_channels):
        for c, channel in enumerate(row):
            positions[channel].append((r, c))
    return positions


def mean_channel_black_dn(info: FrameInfo, channel: int) -> float:
    """The mean black level of a channel's tile positions, in DN."""
    return float(np.mean([info.black_level_dn[r][c] for r, c in channel_positions(info)[channel]]))
