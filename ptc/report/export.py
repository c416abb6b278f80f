"""Exports of a ``ptc.fit/1`` result for other tools: a darktable noise profile, and CSV tables.

darktable (``noiseprofiles.json``, used by its *denoise (profiled)* module) describes the noise per
camera model and ISO by var(x) = a·x + b for each of R, G, B, with x the raw value normalized to
[0, 1] after the black and white level: x = (raw − black)/(white − black). ptc fits the same model
in DN above black, var = a_DN·S + b_DN, so with range = white − black

    a = a_DN / range,      b = b_DN / range²

b_DN is the whole fitted intercept (read noise and the 1/12 DN² of quantization, both real noise in
the file). G is the mean of Gr and Gb; a mono sensor gives the same values to all three.
"""

from __future__ import annotations

import copy
import csv
import io
import json
import math
from collections.abc import Iterable
from typing import Any

from ptc.core.errors import InputError
from ptc.core.quantities import SUMMARY_KEYS
from ptc.core.quantization import QUANTIZATION_VARIANCE_DN2, noise_without_quantization_dn
from ptc.core.version import __version__

#: darktable's channels, and the ptc channels averaged into each.
DARKTABLE_CHANNELS = (("R", ("R",)), ("G", ("Gr", "Gb")), ("B", ("B",)))
MONO = "mono"
DARKTABLE_VERSION = 0  # the ``version`` of darktable's noiseprofiles.json

POINT_COLUMNS = ("channel", "signal_dn", "variance_dn2", "variance_stderr_dn2", "noise_dn", "snr", "n_pixels",
                 "n_rejected", "used", "bin_low_dn", "bin_high_dn")


def channel_range_dn(result: dict[str, Any], channel: dict[str, Any]) -> float:
    """White level minus the channel's black level, DN: the span darktable normalizes to [0, 1].

    Raises
    ------
    InputError : the result has no white level, or it is not above the black level.
    """
    white = result["inputs"].get("white_level_dn")
    if white is None or not white > channel["black_level_dn"]:
        raise InputError(None, f"channel {channel['name']}: no white level above black ({white}); "
                               "darktable's normalization needs one")
    return float(white) - float(channel["black_level_dn"])


def normalized_affine(channel: dict[str, Any], range_dn: float) -> tuple[float, float]:
    """darktable's ``(a, b)`` of one ptc channel: its fitted (a_DN, b_DN) divided by range and range²."""
    fit = channel["fit"]
    if fit.get("a") is None or fit.get("b") is None:
        raise InputError(None, f"channel {channel['name']}: the fit has no slope or intercept")
    return fit["a"] / range_dn, fit["b"] / range_dn ** 2


def darktable_coefficients(result: dict[str, Any]) -> tuple[list[float], list[float]]:
    """``([a_R, a_G, a_B], [b_R, b_G, b_B])`` in darktable's normalized convention.

    Raises
    ------
    InputError : a channel is missing (Bayer needs R, Gr, Gb, B; else one ``mono``), or no white level.
    """
    by_name = {c["name"]: normalized_affine(c, channel_range_dn(result, c)) for c in result["channels"]}
    if set(by_name) == {MONO}:
        a, b = by_name[MONO]
        return [a] * 3, [b] * 3
    a_values, b_values = [], []
    for target, sources in DARKTABLE_CHANNELS:
        missing = [s for s in sources if s not in by_name]
        if missing:
            raise InputError(None, f"no {', '.join(missing)} channel for darktable's {target} "
                                   f"(channels: {', '.join(sorted(by_name))})")
        a_values.append(sum(by_name[s][0] for s in sources) / len(sources))
        b_values.append(sum(by_name[s][1] for s in sources) / len(sources))
    return a_values, b_values


def split_camera(camera: str | None) -> tuple[str | None, str | None]:
    """``(maker, model)`` from ptc's ``"Make Model"`` camera name: the first word and the rest."""
    words = (camera or "").split(maxsplit=1)
    return (words[0], words[1]) if len(words) == 2 else (None, None)


