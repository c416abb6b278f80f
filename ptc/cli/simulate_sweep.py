"""``ptc simulate --sweep``: one burst per ISO of the simulated sweep camera, each with its truth.

Writes ``FOLDER/iso00100/frame_0000.dng …`` and ``FOLDER/iso00100/truth.json`` per ISO, and the
sweep's own truth (switch ISO, digital ISOs, unity-gain ISO, ...) as ``FOLDER/truth.json``.
"""

from __future__ import annotations

import json
from pathlib import Path

from ptc.core.atomic import write_atomically
from ptc.simulate import Profile, write_dng
from ptc.simulate.sweep import default_camera, simulate_iso, sweep_truth

ISO_FOLDER = "iso{:05d}"


def write_sweep(sensor: Profile, folder: Path, n_frames: int, seed: int, isos: tuple[float, ...],
                force: bool, progress) -> int:
    """Write the sweep into ``folder`` (already prepared); returns the number of frames written."""
    camera = default_camera(sensor.width, sensor.height, isos, sensor)
    truths = []
    for iso in camera.isos:
        frames, truth = simulate_iso(camera, iso, n_frames, seed)
        sub = folder / ISO_FOLDER.format(round(iso))
        sub.mkdir(exist_ok=True)
        for index, frame in enumerate(frames):
            write_dng(sub / f"frame_{index:04d}.dng", frame.pixels, frame.info, force=force)
            progress.update()
        write_atomically(sub / "truth.json", json.dumps(truth.to_dict(), indent=2) + "\n", force=force)
        truths.append(truth)
    text = json.dumps(sweep_truth(camera, truths).to_dict(), indent=2) + "\n"
    write_atomically(folder / "truth.json", text, force=force)
    return n_frames * len(camera.isos)
