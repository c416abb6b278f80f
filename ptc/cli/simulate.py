"""``ptc simulate``: write a simulated raw burst (DNG frames) and its truth.json to a folder."""

from __future__ import annotations

from pathlib import Path

import click

from ptc.cli.common import handle_errors, progress_bar, say
from ptc.core.atomic import write_atomically
from ptc.core.errors import InputError
from ptc.core.printable import printable
from ptc.simulate import SCENES, load_profile, simulate_burst, write_dng
from ptc.simulate.firmware import Firmware
from ptc.simulate.profiles import resized

FRAME_NAME = "frame_{:04d}.dng"
#: LibRaw refuses raws of fewer pixels a side than this ("not a raw format LibRaw can decode").
MIN_DNG_SIDE_PX = 22
TRUTH_NAME = "truth.json"


def parse_isos(text: str) -> tuple[float, ...]:
    """``"100,200,400"`` → (100.0, 200.0, 400.0), sorted; anything else is a usage error."""
    try:
        isos = tuple(sorted({float(word) for word in text.split(",") if word.strip()}))
    except ValueError:
        raise click.BadParameter(f"{text!r} is not a comma-separated list of ISOs", param_hint="--isos") from None
    if len(isos) < 2 or min(isos) <= 0:
        raise click.BadParameter("give at least two positive ISOs", param_hint="--isos")
    return isos


def prepare_folder(folder: Path, force: bool) -> None:
    """Create ``folder``; refuse one that holds files unless ``force``."""
    if folder.exists() and not folder.is_dir():
        raise InputError(str(folder), "exists and is not a folder")
    if folder.is_dir() and any(folder.iterdir()) and not force:
        raise InputError(str(folder), "is not empty (use --force to write into it)")
    folder.mkdir(parents=True, exist_ok=True)


def parse_dropout(text: str | None) -> tuple[int | None, tuple[int, int]]:
    """``FRAME:START:STOP`` as (frame, (start, stop)); (None, (0, 0)) for None."""
    if text is None:
        return None, (0, 0)
    try:
        frame, start, stop = (int(part) for part in text.split(":"))
    except ValueError:
        raise InputError("--dropout", f"{text!r} is not FRAME:START:STOP (three integers)") from None
    if frame < 0 or not 0 <= start < stop:
        raise InputError("--dropout", f"{text!r}: need FRAME ≥ 0 and 0 ≤ START < STOP")
    return frame, (start, stop)


def remove_stale_frames(folder: Path, n_frames: int) -> None:
    """Delete ``frame_NNNN.dng`` files an earlier, longer burst left beyond this one's end."""
    for path in folder.glob("frame_[0-9][0-9][0-9][0-9].dng"):
        if int(path.stem[6:]) >= n_frames:
            path.unlink()


