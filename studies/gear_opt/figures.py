"""The gear study's figures (matplotlib, Agg), each written to a PNG file."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

import hybridlap
from hybridlap import Track, Vehicle, qss
from hybridlap import physics as ph

from .config import PAPER_OPTIMUM
from .report import _f
from .study import SINGLE_MOTOR_RATIO, OCPCase, Study, geared, gearing_limits, modes_for
from .tables import _lap_or_status


def _plots() -> Any:
    from .. import _plotting

    return _plotting


def _lap_label(res: hybridlap.LapResult) -> str:
    return f"{res.lap_time:.2f} s" if res.success else "fails"


def fig_speed_traces(path: Path, veh: Vehicle, track: Track, pairs: Sequence[tuple[float,
                     float]], label: Callable[[float, float], str], title: str) -> list[
                         hybridlap.LapResult]:
    """Speed vs distance, paper start mode, for each (final drive, motor reduction).

    A second panel draws the full-throttle acceleration on a straight against speed,
    ``(min(F_drive, mu_x Fz) - R) / m``, with the tyre limit: the slope of each trace.
    """
    pl = _plots()
    out = []
    with pl.figure(path, 1, 2, figsize=(12, 4.6),
                   gridspec_kw={"width_ratios": [1.6, 1]}) as (fig, (ax, ax2)):
        for fd, mr in pairs:
            res = qss.solve(geared(veh, fd, mr), track, start="paper")
            out.append(res)
            if res.success:
                line, = ax.plot(res.s, res.v, lw=1.3,
                                label=f"{label(fd, mr)}: {_lap_label(res)}")
            else:
                line, = ax.plot([], [], label=f"{label(fd, mr)}: {res.status}")
            vtop = qss.qss_top_speed(veh, fd, mr)
            v = np.linspace(0.0, vtop, 300)
            a = (np.minimum(ph.drive_force_max(v, fd, mr, veh),
                            veh.tyre.mu_x * ph.normal_load(v, veh))
                 - ph.resistance(v, veh)) / veh.mass
            ax2.plot(v, a, color=line.get_color(), lw=1.6, label=label(fd, mr))
        vmax = max([r.top_speed for r in out if r.success] + [1.0])
        vv = np.linspace(0.0, vmax, 100)
        ax2.plot(vv, (veh.tyre.mu_x * ph.normal_load(vv, veh) - ph.resistance(vv, veh))
                 / veh.mass, "k:", lw=1.0, label=r"tyre limit $\mu_x g - R/m$")
        pl.style_axes(ax, "distance s (m)", "speed v (m/s)", title)
        pl.style_axes(ax2, "speed v (m/s)", "full-throttle acceleration (m/s^2)",
                      "acceleration on a straight")
    return out


def _fd_curve(veh: Vehicle, track: Track, fds: np.ndarray, mr: float, mode: str) -> np.ndarray:
    return qss.sweep(veh, track, fds, [mr], start=mode)[:, 0]


def fig_lap_time_vs(path: Path, study: Study, axis: str
                    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Figure 16 (``axis="fd"``) or 17 (``"mr"``): lap time against one ratio.

    The hybrid is drawn at the other ratio of its paper-start optimum, in both start
    modes; Figure 16 adds the engine-only car (same mass), Figure 17 the paper's final
    drive 12.

    Returns
    -------
    x : ndarray
        The ratio axis (-).
    curves : dict
        ``"<mode>@<other ratio>"`` (hybrid) or ``"engine_only:<mode>"`` -> lap times (s)
        along ``x``.
    """
    pl = _plots()
    veh, track = study.vehicle, study.main
    opt = study.case(track, "paper").optimum
    modes = modes_for(track)
    curves: dict[str, np.ndarray] = {}
    lines: list[tuple[str, str, Vehicle, str, float, str]] = []  # key, label, car, mode..
    if axis == "fd":
        ax_vals = study.final_drives
        lo, hi = float(ax_vals[0]), float(ax_vals[-1])
        x = np.unique(np.concatenate([np.linspace(lo, hi, 4 * ax_vals.size), ax_vals,
                                      np.linspace(lo, min(hi, 4.0 * lo), 41),
                                      [opt.final_drive]]))
        for m in modes:
            lines.append((f"{m}@{opt.motor_ratio:.4g}",
                          f"hybrid, {m} start, motor reduction {opt.motor_ratio:.3g}", veh, m,
                          opt.motor_ratio, "-" if m == "paper" else "--"))
        if "engine_only" in study.cars:
            for m in modes:
                lines.append((f"engine_only:{m}", f"engine only (same mass), {m} start",
                              study.cars["engine_only"], m, SINGLE_MOTOR_RATIO,
                              ":" if m == "paper" else "-."))
        xlabel = "final drive ratio (-)"
    else:
        ax_vals = study.motor_ratios
        lo, hi = float(ax_vals[0]), float(ax_vals[-1])
        x = np.unique(np.concatenate([np.linspace(lo, hi, 4 * max(ax_vals.size, 2)), ax_vals,
                                      [opt.motor_ratio]]))
        for m, other in [(m, opt.final_drive) for m in modes] + [("paper", PAPER_OPTIMUM[0])]:
            lines.append((f"{m}@{other:.4g}", f"hybrid, {m} start, final drive {other:.3g}",
                          veh, m, other, "-" if m == "paper" else "--"))
        xlabel = "motor reduction ratio (-)"
    with pl.figure(path, 1, 2, figsize=(11.5, 4.6)) as (fig, axes):
        for key, lab, car, mode, other, style in lines:
            if axis == "fd":
                t = qss.sweep(car, track, x, [other], start=mode)[:, 0]
            else:
                t = qss.sweep(car, track, [other], x, start=mode)[0, :]
            curves[key] = t
            for ax in axes:
                ax.plot(x, t, style, lw=1.3, label=lab)
        xo = opt.final_drive if axis == "fd" else opt.motor_ratio
        px = PAPER_OPTIMUM[0] if axis == "fd" else PAPER_OPTIMUM[1]
        for ax in axes:
            ax.plot(xo, opt.lap_time, "k*", ms=10,
                    label=f"hybrid's refined optimum, paper start ({opt.lap_time:.2f} s)")
            ax.axvline(px, color="grey", lw=0.8, ls=":", label=f"paper's optimum ({px:g})")
        if len(x) > 1:
            axes[0].set_yscale("log")
        pl.style_axes(axes[0], xlabel, "lap time (s)",
                      f"{track.name}: whole range (log scale)")
        # zoom: where some curve is within 50 % of the best lap
        stack = np.vstack(list(curves.values()))
        if np.any(np.isfinite(stack)):
            tmin = float(np.nanmin(stack))
            near = np.any(stack <= 1.5 * tmin, axis=0)
            xs = x[near]
            pad = 0.05 * max(float(xs.max() - xs.min()), 0.1)
            axes[1].set_xlim(float(xs.min()) - pad, float(xs.max()) + pad)
            axes[1].set_ylim(tmin * 0.98, tmin * 1.5)
        pl.style_axes(axes[1], xlabel, "lap time (s)", "zoom on the optimum")
        for ax in axes:
            ax.legend(fontsize=7)
        fig.suptitle("Figure 16: lap time vs final drive" if axis == "fd"
                     else "Figure 17: lap time vs motor reduction", fontsize=11)
    return x, curves


