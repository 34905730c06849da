"""The OCP's energy block: battery and fuel states, per-lap budgets, the torque split.

Added to an :class:`~ocp.problem.OCPProblem` built with ``energy=True``. Everything is
vectorised over the mesh nodes (one ``Function.map`` per quantity) and every budget is an
``opti.parameter``, so a new budget re-solves the same problem without rebuilding it.

Formulation (SI inside, scaled to order one):

* **Power.** The motor's wheel power ``p = F_m v`` (W) is split as ``p = p_d - p_r`` with
  the regenerated part ``p_r = r m g v`` from a variable ``r >= 0`` (per ``m g``) and
  ``p_d = p + p_r >= 0``; the electrical power is then linear in the two,
  ``P_e = p_d / (eta_d eta_m) - eta_d eta_r p_r``
  (:func:`hybridlap.energy.motor_electrical_power` without its kink at ``p = 0``). Any
  ``r`` above ``max(-F_m, 0) / m g`` only overstates the energy, so the budget is met
  conservatively, and a binding budget (or the tiny cost on ``r`` in the objective) puts
  it at ``max(-F_m, 0)``: the reported totals (:func:`hybridlap.energy.add_energy`,
  exact) are at most the optimiser's own; a smoothed ``|p|`` would put the optimum on its
  kink at many nodes (docs/decisions/0005). The terminal
  power ``P_t = P_e + P_aux`` stays within the battery's limits
  (:func:`hybridlap.energy.terminal_limits`), and the store delivers
  ``P_b = V I(P_t)`` (:func:`hybridlap.energy.battery_power`).
* **States.** Net battery energy ``E`` and fuel mass ``m_f`` since the start, on the
  lap's intervals: ``E_{k+1} = E_k + (P_b,k + P_b,k+1) dt_k / 2`` with the
  transcription's own interval times ``dt_k``; the same trapezoid in time that
  :func:`hybridlap.energy.add_energy` reports, so the budget the optimiser is held to and
  the reported net are the same number. Sparse: one equality per interval, no dense row.
* **Budgets.** ``E_end <= B`` (``battery_budget``, J), or ``E_end = 0``
  (charge-sustaining), and ``m_f,end <= fuel_budget`` (kg); unlimited by default.
* **No load-point shifting** (unless ``driveline.load_point_shifting``): the engine may
  not charge the battery through the motor while it drives. That is the complementarity
  ``e * max(-p, 0) = 0`` on each interval's mean (the trapezoid's: imposed only at the
  nodes, the optimiser shifted load by odd-even chatter, engine at node k and
  regeneration at node k+1, ~100 kJ per lap on ``paper_800m`` at a 0 kJ budget). It is
  an exact penalty in the objective, ``rho * mean_k(mean(e) mean(p_r)) / P_REF`` (both
  factors >= 0), not a constraint: a relaxed constraint ``mean(e) mean(p_r) <= delta``
  has no interior where both vanish (docs/decisions/0003). A finite ``rho`` is exact only
  if it exceeds the complementarity's multiplier, so :meth:`OCPProblem.solve
  <ocp.problem.OCPProblem.solve>` checks the leak (:func:`lps_energy`) against
  :data:`LPS_TOL_J` and re-solves with ``rho`` ten times larger (up to :data:`RHO_MAX`)
  until it is met; a leak still above it is a failed solve, never a lap time.
"""

from __future__ import annotations

import math
from typing import Any

import casadi as ca
import numpy as np

from hybridlap import energy as en
from hybridlap.result import LapResult
from hybridlap.track import Track

from .transcription import _next, _this

E_REF = 1.0e5  #: J, battery-energy scale
P_REF = 1.0e4  #: W, power scale
F_REF = 0.01  #: kg, fuel-mass scale
BIG = 1.0e20  #: an unlimited bound (Ipopt reads |bound| >= 1e19 as none)
RHO_0 = 10.0  #: first weight of the no-load-point-shifting penalty (-, objective units)
RHO_MAX = 1.0e4  #: largest weight tried before the leak is declared a failure
LPS_TOL_J = 1.0  #: load-point shifting per lap above which the penalty is raised (J)


