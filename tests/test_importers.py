"""Track importers: round trips on a circle, format detection, and bad input."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

import hybridlap
from hybridlap import InputError, Track, load_track
from hybridlap.importers import (
    DEFAULT_SMOOTHING_BY_FORMAT,
    detect_format,
    smooth_xy,
    write_curvature_table,
)

ROOT = Path(__file__).resolve().parents[1]
R = 20.0  # m, the round-trip circle
LAP = 2.0 * math.pi * R
LAT0, LON0 = 61.1, 23.8  # deg, near the Toijala trace

# ----------------------------------------------------------------- writers


def circle_xy(n: int, radius: float = R) -> tuple[np.ndarray, np.ndarray]:
    th = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    return radius * np.cos(th), radius * np.sin(th)  # counter-clockwise: turning left


def write_tum(path: Path, x, y, wr=1.5, wl=1.5, extra: str = "") -> Path:
    wr = np.broadcast_to(wr, np.shape(x))
    wl = np.broadcast_to(wl, np.shape(x))
    rows = [f"{a:.6f},{b:.6f},{c:.3f},{d:.3f}" for a, b, c, d in zip(x, y, wr, wl, strict=True)]
    path.write_text(extra + "# x_m,y_m,w_tr_right_m,w_tr_left_m\n" + "\n".join(rows) + "\n")
    return path


def write_fs(path: Path, x, y, w=1.5, extra: str = "") -> Path:
    rows = [f"{a:.6f},{b:.6f},{w},{w}" for a, b in zip(x, y, strict=True)]
    path.write_text(extra + "x,y,right_width,left_width\n" + "\n".join(rows) + "\n")
    return path


def write_segments(path: Path, rows: list[str], head: str = "# closed: true\n") -> Path:
    path.write_text(head + "Type,Section Length [m],Corner Radius [m]\n" + "\n".join(rows)
                    + "\n")
    return path


def enu_to_lonlat(e, n, lat0: float = LAT0, lon0: float = LON0):
    """Exact WGS-84: local tangent-plane (east, north) at (lat0, lon0) -> lon, lat (deg).

    Independent of the loader's equirectangular projection: ENU -> ECEF -> geodetic
    (Bowring iteration).
    """
    a, f = 6378137.0, 1.0 / 298.257223563
    e2 = f * (2.0 - f)
    p, lam = math.radians(lat0), math.radians(lon0)
    n0 = a / math.sqrt(1.0 - e2 * math.sin(p) ** 2)
    x0 = n0 * math.cos(p) * math.cos(lam)
    y0 = n0 * math.cos(p) * math.sin(lam)
    z0 = n0 * (1.0 - e2) * math.sin(p)
    e, n = np.asarray(e), np.asarray(n)
    X = x0 - math.sin(lam) * e - math.sin(p) * math.cos(lam) * n
    Y = y0 + math.cos(lam) * e - math.sin(p) * math.sin(lam) * n
    Z = z0 + math.cos(p) * n
    lon = np.arctan2(Y, X)
    r = np.hypot(X, Y)
    lat = np.arctan2(Z, r * (1.0 - e2))
    for _ in range(8):
        nn = a / np.sqrt(1.0 - e2 * np.sin(lat) ** 2)
        h = r / np.cos(lat) - nn
        lat = np.arctan2(Z, r * (1.0 - e2 * nn / (nn + h)))
    return np.degrees(lon), np.degrees(lat)


def write_lonlat(path: Path, lon, lat, header: str = "", sep: str = "\t") -> Path:
    rows = [f"{a:.10f}{sep}{b:.10f}" for a, b in zip(lon, lat, strict=True)]
    path.write_text(header + "\n".join(rows) + "\n")
    return path


def write_gpx(path: Path, lon, lat) -> Path:
    pts = "\n".join(f'      <trkpt lat="{b:.10f}" lon="{a:.10f}"><ele>100</ele></trkpt>'
                    for a, b in zip(lon, lat, strict=True))
    path.write_text('<?xml version="1.0" encoding="UTF-8"?>\n'
                    '<gpx version="1.1" creator="test" xmlns="http://www.topografix.com/GPX/1/1">\n'
                    "  <trk><name>circle</name>\n    <trkseg>\n" + pts +
                    "\n    </trkseg>\n  </trk>\n</gpx>\n")
    return path


def write_logged(path: Path, dist, speed_kmh, yaw_degs, config: str = "Closed",
                 mirror: str = "Off", freq: float = 50.0) -> Path:
    head = ["Format,OpenTRACK,,,,,,", "Name,Circle,,,,,,", "Country,Test,,,,,,",
            "City,Test,,,,,,", "Type,Permanent,,,,,,", f"Config,{config},,,,,,",
            "Direction,Forward,,,,,,", f"Mirror,{mirror},,,,,,",
            f"Export Frequency,{freq:g},Hz,,,,,", ",,,,,,,",
            "Distance,Speed,Yaw Velocity,Lateral Acceleration,Elevation,Banking,Grip Factor,"
            "Sector", "m,km/h,deg/s,G,m,deg,,", ",,,,,,,"]
    rows = [f"{d:.3f},{v:.3f},{w:.5f},0,0,0,1,1"
            for d, v, w in zip(dist, speed_kmh, yaw_degs, strict=True)]
    path.write_text("\n".join(head + rows) + "\n")
    return path


def kappa_rms_rel(track: Track, radius: float = R) -> float:
    """RMS curvature error relative to 1/radius."""
    return float(np.sqrt(np.mean((track.kappa - 1.0 / radius) ** 2)) * radius)


# ----------------------------------------------------------------- round trips


@pytest.fixture
def circle_files(tmp_path: Path) -> dict[str, Path]:
    """The R = 20 m circle written in every exact format."""
    x, y = circle_xy(26)  # about 4.8 m apart, as the TUM database
    files = {
        "tum": write_tum(tmp_path / "c_tum.csv", x, y),
        "fs": write_fs(tmp_path / "c_fs.csv", *circle_xy(32)),
        "segments": write_segments(tmp_path / "c_seg.csv", [f"Left,{LAP:.6f},{R}"]),
    }
    s = np.linspace(0.0, LAP, 126, endpoint=False)
    (tmp_path / "c_kappa.csv").write_text(
        "# closed: true\n" f"# length_m: {LAP:.6f}\n" "s_m,kappa_1pm\n"
        + "\n".join(f"{v:.6f},{1 / R:.9f}" for v in s) + "\n")
    files["curvature"] = tmp_path / "c_kappa.csv"
    # a logged lap at 36 km/h (10 m/s) and 0.5 rad/s: curvature 0.05 1/m, 50 Hz
    d = np.arange(0.0, LAP, 0.2)
    d = np.append(d, LAP)
    files["logged"] = write_logged(tmp_path / "c_logged.csv", d, np.full(d.size, 36.0),
                                   np.full(d.size, math.degrees(0.5)))
    lon, lat = enu_to_lonlat(*circle_xy(42))  # 3 m apart
    files["gps"] = write_lonlat(tmp_path / "c_lonlat.txt", lon, lat)
    files["gpx"] = write_gpx(tmp_path / "c.gpx", lon, lat)
    return files


@pytest.mark.parametrize("fmt", ["tum", "fs", "segments", "curvature", "logged", "gps", "gpx"])
def test_circle_round_trip_exact(circle_files: dict[str, Path], fmt: str) -> None:
    # exact (noise-free) points, interpolated: length within 0.5 %, curvature RMS within 1 %
    path = circle_files[fmt]
    assert detect_format(path) == fmt
    tr = load_track(path, smoothing=0.0)
    assert tr.meta["format"] == fmt
    assert tr.closed
    assert tr.length == pytest.approx(LAP, rel=5e-3)
    assert kappa_rms_rel(tr) < 0.01
    assert np.all(tr.kappa > 0)  # counter-clockwise is a left turn
    # the drawn centreline is the circle (position up to a shift and rotation)
    radius = np.hypot(tr.x - tr.x.mean(), tr.y - tr.y.mean())
    assert np.max(np.abs(radius - R)) < 0.02 * R


@pytest.mark.parametrize("fmt", ["tum", "fs"])
def test_circle_given_smoothing_has_no_ripple(circle_files: dict[str, Path], fmt: str) -> None:
    # a given 0.10 m RMS smoothing shrinks the circle by about 0.10 m, uniformly
    sm = 0.10
    tr = load_track(circle_files[fmt], smoothing=sm)
    assert tr.meta["smoothing_method"] == "rms"
    assert tr.meta["smoothing_m"] == pytest.approx(sm, rel=0.02)
    assert tr.length == pytest.approx(2 * math.pi * (R - sm), rel=2e-3)
    assert np.std(tr.kappa) * R < 0.005  # constant curvature: no ripple
    assert kappa_rms_rel(tr) < 0.01


@pytest.mark.parametrize("ext", ["txt", "gpx"])
def test_noisy_gps_circle(tmp_path: Path, ext: str) -> None:
    # 0.2 m RMS position noise, 3 m spacing, default ("auto") smoothing: the circle
    # shrinks by about the shift, so length and curvature carry a bias of a few %; the
    # tolerance is 4 % on both.
    rng = np.random.default_rng(7)
    x, y = circle_xy(42)
    x, y = x + 0.2 * rng.standard_normal(x.size), y + 0.2 * rng.standard_normal(y.size)
    lon, lat = enu_to_lonlat(x, y)
    path = (write_gpx(tmp_path / "n.gpx", lon, lat) if ext == "gpx"
            else write_lonlat(tmp_path / "n.txt", lon, lat, sep=","))
    tr = load_track(path)
    assert DEFAULT_SMOOTHING_BY_FORMAT["gps"] == "auto"
    assert tr.meta["smoothing_method"] == "auto"
    assert tr.meta["smoothing_noise_m"] == pytest.approx(0.2, rel=0.5)
    assert tr.closed
    assert tr.length == pytest.approx(LAP, rel=0.04)
    assert kappa_rms_rel(tr) < 0.04
    # interpolating the noise instead gives a far rougher curvature
    assert kappa_rms_rel(load_track(path, smoothing=0.0)) > 2 * kappa_rms_rel(tr)


def test_gps_projection_scale_on_a_1km_circle(tmp_path: Path) -> None:
    # R = 160 m (1005 m lap) at 61 deg N: the projection keeps lengths within 0.02 %
    lon, lat = enu_to_lonlat(*circle_xy(400, 160.0))
    tr = load_track(write_lonlat(tmp_path / "big.txt", lon, lat), smoothing=0.0)
    assert tr.length == pytest.approx(2 * math.pi * 160.0, rel=2e-4)
    assert tr.meta["lat0_deg"] == pytest.approx(LAT0, abs=1e-3)


def test_gps_header_columns_and_overlap_trim(tmp_path: Path) -> None:
    # latitude first, named in a header; the trace runs 1.1 laps: cut back to one lap
    n = 60
    th = np.linspace(0.0, 2.2 * math.pi, int(n * 1.1), endpoint=False)
    lon, lat = enu_to_lonlat(R * np.cos(th), R * np.sin(th))
    path = tmp_path / "latlon.csv"
    path.write_text("lat,lon,ele\n" + "\n".join(
        f"{b:.10f},{a:.10f},12.0" for a, b in zip(lon, lat, strict=True)) + "\n")
    tr = load_track(path, smoothing=0.0)
    assert tr.closed
    assert tr.length == pytest.approx(LAP, rel=5e-3)


def test_open_gps_trace(tmp_path: Path) -> None:
    # a half circle is open
    th = np.linspace(0.0, math.pi, 40)
    lon, lat = enu_to_lonlat(R * np.cos(th), R * np.sin(th))
    tr = load_track(write_lonlat(tmp_path / "half.txt", lon, lat, sep=" "), smoothing=0.0)
    assert not tr.closed
    assert tr.length == pytest.approx(math.pi * R, rel=5e-3)


def test_curvature_table_round_trip(tmp_path: Path) -> None:
    src = load_track("norisring")
    path = write_curvature_table(src, tmp_path / "nori.csv")
    back = load_track(path)
    assert back.meta["format"] == "curvature"
    assert back.closed and back.name == src.name
    assert back.length == pytest.approx(src.length, abs=1e-5)
    np.testing.assert_allclose(back.s, src.s, atol=1e-5)
    np.testing.assert_allclose(back.kappa, src.kappa, atol=1e-8)
    np.testing.assert_allclose(back.w_left, src.w_left, atol=1e-4)


def test_tum_raceline_without_widths(tmp_path: Path) -> None:
    x, y = circle_xy(26)
    p = tmp_path / "raceline.csv"
    p.write_text("# x_m,y_m\n" + "\n".join(f"{a},{b}" for a, b in zip(x, y, strict=True)))
    tr = load_track(p, smoothing=0.0)
    assert tr.meta["format"] == "tum" and np.all(tr.w_left == 0.0)
    assert tr.length == pytest.approx(LAP, rel=5e-3)


def test_curvature_table_open_and_widths(tmp_path: Path) -> None:
    path = tmp_path / "open.csv"
    s = np.linspace(10.0, 110.0, 101)  # starts at 10 m: shifted to 0
    k = np.where((s > 40) & (s < 70), 0.05, 0.0)
    path.write_text("s_m,kappa_1pm,w_left_m,w_right_m\n" + "\n".join(
        f"{a},{b},2.0,1.0" for a, b in zip(s, k, strict=True)) + "\n")
    tr = load_track(path)
    assert not tr.closed
    assert tr.length == pytest.approx(100.0)
    assert tr.s[0] == 0.0
    assert np.all(tr.w_left == 2.0) and np.all(tr.w_right == 1.0)
    back = load_track(write_curvature_table(tr, tmp_path / "again.csv"))
    assert not back.closed and back.length == pytest.approx(tr.length)


def test_segments_sample_corners_exactly(tmp_path: Path) -> None:
    # 7.3 m and 12.1 m segments are not multiples of 0.5 m: boundaries still land on points
    rows = ["Straight,12.1,0", "Left,7.3,8", "Right,30.0,25", "Straight,5.05,"]
    tr = load_track(write_segments(tmp_path / "open.csv", rows, head="# closed: false\n"
                                   "# w_left_m: 1.0\n# w_right_m: 2.5\n"))
    assert not tr.closed
    assert tr.length == pytest.approx(54.45)
    assert np.max(np.diff(tr.s)) <= 0.5 + 1e-12
    for b in (12.1, 19.4, 49.4):
        assert np.min(np.abs(tr.s - b)) < 1e-9
    # the tighter curvature holds on the whole corner, from entry point to exit point
    on = (tr.s >= 12.1 - 1e-9) & (tr.s <= 19.4 + 1e-9)
    assert np.all(tr.kappa[on] == pytest.approx(1 / 8))
    assert np.all(tr.kappa[(tr.s > 19.4 + 1e-9) & (tr.s <= 49.4 + 1e-9)] == pytest.approx(-1 / 25))
    assert np.all(tr.kappa[tr.s < 12.1 - 1e-9] == 0.0)
    # exact arcs: the end heading is the sum of the corner angles
    assert tr.meta["net_heading_deg"] == pytest.approx(math.degrees(7.3 / 8 - 30.0 / 25))
    assert np.all(tr.w_left == 1.0) and np.all(tr.w_right == 2.5)
    # ds makes the sampling finer
    fine = load_track(tmp_path / "open.csv", ds=0.1)
    assert np.max(np.diff(fine.s)) <= 0.1 + 1e-12 and fine.length == pytest.approx(54.45)


def test_segments_openlap_info_rows(tmp_path: Path) -> None:
    # OpenLAP info rows instead of comments: Config decides closure, Mirror flips turns
    body = [f"Right,{LAP:.6f},{R}"]
    a = load_track(write_segments(tmp_path / "a.csv", body,
                                  head="Name,Test\nConfig,Closed\nMirror,Off\n"))
    b = load_track(write_segments(tmp_path / "b.csv", body,
                                  head="Name,Test\nConfig,Closed\nMirror,On\n"))
    assert a.closed and b.closed and a.name == "Test"
    assert np.all(a.kappa < 0) and np.all(b.kappa > 0)
    # undeclared: a full circle is closed, a half circle open
    c = load_track(write_segments(tmp_path / "c.csv", body, head=""))
    d = load_track(write_segments(tmp_path / "d.csv", [f"Left,{LAP / 2:.6f},{R}"], head=""))
    assert c.closed and not d.closed
    # driven backward: the segments in reverse order, left and right swapped
    e = load_track(write_segments(tmp_path / "e.csv", ["Left,10,5", "Straight,20,0"],
                                  head="Direction,Backward\nConfig,Open\n"))
    assert not e.closed and e.length == pytest.approx(30.0)
    assert np.all(e.kappa[e.s < 20.0 - 1e-9] == 0.0)
    assert np.all(e.kappa[e.s >= 20.0 - 1e-9] == pytest.approx(-0.2))


def test_logged_mirror_and_open(tmp_path: Path) -> None:
    d = np.arange(0.0, 50.0, 0.2)
    p = write_logged(tmp_path / "o.csv", d, np.full(d.size, 72.0), np.full(d.size, -20.0),
                     config="Open", mirror="On")
    tr = load_track(p)
    assert not tr.closed
    # mirrored right turn at 20 m/s, -20 deg/s: curvature +0.349/20 1/m
    assert np.allclose(tr.kappa, math.radians(20.0) / 20.0, rtol=1e-6)
    assert tr.length == pytest.approx(d[-1])


def test_smoothing_and_ds_options(circle_files: dict[str, Path]) -> None:
    tr = load_track(circle_files["tum"], ds=0.25, smoothing=0.0)
    assert np.mean(tr.ds) == pytest.approx(0.25, rel=0.01)
    assert tr.meta["smoothing_m"] == 0.0
    seg = load_track(circle_files["segments"], ds=2.0)
    assert np.max(seg.ds) <= 2.0
    cur = load_track(circle_files["curvature"], ds=3.0)
    assert np.mean(cur.ds) == pytest.approx(3.0, rel=0.02)


def test_smooth_xy_target_rms() -> None:
    x, y = circle_xy(100)
    xs, ys, shift = smooth_xy(x, y, True, 0.3)
    assert math.sqrt(np.mean((xs - x) ** 2 + (ys - y) ** 2)) == pytest.approx(0.3, rel=0.02)
    assert shift == pytest.approx(0.3, rel=0.05)  # a circle shrinks uniformly


def test_bundled_name_and_path_agree() -> None:
    by_name = load_track("skidpad")
    by_path = load_track(hybridlap.bundled_tracks()["skidpad"])
    assert by_name.length == by_path.length
    np.testing.assert_array_equal(by_name.kappa, by_path.kappa)


def test_open_figure_eight_is_allowed_but_not_closed(tmp_path: Path) -> None:
    th = np.linspace(0.0, 2 * math.pi, 80, endpoint=False)
    x, y = 20 * np.sin(th), 10 * np.sin(2 * th)
    x, y = x[5:-3], y[5:-3]  # an open path that crosses itself
    tr = load_track(write_fs(tmp_path / "eight.csv", x, y, extra="# closed: false\n"))
    assert not tr.closed


# ----------------------------------------------------------------- bad input


def expect_error(path_or_name, *needles: str, **kw) -> InputError:
    with pytest.raises(InputError) as exc:
        load_track(path_or_name, **kw)
    msg = str(exc.value)
    for needle in needles:
        assert needle in msg, f"{needle!r} not in {msg!r}"
    return exc.value


def test_nan_in_tum_file(tmp_path: Path) -> None:
    x, y = circle_xy(26)
    p = write_tum(tmp_path / "nan.csv", x, y)
    lines = p.read_text().splitlines()
    lines[3] = "nan,1.0,1.5,1.5"  # file line 4
    p.write_text("\n".join(lines) + "\n")
    expect_error(p, "nan.csv", "line 4", "x_m", "expected a finite number (m)")


@pytest.mark.parametrize("name, row, line, neighbours", [
    ("norisring", 99, 100, "lines 99 and 101"),
    # the first and the last point of a loop: else it loads as an open track
    ("fsds_competition_1", 1, 2, "lines 88 and 3"),
    ("fsds_competition_1", 87, 88, "lines 87 and 2"),
])
def test_a_spike_in_a_point_file_names_its_line(tmp_path: Path, name: str, row: int, line: int,
                                                neighbours: str) -> None:
    """One point moved 600 m off a bundled circuit (a typo): an error naming its line, not
    a track 1.1 km longer with every corner smoothed away."""
    lines = (ROOT / "circuits" / f"{name}.csv").read_text().splitlines()
    cells = lines[row].split(",")
    cells[0] = str(float(cells[0]) + 600.0)
    lines[row] = ",".join(cells)
    p = tmp_path / "spike.csv"
    p.write_text("\n".join(lines) + "\n")
    expect_error(p, "spike.csv", f"line {line}:", f"from its neighbours ({neighbours})",
                 "continuous centreline")
    assert load_track(name).n > 300  # the circuit itself is fine


def test_a_long_first_step_of_an_open_track_is_not_a_spike(tmp_path: Path) -> None:
    """An out-and-back track declared open, its start and end 10 m apart after a 100 m
    first step: the ends are not each other's neighbours."""
    out = [(0.0, 0.0)] + [(float(x), 0.0) for x in range(100, 501)]
    back = [(float(x), 10.0) for x in range(500, 99, -1)]
    p = tmp_path / "out_and_back.csv"
    p.write_text("# closed: false\n# x_m,y_m,w_tr_right_m,w_tr_left_m\n"
                 + "".join(f"{x},{y},2,2\n" for x, y in out + back))
    t = load_track(p)
    assert not t.closed and t.length > 890


