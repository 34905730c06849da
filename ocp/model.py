"""The lap-time OCP's model: curvilinear dynamics of the axle model on the shared physics.

Everything about the car comes from :mod:`hybridlap.physics` evaluated with the CasADi
backend; this module only arranges it as ODEs in arc length ``s`` (DESIGN.md):

* states ``x = (v, n, xi)``: speed (m/s), lateral offset (m, left positive), heading
  relative to the centreline (rad);
* controls ``u = (e, F_m, F_b, c)``: engine force as a fraction of its full-load envelope
  (-), motor force at the wheels (N, negative when regenerating), friction brake force
  (N, >= 0), and the curvature of the car's path (1/m);
* parameters ``p = (fd, mr)``: final drive and motor reduction (-).

``dt/ds = (1 - n kappa) / (v cos xi)``. The speed equation is also given in energy form,
``d(v^2/2)/ds = a_x (1 - n kappa) / cos xi``, which has no ``1/v`` and so stays regular
at a standing start; the trapezoidal transcription integrates that form, which makes it
the same update as the QSS kernel's Heun step at zero track width.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca

from hybridlap import axles
from hybridlap import physics as ph
from hybridlap.params import G, Vehicle

STATE_NAMES = ("v", "n", "xi")
CONTROL_NAMES = ("e", "fm", "fb", "c")
#: path constraints returned by the model, each feasible when <= 0: the friction ellipse
#: of each axle (one row for the point mass, where the two coincide), the motor's drive
#: and regeneration limits as one row per smooth piece of its envelope, its speed limit
PATH_NAMES = ("ellipse_front", "ellipse_rear", "motor_drive...", "motor_regen...",
              "motor_speed", "engine_speed (gearbox.rev_cut = 'cap' only)")


@dataclass(frozen=True, eq=False)
class LapModel:
    """CasADi functions of the curvilinear lap model for one vehicle.

    Attributes
    ----------
    ode : casadi.Function
        ``(x, u, p, kappa) -> (dx/ds, dphi/ds, sdot, g, F_e)`` where
        ``phi = (v^2/2, n, xi)``, ``sdot = ds/dt`` (m/s), ``g`` are the path constraints
        (``<= 0``, scaled to order one, see :data:`PATH_NAMES`) and ``F_e`` is the engine
        force (N), for the energy block where the ODE is evaluated at the nodes.
    outputs : casadi.Function
        ``(x, u, p, kappa) -> (F_e, F_x, F_y, ellipse, ax)`` for reporting.
    """

    vehicle: Vehicle
    ode: Any
    outputs: Any
    force_scale: float


def build_model(veh: Vehicle) -> LapModel:
    """Build the CasADi model of ``veh`` from the shared physics functions."""
    # SX: the engine envelope's B-spline enters as a call node (physics.EngineTables.casadi)
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u", 4)
    p = ca.SX.sym("p", 2)
    kappa = ca.SX.sym("kappa")
    v, n, xi = x[0], x[1], x[2]
    e, fm, fb, c = u[0], u[1], u[2], u[3]
    fd, mr = p[0], p[1]
    mg = veh.mass * G

    fe = e * ph.engine_force_max(v, fd, veh, ph.CA)
    fx = fe + fm - fb  # tyre longitudinal force
    fy = veh.mass * v**2 * c
    ax = (fx - ph.resistance(v, veh)) / veh.mass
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
    use_f, use_r = ph.axle_usages(fx, fy, v, veh, ph.CA)
    ellipse = ca.fmax(use_f, use_r)
    # the point mass: both rows are the same ellipse; one row keeps the constraints
    # independent (two equal rows would violate LICQ)
    g_ell = use_f - 1 if axles.is_point_mass(veh) else ca.vertcat(use_f - 1, use_r - 1)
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
        g_drive = ca.vertcat(*[(fm - k_drive * t) / mg for t in t_lim])
        g_regen = ca.vertcat(*[(-fm - k_regen * t) / mg for t in t_reg])
        g_speed = w / mot.speed_limit - 1 if mot.max_speed is not None else 0 * v
    else:
        g_drive = fm / mg
        g_regen = -fm / mg
        g_speed = 0 * v
    g = ca.vertcat(g_ell, g_drive, g_regen, g_speed)
    if ph.has_rev_cap(veh):  # the engine's rev limit in top gear as a speed cap
        g = ca.vertcat(g, v / ph.rev_speed_cap(fd, veh) - 1)
    ode = ca.Function("lap_ode", [x, u, p, kappa], [dx, dphi, sdot, g, fe],
                      ["x", "u", "p", "kappa"], ["dx", "dphi", "sdot", "g", "fe"])
    outputs = ca.Function("lap_out", [x, u, p, kappa], [fe, fx, fy, ellipse, ax],
                          ["x", "u", "p", "kappa"], ["fe", "fx", "fy", "ellipse", "ax"])
    return LapModel(veh, ode, outputs, mg)
