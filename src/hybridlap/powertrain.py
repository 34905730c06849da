"""The powertrain of :mod:`hybridlap.physics` as scalar numba functions (QSS channels).

:mod:`hybridlap.physics` writes the powertrain for arrays (numpy) and symbols (CasADi):
the gear choice, the engine's torque curve and wheel-force spline, the motor envelope,
the electrical and fuel power. The QSS solver's channel pass needs them at every point
of a lap, where numpy's temporaries (the gear choice builds several arrays per gear)
cost ten times the lap itself. Here are the same formulas, point by point, in the same
order of operations, so they give the same bits as the numpy functions (checked by
``tests/test_qss_channels.py`` on both bundled cars and on gearbox and motor variants):

* :func:`interp`: ``numpy.interp`` (numpy's algorithm: the slope of the interval,
  ``slope (x - x_j) + y_j``, the end values outside);
* :func:`gear_force`: :func:`hybridlap.physics.gear_choice` at one shaft speed;
* :func:`spline`: :class:`hybridlap.physics.CubicBSpline` (de Boor) at one point;
* :func:`engine_force`, :func:`engine_speed`, :func:`motor_torque`,
  :func:`motor_force`, :func:`regen_force`, :func:`electrical_power`,
  :func:`fuel_power`: the physics functions of the same names (``engine_force_max``,
  ``motor_force_max``, ...).

The car's parameters go in as float arrays built by :func:`pack` (cached per car), and
into the functions as tuples (:func:`etuple`, :func:`mtuple`; entries of an array read
in a loop cost several times more); each function reads the entries it needs (see
:data:`E_FIELDS`, :data:`M_FIELDS`). Arrays are not passed on through inlined functions
(in numba that costs reference counts in the loop, about ten times the arithmetic):
the table searches are written out where they are needed. Every function but
:func:`interp` (a call: it borrows its arrays) is inlined into its caller. Also
``gear_in_use`` (the gear alone, cheaper with ``shift="rpm"``) and ``energy_flows``
(the battery and fuel flows of :func:`hybridlap.energy.add_energy`, in one pass).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from . import axles
from .params import Vehicle

_JIT: dict[str, Any] = dict(cache=True, error_model="numpy")
#: inlined into the caller (no call with array arguments: each costs reference counts)
_INL: dict[str, Any] = dict(_JIT, inline="always")

#: engine and gearbox entries of ``E`` (SI; flags 0/1)
E_FIELDS = ("has_engine", "primary", "radius", "efficiency", "idle_speed", "rev_limit",
            "shift_blend", "band_offset", "shift_mode", "rev_cap", "rev_blend",
            "shift_speed", "u_end", "thermal_efficiency")
#: motor entries of ``M`` (SI; flags 0/1)
M_FIELDS = ("has_motor", "table", "peak_torque", "power_limit", "speed_zero_torque",
            "fade", "efficiency", "regen_efficiency", "regen")
#: ``shift_mode``: 0 ``shift="best"``, 1 ``"best"`` with a centred band, 2 ``"rpm"``
SHIFT_MODES = {("best", False): 0, ("best", True): 1, ("rpm", False): 2, ("rpm", True): 2}


@dataclass(frozen=True, eq=False)
class Packed:
    """A car's powertrain as arrays for the compiled functions (:func:`pack`)."""

    E: np.ndarray  #: :data:`E_FIELDS`
    ratios: np.ndarray  #: gear ratios (-)
    speed: np.ndarray  #: engine torque-table speeds (rad/s)
    torque: np.ndarray  #: engine torque-table torques (N*m)
    knots: np.ndarray  #: the engine spline's knots (m/s of shaft speed)
    coef: np.ndarray  #: the engine spline's coefficients (N)
    M: np.ndarray  #: :data:`M_FIELDS`
    mx: np.ndarray  #: motor table speeds, as :func:`hybridlap.physics.motor_torque_max`
    my: np.ndarray  #: motor table torques


