"""``ptc fleet``: many units (cameras, sensor modules) characterized on a Dask distributed cluster.

A *unit* is a folder (one camera's files: bursts at any settings, EMVA 1288 descriptors) or an entry of
a CSV/JSON manifest. Each unit gets what ``ptc fit`` would give on each of its settings groups, figure for
figure. The work is a map over files plus a tree reduction:

* ``plan`` (one task per unit): list the unit's files, read their metadata, group them by settings;
* ``head`` (one per group): decode the first frame — the drift reference, the shift-measurement
  reference and the checks every later frame is held against;
* ``chunk`` (one per ``frames_per_task`` frames): decode, check, measure the shift, accumulate exact
  integer per-pixel sums (:class:`ptc.accumulate.burst.BurstPart`);
* ``merge``: parts merged pairwise in frame order (a balanced tree), so the merged sums and the per-frame
  lists are those of one sequential pass bit for bit, whatever the worker count or completion order;
* ``fit``: the estimate and fit, on the worker holding the merged sums.

What cannot be split exactly runs in one task: float data (Chan's merge of float moments is not the
sequential sum bit for bit) and pass 2 of a burst that moved (re-read, aligned, inside the fit task).
Workers receive paths, never pixels: they must see the files under the same names (a shared filesystem).

Tasks return a :class:`Failure` value instead of raising for bad input, so a unit's bad file fails that
unit only; the failure reported is the first in file order, as a sequential ``ptc fit`` would report it.
Dask itself is not imported here: the caller hands :func:`run_fleet` a ``distributed.Client``.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from ptc.accumulate.burst import BurstAccumulator, BurstHead, BurstPart, burst_statistics
from ptc.accumulate.group import group_infos
from ptc.accumulate.moments import ExactMoments
from ptc.align.shift import FrameAlignment, MeterHead, ShiftMeter, needs_second_read, settled
from ptc.characterize.burst import (
    Parameters,
    aligned_pass,
    characterize_burst,
    characterize_with_sets,
    check_burst_files,
    record_files,
    with_precision,
)
from ptc.characterize.fileseries import SERIES_FIELDS
from ptc.characterize.memory import burst_run_memory, check_run_memory
from ptc.characterize.sweep import SCHEMA as SWEEP_SCHEMA
from ptc.characterize.sweep import characterize_sweep, group_by_iso
from ptc.core.buffers import BufferPool
from ptc.core.errors import InputError, PtcError
from ptc.core.frame import Frame, FrameSize
from ptc.core.results import json_safe
from ptc.core.version import __version__
from ptc.ingest import Overrides, read_frame, read_info
from ptc.ingest.burst import exact_strip_layout, layout_reader, pool_capacity, read_burst
from ptc.ingest.dng_strips import StripLayout
from ptc.ingest.emva import is_emva_descriptor, read_descriptor

SCHEMA = "ptc.fleet/1"
# Files in a unit folder that are notes, not frames (a simulator's truth.json, a README): listed as
# ignored. An EMVA 1288 descriptor (a .txt) is recognised by content first and analysed as a series.
IGNORED_SUFFIXES = (".json", ".txt", ".csv", ".md", ".html", ".xml", ".yaml", ".yml", ".log", ".pdf")
# 1.4826 · MAD estimates σ of a normal distribution.
MAD_TO_SIGMA = 1.4826


@dataclass(frozen=True)
class FleetParameters:
    """How a fleet is run and summarized; recorded in the JSON under ``parameters``.

    frames_per_task : frames decoded and accumulated by one task (1: a task per frame); None (auto):
        each burst in ``ceil(cluster threads / units)`` tasks, so that the units alone keep the workers
        busy when there are enough of them and a burst is split only when there are not (each extra task
        of a burst adds a partial sum, two uint32 frames, to move and merge).
    outlier_sigma : a unit's figure more than this many robust σ (1.4826 · MAD over the units) from the
        fleet median is flagged an outlier.
    min_units : fewest units with a figure for its spread and outliers to be computed (a MAD of fewer
        values says little).
    fit : what ``ptc fit`` uses (its defaults), for every settings group.
    """

    frames_per_task: int | None = None
    outlier_sigma: float = 4.0
    min_units: int = 3
    fit: Parameters = field(default_factory=Parameters)


@dataclass(frozen=True)
class Unit:
    """One camera or sensor module: a name, where it came from, its files (None: list the folder on a
    worker) and metadata (serial number, temperature… from a manifest)."""

    name: str
    path: str
    files: tuple[str, ...] | None = None
    metadata: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Failure:
    """A task's bad input, as a value: ``message`` is the one line ``ptc fit`` would print."""

    message: str


