"""The QSS inner loops, compiled with numba (``cache=True``: compiled once per machine).

The kernels only interpolate tables that :mod:`hybridlap.physics` built and call the
axle model of :mod:`hybridlap.axles` (its numba backend: normal loads, ellipses, the
quasi-steady force limits, resistance), so the physics stays written once.
:func:`plain_python` returns the same functions as plain Python
(every kernel rebound to its ``.py_func``), the reference the tests and the benchmark
compare against.

Integration: Heun's method on ``d(v^2)/ds = 2 a(v, kappa)``, each step capped at the
next point's speed limit (cornering speed and straight-line top speed), so a step can
never jump past a hard rev or speed limit. The braking pass depends on ``v^2`` only and
runs in ``v^2``; :func:`lap` runs the forward and backward passes in one loop, so the
CPU overlaps their two dependency chains (the result is the same as
``min(forward(...), backward(...))``, bit for bit).

Array layouts (built by :mod:`qss.solver`):

* ``c`` (consts): the axle model's parameter tuple :func:`hybridlap.axles.pack` as an
  array (m, g, lf, lr, h, ..., see :data:`hybridlap.axles.FIELDS`);
* ``pt`` (powertrain): fd, mr, du (engine table step, m/s of v*fd), dw (motor table
  step, rad/s), r (tyre radius, m), eta (drive efficiency).

Inside, these become tuples of scalars: ``P = (fd, kg, kh, cm)`` with ``kg = fd / du``
and ``kh = mr fd / (r dw)`` (table index per m/s) and ``cm = mr fd eta / r`` (motor
wheel force per N*m); ``C`` is ``c`` as a tuple (the axle model's ``P``).

numba's cache does not see changes to :mod:`hybridlap.axles` or
:mod:`hybridlap.powertrain` (other files): after editing them, delete
``qss/__pycache__/*.nb*`` (and change this file, e.g. the lines below, so that every
installed copy recompiles: its cache is keyed by this file's time stamp).

Axle solvers compiled in: regula falsi from the fixed-load bracket (issue 15); the point
mass's loops with fx_map inlined (``_pm_lap``, for ``lap(..., general=True)``) and with its
closed-form limit ``axles.point_mass_fx_limit`` (``_pmc_lap``, for ``lap`` and
``lap_grid``). Powertrain: the gear loops of 2026-12-18 (``powertrain._cuts``).
"""

from __future__ import annotations

import math
import types
from typing import Any

import numpy as np
from numba import njit
from numba.core.registry import CPUDispatcher

from hybridlap import axles
from hybridlap import powertrain as pw

_AX = axles.backend("numba")
_fx_limit = _AX.fx_limit
_fx_map = _AX.fx_map
_pm_fx = _AX.point_mass_fx_limit
_res = _AX.resistance
_pres = _AX.path_resistance  # resistance (+ the steer drag, chassis.steer_drag)
_loads, _latsplit, _pots = _AX.axle_loads, _AX.tyre_lateral_split, _AX.axle_potentials
_lsplit, _fxcap, _usage = _AX.longitudinal_split, _AX.axle_fx_capacity, _AX.axle_usage

# error_model="numpy": a division by zero gives inf/nan instead of raising, and numba
# need not guard every division (the loops here never divide by a speed).
_JIT = dict(cache=True, error_model="numpy")


# ---------------------------------------------------------------------------------
# tables and forces
# ---------------------------------------------------------------------------------
@njit(**_JIT)
def _lerp_idx(tab: np.ndarray, f: float) -> float:
    """Linear interpolation at fractional index ``f`` (>= 0); zero beyond the table."""
    if f <= 0.0:
        return tab[0]
    i = int(f)
    if i >= tab.shape[0] - 1:
        return 0.0
    w = f - i
    return tab[i] * (1.0 - w) + tab[i + 1] * w


