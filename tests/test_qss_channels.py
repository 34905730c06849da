"""QSS channels made cheap (issue 15): the same laps and channels as the reference.

The reference is the channel computation as it stood before (``tests/qss_reference.py``),
on the plain-Python kernel's lap, so the compiled kernel, the cached cornering limits,
the cached heading, the single gear choice and the energy totals are all checked.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hybridlap.qss import kernel, solver
from qss_reference import reference_channels

import hybridlap
from hybridlap import InputError, LapResult, axles, energy, qss
from hybridlap import physics as ph

TRACKS = ("paper_800m", "skidpad")
VEHICLES = ("paper", "fs_combustion")


def _car(name: str, load_transfer: bool) -> hybridlap.Vehicle:
    veh = hybridlap.load_vehicle(name)
    return axles.with_load_transfer(veh, 0.3) if load_transfer else \
        axles.without_load_transfer(veh)


def _reference(veh, track, start):
    """The lap by the plain-Python kernel, its channels and energy by today's rules."""
    fd, mr = veh.driveline.final_drive, veh.driveline.motor_ratio
    tb = solver._tables(veh)
    pt = solver._pt(veh, fd, mr, tb)
    vtop = qss.qss_top_speed(veh, fd, mr)
    path = solver._build_path(veh, track, start)
    vs, ve = solver._start_speed(start, veh, fd, path, None, vtop)
    v, lap = kernel.plain_python().lap(path.ds, path.kappa, path.vcorner, vs, ve, tb.gtab,
                                       tb.htab, pt, tb.consts, vtop)
    ch = reference_channels(veh, track, path, v, fd, mr, vtop)
    res = LapResult("qss", True, "ok", "", lap, ch,
                    stats={"closed": len(path.order) == track.n + 1})
    return energy._add_energy_numpy(res, veh)  # numpy, as before the compiled pass


def _close(a, b, what):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    scale = max(float(np.max(np.abs(b), initial=0.0)), 1.0)
    assert a.shape == b.shape, what
    assert float(np.max(np.abs(a - b), initial=0.0)) <= 1e-12 * scale, what


@pytest.mark.parametrize("load_transfer", [False, True])
@pytest.mark.parametrize("vname", VEHICLES)
@pytest.mark.parametrize("tname", TRACKS)
def test_full_channel_table_equals_the_reference(tname, vname, load_transfer):
    veh = _car(vname, load_transfer)
    track = hybridlap.load_track(tname, ds=1.0 if tname == "paper_800m" else None)
    start = "flying" if track.closed else "standing"
    new = qss.solve(veh, track, start=start)
    ref = _reference(veh, track, start)
    assert new.success and ref.success
    assert new.lap_time == pytest.approx(ref.lap_time, rel=1e-12)
    assert list(new.channels) == list(ref.channels)  # same names, same (file) order
    for name in ref.channels:
        _close(new.channels[name], ref.channels[name], name)
    assert new.channels["gear"].dtype == ref.channels["gear"].dtype
    for key in energy.TOTALS:
        assert new.stats[key] == pytest.approx(ref.stats[key], rel=1e-12, abs=1e-9), key
    # the totals are the lap integrals of the channels (one interval vector for all)
    t, T, closed = new.channels["t"], new.lap_time, new.stats["closed"]
    pb = new.channels["battery_power"]
    used = energy.lap_integral(np.maximum(pb, 0.0), t, T, closed)
    assert new.stats["battery_used_j"] == pytest.approx(used, rel=1e-13, abs=1e-9)
    # a second solve (cornering limits from the cache) is the same lap, bit for bit
    again = qss.solve(veh, track, start=start)
    assert again.lap_time == new.lap_time
    np.testing.assert_array_equal(again.channels["v"], new.channels["v"])


