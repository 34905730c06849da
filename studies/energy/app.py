"""The energy-limited torque split: optimal control against rule-based strategies.

``python -m studies.energy`` drives the paper's hybrid round ``paper_800m`` with a per-lap
battery budget from zero to unlimited. For each budget it runs the three rule-based QSS
strategies of :mod:`qss.strategies` (each tuned by bisection to the budget) and the
minimum-lap-time OCP with the same budget (:func:`ocp.solve` with ``battery_budget``),
and writes to ``--out`` (default ``results/energy``):

* ``lap_time_vs_budget.png``: lap time against the budget, OCP and each strategy, and
  the gain of the optimum over the best rule;
* ``energy_map.png``: for one budget (``--map-budget-kj``), where along the lap each
  method spends and recovers its energy, as battery power on the track map;
* ``speed_energy_vs_distance.png``: speed and battery energy along the lap at that budget;
* ``laps.csv``: one row per method and budget; ``report.md``: the gain of optimal over
  rule-based splitting, the set-up and the OCP's solve times.

**Gearing.** At the bundled gearing (final drive 3.145, motor reduction 2) the motor, at
77 V, has no torque left above about 8.5 m/s, so on ``paper_800m`` it is barely used and a
budget changes nothing. The study therefore runs at the QSS-optimal gearing (the best
point of a QSS grid over final drive and motor reduction with no energy limit), unless
``--final-drive`` and ``--motor-ratio`` are given.

**Budgets.** The range is set from the car's unconstrained use: the net battery energy
of the unrestricted lap with the engine first and the motor on top (the least energy
that gives the unconstrained QSS lap time), ``U``. The default budgets are 0, U/16, U/8,
U/4, U/2, 3U/4 (rounded to 5 kJ) and unlimited; ``--budgets-kj`` overrides them.

**Comparison.** The OCP runs on the centreline (``width=False``), the path the QSS laps
drive, so the gain measures the torque split and not the racing line (``--width`` lets
the OCP use the track width as well). The OCP may not charge the battery from the engine
(``driveline.load_point_shifting`` is false), which no rule can do either.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from hybridlap.qss import strategies as st

import hybridlap
from hybridlap import InputError, LapResult, Track, Vehicle, qss
from hybridlap import energy as en
from hybridlap.options import (
    STUDY_RUN_FILES,
    add_force,
    finite_number,
    positive_number,
    prepare_out,
)
from hybridlap.options import Parser as _Parser
from hybridlap.options import UsageError as _UsageError
from hybridlap.progress import Progress
from hybridlap.provenance import write_run_json

PROG = "python -m studies.energy"
DEFAULT_OUT = "results/energy"
DEFAULT_TRACK = "paper_800m"
STRATEGY_ORDER = ("speed_threshold", "low_speed", "zone_share")
LABELS = {"ocp": "OCP (optimal split)", "speed_threshold": "QSS: boost above v_thr",
          "low_speed": "QSS: boost below v_thr", "zone_share": "QSS: zone share"}
COLORS = {"ocp": "k", "speed_threshold": "tab:orange", "low_speed": "tab:blue",
          "zone_share": "tab:green"}
FIGURES = {"curve": "lap_time_vs_budget.png", "map": "energy_map.png",
           "speed": "speed_energy_vs_distance.png"}
TABLES = {"laps": "laps.csv"}
REPORT = "report.md"
DEFAULT_OCP_DS = 1.0  #: m, OCP mesh spacing (800 points on paper_800m)
QUICK_OCP_DS = 2.0
CSV_COLUMNS = ("method", "budget_kj", "success", "status", "lap_time_s", "battery_net_kj",
               "battery_used_kj", "battery_regen_kj", "fuel_g", "knob", "solve_time_s",
               "iterations", "lps_kj")


def _budgets(text: str) -> list[float]:
    """Parse ``0,20,40,inf`` (kJ) into budgets in J (``inf``: unlimited)."""
    out = []
    for part in text.split(","):
        part = part.strip().lower()
        if part in ("inf", "unlimited", "none"):
            out.append(math.inf)
            continue
        try:
            v = float(part)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"budgets are comma-separated numbers of kJ or 'inf', got {part!r}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"budget {part!r}: use 'inf' for unlimited")
        out.append(v * 1e3)
    if not out:
        raise argparse.ArgumentTypeError("no budgets given")
    return out


def build_parser() -> argparse.ArgumentParser:
    """Return the command-line parser of the study."""
    p = _Parser(prog=PROG, description=__doc__.split("\n\n")[0],
                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vehicle", default="paper", metavar="NAME|PATH",
                   help="bundled vehicle name or TOML file (default: paper)")
    p.add_argument("--track", default=DEFAULT_TRACK, metavar="NAME|PATH",
                   help=f"closed circuit (default: {DEFAULT_TRACK})")
    p.add_argument("--out", default=DEFAULT_OUT, metavar="DIR",
                   help=f"output folder (default: {DEFAULT_OUT})")
    p.add_argument("--final-drive", type=positive_number, default=None, metavar="X",
                   help="final drive (default: the QSS-optimal gearing)")
    p.add_argument("--motor-ratio", type=positive_number, default=None, metavar="X",
                   help="motor reduction (default: the QSS-optimal gearing)")
    p.add_argument("--budgets-kj", type=_budgets, default=None, metavar="B1,B2,...",
                   help="battery budgets per lap in kJ, 'inf' for unlimited (default: from "
                   "the car's unconstrained use)")
    p.add_argument("--map-budget-kj", type=finite_number, default=None, metavar="B",
                   help="budget of the track-map figure (default: the one nearest U/8)")
    p.add_argument("--ocp-ds", type=positive_number, default=None, metavar="M",
                   help=f"OCP mesh spacing in m (default {DEFAULT_OCP_DS}, quick "
                   f"{QUICK_OCP_DS})")
    p.add_argument("--width", action="store_true",
                   help="let the OCP use the track width (default: the centreline, as QSS)")
    p.add_argument("--no-ocp", action="store_true", help="QSS strategies only")
    p.add_argument("--quick", action="store_true",
                   help="fewer budgets and a coarser OCP mesh (a smoke run)")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no summary")
    add_force(p)
    return p


# ---------------------------------------------------------------------------------
# the study
# ---------------------------------------------------------------------------------
@dataclass
class Row:
    """One lap of the study: a method at a budget."""

    method: str
    budget_j: float
    result: LapResult

    @property
    def ok(self) -> bool:
        """Whether the lap is valid."""
        return bool(self.result.success)

    def get(self, key: str) -> float:
        """Return a stat of the lap (NaN if absent or the lap failed)."""
        if not self.ok:
            return math.nan
        v = self.result.stats.get(key, math.nan)
        return float(v) if isinstance(v, int | float) else math.nan


@dataclass
class Study:
    """Everything the figures and the report need."""

    vehicle: Vehicle
    track: Track
    gearing_source: str
    default_gearing: dict[str, float]
    reference: LapResult  # qss.solve, no budget
    unconstrained_net_j: float
    default_gearing_net_j: float
    engine_only: LapResult
    regen_supply_j: float
    budgets_j: list[float]
    map_budget_j: float
    rows: list[Row] = field(default_factory=list)
    infeasible: list[Row] = field(default_factory=list)
    ocp_free: LapResult | None = None
    ocp_width: bool = False
    ocp_ds: float = DEFAULT_OCP_DS
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def regen_bound_j(self) -> float:
        """:func:`hybridlap.energy.regen_bound` at the study's gearing (J)."""
        d = self.vehicle.driveline
        return en.regen_bound(self.vehicle, self.track.length, d.final_drive, d.motor_ratio)

    def row(self, method: str, budget_j: float) -> Row | None:
        """Return the row of a method at a budget."""
        for r in self.rows:
            if r.method == method and (r.budget_j == budget_j):
                return r
        return None

    @property
    def methods(self) -> list[str]:
        """Methods in the study, OCP first."""
        ms = [m for m in ("ocp", *STRATEGY_ORDER) if any(r.method == m for r in self.rows)]
        return ms


