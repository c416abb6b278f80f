"""Noise budget: hand-computed numbers (the chapter's full-frame and phone cases), shares that add up,
dynamic range two ways, a deterministic figure, the ptc.budget/1 JSON and the CLI's errors."""

import io
import json
import math

import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from ptc.characterize.burst import characterize_frames
from ptc.cli.budget import command
from ptc.core.errors import InputError
from ptc.report.budget import (
    SCHEMA,
    SOURCES,
    SensorSpec,
    budget_figure,
    budget_image,
    min_signal_for_snr_e,
    noise_budget,
    spec_from_result,
)
from ptc.report.html import budget_section as html_budget_section
from ptc.report.html import write_report
from ptc.simulate import load_profile, simulate_burst
from ptc.simulate.profiles import resized

# A 14-bit full-frame sensor: 92 000 e- well, 3.2 e- read noise, K = 6 e-/DN (the demo's truth).
FULL_FRAME = SensorSpec(full_well_e=92000.0, read_noise_e=3.2, gain_e_per_dn=6.0, bits=14)


@pytest.fixture(scope="module")
def result() -> dict:
    frames, _ = simulate_burst(resized(load_profile("fullframe-base"), 160, 120), "ramp", n_frames=4, seed=5)
    return characterize_frames(frames).to_dict()


@pytest.mark.parametrize("spec, a, b", [
    # The chapter's ranges: full frame a ≈ 1e-5, b ≈ 1e-9 at base ISO; phone a ≈ 1e-4, b ≈ 1e-8.
    (SensorSpec(full_well_e=1e5, read_noise_e=math.sqrt(1e-9) * 1e5), 1e-5, 1e-9),
    (SensorSpec(full_well_e=1e4, read_noise_e=math.sqrt(1e-8) * 1e4), 1e-4, 1e-8),
    # High ISO: ×100 analog gain, the 14-bit ADC clips at 1e5 e- / 100 = 1000 e-: a ≈ 1e-3, b ≈ 1e-7.
    (SensorSpec(full_well_e=1e5, read_noise_e=math.sqrt(1e-7) * 1e3, iso_gain=100.0), 1e-3, 1e-7),
])
def test_normalized_affine_model_is_the_chapters_a_and_b(spec, a, b):
    affine = noise_budget(spec).affine
    assert affine.a == pytest.approx(a, rel=1e-12)
    assert affine.b == pytest.approx(b, rel=1e-12)
    assert affine.a_dn * affine.range_dn == pytest.approx(affine.a * affine.range_dn ** 2, rel=1e-12)


def test_full_frame_budget_against_hand_computed_values():
    budget = noise_budget(FULL_FRAME, min_snr_db=10.0)
    # K²/12 = 36/12 = 3 e²; floor² = 3.2² + 3 = 13.24 e².
    assert budget.quantization_variance_e2 == pytest.approx(3.0)
    black, grey, saturation = (budget.level(n) for n in ("black", "grey_18pct", "saturation"))
    assert black.noise_e == pytest.approx(math.sqrt(13.24))
    assert black.shares["read"] == pytest.approx(10.24 / 13.24) and black.shares["photon"] == 0.0
    assert black.snr_db is None
    # 18 % grey: S = 16 560 e-, var = 16 560 + 13.24 = 16 573.24 e², SNR = 16 560 / 128.737 = 128.634 = 42.1871 dB.
    assert grey.signal_e == pytest.approx(16560.0)
    assert grey.noise_e == pytest.approx(128.73709, rel=1e-6)
    assert grey.snr_db == pytest.approx(42.18713, abs=1e-5)
    assert grey.shares["photon"] == pytest.approx(16560.0 / 16573.24)
    assert saturation.snr_db == pytest.approx(20 * math.log10(92000 / math.sqrt(92013.24)))
    # Raw model: a = 1/K = 0.16667 DN/e-, b = 13.24/36 = 0.36778 DN² (what `ptc fit` would measure).
    assert budget.affine.a_dn == pytest.approx(1 / 6) and budget.affine.b_dn == pytest.approx(13.24 / 36)
    # Dynamic range: log2(92 000 / 3.63868) = 14.62593 stops; to 10 dB: S = (10 + √(100 + 40·13.24))/2 = 17.54592 e-, 12.35628 stops.
    dr = budget.dynamic_range
    assert dr.floor_stops == pytest.approx(14.62593, abs=1e-5)
    assert dr.floor_db == pytest.approx(dr.floor_stops * 20 * math.log10(2))
    assert dr.min_signal_e == pytest.approx(17.54592, abs=1e-5)
    assert dr.min_snr_stops == pytest.approx(12.35628, abs=1e-5)


