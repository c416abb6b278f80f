"""Master darks: rejection against references and the noiseless truth, defects, streaming, the FITS product."""

from dataclasses import replace

import numpy as np
import pytest
from astropy.io import fits
from click.testing import CliRunner

from ptc.astro.combine import CombineParameters, combine_stack
from ptc.astro.masters import BandStack, FitsRows, band_rows, build_master, combine_bands, stack_files
from ptc.core.errors import InputError
from ptc.core.frame import bayer_layout
from ptc.estimate.defects import DefectParameters, find_defects, threshold_k
from ptc.ingest import Overrides, read_info
from ptc.ingest.fits_rows import row_layout
from ptc.simulate import load_profile, simulate_burst
from ptc.simulate.capture import dark_electrons, sensor_pattern
from ptc.simulate.profiles import resized

COSMIC_DN = 5000.0


def siril_sigma_clip(values, k=3.0, min_kept=4):
    """Reference: Siril's median-centred, ddof=1, iterated clip (farthest values go first at the limit)."""
    keep = np.sort(values)
    while len(keep) > min_kept:
        m, s = np.median(keep), np.std(keep, ddof=1)
        ok = (m - keep <= k * s) & (keep - m <= k * s)
        new = keep[ok]
        if len(new) < min_kept:
            rejected = keep[~ok]
            new = np.sort(np.concatenate([new, rejected[np.argsort(np.abs(rejected - m))[:min_kept - len(new)]]]))
        if len(new) == len(keep):
            break
        keep = new
    return keep.mean(), len(values) - len(keep)


def one_pass_mean_clip(stack, k=3.0):
    """The naive clip: one pass, centred on the mean, scale the sample std; mean of the rest."""
    mean, std = stack.mean(axis=0), stack.std(axis=0, ddof=1)
    keep = np.abs(stack - mean) <= k * std
    return (stack * keep).sum(axis=0) / keep.sum(axis=0)


@pytest.mark.parametrize("n", [5, 10, 30])
def test_sigma_clip_matches_the_reference(n):
    rng = np.random.default_rng(n)
    stack = rng.normal(100, 3, (n, 400)).astype(np.float32)
    stack[rng.integers(0, n, 150), np.arange(150)] += rng.uniform(5, 3000, 150).astype(np.float32)
    stack[rng.integers(0, n, 50), np.arange(150, 200)] -= 40
    value, rejected = combine_stack(stack, CombineParameters(method="sigma-clip"))
    reference = np.array([siril_sigma_clip(stack[:, i].astype(np.float64)) for i in range(stack.shape[1])])
    np.testing.assert_allclose(value, reference[:, 0], atol=1e-4)
    np.testing.assert_array_equal(rejected, reference[:, 1])


def test_mean_and_median_are_numpy_s():
    stack = np.random.default_rng(0).integers(0, 1000, (7, 30, 20)).astype(np.uint16)
    np.testing.assert_allclose(combine_stack(stack, CombineParameters(method="mean"))[0], stack.mean(axis=0), rtol=1e-6)
    np.testing.assert_array_equal(combine_stack(stack, CombineParameters(method="median"))[0],
                                  np.median(stack, axis=0).astype(np.float32))


def test_nan_values_are_skipped():
    stack = np.full((6, 1, 3), 10.0, np.float32)
    stack[0, 0, 0] = np.nan
    stack[:, 0, 2] = np.nan
    value, rejected = combine_stack(stack)
    assert value[0, 0] == 10 and value[0, 1] == 10 and np.isnan(value[0, 2]) and rejected.max() == 0


def _dark_stack(n, seed=1, shape=(96, 128), cosmics=40):
    """Simulated uint16 darks of the astro profile with cosmic rays, and their noiseless truth (DN)."""
    profile = resized(load_profile("astro-cooled"), shape[1], shape[0])
    frames, _ = simulate_burst(profile, "dark", n_frames=n, seed=seed)
    stack = np.stack([f.pixels for f in frames]).astype(np.float32)
    truth = dark_electrons(profile, sensor_pattern(profile, seed)) / profile.gain_e_per_dn + 500.0
    rng = np.random.default_rng(seed + 100)
    hits = rng.choice(stack[0].size, cosmics, replace=False)
    rows, cols = np.unravel_index(hits, stack[0].shape)
    stack[rng.integers(0, n, cosmics), rows, cols] += COSMIC_DN
    sigma_dn = np.sqrt((profile.read_noise_e / profile.gain_e_per_dn) ** 2 + 1 / 12)
    normal = np.ones(stack[0].shape, bool)
    normal[tuple(sensor_pattern(profile, seed).hot_pixels.T)] = False
    return stack, truth, sigma_dn, (rows, cols), normal


