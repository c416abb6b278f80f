"""The sweep model: a camera's read chain across its ISOs, from one photon-transfer fit per ISO.

Per analog conversion-gain segment the read noise in DN follows the two-stage model

    σ_DN² = (σ_pre / K)² + σ_post²

(σ_pre: pre-gain noise, e-; σ_post: post-gain noise, DN; K: gain at that ISO, e-/DN), a straight line
in x = 1/K², fitted with weights from each ISO's standard errors (:func:`fit_segment`). From the
per-ISO fits and these lines (docs/sweep.md gives every definition):

* digital ISOs (:func:`code_step`, :func:`digital_isos`): the data use only one code in m, m the
  multiplier — relative to the sweep's lowest step, so data stored scaled (×4, ×16) is not digital;
* conversion-gain switches (:func:`segments_of`): where one line no longer fits the analog ISOs and
  the pre-gain noise steps down; the switch is the lowest swept ISO of the upper segment;
* the ISO-invariant ISO, the unity-gain ISO (interpolated within one segment only);
* dynamic range per ISO (:func:`dynamic_ranges`): engineering, DxO-style screen and print
  (normalised to 8 MP) and a PhotonsToPhotos-style photographic DR (an assumption, see there).

Every figure carries its standard error; a figure the data cannot support is withheld with the reason.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from ptc.core.results import Estimate
from ptc.estimate.fit import misfit_scale, weighted_line

ISO_UNIT = "ISO"


@dataclass(frozen=True)
class SweepParameters:
    """Thresholds of the sweep model, each recorded in the JSON under ``parameters``.

    min_segment_isos : fewest analog ISOs a segment (and so its two-stage fit) needs.
    switch_delta_chi2 : a conversion-gain switch needs the two-segment fit to lower the χ² of the
        one-segment fit by more than this.
    switch_sigma : ... and the pre-gain noise to step down by more than this many combined σ.
    misfit_sigma : a segment's χ²/dof this many σ above 1 scales its errors (as ``ptc fit``).
    code_min_count : a used code is "well used" with at least this many values (:func:`code_step`).
    code_min_pairs : fewest pairs of neighbouring well-used codes a code step needs.
    digital_step : a code step this many times the sweep's lowest marks a digital ISO.
    invariance_fraction : ISO-invariant where the post-gain noise adds less than this fraction to
        the input-referred read noise.
    print_reference_pixels : the pixel count DxO-style print DR is normalised to.
    photographic_snr : the SNR that sets the floor of the photographic DR ...
    coc_diagonal_fraction : ... summed over a square circle of confusion of side diagonal × this.
    """

    min_segment_isos: int = 2
    switch_delta_chi2: float = 25.0
    switch_sigma: float = 3.0
    misfit_sigma: float = 3.0
    code_min_count: int = 20
    code_min_pairs: int = 16
    digital_step: float = 1.05
    invariance_fraction: float = 0.1
    print_reference_pixels: float = 8.0e6
    photographic_snr: float = 20.0
    coc_diagonal_fraction: float = 1.0 / 1500.0


@dataclass(frozen=True)
class IsoPoint:
    """What one ISO's photon-transfer fit measured (values and standard errors in the units named).

    code_step, code_step_stderr : mean distance between neighbouring well-used codes and its error
        (:func:`code_step`); None: too few values.
    pixels : (width, height) of the sensor in pixels.
    """

    iso: float
    gain_e_per_dn: float
    gain_stderr: float
    read_noise_dn: float
    read_noise_dn_stderr: float
    read_noise_e: float
    read_noise_e_stderr: float
    full_well_e: float
    full_well_stderr: float
    code_step: float | None = None
    code_step_stderr: float = 0.0


@dataclass(frozen=True)
class SensorGeometry:
    """Pixels (x, y) and the sensor's size (mm, None when unknown), and where each came from."""

    pixels: tuple[int, int]
    size_mm: tuple[float, float] | None
    pixels_source: str
    size_source: str

    def to_dict(self) -> dict:
        return {"pixels_x": self.pixels[0], "pixels_y": self.pixels[1], "pixels_source": self.pixels_source,
                "width_mm": None if self.size_mm is None else self.size_mm[0],
                "height_mm": None if self.size_mm is None else self.size_mm[1], "size_source": self.size_source}


# --- code usage ---------------------------------------------------------------------------------------

