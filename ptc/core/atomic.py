"""Atomic file output: write to a temporary file in the target folder, then rename over the target."""

from __future__ import annotations

import errno
import os
import tempfile
from pathlib import Path

from ptc.core.errors import InputError


def write_atomically(path: str | os.PathLike, data: str | bytes, force: bool = False) -> None:
    """Write ``data`` (text as UTF-8, or bytes) to ``path`` without ever leaving a partial file.

    Refuses to replace an existing file unless ``force``; the file gets the usual permissions
    (0666 less the umask), not mkstemp's private 0600.
    """
    target = check_target(path, force)
    payload = data.encode("utf-8") if isinstance(data, str) else data
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    except OSError as err:
        raise InputError(str(target), f"cannot write here: {err.strerror}") from None
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as handle:
            handle.write(payload)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def check_target(path: str | os.PathLike, force: bool = False) -> Path:
    """Raise InputError unless ``path`` can be written: not a directory, absent (or ``force``), in a folder.

    Called before any work, so that a run never ends in an unwritable output.
    """
    target = Path(path)
    if target.is_dir():
        raise InputError(str(target), "is a directory, expected an output file name")
    if target.exists() and not force:
        raise InputError(str(target), "already exists (use --force to overwrite)")
    if not target.parent.is_dir():
        missing = errno.ENOTDIR if target.parent.exists() else errno.ENOENT
        raise InputError(str(target), f"cannot write here: {os.strerror(missing)}")
    return target


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
