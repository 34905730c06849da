"""Resumable batch jobs: many QSS laps and OCP solves, on this machine or on Dask.

Usage::

    hybridlap batch JOB.toml [--workers N] [--dask ADDRESS|local] [--resume]
                            [--out DIR] [--export parquet|csv] [--retry-failed]
    hybridlap batch status JOURNAL_OR_DIR [--json]

(also ``hybridlap batch ...``). The job file is described in :mod:`hybridlap.engine.job`;
examples are in ``engine/jobs/``.

- **Journal.** Results go to ``DIR/journal.sqlite`` (SQLite, WAL), one transaction per
  finished task, keyed by a SHA-256 of the task's fully resolved inputs, its labels, the
  hybridlap version and a hash of the model's and solvers' code. A re-run with
  ``--resume`` skips every key already there, so a run
  killed at any moment (even ``kill -9``) resumes with nothing lost or duplicated.
- **Execution.** By default a ``ProcessPoolExecutor`` (spawn, BLAS/OpenMP threads pinned
  to 1, Ipopt quiet) of ``--workers`` processes; QSS laps are sent in chunks that share a
  vehicle and circuit, OCP solves one by one, each worker re-solving its built OCP
  problems. ``--dask ADDRESS`` runs the same tasks on a Dask cluster through
  ``Client.get_executor()``; ``--dask local`` starts a ``LocalCluster``.
- **Failures.** A task that raises, or whose solver reports failure, is recorded as
  ``failed`` with its message. A task that crashed a worker is retried once, alone, in a
  fresh worker, then recorded as ``crashed``. Ctrl-C (or SIGTERM) stops submitting, keeps
  every finished result and waits for the running tasks; a second Ctrl-C stops them now.
  Workers exit when the parent dies.

- **One run per folder.** A run holds ``fcntl.flock`` on ``DIR/batch.lock``
  (:mod:`hybridlap.engine.lock`) from before it reads the journal to its end; a second run
  on the same ``--out`` refuses, naming the holder's pid and host. The kernel drops the
  lock of a killed run, so the next run takes it over.
- **Limits.** A job of more than ``MAX_TASKS`` tasks (``--max-tasks``), a QSS lap of more
  than ``MAX_TRACK_POINTS`` points or an OCP mesh of more than ``MAX_OCP_POINTS`` is
  refused at ``--check`` and before any work (:mod:`hybridlap.engine.job`).
- **Errors.** A damaged journal (SQLite ``quick_check``), a read-only or full disk: one
  line, exit 2; every committed task stays in the journal for ``--resume``.

Exit status: 0 when every task of the job is in the journal, 130 when interrupted,
2 for bad input (job file, options), a locked output folder, a damaged journal or a
failed write.
"""

from __future__ import annotations

import argparse
import errno
import json
import math
import multiprocessing as mp
import os
import re
import shutil
import signal
import sqlite3
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import hybridlap
from hybridlap import InputError
from hybridlap.progress import Progress
from hybridlap.provenance import RUN_FILE, run_record, write_record

from .job import MAX_TASKS, Job, Task, code_version, load_job
from .journal import Journal, damaged, export_frame, journal_path
from .lock import OutputLock, is_held
from .worker import pin_threads_env, run_chunk, setup_worker

PROG = "hybridlap batch"
#: each run's own ``run.json`` record, ``runs/run-<id>.json`` (the id of the journal's runs)
RUNS_DIR = "runs"
EXPORTS = ("parquet", "csv")


# ------------------------------------------------------------------------------ chunks
@dataclass
class Chunk:
    """Tasks sent to a worker in one submission (same solver, vehicle, circuit, options)."""

    tasks: list[Task]

    def payload(self) -> dict[str, Any]:
        """Return the picklable work for :func:`hybridlap.engine.worker.run_chunk`."""
        t0 = self.tasks[0]
        return {"solver": t0.solver, "options": t0.options, "track": t0.circuit.track,
                "digest": t0.circuit.digest, "mesh_ds": t0.circuit.mesh_ds,
                "items": [(t.key, t.vehicle) for t in self.tasks]}


