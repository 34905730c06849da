"""The servo's reference ``r = (x_dot_des, y_des, psi_des)`` (eq. 5) along the lap.

Built from any :class:`hybridlap.LapResult` that has the channels ``s``, ``v``, ``n`` and
``xi`` (or ``psi``), and optionally ``kappa`` (path curvature), ``ax`` and ``t``: a QSS
lap (``n = 0``, the centreline heading) or an OCP lap (its racing line). The reference
is checked against the car before use: a lap the car cannot follow is refused with
:class:`hybridlap.InputError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hybridlap import physics as ph
from hybridlap.errors import InputError
from hybridlap.params import Vehicle
from hybridlap.result import LapResult
from hybridlap.track import Track

#: tolerance on speeds above the car's top speed (relative)
TOP_SPEED_TOL = 5e-3
#: models of the car a reference can be planned on (:func:`planning_vehicle`)
PLANNING_MODELS = ("vehicle", "plant")


def planning_vehicle(vehicle: Vehicle, model: str = "vehicle",
                     friction_margin: float = 1.0) -> Vehicle:
    """Return the car a servo reference is planned on (the plant stays ``vehicle``).

    Parameters
    ----------
    vehicle : Vehicle
        The car the servo drives.
    model : {"vehicle", "plant"}
        ``"vehicle"``: the car as given (for the bundled paper car, the point mass).
        ``"plant"``: the axle model of what the single-track plant does
        (:mod:`hybridlap.chassis`): drive on the rear axle
        (``driveline.driven_axle = "rear"``) and the front axle's steer drag
        (``chassis.steer_drag``); load transfer with the car's own cog height, lf, lr.
    friction_margin : float
        Plan at ``mu_x`` and ``mu_y`` times this factor (-, in (0, 1]); 1: no margin.
        The plant keeps the full friction, so the servo has grip left to correct errors.

    Returns
    -------
    Vehicle
        A validated copy (``vehicle`` itself for the defaults).

    Raises
    ------
    InputError
        On an unknown model or a margin outside (0, 1].
    """
    if model not in PLANNING_MODELS:
        raise InputError(f"unknown reference model {model!r}; expected one of "
                         f"{', '.join(PLANNING_MODELS)}", where="reference_model")
    f = float(friction_margin)
    if not (math.isfinite(f) and 0.0 < f <= 1.0):
        raise InputError(f"friction margin {friction_margin!r} is outside (0, 1]; expected "
                         "the factor (-) on mu_x and mu_y the reference is planned at",
                         where="friction_margin")
    changes: dict[str, object] = {}
    if model == "plant":
        changes.update({"driveline.driven_axle": "rear", "chassis.steer_drag": True})
    if f < 1.0:
        changes.update({"tyre.mu_x": vehicle.tyre.mu_x * f,
                        "tyre.mu_y": vehicle.tyre.mu_y * f})
    return vehicle.with_(changes) if changes else vehicle


@dataclass(frozen=True)
class Reference:
    """A lap reference on a uniform grid in ``s`` (SI units).

    Attributes
    ----------
    s : ndarray
        Centreline distance (m), uniform, from 0 to ``length`` inclusive.
    v : ndarray
        Reference speed ``x_dot_des`` (m/s).
    n : ndarray
        Reference lateral offset ``y_des`` (m, positive left).
    xi : ndarray
        Reference path heading relative to the centreline (rad); ``psi_des`` is
        ``psi_c + xi``.
    psi : ndarray
        Reference path heading ``psi_des`` (rad, unwrapped).
    psi_c : ndarray
        Centreline heading (rad, unwrapped).
    kappa_c : ndarray
        Centreline curvature (1/m).
    kappa_path : ndarray
        Curvature of the reference path (1/m): the lap's ``kappa`` channel (the path
        curvature driven), or if absent ``(dxi/ds + kappa_c) cos(xi) / (1 - n kappa_c)``.
    ax : ndarray
        Reference longitudinal acceleration (m/s^2).
    t : ndarray
        Reference time (s).
    lap_time : float
        Reference lap time (s).
    length : float
        Lap length (m).
    closed : bool
        Whether the lap is closed.
    solver : str
        Solver that made it (``qss``, ``ocp``).
    track_name, vehicle_name : str
        Where it came from.
    """

    s: np.ndarray
    v: np.ndarray
    n: np.ndarray
    xi: np.ndarray
    psi: np.ndarray
    psi_c: np.ndarray
    kappa_c: np.ndarray
    kappa_path: np.ndarray
    ax: np.ndarray
    t: np.ndarray
    lap_time: float
    length: float
    closed: bool
    solver: str
    track_name: str
    vehicle_name: str

    @property
    def ds(self) -> float:
        """Grid spacing (m)."""
        return float(self.s[1] - self.s[0])


def _where(result: LapResult) -> str:
    return f"{result.solver} reference" + (f" on {result.track_name}" if result.track_name
                                           else "")


def check_reference(result: LapResult, vehicle: Vehicle, track: Track,
                    ay_margin: float = 0.05, smooth: int = 1) -> None:
    """Refuse a reference the car cannot follow.

    Parameters
    ----------
    result : LapResult
        The reference lap.
    vehicle : Vehicle
        The car that will follow it.
    track : Track
        The track it is on.
    ay_margin : float
        Relative margin on the lateral acceleration limit ``mu_y Fz(v) / m`` (-).
    smooth : int
        Passes of a ``[1, 2, 1] / 4`` filter over the ``kappa`` and ``ax`` channels
        (an OCP's controls can alternate from node to node).

    Raises
    ------
    InputError
        If the lap failed, channels are missing or not finite, it is from another
        vehicle (name or gearing) or track, its speeds exceed the car's top speed or
        are negative, its lateral offset leaves the track, or its lateral
        acceleration exceeds the tyres' limit.
    """
    src = _where(result)
    if not result.success:
        raise InputError(f"the reference lap failed (status {result.status!r}: "
                         f"{result.message}); expected a successful LapResult", src,
                         "success")
    need = ["s", "v", "n"]
    missing = [c for c in need if c not in result.channels]
    if "xi" not in result.channels and "psi" not in result.channels:
        missing.append("xi (or psi)")
    if missing:
        raise InputError(f"missing channel(s) {', '.join(missing)}; a reference needs s (m), "
                         "v (m/s), n (m) and xi or psi (rad)", src, "channels")
    names = need + [c for c in ("xi", "psi", "t", "ax") if c in result.channels]
    npts = len(result.channels["s"])
    for c in names:
        a = np.asarray(result.channels[c], dtype=float)
        if a.shape != (npts,):
            raise InputError(f"channel {c!r} has shape {a.shape}, expected ({npts},) like s",
                             src, c)
        if not np.all(np.isfinite(a)):
            i = int(np.nonzero(~np.isfinite(a))[0][0])
            raise InputError(f"channel {c!r} is not finite at point {i + 1}", src, c)
    if npts < 3 or np.any(np.diff(result.channels["s"]) <= 0):
        raise InputError("s must have >= 3 strictly increasing points (m)", src, "s")
    if result.vehicle_name and result.vehicle_name != vehicle.name:
        raise InputError(f"the reference is for vehicle {result.vehicle_name!r}, not "
                         f"{vehicle.name!r}; expected a lap of the car that follows it", src,
                         "vehicle_name")
    for key, path in (("final_drive", "driveline.final_drive"),
                      ("motor_ratio", "driveline.motor_ratio")):
        if key in result.params:
            ref, own = float(result.params[key]), float(vehicle.get(path))
            if not math.isclose(ref, own, rel_tol=1e-6, abs_tol=1e-9):
                raise InputError(f"the reference was computed with {key} {ref:g}, the vehicle "
                                 f"has {own:g}; expected the same gearing (apply it with "
                                 f"vehicle.with_({{'{path}': {ref:g}}}))", src,
                                 f"params.{key}")
    if result.track_name and track.name and result.track_name != track.name:
        raise InputError(f"the reference is for track {result.track_name!r}, not "
                         f"{track.name!r}", src, "track_name")
    s = np.asarray(result.channels["s"], dtype=float)
    if s[0] < -1e-6 or s[-1] > track.length * (1 + 1e-6) + 1e-6:
        raise InputError(f"s spans {s[0]:g}..{s[-1]:g} m, outside the track's 0..{track.length:g}"
                         " m", src, "s")
    v = np.asarray(result.channels["v"], dtype=float)
    fd, mr = vehicle.driveline.final_drive, vehicle.driveline.motor_ratio
    vtop = ph.top_speed(vehicle, fd, mr)
    if np.max(v) > vtop * (1 + TOP_SPEED_TOL):
        i = int(np.argmax(v))
        raise InputError(f"reference speed {v[i]:.3f} m/s at s = {s[i]:.1f} m exceeds the "
                         f"car's top speed {vtop:.3f} m/s (final drive {fd:g}, motor "
                         f"reduction {mr:g}); expected v <= top speed", src, "v")
    if np.min(v) < 0:
        i = int(np.argmin(v))
        raise InputError(f"reference speed {v[i]:.3f} m/s at s = {s[i]:.1f} m is negative; "
                         "expected v >= 0 m/s", src, "v")
    n = np.asarray(result.channels["n"], dtype=float)
    wl = np.interp(s, track.s, track.w_left)
    wr = np.interp(s, track.s, track.w_right)
    out = (n > wl + 1e-6) | (n < -wr - 1e-6)
    if np.any(out):
        i = int(np.nonzero(out)[0][0])
        raise InputError(f"reference lateral offset {n[i]:.3f} m at s = {s[i]:.1f} m is "
                         f"outside the track (-{wr[i]:.2f}..{wl[i]:.2f} m)", src, "n")
    ref = _build(result, track, smooth)
    ay = ref.v**2 * np.abs(ref.kappa_path)
    ay_max = vehicle.tyre.mu_y * ph.normal_load(ref.v, vehicle) / vehicle.mass
    bad = ay > ay_max * (1 + ay_margin) + 1e-9
    if np.any(bad):
        i = int(np.argmax(ay - ay_max))
        raise InputError(f"reference lateral acceleration {ay[i]:.2f} m/s^2 at s = "
                         f"{ref.s[i]:.1f} m exceeds the tyres' limit mu_y Fz/m = "
                         f"{ay_max[i]:.2f} m/s^2 (+{100 * ay_margin:g} % margin)", src, "v")


def reference_from_result(result: LapResult, vehicle: Vehicle, track: Track,
                          ay_margin: float = 0.05, smooth: int = 1) -> Reference:
    """Check a lap (:func:`check_reference`) and build the servo's reference from it.

    Parameters
    ----------
    result : LapResult
        QSS or OCP lap with channels ``s``, ``v``, ``n`` and ``xi`` or ``psi``.
    vehicle : Vehicle
        The car that will follow it.
    track : Track
        The track the lap is on (its centreline defines ``s``, ``n`` and ``xi``).
    ay_margin, smooth
        As :func:`check_reference`.
    """
    check_reference(result, vehicle, track, ay_margin, smooth)
    return _build(result, track, smooth)


def _periodic(a: np.ndarray, s: np.ndarray, grid: np.ndarray, length: float,
              closed: bool) -> np.ndarray:
    if closed and s[-1] < length - 1e-9:
        s = np.append(s, length)
        a = np.append(a, a[0])
    return np.interp(grid, s, a)


def _smooth(a: np.ndarray, closed: bool, passes: int) -> np.ndarray:
    """Binomial ``[1, 2, 1] / 4`` filter, ``passes`` times (removes odd-even chatter)."""
    for _ in range(passes):
        if closed:
            a = 0.25 * (np.roll(a, 1) + 2 * a + np.roll(a, -1))
        else:
            b = a.copy()
            b[1:-1] = 0.25 * (a[:-2] + 2 * a[1:-1] + a[2:])
            a = b
    return a


def _build(result: LapResult, track: Track, smooth: int = 1) -> Reference:
    ch = result.channels
    s = np.asarray(ch["s"], dtype=float)
    closed = bool(track.closed)
    length = float(track.length) if closed else float(s[-1])
    ds0 = float(np.median(np.diff(s)))
    m = max(int(round(length / min(ds0, 1.0))), 8)
    grid = np.linspace(0.0, length, m + 1)
    # centreline geometry from the track
    ts = np.asarray(track.s, dtype=float)
    psi_c_tr = track.heading
    kap_tr = np.asarray(track.kappa, dtype=float)
    if closed:
        ts_e = np.append(ts, track.length)
        # back at the start, the unwrapped heading has turned a whole number of times
        turns = round((2 * psi_c_tr[-1] - psi_c_tr[-2] - psi_c_tr[0]) / (2 * math.pi))
        psi_c = np.interp(grid, ts_e, np.append(psi_c_tr, psi_c_tr[0] + 2 * math.pi * turns))
        kappa_c = np.interp(grid, ts_e, np.append(kap_tr, kap_tr[0]))
    else:
        psi_c = np.interp(grid, ts, psi_c_tr)
        kappa_c = np.interp(grid, ts, kap_tr)

    def chan(name: str) -> np.ndarray:
        return _periodic(np.asarray(ch[name], dtype=float), s, grid, length, closed)

    v = chan("v")
    n = chan("n")
    if "xi" in ch:
        xi = chan("xi")
    else:  # psi given: the heading relative to the centreline
        psi_r = np.unwrap(np.asarray(ch["psi"], dtype=float))
        psi_ct = np.interp(s, ts, psi_c_tr)
        xi_raw = np.angle(np.exp(1j * (psi_r - psi_ct)))
        xi = _periodic(xi_raw, s, grid, length, closed)
    if "kappa" in ch:  # the path curvature the solver drove (LapResult.CHANNELS)
        kappa_path = _periodic(_smooth(np.asarray(ch["kappa"], dtype=float), closed,
                                       smooth), s, grid, length, closed)
    else:
        dxi = np.gradient(xi, grid)
        if closed:  # periodic derivative at the seam
            h = grid[1] - grid[0]
            dxi[0] = dxi[-1] = (xi[1] - xi[-2]) / (2 * h)
        kappa_path = (dxi + kappa_c) * np.cos(xi) / (1.0 - n * kappa_c)
    # time along the reference
    sdot = np.maximum(v, 1e-3) * np.cos(xi) / (1.0 - n * kappa_c)
    dt = np.diff(grid) * 2.0 / (sdot[1:] + sdot[:-1])
    t = np.concatenate([[0.0], np.cumsum(dt)])
    if "ax" in ch:
        ax = _periodic(_smooth(np.asarray(ch["ax"], dtype=float), closed, smooth), s, grid,
                       length, closed)
    else:
        dvds = np.gradient(v, grid)
        ax = v * dvds * np.cos(xi) / (1.0 - n * kappa_c)
    lap_time = float(result.lap_time) if math.isfinite(result.lap_time) else float(t[-1])
    psi = psi_c + xi
    return Reference(grid, v, n, xi, psi, psi_c, kappa_c, kappa_path, ax, t, lap_time, length,
                     closed, result.solver, result.track_name, result.vehicle_name)
