"""Which codes a raw uses: pile-ups at either end, a lattice of every m-th code, missing codes.

From the per-CFA-position histograms of used codes (:mod:`ptc.accumulate.probe`):

* a **pile-up** at the lowest code at or below black is clipped black (``black_clipped``); one at the
  highest code below the white level is early white clipping (``white_clipped_early``);
* a **lattice**: all values on one residue modulo m (m ≥ 2). A power of two in a 16-bit container is
  ``bit_depth_scaled`` (native data stored × m), otherwise ``digital_gain`` (multiplier m). Either way the
  ADC's step is m file DN, so rounding adds m²/12 DN² (not 1/12);
* **missing codes** on the lattice, where codes are dense enough that a gap cannot be chance: a
  constant step s in every channel alike is a non-integer digital gain (multiplier s·m); a step that
  grows with level is a lossy curve, and a constant step in some channels only a pre-scaled channel
  (``missing_codes``). The step as a function of level, Δ(level), is returned so the fit can include
  the quantization variance Δ²/12 (:func:`quantization_excess_dn2`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ptc.core.findings import Finding


@dataclass(frozen=True)
class CodeParameters:
    """Thresholds of the code-usage analysis (recorded in the result).

    pileup_ratio : the highest code holds at least this many times the count of the nearest used code
        (a pile-up: white clipping) …
    pileup_min_share : … and at least this share of all values (so does the lowest code for clipped black).
    black_pileup_ratio : the lowest code, with no value below black, holds at least this many times the
        count of the next used code (a normal tail falls towards its end; clipping piles up there).
    lattice_share : the share of values on one residue modulo m for a lattice of step m.
    max_lattice : the largest lattice step tried.
    dense_count : mean count per code (over ``window_codes`` on each side) above which an unused code is
        missing, not merely unsampled (a Poisson count with that mean is 0 with probability e^−dense_count).
    window_codes : width of those windows, in lattice steps.
    missing_share : share of unused codes among the dense ones that makes codes missing.
    constant_step_ratio : steps whose largest and smallest level-band means lie within this ratio are
        constant (a digital gain or a pre-scaled channel), otherwise they grow with level (a lossy curve).
    container_bits : a lattice of a power of two in a file of at least this many bits is bit-depth scaling.
    step_bands : level bands (evenly spaced in √level above the lowest dense code) of the step table.
    min_step : codes are missing (a digital gain, a lossy curve) only when some central band's mean step
        reaches this many lattice steps; below it the gaps are sparse sampling or filtering.
    doubled_ratio : a dense code on the lattice holding more than this many times the local mean count
        (over ``doubled_window`` lattice codes) is doubly filled (:func:`doubled_code_gain`) …
    doubled_share : … and a digital gain below 1 is found when between these shares of the dense codes
        are, and their median count is 1.7–2.3 times the others' (two input codes each).
    """

    pileup_ratio: float = 3.0
    pileup_min_share: float = 1e-4
    black_pileup_ratio: float = 1.0
    lattice_share: float = 0.999
    max_lattice: int = 64
    dense_count: float = 20.0
    window_codes: int = 64
    missing_share: float = 0.02
    constant_step_ratio: float = 1.25
    container_bits: int = 16
    step_bands: int = 32
    min_step: float = 1.2
    doubled_ratio: float = 1.5
    doubled_window: int = 15
    doubled_share: tuple[float, float] = (0.02, 0.5)


@dataclass
class CodeUsage:
    """What one CFA position's histogram shows (codes in file DN).

    lowest_code, highest_code : the used range. low_pileup_share, high_pileup_share : share of all values
    at the lowest / highest code when that is a pile-up, else 0. lattice, residue : every value is
    residue + k·lattice (lattice 1: no lattice). missing_share : unused codes among the dense ones (on
    the lattice). step_levels_dn, step_dn : the mean step between used codes per level band, file DN.
    """

    name: str
    total: int
    lowest_code: int
    highest_code: int
    low_pileup_share: float
    high_pileup_share: float
    lattice: int
    residue: int
    missing_share: float
    step_levels_dn: list[float] = field(default_factory=list)
    step_dn: list[float] = field(default_factory=list)

    @property
    def step_grows(self) -> bool:
        return bool(self.step_dn) and max(self.step_dn) > min(self.step_dn) * 1.0000001

    def central_steps(self) -> list[float]:
        """The steps of the level bands less the lowest and highest eighth (sparse codes near the ends)."""
        k = len(self.step_dn) // 8
        return self.step_dn[k:len(self.step_dn) - k]

    def mean_step_dn(self) -> float:
        """The step averaged over the central level bands (file DN)."""
        return float(np.mean(self.central_steps())) if self.step_dn else float(self.lattice)


def pileup_share(counts: np.ndarray, end: int, neighbour: int, total: int, params: CodeParameters,
                 ratio: float | None = None) -> float:
    """The share of all values at code ``end`` when it is a pile-up over code ``neighbour`` (at least
    ``ratio``, default ``pileup_ratio``, times its count), else 0."""
    ratio = params.pileup_ratio if ratio is None else ratio
    if counts[end] >= ratio * max(counts[neighbour], 1) and counts[end] >= params.pileup_min_share * total:
        return float(counts[end] / total)
    return 0.0


def lattice_of(counts: np.ndarray, used: np.ndarray, params: CodeParameters) -> tuple[int, int]:
    """The largest step m (≤ max_lattice) whose dominant residue holds ``lattice_share`` of the values,
    and that residue; (1, 0) when there is none. The counts of the ``used`` codes by residue modulo m are the
    column sums of the code-indexed counts in rows of m codes (whole counts: exact in any order, so the same
    floats as ``np.bincount(used % m, weights=counts[used])``, without a division per code and m)."""
    total = counts[used].sum()
    weights = np.zeros(counts.size)
    weights[used] = counts[used]
    for m in range(params.max_lattice, 1, -1):
        shares = np.concatenate([weights, np.zeros(-weights.size % m)]).reshape(-1, m).sum(axis=0)
        if shares.max() >= params.lattice_share * total:
            return m, int(np.argmax(shares))
    return 1, 0


def code_usage(name: str, counts: np.ndarray, params: CodeParameters, black_dn: float = 0.0) -> CodeUsage:
    """Analyse one histogram (index = code, file DN) of a position whose black level is ``black_dn``."""
    used = np.flatnonzero(counts)
    total = int(counts.sum())
    if used.size < 3:
        return CodeUsage(name, total, int(used.min(initial=0)), int(used.max(initial=0)), 0.0, 0.0, 1, 0, 0.0)
    at_black = used[0] >= black_dn - 0.5  # nothing below black
    low = pileup_share(counts, used[0], used[1], total, params,
                       params.black_pileup_ratio if at_black else params.pileup_ratio)
    high = pileup_share(counts, used[-1], used[-2], total, params)
    inner = used[(used > used[0]) & (used < used[-1])] if (low or high) else used
    lattice, residue = lattice_of(counts, inner if inner.size > 2 else used, params)
    start = inner.min() if inner.size else used[0]
    first = start + (residue - start) % lattice
    lattice_counts = counts[first:inner.max() + 1 if inner.size else used[-1] + 1:lattice]
    dense = dense_codes(lattice_counts, params.window_codes, params.dense_count)
    missing = float(np.count_nonzero(dense & (lattice_counts == 0)) / max(np.count_nonzero(dense), 1))
    levels, steps = step_table(lattice_counts, dense, first, lattice, params.step_bands)
    return CodeUsage(name, total, int(used[0]), int(used[-1]), low, high, lattice, residue, missing, levels, steps)


def dense_codes(counts: np.ndarray, window: int, dense_count: float) -> np.ndarray:
    """Codes where an unused code would be missing, not unsampled: the mean count over the ``window``
    codes on each side (both sides: next to a spike, e.g. a clip, one side is empty) is ≥ ``dense_count``."""
    total = np.concatenate([[0], np.cumsum(counts, dtype=np.float64)])
    index = np.arange(counts.size)
    left_start, right_stop = np.maximum(index - window, 0), np.minimum(index + 1 + window, counts.size)
    left = (total[index] - total[left_start]) / np.maximum(index - left_start, 1)
    right = (total[right_stop] - total[index + 1]) / np.maximum(right_stop - index - 1, 1)
    return np.minimum(left, right) >= dense_count


def step_table(lattice_counts: np.ndarray, dense: np.ndarray, first: int, lattice: int,
               n_bands: int) -> tuple[list[float], list[float]]:
    """Mean step (file DN) between consecutive used codes in level bands (evenly spaced in √ of the code
    above the lowest dense one, where lossy curves' steps grow) of the
    dense range. Gaps above twice a band's median gap (a used code missed by sampling) are left out."""
    codes = first + lattice * np.flatnonzero(dense & (lattice_counts > 0))
    if codes.size < 8:
        return [], []
    gaps = np.diff(codes).astype(np.float64)
    middle = 0.5 * (codes[1:] + codes[:-1])
    roots = np.sqrt(middle - codes[0])
    edges = np.linspace(roots[0], roots[-1], n_bands + 1)
    band = np.minimum(np.searchsorted(edges, roots, side="right") - 1, n_bands - 1)
    # the codes rise, so do their bands: each band is a run of gaps (the same values in the same order as a mask)
    bounds = np.searchsorted(band, np.arange(n_bands + 1))
    levels, steps = [], []
    for start, stop in zip(bounds[:-1], bounds[1:]):
        if stop - start >= 4:
            inside = gaps[start:stop]
            kept = inside <= 2.0 * np.median(inside)
            levels.append(float(middle[start:stop][kept].mean()))
            steps.append(float(inside[kept].mean()))
    return levels, steps


@dataclass
class CodeVerdict:
    """What the code usage means for the fit, per CFA position (in ``usages`` order).

    quantization_variance_dn2 : rounding's variance at black (file DN²): (ADC step)²/12.
    lossy : positions whose step grows with level: (levels DN, steps DN) tables for Δ(level).
    factor : bit-depth scale factor (1 when not scaled).
    findings : the findings.
    """

    quantization_variance_dn2: list[float]
    lossy: dict[int, tuple[list[float], list[float]]]
    factor: int
    findings: list[Finding]


def code_verdict(usages: list[CodeUsage], blacks: list[float], white_dn: float, bits: int | None,
                 params: CodeParameters) -> CodeVerdict:
    """Findings and fit adjustments from the positions' code usage (``blacks``: each position's black, DN)."""
    findings: list[Finding] = []
    clipped = [(u, b) for u, b in zip(usages, blacks) if u.low_pileup_share > 0 and u.lowest_code <= b + u.lattice]
    if clipped:
        findings.append(Finding("black_clipped",
                                f"{', '.join(u.name for u, _ in clipped)}: "
                                f"{100 * max(u.low_pileup_share for u, _ in clipped):.3g} % of the sampled values pile up "
                                f"at the lowest code {min(u.lowest_code for u, _ in clipped)} DN (black "
                                f"{min(b for _, b in clipped):g} DN): low bins use a censored model",
                                {"positions": [u.name for u, _ in clipped],
                                 "clip_code_dn": [u.lowest_code for u, _ in clipped],
                                 "clipped_share": [u.low_pileup_share for u, _ in clipped]}))
    early = [u for u in usages if u.high_pileup_share > 0 and u.highest_code < white_dn - u.lattice]
    if early:
        findings.append(Finding("white_clipped_early",
                                f"the data pile up at {min(u.highest_code for u in early)} DN, below the white level "
                                f"{white_dn:g} DN: the raw clips there",
                                {"positions": [u.name for u in early], "clip_code_dn": [u.highest_code for u in early],
                                 "clipped_share": [u.high_pileup_share for u in early],
                                 "white_level_dn": white_dn}))
    lattices = {u.lattice for u in usages}
    factor = 1
    multiplier = 1.0
    if len(lattices) == 1 and (m := lattices.pop()) > 1:
        power_of_two = m & (m - 1) == 0
        if power_of_two and (bits or 0) >= params.container_bits:
            factor = m
            findings.append(Finding("bit_depth_scaled",
                                    f"every value is a multiple of {m} (native data ×{m} in a {bits}-bit file): "
                                    f"gain also in native ADC units (file DN × {m})",
                                    {"factor": m, "native_bits": int(bits - np.log2(m)) if bits else None}))
        else:
            multiplier = float(m)
    gapped = [u for u in usages if u.missing_share >= params.missing_share and u.central_steps()
              and max(u.central_steps()) >= params.min_step * u.lattice]
    constant = [u for u in gapped if steps_constant(u, params)]
    growing = [u for u in gapped if not steps_constant(u, params)]
    if len(constant) == len(usages) and constant:
        steps = [u.mean_step_dn() for u in constant]
        if max(steps) <= min(steps) * 1.01:
            multiplier = float(np.mean(steps))
        else:
            growing += constant
    elif constant:
        growing += constant
    if multiplier > 1.0:
        findings.append(Finding("digital_gain",
                                f"only one code in {multiplier:.4g} is used: a digital gain ×{multiplier:.4g} after the "
                                f"ADC (gain in file DN is the analog gain's ÷ {multiplier:.4g})",
                                {"multiplier": multiplier}))
    if growing:
        findings.append(Finding("missing_codes",
                                f"{', '.join(u.name for u in growing)}: "
                                f"{100 * max(u.missing_share for u in growing):.3g} % of the codes in the used range "
                                f"never occur, the step growing from {min(min(u.step_dn) for u in growing):.3g} to "
                                f"{max(max(u.step_dn) for u in growing):.3g} DN with level (a lossy curve or a "
                                f"pre-scaled channel): its quantization variance Δ²/12 is included in the model",
                                {"positions": [u.name for u in growing],
                                 "missing_share": [u.missing_share for u in growing],
                                 "step_levels_dn": [u.step_levels_dn for u in growing],
                                 "step_dn": [u.step_dn for u in growing]}))
    step = max(float(factor), multiplier)
    quantization = [(step ** 2 + (0.0 if float(step).is_integer() else 1.0)) / 12.0] * len(usages)
    lossy = {i: (u.step_levels_dn, u.step_dn) for i, u in enumerate(usages) if u in growing}
    return CodeVerdict(quantization, lossy, factor, findings)


def steps_constant(usage: CodeUsage, params: CodeParameters) -> bool:
    """True when the mean step is the same in the central level bands (within ``constant_step_ratio``)."""
    steps = usage.central_steps()
    return bool(steps) and max(steps) <= params.constant_step_ratio * min(steps)


def quantization_excess_dn2(signal_dn: np.ndarray, black_dn: float, table: tuple[list[float], list[float]],
                            base_dn2: float) -> np.ndarray:
    """What a level-dependent step Δ(level) adds to the variance beyond ``base_dn2``: Δ²/12 − base, DN²,
    at black-subtracted signals ``signal_dn`` (Δ interpolated in the step table, levels in file DN)."""
    levels, steps = table
    step = np.interp(np.asarray(signal_dn) + black_dn, levels, steps)
    return np.maximum(step * step / 12.0 - base_dn2, 0.0)


def doubled_code_gain(counts: np.ndarray, params: CodeParameters = CodeParameters()) -> float | None:
    """The digital gain g < 1 a histogram (index = code, file DN) shows, or None.

    Scaling by g < 1 before rounding maps 1/g input codes onto each output code: a share p of the used
    codes (on the lattice) receives two input codes and holds twice the others' count, so g = 1/(1 + p).
    No code is missing (that is a gain above 1: :func:`code_usage`). Found when a share of the dense codes
    within ``params.doubled_share`` holds more than ``doubled_ratio`` × the local mean and the median
    ratio of those codes to the rest is 1.7–2.3 (a white-balance gain in the camera; the shared ZWO
    ASI120MC-S flats: R and B 0.906, G none).
    """
    used = np.flatnonzero(counts)
    if used.size < 3 * params.doubled_window:
        return None
    lattice, residue = lattice_of(counts, used, params)
    first = used[0] + (residue - used[0]) % lattice
    lattice_counts = counts[first:used[-1] + 1:lattice].astype(np.float64)
    dense = dense_codes(lattice_counts, params.window_codes, params.dense_count)
    values = lattice_counts[dense]
    if values.size < 3 * params.doubled_window:
        return None
    local = np.convolve(values, np.ones(params.doubled_window) / params.doubled_window, mode="same")
    inner = np.s_[params.doubled_window:-params.doubled_window]
    ratio = (values / np.where(local > 0, local, 1.0))[inner]
    doubled = ratio > params.doubled_ratio
    share = float(np.mean(doubled))
    if not params.doubled_share[0] <= share <= params.doubled_share[1] or doubled.all():
        return None
    if not 1.7 <= float(np.median(ratio[doubled]) / np.median(ratio[~doubled])) <= 2.3:
        return None
    return 1.0 / (1.0 + share)
