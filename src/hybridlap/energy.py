"""Battery and fuel accounting: power flows, energy totals per lap, and their channels.

Everything here is a pure function of the lap's channels and the vehicle, written with an
array backend ``xp`` (:data:`~hybridlap.physics.NP` or :data:`~hybridlap.physics.CA`)
where the OCP needs the same expression symbolically.

Models (SI units throughout)
----------------------------
**Motor electrical power** (terminal power the motor+inverter draws, W; < 0 charging)
from the motor force at the wheels ``F_m`` (N) and the speed ``v`` (m/s)::

    driving       P_e = F_m v / (eta_d eta_m)          (F_m > 0)
    regenerating  P_e = F_m v eta_d eta_r              (F_m < 0)

with ``eta_d`` the driveline efficiency, ``eta_m`` the motor+inverter efficiency and
``eta_r`` its regeneration efficiency (``Motor.regen_efficiency``, default ``eta_m``). So
the regeneration efficiency from the wheels to the battery terminals is
``eta_d eta_r``. The battery terminals also carry a constant auxiliary load
``Battery.aux_power`` (W, default 0): ``P_t = P_e + P_aux``.

**Battery** (``Battery``): an open-circuit voltage ``V`` (the nominal ``voltage``,
held constant over a lap; its dependence on the state of charge is neglected) behind an
internal resistance ``R``. The terminal power is ``P_t = V I - R I^2``, so the current
and the power drawn from the stored (chemical) energy are::

    I   = 2 P_t / (V + sqrt(V^2 - 4 R P_t))        (A; = P_t / V when R = 0)
    P_b = V I = P_t + R I^2                          (W; the "battery_power" channel)

``P_b >= P_t``: discharging draws more than the motor gets, charging stores less than it
receives. The terminal power cannot exceed ``V^2 / (4 R)`` (matched load). The power
limits ``max_discharge_power`` and ``max_charge_power`` are read as limits on ``V I``,
i.e. current limits ``I_max = P_max / V`` (the bundled car's 42,350 W is 550 A x 77 V).
The state-of-charge window gives the usable energy
``capacity (soc_max - soc_min)``.

**Fuel** (``Engine``): brake thermal efficiency ``eta_th`` and lower heating value
``LHV`` (J/kg). Fuel power ``P_f = F_e v / (eta_d eta_th)`` (W; see
:func:`hybridlap.physics.engine_fuel_power`) and fuel mass flow ``P_f / LHV`` (kg/s).
There is no idle or overrun fuel flow (fuel cut when the engine does not drive); no BSFC
table: ``eta_th`` is constant over the engine map.

**Integration.** Totals integrate the channels over the lap's own time ``t`` by the
trapezoidal rule, point to point in track order. A closed lap also integrates the last
interval, from the last point back to the first (its duration is ``lap_time - t[-1]``),
so the totals cover exactly one lap; an open lap integrates ``t[0]`` to ``t[-1]``. The
OCP's budget constraint uses the same rule on the same points, so the energy it is held
to and the energy reported here are the same number.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import physics as ph
from .params import Battery, Vehicle
from .result import LapResult

#: energy totals written to ``LapResult.stats`` by :func:`add_energy` (unit, meaning)
TOTALS: dict[str, tuple[str, str]] = {
    "battery_used_j": ("J", "battery energy drawn while discharging (>= 0)"),
    "battery_regen_j": ("J", "battery energy stored while charging (>= 0)"),
    "battery_net_j": ("J", "net battery energy used over the lap (used - regen)"),
    "battery_loss_j": ("J", "internal-resistance loss in the battery"),
    "motor_energy_j": ("J", "net motor electrical energy at the terminals"),
    "aux_energy_j": ("J", "auxiliary electrical energy"),
    "battery_peak_power_w": ("W", "highest power drawn from the battery"),
    "battery_peak_current_a": ("A", "highest discharge current"),
    "fuel_mass_kg": ("kg", "fuel used over the lap"),
    "fuel_energy_j": ("J", "fuel energy (mass x LHV) used over the lap"),
}

#: channels written by :func:`add_energy` (unit, meaning)
ENERGY_CHANNELS: dict[str, tuple[str, str]] = {
    "battery_power": ("W", "power drawn from the battery's stored energy (<0: charging)"),
    "battery_current": ("A", "battery current (<0: charging)"),
    "battery_energy": ("J", "net battery energy used since the start"),
    "fuel_power": ("W", "fuel power"),
    "fuel_mass": ("kg", "fuel used since the start"),
}


# ---------------------------------------------------------------------------------
# power flows (backend-agnostic)
# ---------------------------------------------------------------------------------
#: one definition each, in :mod:`hybridlap.physics` (re-exported here)
regen_efficiency = ph.regen_efficiency
motor_electrical_power = ph.motor_electrical_power


def terminal_power(f_motor: Any, v: Any, veh: Vehicle, xp: Any = ph.NP) -> Any:
    """Power at the battery terminals (W): motor electrical power plus the auxiliary load."""
    aux = veh.battery.aux_power if veh.battery is not None else 0.0
    return motor_electrical_power(f_motor, v, veh, xp) + aux


def battery_current(p_term: Any, bat: Battery | None, xp: Any = ph.NP) -> Any:
    """Battery current (A; < 0 charging) for terminal power ``p_term`` (W).

    ``I = 2 P / (V + sqrt(V^2 - 4 R P))``, the root of ``P = V I - R I^2`` that is
    continuous through ``P = 0``. Beyond the matched-load power ``V^2 / (4 R)`` the
    square root is clamped at 0 (current ``V / (2 R)``); :func:`add_energy` flags it.
    With no battery section, an ideal source at 1 V: ``I = P``.
    """
    if bat is None:
        return 1.0 * p_term
    V, R = bat.voltage, bat.internal_resistance
    disc = xp.fmax(V * V - 4.0 * R * p_term, 0.0)
    return 2.0 * p_term / (V + xp.sqrt(disc))


def battery_power(p_term: Any, bat: Battery | None, xp: Any = ph.NP) -> Any:
    """Power drawn from the battery's stored energy (W): ``V I = P_t + R I^2``."""
    if bat is None:
        return 1.0 * p_term
    return bat.voltage * battery_current(p_term, bat, xp)


