"""The quasi-steady axle model: each formula written once, for numba, numpy and CasADi.

The car is a point mass with two axles (DESIGN.md, docs/load_transfer.md):

* normal loads per axle: static ``m g lr/l`` (front), ``m g lf/l`` (rear), plus the
  downforce split by ``aero.front_share``, minus (front) / plus (rear) the longitudinal
  load transfer ``m a_x h / l``;
* lateral force split by the moment balance: ``F_y lr/l`` front, ``F_y lf/l`` rear;
* per-axle friction ellipse ``(F_x,a / P_x,a)^2 + (F_y,a / P_y,a)^2 <= 1``, with the axle
  potentials ``P = sum over its two tyres of mu(F_z,i) F_z,i``; ``mu`` falls linearly with
  the tyre load (``tyre.dmu_x_dfz``, ``dmu_y_dfz``) and the tyre loads differ by the
  lateral load transfer ``|F_y,a| h / track_width`` when it is switched on;
* longitudinal force split: drive on the driven axle (``driveline.driven_axle``), braking on
  both by ``chassis.brake_balance`` (a fixed front share, or ``"ideal"``). All-wheel drive
  (an ideal centre differential) and the ideal balance use both axles' remaining
  capacity ``C_a = P_x,a sqrt(1 - (F_y,a / P_y,a)^2)``: the force is shared in proportion
  to ``C_f : C_r`` (:func:`capacity_front_share`), so its limit is ``C_f + C_r`` (the
  largest total force with each axle inside its own ellipse);
* resistance: drag plus rolling resistance ``c_rr F_z`` on the total load;
* steer drag (``chassis.steer_drag``, off by default): the front wheels steered to the
  kinematic angle ``tan(delta) = l kappa`` of the path curvature ``kappa = F_y / (m v^2)``;
  the front lateral force ``F_yf`` then has the longitudinal component
  ``F_yf tan(delta) = lr F_y^2 / (m v^2)`` against the motion, which the driven axle
  carries on top of the resistance (:func:`path_resistance`), and the front tyres carry
  ``F_yf / cos(delta)`` in their ellipse (:func:`tyre_lateral_split`). ``R`` below is
  the path resistance.

With ``cog_height`` 0, ``driven_axle = "all"``, the ideal brake balance and the default
aero balance (and no steer drag) this is the single friction ellipse of the point mass,
algebraically.

Every formula is a plain function of scalars and the parameter tuple ``P``
(:func:`pack`) using only arithmetic and the three primitives ``sqrt``, ``fmax``, ``fmin``
(bound here to ``math.sqrt``, ``max``, ``min``). The same source is compiled three ways
(:func:`backend`): ``"numba"`` (``numba.njit`` of these functions, for the QSS kernel),
``"numpy"`` (primitives ``np.sqrt``, ``np.maximum``, ``np.minimum``: elementwise on arrays)
and ``"casadi"`` (``ca.sqrt``, ``ca.fmax``, ``ca.fmin``: symbolic, for the OCP). Branches
test only entries of ``P`` (Python floats), never a state, so they are fixed when a
backend evaluates them.
"""

from __future__ import annotations

import functools
import math
import types
from typing import Any

from .params import G, Vehicle

sqrt = math.sqrt
fmax = max
fmin = min

#: names and meaning of the entries of the parameter tuple (all SI)
FIELDS = (
    ("m", "kg", "mass"),
    ("g", "m/s^2", "gravity"),
    ("lf", "m", "centre of gravity to front axle"),
    ("lr", "m", "centre of gravity to rear axle"),
    ("h", "m", "centre of gravity height"),
    ("inv_tw", "1/m", "1 / track width if lateral load transfer is on, else 0"),
    ("aero_front", "-", "front share of the downforce"),
    ("lift", "kg/m", "downforce per v^2, rho C_L A / 2"),
    ("drag", "kg/m", "drag per v^2, rho C_D A / 2"),
    ("crr", "-", "rolling resistance coefficient"),
    ("mu_x", "-", "longitudinal friction coefficient at the nominal load"),
    ("mu_y", "-", "lateral friction coefficient at the nominal load"),
    ("dmu_x", "1/N", "load sensitivity of mu_x"),
    ("dmu_y", "1/N", "load sensitivity of mu_y"),
    ("fz0", "N", "nominal tyre load"),
    ("rwd", "-", "1 if only the rear axle is driven, 0 for all"),
    ("brake_front", "-", "fixed front brake share, or -1 for the ideal balance"),
    ("point_mass", "-", "1 if the model is the point mass's single ellipse, else 0"),
    ("steer", "-", "1 if the front axle's steer drag is on (chassis.steer_drag), else 0"),
)
(M, GRAV, LF, LR, H, INV_TW, AERO_F, LIFT, DRAG, CRR, MUX, MUY, DMUX, DMUY, FZ0, RWD,
 BRAKE_F, PM, STEER) = range(len(FIELDS))


