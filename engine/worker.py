"""Worker side of the batch runner: process set-up and the task functions.

The functions here run in worker processes (a spawn ``ProcessPoolExecutor`` or a Dask
worker) and are pickled by reference, so they live in this importable module, not in
``studies.batch`` (which runs as ``__main__``).

Set-up (once per process, :func:`setup_worker`):

- BLAS/OpenMP/numba threads pinned to 1 (the variables are also set in the parent's
  environment before the pool starts, so they apply before numpy loads in a spawned
  worker; threadpoolctl, if installed, covers already-loaded libraries on Dask);
- SIGINT ignored (the parent handles Ctrl-C and stops the pool);
- the worker dies with its parent: ``PR_SET_PDEATHSIG`` on Linux plus a watchdog
  thread that checks ``os.getppid()``.

Each OCP worker re-uses the problems :func:`ocp.solve` builds (its cache is keyed by the
vehicle's structure, mesh size, lap type, transcription and options, not by the ratios),
so a worker builds one problem per structure and re-solves it for each task.
"""

from __future__ import annotations

import ctypes
import json
import math
import os
import signal
import socket
import sys
import threading
import time
import traceback
from typing import Any

from hybridlap.options import finite_or_none as _num

THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
               "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS", "NUMBA_NUM_THREADS",
               "BLIS_NUM_THREADS")
#: test-only hook: seconds each task sleeps before solving (to interrupt a run mid-way)
DELAY_VAR = "HYBRIDLAP_BATCH_TASK_DELAY"

_STATE: dict[str, Any] = {"ready": False, "notify": None, "ident": ""}


def pin_threads_env(env: dict[str, str] | None = None) -> dict[str, str | None]:
    """Set the thread-count variables to 1 in ``env`` (default ``os.environ``).

    Returns
    -------
    dict
        The previous values (None where unset), to restore later.
    """
    env = os.environ if env is None else env
    old = {k: env.get(k) for k in THREAD_VARS}
    for k in THREAD_VARS:
        env[k] = "1"
    return old


def _die_with_parent(parent_pid: int) -> None:
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL("libc.so.6", use_errno=True)
            libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):  # pragma: no cover
            pass
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)

    def watch() -> None:  # portable fallback (and for C calls that hold the GIL, prctl)
        while True:
            time.sleep(1.0)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=watch, name="hybridlap-parent-watch", daemon=True).start()


def setup_worker(parent_pid: int | None = None, notify: Any = None) -> None:
    """Prepare this process to run tasks (idempotent; the pool's initializer).

    Parameters
    ----------
    parent_pid : int, optional
        Exit when this process dies (process pool only).
    notify : multiprocessing queue, optional
        Receives ``(pid, key)`` when a task starts, so the parent can tell which task
        was running in a worker that crashed.
    """
    if parent_pid is not None:
        _die_with_parent(parent_pid)
        try:
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        except ValueError:  # pragma: no cover - not the main thread
            pass
    if notify is not None:
        _STATE["notify"] = notify
    if _STATE["ready"]:
        return
    import multiprocessing

    if multiprocessing.parent_process() is not None:  # a worker, not an in-process call
        pin_threads_env()
        try:
            from threadpoolctl import threadpool_limits

            threadpool_limits(1)
        except Exception:  # noqa: BLE001 - optional
            pass
    _STATE["ident"] = f"{socket.gethostname()}:{os.getpid()}"
    _STATE["ready"] = True




def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, bool) or obj is None or isinstance(obj, str):
        return obj
    if isinstance(obj, int):
        return obj
    f = _num(obj)
    if f is not None or isinstance(obj, float):
        return f
    return str(obj)


