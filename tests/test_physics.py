"""The shared physics against closed forms: tyre, cornering, powertrain, top speed."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

import hybridlap
from hybridlap import physics as ph
from hybridlap.axles import without_load_transfer
from hybridlap.params import RPM, G


def _paper(**ov) -> hybridlap.Vehicle:
    """The paper's car as the paper's point mass (the closed forms here are its)."""
    return without_load_transfer(hybridlap.load_vehicle("paper", ov))


def _ellipse_residual(v: float, kappa: float, veh: hybridlap.Vehicle) -> float:
    """(R(v)/(mu_x Fz))^2 + (m v^2 kappa/(mu_y Fz))^2 - 1, written out from the parameters."""
    rho, cd, cl = veh.aero.air_density, veh.aero.cd_a, veh.aero.cl_a
    fz = veh.mass * G + 0.5 * rho * cl * v**2
    res = 0.5 * rho * cd * v**2 + veh.tyre.rolling_resistance * fz
    fy = veh.mass * v**2 * kappa
    return (res / (veh.tyre.mu_x * fz)) ** 2 + (fy / (veh.tyre.mu_y * fz)) ** 2 - 1.0


# ------------------------------------------------------------------ tyre and cornering
@pytest.mark.parametrize("radius", [5.0, 9.125, 20.0, 80.0])
def test_cornering_speed_without_aero_is_sqrt_mu_g_r(radius):
    veh = _paper(**{"aero.cd_a": 0.0, "aero.cl_a": 0.0, "tyre.rolling_resistance": 0.0})
    v = ph.cornering_speed(np.array([1.0 / radius, -1.0 / radius]), veh)
    assert v == pytest.approx(math.sqrt(veh.tyre.mu_y * G * radius), rel=1e-12)


@pytest.mark.parametrize("cl_a", [0.0, 1.5, 4.0])
@pytest.mark.parametrize("radius", [4.0, 9.125, 30.0, 150.0])
def test_cornering_speed_solves_the_ellipse_with_resistance(radius, cl_a):
    veh = _paper(**{"aero.cl_a": cl_a})
    k = 1.0 / radius
    v = float(ph.cornering_speed(np.array([k]), veh)[0])
    vs = np.linspace(1e-3, 1000.0, 100001)
    if np.all(_ellipse_residual(vs, k, veh) < 0):  # downforce outgrows the lateral load
        assert veh.aero.cl_a > 0 and np.isinf(v)
        return
    exact = brentq(_ellipse_residual, 1e-6, 1000.0, args=(k, veh), xtol=1e-14, rtol=1e-15)
    assert v == pytest.approx(exact, rel=1e-10)
    # resistance is what is left of the ellipse: the longitudinal force left equals R(v)
    assert ph.tyre_fx_max(v, k, veh) == pytest.approx(ph.resistance(v, veh), rel=1e-6)
    # drag and rolling make it slower than the frictionless-drive circle
    assert v < math.sqrt(veh.tyre.mu_y * ph.normal_load(v, veh) / (veh.mass * k))


def test_cornering_speed_unlimited_on_a_straight_without_drag():
    veh = _paper(**{"aero.cd_a": 0.0, "tyre.rolling_resistance": 0.0})
    assert np.isinf(ph.cornering_speed(np.array([0.0]), veh)[0])
    # with drag, even a straight has a grip limit: drag uses all of mu_x Fz
    veh = _paper()
    v = float(ph.cornering_speed(np.array([0.0]), veh)[0])
    assert ph.resistance(v, veh) == pytest.approx(veh.tyre.mu_x * ph.normal_load(v, veh),
                                                  rel=1e-9)


def test_ellipse_usage_and_tyre_fx_max_agree():
    veh = _paper(**{"aero.cl_a": 2.0})
    v, k = 8.0, 1.0 / 15.0
    fx = ph.tyre_fx_max(v, k, veh)
    assert ph.ellipse_usage(fx, veh.mass * v**2 * k, v, veh) == pytest.approx(1.0, rel=1e-12)
    assert ph.normal_load(v, veh) == pytest.approx(veh.mass * G + 0.5 * 1.1 * 2.0 * v**2)


# ------------------------------------------------------------------ engine and gearbox
# a shift blend this narrow is a hard cut: the envelope is then the textbook max over gears
HARD_CUT_RPM = 1e-6


def _engine_only(shift: str = "best", shift_rpm: float | None = None,
                 blend_rpm: float | None = None, band: str = "below",
                 rev_cut: str = "blend") -> hybridlap.Vehicle:
    d = hybridlap.load_vehicle("paper").to_dict()
    d.pop("motor")
    d["gearbox"]["shift"] = shift
    d["gearbox"]["shift_band"] = band
    d["gearbox"]["rev_cut"] = rev_cut
    d["gearbox"].pop("shift_speed_rpm", None)
    if shift_rpm is not None:
        d["gearbox"]["shift_speed_rpm"] = shift_rpm
    if blend_rpm is not None:
        d["gearbox"]["shift_blend_rpm"] = blend_rpm
        d["gearbox"]["rev_blend_rpm"] = blend_rpm
    return hybridlap.vehicle_from_dict(d, source="test")


def test_engine_torque_idle_floor_and_rev_limit():
    veh = _paper()
    e = veh.engine
    w = np.array([0.0, 0.5 * e.idle_speed, e.idle_speed, 8000 * RPM, e.rev_limit,
                  e.rev_limit * 1.001])
    t = ph.engine_torque(w, veh)
    t_idle = np.interp(e.idle_speed, e.speed, e.torque)
    np.testing.assert_allclose(t, [t_idle, t_idle, t_idle, 24.0, 21.96, 0.0], rtol=1e-12)


def _brute_force_best(u: np.ndarray, veh: hybridlap.Vehicle) -> tuple[np.ndarray, np.ndarray]:
    e, gb, r, eta = veh.engine, veh.gearbox, veh.tyre.radius, veh.driveline.efficiency
    gears, forces = [], []
    for ui in u:
        best_g, best_f = 0, 0.0
        for g, ratio in enumerate(gb.ratios, start=1):
            w = ui * gb.primary * ratio / r
            if w > e.rev_limit:  # no force past the rev limit
                continue
            f = np.interp(max(w, e.idle_speed), e.speed, e.torque) * gb.primary * ratio * eta / r
            if f > best_f:
                best_g, best_f = g, f
        gears.append(best_g)
        forces.append(best_f)
    return np.array(gears), np.array(forces)


def test_best_gear_is_the_max_force_gear():
    veh = _engine_only("best", blend_rpm=HARD_CUT_RPM)
    u_max = veh.engine.rev_limit * veh.tyre.radius / (veh.gearbox.primary * veh.gearbox.ratios[-1])
    u = np.linspace(0.0, 1.02 * u_max, 1530)  # no point exactly on a rev limit
    gear, force = ph.gear_choice(u, veh)
    g_ref, f_ref = _brute_force_best(u, veh)
    np.testing.assert_allclose(force, f_ref, rtol=1e-12, atol=1e-9)
    assert np.all(gear == g_ref)
    assert np.all(gear[u > u_max] == 0)
    assert set(gear[u < u_max]) == set(range(1, 7))
    # engine_force_max is fd * G(v fd), with G the cubic spline through the envelope
    # sampled every 0.05 m/s (a C2 function for the OCP): with the default shift blend it
    # follows the exact envelope to within 1 % of the peak force (it rounds the kinks where
    # the best gear changes and where the torque table bends)
    soft = _engine_only("best")
    fd = 7.0
    exact = fd * ph.gear_choice(u, soft)[1]
    np.testing.assert_allclose(ph.engine_force_max(u / fd, fd, soft), exact, rtol=0,
                               atol=0.01 * exact.max())


@pytest.mark.parametrize("where", ["below", "centred"])
def test_shift_blend_makes_the_envelope_continuous(where):
    """The blends: below or centred on each shift, above the top gear's rev limit (cap)."""
    for shift in ("best", "rpm"):
        hard = _engine_only(shift, blend_rpm=HARD_CUT_RPM, rev_cut="cap")
        soft = _engine_only(shift, band=where, rev_cut="cap")
        band = soft.gearbox.shift_blend
        gb, r, e = soft.gearbox, soft.tyre.radius, soft.engine
        u_max = e.rev_limit * r / (gb.primary * gb.ratios[-1])
        u_zero = (e.rev_limit + gb.rev_blend) * r / (gb.primary * gb.ratios[-1])
        u = np.linspace(0.0, u_zero, 200001)
        g_hard = ph.gear_choice(u, hard)[1]
        g_soft = ph.gear_choice(u, soft)[1]
        # the hard envelope jumps (at the shifts or the rev limits), the soft one does not:
        # its steps on this grid (2.8e-4 m/s) stay at the N level
        assert np.max(np.abs(np.diff(g_hard))) > 100.0
        assert np.max(np.abs(np.diff(g_soft))) < 5.0
        assert g_soft[-1] == 0.0
        # up to the top gear's rev limit (the speed cap) the soft envelope has the full
        # rev-limit force, as a hard cut: the band that ends it lies above the cap
        at_cap = ph.gear_choice(np.array([u_max]), soft)[1][0]
        assert at_cap == pytest.approx(ph.gear_choice(np.array([u_max * (1 - 1e-12)]),
                                                      hard)[1][0], rel=1e-9)
        assert at_cap > 0.5 * g_hard.max() / gb.ratios[0] * gb.ratios[-1]
        # outside the bands at each shift (the rev limit here) and above the top gear's rev
        # limit, the two are the same
        w = u[:, None] * gb.primary * np.asarray(gb.ratios) / r
        mid = e.rev_limit - (0.5 * band if where == "below" else 0.0)
        in_band = np.any(np.abs(w[:, :-1] - mid) < 0.5 * band, axis=1)
        in_band |= w[:, -1] >= e.rev_limit * (1 - 1e-12)
        np.testing.assert_allclose(g_soft[~in_band], g_hard[~in_band], rtol=1e-12)
        if where == "below":  # the band below only takes force away
            cap = w[:, -1] <= e.rev_limit  # up to the top gear's rev limit (the speed cap)
            if shift == "best":
                assert np.all(g_soft[cap] <= g_hard[cap] * (1 + 1e-12) + 1e-9)
            continue
        # a band centred on the shift gives the instantaneous shift's force on average: over
        # each shift band the soft envelope's integral is the hard one's within 2 % of the
        # area between them (the smoothstep is antisymmetric about the band's middle)
        du = u[1] - u[0]
        for k in range(len(gb.ratios) - 1):
            at = np.abs(w[:, k] - e.rev_limit) < 0.5 * band
            if shift == "best" and not np.any(np.abs(g_soft[at] - g_hard[at]) > 1e-6):
                continue  # the best rule left this gear before its rev limit
            diff = (g_soft[at] - g_hard[at]) * du
            assert abs(diff.sum()) < 0.02 * np.abs(diff).sum()


