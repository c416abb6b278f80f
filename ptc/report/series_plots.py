"""Figures drawn from a ``ptc.fit/1`` result's series data: dark signal vs exposure, linearity, and the
photon transfer curve of an EMVA 1288 series.

They need data only some results carry: dark frames at several exposures (``inputs.calibration_sets``
after ``ptc fit BURST --dark ...``, or an EMVA series' dark levels), signal at several exposures or
photon counts (an EMVA series' ``inputs.levels``, or flats at ≥ 3 exposures), or the series levels
themselves. Each figure function raises :class:`FigureSkipped` with the reason when its data is
absent; :func:`render_result_plots` draws what it can and lists what it skipped and why. Figures are
built without pyplot and encoded by :func:`ptc.report.plots.figure_bytes` (same input, same bytes).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from ptc.characterize.series import SeriesParameters
from ptc.estimate.fit import weighted_line
from ptc.report.plots import (
    DN,
    ELECTRONS,
    FIGURE_SIZE_IN,
    MODEL_COLOUR,
    MODEL_SAMPLES,
    OTHER_COLOUR,
    TALL_FIGURE_SIZE_IN,
    _new_figure,
    channel_colour,
    figure_bytes,
    figure_title,
    quantity_text,
    summary_value,
)

#: Linearity fit range as fractions of saturation when the result does not record one (EMVA: 5–95 %).
DEFAULT_LINEARITY_RANGE = SeriesParameters().linearity_range
#: Colours of the dark-frame temperatures, coldest first (none of them a channel colour).
TEMPERATURE_COLOURS = ("#17becf", "#7b3294", "#e08214", "#8c510a", "#35978f")
SATURATION_COLOUR = "#b2182b"
#: Deviation panel limit (%) at least this wide; points beyond the fitted ones' spread are pinned to it.
MIN_DEVIATION_LIMIT_PERCENT = 0.5


class FigureSkipped(Exception):
    """A figure cannot be drawn from this result; ``reason`` says what data is missing."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


# ---------------------------------------------------------------------------------------------
# Data from the result.

@dataclass(frozen=True)
class DarkSeries:
    """Dark frames at several exposures, as the result records them.

    exposure_s : per dark group (s).  mean_dn, variance_dn2 : its mean level (DN, black included) and
    pixel-averaged temporal variance (DN²).  cluster : index into ``currents`` of each group.
    currents : per temperature, (temperature °C or None, fitted dark current entry in e-/s).
    gain : conversion gain K, e-/DN, or None.  source : where the points come from.
    """

    exposure_s: np.ndarray
    mean_dn: np.ndarray
    variance_dn2: np.ndarray
    cluster: np.ndarray
    currents: list[tuple[float | None, dict[str, Any]]]
    gain: float | None
    source: str


def series_levels(result: dict[str, Any]) -> list[dict[str, Any]]:
    """The EMVA series levels (``inputs.levels``) or FigureSkipped when the result is not a series."""
    levels = result["inputs"].get("levels")
    if not levels:
        raise FigureSkipped("not an EMVA 1288 series result (no inputs.levels)")
    return levels


def dark_series(result: dict[str, Any]) -> DarkSeries:
    """Dark groups from ``inputs.calibration_sets``, else an EMVA series' distinct dark levels.

    Raises FigureSkipped when neither gives darks at two or more exposure times.
    """
    gain = summary_value(result, "gain_e_per_dn")
    sets = result["inputs"].get("calibration_sets")
    if sets:
        darks = [g for g in sets.get("groups", []) if g["kind"] == "dark"]
        currents = [(c.get("temperature_c"), c) for c in sets.get("dark_current", [])]
        cluster = [nearest_temperature(g.get("temperature_c"), [t for t, _ in currents]) for g in darks]
        series = DarkSeries(*_columns(darks, ("exposure_s", "mean_dn", "variance_dn2")), np.array(cluster, int),
                            currents, gain, "dark sets (inputs.calibration_sets)")
    elif result["inputs"].get("levels"):
        unique = list({lv["dark"]: lv for lv in result["inputs"]["levels"]}.values())
        current = result["summary"].get("dark_current_e_per_s")
        exposure, mean, variance = _columns(unique, ("exposure_s", "dark_dn", "dark_variance_dn2"))
        series = DarkSeries(exposure, mean, variance, np.zeros(len(unique), int),
                            [(None, current)] if current else [], gain, "EMVA series dark levels")
    else:
        raise FigureSkipped("no dark frames: needs --dark sets (inputs.calibration_sets) or an EMVA series")
    if np.unique(series.exposure_s).size < 2:
        raise FigureSkipped("dark frames at one exposure time only: no dark-current slope to draw")
    return series


