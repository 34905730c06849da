"""Reading the runs the viewer shows: results folders, batch journals, laps solved now.

Every file is read through :func:`hybridlap.result.read_channels`, the inverse of the
writers' column mapping, so the channels here are SI (m, s, m/s, rad/s, N, J).
"""

from __future__ import annotations

import json
import math
import sqlite3
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hybridlap.errors import InputError
from hybridlap.options import finite_or_none as _num
from hybridlap.result import read_channels

#: solvers that can be run on the spot (``SOLVER:VEHICLE@TRACK``)
SPOT_SOLVERS = ("qss", "ocp")
#: default OCP mesh spacing (m) of a lap solved on the spot
SPOT_OCP_DS = 2.0


@dataclass
class Run:
    """One lap to show.

    Attributes
    ----------
    label : str
        Short name in legends and the table.
    source : str
        Where it came from (folder, journal task, ``qss:paper@paper_800m``).
    solver : str
        ``"qss"`` or ``"ocp"``.
    success : bool
        Whether the lap is valid; if False, ``lap_time`` is NaN and only the table shows
        the run.
    status, message : str
        The solver's status and message.
    lap_time : float
        Lap time (s), NaN unless ``success``.
    vehicle, track : str
        Names of the car and the circuit.
    final_drive, motor_ratio : float or None
        The gearing (-).
    channels : dict of ndarray
        Channels along ``s`` in SI units (:data:`hybridlap.CHANNELS`).
    vehicle_params : dict or None
        The car as a TOML-shaped dict (file units), when known: gives the GGV envelope.
    track_source : str or None
        The track's name or file, when known: gives the centreline and edges.
    note : str
        Anything the reader should know (e.g. the lap was re-solved from a journal).
    color : str
        Its colour on the page (CSS); set by :func:`hybridlap.view.page` if empty.
    """

    label: str
    source: str
    solver: str
    success: bool
    status: str
    message: str
    lap_time: float
    vehicle: str = ""
    track: str = ""
    final_drive: float | None = None
    motor_ratio: float | None = None
    channels: dict[str, np.ndarray] = field(default_factory=dict)
    vehicle_params: dict[str, Any] | None = None
    track_source: str | None = None
    note: str = ""
    color: str = ""

    @property
    def has_lap(self) -> bool:
        """Whether there are channels to plot (a successful lap with ``s`` and ``v``)."""
        return self.success and "s" in self.channels and "v" in self.channels \
            and len(self.channels["s"]) > 1

    @property
    def has_line(self) -> bool:
        """Whether the lap drives its own line (an OCP lap with a lateral offset)."""
        n = self.channels.get("n")
        return n is not None and bool(np.any(np.abs(n) > 1e-6))


@dataclass
class Grid:
    """Lap times over a grid of final drive x motor reduction (a batch or a study).

    Attributes
    ----------
    label : str
        Title (job or study, circuit, solver or start mode).
    source : str
        The folder.
    final_drive : ndarray
        Final drives (-), shape (nf,), increasing.
    motor_ratio : ndarray
        Motor reductions (-), shape (nm,), increasing.
    lap_time : ndarray
        Lap time (s), shape (nf, nm); NaN where the lap failed or was not run.
    keys : ndarray or None
        The journal's task keys, shape (nf, nm) (batch only): the hover shows them so a
        task can be picked with ``DIR#KEY``.
    """

    label: str
    source: str
    final_drive: np.ndarray
    motor_ratio: np.ndarray
    lap_time: np.ndarray
    keys: np.ndarray | None = None

    def best(self) -> tuple[float, float, float] | None:
        """Return ``(final_drive, motor_ratio, lap_time)`` of the fastest point, or None."""
        if not np.any(np.isfinite(self.lap_time)):
            return None
        i, j = np.unravel_index(np.nanargmin(self.lap_time), self.lap_time.shape)
        return (float(self.final_drive[i]), float(self.motor_ratio[j]),
                float(self.lap_time[i, j]))


