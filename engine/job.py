"""Batch job files: parse, validate up front, and resolve into tasks with stable keys.

A job file is TOML::

    name = "paper_gear_grid"          # optional (default: the file's stem)
    description = "..."               # optional
    solver = "qss"                    # "qss", "ocp" or ["qss", "ocp"]
    circuits = ["paper_800m", "my_track.csv", "bundled:closed"]
    chunk = 50                        # optional: QSS laps per worker submission

    [[vehicles]]
    name = "paper"                    # bundled name or path (relative to the job file)
    label = "paper"                   # optional, unique
    overrides = { "driveline.efficiency" = 0.92 }

    [grid]                            # Cartesian product of all keys
    driveline.final_drive = { start = 1, stop = 30, num = 30 }
    driveline.motor_ratio = [2, 5, 15]

    [qss]                             # options of qss.solve
    start = "auto"                    # "auto" (flying if closed, else standing), ...
    ds = 1.0                          # m, load the track at this spacing (as qss --ds)

    [ocp]                             # options of the OCP solver
    transcription = "trapezoidal"
    n = 400

Every task is a (solver, vehicle after overrides and grid values, circuit, options)
combination. Its key is the SHA-256 of the fully resolved inputs: the vehicle's
``to_dict()``, a digest of the track's arrays (s, kappa, widths), the solver, its
options with defaults filled in, the vehicle and circuit labels, ``hybridlap.__version__``
and :func:`code_version` (a hash of the model's and solvers' source files), so a resumed
run never reuses a result computed by other code.

Limits, checked before any task is built (``--check`` included): at most
:data:`MAX_TASKS` tasks (counted from the axes' lengths; ``--max-tasks`` raises it),
the track's mesh limits on ``[qss] ds`` (:func:`hybridlap.track.check_mesh`: at least
``MIN_DS``, at most :data:`MAX_TRACK_POINTS` points), and at most
:data:`MAX_OCP_POINTS` OCP mesh points (``[ocp] n``, or the circuit's length over
``[ocp] ds``).
"""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import itertools
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import hybridlap
from hybridlap import InputError, Track, Vehicle
from hybridlap.errors import MAX_INPUT_BYTES, read_input
from hybridlap.params import RATIO_PATHS, require_file_key
from hybridlap.track import MAX_POINTS, MIN_DS, check_mesh

SOLVERS = ("qss", "ocp")
TOP_KEYS = ("name", "description", "solver", "vehicles", "circuits", "grid", "qss", "ocp",
            "chunk")
VEHICLE_KEYS = ("name", "label", "overrides")
CIRCUIT_KEYS = ("name", "label")
RANGE_KEYS = ("start", "stop", "num", "step")
QSS_START = ("auto", "flying", "standing", "paper")
#: circuit selectors that expand to bundled circuits
SELECTORS = ("bundled:all", "bundled:closed", "bundled:open")
#: fallback OCP option names, used when the ocp package cannot be inspected
OCP_FALLBACK_OPTIONS = ("free", "transcription", "width", "n", "ds", "bounds", "start", "v0",
                        "options", "recover", "verbose")
DEFAULT_CHUNK = 50
#: most tasks a job may have unless ``--max-tasks`` (``load_job(max_tasks=...)``) raises it
MAX_TASKS = 100_000
#: most points of a QSS lap after ``[qss] ds`` resampling: the track's own limit
MAX_TRACK_POINTS = MAX_POINTS
#: most OCP mesh points (``[ocp] n``, or the circuit's length over ``[ocp] ds``)
MAX_OCP_POINTS = 20_000
#: largest job file read (bytes); a job file is a few kB
MAX_JOB_BYTES = 10_000_000
#: source files hashed into every task key (:func:`code_version`): package -> recursive
CODE_PACKAGES = (("hybridlap", False), ("hybridlap.qss", True), ("hybridlap.ocp", True))


@dataclass(frozen=True)
class Circuit:
    """A resolved circuit of a job."""

    label: str
    track: Track
    digest: str  #: SHA-256 of the track's name, closed flag, length, s, kappa, widths
    src: str = ""  #: what it was loaded from: a bundled name or a path
    mesh_ds: float | None = None  #: the spacing it was loaded at (m), None: as loaded

    def describe(self) -> dict[str, Any]:
        """Return the JSON-ready description stored with each task's inputs."""
        tr = self.track
        out = {"label": self.label, "name": tr.name, "source": str(tr.source),
               "closed": bool(tr.closed), "length_m": float(tr.length), "points": int(tr.n),
               "digest": self.digest}
        if self.mesh_ds is not None:
            out["mesh_ds_m"] = self.mesh_ds
        return out


@dataclass
class Task:
    """One lap to solve: everything a worker needs, plus what the journal stores.

    Attributes
    ----------
    key : str
        SHA-256 (hex) of the resolved inputs and the labels: the journal's key.
    solver : str
        ``"qss"`` or ``"ocp"``.
    vehicle_label : str
        Label of the job's vehicle entry.
    circuit : Circuit
        The resolved circuit.
    params : dict
        Grid values of this task, by dotted parameter path.
    vehicle : Vehicle
        The vehicle after overrides and grid values.
    options : dict
        Solver options with defaults filled in (``start`` resolved).
    inputs_json : str
        Canonical JSON of everything ``key`` is hashed from, stored in the journal.
    group : tuple
        (solver, vehicle label, circuit label, options JSON): tasks of one group may share
        a QSS chunk.
    """

    key: str
    solver: str
    vehicle_label: str
    circuit: Circuit
    params: dict[str, Any]
    vehicle: Vehicle
    options: dict[str, Any]
    inputs_json: str
    group: tuple = field(default=())


