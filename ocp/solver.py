"""``ocp.solve``: the minimum-lap-time OCP, the thin public call.

The call checks its arguments, meshes the track and screens energy budgets; the problem
is built (and kept) by :class:`~ocp.cache.ProblemCache`; the start, the stages and the
recovery chain are :class:`~ocp.strategy.Strategy`'s (each Ipopt run is recorded in
``stats["attempts"]``). A result that did not converge has ``success=False`` and a NaN
``lap_time``; a Ctrl-C (SIGINT) during a solve raises ``KeyboardInterrupt`` at once,
without recovery.

Energy budgets (``battery_budget``, ``charge_sustaining``, ``fuel_budget``; :mod:`ocp.budget`)
that no lap can meet come back the same way, with status ``"budget_infeasible"``: found up
front where a bound is certain (:func:`budget_screen`), otherwise from Ipopt's own
``Infeasible_Problem_Detected`` (then no recovery is tried: another start cannot make an
infeasible budget feasible). Any other failure with a budget keeps Ipopt's status and says
that the budget may be the cause.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from hybridlap import energy as en
from hybridlap.errors import InputError
from hybridlap.params import RATIO_ALIASES, RATIO_PATHS, Vehicle
from hybridlap.result import LapResult, capped_note, capped_share
from hybridlap.track import Track

from .cache import PROBLEMS, ProblemCache, structure
from .problem import OCPProblem, SolverOptions
from .strategy import Request, Strategy
from .transcription import Transcription, make_transcription

#: default bounds of free ratios: the paper's sweep ranges
DEFAULT_BOUNDS = {"driveline.final_drive": (1.0, 30.0), "driveline.motor_ratio": (1.0, 15.0)}
#: an OCP lap slower than the QSS centreline lap by more than this (relative) is refused
#: (finer gaps are discretisation: about 0.2 % at a 4 m mesh on paper_800m)
SLOWER_THAN_QSS = 1e-2



def get_problem(vehicle: Vehicle, n_points: int, closed: bool,
                transcription: str | Transcription = "trapezoidal",
                options: SolverOptions | None = None, energy: bool = False,
                cache: ProblemCache | None = None) -> OCPProblem:
    """Return a built problem, reusing one built before for the same structure.

    The structure is everything but the final drive and motor reduction, which every
    solve sets as parameters (:class:`ocp.cache.ProblemKey`), so a ratio sweep builds one
    problem. ``energy`` selects the problem with the battery and fuel block.

    Parameters
    ----------
    vehicle : Vehicle
        The car.
    n_points : int
        Mesh nodes.
    closed : bool
        Periodic lap or open lap.
    transcription : str or Transcription
        As :func:`~ocp.transcription.make_transcription`.
    options : SolverOptions, optional
        Solver options.
    energy : bool
        With the energy block.
    cache : ProblemCache, optional
        Default: the process's :data:`ocp.cache.PROBLEMS`.
    """
    return (PROBLEMS if cache is None else cache).get(vehicle, n_points, closed,
                                                      transcription, options, energy)


_structure = structure  # the name used before the cache module


def options_for(options: SolverOptions, free: tuple[str, ...] | list[str]) -> SolverOptions:
    """Return the options :func:`solve` builds its problem with, for these free ratios.

    Where a ratio is free, ``None`` ("auto") in ``total_force`` and ``cap_rows`` is off:
    with one force the joint run ended in a slower local optimum of the ratios
    (decision 0011), and with the caps' approach rows the free-ratio table took 1.16x
    more CPU and ``paper_800m`` ended in the slower of its two optima (decision 0012).

    Parameters
    ----------
    options : SolverOptions
        As given.
    free : sequence of str
        The freed ratios.
    """
    if not free:
        return options
    return replace(options,
                   total_force=False if options.total_force is None else options.total_force,
                   cap_rows=False if options.cap_rows is None else options.cap_rows)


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
        if not isinstance(battery_budget, int | float) or math.isnan(battery_budget) \
                or battery_budget == -math.inf:
            raise InputError("battery budget must be a number of J (inf for none), got "
                             f"{battery_budget!r}", where="battery_budget")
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
    v0 : float
        Start speed (m/s) of an open lap.
    options : SolverOptions, optional
        Ipopt options.
    verbose : bool
        Show Ipopt's output (as ``options.verbose``).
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
    if warm_start is not None and (not isinstance(warm_start, LapResult) or not all(
            k in warm_start.channels and np.size(warm_start.channels[k]) >= 2
            for k in ("s", "v"))):
        what = (f"of type {type(warm_start).__name__}" if not isinstance(warm_start, LapResult)
                else f"a lap without a path (status {warm_start.status!r})")
        raise InputError(f"warm_start is {what}; expected a LapResult with its channels "
                         "(s, v along the track: a QSS or OCP lap, converged or not)",
                         where="warm_start")
    req = _request(vehicle, track, free, transcription, width, n, ds, bounds, start, v0,
                   options, verbose, recover, battery_budget, charge_sustaining, fuel_budget)
    if isinstance(req, LapResult):
        return req
    attempts: list[dict[str, Any]] = []
    start_label = "qss_start" if warm_start is None else "given_start"
    if req.energy and warm_start is None:
        # the lap without a budget first (its racing line and gearing): a far better
        # start than QSS for the budgeted solve (docs/decisions/0005); solved with the
        # energy problem's simple bounds and warm starts, from which lap the budgeted
        # solve was measured (0009)
        base = solve(vehicle, req.track, free, req.transcription, width=True, ds=None,
                     bounds=bounds, start=start, v0=v0,
                     options=req.options.resolved(energy=True), recover=recover)
        attempts.extend({**a, "strategy": f"no_budget:{a['strategy']}"}
                        for a in base.stats.get("attempts", []))
        if base.success:
            warm_start = base
            start_label = "budget_from_no_budget"
    strat = Strategy(req, PROBLEMS)
    guess, label, t_qss = strat.start(warm_start)
    if guess is None:
        if label == "infeasible_bounds":
            return _fail(label, "no ratio within the bounds gives a feasible QSS lap (the "
                         "car cannot move or finish)", vehicle, req.track)
        return _fail("infeasible_start", f"QSS warm start failed: "
                     f"{label.split(': ', 1)[-1]}", vehicle, req.track)
    if label != "qss_start":
        label = start_label
    strat.attempts = attempts
    res = strat.run(guess, label, t_qss)
    return _finish(req, res, strat, width)


def _ipopt_tol(options: SolverOptions) -> float:
    """Return the tolerance Ipopt gets (``tol``, or a ``tol`` in ``extra``)."""
    return float(options.casadi()["ipopt.tol"])


def _ratio_path(name: Any) -> Any:
    """``"final_drive"`` as ``--free`` spells it -> ``"driveline.final_drive"``."""
    return RATIO_ALIASES.get(name, name) if isinstance(name, str) else name


def _request(vehicle: Vehicle, track: Track, free: Any, transcription: Any, width: bool,
             n: int | None, ds: float | None, bounds: Any, start: str, v0: float | None,
             options: SolverOptions | None, verbose: bool, recover: bool,
             battery_budget: float | None, charge_sustaining: bool,
             fuel_budget: float | None) -> Request | LapResult:
    """Check the arguments of :func:`solve` and mesh the track (or return the failure)."""
    given = (free,) if isinstance(free, str) else tuple(free)
    energy = _check_budgets(vehicle, battery_budget, charge_sustaining, fuel_budget)
    budgets = {"battery_budget": battery_budget, "charge_sustaining": bool(charge_sustaining),
               "fuel_budget": fuel_budget}
    for f in given:
        if _ratio_path(f) not in RATIO_PATHS:
            raise InputError(f"cannot free {f!r}; expected any of {', '.join(RATIO_PATHS)} "
                             "(or final_drive, motor_ratio)", where="free")
    free = tuple(_ratio_path(f) for f in given)
    if "driveline.motor_ratio" in free and vehicle.motor is None:
        free = tuple(f for f in free if f != "driveline.motor_ratio")
    bnd = dict(DEFAULT_BOUNDS)
    for given, pair in (bounds or {}).items():
        k = _ratio_path(given)
        if k not in RATIO_PATHS:
            raise InputError(f"unknown bound {given!r}; expected {', '.join(RATIO_PATHS)}",
                             where="bounds")
        if isinstance(pair, str | bytes) or np.ndim(pair) != 1 or len(pair) != 2 or any(
                isinstance(x, bool | np.bool_)
                or not isinstance(x, int | float | np.integer | np.floating) for x in pair):
            raise InputError(f"bounds for {given!r} must be a pair (lo, hi) of numbers, got "
                             f"{pair!r}", where="bounds")
        lo, hi = float(pair[0]), float(pair[1])
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
            raise InputError(f"bounds for {given!r} must satisfy 0 < lo <= hi, got ({lo}, "
                             f"{hi})", where="bounds")
        bnd[k] = (float(lo), float(hi))
    if start not in ("flying", "standing"):
        raise InputError(f"OCP start must be 'flying' or 'standing', got {start!r}",
                         where="start")
    if start == "flying" and not track.closed:
        raise InputError("a flying lap needs a closed track; use start='standing'",
                         track.source or track.name, "start")
    if options is None:
        options = SolverOptions(verbose=verbose)
    elif not isinstance(options, SolverOptions):
        raise InputError(f"options must be a SolverOptions, got {type(options).__name__} "
                         "(SolverOptions.from_dict reads a dict)", where="options")
    if start == "standing" and options.tol > 1e-10:
        # at a standing start the launch node's controls can stop at a spurious stationary
        # point under the default tolerance (engine off at v = 0); a tighter one avoids it
        options = replace(options, tol=1e-10, acceptable_tol=1e-10)
    if n is not None:
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 10:
            raise InputError(f"mesh needs a whole number of at least 10 points, got {n!r}",
                             where="n")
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
    if energy:
        fixed = None if free else (vehicle.driveline.final_drive,
                                   vehicle.driveline.motor_ratio)
        why = budget_screen(vehicle, battery_budget, charge_sustaining, fuel_budget,
                            track.length, fixed, 0.0 if v0 is None else float(v0))
        if why is not None:
            return _fail(INFEASIBLE, why, vehicle, track, **_budget_stats(budgets),
                         screened=True)
    options = options_for(options, free)
    return Request(vehicle, track, free, bnd, make_transcription(transcription), options,
                   0.0 if v0 is None else float(v0), v0,
                   "flying" if track.closed else "standing", bool(recover), energy, budgets)


def _finish(req: Request, res: LapResult, strat: Strategy, width: bool) -> LapResult:
    """Apply the checks and stats every lap gets: the QSS comparison, attempts, budgets."""
    attempts = strat.attempts
    stats: dict[str, Any] = {
        "attempts": attempts,
        "recovered": res.success and any(
            a["strategy"].removeprefix("no_budget:") not in _PLAIN_STEPS for a in attempts),
        "iterations_total": sum(int(a["iterations"] or 0) for a in attempts),
        "build_time_s": res.stats.get("build_time_s", 0.0),
        "stages": req.options.stages if req.free and not req.energy else "one",
        "free": ",".join(req.free), "width": bool(width),
        # the tolerance solved to (a standing start tightens the options' to 1e-10; a
        # ``tol`` in ``extra`` is what Ipopt takes)
        "ipopt_tol": _ipopt_tol(req.options),
    }
    changes: dict[str, Any] = {}
    if res.success:
        q = req.qss_lap(res.params["final_drive"], res.params["motor_ratio"])
        stats["qss_lap_time_s"] = q.lap_time
        vtop = float(q.stats.get("vtop_mps", math.nan)) if q.success else math.nan
        share = capped_share(res.channels["s"], res.channels["v"], vtop, req.track.length)
        stats["top_speed_share"] = share
        note = capped_note(share, vtop, str(q.stats.get("top_speed_cause", "its gearing")))
        if note:
            changes["message"] = f"{res.message}; {note}"
        if not req.energy and q.success and res.lap_time > q.lap_time * (1 + SLOWER_THAN_QSS):
            # the QSS centreline lap is feasible here, so a slower "optimum" is a spurious
            # stationary point (e.g. a crawling lap), not a lap time
            changes = dict(success=False, status="slower_than_qss", message=(
                f"Ipopt stopped at a point {res.lap_time:.3f} s slower than the QSS "
                f"centreline lap at the same ratios ({q.lap_time:.3f} s): a spurious local "
                "optimum, not a lap time"))
            stats["spurious_lap_time_s"] = res.lap_time
    if req.energy:
        budgets = req.budgets
        stats.update(_budget_stats(budgets))
        ok = changes.get("success", res.success)
        if not ok:
            if res.status == "Infeasible_Problem_Detected":
                changes.update(status=INFEASIBLE, message=(
                    f"Ipopt found no lap that meets the budget ({_describe(budgets)}): "
                    "Infeasible_Problem_Detected"))
            else:
                msg = changes.get("message", res.message)
                changes["message"] = (f"{msg} (with the budget {_describe(budgets)}, "
                                      "which may be infeasible)")
    return res.replace(stats=stats, **changes)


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
