"""The front axle's steer drag (``chassis.steer_drag``, issue 14's servo fidelity).

- off (the default): every formula is today's exactly, and the point mass stays one;
- the new formulas are the same in numba, plain Python, numpy and CasADi;
- a bad value is one InputError naming the file, line and key;
- a circle, rear-driven: the weaker axle's limit, a numeric root (brentq) of the
  equations written here: the front tyres carry ``F_yf / cos(delta)``, the rear carries
  the resistance plus ``F_yf tan(delta)`` with ``tan(delta) = l / r``;
- QSS and the zero-width OCP agree with it on.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from conftest import circle, straight
from scipy.optimize import brentq

import hybridlap
from hybridlap import InputError, axles, qss
from hybridlap import physics as ph
from hybridlap.params import G

CORNER_GEARING = {"driveline.final_drive": 1.951, "driveline.motor_ratio": 1.0}
SD = {"chassis.steer_drag": True}
RWD = {"driveline.driven_axle": "rear"}
LT = {"chassis.cog_height": 0.30, "driveline.driven_axle": "rear"}


def _paper(**ov) -> hybridlap.Vehicle:
    return hybridlap.load_vehicle("paper", ov or None)


def test_off_by_default_and_then_exactly_todays_formulas():
    veh = _paper()
    P = axles.pack(veh)
    assert veh.chassis.steer_drag is False and P[axles.STEER] == 0.0
    assert axles.is_point_mass(veh)
    rng = np.random.default_rng(3)
    v2, fy = rng.uniform(0.0, 900.0, 50), rng.uniform(-6000.0, 6000.0, 50)
    ab = axles.backend("numpy")
    assert np.array_equal(ab.path_resistance(v2, fy, P), ab.resistance(v2, P))
    for a, b in zip(ab.tyre_lateral_split(v2, fy, P), ab.lateral_split(fy, P), strict=True):
        assert np.array_equal(a, b)
    assert np.all(ab.steer_drag(v2, fy, P) == 0.0)
    # on, the car is no longer the point mass (the front ellipse differs from the rear)
    assert not axles.is_point_mass(_paper(**SD))
    assert axles.is_point_mass(axles.without_load_transfer(_paper(**SD)))


def test_steer_drag_is_the_front_force_times_the_kinematic_steer():
    veh = _paper(**SD)
    P = axles.pack(veh)
    m, lf, lr = veh.mass, veh.chassis.lf, veh.chassis.lr
    v, r = 10.0, 7.0
    fy = m * v * v / r
    delta = math.atan((lf + lr) / r)
    fyf = fy * lr / (lf + lr)
    assert axles.steer_tan(v * v, fy, P) == pytest.approx(math.tan(delta), rel=1e-14)
    assert axles.steer_drag(v * v, fy, P) == pytest.approx(fyf * math.tan(delta), rel=1e-14)
    assert axles.steer_drag(v * v, -fy, P) == pytest.approx(fyf * math.tan(delta), rel=1e-14)
    front, rear = axles.tyre_lateral_split(v * v, fy, P)
    assert front == pytest.approx(fyf / math.cos(delta), rel=1e-14)
    assert rear == pytest.approx(fy * lf / (lf + lr), rel=1e-14)
    assert axles.path_resistance(v * v, fy, P) == pytest.approx(
        axles.resistance(v * v, P) + fyf * math.tan(delta), rel=1e-14)
    assert axles.steer_drag(0.0, 0.0, P) == 0.0  # at rest


def test_the_new_formulas_are_the_same_in_every_backend():
    ca = pytest.importorskip("casadi")
    rng = np.random.default_rng(14)
    n = 100
    v2 = rng.uniform(0.0, 900.0, n)
    fy = rng.uniform(-6000.0, 6000.0, n)
    nb, py, npb, cab = (axles.backend(k) for k in ("numba", "python", "numpy", "casadi"))
    a, b = ca.SX.sym("a"), ca.SX.sym("b")
    for ov in ({}, SD, {**SD, **LT}):
        P = axles.pack(_paper(**ov))

        def chain(bk, v2_, fy_, P=P):
            return (bk.steer_tan(v2_, fy_, P), bk.steer_drag(v2_, fy_, P),
                    bk.path_resistance(v2_, fy_, P), *bk.tyre_lateral_split(v2_, fy_, P))
        ref = np.array([chain(py, *r) for r in zip(v2, fy, strict=True)]).T
        numba_ = np.array([chain(nb, *r) for r in zip(v2, fy, strict=True)]).T
        nump = np.array(np.broadcast_arrays(*chain(npb, v2, fy)))
        f = ca.Function("f", [a, b], [ca.vertcat(*chain(cab, a, b))])
        cas = np.array(f.map(n)(v2, fy))
        for other in (numba_, nump, cas):
            np.testing.assert_allclose(other, ref, rtol=1e-13, atol=1e-9)


@pytest.mark.parametrize("value,expect", [("1", "expected true or false, got 1"),
                                          ('"yes"', "expected true or false")])
def test_bad_value_names_file_line_and_key(tmp_path, value, expect):
    text = Path(hybridlap.params.bundled_vehicles()["paper"]).read_text()
    text = text.replace("[chassis]\n", f"[chassis]\nsteer_drag = {value}\n", 1)
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(InputError) as ei:
        hybridlap.load_vehicle(p)
    msg = str(ei.value)
    assert str(p) in msg and "steer_drag" in msg and "line" in msg and expect in msg, msg
    assert len(msg.splitlines()) == 1, msg


def test_bad_value_through_set_exits_2(capsys):
    from hybridlap.cli import main
    code = main(["qss", "--vehicle", "paper", "--track", "skidpad", "--set",
                 "chassis.steer_drag=2"])
    assert code == 2
    err = capsys.readouterr().err
    assert "steer_drag" in err and len(err.strip().splitlines()) == 1, err


def _circle_limit_rwd_steer(veh: hybridlap.Vehicle, radius: float) -> float:
    """Steady speed on a circle, rear drive, cog height 0, with the steer drag.

    Written here from the geometry, not from the model: steer ``tan(delta) = l / r``;
    front: ``(m v^2 / r) (lr / l) / cos(delta) <= mu_y m g lr / l``; rear:
    ``((c_rr m g + d v^2 + F_yf tan(delta)) / (mu_x F_zr))^2 + (F_yr / (mu_y F_zr))^2
    <= 1``. The smaller root of the two.
    """
    m, ch, t = veh.mass, veh.chassis, veh.tyre
    l_ = ch.lf + ch.lr
    d = 0.5 * veh.aero.air_density * veh.aero.cd_a
    tan_d = l_ / radius
    q_front = t.mu_y * G * radius * math.cos(math.atan(tan_d))
    fzr = m * G * ch.lf / l_

    def rear(q):
        fyf = m * q / radius * ch.lr / l_
        fyr = m * q / radius * ch.lf / l_
        fx = t.rolling_resistance * m * G + d * q + fyf * tan_d
        return (fx / (t.mu_x * fzr)) ** 2 + (fyr / (t.mu_y * fzr)) ** 2 - 1.0

    q_rear = brentq(rear, 1e-6, 5000.0, xtol=1e-14, rtol=1e-15)
    return math.sqrt(min(q_front, q_rear))


@pytest.mark.parametrize("radius", [7.0, 9.125, 20.0])
def test_circle_rwd_with_steer_drag_is_the_numeric_root(radius):
    veh = _paper(**RWD, **SD, **CORNER_GEARING)
    v_exact = _circle_limit_rwd_steer(veh, radius)
    v = float(ph.cornering_speed(np.array([1 / radius]), veh)[0])
    assert v == pytest.approx(v_exact, rel=1e-12)
    # the drag costs speed: slower than the same car without it
    assert v < float(ph.cornering_speed(np.array([1 / radius]), _paper(**RWD,
                                                                       **CORNER_GEARING))[0])
    tr = circle(radius, ds=0.5)
    assert qss.solve(veh, tr).lap_time == pytest.approx(tr.length / v_exact, rel=1e-9)


def test_no_drag_on_a_straight():
    tr = straight(200.0)
    on, off = (qss.solve(_paper(**ov), tr, start="standing") for ov in (SD, {}))
    assert on.lap_time == off.lap_time


@pytest.mark.parametrize("extra", [{**RWD, **SD}, {**LT, **SD}, SD],
                         ids=["rwd", "rwd-load-transfer", "awd"])
def test_zero_width_ocp_equals_qss_on_a_circle_with_steer_drag(extra):
    from hybridlap import ocp
    veh = _paper(**CORNER_GEARING, **extra)
    tr = hybridlap.load_track("skidpad").resample(1.0)
    q = qss.solve(veh, tr)
    r = ocp.solve(veh, tr, width=False, ds=None)
    assert r.success, (r.status, r.message)
    assert r.lap_time == pytest.approx(q.lap_time, rel=1e-6)
    assert np.max(r.channels["ellipse"]) <= 1 + 1e-6
    # and the drag is felt: slower than without it
    assert q.lap_time > qss.solve(_paper(**CORNER_GEARING, **{
        **extra, "chassis.steer_drag": False}), tr).lap_time


@pytest.mark.slow
def test_zero_width_ocp_agrees_with_qss_on_paper_800m_with_steer_drag():
    from hybridlap import ocp
    veh = _paper(**CORNER_GEARING, **RWD, **SD)
    tr = hybridlap.load_track("paper_800m").resample(2.0)
    q = qss.solve(veh, tr)
    r = ocp.solve(veh, tr, width=False, ds=None)
    assert r.success, (r.status, r.message)
    # tests/test_ocp.py's AGREE (3e-3) at 2 m, as the axle model without the drag
    assert abs(r.lap_time / q.lap_time - 1) < 3e-3
