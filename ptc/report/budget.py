"""The noise budget of a sensor: noise, SNR and the share of each noise source at black, 18 % grey
and saturation; the affine model in normalized and raw units; dynamic range two ways.

Pure functions over plain numbers: a :class:`SensorSpec` (from flags, or from a ``ptc.fit/1`` result
with :func:`spec_from_result`) goes in, a :class:`NoiseBudget` comes out; :func:`budget_figure` draws
the shares as stacked bars. The variances of independent sources add (all in e²):

    var(S) = S (photon shot) + read_noise² + dark_signal (dark-current shot) + K²/12 (quantization)

with S the photo-electrons, K the conversion gain in e-/DN and dark_signal = dark current × exposure.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from ptc.core.errors import InputError
from ptc.core.findings import finding_caveats, finding_lines
from ptc.core.quantities import QUANTITIES
from ptc.core.quantization import QUANTIZATION_VARIANCE_DN2
from ptc.core.results import json_safe
from ptc.core.version import __version__
from ptc.report.plots import DPI, FIGURE_SIZE_IN, figure_bytes
from ptc.report.text import align_rows

SCHEMA = "ptc.budget/1"
ELECTRONS = QUANTITIES["read_noise_e"].unit
DN = QUANTITIES["read_noise_dn"].unit
DB = QUANTITIES["dynamic_range_db"].unit
STOPS = QUANTITIES["dynamic_range_stops"].unit

#: Where the budget is evaluated, as fractions of the saturation signal.
LEVELS = (("black", 0.0), ("grey_18pct", 0.18), ("saturation", 1.0))
LEVEL_LABELS = {"black": "black", "grey_18pct": "18 % grey", "saturation": "saturation"}
#: The noise sources, in the order of the table columns and the stacked bars.
SOURCES = ("photon", "read", "dark_current", "quantization")
SOURCE_LABELS = {"photon": "photon shot", "read": "read", "dark_current": "dark-current shot",
                 "quantization": "quantization"}
SOURCE_COLOURS = {"photon": "#b8860b", "read": "#1f4fbf", "dark_current": "#7b3294", "quantization": "#7f7f7f"}
#: The lowest SNR an image detail is still usable at, for the second dynamic range. 0 dB (SNR 1) is
#: the engineering floor, the Rose criterion for reliable detection is SNR 5 (14 dB); 10 dB (SNR 3.16)
#: is a visibly noisy but usable shadow.
DEFAULT_MIN_SNR_DB = 10.0
#: Charge a photodiode holds per unit area, to estimate a full well from the pixel pitch alone: a rough
#: figure for current CMOS sensors (6 µm → 90 000 e-). Give the full well when it is known.
FULL_WELL_DENSITY_E_PER_UM2 = 2500.0
DEFAULT_BITS = 14


@dataclass(frozen=True)
class SensorSpec:
    """What the budget is made from; everything in electrons, seconds, µm.

    full_well_e : charge the pixel holds at base ISO, e- (None: estimated from ``pixel_pitch_um``).
    read_noise_e : analog read noise, e- rms (quantization excluded).
    gain_e_per_dn : conversion gain K at base ISO, e-/DN (None: the ADC range spans the full well,
        K = full_well / (2^bits − 1)).
    bits : ADC bits; with ``gain_e_per_dn`` it bounds the saturation at (2^bits − 1)·K (None: unbounded).
    iso_gain : analog gain relative to base ISO; K and the ADC range shrink by this factor.
    exposure_s, dark_current_e_per_s : exposure time (s) and mean dark current (e-/s); their product is
        the dark signal whose shot noise enters the budget.
    pixel_pitch_um : pixel pitch, µm (for the full-well estimate and the charge density).
    qe : quantum efficiency in (0, 1], to express the signals in photons.
    camera : a name for titles, when known.
    row_noise_e, column_noise_e : temporal row and column noise, e- rms — parts of ``read_noise_e``,
        shown as such (None: not measured).
    findings : one line per camera-raw finding of the result (:mod:`ptc.core.findings`), shown with the budget.
    """

    full_well_e: float | None
    read_noise_e: float
    gain_e_per_dn: float | None = None
    bits: int | None = DEFAULT_BITS
    iso_gain: float = 1.0
    exposure_s: float | None = None
    dark_current_e_per_s: float = 0.0
    pixel_pitch_um: float | None = None
    qe: float | None = None
    camera: str | None = None
    row_noise_e: float | None = None
    column_noise_e: float | None = None
    findings: tuple[str, ...] = ()


@dataclass(frozen=True)
class LevelBudget:
    """The budget at one signal level.

    name : ``black``, ``grey_18pct`` or ``saturation``; fraction : of the saturation signal.
    signal_e : photo-electrons; photons : signal_e / qe (None without a QE).
    variance_e2 : each source's variance, e² (keys :data:`SOURCES`); shares : its fraction of the total.
    noise_e : total temporal noise, e- rms; snr, snr_db : signal ÷ noise, plain and 20·log10 (None at black).
    """

    name: str
    fraction: float
    signal_e: float
    photons: float | None
    variance_e2: dict[str, float]
    shares: dict[str, float]
    noise_e: float
    snr: float
    snr_db: float | None


@dataclass(frozen=True)
class AffineModel:
    """var = a·x + b in two units.

    Normalized (x in [0, 1], 1 at saturation; darktable's and the chapter's form): ``a = 1/saturation_e``,
    ``b = (read_noise_e/saturation_e)²`` (read noise only, as in the chapter), ``b_total`` with the dark
    and quantization variance too. Raw: x in DN above black, ``a_dn = 1/K`` (DN per e-), ``b_dn`` the
    whole intercept in DN² (what ``ptc fit`` measures); ``range_dn`` = saturation_e / K.
    """

    a: float
    b: float
    b_total: float
    a_dn: float
    b_dn: float
    range_dn: float


@dataclass(frozen=True)
class DynamicRange:
    """Dynamic range two ways, in stops (log2) and dB (20·log10).

    By the floor: saturation_e ÷ noise_floor_e (noise at zero signal: read, dark, quantization).
    By a minimum SNR: saturation_e ÷ min_signal_e, the smallest signal whose SNR reaches ``min_snr_db``
    (negative when even saturation falls short).
    """

    noise_floor_e: float
    floor_stops: float
    floor_db: float
    min_snr_db: float
    min_signal_e: float
    min_snr_stops: float
    min_snr_range_db: float


@dataclass(frozen=True)
class NoiseBudget:
    """The whole budget: the spec, what was derived from it, three levels, the models, dynamic range."""

    spec: SensorSpec
    full_well_e: float
    gain_e_per_dn: float
    saturation_e: float
    dark_signal_e: float
    quantization_variance_e2: float
    full_well_density_e_per_um2: float | None
    levels: tuple[LevelBudget, ...]
    affine: AffineModel
    dynamic_range: DynamicRange

    def level(self, name: str) -> LevelBudget:
        """The level called ``name`` (``black``, ``grey_18pct``, ``saturation``)."""
        return next(level for level in self.levels if level.name == name)

    def to_dict(self) -> dict[str, Any]:
        """The budget as a ``ptc.budget/1`` JSON-ready dict (non-finite numbers as null)."""
        derived = {k: getattr(self, k) for k in ("full_well_e", "gain_e_per_dn", "saturation_e", "dark_signal_e",
                                                  "quantization_variance_e2", "full_well_density_e_per_um2")}
        return json_safe({
            "schema": SCHEMA, "ptc_version": __version__, "spec": asdict(self.spec), "derived": derived,
            "levels": [asdict(level) for level in self.levels], "affine": asdict(self.affine),
            "dynamic_range": asdict(self.dynamic_range),
        })


def check_spec(spec: SensorSpec) -> None:
    """Raise InputError (no file) naming the first value a budget cannot be made from."""
    positive = {"full well (e-)": spec.full_well_e, "gain (e-/DN)": spec.gain_e_per_dn, "bits": spec.bits,
                "ISO gain": spec.iso_gain, "pixel pitch (µm)": spec.pixel_pitch_um}
    non_negative = {"read noise (e-)": spec.read_noise_e, "exposure (s)": spec.exposure_s,
                    "dark current (e-/s)": spec.dark_current_e_per_s}
    for name, value in positive.items():
        if value is not None and not (math.isfinite(value) and value > 0):
            raise InputError(None, f"{name} must be a positive number (got {value:g})")
    for name, value in non_negative.items():
        if value is not None and not (math.isfinite(value) and value >= 0):
            raise InputError(None, f"{name} must be zero or positive (got {value:g})")
    if spec.full_well_e is None and spec.pixel_pitch_um is None:
        raise InputError(None, "need the full well (--full-well-e) or the pixel pitch (--pixel-pitch-um)")
    if spec.gain_e_per_dn is None and spec.bits is None:
        raise InputError(None, "need the gain (--gain-e-per-dn) or the ADC bits (--bits) for the quantization noise")
    if spec.qe is not None and not 0 < spec.qe <= 1:
        raise InputError(None, f"quantum efficiency must be in (0, 1] (got {spec.qe:g})")
    if spec.dark_current_e_per_s > 0 and spec.exposure_s is None:
        raise InputError(None, "a dark current needs the exposure time (--exposure-s)")


def full_well_e(spec: SensorSpec) -> float:
    """The full well at base ISO, e-: as given, else FULL_WELL_DENSITY_E_PER_UM2 × pitch²."""
    return spec.full_well_e if spec.full_well_e is not None else FULL_WELL_DENSITY_E_PER_UM2 * spec.pixel_pitch_um ** 2


def effective_gain_e_per_dn(spec: SensorSpec) -> float:
    """K at the spec's ISO, e-/DN: the base K (given, or full well ÷ (2^bits − 1)) divided by the ISO gain."""
    base = spec.gain_e_per_dn if spec.gain_e_per_dn is not None else full_well_e(spec) / (2 ** spec.bits - 1)
    return base / spec.iso_gain