def test_text_in_fs_file(tmp_path: Path) -> None:
    x, y = circle_xy(30)
    p = write_fs(tmp_path / "text.csv", x, y)
    lines = p.read_text().splitlines()
    lines[6] = lines[6].split(",")[0] + ",abc,1.5,1.5"  # file line 7
    p.write_text("\n".join(lines) + "\n")
    expect_error(p, "text.csv", "line 7", "y is 'abc'", "expected a number (m)")


def test_text_in_gps_and_segment_and_curvature_files(tmp_path: Path) -> None:
    lon, lat = enu_to_lonlat(*circle_xy(30))
    p = write_lonlat(tmp_path / "g.txt", lon, lat)
    lines = p.read_text().splitlines()
    lines[9] = f"{lon[9]:.8f}\tN/A"
    p.write_text("\n".join(lines) + "\n")
    expect_error(p, "g.txt", "line 10", "latitude is 'N/A'", "expected a number (deg)")
    s = write_segments(tmp_path / "s.csv", ["Straight,10,0", "Left,ten,5", "Right,10,5"])
    expect_error(s, "s.csv", "line 4", "Section Length is 'ten'", "expected a number (m)")
    k = tmp_path / "k.csv"
    k.write_text("s_m,kappa_1pm\n0,0.1\n1,NaN\n2,0.1\n")
    expect_error(k, "k.csv", "line 3", "kappa_1pm", "expected a finite number (1/m)")


