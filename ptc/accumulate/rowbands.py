"""Per-pixel temporal moments with row-band (rolling-shutter flicker) variance projected out.

A rolling shutter under mains light multiplies every row of a frame by its own factor g_i(y). Subtracting
signal²·Var(g) from each pixel's variance leaves the cross term 2·signal·cov(g, the pixel's noise), whose
scatter under strong bands is several times the shot variance. Instead each pixel's values are regressed
on its row's mean in the same frames (per CFA column phase; the frame itself gives it as it streams past):
the residual variance, with N − 2 degrees of freedom, has neither the bands' variance nor the cross term,
and the global drift goes with them (a frame factor is common to every row).

Streamed, memory O(one frame): per pixel Σd, Σd² (exact integers for integer data) and Σd·e (float64), with
d a value less the first frame's and e its row mean less the first frame's; per row and phase Σe, Σe².

What the row mean's own noise leaves (σ_e² = the row's mean pixel noise / W, W pixels a row; s the pixel's
light, m its row's, both above black; σ² the pixel's noise): the regression leaves (s/m)²·σ_e² of the bands
in (the regressor is noisy) and takes 2(s/m)·σ²/W too many (the pixel is in its own row mean); both are put
right in :meth:`RowRegression.moments` (1/W relative: 0.16 % for 640-pixel rows).
"""

from __future__ import annotations

import numpy as np

from ptc.core.frame import Frame


def phase_row_means(pixels: np.ndarray, period_cols: int) -> np.ndarray:
    """Mean of each row's pixels per CFA column phase, (rows, period_cols), float64 (columns beyond the last
    whole period left out)."""
    rows, cols = pixels.shape
    usable = cols - cols % period_cols
    return pixels[:, :usable].reshape(rows, usable // period_cols, period_cols).mean(axis=1, dtype=np.float64)


class RegressedMoments:
    """Moments whose variance is the residual variance of the row-band regression (module doc): what the
    estimate stage reads (``subset``, ``mean``, ``variance``, ``n_frames``, ``shape``). ``n_frames`` is the
    frames' count less one, so that the N − 2 degrees of freedom of the residual are counted right."""

    def __init__(self, mean: np.ndarray, variance: np.ndarray, n_frames: int):
        self._mean, self._variance = mean, variance
        self.n_frames, self.shape = n_frames, mean.shape

    def subset(self, index) -> RegressedMoments:
        return RegressedMoments(self._mean[index], self._variance[index], self.n_frames)

    def mean(self) -> np.ndarray:
        return self._mean

    def variance(self) -> np.ndarray:
        return self._variance


class RowRegression:
    """Accumulate frames (:meth:`add`) for :meth:`moments` (module doc)."""

    def __init__(self, period_cols: int):
        self.period_cols = period_cols
        self.n_frames = 0
        self.paths: list[str] = []

    def add(self, frame: Frame) -> None:
        pixels = frame.pixels
        rows = phase_row_means(pixels, self.period_cols)
        if self.n_frames == 0:
            self.first, self.first_rows = pixels.copy(), rows
            integer = pixels.dtype.kind in "ui"
            kind = np.int64 if integer else np.float64
            self.sum_d = np.zeros(pixels.shape, dtype=kind)
            self.sum_dd = np.zeros(pixels.shape, dtype=kind)
            self.sum_de = np.zeros(pixels.shape, dtype=np.float64)
            self.sum_e = np.zeros(rows.shape)
            self.sum_ee = np.zeros(rows.shape)
        d = pixels.astype(self.sum_d.dtype) - self.first
        e = rows - self.first_rows
        self.sum_d += d
        self.sum_dd += d * d
        self.sum_de += d * self.expanded(e, pixels.shape[1])
        self.sum_e += e
        self.sum_ee += e * e
        self.n_frames += 1
        self.paths.append(frame.info.path)

    def expanded(self, per_phase: np.ndarray, width: int) -> np.ndarray:
        """A (rows, period_cols) array laid out over a frame's (rows, width) pixels."""
        return np.tile(per_phase, (1, width // self.period_cols + 1))[:, :width]

    def moments(self, black_dn: np.ndarray) -> RegressedMoments:
        """The regressed moments; ``black_dn`` is the frame-shaped black level (DN)."""
        n = self.n_frames
        if n < 3:
            raise ValueError("the row-band regression needs at least 3 frames")
        width = self.first.shape[1]
        phase_width = width // self.period_cols
        mean_d = self.sum_d / n
        var_x = (self.sum_dd - self.sum_d * mean_d) / (n - 1)
        var_e = (self.sum_ee - self.sum_e * self.sum_e / n) / (n - 1)
        cov = (self.sum_de - mean_d * self.expanded(self.sum_e, width)) / (n - 1)
        var_r = self.expanded(var_e, width)
        with np.errstate(invalid="ignore", divide="ignore"):
            beta = np.where(var_r > 0, cov / var_r, 0.0)
        residual = (var_x - beta * cov) * (n - 1) / (n - 2)
        mean = self.first + mean_d
        light = mean - black_dn
        row_light = self.expanded(self.first_rows + self.sum_e / n, width) - \
            self.expanded(phase_row_means(black_dn, self.period_cols), width)
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = np.where(row_light > 0, light / row_light, 0.0)
        noise = self.expanded(phase_row_means(residual, self.period_cols), width) / phase_width  # σ_e²
        residual += 2.0 * ratio * residual / phase_width - ratio * ratio * noise
        return RegressedMoments(mean, residual, n - 1)
