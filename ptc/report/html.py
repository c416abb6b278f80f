"""The report folder: the figures and one self-contained HTML page (``index.html``) of a result.

The page embeds its figures as base64 data URIs, so ``index.html`` alone can be mailed or archived;
the figure files sit beside it for slides and papers. Everything is read from the plain ``ptc.fit/1``
dict, so a report can be made from any saved result. Labels and units come from the quantity registry.
"""

from __future__ import annotations

import base64
import html
import os
import shutil
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from ptc.core.atomic import check_target, current_umask, probe_folder, temp_path, write_atomically
from ptc.core.errors import InputError
from ptc.core.findings import FINDING_CODES, finding_caveats
from ptc.core.printable import whole
from ptc.core.quantities import QUANTITIES, REPORT_KEYS
from ptc.core.results import Estimate
from ptc.core.version import __version__
from ptc.estimate.pixel_maps import PixelData
from ptc.report.budget import budget_figure, budget_lines, level_header, level_rows, noise_budget, spec_from_result
from ptc.report.maps import PIXEL_PLOTS, render_pixel_plots
from ptc.report.plots import PLOTS, channel_colour, figure_bytes, render_plots
from ptc.report.series_plots import RESULT_PLOTS, render_result_plots
from ptc.report.text import format_value

INDEX = "index.html"
MIME_TYPES = {"png": "image/png", "svg": "image/svg+xml"}
#: The per-channel figures shown in the channel table, in this order.
CHANNEL_KEYS = ("gain_e_per_dn", "read_noise_e", "read_noise_dn", "noise_floor_e", "full_well_e",
                "dynamic_range_stops")

STYLE = """
body { font: 15px/1.45 system-ui, -apple-system, "Segoe UI", sans-serif; color: #222; margin: 0 auto;
       max-width: 1120px; padding: 24px; }
h1 { font-size: 1.6em; margin: 0 0 4px; } h2 { font-size: 1.2em; margin: 32px 0 8px; }
.sub { color: #555; margin: 0 0 16px; }
.scroll { overflow-x: auto; }
table { border-collapse: collapse; margin: 8px 0; font-size: 0.92em; }
th, td { border-bottom: 1px solid #ddd; padding: 4px 8px; text-align: left; vertical-align: top; }
th { background: #f4f4f4; } .num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
td.flags { color: #a33; } td.note { color: #555; }
.swatch { display: inline-block; width: 0.8em; height: 0.8em; border-radius: 50%; margin-right: 6px; }
figure { margin: 16px 0 28px; } figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
figcaption { color: #555; font-size: 0.9em; margin-top: 4px; }
details { margin: 6px 0; } code { font-size: 0.9em; }
"""


BUDGET_STEM = "noise-budget"


def write_report(result: dict[str, Any], folder: str | os.PathLike, fmt: str = "png", force: bool = False,
                 pixels: PixelData | None = None, inputs: Iterable[str | os.PathLike] = ()) -> Path:
    """Write the figures (``fmt``: ``"png"`` or ``"svg"``) and ``index.html`` into ``folder``; return the page's path.

    ``result`` is the plain ``ptc.fit/1`` dict (``load_result`` or ``FitResult.to_dict()``); ``pixels``
    the per-pixel data the JSON does not hold (maps, sampled pixels, defect and PRNU maps), when the
    report is written by the run itself. Figures without their data are listed with the reason.

    Everything is drawn first and written into a temporary folder beside ``folder``, which then
    takes its place (:func:`place_files`): a report that fails half-way leaves nothing behind. An
    existing non-empty folder is refused unless ``force`` (then the report's files are replaced,
    other files are left alone); none of ``inputs`` is ever replaced.

    Raises
    ------
    InputError : the folder is a file, is not empty (without ``force``), or cannot be created.
    """
    inputs = list(inputs)
    target = check_folder(folder, force, inputs)
    not_drawn: list[dict[str, str]] = []
    images = render_plots(result, fmt, not_drawn)
    more, skipped = render_result_plots(result, fmt)
    skipped = not_drawn + skipped
    images.update(more)
    pixel_images, pixel_skipped = render_pixel_plots(pixels, fmt)
    images.update(pixel_images)
    budget = budget_or_none(result)
    if budget is not None:
        images[f"{BUDGET_STEM}.{fmt}"] = figure_bytes(budget_figure(budget), fmt)
    page = render_html(result, images, skipped + pixel_skipped).encode("utf-8")
    place_files(target, {**images, INDEX: page}, force, inputs)
    return target / INDEX


