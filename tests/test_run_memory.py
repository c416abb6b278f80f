"""The run-level memory estimate and --max-memory (issue 13, problem 8): a run that would not fit is
refused from the first file's header, before anything is decoded, in one line with the figures."""

from __future__ import annotations

import json
from pathlib import Path

import click
import pytest
from bursts import write_burst
from click.testing import CliRunner
from shared import SHARED_DATA

import ptc.characterize.memory as memory
from ptc.cli import main
from ptc.cli.options import Size
from ptc.core.frame import FrameSize
from ptc.ingest import Overrides, read_frame, read_info, read_size

MIB = 2 ** 20
ROOT = Path(__file__).resolve().parents[1]


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


@pytest.mark.parametrize("text, size", [("2G", 2 << 30), ("500M", 500 << 20), ("500m", 500 << 20),
                                        ("1.5GiB", 3 << 29), ("64k", 64 << 10), ("4096", 4096), ("2 GB", 2 << 30)])
def test_sizes_parse_in_binary_units(text, size):
    assert Size().convert(text, None, None) == size


@pytest.mark.parametrize("text", ["abc", "0", "-1G", "2X", "", "1e9", "nan", "inf"])
def test_bad_sizes_are_usage_errors(text):
    with pytest.raises(click.BadParameter):
        Size().convert(text, None, None)


def test_a_bare_number_takes_the_default_unit():
    assert Size("M").convert("1024", None, None) == 1 << 30


def test_the_estimate_counts_every_part_of_the_run(tmp_path):
    info = read_info(write_burst(tmp_path, n=1)[0])
    static = memory.burst_run_memory(FrameSize.of(info), threads=2, align=False)
    full = memory.burst_run_memory(FrameSize.of(info), threads=2, align=True, report=True, n_sets=2)
    pixels = info.width * info.height
    assert static.parts["statistics"] == memory.STATISTICS_BYTES_PER_PIXEL * pixels
    assert static.parts["second (aligned) pass"] == 0 and full.parts["second (aligned) pass"] > 0
    assert full.total_bytes - static.total_bytes == pixels * (memory.ALIGNMENT_BYTES_PER_PIXEL
                                                              + memory.SECOND_PASS_BYTES_PER_PIXEL
                                                              + memory.REPORT_BYTES_PER_PIXEL
                                                              + 2 * memory.STATISTICS_BYTES_PER_PIXEL)


def test_fit_over_max_memory_is_refused_before_decoding_in_one_line(tmp_path, monkeypatch):
    burst = write_burst(tmp_path / "b", n=4)
    decoded = []
    import ptc.characterize.burst as pipeline
    real = pipeline.read_burst
    monkeypatch.setattr(pipeline, "read_burst", lambda *a, **k: decoded.append(1) or real(*a, **k))
    run = _run("fit", *burst, "--max-memory", "100k", "-q", "-o", tmp_path / "out.json")
    assert run.exit_code == 2, run.output
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ptc: error: "), run.stderr
    assert "needs about" in lines[0] and "more than the 0.0977 MiB it may use (--max-memory 0.0977 MiB)" in lines[0]
    assert "statistics" in lines[0] and "128×96 px" in lines[0]
    assert not decoded and not (tmp_path / "out.json").exists()


def test_the_limit_names_its_source(tmp_path, monkeypatch):
    burst = write_burst(tmp_path / "b", n=4)
    monkeypatch.setattr(memory, "memory_available", lambda: (200_000, "cgroup memory limit"))
    run = _run("fit", *burst, "-q")
    assert run.exit_code == 2 and "(cgroup memory limit)" in run.stderr and "needs about" in run.stderr
    run = _run("fit", *burst, "-q", "--max-memory", "1k")  # the smaller limit is the one named
    assert run.exit_code == 2 and "(--max-memory 0.000977 MiB)" in run.stderr


def test_fit_within_max_memory_runs_and_records_it(tmp_path):
    burst = write_burst(tmp_path / "b", n=4)
    run = _run("fit", *burst, "--max-memory", "2G", "--json")
    assert run.exit_code == 0, run.stderr
    assert json.loads(run.stdout)["parameters"]["max_memory_bytes"] == 2 << 30


@pytest.mark.parametrize("command", ["fit", "sweep", "fleet"])
def test_a_bad_size_is_a_usage_error(tmp_path, command):
    burst = write_burst(tmp_path / "b", n=2)
    run = _run(command, *burst, "--max-memory", "lots")
    assert run.exit_code == 2 and "is not a size" in run.stderr


def test_darkframe_max_memory_takes_sizes_and_bare_mib(tmp_path):
    """darkframe's --max-memory (the in-memory stack before a scratch file) keeps bare numbers as MiB
    and 0 (always the scratch file), and now takes sizes."""
    darks = write_burst(tmp_path / "d", n=3, width=64, height=48)
    for value in ("0", "1024", "2G", "500k"):
        out = tmp_path / f"master-{value}.fits"
        run = _run("darkframe", *darks, "-o", out, "--max-memory", value, "-q")
        assert run.exit_code == 0, run.stderr
        assert out.exists()
    run = _run("darkframe", *darks, "-o", tmp_path / "x.fits", "--max-memory", "-5")
    assert run.exit_code == 2 and "is not a size" in run.stderr


def test_sweep_over_max_memory_is_refused_with_each_isos_figures(tmp_path):
    write_burst(tmp_path / "s", n=3, iso=100, prefix="a")
    write_burst(tmp_path / "s", n=3, iso=200, prefix="b", gain_e_per_dn=1.0)
    run = _run("sweep", tmp_path / "s", "--max-memory", "100k", "-q")
    assert run.exit_code == 2, run.output
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].count("needs about") == 2 and "(--max-memory 0.0977 MiB)" in lines[0]
    assert _run("sweep", tmp_path / "s", "--max-memory", "2G", "-q").exit_code == 0


HEADER_FILES = [ROOT / "fixtures" / "demo" / "frame_0000.dng", ROOT / "fixtures" / "phone-high-iso" / "frame_0000.dng",
                SHARED_DATA / "single-raws" / "tinydng_colorchart.dng", SHARED_DATA / "single-raws" / "imagemeta_CRW.CRW",
                SHARED_DATA / "zwo-asi120mcs-fits" / "Bias_ASIImg_frame0001.fit"]


@pytest.mark.shared_data
@pytest.mark.parametrize("path", HEADER_FILES, ids=lambda p: p.name)
def test_the_header_size_is_the_decoded_frames(path):
    """The memory check's size, read from the header alone, is what the decode gives (margins excluded)."""
    frame = read_frame(path)
    assert read_size(path) == FrameSize.of(frame.info) == FrameSize(frame.pixels.shape[1], frame.pixels.shape[0],
                                                                     frame.pixels.dtype.itemsize)


def test_the_run_memory_check_decodes_nothing(tmp_path, monkeypatch):
    """The check reads the first raw's header only: LibRaw's unpack (a whole decode) is not called for it."""
    import ptc.ingest.raw as raw

    monkeypatch.setattr(raw, "opened", lambda *a, **k: pytest.fail("the memory check unpacked the raw"))
    memory.check_burst_memory([str(HEADER_FILES[0])], Overrides(), threads=2, align=True, max_memory_bytes=None)
