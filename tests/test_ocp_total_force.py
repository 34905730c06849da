"""The OCP with one longitudinal force per node (``SolverOptions.total_force``).

Without an energy budget the split between engine, motor and brakes does not change the
lap, so the NLP can carry the tyre's longitudinal force alone, below the engine's and the
motor's envelopes together, and split it after the solve (``ocp.model.split_forces``).
Claims:

- the split gives back the force exactly, inside every limit, the motor first (in drive
  up to its envelope, in braking up to its regeneration limit);
- the lap is the lap of the split model (the same optimum without the split's tie-break),
  from a smaller NLP (two controls per node instead of four);
- at no node does its engine drive while the motor regenerates, and its channels are
  those of the split;
- it is on by default at fixed ratios (``None``, "auto"), and off with a free ratio or
  the energy block;
- on a capped arc (the car held at its motor's speed limit) the force does not ring
  between nodes, so that the node-wise split gives the split model's energy totals
  (decision 0012; before the caps' approach rows, one force reported 2.7 times the
  split model's fuel on the acceleration run: decision 0011).
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from conftest import oval
from hybridlap.ocp.budget import lps_energy
from hybridlap.ocp.model import split_forces

import hybridlap
from hybridlap import ocp
from hybridlap import physics as ph
from hybridlap.axles import without_load_transfer

SAME_LAP = 1e-5  #: relative; the split model's tie-break is 1e-3 of a lap-time objective


@functools.cache
def _veh() -> hybridlap.Vehicle:
    return without_load_transfer(hybridlap.load_vehicle("paper"))


@functools.cache
def _solve(name: str, total: bool) -> hybridlap.LapResult:
    tr = oval(ds=2.0) if name == "oval" else hybridlap.load_track(name).resample(4.0)
    r = ocp.solve(_veh(), tr, ds=None, options=ocp.SolverOptions(total_force=total))
    assert r.success, (r.status, r.message)
    return r


def test_split_gives_back_the_force_inside_the_limits_motor_first():
    veh = _veh()
    fd, mr = veh.driveline.final_drive, veh.driveline.motor_ratio
    rng = np.random.default_rng(3)
    v = rng.uniform(0.0, 40.0, 4000)
    fe_max = ph.engine_force_max(v, fd, veh)
    drive = ph.motor_force_max(v, fd, mr, veh)
    regen = ph.regen_force_max(v, fd, mr, veh)
    share = rng.uniform(-1.0, 1.0, v.size)  # inside the drive envelope and past regen
    fx = np.where(share > 0, share * (fe_max + drive), share * (regen + 3000.0))
    fx[:50] = 0.0
    e, fm, fb = split_forces(veh, v, fx, fd, mr)
    np.testing.assert_allclose(e * fe_max + fm - fb, fx, rtol=1e-12, atol=1e-9)
    assert np.all((e >= 0.0) & (e <= 1.0 + 1e-12)) and np.all(fb >= 0.0)
    assert np.all((fm >= -regen) & (fm <= drive))
    # the engine drives only what the motor cannot; the brakes brake only past regeneration
    assert np.all(fm[e > 0] == drive[e > 0]) and np.any(e > 0)
    assert np.all(fm[fb > 0] == -regen[fb > 0]) and np.any(fb > 0)
    assert np.all(e[fx <= 0] == 0.0) and np.all(fb[fx >= 0] == 0.0)


def test_split_without_a_motor_is_engine_and_brakes():
    veh = hybridlap.load_vehicle("fs_combustion")
    fd = veh.driveline.final_drive
    v = np.linspace(1.0, 30.0, 50)
    fe_max = ph.engine_force_max(v, fd, veh)
    fx = np.where(v > 15, 0.5 * fe_max, -2000.0)
    e, fm, fb = split_forces(veh, v, fx, fd, veh.driveline.motor_ratio)
    assert np.all(fm == 0.0)
    np.testing.assert_allclose(e * fe_max - fb, fx, rtol=1e-12)


@pytest.mark.parametrize("name", ["oval", "paper_800m"])
def test_one_force_gives_the_lap_of_the_split_model(name):
    one, split = _solve(name, True), _solve(name, False)
    assert one.stats["total_force"] is True and split.stats["total_force"] is False
    assert one.lap_time == pytest.approx(split.lap_time, rel=SAME_LAP)
    ch = one.channels
    # the motor first: at no node does the engine drive while the motor regenerates (an
    # interval can still switch between the two: ocp.budget.lps_energy counts those)
    assert np.all(np.minimum(ch["engine_force"], np.maximum(-ch["motor_force"], 0)) == 0)
    assert np.isfinite(lps_energy(one, True))
    fx = ch["engine_force"] + ch["motor_force"] - ch["brake_force"]
    # the reported longitudinal acceleration follows from the split's forces
    r = hybridlap.axles.backend("numpy").path_resistance(
        ch["v"] ** 2, _veh().mass * ch["ay"], hybridlap.axles.pack(_veh()))
    np.testing.assert_allclose(ch["ax"], (fx - r) / _veh().mass, rtol=1e-9, atol=1e-9)
    assert np.max(ch["ellipse"]) <= 1.0 + 1e-6
    # the energy totals are made from the split (hybridlap.energy.add_energy)
    assert one.stats["fuel_energy_j"] > 0 and np.isfinite(one.stats["motor_energy_j"])


def test_one_force_nlp_has_two_controls_per_node():
    veh, tr = _veh(), oval(ds=2.0)
    one = ocp.OCPProblem(veh, tr.n, tr.closed, options=ocp.SolverOptions(total_force=True))
    split = ocp.OCPProblem(veh, tr.n, tr.closed, options=ocp.SolverOptions(total_force=False))
    assert one.model.n_controls == 2 and split.model.n_controls == 4
    assert split.opti.nx - one.opti.nx == 2 * tr.n
    assert one.opti.ng < split.opti.ng


def test_auto_by_default_one_force_at_fixed_ratios_only():
    o = ocp.SolverOptions()
    assert o.total_force is None
    assert o == ocp.SolverOptions.from_dict({"total_force": "auto"})
    assert o.uses("total_force") and not o.uses("total_force", energy=True)
    assert not ocp.SolverOptions(total_force=False).uses("total_force")
    assert not ocp.SolverOptions(total_force=True).uses("total_force", energy=True)
    assert o.resolved(False).total_force is True and o.resolved(True).total_force is False
    # the speed caps' approach rows (decision 0012): on without the energy block
    assert o.cap_rows is None and o.uses("cap_rows") and not o.uses("cap_rows", energy=True)
    assert o.resolved(True).cap_rows is False and o.resolved(False).cap_rows is True
    with pytest.raises(hybridlap.InputError, match="total_force"):
        ocp.SolverOptions(total_force="yes")
    tr = hybridlap.load_track("skidpad")
    split = ocp.solve(_veh(), tr, ds=1.0, width=False,
                      options=ocp.SolverOptions(total_force=False))
    assert split.stats["total_force"] is False
    fixed = ocp.solve(_veh(), tr, ds=1.0, width=False)
    free = ocp.solve(_veh(), tr, ds=1.0, width=False, free=("driveline.final_drive",))
    assert fixed.success and free.success, (fixed.status, free.status)
    assert fixed.stats["total_force"] is True and free.stats["total_force"] is False
    # the caps' approach rows likewise: at fixed ratios only (decision 0012)
    assert fixed.stats["cap_rows"] is True and free.stats["cap_rows"] is False
    from hybridlap.ocp.solver import options_for

    assert options_for(o, ()) is o
    both = options_for(o, ("driveline.final_drive",))
    assert both.total_force is False and both.cap_rows is False
    given = ocp.SolverOptions(total_force=True, cap_rows=True)
    assert options_for(given, ("driveline.final_drive",)) == given  # as given


def test_one_force_without_an_engine_is_the_split_models_lap():
    """A motor-only car: the drive rows bound F_x by the motor's envelope alone."""
    d = _veh().to_dict()
    d.pop("engine")
    d.pop("gearbox", None)
    ev = hybridlap.vehicle_from_dict(d, source="motor only")
    tr = oval(ds=4.0)
    laps = [ocp.solve(ev, tr, ds=None, options=ocp.SolverOptions(total_force=tf))
            for tf in (True, False)]
    assert all(r.success for r in laps), [r.status for r in laps]
    assert laps[0].lap_time == pytest.approx(laps[1].lap_time, rel=SAME_LAP)
    assert np.all(laps[0].channels["engine_force"] == 0.0)
    assert laps[0].stats["fuel_energy_j"] == 0.0


