"""The QSS solver against exact answers: circles, straights (solve_ivp), closed laps."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hybridlap.qss import kernel, solver
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

import hybridlap
from hybridlap import InputError, LapResult, Track, qss
from hybridlap import physics as ph
from hybridlap.axles import without_load_transfer
from hybridlap.params import RPM, G


def _paper(**ov) -> hybridlap.Vehicle:
    """The paper's car as the paper's point mass (the closed forms here are its)."""
    return without_load_transfer(hybridlap.load_vehicle("paper", ov))


def _engine_only_paper(**ov) -> hybridlap.Vehicle:
    d = _paper(**ov).to_dict()
    d.pop("motor")
    return hybridlap.vehicle_from_dict(d, source="paper without motor")


def _flat_car(torque: float, cl_a: float = 0.0) -> hybridlap.Vehicle:
    """One gear, a flat torque table from 1,000 to 14,000 rpm, engine only.

    The rev-limit blend is made negligible (1e-6 rpm): a hard cut, so the force law is
    the textbook one, a constant force up to the rev limit.
    """
    return hybridlap.vehicle_from_dict({
        "name": "flat", "mass": 300.0,
        "aero": {"cd_a": 1.0, "cl_a": cl_a, "air_density": 1.2},
        "tyre": {"radius": 0.25, "mu_x": 1.4, "mu_y": 1.5, "rolling_resistance": 0.02},
        "engine": {"speed_rpm": [1000.0, 14000.0], "torque_nm": [torque, torque],
                   "idle_speed_rpm": 1000.0, "rev_limit_rpm": 14000.0},
        "gearbox": {"primary": 1.0, "ratios": [1.0], "shift_blend_rpm": 1e-6},
        "driveline": {"final_drive": 8.0, "efficiency": 0.9, "regen": False},
    }, source="flat-torque test car")


def _corners(ds: float = 0.5, laps: int = 1, shift: int = 0) -> Track:
    """A closed 540 m profile: straights and left/right corners of 8 to 40 m radius.

    ``laps > 1`` gives the profile repeated as one open track (standing start);
    ``shift`` rotates the start line by that many points.
    """
    segs = [(80.0, 0.0), (47.1, 1 / 15), (40.0, 0.0), (25.1, -1 / 8), (30.0, 0.0),
            (62.8, 1 / 40), (60.0, 0.0), (18.8, 1 / 12), (25.0, -1 / 25), (70.0, 0.0),
            (31.4, 1 / 10), (50.0, 0.0)]
    edges = np.cumsum([0.0] + [seg[0] for seg in segs])
    length = float(edges[-1])
    n = int(round(length / ds))
    s = np.arange(n) * (length / n)
    kappa = np.array([segs[int(np.searchsorted(edges, si, side="right")) - 1][1] for si in s])
    kappa = np.roll(kappa, -shift)
    if laps == 1:
        return Track.from_curvature(s, kappa, 3.0, 3.0, closed=True, name="corners",
                                    length=length)
    s_all = np.arange(laps * n + 1) * (length / n)
    return Track.from_curvature(s_all, np.append(np.tile(kappa, laps), kappa[0]), 3.0, 3.0,
                                closed=False, name=f"corners x{laps}")


# ------------------------------------------------------------------ circles
@pytest.mark.parametrize("radius", [9.125, 20.0, 45.0])
def test_circle_without_aero_is_sqrt_mu_g_r(circle_track, radius):
    veh = _paper(**{"aero.cd_a": 0.0, "aero.cl_a": 0.0, "tyre.rolling_resistance": 0.0,
                    "driveline.final_drive": 1.0, "driveline.motor_ratio": 1.2})
    v_exact = math.sqrt(veh.tyre.mu_y * G * radius)
    res = qss.solve(veh, circle_track(radius))
    assert res.success
    assert res.stats["vtop_mps"] > 1.05 * v_exact  # the top speed does not bind
    np.testing.assert_allclose(res.v, v_exact, rtol=1e-9)
    assert res.lap_time == pytest.approx(2 * math.pi * radius / v_exact, rel=1e-9)
    np.testing.assert_allclose(res["ellipse"], 1.0, rtol=1e-9)
    np.testing.assert_allclose(res["ay"], veh.tyre.mu_y * G, rtol=1e-9)


def _ellipse_residual(v: float, kappa: float, veh: hybridlap.Vehicle) -> float:
    """(R(v)/(mu_x Fz))^2 + (m v^2 kappa/(mu_y Fz))^2 - 1, from the parameters."""
    rho = veh.aero.air_density
    fz = veh.mass * G + 0.5 * rho * veh.aero.cl_a * v**2
    res = 0.5 * rho * veh.aero.cd_a * v**2 + veh.tyre.rolling_resistance * fz
    return ((res / (veh.tyre.mu_x * fz)) ** 2
            + (veh.mass * v**2 * kappa / (veh.tyre.mu_y * fz)) ** 2 - 1.0)


@pytest.mark.parametrize("cl_a", [0.0, 1.5])
@pytest.mark.parametrize("radius", [9.125, 20.0])
def test_circle_with_drag_rolling_downforce(circle_track, radius, cl_a):
    veh = _paper(**{"aero.cl_a": cl_a, "driveline.final_drive": 1.5})
    v_exact = brentq(_ellipse_residual, 0.1, 200.0, args=(1.0 / radius, veh), xtol=1e-13,
                     rtol=1e-15)
    res = qss.solve(veh, circle_track(radius))
    assert res.success
    assert res.stats["vtop_mps"] > 1.05 * v_exact
    np.testing.assert_allclose(res.v, v_exact, rtol=1e-9)
    assert res.lap_time == pytest.approx(2 * math.pi * radius / v_exact, rel=1e-9)
    # drive balances drag + rolling, inside the powertrain's envelope
    np.testing.assert_allclose(res["engine_force"] + res["motor_force"],
                               ph.resistance(v_exact, veh), rtol=1e-6)
    assert v_exact < math.sqrt(veh.tyre.mu_y * G * radius * (1 + 0.5 * 1.1 * cl_a * v_exact**2
                                                              / (veh.mass * G)))


def test_circle_above_top_speed_runs_at_top_speed(circle_track):
    veh = _paper()  # final drive 3.145: top speed 10.7 m/s, below the R = 30 m corner speed
    vtop = ph.top_speed(veh)
    res = qss.solve(veh, circle_track(30.0))
    assert float(ph.cornering_speed(np.array([1 / 30.0]), veh)[0]) > 1.2 * vtop
    np.testing.assert_allclose(res.v, vtop, rtol=1e-6)
    assert res.lap_time == pytest.approx(2 * math.pi * 30.0 / vtop, rel=1e-6)


# ------------------------------------------------------------------ straights vs solve_ivp
def _reference_time(veh: hybridlap.Vehicle, dist: float, f_drive, v_cap: float,
                    kappa: float = 0.0) -> float:
    """Time (s) to cover ``dist`` (m) from rest by solve_ivp on the same force law.

    dv/dt = (min(F_drive(v), F_x,tyre(v)) - drag(v) - rolling(v)) / m with the tyre's
    longitudinal force left inside the friction ellipse on curvature ``kappa`` (1/m),
    F_x,tyre = mu_x Fz sqrt(1 - (m v^2 kappa / (mu_y Fz))^2), which is mu_x Fz on a
    straight. Past ``v_cap`` (the top speed: a hard rev or speed limit, or the cornering
    speed, approached asymptotically) the car holds its speed.
    """
    m, mux, muy, rho = veh.mass, veh.tyre.mu_x, veh.tyre.mu_y, veh.aero.air_density

    def rhs(_t, y):
        v = y[1]
        fz = m * G + 0.5 * rho * veh.aero.cl_a * v * v
        res = 0.5 * rho * veh.aero.cd_a * v * v + veh.tyre.rolling_resistance * fz
        tx = mux * fz * math.sqrt(max(1.0 - (m * v * v * kappa / (muy * fz)) ** 2, 0.0))
        return [v, (min(f_drive(v), tx) - res) / m]

    def reach(_t, y):
        return y[0] - dist

    def cap(_t, y):
        return y[1] - v_cap

    reach.terminal = cap.terminal = True
    cap.direction = 1
    sol = solve_ivp(rhs, (0.0, 1e4), [0.0, 0.0], method="DOP853", rtol=1e-11, atol=1e-11,
                    events=[reach, cap])
    assert sol.status == 1
    if sol.t_events[0].size:
        return float(sol.t_events[0][0])
    t_cap, x_cap = float(sol.t_events[1][0]), float(sol.y_events[1][0][0])
    return t_cap + (dist - x_cap) / v_cap


# Heun's method is second order in v^2, but the time integral of 1/v ~ s^(-1/2) from a
# standing start converges as ds^1.5 (measured 1.6e-5 to 8.3e-5 at 0.5 m on these four
# cases, falling by 2.7-2.9x per halving); the tolerance at 0.5 m is 1e-4.
STRAIGHT_TOL_05 = 1e-4


@pytest.mark.parametrize("dist", [75.0, 300.0])
@pytest.mark.parametrize("torque,cl_a", [(40.0, 0.0), (150.0, 3.0)],
                         ids=["drive-limited", "traction-limited-downforce"])
def test_straight_single_gear_matches_solve_ivp(straight_track, dist, torque, cl_a):
    veh = _flat_car(torque, cl_a)
    e, r = veh.engine, veh.tyre.radius
    ratio = veh.gearbox.primary * veh.gearbox.ratios[0] * veh.driveline.final_drive
    f_flat = torque * ratio * veh.driveline.efficiency / r  # N, the flat torque at the wheels
    v_rev = e.rev_limit * r / ratio
    # the top speed: drag-limited, or the rev limit when drive outruns drag
    v_drag = brentq(lambda v: f_flat - 0.5 * 1.2 * 1.0 * v * v
                    - 0.02 * (veh.mass * G + 0.6 * cl_a * v * v), 0.0, 200.0)
    v_cap = min(v_drag, v_rev)
    # (the engine table's last step, 0.005 m/s of v * fd, smears the hard cut)
    assert ph.top_speed(veh) == pytest.approx(v_cap, rel=1e-4)
    if cl_a > 0:  # the case starts traction-limited: the min() switches on the way
        assert f_flat > veh.tyre.mu_x * veh.mass * G
    t_ref = _reference_time(veh, dist, lambda v: f_flat if v <= v_rev else 0.0,
                            ph.top_speed(veh))
    err = {}
    for ds in (1.0, 0.5, 0.25):
        res = qss.solve(veh, straight_track(dist, ds), start="standing")
        assert res.success
        err[ds] = abs(res.lap_time - t_ref) / t_ref
    assert err[0.5] < STRAIGHT_TOL_05
    assert err[0.25] < err[1.0] / 2  # converges as ds shrinks


# The hybrid adds steep force changes over a few steps (gear shifts blended over 250 rpm,
# the motor's fade) and a hard speed cap, each an O(ds) local error: measured 2.5e-5 to
# 3.1e-4 at 0.5 m; tolerance 1e-3.
@pytest.mark.parametrize("fd,mr,dist", [(3.145, 2.0, 75.0), (1.5, 2.0, 75.0),
                                        (1.5, 2.0, 300.0), (8.0, 2.0, 75.0)])
def test_straight_paper_hybrid_matches_solve_ivp(straight_track, fd, mr, dist):
    veh = _paper(**{"driveline.final_drive": fd, "driveline.motor_ratio": mr})
    t_ref = _reference_time(veh, dist,
                            lambda v: float(ph.drive_force_max(np.array(v), fd, mr, veh)),
                            ph.top_speed(veh, fd, mr))
    err = {}
    for ds in (1.0, 0.5, 0.25):
        res = qss.solve(veh, straight_track(dist, ds), start="standing")
        err[ds] = abs(res.lap_time - t_ref) / t_ref
    assert err[0.5] < 1e-3
    assert err[0.25] < err[1.0]


@pytest.mark.parametrize("car,fd,radius", [("paper", 3.145, 12.0), ("paper", 1.5, 10.0),
                                           ("paper", 1.5, 30.0), ("flat", 8.0, 30.0)])
def test_accelerating_on_a_circle_matches_solve_ivp(car, fd, radius):
    """From rest on a circular arc: the drive is limited by what the ellipse leaves.

    The flat-torque car (150 N*m) is traction-limited all the way to the cornering
    speed, so its time depends on the ellipse at every point.
    """
    veh = _paper(**{"driveline.final_drive": fd}) if car == "paper" else _flat_car(150.0)
    mr, length = veh.driveline.motor_ratio, 120.0
    v_corner = float(ph.cornering_speed(np.array([1.0 / radius]), veh)[0])
    v_cap = min(v_corner, ph.top_speed(veh, fd, mr))
    t_ref = _reference_time(veh, length,
                            lambda v: float(ph.drive_force_max(np.array(v), fd, mr, veh)),
                            v_cap, kappa=1.0 / radius)
    err = {}
    for ds in (1.0, 0.5, 0.25):
        n = int(round(length / ds)) + 1
        arc = Track.from_curvature(np.linspace(0.0, length, n), np.full(n, 1.0 / radius),
                                   closed=False, name="arc")
        res = qss.solve(veh, arc, start="standing")
        assert res.v.max() <= v_cap * (1 + 1e-9)
        err[ds] = abs(res.lap_time - t_ref) / t_ref
    assert err[0.5] < 1e-3
    assert err[0.25] < err[1.0]


@pytest.mark.parametrize("cl_a", [0.0, 2.0])
def test_braking_curve_matches_closed_form(cl_a):
    """Full braking on a straight into a given end speed: v^2 is linear in its ODE.

    d(v^2)/ds = -(A + B v^2) with A = 2 g (mu_x + c_rr) and
    B = 2 ((mu_x + c_rr) a_lift + d_drag) / m, so v^2(x) = (v_e^2 + A/B) e^(B (L - x)) - A/B.
    """
    veh = _paper(**{"aero.cl_a": cl_a, "driveline.final_drive": 1.0})
    mux, crr, m = veh.tyre.mu_x, veh.tyre.rolling_resistance, veh.mass
    a_lift, d_drag = 0.5 * 1.1 * cl_a, 0.5 * 1.1 * veh.aero.cd_a
    aa, bb = 2 * G * (mux + crr), 2 * ((mux + crr) * a_lift + d_drag) / m
    length, v_end = 60.0, 3.0
    tb = solver._tables(veh)
    pt = solver._pt(veh, 1.0, 2.0, tb)
    for ds in (0.5, 0.1):
        n = int(round(length / ds)) + 1
        x = np.linspace(0.0, length, n)
        v2 = (v_end**2 + aa / bb) * np.exp(bb * (length - x)) - aa / bb
        vb = kernel.backward(np.diff(x), np.zeros(n), np.full(n, 1e6), v_end, tb.consts)
        np.testing.assert_allclose(vb, np.sqrt(v2), rtol=2e-6 * (ds / 0.1) ** 2)
        # the lap from the top speed: braking takes over where it meets the forward pass
        vtop = qss.qss_top_speed(veh, 1.0, 2.0)
        v, _ = kernel.lap(np.diff(x), np.zeros(n), np.full(n, 1e6), vtop, v_end, tb.gtab,
                          tb.htab, pt, tb.consts, vtop)
        brake = np.sqrt(v2) < vtop
        np.testing.assert_allclose(v[brake], vb[brake], rtol=1e-12)
        assert np.all(v[~brake] == vtop)


# ------------------------------------------------------------------ closed laps
def test_flying_lap_end_speed_equals_start_speed():
    veh = _paper(**{"driveline.final_drive": 2.0})
    fly = qss.solve(veh, _corners())
    assert fly.success and fly.stats["start"] == "flying"
    n = len(fly.v)
    # the same profile three times as one open track, from standstill: the middle lap
    # starts and ends at the same speed, which is the flying lap's speed at s = 0
    three = qss.solve(veh, _corners(laps=3), start="standing")
    v3, t3 = three.v, three["t"]
    assert v3[2 * n] == pytest.approx(v3[n], rel=1e-9)
    assert v3[n] == pytest.approx(fly.v[0], rel=1e-9)
    np.testing.assert_allclose(v3[n:2 * n], fly.v, rtol=1e-9)
    assert t3[2 * n] - t3[n] == pytest.approx(fly.lap_time, rel=1e-9)
    assert three.v[0] == 0.0 and v3.max() > 1.5 * v3.min()  # it is not a trivial lap
    # the standing first lap is slower than the flying lap
    assert t3[n] > fly.lap_time


def test_flying_lap_independent_of_start_line():
    veh = _paper(**{"driveline.final_drive": 2.0})
    t0 = qss.solve(veh, _corners()).lap_time
    for shift in (1, 137, 400, 600):  # 400: accelerating out of the R = 8 m corner
        assert qss.solve(veh, _corners(shift=shift)).lap_time == pytest.approx(t0, rel=1e-9)


def test_standing_and_paper_starts_on_a_closed_track():
    veh = _paper()
    track = _corners()
    fly = qss.solve(veh, track)
    stand = qss.solve(veh, track, start="standing")
    paper = qss.solve(veh, track, start="paper")
    assert stand.v[0] == 0.0
    # the paper's start: 1st gear at 3,500 rpm
    assert paper["gear"][0] == 1
    assert paper["engine_speed"][0] == pytest.approx(3500 * RPM, rel=1e-9)
    assert fly.lap_time < paper.lap_time < stand.lap_time
    given = qss.solve(veh, track, start="standing", v0=float(paper.v[0]))
    assert given.lap_time == pytest.approx(paper.lap_time, rel=1e-12)


# ------------------------------------------------------------------ the rev-limit trap
def _long_straight(length: float = 400.0, ds: float = 0.5) -> Track:
    n = int(round(length / ds)) + 1
    return Track.from_curvature(np.linspace(0.0, length, n), np.zeros(n), closed=False,
                                name="long straight")


@pytest.mark.parametrize("fd", [6.0, 12.0, 20.0, 30.0])
@pytest.mark.parametrize("car", ["engine-only", "hybrid-mr1.1"])
def test_no_speed_above_top_speed_rev_limit(fd, car):
    """The engine hits its rev limit in 6th (the motor has faded out by then)."""
    veh = _engine_only_paper() if car == "engine-only" else _paper(
        **{"driveline.motor_ratio": 1.1})
    mr = veh.driveline.motor_ratio
    veh = veh.with_({"driveline.final_drive": fd})
    gb, r = veh.gearbox, veh.tyre.radius
    v_rev = veh.engine.rev_limit * r / (gb.primary * gb.ratios[-1] * fd)
    vtop = ph.top_speed(veh, fd, mr)
    # the rev limit is what binds (inside the shift blend below it)
    assert v_rev * (1 - gb.shift_blend / veh.engine.rev_limit) <= vtop <= v_rev
    for ds in (0.5, 2.0):
        track = _long_straight(ds=ds)
        res = qss.solve(veh, track, start="standing")
        assert res.v.max() <= vtop * (1 + 1e-6)
        assert res.v.max() >= vtop * (1 - 1e-3)  # and the straight is long enough to reach it
        assert np.all(res["engine_speed"] <= veh.engine.rev_limit * (1 + 1e-6))
        # the forward (full-throttle) pass on its own never steps past the limit either
        args = _lap_args(veh, track, fd, mr, "standing")
        ds_, kappa, vc, vs, _, gtab, htab, pt, c, vt = args
        vf = kernel.forward(ds_, kappa, np.minimum(vc, vt), vs, gtab, htab, pt, c)
        assert vf.max() <= vtop * (1 + 1e-6)


@pytest.mark.parametrize("fd,mr", [(3.145, 2.0), (12.0, 2.0), (6.0, 5.0), (2.0, 15.0)])
def test_no_speed_above_top_speed_motor_limit(fd, mr):
    """The motor's mechanical 5,000 rpm binds (no clutch on the motor path)."""
    veh = _paper(**{"driveline.final_drive": fd, "driveline.motor_ratio": mr})
    cap = ph.speed_cap(fd, mr, veh)
    assert ph.top_speed(veh, fd, mr) == pytest.approx(cap, rel=1e-12)
    for track in (_long_straight(), _corners(ds=0.5)):
        res = qss.solve(veh, track, start="standing")
        assert res.v.max() <= cap * (1 + 1e-9)
        assert np.all(res["motor_speed"] <= veh.motor.max_speed * (1 + 1e-9))
    assert qss.solve(veh, _long_straight(), start="standing").v.max() >= cap * (1 - 1e-9)