def without_motor(veh: Vehicle) -> Vehicle:
    """Return the same car with its motor removed (the engine-only lap)."""
    d = veh.to_dict()
    d.pop("motor", None)
    return hybridlap.vehicle_from_dict(d, source=f"{veh.name} without motor")


def qss_optimal_gearing(veh: Vehicle, track: Track, quick: bool = False
                        ) -> tuple[float, float, float]:
    """Best (final drive, motor reduction, lap time) of a QSS grid, no energy limit."""
    fds = np.geomspace(1.0, 8.0, 15 if quick else 29)
    mrs = np.geomspace(1.0, 6.0, 7 if quick else 13)
    T = qss.sweep(veh, track, fds, mrs)
    i, j = np.unravel_index(np.nanargmin(T), T.shape)
    return float(fds[i]), float(mrs[j]), float(T[i, j])


def default_budgets(unconstrained_j: float, quick: bool = False) -> list[float]:
    """Budgets spanning zero to the unconstrained use ``U`` (J), plus unlimited."""
    fr = (0.0, 1 / 8, 1 / 2) if quick else (0.0, 1 / 16, 1 / 8, 1 / 4, 1 / 2, 3 / 4)
    out: list[float] = []
    for f in fr:
        b = 5e3 * round(f * unconstrained_j / 5e3)
        if b not in out and (b < unconstrained_j or f == 0.0):
            out.append(b)
    return [*out, math.inf]