def nearest_temperature(temperature: float | None, temperatures: list[float | None]) -> int:
    """Index of the temperature closest to ``temperature`` (unknown matches unknown); 0 when none fits."""
    distances = [0.0 if t == temperature else math.inf if t is None or temperature is None else abs(t - temperature)
                 for t in temperatures]
    return int(np.argmin(distances)) if distances else 0


def _columns(records: list[dict[str, Any]], keys: tuple[str, ...]) -> list[np.ndarray]:
    """Fields of a list of records as float arrays (``null`` → NaN), one per key."""
    return [np.array([np.nan if r.get(k) is None else r[k] for r in records], dtype=float) for k in keys]


@dataclass(frozen=True)
class LinearityData:
    """Signal against the quantity it should be proportional to.

    x : photons per pixel or exposure time (``x_label`` with its unit ``x_unit``).  signal_dn : mean
    signal above dark (DN).  fitted : the points inside the linearity range.  source : where they come from.
    """

    x: np.ndarray
    x_label: str
    x_unit: str
    signal_dn: np.ndarray
    fitted: np.ndarray
    source: str


def linearity_data(result: dict[str, Any]) -> LinearityData:
    """An EMVA series' levels against photons (exposure when photons are unknown), else flats from
    ``inputs.calibration_sets`` at ≥ 3 exposures, dark-subtracted; FigureSkipped when neither."""
    low, high = result["parameters"].get("series", {}).get("linearity_range", DEFAULT_LINEARITY_RANGE)
    if result["inputs"].get("levels"):
        levels = result["inputs"]["levels"]
        photons, exposure, signal = _columns(levels, ("photons", "exposure_s", "signal_dn"))
        saturation = result["inputs"].get("saturation_level", {}).get("signal_dn") or float(np.nanmax(signal))
        fitted = (signal >= low * saturation) & (signal <= high * saturation)
        if np.all(photons[fitted] > 0):
            return LinearityData(photons, "Irradiation (photons per pixel)", "photon", signal, fitted,
                                 "EMVA series levels")
        return LinearityData(exposure, "Exposure time (s)", "s", signal, fitted,
                             "EMVA series levels (no photon counts)")
    flats = flat_signals(result)
    span = (result["inputs"].get("white_level_dn") or math.inf) - black_level_dn(result)
    fitted = (flats[1] >= low * span) & (flats[1] <= high * span)
    return LinearityData(flats[0], "Exposure time (s)", "s", flats[1], fitted,
                         "flat sets (inputs.calibration_sets), nearest dark subtracted")


