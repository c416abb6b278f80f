"""Views of a ``ptc.sweep/1`` result: the table, the figures against ISO, the HTML page, darktable profiles.

Every function reads the plain sweep dict (``SweepResult.to_dict()`` or a saved file). Figures are on
log₂ axes against log₂ ISO (one stop per division), one colour per conversion-gain segment, open
symbols for digital ISOs, a dashed line at each conversion-gain switch and a red ring round each ISO
whose fit has findings (``inputs.findings``: noise-filtered, clipped black, ...); every point carries
its standard error as an error bar.
"""

from __future__ import annotations

import base64
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import FixedLocator, FuncFormatter, NullLocator

from ptc.core.atomic import write_atomically
from ptc.core.errors import InputError
from ptc.core.printable import printable
from ptc.core.quantization import QUANTIZATION_VARIANCE_DN2
from ptc.core.results import Estimate
from ptc.core.version import __version__
from ptc.report.export import (
    darktable_coefficients,
    darktable_document,
    darktable_profile,
    merge_darktable,
)
from ptc.report.html import INDEX, MIME_TYPES, STYLE, _e, _table, prepare_folder
from ptc.report.plots import FIGURE_SIZE_IN, TALL_FIGURE_SIZE_IN, figure_bytes
from ptc.report.text import align_rows, format_value

SWEEP_SCHEMA = "ptc.sweep/1"
SEGMENT_COLOURS = ("#1f4fbf", "#d62728", "#1b7a2b", "#7b3294")
DIGITAL_COLOUR = "#555555"
FINDING_COLOUR = "#d62728"
DR_KEYS = (("engineering_dr_stops", "engineering (full well / read noise)"),
           ("screen_dr_stops", "screen, DxO-style (SNR = 1)"),
           ("print_dr_stops", "print, DxO-style (8 MP)"),
           ("photographic_dr_stops", "photographic, PhotonsToPhotos-style (assumed formula)"))
SWEEP_STYLE = "td.kind { white-space: nowrap; }\n"
#: The darktable export's caveat, printed with every export of a sweep (docs/budget-and-exports.md).
DARKTABLE_CAVEAT = ("ptc: note: the darktable a, b are raw-domain (before white balance); if darktable's own "
                    "profiles are measured after white balance, R and B need the camera's multipliers w "
                    "(a·w, b·w²) — see docs/budget-and-exports.md")


# --- reading the sweep ---------------------------------------------------------------------------------

def rows(sweep: dict[str, Any]) -> list[dict[str, Any]]:
    """One plain row per ISO: the fit's summary entries, the model's per-ISO entry, findings codes."""
    model = {entry["iso"]: entry for entry in sweep["model"]["per_iso"]}
    digital = {d["iso"]: d for d in sweep["findings"]["digital_isos"]}
    out = []
    for setting in sweep["settings"]:
        iso, summary = setting["iso"], setting["result"]["summary"]
        codes = sorted({f.get("code", "?") for f in setting["result"]["inputs"].get("findings", [])})
        out.append({"iso": iso, "summary": summary, "model": model.get(iso, {}), "digital": digital.get(iso),
                    "findings": codes, "result": setting["result"]})
    return out


def _estimate(entry: dict[str, Any] | None) -> Estimate | None:
    return None if entry is None or entry.get("value") is None else Estimate.from_dict(entry)


def _text(entry: dict[str, Any] | None) -> str:
    estimate = _estimate(entry)
    return "—" if estimate is None else format_value(estimate)


def kind_text(row: dict[str, Any]) -> str:
    """``analog 1`` (segment index + 1) or ``digital ×2.00``."""
    if row["digital"] is not None:
        return f"digital ×{row['digital']['multiplier']['value']:.3g}"
    segment = row["model"].get("segment")
    return "analog" if segment is None else f"analog {segment + 1}"


# --- text ---------------------------------------------------------------------------------------------