def make_chunks(tasks: Sequence[Task], size: int) -> list[Chunk]:
    """Group consecutive tasks that share a group into chunks (QSS: ``size``, OCP: 1)."""
    out: list[Chunk] = []
    cur: list[Task] = []
    for t in tasks:
        lim = size if t.solver == "qss" else 1
        if cur and (cur[0].group != t.group or len(cur) >= lim):
            out.append(Chunk(cur))
            cur = []
        cur.append(t)
    if cur:
        out.append(Chunk(cur))
    return out


def chunk_size(n_qss: int, capacity: int, job_chunk: int) -> int:
    """Laps per QSS chunk: the job's ``chunk``, smaller for small jobs so all workers work."""
    return max(1, min(job_chunk, math.ceil(n_qss / (4 * max(1, capacity)))))


# ------------------------------------------------------------------------------ backends
class PoolBackend:
    """A spawn ``ProcessPoolExecutor`` whose workers report each task they start.

    Parameters
    ----------
    workers : int
        Worker processes.
    """

    name = "process-pool"

    def __init__(self, workers: int):
        self.workers = workers
        self.capacity = workers
        self.ctx = mp.get_context("spawn")
        self._new()

    def _new(self) -> None:
        self.notify = self.ctx.SimpleQueue()  # new per pool: a crash may hold its lock
        self.pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=self.ctx,
                                        initializer=setup_worker,
                                        initargs=(os.getpid(), self.notify))

    def describe(self) -> str:
        """Text for the journal's run log."""
        return f"process-pool({self.workers})"

    def submit(self, payload: dict[str, Any]) -> Future:
        """Submit a chunk; return its future (a list of journal rows).

        Parameters
        ----------
        payload : dict
            The chunk's work, from :meth:`Chunk.payload`.
        """
        return self.pool.submit(run_chunk, payload)

    def drain(self) -> list[tuple[int, str]]:
        """Return the ``(pid, key)`` start notices received so far."""
        out = []
        try:
            while not self.notify.empty():
                out.append(self.notify.get())
        except (OSError, EOFError):  # pragma: no cover
            pass
        return out

    def restart(self) -> None:
        """Replace a broken pool by a fresh one."""
        self.drain()
        self.pool.shutdown(wait=True, cancel_futures=True)
        self._new()

    def kill(self) -> None:
        """Stop the workers now (a second Ctrl-C)."""
        procs = dict(getattr(self.pool, "_processes", None) or {})
        self.pool.shutdown(wait=False, cancel_futures=True)
        for p in procs.values():
            try:
                p.kill()
            except (OSError, AttributeError):  # pragma: no cover
                pass
        for p in procs.values():
            p.join(timeout=5)

    def close(self) -> None:
        """Shut down, waiting for the workers to exit."""
        self.pool.shutdown(wait=True, cancel_futures=True)


class DaskBackend:
    """A Dask ``Client.get_executor()``: a scheduler address or a new LocalCluster.

    Parameters
    ----------
    address : str
        Scheduler address (e.g. ``"tcp://host:8786"``), or ``"local"`` to start a
        ``LocalCluster``.
    workers : int
        Worker processes of a ``LocalCluster`` (one thread each); otherwise the capacity
        assumed when the scheduler reports no threads.
    """

    name = "dask"

    def __init__(self, address: str, workers: int):
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise InputError("--dask needs the dask extra: pip install 'hybridlap[dask]' "
                             "(dask[distributed])", where="--dask") from None
        import logging

        self.address = address
        self.cluster = None
        if address == "local":
            self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1,
                                        processes=True, dashboard_address=None,
                                        silence_logs=logging.ERROR)
            self.client = Client(self.cluster)
        else:
            try:
                self.client = Client(address, timeout=30)
            except OSError as exc:
                raise InputError(f"cannot reach the Dask scheduler: {exc}", address,
                                 "--dask") from None
        self.executor = self.client.get_executor(pure=False)
        nthreads = self.client.nthreads()
        self.capacity = max(1, sum(nthreads.values()) if nthreads else workers)

    def describe(self) -> str:
        """Text for the journal's run log."""
        return f"dask({self.address}, {self.capacity} threads)"

    def submit(self, payload: dict[str, Any]) -> Future:
        """Submit a chunk; return its future (a list of journal rows).

        Parameters
        ----------
        payload : dict
            The chunk's work, from :meth:`Chunk.payload`.
        """
        return self.executor.submit(run_chunk, payload)

    def drain(self) -> list[tuple[int, str]]:
        """Dask reports no start notices (it reschedules lost tasks itself)."""
        return []

    def restart(self) -> None:
        """Nothing to do: Dask replaces lost workers."""

    def kill(self) -> None:
        """Cancel everything and close."""
        self.close()

    def close(self) -> None:
        """Close the executor, client and any LocalCluster."""
        try:
            self.executor.shutdown(wait=False)
        except Exception:  # noqa: BLE001  # pragma: no cover
            pass
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