def test_phone_long_exposure_dark_current_share():
    # Phone: 1.6 e- read noise, K = 2 e-/DN, 5 e-/s dark current for 1 s: 2.56 + 5 + 4/12 e² at black.
    spec = SensorSpec(full_well_e=9000.0, read_noise_e=1.6, gain_e_per_dn=2.0, bits=12, exposure_s=1.0,
                      dark_current_e_per_s=5.0)
    budget = noise_budget(spec)
    total = 2.56 + 5.0 + 1.0 / 3.0
    assert budget.saturation_e == pytest.approx(4095 * 2.0)  # the 12-bit ADC clips before the well fills
    assert budget.level("black").shares["dark_current"] == pytest.approx(5.0 / total)
    assert budget.dynamic_range.noise_floor_e == pytest.approx(math.sqrt(total))


@settings(max_examples=60, deadline=None)
@given(full_well=st.floats(1e3, 1e6), read=st.floats(0.0, 30.0), gain=st.floats(0.05, 20.0),
       dark=st.floats(0.0, 50.0), min_snr_db=st.floats(0.0, 30.0))
def test_shares_add_to_one_and_the_min_snr_signal_has_that_snr(full_well, read, gain, dark, min_snr_db):
    spec = SensorSpec(full_well_e=full_well, read_noise_e=read, gain_e_per_dn=gain, bits=None, exposure_s=1.0,
                      dark_current_e_per_s=dark)
    budget = noise_budget(spec, min_snr_db)
    for level in budget.levels:
        assert sum(level.shares[s] for s in SOURCES) == pytest.approx(1.0, abs=1e-12)
        assert level.noise_e ** 2 == pytest.approx(sum(level.variance_e2.values()))
    dr = budget.dynamic_range
    s = dr.min_signal_e
    assert 20 * math.log10(s / math.sqrt(s + dr.noise_floor_e ** 2)) == pytest.approx(min_snr_db, abs=1e-9)
    assert dr.min_snr_stops < dr.floor_stops  # SNR ≥ 1 needs more than the floor's worth of signal


def test_min_signal_at_0_db_is_half_plus_root():
    # m = 1: S = (1 + √(1 + 4σ²))/2; σ = 3 gives (1 + √37)/2.
    assert min_signal_for_snr_e(0.0, 9.0) == pytest.approx((1 + math.sqrt(37)) / 2)


def test_pixel_pitch_estimates_the_full_well_and_qe_gives_photons():
    budget = noise_budget(SensorSpec(full_well_e=None, read_noise_e=2.0, pixel_pitch_um=6.0, qe=0.5))
    assert budget.full_well_e == pytest.approx(90000.0)
    assert budget.full_well_density_e_per_um2 == pytest.approx(2500.0)
    assert budget.level("saturation").photons == pytest.approx(2 * budget.saturation_e)