def test_default_rev_cut_is_a_blend_below_the_rev_limit():
    """rev_cut = "blend" (default): the top gear's force ends at its rev limit, no cap."""
    veh = _engine_only("rpm")
    gb, r, e = veh.gearbox, veh.tyre.radius, veh.engine
    assert gb.rev_cut == "blend" and gb.shift_band == "below" and not ph.has_rev_cap(veh)
    assert ph.rev_speed_cap(2.0, veh) == math.inf
    u_max = e.rev_limit * r / (gb.primary * gb.ratios[-1])
    w_lo = e.rev_limit - gb.shift_blend
    g = ph.gear_choice(np.array([w_lo / e.rev_limit * u_max * (1 - 1e-9), 0.5 * (
        1 + w_lo / e.rev_limit) * u_max, u_max]), veh)[1]
    assert g[0] > 2.0 * g[1] > 0.0 and g[2] == 0.0  # full, half-way down, zero at the limit
    v_rev = u_max / 2.0
    assert (1 - gb.shift_blend / e.rev_limit) * v_rev < ph.top_speed(veh, 2.0, 1.0) < v_rev


def test_rev_limit_in_top_gear_is_a_speed_cap():
    """rev_cut = "cap": the QSS top speed, the OCP's bound and the ODE reference share it."""
    from hybridlap import qss

    veh = _engine_only("best", rev_cut="cap")
    gb, r = veh.gearbox, veh.tyre.radius
    for fd in (2.0, 3.145):
        v_rev = veh.engine.rev_limit * r / (gb.primary * gb.ratios[-1] * fd)
        assert ph.rev_speed_cap(fd, veh) == pytest.approx(v_rev, rel=1e-15)
        assert ph.speed_cap(fd, 1.0, veh) == ph.rev_speed_cap(fd, veh)
        # enough power at the rev limit: the top speed is the cap itself (a hard cut's)
        assert ph.top_speed(veh, fd, 1.0) == pytest.approx(v_rev, rel=1e-12)
        assert qss.qss_top_speed(veh, fd, 1.0) == pytest.approx(v_rev, rel=1e-9)
    # the hybrid: the lower of the motor's mechanical limit and the engine's rev limit
    paper = _paper(**{"gearbox.rev_cut": "cap"})
    for fd, mr in ((3.145, 2.0), (1.95, 1.0)):
        caps = (ph.motor_speed_cap(fd, mr, paper), ph.rev_speed_cap(fd, paper))
        assert ph.speed_cap(fd, mr, paper) == min(caps)
    d = paper.to_dict()
    d.pop("engine")
    d.pop("gearbox")
    motor_only = hybridlap.vehicle_from_dict(d, source="test (motor only)")
    assert ph.rev_speed_cap(2.0, motor_only) == math.inf


