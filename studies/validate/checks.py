"""The check categories of ``python -m studies.validate``.

Each category has a ``plan`` (the laps it needs, solved once for the whole run) and a
``check`` (the rows of ``checks.csv``, and its part of the report with figures). The
registry :data:`CATEGORIES` keeps the order of the report; ``plausibility`` and
``reference`` come last because they look at every lap the others computed.

Tolerances are module constants, each with the reason it has that size.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hybridlap import LapResult, Track, Vehicle
from hybridlap import physics as ph
from hybridlap.params import G
from hybridlap.result import CAPPED_SHARE

from .._plotting import figure as _figure
from .._plotting import style_axes
from . import core as vc
from .core import (
    Check,
    Context,
    LapRequest,
    check_ge,
    check_gt,
    check_le,
    check_true,
    info,
    ocp_request,
    qss_request,
    rel,
    skipped,
)

# ---------------------------------------------------------------------------------
# tolerances (relative unless a unit is given)
# ---------------------------------------------------------------------------------
#: QSS on a circle is a constant speed from the closed-form ellipse root: round-off only
TOL_CIRCLE_QSS = 1e-6
#: OCP on a circle: Ipopt's tolerance (1e-8 on scaled variables) plus its control smoothing
TOL_CIRCLE_OCP = 1e-5
#: straight line vs solve_ivp, per metre of mesh spacing: a first-order bound on the
#: solvers' trapezoidal step in v^2, whose error is first order where the force has
#: kinks (the traction limit, the gear shifts: a third of the force lost within 250 rpm)
#: and second order elsewhere (the convergence study in the report)
TOL_STRAIGHT_PER_M = 1e-2
#: time to 99 % of top speed, per metre: it ends inside the rev-limit band, steeper still
TOL_TOP_PER_M = 2e-2
#: OCP vs QSS at zero width: the same discretisation (the trapezoidal energy form is the
#: QSS Heun step); QSS switches between full drive and full braking at mesh points only
TOL_GAP = 1e-3
#: mesh convergence: lap-time change between the two finest meshes
TOL_MESH = 1e-3
#: the same in the corner-limited regime, per metre of the finer mesh's spacing: there the
#: lap converges at first order (a corner's entry moves by up to a step with the mesh:
#: 0.3 % at the bundled 0.5 m, docs/validation.md), which the speed cap hides
TOL_MESH_PER_M = 1e-2
#: the racing line cannot be slower than the centreline (which it contains), up to
#: Ipopt's tolerance
TOL_GAIN = 1e-6
#: QSS along the OCP path vs the OCP lap: the two solvers differ where the OCP's path
#: curvature changes within a step; the DESIGN.md trap (curvature rebuilt from x, y)
#: costs +0.8 %
TOL_PATH = 1e-3
#: logged Paul Ricard lap: the imported curvature (yaw rate / speed, 0.1 s filter) vs the
#: logged lateral acceleration / v^2 (an accelerometer: 0.01 G resolution, body roll)
TOL_LOGGED_CORR = 0.97
TOL_LOGGED_RMS = 0.25
#: the importer vs our own yaw rate / speed (unfiltered): the 0.1 s filter only
TOL_YAW_CORR = 0.99
TOL_YAW_RMS = 0.15
#: plausibility: 1e-6 (speeds and usage relative; forces relative to m g)
TOL_PLAUS = 1e-6
#: work-energy balance: exact at the discrete level for both solvers (Ipopt tolerance)
TOL_WORK = 1e-5
#: energy totals vs our own integral of the power channels (0.1 %)
TOL_ENERGY = 1e-3
#: reference export: t from integrating v along the x, y path vs its t column (chords
#: vs arcs and the trapezoidal rule: second order in the spacing)
TOL_REF_T = 2e-3
#: racing line inside the edges, and the car's body inside them (m; the centreline is a
#: spline through the track points, good to a few mm)
TOL_EDGE_M = 0.02

#: public Formula Student figures (../shared/data/README.md)
FS_ACCEL_FSAE_A = 3.816  #: s, FSAE Australasia 2016 acceleration win
FS_SKIDPAD_FSAE_A = 4.974  #: s, FSAE Australasia 2016 skidpad win
FS_ACCEL_HYBRID = 5.857  #: s, Formula Hybrid acceleration win (hybrid class)

#: fraction of the straight-line top speed that defines "time to top speed"
TOP_FRACTION = 0.99
#: straight (m) on which the distance to that speed is found when 75 m is not enough
L_TOP_PROBE = 2000.0

#: resolution of the report's figures (dots per inch): small PNGs for the repository
FIG_DPI = 100


def figure(path: Path, *args: Any, **kw: Any) -> Any:
    """:func:`studies._plotting.figure` at :data:`FIG_DPI`."""
    kw.setdefault("dpi", FIG_DPI)
    return _figure(path, *args, **kw)


def _fig(ctx: Context, name: str) -> Path:
    return Path(ctx.out) / name


def _img(name: str, alt: str) -> str:
    return f"![{alt}]({name})"


def _ok(res: LapResult | None) -> bool:
    return res is not None and res.success


def _lt(res: LapResult | None) -> float:
    return res.lap_time if _ok(res) else math.nan  # type: ignore[union-attr]


def _status(res: LapResult | None) -> str:
    return "not solved" if res is None else (res.status if not res.success else "ok")


# =================================================================================
# exact solutions
# =================================================================================
def _circle_cases(ctx: Context) -> list[tuple[str, float, Track, LapRequest, LapRequest]]:
    def build() -> list:
        out = []
        for car in ("paper", "paper_aero", vc.CORNER_CAR):
            veh = ctx.car(car)
            for r in ctx.settings.circle_radii:
                tr = vc.circle(r, ctx.settings.circle_n, 0.5 * veh.width)
                key = f"exact/circle/{car}/R={r:g}"
                out.append((car, r, tr, qss_request(key, veh, tr, start="flying"),
                            ocp_request(key, veh, tr, start="flying", width=False)))
        return out
    return ctx.memo("circle_cases", build)


def _straight_refs(ctx: Context) -> dict[str, Any]:
    """ODE references and straights per car: 75 m and time to top speed."""
    def build() -> dict[str, Any]:
        S = ctx.settings
        out = {}
        for car in ("paper", "paper_engine_only", vc.CORNER_CAR):
            veh = ctx.car(car)
            vtop = vc.top_speed_ref(veh)
            ref = vc.straight_line_ode(veh, length=75.0, v_target=TOP_FRACTION * vtop)
            x99 = ref.x_target
            if not math.isfinite(x99):  # not reached within 75 m: where is it reached?
                x99 = vc.straight_line_ode(veh, length=L_TOP_PROBE,
                                           v_target=TOP_FRACTION * vtop).x_target
            # the 75 m run covers the time to top speed if 99 % comes early enough
            l_top = 75.0 if x99 <= 60.0 else float(math.ceil(1.3 * x99 + 10.0))
            ref_top = ref if l_top == 75.0 else vc.straight_line_ode(
                veh, length=l_top, v_target=TOP_FRACTION * vtop)
            tq, to = vc.straight(75.0, S.straight_ds_qss), vc.straight(75.0, S.straight_ds_ocp)
            reqs = {"qss75": qss_request(f"exact/straight75/{car}", veh, tq, start="standing"),
                    "ocp75": ocp_request(f"exact/straight75/{car}", veh, to, start="standing",
                                         width=False)}
            if l_top == 75.0:
                reqs["qss_top"], reqs["ocp_top"] = reqs["qss75"], reqs["ocp75"]
            else:
                tq2 = vc.straight(l_top, S.straight_ds_qss)
                to2 = vc.straight(l_top, S.top_ds_ocp or S.straight_ds_ocp)
                reqs["qss_top"] = qss_request(f"exact/straight_top/{car}", veh, tq2,
                                              start="standing")
                reqs["ocp_top"] = ocp_request(f"exact/straight_top/{car}", veh, to2,
                                              start="standing", width=False)
            study = {ds: reqs["qss75"] if ds == S.straight_ds_qss else
                     qss_request(f"exact/straight75_ds/{car}/ds={ds:g}", veh,
                                 vc.straight(75.0, ds), start="standing")
                     for ds in S.qss_ds_study}
            # QSS on the OCP's own mesh: isolates the solvers' difference from the mesh's
            reqs["qss_same"] = study.get(S.straight_ds_ocp) or qss_request(
                f"exact/straight75_ds/{car}/ds={S.straight_ds_ocp:g}", veh, to,
                start="standing")
            out[car] = dict(veh=veh, vtop=vtop, ref=ref, ref_top=ref_top, l_top=l_top,
                            reqs=reqs, study=study)
        return out
    return ctx.memo("straight_refs", build)


def plan_exact(ctx: Context) -> list[LapRequest]:
    """Circles (two cars x radii) and straights (two cars), QSS and OCP."""
    reqs: list[LapRequest] = []
    for *_, q, o in _circle_cases(ctx):
        reqs += [q, o]
    for d in _straight_refs(ctx).values():
        reqs += list(d["reqs"].values()) + list(d["study"].values())
    return reqs


def check_exact(ctx: Context) -> list[Check]:
    """Steady circles, the 75 m straight and the time to top speed against exact answers."""
    cat = "exact"
    rows: list[Check] = []
    circ_plot: dict[str, list] = {}
    lines = ["| car | R (m) | exact v (m/s) | limited by | exact lap (s) | QSS lap (s) "
             "| OCP lap (s) |", "|---|---|---|---|---|---|---|"]
    for car, r, _tr, q, o in _circle_cases(ctx):
        veh = ctx.cars[car]
        v_ex, lim = vc.circle_speed_exact(r, veh)
        t_ex = 2.0 * math.pi * r / v_ex
        rq, ro = ctx.lap(q), ctx.lap(o)
        tq, to = _lt(rq), _lt(ro)
        d = f"exact {t_ex:.6f} s (v {v_ex:.5f} m/s, {lim}); "
        rows.append(check_le(cat, f"circle R={r:g} m, {car}: QSS lap time", rel(tq, t_ex),
                             TOL_CIRCLE_QSS, "-", d + f"QSS {tq:.6f} s [{_status(rq)}]"))
        rows.append(check_le(cat, f"circle R={r:g} m, {car}: OCP lap time", rel(to, t_ex),
                             TOL_CIRCLE_OCP, "-", d + f"OCP {to:.6f} s [{_status(ro)}]"))
        lines.append(f"| {car} | {r:g} | {v_ex:.4f} | {lim} | {t_ex:.4f} | {tq:.4f} | "
                     f"{to:.4f} |")
        circ_plot.setdefault(car, []).append((r, v_ex, 2 * math.pi * r / tq if tq else math.nan,
                                              2 * math.pi * r / to if to else math.nan))
    # the corner-limited regime's circles must be limited by the tyres, not the top speed
    corner = ctx.car(vc.CORNER_CAR)
    lims = [(r, *vc.circle_speed_exact(r, corner)) for r in ctx.settings.circle_radii]
    capped = [f"R={r:g} m" for r, _v, lim in lims if lim != "friction ellipse"]
    rows.append(check_true(cat, f"circles, {vc.CORNER_CAR}: every radius limited by the "
                           "friction ellipse, not the top speed", not capped,
                           f"top speed {vc.top_speed_ref(corner):.3f} m/s; circle speeds "
                           + ", ".join(f"R={r:g} m {v:.3f} m/s" for r, v, _ in lims)
                           + (f"; capped: {', '.join(capped)}" if capped else "")))
    # straights
    sl = ["| car | top speed (m/s) | exact 75 m (s) | QSS (s) | OCP (s) | exact t99 (s) "
          "| QSS t99 (s) | OCP t99 (s) | OCP 75 m iterations | OCP 75 m solve (s) |",
          "|---|---|---|---|---|---|---|---|---|---|"]
    refs = _straight_refs(ctx)
    for car, d in refs.items():
        ref, ref_top, vtop = d["ref"], d["ref_top"], d["vtop"]
        rq, ro = ctx.lap(d["reqs"]["qss75"]), ctx.lap(d["reqs"]["ocp75"])
        tq, to = _lt(rq), _lt(ro)
        det = f"solve_ivp {ref.time_at:.5f} s ({ref.nfev} evaluations); "
        dq, do = ctx.settings.straight_ds_qss, ctx.settings.straight_ds_ocp
        rows.append(check_le(cat, f"straight 75 m from rest, {car}: QSS time",
                             rel(tq, ref.time_at), TOL_STRAIGHT_PER_M * dq, "-",
                             det + f"QSS {tq:.5f} s at ds {ctx.settings.straight_ds_qss:g} m"))
        rows.append(check_le(cat, f"straight 75 m from rest, {car}: OCP time",
                             rel(to, ref.time_at), TOL_STRAIGHT_PER_M * do, "-",
                             det + f"OCP {to:.5f} s at ds {ctx.settings.straight_ds_ocp:g} m "
                             f"[{_status(ro)}]"))
        vt = TOP_FRACTION * vtop
        rqt, rot = ctx.lap(d["reqs"]["qss_top"]), ctx.lap(d["reqs"]["ocp_top"])
        tq99 = vc.time_to_speed(rqt, vt) if _ok(rqt) else math.nan
        to99 = vc.time_to_speed(rot, vt) if _ok(rot) else math.nan
        det = (f"time to {TOP_FRACTION:.0%} of the top speed {vtop:.4f} m/s: solve_ivp "
               f"{ref_top.t_target:.5f} s (at {ref_top.x_target:.2f} m); ")
        rows.append(check_le(cat, f"time to top speed, {car}: QSS",
                             rel(tq99, ref_top.t_target), TOL_TOP_PER_M * dq, "-",
                             det + f"QSS {tq99:.5f} s"))
        do_top = float(np.mean(d["reqs"]["ocp_top"].track.ds))
        rows.append(check_le(cat, f"time to top speed, {car}: OCP",
                             rel(to99, ref_top.t_target), TOL_TOP_PER_M * do_top, "-",
                             det + f"OCP {to99:.5f} s at ds {do_top:.3g} m"))
        rs = ctx.lap(d["reqs"]["qss_same"])
        ts = _lt(rs)
        rows.append(check_le(cat, f"straight 75 m from rest, {car}: |OCP - QSS| / QSS on the "
                             f"same mesh (ds {do:g} m)", rel(to, ts), TOL_GAP, "-",
                             f"QSS {ts:.5f} s, OCP {to:.5f} s: both step v^2 trapezoidally "
                             "in s (QSS by Heun's explicit step, the OCP implicitly); they differ "
                             "where the force changes steeply within a step (the standing "
                             "start, the gear shifts)"))
        sl.append(f"| {car} | {vtop:.4f} | {ref.time_at:.4f} | {tq:.4f} | {to:.4f} | "
                  f"{ref_top.t_target:.4f} | {tq99:.4f} | {to99:.4f} | "
                  f"{ro.stats.get('iterations', '-')} | "
                  f"{ctx.record(d['reqs']['ocp75'].key).wall_s:.1f} |")
    # convergence study (QSS vs ds)
    conv = {car: [(ds, rel(_lt(ctx.lap(r)), d["ref"].time_at)) for ds, r in d["study"].items()]
            for car, d in refs.items()}
    for car, pts in conv.items():
        ds_c, e_c = pts[0]
        ds_f, e_f = pts[-1]
        order = math.log(e_c / e_f) / math.log(ds_c / ds_f) if e_c > 0 and e_f > 0 else \
            math.nan
        rows.append(info(cat, f"straight 75 m, {car}: QSS observed order of convergence",
                         order, f"info: error {e_c:.2e} at ds {ds_c:g} m, {e_f:.2e} at "
                         f"ds {ds_f:g} m", "-"))
    _plot_exact(ctx, circ_plot, refs, conv)
    ctx.add_section(cat, "\n".join([
        "Steady circles: the exact speed solves the friction ellipse with drive balancing "
        "drag and rolling resistance, `(R(v)/(mu_x Fz))^2 + (m v^2/(r mu_y Fz))^2 = 1`, by "
        "`scipy.optimize.brentq` (capped at the straight-line top speed); lap time "
        f"`2 pi r / v`. Cars: `paper`, and `paper_aero` = `paper` with `aero.cl_a = "
        f"{vc.AERO_CL_A:g}` m^2 by override. Flying laps, zero width.", "",
        *lines, "", _img("exact_circle.png", "steady circle speed"), "",
        "Straight line from rest: `scipy.integrate.solve_ivp` (DOP853, rtol 1e-10) on "
        "`m dv/dt = min(drive_force_max(v), mu_x Fz(v)) - R(v)`, held at the top speed "
        "once reached. `paper_engine_only` is `paper` with its motor removed "
        "(`to_dict`/`vehicle_from_dict`, same mass). *Time to top speed* is the time from "
        f"rest to {TOP_FRACTION:.0%} of `physics.top_speed` at the car's gearing (the "
        "hybrid reaches its motor's mechanical speed limit; the engine-only car "
        "approaches its 6th-gear rev limit).", "", *sl, "",
        _img("exact_straight.png", "straight-line run"), ""]))
    return rows


def _plot_exact(ctx: Context, circ: dict, refs: dict, conv: dict) -> None:
    with figure(_fig(ctx, "exact_circle.png")) as (fig, ax):
        for car, pts in circ.items():
            pts = sorted(pts)
            rr = np.geomspace(min(p[0] for p in pts), max(p[0] for p in pts), 80)
            ve = [vc.circle_speed_exact(x, ctx.cars[car])[0] for x in rr]
            ax.plot(rr, ve, label=f"exact, {car}")
            ax.plot([p[0] for p in pts], [p[2] for p in pts], "o", mfc="none",
                    label=f"QSS, {car}")
            ax.plot([p[0] for p in pts], [p[3] for p in pts], "x", label=f"OCP, {car}")
        ax.set_xscale("log")
        style_axes(ax, "circle radius r (m)", "steady speed 2 pi r / lap time (m/s)",
                   "Steady circle: exact, QSS and OCP")
    with figure(_fig(ctx, "exact_straight.png"), 1, 2, figsize=(11, 4.2)) as (fig, axes):
        ax = axes[0]
        for car, d in refs.items():
            ref = d["ref"]
            ax.plot(ref.x, ref.v, label=f"solve_ivp, {car}")
            rq, ro = ctx.lap(d["reqs"]["qss75"]), ctx.lap(d["reqs"]["ocp75"])
            if _ok(rq):
                ax.plot(rq.s, rq.v, "--", label=f"QSS, {car}")
            if _ok(ro):
                ax.plot(ro.s[::4], ro.v[::4], ".", ms=3, label=f"OCP, {car}")
        ax.set_xlim(0, 75)
        style_axes(ax, "distance x (m)", "speed v (m/s)", "75 m from rest")
        ax = axes[1]
        for car, pts in conv.items():
            ax.loglog([p[0] for p in pts], [max(p[1], 1e-12) for p in pts], "o-",
                      label=f"QSS, {car}")
        dd = np.array([p[0] for pts in conv.values() for p in pts])
        dd = np.geomspace(dd.min(), dd.max(), 20)
        ax.loglog(dd, TOL_STRAIGHT_PER_M * dd, "k:", lw=0.8, label="tolerance (1e-2 ds/m)")
        style_axes(ax, "QSS spacing ds (m)", "|t_QSS - t_exact| / t_exact (-)",
                   "QSS 75 m time error vs spacing")


# =================================================================================
# QSS against OCP
# =================================================================================
def _circuit_names(ctx: Context) -> list[str]:
    def build() -> list[str]:
        import hybridlap

        if ctx.settings.circuits is not None:
            return list(ctx.settings.circuits)
        return [n for n in hybridlap.bundled_tracks() if ctx.track(n).closed]
    return ctx.memo("circuit_names", build)


def _circuit_mesh(ctx: Context, name: str, car: str = "paper") -> Track:
    S = ctx.settings
    tr = ctx.track(name)
    if name == S.mesh_track:
        return ctx.memo(f"mesh/{name}/{S.circuit_mesh_n}",
                        lambda: vc.mesh(tr, n=S.circuit_mesh_n))
    # the corner-limited car converges more slowly in the mesh: its own, finer spacing
    fine = car == vc.CORNER_CAR and S.corner_circuit_ds is not None
    ds = vc.spacing(tr.length, S.corner_circuit_ds if fine else S.circuit_ds,
                    S.circuit_max_points)
    return ctx.memo(f"mesh/{name}/ds={ds:g}", lambda: vc.mesh(tr, ds=ds))


def _zero_width(ctx: Context, tr: Track, car: str = "paper") -> tuple[LapRequest, LapRequest]:
    veh = ctx.car(car)
    key = f"circuit/{car}/{tr.name}/N={tr.n}"
    return (qss_request(key, veh, tr, start="flying"),
            ocp_request(key, veh, tr, start="flying", width=False))


def _mesh_cases(ctx: Context) -> list[tuple[int, Track]]:
    S = ctx.settings
    tr = ctx.track(S.mesh_track)
    return [(n, ctx.memo(f"mesh/{S.mesh_track}/{n}", lambda n=n: vc.mesh(tr, n=n)))
            for n in S.mesh_n]


#: the two regimes of the mesh and path checks: the paper car at its own gearing (held
#: at the motor's speed cap on most of each circuit) and at the corner-limited gearing
REGIMES = ("paper", vc.CORNER_CAR)


def _width_cases(ctx: Context, cars: tuple[str, ...] = ("paper",)
                 ) -> list[tuple[str, str, Track, LapRequest, LapRequest, LapRequest]]:
    """``(circuit, car, track, zero-width QSS, zero-width OCP, OCP with width)``."""
    S = ctx.settings
    out = []
    for name in S.width_circuits:
        tr0 = ctx.track(name)
        ds = vc.spacing(tr0.length, S.width_ds, S.width_max_points)
        tr = ctx.memo(f"mesh/{name}/ds={ds:g}", lambda tr0=tr0, ds=ds: vc.mesh(tr0, ds=ds))
        for car in cars:
            if car == vc.CORNER_CAR and name not in (S.corner_width_circuits or
                                                     S.width_circuits):
                continue
            q0, o0 = _zero_width(ctx, tr, car)
            ow = ocp_request(f"width/{car}/{tr.name}/N={tr.n}", ctx.car(car), tr,
                             start="flying", width=True)
            out.append((name, car, tr, q0, o0, ow))
    return out


def plan_qss_ocp(ctx: Context) -> list[LapRequest]:
    """Zero-width QSS and OCP on every circuit and mesh; OCP with width."""
    reqs: list[LapRequest] = []
    for name in _circuit_names(ctx):
        reqs += list(_zero_width(ctx, _circuit_mesh(ctx, name)))
    for name in ctx.settings.engine_only_circuits:
        reqs += list(_zero_width(ctx, _circuit_mesh(ctx, name), "paper_engine_only"))
    for name in ctx.settings.corner_circuits:
        reqs += list(_zero_width(ctx, _circuit_mesh(ctx, name, vc.CORNER_CAR), vc.CORNER_CAR))
    for _, tr in _mesh_cases(ctx):
        for car in REGIMES:
            reqs += list(_zero_width(ctx, tr, car))
    for *_, q0, o0, ow in _width_cases(ctx, REGIMES):
        reqs += [q0, o0, ow]
    return reqs


def check_qss_ocp(ctx: Context) -> list[Check]:
    """Zero-width agreement, mesh convergence, racing-line gain, QSS along the OCP path."""
    cat = "qss_ocp"
    rows: list[Check] = []
    gaps = []
    lines = ["| circuit | car | length (m) | N | QSS lap (s) | OCP lap (s) | gap "
             "(OCP-QSS)/QSS | OCP iterations | OCP solve (s) |",
             "|---|---|---|---|---|---|---|---|---|"]
    cases = [(n, "paper") for n in _circuit_names(ctx)] + \
        [(n, "paper_engine_only") for n in ctx.settings.engine_only_circuits] + \
        [(n, vc.CORNER_CAR) for n in ctx.settings.corner_circuits]
    for name, car in cases:
        tr = _circuit_mesh(ctx, name, car)
        q, o = _zero_width(ctx, tr, car)
        rq, ro = ctx.lap(q), ctx.lap(o)
        tq, to = _lt(rq), _lt(ro)
        g = (to - tq) / tq
        gaps.append((name if car == "paper" else f"{name} ({car})", g))
        who = "" if car == "paper" else f", {car}"
        rows.append(check_le(cat, f"zero width, {name} (N={tr.n}){who}: |OCP - QSS| / QSS",
                             abs(g), TOL_GAP, "-",
                             f"QSS {tq:.4f} s, OCP {to:.4f} s [{_status(ro)}]"))
        rec = ctx.record(o.key)
        lines.append(f"| {name} | {car} | {tr.length:.1f} | {tr.n} | {tq:.4f} | {to:.4f} | "
                     f"{g:+.2e} | {ro.stats.get('iterations', '-')} | {rec.wall_s:.1f} |")
    # the two regimes: the own gearing is mostly at the speed cap, the corner one is not
    cg = ctx.corner()
    rows.append(check_le(cat, f"{vc.CORNER_CAR} (final drive {cg.final_drive:.4g}, motor "
                         f"ratio {cg.motor_ratio:.4g}): share of {cg.track} at the top speed",
                         cg.capped_share, CAPPED_SHARE, "-",
                         f"QSS lap {cg.lap_time:.3f} s, top speed {cg.top_speed:.2f} m/s; "
                         f"chosen by {cg.method}"))
    rows.append(info(cat, f"paper at its own gearing: share of {cg.track} at the top speed",
                     cg.own_capped_share, f"info: above {CAPPED_SHARE:g} the lap mostly "
                     "tests the speed cap", "-",
                     f"QSS lap {cg.own_lap_time:.3f} s, top speed {cg.own_top_speed:.2f} m/s"))
    # mesh convergence, in both regimes side by side
    mesh_by_car: dict[str, list] = {}
    for car in REGIMES:
        mesh_rows = mesh_by_car.setdefault(car, [])
        for n, tr in _mesh_cases(ctx):
            q, o = _zero_width(ctx, tr, car)
            rq, ro = ctx.lap(q), ctx.lap(o)
            tq, to = _lt(rq), _lt(ro)
            mesh_rows.append((n, float(np.mean(tr.ds)), tq, to, (to - tq) / tq,
                              ro.stats.get("iterations", "-"), ctx.record(o.key).wall_s,
                              float(rq.stats.get("top_speed_share", math.nan))))
        who = "" if car == "paper" else f", {car}"
        if len(mesh_rows) >= 2:
            (n1, _, q1, o1, *_), (n2, ds2, q2, o2, g2, *_) = mesh_rows[-2], mesh_rows[-1]
            # first order in the corner-limited regime: the change per metre of spacing
            per_m = car != "paper"
            tol, scale = (TOL_MESH_PER_M, ds2) if per_m else (TOL_MESH, 1.0)
            unit = "1/m" if per_m else "-"
            what = " per metre of spacing" if per_m else ""
            for solver, a, b in (("QSS", q1, q2), ("OCP", o1, o2)):
                rows.append(check_le(cat, f"mesh convergence{who}, {solver} lap change "
                                     f"N={n1} -> {n2}{what}", rel(a, b) / scale, tol, unit,
                                     f"{a:.4f} s -> {b:.4f} s ({rel(a, b):.2e}; finer "
                                     f"spacing {ds2:.3f} m)"))
            if len(mesh_rows) >= 3:
                qa, qb, qc = (r[2] for r in mesh_rows[-3:])
                order = (math.log(abs(qa - qb) / abs(qb - qc)) / math.log(2.0)
                         if qa != qb and qb != qc else math.nan)
                rows.append(info(cat, f"mesh convergence{who}: QSS observed order", order,
                                 "info: from the three finest meshes (each twice the last)",
                                 "-", f"laps {qa:.4f}, {qb:.4f}, {qc:.4f} s"))
            rows.append(check_le(cat, f"mesh convergence{who}, |OCP - QSS| / QSS at N={n2}",
                                 abs(g2), TOL_GAP, "-", f"QSS {q2:.4f} s, OCP {o2:.4f} s"))
    mesh_rows = mesh_by_car["paper"]
    ctx.tables["mesh"] = mesh_by_car
    head = " | ".join(f"{c}: QSS lap (s) | {c}: OCP lap (s) | {c}: gap | {c}: at top speed"
                      for c in REGIMES)
    ml = [f"Mesh convergence on `{ctx.settings.mesh_track}` (zero width), the two regimes "
          "side by side (*at top speed*: the QSS lap's share of the distance at its top "
          "speed):", "", f"| N | ds (m) | {head} |", "|---|---|" + "---|" * 4 * len(REGIMES)]
    for i, (n, ds_m, *_) in enumerate(mesh_rows):
        cells = []
        for car in REGIMES:
            _n, _d, tq, to, g, _it, _w, sh = mesh_by_car[car][i]
            cells.append(f"{tq:.4f} | {to:.4f} | {g:+.2e} | {sh:.0%}")
        ml.append(f"| {n} | {ds_m:.3f} | " + " | ".join(cells) + " |")
    # racing line and QSS along the OCP path
    wl = ["| circuit | car | N | centreline OCP (s) | racing line OCP (s) | gain | QSS along "
          "the OCP path (s) | (QSS path - OCP)/OCP | racing line's top speed (m/s) |",
          "|---|---|---|---|---|---|---|---|---|"]
    for name, car, tr, _q0, o0, ow in _width_cases(ctx, REGIMES):
        who = "" if car == "paper" else f", {car}"
        r0, rw = ctx.lap(o0), ctx.lap(ow)
        t0, tw = _lt(r0), _lt(rw)
        gain = (t0 - tw) / t0
        rows.append(check_ge(cat, f"racing line, {name}{who}: gain over the centreline",
                             gain, -TOL_GAIN, "-",
                             f"centreline {t0:.4f} s, racing line {tw:.4f} s "
                             f"[{_status(rw)}]; gain {gain:.2%}"))
        tp = math.nan
        if _ok(rw):
            ptr = vc.path_track(rw, tr, closed=True)
            rp = ctx.lap(qss_request(f"path/{car}/{tr.name}/N={tr.n}", ctx.car(car), ptr,
                                     start="flying"))
            tp = _lt(rp)
            if car == "paper":
                ctx.tables.setdefault("path", {})[name] = (tr, rw, rp, ptr)
        d = (tp - tw) / tw
        rows.append(check_le(cat, f"QSS along the OCP path, {name}{who}: |QSS - OCP| / OCP",
                             abs(d), TOL_PATH, "-",
                             f"OCP {tw:.4f} s, QSS on the OCP path {tp:.4f} s (path length "
                             f"from ds (1 - n kappa)/cos xi, the OCP's own path curvature)"))
        vmax = float(np.max(rw.v)) if _ok(rw) else math.nan
        wl.append(f"| {name} | {car} | {tr.n} | {t0:.4f} | {tw:.4f} | {gain:.2%} | {tp:.4f} | "
                  f"{d:+.2e} | {vmax:.2f} |")
    _plot_qss_ocp(ctx, gaps, mesh_by_car)
    ctx.add_section(cat, "\n".join([
        "At zero width the OCP is pinned to the centreline and must give the QSS lap. "
        "Every circuit is meshed with the same points for both (flying laps, the paper "
        "car at its own gearing). The paper car's motor caps it at "
        f"{vc.top_speed_ref(ctx.cars['paper']):.2f} m/s, which it holds on much of each "
        "circuit; `paper_engine_only` (no motor: gear shifts, "
        f"{vc.top_speed_ref(ctx.cars['paper_engine_only']):.2f} m/s top speed) repeats the "
        "comparison on some circuits where the engine's torque curve and shifts matter, "
        f"and `{vc.CORNER_CAR}` (the paper car at the corner-limited gearing, "
        f"{vc.top_speed_ref(ctx.car(vc.CORNER_CAR)):.2f} m/s top speed; see *Two regimes*) "
        "where the corners limit it.", "",
        *lines, "", _img("qss_vs_ocp.png", "gap"), "",
        *ml, "", _img("mesh_convergence.png", "mesh convergence"), "",
        "With the track's width the OCP finds a racing line; the centreline is one of its "
        "feasible paths, so the gain cannot be negative. QSS re-run along the OCP path "
        "(arc length `ds (1 - n kappa)/cos xi`, curvature the OCP's own `kappa` channel) "
        "must give the OCP's lap.", "", *wl, "",
        _img("racing_line.png", "racing line"), "", _img("path_speed.png", "speed"), ""]))
    return rows


def _plot_qss_ocp(ctx: Context, gaps: list, mesh_by_car: dict[str, list]) -> None:
    with figure(_fig(ctx, "qss_vs_ocp.png")) as (fig, ax):
        names = [g[0] for g in gaps]
        vals = [max(abs(g[1]), 1e-12) if math.isfinite(g[1]) else 1.0 for g in gaps]
        ax.bar(range(len(vals)), vals, color="C0")
        ax.set_xticks(range(len(vals)), names, rotation=30, ha="right", fontsize=8)
        ax.set_yscale("log")
        ax.axhline(TOL_GAP, color="k", lw=0.8, ls=":", label="tolerance")
        style_axes(ax, "circuit", "|T_OCP - T_QSS| / T_QSS (-)",
                   "Zero width: OCP against QSS")
    if any(mesh_by_car.values()):
        with figure(_fig(ctx, "mesh_convergence.png"), 1, 2, figsize=(11, 4.2)) as (fig, axes):
            for car, mesh_rows in mesh_by_car.items():
                n = [r[0] for r in mesh_rows]
                ref = mesh_rows[-1][2]
                axes[0].plot(n, [r[2] / ref for r in mesh_rows], "o-", label=f"QSS, {car}")
                axes[0].plot(n, [r[3] / ref for r in mesh_rows], "s--", label=f"OCP, {car}")
                axes[1].loglog(n, [max(abs(r[4]), 1e-12) for r in mesh_rows], "o-",
                               label=car)
            axes[0].set_xscale("log")
            style_axes(axes[0], "mesh points N (-)", "lap time / finest QSS lap (-)",
                       f"{ctx.settings.mesh_track}, zero width")
            axes[1].axhline(TOL_GAP, color="k", lw=0.8, ls=":", label="tolerance")
            style_axes(axes[1], "mesh points N (-)", "|T_OCP - T_QSS| / T_QSS (-)",
                       "gap against mesh")
    paths = ctx.tables.get("path", {})
    if paths:
        name, (tr, rw, rp, ptr) = next(iter(paths.items()))
        with figure(_fig(ctx, "racing_line.png"), figsize=(7.5, 6.5)) as (fig, ax):
            psi = tr.heading
            nx, ny = -np.sin(psi), np.cos(psi)
            for w in (tr.w_left, -tr.w_right):
                ax.plot(np.append(tr.x + w * nx, tr.x[0] + w[0] * nx[0]),
                        np.append(tr.y + w * ny, tr.y[0] + w[0] * ny[0]), "k-", lw=0.7)
            ax.plot(tr.x, tr.y, color="0.6", lw=0.6, ls="--", label="centreline")
            sc = ax.scatter(rw["x"], rw["y"], c=rw.v, s=4, cmap="viridis", label="racing line")
            fig.colorbar(sc, ax=ax, label="speed (m/s)")
            ax.set_aspect("equal")
            style_axes(ax, "x (m)", "y (m)", f"{name}: OCP racing line")
        with figure(_fig(ctx, "path_speed.png")) as (fig, ax):
            ax.plot(rw.s, rw.v, label=f"OCP racing line ({rw.lap_time:.3f} s)")
            if _ok(rp):
                sp = np.interp(rp.s, ptr.s, np.arange(ptr.n))
                ax.plot(np.interp(sp, np.arange(tr.n), tr.s), rp.v, "--",
                        label=f"QSS along the OCP path ({rp.lap_time:.3f} s)")
            q0 = ctx.laps.get(_zero_width(ctx, tr)[0].key)
            if q0 is not None and _ok(q0.result):
                ax.plot(q0.result.s, q0.result.v, ":",
                        label=f"QSS centreline ({q0.result.lap_time:.3f} s)")
            style_axes(ax, "centreline distance s (m)", "speed v (m/s)", name)


# =================================================================================
# energy balance
# =================================================================================
def _work_balance(rec: vc.LapRecord) -> tuple[float, float]:
    """Tyre work minus resistance work minus kinetic-energy change, and the scale (J).

    ``sum 0.5 h (f_k (F_x,k - R_k) + f_k+1 (F_x,k+1 - R_k+1))`` along the centreline
    steps ``h`` with ``f = (1 - n kappa)/cos xi`` (1 for QSS), the OCP's trapezoidal
    energy form, against ``0.5 m (v_end^2 - v_0^2)``.
    """
    res, req = rec.result, rec.request
    veh, tr = req.vehicle, req.track
    ch = res.channels
    closed = vc.request_closed(req)
    v = ch["v"]
    fx = ch["engine_force"] + ch["motor_force"] - ch["brake_force"]
    net = fx - ph.resistance(v, veh)
    if res.solver == "ocp":
        fac = vc.path_factor(res, tr)
    else:
        fac = np.ones_like(v)
    g = fac * net
    s = ch["s"]
    if closed:
        h = np.diff(np.append(s, s[0] + tr.length))
        w = float(np.sum(0.5 * h * (g + np.roll(g, -1))))
        scale = float(np.sum(0.5 * h * (np.abs(fac * fx) + np.roll(np.abs(fac * fx), -1))))
        dke = 0.0
    else:
        h = np.diff(s)
        w = float(np.sum(0.5 * h * (g[1:] + g[:-1])))
        afx = np.abs(fac * fx)
        scale = float(np.sum(0.5 * h * (afx[1:] + afx[:-1])))
        dke = 0.5 * veh.mass * (v[-1] ** 2 - v[0] ** 2)
    return w - dke, max(scale, 1e-9)


def _own_dt(rec: vc.LapRecord) -> np.ndarray:
    """Interval times (s) from the speed and the path (not the t channel).

    QSS: ``2 h / (v_k + v_{k+1})``. OCP: the transcription's own step, ``2 h / (sdot_k +
    sdot_{k+1})`` with the centreline's progress rate ``sdot = v cos(xi) / (1 - n kappa)``
    (the mean path step over the mean speed differs from it by up to 12 % on an interval
    where the line kinks: docs/ocp_speed.md, session 9).
    """
    res, req = rec.result, rec.request
    closed = vc.request_closed(req)
    ch = res.channels
    s = ch["s"]
    h = np.diff(np.append(s, s[0] + req.track.length)) if closed else np.diff(s)
    v = ch["v"]
    if res.solver == "ocp":
        v = v / vc.path_factor(res, req.track)
    v1 = np.roll(v, -1) if closed else v[1:]
    v0 = v if closed else v[:-1]
    return 2.0 * h / (v0 + v1)


def _integral(y: np.ndarray, dt: np.ndarray, closed: bool) -> float:
    y1 = np.roll(y, -1) if closed else y[1:]
    y0 = y if closed else y[:-1]
    return float(np.sum(0.5 * (y0 + y1) * dt))


def _worst_balances(sel: list, powers: Callable) -> tuple[float, str, float, str]:
    """Worst relative battery and fuel balance over laps, with the lap of each.

    ``powers(rec) -> (P_batt, P_fuel)`` (W per point, either None to skip it): the battery
    error is ``|integral P_batt dt - battery_net_j| / (used + regen)``, the fuel error
    ``|integral P_fuel dt - fuel_energy_j| / integral``.
    """
    wb, lb, wf, lf = 0.0, "-", 0.0, "-"
    for r in sel:
        st = r.result.stats
        closed = vc.request_closed(r.request)
        dt = _own_dt(r)
        pb, pf = powers(r)
        if pb is not None and r.request.vehicle.motor is not None:
            scale = max(st.get("battery_used_j", 0.0) + st.get("battery_regen_j", 0.0), 1e-9)
            e = abs(_integral(pb, dt, closed) - st["battery_net_j"]) / scale
            if not math.isfinite(e) or e > wb:
                wb, lb = e, r.request.label
        if pf is not None and r.request.vehicle.engine is not None:
            ef = _integral(pf, dt, closed)
            e = abs(ef - st.get("fuel_energy_j", math.nan)) / max(ef, 1e-9)
            if not math.isfinite(e) or e > wf:
                wf, lf = e, r.request.label
    return wb, lb, wf, lf


def _chain_powers(rec: vc.LapRecord) -> tuple[np.ndarray, np.ndarray]:
    """Battery and fuel power (W) rebuilt from the force channels, written out here.

    Fuel: ``F_e v / (eta_d eta_th)``. Battery: terminal power ``P_t = F_m v / (eta_d
    eta_m)`` driving, ``F_m v eta_d eta_r`` regenerating, plus the auxiliary load; current
    the root of ``P_t = V I - R I^2`` continuous through 0; drawn power ``V I``.
    Independent of :mod:`hybridlap.energy` (same documented model).
    """
    veh, ch = rec.request.vehicle, rec.result.channels
    v = np.asarray(ch["v"], dtype=float)
    eta_d = veh.driveline.efficiency
    p_fuel = np.zeros_like(v)
    if veh.engine is not None:
        p_fuel = ch["engine_force"] * v / (eta_d * veh.engine.thermal_efficiency)
    p_batt = np.zeros_like(v)
    if veh.motor is not None:
        m = veh.motor
        eta_r = m.efficiency if m.regen_efficiency is None else m.regen_efficiency
        pm = ch["motor_force"] * v
        pt = np.where(pm > 0, pm / (eta_d * m.efficiency), pm * eta_d * eta_r)
        bat = veh.battery
        if bat is not None:
            pt = pt + bat.aux_power
            V, R = bat.voltage, bat.internal_resistance
            if R > 0:
                cur = (V - np.sqrt(np.maximum(V * V - 4.0 * R * pt, 0.0))) / (2.0 * R)
                p_batt = V * cur
            else:
                p_batt = pt
        else:
            p_batt = pt
    return p_batt, p_fuel


def plan_energy(ctx: Context) -> list[LapRequest]:
    """Return no laps (it checks the others'); alone, the base laps."""
    return _base_requests(ctx)


def check_energy(ctx: Context) -> list[Check]:
    """Work-energy balance of every lap; battery and fuel balances against their totals."""
    cat = "energy"
    rows: list[Check] = []
    recs = [r for r in ctx.laps.values() if r.result.success and "engine_force" in
            r.result.channels]
    for solver in ("qss", "ocp"):
        sel = [r for r in recs if r.result.solver == solver]
        name = (f"work-energy balance, {solver.upper()} ({len(sel)} laps): "
                "|W_tyre - W_resistance - dKE| / W_tyre")
        if not sel:
            rows.append(skipped(cat, name, f"no {solver.upper()} lap in this run"))
            continue
        worst, lab = 0.0, "-"
        for r in sel:
            err, scale = _work_balance(r)
            e = abs(err) / scale
            if not math.isfinite(e) or e > worst:
                worst, lab = e, r.request.label
        if solver == "qss":
            # QSS force channels are rebuilt at points from the mean of the two adjacent
            # steps' accelerations and clipped to the powertrain envelope: reported only
            rows.append(info(cat, name, worst, "info (QSS channels are point "
                             "reconstructions; see the plausibility section)", "-",
                             f"worst: {lab}"))
        else:
            rows.append(check_le(cat, name, worst, TOL_WORK, "-", f"worst: {lab}"))
    landed = any("battery_net_j" in r.result.stats for r in recs)
    if not landed:
        why = "no lap of this run carries the energy totals (battery_net_j, fuel_energy_j)"
        rows.append(skipped(cat, "battery energy balance (integral of battery power vs "
                            "battery_net_j)", why))
        rows.append(skipped(cat, "fuel energy balance (integral of fuel power vs "
                            "fuel_energy_j)", why))
    else:
        for solver in ("qss", "ocp"):
            sel = [r for r in recs if r.result.solver == solver
                   and "battery_net_j" in r.result.stats]
            if not sel:
                why = (f"no {solver.upper()} lap carries the energy totals (battery_net_j, "
                       "fuel_energy_j)")
                rows.append(skipped(cat, f"battery energy balance, {solver.upper()}", why))
                rows.append(skipped(cat, f"fuel energy balance, {solver.upper()}", why))
                continue
            wb, lb, wf, lf = _worst_balances(sel, lambda r: (
                r.result.channels.get("battery_power"), r.result.channels.get("fuel_power")))
            rows.append(check_le(cat, f"battery energy balance, {solver.upper()} ({len(sel)} "
                                 "laps): |integral of P_batt dt - battery_net_j| / "
                                 "(used + regen)", wb, TOL_ENERGY, "-", f"worst: {lb}"))
            rows.append(check_le(cat, f"fuel energy balance, {solver.upper()} ({len(sel)} "
                                 "laps): |integral of P_fuel dt - fuel_energy_j| / fuel",
                                 wf, TOL_ENERGY, "-", f"worst: {lf}"))
            # the chain: the totals from the force channels through the efficiencies
            cb, lcb, cf, lcf = _worst_balances(sel, _chain_powers)
            rows.append(check_le(cat, f"battery energy from the motor force, {solver.upper()}: "
                                 "|integral of V I(F_m v / eta + P_aux) dt - battery_net_j| / "
                                 "(used + regen)", cb, TOL_ENERGY, "-", f"worst: {lcb}"))
            rows.append(check_le(cat, f"fuel energy from the engine force, {solver.upper()}: "
                                 "|integral of F_e v / (eta_d eta_th) dt - fuel_energy_j| / fuel",
                                 cf, TOL_ENERGY, "-", f"worst: {lcf}"))
    ctx.add_section(cat, "\n".join([
        "Work-energy balance of every lap: the tyre force `F_e + F_m - F_b` minus drag and "
        "rolling resistance, integrated along the path (trapezoidal in s, the OCP's own "
        "form), equals the change of kinetic energy (zero on a flying lap). It ties the "
        "force channels to the speed channel.",
        "Battery and fuel balances (when present) integrate `battery_power` and "
        "`fuel_power` over time steps rebuilt from the speed and the path "
        "(`dt = 2 h / (v_k + v_k+1)`), not the `t` channel, and compare with the reported "
        "totals. The chain rows rebuild both powers here from the force channels and the "
        "documented efficiencies (fuel `F_e v / (eta_d eta_th)`; battery `V I` with "
        "`P_t = V I - R I^2`, `P_t = F_m v / (eta_d eta_m)` driving, `F_m v eta_d eta_r` "
        "regenerating, plus the auxiliary load), independently of `hybridlap.energy`."
        if landed else ""]))
    return rows


# =================================================================================
# Formula Student sanity
# =================================================================================
def _fs_requests(ctx: Context) -> dict[str, LapRequest]:
    def build() -> dict[str, LapRequest]:
        S = ctx.settings
        veh, eng = ctx.cars["paper"], ctx.cars["paper_engine_only"]
        acc = ctx.track("acceleration_75m")
        skid = ctx.track("skidpad")
        aq, ao = vc.mesh(acc, ds=S.fs_ds_qss), vc.mesh(acc, ds=S.fs_ds_ocp)
        sk = vc.mesh(skid, ds=0.5)
        return {
            "acc_qss": qss_request("fs/acceleration_75m/paper", veh, aq, start="standing"),
            "acc_ocp": ocp_request("fs/acceleration_75m/paper", veh, ao, start="standing",
                                   width=False),
            "acc_eng": qss_request("fs/acceleration_75m/paper_engine_only", eng, aq,
                                   start="standing"),
            "skid_qss": qss_request("fs/skidpad/paper", veh, sk, start="flying"),
            "skid_ocp": ocp_request("fs/skidpad/paper", veh, sk, start="flying", width=True),
        }
    return ctx.memo("fs_requests", build)


def plan_fs_sanity(ctx: Context) -> list[LapRequest]:
    """Paper car: 75 m acceleration from rest and one skidpad circle."""
    return list(_fs_requests(ctx).values())


def check_fs_sanity(ctx: Context) -> list[Check]:
    """Report model times next to public event times (information, not pass/fail)."""
    cat = "fs_sanity"
    r = {k: ctx.lap(q) for k, q in _fs_requests(ctx).items()}
    rows: list[Check] = []
    table = ["| event | model | model time (s) | public figure | public (s) | model - public "
             "(s) | model / public |", "|---|---|---|---|---|---|---|"]
    cases = [
        ("acceleration 75 m", "paper, QSS", "acc_qss", "FSAE Australasia 2016 win",
         FS_ACCEL_FSAE_A),
        ("acceleration 75 m", "paper, QSS", "acc_qss", "Formula Hybrid win (hybrid class)",
         FS_ACCEL_HYBRID),
        ("acceleration 75 m", "paper, OCP", "acc_ocp", "FSAE Australasia 2016 win",
         FS_ACCEL_FSAE_A),
        ("acceleration 75 m", "paper, OCP", "acc_ocp", "Formula Hybrid win (hybrid class)",
         FS_ACCEL_HYBRID),
        ("acceleration 75 m", "paper_engine_only, QSS", "acc_eng", "Formula Hybrid win "
         "(hybrid class)", FS_ACCEL_HYBRID),
        ("skidpad (one timed circle)", "paper, QSS centreline", "skid_qss",
         "FSAE Australasia 2016 win", FS_SKIDPAD_FSAE_A),
        ("skidpad (one timed circle)", "paper, OCP racing line", "skid_ocp",
         "FSAE Australasia 2016 win", FS_SKIDPAD_FSAE_A),
    ]
    for event, model, key, pub_name, pub in cases:
        t = _lt(r[key])
        rows.append(info(cat, f"{event}: {model}", t, f"info: {pub_name} {pub:.3f} s", "s",
                         f"model - public = {t - pub:+.3f} s (x{t / pub:.2f})"))
        table.append(f"| {event} | {model} | {t:.3f} | {pub_name} | {pub:.3f} | "
                     f"{t - pub:+.3f} | {t / pub:.2f} |")
    aq, ao, sq, so = (_lt(r[k]) for k in ("acc_qss", "acc_ocp", "skid_qss", "skid_ocp"))
    rows.append(check_le(cat, "acceleration 75 m: |OCP - QSS| / QSS", rel(ao, aq), TOL_GAP,
                         "-", f"QSS {aq:.4f} s, OCP {ao:.4f} s [{_status(r['acc_ocp'])}]"))
    rows.append(check_ge(cat, "skidpad: racing-line gain over the centreline (QSS)",
                         (sq - so) / sq, -TOL_GAIN, "-",
                         f"QSS centreline {sq:.4f} s, OCP racing line {so:.4f} s "
                         f"[{_status(r['skid_ocp'])}]"))
    veh = ctx.cars["paper"]
    ctx.add_section(cat, "\n".join([
        "The paper's car on the Formula Student events, next to public winning times "
        "(`../shared/data/README.md`). These are distances, not pass/fail: the paper car "
        f"(tyre radius {veh.tyre.radius:g} m as printed) tops out at "
        f"{vc.top_speed_ref(veh):.2f} m/s, capped by its motor's mechanical speed at "
        "final drive "
        f"{veh.driveline.final_drive:g} and motor reduction {veh.driveline.motor_ratio:g}; "
        "without the motor the engine alone reaches its rev limit at a higher speed, which "
        "is why the engine-only car is quicker over 75 m. The skidpad time is one circle of "
        "the 9.125 m centreline (a flying lap); the event time is the mean of the left and "
        "right circles, the same for this symmetric model.", "", *table, ""]))
    return rows


# =================================================================================
# logged data
# =================================================================================
def read_logged(path: Path) -> dict[str, np.ndarray]:
    """Read an OpenLAP logged lap's channels (SI): distance, speed, yaw rate, lateral acc.

    Parsed here, independently of the importer: rows after the ``Distance,...`` header
    and its units row; the first row of each repeated distance is kept.
    """
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    hi = next(i for i, r in enumerate(rows) if r and r[0].strip() == "Distance")
    cols = [c.strip() for c in rows[hi]]
    units = [c.strip() for c in rows[hi + 1]]
    want = {"Distance": "m", "Speed": "km/h", "Yaw Velocity": "deg/s",
            "Lateral Acceleration": "G"}
    idx = {}
    for name, unit in want.items():
        j = cols.index(name)
        if units[j] != unit:
            raise ValueError(f"{path}: {name} unit {units[j]!r}, expected {unit!r}")
        idx[name] = j
    data = np.array([[float(r[idx[n]]) for n in want] for r in rows[hi + 2:]
                     if r and r[0].strip()])
    d, v, yaw, ay = data.T
    _, first = np.unique(d, return_index=True)
    return {"s": d[first] - d[first][0], "v": v[first] / 3.6, "yaw": np.radians(yaw[first]),
            "ay": ay[first] * vc.G0}


def plan_logged(ctx: Context) -> list[LapRequest]:
    """No laps: an importer check."""
    return []


def check_logged(ctx: Context) -> list[Check]:
    """Compare the imported Paul Ricard curvature with the logged lateral acc. / v^2."""
    import hybridlap

    cat = "logged"
    path = Path(hybridlap.bundled_tracks()["paul_ricard_logged"])
    tr = ctx.track("paul_ricard_logged")
    lg = read_logged(path)
    s, v = lg["s"], lg["v"]
    k_ay = lg["ay"] / v**2
    k_yaw = lg["yaw"] / v
    k_tr = vc.centreline_kappa(tr, s)
    rms_tr = float(np.sqrt(np.mean(k_tr**2)))

    def stats(k: np.ndarray) -> tuple[float, float]:
        return (float(np.corrcoef(k_tr, k)[0, 1]),
                float(np.sqrt(np.mean((k_tr - k) ** 2))) / rms_tr)

    c_ay, r_ay = stats(k_ay)
    c_yaw, r_yaw = stats(k_yaw)
    slope = float(np.polyfit(k_tr, k_ay, 1)[0])
    d = (f"{len(s)} logged rows over {s[-1]:.0f} m; RMS curvature of the import "
         f"{rms_tr:.2e} 1/m")
    rows = [
        check_ge(cat, "Paul Ricard: correlation of imported kappa with logged a_y / v^2",
                 c_ay, TOL_LOGGED_CORR, "-", d),
        check_le(cat, "Paul Ricard: RMS(imported kappa - a_y / v^2) / RMS(kappa)", r_ay,
                 TOL_LOGGED_RMS, "-", d),
        info(cat, "Paul Ricard: least-squares slope of a_y / v^2 on imported kappa", slope,
             "info (1 = same scale)", "-", "the accelerometer reads a few % low in corners"),
        check_ge(cat, "Paul Ricard: correlation of imported kappa with our yaw rate / v",
                 c_yaw, TOL_YAW_CORR, "-", "the importer's kappa = yaw rate / v, filtered"),
        check_le(cat, "Paul Ricard: RMS(imported kappa - yaw rate / v) / RMS(kappa)", r_yaw,
                 TOL_YAW_RMS, "-", "the difference is the importer's 0.1 s filter"),
        info(cat, "Paul Ricard: net heading of the imported curvature", math.degrees(
            float(np.sum(tr.kappa * tr.ds))), "info (a closed lap turns +-360 deg)", "deg",
            f"logged a_y / v^2 gives {math.degrees(float(np.trapezoid(k_ay, s))):.1f} deg"),
    ]
    with figure(_fig(ctx, "logged_curvature.png"), 1, 2, figsize=(12, 4.2),
                gridspec_kw={"width_ratios": [2.2, 1]}) as (fig, axes):
        axes[0].plot(s, k_ay, lw=0.6, color="0.6", label="logged a_y / v^2")
        axes[0].plot(tr.s, tr.kappa, lw=0.9, label="imported kappa (yaw rate / v)")
        style_axes(axes[0], "distance s (m)", "curvature (1/m)",
                   "Paul Ricard logged lap (OpenLAP)")
        axes[1].plot(k_tr, k_ay, ".", ms=1.5, alpha=0.5)
        lim = float(np.max(np.abs(k_tr)))
        axes[1].plot([-lim, lim], [-lim, lim], "k-", lw=0.8, label="equal")
        axes[1].set_aspect("equal")
        style_axes(axes[1], "imported kappa (1/m)", "logged a_y / v^2 (1/m)",
                   f"correlation {c_ay:.4f}")
    ctx.add_section(cat, "\n".join([
        "The bundled `paul_ricard_logged` track (OpenLAP's logged-data format; the importer "
        "takes curvature = yaw rate / speed with OpenLAP's 0.1 s filter) against the same "
        "file's logged lateral acceleration divided by v^2 (parsed here, 1 G = 9.80665 "
        "m/s^2). The accelerometer channel is independent of the yaw-rate channel the "
        "importer uses; it is noisier (0.01 G steps, body roll), hence the tolerances.", "",
        _img("logged_curvature.png", "logged curvature"), ""]))
    return rows


# =================================================================================
# physical plausibility
# =================================================================================
@dataclass
class _Plaus:
    label: str
    solver: str
    speed_over_top: float = math.nan
    ellipse_over: float = math.nan
    engine_rev_over: float = math.nan
    motor_speed_over: float = math.nan
    engine_force_viol: float = math.nan
    motor_force_viol: float = math.nan
    brake_neg: float = math.nan
    min_dt: float = math.nan
    lap_time: float = math.nan
    fuel_energy: float = math.nan
    tractive_energy: float = math.nan


def plausibility_of(rec: vc.LapRecord) -> _Plaus:
    """Plausibility measures of one lap (NaN where not applicable)."""
    res, req = rec.result, rec.request
    veh = req.vehicle
    ch = res.channels
    p = _Plaus(req.label, res.solver, lap_time=res.lap_time)
    fd, mr = res.params["final_drive"], res.params["motor_ratio"]
    v = ch["v"]
    mg = veh.mass * G
    vtop = ph.top_speed(veh, fd, mr)
    p.speed_over_top = float(np.max(v)) / vtop - 1.0
    fe, fm, fb = ch["engine_force"], ch["motor_force"], ch["brake_force"]
    fx = fe + fm - fb
    fz = ph.normal_load(v, veh)
    fy = veh.mass * v**2 * ch["kappa"]
    ell = (fx / (veh.tyre.mu_x * fz)) ** 2 + (fy / (veh.tyre.mu_y * fz)) ** 2
    p.ellipse_over = float(np.max(ell)) - 1.0
    if veh.engine is not None:
        on = fe > 1e-6 * mg
        p.engine_rev_over = float(np.max(ch["engine_speed"][on], initial=0.0)) \
            / veh.engine.rev_limit - 1.0 if np.any(on) else -1.0
        emax = ph.engine_force_max(v, fd, veh)
        p.engine_force_viol = float(max(np.max(fe - emax), np.max(-fe))) / mg
    if veh.motor is not None:
        if veh.motor.max_speed is not None:
            p.motor_speed_over = float(np.max(ch["motor_speed"])) / veh.motor.max_speed - 1.0
        mmax = ph.motor_force_max(v, fd, mr, veh)
        rmax = ph.regen_force_max(v, fd, mr, veh)
        p.motor_force_viol = float(max(np.max(fm - mmax), np.max(-fm - rmax))) / mg
    p.brake_neg = float(np.max(-fb)) / mg
    t = ch["t"]
    closed = vc.request_closed(req)
    dt = np.diff(t)
    if closed:
        dt = np.append(dt, res.lap_time - t[-1] + t[0])
    p.min_dt = float(np.min(dt))
    dts = _own_dt(rec)
    p.fuel_energy = _integral(ch["fuel_power"], dts, closed) if veh.engine is not None \
        else math.nan
    p.tractive_energy = _integral(np.maximum(fx, 0.0) * v, dts, closed)
    return p


def plan_plausibility(ctx: Context) -> list[LapRequest]:
    """Every lap of the run; alone, the base laps."""
    return _base_requests(ctx)


_PLAUS_ROWS: tuple[tuple[str, str, str, str], ...] = (
    ("speed_over_top", "max speed / straight-line top speed - 1", "le", "-"),
    ("ellipse_over", "max friction-ellipse usage - 1 (recomputed from the forces)", "le", "-"),
    ("engine_rev_over", "max engine speed while driving / rev limit - 1", "le", "-"),
    ("motor_speed_over", "max motor speed / mechanical limit - 1", "le", "-"),
    ("engine_force_viol", "engine force outside [0, F_e,max(v)], / m g", "le", "-"),
    ("motor_force_viol", "motor force outside [-F_regen,max(v), F_m,max(v)], / m g", "le",
     "-"),
    ("brake_neg", "negative friction brake force, / m g", "le", "-"),
    ("min_dt", "smallest time step", "gt", "s"),
    ("lap_time", "smallest lap time", "gt", "s"),
    ("fuel_energy", "smallest fuel energy per lap", "ge", "J"),
    ("tractive_energy", "smallest positive tyre work per lap", "gt", "J"),
)


def check_plausibility(ctx: Context) -> list[Check]:
    """Limits and signs on every lap computed in this run."""
    cat = "plausibility"
    recs = list(ctx.laps.values())
    failed = [r for r in recs if not r.result.success]
    rows = [check_le(cat, f"laps that failed to solve (of {len(recs)})", len(failed), 0, "-",
                     "; ".join(f"{r.request.label}: {r.result.status}" for r in failed[:5])
                     or "all solved")]
    ps = [plausibility_of(r) for r in recs if r.result.success]
    for solver in ("qss", "ocp"):
        sel = [p for p in ps if p.solver == solver]
        for attr, text, kind, unit in _PLAUS_ROWS:
            vals = [(getattr(p, attr), p.label) for p in sel
                    if not math.isnan(getattr(p, attr))]
            name = f"{text}, {solver.upper()} ({len(vals)} laps)"
            if not vals:
                rows.append(skipped(cat, name, "no lap of this kind"))
                continue
            if kind == "le":
                val, lab = max(vals)
                rows.append(check_le(cat, name, val, TOL_PLAUS, unit, f"worst: {lab}"))
            else:
                val, lab = min(vals)
                f = check_gt if kind == "gt" else check_ge
                rows.append(f(cat, name, val, 0.0, unit, f"worst: {lab}"))
    out = Path(ctx.out) / "plausibility.csv"
    with open(out, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["lap", "solver"] + [a for a, *_ in _PLAUS_ROWS])
        for p in ps:
            w.writerow([p.label, p.solver] + [f"{getattr(p, a):.6g}" for a, *_ in _PLAUS_ROWS])
    ctx.add_section(cat, "\n".join([
        f"Every lap this run computed ({len(recs)}: QSS and OCP, every car and track), "
        "worst case per solver; per lap in `plausibility.csv`. The straight-line top "
        "speed is `physics.top_speed` at the lap's gearing; the friction-ellipse usage is "
        "recomputed from the force channels (`F_x = F_e + F_m - F_b`, `F_y = m v^2 kappa` "
        "with the path curvature); the envelopes are `physics.engine_force_max`, "
        "`motor_force_max` and `regen_force_max`. Energies integrate over time steps "
        "rebuilt from the speed and the path.", ""]))
    ell = [c for c in rows if c.name.startswith("max friction-ellipse") and "QSS" in c.name]
    if ell and ell[0].failed:
        ctx.add_section(cat, (
            f"**Finding (QSS channels).** On `{ell[0].detail.removeprefix('worst: ')}` "
            "the QSS force channels use "
            f"{1 + ell[0].measured:.3f} of the friction ellipse. QSS builds each point's "
            "acceleration as the mean of its two adjacent steps; where the curvature "
            "jumps (a segment-built circuit: a corner that starts at a mesh point), the "
            "point at the corner entry carries half the braking of the step before it "
            "while it is already at the apex speed with the lateral grip fully used. The "
            "lap time is not affected (it converges with the mesh, see `qss_ocp`); the "
            "channels are. The OCP, which holds the ellipse at every node, does not show "
            "it. Fix in `qss/solver.py` `_channels`: clamp the point acceleration to the "
            "point's own envelope, `[-(F_x,tyre + R)/m, (min(F_drive, F_x,tyre) - R)/m]`.\n"))
    return rows


# =================================================================================
# reference-trajectory export
# =================================================================================
def _reference_frame(res: LapResult) -> Any:
    """Return the exported reference trajectory (``hybridlap.result.reference_frame``)."""
    from hybridlap.result import reference_frame

    return reference_frame(res)


def _reference_laps(ctx: Context) -> list[tuple[str, Track, LapRequest]]:
    if "qss_ocp" in ctx.selected:
        return [(name, tr, ow) for name, _car, tr, _q, _o, ow in _width_cases(ctx)]
    tr = ctx.memo("base_track", lambda: vc.mesh(ctx.track("fsds_competition_1"),
                                                 n=ctx.settings.base_n))
    return [("fsds_competition_1", tr, ocp_request(f"width/paper/{tr.name}/N={tr.n}",
                                                   ctx.cars["paper"], tr, start="flying",
                                                   width=True))]


def plan_reference(ctx: Context) -> list[LapRequest]:
    """Return the racing-line (with width) OCP laps."""
    return [r for *_, r in _reference_laps(ctx)]


def check_reference(ctx: Context) -> list[Check]:
    """Check the reference export: t(s) from v(s), and the line inside the edges."""
    import pandas as pd

    cat = "reference"
    rows: list[Check] = []
    plot = None
    half = 0.5 * ctx.cars["paper"].width
    for name, tr, req in _reference_laps(ctx):
        res = ctx.lap(req)
        if not res.success:
            rows.append(check_le(cat, f"{name}: reference export", math.nan, 0.0, "-",
                                 f"OCP failed: {res.status}"))
            continue
        path = Path(ctx.out) / f"reference_{name}.csv"
        _reference_frame(res).to_csv(path, index=False)
        ref = pd.read_csv(path)
        x, y, v, t = (ref[c].to_numpy() for c in ("x_m", "y_m", "v_mps", "t_s"))
        step = np.hypot(np.diff(np.append(x, x[0])), np.diff(np.append(y, y[0])))
        t_int, total = vc.integrate_time(v, step, closed=True)
        err_t = float(np.max(np.abs(t_int - t))) / res.lap_time
        rows.append(check_le(cat, f"{name}: max |t(s) from v(s) along x, y - t column| / lap "
                             "time", err_t, TOL_REF_T, "-",
                             f"lap {res.lap_time:.4f} s; integrated {total:.4f} s "
                             f"({len(t)} points, reference_{name}.csv)"))
        rows.append(check_le(cat, f"{name}: |integrated lap time - lap time| / lap time",
                             rel(total, res.lap_time), TOL_REF_T, "-",
                             f"{total:.5f} s vs {res.lap_time:.5f} s"))
        h = vc.path_steps(res, tr, closed=True)
        rows.append(info(cat, f"{name}: path length along x, y vs sum of ds (1 - n kappa)/cos "
                         "xi, relative difference", rel(float(step.sum()), float(h.sum())),
                         "info", "-", f"{step.sum():.2f} m vs {h.sum():.2f} m"))
        # the edges at each point's own s (vc.lateral_offsets), the offset from x, y
        d, wl, wr = vc.lateral_offsets(tr, x, y, s=ref["s_m"].to_numpy())
        clear = np.minimum(wl - d, wr + d)
        i = int(np.argmin(clear))
        rows.append(check_ge(cat, f"{name}: racing line inside the track edges (smallest "
                             "clearance)", float(clear[i]), 0.0, "m",
                             f"at s = {ref['s_m'].iloc[i]:.1f} m"))
        rows.append(check_ge(cat, f"{name}: the car's body inside the edges (clearance - "
                             "half width)", float(clear[i]) - half, -TOL_EDGE_M, "m",
                             f"car width {2 * half:.2f} m"))
        if plot is None:
            plot = (name, ref, t_int)
    if plot is not None:
        name, ref, t_int = plot
        with figure(_fig(ctx, "reference_time.png")) as (fig, ax):
            ax.plot(ref["s_m"], (t_int - ref["t_s"].to_numpy()) * 1e3)
            style_axes(ax, "centreline distance s (m)",
                       "t integrated from v along x, y - t column (ms)",
                       f"{name}: reference-trajectory export", legend=False)
    ctx.add_section(cat, "\n".join([
        "The OCP's reference trajectory as exported (`ocp.cli.reference_frame`: `s_m, t_s, "
        "x_m, y_m, v_mps, n_m, psi_rad`, written to `reference_<circuit>.csv` and read "
        "back). Integrating `dt = 2 |dr| / (v_k + v_k+1)` along the exported x, y gives "
        "back its `t` column, and the x, y stay inside the track edges (signed distance "
        "from a cubic spline through the centreline, against the widths at the nearest "
        "centreline point). The exported x, y are the centreline points moved by `n` "
        "along the normal of the centreline's finite-difference heading; where the "
        "curvature steps (segment-built circuits) that normal turns within one step, the "
        "x, y path gets small kinks and is a little longer than the OCP's own path, so "
        "the time integrated along x, y drifts ahead by about a millisecond per corner "
        "(the figure).", "", _img("reference_time.png", "reference time"), ""]))
    return rows


# =================================================================================
# shared
# =================================================================================
def _base_requests(ctx: Context) -> list[LapRequest]:
    """Laps to look at when a category runs without the lap-producing ones."""
    if ctx.selected & {"exact", "qss_ocp", "fs_sanity"}:
        return []
    tr = ctx.memo("base_track", lambda: vc.mesh(ctx.track("fsds_competition_1"),
                                                 n=ctx.settings.base_n))
    q, o = _zero_width(ctx, tr)
    ow = ocp_request(f"width/paper/{tr.name}/N={tr.n}", ctx.cars["paper"], tr,
                     start="flying", width=True)
    return [q, o, ow]


@dataclass(frozen=True)
class Category:
    """A check category: its title, what it solves and what it checks."""

    name: str
    title: str
    plan: Callable[[Context], list[LapRequest]]
    check: Callable[[Context], list[Check]]


CATEGORIES: dict[str, Category] = {c.name: c for c in (
    Category("exact", "Exact solutions", plan_exact, check_exact),
    Category("qss_ocp", "QSS against OCP", plan_qss_ocp, check_qss_ocp),
    Category("energy", "Energy balance", plan_energy, check_energy),
    Category("fs_sanity", "Formula Student sanity", plan_fs_sanity, check_fs_sanity),
    Category("logged", "Logged data", plan_logged, check_logged),
    Category("plausibility", "Physical plausibility", plan_plausibility, check_plausibility),
    Category("reference", "Reference-trajectory export", plan_reference, check_reference),
)}

__all__ = ["CATEGORIES", "Category", "Vehicle", "read_logged", "plausibility_of"]
