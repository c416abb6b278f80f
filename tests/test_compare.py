"""`ptc.qa.compare` and `ptc compare`: the tolerance rule, unit and null changes, one-sided keys, the CLI contract."""

import copy
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from ptc.cli.compare import command
from ptc.core.results import Estimate
from ptc.qa.compare import Tolerance, compare, figures
from ptc.report.text import format_value

BASELINE = Path(__file__).resolve().parent.parent / "fixtures" / "baselines" / "demo.json"
RUN_COMMAND = [sys.executable, "-c", "import sys; from ptc.cli.compare import command; command()"]


@pytest.fixture(scope="module")
def demo():
    return json.loads(BASELINE.read_text())


def _figure(value, stderr, unit="e-"):
    return {"value": value, "stderr": stderr, "unit": unit, "flags": []}


def _doc(summary=None, channels=()):
    return {"schema": "ptc.fit/1", "summary": summary or {}, "channels": list(channels)}


def _pair(old, new, **tolerance):
    """The one comparison of a summary figure ``x`` between ``old`` and ``new``."""
    report = compare(_doc({"x": old}), _doc({"x": new}), Tolerance(**tolerance))
    (comparison,) = report.comparisons
    return comparison


def _scaled(document, key, factor, channel=None):
    """A deep copy of ``document`` with one figure's value multiplied by ``factor``."""
    out = copy.deepcopy(document)
    section = out["summary"] if channel is None else next(c for c in out["channels"] if c["name"] == channel)
    section[key]["value"] *= factor
    return out


def _write(folder: Path, name: str, document) -> Path:
    path = folder / name
    path.write_text(json.dumps(document))
    return path


def _cli(*args):
    return CliRunner().invoke(command, [str(a) for a in args], catch_exceptions=False)


# --- the library ---------------------------------------------------------------------------------

def test_an_unchanged_result_passes_with_every_figure_compared(demo):
    report = compare(demo, copy.deepcopy(demo))
    assert report.passed and not report.only_in_baseline and not report.only_in_result
    assert len(report.comparisons) == 8 * (1 + len(demo["channels"]))
    assert all(c.difference == 0 for c in report.comparisons)


def test_a_two_percent_gain_change_fails(demo):
    report = compare(_scaled(demo, "gain_e_per_dn", 1.02), demo)
    (moved,) = report.failures
    assert not report.passed
    assert (moved.channel, moved.key, moved.status) == (None, "gain_e_per_dn", "moved")
    assert moved.difference == pytest.approx(-0.02 / 1.02 * moved.old.value, rel=1e-12)
    assert moved.n_sigma < -4


def test_a_two_percent_gain_change_in_one_channel_fails(demo):
    (moved,) = compare(demo, _scaled(demo, "gain_e_per_dn", 1.02, channel="Gb")).failures
    assert (moved.channel, moved.key) == ("Gb", "gain_e_per_dn")


@pytest.mark.parametrize("difference, sigma, moved", [(1.9, 4, False), (2.1, 4, True), (2.1, 5, False)])
def test_tolerance_is_sigma_times_the_combined_standard_errors(difference, sigma, moved):
    # se 0.3 and 0.4 combine to 0.5
    c = _pair(_figure(10.0, 0.3), _figure(10.0 + difference, 0.4), sigma=sigma)
    assert c.tolerance == pytest.approx(sigma * 0.5)
    assert c.n_sigma == pytest.approx(difference / 0.5)
    assert (c.status == "moved") is moved


def test_rtol_widens_the_tolerance_but_never_narrows_it():
    old, new = _figure(10.0, 0.3), _figure(12.1, 0.4)
    assert _pair(old, new, rtol=0.25).tolerance == pytest.approx(2.5)
    assert _pair(old, new, rtol=0.25).status == "unchanged"
    assert _pair(old, new, rtol=0.01).tolerance == pytest.approx(2.0)
    assert _pair(old, new, rtol=0.01).status == "moved"


def test_a_unit_change_fails_even_with_equal_values():
    c = _pair(_figure(3.0, 0.1, "e-"), _figure(3.0, 0.1, "DN"))
    assert c.status == "unit_changed" and c.failed