@pytest.mark.parametrize("shift_rpm", [6000.0, 8000.0, 10000.0])
def test_rpm_rule_upshifts_at_shift_speed(shift_rpm):
    veh = _engine_only("rpm", shift_rpm, blend_rpm=HARD_CUT_RPM)
    gb, r = veh.gearbox, veh.tyre.radius
    w_shift = shift_rpm * RPM
    for g in range(1, len(gb.ratios)):  # 1st .. 5th: up-shift where gear g reaches w_shift
        u_sw = w_shift * r / (gb.primary * gb.ratios[g - 1])
        gear, _ = ph.gear_choice(np.array([u_sw * (1 - 1e-6), u_sw * (1 + 1e-6)]), veh)
        assert list(gear) == [g, g + 1]
    # with the default blend (below the shift speed), the gear in use changes inside it
    soft = _engine_only("rpm", shift_rpm)
    band = soft.gearbox.shift_blend
    for g in range(1, len(gb.ratios)):
        u_lo = (w_shift - band) * r / (gb.primary * gb.ratios[g - 1])
        u_sw = w_shift * r / (gb.primary * gb.ratios[g - 1])
        gear, _ = ph.gear_choice(np.array([u_lo * (1 - 1e-9), u_sw * (1 + 1e-9)]), soft)
        assert list(gear) == [g, g + 1]
    # centred on the shift speed, the gear carrying most of the force changes at the shift
    # speed, and the next gear has a share from half a band below it
    soft = _engine_only("rpm", shift_rpm, band="centred")
    for g in range(1, len(gb.ratios)):
        u_sw = w_shift * r / (gb.primary * gb.ratios[g - 1])
        gear, _ = ph.gear_choice(np.array([u_sw * (1 - 1e-6), u_sw * (1 + 1e-6)]), soft)
        assert list(gear) == [g, g + 1]
        u_lo = (w_shift - 0.5 * band) * r / (gb.primary * gb.ratios[g - 1])
        f_soft = ph.gear_choice(np.array([u_lo * (1 - 1e-9), u_lo * 1.001]), soft)[1]
        f_hard = ph.gear_choice(np.array([u_lo * (1 - 1e-9), u_lo * 1.001]), veh)[1]
        assert f_soft[0] == pytest.approx(f_hard[0], rel=1e-9)
        assert f_soft[1] != pytest.approx(f_hard[1], rel=1e-6)
    # engine speed never passes the shift speed below top gear; top gear runs to the rev limit
    fd = 5.0
    v = np.linspace(0.0, 14.0, 4001)
    gear = ph.engine_gear(v, fd, veh)
    w = ph.engine_speed(v, fd, veh)
    assert np.all(np.diff(gear[gear > 0]) >= 0)
    assert np.all(w[(gear > 0) & (gear < 6)] <= w_shift * (1 + 1e-9))
    assert np.all(w[gear > 0] <= veh.engine.rev_limit * (1 + 1e-9))
    assert np.all(w[gear > 0] >= veh.engine.idle_speed)
    assert gear[-1] == 0  # past the rev limit in 6th: no engine


