"""The gear study's figures (matplotlib, Agg), each written to a PNG file."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from hybridlap.qss.optimize import RatioOptimum as Optimum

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
    traces: list[tuple[np.ndarray, np.ndarray, Any, str, float]] = []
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
            traces.append((v, a, line.get_color(), label(fd, mr), vtop))
        vmax = max([r.top_speed for r in out if r.success] + [1.0])
        vv = np.linspace(0.0, vmax, 100)
        # the tyre limit underneath, thin; the traces over it, thicker, each ending in a
        # dot at its top speed, so that a traction-limited launch stays visible on it
        ax2.plot(vv, (veh.tyre.mu_x * ph.normal_load(vv, veh) - ph.resistance(vv, veh))
                 / veh.mass, color="0.55", lw=4.0, alpha=0.5, zorder=1,
                 label=r"tyre limit $\mu_x g - R/m$")
        styles = ("-", "--", "-.", ":")
        for k, (v, a, color, lab, vtop) in enumerate(traces):
            ax2.plot(v, a, styles[k % len(styles)], color=color, lw=2.0, zorder=3,
                     label=f"{lab} (top {vtop:.1f} m/s)")
            ax2.plot(v[-1:], a[-1:], "o", color=color, ms=6, zorder=4)
        slow = [tr for tr in traces if tr[4] < 0.25 * vmax]
        if slow:  # the short traces again, magnified
            vz = 1.15 * max(tr[4] for tr in slow)
            ins = ax2.inset_axes((0.52, 0.40, 0.45, 0.35))
            ins.plot(vv[vv <= vz], ((veh.tyre.mu_x * ph.normal_load(vv, veh)
                                     - ph.resistance(vv, veh)) / veh.mass)[vv <= vz],
                     color="0.55", lw=4.0, alpha=0.5, zorder=1)
            for k, (v, a, color, _, vtop) in enumerate(traces):
                keep = v <= vz
                ins.plot(v[keep], a[keep], styles[k % len(styles)], color=color, lw=1.8,
                         zorder=3)
                if vtop <= vz:
                    ins.plot(v[-1:], a[-1:], "o", color=color, ms=5, zorder=4)
            ins.set_xlim(0.0, vz)
            ins.set_title(f"0-{vz:.1f} m/s", fontsize=7)
            ins.tick_params(labelsize=6)
            ins.grid(alpha=0.3)
        pl.style_axes(ax, "distance s (m)", "speed v (m/s)", title)
        pl.style_axes(ax2, "speed v (m/s)", "full-throttle acceleration (m/s^2)",
                      "acceleration on a straight")
    return out


def _fd_curve(veh: Vehicle, track: Track, fds: np.ndarray, mr: float, mode: str) -> np.ndarray:
    return qss.sweep(veh, track, fds, [mr], start=mode)[:, 0]


def _mode_of(label: str) -> str:
    """Return ", <mode> start" of a curve label, or ``""``."""
    parts = [p.strip() for p in label.split(",")]
    return next((f", {p}" for p in parts if p.endswith("start")), "")


def _legend_in_view(ax: Any, **kw: Any) -> None:
    """Draw the legend of the lines that have a point inside the axes' view only."""
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    handles, labels = [], []
    for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
        xd = np.atleast_1d(np.asarray(getattr(h, "get_xdata", lambda: [])(), dtype=float))
        yd = np.atleast_1d(np.asarray(getattr(h, "get_ydata", lambda: [])(), dtype=float))
        if xd.size == 2 and np.all(xd == xd[0]):  # axvline: x only
            inside = x0 <= xd[0] <= x1
        elif xd.size and yd.size == xd.size:
            inside = bool(np.any((xd >= x0) & (xd <= x1) & (yd >= y0) & (yd <= y1)))
        else:
            inside = True
        if inside:
            handles.append(h)
            labels.append(lab)
    if handles:
        ax.legend(handles, labels, **kw)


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
        minima = []
        for key, lab, car, mode, other, style in lines:
            if axis == "fd":
                t = qss.sweep(car, track, x, [other], start=mode)[:, 0]
            else:
                t = qss.sweep(car, track, [other], x, start=mode)[0, :]
            curves[key] = t
            for ax in axes:
                ln, = ax.plot(x, t, style, lw=1.3, label=lab)
            if np.any(np.isfinite(t)):  # each curve's own minimum, in its colour
                k = int(np.nanargmin(t))
                minima.append((float(x[k]), float(t[k]), ln.get_color(), lab))
        xo = opt.final_drive if axis == "fd" else opt.motor_ratio
        px = PAPER_OPTIMUM[0] if axis == "fd" else PAPER_OPTIMUM[1]
        for ax in axes:
            for xm, tm, color, _ in minima:
                ax.plot(xm, tm, "o", mfc="none", mec=color, ms=9, mew=1.6, zorder=4)
            ax.plot(xo, opt.lap_time, "k*", ms=10, zorder=5,
                    label=f"hybrid's refined optimum, paper start ({opt.lap_time:.2f} s)")
        axes[0].axvline(px, color="grey", lw=0.8, ls=":", label=f"paper's optimum ({px:g})")
        if len(x) > 1:
            axes[0].set_yscale("log")
        pl.style_axes(axes[0], xlabel, "lap time (s)",
                      f"{track.name}: whole range (log scale); o: each curve's minimum")
        # zoom: where some curve is within 50 % of the best lap, the range's edge included
        stack = np.vstack(list(curves.values()))
        if np.any(np.isfinite(stack)):
            tmin = float(np.nanmin(stack))
            near = np.any(stack <= 1.5 * tmin, axis=0)
            xs = x[near]
            pad = 0.05 * max(float(xs.max() - xs.min()), 0.1)
            x0, x1 = float(xs.min()) - pad, float(xs.max()) + pad
            axes[1].set_xlim(x0, x1)
            axes[1].set_ylim(tmin * 0.98, tmin * 1.5)
            if x0 <= px <= x1:
                axes[1].axvline(px, color="grey", lw=0.8, ls=":",
                                label=f"paper's optimum ({px:g})")
            else:
                axes[1].annotate(f"paper's optimum ({px:g}) off this view",
                                 xy=(0.99, 0.03), xycoords="axes fraction", ha="right",
                                 fontsize=7, color="grey")
        pl.style_axes(axes[1], xlabel, "lap time (s)", "zoom on the optimum")
        for ax in axes:
            _legend_in_view(ax, fontsize=7)
        axes[1].text(0.01, 0.97, "\n".join(f"min {lab.split(',')[0]}{_mode_of(lab)}: "
                                           f"{xm:.3g} -> {tm:.2f} s"
                                           for xm, tm, _, lab in minima),
                     transform=axes[1].transAxes, va="top", fontsize=6.5,
                     bbox={"fc": "white", "alpha": 0.8, "lw": 0})
        fig.suptitle("Figure 16: lap time vs final drive" if axis == "fd"
                     else "Figure 17: lap time vs motor reduction", fontsize=11)
    return x, curves


