"""TUM laptime-simulation's solution scheme on hybridlap's axle formulas: where the gap lies.

Usage::

    python benchmarks/tum_scheme.py CACHE [--cog 0.30] [--tracks Catalunya Monza Spielberg]

``CACHE`` is the folder ``benchmarks/tum_loadtransfer.py --cache`` filled with TUM's laps
(TUM itself is not run here). For each lap this re-runs TUM's forward/backward-plus scheme,
as described in its ``laptimesim/src/lap.py`` and ``car.py`` and re-written here (no TUM
code is copied), but with every load, potential and capacity from
:mod:`hybridlap.axles` (its plain-Python backend): if that reproduces TUM's lap time, the two
tools have the same physics and what is left between TUM and hybridlap's QSS is the scheme.
Then the scheme's approximations are replaced one at a time by hybridlap's exact answers:

* ``exact corners``: the cornering speed where a braking pass starts, which TUM takes on a
  0.2 m/s grid (the highest grid speed below the limit), by the exact steady limit
  (:func:`hybridlap.axles.corner_speed2`);
* ``+ exact loads``: the loads, which TUM takes from the previous point's acceleration, or
  from the largest acceleration the lateral limits allow after a braking point (forward),
  and from an averaged 1 cm/s iteration (backward), by the quasi-steady fixed point at each
  point (:func:`hybridlap.axles.fx_limit`).

What then remains is the integration: TUM's explicit one-sided steps (the acceleration of
the step's first point forward, of its upstream point backward) against the QSS's Heun
(trapezoidal) steps.

The scheme as read from TUM (for the shared test car: one gear, power-limited drive):

* forward, point ``i`` at speed ``v``: if both axles hold their lateral force at ``a_x = 0``,
  the drive force is ``min(P eta / v, C_driven)`` with the loads at ``a_load = min(a_prev,
  a_max)`` (``a_max`` the largest ``a_x`` on a 0.25 m/s^2 grid with the lateral forces held;
  ``a_load = a_max`` after a point that did not accelerate), and
  ``v_(i+1)^2 = v^2 + 2 a ds`` with ``a = (F - R(v)) / m``;
* otherwise ``v_i`` is set to the grid cornering speed and a backward pass runs: at each
  upstream point the speed is iterated from the downstream one, ``a = -(C_f + C_r + R) / m``
  with the loads at the last ``a``, each new speed ``sqrt(v_down^2 - 2 a ds)`` averaged with
  the earlier ones until two agree to 1 cm/s; the pass stops where the old speed is lower;
* the start speed is the previous lap's end speed (a few laps).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import tum_loadtransfer as tl  # noqa: E402

from hybridlap import Track, axles, qss  # noqa: E402

PY = axles.backend("python")
NB = axles.backend("numba")


def tum_scheme(veh, kappa: np.ndarray, ds: float, grid: bool = True,
               explicit_loads: bool = True) -> float:
    """Lap time (s) of TUM's scheme on ``veh``'s axle model over the closed ``kappa`` (1/m).

    Parameters
    ----------
    veh : Vehicle
        The car (:func:`tum_loadtransfer.hybridlap_vehicle`).
    kappa : ndarray
        Curvature at each step of the closed lap (1/m), ``ds`` (m) apart.
    ds : float
        Step (m).
    grid : bool
        TUM's 0.2 m/s cornering-speed grid (else the exact steady limit).
    explicit_loads : bool
        TUM's loads (previous acceleration forward, averaged iteration backward); else
        the exact quasi-steady fixed point at each point.

    Returns
    -------
    float
        The lap time (s), trapezoidal in ``1/v`` as TUM's.
    """
    P = axles.pack(veh)
    m = veh.mass
    rwd = P[axles.RWD] > 0.5
    n = kappa.size
    pw = tl.POWER * tl.ETA

    def pots(v, ax, ay):
        fzf, fzr = PY.axle_loads(v * v, ax, P)
        fyf, fyr = PY.lateral_split(m * ay, P)
        return fyf, fyr, PY.axle_potentials(fzf, fyf, P), PY.axle_potentials(fzr, fyr, P)

    def lat_ok(v, ax, ay, strict=False):
        fyf, fyr, pf, pr = pots(v, ax, ay)
        if strict:
            return abs(fyf) < pf[1] and abs(fyr) < pr[1]
        return abs(fyf) <= pf[1] and abs(fyr) <= pr[1]

    def capacity(v, ax, ay, both):
        fyf, fyr, pf, pr = pots(v, ax, ay)
        cf, cr = PY.axle_fx_capacity(fyf, *pf), PY.axle_fx_capacity(fyr, *pr)
        return cr if (rwd and not both) else cf + cr

    def res(v):
        return PY.resistance(v * v, P)

    def grid_search(values, ok):  # the highest grid value with ok() (bisection, as TUM's)
        lo, hi = 0, values.size - 1
        mid = math.ceil((lo + hi) / 2)
        while lo != hi:
            if ok(values[mid]):
                lo = mid
            else:
                hi = mid - 1
            mid = math.ceil((lo + hi) / 2)
        return values[mid]

    v_grid = np.linspace(1.0, 110.0, 546)
    a_grid = np.linspace(0.0, 25.0, 101)

    def v_corner(k):
        if not grid:
            return math.sqrt(NB.corner_speed2(k, P))
        return grid_search(v_grid, lambda v: lat_ok(v, 0.0, v * v * k, strict=True)
                           and capacity(v, 0.0, v * v * k, False) >= res(v))

    kap = np.append(kappa, kappa[0])
    v_start = 30.0
    vel = np.zeros(n + 1)
    for _ in range(8):
        vel[:] = 0.0
        vel[0] = v_start
        i, ax, at_corner = 0, 0.0, -1
        while i < n:
            ay = vel[i] ** 2 * kap[i]
            # a point just set to its cornering speed goes on (the exact limit may sit on
            # the lateral limit to rounding)
            if i == at_corner or lat_ok(vel[i], 0.0, ay):
                if explicit_loads:
                    amax = grid_search(a_grid, lambda a, v=vel[i], ay=ay: lat_ok(v, a, ay))
                    a_load = min(ax, amax) if ax > 0.0 else amax
                    f = min(capacity(vel[i], a_load, ay, False), pw / max(vel[i], 1e-3))
                else:
                    f = NB.fx_limit(vel[i] ** 2, m * abs(ay), pw / max(vel[i], 1e-3), 1.0, P)
                ax = (f - res(vel[i])) / m
                vel[i + 1] = math.sqrt(max(vel[i] ** 2 + 2 * ax * ds, 0.0))
                i += 1
                continue
            vel[i] = v_corner(abs(kap[i]))
            at_corner = i
            j, ax = 0, 0.0
            while i - j - 1 >= 0:
                vd = vel[i - j]
                k_up = kap[i - j - 1]
                if explicit_loads:
                    vt, old, seen = vd, 0.0, []
                    while abs(vt - old) > 1e-2:
                        old = vt
                        ax = -(capacity(vt, ax, vt * vt * k_up, True) + res(vt)) / m
                        seen.append(math.sqrt(vd * vd - 2 * ax * ds))
                        vt = sum(seen) / len(seen)
                else:  # the exact braking limit at the upstream point's own speed
                    vt = vd
                    for _ in range(100):
                        q = vt * vt
                        dec = (NB.fx_limit(q, m * q * abs(k_up), math.inf, -1.0, P)
                               + res(vt)) / m
                        new = math.sqrt(vd * vd + 2 * dec * ds)
                        if abs(new - vt) < 1e-10:
                            vt = new
                            break
                        vt = new
                if vt >= vel[i - j - 1]:
                    break
                vel[i - j - 1] = vt
                j += 1
            ax = 0.0
        if abs(vel[-1] - v_start) < 1e-4:
            break
        v_start = vel[-1]
    return float(np.sum(2 * ds / (vel[:-1] + vel[1:])))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cache", type=Path, help="tum_loadtransfer.py's --cache folder")
    ap.add_argument("--cog", type=float, default=0.30, help="cog height (m)")
    ap.add_argument("--step", type=float, default=1.0, help="TUM's step (m)")
    ap.add_argument("--tracks", nargs="+", default=["Catalunya", "Monza", "Spielberg"])
    a = ap.parse_args(argv)
    print("| track | drive | TUM (s) | TUM's scheme, hybridlap's axles | exact corners | "
          "+ exact loads | hybridlap QSS |")
    print("|---|---|---|---|---|---|---|")
    for name in a.tracks:
        for topo in ("RWD", "AWD"):
            hits = sorted(a.cache.glob(f"tum-*-{name}-{a.step:g}-{a.cog:g}-{topo}.json"))
            if not hits:
                print(f"| {name} | {topo} | not in the cache | | | | |")
                continue
            t = json.loads(hits[-1].read_text())
            kappa, ds = np.asarray(t["kappa"]), float(t["stepsize"])
            veh = tl.hybridlap_vehicle(a.cog, topo)
            tt = t["lap_time"]
            laps = [tum_scheme(veh, kappa, ds), tum_scheme(veh, kappa, ds, grid=False),
                    tum_scheme(veh, kappa, ds, grid=False, explicit_loads=False)]
            s = np.arange(kappa.size) * ds
            tr = Track.from_curvature(s, kappa, 5.0, 5.0, closed=True, name=name,
                                      length=t["length"])
            laps.append(qss.solve(veh, tr).lap_time)
            cells = " | ".join(f"{x:.3f} ({100 * (x / tt - 1):+.3f} %)" for x in laps)
            print(f"| {name} | {topo} | {tt:.3f} | {cells} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