@pytest.mark.parametrize("load_transfer", [False, True])
def test_lap_channels_are_the_same_subset(load_transfer):
    veh = _car("paper", load_transfer)
    track = hybridlap.load_track("paper_800m", ds=1.0)
    full = qss.solve(veh, track)
    lap = qss.solve(veh, track, channels="lap")
    assert set(lap.channels) == set(solver.LAP_CHANNELS)
    assert lap.lap_time == full.lap_time
    for name in solver.LAP_CHANNELS:
        np.testing.assert_array_equal(lap.channels[name], full.channels[name])
    assert "battery_net_j" not in lap.stats and "battery_net_j" in full.stats
    assert lap.stats["top_speed_share"] == full.stats["top_speed_share"]
    # names: lap channels only -> the lap set; any other -> everything
    assert set(qss.solve(veh, track, channels=["v", "t"]).channels) == set(lap.channels)
    assert set(qss.solve(veh, track, channels=("v", "gear")).channels) == set(full.channels)


def test_unknown_channel_is_an_input_error():
    veh = hybridlap.load_vehicle("paper")
    track = hybridlap.load_track("skidpad")
    with pytest.raises(InputError, match="channels: unknown channel 'speed'"):
        qss.solve(veh, track, start="standing", channels=["v", "speed"])
    with pytest.raises(InputError, match="unknown channel 'everything'"):
        qss.solve(veh, track, start="standing", channels="everything")


def test_cornering_limit_cache_follows_the_track_and_the_car():
    veh = _car("paper", False)
    tr = hybridlap.load_track("paper_800m", ds=1.0)
    p1 = solver._path(veh, tr, "flying")
    assert solver._path(veh, tr, "flying") is p1  # reused
    # an equal car (a new object) hits the same entry; another car does not
    assert solver._path(veh.with_({"mass": veh.mass}), tr, "flying") is p1
    heavy = veh.with_({"mass": veh.mass * 1.5, "aero.cl_a": 1.0})
    p2 = solver._path(heavy, tr, "flying")
    assert p2 is not p1
    np.testing.assert_array_equal(p2.vcorner, solver._build_path(heavy, tr, "flying").vcorner)
    # another track of the same name and size is another entry
    tr2 = tr.with_width(1.0)
    assert solver._path(veh, tr2, "flying") is not p1


def test_heading_is_cached_but_returned_as_a_copy():
    tr = hybridlap.load_track("paper_800m", ds=1.0)
    h = tr.heading
    h[:] = 0.0  # a caller's change does not reach the track
    h2 = tr.heading
    assert np.any(h2 != 0.0)
    from qss_reference import _heading

    np.testing.assert_array_equal(h2, _heading(tr))


def test_engine_gear_speed_is_engine_gear_and_engine_speed():
    veh = hybridlap.load_vehicle("paper")
    v = np.linspace(0.0, 40.0, 801)
    g, w = ph.engine_gear_speed(v, 3.0, veh)
    np.testing.assert_array_equal(g, ph.engine_gear(v, 3.0, veh))
    np.testing.assert_array_equal(w, ph.engine_speed(v, 3.0, veh))


def test_cubic_bspline_equals_scipy_and_the_disk_cache_is_exact(tmp_path, monkeypatch):
    from scipy.interpolate import BSpline

    veh = hybridlap.load_vehicle("paper")
    et = ph.engine_tables(veh)
    u = np.concatenate([np.linspace(0.0, et.u_end, 20001), et.spline.t[3:-3]])
    ref = BSpline(et.spline.t, et.spline.c, 3)(u)
    np.testing.assert_allclose(et.spline(u), ref, rtol=0, atol=1e-13 * np.max(np.abs(ref)))
    # a fresh build into an empty cache, then a read of it: identical tables
    monkeypatch.setenv("HYBRIDLAP_CACHE_DIR", str(tmp_path))
    built = ph._engine_tables.__wrapped__(veh, 0.005)
    assert list(tmp_path.glob("engine_tables/*.npz"))
    read = ph._engine_tables.__wrapped__(veh, 0.005)
    for a, b in ((built.force.x, read.force.x), (built.force.y, read.force.y),
                 (built.gear, read.gear), (built.spline.t, read.spline.t),
                 (built.spline.c, read.spline.c)):
        np.testing.assert_array_equal(a, b)
    assert (built.u_end, built.u_max, built.u_launch) == (read.u_end, read.u_max, read.u_launch)
    # switched off: nothing written
    off = tmp_path / "off"
    monkeypatch.setenv("HYBRIDLAP_CACHE_DIR", "")
    assert ph._tables_cache_path(veh, 0.005) is None
    assert not off.exists()