#: the lap-time map's colour scale: time over the best lap (%), clipped here
MAP_CLIP_PCT = 25.0
#: its contour levels (% over the best lap)
MAP_LEVELS_PCT = (1.0, 2.0, 5.0, 10.0, 20.0)


def fig_map(path: Path, study: Study) -> None:
    """Lap-time maps over (final drive, motor reduction) on the main circuit, each mode.

    Each mode gets two panels on a linear scale of the time over the mode's best lap (%,
    clipped at :data:`MAP_CLIP_PCT`): the paper's whole ranges, with the paper's optimum,
    and a zoom on the region within the clip, with the extended search below the paper's
    ranges drawn over it. Every optimum is marked in both (the grid's best point, the
    refined optimum, the extended search's optimum, the paper's), each with its own
    marker so that none hides another.
    """
    pl = _plots()
    track = study.main
    modes = modes_for(track)
    with pl.figure(path, len(modes), 2, figsize=(12.4, 4.6 * len(modes))) as (fig, axes):
        axes = np.atleast_2d(axes)
        for row, mode in zip(axes, modes, strict=True):
            c = study.case(track, mode)
            o = c.optimum
            layers = [(study.final_drives, study.motor_ratios[:c.grid.shape[1]], c.grid)]
            if c.extended_axes is not None and c.extended_grid is not None:
                layers.append((*c.extended_axes, c.extended_grid))
            finite = [np.nanmin(g) for _, _, g in layers if np.any(np.isfinite(g))]
            finite += [x.lap_time for x in (o, c.extended)
                       if x is not None and x.success and math.isfinite(x.lap_time)]
            best = min(finite) if finite else math.nan
            for k, ax in enumerate(row):
                zoom = k == 1
                im = None
                for fds, mrs, g in (layers if zoom else layers[:1]):
                    if fds.size < 2 or mrs.size < 2 or not np.isfinite(best):
                        continue
                    pct = 100.0 * (g / best - 1.0)
                    im = ax.pcolormesh(fds, mrs, np.minimum(pct, MAP_CLIP_PCT).T,
                                       shading="nearest", cmap="viridis_r", vmin=0.0,
                                       vmax=MAP_CLIP_PCT)
                    cs = ax.contour(fds, mrs, pct.T, levels=list(MAP_LEVELS_PCT),
                                    colors="w", linewidths=0.7)
                    ax.clabel(cs, fmt=lambda v: f"+{v:g} %", fontsize=7, inline=True,
                              inline_spacing=2)
                if im is None:
                    ax.text(0.5, 0.5, "map needs two free ratios", transform=ax.transAxes,
                            ha="center")
                else:
                    fig.colorbar(im, ax=ax, extend="max",
                                 label=f"lap time over the best {best:.2f} s (%)")
                if zoom and im is not None:
                    _zoom_to_near(ax, layers, best)
                _mark_optima(ax, o, c.extended)
                pl.style_axes(ax, "final drive ratio (-)", "motor reduction ratio (-)",
                              f"{track.name}, {mode} start" + (
                                  ": zoom, with the search below the paper's ranges" if zoom
                                  else ": the paper's ranges"), legend=False)
                _legend_in_view(ax, fontsize=7, loc="upper right")