def place_files(target: Path, files: dict[str, bytes], force: bool = False,
                inputs: Iterable[str | os.PathLike] = ()) -> None:
    """Write ``files`` (name → bytes) into a temporary folder beside ``target``, then rename it to
    ``target`` (absent or empty), or move each file into ``target`` (non-empty, with ``force``).

    The temporary folder is removed whatever happens (an error, Ctrl-C, SIGTERM).
    """
    staging = temp_path(target)  # named before it exists: a signal at any point finds it to remove
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        staging.mkdir(mode=0o700)
    except OSError as err:
        shutil.rmtree(staging, ignore_errors=True)
        raise InputError(str(target), f"cannot create the folder: {err.strerror or err}") from None
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    try:
        for name, data in files.items():
            write_atomically(staging / name, data)
        if target.is_dir() and not any(target.iterdir()):
            target.rmdir()
        if not target.exists():
            os.chmod(staging, 0o777 & ~current_umask())
            os.rename(staging, target)
            return
        for name in files:
            check_target(target / name, force, inputs, probe=False)
            os.replace(staging / name, target / name)
    except OSError as err:
        raise InputError(str(target), f"cannot write the report: {err.strerror or err}") from None
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def prepare_folder(folder: str | os.PathLike, force: bool = False) -> Path:
    """The folder, created if missing (for pages that write their files one by one, such as the fleet's);
    refuses a file, or a non-empty folder unless ``force``."""
    target = check_folder(folder, force)
    try:
        target.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise InputError(str(target), f"cannot create the folder: {err.strerror or err}") from None
    return target


def check_folder(folder: str | os.PathLike, force: bool = False, inputs: Iterable[str | os.PathLike] = ()) -> Path:
    """Raise InputError unless ``folder`` can take a report: not a file, empty or absent (or ``force``),
    no input among the report's file names, and in a folder where files can be created."""
    target = Path(folder)
    if target.exists() and not target.is_dir():
        raise InputError(str(target), "is a file, expected a folder for the report")
    if target.is_dir() and any(target.iterdir()) and not force:
        raise InputError(str(target), "is not empty (use --force to write the report into it)")
    if target.is_dir():
        check_target(target / INDEX, True, inputs)
    else:
        existing = next((p for p in target.parents if p.is_dir()), Path("."))
        probe_folder(existing / target.name)
    return target


def render_html(result: dict[str, Any], images: dict[str, bytes], not_drawn: list[dict] = ()) -> str:
    """The whole page as one HTML document, ``images`` (file name → PNG/SVG bytes) embedded inline;
    ``not_drawn`` lists the figures left out, ``{"figure", "reason"}``."""
    inputs = result["inputs"]
    body = "\n".join([
        "<h1>Photon transfer report</h1>",
        f'<p class="sub">{_e(inputs.get("camera") or "unknown camera")} — {inputs["n_frames"]} frames; '
        f'ptc {_e(result.get("ptc_version") or __version__)}, schema <code>{_e(result["schema"])}</code></p>',
        "<h2>Summary</h2>", summary_table(result), findings_html(result["inputs"].get("findings", [])),
        "<h2>Figures</h2>", figures(images), not_drawn_table(not_drawn),
        "<h2>Channels</h2>", channel_table(result), flags_section(result),
        "<h2>Noise budget</h2>", budget_section(result),
        "<h2>Inputs</h2>", inputs_table(inputs), files_list(inputs["files"]),
        "<h2>Stages</h2>", stages_section(result["stages"]),
        "<h2>Parameters</h2>", parameters_table(result["parameters"]),
    ])
    title = f"Photon transfer report — {inputs.get('camera') or 'unknown camera'}"
    return (f'<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
            f'<meta name="viewport" content="width=device-width, initial-scale=1">\n<title>{_e(title)}</title>\n'
            f"<style>{STYLE}</style>\n</head>\n<body>\n{body}\n</body>\n</html>\n")


