"""Figures of an OCP lap (matplotlib, Agg backend, saved to files).

- :func:`track_map`: the track's edges and the racing line coloured by speed;
- :func:`speed_trace`: the OCP speed against QSS on the centreline at the same ratios;
- :func:`torque_split`: engine force, motor force (negative: regeneration) and friction
  brake force at the wheels along the lap.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _title(result: Any) -> str:
    lap = f"{result.lap_time:.3f} s" if result.success else "failed"
    fd, mr = result.params.get("final_drive"), result.params.get("motor_ratio")
    gear = f", final drive {fd:.3g}, motor ratio {mr:.3g}" if fd is not None and mr is not None \
        else ""
    return f"{result.vehicle_name} on {result.track_name}: {lap}{gear}"


def track_edges(track: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Return the left and right edges ``(xl, yl, xr, yr)`` (m) of a track.

    The edges lie ``w_left`` to the left and ``w_right`` to the right of the centreline,
    along the normal of the centreline heading.
    """
    psi = track.heading
    nx, ny = -np.sin(psi), np.cos(psi)
    return (track.x + track.w_left * nx, track.y + track.w_left * ny,
            track.x - track.w_right * nx, track.y - track.w_right * ny)


def _closed(a: np.ndarray, closed: bool) -> np.ndarray:
    return np.append(a, a[0]) if closed else a


def track_map(result: Any, track: Any, path: str | Path) -> Path:
    """Draw the track edges and the racing line coloured by speed.

    Parameters
    ----------
    result : LapResult
        An OCP lap with channels ``x``, ``y`` (m) and ``v`` (m/s).
    track : Track
        The track (edges from its centreline and widths).
    path : str or Path
        Output image file.

    Returns
    -------
    Path
        ``path``.
    """
    from matplotlib.collections import LineCollection

    plt = _pyplot()
    path = Path(path)
    ch = result.channels
    closed = bool(track.closed)
    xl, yl, xr, yr = track_edges(track)
    x, y, v = (_closed(np.asarray(ch[k], float), closed) for k in ("x", "y", "v"))
    fig, ax = plt.subplots(figsize=(7, 6))
    try:
        for ex, ey in ((xl, yl), (xr, yr)):
            ax.plot(_closed(ex, closed), _closed(ey, closed), color="0.25", lw=0.8)
        ax.plot(_closed(track.x, closed), _closed(track.y, closed), color="0.6", lw=0.5,
                ls="--", label="centreline")
        pts = np.column_stack([x, y]).reshape(-1, 1, 2)
        segs = np.concatenate([pts[:-1], pts[1:]], axis=1)
        lc = LineCollection(segs, cmap="viridis", linewidths=2.0)
        lc.set_array(0.5 * (v[:-1] + v[1:]))
        ax.add_collection(lc)
        cb = fig.colorbar(lc, ax=ax, shrink=0.8)
        cb.set_label("speed v (m/s)")
        ax.plot(x[0], y[0], "o", color="k", ms=4, label="start")
        ax.set_aspect("equal", adjustable="datalim")
        ax.autoscale_view()
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(_title(result), fontsize="small")
        ax.legend(loc="best", fontsize="small")
        ax.grid(True, alpha=0.3)
        fig.tight_layout()
        fig.savefig(path, dpi=130)
    finally:
        plt.close(fig)
    return path


def speed_trace(result: Any, qss_result: Any, path: str | Path) -> Path:
    """Plot the OCP speed against the QSS speed along the lap.

    Parameters
    ----------
    result : LapResult
        The OCP lap.
    qss_result : LapResult or None
        QSS on the centreline at the same ratios; omitted when None or failed.
    path : str or Path
        Output image file.

    Returns
    -------
    Path
        ``path``.
    """
    plt = _pyplot()
    path = Path(path)
    fig, ax = plt.subplots(figsize=(9, 4))
    try:
        if qss_result is not None and qss_result.success:
            ax.plot(qss_result.channels["s"], qss_result.channels["v"], color="tab:orange",
                    lw=1.0, label=f"QSS, centreline ({qss_result.lap_time:.3f} s)")
        ax.plot(result.channels["s"], result.channels["v"], color="tab:blue", lw=1.2,
                label=f"OCP ({result.lap_time:.3f} s)")
        ax.set_xlabel("distance along the centreline s (m)")
        ax.set_ylabel("speed v (m/s)")
        ax.set_title(_title(result), fontsize="small")
        ax.legend(loc="best", fontsize="small")
        ax.grid(True, alpha=0.3)
        fig.tight_layout()
        fig.savefig(path, dpi=130)
    finally:
        plt.close(fig)
    return path


def torque_split(result: Any, path: str | Path) -> Path:
    """Plot the engine, motor and brake forces at the wheels along the lap.

    The motor force is negative when it regenerates; the friction brake force (>= 0) is
    drawn as ``-F_b`` so that every retarding force lies below zero.

    Parameters
    ----------
    result : LapResult
        A lap with channels ``engine_force``, ``motor_force`` and ``brake_force`` (N).
    path : str or Path
        Output image file.

    Returns
    -------
    Path
        ``path``.
    """
    plt = _pyplot()
    path = Path(path)
    ch = result.channels
    s = ch["s"]
    fig, ax = plt.subplots(figsize=(9, 4))
    try:
        ax.plot(s, ch["engine_force"], color="tab:red", lw=1.0, label="engine force")
        ax.plot(s, ch["motor_force"], color="tab:green", lw=1.0,
                label="motor force (< 0: regeneration)")
        ax.plot(s, -np.asarray(ch["brake_force"]), color="tab:gray", lw=1.0,
                label="friction brake force (drawn as $-F_b$)")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_xlabel("distance along the centreline s (m)")
        ax.set_ylabel("force at the wheels (N)")
        ax.set_title(_title(result), fontsize="small")
        ax.legend(loc="best", fontsize="small")
        ax.grid(True, alpha=0.3)
        fig.tight_layout()
        fig.savefig(path, dpi=130)
    finally:
        plt.close(fig)
    return path