def fig_map(path: Path, study: Study) -> None:
    """Lap-time maps over (final drive, motor reduction) on the main circuit, each mode."""
    from matplotlib.colors import LogNorm

    pl = _plots()
    track = study.main
    modes = modes_for(track)
    with pl.figure(path, 1, len(modes), figsize=(6.2 * len(modes), 4.8)) as (fig, axes):
        axes = np.atleast_1d(axes)
        for ax, mode in zip(axes, modes, strict=True):
            c = study.case(track, mode)
            g = c.grid
            fds, mrs = study.final_drives, study.motor_ratios[:g.shape[1]]
            if fds.size > 1 and mrs.size > 1 and np.any(np.isfinite(g)):
                vmin, vmax = np.nanmin(g), np.nanmax(g)
                im = ax.pcolormesh(fds, mrs, g.T, shading="nearest", cmap="viridis_r",
                                   norm=LogNorm(vmin=vmin, vmax=max(vmax, vmin * 1.001)))
                fig.colorbar(im, ax=ax, label="lap time (s)")
                levels = vmin * np.array([1.02, 1.05, 1.1, 1.25, 1.5, 2, 3, 5, 10])
                levels = levels[levels < vmax]
                if levels.size:
                    cs = ax.contour(fds, mrs, g.T, levels=levels, colors="w",
                                    linewidths=0.6)
                    ax.clabel(cs, fmt=lambda v: f"{v:.0f} s" if v >= 100 else f"{v:.1f} s",
                              fontsize=6)
            else:
                ax.text(0.5, 0.5, "map needs two free ratios", transform=ax.transAxes,
                        ha="center")
            o = c.optimum
            if o.success:
                ax.plot(o.grid_final_drive, o.grid_motor_ratio, "wx", ms=9, mew=2,
                        label=f"best grid point ({o.grid_lap_time:.2f} s)")
                ax.plot(o.final_drive, o.motor_ratio, "r*", ms=13,
                        label=f"refined FD {o.final_drive:.3f}, MR {o.motor_ratio:.3f} "
                              f"({o.lap_time:.2f} s)")
            ax.plot(*PAPER_OPTIMUM, "o", mfc="none", mec="orange", ms=11, mew=2,
                    label="paper's optimum (FD 12, MR 2)")
            pl.style_axes(ax, "final drive ratio (-)", "motor reduction ratio (-)",
                          f"{track.name}, {mode} start")
            ax.legend(fontsize=7, loc="upper right")


