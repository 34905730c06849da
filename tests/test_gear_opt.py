"""The gear-ratio study (issues 3 and 4): ``python -m studies.gear_opt --quick`` end to end.

One quick run (module fixture; its OCP on ``paper_800m`` at 4 m, in the worker processes) is
checked against the CLI (``hybridlap qss --json``) and against ``qss.solve``/``qss.sweep``
directly; the helpers are checked against closed forms. The OCP's in-process path and its
failure reporting run on the 57 m skidpad, where a solve takes a fraction of a second.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from hybridlap.studies import gear_opt as go

import hybridlap
from hybridlap import physics as ph
from hybridlap import qss


def _read(path: Path) -> list[dict[str, str]]:
    with path.open(newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def _f(x: str) -> float:
    return float(x) if x != "" else math.nan


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    """Run the quick study once; return (exit code, output folder)."""
    out = tmp_path_factory.mktemp("gear_opt")
    rc = go.main(["--quick", "--quiet", "--out", str(out)])
    return rc, out


@pytest.fixture(scope="module")
def grid(quick):
    return _read(quick[1] / go.TABLES["grid"])


@pytest.fixture(scope="module")
def optimum_all(quick):
    return _read(quick[1] / go.TABLES["optimum"])


@pytest.fixture(scope="module")
def optimum(optimum_all):
    """The QSS rows of ``optimum.csv``."""
    return [o for o in optimum_all if o["solver"] == "qss"]


@pytest.fixture(scope="module")
def ocp_rows(optimum_all):
    return [o for o in optimum_all if o["solver"] == "ocp"]


@pytest.fixture(scope="module")
def racing(quick):
    return _read(quick[1] / go.OCP_TABLES["racing_line"])


def test_load_transfer_side_by_side(quick):
    """The optimum and gain with and without load transfer, side by side, as real laps."""
    from hybridlap import axles

    rows = _read(quick[1] / "load_transfer.csv")
    paper = hybridlap.load_vehicle("paper")
    by = {(r["circuit"], r["model"].split()[0]): r for r in rows}
    assert {m for _, m in by} == {"point", "load"}
    for (circuit, model), r in by.items():
        car = (axles.without_load_transfer(paper) if model == "point"
               else axles.with_load_transfer(paper, 0.30, "rear"))
        track = hybridlap.load_track(circuit)
        lap = qss.solve(go.geared(car, _f(r["hybrid_final_drive"]),
                                  _f(r["hybrid_motor_ratio"])), track, start=r["mode"])
        assert lap.lap_time == pytest.approx(_f(r["hybrid_lap_time_s"]), rel=1e-9)
        # rear drive with load transfer can only be slower than the all-grip point mass
        if model == "load":
            assert _f(r["hybrid_lap_time_s"]) >= _f(by[(circuit, "point")][
                "hybrid_lap_time_s"]) * (1 - 1e-9)
    assert "## With and without load transfer" in (quick[1] / go.REPORT).read_text()


def test_quick_run_writes_every_file(quick):
    rc, out = quick
    assert rc == 0
    ocp_files = [*go.OCP_TABLES.values(), "racing_line_paper_800m.png",
                 "racing_line_paper_800m.csv"]
    for name in [*go.FIGURES.values(), *go.TABLES.values(), go.REPORT, *ocp_files]:
        p = out / name
        assert p.is_file() and p.stat().st_size > 0, name
        if name.endswith(".png"):
            assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    report = (out / go.REPORT).read_text(encoding="utf-8")
    for section in ("## Summary", "point by point", "## Launch slope", "## The optimum per",
                    "## The OCP", "### Racing-line gain", "## The hybrid against"):
        assert section in report


def test_grid_covers_every_circuit_mode_and_ratio(grid):
    assert tuple(grid[0].keys()) == go.GRID_COLUMNS
    fds = go.parse_range(go.QUICK_FD_RANGE)
    mrs = go.parse_range(go.QUICK_MR_RANGE)
    expected = {(t, m, fd, mr) for t in go.QUICK_TRACKS
                for m in go.modes_for(hybridlap.load_track(t))
                for fd in np.round(fds, 6) for mr in np.round(mrs, 6)}
    got = {(r["circuit"], r["mode"], round(float(r["final_drive"]), 6),
            round(float(r["motor_ratio"]), 6)) for r in grid}
    assert got == expected
    assert len(grid) == len(expected)
    for r in grid:  # success and lap time agree
        assert (r["success"] == "True") == math.isfinite(_f(r["lap_time_s"]))


def _cli_lap(capsys, circuit: str, mode: str, fd: float, mr: float) -> dict:
    cli = pytest.importorskip("hybridlap.cli")
    capsys.readouterr()
    rc = cli.main(["qss", "--vehicle", "paper", "--track", circuit,
                   "--set", f"driveline.final_drive={fd!r}",
                   "--set", f"driveline.motor_ratio={mr!r}", "--start", mode, "--json"])
    body = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == (0 if body["success"] else 1)
    return body


def _sample(grid: list[dict[str, str]]) -> list[dict[str, str]]:
    """Per circuit and mode: the fastest, the slowest and a middle grid point."""
    out = []
    for key in sorted({(r["circuit"], r["mode"]) for r in grid}):
        rows = [r for r in grid if (r["circuit"], r["mode"]) == key]
        ok = sorted((r for r in rows if r["success"] == "True"),
                    key=lambda r: float(r["lap_time_s"]))
        out += [ok[0], ok[len(ok) // 2], ok[-1]]
        out += [r for r in rows if r["success"] != "True"][:1]
    return out


def test_grid_matches_the_cli(grid, capsys):
    """``hybridlap qss --json`` at the same ratios gives the grid's lap times."""
    for r in _sample(grid):
        body = _cli_lap(capsys, r["circuit"], r["mode"], float(r["final_drive"]),
                        float(r["motor_ratio"]))
        assert body["success"] == (r["success"] == "True")
        if body["success"]:
            assert body["lap_time_s"] == pytest.approx(float(r["lap_time_s"]), abs=2e-6)


