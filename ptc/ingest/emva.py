"""EMVA 1288 descriptor files: a series of flat and dark image sets described by one text file.

Format (EMVA 1288 reference data sets, e.g. ``EMVA1288_Data.txt``)::

    # comment lines start with '#'
    v 3.0                         optional version
    n <bits> <width> <height>     exactly one, before the first step
    b <exposure> <photons>        a bright (flat) step: exposure and mean photons per pixel
    i <relative path>             one line per image of the step (at least one; '\\' allowed)
    d <exposure>                  a dark step, followed by its 'i' lines

Exposure units are not consistent across data sets: the standard's reference code reads
nanoseconds, some sets write microseconds. :func:`infer_exposure_unit` decides by plausibility and
says why; the choice only affects figures per second (dark current), never the photon transfer.
An exposure of 0 is allowed (a zero-light step of a real set carries no exposure time).

Descriptors are read as found in the wild: UTF-8 (with or without a BOM) or, failing that, Latin-1
(an author's name with an umlaut, ``µs``), CRLF line ends, comment headers of any length. The whole
descriptor is validated before any image is decoded (:func:`read_descriptor`): every number finite
and within what a camera can do, every step with at least 2 images, no image listed twice in a step
(by path or by device and inode; a copy under another name is refused when decoded), and every image inside the descriptor's folder — an ``i``
line that reaches outside (``..``, an absolute path, ``..\\..\\``, a symbolic link out of the folder)
is refused naming the line, before the file is looked at, so a message never tells whether an
arbitrary path exists.
"""

from __future__ import annotations

import math
import os
import stat
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path, PureWindowsPath

import numpy as np

from ptc.core.errors import InputError
from ptc.ingest import Overrides, read_frame
from ptc.ingest.duplicates import Fingerprints
from ptc.ingest.png import gray_png_pixels

#: Seconds per unit of the descriptor's exposure column.
EXPOSURE_UNITS = {"ns": 1e-9, "us": 1e-6}
#: Exposures a camera plausibly uses, in seconds: 1 µs to 1 hour.
PLAUSIBLE_EXPOSURE_S = (1e-6, 3600.0)
#: Largest exposure accepted in the descriptor's own unit: 1e15 ns is 11.6 days, 1e15 µs 32 years.
MAX_EXPOSURE = 1e15
#: Largest mean photon count per pixel accepted for a step: a thousand times the largest full wells.
MAX_PHOTONS = 1e12
#: Bytes read to recognise a descriptor: its first statement may follow a long comment header.
HEAD_BYTES = 1 << 20
#: Largest descriptor read (bytes); a real one is a few kB, a million-image one about 40 MB.
MAX_DESCRIPTOR_BYTES = 64 << 20
#: Control characters a text file never holds (all but tab, line feed, carriage return, form feed).
BINARY_BYTES = bytes(c for c in range(32) if c not in b"\t\n\r\f") + b"\x7f"


@dataclass(frozen=True)
class EmvaStep:
    """One step of the series: a set of frames of one exposure and one illumination.

    kind : ``"bright"`` (a flat field) or ``"dark"`` (no light).
    exposure : the exposure as written in the descriptor (unit: the dataset's ``exposure_unit``).
    exposure_s : the exposure in seconds under that unit.
    photons : mean photons per pixel during the exposure (0 for a dark step; NaN when a bright step
        gives none).
    paths : the step's image files (absolute).
    line : line number of the step in the descriptor (for messages).
    image_lines : line number of each image (for messages; empty: the step's line stands for them).
    """

    kind: str
    exposure: float
    exposure_s: float
    photons: float
    paths: tuple[str, ...]
    line: int
    image_lines: tuple[int, ...] = ()


@dataclass(frozen=True)
class EmvaDataset:
    """An EMVA 1288 data set as described by its descriptor file.

    path : the descriptor file.
    version : the ``v`` line, or None.
    bits : ADC bits (white level is ``2**bits − 1`` DN).
    width, height : frame size in pixels.
    steps : bright and dark steps in file order.
    exposure_unit : ``"ns"`` or ``"us"``, the unit assumed for the exposure column.
    exposure_unit_reason : why that unit was assumed.
    """

    path: str
    version: str | None
    bits: int
    width: int
    height: int
    steps: tuple[EmvaStep, ...]
    exposure_unit: str
    exposure_unit_reason: str

    @property
    def white_dn(self) -> float:
        """The white (clip) level the descriptor's bit depth implies, in DN."""
        return float(2 ** self.bits - 1)

    def overrides(self, step: EmvaStep) -> Overrides:
        """Metadata the image files lack: white level from the bit depth, the step's exposure (s)."""
        return Overrides(white_dn=self.white_dn, exposure_s=step.exposure_s)


