"""The viewer's HTML page: plotly figures in one self-contained file.

The page embeds plotly's JavaScript (``include_plotlyjs=True``), so it opens offline from
the file system with no server. Figures, each a ``<div>`` with a stable id:

- ``view-channels``: speed, time delta against the first run, gear, engine and motor
  speed (rpm), engine/motor/brake force, friction-ellipse usage and battery energy, all
  against distance on one shared, zoomable x axis;
- ``view-map``: the track map coloured by speed (each run its own trace), the centreline
  and edges where the track is known; ``view-map-delta``: the speed difference of each
  further run against the first, on the first run's line (runs on the same track);
- ``view-ggv``: the lap's (a_y, a_x) points over the car's GGV envelope where the car is
  known;
- ``view-grid-<i>``: the lap-time map of a batch or a study over final drive x motor
  reduction, with its best point marked;
- a plain HTML table of the runs.
"""

from __future__ import annotations

import html
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hybridlap.errors import InputError

from .runs import Grid, Run

RPM = 60.0 / (2.0 * math.pi)  #: rad/s -> rpm, for display
COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#8c564b",
          "#e377c2", "#7f7f7f", "#bcbd22")
#: the rows of the channel figure: (title, y axis label)
ROWS = (("speed", "v (m/s)"), ("time delta to the first run", "Δt (s)"), ("gear", "gear"),
        ("engine and motor speed", "rpm"), ("forces at the wheels", "F (N)"),
        ("friction-ellipse usage", "usage (-)"), ("battery energy used", "E (kJ)"))


def _color(i: int, run: Run | None = None) -> str:
    if run is not None and run.color:
        return run.color
    return COLORS[i % len(COLORS)]


def _fmt(x: float | None, spec: str, unit: str = "") -> str:
    if x is None or not math.isfinite(x):
        return "n/a"
    return format(x, spec) + (f" {unit}" if unit else "")


# ------------------------------------------------------------------- channels
def time_delta(base: Run, run: Run) -> np.ndarray | None:
    """Return ``t_run(s) - t_base(s)`` (s) on the base run's distances, or None.

    Parameters
    ----------
    base, run : Run
        Laps with channels ``s`` and ``t``, on the same track (same name, and last
        points within 1 % of the length plus 1.5 mesh steps: meshes may differ).
    """
    a, b = base.channels, run.channels
    if "t" not in a or "t" not in b or base.track != run.track:
        return None
    step = max(float(np.max(np.diff(a["s"]))), float(np.max(np.diff(b["s"]))))
    if abs(a["s"][-1] - b["s"][-1]) > 1.5 * step + 0.01 * max(a["s"][-1], 1e-9):
        return None  # another track, or another lap length
    return np.interp(a["s"], b["s"], b["t"]) - a["t"]


