"""CFA geometry: which pixels of a frame belong to which colour channel, and their black levels."""

from __future__ import annotations

import numpy as np

from ptc.ingest.frame import FrameInfo


def channel_positions(info: FrameInfo) -> list[list[tuple[int, int]]]:
    """For each channel (in ``info.channel_names`` order), the tile positions (row, col) it occupies."""
    positions: list[list[tuple[int, int]]] = [[] for _ in info.channel_names]
    for r, row in enumerate(info.cfa_channels):
        for c, channel in enumerate(row):
            positions[channel].append((r, c))
    return positions


def channel_values(array: np.ndarray, info: FrameInfo, channel: int) -> np.ndarray:
    """The values of one channel's pixels, 1-D (a strided view's copy per tile position)."""
    rows, cols = info.period
    parts = [array[r::rows, c::cols].reshape(-1) for r, c in channel_positions(info)[channel]]
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


def channel_black_dn(info: FrameInfo, channel: int) -> np.ndarray:
    """Black level (DN) of each value returned by :func:`channel_values`, for the same channel."""
    rows, cols = info.period
    height, width = info.height, info.width
    parts = []
    for r, c in channel_positions(info)[channel]:
        count = len(range(r, height, rows)) * len(range(c, width, cols))
        parts.append(np.full(count, info.black_level_dn[r][c], dtype=np.float64))
    return np.concatenate(parts)


def mean_channel_black_dn(info: FrameInfo, channel: int) -> float:
    """The mean black level of a channel's tile positions, in DN."""
    return float(np.mean([info.black_level_dn[r][c] for r, c in channel_positions(info)[channel]]))
