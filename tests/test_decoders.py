"""Decoder backends (issue 16): flashraw gives LibRaw's pixels bit for bit on every file both decode, and
a burst uses it only once proven on its first frame, with LibRaw as the fallback for everything else."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from ptc.core.errors import InputError
from ptc.ingest import Overrides, read_frame
from ptc.ingest import decoders as dec
from ptc.ingest.burst import read_burst
from ptc.ingest.limits import DEFAULT_MAX_FRAME_PIXELS
from ptc.simulate import load_profile, simulate_burst, write_dng
from ptc.simulate.profiles import resized

ROOT = Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared" / "data"
COMPARE_ALL = {"black": True, "white": True, "pattern": True}


def _burst(folder: Path, profile="fullframe-base", n=3, compression=None, scene="ramp", prefix="f", seed=3,
           **changes) -> list[str]:
    sensor = resized(load_profile(profile), 300, 200)
    if changes:
        sensor = type(sensor)(**{**sensor.__dict__, **changes})
    frames, _ = simulate_burst(sensor, scene, n_frames=n, seed=seed)
    paths = []
    for i, frame in enumerate(frames):
        paths.append(str(folder / f"{prefix}{i}.dng"))
        write_dng(paths[-1], frame.pixels, frame.info, compression=compression)
    return paths


def _flashraw_pixels(path: str) -> np.ndarray | None:
    """flashraw's pixels for ``path`` with ptc's options, None when it cannot decode the file."""
    import flashraw

    try:
        with flashraw.open(path) as raw:
            return raw.decode("raw-u16", **dec.FLASHRAW_OPTIONS).array
    except flashraw.FlashRawError:
        return None


def _libraw_pixels(path: str) -> np.ndarray | None:
    try:
        frame = read_frame(path, Overrides(decoder="libraw"))
    except InputError:
        return None
    return frame.pixels if frame.info.format == "raw" else None


@pytest.fixture(scope="module")
def simulated(tmp_path_factory) -> list[str]:
    """One file of each kind ptc's simulator writes: Bayer and mono, uncompressed and LJ92 tiles."""
    folder = tmp_path_factory.mktemp("sim")
    return [_burst(folder, profile, 1, compression, prefix=f"{profile}-{compression}-")[0]
            for profile in ("fullframe-base", "astro-cooled") for compression in (None, "lj92")]


@pytest.mark.shared_data
def test_flashraw_is_bit_identical_to_libraw_on_every_fixture_both_decode(simulated):
    assert dec.flashraw_module() is not None, "flashraw is in the test extras: install .[test]"
    files = [str(p) for p in sorted((ROOT / "fixtures").glob("*/*.dng"))]
    files += [str(p) for p in sorted(SHARED.glob("single-raws/*")) + sorted(SHARED.glob("exiftool-stubs/*"))]
    both = []
    for path in files + simulated:
        ours, theirs = _libraw_pixels(path), _flashraw_pixels(path)
        if ours is None or theirs is None:
            continue
        both.append(Path(path).name)
        assert theirs.shape == ours.shape and np.array_equal(theirs, ours), path
    expected = {"tinydng_colorchart.dng", "frame_0000.dng"} | {Path(p).name for p in simulated}
    assert expected <= set(both), both


@pytest.mark.shared_data
def test_proof_cross_checks_the_metadata_too(simulated):
    path = dec.FlashrawPath(dec.flashraw_module())
    for file in simulated + [str(SHARED / "single-raws" / "tinydng_colorchart.dng")]:
        frame = read_frame(file)
        layout, reason = dec.proven(path, file, frame.pixels, frame.info, COMPARE_ALL)
        assert layout is not None, (file, reason)
        wrong = frame.info.with_changes(black_level_dn=((0.0, 0.0), (0.0, 0.0)), white_level_dn=1.0)
        assert path.disagreement(layout, wrong, COMPARE_ALL) is not None
        assert path.disagreement(layout, wrong, {"black": False, "white": False, "pattern": False}) is None
    # LibRaw measures this camera's black level from its masked pixels: flashraw is not used for it
    crw = str(SHARED / "single-raws" / "imagemeta_CRW.CRW")
    frame = read_frame(crw)
    assert dec.proven(path, crw, frame.pixels, frame.info, COMPARE_ALL)[0] is None


@pytest.mark.parametrize("compression, fast", [("lj92", "flashraw"), (None, "strips")])
def test_auto_picks_the_proven_fast_path_and_the_frames_equal_libraws(tmp_path, compression, fast):
    paths = _burst(tmp_path, n=4, compression=compression, scene="smooth")
    reference = [read_frame(p) for p in paths]
    chosen = dec.fast_reader(paths[0], reference[0].pixels, reference[0].info, "auto", COMPARE_ALL, None)
    assert chosen is not None and chosen[1] == fast
    for decoder in ("auto", "flashraw", "libraw"):
        frames = list(read_burst(paths, Overrides(decoder=decoder)))
        assert [f.info.path for f in frames] == paths
        for ours, theirs in zip(frames, reference):
            np.testing.assert_array_equal(ours.pixels, theirs.pixels)
            assert (ours.info.black_level_dn, ours.info.white_level_dn, ours.info.cfa_pattern, ours.info.iso) == \
                   (theirs.info.black_level_dn, theirs.info.white_level_dn, theirs.info.cfa_pattern, theirs.info.iso)


