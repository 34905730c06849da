"""The QSS inner loops, compiled with numba (``cache=True``: compiled once per machine).

The kernels only interpolate tables that :mod:`hybridlap.physics` built, so the physics
stays written once. ``forward.py_func`` and ``backward.py_func`` are the same loops in
plain Python, the reference the benchmark times against.

Integration: Heun's method on ``d(v^2)/ds = 2 a(v, kappa)``, each step capped at the
next point's speed limit (cornering speed and straight-line top speed), so a step can
never jump past a hard rev or speed limit.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# consts layout: m, g, a_lift, d_drag, crr, mu_x, mu_y
# powertrain layout: fd, mr, du, dw, r, eta


@njit(cache=True)
def _lerp(tab: np.ndarray, step: float, q: float) -> float:
    """Uniform-grid linear interpolation from 0, zero beyond the table."""
    if q <= 0.0:
        return tab[0]
    f = q / step
    i = int(f)
    if i >= tab.shape[0] - 1:
        return 0.0
    w = f - i
    return tab[i] * (1.0 - w) + tab[i + 1] * w


@njit(cache=True)
def drive_force(v: float, gtab: np.ndarray, htab: np.ndarray, pt: np.ndarray) -> float:
    """Full-load engine + motor force at the wheels (N)."""
    fd, mr, du, dw, r, eta = pt[0], pt[1], pt[2], pt[3], pt[4], pt[5]
    fe = fd * _lerp(gtab, du, v * fd)
    wm = v / r * mr * fd
    fm = _lerp(htab, dw, wm) * mr * fd * eta / r
    return fe + fm


@njit(cache=True)
def _accel(v: float, k: float, gtab: np.ndarray, htab: np.ndarray, pt: np.ndarray,
           c: np.ndarray) -> float:
    m, g, a, d, crr, mux, muy = c[0], c[1], c[2], c[3], c[4], c[5], c[6]
    v2 = v * v
    fz = m * g + a * v2
    fy = m * v2 * abs(k)
    q = fy / (muy * fz)
    rr = 1.0 - q * q
    tx = mux * fz * math.sqrt(rr) if rr > 0.0 else 0.0
    fdrv = drive_force(v, gtab, htab, pt)
    if fdrv > tx:
        fdrv = tx
    return (fdrv - d * v2 - crr * fz) / m


@njit(cache=True)
def _decel(v: float, k: float, c: np.ndarray) -> float:
    m, g, a, d, crr, mux, muy = c[0], c[1], c[2], c[3], c[4], c[5], c[6]
    v2 = v * v
    fz = m * g + a * v2
    fy = m * v2 * abs(k)
    q = fy / (muy * fz)
    rr = 1.0 - q * q
    tx = mux * fz * math.sqrt(rr) if rr > 0.0 else 0.0
    return (tx + d * v2 + crr * fz) / m


@njit(cache=True)
def forward(ds: np.ndarray, kappa: np.ndarray, vlim: np.ndarray, v0: float,
            gtab: np.ndarray, htab: np.ndarray, pt: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Full-throttle pass from ``v0`` (m/s) along ``len(ds)`` steps; returns v at points."""
    n = kappa.shape[0]
    v = np.empty(n)
    v[0] = min(v0, vlim[0])
    for i in range(n - 1):
        h = ds[i]
        a1 = _accel(v[i], kappa[i], gtab, htab, pt, c)
        q = v[i] * v[i] + 2.0 * h * a1
        vp = math.sqrt(q) if q > 0.0 else 0.0
        if vp > vlim[i + 1]:
            vp = vlim[i + 1]
        a2 = _accel(vp, kappa[i + 1], gtab, htab, pt, c)
        q = v[i] * v[i] + h * (a1 + a2)
        vn = math.sqrt(q) if q > 0.0 else 0.0
        if vn > vlim[i + 1]:
            vn = vlim[i + 1]
        v[i + 1] = vn
    return v


@njit(cache=True)
def backward(ds: np.ndarray, kappa: np.ndarray, vlim: np.ndarray, v_end: float,
             c: np.ndarray) -> np.ndarray:
    """Full-braking pass backwards from ``v_end`` (m/s); returns v at points."""
    n = kappa.shape[0]
    v = np.empty(n)
    v[n - 1] = min(v_end, vlim[n - 1])
    for i in range(n - 1, 0, -1):
        h = ds[i - 1]
        b1 = _decel(v[i], kappa[i], c)
        vp = math.sqrt(v[i] * v[i] + 2.0 * h * b1)
        if vp > vlim[i - 1]:
            vp = vlim[i - 1]
        b2 = _decel(vp, kappa[i - 1], c)
        vn = math.sqrt(v[i] * v[i] + h * (b1 + b2))
        if vn > vlim[i - 1]:
            vn = vlim[i - 1]
        v[i - 1] = vn
    return v


@njit(cache=True)
def top_speed(gtab: np.ndarray, htab: np.ndarray, pt: np.ndarray, c: np.ndarray,
              cap: float, dv: float) -> float:
    """Lowest speed where full-load drive no longer beats drag + rolling (m/s), <= cap."""
    m, g, a, d, crr = c[0], c[1], c[2], c[3], c[4]
    v = 0.0
    while v < cap:
        vn = min(v + dv, cap)
        net = drive_force(vn, gtab, htab, pt) - d * vn * vn - crr * (m * g + a * vn * vn)
        if net <= 0.0:
            lo, hi = v, vn
            for _ in range(50):
                mid = 0.5 * (lo + hi)
                nm = drive_force(mid, gtab, htab, pt) - d * mid * mid - crr * (
                    m * g + a * mid * mid)
                if nm > 0.0:
                    lo = mid
                else:
                    hi = mid
            return lo
        v = vn
    return cap


@njit(cache=True)
def lap(ds: np.ndarray, kappa: np.ndarray, vcorner: np.ndarray, v0: float, v_end: float,
        gtab: np.ndarray, htab: np.ndarray, pt: np.ndarray, c: np.ndarray,
        vtop: float) -> tuple[np.ndarray, float]:
    """One lap on an unrolled path: returns v at points and the lap time (s)."""
    n = kappa.shape[0]
    vlim = np.empty(n)
    for i in range(n):
        vlim[i] = min(vcorner[i], vtop)
    vf = forward(ds, kappa, vlim, v0, gtab, htab, pt, c)
    vb = backward(ds, kappa, vlim, v_end, c)
    v = np.minimum(vf, vb)
    t = 0.0
    for i in range(n - 1):
        t += 2.0 * ds[i] / (v[i] + v[i + 1])
    return v, t
