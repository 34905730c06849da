"""``ocp.solve``: the minimum-lap-time OCP with QSS warm start and documented recovery.

Recovery when Ipopt fails (each attempt is recorded in ``stats["attempts"]``):

1. the same start with ``mu_strategy = "monotone"``;
2. a fresh QSS start at the vehicle's own gearing (if the first start was elsewhere);
3. mesh continuation: solve on half the mesh, and start the full mesh from that.

A result that did not converge has ``success=False`` and a NaN ``lap_time``.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import replace
from typing import Any

import numpy as np

import qss
from hybridlap.errors import InputError
from hybridlap.params import Vehicle
from hybridlap.result import LapResult
from hybridlap.track import Track

from .problem import RATIO_PATHS, OCPProblem, SolverOptions
from .transcription import Transcription, make_transcription

#: default bounds of free ratios: the paper's sweep ranges
DEFAULT_BOUNDS = {"driveline.final_drive": (1.0, 30.0), "driveline.motor_ratio": (1.0, 15.0)}

_CACHE: OrderedDict[tuple, OCPProblem] = OrderedDict()
_CACHE_SIZE = 4


def get_problem(vehicle: Vehicle, n_points: int, closed: bool,
                transcription: str | Transcription = "trapezoidal",
                options: SolverOptions | None = None) -> OCPProblem:
    """Return a built problem, reusing one built before for the same structure."""
    tr = make_transcription(transcription)
    opts = options or SolverOptions()
    key = (id(vehicle), vehicle, n_points, closed, repr(tr), repr(opts))
    prob = _CACHE.get(key)
    if prob is None:
        prob = OCPProblem(vehicle, n_points, closed, tr, opts)
        _CACHE[key] = prob
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    else:
        _CACHE.move_to_end(key)
    return prob


def _fail(status: str, message: str, vehicle: Vehicle, track: Track,
          **stats: Any) -> LapResult:
    return LapResult("ocp", False, status, message, math.nan, {},
                     {"final_drive": vehicle.driveline.final_drive,
                      "motor_ratio": vehicle.driveline.motor_ratio}, dict(stats),
                     track_name=track.name, vehicle_name=vehicle.name)


def _coarse_grid_start(vehicle: Vehicle, track: Track, free: tuple[str, ...],
                       bounds: dict[str, tuple[float, float]], start: str) -> tuple[float, float,
                                                                                     float]:
    """Best point of a coarse QSS grid over the free ratios (DESIGN.md local-minimum trap)."""
    fd0, mr0 = vehicle.driveline.final_drive, vehicle.driveline.motor_ratio
    lo_fd, hi_fd = bounds["driveline.final_drive"]
    lo_mr, hi_mr = bounds["driveline.motor_ratio"]
    fds = np.geomspace(lo_fd, hi_fd, 25) if "driveline.final_drive" in free else np.array([fd0])
    has_motor = vehicle.motor is not None
    mrs = np.geomspace(lo_mr, hi_mr, 15) if ("driveline.motor_ratio" in free and has_motor) \
        else np.array([mr0])
    T = qss.sweep(vehicle, track, fds, mrs, start=start)
    if not np.any(np.isfinite(T)):
        return math.nan, fd0, mr0
    i, j = np.unravel_index(np.nanargmin(T), T.shape)
    return float(T[i, j]), float(fds[i]), float(mrs[j])


def solve(vehicle: Vehicle, track: Track, free: tuple[str, ...] | list[str] = (),
          transcription: str | Transcription = "trapezoidal",
          warm_start: LapResult | None = None, width: bool = True, n: int | None = None,
          ds: float | None = 1.0, bounds: dict[str, tuple[float, float]] | None = None,
          start: str = "flying", v0: float | None = None,
          options: SolverOptions | None = None, recover: bool = True,
          verbose: bool = False) -> LapResult:
    """Minimum-lap-time optimal control of the car on the track.

    Parameters
    ----------
    vehicle : Vehicle
        The car; fixed ratios are taken from it.
    track : Track
        The circuit.
    free : sequence of str
        Parameters to optimise with the lap: any of ``"driveline.final_drive"``,
        ``"driveline.motor_ratio"``.
    transcription : str or Transcription
        ``"trapezoidal"`` (default), ``"radau"`` (degree 3) or an instance.
    warm_start : LapResult, optional
        Initial guess. Default: QSS, at the best point of a coarse QSS grid over the
        free ratios.
    width : bool
        Use the track's width (racing line); False pins the car to the centreline.
    n, ds : int or float, optional
        Mesh: ``n`` points, or spacing ``ds`` (m, default 1).
    bounds : dict, optional
        ``{path: (lo, hi)}`` for free ratios; default :data:`DEFAULT_BOUNDS`.
    start : {"flying", "standing"}
        Closed flying lap (periodic), or an open lap from ``v0`` (default 0 m/s).
    options : SolverOptions, optional
        Ipopt options; ``verbose`` turns on Ipopt's output.
    recover : bool
        Try the documented recovery steps when Ipopt fails.

    Returns
    -------
    LapResult
        ``solver="ocp"``; channels include ``n``, ``xi``, ``x``, ``y``, ``psi``;
        ``params`` the (optimised) ratios; ``stats`` iterations, times, attempts and
        ``qss_lap_time_s`` (QSS on the centreline at the same ratios).
    """
    free = tuple(free)
    for f in free:
        if f not in RATIO_PATHS:
            raise InputError(f"cannot free {f!r}; expected any of {', '.join(RATIO_PATHS)}",
                             where="free")
    if "driveline.motor_ratio" in free and vehicle.motor is None:
        free = tuple(f for f in free if f != "driveline.motor_ratio")
    bnd = dict(DEFAULT_BOUNDS)
    for k, (lo, hi) in (bounds or {}).items():
        if k not in RATIO_PATHS:
            raise InputError(f"unknown bound {k!r}; expected {', '.join(RATIO_PATHS)}",
                             where="bounds")
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
            raise InputError(f"bounds for {k} must satisfy 0 < lo <= hi, got ({lo}, {hi})",
                             where="bounds")
        bnd[k] = (float(lo), float(hi))
    if start not in ("flying", "standing"):
        raise InputError(f"OCP start must be 'flying' or 'standing', got {start!r}",
                         where="start")
    if start == "flying" and not track.closed:
        raise InputError("a flying lap needs a closed track; use start='standing'",
                         track.source or track.name, "start")
    if options is None:
        options = SolverOptions(verbose=verbose)
    if start == "standing" and options.tol > 1e-10:
        # at a standing start the launch node's controls can stop at a spurious stationary
        # point under the default tolerance (engine off at v = 0); a tighter one avoids it
        options = replace(options, tol=1e-10, acceptable_tol=1e-10)
    if n is not None:
        if n < 10:
            raise InputError(f"mesh needs at least 10 points, got {n}", where="n")
        track = track.resample(track.length / (n if track.closed else n - 1))
    elif ds is not None:
        track = track.resample(ds)
    if not width:
        half = 0.5 * vehicle.width
        track = track.with_width(half, half)
    if np.any(track.w_left + track.w_right < vehicle.width - 1e-9):
        i = int(np.argmin(track.w_left + track.w_right))
        return _fail("infeasible_width",
                     f"the car ({vehicle.width:.2f} m wide) is wider than the track "
                     f"({track.w_left[i] + track.w_right[i]:.2f} m at s = {track.s[i]:.1f} m)",
                     vehicle, track)
    qstart = "flying" if track.closed else "standing"
    # ---- warm start
    if warm_start is None:
        if free:
            t_best, fd_g, mr_g = _coarse_grid_start(vehicle, track, free, bnd, qstart)
            if not math.isfinite(t_best):
                return _fail("infeasible_bounds", "no ratio within the bounds gives a "
                             "feasible QSS lap (the car cannot move or finish)", vehicle, track)
            guess_veh = vehicle.with_({"driveline.final_drive": fd_g,
                                       "driveline.motor_ratio": mr_g})
        else:
            guess_veh = vehicle
        warm_start = qss.solve(guess_veh, track, start=qstart, v0=v0 if v0 else None)
        if not warm_start.success:
            return _fail("infeasible_start", f"QSS warm start failed: {warm_start.message}",
                         vehicle, track)
    fd_arg: Any = bnd["driveline.final_drive"] if "driveline.final_drive" in free \
        else vehicle.driveline.final_drive
    mr_arg: Any = bnd["driveline.motor_ratio"] if "driveline.motor_ratio" in free \
        else vehicle.driveline.motor_ratio
    v_start = 0.0 if v0 is None else float(v0)
    prob = get_problem(vehicle, track.n, track.closed, transcription, options)
    attempts: list[dict[str, Any]] = []
    res = prob.solve(track, fd_arg, mr_arg, warm_start, v_start)
    attempts.append({"strategy": "qss_start", "status": res.status,
                     "iterations": res.stats.get("iterations")})
    if not res.success and recover:
        res = _recover(prob, vehicle, track, fd_arg, mr_arg, warm_start, v_start, options,
                       transcription, qstart, attempts) or res
    res.stats["attempts"] = attempts
    res.stats["recovered"] = res.success and len(attempts) > 1
    res.stats["build_time_s"] = prob.build_time
    if res.success:
        fd, mr = res.params["final_drive"], res.params["motor_ratio"]
        q = qss.solve(vehicle.with_({"driveline.final_drive": fd,
                                     "driveline.motor_ratio": mr}), track, start=qstart,
                      v0=v0 if v0 else None)
        res.stats["qss_lap_time_s"] = q.lap_time
    res.stats["free"] = ",".join(free)
    res.stats["width"] = bool(width)
    return res


def _recover(prob: OCPProblem, vehicle: Vehicle, track: Track, fd_arg: Any, mr_arg: Any,
             guess: LapResult, v_start: float, options: SolverOptions,
             transcription: Any, qstart: str, attempts: list) -> LapResult | None:
    # 1. another barrier strategy
    alt = replace(options, mu_strategy="monotone" if options.mu_strategy == "adaptive"
                  else "adaptive")
    prob.set_solver_options(alt)
    try:
        res = prob.solve(track, fd_arg, mr_arg, guess, v_start)
    finally:
        prob.set_solver_options(options)
    attempts.append({"strategy": f"mu_strategy={alt.mu_strategy}", "status": res.status,
                     "iterations": res.stats.get("iterations")})
    if res.success:
        return res
    # 2. QSS at the vehicle's own gearing
    own = qss.solve(vehicle, track, start=qstart)
    if own.success and own.params != guess.params:
        res = prob.solve(track, fd_arg, mr_arg, own, v_start)
        attempts.append({"strategy": "qss_start_own_gearing", "status": res.status,
                         "iterations": res.stats.get("iterations")})
        if res.success:
            return res
    # 3. mesh continuation
    m2 = max(10, track.n // 2)
    coarse_tr = track.resample(track.length / (m2 if track.closed else m2 - 1))
    coarse = get_problem(vehicle, coarse_tr.n, track.closed, transcription, options)
    cres = coarse.solve(coarse_tr, fd_arg, mr_arg, guess, v_start)
    if cres.success:
        res = prob.solve(track, fd_arg, mr_arg, cres, v_start)
        attempts.append({"strategy": "mesh_continuation", "status": res.status,
                         "iterations": res.stats.get("iterations")})
        if res.success:
            return res
    else:
        attempts.append({"strategy": "mesh_continuation", "status": f"coarse: {cres.status}",
                         "iterations": cres.stats.get("iterations")})
    return None