def saturation_e(spec: SensorSpec) -> float:
    """Photo-electrons at which the output clips, e-: the lower of the full well and the ADC range (2^bits − 1)·K."""
    adc_range_e = math.inf if spec.bits is None else (2 ** spec.bits - 1) * effective_gain_e_per_dn(spec)
    return min(full_well_e(spec), adc_range_e)


def dark_signal_e(spec: SensorSpec) -> float:
    """Dark charge collected during the exposure, e-: dark current × exposure (0 without an exposure)."""
    return spec.dark_current_e_per_s * (spec.exposure_s or 0.0)


def source_variances_e2(signal_e: float, read_noise_e: float, dark_e: float, gain_e_per_dn: float) -> dict[str, float]:
    """Each source's variance at ``signal_e`` photo-electrons, e²: shot = S, read², dark shot = dark_e, K²/12."""
    return {"photon": float(signal_e), "read": read_noise_e ** 2, "dark_current": float(dark_e),
            "quantization": gain_e_per_dn ** 2 * QUANTIZATION_VARIANCE_DN2}


def snr_db(snr: float) -> float | None:
    """20·log10(SNR), dB; None for a zero SNR (no signal)."""
    return 20.0 * math.log10(snr) if snr > 0 else None


def level_budget(name: str, fraction: float, saturation: float, read_noise_e: float, dark_e: float,
                 gain_e_per_dn: float, qe: float | None) -> LevelBudget:
    """The budget at ``fraction`` of the ``saturation`` signal (e-)."""
    signal = fraction * saturation
    variances = source_variances_e2(signal, read_noise_e, dark_e, gain_e_per_dn)
    total = sum(variances.values())
    noise = math.sqrt(total)
    snr = signal / noise
    return LevelBudget(name, fraction, signal, None if qe is None else signal / qe, variances,
                       {k: v / total for k, v in variances.items()}, noise, snr, snr_db(snr))