def by_identity(fn: Any) -> Any:
    """Memoise ``fn(veh)`` by the vehicle's identity in front of its own cache.

    Hashing a :class:`Vehicle` (nested frozen dataclasses) costs about 15 us, more than
    a QSS lap's set-up; the same object is looked up without hashing it.
    """
    memo: dict[int, tuple[Any, Any]] = {}

    @functools.wraps(fn)
    def cached(veh: Any) -> Any:
        hit = memo.get(id(veh))
        if hit is not None and hit[0] is veh:
            return hit[1]
        out = fn(veh)
        if len(memo) >= 256:
            memo.clear()
        memo[id(veh)] = (veh, out)  # holds veh: its id is not reused while here
        return out

    return cached


@by_identity
@functools.lru_cache(maxsize=256)
def pack(veh: Vehicle) -> tuple[float, ...]:
    """Return the parameter tuple ``P`` of :data:`FIELDS` for ``veh`` (SI floats).

    Parameters
    ----------
    veh : Vehicle
        The car.

    Returns
    -------
    tuple of float
        One entry per :data:`FIELDS` row.
    """
    ch, a, t = veh.chassis, veh.aero, veh.tyre
    lf, lr = ch.lf, ch.lr
    share = lr / (lf + lr) if a.front_share is None else a.front_share
    inv_tw = 1.0 / ch.track_width if ch.lateral_load_transfer and ch.track_width else 0.0
    bal = -1.0 if ch.brake_balance == "ideal" else float(ch.brake_balance)
    rwd = 1.0 if veh.driveline.driven_axle == "rear" else 0.0
    # the point mass: both axles' ellipses are the one ellipse scaled by the static share
    # (no load transfer, no load sensitivity, the static aero balance, both sides split
    # ideally); its load-proportional split is then the capacity split, written as today
    pm = (float(ch.cog_height) == 0.0 and rwd == 0.0 and bal < 0.0 and t.dmu_x_dfz == 0.0
          and t.dmu_y_dfz == 0.0 and share == lr / (lf + lr) and not ch.steer_drag)
    return (float(veh.mass), G, float(lf), float(lr), float(ch.cog_height), inv_tw,
            float(share), 0.5 * a.air_density * a.cl_a, 0.5 * a.air_density * a.cd_a,
            float(t.rolling_resistance), float(t.mu_x), float(t.mu_y), float(t.dmu_x_dfz),
            float(t.dmu_y_dfz), float(t.nominal_load), rwd, bal, 1.0 if pm else 0.0,
            1.0 if ch.steer_drag else 0.0)


def is_point_mass(veh: Vehicle) -> bool:
    """Whether the axle model of ``veh`` reduces to the single point-mass ellipse."""
    return pack(veh)[PM] == 1.0


def has_free_split(veh: Vehicle) -> bool:
    """Whether a side of the force split is free (all-wheel drive or the ideal balance).

    True unless ``veh`` is the point mass (whose split is fixed by its loads) or has
    rear drive with a fixed brake balance. The OCP then has the front share as a control.

    Parameters
    ----------
    veh : Vehicle
        The car.

    Returns
    -------
    bool
    """
    P = pack(veh)
    return P[PM] == 0.0 and (P[RWD] == 0.0 or P[BRAKE_F] < 0.0)


def without_load_transfer(veh: Vehicle) -> Vehicle:
    """Return ``veh`` as the point mass: no load transfer, one friction ellipse.

    Sets ``chassis.cog_height`` 0, ``driveline.driven_axle = "all"``, the ideal brake
    balance, no lateral load transfer, the default aero balance, no tyre load
    sensitivity and no steer drag; everything else (geometry, powertrain) is kept.

    Parameters
    ----------
    veh : Vehicle
        The car.

    Returns
    -------
    Vehicle
        A validated copy (:func:`is_point_mass` is true for it).
    """
    return veh.with_({"chassis.cog_height": 0.0, "driveline.driven_axle": "all",
                      "chassis.brake_balance": "ideal",
                      "chassis.lateral_load_transfer": False, "aero.front_share": None,
                      "tyre.dmu_x_dfz": 0.0, "tyre.dmu_y_dfz": 0.0,
                      "chassis.steer_drag": False})


