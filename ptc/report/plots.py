"""Figures of a ``ptc.fit/1`` result: the photon transfer curve, variance vs mean, and SNR vs signal.

Every figure function takes the plain result dict (as :func:`ptc.core.results.load_result` returns it) and
returns a :class:`matplotlib.figure.Figure`; :func:`render_plots` turns them all into PNG or SVG bytes
under deterministic file names. Figures are built without pyplot (no global state) and drawn by the
Agg canvas. Labels and units come from the quantity registry; each CFA channel keeps one colour.
"""

from __future__ import annotations

import io
import math
from collections.abc import Callable
from typing import Any

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from ptc.core.printable import printable
from ptc.core.quantities import QUANTITIES
from ptc.core.results import Estimate
from ptc.report.text import format_value

DN = QUANTITIES["read_noise_dn"].unit
ELECTRONS = QUANTITIES["read_noise_e"].unit
DB = QUANTITIES["dynamic_range_db"].unit
STOPS = QUANTITIES["dynamic_range_stops"].unit

#: One colour per CFA channel, the same in every figure and in the HTML tables.
CHANNEL_COLOURS = {"R": "#d62728", "Gr": "#1b7a2b", "Gb": "#8cc63f", "B": "#1f4fbf", "mono": "#000000"}
OTHER_COLOUR = "#7f7f7f"
MODEL_COLOUR = "#7b3294"  # the summary's model, apart from every channel colour (mono is black)
#: Figure sizes in inches; at DPI dots per inch they give the PNG size in pixels.
FIGURE_SIZE_IN = (8.0, 5.0)
TALL_FIGURE_SIZE_IN = (8.0, 6.5)
DPI = 110
FORMATS = ("png", "svg")
#: Residual panel limit in standard errors: wide enough for any used bin, clipped bins are pinned to it.
MIN_RESIDUAL_LIMIT = 4.0
DB_PER_STOP = 20.0 * math.log10(2.0)
MODEL_SAMPLES = 200


def channel_colour(name: str) -> str:
    """The plot colour of a CFA channel (grey for a name the palette does not know)."""
    return CHANNEL_COLOURS.get(name, OTHER_COLOUR)


def point_column(channel: dict[str, Any], key: str) -> np.ndarray:
    """One field of a channel's photon-transfer points as a float array (``null`` → NaN)."""
    return np.array([p[key] for p in channel["points"]], dtype=float)


def used_mask(channel: dict[str, Any]) -> np.ndarray:
    """True for the bins the fit used, False for the excluded (clipped) ones."""
    return np.array([bool(p["used"]) for p in channel["points"]], dtype=bool)


def model_variance_dn2(fit: dict[str, Any], signal_dn: np.ndarray) -> np.ndarray:
    """The fitted affine model a·signal + b, in DN², at ``signal_dn`` (DN above black); NaN (nothing drawn)
    when the result withheld the model (``a`` or ``b`` null, e.g. a dark-shot gain not measured)."""
    if fit["a"] is None or fit["b"] is None:
        return np.full(np.shape(signal_dn), np.nan)
    return fit["a"] * np.asarray(signal_dn, dtype=float) + fit["b"]


def clip_signal_dn(channel: dict[str, Any]) -> float:
    """The channel's clip level above black, in DN (the JSON's ``clip_level_dn`` includes the black level)."""
    return channel["clip_level_dn"] - channel["black_level_dn"]


def summary_value(result: dict[str, Any], key: str) -> float | None:
    """A summary figure's value (in its registry unit), or None when it could not be computed."""
    value = result["summary"].get(key, {}).get("value")
    return value if value is not None and math.isfinite(value) else None


def quantity_text(entry: dict[str, Any], key: str) -> str:
    """``Label value ± stderr unit`` of a summary or channel entry, labelled from the registry."""
    q = QUANTITIES[key]
    return f"{q.label} {format_value(Estimate.from_dict(entry), q.digits)} {q.unit}"


def figure_title(result: dict[str, Any], what: str) -> str:
    """``what — camera, ISO, exposure; channels`` for a figure title (dollar signs kept literal)."""
    inputs = result["inputs"]
    parts = [inputs.get("camera") or "unknown camera"]
    if inputs.get("iso"):
        parts.append(f"ISO {inputs['iso']:g}")
    if inputs.get("exposure_s"):
        parts.append(f"{inputs['exposure_s']:.4g} s")
    names = ", ".join(c["name"] for c in result["channels"])
    title = f"{what} — {', '.join(parts)}; channel{'s' if len(result['channels']) > 1 else ''} {names}"
    return printable(title).replace("$", r"\$")  # control characters from a camera's Make/Model escaped