def _outputs(res: Any, vehicle: Any, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Return the journal columns of a LapResult (``extra`` goes into ``outputs``)."""
    fd = res.params.get("final_drive", vehicle.driveline.final_drive)
    mr = res.params.get("motor_ratio", vehicle.driveline.motor_ratio)
    it = res.stats.get("iterations")
    return {
        "status": "ok" if res.success else "failed",
        "success": bool(res.success),
        "lap_time": _num(res.lap_time) if res.success else None,
        "solver_status": str(res.status),
        "message": str(res.message),
        "final_drive": _num(fd),
        "motor_ratio": _num(mr),
        "top_speed": _num(res.top_speed) if res.success else None,
        "min_speed": _num(res.min_speed) if res.success else None,
        "iterations": int(it) if isinstance(it, int | float) and math.isfinite(it) else None,
        "solve_time": _num(res.stats.get("solve_time_s")),
        "outputs": json.dumps(_jsonable({**res.summary(), **(extra or {})}), sort_keys=True),
    }


def _error_outputs(exc: BaseException) -> dict[str, Any]:
    return {"status": "failed", "success": False, "lap_time": None,
            "solver_status": "exception", "message": f"{type(exc).__name__}: {exc}",
            "error": traceback.format_exc()}


def _delay() -> None:
    d = os.environ.get(DELAY_VAR)
    if d:
        try:
            time.sleep(float(d))
        except ValueError:
            pass


def run_chunk(chunk: dict[str, Any]) -> list[dict[str, Any]]:
    """Run a chunk of tasks that share one solver, circuit and options.

    Parameters
    ----------
    chunk : dict
        ``solver``, ``options``, ``track`` (on its mesh if ``mesh_ds`` is set), ``digest``
        and ``items``, a list of ``(key, vehicle)``.

    Returns
    -------
    list of dict
        One journal row (outputs and timings) per task, with its ``key``, the
        worker's ``version`` of hybridlap and its ``code`` hash
        (:func:`hybridlap.engine.job.code_version`). A task that raises or whose solver fails
        gives a ``failed`` row; nothing is lost.
    """
    setup_worker()
    import hybridlap

    from .job import code_version

    version = hybridlap.__version__
    code = code_version()
    solver = chunk["solver"]
    opts = chunk["options"]
    notify = _STATE["notify"]
    pid = os.getpid()
    out = []
    track = chunk["track"]  # already on its mesh when the job gives a spacing
    if chunk.get("mesh_ds") is not None and solver == "ocp":
        opts = {**opts, "ds": None}
    for key, vehicle in chunk["items"]:
        if notify is not None:
            notify.put((pid, key))
        t0, w0, c0 = time.time(), time.perf_counter(), time.process_time()
        try:
            _delay()
            if solver == "qss":
                row = _outputs(_solve_qss(vehicle, track, opts), vehicle)
            else:
                res = _solve_ocp(vehicle, track, opts)
                row = _outputs(res, vehicle, {"batch_ocp_problems": ocp_cache_size()})
        except Exception as exc:  # noqa: BLE001 - recorded as a failed task
            row = _error_outputs(exc)
        row.update(key=key, started_at=t0, finished_at=time.time(),
                   wall_time=time.perf_counter() - w0, cpu_time=time.process_time() - c0,
                   worker=_STATE["ident"],
                   version=version, code=code)
        out.append(row)
    return out


def _solve_qss(vehicle: Any, track: Any, opts: dict[str, Any]) -> Any:
    from hybridlap import qss

    return qss.solve(vehicle, track, start=opts["start"], v0=opts.get("v0"))


# ------------------------------------------------------------------------------ OCP
def _ocp_kwargs(opts: dict[str, Any]) -> dict[str, Any]:
    from hybridlap import ocp

    kw = dict(opts)
    if isinstance(kw.get("options"), dict):
        kw["options"] = ocp.SolverOptions.from_dict(kw["options"], "[ocp] options")
    if isinstance(kw.get("free"), list):
        kw["free"] = tuple(kw["free"])
    if isinstance(kw.get("bounds"), dict):
        kw["bounds"] = {k: tuple(v) for k, v in kw["bounds"].items()}
    return kw


def _solve_ocp(vehicle: Any, track: Any, opts: dict[str, Any]) -> Any:
    """Solve one OCP task with ``ocp.solve`` (which re-uses this worker's built problems)."""
    from hybridlap import ocp

    return ocp.solve(vehicle, track, **_ocp_kwargs(opts))


def ocp_cache_size() -> int:
    """Return the number of OCP problems built (and kept) in this worker."""
    from hybridlap import ocp

    return len(ocp.PROBLEMS)