def test_engine_speed_formula():
    veh = _paper()
    fd, v = 4.0, np.array([2.0, 5.0, 8.0])
    gear = ph.engine_gear(v, fd, veh)
    ratio = np.asarray(veh.gearbox.ratios)[gear - 1]
    w = v / veh.tyre.radius * veh.gearbox.primary * ratio * fd
    np.testing.assert_allclose(ph.engine_speed(v, fd, veh), np.maximum(w, veh.engine.idle_speed))


# ------------------------------------------------------------------ motor
def test_motor_voltage_scaling():
    m = _paper().motor
    assert m.scale == pytest.approx(77.0 / 96.0)
    assert m.power_limit == pytest.approx(30000.0 * 77.0 / 96.0)
    assert m.speed_zero_torque == pytest.approx(5000 * RPM * 77.0 / 96.0)
    assert m.max_speed == pytest.approx(5000 * RPM)


def test_motor_envelope_closed_form():
    m = _paper().motor
    w0, p, tpk, fade = m.speed_zero_torque, m.power_limit, m.peak_torque, m.fade
    w_base = p / tpk  # corner speed: torque limit -> power limit
    w = np.array([0.0, 0.5 * w_base, w_base, 0.5 * (w_base + w0 * (1 - fade)),
                  w0 * (1 - fade), w0 * (1 - 0.5 * fade), w0, 1.2 * w0])
    expected = np.minimum(tpk, p / np.maximum(w, 1e-300))
    expected *= np.clip((w0 - w) / (fade * w0), 0.0, 1.0)
    np.testing.assert_allclose(ph.motor_torque_max(w, m), expected, rtol=1e-12, atol=1e-12)
    assert ph.motor_torque_max(np.array([w0 * (1 - 0.5 * fade)]), m)[0] == pytest.approx(
        0.5 * p / (w0 * (1 - 0.5 * fade)))
    # peak power is reached, never exceeded
    ws = np.linspace(1.0, w0, 20001)
    pw = ph.motor_torque_max(ws, m) * ws
    assert pw.max() == pytest.approx(p, rel=1e-9)


