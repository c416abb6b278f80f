"""Accuracy and cost of ptc on simulated sensors: run time, peak memory, and errors against truth and bound.

``ptc bench`` (:mod:`ptc.cli.bench`) runs :func:`run_bench`. Two experiments, both on data made by
:mod:`ptc.simulate`, so the truth is exact:

* **Bursts** (what ``ptc fit`` measures): a ramp scene per sensor, frame size and seed; frames N of the
  grid are the first N frames of one 64-frame burst (frame *i* is the same whatever the burst length).
  The frames are made before the clock starts; what is timed is :func:`ptc.characterize.burst.characterize_frames`
  alone (alignment off). Peak memory is the ``tracemalloc`` peak of a second, traced call (numpy's
  buffers are traced), so it is the memory ptc allocates beyond the frames already held.
  The naive numpy approach (:func:`naive_estimates`) runs on the same frames, timed and traced alike.
* **Flat series** (EMVA 1288): flat pairs at ``series_levels`` of the saturation capacity plus a dark
  pair, and 16-frame flat and dark stacks for the spatial figures, written as 16-bit PNG with an EMVA
  descriptor in a temporary folder; ptc (``read_descriptor`` + ``characterize_series``, what
  ``ptc fit DESCRIPTOR`` runs) and the reference implementation ``emva1288`` (when installed) read the
  same files, each timed end to end (PNG decoding included).

Statistical bounds (P = all pixels of a frame, N frames):

* gain: relative standard error ≥ √(2/((N−1)·P)) (:func:`gain_bound`): each pixel's variance has a
  relative error √(2/(N−1)), and the slope of var = signal/K cannot be known better than the average of
  P such variances;
* read noise: if every pixel were dark, the intercept b = σ² + 1/12 DN² would be known to
  b·√(2/((N−1)·P)), so σ = √(b − 1/12) to ½·√(2/((N−1)·P))·b/(b − 1/12) relative
  (:func:`read_noise_bound`). A ramp spends most pixels on signal, so ptc's reported standard error is
  well above this floor; the benchmark compares the spread over seeds with the reported error.
"""

from __future__ import annotations

import csv
import datetime as dt
import io
import math
import os
import platform
import statistics
import tempfile
import time
import tracemalloc
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import NullFormatter

from ptc.characterize.burst import Parameters, characterize_frames
from ptc.characterize.series import characterize_series
from ptc.core.frame import Frame
from ptc.core.quantization import QUANTIZATION_VARIANCE_DN2, noise_without_quantization_dn
from ptc.ingest.emva import read_descriptor
from ptc.simulate import load_profile, simulate_burst
from ptc.simulate.capture import dark_electrons, sensor_pattern
from ptc.simulate.profiles import Profile, resized, saturation_capacity_e

MIB = 2.0 ** 20
#: Naive approach: equal-width bins of the pixel's own mean, up to this fraction of the highest mean
#: (EMVA 1288's 70 % fit range), bins with fewer pixels dropped, then an unweighted line.
NAIVE_BINS = 64
NAIVE_FIT_FRACTION = 0.7
NAIVE_MIN_PIXELS = 50
#: Timing: a call is repeated until this much time was spent (at most MAX_REPEATS), the fastest kept.
MIN_TIMED_S = 0.2
MAX_REPEATS = 5
EMVA_DESCRIPTOR = "EMVA1288_Data.txt"
CSV_BURSTS = "accuracy.csv"
CSV_SERIES = "emva.csv"
PLOT_NAME = "accuracy.png"
SUMMARY_NAME = "summary.md"
SENSOR_COLOURS = {"fullframe-base": "#1f4fbf", "fullframe-high-iso": "#17becf", "phone-base": "#d62728",
                  "phone-high-iso": "#ff7f0e", "astro-cooled": "#000000"}


@dataclass(frozen=True)
class Grid:
    """What to run.

    sensors : profile names.  sizes : frame sizes (width, height) in pixels.  frames : burst lengths N.
    seeds : seeds per (sensor, size); each seed is another sensor pattern and other noise.
    series_size : frame size of the flat series; series_levels : flat levels, fractions of the
    saturation capacity; stack_frames : frames of the spatial flat and dark stacks; series_seeds.
    """

    sensors: tuple[str, ...]
    sizes: tuple[tuple[int, int], ...]
    frames: tuple[int, ...]
    seeds: tuple[int, ...]
    series_size: tuple[int, int]
    series_levels: tuple[float, ...]
    stack_frames: int
    series_seeds: tuple[int, ...]


