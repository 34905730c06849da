"""hybridlap view: loading every kind of RUN, the page's figures, and the page in Chromium."""

from __future__ import annotations

import json
import math
import os
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hybridlap.cli import app as cli
from hybridlap.view import cli as view_cli
from hybridlap.view.page import ROWS, channels_figure, time_delta
from hybridlap.view.runs import Run

import hybridlap
from hybridlap import view

#: the browser the test drives (Debian's package); HYBRIDLAP_CHROMIUM overrides it
CHROMIUM = os.environ.get("HYBRIDLAP_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]
#: where the screenshot goes besides tmp_path (CI can keep it)
SHOT_DIR = os.environ.get("HYBRIDLAP_VIEW_SHOTS")

SMALL_JOB = """
name = "view_small"
solver = "qss"
circuits = ["skidpad"]
vehicles = ["paper"]
[grid]
driveline.final_drive = {start = 1.5, stop = 12, num = 4}
driveline.motor_ratio = [1.0, 2.0, 3.0]
[qss]
start = "auto"
"""


def run(capsys, *argv: str) -> tuple[int, str, str]:
    rc = cli.main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    """Results folders written by the real commands: two QSS laps, an OCP lap, a batch."""
    tmp = tmp_path_factory.mktemp("view")
    out = {"qss": tmp / "qss", "qss_mr3": tmp / "qss_mr3", "ocp": tmp / "ocp",
           "batch": tmp / "batch"}
    assert cli.main(["qss", "--vehicle", "paper", "--track", "skidpad", "--out",
                     str(out["qss"]), "--json"]) == 0
    assert cli.main(["qss", "--vehicle", "paper", "--track", "skidpad", "--set",
                     "driveline.motor_ratio=3", "--out", str(out["qss_mr3"]), "--json"]) == 0
    assert cli.main(["ocp", "--vehicle", "paper", "--track", "skidpad", "--ds", "2",
                     "--out", str(out["ocp"]), "--json"]) == 0
    job = tmp / "job.toml"
    job.write_text(SMALL_JOB)
    assert cli.main(["batch", str(job), "--out", str(out["batch"]), "--workers", "1",
                     "--no-progress"]) == 0
    return out


# ------------------------------------------------------------------- loading
def test_load_run_reads_si_channels_back_through_the_mapping(folders):
    r = view.load_run(folders["qss"])
    ref = hybridlap.qss.solve(hybridlap.load_vehicle("paper"), hybridlap.load_track("skidpad"))
    assert r.success and r.solver == "qss" and r.lap_time == pytest.approx(ref.lap_time)
    # the file holds rpm, the Run rad/s again
    np.testing.assert_allclose(r.channels["engine_speed"], ref.channels["engine_speed"],
                               rtol=1e-12)
    np.testing.assert_allclose(r.channels["v"], ref.channels["v"], rtol=1e-12)
    assert r.final_drive == ref.params["final_drive"] and r.vehicle == "paper"
    # the car and the track come from the folder's run.json
    assert r.vehicle_params == hybridlap.load_vehicle("paper").to_dict()
    assert r.track_source == "skidpad"
    assert not r.has_line  # QSS drives the centreline
    o = view.load_run(folders["ocp"])
    assert o.solver == "ocp" and o.has_line and {"x", "y", "n"} <= set(o.channels)


def test_batch_folder_gives_its_grid_and_a_task_solved_again(folders):
    jr = sqlite_rows(folders["batch"])
    v = view.load(str(folders["batch"]))
    assert not v.runs and len(v.grids) == 1
    g = v.grids[0]
    assert g.lap_time.shape == (4, 3)
    assert list(g.final_drive) == [1.5, 5.0, 8.5, 12.0] and list(g.motor_ratio) == [1, 2, 3]
    best = min(jr, key=lambda r: r[1])
    assert g.best()[2] == best[1]
    # #best re-solves the fastest task from its stored inputs, to the same lap time
    v = view.load(f"{folders['batch']}#best")
    assert len(v.runs) == 1 and v.runs[0].lap_time == best[1]
    key = v.runs[0].source.rpartition("#")[2]
    assert [t for k, t in jr if k.startswith(key)] == [best[1]]
    assert view.load(str(folders["batch"]), task="best").runs[0].lap_time == best[1]
    slow = max(jr, key=lambda r: r[1])
    v = view.load(f"{folders['batch']}#{slow[0][:10]}")  # a key prefix
    assert v.runs[0].lap_time == slow[1] > best[1]


def sqlite_rows(folder: Path) -> list[tuple[str, float]]:
    import sqlite3

    conn = sqlite3.connect(folder / "journal.sqlite")
    try:
        return conn.execute("SELECT key, lap_time FROM tasks WHERE status = 'ok'").fetchall()
    finally:
        conn.close()


def test_study_folder_gives_grids_and_racing_lines(folders, tmp_path):
    ocp = view.load_run(folders["ocp"])
    ch = ocp.channels
    study = tmp_path / "gear_opt"
    study.mkdir()
    rows = [("skidpad", "flying", fd, mr, 10.0 + (fd - 3) ** 2 + (mr - 2) ** 2, True)
            for fd in (1.0, 3.0, 5.0) for mr in (1.0, 2.0, 3.0, 4.0)]
    pd.DataFrame(rows, columns=["circuit", "mode", "final_drive", "motor_ratio",
                                "lap_time_s", "success"]).to_csv(study / "grid.csv",
                                                                 index=False)
    pd.DataFrame({"s_m": ch["s"], "t_s": ch["t"], "x_m": ch["x"], "y_m": ch["y"],
                  "n_m": ch["n"], "xi_rad": ch["xi"], "v_mps": ch["v"]}).to_csv(
        study / "racing_line_skidpad.csv", index=False)
    pd.DataFrame([{"circuit": "skidpad", "solver": "ocp", "lap_time_s": ocp.lap_time,
                   "final_drive": 3.0, "motor_ratio": 2.0, "status": "Solve_Succeeded"}]
                 ).to_csv(study / "optimum.csv", index=False)
    v = view.load(str(study))
    assert len(v.grids) == 1 and v.grids[0].best() == (3.0, 2.0, 10.0)
    assert len(v.runs) == 1 and v.runs[0].has_line
    assert v.runs[0].lap_time == ocp.lap_time and v.runs[0].final_drive == 3.0


def test_spot_spec_parses_and_solves():
    assert view.parse_spot("out/qss") is None
    assert view.parse_spot("qss:paper@skidpad,driveline.final_drive=12") == (
        "qss", "paper", "skidpad", {"driveline.final_drive": "12"})
    r = view.load("qss:paper@skidpad,driveline.final_drive=12").runs[0]
    ref = hybridlap.qss.solve(hybridlap.load_vehicle("paper", {"driveline.final_drive": 12}),
                              hybridlap.load_track("skidpad"))
    assert r.lap_time == ref.lap_time and r.final_drive == 12


# ------------------------------------------------------------------- figures
def _const(label: str, v: float, length: float = 100.0) -> Run:
    s = np.linspace(0.0, length, 101)
    return Run(label, label, "qss", True, "ok", "", length / v, track="line",
               channels={"s": s, "t": s / v, "v": np.full_like(s, v)})


def test_time_delta_is_exact_for_constant_speeds():
    a, b = _const("a", 10.0), _const("b", 8.0)
    s = a.channels["s"]
    np.testing.assert_allclose(time_delta(a, b), s / 8.0 - s / 10.0, atol=1e-12)
    np.testing.assert_allclose(time_delta(a, a), 0.0, atol=1e-15)
    assert time_delta(a, _const("c", 8.0, length=150.0)) is None  # another track


def test_channel_rows_share_x_and_hover_names_units(folders):
    runs = [view.load_run(folders["qss"]), view.load_run(folders["ocp"])]
    fig = channels_figure(runs)
    # every row zooms with the bottom one (plotly: matching x axes)
    bottom = f"x{len(ROWS)}"  # both laps have every channel: all rows are there
    assert fig.layout[f"xaxis{len(ROWS)}"].title.text == "distance s (m)"
    assert all(fig.layout[f"xaxis{k if k > 1 else ''}"].matches == bottom
               for k in range(1, len(ROWS)))
    units = ("m/s", " s ", "gear", "rpm", " N", "ellipse", "kJ")
    for tr in fig.data:
        assert "s %{x:.1f} m" in tr.hovertemplate
        assert any(u in tr.hovertemplate for u in units), tr.hovertemplate
    rpm = [tr for tr in fig.data if "engine %{y:.0f} rpm" in tr.hovertemplate][0]
    np.testing.assert_allclose(rpm.y, runs[0].channels["engine_speed"] * 60 / (2 * math.pi))


# ------------------------------------------------------------------- command line
def test_view_writes_a_self_contained_page(capsys, folders, tmp_path, monkeypatch):
    opened: list[str] = []
    monkeypatch.setattr(view_cli.webbrowser, "open", lambda url: opened.append(url) or True)
    page = tmp_path / "v.html"
    rc, out, err = run(capsys, "view", str(folders["qss"]), str(folders["ocp"]), "--out",
                       str(page))
    assert rc == 0, err
    assert f"wrote {page}" in out and opened == [page.resolve().as_uri()]
    text = page.read_text()
    assert "<script src=" not in text  # plotly is embedded: no CDN, works offline
    for div in ("view-channels", "view-map", "view-map-delta", "view-ggv", "view-runs"):
        assert f'id="{div}"' in text


def test_no_browser_never_fails(capsys, folders, tmp_path, monkeypatch):
    def broken(url):
        raise RuntimeError("no display")

    monkeypatch.setattr(view_cli.webbrowser, "open", broken)
    rc, _, err = run(capsys, "view", str(folders["qss"]), "--out", str(tmp_path / "p.html"))
    assert rc == 0 and "no browser" in err


@pytest.mark.parametrize("spec, fragment", [
    ("{tmp}/nosuch", "nosuch"),
    ("{tmp}", "not a hybridlap results folder"),
    ("qss:paper@nosuchtrack", "nosuchtrack"),
    ("qss:paper", "VEHICLE@TRACK"),
    ("{batch}#ffffffffffff", "ffffffffffff"),
    ("{qss}#abc", "#KEY"),
])
def test_bad_run_is_one_line_naming_it_and_exit_2(capsys, folders, tmp_path, spec, fragment):
    spec = spec.format(tmp=tmp_path, batch=folders["batch"], qss=folders["qss"])
    rc, out, err = run(capsys, "view", spec, "--no-open", "--out", str(tmp_path / "x.html"))
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("hybridlap: error: "), err
    assert spec in lines[0] and fragment in lines[0]
    assert not (tmp_path / "x.html").exists()


def test_help_shows_every_run_form(capsys):
    rc, out, _ = run(capsys, "view", "--help")
    assert rc == 0
    for form in ("--out DIR", "grid.csv", "DIR#KEY", "#best", "SOLVER:VEHICLE@TRACK",
                 "--vehicle", "--no-open"):
        assert form in out


# ------------------------------------------------------------------- in a browser
def _browser():
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("playwright is not installed (pip install 'hybridlap[view]')")
    if not (os.path.isfile(CHROMIUM) and os.access(CHROMIUM, os.X_OK)):
        found = shutil.which("chromium")
        if found is None:
            pytest.skip(f"no Chromium at {CHROMIUM} (Debian: apt-get install chromium; or "
                        "set HYBRIDLAP_CHROMIUM)")
        return sync_playwright, found
    return sync_playwright, CHROMIUM


def test_page_in_chromium_has_data_in_every_plot_and_no_console_error(capsys, folders,
                                                                      tmp_path):
    sync_playwright, exe = _browser()
    page_path = tmp_path / "view.html"
    rc, _, err = run(capsys, "view", str(folders["qss"]), str(folders["qss_mr3"]),
                     str(folders["ocp"]), f"{folders['batch']}#best", "--no-open",
                     "--out", str(page_path))
    assert rc == 0, err
    shot = tmp_path / "view.png"
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS)
        try:
            pg = browser.new_page(viewport={"width": 1400, "height": 1000})
            errors: list[str] = []
            requests: list[str] = []
            pg.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            pg.on("pageerror", lambda e: errors.append(str(e)))

            def offline(route):  # the page must need nothing but its own file
                requests.append(route.request.url)
                if route.request.url.startswith("file:"):
                    route.continue_()
                else:
                    route.abort()

            pg.route("**/*", offline)
            pg.goto(page_path.resolve().as_uri())
            pg.wait_for_function("() => document.querySelectorAll('.js-plotly-plot')"
                                 ".length >= 5 && window.Plotly !== undefined")
            plots = pg.evaluate("""() => Array.from(document.querySelectorAll(
                '.js-plotly-plot')).map(d => ({id: d.id, traces: d._fullData.map(t =>
                (t.x ? t.x.length : 0) + (t.z ? t.z.length : 0))}))""")
            # a shared zoom: ranging the bottom row's x ranges the top row's too
            zoom = pg.evaluate("""async () => { const d = document.getElementById(
                'view-channels'); await Plotly.relayout(d, {'xaxis7.range': [5, 20]});
                return d._fullLayout.xaxis.range; }""")
            pg.screenshot(path=str(shot), full_page=True)
        finally:
            browser.close()
    assert errors == []
    assert not [u for u in requests if not u.startswith("file:")]
    ids = {p["id"] for p in plots}
    assert {"view-channels", "view-map", "view-map-delta", "view-ggv", "view-grid-0"} <= ids
    for p in plots:
        assert p["traces"] and all(n > 0 for n in p["traces"]), p
    assert zoom == pytest.approx([5, 20])
    png = shot.read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 50_000
    if SHOT_DIR:
        Path(SHOT_DIR).mkdir(parents=True, exist_ok=True)
        shutil.copy(shot, Path(SHOT_DIR) / "view.png")
    json.dumps(plots)  # plain data came back from the page


