"""The OCP speed options of issue 15 give the laps of the default path.

- the engine envelope evaluated as SX polynomial pieces (``SolverOptions.spline_pieces``)
  is the physics' B-spline, in value and in its first two derivatives;
- a real solve with ``spline_pieces=True`` and with the default end on the same lap
  within 1e-4;
- the option is validated; a failure under it is still a failure.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from conftest import oval
from hybridlap.ocp.model import engine_force_max

import hybridlap
from hybridlap import ocp, qss
from hybridlap import physics as ph
from hybridlap.errors import InputError

SAME_LAP = 1e-4  #: issue 15: every lap within 1e-4 of the earlier Ipopt lap


def _functions(veh: hybridlap.Vehicle, pieces: bool) -> ca.Function:
    v, fd = ca.SX.sym("v"), ca.SX.sym("fd")
    f = engine_force_max(v, fd, veh, pieces)
    return ca.Function("f", [v, fd], [f, ca.gradient(f, v), ca.hessian(f, v)[0]])


@pytest.mark.parametrize("name", ["paper", "fs_combustion"])
def test_spline_pieces_equal_the_physics_b_spline_and_its_derivatives(name):
    veh = hybridlap.load_vehicle(name)
    new, old = _functions(veh, True), _functions(veh, False)
    et = ph.engine_tables(veh)
    # below 0, across every knot, at and past the end of the spline; two final drives
    v = np.concatenate([[-1.0, 0.0], np.linspace(0.0, et.u_end * 1.1, 7001), [et.u_end]])
    for fd in (1.0, 1.7):
        a = [np.asarray(x).ravel() for x in new(v.reshape(1, -1) / fd, fd)]
        b = [np.asarray(x).ravel() for x in old(v.reshape(1, -1) / fd, fd)]
        for x, y in zip(a, b, strict=True):
            scale = np.max(np.abs(y))
            assert scale > 0
            # the second derivative jumps at knots (a cubic spline is only C2): compare
            # away from the two sides' rounding, everywhere else to 1e-9 of its range
            assert np.max(np.abs(x - y)) <= 1e-9 * scale
    np.testing.assert_allclose(np.asarray(new(v.reshape(1, -1), 1.0)[0]).ravel(),
                               ph.engine_force_max(v, 1.0, veh), rtol=0, atol=1e-8)


def test_spline_pieces_option_is_validated_and_in_the_problem_key():
    with pytest.raises(InputError) as exc:
        ocp.SolverOptions(spline_pieces="yes")
    assert "spline_pieces" in str(exc.value)
    with pytest.raises(InputError):
        ocp.SolverOptions.from_dict({"spline_pieces": 1})
    assert ocp.SolverOptions().spline_pieces is False
    veh = hybridlap.load_vehicle("paper")
    a = ocp.ProblemKey.of(veh, 50, True)
    b = ocp.ProblemKey.of(veh, 50, True, options=ocp.SolverOptions(spline_pieces=True))
    assert a != b


def _solve(veh: hybridlap.Vehicle, tr: hybridlap.Track, **kw: object) -> hybridlap.LapResult:
    opts = ocp.SolverOptions(**kw)
    g = qss.solve(veh, tr)
    fd, mr = veh.driveline.final_drive, veh.driveline.motor_ratio
    return ocp.OCPProblem(veh, tr.n, tr.closed, "trapezoidal", opts).solve(tr, fd, mr, g)


def test_spline_pieces_give_the_lap_of_the_default_path():
    veh = hybridlap.load_vehicle("paper")  # with load transfer: the per-axle ellipses
    tr = hybridlap.load_track("paper_800m").resample(8.0)
    new = _solve(veh, tr, spline_pieces=True)
    old = _solve(veh, tr)
    assert new.success and old.success, (new.status, old.status)
    assert new.lap_time == pytest.approx(old.lap_time, rel=SAME_LAP)
    centre = qss.solve(veh, tr)
    assert new.lap_time <= centre.lap_time * (1 + 1e-9)


@pytest.mark.slow
def test_spline_pieces_on_the_oval_with_free_ratios_match_the_default_path():
    veh = hybridlap.load_vehicle("paper")
    tr = oval(ds=4.0)
    both = ("driveline.final_drive", "driveline.motor_ratio")
    kw = dict(free=both, ds=None, recover=False)
    new = ocp.solve(veh, tr, options=ocp.SolverOptions(spline_pieces=True), **kw)
    old = ocp.solve(veh, tr, **kw)
    assert new.success and old.success, (new.status, old.status)
    assert new.lap_time == pytest.approx(old.lap_time, rel=SAME_LAP)


def test_a_failure_with_spline_pieces_is_a_failure_with_no_lap():
    veh = hybridlap.load_vehicle("paper")
    tr = hybridlap.load_track("paper_800m").resample(8.0)
    r = _solve(veh, tr, max_iter=3, spline_pieces=True)
    assert r.success is False
    assert math.isnan(r.lap_time)
    assert "not converge" in r.message
    r2 = ocp.solve(veh, tr, ds=None, recover=False,
                   options=ocp.SolverOptions(max_iter=3, spline_pieces=True))
    assert r2.success is False and math.isnan(r2.lap_time)