def test_bad_gpx(tmp_path: Path) -> None:
    lon, lat = enu_to_lonlat(*circle_xy(30))
    p = write_gpx(tmp_path / "bad.gpx", lon, lat)
    text = p.read_text().replace(f'lat="{lat[4]:.10f}"', 'lat="x"', 1)
    p.write_text(text)
    line = next(i + 1 for i, ln in enumerate(text.splitlines()) if 'lat="x"' in ln)
    expect_error(p, "bad.gpx", f"line {line}", "trkpt lat is 'x'", "expected a number (deg)")
    p.write_text("<gpx><trk><trkseg><trkpt lat='1' lon='2'></trkseg></gpx>")
    expect_error(p, "bad.gpx", "line 1", "not valid XML")
    p.write_text("<gpx><trk></trk></gpx>")
    expect_error(p, "bad.gpx", "no <trkpt>")


def test_latitude_out_of_range(tmp_path: Path) -> None:
    p = tmp_path / "ll.txt"
    p.write_text("10.0 50.0\n10.001 50.0\n10.001 95.0\n10.0 50.001\n")
    expect_error(p, "ll.txt", "line 3", "latitude is 95", "expected degrees within [-90, 90]")


def test_negative_width(tmp_path: Path) -> None:
    x, y = circle_xy(26)
    wl = np.full(26, 1.5)
    wl[10] = -0.5
    expect_error(write_tum(tmp_path / "w.csv", x, y, wl=wl), "w.csv", "line 12",
                 "w_tr_left_m is -0.5", "expected a distance >= 0 m")
    k = tmp_path / "wk.csv"
    k.write_text("s_m,kappa_1pm,w_left_m,w_right_m\n0,0,1,1\n1,0,1,-2\n2,0,1,1\n")
    expect_error(k, "wk.csv", "line 3", "w_right_m is -2", "expected a distance >= 0 m")
    s = write_segments(tmp_path / "ws.csv", ["Straight,10,0", "Left,10,5"],
                       head="# closed: false\n# w_left_m: -1\n")
    expect_error(s, "ws.csv", "line 2", "w_left_m is -1", "expected >= 0 m")