def with_load_transfer(veh: Vehicle, cog_height: float, driven_axle: str = "rear") -> Vehicle:
    """Return ``veh`` with the axle model switched on.

    Parameters
    ----------
    veh : Vehicle
        The car (its ``lf``, ``lr`` and other chassis keys are kept).
    cog_height : float
        Centre-of-gravity height (m); the bundled paper car's estimate is 0.30 m
        (``vehicles/paper.toml``).
    driven_axle : {"rear", "all"}
        The driven axle.

    Returns
    -------
    Vehicle
        A validated copy.
    """
    return veh.with_({"chassis.cog_height": cog_height, "driveline.driven_axle": driven_axle})


# ---------------------------------------------------------------------------------
# the formulas (scalars; primitives sqrt, fmax, fmin only)
# ---------------------------------------------------------------------------------
def total_load(v2: Any, P: tuple) -> Any:
    """Total normal load ``m g + rho C_L A v^2 / 2`` (N) at ``v2 = v^2`` (m^2/s^2)."""
    return P[0] * P[1] + P[7] * v2


def drag_force(v2: Any, P: tuple) -> Any:
    """Aerodynamic drag ``rho C_D A v^2 / 2`` (N) at ``v2 = v^2``."""
    return P[8] * v2


def resistance(v2: Any, P: tuple) -> Any:
    """Drag plus rolling resistance on the total load (N) at ``v2 = v^2``."""
    return drag_force(v2, P) + P[9] * total_load(v2, P)


def steer_tan(v2: Any, fy: Any, P: tuple) -> Any:
    """Kinematic steer ``tan(delta) = l kappa`` (-) of the path ``kappa = fy / (m v^2)``.

    ``v2 = v^2`` (m^2/s^2), ``fy`` the total lateral force (N). Only with the steer drag
    on (``chassis.steer_drag``); 0 at ``v2 = 0`` (where ``fy = m v^2 kappa`` is 0 too).
    """
    return (P[2] + P[3]) * fy / (P[0] * fmax(v2, 1e-12))


def steer_drag(v2: Any, fy: Any, P: tuple) -> Any:
    """Drag (N, >= 0) of the steered front axle: ``F_yf tan(delta) = lr fy^2 / (m v^2)``.

    ``F_yf = fy lr / l`` (:func:`lateral_split`) at the kinematic steer
    :func:`steer_tan`; 0 unless ``chassis.steer_drag`` is on.
    """
    if P[18] == 0.0:
        return 0.0 * fy
    return lateral_split(fy, P)[0] * steer_tan(v2, fy, P)


def path_resistance(v2: Any, fy: Any, P: tuple) -> Any:
    """Resistance (N) the tyres' longitudinal forces overcome at ``v^2`` with lateral ``fy``.

    :func:`resistance` plus, with ``chassis.steer_drag``, :func:`steer_drag`;
    exactly :func:`resistance` without it.
    """
    if P[18] == 0.0:
        return resistance(v2, P)
    return resistance(v2, P) + steer_drag(v2, fy, P)


def tyre_lateral_split(v2: Any, fy: Any, P: tuple) -> tuple[Any, Any]:
    """Front and rear tyre lateral forces (N) that hold the car's lateral force ``fy``.

    :func:`lateral_split`; with ``chassis.steer_drag`` the front tyres, steered by
    ``delta`` (:func:`steer_tan`), carry ``F_yf / cos(delta) = F_yf sqrt(1 + tan^2)``.
    """
    fyf, fyr = lateral_split(fy, P)
    if P[18] == 0.0:
        return fyf, fyr
    t = steer_tan(v2, fy, P)
    return fyf * sqrt(1.0 + t * t), fyr


def axle_loads(v2: Any, ax: Any, P: tuple) -> tuple[Any, Any]:
    """Front and rear normal loads (N) at ``v2 = v^2`` and acceleration ``ax`` (m/s^2).

    Static share, downforce by the aero balance, and the quasi-steady longitudinal load
    transfer ``m a_x h / l`` (from the front to the rear when accelerating).
    """
    m, lf, lr = P[0], P[2], P[3]
    l_ = lf + lr
    lift = P[7] * v2
    dz = m * ax * P[4] / l_
    fzf = m * P[1] * lr / l_ + P[6] * lift - dz
    fzr = m * P[1] * lf / l_ + (1.0 - P[6]) * lift + dz
    return fzf, fzr


def lateral_split(fy: Any, P: tuple) -> tuple[Any, Any]:
    """Front and rear lateral forces (N) of a total ``fy`` (N): the yaw moment balance."""
    l_ = P[2] + P[3]
    return fy * (P[3] / l_), fy * (P[2] / l_)


