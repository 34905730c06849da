"""The ``hybridlap`` command line: qss, track, vehicle, forwarding, and bad input."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
import sysconfig
import tomllib
import types
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hybridlap.cli import app as cli

from hybridlap import load_track, load_vehicle, qss

JSON_KEYS = {"solver", "success", "lap_time_s", "n_points", "top_speed_mps", "min_speed_mps",
             "final_drive", "motor_ratio"}


def run(capsys, *argv: str) -> tuple[int, str, str]:
    rc = cli.main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def run_json(capsys, *argv: str) -> dict:
    rc, out, err = run(capsys, *argv, "--json")
    assert rc == 0, err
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


def tum_csv(path: Path, radius: float = 30.0, n: int = 120, noise: float = 0.0,
            nan_row: int | None = None, width: float = 3.0, text_row: int | None = None,
            neg_width_row: int | None = None) -> Path:
    """Write a circle as a TUM racetrack-database CSV (closed implicitly)."""
    rng = np.random.default_rng(1)
    th = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    r = radius + noise * rng.standard_normal(n)
    rows = ["# x_m,y_m,w_tr_right_m,w_tr_left_m"]
    for i, (x, y) in enumerate(zip(r * np.cos(th), r * np.sin(th), strict=True)):
        xs = "nan" if i == nan_row else f"{x:.6f}"
        ys = "abc" if i == text_row else f"{y:.6f}"
        wr = -width if i == neg_width_row else width
        rows.append(f"{xs},{ys},{wr:.3f},{width:.3f}")
    path.write_text("\n".join(rows) + "\n", encoding="utf-8")
    return path


def console_script() -> str:
    exe = Path(sysconfig.get_path("scripts")) / "hybridlap"
    if exe.exists():
        return str(exe)
    found = shutil.which("hybridlap", path=str(Path(sys.executable).parent))
    assert found, "the hybridlap console script is not installed next to this python"
    return found


# --------------------------------------------------------------------- qss
def test_qss_json_paper(capsys):
    s = run_json(capsys, "qss", "--vehicle", "paper", "--track", "paper_800m")
    assert JSON_KEYS <= set(s)
    assert s["solver"] == "qss" and s["success"] is True
    assert s["lap_time_s"] > 0
    assert s["n_points"] > 10
    assert 0 < s["min_speed_mps"] < s["top_speed_mps"]
    veh = load_vehicle("paper")
    assert s["final_drive"] == veh.driveline.final_drive
    assert s["motor_ratio"] == veh.driveline.motor_ratio
    # the same lap as the API gives, start flying by default on a closed track
    track = load_track("paper_800m")
    assert track.closed
    ref = qss.solve(veh, track, start="flying")
    assert s["lap_time_s"] == pytest.approx(ref.lap_time, rel=1e-12)
    assert s["top_speed_mps"] == pytest.approx(ref.top_speed, rel=1e-12)


def test_qss_console_script_subprocess():
    r = subprocess.run([console_script(), "qss", "--vehicle", "paper", "--track", "paper_800m",
                        "--json"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert JSON_KEYS <= set(s)
    assert s["success"] is True and s["lap_time_s"] > 0


def test_set_changes_the_result(capsys):
    base = run_json(capsys, "qss", "--vehicle", "paper", "--track", "paper_800m")
    s12 = run_json(capsys, "qss", "--vehicle", "paper", "--track", "paper_800m",
                   "--set", "driveline.final_drive=12")
    assert s12["final_drive"] == 12.0 and base["final_drive"] != 12.0
    assert s12["lap_time_s"] != pytest.approx(base["lap_time_s"], rel=1e-6)
    ref = qss.solve(load_vehicle("paper", {"driveline.final_drive": 12}),
                    load_track("paper_800m"))
    assert s12["lap_time_s"] == pytest.approx(ref.lap_time, rel=1e-12)
    # repeated --set: both apply
    s2 = run_json(capsys, "qss", "--vehicle", "paper", "--track", "paper_800m",
                  "--set", "driveline.final_drive=12", "--set", "driveline.motor_ratio=5")
    assert (s2["final_drive"], s2["motor_ratio"]) == (12.0, 5.0)


def test_start_modes_and_ds(capsys):
    fly = run_json(capsys, "qss", "--vehicle", "paper", "--track", "paper_800m")
    stand = run_json(capsys, "qss", "--vehicle", "paper", "--track", "paper_800m",
                     "--start", "standing")
    assert stand["lap_time_s"] > fly["lap_time_s"]  # a standing start costs time
    coarse = run_json(capsys, "qss", "--vehicle", "paper", "--track", "paper_800m",
                      "--ds", "2.0")
    length = load_track("paper_800m").length
    # steps of at most 2 m (a segment list also keeps every segment boundary)
    assert length / 2.0 - 1 <= coarse["n_points"] < fly["n_points"]
    assert coarse["n_points"] == load_track("paper_800m", ds=2.0).n


def test_out_writes_files(capsys, tmp_path):
    out = tmp_path / "run"
    rc, stdout, err = run(capsys, "qss", "--vehicle", "paper", "--track", "paper_800m",
                          "--json", "--out", str(out))
    assert rc == 0, err
    s = json.loads(stdout)
    frame = pd.read_csv(out / "channels.csv")
    assert len(frame) == s["n_points"]
    # every header carries its unit; rotational speeds in rpm
    assert {"s_m", "t_s", "v_mps", "ax_mps2", "ay_mps2", "gear", "engine_force_n",
            "motor_force_n", "engine_speed_rpm", "motor_speed_rpm",
            "battery_energy_j"} <= set(frame)
    assert frame["v_mps"].max() == pytest.approx(s["top_speed_mps"], rel=1e-9)
    assert np.all(np.diff(frame["s_m"]) > 0)
    lap = qss.solve(load_vehicle("paper"), load_track("paper_800m"))
    np.testing.assert_allclose(frame["engine_speed_rpm"],
                               lap.channels["engine_speed"] * 60 / (2 * np.pi), rtol=1e-12)
    from hybridlap.result import read_channels

    back = read_channels(frame)
    np.testing.assert_allclose(back["engine_speed"], lap.channels["engine_speed"], rtol=1e-12)
    png = (out / "speed.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000
    saved = json.loads((out / "summary.json").read_text())
    assert saved["lap_time_s"] == s["lap_time_s"]
    assert saved["column_units"]["v_mps"] == "m/s"
    assert saved["column_units"]["engine_speed_rpm"] == "rpm"
    assert set(saved["column_units"]) == set(frame.columns)
    # every numeric JSON key names its unit, or is a count or a ratio
    suffixes = ("_s", "_mps", "_j", "_w", "_a", "_kg", "_m", "_share")  # share: a fraction
    plain = {"final_drive", "motor_ratio", "n_points"}
    for k, v in saved.items():
        if isinstance(v, int | float) and not isinstance(v, bool):
            assert k.endswith(suffixes) or k in plain, k
    # a second --out into the same folder refuses (one line, exit 2) unless --force
    rc, _, err = run(capsys, "qss", "--vehicle", "paper", "--track", "paper_800m",
                     "--out", str(out))
    assert rc == 2 and len(err.strip().splitlines()) == 1
    assert "--force" in err and str(out) in err
    stale = out / "speed.png"
    rc, _, err = run(capsys, "qss", "--vehicle", "paper", "--track", "paper_800m", "--json",
                     "--set", "driveline.final_drive=0.01", "--out", str(out), "--force")
    assert rc == 1  # this lap fails: the earlier run's figure must not stay beside it
    assert not stale.exists()
    assert json.loads((out / "summary.json").read_text())["success"] is False


def test_human_summary(capsys):
    rc, out, err = run(capsys, "qss", "--vehicle", "paper", "--track", "paper_800m")
    assert rc == 0, err
    t = qss.solve(load_vehicle("paper"), load_track("paper_800m")).lap_time
    assert f"{t:.3f} s" in out
    assert "lap time" in out and "flying" in out


def test_solver_failure_exits_1_with_json(capsys):
    # at final drive 0.01 neither source overcomes rolling resistance
    rc, out, err = run(capsys, "qss", "--vehicle", "paper", "--track", "paper_800m",
                       "--set", "driveline.final_drive=0.01", "--json")
    assert rc == 1
    s = json.loads(out)
    assert s["success"] is False and s["lap_time_s"] is None
    assert s["status"] in err and "Traceback" not in err


def test_open_track_defaults_to_standing_start(capsys, tmp_path, straight_track):
    # on an open track the default start is standing; flying needs a closed lap
    csv = tmp_path / "straight.csv"
    tr = straight_track(75.0)
    pd.DataFrame({"s_m": tr.s, "kappa_1pm": tr.kappa}).to_csv(csv, index=False)
    loaded = load_track(csv)
    assert not loaded.closed
    s = run_json(capsys, "qss", "--vehicle", "paper", "--track", str(csv))
    ref = qss.solve(load_vehicle("paper"), loaded, start="standing")
    assert s["lap_time_s"] == pytest.approx(ref.lap_time, rel=1e-12)
    assert s["min_speed_mps"] == 0.0
    rc, _, err = run(capsys, "qss", "--vehicle", "paper", "--track", str(csv),
                     "--start", "flying")
    assert_one_line_error(rc, err, "closed")
    v0 = run_json(capsys, "qss", "--vehicle", "paper", "--track", str(csv), "--v0", "5")
    assert v0["lap_time_s"] < s["lap_time_s"]


# --------------------------------------------------------------------- bad input
def bad_cases(tmp_path: Path) -> dict[str, tuple[list[str], list[str]]]:
    nan_csv = tum_csv(tmp_path / "nan_track.csv", nan_row=7)
    text_csv = tum_csv(tmp_path / "text_track.csv", text_row=3)
    wide_csv = tum_csv(tmp_path / "neg_width.csv", neg_width_row=5)
    car = tmp_path / "bad.toml"
    car.write_text(load_vehicle("paper").to_dict().__repr__())  # not TOML at all
    return {
        "unknown_vehicle": (["qss", "--vehicle", "no_such_car", "--track", "paper_800m"],
                            ["no_such_car", "paper"]),
        "bad_set_key": (["qss", "--vehicle", "paper", "--track", "paper_800m",
                         "--set", "driveline.fnal_drive=12"], ["fnal_drive", "final_drive"]),
        "malformed_set": (["qss", "--vehicle", "paper", "--track", "paper_800m",
                           "--set", "driveline.final_drive"], ["--set", "key=value"]),
        "negative_mass": (["qss", "--vehicle", "paper", "--track", "paper_800m",
                           "--set", "mass=-100"], ["mass", "> 0", "kg"]),
        "nan_track": (["qss", "--vehicle", "paper", "--track", str(nan_csv)],
                      [str(nan_csv), "line 9"]),
        "text_track": (["qss", "--vehicle", "paper", "--track", str(text_csv)],
                       [str(text_csv), "line 5"]),
        "negative_width": (["qss", "--vehicle", "paper", "--track", str(wide_csv)],
                           [str(wide_csv), "line 7"]),
        "unknown_track": (["qss", "--vehicle", "paper", "--track", "no_such_track"],
                          ["no_such_track"]),
        "invalid_toml": (["qss", "--vehicle", str(car), "--track", "paper_800m"],
                         [str(car), "TOML"]),
        "negative_ds": (["qss", "--vehicle", "paper", "--track", "paper_800m", "--ds", "-1"],
                        ["--ds", "> 0"]),
        "huge_ds": (["qss", "--vehicle", "paper", "--track", "paper_800m", "--ds", "5000"],
                    ["spacing"]),
        "bad_start": (["qss", "--vehicle", "paper", "--track", "paper_800m", "--start", "x"],
                      ["--start"]),
        "missing_track": (["qss", "--vehicle", "paper"], ["--track"]),
        "unknown_command": (["fly"], ["fly"]),
        "no_command": ([], ["COMMAND"]),
        "vehicle_show_bad": (["vehicle", "show", "paper", "--set", "gearbox.ratios=[1, 2]"],
                             ["[gearbox] ratios", "decreasing"]),
        "track_info_nan": (["track", "info", str(nan_csv)], [str(nan_csv)]),
    }


CASES = ["unknown_vehicle", "bad_set_key", "malformed_set", "negative_mass", "nan_track",
         "text_track", "negative_width",
         "unknown_track", "invalid_toml", "negative_ds", "huge_ds", "bad_start",
         "missing_track", "unknown_command", "no_command", "vehicle_show_bad",
         "track_info_nan"]


@pytest.mark.parametrize("case", CASES)
def test_bad_input_one_line_exit_2(capsys, tmp_path, case):
    argv, fragments = bad_cases(tmp_path)[case]
    rc, out, err = run(capsys, *argv)
    assert_one_line_error(rc, err, *fragments)


@pytest.mark.parametrize("case", ["negative_mass", "nan_track"])
def test_bad_input_subprocess_no_traceback(tmp_path, case):
    argv, fragments = bad_cases(tmp_path)[case]
    r = subprocess.run([console_script(), *argv], capture_output=True, text=True, timeout=300)
    assert_one_line_error(r.returncode, r.stderr, *fragments)
    assert r.stdout == ""


def test_help_exits_0(capsys):
    rc, out, _ = run(capsys, "qss", "--help")
    assert rc == 0 and "--vehicle" in out and "--set" in out


# --------------------------------------------------------------------- vehicle
def test_vehicle_list(capsys):
    rc, out, _ = run(capsys, "vehicle", "list")
    assert rc == 0
    assert "paper" in out and "fs_combustion" in out and "engine + motor" in out


def test_cache_info_and_clear(capsys, tmp_path, monkeypatch):
    """``hybridlap cache``: its entries by kind; ``clear`` removes them and nothing else."""
    from hybridlap import physics

    monkeypatch.setenv("HYBRIDLAP_CACHE_DIR", str(tmp_path))
    (tmp_path / "tracks").mkdir()
    keep = [tmp_path / "notes.txt", tmp_path / "tracks" / "notes.txt"]
    for p in keep:
        p.write_text("the user's own file")
    rc, out, _ = run(capsys, "cache", "info")
    assert rc == 0 and str(tmp_path) in out and "(empty)" in out
    load_track("fsds_competition_1")  # a fitted track
    physics._engine_tables.__wrapped__(load_vehicle("paper"), 0.005)  # engine tables
    rc, out, _ = run(capsys, "cache", "info")
    assert rc == 0
    lines = {ln.split()[0]: ln.split()[1] for ln in out.splitlines()[1:]}
    assert lines == {"engine_tables": "1", "tracks": "1"}, out
    rc, out, _ = run(capsys, "cache", "clear")
    assert rc == 0 and out.startswith("removed 2 files")
    assert not list(tmp_path.glob("*/*.npz"))
    assert all(p.read_text() == "the user's own file" for p in keep)
    rc, out, _ = run(capsys, "cache", "info")
    assert "(empty)" in out
    monkeypatch.setenv("HYBRIDLAP_CACHE_DIR", "")
    rc, out, _ = run(capsys, "cache", "clear")
    assert rc == 0 and "off" in out


def test_vehicle_show_is_toml_that_loads_back(capsys, tmp_path):
    rc, out, err = run(capsys, "vehicle", "show", "paper", "--set", "driveline.final_drive=12",
                       "--set", "engine.rev_limit_rpm=9500")
    assert rc == 0, err
    data = tomllib.loads(out)
    assert data["driveline"]["final_drive"] == 12
    assert data["engine"]["rev_limit_rpm"] == 9500
    assert "rev_limit_rpm = 9500  # rpm:" in out
    assert "mass = 369.7  # kg:" in out
    p = tmp_path / "shown.toml"
    p.write_text(out)
    want = load_vehicle("paper", {"driveline.final_drive": 12, "engine.rev_limit_rpm": 9500})
    got = load_vehicle(p)
    for path in ("mass", "driveline.final_drive", "engine.rev_limit", "motor.no_load_speed",
                 "battery.capacity", "chassis.max_steer"):
        assert got.get(path) == pytest.approx(want.get(path), rel=1e-11)
    assert got.gearbox == want.gearbox


def test_vehicle_show_engine_only_marks_absent_sections(capsys):
    rc, out, _ = run(capsys, "vehicle", "show", "fs_combustion")
    assert rc == 0
    assert "# [motor]: absent" in out
    assert "[motor]\n" not in out
    tomllib.loads(out)


# --------------------------------------------------------------------- track
def test_track_list(capsys):
    rc, out, _ = run(capsys, "track", "list")
    assert rc == 0
    rows = {line.split()[0]: line.split() for line in out.splitlines()[1:]}
    assert "paper_800m" in rows
    assert float(rows["paper_800m"][1]) == pytest.approx(load_track("paper_800m").length,
                                                         abs=0.05)
    assert rows["paper_800m"][2] == "yes"


def test_track_info_paper(capsys):
    rc, out, err = run(capsys, "track", "info", "paper_800m")
    assert rc == 0, err
    info = load_track("paper_800m").info()
    assert f"{info['length_m']:.2f} m" in out
    assert f"{info['min_radius_m']:.2f} m" in out
    assert "closure gap" in out and "spacing" in out and "width" in out
    assert "curvature smoothing" in out


def test_track_info_reports_smoothing_effect(capsys, tmp_path):
    path = tum_csv(tmp_path / "noisy_circle.csv", radius=30.0, n=150, noise=0.05)
    rc, out, err = run(capsys, "track", "info", str(path), "--smoothing", "0.5")
    assert rc == 0, err
    assert "QSS lap of the 'paper' car" in out
    eff = cli.smoothing_effect(str(path), smoothing=0.5)
    assert eff["applies"]
    rows = {r["label"]: r for r in eff["rows"]}
    assert set(rows) == {"none", "default", "given"}
    assert rows["none"]["smoothing_m"] == 0.0 and rows["given"]["smoothing_m"] == 0.5
    # interpolating noisy points gives tighter radii than smoothing them
    assert rows["none"]["min_radius_m"] < rows["default"]["min_radius_m"]
    assert rows["default"]["min_radius_m"] < 30.0
    assert rows["default"]["change_pct"] == 0.0
    for r in rows.values():
        assert math.isfinite(r["lap_time_s"]) and r["lap_time_s"] > 0
        assert f"{r['min_radius_m']:.2f}" in out
        assert f"{r['lap_time_s']:.3f}" in out
        t_def = rows["default"]["lap_time_s"]
        assert r["change_pct"] == pytest.approx(100 * (r["lap_time_s"] - t_def) / t_def)


def test_track_info_curvature_table_has_no_smoothing(capsys, tmp_path, circle_track):
    tr = circle_track(25.0)
    csv = tmp_path / "circle_kappa.csv"
    pd.DataFrame({"s_m": tr.s, "kappa_1pm": tr.kappa}).to_csv(csv, index=False)
    rc, out, err = run(capsys, "track", "info", str(csv))
    assert rc == 0, err
    assert "not applicable" in out


# --------------------------------------------------------------------- forwarding
FORWARDS = [("ocp", "hybridlap.cli.ocp"), ("batch", "hybridlap.engine.runner")]


@pytest.mark.parametrize("command, module", FORWARDS)
def test_forwarding_passes_flags_through(monkeypatch, command, module):
    seen = {}

    def fake_main(argv):
        seen["argv"] = argv
        return 3

    monkeypatch.setitem(sys.modules, module, types.SimpleNamespace(main=fake_main))
    argv = ["--vehicle", "paper", "--set", "driveline.final_drive=12", "-n", "5", "--help"]
    assert cli.main([command, *argv]) == 3
    assert seen["argv"] == argv


@pytest.mark.parametrize("command, module", FORWARDS)
def test_forwarding_missing_module_exits_2(monkeypatch, capsys, command, module):
    monkeypatch.setitem(sys.modules, module, None)  # makes the import fail
    rc, _, err = run(capsys, command, "--help")
    assert_one_line_error(rc, err, command, module)


def test_a_forwarded_study_names_itself_as_called(capsys):
    """``hybridlap gear-opt`` says so in its errors (it said python -m studies.gear_opt),
    and the study's own name is back afterwards."""
    from hybridlap.studies.gear_opt import app as go_app

    rc, _, err = run(capsys, "gear-opt", "--fd-range", "1:30:1001", "--quick")
    assert rc == 2 and err.startswith("hybridlap gear-opt: error: argument --fd-range"), err
    assert go_app.PROG == "python -m studies.gear_opt"