@pytest.mark.parametrize("spec", [
    SensorSpec(full_well_e=-5.0, read_noise_e=1.0),
    SensorSpec(full_well_e=1e4, read_noise_e=-1.0),
    SensorSpec(full_well_e=None, read_noise_e=1.0),
    SensorSpec(full_well_e=1e4, read_noise_e=1.0, qe=1.5),
    SensorSpec(full_well_e=1e4, read_noise_e=1.0, dark_current_e_per_s=1.0),
    SensorSpec(full_well_e=1e4, read_noise_e=1.0, bits=None),
])
def test_bad_specs_raise_input_errors(spec):
    with pytest.raises(InputError):
        noise_budget(spec)


def test_budget_from_a_result_agrees_with_the_fit(result):
    budget = noise_budget(spec_from_result(result))
    summary = result["summary"]
    assert budget.dynamic_range.noise_floor_e == pytest.approx(summary["noise_floor_e"]["value"], rel=1e-9)
    assert budget.dynamic_range.floor_stops == pytest.approx(summary["dynamic_range_stops"]["value"], rel=1e-9)
    assert budget.level("grey_18pct").snr_db == pytest.approx(summary["snr_18pct_db"]["value"], rel=1e-9)


def test_json_is_finite_and_tagged():
    document = json.loads(json.dumps(noise_budget(FULL_FRAME).to_dict(), allow_nan=False))
    assert document["schema"] == SCHEMA
    assert [level["name"] for level in document["levels"]] == ["black", "grey_18pct", "saturation"]
    assert document["levels"][0]["snr_db"] is None


def test_figure_has_a_bar_per_level_and_source_and_is_deterministic(result):
    fig = budget_figure(noise_budget(FULL_FRAME))
    assert len(fig.axes[0].patches) == 3 * len(SOURCES)
    first, second = budget_image(result), budget_image(result)
    assert first == second
    assert Image.open(io.BytesIO(first)).size == (880, 550)


@pytest.mark.slow
def test_report_has_budget_tables_and_figure_or_says_why_not(result, tmp_path):
    section = html_budget_section(result)
    assert "<table>" in section and "18 % grey" in section
    page = write_report(result, tmp_path / "report")
    assert (tmp_path / "report" / "noise-budget.png").stat().st_size > 1000
    assert "Noise budget" in page.read_text() and page.read_text().count("data:image/png;base64,") == 4
    broken = {**result, "summary": {**result["summary"], "gain_e_per_dn": {"value": None}}}
    assert "No noise budget" in html_budget_section(broken)


def test_cli_table_json_and_figure(result, tmp_path):
    path = tmp_path / "result.json"
    path.write_text(json.dumps(result))
    runner = CliRunner()
    table = runner.invoke(command, [str(path)])
    assert table.exit_code == 0 and "18 % grey" in table.output
    out = runner.invoke(command, [str(path), "--json", "--exposure-s", "10", "--dark-current-e-per-s", "1",
                                  "--figure", str(tmp_path / "budget.png")])
    assert out.exit_code == 0, out.output
    document = json.loads(out.output)
    assert document["schema"] == SCHEMA and document["derived"]["dark_signal_e"] == pytest.approx(10.0)
    assert (tmp_path / "budget.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    spec_only = runner.invoke(command, ["--full-well-e", "92000", "--read-noise-e", "3.2", "--gain-e-per-dn", "6"])
    assert spec_only.exit_code == 0 and "14.626" in spec_only.output


@pytest.mark.parametrize("make_args", [
    lambda d: [str(d / "missing.json")],
    lambda d: [str(d / "wrong.json")],
    lambda d: ["--full-well-e", "1000"],
    lambda d: ["--full-well-e", "1000", "--read-noise-e", "-2"],
    lambda d: ["--full-well-e", "1000", "--read-noise-e", "2", "--figure", str(d / "budget.gif")],
])
def test_cli_bad_input_is_one_line_and_exit_2(tmp_path, make_args):
    (tmp_path / "wrong.json").write_text('{"schema": "something/else"}')
    out = CliRunner().invoke(command, make_args(tmp_path))
    assert out.exit_code == 2
    assert out.output.startswith("ptc: error: ") and out.output.count("\n") == 1
    assert "Traceback" not in out.output
