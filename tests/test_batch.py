"""Batch jobs (studies.batch): job validation, task keys, journal, resume, failures, Dask."""

from __future__ import annotations

import json
import math
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hybridlap.engine import runner as batch
from hybridlap.engine import worker as worker
from hybridlap.engine.job import load_job, track_digest
from hybridlap.engine.journal import Journal, journal_path

import hybridlap
from hybridlap import InputError

ROOT = Path(__file__).resolve().parent.parent
JOBS = ROOT / "engine" / "jobs"

# a small QSS job: 8 final drives x 3 motor reductions on the skidpad (24 laps)
SMALL = """
name = "small"
solver = "qss"
circuits = ["skidpad"]
vehicles = ["paper"]
chunk = {chunk}
[grid]
driveline.final_drive = {{start = 1.5, stop = 12, num = 8}}
driveline.motor_ratio = [1.0, 2.0, 5.0]
"""


def vehicle_table(text: str, overrides: str) -> str:
    """The job with its vehicle as a [[vehicles]] table (at the end) with overrides."""
    return (text.replace('vehicles = ["paper"]\n', "")
            + f'[[vehicles]]\nname = "paper"\noverrides = {overrides}\n')


def write(tmp: Path, text: str, name: str = "job.toml") -> Path:
    p = tmp / name
    p.write_text(text, encoding="utf-8")
    return p


def run(argv: list[str]) -> int:
    return batch.main([*argv, "--no-progress"])


def table(out: Path):
    jr = Journal(journal_path(out), readonly=True)
    try:
        return jr.frame()
    finally:
        jr.close()


def rows(out: Path) -> int:
    """Committed rows, read while another process may be writing (WAL)."""
    p = journal_path(out)
    if not p.exists():
        return 0
    try:
        c = sqlite3.connect(f"file:{p}?mode=ro", uri=True, timeout=5)
        try:
            return int(c.execute("SELECT count(*) FROM tasks").fetchone()[0])
        finally:
            c.close()
    except sqlite3.Error:
        return 0


def children(pid: int) -> list[int]:
    try:
        txt = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(x) for x in txt.split()]


HAVE_CHILDREN = Path(f"/proc/{os.getpid()}/task/{os.getpid()}/children").exists()


def alive(pid: int) -> bool:
    try:
        st = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return st.rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has exited


def wait_gone(pids: list[int], timeout: float = 15.0) -> list[int]:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        left = [p for p in pids if alive(p)]
        if not left:
            return []
        time.sleep(0.1)
    return [p for p in pids if alive(p)]


def subprocess_env(delay: float) -> dict[str, str]:
    env = dict(os.environ)
    env[worker.DELAY_VAR] = str(delay)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    return env


# ------------------------------------------------------------------------ job files
BAD_JOBS = [
    ("frobnicate = 1\n" + SMALL.format(chunk=5), "frobnicate"),
    (SMALL.format(chunk=5).replace("driveline.final_drive", "driveline.final_driv"),
     "driveline.final_driv"),
    (SMALL.format(chunk=5).replace("num = 8", "num = 0"), "driveline.final_drive"),
    (SMALL.format(chunk=5).replace("num = 8", "num = 8, step = 1"), "driveline.final_drive"),
    (SMALL.format(chunk=5).replace("[1.0, 2.0, 5.0]", "[1.0, -2.0]"), "driveline.motor_ratio"),
    (SMALL.format(chunk=5).replace('solver = "qss"', 'solver = "qsss"'), "solver"),
    (SMALL.format(chunk=5).replace('"skidpad"', '"no_such_circuit"'), "circuits[1]"),
    (SMALL.format(chunk=5).replace('"paper"', '"no_such_car"'), "no_such_car"),
    (SMALL.format(chunk=5).replace("chunk = 5", "chunk = 0"), "chunk"),
    (SMALL.format(chunk=5) + '[qss]\nstart = "rolling"\n', "start"),
    (SMALL.format(chunk=5) + "[qss]\nsmoothing = 2\n", "smoothing"),
    (SMALL.format(chunk=5) + "[ocp]\nn = 100\n", "[ocp]"),
    (vehicle_table(SMALL.format(chunk=5), '{ "tyre.radius" = -1 }'), "tyre.radius"),
    (SMALL.format(chunk=5).replace('circuits = ["skidpad"]',
                                   'circuits = ["acceleration_75m"]')
     + '[qss]\nstart = "flying"\n', "start"),
]


