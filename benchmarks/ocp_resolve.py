"""OCP re-solves: the same lap again, and a sweep's next step, on every bundled circuit.

    python benchmarks/ocp_resolve.py                          # both cars, every circuit
    python benchmarks/ocp_resolve.py --circuits paper_800m --cars paper
    python benchmarks/ocp_resolve.py --base-option fast_resolve=false --json out.json

For every bundled circuit and car of ``benchmarks/ocp_reliability.py`` (its meshes, its
standing starts on open circuits, its centreline runs where a circuit has no width), at
the car's own ratios:

1. ``first``: ``ocp.solve`` from QSS (not timed against anything: it builds the problem);
2. ``again``: ``ocp.solve`` from that lap, the same ratios (the same lap again);
3. ``step``: from the ``again`` lap (the problem's own last one), the final drive
   ``--step`` (default 2 %) higher (a sweep's next step);
4. ``check``: the step's ratios solved from QSS on a problem with ``warm_start`` and
   ``fast_resolve`` off, a cold start (one such problem per option set's structure, so
   both rows may share it).

Each case runs with the base options (``--base-option KEY=VALUE``, default
``fast_resolve=false``: one Ipopt instance, session 14's path) and then with the main
options (``--option``, default none: today's defaults), one after the other in the same
process. The table gives the iterations and CPU time of ``again`` and ``step`` for both,
the CPU ratio base / main, and how far each lap is from the cold ``check`` (relative).
Exit status 1 if any solve failed or a re-solved lap is more than ``SAME_LAP`` from its
check. BLAS threads are limited to one; the load average is printed.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))

import ocp_reliability as rel  # noqa: E402

SAME_LAP = 1e-4  #: a re-solved lap within this (relative) of the cold solve at its ratios


def run_case(circuit: str, car: str, step: float, options: dict[str, Any],
             label: str) -> dict[str, Any]:
    """The four solves of one (circuit, car) case with one option set; return its row."""
    import hybridlap
    from hybridlap import ocp

    veh = hybridlap.load_vehicle(car)
    raw = hybridlap.load_track(circuit)
    h = rel.mesh_for(raw.length)
    track = raw.resample(h)
    width = bool(min(track.w_left + track.w_right) >= veh.width)
    start = "flying" if track.closed else "standing"
    opts = ocp.SolverOptions(**options)
    if start == "standing":  # as ocp.solve tightens it
        opts = replace(opts, tol=1e-10, acceptable_tol=1e-10)
    kw = dict(width=width, ds=None, start=start, options=opts, recover=False)
    stepped = veh.with_({"driveline.final_drive": veh.driveline.final_drive * (1 + step)})
    row: dict[str, Any] = {"circuit": circuit, "car": car, "variant": label, "ds_m": h,
                           "n_points": track.n, "width": "track" if width else "centreline"}
    laps = {}
    for case, car_c, warm in (("first", veh, None), ("again", veh, "first"),
                              ("step", stepped, "again")):
        c0 = time.process_time()
        res = ocp.solve(car_c, track, warm_start=laps.get(warm), **kw)
        row[f"{case}_cpu_s"] = time.process_time() - c0
        row[f"{case}_iterations"] = res.stats.get("iterations")
        row[f"{case}_lap_s"] = res.lap_time if res.success else None
        row[f"{case}_status"] = res.status
        row[f"{case}_fast_resolve"] = bool(res.stats.get("fast_resolve", False))
        laps[case] = res
    cold = ocp.solve(stepped, track, **{**kw, "options": replace(opts, fast_resolve=False,
                                                                  warm_start=False)})
    row["check_lap_s"] = cold.lap_time if cold.success else None
    row["ok"] = all(r.success for r in (*laps.values(), cold))
    if row["ok"]:
        row["again_vs_first"] = laps["again"].lap_time / laps["first"].lap_time - 1
        row["step_vs_check"] = laps["step"].lap_time / cold.lap_time - 1
        row["ok"] = abs(row["again_vs_first"]) <= SAME_LAP \
            and abs(row["step_vs_check"]) <= SAME_LAP
    return row


def main(argv: list[str] | None = None) -> int:
    """Run the table; print it (and write JSON with ``--json``)."""
    import hybridlap
    from hybridlap import provenance

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--circuits", nargs="+", default=None, metavar="NAME")
    p.add_argument("--cars", nargs="+", default=list(rel.CARS))
    p.add_argument("--step", type=float, default=0.02,
                   help="relative change of the final drive in the step (default 0.02)")
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                   help="a SolverOptions field of the main run (VALUE as JSON)")
    p.add_argument("--base-option", action="append", default=None, metavar="KEY=VALUE",
                   help="the base run's options (default fast_resolve=false)")
    p.add_argument("--json", default=None, metavar="FILE")
    args = p.parse_args(argv)
    base = rel.parse_options(args.base_option or ["fast_resolve=false"], "--base-option", p)
    main_opts = rel.parse_options(args.option, "--option", p)
    circuits = args.circuits or hybridlap.bundled_tracks()
    load0 = os.getloadavg()
    head = {"date": datetime.datetime.now(datetime.UTC).isoformat(timespec="minutes"),
            "commit": (provenance.git_commit() or {}).get("commit", "unknown")[:9],
            "load_average_start": load0, "cores": os.cpu_count(), "step": args.step,
            "base_options": base, "main_options": main_opts}
    print(f"{head['date']} commit {head['commit']} load average {load0[0]:.2f} "
          f"{load0[1]:.2f} {load0[2]:.2f} on {os.cpu_count()} cores")
    rows = []
    for car in args.cars:
        for circuit in circuits:
            for label, o in (("base", base), ("main", main_opts)):
                rows.append(run_case(circuit, car, args.step, o, label))
    head["load_average_end"] = os.getloadavg()
    print(f"\n{'circuit':<19} {'car':<14} {'again it':>9} {'again cpu':>10} "
          f"{'step it':>8} {'step cpu':>9} {'ratio':>6} {'again':>9} {'step':>9}")
    ok = True
    totals = {"base": 0.0, "main": 0.0}
    for b, m in zip(rows[::2], rows[1::2], strict=True):
        ok = ok and b["ok"] and m["ok"]
        cb = b["again_cpu_s"] + b["step_cpu_s"]
        cm = m["again_cpu_s"] + m["step_cpu_s"]
        totals["base"] += cb
        totals["main"] += cm

        def rel_(r: dict[str, Any], k: str) -> str:
            return f"{r[k]:+.1e}" if r.get(k) is not None else "failed"
        print(f"{m['circuit']:<19} {m['car']:<14} "
              f"{b['again_iterations']!s:>4}/{m['again_iterations']!s:<4} "
              f"{b['again_cpu_s']:4.2f}/{m['again_cpu_s']:<4.2f} "
              f"{b['step_iterations']!s:>3}/{m['step_iterations']!s:<4} "
              f"{b['step_cpu_s']:4.2f}/{m['step_cpu_s']:<4.2f} {cb / cm:5.2f}x "
              f"{rel_(m, 'again_vs_first'):>9} {rel_(m, 'step_vs_check'):>9}")
    ratio = totals["base"] / totals["main"]
    print(f"\nre-solves' CPU (again + step), base -> main: {totals['base']:.1f} s -> "
          f"{totals['main']:.1f} s ({ratio:.2f}x); laps against the cold check: "
          f"{'all within' if ok else 'NOT all within'} {SAME_LAP:g}")
    head["cpu_ratio_base_over_main"] = ratio
    if args.json:
        Path(args.json).write_text(json.dumps({**head, "rows": rows}, indent=1) + "\n",
                                   encoding="utf-8")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