@njit(**_JIT)
def _lerp(tab: np.ndarray, step: float, q: float) -> float:
    """Uniform-grid linear interpolation from 0 (grid step ``step``), zero beyond."""
    return _lerp_idx(tab, q / step)


@njit(**_JIT)
def _pcoef(pt: np.ndarray) -> tuple[float, float, float, float]:
    fd, mr, du, dw, r, eta = pt[0], pt[1], pt[2], pt[3], pt[4], pt[5]
    return (fd, fd / du, mr * fd / (r * dw), mr * fd * eta / r)


@njit(**_JIT)
def _ccoef(c: np.ndarray) -> tuple:
    return (c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8], c[9], c[10], c[11], c[12],
            c[13], c[14], c[15], c[16], c[17], c[18])


@njit(**_JIT)
def _drive(v: float, gtab: np.ndarray, htab: np.ndarray, P: tuple) -> float:
    fd, kg, kh, cm = P
    return fd * _lerp_idx(gtab, v * kg) + cm * _lerp_idx(htab, v * kh)


@njit(**_JIT)
def drive_force(v: float, gtab: np.ndarray, htab: np.ndarray, pt: np.ndarray) -> float:
    """Full-load engine + motor force at the wheels (N) at speed ``v`` (m/s)."""
    return _drive(v, gtab, htab, _pcoef(pt))


@njit(inline="always", **_JIT)
def _per_m(f: float, C: tuple) -> float:
    """Force over mass (m/s^2): ``f / m``."""
    return f / C[0]


@njit(**_JIT)
def _acc(v: float, v2: float, k: float, gtab: np.ndarray, htab: np.ndarray, P: tuple,
         C: tuple) -> float:
    """Full-throttle acceleration (m/s^2): drive within the axles' limits minus resistance."""
    fy = C[0] * v2 * abs(k)
    fx = _fx_limit(v2, fy, _drive(v, gtab, htab, P), 1.0, C)
    return _per_m(fx - _pres(v2, fy, C), C)


@njit(**_JIT)
def _dec(v2: float, k: float, C: tuple) -> float:
    """Full-braking deceleration (m/s^2, > 0): the axles' braking limit plus resistance."""
    fy = C[0] * v2 * abs(k)
    fx = _fx_limit(v2, fy, math.inf, -1.0, C)
    return _per_m(fx + _pres(v2, fy, C), C)


@njit(**_JIT)
def _accel(v: float, k: float, gtab: np.ndarray, htab: np.ndarray, pt: np.ndarray,
           c: np.ndarray) -> float:
    """Full-throttle acceleration (m/s^2) at ``v`` (m/s) on curvature ``k`` (1/m)."""
    return _acc(v, v * v, k, gtab, htab, _pcoef(pt), _ccoef(c))


@njit(**_JIT)
def _decel(v: float, k: float, c: np.ndarray) -> float:
    """Full-braking deceleration (m/s^2, > 0) at ``v`` (m/s) on curvature ``k`` (1/m)."""
    return _dec(v * v, k, _ccoef(c))


# ---------------------------------------------------------------------------------
# one Heun step of each pass (in v^2)
# ---------------------------------------------------------------------------------
@njit(**_JIT)
def _fstep(v: float, v2: float, h: float, k0: float, k1: float, lim: float,
           gtab: np.ndarray, htab: np.ndarray, P: tuple, C: tuple) -> float:
    """Forward step over ``h`` (m) from speed ``v``; returns v^2 at the next point."""
    lim2 = lim * lim
    a1 = _acc(v, v2, k0, gtab, htab, P, C)
    q = v2 + 2.0 * h * a1
    if q < 0.0:
        q = 0.0
    if q > lim2:
        q = lim2
    a2 = _acc(math.sqrt(q), q, k1, gtab, htab, P, C)
    q = v2 + h * (a1 + a2)
    if q < 0.0:
        q = 0.0
    if q > lim2:
        q = lim2
    return q