# ------------------------------------------------------------------------------ runner
@dataclass
class RunStats:
    """What a run did.

    Attributes
    ----------
    total : int
        Tasks of the job.
    skipped : int
        Tasks already in the journal, not run.
    ok : int
        Tasks finished with a lap.
    failed : int
        Tasks that raised or whose solver reported failure.
    crashed : int
        Tasks that crashed a worker, also when retried alone.
    interrupted : bool
        Whether a signal stopped the run before every task finished.
    wall_time : float
        Duration of :meth:`Runner.run` (s).
    counts : dict of str to int
        Extra counters by name (the runner itself leaves it empty).
    """

    total: int = 0
    skipped: int = 0
    ok: int = 0
    failed: int = 0
    crashed: int = 0
    interrupted: bool = False
    wall_time: float = 0.0
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def done(self) -> int:
        """Tasks finished in this run."""
        return self.ok + self.failed + self.crashed


class Runner:
    """Run a job's pending tasks on a backend and record them in the journal.

    Parameters
    ----------
    job : Job
        The validated job.
    journal : Journal
        Where results go.
    backend_factory : callable
        ``backend_factory(workers)`` returns a backend (used again, with 1 worker, to
        retry the tasks that crashed a worker).
    workers : int
        Worker processes.
    progress : bool
        Report progress on stderr (:class:`hybridlap.progress.Progress`: a bar on a
        terminal, a plain line every few seconds otherwise).
    interval : float
        Seconds between plain progress lines (s).
    """

    def __init__(self, job: Job, journal: Journal, backend_factory: Any, workers: int,
                 progress: bool = True, interval: float = 5.0):
        self.job = job
        self.journal = journal
        self.factory = backend_factory
        self.workers = workers
        self.progress = progress
        self.interval = interval
        self.stop_level = 0
        self.crashes: dict[str, int] = {}
        self.stats = RunStats()
        self.bar: Any = None
        self._pool_chunk = 1

    # --------------------------------------------------------------- signals
    def _on_signal(self, signum: int, frame: Any) -> None:  # noqa: ARG002
        self.stop_level += 1
        msg = ("stopping: no new tasks; waiting for the running ones (Ctrl-C again to stop "
               "them now)" if self.stop_level == 1 else "stopping now")
        self._say(f"{PROG}: {msg}")

    def _say(self, text: str) -> None:
        if self.bar is not None:
            self.bar.write(text)
        else:
            print(text, file=sys.stderr, flush=True)

    # --------------------------------------------------------------- recording
    def _record(self, task: Task, row: dict[str, Any]) -> None:
        full = dict(row)
        ver = full.pop("version", hybridlap.__version__)
        code = full.pop("code", None)
        if ver != hybridlap.__version__:  # a cluster worker with other code: not valid
            full.update(status="failed", success=False, lap_time=None,
                        solver_status="version_mismatch",
                        message=f"the worker runs hybridlap {ver}, this client "
                        f"{hybridlap.__version__}; install the same version on the workers "
                        "and rerun with --resume --retry-failed")
        elif code is not None and code != code_version():
            full.update(status="failed", success=False, lap_time=None,
                        solver_status="version_mismatch",
                        message=f"the worker's model/solver code ({code[:12]}) differs from "
                        f"this client's ({code_version()[:12]}); install the same code on "
                        "the workers and rerun with --resume --retry-failed")
        full.update(key=task.key, job=self.job.name, solver=task.solver,
                    vehicle=task.vehicle_label, circuit=task.circuit.label,
                    params=json.dumps(task.params, sort_keys=True), inputs=task.inputs_json,
                    attempts=1 + self.crashes.get(task.key, 0))
        self.journal.record(full)
        st = full["status"]
        if st == "ok":
            self.stats.ok += 1
        elif st == "crashed":
            self.stats.crashed += 1
        else:
            self.stats.failed += 1
        if self.bar is not None:
            left = self.stats.total - self.stats.skipped - self.stats.done
            self.bar.set_postfix(f"ok={self.stats.ok} failed="
                                 f"{self.stats.failed + self.stats.crashed} left={left}")
            self.bar.update(1)

    def _record_chunk(self, chunk: Chunk, rows: list[dict[str, Any]]) -> None:
        by_key = {t.key: t for t in chunk.tasks}
        for row in rows:
            self._record(by_key[row["key"]], row)

    def _record_crash(self, task: Task, msg: str) -> None:
        now = time.time()
        self._record(task, {"status": "crashed", "success": False, "lap_time": None,
                            "solver_status": "crashed", "message": msg,
                            "started_at": now, "finished_at": now})

    # --------------------------------------------------------------- running
    def run(self, tasks: list[Task]) -> RunStats:
        """Run ``tasks`` to completion or interruption; return the run's statistics.

        Parameters
        ----------
        tasks : list of Task
            The job's tasks not yet in the journal.
        """
        self.stats.total = len(self.job.tasks)
        self.stats.skipped = self.stats.total - len(tasks)
        t0 = time.perf_counter()
        old_handlers = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                old_handlers[sig] = signal.signal(sig, self._on_signal)
        old_env = pin_threads_env()
        backend = None
        try:
            if tasks:
                if self.progress:
                    self.bar = Progress(self.stats.total, desc=self.job.name, unit="task",
                                        initial=self.stats.skipped, interval=self.interval)
                backend = self.factory(self.workers)
                n_qss = sum(t.solver == "qss" for t in tasks)
                size = chunk_size(n_qss, backend.capacity, self.job.chunk)
                self._execute(backend, deque(make_chunks(tasks, size)), size)
        except BaseException:  # e.g. the journal cannot be written: stop the workers now
            self.stop_level = max(self.stop_level, 2)
            raise
        finally:
            if backend is not None:
                if self.stop_level >= 2:
                    backend.kill()
                else:
                    backend.close()
            if self.bar is not None:
                self.bar.close()
                self.bar = None
            for k, v in old_env.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
            for sig, h in old_handlers.items():
                signal.signal(sig, h)
        self.stats.interrupted = self.stop_level > 0 and \
            self.stats.done < self.stats.total - self.stats.skipped
        self.stats.wall_time = time.perf_counter() - t0
        return self.stats

    def _execute(self, backend: Any, queue: deque[Chunk], size: int) -> None:
        inflight: dict[Future, Chunk] = {}
        last_started: dict[int, str] = {}
        limit = 2 * backend.capacity
        while True:
            if self.stop_level >= 2:
                return
            if self.stop_level == 1:
                for f in inflight:
                    f.cancel()
            while queue and not self.stop_level and len(inflight) < limit:
                ch = queue.popleft()
                try:
                    inflight[backend.submit(ch.payload())] = ch
                except BrokenProcessPool:  # broke since the last wait: its futures will tell
                    queue.appendleft(ch)
                    if not inflight:  # a worker died idle: nothing to blame
                        backend.restart()
                        continue
                    break
            if not inflight:
                return
            done, _ = wait(list(inflight), timeout=0.2, return_when=FIRST_COMPLETED)
            for pid, key in backend.drain():
                last_started[pid] = key
            broken: list[Chunk] = []
            for fut in done:
                ch = inflight.pop(fut)
                if fut.cancelled():
                    continue
                exc = fut.exception()
                if exc is None:
                    self._record_chunk(ch, fut.result())
                elif isinstance(exc, BrokenProcessPool):
                    broken.append(ch)
                else:
                    self._chunk_error(ch, exc, queue)
            if broken:
                # every other running chunk of the broken pool fails too: collect them
                if inflight:
                    wait(list(inflight))
                for fut, ch in list(inflight.items()):
                    exc = None if fut.cancelled() else fut.exception()
                    if exc is None and not fut.cancelled():
                        self._record_chunk(ch, fut.result())
                    elif not fut.cancelled():
                        broken.append(ch)
                inflight.clear()
                for pid, key in backend.drain():
                    last_started[pid] = key
                self._after_break(backend, broken, last_started, queue, size)
                last_started.clear()

    def _after_break(self, backend: Any, broken: list[Chunk], last_started: dict[int, str],
                     queue: deque[Chunk], size: int) -> None:
        """Handle a dead worker: retry its running tasks alone, requeue the rest."""
        keys = {t.key for ch in broken for t in ch.tasks}
        suspects = {k for k in last_started.values() if k in keys}
        if not suspects:  # no start notice (died on start-up?): every broken task
            suspects = keys
        retry, again = [], []
        for ch in broken:
            for t in ch.tasks:
                (retry if t.key in suspects else again).append(t)
        n_left = len(again)
        self._say(f"{PROG}: a worker crashed; retrying {len(retry)} task(s) alone in a fresh "
                  f"worker, {n_left} requeued")
        backend.restart()
        for ch in reversed(make_chunks(again, size)):
            queue.appendleft(ch)
        if self.stop_level:
            return
        iso = self.factory(1)
        try:
            for t in retry:
                if self.stop_level:
                    break
                self.crashes[t.key] = self.crashes.get(t.key, 0) + 1
                try:
                    fut = iso.submit(Chunk([t]).payload())
                except BrokenProcessPool:  # pragma: no cover - a worker died idle
                    iso.restart()
                    fut = iso.submit(Chunk([t]).payload())
                while True:
                    done, _ = wait([fut], timeout=0.2)
                    if done or self.stop_level >= 2:
                        break
                if not done:
                    break
                exc = fut.exception()
                if exc is None:
                    self._record_chunk(Chunk([t]), fut.result())
                else:
                    self._record_crash(t, f"the task crashed its worker twice "
                                       f"({type(exc).__name__}: {exc})")
                    iso.restart()
        finally:
            if self.stop_level >= 2:
                iso.kill()
            else:
                iso.close()

    def _chunk_error(self, ch: Chunk, exc: BaseException, queue: deque[Chunk]) -> None:
        """Handle a chunk that failed outside the solver (Dask KilledWorker, pickling)."""
        if len(ch.tasks) > 1:  # split it to find the task at fault
            for c in reversed(make_chunks(ch.tasks, 1)):
                queue.appendleft(c)
            return
        t = ch.tasks[0]
        if self.crashes.get(t.key, 0) >= 1:  # its retry failed too
            self._record_crash(t, f"the task failed twice outside the solver "
                               f"({type(exc).__name__}: {exc})")
        else:
            self.crashes[t.key] = 1
            queue.appendleft(ch)


