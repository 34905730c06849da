"""Minimum-lap-time optimal control (CasADi direct collocation, Ipopt).

The model (:mod:`ocp.model`) is built from :mod:`hybridlap.physics`; the transcription
(:mod:`ocp.transcription`) and the solver options are separate objects.
"""

from .problem import RATIO_PATHS, OCPProblem, SolverOptions
from .solver import DEFAULT_BOUNDS, get_problem, solve
from .transcription import METHODS, Radau, Trapezoidal, make_transcription

__all__ = ["DEFAULT_BOUNDS", "METHODS", "OCPProblem", "RATIO_PATHS", "Radau", "SolverOptions",
           "Trapezoidal", "get_problem", "make_transcription", "solve"]
