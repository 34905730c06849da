"""The paper's servo in closed loop on the OCP reference lap.

``python -m studies.servo`` (or ``hybridlap servo``); :mod:`.app` holds the study.
"""

if __name__ != "hybridlap.studies.servo":  # ``python -m studies.servo`` from a checkout
    import importlib as _importlib
    import sys as _sys

    _sys.modules[__name__] = _importlib.import_module("hybridlap.studies.servo")
else:
    from .app import (  # noqa: F401
        DEFAULT_OUT,
        PROG,
        REFERENCES,
        build_parser,
        main,
        plot_friction,
        plot_inputs,
        plot_path,
        plot_tracking,
        reference_lap,
        run,
        write_csv,
        write_report,
    )
