"""The ``ptc sweep`` data flow: files → groups by ISO → one ``ptc fit`` analysis each → sweep model.

Each ISO's group goes through :func:`ptc.characterize.burst.characterize_with_sets`, the same code as
``ptc fit`` (a burst, or a photon-transfer series when the ISO's files differ in exposure time), so
every setting carries a complete ``ptc.fit/1`` result. While a burst's frames stream in, the codes
they use are counted (exact integer histograms) for the digital-ISO test; a series' frames are read by
the series code, so its ISO has no code step.
The model across ISOs is :mod:`ptc.estimate.sweep_model`; the JSON is ``ptc.sweep/1`` (docs/schema.md).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from ptc.accumulate.group import check_distinct_files, group_infos
from ptc.characterize.burst import Parameters, characterize_with_sets
from ptc.core.errors import InputError, PtcError
from ptc.core.frame import Frame
from ptc.core.results import FitResult
from ptc.core.version import __version__
from ptc.estimate.sweep_model import IsoPoint, SensorGeometry, SweepParameters, code_step, sweep_model
from ptc.ingest import Overrides, read_info

SCHEMA = "ptc.sweep/1"
#: Files inside a folder given to ``ptc sweep`` that are never frames (truth, notes, reports).
SIDECAR_SUFFIXES = {".json", ".txt", ".csv", ".md", ".html", ".htm", ".xmp", ".log"}
#: Settings that must be the same for the whole sweep (a sweep is one camera).
CAMERA_FIELDS = ("camera", "width", "height", "cfa_pattern")
CODES = 1 << 16


def sweep_files(paths: list[str]) -> list[str]:
    """The frame files of ``paths``: files as given, folders walked recursively (sorted; hidden files
    and sidecars such as truth.json left out)."""
    out: list[str] = []
    for path in paths:
        if not os.path.isdir(path):
            out.append(path)
            continue
        for root, dirs, files in os.walk(path):
            dirs[:] = sorted(d for d in dirs if not d.startswith("."))
            out += [os.path.join(root, f) for f in sorted(files)
                    if not f.startswith(".") and os.path.splitext(f)[1].lower() not in SIDECAR_SUFFIXES]
    return out


@dataclass(frozen=True)
class SweepGroup:
    """The files of one ISO."""

    iso: float
    paths: list[str]


def group_by_iso(paths: list[str], overrides: Overrides = Overrides()) -> list[SweepGroup]:
    """One group per ISO, by increasing ISO; InputError when the files are not one camera's sweep.

    The files of one ISO may be one burst or a photon-transfer series (several exposure times; fitted
    as ``ptc fit`` fits a series). Raises InputError for: no files, a file with no ISO, more than one
    camera/size/CFA, or an ISO with one frame.
    """
    check_distinct_files(paths)
    if not paths:
        raise InputError(None, "no frames given")
    infos = [read_info(p, overrides) for p in paths]
    for info in infos:
        if not info.iso:
            raise InputError(info.path, "the file has no ISO: a sweep groups frames by ISO")
    cameras = {tuple(getattr(i, f) for f in CAMERA_FIELDS) for i in infos}
    if len(cameras) > 1:
        listing = "; ".join(g.describe() for g in group_infos(infos))
        raise InputError(None, f"a sweep is one camera at one frame size, these frames are several: {listing}")
    by_iso: dict[float, list[str]] = {}
    for info in infos:
        by_iso.setdefault(float(info.iso), []).append(info.path)
    out = []
    for iso in sorted(by_iso):
        files = by_iso[iso]
        if len(files) < 2:
            raise InputError(files[0], f"the only frame at ISO {iso:g}: a burst needs at least 2 frames")
        out.append(SweepGroup(iso, files))
    return out


class CodeCounter:
    """Counts how often each code occurs in integer frames, per CFA tile position (each has its own
    black level, so a digital gain's grid of codes is offset differently in each); exact integers,
    one 65 536-bin histogram per position."""

    def __init__(self):
        self.counts: dict[tuple[int, int], np.ndarray] = {}
        self.integer = True
        self.white = CODES - 1

    def add(self, frame: Frame) -> None:
        pixels = frame.pixels
        if not np.issubdtype(pixels.dtype, np.integer) or pixels.dtype.itemsize > 2:
            self.integer = False
            return
        rows, cols = frame.info.period
        self.white = min(self.white, int(frame.info.white_level_dn))
        for r in range(rows):
            for c in range(cols):
                plane = pixels[r::rows, c::cols].ravel().astype(np.intp)
                counts = self.counts.setdefault((r, c), np.zeros(CODES, dtype=np.int64))
                counts += np.bincount(plane, minlength=CODES)[:CODES]

    def step(self, params: SweepParameters) -> tuple[float, float] | None:
        """The code step (:func:`ptc.estimate.sweep_model.code_step`) over the tile positions, the clip
        codes (0 and the white level and above, where values pile up off the grid) left out; None for
        float data."""
        if not (self.integer and self.counts):
            return None
        inside = []
        for counts in self.counts.values():
            kept = counts.copy()
            kept[0] = 0
            kept[self.white:] = 0
            inside.append(kept)
        return code_step(inside, params)


@dataclass
class SweepSetting:
    """One ISO of the sweep: its ``ptc.fit/1`` result and the code step its frames showed."""

    iso: float
    result: FitResult
    code_step: tuple[float, float] | None

    def to_dict(self) -> dict[str, Any]:
        return {"iso": self.iso, "result": self.result.to_dict(),
                "code_usage": {"code_step": None if self.code_step is None else self.code_step[0],
                               "code_step_stderr": None if self.code_step is None else self.code_step[1]}}


@dataclass
class SweepResult:
    """The whole answer of ``ptc sweep`` (``ptc.sweep/1``)."""

    camera: str | None
    settings: list[SweepSetting]
    findings: dict[str, Any]
    model: dict[str, Any]
    parameters: dict[str, Any]
    failed: list[dict[str, Any]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        findings = dict(self.findings)
        findings["failed_groups"] = list(self.failed)
        return {"schema": SCHEMA, "ptc_version": __version__, "camera": self.camera,
                "settings": [s.to_dict() for s in self.settings], "findings": findings, "model": self.model,
                "parameters": self.parameters}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n"


def iso_point(setting: SweepSetting) -> IsoPoint:
    """What the sweep model needs from one ISO's fit."""
    s = setting.result.summary
    step = setting.code_step
    return IsoPoint(setting.iso, s["gain_e_per_dn"].value, s["gain_e_per_dn"].stderr,
                    s["read_noise_dn"].value, s["read_noise_dn"].stderr, s["read_noise_e"].value,
                    s["read_noise_e"].stderr, s["full_well_e"].value, s["full_well_e"].stderr,
                    None if step is None else step[0], 0.0 if step is None else step[1])


def geometry_of(result: FitResult, sensor_pixels: tuple[int, int] | None,
                sensor_size_mm: tuple[float, float] | None) -> SensorGeometry:
    """Pixels from ``sensor_pixels`` or the files' frame size; the size from ``sensor_size_mm`` (the
    raw formats ptc reads do not record it)."""
    pixels = sensor_pixels or (int(result.inputs["width"]), int(result.inputs["height"]))
    return SensorGeometry(pixels, sensor_size_mm, "option" if sensor_pixels else "files",
                          "option" if sensor_size_mm else "unknown")


@dataclass(frozen=True)
class SweepProgress:
    """Callbacks of a sweep run: a group starts (index, total, group), a frame is read, a group's frames
    are read again (label, frames; returns that pass's per-frame callback: aligning a handheld group), a
    group ends (its setting, or None and the reason it failed)."""

    group_started: Callable[[int, int, SweepGroup], None] = lambda i, n, g: None
    frame_read: Callable[[Frame], None] = lambda frame: None
    group_done: Callable[[SweepGroup, SweepSetting | None, str | None], None] = lambda g, s, why: None
    group_reread: Callable[[str, int], Callable[[Frame], None] | None] = lambda label, n: None


def characterize_sweep(paths: list[str], overrides: Overrides = Overrides(), params: Parameters = Parameters(),
                       sweep_params: SweepParameters = SweepParameters(),
                       sensor_pixels: tuple[int, int] | None = None,
                       sensor_size_mm: tuple[float, float] | None = None,
                       progress: SweepProgress = SweepProgress()) -> SweepResult:
    """Group ``paths`` by ISO, fit each group as ``ptc fit`` does, and model the sweep.

    A group that cannot be fitted is listed in ``findings.failed_groups`` with the reason; fewer than
    two fitted ISOs is an error.
    """
    groups = group_by_iso(paths, overrides)
    settings, failed = [], []
    for index, group in enumerate(groups):
        progress.group_started(index, len(groups), group)
        counter = CodeCounter()

        def on_frame(frame: Frame, counter: CodeCounter = counter) -> None:
            counter.add(frame)
            progress.frame_read(frame)

        try:
            result = characterize_with_sets(group.paths, overrides, params, on_frame,
                                            on_reread=progress.group_reread)[0]
        except PtcError as err:
            failed.append({"iso": group.iso, "files": group.paths, "reason": str(err)})
            progress.group_done(group, None, str(err))
            continue
        setting = SweepSetting(group.iso, result, counter.step(sweep_params))
        settings.append(setting)
        progress.group_done(group, setting, None)
    if len(settings) < 2:
        reasons = "; ".join(f"ISO {f['iso']:g}: {f['reason']}" for f in failed)
        raise InputError(None, f"a sweep needs at least 2 ISOs that can be fitted, got {len(settings)}"
                               + (f" ({reasons})" if reasons else ""))
    geometry = geometry_of(settings[0].result, sensor_pixels, sensor_size_mm)
    findings, model = sweep_model([iso_point(s) for s in settings], geometry, sweep_params)
    return SweepResult(settings[0].result.inputs.get("camera"), settings, findings, model,
                       {"sweep": asdict(sweep_params), "fit": asdict(params)}, failed)