def channels_figure(runs: Sequence[Run]) -> Any:
    """Return the channel figure: rows of :data:`ROWS` against distance, one shared x zoom.

    A row no run has data for is left out.

    Parameters
    ----------
    runs : sequence of Run
        Laps with channels; the first is the time-delta reference.
    """
    from plotly.subplots import make_subplots

    rows: dict[int, list[dict[str, Any]]] = {k: [] for k in range(len(ROWS))}
    base = runs[0]
    for i, run in enumerate(runs):
        ch = run.channels

        def add(y: Any, row: int, hover: str, dash: str = "solid", shape: str = "linear",
                custom: Any = None, i: int = i, run: Run = run) -> None:
            rows[row].append(dict(
                x=run.channels["s"], y=y, mode="lines", name=run.label, legendgroup=f"run{i}",
                line={"color": _color(i, run), "dash": dash, "width": 1.4, "shape": shape},
                customdata=custom,
                hovertemplate=f"<b>{html.escape(run.label)}</b><br>s %{{x:.1f}} m<br>"
                              f"{hover}<extra></extra>"))

        v = ch["v"]
        add(v, 0, "v %{y:.2f} m/s (%{customdata:.1f} km/h)", custom=v * 3.6)
        dt = time_delta(base, run)
        if dt is not None:
            add(dt, 1, f"Δt %{{y:+.3f}} s against {html.escape(base.label)}")
        if "gear" in ch:
            add(ch["gear"], 2, "gear %{y:.0f}", shape="hv")
        if "engine_speed" in ch:
            add(ch["engine_speed"] * RPM, 3, "engine %{y:.0f} rpm")
        if "motor_speed" in ch:
            add(ch["motor_speed"] * RPM, 3, "motor %{y:.0f} rpm", dash="dash")
        for name, dash in (("engine_force", "solid"), ("motor_force", "dash"),
                           ("brake_force", "dot")):
            if name in ch:
                what = name.split("_")[0]
                add(ch[name], 4, f"{what} force %{{y:.0f}} N", dash=dash)
        if "ellipse" in ch:
            add(ch["ellipse"], 5, "ellipse usage %{y:.3f}")
        if "battery_energy" in ch:
            add(ch["battery_energy"] / 1e3, 6, "battery energy used %{y:.2f} kJ")
    used = [k for k in range(len(ROWS)) if rows[k]]
    fig = make_subplots(rows=len(used), cols=1, shared_xaxes=True, vertical_spacing=0.025,
                        subplot_titles=[ROWS[k][0] for k in used])
    legend: set[str] = set()
    for r, k in enumerate(used, 1):
        for tr in rows[k]:
            fig.add_scatter(**tr, row=r, col=1, showlegend=tr["legendgroup"] not in legend)
            legend.add(tr["legendgroup"])
        fig.update_yaxes(title_text=ROWS[k][1], row=r, col=1)
    fig.update_xaxes(title_text="distance s (m)", row=len(used), col=1)
    fig.update_layout(height=180 + 200 * len(used), hovermode="x unified",
                      margin={"t": 110, "r": 20},
                      legend={"orientation": "h", "y": 1.0, "yanchor": "bottom", "x": 0,
                              "xanchor": "left", "title": {"text": "click to hide: "}},
                      title_text="Channels against distance (engine solid, motor dashed, "
                                 "brake dotted; drag to zoom all rows)")
    return fig


# ------------------------------------------------------------------- track map
_TRACKS: dict[str, Any] = {}


def track_geometry(run: Run) -> dict[str, np.ndarray] | None:
    """Return the centreline and edges (m) of a run's track, or None if it cannot load.

    Returns
    -------
    dict or None
        ``x, y`` (centreline), ``xl, yl`` (left edge) and ``xr, yr`` (right edge), m.
    """
    src = run.track_source
    if not src:
        return None
    if src not in _TRACKS:
        import hybridlap

        try:
            _TRACKS[src] = hybridlap.load_track(src)
        except (InputError, OSError, ValueError):
            _TRACKS[src] = None
    tr = _TRACKS[src]
    if tr is None:
        return None
    h = tr.heading
    nx, ny = -np.sin(h), np.cos(h)
    close = (lambda a: np.append(a, a[0])) if tr.closed else (lambda a: a)
    return {"x": close(tr.x), "y": close(tr.y),
            "xl": close(tr.x + tr.w_left * nx), "yl": close(tr.y + tr.w_left * ny),
            "xr": close(tr.x - tr.w_right * nx), "yr": close(tr.y - tr.w_right * ny)}


def _outline(fig: Any, run: Run, col: int = 1) -> None:
    g = track_geometry(run)
    if g is None:
        return
    kw = {"mode": "lines", "hoverinfo": "skip", "showlegend": False, "row": 1, "col": col}
    fig.add_scatter(x=g["xl"], y=g["yl"], line={"color": "#999", "width": 1}, **kw)
    fig.add_scatter(x=g["xr"], y=g["yr"], line={"color": "#999", "width": 1}, **kw)
    fig.add_scatter(x=g["x"], y=g["y"], line={"color": "#bbb", "width": 1, "dash": "dot"},
                    **kw)


