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