def test_fewer_than_three_points(tmp_path: Path) -> None:
    expect_error(write_tum(tmp_path / "two.csv", [0.0, 5.0], [0.0, 0.0]), "two.csv",
                 "data rows", "at least 3 points, got 2")
    k = tmp_path / "k2.csv"
    k.write_text("s_m,kappa_1pm\n0,0\n1,0\n")
    expect_error(k, "k2.csv", "at least 3 points, got 2")
    g = write_lonlat(tmp_path / "g2.txt", [10.0, 10.0, 10.0], [50.0, 50.0, 50.0])
    expect_error(g, "g2.txt", "at least 3 distinct points")


def test_self_intersecting_closed_track(tmp_path: Path) -> None:
    # a figure of eight declared closed (TUM), sampled a quarter step off its centre so
    # that two segments cross there (the points are loaded as they are: a polyline that
    # only touches itself at a shared point is not a crossing)
    th = np.linspace(0.0, 2 * math.pi, 60, endpoint=False) + 0.25 * (2 * math.pi / 60)
    x, y = 30 * np.sin(th), 15 * np.sin(2 * th)
    # it crosses at the centre, between points 29-30 (file lines 31-32) and 59-0 (61-2)
    expect_error(write_tum(tmp_path / "eight.csv", x, y), "eight.csv", "crosses itself",
                 "from line 31 to 32", "from line 61 to 2", "expected a simple loop")
    # the same figure of eight as an open path is allowed (a skidpad-like run)
    assert not load_track(write_tum(tmp_path / "eight_open.csv", x[2:-2], y[2:-2],
                                    extra="# closed: false\n")).closed
    # a segment list: a rectangle closes; a double (720 deg) right loop of radius 5 m put
    # into its third side (line 8) turns the lap clockwise and runs back over itself
    rect = ["Straight,50,0", "Left,15.70796327,10", "Straight,30,0", "Left,15.70796327,10",
            "Straight,50,0", "Left,15.70796327,10", "Straight,30,0", "Left,15.70796327,10"]
    ok = load_track(write_segments(tmp_path / "rect.csv", rect))
    assert ok.closed and ok.closure_gap < 1e-6
    loop = rect[:4] + ["Straight,20,0", "Right,62.83185307,5", "Straight,30,0"] + rect[5:]
    expect_error(write_segments(tmp_path / "cross.csv", loop), "cross.csv", "geometry",
                 "crosses itself", "lines 7 and 8", "expected a simple loop")
    # two full circles the opposite way: net heading 0, so not a loop at all
    s = write_segments(tmp_path / "eight_seg.csv",
                       [f"Left,{LAP:.6f},{R}", f"Right,{LAP:.6f},{R}"])
    expect_error(s, "eight_seg.csv", "declared closed", "net heading of 0.0 deg")


