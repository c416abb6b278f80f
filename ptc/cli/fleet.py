"""``ptc fleet UNIT...``: characterize many units (cameras, sensor modules) on a Dask distributed cluster.

Dask is optional (``pip install 'ptc[fleet]'``) and imported only here and only when this command runs.
"""

from __future__ import annotations

import json
import logging
import sys
from importlib.util import find_spec

import click

from ptc.characterize.burst import Parameters
from ptc.characterize.fleet import FleetParameters, Progress, UnitRecord, fleet_document, run_fleet, units_from
from ptc.cli.common import EXIT_BAD_INPUT, fail, handle_errors, override_options, overrides_from, progress_bar, say
from ptc.cli.options import check_outputs, max_memory_option, result_outputs
from ptc.core.atomic import write_atomically
from ptc.core.errors import InputError
from ptc.core.printable import printable

#: How long to try reaching an existing scheduler before giving up, seconds.
CONNECT_TIMEOUT_S = 20.0
#: The environment a local cluster's worker processes start with (Dask's pre-spawn default, but for
#: malloc): Dask sets MALLOC_TRIM_THRESHOLD_=65536, which also freezes glibc's mmap threshold at 128 KiB,
#: so every frame-sized array is a fresh mmap whose pages fault in zeroed — measured +46 % CPU on a
#: 4 MP unit (docs/fleet.md). Arrays up to 256 MiB come from the heap instead, and up to 512 MiB of freed
#: heap is kept for the next frame.
WORKER_ENVIRONMENT = {"MALLOC_MMAP_THRESHOLD_": str(1 << 28), "MALLOC_TRIM_THRESHOLD_": str(1 << 29),
                      "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
#: Dask configuration of the local cluster: that environment, and no statistical profiler in the workers
#: (it samples every thread's stack every 10 ms, for the dashboard's profile page).
LOCAL_CLUSTER_CONFIG = {"distributed.nanny.pre-spawn-environ": WORKER_ENVIRONMENT,
                        "distributed.worker.profile.enabled": False}
INSTALL_HINT = ("ptc fleet needs Dask distributed, which is not installed: pip install 'ptc[fleet]' "
                "(or pip install 'dask[distributed]')")


@click.command("fleet")
@click.argument("units", nargs=-1, required=True, type=click.Path())
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="Run on an existing Dask cluster (e.g. tcp://10.0.0.5:8786); workers must see the files "
                   "under the same paths.")
@click.option("--workers", type=click.IntRange(1, 256), default=2, show_default=True,
              help="Without --scheduler: worker processes of a local cluster (one thread each).")
@click.option("--frames-per-task", type=click.IntRange(1, 4096), default=None,
              help="Frames decoded and accumulated by one task (default: each burst in ceil(threads / units) "
                   "tasks).")
@result_outputs("ptc.fleet/1")
@override_options
@max_memory_option
@click.option("-q", "--quiet", is_flag=True, help="No progress lines.")
@handle_errors
def command(units, scheduler, workers, frames_per_task, as_json, output, report_dir, force, black_dn, white_dn,
            pattern, exposure_s, max_frame_pixels, max_memory, quiet):
    """Characterize each UNIT as `ptc fit` would, spread over a Dask cluster.

    A UNIT is a folder (one camera: its bursts at any settings, EMVA 1288 descriptors; one `ptc fit`
    result per settings group) or a CSV/JSON manifest of units (docs/fleet.md). --report writes the
    fleet page and each unit's report. Exit code 2 when any
    unit failed (its error is in the JSON); the others are characterized all the same.
    """
    try:
        import distributed  # noqa: F401  (optional: pip install 'ptc[fleet]')
    except ImportError:
        fail(INSTALL_HINT, EXIT_BAD_INPUT)
    params = FleetParameters(frames_per_task=frames_per_task, fit=Parameters(max_memory_bytes=max_memory))
    overrides = overrides_from(black_dn, white_dn, pattern, exposure_s, max_frame_pixels)
    check_outputs(output, report_dir, force)
    fleet_units = units_from(list(units))
    with cluster_client(scheduler, workers) as client, progress_bar(0, "frames", enabled=not (as_json or quiet)) as bar:
        note = (lambda text: None) if quiet else (lambda text: bar.write(f"ptc: fleet: {printable(text)}",
                                                                         file=sys.stderr))
        engine = engine_record(client)
        note(f"{engine['workers']} workers at {engine['scheduler']}")
        if engine.get("dashboard"):
            note(f"Dask dashboard: {engine['dashboard']}")
        records = run_fleet(client, fleet_units, overrides, params, on_progress=progress_printer(note, bar))
    document = fleet_document(records, engine, params)
    text = json.dumps(document, indent=2, allow_nan=False) + "\n"
    if output:
        write_atomically(output, text, force)
    if report_dir:
        from ptc.report.fleet import write_fleet_report
        write_fleet_report(document, report_dir, force)
    if as_json:
        sys.stdout.write(text)
    else:
        from ptc.report.fleet import fleet_text
        say(fleet_text(document), nl=False)
    if document["summary"]["units_failed"]:
        sys.exit(EXIT_BAD_INPUT)


def cluster_client(scheduler: str | None, workers: int):
    """A ``distributed.Client`` on the scheduler at ``scheduler``, or on a new local cluster of ``workers``
    processes (one thread each, on 127.0.0.1; its dashboard on a free port when bokeh is installed).
    Closing the client closes a local cluster it started."""
    from distributed import Client

    if scheduler is not None:
        try:
            return Client(scheduler, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
        except (OSError, TimeoutError) as err:
            raise InputError(scheduler, f"cannot reach the Dask scheduler: {err}") from None
    import dask

    dashboard = ":0" if find_spec("bokeh") is not None else None
    with dask.config.set(LOCAL_CLUSTER_CONFIG):
        return Client(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=dashboard, silence_logs=logging.ERROR, set_as_default=False)


def engine_record(client) -> dict:
    """The ``engine`` entry of ptc.fleet/1: Dask's version, the scheduler, its workers (and dashboard)."""
    import dask

    info = client.scheduler_info()
    services = info.get("services", {})
    record = {"name": "dask", "version": dask.__version__, "scheduler": info.get("address", str(client.scheduler)),
              "workers": len(info.get("workers", {})),
              "threads": sum(w.get("nthreads", 0) for w in info.get("workers", {}).values())}
    if "dashboard" in services:
        host = record["scheduler"].split("://")[-1].rsplit(":", 1)[0]
        record["dashboard"] = f"http://{host}:{services['dashboard']}/status"
    return record


def progress_printer(note, bar):
    """An ``on_progress`` that moves the frames bar (units in its postfix) and prints a line per finished
    unit (units done/total, frames done/total) through ``note``, unit name and error escaped."""

    def show(progress: Progress, record: UnitRecord | None) -> None:
        bar.total, bar.n = progress.frames_total, progress.frames_done
        bar.set_postfix_str(f"{progress.units_done}/{progress.units_total} units")
        if record is None:
            return
        status = "done" if record.error is None else f"failed: {printable(record.error)}"
        note(f"{progress.units_done}/{progress.units_total} units, {progress.frames_done}/{progress.frames_total} "
             f"frames — {printable(record.unit)} {status}")

    return show
