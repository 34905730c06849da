"""QSS speed benchmark (issue 2): one lap, a 30 x 15 gearing grid, and a plain-Python lap.

Run on demand (not part of the tests), pinned to one thread::

    NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 python benchmarks/qss_bench.py [--json]

What it times, after a warm-up call (numba compile, or loading its ``cache=True`` cache):

* ``lap``: one flying lap of the paper car on ``paper_800m`` at 0.5 m spacing, the
  compiled kernel alone (``qss.kernel.lap``: apex limits capped at the top speed, the
  forward and backward passes, the lap time), median of batches;
* ``solve``: the same lap through ``qss.solve`` (resampled track given; includes the
  Python set-up and every output channel);
* ``grid``: ``qss.sweep`` over final drive 1..30 (30 values) x motor reduction 2..15
  (15 values), 450 laps, best of ``--grid-repeat`` runs;
* wall-clock times, and the process's CPU time beside them (on a shared machine the
  CPU time leaves out the waits for a core);
* ``plain``: the same lap in plain Python (``qss.kernel.plain_python().lap``, every
  kernel rebound to its ``.py_func``), checked equal to the kernel to 1e-12.

Goals (issue 2): <= 0.25 ms per lap and <= 0.15 s for the grid on one core.

``--compare BASE_PYTHON`` (issue 15): old against new in one run. ``BASE_PYTHON`` is the
interpreter of a venv holding the old code (e.g. a ``git worktree`` of main at the start
commit with its own venv); this file's ``--measure`` runs in it and in this interpreter,
alternately (``--rounds`` times each), and the table gives each figure's median CPU time
and the ratio old / new: ``qss.solve`` (every channel, and ``channels="lap"`` where the
code has it), the kernel ``lap``, ``qss.sweep`` (30 x 15), the same with load transfer
(``chassis.cog_height`` 0.3, rear drive), and ``hybridlap qss`` as a new process (wall
and CPU, numba's cache warm). With the date, both commits and ``/proc/loadavg``.
"""

from __future__ import annotations

import os

for _var in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # before numpy / numba are imported

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numba  # noqa: E402
import numpy as np  # noqa: E402
from hybridlap.qss import kernel, solver  # noqa: E402

import hybridlap  # noqa: E402
from hybridlap import qss  # noqa: E402
from hybridlap.sysinfo import cpu_model  # noqa: E402

GOAL_LAP_MS = 0.25
GOAL_GRID_S = 0.15


def _load() -> float:
    try:
        return float(os.getloadavg()[0])
    except OSError:
        return float("nan")


def _batches(fn, batch: int, n_batches: int) -> tuple[list[float], list[float]]:
    """Per-call wall and CPU times (s) of ``fn()``, one mean per batch of ``batch`` calls.

    The CPU time (``time.process_time``) leaves out the time this process waited for a
    core, so on a shared machine it is the closer figure to an idle one.
    """
    wall, cpu = [], []
    for _ in range(n_batches):
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(batch):
            fn()
        wall.append((time.perf_counter() - t0) / batch)
        cpu.append((time.process_time() - c0) / batch)
    return wall, cpu


