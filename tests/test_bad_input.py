"""Bad input, end to end: every case gives one line ``ptc: error: <file>: <reason>``, the right exit
code, and no output file. Reader-level cases call ``ptc fit`` in-process (CliRunner); a few run the
CLI in a real subprocess so that file-descriptor-level stderr (LibRaw's C messages) is real.
The cases and messages are tabulated in docs/robustness.md.
"""

from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from astropy.io import fits
from click.testing import CliRunner
from shared import SHARED_DATA as SHARED

from ptc.cli import main
from ptc.core.errors import InputError
from ptc.ingest import read_frame, read_info
from ptc.simulate import dng_bytes, load_profile, simulate_burst, write_dng
from ptc.simulate.profiles import resized

STUBS = sorted((SHARED / "exiftool-stubs").glob("*"))
CLI = [sys.executable, "-c", "from ptc.cli import main; main()"]


# --- helpers ---------------------------------------------------------------------------------

def _frames(n=3, width=128, height=96, seed=0, **changes):
    profile = resized(load_profile("phone-base"), width, height)
    if changes:
        profile = type(profile)(**{**profile.__dict__, **changes})
    return list(simulate_burst(profile, "ramp", n_frames=n, seed=seed)[0])


def _burst(folder: Path, n=3, prefix="f", **kw) -> list[Path]:
    paths = []
    for i, frame in enumerate(_frames(n, **kw)):
        path = folder / f"{prefix}{i:02d}.dng"
        write_dng(path, frame.pixels, frame.info)
        paths.append(path)
    return paths


def _dng(folder: Path, name="good.dng") -> tuple[Path, bytes]:
    """A valid 64×48 DNG (and its bytes)."""
    frame = _frames(1, 64, 48)[0]
    data = dng_bytes(frame.pixels, frame.info)
    path = folder / name
    path.write_bytes(data)
    return path, data


def _entry(data: bytes, tag: int) -> int:
    """Byte offset of ``tag``'s IFD-0 entry in a little-endian TIFF."""
    (ifd,) = struct.unpack_from("<I", data, 4)
    (count,) = struct.unpack_from("<H", data, ifd)
    for entry in range(ifd + 2, ifd + 2 + 12 * count, 12):
        if struct.unpack_from("<H", data, entry)[0] == tag:
            return entry
    raise KeyError(tag)


def _patched(data: bytes, tag: int, value: int, fmt: str = "<I") -> bytes:
    """``data`` with the inline value of IFD-0 entry ``tag`` replaced."""
    out = bytearray(data)
    struct.pack_into(fmt, out, _entry(data, tag) + 8, value)
    return bytes(out)


def _black_patched(data: bytes, value: int) -> bytes:
    """``data`` with every BlackLevel (4 LONGs, stored out of line) set to ``value``."""
    out = bytearray(data)
    (offset,) = struct.unpack_from("<I", data, _entry(data, 50714) + 8)
    struct.pack_into("<4I", out, offset, *(value,) * 4)
    return bytes(out)


def _fits(path: Path, data: np.ndarray, primary_empty=False, **header) -> Path:
    hdu = fits.ImageHDU(data) if primary_empty else fits.PrimaryHDU(data)
    for key, value in header.items():
        hdu.header[key.replace("_", "-")] = value
    hdus = fits.HDUList([fits.PrimaryHDU(), hdu] if primary_empty else [hdu])
    hdus.writeto(path)
    return path


def _fit(args, out: Path, code=2, *, expect=(), subprocess_run=False, extra=()):
    """Run ``ptc fit ARGS -o OUT``; assert exit ``code``, one stderr line holding every ``expect``, no OUT."""
    argv = ["fit", *map(str, args), "-o", str(out), *extra]
    if subprocess_run:
        proc = subprocess.run(CLI + argv, capture_output=True, text=True, timeout=20)
        returncode, stderr, stdout = proc.returncode, proc.stderr, proc.stdout
    else:
        result = CliRunner().invoke(main, argv, catch_exceptions=False)
        returncode, stderr, stdout = result.exit_code, result.stderr, result.stdout
    assert returncode == code, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ptc: error: "), stderr
    for text in expect:
        assert text in lines[0], lines[0]
    assert "Traceback" not in stderr and stdout == ""
    assert not out.exists() and not list(out.parent.glob(f".{out.name}.*.tmp"))
    return lines[0]