def test_flying_lap_never_exceeds_top_speed_over_gearings():
    veh = _paper()
    track = _corners(ds=1.0)
    for fd in (1.0, 3.145, 8.0, 12.0, 30.0):
        for mr in (1.1, 2.0, 5.0, 15.0):
            res = qss.solve(veh.with_({"driveline.final_drive": fd,
                                       "driveline.motor_ratio": mr}), track)
            assert res.v.max() <= ph.top_speed(veh, fd, mr) * (1 + 1e-6)


# ------------------------------------------------------------------ shift rules on a lap
@pytest.mark.parametrize("shift", ["rpm", "best"])
def test_gears_on_a_standing_straight(straight_track, shift):
    veh = _paper(**{"gearbox.shift": shift, "driveline.final_drive": 1.5,
                    "driveline.motor_ratio": 1.1})
    res = qss.solve(veh, straight_track(400.0, 0.5), start="standing")
    gear, w = res["gear"], res["engine_speed"]
    assert np.all(np.diff(gear) >= 0)  # accelerating: only up-shifts
    assert gear[0] == 1 and gear.max() >= 4
    assert np.all(w <= veh.engine.rev_limit * (1 + 1e-9))
    if shift == "rpm":
        # each up-shift happens as the lower gear reaches 10,000 rpm (within the blend
        # band below it): between the two points that bracket the change
        gb = veh.gearbox
        up = np.nonzero(np.diff(gear))[0]
        ratio = gb.primary * 1.5 * np.asarray(gb.ratios)[gear[up] - 1] / veh.tyre.radius
        assert len(up) >= 3
        assert np.all(res.v[up] * ratio <= 10000 * RPM * (1 + 1e-9))
        assert np.all(res.v[up + 1] * ratio >= 10000 * RPM - gb.shift_blend)