@dataclass
class Job:
    """A validated job file.

    Attributes
    ----------
    path : Path
        The job file.
    name : str
        Job name (the file's stem unless ``name`` is given).
    description : str
        Free text from the file.
    solvers : tuple of str
        Solvers to run, ``"qss"`` and/or ``"ocp"``.
    vehicles : list of (str, Vehicle)
        (label, vehicle after overrides) pairs.
    circuits : list of Circuit
        The resolved circuits.
    grid : dict
        Values of each swept parameter, by dotted path.
    options : dict
        Options of each solver, with defaults filled in.
    chunk : int
        QSS laps per worker submission (at most).
    text_sha : str
        SHA-256 (hex) of the job file's text.
    tasks : list of Task
        The resolved tasks, without repeats (empty if not resolved).
    size : int
        Tasks before removing repeats.
    notes : list of str
        Remarks for the user, one line each.
    """

    path: Path
    name: str
    description: str
    solvers: tuple[str, ...]
    vehicles: list[tuple[str, Vehicle]]
    circuits: list[Circuit]
    grid: dict[str, list[Any]]
    options: dict[str, dict[str, Any]]
    chunk: int
    text_sha: str
    tasks: list[Task] = field(default_factory=list)
    #: tasks before removing repeats: solvers x circuits x vehicles x grid axes' lengths
    size: int = 0
    #: remarks for the user (e.g. two labels that give identical laps), one line each
    notes: list[str] = field(default_factory=list)


# ---------------------------------------------------------------------------- helpers
def _canon(obj: Any) -> str:
    """Canonical JSON (sorted keys, no spaces): the text that keys are hashed from."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=_json_default)


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def track_digest(track: Track) -> str:
    """Return the SHA-256 of a track's content (name, closed, length, s, kappa, widths)."""
    h = hashlib.sha256()
    h.update(_canon({"name": track.name, "closed": bool(track.closed),
                     "length": float(track.length)}).encode())
    for a in (track.s, track.kappa, track.w_left, track.w_right):
        h.update(np.ascontiguousarray(a, dtype="<f8").tobytes())
    return h.hexdigest()


_CODE: dict[str, str] = {}


def code_files() -> list[Path]:
    """Return the source files :func:`code_version` hashes, sorted.

    The model package's own modules (``hybridlap/*.py``), every module of the QSS and OCP
    solvers, and the batch worker (which turns a result into journal columns).
    """
    files: list[Path] = []
    for name, recursive in CODE_PACKAGES:
        spec = importlib.util.find_spec(name)
        for d in (spec.submodule_search_locations or []) if spec else []:
            files += (Path(d).rglob if recursive else Path(d).glob)("*.py")
    files.append(Path(__file__).with_name("worker.py"))
    return sorted(set(files))


def code_version() -> str:
    """SHA-256 of the model's and solvers' source code (computed once per process).

    Hashes each file of :func:`code_files` by its path relative to its package and its
    bytes. Any edit changes it, comments included: a false recompute costs time, a result
    kept from other code would be a silent wrong answer.
    """
    if "sha" not in _CODE:
        h = hashlib.sha256()
        for f in code_files():
            try:
                data = f.read_bytes()
            except OSError:  # pragma: no cover - a file removed under us
                data = b"<unreadable>"
            h.update(f"{f.parent.name}/{f.name}\0{len(data)}\0".encode())
            h.update(data)
        _CODE["sha"] = h.hexdigest()
    return _CODE["sha"]


def task_key(solver: str, options_json: str, track_dig: str, vehicle_json: str,
             vehicle_label: str = "", circuit_label: str = "") -> str:
    """Return the stable key of a task from its canonical parts (see the module doc).

    The labels are part of the key: two labels are two rows of results, even when
    their cars (or circuits) are identical, so neither is silently dropped.
    """
    content = hashlib.sha256(_content(solver, options_json, track_dig,
                                      vehicle_json).encode()).hexdigest()
    return hashlib.sha256((content + "\nlabels=" + json.dumps(
        [vehicle_label, circuit_label])).encode()).hexdigest()


def _content(solver: str, options_json: str, track_dig: str, vehicle_json: str) -> str:
    """Return the text of a lap's physical inputs and the code (no labels)."""
    return "\n".join([f"hybridlap={hybridlap.__version__}", f"code={code_version()}",
                      f"solver={solver}", f"options={options_json}", f"track={track_dig}",
                      f"vehicle={vehicle_json}"])


def _nice(x: float) -> float | int:
    """Round grid values to 12 significant digits (hides linspace round-off)."""
    return float(f"{float(x):.12g}")