def terminal_limits(bat: Battery | None) -> tuple[float, float]:
    """Terminal power limits ``(P_discharge_max, P_charge_max)`` (W, both >= 0).

    From the current limits ``I = P_max / V`` (and the matched-load limit ``V / (2 R)``
    when discharging): ``P_t = V I - R I^2`` at the discharge limit and
    ``|P_t| = V I + R I^2`` at the charge limit.
    """
    if bat is None:
        return math.inf, math.inf
    V, R = bat.voltage, bat.internal_resistance
    i_d = bat.max_discharge_power / V
    if R > 0:
        i_d = min(i_d, V / (2.0 * R))
    i_c = bat.max_charge_power / V
    return V * i_d - R * i_d**2, V * i_c + R * i_c**2


def usable_energy(bat: Battery | None) -> float:
    """Usable battery energy (J): ``capacity (soc_max - soc_min)``; inf with no battery."""
    if bat is None:
        return math.inf
    return bat.capacity * (bat.soc_max - bat.soc_min)


def speed_bound(veh: Vehicle) -> float:
    """Speed (m/s) no gearing can take the car beyond (``inf`` if there is none).

    Where even the tyre's longitudinal limit ``mu_x F_z`` no longer exceeds drag and
    rolling resistance (never, e.g., with downforce growing faster than drag).
    """
    v = np.linspace(0.0, 150.0, 15001)
    over = np.nonzero(veh.tyre.mu_x * ph.normal_load(v, veh) <= ph.resistance(v, veh))[0]
    return float(v[over[0]]) if over.size else math.inf


