"""Raw decoder backends behind one interface: LibRaw (the reference) and the fast paths proven against it.

LibRaw, through rawpy (:mod:`ptc.ingest.raw`), is the reference decoder and the fallback: it decodes a
burst's first frame and every frame no fast path may take, and it alone describes a frame
(:class:`~ptc.core.frame.FrameInfo`). A *fast path* reads the pixels of later frames laid out like the
first one:

* ``strips`` (:mod:`ptc.ingest.dng_strips`): the strips of an uncompressed 16-bit CFA DNG, read as bytes.
* ``flashraw``: the flashraw decoder (Rust, PyPI ``flashraw``, the optional extra ``ptc[fast]``), for every
  format it reads; called with DNG opcodes off (LibRaw's ``raw_image_visible`` applies none), the strict
  corruption policy (a truncated or damaged file raises instead of being patched) and one thread per
  frame (frames are decoded in parallel, one per worker).

On a format the test suite proved (:data:`PROVEN_CLASSES`, with the decoder versions of that proof,
:data:`PROOF_VERSIONS`), flashraw decodes and describes every frame, the first one included, and LibRaw
is not called (:func:`tested_path`; flashraw's levels are still checked against the file's DNG tags).
Otherwise a fast path is used for a burst only once it has been *proven* on the burst's first frame: its pixels
equal LibRaw's bit for bit and its black levels (per CFA position), white level and CFA pattern equal
the FrameInfo LibRaw gave (levels or pattern given on the command line are not compared). A later file
goes through it only when its layout signature (size, format, compression, levels, CFA, camera and
capture settings) equals the first file's; any other file, and any file the fast path fails on, is
decoded by LibRaw, which names the problem if there is one.

``decoder`` (``--decoder``) chooses: ``auto`` the first of :data:`AUTO_ORDER` that is installed and
proven, else LibRaw; ``libraw`` LibRaw for every frame; ``flashraw`` flashraw for every frame after the
first, an error (exit 2) when it is not installed or not proven on the first frame.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np

from ptc.core.buffers import BufferPool
from ptc.core.errors import InputError
from ptc.core.findings import Finding
from ptc.core.frame import FrameInfo

#: Told of a finding about one file while it is read (``inputs.findings``, :mod:`ptc.core.findings`).
OnFinding = Callable[[Finding], None]
DECODERS = ("auto", "libraw", "flashraw")
#: The fast paths ``auto`` tries, cheapest first.
AUTO_ORDER = ("strips", "flashraw")
#: flashraw's decode options that make its output LibRaw's ``raw_image_visible`` (module docstring).
FLASHRAW_OPTIONS = {"crop": "active", "apply_opcodes": False, "corruption_policy": "strict", "threads": 1}
#: flashraw's name of lossless-JPEG (LJ92) compression.
LJ92_COMPRESSION = "lossless-jpeg"


class FastPath(Protocol):
    """A way to read the pixels of frames laid out like a burst's first one, without LibRaw."""

    name: str

    def layout(self, path: str):
        """What :meth:`read` needs to know about ``path`` (with a ``signature``), or None when this path
        cannot read it."""

    def read(self, path: str, layout, buffers: BufferPool | None) -> np.ndarray:
        """The visible raw pixels (uint16, C-contiguous); raises on a file it fails on."""

    def disagreement(self, layout, info: FrameInfo, compare: dict[str, bool]) -> str | None:
        """Why this path's metadata for a file differs from LibRaw's ``info`` (None: it agrees);
        ``compare`` says which of ``black``, ``white``, ``pattern`` to compare."""


class StripPath:
    """Uncompressed 16-bit CFA DNG strips (:mod:`ptc.ingest.dng_strips`); its signature holds every tag
    that decides LibRaw's levels, so a proven first frame vouches for the metadata of the rest."""

    name = "strips"

    def layout(self, path: str):
        from ptc.ingest.dng_strips import strip_layout

        return strip_layout(path)

    def read(self, path: str, layout, buffers: BufferPool | None) -> np.ndarray:
        from ptc.ingest.dng_strips import read_visible

        return read_visible(path, layout, buffers)

    def disagreement(self, layout, info: FrameInfo, compare: dict[str, bool]) -> str | None:
        return None


