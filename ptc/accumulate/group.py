"""Group frames by capture settings: a photon-transfer burst must share camera, size, CFA, ISO and exposure."""

from __future__ import annotations

import os
from dataclasses import dataclass

from ptc.core.errors import InputError
from ptc.core.frame import FrameInfo

GROUP_FIELDS = ("camera", "width", "height", "cfa_pattern", "iso", "exposure_s")


@dataclass
class Group:
    """Frames that share every field of :data:`GROUP_FIELDS`."""

    key: tuple
    infos: list[FrameInfo]

    def describe(self) -> str:
        """One phrase for messages, e.g. ``8 × Canon EOS 6D 5472×3648 RGGB ISO 100 0.01 s (a.dng …)``."""
        camera, width, height, pattern, iso, exposure = self.key
        parts = [camera or "unknown camera", f"{width}×{height}", pattern,
                 f"ISO {iso:g}" if iso else "ISO ?", f"{exposure:g} s" if exposure else "exposure ?"]
        return f"{len(self.infos)} × {' '.join(parts)} ({os.path.basename(self.infos[0].path)} …)"


def group_key(info: FrameInfo) -> tuple:
    """The settings tuple frames are grouped by."""
    return tuple(getattr(info, name) for name in GROUP_FIELDS)


def group_infos(infos: list[FrameInfo]) -> list[Group]:
    """Split frames into groups of equal settings, in order of first appearance."""
    groups: dict[tuple, Group] = {}
    for info in infos:
        key = group_key(info)
        groups.setdefault(key, Group(key, [])).infos.append(info)
    return list(groups.values())


def check_distinct_files(paths: list[str]) -> None:
    """Raise InputError when the same file is given twice (it would fake a zero-noise pair): the same
    device and inode, so that another spelling, a symbolic link or a hard link is caught (a copy under
    another name is caught when decoded: :mod:`ptc.ingest.duplicates`)."""
    seen: dict[object, str] = {}
    for path in paths:
        try:
            info = os.stat(path)
            key: object = (info.st_dev, info.st_ino)
        except OSError:  # missing or unreadable: the reader names the problem
            key = os.path.realpath(path)
        if key in seen:
            raise InputError(path, f"given twice (also as {seen[key]})")
        seen[key] = path


def single_group(infos: list[FrameInfo], minimum_frames: int = 2) -> Group:
    """The one group a burst must form; InputError listing the groups when settings are mixed.

    ptc refuses mixed settings rather than guessing which frames belong together: pass each
    group's files separately.
    """
    groups = group_infos(infos)
    if not groups:
        raise InputError(None, "no frames given")
    if len(groups) > 1:
        listing = "; ".join(g.describe() for g in groups)
        raise InputError(None, f"frames have mixed settings, analyse one group at a time: {listing}")
    group = groups[0]
    if len(group.infos) < minimum_frames:
        raise InputError(group.infos[0].path, f"only {len(group.infos)} frame: a burst needs at least "
                                              f"{minimum_frames} frames of the same scene")
    return group
