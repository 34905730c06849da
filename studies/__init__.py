"""The studies: the paper's gear study, validation, energy and servo (``hybridlap.studies``).

Layer: above the engine and the solvers, below the command line. Each study is a package
with ``main(argv)`` in its ``app`` module, run as ``python -m studies.NAME`` from a checkout
or ``hybridlap NAME`` anywhere.
"""

if __name__ != "hybridlap.studies":  # ``python -m studies.NAME`` from a checkout
    import importlib as _importlib
    import sys as _sys

    _sys.modules[__name__] = _importlib.import_module("hybridlap.studies")
