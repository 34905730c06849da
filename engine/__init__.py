"""The batch engine: job files, the task journal, worker processes and backends.

Layer: above the solvers (:mod:`hybridlap.qss`, :mod:`hybridlap.ocp`), below the studies and
the command line. Every parallel run in hybridlap goes through :class:`Runner`.
"""

from .job import Job, Task, load_job
from .journal import Journal, journal_path
from .pool import CallPool
from .runner import DaskBackend, PoolBackend, Runner, RunStats

__all__ = ["CallPool", "DaskBackend", "Job", "Journal", "PoolBackend", "RunStats", "Runner", "Task",
           "journal_path", "load_job"]
