"""The gear study proper: the QSS grids, their refined optima and the OCP cases."""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from hybridlap.qss.optimize import RatioOptimum as Optimum
from hybridlap.qss.optimize import optimize_ratios

import hybridlap
from hybridlap import InputError, Track, Vehicle, qss
from hybridlap import physics as ph
from hybridlap.options import whole_number

from .config import (
    DEFAULT_FD_RANGE,
    DEFAULT_JOBS,
    DEFAULT_MR_RANGE,
    OCP_DS_LIMITS,
    OCP_FREE,
    OCP_MAX_CPU_S,
    OCP_MAX_ITER,
    OCP_TARGET_POINTS,
    QUICK_OCP_DS,
)

_count = whole_number(1)


def load_circuit(name: str, ds: float | None = None) -> Track:
    """Load a bundled circuit by name, or a track file by path.

    Raises
    ------
    InputError
        For a name that is neither bundled nor an existing file, or a bad file.
    """
    bundled = hybridlap.bundled_tracks()
    if name not in bundled and not Path(name).is_file():
        raise InputError(f"unknown circuit; expected a bundled name "
                         f"({', '.join(bundled) or 'none bundled'}) or a track file",
                         name, "--track")
    return hybridlap.load_track(name, ds=ds)


def modes_for(track: Track) -> tuple[str, str]:
    """Start modes run on a circuit: the paper's, then the flying (or standing) lap."""
    return ("paper", "flying") if track.closed else ("paper", "standing")


def geared(veh: Vehicle, final_drive: float, motor_ratio: float) -> Vehicle:
    """Return ``veh`` with the given final drive and motor reduction (-)."""
    dl = dataclasses.replace(veh.driveline, final_drive=float(final_drive),
                             motor_ratio=float(motor_ratio))
    return dataclasses.replace(veh, driveline=dl)


def without_motor(veh: Vehicle) -> Vehicle:
    """Return the same car, same mass, with its motor (and battery) removed."""
    d = veh.to_dict()
    d.pop("motor", None)
    d.pop("battery", None)
    d["name"] = f"{veh.name}_engine_only"
    return hybridlap.vehicle_from_dict(d, source=f"{veh.name} without its motor")


def without_engine(veh: Vehicle) -> Vehicle:
    """Return the same car, same mass, with its engine and gearbox removed."""
    d = veh.to_dict()
    d.pop("engine", None)
    d.pop("gearbox", None)
    d["name"] = f"{veh.name}_motor_only"
    return hybridlap.vehicle_from_dict(d, source=f"{veh.name} without its engine")


def variants(veh: Vehicle) -> dict[str, Vehicle]:
    """Return the car and, if it is a hybrid, its engine-only and motor-only versions."""
    out = {"hybrid": veh}
    if veh.engine is not None and veh.motor is not None:
        out["engine_only"] = without_motor(veh)
        out["motor_only"] = without_engine(veh)
    return out


def lap_time(veh: Vehicle, track: Track, final_drive: float, motor_ratio: float,
             start: str) -> float:
    """QSS lap time (s) at one gearing, NaN if infeasible (the same code as the grid)."""
    return float(qss.sweep(veh, track, [final_drive], [motor_ratio], start=start)[0, 0])


@dataclass
class Case:
    """One circuit in one start mode: the grid, its optimum, and the single-source cars.

    Attributes
    ----------
    track : Track
    mode : str
        ``paper``, ``flying`` or ``standing``.
    grid : ndarray
        Hybrid lap times (s) over (final drive, motor reduction), NaN where infeasible.
    optimum : Optimum
        The hybrid's refined optimum.
    single : dict
        ``engine_only`` and ``motor_only``: (final-drive axis, lap times (s), Optimum).
    extended : Optimum or None
        For the flying (or standing) lap whose optimum sits on a lower edge of the swept
        ranges: the optimum of a search that extends both ranges down to a quarter of
        their lower ends (log-spaced grid, then refined). None otherwise.
    extended_axes : tuple of ndarray or None
        The (final drive, motor reduction) axes of that search (-).
    extended_grid : ndarray or None
        Its lap times (s) over those axes.
    """

    track: Track
    mode: str
    grid: np.ndarray
    optimum: Optimum
    single: dict[str, tuple[np.ndarray, np.ndarray, Optimum]] = field(default_factory=dict)
    extended: Optimum | None = None
    extended_axes: tuple[np.ndarray, np.ndarray] | None = None
    extended_grid: np.ndarray | None = None


