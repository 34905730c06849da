"""OCP speed, variants against the code path before issue 15 in one process.

    python benchmarks/ocp_speed.py                        # paper_800m, 1 m, every variant
    python benchmarks/ocp_speed.py --variants today new --json out.json

Each variant is a :class:`ocp.SolverOptions`; ``today`` is the default code path (two
stages, Ipopt + MUMPS; without the energy block simple bounds, warm starts and the NLP's
derivatives with the engine spline's Taylor data), ``s14`` the defaults of session 14
(one Ipopt instance, re-solves too: ``fast_resolve=False``, decision 0013; every variant
that leaves ``fast_resolve`` unset re-solves on the second instance), ``s13`` the
defaults of session 13
(the split model, no approach rows at the speed caps; decision 0012), ``split`` the split
model with the rows, ``s12`` the split model (``total_force=False``), ``total`` one
longitudinal force (decision 0011, the default at fixed ratios since 0012), ``s10``
the defaults of session 10 (the spline's call nodes in the derivatives), ``before`` the
defaults through session 9 (bounds as constraints, cold starts, call nodes), ``new``
the engine spline as SX pieces (``spline_pieces=True``). The variants run interleaved,
case by case (each case once per variant before the next case), after one untimed QSS
lap that pays numba's and the tables' warm-up. Cases, in this order (``--cases`` picks some):

- ``free first``: ``ocp.solve`` with final drive and motor reduction free, its problem not
  built yet (set-up, CasADi's derivative generation, every Ipopt run);
- ``free again``: the same call again (the problem built; starts from QSS again);
- ``fixed first``: the ratios fixed at FD 1.8 / MR 1 (the problem is the one the free
  cases built, unless ``--cases`` leaves them out: then it is built here);
- ``fixed re-solve``: the fixed case again with ``warm_start`` the previous lap (the inner
  solve of a sweep).

Columns: CPU time of the process over the call (``time.process_time``, s), wall time
(s), Ipopt iterations over every run, the lap (s), and the CPU ratio base / variant of
the same case (> 1: faster; ``--base``, default ``today``; ``before`` is the defaults
through session 9, the issue's baseline). On a shared machine the CPU ratio is the figure
to read; the load average is printed. BLAS threads are limited to one.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from hybridlap import provenance  # noqa: E402

BOTH = ("driveline.final_drive", "driveline.motor_ratio")
#: variant name -> SolverOptions keywords
VARIANTS = {
    "today": {},
    # the defaults through session 9: bounds as constraints, cold starts (decision 0009),
    # the spline's call nodes (decision 0010)
    "before": {"simple_bounds": False, "warm_start": False, "spline_taylor": False},
    # the defaults of session 10: the spline's call nodes (decision 0010)
    "s10": {"spline_taylor": False},
    # the split's tie-break before 2026-12-17 (docs/ocp_speed.md, session 8)
    "motor_idle": {"split_tie_break": "motor_idle"},
    "new": {"spline_pieces": True},
    "warm": {"simple_bounds": False, "warm_start": True},
    # single-variable bounds as Ipopt's variable bounds, alone and with warm multipliers
    "sb": {"simple_bounds": True, "warm_start": False},
    "sbwarm": {"simple_bounds": True, "warm_start": True},
    "joint": {"stages": "joint", "warm_start": True},
    "amd": {"warm_start": True, "mumps_pivot_order": 0},
    # a sweep's inner solve: warm multipliers, a small initial barrier, tight pushes
    "resolve": {"warm_start": True, "extra": {"mu_init": 1e-6, "warm_start_bound_push": 1e-9,
                                              "warm_start_mult_bound_push": 1e-9}},
    # the multipliers' step: the one that minimises the new dual infeasibility (session 12)
    "alpha_y": {"extra": {"alpha_for_y": "min-dual-infeas"}},
    "alpha_ys": {"extra": {"alpha_for_y": "safer-min-dual-infeas"}},
    # the adaptive barrier without its switch to the monotone mode (session 12)
    "nmm": {"extra": {"adaptive_mu_globalization": "never-monotone-mode"}},
    # the split model, explicitly (session 13; the default)
    "s12": {"total_force": False},
    # one longitudinal force per node, split after the solve, free ratios too (session 13)
    "total": {"total_force": True},
    # the defaults of session 13: the split model, no approach rows at the speed caps
    "s13": {"total_force": False, "cap_rows": False},
    # the split model with the caps' approach rows (decision 0012)
    "split": {"total_force": False},
    # the defaults of session 14: one Ipopt instance, re-solves too (decision 0013)
    "s14": {"fast_resolve": False},
}
CASES = ("free first", "free again", "fixed first", "fixed re-solve")
FIXED = (1.8, 1.0)  #: final drive, motor reduction of the fixed case


def _timed(fn):  # noqa: ANN001, ANN202
    t0, c0 = time.perf_counter(), time.process_time()
    res = fn()
    return res, time.process_time() - c0, time.perf_counter() - t0


def run_all(names: list[str], track_name: str, ds: float,
            cases: tuple[str, ...] = CASES) -> list[dict]:
    """Run every case for every variant, interleaved case by case; return the rows."""
    import hybridlap
    from hybridlap import ocp, qss

    veh = hybridlap.load_vehicle("paper")
    # the mesh of the measurements (and ocp_bench): the track as loaded, resampled
    track = hybridlap.load_track(track_name).resample(ds)
    fixed = veh.with_({"driveline.final_drive": FIXED[0], "driveline.motor_ratio": FIXED[1]})
    qss.solve(fixed, track)  # warm-up (numba, tables): not timed
    opts = {name: ocp.SolverOptions(**VARIANTS[name]) for name in names}
    last: dict[str, object] = {}
    rows = []

    def row(name: str, case: str, res, cpu: float, wall: float) -> None:  # noqa: ANN001
        rows.append({"variant": name, "case": case, "cpu_s": cpu, "wall_s": wall,
                     "iterations": res.stats.get("iterations_total"),
                     "lap_time_s": res.lap_time if res.success else None,
                     "status": res.status, "success": bool(res.success),
                     "final_drive": res.params.get("final_drive"),
                     "motor_ratio": res.params.get("motor_ratio"),
                     "load": os.getloadavg()[0]})
        print(f"  {name:<6} {case:<15} cpu {cpu:7.2f} s  wall {wall:7.2f} s  "
              f"{res.stats.get('iterations_total')!s:>4} it  {res.lap_time:.5f} s  "
              f"{res.status}", flush=True)

    def call(name: str, case: str):  # noqa: ANN202
        o = opts[name]
        if case.startswith("free"):
            return ocp.solve(veh, track, free=BOTH, ds=None, options=o, recover=False)
        start = last.get(name) if case == "fixed re-solve" else None
        return ocp.solve(fixed, track, ds=None, options=o, recover=False, warm_start=start)

    for case in cases:
        for name in names:
            res, c, w = _timed(lambda: call(name, case))  # noqa: B023
            if case == "fixed first":
                last[name] = res
            row(name, case, res, c, w)
    return rows


def main(argv: list[str] | None = None) -> int:
    """Run the variants; print the table (and write JSON with ``--json``)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    p.add_argument("--track", default="paper_800m")
    p.add_argument("--ds", type=float, default=1.0, help="mesh spacing (m)")
    p.add_argument("--base", default="today", choices=list(VARIANTS),
                   help="the variant the CPU ratios are taken against (default today)")
    p.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES),
                   help="the cases to run, in this order (default all; 'fixed re-solve' "
                        "needs 'fixed first'); without the free cases a fixed first call "
                        "builds its problem")
    p.add_argument("--json", default=None, metavar="FILE")
    args = p.parse_args(argv)
    load0 = os.getloadavg()
    head = {"date": datetime.datetime.now(datetime.UTC).isoformat(timespec="minutes"),
            "commit": (provenance.git_commit() or {}).get("commit", "unknown")[:9],
            "load_average_start": load0, "cores": os.cpu_count(),
            "track": args.track, "ds_m": args.ds}
    print(f"{head['date']} commit {head['commit']} load average {load0[0]:.2f} "
          f"{load0[1]:.2f} {load0[2]:.2f} on {os.cpu_count()} cores")
    names = list(dict.fromkeys([args.base, *args.variants]))
    cases = tuple(c for c in CASES if c in args.cases)
    if "fixed re-solve" in cases and "fixed first" not in cases:
        p.error("'fixed re-solve' needs 'fixed first'")
    head["cases"] = list(cases)
    rows = run_all(names, args.track, args.ds, cases)
    head["load_average_end"] = os.getloadavg()
    base = {r["case"]: r for r in rows if r["variant"] == args.base}
    head["base"] = args.base
    print(f"\n{'variant':<7} {'case':<15} {'cpu':>7} {'wall':>7} {'iter':>5} {'lap':>9} "
          f"{'cpu ratio':>9}")
    for r in rows:
        b = base.get(r["case"])
        ratio = b["cpu_s"] / r["cpu_s"] if b and r["cpu_s"] > 0 else math.nan
        r["cpu_ratio_vs_base"] = ratio
        lap = "-" if r["lap_time_s"] is None else f"{r['lap_time_s']:.5f}"
        print(f"{r['variant']:<7} {r['case']:<15} {r['cpu_s']:7.2f} {r['wall_s']:7.2f} "
              f"{r['iterations']!s:>5} {lap:>9} {ratio:9.2f}")
    print(f"load average at the end {head['load_average_end'][0]:.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps({**head, "rows": rows}, indent=2,
                                              default=str) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
