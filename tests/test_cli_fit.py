"""`ptc fit` from the command line: the JSON contract, the table, atomic output, clear errors."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from shared import SHARED_DATA

from ptc.cli import main
from ptc.simulate import load_profile, simulate_burst, write_dng
from ptc.simulate.profiles import resized

DEMO = Path(__file__).resolve().parent.parent / "fixtures" / "demo"


def _write_burst(folder: Path, n=4, profile="phone-base", width=320, height=240, seed=0, prefix="f", **changes):
    p = resized(load_profile(profile), width, height)
    if changes:
        p = type(p)(**{**p.__dict__, **changes})
    frames, truth = simulate_burst(p, "ramp", n_frames=n, seed=seed)
    paths = []
    for i, frame in enumerate(frames):
        path = folder / f"{prefix}{i:02d}.dng"
        write_dng(path, frame.pixels, frame.info)
        paths.append(str(path))
    return paths, truth


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def test_json_is_one_object_on_stdout_and_matches_truth(tmp_path):
    paths, truth = _write_burst(tmp_path, n=6)
    result = _run("fit", *paths, "--json")
    assert result.exit_code == 0
    data = json.loads(result.stdout)
    assert data["schema"] == "ptc.fit/1"
    gain = data["summary"]["gain_e_per_dn"]
    assert abs(gain["value"] - truth.gain_e_per_dn) < 4 * gain["stderr"]
    assert data["inputs"]["n_frames"] == 6 and data["inputs"]["iso"] == truth.iso
    assert data["inputs"]["exposure_s"] == pytest.approx(truth.exposure_s, rel=1e-6)


def test_demo_burst_prints_the_table():
    result = _run("fit", *sorted(DEMO.glob("*.dng")))
    assert result.exit_code == 0
    for label in ("Gain", "Read noise", "Full well", "Dynamic range", "SNR at 18 % of full well", "e-/DN"):
        assert label in result.stdout


def test_output_file_is_written_atomically_and_not_overwritten(tmp_path):
    paths, _ = _write_burst(tmp_path, n=3)
    out = tmp_path / "result.json"
    assert _run("fit", *paths, "-q", "-o", out).exit_code == 0
    first = out.read_text()
    assert json.loads(first)["schema"] == "ptc.fit/1"
    again = _run("fit", *paths, "-q", "-o", out)
    assert again.exit_code == 2 and "already exists" in again.stderr
    assert out.read_text() == first
    assert _run("fit", *paths, "-q", "-o", out, "--force").exit_code == 0
    assert not [p for p in os.listdir(tmp_path) if p.endswith(".tmp")]


def test_mixed_settings_are_refused_naming_the_groups(tmp_path):
    a, _ = _write_burst(tmp_path, n=2, prefix="iso50_")
    b, _ = _write_burst(tmp_path, n=2, prefix="iso100_", iso=100)
    out = tmp_path / "r.json"
    result = _run("fit", *a, *b, "-o", out)
    assert result.exit_code == 2
    assert "mixed settings" in result.stderr and "ISO 50" in result.stderr and "ISO 100" in result.stderr
    assert "Traceback" not in result.stderr and not out.exists()


@pytest.mark.parametrize("case", ["missing", "text_as_dng", "one_frame", "twice", "sizes", "saturated"])
def test_bad_input_is_one_line_exit_2_and_no_output(tmp_path, case):
    good, _ = _write_burst(tmp_path, n=2)
    if case == "missing":
        args, culprit = [good[0], str(tmp_path / "nope.dng")], "nope.dng"
    elif case == "text_as_dng":
        fake = tmp_path / "fake.dng"
        fake.write_text("not a raw file\n")
        args, culprit = [good[0], str(fake)], "fake.dng"
    elif case == "one_frame":
        args, culprit = [good[0]], "f00.dng"
    elif case == "twice":
        args, culprit = [good[0], good[0]], "given twice"
    elif case == "sizes":
        other, _ = _write_burst(tmp_path, n=1, width=256, height=192, prefix="small")
        args, culprit = [good[0], other[0]], "small00.dng"
    else:
        frame = simulate_burst(resized(load_profile("phone-base"), 64, 48), "flat", n_frames=1)[0][0]
        for i in range(2):
            write_dng(tmp_path / f"sat{i}.dng", np.full_like(frame.pixels, int(frame.info.white_level_dn)), frame.info)
        args, culprit = [tmp_path / "sat0.dng", tmp_path / "sat1.dng"], "saturated"
    out = tmp_path / "r.json"
    result = _run("fit", *args, "-o", out)
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ptc: error:") and culprit in lines[0]
    assert "Traceback" not in result.stderr and result.stdout == "" and not out.exists()


SHARED = SHARED_DATA


@pytest.mark.shared_data
@pytest.mark.parametrize("name", ["exiftool-stubs/Nikon.nef", "exiftool-stubs/FujiFilm.raf",
                                  "exiftool-stubs/CanonRaw.cr2", "single-raws/imagemeta_Hero8.GPR"])
@pytest.mark.slow
def test_real_undecodable_raw_gives_exactly_one_stderr_line(name):
    """In a real process LibRaw's own C-level messages are silenced: one line, ours."""
    path = SHARED / name
    demo = sorted(DEMO.glob("*.dng"))[0]
    proc = subprocess.run([sys.executable, "-c", "from ptc.cli import main; main()", "fit", str(path), str(demo)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"ptc: error: {path}:"), proc.stderr
    assert proc.stdout == ""


@pytest.mark.slow
def test_report_option_writes_the_page_and_keeps_json_alone_on_stdout(tmp_path):
    paths, _ = _write_burst(tmp_path, n=3)
    folder = tmp_path / "report"
    result = _run("fit", *paths, "--json", "--report", folder)
    assert result.exit_code == 0
    assert json.loads(result.stdout)["schema"] == "ptc.fit/1"
    assert (folder / "index.html").stat().st_size > 1000
    assert {p.name for p in folder.glob("*.png")} == {"photon-transfer.png", "variance-vs-mean.png", "snr.png",
                                                   "noise-budget.png", "scene-maps.png", "pixel-histograms.png"}
    page = (folder / "index.html").read_text()
    assert "Figures not drawn" in page and "no dark frames" in page


def test_dark_and_flat_sets_from_the_command_line(tmp_path):
    """`ptc fit BURST --dark D... --flat F...`: shell-expanded lists go to their option, figures merge in."""
    from dataclasses import replace

    # a narrow dark-current spread: ptc/estimate/defects.py's Gaussian threshold over-counts hot pixels on a
    # skewed 50 % spread (a known limit), which would bias this check of the dark current
    profile = replace(resized(load_profile("phone-base"), 192, 144), dark_current_e_per_s=50.0, dsnu_fraction=0.05)
    paths, _ = _write_burst(tmp_path, n=4, profile="phone-base", width=192, height=144)

    def written(scene, exposure_s, n, prefix, seed):
        frames, _ = simulate_burst(replace(profile, exposure_s=exposure_s), scene, n_frames=n, seed=seed)
        out = []
        for i, frame in enumerate(frames):
            out.append(str(tmp_path / f"{prefix}{i}.dng"))
            write_dng(out[-1], frame.pixels, frame.info)
        return out

    darks = written("dark", 1.0, 3, "dark1s_", 1) + written("dark", 4.0, 3, "dark4s_", 2)
    flats = written("flat", profile.exposure_s, 3, "flat_", 3)
    defects = tmp_path / "defects.csv"
    result = _run("fit", *paths, "--dark", *darks, "--flat", *flats, "--json", "--defects-csv", defects)
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert data["inputs"]["n_frames"] == 4  # the darks and flats did not join the burst
    for key in ("dark_current_e_per_s", "dsnu_e", "prnu_percent", "hot_pixel_count"):
        assert data["summary"][key]["value"] is not None, key
    current = data["summary"]["dark_current_e_per_s"]
    assert abs(current["value"] - 50.0) < 4 * current["stderr"]
    assert defects.read_text().splitlines()[0].startswith(("row", "y", "channel", "kind", "x"))


#: Modules a plain burst's `ptc fit --json` never uses, each imported where it is used (issue 16: start-up).
UNUSED_BY_A_BURST = ("ptc.characterize.series", "ptc.characterize.calsets", "ptc.estimate.defects",
                     "ptc.estimate.pixel_maps", "ptc.report.text")


def test_a_plain_burst_fit_does_not_import_the_set_series_or_report_code():
    paths = [str(p) for p in sorted(DEMO.glob("*.dng"))]
    code = ("import sys; from click.testing import CliRunner; from ptc.cli import main; "
            f"run = CliRunner().invoke(main, ['fit', *{paths!r}, '--json', '-q']); "
            "assert run.exit_code == 0, run.output; "
            f"print(sorted(m for m in {UNUSED_BY_A_BURST!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True,
                         cwd=DEMO.parent.parent).stdout
    assert out.strip() == "[]", out