def code_step(histograms: Sequence[np.ndarray], params: SweepParameters = SweepParameters()
              ) -> tuple[float, float] | None:
    """Mean distance between neighbouring used codes where both are well used, and its standard error.

    ``histograms[i][c]`` counts the values equal to code c in the i-th part of the data (a CFA tile
    position: each has its own black level, so its own grid of codes). Only pairs of consecutive used
    codes that both hold ``code_min_count`` values or more count: between two such codes an analog
    ISO leaves no code empty by chance (Poisson: e^-20), so the distance is 1 for data using every
    code and m for data multiplied by m (non-integer m: floor and ceiling alternate, the mean is m).
    None when fewer than ``code_min_pairs`` pairs qualify.
    """
    gaps = []
    for counts in histograms:
        counts = np.asarray(counts)
        used = np.nonzero(counts)[0]
        strong = counts[used] >= params.code_min_count
        both = strong[:-1] & strong[1:]
        gaps.append(np.diff(used)[both])
    every = np.concatenate(gaps) if gaps else np.zeros(0)
    if every.size < params.code_min_pairs:
        return None
    return float(every.mean()), float(every.std(ddof=1) / math.sqrt(every.size))


def digital_isos(points: Sequence[IsoPoint], params: SweepParameters = SweepParameters()) -> dict[float, dict]:
    """The digital ISOs: those whose code step is ``digital_step`` × the sweep's lowest or more.

    Each maps to ``{"multiplier", "code_step", "gain_ratio", "reference_iso", "flags"}``: the multiplier
    is the code step relative to the lowest (exact for integer multipliers); the gain ratio K(reference)
    / K(ISO) against the highest analog ISO below checks it (flag ``multiplier_disagrees_with_gain``
    beyond ``switch_sigma`` σ).
    """
    steps = [p.code_step for p in points if p.code_step is not None]
    if not steps:
        return {}
    base = min(steps)
    marked = {p.iso for p in points if p.code_step is not None and p.code_step >= params.digital_step * base}
    out = {}
    for p in sorted(points, key=lambda q: q.iso):
        if p.iso not in marked:
            continue
        below = [q for q in points if q.iso < p.iso and q.iso not in marked]
        step = p.code_step / base
        entry = {"multiplier": Estimate(step, p.code_step_stderr / base, "x"), "code_step": p.code_step, "reference_iso": None,
                 "gain_ratio": None, "flags": []}
        if below:
            ref = max(below, key=lambda q: q.iso)
            ratio = ref.gain_e_per_dn / p.gain_e_per_dn
            ratio_se = ratio * math.hypot(ref.gain_stderr / ref.gain_e_per_dn, p.gain_stderr / p.gain_e_per_dn)
            entry["reference_iso"], entry["gain_ratio"] = ref.iso, Estimate(ratio, ratio_se, "x")
            if abs(ratio - step) > params.switch_sigma * math.hypot(ratio_se, p.code_step_stderr / base):
                entry["flags"].append("multiplier_disagrees_with_gain")
        else:
            entry["flags"].append("no_analog_iso_below")
        out[p.iso] = entry
    return out


# --- two-stage read noise per segment -----------------------------------------------------------------

@dataclass
class SegmentFit:
    """The two-stage line of one analog segment: σ_DN² = σ_pre²·(1/K²) + σ_post²."""

    isos: list[float]
    pre_gain_noise_e: Estimate
    post_gain_noise_dn: Estimate
    chi2: float
    dof: int
    theta: np.ndarray = field(repr=False)
    cov: np.ndarray = field(repr=False)

    def to_dict(self) -> dict:
        return {"isos": self.isos, "from_iso": self.isos[0], "to_iso": self.isos[-1],
                "pre_gain_noise_e": self.pre_gain_noise_e.to_dict(),
                "post_gain_noise_dn": self.post_gain_noise_dn.to_dict(), "chi2": self.chi2, "dof": self.dof}

    def read_noise_dn(self, gain_e_per_dn: float) -> float:
        """The line's read noise at gain K, DN."""
        return math.sqrt(max(self.theta[0] / gain_e_per_dn ** 2 + self.theta[1], 0.0))

    def post_gain_share(self, gain_e_per_dn: float) -> float:
        """How much the post-gain noise adds to the input-referred read noise at K: σ_e/σ_pre − 1."""
        pre2, post2 = self.theta
        return math.sqrt(max(1.0 + post2 * gain_e_per_dn ** 2 / pre2, 0.0)) - 1.0 if pre2 > 0 else math.inf


