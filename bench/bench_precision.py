"""Benchmark ``ptc fit --precision`` on the 16-frame 24 MP burst: run time against achieved error.

Uses the uncompressed (``plain``) burst that ``bench/bench_fit.py`` simulates into ``--workdir`` (run that first). Each target
runs in its own process under ``/usr/bin/time -v`` (peak RSS), files already in the page cache.
Writes a Markdown table to stdout and, with ``--docs``, docs/precision.md.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
FOLDER = "fullframe-base-6000x4000-smooth-plain-seed0"  # bench_fit.burst_folder(workdir, "plain")
TARGETS = (None, 0.001, 0.0002, 0.0001)

CHILD = """
import json, sys, time
from ptc.characterize.burst import Parameters, characterize_files
paths, target = json.loads(sys.argv[1]), json.loads(sys.argv[2])
for p in paths:
    open(p, "rb").read()
start = time.perf_counter()
result = characterize_files(paths, params=Parameters(precision=target))
seconds = time.perf_counter() - start
gain = result.summary["gain_e_per_dn"]
print(json.dumps({"seconds": seconds, "gain": gain.value, "gain_stderr": gain.stderr,
                  "precision": result.inputs["precision"]}))
"""


def run(paths: list[str], target: float | None) -> dict:
    """One measurement in a child process: ptc's own timing, and its peak RSS from /usr/bin/time."""
    proc = subprocess.run(["/usr/bin/time", "-v", sys.executable, "-c", CHILD, json.dumps(paths), json.dumps(target)],
                          capture_output=True, text=True, check=True)
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    out["peak_rss_mb"] = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", proc.stderr).group(1)) / 1024
    return out


def table(rows: list[tuple[float | None, dict]], truth_gain: float) -> str:
    """The Markdown table of targets, frames used, time, errors and memory."""
    lines = ["| target (rel. gain error) | frames used | run time s | achieved rel. stderr | abs. error vs truth | peak RSS MB |",
             "|---|---:|---:|---:|---:|---:|"]
    for target, r in rows:
        error = abs(r["gain"] / truth_gain - 1)
        lines.append(f"| {'none (all frames)' if target is None else f'{100 * target:.3f} %'} | "
                     f"{r['precision']['frames_used']} | {r['seconds']:.2f} | {100 * r['gain_stderr'] / r['gain']:.4f} % | "
                     f"{100 * error:.4f} % | {r['peak_rss_mb']:.0f} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/ptc-bench"))
    parser.add_argument("--docs", type=Path, default=None, help="write this Markdown report")
    args = parser.parse_args()
    folder = args.workdir / FOLDER
    paths = sorted(str(p) for p in folder.glob("frame_*.dng"))
    truth = json.loads((folder / "truth.json").read_text())
    rows = [(t, run(paths, t)) for t in TARGETS]
    text = table(rows, truth["gain_e_per_dn"])
    print(text)
    if args.docs:
        with tempfile.NamedTemporaryFile("w", dir=args.docs.parent, delete=False, suffix=".tmp") as handle:
            handle.write(f"# `ptc fit --precision` on 16 frames × 24 MP (smooth scene, uncompressed DNG)\n\nCommand: `python bench/bench_precision.py "
                         f"--docs {args.docs}` (one run each; same machine and burst as docs/benchmarks.md).\n\n"
                         f"{text}\n\nThe target is the gain's relative standard error. After the first frame ptc predicts "
                         f"the frames it needs from the bound √(2/((N−1)·P)) (P = well-exposed pixels, ×1.15 margin), "
                         f"reads them, fits, and reads more only if the achieved error is still above the target. "
                         f"A 24 MP ramp holds so many pixels that two frames already give about 0.03 %; the time "
                         f"left at two frames is the fixed cost (first-frame LibRaw decode proving the strip path, "
                         f"shift measurement, estimate and fit).\n")
        Path(handle.name).replace(args.docs)


if __name__ == "__main__":
    main()
