"""Quasi-steady-state lap-time solver (the paper's method, section 3).

1. Cornering speed limits from curvature (the friction ellipse with drag and rolling
   balanced by drive), capped at the straight-line top speed.
2. A forward full-throttle pass and a backward full-braking pass inside the friction
   ellipse, with drag, rolling resistance and downforce.
3. The speed is the lower of the two; a closed flying lap starts and ends at the slowest
   point, so its end speed equals its start speed.
"""

from __future__ import annotations

import functools
import math
import time
import weakref
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hybridlap import axles
from hybridlap import physics as ph
from hybridlap import powertrain as pw
from hybridlap.energy import add_energy
from hybridlap.errors import InputError
from hybridlap.params import Vehicle
from hybridlap.result import CAPPED_TOL, LapResult, capped_note
from hybridlap.track import Track

from . import kernel

START_MODES = ("flying", "standing", "paper")


@dataclass(frozen=True, eq=False)
class _Tables:
    gtab: np.ndarray
    du: float
    htab: np.ndarray
    dw: float
    consts: np.ndarray
    #: (fd, mr) -> the kernel's top speed (m/s), filled by :func:`qss_top_speed`
    vtops: dict = field(default_factory=dict)


@axles.by_identity
@functools.lru_cache(maxsize=64)
def _tables(veh: Vehicle) -> _Tables:
    if veh.engine is not None:
        et = ph.engine_tables(veh)
        gtab = np.ascontiguousarray(et.force.y[:-1])
        du = float(et.force.x[1] - et.force.x[0])
    else:
        gtab, du = np.zeros(2), 1.0
    if veh.motor is not None:
        w_end = veh.motor.speed_zero_torque
        w = np.linspace(0.0, w_end, 8001)
        htab = np.ascontiguousarray(ph.motor_torque_max(w, veh.motor))
        dw = float(w[1] - w[0])
    else:
        htab, dw = np.zeros(2), 1.0
    consts = np.array(axles.pack(veh))  # the axle model's parameters (hybridlap.axles)
    return _Tables(gtab, du, htab, dw, consts)


def _pt(veh: Vehicle, fd: float, mr: float, tb: _Tables) -> np.ndarray:
    return np.array([fd, mr, tb.du, tb.dw, veh.tyre.radius, veh.driveline.efficiency])


_CAP_DEFAULT = 150.0  #: m/s, top-speed search limit when no motor caps the speed
_DV_TOP = 0.02  #: m/s, top-speed scan step (then bisection)


def qss_top_speed(veh: Vehicle, fd: float, mr: float) -> float:
    """Straight-line top speed (m/s) as the QSS kernel sees it (tabulated physics).

    Parameters
    ----------
    veh : Vehicle
        The car.
    fd : float
        Final drive ratio (-), used instead of ``veh.driveline.final_drive``.
    mr : float
        Motor reduction ratio (-), used instead of ``veh.driveline.motor_ratio``.
    """
    tb = _tables(veh)
    key = (float(fd), float(mr))
    hit = tb.vtops.get(key)
    if hit is not None:  # per car and gearing (a scan of about 2,000 table lookups)
        return hit
    cap = ph.speed_cap(fd, mr, veh)
    cap = _CAP_DEFAULT if not math.isfinite(cap) else cap
    out = kernel.top_speed(tb.gtab, tb.htab, _pt(veh, fd, mr, tb), tb.consts, cap, _DV_TOP)
    if len(tb.vtops) >= 256:  # a sweep through solve: keep the newest
        tb.vtops.pop(next(iter(tb.vtops)))
    tb.vtops[key] = out
    return out


@dataclass(frozen=True, eq=False)
class _Path:
    """The unrolled path a lap runs on (closed laps rotated to their slowest point)."""

    ds: np.ndarray
    kappa: np.ndarray
    vcorner: np.ndarray
    order: np.ndarray  # track index of each path point (last repeats the first if closed)