def affine_model(saturation: float, read_noise_e: float, floor_variance_e2: float, gain_e_per_dn: float) -> AffineModel:
    """The affine noise model normalized to [0, 1] at ``saturation`` (e-) and in raw DN (see AffineModel)."""
    return AffineModel(a=1.0 / saturation, b=(read_noise_e / saturation) ** 2,
                       b_total=floor_variance_e2 / saturation ** 2, a_dn=1.0 / gain_e_per_dn,
                       b_dn=floor_variance_e2 / gain_e_per_dn ** 2, range_dn=saturation / gain_e_per_dn)


def min_signal_for_snr_e(min_snr_db: float, floor_variance_e2: float) -> float:
    """The signal (e-) whose SNR S/√(S + floor²) equals ``min_snr_db``: S = (m² + √(m⁴ + 4m²·floor²))/2."""
    m2 = 10.0 ** (min_snr_db / 10.0)
    return 0.5 * (m2 + math.sqrt(m2 * m2 + 4.0 * m2 * floor_variance_e2))


def dynamic_range(saturation: float, floor_variance_e2: float, min_snr_db: float) -> DynamicRange:
    """Dynamic range by the noise floor and down to ``min_snr_db`` (see DynamicRange)."""
    floor = math.sqrt(floor_variance_e2)
    min_signal = min_signal_for_snr_e(min_snr_db, floor_variance_e2)
    return DynamicRange(floor, math.log2(saturation / floor), 20.0 * math.log10(saturation / floor), min_snr_db,
                        min_signal, math.log2(saturation / min_signal), 20.0 * math.log10(saturation / min_signal))