@dataclass
class View:
    """Everything one RUN argument gave: laps and lap-time grids.

    Attributes
    ----------
    runs : list of Run
        The laps.
    grids : list of Grid
        The lap-time maps (batch and study folders).
    """

    runs: list[Run] = field(default_factory=list)
    grids: list[Grid] = field(default_factory=list)




def _read_csv(path: Path) -> Any:
    import pandas as pd

    try:
        return pd.read_csv(path)
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read the table ({exc})", str(path)) from None


# ------------------------------------------------------------------- a qss/ocp --out
def load_run(path: str | Path, label: str | None = None) -> Run:
    """Read a ``hybridlap qss --out`` or ``hybridlap ocp --out`` folder.

    Parameters
    ----------
    path : str or Path
        The folder: ``summary.json`` and (for a successful lap) ``channels.csv``.
    label : str, optional
        Legend name; default the folder's name.

    Returns
    -------
    Run
        Channels in SI units (rpm columns converted back to rad/s).

    Raises
    ------
    InputError
        If the folder or its files are missing or unreadable (naming the file).
    """
    folder = Path(path)
    summ = folder / "summary.json"
    if not summ.is_file():
        raise InputError("no summary.json: not a 'hybridlap qss/ocp --out' folder", str(folder))
    try:
        s = json.loads(summ.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(f"not a readable JSON summary ({exc})", str(summ)) from None
    if not isinstance(s, dict):
        raise InputError("expected a JSON object", str(summ))
    ok = bool(s.get("success"))
    channels: dict[str, np.ndarray] = {}
    ch_path = folder / "channels.csv"
    if ch_path.is_file():
        try:
            channels = read_channels(_read_csv(ch_path))
        except InputError:
            if ok:
                raise
            channels = {}  # a failed lap may leave an empty table: the summary says why
        if ok and ("s" not in channels or "v" not in channels):
            raise InputError("expected the columns s_m and v_mps", str(ch_path))
    elif ok:
        raise InputError("the summary says the lap succeeded but channels.csv is missing",
                         str(folder))
    lap = _num(s.get("lap_time_s"))
    solver = str(s.get("solver") or ("ocp" if (folder / "reference.csv").is_file() else "qss"))
    vehicle_params, track_source = run_json_inputs(folder)
    return Run(label=label or folder.name, source=str(folder), solver=solver,
               success=ok and lap is not None, status=str(s.get("status", "")),
               message=str(s.get("message", "")), lap_time=lap if ok and lap else math.nan,
               vehicle=str(s.get("vehicle", "")), track=str(s.get("track", "")),
               final_drive=_num(s.get("final_drive")), motor_ratio=_num(s.get("motor_ratio")),
               channels=channels, vehicle_params=vehicle_params,
               track_source=track_source or s.get("track") or None)


def run_json_inputs(folder: str | Path) -> tuple[dict[str, Any] | None, str | None]:
    """Return the car and the track source that a folder's ``run.json`` records.

    Parameters
    ----------
    folder : str or Path
        A results folder (:mod:`hybridlap.provenance` writes ``run.json`` in each).

    Returns
    -------
    tuple
        ``(vehicle, track)``: the first vehicle as loaded (TOML-shaped dict, file units)
        and the ``--track`` argument (a bundled name, or a file: made absolute when it
        is found beside the folder or from here); None for what is not recorded.
    """
    path = Path(folder) / "run.json"
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None, None
    if not isinstance(d, dict):
        return None, None
    vehicles = d.get("vehicles")
    veh = next(iter(vehicles.values()), None) if isinstance(vehicles, dict) else None
    args = d.get("arguments") if isinstance(d.get("arguments"), dict) else {}
    track = args.get("track")
    if isinstance(track, list):  # a study takes several
        track = track[0] if track else None
    if isinstance(track, str) and not Path(track).is_absolute():
        for base in (Path(folder), Path(folder).parent):
            if (base / track).is_file():
                track = str((base / track).resolve())
                break
    return (veh if isinstance(veh, dict) else None), (track if isinstance(track, str)
                                                       else None)


# ------------------------------------------------------------------- solved now
def run_from_result(result: Any, label: str, source: str, vehicle: Any = None,
                    track: Any = None, note: str = "") -> Run:
    """Wrap a :class:`hybridlap.LapResult` as a :class:`Run`.

    Parameters
    ----------
    result : LapResult
        The lap.
    label, source : str
        Legend name and origin.
    vehicle : Vehicle, optional
        The car (for the GGV envelope).
    track : Track, optional
        The track (its source gives the centreline and edges).
    note : str
        Shown in the table.
    """
    p = result.params
    return Run(label=label, source=source, solver=result.solver, success=bool(result.success),
               status=str(result.status), message=str(result.message),
               lap_time=float(result.lap_time), vehicle=result.vehicle_name or
               (vehicle.name if vehicle is not None else ""),
               track=result.track_name or (track.name if track is not None else ""),
               final_drive=_num(p.get("final_drive", vehicle.driveline.final_drive
                                      if vehicle is not None else None)),
               motor_ratio=_num(p.get("motor_ratio", vehicle.driveline.motor_ratio
                                      if vehicle is not None else None)),
               channels={k: np.asarray(v, dtype=float) for k, v in result.channels.items()
                         if np.ndim(v) == 1},
               vehicle_params=vehicle.to_dict() if vehicle is not None else None,
               track_source=str(track.source or track.name) if track is not None else None,
               note=note)


def solve_run(solver: str, vehicle: str, track: str, overrides: dict[str, Any] | None = None,
              ds: float | None = None, label: str | None = None) -> Run:
    """Solve one lap now and return it as a :class:`Run`.

    Parameters
    ----------
    solver : {"qss", "ocp"}
        The method.
    vehicle : str
        Bundled vehicle name or TOML file.
    track : str
        Bundled circuit name or track file.
    overrides : dict, optional
        Dotted-path vehicle overrides in file units (``{"driveline.final_drive": 12}``).
    ds : float, optional
        Track spacing (m); OCP default :data:`SPOT_OCP_DS`.
    label : str, optional
        Legend name.

    Returns
    -------
    Run
        The lap (a failed solve is a Run with ``success`` False).

    Raises
    ------
    InputError
        For an unknown solver, vehicle, track or override.
    """
    import hybridlap

    if solver not in SPOT_SOLVERS:
        raise InputError(f"unknown solver {solver!r}; expected qss or ocp")
    veh = hybridlap.load_vehicle(vehicle, overrides=overrides)
    tr = hybridlap.load_track(track)
    src = f"{solver}:{vehicle}@{track}" + "".join(f",{k}={v}" for k, v in
                                                  (overrides or {}).items())
    if solver == "qss":
        from hybridlap import qss

        t = tr.resample(ds) if ds else tr
        res = qss.solve(veh, t, start="flying" if t.closed else "standing")
    else:
        from hybridlap import ocp

        res = ocp.solve(veh, tr, ds=ds or SPOT_OCP_DS,
                        start="flying" if tr.closed else "standing")
    return run_from_result(res, label or src, src, veh, tr, note="solved now")


def parse_spot(spec: str) -> tuple[str, str, str, dict[str, str]] | None:
    """Parse ``SOLVER:VEHICLE@TRACK[,KEY=VALUE...]``; None if ``spec`` is not of that form.

    Parameters
    ----------
    spec : str
        E.g. ``"qss:paper@paper_800m"`` or
        ``"qss:paper@paper_800m,driveline.final_drive=12"``.

    Returns
    -------
    tuple or None
        ``(solver, vehicle, track, overrides)``.

    Raises
    ------
    InputError
        For a spot spec without a vehicle, track or with a bad override.
    """
    head, sep, rest = spec.partition(":")
    if not sep or head not in SPOT_SOLVERS:
        return None
    body, *sets = rest.split(",")
    veh, at, tr = body.partition("@")
    if not at or not veh or not tr:
        raise InputError("expected SOLVER:VEHICLE@TRACK, e.g. qss:paper@paper_800m", spec)
    overrides: dict[str, str] = {}
    for item in sets:
        k, eq, v = item.partition("=")
        if not eq or not k.strip() or not v.strip():
            raise InputError(f"expected KEY=VALUE after a comma, got {item!r}", spec)
        overrides[k.strip()] = v.strip()
    return head, veh, tr, overrides


# ------------------------------------------------------------------- batch journal
_TASK_COLS = ("key", "job", "solver", "vehicle", "circuit", "params", "status", "lap_time",
              "final_drive", "motor_ratio", "solver_status", "message", "inputs")


def _journal_rows(path: Path) -> list[dict[str, Any]]:
    try:
        conn = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=10.0)
        try:
            rows = conn.execute(f"SELECT {', '.join(_TASK_COLS)} FROM tasks "
                                "ORDER BY key").fetchall()
        finally:
            conn.close()
    except sqlite3.Error as exc:
        raise InputError(f"not a batch journal ({exc})", str(path)) from None
    return [dict(zip(_TASK_COLS, r, strict=True)) for r in rows]