def findings_lines(sweep: dict[str, Any]) -> list[str]:
    """The sweep's findings and segment fits, one per line."""
    f = sweep["findings"]
    lines = []
    switches = f["conversion_gain_switch_isos"]
    lines.append("conversion-gain switch: " + (", ".join(f"ISO {i:g}" for i in switches) if switches else "none found"))
    digital = ", ".join(f"ISO {d['iso']:g} (×{format_value(Estimate.from_dict(d['multiplier']))})"
                        for d in f["digital_isos"])
    lines.append("digital ISOs: " + (digital or "none found"))
    lines.append("ISO-invariant from: " + (f"ISO {f['iso_invariant_from']:g}" if f["iso_invariant_from"] else "—"))
    unity = _estimate(f["unity_gain_iso"])
    lines.append("unity gain (1 e-/DN): " + ("—" if unity is None else f"ISO {format_value(unity)}"
                                              + (f" [{', '.join(unity.flags)}]" if unity.flags else "")))
    for index, seg in enumerate(sweep["model"]["segments"]):
        lines.append(f"segment {index + 1} (ISO {seg['from_iso']:g}–{seg['to_iso']:g}): pre-gain noise "
                     f"{_text(seg['pre_gain_noise_e'])} e-, post-gain noise {_text(seg['post_gain_noise_dn'])} DN"
                     + (f", χ² {seg['chi2']:.1f}/{seg['dof']}" if seg.get("chi2") is not None else ""))
    lines += [f"withheld {w['figure']}: {w['reason']}" for w in f["withheld"]]
    lines += [f"not fitted ISO {g['iso']:g}: {g['reason']}" for g in f.get("failed_groups", [])]
    return lines


TABLE_HEADER = ("ISO", "kind", "gain e-/DN", "read noise DN", "read noise e-", "full well e-", "DR eng",
                "DR screen", "DR print", "DR photo", "findings")


def table_rows(sweep: dict[str, Any]) -> list[list[str]]:
    """The per-ISO table's rows, as text."""
    out = []
    for row in rows(sweep):
        s, m = row["summary"], row["model"]
        out.append([f"{row['iso']:g}", kind_text(row), _text(s["gain_e_per_dn"]), _text(s["read_noise_dn"]),
                    _text(s["read_noise_e"]), _text(s["full_well_e"])]
                   + [_text(m.get(key)) for key, _ in DR_KEYS] + [", ".join(row["findings"]) or ""])
    return out


def sweep_text(sweep: dict[str, Any]) -> str:
    """The per-ISO table and the findings, ready to print (names and reasons escaped, one line each)."""
    camera = printable(sweep.get("camera") or "unknown camera")
    head = f"{camera}: {len(sweep['settings'])} ISOs (DR in stops; photographic DR: assumed formula, docs/sweep.md)"
    return "\n".join([head, align_rows([TABLE_HEADER] + [tuple(r) for r in table_rows(sweep)]), ""]
                     + [printable(line) for line in findings_lines(sweep)]) + "\n"


# --- figures ------------------------------------------------------------------------------------------

def _new(size: tuple[float, float] = FIGURE_SIZE_IN) -> Figure:
    return Figure(figsize=size, layout="constrained")


def _iso_axis(ax: Axes, sweep: dict[str, Any], base: float = 2) -> None:
    """A log ISO axis ticked at the swept ISOs, labelled in plain numbers."""
    ax.set_xscale("log", base=base)
    ax.xaxis.set_major_locator(FixedLocator([s["iso"] for s in sweep["settings"]]))
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.xaxis.set_minor_locator(NullLocator())
    ax.tick_params(axis="x", labelsize=8)
    ax.set_xlabel("ISO (log₂ axis)" if base == 2 else "ISO (log axis)")


def _log2_axes(ax: Axes, sweep: dict[str, Any], ylabel: str) -> None:
    _iso_axis(ax, sweep)
    ax.set_yscale("log", base=2)
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.set_ylabel(ylabel)
    ax.grid(True, which="major", alpha=0.3)


def _style(row: dict[str, Any]) -> tuple[str, str]:
    """(edge colour, face colour) of an ISO's marker: its segment's colour, open for digital ISOs."""
    if row["digital"] is not None:
        return DIGITAL_COLOUR, "none"
    segment = row["model"].get("segment")
    colour = SEGMENT_COLOURS[segment % len(SEGMENT_COLOURS)] if segment is not None else DIGITAL_COLOUR
    return colour, colour


