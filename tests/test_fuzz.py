"""Fuzz the readers (issue 17, item 7): broken vehicle TOML and track files of every format.

A seeded generator (``SEED``) mutates small valid files: truncation, binary junk, wrong
encodings, NaN/inf, huge and tiny values, swapped columns or values, lost, doubled or
shuffled lines, mangled headers. Every case must end within ``CASE_LIMIT_S`` as either a
clean :class:`~hybridlap.InputError` naming the file, or a valid result: a finite track
inside the documented limits on which a QSS lap runs, or a vehicle that laps a circle.
Any other exception, or a slow case, fails the test with the case's id and mutation, so
it can be reproduced with ``make_case(fmt, i)``.
"""

from __future__ import annotations

import math
import re
import time
from pathlib import Path

import numpy as np
import pytest

from hybridlap import InputError, Track, Vehicle, bundled_vehicles, load_track, load_vehicle, qss
from hybridlap.track import MAX_CURVATURE, MAX_POINTS, MIN_LENGTH

SEED = 20261217
CASES_PER_FORMAT = 24  #: cases per track format, and twice that for vehicle files
CASE_LIMIT_S = 10.0  #: s, longest a case may take (a loaded 2-core machine)

R = 25.0  # m, radius of the base circles
LAT0, LON0 = 47.2, 8.5  # deg
NUM = re.compile(r"(?<![A-Za-z_])[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?")


def _circle(n: int) -> tuple[np.ndarray, np.ndarray]:
    th = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    return R * np.cos(th), R * np.sin(th)


