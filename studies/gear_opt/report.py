"""The gear study's findings and its ``report.md``."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from hybridlap.qss.optimize import RatioOptimum as Optimum

import hybridlap
from hybridlap import physics as ph
from hybridlap import qss
from hybridlap.params import G

from .config import (
    FIGURES,
    MAIN_FIGURE,
    OCP_DS_LIMITS,
    OCP_MAX_CPU_S,
    OCP_MAX_ITER,
    OCP_TABLES,
    OCP_TARGET_POINTS,
    PAPER_FINAL_DRIVES,
    PAPER_MOTOR_RATIOS,
    PAPER_OPTIMUM,
    QUICK_OCP_DS,
    TABLES,
)
from .study import (
    EXTEND_FACTOR,
    SINGLE_MOTOR_RATIO,
    START_FIXED,
    OCPCase,
    Study,
    geared,
    gearing_limits,
    lap_time,
    launch,
    modes_for,
    motor_launch_share,
    trace_stats,
)
from .tables import _at_bound, _it, _lap_or_status, _solve_s, gain_rows, racing_line_files


def findings(study: Study, traces14: Sequence[hybridlap.LapResult],
             traces15: Sequence[hybridlap.LapResult],
             curve16: tuple[np.ndarray, dict[str, np.ndarray]]) -> dict[str, Any]:
    """Check each of the paper's qualitative findings with numbers (main circuit).

    Parameters
    ----------
    study : Study
        The computed study.
    traces14, traces15 : sequence of LapResult
        The laps of Figures 14 (final drive 1, 12, 30 at motor reduction 2) and 15
        (motor reduction 2, 5, 15 at the optimum final drive), paper start.
    curve16 : (ndarray, dict)
        Figure 16's final-drive axis (-) and lap-time curves (s).

    Returns
    -------
    dict
        Plain numbers and flags, read by :func:`report_md`.
    """
    veh, main = study.vehicle, study.main
    racing = modes_for(main)[1]
    cp = study.case(main, "paper")
    o = cp.optimum
    fd_star = o.final_drive if o.success else veh.driveline.final_drive
    mr_p = PAPER_OPTIMUM[1]
    f: dict[str, Any] = {"racing": racing, "fd_star": fd_star, "mr_paper": mr_p}

    # top speed and traction per gearing, and the lap times the paper's gearing gives
    fds = sorted({1.0, float(veh.driveline.final_drive), round(fd_star, 6), 12.0, 30.0})
    f["gearings"] = [dict(fd=fd, mr=mr_p, **gearing_limits(veh, fd, mr_p),
                          t_paper=lap_time(veh, main, fd, mr_p, "paper"),
                          t_racing=lap_time(veh, main, fd, mr_p, racing)) for fd in fds]
    # the tyre radius that would let the paper's optimum reach our optimum's top speed
    v_need = max((r.top_speed for r in traces15 if r.success), default=math.nan)
    f["v_need"] = v_need
    ro = study.case(main, racing).optimum
    f["v_top_racing"] = qss.solve(geared(veh, ro.final_drive, ro.motor_ratio), main,
                                  start=racing).top_speed if ro.success else math.nan
    if veh.engine is not None and veh.gearbox is not None:
        f["r_need_engine"] = (v_need * veh.gearbox.primary * veh.gearbox.ratios[-1]
                              * PAPER_OPTIMUM[0] / veh.engine.rev_limit)
    if veh.motor is not None and math.isfinite(veh.motor.speed_limit):
        f["r_need_motor"] = v_need * PAPER_OPTIMUM[0] * PAPER_OPTIMUM[1] \
            / veh.motor.speed_limit

    # interior optimum in final drive: Figure 16's curves
    x16, curves = curve16
    f["interior"] = {}
    for key, t in curves.items():
        if np.any(np.isfinite(t)):
            k = int(np.nanargmin(t))
            f["interior"][key] = {"fd": float(x16[k]), "t": float(t[k]),
                                  "interior": 0 < k < x16.size - 1,
                                  "t_first": float(t[0]), "t_last": float(t[-1])}
    f["single_opt"] = {name: {m: study.case(main, m).single[name][2]
                              for m in modes_for(main) if name in study.case(main, m).single}
                       for name in ("engine_only", "motor_only")}

    # launch slopes at final drive 1, 12, 30 (paper start)
    f["launch"] = []
    for fd, res in zip(PAPER_FINAL_DRIVES, traces14, strict=True):
        row = dict(fd=fd, **launch(veh, fd, mr_p, "paper"))
        row.update(trace_stats(veh, res) if res.success else {})
        row["lap_time"] = res.lap_time
        f["launch"].append(row)
    l12, l30 = f["launch"][1], f["launch"][2]
    f["same_slope"] = bool(math.isclose(l12["a0"], l30["a0"], rel_tol=0.01)
                           and l12["tyre_share"] > 0.99 and l30["tyre_share"] > 0.99)
    f["fd30"] = dict(f["launch"][2], **gearing_limits(veh, PAPER_FINAL_DRIVES[2], mr_p))

    # motor reduction 2, 5, 15 at the optimum final drive
    f["motor"] = []
    for mr, res in zip(PAPER_MOTOR_RATIOS, traces15, strict=True):
        v_low = 0.0  # at low speed, where the motor's torque is highest
        row = dict(mr=mr, lap_time=res.lap_time, **gearing_limits(veh, fd_star, mr),
                   share=motor_launch_share(veh, fd_star, mr, v_low),
                   f_motor=float(ph.motor_force_max(np.array(v_low), fd_star, mr, veh)),
                   f_room=veh.tyre.mu_x * float(ph.normal_load(v_low, veh))
                   - float(ph.engine_force_max(np.array(v_low), fd_star, veh)))
        row.update(trace_stats(veh, res) if res.success else {})
        f["motor"].append(row)

    # the optimum per circuit (racing mode, and the extended search)
    f["circuits"] = []
    for track in study.tracks:
        for mode in modes_for(track):
            c = study.case(track, mode)
            best = c.extended if c.extended is not None else c.optimum
            f["circuits"].append({"name": track.name, "mode": mode, "length": track.length,
                                  "opt": c.optimum, "ext": c.extended, "best": best,
                                  "mean_speed": track.length / best.lap_time
                                  if best.success else math.nan})
    racing_fd = [r["best"].final_drive for r in f["circuits"]
                 if r["mode"] != "paper" and r["best"].success]
    racing_prod = [r["best"].final_drive * r["best"].motor_ratio for r in f["circuits"]
                   if r["mode"] != "paper" and r["best"].success]
    f["fd_span"] = (min(racing_fd), max(racing_fd)) if racing_fd else (math.nan, math.nan)
    f["prod_span"] = (min(racing_prod), max(racing_prod)) if racing_prod else (
        math.nan, math.nan)
    f["moves"] = bool(racing_fd) and f["fd_span"][1] > 1.1 * f["fd_span"][0]
    # trend of the best final drive against the circuit's mean speed
    pts = sorted((r["mean_speed"], r["best"].final_drive) for r in f["circuits"]
                 if r["mode"] != "paper" and r["best"].success)
    steps = np.sign(np.diff([p[1] for p in pts])) if len(pts) > 1 else np.array([])
    f["trend"] = int(steps[0]) if steps.size and np.all(steps == steps[0]) else 0
    return f


def _f(x: Any, spec: str = ".3g") -> str:
    """Format a number for the report; ``n/a`` for NaN, ``none`` for infinity."""
    if x is None:
        return "n/a"
    if isinstance(x, bool | np.bool_):
        return "yes" if x else "no"
    x = float(x)
    if math.isnan(x):
        return "n/a"
    if math.isinf(x):
        return "none"
    return format(x, spec)


def _pct(x: Any) -> str:
    return "n/a" if x is None or not math.isfinite(float(x)) else f"{100 * float(x):.0f} %"


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def _gear(o: Optimum | None) -> str:
    if o is None or not o.success:
        return "n/a"
    edge = f" (edge: {o.at_bound})" if o.at_bound else ""
    return f"FD {o.final_drive:.3f}, MR {o.motor_ratio:.3f}: {o.lap_time:.3f} s{edge}"


def _summary(study: Study, f: dict[str, Any]) -> str:
    """Return the report's summary bullets (the README quotes them)."""
    main = study.main
    racing = f["racing"]
    cp, cr = study.case(main, "paper").optimum, study.case(main, racing)
    g12 = {round(r["fd"], 6): r for r in f["gearings"]}[12.0]
    lines = [
        f"- The paper finds FD 12, MR 2 best on its 800 m circuit. With the car's data "
        f"(tyre radius {study.vehicle.tyre.radius:g} m) FD 12, MR 2 tops out at "
        f"{g12['v_top']:.2f} m/s ({g12['limit']}) and needs {_f(g12['t_paper'], '.1f')} s "
        f"on `{main.name}`; our best in the paper's ranges is {_gear(cp)} (paper start).",
    ]
    if cr.extended is not None and cr.extended.success:
        lines.append(
            f"- The {racing} lap's optimum sits on the lower edge of the paper's ranges "
            f"({_gear(cr.optimum)}). Searching below them: {_gear(cr.extended)}, "
            f"{cr.optimum.lap_time - cr.extended.lap_time:.3f} s faster.")
    la12, la30 = f["launch"][1], f["launch"][2]
    motor = "" if study.vehicle.motor is None else (
        f"; at MR 15 the tyre takes only {_pct(f['motor'][2]['share'])} of the motor's "
        f"low-speed force, and the motor's speed limit caps the car at "
        f"{f['motor'][2]['v_top']:.1f} m/s")
    lines.append(
        f"- The paper's qualitative findings {'hold' if f['same_slope'] else 'partly hold'}:"
        f" FD 12 and FD 30 launch at {la12['a0']:.2f} / {la30['a0']:.2f} m/s^2 (tyre limit "
        f"mu_x g - R/m = {la12['a_tyre']:.2f}); FD 30 is held at its "
        f"{f['fd30']['v_top']:.2f} m/s limit{motor}.")
    if f["moves"]:
        lines.append(
            f"- The optimum moves between circuits: best FD {_f(f['fd_span'][0])} to "
            f"{_f(f['fd_span'][1])} in the flying/standing mode"
            + (" (with the search beyond the swept ranges, where it found a better gearing)."
               if any(r["ext"] is not None for r in f["circuits"]) else "."))
    for oc in study.ocp[:1]:
        label, res = oc.joint
        if res is not None and res.success:
            g, gp = oc.gain
            lines.append(
                f"- With the track's width (OCP, racing line) the joint optimum on "
                f"`{oc.track.name}` is FD {res.params['final_drive']:.3f}, MR "
                f"{res.params['motor_ratio']:.3f}: {res.lap_time:.3f} s, "
                f"{100 * (oc.grid[2] - res.lap_time) / oc.grid[2]:.1f} % faster than the "
                f"QSS grid optimum ({oc.grid[2]:.3f} s on the centreline)"
                + (f"; the racing line alone is worth {gp:.1f} % ({g:.2f} s) at the QSS "
                   f"optimum's ratios." if math.isfinite(g) else "."))
        else:
            lines.append(f"- The joint OCP on `{oc.track.name}` did not converge "
                         f"({_lap_or_status(res)}).")
    gains = [r for r in gain_rows(study) if r[1] != "paper" and math.isfinite(r[15])]
    if gains:
        lo, hi = min(r[15] for r in gains), max(r[15] for r in gains)
        lines.append(
            f"- The hybrid (best gearing in the paper's ranges) is {lo:.1f} to {hi:.1f} % "
            f"faster than the same car without its motor (same mass, flying/standing laps).")
    return "\n".join(lines) + "\n"