def summary_table(result: dict[str, Any]) -> str:
    """The summary figures: quantity, value ± stderr, unit, flags and meaning, from the registry."""
    rows = []
    for key in REPORT_KEYS:
        if key in result["summary"]:
            q, entry = QUANTITIES[key], result["summary"][key]
            rows.append([q.label, _value(entry, key), q.unit, ", ".join(entry["flags"]), q.description])
    return _table(["quantity", "value ± stderr", "unit", "flags", "meaning"], rows,
                  classes=["", "num", "", "flags", "note"])


def findings_html(findings: list[dict[str, Any]]) -> str:
    """The camera-raw findings as a table (code, what it is, the message) with the caveats they imply;
    empty when there are none."""
    if not findings:
        return ""
    rows = [[f["code"], FINDING_CODES[f["code"]].label, f["message"]] for f in findings]
    notes = "".join(f'<p class="note"><strong>Note:</strong> {_e(text)}</p>' for text in finding_caveats(findings))
    return "<h3>Findings (camera raw)</h3>" + _table(["code", "finding", "message"], rows,
                                                     classes=["", "", "note"]) + notes


def channel_table(result: dict[str, Any]) -> str:
    """One column per CFA channel: its figures ± stderr, levels, bins used and fit quality."""
    channels = result["channels"]
    rows = [[QUANTITIES[k].label, QUANTITIES[k].unit] + [_value(c[k], k) if k in c else "n/a" for c in channels]
            for k in CHANNEL_KEYS]
    rows += [[label, unit] + [show(c) for c in channels] for label, unit, show in CHANNEL_ROWS]
    names = [c["name"] for c in channels]
    return _table(["quantity", "unit"] + names, rows, classes=["", ""] + ["num"] * len(names),
                  header_swatches=[None, None] + [channel_colour(n) for n in names])


def _channel_flags(channel: dict[str, Any]) -> str:
    """The flags of a channel's figures and of its fit, each once."""
    flags = {f for k in CHANNEL_KEYS for f in (channel.get(k) or {}).get("flags", [])} | set(channel["fit"]["flags"])
    return ", ".join(sorted(flags)) or "none"


#: The channel table's rows after the figures: label, unit, and how to show a channel's value.
CHANNEL_ROWS = (
    ("black level", "DN", lambda c: f"{c['black_level_dn']:g}"),
    ("clip level", "DN", lambda c: f"{c['clip_level_dn']:.1f}"),
    ("pixels", "", lambda c: f"{c.get('n_pixels', '–')}"),
    ("bins used / binned", "", lambda c: f"{sum(p['used'] for p in c['points'])} / {len(c['points'])}"),
    ("fit range", "DN", lambda c: " … ".join("–" if x is None else whole(x) for x in c["fit"]["signal_range_dn"])),
    ("χ² / degrees of freedom", "", lambda c: f"{'–' if c['fit']['chi2'] is None else format(c['fit']['chi2'], '.1f')}"
                                             f" / {c['fit']['dof']}"),
    ("flags", "", _channel_flags),
)


def inputs_table(inputs: dict[str, Any]) -> str:
    """What was measured: camera, size, pattern, settings, levels and the illumination drift."""
    drift = inputs["illumination"]["drift_percent"]
    drift_q = QUANTITIES["illumination_drift_percent"]
    rows = [
        ["frames", f"{inputs['n_frames']}"],
        ["camera", inputs.get("camera") or "unknown"],
        ["format", inputs.get("format") or "unknown"],
        ["size", f"{inputs['width']} × {inputs['height']} px"],
        ["CFA pattern", f"{inputs['cfa_pattern']} (channels {', '.join(inputs['channel_names'])})"],
        ["ISO", _known(inputs.get("iso"))],
        ["exposure", _known(inputs.get("exposure_s"), "s")],
        ["temperature", _known(inputs.get("temperature_c"), "°C")],
        ["black level", " / ".join(", ".join(f"{v:g}" for v in row) for row in inputs["black_level_dn"]) + " DN"],
        ["white level", _known(inputs.get("white_level_dn"), "DN")],
        ["bits per sample", _known(inputs.get("bits_per_sample"))],
        [f"{drift_q.label}", drift_text(drift, inputs["illumination"].get("reference_pixels", 0), drift_q.unit)],
        ["non-finite values", f"{inputs.get('nonfinite_values', 0)}"],
    ]
    return _table(["input", "value"], rows)