class EnergyBlock:
    """Battery and fuel states with per-lap budgets on a built problem.

    Parameters
    ----------
    prob : OCPProblem
        The problem under construction (its transcription has been discretised).
    """

    def __init__(self, prob: Any):
        veh = prob.vehicle
        if veh.battery is None and veh.motor is not None:
            raise ValueError("[battery]: an energy budget needs a battery section")
        self.vehicle = veh
        self.closed = prob.closed
        opti, dis = prob.opti, prob.dis
        m, n = prob.m, prob.n
        x, u = dis.x_nodes, dis.u_nodes
        v, fm, e = x[0, :], u[1, :], u[0, :]
        # engine force at the nodes from the model (no second model); the transcription's
        # own evaluation where it has one (a second B-spline call node tripled the Hessian)
        if dis.fe_nodes is not None:
            fe = dis.fe_nodes
        else:
            fe = prob.model.outputs.map(m)(x, u, ca.repmat(prob.p, 1, m), prob.P_kappa)[0]
        # ---- battery power: wheel power split into driving and regenerated parts
        if veh.motor is not None:
            eta_d = veh.driveline.efficiency
            a1 = 1.0 / (eta_d * veh.motor.efficiency)
            a2 = eta_d * en.regen_efficiency(veh)
        else:
            a1 = a2 = 0.0
        mg = self.mg = prob.model.force_scale
        rs = opti.variable(1, m)  # regenerated force per m g, >= max(-F_m, 0) / m g
        opti.subject_to(ca.vec(rs) >= 0)
        opti.subject_to(ca.vec(fm / mg + rs) >= 0)
        p = fm * v
        p_r = rs * mg * v
        aux = veh.battery.aux_power if veh.battery is not None else 0.0
        pt = a1 * (p + p_r) - a2 * p_r + aux
        p_dis, p_chg = en.terminal_limits(veh.battery)
        lo_t = -p_chg / P_REF if math.isfinite(p_chg) else -BIG
        hi_t = p_dis / P_REF if math.isfinite(p_dis) else BIG
        opti.subject_to(opti.bounded(lo_t, ca.vec(pt) / P_REF, hi_t))
        bat = veh.battery
        if bat is not None and bat.internal_resistance > 0:
            V, R = bat.voltage, bat.internal_resistance
            # V I with I = 2 P / (V + sqrt(V^2 - 4 R P)); the floor keeps the root defined
            # in Ipopt's trial points (the limit on P_t keeps the solution well inside)
            pb = V * 2.0 * pt / (V + ca.sqrt(ca.fmax(V * V - 4.0 * R * pt, 1e-4 * V * V)))
        else:
            pb = pt
        # ---- states on the intervals (the transcription's own dt)
        dE = 0.5 * (_this(pb, self.closed) + _next(pb, self.closed)) * dis.dt
        Es = opti.variable(1, n + 1)
        step = P_REF / float(prob.sx[0])  # J per metre at 10 kW and the reference speed
        opti.subject_to(Es[0] == 0)
        opti.subject_to(ca.vec((E_REF * (Es[1:] - Es[:-1]) - dE) / step) == 0)
        self.P_elo = opti.parameter()
        self.P_ehi = opti.parameter()
        opti.subject_to(opti.bounded(self.P_elo, Es[-1], self.P_ehi))
        # ---- fuel flow (kg/s) and mass
        if veh.engine is not None:
            ff = fe * v / (veh.driveline.efficiency * veh.engine.thermal_efficiency
                           * veh.engine.fuel_lhv)
            lhv = veh.engine.fuel_lhv
        else:
            ff = 0 * v
            lhv = 43e6
        dF = 0.5 * (_this(ff, self.closed) + _next(ff, self.closed)) * dis.dt
        Fs = opti.variable(1, n + 1)
        opti.subject_to(Fs[0] == 0)
        opti.subject_to(ca.vec((F_REF * (Fs[1:] - Fs[:-1]) - dF) / (step / lhv)) == 0)
        self.P_fhi = opti.parameter()
        opti.subject_to(Fs[-1] <= self.P_fhi)
        if veh.motor is not None and not veh.driveline.load_point_shifting:
            # over each interval, not only at the nodes: the trapezoid averages the ends, so
            # an engine at one node and regeneration at the next would shift load unseen
            e_i = 0.5 * (_this(e, self.closed) + _next(e, self.closed))
            r_i = 0.5 * (_this(p_r, self.closed) + _next(p_r, self.closed))
            self.P_rho = opti.parameter()
            lps = self.P_rho * ca.sum2(e_i * r_i / P_REF) / n
        else:
            self.P_rho = None
            lps = 0.0
        #: a tiny cost on the regeneration variable, so that it is ``max(-F_m, 0)`` where
        #: no budget binds (below Ipopt's tolerance in the lap time), and the penalty
        self.objective = 1e-4 * ca.sum2(rs) / n + lps
        self.rs = rs
        self.Es, self.Fs = Es, Fs
        self.p_expr, self.pb_expr = p, pb
        self.opti = opti
        self.budget: dict[str, Any] = {}
        self.set_budget()

    # ------------------------------------------------------------------ budgets
    def set_budget(self, battery_budget: float | None = None, charge_sustaining: bool = False,
                   fuel_budget: float | None = None, rho: float = RHO_0) -> None:
        """Set the per-lap budgets (parameters only: no rebuild).

        Parameters
        ----------
        battery_budget : float, optional
            Cap on the net battery energy (J); ``None`` or ``inf``: unlimited.
        charge_sustaining : bool
            Net battery energy exactly 0 (overrides ``battery_budget``).
        fuel_budget : float, optional
            Cap on the fuel mass (kg); ``None`` or ``inf``: unlimited.
        rho : float
            Weight of the no-load-point-shifting penalty (default :data:`RHO_0`).
        """
        o = self.opti
        usable = en.usable_energy(self.vehicle.battery)
        if charge_sustaining:
            hi = lo = 0.0
        else:
            b = math.inf if battery_budget is None else float(battery_budget)
            b = min(b, usable)
            hi = BIG if math.isinf(b) else b / E_REF
            lo = -BIG if math.isinf(usable) else -usable / E_REF
        o.set_value(self.P_ehi, hi)
        o.set_value(self.P_elo, lo)
        f = math.inf if fuel_budget is None else float(fuel_budget)
        o.set_value(self.P_fhi, BIG if math.isinf(f) else f / F_REF)
        if self.P_rho is not None:
            o.set_value(self.P_rho, float(rho))
        self.budget = {"battery_budget": battery_budget, "charge_sustaining": charge_sustaining,
                       "fuel_budget": fuel_budget}

    def set_guess(self, guess: LapResult, tr: Track, x_nodes: np.ndarray,
                  u_nodes: np.ndarray) -> None:
        """Set the initial values of ``E`` and ``m_f`` from the guess's channels."""
        o = self.opti
        ch, st = guess.channels, guess.stats
        s = tr.s

        def cum(name: str, total: str) -> np.ndarray:
            if name not in ch or total not in st:
                return np.zeros(s.size + (1 if self.closed else 0))
            val = np.interp(s, ch["s"], ch[name])
            return np.append(val, st[total]) if self.closed else val

        o.set_initial(self.rs, np.maximum(-u_nodes[1], 0.0).reshape(1, -1) / self.mg)
        E = cum("battery_energy", "battery_net_j")
        Fm = cum("fuel_mass", "fuel_mass_kg")
        n1 = self.Es.shape[1]
        o.set_initial(self.Es, E[:n1].reshape(1, -1) / E_REF)
        o.set_initial(self.Fs, Fm[:n1].reshape(1, -1) / F_REF)

    def stats(self, getv: Any) -> dict[str, float]:
        """Return the optimiser's own totals (its states at the lap's end)."""
        return {"ocp_battery_net_j": float(np.asarray(getv(self.Es)).ravel()[-1]) * E_REF,
                "ocp_fuel_mass_kg": float(np.asarray(getv(self.Fs)).ravel()[-1]) * F_REF}