#: track -> {(axle parameters, start): (kappa, s, path)}: a re-solve on the same track
#: (a sweep of energy rules, a study's repeated laps) reuses the cornering limits, which
#: cost more than the lap itself; checked against the track's arrays on every use
_PATHS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _path(veh: Vehicle, track: Track, start: str) -> _Path:
    key = (axles.pack(veh), start)
    per_track = _PATHS.get(track)
    hit = per_track.get(key) if per_track is not None else None
    if hit is not None and kernel.same(hit[0], track.kappa) and kernel.same(hit[1], track.s):
        return hit[2]
    path = _build_path(veh, track, start)
    if per_track is None:
        per_track = _PATHS.setdefault(track, {})
    if len(per_track) >= 16:  # a sweep over many cars: keep the newest few
        per_track.pop(next(iter(per_track)))
    per_track[key] = (track.kappa.copy(), track.s.copy(), path)
    return path


def _build_path(veh: Vehicle, track: Track, start: str) -> _Path:
    vc = ph.cornering_speed(track.kappa, veh)
    idx = np.arange(track.n)
    if track.closed and start == "flying":
        i0 = int(np.argmin(vc))
        order = np.append(np.roll(idx, -i0), i0)
        ds = np.roll(track.ds, -i0)
    elif track.closed:
        order = np.append(idx, 0)
        ds = track.ds
    else:
        order, ds = idx, track.ds
    # shared by every lap on this track (see _PATHS): nothing writes to these arrays
    # (not flagged read-only: numba would compile the kernels again for that type)
    return _Path(np.ascontiguousarray(ds), np.ascontiguousarray(track.kappa[order]),
                 np.ascontiguousarray(np.minimum(vc[order], 1e6)), order)


def _check_start(start: str, track: Track, v0: float | None) -> None:
    if start not in START_MODES:
        raise InputError(f"unknown start mode {start!r}; expected one of {START_MODES}",
                         where="start")
    if start == "flying" and not track.closed and v0 is None:
        raise InputError("a flying lap needs a closed track (or give v0 in m/s)",
                         track.source or track.name, "start")
    if v0 is not None and not (math.isfinite(v0) and v0 >= 0):
        raise InputError(f"v0 must be a speed >= 0 m/s, got {v0!r}", where="v0")


def _start_speed(start: str, veh: Vehicle, fd: float, path: _Path, v0: float | None,
                 vtop: float) -> tuple[float, float]:
    """Return (start speed, end speed) for the passes."""
    v_end = float(min(path.vcorner[-1], vtop))
    if v0 is not None:
        return float(v0), v_end
    if start == "flying":
        vs = float(min(path.vcorner[0], vtop))
        return vs, vs
    if start == "standing":
        return 0.0, v_end
    # the paper's start: 1st gear at idle speed (3,500 rpm)
    if veh.engine is None:
        return 0.0, v_end
    return ph.engine_tables(veh).u_launch / fd, v_end


#: the channels of ``channels="lap"``: the path and the speed, no powertrain or energy
LAP_CHANNELS = ("s", "t", "v", "ay", "kappa", "n", "xi", "x", "y", "psi")


def _wants_all(channels: str | Iterable[str]) -> bool:
    """Whether ``channels`` (see :func:`solve`) needs the powertrain and energy channels."""
    if isinstance(channels, str) and channels in ("all", "lap"):
        return channels == "all"
    from hybridlap.result import CHANNELS

    if isinstance(channels, str):
        names: tuple[str, ...] = (channels,)
    else:
        names = tuple(channels)
    bad = [c for c in names if c not in CHANNELS]
    if bad:
        raise InputError(f"unknown channel {bad[0]!r}; expected 'all', 'lap' or names of "
                         f"hybridlap.CHANNELS ({', '.join(CHANNELS)})", where="channels")
    return any(c not in LAP_CHANNELS for c in names)


def solve(vehicle: Vehicle, track: Track, start: str = "flying", ds: float | None = None,
          v0: float | None = None, channels: str | Iterable[str] = "all") -> LapResult:
    """Simulate one lap by the quasi-steady-state method.

    Parameters
    ----------
    vehicle : Vehicle
        The car (its ``driveline.final_drive`` and ``motor_ratio`` are used).
    track : Track
        The circuit.
    start : {"flying", "standing", "paper"}
        ``flying``: closed lap whose end speed equals its start speed (default; needs a
        closed track). ``standing``: from rest. ``paper``: from 1st gear at idle speed,
        as the paper's section 4.1.
    ds : float, optional
        Resample the track to this spacing (m) first.
    v0 : float, optional
        Start speed (m/s) for an open lap from a given speed; overrides ``start``.
    channels : "all", "lap" or iterable of str
        ``"all"`` (default): every channel of :data:`hybridlap.CHANNELS` a QSS lap has
        and the energy totals in ``stats``. ``"lap"``: only :data:`LAP_CHANNELS` (path,
        time and speed; no powertrain, energy or totals), about a quarter of the cost.
        Channel names: ``"lap"`` if they are all lap channels, else ``"all"``. The lap
        and the channels computed are the same either way.

    Returns
    -------
    LapResult
        With ``lap_time`` (s) and channels along ``s``; ``success`` is False (and
        ``lap_time`` NaN) if the car cannot complete the lap.

    See Also
    --------
    start_lap : the same lap on the general loops, the start of an OCP solve.
    """
    return _solve(vehicle, track, start, ds, v0, channels, general=False)