# ------------------------------------------------------------------------------ commands
def _backend_factory(dask: str | None) -> Any:
    if dask is None:
        return PoolBackend
    first = {"used": False}

    def make(workers: int) -> Any:
        if not first["used"]:
            first["used"] = True
            return DaskBackend(dask, workers)
        return PoolBackend(workers)  # crash retries run in a local single worker

    return make


def export_table(journal: Journal, job: Job | None, out_dir: Path, fmt: str) -> Path:
    """Write the results table (the job's tasks, or all) as Parquet or CSV; return its path.

    Its headers carry their units (``lap_time_s``, ``top_speed_mps``, ...:
    :func:`engine.journal.export_frame`).
    """
    keys = {t.key for t in job.tasks} if job is not None else None
    df = export_frame(journal.frame(keys))
    path = out_dir / f"results.{fmt}"
    if fmt == "parquet":
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise InputError("Parquet export needs pyarrow: pip install 'hybridlap[parquet]'",
                             where="--export") from None
        df.to_parquet(path, index=False)
    else:
        df.to_csv(path, index=False)
    return path


def _run_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG, usage=f"{PROG} JOB.toml [options]\n       {PROG} status JOURNAL [--json]",
        description="Run a batch job (a TOML job file) into a resumable SQLite journal; "
        "'status JOURNAL' summarizes a journal.",
        epilog="Example jobs: engine/jobs/. Exit status: 0 when every task is in the "
        "journal (failed tasks included), 130 when interrupted, 2 for bad input, an output "
        "folder in use by another run, a damaged journal, or a folder that cannot be "
        "written (read-only, full: continue with --resume).")
    p.add_argument("job", help="the job file (TOML); see engine/jobs/")
    p.add_argument("--workers", type=int, default=None,
                   help="worker processes (default: the CPUs available)")
    p.add_argument("--dask", metavar="ADDRESS|local", default=None,
                   help="run on a Dask cluster at ADDRESS (tcp://host:8786), or 'local' "
                   "for a new LocalCluster of --workers processes")
    p.add_argument("--resume", action="store_true",
                   help="continue an existing journal in --out, skipping finished tasks")
    p.add_argument("--retry-failed", action="store_true",
                   help="with --resume, run failed and crashed tasks again")
    p.add_argument("--out", default=None,
                   help="output directory (default: batch_out/<job name> under the current "
                   "folder, the name made a safe folder name); one run at a time")
    p.add_argument("--export", choices=EXPORTS, default=None,
                   help="also write DIR/results.parquet or .csv (pandas)")
    p.add_argument("--chunk", type=int, default=None,
                   help="QSS laps per submission (default: the job's chunk, 50)")
    p.add_argument("--no-progress", "--quiet", dest="no_progress", action="store_true",
                   help="no progress report (by default a bar on a terminal, else a line "
                   "every 5 s)")
    p.add_argument("--max-tasks", type=int, default=None, metavar="N",
                   help=f"refuse a job of more than N tasks (default {MAX_TASKS:,})")
    p.add_argument("--check", action="store_true",
                   help="validate the job and print its task count, run nothing")
    return p


