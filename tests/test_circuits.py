"""The bundled circuits: each loads with sane figures, and the copies are unchanged."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from conftest import load_script

from hybridlap import bundled_tracks, load_track
from hybridlap.track import _segments_intersect

CIRCUITS = Path(next(iter(bundled_tracks().values()))).parent
SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
REQUIRED = {"paper_800m", "skidpad", "acceleration_75m", "fsds_competition_1", "norisring",
            "brands_hatch", "paul_ricard_logged", "toijala_lonlat"}
#: bundled copy -> (source under shared/data, its licence file under circuits/)
COPIES = {
    "fsds_competition_1.csv": ("tracks/formula_student/fsds_competition_1.csv",
                               "LICENSES/formula_student.txt"),
    "norisring.csv": ("tracks/tumftm/Norisring.csv", "LICENSES/tumftm.txt"),
    "brands_hatch.csv": ("tracks/tumftm/BrandsHatch.csv", "LICENSES/tumftm.txt"),
    "paul_ricard_logged.csv": ("laps/paul_ricard_logged.csv", "LICENSES/paul_ricard.txt"),
    "toijala_lonlat.txt": ("laps/toijala_lonlat.txt", "LICENSES/toijala.txt"),
}


def test_bundled_names() -> None:
    names = bundled_tracks()
    assert REQUIRED <= set(names)
    assert not any(n.lower().startswith(("readme", "license", "make_", "__")) for n in names)
    stems = [p.stem for p in CIRCUITS.iterdir() if p.suffix in (".csv", ".txt", ".gpx")]
    assert len(stems) == len(set(stems)) == len(names)


@pytest.mark.parametrize("name", sorted(REQUIRED))
def test_every_bundled_circuit_loads(name: str) -> None:
    tr = load_track(name)
    assert tr.n >= 3 and tr.length > 50.0
    assert np.all(np.isfinite(tr.kappa)) and np.all(np.isfinite(tr.x))
    assert np.all(tr.w_left >= 0) and np.all(tr.w_right >= 0)
    assert np.all(np.diff(tr.s) > 0) and tr.s[-1] < tr.length + 1e-9
    info = tr.info()
    assert info["length_m"] == tr.length and info["min_radius_m"] > 5.0
    if tr.closed and tr.meta["format"] != "logged":  # logged yaw rates drift (see below)
        step = max(1, tr.n // 800)
        assert _segments_intersect(tr.x[::step], tr.y[::step], True) is None


def test_paper_800m() -> None:
    tr = load_track("paper_800m")
    assert tr.closed and tr.meta["format"] == "segments"
    assert tr.length == pytest.approx(800.0, abs=1.0)
    assert tr.closure_gap < 0.03  # end point = start point within 3 cm
    assert tr.meta["net_heading_deg"] == pytest.approx(360.0, abs=0.05)
    radii = 1.0 / np.abs(tr.kappa[tr.kappa != 0])
    assert 6.0 <= radii.min() <= 8.0  # a hairpin
    assert 25.0 <= radii.max() <= 40.0  # a sweeper
    assert np.any(tr.kappa > 0) and np.any(tr.kappa < 0)  # left and right turns
    assert len(np.unique(np.round(radii, 6))) >= 6  # of different radii
    assert np.allclose(tr.w_left + tr.w_right, 4.0)
    assert np.max(np.diff(tr.s)) <= 0.5 + 1e-9
    # the drawn centreline closes and never crosses itself
    assert _segments_intersect(tr.x, tr.y, True) is None
    text = (CIRCUITS / "paper_800m.csv").read_text()
    assert "RECONSTRUCTION" in text and "# closed: true" in text


def test_paper_800m_matches_its_generator(tmp_path: Path) -> None:
    mod = load_script(CIRCUITS / "make_paper_800m.py")
    out = mod.write(tmp_path / "p.csv")
    assert out.read_text() == (CIRCUITS / "paper_800m.csv").read_text()


def test_skidpad() -> None:
    tr = load_track("skidpad")
    assert tr.closed
    assert tr.length == pytest.approx(2 * math.pi * 9.125, rel=1e-6)
    assert np.allclose(np.abs(tr.kappa), 1 / 9.125, rtol=1e-9)
    assert np.allclose(np.hypot(tr.x - tr.x.mean(), tr.y - tr.y.mean()), 9.125, rtol=1e-3)
    assert tr.closure_gap < 1e-3
    assert np.allclose(tr.w_left, 1.5) and np.allclose(tr.w_right, 1.5)
    text = (CIRCUITS / "skidpad.csv").read_text()
    assert "ONE FULL CIRCLE" in text and "AVERAGE of the left and right timed laps" in text


def test_acceleration_75m() -> None:
    tr = load_track("acceleration_75m")
    assert not tr.closed
    assert tr.length == pytest.approx(75.0)
    assert np.all(tr.kappa == 0.0)
    assert np.allclose(tr.w_left + tr.w_right, 3.0)


def test_third_party_circuit_figures() -> None:
    fs = load_track("fsds_competition_1")
    assert fs.closed and fs.meta["format"] == "fs" and fs.meta["input_points"] == 87
    assert fs.length == pytest.approx(339.0, rel=0.01)
    nori = load_track("norisring")
    assert nori.closed and nori.meta["format"] == "tum"
    assert nori.length == pytest.approx(2291.0, rel=0.005)  # database README: 2291 m
    bh = load_track("brands_hatch")
    assert bh.length == pytest.approx(3900.0, rel=0.005)
    gps = load_track("toijala_lonlat")
    assert gps.closed and gps.meta["format"] == "gps"
    assert 640.0 < gps.length < 700.0  # data README: about 680 m


def test_paul_ricard_logged_lap() -> None:
    tr = load_track("paul_ricard_logged")
    assert tr.closed and tr.meta["format"] == "logged" and tr.name == "Paul Ricard"
    assert 5700.0 < tr.length < 5800.0
    # curvature = yaw rate / speed, as a quick independent check on the raw rows
    rows = np.loadtxt(CIRCUITS / "paul_ricard_logged.csv", delimiter=",", skiprows=13)
    raw = np.radians(rows[:, 2]) / (rows[:, 1] / 3.6)
    k_at = np.interp(rows[:, 0], tr.s, tr.kappa)
    assert np.corrcoef(raw, k_at)[0, 1] > 0.98
    assert np.mean(np.abs(k_at)) == pytest.approx(np.mean(np.abs(raw)), rel=0.03)
    # the logged yaw rate does not quite close the lap; the drawn map is closed
    assert abs(tr.meta["heading_error_deg"]) < 60.0
    assert math.hypot(tr.x[-1] - tr.x[0], tr.y[-1] - tr.y[0]) < 3.0


@pytest.mark.parametrize("copy", sorted(COPIES))
def test_copies_unchanged_and_licensed(copy: str) -> None:
    src, licence = COPIES[copy]
    assert (CIRCUITS / licence).is_file()
    readme = (CIRCUITS / "README.md").read_text()
    assert Path(copy).stem in readme and licence in readme
    if not (SHARED / src).is_file():
        pytest.skip("shared reference data not available")
    assert (CIRCUITS / copy).read_bytes() == (SHARED / src).read_bytes()


def test_readme_names_every_circuit() -> None:
    readme = (CIRCUITS / "README.md").read_text()
    for name in bundled_tracks():
        assert f"`{name}`" in readme