@dataclass(frozen=True)
class Job:
    """One ``ptc fit`` of a unit: a burst spread over tasks (``kind="burst"``, its files in order), or
    files analysed in one task (``kind="whole"``: an EMVA 1288 descriptor, an exposure series), or one
    ``ptc sweep`` of all the unit's frames in one task (``kind="sweep"``)."""

    kind: str
    paths: tuple[str, ...]


@dataclass(frozen=True)
class Plan:
    """A unit's files sorted out: its jobs, the files ignored as notes, or the failure that ends it."""

    jobs: tuple[Job, ...] = ()
    ignored: tuple[str, ...] = ()
    failure: Failure | None = None


@dataclass
class UnitHead:
    """A burst's first frame and what every part measures against (see :class:`BurstHead`, :class:`MeterHead`).

    first_alignment : the first frame's own alignment entry (None with alignment off).
    layout : the first file's strip layout when reading strips is exact (the fast DNG path), else None.
    exact : integer data, whose sums merge exactly (False: the group runs in one task).
    """

    burst: BurstHead
    meter: MeterHead | None
    first_alignment: FrameAlignment | None
    layout: StripLayout | None
    exact: bool


@dataclass
class Chunk:
    """Consecutive frames of a burst accumulated by one task: sums and per-frame lists, and their alignment."""

    part: BurstPart
    alignment: list[FrameAlignment] | None
    n_frames: int

    def merge(self, later: Chunk) -> Chunk:
        """Fold the chunk of the frames that follow into this one (exact, order kept); returns self."""
        self.part.merge(later.part)
        if self.alignment is not None:
            self.alignment += later.alignment
        self.n_frames += later.n_frames
        return self


# --- units --------------------------------------------------------------------------------------------

def units_from(arguments: list[str]) -> list[Unit]:
    """Units from command-line arguments: each a folder (one unit) or a CSV/JSON manifest (its units).

    Paths become absolute (workers may run elsewhere on the shared filesystem); manifests are read here
    and their relative file paths taken from the manifest's folder. Raises InputError for a missing
    argument, an unreadable manifest or a unit name given twice.
    """
    units: list[Unit] = []
    for argument in arguments:
        if os.path.isdir(argument):
            units.append(Unit(os.path.basename(os.path.normpath(os.path.abspath(argument))), os.path.abspath(argument)))
        elif os.path.isfile(argument):
            units += read_manifest(argument)
        else:
            raise InputError(argument, "no such folder or manifest")
    seen: set[str] = set()
    for unit in units:
        if unit.name in seen:
            raise InputError(unit.path, f"unit name {unit.name!r} given twice")
        seen.add(unit.name)
    return units


def read_manifest(path: str) -> list[Unit]:
    """The units of a manifest: CSV with columns ``unit`` and ``file`` (one row per file; other columns
    are the unit's metadata, e.g. ``serial``, ``temperature_c``), or JSON ``{"units": [{"unit": ...,
    "files": [...], <metadata>...}]}`` (or that list alone). Files may be folders."""
    base = os.path.dirname(os.path.abspath(path))
    try:
        with open(path, encoding="utf-8", newline="") as handle:
            text = handle.read()
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(path, f"cannot read the manifest: {err}") from None
    entries = _json_entries(path, text) if path.lower().endswith(".json") else _csv_entries(path, text)
    units = []
    for name, files, metadata in entries:
        if not files:
            raise InputError(path, f"unit {name!r} lists no files")
        units.append(Unit(name, os.path.abspath(path), tuple(os.path.join(base, f) for f in files), metadata))
    return units