def run(veh: Vehicle, track: Track, budgets_j: Sequence[float] | None = None,
        final_drive: float | None = None, motor_ratio: float | None = None,
        map_budget_j: float | None = None, ocp_ds: float | None = None,
        width: bool = False, with_ocp: bool = True, quick: bool = False,
        progress: Callable[[str], None] | None = None) -> Study:
    """Run the study (see the module docstring); returns the collected laps.

    Parameters
    ----------
    veh : Vehicle
        The car (its gearing is replaced by the QSS optimum unless both ratios are given).
    track : Track
        A closed circuit.
    budgets_j : sequence of float, optional
        Budgets (J, ``inf`` unlimited); default :func:`default_budgets`.
    final_drive, motor_ratio : float, optional
        Gearing; default the QSS-optimal gearing.
    map_budget_j : float, optional
        Budget of the track-map figure (J).
    ocp_ds : float, optional
        OCP mesh spacing (m).
    width : bool
        Let the OCP use the track width.
    with_ocp : bool
        Run the OCP (False: QSS strategies only).
    quick : bool
        Fewer budgets, coarser grids and mesh.
    progress : callable, optional
        Called with a short label after each lap.
    """
    t0 = time.perf_counter()
    if not track.closed:
        raise InputError("the energy study needs a closed circuit (a flying lap)",
                         track.source or track.name, "track")
    if veh.motor is None or veh.engine is None:
        raise InputError("the energy study needs a hybrid (an engine and a motor)",
                         veh.name, "vehicle")
    tick = progress or (lambda label: None)
    ds = ocp_ds or (QUICK_OCP_DS if quick else DEFAULT_OCP_DS)
    # every method drives the same points: the OCP's mesh (QSS's lap time depends on the
    # mesh by a few hundredths of a second, which would blur the comparison)
    track = track.resample(ds)
    default_gearing = {"final_drive": veh.driveline.final_drive,
                       "motor_ratio": veh.driveline.motor_ratio}
    default_net = qss.solve(veh, track).stats.get("battery_net_j", math.nan)
    if final_drive is None or motor_ratio is None:
        fd, mr, _ = qss_optimal_gearing(veh, track, quick)
        fd = final_drive if final_drive is not None else fd
        mr = motor_ratio if motor_ratio is not None else mr
        source = "QSS-optimal gearing (grid without energy limit)"
    else:
        fd, mr = final_drive, motor_ratio
        source = "given on the command line"
    car = veh.with_({"driveline.final_drive": fd, "driveline.motor_ratio": mr})
    ref = qss.solve(car, track)
    full = st.solve_budget(car, track, None, strategy="zone_share")
    U = float(full.stats["battery_net_j"])
    eo = qss.solve(without_motor(car), track)
    no_boost = st.solve_budget(car, track, -1e12, strategy="zone_share")
    regen_supply = -float(no_boost.stats.get("min_net_j", math.nan))
    budgets = list(budgets_j) if budgets_j is not None else default_budgets(U, quick)
    finite = [b for b in budgets if math.isfinite(b)]
    if map_budget_j is None:
        map_budget_j = min(finite, key=lambda b: abs(b - U / 8)) if finite else math.inf
    study = Study(car, track, source, default_gearing, ref, U, float(default_net), eo,
                  regen_supply, budgets, map_budget_j, ocp_width=width, ocp_ds=ds)
    study.timings["setup_s"] = time.perf_counter() - t0
    # ---- QSS strategies
    t1 = time.perf_counter()
    for b in budgets:
        for s in STRATEGY_ORDER:
            res = st.solve_budget(car, track, None if math.isinf(b) else b, strategy=s)
            study.rows.append(Row(s, b, res))
            tick(f"{s} {b / 1e3:g} kJ")
    study.timings["qss_s"] = time.perf_counter() - t1
    # ---- infeasible budget: below what regeneration alone supplies
    b_bad = -1.2 * regen_supply if regen_supply > 0 else -1e3
    for s in STRATEGY_ORDER:
        study.infeasible.append(Row(s, b_bad, st.solve_budget(car, track, b_bad, strategy=s)))
    # ---- OCP
    if with_ocp:
        from hybridlap import ocp

        t2 = time.perf_counter()
        # as ocp.solve's own start of a budgeted solve (SolverOptions.resolved)
        study.ocp_free = ocp.solve(car, track, width=width, ds=None,
                                   options=ocp.SolverOptions().resolved(energy=True))
        tick("ocp without budget")
        for b in budgets:
            study.rows.append(Row("ocp", b, _ocp_lap(study, car, track, b, width)))
            tick(f"ocp {b / 1e3:g} kJ")
        # below the no-boost rule lap's regeneration: the OCP may still find a (slower) lap
        # that brakes more; reported as it comes (no recovery: a failure costs minutes)
        study.infeasible.append(Row("ocp", b_bad, ocp.solve(
            car, track, width=width, ds=None, battery_budget=b_bad, recover=False)))
        # a certain infeasibility: charge-sustaining without regeneration, with a load
        aux = car.with_({"driveline.regen": False, "battery.aux_power": 500.0})
        study.infeasible.append(Row("ocp", 0.0, ocp.solve(
            aux, track, width=width, ds=None, charge_sustaining=True)))
        study.timings["ocp_s"] = time.perf_counter() - t2
    study.timings["total_s"] = time.perf_counter() - t0
    return study


