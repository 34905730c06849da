"""``ocp.solve``: the minimum-lap-time OCP with QSS warm start and documented recovery.

Recovery when Ipopt fails (each attempt is recorded in ``stats["attempts"]``):

1. the same start with ``mu_strategy = "monotone"``;
2. a fresh QSS start at the vehicle's own gearing (if the first start was elsewhere);
3. mesh continuation: solve on half the mesh, and start the full mesh from that.

A result that did not converge has ``success=False`` and a NaN ``lap_time``.

Energy budgets (``battery_budget``, ``charge_sustaining``, ``fuel_budget``; :mod:`ocp.budget`)
that no lap can meet come back the same way, with status ``"budget_infeasible"``: found up
front where a bound is certain (:func:`budget_screen`), otherwise from Ipopt's own
``Infeasible_Problem_Detected`` (then no recovery is tried: another start cannot make an
infeasible budget feasible). Any other failure with a budget keeps Ipopt's status and says
that the budget may be the cause.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import replace
from typing import Any

import numpy as np

from hybridlap import energy as en
from hybridlap import qss
from hybridlap.errors import InputError
from hybridlap.params import Vehicle
from hybridlap.result import LapResult
from hybridlap.track import Track

from .problem import RATIO_PATHS, OCPProblem, SolverOptions
from .transcription import Transcription, make_transcription

#: default bounds of free ratios: the paper's sweep ranges
DEFAULT_BOUNDS = {"driveline.final_drive": (1.0, 30.0), "driveline.motor_ratio": (1.0, 15.0)}
#: an OCP lap slower than the QSS centreline lap by more than this (relative) is refused
#: (finer gaps are discretisation: about 0.2 % at a 4 m mesh on paper_800m)
SLOWER_THAN_QSS = 1e-2

_CACHE: OrderedDict[tuple, OCPProblem] = OrderedDict()
_CACHE_SIZE = 8


def get_problem(vehicle: Vehicle, n_points: int, closed: bool,
                transcription: str | Transcription = "trapezoidal",
                options: SolverOptions | None = None, energy: bool = False) -> OCPProblem:
    """Return a built problem, reusing one built before for the same structure.

    The structure is everything but the final drive and motor reduction, which every
    solve sets as parameters (the problem's scaling does not depend on them), so a ratio
    sweep builds one problem. ``energy`` selects the problem with the battery and fuel
    block (a different NLP).
    """
    tr = make_transcription(transcription)
    opts = options or SolverOptions()
    canon = _structure(vehicle)
    key = (canon, n_points, closed, repr(tr), repr(opts), bool(energy))
    prob = _CACHE.get(key)
    if prob is None:
        prob = OCPProblem(canon, n_points, closed, tr, opts, energy=bool(energy))
        _CACHE[key] = prob
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    else:
        _CACHE.move_to_end(key)
    return prob


def _structure(vehicle: Vehicle) -> Vehicle:
    """Return the vehicle with its ratios set to 1: what a built problem depends on."""
    over = {"driveline.final_drive": 1.0}
    if vehicle.motor is not None:
        over["driveline.motor_ratio"] = 1.0
    return vehicle.with_(over)


def _fail(status: str, message: str, vehicle: Vehicle, track: Track,
          **stats: Any) -> LapResult:
    return LapResult("ocp", False, status, message, math.nan, {},
                     {"final_drive": vehicle.driveline.final_drive,
                      "motor_ratio": vehicle.driveline.motor_ratio}, dict(stats),
                     track_name=track.name, vehicle_name=vehicle.name)


INFEASIBLE = "budget_infeasible"  #: status of a budget no lap can meet
#: the steps of a solve that are not recovery (``stats["attempts"]``)
_PLAIN_STEPS = ("qss_start", "given_start", "fixed_ratio_stage", "joint_from_stage",
                "budget_from_no_budget")


def _check_budgets(vehicle: Vehicle, battery_budget: float | None, charge_sustaining: bool,
                   fuel_budget: float | None) -> bool:
    """Validate the budget arguments; return whether any is given (the energy problem)."""
    if battery_budget is not None:
        if not isinstance(battery_budget, int | float) or math.isnan(battery_budget):
            raise InputError(f"battery budget must be a number of J, got {battery_budget!r}",
                             where="battery_budget")
        if charge_sustaining:
            raise InputError("give either a battery budget or charge-sustaining, not both",
                             where="battery_budget")
    if fuel_budget is not None:
        if not isinstance(fuel_budget, int | float) or math.isnan(fuel_budget) \
                or fuel_budget < 0:
            raise InputError(f"fuel budget must be a mass >= 0 (kg), got {fuel_budget!r}",
                             where="fuel_budget")
    # unlimited budgets are no budget: the problem without the energy block
    energy = (battery_budget is not None and not math.isinf(battery_budget)) \
        or bool(charge_sustaining) or (fuel_budget is not None and not math.isinf(fuel_budget))
    if energy and vehicle.motor is not None and vehicle.battery is None:
        raise InputError("an energy budget needs the vehicle's [battery] section",
                         vehicle.name, "battery")
    return energy


def budget_screen(vehicle: Vehicle, battery_budget: float | None, charge_sustaining: bool,
                  fuel_budget: float | None, length: float | None = None,
                  ratios: tuple[float, float] | None = None, v0: float = 0.0) -> str | None:
    """Return why no lap can meet the budgets, where that is certain up front (else None).

    Certain bounds only (anything else is left to Ipopt):

    * the net battery energy cannot be below minus the usable window
      (:func:`hybridlap.energy.usable_energy`): the store cannot take more;
    * without regeneration (no motor, or ``driveline.regen`` false) nothing charges the
      battery, so the net is at least the auxiliary load times the lap time: a negative
      budget is infeasible, and so is a zero (or charge-sustaining) one with an
      auxiliary load;
    * a car without a motor needs fuel: a zero fuel budget is infeasible;
    * without load-point shifting only braking charges the battery, and a lap of the
      given ``length`` can brake back at most :func:`hybridlap.energy.regen_bound`, while
      the auxiliary load draws for at least ``length / speed_bound``: a budget below
      the difference is infeasible (so is a charge-sustaining lap whose regeneration
      cannot cover the load).

    Parameters
    ----------
    vehicle : Vehicle
        The car.
    battery_budget : float or None
        Cap on the lap's net battery energy (J).
    charge_sustaining : bool
        Net battery energy 0.
    fuel_budget : float or None
        Cap on the lap's fuel (kg).
    length : float, optional
        Lap length (m), for the regeneration bound (skipped without it).
    ratios : (float, float), optional
        Fixed final drive and motor reduction; ``None``: free (the bound then holds for
        any ratio).
    v0 : float
        Start speed of an open lap (m/s).
    """
    b = 0.0 if charge_sustaining else battery_budget
    what = "a charge-sustaining lap" if charge_sustaining else (
        f"a battery budget of {b / 1e3:.3f} kJ" if b is not None else "")
    if b is not None and math.isfinite(b):
        usable = en.usable_energy(vehicle.battery)
        if b < -usable:
            return (f"{what} is infeasible: it asks the battery to take "
                    f"{-b / 1e3:.1f} kJ, more than its usable window of {usable / 1e3:.1f} kJ")
        regen = vehicle.motor is not None and vehicle.driveline.regen
        aux = vehicle.battery.aux_power if vehicle.battery is not None else 0.0
        if not regen and (b < 0 or (b <= 0 and aux > 0)):
            why = "no motor" if vehicle.motor is None else "regeneration off"
            return (f"{what} is infeasible: with {why} nothing charges the battery, so the "
                    f"lap's net energy is at least the auxiliary load ({aux:g} W) times the "
                    "lap time" + (" (> 0)" if aux > 0 else " (>= 0)"))
        if regen and length is not None and (b < 0 or aux > 0):
            fd, mr = ratios if ratios is not None else (None, None)
            most = en.regen_bound(vehicle, length, fd, mr, v0)
            # the auxiliary load runs for at least the lap at the car's speed bound
            vmax = en.speed_bound(vehicle)
            least = aux * length / vmax if aux > 0 and math.isfinite(vmax) else 0.0
            if b < least - most:
                return (f"{what} is infeasible: without load-point shifting only braking "
                        f"charges the battery, and braking on this {length:.0f} m lap can "
                        f"put at most {most / 1e3:.1f} kJ into it "
                        "(hybridlap.energy.regen_bound: the largest engine and regeneration "
                        "forces, drag ignored)"
                        + (f", while the auxiliary load ({aux:g} W) takes at least "
                           f"{least / 1e3:.1f} kJ in the shortest possible lap"
                           if least > 0 else ""))
    if fuel_budget is not None and fuel_budget <= 0 and vehicle.motor is None \
            and vehicle.engine is not None:
        return "a zero fuel budget is infeasible: the car has no motor to drive without fuel"
    return None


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
          verbose: bool = False, battery_budget: float | None = None,
          charge_sustaining: bool = False, fuel_budget: float | None = None) -> LapResult:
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
    battery_budget : float, optional
        Cap on the lap's net battery energy (J; used minus regenerated, internal loss
        included); ``None`` or ``inf``: unlimited. Negative: the lap must charge the
        battery by that much.
    charge_sustaining : bool
        Net battery energy 0 over the lap (not with ``battery_budget``).
    fuel_budget : float, optional
        Cap on the lap's fuel (kg, >= 0).

    Any finite budget builds the problem with the energy block (:mod:`ocp.budget`); the
    engine may then not charge the battery through the motor unless
    ``driveline.load_point_shifting`` is set. Unlimited (``inf``) budgets are no budget:
    the lap is the one without the block.

    Returns
    -------
    LapResult
        ``solver="ocp"``; channels include ``n``, ``xi``, ``x``, ``y``, ``psi`` and the
        battery and fuel channels; ``params`` the (optimised) ratios; ``stats``
        iterations, times, attempts, ``qss_lap_time_s`` (QSS on the centreline at the
        same ratios) and the energy totals (:data:`hybridlap.energy.TOTALS`). A budget
        no lap can meet: ``success`` False, status ``"budget_infeasible"``, NaN lap time.
    """
    free = tuple(free)
    energy = _check_budgets(vehicle, battery_budget, charge_sustaining, fuel_budget)
    budgets = {"battery_budget": battery_budget, "charge_sustaining": bool(charge_sustaining),
               "fuel_budget": fuel_budget}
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
    if energy:
        fixed = None if free else (vehicle.driveline.final_drive,
                                   vehicle.driveline.motor_ratio)
        why = budget_screen(vehicle, battery_budget, charge_sustaining, fuel_budget,
                            track.length, fixed, 0.0 if v0 is None else float(v0))
        if why is not None:
            return _fail(INFEASIBLE, why, vehicle, track, **_budget_stats(budgets),
                         screened=True)
    attempts: list[dict[str, Any]] = []
    start_label = "qss_start" if warm_start is None else "given_start"
    if energy and warm_start is None:
        # the lap without a budget first (its racing line and gearing): from there the
        # budgeted solve took 103 Ipopt iterations at 115 kJ on paper_800m with width,
        # against 466 from the QSS start, and found the faster lap (38.963 against 39.012 s)
        base = solve(vehicle, track, free, transcription, width=True, ds=None, bounds=bounds,
                     start=start, v0=v0, options=options, recover=recover)
        attempts.extend({**a, "strategy": f"no_budget:{a['strategy']}"}
                        for a in base.stats.get("attempts", []))
        if base.success:
            warm_start = base
            start_label = "budget_from_no_budget"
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
    prob = get_problem(vehicle, track.n, track.closed, transcription, options, energy)
    kw = dict(battery_budget=battery_budget, charge_sustaining=charge_sustaining,
              fuel_budget=fuel_budget) if energy else {}
    stage1 = None
    if free and not energy:
        # two stages: the lap at the start's ratios, then the ratios released from it; the
        # converged lap is a far better start than QSS, and the joint solve can only be
        # kept if it is no slower than it (the local-minimum trap of DESIGN.md)
        p0 = warm_start.params
        fd0 = p0.get("final_drive", vehicle.driveline.final_drive)
        mr0 = p0.get("motor_ratio", vehicle.driveline.motor_ratio)
        fd0 = float(np.clip(fd0, *np.atleast_1d(fd_arg)[[0, -1]]))
        mr0 = float(np.clip(mr0, *np.atleast_1d(mr_arg)[[0, -1]]))
        s1 = prob.solve(track, fd0, mr0, warm_start, v_start)
        attempts.append({"strategy": "fixed_ratio_stage", "status": s1.status,
                         "iterations": s1.stats.get("iterations")})
        if s1.success:
            stage1, warm_start = s1, s1
    res = prob.solve(track, fd_arg, mr_arg, warm_start, v_start, **kw)
    attempts.append({"strategy": start_label if stage1 is None else "joint_from_stage",
                     "status": res.status, "iterations": res.stats.get("iterations")})
    ipopt_infeasible = res.status == "Infeasible_Problem_Detected"
    if not res.success and recover and not (energy and ipopt_infeasible):
        res = _recover(prob, vehicle, track, fd_arg, mr_arg, warm_start, v_start, options,
                       transcription, qstart, attempts, kw) or res
    if stage1 is not None and (not res.success or res.lap_time > stage1.lap_time):
        # keep the converged lap at the starting ratios, and say why
        joint = res
        res = stage1
        res.status = "fixed_stage_kept"
        res.message = (f"the joint solve ({joint.status}, {joint.lap_time:.3f} s) did not "
                       f"improve on the lap at the start's ratios, which is returned")
        res.stats["joint_status"] = joint.status
    res.stats["attempts"] = attempts
    res.stats["recovered"] = res.success and any(
        a["strategy"].removeprefix("no_budget:") not in _PLAIN_STEPS for a in attempts)
    res.stats["iterations_total"] = sum(int(a["iterations"] or 0) for a in attempts)
    res.stats["build_time_s"] = prob.build_time
    if res.success:
        fd, mr = res.params["final_drive"], res.params["motor_ratio"]
        q = qss.solve(vehicle.with_({"driveline.final_drive": fd,
                                     "driveline.motor_ratio": mr}), track, start=qstart,
                      v0=v0 if v0 else None)
        res.stats["qss_lap_time_s"] = q.lap_time
        if not energy and q.success and res.lap_time > q.lap_time * (1 + SLOWER_THAN_QSS):
            # the QSS centreline lap is feasible here, so a slower "optimum" is a spurious
            # stationary point (e.g. a crawling lap), not a lap time
            res.success = False
            res.message = (f"Ipopt stopped at a point {res.lap_time:.3f} s slower than the "
                           f"QSS centreline lap at the same ratios ({q.lap_time:.3f} s): "
                           "a spurious local optimum, not a lap time")
            res.status = "slower_than_qss"
            res.stats["spurious_lap_time_s"] = res.lap_time
            res.lap_time = math.nan
    res.stats["free"] = ",".join(free)
    res.stats["width"] = bool(width)
    if energy:
        res.stats.update(_budget_stats(budgets))
        if not res.success:
            if ipopt_infeasible:
                res.status = INFEASIBLE
                res.message = (f"Ipopt found no lap that meets the budget "
                               f"({_describe(budgets)}): Infeasible_Problem_Detected")
            else:
                res.message = (f"{res.message} (with the budget {_describe(budgets)}, "
                               "which may be infeasible)")
    return res


def _budget_stats(budgets: dict[str, Any]) -> dict[str, Any]:
    b, f = budgets["battery_budget"], budgets["fuel_budget"]
    return {"battery_budget_j": math.inf if b is None else float(b),
            "charge_sustaining": budgets["charge_sustaining"],
            "fuel_budget_kg": math.inf if f is None else float(f)}


def _describe(budgets: dict[str, Any]) -> str:
    parts = []
    if budgets["charge_sustaining"]:
        parts.append("charge-sustaining")
    elif budgets["battery_budget"] is not None:
        parts.append(f"battery {budgets['battery_budget'] / 1e3:.3f} kJ")
    if budgets["fuel_budget"] is not None:
        parts.append(f"fuel {budgets['fuel_budget'] * 1e3:.2f} g")
    return ", ".join(parts)


def _recover(prob: OCPProblem, vehicle: Vehicle, track: Track, fd_arg: Any, mr_arg: Any,
             guess: LapResult, v_start: float, options: SolverOptions,
             transcription: Any, qstart: str, attempts: list,
             kw: dict[str, Any]) -> LapResult | None:
    # 1. another barrier strategy
    alt = replace(options, mu_strategy="monotone" if options.mu_strategy == "adaptive"
                  else "adaptive")
    prob.set_solver_options(alt)
    try:
        res = prob.solve(track, fd_arg, mr_arg, guess, v_start, **kw)
    finally:
        prob.set_solver_options(options)
    attempts.append({"strategy": f"mu_strategy={alt.mu_strategy}", "status": res.status,
                     "iterations": res.stats.get("iterations")})
    if res.success:
        return res
    # 2. QSS at the vehicle's own gearing
    own = qss.solve(vehicle, track, start=qstart)
    if own.success and own.params != guess.params:
        res = prob.solve(track, fd_arg, mr_arg, own, v_start, **kw)
        attempts.append({"strategy": "qss_start_own_gearing", "status": res.status,
                         "iterations": res.stats.get("iterations")})
        if res.success:
            return res
    # 3. mesh continuation
    m2 = max(10, track.n // 2)
    coarse_tr = track.resample(track.length / (m2 if track.closed else m2 - 1))
    coarse = get_problem(vehicle, coarse_tr.n, track.closed, transcription, options,
                         bool(kw))
    cres = coarse.solve(coarse_tr, fd_arg, mr_arg, guess, v_start, **kw)
    if cres.success:
        res = prob.solve(track, fd_arg, mr_arg, cres, v_start, **kw)
        attempts.append({"strategy": "mesh_continuation", "status": res.status,
                         "iterations": res.stats.get("iterations")})
        if res.success:
            return res
    else:
        attempts.append({"strategy": "mesh_continuation", "status": f"coarse: {cres.status}",
                         "iterations": cres.stats.get("iterations")})
    return None