def fig_circuits(path: Path, study: Study) -> None:
    """Lap time (best motor reduction) vs final drive on every circuit, normalised.

    Flying (standing) laps; on the extended grid where the circuit has one, so that the
    optimum is inside the plotted range.
    """
    pl = _plots()
    with pl.figure(path, 1, 2, figsize=(11.5, 4.6)) as (fig, axes):
        for track in study.tracks:
            c = study.case(track, modes_for(track)[1])
            if c.extended is not None and c.extended_grid is not None and \
                    c.extended_axes is not None:
                o, fd_ax, grid = c.extended, c.extended_axes[0], c.extended_grid
            else:
                o, fd_ax, grid = c.optimum, study.final_drives, c.grid
            if not o.success:
                continue
            best = np.nanmin(np.where(np.isfinite(grid), grid, np.inf), axis=1)
            best = np.where(np.isfinite(best), best, np.nan)
            line, = axes[0].plot(fd_ax, best / o.lap_time, "-o", ms=3,
                                 label=f"{track.name} ({c.mode}): FD {o.final_drive:.2f}, "
                                       f"MR {o.motor_ratio:.2f}")
            axes[0].axvline(o.final_drive, color=line.get_color(), lw=0.8, ls=":")
            res = qss.solve(geared(study.vehicle, o.final_drive, o.motor_ratio), track,
                            start=c.mode)
            if res.success:
                axes[1].plot(res.s / track.length, res.v, lw=1.0, color=line.get_color(),
                             label=f"{track.name}: {o.lap_time:.2f} s")
        fd0 = float(study.final_drives[0])
        axes[0].axvspan(axes[0].get_xlim()[0] if study.final_drives.size else fd0, fd0,
                        color="grey", alpha=0.12, label="below the swept range")
        axes[0].set_xscale("log")
        axes[0].set_yscale("log")
        axes[0].set_ylim(0.98, 4.0)
        pl.style_axes(axes[0], "final drive ratio (-)",
                      "lap time / circuit's best (-), best motor reduction",
                      "the optimum moves between circuits")
        pl.style_axes(axes[1], "distance / lap length (-)", "speed v (m/s)",
                      "speed at each circuit's best gearing")


