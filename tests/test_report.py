"""Report: every figure renders from a simulated run, the HTML page carries the numbers and images, the CLI
writes a folder, refuses to clobber one and turns bad input into one line with exit code 2."""

import base64
import copy
import html
import io
import json

import numpy as np
import pytest
from click.testing import CliRunner
from matplotlib.figure import Figure
from PIL import Image

from ptc.characterize.burst import characterize_frames
from ptc.cli.report import command
from ptc.core.printable import whole
from ptc.core.quantities import QUANTITIES, SUMMARY_KEYS
from ptc.core.results import Estimate
from ptc.report import plots
from ptc.report.html import BUDGET_STEM, INDEX, render_html, write_report
from ptc.report.text import format_value
from ptc.simulate import load_profile, simulate_burst
from ptc.simulate.profiles import resized

FIGURE_FILES = {f"{stem}.png" for stem in plots.PLOTS} | {f"{BUDGET_STEM}.png"}


def _simulated(profile_name: str, width: int = 192, height: int = 144) -> dict:
    frames, _ = simulate_burst(resized(load_profile(profile_name), width, height), "ramp", n_frames=4, seed=3)
    return characterize_frames(frames).to_dict()


@pytest.fixture(scope="module")
def result() -> dict:
    return _simulated("phone-base")


@pytest.fixture(scope="module")
def report(result, tmp_path_factory):
    folder = tmp_path_factory.mktemp("report")
    return write_report(result, folder)