def _json_entries(path: str, text: str) -> list[tuple[str, list[str], dict]]:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise InputError(path, f"not valid JSON: {err}") from None
    entries = data.get("units") if isinstance(data, dict) else data
    if not isinstance(entries, list) or not all(isinstance(e, dict) and "unit" in e and isinstance(e.get("files"), list)
                                                for e in entries):
        raise InputError(path, 'a JSON manifest is {"units": [{"unit": NAME, "files": [PATH, ...], ...}, ...]}')
    return [(str(e["unit"]), [str(f) for f in e["files"]], {k: v for k, v in e.items() if k not in ("unit", "files")})
            for e in entries]


def _csv_entries(path: str, text: str) -> list[tuple[str, list[str], dict]]:
    rows = list(csv.DictReader(text.splitlines()))
    if not rows or not {"unit", "file"} <= set(rows[0]):
        raise InputError(path, "a CSV manifest needs a header with columns unit and file (one row per file)")
    units: dict[str, tuple[list[str], dict]] = {}
    for row in rows:
        files, metadata = units.setdefault(row["unit"], ([], {}))
        files.append(row["file"])
        for key, value in row.items():
            if key not in ("unit", "file") and value not in (None, ""):
                if metadata.setdefault(key, value) != value:
                    raise InputError(path, f"unit {row['unit']!r} has two values of {key}: {metadata[key]!r}, {value!r}")
    return [(name, files, metadata) for name, (files, metadata) in units.items()]


def unit_files(unit: Unit) -> list[str]:
    """The unit's files in sorted order: a folder's files (recursively, hidden ones left out), a
    manifest's as listed (a listed folder expanded the same way)."""
    out: list[str] = []
    for entry in unit.files if unit.files is not None else (unit.path,):
        if os.path.isdir(entry):
            for root, dirs, files in os.walk(entry):
                dirs[:] = sorted(d for d in dirs if not d.startswith("."))
                out += sorted(os.path.join(root, f) for f in files if not f.startswith("."))
        else:
            out.append(entry)
    return out


# --- tasks (run on the workers; pure functions of their arguments) ---------------------------------------

def plan_unit(unit: Unit, overrides: Overrides = Overrides(), params: Parameters = Parameters()) -> Plan:
    """Sort a unit's files into jobs, as ``ptc fit`` would take them: each EMVA descriptor (the image files
    it names are its own) and each photon-transfer series (groups that differ only in exposure time) is a
    ``whole`` job, run in one task; every other settings group (:func:`ptc.accumulate.group.group_infos`,
    in order of first appearance) is a ``burst``, spread over tasks. A file that is neither a frame nor a
    note fails the unit, and so does a burst whose run would not fit in the memory a worker may use
    (``params.max_memory_bytes``, the worker's limits: :mod:`ptc.characterize.memory`)."""
    try:
        files = unit_files(unit)
        descriptors = [p for p in files if os.path.isfile(p) and is_emva_descriptor(p)]
        taken = {os.path.realpath(f) for p in descriptors for step in read_descriptor(p).steps for f in step.paths}
        frames, ignored = [], []
        for path in files:
            if path in descriptors or os.path.realpath(path) in taken:
                continue
            if path.lower().endswith(IGNORED_SUFFIXES):
                ignored.append(path)
            else:
                frames.append(read_info(path, overrides))
        if not descriptors and not frames:
            raise InputError(unit.path, "no frames or EMVA 1288 descriptors in this unit")
        jobs = [Job("whole", (p,)) for p in descriptors]
        sweep = sweep_paths(frames, overrides)
        if sweep is not None:
            return Plan(tuple(jobs) + (Job("sweep", sweep),), tuple(ignored))
        series: dict[tuple, list] = {}
        for group in group_infos(frames):
            series.setdefault(tuple(getattr(group.infos[0], f) for f in SERIES_FIELDS), []).append(group)
        for groups in series.values():
            if len(groups) > 1:  # an exposure series: ptc fit analyses all its files together
                members = {info.path for group in groups for info in group.infos}
                jobs.append(Job("whole", tuple(info.path for info in frames if info.path in members)))
                continue
            paths = tuple(info.path for info in groups[0].infos)
            check_burst_files(list(paths))
            first = groups[0].infos[0]
            size = FrameSize.of(first)
            check_run_memory(first.path, size, burst_run_memory(size, params.threads, params.align_mode != "off"),
                             params.max_memory_bytes)
            jobs.append(Job("burst", paths))
        return Plan(tuple(jobs), tuple(ignored))
    except PtcError as err:
        return Plan(failure=Failure(str(err)))


