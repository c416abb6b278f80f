"""The report's further figures: dark signal, linearity and series photon transfer from a result alone (or
skipped with a reason), and the per-pixel ones (scene maps, single-pixel histograms, defect and PRNU maps)
from simulated bursts, dark and flat sets; valid, non-blank, deterministic PNGs in the channel colours."""

from __future__ import annotations

import io
from dataclasses import replace

import numpy as np
import pytest
from matplotlib.figure import Figure
from PIL import Image

from ptc.accumulate.burst import accumulate
from ptc.characterize.burst import Parameters, characterize_frames
from ptc.characterize.calsets import FrameGroup, characterize_groups, merge_into
from ptc.characterize.series import SeriesStep, characterize_steps, step_statistics
from ptc.estimate import pixel_maps as pixels
from ptc.report import maps, series_plots
from ptc.report.plots import channel_colour
from ptc.simulate import load_profile, simulate_burst
from ptc.simulate.profiles import resized

PHONE = resized(load_profile("phone-base"), 128, 96)
MONO = replace(load_profile("astro-cooled"), width=64, height=64, bits=12, white_level_dn=4095,
               black_level_dn=((100,),), gain_e_per_dn=2.0, read_noise_e=5.0, full_well_e=7000.0,
               dark_current_e_per_s=300.0, hot_pixel_fraction=0.0)
SERIES_LEVELS = (0.05, 0.15, 0.3, 0.45, 0.6, 0.75, 0.9, 1.05, 1.2)