def fig_traction(path: Path, veh: Vehicle, gearings: Sequence[tuple[float, float, str]]
                 ) -> None:
    """Wheel force vs speed: each gear, the motor, the total and the tyre limit."""
    pl = _plots()
    with pl.figure(path, 1, len(gearings), figsize=(6.0 * len(gearings), 4.6)) as (fig, axes):
        axes = np.atleast_1d(axes)
        for ax, (fd, mr, what) in zip(axes, gearings, strict=True):
            lim = gearing_limits(veh, fd, mr)
            vmax = 1.15 * max([x for x in (lim["v_rev6"], lim["v_motor_cap"], lim["v_top"])
                               if math.isfinite(x)] + [1.0])
            v = np.linspace(0.0, vmax, 800)
            if veh.engine is not None and veh.gearbox is not None:
                gb, r, eta = veh.gearbox, veh.tyre.radius, veh.driveline.efficiency
                for g, ratio in enumerate(gb.ratios, start=1):
                    w = v / r * gb.primary * ratio * fd
                    f = ph.engine_torque(w, veh) * gb.primary * ratio * fd * eta / r
                    ok = w <= veh.engine.rev_limit
                    ax.plot(v[ok], f[ok], lw=0.9, alpha=0.8, label=f"engine gear {g}")
            if veh.motor is not None:
                fm = ph.motor_force_max(v, fd, mr, veh)
                ok = v <= lim["v_motor_cap"]
                ax.plot(v[ok], fm[ok], "k--", lw=1.3, label="motor")
                if math.isfinite(lim["v_motor_cap"]) and lim["v_motor_cap"] < vmax:
                    ax.axvline(lim["v_motor_cap"], color="k", lw=0.8, ls=":",
                               label=f"motor {veh.motor.max_speed * 30 / math.pi:.0f} rpm "
                                     f"limit {lim['v_motor_cap']:.2f} m/s")
            tot = ph.drive_force_max(v, fd, mr, veh)
            if veh.motor is not None:
                tot = np.where(v <= lim["v_motor_cap"], tot, np.nan)
            ax.plot(v, tot, "r-", lw=2.0, label="total (shift at the rev limit)")
            ax.plot(v, veh.tyre.mu_x * ph.normal_load(v, veh), "b-", lw=2.0,
                    label=r"tyre limit $\mu_x F_z$")
            ax.plot(v, ph.resistance(v, veh), color="grey", lw=1.0,
                    label="drag + rolling resistance")
            ax.set_xlim(0, vmax)
            pl.style_axes(ax, "speed v (m/s)", "force at the wheels (N)",
                          f"{what}: FD {fd:.3g}, MR {mr:.3g}, top speed {lim['v_top']:.2f} m/s")
            ax.legend(fontsize=6.5, loc="upper right")


def fig_ggv(path: Path, veh: Vehicle, title: str) -> None:
    """Plot the GGV envelope (the paper's Figure 10) at one gearing."""
    import matplotlib

    pl = _plots()
    env = qss.ggv(veh, n_ay=81)
    v = env["v"]
    cmap = matplotlib.colormaps["plasma"]
    with pl.figure(path, 1, 2, figsize=(11, 4.6)) as (fig, axes):
        for k in range(v.size):
            col = cmap(k / max(v.size - 1, 1))
            ay = env["ay"][k]
            axes[0].plot(np.concatenate([ay, ay[::-1]]),
                         np.concatenate([env["ax_drive"][k], env["ax_brake"][k][::-1]]),
                         color=col, lw=1.0, label=f"{v[k]:.1f} m/s" if k % 2 == 0 else None)
        axes[0].set_aspect("equal", adjustable="datalim")
        pl.style_axes(axes[0], "lateral acceleration a_y (m/s^2)",
                      "longitudinal acceleration a_x (m/s^2)", "g-g diagram at each speed")
        axes[0].legend(fontsize=6.5, loc="center", ncol=2)
        vv = np.linspace(0, v[-1], 200)
        env2 = qss.ggv(veh, speeds=vv, n_ay=3)
        axes[1].plot(vv, env2["ax_drive"][:, 1], "r-", label="max acceleration (a_y = 0)")
        axes[1].plot(vv, env2["ax_brake"][:, 1], "b-", label="max deceleration (a_y = 0)")
        axes[1].plot(vv, env2["ay"][:, 2], "g-", label="max lateral acceleration")
        pl.style_axes(axes[1], "speed v (m/s)", "acceleration (m/s^2)", "envelope vs speed")
        fig.suptitle(f"GGV envelope: {title}", fontsize=11)