def test_grid_matches_qss_solve(grid):
    veh = hybridlap.load_vehicle("paper")
    for r in _sample(grid):
        res = qss.solve(go.geared(veh, float(r["final_drive"]), float(r["motor_ratio"])),
                        hybridlap.load_track(r["circuit"]), start=r["mode"])
        assert res.success == (r["success"] == "True")
        if res.success:
            assert res.lap_time == pytest.approx(float(r["lap_time_s"]), abs=2e-6)


def test_optimum_is_the_grid_minimum_and_refinement_no_worse(grid, optimum, optimum_all):
    assert tuple(optimum_all[0].keys()) == go.OPTIMUM_COLUMNS
    assert {o["solver"] for o in optimum_all} == {"qss", "ocp"}
    keys = {(r["circuit"], r["mode"]) for r in grid}
    assert {(o["circuit"], o["mode"]) for o in optimum} == keys
    for o in optimum:
        rows = [r for r in grid if (r["circuit"], r["mode"]) == (o["circuit"], o["mode"])
                and r["success"] == "True"]
        best = min(rows, key=lambda r: float(r["lap_time_s"]))
        assert float(o["grid_lap_time_s"]) == pytest.approx(float(best["lap_time_s"]),
                                                            abs=1e-9)
        assert float(o["grid_final_drive"]) == pytest.approx(float(best["final_drive"]))
        assert float(o["grid_motor_ratio"]) == pytest.approx(float(best["motor_ratio"]))
        # no worse than any grid point
        assert float(o["lap_time_s"]) <= min(float(r["lap_time_s"]) for r in rows) + 1e-9
        assert o["success"] == "True" and o["status"] == "ok"


def test_refined_optimum_is_a_real_lap(optimum, capsys):
    """The refined ratios, run through the CLI, give the reported lap time."""
    for o in optimum:
        body = _cli_lap(capsys, o["circuit"], o["mode"], float(o["final_drive"]),
                        float(o["motor_ratio"]))
        assert body["lap_time_s"] == pytest.approx(float(o["lap_time_s"]), abs=2e-6)