def test_view_sits_below_the_cli_and_loads_light():
    import ast
    import subprocess
    import sys

    root = Path(view.__file__).parent
    for f in root.glob("*.py"):
        for node in ast.walk(ast.parse(f.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            for n in names:
                assert not n.startswith(("hybridlap.cli", "hybridlap.engine",
                                         "hybridlap.studies")), (f.name, n)
    code = ("import sys, hybridlap.view\n"
            "bad = [m for m in ('hybridlap.cli', 'casadi', 'plotly', 'matplotlib') "
            "if m in sys.modules]\nassert not bad, bad\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr


def test_a_failed_lap_is_listed_not_plotted_and_keeps_colours(capsys, folders, tmp_path):
    failed = tmp_path / "failed"
    rc, _, _ = run(capsys, "qss", "--vehicle", "paper", "--track", "skidpad", "--set",
                   "driveline.final_drive=0.01", "--out", str(failed))
    assert rc == 1
    bad, good = view.load_run(failed), view.load_run(folders["qss"])
    assert not bad.success and not bad.has_lap and math.isnan(bad.lap_time)
    assert bad.status == "cannot_move"
    page = view.page([bad, good], tmp_path / "p.html")
    text = page.read_text()
    assert "cannot_move" in text and "1 run(s) without a lap" in text
    # the table's swatch and the plotted lines use the run's own colour
    assert bad.color != good.color
    fig = channels_figure([good])
    assert {tr.line.color for tr in fig.data} == {good.color}
