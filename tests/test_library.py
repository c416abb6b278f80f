"""The master library: darks grouped into masters, the index rebuilt from headers, matching lights to masters."""

import json
import os

import numpy as np
import pytest
from astropy.io import fits
from click.testing import CliRunner
from test_darks import write_fits

from ptc.astro.frametypes import frame_kind
from ptc.astro.library import (
    INDEX_NAME,
    light_entry,
    master_name,
    open_library,
    plan_darks,
    read_master,
    save_index,
    select_masters,
)
from ptc.cli import main
from ptc.core.errors import InputError
from ptc.ingest import Overrides

SHAPE = (24, 32)
BLACK_DN = 500.0
RATE_DN_PER_S = 0.5  # mean dark signal
#: Per-pixel dark-current pattern (mean 1): the same sensor in every frame.
PATTERN = np.random.default_rng(7).gamma(4.0, 0.25, SHAPE)


def dark_set(folder, prefix, n=3, exposure=300.0, set_temp=-10.0, temp=None, gain=100, seed=0, **cards):
    """``n`` uint16 FITS darks: black + RATE·exposure·PATTERN + 3 DN noise, with the headers a cooled camera writes."""
    rng = np.random.default_rng(seed)
    temp = set_temp if temp is None else temp
    header = {"EXPTIME": exposure, "CCD-TEMP": temp, "GAIN": gain, "OFFSET": 50, "BLKLEVEL": BLACK_DN,
              "INSTRUME": "SimCam", "IMAGETYP": "Dark Frame", **({} if set_temp is None else {"SET-TEMP": set_temp}),
              **cards}
    paths = []
    for i in range(n):
        pixels = BLACK_DN + RATE_DN_PER_S * exposure * PATTERN + rng.normal(0, 3, SHAPE)
        paths.append(write_fits(folder / f"{prefix}{i}.fits", np.round(pixels).astype(np.uint16), **header))
    return paths


def light(folder, name, exposure=300.0, temp=-10.0, gain=100, value=2000, **cards):
    """A flat-valued light with the darks' headers."""
    return write_fits(folder / name, np.full(SHAPE, value, np.uint16), EXPTIME=exposure, **{"CCD-TEMP": temp},
                      GAIN=gain, OFFSET=50, BLKLEVEL=BLACK_DN, INSTRUME="SimCam", IMAGETYP="Light Frame", **cards)


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


@pytest.fixture
def library(tmp_path):
    """A library of four masters: 300 s and 60 s at −10 °C, 300 s at −20 °C, all gain 100."""
    raw = tmp_path / "raw"
    raw.mkdir()
    paths = (dark_set(raw, "a", 3) + dark_set(raw, "b", 4, exposure=60.0, seed=1)
             + dark_set(raw, "c", 5, set_temp=-20.0, seed=2))
    result = run("darkframe", *paths, "--library", tmp_path / "lib", "-q")
    assert result.exit_code == 0, result.output
    return tmp_path / "lib"


def test_mixed_darks_make_one_master_per_group(library):
    names = sorted(p.name for p in library.glob("*.fits"))
    assert names == ["dark_SimCam_32x24_mono_gain100_offset50_300s_-10C.fits",
                     "dark_SimCam_32x24_mono_gain100_offset50_300s_-20C.fits",
                     "dark_SimCam_32x24_mono_gain100_offset50_60s_-10C.fits"]
    counts = {}
    for name in names:
        with fits.open(library / name) as hdus:
            header = hdus[0].header
            counts[(header["EXPTIME"], header["SET-TEMP"])] = header["NCOMBINE"]
            expected = BLACK_DN + RATE_DN_PER_S * header["EXPTIME"] * PATTERN
            assert np.abs(hdus[0].data - expected).max() < 12  # 3 DN noise, ≥ 3 frames: far inside
    assert counts == {(300.0, -10.0): 3, (60.0, -10.0): 4, (300.0, -20.0): 5}
    index = json.loads((library / INDEX_NAME).read_text())
    assert sorted(index["files"]) == names and index["schema"] == "ptc.library/1"
    opened = open_library(library)
    assert opened.index_current and all(master_name(m) == m.file for m in opened.masters.values())


def test_one_group_still_works_with_o_and_mixed_darks_are_refused_there(tmp_path):
    paths = dark_set(tmp_path, "a", 3)
    assert run("darkframe", *paths, "-o", tmp_path / "m.fits", "-q").exit_code == 0
    mixed = run("darkframe", *paths, *dark_set(tmp_path, "b", 2, exposure=60.0), "-o", tmp_path / "m2.fits")
    assert mixed.exit_code == 2 and "mixed settings" in mixed.output and not (tmp_path / "m2.fits").exists()
    both = run("darkframe", *paths, "-o", tmp_path / "m3.fits", "--library", tmp_path / "lib")
    assert both.exit_code == 2 and "give either -o FILE" in both.stderr