def test_gain_table_matches_single_source_cars(quick, optimum):
    rows = _read(quick[1] / go.TABLES["gain"])
    veh = hybridlap.load_vehicle("paper")
    eng, mot = go.without_motor(veh), go.without_engine(veh)
    opt = {(o["circuit"], o["mode"]): o for o in optimum}
    assert {(r["circuit"], r["mode"]) for r in rows} == set(opt)
    for r in rows:
        o = opt[(r["circuit"], r["mode"])]
        assert float(r["mass_kg"]) == pytest.approx(veh.mass)
        assert float(r["hybrid_lap_time_s"]) == pytest.approx(float(o["lap_time_s"]))
        track = hybridlap.load_track(r["circuit"])
        fd = float(r["engine_only_final_drive"])
        t = go.lap_time(eng, track, fd, go.SINGLE_MOTOR_RATIO, r["mode"])
        assert t == pytest.approx(float(r["engine_only_lap_time_s"]), abs=2e-6)
        gain = float(r["engine_only_lap_time_s"]) - float(r["hybrid_lap_time_s"])
        assert float(r["gain_vs_engine_only_s"]) == pytest.approx(gain, abs=2e-6)
        if r["mode"] == "paper":  # no 1st gear, no paper start for the motor-only car
            assert r["motor_only_lap_time_s"] == ""
        else:
            t = go.lap_time(mot, track, float(r["motor_only_final_drive"]),
                            go.SINGLE_MOTOR_RATIO, r["mode"])
            assert t == pytest.approx(float(r["motor_only_lap_time_s"]), abs=2e-6)


def test_report_quotes_the_tables(quick, optimum):
    report = (quick[1] / go.REPORT).read_text(encoding="utf-8")
    for o in optimum:
        assert (f"FD {float(o['final_drive']):.3f}, MR {float(o['motor_ratio']):.3f}: "
                f"{float(o['lap_time_s']):.3f} s") in report


# ---------------------------------------------------------------------------------
# the OCP (issue 4)
# ---------------------------------------------------------------------------------
def test_ocp_joint_optimum_converges_and_beats_the_qss_grid(grid, optimum, ocp_rows):
    """--quick: the OCP on paper_800m only (flying lap); the open acceleration run skipped."""
    assert [(o["circuit"], o["mode"]) for o in ocp_rows] == [("paper_800m", "flying")]
    o = ocp_rows[0]
    assert o["success"] == "True" and o["status"] == "Solve_Succeeded"
    assert float(o["ocp_ds_m"]) == go.QUICK_OCP_DS
    assert int(o["ocp_points"]) == round(800.0 / go.QUICK_OCP_DS)
    lap = float(o["lap_time_s"])
    assert math.isfinite(lap) and lap > 0
    q = next(r for r in optimum if (r["circuit"], r["mode"]) == ("paper_800m", "flying"))
    # it starts from the QSS grid optimum and is never slower than any QSS grid point
    assert float(o["grid_lap_time_s"]) == pytest.approx(float(q["grid_lap_time_s"]))
    assert (float(o["grid_final_drive"]), float(o["grid_motor_ratio"])) == pytest.approx(
        (float(q["grid_final_drive"]), float(q["grid_motor_ratio"])))
    best_grid = min(float(r["lap_time_s"]) for r in grid if r["success"] == "True"
                    and (r["circuit"], r["mode"]) == ("paper_800m", "flying"))
    assert lap <= best_grid
    # within the swept ranges
    fds, mrs = go.parse_range(go.QUICK_FD_RANGE), go.parse_range(go.QUICK_MR_RANGE)
    assert fds[0] - 1e-6 <= float(o["final_drive"]) <= fds[-1] + 1e-6
    assert mrs[0] - 1e-6 <= float(o["motor_ratio"]) <= mrs[-1] + 1e-6
    assert int(o["ocp_iterations"]) > 0 and float(o["ocp_solve_time_s"]) > 0
    assert float(o["mean_speed_mps"]) == pytest.approx(800.0 / lap, rel=1e-9)