def fit_segment(points: Sequence[IsoPoint], params: SweepParameters = SweepParameters()) -> SegmentFit:
    """Fit the two-stage model to the analog ISOs of one segment (at least two).

    y = σ_DN² with variance (2σ_DN·se)², x = 1/K² with variance (2·se_K/K³)², carried into y through
    the slope (two refits). A χ²/dof significantly above 1 scales the covariance and flags
    ``model_misfit``; an intercept or slope below 0 is clamped to 0 and flagged.
    """
    x = np.array([1.0 / p.gain_e_per_dn ** 2 for p in points])
    var_x = np.array([(2.0 * p.gain_stderr / p.gain_e_per_dn ** 3) ** 2 for p in points])
    y = np.array([p.read_noise_dn ** 2 for p in points])
    var_y = np.array([(2.0 * p.read_noise_dn * p.read_noise_dn_stderr) ** 2 for p in points])
    var_y = np.maximum(var_y, 1e-12 * np.maximum(y, 1e-12) ** 2)
    slope = 0.0
    for _ in range(3):
        theta, cov, chi2 = weighted_line(x, y, var_y + slope ** 2 * var_x)
        slope = max(float(theta[0]), 0.0)
    dof = len(points) - 2
    flags: list[str] = []
    scale = misfit_scale(chi2, dof, params.misfit_sigma)
    if scale > 1.0:
        cov = cov * scale
        flags.append("model_misfit")
    return SegmentFit([p.iso for p in points], _root("pre_gain", theta[0], cov[0, 0], "e-", flags),
                      _root("post_gain", theta[1], cov[1, 1], "DN", flags), float(chi2), dof, theta, cov)


def _root(name: str, square: float, variance: float, unit: str, flags: list[str]) -> Estimate:
    """√square as an Estimate (delta method); a negative square is clamped to 0 and flagged."""
    own = list(flags)
    if square <= 0.0:
        own.append(f"{name}_noise_clamped_at_zero")
        return Estimate(0.0, math.sqrt(max(variance, 0.0)) ** 0.5, unit, own)
    root = math.sqrt(square)
    return Estimate(root, math.sqrt(max(variance, 0.0)) / (2.0 * root), unit, own)


def segments_of(points: Sequence[IsoPoint], params: SweepParameters = SweepParameters()) -> list[list[IsoPoint]]:
    """Split the analog ISOs (sorted) into conversion-gain segments, by binary segmentation.

    A split is kept when it lowers the summed χ² of the two-stage fits by more than
    ``switch_delta_chi2`` and the upper part's pre-gain noise is lower by more than ``switch_sigma``
    combined σ; each part is then split again the same way.
    """
    ordered = sorted(points, key=lambda p: p.iso)
    k = params.min_segment_isos
    if len(ordered) < 2 * k:
        return [ordered]
    whole = fit_segment(ordered, params).chi2
    best = None
    for cut in range(k, len(ordered) - k + 1):
        lower, upper = fit_segment(ordered[:cut], params), fit_segment(ordered[cut:], params)
        total = lower.chi2 + upper.chi2
        if best is None or total < best[0]:
            best = (total, cut, lower, upper)
    total, cut, lower, upper = best
    step = lower.pre_gain_noise_e.value - upper.pre_gain_noise_e.value
    step_se = math.hypot(lower.pre_gain_noise_e.stderr, upper.pre_gain_noise_e.stderr)
    if whole - total > params.switch_delta_chi2 and step > params.switch_sigma * step_se:
        return segments_of(ordered[:cut], params) + segments_of(ordered[cut:], params)
    return [ordered]


# --- unity gain, ISO invariance -----------------------------------------------------------------------

def unity_gain_iso(segments: Sequence[Sequence[IsoPoint]]) -> tuple[Estimate | None, str | None]:
    """The ISO of K = 1 e-/DN, from a line log K = c + p·log ISO fitted within one segment only.

    Taken from the segment whose ISO range holds it; when it falls in the gap between a segment's
    last ISO and the next one's first, from the lower segment's line, flagged ``between_segments``
    (where between them the camera switches is not known). Returns (estimate, None) or (None, why not).
    """
    for index, seg in enumerate(segments):
        if len(seg) < 2:
            continue
        theta, cov, _ = weighted_line(np.log([p.iso for p in seg]), np.log([p.gain_e_per_dn for p in seg]),
                                      np.array([(p.gain_stderr / p.gain_e_per_dn) ** 2 for p in seg]))
        slope, c = theta
        value = math.exp(-c / slope)
        grad = np.array([c / slope ** 2, -1.0 / slope])
        stderr = value * math.sqrt(max(float(grad @ cov @ grad), 0.0))
        next_first = segments[index + 1][0].iso if index + 1 < len(segments) else seg[-1].iso
        if seg[0].iso <= value <= seg[-1].iso:
            return Estimate(value, stderr, ISO_UNIT), None
        if seg[-1].iso < value < next_first:
            return Estimate(value, stderr, ISO_UNIT, ["between_segments"]), None
    return None, "no analog segment of two or more ISOs reaches 1 e-/DN within its ISOs"


