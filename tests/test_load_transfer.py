"""The axle model (issue 14): point mass exactly, one source for every backend, exact answers.

- without the new keys, or with cog height 0 and all-wheel drive, the laps of commit
  4119ef1 (the point mass) to 1e-12;
- every formula of :mod:`hybridlap.axles` gives the same numbers in numba, plain Python,
  numpy and CasADi;
- bad chassis keys are one InputError naming file, line and key (exit 2 at the CLI);
- a circle: the weaker axle's closed-form limit; with lateral load transfer and load
  sensitivity the numeric root of the exact per-tyre equation written here;
- a straight from rest, rear-axle traction limited, against solve_ivp on the same law;
- QSS and the zero-width OCP agree;
- item 5: at the speed cap the motor idles while the engine holds the speed.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import circle, straight
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

import hybridlap
from hybridlap import InputError, axles, qss
from hybridlap import energy as en
from hybridlap import physics as ph
from hybridlap.params import G

GOLDEN = Path(__file__).parent / "data" / "point_mass_laps_4119ef1.json"
CORNER_GEARING = {"driveline.final_drive": 1.951, "driveline.motor_ratio": 1.0}
LT = {"chassis.cog_height": 0.30, "driveline.driven_axle": "rear"}


def _paper(**ov) -> hybridlap.Vehicle:
    return hybridlap.load_vehicle("paper", ov or None)


# ------------------------------------------------------------------ point mass exactly
def _golden() -> list[dict]:
    return json.loads(GOLDEN.read_text())["laps"]


NEW_KEYS = {"chassis": ("cog_height", "track_width", "lateral_load_transfer",
                        "brake_balance"),
            "driveline": ("driven_axle",), "aero": ("front_share",),
            "tyre": ("dmu_x_dfz", "dmu_y_dfz", "nominal_load")}


def _without_new_keys(name: str, ov: dict) -> hybridlap.Vehicle:
    d = hybridlap.load_vehicle(name).to_dict()
    for sec, keys in NEW_KEYS.items():
        for k in keys:
            d.get(sec, {}).pop(k, None)
    return hybridlap.vehicle_from_dict(d, source=f"{name} without the axle keys").with_(ov)


@pytest.mark.parametrize("variant", ["no_keys", "zero_cog_all_wheel", "helper"])
def test_point_mass_laps_equal_commit_4119ef1(variant):
    for case in _golden():
        ov = dict(case["overrides"])
        veh = _without_new_keys(case["vehicle"], ov)
        if variant == "zero_cog_all_wheel":  # the keys given, at their point-mass values
            veh = veh.with_({"chassis.cog_height": 0.0, "driveline.driven_axle": "all",
                             "chassis.lf": 1.1, "chassis.lr": 0.45,
                             "aero.front_share": 0.45 / 1.55})
            assert veh.chassis.lf == 1.1  # the geometry changed, the lap must not
        elif variant == "helper":
            veh = axles.without_load_transfer(hybridlap.load_vehicle(case["vehicle"], ov))
        assert axles.is_point_mass(veh)
        # the tracks as 4119ef1 loaded them: its fixed 0.10 m smoothing of point formats
        # (the default is now adaptive), so that only the physics is compared
        tr = hybridlap.load_track(case["track"])
        if "smoothing_m" in tr.meta:
            tr = hybridlap.load_track(case["track"], smoothing=0.10)
        res = qss.solve(veh, tr, start=case["start"])
        assert res.lap_time == pytest.approx(case["lap_time_s"], rel=1e-12, abs=0), case


def test_is_point_mass():
    assert axles.is_point_mass(hybridlap.load_vehicle("fs_combustion"))
    assert axles.is_point_mass(_paper())  # the bundled default: the paper's point mass
    assert not axles.is_point_mass(_paper(**LT))
    assert not axles.is_point_mass(axles.with_load_transfer(_paper(), 0.30))
    pm = axles.without_load_transfer(_paper())
    assert not axles.is_point_mass(pm.with_({"chassis.brake_balance": 0.6}))


# ------------------------------------------------------------------ one source, all backends
AWD = {**LT, "driveline.driven_axle": "all"}


def _params_all_options() -> list[tuple]:
    out = []
    for ov in ({}, LT, {**LT, "driveline.driven_axle": "all", "chassis.brake_balance": 0.62},
               {**LT, "chassis.track_width": 1.2, "chassis.lateral_load_transfer": True,
                "tyre.dmu_x_dfz": -2e-4, "tyre.dmu_y_dfz": -2.5e-4, "tyre.nominal_load": 900.0,
                "aero.cl_a": 2.0, "aero.front_share": 0.4},
               # the capacity split: all-wheel drive and the ideal balance with load
               # transfer, and without it but with an aero balance off the static share
               AWD, {"driveline.driven_axle": "all", "aero.cl_a": 2.0,
                     "aero.front_share": 0.3}):
        out.append(axles.pack(_paper(**ov)))
    return out


def test_every_formula_is_the_same_in_numba_python_numpy_and_casadi():
    ca = pytest.importorskip("casadi")
    rng = np.random.default_rng(14)
    n = 200
    v2 = rng.uniform(0.0, 900.0, n)
    axv = rng.uniform(-12.0, 12.0, n)
    fy = rng.uniform(-6000.0, 6000.0, n)
    fx = rng.uniform(-6000.0, 6000.0, n)
    w = rng.uniform(0.0, 1.0, n)
    nb, py, npb, cab = (axles.backend(k) for k in ("numba", "python", "numpy", "casadi"))
    a, b, c = ca.SX.sym("a"), ca.SX.sym("b"), ca.SX.sym("c")
    for P in _params_all_options():
        def chain(bk, v2_, ax_, fy_, fx_, w_, P=P):
            fzf, fzr = bk.axle_loads(v2_, ax_, P)
            fyf, fyr = bk.lateral_split(fy_, P)
            pxf, pyf = bk.axle_potentials(fzf, fyf, P)
            pxr, pyr = bk.axle_potentials(fzr, fyr, P)
            cf, cr = bk.axle_fx_capacity(fyf, pxf, pyf), bk.axle_fx_capacity(fyr, pxr, pyr)
            fxf, fxr = bk.longitudinal_split(fx_, fzf, fzr, cf, cr, P)
            gf, gr = bk.controlled_split(fx_, w_, P)
            return (bk.resistance(v2_, P), fzf, fzr, fxf, fxr, pxf, pyf, pxr, pyr,
                    bk.axle_usage(fxf, fyf, pxf, pyf), bk.axle_usage(fxr, fyr, pxr, pyr),
                    cf, cr, bk.capacity_front_share(cf, cr),
                    bk.drive_front_share(fzf, fzr, cf, cr, P),
                    bk.brake_front_share(fzf, fzr, cf, cr, P), gf, gr)
        q = (v2, axv, fy, fx, w)
        ref = np.array([chain(py, *r) for r in zip(*q, strict=True)]).T
        numba_ = np.array([chain(nb, *r) for r in zip(*q, strict=True)]).T
        nump = np.array(chain(npb, *q))
        d, e = ca.SX.sym("d"), ca.SX.sym("e")
        f = ca.Function("f", [a, b, c, d, e], [ca.vertcat(*chain(cab, a, b, c, d, e))])
        cas = np.array(f.map(n)(*q))
        for other in (numba_, nump, cas):
            np.testing.assert_allclose(other, ref, rtol=1e-12, atol=1e-9)


def test_ocp_model_ellipses_are_the_shared_formulas():
    ca = pytest.importorskip("casadi")
    veh = _paper(**LT, **CORNER_GEARING)
    x = ca.SX.sym("fx")
    y = ca.SX.sym("fy")
    v = ca.SX.sym("v")
    f = ca.Function("u", [x, y, v], list(ph.axle_usages(x, y, v, veh, ph.CA)))
    fx, fy, vv = np.array([1500.0, -3000.0, 0.0]), np.array([2000.0, -1000.0, 4000.0]), \
        np.array([5.0, 15.0, 20.0])
    uf, ur = (np.array(o).ravel() for o in f(fx, fy, vv))
    nf, nr = ph.axle_usages(fx, fy, vv, veh)
    np.testing.assert_allclose(uf, nf, rtol=1e-12)
    np.testing.assert_allclose(ur, nr, rtol=1e-12)


def test_capacity_is_where_the_usage_reaches_one():
    for P in _params_all_options():
        for fz, fyv in ((1800.0, 900.0), (2500.0, -2500.0), (900.0, 100.0)):
            px, py_ = axles.axle_potentials(fz, fyv, P)
            cap = axles.axle_fx_capacity(fyv, px, py_)
            assert axles.axle_usage(cap, fyv, px, py_) == pytest.approx(1.0, rel=1e-12)


def test_fx_limit_is_the_exact_fixed_point():
    """At the limit force the axle loads, taken at the acceleration it gives, put the
    limiting axle exactly on its ellipse (and the force does not exceed it)."""
    py = axles.backend("python")
    nb = axles.backend("numba")
    for P in _params_all_options()[1:]:
        for v2, fyv in ((100.0, 0.0), (150.0, 2500.0), (60.0, 3500.0)):
            for sign in (1.0, -1.0):
                x = nb.fx_limit(v2, fyv, math.inf, sign, P)
                assert x == py.fx_limit(v2, fyv, math.inf, sign, P)
                if x > 0:
                    assert py.usage_at(v2, fyv, x, sign, P) == pytest.approx(1.0, abs=1e-9)
                    assert py.usage_at(v2, fyv, x * (1 + 1e-6), sign, P) > 1.0


def test_rear_traction_limit_closed_form():
    veh = _paper(**LT)
    m, h, lf, lr, mux = veh.mass, 0.30, veh.chassis.lf, veh.chassis.lr, veh.tyre.mu_x
    v = 8.0
    r = float(ph.resistance(v, veh))
    fzr0 = m * G * lf / (lf + lr)
    # F = mu_x (Fzr0 + (F - R) h / l)  =>  F = mu_x (Fzr0 - R h/l) / (1 - mu_x h/l)
    e = h / (lf + lr)
    exact = mux * (fzr0 - r * e) / (1.0 - mux * e)
    assert float(ph.tyre_fx_max(v, 0.0, veh)) == pytest.approx(exact, rel=1e-12)
    # braking on both axles, ideal balance: the whole car's mu_x m g, whatever h
    assert float(ph.tyre_fx_max(v, 0.0, veh, sign=-1.0)) == pytest.approx(mux * m * G,
                                                                          rel=1e-12)


# ------------------------------------------------------------------ input checks
@pytest.mark.parametrize("section,key,value,expect", [
    ("chassis", "cog_height", "-0.1", "cog_height"),
    ("chassis", "lf", "0.0", "lf"),
    ("chassis", "lr", "-1.0", "lr"),
    ("chassis", "track_width", "0.0", "track_width"),
    ("driveline", "driven_axle", '"front"', "driven_axle"),
    ("chassis", "brake_balance", "1.5", "brake_balance"),
])
def test_bad_chassis_keys_name_file_line_and_key(tmp_path, section, key, value, expect):
    text = Path(hybridlap.params.bundled_vehicles()["paper"]).read_text()
    # the paper car's [chassis] is its last section: replace it by one holding the key
    text = text[:text.index("[chassis]")]
    if section == "chassis":
        text += f"[chassis]\nlf = 0.8\nlr = 0.75\n{key} = {value}\n".replace(
            f"{key} = 0.8\n", "").replace(f"{key} = 0.75\n", "") if key in ("lf", "lr") \
            else f"[chassis]\n{key} = {value}\n"
    else:
        text = text.replace('driven_axle = "all"', f"{key} = {value}", 1)
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(InputError) as ei:
        hybridlap.load_vehicle(p)
    msg = str(ei.value)
    assert str(p) in msg and expect in msg and "line" in msg, msg


def test_bad_key_through_set_and_the_cli_exit_2(capsys):
    with pytest.raises(InputError, match="cog_height"):
        _paper(**{"chassis.cog_height": -0.3})
    with pytest.raises(InputError, match="driven_axle"):
        _paper(**{"driveline.driven_axle": "front"})
    from hybridlap.cli import main
    code = main(["qss", "--vehicle", "paper", "--track", "skidpad", "--set",
                 "chassis.cog_height=-0.3"])
    assert code == 2
    err = capsys.readouterr().err
    assert "cog_height" in err and len(err.strip().splitlines()) == 1, err


def test_a_chassis_section_with_only_the_load_transfer_keys_is_valid(tmp_path):
    d = _paper().to_dict()
    d["chassis"] = {"cog_height": 0.3, "lf": 0.8, "lr": 0.75, "track_width": 1.2}
    d["driveline"]["driven_axle"] = "rear"
    veh = hybridlap.vehicle_from_dict(d, source="only the new keys")
    assert veh.chassis.yaw_inertia is None
    assert qss.solve(veh, hybridlap.load_track("skidpad")).success
    from hybridlap.chassis import SingleTrack
    with pytest.raises(InputError, match="yaw_inertia"):
        SingleTrack(veh)


def test_without_load_transfer_is_the_point_mass():
    veh = _paper(**LT, **{"chassis.brake_balance": 0.6, "aero.front_share": 0.3})
    pm = axles.without_load_transfer(veh)
    assert axles.is_point_mass(pm)
    tr = hybridlap.load_track("skidpad")
    assert qss.solve(pm, tr).lap_time == qss.solve(
        _without_new_keys("paper", {}), tr).lap_time


# ------------------------------------------------------------------ exact answers
def _circle_limit_rwd(veh: hybridlap.Vehicle, radius: float) -> float:
    """Closed form: steady speed on a circle, rear-driven axle model, constant mu.

    Front: lateral only, ``m v^2 lr/(l r) <= mu_y m g lr/l``. Rear: carries the
    resistance ``R = d v^2 + c_rr m g``: ``(R/mu_x)^2 + (m v^2 lf/(l r mu_y))^2 =
    (m g lf/l)^2``, a quadratic in ``q = v^2``. The weaker axle sets the speed.
    """
    m, l_ = veh.mass, veh.chassis.lf + veh.chassis.lr
    mux, muy = veh.tyre.mu_x, veh.tyre.mu_y
    d = 0.5 * veh.aero.air_density * veh.aero.cd_a
    r0 = veh.tyre.rolling_resistance * m * G
    q_front = muy * G * radius
    fzr = m * G * veh.chassis.lf / l_
    k = m * veh.chassis.lf / (l_ * radius * muy)
    a2, a1, a0 = (d / mux) ** 2 + k * k, 2 * r0 * d / mux**2, (r0 / mux) ** 2 - fzr**2
    q_rear = (-a1 + math.sqrt(a1 * a1 - 4 * a2 * a0)) / (2 * a2)
    return math.sqrt(min(q_front, q_rear))


@pytest.mark.parametrize("radius", [9.125, 20.0])
def test_circle_rwd_is_the_weaker_axles_closed_form(radius):
    veh = _paper(**LT, **CORNER_GEARING)
    v_exact = _circle_limit_rwd(veh, radius)
    assert float(ph.cornering_speed(np.array([1 / radius]), veh)[0]) == pytest.approx(
        v_exact, rel=1e-12)
    tr = circle(radius, ds=0.5)
    res = qss.solve(veh, tr)
    assert res.lap_time == pytest.approx(tr.length / v_exact, rel=1e-9)
    # the rear axle (drive plus its lateral share) is the weaker one: slower than the
    # point mass, whose lateral limit is sqrt(mu g r) less the resistance
    assert res.lap_time > qss.solve(axles.without_load_transfer(veh), tr).lap_time


def _circle_limit_per_tyre(veh: hybridlap.Vehicle, radius: float) -> float:
    """Numeric root of the exact per-tyre equation (written here, not from the model)."""
    m, ch, t = veh.mass, veh.chassis, veh.tyre
    l_, h, tw = ch.lf + ch.lr, ch.cog_height, ch.track_width
    d = 0.5 * veh.aero.air_density * veh.aero.cd_a

    def mu(mu0, dmu, fz):
        return mu0 + dmu * (fz - t.nominal_load)

    def margin(q):
        fy = m * q / radius
        res = d * q + t.rolling_resistance * m * G
        worst = 0.0
        for share, fx in ((ch.lr / l_, 0.0), (ch.lf / l_, res)):
            fz = m * G * share
            fya = fy * share
            dz = abs(fya) * h / tw
            fo, fi = fz / 2 + dz, fz / 2 - dz
            px = mu(t.mu_x, t.dmu_x_dfz, fo) * fo + mu(t.mu_x, t.dmu_x_dfz, fi) * fi
            py = mu(t.mu_y, t.dmu_y_dfz, fo) * fo + mu(t.mu_y, t.dmu_y_dfz, fi) * fi
            worst = max(worst, (fx / px) ** 2 + (fya / py) ** 2)
        return worst - 1.0

    return math.sqrt(brentq(margin, 1.0, 2000.0, xtol=1e-14, rtol=1e-15))


def test_circle_with_lateral_transfer_and_load_sensitivity_is_the_numeric_root():
    veh = _paper(**LT, **CORNER_GEARING, **{
        "chassis.track_width": 1.2, "chassis.lateral_load_transfer": True,
        "tyre.dmu_x_dfz": -2e-4, "tyre.dmu_y_dfz": -2.5e-4, "tyre.nominal_load": 900.0})
    radius = 15.0
    v_exact = _circle_limit_per_tyre(veh, radius)
    v = float(ph.cornering_speed(np.array([1 / radius]), veh)[0])
    assert v == pytest.approx(v_exact, rel=1e-10)
    # load sensitivity and the transfer cost grip: slower than without them
    assert v < _circle_limit_rwd(veh, radius)
    tr = circle(radius, ds=0.5)
    assert qss.solve(veh, tr).lap_time == pytest.approx(tr.length / v_exact, rel=1e-9)


def _time_from_rest(acc, dist: float, vtop: float) -> float:
    """Time (s) from rest to ``dist`` (m) by solve_ivp on ``x'' = acc(v)``, held at ``vtop``."""
    def rhs(_t, y):
        return [y[1], acc(y[1]) if y[1] < vtop else 0.0]

    def reach(_t, y):
        return y[0] - dist

    reach.terminal = True
    sol = solve_ivp(rhs, (0.0, 100.0), [0.0, 0.0], method="DOP853", rtol=1e-11,
                    atol=1e-11, events=[reach], max_step=0.01)
    return float(sol.t_events[0][0])


def _rwd_straight_reference(veh: hybridlap.Vehicle, dist: float, fd: float,
                            mr: float) -> float:
    """Time (s) from rest over ``dist`` by solve_ivp, rear-axle traction limited.

    ``m a = min(F_drive(v), F_trac) - R(v)`` with the rear tyre force
    ``F_trac = mu_x (m g lf/l + m a h/l)`` solved for ``a`` in closed form.
    """
    m, ch = veh.mass, veh.chassis
    l_, h = ch.lf + ch.lr, ch.cog_height
    mux = veh.tyre.mu_x
    d = 0.5 * veh.aero.air_density * veh.aero.cd_a
    vtop = qss.qss_top_speed(veh, fd, mr)

    def acc(v):
        res = d * v * v + veh.tyre.rolling_resistance * m * G
        f = float(ph.drive_force_max(np.array(v), fd, mr, veh))
        a_drive = (f - res) / m
        a_trac = (mux * m * G * ch.lf / l_ - res) / (m * (1 - mux * h / l_))
        return min(a_drive, a_trac)

    return _time_from_rest(acc, dist, vtop)


def test_straight_from_rest_rear_traction_limit_matches_solve_ivp():
    fd, mr = 8.0, 2.0  # a short gearing: traction limited off the line
    veh = _paper(**LT, **{"driveline.final_drive": fd, "driveline.motor_ratio": mr})
    # the launch is traction limited (otherwise this would not test the axle limit)
    f0 = float(ph.drive_force_max(np.array(1.0), fd, mr, veh))
    assert f0 > float(ph.tyre_fx_max(1.0, 0.0, veh))
    t_ref = _rwd_straight_reference(veh, 40.0, fd, mr)
    err = {}
    for ds in (0.5, 0.25):
        res = qss.solve(veh, straight(40.0, ds=ds), start="standing")
        err[ds] = abs(res.lap_time - t_ref) / t_ref
    assert err[0.25] < 1e-3, err
    # and slower than the point mass, which puts the whole car's grip down
    pm = qss.solve(axles.without_load_transfer(veh), straight(40.0, ds=0.25),
                   start="standing")
    assert pm.lap_time < t_ref


# ------------------------------------------------------------------ the capacity split
SENS = {"tyre.dmu_x_dfz": -2e-4, "tyre.dmu_y_dfz": -2e-4, "tyre.nominal_load": 900.0}


def _tyre_pots(veh: hybridlap.Vehicle, fz_axle: float) -> tuple[float, float]:
    """Axle potentials (N): two tyres at half the axle load, ``mu`` linear in the load."""
    t = veh.tyre
    half = 0.5 * fz_axle
    return (2 * (t.mu_x + t.dmu_x_dfz * (half - t.nominal_load)) * half,
            2 * (t.mu_y + t.dmu_y_dfz * (half - t.nominal_load)) * half)


def _loads(veh: hybridlap.Vehicle, v: float, a: float) -> tuple[float, float]:
    """Axle loads (N) at ``v`` and acceleration ``a``, written out (no downforce here)."""
    m, ch = veh.mass, veh.chassis
    l_ = ch.lf + ch.lr
    return m * G * ch.lr / l_ - m * a * ch.cog_height / l_, \
        m * G * ch.lf / l_ + m * a * ch.cog_height / l_


def _res(veh: hybridlap.Vehicle, v: float) -> float:
    return 0.5 * veh.aero.air_density * veh.aero.cd_a * v * v + \
        veh.tyre.rolling_resistance * veh.mass * G


def _traction(veh: hybridlap.Vehicle, v: float, sign: float, split: str = "capacity") -> float:
    """Largest straight-line force (N) of both axles with the loads at the acceleration it
    gives, ``a = (sign F - R)/m``: the fixed point by brentq. ``split="capacity"``: the
    sum of the axle potentials; ``"load"``: shared by load (the earlier "ideal")."""
    def gap(f):
        fzf, fzr = _loads(veh, v, (sign * f - _res(veh, v)) / veh.mass)
        pf, pr = _tyre_pots(veh, fzf)[0], _tyre_pots(veh, fzr)[0]
        lim = pf + pr if split == "capacity" else min(pf / fzf, pr / fzr) * (fzf + fzr)
        return lim - f
    return brentq(gap, 0.0, 10 * veh.mass * G, xtol=1e-12, rtol=1e-15)


def test_capacity_split_limit_is_the_sum_of_the_axle_capacities():
    """AWD drive and ideal braking: the limit is C_f + C_r at the fixed-point loads, and
    with load sensitivity more than the load-proportional split gave."""
    veh = _paper(**AWD, **SENS)
    for v in (5.0, 15.0):
        for sign in (1.0, -1.0):
            exact = _traction(veh, v, sign)
            assert float(ph.tyre_fx_max(v, 0.0, veh, sign=sign)) == pytest.approx(
                exact, rel=1e-11)
            assert exact > _traction(veh, v, sign, "load") * (1 + 1e-4)
    # in a corner (python = numba): each axle exactly at its own ellipse at the limit
    py = axles.backend("python")
    P = axles.pack(veh)
    for v2, fyv, sign in ((150.0, 2500.0, 1.0), (150.0, 2500.0, -1.0), (60.0, 3000.0, -1.0)):
        x = py.fx_limit(v2, fyv, math.inf, sign, P)
        assert x == axles.backend("numba").fx_limit(v2, fyv, math.inf, sign, P)
        fzf, fzr = py.axle_loads(v2, (sign * x - py.resistance(v2, P)) / P[axles.M], P)
        fyf, fyr = py.lateral_split(fyv, P)
        pf, pr = py.axle_potentials(fzf, fyf, P), py.axle_potentials(fzr, fyr, P)
        cf, cr = py.axle_fx_capacity(fyf, *pf), py.axle_fx_capacity(fyr, *pr)
        assert x == pytest.approx(cf + cr, rel=1e-12)
        fxf, fxr = py.longitudinal_split(sign * x, fzf, fzr, cf, cr, P)
        assert py.axle_usage(fxf, fyf, *pf) == pytest.approx(1.0, abs=1e-11)
        assert py.axle_usage(fxr, fyr, *pr) == pytest.approx(1.0, abs=1e-11)


def _straight_reference(veh, dist, fd, mr, v_end=None, v_start=None):
    """solve_ivp in s of ``v dv/ds = a(v)``: from rest under full drive (``v_end`` None,
    the time to ``dist``), or braking back from ``v_end`` at ``dist`` (speed at s)."""
    vtop = qss.qss_top_speed(veh, fd, mr)

    def acc(v):
        if v_end is not None:  # braking: a = -(X + R)/m
            return -(_traction(veh, v, -1.0) + _res(veh, v)) / veh.mass
        f = min(float(ph.drive_force_max(np.array(v), fd, mr, veh)), _traction(veh, v, 1.0))
        return (f - _res(veh, v)) / veh.mass

    if v_end is not None:
        return solve_ivp(lambda s, y: [acc(y[0]) / y[0]], (dist, 0.0), [v_end],
                         method="DOP853", rtol=1e-11, atol=1e-11, dense_output=True).sol

    return _time_from_rest(acc, dist, vtop)


def test_awd_traction_limited_straight_from_rest_matches_solve_ivp():
    fd, mr = 3.0, 2.0  # traction limited up to 7.5 m/s, the motor's cap at 11.2 m/s
    veh = _paper(**AWD, **SENS, **{"driveline.final_drive": fd, "driveline.motor_ratio": mr})
    assert float(ph.drive_force_max(np.array(1.0), fd, mr, veh)) > _traction(veh, 1.0, 1.0)
    t_ref = _straight_reference(veh, 40.0, fd, mr)
    res = qss.solve(veh, straight(40.0, ds=0.25), start="standing")
    assert abs(res.lap_time - t_ref) / t_ref < 1e-3
    # the rear-driven car is slower: its limit is the rear capacity alone
    rwd = qss.solve(veh.with_({"driveline.driven_axle": "rear"}), straight(40.0, ds=0.25),
                    start="standing")
    assert rwd.lap_time > res.lap_time * (1 + 5e-3), (rwd.lap_time, res.lap_time)


@pytest.mark.parametrize("drive", ["all", "rear"])
def test_braking_from_speed_with_the_ideal_balance_matches_solve_ivp(drive):
    """Straight-line braking into a corner, ideal balance: ``m a = -(C_f + C_r) - R`` at
    the fixed-point loads (with constant mu this is ``mu_x m g + R``, whatever h)."""
    veh = _paper(**CORNER_GEARING, **SENS, **{"chassis.cog_height": 0.30,
                                              "driveline.driven_axle": drive})
    ls, ds, radius = 15.0, 0.25, 15.0
    n = int(round((ls + 20.0) / ds)) + 1
    s = np.linspace(0.0, ls + 20.0, n)
    tr = hybridlap.Track.from_curvature(s, np.where(s < ls - 1e-9, 0.0, 1.0 / radius), 3.0,
                                        3.0, closed=False, name="brake")
    # the reference from the QSS's speed 2 m before the corner, where every step upstream
    # lies on the straight (the step into the corner is the mesh's, not the law's)
    v_c = float(ph.cornering_speed(np.array([1.0 / radius]), veh)[0])
    k = int(round((ls - 2.0) / ds))
    ref0 = _straight_reference(veh, ls, 1.951, 1.0, v_end=v_c)
    res = qss.solve(veh, tr, v0=float(ref0(0.0)[0]))
    v = res.channels["v"]
    ref = _straight_reference(veh, s[k], 1.951, 1.0, v_end=float(v[k]))
    br = (s < s[k]) & (res.channels["ax"] < 0) & (s > 1.0)
    assert br.sum() > 30  # a real braking zone
    np.testing.assert_allclose(v[br], ref(s[br])[0], rtol=2e-4)
    # with constant mu the deceleration is mu_x m g + R at any cog height
    c = veh.with_({"tyre.dmu_x_dfz": 0.0, "tyre.dmu_y_dfz": 0.0})
    for vv in (5.0, 20.0):
        assert float(ph.tyre_fx_max(vv, 0.0, c, sign=-1.0)) == pytest.approx(
            c.tyre.mu_x * c.mass * G, rel=1e-12)


def _circle_limit_capacity(veh: hybridlap.Vehicle, radius: float) -> float:
    """Steady speed on a circle with the capacity split (all-wheel drive): the first q
    where an axle cannot hold its lateral share or C_f + C_r < R, by brentq."""
    m, ch, a = veh.mass, veh.chassis, veh.aero
    l_ = ch.lf + ch.lr
    lift = 0.5 * a.air_density * a.cl_a
    share = ch.lr / l_ if a.front_share is None else a.front_share

    def margin(q):
        fy = m * q / radius
        out = []
        cap = 0.0
        for st, sa, ls in ((ch.lr / l_, share, ch.lr / l_), (ch.lf / l_, 1 - share, ch.lf / l_)):
            fz = m * G * st + sa * lift * q
            px, py_ = _tyre_pots(veh, fz)
            lam = (fy * ls / py_) ** 2
            out.append(1.0 - lam)
            cap += px * math.sqrt(max(1.0 - lam, 0.0))
        res = 0.5 * a.air_density * a.cd_a * q + veh.tyre.rolling_resistance * (m * G + lift * q)
        return min(out[0], out[1], (cap - res) / (m * G))

    return math.sqrt(brentq(margin, 1.0, 3000.0, xtol=1e-13, rtol=1e-15))


@pytest.mark.parametrize("front_share", [0.3, 0.6])
def test_circle_awd_with_axle_limits_is_the_numeric_root(front_share):
    """An aero balance off the static share: one axle's lateral limit comes first, and
    the other axle supplies the resistance alone."""
    veh = _paper(**AWD, **CORNER_GEARING, **SENS, **{"aero.cl_a": 3.0,
                                                      "aero.front_share": front_share})
    for radius in (9.125, 20.0, 60.0):
        v_exact = _circle_limit_capacity(veh, radius)
        v = float(ph.cornering_speed(np.array([1 / radius]), veh)[0])
        assert v == pytest.approx(v_exact, rel=1e-10), radius
    tr = circle(20.0, ds=0.5)
    v_exact = min(_circle_limit_capacity(veh, 20.0), qss.qss_top_speed(veh, 1.951, 1.0))
    assert qss.solve(veh, tr).lap_time == pytest.approx(tr.length / v_exact, rel=1e-9)


# ------------------------------------------------------------------ QSS = OCP at zero width
def test_the_ocp_has_a_split_control_only_where_the_split_is_free():
    from hybridlap.ocp.model import build_model, n_controls
    assert n_controls(_paper()) == 4  # the point mass: today's problem
    assert n_controls(_paper(**LT, **{"chassis.brake_balance": 0.6})) == 4
    assert n_controls(_paper(**LT)) == 5  # rear drive, ideal brakes
    assert n_controls(_paper(**AWD, **{"chassis.brake_balance": 0.6})) == 5
    assert build_model(_paper(**AWD)).ode.size1_in(1) == 5


@pytest.mark.parametrize("extra", [LT, AWD, {**LT, "chassis.brake_balance": 0.6},
                                   {**AWD, **SENS, "aero.cl_a": 3.0, "aero.front_share": 0.3}],
                         ids=["rwd", "awd", "rwd-fixed-balance", "awd-aero-balance"])
def test_zero_width_ocp_equals_qss_on_a_circle(extra):
    from hybridlap import ocp
    veh = _paper(**CORNER_GEARING, **extra)
    tr = hybridlap.load_track("skidpad").resample(1.0)
    q = qss.solve(veh, tr)
    r = ocp.solve(veh, tr, width=False, ds=None)
    assert r.success, (r.status, r.message)
    assert r.lap_time == pytest.approx(q.lap_time, rel=1e-6)
    assert np.max(r.channels["ellipse"]) <= 1 + 1e-6


# AWD on paper_800m is slow (30-50 s); the skidpad cases above check it to 1e-6 in the suite
@pytest.mark.parametrize("extra", [LT, pytest.param(AWD, marks=pytest.mark.slow)],
                         ids=["rwd", "awd"])
def test_zero_width_ocp_agrees_with_qss_on_paper_800m_with_load_transfer(extra):
    from hybridlap import ocp
    veh = _paper(**CORNER_GEARING, **extra)
    gap = {}
    for ds in (4.0, 2.0):
        tr = hybridlap.load_track("paper_800m").resample(ds)
        q = qss.solve(veh, tr)
        r = ocp.solve(veh, tr, width=False, ds=None)
        assert r.success, (r.status, r.message)
        gap[ds] = abs(r.lap_time / q.lap_time - 1)
    # tests/test_ocp.py's AGREE (3e-3, claimed at 1 m) at 2 m, and shrinking with ds
    assert gap[2.0] < 3e-3 and gap[2.0] < gap[4.0], gap


# ------------------------------------------------------------------ item 5
@pytest.mark.parametrize("name", ["skidpad", "paper_800m"])
def test_at_the_speed_cap_the_motor_idles_while_the_engine_holds_the_speed(name):
    # a motor with torque left at its mechanical limit, at a gearing held at that limit
    veh = _paper(**{"motor.max_speed_rpm": 3500})
    fd, mr = veh.driveline.final_drive, veh.driveline.motor_ratio
    cap = ph.speed_cap(fd, mr, veh)
    res = qss.solve(veh, hybridlap.load_track(name))
    ch = res.channels
    at = ch["v"] >= cap * (1 - 1e-9)
    assert at.sum() > 0.1 * at.size
    assert float(ph.motor_force_max(np.array(cap), fd, mr, veh)) > 0  # it could drive
    np.testing.assert_array_equal(ch["motor_force"][at], 0.0)
    assert np.all(ch["engine_force"][at] > 0)
    # never charging through the motor while the engine drives, anywhere on the lap
    assert not np.any((ch["motor_force"] < 0) & (ch["engine_force"] > 0))
    if name == "skidpad":  # held at the cap the whole lap: no battery energy at all
        assert res.stats["battery_used_j"] == 0.0


def test_one_motor_electrical_power_with_regen_efficiency():
    veh = _paper(**{"motor.regen_efficiency": 0.8})
    assert en.motor_electrical_power is ph.motor_electrical_power
    f, v = np.array([100.0, -100.0]), np.array([10.0, 10.0])
    eta_d = veh.driveline.efficiency
    np.testing.assert_allclose(ph.motor_electrical_power(f, v, veh),
                               [1000.0 / (eta_d * 0.92), -1000.0 * eta_d * 0.8])
