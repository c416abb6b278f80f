"""Everything the result assumed is in the result and on screen, and reports never crash on a zero or
missing figure (issue 12): the real Seestar S50 burst (stars drifting ~4 px, no black level in the
header), a read noise clamped at 0, frames left out."""

from __future__ import annotations

import copy
import json

import pytest
from click.testing import CliRunner
from shared import SHARED_DATA

from ptc.characterize.burst import characterize_frames
from ptc.cli import main
from ptc.core.results import FitResult
from ptc.report import plots
from ptc.report.html import INDEX, write_report
from ptc.report.text import full_report, left_out_line
from ptc.simulate import load_profile, simulate_burst
from ptc.simulate.profiles import resized

SEESTAR = SHARED_DATA / "seestar-s50-fits"


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


@pytest.mark.shared_data
def test_seestar_burst_says_what_is_wrong_and_its_report_is_written(tmp_path):
    files = sorted(SEESTAR.glob("*.fit"))
    assert len(files) == 4
    out, folder = tmp_path / "seestar.json", tmp_path / "report"
    run = _run("fit", *files, "-o", out, "--report", folder)
    assert run.exit_code in (0, 2), run.output      # a result that says what is wrong, or a refusal; never 1
    if run.exit_code == 2:
        assert "moved" in run.output or "black level" in run.output
        return
    data = json.loads(out.read_text())
    alignment = data["inputs"]["alignment"]
    assert not alignment["static"] and alignment["largest_shift_px"] > 3.0     # the stars drift ~4 px
    if alignment["rigid"] is False:   # the quadrants disagree (field rotation of an alt-az mount?)
        assert "do not move as one translation" in run.output
    assert any("black level 0 DN assumed" in a for a in data["inputs"]["assumptions"])
    summary = data["summary"]
    assert "aligned_burst" in summary["gain_e_per_dn"]["flags"]
    for key in ("read_noise_e", "noise_floor_e", "full_well_e", "dynamic_range_stops"):
        assert "black_level_assumed" in summary[key]["flags"], key
    text = run.output
    assert "note — assumed: no BLKLEVEL/PEDESTAL: black level 0 DN assumed" in text
    assert "moved by up to" in text
    if "read_noise_clamped_at_zero" in summary["read_noise_e"]["flags"]:
        assert "read noise, noise floor and dynamic range not reported" in text
        read_noise_row = next(line for line in text.splitlines() if line.startswith("Read noise"))
        assert "n/a" in read_noise_row and " 0 " not in read_noise_row
    assert (folder / INDEX).is_file() and any(folder.glob("*.png"))


@pytest.fixture(scope="module")
def clamped() -> dict:
    """A real result with its read noise set to a clamped 0 (as an intercept below zero leaves it)."""
    frames, _ = simulate_burst(resized(load_profile("phone-base"), 192, 144), "ramp", n_frames=4, seed=3)
    data = characterize_frames(frames).to_dict()
    for key in ("read_noise_e", "read_noise_dn", "noise_floor_e"):
        data["summary"][key].update(value=0.0, flags=["read_noise_clamped_at_zero"])
    for key in ("dynamic_range_stops", "dynamic_range_db"):
        data["summary"][key].update(value=None, stderr=None, flags=["read_noise_clamped_at_zero"])
    return data


def test_figures_and_report_survive_a_zero_noise_floor(clamped, tmp_path):
    not_drawn: list[dict] = []
    images = plots.render_plots(clamped, "png", not_drawn)
    assert set(images) == {f"{stem}.png" for stem in plots.PLOTS} and not not_drawn
    page = write_report(clamped, tmp_path / "r").read_text(encoding="utf-8")
    assert "photon-transfer.png" in page


def test_a_figure_that_cannot_be_drawn_is_named_with_the_reason(clamped):
    broken = copy.deepcopy(clamped)
    for channel in broken["channels"]:
        channel["fit"]["signal_range_dn"] = [float("nan"), float("nan")]
        for point in channel["points"]:
            point["signal_dn"] = -1.0
    not_drawn: list[dict] = []
    plots.render_plots(broken, "png", not_drawn)      # must not raise
    assert all(set(d) == {"figure", "reason"} for d in not_drawn)


def _fit_result() -> FitResult:
    frames, _ = simulate_burst(resized(load_profile("phone-base"), 192, 144), "ramp", n_frames=4, seed=3)
    return characterize_frames(frames)


def test_clamped_read_noise_is_not_printed_as_a_figure():
    result = _fit_result()
    for key in ("read_noise_e", "read_noise_dn", "noise_floor_e"):
        result.summary[key].value, result.summary[key].flags = 0.0, ["read_noise_clamped_at_zero"]
    text = full_report(result)
    rows = {line.split("  ")[0]: line for line in text.splitlines() if line.startswith(("Read noise", "Noise floor"))}
    assert rows and all("n/a" in row for row in rows.values())
    assert "read noise, noise floor and dynamic range not reported: the fitted intercept" in text


def test_frames_left_out_are_one_line():
    result = _fit_result()
    frames_record = [{"used": True, "measured": True} for _ in range(24)]
    for entry in frames_record[:5]:
        entry["used"] = False
    result.inputs["alignment"] = {"static": False, "matchable": True, "frames": frames_record}
    result.inputs["skipped"] = [{"file": f"x{i}.dng", "reason": "unreadable"} for i in range(2)]
    line = left_out_line(result)
    assert line == "7 of 26 frames left out: shift above 16 px (5), unreadable (2)"