def regen_bound(veh: Vehicle, length: float, fd: float | None = None, mr: float | None = None,
                v0: float = 0.0) -> float:
    """Upper bound on the energy (J) one lap can put into the battery by regeneration.

    Without load-point shifting only braking charges the battery, and only the kinetic
    energy the drive gave the car can be braked: over a lap of length ``L`` the engine
    drives on a part ``L_e`` and the motor regenerates on a part ``L_r`` (never both),
    ``L_e + L_r <= L``, so the braked work is at most ``min(F_e L_e, F_r L_r) <= L F_e
    F_r / (F_e + F_r)``, with ``F_e`` and ``F_r`` the largest engine and regeneration
    forces (each capped by the tyre, ``mu_x F_z``) at any speed the car can reach. Motor
    boost cannot help: braking it back returns less than it cost. Drag, rolling, the
    friction brakes and the battery's internal loss only lower the true figure, as does
    the need to corner, so the bound is certain but loose.

    Parameters
    ----------
    veh : Vehicle
        The car.
    length : float
        Lap length (m).
    fd, mr : float, optional
        Final drive and motor reduction; ``None`` for either: any ratio (the forces are
        then the tyre's limit).
    v0 : float
        Start speed of an open lap (m/s): its kinetic energy may be braked as well.

    Returns
    -------
    float
        J, >= 0; 0 without a motor or with regeneration off, ``inf`` with load-point
        shifting allowed or where no top speed bounds the car.
    """
    if veh.motor is None or not veh.driveline.regen:
        return 0.0
    if veh.driveline.load_point_shifting:
        return math.inf
    vmax = max(speed_bound(veh), float(v0))
    if not math.isfinite(vmax):
        return math.inf
    v = np.linspace(0.0, vmax, 15001)
    tyre = veh.tyre.mu_x * ph.normal_load(v, veh)
    if fd is None or mr is None:
        f_e = f_r = float(np.max(tyre))
    else:
        f_e = float(np.max(np.minimum(ph.engine_force_max(v, fd, veh), tyre)))
        f_r = float(np.max(np.minimum(ph.regen_force_max(v, fd, mr, veh), tyre)))
    if f_e + f_r <= 0:
        return 0.0
    eta = veh.driveline.efficiency * regen_efficiency(veh)
    return eta * (length * f_e * f_r / (f_e + f_r) + 0.5 * veh.mass * v0**2)


def fuel_power(f_engine: Any, v: Any, veh: Vehicle) -> Any:
    """Fuel power (W) for engine wheel force ``f_engine`` (N) at ``v`` (m/s)."""
    return ph.engine_fuel_power(f_engine, v, veh)


def fuel_flow(f_engine: Any, v: Any, veh: Vehicle) -> Any:
    """Fuel mass flow (kg/s): fuel power over the lower heating value."""
    if veh.engine is None:
        return 0.0 * v
    return ph.engine_fuel_power(f_engine, v, veh) / veh.engine.fuel_lhv


# ---------------------------------------------------------------------------------
# integration over the lap
# ---------------------------------------------------------------------------------
def interval_times(t: np.ndarray, lap_time: float, closed: bool) -> np.ndarray:
    """Durations of the lap's intervals (s), point to point (closed: plus last -> first).

    Parameters
    ----------
    t : ndarray
        Elapsed time at each point, in track order (s).
    lap_time : float
        The lap time (s); closes the last interval of a closed lap.
    closed : bool
        Whether the lap wraps from the last point to the first.
    """
    t = np.asarray(t, dtype=float)
    dt = np.diff(t)
    if closed:
        dt = np.append(dt, lap_time - t[-1] + t[0])
    return dt


def lap_integral(y: np.ndarray, t: np.ndarray, lap_time: float, closed: bool) -> float:
    """Trapezoidal integral of ``y`` over one lap in time (unit of y times s)."""
    y = np.asarray(y, dtype=float)
    dt = interval_times(t, lap_time, closed)
    y1 = np.roll(y, -1) if closed else y[1:]
    y0 = y if closed else y[:-1]
    return float(np.sum(0.5 * (y0 + y1) * dt))


