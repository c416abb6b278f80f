"""Photon transfer from raw files without a burst: flat levels at several exposures (the classic PTC), one
flat level with biases or darks (Janesick's two-flats-two-biases), darks at several exposures with biases.

``ptc fit flats/*.dng`` (or ``ptc fit --flat flats/*.dng``) whose files form groups that differ only in
exposure time is one photon-transfer series: each group (a flat pair, or a burst per level) is a level of
:func:`ptc.characterize.series.characterize_steps`, per CFA channel, with the darks (``--dark``, matched by
exposure) or the biases (``--bias``, exposure ≈ 0) as each level's dark, else the metadata black level.
Row-band (rolling-shutter) flicker in the flats is detected and removed (:mod:`ptc.estimate.flicker`).
Groups that differ in anything else are refused with the list of groups (ISO: a pointer to ``ptc sweep``).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING

import numpy as np

from ptc.accumulate.group import GROUP_FIELDS, Group, check_distinct_files, group_infos
from ptc.characterize.assumed import exposure_assumptions
from ptc.core.cfa import mean_channel_black_dn
from ptc.core.errors import InputError
from ptc.core.frame import FrameInfo
from ptc.core.results import FitResult
from ptc.ingest import Overrides, read_info

if TYPE_CHECKING:  # the series analysis is imported where a series is analysed: a burst's run never needs it
    from ptc.characterize.series import SeriesParameters, SeriesStep

#: The settings the groups of a series share; only the exposure time may differ.
SERIES_FIELDS = tuple(f for f in GROUP_FIELDS if f != "exposure_s")


class ExposureSeries(InputError):
    """Raised by the burst flow when its files form groups that differ only in exposure: a series (an
    InputError for callers that analyse bursts only; ``ptc fit`` analyses the series instead)."""

    def __init__(self, infos: list[FrameInfo]):
        super().__init__(None, "the files form groups that differ only in exposure time: a photon-transfer "
                               "series, not a burst (ptc.characterize.fileseries)")
        self.infos = infos


def differing_fields(groups: list[Group]) -> list[str]:
    """The settings (of :data:`ptc.accumulate.group.GROUP_FIELDS`) that differ between groups."""
    return [f for i, f in enumerate(GROUP_FIELDS) if len({g.key[i] for g in groups}) > 1]


def is_exposure_series(infos: list[FrameInfo]) -> bool:
    """True when the frames form at least two groups that differ only in exposure time."""
    groups = group_infos(infos)
    return len(groups) > 1 and differing_fields(groups) == ["exposure_s"]


def refuse_mixed(groups: list[Group], what: str = "frames") -> None:
    """InputError listing the groups; when they differ in ISO, a pointer to ``ptc sweep``."""
    listing = "; ".join(g.describe() for g in groups)
    fields = differing_fields(groups)
    hint = (" — groups at several ISO settings are an ISO sweep: use `ptc sweep`" if "iso" in fields
            else " (groups that differ only in exposure time are analysed as a photon-transfer series)")
    raise InputError(None, f"{what} have mixed settings ({', '.join(fields)}), analyse one group at a time: "
                           f"{listing}{hint}")


def series_steps(kind: str, groups: list[Group], overrides: Overrides, threads: int,
                 exposure_s: float | None = None) -> list[SeriesStep]:
    """One :class:`SeriesStep` per group (``bright`` for flats, ``dark`` for darks and biases); a bias group
    counts as exposure ``exposure_s`` when given (0: the zero-exposure dark)."""
    from ptc.characterize.series import SeriesStep
    from ptc.ingest.burst import read_burst

    def frames(paths: list[str]) -> Iterable[np.ndarray]:
        return (frame.pixels for frame in read_burst(paths, overrides, threads))

    steps = []
    for g in groups:
        paths = [i.path for i in g.infos]
        if len(paths) < 2:
            raise InputError(paths[0], f"only 1 frame in {g.describe()}: each level needs at least 2 frames "
                                       f"(a pair) for a temporal variance")
        exposure = exposure_s if exposure_s is not None else float(g.infos[0].exposure_s or 0.0)
        steps.append(SeriesStep("bright" if kind == "flat" else "dark", exposure, float("nan"),
                                f"{kind} {g.describe()}", lambda paths=paths: frames(paths)))
    return steps


def check_series_settings(sets: dict[str, list[Group]]) -> None:
    """InputError unless every group of every set shares camera, size, CFA and ISO."""
    everything = [g for groups in sets.values() for g in groups]
    keys = {tuple(getattr(g.infos[0], f) for f in SERIES_FIELDS) for g in everything}
    if len(keys) > 1:
        refuse_mixed(everything, "flat, dark and bias files")


def characterize_file_series(flats: list[str], darks: list[str] = (), bias: list[str] = (),
                             overrides: Overrides = Overrides(), params: SeriesParameters | None = None,
                             threads: int = 2, infos: list[FrameInfo] | None = None) -> FitResult:
    """A photon-transfer series from raw flat files at several exposures (module doc).

    ``infos`` (the flats' FrameInfos, in order) when already read. Raises InputError for unreadable files,
    mixed settings, a level of one frame, or fewer levels than the fit needs.
    """
    from ptc.characterize.series import Planes, SeriesParameters, characterize_steps

    params = params or SeriesParameters()
    check_distinct_files(list(flats) + list(darks) + list(bias))
    flat_infos = infos or [read_info(p, overrides) for p in flats]
    sets = {"flat": group_infos(flat_infos), "dark": group_infos([read_info(p, overrides) for p in darks]),
            "bias": group_infos([read_info(p, overrides) for p in bias])}
    check_series_settings(sets)
    steps = (series_steps("flat", sets["flat"], overrides, threads)
             + series_steps("dark", sets["dark"], overrides, threads)
             + series_steps("bias", sets["bias"], overrides, threads, exposure_s=0.0))
    info = flat_infos[0]
    planes = Planes.of(info)
    black = [mean_channel_black_dn(info, c) for c in range(len(planes.names))]
    darks_from = ("dark frames matched by exposure" if sets["dark"] else
                  "bias frames (zero exposure)" if sets["bias"] else BLACK_NOTE)
    inputs = {
        "files": [i.path for i in flat_infos] + list(darks) + list(bias), "format": "raw_series",
        "camera": info.camera, "width": info.width, "height": info.height, "cfa_pattern": info.cfa_pattern,
        "iso": info.iso, "temperature_c": info.temperature_c, "bits_per_sample": info.bits_per_sample,
        "white_level_dn": info.white_level_dn,
        "black_level_dn": [list(row) for row in info.black_level_dn],
        "method": {"gain_e_per_dn": "photon-transfer series: flat levels at several exposures, per-level "
                                    "temporal variance (pairs or bursts), weighted affine fit",
                   "darks": darks_from},
        "groups": [{"kind": kind, "exposure_s": g.infos[0].exposure_s, "n_frames": len(g.infos),
                    "files": [i.path for i in g.infos]} for kind, groups in sets.items() for g in groups],
        "assumptions": exposure_assumptions(i for groups in sets.values() for g in groups for i in g.infos),
    }
    try:
        return characterize_steps(steps, float(info.white_level_dn), params, inputs, planes,
                                  None if steps_have_darks(steps) else black, row_test=True)
    except InputError as err:
        if err.path is None:
            raise InputError(flat_infos[0].path, err.reason) from None
        raise


#: What stands in for the dark when a series has neither darks nor biases.
BLACK_NOTE = "metadata black level (no dark or bias frames)"


def steps_have_darks(steps: list[SeriesStep]) -> bool:
    """True when any step is a dark (or bias) step."""
    return any(s.kind == "dark" for s in steps)
