"""The console script ``ptc.entry.run`` ends the process without the interpreter's teardown: the exit
status, the one-line errors and every byte of the output must be what the normal exit gives."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DEMO = sorted(str(p) for p in (ROOT / "fixtures" / "demo").glob("*.dng"))[:3]
ENTRY = [sys.executable, "-c", "from ptc.entry import run; run()"]
CLICK = [sys.executable, "-c", "from ptc.cli import main; main()"]


def _run(command, *args, **kwargs):
    return subprocess.run(command + [str(a) for a in args], capture_output=True, timeout=120, **kwargs)


@pytest.mark.parametrize("args, status", [(["--version"], 0), (["fit"], 2), (["fit", "/nonexistent.dng", "/x.dng"], 2),
                                          (["no-such-command"], 2)])
def test_the_status_and_messages_are_the_normal_exits(args, status):
    fast, normal = _run(ENTRY, *args), _run(CLICK, *args)
    assert fast.returncode == normal.returncode == status
    assert (fast.stdout, fast.stderr) == (normal.stdout, normal.stderr)


def test_the_whole_result_reaches_a_pipe(tmp_path):
    """A ~100 kB JSON result on stdout is flushed in full before the process ends."""
    fast = _run(ENTRY, "fit", *DEMO, "--json", "-q")
    assert fast.returncode == 0 and fast.stderr == b""
    assert json.loads(fast.stdout)["schema"] == "ptc.fit/1"
    assert len(fast.stdout) > 50_000


def test_a_reader_that_stops_early_gets_no_traceback():
    """``ptc fit --json | head -c 10``: the closed pipe ends the run quietly."""
    proc = subprocess.Popen(ENTRY + ["fit", *DEMO, "--json", "-q"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.read(10)
    proc.stdout.close()
    assert b"Traceback" not in proc.stderr.read()
    proc.wait(timeout=120)


def test_a_kernel_load_still_running_is_waited_for(monkeypatch):
    """A first run compiles the kernels into numba's cache in daemon threads: the process waits for them
    before it ends, or no later run would find them cached."""
    import types

    from ptc import entry

    finished = []
    running = types.SimpleNamespace(still_loading=lambda: True, finish_loading=lambda: finished.append("running"))
    done = types.SimpleNamespace(still_loading=lambda: False, finish_loading=lambda: finished.append("done"))
    monkeypatch.setitem(sys.modules, "fake_running", running)
    monkeypatch.setitem(sys.modules, "fake_done", done)
    monkeypatch.setattr(entry, "KERNEL_LOADERS", ("fake_running", "fake_done", "not_imported"))
    entry.finish_kernel_loads()
    assert finished == ["running", "done"]  # each started load is joined (a finished one returns at once)
    finished.clear()
    monkeypatch.setattr(entry, "KERNEL_LOADERS", ("fake_done",))
    entry.finish_kernel_loads()
    assert finished == []