def start_lap(vehicle: Vehicle, track: Track, start: str = "flying", ds: float | None = None,
              v0: float | None = None, channels: str | Iterable[str] = "all") -> LapResult:
    """:func:`solve` on the point mass's general loops: the lap an OCP starts from.

    The same lap as :func:`solve` to rounding (3e-16 relative), and the same bits as the
    forward and backward passes (:func:`hybridlap.qss.kernel.forward`). ``ocp`` and the
    studies start their OCP solves from this lap, so that an OCP lap does not move with
    the rounding of :func:`solve`'s faster loops: an OCP started from a lap moved by a
    rounding can end in another local minimum (``docs/qss_speed.md``).

    Parameters
    ----------
    vehicle, track, start, ds, v0, channels
        As :func:`solve`.

    Returns
    -------
    LapResult
        As :func:`solve`.
    """
    return _solve(vehicle, track, start, ds, v0, channels, general=True)


def _solve(vehicle: Vehicle, track: Track, start: str, ds: float | None, v0: float | None,
           channels: str | Iterable[str], general: bool) -> LapResult:
    t_start = time.perf_counter()
    full = _wants_all(channels)
    if ds is not None:
        track = track.resample(ds)
    _check_start(start, track, v0)
    fd, mr = vehicle.driveline.final_drive, vehicle.driveline.motor_ratio
    tb = _tables(vehicle)
    pt = _pt(vehicle, fd, mr, tb)
    vtop = qss_top_speed(vehicle, fd, mr)
    params = {"final_drive": fd, "motor_ratio": mr}
    common = dict(params=params, track_name=track.name, vehicle_name=vehicle.name)
    if vtop <= 1e-6:
        return LapResult("qss", False, "cannot_move",
                         "the powertrain cannot overcome rolling resistance at this gearing",
                         math.nan, **common)
    path = _path(vehicle, track, start)
    vs, ve = _start_speed(start, vehicle, fd, path, v0, vtop)
    v, lap_time = kernel.lap(path.ds, path.kappa, path.vcorner, vs, ve, tb.gtab, tb.htab, pt,
                             tb.consts, vtop, general)
    if not math.isfinite(lap_time):
        return LapResult("qss", False, "stalled", "the car stops on the lap (speed 0)",
                         math.nan, **common)
    ch = _channels(vehicle, track, path, v, fd, mr, vtop, full=full)
    stats = {"solve_time_s": time.perf_counter() - t_start, "vtop_mps": vtop,
             "start": start if v0 is None else "given",
             "closed": len(path.order) == track.n + 1}
    cap = ph.motor_speed_cap(fd, mr, vehicle)
    why = ("the motor's speed limit" if math.isfinite(cap) and vtop >= (1 - 1e-3) * cap
           else "the engine's rev limit or drag")
    # capped_share's steps in one compiled pass, summed as it sums them (no point at the
    # cap: 0, as it gives)
    share = 0.0
    if math.isfinite(vtop) and vtop > 0 and track.length > 0:
        vmax, steps = kernel.capped_steps(ch["s"], ch["v"], (1.0 - CAPPED_TOL) * vtop,
                                          float(track.length))
        if vmax >= (1.0 - CAPPED_TOL) * vtop:
            share = min(max(float(np.sum(steps)) / track.length, 0.0), 1.0)
    stats["top_speed_share"] = share
    stats["top_speed_cause"] = why
    note = capped_note(share, vtop, why)
    if v0 is not None and v0 > vtop * (1.0 + 1e-9):
        # not an error: a sweep or the OCP's check may give one v0 for many gearings
        stats["v0_capped"] = True
        note = (f"{note}; " if note else "") + (
            f"the given start speed {v0:.4g} m/s is above the car's top speed here "
            f"({vtop:.4g} m/s), so the lap starts at that (v0 is in m/s)")
    res = LapResult("qss", True, "ok", "QSS lap complete" + (f"; {note}" if note else ""),
                    lap_time, ch, **common, stats=stats)
    if not full:
        return res
    return add_energy(res, vehicle)  # battery and fuel channels and totals


