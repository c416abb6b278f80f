"""Hostile outputs and careless hands (issue 13): what ptc writes, and what it must never touch.

Only regular files are replaced (devices, FIFOs, symbolic links refused even with --force); an output
never replaces an input; temporary names fit NAME_MAX; an unwritable folder is found before the run;
SIGTERM/SIGHUP clean up like Ctrl-C (isolated decoders included); a failed report leaves no folder;
malformed result JSON is bad input (exit 2) for every command reading it; compare fails closed; CSV
cells cannot be formulas; Python warnings never reach stderr.
"""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest
from bursts import write_burst as _burst
from click.testing import CliRunner

from ptc.cli import main
from ptc.core.atomic import check_target, temp_prefix, write_atomically
from ptc.core.errors import InputError

CLI = [sys.executable, "-c", "from ptc.cli import main; main()"]
BASELINE = Path(__file__).resolve().parents[1] / "fixtures" / "baselines" / "demo.json"




def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def _one_error_line(run, code=2) -> str:
    assert run.exit_code == code, run.output
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ptc: error: "), run.stderr
    return lines[0]


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.rglob("*") if p.name.endswith(".tmp") or ".tmp" in p.name)


# --- 1. only regular files are replaced -------------------------------------------------------

def _special_targets(tmp_path: Path) -> dict[str, Path]:
    """A character device (a copy of /dev/null's numbers), a FIFO, a symlink to a file, a symlink to
    /proc/self/fd/1 and a dangling symlink, each where an output would go."""
    targets = {}
    device = tmp_path / "null-device"
    os.mknod(device, stat.S_IFCHR | 0o666, os.makedev(1, 3))
    targets["device"] = device
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    targets["fifo"] = fifo
    real = tmp_path / "real.json"
    real.write_text("keep me")
    for name, where in (("link-to-file", real), ("link-to-stdout", Path("/proc/self/fd/1")),
                        ("dangling-link", tmp_path / "nowhere")):
        link = tmp_path / name
        link.symlink_to(where)
        targets[name] = link
    return targets


def test_special_files_are_never_replaced_even_with_force(tmp_path):
    for kind, target in _special_targets(tmp_path).items():
        before = os.lstat(target)
        with pytest.raises(InputError, match="not a regular file"):
            write_atomically(target, "{}", force=True)
        after = os.lstat(target)
        assert (after.st_mode, after.st_ino) == (before.st_mode, before.st_ino), kind
    assert (tmp_path / "real.json").read_text() == "keep me"
    assert _leftovers(tmp_path) == []


@pytest.mark.parametrize("option", ["-o", "--defects-csv"])
def test_cli_refuses_special_output_targets_before_reading(tmp_path, option):
    burst = _burst(tmp_path / "burst")
    for kind, target in _special_targets(tmp_path).items():
        line = _one_error_line(_run("fit", *burst, option, target, "--force", "-q"))
        assert f"{target}: exists and is a" in line and "not a regular file" in line, (kind, line)
        assert not stat.S_ISREG(os.lstat(target).st_mode)


def test_simulate_and_export_refuse_a_device_target(tmp_path):
    device = tmp_path / "dev"
    os.mknod(device, stat.S_IFCHR | 0o666, os.makedev(1, 3))
    line = _one_error_line(_run("export", BASELINE, "--csv", "-o", device, "--force"))
    assert "character device" in line
    assert stat.S_ISCHR(os.lstat(device).st_mode)


# --- 6. an output never replaces an input; two outputs never collide -----------------------------

def test_output_naming_an_input_frame_is_refused_with_force(tmp_path):
    burst = _burst(tmp_path)
    raw = burst[0].read_bytes()
    hard = tmp_path / "hard.dng"
    os.link(burst[1], hard)
    for target in (burst[0], tmp_path / "." / burst[0].name, hard):
        line = _one_error_line(_run("fit", *burst, "-o", target, "--force", "-q"))
        assert "is one of the inputs" in line
    assert burst[0].read_bytes() == raw
    line = _one_error_line(_run("fit", *burst[:3], "--defects-csv", burst[3], "--force", "-q", "--dark", burst[3]))
    assert "is one of the inputs" in line


def test_two_outputs_with_one_name_are_refused(tmp_path):
    burst = _burst(tmp_path)
    out = tmp_path / "out.json"
    line = _one_error_line(_run("fit", *burst, "-o", out, "--defects-csv", out, "-q"))
    assert "is also the output" in line
    assert not out.exists()


