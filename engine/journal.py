"""The batch journal: a SQLite database (WAL mode), one transaction per finished task.

The ``tasks`` table has one row per task key (``PRIMARY KEY``), so a result is never
stored twice. A row is written in a single transaction when the task finishes, so a run
killed at any moment (``kill -9``) keeps every committed row and loses only tasks that
were still running; a re-run skips the keys already present. ``synchronous = NORMAL``
in WAL mode is durable against a killed process; only an OS crash or power cut can lose
the last few commits (which are then simply re-run).
"""

from __future__ import annotations

import json
import math
import os
import sqlite3
import time
from pathlib import Path
from typing import Any

SCHEMA_VERSION = 1


def _input_error() -> type:
    from hybridlap import InputError

    return InputError


def damaged(path: str | Path, detail: str) -> Exception:
    """Return the one-line error for a journal SQLite cannot read or finds corrupted."""
    return _input_error()(
        f"the journal is damaged ({detail}); it cannot be trusted to resume or export. "
        "Move it aside and run again into a new --out, or restore a copy", str(path))

#: the ``tasks`` table: column -> (SQL type, meaning)
COLUMNS: dict[str, tuple[str, str]] = {
    "key": ("TEXT PRIMARY KEY", "SHA-256 of the task's fully resolved inputs"),
    "job": ("TEXT", "job name"),
    "solver": ("TEXT", "qss or ocp"),
    "vehicle": ("TEXT", "vehicle label"),
    "circuit": ("TEXT", "circuit label"),
    "params": ("TEXT", "grid values of this task (JSON, dotted paths, file units)"),
    "status": ("TEXT", "ok, failed (raised or solver success False) or crashed"),
    "success": ("INTEGER", "the solver's success flag (0/1)"),
    "lap_time": ("REAL", "lap time (s); NULL unless ok"),
    "solver_status": ("TEXT", "the solver's status (or 'exception', 'crashed')"),
    "message": ("TEXT", "the solver's message or the error"),
    "final_drive": ("REAL", "final drive of the result (-; optimized if free)"),
    "motor_ratio": ("REAL", "motor reduction of the result (-; optimized if free)"),
    "top_speed": ("REAL", "highest speed on the lap (m/s)"),
    "min_speed": ("REAL", "lowest speed on the lap (m/s)"),
    "iterations": ("INTEGER", "solver iterations (OCP)"),
    "solve_time": ("REAL", "time in the solver call (s)"),
    "wall_time": ("REAL", "worker time for the task incl. setup (s)"),
    "cpu_time": ("REAL", "CPU time of the worker process for the task (s)"),
    "started_at": ("REAL", "start, Unix time (s)"),
    "finished_at": ("REAL", "end, Unix time (s)"),
    "worker": ("TEXT", "host:pid of the worker"),
    "attempts": ("INTEGER", "times the task was started (crash retries count)"),
    "error": ("TEXT", "traceback of an exception"),
    "outputs": ("TEXT", "the result's summary (JSON)"),
    "inputs": ("TEXT", "fully resolved inputs (JSON): vehicle, circuit, solver, options"),
}

#: SI units of the journal's numeric columns; the export (``results.csv``/``.parquet``)
#: names them with :func:`hybridlap.result.file_column` (``lap_time_s``, ``top_speed_mps``)
UNITS: dict[str, str] = {
    "lap_time": "s", "final_drive": "-", "motor_ratio": "-", "top_speed": "m/s",
    "min_speed": "m/s", "solve_time": "s", "wall_time": "s", "cpu_time": "s",
    "started_at": "s", "finished_at": "s",
}