def test_ocp_racing_line_gain(racing, ocp_rows, optimum):
    assert tuple(racing[0].keys()) == go.RACING_COLUMNS
    assert [r["circuit"] for r in racing] == ["paper_800m"]
    r = racing[0]
    assert r["zero_width_success"] == "True" and r["width_success"] == "True"
    zero, width = float(r["zero_width_lap_time_s"]), float(r["width_lap_time_s"])
    assert float(r["gain_s"]) == pytest.approx(zero - width, abs=1e-9)
    assert float(r["gain_pct"]) == pytest.approx(100 * (zero - width) / zero, abs=1e-9)
    assert float(r["gain_pct"]) >= 0.0
    # at the QSS optimum's ratios; the joint optimum is no slower than that lap
    q = next(o for o in optimum if (o["circuit"], o["mode"]) == ("paper_800m", "flying"))
    assert (float(r["final_drive"]), float(r["motor_ratio"])) == pytest.approx(
        (float(q["final_drive"]), float(q["motor_ratio"])))
    assert float(ocp_rows[0]["lap_time_s"]) <= width * (1 + 1e-6)
    assert r["width_from"] == "fixed-ratio solve" or r["width_from"].startswith("joint")
    # the zero-width OCP solves the QSS problem on the centreline (same mesh)
    qm = float(r["qss_same_mesh_lap_time_s"])
    assert float(r["zero_width_vs_qss_same_mesh_pct"]) == pytest.approx(
        100 * (zero - qm) / qm, abs=1e-9)
    assert abs(zero - qm) / qm < 0.01


def test_ocp_racing_line_figure_and_trajectory(quick, ocp_rows):
    out = quick[1]
    png = out / "racing_line_paper_800m.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    traj = _read(out / "racing_line_paper_800m.csv")
    assert tuple(traj[0].keys()) == go.TRAJECTORY_COLUMNS
    track, veh = hybridlap.load_track("paper_800m"), hybridlap.load_vehicle("paper")
    mesh = track.resample(go.QUICK_OCP_DS)
    s, n, t = (np.array([float(r[k]) for r in traj]) for k in ("s_m", "n_m", "t_s"))
    assert np.allclose(s, mesh.s)
    # inside the track edges less half the car, and a lap no longer than reported
    half = 0.5 * veh.width
    assert np.all(n <= mesh.w_left - half + 1e-6) and np.all(n >= -(mesh.w_right - half) - 1e-6)
    assert np.ptp(n) > 0.5 * (mesh.w_left + mesh.w_right - 2 * half).min()  # uses the width
    assert np.all(np.diff(t) > 0) and t[-1] < float(ocp_rows[0]["lap_time_s"])
    # x, y: the centreline moved by n along its normal
    x, y = (np.array([float(r[k]) for r in traj]) for k in ("x_m", "y_m"))
    assert np.allclose(np.hypot(x - mesh.x, y - mesh.y), np.abs(n), atol=1e-6)


def test_ocp_report_section(quick, ocp_rows):
    report = (quick[1] / go.REPORT).read_text(encoding="utf-8")
    sec = report.split("## The OCP")[1].split("\n## ")[0]
    o = ocp_rows[0]
    assert (f"FD {float(o['final_drive']):.3f}, MR {float(o['motor_ratio']):.3f}: "
            f"{float(o['lap_time_s']):.3f} s") in sec
    assert "never slower than the best QSS grid point: holds** (1 of 1" in sec
    assert "`acceleration_75m`: open circuit" in sec
    assert "racing_line_paper_800m.png" in sec


def _skidpad_case(veh: hybridlap.Vehicle, fds: np.ndarray, mrs: np.ndarray) -> go.Case:
    track = hybridlap.load_track("skidpad")
    g = qss.sweep(veh, track, fds, mrs, start="flying")
    return go.Case(track, "flying", g, go.refine(veh, track, fds, mrs, g, "flying", 3))


def test_ocp_runner_in_process_on_the_skidpad(paper):
    fds, mrs = np.array([1.0, 2.0, 4.0]), np.array([2.0, 4.0])
    case = _skidpad_case(paper, fds, mrs)
    runner = go.OCPRunner(paper, "skidpad", jobs=1, ds=2.0)
    runner(dataclasses.replace(case, mode="paper"), fds, mrs)  # not for the paper start
    runner(case, fds, mrs)
    [oc] = runner.collect()
    label, res = oc.joint
    assert res.success and res.lap_time <= np.nanmin(case.grid)
    assert oc.width.success and oc.zero.success and res.lap_time <= oc.width.lap_time * (
        1 + 1e-6)
    g, gp = oc.gain
    assert g == pytest.approx(oc.zero.lap_time - oc.width.lap_time) and gp >= 0.0
    assert oc.bounds["driveline.final_drive"] == (1.0, 4.0)
    assert oc.bounds["driveline.motor_ratio"] == (2.0, 4.0)
    assert oc.qss_mesh["grid"] == pytest.approx(
        qss.solve(go.geared(paper, *oc.grid[:2]), oc.track.resample(2.0),
                  start="flying").lap_time)


