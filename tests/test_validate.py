"""Tests of ``python -m studies.validate``: the quick run passes, broken models fail it."""

from __future__ import annotations

import csv
import math
import re
from collections import OrderedDict

import numpy as np
import pytest

import hybridlap
import ocp.solver
import qss
from hybridlap import physics as ph
from studies import _validate_checks as vchecks
from studies import _validate_core as vc
from studies import validate


def _rows(out):
    with open(out / "checks.csv", newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    """One ``--quick`` run for the whole module: (exit code, output folder)."""
    out = tmp_path_factory.mktemp("validate_quick")
    rc = validate.main(["--quick", "--out", str(out), "--quiet"])
    return rc, out


# ---------------------------------------------------------------------------------
# the quick run
# ---------------------------------------------------------------------------------
def test_quick_run_passes(quick):
    rc, out = quick
    failed = [(r["category"], r["name"], r["measured"], r["tolerance"])
              for r in _rows(out) if r["status"] == "fail"]
    assert failed == []
    assert rc == 0


def test_checks_csv_has_every_category_with_passes(quick):
    _, out = quick
    rows = _rows(out)
    assert list(rows[0]) == list(validate.CSV_COLUMNS)
    assert {r["status"] for r in rows} <= {"pass", "fail", "info", "skipped"}
    for cat in vchecks.CATEGORIES:
        mine = [r for r in rows if r["category"] == cat]
        assert mine, f"no rows for {cat}"
        assert any(r["status"] == "pass" for r in mine), f"no passing row for {cat}"
        for r in mine:
            assert r["tolerance"], r
            if r["status"] in ("pass", "fail"):
                assert math.isfinite(float(r["measured"])), r
            if r["status"] == "skipped":
                assert r["detail"].startswith("skipped:"), r
    # Formula Student times are reported against the public figures, not pass/fail
    fs = [r for r in rows if r["category"] == "fs_sanity" and r["status"] == "info"]
    assert any("3.816" in r["tolerance"] for r in fs)
    assert any("4.974" in r["tolerance"] for r in fs)
    assert any("5.857" in r["tolerance"] for r in fs)
    names = " ".join(r["name"] for r in rows)
    for what in ("circle", "straight 75 m", "time to top speed", "zero width",
                 "mesh convergence", "racing line", "QSS along the OCP path",
                 "work-energy balance", "Paul Ricard", "friction-ellipse", "rev limit",
                 "inside the track edges", "t(s) from v(s)"):
        assert what in names, what


def test_report_links_existing_figures(quick):
    _, out = quick
    text = (out / "report.md").read_text(encoding="utf-8")
    assert "## Summary" in text and "| category | check | measured | tolerance | status |" \
        in text
    figs = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert len(figs) >= 6
    for f in figs:
        assert (out / f).is_file(), f
    assert (out / "plausibility.csv").is_file()
    assert list(out.glob("reference_*.csv"))


# ---------------------------------------------------------------------------------
# a deliberately broken model makes it fail
# ---------------------------------------------------------------------------------
def test_doubled_drag_on_the_qss_side_fails(tmp_path, monkeypatch):
    real = qss.solve

    def broken(vehicle, track, **kw):
        return real(vehicle.with_({"aero.cd_a": 2.0 * vehicle.aero.cd_a}), track, **kw)

    monkeypatch.setattr(qss, "solve", broken)
    # QSS runs in this process (broken); the OCP in two worker processes (not broken)
    rc = validate.main(["--quick", "--only", "exact", "--out", str(tmp_path), "--quiet",
                        "--jobs", "2"])
    assert rc == 1
    rows = _rows(tmp_path)
    assert {r["category"] for r in rows} == {"exact"}
    bad = [r for r in rows if r["status"] == "fail"]
    assert bad and all(": QSS" in r["name"] for r in bad)
    # the OCP side is untouched and still passes its circle checks
    assert all(r["status"] == "pass" for r in rows
               if r["name"].startswith("circle") and r["name"].endswith("OCP lap time"))


@pytest.mark.slow  # the broken OCP struggles for minutes; the QSS-side test runs in CI
def test_doubled_drag_in_physics_fails_the_ocp_side(tmp_path, monkeypatch):
    real = ph.drag
    monkeypatch.setattr(ph, "drag", lambda v, veh: 2.0 * real(v, veh))
    monkeypatch.setattr(ocp.solver, "_CACHE", OrderedDict())  # rebuild with the broken drag
    rc = validate.main(["--quick", "--only", "exact", "--out", str(tmp_path), "--quiet",
                        "--jobs", "1"])
    assert rc == 1
    bad = [r["name"] for r in _rows(tmp_path) if r["status"] == "fail"]
    assert any("OCP" in n for n in bad)


def test_bad_arguments_exit_2(tmp_path, capsys):
    assert validate.main(["--only", "nonsense", "--out", str(tmp_path)]) == 2
    assert "unknown category 'nonsense'" in capsys.readouterr().err
    assert validate.main(["--jobs", "0", "--out", str(tmp_path)]) == 2


# ---------------------------------------------------------------------------------
# the references and helpers, against closed forms
# ---------------------------------------------------------------------------------
def test_circle_reference_closed_forms():
    veh = hybridlap.load_vehicle("paper", **{"aero.cd_a": 0.0,
                                             "tyre.rolling_resistance": 0.0})
    for r in (3.0, 6.0):
        v, lim = vc.circle_speed_exact(r, veh)
        assert lim == "friction ellipse"
        assert v == pytest.approx(math.sqrt(veh.tyre.mu_y * hybridlap.params.G * r), rel=1e-12)
    aero = veh.with_({"aero.cl_a": 3.0})
    r = 5.0
    half_rho_cl = 0.5 * aero.aero.air_density * aero.aero.cl_a
    v2 = aero.tyre.mu_y * aero.mass * hybridlap.params.G / (aero.mass / r
                                                            - aero.tyre.mu_y * half_rho_cl)
    assert vc.circle_speed_exact(r, aero)[0] == pytest.approx(math.sqrt(v2), rel=1e-12)
    # a large circle is limited by the straight-line top speed
    v, lim = vc.circle_speed_exact(500.0, veh)
    assert lim == "top speed" and v == pytest.approx(ph.top_speed(veh))


def test_straight_line_reference_holds_top_speed():
    veh = hybridlap.load_vehicle("paper")  # reaches its motor's speed cap within 75 m
    ref = vc.straight_line_ode(veh, length=75.0, v_target=0.99 * ph.top_speed(veh))
    assert ref.v.max() == pytest.approx(ref.v_top, rel=1e-9)
    assert 0 < ref.t_target < ref.time_at
    assert 0 < ref.x_target < 75.0
    # QSS on a fine mesh agrees (it caps its speed at the top speed too)
    q = qss.solve(veh, vc.straight(75.0, 0.05), start="standing")
    assert q.lap_time == pytest.approx(ref.time_at, rel=1e-4)


def test_lateral_offsets_on_a_circle():
    tr = vc.circle(10.0, 200, 2.0)
    ang = np.linspace(0, 2 * np.pi, 50, endpoint=False)
    off = np.linspace(-1.5, 1.5, 50)
    # the circle starts at (0, 0) heading +x, centre (0, 10); left is towards the centre
    x = (10.0 - off) * np.sin(ang)
    y = 10.0 - (10.0 - off) * np.cos(ang)
    d, wl, wr = vc.lateral_offsets(tr, x, y)
    np.testing.assert_allclose(d, off, atol=2e-3)
    np.testing.assert_allclose(wl, 2.0)
    np.testing.assert_allclose(wr, 2.0)


def test_path_track_of_the_centreline_is_the_track():
    veh = hybridlap.load_vehicle("paper")
    tr = vc.mesh(hybridlap.load_track("skidpad"), n=100)
    res = qss.solve(veh, tr)  # n = xi = 0: the path is the centreline
    h = vc.path_steps(res, tr, closed=True)
    np.testing.assert_allclose(h, tr.ds)
    pt = vc.path_track(res, tr, closed=True)
    assert pt.length == pytest.approx(tr.length)
    assert qss.solve(veh, pt).lap_time == pytest.approx(res.lap_time, rel=1e-9)


def test_time_to_speed_interpolates_linearly_in_speed():
    res = hybridlap.LapResult("qss", True, "ok", "", 3.0, {
        "s": np.array([0.0, 1.0, 2.0, 3.0]), "t": np.array([0.0, 1.0, 2.0, 3.0]),
        "v": np.array([0.0, 2.0, 4.0, 4.0])})
    assert vc.time_to_speed(res, 3.0) == pytest.approx(1.5)
    assert math.isnan(vc.time_to_speed(res, 5.0))


def test_read_logged_parses_the_channels():
    path = hybridlap.bundled_tracks()["paul_ricard_logged"]
    lg = vchecks.read_logged(path)
    assert lg["s"][0] == 0.0 and np.all(np.diff(lg["s"]) > 0)
    assert lg["v"][0] == pytest.approx(206.3 / 3.6)
    assert lg["ay"][0] == pytest.approx(0.1 * vc.G0)
    assert lg["s"][-1] == pytest.approx(5762.0)


def test_plausibility_flags_a_broken_lap():
    cars = vc.vehicles()
    veh = cars["paper"]
    tr = vc.mesh(hybridlap.load_track("fsds_competition_1"), n=150)
    req = vc.qss_request("t", veh, tr, start="flying")
    res, wall = vc.solve_request(req)
    good = vchecks.plausibility_of(vc.LapRecord(req, res, wall))
    assert good.engine_force_viol <= 1e-6 and good.speed_over_top <= 1e-6
    assert good.min_dt > 0 and good.lap_time > 0
    fd = res.params["final_drive"]

    def broken(**change):
        ch = dict(res.channels, **change)
        lap = hybridlap.LapResult("qss", True, "ok", "", res.lap_time, ch, res.params,
                                  res.stats)
        return vchecks.plausibility_of(vc.LapRecord(req, lap, wall))

    v = res.channels["v"]
    over = ph.engine_force_max(v, fd, veh) + 10.0  # 10 N beyond the envelope
    assert broken(engine_force=over).engine_force_viol == pytest.approx(
        10.0 / (veh.mass * hybridlap.params.G), rel=1e-6)
    assert broken(v=v * 1.5).speed_over_top > 0.4
    assert broken(brake_force=res.channels["brake_force"] + 1e4).ellipse_over > 0
    assert broken(brake_force=res.channels["brake_force"] - 100.0).brake_neg > 0


def test_checks_fail_on_nan():
    assert vc.check_le("x", "a", math.nan, 1.0).status == "fail"
    assert vc.check_ge("x", "a", math.nan, 1.0).status == "fail"
    assert vc.check_le("x", "a", 0.5, 1.0).status == "pass"
    assert vc.check_gt("x", "a", 0.0, 0.0).status == "fail"


@pytest.mark.slow
def test_full_run_passes(tmp_path):
    rc = validate.main(["--out", str(tmp_path), "--quiet"])
    failed = [(r["category"], r["name"]) for r in _rows(tmp_path) if r["status"] == "fail"]
    assert failed == []
    assert rc == 0