def export_frame(frame: Any) -> Any:
    """Return a :meth:`Journal.frame` table with file columns (unit in every header).

    Parameters
    ----------
    frame : pandas.DataFrame
        The journal's table (SI values, journal column names).

    Returns
    -------
    pandas.DataFrame
        The same rows, numeric columns renamed and scaled by
        :func:`hybridlap.result.file_column` (``lap_time`` -> ``lap_time_s``, ...); the
        grid columns (dotted paths, in the job file's units) are unchanged.
    """
    from hybridlap.result import file_column

    out = frame.copy()
    names = {}
    for col, unit in UNITS.items():
        if col in out.columns:
            name, _, scale = file_column(col, unit)
            if scale != 1.0:
                out[col] = out[col] * scale
            names[col] = name
    return out.rename(columns=names)


_INSERT_COLS = [c for c in COLUMNS]
_UPSERT = (
    f"INSERT INTO tasks ({', '.join(_INSERT_COLS)}) VALUES "
    f"({', '.join('?' for _ in _INSERT_COLS)}) "
    "ON CONFLICT(key) DO UPDATE SET "
    + ", ".join(f"{c} = excluded.{c}" for c in _INSERT_COLS if c not in ("key", "attempts"))
    + ", attempts = tasks.attempts + excluded.attempts WHERE tasks.status != 'ok'"
)


def _finite(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


class Journal:
    """A batch journal at ``path`` (created if absent).

    Parameters
    ----------
    path : str or Path
        The SQLite file (``journal.sqlite`` in the output directory).
    readonly : bool
        Open an existing journal for reading only (``status``).
    check : bool
        Run SQLite's ``quick_check`` on an existing journal and raise the one-line
        :func:`damaged` error if it fails.
    """

    def __init__(self, path: str | Path, readonly: bool = False, check: bool = True):
        self.path = Path(path)
        if readonly:
            if self.path.is_dir() or not self.path.exists():
                raise _input_error()("no such journal file", str(self.path))
            self.conn = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True, timeout=30.0)
            try:
                self.conn.execute("SELECT count(*) FROM tasks").fetchone()
            except sqlite3.DatabaseError as exc:
                self.close()
                if "no such table" in str(exc):
                    raise _input_error()(f"not a batch journal ({exc})", str(self.path)) \
                        from None
                raise damaged(self.path, str(exc)) from None
            if check:
                self._check()
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        existed = self.path.exists() and self.path.stat().st_size > 0
        self.conn = sqlite3.connect(str(self.path), timeout=30.0, isolation_level=None)
        if existed and check:
            self._check()
        self._create()

    def _check(self) -> None:
        """Raise the one-line :func:`damaged` error unless SQLite's quick_check passes."""
        try:
            rows = self.conn.execute("PRAGMA quick_check(5)").fetchall()
            bad = [str(r[0]) for r in rows if r and r[0] != "ok"]
            tables = {r[0] for r in self.conn.execute(
                "SELECT name FROM sqlite_master WHERE type = 'table'")} if not bad else set()
        except sqlite3.DatabaseError as exc:
            bad = [str(exc)]
        if bad:
            self.close()
            text = " ".join("; ".join(bad).split())  # one line
            raise damaged(self.path, f"SQLite quick_check: {text[:200]}")
        if tables and "tasks" not in tables:  # none: a journal whose creation failed
            self.close()
            raise _input_error()("not a batch journal (an SQLite file without a tasks "
                                 "table)", str(self.path))

    def _create(self) -> None:
        """Set WAL mode and create the tables if absent."""
        self.conn.execute("PRAGMA journal_mode=WAL")
        self.conn.execute("PRAGMA synchronous=NORMAL")
        cols = ",\n  ".join(f"{c} {t}" for c, (t, _) in COLUMNS.items())
        with self.conn:
            self.conn.execute("BEGIN")
            self.conn.execute(f"CREATE TABLE IF NOT EXISTS tasks (\n  {cols}\n)")
            self.conn.execute("CREATE TABLE IF NOT EXISTS meta (name TEXT PRIMARY KEY, "
                              "value TEXT)")
            self.conn.execute("CREATE TABLE IF NOT EXISTS runs (id INTEGER PRIMARY KEY, "
                              "job TEXT, job_file TEXT, job_sha TEXT, version TEXT, "
                              "executor TEXT, started_at REAL, finished_at REAL, "
                              "tasks INTEGER, skipped INTEGER, done INTEGER, state TEXT)")
            self.conn.execute("INSERT OR IGNORE INTO meta VALUES ('schema', ?)",
                              (str(SCHEMA_VERSION),))
            self.conn.execute("INSERT OR IGNORE INTO meta VALUES ('created_at', ?)",
                              (str(time.time()),))

    # ------------------------------------------------------------------ writing
    def record(self, row: dict[str, Any]) -> None:
        """Store one finished task in its own transaction (an ``ok`` row is never replaced).

        Parameters
        ----------
        row : dict
            Column values (see :data:`COLUMNS`); missing columns are NULL, ``attempts``
            defaults to 1.
        """
        vals = []
        for c in _INSERT_COLS:
            v = row.get(c)
            if c == "attempts" and v is None:
                v = 1
            if c == "success" and v is not None:
                v = int(bool(v))
            if isinstance(v, dict | list):
                v = json.dumps(v, default=str)
            vals.append(_finite(v))
        self.conn.execute("BEGIN IMMEDIATE")
        try:
            self.conn.execute(_UPSERT, vals)
        except BaseException:
            self.conn.execute("ROLLBACK")
            raise
        self.conn.execute("COMMIT")

    def start_run(self, job: str, job_file: str, job_sha: str, version: str, executor: str,
                  tasks: int, skipped: int) -> int:
        """Log the start of a run; return its id.

        Parameters
        ----------
        job : str
            Job name.
        job_file : str
            Path of the job file.
        job_sha : str
            SHA-256 (hex) of the job file's text.
        version : str
            ``hybridlap.__version__``.
        executor : str
            What runs the tasks, e.g. ``"process-pool(2)"`` or ``"dask"``.
        tasks : int
            Tasks of the job.
        skipped : int
            Tasks skipped as already in the journal.
        """
        with self.conn:
            cur = self.conn.execute(
                "INSERT INTO runs (job, job_file, job_sha, version, executor, started_at, "
                "tasks, skipped, done, state) VALUES (?, ?, ?, ?, ?, ?, ?, ?, 0, 'running')",
                (job, job_file, job_sha, version, executor, time.time(), tasks, skipped))
        return int(cur.lastrowid)

    def mark_dead_runs(self) -> int:
        """Mark runs logged as running as ``killed``; return how many (call under the lock).

        A run that holds the folder's lock ends its row; one still ``running`` when the
        lock is free again was killed (SIGKILL, a power cut) before it could.
        """
        with self.conn:
            cur = self.conn.execute("UPDATE runs SET state = 'killed' WHERE state = 'running'")
        return int(cur.rowcount)

    def end_run(self, run_id: int, done: int, state: str) -> None:
        """Log the end of a run.

        Parameters
        ----------
        run_id : int
            The id :meth:`start_run` returned.
        done : int
            Tasks finished in this run.
        state : str
            ``"complete"``, ``"interrupted"`` or ``"failed"``.
        """
        with self.conn:
            self.conn.execute("UPDATE runs SET finished_at = ?, done = ?, state = ? "
                              "WHERE id = ?", (time.time(), done, state, run_id))

    # ------------------------------------------------------------------ reading
    def finished_keys(self, statuses: tuple[str, ...] | None = None) -> set[str]:
        """Return the task keys already in the journal.

        Parameters
        ----------
        statuses : tuple of str, optional
            Only keys with one of these statuses (e.g. ``("ok",)``); all keys if None.
        """
        if statuses is None:
            rows = self.conn.execute("SELECT key FROM tasks")
        else:
            q = ", ".join("?" for _ in statuses)
            rows = self.conn.execute(f"SELECT key FROM tasks WHERE status IN ({q})",
                                     statuses)
        return {r[0] for r in rows}

    def count(self) -> int:
        """Return the number of rows."""
        return int(self.conn.execute("SELECT count(*) FROM tasks").fetchone()[0])

    def frame(self, keys: set[str] | None = None, with_json: bool = True) -> Any:
        """Return the results table as a pandas DataFrame, sorted by key.

        The grid values (``params``) are also expanded into one column per dotted path.

        Parameters
        ----------
        keys : set of str, optional
            Only these tasks (e.g. the current job's).
        with_json : bool
            Keep the ``inputs`` and ``outputs`` JSON columns.
        """
        import pandas as pd

        cols = [c for c in COLUMNS if with_json or c not in ("inputs", "outputs")]
        df = pd.read_sql_query(f"SELECT {', '.join(cols)} FROM tasks ORDER BY key",
                               self.conn)
        if keys is not None:
            df = df[df["key"].isin(keys)].reset_index(drop=True)
        params = [json.loads(p) if p else {} for p in df["params"]]
        names = list(dict.fromkeys(k for p in params for k in p))
        for n in names:
            df[n] = [p.get(n) for p in params]
        return df

    def summary(self) -> dict[str, Any]:
        """Totals per status and job, and the best lap per circuit (and solver)."""
        c = self.conn
        by_status = dict(c.execute("SELECT status, count(*) FROM tasks GROUP BY status "
                                   "ORDER BY status").fetchall())
        by_job = [dict(zip(("job", "solver", "status", "n"), r, strict=True)) for r in
                  c.execute("SELECT job, solver, status, count(*) FROM tasks "
                            "GROUP BY job, solver, status ORDER BY job, solver, status")]
        best = []
        groups = c.execute("SELECT circuit, solver, count(*) FROM tasks WHERE status = 'ok' "
                           "AND lap_time IS NOT NULL GROUP BY circuit, solver "
                           "ORDER BY circuit, solver").fetchall()
        for circ, solver, n_ok in groups:
            veh, lap, fd, mr, params = c.execute(
                "SELECT vehicle, lap_time, final_drive, motor_ratio, params FROM tasks "
                "WHERE circuit = ? AND solver = ? AND status = 'ok' AND lap_time IS NOT NULL "
                "ORDER BY lap_time, final_drive, motor_ratio, key LIMIT 1",
                (circ, solver)).fetchone()
            best.append({"circuit": circ, "solver": solver, "vehicle": veh, "lap_time": lap,
                         "final_drive": fd, "motor_ratio": mr,
                         "params": json.loads(params) if params else {}, "ok": n_ok})
        times = c.execute("SELECT sum(wall_time), min(started_at), max(finished_at) "
                          "FROM tasks").fetchone()
        runs = [dict(zip(("id", "job", "executor", "started_at", "finished_at", "tasks",
                          "skipped", "done", "state"), r, strict=True)) for r in
                c.execute("SELECT id, job, executor, started_at, finished_at, tasks, "
                          "skipped, done, state FROM runs ORDER BY id")]
        return {"journal": str(self.path), "total": sum(by_status.values()),
                "by_status": by_status, "by_job": by_job, "best": best,
                "worker_time_s": times[0] or 0.0, "first_start": times[1],
                "last_finish": times[2], "runs": runs}

    def close(self) -> None:
        """Close the connection (checkpointing the WAL)."""
        try:
            self.conn.close()
        except sqlite3.Error:  # pragma: no cover
            pass


def journal_path(out_dir: str | Path) -> Path:
    """Return the journal file of an output directory.

    Parameters
    ----------
    out_dir : str or Path
        The batch output directory.
    """
    return Path(out_dir) / "journal.sqlite"


def pid_alive(pid: int) -> bool:
    """Whether a process with this id exists (Unix)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # pragma: no cover
        return True
    return True