def test_ocp_failed_solves_are_reported_as_failed(paper, monkeypatch):
    """A solve that stops at the iteration cap has no lap time in the tables or report."""
    monkeypatch.setattr(go.study, "OCP_MAX_ITER", 1)
    fds, mrs = np.array([1.0, 2.0, 4.0]), np.array([2.0, 4.0])
    case = _skidpad_case(paper, fds, mrs)
    runner = go.OCPRunner(paper, "skidpad", jobs=1, ds=2.0)
    runner(case, fds, mrs)
    [oc] = runner.collect()
    assert not oc.joint[1].success and not oc.width.success and not oc.zero.success
    study = go.Study(paper, {"hybrid": paper}, [case.track], fds, mrs, [case], True,
                     ocp=[oc])
    [row] = go.ocp_rows(study)
    rec = dict(zip(go.OPTIMUM_COLUMNS, row, strict=True))
    assert rec["success"] is False and "Maximum_Iterations" in rec["status"]
    assert math.isnan(rec["lap_time_s"]) and math.isnan(rec["final_drive"])
    [rl] = go.racing_rows(study)
    rl = dict(zip(go.RACING_COLUMNS, rl, strict=True))
    assert math.isnan(rl["gain_s"]) and math.isnan(rl["width_lap_time_s"])
    out: list[str] = []
    go._ocp_section(study, out.append)
    text = "\n".join(out)
    assert "failed (Maximum_Iterations_Exceeded)" in text
    assert "not checked, the OCP failed" in text and ": holds**" not in text


def test_ocp_runner_skips_open_circuits_and_quick_extras(paper):
    fds, mrs = np.array([1.0, 2.0]), np.array([2.0])
    acc = hybridlap.load_track("acceleration_75m")
    g = qss.sweep(paper, acc, fds, mrs, start="standing")
    acc_case = go.Case(acc, "standing", g, go.refine(paper, acc, fds, mrs, g, "standing", 3))
    sk = _skidpad_case(paper, fds, mrs)
    runner = go.OCPRunner(paper, "paper_800m", jobs=2, quick=True)
    runner(acc_case, fds, mrs)
    runner(sk, fds, mrs)
    assert runner.queue == [] and runner.pool is None
    assert [name for name, _ in runner.skipped] == ["acceleration_75m", "skidpad"]
    assert "open circuit" in runner.skipped[0][1] and "--quick" in runner.skipped[1][1]
    assert runner.collect() == []


def test_ocp_spacing():
    t800, t2294 = hybridlap.load_track("paper_800m"), hybridlap.load_track("norisring")
    assert go.ocp_spacing(t800) == pytest.approx(800.0 / go.OCP_TARGET_POINTS)
    assert go.ocp_spacing(t2294) == go.OCP_DS_LIMITS[1]  # clipped
    assert go.ocp_spacing(hybridlap.load_track("skidpad")) == go.OCP_DS_LIMITS[0]
    assert go.ocp_spacing(t2294, quick=True) == go.QUICK_OCP_DS
    assert go.ocp_spacing(t2294, override=3.0, quick=True) == 3.0