@pytest.mark.parametrize("n, efficiency", [(5, 1.25), (10, 1.15), (30, 1.10)])
def test_winsorized_master_is_within_the_noise_of_the_truth(n, efficiency):
    stack, truth, sigma_dn, cosmic, normal = _dark_stack(n)
    master, rejected = combine_stack(stack)
    error = (master - truth)[normal]
    expected = sigma_dn / np.sqrt(n)
    assert abs(error.mean()) < 4 * expected / np.sqrt(error.size) + 0.05  # unbiased (rounding ≤ 0.05 DN)
    assert error.std() < efficiency * expected
    assert np.abs(master[cosmic] - truth[cosmic]).max() < 6 * sigma_dn  # no cosmic ray survives
    assert (rejected[cosmic] >= 1).all()


def test_one_pass_mean_clip_fails_at_five_frames():
    stack, truth, sigma_dn, cosmic, _ = _dark_stack(5)
    naive = one_pass_mean_clip(stack)
    # its largest possible z-score is (N − 1)/√N = 1.79 < 3: every cosmic ray survives, diluted by 5
    assert np.all(naive[cosmic] - truth[cosmic] > COSMIC_DN / 5 - 10 * sigma_dn)


def test_hot_pixels_found_with_the_false_alarm_threshold():
    # no DSNU: its gamma tail makes real warm pixels (several DN) that are not the profile's hot pixels
    profile = replace(resized(load_profile("astro-cooled"), 1000, 1000), hot_pixel_fraction=5e-4, dsnu_fraction=0.0)
    frames, truth = simulate_burst(profile, "dark", n_frames=5, seed=7)
    master, _ = combine_stack(np.stack([f.pixels for f in frames]))
    defects = find_defects(master, frames[0].info, DefectParameters(false_alarm=1.0))
    found = set(zip(*np.nonzero(defects.mask == 1)))
    true = set(map(tuple, truth.hot_pixel_positions))
    assert len(true) == 500
    assert len(found & true) / len(true) >= 0.99 and len(found & true) / len(found) >= 0.99


def test_false_alarm_threshold_values():
    assert threshold_k(24_000_000, 1.0) == pytest.approx(5.36, abs=0.01)
    noise = np.random.default_rng(3).normal(0, 1, (1000, 1000)).astype(np.float32)
    layout, names = bayer_layout("RGGB")
    from ptc.core.frame import FrameInfo

    info = FrameInfo("x", "sim", 1000, 1000, "RGGB", layout, names, ((0.0, 0.0), (0.0, 0.0)), 65535.0)
    noise[0::2, 0::2] += 50  # a channel offset is not a defect
    defects = find_defects(noise, info, DefectParameters(false_alarm=1.0))
    assert defects.hot_count + defects.dead_count <= 8  # Poisson(2): P(> 8) < 1e-4
    assert find_defects(noise, info, DefectParameters(false_alarm=10_000)).hot_count > 5000


def test_band_stack_in_memory_and_on_disk_agree():
    stack = np.random.default_rng(0).normal(500, 3, (7, 50, 40)).astype(np.uint16)
    results = []
    for budget in (10 ** 9, 0):
        bands = BandStack(7, (50, 40), np.uint16, band_rows(7, 40, 2, 3000), budget)
        for i in range(7):
            bands.put(i, stack[i])
        assert (bands.memory is None) == (budget == 0)
        results.append(combine_bands(bands, CombineParameters()))
        bands.close()
    np.testing.assert_array_equal(results[0][0], results[1][0])
    np.testing.assert_array_equal(results[0][0], combine_stack(stack)[0])


def write_fits(path, pixels, **cards):
    hdu = fits.PrimaryHDU(pixels)
    for key, value in cards.items():
        hdu.header[key] = value
    hdu.writeto(path)
    return str(path)


def fits_darks(folder, n=5, exposure=120.0, temperature=-10.0, prefix="d", seed=1):
    profile = resized(load_profile("astro-cooled"), 64, 48)
    frames, _ = simulate_burst(profile, "dark", n_frames=n, seed=seed)
    return [write_fits(folder / f"{prefix}{i}.fits", f.pixels, EXPOSURE=exposure, CCD_TEMP=temperature,
                       GAIN=100, OFFSET=50, BLKLEVEL=500, **{"SET-TEMP": -10.0})
            for i, f in enumerate(frames)]


