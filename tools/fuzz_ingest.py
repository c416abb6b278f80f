"""Mutation fuzzer for ``ptc.ingest.read_frame``: every input must give a Frame or an InputError.

Seeds are small valid files made in memory: a 64×48 Bayer DNG and a 64×48 mono (LinearRaw) DNG from
``ptc.simulate.dng_bytes``, a uint16 FITS with BZERO=32768 and a Bayer FITS (astropy), plus a 16-bit
PNG and a 12-bit TIFF for the OpenImageIO reader. Each input is a seed changed by one to three
mutations: bit flips, byte overwrites with boundary values, truncations, inserted or deleted bytes,
and format-aware ones — a TIFF IFD entry's type/count/value (DNG tags such as BlackLevel,
WhiteLevel, ImageWidth, BitsPerSample, StripByteCounts) or a FITS header card's value (BITPIX,
NAXISn, BZERO, BSCALE, EXPTIME, BAYERPAT, ...) set to an absurd one.

Two more kinds of input (issue 13): **EMVA 1288 descriptors** — a valid descriptor over small TIFF
images in the worker's folder, mutated line by line (absurd numbers: ``inf``, ``1e308``, ``-0``, ``nan``;
image lines reaching outside: ``..``, absolute, ``..\\..\\``, a symbolic link out of the folder; a line
repeated, dropped or swapped; a BOM, CRLF, Latin-1 and UTF-8 text, comment headers over 4 kB) and read with
``read_descriptor`` and the first step's ``step_frames``; an invariant is that no image path leaves the
folder. **Result JSON** — a real ``ptc.fit/1`` result with nodes retyped (number ↔ text ↔ list ↔ object ↔
null), deleted, set to NaN/1e999, or nested thousands deep; it must be refused by
``ptc.core.results.result_problem`` (an InputError in the CLI) or go through every view that reads
results without another exception: the noise budget, the comparison, the CSV and darktable exports, the
HTML page (and, for one input in ten, the plots).

Each input is decoded in a worker *process* (LibRaw, OpenImageIO and cfitsio-free astropy still
run C code: a segfault must become a finding, not end the run). The parent writes the input to a
file, tells the worker its path on a pipe and waits at most ``--timeout`` seconds for the verdict;
a worker that dies (signal or exit) or hangs is recorded and replaced. Workers run under an
address-space limit (``--memory-mb``) so that an absurd size in a header shows up as a
MemoryError finding instead of taking the machine down.

Outcomes per input: ``frame`` (a Frame with consistent shape and levels), ``input_error``
(InputError), and findings — ``bug`` (any other exception, or a Frame that breaks the invariants),
``crash`` (the worker died), ``hang`` (timeout). Python warnings raised while reading (which the
CLI would print on stderr next to its one-line message) are counted as ``warned``.

Findings go to ``--findings`` (default ``/tmp/ptc-fuzz-findings``): per distinct signature
(outcome, exception type, innermost ptc frame) up to 3 inputs, each as ``<sig>-<n>.<ext>`` with a
``.txt`` holding the traceback. ``stats.json`` in that folder is rewritten every few seconds.

Usage::

    python tools/fuzz_ingest.py --minutes 12 --workers 2 --findings /tmp/ptc-fuzz-findings
    python tools/fuzz_ingest.py --replay /tmp/ptc-fuzz-findings/some-input.dng   # re-run one input
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import os
import random
import re
import select
import struct
import subprocess
import sys
import time
import traceback
from pathlib import Path

# --- seeds -----------------------------------------------------------------------------------


def seeds() -> dict[str, tuple[str, bytes]]:
    """name → (extension, bytes) of the small valid files every input is derived from."""
    import numpy as np
    from astropy.io import fits

    from ptc.simulate import dng_bytes, load_profile, simulate_burst
    from ptc.simulate.profiles import resized

    out = {}
    profile = resized(load_profile("phone-base"), 64, 48)
    frame = next(iter(simulate_burst(profile, "ramp", n_frames=1, seed=1)[0]))
    out["bayer_dng"] = (".dng", dng_bytes(frame.pixels, frame.info))
    mono_info = frame.info.with_changes(cfa_pattern="mono", cfa_channels=((0,),), channel_names=("mono",),
                                        black_level_dn=((frame.info.black_level_dn[0][0],),))
    out["mono_dng"] = (".dng", dng_bytes(frame.pixels, mono_info))

    rng = np.random.default_rng(2)
    values = rng.integers(0, 65535, (48, 64), dtype=np.uint16)
    hdu = fits.PrimaryHDU(values)  # astropy writes uint16 as BITPIX=16, BZERO=32768
    hdu.header["EXPTIME"] = 0.5
    hdu.header["DATAMAX"] = 65535
    buffer = io.BytesIO()
    hdu.writeto(buffer)
    out["u16_fits"] = (".fits", buffer.getvalue())
    hdu = fits.PrimaryHDU(values)
    for key, value in dict(BAYERPAT="GRBG", XBAYROFF=0, YBAYROFF=1, ROWORDER="BOTTOM-UP", GAIN=80,
                           BLKLEVEL=64, CCD_TEMP=-10.0, INSTRUME="Fuzz Cam", DATE_OBS="2024-01-01").items():
        hdu.header[key.replace("DATE_OBS", "DATE-OBS")] = value
    buffer = io.BytesIO()
    hdu.writeto(buffer)
    out["bayer_fits"] = (".fits", buffer.getvalue())

    import tifffile

    buffer = io.BytesIO()
    tifffile.imwrite(buffer, (values >> 4), photometric="minisblack", compression=None)
    out["u16_tiff"] = (".tif", buffer.getvalue())
    out["u16_png"] = (".png", _png_bytes(values))
    out["descriptor"] = (".txt", DESCRIPTOR.encode("utf-8"))
    out["result"] = (".json", _result_bytes())
    return out


#: A valid descriptor over the images :func:`descriptor_images` writes into the worker's folder.
DESCRIPTOR = """# EMVA 1288 data set — fuzz seed (Müller, µs)
v 3.0
n 12 32 24
d 0
i img/d0a.tif
i img/d0b.tif
b 1000 10
i img/b1a.tif
i img/b1b.tif
b 2000 20
i img/b2a.tif
i img/b2b.tif
d 2000
i img/d2a.tif
i img/d2b.tif
"""
DESCRIPTOR_IMAGES = ("d0a", "d0b", "b1a", "b1b", "b2a", "b2b", "d2a", "d2b")


def descriptor_images(folder: Path) -> None:
    """12-bit 32×24 TIFFs named in :data:`DESCRIPTOR` under ``folder/img``, a secret image outside the
    folder (``folder/../secret.tif``) and a symbolic link to it inside (``img/escape.tif``)."""
    import numpy as np
    import tifffile

    (folder / "img").mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(3)
    for name in DESCRIPTOR_IMAGES:
        level = 200 if name.startswith("d") else 800 * int(name[1])
        data = rng.normal(level, 10 + level ** 0.5, (24, 32)).clip(0, 4095).astype(np.uint16)
        tifffile.imwrite(folder / "img" / f"{name}.tif", data, photometric="minisblack")
    secret = folder.parent / "secret.tif"
    tifffile.imwrite(secret, np.full((24, 32), 7, dtype=np.uint16), photometric="minisblack")
    link = folder / "img" / "escape.tif"
    if not link.is_symlink():
        link.symlink_to(secret)


def _result_bytes() -> bytes:
    """A real ptc.fit/1 result: the demo baseline shipped with the project."""
    return (Path(__file__).resolve().parents[1] / "fixtures" / "baselines" / "demo.json").read_bytes()


def _png_bytes(values) -> bytes:
    """A 16-bit greyscale PNG written with OpenImageIO."""
    import tempfile

    import OpenImageIO as oiio

    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, "seed.png")
        out = oiio.ImageOutput.create(path)
        out.open(path, oiio.ImageSpec(values.shape[1], values.shape[0], 1, "uint16"))
        out.write_image(values.reshape(values.shape[0], values.shape[1], 1))
        out.close()
        return Path(path).read_bytes()


# --- mutations -------------------------------------------------------------------------------

INTERESTING_8 = [0, 1, 0x7F, 0x80, 0xFF]
INTERESTING_16 = [0, 1, 2, 3, 8, 12, 14, 15, 16, 31, 32, 33, 64, 255, 4095, 0x7FFF, 0x8000, 0xFFFF]
INTERESTING_32 = [0, 1, 2, 0x7FFFFFFF, 0x80000000, 0xFFFFFFFF, 0x10000, 65535, 1 << 24, 0xFFFF0000]
FITS_KEYS = ("BITPIX", "NAXIS", "NAXIS1", "NAXIS2", "NAXIS3", "BZERO", "BSCALE", "EXPTIME", "DATAMAX",
             "BAYERPAT", "XBAYROFF", "YBAYROFF", "ROWORDER", "GAIN", "BLKLEVEL", "PEDESTAL", "SATURATE",
             "CCD-TEMP", "EXTEND", "SIMPLE", "END", "ISO", "OFFSET", "XTENSION", "BLANK")
FITS_VALUES = ("0", "-1", "1", "2", "3", "8", "16", "32", "64", "-32", "-64", "7", "99999999", "-99999999",
               "1E308", "-1E308", "NAN", "INF", "1.5", "'RGGB'", "'RGBW'", "'R'", "''", "'BOTTOM-UP'",
               "T", "F", "'abc", "1E-320", "2147483648", "9223372036854775808", "'GRBGGRBG'", "-0.0")


def _tiff_entries(data: bytes) -> list[int]:
    """Offsets of the 12-byte IFD entries of a little-endian TIFF (IFD 0, chained IFDs, EXIF IFD)."""
    if len(data) < 8 or data[:4] != b"II*\x00":
        return []
    entries, todo, seen = [], [struct.unpack_from("<I", data, 4)[0]], set()
    while todo and len(seen) < 8:
        ifd = todo.pop()
        if ifd in seen or ifd + 2 > len(data):
            continue
        seen.add(ifd)
        (count,) = struct.unpack_from("<H", data, ifd)
        for entry in range(ifd + 2, min(ifd + 2 + 12 * count, len(data) - 11), 12):
            entries.append(entry)
            tag, kind, n, value = struct.unpack_from("<HHII", data, entry)
            if tag in (330, 34665) and kind in (4, 13) and n == 1:
                todo.append(value)
        end = ifd + 2 + 12 * count
        if end + 4 <= len(data):
            todo.append(struct.unpack_from("<I", data, end)[0])
    return entries


def _mutate_tiff_entry(data: bytearray, rng: random.Random) -> None:
    entries = _tiff_entries(bytes(data))
    if not entries:
        return _overwrite(data, rng)
    entry = rng.choice(entries)
    tag, kind, count, value = struct.unpack_from("<HHII", data, entry)
    field = rng.randrange(4)
    if field == 0:  # the tag number itself
        struct.pack_into("<H", data, entry, rng.choice([254, 256, 257, 258, 259, 262, 273, 277, 278, 279, 284,
                                                         33421, 33422, 50706, 50713, 50714, 50717, 50829, 0xFFFF]))
    elif field == 1:  # the type
        struct.pack_into("<H", data, entry + 2, rng.choice([0, 1, 2, 3, 4, 5, 7, 9, 11, 12, 13, 16, 99]))
    elif field == 2:  # the count
        struct.pack_into("<I", data, entry + 4, rng.choice(INTERESTING_32 + [count * 2 & 0xFFFFFFFF, count + 1 & 0xFFFFFFFF, count - 1 & 0xFFFFFFFF]))
    elif kind == 3 and count <= 2 and rng.random() < 0.7:  # an inline SHORT value (width, bits, white, …)
        struct.pack_into("<H", data, entry + 8 + 2 * rng.randrange(count or 1), rng.choice(INTERESTING_16))
    else:  # an inline LONG value or an offset
        struct.pack_into("<I", data, entry + 8, rng.choice(INTERESTING_32 + [len(data), len(data) - 2, value + 1 & 0xFFFFFFFF]))


def _fits_cards(data: bytes) -> list[int]:
    """Offsets of the 80-byte header cards before END in the primary header."""
    cards = []
    for start in range(0, min(len(data), 2880 * 4) - 79, 80):
        cards.append(start)
        if data[start:start + 8] == b"END     ":
            break
    return cards


def _mutate_fits_card(data: bytearray, rng: random.Random) -> None:
    cards = _fits_cards(bytes(data))
    if not cards:
        return _overwrite(data, rng)
    start = rng.choice(cards)
    choice = rng.random()
    if choice < 0.6:  # set a known keyword (this card's or another) to an absurd value
        key = data[start:start + 8].decode("ascii", "replace").strip() if rng.random() < 0.5 else rng.choice(FITS_KEYS)
        card = f"{key:<8}= {rng.choice(FITS_VALUES):>20}".ljust(80)[:80].encode("ascii", "replace")
    elif choice < 0.8:  # blank it or end the header early
        card = (b"END" if rng.random() < 0.5 else b"").ljust(80)
    else:  # garbage in the card
        card = bytes(rng.randrange(32, 127) for _ in range(80))
    data[start:start + 80] = card


def _flip(data: bytearray, rng: random.Random) -> None:
    for _ in range(rng.randint(1, 8)):
        i = rng.randrange(len(data))
        data[i] ^= 1 << rng.randrange(8)


def _overwrite(data: bytearray, rng: random.Random) -> None:
    i = _position(data, rng)
    width = rng.choice([1, 2, 4])
    if width == 1:
        value = bytes([rng.choice(INTERESTING_8 + [rng.randrange(256)])])
    elif width == 2:
        value = struct.pack("<H", rng.choice(INTERESTING_16))
    else:
        value = struct.pack("<I", rng.choice(INTERESTING_32))
    data[i:i + width] = value


def _truncate(data: bytearray, rng: random.Random) -> None:
    cut = rng.choice([rng.randrange(len(data)), rng.randrange(min(len(data), 600)), len(data) - rng.randrange(1, 64)])
    del data[max(cut, 1):]


def _insert(data: bytearray, rng: random.Random) -> None:
    i = _position(data, rng)
    data[i:i] = bytes(rng.randrange(256) for _ in range(rng.choice([1, 2, 4, 16, 80, 300])))


def _delete(data: bytearray, rng: random.Random) -> None:
    i = _position(data, rng)
    del data[i:i + rng.choice([1, 2, 4, 12, 80, 500])]


def _position(data: bytearray, rng: random.Random) -> int:
    """A byte position, biased to the first 1 kB where the headers are."""
    return rng.randrange(min(len(data), 1024)) if rng.random() < 0.7 else rng.randrange(len(data))


ABSURD_NUMBERS = ("inf", "-inf", "nan", "1e308", "-1e308", "1e999", "0", "-0", "-1", "1e-320", "0x10", "1,5",
                  "99999999999999999999", "", "1 2", "٣")
ESCAPES = ("../secret.tif", "img/../../secret.tif", "..\\secret.tif", "img\\..\\..\\secret.tif",
           "/etc/passwd", "C:\\Windows\\win.ini", "img/escape.tif", "img/./d0a.tif", "img//b1a.tif",
           "img/missing.tif", "img", ".", "img/d0a.tif\x00x", "../" * 40 + "etc/hostname")


def _mutate_descriptor(data: bytearray, rng: random.Random) -> None:
    """One line-level change of a descriptor (see the module docstring)."""
    text = data.decode("utf-8", "replace")
    lines = text.splitlines()
    choice = rng.randrange(9)
    at = rng.randrange(len(lines)) if lines else 0
    if choice == 0 and lines:  # an absurd number in a b/d/n line
        fields = lines[at].split()
        if fields and fields[0] in ("b", "d", "n") and len(fields) > 1:
            fields[rng.randrange(1, len(fields))] = rng.choice(ABSURD_NUMBERS)
            lines[at] = " ".join(fields)
    elif choice == 1:  # an image line reaching elsewhere
        lines.insert(at, f"i {rng.choice(ESCAPES)}")
    elif choice == 2 and lines:  # a line repeated (an image listed twice)
        lines.insert(at, lines[rng.randrange(len(lines))])
    elif choice == 3 and lines:
        del lines[at]
    elif choice == 4 and len(lines) > 1:
        other = rng.randrange(len(lines))
        lines[at], lines[other] = lines[other], lines[at]
    elif choice == 5:  # a long comment header
        lines[0:0] = ["# " + "ä" * rng.choice([100, 3000, 9000])] * rng.choice([1, 3])
    elif choice == 6:  # another tag, or an extra field
        lines.insert(at, rng.choice(["x 1 2", "n 8 32 24", "n 16 64 48", "v", "b", "d", "i", "b 1 2 3", "d 1 2",
                                     "n 0 32 24", "n 12 0 24", "n 99 32 24"]))
    text = "\n".join(lines) + "\n"
    if choice == 7:
        text = text.replace("\n", "\r\n")
    encoded = text.encode("utf-8")
    if choice == 8:
        encoded = rng.choice([b"\xef\xbb\xbf" + encoded, text.encode("latin-1", "replace"), encoded + b"\x00"])
    data[:] = encoded


def _mutate_json(data: bytearray, rng: random.Random) -> None:
    """One structural change of a result JSON (see the module docstring)."""
    try:
        document = json.loads(bytes(data))
    except (ValueError, RecursionError):  # an earlier mutation made it unparsable or too deep
        return _flip(data, rng)
    nodes = []

    def walk(node, parent, key):
        nodes.append((parent, key))
        if isinstance(node, dict):
            for k, v in node.items():
                walk(v, node, k)
        elif isinstance(node, list):
            for i, v in enumerate(node[:20]):
                walk(v, node, i)

    walk(document, None, None)
    choice = rng.randrange(6)
    if choice == 5:  # deep nesting somewhere
        depth = rng.choice([40, 900, 5000, 200_000])
        text = json.dumps(document)
        cut = text.find('"parameters": ') + len('"parameters": ')
        data[:] = (text[:cut] + "[" * depth + "]" * depth + ", \"x\": " + text[cut:]).encode()
        return
    parent, key = rng.choice(nodes[1:])
    if choice == 0:
        parent[key] = rng.choice(["text", 1, -1, 0, 1.5, True, None, [], {}, [1, 2], {"value": 1}, "=cmd|x"])
    elif choice == 1 and isinstance(parent, dict):
        del parent[key]
    elif choice == 2:
        parent[key] = float(rng.choice(["nan", "inf", "-inf"]))
    elif choice == 3:
        parent[key] = rng.choice([1e308, -1e308, 2 ** 64, -(2 ** 63), 1e-320, 0])
    else:
        parent[key] = "\x1b]0;pwned\x07\n" + "x" * rng.choice([1, 10000])
    data[:] = json.dumps(document).encode()


MUTATIONS = {"flip": _flip, "overwrite": _overwrite, "truncate": _truncate, "insert": _insert,
             "delete": _delete, "tiff_entry": _mutate_tiff_entry, "fits_card": _mutate_fits_card,
             "descriptor_line": _mutate_descriptor, "json_node": _mutate_json}


def mutate(seed: bytes, ext: str, rng: random.Random) -> tuple[bytes, list[str]]:
    data = bytearray(seed)
    names = []
    for _ in range(rng.choice([1, 1, 1, 2, 3])):
        if not data:
            break
        if ext == ".txt":
            pool = ["descriptor_line"] * 8 + ["flip", "truncate", "insert", "delete"]
        elif ext == ".json":
            pool = ["json_node"] * 10 + ["truncate", "flip"]
            if names and names[-1] != "json_node":
                break  # a byte-level change made it unparsable: a JSON mutation would not apply
        else:
            pool = ["flip", "overwrite", "truncate", "insert", "delete"]
            pool += ["tiff_entry"] * 4 if ext in (".dng", ".tif") else ["fits_card"] * 4 if ext == ".fits" else []
        name = rng.choice(pool)
        MUTATIONS[name](data, rng)
        names.append(name)
    return bytes(data), names


# --- worker ----------------------------------------------------------------------------------


def worker(memory_mb: int) -> None:
    """Read paths from stdin, one per line; answer one JSON line per path on stdout."""
    import resource
    import warnings

    if memory_mb:
        limit = memory_mb * 1024 * 1024
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    import logging

    import numpy as np

    from ptc.core.errors import InputError

    logged: list[str] = []

    class Recorder(logging.Handler):  # a log record with no handler would reach the CLI's stderr
        def emit(self, record):
            logged.append(f"log {record.name}: {record.getMessage()[:120]}")

    logging.getLogger().addHandler(Recorder(logging.WARNING))
    out = sys.stdout
    sys.stdout = sys.stderr  # nothing but verdicts on the pipe
    for line in sys.stdin:
        path = line.rstrip("\n")
        verdict: dict = {}
        logged.clear()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                problems = check_one(path, np)
                verdict = {"outcome": "bug", "type": "InvariantBroken", "text": "; ".join(problems),
                           "where": Path(path).suffix} if problems else {"outcome": "frame"}
            except InputError as err:
                verdict = {"outcome": "input_error", "text": err.reason}
                if "\n" in str(err) or "\r" in str(err):  # the CLI promises one line
                    verdict = {"outcome": "bug", "type": "MultiLineMessage", "text": str(err)[:500],
                               "where": "InputError"}
            except BaseException as err:  # noqa: BLE001 — every other exception is a finding
                tb = traceback.extract_tb(err.__traceback__)
                ours = [f for f in tb if "/ptc/" in f.filename] or tb
                where = f"{Path(ours[-1].filename).name}:{ours[-1].name}" if ours else "?"
                verdict = {"outcome": "bug", "type": type(err).__name__, "text": str(err)[:500], "where": where,
                           "traceback": traceback.format_exc()}
        # ResourceWarning is hidden by Python's default filters (the CLI never shows it): not noise
        noise = {f"{w.category.__name__}: {str(w.message)[:120]}" for w in caught
                 if not issubclass(w.category, ResourceWarning)}
        # handlers on a library's own logger (exifread's, tifffile's NullHandler) keep it quiet
        noise |= {m for m in logged if not logging.getLogger(m[4:].split(":")[0]).handlers}
        if noise:
            verdict["warnings"] = sorted(noise)
        out.write(json.dumps(verdict) + "\n")
        out.flush()


def check_one(path: str, np) -> list[str]:
    """Read one input by its kind; the invariants it broke (empty: fine). InputError passes through."""
    suffix = Path(path).suffix
    if suffix == ".txt":
        return check_descriptor(path)
    if suffix == ".json":
        return check_result(path)
    from ptc.ingest import read_frame

    frame = read_frame(path)
    info, problems = frame.info, []
    if frame.pixels.shape != (info.height, info.width):
        problems.append(f"pixels {frame.pixels.shape} vs info {info.height}×{info.width}")
    if not info.white_level_dn > info.black_map().max():
        problems.append("white level not above black")
    if frame.pixels.ndim != 2 or not np.issubdtype(frame.pixels.dtype, np.number):
        problems.append(f"pixels {frame.pixels.dtype} ndim {frame.pixels.ndim}")
    return problems


def check_descriptor(path: str) -> list[str]:
    """Parse a descriptor and decode its first step; every image must lie inside the descriptor's folder."""
    import math

    from ptc.ingest.emva import read_descriptor, step_frames

    dataset = read_descriptor(path)
    folder = Path(path).resolve().parent
    problems = [f"image {p} outside {folder}" for s in dataset.steps for p in s.paths
                if not Path(os.path.realpath(p)).is_relative_to(folder)]
    problems += [f"step line {s.line}: exposure {s.exposure_s} s or photons {s.photons} not finite"
                 for s in dataset.steps if not (math.isfinite(s.exposure_s) and math.isfinite(s.photons))]
    for _ in step_frames(dataset, dataset.steps[0]):
        pass
    return problems


