"""The ``hybridlap`` command line: the top layer, over the studies, the engine and the solvers."""

from .app import main

__all__ = ["main"]