def _new_figure(size_in: tuple[float, float]) -> Figure:
    return Figure(figsize=size_in, dpi=DPI, layout="constrained")


def _scatter_points(ax: Axes, x: np.ndarray, y: np.ndarray, used: np.ndarray, colour: str) -> None:
    """Used bins as filled dots, excluded bins as hollow rings of the same colour."""
    ax.plot(x[used], y[used], "o", ms=3.5, color=colour, alpha=0.85, zorder=3)
    ax.plot(x[~used], y[~used], "o", ms=5, mfc="none", mec=colour, mew=1.1, zorder=3)


def _model_curve(ax: Axes, channel: dict[str, Any], x_low_dn: float, transform: Callable, geometric: bool) -> None:
    """The channel's fitted model, solid over the fit range and dotted where it is extrapolated."""
    fit, colour = channel["fit"], channel_colour(channel["name"])
    lo, hi = fit["signal_range_dn"]
    x_high = max(hi, clip_signal_dn(channel))
    if not (math.isfinite(x_high) and x_high > x_low_dn):
        return
    spaced = np.geomspace if geometric else np.linspace
    x = spaced(x_low_dn, x_high, MODEL_SAMPLES)
    inside = (x >= lo) & (x <= hi)
    model = model_variance_dn2(fit, x)
    y = transform(np.where(model > 0, model, np.nan))  # no variance is negative (a result edited by hand)
    ax.plot(x, np.where(inside, y, np.nan), "-", lw=1.3, color=colour, zorder=2)
    ax.plot(x, np.where(inside, np.nan, y), ":", lw=1.1, color=colour, zorder=2)


def _legend(ax: Axes, result: dict[str, Any], extra: list[Line2D], fit_label: str | None = None, **kwargs) -> None:
    """One legend entry per channel (its colour), the marker styles, the fit's line style, then ``extra``."""
    channels = [Line2D([], [], color=channel_colour(c["name"]), marker="o", ms=4, lw=1.3, label=printable(c["name"]))
                for c in result["channels"]]
    styles = [Line2D([], [], color=OTHER_COLOUR, marker="o", ms=3.5, ls="none", label="bin used in the fit"),
              Line2D([], [], color=OTHER_COLOUR, marker="o", ms=5, mfc="none", ls="none",
                     label="bin excluded (near clipping)")]
    if fit_label:
        styles.append(Line2D([], [], color=OTHER_COLOUR, lw=1.3, label=f"{fit_label} (dotted: extrapolated)"))
    ax.legend(handles=channels + styles + extra, fontsize=8, framealpha=0.9, **kwargs)


def _full_well_line(ax: Axes, result: dict[str, Any], in_electrons: bool) -> Line2D | None:
    """A vertical dash-dot line at the full well (clip level), in e- or DN; its legend handle, or None."""
    full_well_e, gain = summary_value(result, "full_well_e"), summary_value(result, "gain_e_per_dn")
    if full_well_e is None or gain is None:
        return None
    x = full_well_e if in_electrons else full_well_e / gain
    return ax.axvline(x, color="#444444", ls="-.", lw=1.0, zorder=1,
                      label=quantity_text(result["summary"]["full_well_e"], "full_well_e") + " (clip level)")


