"""Allocation of the longitudinal force demand to engine, motor and brake.

The controller asks for one total longitudinal wheel force ``F_x`` (and a steer); this
module turns it into the paper's inputs ``(T_e, T_m, F_b)``. The rule:

**Limits first.** The tyres keep priority for the lateral force the car needs now: from
the current slip angles, the linear lateral demand ``|c a|`` of each axle leaves a
longitudinal capacity ``mu_x Fz_axle sqrt(1 - (|c a| / (mu_y Fz_axle))^2)`` (the friction
ellipse, :func:`hybridlap.axles.axle_fx_capacity`). The axle loads and the shares come
from the axle model (:mod:`hybridlap.axles`: longitudinal load transfer, the driven axle,
the brake balance), so

* the largest drive force is ``min(F_e,max + F_m,max, driven axles' capacity / share)``
  (the rear capacity for a rear-driven car), faded to 0 over the last 0.5 % below the
  motor's mechanical speed limit (the motor has no clutch;
  :meth:`hybridlap.chassis.SingleTrack.governor`);
* the largest braking force keeps both axles in their ellipse with the brake balance
  ``w_f``: ``min(front capacity / w_f, rear capacity / (1 - w_f))``.

``F_x`` is clipped to these limits; the result says which one bound.

**Drive (F_x > 0).** Both sources get the same fraction ``lam`` of their full-load
envelope at the current speed and gear, ``F_e = lam F_e,max(v)``,
``F_m = lam F_m,max(v)`` (the split the QSS channels report), so each stays inside
its envelope and neither is idle while the other is at full load. ``split`` can
instead give priority to the engine or to the motor (fill one, then the other).
Torques are ``T_e = F_e / k_e`` (crank, in the gear in use; ``T_e >= 0``: the one-way
clutch means the engine never brakes) and ``T_m = F_m / k_m``.

**Braking (F_x < 0).** Regeneration first: the motor (if regeneration is enabled)
takes up to the rear axle's share of the braking, within its regeneration
envelope; the friction brake ``F_b >= 0`` supplies the rest. With the plant's brake
blending (:mod:`hybridlap.chassis`) this keeps the total braking in proportion to the
axle loads. The engine gives zero torque.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hybridlap import axles
from hybridlap.chassis import SingleTrack
from hybridlap.errors import InputError

_AX = axles.backend("python")

SPLITS = ("proportional", "engine_first", "motor_first")


@dataclass(frozen=True)
class Allocation:
    """One allocation (SI units).

    Attributes
    ----------
    t_e, t_m, f_b : float
        Engine crank torque (N*m, >= 0), motor shaft torque (N*m, < 0 regenerates),
        friction brake force at the wheels (N, >= 0).
    f_x : float
        Longitudinal wheel force allocated (N), the demand clipped to the limits.
    f_max, f_min : float
        The drive and braking limits that applied (N; ``f_min <= 0``).
    limited : int
        +1 if the demand was cut at ``f_max``, -1 at ``f_min``, 0 if met.
    """

    t_e: float
    t_m: float
    f_b: float
    f_x: float
    f_max: float
    f_min: float
    limited: int


def axle_capacity(fz_axle: float, fy_demand: float, mu_x: float, mu_y: float,
                  use: float = 1.0) -> float:
    """Longitudinal force left on an axle (N) after its lateral demand ``fy_demand`` (N).

    ``use * mu_x Fz sqrt(1 - (Fy / (use mu_y Fz))^2)``, 0 beyond the limit: the axle
    ellipse of :func:`hybridlap.axles.axle_fx_capacity` with potentials
    ``use mu Fz``.

    Parameters
    ----------
    fz_axle : float
        Normal load on the axle (N).
    fy_demand : float
        Lateral force the axle must give (N).
    mu_x, mu_y : float
        Longitudinal and lateral friction coefficients (-).
    use : float
        Fraction of the friction ellipse that may be used (-).
    """
    return _AX.axle_fx_capacity(fy_demand, use * mu_x * fz_axle, use * mu_y * fz_axle) \
        if fz_axle > 0 else 0.0


def allocate(model: SingleTrack, vx: float, f_x: float, cap_front: float = math.inf,
             cap_rear: float = math.inf, split: str = "proportional",
             ax: float | None = None) -> Allocation:
    """Allocate a longitudinal force demand to ``(T_e, T_m, F_b)``.

    Parameters
    ----------
    model : SingleTrack
        The car (envelopes, gains, axle load shares).
    vx : float
        Speed (m/s).
    f_x : float
        Demanded total longitudinal wheel force (N); < 0 brakes.
    cap_front, cap_rear : float
        Longitudinal capacity left on each axle (N), from :func:`axle_capacity`.
    split : {"proportional", "engine_first", "motor_first"}
        Drive split rule (see the module docstring).
    ax : float, optional
        Acceleration (m/s^2) at which the axle loads set the drive and brake shares
        (:mod:`hybridlap.axles`); default the one the demand gives.

    Returns
    -------
    Allocation
    """
    if split not in SPLITS:
        raise InputError(f"unknown split {split!r}; expected one of {SPLITS}", where="split")
    fe_max, ke, fm_max, fr_max, res, _ = model._lookup(vx)
    if ax is None:
        ax = (f_x - res) / model.m
    wdf, wbf = 0.0, model.brake_front_share(vx, ax)  # rear drive (the plant's)
    f_hi = (fe_max + fm_max) * model.governor(vx)
    if wdf > 1e-12:
        f_hi = min(f_hi, cap_front / wdf)
    if wdf < 1.0 - 1e-12:
        f_hi = min(f_hi, cap_rear / (1.0 - wdf))
    f_lo = -math.inf
    if wbf > 1e-12:
        f_lo = max(f_lo, -cap_front / wbf)
    if wbf < 1.0 - 1e-12:
        f_lo = max(f_lo, -cap_rear / (1.0 - wbf))
    limited = 0
    if f_x > f_hi:
        f, limited = f_hi, 1
    elif f_x < f_lo:
        f, limited = f_lo, -1
    else:
        f = f_x
    t_e = t_m = f_b = 0.0
    if f > 0.0:
        tot = fe_max + fm_max
        if split == "proportional":
            lam = f / tot
            f_e, f_m = lam * fe_max, lam * fm_max
        elif split == "engine_first":
            f_e = min(f, fe_max)
            f_m = f - f_e
        else:
            f_m = min(f, fm_max)
            f_e = f - f_m
        t_e = f_e / ke if ke > 0 else 0.0
        t_m = f_m / model.k_motor_drive
    elif f < 0.0:
        brake = -f
        regen = min(fr_max, (1.0 - wbf) * brake)
        t_m = -regen / model.k_motor_regen
        f_b = brake - regen
    return Allocation(t_e, t_m, f_b, f, f_hi, f_lo, limited)