def report_md(study: Study, f: dict[str, Any]) -> str:
    """Return ``report.md``: the paper's findings and ours, point by point."""
    veh, main = study.vehicle, study.main
    racing = f["racing"]
    cp, cr = study.case(main, "paper"), study.case(main, racing)
    mr_p, fd_star = f["mr_paper"], f["fd_star"]
    g = {round(r["fd"], 6): r for r in f["gearings"]}
    g12 = g[12.0]
    la1, la12, la30 = f["launch"]
    mo = f["motor"]
    fds, mrs = study.final_drives, study.motor_ratios
    mu_g = veh.tyre.mu_x * G
    out: list[str] = []
    w = out.append

    w(f"# Gear-ratio study: the paper's section 4 with QSS ({veh.name} car)\n")
    tm = study.timings
    total = time.perf_counter() - tm["start"] if "start" in tm else \
        tm.get("sweeps_s", math.nan) + tm.get("outputs_s", 0.0)
    w(f"Written by `python -m studies.gear_opt`{' --quick' if study.quick else ''} in "
      f"{total:.1f} s (QSS sweeps {tm.get('sweeps_s', math.nan):.1f} s, figures "
      f"{tm.get('outputs_s', math.nan):.1f} s"
      + (f"; the OCP, in parallel with both: {tm['ocp_s']:.1f} s" if "ocp_s" in tm else "")
      + "). "
      "Solvers: QSS (`qss.sweep` for the grids, `qss.solve` for the traces)"
      + ("; OCP (`ocp.solve`) for the joint optimum and the racing line" if study.ocp
         else "") + f". Main figure: `{MAIN_FIGURE}`.\n")
    w("## Summary\n")
    w(_summary(study, f))
    w("## Set-up\n")
    w(f"- Car `{veh.name}`: {veh.mass:g} kg, tyre radius {veh.tyre.radius:g} m, "
      f"mu_x {veh.tyre.mu_x:g} (traction limit mu_x g = {mu_g:.2f} m/s^2), "
      f"mu_y {veh.tyre.mu_y:g}.")
    w(f"- Grid: final drive {_f(fds[0])} to {_f(fds[-1])} ({fds.size} values) x motor "
      f"reduction {_f(mrs[0])} to {_f(mrs[-1])} ({mrs.size} values). The best grid point is "
      "refined by a dense grid over its neighbour cells and then Nelder-Mead (bounded), "
      "and kept only if no worse than every grid point.")
    w("- Start modes. **paper**: the paper's section 4.1, a single lap from s = 0 in 1st "
      "gear at 3,500 rpm (start speed "
      + (f"{ph.engine_tables(veh).u_launch:.2f}/FD m/s" if veh.engine else "0") +
      "), up-shift at 10,000 rpm, held at the 6th-gear rev limit. "
      "**flying**: a closed lap whose end speed equals its start speed; **standing**: "
      "from rest (the open acceleration run).")
    w(f"- Figures 14-17 (`{FIGURES['fig14']}` ... `{FIGURES['fig17']}`) use the paper "
      f"start on `{main.name}`, as the paper does; Figures 16 and 17 also draw the "
      f"{racing} lap (dashed). Figure 14 holds the motor reduction at the paper's 2, "
      f"Figure 15 the final drive at our paper-start optimum ({fd_star:.3g}). The map "
      f"`{FIGURES['map']}` shows both modes; `{FIGURES['circuits']}` compares circuits "
      "in the flying (standing) mode.\n")
    w(_table(["circuit", "length (m)", "closed", "modes"],
             [(t.name, f"{t.length:.1f}", _f(t.closed), ", ".join(modes_for(t)))
              for t in study.tracks]) + "\n")

    # ------------------------------------------------------------ point by point
    w("## The paper's findings and ours, point by point\n")
    ip_modes = [(m, f["interior"][f"{m}@{cp.optimum.motor_ratio:.4g}"])
                for m in modes_for(main) if f"{m}@{cp.optimum.motor_ratio:.4g}" in f["interior"]]
    eo = f["single_opt"].get("engine_only", {}).get("paper")
    rows = [
        (f"best gearing on `{main.name}` (the paper: its 800 m circuit)", "FD 12, MR 2",
         f"paper start: {_gear(cp.optimum)}; {racing}: {_gear(cr.optimum)}"
         + (f"; below the paper's ranges ({racing}): {_gear(cr.extended)}"
            if cr.extended else ""),
         "no: FD 12 cannot reach circuit speeds (see below)"),
        ("interior optimum in final drive", "yes (FD 12)",
         "; ".join(
             [f"hybrid at MR {cp.optimum.motor_ratio:.3g}, {m} start: best FD "
              f"{_f(ipm['fd'])} ({'interior' if ipm['interior'] else 'edge of the range'})"
              for m, ipm in ip_modes]
             + ([f"engine-only car: FD {eo.final_drive:.3f} "
                 f"({'interior' if not eo.at_bound else 'edge'})"] if eo else [])
             + ([f"hybrid below the ranges: FD {cr.extended.final_drive:.3f} (interior)"]
                if cr.extended is not None and not cr.extended.at_bound else [])),
         "yes" if ip_modes and all(ipm["interior"] for _, ipm in ip_modes) else
         "partly: the hybrid's is at or near FD " + _f(fds[0]) + " in the paper's ranges; "
         "the trade-off is real for the engine-only car and below the ranges"),
        ("FD 12 and 30 share the launch slope (traction-limited)", "yes",
         f"launch a: FD 12 {la12['a0']:.2f}, FD 30 {la30['a0']:.2f} m/s^2, both at the "
         f"tyre limit over {100 * min(la12['tyre_share'], la30['tyre_share']):.0f} % of "
         f"their speed range; FD 1 {la1['a0']:.2f} m/s^2 (tyre limit "
         f"{la12['a_tyre']:.2f})",
         "yes" if f["same_slope"] else "no"),
        ("FD 30 hits its speed limit", "yes",
         f"top speed {f['fd30']['v_top']:.2f} m/s ({f['fd30']['limit']}), held over "
         f"{100 * f['fd30'].get('at_top_speed', math.nan):.0f} % of the lap",
         "yes" if f["fd30"].get("at_top_speed", 0) > 0.5 else "partly"),
        ("high motor reduction wasted at the tyre limit", "yes (MR 15)",
         f"at FD {fd_star:.3g}: the tyre takes {_pct(mo[0]['share'])} / "
         f"{_pct(mo[1]['share'])} / {_pct(mo[2]['share'])} of the motor's low-speed "
         f"force at MR 2 / 5 / 15; top speed {mo[0]['v_top']:.1f} / {mo[1]['v_top']:.1f} / "
         f"{mo[2]['v_top']:.1f} m/s; lap {_f(mo[0]['lap_time'], '.2f')} / "
         f"{_f(mo[1]['lap_time'], '.2f')} / {_f(mo[2]['lap_time'], '.2f')} s",
         "yes, and worse: the motor's speed limit caps the car")
        if veh.motor is not None else
        ("high motor reduction wasted at the tyre limit", "yes (MR 15)", "no motor", "-"),
        ("the optimum moves between circuits", "(one circuit only)",
         f"flying/standing optimum FD {_f(f['fd_span'][0])} to {_f(f['fd_span'][1])}"
         + (" (beyond the swept ranges where better)"
            if any(r["ext"] is not None for r in f["circuits"]) else "") + ", "
         f"motor overall ratio MR x FD {_f(f['prod_span'][0])} to "
         f"{_f(f['prod_span'][1])}",
         "yes" if f["moves"] else "no"),
    ]
    w(_table(["finding", "paper", "ours", "agrees?"], rows) + "\n")

    # ------------------------------------------------------------ why FD 12 fails
    w("## Why the paper's optimum (FD 12, MR 2) is impossible with its own Table 3\n")
    if veh.engine is not None and veh.gearbox is not None and veh.motor is not None:
        gb, r = veh.gearbox, veh.tyre.radius
        w(f"With r = {r:g} m the speed at the 10,000 rpm rev limit in 6th gear is "
          f"v = omega r / (primary x gear6 x FD) = "
          f"{veh.engine.rev_limit * r / (gb.primary * gb.ratios[-1]):.1f} / FD m/s, and the "
          f"motor's {veh.motor.speed_limit * 30 / math.pi:.0f} rpm mechanical limit (no "
          f"clutch on the motor path) caps the car at "
          f"{veh.motor.speed_limit * r:.1f} / (MR x FD) m/s. At FD 12, MR 2 that is "
          f"{g12['v_rev6']:.2f} and {g12['v_motor_cap']:.2f} m/s: the car tops out at "
          f"{g12['v_top']:.2f} m/s ({g12['limit']}) and needs {_f(g12['t_paper'], '.1f')} s "
          f"for the lap (paper start). It is also traction-limited over its whole speed "
          f"range (the drive exceeds mu_x Fz up to {g12['v_traction']:.2f} m/s), so "
          f"nothing but its top speed matters.")
        if "r_need_engine" in f:
            w(f"For FD 12, MR 2 to reach the {f['v_need']:.1f} m/s our optimum reaches here, "
              f"the tyre radius would have to be {f['r_need_engine']:.2f} m (engine rev "
              f"limit) and {f['r_need_motor']:.2f} m (motor limit): no tyre radius of a "
              f"small race car fits, so the paper's optimum does not follow from its own "
              f"Table 3. We keep the model as printed and do not tune it.\n")
    w(_table(["FD", "MR", "v rev limit 6th (m/s)", "v motor limit (m/s)",
              "v top (m/s)", "set by", "traction-limited below (m/s)",
              "lap, paper start (s)", f"lap, {racing} (s)"],
             [(_f(r["fd"], ".4g"), _f(r["mr"], "g"), _f(r["v_rev6"], ".2f"),
               _f(r["v_motor_cap"], ".2f"), _f(r["v_top"], ".2f"), r["limit"],
               _f(r["v_traction"], ".2f") if r["v_traction"] > 0 else "never",
               _f(r["t_paper"], ".2f"),
               _f(r["t_racing"], ".2f")) for r in f["gearings"]]) + "\n")
    w("The paper's trade-off (a low FD gives little axle torque, a high FD a low top speed "
      "and wheelspin) is there, but at final drives of 1 to 3, not 12: the engine-only car "
      "has an interior optimum (table below), and the hybrid's optimum lies where the "
      "motor's speed limit, at MR x FD, still allows the circuit's top speed.\n")
    eo_r = f["single_opt"].get("engine_only", {}).get(racing)
    if eo_r is not None and eo_r.success and veh.motor is not None and cr.optimum.success \
            and "motor_ratio=min" in cr.optimum.at_bound:
        cap = ph.motor_speed_cap(eo_r.final_drive, float(mrs[0]), veh)
        w(f"Why the hybrid's optimum sits on the edge of the paper's ranges ({racing} lap): "
          f"the engine alone is best at FD {eo_r.final_drive:.3g}, but there the smallest "
          f"motor reduction of the range, MR {_f(mrs[0])}, caps the car at {cap:.1f} m/s "
          f"(motor {veh.motor.speed_limit * 30 / math.pi:.0f} rpm), below the "
          f"{f['v_top_racing']:.1f} m/s the lap reaches. The hybrid trades engine gearing "
          f"for motor speed and sits at FD {cr.optimum.final_drive:.3g}, MR "
          f"{cr.optimum.motor_ratio:.3g}, the lowest motor overall ratio the ranges allow."
          + (f" Below the ranges, MR {cr.extended.motor_ratio:.3g} lets the engine keep "
             f"FD {cr.extended.final_drive:.3g}, and the lap drops to "
             f"{cr.extended.lap_time:.3f} s "
             f"({cr.optimum.lap_time - cr.extended.lap_time:.3f} s faster)."
             if cr.extended is not None and cr.extended.success else "") + "\n")

    # ------------------------------------------------------------ launch
    w("## Launch slope at FD 1, 12 and 30 (Figure 14)\n")
    w(f"The acceleration at the start speed v0 (1st gear, 3,500 rpm) is "
      f"(min(F_drive, mu_x Fz) - R) / m; the traction-limited value is mu_x g - R/m. "
      f"'Tyre-limited share' is the share of the speed range from v0 to the top speed over "
      f"which the full-load drive exceeds mu_x Fz. Motor reduction {mr_p:g}.\n")
    w(_table(["FD", "v0 (m/s)", "F_drive(v0) (N)", "mu_x Fz (N)", "a(v0) (m/s^2)",
              "tyre limit (m/s^2)", "traction-limited at v0", "tyre-limited share",
              "top speed on the lap (m/s)", "lap (s)"],
             [(_f(r["fd"], "g"), _f(r["v0"], ".3f"), _f(r["f_drive"], ".0f"),
               _f(r["f_tyre"], ".0f"), _f(r["a0"], ".2f"), _f(r["a_tyre"], ".2f"),
               _f(r["traction_limited"]), _pct(r["tyre_share"]), _f(r.get("v_max"), ".2f"),
               _f(r["lap_time"], ".2f")) for r in f["launch"]]) + "\n")
    w(f"FD 12 and FD 30 {'share' if f['same_slope'] else 'do not share'} the launch slope: "
      f"both {'are' if la12['traction_limited'] and la30['traction_limited'] else 'are not'}"
      f" traction-limited, as the paper says. FD 1 launches at {la1['a0']:.2f} m/s^2, "
      f"below the tyre limit: its powertrain, not the tyre, limits it.\n")
    f30 = f["fd30"]
    reach = ""
    if f30["tyre_share"] > 0.99:  # traction-limited all the way: v^2 = v0^2 + 2 a s
        d = (f30["v_top"] ** 2 - f30["v0"] ** 2) / (2.0 * f30["a_tyre"])
        reach = f"reached within {100 * d:.0f} cm at the tyre limit and "
    w(f"**FD 30 hits its speed limit**: {f30['v_top']:.2f} m/s "
      f"({f30['limit']}; 6th-gear rev limit {f30['v_rev6']:.2f} m/s), {reach}held over "
      f"{100 * f30.get('at_top_speed', math.nan):.0f} % of the lap.\n")

    # ------------------------------------------------------------ motor reduction
    if veh.motor is not None:
        _motor_section(w, f, fd_star)
    return _report_tail(study, f, out)