def axle_potentials(fz: Any, fy: Any, P: tuple) -> tuple[Any, Any]:
    """Longitudinal and lateral force potentials (N) of an axle with load ``fz`` (N).

    ``fy`` is the axle's lateral force (N); with lateral load transfer the outer tyre
    carries ``fz/2 + |fy| h / track_width`` (the inner tyre never below 0). Each tyre's
    potential is ``(mu + dmu_dfz (F_z,i - F_z0)) F_z,i``.
    """
    if P[12] == 0.0 and P[13] == 0.0:
        return P[10] * fz, P[11] * fz
    if P[5] == 0.0:
        half = 0.5 * fz
        px = 2.0 * (P[10] + P[12] * (half - P[14])) * half
        py = 2.0 * (P[11] + P[13] * (half - P[14])) * half
        return px, py
    d = fmax(fy, -fy) * P[4] * P[5]
    fi = fmax(0.5 * fz - d, 0.0)
    fo = fz - fi
    px = (P[10] + P[12] * (fo - P[14])) * fo + (P[10] + P[12] * (fi - P[14])) * fi
    py = (P[11] + P[13] * (fo - P[14])) * fo + (P[11] + P[13] * (fi - P[14])) * fi
    return px, py


def capacity_front_share(cf: Any, cr: Any) -> Any:
    """Front share (-) of a force split by the axles' remaining capacities (N).

    ``C_f / (C_f + C_r)`` (0 if both are 0): every axle then carries the same fraction
    ``|F_x| / (C_f + C_r)`` of its capacity, so both reach their ellipse together at
    ``|F_x| = C_f + C_r``, the largest total any split allows.
    """
    return cf / fmax(cf + cr, 1e-300)


def drive_front_share(fzf: Any, fzr: Any, cf: Any, cr: Any, P: tuple) -> Any:
    """Front axle's share (-) of a drive force.

    0 for rear drive; for all-wheel drive the capacity split (:func:`capacity_front_share`
    of the capacities ``cf``, ``cr``, N), which for the point mass is ``F_zf / F_z``
    (the loads ``fzf``, ``fzr``, N), written so.
    """
    if P[15] > 0.5:
        return 0.0 * fzf
    if P[17] > 0.5:
        return fzf / (fzf + fzr)
    return capacity_front_share(cf, cr)


def brake_front_share(fzf: Any, fzr: Any, cf: Any, cr: Any, P: tuple) -> Any:
    """Front axle's share (-) of a braking force.

    The fixed balance, or for the ideal balance the capacity split (as
    :func:`drive_front_share`; ``F_zf / F_z`` for the point mass and in straight-line
    braking without load sensitivity).
    """
    if P[16] >= 0.0:
        return P[16] + 0.0 * fzf
    if P[17] > 0.5:
        return fzf / (fzf + fzr)
    return capacity_front_share(cf, cr)


def split_forces(fx: Any, wd: Any, wb: Any) -> tuple[Any, Any]:
    """Front and rear tyre forces (N) of ``fx`` (N) split by front shares (-).

    ``wd`` applies to a drive force (``fx > 0``), ``wb`` to a braking force.
    """
    pos = fmax(fx, 0.0)
    neg = fmin(fx, 0.0)
    fxf = wd * pos + wb * neg
    return fxf, fx - fxf


def longitudinal_split(fx: Any, fzf: Any, fzr: Any, cf: Any, cr: Any,
                       P: tuple) -> tuple[Any, Any]:
    """Front and rear longitudinal tyre forces (N) of a total ``fx`` (N; < 0 braking).

    ``fzf``, ``fzr``: axle loads (N); ``cf``, ``cr``: the axles' remaining capacities
    (N, :func:`axle_fx_capacity`).
    """
    return split_forces(fx, drive_front_share(fzf, fzr, cf, cr, P),
                        brake_front_share(fzf, fzr, cf, cr, P))


def controlled_split(fx: Any, w: Any, P: tuple) -> tuple[Any, Any]:
    """Front and rear tyre forces (N) of ``fx`` (N) with a chosen front share ``w`` (-).

    ``w`` (in [0, 1]; the OCP's control) splits the free side(s) (:func:`has_free_split`):
    the drive of an all-wheel-driven car, the braking with the ideal balance; rear drive
    stays on the rear and a fixed balance stays fixed. The largest ``|fx|`` some ``w``
    allows within both ellipses is :func:`fx_limit`'s.
    """
    wd = 0.0 * w if P[15] > 0.5 else w
    wb = P[16] + 0.0 * w if P[16] >= 0.0 else w
    return split_forces(fx, wd, wb)


def axle_usage(fx: Any, fy: Any, px: Any, py: Any) -> Any:
    """Friction-ellipse use ``(F_x/P_x)^2 + (F_y/P_y)^2`` (-) of one axle; feasible <= 1."""
    return (fx / px) ** 2 + (fy / py) ** 2