def test_unregulated_temperatures_fall_into_2_degree_bins(tmp_path):
    paths = (dark_set(tmp_path, "a", 2, set_temp=None, temp=19.4) + dark_set(tmp_path, "b", 2, set_temp=None, temp=20.6)
             + dark_set(tmp_path, "c", 2, set_temp=None, temp=21.2))
    plans = plan_darks(open_library(tmp_path / "lib", missing_ok=True), paths, [], Overrides())
    assert [(p.entry.temperature_class_c, len(p.darks)) for p in plans] == [(20.0, 4), (22.0, 2)]


def test_set_point_group_spanning_too_much_is_refused_before_any_output(tmp_path):
    paths = dark_set(tmp_path, "a", 2) + dark_set(tmp_path, "b", 2, temp=-6.0)
    result = run("darkframe", *paths, "--library", tmp_path / "lib")
    assert result.exit_code == 2 and "one master per temperature" in result.output
    assert "-10C.fits" in result.output and not (tmp_path / "lib").exists()


def test_index_is_rebuilt_from_headers(library, tmp_path):
    before = open_library(library).masters
    (library / INDEX_NAME).unlink()
    rebuilt = open_library(library)
    assert not rebuilt.index_current and rebuilt.masters == before
    (library / INDEX_NAME).write_text("{not json")
    assert open_library(library).masters == before
    # a master made earlier with -o and copied in, a light and a text file: the master is indexed
    made = run("darkframe", *dark_set(tmp_path, "g", 3, gain=200), "-o", library / "old_master.fits", "-q")
    assert made.exit_code == 0
    light(library, "stray_light.fits")
    (library / "notes.txt").write_text("not FITS")
    stale = open_library(library)
    assert not stale.index_current and stale.masters["old_master.fits"].settings.gain == 200
    assert "Light Frame" in stale.skipped["stray_light.fits"] and "notes.txt" not in stale.skipped
    save_index(stale)
    assert open_library(library).index_current
    # a changed file is read again: its new header wins over the index
    with fits.open(library / "old_master.fits", mode="update") as hdus:
        hdus[0].header["EXPTIME"] = 30.0
    assert open_library(library).masters["old_master.fits"].exposure_s == 30.0
    listing = run("library", library)
    assert listing.exit_code == 0 and "old_master.fits" in listing.output
    assert "not indexed: stray_light.fits" in listing.output and listing.output.count("dark ") == 4


def test_frame_kinds_and_masters():
    assert [frame_kind(t) for t in ("Master Dark", "Bias Frame", "Offset", "Flat Field", "Dark Flat", "Light")] == \
        ["dark", "bias", "bias", "flat", None, None]


def test_a_single_dark_frame_is_not_a_master(tmp_path):
    with pytest.raises(InputError, match="not a master"):
        read_master(dark_set(tmp_path, "a", 1)[0])


def test_exact_match_is_light_minus_that_master(library, tmp_path):
    path = light(tmp_path, "l.fits", temp=-10.3)
    selection = select_masters(open_library(library), light_entry(path))
    assert selection.dark.exposure_s == 300 and selection.dark.set_temperature_c == -10
    assert selection.exposure_ratio == 1 and selection.warnings() == []
    result = run("calibrate", path, "--library", library, "-o", tmp_path / "out")
    assert result.exit_code == 0, result.output
    assert "exposure equal" in result.stdout and result.stderr == ""
    with fits.open(tmp_path / "out" / "l_cal.fits") as out, fits.open(library / selection.dark.file) as dark:
        np.testing.assert_allclose(out[0].data, 2000 - dark[0].data, rtol=1e-6)
        assert out[0].header["DARKSEL"] == "exposure equal" and out[0].header["DARKFILE"] == selection.dark.file