def _motor_section(w: Callable[[str], None], f: dict[str, Any], fd_star: float) -> None:
    mo = f["motor"]
    w(f"## Motor reduction 2, 5 and 15 at FD {fd_star:.3g} (Figure 15)\n")
    w(_table(["MR", "lap, paper start (s)", "top speed (m/s)", "set by",
              "motor force at low speed (N)", "tyre room left by the engine (N)",
              "usable share of the motor force", "lap share tyre-limited accelerating"],
             [(_f(r["mr"], "g"), _f(r["lap_time"], ".2f"), _f(r["v_top"], ".2f"), r["limit"],
               _f(r["f_motor"], ".0f"), _f(r["f_room"], ".0f"), _pct(r["share"]),
               _pct(r.get("tyre_limited_accel", math.nan)))
              for r in mo]) + "\n")
    w("A high motor reduction multiplies the motor's force beyond what the tyre can "
      "transmit at low speed (wasted, as the paper says), and here it costs more than "
      "that: with the motor chained to the drive shaft, its mechanical speed limit caps "
      "the car's speed at a lower value the higher the reduction.\n")


def _ocp_check(study: Study) -> tuple[list[OCPCase], list[OCPCase], list[OCPCase]]:
    """Split the OCP cases by the joint optimum against the QSS grid optimum.

    Returns (no slower, slower, not converged).
    """
    ok, slower, failed = [], [], []
    for oc in study.ocp:
        res = oc.joint[1]
        if res is None or not res.success:
            failed.append(oc)
        elif res.lap_time <= oc.grid[2]:
            ok.append(oc)
        else:
            slower.append(oc)
    return ok, slower, failed


