"""Compare two ``ptc.fit/1`` results figure by figure: what moved beyond its standard errors.

A *figure* is any ``{"value", "stderr", "unit", "flags"}`` entry of ``summary`` or of a channel
(channels are matched by name). Pure: plain dicts in, a :class:`ComparisonReport` out; reading
files and printing belong to ``ptc.cli.compare``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from ptc.core.results import Estimate, readable_number
from ptc.core.version import __version__

SCHEMA = "ptc.compare/1"
DEFAULT_SIGMA = 4.0  # a figure moved when it differs by more than this many combined standard errors
FIGURE_FIELDS = ("value", "stderr", "unit")

Location = tuple[str | None, str]  # (channel name, or None for the summary; figure key)


@dataclass(frozen=True)
class Tolerance:
    """How far a figure may move before it counts as moved.

    sigma : multiple of the combined standard error sqrt(se_old² + se_new²) (same unit as the figure).
    rtol : if set, the tolerance is at least ``rtol·|old|`` (a fraction, 0.01 = 1 %).
    """

    sigma: float = DEFAULT_SIGMA
    rtol: float | None = None

    def of(self, old: Estimate, new: Estimate) -> float:
        """The tolerance for this pair, in the figures' unit: max(sigma·combined se, rtol·|old|)."""
        allowed = self.sigma * combined_stderr(old, new)
        return max(allowed, self.rtol * abs(old.value)) if self.rtol is not None else allowed


@dataclass(frozen=True)
class Comparison:
    """One figure in both results.

    status : ``unchanged``, ``moved`` (|difference| > tolerance), ``unit_changed``, ``became_null``
        or ``was_null``; both null is ``unchanged``.
    difference : new − old, in the figure's unit (None unless both values are numbers).
    tolerance : the allowed |difference| (None unless both values are numbers).
    n_sigma : difference over the combined standard error (None when that error is 0 or unknown).
    """

    channel: str | None
    key: str
    old: Estimate
    new: Estimate
    status: str
    difference: float | None
    tolerance: float | None
    n_sigma: float | None

    @property
    def failed(self) -> bool:
        """True when this figure counts against the verdict (anything but ``unchanged``)."""
        return self.status != "unchanged"

    def to_dict(self) -> dict[str, Any]:
        """The JSON form of this comparison (non-finite numbers as null)."""
        return {"channel": self.channel, "key": self.key, "status": self.status, "old": self.old.to_dict(),
                "new": self.new.to_dict(), "difference": self.difference, "tolerance": self.tolerance,
                "n_sigma": self.n_sigma}


@dataclass(frozen=True)
class ComparisonReport:
    """Every figure compared, plus the figures found in one result only (reported, never failing)."""

    comparisons: tuple[Comparison, ...]
    only_in_baseline: tuple[Location, ...]
    only_in_result: tuple[Location, ...]
    tolerance: Tolerance

    @property
    def failures(self) -> tuple[Comparison, ...]:
        """The comparisons that moved, changed unit or changed between null and a number."""
        return tuple(c for c in self.comparisons if c.failed)

    @property
    def passed(self) -> bool:
        """True when no figure moved."""
        return not self.failures

    def to_dict(self) -> dict[str, Any]:
        """The ``ptc.compare/1`` JSON object."""
        return {
            "schema": SCHEMA,
            "ptc_version": __version__,
            "passed": self.passed,
            "n_compared": len(self.comparisons),
            "n_failed": len(self.failures),
            "tolerance": {"sigma": self.tolerance.sigma, "rtol": self.tolerance.rtol},
            "comparisons": [c.to_dict() for c in self.comparisons],
            "only_in_baseline": [_location_dict(loc) for loc in self.only_in_baseline],
            "only_in_result": [_location_dict(loc) for loc in self.only_in_result],
        }


def figures(document: dict[str, Any]) -> dict[Location, Estimate]:
    """Every figure of a ``ptc.fit/1`` document, keyed by (channel name or None, key).

    Raises ValueError naming the offending entry when the document is not shaped like ``ptc.fit/1``.
    """
    summary = document.get("summary")
    channels = document.get("channels", [])
    if not isinstance(summary, dict):
        raise ValueError("'summary' is missing or not an object")
    if not isinstance(channels, list) or not all(isinstance(c, dict) and "name" in c for c in channels):
        raise ValueError("'channels' is not a list of objects with a 'name'")
    found = _section_figures(None, summary)
    for channel in channels:
        found.update(_section_figures(str(channel["name"]), channel))
    return found