@axles.by_identity
def pack(veh: Vehicle) -> Packed:
    """Return the powertrain of ``veh`` as the arrays the compiled functions read.

    Parameters
    ----------
    veh : Vehicle
        The car.

    Returns
    -------
    Packed
        Engine/gearbox entries :data:`E_FIELDS`, motor entries :data:`M_FIELDS` and the
        tables (zeros of length 2 for a part the car does not have).
    """
    from . import physics as ph

    e, gb, m = veh.engine, veh.gearbox, veh.motor
    z = np.zeros(2)
    r, eta = float(veh.tyre.radius), float(veh.driveline.efficiency)
    if e is not None and gb is not None:
        et = ph.engine_tables(veh)
        centred = gb.shift_band == "centred"
        shift = e.rev_limit if gb.shift_speed is None else min(gb.shift_speed, e.rev_limit)
        E = np.array([1.0, gb.primary, r, eta, e.idle_speed, e.rev_limit, gb.shift_blend,
                      0.5 * gb.shift_blend if centred else 0.0,
                      SHIFT_MODES[(gb.shift, centred)], 1.0 if gb.rev_cut == "cap" else 0.0,
                      gb.rev_blend, shift, et.u_end, e.thermal_efficiency], dtype=float)
        parts = (np.asarray(gb.ratios, dtype=float), np.asarray(e.speed, dtype=float),
                 np.asarray(e.torque, dtype=float), np.ascontiguousarray(et.spline.t),
                 np.ascontiguousarray(et.spline.c))
    else:
        E = np.zeros(len(E_FIELDS))
        E[1:4] = 1.0, r, eta
        parts = (z, z, z, z, z)
    if m is not None:
        table = bool(m.table_speed)
        M = np.array([1.0, 1.0 if table else 0.0, m.peak_torque, m.power_limit,
                      m.speed_zero_torque, m.fade, m.efficiency, ph.regen_efficiency(veh),
                      1.0 if veh.driveline.regen else 0.0], dtype=float)
        if table:  # padded as physics.motor_torque_max pads it
            ws, ts = list(m.table_speed), list(m.table_torque)
            if ws[0] > 0.0:
                ws, ts = [0.0, *ws], [ts[0], *ts]
            mx = np.array([*ws, ws[-1] * (1.0 + 1e-6), ws[-1] * 100.0])
            my = np.array([*ts, 0.0, 0.0])
        else:
            mx, my = z, z
    else:
        M, mx, my = np.zeros(len(M_FIELDS)), z, z
    return Packed(E, *parts, M, mx, my)


@njit(**_INL)
def etuple(E: np.ndarray) -> tuple:
    """``E`` as a tuple of floats: read so in a loop (array entries there cost more)."""
    return (E[0], E[1], E[2], E[3], E[4], E[5], E[6], E[7], E[8], E[9], E[10], E[11],
            E[12], E[13])


@njit(**_INL)
def mtuple(M: np.ndarray) -> tuple:
    """``M`` as a tuple of floats (as :func:`etuple`)."""
    return (M[0], M[1], M[2], M[3], M[4], M[5], M[6], M[7], M[8])