def _ocp_section(study: Study, w: Callable[[str], None]) -> None:
    """Write the report's OCP section: joint optimum vs QSS, racing-line gain, stats."""
    w("## The OCP: joint gear optimum and the racing line\n")
    if not study.ocp:
        w(f"Not run ({study.ocp_off or 'no closed circuit'}).\n")
        return
    fds, mrs = study.final_drives, study.motor_ratios
    w("`ocp.solve` (CasADi, Ipopt, trapezoidal collocation in s; states v, n, xi) with the "
      "track's width, minus half the car's, on each closed circuit in the flying lap. "
      f"**Joint optimum**: final drive ({_f(fds[0])} to {_f(fds[-1])}) and motor reduction "
      f"({_f(mrs[0])} to {_f(mrs[-1])}) free within the swept ranges, warm-started from "
      "`qss.solve` at the circuit's QSS grid optimum (and from the refined optimum where "
      "it differs). **Racing-line gain**: the OCP at the QSS refined optimum's fixed "
      "ratios with the width against the same OCP at zero width (`width=False`, the car "
      "on the centreline), (zero width - width) / zero width, on the same mesh. Mesh: "
      f"length / {OCP_TARGET_POINTS} clipped to {OCP_DS_LIMITS[0]:g}-"
      f"{OCP_DS_LIMITS[1]:g} m (`--ocp-ds` sets it"
      + (f"; `--quick`: {QUICK_OCP_DS:g} m, main circuit only" if study.quick else "")
      + f"). Each Ipopt call stops at {OCP_MAX_ITER} iterations or {OCP_MAX_CPU_S:g} s of "
      "CPU time, "
      "without `ocp.solve`'s own recovery, to bound the study's time; instead, if the "
      "fixed-ratio solve beats every joint solve (or none converged), the joint solve "
      "runs again from that racing line. A solve that does not converge is listed with "
      "Ipopt's status, never with a lap time.\n")
    rows = []
    for oc in study.ocp:
        label, res = oc.joint
        ok = res is not None and res.success
        d = res.lap_time - oc.grid[2] if ok else math.nan
        joint = (f"FD {res.params['final_drive']:.3f}, MR {res.params['motor_ratio']:.3f}: "
                 f"{res.lap_time:.3f} s" if ok else _lap_or_status(res))
        rows.append((oc.track.name, oc.mode, f"{oc.ds:g} m ({oc.n_points})",
                     f"FD {oc.grid[0]:.3f}, MR {oc.grid[1]:.3f}: {oc.grid[2]:.3f} s",
                     f"FD {oc.refined[0]:.3f}, MR {oc.refined[1]:.3f}: {oc.refined[2]:.3f} s",
                     joint, f"{d:+.3f} s ({100 * d / oc.grid[2]:+.1f} %)" if ok else "-",
                     label, res.status if res is not None else "not run",
                     " / ".join(str(_it(r)) for _, r in oc.runs) or "-",
                     " / ".join(f"{_solve_s(r):.1f}" for _, r in oc.runs) or "-"))
    w(_table(["circuit", "mode", "OCP mesh (points)", "QSS grid optimum",
              "QSS refined optimum", "OCP joint optimum", "OCP - QSS grid",
              "best joint solve from", "Ipopt status", "iterations (each joint solve)",
              "solve time (s)"], rows) + "\n")
    good, slower, failed = _ocp_check(study)
    n = len(study.ocp)
    if slower:
        verdict = "FAILS"
    elif failed:
        verdict = "holds where the OCP converged" if good else \
            "not checked, no joint OCP solve converged"
    else:
        verdict = "holds"
    parts = [f"{oc.track.name} {oc.joint[1].lap_time:.3f} <= {oc.grid[2]:.3f} s"
             for oc in good]
    parts += [f"{oc.track.name} {oc.joint[1].lap_time:.3f} > {oc.grid[2]:.3f} s (SLOWER)"
              for oc in slower]
    parts += [f"{oc.track.name}: not checked, the OCP failed ({_lap_or_status(oc.joint[1])})"
              for oc in failed]
    w(f"**Check: the joint OCP optimum is never slower than the best QSS grid point: "
      f"{verdict}** ({len(good)} of {n} circuits: " + "; ".join(parts) + "). "
      "It should hold: the OCP adds the racing line and moves the ratios locally. On the "
      "OCP's own mesh, QSS at the grid optimum laps in "
      + ", ".join(f"{oc.track.name} {_f(oc.qss_mesh.get('grid'), '.3f')} s"
                  for oc in study.ocp)
      + " (the resampled mesh smooths the curvature peaks a little).\n")
    polished = [oc.track.name for oc in study.ocp if oc.joint[0] == START_FIXED]
    if polished:
        w(f"On {', '.join(polished)} the first joint solve stopped in a slower local optimum "
          "of the racing line than the fixed-ratio solve; the joint solve started from "
          "that line gives the joint optimum above.\n")
    edge = []
    for oc in study.ocp:
        r = oc.joint[1]
        b = _at_bound(r.params["final_drive"], r.params["motor_ratio"], fds, mrs, 1e-5) \
            if r is not None and r.success else ""
        if b:
            edge.append(f"{oc.track.name} ({b})")
    if edge:
        w("The joint optimum sits on the edge of the swept ranges on " + ", ".join(edge)
          + ", as QSS's does: with the racing line too, the car wants a lower motor "
          "overall ratio than the ranges allow (see the extended QSS search above).\n")
    w("### Racing-line gain at the QSS optimum's ratios\n")
    rows = []
    for oc in study.ocp:
        g, gp = oc.gain
        qm = oc.qss_mesh.get("refined", math.nan)
        z = oc.zero
        gap = 100.0 * (z.lap_time - qm) / qm if z is not None and z.success else math.nan
        src, wd = oc.width_best
        rows.append((oc.track.name, f"FD {oc.refined[0]:.3f}, MR {oc.refined[1]:.3f}",
                     _lap_or_status(oc.zero), _lap_or_status(wd) + (
                         f" ({src})" if src != "fixed-ratio solve" else ""),
                     f"{g:.3f} s ({gp:.1f} %)" if math.isfinite(g) else "-",
                     f"{_f(qm, '.3f')} s", _f(gap, "+.2f") + " %" if math.isfinite(gap)
                     else "-",
                     f"{_it(wd)} / {_it(oc.zero)}",
                     f"{_solve_s(wd):.1f} / {_solve_s(oc.zero):.1f}",
                     f"`{racing_line_files(oc)[0]}`"))
    w(_table(["circuit", "ratios (QSS optimum)", "OCP, zero width", "OCP, with width",
              "racing-line gain", "QSS on the OCP mesh", "zero-width OCP vs QSS",
              "iterations (width / zero)", "solve time (s) (width / zero)", "figure"],
             rows) + "\n")
    w("At zero width the OCP solves the QSS problem on the centreline; their gap on the "
      "same mesh is the transcription's error, so the gain measures the racing line "
      "alone. Solve times are wall times in the worker processes (they share the cores "
      "with each other and with the figures); CPU time of each circuit's jobs "
      "(joint + fixed-ratio with width, zero width): "
      + ", ".join(f"{oc.track.name} " + " + ".join(f"{oc.cpu_s.get(k, math.nan):.1f}"
                                                    for k in ("joint", "zero")) + " s"
                  for oc in study.ocp) + ".\n")
    if study.ocp_off:
        w(f"Not run on: {study.ocp_off}.\n")


