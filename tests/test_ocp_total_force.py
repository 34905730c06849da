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
- it is off by default (where the force chatters between nodes at a speed cap, the
  node-wise split reports spurious regeneration: docs/decisions/0011); ``None``
  ("auto") means one force at fixed ratios, the split model with a free ratio or the
  energy block.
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


def test_off_by_default_and_none_means_one_force_at_fixed_ratios_only():
    assert ocp.SolverOptions().total_force is False
    assert not ocp.SolverOptions().uses("total_force")
    o = ocp.SolverOptions(total_force=None)
    assert o == ocp.SolverOptions.from_dict({"total_force": "auto"})
    assert o.uses("total_force") and not o.uses("total_force", energy=True)
    assert not ocp.SolverOptions(total_force=True).uses("total_force", energy=True)
    assert o.resolved(False).total_force is True and o.resolved(True).total_force is False
    with pytest.raises(hybridlap.InputError, match="total_force"):
        ocp.SolverOptions(total_force="yes")
    tr = hybridlap.load_track("skidpad")
    assert ocp.solve(_veh(), tr, ds=1.0, width=False).stats["total_force"] is False
    fixed = ocp.solve(_veh(), tr, ds=1.0, width=False, options=o)
    free = ocp.solve(_veh(), tr, ds=1.0, width=False, free=("driveline.final_drive",),
                     options=o)
    assert fixed.success and free.success, (fixed.status, free.status)
    assert fixed.stats["total_force"] is True and free.stats["total_force"] is False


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
