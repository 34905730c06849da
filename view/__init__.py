"""``hybridlap view``: an interactive, self-contained HTML page of laps (plotly).

Layer: above the solvers (it reads results folders and may solve a lap on the spot with
:mod:`hybridlap.qss` or :mod:`hybridlap.ocp`), below the command line.

::

    from hybridlap import view
    run = view.load_run("out/qss")                    # a qss/ocp --out folder
    v = view.load("qss:paper@paper_800m")             # or solve one now
    view.page([run, *v.runs], "lap.html")
"""

from .page import (
    channels_figure,
    delta_map_figure,
    ggv_figure,
    grid_figure,
    map_figure,
    page,
    runs_table,
    time_delta,
)
from .runs import (
    Grid,
    Run,
    View,
    load,
    load_batch,
    load_run,
    load_study,
    parse_spot,
    run_from_result,
    solve_run,
)

__all__ = ["Grid", "Run", "View", "channels_figure", "delta_map_figure", "ggv_figure",
           "grid_figure", "load", "load_batch", "load_run", "load_study", "map_figure",
           "page", "parse_spot", "run_from_result", "runs_table", "solve_run",
           "time_delta"]