def test_motor_wheel_forces_and_regeneration():
    veh = _paper()
    fd, mr = 3.145, 2.0
    v = np.array([1.0, 5.0, 9.0])
    wm = ph.motor_speed(v, fd, mr, veh)
    np.testing.assert_allclose(wm, v / veh.tyre.radius * mr * fd)
    t = ph.motor_torque_max(wm, veh.motor)
    eta, r = veh.driveline.efficiency, veh.tyre.radius
    np.testing.assert_allclose(ph.motor_force_max(v, fd, mr, veh), t * mr * fd * eta / r)
    # regeneration: current and power limits, without the back-EMF fade (so at 9 m/s,
    # above the no-load speed, the motor cannot drive but can still brake)
    m = veh.motor
    t_reg = np.minimum(m.peak_torque, m.power_limit / wm)
    np.testing.assert_allclose(ph.regen_force_max(v, fd, mr, veh), t_reg * mr * fd / (eta * r))
    assert t[-1] == 0.0 and t_reg[-1] > 0.0
    no_regen = _paper(**{"driveline.regen": False})
    assert np.all(ph.regen_force_max(v, fd, mr, no_regen) == 0.0)
    np.testing.assert_allclose(ph.drive_force_max(v, fd, mr, veh),
                               ph.engine_force_max(v, fd, veh) + ph.motor_force_max(v, fd, mr,
                                                                                    veh))
    assert ph.speed_cap(fd, mr, veh) == pytest.approx(5000 * RPM * r / (mr * fd))


def test_motor_table_alternative_matches_envelope():
    env = _paper()
    m = env.motor
    w_rpm = np.linspace(0.0, m.speed_zero_torque / RPM, 801)
    t = ph.motor_torque_max(w_rpm * RPM, m)
    tab = _paper(**{"motor.table_speed_rpm": w_rpm.tolist(),
                    "motor.table_torque_nm": t.tolist()})
    assert tab.motor.speed_zero_torque == pytest.approx(m.speed_zero_torque)
    w = np.linspace(0.0, 1.3 * m.speed_zero_torque, 3001)
    # piecewise-linear interpolation of a 801-point sampling: error << 0.1 N*m
    np.testing.assert_allclose(ph.motor_torque_max(w, tab.motor), ph.motor_torque_max(w, m),
                               atol=0.05)
    v = np.linspace(0.0, 12.0, 200)
    np.testing.assert_allclose(ph.drive_force_max(v, 3.145, 2.0, tab),
                               ph.drive_force_max(v, 3.145, 2.0, env), atol=0.5)


def test_motor_table_zero_beyond_and_flat_below():
    veh = _paper(**{"motor.table_speed_rpm": [500.0, 2000.0, 4000.0],
                    "motor.table_torque_nm": [90.0, 60.0, 40.0]})
    m = veh.motor
    w = np.array([0.0, 300 * RPM, 500 * RPM, 3000 * RPM, 4000 * RPM, 4000 * RPM * 1.001,
                  9000 * RPM])
    np.testing.assert_allclose(ph.motor_torque_max(w, m), [90, 90, 90, 50, 40, 0, 0],
                               atol=1e-9)


