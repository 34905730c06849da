"""Vehicle parameters: frozen dataclasses, loaded from TOML and validated on load.

Each field carries its SI unit and meaning in ``metadata``. A field whose file unit
differs from SI (rpm, Wh) names its TOML key and scale there; the loader converts at
the edge, so every value inside the code is SI.

Every field is addressable by its dotted path, e.g. ``driveline.final_drive`` or
``engine.rev_limit_rpm`` (the TOML key, in file units).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from .errors import InputError, read_input

RPM = 2.0 * math.pi / 60.0  #: rad/s per rpm
WH = 3600.0  #: J per Wh
DEG = math.pi / 180.0  #: rad per degree
G = 9.81  #: gravitational acceleration, m/s^2
DRIVEN_AXLES = ("rear", "all")  #: values of ``driveline.driven_axle``
#: the gear ratios an optimiser may free (dotted parameter paths), and their short names
RATIO_PATHS = ("driveline.final_drive", "driveline.motor_ratio")
RATIO_ALIASES = {"final_drive": "driveline.final_drive", "motor_ratio": "driveline.motor_ratio"}


def param(unit: str, desc: str, default: Any = dataclasses.MISSING, *, lo: float | None = None,
          hi: float | None = None, lo_open: bool = False, toml: str | None = None,
          scale: float = 1.0, kind: str = "float") -> Any:
    """Declare a parameter field with its unit, meaning, bounds and TOML key.

    Parameters
    ----------
    unit : str
        SI unit of the stored value.
    desc : str
        Meaning.
    default : Any, optional
        Default value (SI); required if omitted.
    lo, hi : float, optional
        Inclusive bounds on the stored value (SI).
    lo_open : bool
        Make ``lo`` exclusive (a value must be above it).
    toml : str, optional
        TOML key, if it differs from the field name (file units).
    scale : float
        SI value = file value * scale.
    kind : str
        ``float``, ``int``, ``bool``, ``str``, ``floats`` (a list of floats) or
        ``optfloat`` (a float or absent).
    """
    md = dict(unit=unit, desc=desc, lo=lo, hi=hi, lo_open=lo_open, toml=toml, scale=scale,
              kind=kind)
    if default is dataclasses.MISSING:
        return field(metadata=md)
    return field(default=default, metadata=md)


@dataclass(frozen=True, slots=True)
class Aero:
    """Aerodynamic coefficients."""

    cd_a: float = param("m^2", "drag coefficient times frontal area C_D*A", lo=0.0)
    cl_a: float = param("m^2", "downforce coefficient times frontal area C_L*A (>0: downforce)",
                        0.0, lo=0.0)
    air_density: float = param("kg/m^3", "air density", 1.2, lo=0.0, lo_open=True)
    front_share: float | None = param("-", "aero balance: share of the downforce on the front "
                                      "axle (default: the static weight share lr / "
                                      "(lf + lr), which moves no load between the axles)",
                                      None, kind="optfloat", lo=0.0, hi=1.0)


@dataclass(frozen=True, slots=True)
class Tyre:
    """Tyre: radius, friction ellipse coefficients and rolling resistance."""

    radius: float = param("m", "loaded tyre radius", lo=0.0, lo_open=True)
    mu_x: float = param("-", "longitudinal friction coefficient", lo=0.0, lo_open=True)
    mu_y: float = param("-", "lateral friction coefficient", lo=0.0, lo_open=True)
    rolling_resistance: float = param("-", "rolling resistance coefficient", 0.0, lo=0.0)
    dmu_x_dfz: float = param("1/N", "tyre load sensitivity of mu_x per tyre, "
                             "mu_x(Fz) = mu_x + dmu_x_dfz (Fz - nominal_load) (<= 0: grip "
                             "falls with load); 0 = constant mu", 0.0, hi=0.0, lo=-1e-2)
    dmu_y_dfz: float = param("1/N", "the same for mu_y", 0.0, hi=0.0, lo=-1e-2)
    nominal_load: float = param("N", "per-tyre load at which mu_x and mu_y hold "
                                "(load sensitivity)", 1000.0, lo=0.0, lo_open=True)

    def __post_init__(self) -> None:
        if self.rolling_resistance >= self.mu_x:
            raise ValueError("rolling_resistance: must be below mu_x, or the car cannot move")


@dataclass(frozen=True, slots=True)
class Engine:
    """Combustion engine: full-load torque table and speed limits."""

    speed: tuple[float, ...] = param("rad/s", "torque-table speeds (strictly increasing)",
                                     toml="speed_rpm", scale=RPM, kind="floats")
    torque: tuple[float, ...] = param("N*m", "full-load torque at each table speed",
                                      toml="torque_nm", kind="floats")
    idle_speed: float = param("rad/s", "lowest speed used; below it the clutch slips",
                              toml="idle_speed_rpm", scale=RPM, lo=0.0, lo_open=True)
    rev_limit: float = param("rad/s", "rev limit: no torque above it", toml="rev_limit_rpm",
                             scale=RPM, lo=0.0, lo_open=True)
    thermal_efficiency: float = param("-", "brake thermal efficiency (fuel energy -> work)",
                                      0.30, lo=0.0, hi=1.0, lo_open=True)
    fuel_lhv: float = param("J/kg", "fuel lower heating value", 43.0e6, lo=0.0, lo_open=True)

    def __post_init__(self) -> None:
        if len(self.speed) < 2:
            raise ValueError("speed_rpm: the torque table needs at least 2 points")
        if len(self.speed) != len(self.torque):
            raise ValueError(f"torque_nm: {len(self.torque)} values for {len(self.speed)} "
                             "speeds; expected one torque (N*m) per speed_rpm")
        if any(b <= a for a, b in zip(self.speed, self.speed[1:], strict=False)):
            raise ValueError("speed_rpm: table speeds must be strictly increasing (rpm)")
        if any(t < 0 for t in self.torque):
            raise ValueError("torque_nm: full-load torque must be >= 0 N*m")
        if self.rev_limit <= self.idle_speed:
            raise ValueError("rev_limit_rpm: must be above idle_speed_rpm")
        if self.idle_speed < self.speed[0] or self.rev_limit > self.speed[-1] * (1 + 1e-9):
            raise ValueError("speed_rpm: the table must cover idle_speed_rpm to rev_limit_rpm")


@dataclass(frozen=True, slots=True)
class Gearbox:
    """Engine gearbox: primary reduction, gear ratios and shift rule."""

    primary: float = param("-", "primary reduction (crank to gearbox input)", lo=0.0,
                           lo_open=True)
    ratios: tuple[float, ...] = param("-", "gear ratios, 1st first (strictly decreasing)",
                                      kind="floats")
    shift: str = param("-", "shift rule: 'best' (most force) or 'rpm' (up-shift at "
                       "shift_speed_rpm)", "best", kind="str")
    shift_speed: float | None = param("rad/s", "up-shift engine speed for shift='rpm' "
                                      "(default: the rev limit)", None, toml="shift_speed_rpm",
                                      scale=RPM, kind="optfloat", lo=0.0, lo_open=True)
    shift_blend: float = param("rad/s", "engine-speed band at each shift (see shift_band) "
                               "over which the force passes smoothly to the next gear: a "
                               "jump-free envelope for the optimiser",
                               250.0 * RPM, toml="shift_blend_rpm", scale=RPM, lo=0.0,
                               lo_open=True)
    shift_band: str = param("-", "where each shift's blend lies: 'below' the shift speed "
                            "(the next gear takes over before it) or 'centred' on it (an "
                            "instantaneous shift's force on average)", "below", kind="str")
    rev_cut: str = param("-", "the top gear's rev limit: 'blend' (the force falls to zero "
                         "over shift_blend below it) or 'cap' (a hard speed cap in both "
                         "solvers, as a hard rev cut; costs the OCP iterations)", "blend",
                         kind="str")
    rev_blend: float = param("rad/s", "with rev_cut = 'cap': engine-speed band above the top "
                             "gear's rev limit over which the envelope falls to zero (past "
                             "the cap: only an optimiser's iterates see it)",
                             250.0 * RPM, toml="rev_blend_rpm", scale=RPM, lo=0.0,
                             lo_open=True)

    def __post_init__(self) -> None:
        if not self.ratios:
            raise ValueError("ratios: at least one gear ratio is needed")
        if any(r <= 0 for r in self.ratios):
            raise ValueError("ratios: gear ratios must be > 0")
        if any(b >= a for a, b in zip(self.ratios, self.ratios[1:], strict=False)):
            raise ValueError("ratios: gear ratios must be strictly decreasing (1st gear first)")
        if self.shift not in ("best", "rpm"):
            raise ValueError(f"shift: expected 'best' or 'rpm', got {self.shift!r}")
        if self.rev_cut not in ("blend", "cap"):
            raise ValueError(f"rev_cut: expected 'blend' or 'cap', got {self.rev_cut!r}")
        if self.shift_band not in ("below", "centred"):
            raise ValueError(f"shift_band: expected 'below' or 'centred', got "
                             f"{self.shift_band!r}")


@dataclass(frozen=True, slots=True)
class Motor:
    """Electric motor: torque/power/speed envelope at a supply voltage.

    Peak power and no-load speed are given at ``rated_voltage`` and scale linearly with
    ``voltage / rated_voltage`` (back-EMF proportional to speed, current limit fixed).
    Alternatively a full-load table (``table_speed_rpm``, ``table_torque_nm``) at the
    supply voltage replaces the envelope.
    """

    peak_torque: float = param("N*m", "peak (current-limited) torque", lo=0.0, lo_open=True)
    peak_power: float = param("W", "peak mechanical power at rated_voltage", lo=0.0,
                              lo_open=True)
    no_load_speed: float = param("rad/s", "no-load speed at rated_voltage",
                                 toml="no_load_speed_rpm", scale=RPM, lo=0.0, lo_open=True)
    rated_voltage: float = param("V", "voltage at which peak_power and no-load speed are given",
                                 lo=0.0, lo_open=True)
    voltage: float = param("V", "supply voltage", lo=0.0, lo_open=True)
    max_speed: float | None = param("rad/s", "mechanical speed limit; the motor is chained to "
                                    "the drive shaft, so this caps the car's speed",
                                    None, toml="max_speed_rpm", scale=RPM, kind="optfloat",
                                    lo=0.0, lo_open=True)
    fade: float = param("-", "fraction of the no-load speed over which torque fades "
                        "linearly to zero (back-EMF)", 0.1, lo=0.0, hi=1.0, lo_open=True)
    efficiency: float = param("-", "motor+inverter efficiency, both directions", 0.92,
                              lo=0.0, hi=1.0, lo_open=True)
    regen_efficiency: float | None = param("-", "motor+inverter efficiency when "
                                           "regenerating (default: efficiency)", None,
                                           kind="optfloat", lo=0.0, hi=1.0, lo_open=True)
    table_speed: tuple[float, ...] = param("rad/s", "optional full-load table speeds",
                                           (), toml="table_speed_rpm", scale=RPM, kind="floats")
    table_torque: tuple[float, ...] = param("N*m", "optional full-load table torques", (),
                                            toml="table_torque_nm", kind="floats")

    def __post_init__(self) -> None:
        if len(self.table_speed) != len(self.table_torque):
            raise ValueError("table_torque_nm: needs one torque (N*m) per table_speed_rpm")
        if self.table_speed:
            if len(self.table_speed) < 2:
                raise ValueError("table_speed_rpm: the table needs at least 2 points")
            if any(b <= a for a, b in zip(self.table_speed, self.table_speed[1:],
                                          strict=False)):
                raise ValueError("table_speed_rpm: speeds must be strictly increasing (rpm)")
            if any(t < 0 for t in self.table_torque):
                raise ValueError("table_torque_nm: torques must be >= 0 N*m")

    @property
    def scale(self) -> float:
        """Voltage scale factor ``voltage / rated_voltage`` (-)."""
        return self.voltage / self.rated_voltage

    @property
    def power_limit(self) -> float:
        """Peak power at the supply voltage (W)."""
        return self.peak_power * self.scale

    @property
    def speed_zero_torque(self) -> float:
        """Speed at which the full-load torque reaches zero (rad/s)."""
        if self.table_speed:
            return self.table_speed[-1]
        return self.no_load_speed * self.scale

    @property
    def speed_limit(self) -> float:
        """Highest admissible motor speed (rad/s): the mechanical limit, if any."""
        return math.inf if self.max_speed is None else self.max_speed


@dataclass(frozen=True, slots=True)
class Driveline:
    """Final drive, motor reduction, efficiency and regeneration."""

    final_drive: float = param("-", "final drive ratio (drive shaft to wheels)", lo=0.0,
                               lo_open=True)
    motor_ratio: float = param("-", "motor reduction (motor to drive shaft)", 1.0, lo=0.0,
                               lo_open=True)
    efficiency: float = param("-", "mechanical efficiency from sources to wheels", 0.9,
                              lo=0.0, hi=1.0, lo_open=True)
    regen: bool = param("-", "whether the motor regenerates when braking", True, kind="bool")
    load_point_shifting: bool = param("-", "whether the engine may charge the battery through "
                                      "the motor while it drives (load-point shifting); the "
                                      "energy-limited OCP forbids it when false", False,
                                      kind="bool")
    driven_axle: str = param("-", "axle the powertrain drives: 'rear' or 'all' (all: the "
                             "drive force shared in proportion to the axle loads); "
                             "'all' with chassis.cog_height 0 is the point mass",
                             "all", kind="str")

    def __post_init__(self) -> None:
        if self.driven_axle not in DRIVEN_AXLES:
            raise ValueError(f"driven_axle: expected one of {', '.join(DRIVEN_AXLES)}, "
                             f"got {self.driven_axle!r}")


@dataclass(frozen=True, slots=True)
class Battery:
    """Traction battery (accumulator)."""

    capacity: float = param("J", "usable energy", 5.4e6, toml="capacity_wh", scale=WH,
                            lo=0.0, lo_open=True)
    voltage: float = param("V", "nominal voltage", 77.0, lo=0.0, lo_open=True)
    internal_resistance: float = param("ohm", "internal resistance", 0.0, lo=0.0)
    max_discharge_power: float = param("W", "discharge power limit", 1.0e9, lo=0.0,
                                       lo_open=True)
    max_charge_power: float = param("W", "charge power limit", 1.0e9, lo=0.0, lo_open=True)
    soc_min: float = param("-", "lowest state of charge", 0.1, lo=0.0, hi=1.0)
    soc_max: float = param("-", "highest state of charge", 1.0, lo=0.0, hi=1.0)
    aux_power: float = param("W", "constant auxiliary electrical load on the battery "
                             "(pumps, fans, electronics)", 0.0, lo=0.0)

    def __post_init__(self) -> None:
        if self.soc_max <= self.soc_min:
            raise ValueError("soc_max: must be above soc_min")


@dataclass(frozen=True, slots=True)
class Chassis:
    """Mass geometry (load transfer, both solvers) and single-track data (the servo only).

    ``cog_height``, ``lf``, ``lr``, ``track_width``, ``brake_balance`` and
    ``lateral_load_transfer`` define the quasi-steady axle model of
    :mod:`hybridlap.axles`; with ``cog_height`` 0 (the default) and
    ``driveline.driven_axle = "all"`` it is the point mass. ``yaw_inertia``, ``cf`` and
    ``cr`` are needed only by the servo's single-track model
    (:class:`hybridlap.chassis.SingleTrack` says so when one is missing).
    """

    lf: float = param("m", "centre of gravity to front axle", 0.80, lo=0.0, lo_open=True,
                      hi=10.0)
    lr: float = param("m", "centre of gravity to rear axle", 0.75, lo=0.0, lo_open=True,
                      hi=10.0)
    cog_height: float = param("m", "height of the centre of gravity above the ground "
                              "(quasi-steady load transfer m a h / l; 0: none)", 0.0,
                              lo=0.0, hi=5.0)
    track_width: float | None = param("m", "track width, for lateral load transfer",
                                      None, kind="optfloat", lo=0.0, lo_open=True, hi=5.0)
    lateral_load_transfer: bool = param("-", "move load from the inner to the outer tyres "
                                        "(m a_y h / track_width, shared between the axles "
                                        "as their lateral forces); it changes the grip "
                                        "only with tyre load sensitivity", False,
                                        kind="bool")
    steer_drag: bool = param("-", "the steered front axle at the kinematic steer "
                             "tan(delta) = l kappa: its lateral force F_yf has the "
                             "longitudinal component F_yf tan(delta) against the motion "
                             "(carried by the driven axle) and its tyres carry "
                             "F_yf / cos(delta); off: the point mass's lateral force "
                             "without drag", False, kind="bool")
    brake_balance: float | str = param("-", "front share of the braking force (0..1), or "
                                       "'ideal': shared in proportion to the axle loads",
                                       "ideal", kind="balance")
    yaw_inertia: float | None = param("kg*m^2", "yaw moment of inertia (servo only)", None,
                                      kind="optfloat", lo=0.0, lo_open=True)
    cf: float | None = param("N/rad", "front axle cornering stiffness (servo only)", None,
                             kind="optfloat", lo=0.0, lo_open=True)
    cr: float | None = param("N/rad", "rear axle cornering stiffness (servo only)", None,
                             kind="optfloat", lo=0.0, lo_open=True)
    max_steer: float = param("rad", "road-wheel steering limit (servo)", 25.0 * DEG,
                             toml="max_steer_deg", scale=DEG, lo=0.0, lo_open=True)
    max_steer_rate: float = param("rad/s", "road-wheel steering rate limit (servo)",
                                  180.0 * DEG, toml="max_steer_rate_deg_s", scale=DEG,
                                  lo=0.0, lo_open=True)

    def __post_init__(self) -> None:
        if self.lateral_load_transfer and self.track_width is None:
            raise ValueError("track_width: lateral_load_transfer needs the track width (m)")

    @property
    def wheelbase(self) -> float:
        """Wheelbase ``lf + lr`` (m)."""
        return self.lf + self.lr


@dataclass(frozen=True, slots=True)
class Vehicle:
    """The car: mass, size and its subsystems.

    ``engine``/``gearbox`` or ``motor`` may be absent (an EV or an engine-only car), but
    not both. Each section's fields carry their unit and meaning in ``metadata``.

    Attributes
    ----------
    name : str
        Vehicle name.
    mass : float
        Total mass with driver (kg).
    width : float
        Overall width (m); the OCP keeps the car inside the edges.
    aero : Aero
        Aerodynamic coefficients.
    tyre : Tyre
        Radius, friction and rolling resistance.
    driveline : Driveline
        Final drive, motor reduction, efficiency and regeneration.
    engine : Engine or None
        Combustion engine; None for an EV.
    gearbox : Gearbox or None
        The engine's gearbox; needed with an engine.
    motor : Motor or None
        Electric motor; None for an engine-only car.
    battery : Battery or None
        Traction battery.
    chassis : Chassis
        Single-track model data for the servo (defaults when the file has none).
    """

    name: str = param("-", "vehicle name", kind="str")
    mass: float = param("kg", "total mass with driver", lo=0.0, lo_open=True)
    width: float = param("m", "overall width (the OCP keeps the car inside the edges)", 1.4,
                         lo=0.0)
    aero: Aero = field(default=None, metadata=dict(section=Aero))  # type: ignore[assignment]
    tyre: Tyre = field(default=None, metadata=dict(section=Tyre))  # type: ignore[assignment]
    driveline: Driveline = field(default=None,  # type: ignore[assignment]
                                 metadata=dict(section=Driveline))
    engine: Engine | None = field(default=None, metadata=dict(section=Engine, optional=True))
    gearbox: Gearbox | None = field(default=None, metadata=dict(section=Gearbox, optional=True))
    motor: Motor | None = field(default=None, metadata=dict(section=Motor, optional=True))
    battery: Battery | None = field(default=None, metadata=dict(section=Battery, optional=True))
    chassis: Chassis = field(default_factory=Chassis,  # defaults when the file has none
                             metadata=dict(section=Chassis, optional=True))

    def __post_init__(self) -> None:
        for name in ("aero", "tyre", "driveline"):
            if getattr(self, name) is None:
                raise ValueError(f"[{name}]: section is required")
        if self.engine is None and self.motor is None:
            raise ValueError("[engine]/[motor]: at least one power source is needed")
        if self.engine is not None and self.gearbox is None:
            raise ValueError("[gearbox]: an engine needs a gearbox section")

    # --- dotted paths -------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Return the vehicle as a TOML-shaped dict in file units (inverse of loading)."""
        return _to_dict(self)

    def get(self, path: str) -> Any:
        """Return the value at a dotted path, in SI.

        Parameters
        ----------
        path : str
            Section and key, e.g. ``"driveline.final_drive"`` or
            ``"engine.rev_limit_rpm"`` (TOML key or SI field name).
        """
        obj: Any = self
        *heads, last = path.split(".")
        for h in heads:
            obj = getattr(obj, h, None)
            if obj is None:
                raise InputError(f"unknown or absent section {h!r}", where=path)
        f = _field_by_key(type(obj), last)
        if f is None:
            raise InputError(f"unknown parameter {last!r}", where=path)
        return getattr(obj, f.name)

    def with_(self, overrides: dict[str, Any] | None = None, **kw: Any) -> Vehicle:
        """Return a copy with overrides by dotted path, validated again.

        Parameters
        ----------
        overrides : dict, optional
            ``{"driveline.final_drive": 12.0, "engine.rev_limit_rpm": 11000}``. Keys are
            TOML keys (file units) or SI field names; values may be strings from a CLI.
        **kw
            More overrides; ``driveline__final_drive=12`` is accepted for ``.``.
        """
        ov = dict(overrides or {})
        ov.update({k.replace("__", "."): v for k, v in kw.items()})
        if not ov:
            return self
        data = self.to_dict()
        for path, value in ov.items():
            _apply_override(data, path, value, type(self))
        return vehicle_from_dict(data, source="override")


