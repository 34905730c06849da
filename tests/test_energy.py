"""Battery and fuel accounting, rule-based QSS strategies, and the energy-limited OCP."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hybridlap.ocp.budget import LPS_TOL_J
from hybridlap.qss import strategies as st

import hybridlap
from hybridlap import InputError, LapResult, Track, qss
from hybridlap import energy as en
from hybridlap import physics as ph
from hybridlap.axles import without_load_transfer

#: the study's gearing: the motor is useful on paper_800m (near the QSS optimum)
GEARING = {"driveline.final_drive": 2.0, "driveline.motor_ratio": 1.0}


def _car(**ov) -> hybridlap.Vehicle:
    # the paper's point mass (the energy claims here were measured on it; issue 14)
    return without_load_transfer(hybridlap.load_vehicle("paper", {**GEARING, **ov}))


def _without_motor(veh: hybridlap.Vehicle) -> hybridlap.Vehicle:
    d = veh.to_dict()
    d.pop("motor")
    return hybridlap.vehicle_from_dict(d, source="without motor")


def _lap_integral(ch: dict, lap_time: float, name: str, closed: bool) -> float:
    """Independent trapezoid of a channel over one lap (closing the loop if closed)."""
    t, y = ch["t"], ch[name]
    if closed:
        t, y = np.append(t, lap_time), np.append(y, y[0])
    return float(np.trapezoid(y, t))


@pytest.fixture(scope="module")
def p800() -> Track:
    return hybridlap.load_track("paper_800m")


@pytest.fixture(scope="module")
def corners() -> Track:
    """A short closed lap with straights and corners of 8 to 25 m radius (0.5 m mesh)."""
    segs = [(60.0, 0.0), (25.1, -1 / 8), (40.0, 0.0), (47.1, 1 / 15), (30.0, 0.0),
            (39.3, 1 / 25)]
    edges = np.cumsum([0.0] + [seg[0] for seg in segs])
    length = float(edges[-1])
    n = int(round(length / 0.5))
    s = np.arange(n) * (length / n)
    kappa = np.array([segs[int(np.searchsorted(edges, si, side="right")) - 1][1] for si in s])
    return Track.from_curvature(s, kappa, 3.0, 3.0, closed=True, name="corners",
                                length=length)


# ----------------------------------------------------------------------- the model
def test_battery_current_solves_the_terminal_equation():
    bat = _car().battery
    V, R = bat.voltage, bat.internal_resistance
    p = np.array([-30e3, -5e3, 0.0, 1e3, 20e3, 0.99 * V**2 / (4 * R)])
    i = en.battery_current(p, bat)
    np.testing.assert_allclose(V * i - R * i**2, p, rtol=1e-10, atol=1e-6)
    # the physical root: small current for small power, same sign as the power
    assert np.all(np.sign(i) == np.sign(p))
    assert abs(i[3] - 1e3 / V) < 0.02 * 1e3 / V
    pb = en.battery_power(p, bat)
    np.testing.assert_allclose(pb, p + R * i**2, rtol=1e-12)
    assert np.all(pb >= p)  # the internal loss is always drawn from the store


def test_ideal_battery_and_limits():
    bat = _car(**{"battery.internal_resistance": 0.0}).battery
    p = np.array([-1e4, 0.0, 2e4])
    np.testing.assert_allclose(en.battery_power(p, bat), p)
    np.testing.assert_allclose(en.battery_current(p, bat), p / bat.voltage)
    p_dis, p_chg = en.terminal_limits(bat)
    assert p_dis == pytest.approx(bat.max_discharge_power)
    assert p_chg == pytest.approx(bat.max_charge_power)
    real = _car().battery
    p_dis, p_chg = en.terminal_limits(real)
    i_d = real.max_discharge_power / real.voltage
    assert p_dis == pytest.approx(min(real.voltage * i_d - real.internal_resistance * i_d**2,
                                      real.voltage**2 / (4 * real.internal_resistance)))
    assert en.usable_energy(real) == pytest.approx(real.capacity
                                                   * (real.soc_max - real.soc_min))


def test_motor_electrical_power_and_regen_efficiency():
    veh = _car()
    f = np.array([-800.0, 0.0, 500.0])
    v = np.array([10.0, 12.0, 15.0])
    # default: the same as the shared physics (motor efficiency both ways)
    np.testing.assert_allclose(en.motor_electrical_power(f, v, veh),
                               ph.motor_electrical_power(f, v, veh))
    eta_d, eta_m = veh.driveline.efficiency, veh.motor.efficiency
    veh2 = _car(**{"motor.regen_efficiency": 0.8})
    p = en.motor_electrical_power(f, v, veh2)
    assert p[0] == pytest.approx(-800.0 * 10.0 * eta_d * 0.8)
    assert p[2] == pytest.approx(500.0 * 15.0 / (eta_d * eta_m))
    with pytest.raises(InputError, match="regen_efficiency"):
        _car(**{"motor.regen_efficiency": 1.5})


def _synthetic(closed: bool, n: int = 50) -> LapResult:
    """A lap at constant speed with a constant motor force and engine force."""
    v = np.full(n, 10.0)
    ds = 1.0
    t = np.arange(n) * ds / 10.0
    lap = n * ds / 10.0 if closed else (n - 1) * ds / 10.0
    ch = {"s": np.arange(n) * ds, "t": t, "v": v, "engine_force": np.full(n, 300.0),
          "motor_force": np.full(n, 200.0), "brake_force": np.zeros(n)}
    return LapResult("qss", True, "ok", "synthetic", lap, ch,
                     stats={"closed": closed} if closed else {})


@pytest.mark.parametrize("closed", [True, False])
def test_add_energy_integrates_exactly_one_lap(closed):
    veh = _car(**{"battery.aux_power": 150.0})
    res = en.add_energy(_synthetic(closed), veh)
    T = res.lap_time
    p_term = 200.0 * 10.0 / (veh.driveline.efficiency * veh.motor.efficiency) + 150.0
    p_b = float(en.battery_power(p_term, veh.battery))
    assert res.stats["battery_net_j"] == pytest.approx(p_b * T, rel=1e-12)
    assert res.stats["battery_used_j"] == pytest.approx(p_b * T, rel=1e-12)
    assert res.stats["battery_regen_j"] == 0.0
    assert res.stats["aux_energy_j"] == pytest.approx(150.0 * T)
    assert res.stats["battery_loss_j"] == pytest.approx((p_b - p_term) * T, rel=1e-9)
    p_f = 300.0 * 10.0 / (veh.driveline.efficiency * veh.engine.thermal_efficiency)
    assert res.stats["fuel_energy_j"] == pytest.approx(p_f * T, rel=1e-12)
    assert res.stats["fuel_mass_kg"] == pytest.approx(p_f * T / veh.engine.fuel_lhv)
    # running channels: 0 at the start, the rate times the time
    np.testing.assert_allclose(res["battery_energy"], p_b * res["t"], atol=1e-9)
    np.testing.assert_allclose(res["fuel_mass"], p_f * res["t"] / veh.engine.fuel_lhv,
                               atol=1e-15)


def test_add_energy_blends_regen_beyond_the_charge_limit_to_the_brakes():
    veh = _car(**{"battery.max_charge_power": 2000.0, "battery.internal_resistance": 0.0})
    res = _synthetic(True)
    res.channels["motor_force"] = np.full(50, -1000.0)  # 10 kW at the wheels
    res.channels["engine_force"] = np.zeros(50)
    en.add_energy(res, veh)
    eta = veh.driveline.efficiency * veh.motor.efficiency
    np.testing.assert_allclose(res["motor_force"], -2000.0 / (eta * 10.0))
    np.testing.assert_allclose(res["brake_force"], 1000.0 - 2000.0 / (eta * 10.0))
    np.testing.assert_allclose(res["battery_power"], -2000.0)
    assert res.stats["regen_clipped"] is True


def test_add_energy_leaves_a_failed_result_alone():
    res = LapResult("qss", False, "stalled", "no lap", 10.0)
    assert en.add_energy(res, _car()) is res
    assert "battery_net_j" not in res.stats


# ----------------------------------------------------------------------- QSS balance
@pytest.mark.parametrize("ov", [{}, {"battery.internal_resistance": 0.0},
                                {"motor.regen_efficiency": 0.7, "battery.aux_power": 500.0}])
def test_qss_energy_balance_closes(p800, ov):
    veh = _car(**ov)
    res = qss.solve(veh, p800)
    st_ = res.stats
    assert st_["battery_used_j"] > 0 and st_["battery_regen_j"] > 0
    net = _lap_integral(res.channels, res.lap_time, "battery_power", closed=True)
    assert net == pytest.approx(st_["battery_net_j"], rel=1e-3)
    assert st_["battery_used_j"] - st_["battery_regen_j"] == pytest.approx(
        st_["battery_net_j"], rel=1e-9)
    fuel = _lap_integral(res.channels, res.lap_time, "fuel_power", closed=True)
    assert fuel / veh.engine.fuel_lhv == pytest.approx(st_["fuel_mass_kg"], rel=1e-3)
    # the chemical energy is the terminal energy plus the resistive loss
    p_term = en.terminal_power(res["motor_force"], res["v"], veh)
    term = _lap_integral({"t": res["t"], "p": p_term}, res.lap_time, "p", closed=True)
    assert st_["battery_net_j"] - term == pytest.approx(st_["battery_loss_j"], rel=1e-6)
    if veh.battery.internal_resistance == 0.0:
        assert st_["battery_loss_j"] == pytest.approx(0.0, abs=1e-6 * st_["battery_used_j"])
    else:
        assert st_["battery_loss_j"] > 0


def test_qss_open_lap_balance(straight_track):
    veh = _car()
    res = qss.solve(veh, straight_track(75.0), start="standing")
    assert res.stats["closed"] is False
    net = _lap_integral(res.channels, res.lap_time, "battery_power", closed=False)
    assert net == pytest.approx(res.stats["battery_net_j"], rel=1e-3)
    assert res["battery_energy"][-1] == pytest.approx(res.stats["battery_net_j"], rel=1e-9)


def test_qss_mechanical_work_balance(p800):
    """Sources minus brakes minus resistance do no net work over a flying lap."""
    veh = _car()
    res = qss.solve(veh, p800)
    ch = res.channels
    f = ch["engine_force"] + ch["motor_force"] - ch["brake_force"] - ph.resistance(ch["v"], veh)
    work = _lap_integral({"t": ch["t"], "p": f * ch["v"]}, res.lap_time, "p", closed=True)
    scale = _lap_integral({"t": ch["t"], "p": np.abs(f * ch["v"])}, res.lap_time, "p",
                          closed=True)
    assert abs(work) < 0.01 * scale


# ----------------------------------------------------------------------- strategies
@pytest.mark.parametrize("strategy", sorted(st.STRATEGIES))
def test_unlimited_budget_is_the_lap_without_budget(p800, strategy):
    veh = _car()
    ref = qss.solve(veh, p800)
    for budget in (None, math.inf, 1e9):
        res = st.solve_budget(veh, p800, budget, strategy=strategy)
        assert res.success and res.stats["budget_binds"] is False
        assert res.lap_time == pytest.approx(ref.lap_time, rel=1e-12)
        np.testing.assert_allclose(res.v, ref.v, rtol=1e-12)


@pytest.mark.parametrize("strategy", sorted(st.STRATEGIES))
def test_zero_budget_without_regen_is_the_engine_only_lap(p800, strategy):
    veh = _car(**{"driveline.regen": False})
    engine_only = qss.solve(_without_motor(veh), p800)
    res = st.solve_budget(veh, p800, 0.0, strategy=strategy)
    assert res.success
    assert res.stats["battery_net_j"] == pytest.approx(0.0, abs=1e-9)
    assert np.all(res["motor_force"] == 0.0)
    assert res.lap_time == pytest.approx(engine_only.lap_time, rel=1e-9)
    np.testing.assert_allclose(res.v, engine_only.v, rtol=1e-9)


@pytest.mark.parametrize("strategy", sorted(st.STRATEGIES))
def test_strategies_meet_their_budget(p800, strategy):
    veh = _car()
    full = st.solve_budget(veh, p800, None, strategy=strategy)
    none = _without_motor(veh)
    t_engine = qss.solve(none, p800).lap_time
    times = []
    for budget in (0.0, 20e3, 80e3):
        res = st.solve_budget(veh, p800, budget, strategy=strategy)
        assert res.success, res.message
        net = res.stats["battery_net_j"]
        assert net <= budget
        assert net >= budget - max(2e3, 0.02 * abs(budget))  # the budget is spent
        assert res.stats["budget_binds"] is True
        # the balance closes on the strategy's lap too
        assert _lap_integral(res.channels, res.lap_time, "battery_power", True) == \
            pytest.approx(net, rel=1e-3, abs=1.0)
        times.append(res.lap_time)
    assert full.lap_time < times[-1] < times[0] < t_engine
    assert all(b <= a for a, b in zip(times, times[1:], strict=False))


def test_strategies_on_a_standing_open_lap(straight_track):
    veh = _car()
    tr = straight_track(75.0)
    ref = qss.solve(veh, tr, start="standing")
    res = st.solve_budget(veh, tr, 20e3, strategy="zone_share", start="standing")
    assert res.success and res.stats["battery_net_j"] <= 20e3
    assert res.lap_time > ref.lap_time


@pytest.mark.parametrize("strategy", sorted(st.STRATEGIES))
def test_infeasible_budgets_are_reported(p800, strategy):
    veh = _car()
    no_boost = st.solve_budget(veh, p800, -1e9, strategy=strategy)
    assert not no_boost.success and no_boost.status == "budget_infeasible"
    assert math.isnan(no_boost.lap_time)
    regen = -no_boost.stats["min_net_j"]  # what regeneration alone supplies
    assert regen > 0
    # just above what regeneration supplies: feasible; below: infeasible
    ok = st.solve_budget(veh, p800, -0.9 * regen, strategy=strategy)
    assert ok.success and ok.stats["battery_net_j"] <= -0.9 * regen
    bad = st.solve_budget(veh, p800, -1.1 * regen, strategy=strategy)
    assert not bad.success and bad.status == "budget_infeasible"
    assert "regeneration" in bad.message
    # without regeneration, any negative budget is infeasible
    off = st.solve_budget(_car(**{"driveline.regen": False}), p800, -100.0,
                          strategy=strategy)
    assert off.status == "budget_infeasible"
    # a charge-sustaining lap whose regeneration cannot cover the auxiliary load
    aux = _car(**{"battery.aux_power": 3000.0, "driveline.regen": False})
    cs = st.solve_budget(aux, p800, None, strategy=strategy, charge_sustaining=True)
    assert not cs.success and cs.status == "budget_infeasible"


def test_strategy_bad_input(p800):
    with pytest.raises(InputError, match="strategy"):
        st.solve_budget(_car(), p800, 1e3, strategy="magic")
    with pytest.raises(InputError, match="budget"):
        st.solve_budget(_car(), p800, float("nan"))


def test_strategy_kernel_equals_plain_python(corners):
    veh = _car()
    su = st._setup(veh, corners, "flying", None)
    n = su.path.kappa.size
    args = (su.path.ds, su.path.kappa, su.vlim, su.vb, su.vs, su.tb.gtab, su.tb.htab, su.pt,
            su.tb.consts, su.bp, np.ones(n), 12.0, np.inf, np.full(n, -1, dtype=np.int64),
            np.full(1, np.inf))
    outs = []
    for f in (st.lap_boost, _plain_lap_boost()):
        v, b, fm, ez = np.empty(n), np.empty(n), np.empty(n), np.zeros(1)
        t = f(*args, v, b, fm, ez)
        outs.append((t, v, b, fm))
    assert outs[0][0] == pytest.approx(outs[1][0], rel=1e-12)
    for a, b in zip(outs[0][1:], outs[1][1:], strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    assert np.any(outs[0][2] == 0) and np.any(outs[0][2] == 1)


def _plain_lap_boost():
    """``lap_boost`` with every numba helper replaced by its plain-Python version."""
    import types

    from hybridlap.qss import kernel
    from numba.core.registry import CPUDispatcher

    ns = dict(vars(st))
    plain_kernel = types.SimpleNamespace(**{k: getattr(kernel.plain_python(), k)
                                            for k in vars(kernel.plain_python())})
    ns["kernel"] = plain_kernel
    for k, f in list(ns.items()):
        if isinstance(f, CPUDispatcher):
            g = f.py_func
            ns[k] = types.FunctionType(g.__code__, ns, g.__name__, g.__defaults__)
    return ns["lap_boost"]


def test_regen_bound_cases_and_scaling(p800):
    """The certain bound on what braking can put into the battery per lap."""
    veh = _car()
    assert en.regen_bound(_car(**{"driveline.regen": False}), 800.0) == 0.0
    assert en.regen_bound(_without_motor(veh), 800.0) == 0.0
    assert en.regen_bound(_car(**{"driveline.load_point_shifting": True}), 800.0) == math.inf
    fd, mr = GEARING.values()
    b = en.regen_bound(veh, 800.0, fd, mr)
    assert 0 < b < math.inf
    assert en.regen_bound(veh, 1600.0, fd, mr) == pytest.approx(2 * b, rel=1e-12)
    # an open lap may also brake its start speed's kinetic energy
    eta = veh.driveline.efficiency * en.regen_efficiency(veh)
    assert en.regen_bound(veh, 800.0, fd, mr, v0=10.0) - b == pytest.approx(
        eta * 0.5 * veh.mass * 100.0, rel=1e-9)
    # free ratios (the tyre's limit) bound every fixed gearing
    assert en.regen_bound(veh, 800.0) >= b
    # and it does bound a real lap's regeneration: the rules' no-boost lap
    q = st.solve_budget(veh, p800, -1e9, strategy="zone_share")
    assert q.status == "budget_infeasible"
    lap = qss.solve(veh, p800)
    assert lap.stats["battery_regen_j"] < b


# ----------------------------------------------------------------------- OCP
def test_ocp_budget_screen_and_bad_input(p800):
    """Budgets no lap can meet are reported up front (no Ipopt run), bad ones rejected."""
    from hybridlap.ocp.solver import budget_screen

    from hybridlap import ocp

    veh = _car()
    off = _car(**{"driveline.regen": False})
    aux = _car(**{"driveline.regen": False, "battery.aux_power": 500.0})
    usable = en.usable_energy(veh.battery)
    cases = [(off, dict(battery_budget=-1e3), "regeneration off"),
             (aux, dict(charge_sustaining=True), "auxiliary load"),
             (aux, dict(battery_budget=0.0), "auxiliary load"),
             (veh, dict(battery_budget=-1.01 * usable), "usable window"),
             (veh, dict(battery_budget=-1.01 * en.regen_bound(veh, p800.length, 2.0, 1.0)),
              "regen_bound"),
             # regeneration on, but an auxiliary load no braking can cover
             (_car(**{"battery.aux_power": 2e5}), dict(charge_sustaining=True),
              "auxiliary load"),
             (_without_motor(veh), dict(fuel_budget=0.0), "no motor")]
    for car, kw, words in cases:
        res = ocp.solve(car, p800, width=False, ds=4.0, **kw)
        assert not res.success and res.status == "budget_infeasible", (kw, res.status)
        assert math.isnan(res.lap_time) and words in res.message
        assert res.stats["screened"] is True
    # feasible edge cases pass the screen
    assert budget_screen(off, 0.0, False, None) is None
    assert budget_screen(veh, -0.5 * usable, False, None) is None
    most = en.regen_bound(veh, p800.length, 2.0, 1.0)
    assert budget_screen(veh, -0.99 * most, False, None, p800.length, (2.0, 1.0)) is None
    assert "regen_bound" in budget_screen(veh, -1.01 * most, False, None, p800.length,
                                          (2.0, 1.0))
    with pytest.raises(InputError, match="not both"):
        ocp.solve(veh, p800, battery_budget=1e3, charge_sustaining=True)
    with pytest.raises(InputError, match="fuel budget"):
        ocp.solve(veh, p800, fuel_budget=-1e-3)
    with pytest.raises(InputError, match="battery budget"):
        ocp.solve(veh, p800, battery_budget=float("nan"))
    with pytest.raises(InputError, match="inf for none"):  # -inf is no budget either
        ocp.solve(veh, p800, battery_budget=-math.inf)


def _centreline(track: Track, ds: float, veh: hybridlap.Vehicle) -> Track:
    half = 0.5 * veh.width
    return track.resample(ds).with_width(half, half)


def test_ocp_budget_lap_balance_and_strategies(p800):
    """A binding budget: the balance closes, the budget holds, the OCP beats every rule."""
    from hybridlap import ocp

    veh = _car()
    budget = 20e3
    res = ocp.solve(veh, p800, width=False, ds=2.0, battery_budget=budget)
    assert res.success, res.message
    st_ = res.stats
    net = _lap_integral(res.channels, res.lap_time, "battery_power", closed=True)
    assert net == pytest.approx(st_["battery_net_j"], rel=1e-3)
    assert st_["battery_used_j"] - st_["battery_regen_j"] == pytest.approx(
        st_["battery_net_j"], rel=1e-9)
    # the budget holds and binds; the optimiser's own energy is the conservative one
    assert budget - 1e3 < st_["battery_net_j"] <= budget + 1.0
    assert st_["ocp_battery_net_j"] >= st_["battery_net_j"] - 1.0
    assert st_["lps_energy_j"] <= LPS_TOL_J  # no load-point shifting, not even by chatter
    assert st_["lps_free_start"] is False  # the lap without budget does not meet it
    fuel = _lap_integral(res.channels, res.lap_time, "fuel_power", closed=True)
    assert fuel / veh.engine.fuel_lhv == pytest.approx(st_["fuel_mass_kg"], rel=1e-3)
    # no slower than any rule at the same budget on the same points
    tr = _centreline(p800, 2.0, veh)
    for s in st.STRATEGIES:
        q = st.solve_budget(veh, tr, budget, strategy=s)
        assert q.success and q.stats["battery_net_j"] <= budget
        assert res.lap_time <= q.lap_time, (s, res.lap_time, q.lap_time)


@pytest.mark.slow  # 35-50 s of OCP: the suite's 10-minute budget (CI 2026-12-17)
def test_ocp_lps_penalty_is_raised_until_exact(p800, monkeypatch):
    """A penalty weight too small to be exact leaks load-point shifting: the solve raises
    it tenfold until the leak is within tolerance, or fails if it may not."""
    from hybridlap.ocp import problem as op
    from hybridlap.ocp.solver import get_problem

    from hybridlap import ocp

    veh = _car()
    base = ocp.solve(veh, p800, width=False, ds=4.0)
    assert base.success
    tr = _centreline(p800, 4.0, veh)
    prob = get_problem(veh, tr.n, True, energy=True)
    monkeypatch.setattr(op, "RHO_0", 1e-2)
    monkeypatch.setattr(op, "RHO_MAX", 1e-2)
    weak = prob.solve(tr, 2.0, 1.0, base, battery_budget=20e3)
    assert not weak.success and weak.status == "lps_leak", weak.status
    assert math.isnan(weak.lap_time) and "charges the battery" in weak.message
    assert weak.stats["lps_energy_j"] > LPS_TOL_J
    monkeypatch.setattr(op, "RHO_MAX", 1e4)
    res = prob.solve(tr, 2.0, 1.0, base, battery_budget=20e3)
    assert res.success, res.message
    assert res.stats["lps_rho"] > 1e-2 and res.stats["lps_energy_j"] <= LPS_TOL_J
    assert res.stats["battery_net_j"] <= 20e3 + 1.0
    # the leak bought lap time: the exact lap is slower than the leaking one
    assert res.lap_time > weak.stats["lps_spurious_lap_time_s"]


# (marked slow in session 13: 95-144 s, 1,646-1,750 Ipopt iterations from the lap with
# its overlap; from the start without it, 6-12 s: docs/ocp_speed.md, session 14)
def test_ocp_unlimited_budget_is_the_lap_without_budget(p800):
    from hybridlap.ocp.solver import get_problem

    from hybridlap import ocp

    veh = _car()
    free = ocp.solve(veh, p800, width=False, ds=4.0)
    assert free.success
    unl = ocp.solve(veh, p800, width=False, ds=4.0, battery_budget=math.inf,
                    fuel_budget=math.inf)
    assert unl.success and unl.lap_time == free.lap_time  # inf is no budget
    # the energy block itself at an unlimited budget, started at the lap without budget
    # that ocp.solve starts a budgeted solve from (simple bounds and warm starts off:
    # SolverOptions.resolved), stays there. (From the lap with both on, 4.8e-4 slower:
    # its split ends at other ties, and this NLP has the local minima described below.)
    start_opts = ocp.SolverOptions().resolved(energy=True)
    start = ocp.solve(veh, p800, width=False, ds=4.0, options=start_opts)
    # the split model's lap without the caps' approach rows (free: one force with them,
    # decision 0012; the car's cap, 33.5 m/s, is not reached here): 2.7e-8 apart, the
    # split's tie-break and the rows' path
    assert start.lap_time == pytest.approx(free.lap_time, rel=1e-7)
    tr = _centreline(p800, 4.0, veh)
    prob = get_problem(veh, tr.n, True, energy=True)
    e = prob.solve(tr, 2.0, 1.0, start, battery_budget=math.inf)
    assert e.success, e.message
    # from the start without its engine/regeneration overlap (ocp.budget.lps_free_start;
    # from the overlapping lap: 1,750 iterations to a lap 1.0e-4 slower)
    assert e.stats["lps_free_start"] is True
    # not to the last digit: the two NLPs regularise differently (the block forbids load-
    # point shifting exactly, and with it the engine/regeneration overlap by which the lap
    # without it splits a switch; 24 kJ by ocp.budget.lps_energy here), and the energy NLP
    # has local minima 10-25 ms slower, which a start moved by a rounding can reach
    # (measured 2026-12-17 with the engine_use tie-break, docs/qss_speed.md: from the lap
    # without budget +1.2 ms, from the QSS lap +10.6 ms, from the cross-start below
    # +22 ms; from a QSS lap moved by 3e-16, +25 ms from the lap without budget and
    # +1.2 ms from the QSS lap). The claim is about the optimum, not one start: where the
    # first solve ends slower than the tolerance, both problems are started from the
    # same point, the energy lap (the lap without budget from there must come back to
    # it, then the energy block from that lap), and the better energy lap is compared.
    # The tolerance is unchanged; this lowers, not removes, the dependence on the start.
    rel = 5e-5
    if e.lap_time > free.lap_time * (1.0 + rel):
        plain = get_problem(veh, tr.n, True, options=start_opts, energy=False)
        f2 = plain.solve(tr, 2.0, 1.0, e)
        assert f2.success, f2.message
        # the lap without budget from the energy lap: the lap without budget again
        assert f2.lap_time == pytest.approx(free.lap_time, rel=rel)
        e2 = prob.solve(tr, 2.0, 1.0, f2, battery_budget=math.inf)
        assert e2.success, e2.message
        e = min(e, e2, key=lambda r: r.lap_time)
    assert e.lap_time == pytest.approx(free.lap_time, rel=rel)
    assert e.stats["lps_energy_j"] <= LPS_TOL_J
    # (the energy is not unique: where grip limits the car, any engine/motor split gives
    # the same lap; the two problems break that tie differently)
    assert e.stats["battery_net_j"] > 0


@pytest.mark.slow  # 35-50 s of OCP: the suite's 10-minute budget (CI 2026-12-17)
def test_ocp_zero_budget_without_regen_is_the_engine_only_lap(p800):
    """Nothing can charge the battery, so a 0 kJ budget leaves the motor unused."""
    from hybridlap import ocp

    veh = _car(**{"driveline.regen": False})
    res = ocp.solve(veh, p800, width=False, ds=4.0, battery_budget=0.0)
    eo = ocp.solve(_without_motor(veh), p800, width=False, ds=4.0)
    assert res.success and eo.success, (res.message, eo.message)
    assert res.lap_time == pytest.approx(eo.lap_time, rel=1e-4)
    assert res.stats["battery_used_j"] < 1.0 and res.stats["battery_regen_j"] < 1.0  # J
    # (the fuel is not compared: where grip holds the car, engine force and brakes are not
    # unique, and the two NLPs resolve that differently: 41.8 against 42.1 g)


@pytest.mark.slow
def test_ocp_energy_block_unlimited_from_the_qss_start(p800):
    """From a cold (QSS) start the energy NLP may stop in a slightly slower local minimum
    (14 ms of 46.8 s at 4 m, measured); never faster than the lap without it."""
    from hybridlap.ocp.solver import get_problem

    veh = _car()
    tr = _centreline(p800, 4.0, veh)
    free = get_problem(veh, tr.n, True).solve(tr, 2.0, 1.0, qss.solve(veh, tr))
    e = get_problem(veh, tr.n, True, energy=True).solve(tr, 2.0, 1.0, qss.solve(veh, tr),
                                                        battery_budget=math.inf)
    assert free.success and e.success
    assert free.lap_time * (1 - 1e-6) <= e.lap_time <= free.lap_time * (1 + 1e-3)


@pytest.mark.slow
@pytest.mark.parametrize("kw", [dict(battery_budget=0.0), dict(charge_sustaining=True),
                                dict(battery_budget=60e3)])
def test_ocp_more_budgets_beat_the_rules(p800, kw):
    from hybridlap import ocp

    veh = _car()
    b = kw.get("battery_budget", 0.0)
    res = ocp.solve(veh, p800, width=False, ds=2.0, **kw)
    assert res.success, res.message
    assert res.stats["battery_net_j"] <= b + 1.0
    if kw.get("charge_sustaining"):
        # the optimiser holds its own (conservative) energy at 0: the true net is at
        # most that
        assert res.stats["battery_net_j"] == pytest.approx(0.0, abs=200.0)
    tr = _centreline(p800, 2.0, veh)
    for s in st.STRATEGIES:
        q = st.solve_budget(veh, tr, b, strategy=s)
        assert res.lap_time <= q.lap_time, (s, res.lap_time, q.lap_time)


@pytest.mark.slow
def test_ocp_fuel_budget_too_small_is_not_a_lap(p800):
    """Not screened up front: Ipopt must fail, and the result carries no lap time."""
    from hybridlap import ocp

    veh = _car(**{"driveline.regen": False})
    res = ocp.solve(veh, p800, width=False, ds=8.0, battery_budget=0.0, fuel_budget=1e-4,
                    recover=False)
    assert not res.success and math.isnan(res.lap_time)
    assert "budget" in res.message


# ----------------------------------------------------------------------- the study
def _study_rows(out) -> list[dict]:
    import csv

    with open(out / "laps.csv", newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def _check_rules(rows: list[dict]) -> None:
    finite = [r for r in rows if r["method"] != "ocp" and r["budget_kj"] != "inf"
              and float(r["budget_kj"]) >= 0]
    assert finite
    for r in finite:  # every rule meets its budget, to 1 J
        assert r["success"] == "True", r
        assert float(r["battery_net_kj"]) <= float(r["budget_kj"]) + 1e-3, r
    bad = [r for r in rows if r["method"] != "ocp" and r["budget_kj"] != "inf"
           and float(r["budget_kj"]) < 0]
    assert bad and all(r["status"] == "budget_infeasible" and r["lap_time_s"] == ""
                       for r in bad)


def test_energy_study_rules_only_writes_everything(tmp_path):
    from hybridlap.studies import energy as study

    out = tmp_path / "e"
    assert study.main(["--quick", "--no-ocp", "--quiet", "--out", str(out)]) == 0
    for name in ("lap_time_vs_budget.png", "energy_map.png", "speed_energy_vs_distance.png",
                 "laps.csv", "report.md"):
        assert (out / name).stat().st_size > 0, name
    rows = _study_rows(out)
    _check_rules(rows)
    unl = {r["lap_time_s"] for r in rows if r["budget_kj"] == "inf"}
    assert len(unl) == 1  # every rule's unlimited lap is the lap without budget
    assert "regen_bound" in (out / "report.md").read_text(encoding="utf-8")


def test_energy_study_bad_arguments(capsys, tmp_path):
    from hybridlap.studies import energy as study

    assert study.main(["--budgets-kj", "10,abc", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("python -m studies.energy: error:") and "\n" not in err
    assert study.main(["--track", "no_such_track", "--out", str(tmp_path)]) == 2


@pytest.mark.slow
def test_energy_study_ocp_beats_every_rule(tmp_path):
    """The study's claim: at every binding budget the OCP is no slower than any rule."""
    from hybridlap.studies import energy as study

    out = tmp_path / "e"
    assert study.main(["--quick", "--quiet", "--out", str(out)]) == 0
    rows = _study_rows(out)
    _check_rules(rows)
    budgets = sorted({float(r["budget_kj"]) for r in rows
                      if r["budget_kj"] != "inf" and float(r["budget_kj"]) >= 0})
    for b in budgets:
        at = [r for r in rows if r["budget_kj"] != "inf" and float(r["budget_kj"]) == b]
        o = [r for r in at if r["method"] == "ocp" and r["success"] == "True"]
        assert o, f"no OCP lap at {b} kJ"
        assert float(o[0]["battery_net_kj"]) <= b + 1e-3
        rules = [float(r["lap_time_s"]) for r in at if r["method"] != "ocp"]
        assert float(o[0]["lap_time_s"]) <= min(rules), (b, o[0]["lap_time_s"], rules)