def iso_invariant_from(top: SegmentFit, top_points: Sequence[IsoPoint],
                       params: SweepParameters = SweepParameters()) -> tuple[float | None, str | None]:
    """The lowest ISO of the top analog segment from which (up to its end) the post-gain noise adds
    less than ``invariance_fraction`` to the input-referred read noise; (None, why) when none does."""
    shares = [(p.iso, top.post_gain_share(p.gain_e_per_dn)) for p in top_points]
    invariant = None
    for iso, share in reversed(shares):
        if share >= params.invariance_fraction:
            break
        invariant = iso
    if invariant is None:
        return None, (f"the post-gain noise still adds {100 * shares[-1][1]:.0f} % at ISO {shares[-1][0]:g} "
                      f"(threshold {100 * params.invariance_fraction:.0f} %)")
    return invariant, None


# --- dynamic range ------------------------------------------------------------------------------------

def floor_signal_e(read_noise_e: float, snr: float, pixels_summed: float) -> float:
    """The signal per pixel (e-) at which the sum of ``pixels_summed`` pixels reaches ``snr``.

    The sum of n pixels of signal S has SNR √n·S/√(S + σ²); solving for S at the target:
    S = (t² + √(t⁴ + 4t²σ²))/2 with t = snr/√n.
    """
    t2 = snr ** 2 / pixels_summed
    return 0.5 * (t2 + math.sqrt(t2 * t2 + 4.0 * t2 * read_noise_e ** 2))


def coc_pixels(geometry: SensorGeometry, params: SweepParameters = SweepParameters()) -> float:
    """Pixels in a square circle of confusion of side diagonal × ``coc_diagonal_fraction``."""
    width_mm, height_mm = geometry.size_mm
    pitch_mm = width_mm / geometry.pixels[0]
    side_mm = math.hypot(width_mm, height_mm) * params.coc_diagonal_fraction
    return (side_mm / pitch_mm) ** 2


def photographic_dr_stops(full_well_e: float, read_noise_e: float, geometry: SensorGeometry,
                          params: SweepParameters = SweepParameters()) -> float:
    """PhotonsToPhotos-style photographic dynamic range, stops — an ASSUMED reading of it.

    PhotonsToPhotos publishes no formula. This one was reverse-engineered from its published points:
    log₂(full well / S) with S the signal per pixel at which a square circle of confusion of side
    sensor diagonal / 1500 reaches SNR 20 (:func:`floor_signal_e`, :func:`coc_pixels`).
    """
    return math.log2(full_well_e / floor_signal_e(read_noise_e, params.photographic_snr,
                                                  coc_pixels(geometry, params)))


def screen_dr_stops(full_well_e: float, read_noise_e: float) -> float:
    """DxO-style screen DR, stops: log₂(full well / the signal at SNR = 1, shot noise included)."""
    return math.log2(full_well_e / floor_signal_e(read_noise_e, 1.0, 1.0))


def print_dr_stops(screen_stops: float, pixels: float, params: SweepParameters = SweepParameters()) -> float:
    """DxO-style print DR, stops: the screen DR normalised to ``print_reference_pixels`` (DxO adds
    log₂ √(N / N₀): averaging N/N₀ pixels into one raises the SNR by their square root)."""
    return screen_stops + 0.5 * math.log2(pixels / params.print_reference_pixels)


def engineering_dr_stops(full_well_e: float, read_noise_e: float) -> float:
    """Engineering DR, stops: log₂(full well / read noise)."""
    return math.log2(full_well_e / read_noise_e)


def _propagated(func: Callable[[float, float], float], point: IsoPoint, unit: str = "stops") -> Estimate:
    """func(full well, read noise) with a delta-method error, the two errors taken as independent
    (they share the gain, which cancels in a ratio: the error is an upper bound)."""
    fw, rn = point.full_well_e, point.read_noise_e
    value = func(fw, rn)
    d_fw = (func(fw * (1 + 1e-6), rn) - func(fw * (1 - 1e-6), rn)) / (2e-6 * fw)
    d_rn = (func(fw, rn * (1 + 1e-6)) - func(fw, rn * (1 - 1e-6))) / (2e-6 * rn)
    return Estimate(value, math.hypot(d_fw * point.full_well_stderr, d_rn * point.read_noise_e_stderr), unit)


