"""The gear-ratio study (issue 3): ``python -m studies.gear_opt --quick`` end to end.

One quick run (module fixture) is checked against the CLI (``hybridlap qss --json``) and
against ``qss.solve``/``qss.sweep`` directly; the helpers are checked against closed forms.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

import hybridlap
import qss
from hybridlap import physics as ph
from studies import gear_opt as go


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
def optimum(quick):
    return _read(quick[1] / go.TABLES["optimum"])


def test_quick_run_writes_every_file(quick):
    rc, out = quick
    assert rc == 0
    for name in [*go.FIGURES.values(), *go.TABLES.values(), go.REPORT]:
        p = out / name
        assert p.is_file() and p.stat().st_size > 0, name
        if name.endswith(".png"):
            assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    report = (out / go.REPORT).read_text(encoding="utf-8")
    for section in ("## Summary", "point by point", "## Launch slope", "## The optimum per",
                    "## The hybrid against"):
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


def test_optimum_is_the_grid_minimum_and_refinement_no_worse(grid, optimum):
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
        assert o["solver"] == "qss"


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
    ["--no-such-option"],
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
