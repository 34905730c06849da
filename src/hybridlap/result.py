"""One result type for both solvers."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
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
    "battery_current": ("A", "battery current (<0: charging)"),
    "fuel_power": ("W", "fuel power"),
    "battery_energy": ("J", "net battery energy used since the start"),
    "fuel_mass": ("kg", "fuel used since the start"),
}


@dataclass(frozen=True)
class LapResult:
    """The result of a lap simulation, by QSS or OCP (immutable).

    A result is never changed after it is made: a solver that revises one (a failed
    check, a kept stage) makes a new one with :func:`dataclasses.replace`. The
    ``channels`` and ``stats`` dicts are the result's own (filled while it is made, e.g.
    by :func:`hybridlap.energy.add_energy`), not to be edited by callers.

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
        Solver statistics; the keys:

        ========================= ====== =========================================== ======
        key                       unit   meaning                                     set by
        ========================= ====== =========================================== ======
        ``solve_time_s``          s      wall time of the solve                      both
        ``closed``                (-)    lap solved as a closed (periodic) lap       both
        ``vtop_mps``              m/s    top speed at the gearing                    qss
        ``top_speed_share``       (-)    share of the distance at that top speed     both
        ``v0_capped``             (-)    the given v0 was above the top speed        qss
        ``top_speed_cause``       (-)    what sets the top speed (motor, rev limit)  qss
        ``start``                 (-)    start rule (flying, standing, paper, given) qss
        ``strategy``, ``knob``    (-)    energy rule and its setting                 qss
        ``budget_j``              J      battery budget of a rule                    qss
        ``bisection_laps``        (-)    laps run to meet a budget                   qss
        ``budget_binds``          (-)    whether the budget changed the lap          qss
        ``min_net_j``             J      least net battery energy of a rule          qss
        ``iterations``            (-)    Ipopt iterations of the returned run        ocp
        ``iterations_total``      (-)    Ipopt iterations over every attempt         ocp
        ``ipopt_time_s``          s      Ipopt's wall time (with ``record_time``)    ocp
        ``build_time_s``          s      time to build the problem used              ocp
        ``n_points``              (-)    mesh nodes                                  ocp
        ``transcription``         (-)    the transcription (e.g. ``Trapezoidal()``)  ocp
        ``linear_solver``         (-)    Ipopt's linear solver (mumps, spral)        ocp
        ``simple_bounds``         (-)    bounds as Ipopt variable bounds (as used)   ocp
        ``warm_start``            (-)    starts from a lap's multipliers (as used)   ocp
        ``spline_taylor``         (-)    derivatives with the spline's Taylor data   ocp
        ``total_force``           (-)    one longitudinal force, split after         ocp
        ``cap_rows``              (-)    the speed caps' approach rows (as used)     ocp
        ``fast_resolve``          (-)    re-solved on the second Ipopt instance      ocp
        ``fast_resolve_retry``    (-)    its failed status, before the first one     ocp
        ``solution_id``           (-)    token of the Ipopt run (for a warm start)   ocp
        ``objective``             s      lap time plus the regularisation            ocp
        ``ratio_gradient``        s      d(objective)/d(ratio): final drive, motor  ocp
        ``attempts``              (-)    list of {strategy, status, iterations}      ocp
        ``recovered``             (-)    a recovery step gave the lap                ocp
        ``stages``                (-)    the strategy: ``joint`` or ``two_stage``    ocp
        ``free``, ``width``       (-)    freed ratios (comma list), width used       ocp
        ``ipopt_tol``             (-)    Ipopt's tolerance solved to (as used)       ocp
        ``qss_lap_time_s``        s      QSS centreline lap at the OCP's ratios      ocp
        ``spurious_lap_time_s``   s      a rejected lap slower than QSS              ocp
        ``joint_status``          (-)    status of a joint solve not kept            ocp
        ``lps_rho``, ``lps_*``    (-), J load-point-shifting penalty and its leak    ocp
        ``lps_free_start``        (-)    started without overlap (budgets met)       ocp
        ``*_budget_j/kg``         J, kg  the energy budgets asked for                ocp
        ``ocp_battery_net_j``     J      the optimiser's own battery total           ocp
        ``ocp_fuel_mass_kg``      kg     the optimiser's own fuel total              ocp
        ``screened``              (-)    a budget refused before any solve           ocp
        ``battery_*``, ``fuel_*`` J, kg  energy totals (:data:`energy.TOTALS`)       both
        ``motor_energy_j``        J      net motor electrical energy                 both
        ``aux_energy_j``          J      auxiliary electrical energy                 both
        ``regen_clipped``         (-)    regeneration moved to the friction brakes   both
        ``battery_within_limits`` (-)    discharge within the battery's limit        both
        ========================= ====== =========================================== ======
    track_name, vehicle_name : str
        Names of the track and the car.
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
        # frozen: the invariant "failure means a NaN lap" is set here, once
        if not self.success:
            object.__setattr__(self, "lap_time", math.nan)
        elif not math.isfinite(self.lap_time) or self.lap_time <= 0:
            object.__setattr__(self, "success", False)
            object.__setattr__(self, "status", "invalid_lap_time")
            object.__setattr__(self, "message", f"solver produced lap time "
                               f"{self.lap_time!r}; " + self.message)
            object.__setattr__(self, "lap_time", math.nan)

    def replace(self, stats: dict[str, Any] | None = None, **changes: Any) -> LapResult:
        """Return a copy with ``changes`` and ``stats`` merged into a new stats dict.

        Parameters
        ----------
        stats : dict, optional
            Entries to add to (or replace in) a copy of :attr:`stats`.
        **changes
            Fields to change (as :func:`dataclasses.replace`).
        """
        new_stats = dict(self.stats)
        new_stats.update(stats or {})
        return replace(self, stats=new_stats, **changes)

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


