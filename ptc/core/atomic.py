"""Atomic file output: write to a temporary file in the target folder, then rename over the target.

Only regular files are ever replaced: an existing device node, FIFO, socket or symbolic link at the
target is refused even with ``force`` (``-o /dev/null --force`` as root would otherwise replace the
system's ``/dev/null`` with a regular file), and so is a target that is one of the run's inputs.
"""

from __future__ import annotations

import contextlib
import errno
import os
import secrets
import stat
from collections.abc import Iterable
from pathlib import Path

from ptc.core.errors import InputError

#: Longest file name (bytes) most file systems take (NAME_MAX); the temporary name is kept within it.
NAME_MAX_BYTES = 255
#: Bytes of a temporary name besides the target's name: ``.`` + ``.`` + mkstemp's 8 characters + ``.tmp``.
TEMP_NAME_EXTRA = 14


def write_atomically(path: str | os.PathLike, data: str | bytes, force: bool = False,
                     inputs: Iterable[str | os.PathLike] = ()) -> None:
    """Write ``data`` (text as UTF-8, or bytes) to ``path`` without ever leaving a partial file.

    Refuses to replace an existing file unless ``force``, and never replaces anything but a regular
    file or one of ``inputs`` (see :func:`check_target`); the file gets the usual permissions (0666
    less the umask), not mkstemp's private 0600. An interrupt, a signal (see :mod:`ptc.interrupt`)
    or a full disk removes the temporary file.
    """
    target = check_target(path, force, inputs, probe=False)
    payload = data.encode("utf-8") if isinstance(data, str) else data
    tmp = None
    try:
        while True:  # the name is known before the file exists, so a signal at any point can remove it
            tmp = temp_path(target)
            try:
                fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # less the umask
                break
            except FileExistsError:
                continue
        with os.fdopen(fd, "wb") as handle:
            handle.write(payload)
        check_target(target, force, inputs, probe=False)  # nothing else appeared there meanwhile
        os.replace(tmp, target)
    except BaseException as err:
        if tmp is not None:
            with contextlib.suppress(OSError):
                Path(tmp).unlink()
        if isinstance(err, OSError) and not isinstance(err, InputError):
            raise InputError(str(target), f"cannot write here: {err.strerror or err}") from None
        raise


def temp_path(target: Path) -> Path:
    """A fresh temporary name beside ``target``: ``.<name>.<8 random hex digits>.tmp`` (not created).

    The callers assign it before creating the file (``O_EXCL``), so the cleanup of a signal or an error
    that arrives at any moment knows it; ``tempfile.mkstemp`` creates the file before its caller learns
    the name, and a SIGTERM in between left it behind."""
    return target.parent / f"{temp_prefix(target.name)}{secrets.token_hex(4)}.tmp"


def temp_prefix(name: str) -> str:
    """``.<name>.`` for the temporary file, the name shortened so that the whole stays within NAME_MAX."""
    room = NAME_MAX_BYTES - TEMP_NAME_EXTRA
    while len(os.fsencode(name)) > room:
        name = name[:-1]
    return f".{name}."


def check_target(path: str | os.PathLike, force: bool = False, inputs: Iterable[str | os.PathLike] = (),
                 probe: bool = True) -> Path:
    """Raise InputError unless ``path`` can be written.

    It must not exist (or, with ``force``, be a regular file), must not be one of ``inputs`` (the
    same file by device and inode, whatever the spelling or link), and must lie in an existing folder
    where a file can be created (``probe`` creates and removes one, so that a read-only or
    unwritable folder is found before any work, not after the whole run).
    """
    target = Path(path)
    existing = _lstat(target)
    if existing is not None:
        kind = file_kind(existing.st_mode)
        if stat.S_ISDIR(existing.st_mode):
            raise InputError(str(target), "is a directory, expected an output file name")
        if not stat.S_ISREG(existing.st_mode):
            raise InputError(str(target), f"exists and is a {kind}, not a regular file: ptc replaces only "
                                          "regular files (remove it or choose another name)")
        if any(_same_file(existing, other) for other in inputs):
            raise InputError(str(target), "is one of the inputs: writing the output there would destroy it")
        if not force:
            raise InputError(str(target), "already exists (use --force to overwrite)")
    if not target.parent.is_dir():
        missing = errno.ENOTDIR if target.parent.exists() else errno.ENOENT
        raise InputError(str(target), f"cannot write here: {os.strerror(missing)}")
    if probe:
        probe_folder(target)
    return target


def check_targets(paths: Iterable[str | os.PathLike | None], force: bool = False,
                  inputs: Iterable[str | os.PathLike] = ()) -> None:
    """:func:`check_target` for each output of a run (None: not wanted), and no two outputs the same."""
    inputs = list(inputs)
    seen: dict[str, str] = {}
    for path in paths:
        if path is None:
            continue
        target = check_target(path, force, inputs)
        key = os.path.realpath(target)
        if key in seen:
            raise InputError(str(path), f"is also the output {seen[key]}: give each output its own name")
        seen[key] = str(path)


def probe_folder(target: Path) -> None:
    """Create and remove a temporary file beside ``target``; InputError when the folder refuses it."""
    tmp = temp_path(target)
    try:
        os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
    except OSError as err:
        raise InputError(str(target), f"cannot write here: {err.strerror or err}") from None
    finally:
        with contextlib.suppress(OSError):  # absent, or a read-only file system (EROFS even for a missing name)
            tmp.unlink()


def file_kind(mode: int) -> str:
    """``regular file``, ``directory``, ``symbolic link``, ``FIFO``, ``socket``, ``character device``…"""
    kinds = ((stat.S_ISREG, "regular file"), (stat.S_ISDIR, "directory"), (stat.S_ISLNK, "symbolic link"),
             (stat.S_ISFIFO, "FIFO"), (stat.S_ISSOCK, "socket"), (stat.S_ISCHR, "character device"),
             (stat.S_ISBLK, "block device"))
    return next((name for test, name in kinds if test(mode)), "special file")


def _lstat(path: Path) -> os.stat_result | None:
    try:
        return os.lstat(path)
    except FileNotFoundError:
        return None
    except OSError as err:
        raise InputError(str(path), f"cannot write here: {err.strerror or err}") from None


def _same_file(existing: os.stat_result, other: str | os.PathLike) -> bool:
    try:
        mine = os.stat(other)
    except OSError:
        return False
    return (mine.st_dev, mine.st_ino) == (existing.st_dev, existing.st_ino)


def current_umask() -> int:
    """The process's umask (read by setting and restoring it)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask
