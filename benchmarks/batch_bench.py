"""Batch runner throughput: QSS per-task overhead and OCP scaling from 1 to 2 workers.

    python benchmarks/batch_bench.py                 # 1,000 QSS laps + the 20-solve OCP job
    python benchmarks/batch_bench.py --quick         # 200 QSS laps + 20 OCP solves on skidpad
    python benchmarks/batch_bench.py --json out.json

Measures, in one run:

- ``bare``: ``qss.solve`` called in this process on the same resolved vehicles and track
  as the job's tasks (a sample), i.e. the work itself;
- QSS job throughput (tasks/s) with 1 and 2 workers, end to end (``studies.batch.main``:
  validation, pool start, journal commits);
- the per-task overhead of the batch runner: the slope of wall time against task count
  (a 1-worker run of N tasks and one of N/10 tasks, so pool start-up cancels) minus the
  bare solve time. Goal: < 5 ms;
- OCP job throughput with 1 and 2 workers and the ratio (goal >= 1.7x on 2 free cores).

The machine's load average is printed: on a shared machine, other processes take cores
from the 2-worker runs.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

QSS_JOB = """
name = "bench_qss_{n}"
solver = "qss"
circuits = ["{circuit}"]
vehicles = ["paper"]
chunk = 50
[grid]
driveline.final_drive = {{start = 1, stop = 30, num = {nfd}}}
driveline.motor_ratio = {{start = 1, stop = 15, num = {nmr}}}
"""

OCP_QUICK = """
name = "bench_ocp_quick"
solver = "ocp"
circuits = ["skidpad"]
vehicles = ["paper"]
[grid]
driveline.final_drive = [2.5, 3.0, 3.5, 4.0]
driveline.motor_ratio = [1.0, 1.5, 2.0, 2.5, 3.0]
[ocp]
ds = 1.0
"""


def run_job(job: Path, workers: int, tmp: Path, tag: str) -> tuple[float, int, dict]:
    """Run a job end to end; return (wall time s, tasks, journal means in s)."""
    from hybridlap.engine import runner as batch
    from hybridlap.engine.journal import Journal, journal_path

    out = tmp / f"out_{tag}_{workers}"
    shutil.rmtree(out, ignore_errors=True)
    c0 = _cpu()
    t0 = time.perf_counter()
    rc = batch.main([str(job), "--out", str(out), "--workers", str(workers), "--no-progress"])
    dt = time.perf_counter() - t0
    cpu_all = _cpu() - c0  # this process + its (reaped) worker processes
    if rc != 0:
        raise SystemExit(f"batch run failed with status {rc}")
    jr = Journal(journal_path(out), readonly=True)
    n = jr.count()
    solve, wall, cpu, ok, busy = jr.conn.execute(
        "SELECT avg(solve_time), avg(wall_time), avg(cpu_time), sum(status = 'ok'), "
        "sum(wall_time) FROM tasks").fetchone()
    jr.close()
    # concurrency: worker-busy time over elapsed time (2 when both workers always work)
    return dt, n, {"solve": solve, "wall": wall, "cpu": cpu, "ok": ok,
                   "concurrency": busy / dt, "cpu_all": cpu_all}


def _cpu() -> float:
    """CPU time (s) of this process and of its terminated children."""
    me = resource.getrusage(resource.RUSAGE_SELF)
    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + ch.ru_utime + ch.ru_stime


def bare_qss(job: Path, sample: int) -> tuple[float, float]:
    """Mean qss.solve wall and CPU time (s) over a sample of the job's tasks, here."""
    from hybridlap.engine.job import load_job

    from hybridlap import qss

    tasks = load_job(job).tasks
    step = max(1, len(tasks) // sample)
    picked = tasks[::step][:sample]
    track = picked[0].circuit.track
    qss.solve(picked[0].vehicle, track, start=picked[0].options["start"])  # JIT/cache load
    times, cpus = [], []
    for t in picked:
        t0, c0 = time.perf_counter(), time.process_time()
        qss.solve(t.vehicle, track, start=t.options["start"])
        times.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return statistics.fmean(times), statistics.fmean(cpus)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="200 QSS laps, OCP on the skidpad")
    p.add_argument("--circuit", default="paper_800m", help="QSS circuit (bundled name)")
    p.add_argument("--ocp-job", default=str(ROOT / "engine" / "jobs" / "ocp_20.toml"),
                   help="the OCP job (default engine/jobs/ocp_20.toml)")
    p.add_argument("--skip-ocp", action="store_true")
    p.add_argument("--skip-qss", action="store_true")
    p.add_argument("--json", default=None, help="write the figures to this file")
    a = p.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="batch_bench_"))
    res: dict[str, object] = {"cpus": os.cpu_count(), "load_before": os.getloadavg()}
    try:
        nfd, nmr = (20, 10) if a.quick else (50, 20)
        big = tmp / "qss_big.toml"
        big.write_text(QSS_JOB.format(n=nfd * nmr, circuit=a.circuit, nfd=nfd, nmr=nmr))
        small = tmp / "qss_small.toml"
        small.write_text(QSS_JOB.format(n=nfd * nmr // 10, circuit=a.circuit, nfd=nfd // 5,
                                        nmr=nmr // 2))
        if a.skip_qss:
            return _ocp_part(a, tmp, res)
        bare, bare_cpu = bare_qss(big, 100)
        res["qss_bare_solve_ms"] = bare * 1e3
        res["qss_bare_solve_cpu_ms"] = bare_cpu * 1e3
        print(f"bare qss.solve on {a.circuit}: {bare * 1e3:.2f} ms/lap wall, "
              f"{bare_cpu * 1e3:.2f} ms CPU (mean of 100)")
        t_small, n_small, m_small = run_job(small, 1, tmp, "qss_small")
        qss_runs = {}
        for w in (1, 2):
            dt, n, means = run_job(big, w, tmp, "qss")
            qss_runs[w] = (dt, n, means)
            print(f"QSS job, {n} tasks, {w} worker(s): {dt:.2f} s, {n / dt:.1f} tasks/s "
                  f"(end to end, incl. pool start); per lap in the worker: wall "
                  f"{means['wall'] * 1e3:.2f} ms, CPU {means['cpu'] * 1e3:.2f} ms")
            res[f"qss_{w}w_s"] = dt
            res[f"qss_{w}w_tasks_per_s"] = n / dt
        t_big, n_big, means = qss_runs[1]
        slope = (t_big - t_small) / (n_big - n_small)
        res["qss_tasks"] = n_big
        res["qss_per_task_1w_ms"] = slope * 1e3
        res["qss_overhead_ms"] = (slope - bare) * 1e3
        res["qss_worker_task_ms"] = means["wall"] * 1e3
        res["qss_overhead_vs_worker_ms"] = (slope - means["wall"]) * 1e3
        print(f"QSS per-task cost, 1 worker (slope {n_small}->{n_big} tasks): "
              f"{slope * 1e3:.2f} ms; bare solve here {bare * 1e3:.2f} ms -> overhead "
              f"{(slope - bare) * 1e3:.2f} ms/task (goal < 5 ms)")
        print(f"  the same laps inside the worker took {means['wall'] * 1e3:.2f} ms each "
              f"(solver {means['solve'] * 1e3:.2f} ms): runner cost outside the lap "
              f"{(slope - means['wall']) * 1e3:.2f} ms/task")
        cslope = (means["cpu_all"] - m_small["cpu_all"]) / (n_big - n_small)
        res["qss_cpu_per_task_ms"] = cslope * 1e3
        res["qss_cpu_overhead_ms"] = (cslope - bare_cpu) * 1e3
        print(f"  CPU time (parent + workers, slope): {cslope * 1e3:.2f} ms/task; bare solve "
              f"{bare_cpu * 1e3:.2f} ms CPU -> overhead {(cslope - bare_cpu) * 1e3:.2f} ms/task "
              "(independent of other load on the machine)")
        return _ocp_part(a, tmp, res)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _ocp_part(a: argparse.Namespace, tmp: Path, res: dict) -> int:
    """The OCP job with 1 and 2 workers, then the load average and the JSON file."""
    if not a.skip_ocp:
        job = Path(a.ocp_job)
        if a.quick:
            job = tmp / "ocp_quick.toml"
            job.write_text(OCP_QUICK)
        ocp_runs = {}
        for w in (1, 2):
            dt, n, means = run_job(job, w, tmp, "ocp")
            ocp_runs[w] = dt
            print(f"OCP job {job.name}, {n} tasks ({means['ok']} ok), {w} worker(s): "
                  f"{dt:.1f} s, {n / dt:.3f} tasks/s; per task: wall {means['wall']:.2f} s, "
                  f"CPU {means['cpu']:.2f} s; workers busy {means['concurrency']:.2f} "
                  "of the elapsed time")
            res.update({f"ocp_{w}w_task_cpu_s": means["cpu"],
                        f"ocp_{w}w_task_wall_s": means["wall"],
                        f"ocp_{w}w_concurrency": means["concurrency"], f"ocp_{w}w_s": dt,
                        f"ocp_{w}w_tasks_per_s": n / dt, "ocp_tasks": n})
        res["ocp_speedup_2v1"] = ocp_runs[1] / ocp_runs[2]
        print(f"OCP speed-up 2 vs 1 workers: {ocp_runs[1] / ocp_runs[2]:.2f}x "
              "(goal >= 1.7x; needs 2 otherwise idle cores: if the per-task wall time "
              "grows while its CPU time does not, other processes took the cores)")
    res["load_after"] = os.getloadavg()
    print(f"load average before/after: {res['load_before']} / {res['load_after']} "
          f"on {os.cpu_count()} CPUs")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
