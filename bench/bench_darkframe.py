"""Benchmark ``ptc darkframe`` against Siril (``stack … rej s|w 3 3 -nonorm``, median) and ccdproc.combine.

Simulates N uint16 FITS darks (astro-cooled profile resized; kept in ``--cache`` for later runs), warms ptc
up (each method once on small darks, untimed: a fresh install compiles its numba kernels once), then
runs each tool under /usr/bin/time -v on the same machine (``--repeats`` interleaved rounds: every ptc and
Siril command once per round; ccdproc once), recording wall time, CPU time, peak RSS and the load average before each run, and compares
the masters (ptc against Siril's and ccdproc's, in DN). Results: ``--out``/bench_darkframe_WxH.json (default
bench/out) and a Markdown table on stdout (docs/benchmarks.md is written by bench_fit.py, not here). Hold the benchmark lock so runs of different benchmarks do not overlap:

    flock /tmp/ptc-bench.lock python bench/bench_darkframe.py --cache /tmp/ptc-darkbench
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent / "out"
CCDPROC = """
import glob, sys
from ccdproc import combine
files = sorted(glob.glob(sys.argv[1] + '/raw_*.fit'))
kw = dict(method='median') if sys.argv[2] == 'median' else dict(method='average', sigma_clip=True)
combine(files, output_file=sys.argv[3], unit='adu', mem_limit=16e9, **kw)
"""
PTC_METHODS = ("sigma-clip", "median", "winsorized")  # the methods Siril has; ``--with-mean`` adds ptc's mean
SIRIL_METHODS = {"sigma-clip": "rej s 3 3", "median": "median", "winsorized": "rej w 3 3"}
SIRIL_SCALE = 65535.0  # Siril writes 16-bit data stacked as float32 in [0, 1]
#: ptc's wall time over Siril's per method before issue 16 (30 frames, medians; 24 MP: docs/benchmarks.md of
#: 2026-12-12, 12 MP: issue 16's one run each).
PREVIOUS_RATIO = {(6000, 4000): {"sigma-clip": 0.93, "median": 0.78, "winsorized": 1.25},
                  (4000, 3000): {"sigma-clip": 0.94, "median": 1.38, "winsorized": 1.35}}
#: ptc's wall time over Siril's in the last quiet-machine ``make bench`` (session 4, 2026-12-18 12:09–12:11 UTC,
#: load 1.2–1.6, 2 rounds, commit 6414ef6).
LAST_RATIO = {(4000, 3000): {"sigma-clip": 0.96, "median": 0.80, "winsorized": 1.01},
              (6000, 4000): {"sigma-clip": 0.68, "median": 0.58, "winsorized": 0.79}}


def simulate(folder: Path, width: int, height: int, frames: int) -> list[str]:
    """N darks as uint16 FITS ``raw_00001.fit`` …; returns their paths."""
    from astropy.io import fits

    from ptc.simulate import load_profile, simulate_burst
    from ptc.simulate.profiles import resized

    burst, _ = simulate_burst(resized(load_profile("astro-cooled"), width, height), "dark", n_frames=frames, seed=1)
    paths = []
    for i, frame in enumerate(burst):
        path = folder / f"raw_{i + 1:05d}.fit"
        hdu = fits.PrimaryHDU(frame.pixels)
        hdu.header.update(EXPTIME=120.0, **{"CCD-TEMP": -10.0}, GAIN=100, BLKLEVEL=500, IMAGETYP="Dark")
        hdu.writeto(path)
        paths.append(str(path))
    return paths


def cached_darks(folder: Path, width: int, height: int, frames: int) -> list[str]:
    """The darks in ``folder`` if it holds exactly ``frames`` of this size (from an earlier run), else new ones."""
    from astropy.io import fits

    folder.mkdir(parents=True, exist_ok=True)
    paths = sorted(str(p) for p in folder.glob("raw_*.fit"))
    if len(paths) == frames and all((fits.getheader(p)["NAXIS1"], fits.getheader(p)["NAXIS2"]) == (width, height)
                                    for p in (paths[0], paths[-1])):
        return paths
    for path in paths:
        os.remove(path)
    return simulate(folder, width, height, frames)


def warm_up(ptc_darkframe: list[str], work: Path, methods) -> None:
    """Run each method once on 5 small darks, untimed: the first run after an install compiles ptc's numba kernels
    into their cache (seconds), which every later run loads; the timed rounds measure those later runs."""
    from astropy.io import fits

    folder = work / "warm"
    folder.mkdir()
    rng = np.random.default_rng(0)
    paths = []
    for i in range(5):
        paths.append(str(folder / f"warm_{i}.fit"))
        hdu = fits.PrimaryHDU(rng.integers(400, 600, (64, 96)).astype(np.uint16))
        hdu.header.update(EXPTIME=120.0, IMAGETYP="Dark")
        hdu.writeto(paths[-1])
    for method in methods:
        subprocess.run([*ptc_darkframe, *paths, "-o", str(folder / f"{method}.fits"), "--method", method, "-q",
                        "--force"], capture_output=True, check=True)


def timed(command: list[str], cwd: str | None = None) -> dict:
    """Wall seconds, CPU seconds and peak RSS (GiB) of one run under /usr/bin/time -v, and the load before it."""
    load = os.getloadavg()[0]
    result = subprocess.run(["/usr/bin/time", "-v", *command], cwd=cwd, capture_output=True, text=True)
    wall = re.search(r"Elapsed \(wall clock\) time.*: (?:(\d+):)?(\d+):([\d.]+)", result.stderr)
    hours, minutes, seconds = (float(g or 0) for g in wall.groups())
    cpu = sum(float(re.search(rf"{kind} time \(seconds\): ([\d.]+)", result.stderr).group(1)) for kind in ("User", "System"))
    rss = re.search(r"Maximum resident set size \(kbytes\): (\d+)", result.stderr)
    return {"exit": result.returncode, "wall_s": round(hours * 3600 + minutes * 60 + seconds, 2),
            "cpu_s": round(cpu, 2), "peak_rss_gib": round(int(rss.group(1)) / 2 ** 20, 3), "load_before": load,
            "stderr_tail": result.stderr.splitlines()[-25:-23] if result.returncode else []}


def interleaved(commands: dict[str, list[str]], repeats: int) -> dict[str, dict]:
    """Each command ``repeats`` times, in rounds (every command once per round, in the given order, so that
    ptc and Siril see the same machine load): per command every run, the median and best wall time."""
    runs: dict[str, list[dict]] = {name: [] for name in commands}
    for _ in range(repeats):
        for name, command in commands.items():
            runs[name].append(timed(command))
    return {name: summary(commands[name], rows) for name, rows in runs.items()}


def summary(command: list[str], runs: list[dict]) -> dict:
    """Every run of a command, its median and best wall time, peak RSS and worst exit code."""
    walls = [r["wall_s"] for r in runs]
    return {"command": " ".join(command), "runs": runs, "wall_median_s": statistics.median(walls),
            "wall_best_s": min(walls), "peak_rss_gib": max(r["peak_rss_gib"] for r in runs),
            "exit": max(r["exit"] for r in runs)}


def difference_dn(ptc_path: Path, other_path: Path, scale: float = 1.0) -> dict:
    """Largest and 99.99th-percentile |ptc − other·scale| (DN) between two masters, and the share above 0.01 DN."""
    from astropy.io import fits

    if not (ptc_path.exists() and other_path.exists()):
        return {}
    diff = np.abs(fits.getdata(ptc_path).astype(np.float64) - fits.getdata(other_path).astype(np.float64) * scale)
    return {"max_dn": float(np.nanmax(diff)), "p9999_dn": float(np.nanpercentile(diff, 99.99)),
            "share_above_0.01_dn": float(np.mean(diff > 0.01))}


def machine() -> dict:
    """CPU model, count, memory, OS and tool versions of this machine."""
    cpu = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                if line.startswith("model name")), platform.processor())
    memory_kib = int(re.search(r"MemTotal:\s+(\d+)", Path("/proc/meminfo").read_text()).group(1))
    siril = subprocess.run(["siril-cli", "--version"], capture_output=True, text=True).stdout.strip() \
        if shutil.which("siril-cli") else None
    return {"cpu": cpu, "cpus": os.cpu_count(), "memory_gib": round(memory_kib / 2 ** 20, 1),
            "os": platform.platform(), "python": platform.python_version(), "numpy": np.__version__, "siril": siril}


def markdown(result: dict) -> str:
    """The timing table of a result, and ptc's time over Siril's per method (now and before), for the docs."""
    lines = [f"{result['frames']} × {result['width']}×{result['height']}:", "",
             "| tool, method | wall s (median of runs) | best s | CPU s | peak RSS GiB | runs | load before |",
             "|---|---:|---:|---:|---:|---:|---|"]
    for name, run in result["runs"].items():
        cpu = statistics.median(r["cpu_s"] for r in run["runs"])
        loads = ", ".join(f"{r['load_before']:.2f}" for r in run["runs"])
        failed = f" (exit {run['exit']})" if run["exit"] else ""
        lines.append(f"| {name}{failed} | {run['wall_median_s']:.2f} | {run['wall_best_s']:.2f} | {cpu:.2f} | "
                     f"{run['peak_rss_gib']:.2f} | {len(run['runs'])} | {loads} |")
    size = (result["width"], result["height"])
    previous, last = PREVIOUS_RATIO.get(size, {}), LAST_RATIO.get(size, {})
    lines += ["", "| method | ptc ÷ Siril, wall (medians) | target ≤ 1 | ptc ÷ Siril, CPU (medians) | "
                  "last run (session 4, quiet) | before issue 16 |", "|---|---:|---|---:|---:|---:|"]
    for method in SIRIL_METHODS:
        ours, theirs = result["runs"].get(f"ptc {method}"), result["runs"].get(f"siril {method}")
        if ours and theirs:
            r = ours["wall_median_s"] / theirs["wall_median_s"]
            cpu = (statistics.median(x["cpu_s"] for x in ours["runs"])
                   / statistics.median(x["cpu_s"] for x in theirs["runs"]))
            before, earlier = (f"{table[method]:.2f}" if method in table else "–" for table in (previous, last))
            lines.append(f"| {method} | {r:.2f} | {'met' if r <= 1 else 'NOT met'} | {cpu:.2f} | {earlier} | {before} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=6000)
    parser.add_argument("--height", type=int, default=4000)
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--repeats", type=int, default=3, help="runs of each ptc and Siril row (ccdproc: one)")
    parser.add_argument("--cache", type=Path, default=None, help="folder keeping the simulated darks between runs")
    parser.add_argument("--skip-ccdproc", action="store_true")
    parser.add_argument("--with-mean", action="store_true", help="time ptc's mean too (Siril has no match)")
    parser.add_argument("--out", type=Path, default=OUT, help="folder of the result JSON (default bench/out)")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    ptc_darkframe = [sys.executable, "-c", "from ptc.entry import run; run()", "darkframe"]  # what `ptc` runs
    started = datetime.datetime.now(datetime.timezone.utc)
    with tempfile.TemporaryDirectory(prefix="bench-dark-") as tmp:
        work = Path(tmp)
        darks = args.cache or work / "darks"
        paths = cached_darks(darks, args.width, args.height, args.frames)
        results = work / "results"  # outside the sequence folder: Siril's `link` takes every FITS there
        results.mkdir()
        commands = {f"ptc {method}": [*ptc_darkframe, *paths, "-o", str(results / f"ptc_{method}.fits"),
                                      "--method", method, "-q", "--force"]
                    for method in PTC_METHODS + (("mean",) if args.with_mean else ())}
        if shutil.which("siril-cli"):
            script = work / "stack.ssf"
            script.write_text(f"requires 1.0.0\ncd {darks}\nlink dark -out={work / 'seq'}\n")  # symlinks: not timed
            subprocess.run(["siril-cli", "-s", str(script), "-d", tmp], capture_output=True)
            for method, rule in SIRIL_METHODS.items():
                one = work / f"stack_{method}.ssf"
                one.write_text(f"requires 1.0.0\ncd seq\nstack dark_ {rule} -nonorm -out={results / f'siril_{method}'}\n")
                commands[f"siril {method}"] = ["siril-cli", "-s", str(one), "-d", tmp]
        warm_up(ptc_darkframe, work, PTC_METHODS)
        order = [name for method in (*PTC_METHODS, "mean") for name in (f"ptc {method}", f"siril {method}")
                 if name in commands]
        runs = interleaved({name: commands[name] for name in order}, args.repeats)
        if not args.skip_ccdproc:
            for method in ("sigma-clip", "median"):
                command = [sys.executable, "-c", CCDPROC, str(darks), method, str(results / f"cc_{method}.fits")]
                runs[f"ccdproc {method}"] = summary(command, [timed(command)])
        agreement = {f"ptc {m} − siril {m}": difference_dn(results / f"ptc_{m}.fits", results / f"siril_{m}.fit",
                                                           SIRIL_SCALE) for m in SIRIL_METHODS}
        agreement["ptc median − ccdproc median"] = difference_dn(results / "ptc_median.fits", results / "cc_median.fits")
        agreement["ptc sigma-clip − ccdproc sigma-clip"] = difference_dn(results / "ptc_sigma-clip.fits",
                                                                         results / "cc_sigma-clip.fits")
    result = {"width": args.width, "height": args.height, "frames": args.frames, "machine": machine(),
              "started_utc": started.isoformat(timespec="seconds"),
              "finished_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
              "page_cache": "warm: every tool reads the same cached files", "runs": runs, "agreement": agreement}
    (args.out / f"bench_darkframe_{args.width}x{args.height}.json").write_text(json.dumps(result, indent=2) + "\n")
    print(markdown(result))
    for name, diff in agreement.items():
        print(f"{name}: {diff}")


if __name__ == "__main__":
    main()