def ptc_figure(result: dict[str, Any]) -> Figure:
    """The photon transfer curve, log–log: temporal noise σ = √variance (DN) vs signal above black (DN).

    Per channel the bins (used filled, excluded hollow) and the fitted √(a·S + b); from the summary
    the read-noise floor σ = √b (slope 0), the shot-noise asymptote σ = √(S/K) (slope ½) and the
    full well (clip level). Bins at zero or negative signal cannot be shown on a log axis.
    """
    fig = _new_figure(FIGURE_SIZE_IN)
    ax = fig.add_subplot()
    ax.set_xscale("log")
    ax.set_yscale("log")
    lowest = lowest_positive_signal_dn(result)
    for channel in result["channels"]:
        signal, variance = point_column(channel, "signal_dn"), point_column(channel, "variance_dn2")
        shown = (signal > 0) & (variance > 0)
        _scatter_points(ax, signal[shown], np.sqrt(variance[shown]), used_mask(channel)[shown],
                        channel_colour(channel["name"]))
        _model_curve(ax, channel, lowest, np.sqrt, geometric=True)
    extra = _asymptotes(ax, result, lowest)
    full_well = _full_well_line(ax, result, in_electrons=False)
    ax.set_xlabel(f"Mean signal above black S ({DN})")
    ax.set_ylabel(f"Temporal noise σ ({DN})")
    ax.set_title(figure_title(result, "Photon transfer curve"), fontsize=10)
    ax.grid(True, which="both", alpha=0.25)
    _legend(ax, result, extra + ([full_well] if full_well else []), "fit √(a·S + b)", loc="upper left")
    return fig


def lowest_positive_signal_dn(result: dict[str, Any]) -> float:
    """The smallest bin signal above zero over all channels, in DN (where a log axis can start; 1 DN
    when no bin has a positive signal)."""
    signals = np.concatenate([point_column(c, "signal_dn") for c in result["channels"]] or [np.zeros(0)])
    positive = signals[np.isfinite(signals) & (signals > 0)]
    return float(np.min(positive)) if positive.size else 1.0


def not_drawn_note(ax: Axes, lines: list[str]) -> None:
    """Say inside the figure what could not be drawn and why (lower right, small grey text)."""
    if lines:
        ax.text(0.99, 0.02, "\n".join(lines), transform=ax.transAxes, ha="right", va="bottom", fontsize=7,
                color="#a33", zorder=5)


def _asymptotes(ax: Axes, result: dict[str, Any], x_low_dn: float) -> list[Line2D]:
    """Read-noise floor (slope 0) and shot-noise (slope ½) asymptotes from the summary; their handles."""
    gain, floor_e = summary_value(result, "gain_e_per_dn"), summary_value(result, "noise_floor_e")
    full_well_e = summary_value(result, "full_well_e")
    if gain is None or gain <= 0 or full_well_e is None or full_well_e / gain <= x_low_dn:
        not_drawn_note(ax, ["asymptotes not drawn: no positive gain and full well"])
        return []
    x = np.geomspace(x_low_dn, full_well_e / gain, MODEL_SAMPLES)
    handles = []
    if floor_e is not None and floor_e > 0:
        handles.append(ax.plot(x, np.full_like(x, floor_e / gain), "--", color="#555555", lw=1.0, zorder=1,
                               label=f"{QUANTITIES['noise_floor_e'].label} √b = {floor_e / gain:.3g} {DN} (slope 0)")[0])
    else:
        not_drawn_note(ax, [f"read-noise floor not drawn: {floor_reason(result)}"])
    handles.append(ax.plot(x, np.sqrt(x / gain), "--", color="#b8860b", lw=1.0, zorder=1,
                           label=f"shot noise √(S/K), K = {gain:.4g} {QUANTITIES['gain_e_per_dn'].unit} (slope ½)")[0])
    return handles


def floor_reason(result: dict[str, Any]) -> str:
    """Why the noise floor has no positive value: its flags (e.g. read noise clamped at 0), or 'not computed'."""
    flags = result["summary"].get("noise_floor_e", {}).get("flags") or []
    return ", ".join(flags) if flags else "not computed"


def variance_figure(result: dict[str, Any]) -> Figure:
    """Variance (DN²) vs mean signal (DN), linear, with the fit lines and, underneath, the residuals.

    The top panel shades the span of the channels' fit ranges (each channel's own range is in the
    report's channel table). The bottom panel shows normalized residuals (v − model)/stderr; values
    beyond its limit (clipped bins) are pinned to the edge.
    """
    fig = _new_figure(TALL_FIGURE_SIZE_IN)
    top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=(3, 1.3))
    residuals = []
    for channel in result["channels"]:
        signal, variance = point_column(channel, "signal_dn"), point_column(channel, "variance_dn2")
        used, colour = used_mask(channel), channel_colour(channel["name"])
        _scatter_points(top, signal, variance, used, colour)
        _model_curve(top, channel, 0.0, lambda v: v, geometric=False)
        stderr = point_column(channel, "variance_stderr_dn2")
        stderr = np.where(stderr > 0, stderr, np.nan)  # a point without an error has no normalized residual
        normalized = (variance - model_variance_dn2(channel["fit"], signal)) / stderr
        residuals.append((signal, normalized, used, colour))
    shading = _shade_fit_ranges(top, result["channels"])
    _residual_panel(bottom, residuals)
    full_well = _full_well_line(top, result, in_electrons=False)
    top.set_ylabel(f"Temporal variance ({DN}²)")
    top.set_title(figure_title(result, "Variance vs mean"), fontsize=10)
    top.set_xlim(left=0)
    top.set_ylim(bottom=0)
    top.grid(True, alpha=0.25)
    bottom.set_xlabel(f"Mean signal above black S ({DN})")
    _legend(top, result, [shading] + ([full_well] if full_well else []), "fit a·S + b", loc="upper left")
    return fig


