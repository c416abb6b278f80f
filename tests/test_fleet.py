"""ptc fleet: units on a real Dask cluster give `ptc fit`'s results bit for bit; mergeable burst parts;
manifests; the fleet summary; a bad unit fails alone; a killed worker costs a retry; Dask stays optional."""

import dataclasses
import json
import logging
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from ptc.accumulate.burst import BurstAccumulator, BurstPart, accumulate, burst_statistics
from ptc.accumulate.moments import FloatMoments
from ptc.characterize import fleet
from ptc.characterize.burst import Parameters, characterize_burst
from ptc.cli import main
from ptc.core.errors import InputError
from ptc.core.frame import Frame
from ptc.ingest import Overrides
from ptc.simulate import load_profile, simulate_burst, write_dng
from ptc.simulate.motion import handheld_burst
from ptc.simulate.profiles import resized

N_FRAMES = 7


def _write(folder: Path, frames, prefix="frame") -> list[str]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, frame in enumerate(frames):
        path = folder / f"{prefix}_{i:04d}.dng"
        write_dng(path, frame.pixels, frame.info, force=True)
        paths.append(str(path))
    return paths


def _static(profile: str, seed: int, width=128, height=96, n=N_FRAMES, **changes):
    sensor = dataclasses.replace(resized(load_profile(profile), width, height), **changes)
    frames, _ = simulate_burst(sensor, "ramp", n, seed, 0.0)
    return list(frames)


def _fit_json(paths: list[str]) -> dict:
    """What `ptc fit --json PATHS` prints, as data."""
    run = CliRunner().invoke(main, ["fit", "--json", "-q", *paths], catch_exceptions=False)
    assert run.exit_code == 0, run.output
    return json.loads(run.stdout)


@pytest.fixture(scope="module")
def units(tmp_path_factory):
    """Five unit folders: three sensors at three ISOs, a handheld burst (aligned, pass 2), a camera at two
    ISOs (two groups); and one whose fourth frame is truncated. Each unit's groups: their files."""
    root = tmp_path_factory.mktemp("fleet")
    groups = {
        "phone50": [_write(root / "phone50", _static("phone-base", 1))],
        "fullframe100": [_write(root / "fullframe100", _static("fullframe-base", 2))],
        "fullframe6400": [_write(root / "fullframe6400", _static("fullframe-high-iso", 3))],
    }
    burst, _ = handheld_burst(resized(load_profile("fullframe-base"), 320, 240), n_frames=6, seed=4, max_shift=5.0,
                              object_fraction=0.0)
    groups["handheld"] = [_write(root / "handheld", [burst[i] for i in range(6)])]
    groups["two-iso"] = [_write(root / "two-iso", _static("phone-base", 5, n=5), "a"),
                         _write(root / "two-iso", _static("phone-high-iso", 6, n=5), "b")]
    sweep = _write(root / "sweep", _static("phone-base", 8, n=5), "a") + \
        _write(root / "sweep", _static("phone-base", 9, n=5, iso=200, gain_e_per_dn=0.5), "b")
    (root / "phone50" / "truth.json").write_text("{}")  # a note: ignored, not a frame
    bad = _write(root / "broken", _static("phone-base", 7))
    Path(bad[3]).write_bytes(Path(bad[3]).read_bytes()[:3000])
    return root, groups, bad, sweep


@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None, silence_logs=logging.ERROR) as local:
        yield local


def _invoke_fleet(*args):
    return CliRunner().invoke(main, ["fleet", *map(str, args)], catch_exceptions=False)


# --- parts merge exactly -------------------------------------------------------------------------------

def _frames(profile="phone-base", seed=0, n=9):
    return _static(profile, seed, 128, 96, n)