def _intervals(m: int, closed: bool) -> tuple[np.ndarray, np.ndarray]:
    """Return the first and second node of each of the lap's intervals (``m`` nodes)."""
    i0 = np.arange(m if closed else m - 1)
    return i0, (i0 + 1) % m


def lps_free_start(result: LapResult, vehicle: Any, closed: bool) -> LapResult:
    """Return ``result`` with no engine/regeneration overlap in any interval.

    Every node whose interval with a neighbour has the engine driving gives its
    regeneration to the friction brakes: the same force at every node, so the same lap,
    with the energy channels and totals made again (:func:`hybridlap.energy.add_energy`).
    :meth:`OCPProblem.solve <ocp.problem.OCPProblem.solve>` starts the energy block from
    it where it already meets the budgets. From the lap without budget on ``paper_800m``
    at 4 m (16.5 kJ of overlap) the unlimited-budget solve took 1,750 iterations to a lap
    1.0e-4 slower; from this start, 240 iterations to the same lap (docs/ocp_speed.md,
    session 14).

    Parameters
    ----------
    result : LapResult
        A lap with the split's channels (``engine_force``, ``motor_force``,
        ``brake_force``).
    vehicle : Vehicle
        Its car.
    closed : bool
        Whether the last node's interval ends at the first.
    """
    ch = {k: np.array(v, copy=True) for k, v in result.channels.items()}
    fm, fb = ch["motor_force"], ch["brake_force"]
    drive = np.asarray(ch["engine_force"]) > 1e-9 * vehicle.mass
    i0, i1 = _intervals(drive.size, closed)
    both = drive[i0] | drive[i1]  # the intervals with the engine driving at an end
    near = np.zeros_like(drive)
    near[i0[both]] = near[i1[both]] = True
    move = near & (fm < 0)
    fb[move] -= fm[move]
    fm[move] = 0.0
    # not the solution it came from: no ``solution_id``, so a warm start takes this lap
    stats = {k: v for k, v in result.stats.items()
             if k not in en.TOTALS and k != "solution_id"}
    out = LapResult(result.solver, result.success, result.status, result.message,
                    result.lap_time, ch, dict(result.params), stats, result.track_name,
                    result.vehicle_name)
    return en.add_energy(out, vehicle)