def _shade_fit_ranges(ax: Axes, channels: list[dict[str, Any]]) -> Line2D:
    """A grey span from the lowest to the highest signal any channel's fit used; its legend handle."""
    ranges = [c["fit"]["signal_range_dn"] for c in channels]
    return ax.axvspan(min(r[0] for r in ranges), max(r[1] for r in ranges), color="#000000", alpha=0.06, lw=0,
                      label="fit range")


def _residual_panel(ax: Axes, residuals: list[tuple[np.ndarray, np.ndarray, np.ndarray, str]]) -> None:
    """Normalized residuals per channel, the limit set by the used bins; outliers pinned to the edge."""
    used_values = np.concatenate([r[used] for _, r, used, _ in residuals])
    finite = used_values[np.isfinite(used_values)]
    limit = max(MIN_RESIDUAL_LIMIT, 1.15 * float(np.max(np.abs(finite)))) if finite.size else MIN_RESIDUAL_LIMIT
    for signal, normalized, used, colour in residuals:
        _scatter_points(ax, signal, np.clip(normalized, -limit, limit), used, colour)
    ax.axhline(0.0, color="#444444", lw=0.9)
    ax.axhspan(-2.0, 2.0, color="#000000", alpha=0.05, lw=0)
    ax.set_ylim(-limit * 1.05, limit * 1.05)
    ax.set_ylabel("(v − fit) / stderr")
    ax.grid(True, alpha=0.25)


def snr_figure(result: dict[str, Any]) -> Figure:
    """SNR vs signal in electrons, log x; SNR in dB on the left axis and in stops (log2) on the right.

    Per channel the measured S/σ of every bin (S = signal·K of that channel); from the summary the
    model S/√(S + floor²) and the ideal shot-noise limit √S; the dynamic range from the noise floor to
    the full well, and the SNR at 18 % of full well.
    """
    fig = _new_figure(FIGURE_SIZE_IN)
    ax = fig.add_subplot()
    ax.set_xscale("log")
    for channel in result["channels"]:
        gain = (channel.get("gain_e_per_dn") or {}).get("value")
        signal, variance = point_column(channel, "signal_dn"), point_column(channel, "variance_dn2")
        shown = (signal > 0) & (variance > 0)
        if gain is not None:
            _scatter_points(ax, signal[shown] * gain, snr_db(signal[shown] / np.sqrt(variance[shown])),
                            used_mask(channel)[shown], channel_colour(channel["name"]))
    extra = _snr_model(ax, result)
    full_well = _full_well_line(ax, result, in_electrons=True)
    ax.set_xlabel(f"Signal ({ELECTRONS})")
    ax.set_ylabel(f"SNR ({DB})")
    right = ax.secondary_yaxis("right", functions=(lambda db: db / DB_PER_STOP, lambda stops: stops * DB_PER_STOP))
    right.set_ylabel(f"SNR ({STOPS}, log2)")
    ax.set_title(figure_title(result, "Signal-to-noise ratio"), fontsize=10)
    ax.grid(True, which="both", alpha=0.25)
    _legend(ax, result, extra + ([full_well] if full_well else []), loc="upper left")
    return fig


def snr_db(snr: np.ndarray) -> np.ndarray:
    """A signal-to-noise ratio in decibels, 20·log10(SNR)."""
    return 20.0 * np.log10(snr)