def _flatten(d: dict[str, Any], prefix: str = "", is_leaf: Any = None) -> dict[str, Any]:
    """Flatten nested TOML tables into dotted keys (``is_leaf(value)`` stops descent)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        path = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, dict) and not (is_leaf and is_leaf(v)):
            out.update(_flatten(v, path, is_leaf))
        else:
            out[path] = v
    return out


def _is_range(v: Any) -> bool:
    return isinstance(v, dict) and "start" in v


class _Ctx:
    """The job file being read: builds errors that name the file, line and key."""

    def __init__(self, path: Path, text: str):
        self.path = path
        self.lines = text.splitlines()

    def line_of(self, key: str) -> int | None:
        last = key.split(".")[-1].strip('"')
        cands = (f"{key} ", f"{key}=", f'"{key}"', f"{last} ", f"{last}=", f'"{last}"')
        for i, line in enumerate(self.lines, 1):
            s = line.strip()
            if not s.startswith("#") and any(s.startswith(c) or f" {c}" in s or f"{{{c}" in s
                                             for c in cands):
                return i
        return None

    def error(self, where: str, msg: str, key: str | None = None) -> InputError:
        line = self.line_of(key) if key else None
        loc = f"line {line}: {where}" if line else where
        return InputError(msg, str(self.path), loc)


# ---------------------------------------------------------------------------- reading
def _text_problem(p: Path, limit: int = MAX_JOB_BYTES) -> tuple[str | None, str]:
    """Read ``p`` as UTF-8 text: ``(None, text)``, or ``(what is wrong, "")``.

    Through the model's one guarded reader (:func:`hybridlap.errors.read_input`): a
    directory, a special, unreadable, huge, empty, binary or UTF-16/32 file is named,
    never a traceback.
    """
    if not p.exists() and not p.is_symlink():
        return "no such file", ""
    try:
        return None, read_input(p, "text file", max_bytes=limit)
    except InputError as exc:
        return exc.detail, ""


def load_job(path: str | Path, resolve: bool = True, max_tasks: int = MAX_TASKS) -> Job:
    """Read and validate a job file; with ``resolve``, build all its tasks.

    Parameters
    ----------
    path : str or Path
        The job's TOML file, or the name of a bundled job (``paper_gear_grid``; see
        :func:`hybridlap.engine.jobs.bundled_jobs`).
    resolve : bool
        Also build every task (vehicle after overrides and grid values, key, inputs).
        This validates every grid value against every vehicle.
    max_tasks : int
        Refuse a job of more tasks than this (counted from the grid's axes before any
        task is built; default :data:`MAX_TASKS`).

    Returns
    -------
    Job

    Raises
    ------
    InputError
        Naming the job file, the line where known, and the bad key, with what was
        expected.
    """
    from .jobs import bundled_jobs, resolve_job

    p = Path(resolve_job(str(path)))
    why, text = _text_problem(p)
    if why == "no such file":
        names = ", ".join(bundled_jobs()) or "none"
        why = f"no such job file (bundled jobs: {names})"
    if why is not None:
        raise InputError(why, str(p))
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"not valid TOML: {exc}", str(p)) from None
    ctx = _Ctx(p, text)
    unknown = [k for k in data if k not in TOP_KEYS]
    if unknown:
        raise ctx.error(unknown[0], f"unknown key {unknown[0]!r}; expected one of: "
                        f"{', '.join(TOP_KEYS)}", unknown[0])
    name = data.get("name", p.stem)
    if not isinstance(name, str) or not name.strip():
        raise ctx.error("name", "expected a non-empty string", "name")
    desc = data.get("description", "")
    if not isinstance(desc, str):
        raise ctx.error("description", "expected a string", "description")
    solvers = _read_solvers(ctx, data)
    chunk = data.get("chunk", DEFAULT_CHUNK)
    if isinstance(chunk, bool) or not isinstance(chunk, int) or not 1 <= chunk <= 100_000:
        raise ctx.error("chunk", f"expected an integer number of laps from 1 to 100000, got "
                        f"{chunk!r}", "chunk")
    options = {s: _read_options(ctx, data, s, solvers) for s in SOLVERS}
    vehicles = _read_vehicles(ctx, data)
    circuits = _read_circuits(ctx, data)
    specs = _grid_specs(ctx, data)
    size = len(solvers) * len(circuits) * len(vehicles) * math.prod(n for _, _, n in specs)
    if size > max_tasks:
        axes = " x ".join([f"{len(solvers)} solver(s)", f"{len(circuits)} circuit(s)",
                           f"{len(vehicles)} vehicle(s)"] + [f"{n:,} ({k})" for k, _, n in specs])
        raise ctx.error("[grid]", f"the job has {size:,} tasks ({axes}), more than the limit "
                        f"of {max_tasks:,}; shrink the grid or raise the limit with "
                        "--max-tasks N", specs[0][0] if specs else None)
    for solver in solvers:
        for circ in circuits:
            _check_points(ctx, solver, options[solver], circ)
    grid = _read_grid(ctx, specs, vehicles)
    job = Job(p, name.strip(), desc, solvers, vehicles, circuits, grid, options, chunk,
              hashlib.sha256(text.encode()).hexdigest(), size=size)
    if resolve:
        job.tasks = _resolve(ctx, job)
    return job


def _check_points(ctx: _Ctx, solver: str, opts: dict[str, Any], circ: Circuit) -> None:
    """Refuse a lap whose point count (after ds or n) is over its documented maximum."""
    length = float(circ.track.length)
    if solver == "qss":
        ds = opts.get("ds")
        if ds is not None:
            try:  # the model's own limit (MIN_DS, MAX_POINTS), before any array is built
                check_mesh(length, ds, what="ds")
            except InputError as exc:
                raise ctx.error("[qss] ds", f"circuit {circ.label!r}: {exc.detail}",
                                "ds") from None
        return
    n = opts.get("n")
    if n is not None:
        if n > MAX_OCP_POINTS:
            raise ctx.error("[ocp] n", f"expected at most {MAX_OCP_POINTS:,} mesh points, "
                            f"got {n:,}", "n")
        return
    ds = opts.get("ds")
    if ds is not None and ds < MIN_DS:
        raise ctx.error("[ocp] ds", f"expected a mesh spacing of at least {MIN_DS:g} m, got "
                        f"{ds:g} m", "ds")
    if ds is not None and length / ds + 1 > MAX_OCP_POINTS:
        raise ctx.error("[ocp] ds", f"spacing {ds:g} m gives {length / ds + 1:,.0f} mesh "
                        f"points on circuit {circ.label!r} ({length:.1f} m), more than "
                        f"{MAX_OCP_POINTS:,}; expected ds >= "
                        f"{length / (MAX_OCP_POINTS - 1):.3g} m", "ds")


def _read_solvers(ctx: _Ctx, data: dict) -> tuple[str, ...]:
    if "solver" not in data:
        raise ctx.error("solver", "missing; expected \"qss\", \"ocp\" or [\"qss\", \"ocp\"]")
    sv = data["solver"]
    lst = [sv] if isinstance(sv, str) else sv
    if not isinstance(lst, list) or not lst or any(s not in SOLVERS for s in lst):
        raise ctx.error("solver", f"expected \"qss\", \"ocp\" or a list of them, got {sv!r}",
                        "solver")
    return tuple(dict.fromkeys(lst))


def _read_vehicles(ctx: _Ctx, data: dict) -> list[tuple[str, Vehicle]]:
    raw = data.get("vehicles")
    if not isinstance(raw, list) or not raw:
        raise ctx.error("vehicles", "expected a non-empty list of vehicle names/paths or "
                        "[[vehicles]] tables with name (and label, overrides)", "vehicles")
    out: list[tuple[str, Vehicle]] = []
    labels: set[str] = set()
    for i, ent in enumerate(raw, 1):
        where = f"vehicles[{i}]"
        if isinstance(ent, str):
            ent = {"name": ent}
        if not isinstance(ent, dict):
            raise ctx.error(where, f"expected a string or a table, got {ent!r}", "vehicles")
        bad = [k for k in ent if k not in VEHICLE_KEYS]
        if bad:
            raise ctx.error(f"{where}.{bad[0]}", f"unknown key {bad[0]!r}; expected one of: "
                            f"{', '.join(VEHICLE_KEYS)}", bad[0])
        src = ent.get("name")
        if not isinstance(src, str) or not src:
            raise ctx.error(f"{where}.name", "expected a bundled vehicle name or a path",
                            "name")
        label = ent.get("label", Path(src).stem)
        if not isinstance(label, str) or not label:
            raise ctx.error(f"{where}.label", "expected a non-empty string", "label")
        if label in labels:
            raise ctx.error(f"{where}.label", f"duplicate vehicle label {label!r}; give each "
                            "vehicle a unique label", "label")
        labels.add(label)
        ov = ent.get("overrides", {})
        if not isinstance(ov, dict):
            raise ctx.error(f"{where}.overrides", "expected a table of dotted-path overrides, "
                            "e.g. { \"driveline.final_drive\" = 12 }", "overrides")
        ov = _flatten(ov)
        bundled = hybridlap.bundled_vehicles()
        loc = _local(ctx, src, bundled)
        _guard_file(ctx, f"{where}.name", "vehicle", src, loc, bundled)
        try:
            veh = hybridlap.load_vehicle(loc)
        except InputError as exc:
            raise InputError(f"vehicle {src!r}: {exc}", str(ctx.path), f"{where}.name") \
                from None
        except (OSError, UnicodeError, MemoryError) as exc:  # until the model's reader guards
            raise InputError(f"vehicle {src!r}: cannot be read ({type(exc).__name__}: {exc})",
                             str(ctx.path), f"{where}.name") from None
        for k, v in ov.items():
            try:
                require_file_key(k)  # a job file is an edge: file units
                veh.get(k)
                veh = veh.with_({k: v})
            except InputError as exc:
                raise ctx.error(f"{where}.overrides.{k}", exc.detail, k) from None
        out.append((label, veh))
    return out


def _local(ctx: _Ctx, src: str, bundled: dict) -> str:
    """Return a bundled name as is, or a path resolved against the job file's folder."""
    if src in bundled:
        return src
    p = Path(src)
    if not p.is_absolute():
        cand = ctx.path.parent / p
        if cand.exists():
            return str(cand)
    return src