def map_figure(runs: Sequence[Run]) -> Any:
    """Return the track map: each run's line coloured by speed (m/s).

    The first run is shown, the others are a legend click away (on a shared colour
    scale); every OCP racing line is also drawn as a thin line. OCP laps draw their
    racing line (``x, y`` of the line, ``n`` in the hover); QSS laps drive the centreline.

    Parameters
    ----------
    runs : sequence of Run
        Laps with channels; the first is the reference.
    """
    from plotly.subplots import make_subplots

    fig = make_subplots(rows=1, cols=1)
    _outline(fig, runs[0])
    vmax = max(float(np.max(r.channels["v"])) for r in runs)
    vmin = min(float(np.min(r.channels["v"])) for r in runs)
    for i, run in enumerate(runs):
        ch = run.channels
        if "x" not in ch or "y" not in ch or not run.has_line:
            continue
        fig.add_scatter(x=ch["x"], y=ch["y"], mode="lines", name=f"{run.label}: racing line",
                        line={"color": _color(i, run), "width": 1.2}, hoverinfo="skip")
    shown = False
    for run in runs:
        ch = run.channels
        if "x" not in ch or "y" not in ch:
            continue
        n = ch.get("n", np.zeros_like(ch["s"]))
        fig.add_scatter(
            x=ch["x"], y=ch["y"], mode="markers", name=f"{run.label}: speed",
            visible=True if not shown else "legendonly",
            marker={"color": ch["v"], "colorscale": "Turbo", "cmin": vmin, "cmax": vmax,
                    "size": 6, "showscale": not shown,
                    "colorbar": {"title": {"text": "v (m/s)"}}},
            customdata=np.column_stack([ch["s"], n, ch["v"] * 3.6]),
            hovertemplate=f"<b>{html.escape(run.label)}</b><br>s %{{customdata[0]:.1f}} m"
                          "<br>v %{marker.color:.2f} m/s (%{customdata[2]:.1f} km/h)"
                          "<br>n %{customdata[1]:+.2f} m (left +)<br>x %{x:.1f} m, "
                          "y %{y:.1f} m<extra></extra>")
        shown = True
    fig.update_yaxes(scaleanchor="x", scaleratio=1, title_text="y (m)")
    fig.update_xaxes(title_text="x (m)")
    line = ", with the racing line" if any(r.has_line for r in runs) else ""
    more = "; click a legend entry to show another run" if len(runs) > 1 else ""
    fig.update_layout(height=620, title_text=f"Track map coloured by speed{line}{more}",
                      legend={"orientation": "h", "y": -0.12})
    return fig


def delta_map_figure(runs: Sequence[Run]) -> Any | None:
    """Return the map of each further run's speed minus the first's (m/s), or None.

    The difference is taken at equal distance ``s`` and drawn on the first run's line;
    runs on another track are left out.

    Parameters
    ----------
    runs : sequence of Run
        Laps with channels; the first is the reference.
    """
    from plotly.subplots import make_subplots

    base = runs[0]
    others = [r for r in runs[1:] if time_delta(base, r) is not None]
    if not others or "x" not in base.channels:
        return None
    fig = make_subplots(rows=1, cols=1)
    _outline(fig, base)
    b = base.channels
    diffs = [np.interp(b["s"], r.channels["s"], r.channels["v"]) - b["v"] for r in others]
    lim = max(float(np.max(np.abs(d))) for d in diffs) or 1.0
    for k, (run, d) in enumerate(zip(others, diffs, strict=True)):
        fig.add_scatter(
            x=b["x"], y=b["y"], mode="markers", name=f"{run.label} - {base.label}",
            visible=True if k == 0 else "legendonly",
            marker={"color": d, "colorscale": "RdBu", "cmin": -lim, "cmax": lim, "size": 5,
                    "showscale": k == 0, "colorbar": {"title": {"text": "Δv (m/s)"}}},
            customdata=np.column_stack([b["s"], d * 3.6]),
            hovertemplate=f"<b>{html.escape(run.label)}</b> - {html.escape(base.label)}"
                          "<br>s %{customdata[0]:.1f} m<br>Δv %{marker.color:+.2f} m/s "
                          "(%{customdata[1]:+.1f} km/h)<extra></extra>")
    fig.update_yaxes(scaleanchor="x", scaleratio=1, title_text="y (m)")
    fig.update_xaxes(title_text="x (m)")
    fig.update_layout(height=620, legend={"orientation": "h", "y": -0.12},
                      title_text=f"Speed difference against {html.escape(base.label)} at "
                                 "equal distance (blue: faster)")
    return fig


