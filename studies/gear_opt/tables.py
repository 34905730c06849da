"""The gear study's CSV tables: rows built from a :class:`Study`."""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from hybridlap.qss.optimize import RatioOptimum as Optimum
from hybridlap.qss.optimize import optimize_ratios

import hybridlap
from hybridlap import qss

from .config import RACING_LINE_FIGURE, RACING_LINE_TRAJECTORY
from .study import SINGLE_MOTOR_RATIO, OCPCase, Study, geared, gearing_limits, modes_for


def _num(x: Any) -> Any:
    """CSV cell: floats at full precision (they round-trip), empty for NaN."""
    if isinstance(x, float | np.floating):
        return "" if not math.isfinite(float(x)) else repr(float(x))
    return x


def _write_csv(path: Path, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for r in rows:
            w.writerow([_num(x) for x in r])


def grid_rows(study: Study) -> list[tuple[Any, ...]]:
    """Rows of ``grid.csv``: circuit, mode, final_drive, motor_ratio, lap_time_s, success."""
    rows = []
    for c in study.cases:
        for i, fd in enumerate(study.final_drives):
            for j, mr in enumerate(study.motor_ratios[:c.grid.shape[1]]):
                t = float(c.grid[i, j])
                rows.append((c.track.name, c.mode, float(fd), float(mr), t, math.isfinite(t)))
    return rows


OPTIMUM_COLUMNS = (
    "circuit", "mode", "length_m", "closed", "solver", "grid_final_drive",
    "grid_motor_ratio", "grid_lap_time_s", "final_drive", "motor_ratio", "lap_time_s",
    "refine_method", "refine_evaluations", "at_bound", "note", "top_speed_mps",
    "mean_speed_mps", "v_top_gearing_mps", "speed_limit", "success", "status", "warm_start",
    "ocp_ds_m", "ocp_points", "ocp_iterations", "ocp_solve_time_s", "ocp_solves",
    "qss_grid_same_mesh_lap_time_s")


def _at_bound(fd: float, mr: float, fds: np.ndarray, mrs: np.ndarray,
              rel: float = 1e-6) -> str:
    out = []
    for name, x, ax in (("final_drive", fd, fds), ("motor_ratio", mr, mrs)):
        if ax.size > 1 and math.isclose(x, ax[0], rel_tol=rel):
            out.append(f"{name}=min")
        elif ax.size > 1 and math.isclose(x, ax[-1], rel_tol=rel):
            out.append(f"{name}=max")
    return " ".join(out)


def _it(res: hybridlap.LapResult | None) -> int:
    return int(res.stats.get("iterations", -1)) if res is not None else -1


def _solve_s(res: hybridlap.LapResult | None) -> float:
    return float(res.stats.get("solve_time_s", math.nan)) if res is not None else math.nan


def _runs_note(oc: OCPCase) -> str:
    parts = [f"from the {lab}: {_lap_or_status(r)} ({_it(r)} it)" for lab, r in oc.runs]
    if oc.error:
        parts.append(oc.error)
    return "; ".join(parts)


def _lap_or_status(res: hybridlap.LapResult | None, spec: str = ".3f") -> str:
    if res is None:
        return "not run"
    return f"{format(res.lap_time, spec)} s" if res.success else f"failed ({res.status})"


def ocp_rows(study: Study) -> list[tuple[Any, ...]]:
    """Rows of ``optimum.csv`` with ``solver = "ocp"``: the joint optimum per circuit.

    ``grid_*`` is the QSS grid optimum the joint solve starts from; the ratios and the
    lap time are the joint optimum's, empty unless it converged (``success``, ``status``).
    """
    rows = []
    for oc in study.ocp:
        label, res = oc.joint
        ok = res is not None and res.success
        fd = res.params["final_drive"] if ok else math.nan
        mr = res.params["motor_ratio"] if ok else math.nan
        lap = res.lap_time if ok else math.nan
        vtop, limit = math.nan, ""
        if ok:
            lim = gearing_limits(study.vehicle, fd, mr)
            vtop, limit = lim["v_top"], lim["limit"]
        t = oc.track
        rows.append((t.name, oc.mode, t.length, t.closed, "ocp", oc.grid[0], oc.grid[1],
                     oc.grid[2], fd, mr, lap, "ipopt joint (free ratios, track width)",
                     len(oc.runs), _at_bound(fd, mr, study.final_drives,
                                             study.motor_ratios, 1e-5) if ok else "",
                     _runs_note(oc), res.top_speed if ok else math.nan,
                     t.length / lap if ok else math.nan, vtop, limit, ok,
                     res.status if res is not None else "not run", label, oc.ds,
                     oc.n_points, _it(res), _solve_s(res), len(oc.runs),
                     oc.qss_mesh.get("grid", math.nan)))
    return rows


def optimum_rows(study: Study) -> list[tuple[Any, ...]]:
    """Rows of ``optimum.csv``: one per circuit and start mode (QSS), then the OCP's."""
    rows = []
    for c in study.cases:
        o = c.optimum
        top = mean = vtop = math.nan
        limit = ""
        if o.success:
            res = qss.solve(geared(study.vehicle, o.final_drive, o.motor_ratio), c.track,
                            start=c.mode)
            top, mean = res.top_speed, c.track.length / o.lap_time
            lim = gearing_limits(study.vehicle, o.final_drive, o.motor_ratio)
            vtop, limit = lim["v_top"], lim["limit"]
        rows.append((c.track.name, c.mode, c.track.length, c.track.closed, "qss",
                     o.grid_final_drive, o.grid_motor_ratio, o.grid_lap_time, o.final_drive,
                     o.motor_ratio, o.lap_time, o.method, o.evaluations, o.at_bound, o.note,
                     top, mean, vtop, limit, o.success, "ok" if o.success else "infeasible",
                     "", math.nan, "", "", math.nan, "", math.nan))
    return rows + ocp_rows(study)


RACING_COLUMNS = (
    "circuit", "mode", "ocp_ds_m", "ocp_points", "final_drive", "motor_ratio",
    "qss_lap_time_s", "qss_same_mesh_lap_time_s", "zero_width_success", "zero_width_status",
    "zero_width_lap_time_s", "zero_width_iterations", "zero_width_solve_time_s",
    "width_success", "width_status", "width_lap_time_s", "width_iterations",
    "width_solve_time_s", "width_from", "gain_s", "gain_pct",
    "zero_width_vs_qss_same_mesh_pct")


def racing_rows(study: Study) -> list[tuple[Any, ...]]:
    """Rows of ``racing_line.csv``: the OCP at the QSS optimum's ratios, width and none.

    ``gain_s`` / ``gain_pct``: (zero width - width) and that over the zero-width lap,
    on the same mesh; empty unless both converged. The width lap is
    :attr:`OCPCase.width_best` (``width_from`` says which solve).
    """
    rows = []
    for oc in study.ocp:
        z = oc.zero
        src, wd = oc.width_best
        zl = z.lap_time if z is not None and z.success else math.nan
        wl = wd.lap_time if wd is not None and wd.success else math.nan
        qm = oc.qss_mesh.get("refined", math.nan)
        g, gp = oc.gain
        rows.append((oc.track.name, oc.mode, oc.ds, oc.n_points, oc.refined[0], oc.refined[1],
                     oc.refined[2], qm, bool(z is not None and z.success),
                     z.status if z is not None else "not run", zl, _it(z), _solve_s(z),
                     bool(wd is not None and wd.success),
                     wd.status if wd is not None else "not run", wl, _it(wd), _solve_s(wd),
                     src, g, gp, 100.0 * (zl - qm) / qm))
    return rows


TRAJECTORY_COLUMNS = ("s_m", "t_s", "x_m", "y_m", "n_m", "xi_rad", "v_mps")


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "_.-" else "_" for c in name)