def test_badly_non_closed_declared_closed(tmp_path: Path) -> None:
    th = np.linspace(0.0, 1.5 * math.pi, 40)  # three quarters of a circle
    x, y = R * np.cos(th), R * np.sin(th)
    expect_error(write_fs(tmp_path / "arc.csv", x, y, extra="# closed: true\n"), "arc.csv",
                 "declared closed", "line 42", "from the first (line 3)", "declare it open")
    expect_error(write_tum(tmp_path / "arc_tum.csv", x, y), "arc_tum.csv", "declared closed")
    s = write_segments(tmp_path / "arc_seg.csv", [f"Left,{1.5 * math.pi * R:.4f},{R}"],
                       head="Config,Closed\n")
    expect_error(s, "arc_seg.csv", "closed", "declared closed", "net heading of 270.0 deg")
    k = tmp_path / "arc_k.csv"
    k.write_text("# closed: true\ns_m,kappa_1pm\n" + "\n".join(
        f"{v:.3f},{1 / R}" for v in np.linspace(0, 1.5 * math.pi * R, 50)) + "\n")
    expect_error(k, "arc_k.csv", "declared closed")
    d = np.arange(0.0, 1.5 * math.pi * R, 0.2)
    lg = write_logged(tmp_path / "arc_log.csv", d, np.full(d.size, 36.0),
                      np.full(d.size, math.degrees(0.5)))
    expect_error(lg, "arc_log.csv", "Config", "declared closed")


def test_spacing_larger_than_track(tmp_path: Path, circle_files: dict[str, Path]) -> None:
    for fmt in ("tum", "segments", "curvature", "logged", "gps"):
        err = expect_error(circle_files[fmt], circle_files[fmt].name, "spacing 500 m",
                           "not smaller than the track", ds=500.0)
        assert err.where == "ds"
    expect_error("skidpad", "skidpad", "ds", "spacing 100 m", ds=100.0)
    expect_error("skidpad", "ds", "must be a number > 0 m", ds=-1.0)
    expect_error("skidpad", "smoothing", ">= 0 m", smoothing=float("nan"))


def test_unknown_format_and_missing_columns(tmp_path: Path) -> None:
    p = tmp_path / "what.csv"
    p.write_text("# my notes\nfoo,bar\n1,2\n")
    expect_error(p, "what.csv", "line 2", "unknown track format", "s_m,kappa_1pm")
    t = tmp_path / "tum_missing.csv"
    t.write_text("# x_m,y_m,w_tr_right_m\n0,0,1\n1,0,1\n2,1,1\n")
    expect_error(t, "tum_missing.csv", "line 1", "missing column(s) w_tr_left_m")
    t.write_text("# x_m,w_tr_right_m,w_tr_left_m\n0,1,1\n1,1,1\n2,1,1\n")
    expect_error(t, "tum_missing.csv", "line 1", "missing column(s) y_m")
    s = tmp_path / "seg_missing.csv"
    s.write_text("Type,Section Length [m]\nLeft,10\n")
    expect_error(s, "seg_missing.csv", "line 1", "missing column(s) corner radius")
    s.write_text("Type,Section Length [ft],Corner Radius [m]\nLeft,10,5\n")
    expect_error(s, "seg_missing.csv", "line 1", "expected metres")
    s.write_text("Type,Section Length [m],Corner Radius [m]\nStraight,10,0\nCurve,10,5\n")
    expect_error(s, "seg_missing.csv", "line 3", "expected Straight, Left or Right")
    s.write_text("Type,Section Length [m],Corner Radius [m]\nLeft,10,0\nLeft,10,5\n")
    expect_error(s, "seg_missing.csv", "line 2", "expected a radius > 0 m")
    row = tmp_path / "short_row.csv"
    row.write_text("x,y,right_width,left_width\n0,0,1,1\n5,0,1\n10,0,1,1\n")
    expect_error(row, "short_row.csv", "line 3", "3 value(s); expected 4")
    lg = tmp_path / "log_units.csv"
    d = np.arange(0.0, 20.0, 1.0)
    write_logged(lg, d, np.full(d.size, 36.0), np.zeros(d.size), config="Open")
    lg.write_text(lg.read_text().replace("m,km/h,deg/s", "m,knots,deg/s"))
    expect_error(lg, "log_units.csv", "line 12", "speed unit is 'knots'")
    c = tmp_path / "closed_flag.csv"
    c.write_text("# closed: maybe\nx,y\n0,0\n1,0\n2,1\n")
    expect_error(c, "closed_flag.csv", "line 1", "expected true or false")
    e = tmp_path / "empty.csv"
    e.write_text("\n# nothing\n")
    expect_error(e, "empty.csv", "no data")