def _channels(veh: Vehicle, track: Track, path: _Path, v_path: np.ndarray, fd: float,
              mr: float, vtop: float = math.inf, full: bool = True) -> dict[str, np.ndarray]:
    """Channels along the track from the final speed profile on the path.

    Drive is shared by engine and motor in proportion to their full-load forces, except
    where the car is held at its top speed ``vtop`` (m/s; the motor's speed cap or the
    rev limit): there, without load-point shifting, the engine alone holds the speed if
    it can, and the motor idles (issue 14; the OCP breaks this tie by its own
    ``SolverOptions.split_tie_break``). ``full`` False: only :data:`LAP_CHANNELS`.
    """
    n = track.n
    kappa = track.kappa
    # v, a (mean of the adjacent steps), t and v^2 kappa in track order: one compiled pass
    v, a, t, ay = kernel.track_kinematics(path.ds, v_path, path.order,
                                          len(path.order) == n + 1, kappa)
    zeros = np.zeros(n)
    if not full:
        return {"s": track.s.copy(), "t": t, "v": v, "ay": ay,
                "kappa": kappa.copy(), "n": zeros, "xi": zeros.copy(), "x": track.x.copy(),
                "y": track.y.copy(), "psi": track.heading}
    pk = pw.pack(veh)
    hold_on = math.isfinite(vtop) and not veh.driveline.load_point_shifting
    rows, gear = kernel.channel_pass(v, a, kappa, fd, mr, vtop, hold_on, _tables(veh).consts,
                                     pk.E, pk.ratios, pk.speed, pk.torque, pk.knots,
                                     pk.coef, pk.M, pk.mx, pk.my)
    r = dict(zip(kernel.CHANNEL_ROWS, rows, strict=True))
    ch = {
        "s": track.s.copy(), "t": t, "v": v, "ax": r["ax"], "ay": ay, "kappa": kappa.copy(),
        "gear": gear, "engine_speed": r["engine_speed"], "motor_speed": r["motor_speed"],
        "engine_force": r["engine_force"], "motor_force": r["motor_force"],
        "brake_force": r["brake_force"], "engine_share": r["engine_share"],
        "motor_share": r["motor_share"], "ellipse": r["ellipse"],
        "n": zeros, "xi": zeros.copy(), "x": track.x.copy(), "y": track.y.copy(),
        "psi": track.heading,
        "battery_power": r["battery_power"], "fuel_power": r["fuel_power"],
    }
    return ch


def sweep(vehicle: Vehicle, track: Track, final_drive: Any, motor_ratio: Any,
          start: str = "flying", ds: float | None = None, v0: float | None = None,
          progress: Any = None) -> np.ndarray:
    """Lap times (s) over a grid of final drive x motor reduction, NaN where infeasible.

    Parameters
    ----------
    vehicle, track, start, ds, v0
        As :func:`solve`.
    final_drive, motor_ratio : array_like
        The ratios to sweep (-).
    progress : callable, optional
        Called after each row of the grid with the number of laps in that row (an
        increment, as ``tqdm.update`` takes).

    Returns
    -------
    ndarray, shape (len(final_drive), len(motor_ratio))
    """
    if ds is not None:
        track = track.resample(ds)
    _check_start(start, track, v0)
    fds = np.atleast_1d(np.asarray(final_drive, dtype=float))
    mrs = np.atleast_1d(np.asarray(motor_ratio, dtype=float))
    for name, arr in (("final_drive", fds), ("motor_ratio", mrs)):
        if arr.size == 0 or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
            raise InputError(f"{name} values must be finite numbers > 0", where=name)
    tb = _tables(vehicle)
    path = _path(vehicle, track, start)
    # the start rule of _start_speed, as the grid kernel's start_kind
    if v0 is not None:
        kind, v_given = 1, float(v0)
    elif start == "flying":
        kind, v_given = 0, 0.0
    elif start == "paper" and vehicle.engine is not None:
        kind, v_given = 2, 0.0
    else:  # standing, or the paper's start without an engine
        kind, v_given = 1, 0.0
    u_launch = ph.engine_tables(vehicle).u_launch if vehicle.engine is not None else 0.0
    m = vehicle.motor
    cap_num = math.inf if m is None or m.max_speed is None else m.max_speed * vehicle.tyre.radius
    # the engine's rev limit in top gear caps the speed at rev_num / fd (physics.speed_cap):
    # where it is below the motor's cap_num / (mr fd), the kernel gets it as its default cap
    rev_num = ph.rev_speed_cap(1.0, vehicle)
    pt = _pt(vehicle, 1.0, 1.0, tb)
    out = np.empty((fds.size, mrs.size))
    for i in range(fds.size):  # kernel calls per row (for the progress callback)
        rev = rev_num / fds[i]
        motor_binds = cap_num / (mrs * fds[i]) <= rev
        for sel, num, default in ((motor_binds, cap_num, _CAP_DEFAULT),
                                  (~motor_binds, math.inf, min(rev, _CAP_DEFAULT))):
            if np.any(sel):
                out[i, sel] = kernel.lap_grid(
                    path.ds, path.kappa, path.vcorner, fds[i:i + 1],
                    np.ascontiguousarray(mrs[sel]), tb.gtab, tb.htab, pt, tb.consts, num,
                    default, _DV_TOP, kind, v_given, u_launch)[0]
        if progress is not None:
            progress(mrs.size)
    return out