def racing_line_files(oc: OCPCase) -> tuple[str, str]:
    """File names of a circuit's racing-line figure and trajectory CSV."""
    return (RACING_LINE_FIGURE.format(circuit=_safe(oc.track.name)),
            RACING_LINE_TRAJECTORY.format(circuit=_safe(oc.track.name)))


def trajectory_rows(res: hybridlap.LapResult) -> list[tuple[Any, ...]]:
    """Rows of ``racing_line_<circuit>.csv``: the joint optimum's lap along ``s``."""
    ch = res.channels
    return [tuple(float(ch[k][i]) for k in ("s", "t", "x", "y", "n", "xi", "v"))
            for i in range(ch["s"].size)]


def _gain(other: Optimum, hybrid: Optimum) -> tuple[float, float]:
    """Time the hybrid gains over ``other`` (s, and % of ``other``'s lap)."""
    d = other.lap_time - hybrid.lap_time
    return d, 100.0 * d / other.lap_time


GAIN_COLUMNS = (
    "circuit", "mode", "mass_kg", "hybrid_final_drive", "hybrid_motor_ratio",
    "hybrid_lap_time_s", "engine_only_final_drive", "engine_only_lap_time_s",
    "engine_only_at_bound", "motor_only_final_drive", "motor_only_motor_ratio",
    "motor_only_overall_ratio", "motor_only_lap_time_s", "motor_only_at_bound",
    "gain_vs_engine_only_s", "gain_vs_engine_only_pct", "gain_vs_motor_only_s",
    "gain_vs_motor_only_pct", "hybrid_extended_final_drive", "hybrid_extended_motor_ratio",
    "hybrid_extended_lap_time_s", "extended_gain_vs_engine_only_s",
    "extended_gain_vs_engine_only_pct", "extended_gain_vs_motor_only_s",
    "extended_gain_vs_motor_only_pct")