@dataclass(frozen=True)
class FlashrawLayout:
    """flashraw's view of a file: the signature of its layout, and its levels and CFA on the visible area.

    black_dn : black level per CFA position of the visible area (rows of the period), DN.
    white_dn : white level, DN. pattern : CFA letters of the visible area's period (``None``: no CFA).
    size : (width, height) of the visible area, px. format_class : :class:`FormatClass` of the file.
    """

    signature: tuple
    black_dn: tuple[tuple[float, ...], ...]
    white_dn: float
    pattern: str | None
    size: tuple[int, int]
    format_class: FormatClass


class FormatClass(NamedTuple):
    """What decides whether a decoder reads a raw file as LibRaw does: the container and compression,
    the CFA layout, how the data is laid out (tiles or strips), the sample depth, the black level's
    repeat pattern and whether it has row/column deltas, margins around the visible area and DNG opcodes
    (a DNG with a linearization table is in no proven class). Two files of one class are decoded by the same code paths of both
    decoders; :data:`PROVEN_CLASSES` lists those the test suite proved."""

    format: str
    compression: str
    layout: str
    access: str
    bits_per_sample: int
    cfa_period: tuple[int, int]
    black_repeat: tuple[int, int, int]
    black_deltas: bool
    margins: bool
    opcodes: bool


def is_lj92_dng(kind: FormatClass) -> bool:
    """Whether files of ``kind`` are lossless-JPEG (LJ92) compressed DNG, whose streams flashraw's strict policy
    does not check through (:mod:`ptc.ingest.lj92_check` does)."""
    return kind.format == "DNG" and kind.compression == LJ92_COMPRESSION


class FlashrawPath:
    """The flashraw decoder (module docstring)."""

    name = "flashraw"

    def __init__(self, module):
        self.flashraw = module

    def layout(self, path: str) -> FlashrawLayout | None:
        try:
            with self.flashraw.open(path) as raw:
                meta, geometry, access = raw.metadata, raw.frame_info, raw.capabilities.random_access.kind
        except Exception:  # noqa: BLE001 — flashraw cannot read it: LibRaw decides and reports
            return None
        if geometry.black_from_masked or geometry.sample_format != "u16" or geometry.channels != 1:
            return None  # black measured per frame, float or multi-sample data: LibRaw's path only
        area = geometry.active_area
        period = (int(meta.cfa.height), int(meta.cfa.width)) if meta.cfa else (1, 1)
        black = tuple(tuple(float(geometry.black_level.at(area.x + x, area.y + y)) for x in range(period[1]))
                      for y in range(period[0]))
        pattern = meta.cfa.shifted(area.x, area.y).pattern if meta.cfa else None
        white = float(max(geometry.white_level)) if geometry.white_level else float("nan")
        signature = (meta.format, meta.compression, meta.width, meta.height, meta.raw_width, meta.raw_height,
                     meta.bits_per_sample, meta.cfa, geometry.black_level, geometry.white_level, tuple(area),
                     tuple(geometry.crop), meta.camera.make, meta.camera.model, meta.exposure.iso,
                     meta.exposure.exposure_time)
        level = geometry.black_level
        kind = FormatClass(str(meta.format), str(meta.compression), str(geometry.layout), str(access),
                           int(meta.bits_per_sample), period, (level.rows, level.cols, level.samples),
                           bool(level.row_deltas or level.col_deltas),
                           (area.x, area.y, area.width, area.height) != (0, 0, meta.raw_width, meta.raw_height),
                           bool(meta.opcodes))
        return FlashrawLayout(signature, black, white, pattern, (area.width, area.height), kind)

    def read(self, path: str, layout, buffers: BufferPool | None) -> np.ndarray:
        """flashraw's pixels of ``path``; an LJ92 DNG's streams and decoded values are checked after the decode
        (:func:`ptc.ingest.lj92_check.check_stream`, :func:`~ptc.ingest.lj92_check.check_decoded_range`:
        :class:`~ptc.ingest.lj92_check.StreamInconsistent` for a damaged file, LookupError when its streams
        cannot be checked; LibRaw then reads the file)."""
        lj92 = is_lj92_dng(layout.format_class)
        if lj92:
            from ptc.ingest.lj92_check import check_decoded_range, check_stream
        try:
            with self.flashraw.open(path) as raw:
                frame = raw.decode("raw-u16", **FLASHRAW_OPTIONS)
                if frame.incomplete or frame.warnings:
                    raise OSError(f"{path}: flashraw decoded it with warnings: {frame.warnings}")
                pixels = frame.array
        except Exception:
            if lj92:  # a damaged stream flashraw refused is named as one too
                check_stream(path)
            raise
        if lj92:  # after the decode, which needs no compiled code: the walk may still be loading meanwhile
            check_stream(path)
            check_decoded_range(path, pixels, layout.format_class.bits_per_sample)
        if pixels.dtype == np.uint16 and pixels.flags.c_contiguous:
            return pixels
        out = buffers.take(pixels.shape, np.uint16) if buffers is not None else np.empty(pixels.shape, np.uint16)
        np.copyto(out, pixels)
        return out

    def disagreement(self, layout: FlashrawLayout, info: FrameInfo, compare: dict[str, bool]) -> str | None:
        pattern = layout.pattern or "mono"
        if compare["pattern"] and pattern != info.cfa_pattern:
            return f"CFA pattern {pattern}, LibRaw {info.cfa_pattern}"
        if compare["black"] and compare["pattern"] and layout.black_dn != tuple(map(tuple, info.black_level_dn)):
            return f"black level {layout.black_dn} DN, LibRaw {info.black_level_dn}"
        if compare["white"] and layout.white_dn != info.white_level_dn:
            return f"white level {layout.white_dn:g} DN, LibRaw {info.white_level_dn:g}"
        return None


