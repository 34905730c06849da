"""``hybridlap ocp``: JSON keys, --out files, bad flags (exit 2) and failed solves (exit 1)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from hybridlap.cli import app as cli
from hybridlap.cli import ocp as ocp_cli

import hybridlap

KEYS = {"lap_time_s", "success", "status", "message", "iterations", "solve_time_s",
        "qss_lap_time_s", "final_drive", "motor_ratio", "top_speed_mps", "min_speed_mps",
        "n_points", "transcription", "attempts"}


def run(capsys, *argv: str) -> tuple[int, str, str]:
    rc = cli.main(["ocp", *argv])
    out, err = capsys.readouterr()
    return rc, out, err


def one_json(out: str) -> dict:
    assert out.count("\n") == 1, "--json prints exactly one line"
    return json.loads(out)


def assert_one_line_error(rc: int, err: str, *fragments: str) -> None:
    assert rc == 2, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("hybridlap: error: "), err
    for f in fragments:
        assert f in lines[0], (f, lines[0])


def test_json_has_the_keys_and_a_real_lap(capsys):
    rc, out, err = run(capsys, "--vehicle", "paper", "--track", "skidpad", "--json")
    assert rc == 0, err
    d = one_json(out)
    assert KEYS <= set(d), KEYS - set(d)
    assert d["success"] is True and d["status"] == "Solve_Succeeded"
    assert d["lap_time_s"] > 0 and d["iterations"] > 0 and d["solve_time_s"] > 0
    # width helps: the racing line beats QSS on the centreline at the same ratios
    assert d["lap_time_s"] < d["qss_lap_time_s"]
    assert d["final_drive"] == pytest.approx(3.145) and d["motor_ratio"] == pytest.approx(2.0)
    assert 0 < d["min_speed_mps"] <= d["top_speed_mps"]
    assert d["transcription"] == "Trapezoidal()"
    assert d["attempts"] and d["attempts"][0]["status"] == "Solve_Succeeded"
    # the default 1 m mesh is the track as 'hybridlap qss --ds 1' loads it
    assert d["n_points"] == hybridlap.load_track("skidpad", ds=1.0).n


def test_flags_reach_the_solver(capsys):
    rc, out, err = run(capsys, "--vehicle", "paper", "--track", "skidpad", "--n", "20",
                       "--zero-width", "--transcription", "radau", "--degree", "2",
                       "--set", "driveline.final_drive=4", "--json")
    assert rc == 0, err
    d = one_json(out)
    assert d["n_points"] == 20
    assert d["transcription"] == "Radau(degree=2)"
    assert d["final_drive"] == pytest.approx(4.0)
    assert d["width"] is False
    # zero width on a circle is the QSS lap
    assert d["lap_time_s"] == pytest.approx(d["qss_lap_time_s"], rel=1e-3)


def test_free_short_names_map_to_dotted_paths():
    assert ocp_cli.parse_free("final_drive,motor_ratio") == ("driveline.final_drive",
                                                             "driveline.motor_ratio")
    assert ocp_cli.parse_free("driveline.motor_ratio, final_drive") == (
        "driveline.motor_ratio", "driveline.final_drive")
    assert ocp_cli.parse_free("final_drive,driveline.final_drive") == (
        "driveline.final_drive",)


def test_free_ratios_are_optimised(capsys):
    rc, out, err = run(capsys, "--vehicle", "paper", "--track", "skidpad", "--ds", "2",
                       "--free", "final_drive,motor_ratio", "--json")
    assert rc == 0, err
    d = one_json(out)
    assert d["free"] == "driveline.final_drive,driveline.motor_ratio"
    assert (d["final_drive"], d["motor_ratio"]) != pytest.approx((3.145, 2.0), rel=1e-3)


def test_out_writes_csvs_summary_and_figures(capsys, tmp_path):
    out_dir = tmp_path / "run"
    rc, out, err = run(capsys, "--vehicle", "paper", "--track", "skidpad", "--ds", "2",
                       "--out", str(out_dir))
    assert rc == 0, err
    for name in ("channels.csv", "reference.csv", "summary.json", "track_map.png",
                 "speed.png", "torque_split.png"):
        p = out_dir / name
        assert p.is_file() and p.stat().st_size > 0, name
        assert f"wrote {p}" in out
    for name in ("track_map.png", "speed.png", "torque_split.png"):
        assert (out_dir / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    ch = pd.read_csv(out_dir / "channels.csv")
    ref = pd.read_csv(out_dir / "reference.csv")
    assert list(ref.columns) == ["s_m", "t_s", "x_m", "y_m", "v_mps", "n_m", "psi_rad"]
    assert len(ref) == len(ch) == 29
    for col, _ in ocp_cli.REFERENCE_COLUMNS:  # one column convention in both files
        np.testing.assert_allclose(ref[col], ch[col], rtol=1e-12, atol=1e-12)
    assert {"n_m", "xi_rad", "x_m", "y_m", "psi_rad", "engine_force_n", "motor_force_n",
            "brake_force_n", "engine_speed_rpm", "motor_speed_rpm"} <= set(ch.columns)
    assert np.all(np.diff(ref["t_s"]) > 0)
    summary = json.loads((out_dir / "summary.json").read_text())
    assert KEYS <= set(summary)
    assert summary["column_units"]["v_mps"] == "m/s"
    # every numeric key names its unit, or is a count or a ratio
    plain = {"final_drive", "motor_ratio", "n_points", "iterations", "iterations_total",
             "solution_id", "top_speed_share", "ipopt_tol"}
    for k, v in summary.items():
        if isinstance(v, int | float) and not isinstance(v, bool):
            assert k.endswith(("_s", "_mps", "_j", "_w", "_a", "_kg", "_m")) or k in plain, k
    assert summary["column_units"]["motor_speed_rpm"] == "rpm"
    assert summary["lap_time_s"] == pytest.approx(ref["t_s"].iloc[-1], rel=0.1)


@pytest.mark.parametrize("argv, fragment", [
    (["--track", "skidpad"], "--vehicle"),
    (["--vehicle", "paper", "--track", "skidpad", "--transcription", "euler"], "euler"),
    (["--vehicle", "paper", "--track", "skidpad", "--free", "gearbox.primary"],
     "gearbox.primary"),
    (["--vehicle", "paper", "--track", "skidpad", "--free", ""], "--free"),
    (["--vehicle", "paper", "--track", "skidpad", "--n", "5"], "--n"),
    (["--vehicle", "paper", "--track", "skidpad", "--n", "50", "--ds", "2"], "--ds"),
    (["--vehicle", "paper", "--track", "skidpad", "--ds", "-1"], "--ds"),
    (["--vehicle", "paper", "--track", "skidpad", "--degree", "3"], "--degree"),
    (["--vehicle", "paper", "--track", "skidpad", "--transcription", "radau", "--degree",
      "0"], "--degree"),
    (["--vehicle", "paper", "--track", "skidpad", "--set", "mass"], "--set"),
    (["--vehicle", "paper", "--track", "skidpad", "--set", "nosuch=1"], "nosuch"),
    (["--vehicle", "nosuchcar", "--track", "skidpad"], "nosuchcar"),
    (["--vehicle", "paper", "--track", "nosuchtrack"], "nosuchtrack"),
    (["--vehicle", "paper", "--track", "acceleration_75m", "--start", "flying"], "flying"),
    (["--vehicle", "paper", "--track", "skidpad", "--bogus"], "--bogus"),
])
def test_bad_input_is_one_line_and_exit_2(capsys, argv, fragment):
    rc, out, err = run(capsys, *argv)
    assert_one_line_error(rc, err, fragment)
    assert out == ""


def test_unwritable_out_is_exit_2(capsys, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    rc, _, err = run(capsys, "--vehicle", "paper", "--track", "skidpad", "--ds", "4",
                     "--out", str(blocker / "sub"))
    assert_one_line_error(rc, err, "--out")


def test_car_wider_than_track_exits_1_with_success_false(capsys, tmp_path):
    rc, out, err = run(capsys, "--vehicle", "paper", "--track", "skidpad", "--set", "width=5",
                       "--json", "--out", str(tmp_path / "fail"))
    assert rc == 1
    d = one_json(out)
    assert d["success"] is False and d["lap_time_s"] is None
    assert "width" in d["status"]
    assert "wider" in d["message"]
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hybridlap: ocp failed: "), err
    # a failed lap writes its summary, never channels or a reference
    assert (tmp_path / "fail" / "summary.json").is_file()
    assert not (tmp_path / "fail" / "reference.csv").exists()
    assert json.loads((tmp_path / "fail" / "summary.json").read_text())["success"] is False


def test_failed_solve_text_output_exits_1(capsys):
    rc, out, err = run(capsys, "--vehicle", "paper", "--track", "skidpad", "--set", "width=5")
    assert rc == 1
    assert "lap time      n/a" in out
    assert "infeasible_width" in err


def test_text_output_reports_the_lap(capsys):
    rc, out, err = run(capsys, "--vehicle", "paper", "--track", "skidpad", "--ds", "4")
    assert rc == 0, err
    line = next(ln for ln in out.splitlines() if ln.startswith("lap time"))
    assert math.isfinite(float(line.split()[2]))


def test_python_m_ocp_cli_runs():
    r = subprocess.run([sys.executable, "-m", "hybridlap.cli", "ocp", "--help"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "--transcription" in r.stdout and "--zero-width" in r.stdout
    r = subprocess.run([sys.executable, "-m", "hybridlap.cli", "ocp", "--vehicle", "paper"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2
    assert r.stderr.startswith("hybridlap: error: ")


def test_open_lap_cuts_a_closed_track_at_its_start_line():
    from hybridlap import load_track

    tr = load_track("skidpad").resample(2.0)
    op = ocp_cli.open_lap(tr)
    assert tr.closed and not op.closed
    assert op.n == tr.n + 1
    assert op.s[-1] == pytest.approx(tr.length) and op.length == pytest.approx(tr.length)
    assert op.kappa[-1] == tr.kappa[0] and (op.x[-1], op.y[-1]) == (tr.x[0], tr.y[0])
    np.testing.assert_allclose(op.ds, tr.ds)
    assert ocp_cli.open_lap(op) is op


@pytest.mark.slow
def test_standing_start_on_a_closed_track(capsys):
    rc, out, err = run(capsys, "--vehicle", "paper", "--track", "skidpad", "--ds", "2",
                       "--start", "standing", "--json")
    assert rc == 0, err
    d = one_json(out)
    assert d["start"] == "standing" and d["n_points"] == 30
    assert abs(d["min_speed_mps"]) < 1e-6  # from rest
    rc, out, err = run(capsys, "--vehicle", "paper", "--track", "skidpad", "--ds", "2",
                       "--json")
    assert rc == 0, err
    assert d["lap_time_s"] > one_json(out)["lap_time_s"]  # slower than the flying lap
    assert d["lap_time_s"] <= d["qss_lap_time_s"]


@pytest.mark.parametrize("argv, words", [
    (["--fuel-budget-g", "-1"], ("--fuel-budget-g", ">= 0")),
    (["--battery-budget-kj", "10", "--charge-sustaining"], ("not both",)),
    (["--battery-budget-kj", "inf"], ("--battery-budget-kj", "finite")),
    (["--battery-budget-kj", "x"], ("--battery-budget-kj",)),
])
def test_bad_energy_flags_exit_2(capsys, argv, words):
    rc, out, err = run(capsys, "--vehicle", "paper", "--track", "skidpad", *argv)
    assert_one_line_error(rc, err, *words)


def test_energy_flags_reach_the_solver(capsys):
    rc, out, err = run(capsys, "--vehicle", "paper", "--track", "skidpad", "--zero-width",
                       "--battery-budget-kj", "0.5", "--fuel-budget-g", "100", "--json")
    assert rc == 0, err
    d = one_json(out)
    assert d["battery_budget_j"] == pytest.approx(500.0)  # kJ -> J at the edge
    assert d["fuel_budget_kg"] == pytest.approx(0.1)  # g -> kg
    assert d["battery_net_j"] <= 500.0 + 1.0
    assert d["battery_used_j"] - d["battery_regen_j"] == pytest.approx(d["battery_net_j"])
    assert 0 < d["fuel_mass_kg"] <= 0.1


def test_infeasible_budget_exits_1_without_a_lap(capsys):
    rc, out, err = run(capsys, "--vehicle", "paper", "--track", "skidpad",
                       "--set", "driveline.regen=false", "--set", "battery.aux_power=500",
                       "--charge-sustaining", "--json")
    assert rc == 1
    d = one_json(out)
    assert d["success"] is False and d["status"] == "budget_infeasible"
    assert d["lap_time_s"] is None and d["battery_net_j"] is None
    assert "ocp failed: budget_infeasible" in err


# ------------------------------------------------------------------ one resampling (issue 17)
def _qss_cli(capsys, *argv: str) -> dict:
    rc = cli.main(["qss", *argv, "--json"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    return one_json(out)


GEARING = ("--set", "driveline.final_drive=1.8", "--set", "driveline.motor_ratio=1")


@pytest.mark.parametrize("ds", ["2", pytest.param("1", marks=pytest.mark.slow)])
def test_zero_width_ocp_equals_hybridlap_qss_at_the_same_ds(capsys, ds):
    args = ("--vehicle", "paper", "--track", "paper_800m", "--ds", ds, *GEARING)
    q = _qss_cli(capsys, *args)
    rc, out, err = run(capsys, *args, "--zero-width", "--json")
    assert rc == 0, err
    d = one_json(out)
    assert d["n_points"] == q["n_points"]
    # the printed comparison lap is the one 'hybridlap qss' gives with the same arguments
    assert d["qss_lap_time_s"] == pytest.approx(q["lap_time_s"], rel=1e-9)
    assert d["lap_time_s"] == pytest.approx(q["lap_time_s"], rel=1e-3)


# ------------------------------------------------------------------ Ctrl-C (issue 17)
def test_sigint_mid_solve_exits_130_without_a_lap(tmp_path):
    import os
    import signal

    out = tmp_path / "out"
    code = ("import sys; from hybridlap.cli import app; sys.exit(app.main(sys.argv[1:]))")
    p = subprocess.Popen([sys.executable, "-u", "-c", code, "ocp", "--vehicle", "paper",
                          "--track", "paper_800m", "--ds", "2", "--free",
                          "final_drive,motor_ratio", "--verbose", "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env={**os.environ, "OMP_NUM_THREADS": "1"},
                         # a terminal's Ctrl-C: the test runner's worker may have SIGINT
                         # ignored, and a child inherits that (then no handler is installed)
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    seen = []
    try:
        for line in p.stdout:  # Ipopt's iteration log: interrupt a few iterations in
            seen.append(line)
            parts = line.split()
            if parts and parts[0].rstrip("r").isdigit() and int(parts[0].rstrip("r")) >= 3:
                p.send_signal(signal.SIGINT)
                break
        rest, err = p.communicate(timeout=600)
    finally:
        if p.poll() is None:
            p.kill()
    log = "".join(seen) + rest
    assert p.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    # one Ipopt run only: no recovery or second stage after the Ctrl-C, and no lap
    assert log.count("iter    objective") == 1, log[-2000:]
    assert "lap time" not in log and "Solve_Succeeded" not in log
    assert not (out / "summary.json").exists() and not (out / "channels.csv").exists()


def test_out_holding_an_earlier_run_is_refused_before_solving(capsys, tmp_path):
    (tmp_path / "summary.json").write_text("{}")
    rc, out, err = run(capsys, "--vehicle", "paper", "--track", "skidpad", "--ds", "4",
                       "--out", str(tmp_path))
    assert_one_line_error(rc, err, "--force")
    assert out == "" and (tmp_path / "summary.json").read_text() == "{}"
