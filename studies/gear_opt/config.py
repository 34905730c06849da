"""Constants of the gear study: default ranges, circuits, file names, OCP settings."""

from __future__ import annotations

PROG = "python -m studies.gear_opt"


#: circuits of the default run: closed circuits of rising speed range, and the 75 m
#: acceleration run (from standing). The first one carries the paper's figures.
DEFAULT_TRACKS = ("paper_800m", "fsds_competition_1", "norisring", "acceleration_75m")


QUICK_TRACKS = ("paper_800m", "acceleration_75m")


DEFAULT_FD_RANGE = "1:30:30"  # the paper sweeps the final drive from 1 to 30


DEFAULT_MR_RANGE = "2:15:14"  # and the motor reduction over 2, 5, 15


QUICK_FD_RANGE = "1:30:8"


#: the most values a ratio range may have (1,000 x 1,000 gearings: about 10 min of QSS
#: per circuit and start on one core)
MAX_RANGE_POINTS = 1000


QUICK_MR_RANGE = "2:15:4"


DEFAULT_OUT = "results/gear_opt"


#: the values the paper plots (Figures 14 and 15) and its reported optimum
PAPER_FINAL_DRIVES = (1.0, 12.0, 30.0)


PAPER_MOTOR_RATIOS = (2.0, 5.0, 15.0)


PAPER_OPTIMUM = (12.0, 2.0)


#: files written, relative to ``--out``
FIGURES = {
    "fig14": "fig14_speed_vs_distance_final_drive.png",
    "fig15": "fig15_speed_vs_distance_motor_ratio.png",
    "fig16": "fig16_lap_time_vs_final_drive.png",
    "fig17": "fig17_lap_time_vs_motor_ratio.png",
    "map": "lap_time_map.png",
    "circuits": "optimum_by_circuit.png",
    "traction": "traction_diagram.png",
    "ggv": "ggv_envelope.png",
    "torque": "torque_curves.png",
}


TABLES = {"grid": "grid.csv", "optimum": "optimum.csv", "gain": "hybrid_gain.csv"}


REPORT = "report.md"


MAIN_FIGURE = FIGURES["map"]


GRID_COLUMNS = ("circuit", "mode", "final_drive", "motor_ratio", "lap_time_s", "success")


#: the OCP: files written when it runs (``{circuit}``: the circuit's name)
OCP_TABLES = {"racing_line": "racing_line.csv"}


RACING_LINE_FIGURE = "racing_line_{circuit}.png"


RACING_LINE_TRAJECTORY = "racing_line_{circuit}.csv"


#: the ratios the joint OCP frees
OCP_FREE = ("driveline.final_drive", "driveline.motor_ratio")


#: OCP mesh: about this many points per circuit, spacing clipped to OCP_DS_LIMITS (m)
OCP_TARGET_POINTS = 200


OCP_DS_LIMITS = (2.0, 10.0)


QUICK_OCP_DS = 4.0


#: caps on each Ipopt call (iterations, CPU time in s, so that a loaded machine does not
#: fail a solve an idle one finishes): a solve that hits one is reported
#: as failed with Ipopt's status, so a hard case cannot hold the study up
OCP_MAX_ITER = 500


OCP_MAX_CPU_S = 60.0


DEFAULT_JOBS = 2