# ---------------------------------------------------------------------------------
# loading and validation
# ---------------------------------------------------------------------------------
def _key(f: dataclasses.Field) -> str:
    return f.metadata.get("toml") or f.name


def _si_name_message(f: dataclasses.Field, given: str, path: str | None = None) -> str | None:
    """Why ``given`` is refused where file units are expected (None if it is fine).

    A field whose file key carries its unit (``rev_limit_rpm``) is spelt that way in files,
    on the command line and in job files; its SI name (``rev_limit``) is only for
    :meth:`Vehicle.with_` in code.
    """
    key = _key(f)
    if given != f.name or key == f.name or f.metadata["scale"] == 1.0:
        return None  # (``torque`` for ``torque_nm``: the same unit, nothing to misread)
    where = path.rsplit(".", 1)[0] + "." if path and "." in path else ""
    suffix = key[len(f.name) + 1:]
    unit = _FILE_UNITS.get(suffix, suffix)
    return (f"{given!r} is the internal SI name (in {f.metadata['unit']}); give "
            f"{where}{key} (in {unit})")


#: the unit suffixes of file keys, as the messages name them
_FILE_UNITS = {"rpm": "rpm", "nm": "N m", "wh": "Wh", "deg": "degrees", "deg_s": "deg/s"}


def require_file_key(path: str, source: str = "--set") -> None:
    """Raise InputError if ``path`` names a parameter by its SI name instead of its file key.

    Parameters
    ----------
    path : str
        A dotted parameter path, e.g. ``"engine.rev_limit_rpm"``.
    source : str
        Where it came from, for the message.
    """
    cls: type = Vehicle
    parts = path.split(".")
    for p in parts[:-1]:
        f = _field_by_key(cls, p)
        if f is None or f.metadata.get("section") is None:
            return  # an unknown path: the override itself names it
        cls = f.metadata["section"]
    f = _field_by_key(cls, parts[-1])
    msg = None if f is None else _si_name_message(f, parts[-1], path)
    if msg:
        raise InputError(msg, source, path)


