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

from hybridlap.plots import _pyplot, _title, track_edges, track_map  # noqa: F401 - their old home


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
