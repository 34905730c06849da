"""fatrop on the stage-wise trapezoidal lap (:class:`ocp.stagewise.StagewiseProblem`, issue 15).

Claims:

- the stage-wise NLP (:class:`ocp.stagewise.StagewiseProblem`) is the same discretisation
  as :class:`ocp.OCPProblem`: Ipopt on both gives the same lap;
- its layout is the one fatrop's CasADi interface accepts (the solver is created, which
  checks the Jacobian's block structure) and its Lagrangian Hessian is block-diagonal by
  stage (fatrop keeps only those blocks);
- with one longitudinal force per node (``SolverOptions.total_force``) fatrop converges
  to Ipopt's lap; a fatrop run is honest: converged, its lap equals Ipopt's within 1e-4;
  not converged (on the split model, at Ipopt's tolerance, it stops with
  ``StopAtTinyStep``: docs/ocp_speed.md), ``success`` False, a NaN lap and fatrop's flag
  as the status; an option fatrop rejects is a failed solve too, never a lap.
"""

from __future__ import annotations

import functools
import math

import casadi as ca
import numpy as np
import pytest
from conftest import oval
from hybridlap.ocp.stagewise import FATROP_FLAGS, StagewiseProblem

import hybridlap
from hybridlap import Track, ocp, qss
from hybridlap.axles import without_load_transfer

SAME_LAP = 1e-4  #: fatrop vs Ipopt (issue 15)
SAME_NLP = 1e-6  #: Ipopt on the stage-wise NLP vs Ipopt on OCPProblem (same scheme)
FIXED = {"driveline.final_drive": 1.8, "driveline.motor_ratio": 1.0}


@functools.cache
def _veh() -> hybridlap.Vehicle:
    return without_load_transfer(hybridlap.load_vehicle("paper", FIXED))


@functools.cache
def _oval() -> Track:
    return oval(ds=4.0)


def _guess(tr: Track) -> hybridlap.LapResult:
    g = qss.solve(_veh(), tr)
    assert g.success
    return g


@functools.cache
def _ipopt_lap() -> hybridlap.LapResult:
    tr = _oval()
    # Ipopt as the stage-wise NLP runs it: bounds as constraints, a cold start
    opts = ocp.SolverOptions(simple_bounds=False, warm_start=False)
    prob = ocp.OCPProblem(_veh(), tr.n, True, options=opts)
    return prob.solve(tr, 1.8, 1.0, _guess(tr))


@pytest.mark.slow  # two Ipopt solves of the oval: minutes on a loaded 2-core machine
def test_stagewise_nlp_is_the_same_discretisation_as_ocpproblem():
    tr = _oval()
    ref = _ipopt_lap()
    prob = StagewiseProblem(_veh(), tr.n, True, solver="ipopt")
    res = prob.solve(tr, 1.8, 1.0, _guess(tr))
    assert ref.success and res.success, (ref.status, res.status)
    assert res.lap_time == pytest.approx(ref.lap_time, rel=SAME_NLP)
    assert np.allclose(res.channels["v"], ref.channels["v"], rtol=1e-4, atol=1e-3)
    assert res.stats["max_violation"] < 1e-6


@pytest.mark.parametrize("closed", [True, False])
def test_stagewise_layout_is_fatrop_s(closed):
    prob = StagewiseProblem(_veh(), 24, closed, solver="fatrop")  # creation checks blocks
    st = prob.structure
    assert st["N"] == 23 and len(st["nx"]) == len(st["nu"]) == len(st["ng"]) == 24
    assert sum(st["nx"]) + sum(st["nu"]) == prob.nw
    nlp = prob._nlp
    lam = ca.MX.sym("lam", nlp["g"].numel())
    hess = ca.hessian(nlp["f"] + ca.dot(lam, nlp["g"]), nlp["x"])[0].sparsity()
    block = np.concatenate([np.full(a + b, k) for k, (a, b) in
                            enumerate(zip(st["nx"], st["nu"], strict=True))])
    rows, cols = hess.get_triplet()
    assert len(rows) > 0
    assert np.all(block[np.array(rows)] == block[np.array(cols)])


@pytest.mark.parametrize("total_force", [True, False])
def test_fatrop_lap_equals_ipopt_or_is_reported_as_failure(total_force):
    """With one longitudinal force (``total_force=True``) fatrop converges to
    Ipopt's lap (7.5e-8 here); on the split model it stops short (the either-or)."""
    tr = _oval()
    ref = _ipopt_lap()
    prob = StagewiseProblem(_veh(), tr.n, True, solver="fatrop",
                            options=ocp.SolverOptions(total_force=total_force))
    res = prob.solve(tr, 1.8, 1.0, _guess(tr))
    assert res.stats["solver"] == "fatrop"
    if total_force:
        assert res.success, res.status
        assert res.lap_time == pytest.approx(ref.lap_time, rel=SAME_NLP)
    if res.success:
        assert res.lap_time == pytest.approx(ref.lap_time, rel=SAME_LAP)
    else:
        assert math.isnan(res.lap_time)
        assert res.status in FATROP_FLAGS
        assert "not valid" in res.message
        # where it stopped (diagnostics), near the Ipopt lap
        assert res.stats["unconverged_lap_time_s"] == pytest.approx(ref.lap_time, rel=1e-2)


def test_fatrop_iteration_cap_is_a_failure_with_nan_lap():
    tr = _oval()
    opts = ocp.SolverOptions(max_iter=3)
    res = StagewiseProblem(_veh(), tr.n, True, opts).solve(tr, 1.8, 1.0, _guess(tr))
    assert not res.success
    assert math.isnan(res.lap_time)
    assert res.status == "MaxIterExceeded"
    assert res.stats["iterations"] <= 4  # fatrop counts iteration 0


def test_rejected_fatrop_option_is_a_failed_solve():
    tr = _oval()
    prob = StagewiseProblem(_veh(), tr.n, True, fatrop_options={"no_such_option": 1.0})
    res = prob.solve(tr, 1.8, 1.0, _guess(tr))
    assert not res.success and math.isnan(res.lap_time)
    assert "no_such_option" in res.status


def test_stagewise_problem_checks_its_arguments():
    with pytest.raises(ValueError, match="solver"):
        StagewiseProblem(_veh(), 20, True, solver="snopt")
    prob = StagewiseProblem(_veh(), 20, True, solver="ipopt")
    with pytest.raises(ValueError, match="energy"):
        prob.solve(_oval(), 1.8, 1.0, _guess(_oval()), battery_budget=1e5)
