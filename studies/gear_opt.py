"""The paper's gear-ratio study (its section 4), reproduced and extended with QSS.

``python -m studies.gear_opt`` sweeps the final drive and the motor reduction of the
paper's hybrid on ``paper_800m`` and on circuits of other speed ranges, refines the best
grid point, compares the hybrid with the same car without its motor and without its
engine, and writes figures, CSV tables and ``report.md`` to ``results/gear_opt/``.

Start modes (``qss.solve(start=...)``):

* ``paper``: the paper's set-up (section 4.1): a single lap from ``s = 0`` in 1st gear
  at 3,500 rpm, shifting up at 10,000 rpm, held at the 6th-gear rev limit. Figures 14-17
  (the reproductions) use it.
* ``flying``: a closed flying lap whose end speed equals its start speed; on an open
  circuit (the 75 m acceleration run) ``standing``, from rest, takes its place. The
  optimum per circuit is given in both modes; the comparison between circuits
  (``optimum_by_circuit.png``) uses this one, the lap a circuit is really driven in.

The OCP (``ocp.solve``, issue 4) then adds, on each closed circuit in the flying lap:

* the joint optimum of the final drive and the motor reduction with the track's width
  (both ratios free within the swept ranges), warm-started from QSS at the circuit's QSS
  grid optimum (and, where it differs, at its refined optimum), beside the QSS optimum;
* the racing-line gain at the QSS optimum's fixed ratios: (OCP at zero width - OCP with
  the width) / OCP at zero width, on the same mesh;
* a figure of the racing line (``racing_line_<circuit>.png``) and its trajectory as CSV.

Open circuits (the acceleration run) are skipped: a straight has no racing line to gain
(there the OCP laps the same with and without the width), and the standing-start OCP
takes hundreds of Ipopt iterations (about 360 for the joint solve at 1 m), more than the
study's time budget allows for nothing to show. The OCP mesh is ``length / 200``
clipped to 2-10 m (``--ocp-ds`` overrides; ``--quick``: 4 m, on the main circuit only);
the solves run in ``--jobs`` worker processes (default 2), longest first, while the
figures are drawn. ``--no-ocp`` skips the OCP.

Ranges are ``START:STOP:NUM`` (``numpy.linspace``: NUM values from START to STOP, both
included) or a single value ``V`` that fixes the ratio, e.g. ``--fd-range 1:30:30
--mr-range 2``.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import hybridlap
from hybridlap import InputError, Track, Vehicle, qss
from hybridlap import physics as ph
from hybridlap.options import positive_number, whole_number
from hybridlap.params import G

PROG = "python -m studies.gear_opt"

#: circuits of the default run: closed circuits of rising speed range, and the 75 m
#: acceleration run (from standing). The first one carries the paper's figures.
DEFAULT_TRACKS = ("paper_800m", "fsds_competition_1", "norisring", "acceleration_75m")
QUICK_TRACKS = ("paper_800m", "acceleration_75m")
DEFAULT_FD_RANGE = "1:30:30"  # the paper sweeps the final drive from 1 to 30
DEFAULT_MR_RANGE = "2:15:14"  # and the motor reduction over 2, 5, 15
QUICK_FD_RANGE = "1:30:8"
QUICK_MR_RANGE = "2:15:4"
DEFAULT_OUT = "results/gear_opt"

#: the values the paper plots (Figures 14 and 15) and its reported optimum
PAPER_FINAL_DRIVES = (1.0, 12.0, 30.0)
PAPER_MOTOR_RATIOS = (2.0, 5.0, 15.0)
PAPER_OPTIMUM = (12.0, 2.0)

#: files written, relative to ``--out``
FIGURES = {
    "fig14": "fig14_speed_vs_distance_final_drive.png",
    "fig15": "fig15_speed_vs_distance_motor_ratio.png",
    "fig16": "fig16_lap_time_vs_final_drive.png",
    "fig17": "fig17_lap_time_vs_motor_ratio.png",
    "map": "lap_time_map.png",
    "circuits": "optimum_by_circuit.png",
    "traction": "traction_diagram.png",
    "ggv": "ggv_envelope.png",
    "torque": "torque_curves.png",
}
TABLES = {"grid": "grid.csv", "optimum": "optimum.csv", "gain": "hybrid_gain.csv"}
REPORT = "report.md"
MAIN_FIGURE = FIGURES["map"]

GRID_COLUMNS = ("circuit", "mode", "final_drive", "motor_ratio", "lap_time_s", "success")

#: the OCP (issue 4): files written when it runs (``{circuit}``: the circuit's name)
OCP_TABLES = {"racing_line": "racing_line.csv"}
RACING_LINE_FIGURE = "racing_line_{circuit}.png"
RACING_LINE_TRAJECTORY = "racing_line_{circuit}.csv"
#: the ratios the joint OCP frees
OCP_FREE = ("driveline.final_drive", "driveline.motor_ratio")
#: OCP mesh: about this many points per circuit, spacing clipped to OCP_DS_LIMITS (m)
OCP_TARGET_POINTS = 200
OCP_DS_LIMITS = (2.0, 10.0)
QUICK_OCP_DS = 4.0
#: caps on each Ipopt call (iterations, wall time in s): a solve that hits one is reported
#: as failed with Ipopt's status, so a hard case cannot hold the study up
OCP_MAX_ITER = 500
OCP_MAX_WALL_S = 60.0
DEFAULT_JOBS = 2


# ---------------------------------------------------------------------------------
# arguments
# ---------------------------------------------------------------------------------
class _UsageError(Exception):
    """A bad argument; :func:`main` prints it on one line and returns 2."""


class _Parser(argparse.ArgumentParser):
    """ArgumentParser that raises instead of printing the usage and exiting."""

    def error(self, message: str) -> None:  # type: ignore[override]
        """Raise :class:`_UsageError` with argparse's message."""
        raise _UsageError(message)