@dataclass
class Study:
    """Everything :func:`run` computed (inputs included)."""

    vehicle: Vehicle
    cars: dict[str, Vehicle]
    tracks: list[Track]
    final_drives: np.ndarray
    motor_ratios: np.ndarray
    cases: list[Case]
    quick: bool
    timings: dict[str, float] = field(default_factory=dict)
    #: the OCP per circuit (empty if it did not run) and why it did not run, if so
    ocp: list[OCPCase] = field(default_factory=list)
    ocp_off: str = ""

    @property
    def main(self) -> Track:
        """The circuit of the paper's figures (the first one)."""
        return self.tracks[0]

    def case(self, track: Track | str, mode: str) -> Case:
        """Return the case of a circuit (or its name) in a start mode."""
        name = track if isinstance(track, str) else track.name
        for c in self.cases:
            if c.track.name == name and c.mode == mode:
                return c
        raise KeyError((name, mode))


#: motor reduction held fixed for the single-source cars: it does nothing for the
#: engine-only car, and for the motor-only car only ``motor_ratio * final_drive`` matters,
#: so with 1 its final drive is the overall ratio.
SINGLE_MOTOR_RATIO = 1.0


#: the extended search reaches down to this fraction of the swept ranges' lower ends
EXTEND_FACTOR = 0.25


def extended_search(veh: Vehicle, track: Track, fds: np.ndarray, mrs: np.ndarray,
                    opt: Optimum, mode: str, n: int = 25, n_dense: int = 11
                    ) -> tuple[Optimum, tuple[np.ndarray, np.ndarray], np.ndarray] | None:
    """Search below the swept ranges when the optimum sits on their lower edge.

    Both ranges are extended down to :data:`EXTEND_FACTOR` times their lower ends on a
    log-spaced grid of ``n`` points per free axis, then refined as :func:`refine`.

    Returns
    -------
    (Optimum, (final-drive axis, motor-reduction axis), lap times) or None
        None if the optimum is not on a lower edge (or there is none).
    """
    if not opt.success or "=min" not in opt.at_bound:
        return None
    fd_ax = np.geomspace(EXTEND_FACTOR * fds[0], fds[-1], n) if fds.size > 1 else fds
    mr_ax = np.geomspace(EXTEND_FACTOR * mrs[0], mrs[-1], n) if mrs.size > 1 else mrs
    grid = qss.sweep(veh, track, fd_ax, mr_ax, start=mode)
    ext = optimize_ratios(veh, track, fd_ax, mr_ax, grid, mode, n_dense)
    ext.evaluations += grid.size
    return ext, (fd_ax, mr_ax), grid