def _grid_value(row: dict[str, Any], path: str, column: str) -> float | None:
    try:
        params = json.loads(row["params"] or "{}")
    except ValueError:
        params = {}
    v = _num(params.get(path))
    return v if v is not None else _num(row[column])


def _grids(rows: list[dict[str, Any]], source: str) -> list[Grid]:
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["job"], r["solver"], r["vehicle"], r["circuit"]), []).append(r)
    out = []
    for (job, solver, veh, circ), rs in groups.items():
        pts = [(_grid_value(r, "driveline.final_drive", "final_drive"),
                _grid_value(r, "driveline.motor_ratio", "motor_ratio"), r) for r in rs]
        pts = [p for p in pts if p[0] is not None and p[1] is not None]
        if not pts:
            continue
        fds = np.unique([p[0] for p in pts])
        mrs = np.unique([p[1] for p in pts])
        t = np.full((fds.size, mrs.size), np.nan)
        keys = np.full((fds.size, mrs.size), "", dtype=object)
        for fd, mr, r in pts:
            i, j = int(np.searchsorted(fds, fd)), int(np.searchsorted(mrs, mr))
            keys[i, j] = r["key"]
            lap = _num(r["lap_time"])
            if r["status"] == "ok" and lap is not None:
                t[i, j] = lap
        out.append(Grid(f"{job}: {circ}, {solver}, {veh}", source, fds, mrs, t, keys))
    return out


