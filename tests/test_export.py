"""Exports: a darktable noise profile from a simulated sensor gives back the simulator's gain and read
noise, has the real noiseprofiles.json's keys and types, merges without touching its input; CSV tables
carry every point and figure; the CLI turns bad input into one line and exit code 2."""

import csv
import hashlib
import io
import json
import math

import pytest
from click.testing import CliRunner
from shared import SHARED_DATA

from ptc.characterize.burst import characterize_frames
from ptc.cli.export import command
from ptc.core.errors import InputError
from ptc.core.quantities import SUMMARY_KEYS
from ptc.report.export import (
    POINT_COLUMNS,
    channel_range_dn,
    darktable_document,
    darktable_json,
    darktable_profile,
    gain_and_read_noise,
    merge_darktable,
    points_csv,
    summary_columns,
    summary_csv,
)
from ptc.simulate import load_profile, simulate_burst
from ptc.simulate.profiles import resized

REAL_FILE = SHARED_DATA / "noise-profiles" / \
    "darktable-noiseprofiles-4.2.1.json"
SIGMAS = 4.0


@pytest.fixture(scope="module")
def simulated():
    frames, truth = simulate_burst(resized(load_profile("fullframe-base"), 240, 180), "ramp", n_frames=6, seed=11)
    return characterize_frames(frames).to_dict(), truth


@pytest.fixture(scope="module")
def result(simulated):
    return simulated[0]


@pytest.fixture(scope="module")
def real_document():
    return json.loads(REAL_FILE.read_text(encoding="utf-8"))


def _channels(result):
    return {c["name"]: c for c in result["channels"]}


def test_darktable_round_trip_recovers_the_simulators_gain_and_read_noise(simulated):
    result, truth = simulated
    profile = darktable_profile(result)["profile"]
    channels = _channels(result)
    groups = {0: ("R",), 1: ("Gr", "Gb"), 2: ("B",)}
    for index, names in groups.items():
        range_dn = sum(channel_range_dn(result, channels[n]) for n in names) / len(names)
        gain, read_noise = gain_and_read_noise(profile["a"][index], profile["b"][index], range_dn)
        for key, value, true in (("gain_e_per_dn", gain, truth.gain_e_per_dn),
                                 ("read_noise_e", read_noise, truth.read_noise_e)):
            stderr = math.sqrt(sum(channels[n][key]["stderr"] ** 2 for n in names)) / len(names)
            assert abs(value - true) < SIGMAS * stderr, (names, key, value, true, stderr)
            if len(names) == 1:  # one channel: the conversion is exact
                assert value == pytest.approx(channels[names[0]][key]["value"], rel=1e-9)


def test_normalization_is_by_white_minus_black(result):
    profile = darktable_profile(result)["profile"]
    red = _channels(result)["R"]
    span = result["inputs"]["white_level_dn"] - red["black_level_dn"]
    assert profile["a"][0] == pytest.approx(red["fit"]["a"] / span, rel=1e-12)
    assert profile["b"][0] == pytest.approx(red["fit"]["b"] / span ** 2, rel=1e-12)


def test_mono_gives_the_same_values_to_all_three_channels(result):
    mono = {**result, "channels": [{**result["channels"][0], "name": "mono"}]}
    profile = darktable_profile(mono)["profile"]
    assert len(set(profile["a"])) == 1 and len(set(profile["b"])) == 1


def _shape(node):
    """Keys and value types of a darktable document, one example per level."""
    maker = node["noiseprofiles"][0]
    model = maker["models"][0]
    profile = next(p for p in model["profiles"] if "skip" not in p)
    return {"top": {k: type(v) for k, v in node.items()}, "maker": {k: type(v) for k, v in maker.items()},
            "model": {k: type(v) for k, v in model.items()}, "profile": {k: type(v) for k, v in profile.items()},
            "coefficients": {(len(profile[k]), type(profile[k][0])) for k in ("a", "b")}}


@pytest.mark.shared_data
def test_exported_document_has_the_real_files_keys_and_types(result, real_document):
    exported = json.loads(darktable_json(darktable_document(darktable_profile(result))))
    assert _shape(exported) == _shape(real_document)
    assert list(exported["noiseprofiles"][0]["models"][0]) == list(real_document["noiseprofiles"][0]["models"][0])


@pytest.mark.shared_data
def test_layout_reproduces_the_real_file_line_for_line(real_document):
    written = darktable_json(real_document).splitlines()
    original = REAL_FILE.read_text(encoding="utf-8").splitlines()
    assert len(written) == len(original)
    for ours, theirs in zip(written, original):  # the same text on each line; only spacing and zeros may differ
        if ours.lstrip().startswith('{"'):
            assert json.loads(ours.rstrip(",")) == json.loads(theirs.rstrip(","))
        else:
            assert ours.strip() == theirs.strip()


