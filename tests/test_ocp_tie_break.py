"""The OCP's tie-break of the engine/motor split (``SolverOptions.split_tie_break``).

Without an energy budget the split is free wherever it does not change the lap (part load,
the car held at a speed limit), and the OCP breaks the tie with a small cost. Claims:

- the option is checked (one of ``engine_use``, ``motor_idle``) and is part of the built
  problem's key;
- ``engine_use`` (the default, convex) and ``motor_idle`` (the non-convex term used before)
  give the same lap;
- ``engine_use`` charges the battery through the engine (``ocp.budget.lps_energy``) less
  than ``motor_idle``: not at all on the skidpad, less on ``paper_800m`` at the bundled
  gearing, where the car spends most of the lap at the motor's speed limit.
"""

from __future__ import annotations

import functools

import pytest
from hybridlap.ocp.budget import lps_energy

import hybridlap
from hybridlap import ocp
from hybridlap.axles import without_load_transfer

SAME_LAP = 1e-5  #: relative; the two costs are 1e-3 and 1e-2 of a lap-time objective near 1


@functools.cache
def _solve(name: str, tie_break: str) -> hybridlap.LapResult:
    tr = hybridlap.load_track(name).resample(4.0)
    veh = without_load_transfer(hybridlap.load_vehicle("paper"))
    # the tie-break is a term of the split model (with one force the split is chosen
    # after the solve: tests/test_ocp_total_force.py)
    r = ocp.solve(veh, tr, ds=None, options=ocp.SolverOptions(split_tie_break=tie_break,
                                                              total_force=False))
    assert r.success, (r.status, r.message)
    return r


def test_tie_break_option_is_checked_and_in_the_problem_key():
    with pytest.raises(hybridlap.InputError, match="split_tie_break"):
        ocp.SolverOptions(split_tie_break="fuel")
    assert ocp.SolverOptions().split_tie_break == "engine_use"
    a = ocp.SolverOptions().build_key()
    b = ocp.SolverOptions(split_tie_break="motor_idle").build_key()
    assert a != b


@pytest.mark.parametrize("name", ["skidpad", "paper_800m"])
def test_engine_use_gives_the_lap_of_motor_idle_with_less_charging_through_the_engine(name):
    new, old = _solve(name, "engine_use"), _solve(name, "motor_idle")
    assert new.lap_time == pytest.approx(old.lap_time, rel=SAME_LAP)
    closed = hybridlap.load_track(name).closed
    e_new, e_old = lps_energy(new, closed), lps_energy(old, closed)
    assert e_old > 10.0  # J: the old term leaves some, so the comparison can fail
    if name == "skidpad":
        assert e_new <= 1.0
    else:
        assert e_new < 0.1 * e_old