def check_result(path: str) -> list[str]:
    """A result JSON through the CLI's reader, then every view that reads results."""
    import contextlib
    import random as random_module

    from ptc.cli.compare import read_figures
    from ptc.cli.report import read_result_file
    from ptc.core.errors import InputError
    from ptc.qa.compare import compare_figures
    from ptc.report.budget import budget_report, noise_budget, spec_from_result
    from ptc.report.export import darktable_profile, points_csv, summary_csv
    from ptc.report.html import budget_or_none, render_html

    result = read_result_file(path)
    figures = read_figures(path)
    compare_figures(figures, figures)
    with contextlib.suppress(InputError):  # a result may lack what a budget needs: that is said so
        budget_report(noise_budget(spec_from_result(result, path)))
    points_csv(result)
    summary_csv(result)
    with contextlib.suppress(InputError):
        darktable_profile(result, None, None, None)
    budget_or_none(result)
    images = {}
    if random_module.random() < 0.1:
        from ptc.report.plots import render_plots

        images = render_plots(result, "svg")
    render_html(result, images)
    return []


class Worker:
    """A ``worker`` subprocess with its own input file."""

    def __init__(self, index: int, workdir: Path, memory_mb: int):
        self.index, self.workdir, self.memory_mb = index, workdir, memory_mb
        self.start()

    def start(self) -> None:
        self.proc = subprocess.Popen([sys.executable, __file__, "--worker", "--memory-mb", str(self.memory_mb)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                     text=True, bufsize=1)

    def run(self, data: bytes, ext: str, timeout: float) -> dict:
        path = self.workdir / f"input-{self.index}{ext}"
        path.write_bytes(data)
        try:
            self.proc.stdin.write(f"{path}\n")
            self.proc.stdin.flush()
        except BrokenPipeError:
            return self._died()
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout)
        if not ready:
            self.proc.kill()
            self.proc.wait()
            self.start()
            return {"outcome": "hang", "type": "Timeout", "text": f"no answer within {timeout:g} s", "where": "?"}
        line = self.proc.stdout.readline()
        if not line:
            return self._died()
        return json.loads(line)

    def _died(self) -> dict:
        code = self.proc.wait()
        self.start()
        what = f"signal {-code}" if code < 0 else f"exit {code}"
        return {"outcome": "crash", "type": what.replace(" ", ""), "text": f"worker died: {what}", "where": "C"}

    def stop(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(timeout=10)


def signature(verdict: dict) -> str:
    text = re.sub(r"\d+", "N", verdict.get("text", ""))[:60]
    key = f"{verdict['outcome']}|{verdict.get('type')}|{verdict.get('where')}|{text}"
    return f"{verdict['outcome']}-{verdict.get('type')}-{hashlib.sha1(key.encode()).hexdigest()[:8]}"


def fuzz(args) -> dict:
    findings = Path(args.findings)
    findings.mkdir(parents=True, exist_ok=True)
    workdir = findings / "work"
    workdir.mkdir(exist_ok=True)
    seed_files = seeds()
    for name, (ext, data) in seed_files.items():
        (findings / f"seed-{name}{ext}").write_bytes(data)
    descriptor_images(workdir)
    descriptor_images(findings)  # so that a saved descriptor finding replays from the findings folder
    rng = random.Random(args.seed)
    workers = [Worker(i, workdir, args.memory_mb) for i in range(args.workers)]
    stats = {"command": " ".join([Path(sys.executable).name, *sys.argv]), "started": time.strftime("%Y-%m-%d %H:%M:%S"),
             "seconds": 0.0, "inputs": 0, "outcomes": {}, "per_seed": {}, "mutations": {}, "signatures": {},
             "warnings": {}, "input_error_reasons": {}}
    start = last_write = time.monotonic()
    deadline = start + 60 * args.minutes
    # the seeds themselves first: they must read back as frames
    queue = [(name, ext, data, ["none"]) for name, (ext, data) in seed_files.items()]
    import concurrent.futures as cf

    def one(w: Worker, item):
        name, ext, data, names = item
        return item, w.run(data, ext, args.timeout)

    with cf.ThreadPoolExecutor(len(workers)) as pool:
        while time.monotonic() < deadline and (args.max_inputs == 0 or stats["inputs"] < args.max_inputs):
            batch = []
            for _ in workers:
                if queue:
                    batch.append(queue.pop(0))
                else:
                    name = rng.choice(list(seed_files))
                    ext, data = seed_files[name]
                    batch.append((name, ext, *mutate(data, ext, rng)))
            for (name, ext, data, names), verdict in pool.map(one, workers, batch):
                record(stats, findings, name, ext, data, names, verdict)
            now = time.monotonic()
            if now - last_write > 5:
                stats["seconds"] = round(now - start, 1)
                (findings / "stats.json").write_text(json.dumps(stats, indent=1, sort_keys=True))
                last_write = now
    for w in workers:
        w.stop()
    stats["seconds"] = round(time.monotonic() - start, 1)
    stats["finished"] = time.strftime("%Y-%m-%d %H:%M:%S")
    (findings / "stats.json").write_text(json.dumps(stats, indent=1, sort_keys=True))
    return stats


def record(stats, findings: Path, name, ext, data, names, verdict) -> None:
    outcome = verdict["outcome"]
    stats["inputs"] += 1
    stats["outcomes"][outcome] = stats["outcomes"].get(outcome, 0) + 1
    per_seed = stats["per_seed"].setdefault(name, {})
    per_seed[outcome] = per_seed.get(outcome, 0) + 1
    for m in names:
        stats["mutations"][m] = stats["mutations"].get(m, 0) + 1
    for w in verdict.get("warnings", ()):
        stats["warnings"][w[:90]] = stats["warnings"].get(w[:90], 0) + 1
    if outcome == "input_error":
        reason = re.sub(r"\d+(\.\d+)?", "N", verdict["text"])[:90]
        stats["input_error_reasons"][reason] = stats["input_error_reasons"].get(reason, 0) + 1
    if outcome in ("frame", "input_error"):
        if not verdict.get("warnings"):
            return
        # the input was handled, but Python warnings would reach the CLI's stderr: record a sample
        verdict = {"outcome": "warned", "type": verdict["warnings"][0].split(":")[0],
                   "text": verdict["warnings"][0], "where": outcome, "warnings": verdict["warnings"]}
        outcome = "warned"
    sig = signature(verdict)
    entry = stats["signatures"].setdefault(sig, {"count": 0, "outcome": outcome, "type": verdict.get("type"),
                                                 "where": verdict.get("where"), "text": verdict.get("text", "")[:200],
                                                 "seed": name, "files": []})
    entry["count"] += 1
    if len(entry["files"]) < 3:
        stem = f"{sig}-{len(entry['files'])}"
        (findings / f"{stem}{ext}").write_bytes(data)
        (findings / f"{stem}.txt").write_text(
            f"seed: {name}\nmutations: {', '.join(names)}\n{json.dumps(verdict, indent=1)}\n"
            f"{verdict.get('traceback', '')}")
        entry["files"].append(f"{stem}{ext}")


def replay(path: str) -> None:
    import numpy as np

    print(check_one(path, np) or "no invariant broken")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--timeout", type=float, default=20.0, help="seconds per input before it is a hang")
    parser.add_argument("--memory-mb", type=int, default=3072, help="address-space limit per worker (0: none)")
    parser.add_argument("--findings", default="/tmp/ptc-fuzz-findings")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-inputs", type=int, default=0, help="stop after this many inputs (0: no limit)")
    parser.add_argument("--replay", help="read one file in this process (traceback on failure)")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        return worker(args.memory_mb)
    if args.replay:
        return replay(args.replay)
    stats = fuzz(args)
    print(json.dumps({k: stats[k] for k in ("inputs", "seconds", "outcomes")}, indent=1))
    for sig, entry in sorted(stats["signatures"].items()):
        print(f"{sig}: {entry['count']} × {entry['type']} at {entry['where']}: {entry['text'][:100]}")


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    main()