def _pick_task(rows: list[dict[str, Any]], task: str, path: Path) -> dict[str, Any]:
    if task == "best":
        ok = [r for r in rows if r["status"] == "ok" and _num(r["lap_time"]) is not None]
        if not ok:
            raise InputError("no successful task to show as 'best'", str(path))
        return min(ok, key=lambda r: (r["lap_time"], r["key"]))
    hits = [r for r in rows if r["key"].startswith(task)]
    if len(hits) != 1:
        what = "no task" if not hits else f"{len(hits)} tasks"
        raise InputError(f"{what} with a key starting {task!r}; give a longer key prefix "
                         "(see the lap-time map's hover) or 'best'", str(path))
    return hits[0]


def _ocp_kwargs(opts: dict[str, Any]) -> dict[str, Any]:
    from hybridlap import ocp

    kw = dict(opts)
    if isinstance(kw.get("options"), dict):
        kw["options"] = ocp.SolverOptions(**kw["options"])
    if isinstance(kw.get("free"), list):
        kw["free"] = tuple(kw["free"])
    if isinstance(kw.get("bounds"), dict):
        kw["bounds"] = {k: tuple(v) for k, v in kw["bounds"].items()}
    return kw


def solve_task(row: dict[str, Any], source: str) -> Run:
    """Solve a batch task again from the inputs its journal row stores.

    Parameters
    ----------
    row : dict
        A row of the journal's ``tasks`` table (``inputs``: vehicle, circuit, options).
    source : str
        ``DIR#KEY``, for the table.

    Returns
    -------
    Run
        The lap, with the journal's lap time in its note for comparison.
    """
    import hybridlap

    try:
        inp = json.loads(row["inputs"])
        veh = hybridlap.vehicle_from_dict(inp["vehicle"], source=f"{source} (inputs)")
        circ = inp["circuit"]
        solver, opts = inp["solver"], dict(inp["options"])
    except (TypeError, ValueError, KeyError) as exc:
        raise InputError(f"the task's stored inputs are unreadable ({exc})", source) from None
    track = hybridlap.load_track(circ.get("source") or circ["name"])
    if solver == "qss":
        from hybridlap import qss

        t = track.resample(opts["ds"]) if opts.get("ds") else track
        res = qss.solve(veh, t, start=opts["start"], v0=opts.get("v0"))
    else:
        from hybridlap import ocp

        res = ocp.solve(veh, track, **_ocp_kwargs(opts))
    lap = _num(row["lap_time"])
    note = ("re-solved from the journal's inputs; journal lap "
            + (f"{lap:.3f} s" if lap is not None else f"none ({row['status']})"))
    label = f"{row['circuit']} {row['key'][:8]}"
    return run_from_result(res, label, source, veh, track, note=note)


