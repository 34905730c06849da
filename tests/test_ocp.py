"""The OCP against QSS and against itself, with real Ipopt solves.

Un-marked tests (CI) use coarse meshes where the claim allows (2-4 m on paper_800m, an
oval of the conftest at 2 m); the 1 m paper_800m cases and the joint optima on the long
circuits are marked ``slow``.

Claims (issue 4):

- zero-width OCP and QSS agree within 0.3 % at 1 m spacing, and the gap shrinks as the
  mesh is refined;
- with the track's width the OCP lap is never slower than the QSS centreline lap;
- the joint optimum (free final drive and motor ratio) is never worse than the best point
  of a QSS grid inside the same bounds;
- QSS run along the OCP's own path (its own path curvature, DESIGN.md) reproduces the
  OCP lap within 0.5 %;
- infeasible input fails with ``success=False``, a clear status and no lap time;
- trapezoidal and Radau agree; build-once/re-solve equals a fresh build;
- the result carries n, xi, x, y, psi; t integrates ds/v along the path; the racing line
  stays inside the edges minus half the car's width.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from conftest import oval

import hybridlap
from hybridlap import Track, ocp, qss
from hybridlap.axles import without_load_transfer

AGREE = 3e-3  #: zero-width OCP vs QSS at 1 m (issue 4)
ALONG_PATH = 5e-3  #: QSS along the OCP path vs the OCP (issue 4)
METHODS_AGREE = 2e-3  #: trapezoidal vs Radau on the same mesh (stated here)
BOTH = ("driveline.final_drive", "driveline.motor_ratio")


# ------------------------------------------------------------------ shared solves
@functools.cache
def _veh(**ov: float) -> hybridlap.Vehicle:
    """The paper's point mass (the axle model's OCP: tests/test_load_transfer.py)."""
    return without_load_transfer(hybridlap.load_vehicle("paper", ov or None))


@functools.cache
def _track(name: str, ds: float) -> Track:
    """A bundled circuit resampled at ``ds`` (m), the mesh both solvers use."""
    return hybridlap.load_track(name).resample(ds)


@functools.cache
def _oval() -> Track:
    return oval(ds=2.0)


@functools.cache
def _ocp(name: str, ds: float, width: bool = True, transcription: str = "trapezoidal",
         free: tuple[str, ...] = ()) -> hybridlap.LapResult:
    tr = _oval() if name == "oval" else _track(name, ds)
    tm = ocp.Radau(int(transcription[5:])) if transcription.startswith("radau") \
        else transcription
    return ocp.solve(_veh(), tr, width=width, ds=None, transcription=tm, free=free)


@functools.cache
def _qss(name: str, ds: float, fd: float | None = None,
         mr: float | None = None) -> hybridlap.LapResult:
    veh = _veh()
    if fd is not None:
        veh = veh.with_({"driveline.final_drive": fd, "driveline.motor_ratio": mr})
    tr = _oval() if name == "oval" else _track(name, ds)
    return qss.solve(veh, tr)


def _gap(name: str, ds: float) -> float:
    """Relative gap between the zero-width OCP and QSS on the same ``ds`` mesh."""
    r, q = _ocp(name, ds, width=False), _qss(name, ds)
    assert r.success, (r.status, r.message)
    assert q.success, q.message
    return abs(r.lap_time - q.lap_time) / q.lap_time


def _ok(r: hybridlap.LapResult) -> hybridlap.LapResult:
    assert r.success, (r.status, r.message, r.stats.get("attempts"))
    assert math.isfinite(r.lap_time) and r.lap_time > 0
    return r


# ------------------------------------------------------------------ zero width = QSS
def test_zero_width_ocp_equals_qss_on_skidpad_at_1m():
    assert _gap("skidpad", 1.0) < AGREE


def test_zero_width_ocp_agrees_with_qss_on_paper_800m_and_converges_coarse():
    g4, g2 = _gap("paper_800m", 4.0), _gap("paper_800m", 2.0)
    assert g4 < AGREE and g2 < AGREE
    assert g2 < g4, (g4, g2)


@pytest.mark.slow
def test_zero_width_ocp_agrees_with_qss_on_paper_800m_at_1m_and_gap_shrinks():
    g4, g2, g1 = (_gap("paper_800m", ds) for ds in (4.0, 2.0, 1.0))
    assert g1 < AGREE, g1
    assert g1 < g2 < g4, (g4, g2, g1)


def test_zero_width_ocp_keeps_the_car_on_the_centreline():
    r = _ok(_ocp("paper_800m", 4.0, width=False))
    assert np.max(np.abs(r["n"])) < 1e-6


# ------------------------------------------------------------------ width
@pytest.mark.parametrize("name", ["paper_800m", "skidpad", "fsds_competition_1"])
def test_ocp_with_width_is_never_slower_than_qss_on_the_centreline(name):
    r, q = _ok(_ocp(name, 2.0)), _qss(name, 2.0)
    assert q.success
    assert r.lap_time <= q.lap_time, (r.lap_time, q.lap_time)
    if name != "fsds_competition_1":  # long straights (or a speed-capped circle): the
        # optimum reaches the straight-line top speed, which a spurious stationary point
        # with the speed pinned below it does not
        assert r.top_speed >= 0.99 * q.top_speed, (r.top_speed, q.top_speed)
    # the stat the CLI reports is the same QSS lap
    assert r.stats["qss_lap_time_s"] == pytest.approx(q.lap_time, rel=1e-12)


@pytest.mark.slow
def test_ocp_with_width_at_1m_is_not_slower_than_qss_on_paper_800m():
    r, q = _ok(_ocp("paper_800m", 1.0)), _qss("paper_800m", 1.0)
    assert r.lap_time <= q.lap_time, (r.lap_time, q.lap_time)
    # a converged lap reaches the straight-line top speed somewhere (the long straights)
    assert r.top_speed >= 0.99 * q.top_speed, (r.top_speed, q.top_speed)


# ------------------------------------------------------------------ joint optimum
def _grid_best(tr: Track, start: str = "flying") -> tuple[float, float, float]:
    """Best QSS lap on a grid inside ocp.DEFAULT_BOUNDS (linear, finer than the solver's)."""
    (f0, f1), (m0, m1) = (ocp.DEFAULT_BOUNDS[k] for k in BOTH)
    fds, mrs = np.linspace(f0, f1, 59), np.linspace(m0, m1, 29)
    T = qss.sweep(_veh(), tr, fds, mrs, start=start)
    assert np.any(np.isfinite(T))
    i, j = np.unravel_index(np.nanargmin(T), T.shape)
    return float(T[i, j]), float(fds[i]), float(mrs[j])


def _check_joint(tr: Track, start: str = "flying") -> None:
    t_grid, fd_g, mr_g = _grid_best(tr, start)
    veh = _veh()
    zw = _ok(ocp.solve(veh, tr, free=BOTH, width=False, ds=None, start=start))
    lo_hi = [ocp.DEFAULT_BOUNDS[k] for k in BOTH]
    for val, (lo, hi) in zip((zw.params["final_drive"], zw.params["motor_ratio"]), lo_hi,
                             strict=True):
        assert lo - 1e-6 <= val <= hi + 1e-6
    # like with like: the zero-width OCP at the grid's best ratios ...
    at = veh.with_({"driveline.final_drive": fd_g, "driveline.motor_ratio": mr_g})
    fixed = _ok(ocp.solve(at, tr, width=False, ds=None, start=start))
    assert zw.lap_time <= fixed.lap_time * (1 + 1e-6), (zw.lap_time, fixed.lap_time)
    # ... and the QSS grid itself, up to the zero-width OCP/QSS agreement
    assert zw.lap_time <= t_grid * (1 + AGREE), (zw.lap_time, t_grid)
    # with the width, no tolerance: the racing line only adds freedom
    w = _ok(ocp.solve(veh, tr, free=BOTH, width=True, ds=None, start=start))
    assert w.lap_time <= t_grid, (w.lap_time, t_grid)
    assert w.lap_time <= zw.lap_time * (1 + 1e-6)


def test_joint_optimum_is_not_worse_than_the_qss_grid_on_skidpad():
    _check_joint(_track("skidpad", 1.0))


@pytest.mark.slow
def test_joint_optimum_is_not_worse_than_the_qss_grid_on_paper_800m():
    _check_joint(_track("paper_800m", 4.0))


@pytest.mark.slow
def test_joint_optimum_is_not_worse_than_the_qss_grid_on_acceleration():
    _check_joint(_track("acceleration_75m", 1.0), start="standing")


# ------------------------------------------------------------------ QSS along the path
def path_track(result: hybridlap.LapResult, track: Track) -> Track:
    """The OCP's own path as a Track: arc length from n, xi; curvature = its control c.

    ``ds_path = ds (1 - n kappa_c) / cos(xi)`` per step (trapezoidal average of the two
    ends); the curvature is the OCP's ``kappa`` channel, not recomputed from x, y.
    """
    n, xi = result["n"], result["xi"]
    f = (1.0 - n * track.kappa) / np.cos(xi)
    h = track.ds
    f_next = np.roll(f, -1) if track.closed else f[1:]
    f_this = f if track.closed else f[:-1]
    step = h * 0.5 * (f_this + f_next)
    s_path = np.concatenate([[0.0], np.cumsum(step)])
    length = float(s_path[-1])
    s_path = s_path[:-1] if track.closed else s_path
    return Track.from_curvature(s_path, result["kappa"], closed=track.closed,
                                name=f"{track.name} OCP path", length=length)


@pytest.mark.parametrize("name", ["paper_800m", "fsds_competition_1"])
def test_qss_along_the_ocp_path_reproduces_the_ocp_lap(name):
    tr = _track(name, 2.0)
    r = _ok(_ocp(name, 2.0))
    assert np.max(np.abs(r["n"])) > 0.1  # the line does leave the centreline
    path = path_track(r, tr)
    at = _veh().with_({"driveline.final_drive": r.params["final_drive"],
                       "driveline.motor_ratio": r.params["motor_ratio"]})
    q = qss.solve(at, path)
    assert q.success, q.message
    assert q.lap_time == pytest.approx(r.lap_time, rel=ALONG_PATH)
    # the path is not the centreline: QSS on the centreline is clearly slower
    assert _qss(name, 2.0).lap_time > r.lap_time * (1 + ALONG_PATH)


# ------------------------------------------------------------------ infeasible input
def _assert_failed(r: hybridlap.LapResult, *words: str) -> None:
    assert r.success is False
    assert math.isnan(r.lap_time)
    assert r.summary()["lap_time_s"] is None
    assert r.status and r.message
    for w in words:
        assert w in r.status.lower() or w in r.message.lower(), (w, r.status, r.message)


def test_ratio_bounds_excluding_every_feasible_ratio_fail():
    r = ocp.solve(_veh(), _track("skidpad", 4.0), free=("driveline.final_drive",), ds=None,
                  bounds={"driveline.final_drive": (0.001, 0.002)})
    _assert_failed(r, "infeasible")


def test_infeasible_bounds_fail_in_ipopt_too_without_the_qss_precheck():
    # a warm start skips the QSS grid: Ipopt itself must fail, and no lap time results
    tr = _track("skidpad", 4.0)
    r = ocp.solve(_veh(), tr, free=("driveline.final_drive",), ds=None,
                  bounds={"driveline.final_drive": (0.001, 0.002)},
                  warm_start=_qss("skidpad", 4.0), options=ocp.SolverOptions(max_iter=300))
    _assert_failed(r)
    assert len(r.stats["attempts"]) >= 2  # the documented recovery ran
    assert all(a["status"] != "Solve_Succeeded" for a in r.stats["attempts"])


def test_car_wider_than_the_track_fails():
    wide = _veh().with_({"width": 5.0})
    r = ocp.solve(wide, _track("skidpad", 4.0), ds=None)
    _assert_failed(r, "wider")
    assert "width" in r.status


def test_fixed_ratio_the_car_cannot_move_with_fails():
    veh = _veh().with_({"driveline.final_drive": 0.001, "driveline.motor_ratio": 0.001})
    r = ocp.solve(veh, _track("skidpad", 4.0), ds=None)
    _assert_failed(r)


def test_bad_free_name_is_an_input_error():
    with pytest.raises(hybridlap.InputError, match="free"):
        ocp.solve(_veh(), _track("skidpad", 4.0), free=("gearbox.primary",), ds=None)
    # a bound that is not a pair of numbers
    for bad in ((1.0, 2.0, 3.0), 2.0, ("a", "b"), "13", b"13"):
        with pytest.raises(hybridlap.InputError, match="pair"):
            ocp.solve(_veh(), _track("skidpad", 4.0), ds=None,
                      bounds={"driveline.final_drive": bad})


def test_short_ratio_names_as_the_cli_spells_them(monkeypatch):
    """``free`` and ``bounds`` take ``final_drive`` as ``--free`` does."""
    from hybridlap.ocp import solver

    seen = []
    monkeypatch.setattr(solver, "Strategy", lambda req, problems: seen.append(req) or (
        _ for _ in ()).throw(RuntimeError("stop")))
    with pytest.raises(RuntimeError, match="stop"):
        ocp.solve(_veh(), _track("skidpad", 4.0), ds=None, free="final_drive",
                  bounds={"final_drive": (1.5, 2.5)})
    assert seen[0].free == ("driveline.final_drive",)
    with pytest.raises(hybridlap.InputError, match="unknown bound 'foo'"):
        ocp.solve(_veh(), _track("skidpad", 4.0), ds=None, bounds={"foo": (1.0, 2.0)})
    assert seen[0].bounds["driveline.final_drive"] == (1.5, 2.5)
    seen.clear()
    with pytest.raises(RuntimeError, match="stop"):  # an array pair too
        ocp.solve(_veh(), _track("skidpad", 4.0), ds=None, bounds={"final_drive": np.array(
            [1.5, 2.5])}, options=ocp.SolverOptions(extra={"ipopt.tol": 1e-6, "tol": 1e-4}))
    assert seen[0].bounds["driveline.final_drive"] == (1.5, 2.5)
    assert ocp.solver._ipopt_tol(seen[0].options) == 1e-4  # the later key, as Ipopt gets it
    with pytest.raises(hybridlap.InputError, match="bounds for 'final_drive' must satisfy"):
        ocp.solve(_veh(), _track("skidpad", 4.0), ds=None, bounds={"final_drive": (2, 1)})


def test_a_warm_start_without_a_path_or_a_fractional_mesh_is_an_input_error():
    """A failed QSS lap has no channels to start from: one InputError, not a KeyError
    from inside the guess; ``n`` is a count of points."""
    tr = _track("skidpad", 4.0)
    stuck = qss.solve(_veh().with_({"driveline.final_drive": 0.01}), tr)
    assert not stuck.success and "s" not in stuck.channels
    with pytest.raises(hybridlap.InputError, match="warm_start.*cannot_move"):
        ocp.solve(_veh(), tr, ds=None, warm_start=stuck)
    with pytest.raises(hybridlap.InputError, match="warm_start.*of type dict"):
        ocp.solve(_veh(), tr, ds=None, warm_start={})
    with pytest.raises(hybridlap.InputError, match="whole number"):
        ocp.solve(_veh(), tr, n=10.5)


# ------------------------------------------------------------------ transcriptions
@pytest.mark.parametrize("degree", [2, 3])
def test_trapezoidal_and_radau_agree_on_the_oval(degree):
    t = _ok(_ocp("oval", 2.0))
    r = _ok(_ocp("oval", 2.0, transcription=f"radau{degree}"))
    assert r.stats["transcription"] == f"Radau(degree={degree})"
    assert r.lap_time == pytest.approx(t.lap_time, rel=METHODS_AGREE)
    assert np.max(np.abs(r["n"])) > 0.1  # both use the width


def test_radau_racing_line_stays_inside_the_edges():
    _check_inside(_ok(_ocp("oval", 2.0, transcription="radau3")), _oval())


def test_re_solve_with_another_final_drive_equals_a_fresh_build():
    veh, tr = _veh(), _oval()
    prob = ocp.get_problem(veh, tr.n, tr.closed, "trapezoidal")
    assert ocp.get_problem(veh, tr.n, tr.closed, "trapezoidal") is prob
    g1 = _qss("oval", 2.0)
    fd2 = 4.0
    g2 = _qss("oval", 2.0, fd2, veh.driveline.motor_ratio)
    r1 = _ok(prob.solve(tr, veh.driveline.final_drive, veh.driveline.motor_ratio, g1))
    r2 = _ok(prob.solve(tr, fd2, veh.driveline.motor_ratio, g2))
    fresh = _ok(ocp.OCPProblem(veh, tr.n, tr.closed, "trapezoidal").solve(
        tr, fd2, veh.driveline.motor_ratio, g2))
    assert r2.params["final_drive"] == pytest.approx(fd2, rel=1e-9)
    assert abs(r2.lap_time - r1.lap_time) > 1e-3 * r1.lap_time  # the ratio matters
    assert r2.lap_time == pytest.approx(fresh.lap_time, rel=1e-6)
    np.testing.assert_allclose(r2["v"], fresh["v"], rtol=1e-4, atol=1e-4)


def test_fast_resolve_is_used_only_from_the_problems_own_lap():
    """``fast_resolve``: a re-solve from the problem's last lap (a sweep's next step) runs
    the second Ipopt instance and gives the lap of a cold solve at the new ratio; a cold
    start, free ratios and the split model keep the first instance."""
    veh, tr = _veh(), _oval()
    fd, mr = veh.driveline.final_drive, veh.driveline.motor_ratio
    prob = ocp.OCPProblem(veh, tr.n, tr.closed, "trapezoidal", ocp.SolverOptions())
    assert prob.fast_resolve
    first = _ok(prob.solve(tr, fd, mr, _qss("oval", 2.0)))
    assert first.stats["fast_resolve"] is False  # from QSS
    step = _ok(prob.solve(tr, 1.05 * fd, mr, first))
    assert step.stats["fast_resolve"] is True
    cold = _ok(ocp.OCPProblem(veh, tr.n, tr.closed, "trapezoidal",
                              ocp.SolverOptions(fast_resolve=False)).solve(
        tr, 1.05 * fd, mr, _qss("oval", 2.0, 1.05 * fd, mr)))
    assert cold.stats["fast_resolve"] is False
    assert abs(step.lap_time - first.lap_time) > 1e-3 * first.lap_time  # a real step
    assert step.lap_time == pytest.approx(cold.lap_time, rel=1e-6)
    np.testing.assert_allclose(step["v"], cold["v"], rtol=1e-4, atol=1e-4)
    # the same lap from itself: its own optimum again
    again = _ok(prob.solve(tr, 1.05 * fd, mr, step))
    assert again.stats["fast_resolve"] is True
    assert again.lap_time == pytest.approx(step.lap_time, rel=1e-7)
    # free ratios from that lap, and a lap of another problem: the first instance
    free = _ok(prob.solve(tr, (1.0, 30.0), (1.0, 15.0), again))
    assert free.stats["fast_resolve"] is False
    split = ocp.OCPProblem(veh, tr.n, tr.closed, "trapezoidal",
                           ocp.SolverOptions(total_force=False))
    assert not split.fast_resolve
    s1 = _ok(split.solve(tr, fd, mr, _qss("oval", 2.0)))
    assert _ok(split.solve(tr, fd, mr, s1)).stats["fast_resolve"] is False


def test_fast_resolve_failure_is_a_failure():
    """An unconverged re-solve on the second instance is ``success=False`` with a NaN
    lap, like any other."""
    veh, tr = _veh(), _oval()
    fd, mr = veh.driveline.final_drive, veh.driveline.motor_ratio
    prob = ocp.OCPProblem(veh, tr.n, tr.closed, "trapezoidal",
                          ocp.SolverOptions(max_iter=2))
    first = prob.solve(tr, fd, mr, _qss("oval", 2.0))
    assert not first.success
    prob.set_solver_options(ocp.SolverOptions())
    good = _ok(prob.solve(tr, fd, mr, _qss("oval", 2.0)))
    prob.set_solver_options(ocp.SolverOptions(max_iter=1))
    bad = prob.solve(tr, 1.3 * fd, mr, good)
    # the second instance failed, then the first from the same start: both recorded
    assert bad.stats["fast_resolve_retry"] == "Maximum_Iterations_Exceeded"
    assert bad.stats["fast_resolve"] is False and bad.stats["iterations"] == 2
    assert not bad.success and math.isnan(bad.lap_time)
    assert bad.status == "Maximum_Iterations_Exceeded"


def test_fast_resolve_failure_is_retried_on_the_first_instance(monkeypatch):
    """Where the second instance fails, the first runs from the same start; a key of
    ``extra``, dotted or not, overrides :data:`RESOLVE_IPOPT`."""
    from hybridlap.ocp import problem as pm

    veh, tr = _veh(), _oval()
    fd, mr = veh.driveline.final_drive, veh.driveline.motor_ratio
    for extra in ({"mu_init": 1e-2}, {"ipopt.mu_init": 1e-2}):
        p = ocp.OCPProblem(veh, tr.n, tr.closed, "trapezoidal", ocp.SolverOptions(extra=extra))
        assert p.instance_options(True)["ipopt.mu_init"] == 1e-2
        assert p.instance_options(True)["ipopt.warm_start_bound_push"] == 1e-9
    monkeypatch.setitem(pm.RESOLVE_IPOPT, "max_wall_time", 1e-9)  # it cannot converge
    prob = ocp.OCPProblem(veh, tr.n, tr.closed, "trapezoidal", ocp.SolverOptions())
    good = _ok(prob.solve(tr, fd, mr, _qss("oval", 2.0)))
    step = _ok(prob.solve(tr, 1.3 * fd, mr, good))
    assert step.stats["fast_resolve_retry"] == "Maximum_WallTime_Exceeded"
    assert step.stats["fast_resolve"] is False
    cold = _ok(ocp.OCPProblem(veh, tr.n, tr.closed, "trapezoidal").solve(
        tr, 1.3 * fd, mr, _qss("oval", 2.0, 1.3 * fd, mr)))
    assert step.lap_time == pytest.approx(cold.lap_time, rel=1e-6)


def test_ratio_gradient_is_the_lap_time_slope():
    """``stats["ratio_gradient"]`` (the ratio bounds' multipliers) is d(lap)/d(ratio):
    the central difference of two re-solves, for the final drive and the motor ratio."""
    veh, tr = _veh(), _oval()
    prob = ocp.get_problem(veh, tr.n, tr.closed, "trapezoidal")
    fd, mr = veh.driveline.final_drive, veh.driveline.motor_ratio
    base = _ok(prob.solve(tr, fd, mr, _qss("oval", 2.0)))
    grad = base.stats["ratio_gradient"]
    assert len(grad) == 2
    for k, r0 in enumerate((fd, mr)):
        h = 2e-3 * r0
        laps = []
        for r in (r0 - h, r0 + h):
            args = (r, mr) if k == 0 else (fd, r)
            laps.append(_ok(prob.solve(tr, *args, base)).stats["objective"])
        slope = (laps[1] - laps[0]) / (2 * h)
        assert abs(slope) > 1e-2  # the ratio matters here
        assert grad[k] == pytest.approx(slope, rel=1e-3), (k, grad, slope)


# ------------------------------------------------------------------ result channels
def _check_inside(r: hybridlap.LapResult, tr: Track) -> None:
    half = 0.5 * _veh().width
    psi = tr.heading
    dx, dy = r["x"] - tr.x, r["y"] - tr.y
    lateral = -dx * np.sin(psi) + dy * np.cos(psi)  # offset of (x, y), left positive
    along = dx * np.cos(psi) + dy * np.sin(psi)
    assert np.all(lateral <= tr.w_left - half + 1e-6), np.max(lateral - tr.w_left + half)
    assert np.all(lateral >= -(tr.w_right - half) - 1e-6)
    assert np.max(np.abs(along)) < 1e-6
    np.testing.assert_allclose(lateral, r["n"], atol=1e-6)


def test_simple_bounds_option_gives_the_same_lap():
    """``SolverOptions(simple_bounds=True)``: bounds passed to Ipopt as variable bounds,
    the same optimum (and ratio gradient) as with general constraints."""
    veh, tr = _veh(), _oval()
    g = _qss("oval", 2.0)
    fd, mr = veh.driveline.final_drive, veh.driveline.motor_ratio
    opts = ocp.SolverOptions(simple_bounds=True)
    off = ocp.SolverOptions(simple_bounds=False)
    assert opts.casadi()["detect_simple_bounds"] is True
    assert opts.casadi(energy=True)["detect_simple_bounds"] is True
    assert off.casadi()["detect_simple_bounds"] is False
    assert opts.casadi()["ipopt.honor_original_bounds"] == "yes"
    assert "ipopt.honor_original_bounds" not in off.casadi()
    per = ocp.SolverOptions()  # the default: on without the energy block only
    assert per.casadi()["detect_simple_bounds"] is True
    assert per.casadi(energy=True)["detect_simple_bounds"] is False
    a = _ok(ocp.OCPProblem(veh, tr.n, tr.closed, "trapezoidal", off).solve(tr, fd, mr, g))
    b = _ok(ocp.OCPProblem(veh, tr.n, tr.closed, "trapezoidal", opts).solve(tr, fd, mr, g))
    assert b.lap_time == pytest.approx(a.lap_time, rel=1e-6)
    # the options as applied are in the result (the defaults changed in 0.2.0)
    assert b.stats["simple_bounds"] is True and a.stats["simple_bounds"] is False
    assert a.stats["warm_start"] is True and b.stats["warm_start"] is True  # None: on
    np.testing.assert_allclose(b.stats["ratio_gradient"], a.stats["ratio_gradient"],
                               rtol=1e-3, atol=1e-6)
    _check_inside(b, tr)


def test_simple_bounds_result_is_inside_the_original_bounds():
    """Ipopt relaxes variable bounds (``bound_relax_factor``); the result is projected
    back. On the skidpad the motor carries the lap and the engine fraction is near its
    lower bound (without the projection the engine force was -8.6e-6 N and the fuel
    energy -0.0016 J). Since the speed caps' approach rows (decision 0012; the cap,
    33.8 m/s, is far away) Ipopt stops there after 5 iterations with the fraction 9e-4
    above its bound (0.17 N, 30.6 J of fuel, within its tolerance), so the bound itself
    is checked on ``paper_800m``: the friction brakes sit on their lower bound on 49 of
    200 nodes (-2.6e-5 N there with bounds as constraints)."""
    veh = hybridlap.load_vehicle("paper").with_({"driveline.final_drive": 1.98,
                                                 "driveline.motor_ratio": 1.0})
    tr = hybridlap.load_track("skidpad").resample(0.5)
    split = ocp.SolverOptions(total_force=False)  # the NLP's own engine and brake forces
    r = _ok(ocp.solve(veh, tr, width=False, ds=None, options=split))
    assert r.stats["fuel_energy_j"] >= 0.0
    assert np.min(r.channels["engine_force"]) >= 0.0
    assert np.max(r.channels["engine_force"]) < 0.01 * np.min(r.channels["motor_force"])
    r = _ok(ocp.solve(veh.with_({"driveline.final_drive": 1.8}),
                      hybridlap.load_track("paper_800m").resample(4.0), ds=None,
                      options=split))
    fb = r.channels["brake_force"]
    assert np.min(fb) >= 0.0
    assert np.count_nonzero(fb == 0.0) >= 20  # on the bound, not near it


def test_ocp_result_has_the_racing_line_channels():
    r = _ok(_ocp("paper_800m", 2.0))
    m = len(r["s"])
    for ch in ("n", "xi", "x", "y", "psi", "t", "v", "kappa", "engine_force", "motor_force",
               "brake_force", "gear"):
        assert ch in r.channels, ch
        assert len(r[ch]) == m and np.all(np.isfinite(r[ch])), ch
    assert r.solver == "ocp"
    for k in ("iterations", "solve_time_s", "build_time_s", "n_points", "transcription",
              "attempts"):
        assert k in r.stats, k
    assert r.stats["n_points"] == m
    frame = r.to_frame()
    assert {"n", "xi", "x", "y", "psi"} <= set(frame.columns)


def test_time_channel_integrates_ds_over_v_along_the_path():
    tr = _track("paper_800m", 2.0)
    r = _ok(_ocp("paper_800m", 2.0))
    n, xi, v, t = r["n"], r["xi"], r["v"], r["t"]
    f = (1.0 - n * tr.kappa) / np.cos(xi)
    step = tr.ds * 0.5 * (f + np.roll(f, -1))  # closed lap: the last step wraps
    vm = 0.5 * (v + np.roll(v, -1))
    dt = step / vm
    t_int = np.concatenate([[0.0], np.cumsum(dt)])
    assert t[0] == 0.0 and np.all(np.diff(t) > 0)
    np.testing.assert_allclose(t, t_int[:-1], rtol=2e-3, atol=1e-3)
    assert r.lap_time == pytest.approx(t_int[-1], rel=2e-3)
    # the path is not the centreline: s/v alone is not the lap time
    assert abs(np.sum(tr.ds / vm) - r.lap_time) > 1e-3 * r.lap_time


def test_racing_line_stays_inside_the_track_edges():
    tr = _track("paper_800m", 2.0)
    r = _ok(_ocp("paper_800m", 2.0))
    _check_inside(r, tr)
    half = 0.5 * _veh().width
    # and uses the track: the line touches an edge somewhere
    assert np.max(r["n"] - (tr.w_left - half)) > -1e-3


# ------------------------------------------------------------------ structure (issue 16)
def test_lap_result_is_frozen_and_replace_keeps_the_nan_invariant():
    import dataclasses

    r = _qss("skidpad", 1.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.lap_time = 1.0  # type: ignore[misc]
    bad = r.replace(success=False, status="x", stats={"extra": 1})
    assert not bad.success and math.isnan(bad.lap_time)
    assert bad.stats["extra"] == 1 and "extra" not in r.stats  # a new stats dict
    assert r.success and r.lap_time > 0  # the original is unchanged


def test_unknown_or_bad_solver_options_are_errors_naming_the_key():
    with pytest.raises(TypeError, match="bogus"):
        ocp.SolverOptions(bogus=1)  # type: ignore[call-arg]
    with pytest.raises(hybridlap.InputError) as exc:
        ocp.SolverOptions.from_dict({"max_iter": 10, "max_iters": 10})
    assert "max_iters" in str(exc.value) and "max_iter," in str(exc.value)
    with pytest.raises(hybridlap.InputError, match="extra.not_an_ipopt_option"):
        ocp.SolverOptions(extra={"not_an_ipopt_option": 1})
    for bad in ({"max_iter": 0}, {"tol": -1.0}, {"mu_strategy": "fast"},
                {"linear_solver": "ma27"}, {"stages": "three"}, {"expand": "yes"}):
        with pytest.raises(hybridlap.InputError, match=next(iter(bad))):
            ocp.SolverOptions(**bad)
    ok = ocp.SolverOptions.from_dict({"max_iter": 50, "extra": {"max_wall_time": 5.0}})
    assert ok.casadi()["ipopt.max_wall_time"] == 5.0


def test_simple_bounds_and_warm_start_none_means_per_problem():
    """None (the default, "auto" in a job file): on without the energy block, off with
    it; booleans as given."""
    assert ocp.SolverOptions().simple_bounds is None
    assert ocp.SolverOptions().warm_start is None
    d = ocp.SolverOptions(simple_bounds=None, warm_start=None)
    assert d.simple_bounds is None and d.warm_start is None
    assert d == ocp.SolverOptions.from_dict({"simple_bounds": "auto", "warm_start": "auto"})
    assert d.build_key() == ocp.SolverOptions(simple_bounds="auto").build_key()
    # resolved: None replaced by its value per problem, booleans kept
    for energy in (False, True):
        r = d.resolved(energy)
        assert r.simple_bounds is (not energy) and r.warm_start is (not energy)
        given = ocp.SolverOptions(warm_start=True, simple_bounds=False, spline_taylor=False,
                                  total_force=False, cap_rows=True, fast_resolve=False)
        assert given.resolved(energy) == given
    assert d.uses("warm_start") and d.uses("simple_bounds")
    assert not d.uses("warm_start", energy=True) and not d.uses("simple_bounds", energy=True)
    assert d.casadi()["ipopt.warm_start_init_point"] == "yes"
    assert "ipopt.warm_start_init_point" not in d.casadi(energy=True)
    off = ocp.SolverOptions(warm_start=False, simple_bounds=False)
    assert "ipopt.warm_start_init_point" not in off.casadi()
    assert ocp.SolverOptions(warm_start=True).uses("warm_start", energy=True)
    for name in ("warm_start", "simple_bounds"):
        with pytest.raises(hybridlap.InputError, match=name):
            ocp.SolverOptions(**{name: "yes"})
        with pytest.raises(hybridlap.InputError, match=name):
            ocp.SolverOptions.from_dict({name: 1})
    assert ocp.SolverOptions(warm_start=False).build_key() != d.build_key()


def test_problem_cache_key_is_the_structure_mesh_and_options():
    cache = ocp.ProblemCache(maxsize=2)
    veh = _veh()
    a = cache.get(veh, 20, True)
    b = cache.get(veh.with_({"driveline.final_drive": 9.0}), 20, True)  # ratios: no rebuild
    assert a is b and cache.builds == 1 and len(cache) == 1
    c = cache.get(veh, 20, True, options=ocp.SolverOptions(tol=1e-6))
    assert c is not a and cache.builds == 2
    # the strategy is not part of the built problem
    assert cache.get(veh, 20, True, options=ocp.SolverOptions(stages="joint")) is a
    k = ocp.ProblemKey.of(veh, 20, True)
    assert k == ocp.ProblemKey.of(veh.with_({"driveline.motor_ratio": 4.0}), 20, True)
    assert k != ocp.ProblemKey.of(veh.with_({"mass": veh.mass + 1}), 20, True)
    assert k != ocp.ProblemKey.of(veh, 20, True, "radau")
    cache.get(veh, 30, True)  # a third problem: the least recently used (tol) goes
    assert len(cache) == 2 and k in cache
    assert ocp.ProblemKey.of(veh, 20, True, options=ocp.SolverOptions(tol=1e-6)) not in cache


def _documented_stats() -> list[str]:
    import re

    doc = hybridlap.LapResult.__doc__ or ""
    return re.findall(r"``([a-z_*/]+)``", doc.split("stats : dict", 1)[1])


def _is_documented(key: str, names: list[str]) -> bool:
    import fnmatch

    pats = [n.replace("*_budget_j/kg", "*_budget_*") for n in names]
    return any(fnmatch.fnmatchcase(key, p) for p in pats)


def test_every_stats_key_of_both_solvers_is_documented():
    names = _documented_stats()
    r = _ok(_ocp("skidpad", 1.0, free=BOTH))
    q = _qss("skidpad", 1.0)
    missing = [k for res in (r, q) for k in res.stats if not _is_documented(k, names)]
    assert not missing, missing


# ------------------------------------------------------------------ speed options (issue 15)
def test_warm_re_solve_from_the_previous_lap_is_the_same_lap_in_fewer_iterations():
    opts = ocp.SolverOptions(warm_start=True)
    r1 = _ok(ocp.solve(_veh(), _oval(), ds=None, options=opts))
    r2 = _ok(ocp.solve(_veh(), _oval(), ds=None, options=opts, warm_start=r1))
    assert r2.lap_time == pytest.approx(r1.lap_time, rel=1e-6)
    assert r2.stats["iterations"] < r1.stats["iterations"], (r1.stats["iterations"],
                                                            r2.stats["iterations"])
    # a start from another problem's lap has no multipliers here: a plain cold start
    r3 = _ok(ocp.solve(_veh(), _oval(), ds=None, options=opts, warm_start=_qss("oval", 2.0)))
    assert r3.lap_time == pytest.approx(r1.lap_time, rel=1e-4)


@pytest.mark.parametrize("stages", ["joint", "two_stage"])
def test_both_strategies_give_the_lap_on_skidpad(stages):
    base = _ocp("skidpad", 1.0, free=BOTH)
    r = _ok(ocp.solve(_veh(), _track("skidpad", 1.0), free=BOTH, ds=None,
                      options=ocp.SolverOptions(stages=stages, warm_start=True)))
    assert r.lap_time <= base.lap_time * (1 + 1e-4), (r.lap_time, base.lap_time)
    assert r.lap_time <= r.stats["qss_lap_time_s"]
    assert r.stats["stages"] == stages
    assert r.stats["attempts"][0]["strategy"] == (
        "joint_from_qss" if stages == "joint" else "fixed_ratio_stage")


def test_rev_limit_in_top_gear_caps_the_ocp_as_the_qss():
    """The engine's rev limit in top gear is a speed cap: a path constraint of the OCP."""
    from conftest import straight

    from hybridlap import physics as ph

    d = hybridlap.load_vehicle("paper", {"gearbox.rev_cut": "cap"}).to_dict()
    d.pop("motor")
    d.pop("battery", None)
    veh = hybridlap.vehicle_from_dict(d, source="test (paper without motor)")
    fd = veh.driveline.final_drive
    cap = ph.rev_speed_cap(fd, veh)
    assert ph.top_speed(veh) == pytest.approx(cap, rel=1e-12)  # power to spare at the cap
    track = straight(150.0, ds=1.0)
    rq = qss.solve(veh, track, start="standing")
    ro = ocp.solve(veh, track, start="standing", width=False, ds=None)
    assert rq.success and ro.success, (rq.message, ro.message)
    assert ro.stats["ipopt_tol"] == 1e-10  # a standing start says it tightened it
    for res in (rq, ro):  # both reach the cap and hold it, never above
        assert np.max(res.v) <= cap * (1 + 1e-6)
        assert np.sum(res.v >= cap * (1 - 1e-4)) > 10
    assert ro.lap_time == pytest.approx(rq.lap_time, rel=1e-3)
    w = ph.engine_speed(ro.v, fd, veh)
    assert np.max(w) <= veh.engine.rev_limit * (1 + 1e-6)
    # the cap's approach row (decision 0012): on the capped arc neighbouring nodes hold
    # the same force (it rang by 829 N without the row at 2 m)
    ch = ro.channels
    fx = ch["engine_force"] + ch["motor_force"] - ch["brake_force"]
    capped = ro.v >= cap * (1 - 1e-6)
    assert np.max(np.abs(np.diff(fx)[capped[1:] & capped[:-1]])) < 1.0  # N


class _ScriptedProblem:
    """Stands in for a built OCPProblem: returns the given laps in turn, logs each start."""

    simple_bounds = ocp.OCPProblem.simple_bounds  # the real property, on these options

    def __init__(self, laps: list[hybridlap.LapResult], options: ocp.SolverOptions,
                 log: list):
        self.laps, self.options, self.energy, self.log = laps, options, None, log

    def solve(self, track, fd, mr, guess, v0=0.0, **kw):  # noqa: ANN001, ANN201
        self.log.append((self.options.simple_bounds, self.options.spline_taylor,
                         guess.stats.get("solution_id"), np.ndim(fd) == 0))
        return self.laps.pop(0)


class _ScriptedCache:
    """Hands out scripted problems for whatever options are asked."""

    def __init__(self, laps: list[hybridlap.LapResult]):
        self.laps, self.log = laps, []

    def get(self, vehicle, n, closed, transcription, options, energy):  # noqa: ANN001, ANN201
        return _ScriptedProblem(self.laps, options, self.log)


def _lap(t: float, sid: int) -> hybridlap.LapResult:
    return hybridlap.LapResult("ocp", True, "Solve_Succeeded", "optimal lap found", t, {},
                               {"final_drive": 1.0, "motor_ratio": 1.0},
                               {"solution_id": sid, "iterations": 3})


@pytest.mark.parametrize("simple", [None, False])
def test_two_stages_run_again_with_bounds_as_constraints_when_the_fixed_stage_is_kept(simple):
    """With simple bounds (None: on without the energy block), a joint run slower than the
    first stage (the fixed stage kept) is followed by both stages on the problem with the
    bounds as constraints, cold, with the spline's call nodes (the path before issue 15's
    options); the faster lap is kept. Without simple bounds, no second pass."""
    from hybridlap.ocp.strategy import Request, Strategy

    opts = ocp.SolverOptions(simple_bounds=simple)
    req = Request(_veh(), _oval(), BOTH, dict(ocp.DEFAULT_BOUNDS),
                  ocp.make_transcription("trapezoidal"), opts, 0.0, None, "flying", False,
                  False, {})
    cache = _ScriptedCache([_lap(10.0, 1), _lap(10.1, 2), _lap(9.95, 3), _lap(9.9, 4)])
    strat = Strategy(req, cache)  # type: ignore[arg-type]
    res = strat._two_stage(strat.problem(), _qss("oval", 2.0), "qss_start")  # noqa: SLF001
    names = [a["strategy"] for a in strat.attempts]
    if simple is None:
        tag = " (bounds as constraints)"
        assert names == ["fixed_ratio_stage", "joint_from_stage", "fixed_ratio_stage" + tag,
                         "joint_from_stage" + tag]
        # (simple_bounds, spline_taylor, start's solution id, ratios fixed) of each run
        assert cache.log == [(None, None, None, True), (None, None, 1, False),
                             (False, False, None, True), (False, False, 3, False)]
        assert res.lap_time == 9.9 and res.status == "Solve_Succeeded"
    else:
        assert names == ["fixed_ratio_stage", "joint_from_stage"]
        assert res.status == "fixed_stage_kept" and res.lap_time == 10.0


def test_a_joint_lap_within_the_stage_tie_of_the_first_stage_is_kept():
    """Ratios pinned at their bounds: the joint lap equals the first stage's to Ipopt's
    tolerance, so it is kept (no fixed_stage_kept and no second pass)."""
    from hybridlap.ocp.strategy import STAGE_TIE, Request, Strategy

    opts = ocp.SolverOptions()
    req = Request(_veh(), _oval(), BOTH, dict(ocp.DEFAULT_BOUNDS),
                  ocp.make_transcription("trapezoidal"), opts, 0.0, None, "flying", False,
                  False, {})
    cache = _ScriptedCache([_lap(10.0, 1), _lap(10.0 * (1 + 0.5 * STAGE_TIE), 2)])
    strat = Strategy(req, cache)  # type: ignore[arg-type]
    res = strat._two_stage(strat.problem(), _qss("oval", 2.0), "qss_start")  # noqa: SLF001
    assert [a["strategy"] for a in strat.attempts] == ["fixed_ratio_stage", "joint_from_stage"]
    assert res.status == "Solve_Succeeded" and res.stats["solution_id"] == 2