@pytest.mark.parametrize("splits", [(), (2,), (2, 5), (3, 5, 6), (2, 3, 4, 5, 6, 7, 8)])
def test_parts_merged_in_order_are_the_one_pass_burst_bit_for_bit(splits):
    frames = _frames()
    whole = accumulate(frames)
    head = BurstAccumulator()
    head.add(frames[0])
    cuts = [1, *splits, len(frames)]
    parts = []
    for k, (lo, hi) in enumerate(zip(cuts[:-1], cuts[1:])):
        part = BurstAccumulator.following(head.head, with_first=k == 0)
        for frame in frames[lo:hi]:
            part.add(frame)
        parts.append(part)
    merged = parts[0].part()
    for part in parts[1:]:
        merged.merge(part.part())
    split = burst_statistics(head.head, merged)
    assert split.paths == whole.paths
    np.testing.assert_array_equal(split.frame_signal_dn, whole.frame_signal_dn)
    np.testing.assert_array_equal(split.moments.sum_x, whole.moments.sum_x)
    np.testing.assert_array_equal(split.moments.sum_x2, whole.moments.sum_x2)
    assert characterize_burst(split).to_dict() == characterize_burst(whole).to_dict()


def test_float_parts_refuse_to_merge():
    frames = [Frame(f.info, f.pixels.astype(np.float32)) for f in _frames(n=3)]
    accumulator = BurstAccumulator()
    accumulator.add(frames[0])
    assert isinstance(accumulator.moments, FloatMoments)
    with pytest.raises(ValueError, match="bit-exactly"):
        accumulator.part().merge(BurstPart(accumulator.moments, [], []))


def test_chunks_cover_every_frame_once_in_order():
    paths = tuple(f"f{i}" for i in range(11))
    for size in (1, 2, 4, 10, 11, 50):
        chunks = fleet.chunks_of(paths, size)
        assert (paths[0],) + sum(chunks, ()) == paths
        assert all(len(c) == size for c in chunks[1:-1]) and len(chunks[0]) == min(size - 1, 10)


def test_auto_split_keeps_the_workers_busy_with_few_tasks():
    auto, four = fleet.FleetParameters(), fleet.FleetParameters(frames_per_task=4)
    assert fleet.task_frames(16, 4, 2, auto) == 16  # 4 units on 2 threads: one task per burst
    assert fleet.task_frames(16, 1, 2, auto) == 8  # 1 unit on 2 threads: two halves
    assert fleet.task_frames(17, 1, 8, auto) == 3  # 1 unit on 8 threads: chunks of 3 frames
    assert fleet.task_frames(16, 1, 8, four) == 4  # given: as given


# --- units and manifests ---------------------------------------------------------------------------------

def test_folders_and_manifests_give_units(tmp_path):
    (tmp_path / "camA").mkdir()
    csv_manifest = tmp_path / "line.csv"
    csv_manifest.write_text("unit,file,serial,temperature_c\nS1,s1/a.dng,001,25\nS1,s1/b.dng,001,\nS2,/abs/c.dng,002,31\n")
    json_manifest = tmp_path / "lab.json"
    json_manifest.write_text(json.dumps({"units": [{"unit": "M", "files": ["m"], "serial": "x9"}]}))
    units = fleet.units_from([str(tmp_path / "camA"), str(csv_manifest), str(json_manifest)])
    assert [u.name for u in units] == ["camA", "S1", "S2", "M"]
    assert units[0].files is None and units[0].path == str(tmp_path / "camA")
    assert units[1].files == (str(tmp_path / "s1/a.dng"), str(tmp_path / "s1/b.dng"))
    assert units[1].metadata == {"serial": "001", "temperature_c": "25"}
    assert units[2].files == ("/abs/c.dng",) and units[3].metadata == {"serial": "x9"}


@pytest.mark.parametrize("text, name, reason", [
    ("unit,path\nA,a.dng\n", "m.csv", "columns unit and file"),
    ("unit,file,serial\nA,a.dng,1\nA,b.dng,2\n", "m.csv", "two values of serial"),
    ("{not json", "m.json", "not valid JSON"),
    ('{"units": [{"unit": "A"}]}', "m.json", "JSON manifest is"),
    ('{"units": [{"unit": "A", "files": []}]}', "m.json", "lists no files"),
])
def test_bad_manifests_are_named(tmp_path, text, name, reason):
    (tmp_path / name).write_text(text)
    with pytest.raises(InputError, match=reason):
        fleet.units_from([str(tmp_path / name)])