def load_batch(path: str | Path, task: str | None = None) -> View:
    """Read a batch folder (``journal.sqlite``): its lap-time grids, and one task's lap.

    Parameters
    ----------
    path : str or Path
        The batch ``--out`` folder, or its ``journal.sqlite``.
    task : str, optional
        A task key (or a unique prefix of one), or ``"best"``: that task is solved
        again from its stored inputs (the journal keeps no channels).

    Returns
    -------
    View
        One :class:`Grid` per (job, solver, vehicle, circuit), and the task's lap.
    """
    p = Path(path)
    jpath = p / "journal.sqlite" if p.is_dir() else p
    if not jpath.is_file():
        raise InputError("no journal.sqlite: not a batch folder", str(p))
    rows = _journal_rows(jpath)
    if not rows:
        raise InputError("the journal has no task yet", str(jpath))
    view = View(grids=_grids(rows, str(p)))
    if task:
        row = _pick_task(rows, task, jpath)
        view.runs.append(solve_task(row, f"{p}#{row['key'][:16]}"))
    return view


# ------------------------------------------------------------------- study folder
def load_study(path: str | Path) -> View:
    """Read a study's folder (e.g. ``results/gear_opt``): its grids and racing lines.

    ``grid.csv`` (``circuit, mode, final_drive, motor_ratio, lap_time_s``) gives one
    :class:`Grid` per circuit and start mode; each ``racing_line_<circuit>.csv``
    (``s_m, t_s, x_m, y_m, n_m, xi_rad, v_mps``) an OCP lap, with its lap time and
    gearing from ``optimum.csv`` where that file has them.

    Parameters
    ----------
    path : str or Path
        The study's ``--out`` folder.

    Returns
    -------
    View
    """
    p = Path(path)
    view = View()
    gpath = p / "grid.csv"
    if gpath.is_file():
        df = _read_csv(gpath)
        need = {"circuit", "final_drive", "motor_ratio", "lap_time_s"}
        if not need <= set(df.columns):
            raise InputError(f"expected the columns {', '.join(sorted(need))}", str(gpath))
        if "mode" not in df.columns:
            df["mode"] = ""
        for (circ, mode), g in df.groupby(["circuit", "mode"], sort=False):
            fds = np.unique(g["final_drive"].to_numpy(float))
            mrs = np.unique(g["motor_ratio"].to_numpy(float))
            t = np.full((fds.size, mrs.size), np.nan)
            for fd, mr, lap in g[["final_drive", "motor_ratio", "lap_time_s"]].itertuples(
                    index=False):
                t[np.searchsorted(fds, fd), np.searchsorted(mrs, mr)] = lap
            view.grids.append(Grid(f"{p.name}: {circ}, QSS, {mode} lap".replace(", , ", ", "),
                                   str(p), fds, mrs, t))
    opt = _read_csv(p / "optimum.csv") if (p / "optimum.csv").is_file() else None
    car, _ = run_json_inputs(p)
    for line in sorted(p.glob("racing_line_*.csv")):
        df = _read_csv(line)
        if "s_m" not in df.columns or "v_mps" not in df.columns:
            continue  # the summary table racing_line.csv, not a trajectory
        ch = read_channels(df)
        circ = line.stem[len("racing_line_"):]
        lap, fd, mr, status = float(ch["t"][-1]) if "t" in ch else math.nan, None, None, "ok"
        note = "lap time: t at the last point"
        if opt is not None and {"circuit", "solver"} <= set(opt.columns):
            hit = opt[(opt["circuit"].astype(str) == circ) & (opt["solver"] == "ocp")]
            if len(hit):
                r = hit.iloc[0]
                lap = _num(r.get("lap_time_s")) or lap
                fd, mr = _num(r.get("final_drive")), _num(r.get("motor_ratio"))
                status, note = str(r.get("status", "ok")), "lap time from optimum.csv"
        view.runs.append(Run(label=f"{p.name}: {circ} OCP", source=str(line), solver="ocp",
                             success=math.isfinite(lap), status=status, message="",
                             lap_time=lap, track=circ, final_drive=fd, motor_ratio=mr,
                             vehicle=str((car or {}).get("name", "")),
                             vehicle_params=_geared(car, fd, mr), channels=ch,
                             track_source=circ, note=note))
    if not view.grids and not view.runs:
        raise InputError("nothing to show: no grid.csv or racing_line_<circuit>.csv", str(p))
    return view