def _report_tail(study: Study, f: dict[str, Any], out: list[str]) -> str:
    veh, mrs = study.vehicle, study.motor_ratios
    w = out.append
    # ------------------------------------------------------------ circuits
    w("## The optimum per circuit\n")
    w("Within the swept ranges, and (flying/standing laps whose optimum sits on a lower "
      f"edge) with both ranges extended down to {EXTEND_FACTOR:g} x their lower ends. The "
      "paper start is not extended: its start speed grows as 1/FD, so a lower FD would "
      "'win' by the start rule.\n")
    w(_table(["circuit", "length (m)", "mode", "optimum in the swept ranges",
              "extended search", "mean speed at the best (m/s)"],
             [(r["name"], f"{r['length']:.0f}", r["mode"], _gear(r["opt"]),
               _gear(r["ext"]) if r["ext"] else "-", _f(r["mean_speed"], ".2f"))
              for r in f["circuits"]]) + "\n")
    trend = {-1: "the faster the circuit (mean speed), the lower the best final drive.",
             1: "the faster the circuit (mean speed), the higher the best final drive.",
             0: "with no monotonic trend against the circuit's mean speed."}[f["trend"]]
    w(f"The best final drive {'moves' if f['moves'] else 'barely moves'}: from "
      f"{_f(f['fd_span'][0])} to {_f(f['fd_span'][1])} between circuits in the "
      f"flying/standing mode (motor overall ratio MR x FD {_f(f['prod_span'][0])} to "
      f"{_f(f['prod_span'][1])}), " + trend + "\n")

    # ------------------------------------------------------------ the OCP
    _ocp_section(study, w)

    # ------------------------------------------------------------ hybrid gain
    gains = gain_rows(study)
    if gains:
        w("## The hybrid against the same car without its motor, and without its engine\n")
        w(f"Same mass ({veh.mass:g} kg) for all three: only the motor (and battery), or "
          "the engine and gearbox, are removed. Each car at its own optimum final drive "
          f"(motor-only: MR fixed at {SINGLE_MOTOR_RATIO:g}, so FD is its overall ratio; "
          "it has no 1st gear, so it has no paper start). Positive gain: the hybrid is "
          "faster. In the paper start the start speed, 3,500 rpm in 1st gear, depends on "
          "each car's final drive; the flying/standing rows compare like with like.\n")
        def pair(a: Any, b: Any, sa: str = ".3f", sb: str = ".3f", unit: str = "") -> str:
            if not (math.isfinite(float(a)) and math.isfinite(float(b))):
                return "-"
            return f"{_f(a, sa)}, {_f(b, sb)}{unit}"

        w(_table(["circuit", "mode", "hybrid (s)", "engine only: FD, lap (s)",
                  "motor only: ratio, lap (s)", "gain vs engine only (s, %)",
                  "gain vs motor only (s, %)", "hybrid, extended: lap (s)",
                  "extended gain vs engine only (s, %)"],
                 [(r[0], r[1], _f(r[5], ".3f"), pair(r[6], r[7]), pair(r[11], r[12]),
                   pair(r[14], r[15], "+.3f", "+.1f", " %"),
                   pair(r[16], r[17], "+.3f", "+.1f", " %"),
                   _f(r[20], ".3f") if math.isfinite(r[20]) else "-",
                   pair(r[21], r[22], "+.3f", "+.1f", " %")) for r in gains]) + "\n")
        neg = [r for r in gains if r[14] < 0]
        if neg:
            w("Where the gain over the engine-only car is negative, the paper's motor-"
              "reduction range (MR >= " + _f(mrs[0]) + ") forces a motor speed limit "
              "below the circuit's speeds at the gearing the engine wants; the extended "
              "search (MR below the range) shows what the hybrid can do.\n")

    # ------------------------------------------------------------ files
    w("## Files\n")
    w(f"- `{TABLES['grid']}`: every grid point (circuit, mode, final_drive, motor_ratio, "
      "lap_time_s, success; an empty lap time where the car cannot finish).")
    w(f"- `{TABLES['optimum']}`: grid and refined optimum per circuit and mode "
      "(`solver` = qss), and the joint OCP optimum per circuit (`solver` = ocp; its "
      "`grid_*` columns are the QSS grid optimum it starts from).")
    w(f"- `{TABLES['gain']}`: hybrid vs engine-only vs motor-only.")
    if study.ocp:
        w(f"- `{OCP_TABLES['racing_line']}`: the OCP at the QSS optimum's ratios, with "
          "and without the track's width, and the racing-line gain.")
        for oc in study.ocp:
            fig, traj = racing_line_files(oc)
            w(f"- `{fig}`, `{traj}`: the racing line on `{oc.track.name}` (s, t, x, y, "
              "n, xi, v of the joint optimum)")
    for k, name in FIGURES.items():
        w(f"- `{name}`" + (" (main figure)" if name == MAIN_FIGURE else "") + f" [{k}]")
    w("")
    return "\n".join(out) + "\n"