def darktable_profile(result: dict[str, Any], maker: str | None = None, model: str | None = None,
                      iso: int | None = None) -> dict[str, Any]:
    """One darktable profile entry: ``{"maker", "model", "comment", "profile": {"name", "iso", "a", "b"}}``.

    ``maker``, ``model`` and ``iso`` default to the result's camera (split at the first word) and ISO.

    Raises
    ------
    InputError : no maker/model or ISO known, or the coefficients cannot be made (see above).
    """
    guessed_maker, guessed_model = split_camera(result["inputs"].get("camera"))
    maker, model = maker or guessed_maker, model or guessed_model
    iso = iso if iso is not None else result["inputs"].get("iso")
    if not maker or not model:
        raise InputError(None, "the camera maker and model are unknown (give --maker and --model)")
    if iso is None or not iso > 0:
        raise InputError(None, "the ISO is unknown (give --iso)")
    a, b = darktable_coefficients(result)
    comment = (f"{model} measured by ptc {result.get('ptc_version') or __version__} "
               f"from {result['inputs'].get('n_frames')} frames")
    return {"maker": maker, "model": model, "comment": comment,
            "profile": {"name": f"{model} iso {round(iso)}", "iso": round(iso), "a": a, "b": b}}


def darktable_document(entry: dict[str, Any]) -> dict[str, Any]:
    """A whole ``noiseprofiles.json`` document holding only ``entry`` (from :func:`darktable_profile`)."""
    return merge_darktable({"version": DARKTABLE_VERSION, "noiseprofiles": []}, entry)


def merge_darktable(document: dict[str, Any], entry: dict[str, Any]) -> dict[str, Any]:
    """A copy of the ``noiseprofiles.json`` ``document`` with ``entry`` added, or replacing the profile of
    the same maker, model and ISO (maker and model matched case-insensitively); profiles stay sorted by ISO.

    The input is not modified. Raises InputError when ``document`` is not shaped like darktable's file.
    """
    check_darktable_document(document)
    merged = copy.deepcopy(document)
    makers = merged["noiseprofiles"]
    maker = _find_or_append(makers, "maker", entry["maker"], {"maker": entry["maker"], "models": []})
    model = _find_or_append(maker["models"], "model", entry["model"],
                            {"comment": entry["comment"], "model": entry["model"], "profiles": []})
    profiles = [p for p in model["profiles"] if p.get("iso") != entry["profile"]["iso"]]
    model["profiles"] = sorted(profiles + [copy.deepcopy(entry["profile"])], key=lambda p: p["iso"])
    return merged


def _find_or_append(items: list[dict[str, Any]], key: str, name: str, new: dict[str, Any]) -> dict[str, Any]:
    """The item whose ``key`` equals ``name`` (ignoring case), else ``new`` appended to ``items``."""
    for item in items:
        if str(item.get(key, "")).casefold() == name.casefold():
            return item
    items.append(new)
    return new


def check_darktable_document(document: Any) -> None:
    """Raise InputError unless ``document`` has darktable's shape: version, makers → models → profiles."""
    if not isinstance(document, dict) or not isinstance(document.get("noiseprofiles"), list):
        raise InputError(None, 'not a darktable noiseprofiles.json (no "noiseprofiles" list)')
    for maker in document["noiseprofiles"]:
        if not isinstance(maker, dict) or not isinstance(maker.get("models"), list):
            raise InputError(None, 'not a darktable noiseprofiles.json (a maker without a "models" list)')
        if any(not isinstance(m, dict) or not isinstance(m.get("profiles"), list) for m in maker["models"]):
            raise InputError(None, 'not a darktable noiseprofiles.json (a model without a "profiles" list)')


def darktable_json(document: dict[str, Any]) -> str:
    """The document laid out as darktable lays out its own file: nested objects indented by two spaces,
    every profile on one line (so a merge shows up in a diff as the lines it changed).
    """
    def block(key: str, children: list[dict[str, Any]], child_text, indent: str) -> str:
        inner = ",\n".join(child_text(child, indent + "  ") for child in children)
        return f'{indent}"{key}": [\n{inner}\n{indent}]' if children else f'{indent}"{key}": []'

    def fields(obj: dict[str, Any], skip: str, indent: str) -> list[str]:
        return [f"{indent}{json.dumps(k)}: {json.dumps(v, ensure_ascii=False)}" for k, v in obj.items() if k != skip]

    def profile_text(profile: dict[str, Any], indent: str) -> str:
        return indent + json.dumps(profile, ensure_ascii=False, allow_nan=False)

    def model_text(model: dict[str, Any], indent: str) -> str:
        lines = fields(model, "profiles", indent + "  ") + [block("profiles", model["profiles"], profile_text,
                                                                   indent + "  ")]
        return f"{indent}{{\n" + ",\n".join(lines) + f"\n{indent}}}"

    def maker_text(maker: dict[str, Any], indent: str) -> str:
        lines = fields(maker, "models", indent + "  ") + [block("models", maker["models"], model_text, indent + "  ")]
        return f"{indent}{{\n" + ",\n".join(lines) + f"\n{indent}}}"

    lines = fields(document, "noiseprofiles", "  ") + [block("noiseprofiles", document["noiseprofiles"], maker_text,
                                                             "  ")]
    return "{\n" + ",\n".join(lines) + "\n}\n"