def run(veh: Vehicle, tracks: Sequence[Track], fds: np.ndarray, mrs: np.ndarray,
        quick: bool = False, progress: Callable[[int], Any] | None = None,
        on_case: Callable[[Case, np.ndarray, np.ndarray], Any] | None = None) -> Study:
    """Run the sweeps and refinements on every circuit in both start modes.

    Parameters
    ----------
    veh : Vehicle
        The car.
    tracks : sequence of Track
        The circuits; the first carries the paper's figures.
    fds, mrs : ndarray
        Final-drive and motor-reduction grids (-).
    quick : bool
        Coarser refinement (for CI).
    progress : callable, optional
        Called with the number of laps done, as :func:`qss.sweep`.
    on_case : callable, optional
        Called as ``on_case(case, fds, mrs)`` as soon as each case is complete (the OCP
        runner starts its solves from it while the sweeps go on).

    Returns
    -------
    Study
    """
    t0 = time.perf_counter()
    cars = variants(veh)
    if veh.motor is None:  # the motor reduction does nothing: do not sweep it
        mrs = mrs[:1]
    n_dense = 5 if quick else 11
    cases = []
    for track in tracks:
        grids = [qss.sweep(veh, track, fds, mrs, start=mode, progress=progress)
                 for mode in modes_for(track)]
        if not any(np.any(np.isfinite(g)) for g in grids):
            raise InputError(
                f"no gearing in the grid completes a lap on circuit {track.name!r}: "
                f"final drive {fds[0]:g} to {fds[-1]:g}, motor reduction {mrs[0]:g} to "
                f"{mrs[-1]:g}; expected ranges where the car can move (the defaults: "
                f"--fd-range {DEFAULT_FD_RANGE} --mr-range {DEFAULT_MR_RANGE})",
                "--fd-range")
        for mode, grid in zip(modes_for(track), grids, strict=True):
            opt = optimize_ratios(veh, track, fds, mrs, grid, mode, n_dense)
            case = Case(track, mode, grid, opt)
            for name, car in cars.items():
                if name == "hybrid" or (name == "motor_only" and mode == "paper"):
                    continue  # a motor-only car has no 1st gear to start the paper's way
                mr = np.array([SINGLE_MOTOR_RATIO])
                times = qss.sweep(car, track, fds, mr, start=mode, progress=progress)
                case.single[name] = (fds, times[:, 0],
                                     optimize_ratios(car, track, fds, mr, times, mode, n_dense))
            # not for the paper's start: its start speed (1st gear at 3,500 rpm) grows as
            # 1/final drive, so below the range a lower final drive "wins" by the start rule
            if mode != "paper":
                ext = extended_search(veh, track, fds, mrs, opt, mode, n_dense=n_dense)
                if ext is not None:
                    case.extended, case.extended_axes, case.extended_grid = ext
            cases.append(case)
            if on_case is not None:
                on_case(case, fds, mrs)
    study = Study(veh, cars, list(tracks), fds, mrs, cases, quick)
    study.timings["sweeps_s"] = time.perf_counter() - t0
    return study


def n_laps(veh: Vehicle, tracks: Sequence[Track], fds: np.ndarray, mrs: np.ndarray) -> int:
    """Return the number of grid laps :func:`run` sweeps (for the progress bar)."""
    n_mr = mrs.size if veh.motor is not None else 1
    hybrid = veh.engine is not None and veh.motor is not None
    per_track = 2 * n_mr + (3 if hybrid else 0)  # motor-only: not in the paper's start
    return len(tracks) * fds.size * per_track


def ocp_spacing(track: Track, override: float | None = None, quick: bool = False) -> float:
    """OCP mesh spacing (m) on a circuit.

    ``override`` if given, else :data:`QUICK_OCP_DS` with ``quick``, else the track's
    length over :data:`OCP_TARGET_POINTS`, clipped to :data:`OCP_DS_LIMITS` and rounded
    to 1 cm.
    """
    if override is not None:
        return float(override)
    if quick:
        return QUICK_OCP_DS
    return round(float(np.clip(track.length / OCP_TARGET_POINTS, *OCP_DS_LIMITS)), 2)


def _ocp_options() -> Any:
    from hybridlap import ocp

    # every lap of the study on the joint solves' model (ocp.solve turns one force and
    # the speed caps' approach rows off where a ratio is free), so that its fixed-ratio
    # and joint laps compare like with like (docs/ocp_speed.md, sessions 13 and 14)
    return ocp.SolverOptions(max_iter=OCP_MAX_ITER, total_force=False, cap_rows=False,
                             extra={"max_cpu_time": OCP_MAX_CPU_S})