def drift_text(drift: dict[str, Any], reference_pixels: int, unit: str) -> str:
    """The drift figure and how it was measured; "not measured" when no reference pixel carried it
    (a series, or a scene without well-exposed tiles)."""
    if not reference_pixels:
        return "not measured (no reference pixels: a series has no burst to track)"
    flags = f" ({', '.join(drift['flags'])})" if drift["flags"] else " (corrected)"
    return f"{_value(drift, 'illumination_drift_percent')} {unit}{flags} over {reference_pixels} reference pixels"


#: What each flag of a result means, for the report's glossary (the table in docs/schema.md).
FLAG_MEANINGS = {
    "model_misfit": "the fit's χ²/dof is significantly above 1: the model does not describe the points within their "
                    "errors (nonlinearity, fixed pattern, clipping); standard errors were scaled by √(χ²/dof)",
    "channels_disagree": "the CFA channels' fits differ beyond their errors: the summary's errors were scaled "
                         "(a camera's digital gain on some channels is named in the method lines)",
    "read_noise_clamped_at_zero": "the fitted intercept came out negative and was clamped: the read noise is not "
                                  "measured, only bounded",
    "quantization_limited": "the read noise is below the quantization step (0.5 DN): not a reliable analog read noise",
    "from_white_level": "the full well comes from the file's white level",
    "from_highest_signal": "the full well comes from the highest signal measured (the clip point)",
    "precision_target_not_reached": "--precision was set and the frames ran out before the target was reached",
    "not_corrected": "illumination drift was measured but not removed (--no-drift-correction)",
    "upper_limit": "an upper limit, not a measurement",
    "lower_limit": "a lower limit, not a measurement",
    "not_measured": "the data cannot support this figure: withheld",
    "row_flicker": "rolling-shutter flicker bands were found and removed per row band",
    "two_level": "gain from one flat level against bias frames (Janesick), not a fitted curve",
    "dark_shot_transfer": "gain from the darks' mean and variance slopes against exposure",
}


def flags_section(result: dict[str, Any]) -> str:
    """A glossary of the flags that appear in the result ("" when none does)."""
    found = sorted({f for e in _estimates(result) for f in e.get("flags", []) if isinstance(f, str)}
                   | {f for c in result["channels"] for f in c["fit"].get("flags", [])})
    if not found:
        return ""
    rows = [[f"<code>{_e(f)}</code>", _e(FLAG_MEANINGS.get(f, "see docs/schema.md (Flags)"))] for f in found]
    return "<h2>Flags</h2>\n" + _table(["flag", "meaning"], rows)


def _estimates(result: dict[str, Any]) -> list[dict[str, Any]]:
    """Every {value, stderr, unit, flags} entry of the summary and the channels."""
    sections = [result["summary"], *result["channels"]]
    return [e for s in sections for e in s.values() if isinstance(e, dict) and "value" in e]


def files_list(files: list[str]) -> str:
    """The input files, folded away under a one-line summary."""
    items = "".join(f"<li><code>{_e(f)}</code></li>" for f in files)
    return f"<details><summary>{len(files)} files</summary><ul>{items}</ul></details>"


def stages_section(stages: dict[str, Any]) -> str:
    """The stages that ran, and a table of the skipped ones with the reason."""
    ran = ", ".join(stages["ran"])
    skipped = _table(["skipped stage", "reason"], [[s["stage"], s["reason"]] for s in stages["skipped"]])
    return f"<p>Ran: {_e(ran)}.</p>\n{skipped}"


def parameters_table(parameters: dict[str, Any]) -> str:
    """Every parameter the result was made with, one row per dotted name."""
    return _table(["parameter", "value"], [[name, _plain(value)] for name, value in flatten(parameters)],
                  classes=["", "num"])


def flatten(tree: dict[str, Any], prefix: str = "") -> Iterable[tuple[str, Any]]:
    """The leaves of a nested dict as (``dotted.name``, value) pairs, in order."""
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            yield from flatten(value, f"{name}.")
        else:
            yield name, value


