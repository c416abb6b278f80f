"""Readable text tables of a fit result, labelled and united from the quantity registry."""

from __future__ import annotations

import math
import textwrap

from ptc.core.findings import finding_caveats, finding_lines
from ptc.core.printable import printable, whole
from ptc.core.quantities import QUANTITIES, REPORT_KEYS
from ptc.core.results import Estimate, FitResult

CLAMPED = "read_noise_clamped_at_zero"


def format_value(estimate: Estimate, digits: int = 4) -> str:
    """``value ± stderr`` with the standard error to two significant digits and the value to match;
    ``n/a`` when there is no value, or when it is a read noise clamped at 0 (not a measurement)."""
    value, err = estimate.value, estimate.stderr
    if not math.isfinite(value) or (CLAMPED in estimate.flags and value == 0):
        return "n/a"
    if not math.isfinite(err) or err <= 0:
        return f"{value:.{digits}g}"
    decimals = max(0, 1 - int(math.floor(math.log10(err))))
    return f"{value:.{decimals}f} ± {err:.{decimals}f}"


def summary_table(result: FitResult) -> str:
    """The summary as an aligned table: quantity, value ± standard error, unit, flags."""
    rows = [("quantity", "value ± stderr", "unit", "flags")]
    for key in REPORT_KEYS:
        if key in result.summary:
            q, e = QUANTITIES[key], result.summary[key]
            rows.append((f"{q.label}", format_value(e, q.digits), q.unit, ", ".join(e.flags)))
    return align_rows(rows)


def channel_table(result: FitResult) -> str:
    """Per-channel gain, read noise and fit quality, one row per CFA channel."""
    rows = [("channel", "gain e-/DN", "read noise e-", "read noise DN", "black DN", "clip DN",
             "fit range DN", "χ²/dof")]
    for c in result.channels:
        lo, hi = c.fit.signal_range_dn
        rows.append((c.name, format_value(c.estimates["gain_e_per_dn"]), format_value(c.estimates["read_noise_e"]),
                     format_value(c.estimates["read_noise_dn"]), f"{c.black_level_dn:g}", f"{c.clip_level_dn:g}",
                     f"{whole(lo)}…{whole(hi)}", f"{c.fit.chi2:.0f}/{c.fit.dof}"))
    return align_rows(rows)


def inputs_line(result: FitResult) -> str:
    """One line saying what was measured: frames, camera, size, settings, drift."""
    i = result.inputs
    parts = [f"{i['n_frames']} frames", i.get("camera") or "unknown camera", f"{i['width']}×{i['height']}",
             i["cfa_pattern"]]
    if i.get("iso"):
        parts.append(f"ISO {i['iso']:g}")
    if i.get("exposure_s"):
        parts.append(f"{i['exposure_s']:g} s")
    if i.get("format") == "raw_series":
        parts.insert(0, f"photon-transfer series of {len(i.get('levels', []))} levels (flats at several exposures)")
    drift = i["illumination"]["drift_percent"]
    parts.append(f"illumination drift {drift['value']:.3f} % (corrected)" if drift["value"] is not None else "")
    return ", ".join(p for p in parts if p)


def findings_section(findings: list[dict]) -> list[str]:
    """The findings as lines (``findings:`` then one per finding), with the caveats they imply; empty when none."""
    if not findings:
        return []
    caveats = [f"NOTE: {text}" for text in finding_caveats(findings)]
    return ["findings (camera raw):"] + [f"  {line}" for line in finding_lines(findings)] + caveats + [""]


def notes(result: FitResult) -> list[str]:
    """What the reader should know before using the figures, one line each: what was assumed, frames
    left out and why, motion, and why figures are missing."""
    lines = [f"assumed: {note}" for note in result.inputs.get("assumptions", [])]
    left_out = left_out_line(result)
    if left_out:
        lines.append(left_out)
    alignment = result.inputs.get("alignment") or {}
    if alignment and not alignment.get("static", True):
        removed = alignment.get("pixels_removed", {})
        masked = removed.get("misalignment", 0) + removed.get("motion", 0) - removed.get("both", 0)
        lines.append(f"the scene moved by up to {alignment['largest_shift_px']:.2f} ± "
                     f"{alignment.get('largest_shift_stderr_px', 0.0):.2f} px between frames: aligned by whole CFA "
                     f"periods{' (frames read twice)' if alignment.get('second_read') else ''}, {masked} pixels "
                     f"masked (misaligned or moving); figures flagged aligned_burst")
        if alignment.get("rigid") is False:
            lines.append("the frames do not move as one translation (shift errors up to "
                         f"{alignment.get('largest_shift_stderr_px', 0.0):.2f} px: rotation, distortion or little "
                         "to align on): whole-period alignment leaves misalignment the masks may not catch")
    read_noise = result.summary.get("read_noise_e")
    if read_noise is not None and CLAMPED in read_noise.flags:
        why = "the fitted intercept (variance at zero signal) is negative"
        if any("black level" in a for a in result.inputs.get("assumptions", [])):
            why += ": the assumed black level is probably wrong (give --black, or --bias/--dark frames)"
        lines.append(f"read noise, noise floor and dynamic range not reported: {why}")
    return lines