def parse_range(text: str) -> np.ndarray:
    """Parse a ratio range ``START:STOP:NUM`` (or a single value ``V``).

    Parameters
    ----------
    text : str
        ``"1:30:30"``: 30 values from 1 to 30 inclusive (``numpy.linspace``); ``"2"``:
        the single value 2. Ratios are dimensionless and must be > 0.

    Returns
    -------
    ndarray
        The ratios (-), increasing.

    Raises
    ------
    argparse.ArgumentTypeError
        On a malformed, empty, decreasing or non-positive range.
    """
    parts = text.split(":")
    if len(parts) not in (1, 3):
        raise argparse.ArgumentTypeError(
            f"expected START:STOP:NUM (e.g. 1:30:30) or one value, got {text!r}")
    try:
        start = float(parts[0])
        stop = float(parts[1]) if len(parts) == 3 else start
        num = int(parts[2]) if len(parts) == 3 else 1
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected numbers START:STOP:NUM with an integer NUM, got {text!r}") from None
    if not (math.isfinite(start) and math.isfinite(stop)) or start <= 0 or stop <= 0:
        raise argparse.ArgumentTypeError(f"ratios must be finite and > 0, got {text!r}")
    if num < 1:
        raise argparse.ArgumentTypeError(f"empty range {text!r}: NUM must be >= 1")
    if stop < start or (num == 1 and stop != start) or (num > 1 and stop == start):
        raise argparse.ArgumentTypeError(
            f"empty range {text!r}: expected START < STOP with NUM >= 2 "
            f"(or START = STOP with NUM = 1)")
    return np.linspace(start, stop, num)


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of ``python -m studies.gear_opt``."""
    p = _Parser(prog=PROG, description=__doc__.split("\n\n")[0],
                formatter_class=argparse.RawDescriptionHelpFormatter,
                epilog="Ranges: START:STOP:NUM gives NUM values from START to STOP, both "
                       "included (numpy.linspace); a single value V fixes the ratio.")
    p.add_argument("--vehicle", default="paper", metavar="NAME|PATH",
                   help="bundled vehicle name or TOML file (default: paper)")
    p.add_argument("--track", action="append", default=None, metavar="NAME|PATH",
                   help="circuit (repeatable); the first carries Figures 14-17. Default: "
                        + ", ".join(DEFAULT_TRACKS) + " (--quick: "
                        + ", ".join(QUICK_TRACKS) + ")")
    p.add_argument("--out", default=DEFAULT_OUT, metavar="DIR",
                   help=f"output folder (default: {DEFAULT_OUT}/)")
    p.add_argument("--fd-range", type=parse_range, default=None, metavar="START:STOP:NUM",
                   help=f"final drive grid (-), default {DEFAULT_FD_RANGE} "
                        f"(--quick: {QUICK_FD_RANGE})")
    p.add_argument("--mr-range", type=parse_range, default=None, metavar="START:STOP:NUM",
                   help=f"motor reduction grid (-), default {DEFAULT_MR_RANGE} "
                        f"(--quick: {QUICK_MR_RANGE})")
    p.add_argument("--ds", type=positive_number, default=None, metavar="M",
                   help="resample every circuit to this spacing (m); default: as loaded")
    p.add_argument("--quick", action="store_true",
                   help="coarse grid and fewer circuits; the OCP on the main circuit only, "
                        f"at {QUICK_OCP_DS:g} m (for CI)")
    p.add_argument("--no-ocp", action="store_true",
                   help="skip the OCP (joint optimum and racing line)")
    p.add_argument("--ocp-ds", type=positive_number, default=None, metavar="M",
                   help=f"OCP mesh spacing (m) on every circuit; default: length / "
                        f"{OCP_TARGET_POINTS} clipped to {OCP_DS_LIMITS[0]:g}-"
                        f"{OCP_DS_LIMITS[1]:g} m (--quick: {QUICK_OCP_DS:g} m)")
    p.add_argument("--jobs", type=_count, default=DEFAULT_JOBS, metavar="N",
                   help=f"worker processes for the OCP solves (default {DEFAULT_JOBS}; 1: "
                        "in this process, after the figures)")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no summary")
    return p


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


# ---------------------------------------------------------------------------------
# the study
# ---------------------------------------------------------------------------------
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
class Optimum:
    """The best gearing found on one circuit in one start mode.

    Attributes
    ----------
    success : bool
        False if no grid point completes the lap.
    final_drive, motor_ratio, lap_time : float
        The refined optimum (-, -, s).
    grid_final_drive, grid_motor_ratio, grid_lap_time : float
        The best grid point (-, -, s).
    method : str
        Which stage gave the refined optimum (``grid``, ``dense``, ``nelder-mead``,
        ``bounded-brent``).
    note : str
        Anything to know (the fallback to the grid point, a bound reached).
    at_bound : str
        Which range bounds the optimum sits on (``final_drive=min`` ...), else empty.
    evaluations : int
        Laps run by the refinement (-).
    """

    success: bool
    final_drive: float = math.nan
    motor_ratio: float = math.nan
    lap_time: float = math.nan
    grid_final_drive: float = math.nan
    grid_motor_ratio: float = math.nan
    grid_lap_time: float = math.nan
    method: str = ""
    note: str = ""
    at_bound: str = ""
    evaluations: int = 0


def _bracket(values: np.ndarray, i: int) -> tuple[float, float]:
    return float(values[max(i - 1, 0)]), float(values[min(i + 1, values.size - 1)])


def refine(veh: Vehicle, track: Track, fds: np.ndarray, mrs: np.ndarray, grid: np.ndarray,
           start: str, n_dense: int = 11) -> Optimum:
    """Refine the best grid point: a dense grid over its neighbour cells, then a polish.

    The polish is Nelder-Mead (bounded to the neighbour cells) in 2-D, or bounded Brent
    (``minimize_scalar``) when one ratio is fixed. The result is the best of the grid
    point, the dense grid and the polish, so it is never worse than any grid point; if
    the refinement finds nothing better the grid point is kept and ``note`` says so.

    Parameters
    ----------
    veh, track, start
        As :func:`qss.sweep`.
    fds, mrs : ndarray
        The grid axes (-), increasing.
    grid : ndarray, shape (fds.size, mrs.size)
        Lap times (s) on the grid, NaN where infeasible.
    n_dense : int
        Dense points per free axis across the neighbour cells.

    Returns
    -------
    Optimum
    """
    from scipy.optimize import minimize, minimize_scalar

    if not np.any(np.isfinite(grid)):
        return Optimum(False, note="no grid point completes the lap")
    i, j = np.unravel_index(int(np.nanargmin(grid)), grid.shape)
    g_fd, g_mr, g_t = float(fds[i]), float(mrs[j]), float(grid[i, j])
    (fd_lo, fd_hi), (mr_lo, mr_hi) = _bracket(fds, i), _bracket(mrs, j)
    free_fd, free_mr = fd_hi > fd_lo, mr_hi > mr_lo
    evals = 0

    def f(fd: float, mr: float) -> float:
        nonlocal evals
        evals += 1
        t = lap_time(veh, track, fd, mr, start)
        return t if math.isfinite(t) else math.inf

    best = (g_t, g_fd, g_mr, "grid")
    if free_fd or free_mr:
        dfd = np.linspace(fd_lo, fd_hi, n_dense) if free_fd else np.array([g_fd])
        dmr = np.linspace(mr_lo, mr_hi, n_dense) if free_mr else np.array([g_mr])
        dense = qss.sweep(veh, track, dfd, dmr, start=start)
        evals += dense.size
        if np.any(np.isfinite(dense)):
            a, b = np.unravel_index(int(np.nanargmin(dense)), dense.shape)
            if dense[a, b] < best[0]:
                best = (float(dense[a, b]), float(dfd[a]), float(dmr[b]), "dense")
        x0 = (best[1], best[2])
        if free_fd and free_mr:
            h_fd, h_mr = (fd_hi - fd_lo) / (n_dense - 1), (mr_hi - mr_lo) / (n_dense - 1)
            simplex = np.array([x0, (min(x0[0] + h_fd, fd_hi), x0[1]),
                                (x0[0], min(x0[1] + h_mr, mr_hi))])
            if np.allclose(simplex[1], simplex[0]):
                simplex[1, 0] = max(x0[0] - h_fd, fd_lo)
            if np.allclose(simplex[2], simplex[0]):
                simplex[2, 1] = max(x0[1] - h_mr, mr_lo)
            res = minimize(lambda x: f(x[0], x[1]), np.array(x0), method="Nelder-Mead",
                           bounds=[(fd_lo, fd_hi), (mr_lo, mr_hi)],
                           options={"initial_simplex": simplex, "xatol": 1e-4,
                                    "fatol": 1e-7, "maxfev": 400})
            cand = (float(res.fun), float(res.x[0]), float(res.x[1]), "nelder-mead")
        else:
            if free_fd:
                res = minimize_scalar(lambda x: f(x, g_mr), bounds=(fd_lo, fd_hi),
                                      method="bounded", options={"xatol": 1e-5})
                cand = (float(res.fun), float(res.x), g_mr, "bounded-brent")
            else:
                res = minimize_scalar(lambda x: f(g_fd, x), bounds=(mr_lo, mr_hi),
                                      method="bounded", options={"xatol": 1e-5})
                cand = (float(res.fun), g_fd, float(res.x), "bounded-brent")
        if cand[0] < best[0]:
            best = cand
    t, fd, mr, method = best
    grid_min = float(np.nanmin(grid))
    note = ""
    if not t <= grid_min:  # cannot happen (the grid point is a candidate); checked anyway
        t, fd, mr, method = g_t, g_fd, g_mr, "grid"
        note = "refinement worse than the grid: grid point kept"
    elif method == "grid":
        note = "refinement found nothing better: grid point kept"
    bounds = []
    for name, x, ax in (("final_drive", fd, fds), ("motor_ratio", mr, mrs)):
        if ax.size > 1 and math.isclose(x, ax[0], rel_tol=1e-6):
            bounds.append(f"{name}=min")
        elif ax.size > 1 and math.isclose(x, ax[-1], rel_tol=1e-6):
            bounds.append(f"{name}=max")
    if bounds:
        note = "; ".join(filter(None, [note, "at the edge of the swept range"]))
    return Optimum(True, fd, mr, t, g_fd, g_mr, g_t, method, note, " ".join(bounds), evals)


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
    ext = refine(veh, track, fd_ax, mr_ax, grid, mode, n_dense)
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
        for mode in modes_for(track):
            grid = qss.sweep(veh, track, fds, mrs, start=mode, progress=progress)
            opt = refine(veh, track, fds, mrs, grid, mode, n_dense)
            case = Case(track, mode, grid, opt)
            for name, car in cars.items():
                if name == "hybrid" or (name == "motor_only" and mode == "paper"):
                    continue  # a motor-only car has no 1st gear to start the paper's way
                mr = np.array([SINGLE_MOTOR_RATIO])
                times = qss.sweep(car, track, fds, mr, start=mode, progress=progress)
                case.single[name] = (fds, times[:, 0],
                                     refine(car, track, fds, mr, times, mode, n_dense))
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


# ---------------------------------------------------------------------------------
# the OCP: joint optimum and racing line (issue 4)
# ---------------------------------------------------------------------------------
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

    return ocp.SolverOptions(max_iter=OCP_MAX_ITER, extra={"max_wall_time": OCP_MAX_WALL_S})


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
        ws = qss.solve(geared(veh, fd, mr), track, start=mode)
        if (fd, mr) == tuple(refined_point):
            warm_refined = ws
        if free:
            runs.append((label, _ocp_solve(veh, track, mode, ds, fd, mr, ws, free, bounds)))
    if warm_refined is None:
        warm_refined = qss.solve(geared(veh, *refined_point), track, start=mode)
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
    ws = qss.solve(geared(veh, *refined_point), track, start=mode)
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
    are drawn; with ``jobs=1`` they run in this process at :meth:`collect`.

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
    """

    def __init__(self, veh: Vehicle, main: str, jobs: int = DEFAULT_JOBS,
                 quick: bool = False, ds: float | None = None):
        self.veh, self.main, self.jobs, self.quick, self.ds = veh, main, jobs, quick, ds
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
        if self.jobs <= 1:
            return (fn, args)  # run at collect()
        if self.pool is None:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            self.pool = ProcessPoolExecutor(self.jobs,
                                            mp_context=multiprocessing.get_context("spawn"))
        # by the module's import name, so that workers find it under `python -m` too
        mod = sys.modules.get("hybridlap.studies.gear_opt") or __import__(
            "hybridlap.studies.gear_opt", fromlist=["_"])
        return self.pool.submit(getattr(mod, fn.__name__), *args)

    def collect(self) -> list[OCPCase]:
        """Wait for every job; return the OCP cases (a job that raised counts as failed)."""
        self.start()
        for oc, jobs in self.pending:
            for key, job in sorted(jobs.items()):
                try:
                    out = job[0](*job[1]) if isinstance(job, tuple) else job.result()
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
            self.pool.shutdown(wait=True, cancel_futures=True)
            self.pool = None


# ---------------------------------------------------------------------------------
# physics checks of the paper's findings
# ---------------------------------------------------------------------------------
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
    v_cap = ph.speed_cap(fd, mr, veh)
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


# ---------------------------------------------------------------------------------
# tables
# ---------------------------------------------------------------------------------
def _num(x: Any) -> Any:
    """CSV cell: floats at full precision (they round-trip), empty for NaN."""
    if isinstance(x, float | np.floating):
        return "" if not math.isfinite(float(x)) else repr(float(x))
    return x


def _write_csv(path: Path, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for r in rows:
            w.writerow([_num(x) for x in r])


def grid_rows(study: Study) -> list[tuple[Any, ...]]:
    """Rows of ``grid.csv``: circuit, mode, final_drive, motor_ratio, lap_time_s, success."""
    rows = []
    for c in study.cases:
        for i, fd in enumerate(study.final_drives):
            for j, mr in enumerate(study.motor_ratios[:c.grid.shape[1]]):
                t = float(c.grid[i, j])
                rows.append((c.track.name, c.mode, float(fd), float(mr), t, math.isfinite(t)))
    return rows


OPTIMUM_COLUMNS = (
    "circuit", "mode", "length_m", "closed", "solver", "grid_final_drive",
    "grid_motor_ratio", "grid_lap_time_s", "final_drive", "motor_ratio", "lap_time_s",
    "refine_method", "refine_evaluations", "at_bound", "note", "top_speed_mps",
    "mean_speed_mps", "v_top_gearing_mps", "speed_limit", "success", "status", "warm_start",
    "ocp_ds_m", "ocp_points", "ocp_iterations", "ocp_solve_time_s", "ocp_solves",
    "qss_grid_same_mesh_lap_time_s")


def _at_bound(fd: float, mr: float, fds: np.ndarray, mrs: np.ndarray,
              rel: float = 1e-6) -> str:
    out = []
    for name, x, ax in (("final_drive", fd, fds), ("motor_ratio", mr, mrs)):
        if ax.size > 1 and math.isclose(x, ax[0], rel_tol=rel):
            out.append(f"{name}=min")
        elif ax.size > 1 and math.isclose(x, ax[-1], rel_tol=rel):
            out.append(f"{name}=max")
    return " ".join(out)


def _it(res: hybridlap.LapResult | None) -> int:
    return int(res.stats.get("iterations", -1)) if res is not None else -1


def _solve_s(res: hybridlap.LapResult | None) -> float:
    return float(res.stats.get("solve_time_s", math.nan)) if res is not None else math.nan


def _runs_note(oc: OCPCase) -> str:
    parts = [f"from the {lab}: {_lap_or_status(r)} ({_it(r)} it)" for lab, r in oc.runs]
    if oc.error:
        parts.append(oc.error)
    return "; ".join(parts)


def _lap_or_status(res: hybridlap.LapResult | None, spec: str = ".3f") -> str:
    if res is None:
        return "not run"
    return f"{format(res.lap_time, spec)} s" if res.success else f"failed ({res.status})"


def ocp_rows(study: Study) -> list[tuple[Any, ...]]:
    """Rows of ``optimum.csv`` with ``solver = "ocp"``: the joint optimum per circuit.

    ``grid_*`` is the QSS grid optimum the joint solve starts from; the ratios and the
    lap time are the joint optimum's, empty unless it converged (``success``, ``status``).
    """
    rows = []
    for oc in study.ocp:
        label, res = oc.joint
        ok = res is not None and res.success
        fd = res.params["final_drive"] if ok else math.nan
        mr = res.params["motor_ratio"] if ok else math.nan
        lap = res.lap_time if ok else math.nan
        vtop, limit = math.nan, ""
        if ok:
            lim = gearing_limits(study.vehicle, fd, mr)
            vtop, limit = lim["v_top"], lim["limit"]
        t = oc.track
        rows.append((t.name, oc.mode, t.length, t.closed, "ocp", oc.grid[0], oc.grid[1],
                     oc.grid[2], fd, mr, lap, "ipopt joint (free ratios, track width)",
                     len(oc.runs), _at_bound(fd, mr, study.final_drives,
                                             study.motor_ratios, 1e-5) if ok else "",
                     _runs_note(oc), res.top_speed if ok else math.nan,
                     t.length / lap if ok else math.nan, vtop, limit, ok,
                     res.status if res is not None else "not run", label, oc.ds,
                     oc.n_points, _it(res), _solve_s(res), len(oc.runs),
                     oc.qss_mesh.get("grid", math.nan)))
    return rows


def optimum_rows(study: Study) -> list[tuple[Any, ...]]:
    """Rows of ``optimum.csv``: one per circuit and start mode (QSS), then the OCP's."""
    rows = []
    for c in study.cases:
        o = c.optimum
        top = mean = vtop = math.nan
        limit = ""
        if o.success:
            res = qss.solve(geared(study.vehicle, o.final_drive, o.motor_ratio), c.track,
                            start=c.mode)
            top, mean = res.top_speed, c.track.length / o.lap_time
            lim = gearing_limits(study.vehicle, o.final_drive, o.motor_ratio)
            vtop, limit = lim["v_top"], lim["limit"]
        rows.append((c.track.name, c.mode, c.track.length, c.track.closed, "qss",
                     o.grid_final_drive, o.grid_motor_ratio, o.grid_lap_time, o.final_drive,
                     o.motor_ratio, o.lap_time, o.method, o.evaluations, o.at_bound, o.note,
                     top, mean, vtop, limit, o.success, "ok" if o.success else "infeasible",
                     "", math.nan, "", "", math.nan, "", math.nan))
    return rows + ocp_rows(study)


RACING_COLUMNS = (
    "circuit", "mode", "ocp_ds_m", "ocp_points", "final_drive", "motor_ratio",
    "qss_lap_time_s", "qss_same_mesh_lap_time_s", "zero_width_success", "zero_width_status",
    "zero_width_lap_time_s", "zero_width_iterations", "zero_width_solve_time_s",
    "width_success", "width_status", "width_lap_time_s", "width_iterations",
    "width_solve_time_s", "width_from", "gain_s", "gain_pct",
    "zero_width_vs_qss_same_mesh_pct")


def racing_rows(study: Study) -> list[tuple[Any, ...]]:
    """Rows of ``racing_line.csv``: the OCP at the QSS optimum's ratios, width and none.

    ``gain_s`` / ``gain_pct``: (zero width - width) and that over the zero-width lap,
    on the same mesh; empty unless both converged. The width lap is
    :attr:`OCPCase.width_best` (``width_from`` says which solve).
    """
    rows = []
    for oc in study.ocp:
        z = oc.zero
        src, wd = oc.width_best
        zl = z.lap_time if z is not None and z.success else math.nan
        wl = wd.lap_time if wd is not None and wd.success else math.nan
        qm = oc.qss_mesh.get("refined", math.nan)
        g, gp = oc.gain
        rows.append((oc.track.name, oc.mode, oc.ds, oc.n_points, oc.refined[0], oc.refined[1],
                     oc.refined[2], qm, bool(z is not None and z.success),
                     z.status if z is not None else "not run", zl, _it(z), _solve_s(z),
                     bool(wd is not None and wd.success),
                     wd.status if wd is not None else "not run", wl, _it(wd), _solve_s(wd),
                     src, g, gp, 100.0 * (zl - qm) / qm))
    return rows


TRAJECTORY_COLUMNS = ("s_m", "t_s", "x_m", "y_m", "n_m", "xi_rad", "v_mps")


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "_.-" else "_" for c in name)