def ggv(vehicle: Vehicle, speeds: Any = None, n_ay: int = 41) -> dict[str, np.ndarray]:
    """Return the GGV envelope (the paper's Figure 10).

    Parameters
    ----------
    vehicle : Vehicle
        The car, at its own gearing.
    speeds : array_like, optional
        Speeds (m/s); default 12 speeds up to the top speed.
    n_ay : int
        Lateral-acceleration samples per speed.

    Returns
    -------
    dict
        ``v`` (m/s, shape (nv,)), ``ay`` (m/s^2, (nv, n_ay)), ``ax_drive`` and
        ``ax_brake`` (m/s^2, (nv, n_ay)): the largest acceleration and deceleration at
        each lateral acceleration, drag and rolling resistance included (and the steer
        drag with ``chassis.steer_drag``).
    """
    fd, mr = vehicle.driveline.final_drive, vehicle.driveline.motor_ratio
    vtop = qss_top_speed(vehicle, fd, mr)
    v = np.linspace(0.0, vtop, 12) if speeds is None else np.asarray(speeds, dtype=float)
    P = axles.pack(vehicle)
    # lateral limit of the weaker axle, coasting (a_x = 0), without load sensitivity's
    # lateral transfer: the scale of the ay axis
    fzf, fzr = ph.axle_normal_loads(v, 0.0, vehicle)
    shf, shr = axles.lateral_split(1.0, P)
    pyf = axles.backend("numpy").axle_potentials(fzf, 0.0 * v, P)[1]
    pyr = axles.backend("numpy").axle_potentials(fzr, 0.0 * v, P)[1]
    aymax = np.minimum(pyf / shf, pyr / shr) / vehicle.mass
    frac = np.linspace(-1.0, 1.0, n_ay)
    ay = aymax[:, None] * frac[None, :]
    vv = np.broadcast_to(v[:, None], ay.shape)
    fy = np.ascontiguousarray((vehicle.mass * np.abs(ay)).ravel())
    v2 = np.ascontiguousarray((vv**2).ravel())
    fpt = np.ascontiguousarray(np.broadcast_to(
        np.asarray(ph.drive_force_max(v, fd, mr, vehicle), dtype=float)[:, None] * np.ones_like(ay),
        ay.shape).ravel())
    lim = axles.backend("numba").fx_limits
    drive = lim(v2, fy, fpt, 1.0, P).reshape(ay.shape)
    brake = lim(v2, fy, np.full(v2.shape, np.inf), -1.0, P).reshape(ay.shape)
    # drag and rolling resistance, and with chassis.steer_drag the steered axle's drag at
    # this lateral force (the path resistance the kernel's passes use)
    res = axles.backend("numpy").path_resistance(v2, fy, P).reshape(ay.shape)
    return {"v": v, "ay": ay, "ax_drive": (drive - res) / vehicle.mass,
            "ax_brake": -(brake + res) / vehicle.mass}
