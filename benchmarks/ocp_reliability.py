"""OCP reliability: does ``ocp.solve`` converge on every bundled circuit with both cars?

    python benchmarks/ocp_reliability.py                       # the full table (issue 4)
    python benchmarks/ocp_reliability.py --circuits skidpad fsds_competition_1 --cars paper
    python benchmarks/ocp_reliability.py --ds 2                # one mesh for every circuit
    python benchmarks/ocp_reliability.py --json out.json       # also write the rows as JSON
    python benchmarks/ocp_reliability.py --option spline_pieces=true    # an option set
    python benchmarks/ocp_reliability.py --base-option spline_taylor=false  # paired, per case

For every bundled circuit (``hybridlap.bundled_tracks()``) and each car (``paper``, the
paper's hybrid, and ``fs_combustion``, the engine-only example car), one
``ocp.solve(vehicle, track, free=..., width=True)`` with the documented recovery on, as a
user would call it:

- free ratios: ``paper`` frees the final drive and the motor reduction, ``fs_combustion``
  (no motor) the final drive, within ``ocp.DEFAULT_BOUNDS``; the start is the best point
  of the coarse QSS grid, as ``ocp.solve`` does by default. ``--fixed``: every ratio at
  the car's own gearing instead (the laps of the one-force model, decision 0011);
- mesh: 1 m on circuits up to ``--max-points`` (default 2,500) points at 1 m, 2 m on
  longer ones (Brands Hatch, Paul Ricard) to keep the whole table within about 15 min on a
  2-core machine; ``--ds`` sets one spacing for all. The table states each mesh;
- open circuits (``track.closed`` False: the 75 m acceleration run) run as standing starts
  from rest, closed ones as flying laps;
- circuits without width data (zero width: the logged Paul Ricard lap and the Toijala GPS
  trace) cannot hold a car of 1.40 m with ``width=True`` (``ocp.solve`` rightly returns
  ``infeasible_width``); they run on the centreline (``width=False``) and the table says
  ``centreline``.

Columns: circuit, length (m), mesh spacing (m) and points, car, width used, success,
Ipopt status, iterations (of the run that gave the result, and the sum over every
attempt), Ipopt's wall time (s, CasADi ``t_wall_total`` of the last attempt), the wall
time of the whole ``ocp.solve`` call (s: coarse QSS grid, warm start, set-up, every Ipopt
attempt, the QSS comparison lap), the OCP lap time (s; none after a failure), the QSS
centreline lap at the OCP's ratios (``stats["qss_lap_time_s"]``), the optimised ratios,
and the recovery attempts (``stats["attempts"]``). ``cpu`` is the process's CPU time
over the same call (s): on a shared machine the closer figure to an idle one. Problem
build time is reported separately (``build_time_s`` in the JSON): each case builds its
own problem before the timed call.

Check (``check``): a converged lap is compared with the QSS centreline lap at the same
ratios. With the track's width it may not be slower (issue 4; slack ``WIDTH_SLACK``); on
the centreline the two must agree within ``CENTRELINE_TOL`` (1e-3, the README's
validation tolerance). Ipopt reporting success at a point that fails this is a spurious
stationary point: the row is marked ``SUSPECT`` and counts as a failure.

Paired runs (``--base-option KEY=VALUE``, repeatable): each case is solved first with the
base options and then with ``--option``'s, in the same process, one after the other, so
the two see the same machine. Both rows are kept (``variant`` ``"base"`` or ``"main"``);
``cpu_with_build_s`` is the CPU time including the problem's build (an option that moves
derivative generation from the first solve into the build is otherwise favoured), and
a summary gives the lap changes and the CPU ratio base / main per car and in all.

The process exits non-zero if any case failed to converge or failed the check. BLAS
threads are limited to one; the machine's load average is printed.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

CARS = ("paper", "fs_combustion")
#: ratios freed per car (a car without a motor frees the final drive only)
FREE = {"paper": ("driveline.final_drive", "driveline.motor_ratio"),
        "fs_combustion": ("driveline.final_drive",)}
FINE_DS = 1.0  #: m, mesh of circuits up to MAX_POINTS points
COARSE_DS = 2.0  #: m, mesh of longer circuits
MAX_POINTS = 2500  #: points at FINE_DS above which COARSE_DS is used
WIDTH_SLACK = 1e-4  #: OCP with width vs QSS centreline: never slower, up to this (-)
CENTRELINE_TOL = 1e-3  #: OCP vs QSS on the centreline: |gap| within this (README)


def mesh_for(length: float, ds: float | None = None, max_points: int = MAX_POINTS) -> float:
    """Mesh spacing (m) for a circuit of ``length`` (m): ``ds`` if given, else 1 or 2 m."""
    if ds is not None:
        return float(ds)
    return FINE_DS if length / FINE_DS <= max_points else COARSE_DS


def _prebuild(vehicle: Any, track: Any, options: Any) -> float:
    """Build (or fetch) the problem ``ocp.solve`` will use; return its build time (s).

    ``ocp.solve`` reuses the problem ``ocp.get_problem`` returns for the same vehicle
    object, mesh and options. Its Ipopt instances record Ipopt's wall time
    (``record_time``), so ``ipopt_time_s`` is in every result.
    """
    from hybridlap import ocp

    prob = ocp.get_problem(vehicle, track.n, track.closed, "trapezoidal", options)
    return prob.build_time


def parse_options(items: list[str], flag: str,
                  parser: argparse.ArgumentParser) -> dict[str, Any]:
    """Return ``KEY=VALUE`` items as a dict (VALUE as JSON, else as a string).

    A malformed item is ``parser``'s error, naming ``flag``.
    """
    out: dict[str, Any] = {}
    for item in items:
        key, sep, val = item.partition("=")
        if not sep:
            parser.error(f"{flag} {item!r}: expected KEY=VALUE")
        try:
            out[key] = json.loads(val)
        except json.JSONDecodeError:
            out[key] = val
    return out


def plausibility(success: bool, lap: float, qss_lap: float | None, width: bool) -> str:
    """Check a converged lap against QSS on the centreline at the same ratios.

    With the track's width the OCP lap may not be slower than the QSS lap (issue 4), up
    to ``WIDTH_SLACK``; on the centreline the two solve the same problem and must agree
    within ``CENTRELINE_TOL``. Returns ``"ok"``, ``"-"`` (no lap) or what failed: a
    converged Ipopt run that fails this is a spurious stationary point, not a lap time.
    """
    if not success or qss_lap is None or not math.isfinite(qss_lap):
        return "-"
    gap = (lap - qss_lap) / qss_lap
    if width and gap > WIDTH_SLACK:
        return f"slower than QSS by {100 * gap:.2f} %"
    if not width and abs(gap) > CENTRELINE_TOL:
        return f"off QSS by {100 * gap:+.2f} %"
    return "ok"


def run_case(circuit: str, car: str, ds: float | None = None, max_points: int = MAX_POINTS,
             recover: bool = True, verbose: bool = False,
             solver_options: dict[str, Any] | None = None,
             fixed: bool = False) -> dict[str, Any]:
    """Solve one (circuit, car) case as ``ocp.solve`` is called by a user; return its row."""
    import hybridlap
    from hybridlap import ocp

    veh = hybridlap.load_vehicle(car)
    raw = hybridlap.load_track(circuit)
    h = mesh_for(raw.length, ds, max_points)
    track = raw.resample(h)
    has_width = bool(min(track.w_left + track.w_right) >= veh.width)
    start = "flying" if track.closed else "standing"
    options = ocp.SolverOptions(verbose=verbose, **(solver_options or {}))
    if start == "standing":  # as ocp.solve tightens it (same key for the problem cache)
        from dataclasses import replace

        options = replace(options, tol=1e-10, acceptable_tol=1e-10)
    free = () if fixed else FREE.get(car, ("driveline.final_drive",))
    # the options ocp.solve builds its problem with (None resolved for free ratios)
    from hybridlap.ocp.solver import options_for

    build = _prebuild(veh, track, options_for(options, free))
    t0, c0 = time.perf_counter(), time.process_time()
    res = ocp.solve(veh, track, free=free, width=has_width, ds=None, start=start,
                    options=options, recover=recover)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    st = res.stats
    attempts = st.get("attempts", [])
    ipopt = st.get("ipopt_time_s")
    check = plausibility(res.success, res.lap_time, st.get("qss_lap_time_s"), has_width)
    return {
        "circuit": circuit, "length_m": raw.length, "ds_m": h, "n_points": track.n,
        "closed": bool(track.closed), "start": start, "car": car, "free": list(free),
        "width": "track" if has_width else "centreline",
        "success": bool(res.success), "status": res.status, "message": res.message,
        "check": check, "ok": bool(res.success) and check == "ok",
        "iterations": st.get("iterations"),
        "iterations_total": sum(int(a.get("iterations") or 0) for a in attempts)
        if attempts else st.get("iterations"),
        "ipopt_time_s": float(ipopt) if ipopt is not None else math.nan,
        "solve_wall_s": wall, "solve_cpu_s": cpu, "build_time_s": build,
        "lap_time_s": res.lap_time if res.success else None,
        "qss_lap_time_s": st.get("qss_lap_time_s"),
        # energy totals (J), to compare the split of paired models
        "fuel_energy_j": st.get("fuel_energy_j") if res.success else None,
        "battery_net_j": st.get("battery_net_j") if res.success else None,
        "final_drive": res.params.get("final_drive") if res.success else None,
        "motor_ratio": res.params.get("motor_ratio")
        if res.success and veh.motor is not None else None,
        "attempts": [a.get("strategy") + ": " + str(a.get("status")) for a in attempts],
        "recovered": bool(st.get("recovered", False)),
    }


def _fmt(v: object, spec: str) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return format(v, spec)


def print_table(rows: list[dict[str, Any]], file: Any = None) -> None:
    """Print the rows as a table."""
    file = file or sys.stdout
    head = (f"{'circuit':<19} {'car':<13} {'mesh':>12} {'width':<10} {'lap (s)':>8} "
            f"{'QSS (s)':>8} {'FD':>6} {'MR':>5} {'iter':>5} {'ipopt':>6} {'wall':>6} {'cpu':>6}"
            "  status")
    print(head, file=file)
    print("-" * len(head), file=file)
    for r in rows:
        mesh = f"{r['ds_m']:g} m/{r['n_points']}"
        status = r["status"] if r["success"] else f"FAILED {r['status']}"
        if r["success"] and r["check"] != "ok":
            status = f"SUSPECT {status}: {r['check']}"
        if len(r["attempts"]) > 1:
            status += f" (attempt {len(r['attempts'])}: {r['attempts'][-1].split(':')[0]})"
        if r["start"] == "standing":
            status += ", standing"
        print(f"{r['circuit']:<19} {r['car']:<13} {mesh:>12} {r['width']:<10} "
              f"{_fmt(r['lap_time_s'], '8.3f')} {_fmt(r['qss_lap_time_s'], '8.3f')} "
              f"{_fmt(r['final_drive'], '6.2f')} {_fmt(r['motor_ratio'], '5.2f')} "
              f"{_fmt(r['iterations'], '5d')} {_fmt(r['ipopt_time_s'], '6.1f')} "
              f"{_fmt(r['solve_wall_s'], '6.1f')} {_fmt(r['solve_cpu_s'], '6.1f')}  {status}",
              file=file)


def print_pairs(rows: list[dict[str, Any]], file: Any = None) -> None:
    """Print each case's lap change and CPU ratio (with the build) base / main."""
    file = file or sys.stdout
    base = {(r["circuit"], r["car"]): r for r in rows if r["variant"] == "base"}
    tot: dict[str, list[float]] = {}
    print(f"\n{'circuit':<19} {'car':<13} {'lap change':>11} {'fuel change':>11} "
          f"{'battery (kJ)':>15} {'iter':>11} {'cpu base':>9} {'cpu main':>9} {'ratio':>6}",
          file=file)
    for r in rows:
        b = base.get((r["circuit"], r["car"]))
        if r["variant"] != "main" or b is None:
            continue
        change = math.nan if r["lap_time_s"] is None or b["lap_time_s"] is None else \
            (r["lap_time_s"] - b["lap_time_s"]) / b["lap_time_s"]
        fb, fm = b.get("fuel_energy_j"), r.get("fuel_energy_j")
        fuel = (fm - fb) / fb if fb and fm is not None else math.nan
        eb, em = b.get("battery_net_j"), r.get("battery_net_j")
        batt = f"{eb / 1e3:.2f}/{em / 1e3:.2f}" if eb is not None and em is not None else "-"
        cb, cm = b["cpu_with_build_s"], r["cpu_with_build_s"]
        for k in (r["car"], "all"):
            t = tot.setdefault(k, [0.0, 0.0])
            t[0] += cb
            t[1] += cm
        print(f"{r['circuit']:<19} {r['car']:<13} {change:>+11.1e} {fuel:>+11.1e} {batt:>15} "
              f"{b['iterations_total']:>5}/{r['iterations_total']:<5} {cb:>9.1f} {cm:>9.1f} "
              f"{cb / cm:>5.2f}x", file=file)
    for k, (cb, cm) in tot.items():
        print(f"CPU with build, {k}: {cb:.0f} s -> {cm:.0f} s ({cb / cm:.2f}x)", file=file)