# ---------------------------------------------------------------------------------
# tables
# ---------------------------------------------------------------------------------
@njit(**_JIT)
def interp(x: float, xp: np.ndarray, fp: np.ndarray) -> float:
    """``numpy.interp(x, xp, fp)`` at one point (numpy's algorithm, the same bits).

    Not inlined (unlike the others): as a call it borrows its arrays, where inlined into
    the gear choice's loop it cost about half of the channel pass (measured).
    """
    n = xp.shape[0]
    if x != x:
        return x
    if x < xp[0]:
        return fp[0]
    if x > xp[n - 1]:
        return fp[n - 1]
    # the interval with xp[j] <= x < xp[j + 1] (unique: xp increases strictly), as numpy's
    # searchsorted(xp, x, side="right") - 1, written out (see the module's note); a short table by a
    # scan from the left (predictable branches), a long one by bisection
    if n <= 16:
        j = 0
        while j < n - 1 and xp[j + 1] <= x:
            j += 1
    else:
        lo, hi = 0, n
        while lo < hi:
            mid = (lo + hi) >> 1
            if xp[mid] <= x:
                lo = mid + 1
            else:
                hi = mid
        j = lo - 1
    if j >= n - 1:
        return fp[n - 1]
    if xp[j] == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    y = slope * (x - xp[j]) + fp[j]
    if y != y:
        y = slope * (x - xp[j + 1]) + fp[j + 1]
        if y != y and fp[j] == fp[j + 1]:
            y = fp[j]
    return y


@njit(**_INL)
def spline(u: float, t: np.ndarray, c: np.ndarray) -> float:
    """Cubic B-spline at ``u``: :class:`hybridlap.physics.CubicBSpline` (de Boor)."""
    nc = c.shape[0]
    lo, hi = 0, t.shape[0]  # searchsorted(t, u, side="right"), written out
    while lo < hi:
        mid = (lo + hi) >> 1
        if t[mid] <= u:
            lo = mid + 1
        else:
            hi = mid
    i = min(max(lo - 1, 3), nc - 1)
    d0, d1, d2, d3 = c[i - 3], c[i - 2], c[i - 1], c[i]
    # r = 1: j = 3, 2, 1; r = 2: j = 3, 2; r = 3: j = 3 (alpha from t[i-3+j], t[i+1+j-r])
    a = (u - t[i]) / (t[i + 3] - t[i])
    d3 = (1.0 - a) * d2 + a * d3
    a = (u - t[i - 1]) / (t[i + 2] - t[i - 1])
    d2 = (1.0 - a) * d1 + a * d2
    a = (u - t[i - 2]) / (t[i + 1] - t[i - 2])
    d1 = (1.0 - a) * d0 + a * d1
    a = (u - t[i]) / (t[i + 2] - t[i])
    d3 = (1.0 - a) * d2 + a * d3
    a = (u - t[i - 1]) / (t[i + 1] - t[i - 1])
    d2 = (1.0 - a) * d1 + a * d2
    a = (u - t[i]) / (t[i + 1] - t[i])
    return (1.0 - a) * d2 + a * d3


# ---------------------------------------------------------------------------------
# engine
# ---------------------------------------------------------------------------------
@njit(**_INL)
def _cut(omega: float, limit: float, band: float) -> float:
    """:func:`hybridlap.physics._cut` at one point (C1 smoothstep from 1 to 0)."""
    x = min(max((omega - (limit - band)) / band, 0.0), 1.0)
    return 1.0 - x * x * (3.0 - 2.0 * x)


@njit(**_INL)
def _cuts(u: float, E: tuple, ratios: np.ndarray, om: np.ndarray, cut: np.ndarray) -> None:
    """Fill each gear's crank speed ``om`` (rad/s) and cut weight ``cut`` at shaft speed ``u``."""
    ng = ratios.shape[0]
    primary, r, rev, band, off = E[1], E[2], E[5], E[6], E[7]
    rpm_shift = int(E[8]) == 2
    top = ng - 1
    for k in range(ng):
        o = u * primary * ratios[k] / r
        om[k] = o
        if k == top:
            if E[9] > 0.5:
                cut[k] = _cut(o, rev + E[10], E[10])
            else:
                cut[k] = _cut(o, rev, band)
        elif rpm_shift:  # shift="rpm": the weight kept before passing on
            cut[k] = _cut(o, E[11] + off, band)
        else:
            cut[k] = _cut(o, rev + off, band)