def _ocp_lap(study: Study, car: Vehicle, track: Track, b: float, width: bool) -> LapResult:
    """Solve the OCP at budget ``b`` from two starts and keep the faster lap.

    The energy NLP has local minima (where to boost is combinatorial): the OCP is solved
    from the best rule's lap and from the OCP lap without budget, and, if both are slower
    than that rule, from
    the plain QSS start; ``stats["ocp_start"]`` says which start gave the lap kept and
    ``stats["ocp_starts"]`` lists all.
    """
    from hybridlap import ocp

    kw = dict(width=width, ds=None, battery_budget=None if math.isinf(b) else b)
    best = _best_rule(study, b)
    laps = [("best_rule", ocp.solve(car, track, warm_start=best, **kw))]
    if math.isfinite(b) and study.ocp_free is not None and study.ocp_free.success:
        laps.append(("ocp_no_budget", ocp.solve(car, track, warm_start=study.ocp_free, **kw)))
    if best is not None and not any(r.success and r.lap_time <= best.lap_time
                                    for _, r in laps):
        laps.append(("qss", ocp.solve(car, track, warm_start=qss.start_lap(car, track), **kw)))
    ok = [(n, r) for n, r in laps if r.success]
    name, out = min(ok, key=lambda x: x[1].lap_time) if ok else laps[0]
    out.stats["ocp_start"] = name
    out.stats["ocp_starts"] = "; ".join(
        f"{n}: {r.lap_time:.3f} s" if r.success else f"{n}: {r.status}" for n, r in laps)
    out.stats["solve_time_all_starts_s"] = float(sum(r.stats.get("solve_time_s", 0.0)
                                                     for _, r in laps))
    return out


def _best_rule(study: Study, b: float) -> LapResult | None:
    rows = [study.row(s, b) for s in STRATEGY_ORDER]
    ok = [r for r in rows if r is not None and r.ok]
    return min(ok, key=lambda r: r.result.lap_time).result if ok else None


# ---------------------------------------------------------------------------------
# outputs
# ---------------------------------------------------------------------------------
def _x(study: Study, b: float) -> float:
    """Plot position (kJ) of a budget; unlimited sits right of the largest one."""
    finite = [v for v in study.budgets_j if math.isfinite(v)]
    top = max([*finite, study.unconstrained_net_j])
    return (b if math.isfinite(b) else 1.12 * top) / 1e3


def plot_curve(study: Study, out: Path) -> Path:
    """Lap time vs budget, each method; and the optimum's gain over the best rule."""
    from .._plotting import figure, style_axes

    path = out / FIGURES["curve"]
    with figure(path, 2, 1, figsize=(7.5, 7.0), sharex=True,
                gridspec_kw={"height_ratios": [2, 1]}) as (fig, (ax, ax2)):
        for m in study.methods:
            pts = [(_x(study, r.budget_j), r.result.lap_time) for r in study.rows
                   if r.method == m and r.ok]
            if pts:
                xs, ys = zip(*sorted(pts), strict=True)
                ax.plot(xs, ys, "o-" if m == "ocp" else "s--", color=COLORS[m],
                        label=LABELS[m], ms=5, lw=1.5 if m == "ocp" else 1.0)
        ax.axhline(study.engine_only.lap_time, color="0.5", ls=":", lw=1,
                   label=f"engine only (QSS) {study.engine_only.lap_time:.2f} s")
        ax.axhline(study.reference.lap_time, color="0.3", ls="-.", lw=1,
                   label=f"no budget (QSS) {study.reference.lap_time:.2f} s")
        ax.axvline(study.unconstrained_net_j / 1e3, color="0.7", lw=0.8)
        style_axes(ax, "", "lap time (s)",
                   f"{study.track.name}: lap time vs battery budget (final drive "
                   f"{study.vehicle.driveline.final_drive:.3g}, motor reduction "
                   f"{study.vehicle.driveline.motor_ratio:.3g})")
        for s in STRATEGY_ORDER:
            pts = []
            for b in study.budgets_j:
                o, q = study.row("ocp", b), study.row(s, b)
                if o is not None and q is not None and o.ok and q.ok:
                    pts.append((_x(study, b), q.result.lap_time - o.result.lap_time))
            if pts:
                xs, ys = zip(*pts, strict=True)
                ax2.plot(xs, ys, "s--", color=COLORS[s], label=LABELS[s], ms=4)
        ax2.axhline(0.0, color="k", lw=0.8)
        ticks = [_x(study, b) for b in study.budgets_j]
        labels = ["unl." if math.isinf(b) else f"{b / 1e3:g}" for b in study.budgets_j]
        ax2.set_xticks(ticks, labels)
        style_axes(ax2, "battery budget per lap, net (kJ)",
                   "rule lap - OCP lap (s)", "time lost by each rule against the optimum")
    return path


def _track_xy(study: Study, res: LapResult) -> tuple[np.ndarray, np.ndarray]:
    ch = res.channels
    if "x" in ch and "y" in ch and len(ch["x"]) == len(ch["battery_power"]):
        return np.asarray(ch["x"]), np.asarray(ch["y"])
    s = np.asarray(ch["s"])
    tr = study.track
    return (np.interp(s, np.append(tr.s, tr.length), np.append(tr.x, tr.x[0])),
            np.interp(s, np.append(tr.s, tr.length), np.append(tr.y, tr.y[0])))