def _read_circuits(ctx: _Ctx, data: dict) -> list[Circuit]:
    raw = data.get("circuits")
    if isinstance(raw, str):
        raw = [raw]
    if not isinstance(raw, list) or not raw:
        raise ctx.error("circuits", "expected a non-empty list of bundled circuit names, "
                        f"paths, or selectors ({', '.join(SELECTORS)})", "circuits")
    try:
        bundled = hybridlap.bundled_tracks()
    except Exception:  # noqa: BLE001 - the importers may be absent in a stripped install
        bundled = {}
    out: list[Circuit] = []
    seen: dict[str, str] = {}
    for i, ent in enumerate(raw, 1):
        where = f"circuits[{i}]"
        if isinstance(ent, str):
            ent = {"name": ent}
        if not isinstance(ent, dict):
            raise ctx.error(where, f"expected a string or a table, got {ent!r}", "circuits")
        bad = [k for k in ent if k not in CIRCUIT_KEYS]
        if bad:
            raise ctx.error(f"{where}.{bad[0]}", f"unknown key {bad[0]!r}; expected one of: "
                            f"{', '.join(CIRCUIT_KEYS)}", bad[0])
        src = ent.get("name")
        if not isinstance(src, str) or not src:
            raise ctx.error(f"{where}.name", "expected a circuit name or path", "circuits")
        if src in SELECTORS:
            if "label" in ent:
                raise ctx.error(f"{where}.label", "a selector takes no label", "label")
            found = 0
            for bname in bundled:
                tr = _load_track(ctx, where, bname)
                if src == "bundled:all" or (src == "bundled:closed") == bool(tr.closed):
                    if bname not in seen:
                        out.append(Circuit(bname, tr, track_digest(tr), bname))
                        seen[bname] = where
                    found += 1
            if not found:
                raise ctx.error(where, f"selector {src!r} matches no bundled circuit "
                                f"(bundled: {', '.join(bundled) or 'none'})", "circuits")
            continue
        label = ent.get("label", src if src in bundled else Path(src).stem)
        if not isinstance(label, str) or not label:
            raise ctx.error(f"{where}.label", "expected a non-empty string", "label")
        if label in seen:
            raise ctx.error(where, f"circuit {label!r} is listed twice (also {seen[label]}); "
                            "give a unique label", "circuits")
        loc = _local(ctx, src, bundled)
        tr = _load_track(ctx, where, loc)
        out.append(Circuit(label, tr, track_digest(tr), loc))
        seen[label] = where
    return out