def main(argv: list[str] | None = None) -> int:
    """Run the cases; print a table (and write JSON with ``--json``); 1 if any failed."""
    import hybridlap

    circuits_all = sorted(hybridlap.bundled_tracks())
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--circuits", nargs="+", default=circuits_all, choices=circuits_all,
                   metavar="NAME", help="bundled circuits (default: all)")
    p.add_argument("--cars", nargs="+", default=list(CARS), help="bundled vehicles")
    p.add_argument("--ds", type=float, default=None,
                   help=f"one mesh spacing (m) for every circuit; default {FINE_DS:g} m, "
                        f"{COARSE_DS:g} m above --max-points points")
    p.add_argument("--max-points", type=int, default=MAX_POINTS,
                   help=f"points at {FINE_DS:g} m above which {COARSE_DS:g} m is used")
    p.add_argument("--no-recover", action="store_true", help="one Ipopt run per case")
    p.add_argument("--fixed", action="store_true",
                   help="every ratio fixed at the car's own (its vehicle file's) instead of "
                        "free")
    p.add_argument("--verbose", action="store_true", help="Ipopt log")
    p.add_argument("--json", default=None, metavar="FILE", help="write the rows as JSON")
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                   help="a SolverOptions field (VALUE as JSON), e.g. spline_pieces=true")
    p.add_argument("--base-option", action="append", default=None, metavar="KEY=VALUE",
                   help="paired run: each case first with these options, then with "
                        "--option's (see the module docstring)")
    args = p.parse_args(argv)

    solver_options = parse_options(args.option, "--option", p)
    base_options = None if args.base_option is None else parse_options(
        args.base_option, "--base-option", p)
    variants = [("main", solver_options)] if base_options is None else \
        [("base", base_options), ("main", solver_options)]
    load = os.getloadavg()
    from hybridlap import provenance

    git = provenance.git_commit()  # at the start: the code the run imported
    started = time.strftime("%Y-%m-%dT%H:%M%z")
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} cores; "
          f"ocp.solve with width, {'fixed' if args.fixed else 'free'} ratios, recovery "
          f"{'off' if args.no_recover else 'on'}",
          flush=True)
    rows = []
    t_all = time.perf_counter()
    for circuit in args.circuits:
        for car in args.cars:
            for name, opts in variants:
                c0 = time.process_time()
                row = run_case(circuit, car, args.ds, args.max_points, not args.no_recover,
                               args.verbose, opts, args.fixed)
                row["cpu_with_build_s"] = time.process_time() - c0
                row["variant"] = name
                rows.append(row)
                tag = f" [{name}]" if base_options is not None else ""
                print(f"  {circuit} / {car}{tag}: {row['status']} in "
                      f"{row['solve_wall_s']:.1f} s", flush=True)
    total = time.perf_counter() - t_all
    load_end = os.getloadavg()
    for name, _ in variants:
        print(f"\n{name} options" if base_options is not None else "")
        print_table([r for r in rows if r["variant"] == name])
    if base_options is not None:
        print_pairs(rows)
    failed = [r for r in rows if not r["ok"]]
    what = "solves" if base_options is not None else "cases"
    print(f"\n{len(rows) - len(failed)}/{len(rows)} {what} converged and checked; total "
          f"{total:.0f} s; "
          f"load average at the end {load_end[0]:.2f} {load_end[1]:.2f} {load_end[2]:.2f}")
    if args.json:
        import dataclasses

        from hybridlap import ocp

        body = {"rows": rows, "load_average_start": load, "load_average_end": load_end,
                "solver_options": solver_options, "base_options": base_options,
                "resolved_options": dataclasses.asdict(ocp.SolverOptions(**solver_options)),
                "resolved_base_options": None if base_options is None else
                dataclasses.asdict(ocp.SolverOptions(**base_options)),
                "fixed_ratios": bool(args.fixed),
                "total_wall_s": total, "date": started,
                "finished": time.strftime("%Y-%m-%dT%H:%M%z"), "git": git}
        Path(args.json).write_text(json.dumps(body, indent=2, default=str) + "\n",
                                   encoding="utf-8")
    for r in failed:
        print(f"FAILED: {r['circuit']} / {r['car']}: {r['status']}; {r['check']}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