def _lonlat(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lat = LAT0 + np.degrees(y / 6_371_000.0)
    lon = LON0 + np.degrees(x / (6_371_000.0 * math.cos(math.radians(LAT0))))
    return lon, lat


def base_files() -> dict[str, str]:
    """One small valid file per format (and the paper car), as text."""
    x, y = _circle(30)
    lon, lat = _lonlat(x, y)
    lap = 2.0 * math.pi * R
    s = np.linspace(0.0, lap, 60, endpoint=False)
    d = np.append(np.arange(0.0, lap, 1.0), lap)
    return {
        "tum": "# x_m,y_m,w_tr_right_m,w_tr_left_m\n" + "".join(
            f"{a:.4f},{b:.4f},1.5,1.5\n" for a, b in zip(x, y, strict=True)),
        "fs": "x,y,right_width,left_width\n" + "".join(
            f"{a:.4f},{b:.4f},1.5,1.5\n" for a, b in zip(x, y, strict=True)),
        "segments": "# closed: true\n# w_left_m: 2\n# w_right_m: 2\n"
                    "Type,Section Length [m],Corner Radius [m]\n"
                    "Straight,50,0\nLeft,31.4159265,20\nStraight,30,0\nLeft,31.4159265,20\n"
                    "Straight,50,0\nLeft,31.4159265,20\nStraight,30,0\nLeft,31.4159265,20\n",
        "curvature": f"# closed: true\n# length_m: {lap:.6f}\ns_m,kappa_1pm,w_left_m,w_right_m\n"
                     + "".join(f"{v:.4f},{1 / R:.8f},2,2\n" for v in s),
        "logged": "Format,OpenTRACK\nName,Circle\nConfig,Closed\nDirection,Forward\n"
                  "Mirror,Off\nExport Frequency,10,Hz\nDistance,Speed,Yaw Velocity\n"
                  "m,km/h,deg/s\n" + "".join(
                      f"{v:.3f},36,{math.degrees(10.0 / R):.5f}\n" for v in d),
        "gps": "lon\tlat\n" + "".join(
            f"{a:.9f}\t{b:.9f}\n" for a, b in zip(lon, lat, strict=True)),
        "gpx": '<?xml version="1.0" encoding="UTF-8"?>\n<gpx version="1.1" creator="t">\n'
               "<trk><trkseg>\n" + "".join(
                   f'<trkpt lat="{b:.9f}" lon="{a:.9f}"></trkpt>\n'
                   for a, b in zip(lon, lat, strict=True)) + "</trkseg></trk></gpx>\n",
        "vehicle": bundled_vehicles()["paper"].read_text(encoding="utf-8"),
    }


# ----------------------------------------------------------------------- mutations
SPECIAL = ["nan", "NaN", "inf", "-inf", "1e308", "-1e308", "1e999", "1e-308", "0", "-0",
           "-1", "1e30", "-1e30", "1e-30", "9" * 400, "0x10", "1_000", '""', "true"]


def _numbers(rng: np.random.Generator, text: str, k: int, values: list[str]) -> str:
    spans = [m.span() for m in NUM.finditer(text)]
    if not spans:
        return text
    picks = sorted(set(int(i) for i in rng.integers(0, len(spans), k)), reverse=True)
    for i in picks:
        a, b = spans[i]
        text = text[:a] + str(values[int(rng.integers(len(values)))]) + text[b:]
    return text


def _scale(rng: np.random.Generator, text: str) -> str:
    spans = [m.span() for m in NUM.finditer(text)]
    if not spans:
        return text
    factor = float(10.0 ** rng.choice([-12, -6, -3, 3, 6, 12]))
    a, b = spans[int(rng.integers(len(spans)))]
    allnum = rng.random() < 0.5  # one number, or every number in the file
    if allnum:
        return NUM.sub(lambda m: repr(float(m.group()) * factor), text)
    return text[:a] + repr(float(text[a:b]) * factor) + text[b:]


def _swap_columns(rng: np.random.Generator, text: str) -> str:
    lines = text.splitlines()
    width = max((ln.count(",") + 1 for ln in lines), default=1)
    sep = "," if width > 1 else "\t"
    width = max(width, max((ln.count("\t") + 1 for ln in lines), default=1))
    if width < 2:
        return text
    i, j = (int(v) for v in rng.choice(width, 2, replace=False))
    out = []
    for ln in lines:
        cells = ln.split(sep)
        if len(cells) > max(i, j) and rng.random() < 0.9:
            cells[i], cells[j] = cells[j], cells[i]
        out.append(sep.join(cells))
    return "\n".join(out) + "\n"


def _swap_values(rng: np.random.Generator, text: str) -> str:
    spans = [m.span() for m in NUM.finditer(text)]
    if len(spans) < 2:
        return text
    i, j = sorted(int(v) for v in rng.choice(len(spans), 2, replace=False))
    (a, b), (c, d) = spans[i], spans[j]
    return text[:a] + text[c:d] + text[b:c] + text[a:b] + text[d:]


def _lines(rng: np.random.Generator, text: str) -> str:
    lines = text.splitlines()
    if len(lines) < 2:
        return text
    op = int(rng.integers(4))
    i = int(rng.integers(len(lines)))
    if op == 0:  # drop a block of lines
        del lines[i:i + int(rng.integers(1, max(2, len(lines) // 2)))]
    elif op == 1:  # repeat a line many times
        lines[i:i] = [lines[i]] * int(rng.integers(2, 50))
    elif op == 2:
        rng.shuffle(lines)
    else:  # a long file of the same lines: the data run past the start several times
        lines = lines + lines[1:] * 3
    return "\n".join(lines) + "\n"


def _header(rng: np.random.Generator, text: str) -> str:
    lines = text.splitlines()
    hdr = [i for i, ln in enumerate(lines) if re.search(r"[A-Za-z]", ln)]
    if not hdr:
        return text
    i = hdr[int(rng.integers(len(hdr)))]
    op = int(rng.integers(4))
    if op == 0:
        del lines[i]
    elif op == 1:
        lines[i] = "# " + lines[i]
    elif op == 2:
        lines[i] = lines[i].upper()
    else:
        lines[i] = re.sub(r"[A-Za-z]", lambda m: chr(ord(m.group()) ^ 1), lines[i])
    return "\n".join(lines) + "\n"


def _bytes(rng: np.random.Generator, data: bytes) -> bytes:
    op = int(rng.integers(5))
    n = len(data)
    if op == 0:  # truncated
        return data[:int(rng.integers(0, max(1, n)))]
    if op == 1:  # random junk spliced in
        a = int(rng.integers(0, n))
        return data[:a] + rng.bytes(int(rng.integers(1, 64))) + data[a:]
    if op == 2:  # bit flips
        b = bytearray(data)
        for i in rng.integers(0, n, int(rng.integers(1, 8))):
            b[int(i)] ^= 1 << int(rng.integers(8))
        return bytes(b)
    if op == 3:  # all junk
        return rng.bytes(int(rng.integers(1, 4096)))
    return data[: n // 2] + b"\x00" * 16 + data[n // 2:]


def _encoding(rng: np.random.Generator, text: str) -> bytes:
    enc = str(rng.choice(["utf-16", "utf-16-le", "utf-32", "latin-1", "cp1252", "utf-8-sig"]))
    text = text.replace("Circle", "Circl\u00e9", 1).replace("name", "n\u00e4me", 1)
    text = text.replace("\n", "\r\n") if rng.random() < 0.5 else text
    return text.encode(enc, errors="replace")


MUTATIONS = ("numbers", "scale", "swap_columns", "swap_values", "lines", "header", "bytes",
             "encoding", "mixed")


def make_case(fmt: str, i: int) -> tuple[str, bytes]:
    """Return (mutation name, file content) of case ``i`` of a format, from ``SEED``."""
    rng = np.random.default_rng([SEED, sum(map(ord, fmt)), i])
    text = base_files()[fmt]
    kind = MUTATIONS[i % len(MUTATIONS)]
    if kind == "numbers":
        return kind, _numbers(rng, text, int(rng.integers(1, 4)), SPECIAL).encode()
    if kind == "scale":
        return kind, _scale(rng, text).encode()
    if kind == "swap_columns":
        return kind, _swap_columns(rng, text).encode()
    if kind == "swap_values":
        return kind, _swap_values(rng, text).encode()
    if kind == "lines":
        return kind, _lines(rng, text).encode()
    if kind == "header":
        return kind, _header(rng, text).encode()
    if kind == "bytes":
        return kind, _bytes(rng, text.encode())
    if kind == "encoding":
        return kind, _encoding(rng, text)
    for _ in range(3):  # mixed: several text mutations in a row
        f = [_scale, _swap_values, _swap_columns, _lines, _header][int(rng.integers(5))]
        text = f(rng, text)
    return kind, _numbers(rng, text, 1, SPECIAL).encode()


# ----------------------------------------------------------------------- checks
def _check_track(tr: Track) -> None:
    assert 3 <= tr.n <= MAX_POINTS
    for a in (tr.s, tr.kappa, tr.w_left, tr.w_right, tr.x, tr.y):
        assert a.shape == (tr.n,) and np.all(np.isfinite(a))
    assert np.all(np.diff(tr.s) > 0) and tr.s[0] == 0.0
    assert MIN_LENGTH <= tr.length < math.inf and tr.length >= tr.s[-1]
    assert np.max(np.abs(tr.kappa)) <= MAX_CURVATURE
    assert np.all(tr.w_left >= 0) and np.all(tr.w_right >= 0)


def _lap(car: Vehicle, tr: Track) -> None:
    res = qss.solve(car, tr, start="flying" if tr.closed else "standing")
    assert (res.success and math.isfinite(res.lap_time) and res.lap_time > 0) or (
        not res.success and math.isnan(res.lap_time)), res.message


@pytest.fixture(scope="module")
def paper() -> Vehicle:
    return load_vehicle("paper")


@pytest.fixture(scope="module")
def circle() -> Track:
    s = np.linspace(0.0, 2.0 * math.pi * 40.0, 252, endpoint=False)
    return Track.from_curvature(s, np.full(s.size, 1 / 40.0), 3.0, 3.0, closed=True,
                                length=2.0 * math.pi * 40.0)


FORMATS = ("tum", "fs", "segments", "curvature", "logged", "gps", "gpx")
SUFFIX = {"gps": ".txt", "gpx": ".gpx", "vehicle": ".toml"}


def _run(fmt: str, i: int, tmp_path: Path, paper: Vehicle, circle: Track) -> str:
    """Return "valid", "error", or what went wrong with case ``i``."""
    kind, data = make_case(fmt, i)
    path = tmp_path / f"{fmt}_{i}{SUFFIX.get(fmt, '.csv')}"
    path.write_bytes(data)
    case = f"case {fmt} {i} ({kind})"
    t0 = time.perf_counter()
    try:
        if fmt == "vehicle":
            car = load_vehicle(path)
            _lap(car, circle)
        else:
            tr = load_track(path)
            _check_track(tr)
            _lap(paper, tr)
        outcome = "valid"
    except InputError as exc:
        msg = str(exc)
        if str(path) not in msg or "\n" in msg.strip():
            return f"{case}: the error does not name the file in one line: {msg!r}"
        outcome = "error"
    except Exception as exc:  # noqa: BLE001 - the point of the test
        return f"{case}: {type(exc).__name__}: {exc}"
    took = time.perf_counter() - t0
    if took > CASE_LIMIT_S:
        return f"{case}: took {took:.1f} s"
    return outcome


@pytest.mark.parametrize("fmt", FORMATS + ("vehicle",))
def test_fuzz_reader(fmt: str, tmp_path: Path, paper: Vehicle, circle: Track) -> None:
    n = CASES_PER_FORMAT * (2 if fmt == "vehicle" else 1)
    outcomes = [_run(fmt, i, tmp_path, paper, circle) for i in range(n)]
    bad = [o for o in outcomes if o not in ("valid", "error")]
    assert not bad, "\n".join(bad)
    # the generator must reach both ends: some files break, some survive the mutation
    assert outcomes.count("error") >= 3, outcomes
    assert outcomes.count("valid") >= 1, outcomes