def _field_by_key(cls: type, key: str) -> dataclasses.Field | None:
    for f in fields(cls):
        if key in (f.name, _key(f)):
            return f
    return None


def _find_line(text: str | None, section: str | None, key: str) -> str | None:
    """Best-effort line number of ``key`` in ``[section]`` of a TOML text."""
    if not text:
        return None
    current = None
    for i, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if line.startswith("[") and "]" in line:
            current = line.strip("[] ").split("]")[0].strip()
            if key == "" and current == section:
                return f"line {i}"
            continue
        if current == section and (line.startswith(key + " ") or line.startswith(key + "=")):
            return f"line {i}"
    return None


#: Physical sanity ranges (SI, inclusive), checked on load on top of each field's own
#: bounds: a value outside is a typo or a unit slip, refused with the file, line, key,
#: range and unit. Keys are dotted field paths; lists are checked element by element.
#: Documented in docs/reliability.md.
SANITY_RANGES: dict[str, tuple[float, float]] = {
    "mass": (10.0, 50_000.0),  # kg
    "width": (0.0, 10.0),  # m
    "aero.cd_a": (0.0, 50.0),  # m^2
    "aero.cl_a": (0.0, 100.0),  # m^2
    "aero.air_density": (0.01, 10.0),  # kg/m^3
    "tyre.radius": (0.05, 2.0),  # m
    "tyre.mu_x": (0.01, 5.0),  # -
    "tyre.mu_y": (0.01, 5.0),  # -
    "tyre.rolling_resistance": (0.0, 1.0),  # -
    "engine.speed": (0.0, 50_000.0 * RPM),  # rad/s
    "engine.torque": (0.0, 1.0e5),  # N*m
    "engine.idle_speed": (1.0 * RPM, 50_000.0 * RPM),  # rad/s
    "engine.rev_limit": (1.0 * RPM, 50_000.0 * RPM),  # rad/s
    "engine.fuel_lhv": (1.0e6, 2.0e8),  # J/kg
    "gearbox.primary": (0.01, 100.0),  # -
    "gearbox.ratios": (0.01, 100.0),  # -
    "motor.peak_torque": (0.0, 1.0e5),  # N*m
    "motor.peak_power": (0.0, 1.0e8),  # W
    "motor.no_load_speed": (1.0 * RPM, 100_000.0 * RPM),  # rad/s
    "motor.max_speed": (1.0 * RPM, 100_000.0 * RPM),  # rad/s
    "motor.rated_voltage": (1.0, 1.0e5),  # V
    "motor.voltage": (1.0, 1.0e5),  # V
    "motor.table_speed": (0.0, 100_000.0 * RPM),  # rad/s
    "motor.table_torque": (0.0, 1.0e5),  # N*m
    "battery.capacity": (0.0, 1.0e10),  # J
    "battery.voltage": (1.0, 1.0e5),  # V
    "battery.internal_resistance": (0.0, 100.0),  # ohm
}
#: m/s, largest road speed at the rev limit in top gear per unit final drive
#: (``rev_limit * tyre radius / (primary * top ratio)``): the engine force table has one
#: point per 5 mm/s up to it, so this bounds its size (400,000 points).
MAX_ENGINE_SHAFT_SPEED = 2000.0