def _ocp_solve(veh: Vehicle, track: Track, mode: str, ds: float, fd: float, mr: float,
               warm: hybridlap.LapResult, free: tuple[str, ...] = (),
               bounds: dict[str, tuple[float, float]] | None = None,
               width: bool = True) -> hybridlap.LapResult:
    """One capped Ipopt solve, no recovery (the study's own sequence is the recovery)."""
    from hybridlap import ocp

    return ocp.solve(geared(veh, fd, mr), track, free=free, bounds=bounds, width=width,
                     ds=ds, warm_start=warm, start=mode, options=_ocp_options(),
                     recover=False)


def _best(runs: Sequence[tuple[str, hybridlap.LapResult]]
          ) -> tuple[str, hybridlap.LapResult] | None:
    ok = [r for r in runs if r[1].success]
    return min(ok, key=lambda r: r[1].lap_time) if ok else None


#: labels of the joint solves, by warm start
START_GRID = "QSS grid optimum"


START_REFINED = "QSS refined optimum"


START_FIXED = "OCP at the QSS optimum's fixed ratios"


def ocp_joint_job(veh: Vehicle, track: Track, mode: str, ds: float,
                  bounds: dict[str, tuple[float, float]], grid_point: tuple[float, float],
                  refined_point: tuple[float, float]) -> dict[str, Any]:
    """Joint OCP optimum with the track's width, then the OCP at the QSS optimum's ratios.

    1. The ratios free within ``bounds``, warm-started from ``qss.solve`` at the QSS grid
       optimum; again from the refined optimum if that differs.
    2. The ratios fixed at the refined QSS optimum, with the width, warm-started from the
       best joint lap (its racing line), or from QSS if none converged.
    3. If step 2 is faster than every joint lap by more than :data:`SAME_LAP_REL` (the
       joint solve stopped in a worse local optimum of the racing line) or no joint solve
       converged: the joint solve again, warm-started from step 2.

    Returns
    -------
    dict
        ``runs``: [(warm-start label, LapResult)] of the joint solves; ``width``: the
        fixed-ratio LapResult; ``wall_s``, ``cpu_s``: the job's wall and CPU time (s).
    """
    t0, c0 = time.perf_counter(), time.process_time()
    free = tuple(k for k in OCP_FREE if bounds[k][1] > bounds[k][0]
                 and (k != "driveline.motor_ratio" or veh.motor is not None))
    starts = [(START_GRID, grid_point)]
    if not np.allclose(refined_point, grid_point, rtol=1e-9, atol=0.0):
        starts.append((START_REFINED, refined_point))
    runs: list[tuple[str, hybridlap.LapResult]] = []
    warm_refined = None
    for label, (fd, mr) in starts:
        ws = qss.start_lap(geared(veh, fd, mr), track, start=mode)
        if (fd, mr) == tuple(refined_point):
            warm_refined = ws
        if free:
            runs.append((label, _ocp_solve(veh, track, mode, ds, fd, mr, ws, free, bounds)))
    if warm_refined is None:
        warm_refined = qss.start_lap(geared(veh, *refined_point), track, start=mode)
    best = _best(runs)
    width = _ocp_solve(veh, track, mode, ds, *refined_point,
                       best[1] if best is not None else warm_refined)
    if free and width.success and (best is None or
                                   width.lap_time < best[1].lap_time * (1.0 - SAME_LAP_REL)):
        runs.append((START_FIXED, _ocp_solve(veh, track, mode, ds, *refined_point, width,
                                             free, bounds)))
    return {"runs": runs, "width": width, "wall_s": time.perf_counter() - t0,
            "cpu_s": time.process_time() - c0}