@functools.cache
def _capped(name: str, total: bool) -> hybridlap.LapResult:
    """The paper car at its own gearing, held at the motor's speed limit (10.66 m/s)."""
    if name == "acceleration_75m":
        tr, kw = hybridlap.load_track(name).resample(1.0), {"start": "standing"}
    else:
        tr, kw = hybridlap.load_track(name).resample(4.0), {}
    r = ocp.solve(_veh(), tr, ds=None, options=ocp.SolverOptions(total_force=total), **kw)
    assert r.success, (r.status, r.message)
    return r


@pytest.mark.parametrize("name", ["acceleration_75m", "paper_800m"])
def test_capped_arc_holds_the_force_and_the_split_models_energy(name):
    """Decision 0012. Without the caps' approach rows the one-force lap's force swung
    between -1212 and +1549 N from node to node on the acceleration run (fuel 209 kJ
    against 78 kJ), and between -34 and +372 N on ``paper_800m`` (461 against 431 kJ)."""
    assert ocp.model.CAP_APPROACH > 0.5  # the trapezoid's step of the approach rings below
    vcap = ph.motor_speed_cap(_veh().driveline.final_drive, _veh().driveline.motor_ratio,
                              _veh())
    one, split = _capped(name, True), _capped(name, False)
    assert one.lap_time == pytest.approx(split.lap_time, rel=1e-7)
    for r in (one, split):
        ch = r.channels
        capped = ch["v"] > vcap * (1 - 1e-6)
        assert np.count_nonzero(capped) > 0.5 * capped.size, "the case: a capped lap"
        fx = ch["engine_force"] + ch["motor_force"] - ch["brake_force"]
        both = capped[1:] & capped[:-1]
        # neighbours on the capped arc: the same force, to 1 % of the resistance there
        assert np.max(np.abs(np.diff(fx)[both])) < 0.01 * np.median(fx[capped])
    # the node-wise split of one force now gives the split model's energy
    assert one.stats["fuel_energy_j"] == pytest.approx(split.stats["fuel_energy_j"], rel=1e-3)
    assert one.stats["battery_net_j"] == pytest.approx(split.stats["battery_net_j"],
                                                       rel=2e-2, abs=50.0)


def test_without_the_cap_rows_the_force_rings_on_the_capped_arc():
    """The check above can fail: ``cap_rows=False`` gives back the ringing force."""
    tr = hybridlap.load_track("acceleration_75m").resample(1.0)
    r = ocp.solve(_veh(), tr, ds=None, start="standing",
                  options=ocp.SolverOptions(total_force=True, cap_rows=False))
    assert r.success, (r.status, r.message)
    ch = r.channels
    fx = ch["engine_force"] + ch["motor_force"] - ch["brake_force"]
    capped = ch["v"] > 0.999 * ch["v"].max()
    assert np.max(np.abs(np.diff(fx)[capped[1:] & capped[:-1]])) > 500.0  # N
    assert r.stats["battery_regen_j"] > 1e4  # J: spurious regeneration on the arc
    assert r.lap_time < _capped("acceleration_75m", True).lap_time  # the rows cost time