def _float(value: int | float) -> float:
    """Return ``float(value)``, or inf for an integer too large for a float (TOML 9e400)."""
    try:
        return float(value)
    except OverflowError:
        return math.inf if value > 0 else -math.inf


def _check_sane(value: Any, f: dataclasses.Field, ctx: _Ctx, section: str | None) -> None:
    """Raise if a loaded value lies outside its ``SANITY_RANGES`` entry."""
    path = f.name if section is None else f"{section}.{f.name}"
    rng = SANITY_RANGES.get(path)
    if rng is None or value is None:
        return
    lo, hi = rng
    values = value if isinstance(value, tuple) else (value,)
    bad = [v for v in values if not lo <= v <= hi]
    if not bad:
        return
    md = f.metadata
    scale, key = md["scale"], _key(f)
    unit = md["unit"] if scale == 1.0 else key.rsplit("_", 1)[-1]
    got = bad[0] / scale
    raise ctx.error(f"expected a number within [{lo / scale:.6g}, {hi / scale:.6g}] ({unit}), "
                    f"the physical sanity range, got {got!r}", section, key)


def _check_derived(veh: Vehicle, ctx: _Ctx) -> None:
    """Raise for combinations of values that no car has and the tables cannot hold."""
    e, gb = veh.engine, veh.gearbox
    if e is None or gb is None:
        return
    u_max = e.rev_limit * veh.tyre.radius / (gb.primary * gb.ratios[-1])
    if u_max > MAX_ENGINE_SHAFT_SPEED:
        raise ctx.error(
            f"rev_limit_rpm {e.rev_limit / RPM:g}, tyre radius {veh.tyre.radius:g} m, primary "
            f"{gb.primary:g} and top gear {gb.ratios[-1]:g} give {u_max:.4g} m/s at the rev "
            f"limit per unit final drive; expected at most {MAX_ENGINE_SHAFT_SPEED:g} m/s "
            "(check the units of these keys)", "gearbox", "ratios")