def not_drawn_table(not_drawn: list[dict]) -> str:
    """The figures left out and why, or nothing."""
    if not not_drawn:
        return ""
    return "<p>Figures not drawn:</p>\n" + _table(["figure", "reason"], [[d["figure"], d["reason"]] for d in not_drawn])


def budget_or_none(result: dict[str, Any]):
    """The noise budget of a result, or None when it cannot be made (:func:`budget_problem` says why)."""
    try:
        return noise_budget(spec_from_result(result))
    except InputError:
        return None


def budget_problem(result: dict[str, Any]) -> str:
    """Why a result has no noise budget (the reason :func:`spec_from_result` or the budget gave)."""
    try:
        noise_budget(spec_from_result(result))
    except InputError as err:
        return err.reason
    return ""


def budget_section(result: dict[str, Any]) -> str:
    """The noise budget tables (levels; model and dynamic range), or a one-line note when there is none."""
    budget = budget_or_none(result)
    if budget is None:
        return f"<p>No noise budget: {_e(budget_problem(result))}.</p>"
    header = level_header()
    return "\n".join([_table(header, level_rows(budget), classes=[""] + ["num"] * (len(header) - 1)),
                      _table(["quantity", "value", "unit"], [list(r) for r in budget_lines(budget)],
                             classes=["", "num", ""])])


def figures(images: dict[str, bytes]) -> str:
    """Each image as an inline ``<figure>`` (a data URI), captioned by its figure function's first paragraph."""
    blocks = []
    makers = {**PLOTS, **RESULT_PLOTS, **{stem: f for stem, (f, _) in PIXEL_PLOTS.items()}, BUDGET_STEM: budget_figure}
    for name, data in images.items():
        stem, fmt = name.rsplit(".", 1)
        caption = " ".join((makers[stem].__doc__ or "").strip().split("\n\n")[0].split())
        uri = f"data:{MIME_TYPES[fmt]};base64,{base64.b64encode(data).decode('ascii')}"
        blocks.append(f'<figure><img src="{uri}" alt="{_e(caption)}">'
                      f"<figcaption>{_e(caption)} (<code>{_e(name)}</code>)</figcaption></figure>")
    return "\n".join(blocks)


def _table(header: list[str], rows: list[list[str]], classes: list[str] | None = None,
           header_swatches: list[str | None] | None = None) -> str:
    """An HTML table of escaped text; ``classes`` per column, ``header_swatches`` a colour dot per header cell."""
    classes = classes or [""] * len(header)
    dots = header_swatches or [None] * len(header)
    head = "".join(f"<th{_class(cls)}>{_swatch(dot)}{_e(h)}</th>" for h, cls, dot in zip(header, classes, dots))
    lines = ["<tr>" + "".join(f"<td{_class(cls)}>{_e(cell)}</td>" for cell, cls in zip(row, classes)) + "</tr>"
             for row in rows]
    return f'<div class="scroll"><table>\n<tr>{head}</tr>\n' + "\n".join(lines) + "\n</table></div>"


def _class(name: str) -> str:
    """A ``class`` attribute, or nothing for an empty name."""
    return f' class="{name}"' if name else ""


def _swatch(colour: str | None) -> str:
    """A coloured dot (the channel's plot colour), or nothing."""
    return f'<span class="swatch" style="background:{colour}"></span>' if colour else ""


def _value(entry: dict[str, Any], key: str) -> str:
    """``value ± stderr`` of a JSON entry, with the registry's digits."""
    return format_value(Estimate.from_dict(entry), QUANTITIES[key].digits)


def _known(value: float | None, unit: str = "") -> str:
    """A number with its unit, or ``unknown``."""
    return "unknown" if value is None else f"{value:g}{' ' + unit if unit else ''}"


def _plain(value: Any) -> str:
    """A parameter value as text: floats in short form, lists joined by commas."""
    if isinstance(value, list):
        return ", ".join(_plain(v) for v in value)
    return f"{value:g}" if isinstance(value, float) else str(value)


def _e(text: str) -> str:
    return html.escape(str(text), quote=True)