def _status_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=f"{PROG} status",
                                description="Summarize a batch journal: totals per "
                                "status and the best lap per circuit.")
    p.add_argument("journal", help="the journal (DIR/journal.sqlite) or its directory")
    p.add_argument("--json", action="store_true", help="print JSON")
    return p


def _default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover
        return max(1, os.cpu_count() or 1)


def default_out(name: str, cwd: str | Path | None = None) -> Path:
    """Return the default output folder of a job: ``batch_out/<name>`` in ``cwd``.

    The name becomes one safe folder name (letters, digits, ``.``, ``_``, ``-``), so a
    job named ``../../x`` or ``/abs/path`` writes under ``batch_out/``, never outside.

    Raises
    ------
    InputError
        If the folder would still lie outside ``cwd`` (not expected after sanitising).
    """
    safe = re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("._-") or "job"
    base = Path(cwd) if cwd is not None else Path.cwd()
    out = base / "batch_out" / safe
    norm = Path(os.path.normpath(out.absolute()))
    if not norm.is_relative_to(Path(os.path.normpath(base.absolute()))):
        raise InputError(f"the default output folder {out} is outside {base}; give --out",
                         where="--out")
    return Path("batch_out") / safe if cwd is None else out


def write_error(exc: BaseException, path: Path) -> InputError:
    """Return the one-line error for a failed write into the output folder at ``path``.

    A full disk (``ENOSPC``, SQLite's "database or disk is full"), a read-only or
    forbidden folder, or a journal that SQLite finds damaged. The journal keeps every task
    committed before the failure, so the message says how to continue.
    """
    text = str(exc)
    errno_ = getattr(exc, "errno", None)
    if errno_ in (errno.ENOSPC, errno.EDQUOT) or "disk is full" in text \
            or "disk quota" in text.lower() or ("disk I/O error" in text and _full(path)):
        return InputError("cannot write: the disk is full; every finished task is kept in "
                          "the journal: free some space and continue with --resume",
                          str(path))
    if errno_ in (errno.EROFS, errno.EACCES, errno.EPERM) or "readonly" in text \
            or "read-only" in text or "unable to open database" in text:
        why = getattr(exc, "strerror", None) or text
        return InputError(f"cannot write the output folder ({why}); choose a writable "
                          "--out", str(path), "--out")
    if isinstance(exc, sqlite3.DatabaseError) and not isinstance(exc, sqlite3.OperationalError):
        return damaged(path, text)
    why = getattr(exc, "strerror", None) or text
    return InputError(f"cannot write ({type(exc).__name__}: {why}); every finished task is "
                      "kept in the journal: fix the cause and continue with --resume",
                      str(path))


