"""A process pool for a study's own calls, with the engine's worker set-up.

The batch :class:`~hybridlap.engine.Runner` runs job files through a journal; a study that
needs a few long calls in parallel (the gear study's OCP solves, run while its figures are
drawn) uses :class:`CallPool`, so that every parallel run in hybridlap starts its workers
the same way: spawned, one BLAS thread each, ending with their parent, ignoring Ctrl-C
(the parent handles it).
"""

from __future__ import annotations

import importlib
import multiprocessing as mp
import os
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from typing import Any

from .worker import setup_worker

__all__ = ["CallPool"]


def _call(module: str, name: str, args: tuple, kwargs: dict[str, Any]) -> Any:
    """Run ``module.name(*args, **kwargs)`` in a worker (found by its import name)."""
    return getattr(importlib.import_module(module), name)(*args, **kwargs)


class CallPool:
    """Run module-level functions in ``workers`` spawned processes, or inline.

    Parameters
    ----------
    workers : int
        Worker processes; 1 or fewer runs each call in this process, when its result is
        asked for (so a single-core run needs no pool at all).

    Examples
    --------
    >>> pool = CallPool(2)                                  # doctest: +SKIP
    >>> fut = pool.submit(math.hypot, 3.0, 4.0)             # doctest: +SKIP
    >>> fut.result()                                        # doctest: +SKIP
    5.0
    """

    def __init__(self, workers: int):
        self.workers = int(workers)
        self._pool: ProcessPoolExecutor | None = None

    def submit(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Future:
        """Submit ``fn(*args, **kwargs)``; return a future of its result.

        Parameters
        ----------
        fn : callable
            A module-level function. Workers import it by its module's name, never
            ``__main__``, so that it is found under ``python -m`` too.
        *args, **kwargs
            Its arguments (picklable).

        Returns
        -------
        concurrent.futures.Future
            Its result, or the exception it raised.
        """
        module = fn.__module__
        if module == "__main__":
            raise ValueError(f"{fn.__name__} is defined in __main__: give it a module")
        if self.workers <= 1:
            fut: Future = Future()
            try:
                fut.set_result(fn(*args, **kwargs))
            except Exception as exc:  # noqa: BLE001 - handed to the caller
                fut.set_exception(exc)
            return fut
        if self._pool is None:
            self._pool = ProcessPoolExecutor(self.workers, mp_context=mp.get_context("spawn"),
                                             initializer=setup_worker,
                                             initargs=(os.getpid(), None))
        return self._pool.submit(_call, module, fn.__name__, args, kwargs)

    def close(self, cancel: bool = False) -> None:
        """Shut the workers down.

        Parameters
        ----------
        cancel : bool
            Drop the calls not yet started (after an error or Ctrl-C).
        """
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=cancel)
            self._pool = None

    def __enter__(self) -> CallPool:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close(cancel=exc[0] is not None)