def _pixels(data: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


def _expected_shape(stem: str) -> tuple[int, int, int]:
    width_in, height_in = plots.TALL_FIGURE_SIZE_IN if stem == "variance-vs-mean" else plots.FIGURE_SIZE_IN
    return round(height_in * plots.DPI), round(width_in * plots.DPI), 3


def _colours(pixels: np.ndarray) -> np.ndarray:
    """The distinct RGB colours of an image, one row each."""
    packed = np.unique(pixels.reshape(-1, 3).astype(np.int32) @ np.array([65536, 256, 1], dtype=np.int32))
    return np.stack([packed >> 16, (packed >> 8) & 255, packed & 255], axis=1)


def _nearest_colour_distance(pixels: np.ndarray, hex_colour: str) -> float:
    target = np.array([int(hex_colour[i:i + 2], 16) for i in (1, 3, 5)], dtype=float)
    return float(np.min(np.linalg.norm(_colours(pixels) - target, axis=1)))


@pytest.mark.parametrize("stem", sorted(plots.PLOTS))
def test_each_figure_function_returns_a_titled_figure_with_labelled_axes(result, stem):
    fig = plots.PLOTS[stem](result)
    assert isinstance(fig, Figure)
    first = fig.axes[0]
    assert result["inputs"]["camera"] in first.get_title()
    assert all(name in first.get_title() for name in ("B", "Gb", "Gr", "R"))
    labels = [ax.get_xlabel() + ax.get_ylabel() for ax in fig.axes]
    assert all("(" in label for label in labels if label)


@pytest.mark.parametrize("stem", sorted(plots.PLOTS))
def test_each_png_exists_has_the_figure_size_is_not_blank_and_shows_every_channel_colour(report, stem):
    pixels = _pixels((report.parent / f"{stem}.png").read_bytes())
    assert pixels.shape == _expected_shape(stem)
    assert pixels.std() > 0
    assert len(_colours(pixels)) > 50
    for name in ("R", "Gr", "Gb", "B"):
        assert _nearest_colour_distance(pixels, plots.channel_colour(name)) < 12, name


@pytest.mark.parametrize("fmt", plots.FORMATS)
def test_the_same_result_gives_the_same_bytes(result, report, fmt):
    first = plots.figure_bytes(plots.ptc_figure(result), fmt)
    assert first == plots.figure_bytes(plots.ptc_figure(result), fmt)
    if fmt == "png":
        assert first == (report.parent / "photon-transfer.png").read_bytes()
    else:
        assert first.lstrip().startswith(b"<?xml") and b"<svg" in first


def test_unknown_format_is_refused(result):
    with pytest.raises(ValueError, match="jpeg"):
        plots.render_plots(result, "jpeg")


def test_mono_channel_is_drawn_in_black():
    mono = _simulated("astro-cooled", 128, 96)
    assert [c["name"] for c in mono["channels"]] == ["mono"]
    pixels = _pixels(plots.figure_bytes(plots.ptc_figure(mono)))
    assert _nearest_colour_distance(pixels, plots.channel_colour("mono")) < 12
    assert plots.channel_colour("mono") == "#000000"


def test_figures_survive_uncomputable_summary_values_and_odd_camera_names(result):
    broken = copy.deepcopy(result)
    for key in ("full_well_e", "noise_floor_e", "dynamic_range_stops", "snr_18pct_db"):
        broken["summary"][key]["value"] = None
    broken["inputs"]["camera"] = "Cam $x^2$ <b>&"
    broken["channels"][0]["gain_e_per_dn"]["value"] = None
    for data in plots.render_plots(broken).values():
        assert _pixels(data).std() > 0
    page = render_html(broken, {})
    assert "Cam $x^2$ &lt;b&gt;&amp;" in page and "<b>&" not in page
    assert "n/a" in page


def test_html_holds_the_summary_channels_stages_inputs_and_the_embedded_images(result, report):
    page = report.read_text(encoding="utf-8")
    assert report.name == INDEX
    for key in SUMMARY_KEYS:
        q = QUANTITIES[key]
        assert format_value(Estimate.from_dict(result["summary"][key]), q.digits) in page
        assert html.escape(q.description) in page
    for channel in result["channels"]:
        swatch = f'<span class="swatch" style="background:{plots.channel_colour(channel["name"])}"></span>'
        assert f'<th class="num">{swatch}{channel["name"]}</th>' in page
        assert format_value(Estimate.from_dict(channel["gain_e_per_dn"]), 4) in page
    for skipped in result["stages"]["skipped"]:
        assert skipped["reason"] in page
    assert f"{result['inputs']['width']} × {result['inputs']['height']} px" in page
    assert "binning.n_bins" in page
    for name in FIGURE_FILES:
        embedded = base64.b64encode((report.parent / name).read_bytes()).decode("ascii")
        assert f'src="data:image/png;base64,{embedded}"' in page
    assert "src=\"http" not in page and "<script" not in page  # self-contained, nothing to fetch


def _run(*args):
    return CliRunner().invoke(command, [str(a) for a in args])


@pytest.fixture
def result_file(result, tmp_path):
    path = tmp_path / "result.json"
    path.write_text(json.dumps(result), encoding="utf-8")
    return path


@pytest.mark.slow
def test_cli_writes_the_report_then_refuses_the_non_empty_folder_unless_forced(result_file, tmp_path):
    out = tmp_path / "new" / "report"
    run = _run(result_file, "-o", out)
    assert run.exit_code == 0, run.output
    assert run.stdout.strip() == str(out / INDEX)
    assert {p.name for p in out.iterdir()} == FIGURE_FILES | {INDEX}
    (out / "notes.txt").write_text("mine")
    (out / INDEX).unlink()
    refused = _run(result_file, "-o", out)
    assert refused.exit_code == 2
    assert refused.stderr.count("\n") == 1 and "not empty" in refused.stderr and "--force" in refused.stderr
    assert INDEX not in {p.name for p in out.iterdir()}
    forced = _run(result_file, "-o", out, "--force")
    assert forced.exit_code == 0, forced.output
    assert {p.name for p in out.iterdir()} == FIGURE_FILES | {INDEX, "notes.txt"}
    assert (out / "notes.txt").read_text() == "mine"


@pytest.mark.slow
def test_cli_svg_format_writes_svg_files_and_embeds_them(result_file, tmp_path):
    run = _run(result_file, "-o", tmp_path / "svg", "--format", "svg")
    assert run.exit_code == 0, run.output
    assert {p.name for p in (tmp_path / "svg").iterdir()} == {f"{stem}.svg" for stem in [*plots.PLOTS, BUDGET_STEM]} | {INDEX}
    assert (tmp_path / "svg" / INDEX).read_text(encoding="utf-8").count("data:image/svg+xml;base64,") == 4


@pytest.mark.parametrize("content, message", [
    (None, "cannot read"),
    ("{not json", "not JSON"),
    ('{"schema": "other/1"}', "not a ptc.fit/1 result"),
    ('{"schema": "ptc.fit/1", "summary": {}}', "incomplete ptc.fit/1 result (missing channels, inputs"),
    ('{"schema": "ptc.fit/1", "summary": {}, "channels": [{"name": "R"}], "inputs": {}, "parameters": {}, '
     '"stages": {}}', "missing channels[0].fit"),
])
def test_cli_bad_input_is_one_line_and_exit_code_2(tmp_path, content, message):
    path = tmp_path / "in.json"
    if content is not None:
        path.write_text(content, encoding="utf-8")
    run = _run(path, "-o", tmp_path / "out")
    assert run.exit_code == 2
    assert run.stderr.startswith(f"ptc: error: {path}: ") and run.stderr.count("\n") == 1
    assert message in run.stderr
    assert not (tmp_path / "out").exists()


def test_cli_refuses_a_file_as_the_output_folder(result_file, tmp_path):
    run = _run(result_file, "-o", result_file)
    assert run.exit_code == 2 and "is a file" in run.stderr


def test_fit_range_has_no_negative_zero():
    """A bin just below black (−0.3 DN) printed as "-0…14858" in the channel table."""
    assert [whole(v) for v in (-0.3, -0.0, 0.4, 14858.2, -3.6)] == ["0", "0", "0", "14858", "-4"]