def _full(path: Path, room: int = 1 << 20) -> bool:
    """Whether the file system of ``path`` has less than ``room`` bytes free.

    SQLite reports a write that ran out of space in its WAL as "disk I/O error".
    """
    for p in (path, *path.parents):
        try:
            return shutil.disk_usage(p).free < room
        except OSError:
            continue
    return False


def run_command(args: argparse.Namespace) -> int:
    """Run a job (the run form of the command); return the exit status."""
    max_tasks = MAX_TASKS if args.max_tasks is None else args.max_tasks
    if max_tasks < 1:
        raise InputError(f"expected a number of tasks >= 1, got {max_tasks}",
                         where="--max-tasks")
    job = load_job(args.job, max_tasks=max_tasks)
    for note in job.notes:
        print(f"{PROG}: {note}", file=sys.stderr)
    if args.chunk is not None:
        if args.chunk < 1:
            raise InputError(f"expected a number of laps >= 1, got {args.chunk}",
                             where="--chunk")
        job.chunk = args.chunk
    workers = _default_workers() if args.workers is None else args.workers
    if workers < 1:
        raise InputError(f"expected a number of processes >= 1, got {workers}",
                         where="--workers")
    if args.retry_failed and not args.resume:
        raise InputError("--retry-failed needs --resume", where="--retry-failed")
    out = Path(args.out) if args.out else default_out(job.name)
    if args.check:
        n_qss = sum(t.solver == "qss" for t in job.tasks)
        print(f"{job.path}: job {job.name!r}: {len(job.tasks)} tasks ({n_qss} QSS, "
              f"{len(job.tasks) - n_qss} OCP) on {len(job.circuits)} circuit(s), "
              f"{len(job.vehicles)} vehicle(s); output folder {out}")
        return 0
    jpath = journal_path(out)
    if out.exists() and not out.is_dir():
        raise InputError("is not a folder; expected an output folder", str(out), "--out")
    lock = OutputLock(out)
    try:
        lock.acquire()
    except OSError as exc:
        raise write_error(exc, out) from None
    try:
        note = lock.took_over_note()
        if note:
            print(f"{PROG}: {note}", file=sys.stderr)
        try:
            return _run_locked(args, job, out, jpath, workers)
        except (OSError, sqlite3.Error) as exc:
            raise write_error(exc, jpath) from None
    finally:
        lock.release()