def decode_text(data: bytes) -> str | None:
    """Descriptor bytes as text: UTF-8 (a BOM dropped), else Latin-1; None for binary data (NULs or
    other control bytes, as every image format has in its first bytes)."""
    if len(data.translate(None, BINARY_BYTES)) != len(data):
        return None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        return data.decode("latin-1")


def is_emva_descriptor(path) -> bool:
    """Whether ``path`` is a regular text file whose first statement is an EMVA 1288 ``n bits width height``
    line (after any number of comment lines; UTF-8 or Latin-1, CRLF or LF)."""
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):  # a FIFO would block the read forever
            return False
        with open(path, "rb") as handle:
            head = handle.read(HEAD_BYTES)
    except OSError:
        return False
    text = decode_text(head) if head else None
    if text is None:
        return False
    for line in text.splitlines():
        fields = line.split()
        if not fields or fields[0].startswith("#") or fields[0] == "v":
            continue
        return fields[0] == "n" and len(fields) == 4 and all(f.isdigit() for f in fields[1:])
    return False


def read_descriptor(path, exposure_unit: str = "auto") -> EmvaDataset:
    """Parse an EMVA 1288 descriptor; image paths are resolved against its folder and must exist.

    Parameters
    ----------
    path : the descriptor file.
    exposure_unit : ``"auto"`` (decide by plausibility, :func:`infer_exposure_unit`), ``"ns"`` or ``"us"``.

    Raises
    ------
    InputError : unreadable file, a malformed line (named by number), an image outside the folder, missing
        or listed twice in a step, a step of fewer than 2 images, no bright step. Everything is checked
        here, before any image is decoded.
    """
    path = str(path)
    if exposure_unit not in ("auto", *EXPOSURE_UNITS):
        raise InputError(path, f"exposure unit {exposure_unit!r} is not auto, ns or us")
    text = _read_text(path)
    version, geometry, raw_steps = _parse_lines(path, text.splitlines())
    if geometry is None:
        raise InputError(path, "no 'n bits width height' line: not an EMVA 1288 descriptor")
    if not any(kind == "bright" for kind, *_ in raw_steps):
        raise InputError(path, "no bright ('b') step: a photon transfer series needs flat fields")
    _check_images(path, raw_steps)
    if exposure_unit == "auto":
        exposure_unit, reason = infer_exposure_unit([s[1] for s in raw_steps])
    else:
        reason = "given by the user"
    scale = EXPOSURE_UNITS[exposure_unit]
    steps = tuple(EmvaStep(kind, exposure, exposure * scale, photons, tuple(p for p, _ in paths), line,
                           tuple(n for _, n in paths))
                  for kind, exposure, photons, paths, line in raw_steps)
    bits, width, height = geometry
    return EmvaDataset(path, version, bits, width, height, steps, exposure_unit, reason)


def _read_text(path: str) -> str:
    """The descriptor's text (see :func:`decode_text`); InputError for a non-regular, huge or binary file."""
    try:
        mode = os.stat(path).st_mode
        if not stat.S_ISREG(mode):
            raise InputError(path, "is not a regular file, expected an EMVA 1288 descriptor")
        if os.path.getsize(path) > MAX_DESCRIPTOR_BYTES:
            raise InputError(path, f"EMVA descriptor larger than {MAX_DESCRIPTOR_BYTES >> 20} MiB")
        data = Path(path).read_bytes()
    except OSError as err:
        raise InputError(path, f"cannot read EMVA descriptor ({err.strerror or err})") from None
    text = decode_text(data)
    if text is None:
        raise InputError(path, "EMVA descriptor holds binary data (NUL or control bytes)")
    return text