def flat_signals(result: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """Exposure (s) and dark-subtracted mean signal (DN) of the flat groups, in order of exposure.

    Each flat's dark is the dark group nearest in exposure, else the measured or metadata black level.
    Raises FigureSkipped with fewer than 3 distinct flat exposures."""
    groups = (result["inputs"].get("calibration_sets") or {}).get("groups", [])
    flats = sorted((g for g in groups if g["kind"] == "flat"), key=lambda g: g["exposure_s"])
    if len({g["exposure_s"] for g in flats}) < 3:
        raise FigureSkipped("no signal at 3 or more exposures: needs an EMVA series (inputs.levels) or flats "
                            "(--flat) at 3 or more exposure times")
    darks = [g for g in groups if g["kind"] in ("dark", "bias")]
    black = black_level_dn(result)
    exposure = np.array([g["exposure_s"] for g in flats], dtype=float)
    dark = [min(darks, key=lambda d: abs(d["exposure_s"] - f["exposure_s"]))["mean_dn"] if darks else black
            for f in flats]
    return exposure, np.array([g["mean_dn"] for g in flats], dtype=float) - np.array(dark)


def black_level_dn(result: dict[str, Any]) -> float:
    """The measured black level (DN) when the dark sets gave one, else the mean metadata black level."""
    measured = summary_value(result, "measured_black_level_dn")
    return measured if measured is not None else float(np.mean(result["inputs"]["black_level_dn"]))


# ---------------------------------------------------------------------------------------------
# Figures.

def dark_signal_figure(result: dict[str, Any]) -> Figure:
    """Dark signal vs exposure time: mean dark level (DN) with the fitted dark current, and the dark
    frames' temporal variance (DN²) with the slope that current's shot noise implies (I/K², DN²/s).

    Points are the dark groups (all pixels, hot ones included); the line has the reported dark current
    (hot pixels excluded) as its slope, anchored at the points. The right axis gives the dark signal in
    electrons above the zero-exposure level. One colour per temperature.
    """
    darks = dark_series(result)
    fig = _new_figure(TALL_FIGURE_SIZE_IN)
    top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=(3, 1.6))
    handles, anchor = [], None
    x = np.linspace(0.0, float(np.max(darks.exposure_s)) * 1.05, MODEL_SAMPLES)
    for index in sorted(set(darks.cluster.tolist())):
        pick, colour = darks.cluster == index, TEMPERATURE_COLOURS[index % len(TEMPERATURE_COLOURS)]
        temperature, current = darks.currents[index] if index < len(darks.currents) else (None, None)
        label = "dark frames" + ("" if temperature is None else f" at {temperature:.3g} °C")
        handles.append(top.plot(darks.exposure_s[pick], darks.mean_dn[pick], "o", ms=5, color=colour, label=label)[0])
        bottom.plot(darks.exposure_s[pick], darks.variance_dn2[pick], "o", ms=5, color=colour)
        slope_dn = dark_current_dn_per_s(current, darks.gain)
        if slope_dn is not None:
            offset = anchored_offset(darks.exposure_s[pick], darks.mean_dn[pick], slope_dn)
            anchor = offset if anchor is None else anchor
            handles.append(top.plot(x, offset + slope_dn * x, "-", lw=1.3, color=colour,
                                    label=_current_label(current, slope_dn))[0])
            shot = slope_dn / darks.gain
            bottom.plot(x, anchored_offset(darks.exposure_s[pick], darks.variance_dn2[pick], shot) + shot * x,
                        "--", lw=1.1, color=colour)
    if anchor is not None:
        gain = darks.gain
        right = top.secondary_yaxis("right", functions=(lambda dn: (dn - anchor) * gain,
                                                        lambda e: e / gain + anchor))
        right.set_ylabel(f"Dark signal above zero exposure ({ELECTRONS})")
    else:
        top.text(0.02, 0.04, "dark current not measured: points only", transform=top.transAxes, fontsize=8)
    top.set_ylabel(f"Mean dark level ({DN})")
    top.set_title(figure_title(result, "Dark signal vs exposure time"), fontsize=10)
    top.legend(handles=handles, fontsize=8, loc="upper left", framealpha=0.9, title=darks.source, title_fontsize=8)
    bottom.plot([], [], "--", color=OTHER_COLOUR, label="dark-current shot noise, slope I/K²")
    bottom.legend(fontsize=8, loc="upper left", framealpha=0.9)
    bottom.set_ylabel(f"Temporal variance ({DN}²)")
    bottom.set_xlabel("Exposure time (s)")
    for ax in (top, bottom):
        ax.grid(True, alpha=0.25)
        ax.set_xlim(left=0)
    return fig


def dark_current_dn_per_s(current: dict[str, Any] | None, gain: float | None) -> float | None:
    """A dark-current entry (e-/s) as a slope in DN/s, or None when it or the gain is unknown."""
    if not current or current.get("value") is None or gain is None:
        return None
    return current["value"] / gain


def anchored_offset(x: np.ndarray, y: np.ndarray, slope: float) -> float:
    """The intercept of the least-squares line of fixed ``slope`` through (x, y): mean(y − slope·x)."""
    return float(np.mean(y - slope * x))