def _convert(value: Any, f: dataclasses.Field, ctx: _Ctx, section: str | None) -> Any:
    md = f.metadata
    kind, scale, key = md["kind"], md["scale"], _key(f)

    def fail(expected: str) -> InputError:
        return ctx.error(f"expected {expected}, got {value!r}", section, key)

    unit = md["unit"] if scale == 1.0 else key.rsplit("_", 1)[-1]
    if kind == "bool":
        if not isinstance(value, bool):
            raise fail("true or false")
        return value
    if kind == "str":
        if not isinstance(value, str):
            raise fail("a string")
        return value
    if kind == "floats":
        if not isinstance(value, list | tuple) or not all(
                isinstance(v, int | float) and not isinstance(v, bool) for v in value):
            raise fail(f"a list of numbers ({unit})")
        out = tuple(_float(v) * scale for v in value)
        if not all(math.isfinite(v) for v in out):
            raise fail(f"finite numbers ({unit})")
        return out
    if kind == "optfloat" and value is None:
        return None
    if kind == "balance":
        if value == "ideal":
            return value
        if isinstance(value, bool) or not isinstance(value, int | float) \
                or not 0.0 <= float(value) <= 1.0:
            raise fail("'ideal' or a front share between 0 and 1 (-)")
        return float(value)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise fail(f"a number ({unit})")
    v = _float(value) * scale
    lo, hi = md["lo"], md["hi"]
    if not math.isfinite(v):
        raise fail(f"a finite number ({unit})")
    if lo is not None and (v < lo or (md["lo_open"] and v == lo)):
        op = ">" if md["lo_open"] else ">="
        raise fail(f"a number {op} {lo / scale:g} ({unit})")
    if hi is not None and v > hi:
        raise fail(f"a number <= {hi / scale:g} ({unit})")
    return v