@njit(**_INL)
def _largest_share(cut: np.ndarray) -> tuple[float, int]:
    """Return the largest share of a gear in the ``shift="rpm"`` blend and its index.

    Each gear passes to the next over the band at the shift speed; the shares are
    multiplied as :func:`hybridlap.physics.gear_choice` builds them.
    """
    ng = cut.shape[0]
    top = ng - 1
    best, idx = -1.0, 0
    for j in range(ng):
        s = cut[j] if j < top else 1.0
        for k in range(j - 1, -1, -1):
            s = (1.0 - cut[k]) * s
        if s > best:
            best, idx = s, j
    return best, idx


@njit(**_INL)
def gear_force(u: float, E: tuple, ratios: np.ndarray, speed: np.ndarray,
               torque: np.ndarray, om: np.ndarray, cut: np.ndarray,
               f: np.ndarray) -> tuple[int, float]:
    """:func:`hybridlap.physics.gear_choice` at shaft speed ``u = v fd`` (m/s).

    ``om``, ``cut`` and ``f`` are scratch arrays of one entry per gear. Returns the gear
    carrying most of the force (1-based, 0 where none) and ``G(u)`` (N).
    """
    ng = ratios.shape[0]
    primary, r, eta, rev = E[1], E[2], E[3], E[5]
    mode = int(E[8])
    top = ng - 1
    _cuts(u, E, ratios, om, cut)
    # each gear's force (the rev-limit torque past it)
    for k in range(ng):
        w = max(min(om[k], rev), E[4])  # physics.engine_torque, written out
        tq = interp(w, speed, torque) if w <= E[5] * (1 + 1e-12) else 0.0
        f[k] = tq * primary * ratios[k] * eta / r
    if mode == 2:  # each gear passes to the next over the band at the shift speed
        g = f[top] * cut[top]
        for k in range(ng - 2, -1, -1):
            g = cut[k] * f[k] + (1.0 - cut[k]) * g
        best, idx = _largest_share(cut)
    elif mode == 1:  # best, centred: a gear competes with the higher gears' envelope
        g = f[top] * cut[top]
        for k in range(ng - 2, -1, -1):
            g = cut[k] * max(f[k], g) + (1.0 - cut[k]) * g
        best, idx = -math.inf, 0
        for k in range(ng):  # argmax of force * cut within the rev limit (top: always)
            val = f[k] * cut[k] if (k == top or om[k] <= rev * (1 + 1e-12)) else -1.0
            if val > best:
                best, idx = val, k
    else:  # best: the largest of the cut forces
        best, idx = -math.inf, 0
        for k in range(ng):
            val = f[k] * cut[k]
            if val > best:
                best, idx = val, k
        g = best
    return (idx + 1 if g > 0 else 0), max(g, 0.0)


@njit(**_INL)
def gear_in_use(u: float, E: tuple, ratios: np.ndarray, speed: np.ndarray,
                torque: np.ndarray, om: np.ndarray, cut: np.ndarray, f: np.ndarray) -> int:
    """Return the gear of :func:`gear_force` (1-based, 0 if none) at shaft speed ``u`` (m/s).

    With ``shift="rpm"`` the gear is the largest share of the blend, which needs the cut
    weights only; the force ``G`` is needed only for ``G > 0``. Every gear's force is
    ``>= 0`` (torques >= 0, validated), and ``G`` is built from products and sums of
    them with the shares' factors, so ``G > 0`` whenever the chosen gear's share, its
    force and (top gear) its rev cut are positive: then one torque look-up instead of one
    per gear. Otherwise (beyond the rev limit, a zero of the torque curve, or another
    shift rule) :func:`gear_force` decides, so the gear is always its gear.
    """
    if int(E[8]) != 2:
        return gear_force(u, E, ratios, speed, torque, om, cut, f)[0]
    primary, r, rev = E[1], E[2], E[5]
    _cuts(u, E, ratios, om, cut)
    best, idx = _largest_share(cut)
    w = max(min(om[idx], rev), E[4])
    tq = interp(w, speed, torque) if w <= E[5] * (1 + 1e-12) else 0.0
    fi = tq * primary * ratios[idx] * E[3] / r
    if best > 0.0 and fi * cut[idx] > 1e-200:  # (no underflow in G's products)
        return idx + 1
    return gear_force(u, E, ratios, speed, torque, om, cut, f)[0]