def _pixels(data: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


def _colours(pixels: np.ndarray) -> np.ndarray:
    packed = np.unique(pixels.reshape(-1, 3).astype(np.int32) @ np.array([65536, 256, 1], dtype=np.int32))
    return np.stack([packed >> 16, (packed >> 8) & 255, packed & 255], axis=1)


def _has_colour(pixels: np.ndarray, hex_colour: str, tolerance: float = 12) -> bool:
    target = np.array([int(hex_colour[i:i + 2], 16) for i in (1, 3, 5)], dtype=float)
    return float(np.min(np.linalg.norm(_colours(pixels) - target, axis=1))) < tolerance


def _assert_valid_png(data: bytes) -> np.ndarray:
    assert data.startswith(b"\x89PNG\r\n\x1a\n")
    pixels = _pixels(data)
    assert pixels.shape[0] > 300 and pixels.shape[1] > 500
    assert pixels.std() > 0 and len(_colours(pixels)) > 50
    return pixels


def _group(kind: str, profile, scene: str, n_frames: int, **level) -> FrameGroup:
    """A set of simulated frames of the burst's sensor (seed 0) at the profile's exposure."""
    burst, _ = simulate_burst(profile, scene, n_frames=n_frames, seed=0, **level)
    return FrameGroup(kind, tuple(f.info for f in burst), lambda: (f.pixels for f in burst))


@pytest.fixture(scope="module")
def burst_run():
    """A 6-frame ramp burst: its result, per-pixel moments, and a sampler fed while the frames streamed."""
    frames = list(simulate_burst(PHONE, "ramp", n_frames=6, seed=3)[0])
    sampler = pixels.PixelSampler()
    result = characterize_frames(frames, Parameters(align_mode="off"), on_frame=sampler.add)
    return result, accumulate(frames), sampler, frames


@pytest.fixture(scope="module")
def with_sets(burst_run):
    """The burst with darks at 1, 5 and 20 s and flats at three exposures (linear in exposure) merged in."""
    result = burst_run[0]
    darks = [_group("dark", replace(PHONE, exposure_s=t), "dark", 3) for t in (1.0, 5.0, 20.0)]
    flats = [_group("flat", replace(PHONE, exposure_s=0.1 * level), "flat", 3, level=level)
             for level in (0.2, 0.4, 0.6)]
    sets = characterize_groups(darks, flats, [], result.summary["gain_e_per_dn"], burst=result)
    merged = merge_into(characterize_frames(burst_run[3], Parameters(align_mode="off")), sets)
    return merged.to_dict(), sets


@pytest.fixture(scope="module")
def series_result() -> dict:
    """An EMVA-like series of a mono sensor: darks at three exposures, levels up to past saturation."""
    steps = []
    for t in (0.01, 0.05, 0.1):
        burst, _ = simulate_burst(replace(MONO, exposure_s=t), "dark", n_frames=3, seed=7)
        steps.append(SeriesStep("dark", t, 0.0, f"dark {t:g} s", lambda b=burst: (f.pixels for f in b)))
    _, truth = simulate_burst(MONO, "dark", n_frames=1, seed=7)
    for level in SERIES_LEVELS:
        t = 0.1 * level / SERIES_LEVELS[-1]
        burst, _ = simulate_burst(replace(MONO, exposure_s=t), "flat", n_frames=3, seed=7, level=level)
        steps.append(SeriesStep("bright", t, level * truth.saturation_capacity_e / 0.6, f"level {level}",
                                lambda b=burst: (f.pixels for f in b)))
    return characterize_steps(steps, float(MONO.white_level_dn)).to_dict()


# ---------------------------------------------------------------------------------------------
# Figures from a result alone.

@pytest.fixture(scope="module")
def series_images(series_result) -> dict[str, bytes]:
    images, skipped = series_plots.render_result_plots(series_result)
    assert skipped == []
    return images


@pytest.mark.parametrize("stem", sorted(series_plots.RESULT_PLOTS))
def test_series_result_draws_every_result_figure_labelled_in_physical_units(series_result, series_images, stem):
    fig = series_plots.RESULT_PLOTS[stem](series_result)
    assert isinstance(fig, Figure)
    labels = [ax.get_xlabel() + ax.get_ylabel() for ax in fig.axes if ax.get_xlabel() or ax.get_ylabel()]
    assert labels and all("(" in label for label in labels)
    pixels = _assert_valid_png(series_images[f"{stem}.png"])
    assert _has_colour(pixels, channel_colour("mono"))


def test_series_photon_transfer_marks_saturation_and_shows_levels_beyond_the_fit(series_result):
    fig = series_plots.series_ptc_figure(series_result)
    legend = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert any(text.startswith("saturation") for text in legend) and "fit range" in legend
    hollow = fig.axes[0].lines[1].get_xdata()
    assert len(hollow) > 0 and max(hollow) > series_result["channels"][0]["fit"]["signal_range_dn"][1]


def test_burst_with_dark_and_flat_sets_draws_dark_signal_and_linearity(with_sets):
    result, _ = with_sets
    images, skipped = series_plots.render_result_plots(result)
    assert set(images) == {"dark-signal.png", "linearity.png"}
    assert [s["figure"] for s in skipped] == ["series-photon-transfer"]
    for data in images.values():
        _assert_valid_png(data)
    fig = series_plots.dark_signal_figure(result)
    legend = " ".join(t.get_text() for t in fig.axes[0].get_legend().get_texts())
    assert "Dark current" in legend and "e-/s" in legend and "DN/s" in legend


def test_result_figures_are_skipped_with_a_reason_when_their_data_is_absent(burst_run):
    plain = burst_run[0].to_dict()
    images, skipped = series_plots.render_result_plots(plain)
    assert images == {}
    reasons = {s["figure"]: s["reason"] for s in skipped}
    assert set(reasons) == set(series_plots.RESULT_PLOTS)
    assert "dark frames" in reasons["dark-signal"] and "--dark" in reasons["dark-signal"]
    assert "3 or more exposures" in reasons["linearity"]
    assert "EMVA" in reasons["series-photon-transfer"]
    with pytest.raises(series_plots.FigureSkipped, match="EMVA"):
        series_plots.series_ptc_figure(plain)


def test_dark_sets_at_one_exposure_are_skipped_with_a_reason(with_sets):
    result = {**with_sets[0], "inputs": {**with_sets[0]["inputs"]}}
    sets = result["inputs"]["calibration_sets"]
    result["inputs"]["calibration_sets"] = {**sets, "groups": [g for g in sets["groups"] if g["exposure_s"] != 5.0
                                                                and g["exposure_s"] != 20.0]}
    with pytest.raises(series_plots.FigureSkipped, match="one exposure time"):
        series_plots.dark_signal_figure(result)


def test_result_figures_give_the_same_bytes_twice(series_result, series_images):
    assert series_plots.render_result_plots(series_result)[0] == series_images


# ---------------------------------------------------------------------------------------------
# Per-pixel data.

def test_maps_are_block_means_of_the_green_plane_and_fit_the_size_limit(burst_run):
    _, burst, _, frames = burst_run
    m = pixels.maps_from_burst(burst, max_side_px=16)
    assert str(m["channel"]) == "Gr" and max(m["mean_dn"].shape) <= 16
    assert m["mean_dn"].shape == m["variance_dn2"].shape == m["snr"].shape
    info = frames[0].info
    (r, c), = [rc for rc, k in np.ndenumerate(np.array(info.cfa_channels)) if info.channel_names[k] == "Gr"]
    stack = np.stack([f.pixels[r::2, c::2].astype(float) for f in frames])
    side = int(m["block_px"][0]) // 2
    block = stack[:, :side, :side]
    assert m["mean_dn"][0, 0] == pytest.approx(block.mean() - info.black_level_dn[r][c])
    assert m["variance_dn2"][0, 0] == pytest.approx(block.var(axis=0, ddof=1).mean())
    assert m["snr"][0, 0] == pytest.approx(m["mean_dn"][0, 0] / np.sqrt(m["variance_dn2"][0, 0]))
    assert np.isnan(m["variance_dn2"][:, -1]).all()  # the ramp's clipped right edge has no variance
    with pytest.raises(ValueError, match="no channel"):
        pixels.maps_from_burst(burst, channel="G")


def test_pixel_sampler_records_the_chosen_pixels_of_every_frame(burst_run):
    _, _, sampler, frames = burst_run
    assert len(sampler.positions) == pixels.DEFAULT_SAMPLED_PIXELS == len(set(sampler.positions))
    assert sampler.channels == ["Gr"] * len(sampler.positions)
    rows, cols = np.array(sampler.positions).T
    assert np.array_equal(sampler.values(), np.stack([f.pixels[rows, cols] for f in frames]).astype(float))
    signal = sampler.values().mean(axis=0)
    assert np.all(np.diff(np.sort(signal)) > 0)  # spread over the ramp's levels
    fixed = pixels.PixelSampler([(0, 1), (5, 7)])
    fixed.add(frames[0].pixels)
    assert fixed.values().shape == (1, 2)
    with pytest.raises(ValueError, match="Frames"):
        pixels.PixelSampler().add(frames[0].pixels)


def test_prnu_map_recovers_the_simulated_prnu(with_sets):
    flat = list(simulate_burst(PHONE, "flat", n_frames=4, seed=0)[0])
    stats = step_statistics((f.pixels for f in flat), keep_images=True)
    info = flat[0].info
    black = np.tile(info.black_map(), (info.height // 2, info.width // 2))
    dark_subtracted = stats.mean_image - black
    local = pixels.prnu_maps(dark_subtracted, info.cfa_channels, 64, stats.variance_image / stats.n_frames)
    assert np.nanmean(local["prnu_percent"]) == pytest.approx(100 * PHONE.prnu_fraction, rel=0.25)


@pytest.fixture(scope="module")
def pixel_data(burst_run, with_sets) -> pixels.PixelData:
    _, burst, sampler, frames = burst_run
    flat = list(simulate_burst(PHONE, "flat", n_frames=3, seed=0)[0])
    stats = step_statistics((f.pixels for f in flat), keep_images=True)
    black = np.tile(frames[0].info.black_map(), (PHONE.height // 2, PHONE.width // 2))
    prnu = pixels.prnu_maps(stats.mean_image - black, frames[0].info.cfa_channels,
                          noise_variance_dn2=stats.variance_image / stats.n_frames)
    return pixels.PixelData(pixels.maps_from_burst(burst), sampler, with_sets[1].defect_mask, prnu)


@pytest.fixture(scope="module")
def pixel_images(pixel_data) -> tuple[dict[str, bytes], list[dict[str, str]]]:
    return maps.render_pixel_plots(pixel_data)


def test_every_pixel_figure_renders_valid_png_in_the_channel_colours(pixel_data, pixel_images):
    images, skipped = pixel_images
    assert skipped == [] and set(images) == {f"{stem}.png" for stem in maps.PIXEL_PLOTS}
    decoded = {name: _assert_valid_png(data) for name, data in images.items()}
    assert _has_colour(decoded["scene-maps.png"], channel_colour("Gr"))
    assert _has_colour(decoded["pixel-histograms.png"], channel_colour("Gr"))
    assert _has_colour(decoded["defect-map.png"], maps.HOT_COLOUR)
    assert int(np.count_nonzero(pixel_data.defect_mask == 1)) > 0


@pytest.mark.slow
def test_pixel_figures_give_the_same_bytes_twice(pixel_data, pixel_images):
    assert maps.render_pixel_plots(pixel_data)[0] == pixel_images[0]


def test_pixel_figures_without_data_are_skipped_with_a_reason(burst_run):
    _, skipped = maps.render_pixel_plots(None)
    assert [s["figure"] for s in skipped] == list(maps.PIXEL_PLOTS)
    assert all("not saved in the result JSON" in s["reason"] for s in skipped)
    images, skipped = maps.render_pixel_plots(pixels.PixelData(sampler=burst_run[2]))
    assert set(images) == {"pixel-histograms.png"}
    assert {s["figure"]: s["reason"] for s in skipped}["defect-map"] == "no defect mask (needs --dark)"


def test_histogram_panel_fits_the_sample_mean_and_spread():
    values = np.array([[100.0, 200.0], [102.0, 190.0], [98.0, 210.0], [100.0, 200.0]])
    fig = maps.pixel_histograms_figure(values, [(0, 0), (0, 1)], ["R", "B"], [0.0, 0.0])
    titles = [ax.get_title() for ax in fig.axes if ax.get_title()]
    assert "μ = 100 DN, σ = 1.63 DN" in titles[0] and "μ = 200 DN, σ = 8.16 DN" in titles[1]
    with pytest.raises(ValueError, match="frames ≥ 2"):
        maps.pixel_histograms_figure(values[:1], [(0, 0), (0, 1)])