@njit(**_JIT)
def _bstep(v2: float, h: float, k0: float, k1: float, lim: float, C: tuple) -> float:
    """Backward (braking) step over ``h`` (m) from v^2; returns v^2 at the point before."""
    lim2 = lim * lim
    b1 = _dec(v2, k0, C)
    q = v2 + 2.0 * h * b1
    if q > lim2:
        q = lim2
    b2 = _dec(q, k1, C)
    q = v2 + h * (b1 + b2)
    if q > lim2:
        q = lim2
    return q


@njit(**_JIT)
def _fwd(ds: np.ndarray, kappa: np.ndarray, vlim: np.ndarray, v0: float,
         gtab: np.ndarray, htab: np.ndarray, P: tuple, C: tuple) -> np.ndarray:
    n = kappa.shape[0]
    v = np.empty(n)
    vi = min(v0, vlim[0])
    v2 = vi * vi
    v[0] = vi
    for i in range(n - 1):
        v2 = _fstep(vi, v2, ds[i], kappa[i], kappa[i + 1], vlim[i + 1], gtab, htab, P, C)
        vi = math.sqrt(v2)
        v[i + 1] = vi
    return v


@njit(**_JIT)
def _bwd(ds: np.ndarray, kappa: np.ndarray, vlim: np.ndarray, v_end: float,
         C: tuple) -> np.ndarray:
    n = kappa.shape[0]
    v = np.empty(n)
    ve = min(v_end, vlim[n - 1])
    v2 = ve * ve
    v[n - 1] = math.sqrt(v2)
    for i in range(n - 1, 0, -1):
        v2 = _bstep(v2, ds[i - 1], kappa[i], kappa[i - 1], vlim[i - 1], C)
        v[i - 1] = math.sqrt(v2)
    return v


# ---------------------------------------------------------------------------------
# top speed, one lap, a grid of laps
# ---------------------------------------------------------------------------------
@njit(**_JIT)
def _top(gtab: np.ndarray, htab: np.ndarray, P: tuple, C: tuple, cap: float,
         dv: float) -> float:
    v = 0.0
    while v < cap:
        vn = min(v + dv, cap)
        net = _drive(vn, gtab, htab, P) - _res(vn * vn, C)
        if net <= 0.0:
            lo, hi = v, vn
            for _ in range(50):
                mid = 0.5 * (lo + hi)
                nm = _drive(mid, gtab, htab, P) - _res(mid * mid, C)
                if nm > 0.0:
                    lo = mid
                else:
                    hi = mid
            return lo
        v = vn
    return cap


@njit(**_JIT)
def top_speed(gtab: np.ndarray, htab: np.ndarray, pt: np.ndarray, c: np.ndarray,
              cap: float, dv: float) -> float:
    """Lowest speed where full-load drive no longer beats drag + rolling (m/s), <= cap.

    Scans upwards in steps of ``dv`` (m/s) and bisects the first sign change.
    """
    return _top(gtab, htab, _pcoef(pt), _ccoef(c), cap, dv)


@njit(**_JIT)
def _lap(ds: np.ndarray, kappa: np.ndarray, vcorner: np.ndarray, v0: float, v_end: float,
         gtab: np.ndarray, htab: np.ndarray, P: tuple, C: tuple, vtop: float,
         v: np.ndarray, vb2: np.ndarray) -> float:
    """Fill ``v`` (m/s) with the lap's speed; return the lap time (s, inf if it stalls)."""
    n = kappa.shape[0]
    # forward from point 0 and backward from point n-1, interleaved
    vi = min(v0, vcorner[0], vtop)
    f2 = vi * vi
    v[0] = vi
    ve = min(v_end, vcorner[n - 1], vtop)
    b2 = ve * ve
    vb2[n - 1] = b2
    for i in range(n - 1):
        f2 = _fstep(vi, f2, ds[i], kappa[i], kappa[i + 1], min(vcorner[i + 1], vtop),
                    gtab, htab, P, C)
        j = n - 1 - i
        b2 = _bstep(b2, ds[j - 1], kappa[j], kappa[j - 1], min(vcorner[j - 1], vtop), C)
        vi = math.sqrt(f2)
        v[i + 1] = vi
        vb2[j - 1] = b2
    # the speed is the lower of the two passes; time by constant acceleration per step
    t = 0.0
    vp = min(v[0], math.sqrt(vb2[0]))
    v[0] = vp
    for i in range(1, n):
        vq = min(v[i], math.sqrt(vb2[i]))
        v[i] = vq
        sv = vp + vq
        t += 2.0 * ds[i - 1] / sv if sv > 0.0 else math.inf
        vp = vq
    return t


