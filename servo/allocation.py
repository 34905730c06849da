"""Allocation of the longitudinal force demand to engine, motor and brake.

The controller asks for one total longitudinal wheel force ``F_x`` (and a steer); this
module turns it into the paper's inputs ``(T_e, T_m, F_b)``. The rule:

**Limits first.** The tyres keep priority for the lateral force the car needs now: from
the current slip angles, the linear lateral demand ``|c a|`` of each axle leaves a
longitudinal capacity ``mu_x Fz_axle sqrt(1 - (|c a| / (mu_y Fz_axle))^2)`` (the friction
ellipse). Drive is rear-wheel only, so

* the largest drive force is ``min(F_e,max + F_m,max, rear capacity)``, faded to 0
  over the last 0.5 % below the motor's mechanical speed limit (the motor has no
  clutch; :meth:`hybridlap.chassis.SingleTrack.governor`);
* the largest braking force keeps both axles in their ellipse with the load-
  proportional split: ``min(front capacity / w_f, rear capacity / w_r)``.

``F_x`` is clipped to these limits; the result says which one bound.

**Drive (F_x > 0).** Both sources get the same fraction ``lam`` of their full-load
envelope at the current speed and gear, ``F_e = lam F_e,max(v)``,
``F_m = lam F_m,max(v)`` (the split the QSS channels report), so each stays inside
its envelope and neither is idle while the other is at full load. ``split`` can
instead give priority to the engine or to the motor (fill one, then the other).
Torques are ``T_e = F_e / k_e`` (crank, in the gear in use; ``T_e >= 0``: the one-way
clutch means the engine never brakes) and ``T_m = F_m / k_m``.

**Braking (F_x < 0).** Regeneration first: the motor (if regeneration is enabled)
takes up to the rear axle's load share of the braking, within its regeneration
envelope; the friction brake ``F_b >= 0`` supplies the rest. With the plant's brake
blending (:mod:`hybridlap.chassis`) this keeps the total braking in proportion to the
axle loads. The engine gives zero torque.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hybridlap.chassis import SingleTrack
from hybridlap.errors import InputError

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

    ``use * mu_x Fz sqrt(1 - (Fy / (use mu_y Fz))^2)``, 0 beyond the limit.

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
    cy = use * mu_y * fz_axle
    q = 1.0 - (fy_demand / cy) ** 2 if cy > 0 else 0.0
    return use * mu_x * fz_axle * math.sqrt(q) if q > 0 else 0.0


def allocate(model: SingleTrack, vx: float, f_x: float, cap_front: float = math.inf,
             cap_rear: float = math.inf, split: str = "proportional") -> Allocation:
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

    Returns
    -------
    Allocation
    """
    if split not in SPLITS:
        raise InputError(f"unknown split {split!r}; expected one of {SPLITS}", where="split")
    fe_max, ke, fm_max, fr_max, _, _ = model._lookup(vx)
    f_hi = min((fe_max + fm_max) * model.governor(vx), cap_rear)
    f_lo = -min(cap_front / model.wf, cap_rear / model.wr)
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
        regen = min(fr_max, model.wr * brake)
        t_m = -regen / model.k_motor_regen
        f_b = brake - regen
    return Allocation(t_e, t_m, f_b, f, f_hi, f_lo, limited)