def sweep_paths(frames: list, overrides: Overrides) -> tuple[str, ...] | None:
    """The frames' paths when they are one camera's ISO sweep (``ptc sweep`` would take them: at least two
    ISOs, :func:`ptc.characterize.sweep.group_by_iso`), else None."""
    if len({info.iso for info in frames}) < 2:
        return None
    paths = [info.path for info in frames]
    try:
        group_by_iso(paths, overrides)
    except InputError:
        return None
    return tuple(paths)


def burst_head(path: str, overrides: Overrides, params: Parameters) -> UnitHead | Failure:
    """Decode a burst's first frame and derive what the other frames are checked and measured against."""
    try:
        first = read_frame(path, overrides)
        accumulator = BurstAccumulator(params=params.drift)
        accumulator.add(first)
    except PtcError as err:
        return Failure(str(err))
    meter, first_alignment = None, None
    if params.align_mode != "off":
        shift_meter = ShiftMeter(params.align)
        for _ in shift_meter.stream([first]):
            pass
        meter, first_alignment = shift_meter.head, shift_meter.record[0]
    exact = isinstance(accumulator.moments, ExactMoments)
    layout = exact_strip_layout(first) if exact else None
    return UnitHead(accumulator.head, meter, first_alignment, layout, exact)


def burst_chunk(paths: tuple[str, ...], head: UnitHead | Failure, with_first: bool, overrides: Overrides,
                params: Parameters) -> Chunk | Failure | None:
    """Decode and accumulate ``paths`` (consecutive frames of the burst, after its first frame, which
    ``with_first`` adds in front): each checked against the head as ``ptc fit`` checks it, its shift
    measured against the first frame's. None when the group's data cannot be split exactly (float)."""
    if isinstance(head, Failure):
        return head
    if not head.exact:
        return None
    accumulator = BurstAccumulator.following(head.burst, with_first)
    meter = None if head.meter is None else ShiftMeter(params.align, head=head.meter)
    read = (read_frame_with(overrides) if head.layout is None else
            layout_reader(head.burst.first.info, head.layout, overrides, BufferPool(pool_capacity(1))))
    frames = (read(path) for path in paths)
    stream = frames if meter is None else meter.stream(frames)
    try:
        for frame in stream:
            accumulator.add(frame)
    except PtcError as err:
        return Failure(str(err))
    finally:
        stream.close()  # the shift measurement's thread
    alignment = None
    if meter is not None:
        alignment = ([head.first_alignment] if with_first else []) + meter.record
    return Chunk(accumulator.part(), alignment, len(paths) + int(with_first))


def read_frame_with(overrides: Overrides) -> Callable[[str], Frame]:
    """``read_frame`` with ``overrides`` bound."""
    return lambda path: read_frame(path, overrides)


def merge_chunks(earlier: Chunk | Failure | None, later: Chunk | Failure | None) -> Chunk | Failure | None:
    """Merge two chunks of consecutive frames; the earlier failure wins (file order, as ``ptc fit``)."""
    if earlier is None or isinstance(earlier, Failure):
        return earlier
    if later is None or isinstance(later, Failure):
        return later
    return earlier.merge(later)


