"""Quasi-steady-state lap-time solver. Imports :mod:`hybridlap`, never :mod:`ocp`."""

if __name__ != "hybridlap.qss":  # pragma: no cover - ``import qss`` from a checkout
    import importlib as _importlib
    import sys as _sys
    import warnings as _warnings

    _warnings.warn("'import qss' is deprecated (removed in 0.3); use "
                   "'from hybridlap import qss'", DeprecationWarning, stacklevel=2)
    _sys.modules[__name__] = _importlib.import_module("hybridlap.qss")
else:
    from .optimize import RatioOptimum, optimize_ratios
    from .solver import START_MODES, ggv, qss_top_speed, solve, start_lap, sweep

    __all__ = ["START_MODES", "RatioOptimum", "ggv", "optimize_ratios", "qss_top_speed",
               "solve", "start_lap", "sweep"]
