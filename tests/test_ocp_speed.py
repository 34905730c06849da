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


# ---------------------------------------------------------------- spline_taylor
def _solver_functions(prob: ocp.OCPProblem) -> tuple[ca.Function, ...]:
    s = prob.ipopt_solver()
    return tuple(s.get_function(n) for n in ("nlp_jac_g", "nlp_grad_f", "nlp_hess_l"))


@pytest.mark.parametrize("simple_bounds,total_force", [(False, False), (True, False),
                                                        (True, True)])
def test_spline_taylor_derivatives_are_casadi_s_own(simple_bounds, total_force):
    """The Jacobian, gradient and Hessian Ipopt gets, with and without the Taylor data.

    The same values to rounding, at a point off the optimum with random multipliers, and
    for the split model the same sparsity; with simple bounds, CasADi's compaction of the
    cached functions. (With one force the Hessian of the call nodes has fewer structural
    entries: entries the Taylor form keeps are zeros there.)
    """
    veh = hybridlap.load_vehicle("paper").with_({"driveline.final_drive": 1.8})
    tr = hybridlap.load_track("paper_800m").resample(8.0)
    g = qss.solve(veh, tr)
    probs = {}
    for taylor in (False, True):
        opts = ocp.SolverOptions(spline_taylor=taylor, simple_bounds=simple_bounds,
                                 total_force=total_force, max_iter=5)
        prob = ocp.OCPProblem(veh, tr.n, tr.closed, "trapezoidal", opts)
        r = prob.solve(tr, 1.8, 1.0, g)
        assert r.stats["spline_taylor"] is taylor
        probs[taylor] = prob
    o = probs[True].opti
    rng = np.random.default_rng(1)
    at = o.debug.initial()  # the last iterate (OCPProblem leaves it as the initial point)
    x = np.asarray(o.debug.value(o.x, at)).ravel() * (1 + 1e-2 * rng.standard_normal(o.nx))
    p = np.asarray(o.debug.value(o.p, at)).ravel()
    a, b = _solver_functions(probs[False]), _solver_functions(probs[True])
    assert "taylor" not in str(a[2]) and "taylor" in str(b[2].find_functions())
    ng = a[0].size1_out(0)
    args = ([x, p], [x, p], [x, p, 1.0, rng.standard_normal(ng)])
    for fa, fb, arg in zip(a, b, args, strict=True):
        for ya, yb in zip(fa.call(arg), fb.call(arg), strict=True):
            if not total_force:
                assert ya.sparsity() == yb.sparsity()
            else:  # the Taylor form's pattern holds the call nodes'
                assert ya.nnz() <= yb.nnz() and ya.shape == yb.shape
            ya, yb = np.asarray(ya.full()), np.asarray(yb.full())
            assert np.max(np.abs(ya - yb)) <= 1e-12 * max(1.0, np.max(np.abs(ya)))


def test_spline_taylor_solve_is_the_lap_of_the_call_nodes():
    veh = hybridlap.load_vehicle("paper")
    tr = hybridlap.load_track("paper_800m").resample(8.0)
    # the cold path takes the same steps: the derivatives differ by rounding only
    cold = dict(simple_bounds=False, warm_start=False)
    new = _solve(veh, tr, spline_taylor=True, **cold)
    old = _solve(veh, tr, spline_taylor=False, **cold)
    assert new.success and old.success, (new.status, old.status)
    assert new.stats["spline_taylor"] and not old.stats["spline_taylor"]
    assert new.lap_time == pytest.approx(old.lap_time, rel=1e-9)
    assert new.stats["iterations"] == old.stats["iterations"]
    for ch in ("engine_force", "v", "motor_force"):
        np.testing.assert_allclose(new.channels[ch], old.channels[ch], rtol=0,
                                   atol=1e-6 * np.max(np.abs(old.channels[ch])))
    # the defaults: simple bounds, warm starts, the Taylor data
    dflt = _solve(veh, tr)
    assert dflt.success and dflt.stats["spline_taylor"]
    assert dflt.lap_time == pytest.approx(old.lap_time, rel=SAME_LAP)


def test_spline_taylor_option_auto_and_its_conflicts():
    o = ocp.SolverOptions()
    assert o.spline_taylor is None
    assert o.uses("spline_taylor") and not o.uses("spline_taylor", energy=True)
    assert not ocp.SolverOptions(spline_pieces=True).uses("spline_taylor")
    assert ocp.SolverOptions(spline_taylor="auto").spline_taylor is None
    assert ocp.SolverOptions().resolved(energy=True).spline_taylor is False
    assert ocp.SolverOptions().resolved(energy=False).spline_taylor is True
    with pytest.raises(InputError) as exc:
        ocp.SolverOptions(spline_taylor=True, spline_pieces=True)
    assert "spline_taylor" in str(exc.value) and "spline_pieces" in str(exc.value)
    with pytest.raises(InputError):
        ocp.SolverOptions(spline_taylor="yes")
    veh = hybridlap.load_vehicle("paper")
    assert ocp.ProblemKey.of(veh, 50, True) != ocp.ProblemKey.of(
        veh, 50, True, options=ocp.SolverOptions(spline_taylor=False))


def test_spline_taylor_with_radau_and_the_energy_block():
    veh = hybridlap.load_vehicle("paper").with_({"driveline.final_drive": 2.0})
    tr = hybridlap.load_track("paper_800m").resample(8.0)
    laps = [ocp.solve(veh, tr, ds=None, transcription="radau", recover=False,
                      options=ocp.SolverOptions(spline_taylor=t)) for t in (False, True)]
    assert all(r.success for r in laps), [r.status for r in laps]
    assert laps[1].lap_time == pytest.approx(laps[0].lap_time, rel=1e-9)
    # explicitly on with the energy block: a converged lap at the budget
    e = ocp.solve(veh, tr, ds=None, battery_budget=30e3, recover=False,
                  options=ocp.SolverOptions(spline_taylor=True))
    assert e.success, e.status
    assert e.stats["spline_taylor"] is True
    assert e.stats["battery_net_j"] <= 30e3 * (1 + 1e-6)
    # and off by default there
    d = ocp.solve(veh, tr, ds=None, battery_budget=30e3, recover=False)
    assert d.success and d.stats["spline_taylor"] is False
    assert e.lap_time == pytest.approx(d.lap_time, rel=1e-3)