@dataclass
class _Ctx:
    source: str
    text: str | None

    def error(self, msg: str, section: str | None, key: str) -> InputError:
        where = f"[{section}] {key}" if section else key
        line = _find_line(self.text, section, key)
        return InputError(msg, self.source, f"{line}: {where}" if line else where)


def _build(cls: type, data: Any, ctx: _Ctx, section: str | None) -> Any:
    if not isinstance(data, dict):
        raise ctx.error("expected a table of keys", section, "")
    known = {_key(f): f for f in fields(cls)} | {f.name: f for f in fields(cls)}
    for k in data:
        msg = _si_name_message(known[k], k) if k in known else None
        if msg:
            raise ctx.error(msg, section, k)
        if k not in known:
            expected = ", ".join(sorted(_key(f) for f in fields(cls)))
            raise ctx.error(f"unknown key {k!r}; expected one of: {expected}", section, k)
    kwargs: dict[str, Any] = {}
    for f in fields(cls):
        sub = f.metadata.get("section")
        key = _key(f)
        present = key in data or f.name in data
        value = data.get(key, data.get(f.name))
        if sub is not None:
            if present:
                kwargs[f.name] = _build(sub, value, ctx, f.name if section is None
                                        else f"{section}.{f.name}")
            elif not f.metadata.get("optional"):
                raise ctx.error(f"missing required section [{f.name}]", None, f.name)
            continue
        if not present:
            if f.default is dataclasses.MISSING:
                raise ctx.error(f"missing required key {key!r} ({f.metadata['desc']}, "
                                f"{f.metadata['unit']})", section, key)
            continue
        kwargs[f.name] = _convert(value, f, ctx, section)
        _check_sane(kwargs[f.name], f, ctx, section)
    try:
        return cls(**kwargs)
    except ValueError as exc:
        msg = str(exc)
        k, _, rest = msg.partition(": ")
        if rest and not k.startswith("["):
            raise ctx.error(rest, section, k) from None
        raise InputError(msg, ctx.source) from None