def plot_map(study: Study, out: Path) -> Path:
    """Battery power on the track map at the map budget, one panel per method."""
    from matplotlib.collections import LineCollection
    from matplotlib.colors import TwoSlopeNorm

    from .._plotting import figure

    path = out / FIGURES["map"]
    b = study.map_budget_j
    rows = [study.row(m, b) for m in study.methods]
    rows = [r for r in rows if r is not None and r.ok]
    pmax = max([float(np.max(np.abs(r.result["battery_power"]))) for r in rows] + [1.0])
    norm = TwoSlopeNorm(vmin=-pmax / 1e3, vcenter=0.0, vmax=pmax / 1e3)
    ncol = 2
    nrow = max(1, math.ceil(len(rows) / ncol))
    with figure(path, nrow, ncol, figsize=(9.0, 4.2 * nrow)) as (fig, axes):
        axes = np.atleast_1d(axes).ravel()
        lc = None
        for ax, r in zip(axes, rows, strict=False):
            x, y = _track_xy(study, r.result)
            pts = np.column_stack([np.append(x, x[0]), np.append(y, y[0])])
            seg = np.stack([pts[:-1], pts[1:]], axis=1)
            lc = LineCollection(seg, cmap="coolwarm", norm=norm, linewidths=3.0)
            lc.set_array(np.asarray(r.result["battery_power"]) / 1e3)
            ax.plot(study.track.x, study.track.y, color="0.85", lw=7, zorder=0)
            ax.add_collection(lc)
            ax.set_aspect("equal")
            ax.autoscale_view()
            st_ = r.result.stats
            ax.set_title(f"{LABELS[r.method]}\nlap {r.result.lap_time:.3f} s, net "
                         f"{st_['battery_net_j'] / 1e3:.1f} kJ\n(used "
                         f"{st_['battery_used_j'] / 1e3:.1f}, regenerated "
                         f"{st_['battery_regen_j'] / 1e3:.1f})", fontsize=8)
            ax.set_xlabel("x (m)")
            ax.set_ylabel("y (m)")
            ax.plot(x[0], y[0], "k>", ms=7)
        for ax in axes[len(rows):]:
            ax.set_visible(False)
        if lc is not None:
            fig.colorbar(lc, ax=list(axes[:len(rows)]), shrink=0.8,
                         label="battery power (kW; >0 discharging, <0 regenerating)")
        fig.suptitle(f"Where the energy goes: budget {b / 1e3:g} kJ per lap on "
                     f"{study.track.name} (start/finish: black triangle)", fontsize=10)
        fig.tight_layout = lambda *a, **k: None  # the colorbar spans the axes
    return path


def plot_speed(study: Study, out: Path) -> Path:
    """Speed, battery power and battery energy along the lap at the map budget."""
    from .._plotting import figure, style_axes

    path = out / FIGURES["speed"]
    b = study.map_budget_j
    with figure(path, 3, 1, figsize=(8.0, 8.0), sharex=True) as (fig, axes):
        for m in study.methods:
            r = study.row(m, b)
            if r is None or not r.ok:
                continue
            ch = r.result.channels
            kw = dict(color=COLORS[m], lw=1.4 if m == "ocp" else 1.0, label=LABELS[m])
            axes[0].plot(ch["s"], ch["v"], **kw)
            axes[1].plot(ch["s"], ch["battery_power"] / 1e3, **kw)
            axes[2].plot(ch["s"], ch["battery_energy"] / 1e3, **kw)
        axes[0].plot(study.engine_only.s, study.engine_only.v, color="0.6", ls=":", lw=1,
                     label="engine only")
        style_axes(axes[0], "", "speed (m/s)", f"budget {b / 1e3:g} kJ per lap")
        style_axes(axes[1], "", "battery power (kW)", legend=False)
        style_axes(axes[2], "distance s (m)", "net battery energy used (kJ)", legend=False)
    return path


def write_csv(study: Study, out: Path) -> Path:
    """One row per method and budget (and the infeasible-budget check)."""
    path = out / TABLES["laps"]
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(CSV_COLUMNS)
        for r in [*study.rows, *study.infeasible]:
            res = r.result
            s = res.stats
            w.writerow([r.method, "inf" if math.isinf(r.budget_j) else f"{r.budget_j / 1e3:.3f}",
                        res.success, res.status,
                        f"{res.lap_time:.6f}" if res.success else "",
                        *(f"{s[k] / 1e3:.4f}" if res.success and k in s else ""
                          for k in ("battery_net_j", "battery_used_j", "battery_regen_j")),
                        f"{s['fuel_mass_kg'] * 1e3:.3f}" if res.success and "fuel_mass_kg"
                        in s else "",
                        f"{s['knob']:.6g}" if "knob" in s and res.success else "",
                        f"{s.get('solve_time_s', math.nan):.3f}",
                        s.get("iterations", ""),
                        f"{s['lps_energy_j'] / 1e3:.4f}" if res.success and "lps_energy_j"
                        in s else ""])
    return path


def _bk(b: float) -> str:
    return "the unlimited budget" if math.isinf(b) else f"{b / 1e3:g} kJ"


def _f(v: float, spec: str = ".3f") -> str:
    return "—" if v is None or not math.isfinite(v) else format(v, spec)


