"""Today's QSS channel computation at commit 6757efe, kept as the tests' reference (issue 15).

:func:`reference_channels` is ``qss.solver._channels`` as it stood before the channels were
made cheap (each physics function called as it was, the heading recomputed), with the
path resistance of the steer drag as main's numpy path had it (f806cfa); the tests compare
the new path's full channel table with it.
"""

from __future__ import annotations

import math

import numpy as np

from hybridlap import axles
from hybridlap import physics as ph


def _heading(track):
    xs, ys = track.x, track.y
    if track.closed:
        dx = np.roll(xs, -1) - np.roll(xs, 1)
        dy = np.roll(ys, -1) - np.roll(ys, 1)
    else:
        dx, dy = np.gradient(xs), np.gradient(ys)
    return np.unwrap(np.arctan2(dy, dx))


def reference_channels(veh, track, path, v_path, fd, mr, vtop=math.inf):
    """Channels along the track from the final speed profile on the path.

    Drive is shared by engine and motor in proportion to their full-load forces, except
    where the car is held at its top speed ``vtop`` (m/s; the motor's speed cap or the
    rev limit): there, without load-point shifting, the engine alone holds the speed if
    it can, and the motor idles (issue 14; the OCP breaks this tie by its own
    ``SolverOptions.split_tie_break``).
    """
    n = track.n
    closed_unrolled = len(path.order) == n + 1
    ds = path.ds
    v2 = v_path**2
    a_seg = np.diff(v2) / (2.0 * ds)
    dt = 2.0 * ds / (v_path[1:] + v_path[:-1])
    t_path = np.concatenate([[0.0], np.cumsum(dt)])
    # point acceleration: mean of the adjacent segments (one-sided at the ends)
    a_pt = np.empty_like(v_path)
    a_pt[1:-1] = 0.5 * (a_seg[1:] + a_seg[:-1])
    a_pt[0], a_pt[-1] = a_seg[0], a_seg[-1]
    if closed_unrolled:
        a_pt[0] = a_pt[-1] = 0.5 * (a_seg[0] + a_seg[-1])
        # map back to track order, starting at s = 0
        inv = np.empty(n, dtype=int)
        inv[path.order[:-1]] = np.arange(n)
        v, a = v_path[:-1][inv], a_pt[:-1][inv]
        tp = t_path[:-1][inv]
        t = (tp - tp[0]) % t_path[-1]
    else:
        v, a, t = v_path, a_pt, t_path
    kappa = track.kappa
    fy = veh.mass * v**2 * kappa
    # the point acceleration (mean of two steps) can exceed what the tyre gives where a
    # corner starts: clip it to the point's own limits, so the channels stay in the ellipse
    # (main's numpy path since the steer drag: the path resistance, which is resistance
    # bit for bit without it)
    res = axles.backend("numpy").path_resistance(v**2, fy, axles.pack(veh))
    fdrv = ph.drive_force_max(v, fd, mr, veh)
    lim = axles.backend("numba").fx_limits
    P = axles.pack(veh)
    v2c, fyc = np.ascontiguousarray(v**2), np.ascontiguousarray(np.abs(fy))
    f_hi = lim(v2c, fyc, np.ascontiguousarray(np.asarray(fdrv, dtype=float) * np.ones(n)),
               1.0, P)
    f_lo = lim(v2c, fyc, np.full(n, np.inf), -1.0, P)
    a = np.clip(a, -(f_lo + res) / veh.mass, (f_hi - res) / veh.mass)
    fx = veh.mass * a + res  # tyre longitudinal force needed
    fe_max = ph.engine_force_max(v, fd, veh)
    fm_max = ph.motor_force_max(v, fd, mr, veh)
    drive = np.maximum(fx, 0.0)
    lam = np.divide(drive, fe_max + fm_max, out=np.zeros_like(drive),
                    where=(fe_max + fm_max) > 0)
    lam = np.minimum(lam, 1.0)
    fe, fm = lam * fe_max, lam * fm_max
    if math.isfinite(vtop) and not veh.driveline.load_point_shifting:
        hold = v >= vtop * (1.0 - 1e-9)  # held at the speed cap: the engine first
        fe_hold = np.minimum(drive, fe_max)
        fe = np.where(hold, fe_hold, fe)
        fm = np.where(hold, np.minimum(drive - fe_hold, fm_max), fm)
    brake = np.maximum(-fx, 0.0)
    regen = np.minimum(brake, ph.regen_force_max(v, fd, mr, veh))
    fm = fm - regen
    fb = brake - regen
    tot = fe + np.maximum(fm, 0.0)
    share_e = np.divide(fe, tot, out=np.zeros_like(fe), where=tot > 0)
    share_m = np.divide(np.maximum(fm, 0.0), tot, out=np.zeros_like(fe), where=tot > 0)
    ch = {
        "s": track.s.copy(), "t": t, "v": v, "ax": a, "ay": v**2 * kappa, "kappa": kappa.copy(),
        "gear": ph.engine_gear(v, fd, veh), "engine_speed": ph.engine_speed(v, fd, veh),
        "motor_speed": ph.motor_speed(v, fd, mr, veh) if veh.motor else np.zeros(n),
        "engine_force": fe, "motor_force": fm, "brake_force": fb,
        "engine_share": share_e, "motor_share": share_m,
        "ellipse": ph.ellipse_usage(fx, fy, v, veh),
        "n": np.zeros(n), "xi": np.zeros(n), "x": track.x.copy(), "y": track.y.copy(),
        "psi": _heading(track),
        "battery_power": ph.motor_electrical_power(fm, v, veh),
        "fuel_power": ph.engine_fuel_power(fe, v, veh),
    }
    return ch

