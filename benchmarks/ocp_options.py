"""Ipopt option sets on the fixed-ratio lap, against the defaults measured in the same run.

    python benchmarks/ocp_options.py                          # every option set
    python benchmarks/ocp_options.py defaults sb amd --json out.json

The paper car at FD 1.8 / MR 1 on ``paper_800m`` resampled at ``--ds`` (1 m), from QSS,
``recover=False``. Each option set builds its own problem and solves it twice; the second
call's CPU time (``time.process_time``) is the figure (the first pays CasADi's derivative
generation). Prints the date, commit, load average, and for each set its iterations, CPU
time, ratio to ``defaults`` (> 1: faster), lap and Ipopt status.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from hybridlap import provenance  # noqa: E402

#: option set name -> SolverOptions keywords
SETS = {
    "defaults": {},
    "mono2": {"mu_strategy": "monotone", "extra": {"mu_init": 1e-2}},
    "mono3": {"mu_strategy": "monotone", "extra": {"mu_init": 1e-3}},
    "loqo": {"extra": {"mu_oracle": "loqo"}},
    "amd": {"mumps_pivot_order": 0},
    "sb": {"simple_bounds": True},
    "sbp": {"simple_bounds": True, "spline_pieces": True},
    # the split's tie-break before 2026-12-17 (session 8; the default is "engine_use")
    "motor_idle": {"split_tie_break": "motor_idle"},
    "qamd": {"mumps_pivot_order": 6},
}


def main(argv: list[str] | None = None) -> int:
    """Run the option sets; print the table (and write JSON with ``--json``)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("sets", nargs="*", default=list(SETS), choices=list(SETS))
    p.add_argument("--ds", type=float, default=1.0, help="mesh spacing (m)")
    p.add_argument("--json", default=None, metavar="FILE")
    args = p.parse_args(argv)
    import hybridlap
    from hybridlap import ocp, qss

    names = list(dict.fromkeys(["defaults", *args.sets]))
    head = {"date": datetime.datetime.now(datetime.UTC).isoformat(timespec="minutes"),
            "commit": (provenance.git_commit() or {}).get("commit", "unknown")[:9],
            "load_average_start": os.getloadavg(), "ds_m": args.ds}
    print(f"{head['date']} commit {head['commit']} load average "
          f"{head['load_average_start'][0]:.2f}")
    veh = hybridlap.load_vehicle("paper").with_({"driveline.final_drive": 1.8,
                                                 "driveline.motor_ratio": 1.0})
    track = hybridlap.load_track("paper_800m").resample(args.ds)
    qss.solve(veh, track)  # warm-up (numba, tables): not timed
    rows = []
    for name in names:
        opts = ocp.SolverOptions(**SETS[name])
        for _call in (1, 2):
            c0 = time.process_time()
            r = ocp.solve(veh, track, ds=None, options=opts, recover=False)
            cpu = time.process_time() - c0
        rows.append({"set": name, "cpu_s": cpu, "iterations": r.stats.get("iterations_total"),
                     "lap_time_s": r.lap_time if r.success else None, "status": r.status,
                     "success": bool(r.success)})
    base = rows[0]["cpu_s"]
    print(f"{'set':<9} {'iter':>5} {'cpu':>7} {'ratio':>6} {'lap':>10}  status")
    for row in rows:
        row["ratio_to_defaults"] = base / row["cpu_s"] if row["cpu_s"] > 0 else None
        lap = "-" if row["lap_time_s"] is None else f"{row['lap_time_s']:.6f}"
        print(f"{row['set']:<9} {row['iterations']!s:>5} {row['cpu_s']:7.2f} "
              f"{row['ratio_to_defaults']:6.2f} {lap:>10}  {row['status']}")
    head["load_average_end"] = os.getloadavg()
    print(f"load average at the end {head['load_average_end'][0]:.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps({**head, "rows": rows}, indent=2) + "\n",
                                   encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
