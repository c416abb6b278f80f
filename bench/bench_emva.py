"""ptc against the EMVA 1288 reference implementation (``emva1288`` from PyPI) on reference data set 001.

    python bench/bench_emva.py [DESCRIPTOR] [--timing N]

Needs ``pip install emva1288`` (not a ptc dependency). emva1288 1.0.2 still calls ``np.asfarray``,
removed in NumPy 2, so a shim is installed before it is imported. Prints a Markdown table (quantity,
ptc value ± standard error, reference value, difference in ptc σ) and writes it, with both programs'
raw numbers, to ``bench/out/bench_emva.json``. ``--timing N`` then times both programs N times each in
fresh processes, interleaved (the images read once, untimed, before each run's clock starts; imports
excluded; ptc with the allocator setting the ``ptc`` command makes at start, :mod:`ptc.core.memory`), and prints the medians and their ratio (``bench/out/bench_emva_timing.json``). Also shows where the gain difference comes from, by
applying the reference's estimator (unweighted fit through the origin of dark-subtracted variance over
its 0–70 % levels) to ptc's own level points, and both saturation picks on ptc's level variances.
"""

from __future__ import annotations

import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

from ptc.characterize.series import characterize_series, last_local_maximum, saturation_index
from ptc.ingest.emva import read_descriptor

HERE = Path(__file__).resolve().parent
DEFAULT_SET = HERE.parents[1] / "shared" / "data" / "emva1288-ref001-ccd12" / "EMVA1288_Data.txt"


def reference_results(descriptor: Path):
    """The reference implementation's Results1288 for a descriptor, and its run time (s)."""
    if not hasattr(np, "asfarray"):
        np.asfarray = lambda a, dtype=float: np.asarray(a, dtype=dtype)
    from emva1288.process import Data1288, LoadImageData, ParseEmvaDescriptorFile, Results1288

    start = time.perf_counter()
    parsed = ParseEmvaDescriptorFile(str(descriptor), loglevel=logging.WARNING)
    data = Data1288(LoadImageData(parsed.images, loglevel=logging.WARNING).data, loglevel=logging.WARNING)
    results = Results1288(data.data, loglevel=logging.WARNING)
    results.K  # noqa: B018 — properties compute on access; time one
    return results, time.perf_counter() - start


def reference_figures(r) -> dict[str, float]:
    """The reference's figures in ptc's keys and units (its K is DN/e-, its QE in %)."""
    linearity = r.linearity()
    saturation_dn = r.temporal["u_y"][r.index_u_ysat] - r.temporal["u_ydark"][r.index_u_ysat]
    return {
        "gain_e_per_dn": 1.0 / r.K,
        "dark_noise_dn": r.sigma_y_dark,
        "dark_noise_e": r.sigma_d,
        "saturation_capacity_e": r.u_e_sat,
        "saturation_dn": saturation_dn,
        "dsnu_e": r.DSNU1288,
        "dsnu_row_e": r.DSNU1288_row,
        "dsnu_column_e": r.DSNU1288_col,
        "dsnu_pixel_e": r.DSNU1288_pixel,
        "prnu_percent": r.PRNU1288,
        "prnu_row_percent": r.PRNU1288_row,
        "prnu_column_percent": r.PRNU1288_col,
        "prnu_pixel_percent": r.PRNU1288_pixel,
        "quantum_efficiency": r.QE / 100.0,
        "absolute_sensitivity_threshold_photons": r.u_p_min,
        "snr_max_db": r.SNR_max_dB(),
        "linearity_error_percent": 0.5 * (linearity["linearity_error_max"] - linearity["linearity_error_min"]),
        "dark_current_e_per_s": r.u_I_mean,
    }



def reference_gain_on_ptc_levels(levels: list[dict]) -> float:
    """The reference's gain estimator applied to ptc's level points: unweighted least squares through
    the origin of (variance − dark variance) on signal, levels up to 70 % of its saturation pick."""
    pairs = [lv for lv in levels if lv["n_frames"] == 2]
    signal = np.array([lv["signal_dn"] for lv in pairs])
    y = np.array([lv["variance_dn2"] - lv["dark_variance_dn2"] for lv in pairs])
    order = np.argsort([lv["exposure_s"] for lv in pairs])
    signal, y, variance = signal[order], y[order], np.array([lv["variance_dn2"] for lv in pairs])[order]
    top = 0.7 * signal[last_local_maximum(variance)]
    keep = signal <= top
    return float(np.sum(signal[keep] ** 2) / np.sum(signal[keep] * y[keep]))


#: One timed run in a fresh process: ``{which}`` is ``ptc`` or ``reference``; prints the seconds of the work.
TIMED_RUN = """
import sys, time
from pathlib import Path
sys.path.insert(0, {here!r})
import bench_emva as b
from ptc.ingest.emva import read_descriptor
descriptor = Path({descriptor!r})
for path in read_descriptor(descriptor).steps:
    for image in path.paths:
        Path(image).read_bytes()
if {which!r} == "ptc":
    from ptc.core.memory import keep_freed_memory
    keep_freed_memory()  # as the ptc command sets it at start (ptc.entry)
    from ptc.characterize.series import characterize_series
    characterize_series(read_descriptor(descriptor))  # imports and warms ptc (its first run is discarded)
    start, cpu = time.perf_counter(), time.process_time()
    characterize_series(read_descriptor(descriptor))
    print(time.perf_counter() - start, time.process_time() - cpu)
else:
    b.reference_results(descriptor)  # imports and warms emva1288 (its first run is discarded)
    cpu = time.process_time()
    print(b.reference_results(descriptor)[1], time.process_time() - cpu)
"""
#: emva1288's time over ptc's in earlier runs, for the comparison (set 001, medians).
PREVIOUS = {"session 3 (2026-12-18 09:33 UTC, load 9–12, 3 runs)": 1.14, "before issue 16 (one run each)": 0.97}