def vehicle_from_dict(data: dict[str, Any], source: str = "<dict>",
                      text: str | None = None) -> Vehicle:
    """Build and validate a :class:`Vehicle` from a TOML-shaped dict (file units).

    Parameters
    ----------
    data : dict
        Sections and keys as in a vehicle TOML file, in file units (e.g. ``rev_limit_rpm``).
    source : str
        File or origin, named in error messages.
    text : str, optional
        The file's text, to name the line of a bad key.

    Raises
    ------
    InputError
        Naming the source, the line or field, and what was expected.
    """
    ctx = _Ctx(source, text)
    veh = _build(Vehicle, data, ctx, None)
    _check_derived(veh, ctx)
    return veh


def _to_dict(obj: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in fields(obj):
        v = getattr(obj, f.name)
        if f.metadata.get("section") is not None:
            if v is not None:
                out[f.name] = _to_dict(v)
            continue
        scale = f.metadata["scale"]
        if isinstance(v, tuple):
            v = [x / scale for x in v]
        elif isinstance(v, float) and scale != 1.0:
            v = v / scale
        if v is None:
            continue
        out[_key(f)] = v
    return out


def _parse_value(value: Any) -> Any:
    if not isinstance(value, str):
        return value
    try:
        return tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        return value


def _apply_override(data: dict[str, Any], path: str, value: Any, cls: type) -> None:
    parts = path.split(".")
    node = data
    for depth, p in enumerate(parts[:-1]):
        f = _field_by_key(cls, p)
        if f is None or f.metadata.get("section") is None:
            raise InputError(f"unknown section {p!r} in {path!r}", "--set", path)
        cls = f.metadata["section"]
        node = node.setdefault(f.name, {})
        del depth
    last = parts[-1]
    f = _field_by_key(cls, last)
    if f is None or f.metadata.get("section") is not None:
        keys = ", ".join(sorted(_key(g) for g in fields(cls)
                                if g.metadata.get("section") is None))
        raise InputError(f"unknown parameter {last!r}; expected one of: {keys}", "--set", path)
    v = _parse_value(value)
    node.pop(f.name, None)
    node.pop(_key(f), None)
    if last == f.name and f.metadata["scale"] != 1.0 and isinstance(v, int | float):
        v = v / f.metadata["scale"]  # given in SI: store in file units
    elif last == f.name and f.metadata["scale"] != 1.0 and isinstance(v, list):
        v = [x / f.metadata["scale"] for x in v]
    node[_key(f)] = v


VEHICLE_DIR = Path(__file__).resolve().parent.parent.parent / "vehicles"


def bundled_vehicles() -> dict[str, Path]:
    """Return the bundled vehicle files by name."""
    from importlib import resources

    try:
        root = Path(str(resources.files("hybridlap.vehicles")))
    except ModuleNotFoundError:  # pragma: no cover - running from a source tree
        root = VEHICLE_DIR
    return {p.stem: p for p in sorted(root.glob("*.toml"))}


def load_vehicle(name_or_path: str | Path, overrides: dict[str, Any] | None = None,
                 **kw: Any) -> Vehicle:
    """Load a vehicle by bundled name (``"paper"``) or TOML path, with overrides.

    Parameters
    ----------
    name_or_path : str or Path
        A bundled name (see ``hybridlap vehicle list``) or a path to a TOML file.
    overrides : dict, optional
        Dotted-path overrides, e.g. ``{"driveline.final_drive": 12}``.
    **kw
        More overrides: ``load_vehicle("paper", **{"driveline.final_drive": 12})`` or
        ``driveline__final_drive=12``.

    Returns
    -------
    Vehicle
        The validated vehicle.

    Raises
    ------
    InputError
        If the file is missing or invalid; the message names file, line and field.
    """
    bundled = bundled_vehicles()
    p = Path(name_or_path)
    if str(name_or_path) in bundled:
        p = bundled[str(name_or_path)]
    elif not p.exists():
        raise InputError(f"no such vehicle file or bundled name; bundled: "
                         f"{', '.join(bundled)}", str(name_or_path))
    text = read_input(p, "vehicle TOML file")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"not valid TOML: {exc}", str(p)) from None
    veh = vehicle_from_dict(data, source=str(p), text=text)
    ov = dict(overrides or {})
    ov.update({k.replace("__", "."): v for k, v in kw.items()})
    if ov:
        data = veh.to_dict()
        for path, value in ov.items():
            require_file_key(path)  # the loader is an edge: file units only
            _apply_override(data, path, value, Vehicle)
        veh = vehicle_from_dict(data, source=f"{p} (with overrides)")
    return veh