def test_a_unit_name_twice_and_a_missing_unit_are_refused(tmp_path):
    (tmp_path / "a").mkdir()
    with pytest.raises(InputError, match="given twice"):
        fleet.units_from([str(tmp_path / "a"), str(tmp_path / "a")])
    with pytest.raises(InputError, match="no such folder"):
        fleet.units_from([str(tmp_path / "missing")])


def test_plan_groups_by_settings_ignores_notes_and_fails_on_a_stranger(tmp_path):
    a = _write(tmp_path / "u", _static("phone-base", 1, n=3), "a")
    b = _write(tmp_path / "u", _static("phone-high-iso", 2, n=2), "b")
    (tmp_path / "u" / "truth.json").write_text("{}")
    plan = fleet.plan_unit(fleet.units_from([str(tmp_path / "u")])[0])
    assert plan.failure is None and plan.ignored == (str(tmp_path / "u" / "truth.json"),)
    assert [job.paths for job in plan.jobs] == [tuple(a), tuple(b)]
    c = _write(tmp_path / "u", _static("phone-base", 3, n=2, exposure_s=0.02), "c")  # a's settings, another exposure
    series = fleet.plan_unit(fleet.units_from([str(tmp_path / "u")])[0])
    assert [(job.kind, job.paths) for job in series.jobs] == [("whole", tuple(a + c)), ("burst", tuple(b))]
    (tmp_path / "u" / "stray.bin").write_bytes(b"\0" * 100)
    failed = fleet.plan_unit(fleet.units_from([str(tmp_path / "u")])[0])
    assert failed.jobs == () and "stray.bin" in failed.failure.message


def test_a_burst_over_the_workers_memory_fails_its_unit_in_the_plan(tmp_path):
    """--max-memory (or a worker's own limits) below a burst's estimated run fails the unit when it is
    planned, before a frame is decoded, with the figures (issue 13, problem 8)."""
    _write(tmp_path / "u", _static("phone-base", 1, n=3), "a")
    unit = fleet.units_from([str(tmp_path / "u")])[0]
    assert fleet.plan_unit(unit, params=Parameters(max_memory_bytes=1 << 30)).failure is None
    failed = fleet.plan_unit(unit, params=Parameters(max_memory_bytes=100_000))
    assert failed.jobs == () and "needs about" in failed.failure.message
    assert "(--max-memory 0.0954 MiB)" in failed.failure.message


# --- the summary ------------------------------------------------------------------------------------------

def _record(unit, gain, iso=100, error=None):
    result = {"inputs": {"iso": iso}, "summary": {"gain_e_per_dn": {"value": gain, "stderr": 0.01, "unit": "e-/DN"}}}
    return fleet.UnitRecord(unit, unit, {}, [], [] if error else [result], error)


def test_summary_median_spread_extremes_and_outliers():
    gains = [2.00, 2.02, 1.98, 2.01, 1.99, 2.60]
    records = [_record(f"u{i}", g) for i, g in enumerate(gains)] + [_record("u9", 5.0, iso=800), _record("bad", 0, error="x")]
    summary = fleet.fleet_summary(records)
    at100, at800 = summary["figures"]
    assert (at100["iso"], at100["n_units"], at800["n_units"]) == (100, 6, 1)
    assert at100["median"] == pytest.approx(np.median(gains))
    mad = np.median(np.abs(np.array(gains) - np.median(gains)))
    assert at100["robust_sigma"] == pytest.approx(1.4826 * mad)
    assert at100["min"] == {"value": 1.98, "unit": "u2"} and at100["max"] == {"value": 2.60, "unit": "u5"}
    assert [o["unit"] for o in at100["outliers"]] == ["u5"] and at100["outliers"][0]["robust_sigmas"] > 4
    assert at800["robust_sigma"] is None and at800["outliers"] == []  # one unit: no spread
    assert summary["units_failed"] == ["bad"]


def test_identical_units_have_no_outliers():
    summary = fleet.fleet_summary([_record(f"u{i}", 2.0) for i in range(4)])
    assert summary["figures"][0]["robust_sigma"] == 0 and summary["figures"][0]["outliers"] == []


HOSTILE = "unit\x1b]0;owned\x07\x1b[31m\nptc: error: forged\r\u202e"


