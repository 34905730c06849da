"""OCP speed: build time, Ipopt time, iterations and lap time on paper_800m.

    python benchmarks/ocp_bench.py                      # free ratios and fixed, 1 m and 0.5 m,
                                                        # trapezoidal and Radau-3
    python benchmarks/ocp_bench.py --ds 1 --cases free  # one mesh, the issue's case only
    python benchmarks/ocp_bench.py --json out.json      # also write the rows as JSON
    python benchmarks/ocp_bench.py --ds 1 --methods trapezoidal --energy-kj 115 \
        --gearing 1.951 1         # each case also with a battery budget (issue 5's check)

Cases, each with the track's width (racing line):

- ``free``: final drive and motor reduction free within ``ocp.DEFAULT_BOUNDS`` (the
  issue's benchmark). Its wall time includes the coarse QSS grid that picks the start;
- ``fixed``: the vehicle's own gearing (the inner solve of a ratio sweep).

Columns: mesh points; ``build`` = ``OCPProblem`` construction (s); ``first`` = wall time of
the ``ocp.solve`` call (s: QSS warm start, CasADi's first-solve set-up, Ipopt, result
extraction, the QSS comparison lap); ``ipopt`` = Ipopt's own wall time (s, CasADi
``t_wall_total``); ``again`` = wall time of a second identical ``ocp.solve`` (s: the
set-up is done, as in a sweep's inner solve; skipped after a failure); iterations;
``ms/pt`` = Ipopt time per mesh point (ms). Recovery is off by default (``--recover``
turns it on), so that a time is one Ipopt run.

TUM anchor (DESIGN.md): global_racetrajectory_optimization's minimum-time mode (a
double-track model) spent about 130 s in Ipopt on a 2.4 km track. Its optimisation runs
on the track resampled at ``stepsize_reg = 3.0 m`` (``params/racecar.ini``), so we take
2400 m / 3 m = 800 points, i.e. about 130 s / 800 = 163 ms per point. Their model has
more states and controls per point than ours (3 states, 4 controls), so the per-point
figure compares problem sizes only roughly.

``--energy-kj B``: after each case's solve without a budget, the same case is solved with
``battery_budget = B`` kJ, in the same run (the energy problem is built untimed; its
wall time includes the solve without budget that ``ocp.solve`` runs first as its start);
the row gains ``energy_wall_s`` and its ratio to the first no-budget call (issue 5's goal:
within 2x), and the same ratio of the process's CPU times (``energy_cpu_ratio``: less
sensitive to other jobs on the machine than the wall times). ``--gearing FD MR``
replaces the car's own ratios (the ``fixed`` case's gearing): at the bundled gearing the
77 V motor has no torque above 8.5 m/s, so a budget hardly binds there; 1.951/1 is the
QSS-optimal gearing of ``studies.energy``.

The goal of issue 4 is <= 5 s wall at 1 m on one core: BLAS threads are limited to one
here (Ipopt with MUMPS is single-threaded). The machine's load average is printed.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

TUM_IPOPT_S = 130.0  #: s in Ipopt, TUM minimum-time, 2.4 km track
TUM_LENGTH_M = 2400.0
TUM_STEP_M = 3.0  #: stepsize_reg in TUM's racecar.ini (the optimisation mesh)
TUM_MS_PER_POINT = 1e3 * TUM_IPOPT_S / (TUM_LENGTH_M / TUM_STEP_M)

BOTH = ("driveline.final_drive", "driveline.motor_ratio")


def run_case(case: str, ds: float, method: str, max_iter: int, recover: bool,
             verbose: bool = False, energy_kj: float | None = None,
             gearing: tuple[float, float] | None = None) -> dict:
    """Solve one benchmark case; return its row."""
    import hybridlap
    from hybridlap import ocp

    veh = hybridlap.load_vehicle("paper")
    if gearing is not None:
        veh = veh.with_({"driveline.final_drive": gearing[0],
                         "driveline.motor_ratio": gearing[1]})
    track = hybridlap.load_track("paper_800m").resample(ds)
    tm = ocp.Radau(3) if method == "radau3" else ocp.Trapezoidal()
    options = ocp.SolverOptions(max_iter=max_iter, verbose=verbose)
    free = BOTH if case == "free" else ()
    # the problem ocp.solve uses: None resolved for free ratios (ocp.solver.options_for)
    from hybridlap.ocp.solver import options_for

    built = options_for(options, free)
    t0 = time.perf_counter()
    ocp.get_problem(veh, track.n, track.closed, tm, built)
    build_wall = time.perf_counter() - t0
    t0, c0 = time.perf_counter(), time.process_time()
    res = ocp.solve(veh, track, free=free, transcription=tm, width=True, ds=None,
                    options=options, recover=recover)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    # the same problem solved again: CasADi's one-time set-up is done (a sweep's inner solve)
    again, rewall = None, math.nan
    if res.success:
        t0 = time.perf_counter()
        again = ocp.solve(veh, track, free=free, transcription=tm, width=True, ds=None,
                          options=options, recover=recover)
        rewall = time.perf_counter() - t0
    erow: dict = {}
    if energy_kj is not None and res.success:
        budget = 1e3 * energy_kj
        ocp.get_problem(veh, track.n, track.closed, tm, options, energy=True)  # build untimed
        t0, c0 = time.perf_counter(), time.process_time()
        eres = ocp.solve(veh, track, free=free, transcription=tm, width=True, ds=None,
                         options=options, recover=recover, battery_budget=budget)
        ewall, ecpu = time.perf_counter() - t0, time.process_time() - c0
        erow = {"energy_budget_j": budget, "energy_success": bool(eres.success),
                "energy_status": eres.status, "energy_wall_s": ewall,
                "energy_iterations": eres.stats.get("iterations_total"),
                "energy_lap_time_s": eres.lap_time if eres.success else None,
                "energy_net_j": eres.stats.get("battery_net_j"),
                "energy_ratio": ewall / wall, "energy_cpu_s": ecpu, "first_cpu_s": cpu,
                "energy_cpu_ratio": ecpu / cpu}
    st = res.stats
    ipopt = st.get("ipopt_time_s", math.nan)
    ipopt = float(ipopt) if ipopt is not None else math.nan
    per_point = ipopt if math.isfinite(ipopt) else float(st.get("solve_time_s", math.nan))
    return {
        "case": case, "ds_m": ds, "transcription": repr(tm), "n_points": track.n,
        "success": bool(res.success), "status": res.status,
        "lap_time_s": res.lap_time if res.success else None,
        "qss_lap_time_s": st.get("qss_lap_time_s"),
        "final_drive": res.params.get("final_drive"), "motor_ratio": res.params.get("motor_ratio"),
        "iterations": st.get("iterations"), "attempts": len(st.get("attempts", [])),
        "build_time_s": float(st.get("build_time_s", build_wall)),
        "solve_time_s": float(st.get("solve_time_s", math.nan)),
        "ipopt_time_s": ipopt, "wall_time_s": wall, "resolve_wall_s": rewall,
        "resolve_ipopt_s": float(again.stats.get("ipopt_time_s", math.nan)) if again
        else math.nan,
        "resolve_lap_time_s": again.lap_time if again and again.success else None,
        "ms_per_point": 1e3 * per_point / track.n,
        "ms_per_point_source": "ipopt" if math.isfinite(ipopt) else "solve_time_s",
        **erow,
    }


def _fmt(v: object, spec: str) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return format(v, spec)


def print_table(rows: list[dict]) -> None:
    """Print the rows as a table, with the TUM anchor."""
    head = (f"{'case':<6} {'ds':>4} {'method':<16} {'points':>6} {'build':>6} {'first':>7} "
            f"{'ipopt':>7} {'again':>6} {'iter':>5} {'ms/pt':>6} {'lap (s)':>8}  status")
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['case']:<6} {r['ds_m']:>4g} {r['transcription']:<16} {r['n_points']:>6d} "
              f"{_fmt(r['build_time_s'], '6.2f')} {_fmt(r['wall_time_s'], '7.2f')} "
              f"{_fmt(r['ipopt_time_s'], '7.2f')} {_fmt(r['resolve_wall_s'], '6.2f')} "
              f"{_fmt(r['iterations'], '5d')} "
              f"{_fmt(r['ms_per_point'], '6.2f')} {_fmt(r['lap_time_s'], '8.3f')}  "
              f"{r['status']}" + (f" ({r['attempts']} attempts)" if r["attempts"] > 1 else ""))
    print(f"TUM anchor: {TUM_IPOPT_S:.0f} s in Ipopt on {TUM_LENGTH_M / 1e3:.1f} km at "
          f"{TUM_STEP_M:g} m (stepsize_reg) = {TUM_LENGTH_M / TUM_STEP_M:.0f} points = "
          f"{TUM_MS_PER_POINT:.0f} ms per point (double-track model)")
    for r in rows:
        if "energy_wall_s" in r:
            print(f"with budget {r['energy_budget_j'] / 1e3:.1f} kJ: {r['case']} "
                  f"ds={r['ds_m']:g} {r['transcription']}: {r['energy_wall_s']:.2f} s wall, "
                  f"{_fmt(r['energy_iterations'], 'd')} iterations in all (its start "
                  f"included), lap "
                  f"{_fmt(r['energy_lap_time_s'], '.3f')} s, net "
                  f"{_fmt(r['energy_net_j'] and r['energy_net_j'] / 1e3, '.1f')} kJ "
                  f"({r['energy_status']}); {r['energy_ratio']:.2f} x the solve without "
                  f"(CPU {r['energy_cpu_s']:.2f} against {r['first_cpu_s']:.2f} s: "
                  f"{r['energy_cpu_ratio']:.2f} x)")


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; print a table (and write JSON with ``--json``)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ds", type=float, nargs="+", default=[1.0, 0.5], help="mesh spacings (m)")
    p.add_argument("--methods", nargs="+", default=["trapezoidal", "radau3"],
                   choices=["trapezoidal", "radau3"])
    p.add_argument("--cases", nargs="+", default=["free", "fixed"], choices=["free", "fixed"])
    p.add_argument("--max-iter", type=int, default=3000, help="Ipopt max_iter")
    p.add_argument("--recover", action="store_true", help="allow the documented recovery")
    p.add_argument("--verbose", action="store_true", help="Ipopt log")
    p.add_argument("--energy-kj", type=float, default=None, metavar="B",
                   help="also solve each case with a battery budget of B kJ per lap")
    p.add_argument("--gearing", type=float, nargs=2, default=None, metavar=("FD", "MR"),
                   help="final drive and motor reduction instead of the car's own")
    p.add_argument("--json", default=None, metavar="FILE", help="write the rows as JSON")
    args = p.parse_args(argv)
    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} cores; "
          f"paper car on paper_800m with width")
    rows = []
    for case in args.cases:
        for ds in args.ds:
            for method in args.methods:
                row = run_case(case, ds, method, args.max_iter, args.recover, args.verbose,
                               args.energy_kj, args.gearing)
                rows.append(row)
                print(f"  {case} ds={ds:g} {method}: {row['status']} in "
                      f"{row['wall_time_s']:.1f} s", flush=True)
    print()
    print_table(rows)
    if args.json:
        body = {"rows": rows, "load_average": load, "tum_ms_per_point": TUM_MS_PER_POINT,
                "tum_assumption": f"{TUM_IPOPT_S:g} s / ({TUM_LENGTH_M:g} m / "
                                  f"{TUM_STEP_M:g} m)"}
        Path(args.json).write_text(json.dumps(body, indent=2, default=str) + "\n",
                                   encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
