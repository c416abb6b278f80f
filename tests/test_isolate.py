"""--isolate: files decoded in a child process; a decoder crash is that file's error, not a dead run."""

import sys
import textwrap

import pytest

from ptc.core.errors import InputError
from ptc.ingest import read_frame
from ptc.ingest.burst import read_burst
from ptc.ingest.isolate import IsolatedReader
from ptc.simulate import load_profile, simulate_burst, write_dng
from ptc.simulate.profiles import resized


@pytest.fixture()
def burst(tmp_path):
    frames, _ = simulate_burst(resized(load_profile("phone-base"), 64, 48), "ramp", n_frames=3)
    paths = []
    for i, frame in enumerate(frames):
        paths.append(str(tmp_path / f"f{i}.dng"))
        write_dng(paths[-1], frame.pixels, frame.info)
    return paths


@pytest.fixture()
def crashing_reader(tmp_path, monkeypatch):
    """A reader, importable by the spawned child, that kills its process on files named crash*."""
    (tmp_path / "crasher.py").write_text(textwrap.dedent("""
        import os
        from ptc.ingest import read_frame

        class Unsendable(Exception):
            def __init__(self):
                super().__init__("holds a lambda")
                self.callback = lambda: None  # cannot be pickled

        def read(path, overrides):
            if os.path.basename(path).startswith("crash"):
                os.abort()  # what a segfaulting decoder does to its process
            if os.path.basename(path).startswith("odd"):
                raise Unsendable()
            return read_frame(path, overrides)
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    import crasher
    yield crasher.read
    sys.modules.pop("crasher", None)


def test_isolated_frames_equal_in_process_frames(burst):
    isolated = list(read_burst(burst, isolate=True))
    for frame, path in zip(isolated, burst):
        direct = read_frame(path)
        assert frame.info == direct.info and (frame.pixels == direct.pixels).all()


@pytest.mark.parametrize("name,message", [
    ("crash.dng", "decoder crashed"),  # the child dies: a fresh one takes the next file
    ("odd.dng", "cannot be sent from the isolated decoder"),  # its answer cannot be pickled: the child goes on
])
def test_a_file_the_child_cannot_answer_is_that_files_error_and_the_next_file_still_reads(
        burst, crashing_reader, tmp_path, name, message):
    bad = tmp_path / name
    bad.write_bytes(open(burst[0], "rb").read())
    reader = IsolatedReader(read=crashing_reader)
    try:
        with pytest.raises(InputError, match=message) as err:
            reader(str(bad))
        assert err.value.path == str(bad)
        assert reader(burst[1]).pixels.shape == (48, 64)
    finally:
        reader.close()


def test_input_errors_cross_the_process_boundary(tmp_path):
    bad = tmp_path / "text.dng"
    bad.write_text("not a raw\n")
    with pytest.raises(InputError) as err:
        list(read_burst([str(bad)], isolate=True))
    assert err.value.path == str(bad) and err.value.reason

