"""Hot and dead pixels of a master dark (or a flat), with thresholds set by a false-alarm rate.

For P pixels a one-sided cut that a normal pixel passes with probability FA/P flags FA pixels by chance
(``false_alarm``, default 1, on each side). For Gaussian noise that cut is k = Φ⁻¹(1 − FA/P) σ from the
centre: k ≈ 5.4 on 24 MP (a fixed 3σ cut would flag ~32 000 good pixels).

Dark-current maps are not Gaussian: the pixel-to-pixel spread of dark current is right-skewed (gamma,
log-normal), so a Gaussian scale from the median absolute deviation puts the hot cut inside the tail of
the ordinary pixels (a 40 % gamma DSNU: ~300 false hot pixels per 0.3 MP instead of 1). So each side
gets its own tail model, per CFA channel: the quantile curve of the channel's values on that side,
Q(z) at the probabilities Φ(z) for 0 ≤ z ≤ ``tail_fit_z`` (the core, where a defect share of ≲ 0.1 %
barely moves the quantiles), is fitted by least squares with a shifted log-normal

    Q(z) = m + s · (exp(g·z) − 1) / g,        g ≥ 0 (g → 0: the Gaussian m + s·z),

and the cut is that curve extrapolated to z = k: the hot threshold Q(k), the dead threshold the same
on the mirrored values. A second pass repeats the fit on the pixels inside the first cuts (the defects
set aside, the quantile levels corrected for the Φ(−k) share of normal pixels cut on each side) out to
z = min(``tail_refit_z``, k − 1): it extrapolates less far and no longer feels the defects. A log-normal
is fitted exactly, a Gaussian gives g ≈ 0 (the MAD cut), a gamma spread (whose far tail is lighter than
the log-normal its core suggests) a slightly high cut: fewer chance hits than FA (0.5–0.95 × FA in a
Monte Carlo, docs/darks-and-flats.md). A tail is never taken lighter than Gaussian (g ≥ 0). Non-finite
pixels of the master are dead.

The cut always lies inside the data range: a tail model whose cut lies more than ``max_extrapolation``
times as far from the centre as the channel's farthest value on that side (a warm CMOS's long continuum
of warm pixels, which a log-normal of large g extrapolates far beyond any value the sensor can give: the
ZWO ASI120MC-S 100 s darks had a hot cut at 306 377 DN for 16-bit data) is not supported by the data;
that side then falls back to the core's Gaussian cut (the same quantile fit with g = 0), and the level
records it (``hot_fallback``/``dead_fallback``).
"""

from __future__ import annotations

import bisect
import csv
import io
import json
import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from ptc.core.frame import FrameInfo

MAD_TO_SIGMA = 1.4826  # σ of a normal distribution per unit of median absolute deviation
GOOD, HOT, DEAD = 0, 1, 2  # mask values
TAIL_FIT_POINTS = 26  # quantiles per side the tail model is fitted to, evenly spaced in z
MAX_TAIL_SHAPE = 3.0  # largest g tried (a log-normal of log-σ 3: far beyond any dark-current map)


@dataclass(frozen=True)
class DefectParameters:
    """false_alarm : expected number of normal pixels flagged by chance, per side (hot, dead).
    tail_fit_z : first pass: each side's tail model is fitted to the quantiles at Φ(z), 0 ≤ z ≤ tail_fit_z
        (normal units; at 2.5 the top 0.62 % of a side, where a defect share of 0.05 % barely counts).
    tail_refit_z : second pass, on the pixels inside the first pass's cuts (the defects set aside): the
        fit reaches min(tail_refit_z, k − 1), nearer the cut k it extrapolates to.
    max_extrapolation : a side's cut may lie at most this many times as far from the centre as the
        channel's farthest value on that side; beyond, the core's Gaussian cut (g = 0) is used."""

    false_alarm: float = 1.0
    tail_fit_z: float = 2.5
    tail_refit_z: float = 3.5
    max_extrapolation: float = 2.0


@dataclass(frozen=True)
class TailModel:
    """The quantile curve Q(z) = m + s·(exp(g·z) − 1)/g of one side (DN; g = 0: m + s·z) of a channel."""

    m_dn: float
    s_dn: float
    g: float

    def quantile(self, z: float) -> float:
        """Q(z), DN from the centre's side (values mirrored for the dead side)."""
        return float(self.m_dn + self.s_dn * _tail_basis(z, self.g))


@dataclass(frozen=True)
class ChannelLevels:
    """Levels of one CFA channel of a master (DN): median and Gaussian (MAD) scale of the core; the
    cut k (normal units); hot and dead thresholds and the tail shapes g they came from."""

    channel: str
    centre_dn: float
    scale_dn: float
    k: float
    hot_threshold_dn: float
    dead_threshold_dn: float
    hot_tail_g: float = 0.0
    dead_tail_g: float = 0.0
    hot_fallback: bool = False
    dead_fallback: bool = False

    def side_scale_dn(self, hot: bool) -> float:
        """(threshold − centre)/k on one side, DN: the scale in which the cut lies at |z| = k."""
        threshold = self.hot_threshold_dn if hot else self.dead_threshold_dn
        return abs(threshold - self.centre_dn) / self.k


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
    from scipy import special  # not at start-up: a plain `ptc fit` finds no defects

    return float(-special.ndtri(min(false_alarm / max(n_pixels, 1), 0.5)))  # Φ⁻¹(1 − FA/P)