def timing(descriptor: Path, runs: int) -> dict:
    """Both programs ``runs`` times each in fresh processes, interleaved: every run's wall and CPU seconds
    (process CPU, all threads), the medians and emva1288's median over ptc's (wall and CPU), with the load
    average before each run (CPU time is what to read on a loaded machine: wall time there is mostly waiting)."""
    import os
    import statistics
    import subprocess

    seconds: dict[str, list[float]] = {"ptc": [], "reference": []}
    cpu: dict[str, list[float]] = {"ptc": [], "reference": []}
    loads = []
    for _ in range(runs):
        for which in seconds:
            loads.append(os.getloadavg()[0])
            code = TIMED_RUN.format(here=str(HERE), descriptor=str(descriptor), which=which)
            out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
            wall, used = (float(v) for v in out.strip().splitlines()[-1].split())
            seconds[which].append(wall)
            cpu[which].append(used)
    medians = {which: statistics.median(values) for which, values in seconds.items()}
    cpu_medians = {which: statistics.median(values) for which, values in cpu.items()}
    return {"runs": seconds, "median_s": medians, "reference_over_ptc": medians["reference"] / medians["ptc"],
            "cpu_runs": cpu, "cpu_median_s": cpu_medians,
            "reference_over_ptc_cpu": cpu_medians["reference"] / cpu_medians["ptc"], "load_before_runs": loads,
            "previous_reference_over_ptc": PREVIOUS}


def main(argv: list[str]) -> int:
    runs = 0
    if "--timing" in argv:
        at = argv.index("--timing")
        runs = int(argv[at + 1])
        argv = argv[:at] + argv[at + 2:]
    descriptor = Path(argv[1]) if len(argv) > 1 else DEFAULT_SET
    start = time.perf_counter()
    ours = characterize_series(read_descriptor(descriptor))
    ours_s = time.perf_counter() - start
    ref, ref_s = reference_results(descriptor)
    theirs = reference_figures(ref)
    summary = ours.summary
    saturation = ours.inputs["saturation_level"]["signal_dn"]
    rows = []
    for key, value in theirs.items():
        if key == "saturation_dn":
            mine, se = saturation, None
        else:
            mine, se = summary[key].value, summary[key].stderr
        sigma = (mine - value) / se if se else None
        rows.append({"quantity": key, "ptc": mine, "ptc_stderr": se, "reference": value, "difference_sigma": sigma,
                     "ptc_flags": [] if key == "saturation_dn" else summary[key].flags})
    levels = ours.inputs["levels"]
    variance = np.array([lv["variance_dn2"] for lv in levels])
    extra = {"reference_gain_on_ptc_levels": reference_gain_on_ptc_levels(levels),
             "saturation_pick_ptc": levels[saturation_index(variance)[0]]["signal_dn"],
             "saturation_pick_last_local_maximum": levels[last_local_maximum(variance)]["signal_dn"],
             "fit": ours.to_dict()["channels"][0]["fit"], "dark_noise_check": ours.stages["checks"][0],
             "exposure_unit": ours.inputs["descriptor"]["exposure_unit_reason"],
             "seconds": {"ptc": ours_s, "reference": ref_s}}
    print(markdown_table(rows))
    print(json.dumps(extra, indent=2))
    out = HERE / "out"
    out.mkdir(exist_ok=True)
    (out / "bench_emva.json").write_text(json.dumps({"rows": rows, **extra}, indent=2) + "\n")
    if runs:
        timed = timing(descriptor, runs)
        (out / "bench_emva_timing.json").write_text(json.dumps(timed, indent=2) + "\n")
        print(f"\ntiming ({runs} interleaved runs each, fresh processes, imports excluded): ptc "
              f"{timed['median_s']['ptc']:.2f} s, emva1288 {timed['median_s']['reference']:.2f} s: emva1288 takes "
              f"{timed['reference_over_ptc']:.2f}× ptc's time (CPU: ptc {timed['cpu_median_s']['ptc']:.2f} s, "
              f"emva1288 {timed['cpu_median_s']['reference']:.2f} s, {timed['reference_over_ptc_cpu']:.2f}×); before: "
              + ", ".join(f"{v:.2f}× {k}" for k, v in PREVIOUS.items()))
    return 0


def markdown_table(rows: list[dict]) -> str:
    """The comparison as a Markdown table."""
    lines = ["| quantity | ptc ± se | reference (emva1288) | difference (ptc σ) | ptc flags |", "|---|---|---|---|---|"]
    for row in rows:
        se = f" ± {row['ptc_stderr']:.3g}" if row["ptc_stderr"] else ""
        sigma = f"{row['difference_sigma']:+.1f}" if row["difference_sigma"] is not None else "—"
        lines.append(f"| `{row['quantity']}` | {row['ptc']:.5g}{se} | {row['reference']:.5g} | {sigma} | "
                     f"{' '.join(row['ptc_flags'])} |")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main(sys.argv))