# ------------------------------------------------------------------ sweep and failures
@pytest.mark.parametrize("start", ["flying", "standing", "paper"])
def test_sweep_equals_solve(oval_track, start):
    veh = _paper()
    track = oval_track(ds=1.0)
    fds, mrs = np.array([0.05, 3.145, 12.0]), np.array([0.5, 2.0, 5.0])
    done = []
    grid = qss.sweep(veh, track, fds, mrs, start=start, progress=done.append)
    assert grid.shape == (3, 3) and sum(done) == 9
    for i, fd in enumerate(fds):
        for j, mr in enumerate(mrs):
            res = qss.solve(veh.with_({"driveline.final_drive": fd,
                                       "driveline.motor_ratio": mr}), track, start=start)
            if res.success:
                assert grid[i, j] == pytest.approx(res.lap_time, rel=1e-12)
            else:
                assert math.isnan(grid[i, j])
    # fd 0.05 with mr 0.5: drive at standstill is below rolling resistance
    assert math.isnan(grid[0, 0])
    assert np.isfinite(grid[1:, :]).all()


def test_sweep_open_lap_from_a_given_speed(straight_track):
    veh = _paper()
    track = straight_track(75.0, 0.5)
    grid = qss.sweep(veh, track, [2.0, 4.0], [2.0], start="standing", v0=3.0)
    for i, fd in enumerate((2.0, 4.0)):
        ref = qss.solve(veh.with_({"driveline.final_drive": fd}), track, v0=3.0,
                        start="standing")
        assert grid[i, 0] == pytest.approx(ref.lap_time, rel=1e-12)