def racing_line_files(oc: OCPCase) -> tuple[str, str]:
    """File names of a circuit's racing-line figure and trajectory CSV."""
    return (RACING_LINE_FIGURE.format(circuit=_safe(oc.track.name)),
            RACING_LINE_TRAJECTORY.format(circuit=_safe(oc.track.name)))


def trajectory_rows(res: hybridlap.LapResult) -> list[tuple[Any, ...]]:
    """Rows of ``racing_line_<circuit>.csv``: the joint optimum's lap along ``s``."""
    ch = res.channels
    return [tuple(float(ch[k][i]) for k in ("s", "t", "x", "y", "n", "xi", "v"))
            for i in range(ch["s"].size)]


def _gain(other: Optimum, hybrid: Optimum) -> tuple[float, float]:
    """Time the hybrid gains over ``other`` (s, and % of ``other``'s lap)."""
    d = other.lap_time - hybrid.lap_time
    return d, 100.0 * d / other.lap_time


GAIN_COLUMNS = (
    "circuit", "mode", "mass_kg", "hybrid_final_drive", "hybrid_motor_ratio",
    "hybrid_lap_time_s", "engine_only_final_drive", "engine_only_lap_time_s",
    "engine_only_at_bound", "motor_only_final_drive", "motor_only_motor_ratio",
    "motor_only_overall_ratio", "motor_only_lap_time_s", "motor_only_at_bound",
    "gain_vs_engine_only_s", "gain_vs_engine_only_pct", "gain_vs_motor_only_s",
    "gain_vs_motor_only_pct", "hybrid_extended_final_drive", "hybrid_extended_motor_ratio",
    "hybrid_extended_lap_time_s", "extended_gain_vs_engine_only_s",
    "extended_gain_vs_engine_only_pct", "extended_gain_vs_motor_only_s",
    "extended_gain_vs_motor_only_pct")


def gain_rows(study: Study) -> list[tuple[Any, ...]]:
    """Rows of ``hybrid_gain.csv``: the hybrid against its single-source versions.

    The engine-only and motor-only cars have the hybrid's mass; each is at its own
    optimum final drive. The ``extended`` columns use the hybrid's optimum below the
    swept ranges (:func:`extended_search`), where there is one.
    """
    rows = []
    for c in study.cases:
        if not c.single:
            continue
        h = c.optimum
        e = c.single["engine_only"][2]
        m = c.single["motor_only"][2] if "motor_only" in c.single else Optimum(False)
        x = c.extended if c.extended is not None else Optimum(False)
        ge, gm = _gain(e, h), _gain(m, h)
        xe, xm = _gain(e, x), _gain(m, x)
        rows.append((c.track.name, c.mode, study.vehicle.mass, h.final_drive, h.motor_ratio,
                     h.lap_time, e.final_drive, e.lap_time, e.at_bound, m.final_drive,
                     m.motor_ratio, m.final_drive * m.motor_ratio, m.lap_time, m.at_bound,
                     ge[0], ge[1], gm[0], gm[1], x.final_drive, x.motor_ratio, x.lap_time,
                     xe[0], xe[1], xm[0], xm[1]))
    return rows


# ---------------------------------------------------------------------------------
# figures
# ---------------------------------------------------------------------------------
def _plots() -> Any:
    from . import _plotting

    return _plotting


def _lap_label(res: hybridlap.LapResult) -> str:
    return f"{res.lap_time:.2f} s" if res.success else "fails"


def fig_speed_traces(path: Path, veh: Vehicle, track: Track, pairs: Sequence[tuple[float,
                     float]], label: Callable[[float, float], str], title: str) -> list[
                         hybridlap.LapResult]:
    """Speed vs distance, paper start mode, for each (final drive, motor reduction).

    A second panel draws the full-throttle acceleration on a straight against speed,
    ``(min(F_drive, mu_x Fz) - R) / m``, with the tyre limit: the slope of each trace.
    """
    pl = _plots()
    out = []
    with pl.figure(path, 1, 2, figsize=(12, 4.6),
                   gridspec_kw={"width_ratios": [1.6, 1]}) as (fig, (ax, ax2)):
        for fd, mr in pairs:
            res = qss.solve(geared(veh, fd, mr), track, start="paper")
            out.append(res)
            if res.success:
                line, = ax.plot(res.s, res.v, lw=1.3,
                                label=f"{label(fd, mr)}: {_lap_label(res)}")
            else:
                line, = ax.plot([], [], label=f"{label(fd, mr)}: {res.status}")
            vtop = qss.qss_top_speed(veh, fd, mr)
            v = np.linspace(0.0, vtop, 300)
            a = (np.minimum(ph.drive_force_max(v, fd, mr, veh),
                            veh.tyre.mu_x * ph.normal_load(v, veh))
                 - ph.resistance(v, veh)) / veh.mass
            ax2.plot(v, a, color=line.get_color(), lw=1.6, label=label(fd, mr))
        vmax = max([r.top_speed for r in out if r.success] + [1.0])
        vv = np.linspace(0.0, vmax, 100)
        ax2.plot(vv, (veh.tyre.mu_x * ph.normal_load(vv, veh) - ph.resistance(vv, veh))
                 / veh.mass, "k:", lw=1.0, label=r"tyre limit $\mu_x g - R/m$")
        pl.style_axes(ax, "distance s (m)", "speed v (m/s)", title)
        pl.style_axes(ax2, "speed v (m/s)", "full-throttle acceleration (m/s^2)",
                      "acceleration on a straight")
    return out


def _fd_curve(veh: Vehicle, track: Track, fds: np.ndarray, mr: float, mode: str) -> np.ndarray:
    return qss.sweep(veh, track, fds, [mr], start=mode)[:, 0]