def _guard_file(ctx: _Ctx, where: str, what: str, src: str, loc: str, bundled: Any,
                limit: int = MAX_JOB_BYTES) -> None:
    """Refuse a directory, binary, UTF-16 or unreadable file given as a job's input."""
    if loc in bundled or not Path(loc).exists():
        return  # a bundled name, or absent: the loader says so
    why, _ = _text_problem(Path(loc), limit)
    if why is not None:
        raise InputError(f"{what} {src!r}: {loc} {why}", str(ctx.path), where)


def _meshed(ctx: _Ctx, circ: Circuit, ds: float, section: str,
            cache: dict[tuple[str, float], Circuit]) -> Circuit:
    """Return ``circ`` loaded at spacing ``ds`` as ``hybridlap qss --ds`` loads it.

    ``load_track(src, ds=ds)`` samples a segment list segment by segment, each corner
    whole, so a batch task's mesh is the one the CLI gives with the same spacing (a
    resampled track would cut constant-radius corners short).
    """
    k = (circ.label, ds)
    if k not in cache:
        tr = _load_track(ctx, section, circ.src or circ.track.name, ds=ds)
        cache[k] = Circuit(circ.label, tr, track_digest(tr), circ.src, ds)
    return cache[k]


def _load_track(ctx: _Ctx, where: str, src: str, ds: float | None = None) -> Track:
    try:
        bundled = hybridlap.bundled_tracks()
    except Exception:  # noqa: BLE001 - see _read_circuits
        bundled = {}
    _guard_file(ctx, where, "circuit", src, src, bundled, limit=MAX_INPUT_BYTES)
    try:
        return hybridlap.load_track(src, ds=ds)
    except InputError as exc:
        raise InputError(f"circuit {src!r}: {exc}", str(ctx.path), where) from None
    except (OSError, UnicodeError, MemoryError) as exc:  # until the model's reader guards
        raise InputError(f"circuit {src!r}: cannot be read ({type(exc).__name__}: {exc})",
                         str(ctx.path), where) from None


def _range_count(ctx: _Ctx, key: str, spec: dict) -> int:
    """Check a range ``{start, stop, num|step}`` and return its number of values."""
    where = f"[grid] {key}"
    bad = [k for k in spec if k not in RANGE_KEYS]
    if bad:
        raise ctx.error(where, f"unknown range key {bad[0]!r}; expected "
                        "{start, stop, num} or {start, stop, step}", key)
    for k in ("start", "stop"):
        v = spec.get(k)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ctx.error(where, f"range {k} must be a finite number, got {v!r}", key)
    start, stop = float(spec["start"]), float(spec["stop"])
    if ("num" in spec) == ("step" in spec):
        raise ctx.error(where, "a range needs exactly one of num (count of values, stop "
                        "included) or step (spacing, stop included)", key)
    if "num" in spec:
        num = spec["num"]
        if isinstance(num, bool) or not isinstance(num, int) or num < 1:
            raise ctx.error(where, f"num must be an integer >= 1, got {num!r}", key)
        return num
    step = spec["step"]
    if isinstance(step, bool) or not isinstance(step, int | float) or not step > 0 \
            or not math.isfinite(step) or stop < start:
        raise ctx.error(where, f"step must be a finite number > 0 with stop >= start, got "
                        f"step={step!r}", key)
    n = (stop - start) / step + 1e-9
    return int(math.floor(n)) + 1 if n < 1e18 else 10**18


def _range_values(spec: dict, num: int) -> list[float]:
    """Return the ``num`` values of a range checked by :func:`_range_count`."""
    start, stop = float(spec["start"]), float(spec["stop"])
    if "num" in spec:
        vals = np.linspace(start, stop, num) if num > 1 else np.array([start])
    else:
        vals = start + float(spec["step"]) * np.arange(num)
    return [_nice(v) for v in vals]


def _grid_specs(ctx: _Ctx, data: dict) -> list[tuple[str, Any, int]]:
    """Return the grid axes as ``(dotted key, spec, count)``, building no values."""
    raw = data.get("grid", {})
    if not isinstance(raw, dict):
        raise ctx.error("grid", "expected a table of dotted vehicle paths, e.g. "
                        "driveline.final_drive = {start = 1, stop = 30, num = 30}", "grid")
    out = []
    for key, spec in _flatten(raw, is_leaf=_is_range).items():
        where = f"[grid] {key}"
        if _is_range(spec):
            n = _range_count(ctx, key, spec)
        elif isinstance(spec, list):
            if not spec:
                raise ctx.error(where, "empty list of values", key)
            n = len(spec)
        elif isinstance(spec, dict):
            raise ctx.error(where, "expected a list of values or a range {start, stop, num}",
                            key)
        else:
            n = 1
        out.append((key, spec, n))
    return out