def sorted_quantiles(ordered: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Quantiles at probabilities ``p`` of ascending ``ordered`` values (linear interpolation, as
    ``np.quantile``'s default)."""
    position = np.clip(p, 0.0, 1.0) * (ordered.size - 1)
    low = np.floor(position).astype(np.int64)
    high = np.minimum(low + 1, ordered.size - 1)
    return ordered[low] + (position - low) * (ordered[high].astype(np.float64) - ordered[low])


def sorted_median(ordered: np.ndarray):
    """``np.median`` of ascending values, taken from their middle one or two (the same arithmetic: numpy's
    median is the mean of those), without numpy's selection over all of them."""
    return np.median(ordered[(ordered.size - 1) // 2:ordered.size // 2 + 1])


def robust_level(ordered: np.ndarray) -> tuple[float, float]:
    """Median and MAD-based σ (DN) of ascending finite values.

    The absolute deviations are sorted for their median: they fall then rise along ``ordered``, a shape
    on which numpy's selection (``np.median``) takes ~10× as long as the sort (0.5 s on 12 MP)."""
    centre = float(sorted_quantiles(ordered, np.array([0.5]))[0])
    return centre, MAD_TO_SIGMA * float(sorted_median(np.sort(np.abs(ordered - centre))))


def _tail_basis(z, g: float):
    """(exp(g·z) − 1)/g, and z itself at g = 0."""
    return np.expm1(g * z) / g if g > 0 else z


def _tail_line(z: np.ndarray, q: np.ndarray, g: float) -> tuple[np.ndarray, float]:
    """Least-squares (m, s) of q ≈ m + s·basis(z, g), and the residual sum of squares (DN²)."""
    design = np.column_stack([np.ones_like(z), _tail_basis(z, g)])
    coef = np.linalg.lstsq(design, q, rcond=None)[0]
    return coef, float(np.sum((design @ coef - q) ** 2))


def fit_tail(ordered: np.ndarray, side: int, fit_z: float, trimmed: float = 0.0) -> TailModel:
    """The tail model of one side (+1 upper, −1 lower: of the mirrored values) of ascending ``ordered``
    values (DN): Q(z) fitted to their quantiles at Φ(z) for z evenly spaced over [0, ``fit_z``]; g ≥ 0 by
    a bounded one-dimensional search (to within 1e-5, so a Gaussian comes out as g ≈ 0), m and s linear
    for each g. ``trimmed``: the share of the population known to be cut from each end of ``ordered``,
    so their quantile (Φ(z) − trimmed)/(1 − 2·trimmed) is the population's at Φ(z)."""
    from scipy import special  # not at start-up: a plain `ptc fit` finds no defects

    z = np.linspace(0.0, fit_z, TAIL_FIT_POINTS)
    p = (special.ndtr(z) - trimmed) / (1.0 - 2.0 * trimmed)
    q = side * sorted_quantiles(ordered, p if side > 0 else 1.0 - p)
    from scipy.optimize import minimize_scalar  # scipy.optimize costs ~0.3 s to import: only when cutting

    g = float(minimize_scalar(lambda g: _tail_line(z, q, g)[1], bounds=(0.0, MAX_TAIL_SHAPE), method="bounded").x)
    m, s = _tail_line(z, q, g)[0]
    return TailModel(float(m), float(s), g)


def cuts(ordered: np.ndarray, k: float, fit_z: float, trimmed: float = 0.0,
         limits: tuple[float, float] = (-math.inf, math.inf)) -> tuple[float, float, float, float, bool, bool]:
    """(hot threshold, dead threshold, hot g, dead g, hot fallback, dead fallback) of ascending values (DN):
    each side's tail model (:func:`fit_tail`) at z = k, or the Gaussian (g = 0) fit of the same quantiles
    when that cut lies beyond ``limits`` (lowest dead, highest hot threshold the data support)."""
    from scipy import special  # not at start-up: a plain `ptc fit` finds no defects

    out = []
    for side, limit in ((1, limits[1]), (-1, -limits[0])):
        model = fit_tail(ordered, side, fit_z, trimmed)
        fallback = model.quantile(k) > limit
        if fallback:
            z = np.linspace(0.0, fit_z, TAIL_FIT_POINTS)
            p = (special.ndtr(z) - trimmed) / (1.0 - 2.0 * trimmed)
            q = side * sorted_quantiles(ordered, p if side > 0 else 1.0 - p)
            (m, s_dn), _ = _tail_line(z, q, 0.0)
            model = TailModel(float(m), float(s_dn), 0.0)
        out.append((side * model.quantile(k), model.g, fallback))
    (hot, hot_g, hot_fb), (dead, dead_g, dead_fb) = out
    return hot, dead, hot_g, dead_g, hot_fb, dead_fb


def insertion_index(ordered: np.ndarray, value: float, side: str) -> int:
    """``np.searchsorted(ordered, value, side)`` for a Python float ``value`` (compared in float64, as numpy does),
    by bisection on the ascending values: numpy converts all of float32 ``ordered`` to float64 first (~20 ms on
    12 MP). NaN goes to numpy (it sorts NaN last; bisection would not)."""
    if math.isnan(value):
        return int(np.searchsorted(ordered, value, side))
    return (bisect.bisect_left if side == "left" else bisect.bisect_right)(ordered, value, key=float)


def channel_levels(name: str, values: np.ndarray, k: float, params: DefectParameters) -> ChannelLevels:
    """Centre, MAD scale and the hot/dead thresholds (DN) of one channel's values (module docstring).

    First pass over [0, ``tail_fit_z``]; when the cut k lies far enough out, a second pass over
    [0, min(``tail_refit_z``, k − 1)] on the values inside the first cuts, whose quantiles are corrected
    for the Φ(−k) share of normal pixels the cuts removed on each end."""
    from scipy import special  # not at start-up: a plain `ptc fit` finds no defects

    ordered = values[np.isfinite(values)]  # a copy: sorted in place
    ordered.sort()
    if not ordered.size:
        return ChannelLevels(name, math.nan, math.nan, k, math.nan, math.nan)
    centre, scale = robust_level(ordered)
    limits = (centre - params.max_extrapolation * (centre - float(ordered[0])),
              centre + params.max_extrapolation * (float(ordered[-1]) - centre))
    found = cuts(ordered, k, params.tail_fit_z, limits=limits)
    refit_z = min(params.tail_refit_z, k - 1.0)
    if refit_z > params.tail_fit_z:
        core = ordered[insertion_index(ordered, found[1], "left"):insertion_index(ordered, found[0], "right")]
        found = cuts(core, k, refit_z, float(special.ndtr(-k)), limits)
    return ChannelLevels(name, centre, scale, k, *found)


def find_defects(master: np.ndarray, info: FrameInfo, params: DefectParameters = DefectParameters(),
                 threads: int = 2) -> Defects:
    """Hot and dead pixels of a master frame (DN), per CFA channel of ``info``.

    The channels' levels are found ``threads`` at a time (the sort that dominates releases the GIL)."""
    mask = np.zeros(master.shape, np.uint8)
    k = threshold_k(master.size, params.false_alarm)
    rows, cols = info.period
    channel_tiles = [[(r, c) for r in range(rows) for c in range(cols) if info.cfa_channels[r][c] == channel]
                     for channel in range(len(info.channel_names))]

    def level_of(channel: int) -> ChannelLevels:
        values = np.concatenate([master[r::rows, c::cols].ravel() for r, c in channel_tiles[channel]])
        return channel_levels(info.channel_names[channel], values, k, params)

    with ThreadPoolExecutor(max_workers=max(threads, 1)) as pool:
        levels = list(pool.map(level_of, range(len(info.channel_names))))
    for level, tiles in zip(levels, channel_tiles):
        for r, c in tiles:
            plane = master[r::rows, c::cols]
            view = mask[r::rows, c::cols]
            view[plane > level.hot_threshold_dn] = HOT
            view[(plane < level.dead_threshold_dn) | ~np.isfinite(plane)] = DEAD
    return Defects(mask, levels)


def defect_table(defects: Defects, master: np.ndarray, info: FrameInfo) -> list[dict]:
    """One record per defect: row, column, channel, kind (hot/dead), value_dn, z (from the centre, in units
    of its side's (threshold − centre)/k: the cut lies at |z| = k)."""
    rows, cols = np.nonzero(defects.mask)
    period_rows, period_cols = info.period
    channels = np.asarray(info.cfa_channels)[rows % period_rows, cols % period_cols]
    centre = np.array([lv.centre_dn for lv in defects.levels])[channels]
    hot = defects.mask[rows, cols] == HOT
    scale = np.array([[lv.side_scale_dn(False), lv.side_scale_dn(True)] for lv in defects.levels])[channels, hot.astype(int)]
    values = master[rows, cols].astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = (values - centre) / scale
    return [{"row": int(r), "column": int(c), "channel": info.channel_names[ch],
             "kind": "hot" if h else "dead",
             "value_dn": round(float(v), 3) if np.isfinite(v) else None,
             "z": round(float(s), 2) if np.isfinite(s) else None}
            for r, c, ch, h, v, s in zip(rows, cols, channels, hot, values, z)]


def defects_text(records: list[dict], as_json: bool) -> str:
    """The defect records as JSON (a list of objects) or CSV with a header row."""
    if as_json:
        return json.dumps(records, indent=1) + "\n"
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=["row", "column", "channel", "kind", "value_dn", "z"], lineterminator="\n")
    writer.writeheader()
    writer.writerows(records)
    return out.getvalue()