def _current_label(current: dict[str, Any], slope_dn: float) -> str:
    """``Dark current x ± y e-/s (z DN/s)`` for a legend."""
    return quantity_text(current, "dark_current_e_per_s") + f" ({slope_dn:.4g} {DN}/s)"


def linearity_figure(result: dict[str, Any]) -> Figure:
    """Linearity: mean signal above dark (DN) vs irradiation (photons per pixel, or exposure time) with
    the straight line fitted over the linearity range, and underneath the deviation from it in %.

    The line is fitted with relative weights (1/signal², as EMVA 1288) to the filled points; hollow
    points lie outside the range (near dark or saturation) and are pinned to the panel's edge when
    they deviate beyond it. The linearity error is half the spread of the filled deviations.
    """
    data = linearity_data(result)
    if np.count_nonzero(data.fitted) < 3 or np.ptp(data.x[data.fitted]) == 0:
        raise FigureSkipped("fewer than 3 levels with different irradiation inside the linearity range")
    theta, _, _ = weighted_line(data.x[data.fitted], data.signal_dn[data.fitted], data.signal_dn[data.fitted] ** 2)
    line = theta[0] * data.x + theta[1]
    with np.errstate(divide="ignore", invalid="ignore"):
        deviation = 100.0 * (data.signal_dn - line) / line
    fig = _new_figure(TALL_FIGURE_SIZE_IN)
    top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=(3, 1.3))
    colour = channel_colour(_channel_name(result))
    _filled_and_hollow(top, data.x, data.signal_dn, data.fitted, colour)
    x = np.linspace(0.0, float(np.nanmax(data.x)), MODEL_SAMPLES)
    inside = x <= np.max(data.x[data.fitted])
    top.plot(x, np.where(inside, theta[0] * x + theta[1], np.nan), "-", lw=1.2, color=MODEL_COLOUR, zorder=2,
             label=f"straight line {theta[0]:.4g} {DN}/{data.x_unit} · x {theta[1]:+.3g} {DN}")
    top.plot(x, np.where(inside, np.nan, theta[0] * x + theta[1]), ":", lw=1.1, color=MODEL_COLOUR, zorder=2)
    limit = max(MIN_DEVIATION_LIMIT_PERCENT, 1.3 * float(np.nanmax(np.abs(deviation[data.fitted]))))
    _filled_and_hollow(bottom, data.x, np.clip(deviation, -limit, limit), data.fitted, colour)
    bottom.axhline(0.0, color="#444444", lw=0.9)
    bottom.set_ylim(-limit * 1.05, limit * 1.05)
    top.set_ylabel(f"Mean signal above dark ({DN})")
    top.set_title(figure_title(result, "Linearity"), fontsize=10)
    top.legend(handles=top.get_legend_handles_labels()[0] + _linearity_extra(result), fontsize=8,
               loc="upper left", framealpha=0.9, title=data.source, title_fontsize=8)
    bottom.set_ylabel("Deviation (%)")
    bottom.set_xlabel(data.x_label)
    for ax in (top, bottom):
        ax.grid(True, alpha=0.25)
    return fig


def _channel_name(result: dict[str, Any]) -> str:
    """The one channel's name for single-channel data (``mono``), else a name no channel has (grey)."""
    names = result["inputs"].get("channel_names") or []
    return names[0] if len(names) == 1 else "all channels"


def _filled_and_hollow(ax: Axes, x: np.ndarray, y: np.ndarray, filled: np.ndarray, colour: str) -> None:
    """Filled dots where ``filled`` (labelled: used in the fit), hollow rings elsewhere."""
    ax.plot(x[filled], y[filled], "o", ms=4, color=colour, zorder=3, label="level used in the fit")
    ax.plot(x[~filled], y[~filled], "o", ms=5, mfc="none", mec=colour, mew=1.1, zorder=3,
            label="level outside the fit range")


def _linearity_extra(result: dict[str, Any]) -> list[Line2D]:
    """A legend line with the summary's linearity error, when it was measured."""
    if summary_value(result, "linearity_error_percent") is None:
        return []
    text = quantity_text(result["summary"]["linearity_error_percent"], "linearity_error_percent")
    return [Line2D([], [], ls="none", label=text)]