def test_a_later_file_of_other_settings_or_damaged_goes_to_libraw(tmp_path):
    paths = _burst(tmp_path, n=2, compression="lj92") + _burst(tmp_path, n=1, compression="lj92", prefix="iso",
                                                               iso=12800)
    damaged = tmp_path / "cut.dng"
    damaged.write_bytes(Path(paths[1]).read_bytes()[:-5000])
    frames = list(read_burst(paths, Overrides(decoder="flashraw")))
    assert frames[-1].info.iso == 12800  # read by LibRaw, with its own metadata
    with pytest.raises(InputError, match="cut.dng"):
        list(read_burst([paths[0], str(damaged)], Overrides(decoder="flashraw")))


def test_forced_flashraw_fails_in_one_line_where_it_cannot_be_used(tmp_path, monkeypatch):
    paths = _burst(tmp_path, n=2, compression="lj92")
    monkeypatch.setattr(dec, "flashraw_module", lambda: None)
    with pytest.raises(InputError, match="flashraw is not installed"):
        list(read_burst(paths, Overrides(decoder="flashraw")))
    assert len(list(read_burst(paths, Overrides(decoder="auto")))) == 2  # LibRaw does it all
    with pytest.raises(InputError, match="unknown decoder"):
        dec.fast_paths("dcraw")


def test_frames_read_ahead_of_the_proof_are_dropped_when_it_fails(tmp_path, monkeypatch):
    paths = _burst(tmp_path, n=5, compression="lj92")
    reference = [read_frame(p) for p in paths]
    real_read = dec.FlashrawPath.read

    def off_by_one(self, path, layout, buffers):  # a decoder that is wrong on every file
        return real_read(self, path, layout, buffers) + np.uint16(1)

    monkeypatch.setattr(dec.FlashrawPath, "read", off_by_one)
    monkeypatch.setattr(dec, "PROVEN_CLASSES", frozenset())  # a format the suite has not proven: proven per burst
    assert dec.speculation(paths[0], "auto")[0].name == "flashraw"  # so frames are read ahead with it
    frames = list(read_burst(paths, Overrides(decoder="auto")))
    assert [f.info.path for f in frames] == paths
    for ours, theirs in zip(frames, reference):
        np.testing.assert_array_equal(ours.pixels, theirs.pixels)
    with pytest.raises(InputError, match="not bit-identical"):
        list(read_burst(paths, Overrides(decoder="flashraw")))


def test_an_unusable_first_file_read_ahead_is_skipped_like_any(tmp_path):
    paths = _burst(tmp_path, n=4, compression="lj92")
    broken = tmp_path / "broken.dng"
    broken.write_bytes(Path(paths[0]).read_bytes()[:-4000])  # its tiles cut short: the header still reads
    assert dec.speculation(str(broken), "auto") is not None  # so the next frames are read ahead
    errors = []
    frames = list(read_burst([str(broken)] + paths, Overrides(), on_error=errors.append))
    assert [f.info.path for f in frames] == paths and len(errors) == 1 and "broken.dng" in str(errors[0])
    for ours, path in zip(frames, paths):
        np.testing.assert_array_equal(ours.pixels, read_frame(path).pixels)


def _proof_files(simulated_kinds: list[str]) -> list[str]:
    files = [str(p) for p in sorted((ROOT / "fixtures").glob("*/*.dng"))]
    files += [str(p) for p in sorted(SHARED.glob("single-raws/*")) + sorted(SHARED.glob("exiftool-stubs/*"))]
    return files + simulated_kinds


@pytest.fixture(scope="module")
def every_simulated_kind(tmp_path_factory) -> list[str]:
    """One file of every profile ptc simulates, uncompressed and LJ92 (10-, 12-, 14-bit Bayer, mono)."""
    folder = tmp_path_factory.mktemp("kinds")
    return [_burst(folder, profile, 1, compression, prefix=f"{profile}-{compression}-")[0]
            for profile in ("fullframe-base", "fullframe-high-iso", "phone-base", "phone-high-iso", "astro-cooled")
            for compression in (None, "lj92")]


