"""Which ``ptc darkframe`` method gives the best master: mean squared error against the noiseless truth.

    python bench/bench_darkframe_mse.py [--seeds 4] [--size 256]

Simulated uint16 darks of the ``astro-cooled`` profile (``--size`` × ``--size`` px, its dark current, DSNU
and hot pixels), N = 5, 10 and 30 frames, each without and with cosmic rays (a fraction
``COSMIC_FRACTION`` of each frame's pixels hit, amplitudes uniform in ``COSMIC_DN``), ``--seeds`` seeds.
For every method the master's MSE against the truth (the expected dark, DN) over the pixels that are not
hot, in units of the ideal σ²/N (the variance of the mean of N clean values): 1.00 is the mean of clean
data, the best any unbiased combination can do. Prints a Markdown table (mean over seeds, and the worst
seed) and writes ``bench/out/bench_darkframe_mse.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ptc.astro.combine import METHODS, CombineParameters, combine_stack
from ptc.simulate import load_profile, sensor_pattern, simulate_burst
from ptc.simulate.capture import dark_electrons
from ptc.simulate.profiles import resized

OUT = Path(__file__).resolve().parent / "out"
FRAMES = (5, 10, 30)
COSMIC_FRACTION = 5e-4  # of each frame's pixels
COSMIC_DN = (100.0, 5000.0)


def darks(n: int, seed: int, size: int, cosmics: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(stack uint16 (N, size, size), truth DN, mask of the pixels that are not hot, σ DN of one clean value)."""
    profile = resized(load_profile("astro-cooled"), size, size)
    frames, _ = simulate_burst(profile, "dark", n_frames=n, seed=seed)
    stack = np.stack([f.pixels for f in frames]).astype(np.float64)
    pattern = sensor_pattern(profile, seed)
    truth = dark_electrons(profile, pattern) / profile.gain_e_per_dn + profile.black_level_dn
    if cosmics:
        rng = np.random.default_rng(seed + 1000)
        hits = rng.random(stack.shape) < COSMIC_FRACTION
        stack[hits] += rng.uniform(*COSMIC_DN, int(hits.sum()))
    stack = np.clip(np.round(stack), 0, profile.white_level_dn).astype(np.uint16)
    normal = np.ones(truth.shape, bool)
    normal[tuple(pattern.hot_pixels.T)] = False
    dark_e = dark_electrons(profile, pattern)[normal].mean()
    sigma = float(np.sqrt((profile.read_noise_e ** 2 + dark_e) / profile.gain_e_per_dn ** 2 + 1 / 12))
    return stack, truth, normal, sigma


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--size", type=int, default=256)
    args = parser.parse_args()
    rows = []
    for cosmics in (False, True):
        for n in FRAMES:
            scores: dict[str, list[float]] = {m: [] for m in METHODS}
            for seed in range(args.seeds):
                stack, truth, normal, sigma = darks(n, seed, args.size, cosmics)
                for method in METHODS:
                    master, _ = combine_stack(stack, CombineParameters(method=method))
                    mse = float(np.mean((master[normal].astype(np.float64) - truth[normal]) ** 2))
                    scores[method].append(mse / (sigma ** 2 / n))
            rows.append({"cosmics": cosmics, "n": n, **{m: {"mean": float(np.mean(v)), "worst": float(np.max(v))}
                                                        for m, v in scores.items()}})
    lines = ["| cosmic rays | N | " + " | ".join(METHODS) + " |", "|---|---:|" + "---:|" * len(METHODS)]
    for row in rows:
        best = min(METHODS, key=lambda m: row[m]["mean"])
        cells = [f"{'**' if m == best else ''}{row[m]['mean']:.3f}{'**' if m == best else ''} "
                 f"({row[m]['worst']:.3f})" for m in METHODS]
        lines.append(f"| {'yes' if row['cosmics'] else 'no'} | {row['n']} | " + " | ".join(cells) + " |")
    print("MSE against the truth in units of σ²/N, mean over seeds (worst seed); best per row in bold\n")
    print("\n".join(lines))
    OUT.mkdir(exist_ok=True)
    (OUT / "bench_darkframe_mse.json").write_text(json.dumps({"seeds": args.seeds, "size": args.size,
                                                              "cosmic_fraction": COSMIC_FRACTION,
                                                              "cosmic_dn": COSMIC_DN, "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
