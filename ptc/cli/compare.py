"""``ptc compare BASELINE.json RESULT.json``: did any figure move beyond its standard errors?"""

from __future__ import annotations

import json
import sys

import click

from ptc.cli.common import handle_errors, read_json_file, say
from ptc.core.errors import InputError
from ptc.core.results import MAX_DEPTH, SCHEMA, Estimate, nesting_depth
from ptc.qa.compare import (
    DEFAULT_SIGMA,
    Comparison,
    ComparisonReport,
    Location,
    Tolerance,
    compare_figures,
    figures,
    location_name,
)
from ptc.report.text import align_rows, format_value

EXIT_MOVED = 1  # something moved (as with `diff`); 2 stays bad input


@click.command("compare")
@click.argument("baseline", type=click.Path())
@click.argument("result", type=click.Path())
@click.option("--sigma", type=click.FloatRange(0, min_open=True), default=DEFAULT_SIGMA, show_default=True,
              metavar="N", help="A figure moved when |new − old| > N·sqrt(se_old² + se_new²), N times the "
                                "combined standard errors (the default tolerance).")
@click.option("--rtol", type=click.FloatRange(0), default=None, metavar="R",
              help="With --rtol R the tolerance is max(N·sqrt(se_old² + se_new²), R·|old|).")
@click.option("--keys", type=str, default=None,
              help="Compare only these figures, comma-separated (e.g. gain_e_per_dn,read_noise_e).")
@click.option("--json", "as_json", is_flag=True, help="Print one ptc.compare/1 JSON object instead of the table.")
@handle_errors
def command(baseline, result, sigma, rtol, keys, as_json):
    """Compare every {value, stderr, unit} figure of the summary and of each channel (matched by name)
    in two ptc.fit/1 results.

    Figures in one file only are listed but do not fail. A unit change, or a value that became (or
    stopped being) null, fails. Exit 0: nothing moved; 1: something moved; 2: unreadable input.
    """
    old, new = read_figures(baseline), read_figures(result)
    wanted = parse_keys(keys, old, new)
    report = compare_figures(old, new, Tolerance(sigma, rtol), wanted)
    if not report.comparisons:
        raise InputError(None, f"{baseline} and {result} have no figure in common: nothing was compared")
    if as_json:
        document = {**report.to_dict(), "inputs": {"baseline": baseline, "result": result}}
        sys.stdout.write(json.dumps(document, indent=2, allow_nan=False) + "\n")
    else:
        say(text_report(report), nl=False)
    if not report.passed:
        sys.exit(EXIT_MOVED)


def read_figures(path: str) -> dict[Location, Estimate]:
    """The figures of the ``ptc.fit/1`` file at ``path``; InputError naming the file if it cannot be used
    or holds no figure at all (a comparison of nothing must not pass)."""
    document = read_json_file(path, "ptc.fit/1 JSON file", not_json="not valid JSON")
    if not isinstance(document, dict) or document.get("schema") != SCHEMA:
        raise InputError(path, f"not a {SCHEMA} document")
    if nesting_depth(document) > MAX_DEPTH:
        raise InputError(path, f"nested more than {MAX_DEPTH} levels deep, not a {SCHEMA} result")
    try:
        found = figures(document)
    except ValueError as err:  # a malformed section
        raise InputError(path, str(err)) from None
    if not found:
        raise InputError(path, "holds no {value, stderr, unit} figure: nothing to compare")
    return found


def parse_keys(keys: str | None, old: dict[Location, Estimate], new: dict[Location, Estimate]) -> list[str] | None:
    """The --keys list, each checked to name a figure of at least one file; None compares all."""
    if keys is None:
        return None
    wanted = [k.strip() for k in keys.split(",") if k.strip()]
    known = {key for _, key in [*old, *new]}
    unknown = [k for k in wanted if k not in known]
    if unknown or not wanted:
        raise InputError(None, f"--keys: no such figure in either file: {', '.join(unknown) or '(empty list)'}")
    return wanted


def text_report(report: ComparisonReport) -> str:
    """The table of what failed (if anything), the one-sided figures, then a one-line verdict."""
    parts = []
    if report.failures:
        rows = [("key", "channel", "old ± se", "new ± se", "difference", "tolerance", "in σ", "change")]
        rows += [_failure_row(c) for c in report.failures]
        parts += [align_rows(rows), ""]
    for side, locations in (("baseline", report.only_in_baseline), ("result", report.only_in_result)):
        if locations:
            parts.append(f"only in {side} (not compared): " + ", ".join(location_name(loc) for loc in locations))
    parts.append(verdict(report))
    return "\n".join(parts) + "\n"


def verdict(report: ComparisonReport) -> str:
    """One line: pass or fail, how many figures, and the tolerance used."""
    t = report.tolerance
    rule = f"{t.sigma:g}σ combined standard error" + (f" or {t.rtol:g}·|old|" if t.rtol is not None else "")
    n, bad = len(report.comparisons), len(report.failures)
    if bad:
        return f"FAIL: {bad} of {n} figures changed beyond {rule}"
    return f"OK: {n} figures compared, none moved beyond {rule}"


def _failure_row(c: Comparison) -> tuple[str, ...]:
    change = {"moved": "moved", "became_null": "became null", "was_null": "was null",
              "unit_changed": f"unit {c.old.unit} → {c.new.unit}"}[c.status]
    return (c.key, c.channel or "summary", _with_unit(c.old), _with_unit(c.new), _number(c.difference, "+.3g"),
            _number(c.tolerance, ".3g"), _number(c.n_sigma, "+.1f"), change)


def _with_unit(e: Estimate) -> str:
    text = format_value(e)
    return text if text == "n/a" else f"{text} {e.unit}"


def _number(x: float | None, spec: str) -> str:
    return "" if x is None else format(x, spec)