def fig_torque(path: Path, veh: Vehicle) -> None:
    """Engine and motor full-load torque and power (the paper's Figures 6 and 8)."""
    pl = _plots()
    rpm = 30.0 / math.pi
    with pl.figure(path, 1, 2, figsize=(11, 4.3)) as (fig, axes):
        if veh.engine is not None:
            e = veh.engine
            w = np.linspace(e.speed[0], e.rev_limit, 300)
            t = np.interp(w, e.speed, e.torque)
            ax = axes[0]
            ax.plot(w * rpm, t, "r-", label="torque")
            ax.plot(np.asarray(e.speed) * rpm, e.torque, "ro", ms=4, label="table points")
            ax.axvline(e.idle_speed * rpm, color="grey", ls=":", lw=0.8,
                       label=f"launch floor {e.idle_speed * rpm:.0f} rpm")
            ax2 = ax.twinx()
            ax2.plot(w * rpm, t * w / 1e3, "b--", label="power")
            ax2.set_ylabel("power (kW)")
            pl.style_axes(ax, "engine speed (rpm)", "torque (N*m)",
                          "engine full load (Figure 6)")
            ax.legend(fontsize=7, loc="lower left")
            ax2.legend(fontsize=7, loc="lower right")
        else:
            axes[0].text(0.5, 0.5, "no engine", ha="center", transform=axes[0].transAxes)
        if veh.motor is not None:
            mo = veh.motor
            top = mo.speed_limit if math.isfinite(mo.speed_limit) else mo.no_load_speed
            w = np.linspace(0.0, max(top, mo.no_load_speed) * 1.02, 400)
            ax = axes[1]
            ax2 = ax.twinx()
            for volt, ls in ((mo.voltage, "-"), (mo.rated_voltage, ":")):
                m2 = dataclasses.replace(mo, voltage=volt)
                t = ph.motor_torque_max(w, m2)
                ax.plot(w * rpm, t, "r" + ls, label=f"torque at {volt:g} V")
                ax2.plot(w * rpm, t * w / 1e3, "b" + ls, label=f"power at {volt:g} V")
            if math.isfinite(mo.speed_limit):
                ax.axvline(mo.speed_limit * rpm, color="k", ls="--", lw=0.8,
                           label=f"mechanical limit {mo.speed_limit * rpm:.0f} rpm")
            ax2.set_ylabel("power (kW)")
            pl.style_axes(ax, "motor speed (rpm)", "torque (N*m)",
                          "motor full load (Figure 8)")
            ax.legend(fontsize=7, loc="lower left")
            ax2.legend(fontsize=7, loc="center right")
        else:
            axes[1].text(0.5, 0.5, "no motor", ha="center", transform=axes[1].transAxes)