# ------------------------------------------------------------------ the axle solvers
def _bisect(f, lo, hi):
    """The largest x with f(x) <= 0 in [lo, hi] (f(lo) <= 0 < f(hi)), to rounding."""
    for _ in range(2000):
        mid = 0.5 * (lo + hi)
        if not lo < mid < hi:
            break
        if f(mid) <= 0.0:
            lo = mid
        else:
            hi = mid
    return lo


def _param_sets():
    veh = hybridlap.load_vehicle("paper")
    lt = {"chassis.cog_height": 0.3, "driveline.driven_axle": "rear"}
    return [axles.pack(veh.with_(ov)) for ov in (
        lt, {**lt, "driveline.driven_axle": "all", "chassis.brake_balance": 0.62},
        {**lt, "chassis.track_width": 1.2, "chassis.lateral_load_transfer": True,
         "tyre.dmu_x_dfz": -2e-4, "tyre.dmu_y_dfz": -2.5e-4, "tyre.nominal_load": 900.0,
         "aero.cl_a": 2.0, "aero.front_share": 0.4})]


def test_bracketed_solvers_find_the_cold_bisection_roots():
    """The bracket from the estimate finds the root a cold bisection finds (1e-12)."""
    py, nb = axles.backend("python"), axles.backend("numba")
    rng = np.random.default_rng(15)
    for P in _param_sets():
        for k in rng.uniform(-0.15, 0.15, 12):
            q = py.corner_speed2(k, P)
            assert nb.corner_speed2(k, P) == pytest.approx(q, rel=1e-12)
            if math.isfinite(q) and q > 0:
                f = lambda x, k=k, P=P: py.steady_usage(x, k, P) - 1.0  # noqa: E731
                hi = 1.0
                while f(hi) <= 0.0:
                    hi *= 2.0
                assert q == pytest.approx(_bisect(f, 0.0, hi), rel=1e-12)
            v2 = 0.9 * min(q, 900.0)
            fy = P[0] * v2 * abs(k)
            for sign, xmax in ((1.0, 2500.0), (1.0, math.inf), (-1.0, math.inf)):
                x = py.fx_limit(v2, fy, xmax, sign, P)
                assert nb.fx_limit(v2, fy, xmax, sign, P) == pytest.approx(x, rel=1e-12)
                g = lambda z, s=sign, a=v2, b=fy, P=P: py.usage_at(a, b, z, s, P) - 1.0  # noqa: E731
                if x <= 0.0 or x == xmax or g(0.0) > 0.0:
                    continue
                hi = x + 1.0
                while g(hi) <= 0.0:
                    hi *= 2.0
                assert x == pytest.approx(_bisect(g, 0.0, hi), rel=1e-12, abs=1e-9)


# ------------------------------------------------------------------ the point mass's loops
def test_point_mass_closed_form_is_the_axle_split():
    """``axles.point_mass_fx_limit`` is ``fx_map`` of the point mass to rounding."""
    rng = np.random.default_rng(3)
    for vname in VEHICLES:
        veh = _car(vname, False)
        P = axles.pack(veh)
        assert P[axles.PM] == 1.0
        fzmax = axles.total_load(80.0**2, P)
        for _ in range(300):
            v2 = rng.uniform(0.0, 80.0) ** 2
            fy = rng.uniform(0.0, 1.1) * P[axles.MUY] * axles.total_load(v2, P)
            for sign in (1.0, -1.0):
                pm = axles.point_mass_fx_limit(v2, fy, P)
                gen = axles.fx_map(v2, fy, 0.0, sign, P)
                assert pm == pytest.approx(gen, rel=1e-12, abs=1e-12 * fzmax)
                assert axles.backend("numba").point_mass_fx_limit(v2, fy, P) == pm


