"""Building blocks of ``python -m studies.validate``: checks, lap requests, references.

* :class:`Check` is one row of ``checks.csv``; :func:`check_le`, :func:`check_ge`,
  :func:`info` and :func:`skipped` build rows with their status.
* :class:`LapRequest` describes one solve (QSS or OCP) of a vehicle on a track; the
  :class:`Context` runs the requests of every selected category once (OCP requests in
  worker processes with ``--jobs`` > 1), and keeps every lap it computed, so the
  plausibility checks see them all.
* The exact references: the steady circle speed from the friction ellipse
  (:func:`circle_speed_exact`), the straight-line run from ``scipy.integrate.solve_ivp``
  on the same force law (:func:`straight_line_ode`), and the straight-line top speed.
* Geometry helpers: the path arc length of an OCP lap (:func:`path_steps`), the QSS
  track along the OCP path (:func:`path_track`), and the signed distance of points from a
  centreline (:func:`lateral_offsets`).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import hybridlap
from hybridlap import LapResult, Track, Vehicle, ocp, qss
from hybridlap import physics as ph
from hybridlap.params import G

#: standard gravity (m/s^2): the unit "G" of logged accelerations
G0 = 9.80665

PASS, FAIL, INFO, SKIPPED = "pass", "fail", "info", "skipped"


# ---------------------------------------------------------------------------------
# checks
# ---------------------------------------------------------------------------------
@dataclass
class Check:
    """One validation check: a row of ``checks.csv``.

    Attributes
    ----------
    category : str
        The check's category (``exact``, ``qss_ocp``, ...).
    name : str
        What is checked, unique within the run.
    measured : float
        The measured value (NaN if it could not be measured: then the check fails).
    tolerance : str
        The pass criterion, e.g. ``"<= 1e-06"``, or what an information row is held
        against.
    status : str
        ``pass``, ``fail``, ``info`` (reported, not pass/fail) or ``skipped``.
    unit : str
        Unit of ``measured`` (``-`` for ratios).
    detail : str
        The numbers behind the measurement.
    """

    category: str
    name: str
    measured: float
    tolerance: str
    status: str
    unit: str = "-"
    detail: str = ""

    @property
    def failed(self) -> bool:
        """Whether the check failed."""
        return self.status == FAIL


def _fmt(x: float) -> str:
    return f"{x:.3g}" if x != 0 and (abs(x) < 1e-3 or abs(x) >= 1e5) else f"{x:g}"


def check_le(category: str, name: str, measured: float, limit: float, unit: str = "-",
             detail: str = "") -> Check:
    """Return a check that passes if ``measured <= limit`` (NaN fails)."""
    m = float(measured)
    ok = math.isfinite(m) and m <= limit
    return Check(category, name, m, f"<= {_fmt(limit)}", PASS if ok else FAIL, unit, detail)


def check_ge(category: str, name: str, measured: float, limit: float, unit: str = "-",
             detail: str = "") -> Check:
    """Return a check that passes if ``measured >= limit`` (NaN fails)."""
    m = float(measured)
    ok = math.isfinite(m) and m >= limit
    return Check(category, name, m, f">= {_fmt(limit)}", PASS if ok else FAIL, unit, detail)


def check_gt(category: str, name: str, measured: float, limit: float, unit: str = "-",
             detail: str = "") -> Check:
    """Return a check that passes if ``measured > limit`` (NaN fails)."""
    m = float(measured)
    ok = math.isfinite(m) and m > limit
    return Check(category, name, m, f"> {_fmt(limit)}", PASS if ok else FAIL, unit, detail)


def check_true(category: str, name: str, ok: bool, detail: str = "") -> Check:
    """Return a yes/no check (measured 1 when true)."""
    return Check(category, name, 1.0 if ok else 0.0, "== 1 (true)", PASS if ok else FAIL,
                 "-", detail)


def info(category: str, name: str, measured: float, against: str, unit: str = "-",
         detail: str = "") -> Check:
    """Return an information row (reported next to ``against``; not pass/fail)."""
    return Check(category, name, float(measured), against, INFO, unit, detail)


def skipped(category: str, name: str, reason: str) -> Check:
    """Return a skipped row (neither a pass nor a fail)."""
    return Check(category, name, math.nan, "-", SKIPPED, "-", f"{SKIPPED}: {reason}")


def rel(a: float, b: float) -> float:
    """Relative difference ``|a - b| / |b|`` (NaN if either is not finite)."""
    if not (math.isfinite(a) and math.isfinite(b)) or b == 0:
        return math.nan
    return abs(a - b) / abs(b)


# ---------------------------------------------------------------------------------
# settings
# ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Settings:
    """Meshes and case lists of a run (:data:`FULL` or :data:`QUICK`).

    Spacings are metres; ``*_n`` are mesh point counts.
    """

    quick: bool
    circle_radii: tuple[float, ...]  #: circle radii of the exact checks (m)
    circle_n: int  #: points per circle
    straight_ds_qss: float  #: QSS spacing on the exact straights (m)
    straight_ds_ocp: float  #: OCP spacing on the exact straights (m)
    qss_ds_study: tuple[float, ...]  #: QSS spacings of the straight-line convergence study
    circuits: tuple[str, ...] | None  #: zero-width comparison; None: every closed bundled one
    circuit_ds: float  #: their spacing (m) ...
    circuit_max_points: int  #: ... coarsened so that no mesh has more points
    mesh_track: str  #: circuit of the mesh convergence table
    mesh_n: tuple[int, ...]  #: its meshes
    circuit_mesh_n: int  #: the mesh of ``mesh_track`` in the circuit comparison
    width_circuits: tuple[str, ...]  #: racing-line (with width) circuits
    width_ds: float  #: their spacing (m) ...
    width_max_points: int  #: ... coarsened so that no mesh has more points
    fs_ds_qss: float  #: Formula Student events: QSS spacing (m)
    fs_ds_ocp: float  #: and OCP spacing (m)
    base_n: int  #: mesh of the laps a category solves when it runs alone
    #: zero-width circuits also driven by ``paper_engine_only`` (gears, higher top speed)
    engine_only_circuits: tuple[str, ...] = ()
    #: the corner-limited regime (:func:`corner_gearing`): the circuit whose QSS optimum
    #: gives the gearing of :data:`CORNER_CAR` ...
    corner_track: str = "paper_800m"
    #: ... its grid (from, to, points, log-spaced) of final drives and motor reductions ...
    corner_fd_grid: tuple[float, float, int] = (1.0, 30.0, 12)
    corner_mr_grid: tuple[float, float, int] = (1.0, 15.0, 8)
    #: ... or a fixed (final drive, motor reduction) instead of the optimum
    corner_fixed: tuple[float, float] | None = None
    #: zero-width circuits also driven at the corner-limited gearing
    corner_circuits: tuple[str, ...] = ()
    #: their spacing (m; None: ``circuit_ds``), finer: that regime's laps converge more
    #: slowly in the mesh (fsds_competition_1: OCP - QSS 1.0e-3 at 0.97 m, 2.8e-4 at 0.48 m)
    corner_circuit_ds: float | None = None
    #: its racing-line circuits (None: ``width_circuits``)
    corner_width_circuits: tuple[str, ...] | None = None
    #: OCP spacing (m) of a time-to-top-speed straight longer than 75 m (None:
    #: ``straight_ds_ocp``); the corner-limited car needs about 130 m
    top_ds_ocp: float | None = None


FULL = Settings(quick=False, circle_radii=(3.0, 5.0, 7.0, 15.0, 40.0), circle_n=80,
                straight_ds_qss=0.05, straight_ds_ocp=0.25,
                qss_ds_study=(1.0, 0.5, 0.25, 0.1, 0.05, 0.025), circuits=None,
                circuit_ds=1.0, circuit_max_points=2500, mesh_track="paper_800m",
                mesh_n=(200, 400, 800, 1600), circuit_mesh_n=800,
                width_circuits=("paper_800m", "fsds_competition_1", "skidpad", "norisring"),
                width_ds=1.0,
                width_max_points=1500, fs_ds_qss=0.05, fs_ds_ocp=0.25, base_n=400,
                engine_only_circuits=("fsds_competition_1", "paper_800m", "skidpad"),
                corner_circuits=("fsds_competition_1", "paper_800m", "skidpad"),
                corner_circuit_ds=0.5)

QUICK = Settings(quick=True, circle_radii=(3.0, 7.0, 15.0), circle_n=40,
                 straight_ds_qss=0.05, straight_ds_ocp=0.25,
                 qss_ds_study=(1.0, 0.5, 0.25, 0.1, 0.05),
                 circuits=("skidpad", "fsds_competition_1", "paper_800m"), circuit_ds=1.0,
                 circuit_max_points=500, mesh_track="paper_800m", mesh_n=(100, 200, 400),
                 circuit_mesh_n=400, width_circuits=("fsds_competition_1", "skidpad"),
                 width_ds=2.0, width_max_points=500, fs_ds_qss=0.05, fs_ds_ocp=0.25,
                 base_n=200, engine_only_circuits=("skidpad",),
                 corner_circuits=("skidpad", "paper_800m"), corner_width_circuits=("skidpad",),
                 top_ds_ocp=0.5)


def spacing(length: float, ds: float, max_points: int, min_points: int = 100) -> float:
    """Return the spacing (m) of a mesh on a track of ``length`` (m).

    ``ds``, coarsened to at most ``max_points`` and refined to at least ``min_points``.
    """
    return min(max(ds, length / max_points), length / min_points)


# ---------------------------------------------------------------------------------
# vehicles and tracks
# ---------------------------------------------------------------------------------
#: downforce set on the paper car for the aero checks (m^2); the paper gives none
AERO_CL_A = 3.0


def vehicles() -> dict[str, Vehicle]:
    """Return the cars of the checks.

    ``paper`` (the bundled hybrid), ``paper_aero`` (the same with
    ``aero.cl_a = AERO_CL_A``, by override) and ``paper_engine_only`` (the motor removed
    through :meth:`Vehicle.to_dict` and :func:`vehicle_from_dict`; same mass).
    """
    paper = hybridlap.load_vehicle("paper")
    aero = paper.with_({"aero.cl_a": AERO_CL_A, "name": "paper_aero"})
    d = paper.to_dict()
    d.pop("motor")
    d["name"] = "paper_engine_only"
    eng = hybridlap.vehicle_from_dict(d, source="studies.validate (paper without motor)")
    return {"paper": paper, "paper_aero": aero, "paper_engine_only": eng}


def circle(radius: float, n: int, half_width: float) -> Track:
    """Return a closed circle of ``radius`` (m) turning left, ``n`` points."""
    length = 2.0 * math.pi * radius
    s = np.linspace(0.0, length, n, endpoint=False)
    return Track.from_curvature(s, np.full(n, 1.0 / radius), half_width, half_width,
                                closed=True, name=f"circle_R{radius:g}",
                                source=f"<circle R={radius:g} m>", length=length)


def straight(length: float, ds: float, half_width: float = 1.5) -> Track:
    """Return an open straight of ``length`` (m), spacing about ``ds`` (m)."""
    n = max(2, int(round(length / ds))) + 1
    s = np.linspace(0.0, length, n)
    return Track.from_curvature(s, np.zeros(n), half_width, half_width, closed=False,
                                name=f"straight_{length:g}m",
                                source=f"<straight {length:g} m>", length=length)


def mesh(track: Track, n: int | None = None, ds: float | None = None) -> Track:
    """Resample ``track`` to ``n`` points (closed: ``n`` intervals) or spacing ``ds`` (m)."""
    if n is not None:
        ds = track.length / (n if track.closed else n - 1)
    assert ds is not None
    return track.resample(ds)


#: the paper car at a corner-limited gearing (:func:`corner_gearing`)
CORNER_CAR = "paper_corner"


@dataclass(frozen=True)
class CornerGearing:
    """The gearing of the corner-limited regime and how it was chosen.

    Attributes
    ----------
    final_drive, motor_ratio : float
        The gearing (-).
    track : str
        The circuit it was chosen on.
    method : str
        ``qss.optimize_ratios (<stage>)`` or ``fixed``.
    lap_time : float
        QSS flying lap (s) on ``track`` at this gearing.
    own_lap_time : float
        The same at the car's own gearing (s).
    top_speed, own_top_speed : float
        Straight-line top speed (m/s) at this and at the own gearing.
    capped_share, own_capped_share : float
        Share of ``track``'s distance (-) the QSS lap drives at its top speed.
    evaluations : int
        QSS laps the choice took (0 when fixed).
    """

    final_drive: float
    motor_ratio: float
    track: str
    method: str
    lap_time: float
    own_lap_time: float
    top_speed: float
    own_top_speed: float
    capped_share: float
    own_capped_share: float
    evaluations: int = 0

    def to_dict(self) -> dict[str, Any]:
        """Return the fields as a plain dict (for ``run.json``)."""
        from dataclasses import asdict

        return asdict(self)


def corner_gearing(settings: Settings, car: Vehicle | None = None) -> CornerGearing:
    """Choose the corner-limited gearing of a run, reproducibly.

    The QSS optimum of ``car`` (default the bundled ``paper``) on
    ``settings.corner_track``: :func:`hybridlap.qss.optimize_ratios` from a log-spaced
    grid (``settings.corner_fd_grid`` x ``settings.corner_mr_grid``), flying laps; or
    ``settings.corner_fixed`` if given. At the paper's own gearing the car is held at the
    motor's speed cap on most of every circuit; at this one it is limited by the corners.

    Parameters
    ----------
    settings : Settings
        The run's settings.
    car : Vehicle, optional
        The car (default ``hybridlap.load_vehicle("paper")``).

    Returns
    -------
    CornerGearing
        The gearing, with the laps and top speeds at it and at the car's own gearing.
    """
    car = hybridlap.load_vehicle("paper") if car is None else car
    track = hybridlap.load_track(settings.corner_track)
    if settings.corner_fixed is not None:
        fd, mr = (float(x) for x in settings.corner_fixed)
        method, evals = "fixed", 0
    else:
        (f0, f1, nf), (m0, m1, nm) = settings.corner_fd_grid, settings.corner_mr_grid
        opt = qss.optimize_ratios(car, track, np.geomspace(f0, f1, nf),
                                  np.geomspace(m0, m1, nm))
        if not opt.success:
            raise RuntimeError(f"corner gearing on {settings.corner_track}: {opt.note}")
        fd, mr = opt.final_drive, opt.motor_ratio
        method, evals = f"qss.optimize_ratios ({opt.method})", opt.evaluations
    mine = car.with_({"driveline.final_drive": fd, "driveline.motor_ratio": mr})
    r_own, r_cor = qss.solve(car, track), qss.solve(mine, track)
    return CornerGearing(fd, mr, track.name, method, r_cor.lap_time, r_own.lap_time,
                         ph.top_speed(mine), ph.top_speed(car),
                         float(r_cor.stats.get("top_speed_share", math.nan)),
                         float(r_own.stats.get("top_speed_share", math.nan)), evals)


# ---------------------------------------------------------------------------------
# lap requests and the run context
# ---------------------------------------------------------------------------------
@dataclass
class LapRequest:
    """One solve: ``solver`` (``qss`` or ``ocp``) of ``vehicle`` on ``track``.

    ``kwargs`` go to :func:`qss.solve` or :func:`ocp.solve`; an OCP request always runs
    on the track exactly as given (``ds=None``), so QSS and OCP share the mesh.
    """

    key: str
    solver: str
    vehicle: Vehicle
    track: Track
    kwargs: dict[str, Any] = field(default_factory=dict)

    @property
    def label(self) -> str:
        """Short description: solver, vehicle, track, points."""
        return f"{self.solver} {self.vehicle.name} {self.track.name} N={self.track.n}"


@dataclass
class LapRecord:
    """A computed lap: its request, result and wall time (s)."""

    request: LapRequest
    result: LapResult
    wall_s: float


def solve_request(req: LapRequest) -> tuple[LapResult, float]:
    """Solve one request (runs in a worker process with ``--jobs`` > 1)."""
    t0 = time.perf_counter()
    if req.solver == "qss":
        res = qss.solve(req.vehicle, req.track, **req.kwargs)
    elif req.solver == "ocp":
        kw = dict(req.kwargs)
        kw.setdefault("ds", None)
        res = ocp.solve(req.vehicle, req.track, **kw)
    else:  # pragma: no cover - programming error
        raise ValueError(f"unknown solver {req.solver!r}")
    return res, time.perf_counter() - t0


def _crashed(req: LapRequest, exc: BaseException) -> LapResult:
    """Return a failed lap for a request whose solve raised ``exc``."""
    return LapResult(req.solver, False, "exception", f"{type(exc).__name__}: {exc}",
                     math.nan, {}, {"final_drive": req.vehicle.driveline.final_drive,
                                    "motor_ratio": req.vehicle.driveline.motor_ratio},
                     track_name=req.track.name, vehicle_name=req.vehicle.name)


def qss_request(key: str, vehicle: Vehicle, track: Track, **kw: Any) -> LapRequest:
    """Return a QSS request (key prefixed with ``qss/``)."""
    return LapRequest(f"qss/{key}", "qss", vehicle, track, kw)


def ocp_request(key: str, vehicle: Vehicle, track: Track, **kw: Any) -> LapRequest:
    """Return an OCP request (key prefixed with ``ocp/``)."""
    return LapRequest(f"ocp/{key}", "ocp", vehicle, track, kw)


class Context:
    """Settings, cars, tracks and every lap of one validation run.

    Parameters
    ----------
    settings : Any
        The run's settings (:class:`studies.validate.Settings`).
    out : pathlib.Path
        Output folder (figures are written there).
    jobs : int
        Worker processes for OCP solves (1: in this process).
    log : callable, optional
        Called with progress lines.
    selected : iterable of str
        The categories of the run.
    """

    def __init__(self, settings: Any, out: Any, jobs: int = 1,
                 log: Callable[[str], None] | None = None,
                 selected: Iterable[str] = ()):
        self.settings = settings
        self.selected = set(selected)
        self.out = out
        self.jobs = max(1, int(jobs))
        self.log = log or (lambda msg: None)
        self.cars = vehicles()
        self._tracks: dict[tuple[str, Any], Track] = {}
        self.laps: dict[str, LapRecord] = {}
        self.sections: dict[str, list[str]] = {}
        self.tables: dict[str, Any] = {}
        self.solve_wall_s = 0.0
        self._memo: dict[str, Any] = {}

    # ---- the corner-limited regime
    def corner(self) -> CornerGearing:
        """Return the run's corner-limited gearing, and add :data:`CORNER_CAR` to ``cars``."""
        def build() -> CornerGearing:
            cg = corner_gearing(self.settings, self.cars["paper"])
            self.cars[CORNER_CAR] = self.cars["paper"].with_({
                "driveline.final_drive": cg.final_drive,
                "driveline.motor_ratio": cg.motor_ratio, "name": CORNER_CAR})
            return cg
        return self.memo("corner_gearing", build)

    @property
    def circuits(self) -> dict[str, Track]:
        """The bundled circuits the run loaded, by name."""
        return {name: tr for (name, _), tr in self._tracks.items()}

    @property
    def corner_chosen(self) -> CornerGearing | None:
        """The corner-limited gearing if the run chose one (else None)."""
        return self._memo.get("corner_gearing")

    def car(self, name: str) -> Vehicle:
        """Return a car of the checks (:func:`vehicles`, or :data:`CORNER_CAR`).

        Parameters
        ----------
        name : str
            The car's name (``paper``, ``paper_aero``, ``paper_engine_only`` or
            ``paper_corner``).
        """
        if name == CORNER_CAR:
            self.corner()
        return self.cars[name]

    # ---- tracks
    def track(self, name: str) -> Track:
        """Return a bundled circuit, loaded once."""
        key = (name, None)
        if key not in self._tracks:
            self._tracks[key] = hybridlap.load_track(name)
        return self._tracks[key]

    # ---- laps
    def lap(self, req: LapRequest) -> LapResult:
        """Return the lap of ``req``, solving it now if it was not planned."""
        rec = self.laps.get(req.key)
        if rec is None:
            try:
                res, wall = solve_request(req)
            except Exception as exc:  # a solver that raises fails its lap, not the run
                res, wall = _crashed(req, exc), 0.0
            self.solve_wall_s += wall
            rec = LapRecord(req, res, wall)
            self.laps[req.key] = rec
        return rec.result

    def record(self, key: str) -> LapRecord:
        """Return the record of a computed lap."""
        return self.laps[key]

    def run_planned(self, requests: Iterable[LapRequest]) -> None:
        """Solve all requests not solved yet: QSS here, OCP in ``jobs`` workers."""
        todo: dict[str, LapRequest] = {}
        for r in requests:
            if r.key not in self.laps and r.key not in todo:
                todo[r.key] = r
        qs = [r for r in todo.values() if r.solver == "qss"]
        os_ = sorted((r for r in todo.values() if r.solver == "ocp"),
                     key=lambda r: -r.track.n)
        for r in qs:
            self.lap(r)
        if not os_:
            return
        t0 = time.perf_counter()
        if self.jobs == 1 or len(os_) == 1:
            for i, r in enumerate(os_, 1):
                self.lap(r)
                self.log(f"  OCP {i}/{len(os_)}: {r.label} "
                         f"({self.laps[r.key].wall_s:.1f} s, {self.laps[r.key].result.status})")
        else:
            from concurrent.futures import as_completed

            from hybridlap.engine import CallPool

            with CallPool(min(self.jobs, len(os_))) as pool:
                futs = {pool.submit(solve_request, r): r for r in os_}
                for i, f in enumerate(as_completed(futs), 1):
                    r = futs[f]
                    try:
                        res, wall = f.result()
                    except Exception as exc:  # a crashed worker fails its lap, not the run
                        res, wall = _crashed(r, exc), math.nan
                    self.laps[r.key] = LapRecord(r, res, wall)
                    self.solve_wall_s += wall if math.isfinite(wall) else 0.0
                    self.log(f"  OCP {i}/{len(os_)}: {r.label} ({wall:.1f} s, {res.status})")
        self.log(f"  {len(os_)} OCP solves in {time.perf_counter() - t0:.1f} s wall")

    def memo(self, key: str, factory: Callable[[], Any]) -> Any:
        """Return ``factory()``, computed once per run under ``key``."""
        if key not in self._memo:
            self._memo[key] = factory()
        return self._memo[key]

    def add_section(self, category: str, text: str) -> None:
        """Append a markdown block to a category's section of the report."""
        self.sections.setdefault(category, []).append(text)