def test_sweep_and_solve_reject_bad_input(oval_track, straight_track):
    veh = _paper()
    with pytest.raises(InputError, match="final_drive"):
        qss.sweep(veh, oval_track(), [0.0, 3.0], [2.0])
    with pytest.raises(InputError, match="motor_ratio"):
        qss.sweep(veh, oval_track(), [3.0], [np.nan])
    with pytest.raises(InputError, match="start mode"):
        qss.solve(veh, oval_track(), start="rolling")
    with pytest.raises(InputError, match="closed track"):
        qss.solve(veh, straight_track(), start="flying")
    with pytest.raises(InputError, match="v0"):
        qss.solve(veh, straight_track(), start="standing", v0=-1.0)
    # a start speed above the top speed (km/h taken for m/s?) is said, not silently cut
    fast = qss.solve(veh, straight_track(), start="standing", v0=1e3)
    assert fast.success and fast.stats["v0_capped"] and "start speed 1000 m/s" in fast.message
    assert "v0_capped" not in qss.solve(veh, straight_track(), start="standing",
                                         v0=1.0).stats
    with pytest.raises(InputError, match="spacing"):
        qss.solve(veh, straight_track(75.0), ds=100.0)


def test_cannot_move_gives_a_failed_result_without_lap_time(oval_track):
    veh = _paper(**{"driveline.final_drive": 0.05, "driveline.motor_ratio": 0.5})
    res = qss.solve(veh, oval_track())
    assert not res.success and res.status == "cannot_move"
    assert math.isnan(res.lap_time)
    summary = res.summary()
    assert summary["lap_time_s"] is None and summary["success"] is False
    assert summary["final_drive"] == 0.05


