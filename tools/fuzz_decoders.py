"""Differential fuzz of the raw decoders: a damaged file read in a burst by ``--decoder auto`` (flashraw where
ptc trusts it, every LJ92 frame's streams checked: ptc.ingest.lj92_check) and by ``--decoder libraw``
(the reference).

A simulated DNG (``ptc simulate``'s ``fullframe-base``, 300×200 or ``--size``, uncompressed or LJ92 tiles of
256 × 256: 300×200 has 2, 1100×600 15, which the check walks side by side, 8 at a time) gets one to
sixteen random byte changes (70 % anywhere, 30 % in the first 4 kB: the header), or is cut short (one in
ten); it is read as the first frame of a two-frame burst (the intact second frame after it) and as the
later frame (after the intact other frame), by both decoders. Each input and position is one of:

* ``same``: both give the same frames (pixels bit for bit, FrameInfo but the later frames' timestamps);
* ``both_refused``: both raise InputError;
* ``differ``: both give frames, not the same ones;
* ``auto_refused_only`` / ``libraw_refused_only``: one decoder's verdict is a refusal, the other's frames;
* ``crash``: another exception.

and, for each decoder, what became of the damaged frame against the intact file's pixels: ``refused``,
``named`` (read, and a ``stream_inconsistent`` finding names it), ``right`` (its pixels are the intact
file's) or ``silently_wrong`` (other pixels, nothing said). ``check_caught`` counts the inputs the LJ92
stream check finds damaged, ``libraw_refuses`` those LibRaw refuses on its own.

``differ``, ``libraw_refused_only`` and ``crash`` inputs are kept in ``--findings``
(``<kind>-<seed>-<n>-<position>.dng``). LibRaw itself decodes some damaged LJ92 files differently on every
call (it fills what it cannot decode from uninitialised memory).

Usage::

    python tools/fuzz_decoders.py --seed 1 --inputs 400 --compression lj92 --findings /tmp/ptc-dfuzz
    python tools/fuzz_decoders.py --seed 2 --inputs 100 --size 1100x600
"""

from __future__ import annotations

import argparse
import collections
import random
import tempfile
from pathlib import Path

import numpy as np

from ptc.core.errors import InputError
from ptc.ingest import Overrides, read_frame
from ptc.ingest.burst import read_burst
from ptc.ingest.lj92_check import stream_problem
from ptc.simulate import load_profile, simulate_burst, write_dng
from ptc.simulate.profiles import resized


def intact_burst(folder: Path, compression: str | None, size: tuple[int, int] = (300, 200)) -> list[str]:
    """Two simulated frames of ``size`` (width, height; px) written as DNG."""
    frames, _ = simulate_burst(resized(load_profile("fullframe-base"), *size), "smooth", n_frames=2, seed=3)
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


def frames_or_refusal(decoder: str, files: list[str]) -> tuple[list | None, set[str]]:
    """The burst's (info, pixels) pairs read with ``decoder`` (None when it is refused), and the files its
    ``stream_inconsistent`` findings name."""
    named: set[str] = set()
    try:
        frames = [(frame.info.with_changes(timestamp=None), frame.pixels) for frame in
                  read_burst(files, Overrides(decoder=decoder),
                             on_finding=lambda finding: named.add(finding.evidence["path"]))]
    except InputError:
        return None, named
    return frames, named


def verdict(ours, reference) -> str:
    """The outcome of one input (module docstring)."""
    if ours is None or reference is None:
        return {(True, True): "both_refused", (True, False): "auto_refused_only",
                (False, True): "libraw_refused_only"}[(ours is None, reference is None)]
    same = len(ours) == len(reference) and all(a[0] == b[0] and np.array_equal(a[1], b[1])
                                               for a, b in zip(ours, reference))
    return "same" if same else "differ"


def fate(frames, named: set[str], target: str, index: int, truth: np.ndarray) -> str:
    """What became of the damaged frame (``index`` in the burst) against the intact file's pixels ``truth``."""
    if frames is None:
        return "refused"
    if target in named:
        return "named"
    return "right" if np.array_equal(frames[index][1], truth) else "silently_wrong"


def stream_caught(path: str) -> bool:
    """Whether the LJ92 stream check finds ``path`` damaged (False for a file it does not apply to)."""
    try:
        return stream_problem(path) is not None
    except LookupError:
        return False


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--inputs", type=int, default=400)
    parser.add_argument("--compression", choices=("lj92", "none"), default="lj92")
    parser.add_argument("--findings", type=Path, default=Path("/tmp/ptc-dfuzz"))
    parser.add_argument("--size", default="300x200", help="width x height of the simulated frames (px)")
    args = parser.parse_args()
    size = tuple(int(n) for n in args.size.lower().split("x"))
    args.findings.mkdir(parents=True, exist_ok=True)
    rng = random.Random(args.seed)
    outcomes = {position: collections.Counter() for position in ("first", "later")}
    fates = {(position, decoder): collections.Counter() for position in outcomes for decoder in ("auto", "libraw")}
    with tempfile.TemporaryDirectory() as scratch:
        folder = Path(scratch)
        intact = intact_burst(folder, None if args.compression == "none" else args.compression, size)
        data, target = Path(intact[0]).read_bytes(), folder / "damaged.dng"
        truth = read_frame(intact[0], Overrides(decoder="libraw")).pixels
        caught = refused = 0
        for index in range(args.inputs):
            mutated = damaged(data, rng)
            target.write_bytes(mutated)
            caught += args.compression == "lj92" and stream_caught(str(target))
            refused += libraw_refuses(str(target))
            for position, files, at in (("first", [str(target), intact[1]], 0), ("later", [intact[1], str(target)], 1)):
                try:
                    (ours, named), (reference, _) = frames_or_refusal("auto", files), frames_or_refusal("libraw", files)
                    outcome = verdict(ours, reference)
                    fates[position, "auto"][fate(ours, named, str(target), at, truth)] += 1
                    fates[position, "libraw"][fate(reference, set(), str(target), at, truth)] += 1
                except Exception:  # noqa: BLE001 — any other exception is the finding itself
                    outcome = "crash"
                outcomes[position][outcome] += 1
                if outcome in ("differ", "libraw_refused_only", "crash"):
                    (args.findings / f"{outcome}-{args.seed}-{index}-{position}.dng").write_bytes(mutated)
    print(f"seed {args.seed}, {args.compression} {args.size}, {args.inputs} damaged inputs: the LJ92 stream check catches {caught}, "
          f"LibRaw refuses {refused}")
    for position in outcomes:
        print(f"  as the {position} frame: {dict(outcomes[position])}")
        for decoder in ("auto", "libraw"):
            print(f"    --decoder {decoder}: {dict(fates[position, decoder])}")


def libraw_refuses(path: str) -> bool:
    """Whether LibRaw alone refuses ``path``."""
    try:
        read_frame(path, Overrides(decoder="libraw"))
    except InputError:
        return True
    return False


if __name__ == "__main__":
    main()