def run(track_name: str = "paper_800m", ds: float = 0.5, batch: int = 100,
        n_batches: int = 20, grid_repeat: int = 5, plain_repeat: int = 3) -> dict:
    """Run the benchmark; return the figures as a JSON-ready dict."""
    veh = hybridlap.load_vehicle("paper")
    track = hybridlap.load_track(track_name, ds=ds)
    fd, mr = veh.driveline.final_drive, veh.driveline.motor_ratio
    fds = np.linspace(1.0, 30.0, 30)
    mrs = np.linspace(2.0, 15.0, 15)

    # warm-up: compile, or load numba's on-disk cache
    t0 = time.perf_counter()
    ref = qss.solve(veh, track)
    qss.sweep(veh, track, fds[:2], mrs[:2])
    warm = time.perf_counter() - t0

    # the kernel's arguments, built exactly as qss.solve builds them
    tb = solver._tables(veh)
    pt = solver._pt(veh, fd, mr, tb)
    vtop = qss.qss_top_speed(veh, fd, mr)
    path = solver._path(veh, track, "flying")
    vs, ve = solver._start_speed("flying", veh, fd, path, None, vtop)
    args = (path.ds, path.kappa, path.vcorner, vs, ve, tb.gtab, tb.htab, pt, tb.consts, vtop)
    v_k, t_k = kernel.lap(*args)
    assert abs(t_k - ref.lap_time) <= 1e-12 * ref.lap_time

    lap_times, lap_cpu = _batches(lambda: kernel.lap(*args), batch, n_batches)
    solve_times, _ = _batches(lambda: qss.solve(veh, track), max(batch // 10, 1), n_batches)
    grid_times, grid_cpu, grid = [], [], None
    for _ in range(grid_repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        grid = qss.sweep(veh, track, fds, mrs)
        grid_times.append(time.perf_counter() - t0)
        grid_cpu.append(time.process_time() - c0)

    plain = kernel.plain_python()
    plain_times, plain_cpu = [], []
    for _ in range(plain_repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        v_p, t_p = plain.lap(*args)
        plain_times.append(time.perf_counter() - t0)
        plain_cpu.append(time.process_time() - c0)
    plain_err = float(np.max(np.abs(v_p - v_k) / v_k))

    lap_s = statistics.median(lap_times)
    grid_s = min(grid_times)
    plain_s = min(plain_times)
    i, j = np.unravel_index(np.nanargmin(grid), grid.shape)
    return {
        "track": track_name, "n_points": int(track.n), "ds_m": ds,
        "length_m": float(track.length), "vehicle": veh.name,
        "lap_time_s": float(ref.lap_time),
        "lap_ms": lap_s * 1e3, "lap_ms_min": min(lap_times) * 1e3,
        "lap_cpu_ms": statistics.median(lap_cpu) * 1e3,
        "lap_ns_per_point": lap_s / track.n * 1e9,
        "solve_ms": statistics.median(solve_times) * 1e3,
        "grid_shape": [int(fds.size), int(mrs.size)],
        "grid_s": grid_s, "grid_s_median": statistics.median(grid_times),
        "grid_cpu_s": min(grid_cpu),
        "grid_ms_per_lap": grid_s / grid.size * 1e3,
        "grid_best": {"final_drive": float(fds[i]), "motor_ratio": float(mrs[j]),
                      "lap_time_s": float(grid[i, j])},
        "grid_nan": int(np.isnan(grid).sum()),
        "plain_python_ms": plain_s * 1e3, "plain_python_max_rel_diff": plain_err,
        "plain_python_cpu_ms": min(plain_cpu) * 1e3,
        "speedup_vs_plain_python": plain_s / lap_s,
        "speedup_vs_plain_python_cpu": min(plain_cpu) / statistics.median(lap_cpu),
        "warmup_s": warm,
        "goal_lap_ms": GOAL_LAP_MS, "goal_grid_s": GOAL_GRID_S,
        "lap_goal_met": lap_s * 1e3 <= GOAL_LAP_MS, "grid_goal_met": grid_s <= GOAL_GRID_S,
        "numba": numba.__version__, "numpy": np.__version__,
        "python": platform.python_version(), "cpu": cpu_model(),
        "numba_num_threads": int(numba.config.NUMBA_NUM_THREADS),
        "cpu_count": os.cpu_count(), "load_average_1min": _load(),
    }


def _table(r: dict) -> str:
    ok = {True: "yes", False: "NO"}
    rows = [
        ("lap, kernel (qss.kernel.lap)", f"{r['lap_ms']:.3f} ms", f"<= {GOAL_LAP_MS} ms",
         ok[r["lap_goal_met"]]),
        ("  best batch", f"{r['lap_ms_min']:.3f} ms", "", ""),
        ("  CPU time (median)", f"{r['lap_cpu_ms']:.3f} ms", "", ""),
        ("  per track point", f"{r['lap_ns_per_point']:.0f} ns", "", ""),
        ("lap, qss.solve (with channels)", f"{r['solve_ms']:.3f} ms", "", ""),
        (f"grid {r['grid_shape'][0]} x {r['grid_shape'][1]} (qss.sweep)",
         f"{r['grid_s']:.4f} s", f"<= {GOAL_GRID_S} s", ok[r["grid_goal_met"]]),
        ("  median of the runs", f"{r['grid_s_median']:.4f} s", "", ""),
        ("  CPU time (best run)", f"{r['grid_cpu_s']:.4f} s", "", ""),
        ("  per lap in the grid", f"{r['grid_ms_per_lap']:.3f} ms", "", ""),
        ("lap, plain Python (reference)", f"{r['plain_python_ms']:.1f} ms", "", ""),
        ("  CPU time", f"{r['plain_python_cpu_ms']:.1f} ms", "", ""),
        ("speed-up vs plain Python", f"{r['speedup_vs_plain_python']:.0f} x", "", ""),
        ("  in CPU time", f"{r['speedup_vs_plain_python_cpu']:.0f} x", "", ""),
        ("warm-up (compile or cache load)", f"{r['warmup_s']:.2f} s", "", ""),
    ]
    head = (f"QSS benchmark: {r['vehicle']} car on {r['track']} ({r['n_points']} points, "
            f"{r['ds_m']} m, lap {r['lap_time_s']:.3f} s)\n"
            f"numba {r['numba']}, numpy {r['numpy']}, Python {r['python']}, "
            f"{r['numba_num_threads']} thread(s), {r['cpu']}, load average "
            f"{r['load_average_1min']:.2f} on {r['cpu_count']} cores\n")
    w = max(len(x[0]) for x in rows)
    lines = [f"{'item':<{w}}  {'time':>11}  {'goal':>10}  met"]
    lines += [f"{a:<{w}}  {b:>11}  {c:>10}  {d}" for a, b, c, d in rows]
    best = r["grid_best"]
    tail = (f"grid best: final drive {best['final_drive']:g}, motor reduction "
            f"{best['motor_ratio']:g}, {best['lap_time_s']:.3f} s; "
            f"plain Python equals the kernel to {r['plain_python_max_rel_diff']:.1e}")
    return head + "\n".join(lines) + "\n" + tail


def _cpu_per_call(fn, n_min: int = 20, t_min: float = 0.3) -> float:
    """Median CPU time (s) per call of ``fn()`` over 5 batches of at least ``t_min`` s."""
    fn()
    n, c0 = 0, time.process_time()
    while n < n_min or time.process_time() - c0 < t_min / 5:
        fn()
        n += 1
    out = []
    for _ in range(5):
        c0 = time.process_time()
        for _ in range(n):
            fn()
        out.append((time.process_time() - c0) / n)
    return statistics.median(out)


def measure(track_name: str = "paper_800m", ds: float = 0.5) -> dict:
    """CPU times (s) of the figures ``--compare`` reports, in this interpreter's hybridlap."""
    import inspect

    from hybridlap import axles

    veh0 = hybridlap.load_vehicle("paper")
    track = hybridlap.load_track(track_name, ds=ds)
    has_channels = "channels" in inspect.signature(qss.solve).parameters
    out: dict = {"n_points": int(track.n), "has_channels": has_channels}
    fds = np.linspace(1.0, 30.0, 30)
    mrs = np.linspace(2.0, 15.0, 15)
    for tag, veh in (("pm", veh0), ("lt", axles.with_load_transfer(veh0, 0.3))):
        fd, mr = veh.driveline.final_drive, veh.driveline.motor_ratio
        tb = solver._tables(veh)
        pt = solver._pt(veh, fd, mr, tb)
        vtop = qss.qss_top_speed(veh, fd, mr)
        path = solver._path(veh, track, "flying")
        vs, ve = solver._start_speed("flying", veh, fd, path, None, vtop)
        args = (path.ds, path.kappa, path.vcorner, vs, ve, tb.gtab, tb.htab, pt, tb.consts,
                vtop)
        out[f"{tag}_lap_time_s"] = float(qss.solve(veh, track).lap_time)
        out[f"{tag}_kernel"] = _cpu_per_call(lambda a=args: kernel.lap(*a))
        out[f"{tag}_solve_all"] = _cpu_per_call(lambda v=veh: qss.solve(v, track))
        if has_channels:
            out[f"{tag}_solve_lap"] = _cpu_per_call(
                lambda v=veh: qss.solve(v, track, channels="lap"))
        # a new car object each time: no cache of the cornering limits
        out[f"{tag}_solve_new_car"] = _cpu_per_call(
            lambda v=veh: qss.solve(v.with_({"mass": v.mass}), track), n_min=5)
    out["pm_sweep"] = _cpu_per_call(lambda: qss.sweep(veh0, track, fds, mrs), n_min=2,
                                    t_min=0.5)
    return out


def _git(path: str, *args: str) -> str:
    import subprocess

    try:
        return subprocess.run(["git", "-C", path, *args], capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "?"


def _cli_once(python: str, track_name: str) -> tuple[float, float]:
    """Wall and CPU time (s) of ``hybridlap qss`` as a new process of ``python``."""
    import resource
    import subprocess

    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([python, "-m", "hybridlap.cli", "qss", "--vehicle", "paper", "--track",
                    track_name], check=True, capture_output=True)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


def compare(base_python: str, rounds: int = 3, track_name: str = "paper_800m",
            ds: float = 0.5, cli_track: str = "paper_800m") -> dict:
    """Measure old (``base_python``) and new (this interpreter) alternately; medians."""
    import subprocess
    from pathlib import Path

    here = str(Path(__file__).resolve())
    sides = {"old": base_python, "new": sys.executable}
    runs: dict = {k: [] for k in sides}
    cli: dict = {k: [] for k in sides}
    load = [Path("/proc/loadavg").read_text().split()[:3] if Path("/proc/loadavg").exists()
            else ["?"]]
    for py in sides.values():  # warm numba's caches (compiled once per venv)
        _cli_once(py, cli_track)
    for _ in range(rounds):
        for side, py in sides.items():
            res = subprocess.run([py, here, "--measure", "--track", track_name, "--ds",
                                  str(ds)], check=True, capture_output=True, text=True)
            runs[side].append(json.loads(res.stdout.strip().splitlines()[-1]))
            cli[side].append(_cli_once(py, cli_track))
    if Path("/proc/loadavg").exists():
        load.append(Path("/proc/loadavg").read_text().split()[:3])
    med = {side: {k: statistics.median(r[k] for r in rs) for k in rs[0]
                  if isinstance(rs[0][k], float)} for side, rs in runs.items()}
    for side in sides:
        med[side]["cli_wall"] = statistics.median(w for w, _ in cli[side])
        med[side]["cli_cpu"] = statistics.median(c for _, c in cli[side])
    # the old checkout: where the base interpreter imports hybridlap from
    where = subprocess.run([base_python, "-c", "import hybridlap; print(hybridlap.__file__)"],
                           capture_output=True, text=True)
    base_dir = str(Path(where.stdout.strip()).parent) if where.returncode == 0 else "?"
    return {"date_utc": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "old_commit": _git(base_dir, "rev-parse", "--short", "HEAD"),
            "new_commit": _git(str(Path(here).parent), "rev-parse", "--short", "HEAD"),
            "load_average": load, "rounds": rounds, "track": track_name, "ds_m": ds,
            "cli_track": cli_track, "median": med, "runs": runs, "cli_runs": cli,
            "cpu": cpu_model(), "cpu_count": os.cpu_count()}


_ROWS = (
    ("qss.solve, every channel (ms)", "pm_solve_all", 1e3),
    ('qss.solve, channels="lap" (ms)', "pm_solve_lap", 1e3),
    ("qss.solve, a new car object (ms)", "pm_solve_new_car", 1e3),
    ("kernel lap (ms)", "pm_kernel", 1e3),
    ("qss.sweep 30 x 15 (s)", "pm_sweep", 1.0),
    ("load transfer: qss.solve (ms)", "lt_solve_all", 1e3),
    ('load transfer: channels="lap" (ms)', "lt_solve_lap", 1e3),
    ("load transfer: a new car object (ms)", "lt_solve_new_car", 1e3),
    ("load transfer: kernel lap (ms)", "lt_kernel", 1e3),
    ("hybridlap qss, wall (s)", "cli_wall", 1.0),
    ("hybridlap qss, CPU (s)", "cli_cpu", 1.0),
)


def _compare_table(r: dict) -> str:
    old, new = r["median"]["old"], r["median"]["new"]
    lines = [f"QSS old ({r['old_commit']}) vs new ({r['new_commit']}), {r['date_utc']}, "
             f"{r['track']} at {r['ds_m']} m, median of {r['rounds']} interleaved runs, "
             f"CPU time unless wall; load average {r['load_average']}",
             "", "| figure | old | new | old / new |", "|---|---|---|---|"]
    for label, key, scale in _ROWS:
        o = old.get(key, old.get(key.replace("_lap", "_all")))
        n = new.get(key)
        if n is None or o is None:
            continue
        lines.append(f"| {label} | {o * scale:.3g} | {n * scale:.3g} | {o / n:.1f} |")
    lines.append(f"| lap time, point mass / load transfer (s) | {old['pm_lap_time_s']:.6f} / "
                 f"{old['lt_lap_time_s']:.6f} | {new['pm_lap_time_s']:.6f} / "
                 f"{new['lt_lap_time_s']:.6f} | |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print a table, or JSON with ``--json``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--track", default="paper_800m", help="bundled track name or path")
    ap.add_argument("--ds", type=float, default=0.5, help="track spacing (m)")
    ap.add_argument("--batches", type=int, default=20, help="timing batches for one lap")
    ap.add_argument("--grid-repeat", type=int, default=5, help="grid runs (best is kept)")
    ap.add_argument("--compare", metavar="BASE_PYTHON",
                    help="old vs new: the python of a venv with the old code (see above)")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds of --compare")
    ap.add_argument("--cli-track", default="paper_800m", help="circuit of 'hybridlap qss'")
    ap.add_argument("--measure", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.measure:  # one side of --compare: one JSON line
        print(json.dumps(measure(args.track, args.ds)))
        return 0
    if args.compare:
        r = compare(args.compare, args.rounds, args.track, args.ds, args.cli_track)
        print(json.dumps(r, indent=2) if args.json else _compare_table(r))
        return 0
    r = run(args.track, args.ds, n_batches=args.batches, grid_repeat=args.grid_repeat)
    print(json.dumps(r, indent=2) if args.json else _table(r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