def fit_burst(merged: Chunk | Failure | None, head: UnitHead | Failure, paths: tuple[str, ...],
              overrides: Overrides, params: Parameters) -> dict | Failure:
    """The ``ptc.fit/1`` result of a burst from its merged chunks, as ``ptc fit PATHS`` gives it.

    A burst that moved is aligned and re-read here (pass 2, in this one task); float data (``merged``
    None) is characterized here from its files in one sequential pass.
    """
    if isinstance(merged, Failure):
        return merged
    if isinstance(head, Failure):
        return head
    try:
        if merged is None:
            return fit_whole(paths, overrides, params)
        burst = burst_statistics(head.burst, merged.part)
        record = None if merged.alignment is None else settled(merged.alignment, burst.info.period, params.align)
        if record is None or not needs_second_read(record):
            result = characterize_burst(burst, params, record)
        else:
            result, _ = aligned_pass(lambda: read_burst(list(paths), overrides, params.threads), burst.info, record,
                                     params)
        return record_files(with_precision(result, params.precision, True), {}, len(paths)).to_dict()
    except PtcError as err:
        return Failure(str(err))


def fit_whole(paths: tuple[str, ...], overrides: Overrides, params: Parameters) -> dict | Failure:
    """The ``ptc.fit/1`` result of ``ptc fit PATHS``, computed in this one task (an EMVA descriptor, a
    photon-transfer series of raw files, float frames)."""
    try:
        return characterize_with_sets(list(paths), overrides, params)[0].to_dict()
    except PtcError as err:
        return Failure(str(err))


def sweep_whole(paths: tuple[str, ...], overrides: Overrides, params: Parameters) -> dict | Failure:
    """The ``ptc.sweep/1`` result of ``ptc sweep PATHS``, computed in this one task."""
    try:
        return characterize_sweep(list(paths), overrides, params).to_dict()
    except PtcError as err:
        return Failure(str(err))


# --- the graph ------------------------------------------------------------------------------------------

@dataclass
class UnitRecord:
    """One unit in the fleet result."""

    unit: str
    path: str
    metadata: dict
    ignored: list[str]
    results: list[dict]
    error: str | None

    def to_dict(self) -> dict[str, Any]:
        return {"unit": self.unit, "path": self.path, "metadata": self.metadata, "ignored": self.ignored,
                "results": self.results, "error": self.error}


@dataclass
class Progress:
    """What the console shows: units done of those given, frames done of those planned so far."""

    units_done: int = 0
    units_total: int = 0
    frames_done: int = 0
    frames_total: int = 0


def chunks_of(paths: tuple[str, ...], size: int) -> list[tuple[str, ...]]:
    """Consecutive runs of ``size`` paths after the first (the head's), the first run one shorter: the first
    chunk adds the head's frame in front, so every chunk holds ``size`` frames."""
    rest = paths[1:]
    first = rest[:size - 1]
    return [first] + [rest[i:i + size] for i in range(size - 1, len(rest), size)]


def tree_merge(client, futures: list) -> Any:
    """Merge futures of consecutive chunks pairwise, neighbours first, in order (a balanced tree)."""
    while len(futures) > 1:
        paired = [client.submit(merge_chunks, futures[i], futures[i + 1], pure=False)
                  for i in range(0, len(futures) - 1, 2)]
        futures = paired + ([futures[-1]] if len(futures) % 2 else [])
    return futures[0]


def task_frames(n_frames: int, n_units: int, threads: int, params: FleetParameters) -> int:
    """Frames per chunk task of a burst of ``n_frames`` (see :attr:`FleetParameters.frames_per_task`)."""
    if params.frames_per_task is not None:
        return params.frames_per_task
    return math.ceil(n_frames / math.ceil(max(threads, 1) / max(n_units, 1)))