SENSORS = ("fullframe-base", "fullframe-high-iso", "phone-base", "phone-high-iso", "astro-cooled")
DEFAULT_GRID = Grid(sensors=SENSORS, sizes=((320, 240), (640, 480), (1280, 960)),
                    frames=(2, 4, 8, 16, 32, 64), seeds=(0, 1, 2), series_size=(640, 480),
                    series_levels=tuple(round(0.05 + 0.06 * i, 2) for i in range(20)), stack_frames=16,
                    series_seeds=(0, 1))
QUICK_GRID = Grid(sensors=("fullframe-base", "phone-high-iso"), sizes=((192, 144),), frames=(2, 4),
                  seeds=(0,), series_size=(64, 64), series_levels=(0.1, 0.3, 0.5, 0.7, 0.9, 1.1, 1.2),
                  stack_frames=4, series_seeds=(0,))


# ----------------------------------------------------------------------------------------------
# Bounds and errors


def gain_bound(n_frames: int, n_pixels: int) -> float:
    """Lowest relative standard error of the gain from N frames of P pixels: √(2/((N−1)·P))."""
    return math.sqrt(2.0 / ((n_frames - 1) * n_pixels))


def read_noise_bound(n_frames: int, n_pixels: int, read_noise_dn: float) -> float:
    """Lowest relative standard error of the read noise (N frames, P pixels, all of them dark).

    ½·√(2/((N−1)·P))·b/(b − 1/12), b = read_noise_dn² + 1/12 DN² (the intercept ptc fits).
    """
    b = read_noise_dn ** 2 + QUANTIZATION_VARIANCE_DN2
    return 0.5 * gain_bound(n_frames, n_pixels) * b / (b - QUANTIZATION_VARIANCE_DN2)


def relative_error(value: float, truth: float) -> float:
    """(value − truth) / truth, dimensionless."""
    return (value - truth) / truth


# ----------------------------------------------------------------------------------------------
# Measuring a call


def timed(call: Callable[[], object], warm_up: bool = False) -> tuple[object, float]:
    """``call()``'s result and its fastest wall time (s), repeated until MIN_TIMED_S was spent
    (after one untimed call with ``warm_up``: lazy imports, file cache)."""
    best, spent, result = math.inf, 0.0, call() if warm_up else None
    for _ in range(MAX_REPEATS):
        start = time.perf_counter()
        result = call()
        seconds = time.perf_counter() - start
        best, spent = min(best, seconds), spent + seconds
        if spent >= MIN_TIMED_S:
            break
    return result, best


def traced_peak_mib(call: Callable[[], object]) -> float:
    """Peak memory ``call()`` allocates (tracemalloc, numpy buffers included), MiB."""
    tracemalloc.start()
    try:
        call()
        return tracemalloc.get_traced_memory()[1] / MIB
    finally:
        tracemalloc.stop()


# ----------------------------------------------------------------------------------------------
# The naive approach