def _read_grid(ctx: _Ctx, specs: list[tuple[str, Any, int]],
               vehicles: list[tuple[str, Vehicle]]) -> dict[str, list[Any]]:
    """Build each axis's values and check every value against every vehicle."""
    grid: dict[str, list[Any]] = {}
    for key, spec, n in specs:
        where = f"[grid] {key}"
        if _is_range(spec):
            vals = _range_values(spec, n)
        elif isinstance(spec, list):
            vals = [_nice(v) if isinstance(v, float) else v for v in spec]
        else:
            vals = [spec]
        for label, veh in vehicles:
            try:
                require_file_key(key)
            except InputError as exc:
                raise ctx.error(where, exc.detail, key) from None
            try:
                veh.get(key)
            except InputError as exc:
                raise ctx.error(where, f"not a parameter of vehicle {label!r}: {exc.detail}",
                                key) from None
            for v in dict.fromkeys(vals) if all(_hashable(x) for x in vals) else vals:
                try:
                    veh.with_({key: v})
                except InputError as exc:
                    raise ctx.error(where, f"value {v!r} is invalid for vehicle {label!r}: "
                                    f"{exc.detail}", key) from None
        grid[key] = vals
    return grid


def _hashable(x: Any) -> bool:
    try:
        hash(x)
    except TypeError:
        return False
    return True


_OCP_NOT_OPTIONS = ("vehicle", "track", "warm_start", "guess", "progress", "problem")


def _ocp_signature() -> inspect.Signature | None:
    try:
        from hybridlap import ocp

        return inspect.signature(ocp.solve)
    except Exception:  # noqa: BLE001 - the ocp package is optional at validation time
        return None


def _ocp_entry() -> tuple[str, ...] | None:
    """Option names accepted by ``ocp.solve``, from its signature (None if absent)."""
    sig = _ocp_signature()
    if sig is None:
        return None
    return tuple(n for n, p in sig.parameters.items()
                 if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)
                 and n not in _OCP_NOT_OPTIONS)


def ocp_defaults() -> dict[str, Any]:
    """JSON-able defaults of ``ocp.solve``'s options (filled into every task's key)."""
    sig = _ocp_signature()
    if sig is None:
        return {}
    out = {}
    for n, p in sig.parameters.items():
        if n in _OCP_NOT_OPTIONS or p.default is inspect.Parameter.empty:
            continue
        d = list(p.default) if isinstance(p.default, tuple) else p.default
        try:
            _canon(d)
        except TypeError:
            continue
        out[n] = d
    return out


def _solver_option_names() -> tuple[str, ...] | None:
    try:
        import dataclasses

        from hybridlap import ocp

        return tuple(f.name for f in dataclasses.fields(ocp.SolverOptions))
    except Exception:  # noqa: BLE001
        return None


def _read_options(ctx: _Ctx, data: dict, solver: str, solvers: tuple[str, ...]
                  ) -> dict[str, Any]:
    raw = data.get(solver, {})
    if not isinstance(raw, dict):
        raise ctx.error(f"[{solver}]", "expected a table of solver options", solver)
    if raw and solver not in solvers:
        raise ctx.error(f"[{solver}]", f"options given for solver {solver!r}, which the job "
                        f"does not run (solver = {list(solvers)})", solver)
    if solver == "qss":
        bad = [k for k in raw if k not in ("start", "ds", "v0")]
        if bad:
            raise ctx.error(f"[qss] {bad[0]}", f"unknown QSS option {bad[0]!r}; expected one "
                            "of: start, ds, v0", bad[0])
        opts = {"start": raw.get("start", "auto"), "ds": raw.get("ds"), "v0": raw.get("v0")}
        if opts["start"] not in QSS_START:
            raise ctx.error("[qss] start", f"expected one of {', '.join(QSS_START)}, got "
                            f"{opts['start']!r}", "start")
        for k, lo in (("ds", 0.0), ("v0", -1.0)):
            v = opts[k]
            if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)
                                  or not math.isfinite(v) or not v > lo):
                unit = "a spacing > 0 m" if k == "ds" else "a speed >= 0 m/s"
                raise ctx.error(f"[qss] {k}", f"expected {unit}, got {v!r}", k)
            if v is not None:
                opts[k] = float(v)
        return opts
    # OCP
    allowed = _ocp_entry() or OCP_FALLBACK_OPTIONS
    flat = dict(raw)
    bad = [k for k in flat if k not in allowed]
    if bad:
        raise ctx.error(f"[ocp] {bad[0]}", f"unknown OCP option {bad[0]!r}; expected one of: "
                        f"{', '.join(allowed)}", bad[0])
    if "transcription" in flat and flat["transcription"] not in ("trapezoidal", "radau"):
        raise ctx.error("[ocp] transcription", "expected \"trapezoidal\" or \"radau\", got "
                        f"{flat['transcription']!r}", "transcription")
    v = flat.get("n")
    if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 10):
        raise ctx.error("[ocp] n", f"expected an integer number of mesh points >= 10, got "
                        f"{v!r}", "n")
    for k, unit in (("ds", "a spacing > 0 m"), ("v0", "a speed >= 0 m/s")):
        v = flat.get(k)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)
                              or not math.isfinite(v) or v < 0 or (k == "ds" and v == 0)):
            raise ctx.error(f"[ocp] {k}", f"expected {unit}, got {v!r}", k)
    for k in ("width", "recover", "verbose"):
        if k in flat and not isinstance(flat[k], bool):
            raise ctx.error(f"[ocp] {k}", f"expected true or false, got {flat[k]!r}", k)
    if "start" in flat and flat["start"] not in ("auto", "flying", "standing"):
        raise ctx.error("[ocp] start", "expected \"auto\", \"flying\" or \"standing\", got "
                        f"{flat['start']!r}", "start")
    if "free" in flat:
        fr = flat["free"]
        fr = [fr] if isinstance(fr, str) else fr
        if not isinstance(fr, list) or any(f not in RATIO_PATHS for f in fr):
            raise ctx.error("[ocp] free", f"expected a list of parameters to optimize from "
                            f"{list(RATIO_PATHS)}, got {flat['free']!r}", "free")
        flat["free"] = list(dict.fromkeys(fr))
    if "bounds" in flat:
        bd = flat["bounds"]
        bd = _flatten(bd) if isinstance(bd, dict) else bd
        if not isinstance(bd, dict):
            raise ctx.error("[ocp] bounds", "expected a table {\"driveline.final_drive\" = "
                            "[lo, hi], ...}", "bounds")
        for k, lh in bd.items():
            if k not in RATIO_PATHS or not isinstance(lh, list) or len(lh) != 2 or any(
                    isinstance(x, bool) or not isinstance(x, int | float) for x in lh) \
                    or not 0 < lh[0] <= lh[1]:
                raise ctx.error(f"[ocp] bounds.{k}", f"expected a parameter of "
                                f"{list(RATIO_PATHS)} = [lo, hi] with 0 < lo <= hi, got "
                                f"{lh!r}", k)
        flat["bounds"] = {k: [float(x) for x in lh] for k, lh in bd.items()}
    if "options" in flat:
        so = flat["options"]
        names = _solver_option_names()
        if not isinstance(so, dict):
            raise ctx.error("[ocp] options", "expected a table of Ipopt options, e.g. "
                            "{max_iter = 500, tol = 1e-8}", "options")
        if names is not None:
            badk = [k for k in so if k not in names]
            if badk:
                raise ctx.error(f"[ocp.options] {badk[0]}", f"unknown solver option "
                                f"{badk[0]!r}; expected one of: {', '.join(names)}", badk[0])
        _check_solver_options(ctx, so)
    _check_budgets(ctx, flat)
    if "ocp" not in solvers:
        return flat
    opts = {**ocp_defaults(), **flat}
    if "start" in opts and "start" not in flat:
        opts["start"] = "auto"
    return opts