def _check_images(path: str, steps: list) -> None:
    """Every step has at least 2 images, and no image is listed twice, in one step or in two (the same file
    by path, link or inode: within a step it fakes a noise-free pair, across steps one exposure's frames
    stand for another's)."""
    for kind, _, _, paths, number in steps:  # every step's count first, then the files
        if len(paths) < 2:
            raise InputError(path, f"line {number}: {kind} step with {len(paths)} image: a temporal variance "
                                   "needs at least 2 frames per step")
    seen: dict[tuple[int, int], int] = {}
    for _, _, _, paths, _ in steps:
        for image, image_line in paths:
            info = os.stat(image)
            key = (info.st_dev, info.st_ino)
            if key in seen:
                raise InputError(path, f"line {image_line}: image '{image}' is the file of line {seen[key]} "
                                       "(an image listed twice would fake a noise-free pair)")
            seen[key] = image_line


def _parse_lines(path: str, lines: list[str]):
    """(version, (bits, width, height) or None, [(kind, exposure, photons, paths, line), ...])."""
    folder = Path(path).resolve().parent
    version, geometry, steps = None, None, []
    for number, text in enumerate(lines, start=1):
        fields = text.split(maxsplit=1 if text.lstrip().startswith("i") else -1)
        if not fields or fields[0].startswith("#"):
            continue
        tag = fields[0]
        if tag == "v" and len(fields) == 2:
            version = fields[1]
        elif tag == "n":
            if geometry is not None:
                raise InputError(path, f"line {number}: a second 'n' line")
            geometry = _geometry(path, number, fields)
        elif tag in ("b", "d"):
            if geometry is None:
                raise InputError(path, f"line {number}: step before the 'n bits width height' line")
            exposure, photons = _step_numbers(path, number, fields)
            steps.append(("bright" if tag == "b" else "dark", exposure, photons, [], number))
        elif tag == "i" and len(fields) == 2:
            if not steps:
                raise InputError(path, f"line {number}: image line before any 'b' or 'd' step")
            steps[-1][3].append((_image_path(path, folder, number, fields[1].strip()), number))
        else:
            raise InputError(path, f"line {number}: cannot parse {text.strip()!r}")
    for kind, _, _, paths, number in steps:
        if not paths:
            raise InputError(path, f"line {number}: {kind} step without 'i' image lines")
    return version, geometry, [(k, e, p, i, n) for k, e, p, i, n in steps]


def _geometry(path: str, number: int, fields: list[str]) -> tuple[int, int, int]:
    """(bits, width, height) from an ``n`` line."""
    try:
        bits, width, height = (int(f) for f in fields[1:])
    except ValueError:
        raise InputError(path, f"line {number}: expected 'n bits width height'") from None
    if not (1 <= bits <= 16 and width > 0 and height > 0):
        raise InputError(path, f"line {number}: bits {bits} outside 1…16 or size {width}×{height} not positive")
    return bits, width, height


def _step_numbers(path: str, number: int, fields: list[str]) -> tuple[float, float]:
    """(exposure, photons) of a ``b exposure photons`` or ``d exposure`` line (photons 0 for darks)."""
    expected = 3 if fields[0] == "b" else 2
    try:
        if len(fields) != expected:
            raise ValueError
        values = [float(f.replace(",", ".")) for f in fields[1:]]
    except ValueError:
        form = "'b exposure photons'" if fields[0] == "b" else "'d exposure'"
        raise InputError(path, f"line {number}: expected {form}") from None
    if not all(math.isfinite(v) for v in values):
        raise InputError(path, f"line {number}: exposure and photons must be finite numbers")
    if not 0 <= values[0] <= MAX_EXPOSURE:
        raise InputError(path, f"line {number}: exposure {values[0]:g} is outside 0 … {MAX_EXPOSURE:g} "
                               "(in the descriptor's unit)")
    if len(values) == 2 and not 0 <= values[1] <= MAX_PHOTONS:
        raise InputError(path, f"line {number}: photons {values[1]:g} per pixel is outside 0 … {MAX_PHOTONS:g}")
    return values[0], (values[1] if len(values) == 2 else 0.0)


def _image_path(path: str, folder: Path, number: int, relative: str) -> str:
    """The absolute path of an ``i`` line's image (``\\`` separators allowed).

    It must lie inside the descriptor's (resolved) folder once ``..`` and symbolic links are resolved;
    that is checked before anything else, so the message never says whether a path outside exists.
    The image must then be an existing regular file.
    """
    windows = PureWindowsPath(relative)
    parts = windows.parts if "\\" in relative else Path(relative).parts
    if Path(relative).is_absolute() or windows.drive or windows.root:
        raise InputError(path, f"line {number}: image '{relative}' is an absolute path; image lines must name "
                               "files inside the descriptor's folder")
    image = folder.joinpath(*parts)
    resolved = Path(os.path.realpath(image))
    if not resolved.is_relative_to(folder):
        raise InputError(path, f"line {number}: image '{relative}' lies outside the descriptor's folder "
                               "(image lines must name files inside it)")
    if not resolved.is_file():
        raise InputError(path, f"line {number}: image '{relative}' not found in the descriptor's folder")
    return str(image)


