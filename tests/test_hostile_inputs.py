"""Hostile inputs and careless hands (issue 13): what ptc reads, and the first hour of a new user.

EMVA descriptors confined to their folder and validated whole before decoding (numbers, duplicates,
bit depth; UTF-8/Latin-1, BOM, CRLF, long headers, exposure 0); control characters escaped in every
human-facing output; duplicate frames by inode and by content; a lone FIFO; decompression bombs and
the memory estimate; tiny frames; folders and quoted globs for every file argument.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest
from astropy.io import fits
from bursts import write_burst as _burst
from click.testing import CliRunner

from ptc.cli import main
from ptc.core.errors import InputError
from ptc.core.printable import printable
from ptc.ingest import Overrides, read_frame, read_info
from ptc.ingest.emva import is_emva_descriptor, read_descriptor, step_frames
from ptc.simulate import load_profile, simulate_burst, write_dng
from ptc.simulate.profiles import resized

CLI = [sys.executable, "-c", "from ptc.cli import main; main()"]


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def _one_error_line(run, code=2) -> str:
    assert run.exit_code == code, (run.exit_code, run.output)
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ptc: error: "), run.stderr
    return lines[0]




def _write_png(path: Path, pixels: np.ndarray) -> None:
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(pixels.shape[1], pixels.shape[0], 1, oiio.UINT16))
    out.write_image(pixels.astype(np.uint16)[:, :, None])
    out.close()


def _series(folder: Path, first_exposure="1000000", header="", levels=(0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8, 0.95, 1.1),
            eol="\n", encoding="utf-8") -> Path:
    """A simulated EMVA set on disk (12-bit mono 32×32, 2 frames per step, a dark step last)."""
    folder.mkdir(parents=True, exist_ok=True)
    profile = replace(load_profile("astro-cooled"), width=32, height=32, bits=12, white_level_dn=4095,
                      black_level_dn=((64,),), gain_e_per_dn=2.0, full_well_e=20000.0, hot_pixel_fraction=0.0)
    lines, start = ([header] if header else []) + ["n 12 32 32"], 0
    for index, level in enumerate((*levels, None)):
        scene = {"scene": "flat", "level": level} if level else {"scene": "dark"}
        burst, truth = simulate_burst(profile, n_frames=start + 2, seed=3, **scene)
        exposure = first_exposure if index == 0 else "1000000"
        lines.append(f"b {exposure} {level * truth.saturation_capacity_e}" if level else "d 1000000")
        for i in (start, start + 1):
            _write_png(folder / f"f{i}.png", burst[i].pixels)
            lines.append(f"i f{i}.png")
        start += 2
    path = folder / "EMVA1288_Data.txt"
    path.write_bytes((eol.join(lines) + eol).encode(encoding))
    return path


def _small_descriptor(folder: Path, body: str) -> Path:
    (folder / "img").mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(1)
    for name in ("a", "b", "c", "d"):
        _write_png(folder / "img" / f"{name}.png", rng.integers(50, 200, (6, 8)))
    path = folder / "EMVA1288_Data.txt"
    path.write_text(body)
    return path


# --- 3. descriptor image lines stay inside the descriptor's folder --------------------------------

@pytest.mark.parametrize("line", ["../outside/secret.png", "img/../../outside/secret.png", "..\\outside\\secret.png",
                                  "img\\..\\..\\outside\\secret.png", "ABSOLUTE", "img/link.png",
                                  "../outside/absent.png", "/etc/passwd", "C:\\Windows\\secret.png"])
def test_descriptor_images_outside_its_folder_are_refused_naming_the_line(tmp_path, line):
    outside = tmp_path / "outside"
    outside.mkdir()
    _write_png(outside / "secret.png", np.full((6, 8), 9, np.uint16))
    folder = tmp_path / "set"
    line = line.replace("ABSOLUTE", str(outside / "secret.png"))
    path = _small_descriptor(folder, f"n 12 8 6\nb 1000 10\ni img/a.png\ni {line}\nd 1000\ni img/c.png\ni img/d.png\n")
    (folder / "img" / "link.png").symlink_to(outside / "secret.png")
    with pytest.raises(InputError, match="line 4: image .* (outside the descriptor's folder|absolute path)") as err:
        read_descriptor(path)
    assert "not found" not in str(err.value)  # whether a path outside exists is never told


def test_descriptor_inside_paths_still_work(tmp_path):
    path = _small_descriptor(tmp_path, "n 12 8 6\nb 1000 10\ni img/./a.png\ni img\\b.png\nd 1000\ni img/c.png\n"
                                       "i ./img/d.png\n")
    data = read_descriptor(path)
    assert len(data.steps[0].paths) == 2


# --- 5. duplicates: by inode and by content (bursts and descriptors) -----------------------------

def test_a_hard_link_in_a_burst_is_given_twice(tmp_path):
    burst = _burst(tmp_path)
    link = tmp_path / "again.dng"
    os.link(burst[0], link)
    line = _one_error_line(_run("fit", *burst, link, "-q"))
    assert "given twice" in line


def test_byte_identical_copies_in_a_burst_are_refused(tmp_path):
    burst = _burst(tmp_path, n=4)
    copies = []
    for path in burst:
        copy = tmp_path / "copies" / path.name
        copy.parent.mkdir(exist_ok=True)
        copy.write_bytes(path.read_bytes())
        copies.append(copy)
    line = _one_error_line(_run("fit", *burst, *copies, "-q"))
    assert "has the same pixels as" in line
    run = _run("fit", *burst, *copies, "-q", "--skip-bad", "--json")
    assert run.exit_code == 0, run.stderr
    result = json.loads(run.stdout)
    assert result["inputs"]["n_frames"] == 4 and len(result["inputs"]["skipped"]) == 4


def test_a_descriptor_step_listing_one_image_twice_is_refused_before_decoding(tmp_path):
    path = _small_descriptor(tmp_path, "n 12 8 6\nb 1000 10\ni img/a.png\ni img\\a.png\nd 1000\ni img/c.png\n"
                                       "i img/d.png\n")
    with pytest.raises(InputError, match="line 4: image .* is the file of line 3"):
        read_descriptor(path)
    os.link(tmp_path / "img" / "a.png", tmp_path / "img" / "hard.png")
    path.write_text("n 12 8 6\nb 1000 10\ni img/a.png\ni img/hard.png\nd 1000\ni img/c.png\ni img/d.png\n")
    with pytest.raises(InputError, match="is the file of line 3"):
        read_descriptor(path)


def test_a_descriptor_step_with_a_copy_under_another_name_is_refused(tmp_path):
    path = _small_descriptor(tmp_path, "n 12 8 6\nb 1000 10\ni img/a.png\ni img/copy.png\nd 1000\ni img/c.png\n"
                                       "i img/d.png\n")
    (tmp_path / "img" / "copy.png").write_bytes((tmp_path / "img" / "a.png").read_bytes())
    data = read_descriptor(path)
    with pytest.raises(InputError, match="has the same pixels as"):
        list(step_frames(data, data.steps[0]))


def test_an_image_reused_in_another_descriptor_step_is_refused_naming_both_lines(tmp_path):
    """The same file (by name or a hard link) in two steps is refused before decoding; a byte-identical
    copy in another step when decoded, by the CLI as one line naming both descriptor lines."""
    path = _small_descriptor(tmp_path, "n 12 8 6\nb 1000 10\ni img/a.png\ni img/b.png\nd 1000\ni img/c.png\n"
                                       "i img/a.png\n")
    with pytest.raises(InputError, match="line 7: image .* is the file of line 3"):
        read_descriptor(path)
    os.link(tmp_path / "img" / "b.png", tmp_path / "img" / "hard.png")
    path.write_text("n 12 8 6\nb 1000 10\ni img/a.png\ni img/b.png\nd 1000\ni img/c.png\ni img/hard.png\n")
    with pytest.raises(InputError, match="line 7: image .* is the file of line 4"):
        read_descriptor(path)
    (tmp_path / "img" / "copy.png").write_bytes((tmp_path / "img" / "a.png").read_bytes())
    path.write_text("n 12 8 6\nb 1000 10\ni img/a.png\ni img/b.png\nd 1000\ni img/c.png\ni img/copy.png\n")
    line = _one_error_line(_run("fit", path, "-q"))
    assert "has the same pixels as the image" in line and "a.png" in line and "copy.png" in line
    assert {"line 3", "line 7"} <= set(re.findall(r"line \d+", line))  # both, in the order the steps are read


# --- 13. descriptor numbers validated whole, before decoding -------------------------------------

@pytest.mark.parametrize("step, message", [
    ("b inf inf", "must be finite"), ("b 1e308 1e308", "outside 0"), ("b nan 10", "must be finite"),
    ("b 1000 -5", "photons -5"), ("b -1 10", "exposure -1"), ("d inf", "must be finite"),
    ("b 1000 1e300", "photons 1e\\+300"),
])
def test_absurd_descriptor_numbers_are_refused(tmp_path, step, message):
    path = _small_descriptor(tmp_path, f"n 12 8 6\n{step}\ni img/a.png\ni img/b.png\nd 1000\ni img/c.png\n"
                                       "i img/d.png\n")
    with pytest.raises(InputError, match=f"line 2: .*{message}"):
        read_descriptor(path)


def test_a_step_with_one_image_is_refused_before_any_image_is_decoded(tmp_path, monkeypatch):
    import ptc.ingest.emva as emva

    lines = ["n 12 8 6"] + [f"b {1000 * (i + 1)} {10 * (i + 1)}\ni img/a.png\ni img/b.png" for i in range(300)]
    lines += ["d 1000", "i img/c.png"]
    path = _small_descriptor(tmp_path, "\n".join(lines) + "\n")
    monkeypatch.setattr(emva, "read_frame", lambda *a, **k: pytest.fail("an image was decoded"))
    with pytest.raises(InputError, match="dark step with 1 image"):
        read_descriptor(path)


def test_n_bits_below_the_data_is_refused(tmp_path):
    path = _small_descriptor(tmp_path, "n 6 8 6\nb 1000 10\ni img/a.png\ni img/b.png\nd 1000\ni img/c.png\n"
                                       "i img/d.png\n")
    data = read_descriptor(path)
    with pytest.raises(InputError, match="above what the descriptor's 6 bits hold"):
        list(step_frames(data, data.steps[0]))


# --- issue 12 items in ptc/ingest/emva.py: encodings, long headers, exposure 0 -------------------

@pytest.mark.parametrize("variant", ["utf8", "bom", "crlf", "latin1", "long-header"])
def test_descriptors_as_found_in_the_wild_are_read(tmp_path, variant):
    header = {"utf8": "# Jürgen Müller, exposures in µs", "bom": "\ufeff# set", "crlf": "# set",
              "latin1": "# Jürgen Müller, µs", "long-header": "\n".join(f"# comment line {i} " + "ä" * 40
                                                                        for i in range(200))}[variant]
    path = _series(tmp_path, header=header, eol="\r\n" if variant == "crlf" else "\n",
                   encoding="latin-1" if variant == "latin1" else "utf-8")
    assert len(path.read_bytes()) > 4096 or variant != "long-header"
    assert is_emva_descriptor(path)
    run = _run("fit", path, "--json")
    assert run.exit_code == 0, run.stderr
    assert json.loads(run.stdout)["summary"]["gain_e_per_dn"]["value"] == pytest.approx(2.0, rel=0.1)


def test_a_zero_exposure_step_is_accepted(tmp_path):
    path = _series(tmp_path, first_exposure="0")
    data = read_descriptor(path)
    assert data.steps[0].exposure == 0.0 and data.exposure_unit == "ns"
    run = _run("fit", path, "--json")
    assert run.exit_code == 0, run.stderr


# --- 7. a single FIFO as the only argument --------------------------------------------------------

@pytest.mark.parametrize("command", [["fit"], ["info"], ["darkframe", "-o", "OUT"], ["calibrate", "--dark", "DARK", "-o", "OUTDIR"]])
def test_a_single_fifo_argument_does_not_hang(tmp_path, command):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    dark = tmp_path / "dark.fits"
    fits.PrimaryHDU(np.zeros((8, 8), np.float32)).writeto(dark)
    args = [str(tmp_path / "o.fits") if a == "OUT" else str(dark) if a == "DARK" else str(tmp_path / "cal")
            if a == "OUTDIR" else a for a in command]
    proc = subprocess.run(CLI + args[:1] + [str(fifo)] + args[1:], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines() == [f"ptc: error: {fifo}: is not a regular file (a FIFO), expected a "
                                                f"{ {'fit': 'frame file', 'info': 'frame file', 'darkframe': 'dark frame', 'calibrate': 'light frame'}[command[0]] }"]


# --- 8. decompression bombs and the memory estimate ---------------------------------------------

def _bomb_tiff(path: Path, width=30000, height=30000) -> None:
    """A 1.7 MB deflate-compressed TIFF whose header claims ``width × height`` px (a decompression bomb:
    OpenImageIO's own ratio check passes it)."""
    import struct

    import tifffile

    tifffile.imwrite(path, np.zeros((512, 512), np.uint16), photometric="minisblack", compression="zlib",
                     rowsperstrip=512)
    data = bytearray(path.read_bytes())
    ifd = struct.unpack_from("<I", data, 4)[0]
    for entry in range(ifd + 2, ifd + 2 + 12 * struct.unpack_from("<H", data, ifd)[0], 12):
        tag = struct.unpack_from("<H", data, entry)[0]
        if tag in (256, 257, 278):  # ImageWidth, ImageLength, RowsPerStrip
            struct.pack_into("<HHII", data, entry, tag, 4, 1, width if tag == 256 else height)
    path.write_bytes(bytes(data) + bytes(1_700_000))


def test_a_tiff_claiming_30000_by_30000_px_is_refused_from_its_header(tmp_path):
    path = tmp_path / "bomb.tif"
    _bomb_tiff(path)
    line = _one_error_line(_run("info", path))
    assert "30000×30000 px" in line and "frame-size cap" in line
    with pytest.raises(InputError, match="frame-size cap"):
        read_frame(path)


def test_a_dng_claiming_a_huge_frame_is_refused_before_libraw(tmp_path, monkeypatch):
    import ptc.ingest.raw as raw

    burst = _burst(tmp_path, n=1)
    monkeypatch.setattr(raw.rawpy, "imread", lambda *a, **k: pytest.fail("LibRaw was asked to decode it"))
    with pytest.raises(InputError, match="frame-size cap"):
        read_info(burst[0], Overrides(max_frame_pixels=1000))


def test_the_pixel_cap_is_overridable(tmp_path):
    burst = _burst(tmp_path, n=2)
    line = _one_error_line(_run("info", burst[0], "--max-frame-pixels", "5000"))
    assert "above the 0.005 Mpx frame-size cap" in line
    assert _run("info", burst[0], "--max-frame-pixels", "20000").exit_code == 0


def test_a_frame_beyond_the_memory_the_process_may_use_is_refused_with_the_figures(tmp_path):
    path = tmp_path / "big.tif"
    _bomb_tiff(path, 20000, 20000)  # 400 Mpx: under the cap, 2.4 GB to decode
    code = ("import resource, sys; resource.setrlimit(resource.RLIMIT_AS, (1 << 30, 1 << 30)); "
            "from ptc.cli import main; sys.argv = ['ptc', 'info', sys.argv[1]]; main()")
    proc = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    line, = proc.stderr.strip().splitlines()
    assert "needs about" in line and "MiB" in line and "address-space limit" in line


def test_out_of_memory_anywhere_is_one_line_exit_2(tmp_path, monkeypatch):
    import ptc.characterize.burst as pipeline

    burst = _burst(tmp_path)
    monkeypatch.setattr(pipeline, "characterize_with_sets", lambda *a, **k: (_ for _ in ()).throw(MemoryError()))
    line = _one_error_line(_run("fit", *burst, "-q"))
    assert "out of memory" in line


# --- 9. tiny frames and absurd FITS scaling are bad input, not internal errors --------------------

def _fits_burst(folder: Path, width, height, n=4) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    base = np.linspace(100, 3000, width * height).reshape(height, width)
    paths = []
    for i in range(n):
        data = (base + rng.normal(0, np.sqrt(base / 2 + 4))).clip(0, 4095).astype(np.uint16)
        path = folder / f"f{i}.fits"
        fits.PrimaryHDU(data).writeto(path)
        paths.append(path)
    return paths


@pytest.mark.parametrize("size", [(1, 1), (2, 2), (3, 3), (16, 16), (32, 32), (33, 33), (100, 1), (1, 100), (200, 2)])
@pytest.mark.parametrize("align", ["auto", "off"])
def test_tiny_and_one_row_frames_are_bad_input(tmp_path, size, align):
    burst = _fits_burst(tmp_path, *size)
    line = _one_error_line(_run("fit", *burst, "--align", align, "-q"))
    assert "internal error" not in line and "nested" not in line


def test_fits_with_an_absurd_bzero_is_bad_input(tmp_path):
    paths = []
    for i, bzero in enumerate((1e308, 1e308)):
        hdu = fits.PrimaryHDU(np.full((64, 64), 30000 + i, np.int16))
        hdu.header["BZERO"] = bzero
        hdu.header["BSCALE"] = 1e308
        path = tmp_path / f"b{i}.fits"
        hdu.writeto(path)
        paths.append(path)
    line = _one_error_line(_run("fit", *paths, "-q"))
    assert "internal error" not in line


# --- 4. control characters never reach the terminal -----------------------------------------------

HOSTILE_NAME = "evil\x1b]0;owned\x07\x1b[31m\nptc: error: forged\r\u202e.dng"


def test_printable_escapes_controls_and_keeps_text():
    assert printable("ok µ ä 日本") == "ok µ ä 日本"
    shown = printable(HOSTILE_NAME)
    assert "\x1b" not in shown and "\n" not in shown and "\r" not in shown and "\u202e" not in shown
    assert "\\x1b]0;owned\\x07" in shown and "\\u202e" in shown
    assert printable("a\nb\tc\x1b", keep_newlines=True) == "a\nb\tc\\x1b"


def test_a_hostile_file_name_is_escaped_in_errors_info_and_the_fit_table(tmp_path):
    burst = _burst(tmp_path, n=3)
    hostile = tmp_path / HOSTILE_NAME
    os.rename(burst[0], hostile)
    for run in (_run("info", hostile), _run("fit", hostile, *burst[1:], "-q", "-v"),
                _run("fit", hostile, tmp_path / "missing\x1b[2J.dng", "-q")):
        for stream in (run.stdout, run.stderr):
            assert "\x1b" not in stream and "\r" not in stream and "\u202e" not in stream
            assert not any(line.startswith("ptc: error: forged") for line in stream.splitlines())
    bad = tmp_path / "bad\nptc: error: forged.dng"
    bad.write_bytes(b"")
    line = _one_error_line(_run("fit", bad, burst[1], "-q"))
    assert "\\x0aptc: error: forged" in line


def test_a_hostile_camera_name_is_escaped_on_screen_and_exact_in_json(tmp_path):
    camera = "Cam\x1b]0;title\x07\nptc: error: forged"
    profile = resized(load_profile("phone-base"), 128, 96)
    frames = simulate_burst(profile, "ramp", n_frames=4, seed=0)[0]
    paths = []
    for i, frame in enumerate(frames):
        path = tmp_path / f"c{i}.dng"
        write_dng(path, frame.pixels, frame.info.with_changes(camera=camera))
        paths.append(path)
    info = read_info(paths[0])
    if "\x1b" not in (info.camera or ""):
        pytest.fail(f"the DNG writer did not keep the hostile camera name ({info.camera!r})")
    for run in (_run("info", *paths), _run("fit", *paths, "-q")):
        assert run.exit_code == 0, run.stderr
        assert "\x1b" not in run.stdout and "\nptc: error: forged" not in run.stdout
    run = _run("fit", *paths, "--json")
    assert json.loads(run.stdout)["inputs"]["camera"] == info.camera


# --- first hour: folders, quoted globs, --dark FOLDER, greedy options ----------------------------

def test_a_folder_is_a_burst(tmp_path):
    folder = tmp_path / "burst"
    _burst(folder, n=4)
    (folder / "truth.json").write_text("{}")
    (folder / "notes.txt").write_text("shot on a tripod\n")
    run = _run("fit", folder, "--json")
    assert run.exit_code == 0, run.stderr
    assert json.loads(run.stdout)["inputs"]["n_frames"] == 4


def test_a_quoted_glob_is_expanded_for_every_file_argument(tmp_path):
    folder = tmp_path / "burst"
    _burst(folder, n=4)
    run = _run("fit", str(folder / "*.dng"), "--json")
    assert run.exit_code == 0, run.stderr
    line = _one_error_line(_run("fit", str(folder / "*.nef"), "-q"))
    assert "no frame file matches this pattern" in line


def test_dark_folder_with_truth_json_and_greedy_dark_stops_at_the_burst(tmp_path):
    burst = _burst(tmp_path / "burst", n=4)
    darks = tmp_path / "darks"
    profile = resized(load_profile("phone-base"), 128, 96)
    frames, truth = simulate_burst(profile, "dark", n_frames=4, seed=7)
    darks.mkdir()
    for i, frame in enumerate(frames):
        write_dng(darks / f"d{i:02d}.dng", frame.pixels, frame.info)
    (darks / "truth.json").write_text(truth.to_json())
    run = _run("fit", burst[0].parent, "--dark", darks, "--json")
    assert run.exit_code == 0, run.stderr
    dark_files = sorted(str(p) for p in darks.glob("*.dng"))
    run = _run("fit", "--dark", *dark_files, *burst, "--json")  # as the shell expands darks/*.dng burst/*.dng
    assert run.exit_code == 0, run.stderr
    result = json.loads(run.stdout)
    assert result["inputs"]["n_frames"] == 4 and sorted(result["inputs"]["files"]) == sorted(map(str, burst))


def test_darkframe_with_a_missing_file_or_a_quoted_glob(tmp_path):
    folder = tmp_path / "darks"
    folder.mkdir()
    for i in range(4):
        fits.PrimaryHDU(np.random.default_rng(i).integers(90, 110, (32, 32)).astype(np.uint16)).writeto(
            folder / f"d{i}.fits")
    line = _one_error_line(_run("darkframe", folder / "d0.fits", tmp_path / "nope.fits", "-o", tmp_path / "m.fits"))
    assert "nope.fits: no such file" in line
    run = _run("darkframe", str(folder / "*.fits"), "-o", tmp_path / "m.fits", "-q")
    assert run.exit_code == 0, run.stderr
    run = _run("darkframe", folder, "-o", tmp_path / "m2.fits", "-q")
    assert run.exit_code == 0, run.stderr


def test_simulate_refuses_a_size_fit_cannot_read(tmp_path):
    line = _one_error_line(_run("simulate", "phone-base", "-o", tmp_path / "s", "--width", "16"))
    assert "--width" in line and "22" in line
    assert not (tmp_path / "s").exists()


def test_budget_on_an_emva_result_and_its_report(tmp_path):
    path = _series(tmp_path / "set")
    result = tmp_path / "r.json"
    assert _run("fit", path, "-o", result, "-q").exit_code == 0
    run = _run("budget", result)
    assert run.exit_code == 0, run.stderr
    assert "Noise budget" in run.stdout
    report = tmp_path / "report"
    assert _run("report", result, "-o", report).exit_code == 0
    page = (report / "index.html").read_text(encoding="utf-8")
    assert "No noise budget" not in page
    assert "over 0 reference pixels" not in page


def test_calibrate_prints_a_summary(tmp_path):
    dark = tmp_path / "dark.fits"
    fits.PrimaryHDU(np.zeros((16, 16), np.float32)).writeto(dark)
    light = tmp_path / "light.fits"
    hdu = fits.PrimaryHDU(np.full((16, 16), 100, np.uint16))
    hdu.header["EXPTIME"] = 1.0
    hdu.writeto(light)
    run = _run("calibrate", light, "--dark", dark, "-o", tmp_path / "cal")
    assert run.exit_code == 0, run.stderr
    assert "calibrated 1 light into" in run.stdout