def test_report_and_export_never_replace_their_input(tmp_path):
    result = tmp_path / "result.json"
    result.write_bytes(BASELINE.read_bytes())
    line = _one_error_line(_run("export", result, "--summary-csv", "-o", result, "--force"))
    assert "is one of the inputs" in line
    assert result.read_bytes() == BASELINE.read_bytes()


def test_calibrate_lights_with_one_name_in_two_folders_are_refused_before_any_output(tmp_path):
    import numpy as np
    from astropy.io import fits

    data = np.full((32, 48), 100, dtype=np.uint16)
    dark = tmp_path / "dark.fits"
    fits.PrimaryHDU(np.zeros((32, 48), dtype=np.float32)).writeto(dark)
    lights = []
    for folder in ("night1", "night2"):
        (tmp_path / folder).mkdir()
        hdu = fits.PrimaryHDU(data)
        hdu.header["EXPTIME"] = 1.0
        hdu.writeto(tmp_path / folder / "light_001.fits")
        lights.append(tmp_path / folder / "light_001.fits")
    out = tmp_path / "out"
    line = _one_error_line(_run("calibrate", *lights, "--dark", dark, "-o", out, "--force"))
    assert "light_001_cal.fits would overwrite that of" in line
    assert not out.exists() or not any(out.iterdir())


# --- 14. temporary names, unwritable folders ---------------------------------------------------

def test_a_245_character_output_name_is_written(tmp_path):
    name = "r" * 240 + ".json"
    assert len(name) == 245
    write_atomically(tmp_path / name, "{}")
    assert (tmp_path / name).read_text() == "{}"
    assert len(os.fsencode(temp_prefix(name))) + len("XXXXXXXX.tmp") <= 255  # mkstemp adds 8 + suffix
    burst = _burst(tmp_path / "b")
    run = _run("fit", *burst, "-o", tmp_path / ("s" * 240 + ".json"), "-q")
    assert run.exit_code == 0, run.stderr


def test_an_unwritable_output_folder_is_found_before_any_frame_is_read(tmp_path, monkeypatch):
    burst = _burst(tmp_path)
    missing_frame = tmp_path / "not-there.dng"
    real_open = os.open

    def refuse_temporary_files(path, *args, **kwargs):  # root writes anywhere: refuse ptc's temporary files
        if str(path).endswith(".tmp"):
            raise PermissionError(13, "Permission denied")
        return real_open(path, *args, **kwargs)

    monkeypatch.setattr(os, "open", refuse_temporary_files)
    line = _one_error_line(_run("fit", *burst, missing_frame, "-o", tmp_path / "out.json", "-q"))
    assert "out.json: cannot write here: Permission denied" in line


def test_read_only_file_system_is_found_before_the_run(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(folder)]).returncode != 0:
        pytest.fail("this test needs to mount a read-only tmpfs (runs as root)")
    try:
        with pytest.raises(InputError, match="Read-only file system"):
            check_target(folder / "out.json")
    finally:
        subprocess.run(["umount", str(folder)], check=True)


def test_disk_full_while_writing_is_one_line_exit_2_and_nothing_partial(tmp_path, monkeypatch):
    import errno

    burst = _burst(tmp_path)
    real_fdopen = os.fdopen

    class Full:
        def __init__(self, handle):
            self.handle = handle

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.handle.close()

        def write(self, data):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fdopen", lambda fd, *a, **k: Full(real_fdopen(fd, *a, **k)))
    line = _one_error_line(_run("fit", *burst, "-o", tmp_path / "out.json", "-q"))
    assert "No space left on device" in line
    assert not (tmp_path / "out.json").exists() and _leftovers(tmp_path) == []


# --- 10. SIGTERM and SIGHUP clean up like Ctrl-C --------------------------------------------------

