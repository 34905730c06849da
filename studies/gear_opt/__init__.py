"""The paper's gear-ratio study (its section 4), reproduced and extended with QSS and the OCP.

``python -m studies.gear_opt`` (or ``hybridlap gear-opt``) sweeps the final drive and the
motor reduction of the paper's hybrid on ``paper_800m`` and on circuits of other speed
ranges, refines the best grid point (:func:`hybridlap.qss.optimize_ratios`), compares the
hybrid with the same car without its motor and without its engine, solves the joint OCP
optimum on each closed circuit, and writes figures, CSV tables, ``report.md`` and
``run.json`` to ``results/gear_opt/``.

Modules: :mod:`.config` (ranges, circuits, file names), :mod:`.study` (the grids, the
optima, the OCP cases), :mod:`.tables`, :mod:`.figures`, :mod:`.report` and :mod:`.app`
(the command line).
"""

if __name__ != "hybridlap.studies.gear_opt":  # ``python -m studies.gear_opt`` from a checkout
    import importlib as _importlib
    import sys as _sys

    _sys.modules[__name__] = _importlib.import_module("hybridlap.studies.gear_opt")
else:
    from hybridlap.qss.optimize import RatioOptimum as Optimum  # noqa: F401
    from hybridlap.qss.optimize import optimize_ratios as refine  # noqa: F401

    from .app import (  # noqa: F401
        _Parser,
        _UsageError,
        build_parser,
        main,
        parse_range,
        write_all,
    )
    from .config import (  # noqa: F401
        DEFAULT_FD_RANGE,
        DEFAULT_JOBS,
        DEFAULT_MR_RANGE,
        DEFAULT_OUT,
        DEFAULT_TRACKS,
        FIGURES,
        GRID_COLUMNS,
        MAIN_FIGURE,
        MAX_RANGE_POINTS,
        OCP_DS_LIMITS,
        OCP_FREE,
        OCP_MAX_CPU_S,
        OCP_MAX_ITER,
        OCP_TABLES,
        OCP_TARGET_POINTS,
        PAPER_FINAL_DRIVES,
        PAPER_MOTOR_RATIOS,
        PAPER_OPTIMUM,
        PROG,
        QUICK_FD_RANGE,
        QUICK_MR_RANGE,
        QUICK_OCP_DS,
        QUICK_TRACKS,
        RACING_LINE_FIGURE,
        RACING_LINE_TRAJECTORY,
        REPORT,
        TABLES,
    )
    from .figures import (  # noqa: F401
        _fd_curve,
        _lap_label,
        _plots,
        fig_circuits,
        fig_ggv,
        fig_lap_time_vs,
        fig_map,
        fig_racing_line,
        fig_speed_traces,
        fig_torque,
        fig_traction,
    )
    from .report import (  # noqa: F401
        _f,
        _gear,
        _motor_section,
        _ocp_check,
        _ocp_section,
        _pct,
        _report_tail,
        _summary,
        _table,
        findings,
        report_md,
    )
    from .study import (  # noqa: F401
        EXTEND_FACTOR,
        SAME_LAP_REL,
        SINGLE_MOTOR_RATIO,
        START_FIXED,
        START_GRID,
        START_REFINED,
        Case,
        OCPCase,
        OCPRunner,
        Study,
        _best,
        _count,
        _failed,
        _ocp_options,
        _ocp_solve,
        extended_search,
        geared,
        gearing_limits,
        lap_time,
        launch,
        load_circuit,
        modes_for,
        motor_launch_share,
        n_laps,
        ocp_joint_job,
        ocp_spacing,
        ocp_zero_job,
        run,
        trace_stats,
        variants,
        without_engine,
        without_motor,
    )
    from .tables import (  # noqa: F401
        GAIN_COLUMNS,
        OPTIMUM_COLUMNS,
        RACING_COLUMNS,
        TRAJECTORY_COLUMNS,
        _at_bound,
        _gain,
        _it,
        _lap_or_status,
        _num,
        _runs_note,
        _safe,
        _solve_s,
        _write_csv,
        gain_rows,
        grid_rows,
        ocp_rows,
        optimum_rows,
        racing_line_files,
        racing_rows,
        trajectory_rows,
    )