def write_report(study: Study, out: Path, paths: dict[str, Path]) -> Path:
    """Write the report: set-up, lap times per budget, gain of optimal over rule-based."""
    veh, tr = study.vehicle, study.track
    fd, mr = veh.driveline.final_drive, veh.driveline.motor_ratio
    bat = veh.battery
    L: list[str] = []
    L.append(f"# Energy-limited torque split on {tr.name}\n")
    L.append(f"Generated by `{PROG}` in {study.timings.get('total_s', math.nan):.0f} s.\n")
    L.append("## Set-up\n")
    L.append(f"- Car: `{veh.name}`, {veh.mass:g} kg; engine thermal efficiency "
             f"{veh.engine.thermal_efficiency:g}, fuel LHV {veh.engine.fuel_lhv / 1e6:g} MJ/kg; "
             f"motor efficiency {veh.motor.efficiency:g} (regeneration "
             f"{st.en.regen_efficiency(veh):g}), drive efficiency "
             f"{veh.driveline.efficiency:g}.")
    L.append(f"- Battery: {bat.voltage:g} V open circuit, {bat.internal_resistance:g} ohm, "
             f"limits {bat.max_discharge_power / 1e3:g} kW discharge / "
             f"{bat.max_charge_power / 1e3:g} kW charge (as V x I), usable "
             f"{st.en.usable_energy(bat) / 1e6:.2f} MJ, auxiliary load "
             f"{bat.aux_power:g} W. The budget caps the lap's *net* energy drawn from the "
             "store (used minus regenerated, internal loss included).")
    dg = study.default_gearing
    L.append(f"- Gearing: final drive {fd:.4g}, motor reduction {mr:.4g} "
             f"({study.gearing_source}). At the bundled gearing (final drive "
             f"{dg['final_drive']:g}, motor reduction {dg['motor_ratio']:g}) the motor, at "
             f"{veh.motor.voltage:g} V, has no torque left above about "
             f"{_motor_zero_speed(veh, dg):.1f} m/s: the unconstrained lap there nets only "
             f"{study.default_gearing_net_j / 1e3:.1f} kJ, so a budget would change nothing.")
    L.append(f"- Track: {tr.length:.0f} m; QSS on the centreline. OCP: trapezoidal, "
             f"{study.ocp_ds:g} m mesh, "
             + ("using the track width" if study.ocp_width else
                "on the centreline (the QSS path), so the gain is the split alone")
             +
             "; the engine may not charge the battery through the motor "
             "(`driveline.load_point_shifting = false`), as no rule can.")
    L.append("")
    L.append("## Reference laps\n")
    L.append(f"- No budget (QSS): **{study.reference.lap_time:.3f} s**; the least energy "
             f"for it (engine first, motor on top): U = "
             f"**{study.unconstrained_net_j / 1e3:.1f} kJ** net per lap. (QSS's own "
             f"proportional split would use {study.reference.stats['battery_net_j'] / 1e3:.1f}"
             " kJ for the same lap.)")
    L.append(f"- Engine only (motor removed, QSS): **{study.engine_only.lap_time:.3f} s**, "
             f"fuel {study.engine_only.stats['fuel_mass_kg'] * 1e3:.1f} g per lap.")
    L.append(f"- Regeneration alone (no boost, regeneration on): "
             f"{study.regen_supply_j / 1e3:.1f} kJ per lap: the most negative budget a "
             "rule can meet (the OCP may brake more, see *Infeasible budgets*).")
    if study.ocp_free is not None:
        o = study.ocp_free
        L.append(f"- OCP without budget: {_f(o.lap_time)} s ({o.status}), "
                 f"{_f(o.stats.get('solve_time_s', math.nan), '.2f')} s to solve.")
    L.append("")
    L.append("## Lap time (s) per budget\n")
    ms = study.methods
    L.append("| budget (kJ) | " + " | ".join(LABELS[m] for m in ms)
             + " | best rule | gain of OCP over best rule |")
    L.append("|---:|" + "---:|" * len(ms) + "---|---:|")
    gains = []
    for b in study.budgets_j:
        cells = []
        for m in ms:
            r = study.row(m, b)
            cells.append(_f(r.result.lap_time) if r is not None and r.ok else
                         (f"fail: {r.result.status}" if r is not None else "—"))
        best = _best_rule(study, b)
        o = study.row("ocp", b)
        if best is not None and o is not None and o.ok:
            g = best.lap_time - o.result.lap_time
            gains.append((b, g, best))
            gtxt = f"{g:.3f} s ({100 * g / best.lap_time:.2f} %)"
        else:
            gtxt = "—"
        name = LABELS[best.stats["strategy"]].replace("QSS: ", "") if best is not None else "—"
        L.append(f"| {'unlimited' if math.isinf(b) else f'{b / 1e3:g}'} | "
                 + " | ".join(cells) + f" | {name} | {gtxt} |")
    L.append("")
    L.append("Net battery energy actually used (kJ):\n")
    L.append("| budget (kJ) | " + " | ".join(LABELS[m] for m in ms) + " |")
    L.append("|---:|" + "---:|" * len(ms))
    for b in study.budgets_j:
        cells = []
        for m in ms:
            r = study.row(m, b)
            cells.append(_f(r.get("battery_net_j") / 1e3, ".1f") if r is not None else "—")
        L.append(f"| {'unlimited' if math.isinf(b) else f'{b / 1e3:g}'} | "
                 + " | ".join(cells) + " |")
    L.append("")
    L.append("## Findings\n")
    if gains:
        binding = [(b, g, best) for b, g, best in gains if math.isfinite(b)]
        if binding:
            bmax = max(binding, key=lambda x: x[1])
            L.append(f"- The optimal split beats the best rule by up to **{bmax[1]:.3f} s** "
                     f"per lap (at {bmax[0] / 1e3:g} kJ); over the binding budgets the gain is "
                     f"{min(g for _, g, _ in binding):.3f} to {bmax[1]:.3f} s.")
        slow = [(b, g) for b, g, _ in gains if g < -1e-3]
        if slow:
            L.append(f"- **The OCP was slower than a rule at {len(slow)} budget(s)**: "
                     + ", ".join(f"{_bk(b)} ({-g:.3f} s)" for b, g in slow)
                     + ". See the OCP status column in `laps.csv`.")
            o = study.ocp_free
            gap0 = o.lap_time - study.reference.lap_time if o is not None and o.success \
                else math.nan
            for b, g in slow:
                r = study.row("ocp", b)
                if r is not None and math.isfinite(gap0) and \
                        abs(r.result.lap_time - o.lap_time) < 1e-3 and -g <= gap0 + 1e-3:
                    L.append(f"  - At {_bk(b)} the budget does not bind and the OCP lap is its "
                             f"lap without any energy block ({o.lap_time:.3f} s, from all "
                             f"starts): the {gap0:.3f} s is the gap between the two lap "
                             "models on the same points (trapezoidal collocation against "
                             "QSS's Heun step), not the split. It shrinks with the mesh "
                             "(docs/energy.md).")
        else:
            L.append("- At every budget the OCP lap is no slower than any rule's "
                     "(to 1 ms).")
    for s in STRATEGY_ORDER:
        r0 = study.row(s, study.budgets_j[0])
        if r0 is not None and r0.ok:
            L.append(f"- {LABELS[s]}: {r0.result.lap_time:.3f} s at "
                     f"{study.budgets_j[0] / 1e3:g} kJ.")
    L.append("- Which rule is best says where a joule buys the most time: boosting at low "
             "speed (out of the slow corners) beats boosting at high speed, because the "
             "same energy raises a low speed by more, and the time saved per metre goes "
             "with 1/v^2.")
    mb = study.map_budget_j
    o, best = study.row("ocp", mb), _best_rule(study, mb)
    if o is not None and o.ok and best is not None:
        L.append(f"- At {_bk(mb)} (the track-map figure) the optimum regenerates "
                 f"{o.get('battery_regen_j') / 1e3:.1f} kJ and spends "
                 f"{o.get('battery_used_j') / 1e3:.1f} kJ; the best rule "
                 f"{best.stats['battery_regen_j'] / 1e3:.1f} and "
                 f"{best.stats['battery_used_j'] / 1e3:.1f} kJ. The optimum need not "
                 "regenerate the most: it trades braking energy against braking later.")
    L.append("")
    L.append("## Infeasible budgets\n")
    L.append("The rules cannot net less than their no-boost lap regenerates. The OCP can "
             "drive another lap (brake more, regenerate more): for it, *what regeneration "
             "alone can supply* is the most that braking can recover on any lap, and a "
             "lap that meets a budget above that is a real lap, reported as one. Budgets "
             "no lap can meet are found before Ipopt runs where that is certain "
             "(`ocp.solver.budget_screen`: below the usable window; negative or "
             "charge-sustaining without regeneration; below minus "
             "`hybridlap.energy.regen_bound`, the most braking can put into the battery "
             f"on this lap, here {study.regen_bound_j / 1e3:.0f} kJ, a loose bound), and "
             "Ipopt's own infeasibility status is reported as `budget_infeasible`; any "
             "other Ipopt failure with a budget is a failure that says the budget may be "
             "infeasible, never a lap time.\n")
    for r in study.infeasible:
        res = r.result
        what = "charge-sustaining" if res.stats.get("charge_sustaining") else \
            f"{r.budget_j / 1e3:.1f} kJ"
        lap = (f" ({res.lap_time:.3f} s, net {r.get('battery_net_j') / 1e3:.1f} kJ: used "
               f"{r.get('battery_used_j') / 1e3:.1f}, regenerated "
               f"{r.get('battery_regen_j') / 1e3:.1f}, load-point shifting "
               f"{r.get('lps_energy_j') / 1e3:.3f} kJ)") if res.success else ""
        extra = ", car without regeneration, 500 W auxiliary load" \
            if res.stats.get("screened") and res.stats.get("charge_sustaining") else ""
        L.append(f"- {LABELS[r.method]} at {what}{extra}: success {res.success}, status "
                 f"`{res.status}`: {res.message}{lap}")
    L.append("")
    ocp_rows = [r for r in study.rows if r.method == "ocp"]
    if ocp_rows and study.ocp_free is not None:
        L.append("## OCP solve times\n")
        t_free = study.ocp_free.stats.get("solve_time_s", math.nan)
        ts = [r.result.stats.get("solve_time_s", math.nan) for r in ocp_rows]
        L.append(f"- Without a budget: {_f(t_free, '.2f')} s. With a budget: "
                 + ", ".join(f"{_bk(r.budget_j)}: {_f(t, '.2f')} s "
                             f"({r.result.stats.get('iterations', '?')} it.)"
                             for r, t in zip(ocp_rows, ts, strict=True)) + ".")
        fin = [t for t in ts if math.isfinite(t)]
        if fin and math.isfinite(t_free) and t_free > 0:
            med = float(np.median(fin))
            L.append(f"- Median with a budget {med:.2f} s = {med / t_free:.2f} x the solve "
                     "without. Each is one Ipopt run from its start; the first solve of each "
                     "problem (the one without budget, and the first budget) also pays the "
                     "one-time CasADi set-up, and all depend on the machine's load. The speed "
                     "benchmark is `benchmarks/ocp_bench.py --energy-kj` "
                     "(docs/benchmarks.md).")
        multi = [r for r in ocp_rows if ";" in str(r.result.stats.get("ocp_starts", ""))]
        if multi:
            L.append("- Laps from each start (the energy NLP has local minima; the fastest "
                     "is kept): " + "; ".join(
                         f"{r.budget_j / 1e3:g} kJ ({r.result.stats['ocp_starts']}; kept "
                         f"{r.result.stats['ocp_start']})" for r in multi) + ".")
        L.append("")
    L.append("## Files\n")
    for k, p in paths.items():
        L.append(f"- `{p.name}`" + (" (main figure)" if k == "curve" else ""))
    L.append("")
    L.append("## Method notes\n")
    L.append("- Battery: open-circuit voltage and internal resistance, "
             "P_t = V I - R I^2, power drawn from the store V I (`hybridlap.energy`). "
             "Fuel: thermal efficiency and LHV, no idle flow.")
    L.append("- QSS rules (`qss.strategies`): the engine always at full load, the motor "
             "tops up where the rule allows, regeneration whenever braking; each rule's "
             "threshold is bisected until the net meets the budget.")
    L.append("- OCP (`ocp.solve(battery_budget=...)`): a battery-energy state integrated "
             "with the same trapezoid in time as the reported totals; the budget is an "
             "`opti.parameter`, so all budgets share one built problem. No load-point "
             "shifting is imposed over each interval (`ocp.budget`: an exact penalty, "
             "raised until the leak is under 1 J per lap), so odd-even chatter cannot "
             "shift load either (`lps_kj` in `laps.csv`: the leak). Starts: the best "
             "rule's lap at the same budget and the OCP lap without budget, both solved, "
             "the faster kept; if both end slower than "
             "the rule, the plain QSS lap too.")
    path = out / REPORT
    path.write_text("\n".join(L) + "\n", encoding="utf-8")
    return path


