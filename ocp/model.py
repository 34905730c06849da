"""The lap-time OCP's model: curvilinear dynamics of the axle model on the shared physics.

Everything about the car comes from :mod:`hybridlap.physics` evaluated with the CasADi
backend; this module only arranges it as ODEs in arc length ``s`` (DESIGN.md):

* states ``x = (v, n, xi)``: speed (m/s), lateral offset (m, left positive), heading
  relative to the centreline (rad);
* controls ``u = (e, F_m, F_b, c[, w])``: engine force as a fraction of its full-load
  envelope (-), motor force at the wheels (N, negative when regenerating), friction brake
  force (N, >= 0), the curvature of the car's path (1/m), and, where a side of the axle
  split is free (all-wheel drive, the ideal brake balance:
  :func:`hybridlap.axles.has_free_split`), the front axle's share ``w`` of the
  longitudinal force (-, 0..1; :func:`hybridlap.axles.controlled_split`). With ``w``
  chosen by the optimiser the per-axle ellipses allow exactly the QSS's limit, the sum of
  the axles' remaining capacities, as smooth rows. With one longitudinal force
  (``build_model(..., total_force=True)``, where the split does not change the lap) the
  controls are ``(F_x, c[, w])`` and :func:`split_forces` splits ``F_x`` after the solve;
* parameters ``p = (fd, mr)``: final drive and motor reduction (-), and for the ODE a
  third, ``1 / L`` (1/m), the speed caps' approach rows' parameter (:data:`CAP_APPROACH`;
  ``outputs`` takes the two ratios only).

``dt/ds = (1 - n kappa) / (v cos xi)``. The speed equation is also given in energy form,
``d(v^2/2)/ds = a_x (1 - n kappa) / cos xi``, which has no ``1/v`` and so stays regular
at a standing start; the trapezoidal transcription integrates that form, which makes it
the same update as the QSS kernel's Heun step at zero track width.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from hybridlap import axles
from hybridlap import physics as ph
from hybridlap.params import G, Vehicle

STATE_NAMES = ("v", "n", "xi")
CONTROL_NAMES = ("e", "fm", "fb", "c", "w")  # w only with a free split (n_controls)
#: path constraints returned by the model, each feasible when <= 0: the friction ellipse
#: of each axle (one row for the point mass, where the two coincide), the split's bounds
#: 0 <= w <= 1 (only with a free split), the motor's drive and regeneration limits as one
#: row per smooth piece of its envelope, its speed limit, the engine's (rev_cut = 'cap');
#: with one longitudinal force (build_model's total_force) the drive rows bound F_x by the
#: engine's and the motor's envelopes together, and there are no regeneration rows
PATH_NAMES = ("ellipse_front", "ellipse_rear", "split_low", "split_high", "motor_drive...",
              "motor_regen...", "motor_speed", "engine_speed (gearbox.rev_cut = 'cap' only)",
              "cap_approach... (one per speed cap)")
#: the speed caps' approach length, as a share of the mesh's longest step (-). Each speed
#: cap ``v_cap`` (the motor's speed limit, the engine's rev cap) has the row
#: ``a_x <= v_cap (v_cap - v) / L``, ``L = CAP_APPROACH * max(ds)``: the car reaches a cap
#: within about one step instead of at full force, and holds it with ``F_x`` equal to the
#: resistance at every node. Without it the trapezoid fixes only the sum of neighbouring
#: nodes' forces on a capped arc, and the force rings between them (decision 0012). The
#: trapezoid's step of ``d(v_cap - v)/dt = -(v_cap - v) v_cap / L`` multiplies the gap by
#: ``(1 - r) / (1 + r)``, ``r = ds / (2 L)``: it rings for ``L < ds / 2``.
CAP_APPROACH = 0.6


@dataclass(frozen=True, eq=False)
class LapModel:
    """CasADi functions of the curvilinear lap model for one vehicle.

    Attributes
    ----------
    ode : casadi.Function
        ``(x, u, p, kappa) -> (dx/ds, dphi/ds, sdot, g, F_e)``, ``p`` the final drive, the
        motor reduction and ``1 / L`` (1/m, :data:`CAP_APPROACH`), where
        ``phi = (v^2/2, n, xi)``, ``sdot = ds/dt`` (m/s), ``g`` are the path constraints
        (``<= 0``, scaled to order one, see :data:`PATH_NAMES`) and ``F_e`` is the engine
        force (N), for the energy block where the ODE is evaluated at the nodes.
    outputs : casadi.Function
        ``(x, u, p, kappa) -> (F_e, F_x, F_y, ellipse, ax)`` for reporting; ``p`` the two
        ratios.
    force_scale : float
        ``m g`` (N).
    n_controls : int
        4, or 5 with the split control ``w`` (:func:`hybridlap.axles.has_free_split`).
    """

    vehicle: Vehicle
    ode: Any
    outputs: Any
    force_scale: float
    n_controls: int = 4


def cap_inverse(ds: np.ndarray) -> float:
    """Return ``1 / L`` (1/m), the speed caps' approach rows' parameter for a mesh.

    Parameters
    ----------
    ds : ndarray
        The mesh's steps (m).
    """
    return 1.0 / (CAP_APPROACH * float(np.max(ds)))


def n_controls(veh: Vehicle, total_force: bool = False) -> int:
    """Return the number of controls of the model of ``veh``: 5 with a free split, else 4.

    Parameters
    ----------
    veh : Vehicle
        The car (:func:`hybridlap.axles.has_free_split`).
    total_force : bool
        The model with one longitudinal force (:func:`build_model`): 3 or 2.

    Returns
    -------
    int
    """
    return (3 if axles.has_free_split(veh) else 2) if total_force else \
        (5 if axles.has_free_split(veh) else 4)


def split_tie_break(kind: str, e: Any, fm_per_mg: Any) -> tuple[float, Any]:
    """Return the tie-break of the engine/motor split (``SolverOptions.split_tie_break``).

    Parameters
    ----------
    kind : {"engine_use", "motor_idle"}
        ``"engine_use"``: the engine fraction ``e`` (convex: the motor drives first);
        ``"motor_idle"``: ``e (F_m / m g)^2`` (the motor idle while the engine drives).
    e, fm_per_mg : CasADi expressions
        Engine fraction (-) and motor force per ``m g`` (-) at the nodes.

    Returns
    -------
    tuple
        ``(weight, per_node)``: the cost is ``weight`` times the mean of ``per_node``.
    """
    if kind == "engine_use":
        return 1e-3, e
    return 1e-2, e * fm_per_mg ** 2


def split_forces(veh: Vehicle, v: np.ndarray, fx: np.ndarray, fd: float,
                 mr: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split a longitudinal tyre force into engine fraction, motor and brake force.

    The split of the ``total_force`` model's lap (:func:`build_model`): the motor first
    (in drive up to its envelope, in braking up to its regeneration limit), then the
    engine for the drive it leaves, or the friction brakes for the braking.

    Parameters
    ----------
    veh : Vehicle
        The car.
    v, fx : ndarray
        Speed (m/s) and tyre longitudinal force (N, < 0 braking) at the nodes.
    fd, mr : float
        Final drive and motor reduction (-).

    Returns
    -------
    tuple of ndarray
        ``(e, F_m, F_b)``: engine fraction (-), motor force and brake force (N).
    """
    v = np.asarray(v, dtype=float)
    fx = np.asarray(fx, dtype=float)
    fm = np.clip(fx, -ph.regen_force_max(v, fd, mr, veh), ph.motor_force_max(v, fd, mr, veh))
    rest = fx - fm
    fe_max = ph.engine_force_max(v, fd, veh)
    e = np.divide(np.maximum(rest, 0.0), fe_max, out=np.zeros_like(v), where=fe_max > 0)
    return e, fm, np.maximum(-rest, 0.0)