def series_ptc_figure(result: dict[str, Any]) -> Figure:
    """Photon transfer of an EMVA 1288 series: temporal variance (DN²) vs mean signal above dark (DN) of
    every level, up to and past saturation, with the fit a·S + b, its range shaded and saturation marked.

    Filled levels entered the fit, hollow ones did not (above the fit range, or past saturation where
    the variance collapses). The burst figures (photon-transfer, variance-vs-mean) show only the fitted
    levels.
    """
    levels = series_levels(result)
    signal, variance = _columns(levels, ("signal_dn", "variance_dn2"))
    channel = result["channels"][0]
    fit, colour = channel["fit"], channel_colour(channel["name"])
    low, high = fit["signal_range_dn"]
    fitted = (signal >= low) & (signal <= high)
    fig = _new_figure(FIGURE_SIZE_IN)
    ax = fig.add_subplot()
    _filled_and_hollow(ax, signal, variance, fitted, colour)
    x = np.linspace(0.0, float(np.nanmax(signal)), MODEL_SAMPLES)
    model = fit["a"] * x + fit["b"]
    ax.plot(x, np.where(x <= high, model, np.nan), "-", lw=1.3, color=MODEL_COLOUR, zorder=2,
            label=f"fit a·S + b: a = {fit['a']:.4g} {DN}/e-, b = {fit['b']:.3g} {DN}²")
    ax.plot(x, np.where(x > high, model, np.nan), ":", lw=1.1, color=MODEL_COLOUR, zorder=2,
            label="fit extrapolated")
    ax.axvspan(low, high, color="#000000", alpha=0.06, lw=0, label="fit range")
    _saturation_marker(ax, result, signal, variance)
    ax.set_xlabel(f"Mean signal above dark S ({DN})")
    ax.set_ylabel(f"Temporal variance ({DN}²)")
    ax.set_xlim(left=0)
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.25)
    ax.set_title(figure_title(result, "Photon transfer of the series"), fontsize=10)
    ax.legend(fontsize=8, loc="upper left", framealpha=0.9)
    return fig


def _saturation_marker(ax: Axes, result: dict[str, Any], signal: np.ndarray, variance: np.ndarray) -> None:
    """A vertical line and a star at the saturation level, labelled with the saturation capacity."""
    saturation = result["inputs"].get("saturation_level")
    if not saturation or saturation.get("signal_dn") is None:
        return
    at = int(np.nanargmin(np.abs(signal - saturation["signal_dn"])))
    label = f"saturation ({saturation.get('label', '')})"
    if "saturation_capacity_e" in result["summary"]:
        label += ": " + quantity_text(result["summary"]["saturation_capacity_e"], "saturation_capacity_e")
    ax.axvline(signal[at], color=SATURATION_COLOUR, ls="-.", lw=1.0, zorder=1)
    ax.plot([signal[at]], [variance[at]], "*", ms=12, color=SATURATION_COLOUR, zorder=4, label=label)


#: The result-only figures, by file stem (each raises FigureSkipped when its data is absent).
RESULT_PLOTS: dict[str, Callable[[dict[str, Any]], Figure]] = {
    "dark-signal": dark_signal_figure,
    "linearity": linearity_figure,
    "series-photon-transfer": series_ptc_figure,
}


def render_result_plots(result: dict[str, Any], fmt: str = "png") -> tuple[dict[str, bytes], list[dict[str, str]]]:
    """The result-only figures that this result has data for, keyed by file name (``dark-signal.png``...),
    and one ``{"figure", "reason"}`` record for each figure skipped."""
    images, skipped = {}, []
    for stem, make in RESULT_PLOTS.items():
        try:
            images[f"{stem}.{fmt}"] = figure_bytes(make(result), fmt)
        except FigureSkipped as why:
            skipped.append({"figure": stem, "reason": why.reason})
    return images, skipped


def caption(make: Callable[..., Figure]) -> str:
    """A figure function's caption: the first paragraph of its docstring on one line."""
    return " ".join((make.__doc__ or "").strip().split("\n\n")[0].split())

