"""The paper's integral servo (section 2.4, eqs. 1-8) driving a lap in closed loop.

``python -m studies.servo`` takes a reference lap (the OCP's racing line by default, or
the QSS centreline lap) planned on the plant's axle model (rear drive, the steered front
axle's drag), for the OCP at 0.9 of the friction by default (``--reference-model``,
``--friction-margin``: :func:`servo.planning_vehicle`), builds the LQI servo of
:mod:`servo` on the single-track model of :mod:`hybridlap.chassis`, drives the
nonlinear model round the lap with ``scipy.integrate.solve_ivp``, and writes to
``--out`` (default ``results/servo/``):

* ``tracking.png``: reference and achieved speed, lateral offset (with the track edges)
  and yaw along the lap, and the yaw error;
* ``inputs.png``: the input traces ``T_e``, ``T_m``, ``F_b`` and ``delta_f``;
* ``friction.png``: friction-ellipse use of each axle;
* ``path.png``: the reference line and the line driven, on the track;
* ``report.md``: lap time lost to tracking against the reference lap and the closed
  loop against the plain point-mass lap at full friction (so a slower reference
  cannot make the servo look better for free), the largest
  errors, actuator and friction use, the settings and the run time;
* ``summary.json`` and ``lap.csv`` (the time histories, SI units).

Without ``--quick`` it also runs the same lap with the integral action switched off
(a plain LQR), to show what the integrators of eq. 8 buy.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

import hybridlap
from hybridlap import InputError, LapResult, Track, Vehicle
from hybridlap.options import STUDY_RUN_FILES, add_force, prepare_out
from hybridlap.options import Parser as _Parser
from hybridlap.options import UsageError as _UsageError
from hybridlap.provenance import write_run_json

PROG = "python -m studies.servo"
DEFAULT_OUT = "results/servo"
REFERENCES = ("ocp", "qss")
#: default friction margin of the reference (docs/servo.md, 2026-12-17): the OCP's line at
#: the limit leaves the servo nothing to correct with; the QSS centreline lap has room
DEFAULT_MARGIN = {"ocp": 0.9, "qss": 1.0}


def build_parser() -> argparse.ArgumentParser:
    """Return the command-line parser."""
    p = _Parser(prog=PROG, description=__doc__,
                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--track", default="paper_800m", metavar="NAME|PATH",
                   help="circuit (bundled name or file; default paper_800m)")
    p.add_argument("--vehicle", default="paper", metavar="NAME|PATH",
                   help="vehicle (bundled name or TOML file; default paper)")
    p.add_argument("--out", default=DEFAULT_OUT, metavar="DIR",
                   help=f"output folder (default {DEFAULT_OUT}/)")
    p.add_argument("--reference", choices=REFERENCES, default="ocp",
                   help="reference lap: the OCP racing line (default) or the QSS "
                        "centreline lap")
    p.add_argument("--reference-model", choices=("plant", "vehicle"), default="plant",
                   help="car the reference is planned on: 'plant' (default), the axle model "
                        "of the servo's single-track car (rear drive, the front axle's steer "
                        "drag: servo.planning_vehicle), or the vehicle as given (the paper "
                        "car: the point mass)")
    p.add_argument("--friction-margin", type=float, default=None, metavar="F",
                   help="plan the reference at mu_x, mu_y times F (-, 0 < F <= 1; default "
                        f"{DEFAULT_MARGIN['ocp']:g} for the OCP's line, which uses the whole "
                        f"track and grip, {DEFAULT_MARGIN['qss']:g} for the QSS centreline "
                        "lap); the car keeps its full friction. The closed loop is also "
                        "reported against the point-mass lap at full friction")
    p.add_argument("--governor-band", type=float, default=1e-3, metavar="B",
                   help="the servo's speed governor: drive from full to zero over this "
                        "fraction (-) below the motor's speed limit (default 0.001)")
    p.add_argument("--quick", action="store_true",
                   help="coarser OCP mesh (2 m), 4 gain speeds, no run without integral "
                        "action")
    p.add_argument("--quiet", action="store_true", help="no summary on stdout")
    add_force(p)
    return p


def reference_lap(veh: Vehicle, track: Track, kind: str, quick: bool = False) -> LapResult:
    """Compute the reference lap: ``ocp.solve`` (racing line) or ``qss.solve``.

    The OCP keeps the vehicle's own gearing (no free ratios), so that the reference is
    one this car can follow.
    """
    if kind == "qss":
        from hybridlap import qss

        return qss.solve(veh, track)
    if kind != "ocp":
        raise InputError(f"unknown reference {kind!r}; expected one of {REFERENCES}",
                         where="--reference")
    from hybridlap import ocp

    return ocp.solve(veh, track, free=(), ds=2.0 if quick else 1.0)


def point_mass_lap(veh: Vehicle, track: Track, kind: str, planned: Vehicle,
                   reference: LapResult, quick: bool = False) -> LapResult:
    """Return the plain point-mass lap the closed loop is also compared with.

    The same solver's lap of ``veh`` as the point mass at full friction
    (:func:`hybridlap.axles.without_load_transfer`); ``reference`` itself when it was
    planned on that car already. A slower reference cannot make the servo look better
    against this lap.

    Parameters
    ----------
    veh : Vehicle
        The car the servo drives.
    track : Track
        The track.
    kind : {"ocp", "qss"}
        The solver of the reference (and of this lap).
    planned : Vehicle
        The car the reference was planned on (:func:`servo.planning_vehicle`).
    reference : LapResult
        The reference lap.
    quick : bool
        The OCP at 2 m instead of 1 m, as the reference.
    """
    from hybridlap import axles

    pm = axles.without_load_transfer(veh)
    if planned == pm:
        return reference
    return reference_lap(pm, track, kind, quick)


def run(veh: Vehicle, track: Track, reference: LapResult, quick: bool = False,
        governor_band: float = 1e-3) -> dict[str, Any]:
    """Run the servo on the lap (and, unless ``quick``, the same without integral action).

    ``governor_band``: :attr:`servo.ServoOptions.governor_band` (-).

    Returns
    -------
    dict
        ``result`` (:class:`servo.ServoResult`), ``loop`` (the
        :class:`servo.simulate.ClosedLoop`), ``reference`` (:class:`servo.Reference`),
        ``no_integral`` (ServoResult or None), ``options`` and ``design_time_s``.
    """
    from hybridlap.servo.reference import reference_from_result
    from hybridlap.servo.simulate import ClosedLoop, ServoOptions

    ref = reference_from_result(reference, veh, track)
    opt = ServoOptions(n_gains=4 if quick else 6, governor_band=governor_band)
    t0 = time.perf_counter()
    loop = ClosedLoop(veh, track, ref, opt)
    design_time = time.perf_counter() - t0
    res = loop.run()
    no_int = None
    if not quick:
        no_int = ClosedLoop(veh, track, ref, replace(opt, integral=False),
                            schedule=loop.schedule).run()
    return {"result": res, "loop": loop, "reference": ref, "no_integral": no_int,
            "options": opt, "design_time_s": design_time}


# ------------------------------------------------------------------------ figures
def _edges(track: Track, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    sm = np.mod(s, track.length) if track.closed else s
    return np.interp(sm, track.s, track.w_left), np.interp(sm, track.s, track.w_right)


def plot_tracking(out: Path, res: Any, ref: Any, track: Track, veh: Vehicle) -> Path:
    """Plot reference and achieved speed, lateral offset, yaw and yaw error along ``s``."""
    from .._plotting import figure, style_axes

    ch = res.channels
    s = ch["s"]
    path = out / "tracking.png"
    with figure(path, 4, 1, figsize=(9.0, 9.5), sharex=True) as (_, ax):
        ax[0].plot(ref.s, ref.v, label="reference", lw=1.2)
        ax[0].plot(s, ch["vx"], "--", label="closed loop", lw=1.0)
        style_axes(ax[0], "", "speed (m/s)", f"{ref.solver.upper()} reference on "
                   f"{track.name}")
        wl, wr = _edges(track, ref.s)
        half = 0.5 * veh.width
        ax[1].fill_between(ref.s, wl, -wr, color="0.9", label="track")
        ax[1].plot(ref.s, wl - half, ":", color="0.5", lw=0.8, label="edge - half car")
        ax[1].plot(ref.s, -(wr - half), ":", color="0.5", lw=0.8)
        ax[1].plot(ref.s, ref.n, label="reference", lw=1.2)
        ax[1].plot(s, ch["n"], "--", label="closed loop", lw=1.0)
        style_axes(ax[1], "", "lateral offset n (m)")
        ax[2].plot(s, np.degrees(ch["psi_ref"]), label="reference (body)", lw=1.2)
        ax[2].plot(s, np.degrees(ch["psi"]), "--", label="closed loop", lw=1.0)
        style_axes(ax[2], "", "yaw angle psi (deg)")
        ax[3].plot(s, np.degrees(ch["e_psi"]), lw=1.0, label="yaw error")
        ax[3].plot(s, 10.0 * ch["e_v"], lw=0.8, label="speed error x 10 (m/s)")
        ax[3].plot(s, 10.0 * ch["e_n"], lw=0.8, label="offset error x 10 (m)")
        style_axes(ax[3], "distance s (m)", "error (deg; m/s, m x 10)")
    return path


def plot_inputs(out: Path, res: Any) -> Path:
    """Plot the input traces ``T_e``, ``T_m``, ``F_b`` and ``delta_f`` along ``s``."""
    from .._plotting import figure, style_axes

    ch = res.channels
    s = ch["s"]
    path = out / "inputs.png"
    with figure(path, 4, 1, figsize=(9.0, 8.5), sharex=True) as (_, ax):
        ax[0].plot(s, ch["T_e"], lw=1.0)
        style_axes(ax[0], "", "engine torque T_e (N m)", "inputs u = (T_e, T_m, F_b, "
                   "delta_f), eq. 2", legend=False)
        ax[1].plot(s, ch["T_m"], lw=1.0)
        ax[1].axhline(0.0, color="0.5", lw=0.6)
        style_axes(ax[1], "", "motor torque T_m (N m)", legend=False)
        ax[2].plot(s, ch["F_b"], lw=1.0)
        style_axes(ax[2], "", "brake force F_b (N)", legend=False)
        ax[3].plot(s, np.degrees(ch["delta_f"]), lw=1.0, label="delta_f")
        ax[3].plot(s, np.degrees(ch["delta_cmd"]), ":", lw=0.8, label="command")
        style_axes(ax[3], "distance s (m)", "front steer (deg)")
    return path


def plot_friction(out: Path, res: Any) -> Path:
    """Plot the friction-ellipse use of the front and rear axles along ``s``."""
    from .._plotting import figure, style_axes

    ch = res.channels
    path = out / "friction.png"
    with figure(path, figsize=(9.0, 3.5)) as (_, ax):
        ax.plot(ch["s"], ch["ellipse_f"], lw=0.9, label="front axle")
        ax.plot(ch["s"], ch["ellipse_r"], lw=0.9, label="rear axle")
        ax.axhline(1.0, color="k", lw=0.6)
        style_axes(ax, "distance s (m)", "friction-ellipse use (-)")
    return path


def plot_path(out: Path, res: Any, ref: Any, track: Track) -> Path:
    """Plot the reference line and the line driven, on the track (x, y)."""
    from .._plotting import figure, style_axes

    hd = track.heading
    nx, ny = -np.sin(hd), np.cos(hd)

    def line(s: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        sm = np.mod(s, track.length) if track.closed else s
        ts = np.append(track.s, track.length) if track.closed else track.s

        def f(a: np.ndarray) -> np.ndarray:
            return np.interp(sm, ts, np.append(a, a[0]) if track.closed else a)

        return f(track.x) + n * f(nx), f(track.y) + n * f(ny)

    path = out / "path.png"
    with figure(path, figsize=(7.5, 7.0)) as (_, ax):
        for w, sign in ((track.w_left, 1.0), (track.w_right, -1.0)):
            ax.plot(track.x + sign * w * nx, track.y + sign * w * ny, color="0.4", lw=0.7)
        ax.plot(*line(ref.s, ref.n), lw=1.2, label=f"{ref.solver.upper()} reference")
        ax.plot(*line(res.channels["s"], res.channels["n"]), "--", lw=1.0,
                label="closed loop")
        ax.set_aspect("equal")
        style_axes(ax, "x (m)", "y (m)", f"{track.name}: reference and driven line")
    return path


# ------------------------------------------------------------------------ report
def _fmt(v: Any, spec: str = ".3f") -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) \
        else format(v, spec)


def write_report(out: Path, veh: Vehicle, track: Track, reference: LapResult, data: dict,
                 figures: list[Path], wall: dict[str, float], argv: Sequence[str]) -> Path:
    """Write ``report.md``."""
    res, ref, loop, no_int = data["result"], data["reference"], data["loop"], \
        data["no_integral"]
    st = res.stats
    ch = res.channels
    opt = data["options"]

    def at_max(key: str) -> str:
        i = int(np.argmax(np.abs(ch[key])))
        return f"s = {ch['s'][i]:.1f} m"

    lines = [
        f"# Closed-loop servo lap: {veh.name} on {track.name}",
        "",
        f"Command: `{' '.join([PROG, *argv])}`",
        "",
        f"Reference: **{ref.solver.upper()}** lap ({reference.status}), "
        f"{ref.lap_time:.3f} s; final drive {veh.driveline.final_drive:g}, motor "
        f"reduction {veh.driveline.motor_ratio:g}; planned on "
        f"{data.get('planned_on', 'the vehicle')}.",
        "",
        "## Lap time",
        "",
        "| | lap time (s) | lost to tracking (s) | lost (%) |",
        "|---|---|---|---|",
        f"| reference ({ref.solver}) | {ref.lap_time:.3f} | | |",
        f"| closed loop (LQI) | {_fmt(res.lap_time)} | {_fmt(st.get('time_lost_s'))} | "
        f"{_fmt(st.get('time_lost_pct'))} |",
    ]
    pm_t = data.get("point_mass_lap_time_s")
    if pm_t is not None:
        lost = res.lap_time - pm_t if res.success else math.nan
        lines += [f"| point-mass lap ({ref.solver}, full friction) | {pm_t:.3f} | | |",
                  f"| closed loop against the point-mass lap | {_fmt(res.lap_time)} | "
                  f"{_fmt(lost)} | {_fmt(100 * lost / pm_t)} |"]
    if no_int is not None:
        s2 = no_int.stats
        lines.append(f"| closed loop without integral action (LQR) | {_fmt(no_int.lap_time)} | "
                     f"{_fmt(s2.get('time_lost_s'))} | {_fmt(s2.get('time_lost_pct'))} |")
    lines += [
        "",
        f"Status: {res.status} ({res.message}).",
        "",
        "## Largest errors",
        "",
        "| error | max abs | where | RMS |",
        "|---|---|---|---|",
        f"| speed vx - v_ref (m/s) | {st['max_abs_speed_error_mps']:.3f} | {at_max('e_v')} | "
        f"{st['rms_speed_error_mps']:.3f} |",
        f"| lateral offset n - n_ref (m) | {st['max_abs_offset_error_m']:.3f} | "
        f"{at_max('e_n')} | {st['rms_offset_error_m']:.3f} |",
        f"| yaw psi - psi_ref (deg) | {math.degrees(st['max_abs_yaw_error_rad']):.2f} | "
        f"{at_max('e_psi')} | {math.degrees(st['rms_yaw_error_rad']):.2f} |",
        "",
        f"Closest approach of the car's side to a track edge: "
        f"{st['min_edge_margin_m']:.3f} m (negative: the side is over the edge by that "
        f"much; the car is {veh.width:g} m wide); largest |n| {st['max_abs_offset_m']:.3f} m.",
    ]
    if no_int is not None:
        s2 = no_int.stats
        lines += ["", "Without integral action: max speed error "
                  f"{s2['max_abs_speed_error_mps']:.3f} m/s (RMS {s2['rms_speed_error_mps']:.3f}), "
                  f"max offset error {s2['max_abs_offset_error_m']:.3f} m "
                  f"(RMS {s2['rms_offset_error_m']:.3f}), status {no_int.status}."]
    lines += [
        "",
        "## Actuators and friction",
        "",
        "| quantity | value |",
        "|---|---|",
        f"| largest engine torque T_e (N m) | {st['max_engine_torque_nm']:.2f} |",
        f"| motor torque T_m range (N m) | {st['min_motor_torque_nm']:.2f} .. "
        f"{st['max_motor_torque_nm']:.2f} |",
        f"| largest brake force F_b (N) | {st['max_brake_force_n']:.1f} |",
        f"| largest steer (deg) | {math.degrees(st['max_abs_steer_rad']):.2f} |",
        f"| largest friction-ellipse use (-) | {st['max_ellipse']:.6f} |",
        f"| time at the friction limit (%) | {100 * st['time_at_friction_limit_frac']:.1f} |",
        f"| time drive-limited / brake-limited (%) | "
        f"{100 * st['time_drive_limited_frac']:.1f} / "
        f"{100 * st['time_brake_limited_frac']:.1f} |",
        f"| top speed (m/s) | {st['max_speed_mps']:.3f} |",
        "",
        "Drive-limited time includes running at the speed governor (the motor's "
        f"mechanical limit, {loop.model.speed_cap:.3f} m/s here) and traction-limited "
        "acceleration.",
        "",
        "## Where the time goes",
        "",
        ("- The reference is planned on the plant's axle model (rear drive, the steered "
         "front axle's drag Fy_f tan(delta) carried by the rear tyres: "
         "`chassis.steer_drag`); what it still lacks is the yaw inertia and the tyres' "
         "slip dynamics, so at the limit the car has only the friction margin to "
         "correct its errors with."
         if data.get("reference_model") == "plant" else
         "- The reference is a lap of the vehicle as given (the paper car: a point mass, "
         "all of mu_x Fz drives the car and the tyres make lateral force without drag). "
         "The single-track car drives its rear wheels "
         f"only (the rear axle carries {100 * loop.model.wr:.1f} % of the load), and its "
         "steered front tyre's lateral force has a backward component "
         "Fy sin(delta). Where the reference accelerates on the whole friction ellipse, "
         "the car falls behind in speed; at the limit in corners it runs a little wide."),
        "- The track's curvature steps (straight to arc) cannot be followed by a car "
        "with yaw inertia; the steer preview takes part of that.",
        "- A line that touches the edges (the OCP's n = +/-(w - width/2)) leaves no room "
        "for a lateral error there.",
        "## Controller",
        "",
        f"- LQI on eq. 8 with integral action on (x_dot, y); gains from the CARE at "
        f"{len(loop.schedule.speeds)} speeds "
        f"({', '.join(f'{v:.2f}' for v in loop.schedule.speeds)} m/s), interpolated in speed.",
        f"- Slowest closed-loop pole over the schedule: "
        f"{max(float(np.max(p.poles.real)) for p in loop.schedule.points):.3f} 1/s; "
        f"fastest: {min(float(np.min(p.poles.real)) for p in loop.schedule.points):.1f} 1/s.",
        f"- Weights (Bryson maxima): {asdict(opt.weights)}.",
        f"- Steer preview {opt.preview:g} s, actuator time constant {opt.steer_tau:g} s, "
        f"slip limiter x{opt.slip_limit:g}, drive split '{opt.split}'.",
        "",
        "Why integral action on (x_dot, y) and not on psi as well: with the progress x in "
        "the state, eq. 8 is not controllable (x + integral of the speed error does not "
        "depend on the inputs), and the three longitudinal inputs T_e, T_m, F_b act along "
        "one direction, so two effective inputs cannot hold three integrals; see "
        "`servo/lqi.py`.",
        "",
        "## Run time",
        "",
        f"- reference lap: {wall['reference']:.2f} s; servo design: "
        f"{wall['design']:.2f} s; closed-loop lap ({st['method']}, {st['steps']} steps, "
        f"{st['nfev']} evaluations): {st['run_time_s']:.2f} s.",
        "",
        "## Figures",
        "",
    ]
    lines += [f"![{p.stem}]({p.name})" for p in figures]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def write_csv(out: Path, res: Any) -> Path:
    """Write the time histories to ``lap.csv`` (SI units in the header)."""
    from hybridlap.servo.simulate import SERVO_CHANNELS

    keys = [k for k in SERVO_CHANNELS if k in res.channels]
    path = out / "lap.csv"
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([f"{k} [{SERVO_CHANNELS[k][0]}]" for k in keys])
        cols = [np.asarray(res.channels[k], dtype=float) for k in keys]
        for row in zip(*cols, strict=True):
            w.writerow([f"{v:.6g}" for v in row])
    return path


def _against_point_mass(res: Any, pm_time: float | None) -> dict[str, float | None]:
    """Return the closed loop against the plain point-mass lap (s, %); None if undefined."""
    if pm_time is None or not res.success:
        return {"point_mass_lap_time_s": pm_time, "time_lost_vs_point_mass_s": None,
                "time_lost_vs_point_mass_pct": None}
    lost = res.lap_time - pm_time
    return {"point_mass_lap_time_s": pm_time, "time_lost_vs_point_mass_s": lost,
            "time_lost_vs_point_mass_pct": 100.0 * lost / pm_time}


def main(argv: Sequence[str] | None = None) -> int:
    """Run the servo study; return the exit status (0 ok, 1 lap failed, 2 bad input).

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments (default: ``sys.argv[1:]``); see ``--help``.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        prepare_out(args.out, args.force, STUDY_RUN_FILES, create=False)
        veh = hybridlap.load_vehicle(args.vehicle)
        track = hybridlap.load_track(args.track)
    except (_UsageError, InputError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    wall: dict[str, float] = {}
    t0 = time.perf_counter()
    try:
        from hybridlap.servo.reference import planning_vehicle

        if args.friction_margin is None:
            args.friction_margin = DEFAULT_MARGIN[args.reference]
        planned = planning_vehicle(veh, args.reference_model, args.friction_margin)
        reference = reference_lap(planned, track, args.reference, args.quick)
        wall["reference"] = time.perf_counter() - t0
        pm = point_mass_lap(veh, track, args.reference, planned, reference, args.quick)
        data = run(veh, track, reference, args.quick, args.governor_band)
    except InputError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    res = data["result"]
    wall["design"] = data["design_time_s"]
    model = "the plant model" if args.reference_model == "plant" else "the vehicle"
    data["planned_on"] = f"{model}, friction x{args.friction_margin:g}"
    data["reference_model"] = args.reference_model
    data["point_mass_lap_time_s"] = float(pm.lap_time) if pm.success else None
    out.mkdir(parents=True, exist_ok=True)
    write_run_json(out, PROG, args, {"vehicle": veh}, {"track": track.name})
    figs = [plot_tracking(out, res, data["reference"], track, veh), plot_inputs(out, res),
            plot_friction(out, res), plot_path(out, res, data["reference"], track)]
    report = write_report(out, veh, track, reference, data, figs, wall, argv)
    write_csv(out, res)
    summary = {"track": track.name, "vehicle": veh.name, "reference": args.reference,
               "reference_model": args.reference_model,
               "friction_margin": args.friction_margin,
               **res.summary(), "reference_time_s": wall["reference"],
               **_against_point_mass(res, data["point_mass_lap_time_s"])}
    if data["no_integral"] is not None:
        summary["no_integral"] = data["no_integral"].summary()
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if not args.quiet:
        st = res.stats
        print(f"{track.name}: {args.reference} reference {res.reference_lap_time:.3f} s, "
              f"closed loop {_fmt(res.lap_time)} s (lost {_fmt(st.get('time_lost_s'))} s, "
              f"{_fmt(st.get('time_lost_pct'), '.2f')} %); max errors: speed "
              f"{st['max_abs_speed_error_mps']:.3f} m/s, offset "
              f"{st['max_abs_offset_error_m']:.3f} m, yaw "
              f"{math.degrees(st['max_abs_yaw_error_rad']):.2f} deg; ellipse "
              f"{st['max_ellipse']:.4f}; closed-loop run {st['run_time_s']:.2f} s")
        pmv = summary["point_mass_lap_time_s"]
        print(f"against the point-mass lap {_fmt(pmv)} s: closed loop "
              f"{_fmt(summary['time_lost_vs_point_mass_s'], '+.3f')} s "
              f"({_fmt(summary['time_lost_vs_point_mass_pct'], '+.2f')} %)")
        print(f"wrote {report}")
    return 0 if res.success else 1


if __name__ == "__main__":
    sys.exit(main())