def ocp_zero_job(veh: Vehicle, track: Track, mode: str, ds: float,
                 refined_point: tuple[float, float]) -> dict[str, Any]:
    """Solve the OCP at zero width (on the centreline) at the QSS optimum's ratios.

    Warm-started from QSS at the same ratios (the same problem on the centreline).

    Returns
    -------
    dict
        ``zero``: the LapResult; ``wall_s``, ``cpu_s``: the job's wall and CPU time (s).
    """
    t0, c0 = time.perf_counter(), time.process_time()
    ws = qss.start_lap(geared(veh, *refined_point), track, start=mode)
    zero = _ocp_solve(veh, track, mode, ds, *refined_point, ws, width=False)
    return {"zero": zero, "wall_s": time.perf_counter() - t0,
            "cpu_s": time.process_time() - c0}


@dataclass
class OCPCase:
    """The OCP on one circuit, beside its QSS optimum (flying lap).

    Attributes
    ----------
    track : Track
        The circuit as the study loaded it (the OCP resamples it to ``ds``).
    mode : str
        ``flying``.
    ds : float
        OCP mesh spacing (m).
    grid, refined : tuple of float
        QSS grid and refined optimum: (final drive (-), motor reduction (-), lap (s)).
    bounds : dict
        The ranges the joint solve frees the ratios in (-).
    runs : list of (str, LapResult)
        Every joint solve, labelled by its warm start (``START_*``).
    width, zero : LapResult or None
        The OCP at the refined QSS optimum's ratios, with the track's width and at zero
        width (``width=False``).
    qss_mesh : dict
        QSS laps (s) on the OCP's mesh: ``grid`` and ``refined`` ratios.
    wall_s, cpu_s : dict
        Wall and CPU time (s) of each job (``joint``, ``zero``).
    error : str
        A job that raised (its solves count as failed).
    """

    track: Track
    mode: str
    ds: float
    grid: tuple[float, float, float]
    refined: tuple[float, float, float]
    bounds: dict[str, tuple[float, float]]
    runs: list[tuple[str, hybridlap.LapResult]] = field(default_factory=list)
    width: hybridlap.LapResult | None = None
    zero: hybridlap.LapResult | None = None
    qss_mesh: dict[str, float] = field(default_factory=dict)
    wall_s: dict[str, float] = field(default_factory=dict)
    cpu_s: dict[str, float] = field(default_factory=dict)
    error: str = ""

    @property
    def n_points(self) -> int:
        """Mesh points of the OCP (-)."""
        return int(self.track.resample(self.ds).n)

    @property
    def joint(self) -> tuple[str, hybridlap.LapResult | None]:
        """The joint optimum: the fastest converged joint solve, with its warm start.

        If none converged: the first joint solve (failed). With no free ratio: the
        fixed-ratio solve.
        """
        best = _best(self.runs)
        if best is not None:
            return best
        if self.runs:
            return self.runs[0]
        return ("no free ratio: the fixed-ratio solve", self.width)

    @property
    def line(self) -> hybridlap.LapResult | None:
        """The racing line drawn: the joint optimum's, else the fixed-ratio one."""
        for res in (self.joint[1], self.width):
            if res is not None and res.success:
                return res
        return None

    @property
    def width_best(self) -> tuple[str, hybridlap.LapResult | None]:
        """The fastest converged lap with the width at the QSS optimum's ratios.

        The fixed-ratio solve, unless a joint solve that ended at the same ratios (its
        KKT point is one of the fixed-ratio problem too; the racing line has local
        optima) is faster by more than :data:`SAME_LAP_REL`.
        """
        fd, mr = self.refined[0], self.refined[1]
        fixed = ("fixed-ratio solve", self.width)
        same = [(f"joint solve from the {lab}", r) for lab, r in self.runs
                if r.success and math.isclose(r.params["final_drive"], fd, rel_tol=1e-6)
                and math.isclose(r.params["motor_ratio"], mr, rel_tol=1e-6)]
        if not same:
            return fixed
        best = min(same, key=lambda c: c[1].lap_time)
        if self.width is None or not self.width.success or \
                best[1].lap_time < self.width.lap_time * (1.0 - SAME_LAP_REL):
            return best
        return fixed

    @property
    def gain(self) -> tuple[float, float]:
        """Racing-line gain at the QSS optimum's ratios, (s) and (%).

        (zero width - width), and that over the zero-width lap, with the width lap of
        :attr:`width_best`; NaN unless both converged.
        """
        wd = self.width_best[1]
        if wd is None or self.zero is None or not (wd.success and self.zero.success):
            return math.nan, math.nan
        d = self.zero.lap_time - wd.lap_time
        return d, 100.0 * d / self.zero.lap_time


