"""Rule-based torque-split strategies for an energy-limited QSS lap.

Without an energy limit the split is trivial (engine and motor flat out whenever the car
accelerates). With a per-lap battery budget, a rule decides where the motor may drive.
In the spirit of TUM's laptime-simulation (its "FCFB", "LS" and "LBP" strategies), three
rules are offered, each with one scalar knob that :func:`solve_budget` tunes by bisection
until the lap's net battery energy meets the budget:

``speed_threshold``
    The motor drives only where the speed is at or above ``v_thr`` (m/s); the engine
    alone below it. Lowering ``v_thr`` spends more energy.
``low_speed``
    The opposite rule (TUM's "lowest speed"): the motor drives only where the speed is
    below ``v_thr`` (m/s), where a joule buys the most time. Raising ``v_thr`` spends
    more.
``zone_share``
    Boost from the start of each acceleration zone until the zone's share of the energy
    is spent (TUM's "first come, first boost", per zone). The zones are those of the
    unrestricted lap: a zone starts where the motor starts driving after a braking or
    cornering-limited phase, and runs to the next zone's start. Each zone may spend a
    fraction ``k`` of the motor energy it used in the unrestricted lap; ``k`` in [0, 1]
    is tuned.

Common rules: the engine always gives its full-load force (it drives first, the motor
tops up to the strategy's cap, within the tyre's grip); the motor's drive force is also
capped by the battery's discharge limit (:func:`hybridlap.energy.terminal_limits`); the
motor regenerates whenever the car brakes, if ``driveline.regen`` is set, within the
battery's charge limit. The decision is taken at each point from the car's state and
held over the step to the next point.

The lap is recomputed with the restricted motor force: the full-braking (backward) pass
does not depend on the motor and is the same as :func:`qss.solve`'s; the forward pass
runs in this module's kernel (:func:`lap_boost`, numba), which reuses the table
interpolation and the grip of :mod:`qss.kernel`, and takes the lower of itself and the
braking pass at every step. With no restriction it reproduces :func:`qss.solve`'s lap.

Budget (J): a cap on the lap's net battery energy (``battery_net_j`` of
:func:`hybridlap.energy.add_energy`: used minus regenerated, internal loss and auxiliary
load included). It is infeasible when even the lap without any boost nets more than the
budget, i.e. a negative budget (net charge) larger than regeneration alone can supply,
or a charge-sustaining lap whose regeneration cannot cover the auxiliary load; the
result then has ``success`` False and status ``"budget_infeasible"``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numba import njit

from hybridlap import energy as en
from hybridlap import physics as ph
from hybridlap.errors import InputError
from hybridlap.params import Vehicle
from hybridlap.result import LapResult
from hybridlap.track import Track

from . import kernel
from .solver import (
    _channels,
    _check_start,
    _Path,
    _path,
    _pt,
    _start_speed,
    _tables,
    qss_top_speed,
)

# (numba caches the kernels this file compiles by its time stamp: change it with the axle
# solvers, as qss/kernel.py; last: the point mass's closed-form limit, issue 15)
_JIT = dict(cache=True, error_model="numpy")

#: strategy name -> one-line description
STRATEGIES: dict[str, str] = {
    "speed_threshold": "motor drives only at or above a speed threshold",
    "low_speed": "motor drives only below a speed threshold (TUM 'lowest speed')",
    "zone_share": "boost from the start of each acceleration zone until its share is spent",
}

_BISECT_ITERS = 40


# ---------------------------------------------------------------------------------
# kernel
# ---------------------------------------------------------------------------------
@njit(**_JIT)
def _motor_avail(v: float, b: float, htab: np.ndarray, P: tuple, eta_dm: float,
                 p_cap: float) -> float:
    """Motor drive force available (N) at ``v`` with strategy factor ``b`` in [0, 1]."""
    if b <= 0.0:
        return 0.0
    fd, kg, kh, cm = P
    f = cm * kernel._lerp_idx(htab, v * kh)
    if v > 1e-9:
        fb = p_cap * eta_dm / v
        if fb < f:
            f = fb
    if f < 0.0:
        f = 0.0
    return b * f


@njit(**_JIT)
def _acc_b(v: float, v2: float, k: float, b: float, gtab: np.ndarray, htab: np.ndarray,
           P: tuple, C: tuple, eta_dm: float, p_cap: float) -> tuple[float, float, float]:
    """Acceleration (m/s^2), engine and motor force (N) within the grip, engine first."""
    fe = P[0] * kernel._lerp_idx(gtab, v * P[1])
    fm = _motor_avail(v, b, htab, P, eta_dm, p_cap)
    # the axles' limit on the total (engine first, the motor tops up)
    fy = C[0] * v2 * abs(k)
    tot = kernel._fx_limit(v2, fy, fe + fm, 1.0, C)
    if fe > tot:
        fe = tot
    if fe + fm > tot:
        fm = tot - fe
    return (fe + fm - kernel._pres(v2, fy, C)) / C[0], fe, fm


@njit(**_JIT)
def _fstep_b(v: float, v2: float, h: float, k0: float, k1: float, lim: float, b: float,
             gtab: np.ndarray, htab: np.ndarray, P: tuple, C: tuple, eta_dm: float,
             p_cap: float) -> tuple[float, float]:
    """Heun step as :func:`qss.kernel._fstep`, with the motor scaled by ``b``.

    Returns v^2 at the next point and the motor force used over the step (N): the
    step's mean force beyond the engine's (engine first), at most the mean of the
    motor's force at the two Heun stages; 0 when ``b`` is 0.
    """
    lim2 = lim * lim
    a1, fe1, fm1 = _acc_b(v, v2, k0, b, gtab, htab, P, C, eta_dm, p_cap)
    q = v2 + 2.0 * h * a1
    if q < 0.0:
        q = 0.0
    if q > lim2:
        q = lim2
    a2, fe2, fm2 = _acc_b(math.sqrt(q), q, k1, b, gtab, htab, P, C, eta_dm, p_cap)
    q = v2 + h * (a1 + a2)
    if q < 0.0:
        q = 0.0
    if q > lim2:
        q = lim2
    fm = 0.5 * (fm1 + fm2)
    if fm > 0.0:
        # the force the step really used (less than Heun's if a limit capped it)
        res = kernel._res(0.5 * (v2 + q), C)
        f_act = (q - v2) / (2.0 * h) * C[0] + res
        f_eng = 0.5 * (fe1 + fe2)
        if f_act - f_eng < fm:
            fm = f_act - f_eng
        if fm < 0.0:
            fm = 0.0
    return q, fm


@njit(**_JIT)
def lap_boost(ds: np.ndarray, kappa: np.ndarray, vlim: np.ndarray, vb: np.ndarray,
              v0: float, gtab: np.ndarray, htab: np.ndarray, pt: np.ndarray, c: np.ndarray,
              bp: np.ndarray, mask: np.ndarray, v_lo: float, v_hi: float, zone: np.ndarray,
              allow: np.ndarray, v: np.ndarray, b_out: np.ndarray, fm_out: np.ndarray,
              ezone: np.ndarray) -> float:
    """One lap with a restricted motor; fills ``v`` (m/s) and returns the lap time (s).

    Parameters
    ----------
    ds, kappa : ndarray
        Steps (m) and curvature (1/m) of the unrolled path (as :func:`qss.kernel.lap`).
    vlim : ndarray
        Speed limit per point (m/s): cornering speed capped at the top speed.
    vb : ndarray
        The full-braking (backward) pass's speed per point (m/s).
    v0 : float
        Start speed (m/s).
    gtab, htab, pt, c : ndarray
        Tables and constants as :mod:`qss.kernel`.
    bp : ndarray
        ``(eta_d eta_m, P_cap)``: wheel-to-terminal drive efficiency (-) and the terminal
        power available to the motor (W, battery discharge limit minus auxiliary load).
    mask : ndarray
        Per point cap factor of the motor drive force (0..1).
    v_lo, v_hi : float
        The motor drives only where ``v_lo <= v < v_hi`` (m/s).
    zone : ndarray of int
        Zone index per point (-1: none).
    allow : ndarray
        Each zone's motor energy allowance (J, terminal); boost stops in a zone once
        ``ezone`` reaches it.
    v, b_out, fm_out, ezone : ndarray
        Outputs: speed per point, the factor used on each step, the motor force used on
        each step (N, an estimate from the step's acceleration) and the motor energy per
        zone (J, terminal, estimated the same way).
    """
    P = kernel._pcoef(pt)
    C = kernel._ccoef(c)
    eta_dm, p_cap = bp[0], bp[1]
    n = kappa.shape[0]
    for z in range(ezone.shape[0]):
        ezone[z] = 0.0
    vi = min(v0, vlim[0], vb[0])
    v[0] = vi
    t = 0.0
    for i in range(n - 1):
        b = mask[i]
        if vi < v_lo or vi >= v_hi:
            b = 0.0
        z = zone[i]
        if z >= 0 and ezone[z] >= allow[z]:
            b = 0.0
        b_out[i] = b
        lim = min(vlim[i + 1], vb[i + 1])
        v2 = vi * vi
        q, fm = _fstep_b(vi, v2, ds[i], kappa[i], kappa[i + 1], lim, b, gtab, htab, P, C,
                         eta_dm, p_cap)
        vn = math.sqrt(q)
        sv = vi + vn
        dt = 2.0 * ds[i] / sv if sv > 0.0 else math.inf
        if z >= 0 and fm > 0.0:
            ezone[z] += fm * 0.5 * sv / eta_dm * dt
        fm_out[i] = fm
        t += dt
        v[i + 1] = vn
        vi = vn
    b_out[n - 1] = b_out[n - 2] if n > 1 else 0.0
    fm_out[n - 1] = 0.0
    return t


# ---------------------------------------------------------------------------------
# one lap at a given knob
# ---------------------------------------------------------------------------------
@dataclass(eq=False)
class _Setup:
    veh: Vehicle
    track: Track
    path: _Path
    fd: float
    mr: float
    tb: Any
    pt: np.ndarray
    vlim: np.ndarray
    vb: np.ndarray
    vs: float
    bp: np.ndarray
    start: str
    vtop: float


def _setup(veh: Vehicle, track: Track, start: str, v0: float | None) -> _Setup | LapResult:
    fd, mr = veh.driveline.final_drive, veh.driveline.motor_ratio
    tb = _tables(veh)
    pt = _pt(veh, fd, mr, tb)
    vtop = qss_top_speed(veh, fd, mr)
    if vtop <= 1e-6:
        return LapResult("qss", False, "cannot_move",
                         "the powertrain cannot overcome rolling resistance at this gearing",
                         math.nan, params={"final_drive": fd, "motor_ratio": mr},
                         track_name=track.name, vehicle_name=veh.name)
    path = _path(veh, track, start)
    vs, ve = _start_speed(start, veh, fd, path, v0, vtop)
    vlim = np.ascontiguousarray(np.minimum(path.vcorner, vtop))
    vb = kernel.backward(path.ds, path.kappa, vlim, ve, tb.consts)
    p_dis, _ = en.terminal_limits(veh.battery)
    aux = veh.battery.aux_power if veh.battery is not None else 0.0
    eta_dm = veh.driveline.efficiency * (veh.motor.efficiency if veh.motor else 1.0)
    p_cap = max(p_dis - aux, 0.0) if math.isfinite(p_dis) else 1e15
    bp = np.array([eta_dm, p_cap])
    return _Setup(veh, track, path, fd, mr, tb, pt, vlim, vb, vs, bp, start, vtop)


@dataclass(eq=False)
class _Run:
    v: np.ndarray
    b: np.ndarray
    fm: np.ndarray
    ezone: np.ndarray
    lap_time: float


def _run(su: _Setup, mask: np.ndarray, v_lo: float, v_hi: float, zone: np.ndarray,
         allow: np.ndarray) -> _Run:
    n = su.path.kappa.shape[0]
    v, b, fm = np.empty(n), np.empty(n), np.empty(n)
    ez = np.zeros(max(allow.shape[0], 1))
    allow = allow if allow.shape[0] else np.full(1, np.inf)
    t = lap_boost(su.path.ds, su.path.kappa, su.vlim, su.vb, su.vs, su.tb.gtab, su.tb.htab,
                  su.pt, su.tb.consts, su.bp, mask, v_lo, v_hi, zone, allow, v, b, fm, ez)
    return _Run(v, b, fm, ez, t)


def _to_track(su: _Setup, a_path: np.ndarray) -> np.ndarray:
    """Map a per-path-point array to track order (as :func:`qss.solver._channels`)."""
    n = su.track.n
    order = su.path.order
    if len(order) == n + 1:
        out = np.empty(n)
        out[order[:-1]] = a_path[:-1]
        return out
    return a_path.copy()


def _lap_result(su: _Setup, run: _Run, status: str, message: str,
                stats: dict[str, Any]) -> LapResult:
    veh, fd, mr = su.veh, su.fd, su.mr
    common = dict(params={"final_drive": fd, "motor_ratio": mr}, track_name=su.track.name,
                  vehicle_name=veh.name)
    if not math.isfinite(run.lap_time):
        return LapResult("qss", False, "stalled", "the car stops on the lap (speed 0)",
                         math.nan, **common)
    ch = _channels(veh, su.track, su.path, run.v, fd, mr, su.vtop)
    # the motor drive force at each point: the mean of the kernel's force on the two
    # adjacent steps (as the point acceleration is the mean of theirs), so a step that
    # the rule did not boost contributes no motor force
    fm = run.fm
    fm_prev = np.roll(fm, 1)
    if len(su.path.order) == su.track.n + 1:
        fm_prev[0] = fm[-2]
        fm_pt = 0.5 * (fm + fm_prev)
    else:
        fm_prev[0] = fm[0]
        fm_pt = 0.5 * (fm + fm_prev)
        fm_pt[-1] = fm[-2] if fm.size > 1 else 0.0
    _split(veh, ch, _to_track(su, fm_pt), fd, mr)
    res = LapResult("qss", True, status, message, run.lap_time, ch, **common,
                    stats=dict(stats))
    res.stats.setdefault("vtop_mps", su.vtop)
    res.stats.setdefault("start", su.start)
    return en.add_energy(res, veh)


def _split(veh: Vehicle, ch: dict[str, np.ndarray], fm_drive: np.ndarray, fd: float,
           mr: float) -> None:
    """Set the force channels: motor drive ``fm_drive`` (N), the engine the rest.

    The kernel already put the engine first (full load) and the motor on top, within the
    rule's cap; here the engine takes what the point's acceleration needs beyond the
    motor, up to its full load. Braking regenerates as much as the motor allows.
    """
    v = ch["v"]
    fx = veh.mass * ch["ax"] + ph.resistance(v, veh)
    drive = np.maximum(fx, 0.0)
    fe_max = ph.engine_force_max(v, fd, veh)
    fm = np.minimum(np.maximum(fm_drive, 0.0), drive)
    fe = np.minimum(drive - fm, fe_max)
    brake = np.maximum(-fx, 0.0)
    regen = np.minimum(brake, ph.regen_force_max(v, fd, mr, veh))
    ch["engine_force"] = fe
    ch["motor_force"] = fm - regen
    ch["brake_force"] = brake - regen
    tot = fe + fm
    ch["engine_share"] = np.divide(fe, tot, out=np.zeros_like(fe), where=tot > 0)
    ch["motor_share"] = np.divide(fm, tot, out=np.zeros_like(fe), where=tot > 0)
    ch["fuel_power"] = ph.engine_fuel_power(fe, v, veh)


# ---------------------------------------------------------------------------------
# strategies
# ---------------------------------------------------------------------------------
def _zones(su: _Setup, full: _Run) -> np.ndarray:
    """Acceleration zones of the unrestricted lap: zone index per path point."""
    on = full.fm > 1e-9
    n = on.size
    starts = np.nonzero(on & ~np.roll(on, 1))[0] if n else np.array([], dtype=int)
    if on.all():
        starts = np.array([0])
    zone = np.full(n, -1, dtype=np.int64)
    if starts.size == 0:
        return zone
    idx = np.searchsorted(starts, np.arange(n), side="right") - 1
    idx[idx < 0] = starts.size - 1  # before the first start: the last zone (wraps)
    zone[:] = idx
    return zone


def _knob(strategy: str, su: _Setup, zone: np.ndarray, ez_full: np.ndarray,
          x: float) -> tuple[np.ndarray, float, float, np.ndarray, np.ndarray]:
    """Kernel inputs (mask, v_lo, v_hi, zone, allow) for knob value ``x``."""
    n = su.path.kappa.shape[0]
    ones = np.ones(n)
    none_z = np.full(n, -1, dtype=np.int64)
    no_allow = np.full(1, np.inf)
    if strategy == "speed_threshold":
        return ones, x, np.inf, none_z, no_allow
    if strategy == "low_speed":
        return ones, 0.0, x, none_z, no_allow
    allow = ez_full * x if x < 1.0 else np.full(max(ez_full.size, 1), np.inf)
    return ones, 0.0, np.inf, zone, np.ascontiguousarray(allow)


#: knob range per strategy as (no boost, full boost); bisection runs between them
def _range(strategy: str, su: _Setup) -> tuple[float, float]:
    vmax = float(np.max(su.vlim)) + 1.0
    if strategy == "speed_threshold":
        return vmax, 0.0
    if strategy == "low_speed":
        return 0.0, vmax
    return 0.0, 1.0


def _net(res: LapResult) -> float:
    return float(res.stats.get("battery_net_j", math.nan)) if res.success else math.inf


def solve_budget(vehicle: Vehicle, track: Track, budget_j: float | None,
                 strategy: str = "speed_threshold", start: str = "flying",
                 ds: float | None = None, v0: float | None = None,
                 charge_sustaining: bool = False, tol_j: float = 1.0,
                 progress: Callable[[int], None] | None = None) -> LapResult:
    """QSS lap whose rule-based torque split meets a per-lap battery budget.

    Parameters
    ----------
    vehicle : Vehicle
        The car (its gearing is used).
    track : Track
        The circuit.
    budget_j : float or None
        Cap on the lap's net battery energy (J); ``None`` or ``inf``: unlimited (the lap
        of :func:`qss.solve`). Negative: the lap must charge the battery by that much.
    strategy : {"speed_threshold", "low_speed", "zone_share"}
        The rule (see the module docstring).
    start, ds, v0
        As :func:`qss.solve`.
    charge_sustaining : bool
        Net energy 0: the same as ``budget_j = 0`` here (the bisection spends up to the
        budget, so the net ends at 0 within the discreteness of one point's boost).
    tol_j : float
        Bisection stops when the knob's two ends give nets within this (J).
    progress : callable, optional
        Called with the number of laps run after each bisection step.

    Returns
    -------
    LapResult
        ``stats``: ``strategy``, ``knob`` (the threshold, m/s, or the zone fraction),
        ``budget_j``, ``bisection_laps``, energy totals (:func:`hybridlap.energy.add_energy`).
        ``success`` False with status ``"budget_infeasible"`` if even the lap without
        boost nets more than the budget.
    """
    t0 = time.perf_counter()
    if strategy not in STRATEGIES:
        raise InputError(f"unknown strategy {strategy!r}; expected one of "
                         f"{', '.join(STRATEGIES)}", where="strategy")
    if charge_sustaining:
        budget_j = 0.0
    if budget_j is not None and not (isinstance(budget_j, int | float)
                                     and not math.isnan(budget_j)):
        raise InputError(f"budget must be a number of J or None, got {budget_j!r}",
                         where="budget_j")
    budget = math.inf if budget_j is None else float(budget_j)
    if ds is not None:
        track = track.resample(ds)
    _check_start(start, track, v0)
    su = _setup(vehicle, track, start, v0)
    if isinstance(su, LapResult):
        return su
    n = su.path.kappa.shape[0]
    base = dict(strategy=strategy, budget_j=budget, charge_sustaining=charge_sustaining,
                closed=len(su.path.order) == track.n + 1)
    # the unrestricted lap: zones, and the most energy the rule can spend
    z0 = np.full(n, -1, dtype=np.int64)
    full = _run(su, np.ones(n), 0.0, np.inf, z0, np.full(1, np.inf))
    zone = _zones(su, full)
    nz = int(zone.max()) + 1 if zone.size and zone.max() >= 0 else 0
    ez_full = np.zeros(max(nz, 1))
    if nz:
        full_z = _run(su, np.ones(n), 0.0, np.inf, zone, np.full(nz, np.inf))
        ez_full = full_z.ezone.copy()
    x_none, x_full = _range(strategy, su)
    laps = [0]

    def lap_at(x: float) -> LapResult:
        mask, lo, hi, zz, allow = _knob(strategy, su, zone, ez_full, x)
        run = _run(su, mask, lo, hi, zz, allow)
        laps[0] += 1
        if progress is not None:
            progress(1)
        return _lap_result(su, run, "ok", f"QSS lap, strategy {strategy}",
                           dict(base, knob=x))

    res_full = lap_at(x_full)
    if not res_full.success:
        return res_full
    if _net(res_full) <= budget:
        res_full = replace(res_full, message=(
            f"QSS lap, strategy {strategy}: the budget does not bind "
            f"(net {_net(res_full) / 1e3:.2f} kJ)"))
        res_full.stats.update(bisection_laps=laps[0], budget_binds=False,
                              solve_time_s=time.perf_counter() - t0)
        return res_full
    res_none = lap_at(x_none)
    if not res_none.success:
        msg = (f"the budget {budget / 1e3:.3f} kJ binds (the unrestricted lap nets "
               f"{_net(res_full) / 1e3:.3f} kJ), and without the motor's drive the car "
               f"cannot complete the lap ({res_none.message}); a rule that restricts the "
               "motor needs an engine")
        return LapResult("qss", False, "strategy_needs_engine", msg, math.nan, {},
                         res_full.params, dict(base, solve_time_s=time.perf_counter() - t0),
                         track_name=track.name, vehicle_name=vehicle.name)
    if _net(res_none) > budget:
        msg = (f"budget {budget / 1e3:.3f} kJ is infeasible: even without any boost the lap "
               f"nets {_net(res_none) / 1e3:.3f} kJ (regeneration "
               f"{res_none.stats['battery_regen_j'] / 1e3:.3f} kJ, auxiliary load "
               f"{res_none.stats['aux_energy_j'] / 1e3:.3f} kJ)")
        return LapResult("qss", False, "budget_infeasible", msg, math.nan, {},
                         res_none.params, dict(base, min_net_j=_net(res_none),
                                               solve_time_s=time.perf_counter() - t0),
                         track_name=track.name, vehicle_name=vehicle.name)
    # bisection: a = infeasible end (too much boost), b = feasible end
    a, b = x_full, x_none
    fa, res_b = _net(res_full), res_none
    x_tol = 1e-6 * max(abs(x_full - x_none), 1e-12)
    for _ in range(_BISECT_ITERS):
        if abs(fa - _net(res_b)) <= tol_j or abs(a - b) <= x_tol:
            break
        m = 0.5 * (a + b)
        r = lap_at(m)
        if _net(r) <= budget:
            b, res_b = m, r
        else:
            a, fa = m, _net(r)
    res_b = replace(res_b, message=(
        f"QSS lap, strategy {strategy}, knob {b:.6g}: net "
        f"{_net(res_b) / 1e3:.3f} kJ within the budget {budget / 1e3:.3f} kJ"))
    res_b.stats.update(bisection_laps=laps[0], budget_binds=True,
                       solve_time_s=time.perf_counter() - t0)
    return res_b