def _kernel_args(veh, track, start):
    fd, mr = veh.driveline.final_drive, veh.driveline.motor_ratio
    tb = solver._tables(veh)
    pt = solver._pt(veh, fd, mr, tb)
    vtop = qss.qss_top_speed(veh, fd, mr)
    path = solver._path(veh, track, start)
    vs, ve = solver._start_speed(start, veh, fd, path, None, vtop)
    return (path.ds, path.kappa, path.vcorner, vs, ve, tb.gtab, tb.htab, pt), tb, vtop


@pytest.mark.parametrize("tname", ("paper_800m", "skidpad", "brands_hatch", "acceleration_75m"))
@pytest.mark.parametrize("vname", VEHICLES)
def test_point_mass_kernel_equals_the_general_loops(vname, tname):
    """The point mass's own loops against the general loops (the limit solver).

    ``kernel.lap(..., general=True)`` (``qss.start_lap``, the OCP's start): ``fx_limit``
    without load transfer is ``fmin(xmax, fx_map)``, the same operations, so the same
    bits. ``kernel.lap`` and ``kernel.lap_grid`` (``qss.solve``, ``qss.sweep``): the
    closed form ``axles.point_mass_fx_limit`` and a multiply by 1/m, the same physics,
    so the same lap to rounding (1e-12 relative), also for a heavier car with more
    downforce and grip.
    """
    veh = _car(vname, False)
    if tname == "brands_hatch":  # another point mass: heavier, more downforce and grip
        veh = veh.with_({"mass": 1.3 * veh.mass, "aero.cl_a": 2.0 * veh.aero.cl_a + 1.0,
                         "tyre.mu_y": 1.2 * veh.tyre.mu_y})
    track = hybridlap.load_track(tname, ds=1.0 if tname == "paper_800m" else None)
    start = "flying" if track.closed else "standing"
    args, tb, vtop = _kernel_args(veh, track, start)
    fd, mr = veh.driveline.final_drive, veh.driveline.motor_ratio
    pt = args[-1]
    v, t = kernel.lap(*args, tb.consts, vtop, True)
    assert tb.consts[axles.PM] == 1.0
    # the general loops (with the limit solver) on the same car
    v_g, vb2 = np.empty_like(v), np.empty_like(v)
    t_g = kernel._lap(*args[:7], kernel._pcoef(pt), kernel._ccoef(tb.consts), vtop, v_g, vb2)
    assert math.isfinite(t) and t == t_g
    np.testing.assert_array_equal(v, v_g)
    # the closed form's loops (qss.sweep) to rounding
    v_c, vb2 = np.empty_like(v), np.empty_like(v)
    t_c = kernel._pmc_lap(*args[:7], kernel._pcoef(pt), kernel._ccoef(tb.consts), vtop, v_c,
                          vb2)
    assert t_c == pytest.approx(t_g, rel=1e-12)
    np.testing.assert_allclose(v_c, v_g, rtol=1e-12, atol=1e-12 * float(np.max(v_g)))
    assert qss.sweep(veh, track, [fd], [mr], start=start)[0, 0] == t_c
    v_f, t_f = kernel.lap(*args, tb.consts, vtop)  # the default: the closed form
    assert t_f == t_c
    np.testing.assert_array_equal(v_f, v_c)
    assert qss.start_lap(veh, track, start=start).lap_time == t
    fast = qss.solve(veh, track, start=start)
    assert fast.lap_time == t_c
    # and qss.solve's lap is the plain-Python general kernel's (the reference) to rounding
    ref = _reference(veh, track, start)
    assert fast.lap_time == pytest.approx(ref.lap_time, rel=1e-12)


def test_top_speed_cache_per_gearing():
    veh = hybridlap.load_vehicle("paper")
    tb = solver._tables(veh)
    fd, mr = veh.driveline.final_drive, veh.driveline.motor_ratio
    for f, m in ((fd, mr), (1.3 * fd, mr), (fd, 2.0 * mr)):
        cap = ph.speed_cap(f, m, veh)
        cap = solver._CAP_DEFAULT if not math.isfinite(cap) else cap
        fresh = kernel.top_speed(tb.gtab, tb.htab, solver._pt(veh, f, m, tb), tb.consts,
                                 cap, solver._DV_TOP)
        assert qss.qss_top_speed(veh, f, m) == fresh
        assert tb.vtops[(f, m)] == fresh  # and kept
    assert qss.qss_top_speed(veh, 1.3 * fd, mr) != qss.qss_top_speed(veh, fd, mr)


