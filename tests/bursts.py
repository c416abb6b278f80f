"""Small simulated DNG bursts written for tests that need files on disk."""

from pathlib import Path

from ptc.simulate import load_profile, simulate_burst, write_dng
from ptc.simulate.profiles import resized


def write_burst(folder: Path, n=4, width=128, height=96, seed=0, prefix="f", **changes) -> list[Path]:
    """``n`` frames of a phone-base ramp, ``width`` × ``height`` px (profile fields overridden by
    ``changes``), written as ``{prefix}00.dng`` … into ``folder``; returns their paths."""
    folder.mkdir(parents=True, exist_ok=True)
    profile = resized(load_profile("phone-base"), width, height)
    if changes:
        profile = type(profile)(**{**profile.__dict__, **changes})
    paths = []
    for i, frame in enumerate(simulate_burst(profile, "ramp", n_frames=n, seed=seed)[0]):
        path = folder / f"{prefix}{i:02d}.dng"
        write_dng(path, frame.pixels, frame.info)
        paths.append(path)
    return paths