def black_image(frame: Frame) -> np.ndarray:
    """The frame's black level per pixel (its CFA tile repeated), float64 DN."""
    tile = np.asarray(frame.info.black_level_dn, dtype=np.float64)
    rows, cols = frame.pixels.shape
    return np.tile(tile, (rows // tile.shape[0], cols // tile.shape[1]))


def binned_means(signal: np.ndarray, variance: np.ndarray, top: float) -> tuple[np.ndarray, np.ndarray]:
    """Average signal and variance in NAIVE_BINS equal-width bins of ``signal`` over [0, top] (bins
    with fewer than NAIVE_MIN_PIXELS pixels dropped)."""
    index = np.floor(signal.ravel() * (NAIVE_BINS / top)).astype(np.int64)
    inside = (index >= 0) & (index < NAIVE_BINS)
    index = index[inside]
    counts = np.bincount(index, minlength=NAIVE_BINS)
    keep = counts >= NAIVE_MIN_PIXELS
    sums = [np.bincount(index, weights=v.ravel()[inside], minlength=NAIVE_BINS) for v in (signal, variance)]
    return sums[0][keep] / counts[keep], sums[1][keep] / counts[keep]


def naive_estimates(frames: list[Frame]) -> dict[str, float]:
    """Gain (e-/DN), read noise (e-) and full well (e-) the way ptc replaces: ``np.stack`` the burst,
    per-pixel mean and variance (float64, ddof = 1), equal-width bins of each pixel's own mean, an
    unweighted straight line through the bin averages (no clip guard beyond the 70 % cut, no weights,
    no outlier rejection, no drift correction). Read noise √(b − 1/12)·K; full well = highest
    pixel mean above black × K."""
    stack = np.stack([f.pixels for f in frames])
    signal = stack.mean(axis=0) - black_image(frames[0])
    variance = stack.var(axis=0, ddof=1)
    x, y = binned_means(signal, variance, NAIVE_FIT_FRACTION * float(signal.max()))
    a, b = np.polyfit(x, y, 1)
    gain = 1.0 / a
    return {"gain_e_per_dn": gain, "read_noise_e": noise_without_quantization_dn(b, QUANTIZATION_VARIANCE_DN2) * gain,
            "full_well_e": float(signal.max()) * gain}


# ----------------------------------------------------------------------------------------------
# Bursts


BURST_PARAMETERS = Parameters(align_mode="off")


def ptc_estimates(frames: list[Frame]) -> dict[str, tuple[float, float, list[str]]]:
    """(value, stderr, flags) of gain (e-/DN), read noise (e-) and full well (e-) from ptc."""
    summary = characterize_frames(frames, BURST_PARAMETERS).summary
    return {key: (summary[key].value, summary[key].stderr, list(summary[key].flags))
            for key in ("gain_e_per_dn", "read_noise_e", "full_well_e")}


def truth_of(profile: Profile) -> dict[str, float]:
    """What a burst of ``profile`` should give: gain (e-/DN), read noise (e-), saturation capacity (e-)."""
    return {"gain_e_per_dn": profile.gain_e_per_dn, "read_noise_e": profile.read_noise_e,
            "full_well_e": saturation_capacity_e(profile)}


QUANTITY_COLUMNS = {"gain_e_per_dn": "gain", "read_noise_e": "read_noise", "full_well_e": "full_well"}


def ptc_columns(estimates: dict, truth: dict[str, float]) -> dict[str, object]:
    """CSV columns of ptc's estimates: value, stderr, relative error and stderr, z = error/stderr."""
    row: dict[str, object] = {}
    for key, short in QUANTITY_COLUMNS.items():
        value, stderr, flags = estimates[key]
        row.update({f"{short}_true": truth[key], f"{short}": value, f"{short}_stderr": stderr,
                    f"{short}_rel_error": relative_error(value, truth[key]),
                    f"{short}_rel_stderr": stderr / value, f"{short}_z": (value - truth[key]) / stderr,
                    f"{short}_flags": " ".join(flags)})
    return row


def naive_columns(estimates: dict[str, float], truth: dict[str, float]) -> dict[str, float]:
    """CSV columns of the naive approach's estimates: value and relative error."""
    row = {}
    for key, short in QUANTITY_COLUMNS.items():
        row[f"naive_{short}"] = estimates[key]
        row[f"naive_{short}_rel_error"] = relative_error(estimates[key], truth[key])
    return row


def burst_row(profile: Profile, seed: int, frames: list[Frame]) -> dict[str, object]:
    """One CSV row: ptc and the naive approach on ``frames`` (errors, bounds, time, memory)."""
    n, pixels = len(frames), profile.width * profile.height
    truth = truth_of(profile)
    ours, ptc_s = timed(lambda: ptc_estimates(frames))
    theirs, naive_s = timed(lambda: naive_estimates(frames))
    row = {"sensor": profile.name, "width": profile.width, "height": profile.height, "pixels": pixels,
           "n_frames": n, "seed": seed, **ptc_columns(ours, truth),
           "gain_bound": gain_bound(n, pixels),
           "read_noise_bound": read_noise_bound(n, pixels, profile.read_noise_e / profile.gain_e_per_dn),
           "ptc_seconds": ptc_s, "ptc_peak_mib": traced_peak_mib(lambda: ptc_estimates(frames)),
           **naive_columns(theirs, truth),
           "naive_seconds": naive_s, "naive_peak_mib": traced_peak_mib(lambda: naive_estimates(frames))}
    row["gain_stderr_over_bound"] = row["gain_rel_stderr"] / row["gain_bound"]
    row["gain_error_over_bound"] = row["gain_rel_error"] / row["gain_bound"]
    return row


def burst_rows(grid: Grid, progress: Callable[[str], None] = lambda line: None) -> list[dict[str, object]]:
    """Every (sensor, size, seed, N) of the grid; each seed's burst is simulated once at the largest N
    (ptc runs once untimed first, so that its lazy imports are not timed)."""
    warm_up, _ = simulate_burst(resized(load_profile(grid.sensors[0]), *grid.sizes[0]), "ramp", 2, 0)
    ptc_estimates(list(warm_up))
    rows = []
    for name in grid.sensors:
        for width, height in grid.sizes:
            profile = resized(load_profile(name), width, height)
            for seed in grid.seeds:
                burst, _ = simulate_burst(profile, "ramp", max(grid.frames), seed)
                frames = list(burst)
                rows.extend(burst_row(profile, seed, frames[:n]) for n in grid.frames)
                del frames
            progress(f"bursts: {name} {width}×{height} done")
    return rows


# ----------------------------------------------------------------------------------------------
# Flat series (EMVA 1288)


@dataclass(frozen=True)
class SeriesSet:
    """One step of a flat series: ``"b"`` (bright) or ``"d"`` (dark), mean photons per pixel, frames."""

    kind: str
    photons: float
    frames: list[np.ndarray]


def series_sets(profile: Profile, seed: int, levels: Iterable[float], stack_frames: int) -> list[SeriesSet]:
    """Flat pairs at ``levels`` × saturation capacity, a dark pair, and flat (level 0.5) and dark stacks
    of ``stack_frames`` frames; one sensor (``seed``), independent noise in every frame. Photons = e-
    (the simulator's quantum efficiency is 1)."""
    capacity = saturation_capacity_e(profile)
    plan = [("b", level, 2) for level in levels] + [("d", 0.0, 2), ("b", 0.5, stack_frames), ("d", 0.0, stack_frames)]
    sets, start = [], 0
    for kind, level, count in plan:
        scene = {"scene": "flat", "level": level} if kind == "b" else {"scene": "dark"}
        burst, _ = simulate_burst(profile, n_frames=start + count, seed=seed, **scene)
        sets.append(SeriesSet(kind, level * capacity, [burst[i].pixels for i in range(start, start + count)]))
        start += count
    return sets


def write_png16(path: Path, pixels: np.ndarray) -> None:
    """A 16-bit grayscale PNG of ``pixels`` (DN). Passed as (height, width, 1): OpenImageIO 3.2 writes a
    2-D array's pixels in the wrong places."""
    import OpenImageIO as oiio

    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(pixels.shape[1], pixels.shape[0], 1, oiio.UINT16))
    out.write_image(np.ascontiguousarray(pixels[:, :, None], dtype=np.uint16))
    out.close()


def write_series(folder: Path, sets: list[SeriesSet], profile: Profile) -> Path:
    """The series as PNGs and an EMVA 1288 descriptor (exposure in ns) in ``folder``; the descriptor's path."""
    exposure_ns = round(profile.exposure_s * 1e9)
    lines, index = [f"n {profile.bits} {profile.width} {profile.height}"], 0
    for step in sets:
        lines.append(f"b {exposure_ns} {step.photons:.3f}" if step.kind == "b" else f"d {exposure_ns}")
        for pixels in step.frames:
            name = f"img_{index:04d}.png"
            write_png16(folder / name, pixels)
            lines.append(f"i {name}")
            index += 1
    descriptor = folder / EMVA_DESCRIPTOR
    descriptor.write_text("\n".join(lines) + "\n", encoding="ascii")
    return descriptor


def series_truth(profile: Profile, seed: int) -> dict[str, float]:
    """What a flat series should give: gain (e-/DN), dark noise (e-: read noise and the shot noise of
    this sensor's mean dark signal, hot pixels included), saturation capacity (e-)."""
    dark_e = float(np.mean(dark_electrons(profile, sensor_pattern(profile, seed))))
    return {"gain_e_per_dn": profile.gain_e_per_dn, "dark_noise_e": math.sqrt(profile.read_noise_e ** 2 + dark_e),
            "saturation_capacity_e": saturation_capacity_e(profile)}


def ptc_series(descriptor: Path) -> dict[str, float]:
    """ptc on a descriptor (what ``ptc fit DESCRIPTOR`` runs): gain, its stderr, dark noise, saturation."""
    s = characterize_series(read_descriptor(descriptor)).summary
    return {"gain_e_per_dn": s["gain_e_per_dn"].value, "gain_stderr": s["gain_e_per_dn"].stderr,
            "dark_noise_e": s["dark_noise_e"].value, "saturation_capacity_e": s["saturation_capacity_e"].value}


def emva_available() -> bool:
    """Whether the EMVA 1288 reference implementation (``emva1288``) can be imported."""
    if not hasattr(np, "asfarray"):  # emva1288 1.0.2 calls np.asfarray, gone in NumPy 2
        np.asfarray = lambda a, dtype=float: np.asarray(a, dtype=dtype)
    try:
        import emva1288.process  # noqa: F401
    except ImportError:
        return False
    return True


def reference_series(descriptor: Path) -> dict[str, float]:
    """The reference implementation on a descriptor: gain (1/K, e-/DN), dark noise σ_d (e-) and
    saturation capacity (e-); the figures are computed on access, so all three are part of its time."""
    import logging

    from emva1288.process import Data1288, LoadImageData, ParseEmvaDescriptorFile, Results1288

    quiet = logging.WARNING
    parsed = ParseEmvaDescriptorFile(str(descriptor), loglevel=quiet)
    data = Data1288(LoadImageData(parsed.images, loglevel=quiet).data, loglevel=quiet)
    r = Results1288(data.data, loglevel=quiet)
    return {"gain_e_per_dn": 1.0 / r.K, "dark_noise_e": float(r.sigma_d), "saturation_capacity_e": float(r.u_e_sat)}


SERIES_QUANTITIES = ("gain_e_per_dn", "dark_noise_e", "saturation_capacity_e")


def series_row(profile: Profile, seed: int, grid: Grid, with_reference: bool) -> dict[str, object]:
    """One CSV row of the flat-series comparison (NaN in the reference's columns when it is absent)."""
    truth = series_truth(profile, seed)
    sets = series_sets(profile, seed, grid.series_levels, grid.stack_frames)
    with tempfile.TemporaryDirectory(prefix="ptc-bench-") as folder:
        descriptor = write_series(Path(folder), sets, profile)
        ours, ptc_s = timed(lambda: ptc_series(descriptor), warm_up=True)
        theirs, ref_s = timed(lambda: reference_series(descriptor), True) if with_reference else ({}, math.nan)
    row: dict[str, object] = {"sensor": profile.name, "width": profile.width, "height": profile.height,
                              "levels": len(grid.series_levels), "frames": sum(len(s.frames) for s in sets),
                              "seed": seed, "gain_stderr": ours["gain_stderr"]}
    for key in SERIES_QUANTITIES:
        mine, ref = ours[key], theirs.get(key, math.nan)
        row.update({f"{key}_true": truth[key], f"ptc_{key}": mine, f"emva_{key}": ref,
                    f"ptc_{key}_rel_error": relative_error(mine, truth[key]),
                    f"emva_{key}_rel_error": relative_error(ref, truth[key])})
    row.update({"ptc_seconds": ptc_s, "emva_seconds": ref_s, "emva_over_ptc_seconds": ref_s / ptc_s})
    return row


def series_rows(grid: Grid, progress: Callable[[str], None] = lambda line: None) -> list[dict[str, object]]:
    """The flat-series comparison for every sensor and series seed of the grid."""
    with_reference = emva_available()
    if not with_reference:
        progress("emva1288 is not installed (pip install emva1288): its columns are NaN")
    rows = []
    for name in grid.sensors:
        profile = resized(load_profile(name), *grid.series_size)
        rows.extend(series_row(profile, seed, grid, with_reference) for seed in grid.series_seeds)
        progress(f"series: {name} done")
    return rows


# ----------------------------------------------------------------------------------------------
# Output: CSV, plot, summary tables


def csv_text(rows: list[dict[str, object]]) -> str:
    """Rows as CSV text (columns in the first row's order; floats with 6 significant digits)."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(rows[0]), lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: f"{v:.6g}" if isinstance(v, float) else v for k, v in row.items()})
    return buffer.getvalue()


PLOT_PANELS = (("gain", "gain"), ("read_noise", "read noise"), ("full_well", "full well"))


def marker_area(n_frames: int) -> float:
    """Scatter marker area (pt²) for a burst of N frames: grows with log2 N."""
    return 10.0 * (1.0 + math.log2(n_frames)) ** 1.5


def accuracy_figure(rows: list[dict[str, object]]) -> Figure:
    """Log–log ptc run time (s) vs |relative error| (filled) and reported relative stderr (open) of
    gain, read noise and full well; one colour per sensor, marker size by N; the gain bound in grey."""
    fig = Figure(figsize=(13.0, 4.6))
    axes = fig.subplots(1, len(PLOT_PANELS), sharex=True)
    sensors = list(dict.fromkeys(r["sensor"] for r in rows))
    for ax, (short, label) in zip(axes, PLOT_PANELS):
        for sensor in sensors:
            mine = [r for r in rows if r["sensor"] == sensor]
            t = [r["ptc_seconds"] for r in mine]
            size = [marker_area(r["n_frames"]) for r in mine]
            colour = SENSOR_COLOURS.get(sensor, "#7f7f7f")
            ax.scatter(t, [max(abs(r[f"{short}_rel_error"]), 1e-7) for r in mine], s=size, c=colour, alpha=0.75,
                       linewidths=0)
            ax.scatter(t, [r[f"{short}_rel_stderr"] for r in mine], s=size, facecolors="none", edgecolors=colour,
                       linewidths=0.8)
        if short == "gain":
            ax.scatter([r["ptc_seconds"] for r in rows], [r["gain_bound"] for r in rows], s=8, marker="_",
                       c="#7f7f7f")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_title(label)
        ax.set_xlabel("ptc run time (s)")
        ax.grid(True, which="both", alpha=0.25)
    axes[0].set_ylabel("|relative error| (filled), reported relative stderr (open)")
    handles = [Line2D([], [], ls="", marker="o", color=SENSOR_COLOURS.get(s, "#7f7f7f"), label=s) for s in sensors]
    handles += [Line2D([], [], ls="", marker="o", color="#bbbbbb", markersize=math.sqrt(marker_area(n)),
                       label=f"N = {n}") for n in sorted({r["n_frames"] for r in rows})]
    handles.append(Line2D([], [], ls="", marker="_", color="#7f7f7f", label="gain bound √(2/((N−1)P))"))
    fig.legend(handles=handles, loc="outside right center", fontsize=8, frameon=False)
    fig.set_layout_engine("constrained")
    return fig


def rms(values: Iterable[float]) -> float:
    """Root mean square."""
    values = list(values)
    return math.sqrt(sum(v * v for v in values) / len(values))


def grouped(rows: list[dict[str, object]], keys: tuple[str, ...]) -> dict[tuple, list[dict[str, object]]]:
    """Rows grouped by the values of ``keys``, groups in first-seen order."""
    groups: dict[tuple, list[dict[str, object]]] = {}
    for row in rows:
        groups.setdefault(tuple(row[k] for k in keys), []).append(row)
    return groups


def markdown_table(header: list[str], lines: list[list[str]]) -> str:
    """A Markdown table."""
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(out + ["| " + " | ".join(cells) + " |" for cells in lines])


def megapixels(pixels: int) -> str:
    """Pixel count as ``0.31 MP``."""
    return f"{pixels / 1e6:.2g} MP"


def percent(value: float) -> str:
    """A fraction as a percentage with 3 significant digits."""
    return f"{100.0 * value:.3g} %"


def gain_table(rows: list[dict[str, object]]) -> str:
    """Per sensor and size, over N and seeds: reported stderr ÷ bound, observed rms error ÷ bound,
    rms of z = error ÷ reported stderr, mean error ÷ bound (bias)."""
    lines = []
    for (sensor, pixels), group in grouped(rows, ("sensor", "pixels")).items():
        lines.append([sensor, megapixels(pixels), str(len(group)),
                      f"{statistics.median(r['gain_stderr_over_bound'] for r in group):.2f}",
                      f"{rms(r['gain_error_over_bound'] for r in group):.2f}",
                      f"{statistics.fmean(r['gain_error_over_bound'] for r in group):+.2f}",
                      f"{rms(r['gain_z'] for r in group):.2f}"])
    return markdown_table(["sensor", "pixels", "runs", "stderr ÷ bound (median)", "rms error ÷ bound",
                           "mean error ÷ bound", "rms z"], lines)


def error_table(rows: list[dict[str, object]], short: str, bound_key: str | None) -> str:
    """Per sensor and size, over N and seeds, one quantity: mean and rms relative error, median
    reported relative stderr, rms z, and (``bound_key``) the reported stderr ÷ bound."""
    lines = []
    for (sensor, pixels), group in grouped(rows, ("sensor", "pixels")).items():
        cells = [sensor, megapixels(pixels), percent(statistics.fmean(r[f"{short}_rel_error"] for r in group)),
                 percent(rms(r[f"{short}_rel_error"] for r in group)),
                 percent(statistics.median(r[f"{short}_rel_stderr"] for r in group)),
                 f"{rms(r[f'{short}_z'] for r in group):.2f}"]
        if bound_key:
            cells.append(f"{statistics.median(r[f'{short}_rel_stderr'] / r[bound_key] for r in group):.1f}")
        lines.append(cells)
    header = ["sensor", "pixels", "mean error", "rms error", "stderr (median)", "rms z"]
    return markdown_table(header + (["stderr ÷ floor (median)"] if bound_key else []), lines)


def cost_table(rows: list[dict[str, object]]) -> str:
    """Per size and N, medians over sensors and seeds: run time (s) and peak memory (MiB) of ptc and
    of the naive approach, and naive ÷ ptc."""
    lines = []
    for (pixels, n), group in grouped(rows, ("pixels", "n_frames")).items():
        med = {k: statistics.median(r[k] for r in group)
               for k in ("ptc_seconds", "naive_seconds", "ptc_peak_mib", "naive_peak_mib")}
        lines.append([megapixels(pixels), str(n), f"{med['ptc_seconds']:.3f}", f"{med['naive_seconds']:.3f}",
                      f"{med['naive_seconds'] / med['ptc_seconds']:.2f}", f"{med['ptc_peak_mib']:.1f}",
                      f"{med['naive_peak_mib']:.1f}", f"{med['naive_peak_mib'] / med['ptc_peak_mib']:.1f}"])
    return markdown_table(["pixels", "N", "ptc s", "naive s", "naive ÷ ptc time", "ptc MiB", "naive MiB",
                           "naive ÷ ptc memory"], lines)


def naive_table(rows: list[dict[str, object]]) -> str:
    """Per sensor and size, over N and seeds: rms relative error of ptc and of the naive approach for
    gain, read noise and full well, and naive ÷ ptc."""
    lines = []
    for (sensor, pixels), group in grouped(rows, ("sensor", "pixels")).items():
        cells = [sensor, megapixels(pixels)]
        for short, _ in PLOT_PANELS:
            mine = rms(r[f"{short}_rel_error"] for r in group)
            theirs = rms(r[f"naive_{short}_rel_error"] for r in group)
            cells += [f"{percent(mine)} / {percent(theirs)}", f"{theirs / mine:.1f}"]
        lines.append(cells)
    return markdown_table(["sensor", "pixels", "gain rms error ptc / naive", "÷", "read noise ptc / naive", "÷",
                           "full well ptc / naive", "÷"], lines)


def series_table(rows: list[dict[str, object]]) -> str:
    """Per sensor, over series seeds: relative errors of ptc and emva1288 (gain, dark noise,
    saturation), ptc's reported gain stderr, and the run times."""
    lines = []
    for (sensor,), group in grouped(rows, ("sensor",)).items():
        cells = [sensor, str(len(group))]
        for key in SERIES_QUANTITIES:
            cells.append(" / ".join(percent(rms(r[f"{who}_{key}_rel_error"] for r in group)) for who in ("ptc", "emva")))
        cells.append(percent(statistics.fmean(r["gain_stderr"] / r["ptc_gain_e_per_dn"] for r in group)))
        t_ptc = statistics.median(r["ptc_seconds"] for r in group)
        t_ref = statistics.median(r["emva_seconds"] for r in group)
        cells += [f"{t_ptc:.2f}", f"{t_ref:.2f}", f"{t_ref / t_ptc:.2f}"]
        lines.append(cells)
    return markdown_table(["sensor", "seeds", "gain rms error ptc / emva", "dark noise ptc / emva",
                           "saturation ptc / emva", "ptc gain stderr", "ptc s", "emva s", "emva ÷ ptc time"], lines)


def pooled_gain_ratio(rows: list[dict[str, object]]) -> tuple[float, float]:
    """Over every burst run: median reported gain stderr ÷ bound, and rms error ÷ bound."""
    return (statistics.median(r["gain_stderr_over_bound"] for r in rows),
            rms(r["gain_error_over_bound"] for r in rows))


def run_header(grid: Grid, command: str, n_bursts: int, n_series: int, seconds: float) -> str:
    """Machine, date, command and counts of a run, as Markdown lines."""
    from ptc.core.version import __version__

    return "\n".join([
        f"- date: {dt.datetime.now().astimezone().isoformat(timespec='seconds')}",
        f"- machine: {platform.node()} — {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}, NumPy {np.__version__}, ptc {__version__}",
        f"- command: `{command}`",
        f"- bursts: {n_bursts} runs ({len(grid.sensors)} sensors × {len(grid.sizes)} sizes × "
        f"{len(grid.frames)} N × {len(grid.seeds)} seeds); flat series: {n_series} "
        f"({len(grid.series_levels)} levels + dark pair + {grid.stack_frames}-frame stacks, "
        f"{grid.series_size[0]}×{grid.series_size[1]})",
        f"- total wall time: {seconds:.0f} s (simulation included)",
    ])


def summary_markdown(grid: Grid, bursts: list[dict], series: list[dict], header: str) -> str:
    """Every summary table of a run, with its header, as Markdown."""
    stderr_ratio, error_ratio = pooled_gain_ratio(bursts)
    parts = [header, f"\nGain over all {len(bursts)} burst runs: reported stderr ÷ bound {stderr_ratio:.2f} "
                     f"(median), observed rms error ÷ bound {error_ratio:.2f}.",
             "\n### Gain against the bound √(2/((N−1)·P))\n", gain_table(bursts),
             "\n### Read noise\n", error_table(bursts, "read_noise", "read_noise_bound"),
             "\n### Full well\n", error_table(bursts, "full_well", None),
             "\n### Run time and peak memory (ptc vs naive numpy)\n", cost_table(bursts),
             "\n### Accuracy: ptc vs naive numpy\n", naive_table(bursts)]
    if series:
        parts += ["\n### Flat series: ptc vs emva1288\n", series_table(series)]
    return "\n".join(parts) + "\n"


def run_bench(folder: Path, grid: Grid = DEFAULT_GRID, command: str = "ptc bench",
              progress: Callable[[str], None] = lambda line: None) -> dict[str, Path]:
    """Run the grid; write accuracy.csv, emva.csv, accuracy.png and summary.md into ``folder``
    (created; these files replaced). Returns the written paths by file name."""
    from ptc.core.atomic import write_atomically
    from ptc.report.plots import figure_bytes

    start = time.perf_counter()
    folder.mkdir(parents=True, exist_ok=True)
    bursts = burst_rows(grid, progress)
    write_atomically(folder / CSV_BURSTS, csv_text(bursts), force=True)  # kept should the series fail
    series = series_rows(grid, progress)
    header = run_header(grid, command, len(bursts), len(series), time.perf_counter() - start)
    outputs = {CSV_BURSTS: csv_text(bursts), CSV_SERIES: csv_text(series),
               PLOT_NAME: figure_bytes(accuracy_figure(bursts)),
               SUMMARY_NAME: summary_markdown(grid, bursts, series, header)}
    for name, data in outputs.items():
        write_atomically(folder / name, data, force=True)
    return {name: folder / name for name in outputs}
