"""One result type for both solvers."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: channel name -> (unit, meaning); every solver fills the ones it can
CHANNELS: dict[str, tuple[str, str]] = {
    "s": ("m", "distance along the centreline"),
    "t": ("s", "elapsed time"),
    "v": ("m/s", "speed"),
    "ax": ("m/s^2", "longitudinal acceleration"),
    "ay": ("m/s^2", "lateral acceleration"),
    "kappa": ("1/m", "path curvature driven"),
    "gear": ("-", "engine gear in use (0: none)"),
    "engine_speed": ("rad/s", "engine crank speed"),
    "motor_speed": ("rad/s", "motor speed"),
    "engine_force": ("N", "engine force at the wheels"),
    "motor_force": ("N", "motor force at the wheels (<0: regeneration)"),
    "brake_force": ("N", "friction brake force at the wheels (>= 0)"),
    "engine_share": ("-", "engine share of the drive force"),
    "motor_share": ("-", "motor share of the drive force"),
    "ellipse": ("-", "friction-ellipse usage (<= 1)"),
    "n": ("m", "lateral offset from the centreline, positive left"),
    "xi": ("rad", "heading relative to the centreline"),
    "x": ("m", "path position x"),
    "y": ("m", "path position y"),
    "psi": ("rad", "path heading (yaw angle)"),
    "battery_power": ("W", "electrical power drawn from the battery (<0: charging)"),
    "fuel_power": ("W", "fuel power"),
    "battery_energy": ("J", "net battery energy used since the start"),
    "fuel_mass": ("kg", "fuel used since the start"),
}


@dataclass
class LapResult:
    """The result of a lap simulation, by QSS or OCP.

    Attributes
    ----------
    solver : str
        ``"qss"`` or ``"ocp"``.
    success : bool
        Whether the solver found a valid lap. If False, ``lap_time`` is NaN and must not
        be used; ``status`` and ``message`` say why.
    status : str
        Short machine-readable status (e.g. ``"ok"``, Ipopt's return status).
    message : str
        Human-readable explanation.
    lap_time : float
        Lap time (s); NaN unless ``success``.
    channels : dict of ndarray
        Channels along ``s`` (see :data:`CHANNELS` for units).
    params : dict
        The gearing and any optimized parameters (``final_drive``, ``motor_ratio``, ...).
    stats : dict
        Solver statistics (iterations, times, ...).
    """

    solver: str
    success: bool
    status: str
    message: str
    lap_time: float
    channels: dict[str, np.ndarray] = field(default_factory=dict)
    params: dict[str, float] = field(default_factory=dict)
    stats: dict[str, Any] = field(default_factory=dict)
    track_name: str = ""
    vehicle_name: str = ""

    def __post_init__(self) -> None:
        if not self.success:
            self.lap_time = math.nan
        elif not math.isfinite(self.lap_time) or self.lap_time <= 0:
            self.success, self.status = False, "invalid_lap_time"
            self.message = f"solver produced lap time {self.lap_time!r}; " + self.message
            self.lap_time = math.nan

    def __getitem__(self, name: str) -> np.ndarray:
        return self.channels[name]

    @property
    def s(self) -> np.ndarray:
        """Distance along the centreline (m)."""
        return self.channels["s"]

    @property
    def v(self) -> np.ndarray:
        """Speed (m/s)."""
        return self.channels["v"]

    @property
    def top_speed(self) -> float:
        """Highest speed on the lap (m/s)."""
        return float(np.max(self.channels["v"])) if "v" in self.channels else math.nan

    @property
    def min_speed(self) -> float:
        """Lowest speed on the lap (m/s)."""
        return float(np.min(self.channels["v"])) if "v" in self.channels else math.nan

    def to_frame(self) -> Any:
        """Return the channels as a pandas DataFrame, one row per point, SI units."""
        import pandas as pd

        n = len(self.channels.get("s", []))
        cols = {k: np.asarray(v) for k, v in self.channels.items() if np.ndim(v) == 1
                and len(v) == n}
        df = pd.DataFrame(cols)
        df.attrs.update(solver=self.solver, lap_time=self.lap_time, success=self.success,
                        units={k: CHANNELS.get(k, ("", ""))[0] for k in cols})
        return df

    def summary(self) -> dict[str, Any]:
        """Return a JSON-ready summary (the CLI's ``--json``)."""
        out: dict[str, Any] = {
            "solver": self.solver,
            "success": self.success,
            "status": self.status,
            "message": self.message,
            "lap_time_s": self.lap_time if self.success else None,
            "n_points": int(len(self.channels.get("s", []))),
            "top_speed_mps": self.top_speed if self.success else None,
            "min_speed_mps": self.min_speed if self.success else None,
            "track": self.track_name,
            "vehicle": self.vehicle_name,
        }
        out.update({k: float(v) for k, v in self.params.items()})
        out.update({k: v for k, v in self.stats.items() if isinstance(v, int | float | str
                                                                       | bool)})
        return out


#: the servo reference file's columns: (file column with unit, channel)
REFERENCE_COLUMNS = (("s_m", "s"), ("t_s", "t"), ("x_m", "x"), ("y_m", "y"), ("v_mps", "v"),
                     ("n_m", "n"), ("psi_rad", "psi"))


def reference_frame(result: Any) -> Any:
    """Return the servo's reference trajectory of a lap as a DataFrame.

    Parameters
    ----------
    result : LapResult
        A successful OCP lap (channels ``s, t, x, y, v, n, psi``).

    Returns
    -------
    pandas.DataFrame
        Columns ``s_m`` (m, centreline distance), ``t_s`` (s), ``x_m``, ``y_m`` (m, the
        racing line), ``v_mps`` (m/s), ``n_m`` (m, lateral offset, left positive) and
        ``psi_rad`` (rad, path heading).
    """
    import pandas as pd

    return pd.DataFrame({col: result.channels[ch] for col, ch in REFERENCE_COLUMNS})


#: a lap "spends most of its distance at a speed cap" above this share of its distance
CAPPED_SHARE = 0.5
#: a point is at the cap within this fraction of the cap speed
CAPPED_TOL = 1e-3


def capped_share(s: np.ndarray, v: np.ndarray, v_cap: float, length: float) -> float:
    """Return the share of the lap's distance (-) driven at the speed cap ``v_cap``.

    Parameters
    ----------
    s : ndarray
        Distance of each point along the lap (m), increasing.
    v : ndarray
        Speed at each point (m/s).
    v_cap : float
        The gearing's top speed (m/s): the motor's speed limit, the rev limit or drag.
    length : float
        The lap's length (m); the last point's step runs to it.

    Returns
    -------
    float
        In [0, 1]; 0 where ``v_cap`` is not finite.
    """
    s, v = np.asarray(s, dtype=float), np.asarray(v, dtype=float)
    if not (math.isfinite(v_cap) and v_cap > 0 and s.size and length > 0):
        return 0.0
    step = np.diff(np.append(s, max(length, float(s[-1]))))
    at = v >= (1.0 - CAPPED_TOL) * v_cap
    return float(np.clip(np.sum(step[at]) / length, 0.0, 1.0))


def capped_note(share: float, v_cap: float, why: str) -> str:
    """Return the message a mostly capped lap carries, or ``""`` (see :func:`capped_share`).

    Parameters
    ----------
    share : float
        Share of the distance at the cap (-).
    v_cap : float
        The cap (m/s).
    why : str
        What sets it (``"the motor's speed limit"``, ``"the engine's rev limit"``).

    Returns
    -------
    str
        ``""`` unless ``share`` is over :data:`CAPPED_SHARE`.
    """
    if not share > CAPPED_SHARE:
        return ""
    return (f"held at its top speed {v_cap:.2f} m/s ({why}) for {100 * share:.0f} % of "
            "the distance: this gearing is too short for the circuit (a longer final "
            "drive or motor reduction, e.g. from 'hybridlap gear-opt', is faster)")