@pytest.mark.parametrize("old, new, status", [
    (None, None, "unchanged"), (3.0, None, "became_null"), (None, 3.0, "was_null")])
def test_null_values(old, new, status):
    c = _pair(_figure(old, None), _figure(new, None))
    assert c.status == status and c.difference is None and c.tolerance is None


def test_a_null_stderr_counts_as_zero():
    assert _pair(_figure(3.0, None), _figure(3.0, None)).status == "unchanged"
    assert _pair(_figure(3.0, None), _figure(3.0 + 1e-9, None)).status == "moved"
    c = _pair(_figure(3.0, None), _figure(3.5, 0.2))
    assert c.tolerance == pytest.approx(0.8) and c.status == "unchanged"


def test_figures_in_one_file_only_are_reported_but_do_not_fail(demo):
    result = copy.deepcopy(demo)
    del result["summary"]["snr_18pct_db"]
    result["channels"] = [c for c in result["channels"] if c["name"] != "B"]
    result["summary"]["new_figure_e"] = _figure(1.0, 0.1)
    report = compare(demo, result)
    assert report.passed
    assert (None, "snr_18pct_db") in report.only_in_baseline
    assert ("B", "gain_e_per_dn") in report.only_in_baseline and len(report.only_in_baseline) == 1 + 8
    assert report.only_in_result == ((None, "new_figure_e"),)


def test_keys_restrict_the_comparison(demo):
    report = compare(_scaled(demo, "full_well_e", 1.5), demo, keys=["gain_e_per_dn"])
    assert report.passed and {c.key for c in report.comparisons} == {"gain_e_per_dn"}


def test_channels_are_matched_by_name_not_position(demo):
    reordered = copy.deepcopy(demo)
    reordered["channels"].reverse()
    assert compare(demo, reordered).passed


@pytest.mark.parametrize("document, names", [
    ({"channels": []}, "summary"),
    ({"summary": {}, "channels": [{"gain": 1}]}, "channels"),
    ({"summary": {"gain": {"value": "6", "stderr": 0.1, "unit": "e-/DN"}}}, "summary.gain"),
    ({"summary": {"gain": {"value": 6.0, "stderr": 0.1, "unit": 3}}}, "summary.gain"),
])
def test_a_malformed_document_is_a_value_error_naming_the_entry(document, names):
    with pytest.raises(ValueError, match=names):
        figures(document)


# --- the command ---------------------------------------------------------------------------------

def test_cli_unchanged_exits_0_with_a_one_line_verdict():
    result = _cli(BASELINE, BASELINE)
    assert result.exit_code == 0
    verdict = "OK: 40 figures compared, none moved beyond 4σ combined standard error"
    assert result.stdout.splitlines() == [verdict]


def test_cli_moved_exits_1_with_a_table_of_what_moved(tmp_path, demo):
    changed = _write(tmp_path, "changed.json", _scaled(demo, "gain_e_per_dn", 1.02))
    result = _cli(BASELINE, changed)
    assert result.exit_code == 1
    header, _, row, _, verdict = result.stdout.splitlines()
    assert header.split() == ["key", "channel", "old", "±", "se", "new", "±", "se", "difference", "tolerance", "in",
                              "σ", "change"]
    assert row.split()[:2] == ["gain_e_per_dn", "summary"] and row.endswith("moved")
    gain = Estimate.from_dict(demo["summary"]["gain_e_per_dn"])
    moved = Estimate.from_dict(json.loads(changed.read_text())["summary"]["gain_e_per_dn"])
    n_sigma = (moved.value - gain.value) / math.hypot(gain.stderr, moved.stderr)
    assert f"{format_value(gain)} e-/DN" in row and f"{format_value(moved)} e-/DN" in row
    assert f"{n_sigma:+.1f}" in row and n_sigma > 10  # a 2 % change is many σ on the demo burst
    assert verdict == "FAIL: 1 of 40 figures changed beyond 4σ combined standard error"


def test_cli_rtol_and_keys(tmp_path, demo):
    changed = _write(tmp_path, "changed.json", _scaled(demo, "gain_e_per_dn", 1.02))
    assert _cli(BASELINE, changed, "--rtol", "0.03").exit_code == 0
    assert _cli(BASELINE, changed, "--rtol", "0.01").exit_code == 1
    assert _cli(BASELINE, changed, "--keys", "read_noise_e,full_well_e").exit_code == 0
    assert _cli(BASELINE, changed, "--sigma", "20").exit_code == 0