def fig_racing_line(path: Path, veh: Vehicle, oc: OCPCase) -> None:
    """Draw the racing line of the joint OCP optimum on one circuit.

    Left: the track edges (the centreline plus ``w_left`` and minus ``w_right`` along its
    normal) and the racing line coloured by speed, equal aspect. Right: speed against
    distance for the OCP with the width, the OCP at zero width and QSS (at the QSS
    optimum's ratios), and the lateral offset ``n`` within the usable width (the track
    edges minus half the car's width).
    """
    from hybridlap.ocp.plots import track_edges
    from matplotlib.collections import LineCollection
    from matplotlib.colors import Normalize

    pl = _plots()
    track, res = oc.track, oc.line
    fd_q, mr_q = oc.refined[0], oc.refined[1]

    def closed(a: np.ndarray) -> np.ndarray:
        return np.append(a, a[0]) if track.closed else a

    with pl.figure(path, 2, 2, figsize=(13.0, 6.6),
                   gridspec_kw={"width_ratios": [1.2, 1]}) as (fig, axes):
        gs = axes[0, 0].get_gridspec()
        for a in axes[:, 0]:
            a.remove()
        ax = fig.add_subplot(gs[:, 0])
        ax_v, ax_n = axes[0, 1], axes[1, 1]
        xl, yl, xr, yr = track_edges(track)
        ax.plot(closed(xl), closed(yl), color="0.2", lw=0.9, label="track edges")
        ax.plot(closed(xr), closed(yr), color="0.2", lw=0.9)
        ax.plot(closed(track.x), closed(track.y), color="0.6", lw=0.6, ls="--",
                label="centreline")
        if res is not None:
            ch = res.channels
            x, y, v = (closed(np.asarray(ch[k], float)) for k in ("x", "y", "v"))
            seg = np.stack([np.column_stack([x[:-1], y[:-1]]),
                            np.column_stack([x[1:], y[1:]])], axis=1)
            lc = LineCollection(seg, cmap="plasma", lw=2.4,
                                norm=Normalize(float(v.min()), float(v.max())))
            lc.set_array(0.5 * (v[:-1] + v[1:]))
            ax.add_collection(lc)
            fig.colorbar(lc, ax=ax, label="speed v (m/s)", shrink=0.85)
            title = (f"{track.name}: racing line, FD {res.params['final_drive']:.3g}, "
                     f"MR {res.params['motor_ratio']:.3g}, lap {res.lap_time:.3f} s")
        else:
            status = oc.joint[1].status if oc.joint[1] is not None else "not run"
            ax.text(0.5, 0.5, f"OCP failed: {status}", transform=ax.transAxes,
                    ha="center", color="r")
            title = f"{track.name}: OCP failed"
        ax.set_aspect("equal", adjustable="datalim")
        pl.style_axes(ax, "x (m)", "y (m)", title)
        # speed traces
        q = qss.solve(geared(veh, fd_q, mr_q), track, start=oc.mode)
        traces = [(res, f"OCP with width (joint optimum): {_lap_or_status(res)}", "C3",
                   "-"),
                  (oc.zero, f"OCP at zero width, FD {fd_q:.3g}, MR {mr_q:.3g}: "
                            f"{_lap_or_status(oc.zero)}", "C0", "-"),
                  (q, f"QSS on the centreline, same ratios: {_lap_or_status(q)}", "k", ":")]
        for r, lab, col, ls in traces:
            if r is not None and r.success:
                ax_v.plot(r.channels["s"], r.channels["v"], color=col, ls=ls, lw=1.2,
                          label=lab)
        pl.style_axes(ax_v, "distance s (m)", "speed v (m/s)",
                      f"speed; racing-line gain {_f(oc.gain[1], '.1f')} % at the QSS "
                      f"optimum's ratios")
        # lateral offset within the usable width
        mesh = track.resample(oc.ds)
        half = 0.5 * veh.width
        ax_n.fill_between(mesh.s, -(mesh.w_right - half), mesh.w_left - half,
                          color="0.85", label="usable width (edges - half the car)")
        if res is not None:
            ax_n.plot(res.channels["s"], res.channels["n"], "C3", lw=1.2,
                      label="racing line n (positive left)")
        ax_n.axhline(0.0, color="0.5", lw=0.6, ls="--")
        pl.style_axes(ax_n, "distance s (m)", "lateral offset n (m)",
                      f"offset from the centreline (OCP mesh {oc.ds:g} m, "
                      f"{oc.n_points} points)")