def _run_locked(args: argparse.Namespace, job: Job, out: Path, jpath: Path,
                workers: int) -> int:
    """Run the job while holding the output folder's lock."""
    if jpath.exists() and not args.resume:
        jr = Journal(jpath, readonly=True)
        n = jr.count()
        jr.close()
        if n:
            raise InputError(f"a journal with {n} results exists here; pass --resume to "
                             "continue it (finished tasks are skipped) or choose another "
                             "--out", str(jpath), "--out")
    journal = Journal(jpath)
    try:
        journal.mark_dead_runs()  # we hold the lock: a run still "running" was killed
        record = run_record(PROG, args, dict(job.vehicles),
                            {"job": str(job.path), "job_sha256": job.text_sha,
                             "circuits": [c.describe() for c in job.circuits],
                             "tasks": len(job.tasks)})
        write_record(out / RUN_FILE, record)
        skip = journal.finished_keys(("ok",) if args.retry_failed else None)
        keys = {t.key for t in job.tasks}
        other = len(journal.finished_keys() - keys)
        if args.resume and other:
            print(f"{PROG}: note: {other} result(s) in the journal are not tasks of this job "
                  "(other inputs, or older model/solver code); they are kept but not "
                  "reused or exported", file=sys.stderr)
        pending = [t for t in job.tasks if t.key not in skip]
        runner = Runner(job, journal, _backend_factory(args.dask), workers,
                        progress=not args.no_progress)
        run_id = journal.start_run(job.name, str(job.path), job.text_sha,
                                   hybridlap.__version__,
                                   "dask" if args.dask else f"process-pool({workers})",
                                   len(job.tasks), len(job.tasks) - len(pending))
        # run.json is the last run's; each run's own record stays in runs/ (a resume
        # does not lose the arguments and commit of the runs before it)
        state = "interrupted"
        try:
            write_record(out / RUNS_DIR / f"run-{run_id}.json",
                         {**record, "extra": {**record["extra"], "run_id": run_id}})
            st = runner.run(pending)
            state = "interrupted" if st.interrupted else "complete"
        except BaseException:
            state = "failed"
            raise
        finally:
            try:
                journal.end_run(run_id, runner.stats.done, state)
            except (sqlite3.Error, OSError):  # the disk is full: the run log is not vital
                if state != "failed":
                    raise
        rate = st.done / st.wall_time if st.wall_time > 0 else 0.0
        print(f"{job.name}: {st.total} tasks: {st.skipped} already in the journal, "
              f"{st.done} run ({st.ok} ok, {st.failed} failed, {st.crashed} crashed) in "
              f"{st.wall_time:.1f} s ({rate:.1f} tasks/s); journal: {jpath}")
        if args.export:
            path = export_table(journal, job, out, args.export)
            print(f"table: {path}")
        if st.interrupted:
            left = st.total - st.skipped - st.done
            print(f"interrupted: {left} task(s) left; continue with --resume",
                  file=sys.stderr)
            return 130
        return 0
    finally:
        journal.close()