# ------------------------------------------------------------------- GGV
def ggv_figure(runs: Sequence[Run]) -> Any:
    """Return the g-g plot: each lap's (a_y, a_x) points, over the GGV envelope.

    The envelope (:func:`hybridlap.qss.ggv`) is drawn at four speeds for the first run
    whose car is known.

    Parameters
    ----------
    runs : sequence of Run
        Laps with channels; the first is the reference.
    """
    import plotly.graph_objects as go

    fig = go.Figure()
    env_run = next((r for r in runs if r.vehicle_params), None)
    if env_run is not None:
        import hybridlap
        from hybridlap import qss

        try:
            veh = hybridlap.vehicle_from_dict(env_run.vehicle_params, source=env_run.source)
            vtop = max(float(np.max(env_run.channels["v"])), 1.0)
            env = qss.ggv(veh, speeds=np.linspace(0.25, 1.0, 4) * vtop, n_ay=61)
        except (InputError, ValueError, KeyError, TypeError):
            env = None
        if env is not None:
            for k, v in enumerate(env["v"]):
                ay = env["ay"][k]
                fig.add_scatter(
                    x=np.concatenate([ay, ay[::-1], ay[:1]]),
                    y=np.concatenate([env["ax_drive"][k], env["ax_brake"][k][::-1],
                                      env["ax_drive"][k][:1]]),
                    mode="lines", line={"color": "#999", "width": 1, "dash": "dot"},
                    name=f"envelope at {v:.1f} m/s ({html.escape(env_run.label)})",
                    legendgroup="env", showlegend=k == 0,
                    hovertemplate=f"envelope at {v:.1f} m/s<br>a_y %{{x:.2f}} m/s²<br>"
                                  "a_x %{y:.2f} m/s²<extra></extra>")
    for i, run in enumerate(runs):
        ch = run.channels
        if "ax" not in ch or "ay" not in ch:
            continue
        fig.add_scatter(
            x=ch["ay"], y=ch["ax"], mode="markers", name=run.label,
            marker={"color": _color(i, run), "size": 4, "opacity": 0.6},
            customdata=np.column_stack([ch["s"], ch["v"]]),
            hovertemplate=f"<b>{html.escape(run.label)}</b><br>a_y %{{x:.2f}} m/s²<br>"
                          "a_x %{y:.2f} m/s²<br>v %{customdata[1]:.2f} m/s<br>"
                          "s %{customdata[0]:.1f} m<extra></extra>")
    fig.update_xaxes(title_text="lateral acceleration a_y (m/s²)")
    fig.update_yaxes(title_text="longitudinal acceleration a_x (m/s²)", scaleanchor="x",
                     scaleratio=1)
    fig.update_layout(height=560, title_text="GGV: the lap's accelerations",
                      legend={"orientation": "h", "y": -0.15})
    return fig