@njit(**_INL)
def engine_force(v: float, fd: float, E: tuple, knots: np.ndarray,
                 coef: np.ndarray) -> float:
    """:func:`hybridlap.physics.engine_force_max` (N) at ``v`` (m/s), final drive ``fd``."""
    if E[0] < 0.5:
        return 0.0 * v
    u = min(max(v * fd, 0.0), E[12])
    return fd * max(spline(u, knots, coef), 0.0)


@njit(**_INL)
def engine_speed(v: float, fd: float, gear: int, E: tuple, ratios: np.ndarray) -> float:
    """:func:`hybridlap.physics.engine_speed` (rad/s) at ``v`` in ``gear`` (:func:`gear_force`).

    The crank speed in the gear in use, idle while the clutch slips, 0 without a gear.
    """
    if E[0] < 0.5:
        return 0.0
    ratio = ratios[max(gear - 1, 0)]
    w = v / E[2] * E[1] * ratio * fd
    return max(w, E[4]) if gear > 0 else 0.0


@njit(**_INL)
def fuel_power(fe: float, v: float, E: tuple) -> float:
    """:func:`hybridlap.physics.engine_fuel_power` (W) of engine force ``fe`` (N) at ``v``."""
    if E[0] < 0.5:
        return 0.0 * v
    return fe * v / (E[3] * E[13])


# ---------------------------------------------------------------------------------
# motor
# ---------------------------------------------------------------------------------
@njit(**_INL)
def motor_torque(omega: float, M: tuple, regen: bool) -> float:
    """Return the analytic ``motor_torque_max`` (or ``motor_regen_torque_max``), N*m.

    A motor with a table: ``max(interp(omega, mx, my), 0)`` (:func:`pack`'s ``mx``, ``my``)
    instead, in the caller (an array passed on into inlined code costs reference
    counts).
    """
    w0 = M[4]
    p_over_w = M[3] / max(omega, 1e-6)
    a = M[2] + 0.0 * omega
    if regen:
        return min(a, p_over_w)
    fade = max((w0 - omega) / (M[5] * w0), 0.0)
    return min(min(a, p_over_w), min(M[2] * fade, p_over_w * fade))


@njit(**_INL)
def motor_speed(v: float, fd: float, mr: float, E: tuple) -> float:
    """:func:`hybridlap.physics.motor_speed` (rad/s): ``v / r mr fd``."""
    return v / E[2] * mr * fd


@njit(**_INL)
def motor_force(tm: float, fd: float, mr: float, E: tuple) -> float:
    """:func:`hybridlap.physics.motor_force_max` (N) of the full-load torque ``tm`` (N*m)."""
    return tm * mr * fd * E[3] / E[2]


@njit(**_INL)
def regen_force(tm: float, fd: float, mr: float, E: tuple) -> float:
    """:func:`hybridlap.physics.regen_force_max` (N, >= 0) of the regen torque ``tm``."""
    return tm * mr * fd / (E[3] * E[2])


@njit(**_INL)
def electrical_power(fm: float, v: float, E: tuple, M: tuple) -> float:
    """:func:`hybridlap.physics.motor_electrical_power` (W) of motor force ``fm`` (N)."""
    if M[0] < 0.5:
        return 0.0 * v
    eta_d = E[3]
    p = fm * v
    return max(p, 0.0) / (eta_d * M[6]) + min(p, 0.0) * (eta_d * M[7])