#: two OCP laps closer than this (relative) count as the same lap
SAME_LAP_REL = 1e-4


def _failed(status: str, message: str) -> hybridlap.LapResult:
    return hybridlap.LapResult("ocp", False, status, message, math.nan)


class OCPRunner:
    """Start the OCP of each circuit as soon as its QSS case is done; collect the results.

    Used as the ``on_case`` callback of :func:`run`, which queues each circuit's OCP as
    two jobs (the joint solve and the fixed-ratio solve with width, :func:`ocp_joint_job`;
    the zero-width solve, :func:`ocp_zero_job`). :meth:`start` hands them, longest first
    (by mesh points), to ``jobs`` worker processes (spawned) that run while the figures
    are drawn; with ``jobs=1`` they run in this process (:class:`hybridlap.engine.CallPool`).

    Parameters
    ----------
    veh : Vehicle
        The car.
    main : str
        Name of the main circuit (``--quick`` runs the OCP on it only).
    jobs : int
        Worker processes (1: none).
    quick : bool
        The main circuit only, at :data:`QUICK_OCP_DS`.
    ds : float, optional
        Mesh spacing (m) on every circuit (default: :func:`ocp_spacing`).
    quiet : bool
        No progress lines while :meth:`collect` waits for the solves.
    """

    def __init__(self, veh: Vehicle, main: str, jobs: int = DEFAULT_JOBS,
                 quick: bool = False, ds: float | None = None, quiet: bool = True):
        self.veh, self.main, self.jobs, self.quick, self.ds = veh, main, jobs, quick, ds
        self.quiet = quiet
        self.pending: list[tuple[OCPCase, dict[str, Any]]] = []
        self.queue: list[tuple[float, dict[str, Any], str, Callable[..., Any], tuple]] = []
        #: (circuit, reason) of the circuits the OCP does not run on
        self.skipped: list[tuple[str, str]] = []
        self.pool: Any = None
        self.t0 = time.perf_counter()

    def __call__(self, case: Case, fds: np.ndarray, mrs: np.ndarray) -> None:
        """Queue the OCP jobs of ``case`` if it qualifies (see the module docstring)."""
        if case.mode == "paper":
            return
        track, o = case.track, case.optimum
        if not track.closed:
            self.skipped.append((track.name, "open circuit (no racing line to gain on a "
                                             "straight; the standing-start OCP is slow)"))
            return
        if self.quick and track.name != self.main:
            self.skipped.append((track.name, "--quick: the main circuit only"))
            return
        if not o.success:
            self.skipped.append((track.name, "no feasible QSS gearing to start from"))
            return
        bounds = {"driveline.final_drive": (float(fds[0]), float(fds[-1])),
                  "driveline.motor_ratio": (float(mrs[0]), float(mrs[-1]))}
        ds = ocp_spacing(track, self.ds, self.quick)
        oc = OCPCase(track, case.mode, ds, (o.grid_final_drive, o.grid_motor_ratio,
                                            o.grid_lap_time),
                     (o.final_drive, o.motor_ratio, o.lap_time), bounds)
        grid_pt, ref_pt = (o.grid_final_drive, o.grid_motor_ratio), (o.final_drive,
                                                                     o.motor_ratio)
        jobs: dict[str, Any] = {}
        self.pending.append((oc, jobs))
        n = track.length / ds  # cost: the joint job runs 2-3 solves, the zero-width one 1
        self.queue.append((3.0 * n, jobs, "joint", ocp_joint_job,
                           (self.veh, track, case.mode, ds, bounds, grid_pt, ref_pt)))
        self.queue.append((n, jobs, "zero", ocp_zero_job,
                           (self.veh, track, case.mode, ds, ref_pt)))

    def start(self) -> None:
        """Submit the queued jobs, longest first (no-op when already started)."""
        for _, jobs, key, fn, args in sorted(self.queue, key=lambda q: -q[0]):
            jobs[key] = self._submit(fn, *args)
        self.queue = []

    def _submit(self, fn: Callable[..., dict[str, Any]], *args: Any) -> Any:
        if self.pool is None:
            from hybridlap.engine import CallPool

            self.pool = CallPool(self.jobs)
        return self.pool.submit(fn, *args)

    def _wait_reporting(self) -> None:
        """Wait for the solves, with a progress line every few seconds (none if quiet)."""
        from concurrent.futures import FIRST_COMPLETED, wait

        from hybridlap.progress import Progress

        futures = {job for _, jobs in self.pending for job in jobs.values()}
        with Progress(total=len(futures), desc="OCP solves", unit="solve",
                      enabled=not self.quiet and bool(futures)) as bar:
            bar.update(sum(f.done() for f in futures))
            left = {f for f in futures if not f.done()}
            while left:
                done, left = wait(left, timeout=bar.interval, return_when=FIRST_COMPLETED)
                bar.update(len(done))

    def collect(self) -> list[OCPCase]:
        """Wait for every job; return the OCP cases (a job that raised counts as failed)."""
        self.start()
        self._wait_reporting()
        for oc, jobs in self.pending:
            for key, job in sorted(jobs.items()):
                try:
                    out = job.result()
                except Exception as exc:  # noqa: BLE001 - reported, never a lap time
                    msg = f"{type(exc).__name__}: {exc}".splitlines()[0]
                    oc.error = "; ".join(filter(None, [oc.error, f"{key} job: {msg}"]))
                    if key == "joint":
                        oc.width = _failed("error", msg)
                    else:
                        oc.zero = _failed("error", msg)
                    continue
                oc.wall_s[key] = float(out["wall_s"])
                oc.cpu_s[key] = float(out["cpu_s"])
                if key == "joint":
                    oc.runs, oc.width = list(out["runs"]), out["width"]
                else:
                    oc.zero = out["zero"]
            mesh = oc.track.resample(oc.ds)
            for name, (fd, mr, _) in (("grid", oc.grid), ("refined", oc.refined)):
                oc.qss_mesh[name] = qss.solve(geared(self.veh, fd, mr), mesh,
                                              start=oc.mode).lap_time
        self.close()
        return [oc for oc, _ in self.pending]

    def close(self) -> None:
        """Shut the worker processes down (cancelling what has not started)."""
        if self.pool is not None:
            self.pool.close(cancel=True)
            self.pool = None