def _points(ax: Axes, sweep: dict[str, Any], value) -> None:
    """Each ISO's (value, stderr) from ``value(row)`` as a marker with its error bar."""
    for row in rows(sweep):
        got = value(row)
        if got is None or got[0] is None or not got[0] > 0:
            continue
        edge, face = _style(row)
        ax.errorbar([row["iso"]], [got[0]], yerr=[[min(got[1], 0.999 * got[0])], [got[1]]], fmt="o",
                    color=edge, markerfacecolor=face, markeredgecolor=edge, ms=6, capsize=3, lw=1)
        if row["findings"]:
            ax.plot([row["iso"]], [got[0]], "o", ms=14, markerfacecolor="none", markeredgecolor=FINDING_COLOUR)


def _switches(ax: Axes, sweep: dict[str, Any]) -> list[Line2D]:
    for iso in sweep["findings"]["conversion_gain_switch_isos"]:
        ax.axvline(iso, color="#444444", ls="--", lw=1)
    return [Line2D([], [], color="#444444", ls="--", lw=1, label="conversion-gain switch")] \
        if sweep["findings"]["conversion_gain_switch_isos"] else []


def _legend(ax: Axes, sweep: dict[str, Any], extra: list[Line2D]) -> None:
    handles = [Line2D([], [], marker="o", ls="", color=SEGMENT_COLOURS[i % len(SEGMENT_COLOURS)],
                      label=f"analog segment {i + 1}") for i in range(len(sweep["model"]["segments"]))]
    if sweep["findings"]["digital_isos"]:
        handles.append(Line2D([], [], marker="o", ls="", color=DIGITAL_COLOUR, markerfacecolor="none",
                              label="digital ISO"))
    if any(r["findings"] for r in rows(sweep)):
        handles.append(Line2D([], [], marker="o", ls="", ms=12, markerfacecolor="none",
                              markeredgecolor=FINDING_COLOUR, label="ISO with findings"))
    ax.legend(handles=handles + extra, fontsize=8, loc="best")


def _summary(key: str):
    def value(row):
        entry = row["summary"].get(key)
        return None if entry is None else (entry["value"], entry["stderr"] or 0.0)
    return value


def _segment_lines(ax: Axes, sweep: dict[str, Any], electrons: bool) -> list[Line2D]:
    """Each segment's two-stage model through its ISOs (DN, or input-referred e-)."""
    by_iso = {r["iso"]: r for r in rows(sweep)}
    drawn = False
    for index, seg in enumerate(sweep["model"]["segments"]):
        pre, post = _estimate(seg["pre_gain_noise_e"]), _estimate(seg["post_gain_noise_dn"])
        if pre is None or post is None:
            continue
        isos = np.array(seg["isos"])
        gains = np.array([by_iso[i]["summary"]["gain_e_per_dn"]["value"] for i in seg["isos"]])
        grid = np.geomspace(isos[0], isos[-1], 50)
        k = np.exp(np.interp(np.log(grid), np.log(isos), np.log(gains)))
        dn = np.sqrt((pre.value / k) ** 2 + post.value ** 2)
        ax.plot(grid, dn * k if electrons else dn, color=SEGMENT_COLOURS[index % len(SEGMENT_COLOURS)], lw=1)
        drawn = True
    return [Line2D([], [], color="#888888", lw=1, label="two-stage model σ_DN² = (σ_pre/K)² + σ_post²")] if drawn else []


def read_noise_figure(sweep: dict[str, Any]) -> Figure:
    """Read noise against ISO: in DN (top) and input-referred in e- (bottom), log₂ axes, with each
    segment's two-stage model, the conversion-gain switch and the digital ISOs (open symbols)."""
    fig = _new(TALL_FIGURE_SIZE_IN)
    top, bottom = fig.subplots(2, 1, sharex=True)
    for ax, key, unit, electrons in ((top, "read_noise_dn", "read noise (DN, log₂)", False),
                                     (bottom, "read_noise_e", "read noise (e-, log₂)", True)):
        _log2_axes(ax, sweep, unit)
        _points(ax, sweep, _summary(key))
        lines = _segment_lines(ax, sweep, electrons) + _switches(ax, sweep)
    _legend(top, sweep, lines)
    top.set_title(printable(f"{sweep.get('camera') or 'unknown camera'}: read noise against ISO"))
    return fig


