"""Hot/dead thresholds by false-alarm rate (ptc.estimate.defects): on seeded defect-free maps — Gaussian, right-skewed
(log-normal, gamma dark-current spreads as wide as real sensors'), the simulator's astro-cooled master darks —
the number flagged is within Poisson bounds of ``false_alarm``; with 0.05 % hot pixels injected, recall and
precision are ≥ 99 %."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import poisson

from ptc.astro.masters import combine_stack
from ptc.core.frame import FrameInfo, bayer_layout
from ptc.estimate.defects import (
    DEAD,
    HOT,
    DefectParameters,
    defect_table,
    find_defects,
    insertion_index,
    robust_level,
    sorted_median,
    sorted_quantiles,
)
from ptc.simulate import load_profile, simulate_burst
from ptc.simulate.profiles import resized

SHAPE = (1000, 1000)
INFO = FrameInfo("map", "sim", SHAPE[1], SHAPE[0], "RGGB", *bayer_layout("RGGB"), ((0.0, 0.0), (0.0, 0.0)), 65535.0)
TAIL = 1e-4  # each Poisson bound is exceeded by chance with at most this probability
HOT_SHARE = 5e-4

#: Defect-free dark-rate-like maps (DN/s): a pattern around 100 with measurement noise of 2 DN/s.
MAPS = {
    "gaussian": lambda rng: rng.normal(100.0, 5.0, SHAPE),
    "log-normal 50 %": lambda rng: 100.0 * rng.lognormal(0.0, 0.5, SHAPE) + rng.normal(0.0, 2.0, SHAPE),
    "gamma 40 %": lambda rng: rng.gamma(0.4 ** -2, 100.0 * 0.4 ** 2, SHAPE) + rng.normal(0.0, 2.0, SHAPE),
    "gamma 50 %": lambda rng: rng.gamma(0.5 ** -2, 100.0 * 0.5 ** 2, SHAPE) + rng.normal(0.0, 2.0, SHAPE),
}
#: Where the tail model is exact (a Gaussian, the log-normal's upper side) the count must not fall short
#: either; elsewhere the model's tail is heavier than the map's (gamma: fewer false hits, never more).
EXACT = {("gaussian", HOT), ("gaussian", DEAD), ("log-normal 50 %", HOT)}


def poisson_range(mean: float) -> tuple[float, float]:
    """Counts a Poisson(mean) variable leaves on each side with probability ≤ TAIL."""
    return poisson.ppf(TAIL, mean), poisson.isf(TAIL, mean)


def counts(defects) -> dict[int, int]:
    return {HOT: defects.hot_count, DEAD: defects.dead_count}


@pytest.mark.parametrize("false_alarm", [1.0, 100.0])
@pytest.mark.parametrize("name", list(MAPS))
def test_false_alarms_on_defect_free_maps(name, false_alarm):
    values = MAPS[name](np.random.default_rng(7))
    found = counts(find_defects(values, INFO, DefectParameters(false_alarm=false_alarm)))
    low, high = poisson_range(false_alarm)
    for side, n in found.items():
        assert n <= high, (side, n)
        if (name, side) in EXACT:
            assert n >= low, (side, n)


def test_the_gaussian_mad_cut_overcounts_a_skewed_map():
    # why the tail model: centre + k·1.4826·MAD puts the cut inside a 40 % gamma spread's ordinary tail
    values = MAPS["gamma 40 %"](np.random.default_rng(7))
    defects = find_defects(values, INFO)
    plane = values[0::2, 0::2]
    centre, scale = robust_level(np.sort(plane.ravel()))
    assert np.count_nonzero(plane > centre + defects.levels[0].k * scale) > 20 * poisson_range(1.0)[1]
    assert defects.hot_count <= poisson_range(1.0)[1]


@pytest.mark.parametrize("name", list(MAPS))
def test_recall_and_precision_with_hot_pixels(name):
    rng = np.random.default_rng(8)
    values = MAPS[name](rng)
    hot = rng.choice(values.size, round(HOT_SHARE * values.size), replace=False)
    # 50 × the typical dark current (the profiles' hot pixels: 250 × and more); a 50 % log-normal spread
    # has its one-in-a-million ordinary pixel at 11 ×, so weaker ones cannot be told from it
    values.flat[hot] += 50.0 * 100.0
    found = set(np.flatnonzero(find_defects(values, INFO).mask == HOT))
    true = set(hot.tolist())
    assert len(found & true) / len(true) >= 0.99 and len(found & true) / len(found) >= 0.99


def astro_master(hot_fraction: float, seed: int):
    """A 5-frame master dark (winsorized clip) of the astro-cooled profile at 1000 × 1000: 50 % gamma DSNU
    at 0.24 e- per 120 s exposure, 1.5 e- read noise, K = 0.25 e-/DN; and the truth."""
    profile = replace(resized(load_profile("astro-cooled"), *SHAPE), hot_pixel_fraction=hot_fraction)
    frames, truth = simulate_burst(profile, "dark", n_frames=5, seed=seed)
    master, _ = combine_stack(np.stack([f.pixels for f in frames]))
    return master, frames[0].info, truth


def test_astro_cooled_master_dark_false_alarms():
    master, info, truth = astro_master(0.0, 3)
    assert truth.dsnu_fraction == 0.5
    for side, n in counts(find_defects(master, info)).items():
        assert n <= poisson_range(1.0)[1], (side, n)


def test_astro_cooled_master_dark_hot_pixels():
    master, info, truth = astro_master(HOT_SHARE, 4)
    found = set(zip(*np.nonzero(find_defects(master, info).mask == HOT)))
    true = set(map(tuple, truth.hot_pixel_positions))
    assert len(true) == 500
    assert len(found & true) / len(true) >= 0.99 and len(found & true) / len(found) >= 0.99


def test_thresholds_and_table():
    values = MAPS["log-normal 50 %"](np.random.default_rng(9))
    values[3, 4], values[5, 6] = 1e5, -50.0
    defects = find_defects(values, INFO)
    level = defects.levels[0]  # R: rows and columns even
    assert level.hot_tail_g > 0.3 and level.dead_tail_g < 0.05  # skewed up, not down
    assert level.dead_threshold_dn < level.centre_dn < level.hot_threshold_dn
    records = {(r["row"], r["column"]): r for r in defect_table(defects, values, INFO)}
    assert records[(3, 4)]["kind"] == "hot" and records[(5, 6)]["kind"] == "dead"
    for r in records.values():
        assert abs(r["z"]) >= level.k - 1e-6  # z is in units of the side's (threshold − centre)/k


def _dark_sets():
    """Every dark set in ../shared/data: the ZWO ASI120MC-S darks per exposure, the EMVA set's dark stack."""
    from pathlib import Path

    data = Path(__file__).resolve().parents[2] / "shared" / "data"
    zwo = sorted((data / "zwo-asi120mcs-fits").glob("Dark_*.fit"))
    assert zwo, f"shared data missing: {data}"
    sets = {}
    for path in zwo:
        sets.setdefault(path.name.split("_frame")[0], []).append(str(path))
    sets["emva-dark-stack"] = sorted(str(p) for p in (data / "emva1288-ref001-ccd12" / "images").glob("d_s_000_snap_*.png"))[:16]
    return sets