def test_casadi_backend_matches_numpy():
    ca = pytest.importorskip("casadi")
    for veh in (_paper(),
                _paper(**{"motor.table_speed_rpm": [500.0, 2000.0, 4000.0],
                          "motor.table_torque_nm": [90.0, 60.0, 40.0]})):
        fd, mr = 4.0, 3.0
        x = ca.MX.sym("v")
        f = ca.Function("f", [x], [ph.drive_force_max(x, fd, mr, veh, ph.CA),
                                   ph.regen_force_max(x, fd, mr, veh, ph.CA),
                                   ph.ellipse_usage(800.0 + 0 * x, 300.0 * x, x, veh, ph.CA)])
        v = np.linspace(0.0, 12.0, 157)
        out = [np.array(o).ravel() for o in f.map(len(v))(v.reshape(1, -1))]
        np.testing.assert_allclose(out[0], ph.drive_force_max(v, fd, mr, veh), rtol=1e-9,
                                   atol=1e-9)
        np.testing.assert_allclose(out[1], ph.regen_force_max(v, fd, mr, veh), rtol=1e-9,
                                   atol=1e-9)
        np.testing.assert_allclose(out[2], ph.ellipse_usage(800.0 + 0 * v, 300.0 * v, v, veh),
                                   rtol=1e-12)


# ------------------------------------------------------------------ top speed and power


def test_engine_envelope_is_clamped_just_below_zero_speed():
    # Ipopt relaxes v >= 0 by ~1e-9: the launch force must not drop to 0 there
    ca = pytest.importorskip("casadi")
    veh = _paper()
    x = ca.SX.sym("v")
    f = ca.Function("f", [x], [ph.engine_force_max(x, 3.145, veh, ph.CA)])
    at0 = float(f(0.0))
    assert at0 > 0.0
    assert float(f(-1e-9)) == pytest.approx(at0, rel=1e-12)
    assert ph.engine_force_max(np.array([-1e-9]), 3.145, veh)[0] == pytest.approx(at0, rel=1e-9)
@pytest.mark.parametrize("fd,mr", [(1.0, 2.0), (3.145, 2.0), (12.0, 2.0), (12.0, 1.1),
                                   (30.0, 15.0), (1.0, 1.0)])
def test_top_speed_is_where_drive_stops_beating_resistance(fd, mr):
    veh = _paper()
    vt = ph.top_speed(veh, fd, mr)
    cap = ph.speed_cap(fd, mr, veh)
    assert 0.0 < vt <= cap
    below = np.linspace(0.0, vt * (1 - 1e-6), 2001)
    assert np.all(ph.drive_force_max(below, fd, mr, veh) > ph.resistance(below, veh))
    if vt < cap * (1 - 1e-9):  # not capped: the net force changes sign at vt
        above = vt * (1 + 1e-6)
        assert ph.drive_force_max(np.array(above), fd, mr, veh) <= ph.resistance(above, veh)


def test_top_speed_limits_by_case():
    veh = _paper()
    r, gb = veh.tyre.radius, veh.gearbox
    # the paper's gearing: capped by the motor's mechanical 5,000 rpm
    assert ph.top_speed(veh, 3.145, 2.0) == pytest.approx(ph.speed_cap(3.145, 2.0, veh),
                                                          rel=1e-12)
    # mr = 1.1: the motor fades out first, the engine's rev limit in 6th binds (inside
    # the shift blend below it)
    u_max = veh.engine.rev_limit * r / (gb.primary * gb.ratios[-1])
    blend = 1.0 - gb.shift_blend / veh.engine.rev_limit
    assert blend * u_max / 12.0 <= ph.top_speed(veh, 12.0, 1.1) <= u_max / 12.0
    # the car cannot move when drive at standstill is below rolling resistance
    assert ph.top_speed(veh, 0.05, 0.5) == 0.0


def test_power_channels():
    veh = _paper()
    f, v = np.array([100.0, -100.0, 0.0]), np.array([10.0, 10.0, 10.0])
    eta = veh.driveline.efficiency * veh.motor.efficiency
    np.testing.assert_allclose(ph.motor_electrical_power(f, v, veh),
                               [1000.0 / eta, -1000.0 * eta, 0.0])
    np.testing.assert_allclose(ph.engine_fuel_power(np.array([100.0]), np.array([10.0]), veh),
                               1000.0 / (veh.driveline.efficiency * 0.35))