def _wait_for(predicate, timeout=30.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.05)
    return False


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP])
def test_sigterm_and_sighup_during_simulate_leave_no_temporary_file(tmp_path, signum):
    out = tmp_path / "sim"
    proc = subprocess.Popen(CLI + ["simulate", "phone-base", "-o", str(out), "--frames", "400", "--width", "256",
                                   "--height", "192"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert _wait_for(lambda: out.is_dir() and len(list(out.glob("*.dng"))) >= 2), proc.communicate(timeout=60)
    proc.send_signal(signum)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signum, stderr
    assert stderr.strip().splitlines() == [f"ptc: error: terminated by {signal.Signals(signum).name}"]
    assert [p.name for p in out.iterdir() if not p.name.endswith(".dng")] == []  # no .tmp, no partial


def _children(pid: int) -> set[int]:
    found = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            found |= {int(c) for c in (task / "children").read_text().split()}
        except OSError:
            pass
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_sigterm_to_an_isolated_run_stops_its_decoder_and_resource_tracker(tmp_path):
    burst = _burst(tmp_path, n=60, width=256, height=192)
    proc = subprocess.Popen(CLI + ["fit", *map(str, burst), "--isolate", "-q", "-o", str(tmp_path / "o.json")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert _wait_for(lambda: len(_children(proc.pid)) >= 2), "no isolated decoder started"
    time.sleep(0.5)
    children = _children(proc.pid)
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 143, stderr
    assert stderr.strip().splitlines() == ["ptc: error: terminated by SIGTERM"]
    assert _wait_for(lambda: not any(_alive(c) for c in children), timeout=10), \
        [c for c in children if _alive(c)]
    assert not (tmp_path / "o.json").exists() and _leftovers(tmp_path) == []


# --- 2. --isolate also covers the metadata read for a mixed-settings message ----------------------

def test_isolate_reads_metadata_of_mixed_groups_in_the_child(tmp_path, monkeypatch):
    import ptc.ingest.raw as raw

    first = _burst(tmp_path / "a", n=2)
    other = _burst(tmp_path / "b", n=2, width=96, height=128, prefix="g")

    def no_libraw_here(*args, **kwargs):
        raise AssertionError("LibRaw was called in the parent process despite --isolate")

    monkeypatch.setattr(raw, "opened", no_libraw_here)
    line = _one_error_line(_run("fit", *first, *other, "--isolate", "-q"))
    assert "mixed settings" in line


# --- 11. a failed report leaves nothing ----------------------------------------------------------

def test_a_report_that_fails_half_way_leaves_no_folder(tmp_path, monkeypatch):
    import ptc.report.html as html

    def broken(*args, **kwargs):
        raise RuntimeError("drawing failed")

    monkeypatch.setattr(html, "render_html", broken)
    out = tmp_path / "report"
    run = _run("report", BASELINE, "-o", out)
    assert run.exit_code == 1
    assert not out.exists() and os.listdir(tmp_path) == []


def test_a_report_into_a_non_empty_folder_keeps_other_files_and_leaves_no_staging(tmp_path):
    out = tmp_path / "report"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    run = _run("report", BASELINE, "-o", out, "--force")
    assert run.exit_code == 0, run.stderr
    assert (out / "notes.txt").read_text() == "mine" and (out / "index.html").is_file()
    assert sorted(os.listdir(tmp_path)) == ["report"]
    assert oct(out.stat().st_mode & 0o777) != oct(0o700)


# --- 9, 14. malformed result JSON is bad input for every command that reads it --------------------

def _malformed(tmp_path: Path) -> dict[str, Path]:
    good = json.loads(BASELINE.read_text())
    cases = {}

    def case(name, document=None, text=None):
        path = tmp_path / f"{name}.json"
        path.write_text(text if text is not None else json.dumps(document))
        cases[name] = path

    wrong = json.loads(json.dumps(good))
    wrong["summary"]["gain_e_per_dn"]["value"] = "1.9"
    case("string-value", wrong)
    wrong = json.loads(json.dumps(good))
    wrong["channels"][0]["points"][0] = [1, 2, 3]
    case("point-list", wrong)
    wrong = json.loads(json.dumps(good))
    wrong["inputs"]["width"] = "wide"
    case("width-text", wrong)
    wrong = json.loads(json.dumps(good))
    del wrong["summary"]["gain_e_per_dn"]["unit"]
    case("missing-unit", wrong)
    wrong = json.loads(json.dumps(good))
    wrong["summary"] = []
    case("summary-list", wrong)
    wrong = json.loads(json.dumps(good))
    wrong["summary"]["gain_e_per_dn"]["value"] = float("nan")
    case("nan", text=json.dumps(wrong))
    wrong["summary"]["gain_e_per_dn"]["value"] = 1e999
    case("infinite", text=json.dumps(wrong).replace("Infinity", "1e999"))
    case("deep", text='{"schema": "ptc.fit/1", "summary": ' + "[" * 200_000 + "]" * 200_000 + "}")
    # found by the 10-minute fuzz run: numbers that are finite but no figure can be (plots overflowed,
    # the budget divided by zero: exit 1)
    wrong = json.loads(json.dumps(good))
    wrong["channels"][0]["points"][0]["signal_dn"] = 1e308
    case("huge-signal", wrong)
    wrong = json.loads(json.dumps(good))
    wrong["summary"]["gain_e_per_dn"]["value"] = 1e-320
    case("subnormal-gain", wrong)
    wrong = json.loads(json.dumps(good))
    wrong["channels"][0]["points"][0]["n_pixels"] = 10 ** 30
    case("huge-count", wrong)
    wrong = json.loads(json.dumps(good))
    wrong["parameters"] = {"a": {"b": {"c": {"d": {"e": {"f": {"g": {}}}}}}}}
    node = wrong["parameters"]
    for _ in range(900):
        node["n"] = {}
        node = node["n"]
    case("deep-parameters", wrong)
    return cases


@pytest.mark.parametrize("command", ["report", "budget", "compare", "export-csv", "export-summary", "export-darktable"])
def test_malformed_result_json_is_exit_2_one_line(tmp_path, command):
    for name, path in _malformed(tmp_path).items():
        if command == "compare" and name in ("width-text", "point-list", "huge-signal", "huge-count"):  # figures only
            continue  # compare reads the figures only
        args = {"report": ["report", path, "-o", tmp_path / f"r-{name}"], "budget": ["budget", path],
                "compare": ["compare", BASELINE, path], "export-csv": ["export", path, "--csv"],
                "export-summary": ["export", path, "--summary-csv"],
                "export-darktable": ["export", path, "--darktable"]}[command]
        run = _run(*args)
        line = _one_error_line(run)
        assert str(path) in line, (name, line)
        assert not (tmp_path / f"r-{name}").exists()


def test_compare_fails_closed_on_results_without_figures(tmp_path):
    empty = tmp_path / "empty.json"
    empty.write_text(json.dumps({"schema": "ptc.fit/1", "summary": {}, "channels": []}))
    line = _one_error_line(_run("compare", empty, empty))
    assert "nothing to compare" in line
    only = tmp_path / "only.json"
    only.write_text(json.dumps({"schema": "ptc.fit/1", "channels": [],
                                "summary": {"x_dn": {"value": 1.0, "stderr": 0.1, "unit": "DN"}}}))
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"schema": "ptc.fit/1", "channels": [],
                                 "summary": {"y_dn": {"value": 1.0, "stderr": 0.1, "unit": "DN"}}}))
    line = _one_error_line(_run("compare", only, other))
    assert "no figure in common" in line


def test_a_fifo_as_the_result_json_does_not_hang(tmp_path):
    fifo = tmp_path / "result.json"
    os.mkfifo(fifo)
    for args in (["report", fifo, "-o", tmp_path / "r"], ["budget", fifo], ["compare", fifo, fifo],
                 ["export", fifo, "--csv"]):
        proc = subprocess.run(CLI + list(map(str, args)), capture_output=True, text=True, timeout=30)
        assert proc.returncode == 2 and "not a regular file" in proc.stderr, proc.stderr


# --- 14. CSV cells cannot be formulas ----------------------------------------------------------

def test_csv_exports_neutralise_formulas(tmp_path):
    document = json.loads(BASELINE.read_text())
    document["channels"][0]["name"] = "=cmd|' /C calc'!A0"
    document["channels"][1]["name"] = "@SUM(A1:A9)"
    document["summary"]["gain_e_per_dn"]["flags"] = ["+HYPERLINK(\"http://x\")"]
    path = tmp_path / "evil.json"
    path.write_text(json.dumps(document))
    for option in ("--csv", "--summary-csv"):
        run = _run("export", path, option)
        assert run.exit_code == 0, run.stderr
        cells = [cell for line in run.stdout.splitlines() for cell in line.split(",")]
        assert not any(c.lstrip('"').startswith(("=", "@", "+")) for c in cells), run.stdout
        assert "'=cmd|" in run.stdout and "'@SUM" in run.stdout
    numbers = _run("export", BASELINE, "--csv").stdout
    assert "'" not in numbers  # numbers (negative ones too) are left alone


# --- 14. option values that would be recorded wrongly -------------------------------------------

@pytest.mark.parametrize("option, value", [("--exposure", "-5"), ("--exposure", "nan"), ("--exposure", "inf"),
                                           ("--exposure", "0"), ("--white", "nan"), ("--black", "-1"),
                                           ("--black", "nan")])
def test_override_values_must_be_finite_and_in_range(tmp_path, option, value):
    burst = _burst(tmp_path)
    out = tmp_path / "out.json"
    run = _run("fit", *burst, option, value, "-o", out, "-q")
    assert run.exit_code == 2 and "Traceback" not in run.stderr
    assert not out.exists()


# --- 14. Python warnings never reach stderr ------------------------------------------------------

def test_python_warnings_do_not_reach_stderr(tmp_path, monkeypatch):
    import ptc.report.text as report_text

    burst = _burst(tmp_path)
    real = report_text.full_report

    def warning_report(result):
        warnings.warn("invalid value encountered in matmul", RuntimeWarning, stacklevel=1)
        warnings.warn("a UserWarning from a library", UserWarning, stacklevel=1)
        return real(result)

    monkeypatch.setattr(report_text, "full_report", warning_report)
    run = _run("fit", *burst, "-q")
    assert run.exit_code == 0
    assert "Warning" not in run.stderr and run.stderr == ""


def test_skip_bad_with_every_file_bad_names_the_files(tmp_path):
    bad = []
    for i in range(3):
        path = tmp_path / f"bad{i}.dng"
        path.write_bytes(b"\x00" * (100 + i))
        bad.append(path)
    line = _one_error_line(_run("fit", *bad, "--skip-bad", "-q"))
    assert all(p.name in line for p in bad), line


def test_a_result_without_optional_channel_keys_is_reported(tmp_path):
    """A channel without n_pixels (optional in the schema) and a fit without χ² or range ends: the HTML
    report said KeyError/TypeError (exit 1); it now shows a dash."""
    data = json.loads(Path(BASELINE).read_text())
    for channel in data["channels"]:
        channel.pop("n_pixels", None)
    data["channels"][0]["fit"]["chi2"] = None
    data["channels"][0]["fit"]["signal_range_dn"] = [None, 100.0]
    path = tmp_path / "optional.json"
    path.write_text(json.dumps(data))
    run = _run("report", path, "-o", tmp_path / "r")
    assert run.exit_code == 0, run.output
    assert "–" in (tmp_path / "r" / "index.html").read_text()



def test_a_point_with_a_zero_error_is_drawn_without_a_warning():
    """The fuzz runs' 'warned' cases: a variance_stderr_dn2 of 0 divided by zero in the residual panel, a
    negative slope took the square root of a negative model variance, control characters in a channel or
    camera name reached the figure text."""
    from ptc.report.plots import render_plots

    data = json.loads(Path(BASELINE).read_text())
    data["channels"][1]["points"][1]["variance_stderr_dn2"] = 0
    data["channels"][0]["fit"]["a"] = -1.0  # a negative model variance: sqrt of a negative on the PTC
    data["channels"][3]["name"] = "\x1b]0;pwned\x07\nx"  # matplotlib warned: glyphs 27 and 7 missing
    data["inputs"]["camera"] = "Cam\x1b[31m"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert render_plots(data, "svg")


def test_a_signal_at_any_point_of_a_write_leaves_no_temporary_file(tmp_path, monkeypatch):
    """mkstemp created the file before its caller knew the name: a SIGTERM in between (seen once in CI under
    load, `.frame_0008.dng.*.tmp` left by `ptc simulate`) could not be cleaned up. The name now comes first."""
    import ptc.core.atomic as atomic

    real_open = os.open

    def interrupted_after_creating(path, *args, **kwargs):
        fd = real_open(path, *args, **kwargs)
        if str(path).endswith(".tmp"):
            os.close(fd)
            raise KeyboardInterrupt  # what ptc.interrupt raises for SIGINT/SIGTERM/SIGHUP
        return fd

    monkeypatch.setattr(os, "open", interrupted_after_creating)
    with pytest.raises(KeyboardInterrupt):
        atomic.write_atomically(tmp_path / "out.json", "{}")
    assert list(tmp_path.iterdir()) == []