@pytest.mark.shared_data
def test_hot_and_dead_thresholds_lie_inside_the_data_range_on_every_real_dark_set():
    """A warm CMOS's long tail of warm pixels once put the ZWO 100 s hot cut at 306 377 DN for 16-bit data."""
    from ptc.ingest import read_frame

    for name, paths in _dark_sets().items():
        frames = [read_frame(p) for p in paths]
        master = np.mean([f.pixels.astype(np.float64) for f in frames], axis=0)
        found = find_defects(master, frames[0].info)
        reach = DefectParameters().max_extrapolation
        for level in found.levels:
            c = level.centre_dn
            assert 0 <= level.hot_threshold_dn <= frames[0].info.white_level_dn, (name, level)
            assert c - reach * (c - master.min()) <= level.dead_threshold_dn <= c, (name, level)
            assert c <= level.hot_threshold_dn <= c + reach * (master.max() - c), (name, level)


def test_insertion_index_is_numpys_searchsorted():
    """Bisection in float64 equals np.searchsorted on float32 values, also for thresholds between two float32
    neighbours (where a float32 comparison would differ), on ties, outside the range, ±inf and NaN."""
    rng = np.random.default_rng(4)
    ordered = np.sort(rng.normal(500, 3, 20001).round(1).astype(np.float32))
    above = np.nextafter(ordered, np.float32(np.inf))
    values = [float(v) for v in ordered[::997]] + [float(np.float64(a) - 1e-9) for a in above[::991]]
    values += [float(np.float64(v) + 1e-9) for v in ordered[::983]] + [-1e9, 1e9, -np.inf, np.inf, np.nan]
    for value in values:
        for side in ("left", "right"):
            assert insertion_index(ordered, value, side) == np.searchsorted(ordered, value, side), (value, side)


def test_sorted_median_is_numpys_median():
    """The median from the middle values, and the MAD from the sorted deviations, equal numpy's selection."""
    rng = np.random.default_rng(5)
    for size in (1, 2, 3, 10, 11, 1000, 1001):
        values = np.sort(rng.normal(0, 1, size).astype(np.float32))
        assert sorted_median(values) == np.median(values)
        centre = float(sorted_quantiles(values, np.array([0.5]))[0])
        assert robust_level(values) == (centre, 1.4826 * float(np.median(np.abs(values - centre))))