def _geared(car: dict[str, Any] | None, fd: float | None,
            mr: float | None) -> dict[str, Any] | None:
    """Return the car dict at the given ratios (for its GGV envelope), or None."""
    if car is None or fd is None or mr is None or not isinstance(car.get("driveline"), dict):
        return None
    return {**car, "driveline": {**car["driveline"], "final_drive": fd, "motor_ratio": mr}}


# ------------------------------------------------------------------- any RUN
def load(spec: str, task: str | None = None) -> View:
    """Read one RUN argument of ``hybridlap view``.

    Parameters
    ----------
    spec : str
        A ``qss``/``ocp`` ``--out`` folder; a study's folder; a batch folder, optionally
        ``DIR#KEY`` (``#best``: the fastest task); or ``SOLVER:VEHICLE@TRACK[,K=V...]``
        to solve now.
    task : str, optional
        The task of a batch folder given without ``#KEY``.

    Returns
    -------
    View

    Raises
    ------
    InputError
        Naming ``spec`` when it is none of these.
    """
    spot = parse_spot(spec)
    if spot is not None and not Path(spec).exists():
        solver, veh, tr, ov = spot
        return View(runs=[solve_run(solver, veh, tr, ov)])
    path, hash_, key = spec.partition("#")
    p = Path(path if hash_ and not Path(spec).exists() else spec)
    if not p.exists():
        raise InputError("no such folder, and not SOLVER:VEHICLE@TRACK (e.g. "
                         "qss:paper@paper_800m)", spec)
    if (p / "journal.sqlite").is_file() or p.suffix == ".sqlite":
        return load_batch(p, key if hash_ else task)
    if hash_ and p != Path(spec):
        raise InputError("#KEY picks a task of a batch folder; this is not one", spec)
    if (p / "summary.json").is_file():
        return View(runs=[load_run(p)])
    if (p / "grid.csv").is_file() or any(p.glob("racing_line_*.csv")):
        return load_study(p)
    if p.is_dir():
        raise InputError("not a hybridlap results folder (expected summary.json, "
                         "journal.sqlite or a study's grid.csv)", spec)
    raise InputError("not a folder", spec)