def gain_and_read_noise(a: float, b: float, range_dn: float) -> tuple[float, float]:
    """``(gain e-/DN, read noise e-)`` back from darktable's normalized ``(a, b)`` and the range (DN).

    K = 1/(a·range); read noise = √(b·range² − 1/12)·K (quantization removed, as ``ptc fit`` does).
    """
    gain = 1.0 / (a * range_dn)
    return gain, noise_without_quantization_dn(b * range_dn ** 2, QUANTIZATION_VARIANCE_DN2) * gain


def point_rows(result: dict[str, Any]) -> Iterable[dict[str, Any]]:
    """Every photon-transfer bin of every channel as a row of :data:`POINT_COLUMNS`.

    noise_dn = √variance (empty where the variance is not positive), snr = signal_dn / noise_dn.
    """
    for channel in result["channels"]:
        for point in channel["points"]:
            variance, signal = point.get("variance_dn2"), point.get("signal_dn")
            noise = math.sqrt(variance) if variance is not None and variance > 0 else None
            snr = signal / noise if noise is not None and signal is not None else None
            yield {**{k: point.get(k) for k in POINT_COLUMNS}, "channel": channel["name"], "noise_dn": noise,
                   "snr": snr}


def summary_rows(result: dict[str, Any]) -> Iterable[dict[str, Any]]:
    """One row for the summary (channel ``all``) and one per channel: each figure, its stderr and flags."""
    scopes = [("all", result["summary"])] + [(c["name"], c) for c in result["channels"]]
    for name, figures in scopes:
        row: dict[str, Any] = {"channel": name}
        for key in SUMMARY_KEYS:
            entry = figures.get(key) or {}
            row[key], row[f"{key}_stderr"] = entry.get("value"), entry.get("stderr")
        row["flags"] = " ".join(sorted({f for k in SUMMARY_KEYS for f in (figures.get(k) or {}).get("flags", [])}))
        yield row


def summary_columns() -> tuple[str, ...]:
    """The summary CSV's columns: channel, every summary key (unit in its name) and its stderr, flags."""
    return ("channel",) + tuple(c for key in SUMMARY_KEYS for c in (key, f"{key}_stderr")) + ("flags",)


#: First characters that make a spreadsheet read a cell as a formula (``=cmd|' /C calc'!A0``), or
#: that some spreadsheets strip before doing so.
FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r", "\n", "\uff1d", "\uff0b", "\uff0d", "\uff20")


def csv_cell(value: Any) -> Any:
    """A value as a CSV cell: None empty, floats in full precision, and text that a spreadsheet would
    run as a formula (a channel name or flag from a result file) neutralised with a leading ``'``.
    Numbers are never changed (a negative number stays a number)."""
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str) and value.lstrip(" ").startswith(FORMULA_STARTS):
        return "'" + value
    return value


def csv_text(columns: tuple[str, ...], rows: Iterable[dict[str, Any]]) -> str:
    """Rows as CSV text with a header line (cells by :func:`csv_cell`)."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, lineterminator="\n", extrasaction="ignore")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: csv_cell(v) for k, v in row.items()})
    return buffer.getvalue()


def points_csv(result: dict[str, Any]) -> str:
    """The per-bin photon-transfer points of every channel as CSV (columns :data:`POINT_COLUMNS`)."""
    return csv_text(POINT_COLUMNS, point_rows(result))


def summary_csv(result: dict[str, Any]) -> str:
    """The summary and per-channel figures as CSV, one row per scope (columns :func:`summary_columns`)."""
    return csv_text(summary_columns(), summary_rows(result))