# ---------------------------------------------------------------------------------
# files: one column convention for every CSV and JSON hybridlap writes
# ---------------------------------------------------------------------------------
#: SI unit (as in :data:`CHANNELS`) -> (file unit, column suffix, scale); a file holds
#: ``SI value * scale``. Rotational speeds go to files in rpm; everything else stays SI.
#: A dimensionless quantity (unit ``-``: gear, shares, ellipse usage) has no suffix.
FILE_UNITS: dict[str, tuple[str, str, float]] = {
    "m": ("m", "m", 1.0),
    "s": ("s", "s", 1.0),
    "m/s": ("m/s", "mps", 1.0),
    "m/s^2": ("m/s^2", "mps2", 1.0),
    "1/m": ("1/m", "1pm", 1.0),
    "rad": ("rad", "rad", 1.0),
    "rad/s": ("rpm", "rpm", 60.0 / (2.0 * math.pi)),
    "N": ("N", "n", 1.0),
    "Nm": ("Nm", "nm", 1.0),
    "W": ("W", "w", 1.0),
    "J": ("J", "j", 1.0),
    "A": ("A", "a", 1.0),
    "kg": ("kg", "kg", 1.0),
    "-": ("-", "", 1.0),
}


def file_column(name: str, unit: str | None = None) -> tuple[str, str, float]:
    """Return the file column, file unit and scale of a quantity.

    Parameters
    ----------
    name : str
        The quantity's name in the code (a channel of :data:`CHANNELS`, a journal
        column, ...).
    unit : str, optional
        Its SI unit; default: the unit of channel ``name`` in :data:`CHANNELS`.

    Returns
    -------
    tuple
        ``(column, file_unit, scale)``: e.g. ``("v_mps", "m/s", 1.0)``,
        ``("engine_speed_rpm", "rpm", 9.549...)``; the file holds ``SI value * scale``.
        A name without a known unit keeps its name (unit ``""``, scale 1).
    """
    if unit is None:
        unit = CHANNELS.get(name, ("", ""))[0]
    if unit not in FILE_UNITS:
        return name, unit, 1.0
    file_unit, suffix, scale = FILE_UNITS[unit]
    return (f"{name}_{suffix}" if suffix else name), file_unit, scale


#: channel -> (file column, file unit, scale), the columns of ``channels.csv``
FILE_COLUMNS: dict[str, tuple[str, str, float]] = {ch: file_column(ch) for ch in CHANNELS}


def channels_frame(result: Any) -> Any:
    """Return a lap's channels as written to ``channels.csv`` (file columns and units).

    Parameters
    ----------
    result : LapResult
        Any lap.

    Returns
    -------
    pandas.DataFrame
        One column per 1-D channel, named and scaled by :func:`file_column`
        (``s_m``, ``v_mps``, ``engine_speed_rpm``, ``battery_energy_j``, ...); its
        ``attrs["units"]`` maps each column to its file unit.
    """
    import pandas as pd

    frame = result.to_frame()
    cols: dict[str, Any] = {}
    units: dict[str, str] = {}
    for ch in frame.columns:
        col, unit, scale = file_column(ch)
        cols[col] = frame[ch].to_numpy() * scale if scale != 1.0 else frame[ch].to_numpy()
        units[col] = unit
    out = pd.DataFrame(cols)
    out.attrs["units"] = units
    return out


def read_channels(frame: Any) -> dict[str, np.ndarray]:
    """Return the channels (SI units) of a frame read from a ``channels.csv``.

    The inverse of :func:`channels_frame`. Columns named after a bare channel (files
    written before units were in the header) are taken as SI; unknown columns are kept
    under their own name.

    Parameters
    ----------
    frame : pandas.DataFrame
        The file's table.

    Returns
    -------
    dict of ndarray
        Channel name -> values in SI units.
    """
    back = {col: (ch, scale) for ch, (col, _, scale) in FILE_COLUMNS.items()}
    out: dict[str, np.ndarray] = {}
    for col in frame.columns:
        values = np.asarray(frame[col], dtype=float)
        if col in back:
            ch, scale = back[col]
            out[ch] = values / scale if scale != 1.0 else values
        elif col not in out:
            out[str(col)] = values
    return out


#: the servo reference file's columns: (file column with unit, channel)
REFERENCE_COLUMNS = tuple((FILE_COLUMNS[ch][0], ch) for ch in ("s", "t", "x", "y", "v", "n",
                                                                "psi"))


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
    return min(max(float(np.sum(step[at])) / length, 0.0), 1.0)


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