def cumulative(y: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Return the running trapezoidal integral of ``y`` over ``t`` (0 at the first point)."""
    y = np.asarray(y, dtype=float)
    inc = 0.5 * (y[1:] + y[:-1]) * np.diff(np.asarray(t, dtype=float))
    return np.concatenate([[0.0], np.cumsum(inc)])


@dataclass(frozen=True)
class _Flows:
    p_term: np.ndarray
    p_motor: np.ndarray
    current: np.ndarray
    p_batt: np.ndarray
    p_fuel: np.ndarray
    motor_force: np.ndarray
    brake_force: np.ndarray
    regen_clipped: bool


def _flows(ch: dict[str, np.ndarray], veh: Vehicle) -> _Flows:
    v = np.asarray(ch["v"], dtype=float)
    n = v.size
    fm = np.asarray(ch.get("motor_force", np.zeros(n)), dtype=float).copy()
    fb = np.asarray(ch.get("brake_force", np.zeros(n)), dtype=float).copy()
    fe = np.asarray(ch.get("engine_force", np.zeros(n)), dtype=float)
    bat = veh.battery
    _, p_chg = terminal_limits(bat)
    aux = bat.aux_power if bat is not None else 0.0
    clipped = False
    if veh.motor is not None and math.isfinite(p_chg):
        # the battery cannot take more than its charge limit: blend the rest to the brakes
        eta = veh.driveline.efficiency * regen_efficiency(veh)
        with np.errstate(divide="ignore", invalid="ignore"):
            fr_cap = np.where(v > 1e-9, (p_chg + aux) / (eta * v), np.inf)
        over = (fm < 0) & (-fm > fr_cap * (1 + 1e-9))
        if np.any(over):
            clipped = True
            fb[over] += -fm[over] - fr_cap[over]
            fm[over] = -fr_cap[over]
    p_motor = motor_electrical_power(fm, v, veh)
    p_term = p_motor + aux
    current = battery_current(p_term, bat)
    p_batt = battery_power(p_term, bat)
    return _Flows(p_term, p_motor, current, p_batt, fuel_power(fe, v, veh), fm, fb, clipped)


def _closed(result: LapResult, n: int) -> bool:
    """Whether a lap's channels wrap (a closed flying lap: t[-1] < lap_time)."""
    if "closed" in result.stats:
        return bool(result.stats["closed"])
    t = result.channels["t"]
    # an open lap ends at its last point; a closed one ends one interval past it
    return bool(n > 1 and result.lap_time - t[-1] > 1e-9 * max(result.lap_time, 1.0))


def energy_totals(result: LapResult, vehicle: Vehicle) -> dict[str, float]:
    """Battery and fuel totals over one lap (see :data:`TOTALS` for keys and units).

    Parameters
    ----------
    result : LapResult
        A successful lap with channels ``t``, ``v``, ``engine_force``, ``motor_force``
        (and ``brake_force``), in track order.
    vehicle : Vehicle
        The car the lap was driven with.

    Returns
    -------
    dict
        ``battery_used_j``, ``battery_regen_j``, ``battery_net_j``, ``battery_loss_j``,
        ``motor_energy_j``, ``aux_energy_j``, ``battery_peak_power_w``,
        ``battery_peak_current_a``, ``fuel_mass_kg``, ``fuel_energy_j`` (SI), plus
        ``battery_within_limits`` (bool).
    """
    return _totals(result, vehicle, _flows(result.channels, vehicle))


def _totals(result: LapResult, veh: Vehicle, fl: _Flows) -> dict[str, Any]:
    ch = result.channels
    t = np.asarray(ch["t"], dtype=float)
    closed = _closed(result, t.size)
    T = result.lap_time
    dt = interval_times(t, T, closed)  # once for every total (lap_integral's rule)

    def integ(y: np.ndarray) -> float:
        y = np.asarray(y, dtype=float)
        y1 = np.concatenate((y[1:], y[:1])) if closed else y[1:]
        y0 = y if closed else y[:-1]
        return float(np.sum(0.5 * (y0 + y1) * dt))

    return _totals_dict(veh, T, integ(np.maximum(fl.p_batt, 0.0)),
                        integ(np.maximum(-fl.p_batt, 0.0)), integ(fl.p_term),
                        integ(fl.p_fuel), integ(fl.p_motor), fl.p_batt, fl.current,
                        fl.p_term)


def _totals_dict(veh: Vehicle, T: float, used: float, regen: float, p_term_int: float,
                 fuel_j: float, motor_j: float, p_batt: np.ndarray, current: np.ndarray,
                 p_term: np.ndarray) -> dict[str, Any]:
    """Return the totals of :data:`TOTALS` from the lap's integrals (J) and power channels."""
    aux = veh.battery.aux_power if veh.battery is not None else 0.0
    lhv = veh.engine.fuel_lhv if veh.engine is not None else math.inf
    p_dis, _ = terminal_limits(veh.battery)
    return {
        "battery_used_j": used,
        "battery_regen_j": regen,
        "battery_net_j": used - regen,
        "battery_loss_j": (used - regen) - p_term_int,
        "motor_energy_j": motor_j,
        "aux_energy_j": aux * T,
        "battery_peak_power_w": float(np.max(p_batt)) if p_batt.size else 0.0,
        "battery_peak_current_a": float(np.max(current)) if current.size else 0.0,
        "fuel_mass_kg": fuel_j / lhv if math.isfinite(lhv) else 0.0,
        "fuel_energy_j": fuel_j,
        "battery_within_limits": bool(float(np.max(p_term, initial=0.0))
                                      <= p_dis * (1 + 1e-6)),
    }


def _set_forces(ch: dict[str, np.ndarray], fm: np.ndarray, fb: np.ndarray) -> None:
    """Put the motor and brake forces after regeneration clipping, and the motor's share."""
    ch["motor_force"] = fm
    ch["brake_force"] = fb
    if "motor_share" in ch and "engine_force" in ch:
        fe = np.asarray(ch["engine_force"], dtype=float)
        tot = fe + np.maximum(fm, 0.0)
        ch["motor_share"] = np.divide(np.maximum(fm, 0.0), tot, out=np.zeros_like(fe),
                                      where=tot > 1e-9)


def add_energy(result: LapResult, vehicle: Vehicle) -> LapResult:
    """Fill a lap's battery and fuel channels and totals (in place; returns it).

    Channels (see :data:`ENERGY_CHANNELS`): ``battery_power`` (W, drawn from the stored
    energy, internal loss included), ``battery_current`` (A), ``battery_energy`` (J, net
    used since the start), ``fuel_power`` (W) and ``fuel_mass`` (kg since the start).
    Stats (see :data:`TOTALS`): ``battery_used_j``, ``battery_regen_j``,
    ``battery_net_j``, ``fuel_mass_kg``, ``fuel_energy_j`` and more.

    If regeneration would exceed the battery's charge limit, the excess braking moves
    from the motor to the friction brakes (``motor_force``/``brake_force`` are updated
    and ``stats["regen_clipped"]`` is True). A discharge beyond the battery's limit
    cannot be fixed afterwards: ``stats["battery_within_limits"]`` is then False.
    A result without a lap (``success`` False or no channels) is returned unchanged.

    Parameters
    ----------
    result : LapResult
        A lap by QSS or OCP.
    vehicle : Vehicle
        The car it was driven with.

    Returns
    -------
    LapResult
        The same object.
    """
    ch = result.channels
    if not result.success or "t" not in ch or "v" not in ch or len(ch["t"]) < 2:
        return result
    from . import powertrain as pw  # numba: only where a lap's energy is asked for

    v = np.ascontiguousarray(ch["v"], dtype=float)
    n = v.size
    t = np.ascontiguousarray(ch["t"], dtype=float)

    def col(name: str) -> np.ndarray:
        return np.ascontiguousarray(ch[name], dtype=float) if name in ch else np.zeros(n)

    bat, pk = vehicle.battery, pw.pack(vehicle)
    _, p_chg = terminal_limits(bat)
    aux = bat.aux_power if bat is not None else 0.0
    lhv = vehicle.engine.fuel_lhv if vehicle.engine is not None else math.inf
    B = np.array([0.0 if bat is None else 1.0, 1.0 if bat is None else bat.voltage,
                  0.0 if bat is None else bat.internal_resistance, aux, p_chg, lhv])
    closed = _closed(result, n)
    T = result.lap_time
    rows, m, clipped = pw.energy_flows(v, col("motor_force"), col("brake_force"),
                                       col("engine_force"), t, T, closed, B, pk.E, pk.M)
    fm, fb, p_term, p_motor, current, p_batt, p_fuel = rows[:7]
    if clipped:
        _set_forces(ch, fm, fb)
    ch["battery_power"] = p_batt
    ch["battery_current"] = current
    ch["battery_energy"] = rows[7]
    ch["fuel_power"] = p_fuel
    ch["fuel_mass"] = rows[8]
    # the totals: numpy's sums of the same interval terms as _totals (the same bits)
    used, regen, p_term_int, fuel_j, motor_j = (float(np.sum(rows[k, :m]))
                                                for k in range(9, 14))
    result.stats.update(_totals_dict(vehicle, T, used, regen, p_term_int, fuel_j, motor_j,
                                     p_batt, current, p_term))
    result.stats["regen_clipped"] = clipped
    return result


def _add_energy_numpy(result: LapResult, vehicle: Vehicle) -> LapResult:
    """:func:`add_energy` in numpy (:func:`_flows`, :func:`_totals`): the tests' reference."""
    ch = result.channels
    if not result.success or "t" not in ch or "v" not in ch or len(ch["t"]) < 2:
        return result
    fl = _flows(ch, vehicle)
    t = np.asarray(ch["t"], dtype=float)
    if fl.regen_clipped:
        _set_forces(ch, fl.motor_force, fl.brake_force)
    lhv = vehicle.engine.fuel_lhv if vehicle.engine is not None else math.inf
    ch["battery_power"] = fl.p_batt
    ch["battery_current"] = fl.current
    ch["battery_energy"] = cumulative(fl.p_batt, t)
    ch["fuel_power"] = fl.p_fuel
    ch["fuel_mass"] = cumulative(fl.p_fuel, t) / lhv if math.isfinite(lhv) \
        else np.zeros_like(t)
    result.stats.update(_totals(result, vehicle, fl))
    result.stats["regen_clipped"] = fl.regen_clipped
    return result