# ---------------------------------------------------------------------------------
# exact references
# ---------------------------------------------------------------------------------
def _resistance(v: float, veh: Vehicle) -> float:
    a = veh.aero
    fz = veh.mass * G + 0.5 * a.air_density * a.cl_a * v * v
    return 0.5 * a.air_density * a.cd_a * v * v + veh.tyre.rolling_resistance * fz


def _normal_load(v: float, veh: Vehicle) -> float:
    return veh.mass * G + 0.5 * veh.aero.air_density * veh.aero.cl_a * v * v


def top_speed_ref(veh: Vehicle) -> float:
    """Straight-line top speed (m/s) at the car's gearing, as :func:`physics.top_speed`.

    Defined as the lowest speed at which full-load drive
    (:func:`physics.drive_force_max`) no longer exceeds drag plus rolling resistance,
    capped by the motor's mechanical speed limit.
    """
    return ph.top_speed(veh)


def circle_speed_exact(radius: float, veh: Vehicle) -> tuple[float, str]:
    """Exact steady speed (m/s) on a circle of ``radius`` (m), and what limits it.

    The friction ellipse with drive balancing drag and rolling resistance,
    ``(R(v) / (mu_x Fz(v)))^2 + (m v^2 / (r mu_y Fz(v)))^2 = 1``, solved by
    :func:`scipy.optimize.brentq` (written here from the parameters, not through the
    solvers' code), then capped at the straight-line top speed.
    """
    from scipy.optimize import brentq

    m, mux, muy = veh.mass, veh.tyre.mu_x, veh.tyre.mu_y

    def f(v: float) -> float:
        fz = _normal_load(v, veh)
        return (_resistance(v, veh) / (mux * fz)) ** 2 + (m * v * v / (radius * muy * fz)) ** 2 \
            - 1.0

    hi = 1.0
    while f(hi) < 0 and hi < 1e4:
        hi *= 2.0
    v_ell = brentq(f, 0.0, hi, xtol=1e-14, rtol=1e-14, maxiter=500) if f(hi) >= 0 else math.inf
    v_top = top_speed_ref(veh)
    return (v_ell, "friction ellipse") if v_ell <= v_top else (v_top, "top speed")


