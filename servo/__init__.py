"""The paper's multi-input integral servo (equations 1-8), in closed loop on a lap.

* :mod:`hybridlap.chassis`: the single-track plant and its linearization (eqs. 1-4);
* :mod:`servo.lqi`: the augmented system of eq. 8, controllability, LQI gains from the
  Riccati equation, scheduled by speed;
* :mod:`servo.allocation`: the longitudinal force split to ``T_e``, ``T_m``, ``F_b``;
* :mod:`servo.reference`: the reference ``r = (x_dot_des, y_des, psi_des)`` (eq. 5) from
  a QSS or OCP :class:`hybridlap.LapResult`, checked against the car;
* :mod:`servo.simulate`: the closed-loop lap with ``scipy.integrate.solve_ivp``.
"""

if __name__ != "hybridlap.servo":  # pragma: no cover - ``import servo`` from a checkout
    import importlib as _importlib
    import sys as _sys
    import warnings as _warnings

    _warnings.warn("'import servo' is deprecated (removed in 0.3); use "
                   "'from hybridlap import servo'", DeprecationWarning, stacklevel=2)
    _sys.modules[__name__] = _importlib.import_module("hybridlap.servo")
else:
    from .allocation import SPLITS, Allocation, allocate, axle_capacity
    from .lqi import (
                      Controllability,
                      DesignPoint,
                      GainSchedule,
                      Weights,
                      augment,
                      controllability,
                      design_point,
    )
    from .reference import (
                            PLANNING_MODELS,
                            Reference,
                            check_reference,
                            planning_vehicle,
                            reference_from_result,
    )
    from .simulate import SERVO_CHANNELS, ClosedLoop, ServoOptions, ServoResult, simulate

    __all__ = ["PLANNING_MODELS", "SERVO_CHANNELS", "SPLITS", "Allocation", "ClosedLoop",
               "Controllability",
               "DesignPoint", "GainSchedule", "Reference", "ServoOptions", "ServoResult",
               "Weights", "allocate", "augment", "axle_capacity", "check_reference",
               "controllability", "design_point", "planning_vehicle",
               "reference_from_result", "simulate"]
