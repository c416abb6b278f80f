"""The prefetch (``ptc.ingest.prefetch``): the first frames of a burst of a tested format decoded while ptc
starts up. It changes when frames are decoded, never which pixels a frame has."""

from __future__ import annotations

import json

import numpy as np
import pytest
from bursts import write_burst
from click.testing import CliRunner

from ptc.cli import main
from ptc.ingest import Overrides, prefetch
from ptc.ingest import burst as ingest_burst
from ptc.ingest.burst import read_burst


@pytest.fixture(autouse=True)
def no_prefetch_left():
    yield
    prefetch.discard()


def _frames(paths):
    return [(f.info, f.pixels.copy()) for f in read_burst([str(p) for p in paths])]


def _taken(monkeypatch) -> list[tuple[str, bool]]:
    taken: list[tuple[str, bool]] = []
    real = prefetch.take

    def take(path, *args):
        pixels = real(path, *args)
        taken.append((path, pixels is not None))
        return pixels

    monkeypatch.setattr(prefetch, "take", take)
    return taken


def test_the_reader_takes_the_prefetched_frames_and_they_are_the_same(tmp_path, monkeypatch):
    paths = write_burst(tmp_path, n=9)
    expected = _frames(paths)
    taken = _taken(monkeypatch)
    assert prefetch.start([str(p) for p in paths], Overrides(), threads=2)
    got = _frames(paths)
    capacity = ingest_burst.pool_capacity(2)
    # the pool's frames (taken by two reader threads: in either order)
    assert sorted(path for path, hit in taken if hit) == [str(p) for p in paths[:capacity]]
    assert len(got) == len(expected)
    for (info, pixels), (info_0, pixels_0) in zip(got, expected):
        assert info == info_0 and np.array_equal(pixels, pixels_0)


def test_a_prefetch_is_taken_once_and_only_by_the_same_path_and_layout(tmp_path):
    paths = [str(p) for p in write_burst(tmp_path, n=3)]
    assert prefetch.start(paths, Overrides(), threads=1)
    key = prefetch._current.key
    assert prefetch.take(paths[0], "libraw", key[1]) is None  # another path's reader
    assert prefetch.take(paths[0], key[0], ("other",)) is None  # another layout
    assert prefetch.take(paths[0], *key) is not None
    assert prefetch.take(paths[0], *key) is None  # once
    prefetch.discard()
    assert prefetch.take(paths[1], *key) is None


def test_nothing_is_prefetched_where_the_format_is_not_tested_or_libraw_is_asked(tmp_path):
    paths = [str(p) for p in write_burst(tmp_path, n=3)]
    assert not prefetch.start(paths, Overrides(decoder="libraw"))
    assert not prefetch.start(paths[:1], Overrides())
    assert not prefetch.start([str(tmp_path / "missing.dng"), paths[0]], Overrides())


def test_a_failed_prefetch_is_decoded_again_by_the_reader(tmp_path, monkeypatch):
    """A prefetched decode that failed gives nothing: the reader decodes (and reports) the file itself."""
    paths = write_burst(tmp_path, n=4)
    expected = _frames(paths)
    taken = _taken(monkeypatch)
    monkeypatch.setattr(prefetch, "layout_pixels", lambda *a: lambda path: None)
    assert prefetch.start([str(p) for p in paths], Overrides(), threads=2)
    got = _frames(paths)
    assert taken and not any(hit for _, hit in taken)
    assert all(np.array_equal(a[1], b[1]) for a, b in zip(got, expected))


def test_ptc_fit_prefetches_and_gives_the_same_result(tmp_path, monkeypatch):
    paths = write_burst(tmp_path / "b", n=4)
    args = ["fit", *map(str, paths), "--json", "-q"]
    with monkeypatch.context() as without:
        without.setattr(prefetch, "start", lambda *a, **k: False)
        before = CliRunner().invoke(main, args, catch_exceptions=False)
    taken = _taken(monkeypatch)
    after = CliRunner().invoke(main, args, catch_exceptions=False)
    assert any(hit for _, hit in taken)
    assert json.loads(after.output) == json.loads(before.output)
    assert prefetch._current is None  # discarded when the command ended


def test_a_run_refused_for_memory_prefetches_nothing(tmp_path, monkeypatch):
    paths = write_burst(tmp_path / "b", n=4)
    started = []
    monkeypatch.setattr(prefetch, "start", lambda *a, **k: started.append(a) or False)
    decoded = []
    monkeypatch.setattr(ingest_burst, "read_tested", lambda *a, **k: decoded.append(a) or iter(()))
    run = CliRunner().invoke(main, ["fit", *map(str, paths), "--max-memory", "100k", "-q"])
    assert run.exit_code == 2 and "MiB" in run.output
    assert not started and not decoded


def test_the_reader_takes_the_prefetchs_tested_format_answer(tmp_path, monkeypatch):
    """The first file's metadata, DNG tags and EXIF are read once: the reader asks the prefetch's answer."""
    paths = [str(p) for p in write_burst(tmp_path, n=4)]
    expected = _frames(paths)
    assert prefetch.start(paths, Overrides(), threads=2)
    asked = []
    monkeypatch.setattr(ingest_burst, "tested_path", lambda *a: asked.append(a))
    got = _frames(paths)
    assert asked == []
    assert all(a[0] == b[0] and np.array_equal(a[1], b[1]) for a, b in zip(got, expected))
    assert prefetch.tested_answer(paths[1], "auto", Overrides().max_frame_pixels) is None  # another question