def split_controls(veh: Vehicle, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Return the split model's controls ``(e, F_m, F_b, c[, w])`` of a one-force solution.

    Parameters
    ----------
    veh : Vehicle
        The car.
    x, u : ndarray
        States (3, M) and one-force controls ``(F_x, c[, w])`` (nu, M) at the nodes, SI.
    p : ndarray
        Final drive and motor reduction (-).
    """
    e, fm, fb = split_forces(veh, x[0], u[0], float(p[0]), float(p[1]))
    return np.vstack([e, fm, fb, u[1:]])


def control_scales(veh: Vehicle, total_force: bool = False) -> np.ndarray:
    """Return the NLP's control scales: ``e`` 1, forces ``m g``, ``c`` 0.05 1/m, ``w`` 1.

    Parameters
    ----------
    veh : Vehicle
        The car.
    total_force : bool
        For the one-force model's controls ``(F_x, c[, w])``.
    """
    mg = veh.mass * G
    full = [mg, 0.05, 1.0] if total_force else [1.0, mg, mg, 0.05, 1.0]
    return np.array(full[:n_controls(veh, total_force)])


def split_guess(veh: Vehicle, v: Any, fx: Any, fy: Any) -> Any:
    """Return the front share (-) of the capacity split, the OCP's initial guess for ``w``.

    The QSS's split (:func:`hybridlap.axles.longitudinal_split`) on the free side; 0.5
    where the force is 0 (the share is then free).

    Parameters
    ----------
    veh : Vehicle
        The car.
    v : array_like
        Speed (m/s).
    fx, fy : array_like
        Total longitudinal (< 0 braking) and lateral tyre force (N).

    Returns
    -------
    ndarray
        Front share in [0, 1] (-).
    """
    import numpy as np

    ab = axles.backend("numpy")
    P = axles.pack(veh)
    v2 = np.asarray(v, dtype=float) ** 2
    fx = np.asarray(fx, dtype=float)
    fy = np.asarray(fy, dtype=float)
    fzf, fzr = ab.axle_loads(v2, (fx - ab.path_resistance(v2, fy, P)) / P[axles.M], P)
    fyf, fyr = ab.tyre_lateral_split(v2, fy, P)
    pxf, pyf = ab.axle_potentials(fzf, fyf, P)
    pxr, pyr = ab.axle_potentials(fzr, fyr, P)
    w = ab.capacity_front_share(ab.axle_fx_capacity(fyf, pxf, pyf),
                                ab.axle_fx_capacity(fyr, pxr, pyr))
    return np.where(np.abs(fx) > 1e-9, np.clip(w, 0.0, 1.0), 0.5)


def engine_force_max(v: Any, fd: Any, veh: Vehicle, pieces: bool = False) -> Any:
    """Full-load engine force at the wheels (N): :func:`hybridlap.physics.engine_force_max`.

    With ``pieces``, the same cubic spline evaluated in SX as its local polynomial: the
    piece's offset and coefficients come from a table looked up at ``floor`` of the shaft
    speed over the knot spacing (a derivative of zero), so the spline's derivatives are
    SX arithmetic instead of B-spline derivative calls (the lookup is still a call node;
    at 800 points the Hessian makes 10,674 calls instead of 19,076 and is 1.6x faster:
    docs/ocp_speed.md). Knots off a uniform grid fall back to the physics' B-spline.

    Parameters
    ----------
    v : SX
        Speed (m/s).
    fd : SX
        Final drive (-).
    veh : Vehicle
        The car.
    pieces : bool
        The polynomial pieces; False (default): the physics' B-spline call node.
    """
    if veh.engine is None:
        return 0.0 * v
    et = ph.engine_tables(veh)
    table = _spline_table(et.spline.t.tobytes(), et.spline.c.tobytes()) if pieces else None
    if table is None:
        return ph.engine_force_max(v, fd, veh, ph.CA)
    lookup, x0, dx, n_cells = table
    u = ca.fmin(ca.fmax(v * fd, 0.0), et.u_end)
    cell = ca.fmin(ca.fmax(ca.floor((u - x0) / dx), 0.0), n_cells - 1.0)
    c = lookup(cell)
    w = u - c[0]
    g = ((c[1] * w + c[2]) * w + c[3]) * w + c[4]
    return fd * ca.fmax(g, 0.0)


@functools.lru_cache(maxsize=16)
def _spline_table(t_bytes: bytes, c_bytes: bytes) -> tuple[Any, float, float, int] | None:
    """Per knot cell: the piece's left end and cubic coefficients; None if irregular."""
    from scipy.interpolate import BSpline, PPoly

    t = np.frombuffer(t_bytes)
    pp = PPoly.from_spline(BSpline(t, np.frombuffer(c_bytes), 3, extrapolate=True))
    x = pp.x
    d = np.diff(x)
    if not np.any(d > 0):
        return None
    dx = float(d[d > 0].min())
    k = (x - x[0]) / dx
    if np.max(np.abs(k - np.round(k))) > 1e-6:
        return None
    n_cells = int(round(float(k[-1])))
    mid = x[0] + (np.arange(n_cells) + 0.5) * dx
    piece = np.clip(np.searchsorted(x, mid, side="right") - 1, 0, pp.c.shape[1] - 1)
    rows = np.column_stack([x[piece], pp.c[:, piece].T])  # (n_cells, 5)
    lookup = ca.interpolant("engine_G_pieces", "linear", [np.arange(n_cells, dtype=float)],
                            rows.ravel().tolist())
    return lookup, float(x[0]), dx, n_cells


@functools.lru_cache(maxsize=16)
def _spline_g3(t_bytes: bytes, c_bytes: bytes) -> Any:
    """``u -> (G, G', G'')`` of the engine spline as one call node (three B-splines)."""
    bs = ca.Function.bspline("engine_G_bspline", [np.frombuffer(t_bytes).tolist()],
                             np.frombuffer(c_bytes).tolist(), [3], 1, {})
    u = ca.MX.sym("u")
    g = bs(u)
    g1 = ca.jacobian(g, u)
    return ca.Function("engine_G3", [u], [ca.vertcat(g, g1, ca.jacobian(g1, u))], ["u"],
                       ["G3"], {"never_inline": True})


class TaylorODE:
    """The model ODE with the engine spline's value and derivatives as an input.

    ``ode`` takes ``(x, u, p, kappa, q)`` where ``q = (w0, G(w0), G'(w0), G''(w0))`` at
    the clamped shaft speed ``w0``, and evaluates the spline as its second-order Taylor
    polynomial about ``w0``; ``q_fun`` gives ``q`` from ``(x, p)``. Called through
    :meth:`map` as the transcription calls a mapped ODE, it computes ``q`` from the same
    arguments (so the values are the exact ones) and keeps each ``q`` expression in
    ``q_exprs``, which the problem replaces by symbols to differentiate the NLP without
    the spline's call nodes (:func:`ocp.problem.taylor_derivatives`).
    """

    def __init__(self, ode: Any, q_fun: Any, q_full: Any):
        self.ode = ode
        self.q_fun = q_fun
        self.q_full = q_full
        self.q_exprs: list[Any] = []
        self.q_full_exprs: list[Any] = []

    def map(self, m: int) -> Any:
        """Return ``(x, u, p, kappa) -> outputs`` over ``m`` points, as ``Function.map``."""
        f, fq = self.ode.map(m), self.q_fun.map(m)

        def call(x: Any, u: Any, p: Any, kappa: Any) -> Any:
            ratios = p[:2, :]  # the spline's data need the ratios alone
            q = fq(x, ratios)
            self.q_exprs.append(q)
            self.q_full_exprs.append(self.q_full.map(m)(x, ratios))
            return f(x, u, p, kappa, q)

        return call


def build_model(veh: Vehicle, spline_pieces: bool = False, taylor: bool = False,
                total_force: bool = False, cap_rows: bool = True) -> LapModel:
    """Build the CasADi model of ``veh`` from the shared physics functions.

    Parameters
    ----------
    veh : Vehicle
        The car.
    spline_pieces : bool
        The engine envelope as SX polynomial pieces (:func:`engine_force_max`); False
        (default): the physics' B-spline call node.
    taylor : bool
        With an engine: ``ode`` a :class:`TaylorODE` (the spline's Taylor data as an
        input, for :func:`ocp.problem.taylor_derivatives`); ``outputs`` unchanged.
    total_force : bool
        Controls ``(F_x, c[, w])``: the tyre longitudinal force (N) instead of the engine
        fraction, the motor and the brake force, bounded above by the engine's and the
        motor's envelopes together (one row per smooth piece of the motor's). For a lap
        whose split between engine, motor and brakes does not change it (no energy
        budget); :func:`split_forces` gives the split after the solve. ``outputs``
        then takes these controls too, with ``F_e`` the engine's full-load force.
    cap_rows : bool
        Each speed cap's approach row (:data:`CAP_APPROACH`); False for the energy
        block, whose NLP keeps the rows it was tuned on (decision 0012).

    Returns
    -------
    LapModel
    """
    # SX: the engine envelope's B-spline enters as a call node (physics.EngineTables.casadi)
    x = ca.SX.sym("x", 3)
    nu = n_controls(veh, total_force)
    u = ca.SX.sym("u", nu)
    p = ca.SX.sym("p", 2)
    # the ODE's parameters: the ratios and 1 / the speed caps' approach length (1/m)
    p_ode = ca.vertcat(p, ca.SX.sym("cap_inv"))
    kappa = ca.SX.sym("kappa")
    v, n, xi = x[0], x[1], x[2]
    if total_force:
        fx, c = u[0], u[1]
        e = fm = fb = None
    else:
        e, fm, fb, c = u[0], u[1], u[2], u[3]
    fd, mr = p[0], p[1]
    mg = veh.mass * G

    taylor = taylor and veh.engine is not None
    if taylor:
        et = ph.engine_tables(veh)
        q = ca.SX.sym("q", 4)
        w_u = ca.fmin(ca.fmax(v * fd, 0.0), et.u_end)
        dw = w_u - q[0]
        if total_force:  # fe: the full-load force
            fe = fd * ca.fmax(q[1] + dw * (q[2] + 0.5 * dw * q[3]), 0.0)
        else:
            fe = e * fd * ca.fmax(q[1] + dw * (q[2] + 0.5 * dw * q[3]), 0.0)
        g3 = _spline_g3(et.spline.t.tobytes(), et.spline.c.tobytes())
        # the NLP's values need G alone (the polynomial at its own point); its
        # derivatives take the full data from q_full (ocp.problem.taylor_derivatives)
        q_fun = ca.Function("lap_q", [x, p], [ca.vertcat(w_u, et.casadi()(w_u), 0.0, 0.0)],
                            ["x", "p"], ["q"])
        q_full = ca.Function("lap_q_full", [x, p], [ca.vertcat(w_u, g3(w_u))], ["x", "p"],
                             ["q"])
    elif total_force:
        fe = engine_force_max(v, fd, veh, spline_pieces)
    else:
        fe = e * engine_force_max(v, fd, veh, spline_pieces)
    if not total_force:
        fx = fe + fm - fb  # tyre longitudinal force
    fy = veh.mass * v**2 * c
    caps: list[Any] = []  # the speed caps (m/s)
    # drag + rolling resistance (+ the steer drag with chassis.steer_drag: hybridlap.axles)
    ax = (fx - axles.backend("casadi").path_resistance(v**2, fy, axles.pack(veh))) / veh.mass
    one_nk = 1 - n * kappa
    cos_xi = ca.cos(xi)
    sdot = v * cos_xi / one_nk
    dn = one_nk * ca.tan(xi)
    dxi = one_nk * c / cos_xi - kappa
    dv = ax / ca.fmax(sdot, 1e-6)  # the energy form (dphi) is what holds at v = 0
    dphi = ca.vertcat(ax * one_nk / cos_xi, dn, dxi)
    dx = ca.vertcat(dv, dn, dxi)
    # per-axle ellipses (hybridlap.axles): the loads follow a_x = (F_x - R) / m, which the
    # controls give directly, so there is no fixed point to solve here
    free_split = nu == (3 if total_force else 5)
    if free_split:  # the free side of the split is the optimiser's (hybridlap.axles)
        w = u[-1]
        use_f, use_r = ph.axle_usages(fx, fy, v, veh, ph.CA, front_share=w)
    else:
        use_f, use_r = ph.axle_usages(fx, fy, v, veh, ph.CA)
    ellipse = ca.fmax(use_f, use_r)
    # the point mass: both rows are the same ellipse; one row keeps the constraints
    # independent (two equal rows would violate LICQ)
    g_ell = use_f - 1 if axles.is_point_mass(veh) else ca.vertcat(use_f - 1, use_r - 1)
    if free_split:
        g_ell = ca.vertcat(g_ell, -w, w - 1)
    if veh.motor is not None:
        mot = veh.motor
        w = ph.motor_speed(v, fd, mr, veh)
        if mot.table_speed:
            t_lim = [ph.motor_torque_max(w, mot, ph.CA)]
            t_reg = [ph.motor_regen_torque_max(w, mot, ph.CA)]
        else:  # each smooth piece of the envelope on its own: no kinks for Ipopt
            t_lim = list(ph.motor_torque_pieces(w, mot, ph.CA))
            t_reg = t_lim[:2]  # regeneration: current and power limits, no back-EMF fade
        eta, r = veh.driveline.efficiency, veh.tyre.radius
        k_drive = mr * fd * eta / r  # wheel force per motor torque, driving
        k_regen = mr * fd / (eta * r) if veh.driveline.regen else 0.0 * mr
        if total_force:  # F_x below the engine's and the motor's envelopes together
            g_drive = ca.vertcat(*[(fx - fe - k_drive * t) / mg for t in t_lim])
            g_regen = ca.SX(0, 1)
        else:
            g_drive = ca.vertcat(*[(fm - k_drive * t) / mg for t in t_lim])
            g_regen = ca.vertcat(*[(-fm - k_regen * t) / mg for t in t_reg])
        g_speed = w / mot.speed_limit - 1 if mot.max_speed is not None else \
            (ca.SX(0, 1) if total_force else 0 * v)
        if mot.max_speed is not None:
            caps.append(ph.motor_speed_cap(fd, mr, veh))
    elif total_force:
        g_drive = (fx - fe) / mg
        g_regen = ca.SX(0, 1)
        g_speed = ca.SX(0, 1)
    else:
        g_drive = fm / mg
        g_regen = -fm / mg
        g_speed = 0 * v
    g = ca.vertcat(g_ell, g_drive, g_regen, g_speed)
    if ph.has_rev_cap(veh):  # the engine's rev limit in top gear as a speed cap
        caps.append(ph.rev_speed_cap(fd, veh))
        g = ca.vertcat(g, v / caps[-1] - 1)
    for vcap in caps if cap_rows else ():  # each cap's approach row (CAP_APPROACH)
        g = ca.vertcat(g, (ax - vcap * (vcap - v) * p_ode[2]) / G)
    if taylor:
        ode: Any = TaylorODE(ca.Function(
            "lap_ode_q", [x, u, p_ode, kappa, q], [dx, dphi, sdot, g, fe],
            ["x", "u", "p", "kappa", "q"], ["dx", "dphi", "sdot", "g", "fe"]), q_fun, q_full)
    else:
        ode = ca.Function("lap_ode", [x, u, p_ode, kappa], [dx, dphi, sdot, g, fe],
                          ["x", "u", "p", "kappa"], ["dx", "dphi", "sdot", "g", "fe"])
    out = [fe, fx, fy, ellipse, ax]
    if taylor:  # reported at the exact spline: q at the point itself
        out = ca.substitute(out, [q], [q_fun(x, p)])
    outputs = ca.Function("lap_out", [x, u, p, kappa], out,
                          ["x", "u", "p", "kappa"], ["fe", "fx", "fy", "ellipse", "ax"])
    return LapModel(veh, ode, outputs, mg, nu)