# ---------------------------------------------------------------------------------
# battery and fuel flows (hybridlap.energy)
# ---------------------------------------------------------------------------------
@njit(**_JIT)
def energy_flows(v: np.ndarray, fm_in: np.ndarray, fb_in: np.ndarray, fe: np.ndarray,
                 t: np.ndarray, lap_time: float, closed: bool, B: np.ndarray,
                 E: np.ndarray, M: np.ndarray) -> tuple:
    """Battery and fuel flows of a lap (:func:`hybridlap.energy.add_energy`), one pass.

    The rules of ``energy._flows`` (the regeneration clipped at the charge limit and
    blended to the brakes, motor electrical and terminal power, the battery current and
    power, fuel power), the running integrals of ``energy.cumulative`` and the terms
    ``0.5 (y_i + y_i+1) dt_i`` of each lap total (``energy._totals``; summed by the
    caller with ``numpy.sum``, as there), each with numpy's operations in numpy's order.
    ``B``: has_battery, V (V), R (ohm), aux (W), the charge limit (W, terminal), the
    fuel's lower heating value (J/kg; ``inf`` without an engine). Returns the float
    rows (14, n): fm, fb, p_term, p_motor, current, p_batt, p_fuel, battery_energy,
    fuel_mass and the five totals' terms (used, regen, p_term, fuel, p_motor); the
    number of terms (n closed, n - 1 open); whether the regeneration was clipped.
    """
    n = v.shape[0]
    out = np.empty((14, n))
    fm, fb = out[0], out[1]
    Et, Mt = etuple(E), mtuple(M)
    has_bat, V, R, aux, p_chg, lhv = B[0], B[1], B[2], B[3], B[4], B[5]
    clip = Mt[0] > 0.5 and math.isfinite(p_chg)
    eta = Et[3] * Mt[7]
    clipped = False
    for i in range(n):
        fmi, fbi = fm_in[i], fb_in[i]
        if clip:
            vi = v[i]
            fr_cap = (p_chg + aux) / (eta * vi) if vi > 1e-9 else math.inf
            if fmi < 0 and -fmi > fr_cap * (1 + 1e-9):
                clipped = True
                fbi = fbi + (-fmi - fr_cap)
                fmi = -fr_cap
        fm[i], fb[i] = fmi, fbi
        pm = electrical_power(fmi, v[i], Et, Mt)
        pt = pm + aux
        if has_bat > 0.5:
            cur = 2.0 * pt / (V + math.sqrt(max(V * V - 4.0 * R * pt, 0.0)))
            pb = V * cur
        else:
            cur, pb = 1.0 * pt, 1.0 * pt
        out[2, i], out[3, i], out[4, i], out[5, i] = pt, pm, cur, pb
        out[6, i] = fuel_power(fe[i], v[i], Et)
    # running integrals (numpy's cumsum runs in order) and the totals' interval terms
    out[7, 0], out[8, 0] = 0.0, 0.0
    ce, cf = 0.0, 0.0
    m = n if closed else n - 1
    for i in range(m):
        j = i + 1 if i + 1 < n else 0
        dt = t[j] - t[i] if i + 1 < n else lap_time - t[n - 1] + t[0]
        pb0, pb1 = out[5, i], out[5, j]
        if i + 1 < n:
            ce += 0.5 * (pb1 + pb0) * dt
            cf += 0.5 * (out[6, j] + out[6, i]) * dt
            out[7, j] = ce
            out[8, j] = cf
        out[9, i] = 0.5 * (max(pb0, 0.0) + max(pb1, 0.0)) * dt
        out[10, i] = 0.5 * (max(-pb0, 0.0) + max(-pb1, 0.0)) * dt
        out[11, i] = 0.5 * (out[2, i] + out[2, j]) * dt
        out[12, i] = 0.5 * (out[6, i] + out[6, j]) * dt
        out[13, i] = 0.5 * (out[3, i] + out[3, j]) * dt
    for i in range(n):
        out[8, i] = out[8, i] / lhv if math.isfinite(lhv) else 0.0
    return out, m, clipped
