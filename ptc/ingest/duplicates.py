"""Frames given twice: the same file under two names, or a byte-identical copy.

Two identical frames make a noise-free pair: the temporal variance falls, the gain comes out wrong
(8 frames each given twice: 2.134 e-/DN instead of 1.991) and nothing looks amiss. Paths are compared
by device and inode (:func:`ptc.accumulate.group.check_distinct_files`: hard links and symbolic
links), and decoded frames by a fingerprint of their pixels (:class:`Fingerprints`: a copy under
another name).
"""

from __future__ import annotations

import hashlib

import numpy as np

from ptc.core.errors import InputError

#: Rows of a frame hashed for its fingerprint (evenly spaced, whole rows: contiguous and cheap; about
#: 64 × width pixels, under a millisecond for a 24 Mpx frame).
FINGERPRINT_ROWS = 64


def fingerprint(pixels: np.ndarray) -> bytes | None:
    """A 16-byte digest of about :data:`FINGERPRINT_ROWS` evenly spaced rows of ``pixels`` (with its
    shape and type), or None when those rows are constant: frames without noise (all clipped, all
    zero) cannot be told from copies, and refusing them as copies would be a wrong message."""
    if pixels.size == 0:
        return None
    step = max(1, pixels.shape[0] // FINGERPRINT_ROWS)
    sample = np.ascontiguousarray(pixels[::step])
    if sample.min() == sample.max():
        return None
    digest = hashlib.blake2b(digest_size=16)
    digest.update(f"{pixels.shape}{pixels.dtype.str}".encode())
    digest.update(sample.tobytes())
    return digest.digest()


class Fingerprints:
    """The fingerprints of the frames seen so far; :meth:`check` refuses a frame that repeats one."""

    def __init__(self) -> None:
        self.seen: dict[bytes, str] = {}

    def repeated(self, label: str, pixels: np.ndarray, settings: tuple = ()) -> str | None:
        """The label of an earlier frame whose pixels (and ``settings``) ``pixels`` repeat, or None (and this
        frame is remembered as ``label``: a path, or a path and where it was listed)."""
        key = fingerprint(pixels)
        if key is None:
            return None
        key += repr(settings).encode()
        first = self.seen.setdefault(key, label)
        return None if first == label else first

    def check(self, path: str, pixels: np.ndarray, settings: tuple = ()) -> None:
        """Raise InputError naming ``path`` when its pixels (and ``settings``, e.g. camera, ISO, exposure)
        repeat those of an earlier frame; frames of other settings are left to the settings check."""
        first = self.repeated(path, pixels, settings)
        if first is not None:
            raise InputError(path, f"has the same pixels as {first}: a copy of one frame given twice would fake "
                                   "a noise-free pair (give each frame once)")