def _assert_escaped(text: str) -> None:
    assert not any(c in text for c in "\x1b\x07\r\u202e"), repr(text)
    assert "\nptc: error: forged" not in text and "\\x1b]0;owned\\x07" in text


def test_fleet_console_table_and_progress_escape_unit_names_and_errors():
    """Control characters in unit names (folders, manifest entries) and in errors (file names): escaped in
    the console table and the progress lines (issue 13, problem 4); the JSON keeps them exactly."""
    from ptc.cli.fleet import progress_printer
    from ptc.report.fleet import fleet_text

    records = [_record(f"{HOSTILE}{i}", g) for i, g in enumerate([2.0, 2.01, 1.99, 2.0, 2.6])]
    records.append(_record(f"bad{HOSTILE}", 0, error=f"{HOSTILE}.dng: not a raw file"))
    document = fleet.fleet_document(records, {"name": "dask", "workers": 1})
    text = fleet_text(document)
    _assert_escaped(text)
    assert "(+" in text and "σ)" in text  # the outlier (a hostile name) is listed, escaped
    assert json.loads(json.dumps(document))["units"][0]["unit"] == f"{HOSTILE}0"

    class Bar:
        total = n = 0

        def set_postfix_str(self, text):
            pass

    lines: list[str] = []
    progress_printer(lines.append, Bar())(fleet.Progress(6, 6, 60, 60), records[-1])
    assert len(lines) == 1
    _assert_escaped(lines[0])


# --- Dask is optional -----------------------------------------------------------------------------------

def _python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                          cwd=Path(__file__).parent.parent)


def test_single_machine_commands_never_import_dask(tmp_path):
    paths = _write(tmp_path, _static("phone-base", 0, n=3))
    code = f"""
import importlib, pkgutil, sys
import ptc
from ptc.cli import main
for name in ("fit", "info"):
    args = [name, "-q", *{paths!r}] if name == "fit" else [name, {paths[0]!r}]
    try:
        main(args, standalone_mode=False)
    except SystemExit:
        pass
for module in pkgutil.walk_packages(ptc.__path__, "ptc."):
    if module.name != "ptc.cli.fleet":
        importlib.import_module(module.name)
loaded = sorted(m for m in sys.modules if m.split(".")[0] in ("dask", "distributed"))
print("LOADED", loaded)
"""
    run = _python(code)
    assert run.returncode == 0, run.stderr
    assert "LOADED []" in run.stdout


def test_without_dask_fleet_says_how_to_get_it(tmp_path):
    code = f"""
import sys
sys.modules["dask"] = sys.modules["distributed"] = None  # as if not installed
from ptc.cli import main
main(["fleet", {str(tmp_path)!r}])
"""
    run = _python(code)
    assert run.returncode == 2
    assert run.stderr.strip().splitlines() == [
        "ptc: error: ptc fleet needs Dask distributed, which is not installed: pip install 'ptc[fleet]' "
        "(or pip install 'dask[distributed]')"]


# --- on a real cluster ----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def references(units):
    """`ptc fit --json` on each group of each unit, alone, in this process."""
    _, groups, _, _ = units
    return {name: [_fit_json(paths) for paths in files] for name, files in groups.items()}