#: The decoder packages of the test suite's proof (``tests/test_decoders.py``; rawpy 0.28.0's wheels bundle
#: LibRaw :data:`PROOF_LIBRAW`); :data:`PROVEN_CLASSES` vouches for these versions only (any other pair:
#: every burst is proven on its first frame). Read from the installed packages' metadata, so that a
#: burst read by flashraw alone never loads rawpy.
PROOF_VERSIONS = {"flashraw": "0.3.1", "rawpy": "0.28.0"}
#: The LibRaw version of the proof (checked by the test against ``rawpy.libraw_version``).
PROOF_LIBRAW = (0, 22, 2)

#: Format classes on which ``tests/test_decoders.py`` proves flashraw equal to LibRaw on every file of the
#: class it has (pixels bit for bit and the whole FrameInfo: size, CFA, black and white levels), each
#: class by at least one file (the test fails on a class it has no file of). A DNG of one of these
#: classes, with no linearization table and its capture settings in EXIF, is decoded and described by
#: flashraw alone, first frame included (:func:`tested_path`).
#:
#: On intact LJ92 tiles flashraw 0.3.1 equals LibRaw; a damaged tile its strict policy may decode to wrong
#: pixels without a warning (session 5's differential fuzz). So every LJ92 frame flashraw decodes has its
#: streams checked before its pixels are used (:mod:`ptc.ingest.lj92_check`, exact, ~21 ms per 24 MP frame); a frame that fails
#: the check is decoded by LibRaw and named in ``inputs.findings`` (``stream_inconsistent``). LJ92 classes
#: are proven only where that check can run (numba installed).
PROVEN_CLASSES = frozenset({
    # ptc simulate: uncompressed Bayer and monochrome (fixtures/demo, phone-high-iso, the bench's plain burst)
    FormatClass("DNG", "uncompressed", "bayer", "rows", 16, (2, 2), (2, 2, 1), False, False, False),
    FormatClass("DNG", "uncompressed", "monochrome", "rows", 16, (1, 1), (1, 1, 1), False, False, False),
    # a real camera DNG with margins (Canon EOS 550D, shared/data/single-raws/tinydng_colorchart.dng)
    FormatClass("DNG", "uncompressed", "bayer", "rows", 14, (2, 2), (1, 1, 1), False, True, False),
    # ptc simulate --compression lj92: 256 × 256 tiles, Bayer of 10, 12 and 14 bits (phone-high-iso, phone-base,
    # fullframe-*; the bench's LJ92 burst) and 16-bit monochrome (astro-cooled)
    *(FormatClass("DNG", LJ92_COMPRESSION, "bayer", "tiles", bits, (2, 2), (2, 2, 1), False, False, False)
      for bits in (10, 12, 14)),
    FormatClass("DNG", LJ92_COMPRESSION, "monochrome", "tiles", 16, (1, 1), (1, 1, 1), False, False, False),
})