def meets_budgets(result: LapResult, battery_budget: float | None,
                  charge_sustaining: bool, fuel_budget: float | None) -> bool:
    """Whether a lap's energy totals meet the budgets (a charge-sustaining one: never).

    Parameters
    ----------
    result : LapResult
        With the totals of :func:`hybridlap.energy.add_energy`.
    battery_budget, charge_sustaining, fuel_budget
        As :meth:`OCPProblem.solve <ocp.problem.OCPProblem.solve>`.
    """
    st = result.stats
    if charge_sustaining or not st.get("battery_within_limits", True):
        return False
    if battery_budget is not None and not st.get("battery_net_j", math.inf) <= battery_budget:
        return False
    return fuel_budget is None or st.get("fuel_mass_kg", math.inf) <= fuel_budget


def lps_energy(result: LapResult, closed: bool) -> float:
    """Energy the engine put into the battery through the motor while driving (J).

    ``min(F_e, max(-F_m, 0)) v`` over each interval, with the engine and motor forces
    taken at either end (so odd-even chatter counts), integrated over the lap's
    intervals: 0 without load-point shifting (up to the penalty's leak, at most :data:`LPS_TOL_J`).
    """
    ch = result.channels
    if not result.success or "motor_force" not in ch:
        return math.nan
    fe, v = np.asarray(ch["engine_force"]), np.asarray(ch["v"])
    fr = np.maximum(-np.asarray(ch["motor_force"]), 0.0)
    dt = en.interval_times(ch["t"], result.lap_time, closed)
    i0, i1 = _intervals(v.size, closed)
    fe_i = 0.5 * (fe[i0] + fe[i1])
    fr_i = 0.5 * (fr[i0] + fr[i1])
    return float(np.sum(np.minimum(fe_i, fr_i) * 0.5 * (v[i0] + v[i1]) * dt))