def noise_budget(spec: SensorSpec, min_snr_db: float = DEFAULT_MIN_SNR_DB) -> NoiseBudget:
    """The noise budget of ``spec``; ``min_snr_db`` sets the second dynamic range.

    Raises
    ------
    InputError : a value of the spec is missing, negative or out of range.
    """
    check_spec(spec)
    if not math.isfinite(min_snr_db):
        raise InputError(None, "the minimum SNR must be a finite number of dB")
    gain, saturation, dark = effective_gain_e_per_dn(spec), saturation_e(spec), dark_signal_e(spec)
    floor_variance = sum(source_variances_e2(0.0, spec.read_noise_e, dark, gain).values())
    levels = tuple(level_budget(name, fraction, saturation, spec.read_noise_e, dark, gain, spec.qe)
                   for name, fraction in LEVELS)
    density = None if spec.pixel_pitch_um is None else full_well_e(spec) / spec.pixel_pitch_um ** 2
    return NoiseBudget(spec, full_well_e(spec), gain, saturation, dark, gain ** 2 * QUANTIZATION_VARIANCE_DN2,
                       density, levels, affine_model(saturation, spec.read_noise_e, floor_variance, gain),
                       dynamic_range(saturation, floor_variance, min_snr_db))


def spec_from_result(result: dict[str, Any], source: str | None = None, exposure_s: float | None = None) -> SensorSpec:
    """A SensorSpec from a ``ptc.fit/1`` result: gain, read noise and full well from its summary; bits,
    exposure and camera from its inputs; the dark current when the summary has one.

    The full well is the measured saturation capacity (clip level × K), so the ISO gain is 1.
    ``exposure_s`` replaces the result's exposure; a result without one (an EMVA 1288 series spans many
    exposures) has its dark current left out of the budget, which needs an exposure to turn it into charge.

    Raises
    ------
    InputError : (naming ``source``) gain, read noise or full well is missing or null.
    """
    summary, inputs = result.get("summary", {}), result.get("inputs", {})
    values = {key: _summary_value(summary, key) for key in ("gain_e_per_dn", "read_noise_e", "full_well_e")}
    missing = [key for key, value in values.items() if value is None]
    if missing:
        raise InputError(source, f"the result has no {', '.join(missing)} (null or absent), no budget can be made")
    exposure = exposure_s if exposure_s is not None else inputs.get("exposure_s")
    dark_current = _summary_value(summary, "dark_current_e_per_s") or 0.0
    return SensorSpec(full_well_e=values["full_well_e"], read_noise_e=values["read_noise_e"],
                      gain_e_per_dn=values["gain_e_per_dn"], bits=inputs.get("bits_per_sample"),
                      exposure_s=exposure, dark_current_e_per_s=dark_current if exposure is not None else 0.0,
                      camera=inputs.get("camera"), row_noise_e=_summary_value(summary, "row_noise_e"),
                      column_noise_e=_summary_value(summary, "column_noise_e"),
                      findings=tuple(finding_lines(inputs.get("findings", [])) +
                                     [f"NOTE: {text}" for text in finding_caveats(inputs.get("findings", []))]))


def _summary_value(summary: dict[str, Any], key: str) -> float | None:
    """A summary entry's value, or None when absent, null or not finite."""
    value = (summary.get(key) or {}).get("value")
    return float(value) if value is not None and math.isfinite(value) else None


def level_header() -> list[str]:
    """The column names of the levels table, units in parentheses."""
    return ["level", f"signal ({ELECTRONS})", f"noise ({ELECTRONS})", f"SNR ({DB})"] + [
        f"{SOURCE_LABELS[s]} (%)" for s in SOURCES]


def level_rows(budget: NoiseBudget) -> list[list[str]]:
    """One row per level: name, signal, noise, SNR (dB) and each source's share of the variance (%)."""
    return [[LEVEL_LABELS[level.name], f"{level.signal_e:.6g}", f"{level.noise_e:.4g}",
             "n/a" if level.snr_db is None else f"{level.snr_db:.2f}"]
            + [f"{100.0 * level.shares[s]:.2f}" for s in SOURCES] for level in budget.levels]


def budget_table(budget: NoiseBudget) -> str:
    """The levels as an aligned text table (see :func:`level_rows`)."""
    return align_rows([tuple(row) for row in [level_header()] + level_rows(budget)])


