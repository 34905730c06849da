"""Bad-input audit: run the CLI on broken and tricky inputs, and count the outcomes.

Each case is a ``hybridlap`` command on a file this script writes (a vehicle, a track in
one of the seven formats, a batch job) or on bad options. The command runs in a
subprocess under a time limit and is classified:

- **error**: exit 2 and a short message (at most three lines) without a traceback;
- **valid**: exit 0, and the case's own check of the output passes (a tricky input
  that must load, e.g. a GPS figure-of-eight kept whole);
- **traceback**: a Python traceback, or an exit code other than 0, 2 and 130;
- **hang**: the time limit was reached;
- **silent**: exit 0 where an error was expected, or a valid result whose check fails.

The goal (issue 17) is no traceback, no hang and no silent result. Run on demand::

    python benchmarks/bad_input_audit.py [--timeout 120] [--jobs 2] [--only KIND]

It prints one line per case and a table (markdown) of the counts per kind of input.
Expect 5-10 minutes on a shared 2-core machine (each case starts a new process).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PAPER = (ROOT / "vehicles" / "paper.toml").read_text(encoding="utf-8")
SEGMENTS = (ROOT / "circuits" / "paper_800m.csv").read_text(encoding="utf-8")
TUM = (ROOT / "circuits" / "norisring.csv").read_text(encoding="utf-8")
FS = (ROOT / "circuits" / "fsds_competition_1.csv").read_text(encoding="utf-8")
GPS = (ROOT / "circuits" / "toijala_lonlat.txt").read_text(encoding="utf-8")
LOGGED = (ROOT / "circuits" / "paul_ricard_logged.csv").read_text(encoding="utf-8")

Check = Callable[[str], str | None]  # stdout -> None if right, else what is wrong


@dataclass
class Case:
    kind: str
    name: str
    argv: list[str]
    check: Check | None = None  # None: an error is expected
    cwd: str | None = None


def _edit(text: str, old: str, new: str) -> str:
    if old not in text:
        raise SystemExit(f"audit case out of date: {old!r} not in the template")
    return text.replace(old, new, 1)


def _json_lap(out: str) -> dict:
    return json.loads(out[out.index("{"):])


def _lap_ok(out: str) -> str | None:
    try:
        d = _json_lap(out)
    except ValueError:
        return "no JSON in the output"
    t = d.get("lap_time_s", d.get("lap_time"))
    if not isinstance(t, int | float) or not math.isfinite(t) or t <= 0:
        return f"lap time {t!r}"
    return None


def _length_near(length: float, rel: float) -> Check:
    def check(out: str) -> str | None:
        for line in out.splitlines():
            if line.strip().lower().startswith("length"):
                try:
                    v = float(line.split()[1].replace(",", ""))
                except (IndexError, ValueError):
                    return f"cannot read {line!r}"
                ok = abs(v - length) <= rel * length
                return None if ok else f"length {v} m, expected {length:.1f} m within {rel:.0%}"
        return "no length in the output"
    return check


def _cases(d: Path) -> list[Case]:
    cases: list[Case] = []

    def w(name: str, data: str | bytes) -> str:
        p = d / name
        if isinstance(data, bytes):
            p.write_bytes(data)
        else:
            p.write_text(data, encoding="utf-8")
        return str(p)

    def veh(name: str, text: str | bytes) -> None:
        cases.append(Case("vehicle file", name, ["qss", "--vehicle", w(name + ".toml", text),
                                                 "--track", "skidpad", "--json"]))

    # ---- vehicle files
    (d / "dir.toml").mkdir()
    cases.append(Case("vehicle file", "a directory", ["qss", "--vehicle", str(d / "dir.toml"),
                                                      "--track", "skidpad"]))
    veh("binary", os.urandom(4000))
    veh("utf16", PAPER.encode("utf-16"))
    veh("utf32", PAPER.encode("utf-32"))
    veh("latin1", (PAPER + "\n# caf\xe9\n").encode("latin-1"))
    veh("empty", "")
    veh("truncated", PAPER[: len(PAPER) // 2])
    for name, old, new in (
        ("bad_toml", "mass = 369.7", "mass = 369.7.1"),
        ("unknown_key", "mu_y = 1.5", "mu_y = 1.5\ngrip = 2"),
        ("negative_mass", "mass = 369.7", "mass = -369.7"),
        ("tiny_mass", "mass = 369.7", "mass = 1e-30"),
        ("nan_mass", "mass = 369.7", "mass = nan"),
        ("inf_mass", "mass = 369.7", "mass = inf"),
        ("huge_int", "mass = 369.7", "mass = " + "9" * 400),
        ("string_number", "primary = 3.12", 'primary = "three"'),
        ("gears_order", "ratios = [2.642, 1.812,", "ratios = [1.812, 2.642,"),
        ("huge_radius", "radius = 0.128", "radius = 1e6"),
        ("zero_radius", "radius = 0.128", "radius = 0"),
        ("efficiency_1.5", "efficiency = 0.90", "efficiency = 1.5"),
        ("torque_1e10", "torque_nm = [15.0,", "torque_nm = [15e9,"),
        ("tiny_primary", "primary = 3.12", "primary = 0.01"),
    ):
        veh(name, _edit(PAPER, old, new))
    veh("negative_cog", _edit(PAPER, "[chassis]", "[chassis]\ncog_height = -0.3")
        if "cog_height" not in PAPER else PAPER.replace("cog_height = 0.0", "cog_height = -0.3"))
    veh("bad_axle", PAPER.replace('driven_axle = "all"', 'driven_axle = "front"'))
    veh("zero_lf", PAPER.replace("lf = 0.80", "lf = 0.0"))

    # ---- --set
    def vset(name: str, *sets: str) -> None:
        argv = ["qss", "--vehicle", "paper", "--track", "skidpad", "--json"]
        for s in sets:
            argv += ["--set", s]
        cases.append(Case("--set", name, argv))

    vset("unknown key", "tyre.grip=2")
    vset("unknown section", "wings.area=1")
    vset("no value", "mass")
    vset("text for a number", "mass=heavy")
    vset("nan", "mass=nan")
    vset("negative", "mass=-1")
    vset("huge radius", "tyre.radius=1e6")
    vset("list for a number", "mass=[1,2]")
    vset("bool for a number", "mass=true")
    vset("number for a bool", "driveline.regen=1")
    vset("bad gear list", "gearbox.ratios=[1,2,3]")
    vset("negative cog height", "chassis.cog_height=-1")
    vset("unknown driven axle", "driveline.driven_axle=front")
    vset("zero track width", "chassis.track_width=0")

    # ---- tracks, by format
    def trk(kind: str, name: str, data: str | bytes, suffix: str = ".csv",
            check: Check | None = None, extra: list[str] | None = None) -> None:
        cases.append(Case(kind, name, ["track", "info", w(f"{kind}_{name}{suffix}", data)]
                          + (extra or []), check))

    for kind, text in (("TUM", TUM), ("FS", FS), ("segments", SEGMENTS), ("GPS", GPS),
                       ("logged", LOGGED)):
        suf = ".txt" if kind == "GPS" else ".csv"
        trk(kind, "binary", os.urandom(3000), suf)
        trk(kind, "utf16", text.encode("utf-16"), suf)
        trk(kind, "empty", "", suf)
        trk(kind, "header only", text.splitlines()[0] + "\n", suf)
        trk(kind, "truncated line", "\n".join(text.splitlines()[:40]) + "\n1.0,", suf)
        lines = text.splitlines()
        i = next(j for j, ln in enumerate(lines) if ln[:1].isdigit() or ln[:1] == "-"
                 or ln.startswith(("Straight", "Left", "Right")))
        row = lines[i + 3]
        sep = "\t" if kind == "GPS" else ","
        cells = row.split(sep)
        col = 1 if kind in ("segments", "logged") else 0
        for bad in ("nan", "1e308"):
            c = list(cells)
            c[col] = bad
            trk(kind, "nan" if bad == "nan" else "huge",
                "\n".join(lines[:i + 3] + [sep.join(c)] + lines[i + 4:]) + "\n", suf)
    trk("TUM", "header typo", TUM.replace("# x_m,y_m", "# xx,yy", 1))
    trk("TUM", "scaled x1000", "\n".join(
        [TUM.splitlines()[0]] + [",".join(str(float(c) * 1000) if i < 2 else c
                                          for i, c in enumerate(line.split(",")))
                                 for line in TUM.splitlines()[1:]]) + "\n")
    trk("FS", "no header", "\n".join(FS.splitlines()[1:]) + "\n")
    trk("FS", "negative width", FS.replace(",1.726328125000002434e+00,", ",-1.7,", 1))
    trk("segments", "turns 417 deg", SEGMENTS.replace("Left,54.9779,35", "Left,90.0,35"))
    trk("segments", "radius 1 um", SEGMENTS.replace("Right,7.8540,15", "Right,7.8540,1e-6"))
    trk("segments", "9e-12 m long", "Type,Section Length [m],Corner Radius [m]\n"
        "Straight,9e-12,0\n")
    trk("segments", "unknown type", SEGMENTS.replace("Straight,79.9979,0", "Wiggle,79.9979,0"))
    trk("curvature", "kappa 1e6", "s_m,kappa_1pm\n0,0\n1,1e6\n2,0\n3,0\n")
    trk("curvature", "s decreasing", "s_m,kappa_1pm\n0,0\n2,0.01\n1,0\n3,0\n")
    eight, eight_length = _figure_eight_gps()
    trk("GPS", "figure eight (valid)", eight, ".txt", check=_length_near(eight_length, 0.02))
    trk("GPX", "truncated", '<?xml version="1.0"?><gpx><trk><trkseg><trkpt lat="61.1" ',
        ".gpx")
    trk("GPX", "no points", '<?xml version="1.0"?><gpx><trk></trk></gpx>', ".gpx")
    trk("GPX", "binary", os.urandom(2000), ".gpx")
    cases.append(Case("track options", "--ds 1e-9", ["qss", "--vehicle", "paper", "--track",
                                                      "skidpad", "--ds", "1e-9"]))
    cases.append(Case("track options", "--ds 0", ["track", "info", "paper_800m", "--ds", "0"]))
    cases.append(Case("track options", "--ds -1", ["track", "info", "paper_800m", "--ds",
                                                    "-1"]))
    cases.append(Case("track options", "--ds longer than the track",
                      ["track", "info", "skidpad", "--ds", "1e4"]))
    cases.append(Case("track options", "--smoothing -1", ["track", "info", "norisring",
                                                           "--smoothing", "-1"]))
    cases.append(Case("track options", "--smoothing nan", ["track", "info", "norisring",
                                                            "--smoothing", "nan"]))
    cases.append(Case("track options", "missing track", ["track", "info", str(d / "nope.csv")]))
    (d / "dir.csv").mkdir()
    cases.append(Case("track options", "track is a directory",
                      ["track", "info", str(d / "dir.csv")]))

    # ---- CLI options
    def cli(name: str, *argv: str, check: Check | None = None) -> None:
        cases.append(Case("CLI options", name, list(argv), check))

    cli("qss without --track", "qss", "--vehicle", "paper")
    cli("qss --v0 negative", "qss", "--vehicle", "paper", "--track", "acceleration_75m",
        "--v0", "-3")
    cli("qss --v0 nan", "qss", "--vehicle", "paper", "--track", "acceleration_75m",
        "--v0", "nan")
    cli("qss flying on an open track", "qss", "--vehicle", "paper", "--track",
        "acceleration_75m", "--start", "flying")
    cli("qss unknown vehicle", "qss", "--vehicle", "nope", "--track", "skidpad")
    cli("ocp --v0 on a flying lap", "ocp", "--vehicle", "paper", "--track", "skidpad",
        "--v0", "3")
    cli("ocp --ds 1e-4", "ocp", "--vehicle", "paper", "--track", "paper_800m", "--ds", "1e-4")
    cli("ocp --n 5", "ocp", "--vehicle", "paper", "--track", "skidpad", "--n", "5")
    cli("ocp both budgets", "ocp", "--vehicle", "paper", "--track", "skidpad",
        "--battery-budget-kj", "10", "--charge-sustaining")
    cli("unknown command", "fly")
    cli("vehicle show a directory", "vehicle", "show", str(d / "dir.toml"))
    w("a_file", "not a folder\n")
    cli("qss --out under a file", "qss", "--vehicle", "paper", "--track", "skidpad", "--out",
        str(d / "a_file" / "sub"))
    cli("ocp --out under a file", "ocp", "--vehicle", "paper", "--track", "skidpad", "--out",
        str(d / "a_file" / "sub"))
    cli("qss (valid)", "qss", "--vehicle", "paper", "--track", "skidpad", "--json",
        check=_lap_ok)
    cli("qss at the corner-limited gearing (valid)", "qss", "--vehicle", "paper", "--set",
        "driveline.final_drive=1.95", "--track", "paper_800m", "--json", check=_lap_ok)

    # ---- batch job files
    base = ('name = "a"\nsolver = "qss"\ncircuits = ["skidpad"]\nvehicles = ["paper"]\n'
            '[grid]\ndriveline.final_drive = [2.0, 3.0]\n')

    def job(name: str, text: str | bytes, *extra: str) -> None:
        cases.append(Case("batch job", name, ["batch", w(f"job_{name.replace(' ', '_')}.toml",
                                                          text), "--check", *extra]))

    job("binary", os.urandom(1000))
    job("utf16", base.encode("utf-16"))
    job("bad toml", base + "x = = 1\n")
    job("unknown key", base + "colour = 1\n")
    job("10^8 tasks", base.replace("[2.0, 3.0]", "{start = 1, stop = 9, num = 10000}")
        + "driveline.motor_ratio = {start = 1, stop = 9, num = 10000}\n")
    job("ocp n = 1e8", base.replace('"qss"', '"ocp"') + "[ocp]\nn = 100000000\n")
    job("qss ds = 1e-9", base + "[qss]\nds = 1e-9\n")
    job("max_iter = many", base.replace('"qss"', '"ocp"') + '[ocp.options]\nmax_iter = "many"\n')
    job("vehicle is a directory", base.replace('["paper"]', f'["{d / "dir.toml"}"]'))
    job("circuit is a directory", base.replace('["skidpad"]', f'["{d / "dir.csv"}"]'))
    here = d / "a" / "b" / "work"
    here.mkdir(parents=True)

    def stays_inside(out: str) -> str | None:
        leaked = [p for p in (d / "x", d / "a" / "x") if p.exists()]
        if leaked:
            return f"wrote outside the current folder: {leaked[0]}"
        return None if any(here.rglob("*journal*")) else "no journal in the current folder"

    cases.append(Case("batch job", "name '../../x', run without --out (valid)",
                      ["batch", w("job_escape.toml", base.replace('name = "a"',
                                                                  'name = "../../x"')),
                       "--no-progress"], stays_inside, str(here)))
    job("duplicate labels", base.replace('vehicles = ["paper"]\n', "")
        + '[[vehicles]]\nname = "paper"\nlabel = "a"\n[[vehicles]]\nname = "paper"\n'
        'label = "a"\n')
    job("grid value invalid", base.replace("[2.0, 3.0]", "[2.0, -3.0]"))
    job("grid key unknown", base.replace("driveline.final_drive", "driveline.fd"))
    return cases


def _figure_eight_gps() -> tuple[str, float]:
    """A figure-of-eight (about 490 m) as longitude/latitude degrees, from its crossing.

    Returns the file's text and the length of the polyline (m): a trace cut at its
    crossing would be half as long.
    """
    import numpy as np

    t = np.linspace(0.0, 2 * np.pi, 721)[:-1]
    a = 80.0
    x = a * np.sin(t)
    y = a * np.sin(t) * np.cos(t)
    lat0, lon0 = 61.1, 23.8
    lat = lat0 + y / 111_320.0
    lon = lon0 + x / (111_320.0 * np.cos(np.radians(lat0)))
    closed = np.r_[t, 2 * np.pi]
    length = float(np.sum(np.hypot(np.diff(a * np.sin(closed)),
                                   np.diff(a * np.sin(closed) * np.cos(closed)))))
    text = "".join(f"{lo:.9f}\t{la:.9f}\n" for lo, la in zip(lon, lat, strict=True))
    return text, length


def _classify(case: Case, rc: int | None, out: str, err: str) -> tuple[str, str]:
    if rc is None:
        return "hang", "time limit"
    if "Traceback (most recent call last)" in err or rc not in (0, 2, 130):
        last = err.strip().splitlines()[-1] if err.strip() else f"exit {rc}"
        return "traceback", last[:160]
    if case.check is None:
        if rc == 0:
            return "silent", "exit 0: " + (out.strip().splitlines() or [""])[0][:120]
        lines = [s for s in err.strip().splitlines() if s.strip()]
        if not lines:
            return "silent", "exit 2 without a message"
        if len(lines) > 3:
            return "traceback", f"{len(lines)} lines of error output"
        return "error", lines[-1][:160]
    if rc != 0:
        return "silent", "valid input refused: " + err.strip()[:140]
    why = case.check(out)
    return ("silent", why) if why else ("valid", "checked")


def _run(case: Case, timeout: float, env: dict[str, str]) -> tuple[Case, str, str, float]:
    cmd = [sys.executable, "-m", "hybridlap.cli", *case.argv]
    t0 = time.perf_counter()
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env,
                           errors="replace", cwd=case.cwd)
        kind, why = _classify(case, p.returncode, p.stdout, p.stderr)
    except subprocess.TimeoutExpired:
        kind, why = _classify(case, None, "", "")
    return case, kind, why, time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--timeout", type=float, default=120.0, help="seconds per case")
    ap.add_argument("--jobs", type=int, default=2, help="cases run at once")
    ap.add_argument("--only", help="run only the cases of this kind (e.g. 'batch job')")
    args = ap.parse_args(argv)
    d = Path(tempfile.mkdtemp(prefix="hybridlap_audit_"))
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONWARNINGS="ignore")
    try:
        cases = [c for c in _cases(d) if args.only is None or c.kind == args.only]
        with ThreadPoolExecutor(args.jobs) as pool:
            results = list(pool.map(lambda c: _run(c, args.timeout, env), cases))
    finally:
        shutil.rmtree(d, ignore_errors=True)
    kinds = ("error", "valid", "traceback", "hang", "silent")
    table: dict[str, dict[str, int]] = {}
    for case, kind, why, dt in results:
        print(f"{kind:9s} {dt:6.1f} s  [{case.kind}] {case.name}: {why}")
        row = table.setdefault(case.kind, dict.fromkeys(kinds, 0))
        row[kind] += 1
    import subprocess as sp

    commit = sp.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                    capture_output=True, text=True).stdout.strip()
    load = Path("/proc/loadavg").read_text().split()[:3] if Path("/proc/loadavg").exists() \
        else ["?"]
    print(f"\n{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, commit {commit}, "
          f"load average {' '.join(load)}, time limit {args.timeout:g} s\n")
    print("| kind of input | tried | clean errors | valid (checked) | tracebacks | hangs | "
          "silent |")
    print("|---|---|---|---|---|---|---|")
    tot = dict.fromkeys(kinds, 0)
    for k, row in table.items():
        n = sum(row.values())
        print(f"| {k} | {n} | " + " | ".join(str(row[x]) for x in kinds) + " |")
        for x in kinds:
            tot[x] += row[x]
    print(f"| **all** | {sum(tot.values())} | " + " | ".join(str(tot[x]) for x in kinds) + " |")
    return 1 if tot["traceback"] or tot["hang"] or tot["silent"] else 0


if __name__ == "__main__":
    sys.exit(main())