#: allowed values of string-valued Ipopt options (others are passed through as typed)
_IPOPT_CHOICES = {"mu_strategy": ("adaptive", "monotone"),
                  "mu_globalization": ("obj-constr-filter", "kkt-error",
                                       "never-monotone-mode")}
#: integer Ipopt options and their range
_IPOPT_INT = {"max_iter": (1, 10_000_000), "mumps_pivot_order": (0, 7)}


def _solver_option_types() -> dict[str, tuple[str, Any]]:
    """``ocp.SolverOptions`` field name -> (annotation text, default), or {} if absent."""
    try:
        import dataclasses

        from hybridlap import ocp

        out = {}
        for f in dataclasses.fields(ocp.SolverOptions):
            d = f.default if f.default is not dataclasses.MISSING else None
            out[f.name] = (str(f.type), d)
        return out
    except Exception:  # noqa: BLE001 - the ocp package is optional at validation time
        return {}


def _check_solver_options(ctx: _Ctx, so: dict[str, Any]) -> None:
    """Type and range of each ``[ocp.options]`` value, before anything runs."""
    types = _solver_option_types()
    for k, v in so.items():
        where = f"[ocp.options] {k}"
        ann = types.get(k, ("", None))[0].replace(" ", "")
        kinds = set(ann.split("|")) - {"None"}
        if k in _IPOPT_CHOICES:
            if v not in _IPOPT_CHOICES[k]:
                raise ctx.error(where, f"expected one of {', '.join(_IPOPT_CHOICES[k])}, got "
                                f"{v!r}", k)
        elif k in _IPOPT_INT or kinds == {"int"}:
            lo, hi = _IPOPT_INT.get(k, (0, 2**31 - 1))
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ctx.error(where, f"expected an integer from {lo} to {hi:,}, got {v!r}",
                                k)
        elif kinds == {"float"}:
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) \
                    or v < 0:
                raise ctx.error(where, f"expected a finite number >= 0, got {v!r}", k)
        elif kinds == {"bool"} and "None" in ann.split("|"):  # None is "auto" in TOML
            if not isinstance(v, bool) and v != "auto":
                raise ctx.error(where, f"expected true, false or \"auto\", got {v!r}", k)
        elif kinds == {"bool"}:
            if not isinstance(v, bool):
                raise ctx.error(where, f"expected true or false, got {v!r}", k)
        elif kinds == {"str"}:
            if not isinstance(v, str):
                raise ctx.error(where, f"expected a string, got {v!r}", k)
        elif ann.startswith("dict"):
            if not isinstance(v, dict):
                raise ctx.error(where, "expected a table of raw Ipopt options, e.g. "
                                "{ \"ipopt.print_level\" = 0 }", k)
            for kk, vv in v.items():
                if not isinstance(vv, bool | int | float | str):
                    raise ctx.error(f"{where}.{kk}", f"expected a number, string or true/"
                                    f"false, got {vv!r}", kk)
    # then the options' own checks (ranges, choices, Ipopt's names), so that a job that
    # passes --check never fails at run time on its options
    try:
        from hybridlap import ocp
    except Exception:  # noqa: BLE001 - the ocp package is optional at validation time
        return
    try:
        ocp.SolverOptions.from_dict(so)
    except InputError as exc:
        key = (exc.where or "").split(".")[-1] or None
        raise ctx.error(f"[ocp.options] {exc.where}", exc.detail, key) from None