@dataclass
class StraightRef:
    """The exact straight-line run from rest (``solve_ivp``).

    Attributes
    ----------
    time_at : float
        Time (s) to cover ``length`` (m), NaN if not asked.
    length : float
        Distance (m).
    t_target : float
        Time (s) to first reach ``v_target`` (m/s), NaN if not asked or not reached.
    x_target : float
        Distance (m) covered by then.
    v_top : float
        Straight-line top speed (m/s) at which the speed is held.
    t, x, v : ndarray
        Dense samples of the run (s, m, m/s).
    nfev : int
        Right-hand-side evaluations.
    """

    time_at: float
    length: float
    t_target: float
    x_target: float
    v_target: float
    v_top: float
    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    nfev: int


def straight_line_ode(veh: Vehicle, length: float | None = None,
                      v_target: float | None = None, rtol: float = 1e-10) -> StraightRef:
    """Integrate the straight-line run from rest with ``scipy.integrate.solve_ivp``.

    ``m dv/dt = min(F_drive(v), mu_x Fz(v)) - R(v)`` with ``F_drive`` from
    :func:`hybridlap.physics.drive_force_max` (engine in the gear the shift rule picks,
    plus motor), the tyre limit ``mu_x Fz`` and ``R`` drag plus rolling resistance; the
    speed is held once it reaches the straight-line top speed (a hard limit, e.g. the
    motor's mechanical speed). DOP853, ``rtol`` and ``atol = rtol``.

    Parameters
    ----------
    veh : Vehicle
        The car at its own gearing.
    length : float, optional
        Stop at this distance (m) and report the time.
    v_target : float, optional
        Report the time to first reach this speed (m/s).
    rtol : float
        Relative (and absolute) tolerance of the integrator.
    """
    from scipy.integrate import solve_ivp

    fd, mr = veh.driveline.final_drive, veh.driveline.motor_ratio
    vtop = top_speed_ref(veh)
    m, mux = veh.mass, veh.tyre.mu_x
    v_hold = vtop * (1.0 - 1e-12)

    def accel(v: float) -> float:
        if v >= v_hold:
            return 0.0
        fdrv = float(ph.drive_force_max(np.array(max(v, 0.0)), fd, mr, veh))
        fx = min(fdrv, mux * _normal_load(v, veh))
        return (fx - _resistance(v, veh)) / m

    def rhs(t: float, y: np.ndarray) -> list[float]:
        return [y[1], accel(y[1])]

    events: list[Any] = []

    def ev_hold(t: float, y: np.ndarray) -> float:
        return y[1] - v_hold
    ev_hold.terminal, ev_hold.direction = True, 1  # type: ignore[attr-defined]
    events.append(ev_hold)
    if length is not None:
        def ev_len(t: float, y: np.ndarray) -> float:
            return y[0] - length
        ev_len.terminal, ev_len.direction = True, 1  # type: ignore[attr-defined]
        events.append(ev_len)
    if v_target is not None:
        def ev_v(t: float, y: np.ndarray) -> float:
            return y[1] - v_target
        ev_v.terminal, ev_v.direction = False, 1  # type: ignore[attr-defined]
        events.append(ev_v)
    t_end = 1e4
    sol = solve_ivp(rhs, (0.0, t_end), [0.0, 0.0], method="DOP853", rtol=rtol, atol=rtol,
                    events=events, dense_output=True, max_step=0.05)
    ts = np.linspace(0.0, sol.t[-1], 2001)
    ys = sol.sol(ts)
    t_len, t_tgt, x_tgt = math.nan, math.nan, math.nan
    k = 1
    if length is not None:
        if sol.t_events[k].size:
            t_len = float(sol.t_events[k][0])
        k += 1
    if v_target is not None and sol.t_events[k].size:
        t_tgt = float(sol.t_events[k][0])
        x_tgt = float(sol.y_events[k][0][0])
    t_list, x_list, v_list = [ts], [ys[0]], [ys[1]]
    if sol.t_events[0].size:  # held at top speed from here on
        te, (xe, _) = float(sol.t_events[0][0]), sol.y_events[0][0]
        if length is not None and math.isnan(t_len):
            t_len = te + (length - xe) / vtop
        if v_target is not None and math.isnan(t_tgt) and v_target <= vtop:
            t_tgt, x_tgt = te, float(xe)
        x_stop = length if length is not None else xe + vtop
        if x_stop > xe:
            t_list.append(np.array([te + (x_stop - xe) / vtop]))
            x_list.append(np.array([x_stop]))
            v_list.append(np.array([vtop]))
    return StraightRef(t_len, math.nan if length is None else float(length), t_tgt, x_tgt,
                       math.nan if v_target is None else float(v_target), vtop,
                       np.concatenate(t_list), np.concatenate(x_list),
                       np.concatenate(v_list), int(sol.nfev))