# ------------------------------------------------------------------ the compiled powertrain
#: gearbox, motor and driveline variants of the paper car (every branch of the channel pass)
VARIANTS = {
    "rpm below (paper)": {},
    "rpm centred, rev cap": {"gearbox.shift_band": "centred", "gearbox.rev_cut": "cap"},
    "best below": {"gearbox.shift": "best"},
    "best centred": {"gearbox.shift": "best", "gearbox.shift_band": "centred"},
    "best, rev cap": {"gearbox.shift": "best", "gearbox.rev_cut": "cap"},
    "motor table, no regen": {"motor.table_speed": (500.0, 1500.0, 3000.0, 4500.0, 5000.0),
                              "motor.table_torque": (90.0, 90.0, 70.0, 40.0, 20.0),
                              "driveline.regen": False},
    "load-point shifting, steer drag": {"driveline.load_point_shifting": True,
                                        "chassis.steer_drag": True},
}


@pytest.mark.parametrize("name", list(VARIANTS) + ["fs_combustion"])
def test_compiled_powertrain_equals_physics(name):
    """``hybridlap.powertrain``'s scalar functions give numpy's bits at every point."""
    from hybridlap import powertrain as pw

    veh = hybridlap.load_vehicle("fs_combustion") if name == "fs_combustion" else \
        hybridlap.load_vehicle("paper").with_(VARIANTS[name])
    pk = pw.pack(veh)
    E, M = tuple(pk.E), tuple(pk.M)
    et = ph.engine_tables(veh)
    # shaft speeds across every gear, shift band and the rev cut, and exactly at knots
    u = np.concatenate([np.linspace(0.0, 1.05 * et.u_end, 4001), et.spline.t[3:-3],
                        et.force.x[:-1:97]])
    gear, g = ph.gear_choice(u, veh)
    ng = len(veh.gearbox.ratios)
    s1, s2, s3 = np.empty(ng), np.empty(ng), np.empty(ng)
    got = [pw.gear_force(x, E, pk.ratios, pk.speed, pk.torque, s1, s2, s3) for x in u]
    np.testing.assert_array_equal([q[0] for q in got], gear)
    np.testing.assert_array_equal([q[1] for q in got], g)
    np.testing.assert_array_equal(
        [pw.gear_in_use(x, E, pk.ratios, pk.speed, pk.torque, s1, s2, s3) for x in u], gear)
    np.testing.assert_array_equal([pw.spline(x, pk.knots, pk.coef) for x in u],
                                  et.spline(u))
    w = np.concatenate([np.linspace(0.0, 1.1 * veh.engine.rev_limit, 2001),
                        np.asarray(veh.engine.speed)])
    np.testing.assert_array_equal([pw.interp(x, pk.speed, pk.torque) for x in w],
                                  np.interp(w, veh.engine.speed, veh.engine.torque))
    if veh.motor is not None:
        wm = np.linspace(0.0, 1.2 * veh.motor.speed_zero_torque, 3001)
        if veh.motor.table_speed:
            tm = np.maximum([pw.interp(x, pk.mx, pk.my) for x in wm], 0.0)
            np.testing.assert_array_equal(tm, ph.motor_torque_max(wm, veh.motor))
        else:
            np.testing.assert_array_equal([pw.motor_torque(x, M, False) for x in wm],
                                          ph.motor_torque_max(wm, veh.motor))
            np.testing.assert_array_equal([pw.motor_torque(x, M, True) for x in wm],
                                          ph.motor_regen_torque_max(wm, veh.motor))