def test_nearest_exposure_is_scaled(library, tmp_path):
    path = light(tmp_path, "l.fits", exposure=120.0)  # |ln 2| to 60 s beats |ln 2.5| to 300 s
    result = run("calibrate", path, "--library", library, "-o", tmp_path / "out")
    assert result.exit_code == 0, result.output
    assert "nearest exposure 60 s, scaled x2" in result.stdout and "scaled by 2" in result.stderr
    dark_file = library / "dark_SimCam_32x24_mono_gain100_offset50_60s_-10C.fits"
    with fits.open(tmp_path / "out" / "l_cal.fits") as out, fits.open(dark_file) as dark:
        np.testing.assert_allclose(out[0].data, 2000 - (BLACK_DN + 2 * (dark[0].data - BLACK_DN)), rtol=1e-5)
        assert out[0].header["DARKSCAL"] == 2 and out[0].header["DARKSEL"].startswith("nearest exposure 60 s")


def test_temperature_nearest_and_warned_beyond_the_tolerance(library, tmp_path):
    cold = light(tmp_path, "cold.fits", exposure=60.0, temp=-19.5)  # the 300 s −20 °C dark beats the 60 s −10 °C one
    selection = select_masters(open_library(library), light_entry(cold))
    assert selection.dark.set_temperature_c == -20 and selection.exposure_ratio == pytest.approx(0.2)
    off = light(tmp_path, "off.fits", temp=-13.0)  # 3 °C from −10, 7 °C from −20
    result = run("calibrate", off, "--library", library, "-o", tmp_path / "out")
    assert result.exit_code == 0, result.output
    assert result.stderr == (f"ptc: warning: {off}: 3.0 °C colder than the master dark "
                             "dark_SimCam_32x24_mono_gain100_offset50_300s_-10C.fits (-13 vs -10 °C), more than the "
                             "1 °C tolerance\n")
    quiet = run("calibrate", off, "--library", library, "-o", tmp_path / "out2", "--temperature-tolerance", "5")
    assert quiet.exit_code == 0 and "tolerance" not in quiet.stderr


def test_no_match_is_one_line_exit_2_and_nothing_written(library, tmp_path):
    good = light(tmp_path, "good.fits")
    other_gain = light(tmp_path, "g200.fits", gain=200)
    result = run("calibrate", good, other_gain, "--library", library, "-o", tmp_path / "out")
    assert result.exit_code == 2
    assert result.stderr.strip().count("\n") == 0 and "Traceback" not in result.output
    assert "g200.fits" in result.stderr and "ISO/gain/offset is gain 200 offset 50" in result.stderr
    assert not (tmp_path / "out").exists()
    small = write_fits(tmp_path / "small.fits", np.zeros((8, 8), np.uint16), EXPTIME=300.0, INSTRUME="SimCam")
    result = run("calibrate", small, "--library", library, "-o", tmp_path / "out")
    assert result.exit_code == 2 and "size and CFA is 8×8 mono" in result.stderr
    empty = tmp_path / "empty"
    empty.mkdir()
    result = run("calibrate", good, "--library", empty, "-o", tmp_path / "out")
    assert result.exit_code == 2 and "the library has none" in result.stderr


def test_existing_key_is_replaced_only_with_force(library, tmp_path):
    paths = dark_set(tmp_path, "n", 6, seed=9)
    target = library / "dark_SimCam_32x24_mono_gain100_offset50_300s_-10C.fits"
    stamp = target.stat().st_mtime_ns
    refused = run("darkframe", *paths, "--library", library)
    assert refused.exit_code == 2 and "is already the library's dark SimCam" in refused.stderr and "--force" in refused.stderr
    assert target.stat().st_mtime_ns == stamp
    # the same key under another name (copied in): --force replaces it and removes the old file
    os.rename(target, library / "copied.fits")
    forced = run("darkframe", *paths, "--library", library, "--force", "-q")
    assert forced.exit_code == 0, forced.output
    assert not (library / "copied.fits").exists() and fits.getheader(target)["NCOMBINE"] == 6
    assert len(open_library(library).masters) == 3


def test_a_failing_group_leaves_the_earlier_masters_whole_and_indexed(tmp_path):
    good = dark_set(tmp_path, "a", 3)
    bad = dark_set(tmp_path, "b", 3, exposure=60.0)
    with fits.open(bad[1], mode="update") as hdus:  # float data among uint16: found only when combining
        hdus[0].data = hdus[0].data.astype(np.float32)
    result = run("darkframe", *good, *bad, "--library", tmp_path / "lib", "-q")
    assert result.exit_code == 2 and "b1.fits" in result.stderr
    files = sorted(os.listdir(tmp_path / "lib"))
    assert files == ["dark_SimCam_32x24_mono_gain100_offset50_300s_-10C.fits", INDEX_NAME]  # no temp file left
    assert list(open_library(tmp_path / "lib").masters) == files[:1]


