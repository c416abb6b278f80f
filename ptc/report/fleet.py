"""Views of a ``ptc.fleet/1`` document: the console table and the one-page fleet report.

The page shows, per figure and settings, its distribution over the units (each unit's value with its
standard error, the median and the ±``outlier_sigma`` robust-σ band, outliers marked), the summary
table, the failed units with their errors, and links to each unit's own report (``units/<unit>/<n>/``).
"""

from __future__ import annotations

import base64
import os
import re
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from ptc.characterize.fleet import fit_results
from ptc.characterize.sweep import SCHEMA as SWEEP_SCHEMA
from ptc.core.atomic import write_atomically
from ptc.core.printable import printable
from ptc.report.html import INDEX, STYLE, _e, _table, prepare_folder, write_report
from ptc.report.plots import DPI, figure_bytes
from ptc.report.sweep import write_sweep_report
from ptc.report.text import align_rows

#: Figures drawn on the page when at least two units have them at one ISO (every figure is in the table).
PLOTTED = ("gain_e_per_dn", "read_noise_e", "full_well_e", "dynamic_range_stops")
UNITS_FOLDER = "units"


def settings_label(iso, exposure_s) -> str:
    """``ISO 100, 0.01 s`` (what is known of it)."""
    parts = [f"ISO {iso:g}" if iso else "", f"{exposure_s:.4g} s" if exposure_s else ""]
    return ", ".join(p for p in parts if p) or "settings unknown"


def fleet_text(document: dict[str, Any]) -> str:
    """The console summary: one row per unit and result, then each figure's distribution and the outliers
    (unit names and errors escaped: :func:`ptc.report.text.align_rows`)."""
    rows = [("unit", "settings", "gain e-/DN", "read noise e-", "full well e-", "error")]
    for unit in document["units"]:
        for result in (r for each in unit["results"] for r in fit_results(each)):
            summary, inputs = result["summary"], result["inputs"]
            rows.append((unit["unit"], settings_label(inputs.get("iso"), inputs.get("exposure_s")),
                         *(_short(summary.get(k)) for k in ("gain_e_per_dn", "read_noise_e", "full_well_e")), ""))
        if unit["error"] is not None:
            rows.append((unit["unit"], "", "", "", "", unit["error"]))
    lines = [align_rows(rows), ""]
    distribution = distribution_rows(document, PLOTTED)
    if distribution:
        lines += [align_rows([DISTRIBUTION_HEADER] + distribution), ""]
    failed = document["summary"]["units_failed"]
    lines.append(f"{len(document['units']) - len(failed)} of {len(document['units'])} units characterized"
                 + (f"; failed: {', '.join(printable(unit) for unit in failed)}" if failed else ""))
    return "\n".join(lines) + "\n"


DISTRIBUTION_HEADER = ("figure", "ISO", "units", "median", "robust σ", "min (unit)", "max (unit)", "outliers")


def distribution_rows(document: dict[str, Any], figures: tuple[str, ...] | None = None) -> list[tuple[str, ...]]:
    """One row of text cells per figure (of ``figures``; None: all) and ISO of the summary
    (see :data:`DISTRIBUTION_HEADER`)."""
    figures = figures or tuple(e["figure"] for e in document["summary"]["figures"])
    return [(e["figure"], settings_label(e["iso"], None), str(e["n_units"]), f"{e['median']:.5g}",
             "—" if e["robust_sigma"] is None else f"{e['robust_sigma']:.3g}",
             f"{e['min']['value']:.5g} ({e['min']['unit']})", f"{e['max']['value']:.5g} ({e['max']['unit']})",
             ", ".join(f"{o['unit']} ({o['robust_sigmas']:+.1f}σ)" for o in e["outliers"]) or "none")
            for e in document["summary"]["figures"] if e["figure"] in figures]


def _short(entry: dict | None) -> str:
    """``value ± stderr`` in 4 significant digits, or ``—``."""
    if not entry or entry.get("value") is None:
        return "—"
    stderr = entry.get("stderr")
    return f"{entry['value']:.4g}" + ("" if stderr is None else f" ± {stderr:.2g}")


def unit_folder(unit: str) -> str:
    """A folder name for a unit's name (characters other than letters, digits, ``.-_`` become ``_``)."""
    return re.sub(r"[^A-Za-z0-9._-]", "_", unit) or "_"


