"""A master library: one folder of master FITS files (darks, biases, flats) and an index of their settings.

The FITS headers are the truth; the index (``ptc-library.json`` in the folder, written atomically)
caches them. Each file's entry carries its size and modification time (ns): a file added, changed or
removed since, or a missing or unreadable index, is read again from the headers. So masters made
earlier or copied in are indexed too, and an index write lost to a concurrent run costs one re-read.

Keys
----
A master is keyed by kind (``dark``, ``bias``, ``flat``), :class:`Settings` (camera, size, CFA,
ISO/gain, offset), exposure (s), temperature class (°C), calibration state (BIASSUB) and filter.
The temperature class is the cooler set point (SET-TEMP) when the header has one, else the measured
CCD-TEMP rounded to a multiple of :data:`TEMPERATURE_BIN_C` (2 °C, the spread one master may span,
``ptc.astro.masters.MAX_TEMPERATURE_SPREAD_C``): a regulated camera's darks at one set point make one master,
an unregulated camera's fall into 2 °C bins.

Matching a light (:func:`select_masters`)
-----------------------------------------
dark : same camera, size, CFA, ISO/gain and offset. Ranked by (1) how far the temperature lies
    beyond the tolerance (0 within it: a mismatch is not corrected, an exposure difference is),
    (2) |ln(light exposure / dark exposure)| (0 when equal within ``ptc.astro.calibrate.EXPOSURE_RTOL``;
    what does not scale linearly — amp glow, hot pixels — errs more the larger the ratio either way),
    (3) |temperature difference|, (4) the longer exposure (scaled down, its noise shrinks).
bias : same camera, size, CFA, ISO/gain and offset; the nearest temperature.
flat : same camera, size, CFA and filter; the nearest in time (DATE-OBS).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import asdict, dataclass, replace
from datetime import datetime
from pathlib import Path

from ptc.accumulate.group import check_distinct_files
from ptc.astro.calibrate import exposure_scale, write_master
from ptc.astro.frametypes import frame_kind
from ptc.astro.masters import MAX_TEMPERATURE_SPREAD_C, check_dark_settings, fits_cards
from ptc.core.atomic import check_target, write_atomically
from ptc.core.errors import InputError
from ptc.core.frame import FrameInfo
from ptc.ingest import FITS_EXTENSIONS, Overrides, read_info
from ptc.ingest.metadata import known_number

INDEX_NAME = "ptc-library.json"
INDEX_SCHEMA = "ptc.library/1"
TEMPERATURE_BIN_C = MAX_TEMPERATURE_SPREAD_C
#: Default of ``--temperature-tolerance``, °C: dark current doubles every ~5–7 °C, so 1 °C is ~10–15 %
#: of it; regulated cameras hold ±0.1–0.3 °C, so only an unreached set point or a missing one warns.
TEMPERATURE_TOLERANCE_C = 1.0
KINDS = ("dark", "bias", "flat")
#: Header keywords read besides the FrameInfo (first synonym present), see ``ptc.astro.masters.fits_cards``.
HEADER_KEYS = {"IMAGETYP": ("IMAGETYP", "FRAMETYP"), "NCOMBINE": ("NCOMBINE",), "OFFSET": ("OFFSET",),
               "SET-TEMP": ("SET-TEMP", "SET_TEMP"), "FILTER": ("FILTER",)}


@dataclass(frozen=True)
class Settings:
    """The sensor settings a master shares with the lights it calibrates.

    camera : ``INSTRUME`` (or ``"Make Model"`` of a raw); width, height : px; cfa_pattern : as FrameInfo;
    iso : ISO speed or gain setting (FrameInfo.iso); gain : FITS ``GAIN``; offset : FITS ``OFFSET``.
    """

    camera: str | None
    width: int
    height: int
    cfa_pattern: str
    iso: float | None
    gain: float | None
    offset: float | None

    def describe(self) -> str:
        """One phrase, e.g. ``ZWO ASI2600MM 6248×4176 mono gain 100 offset 50``."""
        return " ".join([self.camera or "unknown camera", f"{self.width}×{self.height}", self.cfa_pattern,
                         self.describe_gain()])

    def describe_gain(self) -> str:
        """ISO/gain and offset, e.g. ``gain 100 offset 50`` or ``ISO 800``."""
        parts = [f"gain {self.gain:g}" if self.gain is not None else None,
                 f"ISO {self.iso:g}" if self.iso is not None and self.iso != self.gain else None,
                 f"offset {self.offset:g}" if self.offset is not None else None]
        return " ".join(p for p in parts if p) or "ISO/gain unknown"


@dataclass(frozen=True)
class Master:
    """A master (or a frame described the same way) as its header says.

    file : name in the library folder (a frame's path for lights and input frames);
    kind : ``dark``, ``bias``, ``flat`` (``light`` for a light); settings : :class:`Settings`;
    exposure_s : s, None when unknown; temperature_c : measured (CCD-TEMP), °C; set_temperature_c :
    cooler set point (SET-TEMP), °C; bias_subtracted : BIASSUB; n_frames : NCOMBINE; filter : FILTER;
    timestamp : DATE-OBS.
    """

    file: str
    kind: str
    settings: Settings
    exposure_s: float | None
    temperature_c: float | None
    set_temperature_c: float | None
    bias_subtracted: bool
    n_frames: int | None
    filter: str | None
    timestamp: str | None

    @property
    def sensor_temperature_c(self) -> float | None:
        """The measured temperature, else the set point, °C."""
        return self.temperature_c if self.temperature_c is not None else self.set_temperature_c

    @property
    def temperature_class_c(self) -> float | None:
        """The set point, else the measured temperature rounded to TEMPERATURE_BIN_C, °C (None: unknown)."""
        if self.set_temperature_c is not None or self.temperature_c is None:
            return self.set_temperature_c
        return TEMPERATURE_BIN_C * round(self.temperature_c / TEMPERATURE_BIN_C)

    @property
    def key(self) -> tuple:
        """What makes two masters the same: kind, settings, exposure, temperature class, BIASSUB, filter."""
        return (self.kind, self.settings, self.exposure_s, self.temperature_class_c, self.bias_subtracted,
                self.filter)

    def describe(self) -> str:
        """One phrase, e.g. ``dark ZWO ASI2600MM 6248×4176 mono gain 100 offset 50 300 s −10 °C``."""
        temperature = self.temperature_class_c
        parts = [self.kind, self.settings.describe(),
                 f"{self.exposure_s:g} s" if self.exposure_s is not None else "exposure unknown",
                 f"{temperature:g} °C" if temperature is not None else "temperature unknown",
                 "bias-subtracted" if self.bias_subtracted else None, f"filter {self.filter}" if self.filter else None]
        return " ".join(p for p in parts if p)


def describe_frame(info: FrameInfo, cards: dict, kind: str, bias_subtracted: bool, file: str) -> Master:
    """A frame's library description from its FrameInfo and header keywords (:data:`HEADER_KEYS`)."""
    settings = Settings(info.camera, info.width, info.height, info.cfa_pattern, info.iso, info.gain_setting,
                        known_number(cards.get("OFFSET")))
    n_frames = known_number(cards.get("NCOMBINE"))
    filter_name = str(cards.get("FILTER", "")).strip() or None
    return Master(file, kind, settings, info.exposure_s, info.temperature_c, known_number(cards.get("SET-TEMP")),
                  bias_subtracted, None if n_frames is None else int(n_frames), filter_name, info.timestamp)


def read_master(path: str | Path) -> Master:
    """A library entry from a master's FITS header; InputError when the file is not a master ptc can use."""
    path = str(path)
    info = read_info(path)
    if info.format != "fits":
        raise InputError(path, "a master must be a FITS file")
    cards = fits_cards(path, HEADER_KEYS)
    image_type = str(cards.get("IMAGETYP", "")).strip()
    kind = frame_kind(image_type)
    if kind is None:
        raise InputError(path, f"IMAGETYP '{image_type}' is not a dark, bias or flat" if image_type
                         else "no IMAGETYP or FRAMETYP saying dark, bias or flat")
    entry = describe_frame(info, cards, kind, bool(cards.get("BIASSUB", False)), Path(path).name)
    if "master" not in image_type.lower() and (entry.n_frames or 1) < 2:
        raise InputError(path, f"not a master (IMAGETYP '{image_type}', NCOMBINE {entry.n_frames or 'absent'})")
    return entry


def master_name(entry: Master) -> str:
    """The file name a master gets in the library, made from its key, e.g.
    ``dark_ZWO-ASI2600MM_6248x4176_mono_gain100_offset50_300s_-10C.fits``."""
    s, temperature = entry.settings, entry.temperature_class_c
    parts = [entry.kind, s.camera or "unknown-camera", f"{s.width}x{s.height}", s.cfa_pattern,
             f"gain{s.gain:g}" if s.gain is not None else None,
             f"iso{s.iso:g}" if s.iso is not None and s.iso != s.gain else None,
             f"offset{s.offset:g}" if s.offset is not None else None,
             f"{entry.exposure_s:g}s" if entry.exposure_s is not None else "exposure-unknown",
             f"{temperature:g}C" if temperature is not None else "temperature-unknown",
             "biassub" if entry.bias_subtracted else None, entry.filter]
    return "_".join(re.sub(r"[^A-Za-z0-9.+-]+", "-", p.strip()) for p in parts if p and p.strip()) + ".fits"


# ---------------------------------------------------------------------------------------------
# The folder and its index.

@dataclass
class Library:
    """A library folder as read: its masters (file name → entry), the FITS files not indexed (file name →
    reason), each file's (size in bytes, mtime in ns), and whether the index on disk says the same."""

    folder: Path
    masters: dict[str, Master]
    skipped: dict[str, str]
    stamps: dict[str, tuple[int, int]]
    index_current: bool

    def of_kind(self, kind: str) -> list[Master]:
        """The masters of one kind, by file name."""
        return [m for m in self.masters.values() if m.kind == kind]

    def with_key(self, key: tuple) -> Master | None:
        """The master with this key, if any."""
        return next((m for m in self.masters.values() if m.key == key), None)

    def path(self, entry: Master) -> str:
        """The file of an entry."""
        return str(self.folder / entry.file)


def open_library(folder: str | Path, missing_ok: bool = False) -> Library:
    """Read a library folder: entries of unchanged files from the index, the other FITS files' headers.

    Raises InputError when the folder does not exist (an empty library with ``missing_ok``).
    """
    folder = Path(folder)
    if not folder.is_dir():
        if missing_ok and not folder.exists():
            return Library(folder, {}, {}, {}, False)
        raise InputError(str(folder), "is not a folder" if folder.exists() else "no such library folder")
    cached = _read_index(folder / INDEX_NAME)
    masters, skipped, stamps = {}, {}, {}
    for path in sorted(folder.iterdir()):
        if path.name.startswith(".") or path.suffix.lower() not in FITS_EXTENSIONS or not path.is_file():
            continue
        status = path.stat()
        stamps[path.name] = (status.st_size, status.st_mtime_ns)
        stamp, found = cached.get(path.name, (None, None))
        if stamp != stamps[path.name]:
            try:
                found = read_master(path)
            except InputError as err:
                found = err.reason
        if isinstance(found, Master):
            masters[path.name] = found
        else:
            skipped[path.name] = found
    library = Library(folder, masters, skipped, stamps, False)
    library.index_current = cached == _entries(library)
    return library


def _entries(library: Library) -> dict[str, tuple[tuple[int, int], Master | str]]:
    """File name → (stamp, entry or the reason it is not indexed)."""
    return {name: (stamp, library.masters.get(name) or library.skipped[name]) for name, stamp in library.stamps.items()}


def index_text(library: Library) -> str:
    """The index document (``ptc.library/1`` JSON): per file its size, mtime and entry or reason."""
    files = {}
    for name, ((size, mtime), found) in _entries(library).items():
        entry = {"size_bytes": size, "mtime_ns": mtime}
        entry.update({"master": asdict(found)} if isinstance(found, Master) else {"not_indexed": found})
        files[name] = entry
    return json.dumps({"schema": INDEX_SCHEMA, "files": files}, indent=1, ensure_ascii=False) + "\n"


def _read_index(path: Path) -> dict[str, tuple[tuple[int, int], Master | str]]:
    """The entries of an index file; {} when it is missing, unreadable or of another schema (rebuilt)."""
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
        if document.get("schema") != INDEX_SCHEMA:
            return {}
        entries = {}
        for name, entry in document["files"].items():
            found = entry.get("not_indexed")
            if found is None:
                fields = entry["master"]
                found = Master(**{**fields, "settings": Settings(**fields["settings"])})
            entries[name] = ((entry["size_bytes"], entry["mtime_ns"]), found)
        return entries
    except (OSError, ValueError, TypeError, KeyError, AttributeError):
        return {}


def save_index(library: Library) -> None:
    """Write the index atomically (it replaces the previous one)."""
    write_atomically(library.folder / INDEX_NAME, index_text(library), force=True)
    library.index_current = True


# ---------------------------------------------------------------------------------------------
# Making masters into the library: one per group of darks with equal keys.

@dataclass(frozen=True)
class PlannedMaster:
    """One master dark to make: its entry (key and file name; the measured values come from its header
    once written), its darks and biases, and the entry it replaces (``--force``)."""

    entry: Master
    darks: list[str]
    biases: list[str]
    replaces: Master | None


def _group(paths: list[str], overrides: Overrides, kind: str, bias_subtracted: bool,
           key=lambda entry: entry.key) -> dict:
    """Frames grouped by ``key`` of their description: key → [(entry, FrameInfo)], in order of appearance.

    A ptc product among them (PTCCAL in its header) is refused here, before any group is combined.
    """
    groups: dict = {}
    for path in paths:
        info, cards = read_info(path, overrides), fits_cards(path, HEADER_KEYS)
        if cards.get("PTCCAL"):
            raise InputError(path, f"is already a ptc calibration product (PTCCAL='{cards['PTCCAL']}'); give raw frames")
        entry = describe_frame(info, cards, kind, bias_subtracted, path)
        groups.setdefault(key(entry), []).append((entry, info))
    return groups


def plan_darks(library: Library, dark_paths: list[str], bias_paths: list[str], overrides: Overrides,
               force: bool = False) -> list[PlannedMaster]:
    """One master per group of darks with equal keys; every refusal is raised here, before any work.

    Biases are grouped by :class:`Settings`; each dark group takes the biases of its settings.
    Refused: a file given twice or already a ptc product, a group whose darks span more than 2 °C, a group without biases (when biases are given),
    a key the library already holds (unless ``force``), a file name taken by another master or file.
    """
    dark_paths, bias_paths = [str(p) for p in dark_paths], [str(p) for p in bias_paths]
    check_distinct_files(dark_paths + bias_paths)
    biases = _group(bias_paths, overrides, "bias", False, key=lambda entry: entry.settings)
    plans, names = [], {}
    for members in _group(dark_paths, overrides, "dark", bool(bias_paths)).values():
        entry = replace(members[0][0], file=master_name(members[0][0]))
        darks = [member.file for member, _ in members]
        try:
            check_dark_settings([info for _, info in members])
        except InputError as err:
            raise InputError(darks[0], f"{err.reason} (the {len(darks)} darks of {entry.file})") from None
        if bias_paths and entry.settings not in biases:
            raise InputError(darks[0], f"no bias frames with its settings ({entry.settings.describe()})")
        if entry.file in names:
            raise InputError(darks[0], f"its master would share the name {entry.file} with that of {names[entry.file]}")
        names[entry.file] = darks[0]
        plans.append(PlannedMaster(entry, darks, [e.file for e, _ in biases.get(entry.settings, [])],
                                   _replaced(library, entry, force)))
    return plans


def _replaced(library: Library, entry: Master, force: bool) -> Master | None:
    """The master with ``entry``'s key that ``force`` lets it replace; InputError when it may not be written."""
    existing = library.with_key(entry.key)
    if existing is not None and not force:
        raise InputError(library.path(existing), f"is already the library's {entry.describe()} (use --force to replace it)")
    taken = library.masters.get(entry.file)
    if taken is not None and taken.key != entry.key:
        raise InputError(library.path(taken), f"is another master ({taken.describe()}); move it out of the library")
    if library.folder.is_dir():
        check_target(library.folder / entry.file, force)
    return existing


def store_master(library: Library, plan: PlannedMaster, master, defects) -> tuple[Library, Master]:
    """Write a master dark into the library (atomically), remove the one it replaces, update the index.

    Returns the library as it now is and the new master's entry (read back from its header).
    """
    try:
        library.folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise InputError(str(library.folder), f"cannot create the library folder: {err.strerror}") from None
    write_master(library.path(plan.entry), master, defects, force=True)
    if plan.replaces is not None and plan.replaces.file != plan.entry.file:
        Path(library.path(plan.replaces)).unlink(missing_ok=True)
    library = open_library(library.folder)
    save_index(library)
    return library, library.masters[plan.entry.file]


# ---------------------------------------------------------------------------------------------
# Choosing the masters of a light.

def light_entry(path: str, overrides: Overrides = Overrides()) -> Master:
    """A light described like a master (file = its path), from its header."""
    return describe_frame(read_info(path, overrides), fits_cards(str(path), HEADER_KEYS), "light", False, str(path))


def _show(value) -> str:
    if value is None:
        return "unknown"
    if isinstance(value, bool):
        return "yes" if value else "no"
    return f"{value:g}" if isinstance(value, float) else str(value)


#: (label, what is compared, how it is shown) — a master must equal the light in each.
CAMERA = ("camera", lambda m: m.settings.camera, lambda m: _show(m.settings.camera))
GEOMETRY = ("size and CFA", lambda m: (m.settings.width, m.settings.height, m.settings.cfa_pattern),
            lambda m: f"{m.settings.width}×{m.settings.height} {m.settings.cfa_pattern}")
GAIN = ("ISO/gain/offset", lambda m: (m.settings.iso, m.settings.gain, m.settings.offset),
        lambda m: m.settings.describe_gain())
EXPOSURE_KNOWN = ("exposure time", lambda m: m.exposure_s is not None,
                  lambda m: "known" if m.exposure_s is not None else "unknown (give --exposure)")
NOT_BIAS_SUBTRACTED = ("bias-subtracted (no master bias to add back)", lambda m: m.bias_subtracted,
                       lambda m: _show(m.bias_subtracted))
FILTER = ("filter", lambda m: m.filter, lambda m: _show(m.filter))


def _matching(candidates: list[Master], light: Master, criteria) -> tuple[list[Master], str | None]:
    """The candidates equal to the light in every criterion, or [] and what the first unmet one was."""
    if not candidates:
        return [], None
    for label, value, show in criteria:
        kept = [m for m in candidates if value(m) == value(light)]
        if not kept:
            found = ", ".join(sorted({show(m) for m in candidates}))
            return [], f"its {label} is {show(light)}, the library's have {found}"
        candidates = kept
    return candidates, None


def temperature_difference_c(light: Master, master: Master) -> float | None:
    """Light minus master temperature, °C (None when either is unknown)."""
    if light.sensor_temperature_c is None or master.sensor_temperature_c is None:
        return None
    return light.sensor_temperature_c - master.sensor_temperature_c


def _temperature_distance_c(light: Master, master: Master) -> float:
    """|light − master temperature|, °C (inf when either is unknown)."""
    difference = temperature_difference_c(light, master)
    return math.inf if difference is None else abs(difference)


def _seconds_apart(a: str | None, b: str | None) -> float:
    """|a − b| in seconds for two ISO 8601 times; inf when either is unknown or unreadable."""
    try:
        return abs((datetime.fromisoformat(a) - datetime.fromisoformat(b)).total_seconds())
    except (TypeError, ValueError):
        return math.inf


@dataclass(frozen=True)
class Selection:
    """The masters chosen for one light, and how.

    light : the light's description; dark : the master dark; bias, flat : chosen masters (None when not
    looked for, or none matches: ``missing`` names those); folder : the library; tolerance_c : °C.
    """

    light: Master
    dark: Master
    bias: Master | None
    flat: Master | None
    missing: tuple[str, ...]
    folder: Path
    tolerance_c: float

    @property
    def exposure_ratio(self) -> float:
        """Light / dark exposure: the dark-current scale (1 when equal)."""
        return exposure_scale(self.light.exposure_s, self.dark.exposure_s)

    @property
    def temperature_difference_c(self) -> float | None:
        """Light minus dark temperature, °C (None when either is unknown)."""
        return temperature_difference_c(self.light, self.dark)

    def paths(self) -> dict[str, str]:
        """Role (dark, bias, flat) → file of each chosen master."""
        chosen = {"dark": self.dark, "bias": self.bias, "flat": self.flat}
        return {role: str(self.folder / m.file) for role, m in chosen.items() if m is not None}

    def warnings(self) -> list[str]:
        """A line when the dark's temperature is off by more than the tolerance."""
        difference = self.temperature_difference_c
        if difference is None or abs(difference) <= self.tolerance_c:
            return []
        return [f"{self.light.file}: {abs(difference):.1f} °C {'warmer' if difference > 0 else 'colder'} than the "
                f"master dark {self.dark.file} ({self.light.sensor_temperature_c:g} vs "
                f"{self.dark.sensor_temperature_c:g} °C), more than the {self.tolerance_c:g} °C tolerance"]

    def dark_choice(self) -> str:
        """``exposure equal`` or ``nearest exposure 300 s, scaled x0.4`` (ASCII: it goes into DARKSEL)."""
        if self.exposure_ratio == 1.0:
            return "exposure equal"
        return f"nearest exposure {self.dark.exposure_s:g} s, scaled x{self.exposure_ratio:.4g}"

    def cards(self) -> dict:
        """FITS keywords saying how the dark was chosen: DARKSEL, DARKTEMP (°C, when known)."""
        cards = {"DARKSEL": self.dark_choice()[:68], "DARKTEMP": self.dark.sensor_temperature_c}
        return {k: v for k, v in cards.items() if v is not None}

    def describe(self) -> str:
        """One log line: which masters, and how the dark was chosen."""
        difference = self.temperature_difference_c
        temperature = "temperature not compared" if difference is None else f"ΔT {difference:+.1f} °C"
        parts = [f"dark {self.dark.file} ({self.dark_choice()}, {temperature})"]
        parts += [f"{role} {m.file}" for role, m in (("bias", self.bias), ("flat", self.flat)) if m is not None]
        parts += [f"no matching master {role}" for role in self.missing]
        return f"{self.light.file}: " + "; ".join(parts)


def select_masters(library: Library, light: Master, tolerance_c: float = TEMPERATURE_TOLERANCE_C,
                   bias_given: bool = False, flat_given: bool = False) -> Selection:
    """The library's masters for one light (module docstring: the rules).

    A bias (flat) is looked for unless one is given; a bias-subtracted dark is only chosen with a bias.
    Raises InputError naming the light and the first setting no master dark matches.
    """
    missing = []
    bias = flat = None
    if not bias_given:
        biases, _ = _matching(library.of_kind("bias"), light, (CAMERA, GEOMETRY, GAIN))
        bias = min(biases, key=lambda m: (_temperature_distance_c(light, m), m.file), default=None)
        missing += ["bias"] * (bias is None)
    if not flat_given:
        flats, _ = _matching(library.of_kind("flat"), light, (CAMERA, GEOMETRY, FILTER))
        flat = min(flats, key=lambda m: (_seconds_apart(light.timestamp, m.timestamp), m.file), default=None)
        missing += ["flat"] * (flat is None)
    criteria = (CAMERA, GEOMETRY, GAIN, EXPOSURE_KNOWN) + (() if bias_given or bias else (NOT_BIAS_SUBTRACTED,))
    darks, unmet = _matching(library.of_kind("dark"), light, criteria)
    if not darks:
        raise InputError(light.file, f"no master dark in {library.folder} matches: {unmet or 'the library has none'}")

    def rank(dark: Master) -> tuple:
        distance = _temperature_distance_c(light, dark)
        excess = max(distance - tolerance_c, 0.0) if math.isfinite(distance) else 0.0
        scale = exposure_scale(light.exposure_s, dark.exposure_s)
        return excess, abs(math.log(scale)), distance, -(dark.exposure_s or 0.0), dark.file

    return Selection(light, min(darks, key=rank), bias, flat, tuple(missing), library.folder, tolerance_c)
