"""The gear-ratio search: a QSS grid's best point refined by a dense grid and a polish."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from hybridlap import Track, Vehicle

from .solver import sweep

__all__ = ["RatioOptimum", "optimize_ratios"]


@dataclass
class RatioOptimum:
    """The best gearing found on one circuit in one start mode.

    Attributes
    ----------
    success : bool
        False if no grid point completes the lap.
    final_drive, motor_ratio, lap_time : float
        The refined optimum (-, -, s).
    grid_final_drive, grid_motor_ratio, grid_lap_time : float
        The best grid point (-, -, s).
    method : str
        Which stage gave the refined optimum (``grid``, ``dense``, ``nelder-mead``,
        ``bounded-brent``).
    note : str
        Anything to know (the fallback to the grid point, a bound reached).
    at_bound : str
        Which range bounds the optimum sits on (``final_drive=min`` ...), else empty.
    evaluations : int
        Laps run by the refinement (-).
    """

    success: bool
    final_drive: float = math.nan
    motor_ratio: float = math.nan
    lap_time: float = math.nan
    grid_final_drive: float = math.nan
    grid_motor_ratio: float = math.nan
    grid_lap_time: float = math.nan
    method: str = ""
    note: str = ""
    at_bound: str = ""
    evaluations: int = 0


def _bracket(values: np.ndarray, i: int) -> tuple[float, float]:
    return float(values[max(i - 1, 0)]), float(values[min(i + 1, values.size - 1)])


def optimize_ratios(veh: Vehicle, track: Track, fds: Any, mrs: Any,
                    grid: np.ndarray | None = None, start: str = "flying",
                    n_dense: int = 11) -> RatioOptimum:
    """Refine the best grid point: a dense grid over its neighbour cells, then a polish.

    The polish is Nelder-Mead (bounded to the neighbour cells) in 2-D, or bounded Brent
    (``minimize_scalar``) when one ratio is fixed. The result is the best of the grid
    point, the dense grid and the polish, so it is never worse than any grid point; if
    the refinement finds nothing better the grid point is kept and ``note`` says so.

    Parameters
    ----------
    veh : Vehicle
        The car; its own final drive and motor reduction are replaced.
    track : Track
        The circuit.
    fds, mrs : array_like
        The grid axes: final drives and motor reductions (-), increasing.
    grid : ndarray, shape (len(fds), len(mrs)), optional
        Lap times (s) on the grid, NaN where infeasible; swept with :func:`sweep` if
        omitted.
    start : str
        The start mode, as :func:`hybridlap.qss.solve`.
    n_dense : int
        Dense points per free axis across the neighbour cells.

    Returns
    -------
    RatioOptimum
        The refined optimum, never slower than the best grid point.
    """
    from scipy.optimize import minimize, minimize_scalar

    fds = np.atleast_1d(np.asarray(fds, dtype=float))
    mrs = np.atleast_1d(np.asarray(mrs, dtype=float))
    if grid is None:
        grid = sweep(veh, track, fds, mrs, start=start)
    if not np.any(np.isfinite(grid)):
        return RatioOptimum(False, note="no grid point completes the lap")
    i, j = np.unravel_index(int(np.nanargmin(grid)), grid.shape)
    g_fd, g_mr, g_t = float(fds[i]), float(mrs[j]), float(grid[i, j])
    (fd_lo, fd_hi), (mr_lo, mr_hi) = _bracket(fds, i), _bracket(mrs, j)
    free_fd, free_mr = fd_hi > fd_lo, mr_hi > mr_lo
    evals = 0

    def f(fd: float, mr: float) -> float:
        nonlocal evals
        evals += 1
        t = float(sweep(veh, track, [fd], [mr], start=start)[0, 0])
        return t if math.isfinite(t) else math.inf

    best = (g_t, g_fd, g_mr, "grid")
    if free_fd or free_mr:
        dfd = np.linspace(fd_lo, fd_hi, n_dense) if free_fd else np.array([g_fd])
        dmr = np.linspace(mr_lo, mr_hi, n_dense) if free_mr else np.array([g_mr])
        dense = sweep(veh, track, dfd, dmr, start=start)
        evals += dense.size
        if np.any(np.isfinite(dense)):
            a, b = np.unravel_index(int(np.nanargmin(dense)), dense.shape)
            if dense[a, b] < best[0]:
                best = (float(dense[a, b]), float(dfd[a]), float(dmr[b]), "dense")
        x0 = (best[1], best[2])
        if free_fd and free_mr:
            h_fd, h_mr = (fd_hi - fd_lo) / (n_dense - 1), (mr_hi - mr_lo) / (n_dense - 1)
            simplex = np.array([x0, (min(x0[0] + h_fd, fd_hi), x0[1]),
                                (x0[0], min(x0[1] + h_mr, mr_hi))])
            if np.allclose(simplex[1], simplex[0]):
                simplex[1, 0] = max(x0[0] - h_fd, fd_lo)
            if np.allclose(simplex[2], simplex[0]):
                simplex[2, 1] = max(x0[1] - h_mr, mr_lo)
            res = minimize(lambda x: f(x[0], x[1]), np.array(x0), method="Nelder-Mead",
                           bounds=[(fd_lo, fd_hi), (mr_lo, mr_hi)],
                           options={"initial_simplex": simplex, "xatol": 1e-4,
                                    "fatol": 1e-7, "maxfev": 400})
            cand = (float(res.fun), float(res.x[0]), float(res.x[1]), "nelder-mead")
        else:
            if free_fd:
                res = minimize_scalar(lambda x: f(x, g_mr), bounds=(fd_lo, fd_hi),
                                      method="bounded", options={"xatol": 1e-5})
                cand = (float(res.fun), float(res.x), g_mr, "bounded-brent")
            else:
                res = minimize_scalar(lambda x: f(g_fd, x), bounds=(mr_lo, mr_hi),
                                      method="bounded", options={"xatol": 1e-5})
                cand = (float(res.fun), g_fd, float(res.x), "bounded-brent")
        if cand[0] < best[0]:
            best = cand
    t, fd, mr, method = best
    grid_min = float(np.nanmin(grid))
    note = ""
    if not t <= grid_min:  # cannot happen (the grid point is a candidate); checked anyway
        t, fd, mr, method = g_t, g_fd, g_mr, "grid"
        note = "refinement worse than the grid: grid point kept"
    elif method == "grid":
        note = "refinement found nothing better: grid point kept"
    bounds = []
    for name, x, ax in (("final_drive", fd, fds), ("motor_ratio", mr, mrs)):
        if ax.size > 1 and math.isclose(x, ax[0], rel_tol=1e-6):
            bounds.append(f"{name}=min")
        elif ax.size > 1 and math.isclose(x, ax[-1], rel_tol=1e-6):
            bounds.append(f"{name}=max")
    if bounds:
        note = "; ".join(filter(None, [note, "at the edge of the swept range"]))
    return RatioOptimum(True, fd, mr, t, g_fd, g_mr, g_t, method, note, " ".join(bounds), evals)