def test_cli_lists_one_sided_figures_and_unit_changes(tmp_path, demo):
    result_doc = copy.deepcopy(demo)
    del result_doc["summary"]["snr_18pct_db"]
    result_doc["summary"]["read_noise_dn"]["unit"] = "e-"
    result = _cli(BASELINE, _write(tmp_path, "r.json", result_doc))
    assert result.exit_code == 1
    assert "unit DN → e-" in result.stdout
    assert "only in baseline (not compared): summary.snr_18pct_db" in result.stdout


def test_cli_json_is_one_ptc_compare_object(tmp_path, demo):
    changed = _write(tmp_path, "changed.json", _scaled(demo, "gain_e_per_dn", 1.02))
    result = _cli(BASELINE, changed, "--json", "--rtol", "0.001")
    assert result.exit_code == 1
    data = json.loads(result.stdout)
    assert data["schema"] == "ptc.compare/1" and data["passed"] is False
    assert data["tolerance"] == {"sigma": 4.0, "rtol": 0.001}
    assert data["inputs"] == {"baseline": str(BASELINE), "result": str(changed)}
    assert (data["n_compared"], data["n_failed"]) == (40, 1) and len(data["comparisons"]) == 40
    moved = [c for c in data["comparisons"] if c["status"] != "unchanged"]
    assert [(c["channel"], c["key"], c["status"]) for c in moved] == [(None, "gain_e_per_dn", "moved")]
    assert set(moved[0]) == {"channel", "key", "status", "old", "new", "difference", "tolerance", "n_sigma"}
    assert set(moved[0]["old"]) == {"value", "stderr", "unit", "flags"}
    assert data["only_in_baseline"] == [] and data["only_in_result"] == []


def test_help_states_the_tolerance_rule():
    text = " ".join(_cli("--help").stdout.split())
    assert "|new − old| > N·sqrt(se_old² + se_new²)" in text
    assert "With --rtol R the tolerance is max(N·sqrt(se_old² + se_new²), R·|old|)" in text


@pytest.mark.parametrize("case, message", [
    ("missing", "cannot read"), ("folder", "cannot read"), ("text", "not valid JSON"),
    ("binary", "not UTF-8"), ("schema", "not a ptc.fit/1 document"), ("shape", "'summary' is missing"),
    ("keys", "--keys: no such figure in either file: nope"),
])
def test_cli_bad_input_is_one_line_naming_the_file_and_exit_2(tmp_path, case, message):
    (tmp_path / "notes.json").write_text("not json")
    (tmp_path / "raw.json").write_bytes(b"\xff\xfe\x00binary")
    bad = {
        "missing": tmp_path / "absent.json",
        "folder": tmp_path,
        "text": tmp_path / "notes.json",
        "binary": tmp_path / "raw.json",
        "schema": _write(tmp_path, "other.json", {"schema": "ptc.other/9"}),
        "shape": _write(tmp_path, "shape.json", {"schema": "ptc.fit/1"}),
        "keys": BASELINE,
    }[case]
    extra = ["--keys", "nope"] if case == "keys" else []
    result = _cli(BASELINE, bad, *extra)
    assert result.exit_code == 2 and result.stdout == ""
    (line,) = result.stderr.splitlines()
    assert message in line and (case == "keys" or str(bad) in line)


def test_subprocess_exit_codes_and_no_traceback(tmp_path, demo):
    changed = _write(tmp_path, "changed.json", _scaled(demo, "gain_e_per_dn", 1.02))
    moved = subprocess.run([*RUN_COMMAND, str(BASELINE), str(changed)], capture_output=True, text=True)
    assert moved.returncode == 1 and "FAIL: 1 of 40" in moved.stdout
    absent = tmp_path / "absent.json"
    bad = subprocess.run([*RUN_COMMAND, str(BASELINE), str(absent)], capture_output=True, text=True)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
    assert bad.stderr.splitlines() == [f"ptc: error: {absent}: cannot read (No such file or directory)"]