# the point mass's loops: the same source with ``_fx_limit`` bound to what it computes for
# the point mass, inlined (a limit solver called in the loop, even on a branch never
# taken, makes the loop about twice as slow: docs/qss_speed.md). Two sets:
# ``_pm*`` (lap with ``general``, forward, backward: the OCP's start): ``fmin(xmax,
# fx_map(...))``, fx_limit's own operations, so the same bits as the general loops;
# ``_pmc*`` (lap, lap_grid): the closed form
# axles.point_mass_fx_limit and a multiply by 1/m, equal to rounding (3e-16 relative)
# and about twice as fast again (qss.solve, and lap_grid: qss.sweep's lap times). The
# OCP's start (qss.start_lap) keeps the exact bits: an OCP started from a lap moved by a
# rounding can land in another local minimum
# (tests/test_energy.py::test_ocp_unlimited_budget_is_the_lap_without_budget, 2026-12-17).
@njit(inline="always", **_JIT)
def _pm_limit(v2: float, fy: float, xmax: float, sign: float, C: tuple) -> float:
    """:func:`hybridlap.axles.fx_limit` of the point mass (``C[17]`` 1), its operations."""
    return min(xmax, _fx_map(v2, fy, 0.0, sign, C))


@njit(inline="always", **_JIT)
def _pmc_limit(v2: float, fy: float, xmax: float, sign: float, C: tuple) -> float:
    """:func:`hybridlap.axles.fx_limit` of the point mass (``C[17]`` 1): closed form."""
    return min(xmax, _pm_fx(v2, fy, C))


@njit(inline="always", **_JIT)
def _pmc_per_m(f: float, C: tuple) -> float:
    """Force over mass (m/s^2) as ``f (1/m)`` (a multiply in the loop's chain)."""
    return f * (1.0 / C[0])


_PM_LOOP = ("_acc", "_dec", "_fstep", "_bstep", "_lap", "_fwd", "_bwd")


def _point_mass_loops(prefix: str, limit: Any, per_m: Any) -> dict[str, Any]:
    ns: dict[str, Any] = dict(globals())
    ns["_fx_limit"] = limit
    ns["_per_m"] = per_m
    out = {}
    for k in _PM_LOOP:
        f = globals()[k].py_func
        g = types.FunctionType(f.__code__, ns, prefix + k, f.__defaults__, f.__closure__)
        g.__qualname__ = prefix + k  # its own numba cache file
        ns[k] = out[k] = njit(**_JIT)(g)
    return out


_PM = _point_mass_loops("_pm", _pm_limit, _per_m)
_pm_lap, _pm_fwd, _pm_bwd = _PM["_lap"], _PM["_fwd"], _PM["_bwd"]
_pmc_lap = _point_mass_loops("_pmc", _pmc_limit, _pmc_per_m)["_lap"]