def _motor_zero_speed(veh: Vehicle, gearing: dict[str, float]) -> float:
    m = veh.motor
    return m.speed_zero_torque * veh.tyre.radius / (gearing["final_drive"]
                                                    * gearing["motor_ratio"])


def write_all(study: Study, out: Path) -> dict[str, Path]:
    """Write figures, the CSV table and the report; returns the paths by key."""
    out.mkdir(parents=True, exist_ok=True)
    paths = {"curve": plot_curve(study, out), "map": plot_map(study, out),
             "speed": plot_speed(study, out), "laps": write_csv(study, out)}
    paths["report"] = write_report(study, out, paths)
    return paths


def main(argv: Sequence[str] | None = None) -> int:
    """Run the energy study; return the exit status (0 ok, 2 bad arguments).

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments (default: ``sys.argv[1:]``); see ``--help``.
    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        prepare_out(args.out, args.force, STUDY_RUN_FILES, create=False)
        veh = hybridlap.load_vehicle(args.vehicle)
        track = hybridlap.load_track(args.track)
    except (_UsageError, InputError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    bar = Progress(total=None, unit="lap", desc="energy study", enabled=not args.quiet)
    try:
        study = run(veh, track, args.budgets_kj, args.final_drive, args.motor_ratio,
                    None if args.map_budget_kj is None else args.map_budget_kj * 1e3,
                    args.ocp_ds, width=args.width, with_ocp=not args.no_ocp,
                    quick=args.quick, progress=lambda label: bar.update(1))
    except InputError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    finally:
        bar.close()
    try:
        paths = write_all(study, Path(args.out))
        paths["run"] = write_run_json(args.out, PROG, args, {"vehicle": veh})
    except OSError as exc:
        print(f"{PROG}: error: cannot write to {args.out}: {exc.strerror or exc}",
              file=sys.stderr)
        return 2
    if not args.quiet:
        for b in study.budgets_j:
            cells = []
            for m in study.methods:
                r = study.row(m, b)
                cells.append(f"{m} {_f(r.result.lap_time) if r and r.ok else 'fail'}")
            print(f"{'unlimited' if math.isinf(b) else f'{b / 1e3:g} kJ':>10}: "
                  + ", ".join(cells))
        print(f"wrote {len(paths)} files to {args.out} in {study.timings['total_s']:.1f} s "
              f"(main figure: {paths['curve']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