@pytest.mark.parametrize("name", list(VARIANTS))
def test_channel_pass_equals_the_reference_on_variants(name):
    """The full channel table on each variant, with and without load transfer.

    Among them the motor's speed cap (the paper car's top speed: the engine holds it),
    a motor table without regeneration, load-point shifting and the steer drag.
    """
    track = hybridlap.load_track("paper_800m", ds=2.0)
    for lt in (False, True):
        veh = hybridlap.load_vehicle("paper").with_(VARIANTS[name])
        veh = axles.with_load_transfer(veh, 0.3) if lt else veh.with_(
            {"chassis.cog_height": 0.0})
        new = qss.solve(veh, track)
        ref = _reference(veh, track, "flying")
        assert new.success and new.lap_time == pytest.approx(ref.lap_time, rel=1e-12)
        assert list(new.channels) == list(ref.channels)
        for ch in ref.channels:
            _close(new.channels[ch], ref.channels[ch], f"{name}, {lt}: {ch}")
        for key in energy.TOTALS:
            assert new.stats[key] == pytest.approx(ref.stats[key], rel=1e-12, abs=1e-9), key
    # the paper car reaches the motor's speed cap on this track (the hold rule runs)
    assert new.stats["top_speed_share"] > 0 or name.startswith("motor table")


@pytest.mark.parametrize("over", [
    {}, {"battery.internal_resistance": 0.05, "battery.aux_power": 500.0},
    {"battery.max_charge_power": 5000.0}, {"driveline.regen": False}, "no battery",
    "fs_combustion"])
def test_compiled_energy_equals_numpy(over):
    """``energy.add_energy`` (one compiled pass) gives the numpy path's bits.

    Channels and totals, on a closed and an open lap, with the charge limit clipping the
    regeneration, a battery with loss and auxiliary load, no regeneration, no battery
    section and no motor.
    """
    if over == "fs_combustion":
        veh = hybridlap.load_vehicle("fs_combustion")
    elif over == "no battery":
        d = hybridlap.load_vehicle("paper").to_dict()
        d.pop("battery", None)
        veh = hybridlap.vehicle_from_dict(d, source="no battery")
    else:
        veh = hybridlap.load_vehicle("paper", over)
    clipped = []
    for tname, start in (("paper_800m", "flying"), ("acceleration_75m", "standing")):
        track = hybridlap.load_track(tname, ds=2.0)
        # (the lap of the car without the charge limit: its regeneration is clipped here)
        lap = qss.solve(veh.with_({"battery.max_charge_power": 42350.0})
                        if veh.battery is not None else veh, track, start=start)
        base = {k: lap.channels[k] for k in solver.LAP_CHANNELS + (
            "engine_force", "motor_force", "brake_force", "motor_share")}
        for stats in ({"closed": lap.stats["closed"]}, {}):  # (an OCP lap has no "closed")
            a = LapResult("qss", True, "ok", "", lap.lap_time,
                          {k: np.array(x) for k, x in base.items()}, stats=dict(stats))
            b = LapResult("qss", True, "ok", "", lap.lap_time,
                          {k: np.array(x) for k, x in base.items()}, stats=dict(stats))
            energy.add_energy(a, veh)
            energy._add_energy_numpy(b, veh)
            assert list(a.channels) == list(b.channels)
            for k in b.channels:
                np.testing.assert_array_equal(a.channels[k], b.channels[k], err_msg=k)
            assert a.stats == b.stats
            clipped.append(a.stats["regen_clipped"])
    assert any(clipped) == (over == {"battery.max_charge_power": 5000.0})


@pytest.mark.parametrize("vname", VEHICLES)
@pytest.mark.parametrize("tname", ("paper_800m", "acceleration_75m", "brands_hatch"))
def test_top_speed_share_is_capped_share(vname, tname):
    """The share at the speed cap (compiled steps, numpy's sum) is ``capped_share``'s."""
    from hybridlap.result import capped_share

    veh = hybridlap.load_vehicle(vname)
    track = hybridlap.load_track(tname)
    start = "flying" if track.closed else "standing"
    for fd in (1.0, 2.0, 3.145):  # short gearings spend most of the lap at the cap
        res = qss.solve(veh.with_({"driveline.final_drive": fd}), track, start=start,
                        channels="lap")
        share = capped_share(res.channels["s"], res.channels["v"], res.stats["vtop_mps"],
                             track.length)
        assert res.stats["top_speed_share"] == share
