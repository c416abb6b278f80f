"""Temporal row and column noise, and row bands of a frame that disagree with the rest of the burst.

From the row and column sums per CFA position and segment (:mod:`ptc.accumulate.probe`). For rows
(columns alike), with M[f, r] the mean of a segment of plane row r in frame f over its C pixels:

1. residuals R = M − M of the first frame, less, within each cell of consecutive rows, the frame's
   mean (a frame offset); their temporal variance per row (the fixed row pattern cancels) has
   (N − 1)(rows per cell − 1) degrees of freedom per cell;
2. illumination drift moves every row by its signal × the frame's factor: Var(factor) × the spread
   of the rows' signal in the cell is subtracted;
3. the variance left, V = σ_row² + (v̄ − σ_row²)/C, with v̄ the mean temporal variance of a pixel (which
   holds σ_row² too), so σ_row² = (V − v̄/C)/(1 − 1/C), Var(V) ≈ 2V²/dof — per segment of the rows
   and group of lines (C pixels each), the cells combined with weights 1/Var (the darker count most).

Input-referred: row_noise_e = σ_row·K. Row noise stays part of the total read noise (the fit's b);
this is the part common to a row. A row band of one frame whose residuals all lie beyond
``band_z`` robust σ (combined over the CFA positions) is a frame that disagrees (``frame_inconsistent``).
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from ptc.accumulate.moments import ExactMoments
from ptc.accumulate.probe import ProbeRecord
from ptc.core.findings import Finding
from ptc.estimate.compiled import block_variance_kernel, exact_sums, in_float

#: No pixel's variance is taken below rounding's (a constant patch of the scene), DN².
QUANTIZATION_FLOOR_DN2 = 1.0 / 12.0


@dataclass(frozen=True)
class RowColumnParameters:
    """Thresholds (recorded in the result).

    z : row (column) noise is a finding when its variance exceeds this many standard errors …
    min_fraction : … and row_noise_e exceeds this fraction of the read noise.
    band_z : a row of a frame disagrees when its residual, combined over CFA positions, exceeds this many
        robust σ (1.4826 × the median absolute residual of all rows and frames) …
    band_rows : … in at least this many consecutive plane rows (a band) …
    max_band_share : … and at most this share of the rows (more is a whole frame that differs).
    group_gap : the frames' band levels split into two groups whose gap is at least this many times the
        larger group's spread (:func:`odd_frames`).
    """

    z: float = 5.0
    min_fraction: float = 0.05
    band_z: float = 8.0
    band_rows: int = 4
    max_band_share: float = 0.5
    group_gap: float = 3.0


@dataclass
class LineNoise:
    """Temporal line noise of one direction per CFA position: σ² (DN²) and its standard error."""

    variance_dn2: np.ndarray
    stderr_dn2: np.ndarray


def line_residuals(sums: np.ndarray, keep: np.ndarray | None = None) -> np.ndarray:
    """Per frame and line (n_frames, lines): line sums less the line's median over frames (so one odd
    frame does not mark the others), less each frame's least-squares line in that median signal, fitted
    to the lines in ``keep`` (n_frames, lines; all when None)."""
    values = sums.astype(np.float64)
    burst = np.median(values, axis=0)
    residual = values - burst
    design = np.column_stack([np.ones_like(burst), burst - burst.mean()])
    keep = np.ones(residual.shape, dtype=bool) if keep is None else keep
    for f in range(residual.shape[0]):
        coef, *_ = np.linalg.lstsq(design[keep[f]], residual[f, keep[f]], rcond=None)
        residual[f] -= design @ coef
    return residual


def line_noise(scatter: np.ndarray, n_frames: int, n_pixels: int, block_variance_dn2: np.ndarray,
               mean: np.ndarray, drift_variance: np.ndarray,
               limits: tuple[float, float] = (-np.inf, np.inf)) -> LineNoise:
    """σ² of the per-frame line offsets (DN²) for each CFA position.

    ``scatter`` (positions, lines, segments) holds Σ over ``n_frames`` frames of each segment sum's squared
    residual (:mod:`ptc.accumulate.probe`: each cell's frame offset removed), ``n_pixels`` per segment. Each cell (a group of consecutive lines × a segment) gives an estimate,
    combined with weights 1/SE² — the darkest cells, where the pixels' own noise is least, count most
    (weights from the model, not from the cells' own noisy variances, which would favour the cells that
    came out low). ``block_variance_dn2`` (positions, groups, segments) is each cell's mean temporal
    pixel variance. Illumination drift moves each line by its signal times the frame's factor: its part,
    Var(factor) × the spread of the lines' signal within the cell (from the
    sums' means over frames, ``mean``), is subtracted; ``drift_variance`` is Var(factor) per position.
    Cells whose lines' mean pixel level leaves ``limits`` (raw DN) are left out: clipping there removes
    the noise, line noise too.
    """
    n_positions, n_lines, n_segments = scatter.shape
    size = n_lines // n_segments
    dof = max((n_frames - 1) * (size - 1), 1)
    cells = scatter.reshape(n_positions, n_segments, size, n_segments)
    signal = mean[:, :size * n_segments].reshape(n_positions, n_segments, size, n_segments)
    spread = np.var(signal, axis=2, ddof=1) / float(n_pixels) ** 2
    v = cells.sum(axis=2) / dof / float(n_pixels) ** 2 - drift_variance[:, None, None] * spread
    level = signal / float(n_pixels)
    clear = (level.min(axis=2) > limits[0]) & (level.max(axis=2) < limits[1])
    shrink = 1.0 - 1.0 / n_pixels
    variance, stderr = np.zeros(n_positions), np.zeros(n_positions)
    for p in range(n_positions):
        own = np.maximum(np.nan_to_num(block_variance_dn2[p]), QUANTIZATION_FLOOR_DN2) / n_pixels
        each = (v[p] - own) / shrink
        line = 0.0
        for _ in range(2):  # weights from the model: own noise + the line variance found so far
            se = math.sqrt(2.0 / dof) * (own + max(line, 0.0)) / shrink
            weights = np.where(clear[p], 1.0 / se ** 2, 0.0)
            if not weights.any():
                variance[p], stderr[p] = math.nan, math.nan
                break
            line = float(np.sum(weights * each) / np.sum(weights))
        else:
            variance[p] = line
            stderr[p] = float(1.0 / math.sqrt(np.sum(weights)))
    return LineNoise(variance, stderr)


def block_variances(moments, period: tuple[int, int], blocks: int, threads: int = 2) -> np.ndarray:
    """Each CFA position's mean temporal pixel variance (DN²) in ``blocks`` × ``blocks`` blocks of its plane
    (row groups × column groups): (positions, blocks, blocks). The positions in ``threads`` threads."""
    rows, cols = period
    positions = [(r, c) for r in range(rows) for c in range(cols)]
    with ThreadPoolExecutor(max_workers=threads) as pool:
        return np.array(list(pool.map(lambda position: position_block_variances(moments, position, period, blocks),
                                      positions)))


def position_block_variances(moments, position: tuple[int, int], period: tuple[int, int], blocks: int) -> np.ndarray:
    """:func:`block_variances` of one CFA position: one compiled pass over exact integer sums where it is loaded
    (:func:`ptc.estimate.fused.block_variances_of`: the same floats), else the plane's variance and
    :func:`block_means`."""
    (r, c), (rows, cols) = position, period
    plane = moments.subset(np.s_[r::rows, c::cols])
    h, w = plane.shape[0] // blocks, plane.shape[1] // blocks
    sums = exact_sums(moments) if h and w else None
    kernel = None if sums is None else block_variance_kernel(sums)
    if kernel is not None:
        out = np.empty((blocks, blocks))
        kernel(*sums, in_float(moments), r, c, rows, cols, h, w, out)
        return out / (h * w)
    variance = plane.variance()
    cells = variance[:h * blocks, :w * blocks].reshape(blocks, h, blocks, w)
    return block_means(cells) if isinstance(moments, ExactMoments) else np.nanmean(cells, axis=(1, 3))


def block_means(cells: np.ndarray) -> np.ndarray:
    """``np.nanmean(cells, axis=(1, 3))`` of finite ``cells`` (blocks, h, blocks, w), the same floats without
    its NaN mask: the same sum of a contiguous copy (nanmean sums one), over the same count."""
    return np.sum(np.ascontiguousarray(cells), axis=(1, 3)) / (cells.shape[1] * cells.shape[3])


def noise_e(variance_dn2: float, stderr_dn2: float, gain_e_per_dn: float) -> tuple[float, float]:
    """σ·K and its standard error (e-) from σ² (DN²); a negative σ² gives 0 ± √SE·K."""
    if variance_dn2 <= 0:
        return 0.0, math.sqrt(stderr_dn2) * gain_e_per_dn
    sigma = math.sqrt(variance_dn2)
    return sigma * gain_e_per_dn, stderr_dn2 / (2.0 * sigma) * gain_e_per_dn


def line_finding(code: str, what: str, variance_dn2: float, stderr_dn2: float, gain: float, read_noise_e: float,
                 params: RowColumnParameters) -> Finding | None:
    """``row_noise`` / ``column_noise`` when the line variance is significant and not negligible."""
    value, se = noise_e(variance_dn2, stderr_dn2, gain)
    if variance_dn2 < params.z * stderr_dn2 or value < params.min_fraction * read_noise_e:
        return None
    return Finding(code, f"temporal {what} noise {value:.3g} ± {se:.2g} e- (per-frame {what} offsets), part of the "
                         f"read noise {read_noise_e:.3g} e-", {f"{what}_noise_e": value, "stderr_e": se})


def inconsistent_bands(probe: ProbeRecord, paths: list[str], params: RowColumnParameters) -> list[dict]:
    """Row bands of single frames that disagree with the burst: [{frame, path, rows (start, stop),
    deviation_sigma, band_mean_dn, others_mean_dn}], rows in frame coordinates, the band's mean raw level
    in that frame and in the frames not named (:func:`odd_frames`). Looks at the frames whose row sums the probe kept (the
    first ones, as many as one frame's memory holds)."""
    return row_bands_of(probe.row_sums, probe.period, probe.segment_pixels[0] * probe.row_scatter.shape[2], paths,
                        params)


def row_bands_of(whole_rows: np.ndarray, period: tuple[int, int], row_pixels: int, paths: list[str],
                 params: RowColumnParameters) -> list[dict]:
    """:func:`inconsistent_bands` of (frames, CFA positions, plane rows) row sums of ``row_pixels`` pixels
    each (row means: 1), of the frames ``paths`` in order."""
    n_frames = whole_rows.shape[0]
    if n_frames < 3:
        return []
    keep = None
    for robust in (True, False):  # first each frame's median offset, then its line fitted without the rows
        z = np.zeros(whole_rows.shape[::2])  # that stood out
        for p in range(whole_rows.shape[1]):
            if robust:
                residual = whole_rows[:, p] - np.median(whole_rows[:, p], axis=0)
                residual = residual - np.median(residual, axis=1, keepdims=True)
            else:
                residual = line_residuals(whole_rows[:, p], keep)
            scale = 1.4826 * np.median(np.abs(residual))
            z += residual / max(scale, np.finfo(float).tiny)
        z /= math.sqrt(whole_rows.shape[1])
        keep = np.abs(z) <= params.band_z
        keep[keep.sum(axis=1) < 3] = True
    flagged = np.abs(z) > params.band_z
    bands = []
    for start, stop in runs(flagged.any(axis=0)):
        if not params.band_rows <= stop - start <= params.max_band_share * whole_rows.shape[2]:
            continue  # too short to be a band, or most of the frame (motion, another exposure)
        pixels = (stop - start) * whole_rows.shape[1] * row_pixels
        level = whole_rows[:, :, start:stop].sum(axis=(1, 2)).astype(np.float64) / max(pixels, 1)
        odd = odd_frames(level, params.group_gap)
        if not odd or len(odd) > n_frames - 2:
            continue  # no two clear groups (a scene that moved), or too few frames would be left
        others = float(np.mean(np.delete(level, odd)))
        for f in odd:
            bands.append({"frame": int(f), "path": paths[f], "rows": [start * period[0], stop * period[0]],
                          "deviation_sigma": float(np.mean(z[f, start:stop])), "band_mean_dn": float(level[f]),
                          "others_mean_dn": others})
    return bands


def odd_frames(level: np.ndarray, group_gap: float) -> list[int]:
    """Of the frames' levels in a band that disagrees, the frames that are wrong: the frames are split
    at the largest gap between their sorted levels; the lower group lacks signal (signal only adds: a
    readout that loses charge or dark signal leaves a deficit) and is named — unless the higher group
    is a single frame among four or more (one frame's excess: a light leak, a satellite), named instead.
    No frame is named unless the gap is ``group_gap`` times the larger group's spread (levels that
    change from frame to frame, as in a scene that moves, are not two groups)."""
    order = np.argsort(level, kind="stable")
    gaps = np.diff(level[order])
    cut = int(np.argmax(gaps)) + 1
    low, high = order[:cut], order[cut:]
    spread = max(float(np.ptp(level[low])), float(np.ptp(level[high])))
    if gaps[cut - 1] <= group_gap * spread:
        return []
    return sorted((high if len(high) == 1 and len(level) >= 4 else low).tolist())


def runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of each run of True."""
    edges = np.diff(np.concatenate([[0], flags.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist()))


def band_finding(bands: list[dict], left_out: bool, within: str = "the burst",
                 kept: str = "the frames cannot be read again") -> Finding | None:
    """``frame_inconsistent`` naming the frames and rows (disagreeing with ``within``), and whether they
    were left out (if not, why: ``kept``)."""
    if not bands:
        return None
    names = "; ".join(f"{b['path']} rows {b['rows'][0]}–{b['rows'][1]}" for b in bands)
    action = "left out" if left_out else f"NOT left out ({kept})"
    return Finding("frame_inconsistent", f"{len({b['frame'] for b in bands})} frame(s) disagree with {within} in a "
                                         f"row band ({names}): {action}",
                   {"bands": bands, "left_out": left_out})
