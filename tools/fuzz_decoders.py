"""Differential fuzz of the raw decoders: a damaged file read as a burst's first frame by ``--decoder auto``
(flashraw where ptc trusts it) and by ``--decoder libraw`` (the reference) must give the same verdict.

A simulated 300×200 DNG (``ptc simulate``'s ``fullframe-base``, uncompressed or LJ92 tiles) gets one to
sixteen random byte changes (70 % anywhere, 30 % in the first 4 kB: the header), or is cut short (one in
ten); it is read as the first of a two-frame burst with the intact second frame, by both decoders. Each
input is one of:

* ``same``: both give the same frames (pixels bit for bit, FrameInfo but the later frames' timestamps);
* ``both_refused``: both raise InputError;
* ``differ``: both give frames, not the same ones;
* ``auto_refused_only`` / ``libraw_refused_only``: one decoder's verdict is a refusal, the other's frames;
* ``crash``: another exception.

``differ`` and ``libraw_refused_only`` inputs are kept in ``--findings`` (``<kind>-<seed>-<n>.dng``). LibRaw
itself decodes some damaged LJ92 files differently on every call (it fills what it cannot decode from
uninitialised memory): a ``differ`` is flashraw's only when LibRaw's own repeated decodes agree.

Usage::

    python tools/fuzz_decoders.py --seed 1 --inputs 400 --compression lj92 --findings /tmp/ptc-dfuzz
"""

from __future__ import annotations

import argparse
import collections
import random
import tempfile
from pathlib import Path

import numpy as np

from ptc.core.errors import InputError
from ptc.ingest import Overrides
from ptc.ingest.burst import read_burst
from ptc.simulate import load_profile, simulate_burst, write_dng
from ptc.simulate.profiles import resized


def intact_burst(folder: Path, compression: str | None) -> list[str]:
    """Two simulated 300×200 frames written as DNG."""
    frames, _ = simulate_burst(resized(load_profile("fullframe-base"), 300, 200), "smooth", n_frames=2, seed=3)
    paths = [str(folder / f"intact{i}.dng") for i in range(2)]
    for path, frame in zip(paths, frames):
        write_dng(path, frame.pixels, frame.info, compression=compression)
    return paths


def damaged(data: bytes, rng: random.Random) -> bytes:
    """``data`` with random bytes changed, or cut short."""
    out = bytearray(data)
    for _ in range(rng.choice([1, 1, 2, 4, 16])):
        position = rng.randrange(len(out)) if rng.random() < 0.7 else rng.randrange(min(4096, len(out)))
        out[position] = rng.randrange(256)
    return bytes(out[:rng.randrange(len(out))] if rng.random() < 0.1 else out)


def frames_or_refusal(decoder: str, files: list[str]):
    """The burst's (info, pixels) pairs read with ``decoder``, or None when it is refused."""
    try:
        return [(frame.info.with_changes(timestamp=None), frame.pixels) for frame in
                read_burst(files, Overrides(decoder=decoder))]
    except InputError:
        return None


def verdict(ours, reference) -> str:
    """The outcome of one input (module docstring)."""
    if ours is None or reference is None:
        return {(True, True): "both_refused", (True, False): "auto_refused_only",
                (False, True): "libraw_refused_only"}[(ours is None, reference is None)]
    same = len(ours) == len(reference) and all(a[0] == b[0] and np.array_equal(a[1], b[1])
                                               for a, b in zip(ours, reference))
    return "same" if same else "differ"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--inputs", type=int, default=400)
    parser.add_argument("--compression", choices=("lj92", "none"), default="lj92")
    parser.add_argument("--findings", type=Path, default=Path("/tmp/ptc-dfuzz"))
    args = parser.parse_args()
    args.findings.mkdir(parents=True, exist_ok=True)
    rng, outcomes = random.Random(args.seed), collections.Counter()
    with tempfile.TemporaryDirectory() as scratch:
        folder = Path(scratch)
        intact = intact_burst(folder, None if args.compression == "none" else args.compression)
        data, target = Path(intact[0]).read_bytes(), folder / "damaged.dng"
        for index in range(args.inputs):
            mutated = damaged(data, rng)
            target.write_bytes(mutated)
            files = [str(target), intact[1]]
            try:
                outcome = verdict(frames_or_refusal("auto", files), frames_or_refusal("libraw", files))
            except Exception:  # noqa: BLE001 — any other exception is the finding itself
                outcome = "crash"
            outcomes[outcome] += 1
            if outcome in ("differ", "libraw_refused_only", "crash"):
                (args.findings / f"{outcome}-{args.seed}-{index}.dng").write_bytes(mutated)
    print(f"seed {args.seed}, {args.compression}, {args.inputs} inputs: {dict(outcomes)}")


if __name__ == "__main__":
    main()