@pytest.mark.parametrize("text,key", BAD_JOBS)
def test_bad_job_file_names_file_and_key(tmp_path, text, key, capsys):
    job = write(tmp_path, text)
    with pytest.raises(InputError) as ei:
        load_job(job)
    msg = str(ei.value)
    assert str(job) in msg and key in msg
    # the command prints one line naming the file and key, and exits 2
    assert run([str(job), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and str(job) in err and key in err
    assert not journal_path(tmp_path / "o").exists()


def test_bad_value_line_is_named(tmp_path):
    job = write(tmp_path, SMALL.format(chunk=5).replace("num = 8", "num = 0"))
    with pytest.raises(InputError) as ei:
        load_job(job)
    line = next(i for i, s in enumerate(job.read_text().splitlines(), 1)
                if s.startswith("driveline.final_drive"))
    assert f"line {line}" in str(ei.value)


def test_task_keys_are_stable_and_depend_on_every_input(tmp_path, monkeypatch):
    a = load_job(write(tmp_path, SMALL.format(chunk=5)))
    b = load_job(write(tmp_path, SMALL.format(chunk=7), "other_name.toml"))
    assert len(a.tasks) == 24
    keys = [t.key for t in a.tasks]
    assert len(set(keys)) == len(keys)
    assert keys == [t.key for t in b.tasks]  # chunk and file name are not inputs
    assert all(len(k) == 64 and int(k, 16) >= 0 for k in keys)
    # the inputs stored with the task are the resolved vehicle, circuit and options
    inp = json.loads(a.tasks[0].inputs_json)
    assert inp["vehicle"]["driveline"]["final_drive"] == a.tasks[0].params[
        "driveline.final_drive"]
    assert inp["circuit"]["digest"] == track_digest(hybridlap.load_track("skidpad"))
    assert inp["options"] == {"start": "flying", "ds": None, "v0": None}
    # a different option, vehicle value, circuit or version gives a different key
    c = load_job(write(tmp_path, SMALL.format(chunk=5) + "[qss]\nds = 0.25\n", "c.toml"))
    assert not set(keys) & {t.key for t in c.tasks}
    d = load_job(write(tmp_path, vehicle_table(SMALL.format(chunk=5),
                                               '{ "aero.cd_a" = 0.9 }'), "d.toml"))
    assert not set(keys) & {t.key for t in d.tasks}
    e = load_job(write(tmp_path, SMALL.format(chunk=5).replace('"skidpad"', '"paper_800m"'),
                       "e.toml"))
    assert not set(keys) & {t.key for t in e.tasks}
    monkeypatch.setattr(hybridlap, "__version__", "99.0")
    f = load_job(write(tmp_path, SMALL.format(chunk=5), "f.toml"))
    assert not set(keys) & {t.key for t in f.tasks}


def test_track_digest_hashes_content(circle_track):
    t1 = circle_track(radius=20.0)
    assert track_digest(t1) == track_digest(circle_track(radius=20.0))
    assert track_digest(t1) != track_digest(t1.with_width(2.0))
    assert track_digest(t1) != track_digest(circle_track(radius=20.5))


def test_example_jobs_are_valid():
    gear = load_job(JOBS / "paper_gear_grid.toml", resolve=False)
    assert gear.grid["driveline.final_drive"] == [float(x) for x in range(1, 31)]
    assert gear.grid["driveline.motor_ratio"] == [float(x) for x in range(2, 16)]
    # "bundled:closed" selects every bundled closed circuit, and only those
    labels = {c.label for c in gear.circuits}
    assert all(c.track.closed for c in gear.circuits) and "paper_800m" in labels
    others = set(hybridlap.bundled_tracks()) - labels
    assert others and not any(hybridlap.load_track(n).closed for n in others)
    o = load_job(JOBS / "ocp_20.toml")
    assert len(o.tasks) == 20 and {t.solver for t in o.tasks} == {"ocp"}


# ------------------------------------------------------------------------ running
@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    """The SMALL job (chunks of 2) run to completion with 2 workers: (job file, out dir)."""
    tmp = tmp_path_factory.mktemp("small_run")
    job = write(tmp, SMALL.format(chunk=2))
    out = tmp / "out"
    assert run([str(job), "--out", str(out), "--workers", "2", "--export", "csv"]) == 0
    return job, out


def test_run_records_every_task_and_rerun_skips(small_run, capsys):
    job, out = small_run
    df = table(out)
    tasks = load_job(job).tasks
    assert sorted(df["key"]) == sorted(t.key for t in tasks)
    assert (df["status"] == "ok").all() and (df["attempts"] == 1).all()
    # every lap equals a direct qss.solve of the same resolved inputs
    from hybridlap import qss

    track = hybridlap.load_track("skidpad")
    for t in tasks[::7]:
        r = df.set_index("key").loc[t.key]
        ref = qss.solve(t.vehicle, track, start="flying")
        assert r["lap_time"] == ref.lap_time
        assert r["top_speed"] == pytest.approx(ref.top_speed)
        assert r["final_drive"] == t.params["driveline.final_drive"]
    csv = __import__("pandas").read_csv(out / "results.csv")
    assert sorted(csv["key"]) == sorted(df["key"])
    # the export's headers carry their units; the values are the journal's
    assert {"lap_time_s", "top_speed_mps", "min_speed_mps", "wall_time_s"} <= set(csv)
    assert "lap_time" not in csv and "top_speed" not in csv
    exp = csv.set_index("key").loc[df["key"]]
    np.testing.assert_array_equal(exp["lap_time_s"].to_numpy(), df["lap_time"].to_numpy())
    # a re-run without --resume refuses; with --resume runs nothing and duplicates nothing
    capsys.readouterr()
    assert run([str(job), "--out", str(out)]) == 2
    assert "--resume" in capsys.readouterr().err
    assert run([str(job), "--out", str(out), "--resume"]) == 0
    assert "24 already in the journal, 0 run" in capsys.readouterr().out
    assert len(table(out)) == len(tasks)
    # status: totals per status and the best lap per circuit
    assert batch.main(["status", str(out)]) == 0
    text = capsys.readouterr().out
    assert "tasks: 24  ok 24" in text
    best = df[df["lap_time"] == df["lap_time"].min()].sort_values(
        ["final_drive", "motor_ratio"]).iloc[0]  # ties: the lowest gearing
    line = next(s for s in text.splitlines() if s.strip().startswith("skidpad"))
    assert line.split()[2:5] == [f"{best['lap_time']:.3f}", f"{best['final_drive']:.3f}",
                                 f"{best['motor_ratio']:.3f}"]
    assert batch.main(["status", str(out), "--json"]) == 0
    js = json.loads(capsys.readouterr().out)
    assert js["by_status"] == {"ok": 24}
    assert js["best"][0]["lap_time"] == best["lap_time"]


def test_parquet_export_round_trips(small_run, tmp_path):
    pytest.importorskip("pyarrow")
    import pandas as pd

    _, out = small_run
    jr = Journal(journal_path(out), readonly=True)
    try:
        path = batch.export_table(jr, None, tmp_path, "parquet")
        df = jr.frame()
    finally:
        jr.close()
    back = pd.read_parquet(path)
    assert len(back.columns) == len(df.columns) and "lap_time_s" in back
    assert list(back["key"]) == list(df["key"])
    assert list(back["lap_time_s"]) == list(df["lap_time"])


def test_failed_task_is_recorded_with_its_message(tmp_path):
    # final drive 0.05 with motor reduction 0.05: the car cannot overcome rolling
    # resistance, so qss returns success=False
    text = SMALL.format(chunk=5).replace("{start = 1.5, stop = 12, num = 8}",
                                         "[0.05, 3.0]").replace("[1.0, 2.0, 5.0]", "[0.05]")
    job = write(tmp_path, text)
    out = tmp_path / "out"
    assert run([str(job), "--out", str(out), "--workers", "1", "--export", "csv"]) == 0
    df = __import__("pandas").read_csv(out / "results.csv")
    assert len(df) == 2
    bad = df[df["driveline.final_drive"] == 0.05].iloc[0]
    good = df[df["driveline.final_drive"] == 3.0].iloc[0]
    assert bad["status"] == "failed" and not bad["success"]
    assert bad["solver_status"] == "cannot_move"
    assert "rolling resistance" in bad["message"]
    assert math.isnan(bad["lap_time_s"])
    assert good["status"] == "ok" and good["lap_time_s"] > 0
    # failed tasks count as finished; --retry-failed runs them again (same key, one row)
    assert run([str(job), "--out", str(out), "--resume", "--retry-failed"]) == 0
    df2 = table(out)
    assert len(df2) == 2
    assert int(df2.loc[df2["status"] == "failed", "attempts"].iloc[0]) == 2
    assert int(df2.loc[df2["status"] == "ok", "attempts"].iloc[0]) == 1


def test_task_that_raises_is_a_failed_row(straight_track, paper):
    # a flying lap on an open track raises InputError inside the solver
    chunk = {"solver": "qss", "options": {"start": "flying", "ds": None, "v0": None},
             "track": straight_track(), "digest": "x", "items": [("k1", paper)]}
    (row,) = worker.run_chunk(chunk)
    assert row["key"] == "k1" and row["status"] == "failed"
    assert row["solver_status"] == "exception"
    assert "InputError" in row["message"] and "closed track" in row["message"]
    assert "Traceback" in row["error"]


# a backend whose worker dies (os._exit) when it reaches one chosen task
CRASH_KEY_ENV = "HYBRIDLAP_TEST_CRASH_KEY"


def crashing_run_chunk(payload):
    from hybridlap.engine import worker as w

    w.setup_worker()
    crash = payload.pop("crash_key")
    for key, _veh in payload["items"]:
        if key == crash:
            w._STATE["notify"].put((os.getpid(), key))
            os._exit(3)
    return w.run_chunk(payload)


class CrashingBackend(batch.PoolBackend):
    crash_key = ""

    def submit(self, payload):
        return self.pool.submit(crashing_run_chunk, dict(payload, crash_key=self.crash_key))


def test_worker_crash_is_retried_once_then_recorded(tmp_path):
    job = load_job(write(tmp_path, SMALL.format(chunk=4)))
    victim = job.tasks[9]
    CrashingBackend.crash_key = victim.key
    jr = Journal(journal_path(tmp_path / "out"))
    try:
        runner = batch.Runner(job, jr, CrashingBackend, workers=2, progress=False)
        st = runner.run(job.tasks)
        df = jr.frame()
    finally:
        jr.close()
    assert st.crashed == 1 and st.ok == len(job.tasks) - 1 and not st.interrupted
    assert sorted(df["key"]) == sorted(t.key for t in job.tasks)  # nothing lost or doubled
    row = df.set_index("key").loc[victim.key]
    assert row["status"] == "crashed" and row["attempts"] == 2
    assert "crashed its worker twice" in row["message"]
    assert (df.loc[df["key"] != victim.key, "status"] == "ok").all()


class RaisingThreadBackend:
    """In-thread executor whose chunk fails outside the solver for one task (like Dask's
    KilledWorker or an unpicklable result)."""

    capacity = 2
    victim = ""
    calls: list[int] = []

    def __init__(self, workers):
        from concurrent.futures import ThreadPoolExecutor

        self.ex = ThreadPoolExecutor(2)

    def describe(self):
        return "threads"

    def _run(self, payload):
        keys = [k for k, _ in payload["items"]]
        if self.victim in keys:
            RaisingThreadBackend.calls.append(len(keys))
            raise RuntimeError("worker lost")
        return worker.run_chunk(payload)

    def submit(self, payload):
        return self.ex.submit(self._run, payload)

    def drain(self):
        return []

    def restart(self):
        pass

    def kill(self):
        self.close()

    def close(self):
        self.ex.shutdown(wait=True)


def test_chunk_failing_outside_the_solver_is_split_retried_then_crashed(tmp_path):
    job = load_job(write(tmp_path, SMALL.format(chunk=6)))
    victim = job.tasks[7]
    RaisingThreadBackend.victim, RaisingThreadBackend.calls = victim.key, []
    jr = Journal(journal_path(tmp_path / "out"))
    try:
        st = batch.Runner(job, jr, RaisingThreadBackend, workers=2, progress=False).run(
            job.tasks)
        df = jr.frame().set_index("key")
    finally:
        jr.close()
    # its chunk, then alone, then its one retry
    calls = RaisingThreadBackend.calls
    assert len(calls) == 3 and calls[0] == batch.chunk_size(24, 2, 6) > 1
    assert calls[1:] == [1, 1]
    assert st.crashed == 1 and st.ok == len(job.tasks) - 1
    assert df.loc[victim.key, "status"] == "crashed" and df.loc[victim.key, "attempts"] == 2
    assert "RuntimeError: worker lost" in df.loc[victim.key, "message"]


def test_resume_after_kill9_equals_uninterrupted_run(small_run, tmp_path, capsys):
    # the 24 laps in chunks of 2, each slowed by 0.15 s (test hook): killed mid-way
    job, ref_out = small_run
    out = tmp_path / "killed"
    ref = table(ref_out)
    assert len(ref) == 24
    cmd = [sys.executable, "-m", "hybridlap.cli", "batch", str(job), "--out", str(out),
           "--workers", "2", "--no-progress"]
    proc = subprocess.Popen(cmd, env=subprocess_env(0.15), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, cwd=tmp_path)
    kids: list[int] = []
    try:
        deadline = time.monotonic() + 120
        while rows(out) < 4 and proc.poll() is None and time.monotonic() < deadline:
            kids = children(proc.pid) or kids
            time.sleep(0.02)
        kids = children(proc.pid) or kids
        n_at_kill = rows(out)
        assert proc.poll() is None, proc.stderr.read().decode()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stderr.close()
    assert 4 <= n_at_kill < 24
    # the workers do not outlive the killed parent
    if HAVE_CHILDREN:  # /proc lists the workers
        assert kids and wait_gone(kids) == []
    partial = table(out)
    assert 4 <= len(partial) < 24
    assert partial["key"].is_unique
    # the killed run is not reported as still running
    capsys.readouterr()
    assert batch.main(["status", str(out)]) == 0
    assert "last: killed" in capsys.readouterr().out
    assert batch.main(["status", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["runs"][-1]["state"] == "killed"
    # resume to completion: the same table as the uninterrupted run, no duplicates
    assert run([str(job), "--out", str(out), "--workers", "2", "--resume"]) == 0
    final = table(out)
    assert final["key"].is_unique and len(final) == 24
    assert list(final["key"]) == list(ref["key"])
    assert list(final["lap_time"]) == list(ref["lap_time"])
    assert list(final["status"]) == list(ref["status"])
    # rows committed before the kill were kept as they were, not re-run
    kept = final.set_index("key").loc[partial["key"]]
    assert list(kept["finished_at"]) == list(partial["finished_at"])
    jr = Journal(journal_path(out), readonly=True)
    runs = jr.summary()["runs"]
    jr.close()
    assert [r["state"] for r in runs] == ["killed", "complete"]  # marked by the resume
    # each run keeps its own record: the killed run's arguments are not lost to the resume
    recs = {p.name: json.loads(p.read_text()) for p in (out / "runs").glob("run-*.json")}
    assert sorted(recs) == [f"run-{r['id']}.json" for r in runs]
    first, second = (recs[f"run-{r['id']}.json"] for r in runs)
    assert first["arguments"]["resume"] is False and second["arguments"]["resume"] is True
    last = json.loads((out / "run.json").read_text())
    assert second["arguments"] == last["arguments"] and second["git"] == last["git"]
    assert second["extra"]["run_id"] == runs[1]["id"]


def test_ctrl_c_stops_cleanly_and_keeps_results(small_run, tmp_path):
    job, ref_out = small_run
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "hybridlap.cli", "batch", str(job), "--out", str(out),
           "--workers", "2", "--no-progress"]
    # a session of its own: Ctrl-C in a terminal signals the whole process group
    proc = subprocess.Popen(cmd, env=subprocess_env(0.15), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, cwd=tmp_path, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while rows(out) < 2 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        kids = children(proc.pid)
        assert proc.poll() is None
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err.decode()
    assert "stopping" in err.decode() and "--resume" in err.decode()
    if HAVE_CHILDREN:
        assert kids and wait_gone(kids) == []
    df = table(out)
    assert 2 <= len(df) < 24 and df["key"].is_unique
    assert (df["status"] == "ok").all()  # the running tasks finished; none was lost
    ref = table(ref_out).set_index("key")
    assert list(ref.loc[df["key"], "lap_time"]) == list(df["lap_time"])
    jr = Journal(journal_path(out), readonly=True)
    assert jr.summary()["runs"][-1]["state"] == "interrupted"
    jr.close()


def test_dask_local_gives_the_same_table_as_the_process_pool(small_run, tmp_path):
    pytest.importorskip("distributed")
    job, pool_out = small_run
    assert run([str(job), "--out", str(tmp_path / "dask"), "--workers", "2",
                "--dask", "local"]) == 0
    a, b = table(pool_out), table(tmp_path / "dask")
    assert len(a) == 24
    cols = ["key", "status", "lap_time", "final_drive", "motor_ratio", "top_speed",
            "min_speed", "solver_status", "message"]
    assert a[cols].equals(b[cols])
    assert not b["worker"].isin(a["worker"]).any()  # really run elsewhere
    jr = Journal(journal_path(tmp_path / "dask"), readonly=True)
    assert jr.summary()["runs"][0]["executor"] == "dask"
    jr.close()


def test_small_ocp_batch_builds_one_problem_per_worker(tmp_path):
    pytest.importorskip("casadi")
    text = """
name = "ocp_small"
solver = ["qss", "ocp"]
circuits = ["skidpad"]
vehicles = ["paper"]
[grid]
driveline.final_drive = [3.0, 4.0]
[ocp]
ds = 2.0
"""
    job = write(tmp_path, text)
    out = tmp_path / "out"
    assert run([str(job), "--out", str(out), "--workers", "1"]) == 0
    df = table(out)
    assert len(df) == 4 and (df["status"] == "ok").all()
    o = df[df["solver"] == "ocp"].sort_values("final_drive")
    q = df[df["solver"] == "qss"].sort_values("final_drive")
    assert list(o["final_drive"]) == [3.0, 4.0]  # fixed ratios stay fixed
    assert (o["iterations"] > 0).all()
    # one problem built in the worker and re-solved for the second gearing
    built = [json.loads(s)["batch_ocp_problems"] for s in o["outputs"]]
    assert built == [1, 1]
    # the OCP with the track's width is not slower than QSS on the centreline
    assert (o["lap_time"].to_numpy() <= q["lap_time"].to_numpy() * (1 + 1e-3)).all()
    # and equals a direct ocp.solve of the same inputs (the same built structure)
    from hybridlap import ocp

    t = next(t for t in load_job(job).tasks if t.solver == "ocp"
             and t.params["driveline.final_drive"] == 4.0)
    ref = ocp.solve(t.vehicle, hybridlap.load_track("skidpad", ds=2.0), ds=None)
    assert o["lap_time"].iloc[1] == pytest.approx(ref.lap_time, rel=1e-8)


def test_a_job_spacing_loads_the_track_as_the_cli_does(tmp_path):
    """[qss] ds and [ocp] ds give the mesh of ``hybridlap qss --ds`` (each corner whole)."""
    from hybridlap.engine import worker

    from hybridlap import qss

    text = """
name = "mesh"
solver = ["qss", "ocp"]
circuits = ["paper_800m"]
vehicles = ["paper"]
[grid]
driveline.final_drive = [1.8]
[qss]
ds = 2.0
[ocp]
ds = 2.0
width = false
"""
    job = load_job(write(tmp_path, text))
    cli = hybridlap.load_track("paper_800m", ds=2.0)
    resampled = hybridlap.load_track("paper_800m").resample(2.0)
    for t in job.tasks:
        tr = t.circuit.track
        assert tr.n == cli.n and np.array_equal(tr.s, cli.s)
        assert np.array_equal(tr.kappa, cli.kappa)
        assert t.circuit.describe()["mesh_ds_m"] == 2.0
    # the resampled track is another mesh (corners cut short): the check can fail
    assert resampled.n != cli.n or not np.allclose(resampled.kappa, cli.kappa)
    qt = next(t for t in job.tasks if t.solver == "qss")
    (row,) = worker.run_chunk({"solver": "qss", "options": qt.options,
                               "track": qt.circuit.track, "digest": qt.circuit.digest,
                               "mesh_ds": qt.circuit.mesh_ds,
                               "items": [(qt.key, qt.vehicle)]})
    ref = qss.solve(qt.vehicle, cli)
    assert row["lap_time"] == pytest.approx(ref.lap_time, rel=1e-12)
    # a job without a spacing keeps the track as loaded (n = ... resamples in ocp.solve)
    plain = load_job(write(tmp_path, text.replace("ds = 2.0\n", ""), "plain.toml"))
    q = next(t for t in plain.tasks if t.solver == "qss")
    assert q.circuit.mesh_ds is None and q.circuit.track.n == hybridlap.load_track(
        "paper_800m").n
