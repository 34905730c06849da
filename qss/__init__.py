"""Quasi-steady-state lap-time solver. Imports :mod:`hybridlap`, never :mod:`ocp`."""

from .solver import START_MODES, ggv, qss_top_speed, solve, sweep

__all__ = ["START_MODES", "ggv", "qss_top_speed", "solve", "sweep"]