def compare(baseline: dict[str, Any], result: dict[str, Any], tolerance: Tolerance = Tolerance(),
            keys: Iterable[str] | None = None) -> ComparisonReport:
    """Compare every figure of two ``ptc.fit/1`` documents (see :func:`compare_figures`)."""
    return compare_figures(figures(baseline), figures(result), tolerance, keys)


def compare_figures(old: dict[Location, Estimate], new: dict[Location, Estimate],
                    tolerance: Tolerance = Tolerance(), keys: Iterable[str] | None = None) -> ComparisonReport:
    """Compare the figures found in both sets (only those named in ``keys``, if given)."""
    wanted = None if keys is None else set(keys)
    old = {loc: e for loc, e in old.items() if wanted is None or loc[1] in wanted}
    new = {loc: e for loc, e in new.items() if wanted is None or loc[1] in wanted}
    return ComparisonReport(
        comparisons=tuple(compare_one(loc, old[loc], new[loc], tolerance) for loc in old if loc in new),
        only_in_baseline=tuple(loc for loc in old if loc not in new),
        only_in_result=tuple(loc for loc in new if loc not in old),
        tolerance=tolerance,
    )


def compare_one(location: Location, old: Estimate, new: Estimate, tolerance: Tolerance) -> Comparison:
    """Compare one figure; null values are NaN in an Estimate."""
    status = _status_without_numbers(old, new)
    if status is not None:
        return Comparison(*location, old, new, status, None, None, None)
    difference = new.value - old.value
    allowed = tolerance.of(old, new)
    spread = combined_stderr(old, new)
    return Comparison(*location, old, new, "moved" if abs(difference) > allowed else "unchanged", difference,
                      allowed, difference / spread if spread > 0 else None)


def combined_stderr(old: Estimate, new: Estimate) -> float:
    """sqrt(se_old² + se_new²) in the figures' unit; an unknown (null) standard error counts as 0."""
    return math.hypot(_finite_or_zero(old.stderr), _finite_or_zero(new.stderr))


def _status_without_numbers(old: Estimate, new: Estimate) -> str | None:
    """The status decided before any arithmetic (unit or null changes), else None."""
    if old.unit != new.unit:
        return "unit_changed"
    old_null, new_null = not math.isfinite(old.value), not math.isfinite(new.value)
    if old_null and new_null:
        return "unchanged"
    if new_null:
        return "became_null"
    if old_null:
        return "was_null"
    return None


def _section_figures(channel: str | None, section: dict[str, Any]) -> dict[Location, Estimate]:
    """The figures of one section (the summary or a channel): entries with value, stderr and unit."""
    found = {}
    for key, entry in section.items():
        if isinstance(entry, dict) and all(f in entry for f in FIGURE_FIELDS):
            found[(channel, key)] = _estimate(entry, location_name((channel, key)))
        elif isinstance(entry, dict) and "value" in entry:  # a figure with a field missing must not drop out
            raise ValueError(f"{location_name((channel, key))} is not a {{value, stderr, unit, flags}} figure")
    return found


def _estimate(entry: dict[str, Any], where: str) -> Estimate:
    """An Estimate from a figure entry; ValueError naming ``where`` if a number or the unit is malformed."""
    numbers_ok = all(readable_number(entry[f]) for f in ("value", "stderr"))
    if not numbers_ok or not isinstance(entry["unit"], str) or not isinstance(entry.get("flags", []), list):
        raise ValueError(f"{where} is not a {{value, stderr, unit, flags}} figure")
    return Estimate.from_dict(entry)


def location_name(location: Location) -> str:
    """``channel.key``, or ``summary.key`` for a summary figure."""
    channel, key = location
    return f"{channel or 'summary'}.{key}"


def _finite_or_zero(x: float) -> float:
    return x if math.isfinite(x) else 0.0


def _location_dict(location: Location) -> dict[str, str | None]:
    return {"channel": location[0], "key": location[1]}
