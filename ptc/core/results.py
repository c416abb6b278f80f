"""Result dataclasses and their versioned JSON form (schema ``ptc.fit/1``).

The JSON is a contract read by users' scripts and CI: keys are added, never renamed or dropped.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from typing import Any

from ptc.core.quantities import QUANTITIES

SCHEMA = "ptc.fit/1"


@dataclass
class Estimate:
    """A measured figure with its standard error (same unit), unit and flags."""

    value: float
    stderr: float
    unit: str
    flags: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"value": _finite_or_none(self.value), "stderr": _finite_or_none(self.stderr),
                "unit": self.unit, "flags": list(self.flags)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Estimate:
        return cls(_none_to_nan(data["value"]), _none_to_nan(data["stderr"]), data["unit"],
                   list(data.get("flags", [])))


def estimate(key: str, value: float, stderr: float, flags: list[str] | None = None) -> Estimate:
    """An Estimate of the registered quantity ``key`` (its unit comes from the registry)."""
    return Estimate(float(value), float(stderr), QUANTITIES[key].unit, list(flags or []))


@dataclass
class TransferPoint:
    """One photon-transfer bin: mean signal (black subtracted) and mean temporal variance."""

    signal_dn: float
    variance_dn2: float
    variance_stderr_dn2: float
    n_pixels: int
    n_rejected: int
    bin_low_dn: float
    bin_high_dn: float
    used: bool


@dataclass
class AffineFit:
    """Weighted least-squares fit of var = a·signal + b (+ c·signal²).

    a = 1/K in DN per electron, b in DN², c (dimensionless, 0 unless the fixed-pattern term was
    fitted) with its standard error; cov is the 2×2 covariance of (a, b).
    """

    a: float
    b: float
    cov: list[list[float]]
    chi2: float
    dof: int
    signal_range_dn: tuple[float, float]
    flags: list[str] = field(default_factory=list)
    c: float = 0.0
    c_stderr: float = 0.0


@dataclass
class ChannelResult:
    """Everything measured for one CFA channel."""

    name: str
    estimates: dict[str, Estimate]
    black_level_dn: float
    clip_level_dn: float
    n_pixels: int
    fit: AffineFit
    points: list[TransferPoint]

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"name": self.name}
        out.update({k: e.to_dict() for k, e in self.estimates.items()})
        out.update({
            "black_level_dn": self.black_level_dn,
            "clip_level_dn": self.clip_level_dn,
            "n_pixels": self.n_pixels,
            "fit": json_safe(asdict(self.fit)),
            "points": [json_safe(asdict(p)) for p in self.points],
        })
        return out


@dataclass
class FitResult:
    """The whole answer of ``ptc fit``: summary, channels, inputs, parameters, stages."""

    summary: dict[str, Estimate]
    channels: list[ChannelResult]
    inputs: dict[str, Any]
    parameters: dict[str, Any]
    stages: dict[str, list]
    ptc_version: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {
            "schema": SCHEMA,
            "ptc_version": self.ptc_version,
            "summary": {k: e.to_dict() for k, e in self.summary.items()},
            "channels": [c.to_dict() for c in self.channels],
            "inputs": json_safe(self.inputs),
            "parameters": json_safe(self.parameters),
            "stages": json_safe(self.stages),
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n"


def load_result(text: str) -> dict[str, Any]:
    """Parse a ``ptc.fit/1`` JSON document, checking its schema tag; returns plain data."""
    data = json.loads(text)
    if not isinstance(data, dict) or data.get("schema") != SCHEMA:
        raise ValueError(f"not a {SCHEMA} document")
    return data


def _finite_or_none(x: float) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def _none_to_nan(x: float | None) -> float:
    return math.nan if x is None else float(x)


def json_safe(obj: Any) -> Any:
    """Recursively turn numpy scalars, tuples and non-finite floats into JSON-safe values."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item):  # numpy scalar
        obj = obj.item()
    if isinstance(obj, float):
        return _finite_or_none(obj)
    return obj


# --- the shape of a ptc.fit/1 document read back (ptc report, budget, compare, export) -------------

#: Deepest nesting a result document may have; ptc writes at most 6 levels.
MAX_DEPTH = 32
NUMBER, OPTIONAL_NUMBER, TEXT, OPTIONAL_TEXT, INTEGER, OPTIONAL_INTEGER, BOOLEAN = (
    "number", "number or null", "text", "text or null", "integer", "integer or null", "true/false")
