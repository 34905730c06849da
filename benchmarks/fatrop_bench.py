"""fatrop against Ipopt on the lap-time OCP, in one process (issue 15).

    python benchmarks/fatrop_bench.py                       # paper_800m, 1 m, fixed + free
    python benchmarks/fatrop_bench.py --ds 4 --cases fixed --json out.json
    python benchmarks/fatrop_bench.py --fatrop-option mu_init=1e-3

Rows, interleaved, after one untimed QSS lap (numba and table warm-up):

- ``ipopt``: today's problem (:class:`ocp.OCPProblem`, Ipopt + MUMPS, default options);
- ``ipopt_stagewise``: the stage-wise NLP of :class:`ocp.stagewise.StagewiseProblem`
  solved by Ipopt (the same discretisation laid out for fatrop: a control of the lift);
- ``fatrop``: that NLP solved by fatrop (``StagewiseProblem(..., solver="fatrop")``).

Cases: ``fixed`` (FD 1.8 / MR 1, one solve from QSS on a problem built in the row, so
the CPU time includes CasADi's derivative generation, reported apart as ``build`` where
it is done before the solve) and ``free`` (final drive and motor reduction free: for Ipopt
``ocp.solve`` with ``recover=False``; for fatrop the same start, the coarse QSS grid's best
ratios, and the same two stages on one stage-wise problem, a failure reported as one).

CPU time is ``time.process_time`` of this process; the load average is printed; BLAS
threads are limited to one. Ratios are against the ``ipopt`` row of the same case.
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
FIXED = (1.8, 1.0)  #: final drive, motor reduction of the fixed case
ROWS = ("ipopt", "ipopt_stagewise", "fatrop")


def _loadavg() -> str:
    try:
        return Path("/proc/loadavg").read_text(encoding="utf-8").strip()
    except OSError:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())


def _fixed(row: str, veh, track, opts, fatrop_options):  # noqa: ANN001, ANN202
    from hybridlap.ocp.problem import OCPProblem
    from hybridlap.ocp.stagewise import StagewiseProblem

    from hybridlap import qss

    guess = qss.solve(veh, track)
    c0 = time.process_time()
    if row == "ipopt":
        prob = OCPProblem(veh, track.n, track.closed, options=opts)
    else:
        prob = StagewiseProblem(veh, track.n, track.closed, opts,
                                "ipopt" if row == "ipopt_stagewise" else "fatrop",
                                fatrop_options)
    build = time.process_time() - c0
    res = prob.solve(track, FIXED[0], FIXED[1], guess)
    return res, build, res.stats.get("iterations")


def _free(row: str, veh, track, opts, fatrop_options):  # noqa: ANN001, ANN202
    """Free ratios: ``ocp.solve`` (Ipopt), or the same start and two stages with fatrop."""
    from hybridlap.ocp.stagewise import StagewiseProblem
    from hybridlap.ocp.strategy import Request, qss_ratio_start

    from hybridlap import ocp, qss

    if row == "ipopt":
        res = ocp.solve(veh, track, free=BOTH, ds=None, options=opts, recover=False)
        return res, math.nan, res.stats.get("iterations_total")
    if row != "fatrop":
        return None, math.nan, None
    # what ocp.solve does with stages="two_stage" and recover=False (ocp.strategy)
    bounds = dict(ocp.DEFAULT_BOUNDS)
    req = Request(veh, track, BOTH, bounds, ocp.make_transcription("trapezoidal"), opts,
                  0.0, None, "flying", False, False, {})
    _, fd0, mr0 = qss_ratio_start(req, refine=False)
    guess = qss.solve(veh.with_({"driveline.final_drive": fd0,
                                 "driveline.motor_ratio": mr0}), track)
    c0 = time.process_time()
    prob = StagewiseProblem(veh, track.n, track.closed, opts, "fatrop", fatrop_options)
    build = time.process_time() - c0
    s1 = prob.solve(track, fd0, mr0, guess)
    res = prob.solve(track, bounds[BOTH[0]], bounds[BOTH[1]], s1 if s1.success else guess)
    iters = s1.stats["iterations"] + res.stats["iterations"]
    if s1.success and (not res.success or res.lap_time > s1.lap_time):
        res = s1  # the first stage's lap is kept (as ocp.strategy does)
    return res, build, iters


def run_all(rows: list[str], cases: list[str], track_name: str, ds: float,
            fatrop_options: dict) -> list[dict]:
    """Run every case for every row, interleaved; return the result rows."""
    import hybridlap
    from hybridlap import ocp, qss

    veh = hybridlap.load_vehicle("paper")
    track = hybridlap.load_track(track_name).resample(ds)
    fixed = veh.with_({"driveline.final_drive": FIXED[0], "driveline.motor_ratio": FIXED[1]})
    qss.solve(fixed, track)  # warm-up: not timed
    out = []
    for case in cases:
        for row in rows:
            opts = ocp.SolverOptions()
            c0, t0 = time.process_time(), time.perf_counter()
            if case == "fixed":
                res, build, iters = _fixed(row, fixed, track, opts, fatrop_options)
            else:
                res, build, iters = _free(row, veh, track, opts, fatrop_options)
                if res is None:
                    continue
            cpu, wall = time.process_time() - c0, time.perf_counter() - t0
            r = {"row": row, "case": case, "cpu_s": cpu, "build_cpu_s": build,
                 "wall_s": wall, "iterations": iters, "success": bool(res.success),
                 "status": res.status, "lap_time_s": res.lap_time if res.success else None,
                 "objective_s": res.stats.get("objective"),
                 "unconverged_lap_time_s": res.stats.get("unconverged_lap_time_s"),
                 "fatrop_compute_sd_s": res.stats.get("fatrop_compute_sd_s"),
                 "fatrop_time_total_s": res.stats.get("fatrop_time_total_s"),
                 "final_drive": res.params.get("final_drive"),
                 "motor_ratio": res.params.get("motor_ratio"), "load": _loadavg()}
            out.append(r)
            lap = f"{res.lap_time:.5f}" if res.success else \
                f"nan (stopped at {res.stats.get('unconverged_lap_time_s', math.nan):.5f})"
            print(f"  {row:<16} {case:<6} cpu {cpu:7.2f} s (build {build:5.2f})  wall "
                  f"{wall:7.2f} s  {iters!s:>5} it  lap {lap}  {res.status}", flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the rows; print the table (and write JSON with ``--json``)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rows", nargs="+", default=list(ROWS), choices=list(ROWS))
    p.add_argument("--cases", nargs="+", default=["fixed", "free"], choices=["fixed", "free"])
    p.add_argument("--track", default="paper_800m")
    p.add_argument("--ds", type=float, default=1.0, help="mesh spacing (m)")
    p.add_argument("--fatrop-option", action="append", default=[], metavar="NAME=VALUE",
                   help="a fatrop option (number) for the fatrop row; repeatable")
    p.add_argument("--json", default=None, metavar="FILE")
    args = p.parse_args(argv)
    fo = {}
    for item in args.fatrop_option:
        k, _, v = item.partition("=")
        fo[k] = float(v) if any(c in v for c in ".e") else int(v)
    head = {"date": datetime.datetime.now(datetime.UTC).isoformat(timespec="minutes"),
            "commit": (provenance.git_commit() or {}).get("commit", "unknown")[:9],
            "loadavg_start": _loadavg(), "cores": os.cpu_count(),
            "track": args.track, "ds_m": args.ds, "fatrop_options": fo}
    print(f"{head['date']} commit {head['commit']} /proc/loadavg {head['loadavg_start']}")
    rows = run_all(list(args.rows), list(args.cases), args.track, args.ds, fo)
    head["loadavg_end"] = _loadavg()
    base = {r["case"]: r for r in rows if r["row"] == "ipopt"}
    print(f"\n{'row':<16} {'case':<6} {'cpu':>7} {'iter':>5} {'lap':>10} {'rel. lap':>9} "
          f"{'cpu ratio':>9}  status")
    for r in rows:
        b = base.get(r["case"])
        r["cpu_ratio_ipopt_over_row"] = b["cpu_s"] / r["cpu_s"] if b else math.nan
        rel = (r["lap_time_s"] / b["lap_time_s"] - 1.0) if b and b["lap_time_s"] \
            and r["lap_time_s"] else math.nan
        r["lap_rel_to_ipopt"] = rel
        lap = "-" if r["lap_time_s"] is None else f"{r['lap_time_s']:.5f}"
        print(f"{r['row']:<16} {r['case']:<6} {r['cpu_s']:7.2f} {r['iterations']!s:>5} "
              f"{lap:>10} {rel:9.1e} {r['cpu_ratio_ipopt_over_row']:9.2f}  {r['status']}")
    print(f"/proc/loadavg at the end {head['loadavg_end']}")
    if args.json:
        Path(args.json).write_text(json.dumps({**head, "rows": rows}, indent=2,
                                              default=str) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