def submit_burst(client, job: Job, overrides: Overrides, params: FleetParameters, per_task: int
                 ) -> tuple[Any, list, list[tuple[str, ...]]]:
    """Submit one burst's head, chunks of ``per_task`` frames, merge tree and fit; returns the fit's future,
    the chunks' and their paths."""
    head = client.submit(burst_head, job.paths[0], overrides, params.fit, pure=False)
    runs = chunks_of(job.paths, per_task)
    chunks = [client.submit(burst_chunk, paths, head, index == 0, overrides, params.fit, pure=False)
              for index, paths in enumerate(runs)]
    fit = client.submit(fit_burst, tree_merge(client, list(chunks)), head, job.paths, overrides, params.fit,
                        pure=False)
    return fit, chunks, runs


def run_fleet(client, units: list[Unit], overrides: Overrides = Overrides(), params: FleetParameters = FleetParameters(),
              on_progress: Callable[[Progress, UnitRecord | None], None] | None = None) -> list[UnitRecord]:
    """Characterize every unit on the cluster behind ``client`` (a ``distributed.Client``).

    Units are planned in parallel; each unit's groups are submitted as soon as its plan is in. Chunks'
    sums stay on the workers (only results, a few kB each, come back). Returns one record per unit, in
    the order given; ``on_progress`` is called after every finished chunk and unit.
    """
    from distributed import as_completed

    progress = Progress(units_total=len(units))
    threads = sum(client.nthreads().values())
    role: dict[Any, tuple[str, int, int]] = {}  # future → (plan | chunk | result, unit index, frames)
    for index, unit in enumerate(units):
        role[client.submit(plan_unit, unit, overrides, params.fit, pure=False)] = ("plan", index, 0)
    pending = as_completed(list(role), loop=client.loop)
    plans: dict[int, Plan] = {}
    results: dict[int, list] = {}  # unit index → its result futures, in job order
    left: dict[int, int] = {}  # unit index → result futures not yet finished
    records: dict[int, UnitRecord] = {}

    def report(record: UnitRecord | None = None) -> None:
        if on_progress is not None:
            on_progress(progress, record)

    def finish(index: int, values: list[dict], error: str | None) -> None:
        unit, plan = units[index], plans.get(index, Plan())
        records[index] = UnitRecord(unit.name, unit.path, dict(unit.metadata), list(plan.ignored), values, error)
        progress.units_done += 1
        report(records[index])

    for future in pending:
        kind, index, n_frames = role.pop(future)
        if kind == "chunk":
            progress.frames_done += 0 if future.status == "error" else n_frames
            report()
        elif kind == "result":
            left[index] -= 1
            if not left[index]:
                finish(index, *unit_outcome(results.pop(index)))
        else:
            plan = plans[index] = outcome(future)
            if isinstance(plan, str):
                plans[index] = Plan()
                finish(index, [], plan)
            elif plan.failure is not None:
                finish(index, [], plan.failure.message)
                continue
            results[index] = submit_unit(client, plan, overrides, params, (index, len(units), threads), role,
                                         pending)
            left[index] = len(results[index])
            progress.frames_total += sum(len(job.paths) for job in plan.jobs if job.kind == "burst")
            report()
    return [records[i] for i in range(len(units))]


def submit_unit(client, plan: Plan, overrides: Overrides, params: FleetParameters, where: tuple[int, int, int],
                role: dict, pending) -> list:
    """Submit a unit's jobs; returns their result futures in job order (each, and each chunk, registered
    in ``role`` and added to ``pending``). ``where`` is (unit index, units, cluster threads)."""
    index, n_units, threads = where
    futures = []
    for job in plan.jobs:
        if job.kind in ("whole", "sweep"):
            task = fit_whole if job.kind == "whole" else sweep_whole
            futures.append(client.submit(task, job.paths, overrides, params.fit, pure=False))
            continue
        fit, chunks, runs = submit_burst(client, job, overrides, params,
                                         task_frames(len(job.paths), n_units, threads, params))
        futures.append(fit)
        for chunk, paths in zip(chunks, runs):
            role[chunk] = ("chunk", index, len(paths) + int(chunk is chunks[0]))
            pending.add(chunk)
    for future in futures:
        role[future] = ("result", index, 0)
        pending.add(future)
    return futures