def test_unknown_name_lists_bundled() -> None:
    err = expect_error("no_such_circuit", "no_such_circuit", "paper_800m", "skidpad")
    assert err.source == "no_such_circuit"


def test_non_increasing_s_and_distance(tmp_path: Path) -> None:
    k = tmp_path / "k.csv"
    k.write_text("s_m,kappa_1pm\n0,0\n2,0\n1,0\n3,0\n")
    expect_error(k, "k.csv", "line 4", "expected strictly increasing arc length (m)")
    d = np.array([0.0, 1.0, 2.0, 1.5, 3.0, 4.0])
    lg = write_logged(tmp_path / "lg.csv", d, np.full(d.size, 36.0), np.zeros(d.size),
                      config="Open")
    expect_error(lg, "lg.csv", "line 17", "expected non-decreasing distance")
    lg2 = write_logged(tmp_path / "lg2.csv", np.arange(6.0), [36, 36, 0, 36, 36, 36],
                       np.zeros(6), config="Open")
    expect_error(lg2, "lg2.csv", "line 16", "Speed is 0", "expected > 0")


# ----------------------------------------------------------------- reliability (issue 17)


def _brute_crossing(x, y, closed: bool):
    """All-pairs reference for the first crossing pair (i < j), strict crossings only."""
    px, py = (np.append(x, x[0]), np.append(y, y[0])) if closed else (np.asarray(x),
                                                                      np.asarray(y))
    m = len(px) - 1

    def o(ax, ay, bx, by, rx, ry):
        return (bx - ax) * (ry - ay) - (by - ay) * (rx - ax)

    for i in range(m):
        for j in range(i + 2, m):
            if closed and j - i >= m - 1:
                continue
            a = (px[i], py[i], px[i + 1], py[i + 1])
            b = (px[j], py[j], px[j + 1], py[j + 1])
            if (o(*a, b[0], b[1]) * o(*a, b[2], b[3]) < 0
                    and o(*b, a[0], a[1]) * o(*b, a[2], a[3]) < 0):
                return i, j
    return None


def test_crossing_check_matches_all_pairs() -> None:
    from hybridlap.track import _segments_intersect

    rng = np.random.default_rng(17)
    found = {True: 0, False: 0}
    for case in range(240):
        n = int(rng.integers(4, 30))
        kind = case % 3
        if kind == 0:  # random walks: many crossings
            x, y = rng.normal(size=n), rng.normal(size=n)
        elif kind == 1:  # star-shaped simple loops, some with a long segment
            th = np.sort(rng.uniform(0.0, 2.0 * math.pi, n))
            r = 1.0 + 0.5 * rng.uniform(size=n)
            x, y = r * np.cos(th), r * np.sin(th)
        else:  # spacing over three decades: pieces of very different lengths
            x = np.cumsum(rng.exponential(size=n) ** 3)
            y = rng.normal(size=n) * x.max() * 0.05
        for closed in (True, False):
            got = _segments_intersect(x, y, closed)
            assert got == _brute_crossing(x, y, closed), (case, closed)
            found[got is not None] += 1
    assert found[True] > 50 and found[False] > 50  # both outcomes were exercised