def gain_rows(study: Study) -> list[tuple[Any, ...]]:
    """Rows of ``hybrid_gain.csv``: the hybrid against its single-source versions.

    The engine-only and motor-only cars have the hybrid's mass; each is at its own
    optimum final drive. The ``extended`` columns use the hybrid's optimum below the
    swept ranges (:func:`extended_search`), where there is one.
    """
    rows = []
    for c in study.cases:
        if not c.single:
            continue
        h = c.optimum
        e = c.single["engine_only"][2]
        m = c.single["motor_only"][2] if "motor_only" in c.single else Optimum(False)
        x = c.extended if c.extended is not None else Optimum(False)
        ge, gm = _gain(e, h), _gain(m, h)
        xe, xm = _gain(e, x), _gain(m, x)
        rows.append((c.track.name, c.mode, study.vehicle.mass, h.final_drive, h.motor_ratio,
                     h.lap_time, e.final_drive, e.lap_time, e.at_bound, m.final_drive,
                     m.motor_ratio, m.final_drive * m.motor_ratio, m.lap_time, m.at_bound,
                     ge[0], ge[1], gm[0], gm[1], x.final_drive, x.motor_ratio, x.lap_time,
                     xe[0], xe[1], xm[0], xm[1]))
    return rows


#: the load-transfer side-by-side: the bundled car's estimate (vehicles/paper.toml)
LT_COG_HEIGHT = 0.30
LT_COLUMNS = ("circuit", "mode", "model", "hybrid_final_drive", "hybrid_motor_ratio",
              "hybrid_lap_time_s", "engine_only_final_drive", "engine_only_lap_time_s",
              "hybrid_gain_pct")


def load_transfer_rows(study: Study) -> list[tuple[Any, ...]]:
    """Return the optimum and the hybrid gain with and without load transfer, side by side.

    For each circuit in its own mode (flying lap, or standing start on an open circuit),
    the QSS optimum of the hybrid (both ratios refined) and of the engine-only car (final
    drive), first as the point mass of the study, then with quasi-steady load transfer
    at :data:`LT_COG_HEIGHT` and rear drive (:func:`hybridlap.axles.with_load_transfer`).

    Parameters
    ----------
    study : Study
        The computed study (its grid axes and cars).

    Returns
    -------
    list of tuple
        Rows of :data:`LT_COLUMNS`; gain in % of the engine-only lap.
    """
    from hybridlap import axles

    rows: list[tuple[Any, ...]] = []
    fds, mrs = study.final_drives, study.motor_ratios
    for track in study.tracks:
        mode = modes_for(track)[1]
        for model, f in (("point mass", axles.without_load_transfer),
                         (f"load transfer h={LT_COG_HEIGHT:g} m, rear drive",
                          lambda v: axles.with_load_transfer(v, LT_COG_HEIGHT, "rear"))):
            hyb = optimize_ratios(f(study.vehicle), track, fds, mrs, start=mode)
            eng_car = study.cars.get("engine_only")
            eng = (optimize_ratios(f(eng_car), track, fds, [SINGLE_MOTOR_RATIO], start=mode)
                   if eng_car is not None else Optimum(False))
            gain = (100.0 * (eng.lap_time - hyb.lap_time) / eng.lap_time
                    if hyb.success and eng.success else math.nan)
            rows.append((track.name, mode, model, _num(hyb.final_drive),
                         _num(hyb.motor_ratio), _num(hyb.lap_time), _num(eng.final_drive),
                         _num(eng.lap_time), _num(gain)))
    return rows