def gain_figure(sweep: dict[str, Any]) -> Figure:
    """Conversion gain (e-/DN) against ISO on log₂ axes; the unity-gain ISO marked."""
    fig = _new()
    ax = fig.subplots()
    _log2_axes(ax, sweep, "gain (e-/DN, log₂)")
    _points(ax, sweep, _summary("gain_e_per_dn"))
    extra = _switches(ax, sweep)
    ax.axhline(1.0, color="#999999", lw=0.8, ls=":")
    unity = _estimate(sweep["findings"]["unity_gain_iso"])
    if unity is not None:
        ax.errorbar([unity.value], [1.0], xerr=[unity.stderr], fmt="D", color="black", ms=5, capsize=3)
        extra.append(Line2D([], [], marker="D", ls="", color="black",
                            label=f"unity gain: ISO {format_value(unity)}"))
    _legend(ax, sweep, extra)
    ax.set_title("Gain against ISO")
    return fig


def dynamic_range_figure(sweep: dict[str, Any]) -> Figure:
    """Dynamic range against ISO (stops): engineering, DxO-style screen and print (8 MP), and
    PhotonsToPhotos-style photographic DR (an assumed formula; needs the sensor size)."""
    fig = _new()
    ax = fig.subplots()
    _iso_axis(ax, sweep)
    ax.set_ylabel("dynamic range (stops)")
    ax.grid(True, alpha=0.3)
    per_iso = sweep["model"]["per_iso"]
    for (key, label), colour in zip(DR_KEYS, ("#444444", "#1f4fbf", "#1b7a2b", "#d62728")):
        points = [(e["iso"], e[key]["value"], e[key]["stderr"] or 0.0) for e in per_iso
                  if e.get(key) and e[key]["value"] is not None]
        if points:
            iso, value, err = (np.array(v) for v in zip(*points))
            ax.errorbar(iso, value, yerr=err, fmt="o-", color=colour, ms=4, capsize=2, lw=1, label=label)
    for iso in sweep["findings"]["conversion_gain_switch_isos"]:
        ax.axvline(iso, color="#444444", ls="--", lw=1)
    ax.legend(fontsize=8, loc="lower left")
    ax.set_title("Dynamic range against ISO")
    return fig


def darktable_points(row: dict[str, Any]) -> tuple[float, float, float, float] | None:
    """darktable's G-channel (a, b) of one ISO with errors from the fit's gain and read noise:
    a ∝ 1/K (same relative error), b ∝ read_noise_dn² + 1/12."""
    try:
        a_values, b_values = darktable_coefficients(row["result"])
    except InputError:
        return None
    s = row["summary"]
    gain, noise = s["gain_e_per_dn"], s["read_noise_dn"]
    a, b = a_values[1], b_values[1]
    a_err = a * (gain["stderr"] or 0.0) / gain["value"]
    total = noise["value"] ** 2 + QUANTIZATION_VARIANCE_DN2
    b_err = b * 2.0 * noise["value"] * (noise["stderr"] or 0.0) / total
    return a, a_err, b, b_err


def darktable_figure(sweep: dict[str, Any]) -> Figure:
    """darktable's noise-profile coefficients a (shot noise) and b (read noise), G channel, against
    ISO on log–log axes, as darktable's maintainers compare profiles."""
    fig = _new((9.0, 4.5))
    left, right = fig.subplots(1, 2)
    for ax, index, label in ((left, 0, "a (normalized signal)"), (right, 2, "b (normalized signal²)")):
        _iso_axis(ax, sweep, base=10)
        ax.tick_params(axis="x", labelrotation=60)
        ax.set_yscale("log")
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)

        def value(row, index=index):
            got = darktable_points(row)
            return None if got is None else (got[index], got[index + 1])
        _points(ax, sweep, value)
        _switches(ax, sweep)
    left.set_title("darktable a against ISO")
    right.set_title("darktable b against ISO")
    return fig


SWEEP_PLOTS = {"sweep-read-noise": read_noise_figure, "sweep-gain": gain_figure,
               "sweep-dynamic-range": dynamic_range_figure, "sweep-darktable": darktable_figure}


# --- HTML ---------------------------------------------------------------------------------------------