@pytest.mark.parametrize("method", ["winsorized", "sigma-clip", "median"])
def test_fits_rows_are_read_from_the_files_and_give_the_stack_result(tmp_path, monkeypatch, method):
    paths = fits_darks(tmp_path, 7)
    stack = np.stack([fits.getdata(p) for p in paths])
    import ptc.ingest.burst

    monkeypatch.setattr(ptc.ingest.burst, "read_burst", None)  # FITS frames must never be decoded whole
    progress = []
    params = CombineParameters(method=method)
    infos = [read_info(p) for p in paths]
    combined, rejected = stack_files(paths, infos, Overrides(), params, 2, 0, None, progress.append)
    expected = combine_stack(stack, params)
    np.testing.assert_array_equal(combined, expected[0])
    np.testing.assert_array_equal(rejected, expected[1])
    assert sum(progress) == pytest.approx(7)
    bands = FitsRows([row_layout(p) for p in paths], rows_per_band=10)  # 5 bands, the last of 8 rows
    banded = combine_bands(bands, params, threads=2)
    np.testing.assert_array_equal(banded[0], expected[0])
    np.testing.assert_array_equal(banded[1], expected[1])


def test_fits_frames_of_another_type_are_named(tmp_path):
    paths = fits_darks(tmp_path, 3)
    odd = write_fits(tmp_path / "odd.fits", fits.getdata(paths[0]).astype(np.int32), EXPOSURE=120.0, CCD_TEMP=-10.0,
                     GAIN=100, BLKLEVEL=500)
    with pytest.raises(InputError, match=r"odd\.fits: is \(48, 64\) int32, the first frame \(48, 64\) uint16"):
        build_master(paths + [odd], Overrides())


def test_mixed_exposures_and_temperatures_are_refused(tmp_path):
    paths = fits_darks(tmp_path, 3) + fits_darks(tmp_path, 2, exposure=60.0, prefix="e")
    with pytest.raises(InputError, match="mixed settings"):
        build_master(paths, Overrides())
    paths = fits_darks(tmp_path, 2, prefix="f") + fits_darks(tmp_path, 2, temperature=-5.0, prefix="g")
    with pytest.raises(InputError, match="one master per temperature"):
        build_master(paths, Overrides())


def cli():
    import click

    from ptc.cli import darkframe

    @click.group()
    @click.option("--debug", is_flag=True)
    def main(debug):
        pass

    main.add_command(darkframe.command)
    return main


def test_darkframe_writes_a_readable_master(tmp_path):
    paths = fits_darks(tmp_path, 5)
    out, listing = tmp_path / "master.fits", tmp_path / "hot.json"
    result = CliRunner().invoke(cli(), ["darkframe", *paths, "-o", str(out), "--hot-pixels", str(listing), "-q"])
    assert result.exit_code == 0, result.output
    with fits.open(out) as hdus:
        header = hdus[0].header
        assert hdus[0].data.dtype == np.dtype(">f4") and hdus[0].data.shape == (48, 64)
        assert header["IMAGETYP"] == "Master Dark" and header["PTCCAL"] == "DARK" and header["BIASSUB"] is False
        assert header["EXPTIME"] == 120 and header["CCD-TEMP"] == -10 and header["SET-TEMP"] == -10
        assert header["NCOMBINE"] == 5 and header["GAIN"] == 100 and header["OFFSET"] == 50
        assert header["BLKLEVEL"] == 500
        assert hdus["BADPIX"].data.dtype == np.uint8 and hdus["NREJECT"].data.dtype == np.uint8
    again = CliRunner().invoke(cli(), ["darkframe", str(out), "-o", str(tmp_path / "m2.fits")])
    assert again.exit_code == 2 and "already a ptc calibration product" in again.output


def test_bias_subtraction_is_recorded(tmp_path):
    darks = fits_darks(tmp_path, 5)
    biases = [write_fits(tmp_path / f"b{i}.fits", np.full((48, 64), 500, np.uint16), EXPOSURE=0.001, BLKLEVEL=500)
              for i in range(5)]
    master = build_master(darks, Overrides(), bias_paths=biases)
    assert master.bias_subtracted and abs(float(np.median(master.data))) < 2
