"""Minimum-lap-time optimal control (CasADi direct collocation, Ipopt).

The model (:mod:`ocp.model`) is built from :mod:`hybridlap.physics`; the transcription
(:mod:`ocp.transcription`) and the solver options are separate objects. Built problems
are kept by :class:`ProblemCache` (:data:`PROBLEMS`); :class:`Strategy` runs the start,
stages and recovery; :func:`solve` is the call.
"""

if __name__ != "hybridlap.ocp":  # pragma: no cover - ``import ocp`` from a checkout
    import importlib as _importlib
    import sys as _sys
    import warnings as _warnings

    _warnings.warn("'import ocp' is deprecated (removed in 0.3); use "
                   "'from hybridlap import ocp'", DeprecationWarning, stacklevel=2)
    _sys.modules[__name__] = _importlib.import_module("hybridlap.ocp")
else:
    from hybridlap.params import RATIO_PATHS

    from .cache import PROBLEMS, ProblemCache, ProblemKey
    from .problem import OCPProblem, SolverOptions
    from .solver import DEFAULT_BOUNDS, get_problem, solve
    from .strategy import Request, Strategy
    from .transcription import METHODS, Radau, Trapezoidal, make_transcription

    __all__ = ["DEFAULT_BOUNDS", "METHODS", "OCPProblem", "PROBLEMS", "ProblemCache",
               "ProblemKey", "RATIO_PATHS", "Radau", "Request", "SolverOptions", "Strategy",
               "Trapezoidal", "get_problem", "make_transcription", "solve"]
