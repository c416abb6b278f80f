"""EMVA 1288 descriptors: parsing, exposure-unit inference, errors, and ptc on the reference data set 001."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest
from shared import SHARED_DATA

from ptc.characterize.series import characterize_series
from ptc.core.errors import InputError
from ptc.core.quantities import PRNU_SPLIT_KEYS
from ptc.ingest.emva import infer_exposure_unit, is_emva_descriptor, read_descriptor, step_frames
from ptc.simulate import load_profile, simulate_burst

REFERENCE_SET = SHARED_DATA / "emva1288-ref001-ccd12" / "EMVA1288_Data.txt"


def _write_png(path: Path, pixels: np.ndarray) -> None:
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(pixels.shape[1], pixels.shape[0], 1, oiio.UINT16))
    out.write_image(pixels.astype(np.uint16)[:, :, None])  # OIIO 3.2 scrambles a 2-D array: give it H×W×1
    out.close()


def _descriptor(folder: Path, body: str, images=("a.png", "b.png"), size=(8, 6)) -> Path:
    (folder / "img").mkdir(exist_ok=True)
    for name in images:
        _write_png(folder / "img" / name, np.full(size[::-1], 7, np.uint16))
    path = folder / "EMVA1288_Data.txt"
    path.write_text(body)
    return path


def test_backslash_paths_comments_and_version_are_read(tmp_path):
    path = _descriptor(tmp_path, "# comment\nv 3.0\nn 12 8 6\nb 40000.0 120.0\ni img\\a.png\ni img\\b.png\n"
                                 "d 40000.0\ni img\\c.png\ni img/d.png\n", images=("a.png", "b.png", "c.png", "d.png"))
    data = read_descriptor(path)
    assert (data.version, data.bits, data.width, data.height, data.white_dn) == ("3.0", 12, 8, 6, 4095.0)
    assert [s.kind for s in data.steps] == ["bright", "dark"]
    assert data.steps[0].paths == (str(tmp_path / "img" / "a.png"), str(tmp_path / "img" / "b.png"))
    assert data.steps[0].exposure_s == pytest.approx(40e-6) and data.steps[1].photons == 0.0
    assert is_emva_descriptor(path)
    assert [f.shape for f in step_frames(data, data.steps[0])] == [(6, 8), (6, 8)]


def test_exposure_unit_is_inferred_by_plausibility_or_given():
    assert infer_exposure_unit([40000.0, 14020000.0])[0] == "ns"
    unit, reason = infer_exposure_unit([20.0, 5000.0])  # as ns: 20 ns … 5 µs, too short
    assert unit == "us" and "implausibly short" in reason


def test_user_exposure_unit_overrides_the_inference(tmp_path):
    path = _descriptor(tmp_path, "n 12 8 6\nb 1000 10\ni img\\a.png\ni img\\b.png\n")
    data = read_descriptor(path, exposure_unit="us")
    assert data.exposure_unit == "us" and data.steps[0].exposure_s == pytest.approx(1e-3)


@pytest.mark.parametrize("body, message", [
    ("n 12 8 6\nb 1000 10\ni img\\missing.png\n", "line 3: image 'img\\\\missing.png' not found"),
    ("n 12 8 6\nb 1000\ni img\\a.png\n", "line 2: expected 'b exposure photons'"),
    ("b 1000 10\ni img\\a.png\n", "line 1: step before"),
    ("n 12 8 6\nd 1000\ni img\\a.png\n", "no bright"),
    ("n 12 8 6\nb 1000 10\nd 1000\ni img\\a.png\n", "line 2: bright step without 'i' image lines"),
    ("n 12 8 6\nx what\n", "line 2: cannot parse"),
    ("# only a comment\n", "no 'n bits width height' line"),
])
def test_malformed_descriptors_name_the_file_and_line(tmp_path, body, message):
    path = _descriptor(tmp_path, body)
    with pytest.raises(InputError, match=message.replace("(", r"\(")) as err:
        read_descriptor(path)
    assert err.value.path == str(path)


def test_image_of_another_size_than_the_descriptor_is_refused(tmp_path):
    path = _descriptor(tmp_path, "n 12 9 6\nb 1000 10\ni img\\a.png\ni img\\b.png\n")
    data = read_descriptor(path)
    with pytest.raises(InputError, match="8×6, the descriptor says 9×6"):
        list(step_frames(data, data.steps[0]))


def test_other_files_are_not_descriptors(tmp_path):
    (tmp_path / "notes.txt").write_text("n is a letter\n")
    _write_png(tmp_path / "x.png", np.zeros((4, 4), np.uint16))
    assert not is_emva_descriptor(tmp_path / "notes.txt")
    assert not is_emva_descriptor(tmp_path / "x.png")
    assert not is_emva_descriptor(tmp_path / "absent.txt")


def test_a_simulated_series_on_disk_runs_end_to_end(tmp_path):
    profile = replace(load_profile("astro-cooled"), width=32, height=32, bits=12, white_level_dn=4095,
                      black_level_dn=((64,),), gain_e_per_dn=2.0, full_well_e=20000.0, hot_pixel_fraction=0.0)
    lines, start = ["n 12 32 32"], 0
    for level in (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8, 0.95, 1.1, None):
        scene = {"scene": "flat", "level": level} if level else {"scene": "dark"}
        burst, truth = simulate_burst(profile, n_frames=start + 2, seed=3, **scene)
        lines.append(f"b 1000000 {level * truth.saturation_capacity_e}" if level else "d 1000000")
        for i in (start, start + 1):
            _write_png(tmp_path / f"f{i}.png", burst[i].pixels)
            lines.append(f"i f{i}.png")
        start += 2
    (tmp_path / "EMVA1288_Data.txt").write_text("\n".join(lines) + "\n")
    result = characterize_series(read_descriptor(tmp_path / "EMVA1288_Data.txt")).to_dict()
    assert result["schema"] == "ptc.fit/1" and result["inputs"]["descriptor"]["exposure_unit"] == "ns"
    assert result["summary"]["gain_e_per_dn"]["value"] == pytest.approx(2.0, rel=0.1)
    assert "nonuniformity" in result["stages"]["ran"]


@pytest.mark.shared_data
def test_reference_set_001_matches_its_sanity_range():
    data = read_descriptor(REFERENCE_SET)
    assert (data.bits, data.width, data.height, len(data.steps), data.exposure_unit) == (12, 640, 480, 102, "ns")
    s = characterize_series(data).summary
    assert 3.4 < s["gain_e_per_dn"].value < 3.7
    assert 3.0 < s["dark_noise_dn"].value < 3.2
    assert 3800 < s["saturation_capacity_e"].value / s["gain_e_per_dn"].value < 4100
    assert 0 < s["prnu_percent"].value < 1 and 0 < s["dsnu_e"].value < 1
    # the Release 4 parts add up to the total, far inside the total's error
    prnu = s["prnu_percent"]
    assert abs(sum(s[k].value ** 2 for k in PRNU_SPLIT_KEYS) - prnu.value ** 2) <= 2 * prnu.value * prnu.stderr