@pytest.mark.slow
def test_fleet_on_a_cluster_is_ptc_fit_bit_for_bit_and_a_bad_unit_fails_alone(units, references, cluster, tmp_path):
    root, groups, bad, sweep = units
    folders = [root / name for name in groups] + [root / "sweep", root / "broken"]
    json_run = _invoke_fleet("--scheduler", cluster.scheduler_address, "--json", "--frames-per-task", 1,
                             "--report", tmp_path / "report", *folders)
    assert json_run.exit_code == 2, json_run.output  # one unit failed
    document = json.loads(json_run.stdout)
    assert document["schema"] == "ptc.fleet/1"
    assert document["engine"]["name"] == "dask" and document["engine"]["workers"] == 2
    assert document["engine"]["scheduler"] == cluster.scheduler_address
    by_name = {u["unit"]: u for u in document["units"]}
    for name in groups:
        assert by_name[name]["error"] is None
        assert by_name[name]["results"] == references[name], name  # bit-identical to ptc fit alone
    assert by_name["handheld"]["results"][0]["inputs"]["alignment"]["static"] is False  # the aligned path ran
    assert by_name["phone50"]["ignored"] == [str(root / "phone50" / "truth.json")]
    sweep_run = CliRunner().invoke(main, ["sweep", "--json", "-q", *sweep], catch_exceptions=False)
    assert by_name["sweep"]["results"] == [json.loads(sweep_run.stdout)]  # one camera at two ISOs: ptc sweep
    broken = by_name["broken"]
    fit = CliRunner().invoke(main, ["fit", "-q", *bad])
    assert fit.exit_code == 2 and broken["results"] == []
    assert broken["error"] == fit.stderr.strip().removeprefix("ptc: error: ")  # the file and reason ptc fit gives
    assert bad[3] in broken["error"]
    assert document["summary"]["units_failed"] == ["broken"]

    # another split of the frames into tasks, other completion orders: the same units; the console view
    text_run = _invoke_fleet("--scheduler", cluster.scheduler_address, "--frames-per-task", 3,
                             "-o", tmp_path / "fleet.json", *folders)
    assert text_run.exit_code == 2
    assert json.loads((tmp_path / "fleet.json").read_text())["units"] == document["units"]
    assert f"{len(folders) - 1} of {len(folders)} units characterized; failed: broken" in text_run.stdout
    assert f"{len(folders)}/{len(folders)} units" in text_run.stderr and "broken failed:" in text_run.stderr

    page = (tmp_path / "report" / "index.html").read_text()
    for name in groups:
        assert f'href="units/{name}/0/index.html"' in page
        assert (tmp_path / "report" / "units" / name / "0" / "index.html").is_file()
    assert (tmp_path / "report" / "units" / "two-iso" / "1" / "index.html").is_file()
    assert "Distributions" in page and "broken" in page and "data:image/png;base64," in page


@pytest.mark.slow
def test_a_worker_killed_mid_run_costs_only_a_retry(units, references, cluster):
    distributed = pytest.importorskip("distributed")
    root, _, _, _ = units
    names = ["phone50", "fullframe100", "fullframe6400", "two-iso"]
    killed = []
    with distributed.Client(cluster.scheduler_address, set_as_default=False) as client:
        pids = client.run(os.getpid)

        def kill_a_busy_worker(progress, record):
            if killed or progress.frames_done == 0:
                return
            busy = [address for address, keys in client.processing().items() if keys] or list(pids)
            os.kill(pids[busy[0]], signal.SIGKILL)
            killed.append((busy[0], progress.units_done, progress.units_total))

        records = fleet.run_fleet(client, fleet.units_from([str(root / n) for n in names]),
                                  params=fleet.FleetParameters(frames_per_task=1), on_progress=kill_a_busy_worker)
        client.wait_for_workers(2, timeout=60)
        after = client.run(os.getpid)
    assert killed and killed[0][1] < killed[0][2]  # killed before the fleet was done
    assert pids[killed[0][0]] not in after.values()  # that process is gone (the nanny started another)
    for record, name in zip(records, names):
        assert record.error is None
        assert record.results == references[name]


def test_an_unreachable_scheduler_is_one_line_exit_2(monkeypatch):
    pytest.importorskip("distributed")
    import ptc.cli.fleet
    monkeypatch.setattr(ptc.cli.fleet, "CONNECT_TIMEOUT_S", 1.0)
    run = _invoke_fleet("--scheduler", "tcp://127.0.0.1:9", ".")
    assert run.exit_code == 2 and run.stderr.startswith("ptc: error: tcp://127.0.0.1:9: cannot reach")
    assert len(run.stderr.strip().splitlines()) == 1


def test_threads_do_not_leak_from_a_failed_chunk(tmp_path):
    paths = _write(tmp_path, _static("phone-base", 0, n=4))
    Path(paths[2]).write_bytes(b"\0" * 10)
    head = fleet.burst_head(paths[0], Overrides(), Parameters())
    before = threading.active_count()
    chunk = fleet.burst_chunk(tuple(paths[1:]), head, True, Overrides(), Parameters())
    assert isinstance(chunk, fleet.Failure) and paths[2] in chunk.message
    assert threading.active_count() == before