def budget_lines(budget: NoiseBudget) -> list[tuple[str, str, str]]:
    """(quantity, value, unit) rows of everything besides the levels: derived values, models, dynamic range."""
    a, dr = budget.affine, budget.dynamic_range
    rows = [("Full well", f"{budget.full_well_e:.6g}", ELECTRONS),
            ("Saturation signal", f"{budget.saturation_e:.6g}", ELECTRONS),
            (QUANTITIES["gain_e_per_dn"].label, f"{budget.gain_e_per_dn:.5g}", QUANTITIES["gain_e_per_dn"].unit),
            ("Dark signal", f"{budget.dark_signal_e:.4g}", ELECTRONS),
            ("Quantization variance K²/12", f"{budget.quantization_variance_e2:.4g}", f"{ELECTRONS}²"),
            ("Affine a (signal in [0, 1])", f"{a.a:.4e}", ""),
            ("Affine b = (read noise / saturation)²", f"{a.b:.4e}", ""),
            ("Affine b, all of the floor", f"{a.b_total:.4e}", ""),
            ("Affine a (raw)", f"{a.a_dn:.5g}", f"{DN}/{ELECTRONS}"),
            ("Affine b (raw)", f"{a.b_dn:.5g}", f"{DN}²"),
            (QUANTITIES["noise_floor_e"].label, f"{dr.noise_floor_e:.4g}", ELECTRONS),
            ("Dynamic range, saturation ÷ floor", f"{dr.floor_stops:.3f} ({dr.floor_db:.2f} {DB})", STOPS),
            (f"Dynamic range down to SNR {dr.min_snr_db:g} {DB} ({dr.min_signal_e:.4g} {ELECTRONS})",
             f"{dr.min_snr_stops:.3f} ({dr.min_snr_range_db:.2f} {DB})", STOPS)]
    if budget.full_well_density_e_per_um2 is not None:
        rows.insert(1, ("Full-well density", f"{budget.full_well_density_e_per_um2:.4g}", f"{ELECTRONS}/µm²"))
    for key, value in (("row_noise_e", budget.spec.row_noise_e), ("column_noise_e", budget.spec.column_noise_e)):
        if value is not None:
            rows.append((f"{QUANTITIES[key].label}, part of read", f"{value:.4g}", QUANTITIES[key].unit))
    return rows


def budget_report(budget: NoiseBudget) -> str:
    """The levels table and the other figures, ready to print."""
    title = f"Noise budget — {budget.spec.camera}" if budget.spec.camera else "Noise budget"
    rows = [("quantity", "value", "unit")] + budget_lines(budget)
    findings = ["", "findings (camera raw):", *(f"  {line}" for line in budget.spec.findings)] if budget.spec.findings \
        else []
    return "\n".join([title, "", budget_table(budget), "", align_rows(rows), *findings]) + "\n"


def budget_figure(budget: NoiseBudget) -> Figure:
    """Where the noise comes from: each source's share of the temporal variance at black, 18 % grey and
    saturation, as stacked bars (photon shot, read, dark-current shot, quantization).
    """
    fig = Figure(figsize=FIGURE_SIZE_IN, dpi=DPI, layout="constrained")
    ax = fig.add_subplot()
    names = [LEVEL_LABELS[level.name] for level in budget.levels]
    y = np.arange(len(names))[::-1]
    left = np.zeros(len(names))
    for source in SOURCES:
        shares = np.array([100.0 * level.shares[source] for level in budget.levels])
        ax.barh(y, shares, left=left, color=SOURCE_COLOURS[source], label=SOURCE_LABELS[source], height=0.6)
        for yi, x0, share in zip(y, left, shares):
            if share >= 6.0:
                ax.text(x0 + share / 2.0, yi, f"{share:.0f} %", ha="center", va="center", fontsize=8, color="white")
        left += shares
    ax.set_yticks(y, [f"{name}\n{level.signal_e:.0f} {ELECTRONS}, noise {level.noise_e:.3g} {ELECTRONS}"
                      for name, level in zip(names, budget.levels)], fontsize=8)
    ax.set_xlim(0.0, 100.0)
    ax.set_xlabel("Share of the temporal variance (%)")
    title = f"Noise budget — {budget.spec.camera}" if budget.spec.camera else "Noise budget"
    ax.set_title(title.replace("$", r"\$"), fontsize=10)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=len(SOURCES), fontsize=8, frameon=False)
    ax.grid(True, axis="x", alpha=0.25)
    return fig


def budget_image(result: dict[str, Any], fmt: str = "png") -> bytes:
    """The budget figure of a ``ptc.fit/1`` result encoded as PNG or SVG (deterministic bytes)."""
    return figure_bytes(budget_figure(noise_budget(spec_from_result(result))), fmt)