def point_mass_fx_limit(v2: Any, fy: Any, P: tuple) -> Any:
    """Longitudinal force (N, >= 0) the point mass's one ellipse leaves at ``v2 = v^2``.

    ``mu_x sqrt(F_z^2 - (F_y / mu_y)^2)`` with the total load ``F_z`` and lateral force
    ``fy`` (N); 0 beyond the ellipse. For the point mass (:func:`is_point_mass`) this is
    :func:`fx_map` (each axle's capacity over its load share, ``P_x,a sqrt(1 - (F_y,a /
    P_y,a)^2) F_z / F_z,a``) algebraically, with fewer operations (equal to rounding).
    """
    fz = total_load(v2, P)
    q = fy * (1.0 / P[11])
    return P[10] * sqrt(fmax(fz * fz - q * q, 0.0))


def axle_fx_capacity(fy: Any, px: Any, py: Any) -> Any:
    """Longitudinal force left on an axle (N, >= 0) after its lateral force ``fy`` (N)."""
    r = 1.0 - (fy / py) ** 2
    return px * sqrt(fmax(r, 0.0))


# ---------------------------------------------------------------------------------
# limits (iterative: numba and plain Python only; the OCP has a_x as an unknown instead)
# ---------------------------------------------------------------------------------
def fx_map(v2: float, fy: float, x: float, sign: float, P: tuple) -> float:
    """Largest longitudinal force magnitude (N) the axles carrying it allow, loads fixed.

    The loads are those at ``a_x = (sign x - R) / m`` (``sign`` +1 drive, -1 braking);
    an axle that carries no share of the force is not checked here (see
    :func:`fx_limit`).
    """
    r = path_resistance(v2, fy, P)
    ax = (sign * x - r) / P[0]
    fzf, fzr = axle_loads(v2, ax, P)
    fyf, fyr = tyre_lateral_split(v2, fy, P)
    pxf, pyf = axle_potentials(fzf, fyf, P)
    pxr, pyr = axle_potentials(fzr, fyr, P)
    cf = axle_fx_capacity(fyf, pxf, pyf)
    cr = axle_fx_capacity(fyr, pxr, pyr)
    if sign > 0.0:
        wf = drive_front_share(fzf, fzr, cf, cr, P)
    else:
        wf = brake_front_share(fzf, fzr, cf, cr, P)
    wr = 1.0 - wf
    lim = math.inf
    if wf > 1e-12:
        lim = fmin(lim, cf / wf)
    if wr > 1e-12:
        lim = fmin(lim, cr / wr)
    return fmax(lim, 0.0)


def idle_axle_usage(v2: float, fy: float, x: float, sign: float, P: tuple) -> float:
    """Ellipse use (-) of an axle that carries none of the force ``sign x`` (else 0)."""
    r = path_resistance(v2, fy, P)
    ax = (sign * x - r) / P[0]
    fzf, fzr = axle_loads(v2, ax, P)
    fyf, fyr = tyre_lateral_split(v2, fy, P)
    pxf, pyf = axle_potentials(fzf, fyf, P)
    pxr, pyr = axle_potentials(fzr, fyr, P)
    cf = axle_fx_capacity(fyf, pxf, pyf)
    cr = axle_fx_capacity(fyr, pxr, pyr)
    if sign > 0.0:
        wf = drive_front_share(fzf, fzr, cf, cr, P)
    else:
        wf = brake_front_share(fzf, fzr, cf, cr, P)
    u = 0.0
    if wf <= 1e-12:
        u = fmax(u, axle_usage(0.0, fyf, pxf, pyf) if pyf > 0.0 else math.inf)
    if wf >= 1.0 - 1e-12:
        u = fmax(u, axle_usage(0.0, fyr, pxr, pyr) if pyr > 0.0 else math.inf)
    return u


def usage_at(v2: float, fy: float, x: float, sign: float, P: tuple) -> float:
    """Larger axle ellipse use (-) with longitudinal force ``sign x`` (N) at ``v^2``.

    The loads are those at ``a_x = (sign x - R) / m``; ``inf`` if an axle lifts.
    """
    r = path_resistance(v2, fy, P)
    fx = sign * x
    fzf, fzr = axle_loads(v2, (fx - r) / P[0], P)
    if fzf <= 0.0 or fzr <= 0.0:
        return math.inf
    fyf, fyr = tyre_lateral_split(v2, fy, P)
    pxf, pyf = axle_potentials(fzf, fyf, P)
    pxr, pyr = axle_potentials(fzr, fyr, P)
    if pxf <= 0.0 or pyf <= 0.0 or pxr <= 0.0 or pyr <= 0.0:
        return math.inf
    fxf, fxr = longitudinal_split(fx, fzf, fzr, axle_fx_capacity(fyf, pxf, pyf),
                                  axle_fx_capacity(fyr, pxr, pyr), P)
    return fmax(axle_usage(fxf, fyf, pxf, pyf), axle_usage(fxr, fyr, pxr, pyr))