def left_out_line(result: FitResult) -> str:
    """``"7 of 24 frames left out: shift above 16 px (5), unreadable (2)"``, or "" when every frame was used."""
    reasons: dict[str, int] = {}
    alignment = result.inputs.get("alignment") or {}
    frames = alignment.get("frames", []) if alignment.get("matchable", True) else []  # unmatched: all used
    max_shift = result.parameters.get("align", {}).get("max_shift_px")
    for frame in frames:
        if not frame.get("used", True):
            why = ("shift not measurable (no structure to match)" if not frame.get("measured", True)
                   else f"shift above {max_shift:g} px" if max_shift is not None else "shift too large")
            reasons[why] = reasons.get(why, 0) + 1
    for skipped in result.inputs.get("skipped", []):
        reasons[skipped["reason"]] = reasons.get(skipped["reason"], 0) + 1
    if not reasons:
        return ""
    total = max(len(frames), result.inputs.get("n_frames", 0)) + len(result.inputs.get("skipped", []))
    return f"{sum(reasons.values())} of {total} frames left out: " + ", ".join(
        f"{why} ({n})" if len(reasons) > 1 else why for why, n in reasons.items())


#: Width the text report's prose lines are wrapped to (tables are as wide as their columns).
TEXT_WIDTH = 100


def full_report(result: FitResult) -> str:
    """Inputs line, method lines, summary table, notes, channel table and the skipped stages (one per
    line), ready to print: prose wrapped to :data:`TEXT_WIDTH` columns, control characters escaped."""
    skipped = [f"{s['stage']}: {s['reason']}" for s in result.stages["skipped"]] or ["nothing"]
    return "\n".join([*wrap([inputs_line(result), *method_lines(result)]), "", summary_table(result),
                      *([""] + wrap([f"note — {line}" for line in notes(result)]) if notes(result) else []), "",
                      channel_table(result), "", *wrap(findings_section(result.inputs.get("findings", []))),
                      "skipped:", *wrap(skipped, indent="  ")]) + "\n"


def wrap(lines: list[str], indent: str = "") -> list[str]:
    """Each line escaped (:func:`ptc.core.printable.printable`) and wrapped to :data:`TEXT_WIDTH` columns,
    its continuation indented by two more spaces."""
    return [part for line in lines
            for part in textwrap.wrap(printable(line), TEXT_WIDTH, initial_indent=indent,
                                      subsequent_indent=indent + "  ") or [indent]]


def method_lines(result: FitResult) -> list[str]:
    """One line per figure whose method the result names (``inputs.method``), and the row-flicker finding."""
    lines = [f"method: {key} — {text}" for key, text in result.inputs.get("method", {}).items()]
    flicker = result.inputs.get("row_flicker") or {}
    if flicker.get("detected"):
        found = [s for s in flicker["steps"] if s["detected"]]
        low, high = min(s["ratio_min"] for s in found), max(s["ratio_max"] for s in found)
        lines.append(f"row_flicker: row bands varying from frame to frame (rolling-shutter flicker or row noise) in "
                     f"{len(found)} of {len(flicker['steps'])} step channels (row-wise frame ratios {low:.3f}–{high:.3f})"
                     + ("; removed per row band before the variance" if flicker.get("corrected") else ""))
    return lines


def align_rows(rows: list[tuple[str, ...]]) -> str:
    """Rows of cells as left-aligned columns, a dashed rule under the header row; each cell escaped
    (:func:`ptc.core.printable.printable`: a file name, unit or camera name in a cell stays one cell)."""
    rows = [tuple(printable(cell) for cell in row) for row in rows]
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip() for row in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