def outcome(future) -> Any:
    """A task's value (waiting for it, and for its recomputation if a lost worker held it), or for a task
    that raised — a bug, or a worker lost more often than Dask retries — the error in one line."""
    try:
        return future.result()
    except Exception as err:
        return f"internal error: {type(err).__name__}: {err}"


def unit_outcome(futures: list) -> tuple[list[dict], str | None]:
    """A unit's results and its first error (bad input as ``ptc fit`` words it, else the internal error)."""
    values, errors = [], []
    for value in map(outcome, futures):
        if isinstance(value, str):
            errors.append(value)
        elif isinstance(value, Failure):
            errors.append(value.message)
        else:
            values.append(value)
    return values, (errors[0] if errors else None)


# --- the fleet summary ----------------------------------------------------------------------------------

def result_iso(result: dict):
    """The ISO a result's figures belong to: gain and read noise follow the ISO (analog gain), so figures
    are compared across units at equal ISO (None when unknown)."""
    return result.get("inputs", {}).get("iso")


def fit_results(result: dict) -> list[dict]:
    """The ``ptc.fit/1`` objects of a result: itself, or a sweep's per-ISO results."""
    if result.get("schema") == SWEEP_SCHEMA:
        return [setting["result"] for setting in result.get("settings", [])]
    return [result]


def fleet_summary(records: list[UnitRecord], params: FleetParameters = FleetParameters()) -> dict:
    """Per figure of the results' summaries and per ISO: the distribution over units
    — median, robust spread (1.4826 · MAD), min and max with their unit — and the outlier units, more than
    ``outlier_sigma`` robust σ from the median (only with at least ``min_units`` values and a spread > 0)."""
    values: dict[tuple, list[tuple[str, float, str]]] = {}
    for record in records:
        for result in (r for each in record.results for r in fit_results(each)):
            for figure, estimate in result.get("summary", {}).items():
                if isinstance(estimate, dict) and isinstance(estimate.get("value"), (int, float)):
                    values.setdefault((figure, result_iso(result)), []).append(
                        (record.unit, float(estimate["value"]), estimate.get("unit", "")))
    figures = [figure_distribution(figure, iso, points, params) for (figure, iso), points in values.items()]
    failed = [r.unit for r in records if r.error is not None]
    return {"units": len(records), "units_failed": failed, "figures": figures}


def figure_distribution(figure: str, iso, points: list[tuple[str, float, str]],
                        params: FleetParameters) -> dict:
    """One figure's distribution over the units that have it (see :func:`fleet_summary`)."""
    x = np.array([v for _, v, _ in points])
    median = float(np.median(x))
    spread = MAD_TO_SIGMA * float(np.median(np.abs(x - median))) if len(x) >= params.min_units else None
    low, high = int(np.argmin(x)), int(np.argmax(x))
    outliers = []
    if spread:
        outliers = [{"unit": unit, "value": value, "robust_sigmas": (value - median) / spread}
                    for unit, value, _ in points if abs(value - median) > params.outlier_sigma * spread]
    return {"figure": figure, "iso": iso, "unit_of_measure": points[0][2],
            "n_units": len(points), "median": median, "robust_sigma": spread,
            "min": {"value": float(x[low]), "unit": points[low][0]},
            "max": {"value": float(x[high]), "unit": points[high][0]}, "outliers": outliers}


def fleet_document(records: list[UnitRecord], engine: dict, params: FleetParameters = FleetParameters()) -> dict:
    """The ``ptc.fleet/1`` document (docs/schema.md)."""
    return {"schema": SCHEMA, "ptc_version": __version__, "engine": engine,
            "parameters": json_safe(asdict(params)), "units": [r.to_dict() for r in records],
            "summary": fleet_summary(records, params)}