def test_library_bias_and_flat_are_used_and_a_bias_subtracted_dark_needs_one(tmp_path):
    biases = [write_fits(tmp_path / f"z{i}.fits", np.full(SHAPE, 500, np.uint16), EXPTIME=0.001, GAIN=100, OFFSET=50,
                         INSTRUME="SimCam", BLKLEVEL=BLACK_DN) for i in range(3)]
    result = run("darkframe", *dark_set(tmp_path, "a", 3), "--bias", *biases, "--library", tmp_path / "lib", "-q")
    assert result.exit_code == 0, result.output
    path = light(tmp_path, "l.fits", FILTER="L", **{"DATE-OBS": "2024-01-05T22:00:00"})
    missing = run("calibrate", path, "--library", tmp_path / "lib", "-o", tmp_path / "out")
    assert missing.exit_code == 2 and "bias-subtracted (no master bias to add back) is no" in missing.stderr
    write_fits(tmp_path / "lib" / "bias.fits", np.full(SHAPE, 500, np.float32), IMAGETYP="Master Bias", NCOMBINE=3,
               GAIN=100, OFFSET=50, INSTRUME="SimCam", BLKLEVEL=BLACK_DN)
    flat = np.full(SHAPE, 10500, np.float32)
    flat[:, :16] = 20500  # left half twice as bright: divided by 2 there after normalisation
    for name, date in (("flat_old.fits", "2023-06-01T21:00:00"), ("flat_new.fits", "2024-01-05T20:00:00")):
        write_fits(tmp_path / "lib" / name, flat, IMAGETYP="Master Flat", NCOMBINE=20, FILTER="L",
                   INSTRUME="SimCam", BLKLEVEL=BLACK_DN, **{"DATE-OBS": date})
    result = run("calibrate", path, "--library", tmp_path / "lib", "-o", tmp_path / "out")
    assert result.exit_code == 0, result.output
    assert "bias bias.fits; flat flat_new.fits" in result.stdout
    with fits.open(tmp_path / "out" / "l_cal.fits") as out:
        header, data = out[0].header, out[0].data
        assert header["PTCCAL"] == "BIAS,DARK,FLAT" and header["FLATFILE"] == "flat_new.fits"
    dark = fits.getdata(tmp_path / "lib" / "dark_SimCam_32x24_mono_gain100_offset50_300s_-10C_biassub.fits")
    level = np.median(np.concatenate([flat[:, :16].ravel(), flat[:, 16:].ravel()]) - BLACK_DN)
    np.testing.assert_allclose(data, (2000 - 500 - dark) / ((flat - BLACK_DN) / level), rtol=1e-5)
    other_filter = light(tmp_path, "ha.fits", FILTER="Ha")
    result = run("calibrate", other_filter, "--library", tmp_path / "lib", "-o", tmp_path / "out")
    assert result.exit_code == 0 and "no matching master flat" in result.stdout


def test_biases_are_paired_with_the_darks_of_their_settings(tmp_path):
    biases = [write_fits(tmp_path / f"z{i}.fits", np.full(SHAPE, 500, np.uint16), GAIN=200, OFFSET=50,
                         INSTRUME="SimCam", BLKLEVEL=BLACK_DN) for i in range(3)]
    result = run("darkframe", *dark_set(tmp_path, "a", 3), "--bias", *biases, "--library", tmp_path / "lib")
    assert result.exit_code == 2 and "no bias frames with its settings (SimCam 32×24 mono gain 100" in result.stderr


def test_a_master_or_a_repeated_file_among_the_darks_is_refused_before_any_output(library, tmp_path):
    darks = dark_set(tmp_path, "a", 3, exposure=30.0) + dark_set(tmp_path, "b", 3, exposure=10.0)
    master = str(next(library.glob("*300s_-10C.fits")))
    for extra in (master, darks[0]):
        result = run("darkframe", *darks, extra, "--library", tmp_path / "new")
        assert result.exit_code == 2 and not (tmp_path / "new").exists()
        assert ("already a ptc calibration product" if extra == master else "given twice") in result.stderr


def test_a_failed_index_write_leaves_the_old_index_and_no_partial_file(library, monkeypatch):
    before = (library / INDEX_NAME).read_bytes()
    next(library.glob("*_60s_*.fits")).unlink()
    changed = open_library(library)
    assert not changed.index_current and len(changed.masters) == 2

    def interrupted(*args):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", interrupted)
    with pytest.raises(KeyboardInterrupt):
        save_index(changed)
    assert (library / INDEX_NAME).read_bytes() == before
    assert sorted(p.name for p in library.iterdir() if p.name.startswith(".")) == []