def test_lap_result_failure_never_carries_a_lap_time():
    bad = LapResult("qss", False, "stalled", "stops", 42.0)
    assert math.isnan(bad.lap_time)
    for t in (math.inf, math.nan, -1.0, 0.0):
        res = LapResult("qss", True, "ok", "", t)
        assert not res.success and math.isnan(res.lap_time)
        assert res.status == "invalid_lap_time"


def test_lap_result_to_frame(oval_track):
    res = qss.solve(_paper(), oval_track())
    df = res.to_frame()
    assert len(df) == len(res.s) == oval_track().n
    for col in ("s", "t", "v", "ax", "ay", "gear", "engine_speed", "motor_speed",
                "engine_force", "motor_force", "brake_force", "engine_share", "motor_share",
                "ellipse", "battery_power", "fuel_power"):
        assert col in df.columns
    np.testing.assert_array_equal(df["v"].to_numpy(), res.v)
    assert df.attrs["units"]["v"] == "m/s" and df.attrs["lap_time"] == res.lap_time
    # time runs from 0 at s = 0 and stays below the lap time
    assert df["t"].iloc[0] == 0.0 and np.all(np.diff(df["t"]) > 0)
    assert df["t"].iloc[-1] < res.lap_time
    summary = res.summary()
    assert summary["n_points"] == len(df) and summary["lap_time_s"] == res.lap_time
    assert summary["top_speed_mps"] == pytest.approx(df["v"].max())