#: What every read-back key must be: a type name, a nested spec (dict), or ``[spec]`` for a list of them.
ESTIMATE_SPEC = {"value": OPTIONAL_NUMBER, "stderr": OPTIONAL_NUMBER, "unit": TEXT, "flags": [TEXT]}
FIT_SPEC = {"a": OPTIONAL_NUMBER, "b": OPTIONAL_NUMBER, "cov": [[OPTIONAL_NUMBER]], "chi2": OPTIONAL_NUMBER,
            "dof": INTEGER, "signal_range_dn": [OPTIONAL_NUMBER], "flags": [TEXT], "c?": OPTIONAL_NUMBER,
            "c_stderr?": OPTIONAL_NUMBER}
POINT_SPEC = {"signal_dn": OPTIONAL_NUMBER, "variance_dn2": OPTIONAL_NUMBER, "variance_stderr_dn2": OPTIONAL_NUMBER,
              "n_pixels": INTEGER, "n_rejected?": INTEGER, "bin_low_dn?": OPTIONAL_NUMBER,
              "bin_high_dn?": OPTIONAL_NUMBER, "used": BOOLEAN}
CHANNEL_SPEC = {"name": TEXT, "black_level_dn": NUMBER, "clip_level_dn": NUMBER, "n_pixels?": INTEGER,
                "fit": FIT_SPEC, "points": [POINT_SPEC]}
INPUTS_SPEC = {"files": [TEXT], "n_frames": INTEGER, "camera?": OPTIONAL_TEXT, "format?": OPTIONAL_TEXT,
               "width": INTEGER, "height": INTEGER, "cfa_pattern": TEXT, "channel_names": [TEXT],
               "iso?": OPTIONAL_NUMBER, "exposure_s?": OPTIONAL_NUMBER, "temperature_c?": OPTIONAL_NUMBER,
               "black_level_dn": [[NUMBER]], "white_level_dn?": OPTIONAL_NUMBER, "bits_per_sample?": OPTIONAL_INTEGER,
               "nonfinite_values?": INTEGER,
               "illumination": {"drift_percent": ESTIMATE_SPEC, "frame_factors?": [OPTIONAL_NUMBER],
                                "reference_pixels?": INTEGER},
               "skipped?": [{"file": TEXT, "reason": TEXT}]}
STAGES_SPEC = {"ran": [TEXT], "skipped": [{"stage": TEXT, "reason": TEXT}]}


def result_problem(document: Any) -> str | None:
    """What makes a parsed ``ptc.fit/1`` document unusable by the views, or None.

    Checks the nesting depth, the schema tag, and the type of every key the report, the budget, the
    comparison and the exports read (summary and channel figures as ``{value, stderr, unit}``: every
    summary entry, and every channel entry named like a registered quantity,
    fit and points, the inputs' levels and sizes, the stages); unknown keys are allowed (the
    contract only adds keys). A number must be finite (JSON's ``NaN``/``Infinity`` extensions are not).
    """
    depth = nesting_depth(document)
    if depth > MAX_DEPTH:
        return f"nested {depth} levels deep (a ptc.fit/1 result has at most {MAX_DEPTH})"
    if not isinstance(document, dict) or document.get("schema") != SCHEMA:
        return f"not a {SCHEMA} result (no \"schema\": \"{SCHEMA}\")"
    missing = missing_keys(document)
    if missing:
        return f"incomplete {SCHEMA} result (missing {', '.join(missing)})"
    summary, channels = document["summary"], document["channels"]
    if not isinstance(summary, dict):
        return "summary: expected an object"
    problem = next((p for key, e in summary.items() if (p := _shape(e, ESTIMATE_SPEC, f"summary.{key}"))), None)
    if problem:
        return problem
    if not isinstance(channels, list) or not channels:
        return "channels: expected a non-empty list"
    for i, channel in enumerate(channels):
        problem = _shape(channel, CHANNEL_SPEC, f"channels[{i}]")
        if problem:
            return problem
        for key, entry in channel.items():
            if key in QUANTITIES or (isinstance(entry, dict) and "value" in entry):
                problem = _shape(entry, ESTIMATE_SPEC, f"channels[{i}].{key}")
                if problem:
                    return problem
    return (_shape(document["inputs"], INPUTS_SPEC, "inputs") or _shape(document["stages"], STAGES_SPEC, "stages")
            or (None if isinstance(document["parameters"], dict) else "parameters: expected an object"))


