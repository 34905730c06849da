"""OCP sweep steps: a fixed-ratio lap solved across a final-drive sweep (issue 15).

    python benchmarks/ocp_sweep.py                          # before, s10, today, resolve
    python benchmarks/ocp_sweep.py --variants before today --json out.json

The paper car on ``paper_800m`` at ``--ds`` (default 1 m), motor reduction ``--mr``
(default 1), final drive ``--fd-start`` to ``--fd-stop`` in steps of ``--fd-step``
(defaults 1.80 to 2.10 by 0.05). This is the inner solve of a sweep, measured as a sweep:

- ``before``: the defaults through session 9 (bounds as constraints, cold starts, the
  spline's call nodes); each step from QSS, since a primal-only start from the
  neighbouring lap took more iterations than QSS (docs/ocp_speed.md);
- ``s10``: the defaults of session 10 (the spline's call nodes in the derivatives); each
  step from the previous step's lap (its multipliers);
- ``s12``: the split model explicitly (engine fraction, motor and brake force as
  controls; the default); each step from the previous step's lap;
- ``today``: the defaults (the spline's Taylor data, decision 0010); each step from the
  previous step's lap;
- ``total``: one longitudinal force per node (``total_force=True``, decision 0011); each
  step from the previous step's lap;
- ``resolve``: ``warm_start`` with ``mu_init`` 1e-6 and warm-start pushes 1e-9 (the
  README's sweep options); each step from the previous lap;
- ``s14``: session 14's defaults, one Ipopt instance (``fast_resolve=False``, decision
  0013); each step from the previous lap. Every other variant that leaves
  ``fast_resolve`` unset runs its steps on the second instance.

The first step builds the problem and starts from QSS, so it is reported but left out of
the totals. Columns: Ipopt iterations and process CPU time (s) per step, the lap (s); the
totals over the later steps, with the CPU ratio base / variant (``--base``, default
``before``; > 1: faster). BLAS threads are limited to one; the load average is printed.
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

import ocp_speed  # noqa: E402  (the sibling script: its option sets, written once)

from hybridlap import provenance  # noqa: E402

#: variant (its SolverOptions keywords: ocp_speed.VARIANTS) -> start each step from the
#: previous lap
VARIANTS = {"before": False, "s10": True, "s12": True, "s13": True, "split": True,
            "today": True, "total": True, "resolve": True, "s14": True}


def run(name: str, fds: list[float], mr: float, ds: float) -> list[dict]:
    """Solve the sweep with one variant; return a row per step."""
    import hybridlap
    from hybridlap import ocp

    chain = VARIANTS[name]
    opts = ocp.SolverOptions(**ocp_speed.VARIANTS[name])
    veh = hybridlap.load_vehicle("paper")
    track = hybridlap.load_track("paper_800m").resample(ds)
    prev = None
    rows = []
    for fd in fds:
        car = veh.with_({"driveline.final_drive": fd, "driveline.motor_ratio": mr})
        c0 = time.process_time()
        res = ocp.solve(car, track, ds=None, options=opts, recover=False,
                        warm_start=prev if chain else None)
        cpu = time.process_time() - c0
        rows.append({"variant": name, "final_drive": fd, "cpu_s": cpu,
                     "iterations": res.stats.get("iterations_total"),
                     "lap_time_s": res.lap_time if res.success else None,
                     "status": res.status, "success": bool(res.success)})
        print(f"  {name:<8} FD {fd:5.3f}  {res.stats.get('iterations_total')!s:>4} it  "
              f"cpu {cpu:6.2f} s  {res.lap_time:.6f} s  {res.status}", flush=True)
        prev = res if res.success else None
    return rows


def main(argv: list[str] | None = None) -> int:
    """Run the variants one after another; print the totals (and write JSON)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    p.add_argument("--base", default="before", choices=list(VARIANTS))
    p.add_argument("--ds", type=float, default=1.0, help="mesh spacing (m)")
    p.add_argument("--mr", type=float, default=1.0, help="motor reduction (-)")
    p.add_argument("--fd-start", type=float, default=1.80)
    p.add_argument("--fd-stop", type=float, default=2.10)
    p.add_argument("--fd-step", type=float, default=0.05)
    p.add_argument("--json", default=None, metavar="FILE")
    args = p.parse_args(argv)
    if not (args.fd_step > 0 and args.fd_stop >= args.fd_start > 0):
        p.error("expected 0 < --fd-start <= --fd-stop and --fd-step > 0")
    n = int(round((args.fd_stop - args.fd_start) / args.fd_step)) + 1
    fds = [round(args.fd_start + i * args.fd_step, 10) for i in range(n)]
    if len(fds) < 2:
        p.error("the sweep needs at least two final drives")
    load0 = os.getloadavg()
    head = {"date": datetime.datetime.now(datetime.UTC).isoformat(timespec="minutes"),
            "git": provenance.git_commit(), "load_average_start": load0,
            "cores": os.cpu_count(), "ds_m": args.ds, "motor_ratio": args.mr,
            "final_drives": fds, "base": args.base}
    print(f"{head['date']} load average {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}")
    names = list(dict.fromkeys([args.base, *args.variants]))
    rows = [r for name in names for r in run(name, fds, args.mr, args.ds)]
    head["load_average_end"] = os.getloadavg()

    def total(name: str) -> tuple[int, float]:
        later = [r for r in rows if r["variant"] == name][1:]
        return sum(int(r["iterations"] or 0) for r in later), sum(r["cpu_s"] for r in later)

    base_cpu = total(args.base)[1]
    print(f"\n{'variant':<8} {'steps':>5} {'iterations':>10} {'cpu (s)':>8} {'ratio':>6}")
    summary = {}
    for name in names:
        it, cpu = total(name)
        summary[name] = {"iterations": it, "cpu_s": cpu, "cpu_ratio_vs_base": base_cpu / cpu}
        print(f"{name:<8} {len(fds) - 1:>5} {it:>10} {cpu:8.2f} {base_cpu / cpu:6.2f}")
    print(f"load average at the end {head['load_average_end'][0]:.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps({**head, "summary": summary, "rows": rows},
                                              indent=2, default=str) + "\n",
                                   encoding="utf-8")
    return 0 if all(r["success"] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
