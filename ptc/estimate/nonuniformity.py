"""Row, column and pixel parts of a spatial non-uniformity (EMVA 1288 Release 4), with standard errors.

An averaged stack ⟨y⟩ of L frames, M rows × N columns, is taken as y[m, n] = μ + r[m] + c[n] + p[m, n]
+ e[m, n]: a row part, a column part, a pixel part and the temporal noise the average keeps (per-pixel
variance σ²[m, n]/L). EMVA 1288 Release 4 splits the spatial variance s²_y = s²_row + s²_col + s²_pixel
from the variance of the row means (each averaged over the columns) and of the column means (averaged over
the rows), with the temporal part and the share of the pixel part those means still carry removed. ptc
computes the same split as a two-way analysis of variance without replication:

    MS_res   = Σ (y − ȳ[m] − ȳ[n] + ȳ)² / ((M − 1)(N − 1))      (pixel + temporal part)
    s²_row   = var(ȳ[m], ddof = 1) − MS_res / N
    s²_col   = var(ȳ[n], ddof = 1) − MS_res / M
    s²_pixel = MS_res − ⟨σ²⟩ / L

each unbiased under the model; the reference implementation's formulas (``Results1288.s_2_y_row`` etc.)
agree with them to O(1/(MN)). Pixels left out (defects) are not used: row and column means are over the
kept pixels, rows or columns without any are dropped.

Standard errors treat rows, columns and pixels as samples of their populations, as the block bootstrap
of the totals does: the variance of a sample variance of n values, μ₄/n − s⁴(n − 3)/(n(n − 1)), from the
sample's own kurtosis (so a heavy-tailed DSNU gets its larger error), for the row and the column means
and for the residuals (n = the residual degrees of freedom); the temporal part's error is
2⟨σ²/L⟩²/((L − 1)·pixels).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class VarianceSplit:
    """Row, column and pixel variances of an averaged image (image units², temporal part removed), their
    standard errors, and the kept pixel count."""

    variance: tuple[float, float, float]
    stderr: tuple[float, float, float]
    n_pixels: int

    def scaled(self, factor: float) -> VarianceSplit:
        """The split of the image times ``factor`` (variances × factor²)."""
        f2 = factor * factor
        return VarianceSplit(tuple(v * f2 for v in self.variance), tuple(s * f2 for s in self.stderr), self.n_pixels)

    def minus(self, other: VarianceSplit) -> VarianceSplit:
        """This split less an independent one (e.g. a flat's less its dark's), errors in quadrature."""
        return VarianceSplit(tuple(a - b for a, b in zip(self.variance, other.variance)),
                             tuple(math.hypot(a, b) for a, b in zip(self.stderr, other.stderr)), self.n_pixels)


def variance_error2(variance: float, deviations: np.ndarray, n: int) -> float:
    """Squared standard error of a sample variance ``variance`` of ``n`` independent values whose
    deviations from their mean are ``deviations``: s⁴(κ/n − (n − 3)/(n(n − 1))), κ = m₄/m₂² their
    kurtosis (3 for a Gaussian: 2s⁴/(n − 1)); at least 0."""
    m2, m4 = float(np.mean(deviations ** 2)), float(np.mean(deviations ** 4))
    kurtosis = m4 / (m2 * m2) if m2 > 0 else 3.0
    return max(variance * variance * (kurtosis / n - (n - 3) / (n * (n - 1))), 0.0)


def line_means(image: np.ndarray, keep: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """Means of the kept pixels along ``axis`` (axis 1: one per row) and their counts; lines without kept
    pixels give NaN."""
    counts = keep.sum(axis=axis)
    sums = np.where(keep, image, 0.0).sum(axis=axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        return sums / counts, counts


def split_variance(image: np.ndarray, temporal: np.ndarray, n_frames: int,
                   keep: np.ndarray | None = None) -> VarianceSplit:
    """The row, column and pixel variances (module docstring) of an averaged image.

    image : the averaged stack (any unit, e.g. DN).  temporal : per-pixel temporal variance of the
    average (unit²: the frames' variance / L).  n_frames : L (≥ 2), for the temporal part's error.
    keep : pixels to use (default all).
    """
    image = np.asarray(image, dtype=np.float64)
    keep = np.ones(image.shape, bool) if keep is None else keep
    rows, row_n = line_means(image, keep, 1)
    columns, column_n = line_means(image, keep, 0)
    used_rows, used_columns = row_n > 0, column_n > 0
    grand = float(image[keep].mean())
    residual = (image - np.nan_to_num(rows)[:, None] - np.nan_to_num(columns)[None, :] + grand)[keep]
    n = residual.size
    dof = n - int(used_rows.sum()) - int(used_columns.sum()) + 1
    ms_res = float(np.sum(residual ** 2)) / dof
    ms_res_var = variance_error2(ms_res, residual, dof)
    t = temporal[keep]
    t_mean = float(np.mean(t))
    t_var = 2.0 * float(np.mean(t * t)) / (n_frames - 1) / n
    parts = []
    for means, counts in ((rows[used_rows], row_n[used_rows]), (columns[used_columns], column_n[used_columns])):
        share = float(np.mean(1.0 / counts))
        spread = float(np.var(means, ddof=1))
        parts.append((spread - ms_res * share,
                      math.sqrt(variance_error2(spread, means - means.mean(), means.size) + share * share * ms_res_var)))
    parts.append((ms_res - t_mean, math.sqrt(ms_res_var + t_var)))
    return VarianceSplit(tuple(v for v, _ in parts), tuple(s for _, s in parts), n)


def pooled(splits: list[VarianceSplit]) -> VarianceSplit:
    """Splits of several images (e.g. the CFA planes of one channel) averaged with weights by pixel count,
    errors taken independent."""
    w = np.array([s.n_pixels for s in splits], dtype=np.float64)
    w /= w.sum()
    variance = np.array([s.variance for s in splits])
    stderr = np.array([s.stderr for s in splits])
    return VarianceSplit(tuple(float(v) for v in w @ variance), tuple(float(s) for s in np.sqrt(w ** 2 @ stderr ** 2)),
                         int(sum(s.n_pixels for s in splits)))