@pytest.mark.shared_data
def test_every_proven_format_class_is_proven_here_on_pixels_and_description(every_simulated_kind):
    """The proof behind PROVEN_CLASSES: on every file of those classes, flashraw's pixels are LibRaw's bit
    for bit and the FrameInfo made without LibRaw equals LibRaw's; each class has a file here."""
    import rawpy

    assert dec.installed_versions() == dec.PROOF_VERSIONS and rawpy.libraw_version == dec.PROOF_LIBRAW, (
        "the installed decoders are not those PROVEN_CLASSES was proven with: run this test with them "
        "and, once it passes, update PROOF_VERSIONS, PROOF_LIBRAW and the test extra's pins")
    flash, covered = dec.FlashrawPath(dec.flashraw_module()), set()
    for path in _proof_files(every_simulated_kind):
        layout = flash.layout(path)
        if layout is None or layout.format_class not in dec.PROVEN_CLASSES:
            continue
        reference = read_frame(path, Overrides(decoder="libraw"))
        tested = dec.tested_path(path, "auto", DEFAULT_MAX_FRAME_PIXELS)
        assert tested is not None, path
        assert tested[2] == reference.info, path
        np.testing.assert_array_equal(flash.read(path, tested[1], None), reference.pixels, err_msg=path)
        covered.add(layout.format_class)
    assert covered == dec.PROVEN_CLASSES, dec.PROVEN_CLASSES - covered


def test_a_burst_of_a_proven_format_never_calls_libraw(tmp_path, monkeypatch):
    paths = _burst(tmp_path, n=4, compression=None, scene="smooth")
    reference = list(read_burst(paths, Overrides(decoder="libraw")))
    import ptc.ingest.raw as raw

    def refused(*args, **kwargs):
        raise AssertionError("LibRaw opened a file of a proven format")

    monkeypatch.setattr(raw, "opened", refused)
    for decoder in ("auto", "flashraw"):
        frames = list(read_burst(paths, Overrides(decoder=decoder)))
        assert [f.info.path for f in frames] == paths
        assert frames[0].info == reference[0].info
        for ours, theirs in zip(frames, reference):
            np.testing.assert_array_equal(ours.pixels, theirs.pixels)
            assert ours.info.with_changes(timestamp=None) == theirs.info.with_changes(timestamp=None)


def test_a_damaged_lj92_first_frame_gets_libraws_verdict(tmp_path):
    """flashraw's strict policy decodes some damaged LJ92 tiles LibRaw refuses (to wrong pixels, no warning):
    the stream check (ptc.ingest.lj92_check) finds the damage before flashraw decodes, LibRaw reads the file,
    its verdict (here: refused) stands, and the file is named in a stream_inconsistent finding."""
    paths = _burst(tmp_path, n=2, compression="lj92", scene="smooth")
    data = bytearray(Path(paths[0]).read_bytes())
    data[68823] ^= 0x5A  # one byte of tile data: LibRaw finds the stream corrupt, flashraw does not
    damaged = tmp_path / "damaged.dng"
    damaged.write_bytes(bytes(data))
    assert _flashraw_pixels(str(damaged)) is not None and _libraw_pixels(str(damaged)) is None
    assert dec.tested_path(str(damaged), "auto", DEFAULT_MAX_FRAME_PIXELS) is not None  # LJ92 is a proven class
    found = []
    with pytest.raises(InputError, match="damaged.dng: LibRaw cannot decode it"):
        list(read_burst([str(damaged), paths[1]], Overrides(decoder="auto"), on_finding=found.append))
    assert [(f.code, f.evidence["path"]) for f in found] == [("stream_inconsistent", str(damaged))]


@pytest.mark.parametrize("change", ["versions", "white_level", "no_exif_settings", "libraw_forced"])
def test_otherwise_the_first_frame_is_proven_by_libraw(tmp_path, monkeypatch, change):
    """Other decoder versions, levels that disagree with the DNG tags, settings LibRaw would supply, or
    --decoder libraw: LibRaw reads the first frame (and proves the fast path on it, as before)."""
    paths = _burst(tmp_path, n=3, compression=None, scene="smooth")
    decoder = "auto"
    if change == "versions":
        monkeypatch.setattr(dec, "PROOF_VERSIONS", {**dec.PROOF_VERSIONS, "rawpy": "0.0.0"})
    elif change == "white_level":
        real_layout = dec.FlashrawPath.layout
        monkeypatch.setattr(dec.FlashrawPath, "layout",
                            lambda self, path: dataclasses.replace(real_layout(self, path), white_dn=4095.0))
    elif change == "no_exif_settings":
        import ptc.ingest.metadata as metadata

        monkeypatch.setattr(metadata, "exif_settings", lambda path: {"camera": "X"})
    else:
        decoder = "libraw"
    assert dec.tested_path(paths[0], decoder, DEFAULT_MAX_FRAME_PIXELS) is None
    import ptc.ingest.raw as raw

    opened, calls = raw.opened, []
    monkeypatch.setattr(raw, "opened", lambda *a, **k: calls.append(a[0]) or opened(*a, **k))
    assert len(list(read_burst(paths, Overrides(decoder=decoder)))) == 3
    assert calls[0] == paths[0]
