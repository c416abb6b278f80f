"""Benchmark ``ptc darkframe`` against Siril (``stack rej s 3 3 -nonorm`` and median) and ccdproc.combine.

Simulates N uint16 FITS darks (astro-cooled profile resized), then runs each tool under /usr/bin/time -v
in turn on the same machine, recording wall time and peak RSS. Results: bench/out/bench_darkframe.json.

    python bench/bench_darkframe.py --width 6000 --height 4000 --frames 30
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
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


def timed(command: list[str], cwd: str | None = None) -> dict:
    """Wall seconds and peak RSS (GiB) of one run under /usr/bin/time -v."""
    result = subprocess.run(["/usr/bin/time", "-v", *command], cwd=cwd, capture_output=True, text=True)
    wall = re.search(r"Elapsed \(wall clock\) time.*: (?:(\d+):)?(\d+):([\d.]+)", result.stderr)
    rss = re.search(r"Maximum resident set size \(kbytes\): (\d+)", result.stderr)
    hours, minutes, seconds = (float(g or 0) for g in wall.groups())
    return {"command": " ".join(command), "exit": result.returncode, "wall_s": round(hours * 3600 + minutes * 60 + seconds, 2),
            "peak_rss_gib": round(int(rss.group(1)) / 2 ** 20, 3),
            "stderr_tail": result.stderr.splitlines()[-25:-23] if result.returncode else []}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=6000)
    parser.add_argument("--height", type=int, default=4000)
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--skip-ccdproc", action="store_true")
    args = parser.parse_args()
    OUT.mkdir(exist_ok=True)
    # the subcommand module itself, so the benchmark runs whether or not `ptc darkframe` is registered
    ptc_darkframe = [sys.executable, "-c", "from ptc.cli.darkframe import command; command()"]
    with tempfile.TemporaryDirectory(prefix="bench-dark-") as tmp:
        folder = Path(tmp)
        paths = simulate(folder, args.width, args.height, args.frames)
        results = folder / "results"  # outside the sequence folder: Siril's `link` takes every FITS there
        results.mkdir()
        runs = {}
        for method in ("sigma-clip", "median", "winsorized", "mean"):
            runs[f"ptc {method}"] = timed([*ptc_darkframe, *paths, "-o", str(results / f"ptc_{method}.fits"),
                                           "--method", method, "-q", "--scratch-dir", tmp])
        if shutil.which("siril-cli"):
            script = folder / "stack.ssf"
            script.write_text("requires 1.0.0\nlink dark -out=seq\n")  # symlinks raw_* as seq/dark_*: not timed
            subprocess.run(["siril-cli", "-s", str(script), "-d", tmp], capture_output=True)
            for name, line in (("siril sigma-clip", "stack dark_ rej s 3 3 -nonorm -out=siril_sigma"),
                               ("siril median", "stack dark_ median -nonorm -out=siril_median")):
                script.write_text(f"requires 1.0.0\ncd seq\n{line}\n")
                runs[name] = timed(["siril-cli", "-s", str(script), "-d", tmp])
        if not args.skip_ccdproc:
            for name in ("sigma-clip", "median"):
                runs[f"ccdproc {name}"] = timed([sys.executable, "-c", CCDPROC, tmp, name, str(results / f"cc_{name}.fits")])
        result = {"width": args.width, "height": args.height, "frames": args.frames, "cpus": os.cpu_count(), "runs": runs}
    (OUT / "bench_darkframe.json").write_text(json.dumps(result, indent=2) + "\n")
    for name, run in runs.items():
        print(f"{name:22s} {run['wall_s']:8.2f} s  {run['peak_rss_gib']:6.2f} GiB  exit {run['exit']}")


if __name__ == "__main__":
    main()
