"""How :func:`ocp.solve` gets to a lap: the start, the stages and the recovery chain.

A :class:`Request` is one checked call of :func:`ocp.solve` (the track already meshed); a
:class:`Strategy` runs it on built problems from a :class:`~ocp.cache.ProblemCache` and
returns the lap with the log of every Ipopt run (``attempts``).

Start (no ``warm_start`` given): QSS at the best point of a coarse QSS grid over the free
ratios (the local-minimum trap of DESIGN.md), refined by denser grids around it with
``stages = "joint"``.

Stages with free ratios (``SolverOptions.stages``):

* ``"joint"``: one Ipopt run with the ratios free, from the refined QSS optimum. It is
  kept if it converged and is no slower than the QSS centreline lap at the start's ratios
  (a lap with width can only be faster; a slower one is a local optimum where the motor is
  geared out of use); otherwise the two stages below run as the fallback.
* ``"two_stage"``: the lap at the start's ratios first, then the ratios released from it
  (with ``warm_start``, from its multipliers too); the joint lap is kept only if it is no
  slower than the first stage's, to :data:`STAGE_TIE` (``fixed_stage_kept`` otherwise).
  With ``simple_bounds`` on, a result that is not a converged joint lap is followed by both
  stages on the problem with the bounds as constraints and cold starts (attempts tagged
  ``(bounds as constraints)``), and the faster lap is kept.

Recovery when Ipopt fails (``recover``):

1. the same start with the other ``mu_strategy``;
2. a fresh QSS start at the vehicle's own gearing (if the first start was elsewhere);
3. mesh continuation: solve on half the mesh, and start the full mesh from that.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from hybridlap import qss
from hybridlap.params import Vehicle
from hybridlap.result import LapResult
from hybridlap.track import Track

from .cache import ProblemCache
from .problem import OCPProblem, SolverOptions
from .transcription import Transcription

#: a joint lap slower than the QSS centreline lap at the start's ratios by more than this
#: (relative) is not kept by the ``"joint"`` strategy: the two stages run instead
JOINT_SLACK = 1e-4
#: a joint lap slower than its first stage by less than this (relative: Ipopt's tolerance
#: on the lap, ratios pinned at their bounds) is a tie, and the joint lap is kept
STAGE_TIE = 1e-6
#: QSS grid sizes: the coarse grid (final drive, motor reduction) and the refinement
COARSE_GRID = (25, 15)
REFINE_POINTS = 9  #: points per free axis of each refinement grid
REFINE_ROUNDS = 3  #: refinement grids, each across the neighbour cells of the last best


@dataclass(frozen=True)
class Request:
    """One checked call of :func:`ocp.solve`, the track meshed.

    Attributes
    ----------
    vehicle : Vehicle
        The car, at its own (fixed) ratios.
    track : Track
        The meshed track (zero width already applied if asked).
    free : tuple of str
        Freed ratio paths.
    bounds : dict
        ``{path: (lo, hi)}`` of every ratio (used for the free ones).
    transcription : Transcription
        The transcription.
    options : SolverOptions
        Solver options.
    v_start : float
        Start speed of an open lap (m/s).
    v0 : float or None
        The start speed as given (for the QSS start).
    qstart : str
        QSS start rule matching the lap (``"flying"`` or ``"standing"``).
    recover : bool
        Whether the recovery chain runs on failure.
    energy : bool
        The problem with the energy block.
    budgets : dict
        ``battery_budget``, ``charge_sustaining``, ``fuel_budget`` for the energy problem.
    """

    vehicle: Vehicle
    track: Track
    free: tuple[str, ...]
    bounds: dict[str, tuple[float, float]]
    transcription: Transcription
    options: SolverOptions
    v_start: float
    v0: float | None
    qstart: str
    recover: bool
    energy: bool
    budgets: dict[str, Any]

    @property
    def ratio_args(self) -> tuple[Any, Any]:
        """Final drive and motor reduction as :meth:`OCPProblem.solve` takes them."""
        veh = self.vehicle
        fd = self.bounds["driveline.final_drive"] if "driveline.final_drive" in self.free \
            else veh.driveline.final_drive
        mr = self.bounds["driveline.motor_ratio"] if "driveline.motor_ratio" in self.free \
            else veh.driveline.motor_ratio
        return fd, mr

    @property
    def budget_kw(self) -> dict[str, Any]:
        """Budget keywords of :meth:`OCPProblem.solve` (none without the energy block)."""
        return dict(self.budgets) if self.energy else {}

    def qss_lap(self, fd: float, mr: float, track: Track | None = None) -> LapResult:
        """QSS on the (meshed) centreline at these ratios, with the lap's start.

        Parameters
        ----------
        fd, mr : float
            Final drive and motor reduction (-).
        track : Track, optional
            Another mesh of the track (default the request's).

        Returns
        -------
        LapResult
        """
        veh = self.vehicle.with_({"driveline.final_drive": fd, "driveline.motor_ratio": mr})
        return qss.start_lap(veh, self.track if track is None else track, start=self.qstart,
                             v0=self.v0 if self.v0 else None)


def attempt(strategy: str, res: LapResult) -> dict[str, Any]:
    """Return the log entry of one Ipopt run."""
    return {"strategy": strategy, "status": res.status,
            "iterations": res.stats.get("iterations")}


def _grid_axis(lo: float, hi: float, n: int, free: bool, fixed: float) -> np.ndarray:
    return np.geomspace(lo, hi, n) if free else np.array([fixed])


def _best(T: np.ndarray) -> tuple[int, int] | None:
    if not np.any(np.isfinite(T)):
        return None
    i, j = np.unravel_index(int(np.nanargmin(T)), T.shape)
    return int(i), int(j)


def qss_ratio_start(req: Request, refine: bool) -> tuple[float, float, float]:
    """Best ratios of a QSS grid over the free ratios (lap time, final drive, motor ratio).

    Parameters
    ----------
    req : Request
        The call (its free ratios, bounds and start).
    refine : bool
        Refine the coarse grid's best point by :data:`REFINE_ROUNDS` denser grids across
        its neighbour cells (each lap costs microseconds in the QSS kernel).

    Returns
    -------
    (float, float, float)
        QSS lap time (s, NaN if no ratio completes the lap), final drive, motor reduction.
    """
    veh, tr = req.vehicle, req.track
    fd0, mr0 = veh.driveline.final_drive, veh.driveline.motor_ratio
    ffd = "driveline.final_drive" in req.free
    fmr = "driveline.motor_ratio" in req.free and veh.motor is not None
    (lo_fd, hi_fd), (lo_mr, hi_mr) = (req.bounds["driveline.final_drive"],
                                      req.bounds["driveline.motor_ratio"])
    fds = _grid_axis(lo_fd, hi_fd, COARSE_GRID[0], ffd, fd0)
    mrs = _grid_axis(lo_mr, hi_mr, COARSE_GRID[1], fmr, mr0)
    kw = dict(start=req.qstart, v0=req.v0 if req.v0 else None)
    T = qss.sweep(veh, tr, fds, mrs, **kw)
    ij = _best(T)
    if ij is None:
        return math.nan, fd0, mr0
    t_best, fd_b, mr_b = float(T[ij]), float(fds[ij[0]]), float(mrs[ij[1]])
    if not refine:
        return t_best, fd_b, mr_b
    for _ in range(REFINE_ROUNDS):
        i, j = ij
        axes = []
        for arr, k, on, lo, hi in ((fds, i, ffd, lo_fd, hi_fd), (mrs, j, fmr, lo_mr, hi_mr)):
            if not on or arr.size < 2:
                axes.append(arr[k:k + 1])
                continue
            a = arr[max(k - 1, 0)]
            b = arr[min(k + 1, arr.size - 1)]
            axes.append(np.geomspace(max(a, lo), min(b, hi), REFINE_POINTS))
        fds, mrs = axes
        T = qss.sweep(veh, tr, fds, mrs, **kw)
        ij = _best(T)
        if ij is None:
            break
        if float(T[ij]) < t_best:
            t_best, fd_b, mr_b = float(T[ij]), float(fds[ij[0]]), float(mrs[ij[1]])
    return t_best, fd_b, mr_b


class Strategy:
    """Runs a :class:`Request`: start, stages, recovery (see the module docstring).

    Parameters
    ----------
    req : Request
        The checked call.
    problems : ProblemCache
        Where built problems are kept.
    """

    def __init__(self, req: Request, problems: ProblemCache):
        self.req = req
        self.problems = problems
        self.attempts: list[dict[str, Any]] = []

    def problem(self, track: Track | None = None,
                options: SolverOptions | None = None) -> OCPProblem:
        """Return the built problem for the request's mesh (or ``track``'s).

        Parameters
        ----------
        track : Track, optional
            Another mesh (default the request's).
        options : SolverOptions, optional
            Other options (default the request's).

        Returns
        -------
        OCPProblem
            From the cache, built on first use.
        """
        r = self.req
        tr = r.track if track is None else track
        return self.problems.get(r.vehicle, tr.n, tr.closed, r.transcription,
                                 options or r.options, r.energy)

    def _solve(self, prob: OCPProblem, guess: LapResult, fd: Any = None, mr: Any = None,
               track: Track | None = None) -> LapResult:
        r = self.req
        fd_a, mr_a = r.ratio_args
        return prob.solve(r.track if track is None else track, fd_a if fd is None else fd,
                          mr_a if mr is None else mr, guess, r.v_start, **r.budget_kw)

    # ------------------------------------------------------------------ the start
    def start(self, warm_start: LapResult | None) -> tuple[LapResult | None, str, float]:
        """Return the first guess, its label and the QSS lap at its ratios (s, or NaN).

        Parameters
        ----------
        warm_start : LapResult or None
            A lap given by the caller to start from; None builds the start from QSS.

        Returns
        -------
        tuple
            ``(guess, label, qss_lap_time)``; ``(None, status, nan)`` if no start can be
            had (``status`` says why).
        """
        r = self.req
        if warm_start is not None:
            return warm_start, "given_start", math.nan
        veh = r.vehicle
        if r.free:
            joint = r.options.stages == "joint" and not r.energy
            t_best, fd_g, mr_g = qss_ratio_start(r, refine=joint)
            if not math.isfinite(t_best):
                return None, "infeasible_bounds", math.nan
            veh = veh.with_({"driveline.final_drive": fd_g, "driveline.motor_ratio": mr_g})
        guess = qss.start_lap(veh, r.track, start=r.qstart, v0=r.v0 if r.v0 else None)
        if not guess.success:
            return None, f"infeasible_start: {guess.message}", math.nan
        return guess, "qss_start", guess.lap_time

    # ------------------------------------------------------------------ the stages
    def run(self, guess: LapResult, label: str, t_start_qss: float) -> LapResult:
        """Solve from ``guess``; return the lap (``success`` False if none was found).

        Parameters
        ----------
        guess : LapResult
            First guess (QSS or an earlier lap).
        label : str
            Its label in ``attempts``.
        t_start_qss : float
            QSS lap (s) at the guess's ratios on the centreline; NaN if unknown.
        """
        r = self.req
        prob = self.problem()
        if r.free and not r.energy and r.options.stages == "joint":
            res = self._solve(prob, guess)
            self.attempts.append(attempt("joint_from_qss" if label == "qss_start"
                                         else f"joint_from_{label}", res))
            if res.success and (not math.isfinite(t_start_qss)
                                or res.lap_time <= t_start_qss * (1 + JOINT_SLACK)):
                return res
            # the fallback: the two stages from the same start
            return self._two_stage(prob, guess, label)
        if r.free and not r.energy:
            return self._two_stage(prob, guess, label)
        res = self._solve(prob, guess)
        self.attempts.append(attempt(label, res))
        return self._maybe_recover(prob, res, guess)

    def _two_stage(self, prob: OCPProblem, guess: LapResult, label: str) -> LapResult:
        res = self._stages(prob, guess, label, "")
        if res.success and res.status != "fixed_stage_kept" \
                or not prob.simple_bounds:
            return res
        # with the bounds as variable bounds, the joint run can end at a slower stationary
        # point than the problem with them as constraints finds (paul_ricard_logged,
        # docs/ocp_speed.md session 9): both stages again on that problem, cold, and with
        # the spline's call nodes: the path before issue 15's options (decision 0010)
        alt = replace(self.req.options, simple_bounds=False, warm_start=False,
                      spline_taylor=False)
        again = self._stages(self.problem(options=alt), guess, label,
                             " (bounds as constraints)")
        if again.success and (not res.success or again.lap_time < res.lap_time):
            return again
        return res

    def _stages(self, prob: OCPProblem, guess: LapResult, label: str,
                tag: str) -> LapResult:
        r = self.req
        fd_a, mr_a = r.ratio_args
        p0 = guess.params
        fd0 = float(np.clip(p0.get("final_drive", r.vehicle.driveline.final_drive),
                            *np.atleast_1d(fd_a)[[0, -1]]))
        mr0 = float(np.clip(p0.get("motor_ratio", r.vehicle.driveline.motor_ratio),
                            *np.atleast_1d(mr_a)[[0, -1]]))
        s1 = self._solve(prob, guess, fd0, mr0)
        self.attempts.append(attempt("fixed_ratio_stage" + tag, s1))
        stage1 = s1 if s1.success else None
        start = s1 if s1.success else guess
        res = self._solve(prob, start)
        self.attempts.append(attempt((label if stage1 is None else "joint_from_stage") + tag,
                                     res))
        res = self._maybe_recover(prob, res, start)
        if stage1 is not None and (not res.success
                                   or res.lap_time > stage1.lap_time * (1 + STAGE_TIE)):
            # keep the converged lap at the starting ratios, and say why
            return stage1.replace(
                status="fixed_stage_kept",
                message=(f"the joint solve ({res.status}, {res.lap_time:.3f} s) did not "
                         "improve on the lap at the start's ratios, which is returned"),
                stats={"joint_status": res.status})
        return res

    # ------------------------------------------------------------------ recovery
    def _maybe_recover(self, prob: OCPProblem, res: LapResult, guess: LapResult) -> LapResult:
        r = self.req
        infeasible = res.status == "Infeasible_Problem_Detected"
        if res.success or not r.recover or (r.energy and infeasible):
            return res
        return self._recover(prob, guess) or res

    def _recover(self, prob: OCPProblem, guess: LapResult) -> LapResult | None:
        r = self.req
        # 1. another barrier strategy (on a problem built with those options)
        alt = replace(r.options, mu_strategy="monotone" if r.options.mu_strategy == "adaptive"
                      else "adaptive")
        res = self._solve(self.problem(options=alt), guess)
        self.attempts.append(attempt(f"mu_strategy={alt.mu_strategy}", res))
        if res.success:
            return res
        # 2. QSS at the vehicle's own gearing
        own = qss.start_lap(r.vehicle, r.track, start=r.qstart)
        if own.success and own.params != guess.params:
            res = self._solve(prob, own)
            self.attempts.append(attempt("qss_start_own_gearing", res))
            if res.success:
                return res
        # 3. mesh continuation
        tr = r.track
        m2 = max(10, tr.n // 2)
        coarse_tr = tr.resample(tr.length / (m2 if tr.closed else m2 - 1))
        cres = self._solve(self.problem(coarse_tr), guess, track=coarse_tr)
        if cres.success:
            res = self._solve(prob, cres)
            self.attempts.append(attempt("mesh_continuation", res))
            if res.success:
                return res
        else:
            self.attempts.append({"strategy": "mesh_continuation",
                                  "status": f"coarse: {cres.status}",
                                  "iterations": cres.stats.get("iterations")})
        return None