def dynamic_ranges(point: IsoPoint, geometry: SensorGeometry,
                   params: SweepParameters = SweepParameters()) -> dict[str, dict | None]:
    """The four dynamic ranges of one ISO as Estimate dicts (None when not computable: see ``withheld``)."""
    if not (point.full_well_e > 0 and point.read_noise_e > 0):
        return {"engineering_dr_stops": None, "screen_dr_stops": None, "print_dr_stops": None,
                "photographic_dr_stops": None}
    n_pixels = geometry.pixels[0] * geometry.pixels[1]
    screen = _propagated(screen_dr_stops, point)
    out = {
        "engineering_dr_stops": _propagated(engineering_dr_stops, point).to_dict(),
        "screen_dr_stops": screen.to_dict(),
        "print_dr_stops": Estimate(print_dr_stops(screen.value, n_pixels, params), screen.stderr, "stops").to_dict(),
        "photographic_dr_stops": None,
    }
    if geometry.size_mm is not None:
        photo = _propagated(lambda fw, rn: photographic_dr_stops(fw, rn, geometry, params), point)
        photo.flags.append("assumed_formula")
        out["photographic_dr_stops"] = photo.to_dict()
    return out


# --- the whole model ----------------------------------------------------------------------------------

def sweep_model(points: Sequence[IsoPoint], geometry: SensorGeometry,
                params: SweepParameters = SweepParameters()) -> tuple[dict, dict]:
    """``(findings, model)`` of a sweep, as JSON-ready dicts (docs/schema.md, ``ptc.sweep/1``)."""
    ordered = sorted(points, key=lambda p: p.iso)
    digital = digital_isos(ordered, params)
    analog = [p for p in ordered if p.iso not in digital]
    withheld: list[dict] = []
    segments = segments_of(analog, params) if analog else []
    fits = [fit_segment(s, params) if len(s) >= params.min_segment_isos else None for s in segments]
    for seg, fit in zip(segments, fits):
        if fit is None:
            withheld.append({"figure": f"segment from ISO {seg[0].iso:g}",
                             "reason": f"{len(seg)} analog ISO(s): the two-stage fit needs "
                                       f"{params.min_segment_isos}"})
    unity, why = unity_gain_iso(segments)
    if why:
        withheld.append({"figure": "unity_gain_iso", "reason": why})
    invariant = None
    if fits and fits[-1] is not None:
        invariant, why = iso_invariant_from(fits[-1], segments[-1], params)
    else:
        why = "the top analog segment has no two-stage fit"
    if why:
        withheld.append({"figure": "iso_invariant_from", "reason": why})
    unmeasured = [p.iso for p in ordered if p.code_step is None]
    if unmeasured:
        withheld.append({"figure": "digital_isos",
                         "reason": "no code step at ISO " + ", ".join(f"{i:g}" for i in unmeasured)
                                   + " (float data, a series, or too few well-used codes): whether these are "
                                     "digital is not known; they are treated as analog"})
    if geometry.size_mm is None:
        withheld.append({"figure": "photographic_dr_stops",
                         "reason": "the sensor size is unknown (give --sensor-size WxH in mm)"})
    switches = [seg[0].iso for seg in segments[1:]]
    findings = {
        "conversion_gain_switch_iso": switches[0] if switches else None,
        "conversion_gain_switch_isos": switches,
        "digital_isos": [{"iso": iso, **{k: (v.to_dict() if isinstance(v, Estimate) else v)
                                         for k, v in entry.items()}} for iso, entry in digital.items()],
        "iso_invariant_from": invariant,
        "unity_gain_iso": None if unity is None else unity.to_dict(),
        "withheld": withheld,
    }
    segment_of = {p.iso: i for i, seg in enumerate(segments) for p in seg}
    per_iso = []
    for p in ordered:
        index = segment_of.get(p.iso)
        fit = fits[index] if index is not None else None
        per_iso.append({
            "iso": p.iso, "segment": index, "digital": p.iso in digital,
            "code_step": p.code_step,
            "model_read_noise_dn": None if fit is None else fit.read_noise_dn(p.gain_e_per_dn),
            "post_gain_share": None if fit is None else fit.post_gain_share(p.gain_e_per_dn),
            **dynamic_ranges(p, geometry, params),
        })
    model = {"segments": [f.to_dict() if f is not None else {"isos": [p.iso for p in s], "from_iso": s[0].iso,
                                                              "to_iso": s[-1].iso, "pre_gain_noise_e": None,
                                                              "post_gain_noise_dn": None, "chi2": None,
                                                              "dof": None}
                          for s, f in zip(segments, fits)],
             "per_iso": per_iso, "sensor": geometry.to_dict()}
    return findings, model
