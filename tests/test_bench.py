"""``ptc bench --quick``: runs in seconds, writes the CSVs with the expected columns, a valid PNG, finite errors."""

import csv
import math

import pytest
from click.testing import CliRunner

from ptc.cli.bench import command
from ptc.qa.bench import gain_bound, naive_estimates, read_noise_bound
from ptc.simulate import load_profile, simulate_burst
from ptc.simulate.profiles import resized

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
ERROR_COLUMNS = ("gain_rel_error", "read_noise_rel_error", "full_well_rel_error", "gain_z", "read_noise_z",
                 "full_well_z", "naive_gain_rel_error", "naive_read_noise_rel_error", "naive_full_well_rel_error")
BURST_COLUMNS = ("sensor", "pixels", "n_frames", "seed", "gain_true", "gain", "gain_stderr", "gain_bound",
                 "gain_stderr_over_bound", "read_noise_bound", "ptc_seconds", "ptc_peak_mib", "naive_seconds",
                 "naive_peak_mib") + ERROR_COLUMNS
SERIES_COLUMNS = ("sensor", "seed", "ptc_gain_e_per_dn_rel_error", "emva_gain_e_per_dn_rel_error", "ptc_seconds",
                  "emva_seconds")


def _rows(path):
    with open(path, newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("bench")
    result = CliRunner().invoke(command, ["-o", str(folder), "--quick"], catch_exceptions=False)
    return folder, result


@pytest.mark.slow
def test_quick_run_succeeds_and_prints_the_tables(quick_run):
    _, result = quick_run
    assert result.exit_code == 0
    assert "### Gain against the bound" in result.output and "ptc bench -o" in result.output


def test_burst_csv_has_the_columns_and_finite_errors(quick_run):
    folder, _ = quick_run
    rows = _rows(folder / "accuracy.csv")
    assert len(rows) == 4  # 2 sensors × 1 size × N ∈ {2, 4} × 1 seed
    assert set(BURST_COLUMNS) <= set(rows[0])
    for row in rows:
        assert all(math.isfinite(float(row[c])) for c in ERROR_COLUMNS + ("ptc_seconds", "ptc_peak_mib"))
        assert float(row["ptc_seconds"]) > 0 and float(row["ptc_peak_mib"]) > 0


def test_series_csv_has_the_columns_and_a_finite_ptc_error(quick_run):
    folder, _ = quick_run
    rows = _rows(folder / "emva.csv")
    assert len(rows) == 2 and set(SERIES_COLUMNS) <= set(rows[0])
    assert all(math.isfinite(float(r["ptc_gain_e_per_dn_rel_error"])) for r in rows)


def test_plot_is_a_valid_png(quick_run):
    folder, _ = quick_run
    data = (folder / "accuracy.png").read_bytes()
    assert data.startswith(PNG_SIGNATURE) and data[12:16] == b"IHDR"
    width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    assert width > 500 and height > 200


def test_bounds_follow_the_formulas():
    assert gain_bound(2, 200) == pytest.approx(0.1)  # √(2/(1·200))
    assert gain_bound(17, 10_000) == pytest.approx(math.sqrt(2 / 160_000))
    # read noise 1 DN: b = 1 + 1/12, relative error ½·bound·b/(b − 1/12)
    assert read_noise_bound(2, 200, 1.0) == pytest.approx(0.05 * (13 / 12))


def test_naive_estimates_recover_a_clean_gain():
    profile = resized(load_profile("fullframe-base"), 320, 240)
    burst, truth = simulate_burst(profile, "ramp", 8, 0)
    naive = naive_estimates(list(burst))
    assert naive["gain_e_per_dn"] == pytest.approx(truth.gain_e_per_dn, rel=0.05)
