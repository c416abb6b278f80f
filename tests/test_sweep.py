"""ptc sweep: a simulated camera across its ISOs (issue 15), the sweep model, and its views."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from ptc.characterize.sweep import characterize_sweep, group_by_iso
from ptc.cli import main
from ptc.cli.simulate_sweep import write_sweep
from ptc.core.errors import InputError
from ptc.estimate.sweep_model import (
    IsoPoint,
    SensorGeometry,
    SweepParameters,
    code_step,
    digital_isos,
    photographic_dr_stops,
    segments_of,
    sweep_model,
)
from ptc.simulate import load_profile
from ptc.simulate.profiles import resized
from ptc.simulate.sweep import SWEEP_ISOS

WIDTH, HEIGHT, FRAMES = 256, 192, 10


class _Count:
    def update(self, n: int = 1) -> None:
        pass


@pytest.fixture(scope="module")
def sweep_folder(tmp_path_factory) -> Path:
    """The simulated sweep camera (10 ISOs: switch at 800, digital ×2 and ×4) written as DNG bursts."""
    folder = tmp_path_factory.mktemp("sweep")
    write_sweep(resized(load_profile("fullframe-base"), WIDTH, HEIGHT), folder, FRAMES, 3, SWEEP_ISOS, False,
                _Count())
    return folder


@pytest.fixture(scope="module")
def swept(sweep_folder):
    """(sweep result dict, truth dict) of the simulated sweep."""
    from ptc.characterize.sweep import sweep_files
    result = characterize_sweep(sweep_files([str(sweep_folder)]), sensor_size_mm=(36.0, 24.0),
                                sensor_pixels=(6000, 4000))
    return result.to_dict(), json.loads((sweep_folder / "truth.json").read_text())


# --- the Done-when accuracy on a simulated sweep ------------------------------------------------------

@pytest.mark.slow
def test_per_iso_gain_and_input_referred_read_noise(swept):
    sweep, truth = swept
    assert len(sweep["settings"]) == len(SWEEP_ISOS) >= 8
    by_iso = {t["iso"]: t for t in truth["isos"]}
    for setting in sweep["settings"]:
        t, summary = by_iso[setting["iso"]], setting["result"]["summary"]
        assert setting["result"]["schema"] == "ptc.fit/1"
        assert summary["gain_e_per_dn"]["value"] == pytest.approx(t["gain_e_per_dn"], rel=0.01), setting["iso"]
        assert summary["read_noise_e"]["value"] == pytest.approx(t["read_noise_e"], rel=0.05), setting["iso"]


@pytest.mark.slow
def test_switch_digital_isos_unity_gain(swept):
    sweep, truth = swept
    findings = sweep["findings"]
    assert truth["conversion_gain_switch_isos"] == [800.0]
    assert findings["conversion_gain_switch_iso"] == 800.0
    assert findings["conversion_gain_switch_isos"] == [800.0]
    found = {d["iso"]: d["multiplier"]["value"] for d in findings["digital_isos"]}
    expected = {float(k): v for k, v in truth["digital_isos"].items()}
    assert set(found) == set(expected) == {12800.0, 25600.0}
    for iso, multiplier in expected.items():
        assert found[iso] == pytest.approx(multiplier, rel=0.01)
        entry = next(d for d in findings["digital_isos"] if d["iso"] == iso)
        assert entry["gain_ratio"]["value"] == pytest.approx(multiplier, rel=0.02)
        assert "multiplier_disagrees_with_gain" not in entry["flags"]
    unity = findings["unity_gain_iso"]["value"]
    assert abs(math.log2(unity / truth["unity_gain_iso"])) < 1.0 / 6.0
    assert findings["iso_invariant_from"] == truth["iso_invariant_from"] == 3200.0


@pytest.mark.slow
def test_pre_and_post_gain_read_noise_per_segment(swept):
    sweep, truth = swept
    segments = sweep["model"]["segments"]
    assert [s["from_iso"] for s in segments] == [100.0, 800.0]
    assert segments[1]["to_iso"] == 6400.0  # digital ISOs are no part of an analog segment
    for fitted, true in zip(segments, truth["segments"]):
        assert fitted["pre_gain_noise_e"]["value"] == pytest.approx(true["pre_gain_noise_e"], rel=0.05)
        assert fitted["post_gain_noise_dn"]["value"] == pytest.approx(true["post_gain_noise_dn"], rel=0.05)
        for key in ("pre_gain_noise_e", "post_gain_noise_dn"):  # honest errors: within 4 σ of the truth
            est = fitted[key]
            assert abs(est["value"] - true[key]) < 4 * est["stderr"] + 1e-9, key


@pytest.mark.slow
def test_dynamic_ranges_per_iso(swept):
    sweep, _ = swept
    first = sweep["model"]["per_iso"][0]
    summary = sweep["settings"][0]["result"]["summary"]
    fw, rn = summary["full_well_e"]["value"], summary["read_noise_e"]["value"]
    assert first["engineering_dr_stops"]["value"] == pytest.approx(math.log2(fw / rn))
    assert first["print_dr_stops"]["value"] == pytest.approx(first["screen_dr_stops"]["value"]
                                                             + 0.5 * math.log2(24e6 / 8e6))
    assert "assumed_formula" in first["photographic_dr_stops"]["flags"]
    assert sweep["model"]["sensor"] == {"pixels_x": 6000, "pixels_y": 4000, "pixels_source": "option",
                                        "width_mm": 36.0, "height_mm": 24.0, "size_source": "option"}


# --- the photographic DR formula against published points ----------------------------------------------

#: Base-ISO points published by PhotonsToPhotos (photonstophotos.net, "Photographic Dynamic Range" and
#: "Read Noise in electrons" charts): (pixels, sensor mm, read noise e-, full well e-, PDR EV).
PHOTONSTOPHOTOS_POINTS = {
    "Sony ILCE-7RM4 (a7R IV)": ((9504, 6336), (36.0, 24.0), 2.908, 34452.0, 11.62),
    "Sony ILCE-6400": ((6000, 4000), (23.5, 15.6), 3.249, 36443.0, 10.51),
    "OM System OM-1": ((5184, 3888), (17.3, 13.0), 3.972, 19491.0, 9.54),
}


def test_photographic_dr_matches_photonstophotos_published_points():
    errors = []
    for name, (pixels, size, read_noise, full_well, published) in PHOTONSTOPHOTOS_POINTS.items():
        geometry = SensorGeometry(pixels, size, "test", "test")
        error = photographic_dr_stops(full_well, read_noise, geometry) - published
        assert abs(error) < 0.35, name
        errors.append(error)
    assert abs(float(np.mean(errors))) < 0.2


# --- the model on synthetic points (fast) --------------------------------------------------------------

def _points(isos, pre, post, k100=6.0, noise=0.005, seed=0, steps=None):
    rng = np.random.default_rng(seed)
    out = []
    for i, iso in enumerate(isos):
        gain = k100 * 100 / iso
        seg = 0 if not isinstance(pre, tuple) else int(iso >= pre[1])
        p = pre[0][seg] if isinstance(pre, tuple) else pre
        q = post[seg] if isinstance(post, tuple) else post
        dn = math.sqrt((p / gain) ** 2 + q ** 2)
        measured_dn = dn * (1 + noise * rng.standard_normal())
        measured_k = gain * (1 + noise * rng.standard_normal())
        out.append(IsoPoint(iso, measured_k, noise * gain, measured_dn, noise * dn, measured_dn * measured_k,
                            noise * dn * gain, 15000 * gain, 15000 * gain * noise,
                            None if steps is None else steps[i], 0.0))
    return out


def test_no_switch_on_a_single_segment_camera_over_seeds():
    isos = [100, 200, 400, 800, 1600, 3200, 6400]
    for seed in range(20):
        segments = segments_of(_points(isos, 2.5, 3.0, seed=seed))
        assert len(segments) == 1, seed


def test_switch_found_at_the_lowest_iso_of_the_upper_segment():
    isos = [100, 200, 320, 400, 500, 640, 1600, 3200]
    for seed in range(10):
        segments = segments_of(_points(isos, ((3.0, 1.3), 500), (2.0, 1.6), seed=seed))
        assert [s[0].iso for s in segments] == [100, 500], seed


def test_code_step_integer_non_integer_and_scaled_data():
    rng = np.random.default_rng(1)
    analog = np.round(rng.normal(2000, 60, 400000)).astype(int)
    for multiplier in (1.0, 1.26, 2.0, 4.0):
        codes = np.floor(512 + multiplier * (analog - 512) + 0.5).astype(int)
        step, stderr = code_step([np.bincount(codes, minlength=1 << 16)])
        assert step == pytest.approx(multiplier, rel=0.01)
        assert stderr < 0.05
    assert code_step([np.bincount(analog[:50], minlength=1 << 16)]) is None  # too few values


def test_bit_depth_scaled_data_is_not_digital():
    """Data stored ×16 at every ISO is scaled, not digital: ISOs are digital relative to the lowest step."""
    isos = [100, 200, 400, 800, 1600]
    points = _points(isos, 2.5, 3.0, steps=[16.0, 16.0, 16.0, 16.0, 32.0])
    found = digital_isos(points)
    assert list(found) == [1600]
    assert found[1600]["multiplier"].value == pytest.approx(2.0)


def test_figures_withheld_with_reasons():
    points = _points([100, 200], 2.5, 3.0)
    findings, model = sweep_model(points, SensorGeometry((6000, 4000), None, "files", "unknown"),
                                  SweepParameters(min_segment_isos=3))
    reasons = {w["figure"]: w["reason"] for w in findings["withheld"]}
    assert "photographic_dr_stops" in reasons and "--sensor-size" in reasons["photographic_dr_stops"]
    assert "iso_invariant_from" in reasons
    assert "treated as analog" in reasons["digital_isos"]  # no code usage measured
    assert model["per_iso"][0]["photographic_dr_stops"] is None
    assert findings["conversion_gain_switch_iso"] is None


# --- CLI, report, export ------------------------------------------------------------------------------

@pytest.mark.slow
def test_cli_sweep_json_verbose_and_report(sweep_folder, tmp_path):
    runner = CliRunner()
    out = tmp_path / "sweep.json"
    result = runner.invoke(main, ["sweep", str(sweep_folder), "-o", str(out), "-v", "--sensor-size", "36x24",
                                  "--report", str(tmp_path / "rep")])
    assert result.exit_code == 0, result.output
    assert result.stderr.count("ptc: ISO ") == len(SWEEP_ISOS)
    assert "conversion-gain switch: ISO 800" in result.stdout
    data = json.loads(out.read_text())
    assert data["schema"] == "ptc.sweep/1"
    assert [s["iso"] for s in data["settings"]] == list(SWEEP_ISOS)
    page = (tmp_path / "rep" / "index.html").read_text()
    assert "ISO sweep report" in page and page.count("<img") == 4
    again = runner.invoke(main, ["report", str(out), "-o", str(tmp_path / "rep2")])
    assert again.exit_code == 0, again.output
    assert (tmp_path / "rep2" / "sweep-read-noise.png").stat().st_size > 1000
    exported = runner.invoke(main, ["export", str(out), "--darktable"])
    assert exported.exit_code == 0, exported.output
    assert "raw-domain" in exported.stderr
    document = json.loads(exported.stdout)
    models = document["noiseprofiles"][0]["models"]
    assert len(models) == 1
    assert [p["iso"] for p in models[0]["profiles"]] == [round(i) for i in SWEEP_ISOS]
    as_csv = runner.invoke(main, ["export", str(out), "--csv"])
    assert as_csv.exit_code == 2 and "--darktable" in as_csv.stderr and as_csv.stdout == ""


def test_cli_sweep_bad_input_one_line(tmp_path):
    runner = CliRunner()
    result = runner.invoke(main, ["sweep", str(tmp_path / "missing.dng"), str(tmp_path / "other.dng")])
    assert result.exit_code == 2
    assert result.stderr.count("\n") == 1 and "missing.dng" in result.stderr
    bad = runner.invoke(main, ["sweep", str(tmp_path), "--sensor-size", "36 by 24"])
    assert bad.exit_code == 2


def test_one_iso_with_two_exposures_is_one_group(tmp_path):
    """An exposure series at one ISO stays one group (fitted as ptc fit fits a series)."""
    from dataclasses import replace

    from ptc.simulate import simulate_burst, write_dng
    profile = resized(load_profile("fullframe-base"), 64, 48)
    paths = []
    for k, exposure in enumerate((0.01, 0.02)):
        frames, _ = simulate_burst(replace(profile, exposure_s=exposure), "ramp", 2, k)
        for i, frame in enumerate(frames):
            path = tmp_path / f"e{k}_{i}.dng"
            write_dng(path, frame.pixels, frame.info)
            paths.append(str(path))
    groups = group_by_iso(paths)
    assert [(g.iso, len(g.paths)) for g in groups] == [(100.0, 4)]
    with pytest.raises(InputError, match="the only frame at ISO"):
        group_by_iso(paths[:1])


@pytest.mark.slow
def test_report_marks_findings_and_lists_failed_groups(swept, tmp_path):
    import copy

    from ptc.report.sweep import read_noise_figure, sweep_text, write_sweep_report
    sweep = copy.deepcopy(swept[0])
    sweep["settings"][2]["result"]["inputs"]["findings"] = [
        {"code": "noise_filtered", "message": "spatially correlated temporal noise", "evidence": {}}]
    sweep["findings"]["failed_groups"] = [{"iso": 51200.0, "files": ["x.dng"], "reason": "x.dng: too dark"}]
    text = sweep_text(sweep)
    assert "noise_filtered" in text and "not fitted ISO 51200: x.dng: too dark" in text
    figure = read_noise_figure(sweep)
    labels = [t.get_text() for t in figure.axes[0].get_legend().get_texts()]
    assert "ISO with findings" in labels and "digital ISO" in labels and "conversion-gain switch" in labels
    index = write_sweep_report(sweep, tmp_path / "rep")
    assert "noise_filtered" in index.read_text()


def test_sweep_json_errors_name_the_file(tmp_path):
    runner = CliRunner()
    broken = tmp_path / "sweep.json"
    broken.write_text(json.dumps({"schema": "ptc.sweep/1", "settings": [{"iso": 100}]}))
    result = runner.invoke(main, ["report", str(broken), "-o", str(tmp_path / "rep")])
    assert result.exit_code == 2 and "sweep.json" in result.stderr and "incomplete ptc.sweep/1" in result.stderr
    assert not (tmp_path / "rep").exists()
    csv = runner.invoke(main, ["export", str(broken), "--darktable"])
    assert csv.exit_code == 2 and "incomplete ptc.sweep/1" in csv.stderr and csv.stdout == ""


def test_simulate_sweep_options(tmp_path):
    runner = CliRunner()
    refused = runner.invoke(main, ["simulate", "fullframe-base", "--sweep", "--level", "0.5", "-o", str(tmp_path / "a")])
    assert refused.exit_code == 2 and "--sweep" in refused.stderr and not (tmp_path / "a").exists()
    bad = runner.invoke(main, ["simulate", "fullframe-base", "--sweep", "--isos", "100,x", "-o", str(tmp_path / "b")])
    assert bad.exit_code == 2
    made = runner.invoke(main, ["simulate", "fullframe-base", "--sweep", "--isos", "100,12800", "--frames", "2",
                                "--width", "32", "--height", "24", "--seed", "1", "-o", str(tmp_path / "c")])
    assert made.exit_code == 0, made.output
    truth = json.loads((tmp_path / "c" / "truth.json").read_text())
    assert truth["digital_isos"] == {"12800": 2.0} and truth["conversion_gain_switch_isos"] == []
    per_iso = json.loads((tmp_path / "c" / "iso12800" / "truth.json").read_text())
    assert per_iso["digital_multiplier"] == 2.0 and per_iso["analog_iso"] == 6400.0
    assert len(list((tmp_path / "c" / "iso00100").glob("frame_*.dng"))) == 2


# --- control characters in names (issue 13, problem 4) -------------------------------------------------

HOSTILE = "Cam\x1b]0;owned\x07\x1b[31m\nptc: error: forged\r\u202e"


def _assert_escaped(text: str) -> None:
    assert not any(c in text for c in "\x1b\x07\r\u202e"), repr(text)
    assert "\nptc: error: forged" not in text and "\\x1b]0;owned\\x07" in text


def _hostile_sweep(swept):
    import copy
    sweep = copy.deepcopy(swept[0])
    sweep["camera"] = HOSTILE
    sweep["findings"]["failed_groups"] = [{"iso": 51200.0, "files": [f"{HOSTILE}.dng"],
                                           "reason": f"{HOSTILE}.dng: too dark"}]
    sweep["findings"]["withheld"] = sweep["findings"]["withheld"] + [{"figure": "unity_gain_iso", "reason": HOSTILE}]
    return sweep


def test_sweep_text_escapes_camera_names_file_names_and_reasons(swept):
    from ptc.report.sweep import sweep_text
    text = sweep_text(_hostile_sweep(swept))
    _assert_escaped(text)
    assert text.splitlines()[0].startswith("Cam\\x1b]0;owned\\x07\\x1b[31m\\x0aptc: error: forged\\x0d")


def test_cli_sweep_screen_is_escaped_and_json_exact(swept, monkeypatch, tmp_path):
    """The CLI layer only (characterize_sweep stubbed): the verbose lines and the table on screen are
    escaped, the JSON keeps the exact strings."""
    import ptc.cli.sweep as cli_sweep
    from ptc.characterize.sweep import SweepGroup

    sweep = _hostile_sweep(swept)

    class Result:
        def to_dict(self):
            return sweep

        def to_json(self):
            return json.dumps(sweep)

    def fake_sweep(paths, overrides, params, sweep_params, pixels, size_mm, progress):
        group = SweepGroup(iso=51200.0, paths=[f"{HOSTILE}.dng"])
        progress.group_started(0, 1, group)
        progress.group_done(group, None, f"{HOSTILE}.dng: too dark")
        return Result()

    monkeypatch.setattr(cli_sweep, "characterize_sweep", fake_sweep)
    monkeypatch.setattr(cli_sweep, "sweep_files", lambda paths: [])
    (tmp_path / "d").mkdir()
    run = CliRunner().invoke(main, ["sweep", str(tmp_path / "d"), "-v", "-q", "-o", str(tmp_path / "s.json")])
    assert run.exit_code == 0, run.output
    _assert_escaped(run.stdout)
    _assert_escaped(run.stderr)
    assert json.loads((tmp_path / "s.json").read_text())["camera"] == HOSTILE


def test_a_groups_second_pass_extends_the_sweep_bar_with_its_label(tmp_path, monkeypatch):
    """A handheld ISO group is read twice: the bar's total grows by that pass and its label says so, so the
    bar ends full instead of stalling (issue 13). The second pass is injected around the real fits."""
    import contextlib

    from bursts import write_burst

    import ptc.characterize.sweep as sweep_module
    import ptc.cli.sweep as cli_sweep

    write_burst(tmp_path / "s", n=3, iso=100, prefix="a")
    write_burst(tmp_path / "s", n=3, iso=200, prefix="b", gain_e_per_dn=1.0)
    real = sweep_module.characterize_with_sets

    def with_second_pass(paths, overrides, params, on_frame, on_reread=None):
        result = real(paths, overrides, params, on_frame)
        count = on_reread("aligning (pass 2)", len(paths))
        for _ in paths:
            count(None)
        return result

    class Bar:
        def __init__(self, total):
            self.total, self.n, self.labels = total, 0, []

        def update(self, n=1):
            self.n += n

        def set_description(self, text):
            self.labels.append(text)

    bars = []

    @contextlib.contextmanager
    def recording_bar(total, unit, enabled=True):
        bars.append(Bar(total))
        yield bars[-1]

    monkeypatch.setattr(sweep_module, "characterize_with_sets", with_second_pass)
    monkeypatch.setattr(cli_sweep, "progress_bar", recording_bar)
    run = CliRunner().invoke(main, ["sweep", str(tmp_path / "s")])
    assert run.exit_code == 0, run.output
    (bar,) = bars
    assert (bar.n, bar.total) == (12, 12)  # 6 frames read once, then again
    assert "ISO 100: aligning (pass 2)" in bar.labels and "ISO 200: aligning (pass 2)" in bar.labels