def time_to_speed(res: LapResult, v_target: float) -> float:
    """Time (s) at which a lap's speed first reaches ``v_target`` (m/s).

    Linear in speed between the two points around it: each step has constant
    acceleration in both solvers, so speed is linear in time within it. NaN if never.
    """
    v, t = res.channels["v"], res.channels["t"]
    idx = np.nonzero(v >= v_target)[0]
    if idx.size == 0:
        return math.nan
    i = int(idx[0])
    if i == 0:
        return float(t[0])
    w = (v_target - v[i - 1]) / (v[i] - v[i - 1])
    return float(t[i - 1] + w * (t[i] - t[i - 1]))


# ---------------------------------------------------------------------------------
# the OCP path
# ---------------------------------------------------------------------------------
def centreline_kappa(track: Track, s: np.ndarray) -> np.ndarray:
    """Centreline curvature (1/m) of ``track`` at arc lengths ``s`` (m)."""
    if track.closed:
        return np.interp(s, np.append(track.s, track.length),
                         np.append(track.kappa, track.kappa[0]))
    return np.interp(s, track.s, track.kappa)


def path_factor(res: LapResult, track: Track) -> np.ndarray:
    """Path length per centreline length at each point of an OCP lap (-).

    ``(1 - n kappa) / cos(xi)``, ``kappa`` the centreline's (the transcription's
    ``1 / sdot`` times ``v``).
    """
    ch = res.channels
    return (1.0 - ch["n"] * centreline_kappa(track, ch["s"])) / np.cos(ch["xi"])