def render_sweep_html(sweep: dict[str, Any], images: dict[str, bytes]) -> str:
    """The sweep's page, its figures embedded as data URIs."""
    blocks = []
    for name, data in images.items():
        stem, fmt = name.rsplit(".", 1)
        caption = " ".join((SWEEP_PLOTS[stem].__doc__ or "").split())
        uri = f"data:{MIME_TYPES[fmt]};base64,{base64.b64encode(data).decode('ascii')}"
        blocks.append(f'<figure><img src="{uri}" alt="{_e(caption)}">'
                      f"<figcaption>{_e(caption)} (<code>{_e(name)}</code>)</figcaption></figure>")
    geometry = sweep["model"]["sensor"]
    size = (f"{geometry['width_mm']:g} × {geometry['height_mm']:g} mm" if geometry["width_mm"] else "unknown size")
    camera = sweep.get("camera") or "unknown camera"
    body = "\n".join([
        "<h1>ISO sweep report</h1>",
        f'<p class="sub">{_e(camera)} — {len(sweep["settings"])} ISOs; sensor {geometry["pixels_x"]} × '
        f'{geometry["pixels_y"]} px ({_e(geometry["pixels_source"])}), {_e(size)}; ptc '
        f'{_e(sweep.get("ptc_version") or __version__)}, schema <code>{_e(sweep["schema"])}</code></p>',
        "<h2>Findings</h2>", "<ul>" + "".join(f"<li>{_e(line)}</li>" for line in findings_lines(sweep)) + "</ul>",
        "<h2>Per ISO</h2>",
        _table(list(TABLE_HEADER), table_rows(sweep), ["num", "kind", "num", "num", "num", "num", "num", "num", "num",
                                                       "num", "flags"]),
        '<p class="sub">Dynamic ranges in stops. DR photo is a PhotonsToPhotos-style photographic DR: SNR 20 '
        "over a square circle of confusion of side diagonal/1500 — an assumed formula, reverse-engineered "
        "from published points (docs/sweep.md). Standard errors treat full well and read noise as "
        "independent (an upper bound).</p>",
        "<h2>Figures</h2>", "\n".join(blocks),
    ])
    return (f'<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
            f'<meta name="viewport" content="width=device-width, initial-scale=1">\n'
            f"<title>{_e('ISO sweep report — ' + camera)}</title>\n"
            f"<style>{STYLE}{SWEEP_STYLE}</style>\n</head>\n<body>\n{body}\n</body>\n</html>\n")


def write_sweep_report(sweep: dict[str, Any], folder: str | os.PathLike, fmt: str = "png",
                       force: bool = False) -> Path:
    """Write the sweep's figures and ``index.html`` into ``folder`` (as :func:`ptc.report.html.write_report`)."""
    target = prepare_folder(folder, force)
    images = {f"{stem}.{fmt}": figure_bytes(make(sweep), fmt) for stem, make in SWEEP_PLOTS.items()}
    for name, data in images.items():
        write_atomically(target / name, data, force)
    write_atomically(target / INDEX, render_sweep_html(sweep, images), force)
    return target / INDEX


# --- darktable ----------------------------------------------------------------------------------------

def darktable_sweep_document(sweep: dict[str, Any], maker: str | None = None, model: str | None = None,
                             into: dict[str, Any] | None = None) -> dict[str, Any]:
    """A noiseprofiles.json document with one profile per ISO of the sweep's camera (added to a copy
    of ``into`` when given)."""
    entries = [darktable_profile(s["result"], maker, model, round(s["iso"])) for s in sweep["settings"]]
    document = darktable_document(entries[0]) if into is None else merge_darktable(into, entries[0])
    for entry in entries[1:]:
        document = merge_darktable(document, entry)
    return document


def read_sweep_file(path: str) -> dict[str, Any] | None:
    """The ``ptc.sweep/1`` result in ``path``, or None when the file is JSON of another schema (or not
    JSON: the caller's own reader names the problem).

    Raises InputError when it says ``ptc.sweep/1`` but lacks the keys a report needs.
    """
    if not Path(path).is_file():  # a FIFO would block the read: the caller's reader names the problem
        return None
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError):
        return None
    if not isinstance(data, dict) or data.get("schema") != SWEEP_SCHEMA:
        return None
    missing = [k for k in ("settings", "findings", "model") if not isinstance(data.get(k), (list, dict))]
    missing += [f"settings[{i}].{k}" for i, s in enumerate(data.get("settings") or [])
                for k in ("iso", "result") if not isinstance(s, dict) or k not in s]
    if missing:
        raise InputError(path, f"incomplete {SWEEP_SCHEMA} result (missing {', '.join(missing)})")
    return data
