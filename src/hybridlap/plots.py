"""Figures shared by every solver's outputs (matplotlib, Agg backend, saved to files).

- :func:`track_map`: the track's edges and the lap's path coloured by speed (the racing
  line of an OCP lap, the centreline of a QSS lap).

Imported lazily: ``import hybridlap`` never loads matplotlib.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["track_edges", "track_map"]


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

    Parameters
    ----------
    track : Track
        The track.

    Returns
    -------
    tuple of ndarray
        ``(xl, yl, xr, yr)``, the left and right edges' coordinates (m).
    """
    psi = track.heading
    nx, ny = -np.sin(psi), np.cos(psi)
    return (track.x + track.w_left * nx, track.y + track.w_left * ny,
            track.x - track.w_right * nx, track.y - track.w_right * ny)


def _closed(a: np.ndarray, closed: bool) -> np.ndarray:
    return np.append(a, a[0]) if closed else a


def track_map(result: Any, track: Any, path: str | Path) -> Path:
    """Draw the track edges and the lap's path coloured by speed.

    Parameters
    ----------
    result : LapResult
        A lap (QSS or OCP) with channels ``x``, ``y`` (m) and ``v`` (m/s).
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
        lc = LineCollection(list(segs), cmap="viridis", linewidths=2.0)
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
