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
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path, PureWindowsPath

import numpy as np

from ptc.core.errors import InputError
from ptc.ingest import Overrides, looks_like_text, read_frame

#: Seconds per unit of the descriptor's exposure column.
EXPOSURE_UNITS = {"ns": 1e-9, "us": 1e-6}
#: Exposures a camera plausibly uses, in seconds: 1 µs to 1 hour.
PLAUSIBLE_EXPOSURE_S = (1e-6, 3600.0)
HEAD_BYTES = 4096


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
    """

    kind: str
    exposure: float
    exposure_s: float
    photons: float
    paths: tuple[str, ...]
    line: int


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


def is_emva_descriptor(path) -> bool:
    """Whether ``path`` is a text file whose first statement is an EMVA 1288 ``n bits width height`` line."""
    try:
        with open(path, "rb") as handle:
            head = handle.read(HEAD_BYTES)
    except OSError:
        return False
    if not head or not looks_like_text(head):
        return False
    for text in head.decode("ascii").splitlines():
        fields = text.split()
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
    InputError : unreadable file, a malformed line (named by number), a missing image, no bright step.
    """
    path = str(path)
    if exposure_unit not in ("auto", *EXPOSURE_UNITS):
        raise InputError(path, f"exposure unit {exposure_unit!r} is not auto, ns or us")
    try:
        text = Path(path).read_text(encoding="ascii", errors="strict")
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(path, f"cannot read EMVA descriptor ({err})") from None
    version, geometry, raw_steps = _parse_lines(path, text.splitlines())
    if geometry is None:
        raise InputError(path, "no 'n bits width height' line: not an EMVA 1288 descriptor")
    if not any(kind == "bright" for kind, *_ in raw_steps):
        raise InputError(path, "no bright ('b') step: a photon transfer series needs flat fields")
    if exposure_unit == "auto":
        exposure_unit, reason = infer_exposure_unit([s[1] for s in raw_steps])
    else:
        reason = "given by the user"
    scale = EXPOSURE_UNITS[exposure_unit]
    steps = tuple(EmvaStep(kind, exposure, exposure * scale, photons, paths, line)
                  for kind, exposure, photons, paths, line in raw_steps)
    bits, width, height = geometry
    return EmvaDataset(path, version, bits, width, height, steps, exposure_unit, reason)


def _parse_lines(path: str, lines: list[str]):
    """(version, (bits, width, height) or None, [(kind, exposure, photons, paths, line), ...])."""
    folder = Path(path).parent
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
            steps[-1][3].append(_image_path(path, folder, number, fields[1].strip()))
        else:
            raise InputError(path, f"line {number}: cannot parse {text.strip()!r}")
    for kind, _, _, paths, number in steps:
        if not paths:
            raise InputError(path, f"line {number}: {kind} step without 'i' image lines")
    return version, geometry, [(k, e, p, tuple(i), n) for k, e, p, i, n in steps]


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
    if not values[0] > 0 or (len(values) == 2 and values[1] < 0):
        raise InputError(path, f"line {number}: exposure must be positive and photons non-negative")
    return values[0], (values[1] if len(values) == 2 else 0.0)


def _image_path(path: str, folder: Path, number: int, relative: str) -> str:
    """The absolute path of an ``i`` line's image (``\\`` separators allowed); it must exist."""
    parts = PureWindowsPath(relative).parts if "\\" in relative else Path(relative).parts
    image = folder.joinpath(*parts)
    if not image.is_file():
        raise InputError(path, f"line {number}: image '{relative}' not found (looked for {image})")
    return str(image)


def infer_exposure_unit(exposures: list[float]) -> tuple[str, str]:
    """The exposure column's unit (``"ns"`` or ``"us"``) and the reason, by plausibility.

    Nanoseconds (the EMVA 1288 reference code's unit) are assumed when they put every exposure within
    1 µs … 1 h; otherwise microseconds when those do; otherwise nanoseconds, said to be implausible.
    """
    low, high = min(exposures), max(exposures)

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


def step_frames(dataset: EmvaDataset, step: EmvaStep) -> Iterator[np.ndarray]:
    """The pixels of a step's images, one frame at a time, checked against the descriptor's size.

    Raises InputError for an unreadable image or one of another size than the ``n`` line says.
    """
    overrides = dataset.overrides(step)
    for image in step.paths:
        pixels = read_frame(image, overrides).pixels
        if pixels.shape != (dataset.height, dataset.width):
            raise InputError(image, f"image is {pixels.shape[1]}×{pixels.shape[0]}, the descriptor says "
                                    f"{dataset.width}×{dataset.height}")
        yield pixels
