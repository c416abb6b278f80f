"""Master darks: N dark frames combined per pixel (:mod:`ptc.astro.combine`), streamed in row bands.

Row band b of all N frames (``band_rows``: ~2 M values, whole CFA periods) is combined at a time,
``threads`` bands at once (numpy releases the GIL). The bands come from one of two sources:

* :class:`FitsRows`: uncompressed FITS frames (:mod:`ptc.ingest.fits_rows`) — each band of each
  file is read straight into the band array with ``preadv``; no frame is ever held whole.
* :class:`BandStack`: every other file — decoded once each (thread pool) and written band-major to
  memory or to an unlinked scratch file, then read back one band at a time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ptc.astro.combine import CombineParameters, combine_stack
from ptc.core.errors import InputError
from ptc.core.frame import FrameInfo


class BandStack:
    """N frames of one size, stored band-major so that one row band of all frames is one read.

    Frames are written once each (:meth:`put`); :meth:`band` reads rows ``[r0, r1)`` of all N frames
    into the caller's buffer as an (N, r1 − r0, width) array in the frames' dtype. Held in memory when ``N × frame bytes`` fits
    ``max_memory_bytes``, else in an unlinked scratch file under ``scratch_dir`` (written with
    ``pwrite``, read with ``pread``: the page cache holds it, not the process).
    """

    def __init__(self, n_frames: int, shape: tuple[int, int], dtype, rows_per_band: int,
                 max_memory_bytes: int, scratch_dir: str | None = None):
        import tempfile

        self.n, self.shape, self.dtype, self.rows = n_frames, shape, np.dtype(dtype), rows_per_band
        self.row_bytes = shape[1] * self.dtype.itemsize
        total = n_frames * shape[0] * self.row_bytes
        self.memory = np.empty((n_frames,) + shape, self.dtype) if total <= max_memory_bytes else None
        self.file = None if self.memory is not None else tempfile.TemporaryFile(dir=scratch_dir, prefix="ptc-dark-")

    def bands(self) -> list[tuple[int, int]]:
        """The row bands ``(r0, r1)`` in order."""
        return row_bands(self.shape[0], self.rows)

    def _offset(self, index: int, r0: int) -> int:
        return (r0 * self.n + index * (min(r0 + self.rows, self.shape[0]) - r0)) * self.row_bytes

    def put(self, index: int, pixels: np.ndarray) -> None:
        """Store frame ``index`` (converted to the stack's dtype)."""
        import os

        pixels = np.ascontiguousarray(pixels, dtype=self.dtype)
        if self.memory is not None:
            self.memory[index] = pixels
            return
        for r0, r1 in self.bands():
            os.pwrite(self.file.fileno(), pixels[r0:r1].tobytes(), self._offset(index, r0))

    def band(self, r0: int, r1: int, out: np.ndarray) -> np.ndarray:
        """Rows [r0, r1) of every frame, shape (N, r1 − r0, width), read into ``out`` (flat, ≥ that size)."""
        import os

        band = _band_view(out, self.n, r1 - r0, self.shape[1])
        if self.memory is not None:
            np.copyto(band, self.memory[:, r0:r1])
        else:
            os.preadv(self.file.fileno(), [memoryview(band).cast("B")], self._offset(0, r0))
        return band

    def close(self) -> None:
        """Release the scratch file."""
        if self.file is not None:
            self.file.close()


class FitsRows:
    """N uncompressed FITS frames of one size and type, read band by band straight from the files.

    layouts : the frames' :class:`~ptc.ingest.fits_rows.RowLayout` (same shape and dtype); :meth:`band`
    reads rows ``[r0, r1)`` of every file once, into the caller's buffer as an (N, r1 − r0, width) array.
    """

    def __init__(self, layouts: list, rows_per_band: int):
        first = layouts[0]
        for layout in layouts:
            _check_like(layout.path, layout.shape, layout.dtype, first.shape, first.dtype)
        self.layouts, self.shape, self.dtype, self.rows = layouts, first.shape, first.dtype, rows_per_band
        self.n = len(layouts)

    def bands(self) -> list[tuple[int, int]]:
        """The row bands ``(r0, r1)`` in order."""
        return row_bands(self.shape[0], self.rows)

    def band(self, r0: int, r1: int, out: np.ndarray) -> np.ndarray:
        """Rows [r0, r1) of every frame, shape (N, r1 − r0, width), read into ``out`` (flat, ≥ that size)."""
        from ptc.ingest.fits_rows import read_rows

        band = _band_view(out, self.n, r1 - r0, self.shape[1])
        for layout, rows in zip(self.layouts, band):
            read_rows(layout, r0, r1, rows)
        return band

    def close(self) -> None:
        """Nothing to release (each read opens and closes its file)."""


def _band_view(buffer: np.ndarray, n_frames: int, rows: int, width: int) -> np.ndarray:
    """The start of a flat buffer as a contiguous (n_frames, rows, width) array."""
    return buffer[:n_frames * rows * width].reshape(n_frames, rows, width)


def row_bands(height: int, rows_per_band: int) -> list[tuple[int, int]]:
    """The row bands ``(r0, r1)`` covering ``height`` rows, ``rows_per_band`` each (the last one shorter)."""
    return [(r0, min(r0 + rows_per_band, height)) for r0 in range(0, height, rows_per_band)]


def band_rows(n_frames: int, width: int, period_rows: int, values_per_band: int = 2 ** 21) -> int:
    """Rows per band: about ``values_per_band`` values of all frames, a multiple of the CFA period."""
    rows = max(values_per_band // max(n_frames * width, 1), 1)
    return max(rows - rows % period_rows, period_rows)


def combine_bands(source: BandStack | FitsRows, params: CombineParameters, threads: int = 2,
                  on_band=None) -> tuple[np.ndarray, np.ndarray]:
    """Combine a band source band by band (``threads`` bands at a time; numpy releases the GIL).

    Each thread reads its bands into one buffer of its own and sorts them there (fresh band-sized
    arrays would cost a page fault per 4 KiB each time). Returns the combined frame (float32, DN) and
    the per-pixel count of rejected values (uint16); ``on_band(r0, r1)`` is called after each band.
    """
    import threading
    from concurrent.futures import ThreadPoolExecutor

    combined = np.empty(source.shape, np.float32)
    rejected = np.empty(source.shape, np.uint16)
    bands = source.bands()
    buffer_size = max(r1 - r0 for r0, r1 in bands) * source.shape[1] * source.n
    local = threading.local()

    def work(band: tuple[int, int]) -> None:
        r0, r1 = band
        if not hasattr(local, "buffer"):
            local.buffer = np.empty(buffer_size, source.dtype)
        stack = source.band(r0, r1, local.buffer)
        combined[r0:r1], rejected[r0:r1] = combine_stack(stack, params, overwrite=True)
        if on_band is not None:
            on_band(r0, r1)

    with ThreadPoolExecutor(max_workers=max(threads, 1)) as pool:
        list(pool.map(work, bands))
    return combined, rejected


# ---------------------------------------------------------------------------------------------
# Master darks from files.

#: Extra FITS keywords carried from the first dark into the master, with their synonyms.
CARRIED_CARDS = {"SET-TEMP": ("SET-TEMP", "SET_TEMP"), "OFFSET": ("OFFSET",), "GAIN": ("GAIN",),
                 "INSTRUME": ("INSTRUME",), "XBINNING": ("XBINNING",), "YBINNING": ("YBINNING",)}
MAX_TEMPERATURE_SPREAD_C = 2.0


@dataclass
class MasterDark:
    """A combined dark frame and how it was made.

    data : float32 (H, W), DN (the black level included unless ``bias_subtracted``).
    rejected : uint16 (H, W), values rejected per pixel.
    info : the first dark's FrameInfo (``temperature_c`` is the mean over the darks).
    n_frames : darks combined; params : the combination; bias_frames : bias frames subtracted (0: none).
    cards : FITS keywords carried from the first dark (SET-TEMP, OFFSET, GAIN, …).
    """

    data: np.ndarray
    rejected: np.ndarray
    info: FrameInfo
    n_frames: int
    params: CombineParameters
    bias_frames: int = 0
    cards: dict | None = None

    @property
    def bias_subtracted(self) -> bool:
        """Whether a master bias was subtracted."""
        return self.bias_frames > 0


def fits_cards(path: str, keys: dict = CARRIED_CARDS) -> dict:
    """The keywords ``keys`` (first synonym present) and PTCCAL/BIASSUB of a FITS file; {} for other files."""
    from ptc.ingest import FITS_MAGIC

    with open(path, "rb") as handle:
        if not handle.read(len(FITS_MAGIC)).startswith(FITS_MAGIC):
            return {}
    from astropy.io import fits

    from ptc.ingest.fits import quiet_astropy

    with quiet_astropy():
        header = fits.getheader(path)
    found = {}
    for name, synonyms in {**keys, "PTCCAL": ("PTCCAL",), "BIASSUB": ("BIASSUB",)}.items():
        present = [k for k in synonyms if k in header]
        if present:
            found[name] = header[present[0]]
    return found


def check_dark_settings(infos: list[FrameInfo], max_temperature_spread_c: float = MAX_TEMPERATURE_SPREAD_C) -> None:
    """Refuse darks of mixed settings (camera, size, CFA, ISO/gain, exposure) or temperatures.

    ptc makes one master per call: mixed groups are listed so each can be passed on its own.
    """
    from ptc.accumulate.group import single_group

    single_group(infos, minimum_frames=1)
    temperatures = [i.temperature_c for i in infos if i.temperature_c is not None]
    if temperatures and max(temperatures) - min(temperatures) > max_temperature_spread_c:
        raise InputError(None, f"darks span {min(temperatures):g}–{max(temperatures):g} °C, more than "
                               f"{max_temperature_spread_c:g} °C: make one master per temperature")


def _refuse_calibrated(paths: list[str]) -> None:
    """InputError for a file that is already a ptc master or calibrated frame (never combine it again)."""
    for path in paths:
        state = fits_cards(path, {}).get("PTCCAL")
        if state:
            raise InputError(path, f"is already a ptc calibration product (PTCCAL='{state}'); give raw frames")


def _check_like(path: str, shape, dtype, first_shape, first_dtype) -> None:
    """InputError unless a frame has the first frame's shape and pixel type."""
    if shape != first_shape or dtype != first_dtype:
        raise InputError(path, f"is {shape} {dtype}, the first frame {first_shape} {first_dtype}")


def stack_files(paths: list[str], infos: list[FrameInfo], overrides, params: CombineParameters, threads: int,
                max_memory_bytes: int, scratch_dir: str | None, on_frames=None) -> tuple[np.ndarray, np.ndarray]:
    """Combine the frames of ``paths`` (``infos``: theirs), each file read once → (combined, rejected).

    Uncompressed FITS frames are read band by band from the files (:class:`FitsRows`); any other set
    is decoded whole, file by file, into a :class:`BandStack`. ``on_frames(count)`` is told the number
    of frames' worth of data done (fractions while bands are read from FITS files).
    """
    from ptc.ingest.fits_rows import row_layout

    rows = band_rows(len(paths), infos[0].width, infos[0].period[0])
    layouts = [row_layout(path) for path in paths]
    if all(layouts):
        source = FitsRows(layouts, rows)
        share = len(paths) / source.shape[0]
        return combine_bands(source, params, threads,
                             None if on_frames is None else lambda r0, r1: on_frames(share * (r1 - r0)))
    from ptc.ingest.burst import read_burst

    frames = read_burst(paths, overrides, threads=threads)
    first = next(frames)
    stack = BandStack(len(paths), first.pixels.shape, first.pixels.dtype, rows, max_memory_bytes, scratch_dir)
    try:
        for index, frame in enumerate(_chain(first, frames)):
            _check_like(frame.info.path, frame.pixels.shape, frame.pixels.dtype, stack.shape, stack.dtype)
            stack.put(index, frame.pixels)
            if on_frames is not None:
                on_frames(1)
        return combine_bands(stack, params, threads)
    finally:
        stack.close()


def _chain(first, rest):
    yield first
    yield from rest


def build_master(paths: list[str], overrides, params: CombineParameters = CombineParameters(),
                 bias_paths: list[str] = (), threads: int = 2, max_memory_bytes: int = 2 ** 30,
                 scratch_dir: str | None = None, on_frames=None) -> MasterDark:
    """Combine dark frames (and, when given, bias frames, subtracted after combination) into a master.

    ``max_memory_bytes`` and ``scratch_dir`` bound the band stack of frames that are not uncompressed
    FITS (:func:`stack_files`); ``on_frames(count)`` reports progress in frames.

    Raises InputError for mixed settings, mixed sizes between darks and biases, or inputs that are
    already calibration products.
    """
    from ptc.accumulate.group import check_distinct_files
    from ptc.ingest import read_info

    paths, bias_paths = [str(p) for p in paths], [str(p) for p in bias_paths]
    check_distinct_files(paths + bias_paths)
    _refuse_calibrated(paths + bias_paths)
    infos = [read_info(p, overrides) for p in paths]
    check_dark_settings(infos)
    data, rejected = stack_files(paths, infos, overrides, params, threads, max_memory_bytes, scratch_dir, on_frames)
    if bias_paths:
        bias_infos = [read_info(p, overrides) for p in bias_paths]
        first = infos[0]
        for info in bias_infos:
            if (info.width, info.height, info.cfa_pattern) != (first.width, first.height, first.cfa_pattern):
                raise InputError(info.path, f"bias is {info.width}×{info.height} {info.cfa_pattern}, the darks "
                                            f"{first.width}×{first.height} {first.cfa_pattern}")
        bias, _ = stack_files(bias_paths, bias_infos, overrides, params, threads, max_memory_bytes, scratch_dir,
                              on_frames)
        data -= bias
    temperatures = [i.temperature_c for i in infos if i.temperature_c is not None]
    info = infos[0].with_changes(temperature_c=float(np.mean(temperatures)) if temperatures else None)
    return MasterDark(data, rejected, info, len(paths), params, len(bias_paths), fits_cards(paths[0]))