def test_channels_are_consistent():
    veh = _paper(**{"driveline.final_drive": 2.0})
    res = qss.solve(veh, _corners())
    share = res["engine_share"] + res["motor_share"]
    drive = (res["engine_force"] + np.maximum(res["motor_force"], 0)) > 0
    np.testing.assert_allclose(share[drive], 1.0, rtol=1e-12)
    assert np.all(res["brake_force"] >= 0)
    regen = res["motor_force"] < 0
    assert regen.any()  # the car brakes for the corners, and the motor regenerates
    assert np.all(res["battery_power"][regen] < 0)
    assert np.all(res["engine_force"] <= ph.engine_force_max(res.v, 2.0, veh) + 1e-9)
    assert np.all(-res["motor_force"] <= ph.regen_force_max(res.v, 2.0, 2.0, veh) + 1e-9)


# ------------------------------------------------------------------ GGV
def test_ggv_envelope():
    veh = _paper()
    fd, mr = veh.driveline.final_drive, veh.driveline.motor_ratio
    speeds = np.array([0.5, 1.0, 2.0, 6.0, 10.0])
    g = qss.ggv(veh, speeds, n_ay=41)
    assert g["ax_drive"].shape == (5, 41) and g["ay"].shape == (5, 41)
    mid = 20
    assert np.all(g["ay"][:, mid] == 0.0)
    res = ph.resistance(speeds, veh)
    fz = ph.normal_load(speeds, veh)
    drive = ph.drive_force_max(speeds, fd, mr, veh)
    # at low speed the paper car at fd 3.145 is traction-limited: mu_x g less resistance
    assert np.all(drive[:2] > veh.tyre.mu_x * fz[:2])
    np.testing.assert_allclose(g["ax_drive"][:2, mid],
                               veh.tyre.mu_x * G - res[:2] / veh.mass, rtol=1e-12)
    np.testing.assert_allclose(g["ax_drive"][:, mid],
                               (np.minimum(drive, veh.tyre.mu_x * fz) - res) / veh.mass)
    np.testing.assert_allclose(g["ax_brake"][:, mid], -(veh.tyre.mu_x * fz + res) / veh.mass)
    # symmetric in ay, full lateral leaves only the resistance
    np.testing.assert_allclose(g["ax_drive"], g["ax_drive"][:, ::-1], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(g["ax_brake"], g["ax_brake"][:, ::-1], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(g["ay"], -g["ay"][:, ::-1], atol=1e-12)
    np.testing.assert_allclose(g["ay"][:, -1], veh.tyre.mu_y * G)
    np.testing.assert_allclose(g["ax_drive"][:, -1], -res / veh.mass)
    assert np.all(g["ax_brake"] <= g["ax_drive"])
    # the kernel's full-throttle acceleration at the same (v, ay) is the envelope
    tb = solver._tables(veh)
    pt = solver._pt(veh, fd, mr, tb)
    for i, v in enumerate(speeds):
        for k in (0, 7, 20, 33):
            kap = g["ay"][i, k] / v**2
            assert kernel._accel(v, kap, tb.gtab, tb.htab, pt, tb.consts) == pytest.approx(
                g["ax_drive"][i, k], rel=1e-6, abs=1e-9)
            assert kernel._decel(v, kap, tb.consts) == pytest.approx(-g["ax_brake"][i, k],
                                                                     rel=1e-9)
    g_default = qss.ggv(veh)
    assert g_default["v"][-1] == pytest.approx(qss.qss_top_speed(veh, fd, mr))


@pytest.mark.parametrize("over", [{"chassis.steer_drag": True},
                                  {"chassis.steer_drag": True, "chassis.cog_height": 0.3,
                                   "driveline.driven_axle": "rear"}])
def test_ggv_is_the_kernels_envelope_with_steer_drag(over):
    """With the steer drag the envelope is still the passes' own acceleration limits."""
    veh = _paper().with_(over)
    fd, mr = veh.driveline.final_drive, veh.driveline.motor_ratio
    speeds = np.array([2.0, 6.0, 10.0, 14.0])
    g = qss.ggv(veh, speeds, n_ay=21)
    plain = qss.ggv(veh.with_({"chassis.steer_drag": False}), speeds, n_ay=21)
    tb = solver._tables(veh)
    pt = solver._pt(veh, fd, mr, tb)
    for i, v in enumerate(speeds):
        for k in (0, 4, 10, 16, 20):
            kap = g["ay"][i, k] / v**2
            assert kernel._accel(v, kap, tb.gtab, tb.htab, pt, tb.consts) == pytest.approx(
                g["ax_drive"][i, k], rel=1e-6, abs=1e-9)
            assert kernel._decel(v, kap, tb.consts) == pytest.approx(-g["ax_brake"][i, k],
                                                                     rel=1e-6, abs=1e-9)
    # the drag costs drive where there is lateral force, and nothing without it
    assert np.all(g["ax_drive"][:, 10] == plain["ax_drive"][:, 10])
    side = [0, 4, 16, 20]
    assert np.all(g["ax_drive"][:, side] <= plain["ax_drive"][:, side])
    assert np.any(g["ax_drive"][:, side] < plain["ax_drive"][:, side])


# ------------------------------------------------------------------ the kernel
@pytest.mark.parametrize("name,ov", [("paper", {}), ("fs_combustion", {}),
                                     ("paper", {"motor.table_speed_rpm": [0.0, 2000.0, 4000.0],
                                                "motor.table_torque_nm": [90.0, 60.0, 40.0]})])
def test_kernel_tables_equal_the_physics(name, ov):
    veh = hybridlap.load_vehicle(name, ov)
    tb = solver._tables(veh)
    for fd, mr in ((3.0, 2.0), (11.0, 4.0)):
        pt = solver._pt(veh, fd, mr, tb)
        vmax = 1.05 * ph.top_speed(veh, fd, mr)
        v = np.linspace(0.0, vmax, 997)
        k = np.array([kernel.drive_force(x, tb.gtab, tb.htab, pt) for x in v])
        ref = ph.drive_force_max(v, fd, mr, veh)
        # the kernel reads fine tables of the engine spline (every 0.005 m/s) and of the
        # motor envelope (8001 points): linear-interpolation error only
        np.testing.assert_allclose(k, ref, rtol=1e-4, atol=0.05)
        assert qss.qss_top_speed(veh, fd, mr) == pytest.approx(ph.top_speed(veh, fd, mr),
                                                               rel=1e-5)


def _lap_args(veh: hybridlap.Vehicle, track: Track, fd: float, mr: float, start: str):
    tb = solver._tables(veh)
    pt = solver._pt(veh, fd, mr, tb)
    vtop = qss.qss_top_speed(veh, fd, mr)
    path = solver._path(veh, track, start)
    vs, ve = solver._start_speed(start, veh, fd, path, None, vtop)
    return (path.ds, path.kappa, path.vcorner, vs, ve, tb.gtab, tb.htab, pt, tb.consts, vtop)


@pytest.mark.parametrize("fd,mr,start", [(3.145, 2.0, "flying"), (12.0, 5.0, "standing"),
                                         (1.5, 1.1, "paper")])
def test_kernel_equals_plain_python(fd, mr, start):
    veh = _paper()
    track = _corners(ds=1.0)
    args = _lap_args(veh, track, fd, mr, start)
    plain = kernel.plain_python()
    v, t = kernel.lap(*args)
    v_py, t_py = plain.lap(*args)
    np.testing.assert_allclose(v, v_py, rtol=1e-12, atol=0)
    assert t == pytest.approx(t_py, rel=1e-12)
    v_pf, t_pf = kernel.lap.py_func(*args)  # py_func alone: compiled helpers inside
    np.testing.assert_allclose(v_pf, v, rtol=1e-12)
    # the fused lap on the general loops is exactly min(forward, backward); the default
    # (the point mass's closed form) to rounding
    ds, kappa, vc, vs, ve, gtab, htab, pt, c, vtop = args
    vlim = np.minimum(vc, vtop)
    vf = kernel.forward(ds, kappa, vlim, vs, gtab, htab, pt, c)
    vb = kernel.backward(ds, kappa, vlim, ve, c)
    v_g, t_g = kernel.lap(*args, True)
    np.testing.assert_array_equal(v_g, np.minimum(vf, vb))
    np.testing.assert_allclose(v, v_g, rtol=1e-12, atol=0)
    assert t == pytest.approx(t_g, rel=1e-12)
    np.testing.assert_allclose(vf, plain.forward(ds, kappa, vlim, vs, gtab, htab, pt, c),
                               rtol=1e-12)
    cap = ph.speed_cap(fd, mr, veh)
    assert plain.top_speed(gtab, htab, pt, c, cap, 0.02) == pytest.approx(vtop, rel=1e-12)


def test_kernel_grid_equals_plain_python():
    veh = _paper()
    track = _corners(ds=2.0)
    path = solver._path(veh, track, "flying")
    tb = solver._tables(veh)
    pt = solver._pt(veh, 1.0, 1.0, tb)
    args = (path.ds, path.kappa, path.vcorner, np.array([2.0, 9.0]), np.array([1.5, 6.0]),
            tb.gtab, tb.htab, pt, tb.consts, veh.motor.max_speed * veh.tyre.radius, 150.0,
            0.02, 0, 0.0, 0.0)
    np.testing.assert_allclose(kernel.lap_grid(*args), kernel.plain_python().lap_grid(*args),
                               rtol=1e-12)


def test_sweep_equals_solve_with_the_rev_cap(oval_track):
    """rev_cut = "cap": the grid kernel caps at the lower of the motor's and the engine's."""
    veh = hybridlap.load_vehicle("paper", {"gearbox.rev_cut": "cap"})
    track = oval_track(straight=150.0, ds=1.0)
    fds, mrs = np.array([1.5, 2.0, 3.145]), np.array([0.8, 1.0, 2.0])
    grid = qss.sweep(veh, track, fds, mrs)
    binds = set()
    for i, fd in enumerate(fds):
        for j, mr in enumerate(mrs):
            res = qss.solve(veh.with_({"driveline.final_drive": fd,
                                       "driveline.motor_ratio": mr}), track)
            assert grid[i, j] == pytest.approx(res.lap_time, rel=1e-12)
            binds.add(ph.rev_speed_cap(fd, veh) < ph.motor_speed_cap(fd, mr, veh))
    assert binds == {True, False}  # both caps bind somewhere on the grid