def path_steps(res: LapResult, track: Track, closed: bool) -> np.ndarray:
    """Path arc length of each interval of an OCP lap (m).

    ``ds_path = ds (1 - n kappa) / cos(xi)``, with the factor averaged over the two ends
    of each interval (trapezoidal, as the transcription), ``kappa`` the centreline's.
    A closed lap has one interval more, from the last point back to the first.
    """
    s = res.channels["s"]
    fac = path_factor(res, track)
    if closed:
        ds = np.diff(np.append(s, track.length))
        return ds * 0.5 * (fac + np.roll(fac, -1))
    return np.diff(s) * 0.5 * (fac[1:] + fac[:-1])


def path_track(res: LapResult, track: Track, closed: bool) -> Track:
    """Return the OCP's racing line as a track for QSS.

    Arc length from :func:`path_steps`; curvature the OCP's own path-curvature channel
    ``kappa`` (never recomputed from x, y: DESIGN.md's racing-line trap).
    """
    h = path_steps(res, track, closed)
    s = np.concatenate([[0.0], np.cumsum(h)])
    kap = np.asarray(res.channels["kappa"], dtype=float)
    if closed:
        return Track.from_curvature(s[:-1], kap, 0.0, 0.0, closed=True,
                                    name=f"{track.name}_ocp_path", source="<OCP path>",
                                    length=float(s[-1]))
    return Track.from_curvature(s, kap, 0.0, 0.0, closed=False,
                                name=f"{track.name}_ocp_path", source="<OCP path>",
                                length=float(s[-1]))