#: What a view reads from a result, and from each of its channels.
REQUIRED_KEYS = ("summary", "channels", "inputs", "parameters", "stages")
REQUIRED_CHANNEL_KEYS = ("name", "fit", "points", "black_level_dn", "clip_level_dn")


def missing_keys(result: dict[str, Any]) -> list[str]:
    """The keys a view needs that ``result`` lacks (``channels`` when there is no channel at all)."""
    missing = [k for k in REQUIRED_KEYS if k not in result]
    channels = result.get("channels")
    if not isinstance(channels, list) or not channels:
        return sorted(set(missing) | {"channels"}, key=REQUIRED_KEYS.index)
    return missing + [f"channels[{i}].{k}" for i, c in enumerate(channels)
                      for k in REQUIRED_CHANNEL_KEYS if not isinstance(c, dict) or k not in c]


def nesting_depth(document: Any) -> int:
    """Nesting depth of plain JSON data, without recursion."""
    deepest, todo = 0, [(document, 1)]
    while todo:
        node, depth = todo.pop()
        deepest = max(deepest, depth)
        if depth > MAX_DEPTH:
            break
        children = node.values() if isinstance(node, dict) else node if isinstance(node, list) else ()
        todo.extend((child, depth + 1) for child in children)
    return deepest


def _shape(value: Any, spec: Any, where: str) -> str | None:
    """Why ``value`` does not match ``spec`` (see :data:`ESTIMATE_SPEC`), naming the key; or None."""
    if isinstance(spec, dict):
        if not isinstance(value, dict):
            return f"{where}: expected an object, found {_json_type(value)}"
        for key, sub in spec.items():
            name, optional = key.rstrip("?"), key.endswith("?")
            if name not in value:
                if optional:
                    continue
                return f"{where}: missing key {name!r}"
            problem = _shape(value[name], sub, f"{where}.{name}")
            if problem:
                return problem
        return None
    if isinstance(spec, list):
        if not isinstance(value, list):
            return f"{where}: expected a list, found {_json_type(value)}"
        return next((p for i, item in enumerate(value) if (p := _shape(item, spec[0], f"{where}[{i}]"))), None)
    return None if _is(value, spec) else f"{where}: expected {spec}, found {_json_type(value)}"


#: Magnitudes a read-back number may have (0 apart): far beyond any figure ptc writes (a variance in DN²
#: of 16-bit data is below 1e10, a covariance of normalized a, b above 1e-40), and far enough inside the
#: float range that the views' arithmetic (squares, reciprocals, plot limits) cannot overflow or divide by 0.
NUMBER_MAGNITUDE = (1e-100, 1e30)
#: Largest integer a read-back count may have (numpy's int64).
MAX_INTEGER = 2 ** 63 - 1


def _magnitude_ok(value: float) -> bool:
    """0, or a magnitude within :data:`NUMBER_MAGNITUDE`."""
    return value == 0 or NUMBER_MAGNITUDE[0] <= abs(value) <= NUMBER_MAGNITUDE[1]


def _is(value: Any, kind: str) -> bool:
    if value is None:
        return kind.endswith("or null")
    if kind.startswith("number"):
        return (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
                and _magnitude_ok(value))
    if kind.startswith("integer"):
        return isinstance(value, int) and not isinstance(value, bool) and abs(value) <= MAX_INTEGER
    if kind.startswith("text"):
        return isinstance(value, str)
    return isinstance(value, bool)


def readable_number(value: Any) -> bool:
    """True for null or a number a read-back figure may hold (finite, within :data:`NUMBER_MAGNITUDE`)."""
    return _is(value, OPTIONAL_NUMBER)


def _json_type(value: Any) -> str:
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if not _magnitude_ok(value) or (isinstance(value, int) and abs(value) > MAX_INTEGER):
            return f"{float(value):.3g} (out of range)"
    return {dict: "an object", list: "a list", str: "text", bool: "true/false", type(None): "null"}.get(
        type(value), "a number" if isinstance(value, (int, float)) else type(value).__name__)
