"""Adaptive track smoothing: clean points kept, noisy points smoothed, the choice recorded."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hybridlap.cli import main as cli_main

from hybridlap import InputError, load_track, load_vehicle, qss
from hybridlap.smoothing import KAPPA_NOISE_TOL, noise_estimate, parse_option, smooth
from hybridlap.track import Track

A, B = 60.0, 25.0  # m, ellipse semi-axes; exact minimum radius B^2 / A
N_ELLIPSE = 1200


def write_tum(path: Path, x: np.ndarray, y: np.ndarray, w: float = 3.0) -> Path:
    rows = [f"{a:.6f},{b:.6f},{w},{w}" for a, b in zip(x, y, strict=True)]
    path.write_text("# x_m,y_m,w_tr_right_m,w_tr_left_m\n" + "\n".join(rows) + "\n")
    return path


def ellipse(noise: float = 0.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    t = np.linspace(0.0, 2.0 * math.pi, N_ELLIPSE, endpoint=False)
    x, y = A * np.cos(t), B * np.sin(t)
    if noise:
        rng = np.random.default_rng(seed)
        x, y = x + noise * rng.standard_normal(x.size), y + noise * rng.standard_normal(x.size)
    return x, y


@pytest.fixture(scope="module")
def car():
    # corner-limited gearing (not held at the motor's speed cap)
    return load_vehicle("paper").with_({"driveline.final_drive": 2.0,
                                        "driveline.motor_ratio": 1.0})


@pytest.fixture(scope="module")
def ellipse_files(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("ellipse")
    return {"clean": write_tum(d / "ellipse.csv", *ellipse()),
            "noisy": write_tum(d / "ellipse_5cm.csv", *ellipse(0.05, seed=3))}


def lap(car, track: Track) -> float:
    res = qss.solve(car, track, start="flying")
    assert res.success, res.message
    return float(res.lap_time)


def min_radius(track: Track) -> float:
    return 1.0 / float(np.max(np.abs(track.kappa)))


def test_clean_ellipse_keeps_its_curvature(car, ellipse_files) -> None:
    auto = load_track(ellipse_files["clean"])
    raw = load_track(ellipse_files["clean"], smoothing=0)
    assert auto.meta["smoothing_method"] == "auto"
    assert min_radius(auto) == pytest.approx(B * B / A, rel=0.01)
    assert lap(car, auto) == pytest.approx(lap(car, raw), rel=0.002)
    # the fixed 0.10 m RMS shift of old opens the tightest radius by several %
    fixed = load_track(ellipse_files["clean"], smoothing=0.10)
    assert min_radius(fixed) > 1.04 * B * B / A
    assert auto.meta["smoothing_m"] < 0.01 * fixed.meta["smoothing_m"]


def test_noisy_ellipse_gives_the_clean_lap(car, ellipse_files) -> None:
    clean = lap(car, load_track(ellipse_files["clean"], smoothing=0))
    tr = load_track(ellipse_files["noisy"])
    assert tr.meta["smoothing_noise_m"] == pytest.approx(0.05, rel=0.15)
    assert tr.meta["smoothing_lambda_m3"] > 0
    assert tr.meta["smoothing_kappa_noise_1pm"] == pytest.approx(KAPPA_NOISE_TOL, rel=0.01)
    assert lap(car, tr) == pytest.approx(clean, rel=0.005)
    assert min_radius(tr) == pytest.approx(B * B / A, rel=0.08)
    assert f"noise {tr.meta['smoothing_noise_m']:.2g} m" in tr.meta["smoothing_choice"]


def test_tum_skidpad_circle_keeps_its_radius(tmp_path: Path) -> None:
    r = 9.125  # m, the Formula Student skidpad centreline
    th = np.linspace(0.0, 2.0 * math.pi, 60, endpoint=False)
    tr = load_track(write_tum(tmp_path / "skid.csv", r * np.cos(th), r * np.sin(th)))
    radius = 1.0 / np.abs(tr.kappa)
    assert np.max(np.abs(radius - r)) < 0.005 * r
    assert tr.length == pytest.approx(2 * math.pi * r, rel=0.005)


def test_predicted_curvature_noise_is_what_is_left() -> None:
    # noise on an open straight: every bit of curvature after smoothing is noise, so its
    # RMS is the curvature noise the weight was chosen for
    rng = np.random.default_rng(11)
    x = np.arange(0.0, 400.0, 0.5)
    sig = 0.03
    y = sig * rng.standard_normal(x.size)
    x = x + sig * rng.standard_normal(x.size)
    xs, ys, rep = smooth(x, y, False, "auto")
    assert rep.noise_m == pytest.approx(sig, rel=0.15)
    tr = Track.from_xy(xs, ys, closed=False, smoothing=0.0, ds=0.5)
    inner = tr.kappa[40:-40]  # away from the ends
    assert math.sqrt(np.mean(inner ** 2)) == pytest.approx(KAPPA_NOISE_TOL, rel=0.4)


def test_noise_estimate_white_noise_and_clean_curve() -> None:
    rng = np.random.default_rng(5)
    th = np.linspace(0.0, 2.0 * math.pi, 2000, endpoint=False)
    x, y = 80 * np.cos(th), 50 * np.sin(th)
    assert noise_estimate(x, y, True) < 1e-6
    sig = 0.2
    est = noise_estimate(x + sig * rng.standard_normal(x.size),
                         y + sig * rng.standard_normal(x.size), True)
    assert est == pytest.approx(sig, rel=0.1)


def test_given_rms_and_off(ellipse_files) -> None:
    tr = load_track(ellipse_files["clean"], smoothing=0.2)
    assert tr.meta["smoothing_method"] == "rms"
    assert tr.meta["smoothing_m"] == pytest.approx(0.2, rel=0.02)
    off = load_track(ellipse_files["clean"], smoothing=0)
    assert off.meta["smoothing_method"] == "none"
    assert off.meta["smoothing_max_shift_m"] == 0.0


@pytest.mark.parametrize("name", ["norisring", "brands_hatch", "fsds_competition_1",
                                  "toijala_lonlat"])
def test_bundled_point_tracks_load(car, name: str) -> None:
    tr = load_track(name)
    assert tr.meta["smoothing_method"] == "auto"
    assert tr.meta["smoothing_choice"].startswith("auto: estimated point noise")
    t_auto = lap(car, tr)
    t_raw = lap(car, load_track(name, smoothing=0))
    # smoothing only opens corners, and by at most a few % of the lap
    assert 0.85 * t_raw < t_auto <= t_raw * (1 + 1e-6)


@pytest.mark.parametrize("bad", [-0.1, float("nan"), "fast", True])
def test_bad_smoothing_is_an_input_error(bad) -> None:
    with pytest.raises(InputError, match="smoothing must be 'auto' or a number >= 0"):
        parse_option(bad)
    with pytest.raises(InputError, match="skidpad: smoothing"):
        load_track("skidpad", smoothing=bad)


def test_parse_option_values() -> None:
    assert parse_option("AUTO") == "auto"
    assert parse_option("0.25") == 0.25
    assert parse_option(0) == 0.0
    assert parse_option(None) is None


@pytest.mark.parametrize("argv", [
    ["qss", "--vehicle", "paper", "--track", "norisring", "--smoothing", "-1"],
    ["track", "info", "norisring", "--smoothing", "-1"],
    ["ocp", "--vehicle", "paper", "--track", "norisring", "--smoothing", "-1"],
])
def test_cli_negative_smoothing_one_line(capsys, argv) -> None:
    assert cli_main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "--smoothing" in err and "got '-1'" in err


def test_cli_qss_smoothing_option(capsys) -> None:
    import json

    laps = {}
    for sm in ("auto", "0.5"):
        assert cli_main(["qss", "--vehicle", "paper", "--track", "toijala_lonlat",
                         "--smoothing", sm, "--json"]) == 0
        laps[sm] = json.loads(capsys.readouterr().out)["lap_time_s"]
    assert laps["auto"] != laps["0.5"]


def test_track_info_says_what_was_chosen(capsys) -> None:
    assert cli_main(["track", "info", "fsds_competition_1"]) == 0
    out = capsys.readouterr().out
    assert "smoothing choice" in out and "estimated point noise" in out
    assert "smoothing lambda" in out and "m3" in out


def test_coarse_points_move_no_more_than_their_noise() -> None:
    # Formula Student cone midpoints 4 m apart: the weight for the curvature aim would round
    # the hairpins off, so the points move by the noise's own distance and no more
    tr = load_track("fsds_competition_1")
    cap = math.sqrt(2.0) * tr.meta["smoothing_noise_m"]
    assert tr.meta["smoothing_m"] == pytest.approx(cap, rel=0.02)
    assert tr.meta["smoothing_kappa_noise_1pm"] > KAPPA_NOISE_TOL
    assert "the most it may" in tr.meta["smoothing_choice"]
    # the 5 cm ellipse is not capped: its shift stays under its noise's distance
    x, y = ellipse(0.05, seed=3)
    _, _, rep = smooth(x, y, True, "auto")
    assert rep.rms_shift_m < math.sqrt(2.0) * rep.noise_m
    assert rep.kappa_noise == pytest.approx(KAPPA_NOISE_TOL, rel=0.01)


def test_track_from_xy_adapts_its_smoothing_by_default():
    """``Track.from_xy`` smooths as the loaders do: a clean ellipse keeps its radius."""
    t = np.linspace(0.0, 2 * np.pi, 1200, endpoint=False)
    x, y = 60.0 * np.cos(t), 25.0 * np.sin(t)
    exact = 25.0 ** 2 / 60.0
    auto = Track.from_xy(x, y, closed=True)
    fixed = Track.from_xy(x, y, closed=True, smoothing=0.10)
    assert 1.0 / np.abs(auto.kappa).max() == pytest.approx(exact, rel=0.01)
    assert 1.0 / np.abs(fixed.kappa).max() > 1.05 * exact  # the old fixed default


@pytest.mark.parametrize("bad", ["lots", -0.1, float("nan"), True])
def test_track_from_xy_bad_smoothing_is_one_error(bad):
    t = np.linspace(0.0, 2 * np.pi, 200, endpoint=False)
    with pytest.raises(InputError, match="smoothing must be 'auto' or a distance >= 0 m"):
        Track.from_xy(30 * np.cos(t), 30 * np.sin(t), closed=True, smoothing=bad)