def gearing_limits(veh: Vehicle, fd: float, mr: float) -> dict[str, float]:
    """Speed limits (m/s) of one gearing.

    Returns
    -------
    dict
        ``v_rev6``: engine rev limit in top gear; ``v_motor_cap``: motor mechanical
        limit; ``v_motor_zero``: motor torque reaches zero (back-EMF); ``v_top``:
        straight-line top speed (QSS); ``v_traction``: the drive exceeds the tyre limit
        ``mu_x Fz`` below this speed (0 if never); ``limit``: what sets ``v_top``.
    """
    r = veh.tyre.radius
    inf = math.inf
    v_rev6 = v_mzero = inf
    if veh.engine is not None and veh.gearbox is not None:
        v_rev6 = veh.engine.rev_limit * r / (veh.gearbox.primary * veh.gearbox.ratios[-1] * fd)
    if veh.motor is not None:
        v_mzero = veh.motor.speed_zero_torque * r / (mr * fd)
    v_cap = ph.motor_speed_cap(fd, mr, veh)
    v_top = qss.qss_top_speed(veh, fd, mr)
    v = np.linspace(1e-3, max(v_top, 1e-3), 2001)
    over = ph.drive_force_max(v, fd, mr, veh) >= veh.tyre.mu_x * ph.normal_load(v, veh)
    v_tr = float(v[np.nonzero(~over)[0][0] - 1]) if over[0] and not over.all() else (
        v_top if over.all() else 0.0)
    if math.isclose(v_top, v_cap, rel_tol=1e-3):
        limit = "motor mechanical limit"
    elif math.isclose(v_top, v_rev6, rel_tol=2e-3):
        limit = "engine rev limit in top gear"
    else:
        limit = "power = drag + rolling resistance"
    return {"v_rev6": v_rev6, "v_motor_cap": v_cap, "v_motor_zero": v_mzero, "v_top": v_top,
            "v_traction": v_tr, "limit": limit}


