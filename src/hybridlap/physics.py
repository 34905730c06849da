"""The car's physics, written once for both solvers.

Every function takes an array backend ``xp`` (:data:`NP` for numpy, :data:`CA` for
CasADi symbols) so that QSS (numpy, numba) and the OCP (CasADi) evaluate the same
expressions. Final drive ``fd`` and motor reduction ``mr`` are arguments, not read from
the vehicle, because the OCP treats them as decision variables or parameters.

Powertrain (DESIGN.md):

* engine -> primary -> gear -> one-way clutch -> drive shaft;
* motor -> motor reduction -> drive shaft;
* drive shaft -> final drive -> wheels.

So ``omega_engine = v / r * primary * gear * fd`` and ``omega_motor = v / r * mr * fd``.
The engine wheel force at speed v is ``fd * G(v * fd)``, with ``G`` a one-dimensional
table over the "shaft speed" ``u = v * fd`` (m/s) that takes the best (or the shift
rule's) gear; tabulating it once lets numpy and CasADi use the identical function.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import axles, diskcache
from .params import Motor, Vehicle


class _NumpyBackend:
    """Numpy array backend."""

    name = "numpy"
    fmin = staticmethod(np.minimum)
    fmax = staticmethod(np.maximum)
    sqrt = staticmethod(np.sqrt)

    @staticmethod
    def lookup(table: Table) -> Any:
        return lambda q: np.interp(q, table.x, table.y)


class _CasadiBackend:
    """CasADi symbolic backend (imported lazily: QSS never needs it)."""

    name = "casadi"

    def __getattr__(self, item: str) -> Any:
        import casadi as ca

        return {"fmin": ca.fmin, "fmax": ca.fmax, "sqrt": ca.sqrt}[item]

    @staticmethod
    def lookup(table: Table) -> Any:
        return table.casadi()


NP = _NumpyBackend()
CA = _CasadiBackend()


@dataclass(frozen=True, eq=False)
class Table:
    """A piecewise-linear table ``y(x)`` on strictly increasing ``x``, zero beyond it."""

    name: str
    x: np.ndarray
    y: np.ndarray

    @functools.cached_property
    def _uniform(self) -> tuple[float, float]:
        return float(self.x[0]), float(self.x[1] - self.x[0])

    def casadi(self) -> Any:
        """Return the same table as a CasADi linear interpolant."""
        return _casadi_interpolant(self)


@functools.lru_cache(maxsize=256)
def _casadi_interpolant_cached(name: str, xb: bytes, yb: bytes) -> Any:
    import casadi as ca

    x = np.frombuffer(xb)
    y = np.frombuffer(yb)
    return ca.interpolant(name, "linear", [x.tolist()], y.tolist())


def _casadi_interpolant(t: Table) -> Any:
    return _casadi_interpolant_cached(t.name, t.x.tobytes(), t.y.tobytes())


# ---------------------------------------------------------------------------------
# resistances and tyre
# ---------------------------------------------------------------------------------
def normal_load(v: Any, veh: Vehicle) -> Any:
    """Total normal load ``Fz = m g + 0.5 rho C_L A v^2`` (N) at speed ``v`` (m/s)."""
    return axles.total_load(v**2, axles.pack(veh))


def drag(v: Any, veh: Vehicle) -> Any:
    """Aerodynamic drag ``0.5 rho C_D A v^2`` (N) at speed ``v`` (m/s)."""
    return axles.drag_force(v**2, axles.pack(veh))


def resistance(v: Any, veh: Vehicle) -> Any:
    """Drag plus rolling resistance ``c_rr Fz`` (N) at speed ``v`` (m/s)."""
    return axles.resistance(v**2, axles.pack(veh))


def axle_normal_loads(v: Any, ax: Any, veh: Vehicle) -> tuple[Any, Any]:
    """Front and rear normal loads (N) at ``v`` (m/s) and acceleration ``ax`` (m/s^2)."""
    return axles.axle_loads(v**2, ax, axles.pack(veh))


def axle_usages(fx: Any, fy: Any, v: Any, veh: Vehicle, xp: Any = NP,
                front_share: Any = None) -> tuple[Any, Any]:
    """Friction-ellipse use (-) of the front and rear axle; each feasible when <= 1.

    Parameters
    ----------
    fx : array_like or casadi symbol
        Total longitudinal tyre force (N; < 0 braking).
    fy : array_like or casadi symbol
        Total lateral tyre force ``m v^2 kappa`` (N).
    v : array_like or casadi symbol
        Speed (m/s).
    veh : Vehicle
        The car.
    xp : backend
        :data:`NP` or :data:`CA`.
    front_share : array_like or casadi symbol, optional
        Front share (-, 0..1) of the free side(s) of the split (all-wheel drive, the
        ideal brake balance: :func:`hybridlap.axles.controlled_split`), as the OCP
        chooses it; default the capacity split (:func:`hybridlap.axles.
        longitudinal_split`), which is feasible whenever some split is.

    Returns
    -------
    (front, rear)
        The axles' ellipse use, with the loads at ``a_x = (fx - R) / m``, ``R`` the
        path resistance (:func:`hybridlap.axles.path_resistance`; :mod:`hybridlap.axles`).
    """
    ab = axles.backend("casadi" if xp is CA else "numpy")
    P = axles.pack(veh)
    v2 = v**2
    ax = (fx - ab.path_resistance(v2, fy, P)) / P[axles.M]
    fzf, fzr = ab.axle_loads(v2, ax, P)
    fyf, fyr = ab.tyre_lateral_split(v2, fy, P)
    pxf, pyf = ab.axle_potentials(fzf, fyf, P)
    pxr, pyr = ab.axle_potentials(fzr, fyr, P)
    if front_share is None:
        fxf, fxr = ab.longitudinal_split(fx, fzf, fzr, ab.axle_fx_capacity(fyf, pxf, pyf),
                                         ab.axle_fx_capacity(fyr, pxr, pyr), P)
    else:
        fxf, fxr = ab.controlled_split(fx, front_share, P)
    return ab.axle_usage(fxf, fyf, pxf, pyf), ab.axle_usage(fxr, fyr, pxr, pyr)


def ellipse_usage(fx: Any, fy: Any, v: Any, veh: Vehicle, xp: Any = NP) -> Any:
    """Return the larger axle's friction-ellipse use (-) (:func:`axle_usages`); <= 1.

    For the point mass this is ``(Fx/(mu_x Fz))^2 + (Fy/(mu_y Fz))^2``.
    """
    uf, ur = axle_usages(fx, fy, v, veh, xp)
    return xp.fmax(uf, ur)


def tyre_fx_max(v: Any, kappa: Any, veh: Vehicle, sign: float = 1.0) -> np.ndarray:
    """Largest tyre longitudinal force (N) at ``v`` (m/s) cornering on ``kappa`` (1/m).

    ``sign`` +1: drive on the driven axle(s); -1: braking. The quasi-steady load
    transfer of the force itself included (:func:`hybridlap.axles.fx_limit`); for the
    point mass both are ``mu_x Fz sqrt(1 - (m v^2 kappa / (mu_y Fz))^2)``.
    """
    v, kappa = np.broadcast_arrays(np.asarray(v, dtype=float), np.asarray(kappa, dtype=float))
    shape = v.shape
    v2 = np.ascontiguousarray((v**2).ravel())
    fy = np.ascontiguousarray((veh.mass * v**2 * np.abs(kappa)).ravel())
    out = axles.backend("numba").fx_limits(v2, fy, np.full(v2.shape, np.inf), float(sign),
                                           axles.pack(veh))
    return out.reshape(shape)


def cornering_speed(kappa: np.ndarray, veh: Vehicle) -> np.ndarray:
    """Steady cornering speed limit (m/s) on curvature ``kappa`` (1/m).

    The highest speed at which every axle stays in its friction ellipse with drag and
    rolling resistance balanced by the driven axle(s) (:func:`hybridlap.axles.
    corner_speed2`, a numeric root of the exact equation; for the point mass the root
    of ``(R(v)/(mu_x Fz))^2 + (m v^2 kappa/(mu_y Fz))^2 = 1``). It does not check that
    the powertrain can supply ``R(v)``; the caller caps the result at the straight-line
    top speed. ``inf`` where unlimited.
    """
    k = np.ascontiguousarray(np.atleast_1d(np.asarray(kappa, dtype=float)).ravel())
    out = axles.backend("numba").corner_speeds(k, axles.pack(veh))
    return out.reshape(np.shape(kappa))


# ---------------------------------------------------------------------------------
# powertrain
# ---------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class EngineTables:
    """Engine wheel-force function over the shaft speed ``u = v * fd`` (m/s).

    ``G(u)`` is the engine wheel force per unit final drive (N); the wheel force is
    ``fd * G(v * fd)``. It is a cubic interpolating spline (``spline``, fitted by scipy,
    evaluated by :class:`CubicBSpline`) through the exact envelope sampled every
    0.05 m/s, so the OCP sees a C2 function (clipped at 0);
    numpy evaluates the same spline, and ``force`` samples it finely for the QSS kernel
    (linear interpolation, within about 1e-5 relative of the spline). ``gear`` is the
    gear in use on ``force.x`` (1-based, 0 where none). ``u_max`` is the shaft speed at
    the rev limit in top gear; ``G`` is zero from there on, or, with ``gearbox.rev_cut =
    "cap"`` (the speed cap ``u_max / fd``, :func:`rev_speed_cap`), falls to zero over
    ``gearbox.rev_blend`` above it.
    """

    force: Table
    gear: np.ndarray
    u_max: float
    u_launch: float
    spline: Any
    u_end: float

    def casadi(self) -> Any:
        """Return ``G`` as a CasADi B-spline function (the same spline)."""
        return _casadi_bspline(self)


@functools.lru_cache(maxsize=64)
def _casadi_bspline_cached(key: tuple) -> Any:
    import casadi as ca

    t, c = key
    bs = ca.Function.bspline("engine_G_bspline", [list(t)], list(c), [3], 1, {})
    u = ca.MX.sym("u")
    # wrapped, never inlined: an SX graph (and an expanded NLP) can call it as one node
    return ca.Function("engine_G", [u], [bs(u)], ["u"], ["G"], {"never_inline": True})


def _casadi_bspline(et: EngineTables) -> Any:
    return _casadi_bspline_cached((tuple(et.spline.t.tolist()), tuple(et.spline.c.tolist())))


def engine_torque(omega: np.ndarray, veh: Vehicle) -> np.ndarray:
    """Full-load engine torque (N*m) at crank speed ``omega`` (rad/s); 0 past the rev limit.

    Below idle the clutch slips and the engine delivers its idle-speed torque.
    """
    e = veh.engine
    assert e is not None
    w = np.maximum(np.asarray(omega, dtype=float), e.idle_speed)
    t = np.interp(w, e.speed, e.torque)
    return np.where(w <= e.rev_limit * (1 + 1e-12), t, 0.0)


def _cut(omega: np.ndarray, limit: float, band: float) -> np.ndarray:
    """Smooth cut: 1 below ``limit - band``, 0 at ``limit`` and above (C1 smoothstep)."""
    x = np.clip((omega - (limit - band)) / band, 0.0, 1.0)
    return 1.0 - x * x * (3.0 - 2.0 * x)


def gear_choice(u: np.ndarray, veh: Vehicle) -> tuple[np.ndarray, np.ndarray]:
    """Gear (1-based, 0 = none) and engine wheel force per unit fd at shaft speed ``u``.

    A shift is blended over ``gearbox.shift_blend``, a band below the shift speed
    (``gearbox.shift_band = "below"``, the default) or centred on it (``"centred"``):
    ``shift="best"`` takes the largest of the gears' forces, each cut over the band at its
    rev limit (centred: passing from a gear at its rev limit to the best of the higher
    gears); ``shift="rpm"`` passes from each gear to the next over the band at
    ``shift_speed``. The envelope is continuous (no jump at a shift), which both solvers
    see alike. A band below a shift loses up to a fifth of the force there; a centred one,
    the smoothstep being antisymmetric about the band's middle, gives an instantaneous
    shift's force on average, the engine running up to ``shift_blend / 2`` past its rev
    limit at its rev-limit torque, but costs Ipopt iterations (docs/tum_crosscheck.md).

    The top gear's force falls to zero over ``gearbox.shift_blend`` below its rev limit
    (``gearbox.rev_cut = "blend"``, the default), or, with ``rev_cut = "cap"``, the rev
    limit is a hard speed cap (:func:`rev_speed_cap`, in both solvers): the envelope keeps
    the rev-limit torque up to it, like an instantaneous cut, and falls to zero over
    ``gearbox.rev_blend`` *above* it, where only an optimiser's iterates go. The gear
    reported is the one carrying most of the force within the rev limit.

    Parameters
    ----------
    u : ndarray
        ``v * fd`` (m/s).
    veh : Vehicle
        The car (needs an engine).

    Returns
    -------
    gear : ndarray of int
        The gear carrying most of the force.
    force : ndarray
        ``G(u)`` (N); wheel force is ``fd * G``.
    """
    e, gb, r = veh.engine, veh.gearbox, veh.tyre.radius
    assert e is not None and gb is not None
    eta = veh.driveline.efficiency
    u = np.asarray(u, dtype=float)
    ratios = np.asarray(gb.ratios)
    omega = u[..., None] * gb.primary * ratios / r  # crank speed per gear
    # past the rev limit at the rev-limit torque: the cuts end each gear's force
    force = engine_torque(np.minimum(omega, e.rev_limit), veh) * gb.primary * ratios * eta / r
    band = gb.shift_blend
    centred = gb.shift_band == "centred"
    off = 0.5 * band if centred else 0.0  # the band ends this far past the shift speed
    rev_cut = _cut(omega, e.rev_limit + off, band)
    if gb.rev_cut == "cap":  # past the speed cap
        rev_cut[..., -1] = _cut(omega[..., -1], e.rev_limit + gb.rev_blend, gb.rev_blend)
    else:  # ends at the rev limit
        rev_cut[..., -1] = _cut(omega[..., -1], e.rev_limit, band)
    if gb.shift == "best" and centred:
        within = omega <= e.rev_limit * (1 + 1e-12)
        within[..., -1] = True  # past the cap only in the top gear
        # top gear down: below its band a gear competes with the higher gears' envelope
        # (the best of them); across its band it passes to that envelope
        g = force[..., -1] * rev_cut[..., -1]
        for k in range(len(ratios) - 2, -1, -1):
            g = rev_cut[..., k] * np.maximum(force[..., k], g) + (1.0 - rev_cut[..., k]) * g
        idx = np.argmax(np.where(within, force * rev_cut, -1.0), axis=-1)
    elif gb.shift == "best":
        f = force * rev_cut
        idx = np.argmax(f, axis=-1)
        g = np.take_along_axis(f, idx[..., None], axis=-1)[..., 0]
    else:
        shift = e.rev_limit if gb.shift_speed is None else min(gb.shift_speed, e.rev_limit)
        w = _cut(omega, shift + off, band)  # weight kept by each gear before passing on
        w[..., -1] = rev_cut[..., -1]
        g = force[..., -1] * w[..., -1]
        shares = [np.ones_like(g)]  # share of each gear in the blend, top gear first
        for k in range(len(ratios) - 2, -1, -1):
            g = w[..., k] * force[..., k] + (1.0 - w[..., k]) * g
            shares = [w[..., k]] + [(1.0 - w[..., k]) * sh for sh in shares]
        idx = np.argmax(np.stack(shares, axis=-1), axis=-1)
    return np.where(g > 0, idx + 1, 0), np.maximum(g, 0.0)


def engine_tables(veh: Vehicle, du: float = 0.005) -> EngineTables:
    """Tabulate the engine wheel-force function ``G(u)`` once per vehicle.

    Parameters
    ----------
    veh : Vehicle
        The car (needs an engine).
    du : float
        Table spacing in shaft speed (m/s); a gear change is smeared over one step.
    """
    if du == 0.005:
        return _engine_tables_default(veh)
    return _engine_tables(veh, du)


@axles.by_identity
def _engine_tables_default(veh: Vehicle) -> EngineTables:
    return _engine_tables(veh, 0.005)


@dataclass(frozen=True, eq=False)
class CubicBSpline:
    """A cubic B-spline ``sum c_j B_j(u)`` on knots ``t`` (as scipy's ``BSpline``, k = 3).

    Evaluated in numpy (de Boor's recursion), so the QSS path needs no scipy import
    (0.7 s of a ``hybridlap qss`` call); equal to scipy's evaluation to rounding.
    Defined on ``[t[3], t[-4]]``; outside it, the end polynomials continue.
    """

    t: np.ndarray
    c: np.ndarray

    def __call__(self, u: Any) -> np.ndarray:
        """Return the spline's value at ``u`` (array_like)."""
        t, c = self.t, self.c
        u = np.asarray(u, dtype=float)
        nc = c.size
        i = np.clip(np.searchsorted(t, u, side="right") - 1, 3, nc - 1)
        d = [c[i - 3 + j] for j in range(4)]
        for r in range(1, 4):
            for j in range(3, r - 1, -1):
                lo = t[i - 3 + j]
                alpha = (u - lo) / (t[i + 1 + j - r] - lo)
                d[j] = (1.0 - alpha) * d[j - 1] + alpha * d[j]
        return d[3]


#: bumped when the tables' format changes (part of the disk cache's key)
_TABLES_FORMAT = 1


def _tables_cache_path(veh: Vehicle, du: float) -> Any:
    """Return the engine tables' file in the disk cache (None if off), keyed by all inputs."""
    key = repr((_TABLES_FORMAT, veh.engine, veh.gearbox, veh.tyre.radius,
                veh.driveline.efficiency, float(du)))
    # any change of the model code, numpy or scipy (the spline's fit) rebuilds the tables
    return diskcache.entry("engine_tables", diskcache.code_key(), key)


@functools.lru_cache(maxsize=64)
def _engine_tables(veh: Vehicle, du: float = 0.005) -> EngineTables:
    """Tabulate the engine wheel-force function ``G(u)`` once per vehicle.

    Kept in a disk cache (``$HYBRIDLAP_CACHE_DIR``, default ``~/.cache/hybridlap``; set
    it to "" to switch the cache off), keyed by the engine, gearbox, tyre radius,
    driveline efficiency, ``du``, the package's source and numpy's and scipy's versions
    (:func:`hybridlap.diskcache.code_key`): fitting the spline needs scipy, whose import
    costs more than a lap.

    Parameters
    ----------
    veh : Vehicle
        The car (needs an engine).
    du : float
        Table spacing in shaft speed (m/s); a gear change is smeared over one step.
    """
    e, gb, r = veh.engine, veh.gearbox, veh.tyre.radius
    assert e is not None and gb is not None
    u_max = e.rev_limit * r / (gb.primary * gb.ratios[-1])
    u_zero = u_max if gb.rev_cut != "cap" else \
        (e.rev_limit + gb.rev_blend) * r / (gb.primary * gb.ratios[-1])
    u_launch = e.idle_speed * r / (gb.primary * gb.ratios[0])
    path = _tables_cache_path(veh, du)
    z = diskcache.load(path)
    if z is None:
        z = _build_engine_tables(veh, du, u_zero)
        diskcache.save(path, z)
    spline = CubicBSpline(z["t"], z["c"])
    return EngineTables(Table(f"engine_G_{id(veh)}", z["ux"], z["fx"]), z["gear"], u_max,
                        u_launch, spline, float(z["u_end"]))


def _build_engine_tables(veh: Vehicle, du: float, u_zero: float) -> dict[str, np.ndarray]:
    from scipy.interpolate import make_interp_spline

    # spline through the exact envelope every du_s, continued with zeros to u_end
    du_s = 0.05
    n_s = int(math.ceil(u_zero / du_s))
    u_s = np.linspace(0.0, u_zero, n_s + 1)
    g_s = gear_choice(u_s, veh)[1]
    g_s[-1] = 0.0  # the smooth cut above the rev limit ends at zero
    step = u_s[1] - u_s[0]
    tail = u_zero + step * np.arange(1, 41)
    spline = make_interp_spline(np.concatenate([u_s, tail]),
                                np.concatenate([g_s, np.zeros(tail.size)]), k=3)
    u_end = float(tail[-1])
    n = int(math.ceil(u_zero / du))
    u = np.linspace(0.0, u_zero, n + 1)  # uniform: the QSS kernel indexes it directly
    gear = gear_choice(u, veh)[0]
    force = np.maximum(spline(u), 0.0)
    force[-1] = 0.0
    ux = np.concatenate([u, [100.0 * u_zero]])
    fx = np.concatenate([force, [0.0]])
    return {"ux": ux, "fx": fx, "gear": gear, "t": np.asarray(spline.t, dtype=float),
            "c": np.asarray(spline.c, dtype=float), "u_end": np.array(u_end)}


def engine_force_max(v: Any, fd: Any, veh: Vehicle, xp: Any = NP) -> Any:
    """Full-load engine force at the wheels (N) at speed ``v`` (m/s), final drive ``fd``."""
    if veh.engine is None:
        return 0.0 * v
    et = engine_tables(veh)
    if xp is NP:  # the same spline as CasADi's (the QSS kernel reads a fine table of it)
        u = np.clip(np.asarray(v * fd, dtype=float), 0.0, et.u_end)
        return fd * np.maximum(et.spline(u), 0.0)
    # clamped at u = 0 too: the B-spline is 0 left of its first knot, and Ipopt's relaxed
    # bound v >= 0 lets a standing start's first node sit at v = -1e-9 (engine force 0)
    return fd * xp.fmax(et.casadi()(xp.fmin(xp.fmax(v * fd, 0.0), et.u_end)), 0.0)


def engine_gear(v: np.ndarray, fd: float, veh: Vehicle) -> np.ndarray:
    """Gear in use (1-based; 0 if none) at speed ``v`` (m/s)."""
    if veh.engine is None:
        return np.zeros_like(np.asarray(v), dtype=int)
    return gear_choice(np.asarray(v) * fd, veh)[0]


def engine_speed(v: np.ndarray, fd: float, veh: Vehicle) -> np.ndarray:
    """Crank speed (rad/s) in the gear in use; idle while the clutch slips."""
    return engine_gear_speed(v, fd, veh)[1]


def engine_gear_speed(v: np.ndarray, fd: float, veh: Vehicle) -> tuple[np.ndarray, np.ndarray]:
    """Gear in use (:func:`engine_gear`) and crank speed (rad/s, :func:`engine_speed`).

    One gear choice for both (the QSS channels need the two).

    Parameters
    ----------
    v : ndarray
        Speed (m/s).
    fd : float
        Final drive ratio (-).
    veh : Vehicle
        The car.
    """
    if veh.engine is None:
        return (np.zeros_like(np.asarray(v), dtype=int),
                np.zeros_like(np.asarray(v, dtype=float)))
    gb = veh.gearbox
    assert gb is not None
    gear = engine_gear(v, fd, veh)
    ratio = np.asarray(gb.ratios)[np.maximum(gear - 1, 0)]
    w = np.asarray(v) / veh.tyre.radius * gb.primary * ratio * fd
    return gear, np.where(gear > 0, np.maximum(w, veh.engine.idle_speed), 0.0)


def motor_speed(v: Any, fd: Any, mr: Any, veh: Vehicle) -> Any:
    """Motor speed (rad/s): ``v / r * mr * fd`` (no clutch on the motor path)."""
    return v / veh.tyre.radius * mr * fd


def motor_torque_max(omega: Any, motor: Motor, xp: Any = NP) -> Any:
    """Full-load motor torque (N*m) at ``omega`` (rad/s), for drive and regeneration.

    ``min(T_peak, P_peak / omega)`` faded linearly to zero over the last ``fade`` of the
    no-load speed (both scaled to the supply voltage), or the optional table.
    """
    if motor.table_speed:
        # zero just past the last table speed (``speed_zero_torque``, as the QSS kernel
        # reads it) and flat below the first (CasADi would extrapolate the first slope)
        ws, ts = list(motor.table_speed), list(motor.table_torque)
        if ws[0] > 0.0:
            ws, ts = [0.0, *ws], [ts[0], *ts]
        t = Table(f"motor_{id(motor)}", np.array([*ws, ws[-1] * (1.0 + 1e-6), ws[-1] * 100.0]),
                  np.array([*ts, 0.0, 0.0]))
        tm = xp.lookup(t)(omega)
        return xp.fmax(tm, 0.0) if xp is NP else tm
    a, b, c, d = motor_torque_pieces(omega, motor, xp)
    return xp.fmin(xp.fmin(a, b), xp.fmin(c, d))


def motor_torque_pieces(omega: Any, motor: Motor, xp: Any = NP) -> tuple[Any, Any, Any, Any]:
    """Return the smooth pieces whose minimum is the analytic motor envelope (N*m).

    ``T_peak``, ``P/omega``, ``T_peak * f`` and ``P/omega * f`` with ``f`` the back-EMF
    fade ``max((w0 - omega) / (fade w0), 0)``. The OCP bounds the motor torque by each
    piece separately, which is the same envelope without the kinks of a ``min``.
    """
    w0 = motor.speed_zero_torque
    p_over_w = motor.power_limit / xp.fmax(omega, 1e-6)
    fade = xp.fmax((w0 - omega) / (motor.fade * w0), 0.0)
    return (motor.peak_torque + 0.0 * omega, p_over_w, motor.peak_torque * fade,
            p_over_w * fade)


def motor_force_max(v: Any, fd: Any, mr: Any, veh: Vehicle, xp: Any = NP) -> Any:
    """Full-load motor drive force at the wheels (N) at ``v`` (m/s)."""
    if veh.motor is None:
        return 0.0 * v
    w = motor_speed(v, fd, mr, veh)
    return motor_torque_max(w, veh.motor, xp) * mr * fd * veh.driveline.efficiency \
        / veh.tyre.radius


def regen_force_max(v: Any, fd: Any, mr: Any, veh: Vehicle, xp: Any = NP) -> Any:
    """Largest regenerative braking force at the wheels (N, >= 0) at ``v`` (m/s).

    Regeneration is limited by the current (peak torque) and the power, not by the
    back-EMF fade: above its no-load speed the motor's back-EMF exceeds the supply, so it
    can still brake. (This also keeps the OCP's motor-force interval open there.)
    """
    if veh.motor is None or not veh.driveline.regen:
        return 0.0 * v
    w = motor_speed(v, fd, mr, veh)
    return motor_regen_torque_max(w, veh.motor, xp) * mr * fd / (
        veh.driveline.efficiency * veh.tyre.radius)


def motor_regen_torque_max(omega: Any, motor: Motor, xp: Any = NP) -> Any:
    """Largest regenerative torque (N*m) at ``omega``: ``min(T_peak, P/omega)`` (or the table)."""
    if motor.table_speed:
        return motor_torque_max(omega, motor, xp)
    a, b, _, _ = motor_torque_pieces(omega, motor, xp)
    return xp.fmin(a, b)


def drive_force_max(v: Any, fd: Any, mr: Any, veh: Vehicle, xp: Any = NP) -> Any:
    """Full-load powertrain force at the wheels (N): engine plus motor."""
    return engine_force_max(v, fd, veh, xp) + motor_force_max(v, fd, mr, veh, xp)


def motor_speed_cap(fd: float, mr: float, veh: Vehicle) -> float:
    """Speed (m/s) at the motor's mechanical limit (``inf`` if none).

    Parameters
    ----------
    fd, mr : float
        Final drive and motor reduction ratios (-).
    veh : Vehicle
        The car.
    """
    if veh.motor is None or veh.motor.max_speed is None:
        return math.inf
    return veh.motor.max_speed * veh.tyre.radius / (mr * fd)


def has_rev_cap(veh: Vehicle) -> bool:
    """Whether the engine's rev limit in top gear is a hard speed cap (``rev_cut = "cap"``).

    Parameters
    ----------
    veh : Vehicle
        The car.
    """
    return veh.engine is not None and veh.gearbox is not None and veh.gearbox.rev_cut == "cap"


def rev_speed_cap(fd: Any, veh: Vehicle) -> Any:
    """Speed cap (m/s) at the engine's rev limit in top gear (``inf`` if none).

    With ``gearbox.rev_cut = "cap"`` (:func:`has_rev_cap`): the engine is geared to the
    wheels, so this is a hard cap for the whole car, as a hard rev cut (TUM
    laptime-simulation's, docs/tum_crosscheck.md) but written as a bound on the speed: the
    QSS holds it and the OCP has it as a path constraint, while the force envelope stays
    smooth (:func:`gear_choice`). ``inf`` otherwise (the envelope's cut below the rev limit
    ends the speed).

    Parameters
    ----------
    fd : float or casadi symbol
        Final drive ratio (-).
    veh : Vehicle
        The car.
    """
    e, gb = veh.engine, veh.gearbox
    if e is None or gb is None or not has_rev_cap(veh):
        return math.inf
    return e.rev_limit * veh.tyre.radius / (gb.primary * gb.ratios[-1] * fd)


def speed_cap(fd: float, mr: float, veh: Vehicle) -> float:
    """Hard speed cap (m/s): the motor's mechanical limit or the engine's rev limit.

    The lower of :func:`motor_speed_cap` and :func:`rev_speed_cap` (``inf`` if neither).

    Parameters
    ----------
    fd, mr : float
        Final drive and motor reduction ratios (-).
    veh : Vehicle
        The car.
    """
    return min(motor_speed_cap(fd, mr, veh), float(rev_speed_cap(fd, veh)))


def top_speed(veh: Vehicle, fd: float | None = None, mr: float | None = None) -> float:
    """Straight-line top speed (m/s) for the given gearing.

    The lowest speed at which full-load drive no longer exceeds drag and rolling
    resistance, capped by :func:`speed_cap` (the motor's mechanical limit, the engine's
    rev limit in top gear). 0 if the car cannot move.
    """
    fd = veh.driveline.final_drive if fd is None else fd
    mr = veh.driveline.motor_ratio if mr is None else mr
    cap = speed_cap(fd, mr, veh)
    vmax = 200.0 if not math.isfinite(cap) else cap
    v = np.linspace(0.0, vmax, 20001)
    net = drive_force_max(v, fd, mr, veh) - resistance(v, veh)
    bad = np.nonzero(net <= 0.0)[0]
    if bad.size == 0:
        return float(vmax)
    i = int(bad[0])
    if i == 0:
        return 0.0
    # refine between v[i-1] (net > 0) and v[i] by bisection on the exact function
    lo, hi = float(v[i - 1]), float(v[i])
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if drive_force_max(np.array(mid), fd, mr, veh) - resistance(mid, veh) > 0:
            lo = mid
        else:
            hi = mid
    return lo


# ---------------------------------------------------------------------------------
# power and energy
# ---------------------------------------------------------------------------------
def engine_fuel_power(f_engine: Any, v: Any, veh: Vehicle) -> Any:
    """Fuel power (W) for engine wheel force ``f_engine`` (N) at ``v`` (m/s)."""
    if veh.engine is None:
        return 0.0 * v
    return f_engine * v / (veh.driveline.efficiency * veh.engine.thermal_efficiency)


def regen_efficiency(veh: Vehicle) -> float:
    """Motor+inverter efficiency when regenerating (-): ``regen_efficiency`` or ``efficiency``."""
    m = veh.motor
    if m is None:
        return 1.0
    return m.efficiency if m.regen_efficiency is None else m.regen_efficiency


def motor_electrical_power(f_motor: Any, v: Any, veh: Vehicle, xp: Any = NP) -> Any:
    """Electrical power at the motor's terminals (W; < 0 when regenerating).

    Parameters
    ----------
    f_motor : array_like or casadi symbol
        Motor force at the wheels (N; < 0 regenerating).
    v : array_like or casadi symbol
        Speed (m/s).
    veh : Vehicle
        The car.
    xp : backend
        :data:`NP` or :data:`CA`.

    Returns
    -------
    array_like or casadi symbol
        ``F v / (eta_d eta_m)`` driving, ``F v eta_d eta_r`` regenerating, with
        ``eta_r`` the motor's ``regen_efficiency`` (default its ``efficiency``).
    """
    if veh.motor is None:
        return 0.0 * v
    eta_d = veh.driveline.efficiency
    p = f_motor * v
    return xp.fmax(p, 0.0) / (eta_d * veh.motor.efficiency) \
        + xp.fmin(p, 0.0) * (eta_d * regen_efficiency(veh))