def integrate_time(v: np.ndarray, h: np.ndarray, closed: bool) -> tuple[np.ndarray, float]:
    """Time at each point (s) and the total (s) from speeds ``v`` and path steps ``h``.

    Constant acceleration over each step: ``dt = 2 h / (v_k + v_{k+1})`` (exact for a
    linear ``v^2(s)``; regular at a standing start).
    """
    v1 = np.roll(v, -1) if closed else v[1:]
    v0 = v if closed else v[:-1]
    dt = 2.0 * h / (v0 + v1)
    t = np.concatenate([[0.0], np.cumsum(dt)])
    return t[: len(v)], float(t[-1])


def lateral_offsets(track: Track, x: np.ndarray, y: np.ndarray, refine: int = 20,
                    s: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Signed distance (m, left positive) of points from the track's centreline.

    The centreline is a cubic spline through the track's points (periodic when closed),
    sampled ``refine`` times per step; each point is matched to its nearest sample.
    The half widths are taken there, or at the points' own centreline distances ``s``
    (m) where given: deep inside a tight corner (an offset near the radius) the distance
    to the centreline barely changes along it, so the nearest sample can lie a metre away
    while the offset is right to a millimetre, and where the width changes quickly that
    metre moves the edge by centimetres.

    Returns
    -------
    d : ndarray
        Signed distance of each point (m).
    w_left, w_right : ndarray
        The track's half widths at the matched centreline points (m).
    """
    from scipy.interpolate import CubicSpline
    from scipy.spatial import cKDTree

    if track.closed:
        se = np.append(track.s, track.length)
        xs, ys = np.append(track.x, track.x[0]), np.append(track.y, track.y[0])
        wl, wr = np.append(track.w_left, track.w_left[0]), np.append(track.w_right,
                                                                      track.w_right[0])
        bc = "periodic"
    else:
        se, xs, ys, wl, wr = track.s, track.x, track.y, track.w_left, track.w_right
        bc = "not-a-knot"
    sx, sy = CubicSpline(se, xs, bc_type=bc), CubicSpline(se, ys, bc_type=bc)
    sd = np.linspace(se[0], se[-1], (len(se) - 1) * refine + 1)
    px, py = sx(sd), sy(sd)
    tx, ty = sx(sd, 1), sy(sd, 1)
    nrm = np.hypot(tx, ty)
    tx, ty = tx / nrm, ty / nrm
    _, j = cKDTree(np.column_stack([px, py])).query(np.column_stack([x, y]))
    dx, dy = x - px[j], y - py[j]
    d = tx[j] * dy - ty[j] * dx  # cross(tangent, offset): left positive
    at = sd[j] if s is None else np.asarray(s, dtype=float)
    return d, np.interp(at, se, wl), np.interp(at, se, wr)


def request_closed(req: LapRequest) -> bool:
    """Whether a request's lap wraps (a flying lap of a closed track)."""
    return bool(req.track.closed and req.kwargs.get("start", "flying") == "flying"
                and req.kwargs.get("v0") is None)


def eprint(msg: str) -> None:
    """Print a progress line to stderr."""
    print(msg, file=sys.stderr, flush=True)