@pytest.mark.parametrize("argv", [
    ["--fd-range", "5:1:10"],          # decreasing
    ["--fd-range", "1:30:0"],          # empty
    ["--fd-range", "0:30:5"],          # ratio <= 0
    ["--mr-range", "-2:15:4"],         # ratio <= 0
    ["--mr-range", "2:15"],            # malformed
    ["--fd-range", "a:b:c"],           # not numbers
    ["--track", "no_such_circuit"],
    ["--vehicle", "no_such_car"],
    ["--ds", "0"],
    ["--ocp-ds", "-1"],
    ["--jobs", "0"],
    ["--no-such-option"],
    ["--fd-range", "1:30:1001"],       # more values than MAX_RANGE_POINTS
    ["--fd-range", "0.001:0.01:3", "--no-ocp"],  # no gearing moves the car
])
def test_bad_arguments_exit_2_with_one_line(argv, tmp_path, capsys):
    rc = go.main([*argv, "--quick", "--quiet", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2
    assert len(err.strip().splitlines()) == 1
    assert "error" in err
    assert not (tmp_path / "out").exists()


def test_parse_range():
    assert np.array_equal(go.parse_range("1:30:30"), np.arange(1.0, 31.0))
    assert np.array_equal(go.parse_range("2"), [2.0])
    assert np.allclose(go.parse_range("0.5:1.5:3"), [0.5, 1.0, 1.5])
    assert go.parse_range(f"1:2:{go.MAX_RANGE_POINTS}").size == go.MAX_RANGE_POINTS


def test_refine_never_worse_than_a_coarse_grid(paper, oval_track):
    track = oval_track()
    fds, mrs = np.array([1.0, 4.0, 7.0]), np.array([2.0, 6.0])
    g = qss.sweep(paper, track, fds, mrs, start="flying")
    o = go.refine(paper, track, fds, mrs, g, "flying", n_dense=5)
    assert o.success and o.lap_time <= np.nanmin(g)
    assert o.lap_time == pytest.approx(go.lap_time(paper, track, o.final_drive,
                                                   o.motor_ratio, "flying"), abs=1e-12)
    assert fds[0] <= o.final_drive <= fds[-1] and mrs[0] <= o.motor_ratio <= mrs[-1]
    # one ratio fixed: 1-D refinement
    g1 = qss.sweep(paper, track, fds, mrs[:1], start="flying")
    o1 = go.refine(paper, track, fds, mrs[:1], g1, "flying", n_dense=5)
    assert o1.lap_time <= np.nanmin(g1) and o1.motor_ratio == mrs[0]


def test_single_source_cars_keep_the_mass(paper):
    eng, mot = go.without_motor(paper), go.without_engine(paper)
    assert eng.mass == mot.mass == paper.mass
    assert eng.motor is None and eng.engine is not None
    assert mot.engine is None and mot.gearbox is None and mot.motor is not None


def test_gearing_limits_closed_form(paper):
    r = paper.tyre.radius
    lim = go.gearing_limits(paper, 12.0, 2.0)
    assert lim["v_motor_cap"] == pytest.approx(paper.motor.max_speed * r / 24.0)
    assert lim["v_rev6"] == pytest.approx(
        paper.engine.rev_limit * r / (paper.gearbox.primary * paper.gearbox.ratios[-1] * 12))
    assert lim["v_top"] <= lim["v_motor_cap"] + 1e-9
    assert lim["limit"] == "motor mechanical limit"


def test_launch_at_high_final_drive_is_at_the_tyre_limit(paper):
    """At FD 30 the launch is traction-limited: a = mu_x g - R(v0)/m exactly."""
    la = go.launch(paper, 30.0, 2.0, "paper")
    v0 = la["v0"]
    assert v0 == pytest.approx(paper.engine.idle_speed * paper.tyre.radius
                               / (paper.gearbox.primary * paper.gearbox.ratios[0] * 30.0))
    expected = paper.tyre.mu_x * ph.normal_load(v0, paper) / paper.mass \
        - ph.resistance(v0, paper) / paper.mass
    assert la["traction_limited"] and la["a0"] == pytest.approx(expected)
    low = go.launch(paper, 1.0, 2.0, "paper")
    assert not low["traction_limited"] and low["a0"] < expected


def test_ocp_laps_of_the_study_are_all_on_the_joint_solves_model():
    """Fixed-ratio and joint laps compare like with like: at fixed ratios ``None`` would
    mean one force and the caps' approach rows, which a free ratio turns off."""
    from hybridlap.ocp.solver import options_for
    from hybridlap.studies.gear_opt import study

    o = study._ocp_options()
    assert o.total_force is False and o.cap_rows is False
    assert options_for(o, ("driveline.final_drive",)) == o
