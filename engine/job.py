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
    ds = 1.0                          # m, resample the track first

    [ocp]                             # options of the OCP solver
    transcription = "trapezoidal"
    n = 400

Every task is a (solver, vehicle after overrides and grid values, circuit, options)
combination. Its key is the SHA-256 of the fully resolved inputs: the vehicle's
``to_dict()``, a digest of the track's arrays (s, kappa, widths), the solver, its
options with defaults filled in, and ``hybridlap.__version__``.
"""

from __future__ import annotations

import hashlib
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
RATIO_PATHS = ("driveline.final_drive", "driveline.motor_ratio")
DEFAULT_CHUNK = 50


@dataclass(frozen=True)
class Circuit:
    """A resolved circuit of a job."""

    label: str
    track: Track
    digest: str  #: SHA-256 of the track's name, closed flag, length, s, kappa, widths

    def describe(self) -> dict[str, Any]:
        """Return the JSON-ready description stored with each task's inputs."""
        tr = self.track
        return {"label": self.label, "name": tr.name, "source": str(tr.source),
                "closed": bool(tr.closed), "length_m": float(tr.length), "points": int(tr.n),
                "digest": self.digest}


@dataclass
class Task:
    """One lap to solve: everything a worker needs, plus what the journal stores."""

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
    """A validated job file."""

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


def task_key(solver: str, options_json: str, track_dig: str, vehicle_json: str) -> str:
    """Return the stable key of a task from its canonical parts (see the module doc)."""
    text = "\n".join([f"hybridlap={hybridlap.__version__}", f"solver={solver}",
                      f"options={options_json}", f"track={track_dig}",
                      f"vehicle={vehicle_json}"])
    return hashlib.sha256(text.encode()).hexdigest()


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
def load_job(path: str | Path, resolve: bool = True) -> Job:
    """Read and validate a job file; with ``resolve``, build all its tasks.

    Parameters
    ----------
    path : str or Path
        The job's TOML file, or the name of a bundled job (``paper_gear_grid``; see
        :func:`hybridlap.engine.jobs.bundled_jobs`).
    resolve : bool
        Also build every task (vehicle after overrides and grid values, key, inputs).
        This validates every grid value against every vehicle.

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
    if not p.is_file():
        names = ", ".join(bundled_jobs()) or "none"
        raise InputError(f"no such job file (bundled jobs: {names})", str(p))
    text = p.read_text(encoding="utf-8")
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
    vehicles = _read_vehicles(ctx, data)
    circuits = _read_circuits(ctx, data)
    grid = _read_grid(ctx, data, vehicles)
    options = {s: _read_options(ctx, data, s, solvers) for s in SOLVERS}
    chunk = data.get("chunk", DEFAULT_CHUNK)
    if isinstance(chunk, bool) or not isinstance(chunk, int) or not 1 <= chunk <= 100_000:
        raise ctx.error("chunk", f"expected an integer number of laps from 1 to 100000, got "
                        f"{chunk!r}", "chunk")
    job = Job(p, name.strip(), desc, solvers, vehicles, circuits, grid, options, chunk,
              hashlib.sha256(text.encode()).hexdigest())
    if resolve:
        job.tasks = _resolve(ctx, job)
    return job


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
        try:
            veh = hybridlap.load_vehicle(_local(ctx, src, hybridlap.bundled_vehicles()))
        except InputError as exc:
            raise InputError(f"vehicle {src!r}: {exc}", str(ctx.path), f"{where}.name") \
                from None
        for k, v in ov.items():
            try:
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
                        out.append(Circuit(bname, tr, track_digest(tr)))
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
        tr = _load_track(ctx, where, _local(ctx, src, bundled))
        out.append(Circuit(label, tr, track_digest(tr)))
        seen[label] = where
    return out


def _load_track(ctx: _Ctx, where: str, src: str) -> Track:
    try:
        return hybridlap.load_track(src)
    except InputError as exc:
        raise InputError(f"circuit {src!r}: {exc}", str(ctx.path), where) from None


def _range_values(ctx: _Ctx, key: str, spec: dict) -> list[float]:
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
        if isinstance(num, bool) or not isinstance(num, int) or not 1 <= num <= 1_000_000:
            raise ctx.error(where, f"num must be an integer from 1 to 1000000, got {num!r}",
                            key)
        vals = np.linspace(start, stop, num) if num > 1 else np.array([start])
    else:
        step = spec["step"]
        if isinstance(step, bool) or not isinstance(step, int | float) or not step > 0 \
                or stop < start:
            raise ctx.error(where, f"step must be a number > 0 with stop >= start, got "
                            f"step={step!r}", key)
        n = int(math.floor((stop - start) / step + 1e-9)) + 1
        if n > 1_000_000:
            raise ctx.error(where, f"the range has {n} values; at most 1000000", key)
        vals = start + step * np.arange(n)
    return [_nice(v) for v in vals]


def _read_grid(ctx: _Ctx, data: dict, vehicles: list[tuple[str, Vehicle]]
               ) -> dict[str, list[Any]]:
    raw = data.get("grid", {})
    if not isinstance(raw, dict):
        raise ctx.error("grid", "expected a table of dotted vehicle paths, e.g. "
                        "driveline.final_drive = {start = 1, stop = 30, num = 30}", "grid")
    flat = _flatten(raw, is_leaf=_is_range)
    grid: dict[str, list[Any]] = {}
    for key, spec in flat.items():
        where = f"[grid] {key}"
        if _is_range(spec):
            vals = _range_values(ctx, key, spec)
        elif isinstance(spec, list):
            if not spec:
                raise ctx.error(where, "empty list of values", key)
            vals = [_nice(v) if isinstance(v, float) else v for v in spec]
        elif isinstance(spec, dict):
            raise ctx.error(where, "expected a list of values or a range {start, stop, num}",
                            key)
        else:
            vals = [spec]
        for label, veh in vehicles:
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
    if "ocp" not in solvers:
        return flat
    opts = {**ocp_defaults(), **flat}
    if "start" in opts and "start" not in flat:
        opts["start"] = "auto"
    return opts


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
            opts_json = _canon(opts)
            circ_json = _canon(circ.describe())
            for label, rows in built:
                group = (solver, label, circ.label, opts_json)
                for params, veh, veh_json in rows:
                    key = task_key(solver, opts_json, circ.digest, veh_json)
                    if key in seen:  # the same lap reached twice (e.g. a repeated value)
                        continue
                    inputs = ('{"hybridlap":' + json.dumps(hybridlap.__version__)
                              + ',"solver":"' + solver + '","options":' + opts_json
                              + ',"circuit":' + circ_json + ',"params":' + _canon(params)
                              + ',"vehicle_label":' + json.dumps(label)
                              + ',"vehicle":' + veh_json + "}")
                    t = Task(key, solver, label, circ, params, veh, opts, inputs, group)
                    seen[key] = t
                    tasks.append(t)
    return tasks