def _snr_model(ax: Axes, result: dict[str, Any]) -> list[Line2D]:
    """Model and ideal SNR curves, the dynamic-range arrow and the 18 % point; their legend handles."""
    floor_e, full_well_e = summary_value(result, "noise_floor_e"), summary_value(result, "full_well_e")
    if floor_e is None or floor_e <= 0 or full_well_e is None or full_well_e <= min(1.0, floor_e / 2.0):
        not_drawn_note(ax, [f"SNR model, dynamic range and noise floor not drawn: noise floor {floor_reason(result)}"
                            if floor_e is None or floor_e <= 0 else "SNR model not drawn: no positive full well"])
        return []
    s = np.geomspace(min(1.0, floor_e / 2.0), full_well_e, MODEL_SAMPLES)
    model = ax.plot(s, snr_db(s / np.sqrt(s + floor_e ** 2)), "-", color=MODEL_COLOUR, lw=1.5, zorder=2,
                    label="model S/√(S + floor²)")[0]
    ideal = ax.plot(s, snr_db(np.sqrt(s)), "--", color="#b8860b", lw=1.0, zorder=1, label="ideal shot noise √S")[0]
    handles = [model, ideal]
    handles.append(ax.axvline(floor_e, color="#555555", ls="--", lw=1.0, zorder=1,
                              label=quantity_text(result["summary"]["noise_floor_e"], "noise_floor_e")))
    if summary_value(result, "dynamic_range_stops") is not None:
        y = snr_db(np.sqrt(full_well_e)) * 0.08
        ax.annotate("", xy=(full_well_e, y), xytext=(floor_e, y),
                    arrowprops={"arrowstyle": "<->", "color": "#333333", "lw": 1.0})
        ax.text(math.sqrt(floor_e * full_well_e), y, _dynamic_range_text(result), ha="center", va="bottom",
                fontsize=8, color="#333333")
    snr18 = summary_value(result, "snr_18pct_db")
    if snr18 is not None:
        handles.append(ax.plot([0.18 * full_well_e], [snr18], "*", ms=11, color="#333333", ls="none", zorder=4,
                               label=quantity_text(result["summary"]["snr_18pct_db"], "snr_18pct_db"))[0])
    return handles


def _dynamic_range_text(result: dict[str, Any]) -> str:
    """``Dynamic range x stops (y dB)`` from the summary, values ± stderr."""
    stops, db = result["summary"]["dynamic_range_stops"], result["summary"]["dynamic_range_db"]
    return (f"{QUANTITIES['dynamic_range_stops'].label} "
            f"{format_value(Estimate.from_dict(stops))} {STOPS} ({format_value(Estimate.from_dict(db))} {DB})")


#: The report's figures, by file stem.
PLOTS: dict[str, Callable[[dict[str, Any]], Figure]] = {
    "photon-transfer": ptc_figure,
    "variance-vs-mean": variance_figure,
    "snr": snr_figure,
}


def figure_bytes(fig: Figure, fmt: str = "png") -> bytes:
    """The figure encoded as PNG or SVG; the same figure always gives the same bytes."""
    if fmt not in FORMATS:
        raise ValueError(f"unknown figure format {fmt!r} (expected one of {', '.join(FORMATS)})")
    buffer = io.BytesIO()
    with matplotlib.rc_context({"svg.hashsalt": "ptc", "svg.fonttype": "path"}):
        fig.savefig(buffer, format=fmt, dpi=DPI, metadata={"Date": None} if fmt == "svg" else None)
    return buffer.getvalue()


def render_plots(result: dict[str, Any], fmt: str = "png", not_drawn: list[dict[str, str]] | None = None
                 ) -> dict[str, bytes]:
    """Every figure of the report encoded as ``fmt``, keyed by its file name (``photon-transfer.png``...).

    A figure the result's values cannot make (e.g. nothing positive to put on a log axis) is left out
    and, when ``not_drawn`` is given, recorded there as ``{"figure", "reason"}``; a bad ``fmt`` raises.
    """
    if fmt not in FORMATS:
        raise ValueError(f"unknown figure format {fmt!r} (expected one of {', '.join(FORMATS)})")
    images = {}
    for stem, make in PLOTS.items():
        try:
            images[f"{stem}.{fmt}"] = figure_bytes(make(result), fmt)
        except (ValueError, ZeroDivisionError, FloatingPointError, TypeError, KeyError) as err:
            if not_drawn is not None:
                not_drawn.append({"figure": stem, "reason": f"could not be drawn from this result: {err}"})
    return images
