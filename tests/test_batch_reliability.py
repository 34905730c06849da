"""Batch reliability (issue 17 items 1 and 6, issue 16 item 4, issue 18 item 5).

An exclusive lock on the output folder, labels never merged, outputs only under --out or
the current folder, damaged journals, read-only and full disks, limits at --check,
guarded input files, the code hash in the task key, progress lines in logs.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import socket
import sqlite3
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from hybridlap.engine import job as job_mod
from hybridlap.engine import runner as batch
from hybridlap.engine import worker
from hybridlap.engine.job import MAX_OCP_POINTS, MAX_TASKS, MAX_TRACK_POINTS, load_job
from hybridlap.engine.journal import Journal, journal_path
from hybridlap.engine.lock import LOCK_NAME, FolderLocked, OutputLock

from hybridlap import InputError

ROOT = Path(__file__).resolve().parent.parent

# 2 final drives x 2 motor reductions on the skidpad: 4 QSS laps
TINY = """
name = "tiny"
solver = "qss"
circuits = ["skidpad"]
vehicles = ["paper"]
chunk = 1
[grid]
driveline.final_drive = [3.0, 6.0]
driveline.motor_ratio = [1.0, 2.0]
"""


def write(tmp: Path, text: str, name: str = "job.toml") -> Path:
    p = tmp / name
    p.write_text(text, encoding="utf-8")
    return p


class ThreadBackend:
    """Runs chunks in this process's threads (fast; the runner's logic is the same)."""

    capacity = 2

    def __init__(self, workers):
        self.ex = ThreadPoolExecutor(2)

    def describe(self):
        return "threads"

    def submit(self, payload):
        return self.ex.submit(worker.run_chunk, payload)

    def drain(self):
        return []

    def restart(self):
        pass

    def kill(self):
        self.ex.shutdown(wait=False, cancel_futures=True)

    def close(self):
        self.ex.shutdown(wait=True)


@pytest.fixture
def threads(monkeypatch):
    """Run ``batch.main`` on in-process threads instead of a spawn pool."""
    monkeypatch.setattr(batch, "_backend_factory", lambda dask: ThreadBackend)


def run(argv: list[str]) -> int:
    return batch.main([*argv, "--no-progress"])


def one_line(err: str) -> str:
    err = err.strip()
    assert err.count("\n") == 0, err
    assert "Traceback" not in err
    return err


def rows(out: Path) -> list[tuple]:
    c = sqlite3.connect(f"file:{journal_path(out)}?mode=ro", uri=True)
    try:
        if not c.execute("SELECT 1 FROM sqlite_master WHERE name = 'tasks'").fetchall():
            return []  # created, but its tables not yet (the disk filled at once)
        return c.execute("SELECT key, vehicle, circuit, status FROM tasks ORDER BY key"
                         ).fetchall()
    finally:
        c.close()


def quick_check(out: Path) -> str:
    c = sqlite3.connect(str(journal_path(out)))
    try:
        return c.execute("PRAGMA quick_check").fetchone()[0]
    finally:
        c.close()


def subprocess_env(delay: float) -> dict[str, str]:
    env = dict(os.environ)
    env[worker.DELAY_VAR] = str(delay)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    env["OMP_NUM_THREADS"] = "1"
    return env


# ------------------------------------------------------------------------------ lock
def test_lock_is_exclusive_and_released():
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        with OutputLock(d):
            rec = json.loads((Path(d) / LOCK_NAME).read_text())
            assert rec["pid"] == os.getpid() and rec["host"] == socket.gethostname()
            with pytest.raises(FolderLocked) as ei:  # a second open file: refused
                OutputLock(d).acquire()
            msg = str(ei.value)
            assert f"pid {os.getpid()} on host {socket.gethostname()}" in msg
            assert d in msg and "--out" in msg
        with OutputLock(d) as again:  # released: free again, and nothing to take over
            assert again.took_over is None
        assert json.loads((Path(d) / LOCK_NAME).read_text())["state"] == "released"


def test_status_probe_sees_a_live_run_and_does_not_refuse_a_starting_one(tmp_path):
    """``batch status`` asks the kernel whether the folder is held (a live run: yes, at
    once; a released lock: no), and a run that starts during its probe is not refused."""
    import fcntl
    import threading

    from hybridlap.engine.lock import is_held

    assert not is_held(tmp_path)  # no lock file yet
    with OutputLock(tmp_path):
        assert is_held(tmp_path)
    assert not is_held(tmp_path)
    # a probe holding its shared lock for 0.2 s while a run starts
    fd = os.open(tmp_path / LOCK_NAME, os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_SH)
    t = threading.Timer(0.2, lambda: (fcntl.flock(fd, fcntl.LOCK_UN), os.close(fd)))
    t.start()
    try:
        with OutputLock(tmp_path) as lock:
            assert lock.fd is not None
    finally:
        t.join()


def test_second_run_refuses_then_takes_over_a_dead_runs_lock(tmp_path, capsys):
    """A real batch run holds --out; a second run refuses naming its pid and host; after
    kill -9 the kernel has dropped the lock, and a --resume takes it over."""
    job = write(tmp_path, TINY)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "hybridlap.cli", "batch", str(job), "--out", str(out),
           "--workers", "1", "--no-progress"]
    proc = subprocess.Popen(cmd, env=subprocess_env(30.0), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, cwd=tmp_path)
    try:
        lock = out / LOCK_NAME
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                if json.loads(lock.read_text()).get("pid") == proc.pid:
                    break
            except (OSError, ValueError):
                pass
            time.sleep(0.05)
        assert proc.poll() is None, proc.stderr.read().decode()
        capsys.readouterr()
        assert run([str(job), "--out", str(out), "--resume"]) == 2
        err = one_line(capsys.readouterr().err)
        assert f"pid {proc.pid} on host {socket.gethostname()}" in err
        assert "another batch run" in err and str(out) in err
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stderr.close()
    # the dead run's lock file still says "held"; the kernel released the flock
    assert json.loads((out / LOCK_NAME).read_text())["state"] == "held"
    assert batch.main([str(job), "--out", str(out), "--resume", "--workers", "1",
                       "--no-progress"]) == 0
    cap = capsys.readouterr()
    assert f"took over the lock of a run that ended without releasing it (pid {proc.pid}" \
        in cap.err and "no longer running" in cap.err
    assert "4 tasks: 0 already in the journal, 4 run (4 ok" in cap.out
    assert len(rows(out)) == 4


def test_locked_folder_is_refused_before_touching_the_journal(tmp_path, capsys, threads):
    job = write(tmp_path, TINY)
    out = tmp_path / "out"
    with OutputLock(out):
        assert run([str(job), "--out", str(out)]) == 2
        assert "another batch run" in one_line(capsys.readouterr().err)
        assert not journal_path(out).exists()
    assert run([str(job), "--out", str(out)]) == 0  # released


# ------------------------------------------------------------------------------ labels
def test_identical_vehicles_with_two_labels_keep_both(tmp_path, capsys, threads):
    text = TINY.replace('vehicles = ["paper"]\n', "") + (
        '[[vehicles]]\nname = "paper"\nlabel = "a"\n'
        '[[vehicles]]\nname = "paper"\nlabel = "b"\n')
    job = write(tmp_path, text)
    j = load_job(job)
    assert len(j.tasks) == 8 and len({t.key for t in j.tasks}) == 8
    assert sorted({t.vehicle_label for t in j.tasks}) == ["a", "b"]
    # the same lap under both labels: same inputs, different keys
    a = {json.dumps(t.params, sort_keys=True): t for t in j.tasks if t.vehicle_label == "a"}
    for t in j.tasks:
        if t.vehicle_label == "b":
            twin = a[json.dumps(t.params, sort_keys=True)]
            assert t.key != twin.key
            assert json.loads(t.inputs_json)["vehicle"] == json.loads(twin.inputs_json)[
                "vehicle"]
    assert j.notes and "'a' and 'b' on circuit 'skidpad' give 4 identical QSS lap(s)" in j.notes[0]
    out = tmp_path / "out"
    assert run([str(job), "--out", str(out)]) == 0
    cap = capsys.readouterr()
    assert "identical" in cap.err and "8 tasks: 0 already in the journal, 8 run" in cap.out
    got = rows(out)
    assert sorted(r[1] for r in got) == ["a"] * 4 + ["b"] * 4
    df = Journal(journal_path(out), readonly=True).frame()
    la = df[df["vehicle"] == "a"].sort_values(["final_drive", "motor_ratio"])["lap_time"]
    lb = df[df["vehicle"] == "b"].sort_values(["final_drive", "motor_ratio"])["lap_time"]
    assert list(la) == list(lb)


def test_identical_circuits_with_two_labels_keep_both(tmp_path):
    text = TINY.replace('circuits = ["skidpad"]',
                        'circuits = [{name = "skidpad", label = "s1"}, '
                        '{name = "skidpad", label = "s2"}]')
    j = load_job(write(tmp_path, text))
    assert len(j.tasks) == 8 and len({t.key for t in j.tasks}) == 8
    assert sorted({t.circuit.label for t in j.tasks}) == ["s1", "s2"]
    assert "circuits 's1' and 's2'" in j.notes[0]


def test_a_repeated_grid_value_is_still_one_task(tmp_path):
    j = load_job(write(tmp_path, TINY.replace("[3.0, 6.0]", "[3.0, 6.0, 3.0]")))
    assert len(j.tasks) == 4 and j.size == 6 and not j.notes


# ------------------------------------------------------------------------------ paths
@pytest.mark.parametrize("name,folder", [("../../x", "x"), ("/abs/path/y", "abs_path_y"),
                                         ("..", "job"), ("a b/c", "a_b_c")])
def test_default_out_stays_under_the_current_folder(tmp_path, monkeypatch, capsys, threads,
                                                    name, folder):
    cwd = tmp_path / "d1" / "d2"
    cwd.mkdir(parents=True)
    job = write(tmp_path, TINY.replace('name = "tiny"', f"name = {json.dumps(name)}"))
    monkeypatch.chdir(cwd)
    before = set(tmp_path.rglob("*"))
    assert run([str(job)]) == 0
    assert "Traceback" not in capsys.readouterr().err
    assert journal_path(cwd / "batch_out" / folder).is_file()
    new = set(tmp_path.rglob("*")) - before
    assert new and all(p.is_relative_to(cwd / "batch_out") or p == cwd / "batch_out"
                       for p in new)
    assert not Path("/abs").exists()


def test_default_out_refuses_an_escape():
    assert batch.default_out("../../x") == Path("batch_out") / "x"
    assert batch.default_out("ok-name_1.2") == Path("batch_out") / "ok-name_1.2"


# ------------------------------------------------------------------------------ journal
@pytest.fixture
def finished(tmp_path, threads):
    """TINY run to completion: (job file, out dir)."""
    job = write(tmp_path, TINY)
    out = tmp_path / "out"
    assert run([str(job), "--out", str(out)]) == 0
    return job, out


def corrupt(path: Path) -> None:
    """Overwrite the second half of the file's pages with garbage."""
    data = bytearray(path.read_bytes())
    ps = 4096
    n = len(data) // ps
    assert n >= 3
    for pg in range(n // 2, n):
        data[pg * ps:(pg + 1) * ps] = bytes((pg * 37 + i * 11) % 256 for i in range(ps))
    path.write_bytes(bytes(data))


def test_damaged_journal_is_refused_by_resume_export_and_status(finished, capsys):
    job, out = finished
    jp = journal_path(out)
    c = sqlite3.connect(str(jp))  # make it big enough to have pages to damage
    c.execute("INSERT INTO tasks (key, status, inputs) SELECT t.key || '-' || j.value, "
              "t.status, t.inputs FROM tasks AS t, "
              "json_each('[1,2,3,4,5,6,7,8,9,10,11,12,13,14,15,16]') AS j")
    c.execute("UPDATE tasks SET inputs = inputs || printf('%.3000c', 'x')")
    c.commit()
    c.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    c.close()
    corrupt(jp)
    capsys.readouterr()
    for argv in ([str(job), "--out", str(out), "--resume"],
                 [str(job), "--out", str(out), "--resume", "--export", "csv"],
                 [str(job), "--out", str(out)],
                 ["status", str(out)], ["status", str(jp), "--json"]):
        assert batch.main([*argv, "--no-progress"] if argv[0] != "status" else argv) == 2
        err = one_line(capsys.readouterr().err)
        assert "journal is damaged" in err and str(jp) in err, err
    assert not (out / "results.csv").exists()


def test_garbage_file_as_journal(tmp_path, capsys, threads):
    job = write(tmp_path, TINY)
    out = tmp_path / "out"
    out.mkdir()
    journal_path(out).write_bytes(b"not sqlite at all\n" * 500)
    for argv in ([str(job), "--out", str(out), "--resume", "--no-progress"],
                 ["status", str(out)]):
        assert batch.main(argv) == 2
        err = one_line(capsys.readouterr().err)
        assert "damaged" in err and "journal.sqlite" in err


# ------------------------------------------------------------------------------ disks
def _can_mount() -> bool:
    if os.geteuid() != 0 or not shutil.which("mount"):
        return False
    return True


@pytest.fixture
def tmpfs(tmp_path):
    """A small tmpfs mounted at tmp/mnt (root only): yields its path."""
    if not _can_mount():
        pytest.skip("mounting a tmpfs needs root")
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mnt)],
                       capture_output=True)
    if r.returncode:
        pytest.skip(f"cannot mount a tmpfs: {r.stderr.decode().strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_read_only_out_is_a_clean_error(tmp_path, tmpfs, capsys, threads):
    job = write(tmp_path, TINY)
    subprocess.run(["mount", "-o", "remount,ro", str(tmpfs)], check=True)
    for out in (tmpfs, tmpfs / "sub"):
        assert run([str(job), "--out", str(out)]) == 2
        err = one_line(capsys.readouterr().err)
        assert "cannot write the output folder" in err and "Read-only" in err, err


def test_read_only_journal_is_a_clean_error(finished, capsys, monkeypatch):
    # as root a chmod does not stop writes: make SQLite's writes fail as on a r/o disk
    job, out = finished
    real = batch.Journal.record

    def record(self, row):
        raise sqlite3.OperationalError("attempt to write a readonly database")

    monkeypatch.setattr(batch.Journal, "record", record)
    assert run([str(job), "--out", str(out), "--resume", "--retry-failed"]) == 0  # all ok
    c = sqlite3.connect(str(journal_path(out)))
    c.execute("UPDATE tasks SET status = 'failed'")
    c.commit()
    c.close()
    capsys.readouterr()
    assert run([str(job), "--out", str(out), "--resume", "--retry-failed"]) == 2
    assert "cannot write the output folder" in one_line(capsys.readouterr().err)
    monkeypatch.setattr(batch.Journal, "record", real)


@pytest.mark.parametrize("exc", [OSError(errno.ENOSPC, "No space left on device"),
                                 sqlite3.OperationalError("database or disk is full")])
def test_full_disk_mid_run_stops_cleanly_and_resumes(tmp_path, capsys, monkeypatch, threads,
                                                     exc):
    job = write(tmp_path, TINY.replace("[1.0, 2.0]", "[1.0, 2.0, 3.0]"))  # 6 laps
    out = tmp_path / "out"
    real = Journal.record
    n = {"rows": 0}

    def record(self, row):
        if n["rows"] >= 2:
            raise exc
        n["rows"] += 1
        real(self, row)

    monkeypatch.setattr(Journal, "record", record)
    assert run([str(job), "--out", str(out)]) == 2
    err = one_line(capsys.readouterr().err)
    assert "disk is full" in err and "--resume" in err and "journal.sqlite" in err
    assert len(rows(out)) == 2 and quick_check(out) == "ok"
    monkeypatch.setattr(Journal, "record", real)
    assert run([str(job), "--out", str(out), "--resume"]) == 0
    assert "6 tasks: 2 already in the journal, 4 run (4 ok" in capsys.readouterr().out
    got = rows(out)
    assert len(got) == 6 and len({r[0] for r in got}) == 6


def test_really_full_tmpfs_mid_run(tmp_path, tmpfs, capsys, threads):
    """A real full disk: a tmpfs left with 160 kB free, 30 laps (WAL pages of about
    3 kB of inputs each) do not fit."""
    job = write(tmp_path, TINY.replace("[1.0, 2.0]", str([float(x) for x in range(1, 16)])))
    out = tmpfs / "out"
    filler = tmpfs / "filler"
    filler.write_bytes(b"\0" * max(0, shutil.disk_usage(tmpfs).free - 160_000))
    rc = run([str(job), "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2, err
    err = one_line(err)
    assert "disk is full" in err and "--resume" in err, err
    filler.unlink()
    n_before = len(rows(out)) if journal_path(out).exists() else 0
    assert n_before < 30
    assert run([str(job), "--out", str(out), "--resume"]) == 0
    assert f"30 tasks: {n_before} already in the journal, {30 - n_before} run" in \
        capsys.readouterr().out
    got = rows(out)
    assert len(got) == 30 and len({r[0] for r in got}) == 30 and quick_check(out) == "ok"


# ------------------------------------------------------------------------------ limits
def test_huge_grid_is_refused_at_check_in_milliseconds(tmp_path, capsys):
    text = TINY.replace("[3.0, 6.0]", "{start = 1, stop = 30, num = 10000}").replace(
        "[1.0, 2.0]", "{start = 1, stop = 15, num = 1000}")
    job = write(tmp_path, text)
    load_job(write(tmp_path, TINY, "warm.toml"), resolve=False)  # imports and track cache
    t0 = time.perf_counter()
    with pytest.raises(InputError) as ei:
        load_job(job)
    dt = time.perf_counter() - t0
    msg = str(ei.value)
    assert "10,000,000 tasks" in msg and f"{MAX_TASKS:,}" in msg and "--max-tasks" in msg
    assert "10,000 (driveline.final_drive)" in msg
    assert dt < 2.0  # the tasks were not built (that takes about 2 ms each)
    assert run([str(job), "--check"]) == 2
    assert "10,000,000 tasks" in one_line(capsys.readouterr().err)


def test_max_tasks_raises_or_lowers_the_limit(tmp_path, capsys):
    job = write(tmp_path, TINY)
    assert run([str(job), "--check", "--max-tasks", "3"]) == 2
    assert "4 tasks" in one_line(capsys.readouterr().err)
    assert run([str(job), "--check", "--max-tasks", "4"]) == 0
    assert "4 tasks (4 QSS" in capsys.readouterr().out
    assert run([str(job), "--check", "--max-tasks", "0"]) == 2
    assert "--max-tasks" in one_line(capsys.readouterr().err)


OCP_JOB = """
name = "o"
solver = "ocp"
circuits = ["skidpad"]
vehicles = ["paper"]
"""

CHECKED = [
    (TINY.replace('solver = "qss"', 'solver = "ocp"') + "[ocp]\nn = 100000000\n", "[ocp] n",
     f"at most {MAX_OCP_POINTS:,}"),
    (OCP_JOB + "[ocp]\nds = 1e-3\n", "[ocp] ds", "at least 0.01 m, got 0.001 m"),
    (OCP_JOB.replace('"skidpad"', '"paul_ricard_logged"') + "[ocp]\nds = 0.2\n", "[ocp] ds",
     "mesh points on circuit 'paul_ricard_logged'"),
    (TINY + "[qss]\nds = 1e-9\n", "[qss] ds", "circuit 'skidpad': spacing 1e-09 m"),
    (TINY.replace('"skidpad"', '"paper_800m"') + "[qss]\nds = 1e-4\n", "[qss] ds",
     f"8e+06 points; expected a spacing of at least 0.01 m (never under 0.01 m, and at most "
     f"{MAX_TRACK_POINTS:,} points)"),
    (OCP_JOB + '[ocp.options]\nmax_iter = "many"\n', "max_iter", "expected an integer"),
    (OCP_JOB + "[ocp.options]\nmax_iter = 1.5\n", "max_iter", "expected an integer"),
    (OCP_JOB + '[ocp.options]\ntol = "small"\n', "tol", "expected a finite number"),
    (OCP_JOB + "[ocp.options]\ntol = nan\n", "tol", "expected a finite number"),
    (OCP_JOB + '[ocp.options]\nmu_strategy = "fast"\n', "mu_strategy", "adaptive"),
    (OCP_JOB + "[ocp.options]\nexpand = 1\n", "expand", "true or false"),
    (OCP_JOB + "[ocp.options]\nextra = 3\n", "extra", "table"),
    # the options' own checks too, so that a job passing --check cannot fail on them later
    (OCP_JOB + "[ocp.options]\nmax_iter = 0\n", "max_iter", "from 1 to"),
    (OCP_JOB + "[ocp.options]\ntol = 0\n", "tol", "a number > 0"),
    (OCP_JOB + '[ocp.options]\nlinear_solver = "ma57"\n', "linear_solver", "mumps"),
    (OCP_JOB + '[ocp.options]\nstages = "x"\n', "stages", "two"),
    (OCP_JOB + '[ocp.options]\nextra = { "no_such_option" = 1 }\n', "extra.no_such_option",
     "Ipopt option"),
    (OCP_JOB + "[ocp]\nbattery_budget = -inf\n", "battery_budget", "J"),
    (OCP_JOB + '[ocp.options]\nextra = { linear_solver = "ma27" }\n', "extra.linear_solver",
     "Invalid_Option"),
    (TINY + "battery.capacity = [1000.0, 2000.0]\n", "battery.capacity",
     "give battery.capacity_wh (in Wh)"),
    (OCP_JOB + '[ocp.options]\nwarm_start = "yes"\n', "warm_start", 'true, false or "auto"'),
    (OCP_JOB + "[ocp]\ncharge_sustaining = 1\n", "charge_sustaining", "true or false"),
    (OCP_JOB + '[ocp]\nbattery_budget = "lots"\n', "battery_budget", "J"),
    (OCP_JOB + "[ocp]\nfuel_budget = -1\n", "fuel_budget", "kg"),
]


def _ipopt_has(linear_solver: str) -> bool:
    import casadi as ca

    x = ca.SX.sym("x")
    f = ca.nlpsol("has", "ipopt", {"x": x, "f": x * x},
                  {"ipopt.linear_solver": linear_solver, "ipopt.print_level": 0,
                   "print_time": False, "ipopt.sb": "yes", "error_on_fail": False})
    f(x0=1.0)
    return f.stats()["return_status"] != "Invalid_Option"


@pytest.mark.parametrize("text,key,what", CHECKED)
def test_check_checks_every_option(tmp_path, capsys, text, key, what):
    pytest.importorskip("casadi")
    if key == "extra.linear_solver" and _ipopt_has("ma27"):
        pytest.skip("this Ipopt has HSL's MA27")
    job = write(tmp_path, text)
    assert run([str(job), "--check"]) == 2
    err = one_line(capsys.readouterr().err)
    assert str(job) in err and key in err and what in err, err


def test_qss_point_limit_is_the_tracks(tmp_path, capsys, monkeypatch):
    import hybridlap.track

    assert MAX_TRACK_POINTS == hybridlap.track.MAX_POINTS
    monkeypatch.setattr(hybridlap.track, "MAX_POINTS", 1700)  # the circuit has 1,613
    job = write(tmp_path, TINY.replace('"skidpad"', '"paper_800m"') + "[qss]\nds = 0.25\n")
    assert run([str(job), "--check"]) == 2
    err = one_line(capsys.readouterr().err)
    assert "[qss] ds" in err and "circuit 'paper_800m'" in err and "1,700 points" in err


def test_valid_ocp_options_pass_check(tmp_path, capsys):
    pytest.importorskip("casadi")
    job = write(tmp_path, OCP_JOB + "[ocp]\nn = 200\nfuel_budget = inf\n"
                "[ocp.options]\nmax_iter = 500\ntol = 1e-6\nmu_strategy = \"monotone\"\n"
                "expand = false\nmumps_pivot_order = 0\nextra = { \"ipopt.print_level\" = 0 }\n"
                "simple_bounds = \"auto\"\nwarm_start = false\n")
    assert run([str(job), "--check"]) == 0
    assert "1 tasks (0 QSS, 1 OCP)" in capsys.readouterr().out


# ------------------------------------------------------------------------------ files
def _bad_files(tmp: Path) -> dict[str, Path]:
    d = tmp / "a_directory"
    d.mkdir()
    binary = tmp / "binary.toml"
    binary.write_bytes(bytes(range(256)) * 4)
    utf16 = tmp / "utf16.toml"
    utf16.write_text(TINY, encoding="utf-16")
    latin = tmp / "latin1.toml"
    latin.write_bytes(TINY.replace("tiny", "t\xefny").encode("latin-1"))
    return {"directory": d, "binary": binary, "UTF-16": utf16, "not UTF-8": latin}


def test_job_file_that_is_not_text(tmp_path, capsys):
    for what, p in _bad_files(tmp_path).items():
        assert run([str(p), "--check"]) == 2
        err = one_line(capsys.readouterr().err)
        assert str(p) in err and what in err, err


def test_vehicle_or_circuit_file_that_is_not_text(tmp_path, capsys):
    files = _bad_files(tmp_path)
    for what, p in files.items():
        for key, text in (("vehicles[1].name", TINY.replace('["paper"]', f'["{p.name}"]')),
                          ("circuits[1]", TINY.replace('["skidpad"]', f'["{p.name}"]'))):
            job = write(tmp_path, text)
            assert run([str(job), "--check"]) == 2
            err = one_line(capsys.readouterr().err)
            assert str(job) in err and key in err and what in err and p.name in err, err


# ------------------------------------------------------------------------------ code hash
def test_code_version_covers_model_and_solvers_and_is_cached(tmp_path, monkeypatch):
    files = job_mod.code_files()
    names = {(f.parent.name, f.name) for f in files}
    assert {("hybridlap", "params.py"), ("hybridlap", "track.py"), ("qss", "solver.py"),
            ("engine", "worker.py")} <= names
    assert any(f.parent.name == "ocp" for f in files)
    v = job_mod.code_version()
    assert len(v) == 64 and job_mod.code_version() == v
    # the hash follows the files' bytes: a copy hashes the same, an edit does not
    copies = []
    for f in files[:3]:
        d = tmp_path / f.parent.name
        d.mkdir(exist_ok=True)
        copies.append(Path(shutil.copy(f, d / f.name)))
    monkeypatch.setattr(job_mod, "code_files", lambda: copies)
    monkeypatch.setattr(job_mod, "_CODE", {})
    h1 = job_mod.code_version()
    monkeypatch.setattr(job_mod, "_CODE", {})
    assert job_mod.code_version() == h1
    copies[1].write_text(copies[1].read_text() + "\nX = 1\n")
    monkeypatch.setattr(job_mod, "_CODE", {})
    assert job_mod.code_version() != h1


def test_changed_code_makes_resume_recompute(finished, capsys, monkeypatch):
    job, out = finished
    old = {t.key for t in load_job(job).tasks}
    assert run([str(job), "--out", str(out), "--resume"]) == 0
    assert "4 already in the journal, 0 run" in capsys.readouterr().out
    monkeypatch.setattr(job_mod, "_CODE", {"sha": "0" * 64})  # as if the model changed
    new = load_job(job).tasks
    assert not old & {t.key for t in new}
    assert all(json.loads(t.inputs_json)["code"] == "0" * 64 for t in new)
    assert run([str(job), "--out", str(out), "--resume"]) == 0
    cap = capsys.readouterr()
    assert "4 tasks: 0 already in the journal, 4 run (4 ok" in cap.out
    assert "4 result(s) in the journal are not tasks of this job" in cap.err
    assert len(rows(out)) == 8


def test_worker_with_other_code_is_not_trusted(tmp_path, monkeypatch):
    job = load_job(write(tmp_path, TINY))
    jr = Journal(journal_path(tmp_path / "out"))
    try:
        r = batch.Runner(job, jr, ThreadBackend, 1, progress=False)
        r.stats.total = 1
        row = worker.run_chunk(batch.Chunk([job.tasks[0]]).payload())[0]
        assert row["code"] == job_mod.code_version() and row["status"] == "ok"
        row["code"] = "f" * 64
        r._record(job.tasks[0], row)
        got = jr.frame().iloc[0]
    finally:
        jr.close()
    assert got["status"] == "failed" and got["solver_status"] == "version_mismatch"
    assert "model/solver code" in got["message"]


# ------------------------------------------------------------------------------ progress
def test_runner_reports_plain_lines_off_a_terminal(tmp_path, capsys):
    job = load_job(write(tmp_path, TINY))
    jr = Journal(journal_path(tmp_path / "out"))
    try:
        st = batch.Runner(job, jr, ThreadBackend, 1, progress=True, interval=1e-9).run(
            job.tasks)
    finally:
        jr.close()
    assert st.ok == 4
    err = capsys.readouterr().err
    lines = [s for s in err.splitlines() if s.startswith("tiny: ")]
    assert lines and "\r" not in err
    assert lines[-1].startswith("tiny: 4/4 tasks (100 %)") and "elapsed" in lines[-1]
    assert all("task/s" in s for s in lines)


def test_folder_that_cannot_lock_is_a_clean_error(tmp_path, capsys, monkeypatch, threads):
    from hybridlap.engine import lock as lock_mod

    def flock(fd, op):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(lock_mod.fcntl, "flock", flock)
    job = write(tmp_path, TINY)
    assert run([str(job), "--out", str(tmp_path / "out")]) == 2
    err = one_line(capsys.readouterr().err)
    assert "cannot lock files (No locks available)" in err
    assert not journal_path(tmp_path / "out").exists()