# --- truncated, empty, not-a-raw -------------------------------------------------------------

def test_truncated_dng_at_several_points(tmp_path):
    good, data = _dng(tmp_path)
    other = _burst(tmp_path, n=1, width=64, height=48, seed=5)[0]
    for cut in (4, 64, 300, 600, 2000, len(data) // 2, len(data) - 700):
        path = tmp_path / f"cut{cut}.dng"
        path.write_bytes(data[:cut])
        line = _fit([other, path], tmp_path / "out.json", expect=(f"{path}:",))
        assert "truncated" in line or "LibRaw" in line


@pytest.mark.slow
def test_truncated_dng_in_a_real_process_is_one_line(tmp_path):
    _, data = _dng(tmp_path)
    path = tmp_path / "cut.dng"
    path.write_bytes(data[:len(data) // 2])
    other = _burst(tmp_path, n=1, width=64, height=48, seed=5)[0]
    _fit([other, path], tmp_path / "out.json", expect=(f"{path}: truncated",), subprocess_run=True)


@pytest.mark.parametrize("name, content, reason", [
    ("empty.dng", b"", "empty file (0 bytes)"),
    ("notes.dng", b"exposure 1/100, ISO 100\n", "is a text file"),
    ("photo.dng", b"\xff\xd8\xff\xe0\x00\x10JFIF\x00" + bytes(64), "JPEG is lossy"),
], ids=["zero-byte", "text-as-dng", "jpeg-as-dng"])
def test_empty_text_and_jpeg_named_dng(tmp_path, name, content, reason):
    path = tmp_path / name
    path.write_bytes(content)
    good = _burst(tmp_path, n=1)[0]
    _fit([good, path], tmp_path / "out.json", expect=(f"{path}: {reason}",))


def test_rgb_png_and_rgb_tiff_passed_as_raw(tmp_path):
    import OpenImageIO as oiio
    import tifffile

    rgb = np.zeros((48, 64, 3), dtype=np.uint16)
    png = tmp_path / "rgb.png"
    out = oiio.ImageOutput.create(str(png))
    out.open(str(png), oiio.ImageSpec(64, 48, 3, "uint16"))
    out.write_image(rgb)
    out.close()
    (tmp_path / "rgb_png.dng").write_bytes(png.read_bytes())
    tifffile.imwrite(tmp_path / "rgb.tif", rgb, photometric="rgb")
    (tmp_path / "rgb_tiff.dng").write_bytes((tmp_path / "rgb.tif").read_bytes())
    good = _burst(tmp_path, n=1)[0]
    for path, reason in [(png, "3 channels"), (tmp_path / "rgb_png.dng", "3 channels"),
                         (tmp_path / "rgb.tif", "3 channels"), (tmp_path / "rgb_tiff.dng", "not a raw format")]:
        _fit([good, path], tmp_path / "out.json", expect=(f"{path}:", reason))


# --- DNGs with absurd tags (bytes of a valid DNG patched) ------------------------------------

ABSURD = [
    ("white-0", lambda d: _patched(d, 50717, 0), "WhiteLevel 0 DN is not a positive level"),
    ("white-below-black", lambda d: _patched(d, 50717, 100), "is not below the WhiteLevel 100 DN"),
    ("white-equals-black", lambda d: _patched(d, 50717, 258), "is not below the WhiteLevel 258 DN"),
    ("white-beyond-bits", lambda d: _patched(d, 50717, 0xFFFFFFFF), "exceeds what 16-bit samples hold"),
    ("black-above-white", lambda d: _black_patched(d, 5000), "BlackLevel 5000 DN is not below the WhiteLevel 4095"),
    ("black-huge", lambda d: _black_patched(d, 0xFFFFFFFF), "BlackLevel 4294967295 DN is not below"),
    ("width-0", lambda d: _patched(d, 256, 0), "raw image size is 0×48 px"),
    ("height-0", lambda d: _patched(d, 257, 0), "raw image size is 64×0 px"),
    ("width-huge", lambda d: _patched(d, 256, 65535), "65535×48 px of 16 bits need"),
    ("bits-0", lambda d: _patched(d, 258, 0, "<H"), "BitsPerSample 0 is not a raw sample depth"),
    ("bits-32", lambda d: _patched(d, 258, 32, "<H"), "BitsPerSample 32 is not a raw sample depth"),
    ("bits-8", lambda d: _patched(d, 258, 8, "<H"), "WhiteLevel 4095 DN exceeds what 8-bit samples hold"),
    ("strip-bytes-huge", lambda d: _patched(d, 279, 0xFFFFFFFF), "runs past the end of the"),
    ("strip-bytes-short", lambda d: _patched(d, 279, 10), "StripByteCounts total 10 bytes"),
    ("cfa-colour-9", lambda d: _patched(d, 33422, 0x09090909), "CFAPattern [9, 9, 9, 9]"),
]


@pytest.mark.parametrize("name, patch, reason", ABSURD, ids=[a[0] for a in ABSURD])
def test_dng_with_absurd_tags(tmp_path, name, patch, reason):
    _, data = _dng(tmp_path)
    path = tmp_path / f"{name}.dng"
    path.write_bytes(patch(data))
    with pytest.raises(InputError) as caught:
        read_frame(path)
    assert caught.value.path == str(path) and reason in caught.value.reason


def test_absurd_dng_through_the_cli(tmp_path):
    _, data = _dng(tmp_path)
    path = tmp_path / "white0.dng"
    path.write_bytes(_patched(data, 50717, 0))
    good = _burst(tmp_path, n=1, width=64, height=48)[0]
    _fit([good, path], tmp_path / "out.json", expect=(f"{path}: DNG WhiteLevel 0 DN",))


# --- real files LibRaw cannot use ------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.shared_data
def test_gopro_gpr_in_a_real_process(tmp_path):
    path = SHARED / "single-raws" / "imagemeta_Hero8.GPR"
    good = _burst(tmp_path, n=1)[0]
    _fit([good, path], tmp_path / "out.json", expect=(f"{path}: ", "LibRaw"), subprocess_run=True)


@pytest.mark.shared_data
def test_every_exiftool_stub_fails_clearly_or_reads(tmp_path):
    good = _burst(tmp_path, n=1)[0]
    for stub in STUBS:
        try:
            frame = read_frame(stub)
        except InputError as err:
            assert err.path == str(stub) and err.reason and "\n" not in err.reason
            _fit([good, stub], tmp_path / "out.json", expect=(f"{stub}: ",))
        else:  # a stub that decodes is a frame like any other; with another camera's frame: mixed settings
            assert frame.pixels.shape == (frame.info.height, frame.info.width)
            _fit([good, stub], tmp_path / "out.json", expect=("mixed settings",))


# --- FITS ------------------------------------------------------------------------------------

def test_float_fits_with_nans_is_fine_and_nans_are_counted(tmp_path):
    paths, total = [], 0
    for i, frame in enumerate(_frames(3)):
        data = frame.pixels.astype(np.float32)
        data[i, :5] = np.nan
        data[10 + i, 3] = np.inf
        total += 6
        paths.append(_fits(tmp_path / f"nan{i}.fits", data, BAYERPAT=frame.info.cfa_pattern, BLKLEVEL=256,
                           DATAMAX=4095.0, EXPTIME=0.01))
    result = CliRunner().invoke(main, ["fit", *map(str, paths), "--json"], catch_exceptions=False)
    assert result.exit_code == 0, result.stderr
    assert json.loads(result.stdout)["inputs"]["nonfinite_values"] == total


@pytest.mark.parametrize("name, make, reason", [
    ("bitpix-64-absurd", lambda p: _fits(p, np.full((48, 64), 1e300), DATAMAX=-5.0), "white level -5 DN"),
    ("bitpix-12", lambda p: _bytes_replaced(_fits(p, np.zeros((48, 64), np.int16)), b"BITPIX  =                   16",
                                            b"BITPIX  =                   12"), "BITPIX = 12 is not a FITS data type"),
    ("naxis-huge", lambda p: _bytes_replaced(_fits(p, np.zeros((48, 64), np.int16)), b"NAXIS   =                    2",
                                             b"NAXIS   =  9223372036854775808"), "NAXIS = 9223372036854775808"),
    ("naxis1-huge", lambda p: _bytes_replaced(_fits(p, np.zeros((48, 64), np.int16)), b"NAXIS1  =                   64",
                                              b"NAXIS1  =           9999999999"), "truncated FITS"),
    ("cube", lambda p: _fits(p, np.zeros((3, 48, 64), np.uint16)), "3 axes"),
    ("empty-primary", lambda p: _fits(p, None), "holds no image data"),
    ("truncated", lambda p: _truncated(_fits(p, np.zeros((48, 64), np.uint16)), 4000), "truncated FITS"),
    ("bzero-huge", lambda p: _fits(p, np.zeros((48, 64), np.int16), BZERO=1e300), "BZERO"),
], ids=lambda v: v if isinstance(v, str) else "")
def test_bad_fits(tmp_path, name, make, reason):
    path = make(tmp_path / f"{name}.fits")
    with pytest.raises(InputError) as caught:
        read_frame(path)
    assert caught.value.path == str(path) and reason in caught.value.reason, caught.value.reason


def _bytes_replaced(path: Path, old: bytes, new: bytes) -> Path:
    data = path.read_bytes()
    assert old in data
    path.write_bytes(data.replace(old, new, 1))
    return path


def _truncated(path: Path, size: int) -> Path:
    path.write_bytes(path.read_bytes()[:size])
    return path


def test_fits_without_exptime_is_fine_exposure_unknown(tmp_path):
    paths = [_fits(tmp_path / f"noexp{i}.fits", f.pixels, BAYERPAT=f.info.cfa_pattern, BLKLEVEL=256, DATAMAX=4095)
             for i, f in enumerate(_frames(3))]
    assert read_info(paths[0]).exposure_s is None
    result = CliRunner().invoke(main, ["fit", *map(str, paths), "--json"], catch_exceptions=False)
    assert result.exit_code == 0 and json.loads(result.stdout)["inputs"]["exposure_s"] is None


def test_bad_fits_through_the_cli(tmp_path):
    cube = _fits(tmp_path / "cube.fits", np.zeros((3, 48, 64), np.uint16))
    good = _fits(tmp_path / "good.fits", np.zeros((48, 64), np.uint16))
    _fit([good, cube], tmp_path / "out.json", expect=(f"{cube}: FITS image has 3 axes",))


# --- sets of frames --------------------------------------------------------------------------

@pytest.mark.slow
def test_two_cameras_are_refused_naming_both_groups(tmp_path):
    a = _burst(tmp_path, n=2, prefix="a")
    b = _burst(tmp_path, n=2, prefix="b", camera_model="Other Cam")
    line = _fit([*a, *b], tmp_path / "out.json", subprocess_run=True, expect=("mixed settings",))
    cameras = {read_info(a[0]).camera, read_info(b[0]).camera}
    assert len(cameras) == 2 and all(c in line for c in cameras) and "a00.dng" in line and "b00.dng" in line


def test_frames_of_different_sizes(tmp_path):
    a = _burst(tmp_path, n=2, prefix="a")
    b = _burst(tmp_path, n=1, prefix="small", width=64, height=48)
    _fit([*a, *b], tmp_path / "out.json", expect=("mixed settings", "128×96", "64×48"))


def test_one_frame_and_the_same_file_twice(tmp_path):
    a = _burst(tmp_path, n=1)
    _fit(a, tmp_path / "out.json", expect=(f"{a[0]}: only 1 frame",))
    os.symlink(a[0], tmp_path / "alias.dng")
    _fit([a[0], tmp_path / "alias.dng"], tmp_path / "out.json", expect=("alias.dng: given twice",))


def test_directory_missing_path_fifo_and_unreadable_file(tmp_path):
    good = _burst(tmp_path, n=1)[0]
    folder = tmp_path / "folder"
    folder.mkdir()
    # a folder is expanded to its frames (issue 13): an empty one holds none
    _fit([good, folder], tmp_path / "out.json", expect=(f"{folder}: folder holds no frame files",))
    _fit([good, tmp_path / "nope.dng"], tmp_path / "out.json", expect=("nope.dng: no such file",))
    # /proc/self/mem is a regular file that fails to read at offset 0 (EIO), even for root
    _fit([good, "/proc/self/mem"], tmp_path / "out.json", expect=("/proc/self/mem: cannot read (Input/output error)",))


def test_fifo_is_refused_by_the_reader_without_opening_it(tmp_path):
    fifo = tmp_path / "pipe.dng"
    os.mkfifo(fifo)  # opening it would block until a writer appears
    for read in (read_info, read_frame):
        with pytest.raises(InputError, match="is not a regular file"):
            read(fifo)


@pytest.mark.slow
def test_fifo_in_a_burst_is_refused_without_opening_it(tmp_path):
    import threading

    good = _burst(tmp_path, n=1)[0]
    fifo = tmp_path / "pipe.dng"
    os.mkfifo(fifo)

    def unblock():  # if ptc opens the FIFO, give it EOF instead of a hang
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline:
            try:
                os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
                return
            except OSError:
                time.sleep(0.02)

    threading.Thread(target=unblock, daemon=True).start()
    _fit([good, fifo], tmp_path / "out.json", expect=(f"{fifo}: is not a regular file",), subprocess_run=True)


# --- output ----------------------------------------------------------------------------------

def test_output_under_a_non_directory_fails_for_root_too(tmp_path):
    paths = _burst(tmp_path)
    blocker = tmp_path / "file.txt"
    blocker.write_text("not a folder\n")
    out = blocker / "out.json"
    line = _fit(paths, out, expect=(f"{out}: cannot write here: Not a directory",))
    assert blocker.read_text() == "not a folder\n" and line


def test_existing_output_is_not_overwritten_without_force(tmp_path):
    paths = _burst(tmp_path)
    out = tmp_path / "out.json"
    out.write_text("precious\n")
    result = CliRunner().invoke(main, ["fit", *map(str, paths), "-o", str(out)], catch_exceptions=False)
    assert result.exit_code == 2 and result.stderr.strip() == f"ptc: error: {out}: already exists (use --force to overwrite)"
    assert out.read_text() == "precious\n"


# --- Ctrl-C ----------------------------------------------------------------------------------

# A ptc whose every frame read is slowed down (0.2 s a frame), so that SIGINT surely lands mid-run however
# fast the machine is, and leaves a mark (a file in $PTC_TEST_MARKS) as each read begins. With
# ``--decoder libraw`` every frame goes through ``read_frame``; by default the fast paths and the
# prefetch read them, and each of their reads first asks ``decoders.regular_file``.
SLOW_CLI = [sys.executable, "-c", """
import os, time, itertools, ptc.ingest.burst as b, ptc.ingest.decoders as d
marks, count = os.environ["PTC_TEST_MARKS"], itertools.count()
def slowed(function):
    def slow(*args, **kwargs):
        open(os.path.join(marks, str(next(count))), "w").close()
        time.sleep(0.2)
        return function(*args, **kwargs)
    return slow
b.read_frame, d.regular_file = slowed(b.read_frame), slowed(d.regular_file)
from ptc.cli import main; main()
"""]


def _default_sigint() -> None:
    """In the child: SIGINT back to its default, so Python turns it into KeyboardInterrupt. A test run
    started in the background by a non-interactive shell has SIGINT ignored, and children inherit that
    (and rightly ignore Ctrl-C then)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.slow
@pytest.mark.parametrize("decoder", ["libraw", "auto"])
def test_ctrl_c_while_reading_exits_130_one_line_no_output(tmp_path, decoder):
    run, marks = tmp_path / "run", tmp_path / "marks"
    run.mkdir(), marks.mkdir()
    paths = _burst(run, n=16, width=512, height=384)
    out = run / "out.json"
    proc = subprocess.Popen(SLOW_CLI + ["fit", *map(str, paths), "-o", str(out), "--decoder", decoder],
                            preexec_fn=_default_sigint, env={**os.environ, "PTC_TEST_MARKS": str(marks)},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 30
    while len(os.listdir(marks)) < 4 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.005)  # well into the burst once four reads began (the readers are running)
    assert len(os.listdir(marks)) >= 4 and proc.poll() is None, "ptc never got into the burst"
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 130, stderr
    assert stderr.strip().splitlines() == ["ptc: error: interrupted"] and stdout == ""
    assert sorted(os.listdir(run)) == sorted(p.name for p in paths), "an output or a partial file was left"


# --- changes needed outside the readers (the lead's) -----------------------------------------

def test_black_frame_inside_a_burst_is_refused_naming_it(tmp_path):
    paths = _burst(tmp_path, n=4)
    frame = _frames(1)[0]
    black = tmp_path / "lens_cap.dng"
    write_dng(black, np.full_like(frame.pixels, 256), frame.info)
    _fit([*paths, black], tmp_path / "out.json", expect=(f"{black}:", "illumination"))


def test_skip_bad_drops_a_truncated_frame_and_records_it(tmp_path):
    paths = _burst(tmp_path, n=4)
    cut = tmp_path / "cut.dng"
    cut.write_bytes(paths[0].read_bytes()[:3000])
    result = CliRunner().invoke(main, ["fit", *map(str, paths), str(cut), "--skip-bad", "--json"],
                                catch_exceptions=False)
    assert result.exit_code == 0, result.stderr
    data = json.loads(result.stdout)
    assert data["inputs"]["n_frames"] == 4
    assert [s["file"] for s in data["inputs"]["skipped"]] == [str(cut)] and "truncated" in data["inputs"]["skipped"][0]["reason"]
    assert result.stderr.strip().splitlines() == [f"ptc: warning: {cut}: {data['inputs']['skipped'][0]['reason']} (skipped)"]


def test_unusable_output_is_reported_before_any_frame_is_read(tmp_path):
    paths = _burst(tmp_path, n=2)
    out = tmp_path / "out.json"
    out.write_text("precious\n")
    missing = tmp_path / "missing.dng"
    result = CliRunner().invoke(main, ["fit", *map(str, paths), str(missing), "-o", str(out)], catch_exceptions=False)
    assert result.exit_code == 2 and f"{out}: already exists" in result.stderr


def test_ctrl_c_during_start_up_is_one_line_too(tmp_path):
    """The console script guards the (slow) imports: an early Ctrl-C is exit 130 with one line, no traceback.
    (``fit --help``: ``ptc --help`` alone imports nothing heavy any more and may finish first.)"""
    # the child says when the interpreter is up and the console script imported, so that on a loaded
    # machine the signal cannot arrive before the console script's guard (an interpreter still starting,
    # or importing the few lines of ptc.entry, is not ptc's start-up)
    child = "import sys; from ptc.entry import run; sys.stderr.write('started\\n'); sys.stderr.flush(); run()"
    proc = subprocess.Popen([sys.executable, "-c", child, "fit", "--help"], preexec_fn=_default_sigint,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stderr.readline() == "started\n"
    time.sleep(0.05)  # well inside the imports of numpy/scipy/astropy/matplotlib/rawpy
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=30)
    if proc.returncode == 0:
        pytest.skip("start-up finished before the signal arrived (a very fast machine)")
    assert proc.returncode == 130 and stderr.strip().splitlines() == ["ptc: error: interrupted"]