# ------------------------------------------------------------------- lap-time map
def grid_figure(grid: Grid) -> Any:
    """Return a lap-time heatmap over final drive x motor reduction.

    Two colour scales, switched by buttons: linear from the best lap to 50 % above it
    (slower points saturate), and log over the whole grid. The hover gives every lap
    time (s) and, for a batch, the task key; the best point is marked.

    Parameters
    ----------
    grid : Grid
        The lap times over final drive x motor reduction.
    """
    import plotly.graph_objects as go

    t = grid.lap_time
    best = grid.best()
    finite = t[np.isfinite(t)]
    keys = (grid.keys if grid.keys is not None
            else np.full(t.shape, "", dtype=object)).astype(str)
    text = np.vectorize(lambda k: f"<br>task {k[:16]} (view DIR#{k[:10]})" if k else "",
                        otypes=[str])(keys)
    hover = ("final drive %{y:.4g}<br>motor reduction %{x:.4g}<br>lap %{customdata:.3f} s"
             "%{text}<extra></extra>")
    heat = dict(x=grid.motor_ratio, y=grid.final_drive, customdata=t, text=text,
                hovertemplate=hover, hoverongaps=False, colorscale="Viridis")
    fig = go.Figure()
    menus = []
    if best and finite.size:
        lo, hi = best[2], float(finite.max())
        zmax = min(hi, 1.5 * lo)
        fig.add_heatmap(z=t, zmin=lo, zmax=zmax, colorbar={"title": {"text": "lap (s)"}},
                        **heat)
        ticks = np.unique(np.round(np.geomspace(lo, hi, 6), 3)) if hi > lo else np.array([lo])
        log_bar = {"title": {"text": "lap (s)"}, "tickvals": np.log10(ticks).tolist(),
                   "ticktext": [f"{v:.4g}" for v in ticks]}
        menus = [{"type": "buttons", "direction": "right", "x": 0, "y": 1.1,
                  "xanchor": "left", "buttons": [
                      {"label": "linear, best to +50 %", "method": "restyle",
                       "args": [{"z": [t.tolist()], "zmin": lo, "zmax": zmax,
                                 "colorbar": {"title": {"text": "lap (s)"}}}, [0]]},
                      {"label": "log, whole grid", "method": "restyle",
                       "args": [{"z": [np.log10(t).tolist()], "zmin": math.log10(lo),
                                 "zmax": math.log10(hi), "colorbar": log_bar}, [0]]}]}]
        fig.add_scatter(x=[best[1]], y=[best[0]], mode="markers+text", name="best",
                        marker={"symbol": "star", "size": 16, "color": "white",
                                "line": {"color": "black", "width": 1.5}},
                        text=[f"{best[2]:.3f} s"], textposition="top center",
                        textfont={"color": "white", "size": 13},
                        hovertemplate=f"best: final drive {best[0]:.4g}, motor reduction "
                                      f"{best[1]:.4g}<br>lap {best[2]:.3f} s<extra></extra>")
    else:
        fig.add_heatmap(z=t, **heat)
    n_bad = int(np.sum(~np.isfinite(t)))
    fig.update_xaxes(title_text="motor reduction (-)")
    fig.update_yaxes(title_text="final drive (-)")
    fig.update_layout(height=600, showlegend=False, updatemenus=menus, margin={"t": 110},
                      title_text=f"Lap-time map, {html.escape(grid.label)}"
                                 + (f" ({n_bad} point(s) failed, blank)" if n_bad else ""))
    return fig


# ------------------------------------------------------------------- table
def runs_table(runs: Sequence[Run]) -> str:
    """Return the HTML table of the runs (car, gearing, lap time, solver, status).

    Parameters
    ----------
    runs : sequence of Run
        All runs, failed ones included.
    """
    head = ("run", "solver", "car", "track", "final drive (-)", "motor reduction (-)",
            "lap time (s)", "status", "note", "source")
    rows = []
    for i, r in enumerate(runs):
        cells = (r.label, r.solver, r.vehicle, r.track, _fmt(r.final_drive, ".4g"),
                 _fmt(r.motor_ratio, ".4g"), _fmt(r.lap_time if r.success else None, ".3f"),
                 r.status + (f": {r.message}" if r.message and not r.success else ""),
                 r.note, r.source)
        tds = "".join(f"<td>{html.escape(str(c))}</td>" for c in cells)
        rows.append(f'<tr><td><span class="swatch" style="background:{_color(i, r)}">'
                    f"</span></td>{tds}</tr>")
    ths = "".join(f"<th>{h}</th>" for h in head)
    return (f'<table id="view-runs"><thead><tr><th></th>{ths}</tr></thead><tbody>'
            + "".join(rows) + "</tbody></table>")


