"""The paper's integral servo (eqs. 1-8): model, LQI design, allocation, closed-loop laps."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hybridlap.servo import (
    ClosedLoop,
    ServoOptions,
    allocate,
    augment,
    axle_capacity,
    check_reference,
    controllability,
    design_point,
    reference_from_result,
    simulate,
)
from hybridlap.servo.lqi import DESIGN_STATES, GainSchedule, Weights, virtual_input_map

import hybridlap
from hybridlap import InputError, LapResult
from hybridlap import physics as ph
from hybridlap.chassis import SingleTrack

SPEEDS = (2.0, 5.0, 8.0, 9.4, 10.2, 10.6)  # m/s: low speed and paper_800m's range


@pytest.fixture(scope="module")
def veh() -> hybridlap.Vehicle:
    return hybridlap.load_vehicle("paper")


@pytest.fixture(scope="module")
def model(veh) -> SingleTrack:
    return SingleTrack(veh)


@pytest.fixture(scope="module")
def p800():
    return hybridlap.load_track("paper_800m")


@pytest.fixture(scope="module")
def qss_lap(veh, p800) -> LapResult:
    from hybridlap import qss

    return qss.solve(veh, p800)


@pytest.fixture(scope="module")
def ocp_lap(veh, p800) -> LapResult:
    from hybridlap import ocp

    lap = ocp.solve(veh, p800, free=())
    assert lap.success, lap.message
    return lap


# ----------------------------------------------------------------------------- model
@pytest.mark.parametrize("v", [3.0, 7.0, 10.0])
def test_linearization_matches_the_closed_form_bicycle(model, veh, v):
    """The numerical Jacobian on a straight equals the textbook linear bicycle model."""
    x0 = np.array([0.0, v, 0.0, 0.0, 0.0, 0.0])
    u0 = model.straight_input(v)
    a, b, c = model.linearize(x0, u0)
    m, iz, lf, lr = veh.mass, veh.chassis.yaw_inertia, veh.chassis.lf, veh.chassis.lr
    cf, cr = veh.chassis.cf, veh.chassis.cr
    # vy = n_dot - v xi; vy_dot = a11 vy + a12 r + b1 delta; r_dot = a21 vy + a22 r + b2 delta
    a11, a12 = -(cf + cr) / (m * v), (lr * cr - lf * cf) / (m * v) - v
    a21, a22 = (lr * cr - lf * cf) / (iz * v), -(lf**2 * cf + lr**2 * cr) / (iz * v)
    # n_ddot = vy_dot + v r (xi_dot = r on a straight)
    np.testing.assert_allclose(a[3, [3, 4, 5]], [a11, -v * a11, a12 + v], rtol=1e-5)
    np.testing.assert_allclose(a[5, [3, 4, 5]], [a21, -v * a21, a22], rtol=1e-5)
    np.testing.assert_allclose(b[[3, 5], 3], [cf / m, lf * cf / iz], rtol=1e-6)
    np.testing.assert_allclose(a[4, 5], 1.0, rtol=1e-9)
    np.testing.assert_allclose(a[0, 1], 1.0, rtol=1e-9)
    a_drag = veh.aero.air_density * veh.aero.cd_a * v / m
    np.testing.assert_allclose(a[1, 1], -a_drag, rtol=2e-3)
    # inputs: engine through the gear in use, motor through mr*fd, brake at the wheels
    env = model.envelopes(v)
    np.testing.assert_allclose(b[1, 0] * m * env["engine_torque_max"],
                               ph.engine_force_max(v, model.fd, veh), rtol=1e-3)
    eta, r_t = veh.driveline.efficiency, veh.tyre.radius
    np.testing.assert_allclose(b[1, 1] * m, model.mr * model.fd * eta / r_t, rtol=1e-6)
    np.testing.assert_allclose(b[1, 2] * m, -1.0, rtol=1e-6)
    # C picks (x_dot, y, psi) = (vx, n, xi)
    np.testing.assert_array_equal(c, np.eye(6)[[1, 2, 4]])


def test_plant_saturates_at_the_friction_ellipse(model):
    """Huge slip and drive demands are held on the friction ellipse of each axle."""
    x = np.array([0.0, 8.0, 0.0, 0.0, 0.0, 0.0])
    for u in ([30.0, 90.0, 0.0, 0.3], [0.0, 0.0, 5000.0, -0.3], [10.0, 0.0, 0.0, 0.02]):
        fo = model.forces(x, u)
        assert fo.ellipse_f <= 1 + 1e-12 and fo.ellipse_r <= 1 + 1e-12
    lin = model.forces(x, [0.0, 0.0, 0.0, 0.3], saturate=False)
    assert lin.ellipse_f > 1.5  # the unsaturated design model has no limit


# ----------------------------------------------------------------------------- LQI
@pytest.mark.parametrize("v", SPEEDS)
def test_augmented_system_controllable_at_design_points(model, v):
    """Eq. 8 on the design state is controllable; the literal form loses two ranks."""
    p = design_point(model, v)
    ctrb = controllability(*p.augmented())
    assert ctrb.n == 7 and ctrb.rank == 7
    assert ctrb.pbh_min > 1e-7  # well away from a lost rank
    assert ctrb.singular_values[-1] / ctrb.singular_values[0] > 1e-9
    # the literal eq. 8: x in the state and three integrators (x_dot, y, psi)
    lit = controllability(*augment(p.a, p.b, p.c))
    assert lit.n == 9 and lit.rank == 7 and lit.pbh_min < 1e-10
    # without x but still integrating psi: one rank short (two effective inputs)
    idx = list(DESIGN_STATES)
    three = controllability(*augment(p.a_d, p.b_d, p.c[:, idx]))
    assert three.rank == three.n - 1
    # rank(B) is 2: the three longitudinal inputs act along one direction
    assert np.linalg.matrix_rank(p.b, tol=1e-9 * np.abs(p.b).max()) == 2


def test_linearization_along_the_reference_is_controllable(veh, p800, qss_lap):
    """At corner and straight points of the lap, eq. 8 on the design state is controllable."""
    loop = ClosedLoop(veh, p800, reference_from_result(qss_lap, veh, p800))
    idx = list(DESIGN_STATES)
    for s in (50.0, 100.0, 250.0, 590.0):  # straight, R = 35 m, R = 8 m, R = 6 m
        x0, u0 = loop.operating_point(s)
        a, b, c = loop.model.linearize(x0, u0)
        bv = (b @ virtual_input_map(loop.model, x0[1]))[idx]
        ctrb = controllability(*augment(a[np.ix_(idx, idx)], bv, c[:2][:, idx]))
        assert ctrb.controllable, (s, ctrb.rank, ctrb.pbh_min)


@pytest.mark.parametrize("v", SPEEDS)
def test_closed_loop_poles_in_left_half_plane_and_riccati_solved(model, v):
    w = Weights()
    p = design_point(model, v, w)
    a_aug, b_aug = p.augmented()
    assert np.all(p.poles.real < 0)
    np.testing.assert_allclose(np.sort_complex(p.poles),
                               np.sort_complex(np.linalg.eigvals(a_aug - b_aug @ p.k)))
    # K = R^-1 B' P with P the CARE solution: check the Riccati residual from K
    from scipy.linalg import solve_continuous_are

    q, r = w.q(), w.r()
    pm = solve_continuous_are(a_aug, b_aug, q, r)
    res = a_aug.T @ pm + pm @ a_aug - pm @ b_aug @ np.linalg.solve(r, b_aug.T @ pm) + q
    assert np.abs(res).max() <= 1e-6 * np.abs(q).max()
    np.testing.assert_allclose(p.k, np.linalg.solve(r, b_aug.T @ pm), rtol=1e-6, atol=1e-9)


def test_gain_schedule_interpolates_between_design_speeds(model):
    gs = GainSchedule.design(model, [4.0, 8.0])
    np.testing.assert_allclose(gs.gain(4.0), gs.points[0].k)
    np.testing.assert_allclose(gs.gain(6.0), 0.5 * (gs.points[0].k + gs.points[1].k))
    np.testing.assert_allclose(gs.gain(20.0), gs.points[1].k)


# ----------------------------------------------------------------------------- allocation
def _wheel_force(model, v, u):
    fo = model.forces([0.0, v, 0.0, 0.0, 0.0, 0.0], u)
    return fo.fx_f + fo.fx_r


def test_drive_allocation_respects_envelopes_and_splits_proportionally(model):
    v = 5.0
    env = model.envelopes(v)
    a = allocate(model, v, 2000.0)
    assert a.limited == 0 and a.f_b == 0.0 and a.t_e > 0 and a.t_m > 0
    # the same fraction of each envelope
    assert a.t_e / env["engine_torque_max"] == pytest.approx(a.t_m / env["motor_torque_max"])
    assert _wheel_force(model, v, [a.t_e, a.t_m, a.f_b, 0.0]) == pytest.approx(2000.0)
    full = allocate(model, v, 1e6)
    assert full.limited == 1
    assert full.t_e == pytest.approx(env["engine_torque_max"])
    assert full.t_m == pytest.approx(env["motor_torque_max"])
    first = allocate(model, v, 2000.0, split="engine_first")
    assert first.t_m == 0.0 and first.t_e * env["engine_gain"] == pytest.approx(2000.0)
    # rear-wheel drive: traction limited by the rear axle's ellipse
    cap_r = axle_capacity(env["normal_load"] * model.wr, 0.0, model.mu_x, model.mu_y)
    assert allocate(model, v, 1e6, cap_rear=cap_r).f_x == pytest.approx(cap_r)
    # no drive at the motor's mechanical speed limit
    assert allocate(model, model.speed_cap, 500.0).f_x == 0.0


@pytest.mark.parametrize("regen", [True, False])
def test_braking_uses_regen_first_and_the_engine_never_brakes(veh, regen):
    # with load transfer (h 0.30 m, rear drive): the split follows the loads
    m = SingleTrack(veh.with_({"driveline.regen": regen, "chassis.cog_height": 0.30,
                               "driveline.driven_axle": "rear"}))
    v, demand = 5.0, 1500.0
    a = allocate(m, v, -demand)
    assert a.t_e == 0.0 and a.f_b >= 0.0
    regen_force = -a.t_m * m.k_motor_regen
    # the rear's share of the braking: the brake balance at the loads of this deceleration
    # (the paper car's ideal balance, with load transfer: less than the static lf / l)
    ax = (-demand - m.envelopes(v)["resistance"]) / m.m
    wr = 1.0 - m.brake_front_share(v, ax)
    assert wr < m.wr
    if regen:
        assert regen_force == pytest.approx(min(m.envelopes(v)["regen_force_max"],
                                                wr * demand))
        assert a.t_m < 0
    else:
        assert a.t_m == 0.0
    assert a.f_b == pytest.approx(demand - regen_force)
    fo = m.forces([0.0, v, 0.0, 0.0, 0.0, 0.0], [a.t_e, a.t_m, a.f_b, 0.0])
    assert fo.fx_f + fo.fx_r == pytest.approx(-demand)
    assert fo.fx_r / (fo.fx_f + fo.fx_r) == pytest.approx(wr)  # load-proportional
    for f in np.linspace(-6000.0, 0.0, 7):
        assert allocate(m, v, float(f)).t_e == 0.0


def test_axle_capacity_closed_form():
    assert axle_capacity(1000.0, 0.0, 1.4, 1.5) == pytest.approx(1400.0)
    assert axle_capacity(1000.0, 1500.0, 1.4, 1.5) == 0.0
    assert axle_capacity(1000.0, 900.0, 1.4, 1.5) == pytest.approx(1400.0 * 0.8)


# ----------------------------------------------------------------------------- straight
def _straight_reference(veh, track, v=8.0, n=0.3) -> LapResult:
    s = track.s
    ch = {"s": s, "v": np.full_like(s, v), "n": np.full_like(s, n), "xi": np.zeros_like(s),
          "kappa": np.zeros_like(s), "ax": np.zeros_like(s), "t": s / v}
    return LapResult("test", True, "ok", "constant speed", float(s[-1] / v), ch,
                     {"final_drive": veh.driveline.final_drive,
                      "motor_ratio": veh.driveline.motor_ratio}, track_name=track.name,
                     vehicle_name=veh.name)


@pytest.mark.parametrize("integral", [True, False])
def test_integral_action_removes_steady_state_error_on_a_straight(veh, integral, straight_track):
    """Unmodelled drag (-150 N) and a crosswind (250 N): the integrators null the error."""
    track = straight_track(length=400.0, ds=1.0, width=2.0)
    lap = _straight_reference(veh, track)
    res = simulate(veh, track, lap, integral=integral, force_offset=-150.0,
                   lateral_force_offset=250.0)
    assert res.success
    ch = res.channels
    late = ch["t"] > ch["t"][-1] - 5.0  # the last 5 s, after 45 s of running
    ev, en = np.abs(ch["e_v"][late]).max(), np.abs(ch["e_n"][late]).max()
    if integral:
        assert ev < 1e-3 and en < 1e-3
        # the path heading is held (n_dot -> 0); the body crabs into the wind, which
        # is why yaw cannot be a third integrated output (see servo.lqi)
        assert np.abs(ch["n_dot"][late]).max() < 1e-4
        assert np.abs(ch["e_psi"][late]).max() > 1e-3
    else:  # a plain LQR keeps a steady error under the same disturbance
        assert ev > 3e-3 or en > 3e-3


def test_straight_without_disturbance_is_an_equilibrium(veh, straight_track):
    track = straight_track(length=100.0, ds=1.0, width=2.0)
    res = simulate(veh, track, _straight_reference(veh, track, v=6.0, n=-0.2))
    assert res.success
    assert np.abs(res.channels["e_v"]).max() < 1e-6
    assert np.abs(res.channels["e_n"]).max() < 1e-6
    assert res.lap_time == pytest.approx(100.0 / 6.0, rel=1e-6)
    rk4 = simulate(veh, track, _straight_reference(veh, track, v=6.0, n=-0.2),
                   method="rk4", max_step=0.01)
    assert rk4.lap_time == pytest.approx(res.lap_time, rel=1e-6)


# ----------------------------------------------------------------------------- paper_800m
@pytest.mark.parametrize("kind", ["ocp", "qss"])
def test_closed_loop_lap_on_paper_800m(veh, p800, kind, request):
    lap = request.getfixturevalue(f"{kind}_lap")
    res = simulate(veh, p800, lap)
    assert res.success, res.message
    # within 2 % of the reference lap
    assert abs(res.lap_time / lap.lap_time - 1.0) <= 0.02
    ch = res.channels
    sm = np.mod(ch["s"], p800.length)
    wl = np.interp(sm, p800.s, p800.w_left)
    wr = np.interp(sm, p800.s, p800.w_right)
    assert np.all(ch["n"] <= wl) and np.all(ch["n"] >= -wr)  # inside the edges
    assert ch["ellipse"].max() <= 1.0 + 1e-6
    # actuators inside their limits
    assert ch["T_e"].min() >= 0.0 and ch["F_b"].min() >= 0.0
    assert np.abs(ch["delta_f"]).max() <= veh.chassis.max_steer + 1e-9
    m = SingleTrack(veh)
    env = [m.envelopes(v) for v in ch["vx"]]
    assert np.all(ch["T_e"] <= [e["engine_torque_max"] * (1 + 1e-9) + 1e-9 for e in env])
    assert np.all(ch["T_m"] <= [e["motor_torque_max"] * (1 + 1e-9) + 1e-9 for e in env])
    assert np.all(ch["T_m"] >= [-e["regen_torque_max"] * (1 + 1e-9) - 1e-9 for e in env])
    assert ch["vx"].max() <= m.speed_cap * (1 + 1e-6)


# ----------------------------------------------------------------------------- bad input
def _copy(lap: LapResult, **kw) -> LapResult:
    ch = {k: np.array(v, copy=True) for k, v in lap.channels.items()}
    fields = dict(solver=lap.solver, success=lap.success, status=lap.status,
                  message=lap.message, lap_time=lap.lap_time, channels=ch,
                  params=dict(lap.params), track_name=lap.track_name,
                  vehicle_name=lap.vehicle_name)
    fields.update(kw)
    return LapResult(**fields)


def test_bad_references_are_refused(veh, p800, qss_lap):
    check_reference(qss_lap, veh, p800)  # the good one passes

    def refused(lap, match, vehicle=veh, track=p800):
        with pytest.raises(InputError, match=match):
            reference_from_result(lap, vehicle, track)

    refused(_copy(qss_lap, success=False, status="stalled", message="the car stops"),
            "failed.*stalled")
    lap = _copy(qss_lap)
    del lap.channels["v"]
    refused(lap, "missing channel.*v")
    lap = _copy(qss_lap)
    del lap.channels["xi"], lap.channels["psi"]
    refused(lap, r"missing channel.*xi \(or psi\)")
    refused(_copy(qss_lap, vehicle_name="fs_combustion"), "vehicle 'fs_combustion'")
    refused(qss_lap, "final_drive 3.145.*has 12",
            vehicle=veh.with_({"driveline.final_drive": 12.0}))
    refused(qss_lap, "motor_ratio 2.*has 5", vehicle=veh.with_({"driveline.motor_ratio": 5}))
    lap = _copy(qss_lap)
    lap.channels["v"] = lap.channels["v"] * 1.1
    refused(lap, "exceeds the car's top speed")
    # the same lap is too fast through the corners for tyres of lower grip
    refused(qss_lap, "lateral acceleration .* exceeds the tyres' limit",
            vehicle=veh.with_({"tyre.mu_y": 1.2}))
    lap = _copy(qss_lap)
    lap.channels["n"] = lap.channels["n"] + 2.5
    refused(lap, "outside the track")
    lap = _copy(qss_lap)
    lap.channels["v"][10] = np.nan
    refused(lap, "'v' is not finite at point 11")
    refused(_copy(qss_lap, track_name="norisring"), "track 'norisring'")


def test_closed_loop_needs_a_controllable_design_speed(veh, p800, qss_lap):
    with pytest.raises(InputError, match="speed must be > 0"):
        design_point(SingleTrack(veh), 0.0)
    with pytest.raises(InputError, match="unknown split"):
        ClosedLoop(veh, p800, reference_from_result(qss_lap, veh, p800),
                   ServoOptions(split="fuel_first"))


def test_reference_from_psi_when_xi_is_absent(veh, p800, ocp_lap):
    """A lap with psi but no xi gives the same reference heading."""
    a = reference_from_result(ocp_lap, veh, p800)
    lap = _copy(ocp_lap)
    del lap.channels["xi"]
    b = reference_from_result(lap, veh, p800)
    err = np.angle(np.exp(1j * (a.xi - b.xi)))
    assert np.abs(err).max() < 0.02
    assert math.isclose(a.lap_time, b.lap_time)


# ----------------------------------------------------------------------------- study
def test_servo_does_not_import_ocp_casadi_or_matplotlib():
    import subprocess
    import sys

    code = ("import sys, servo, hybridlap.chassis\n"
            "bad = [m for m in ('ocp', 'casadi', 'matplotlib') if m in sys.modules]\n"
            "assert not bad, bad\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr


def test_study_writes_report_and_figures(tmp_path, capsys):
    from hybridlap.studies import servo as study

    out = tmp_path / "servo"
    assert study.main(["--reference", "qss", "--quick", "--quiet", "--out", str(out)]) == 0
    for name in ("tracking.png", "inputs.png", "friction.png", "path.png", "report.md",
                 "summary.json", "lap.csv"):
        assert (out / name).stat().st_size > 0
    import json

    summary = json.loads((out / "summary.json").read_text())
    assert summary["success"] and summary["reference"] == "qss"
    report = (out / "report.md").read_text()
    assert f"{summary['time_lost_s']:.3f}" in report
    assert "lateral offset" in report and "Largest errors" in report
    # issue 14: the reference is planned on the plant's model (for the QSS lap at full
    # friction), and the closed loop is reported against the plain point-mass lap too
    assert summary["reference_model"] == "plant" and summary["friction_margin"] == 1.0
    from hybridlap import qss
    pm = qss.solve(hybridlap.load_vehicle("paper"), hybridlap.load_track("paper_800m"))
    assert summary["point_mass_lap_time_s"] == pytest.approx(pm.lap_time, rel=1e-12)
    assert summary["reference_lap_time_s"] > pm.lap_time  # rear drive, steer drag
    assert summary["time_lost_vs_point_mass_s"] == pytest.approx(
        summary["lap_time_s"] - pm.lap_time, abs=1e-12)
    assert "closed loop against the point-mass lap" in report
    assert f"{summary['time_lost_vs_point_mass_pct']:.3f}" in report


@pytest.mark.parametrize("argv, match", [
    (["--reference", "magic"], "invalid choice"),
    (["--track", "no_such_circuit"], "no_such_circuit"),
    (["--vehicle", "no_such_car"], "no_such_car"),
])
def test_study_bad_arguments_exit_2(argv, match, capsys, tmp_path):
    from hybridlap.studies import servo as study

    assert study.main([*argv, "--out", str(tmp_path)]) == 2
    assert match in capsys.readouterr().err