def _fmt(v: Any, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def status_command(args: argparse.Namespace) -> int:
    """Print a journal's summary (the ``status`` form); return the exit status."""
    p = Path(args.journal)
    if p.is_dir():
        p = journal_path(p)
    jr = Journal(p, readonly=True)
    try:
        s = jr.summary()
    except sqlite3.DatabaseError as exc:
        raise damaged(p, str(exc)) from None
    finally:
        jr.close()
    for r in s["runs"]:  # a run that ended without logging its end: killed
        if r["state"] == "running" and (r is not s["runs"][-1] or not is_held(p.parent)):
            r["state"] = "killed"
    if args.json:
        print(json.dumps(s, indent=2, default=str))
        return 0
    st = s["by_status"]
    counts = "  ".join(f"{k} {v}" for k, v in st.items())
    print(f"journal: {s['journal']}")
    print(f"tasks: {s['total']}  {counts}")
    for r in s["by_job"]:
        print(f"  job {r['job']} / {r['solver']}: {r['status']} {r['n']}")
    if s["runs"]:
        last = s["runs"][-1]
        state = last["state"]
        if state == "killed":
            state = "killed (it ended without logging its end; --resume continues it)"
        print(f"runs: {len(s['runs'])} (last: {state}, {last['done']} task(s) logged, "
              f"{last['executor']}); worker time {s['worker_time_s']:.1f} s")
    if s["best"]:
        print("best lap per circuit:")
        print(f"  {'circuit':<24} {'solver':<6} {'lap (s)':>9} {'final dr.':>9} "
              f"{'motor r.':>8}  vehicle  [ok laps]")
        for b in s["best"]:
            print(f"  {b['circuit']:<24} {b['solver']:<6} {_fmt(b['lap_time'], '9.3f')} "
                  f"{_fmt(b['final_drive'], '9.3f')} {_fmt(b['motor_ratio'], '8.3f')}  "
                  f"{b['vehicle']}  [{b['ok']}]")
    else:
        print("best lap per circuit: none (no successful lap yet)")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run a batch job, or ``status JOURNAL``; return the exit status.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments (default ``sys.argv[1:]``).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if argv and argv[0] == "status":
            return status_command(_status_parser().parse_args(argv[1:]))
        return run_command(_run_parser().parse_args(argv))
    except InputError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except sqlite3.DatabaseError as exc:  # a journal read outside the commands' own checks
        print(f"{PROG}: error: journal: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except SystemExit as exc:  # argparse: --help or a usage error
        return exc.code if isinstance(exc.code, int) else 2


if __name__ == "__main__":
    sys.exit(main())