def _check_budgets(ctx: _Ctx, flat: dict[str, Any]) -> None:
    """Types of the OCP energy options (``battery_budget``, ``fuel_budget``, ...)."""
    for k in ("battery_budget", "fuel_budget"):
        if k in flat:
            v = flat[k]
            if isinstance(v, bool) or not isinstance(v, int | float) or math.isnan(v) \
                    or v == -math.inf or (k == "fuel_budget" and v < 0):
                unit = "J, inf for none" if k == "battery_budget" else "kg >= 0, inf for none"
                raise ctx.error(f"[ocp] {k}", f"expected a number ({unit}), got {v!r}", k)
    if "charge_sustaining" in flat and not isinstance(flat["charge_sustaining"], bool):
        raise ctx.error("[ocp] charge_sustaining", f"expected true or false, got "
                        f"{flat['charge_sustaining']!r}", "charge_sustaining")


# ---------------------------------------------------------------------------- tasks
def _resolve(ctx: _Ctx, job: Job) -> list[Task]:
    keys = list(job.grid)
    combos = list(itertools.product(*(job.grid[k] for k in keys))) if keys else [()]
    built: list[tuple[str, list[tuple[dict, Vehicle, str]]]] = []
    for label, base in job.vehicles:
        rows = []
        for combo in combos:
            params = dict(zip(keys, combo, strict=True))
            try:
                veh = base.with_(params) if params else base
            except InputError as exc:
                raise ctx.error("[grid]", f"combination {params} is invalid for vehicle "
                                f"{label!r}: {exc.detail}") from None
            rows.append((params, veh, _canon(veh.to_dict())))
        built.append((label, rows))
    tasks: list[Task] = []
    seen: dict[str, Task] = {}
    same: dict[str, tuple[str, str]] = {}  # content (no labels) -> first (vehicle, circuit)
    twins: dict[tuple, int] = {}  # (first labels, these labels) -> tasks in common
    code = code_version()
    meshed: dict[tuple[str, float], Circuit] = {}
    for solver in job.solvers:
        for circ in job.circuits:
            opts = dict(job.options[solver])
            if solver == "qss":
                if opts["start"] == "auto":
                    opts["start"] = "flying" if circ.track.closed else "standing"
                if opts["start"] == "flying" and not circ.track.closed and opts["v0"] is None:
                    raise ctx.error("[qss] start", f"a flying lap needs a closed circuit; "
                                    f"{circ.label!r} is open (use \"auto\", \"standing\" or "
                                    "give v0)", "start")
                if opts["ds"] is not None and opts["ds"] >= circ.track.length:
                    raise ctx.error("[qss] ds", f"spacing {opts['ds']:g} m is not smaller "
                                    f"than circuit {circ.label!r} "
                                    f"({circ.track.length:.1f} m)", "ds")
            else:
                if opts.get("start") == "auto":
                    opts["start"] = "flying" if circ.track.closed else "standing"
                if opts.get("start") == "flying" and not circ.track.closed:
                    raise ctx.error("[ocp] start", f"a flying lap needs a closed circuit; "
                                    f"{circ.label!r} is open (use \"auto\" or "
                                    "\"standing\")", "start")
            ds = opts.get("ds") if solver == "qss" or opts.get("n") is None else None
            if ds is not None:
                circ = _meshed(ctx, circ, float(ds), f"[{solver}] ds", meshed)
            opts_json = _canon(opts)
            circ_json = _canon(circ.describe())
            for label, rows in built:
                group = (solver, label, circ.label, opts_json)
                for params, veh, veh_json in rows:
                    content = hashlib.sha256(_content(solver, opts_json, circ.digest,
                                                      veh_json).encode()).hexdigest()
                    key = hashlib.sha256((content + "\n" + "labels=" + json.dumps(
                        [label, circ.label])).encode()).hexdigest()
                    if key in seen:  # the same lap reached twice (e.g. a repeated value)
                        continue
                    first = same.setdefault(content, (label, circ.label))
                    if first != (label, circ.label):
                        pair = (solver, first, (label, circ.label))
                        twins[pair] = twins.get(pair, 0) + 1
                    inputs = ('{"hybridlap":' + json.dumps(hybridlap.__version__)
                              + ',"code":"' + code + '"'
                              + ',"solver":"' + solver + '","options":' + opts_json
                              + ',"circuit":' + circ_json + ',"params":' + _canon(params)
                              + ',"vehicle_label":' + json.dumps(label)
                              + ',"vehicle":' + veh_json + "}")
                    t = Task(key, solver, label, circ, params, veh, opts, inputs, group)
                    seen[key] = t
                    tasks.append(t)
    for (solver, (v1, c1), (v2, c2)), n in twins.items():
        what = (f"vehicles {v1!r} and {v2!r}" if v1 != v2 else f"vehicle {v1!r}") + \
            (f" on circuits {c1!r} and {c2!r}" if c1 != c2 else f" on circuit {c1!r}")
        job.notes.append(f"note: {what} give {n} identical {solver.upper()} lap(s) (the "
                         "same inputs after overrides and grid values); each label keeps "
                         "its own results, so they are computed twice")
    return tasks
