"""Lap time against an energy budget: the OCP against rule-based torque splits.

``python -m studies.energy`` (or ``hybridlap energy``); :mod:`.app` holds the study.
"""

if __name__ != "hybridlap.studies.energy":  # ``python -m studies.energy`` from a checkout
    import importlib as _importlib
    import sys as _sys

    _sys.modules[__name__] = _importlib.import_module("hybridlap.studies.energy")
else:
    from .app import (  # noqa: F401
        COLORS,
        CSV_COLUMNS,
        DEFAULT_OCP_DS,
        DEFAULT_OUT,
        DEFAULT_TRACK,
        FIGURES,
        LABELS,
        PROG,
        QUICK_OCP_DS,
        REPORT,
        STRATEGY_ORDER,
        TABLES,
        Row,
        Study,
        build_parser,
        default_budgets,
        main,
        plot_curve,
        plot_map,
        plot_speed,
        qss_optimal_gearing,
        run,
        without_motor,
        write_all,
        write_csv,
        write_report,
    )