def residual(kind: int, a: float, b: float, x: float, sign: float, P: tuple) -> float:
    """Return the root-finding residual of the limit solvers (< 0 feasible).

    ``kind`` 0: :func:`usage_at` ``(v2=a, fy=b, x, sign) - 1`` (a longitudinal force
    ``x``, N); 1: :func:`steady_usage` ``(q=x, kappa=a) - 1`` (a steady ``v^2``).
    """
    if kind == 0:
        return usage_at(a, b, x, sign, P) - 1.0
    return steady_usage(x, a, P) - 1.0


def bracket_near(kind: int, a: float, b: float, sign: float, P: tuple, x0: float,
                 cap: float, lo: float, flo: float, hi: float,
                 fhi: float) -> tuple[float, float, float, float]:
    """Narrow a bracket ``lo < hi`` (residual(lo) <= 0 < residual(hi)) around an estimate.

    From ``x0`` (a root estimate inside ``(lo, hi)``), steps of 1e-3 ``x0`` growing
    eightfold towards the root until the sign changes; never beyond ``lo``, ``hi`` or
    ``cap``. With a good estimate this costs two or three residuals, where bisection or
    doubling from a cold bracket costs about ten. ``hi`` may be ``inf`` (unbounded; then
    ``fhi`` is ``inf`` too and stays so if no sign change is found below ``cap``).
    """
    if not (lo < x0 < hi) or x0 >= cap:
        return lo, flo, hi, fhi
    f0 = residual(kind, a, b, x0, sign, P)
    d = 1e-3 * x0
    if f0 <= 0.0:
        lo, flo = x0, f0
        for _ in range(40):
            x = x0 + d
            if x >= hi or x > cap:
                break
            fx = residual(kind, a, b, x, sign, P)
            if fx > 0.0:
                return lo, flo, x, fx
            lo, flo = x, fx
            d *= 8.0
        return lo, flo, hi, fhi
    hi, fhi = x0, f0
    for _ in range(40):
        x = x0 - d
        if x <= lo:
            break
        fx = residual(kind, a, b, x, sign, P)
        if fx <= 0.0:
            return x, fx, hi, fhi
        hi, fhi = x, fx
        d *= 8.0
    return lo, flo, hi, fhi


def regula_falsi(kind: int, a: float, b: float, sign: float, P: tuple, lo: float, flo: float,
                 hi: float, fhi: float, atol: float, rtol: float, maxit: int) -> float:
    """Largest ``x`` with a residual <= 0 (:func:`residual`), from a bracket ``[lo, hi]``.

    Bracketed regula falsi (Illinois), bisecting where the residual is ``inf``, until
    ``hi - lo <= atol + rtol hi``; returns the feasible end ``lo``.
    """
    side = 0
    for _ in range(maxit):
        if hi - lo <= atol + rtol * hi:
            break
        if fhi == math.inf:
            c = 0.5 * (lo + hi)
        else:
            c = (lo * fhi - hi * flo) / (fhi - flo)
            if not lo < c < hi:
                c = 0.5 * (lo + hi)
                if not lo < c < hi:
                    break
        fc = residual(kind, a, b, c, sign, P)
        if fc <= 0.0:
            lo, flo = c, fc
            if side == -1:
                fhi *= 0.5
            side = -1
        else:
            hi, fhi = c, fc
            if side == 1:
                flo *= 0.5
            side = 1
        if fc == 0.0:
            break
    return lo


