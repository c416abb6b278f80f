"""Calibrate the noise_filtered threshold: the neighbour-correlation excess on clean simulated bursts.

Runs every shipped profile at several sizes and frame counts (with and without illumination drift)
and prints the excess, its standard error and z; then raw-NR bursts of a few strengths. The threshold
of :class:`ptc.estimate.correlation.CorrelationParameters` must lie above every clean value and below
every filtered one. Usage: ``python tools/calibrate_noise_filtered.py``.
"""

from __future__ import annotations

import itertools

from ptc.accumulate.burst import accumulate
from ptc.estimate.correlation import neighbour_correlation
from ptc.simulate import load_profile, profile_names, simulate_burst
from ptc.simulate.firmware import Firmware
from ptc.simulate.profiles import resized

SIZES = ((64, 48), (256, 192), (640, 480))
FRAMES = (4, 16, 64)


def excess(profile, n_frames, seed, drift=0.0, firmware=Firmware()):
    frames, _ = simulate_burst(profile, "ramp", n_frames, seed, drift, firmware=firmware)
    c = neighbour_correlation(accumulate(frames).probe)
    return c.combined, c.combined_stderr


def main() -> None:
    worst_value = worst_z = 0.0
    for name, (w, h), n, drift in itertools.product(profile_names(), SIZES, FRAMES, (0.0, 0.003)):
        value, se = excess(resized(load_profile(name), w, h), n, seed=n + w, drift=drift)
        worst_value, worst_z = max(worst_value, value), max(worst_z, value / se)
        print(f"clean {name:20s} {w}x{h} N={n:2d} drift={drift:g}: excess {value:+.4f} ± {se:.4f} (z {value / se:+.2f})")
    print(f"clean: largest excess {worst_value:.4f}, largest z {worst_z:.2f}")
    for name, weight, n in itertools.product(("fullframe-base", "phone-high-iso"), (0.1, 0.2, 0.5), (4, 16)):
        value, se = excess(resized(load_profile(name), 256, 192), n, seed=1, firmware=Firmware(raw_nr=weight))
        print(f"raw NR {name:20s} w={weight:g} N={n:2d}: excess {value:+.4f} ± {se:.4f} (z {value / se:+.1f})")


if __name__ == "__main__":
    main()