def launch(veh: Vehicle, fd: float, mr: float, start: str = "paper") -> dict[str, float]:
    """Launch acceleration (m/s^2) of one gearing, against the tyre limit.

    Returns
    -------
    dict
        ``v0`` (m/s), ``f_drive`` and ``f_tyre`` (N) at ``v0``, ``a0``: the acceleration
        at ``v0`` on a straight, ``a_tyre``: ``mu_x g - R(v0)/m``, the traction-limited
        value, ``traction_limited`` (bool), and ``tyre_share``: the share of the speed
        range from ``v0`` to the top speed over which the drive exceeds the tyre limit.
    """
    tb = ph.engine_tables(veh) if veh.engine is not None else None
    v0 = tb.u_launch / fd if (tb is not None and start == "paper") else 0.0
    m = veh.mass
    fdr = float(ph.drive_force_max(np.array(v0), fd, mr, veh))
    ftyre = float(veh.tyre.mu_x * ph.normal_load(v0, veh))
    res = float(ph.resistance(v0, veh))
    a0 = (min(fdr, ftyre) - res) / m
    vtop = qss.qss_top_speed(veh, fd, mr)
    v = np.linspace(min(v0, vtop), vtop, 401)[:-1]
    over = ph.drive_force_max(v, fd, mr, veh) >= veh.tyre.mu_x * ph.normal_load(v, veh)
    return {"v0": v0, "f_drive": fdr, "f_tyre": ftyre, "a0": a0,
            "a_tyre": (ftyre - res) / m, "traction_limited": fdr >= ftyre,
            "tyre_share": float(over.mean()) if v.size else math.nan}


def trace_stats(veh: Vehicle, res: hybridlap.LapResult) -> dict[str, float]:
    """Speed-limit and tyre-limit shares of a lap (fractions of its distance)."""
    ch = res.channels
    v, s, k, ax = ch["v"], ch["s"], ch["kappa"], ch["ax"]
    fd, mr = res.params["final_drive"], res.params["motor_ratio"]
    vtop = qss.qss_top_speed(veh, fd, mr)
    w = np.gradient(s) if s.size > 1 else np.ones_like(s)
    w = w / w.sum()
    drive = ph.drive_force_max(v, fd, mr, veh)
    tyre = ph.tyre_fx_max(v, k, veh)
    accel = ax > 1e-6
    return {"v_max": float(v.max()), "v_top": vtop,
            "at_top_speed": float(w[v >= 0.99 * vtop].sum()),
            "tyre_limited_accel": float(w[accel & (drive >= tyre)].sum()),
            "accelerating": float(w[accel].sum())}


def motor_launch_share(veh: Vehicle, fd: float, mr: float, v: float) -> float:
    """Share of the motor's full-load force the tyre can use at ``v`` (m/s) on a straight."""
    fm = float(ph.motor_force_max(np.array(v), fd, mr, veh))
    if fm <= 0:
        return math.nan
    fe = float(ph.engine_force_max(np.array(v), fd, veh))
    room = veh.tyre.mu_x * float(ph.normal_load(v, veh)) - fe
    return float(np.clip(room / fm, 0.0, 1.0))