def fx_limit(v2: float, fy: float, xmax: float, sign: float, P: tuple) -> float:
    """Largest longitudinal force magnitude (N) at ``v^2`` with total lateral force ``fy``.

    ``sign`` +1: drive, at most ``xmax`` (the powertrain's force); -1: braking (``xmax``
    inf). Without load transfer the axle loads do not depend on the force and
    :func:`fx_map` is the answer in closed form. With it, the loads follow the
    acceleration the force itself gives, ``a_x = (sign x - R) / m``: the largest ``x``
    with every axle in its ellipse (:func:`usage_at`, which rises with ``x``) is found
    by bracketed regula falsi (Illinois, :func:`regula_falsi`) to rounding, so the fixed
    point is exact. An uncapped force (braking) starts its bracket at the fixed-load
    estimate (two fixed-point steps of :func:`fx_map`, :func:`bracket_near`); a capped
    drive force from ``[0, xmax]``. Where even coasting overloads an axle
    (near the cornering limit of a rear-driven car), the search starts from the steady
    force ``R`` (``a_x = 0``); if that is not feasible either, the steady force is
    returned (the speed limits cap such points).
    """
    if P[4] == 0.0:  # no load transfer: the loads do not depend on the force
        x = fmin(xmax, fx_map(v2, fy, 0.0, sign, P))
        # an axle carrying none of the force (rear drive, a balance of 0 or 1, or no
        # capacity left for the capacity split) must still hold its lateral force
        idle = P[17] < 0.5
        if idle and idle_axle_usage(v2, fy, x, sign, P) > 1.0:
            return 0.0
        return x
    lo = 0.0
    flo = usage_at(v2, fy, lo, sign, P) - 1.0
    if flo > 0.0:
        if sign < 0.0:  # not even coasting keeps the axles in their ellipses
            return 0.0
        # coasting moves load off the driven rear axle: near the steady cornering limit
        # only the steady force (a_x = 0) is feasible; the largest one lies above it
        lo = fmin(path_resistance(v2, fy, P), xmax)
        flo = usage_at(v2, fy, lo, sign, P) - 1.0
        if flo > 0.0:
            return lo
    hi, fhi = math.inf, math.inf
    if sign > 0.0 and xmax < math.inf:
        hi = xmax
        fhi = usage_at(v2, fy, hi, sign, P) - 1.0
        if fhi <= 0.0:
            return xmax
    else:  # no cap on the force: narrow from the fixed-load estimate (the loads at the
        # acceleration of the limit at x = lo). Not for a capped drive force: there the
        # estimate is often far off (the idle front axle binds as it unloads), and the
        # bracket [lo, xmax] costs fewer evaluations (docs/qss_speed.md)
        x0 = fx_map(v2, fy, fx_map(v2, fy, lo, sign, P), sign, P)
        lo, flo, hi, fhi = bracket_near(0, v2, fy, sign, P, x0, math.inf, lo, flo, hi, fhi)
    if hi == math.inf:  # no sign change near the estimate: double from it
        hi = fx_map(v2, fy, lo, sign, P) + 1.0
        if hi <= lo:
            hi = 2.0 * lo + 1.0
        fhi = usage_at(v2, fy, hi, sign, P) - 1.0
        for _ in range(60):
            if fhi > 0.0:
                break
            lo, flo = hi, fhi
            hi = 2.0 * hi
            fhi = usage_at(v2, fy, hi, sign, P) - 1.0
    return regula_falsi(0, v2, fy, sign, P, lo, flo, hi, fhi, 1e-13, 1e-13, 100)


def steady_usage(q: float, kappa: float, P: tuple) -> float:
    """Largest axle ellipse use (-) cornering steadily at ``v^2 = q`` on ``kappa`` (1/m).

    Steady: ``a_x = 0``, the driven axle(s) supply the resistance.
    """
    fy = P[0] * q * abs(kappa)
    r = path_resistance(q, fy, P)
    fzf, fzr = axle_loads(q, 0.0, P)
    if fzf <= 0.0 or fzr <= 0.0:
        return math.inf
    fyf, fyr = tyre_lateral_split(q, fy, P)
    pxf, pyf = axle_potentials(fzf, fyf, P)
    pxr, pyr = axle_potentials(fzr, fyr, P)
    if pxf <= 0.0 or pyf <= 0.0 or pxr <= 0.0 or pyr <= 0.0:
        return math.inf
    wf = drive_front_share(fzf, fzr, axle_fx_capacity(fyf, pxf, pyf),
                           axle_fx_capacity(fyr, pxr, pyr), P)
    return fmax(axle_usage(wf * r, fyf, pxf, pyf), axle_usage((1.0 - wf) * r, fyr, pxr, pyr))


def corner_speed2(kappa: float, P: tuple) -> float:
    """Steady cornering limit ``v^2`` (m^2/s^2) on curvature ``kappa`` (1/m); inf if none.

    The root where :func:`steady_usage` reaches 1, by regula falsi (Illinois,
    :func:`regula_falsi`) to rounding (a numeric root of the exact equation). The bracket
    starts at the point mass's lateral limit ``mu_y m g / (m |kappa| - mu_y rho C_L A /
    2)`` (:func:`bracket_near`); failing that, by doubling from 1 m^2/s^2.
    """
    if steady_usage(0.0, kappa, P) > 1.0:
        return 0.0
    lo, flo = 0.0, steady_usage(0.0, kappa, P) - 1.0
    hi, fhi = math.inf, math.inf
    den = P[0] * fmax(kappa, -kappa) - P[11] * P[7]
    if den > 0.0:
        q0 = P[11] * P[0] * P[1] / den
        lo, flo, hi, fhi = bracket_near(1, kappa, 0.0, 1.0, P, q0, 1e7, lo, flo, hi, fhi)
    if hi == math.inf:  # no sign change near the estimate: double from 1 (or lo)
        hi = 1.0
        while hi <= lo:
            hi = 2.0 * hi
        fhi = steady_usage(hi, kappa, P) - 1.0
        while fhi <= 0.0:
            lo, flo = hi, fhi
            hi = 2.0 * hi
            if hi > 1e7:
                return math.inf
            fhi = steady_usage(hi, kappa, P) - 1.0
    return regula_falsi(1, kappa, 0.0, 1.0, P, lo, flo, hi, fhi, 0.0, 1e-15, 200)


