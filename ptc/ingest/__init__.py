"""Ingest: read frames and their metadata from files; every reader returns a Frame (see frame.py).

:func:`read_info` and :func:`read_frame` pick the reader by the file's content (magic bytes), with
the extension as a hint only where content cannot decide (a plain TIFF versus a TIFF-based raw,
unrecognised content), then apply command-line :class:`Overrides` and check the levels. Every
failure is an :class:`~ptc.core.errors.InputError` naming the file and the reason.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path

from ptc.core.errors import InputError
from ptc.core.frame import Frame, FrameInfo, FrameSize, bayer_layout, mono_layout
from ptc.ingest.limits import DEFAULT_MAX_FRAME_PIXELS
from ptc.ingest.metadata import apply_overrides, check_levels


@dataclass(frozen=True)
class Overrides:
    """Metadata given on the command line that replaces (or supplies) what a file says.

    black_dn : black level in DN for every channel.
    white_dn : white (clip) level in DN.
    pattern : CFA pattern, ``RGGB``/``BGGR``/``GRBG``/``GBRG``/``mono``.
    exposure_s : exposure time in seconds.
    max_frame_pixels : the frame-size cap (pixels) a header may claim (:mod:`ptc.ingest.limits`).
    decoder : how a burst's raw frames are decoded, ``auto``, ``libraw`` or ``flashraw``
        (:mod:`ptc.ingest.decoders`); single files are always described and decoded by LibRaw.
    """

    black_dn: float | None = None
    white_dn: float | None = None
    pattern: str | None = None
    exposure_s: float | None = None
    max_frame_pixels: int = DEFAULT_MAX_FRAME_PIXELS
    decoder: str = "auto"


FITS_EXTENSIONS = {".fits", ".fit", ".fts"}
TIFF_EXTENSIONS = {".tif", ".tiff"}
IMAGE_EXTENSIONS = {".png", ".exr"} | TIFF_EXTENSIONS
TIFF_MAGIC = (b"II*\x00", b"MM\x00*")
IMAGE_MAGIC = (b"\x89PNG\r\n\x1a\n", b"v/1\x01")  # PNG, OpenEXR
JPEG_MAGIC = b"\xff\xd8\xff"
FITS_MAGIC = b"SIMPLE  ="
DNG_VERSION_TAG = 50706


def _head(path: str, size: int = 512) -> bytes:
    """The first ``size`` bytes of a readable, non-empty regular file; raises InputError otherwise."""
    file = Path(path)
    if not file.exists():
        raise InputError(path, "no such file")
    if file.is_dir():
        raise InputError(path, "is a directory, expected a frame file")
    if not file.is_file():  # a FIFO would block the read forever; a device is not a frame
        raise InputError(path, "is not a regular file (a FIFO, socket or device), expected a frame file")
    try:
        with open(file, "rb") as handle:
            head = handle.read(size)
    except OSError as err:
        raise InputError(path, f"cannot read ({err.strerror or err})") from None
    if not head:
        raise InputError(path, "empty file (0 bytes)")
    return head


def is_frame_candidate(path) -> bool:
    """Whether a file found in a folder may be a frame: a regular file that is empty (reported as such
    when read) or neither text (a ``truth.json``, a sidecar, a descriptor) nor a JPEG preview."""
    try:
        if not Path(path).is_file():
            return False
        with open(path, "rb") as handle:
            head = handle.read(512)
    except OSError:
        return True  # let the reader name the problem
    if not head or head.startswith(FITS_MAGIC):  # FITS headers are text-like cards
        return True
    return not (looks_like_text(head) or head.startswith(JPEG_MAGIC))


def looks_like_text(head: bytes) -> bool:
    """Whether a file's first bytes are all printable ASCII or line breaks/tabs.

    Binary formats (raw headers, image magics) always hold a NUL or other control byte within
    their first 512 bytes; FITS is text-like but is recognised before this test.
    """
    return all(32 <= byte < 127 or byte in b"\t\r\n" for byte in head)


def _is_dng(path: str) -> bool:
    """Whether a TIFF file carries the DNGVersion tag (a raw, whatever its extension)."""
    import tifffile  # loaded on first use, like the readers

    try:
        with tifffile.TiffFile(path) as tif:
            return DNG_VERSION_TAG in tif.pages.first.tags
    except Exception:  # not parseable by tifffile: let the image reader report it
        return False


def _reader(path: str):
    """The reader module (``raw``, ``fits`` or ``image``) for ``path`` (:func:`reader_kind`), imported now: only
    that reader's library loads (rawpy, astropy or OpenImageIO: astropy alone costs 0.2 s of start-up).

    Every reader module offers ``opened(path, max_pixels)`` (a context manager yielding an open handle;
    it refuses, before decoding, a frame whose header claims more than ``max_pixels`` or more memory
    than the process may use: :func:`ptc.ingest.limits.check_frame_size`),
    ``describe(handle, path) -> FrameInfo`` and ``pixels(handle, info) -> ndarray``.
    """
    return importlib.import_module(f"ptc.ingest.{reader_kind(path)}")


def reader_kind(path: str) -> str:
    """``"raw"``, ``"fits"`` or ``"image"``: the reader of ``path``, chosen by content first (the extension
    decides only where content cannot); InputError for a JPEG or a text file."""
    head, suffix = _head(path), Path(path).suffix.lower()
    if head.startswith(JPEG_MAGIC):
        raise InputError(path, "JPEG is lossy, processed data, not a raw sensor frame")
    if head.startswith(FITS_MAGIC):
        return "fits"
    if head.startswith(IMAGE_MAGIC):
        return "image"
    if looks_like_text(head):
        raise InputError(path, "is a text file, not an image or camera raw")
    if head.startswith(TIFF_MAGIC):
        return "image" if suffix in TIFF_EXTENSIONS and not _is_dng(path) else "raw"
    if suffix in FITS_EXTENSIONS:
        return "fits"
    return "image" if suffix in IMAGE_EXTENSIONS else "raw"


def read_info(path, overrides: Overrides = Overrides()) -> FrameInfo:
    """Return what a file says about its frame (no pixels copied), with ``overrides`` applied.

    Raises InputError for a file that cannot be used (missing, unreadable, unsupported, absurd levels).
    """
    path = str(path)
    reader = _reader(path)
    with reader.opened(path, overrides.max_frame_pixels) as handle:
        info = reader.describe(handle, path)
    return check_levels(apply_overrides(info, overrides))


def read_size(path, overrides: Overrides = Overrides()) -> FrameSize:
    """Return what a file's frame occupies once decoded, from its header alone: a camera raw's from
    LibRaw's header read (its FrameInfo needs the unpack, a full decode), any other file's from
    :func:`read_info`. Raises InputError as :func:`read_info` does before decoding."""
    path = str(path)
    if reader_kind(path) == "raw":
        from ptc.ingest import raw

        return raw.header_size(path, overrides.max_frame_pixels)
    return FrameSize.of(read_info(path, overrides))


def read_frame(path, overrides: Overrides = Overrides()) -> Frame:
    """Return a file's pixels and FrameInfo, with ``overrides`` applied to the info.

    Raises InputError for a file that cannot be used (see :func:`read_info`).
    """
    path = str(path)
    reader = _reader(path)
    with reader.opened(path, overrides.max_frame_pixels) as handle:
        info = reader.describe(handle, path)
        pixels = reader.pixels(handle, info)
    info = check_levels(apply_overrides(info, overrides))
    if pixels.shape != (info.height, info.width):
        raise InputError(path, f"decoded {pixels.shape} pixels, header says {info.height}×{info.width}")
    return Frame(info=info, pixels=pixels)


__all__ = ["DEFAULT_MAX_FRAME_PIXELS", "Frame", "FrameInfo", "FrameSize", "Overrides", "bayer_layout",
           "is_frame_candidate", "mono_layout", "read_info", "read_frame", "read_size"]