def test_crossing_check_is_fast_and_runs_once(tmp_path: Path, monkeypatch) -> None:
    import time

    import hybridlap.importers as imp
    import hybridlap.track as trk

    # 200,000 points of a simple loop, and the same loop with one crossing put in
    n = 200_000
    th = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    x, y = 900.0 * np.cos(th) + 80.0 * np.cos(7 * th), 500.0 * np.sin(th)
    t0 = time.perf_counter()
    assert trk._segments_intersect(x, y, True) is None
    y2 = y.copy()
    y2[n // 4], y2[3 * n // 4] = y[3 * n // 4], y[n // 4]  # two spikes that cross
    assert trk._segments_intersect(x, y2, True) is not None
    assert time.perf_counter() - t0 < 20.0  # ~1 s unloaded; the all-pairs check took hours
    calls = []

    def counted(*a, **k):
        calls.append(len(a[0]))
        return real(*a, **k)

    real = trk._segments_intersect
    monkeypatch.setattr(trk, "_segments_intersect", counted)
    monkeypatch.setattr(imp, "_segments_intersect", counted)
    for fmt, path in (("tum", write_tum(tmp_path / "c.csv", *circle_xy(60))),
                      ("segments", write_segments(tmp_path / "s.csv", [f"Left,{LAP},{R}"]))):
        calls.clear()
        assert load_track(path).meta["format"] == fmt
        assert len(calls) == 1, (fmt, calls)


def test_big_point_track_loads(tmp_path: Path) -> None:
    import time

    n = 100_000  # 25 km at 0.25 m
    th = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    r = 4000.0 * (1.0 + 0.15 * np.sin(5 * th))
    p = write_fs(tmp_path / "big.csv", r * np.cos(th), 0.7 * r * np.sin(th))
    t0 = time.perf_counter()
    tr = load_track(p, smoothing=0.0)
    assert time.perf_counter() - t0 < 60.0  # ~2 s unloaded
    assert tr.closed and tr.n > 0.9 * n
    assert tr.meta["input_points"] == n


def test_tum_header_typo_is_not_read_as_gps(tmp_path: Path) -> None:
    th = np.linspace(0.0, 2.0 * math.pi, 80, endpoint=False)
    x, y = 60.0 * np.cos(th), 40.0 * np.sin(th)  # within +-180, +-90: GPS-like numbers
    p = write_tum(tmp_path / "typo.csv", x, y)
    p.write_text(p.read_text().replace("# x_m,y_m,w_tr_right_m,w_tr_left_m", "# xx,yy,ww,zz"))
    err = expect_error(p, "typo.csv", "line 1", "TUM", "'# x_m,y_m,w_tr_right_m,w_tr_left_m'",
                       "span")
    assert "gps" not in str(err).lower().split("expected")[0]
    # a typo in one column only: the header still names TUM columns, so it is TUM
    p.write_text(p.read_text().replace("# xx,yy,ww,zz", "# xx,y_m,w_tr_right_m,w_tr_left_m"))
    expect_error(p, "typo.csv", "line 1", "missing column(s) x_m")


def test_fs_file_without_header_is_not_read_as_gps(tmp_path: Path) -> None:
    th = np.linspace(0.0, 2.0 * math.pi, 80, endpoint=False)
    for scale, fmt_line in ((60.0, "line 1"), (400.0, "line 1")):  # GPS-like and not
        p = write_fs(tmp_path / "nohead.csv", scale * np.cos(th), 0.5 * scale * np.sin(th))
        p.write_text("\n".join(p.read_text().splitlines()[1:]) + "\n")
        expect_error(p, "nohead.csv", fmt_line, "'x,y,right_width,left_width'",
                     "without a header")
    # forced as GPS, the same numbers are refused too
    expect_error(p, "nohead.csv", fmt="gps")


def test_gps_needs_a_plausible_extent(tmp_path: Path) -> None:
    lon = np.array([10.0, 10.5, 11.2, 10.4])
    lat = np.array([50.0, 50.2, 50.1, 49.9])  # 1.2 deg of longitude: 86 km, not a track
    expect_error(write_lonlat(tmp_path / "wide.txt", lon, lat), "wide.txt", "span 1.2 deg",
                 "under 1 deg")
    expect_error(write_gpx(tmp_path / "wide.gpx", lon, lat), "wide.gpx", "span 1.2 deg")


def test_gps_commented_lat_lon_header(tmp_path: Path) -> None:
    lon, lat = enu_to_lonlat(*circle_xy(42))
    p = tmp_path / "latlon.txt"
    p.write_text("# lat,lon\n" + "\n".join(f"{b:.10f},{a:.10f}" for a, b in zip(lon, lat,
                                                                                  strict=True)))
    tr = load_track(p, smoothing=0.0)
    assert tr.length == pytest.approx(LAP, rel=5e-3)  # read lon-first it is an ellipse


@pytest.mark.parametrize("writer", ["gps", "gpx"])
def test_gps_figure_eight_is_kept_whole(tmp_path: Path, writer: str) -> None:
    # a figure of eight that starts at its crossing: it passes the start again half way
    th = np.linspace(0.0, 2.0 * math.pi, 120, endpoint=False)
    e, n = 20.0 * np.sin(th), 10.0 * np.sin(2.0 * th)
    full = float(np.sum(np.hypot(np.diff(np.append(e, e[0])), np.diff(np.append(n, n[0])))))
    lon, lat = enu_to_lonlat(e, n)
    path = (write_lonlat(tmp_path / "eight.txt", lon, lat) if writer == "gps"
            else write_gpx(tmp_path / "eight.gpx", lon, lat))
    tr = load_track(path, smoothing=0.0)
    assert tr.closed  # a GPS trace may cross itself (a bridge)
    assert tr.length == pytest.approx(full, rel=0.01)
    # the same eight as a TUM centreline is still refused: that format cannot cross
    expect_error(write_tum(tmp_path / "eight.csv", e, n), "crosses itself")


def test_segment_heading_closure(tmp_path: Path) -> None:
    # one left corner turning 417 deg ends 19 m from the start: declared closed, refused
    rows = [f"Left,{2 * math.pi * R * 417 / 360:.6f},{R}"]
    expect_error(write_segments(tmp_path / "h417.csv", rows), "h417.csv", "closed",
                 "net heading of 417.0 deg", "within 5 deg", "off by 57.0 deg")
    # a gap inside the tolerance is not enough: a long lap whose heading is 8 deg off
    # (a 1000 m straight, a 180 deg corner, a 1000 m straight, a 188 deg corner)
    r = 30.0
    rows = ["Straight,1000,0", f"Left,{math.pi * r:.6f},{r}", "Straight,1000,0",
            f"Left,{math.pi * r * 188 / 180:.6f},{r}"]
    err = expect_error(write_segments(tmp_path / "h368.csv", rows), "h368.csv",
                       "net heading of 368.0 deg", "off by 8.0 deg")
    assert err.where == "closed"
    assert not load_track(write_segments(tmp_path / "h368o.csv", rows, head="")).closed
    k = tmp_path / "k368.csv"  # the same for a curvature table
    kap = np.full(400, 2.0 * math.pi * 368 / 360 / 400.0)
    k.write_text("# closed: true\n# length_m: 400\ns_m,kappa_1pm\n" + "\n".join(
        f"{s:.3f},{v:.9f}" for s, v in zip(np.arange(400.0), kap, strict=True)) + "\n")
    expect_error(k, "k368.csv", "net heading of 368.0 deg")


def test_closure_gap_has_an_absolute_limit(tmp_path: Path) -> None:
    # a 10 km circle, points 31 m apart, the last 3 missing: a 126 m gap, under 2 % of the
    # length and 5 spacings, but a car cannot jump 126 m
    x, y = circle_xy(320, 1600.0)
    x, y = x[:-3], y[:-3]
    expect_error(write_tum(tmp_path / "gap.csv", x, y), "gap.csv", "declared closed",
                 "at most 50 m")
    assert not load_track(write_fs(tmp_path / "gap_fs.csv", x, y), smoothing=0.0).closed


def test_mesh_limits_before_work(tmp_path: Path, circle_files: dict[str, Path]) -> None:
    from hybridlap.track import MAX_POINTS, MIN_DS

    err = expect_error("skidpad", "skidpad", "spacing 1e-09 m", "5.733e+10 points",
                       f"{MAX_POINTS:,} points", ds=1e-9)
    assert err.where == "ds"
    expect_error("skidpad", "would need 5.733e+05 points", f"never under {MIN_DS:g} m",
                 ds=1e-4)
    for fmt, path in circle_files.items():
        err = expect_error(path, path.name, "would need", ds=1e-5)
        assert err.where == "ds", fmt
    tr = load_track("paper_800m")
    with pytest.raises(InputError, match="would need 8e\\+06 points"):
        tr.resample(1e-4)
    assert tr.resample(0.5).n == 1600


def test_too_many_rows(tmp_path: Path, monkeypatch) -> None:
    import hybridlap.importers as imp
    import hybridlap.track as trk

    monkeypatch.setattr(imp, "MAX_POINTS", 20)
    expect_error(write_tum(tmp_path / "many.csv", *circle_xy(26)), "many.csv", "data rows",
                 "26 data rows; expected at most 20 points")
    # the points are read, but the default mesh (their spacing) would be too fine
    monkeypatch.setattr(imp, "MAX_POINTS", 100)
    monkeypatch.setattr(trk, "MAX_POINTS", 30)
    err = expect_error(tmp_path / "many.csv", "spacing 1 m", "at most 30 points")
    need = float(re.search(r"would need ([\d.e+]+) points", str(err)).group(1))
    assert 0.95 * LAP < need < 1.01 * LAP  # the 26 points' polyline, at 1 m
    assert err.where == "ds (default: the median point spacing, at most 1 m)"
    tr = load_track(tmp_path / "many.csv", ds=7.0)  # a coarser mesh is fine
    assert tr.n == round(tr.length / 7.0) <= 30


def test_curvature_and_length_limits(tmp_path: Path) -> None:
    from hybridlap.track import MAX_CURVATURE

    s = write_segments(tmp_path / "tight.csv", ["Straight,10,0", "Left,1,0.5", "Straight,10,0"],
                       head="# closed: false\n")
    expect_error(s, "tight.csv", "line 4", "Corner Radius is 0.5 m", "expected a radius >= 1 m")
    k = tmp_path / "k.csv"
    k.write_text("s_m,kappa_1pm\n0,0\n1,1e6\n2,0\n3,0\n")
    expect_error(k, "k.csv", "line 3", "kappa_1pm is 1e+06", "radius >= 1 m")
    d = np.arange(0.0, 30.0, 0.5)  # 10 m/s and 20 rad/s: a 0.5 m radius
    lg = write_logged(tmp_path / "lg.csv", d, np.full(d.size, 36.0),
                      np.full(d.size, math.degrees(20.0)), config="Open")
    expect_error(lg, "lg.csv", "curvature of 2 1/m", "radius >= 1 m")
    # a 0.5 m circle drawn in metres (a unit slip): the spline curvature is 2 1/m
    expect_error(write_fs(tmp_path / "small.csv", *circle_xy(40, 0.5)), "small.csv",
                 "the curvature reaches 2.0", "expected |curvature| <= 1 1/m", smoothing=0.0)
    short = write_segments(tmp_path / "short.csv", ["Straight,9e-12,0"], head="# closed: false\n")
    expect_error(short, "short.csv", "9e-12 m", "at least 1 m")
    k.write_text("s_m,kappa_1pm\n0,0\n0.2,0\n0.4,0\n")
    expect_error(k, "k.csv", "0.4 m long", "at least 1 m")
    for name in hybridlap.bundled_tracks():
        assert np.max(np.abs(load_track(name).kappa)) <= MAX_CURVATURE


@pytest.mark.parametrize("content, needle", [
    (None, "is a directory"),
    ("x,y\n0,0\n1,0\n1,1\n".encode("utf-16"), "UTF-16"),
    (b"x,y\n0,0\n1,\x00\x01\x02\n", "binary"),
    ("x,y\n0,0\n1,0\n1,1\n# caf\xe9\n".encode("latin-1"), "line 5: byte 0xe9"),
    (b"", "is empty"),
    (b"  \n\n", "is empty"),
])
def test_unreadable_track_files(tmp_path: Path, content, needle: str) -> None:
    p = tmp_path / "t.csv"
    if content is None:
        p.mkdir()
    else:
        p.write_bytes(content)
    expect_error(p, "t.csv", needle)
    expect_error(str(p), "t.csv", needle)


# ----------------------------------------------------------------- the disk cache
def _same_track(a: Track, b: Track) -> None:
    for k in ("s", "kappa", "w_left", "w_right", "x", "y"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)
    assert (a.name, a.source, a.closed, a.length, a.closure_gap) == \
        (b.name, b.source, b.closed, b.length, b.closure_gap)
    assert a.meta.keys() == b.meta.keys()
    for k, v in a.meta.items():
        assert v == b.meta[k] or (v != v and b.meta[k] != b.meta[k]), k  # NaN is NaN
        assert type(v) is type(b.meta[k]), k


@pytest.mark.parametrize("name", ["fsds_competition_1", "toijala_lonlat", "paul_ricard_logged"])
def test_track_cache_gives_the_loaded_track(name: str, tmp_path: Path,
                                                  monkeypatch) -> None:
    import hybridlap.importers as imp

    monkeypatch.setenv("HYBRIDLAP_CACHE_DIR", "")
    ref = load_track(name)
    monkeypatch.setenv("HYBRIDLAP_CACHE_DIR", str(tmp_path))
    first = load_track(name)  # fitted, then written
    entries = list(tmp_path.glob("tracks/*.npz"))
    assert len(entries) == 1
    kind = ref.meta["format"]

    def refuse(*a, **k):
        raise AssertionError("the loader ran on a cached track")

    monkeypatch.setitem(imp._LOADERS, kind, refuse)
    again = load_track(name)  # read back, the loader not called
    for t in (first, again):
        _same_track(ref, t)
    # another spacing or smoothing is another entry (the loader runs, here: refuses)
    for kw in ({"ds": 2.0},) + (() if kind == "logged" else ({"smoothing": 0.05},)):
        with pytest.raises(AssertionError, match="loader ran"):
            load_track(name, **kw)
    # an unreadable entry is a miss: fitted again and replaced
    monkeypatch.undo()
    monkeypatch.setenv("HYBRIDLAP_CACHE_DIR", str(tmp_path))
    entries[0].write_bytes(b"not an npz")
    _same_track(ref, load_track(name))
    from hybridlap import diskcache

    assert diskcache.load(entries[0]) is not None


def test_track_cache_keys_the_text_and_limits(tmp_path: Path, monkeypatch) -> None:
    import hybridlap.importers as imp

    monkeypatch.setenv("HYBRIDLAP_CACHE_DIR", str(tmp_path / "cache"))
    path = write_tum(tmp_path / "c.csv", *circle_xy(60))
    a = load_track(path)
    # an edited file (one point moved) is fitted again, not read from the old entry
    text = path.read_text().splitlines()
    text[5] = text[5].replace(text[5].split(",")[0], "19.0", 1)
    path.write_text("\n".join(text) + "\n")
    b = load_track(path)
    assert not np.array_equal(a.x, b.x)
    assert len(list((tmp_path / "cache").glob("tracks/*.npz"))) == 2
    # a lower limit refuses the file although an entry for it exists
    monkeypatch.setattr(imp, "MAX_POINTS", 20)
    expect_error(path, "60 data rows; expected at most 20 points")
    monkeypatch.undo()
    monkeypatch.setenv("HYBRIDLAP_CACHE_DIR", str(tmp_path / "cache"))
    # a bad file is never kept: it raises every time
    bad = write_tum(tmp_path / "far.csv", *(np.asarray(circle_xy(26)) + 2e7))
    for _ in range(2):
        expect_error(bad, "far.csv", "from the origin")
    assert len(list((tmp_path / "cache").glob("tracks/*.npz"))) == 2