def corner_speeds(kappa: Any, P: tuple) -> Any:
    """Steady cornering limit ``v`` (m/s) at each curvature of the array ``kappa`` (1/m)."""
    out = kappa * 0.0
    for i in range(kappa.shape[0]):
        out[i] = sqrt(corner_speed2(kappa[i], P))
    return out


def fx_limits(v2: Any, fy: Any, xmax: Any, sign: float, P: tuple) -> Any:
    """:func:`fx_limit` at each point of the arrays ``v2``, ``fy``, ``xmax``."""
    out = v2 * 0.0
    for i in range(v2.shape[0]):
        out[i] = fx_limit(v2[i], fy[i], xmax[i], sign, P)
    return out


FORMULAS = ("total_load", "drag_force", "resistance", "axle_loads", "lateral_split",
            "steer_tan", "steer_drag", "path_resistance", "tyre_lateral_split",
            "axle_potentials", "capacity_front_share", "drive_front_share",
            "brake_front_share", "split_forces", "longitudinal_split", "controlled_split",
            "axle_usage", "axle_fx_capacity", "point_mass_fx_limit")
#: solvers without loops, inlined into their callers by numba
INLINE_SOLVERS = ("fx_map", "idle_axle_usage", "usage_at", "steady_usage", "residual")
#: the iterative limit solvers (numba and plain Python backends only)
SOLVERS = ("fx_map", "idle_axle_usage", "usage_at", "steady_usage", "residual", "bracket_near",
           "regula_falsi", "fx_limit", "corner_speed2", "corner_speeds", "fx_limits")


# ---------------------------------------------------------------------------------
# backends
# ---------------------------------------------------------------------------------
def _primitives(name: str) -> dict[str, Any]:
    if name == "numba":
        return {"sqrt": math.sqrt, "fmax": max, "fmin": min}
    if name == "python":
        return {"sqrt": math.sqrt, "fmax": max, "fmin": min}
    if name == "numpy":
        import numpy as np

        return {"sqrt": np.sqrt, "fmax": np.maximum, "fmin": np.minimum}
    if name == "casadi":
        import casadi as ca

        return {"sqrt": ca.sqrt, "fmax": ca.fmax, "fmin": ca.fmin}
    raise ValueError(f"unknown backend {name!r}; expected numba, python, numpy or casadi")


@functools.cache
def backend(name: str) -> types.SimpleNamespace:
    """Return the formulas of this module compiled for one backend.

    Parameters
    ----------
    name : {"numba", "python", "numpy", "casadi"}
        ``numba``: ``numba.njit`` functions of scalars (call them from other numba code),
        with the limit solvers of :data:`SOLVERS`; ``python``: the same as plain Python
        (the reference); ``numpy``: the formulas elementwise on arrays; ``casadi``: the
        formulas on CasADi SX/MX symbols.

    Returns
    -------
    types.SimpleNamespace
        One attribute per name in :data:`FORMULAS` (and :data:`SOLVERS`), each built
        from this module's source with the backend's ``sqrt``, ``fmax`` and ``fmin``.
    """
    ns: dict[str, Any] = dict(globals())
    ns.update(_primitives(name))
    out = {}
    names = FORMULAS + (SOLVERS if name in ("numba", "python") else ())
    for k in names:
        f = globals()[k]
        g = types.FunctionType(f.__code__, ns, f.__name__, f.__defaults__, f.__closure__)
        g.__doc__ = f.__doc__
        if name == "numba":
            from numba import njit

            # the formulas are inlined into their callers (no call overhead, no copy of
            # the parameter tuple per call); the solvers stay functions
            opts = {"inline": "always"} if k in FORMULAS + INLINE_SOLVERS else {}
            g = njit(cache=True, error_model="numpy", **opts)(g)  # type: ignore[call-overload]
        out[k] = g
        ns[k] = g
    return types.SimpleNamespace(**out)