def fig_lap_time_vs(path: Path, study: Study, axis: str
                    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Figure 16 (``axis="fd"``) or 17 (``"mr"``): lap time against one ratio.

    The hybrid is drawn at the other ratio of its paper-start optimum, in both start
    modes; Figure 16 adds the engine-only car (same mass), Figure 17 the paper's final
    drive 12.

    Returns
    -------
    x : ndarray
        The ratio axis (-).
    curves : dict
        ``"<mode>@<other ratio>"`` (hybrid) or ``"engine_only:<mode>"`` -> lap times (s)
        along ``x``.
    """
    pl = _plots()
    veh, track = study.vehicle, study.main
    opt = study.case(track, "paper").optimum
    modes = modes_for(track)
    curves: dict[str, np.ndarray] = {}
    lines: list[tuple[str, str, Vehicle, str, float, str]] = []  # key, label, car, mode..
    if axis == "fd":
        ax_vals = study.final_drives
        lo, hi = float(ax_vals[0]), float(ax_vals[-1])
        x = np.unique(np.concatenate([np.linspace(lo, hi, 4 * ax_vals.size), ax_vals,
                                      np.linspace(lo, min(hi, 4.0 * lo), 41),
                                      [opt.final_drive]]))
        for m in modes:
            lines.append((f"{m}@{opt.motor_ratio:.4g}",
                          f"hybrid, {m} start, motor reduction {opt.motor_ratio:.3g}", veh, m,
                          opt.motor_ratio, "-" if m == "paper" else "--"))
        if "engine_only" in study.cars:
            for m in modes:
                lines.append((f"engine_only:{m}", f"engine only (same mass), {m} start",
                              study.cars["engine_only"], m, SINGLE_MOTOR_RATIO,
                              ":" if m == "paper" else "-."))
        xlabel = "final drive ratio (-)"
    else:
        ax_vals = study.motor_ratios
        lo, hi = float(ax_vals[0]), float(ax_vals[-1])
        x = np.unique(np.concatenate([np.linspace(lo, hi, 4 * max(ax_vals.size, 2)), ax_vals,
                                      [opt.motor_ratio]]))
        for m, other in [(m, opt.final_drive) for m in modes] + [("paper", PAPER_OPTIMUM[0])]:
            lines.append((f"{m}@{other:.4g}", f"hybrid, {m} start, final drive {other:.3g}",
                          veh, m, other, "-" if m == "paper" else "--"))
        xlabel = "motor reduction ratio (-)"
    with pl.figure(path, 1, 2, figsize=(11.5, 4.6)) as (fig, axes):
        for key, lab, car, mode, other, style in lines:
            if axis == "fd":
                t = qss.sweep(car, track, x, [other], start=mode)[:, 0]
            else:
                t = qss.sweep(car, track, [other], x, start=mode)[0, :]
            curves[key] = t
            for ax in axes:
                ax.plot(x, t, style, lw=1.3, label=lab)
        xo = opt.final_drive if axis == "fd" else opt.motor_ratio
        px = PAPER_OPTIMUM[0] if axis == "fd" else PAPER_OPTIMUM[1]
        for ax in axes:
            ax.plot(xo, opt.lap_time, "k*", ms=10,
                    label=f"hybrid's refined optimum, paper start ({opt.lap_time:.2f} s)")
            ax.axvline(px, color="grey", lw=0.8, ls=":", label=f"paper's optimum ({px:g})")
        if len(x) > 1:
            axes[0].set_yscale("log")
        pl.style_axes(axes[0], xlabel, "lap time (s)",
                      f"{track.name}: whole range (log scale)")
        # zoom: where some curve is within 50 % of the best lap
        stack = np.vstack(list(curves.values()))
        if np.any(np.isfinite(stack)):
            tmin = float(np.nanmin(stack))
            near = np.any(stack <= 1.5 * tmin, axis=0)
            xs = x[near]
            pad = 0.05 * max(float(xs.max() - xs.min()), 0.1)
            axes[1].set_xlim(float(xs.min()) - pad, float(xs.max()) + pad)
            axes[1].set_ylim(tmin * 0.98, tmin * 1.5)
        pl.style_axes(axes[1], xlabel, "lap time (s)", "zoom on the optimum")
        for ax in axes:
            ax.legend(fontsize=7)
        fig.suptitle("Figure 16: lap time vs final drive" if axis == "fd"
                     else "Figure 17: lap time vs motor reduction", fontsize=11)
    return x, curves


def fig_map(path: Path, study: Study) -> None:
    """Lap-time maps over (final drive, motor reduction) on the main circuit, each mode."""
    from matplotlib.colors import LogNorm

    pl = _plots()
    track = study.main
    modes = modes_for(track)
    with pl.figure(path, 1, len(modes), figsize=(6.2 * len(modes), 4.8)) as (fig, axes):
        axes = np.atleast_1d(axes)
        for ax, mode in zip(axes, modes, strict=True):
            c = study.case(track, mode)
            g = c.grid
            fds, mrs = study.final_drives, study.motor_ratios[:g.shape[1]]
            if fds.size > 1 and mrs.size > 1 and np.any(np.isfinite(g)):
                vmin, vmax = np.nanmin(g), np.nanmax(g)
                im = ax.pcolormesh(fds, mrs, g.T, shading="nearest", cmap="viridis_r",
                                   norm=LogNorm(vmin=vmin, vmax=max(vmax, vmin * 1.001)))
                fig.colorbar(im, ax=ax, label="lap time (s)")
                levels = vmin * np.array([1.02, 1.05, 1.1, 1.25, 1.5, 2, 3, 5, 10])
                levels = levels[levels < vmax]
                if levels.size:
                    cs = ax.contour(fds, mrs, g.T, levels=levels, colors="w",
                                    linewidths=0.6)
                    ax.clabel(cs, fmt=lambda v: f"{v:.0f} s" if v >= 100 else f"{v:.1f} s",
                              fontsize=6)
            else:
                ax.text(0.5, 0.5, "map needs two free ratios", transform=ax.transAxes,
                        ha="center")
            o = c.optimum
            if o.success:
                ax.plot(o.grid_final_drive, o.grid_motor_ratio, "wx", ms=9, mew=2,
                        label=f"best grid point ({o.grid_lap_time:.2f} s)")
                ax.plot(o.final_drive, o.motor_ratio, "r*", ms=13,
                        label=f"refined FD {o.final_drive:.3f}, MR {o.motor_ratio:.3f} "
                              f"({o.lap_time:.2f} s)")
            ax.plot(*PAPER_OPTIMUM, "o", mfc="none", mec="orange", ms=11, mew=2,
                    label="paper's optimum (FD 12, MR 2)")
            pl.style_axes(ax, "final drive ratio (-)", "motor reduction ratio (-)",
                          f"{track.name}, {mode} start")
            ax.legend(fontsize=7, loc="upper right")


def fig_circuits(path: Path, study: Study) -> None:
    """Lap time (best motor reduction) vs final drive on every circuit, normalised.

    Flying (standing) laps; on the extended grid where the circuit has one, so that the
    optimum is inside the plotted range.
    """
    pl = _plots()
    with pl.figure(path, 1, 2, figsize=(11.5, 4.6)) as (fig, axes):
        for track in study.tracks:
            c = study.case(track, modes_for(track)[1])
            if c.extended is not None and c.extended_grid is not None and \
                    c.extended_axes is not None:
                o, fd_ax, grid = c.extended, c.extended_axes[0], c.extended_grid
            else:
                o, fd_ax, grid = c.optimum, study.final_drives, c.grid
            if not o.success:
                continue
            best = np.nanmin(np.where(np.isfinite(grid), grid, np.inf), axis=1)
            best = np.where(np.isfinite(best), best, np.nan)
            line, = axes[0].plot(fd_ax, best / o.lap_time, "-o", ms=3,
                                 label=f"{track.name} ({c.mode}): FD {o.final_drive:.2f}, "
                                       f"MR {o.motor_ratio:.2f}")
            axes[0].axvline(o.final_drive, color=line.get_color(), lw=0.8, ls=":")
            res = qss.solve(geared(study.vehicle, o.final_drive, o.motor_ratio), track,
                            start=c.mode)
            if res.success:
                axes[1].plot(res.s / track.length, res.v, lw=1.0, color=line.get_color(),
                             label=f"{track.name}: {o.lap_time:.2f} s")
        fd0 = float(study.final_drives[0])
        axes[0].axvspan(axes[0].get_xlim()[0] if study.final_drives.size else fd0, fd0,
                        color="grey", alpha=0.12, label="below the swept range")
        axes[0].set_xscale("log")
        axes[0].set_yscale("log")
        axes[0].set_ylim(0.98, 4.0)
        pl.style_axes(axes[0], "final drive ratio (-)",
                      "lap time / circuit's best (-), best motor reduction",
                      "the optimum moves between circuits")
        pl.style_axes(axes[1], "distance / lap length (-)", "speed v (m/s)",
                      "speed at each circuit's best gearing")


def fig_traction(path: Path, veh: Vehicle, gearings: Sequence[tuple[float, float, str]]
                 ) -> None:
    """Wheel force vs speed: each gear, the motor, the total and the tyre limit."""
    pl = _plots()
    with pl.figure(path, 1, len(gearings), figsize=(6.0 * len(gearings), 4.6)) as (fig, axes):
        axes = np.atleast_1d(axes)
        for ax, (fd, mr, what) in zip(axes, gearings, strict=True):
            lim = gearing_limits(veh, fd, mr)
            vmax = 1.15 * max([x for x in (lim["v_rev6"], lim["v_motor_cap"], lim["v_top"])
                               if math.isfinite(x)] + [1.0])
            v = np.linspace(0.0, vmax, 800)
            if veh.engine is not None and veh.gearbox is not None:
                gb, r, eta = veh.gearbox, veh.tyre.radius, veh.driveline.efficiency
                for g, ratio in enumerate(gb.ratios, start=1):
                    w = v / r * gb.primary * ratio * fd
                    f = ph.engine_torque(w, veh) * gb.primary * ratio * fd * eta / r
                    ok = w <= veh.engine.rev_limit
                    ax.plot(v[ok], f[ok], lw=0.9, alpha=0.8, label=f"engine gear {g}")
            if veh.motor is not None:
                fm = ph.motor_force_max(v, fd, mr, veh)
                ok = v <= lim["v_motor_cap"]
                ax.plot(v[ok], fm[ok], "k--", lw=1.3, label="motor")
                if math.isfinite(lim["v_motor_cap"]) and lim["v_motor_cap"] < vmax:
                    ax.axvline(lim["v_motor_cap"], color="k", lw=0.8, ls=":",
                               label=f"motor {veh.motor.max_speed * 30 / math.pi:.0f} rpm "
                                     f"limit {lim['v_motor_cap']:.2f} m/s")
            tot = ph.drive_force_max(v, fd, mr, veh)
            if veh.motor is not None:
                tot = np.where(v <= lim["v_motor_cap"], tot, np.nan)
            ax.plot(v, tot, "r-", lw=2.0, label="total (shift at the rev limit)")
            ax.plot(v, veh.tyre.mu_x * ph.normal_load(v, veh), "b-", lw=2.0,
                    label=r"tyre limit $\mu_x F_z$")
            ax.plot(v, ph.resistance(v, veh), color="grey", lw=1.0,
                    label="drag + rolling resistance")
            ax.set_xlim(0, vmax)
            pl.style_axes(ax, "speed v (m/s)", "force at the wheels (N)",
                          f"{what}: FD {fd:.3g}, MR {mr:.3g}, top speed {lim['v_top']:.2f} m/s")
            ax.legend(fontsize=6.5, loc="upper right")


def fig_ggv(path: Path, veh: Vehicle, title: str) -> None:
    """Plot the GGV envelope (the paper's Figure 10) at one gearing."""
    import matplotlib

    pl = _plots()
    env = qss.ggv(veh, n_ay=81)
    v = env["v"]
    cmap = matplotlib.colormaps["plasma"]
    with pl.figure(path, 1, 2, figsize=(11, 4.6)) as (fig, axes):
        for k in range(v.size):
            col = cmap(k / max(v.size - 1, 1))
            ay = env["ay"][k]
            axes[0].plot(np.concatenate([ay, ay[::-1]]),
                         np.concatenate([env["ax_drive"][k], env["ax_brake"][k][::-1]]),
                         color=col, lw=1.0, label=f"{v[k]:.1f} m/s" if k % 2 == 0 else None)
        axes[0].set_aspect("equal", adjustable="datalim")
        pl.style_axes(axes[0], "lateral acceleration a_y (m/s^2)",
                      "longitudinal acceleration a_x (m/s^2)", "g-g diagram at each speed")
        axes[0].legend(fontsize=6.5, loc="center", ncol=2)
        vv = np.linspace(0, v[-1], 200)
        env2 = qss.ggv(veh, speeds=vv, n_ay=3)
        axes[1].plot(vv, env2["ax_drive"][:, 1], "r-", label="max acceleration (a_y = 0)")
        axes[1].plot(vv, env2["ax_brake"][:, 1], "b-", label="max deceleration (a_y = 0)")
        axes[1].plot(vv, env2["ay"][:, 2], "g-", label="max lateral acceleration")
        pl.style_axes(axes[1], "speed v (m/s)", "acceleration (m/s^2)", "envelope vs speed")
        fig.suptitle(f"GGV envelope: {title}", fontsize=11)


def fig_torque(path: Path, veh: Vehicle) -> None:
    """Engine and motor full-load torque and power (the paper's Figures 6 and 8)."""
    pl = _plots()
    rpm = 30.0 / math.pi
    with pl.figure(path, 1, 2, figsize=(11, 4.3)) as (fig, axes):
        if veh.engine is not None:
            e = veh.engine
            w = np.linspace(e.speed[0], e.rev_limit, 300)
            t = np.interp(w, e.speed, e.torque)
            ax = axes[0]
            ax.plot(w * rpm, t, "r-", label="torque")
            ax.plot(np.asarray(e.speed) * rpm, e.torque, "ro", ms=4, label="table points")
            ax.axvline(e.idle_speed * rpm, color="grey", ls=":", lw=0.8,
                       label=f"launch floor {e.idle_speed * rpm:.0f} rpm")
            ax2 = ax.twinx()
            ax2.plot(w * rpm, t * w / 1e3, "b--", label="power")
            ax2.set_ylabel("power (kW)")
            pl.style_axes(ax, "engine speed (rpm)", "torque (N*m)",
                          "engine full load (Figure 6)")
            ax.legend(fontsize=7, loc="lower left")
            ax2.legend(fontsize=7, loc="lower right")
        else:
            axes[0].text(0.5, 0.5, "no engine", ha="center", transform=axes[0].transAxes)
        if veh.motor is not None:
            mo = veh.motor
            top = mo.speed_limit if math.isfinite(mo.speed_limit) else mo.no_load_speed
            w = np.linspace(0.0, max(top, mo.no_load_speed) * 1.02, 400)
            ax = axes[1]
            ax2 = ax.twinx()
            for volt, ls in ((mo.voltage, "-"), (mo.rated_voltage, ":")):
                m2 = dataclasses.replace(mo, voltage=volt)
                t = ph.motor_torque_max(w, m2)
                ax.plot(w * rpm, t, "r" + ls, label=f"torque at {volt:g} V")
                ax2.plot(w * rpm, t * w / 1e3, "b" + ls, label=f"power at {volt:g} V")
            if math.isfinite(mo.speed_limit):
                ax.axvline(mo.speed_limit * rpm, color="k", ls="--", lw=0.8,
                           label=f"mechanical limit {mo.speed_limit * rpm:.0f} rpm")
            ax2.set_ylabel("power (kW)")
            pl.style_axes(ax, "motor speed (rpm)", "torque (N*m)",
                          "motor full load (Figure 8)")
            ax.legend(fontsize=7, loc="lower left")
            ax2.legend(fontsize=7, loc="center right")
        else:
            axes[1].text(0.5, 0.5, "no motor", ha="center", transform=axes[1].transAxes)


def fig_racing_line(path: Path, veh: Vehicle, oc: OCPCase) -> None:
    """Draw the racing line of the joint OCP optimum on one circuit.

    Left: the track edges (the centreline plus ``w_left`` and minus ``w_right`` along its
    normal) and the racing line coloured by speed, equal aspect. Right: speed against
    distance for the OCP with the width, the OCP at zero width and QSS (at the QSS
    optimum's ratios), and the lateral offset ``n`` within the usable width (the track
    edges minus half the car's width).
    """
    from hybridlap.ocp.plots import track_edges
    from matplotlib.collections import LineCollection
    from matplotlib.colors import Normalize

    pl = _plots()
    track, res = oc.track, oc.line
    fd_q, mr_q = oc.refined[0], oc.refined[1]

    def closed(a: np.ndarray) -> np.ndarray:
        return np.append(a, a[0]) if track.closed else a

    with pl.figure(path, 2, 2, figsize=(13.0, 6.6),
                   gridspec_kw={"width_ratios": [1.2, 1]}) as (fig, axes):
        gs = axes[0, 0].get_gridspec()
        for a in axes[:, 0]:
            a.remove()
        ax = fig.add_subplot(gs[:, 0])
        ax_v, ax_n = axes[0, 1], axes[1, 1]
        xl, yl, xr, yr = track_edges(track)
        ax.plot(closed(xl), closed(yl), color="0.2", lw=0.9, label="track edges")
        ax.plot(closed(xr), closed(yr), color="0.2", lw=0.9)
        ax.plot(closed(track.x), closed(track.y), color="0.6", lw=0.6, ls="--",
                label="centreline")
        if res is not None:
            ch = res.channels
            x, y, v = (closed(np.asarray(ch[k], float)) for k in ("x", "y", "v"))
            seg = np.stack([np.column_stack([x[:-1], y[:-1]]),
                            np.column_stack([x[1:], y[1:]])], axis=1)
            lc = LineCollection(seg, cmap="plasma", lw=2.4,
                                norm=Normalize(float(v.min()), float(v.max())))
            lc.set_array(0.5 * (v[:-1] + v[1:]))
            ax.add_collection(lc)
            fig.colorbar(lc, ax=ax, label="speed v (m/s)", shrink=0.85)
            title = (f"{track.name}: racing line, FD {res.params['final_drive']:.3g}, "
                     f"MR {res.params['motor_ratio']:.3g}, lap {res.lap_time:.3f} s")
        else:
            status = oc.joint[1].status if oc.joint[1] is not None else "not run"
            ax.text(0.5, 0.5, f"OCP failed: {status}", transform=ax.transAxes,
                    ha="center", color="r")
            title = f"{track.name}: OCP failed"
        ax.set_aspect("equal", adjustable="datalim")
        pl.style_axes(ax, "x (m)", "y (m)", title)
        # speed traces
        q = qss.solve(geared(veh, fd_q, mr_q), track, start=oc.mode)
        traces = [(res, f"OCP with width (joint optimum): {_lap_or_status(res)}", "C3",
                   "-"),
                  (oc.zero, f"OCP at zero width, FD {fd_q:.3g}, MR {mr_q:.3g}: "
                            f"{_lap_or_status(oc.zero)}", "C0", "-"),
                  (q, f"QSS on the centreline, same ratios: {_lap_or_status(q)}", "k", ":")]
        for r, lab, col, ls in traces:
            if r is not None and r.success:
                ax_v.plot(r.channels["s"], r.channels["v"], color=col, ls=ls, lw=1.2,
                          label=lab)
        pl.style_axes(ax_v, "distance s (m)", "speed v (m/s)",
                      f"speed; racing-line gain {_f(oc.gain[1], '.1f')} % at the QSS "
                      f"optimum's ratios")
        # lateral offset within the usable width
        mesh = track.resample(oc.ds)
        half = 0.5 * veh.width
        ax_n.fill_between(mesh.s, -(mesh.w_right - half), mesh.w_left - half,
                          color="0.85", label="usable width (edges - half the car)")
        if res is not None:
            ax_n.plot(res.channels["s"], res.channels["n"], "C3", lw=1.2,
                      label="racing line n (positive left)")
        ax_n.axhline(0.0, color="0.5", lw=0.6, ls="--")
        pl.style_axes(ax_n, "distance s (m)", "lateral offset n (m)",
                      f"offset from the centreline (OCP mesh {oc.ds:g} m, "
                      f"{oc.n_points} points)")


# ---------------------------------------------------------------------------------
# findings and report
# ---------------------------------------------------------------------------------
def findings(study: Study, traces14: Sequence[hybridlap.LapResult],
             traces15: Sequence[hybridlap.LapResult],
             curve16: tuple[np.ndarray, dict[str, np.ndarray]]) -> dict[str, Any]:
    """Check each of the paper's qualitative findings with numbers (main circuit).

    Parameters
    ----------
    study : Study
        The computed study.
    traces14, traces15 : sequence of LapResult
        The laps of Figures 14 (final drive 1, 12, 30 at motor reduction 2) and 15
        (motor reduction 2, 5, 15 at the optimum final drive), paper start.
    curve16 : (ndarray, dict)
        Figure 16's final-drive axis (-) and lap-time curves (s).

    Returns
    -------
    dict
        Plain numbers and flags, read by :func:`report_md`.
    """
    veh, main = study.vehicle, study.main
    racing = modes_for(main)[1]
    cp = study.case(main, "paper")
    o = cp.optimum
    fd_star = o.final_drive if o.success else veh.driveline.final_drive
    mr_p = PAPER_OPTIMUM[1]
    f: dict[str, Any] = {"racing": racing, "fd_star": fd_star, "mr_paper": mr_p}

    # top speed and traction per gearing, and the lap times the paper's gearing gives
    fds = sorted({1.0, float(veh.driveline.final_drive), round(fd_star, 6), 12.0, 30.0})
    f["gearings"] = [dict(fd=fd, mr=mr_p, **gearing_limits(veh, fd, mr_p),
                          t_paper=lap_time(veh, main, fd, mr_p, "paper"),
                          t_racing=lap_time(veh, main, fd, mr_p, racing)) for fd in fds]
    # the tyre radius that would let the paper's optimum reach our optimum's top speed
    v_need = max((r.top_speed for r in traces15 if r.success), default=math.nan)
    f["v_need"] = v_need
    ro = study.case(main, racing).optimum
    f["v_top_racing"] = qss.solve(geared(veh, ro.final_drive, ro.motor_ratio), main,
                                  start=racing).top_speed if ro.success else math.nan
    if veh.engine is not None and veh.gearbox is not None:
        f["r_need_engine"] = (v_need * veh.gearbox.primary * veh.gearbox.ratios[-1]
                              * PAPER_OPTIMUM[0] / veh.engine.rev_limit)
    if veh.motor is not None and math.isfinite(veh.motor.speed_limit):
        f["r_need_motor"] = v_need * PAPER_OPTIMUM[0] * PAPER_OPTIMUM[1] \
            / veh.motor.speed_limit

    # interior optimum in final drive: Figure 16's curves
    x16, curves = curve16
    f["interior"] = {}
    for key, t in curves.items():
        if np.any(np.isfinite(t)):
            k = int(np.nanargmin(t))
            f["interior"][key] = {"fd": float(x16[k]), "t": float(t[k]),
                                  "interior": 0 < k < x16.size - 1,
                                  "t_first": float(t[0]), "t_last": float(t[-1])}
    f["single_opt"] = {name: {m: study.case(main, m).single[name][2]
                              for m in modes_for(main) if name in study.case(main, m).single}
                       for name in ("engine_only", "motor_only")}

    # launch slopes at final drive 1, 12, 30 (paper start)
    f["launch"] = []
    for fd, res in zip(PAPER_FINAL_DRIVES, traces14, strict=True):
        row = dict(fd=fd, **launch(veh, fd, mr_p, "paper"))
        row.update(trace_stats(veh, res) if res.success else {})
        row["lap_time"] = res.lap_time
        f["launch"].append(row)
    l12, l30 = f["launch"][1], f["launch"][2]
    f["same_slope"] = bool(math.isclose(l12["a0"], l30["a0"], rel_tol=0.01)
                           and l12["tyre_share"] > 0.99 and l30["tyre_share"] > 0.99)
    f["fd30"] = dict(f["launch"][2], **gearing_limits(veh, PAPER_FINAL_DRIVES[2], mr_p))

    # motor reduction 2, 5, 15 at the optimum final drive
    f["motor"] = []
    for mr, res in zip(PAPER_MOTOR_RATIOS, traces15, strict=True):
        v_low = 0.0  # at low speed, where the motor's torque is highest
        row = dict(mr=mr, lap_time=res.lap_time, **gearing_limits(veh, fd_star, mr),
                   share=motor_launch_share(veh, fd_star, mr, v_low),
                   f_motor=float(ph.motor_force_max(np.array(v_low), fd_star, mr, veh)),
                   f_room=veh.tyre.mu_x * float(ph.normal_load(v_low, veh))
                   - float(ph.engine_force_max(np.array(v_low), fd_star, veh)))
        row.update(trace_stats(veh, res) if res.success else {})
        f["motor"].append(row)

    # the optimum per circuit (racing mode, and the extended search)
    f["circuits"] = []
    for track in study.tracks:
        for mode in modes_for(track):
            c = study.case(track, mode)
            best = c.extended if c.extended is not None else c.optimum
            f["circuits"].append({"name": track.name, "mode": mode, "length": track.length,
                                  "opt": c.optimum, "ext": c.extended, "best": best,
                                  "mean_speed": track.length / best.lap_time
                                  if best.success else math.nan})
    racing_fd = [r["best"].final_drive for r in f["circuits"]
                 if r["mode"] != "paper" and r["best"].success]
    racing_prod = [r["best"].final_drive * r["best"].motor_ratio for r in f["circuits"]
                   if r["mode"] != "paper" and r["best"].success]
    f["fd_span"] = (min(racing_fd), max(racing_fd)) if racing_fd else (math.nan, math.nan)
    f["prod_span"] = (min(racing_prod), max(racing_prod)) if racing_prod else (
        math.nan, math.nan)
    f["moves"] = bool(racing_fd) and f["fd_span"][1] > 1.1 * f["fd_span"][0]
    # trend of the best final drive against the circuit's mean speed
    pts = sorted((r["mean_speed"], r["best"].final_drive) for r in f["circuits"]
                 if r["mode"] != "paper" and r["best"].success)
    steps = np.sign(np.diff([p[1] for p in pts])) if len(pts) > 1 else np.array([])
    f["trend"] = int(steps[0]) if steps.size and np.all(steps == steps[0]) else 0
    return f


def _f(x: Any, spec: str = ".3g") -> str:
    """Format a number for the report; ``n/a`` for NaN, ``none`` for infinity."""
    if x is None:
        return "n/a"
    if isinstance(x, bool | np.bool_):
        return "yes" if x else "no"
    x = float(x)
    if math.isnan(x):
        return "n/a"
    if math.isinf(x):
        return "none"
    return format(x, spec)


def _pct(x: Any) -> str:
    return "n/a" if x is None or not math.isfinite(float(x)) else f"{100 * float(x):.0f} %"


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def _gear(o: Optimum | None) -> str:
    if o is None or not o.success:
        return "n/a"
    edge = f" (edge: {o.at_bound})" if o.at_bound else ""
    return f"FD {o.final_drive:.3f}, MR {o.motor_ratio:.3f}: {o.lap_time:.3f} s{edge}"


def _summary(study: Study, f: dict[str, Any]) -> str:
    """Return the report's summary bullets (the README quotes them)."""
    main = study.main
    racing = f["racing"]
    cp, cr = study.case(main, "paper").optimum, study.case(main, racing)
    g12 = {round(r["fd"], 6): r for r in f["gearings"]}[12.0]
    lines = [
        f"- The paper finds FD 12, MR 2 best on its 800 m circuit. With the car's data "
        f"(tyre radius {study.vehicle.tyre.radius:g} m) FD 12, MR 2 tops out at "
        f"{g12['v_top']:.2f} m/s ({g12['limit']}) and needs {_f(g12['t_paper'], '.1f')} s "
        f"on `{main.name}`; our best in the paper's ranges is {_gear(cp)} (paper start).",
    ]
    if cr.extended is not None and cr.extended.success:
        lines.append(
            f"- The {racing} lap's optimum sits on the lower edge of the paper's ranges "
            f"({_gear(cr.optimum)}). Searching below them: {_gear(cr.extended)}, "
            f"{cr.optimum.lap_time - cr.extended.lap_time:.3f} s faster.")
    la12, la30 = f["launch"][1], f["launch"][2]
    motor = "" if study.vehicle.motor is None else (
        f"; at MR 15 the tyre takes only {_pct(f['motor'][2]['share'])} of the motor's "
        f"low-speed force, and the motor's speed limit caps the car at "
        f"{f['motor'][2]['v_top']:.1f} m/s")
    lines.append(
        f"- The paper's qualitative findings {'hold' if f['same_slope'] else 'partly hold'}:"
        f" FD 12 and FD 30 launch at {la12['a0']:.2f} / {la30['a0']:.2f} m/s^2 (tyre limit "
        f"mu_x g - R/m = {la12['a_tyre']:.2f}); FD 30 is held at its "
        f"{f['fd30']['v_top']:.2f} m/s limit{motor}.")
    if f["moves"]:
        lines.append(
            f"- The optimum moves between circuits: best FD {_f(f['fd_span'][0])} to "
            f"{_f(f['fd_span'][1])} in the flying/standing mode.")
    for oc in study.ocp[:1]:
        label, res = oc.joint
        if res is not None and res.success:
            g, gp = oc.gain
            lines.append(
                f"- With the track's width (OCP, racing line) the joint optimum on "
                f"`{oc.track.name}` is FD {res.params['final_drive']:.3f}, MR "
                f"{res.params['motor_ratio']:.3f}: {res.lap_time:.3f} s, "
                f"{100 * (oc.grid[2] - res.lap_time) / oc.grid[2]:.1f} % faster than the "
                f"QSS grid optimum ({oc.grid[2]:.3f} s on the centreline)"
                + (f"; the racing line alone is worth {gp:.1f} % ({g:.2f} s) at the QSS "
                   f"optimum's ratios." if math.isfinite(g) else "."))
        else:
            lines.append(f"- The joint OCP on `{oc.track.name}` did not converge "
                         f"({_lap_or_status(res)}).")
    gains = [r for r in gain_rows(study) if r[1] != "paper" and math.isfinite(r[15])]
    if gains:
        lo, hi = min(r[15] for r in gains), max(r[15] for r in gains)
        lines.append(
            f"- The hybrid (best gearing in the paper's ranges) is {lo:.1f} to {hi:.1f} % "
            f"faster than the same car without its motor (same mass, flying/standing laps).")
    return "\n".join(lines) + "\n"


def report_md(study: Study, f: dict[str, Any]) -> str:
    """Return ``report.md``: the paper's findings and ours, point by point."""
    veh, main = study.vehicle, study.main
    racing = f["racing"]
    cp, cr = study.case(main, "paper"), study.case(main, racing)
    mr_p, fd_star = f["mr_paper"], f["fd_star"]
    g = {round(r["fd"], 6): r for r in f["gearings"]}
    g12 = g[12.0]
    la1, la12, la30 = f["launch"]
    mo = f["motor"]
    fds, mrs = study.final_drives, study.motor_ratios
    mu_g = veh.tyre.mu_x * G
    out: list[str] = []
    w = out.append

    w(f"# Gear-ratio study: the paper's section 4 with QSS ({veh.name} car)\n")
    tm = study.timings
    total = time.perf_counter() - tm["start"] if "start" in tm else \
        tm.get("sweeps_s", math.nan) + tm.get("outputs_s", 0.0)
    w(f"Written by `python -m studies.gear_opt`{' --quick' if study.quick else ''} in "
      f"{total:.1f} s (QSS sweeps {tm.get('sweeps_s', math.nan):.1f} s, figures "
      f"{tm.get('outputs_s', math.nan):.1f} s"
      + (f"; the OCP, in parallel with both: {tm['ocp_s']:.1f} s" if "ocp_s" in tm else "")
      + "). "
      "Solvers: QSS (`qss.sweep` for the grids, `qss.solve` for the traces)"
      + ("; OCP (`ocp.solve`) for the joint optimum and the racing line" if study.ocp
         else "") + f". Main figure: `{MAIN_FIGURE}`.\n")
    w("## Summary\n")
    w(_summary(study, f))
    w("## Set-up\n")
    w(f"- Car `{veh.name}`: {veh.mass:g} kg, tyre radius {veh.tyre.radius:g} m, "
      f"mu_x {veh.tyre.mu_x:g} (traction limit mu_x g = {mu_g:.2f} m/s^2), "
      f"mu_y {veh.tyre.mu_y:g}.")
    w(f"- Grid: final drive {_f(fds[0])} to {_f(fds[-1])} ({fds.size} values) x motor "
      f"reduction {_f(mrs[0])} to {_f(mrs[-1])} ({mrs.size} values). The best grid point is "
      "refined by a dense grid over its neighbour cells and then Nelder-Mead (bounded), "
      "and kept only if no worse than every grid point.")
    w("- Start modes. **paper**: the paper's section 4.1, a single lap from s = 0 in 1st "
      "gear at 3,500 rpm (start speed "
      + (f"{ph.engine_tables(veh).u_launch:.2f}/FD m/s" if veh.engine else "0") +
      "), up-shift at 10,000 rpm, held at the 6th-gear rev limit. "
      "**flying**: a closed lap whose end speed equals its start speed; **standing**: "
      "from rest (the open acceleration run).")
    w(f"- Figures 14-17 (`{FIGURES['fig14']}` ... `{FIGURES['fig17']}`) use the paper "
      f"start on `{main.name}`, as the paper does; Figures 16 and 17 also draw the "
      f"{racing} lap (dashed). Figure 14 holds the motor reduction at the paper's 2, "
      f"Figure 15 the final drive at our paper-start optimum ({fd_star:.3g}). The map "
      f"`{FIGURES['map']}` shows both modes; `{FIGURES['circuits']}` compares circuits "
      "in the flying (standing) mode.\n")
    w(_table(["circuit", "length (m)", "closed", "modes"],
             [(t.name, f"{t.length:.1f}", _f(t.closed), ", ".join(modes_for(t)))
              for t in study.tracks]) + "\n")

    # ------------------------------------------------------------ point by point
    w("## The paper's findings and ours, point by point\n")
    ip_modes = [(m, f["interior"][f"{m}@{cp.optimum.motor_ratio:.4g}"])
                for m in modes_for(main) if f"{m}@{cp.optimum.motor_ratio:.4g}" in f["interior"]]
    eo = f["single_opt"].get("engine_only", {}).get("paper")
    rows = [
        (f"best gearing on `{main.name}` (the paper: its 800 m circuit)", "FD 12, MR 2",
         f"paper start: {_gear(cp.optimum)}; {racing}: {_gear(cr.optimum)}"
         + (f"; below the paper's ranges ({racing}): {_gear(cr.extended)}"
            if cr.extended else ""),
         "no: FD 12 cannot reach circuit speeds (see below)"),
        ("interior optimum in final drive", "yes (FD 12)",
         "; ".join(
             [f"hybrid at MR {cp.optimum.motor_ratio:.3g}, {m} start: best FD "
              f"{_f(ipm['fd'])} ({'interior' if ipm['interior'] else 'edge of the range'})"
              for m, ipm in ip_modes]
             + ([f"engine-only car: FD {eo.final_drive:.3f} "
                 f"({'interior' if not eo.at_bound else 'edge'})"] if eo else [])
             + ([f"hybrid below the ranges: FD {cr.extended.final_drive:.3f} (interior)"]
                if cr.extended is not None and not cr.extended.at_bound else [])),
         "yes" if ip_modes and all(ipm["interior"] for _, ipm in ip_modes) else
         "partly: the hybrid's is at or near FD " + _f(fds[0]) + " in the paper's ranges; "
         "the trade-off is real for the engine-only car and below the ranges"),
        ("FD 12 and 30 share the launch slope (traction-limited)", "yes",
         f"launch a: FD 12 {la12['a0']:.2f}, FD 30 {la30['a0']:.2f} m/s^2, both at the "
         f"tyre limit over {100 * min(la12['tyre_share'], la30['tyre_share']):.0f} % of "
         f"their speed range; FD 1 {la1['a0']:.2f} m/s^2 (tyre limit "
         f"{la12['a_tyre']:.2f})",
         "yes" if f["same_slope"] else "no"),
        ("FD 30 hits its speed limit", "yes",
         f"top speed {f['fd30']['v_top']:.2f} m/s ({f['fd30']['limit']}), held over "
         f"{100 * f['fd30'].get('at_top_speed', math.nan):.0f} % of the lap",
         "yes" if f["fd30"].get("at_top_speed", 0) > 0.5 else "partly"),
        ("high motor reduction wasted at the tyre limit", "yes (MR 15)",
         f"at FD {fd_star:.3g}: the tyre takes {_pct(mo[0]['share'])} / "
         f"{_pct(mo[1]['share'])} / {_pct(mo[2]['share'])} of the motor's low-speed "
         f"force at MR 2 / 5 / 15; top speed {mo[0]['v_top']:.1f} / {mo[1]['v_top']:.1f} / "
         f"{mo[2]['v_top']:.1f} m/s; lap {_f(mo[0]['lap_time'], '.2f')} / "
         f"{_f(mo[1]['lap_time'], '.2f')} / {_f(mo[2]['lap_time'], '.2f')} s",
         "yes, and worse: the motor's speed limit caps the car")
        if veh.motor is not None else
        ("high motor reduction wasted at the tyre limit", "yes (MR 15)", "no motor", "-"),
        ("the optimum moves between circuits", "(one circuit only)",
         f"flying/standing optimum FD {_f(f['fd_span'][0])} to {_f(f['fd_span'][1])}, "
         f"motor overall ratio MR x FD {_f(f['prod_span'][0])} to "
         f"{_f(f['prod_span'][1])}",
         "yes" if f["moves"] else "no"),
    ]
    w(_table(["finding", "paper", "ours", "agrees?"], rows) + "\n")

    # ------------------------------------------------------------ why FD 12 fails
    w("## Why the paper's optimum (FD 12, MR 2) is impossible with its own Table 3\n")
    if veh.engine is not None and veh.gearbox is not None and veh.motor is not None:
        gb, r = veh.gearbox, veh.tyre.radius
        w(f"With r = {r:g} m the speed at the 10,000 rpm rev limit in 6th gear is "
          f"v = omega r / (primary x gear6 x FD) = "
          f"{veh.engine.rev_limit * r / (gb.primary * gb.ratios[-1]):.1f} / FD m/s, and the "
          f"motor's {veh.motor.speed_limit * 30 / math.pi:.0f} rpm mechanical limit (no "
          f"clutch on the motor path) caps the car at "
          f"{veh.motor.speed_limit * r:.1f} / (MR x FD) m/s. At FD 12, MR 2 that is "
          f"{g12['v_rev6']:.2f} and {g12['v_motor_cap']:.2f} m/s: the car tops out at "
          f"{g12['v_top']:.2f} m/s ({g12['limit']}) and needs {_f(g12['t_paper'], '.1f')} s "
          f"for the lap (paper start). It is also traction-limited over its whole speed "
          f"range (the drive exceeds mu_x Fz up to {g12['v_traction']:.2f} m/s), so "
          f"nothing but its top speed matters.")
        if "r_need_engine" in f:
            w(f"For FD 12, MR 2 to reach the {f['v_need']:.1f} m/s our optimum reaches here, "
              f"the tyre radius would have to be {f['r_need_engine']:.2f} m (engine rev "
              f"limit) and {f['r_need_motor']:.2f} m (motor limit): no tyre radius of a "
              f"small race car fits, so the paper's optimum does not follow from its own "
              f"Table 3. We keep the model as printed and do not tune it.\n")
    w(_table(["FD", "MR", "v rev limit 6th (m/s)", "v motor limit (m/s)",
              "v top (m/s)", "set by", "traction-limited below (m/s)",
              "lap, paper start (s)", f"lap, {racing} (s)"],
             [(_f(r["fd"], ".4g"), _f(r["mr"], "g"), _f(r["v_rev6"], ".2f"),
               _f(r["v_motor_cap"], ".2f"), _f(r["v_top"], ".2f"), r["limit"],
               _f(r["v_traction"], ".2f") if r["v_traction"] > 0 else "never",
               _f(r["t_paper"], ".2f"),
               _f(r["t_racing"], ".2f")) for r in f["gearings"]]) + "\n")
    w("The paper's trade-off (a low FD gives little axle torque, a high FD a low top speed "
      "and wheelspin) is there, but at final drives of 1 to 3, not 12: the engine-only car "
      "has an interior optimum (table below), and the hybrid's optimum lies where the "
      "motor's speed limit, at MR x FD, still allows the circuit's top speed.\n")
    eo_r = f["single_opt"].get("engine_only", {}).get(racing)
    if eo_r is not None and eo_r.success and veh.motor is not None and cr.optimum.success \
            and "motor_ratio=min" in cr.optimum.at_bound:
        cap = ph.speed_cap(eo_r.final_drive, float(mrs[0]), veh)
        w(f"Why the hybrid's optimum sits on the edge of the paper's ranges ({racing} lap): "
          f"the engine alone is best at FD {eo_r.final_drive:.3g}, but there the smallest "
          f"motor reduction of the range, MR {_f(mrs[0])}, caps the car at {cap:.1f} m/s "
          f"(motor {veh.motor.speed_limit * 30 / math.pi:.0f} rpm), below the "
          f"{f['v_top_racing']:.1f} m/s the lap reaches. The hybrid trades engine gearing "
          f"for motor speed and sits at FD {cr.optimum.final_drive:.3g}, MR "
          f"{cr.optimum.motor_ratio:.3g}, the lowest motor overall ratio the ranges allow."
          + (f" Below the ranges, MR {cr.extended.motor_ratio:.3g} lets the engine keep "
             f"FD {cr.extended.final_drive:.3g}, and the lap drops to "
             f"{cr.extended.lap_time:.3f} s "
             f"({cr.optimum.lap_time - cr.extended.lap_time:.3f} s faster)."
             if cr.extended is not None and cr.extended.success else "") + "\n")

    # ------------------------------------------------------------ launch
    w("## Launch slope at FD 1, 12 and 30 (Figure 14)\n")
    w(f"The acceleration at the start speed v0 (1st gear, 3,500 rpm) is "
      f"(min(F_drive, mu_x Fz) - R) / m; the traction-limited value is mu_x g - R/m. "
      f"'Tyre-limited share' is the share of the speed range from v0 to the top speed over "
      f"which the full-load drive exceeds mu_x Fz. Motor reduction {mr_p:g}.\n")
    w(_table(["FD", "v0 (m/s)", "F_drive(v0) (N)", "mu_x Fz (N)", "a(v0) (m/s^2)",
              "tyre limit (m/s^2)", "traction-limited at v0", "tyre-limited share",
              "top speed on the lap (m/s)", "lap (s)"],
             [(_f(r["fd"], "g"), _f(r["v0"], ".3f"), _f(r["f_drive"], ".0f"),
               _f(r["f_tyre"], ".0f"), _f(r["a0"], ".2f"), _f(r["a_tyre"], ".2f"),
               _f(r["traction_limited"]), _pct(r["tyre_share"]), _f(r.get("v_max"), ".2f"),
               _f(r["lap_time"], ".2f")) for r in f["launch"]]) + "\n")
    w(f"FD 12 and FD 30 {'share' if f['same_slope'] else 'do not share'} the launch slope: "
      f"both {'are' if la12['traction_limited'] and la30['traction_limited'] else 'are not'}"
      f" traction-limited, as the paper says. FD 1 launches at {la1['a0']:.2f} m/s^2, "
      f"below the tyre limit: its powertrain, not the tyre, limits it.\n")
    f30 = f["fd30"]
    reach = ""
    if f30["tyre_share"] > 0.99:  # traction-limited all the way: v^2 = v0^2 + 2 a s
        d = (f30["v_top"] ** 2 - f30["v0"] ** 2) / (2.0 * f30["a_tyre"])
        reach = f"reached within {100 * d:.0f} cm at the tyre limit and "
    w(f"**FD 30 hits its speed limit**: {f30['v_top']:.2f} m/s "
      f"({f30['limit']}; 6th-gear rev limit {f30['v_rev6']:.2f} m/s), {reach}held over "
      f"{100 * f30.get('at_top_speed', math.nan):.0f} % of the lap.\n")

    # ------------------------------------------------------------ motor reduction
    if veh.motor is not None:
        _motor_section(w, f, fd_star)
    return _report_tail(study, f, out)


def _motor_section(w: Callable[[str], None], f: dict[str, Any], fd_star: float) -> None:
    mo = f["motor"]
    w(f"## Motor reduction 2, 5 and 15 at FD {fd_star:.3g} (Figure 15)\n")
    w(_table(["MR", "lap, paper start (s)", "top speed (m/s)", "set by",
              "motor force at low speed (N)", "tyre room left by the engine (N)",
              "usable share of the motor force", "lap share tyre-limited accelerating"],
             [(_f(r["mr"], "g"), _f(r["lap_time"], ".2f"), _f(r["v_top"], ".2f"), r["limit"],
               _f(r["f_motor"], ".0f"), _f(r["f_room"], ".0f"), _pct(r["share"]),
               _pct(r.get("tyre_limited_accel", math.nan)))
              for r in mo]) + "\n")
    w("A high motor reduction multiplies the motor's force beyond what the tyre can "
      "transmit at low speed (wasted, as the paper says), and here it costs more than "
      "that: with the motor chained to the drive shaft, its mechanical speed limit caps "
      "the car's speed at a lower value the higher the reduction.\n")


def _ocp_check(study: Study) -> tuple[list[OCPCase], list[OCPCase], list[OCPCase]]:
    """Split the OCP cases by the joint optimum against the QSS grid optimum.

    Returns (no slower, slower, not converged).
    """
    ok, slower, failed = [], [], []
    for oc in study.ocp:
        res = oc.joint[1]
        if res is None or not res.success:
            failed.append(oc)
        elif res.lap_time <= oc.grid[2]:
            ok.append(oc)
        else:
            slower.append(oc)
    return ok, slower, failed


def _ocp_section(study: Study, w: Callable[[str], None]) -> None:
    """Write the report's OCP section: joint optimum vs QSS, racing-line gain, stats."""
    w("## The OCP: joint gear optimum and the racing line\n")
    if not study.ocp:
        w(f"Not run ({study.ocp_off or 'no closed circuit'}).\n")
        return
    fds, mrs = study.final_drives, study.motor_ratios
    w("`ocp.solve` (CasADi, Ipopt, trapezoidal collocation in s; states v, n, xi) with the "
      "track's width, minus half the car's, on each closed circuit in the flying lap. "
      f"**Joint optimum**: final drive ({_f(fds[0])} to {_f(fds[-1])}) and motor reduction "
      f"({_f(mrs[0])} to {_f(mrs[-1])}) free within the swept ranges, warm-started from "
      "`qss.solve` at the circuit's QSS grid optimum (and from the refined optimum where "
      "it differs). **Racing-line gain**: the OCP at the QSS refined optimum's fixed "
      "ratios with the width against the same OCP at zero width (`width=False`, the car "
      "on the centreline), (zero width - width) / zero width, on the same mesh. Mesh: "
      f"length / {OCP_TARGET_POINTS} clipped to {OCP_DS_LIMITS[0]:g}-"
      f"{OCP_DS_LIMITS[1]:g} m (`--ocp-ds` sets it"
      + (f"; `--quick`: {QUICK_OCP_DS:g} m, main circuit only" if study.quick else "")
      + f"). Each Ipopt call stops at {OCP_MAX_ITER} iterations or {OCP_MAX_WALL_S:g} s, "
      "without `ocp.solve`'s own recovery, to bound the study's time; instead, if the "
      "fixed-ratio solve beats every joint solve (or none converged), the joint solve "
      "runs again from that racing line. A solve that does not converge is listed with "
      "Ipopt's status, never with a lap time.\n")
    rows = []
    for oc in study.ocp:
        label, res = oc.joint
        ok = res is not None and res.success
        d = res.lap_time - oc.grid[2] if ok else math.nan
        joint = (f"FD {res.params['final_drive']:.3f}, MR {res.params['motor_ratio']:.3f}: "
                 f"{res.lap_time:.3f} s" if ok else _lap_or_status(res))
        rows.append((oc.track.name, oc.mode, f"{oc.ds:g} m ({oc.n_points})",
                     f"FD {oc.grid[0]:.3f}, MR {oc.grid[1]:.3f}: {oc.grid[2]:.3f} s",
                     f"FD {oc.refined[0]:.3f}, MR {oc.refined[1]:.3f}: {oc.refined[2]:.3f} s",
                     joint, f"{d:+.3f} s ({100 * d / oc.grid[2]:+.1f} %)" if ok else "-",
                     label, res.status if res is not None else "not run",
                     " / ".join(str(_it(r)) for _, r in oc.runs) or "-",
                     " / ".join(f"{_solve_s(r):.1f}" for _, r in oc.runs) or "-"))
    w(_table(["circuit", "mode", "OCP mesh (points)", "QSS grid optimum",
              "QSS refined optimum", "OCP joint optimum", "OCP - QSS grid",
              "best joint solve from", "Ipopt status", "iterations (each joint solve)",
              "solve time (s)"], rows) + "\n")
    good, slower, failed = _ocp_check(study)
    n = len(study.ocp)
    if slower:
        verdict = "FAILS"
    elif failed:
        verdict = "holds where the OCP converged" if good else \
            "not checked, no joint OCP solve converged"
    else:
        verdict = "holds"
    parts = [f"{oc.track.name} {oc.joint[1].lap_time:.3f} <= {oc.grid[2]:.3f} s"
             for oc in good]
    parts += [f"{oc.track.name} {oc.joint[1].lap_time:.3f} > {oc.grid[2]:.3f} s (SLOWER)"
              for oc in slower]
    parts += [f"{oc.track.name}: not checked, the OCP failed ({_lap_or_status(oc.joint[1])})"
              for oc in failed]
    w(f"**Check: the joint OCP optimum is never slower than the best QSS grid point: "
      f"{verdict}** ({len(good)} of {n} circuits: " + "; ".join(parts) + "). "
      "It should hold: the OCP adds the racing line and moves the ratios locally. On the "
      "OCP's own mesh, QSS at the grid optimum laps in "
      + ", ".join(f"{oc.track.name} {_f(oc.qss_mesh.get('grid'), '.3f')} s"
                  for oc in study.ocp)
      + " (the resampled mesh smooths the curvature peaks a little).\n")
    polished = [oc.track.name for oc in study.ocp if oc.joint[0] == START_FIXED]
    if polished:
        w(f"On {', '.join(polished)} the first joint solve stopped in a slower local optimum "
          "of the racing line than the fixed-ratio solve; the joint solve started from "
          "that line gives the joint optimum above.\n")
    edge = []
    for oc in study.ocp:
        r = oc.joint[1]
        b = _at_bound(r.params["final_drive"], r.params["motor_ratio"], fds, mrs, 1e-5) \
            if r is not None and r.success else ""
        if b:
            edge.append(f"{oc.track.name} ({b})")
    if edge:
        w("The joint optimum sits on the edge of the swept ranges on " + ", ".join(edge)
          + ", as QSS's does: with the racing line too, the car wants a lower motor "
          "overall ratio than the ranges allow (see the extended QSS search above).\n")
    w("### Racing-line gain at the QSS optimum's ratios\n")
    rows = []
    for oc in study.ocp:
        g, gp = oc.gain
        qm = oc.qss_mesh.get("refined", math.nan)
        z = oc.zero
        gap = 100.0 * (z.lap_time - qm) / qm if z is not None and z.success else math.nan
        src, wd = oc.width_best
        rows.append((oc.track.name, f"FD {oc.refined[0]:.3f}, MR {oc.refined[1]:.3f}",
                     _lap_or_status(oc.zero), _lap_or_status(wd) + (
                         f" ({src})" if src != "fixed-ratio solve" else ""),
                     f"{g:.3f} s ({gp:.1f} %)" if math.isfinite(g) else "-",
                     f"{_f(qm, '.3f')} s", _f(gap, "+.2f") + " %" if math.isfinite(gap)
                     else "-",
                     f"{_it(wd)} / {_it(oc.zero)}",
                     f"{_solve_s(wd):.1f} / {_solve_s(oc.zero):.1f}",
                     f"`{racing_line_files(oc)[0]}`"))
    w(_table(["circuit", "ratios (QSS optimum)", "OCP, zero width", "OCP, with width",
              "racing-line gain", "QSS on the OCP mesh", "zero-width OCP vs QSS",
              "iterations (width / zero)", "solve time (s) (width / zero)", "figure"],
             rows) + "\n")
    w("At zero width the OCP solves the QSS problem on the centreline; their gap on the "
      "same mesh is the transcription's error, so the gain measures the racing line "
      "alone. Solve times are wall times in the worker processes (they share the cores "
      "with each other and with the figures); CPU time of each circuit's jobs "
      "(joint + fixed-ratio with width, zero width): "
      + ", ".join(f"{oc.track.name} " + " + ".join(f"{oc.cpu_s.get(k, math.nan):.1f}"
                                                    for k in ("joint", "zero")) + " s"
                  for oc in study.ocp) + ".\n")
    if study.ocp_off:
        w(f"Not run on: {study.ocp_off}.\n")


def _report_tail(study: Study, f: dict[str, Any], out: list[str]) -> str:
    veh, mrs = study.vehicle, study.motor_ratios
    w = out.append
    # ------------------------------------------------------------ circuits
    w("## The optimum per circuit\n")
    w("Within the swept ranges, and (flying/standing laps whose optimum sits on a lower "
      f"edge) with both ranges extended down to {EXTEND_FACTOR:g} x their lower ends. The "
      "paper start is not extended: its start speed grows as 1/FD, so a lower FD would "
      "'win' by the start rule.\n")
    w(_table(["circuit", "length (m)", "mode", "optimum in the swept ranges",
              "extended search", "mean speed at the best (m/s)"],
             [(r["name"], f"{r['length']:.0f}", r["mode"], _gear(r["opt"]),
               _gear(r["ext"]) if r["ext"] else "-", _f(r["mean_speed"], ".2f"))
              for r in f["circuits"]]) + "\n")
    trend = {-1: "the faster the circuit (mean speed), the lower the best final drive.",
             1: "the faster the circuit (mean speed), the higher the best final drive.",
             0: "with no monotonic trend against the circuit's mean speed."}[f["trend"]]
    w(f"The best final drive {'moves' if f['moves'] else 'barely moves'}: from "
      f"{_f(f['fd_span'][0])} to {_f(f['fd_span'][1])} between circuits in the "
      f"flying/standing mode (motor overall ratio MR x FD {_f(f['prod_span'][0])} to "
      f"{_f(f['prod_span'][1])}), " + trend + "\n")

    # ------------------------------------------------------------ the OCP
    _ocp_section(study, w)

    # ------------------------------------------------------------ hybrid gain
    gains = gain_rows(study)
    if gains:
        w("## The hybrid against the same car without its motor, and without its engine\n")
        w(f"Same mass ({veh.mass:g} kg) for all three: only the motor (and battery), or "
          "the engine and gearbox, are removed. Each car at its own optimum final drive "
          f"(motor-only: MR fixed at {SINGLE_MOTOR_RATIO:g}, so FD is its overall ratio; "
          "it has no 1st gear, so it has no paper start). Positive gain: the hybrid is "
          "faster. In the paper start the start speed, 3,500 rpm in 1st gear, depends on "
          "each car's final drive; the flying/standing rows compare like with like.\n")
        def pair(a: Any, b: Any, sa: str = ".3f", sb: str = ".3f", unit: str = "") -> str:
            if not (math.isfinite(float(a)) and math.isfinite(float(b))):
                return "-"
            return f"{_f(a, sa)}, {_f(b, sb)}{unit}"

        w(_table(["circuit", "mode", "hybrid (s)", "engine only: FD, lap (s)",
                  "motor only: ratio, lap (s)", "gain vs engine only (s, %)",
                  "gain vs motor only (s, %)", "hybrid, extended: lap (s)",
                  "extended gain vs engine only (s, %)"],
                 [(r[0], r[1], _f(r[5], ".3f"), pair(r[6], r[7]), pair(r[11], r[12]),
                   pair(r[14], r[15], "+.3f", "+.1f", " %"),
                   pair(r[16], r[17], "+.3f", "+.1f", " %"),
                   _f(r[20], ".3f") if math.isfinite(r[20]) else "-",
                   pair(r[21], r[22], "+.3f", "+.1f", " %")) for r in gains]) + "\n")
        neg = [r for r in gains if r[14] < 0]
        if neg:
            w("Where the gain over the engine-only car is negative, the paper's motor-"
              "reduction range (MR >= " + _f(mrs[0]) + ") forces a motor speed limit "
              "below the circuit's speeds at the gearing the engine wants; the extended "
              "search (MR below the range) shows what the hybrid can do.\n")

    # ------------------------------------------------------------ files
    w("## Files\n")
    w(f"- `{TABLES['grid']}`: every grid point (circuit, mode, final_drive, motor_ratio, "
      "lap_time_s, success; an empty lap time where the car cannot finish).")
    w(f"- `{TABLES['optimum']}`: grid and refined optimum per circuit and mode "
      "(`solver` = qss), and the joint OCP optimum per circuit (`solver` = ocp; its "
      "`grid_*` columns are the QSS grid optimum it starts from).")
    w(f"- `{TABLES['gain']}`: hybrid vs engine-only vs motor-only.")
    if study.ocp:
        w(f"- `{OCP_TABLES['racing_line']}`: the OCP at the QSS optimum's ratios, with "
          "and without the track's width, and the racing-line gain.")
        for oc in study.ocp:
            fig, traj = racing_line_files(oc)
            w(f"- `{fig}`, `{traj}`: the racing line on `{oc.track.name}` (s, t, x, y, "
              "n, xi, v of the joint optimum)")
    for k, name in FIGURES.items():
        w(f"- `{name}`" + (" (main figure)" if name == MAIN_FIGURE else "") + f" [{k}]")
    w("")
    return "\n".join(out) + "\n"


# ---------------------------------------------------------------------------------
# driver
# ---------------------------------------------------------------------------------
def write_all(study: Study, out: Path,
              ocp_collect: Callable[[], list[OCPCase]] | None = None) -> dict[str, Path]:
    """Write every figure, table and the report; return their paths by key.

    Parameters
    ----------
    study : Study
        The computed study.
    out : Path
        Output folder (created).
    ocp_collect : callable, optional
        Returns the OCP cases (:meth:`OCPRunner.collect`); called after the QSS figures,
        so that the OCP workers run meanwhile. Default: ``study.ocp`` as it is.
    """
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    veh, track = study.vehicle, study.main
    paths = {k: out / v for k, v in {**FIGURES, **TABLES, "report": REPORT}.items()}
    opt = study.case(track, "paper").optimum
    fd_star = opt.final_drive if opt.success else veh.driveline.final_drive
    mr_star = opt.motor_ratio if opt.success else veh.driveline.motor_ratio
    mr_p = PAPER_OPTIMUM[1]
    traces14 = fig_speed_traces(
        paths["fig14"], veh, track, [(fd, mr_p) for fd in PAPER_FINAL_DRIVES],
        lambda fd, mr: f"final drive {fd:g}",
        f"Figure 14: {track.name}, paper start, motor reduction {mr_p:g}")
    traces15 = fig_speed_traces(
        paths["fig15"], veh, track, [(fd_star, mr) for mr in PAPER_MOTOR_RATIOS],
        lambda fd, mr: f"motor reduction {mr:g}",
        f"Figure 15: {track.name}, paper start, final drive {fd_star:.3g} (our optimum)")
    curves16 = fig_lap_time_vs(paths["fig16"], study, "fd")
    fig_lap_time_vs(paths["fig17"], study, "mr")
    fig_map(paths["map"], study)
    fig_circuits(paths["circuits"], study)
    fig_traction(paths["traction"], veh, [(fd_star, mr_star, "our optimum"),
                                          (*PAPER_OPTIMUM, "paper's optimum")])
    fig_ggv(paths["ggv"], geared(veh, fd_star, mr_star),
            f"{veh.name} at FD {fd_star:.3g}, MR {mr_star:.3g}")
    fig_torque(paths["torque"], veh)
    wait = 0.0
    if ocp_collect is not None:
        t1 = time.perf_counter()
        study.ocp = ocp_collect()
        wait = time.perf_counter() - t1
    _write_csv(paths["grid"], GRID_COLUMNS, grid_rows(study))
    _write_csv(paths["optimum"], OPTIMUM_COLUMNS, optimum_rows(study))
    _write_csv(paths["gain"], GAIN_COLUMNS, gain_rows(study))
    if study.ocp:
        paths["racing_line"] = out / OCP_TABLES["racing_line"]
        _write_csv(paths["racing_line"], RACING_COLUMNS, racing_rows(study))
        for oc in study.ocp:
            fig, traj = racing_line_files(oc)
            paths[f"racing_line:{oc.track.name}"] = out / fig
            fig_racing_line(out / fig, veh, oc)
            if oc.line is not None:
                paths[f"trajectory:{oc.track.name}"] = out / traj
                _write_csv(out / traj, TRAJECTORY_COLUMNS, trajectory_rows(oc.line))
    study.timings["outputs_s"] = time.perf_counter() - t0 - wait
    facts = findings(study, traces14, traces15, curves16)
    paths["report"].write_text(report_md(study, facts), encoding="utf-8")
    return paths


def main(argv: Sequence[str] | None = None) -> int:
    """Run the gear-ratio study; return the exit status (0 ok, 2 bad arguments).

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments (default: ``sys.argv[1:]``); see ``--help``.
    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        fds = args.fd_range if args.fd_range is not None else parse_range(
            QUICK_FD_RANGE if args.quick else DEFAULT_FD_RANGE)
        mrs = args.mr_range if args.mr_range is not None else parse_range(
            QUICK_MR_RANGE if args.quick else DEFAULT_MR_RANGE)
        names = args.track or list(QUICK_TRACKS if args.quick else DEFAULT_TRACKS)
        veh = hybridlap.load_vehicle(args.vehicle)
        tracks = [load_circuit(n, ds=args.ds) for n in names]
    except (_UsageError, InputError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    from tqdm import tqdm

    runner = None if args.no_ocp else OCPRunner(veh, tracks[0].name, jobs=args.jobs,
                                                quick=args.quick, ds=args.ocp_ds)
    bar = tqdm(total=n_laps(veh, tracks, fds, mrs), unit="lap", desc="gear sweeps",
               disable=args.quiet or not sys.stderr.isatty(), leave=False)
    try:
        try:
            study = run(veh, tracks, fds, mrs, quick=args.quick, progress=bar.update,
                        on_case=runner)
        finally:
            bar.close()
        if runner is not None:
            runner.start()  # the workers solve while the figures are drawn
        study.timings["start"] = t0
        study.ocp_off = "--no-ocp" if runner is None else "; ".join(
            f"`{name}`: {why}" for name, why in runner.skipped)

        def collect() -> list[OCPCase]:
            res = runner.collect() if runner is not None else []
            if runner is not None:
                study.timings["ocp_s"] = time.perf_counter() - runner.t0
            return res

        try:
            paths = write_all(study, Path(args.out), ocp_collect=collect)
        except OSError as exc:
            print(f"{PROG}: error: cannot write to {args.out}: {exc.strerror or exc}",
                  file=sys.stderr)
            return 2
    finally:
        if runner is not None:
            runner.close()
    study.timings["total_s"] = time.perf_counter() - t0
    if not args.quiet:
        for c in study.cases:
            o = c.optimum
            if o.success:
                print(f"{c.track.name:>20} {c.mode:>8}: final drive {o.final_drive:7.3f}, "
                      f"motor reduction {o.motor_ratio:6.3f}, lap {o.lap_time:8.3f} s "
                      f"({o.method}{', ' + o.at_bound if o.at_bound else ''})")
            else:
                print(f"{c.track.name:>20} {c.mode:>8}: no feasible gearing")
        for oc in study.ocp:
            label, res = oc.joint
            g = oc.gain[1]
            if res is not None and res.success:
                print(f"{oc.track.name:>20} {'ocp':>8}: final drive "
                      f"{res.params['final_drive']:7.3f}, motor reduction "
                      f"{res.params['motor_ratio']:6.3f}, lap {res.lap_time:8.3f} s "
                      f"(joint, width; racing-line gain {_f(g, '.1f')} %)")
            else:
                print(f"{oc.track.name:>20} {'ocp':>8}: {_lap_or_status(res)}")
        print(f"wrote {len(paths)} files to {args.out} in {study.timings['total_s']:.1f} s "
              f"(main figure: {paths['map']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