def infer_exposure_unit(exposures: list[float]) -> tuple[str, str]:
    """The exposure column's unit (``"ns"`` or ``"us"``) and the reason, by plausibility.

    Nanoseconds (the EMVA 1288 reference code's unit) are assumed when they put every exposure within
    1 µs … 1 h; otherwise microseconds when those do; otherwise nanoseconds, said to be implausible.
    Exposures of 0 (zero-light steps) carry no unit and are left out of the decision.
    """
    timed = [e for e in exposures if e > 0] or [0.0]
    low, high = min(timed), max(timed)

    def span(unit: str) -> str:
        scale = EXPOSURE_UNITS[unit]
        return f"{low * scale:.3g}–{high * scale:.3g} s"

    def plausible(unit: str) -> bool:
        scale = EXPOSURE_UNITS[unit]
        return PLAUSIBLE_EXPOSURE_S[0] <= low * scale and high * scale <= PLAUSIBLE_EXPOSURE_S[1]

    if plausible("ns"):
        alternative = f"; as µs it would be {span('us')}" if plausible("us") else ""
        return "ns", f"EMVA 1288 reference unit; as ns the exposures span {span('ns')}{alternative}"
    if plausible("us"):
        return "us", f"as ns the exposures ({span('ns')}) would be implausibly short; as µs {span('us')}"
    return "ns", f"implausible in both units (as ns {span('ns')}, as µs {span('us')}); ns assumed"


def step_frames(dataset: EmvaDataset, step: EmvaStep, threads: int = 2,
                copies: Fingerprints | None = None) -> Iterator[np.ndarray]:
    """The pixels of a step's images in order, checked against the descriptor; decoded ``threads`` at a time
    (both decoders release the GIL), or one after the other in the calling thread with ``threads`` = 1 (when
    the steps themselves are reduced in parallel, :func:`ptc.characterize.series.reduce_levels`).

    Unfiltered grayscale PNGs are inflated directly (:func:`ptc.ingest.png.gray_png_pixels`, equal to
    OpenImageIO's samples bit for bit); every other image goes through :func:`ptc.ingest.read_frame`.
    Raises InputError for an unreadable image, one of another size than the ``n`` line says, one with
    values above the ``n`` line's bit depth (``n 8`` over 12-bit data), or one whose pixels repeat
    another image of the step, or of any step read with the same ``copies`` (a copy under another name;
    the descriptor's two lines are named).
    """
    from ptc.ingest.burst import in_order

    overrides = dataset.overrides(step)
    copies = Fingerprints() if copies is None else copies
    lines = step.image_lines or (step.line,) * len(step.paths)

    def read(image: str) -> np.ndarray:
        pixels = gray_png_pixels(image, overrides.max_frame_pixels)
        if pixels is None:
            pixels = read_frame(image, overrides).pixels
        if pixels.shape != (dataset.height, dataset.width):
            raise InputError(image, f"image is {pixels.shape[1]}×{pixels.shape[0]}, the descriptor says "
                                    f"{dataset.width}×{dataset.height}")
        highest = float(pixels.max() if pixels.dtype.kind in "ui" else np.nanmax(pixels)) if pixels.size else 0.0
        if highest > dataset.white_dn:
            raise InputError(image, f"holds values up to {highest:g} DN, above what the descriptor's "
                                    f"{dataset.bits} bits hold ({dataset.white_dn:g} DN): the 'n' line is wrong")
        return pixels

    paths = list(step.paths)
    decoded = in_order(read, paths, threads) if threads > 1 else map(read, paths)
    for image, line, pixels in zip(paths, lines, decoded):
        first = copies.repeated(f"image '{image}' of line {line}", pixels)
        if first is not None:
            raise InputError(dataset.path, f"line {line}: image '{image}' has the same pixels as the {first}: "
                                           "an image listed twice would fake a noise-free pair (give each once)")
        yield pixels