def test_lps_free_start_is_the_same_lap_without_overlap(p800):
    """The start the energy block takes where a lap meets the budgets: every node's force
    kept, no interval with the engine driving and the motor regenerating."""
    from hybridlap.ocp.budget import lps_energy, lps_free_start, meets_budgets

    from hybridlap import ocp

    veh = _car()
    lap = ocp.solve(veh, p800, width=False, ds=4.0,
                    options=ocp.SolverOptions().resolved(energy=True))
    assert lap.success and lps_energy(lap, True) > 1e3  # J: the case has overlap
    free = lps_free_start(lap, veh, True)
    a, b = lap.channels, free.channels
    fx = a["engine_force"] + a["motor_force"] - a["brake_force"]
    np.testing.assert_allclose(b["engine_force"] + b["motor_force"] - b["brake_force"], fx,
                               rtol=0, atol=1e-9)
    assert np.all(b["brake_force"] >= a["brake_force"])
    assert np.all(b["motor_force"] >= a["motor_force"])
    assert lps_energy(free, True) == 0.0
    assert free.lap_time == lap.lap_time and lap.channels["motor_force"] is not b["motor_force"]
    # another lap than the solution: a warm start must not take that solution's point
    assert "solution_id" in lap.stats and "solution_id" not in free.stats
    # less regeneration, so more net battery energy; the totals are made again
    assert free.stats["battery_net_j"] > lap.stats["battery_net_j"]
    assert meets_budgets(free, None, False, None)
    assert not meets_budgets(free, free.stats["battery_net_j"] - 1.0, False, None)
    assert not meets_budgets(free, None, True, None)  # charge-sustaining: never
    assert not meets_budgets(free, None, False, free.stats["fuel_mass_kg"] * 0.99)