def flashraw_module():
    """The flashraw module, or None when it is not installed (or fails to load)."""
    try:
        import flashraw
    except Exception:  # noqa: BLE001 — an optional extra: absent or broken, LibRaw does the work
        return None
    return flashraw


def flashraw_version() -> str | None:
    """The installed flashraw's version, or None."""
    module = flashraw_module()
    return getattr(module, "__version__", "unknown") if module is not None else None


def fast_paths(decoder: str) -> list[FastPath]:
    """The fast paths ``decoder`` lets a burst try, in order (raises InputError for a forced one missing)."""
    if decoder not in DECODERS:
        raise InputError(None, f"unknown decoder {decoder!r} (expected one of {', '.join(DECODERS)})")
    if decoder == "libraw":
        return []
    module = flashraw_module()
    if decoder == "flashraw":
        if module is None:
            raise InputError(None, "--decoder flashraw: flashraw is not installed (pip install 'ptc[fast]')")
        return [FlashrawPath(module)]
    paths: list[FastPath] = [StripPath()]
    return paths + ([FlashrawPath(module)] if module is not None else [])


def speculation(first_path: str, decoder: str) -> tuple[FastPath, object] | None:
    """The fast path a burst would most likely take, and its layout of the first file, from metadata alone
    (nothing decoded): the first of :func:`fast_paths` that can read it. Its frames may be decoded while
    LibRaw decodes the first one, to be used only once :func:`fast_reader` proves the same path."""
    if not regular_file(first_path):
        return None
    for path in fast_paths(decoder):
        layout = path.layout(first_path)
        if layout is not None:
            return path, layout
    return None


def regular_file(path: str) -> bool:
    """Whether ``path`` is a regular file (a fast path never opens a FIFO, socket or device: opening a FIFO
    blocks; the normal readers refuse them with their own message)."""
    return os.path.isfile(path)


def proven(path: FastPath, first_path: str, first_pixels: np.ndarray, info: FrameInfo,
           compare: dict[str, bool], decoded: np.ndarray | None = None) -> tuple[object | None, str | None]:
    """Whether ``path`` reproduces LibRaw on a burst's first frame: (its layout, None) when it does,
    (None, the reason) when it does not. ``decoded``: ``path``'s pixels of the first file when already
    decoded (while LibRaw decoded it, :func:`ptc.ingest.burst.read_ahead`): compared as they are."""
    layout = path.layout(first_path)
    if layout is None:
        return None, f"{path.name} cannot read it"
    try:
        pixels = path.read(first_path, layout, None) if decoded is None else decoded
    except Exception as err:  # noqa: BLE001 — a failed proof only means LibRaw decodes the burst
        return None, f"{path.name} fails on it ({type(err).__name__}: {err})"
    if pixels.shape != first_pixels.shape or not np.array_equal(pixels, first_pixels):
        return None, f"{path.name}'s pixels differ from LibRaw's"
    reason = path.disagreement(layout, info, compare)
    return (layout, None) if reason is None else (None, f"{path.name} reads {reason}")


def layout_pixels(path: FastPath, layout, buffers: BufferPool | None, on_finding: OnFinding | None = None
                  ) -> Callable[[str], np.ndarray | None]:
    """A reader of the pixels of files laid out as ``layout`` (a proven first file's) through ``path``:
    None for a file of another layout signature or one the path fails on (LibRaw then reads it). A file
    whose LJ92 streams are damaged (:class:`~ptc.ingest.lj92_check.StreamInconsistent`) is also told to
    ``on_finding`` (its ``stream_inconsistent`` finding)."""
    from ptc.ingest.lj92_check import StreamInconsistent

    def read(file: str) -> np.ndarray | None:
        if not regular_file(file):
            return None
        mine = path.layout(file)
        if mine is None or mine.signature != layout.signature:
            return None
        try:
            return path.read(file, mine, buffers)
        except StreamInconsistent as damaged:
            if on_finding is not None:
                on_finding(damaged.finding())
            return None
        except Exception:  # noqa: BLE001 — LibRaw decodes it and names the problem, if any
            return None

    return read