@njit(**_JIT)
def forward(ds: np.ndarray, kappa: np.ndarray, vlim: np.ndarray, v0: float,
            gtab: np.ndarray, htab: np.ndarray, pt: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Full-throttle pass from ``v0`` (m/s) along ``len(ds)`` steps; returns v at points."""
    P, C = _pcoef(pt), _ccoef(c)
    if C[17] > 0.5:  # the point mass's loops, as lap
        return _pm_fwd(ds, kappa, vlim, v0, gtab, htab, P, C)
    return _fwd(ds, kappa, vlim, v0, gtab, htab, P, C)


@njit(**_JIT)
def backward(ds: np.ndarray, kappa: np.ndarray, vlim: np.ndarray, v_end: float,
             c: np.ndarray) -> np.ndarray:
    """Full-braking pass backwards from ``v_end`` (m/s); returns v at points."""
    C = _ccoef(c)
    if C[17] > 0.5:
        return _pm_bwd(ds, kappa, vlim, v_end, C)
    return _bwd(ds, kappa, vlim, v_end, C)


@njit(**_JIT)
def lap(ds: np.ndarray, kappa: np.ndarray, vcorner: np.ndarray, v0: float, v_end: float,
        gtab: np.ndarray, htab: np.ndarray, pt: np.ndarray, c: np.ndarray,
        vtop: float, general: bool = False) -> tuple[np.ndarray, float]:
    """One lap on an unrolled path: returns v at points (m/s) and the lap time (s).

    Equals ``min(forward(...), backward(...))`` with ``vlim = min(vcorner, vtop)``: bit
    for bit with ``general`` True; otherwise the point mass runs its closed-form loops
    (``_pmc_lap``, equal to rounding and about 2.5x faster).
    """
    n = kappa.shape[0]
    v = np.empty(n)
    vb2 = np.empty(n)
    P, C = _pcoef(pt), _ccoef(c)
    if C[17] > 0.5 and not general:  # the point mass's closed form
        t = _pmc_lap(ds, kappa, vcorner, v0, v_end, gtab, htab, P, C, vtop, v, vb2)
    elif C[17] > 0.5:  # the point mass: its own loops, the same bits (_pm_lap)
        t = _pm_lap(ds, kappa, vcorner, v0, v_end, gtab, htab, P, C, vtop, v, vb2)
    else:
        t = _lap(ds, kappa, vcorner, v0, v_end, gtab, htab, P, C, vtop, v, vb2)
    return v, t


@njit(**_JIT)
def lap_grid(ds: np.ndarray, kappa: np.ndarray, vcorner: np.ndarray, fds: np.ndarray,
             mrs: np.ndarray, gtab: np.ndarray, htab: np.ndarray, pt: np.ndarray,
             c: np.ndarray, cap_num: float, cap_default: float, dv: float, start_kind: int,
             v_given: float, u_launch: float) -> np.ndarray:
    """Lap times (s) over ``fds`` x ``mrs`` (NaN where the car cannot move or stalls).

    ``pt`` gives du, dw, r and eta (its fd and mr are ignored). The top speed is
    capped at ``cap_num / (mr fd)`` (the motor's mechanical limit; ``cap_default`` if
    not finite). ``start_kind``: 0 flying (start = end = the first point's limit),
    1 from ``v_given`` (m/s), 2 from ``u_launch / fd`` (the paper's start); the end of
    an open lap is free (its own limit).
    """
    n = kappa.shape[0]
    v = np.empty(n)
    vb2 = np.empty(n)
    C = _ccoef(c)
    out = np.full((fds.shape[0], mrs.shape[0]), np.nan)
    du, dw, r, eta = pt[2], pt[3], pt[4], pt[5]
    for i in range(fds.shape[0]):
        fd = fds[i]
        for j in range(mrs.shape[0]):
            mr = mrs[j]
            P = (fd, fd / du, mr * fd / (r * dw), mr * fd * eta / r)
            cap = cap_num / (mr * fd)
            if not math.isfinite(cap):
                cap = cap_default
            vtop = _top(gtab, htab, P, C, cap, dv)
            if vtop <= 1e-6:
                continue
            v_end = min(vcorner[n - 1], vtop)
            if start_kind == 0:
                vs = min(vcorner[0], vtop)
                v_end = vs
            elif start_kind == 1:
                vs = v_given
            else:
                vs = u_launch / fd
            if C[17] > 0.5:  # the point mass's closed-form loops (see _pm_limit)
                t = _pmc_lap(ds, kappa, vcorner, vs, v_end, gtab, htab, P, C, vtop, v, vb2)
            else:
                t = _lap(ds, kappa, vcorner, vs, v_end, gtab, htab, P, C, vtop, v, vb2)
            if math.isfinite(t):
                out[i, j] = t
    return out


# ---------------------------------------------------------------------------------
# the lap's kinematic channels
# ---------------------------------------------------------------------------------
@njit(**_JIT)
def track_kinematics(ds: np.ndarray, v_path: np.ndarray, order: np.ndarray, closed: bool,
                     kappa: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                 np.ndarray]:
    """Speed, acceleration, time and lateral acceleration in track order, in one pass.

    From the speed ``v_path`` (m/s) on the unrolled path (steps ``ds``, m; ``order`` the
    track index of each path point). Point acceleration (m/s^2): the mean of the two
    adjacent steps' ``d(v^2)/(2 ds)`` (one-sided at the ends of an open lap; across the
    wrap of a ``closed`` one, whose last path point repeats the first). Time (s): constant
    acceleration per step, 0 at the track's first point, modulo the lap time on a closed
    lap. Lateral acceleration ``v^2 kappa`` (m/s^2) on the track's ``kappa`` (1/m).
    """
    m = v_path.shape[0]
    a_pt = np.zeros(m)
    t_path = np.zeros(m)
    a_first = 0.0
    a_prev = 0.0
    t = 0.0
    for i in range(m - 1):
        v0, v1 = v_path[i], v_path[i + 1]
        a_seg = (v1 * v1 - v0 * v0) / (2.0 * ds[i])
        t += 2.0 * ds[i] / (v1 + v0)
        t_path[i + 1] = t
        if i == 0:
            a_first = a_seg
            a_pt[0] = a_seg
        else:
            a_pt[i] = 0.5 * (a_seg + a_prev)
        a_prev = a_seg
    if m > 1:
        a_pt[m - 1] = a_prev
    if not closed:
        ay = np.empty(m)
        for i in range(m):
            ay[i] = v_path[i] * v_path[i] * kappa[i]
        return v_path.copy(), a_pt, t_path, ay
    a_pt[0] = 0.5 * (a_first + a_prev)
    n = m - 1
    v, a, tp, ay = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    for i in range(n):
        j = order[i]
        v[j], a[j], tp[j] = v_path[i], a_pt[i], t_path[i]
    t0, lap = tp[0], t_path[m - 1]
    for j in range(n):
        # (tp - t0) % lap for -lap < tp - t0 < 2 lap, exactly (a "%" in the loop, even on
        # a branch never taken, costs 15 us per lap of 1,613 points)
        d = tp[j] - t0
        if d < 0.0:
            d += lap
        elif d >= lap:
            d -= lap
        tp[j] = d
        ay[j] = v[j] * v[j] * kappa[j]
    return v, a, tp, ay


@njit(**_JIT)
def _ellipse(fx: float, fy: float, v2: float, C: tuple) -> float:
    """:func:`hybridlap.physics.ellipse_usage` (-) at one point (the larger axle's use)."""
    ax = (fx - _pres(v2, fy, C)) / C[0]
    fzf, fzr = _loads(v2, ax, C)
    fyf, fyr = _latsplit(v2, fy, C)
    pxf, pyf = _pots(fzf, fyf, C)
    pxr, pyr = _pots(fzr, fyr, C)
    fxf, fxr = _lsplit(fx, fzf, fzr, _fxcap(fyf, pxf, pyf), _fxcap(fyr, pxr, pyr), C)
    return max(_usage(fxf, fyf, pxf, pyf), _usage(fxr, fyr, pxr, pyr))


@njit(**_JIT)
def same(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two 1-D float arrays hold the same values (``numpy.array_equal``, compiled)."""
    if a.shape[0] != b.shape[0]:
        return False
    for i in range(a.shape[0]):
        if a[i] != b[i]:
            return False
    return True


@njit(**_JIT)
def capped_steps(s: np.ndarray, v: np.ndarray, v_at: float,
                 length: float) -> tuple[float, np.ndarray]:
    """Return the lap's top speed (m/s) and the steps (m) of the points at ``v >= v_at``.

    As :func:`hybridlap.result.capped_share` takes them (each point's step to the next,
    the last one's to ``length``), in track order, so that ``numpy.sum`` of them is its
    sum, bit for bit.
    """
    n = v.shape[0]
    vmax = -math.inf
    out = np.empty(n)
    k = 0
    for i in range(n):
        vmax = max(vmax, v[i])
        if v[i] >= v_at:
            out[k] = (s[i + 1] if i + 1 < n else max(length, s[n - 1])) - s[i]
            k += 1
    return vmax, out[:k]


#: rows of :func:`channel_pass`'s float output
CHANNEL_ROWS = ("ax", "engine_speed", "motor_speed", "engine_force", "motor_force",
                "brake_force", "engine_share", "motor_share", "ellipse", "battery_power",
                "fuel_power")


@njit(**_JIT)
def channel_pass(v: np.ndarray, a: np.ndarray, kappa: np.ndarray, fd: float, mr: float,
                 vtop: float, hold_on: bool, c: np.ndarray, E: np.ndarray,
                 ratios: np.ndarray, speed: np.ndarray, torque: np.ndarray,
                 knots: np.ndarray, coef: np.ndarray, M: np.ndarray, mx: np.ndarray,
                 my: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Compute the force split and the powertrain channels at each point, in one pass.

    From the speed ``v`` (m/s), the point acceleration ``a`` (m/s^2) and ``kappa`` (1/m)
    in track order: ``a`` clipped to the point's drive and braking limits, the tyre force
    ``fx = m a + R`` split between engine and motor in proportion to their full-load
    forces (at the speed cap ``vtop``, with ``hold_on``, the engine first), braking to
    regeneration first, the gear, speeds, ellipse use, motor electrical and fuel power.
    The rules of ``qss.solver._channels`` as it was in numpy, point by point, with the
    powertrain of :mod:`hybridlap.powertrain` (``E``, ``M`` and the tables:
    :func:`hybridlap.powertrain.pack`). Returns the float rows :data:`CHANNEL_ROWS`
    (shape (11, n)) and the gear (int, 1-based, 0 where none).
    """
    n = v.shape[0]
    C = _ccoef(c)
    Et, Mt = pw.etuple(E), pw.mtuple(M)
    om, cut, fg = np.empty(ratios.shape[0]), np.empty(ratios.shape[0]), np.empty(ratios.shape[0])
    m = C[0]
    out = np.empty((11, n))
    gear = np.empty(n, dtype=np.int64)
    cap = vtop * (1.0 - 1e-9)
    for i in range(n):
        vi = v[i]
        v2 = vi * vi
        fy = m * v2 * kappa[i]
        res = _pres(v2, fy, C)
        fe_max = pw.engine_force(vi, fd, Et, knots, coef)
        # the motor's full-load and regeneration torques (its table, or the envelope)
        if Mt[0] < 0.5:
            fm_max, fr_max = 0.0 * vi, 0.0 * vi
        else:
            wm = pw.motor_speed(vi, fd, mr, Et)
            if Mt[1] > 0.5:
                tm = max(pw.interp(wm, mx, my), 0.0)
                fm_max = pw.motor_force(tm, fd, mr, Et)
                fr_max = pw.regen_force(tm, fd, mr, Et)
            else:
                fm_max = pw.motor_force(pw.motor_torque(wm, Mt, False), fd, mr, Et)
                fr_max = pw.regen_force(pw.motor_torque(wm, Mt, True), fd, mr, Et)
            if Mt[8] < 0.5:  # no regeneration
                fr_max = 0.0 * vi
        fdrv = fe_max + fm_max
        afy = abs(fy)
        if C[17] > 0.5:  # the point mass: fx_limit's own operations, inlined
            f_hi = min(fdrv, _fx_map(v2, afy, 0.0, 1.0, C))
            f_lo = min(math.inf, _fx_map(v2, afy, 0.0, -1.0, C))
        else:
            f_hi = _fx_limit(v2, afy, fdrv, 1.0, C)
            f_lo = _fx_limit(v2, afy, math.inf, -1.0, C)
        ai = min(max(a[i], -(f_lo + res) / m), (f_hi - res) / m)
        fx = m * ai + res  # tyre longitudinal force needed
        drive = max(fx, 0.0)
        lam = min(drive / fdrv if fdrv > 0 else 0.0, 1.0)
        fe, fm = lam * fe_max, lam * fm_max
        if hold_on and vi >= cap:  # held at the speed cap: the engine first
            fe = min(drive, fe_max)
            fm = min(drive - fe, fm_max)
        brake = max(-fx, 0.0)
        regen = min(brake, fr_max)
        fm = fm - regen
        fm_pos = max(fm, 0.0)
        tot = fe + fm_pos
        g = pw.gear_in_use(vi * fd, Et, ratios, speed, torque, om, cut, fg) \
            if Et[0] > 0.5 else 0
        gear[i] = g
        out[0, i] = ai
        out[1, i] = pw.engine_speed(vi, fd, g, Et, ratios)
        out[2, i] = pw.motor_speed(vi, fd, mr, Et) if Mt[0] > 0.5 else 0.0
        out[3, i] = fe
        out[4, i] = fm
        out[5, i] = brake - regen
        out[6, i] = fe / tot if tot > 0 else 0.0
        out[7, i] = fm_pos / tot if tot > 0 else 0.0
        out[8, i] = _ellipse(fx, fy, v2, C)
        out[9, i] = pw.electrical_power(fm, vi, Et, Mt)
        out[10, i] = pw.fuel_power(fe, vi, Et)
    return out, gear


# ---------------------------------------------------------------------------------
# the plain-Python reference
# ---------------------------------------------------------------------------------
_PLAIN: types.SimpleNamespace | None = None


def plain_python() -> types.SimpleNamespace:
    """Return every kernel of this module as plain Python (no numba anywhere).

    Each compiled function is rebuilt from its ``.py_func`` code in a namespace where
    the functions it calls are plain Python too (``lap.py_func`` alone would still call
    the compiled helpers). Used as the reference in the tests and the benchmark.
    """
    global _PLAIN
    if _PLAIN is None:
        ns: dict[str, Any] = dict(globals())
        names = [k for k, f in ns.items() if isinstance(f, CPUDispatcher)
                 and f.py_func.__module__ == __name__]
        py = axles.backend("python")  # the axle model's plain-Python twin
        ns["_fx_limit"], ns["_res"] = py.fx_limit, py.resistance
        ns["_pres"] = py.path_resistance
        ns["_fx_map"] = py.fx_map
        ns["_pm_fx"] = py.point_mass_fx_limit
        for k in names:
            f = ns[k].py_func
            ns[k] = types.FunctionType(f.__code__, ns, f.__name__, f.__defaults__,
                                       f.__closure__)
        _PLAIN = types.SimpleNamespace(**{k: ns[k] for k in names},
                                       _fx_limit=py.fx_limit, _res=py.resistance,
                                       _pres=py.path_resistance)
    return _PLAIN