def _zoom_to_near(ax: Any, layers: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
                  best: float) -> None:
    """Limit ``ax`` to the cells within :data:`MAP_CLIP_PCT` of ``best``, padded."""
    xs, ys = [], []
    for fds, mrs, g in layers:
        i, j = np.nonzero(np.isfinite(g) & (g <= best * (1 + MAP_CLIP_PCT / 100)))
        xs += list(fds[i])
        ys += list(mrs[j])
    if xs:
        (x0, x1), (y0, y1) = (min(xs), max(xs)), (min(ys), max(ys))
        # half a cell of the paper's grid around the region at least, so that a region of
        # one cell still shows its neighbours; ratios are > 0
        fds, mrs = layers[0][0], layers[0][1]
        cx = float(np.min(np.diff(fds))) if fds.size > 1 else 0.2
        cy = float(np.min(np.diff(mrs))) if mrs.size > 1 else 0.2
        px, py = max(0.5 * cx, 0.08 * (x1 - x0)), max(0.5 * cy, 0.08 * (y1 - y0))
        ax.set_xlim(max(x0 - px, 0.0), x1 + px)
        ax.set_ylim(max(y0 - py, 0.0), y1 + py)


def _mark_optima(ax: Any, o: Optimum, ext: Optimum | None) -> None:
    """Mark the grid point, the refined optimum, the extended one and the paper's."""
    if o.success:
        ax.plot(o.grid_final_drive, o.grid_motor_ratio, "s", mfc="none", mec="w", ms=14,
                mew=2, zorder=5, label=f"best grid point ({o.grid_lap_time:.2f} s)")
        ax.plot(o.final_drive, o.motor_ratio, "*", color="red", mec="k", ms=12, zorder=6,
                label=f"refined: FD {o.final_drive:.3f}, MR {o.motor_ratio:.3f} "
                      f"({o.lap_time:.2f} s)")
    if ext is not None and ext.success:
        ax.plot(ext.final_drive, ext.motor_ratio, "D", color="orange", mec="k", ms=8,
                zorder=6, label=f"below the paper's ranges: FD {ext.final_drive:.3f}, "
                                f"MR {ext.motor_ratio:.3f} ({ext.lap_time:.2f} s)")
    ax.plot(*PAPER_OPTIMUM, "o", mfc="none", mec="magenta", ms=11, mew=2, zorder=5,
            label=f"paper's optimum (FD {PAPER_OPTIMUM[0]:g}, MR {PAPER_OPTIMUM[1]:g})")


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
            # the axis ends just past the car's own top speed, not at a limit beyond it
            vmax = 1.1 * (lim["v_top"] if math.isfinite(lim["v_top"]) and lim["v_top"] > 0
                          else max([x for x in (lim["v_rev6"], lim["v_motor_cap"])
                                    if math.isfinite(x)] + [1.0]))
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
    from matplotlib.collections import LineCollection
    from matplotlib.colors import Normalize

    from hybridlap.plots import track_edges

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
