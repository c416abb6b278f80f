"""Benchmark ``ptc fleet`` against the local thread pool on the same cores: 4 units × 16 frames × 4 MP.

Not a test (speed is measured here, never in tests). Run: ``.venv/bin/python bench/bench_fleet.py``.

Four units (fullframe-base, fullframe-high-iso, phone-base, phone-high-iso, each resized to 2448×1632 =
4.0 MP, ramp scene, 16 frames) are simulated once into ``--workdir``. Then, in ``--repeat`` interleaved
rounds, wall time of:

* ``local``      — the units one after another in this process, as ``ptc fit`` runs them: its own
  thread pool (``characterize_files``, default 2 threads: decode, shift measurement, estimate);
* ``fleet``      — ``run_fleet`` on a ``LocalCluster`` of 2 worker processes × 1 thread started before
  the rounds, configured as ``ptc fleet`` configures its local cluster (``--dask-defaults``: as Dask
  does; see ``ptc.cli.fleet.LOCAL_CLUSTER_CONFIG``); the cluster's start and the workers' imports are not counted: measured separately);
* ``fleet_cold`` — ``ptc fleet --workers 2 --json`` end to end in a subprocess (cluster start, imports);
  ``local_cli`` — ``ptc fit --json`` on each unit, end to end in subprocesses, for the same comparison.

Besides wall time, the CPU time (user + system) each run took: of this process (``local``), or of this
process (client and scheduler) plus the two workers (``fleet``). On a shared, overloaded machine the wall
time mostly says how large a share of the cores a run got (the OS divides them by runnable threads); the
CPU time is what the run itself cost. Every round first reads all files once (page cache). The load
average (``uptime``) is printed before and after: medians over interleaved rounds are the figures to quote.
"""

from __future__ import annotations

import argparse
import logging
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

PROFILES = ("fullframe-base", "fullframe-high-iso", "phone-base", "phone-high-iso")
WIDTH, HEIGHT, N_FRAMES = 2448, 1632, 16


def make_units(workdir: Path) -> list[Path]:
    """Simulate the four units once (reused while each folder holds its 16 frames)."""
    from ptc.simulate import load_profile, simulate_burst, write_dng
    from ptc.simulate.profiles import resized

    folders = []
    for seed, profile in enumerate(PROFILES):
        folder = workdir / profile
        folders.append(folder)
        if len(list(folder.glob("*.dng"))) == N_FRAMES:
            continue
        folder.mkdir(parents=True, exist_ok=True)
        frames, _ = simulate_burst(resized(load_profile(profile), WIDTH, HEIGHT), "ramp", N_FRAMES, seed, 0.0)
        for i, frame in enumerate(frames):
            write_dng(folder / f"frame_{i:04d}.dng", frame.pixels, frame.info, force=True)
    return folders


def warm(folders: list[Path]) -> None:
    for folder in folders:
        for path in sorted(folder.glob("*.dng")):
            path.read_bytes()


def files(folder: Path) -> list[str]:
    return [str(p) for p in sorted(folder.glob("*.dng"))]


def cpu_s() -> float:
    """User + system CPU time of this process (all its threads), seconds."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def run_local(folders: list[Path]) -> tuple[float, float, list[dict]]:
    from ptc.characterize.burst import characterize_files

    start, cpu = time.perf_counter(), cpu_s()
    results = [characterize_files(files(f)).to_dict() for f in folders]
    return time.perf_counter() - start, cpu_s() - cpu, results


def run_fleet_on(client, folders: list[Path], frames_per_task: int | None) -> tuple[float, float, list[dict]]:
    from ptc.characterize.fleet import FleetParameters, run_fleet, units_from

    workers = sum(client.run(cpu_s).values())
    start, cpu = time.perf_counter(), cpu_s()
    records = run_fleet(client, units_from([str(f) for f in folders]), params=FleetParameters(frames_per_task))
    elapsed, cpu = time.perf_counter() - start, cpu_s() - cpu
    cpu += sum(client.run(cpu_s).values()) - workers
    assert all(r.error is None for r in records), [r.error for r in records]
    return elapsed, cpu, [r.results[0] for r in records]


def run_cli(args: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(args, check=False, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - start


def uptime() -> str:
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/ptc-bench-fleet"))
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--frames-per-task", type=int, nargs="+", default=[0],
                        help="Frames per task of the fleet runs (0: auto); several give several rows.")
    parser.add_argument("--dask-defaults", action="store_true",
                        help="Workers as Dask configures them (MALLOC_TRIM_THRESHOLD_=65536, profiler on) instead of "
                             "as ptc fleet's local cluster.")
    parser.add_argument("--cold", action="store_true", help="Also time the CLIs end to end (cluster start).")
    args = parser.parse_args()
    import dask
    from distributed import Client, LocalCluster

    from ptc.cli.fleet import LOCAL_CLUSTER_CONFIG

    config = {} if args.dask_defaults else LOCAL_CLUSTER_CONFIG
    print(f"# cluster configuration: {config or 'Dask defaults'}")

    folders = make_units(args.workdir)
    ptc = str(Path(sys.executable).with_name("ptc"))
    print(f"# before: {uptime()}")
    times: dict[str, list[float]] = {}
    cpu: dict[str, list[float]] = {}
    start = time.perf_counter()
    with dask.config.set(config):
        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None, silence_logs=logging.ERROR)
    client = Client(cluster)
    client.run(lambda: __import__("ptc.characterize.fleet"))  # the workers' imports, once
    print(f"# LocalCluster(2 × 1 thread) start + worker imports: {time.perf_counter() - start:.2f} s")
    reference = None
    for round_ in range(args.repeat):
        warm(folders)
        elapsed, spent, local = run_local(folders)
        times.setdefault("local", []).append(elapsed)
        cpu.setdefault("local", []).append(spent)
        reference = reference or local
        assert local == reference
        for per_task in args.frames_per_task:
            warm(folders)
            elapsed, spent, results = run_fleet_on(client, folders, per_task or None)
            assert results == reference, "fleet results differ from ptc fit's"
            times.setdefault(f"fleet_{per_task or 'auto'}", []).append(elapsed)
            cpu.setdefault(f"fleet_{per_task or 'auto'}", []).append(spent)
        if args.cold:
            warm(folders)
            times.setdefault("local_cli", []).append(
                sum(run_cli([ptc, "fit", "--json", "-q", *files(f)]) for f in folders))
            times.setdefault("fleet_cold", []).append(
                run_cli([ptc, "fleet", "--workers", "2", "--json", "-q", *map(str, folders)]))
        print(f"# round {round_ + 1}: " + ", ".join(f"{k} {v[-1]:.2f} s" + (f" (CPU {cpu[k][-1]:.2f} s)" if k in cpu else "")
                                                    for k, v in times.items()), flush=True)
    client.close()
    cluster.close()
    print(f"# after: {uptime()}")
    base, base_cpu = statistics.median(times["local"]), statistics.median(cpu["local"])
    print("\n| run | wall median s | min–max s | vs local | CPU median s | vs local |\n|---|---|---|---|---|---|")
    for name, values in times.items():
        reference_time = statistics.median(times["local_cli"]) if name == "fleet_cold" else base
        spent = f"{statistics.median(cpu[name]):.2f} | {statistics.median(cpu[name]) / base_cpu - 1:+.1%}" \
            if name in cpu else "— | —"
        print(f"| {name} | {statistics.median(values):.2f} | {min(values):.2f}–{max(values):.2f} | "
              f"{statistics.median(values) / reference_time - 1:+.1%} | {spent} |")


if __name__ == "__main__":
    main()