_CSS = """
body { font-family: system-ui, sans-serif; margin: 1em 2em; color: #222; }
h1 { font-size: 1.4em; } h2 { font-size: 1.1em; margin-top: 1.5em; }
table { border-collapse: collapse; font-size: 0.85em; }
th, td { border: 1px solid #ccc; padding: 3px 8px; text-align: left; vertical-align: top; }
td:nth-child(10) { min-width: 18em; } td:nth-child(11) { word-break: break-all; }
th { background: #f2f2f2; }
.swatch { display: inline-block; width: 14px; height: 14px; border-radius: 2px; }
.note { color: #666; font-size: 0.85em; }
"""


def page(runs: Sequence[Run], out_html: str | Path, grids: Sequence[Grid] = (),
         title: str = "hybridlap view") -> Path:
    """Write the viewer page: one self-contained HTML file (plotly embedded).

    Parameters
    ----------
    runs : sequence of Run
        The laps, the first being the reference of the time and speed deltas.
    out_html : str or Path
        The file to write (its folder is created).
    grids : sequence of Grid
        Lap-time maps (batch or study folders).
    title : str
        The page's title.

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    InputError
        If there is nothing to show or the file cannot be written.
    """
    import plotly.io as pio

    for i, r in enumerate(runs):  # one colour per run, in the table and every figure
        r.color = r.color or _color(i)
    laps = [r for r in runs if r.has_lap]
    if not runs and not grids:
        raise InputError("nothing to show: no run and no lap-time grid")
    figs: list[tuple[str, str, Any]] = []
    if laps:
        figs.append(("view-channels", "Channels", channels_figure(laps)))
        if any("x" in r.channels for r in laps):
            figs.append(("view-map", "Track map", map_figure(laps)))
        delta = delta_map_figure(laps)
        if delta is not None:
            figs.append(("view-map-delta", "Speed difference", delta))
        if any("ax" in r.channels for r in laps):
            figs.append(("view-ggv", "GGV", ggv_figure(laps)))
    for k, g in enumerate(grids):
        figs.append((f"view-grid-{k}", f"Lap-time map: {g.label}", grid_figure(g)))
    parts = []
    config = {"displaylogo": False, "scrollZoom": True}
    for k, (div_id, heading, fig) in enumerate(figs):
        parts.append(f"<h2>{html.escape(heading)}</h2>")
        parts.append(pio.to_html(fig, include_plotlyjs=(k == 0), full_html=False,
                                 div_id=div_id, config=config, default_height=None))
    if not laps and runs:
        parts.insert(0, '<p class="note">No run has a successful lap to plot; see the '
                        "table.</p>")
    failed = [r for r in runs if not r.has_lap]
    note = (f'<p class="note">{len(failed)} run(s) without a lap to plot (failed): '
            "listed in the table only.</p>") if failed and laps else ""
    body = (f"<h1>{html.escape(title)}</h1>" + (runs_table(runs) if runs else "") + note
            + "".join(parts))
    doc = (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
           f"<title>{html.escape(title)}</title><style>{_CSS}</style></head>"
           f"<body>{body}</body></html>\n")
    out = Path(out_html)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(doc, encoding="utf-8")
    except OSError as exc:
        raise InputError(f"cannot write the page: {exc.strerror or exc}", str(out),
                         "--out") from None
    return out