@click.command("simulate")
@click.argument("profile")
@click.option("-o", "--output", "folder", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Folder to write frame_0000.dng … and truth.json into.")
@click.option("--scene", type=click.Choice(sorted(SCENES)), default="ramp", show_default=True,
              help="ramp: shadows to clipped highlights; smooth: a smooth field without edges (a defocused wall, "
                   "a diffuser); flat: uniform; dark: no light.")
@click.option("--compression", type=click.Choice(["none", "lj92"]), default="none", show_default=True,
              help="How the DNGs store the raw samples: uncompressed strips, or lossless-JPEG (LJ92) tiles "
                   "of 256 × 256 px, as phones and DNG converters write them.")
@click.option("--frames", "n_frames", type=click.IntRange(min=1), default=16, show_default=True,
              help="Number of frames in the burst.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Seed of the sensor's fixed pattern and of every frame's noise.")
@click.option("--width", type=click.IntRange(min=1), default=None, help="Frame width in pixels (default: the profile's).")
@click.option("--height", type=click.IntRange(min=1), default=None, help="Frame height in pixels (default: the profile's).")
@click.option("--level", type=float, default=None,
              help="Signal as a fraction of the saturation capacity: the flat level, or the ramp's right edge "
                   "(defaults 0.5 and 1.15).")
@click.option("--drift", type=float, default=0.0, show_default=True,
              help="Relative sd of the per-frame illumination (flicker), recorded in truth.json.")
@click.option("--black-clip", is_flag=True, help="Camera firmware: subtract black and clip at 0 (black level 0 in the file).")
@click.option("--lossy", is_flag=True, help="Camera firmware: a lossy tone curve (~700 levels for 14 bits, steps ∝ √level).")
@click.option("--digital-gain", type=click.FloatRange(min=1.0), default=1.0, show_default=True,
              help="Camera firmware: multiply the signal above black after the ADC (a digital ISO).")
@click.option("--raw-nr", type=click.FloatRange(0.0, 1.0), default=0.0, show_default=True,
              help="Camera firmware: blend each CFA plane with this weight of its 3×3 blur (raw noise reduction).")
@click.option("--row-noise", type=click.FloatRange(min=0.0), default=0.0, show_default=True,
              help="Temporal row noise: sd of each row's offset per frame, e-.")
@click.option("--column-noise", type=click.FloatRange(min=0.0), default=0.0, show_default=True,
              help="Temporal column noise: sd of each column's offset per frame, e-.")
@click.option("--bit-scale", type=click.IntRange(min=1), default=1, show_default=True,
              help="Store the data multiplied by this factor (e.g. 16: 12-bit data in 16 bits).")
@click.option("--black-clamp", type=click.FloatRange(min=0.0), default=0.0, show_default=True,
              help="Camera firmware: subtract this fraction of the frame's mean dark signal (re-centred black).")
@click.option("--white-clip", type=click.IntRange(min=1), default=None,
              help="Camera firmware: clip the file's values at this DN (below the white level).")
@click.option("--dropout", default=None, metavar="FRAME:START:STOP",
              help="In frame FRAME, rows START to STOP (exclusive) carry no signal (only read noise).")
@click.option("--force", is_flag=True, help="Write into a non-empty folder, replacing earlier frames.")
@click.option("--sweep", is_flag=True,
              help="An ISO sweep of a camera built on PROFILE (analog gain, a conversion-gain switch at ISO 800, "
                   "digital ISOs above 6400): one burst per ISO in FOLDER/isoNNNNN/, truth.json in each and "
                   "the sweep's in FOLDER (see docs/sweep.md).")
@click.option("--isos", default=None, callback=lambda ctx, p, v: parse_isos(v) if v else None, help="With --sweep: comma-separated ISOs [default: 100,200,400,640,800,"
                                            "1600,3200,6400,12800,25600].")
@handle_errors
def command(profile, folder, scene, compression, n_frames, seed, width, height, level, drift, black_clip, lossy, digital_gain,
            raw_nr, row_noise, column_noise, bit_scale, black_clamp, white_clip, dropout, force, sweep, isos):
    """Simulate a raw burst of PROFILE (a shipped name or a JSON file) into a folder of DNGs.

    The firmware options (docs/camera-raws.md) make the raw behave like a camera's; they are recorded
    in truth.json under ``firmware``."""
    for option, value in (("--width", width), ("--height", height)):
        if value is not None and value < MIN_DNG_SIDE_PX:
            raise InputError(None, f"{option} {value}: LibRaw (and so ptc fit) reads no DNG under {MIN_DNG_SIDE_PX} px "
                                   f"a side; give at least {MIN_DNG_SIDE_PX} (a burst analysis wants 48 or more)")
    sensor = resized(load_profile(profile), width, height)
    if sweep:
        if scene != "ramp" or level is not None or drift:
            raise InputError(None, "--scene, --level and --drift do not apply to --sweep (its scene is the sweep "
                                   "chart, exposed for each ISO, under steady light)")
        from ptc.cli.simulate_sweep import write_sweep
        from ptc.simulate.sweep import SWEEP_ISOS
        chosen = isos or SWEEP_ISOS
        prepare_folder(folder, force)
        with progress_bar(n_frames * len(chosen), "frame", label="writing") as bar:
            written = write_sweep(sensor, folder, n_frames, seed, chosen, force, bar)
        click.echo(f"wrote {written} frames of an ISO sweep ({len(chosen)} ISOs) and truth.json to {folder}")
        return
    scene_params = {} if level is None else {"level": level}
    dropout_frame, dropout_rows = parse_dropout(dropout)
    firmware = Firmware(raw_nr=raw_nr, black_clamp=black_clamp, digital_gain=digital_gain, black_clip=black_clip,
                        lossy=lossy, bit_scale=bit_scale, white_clip_dn=white_clip, row_noise_e=row_noise,
                        column_noise_e=column_noise, dropout_frame=dropout_frame, dropout_rows=dropout_rows)
    frames, truth = simulate_burst(sensor, scene, n_frames, seed, drift, firmware=firmware, **scene_params)
    prepare_folder(folder, force)
    with progress_bar(n_frames, "frame", label="writing") as bar:
        for index, frame in enumerate(frames):
            write_dng(folder / FRAME_NAME.format(index), frame.pixels, frame.info, force=force,
                      compression=None if compression == "none" else compression)
            bar.update()
    remove_stale_frames(folder, n_frames)
    write_atomically(folder / TRUTH_NAME, truth.to_json(), force=force)
    say(f"wrote {n_frames} {scene} frames of {printable(sensor.name)} and {TRUTH_NAME} to {printable(folder)}")