def fast_reader(first_path: str, first_pixels: np.ndarray, info: FrameInfo, decoder: str,
                compare: dict[str, bool], buffers: BufferPool, decoded: dict[str, np.ndarray] | None = None,
                on_finding: OnFinding | None = None) -> tuple[Callable[[str], np.ndarray | None], str] | None:
    """A reader of the pixels of files laid out like the first one, and its fast path's name; None when
    none is proven (then LibRaw reads every frame). The reader returns None for a file it does not take
    (another layout, or a failure), which then goes to LibRaw. ``decoded``: fast path name → its pixels of
    the first file, where already decoded (:func:`proven`); ``on_finding``: see :func:`layout_pixels`."""
    reasons = []
    for path in fast_paths(decoder):
        layout, reason = proven(path, first_path, first_pixels, info, compare, (decoded or {}).get(path.name))
        if layout is None:
            reasons.append(reason)
            continue

        return layout_pixels(path, layout, buffers, on_finding), path.name
    if decoder == "flashraw":
        raise InputError(first_path, f"--decoder flashraw: not bit-identical to LibRaw here ({'; '.join(reasons)}); "
                                     "use --decoder auto or libraw")
    return None


def installed_versions() -> dict[str, str | None]:
    """The installed versions of the packages :data:`PROOF_VERSIONS` names (None: not installed), from
    their metadata (nothing imported)."""
    from importlib import metadata

    def version(package: str) -> str | None:
        try:
            return metadata.version(package)
        except metadata.PackageNotFoundError:
            return None

    return {package: version(package) for package in PROOF_VERSIONS}


def tested_path(first_path: str, decoder: str, max_pixels: int) -> tuple[FastPath, object, FrameInfo] | None:
    """flashraw, its layout of ``first_path`` and the FrameInfo it gives, when the test suite proved it on
    the file's format (:data:`PROVEN_CLASSES`, with :data:`PROOF_VERSIONS` installed): then no frame of the
    burst needs LibRaw. None otherwise (the burst is proven on its first frame, :func:`fast_reader`), and
    for a file that fails a check made before decoding (the normal readers then report it).

    Cross-checked on the file itself: flashraw's white level and black levels must be the DNG tags' (read
    by tifffile, not by flashraw), and EXIF must give the capture settings (LibRaw would be asked for any
    it lacks)."""
    from ptc.ingest.dng_tags import LINEARIZATION_TABLE, checked_dng_tags
    from ptc.ingest.metadata import exif_settings
    from ptc.ingest.raw_info import SETTINGS, letters_layout, raw_frame_info

    if decoder not in ("auto", "flashraw") or not regular_file(first_path) or installed_versions() != PROOF_VERSIONS:
        return None
    module = flashraw_module()
    if module is None:
        return None
    path = FlashrawPath(module)
    layout = path.layout(first_path)
    if layout is None or layout.format_class not in PROVEN_CLASSES:
        return None
    if is_lj92_dng(layout.format_class):
        from ptc.ingest.lj92_check import check_available, start_loading

        if not check_available():
            return None
        start_loading()  # every frame's check needs the compiled walk: its load begins beside the first decodes
    try:
        tags = checked_dng_tags(first_path, max_pixels)
    except InputError:
        return None
    if tags is None or LINEARIZATION_TABLE in tags or not tags_agree(layout, tags):
        return None
    exif = exif_settings(first_path)
    if any(key not in exif for key in SETTINGS if key != "camera"):
        return None
    info = raw_frame_info(first_path, layout.size, letters_layout(layout.pattern or "", layout.format_class.cfa_period[1]),
                          layout.black_dn, int(layout.white_dn), {key: exif.get(key) for key in SETTINGS})
    return path, layout, info


def tags_agree(layout: FlashrawLayout, tags: dict) -> bool:
    """Whether flashraw's levels are the DNG's BlackLevel and WhiteLevel tags (as tifffile reads them)."""
    from ptc.ingest.dng_tags import BLACK_LEVEL, WHITE_LEVEL

    white, black = tags.get(WHITE_LEVEL), tags.get(BLACK_LEVEL)
    if not white or not black or float(max(white)) != layout.white_dn:
        return False
    values = sorted(value for row in layout.black_dn for value in row)
    return sorted(black) == values if len(black) == len(values) else set(black) == set(values)