@pytest.mark.shared_data
def test_merge_adds_then_replaces_and_leaves_the_input_alone(result, real_document):
    before = json.dumps(real_document)
    entry = darktable_profile(result)
    merged = merge_darktable(real_document, entry)
    assert json.dumps(real_document) == before
    again = merge_darktable(merged, entry)
    assert again == merged
    assert merged["noiseprofiles"][:-1] == real_document["noiseprofiles"]
    replace = darktable_profile(result, maker="canon", model="eos-1ds", iso=100)
    replaced = merge_darktable(real_document, replace)
    model = replaced["noiseprofiles"][0]["models"][0]
    assert len(model["profiles"]) == len(real_document["noiseprofiles"][0]["models"][0]["profiles"])
    assert next(p for p in model["profiles"] if p["iso"] == 100)["a"] == replace["profile"]["a"]
    assert [p["iso"] for p in model["profiles"]] == sorted(p["iso"] for p in model["profiles"])


def test_merge_refuses_a_document_of_another_shape(result):
    with pytest.raises(InputError):
        merge_darktable({"profiles": []}, darktable_profile(result))


def test_points_csv_has_every_bin_with_units_in_the_column_names(result):
    rows = list(csv.DictReader(io.StringIO(points_csv(result))))
    assert tuple(rows[0]) == POINT_COLUMNS
    assert len(rows) == sum(len(c["points"]) for c in result["channels"])
    first = result["channels"][0]["points"][0]
    assert float(rows[0]["signal_dn"]) == first["signal_dn"] and rows[0]["used"] == str(first["used"])
    for row in rows:
        assert float(row["noise_dn"]) ** 2 == pytest.approx(float(row["variance_dn2"]))
        assert float(row["snr"]) == pytest.approx(float(row["signal_dn"]) / float(row["noise_dn"]))


def test_summary_csv_has_a_row_per_scope_and_each_figure_with_its_stderr(result):
    rows = list(csv.DictReader(io.StringIO(summary_csv(result))))
    assert tuple(rows[0]) == summary_columns()
    assert [r["channel"] for r in rows] == ["all"] + [c["name"] for c in result["channels"]]
    for key in SUMMARY_KEYS:
        assert float(rows[0][key]) == result["summary"][key]["value"]
        assert float(rows[0][f"{key}_stderr"]) == result["summary"][key]["stderr"]


@pytest.fixture()
def result_file(result, tmp_path):
    path = tmp_path / "result.json"
    path.write_text(json.dumps(result))
    return path


@pytest.mark.shared_data
def test_cli_writes_each_format(result_file, tmp_path, real_document):
    runner = CliRunner()
    for flag, name in (("--darktable", "profile.json"), ("--csv", "points.csv"), ("--summary-csv", "summary.csv")):
        out = runner.invoke(command, [str(result_file), flag, "-o", str(tmp_path / name)])
        assert out.exit_code == 0, out.output
    assert json.loads((tmp_path / "profile.json").read_text())["version"] == 0
    copy = tmp_path / "noiseprofiles.json"
    copy.write_bytes(REAL_FILE.read_bytes())
    digest = hashlib.sha256(copy.read_bytes()).hexdigest()
    out = runner.invoke(command, [str(result_file), "--darktable", "--merge", str(copy), "-o", str(tmp_path / "m.json")])
    assert out.exit_code == 0, out.output
    assert hashlib.sha256(copy.read_bytes()).hexdigest() == digest
    assert len(json.loads((tmp_path / "m.json").read_text())["noiseprofiles"]) == len(real_document["noiseprofiles"]) + 1


@pytest.mark.parametrize("make_args", [
    lambda d, r: [str(d / "missing.json"), "--csv"],
    lambda d, r: [str(d / "wrong.json"), "--darktable"],
    lambda d, r: [str(r)],
    lambda d, r: [str(r), "--csv", "--merge", str(d / "wrong.json")],
    lambda d, r: [str(r), "--darktable", "--merge", str(d / "wrong.json")],
    lambda d, r: [str(r), "--darktable", "--merge", str(r), "-o", str(r)],
    lambda d, r: [str(r), "--csv", "-o", str(r)],
    lambda d, r: [str(d / "no-iso.json"), "--darktable"],
])
def test_cli_bad_input_is_one_line_and_exit_2(result, result_file, tmp_path, make_args):
    (tmp_path / "wrong.json").write_text('{"schema": "something/else"}')
    (tmp_path / "no-iso.json").write_text(json.dumps({**result, "inputs": {**result["inputs"], "iso": None}}))
    out = CliRunner().invoke(command, make_args(tmp_path, result_file))
    assert out.exit_code == 2, out.output
    assert out.output.startswith("ptc: error: ") and out.output.count("\n") == 1
    assert "Traceback" not in out.output