def write_fleet_report(document: dict[str, Any], folder: str | os.PathLike, force: bool = False) -> Path:
    """Write each unit's report (``units/<unit>/<n>/index.html``, one per result) and the fleet page
    ``index.html`` into ``folder``; returns the page's path. Refuses a non-empty folder unless ``force``."""
    target = prepare_folder(folder, force)
    links: dict[str, list[tuple[str, str]]] = {}
    for unit in document["units"]:
        for n, result in enumerate(unit["results"]):
            folder = target / UNITS_FOLDER / unit_folder(unit["unit"]) / str(n)
            if result.get("schema") == SWEEP_SCHEMA:
                page, label = write_sweep_report(result, folder, force=True), f"ISO sweep ({len(result['settings'])} ISOs)"
            else:
                page = write_report(result, folder, force=True)
                label = settings_label(result["inputs"].get("iso"), result["inputs"].get("exposure_s"))
            links.setdefault(unit["unit"], []).append((label, page.relative_to(target).as_posix()))
    images = {f"{entry['figure']}-{k}": figure_bytes(distribution_figure(entry, document))
              for k, entry in enumerate(document["summary"]["figures"])
              if entry["figure"] in PLOTTED and entry["n_units"] > 1}
    write_atomically(target / INDEX, render_fleet_html(document, images, links), force=True)
    return target / INDEX


def distribution_figure(entry: dict[str, Any], document: dict[str, Any]) -> Figure:
    """One figure over the units: each unit's value ± standard error, the fleet median and its
    ±outlier_sigma robust-σ band; outliers in red."""
    points = []
    for unit in document["units"]:
        for result in (r for each in unit["results"] for r in fit_results(each)):
            inputs = result["inputs"]
            value = result["summary"].get(entry["figure"])
            if value and value.get("value") is not None and inputs.get("iso") == entry["iso"]:
                points.append((unit["unit"], value["value"], value.get("stderr") or 0.0))
    outliers = {o["unit"] for o in entry["outliers"]}
    fig = Figure(figsize=(7.0, 2.6), dpi=DPI, layout="constrained")
    ax = fig.add_subplot()
    x = np.arange(len(points))
    for i, (name, value, stderr) in enumerate(points):
        ax.errorbar([i], [value], yerr=[stderr], fmt="o", color="#c0392b" if name in outliers else "#2c6fbb",
                    capsize=3)
    ax.axhline(entry["median"], color="#555", lw=1, label="median")
    if entry["robust_sigma"]:
        k = document["parameters"]["outlier_sigma"]
        ax.axhspan(entry["median"] - k * entry["robust_sigma"], entry["median"] + k * entry["robust_sigma"],
                   color="#999", alpha=0.15, label=f"±{k:g} robust σ")
    ax.set_xticks(x, [p[0] for p in points], rotation=30 if len(points) > 8 else 0, ha="right" if len(points) > 8 else "center")
    ax.set_ylabel(f"{entry['figure']} ({entry['unit_of_measure']})")
    ax.set_title(f"{entry['figure']} — {settings_label(entry['iso'], None)}, {len(points)} units",
                 fontsize=10)
    ax.legend(fontsize=8, loc="best")
    return fig


def render_fleet_html(document: dict[str, Any], images: dict[str, bytes],
                      links: dict[str, list[tuple[str, str]]]) -> str:
    """The fleet page: distributions, summary table, units (with links), engine and parameters."""
    summary = document["summary"]
    blocks = [f'<figure><img src="data:image/png;base64,{base64.b64encode(data).decode("ascii")}" '
              f'alt="{_e(name)}"></figure>' for name, data in images.items()]
    unit_rows = []
    for unit in document["units"]:
        pages = " · ".join(f'<a href="{_e(href)}">{_e(label)}</a>' for label, href in links.get(unit["unit"], []))
        metadata = ", ".join(f"{k}={v}" for k, v in unit["metadata"].items())
        error = f'<span class="err">{_e(unit["error"])}</span>' if unit["error"] else "ok"
        unit_rows.append(f"<tr><td>{_e(unit['unit'])}</td><td>{_e(metadata)}</td><td>{pages or '—'}</td>"
                         f"<td>{error}</td></tr>")
    engine = document["engine"]
    n_failed = len(summary["units_failed"])
    body = "\n".join([
        "<h1>Fleet report</h1>",
        f'<p class="sub">{len(document["units"])} units, {n_failed} failed; {_e(engine["name"])} '
        f'{_e(engine["version"])} at <code>{_e(engine["scheduler"])}</code>, {engine["workers"]} workers; '
        f'ptc {_e(document["ptc_version"])}, schema <code>{_e(document["schema"])}</code></p>',
        "<h2>Distributions</h2>", "\n".join(blocks) or "<p>No figure to draw.</p>",
        "<h2>Summary</h2>",
        _table([*DISTRIBUTION_HEADER[:-1], f"outliers (> {document['parameters']['outlier_sigma']:g} robust σ)"],
               [list(row) for row in distribution_rows(document)], ["", "", "num", "num", "num", "num", "num", ""]),
        "<h2>Units</h2>",
        '<div class="scroll"><table>\n<tr><th>unit</th><th>metadata</th><th>reports</th><th>status</th></tr>\n'
        + "\n".join(unit_rows) + "\n</table></div>",
    ])
    return (f'<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
            f'<meta name="viewport" content="width=device-width, initial-scale=1">\n<title>Fleet report</title>\n'
            f"<style>{STYLE} .err {{ color: #a33; }}</style>\n</head>\n<body>\n{body}\n</body>\n</html>\n")
