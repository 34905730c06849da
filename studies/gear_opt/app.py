"""The gear study's command line: ``python -m studies.gear_opt`` / ``hybridlap gear-opt``."""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

import hybridlap
from hybridlap import InputError
from hybridlap.options import STUDY_RUN_FILES, add_force, positive_number, prepare_out
from hybridlap.options import Parser as _Parser
from hybridlap.options import UsageError as _UsageError
from hybridlap.progress import Progress
from hybridlap.provenance import write_run_json

from .config import (
    DEFAULT_FD_RANGE,
    DEFAULT_JOBS,
    DEFAULT_MR_RANGE,
    DEFAULT_OUT,
    DEFAULT_TRACKS,
    FIGURES,
    GRID_COLUMNS,
    MAX_RANGE_POINTS,
    OCP_DS_LIMITS,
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
    REPORT,
    TABLES,
)
from .figures import (
    fig_circuits,
    fig_ggv,
    fig_lap_time_vs,
    fig_map,
    fig_racing_line,
    fig_speed_traces,
    fig_torque,
    fig_traction,
)
from .report import _f, findings, report_md
from .study import OCPCase, OCPRunner, Study, _count, geared, load_circuit, n_laps, run
from .tables import (
    GAIN_COLUMNS,
    LT_COG_HEIGHT,
    LT_COLUMNS,
    OPTIMUM_COLUMNS,
    RACING_COLUMNS,
    TRAJECTORY_COLUMNS,
    _lap_or_status,
    _write_csv,
    gain_rows,
    grid_rows,
    load_transfer_rows,
    optimum_rows,
    racing_line_files,
    racing_rows,
    trajectory_rows,
)


def parse_range(text: str) -> np.ndarray:
    """Parse a ratio range ``START:STOP:NUM`` (or a single value ``V``).

    Parameters
    ----------
    text : str
        ``"1:30:30"``: 30 values from 1 to 30 inclusive (``numpy.linspace``); ``"2"``:
        the single value 2. Ratios are dimensionless and must be > 0.

    Returns
    -------
    ndarray
        The ratios (-), increasing.

    Raises
    ------
    argparse.ArgumentTypeError
        On a malformed, empty, decreasing or non-positive range.
    """
    parts = text.split(":")
    if len(parts) not in (1, 3):
        raise argparse.ArgumentTypeError(
            f"expected START:STOP:NUM (e.g. 1:30:30) or one value, got {text!r}")
    try:
        start = float(parts[0])
        stop = float(parts[1]) if len(parts) == 3 else start
        num = int(parts[2]) if len(parts) == 3 else 1
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected numbers START:STOP:NUM with an integer NUM, got {text!r}") from None
    if not (math.isfinite(start) and math.isfinite(stop)) or start <= 0 or stop <= 0:
        raise argparse.ArgumentTypeError(f"ratios must be finite and > 0, got {text!r}")
    if num < 1:
        raise argparse.ArgumentTypeError(f"empty range {text!r}: NUM must be >= 1")
    if num > MAX_RANGE_POINTS:
        raise argparse.ArgumentTypeError(
            f"range {text!r} has {num:,} values; expected NUM <= {MAX_RANGE_POINTS:,} per "
            "ratio (refine around an optimum instead: the study refines its grid's best)")
    if stop < start or (num == 1 and stop != start) or (num > 1 and stop == start):
        raise argparse.ArgumentTypeError(
            f"empty range {text!r}: expected START < STOP with NUM >= 2 "
            f"(or START = STOP with NUM = 1)")
    return np.linspace(start, stop, num)


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of ``python -m studies.gear_opt``."""
    p = _Parser(prog=PROG, description=__doc__.split("\n\n")[0],
                formatter_class=argparse.RawDescriptionHelpFormatter,
                epilog="Ranges: START:STOP:NUM gives NUM values from START to STOP, both "
                       "included (numpy.linspace); a single value V fixes the ratio.")
    p.add_argument("--vehicle", default="paper", metavar="NAME|PATH",
                   help="bundled vehicle name or TOML file (default: paper)")
    p.add_argument("--track", action="append", default=None, metavar="NAME|PATH",
                   help="circuit (repeatable); the first carries Figures 14-17. Default: "
                        + ", ".join(DEFAULT_TRACKS) + " (--quick: "
                        + ", ".join(QUICK_TRACKS) + ")")
    p.add_argument("--out", default=DEFAULT_OUT, metavar="DIR",
                   help=f"output folder (default: {DEFAULT_OUT}/)")
    p.add_argument("--fd-range", type=parse_range, default=None, metavar="START:STOP:NUM",
                   help=f"final drive grid (-), default {DEFAULT_FD_RANGE} "
                        f"(--quick: {QUICK_FD_RANGE})")
    p.add_argument("--mr-range", type=parse_range, default=None, metavar="START:STOP:NUM",
                   help=f"motor reduction grid (-), default {DEFAULT_MR_RANGE} "
                        f"(--quick: {QUICK_MR_RANGE})")
    p.add_argument("--ds", type=positive_number, default=None, metavar="M",
                   help="resample every circuit to this spacing (m); default: as loaded")
    p.add_argument("--quick", action="store_true",
                   help="coarse grid and fewer circuits; the OCP on the main circuit only, "
                        f"at {QUICK_OCP_DS:g} m (for CI)")
    p.add_argument("--no-ocp", action="store_true",
                   help="skip the OCP (joint optimum and racing line)")
    p.add_argument("--ocp-ds", type=positive_number, default=None, metavar="M",
                   help=f"OCP mesh spacing (m) on every circuit; default: length / "
                        f"{OCP_TARGET_POINTS} clipped to {OCP_DS_LIMITS[0]:g}-"
                        f"{OCP_DS_LIMITS[1]:g} m (--quick: {QUICK_OCP_DS:g} m)")
    p.add_argument("--jobs", type=_count, default=DEFAULT_JOBS, metavar="N",
                   help=f"worker processes for the OCP solves (default {DEFAULT_JOBS}; 1: "
                        "in this process, after the figures)")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no summary")
    add_force(p)
    return p


def write_all(study: Study, out: Path,
              ocp_collect: Callable[[], list[OCPCase]] | None = None) -> dict[str, Path]:
    """Write every figure, table and the report; return their paths by key.

    Parameters
    ----------
    study : Study
        The computed study.
    out : Path
        Output folder (created).
    ocp_collect : callable, optional
        Returns the OCP cases (:meth:`OCPRunner.collect`); called after the QSS figures,
        so that the OCP workers run meanwhile. Default: ``study.ocp`` as it is.
    """
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    veh, track = study.vehicle, study.main
    paths = {k: out / v for k, v in {**FIGURES, **TABLES, "report": REPORT}.items()}
    opt = study.case(track, "paper").optimum
    fd_star = opt.final_drive if opt.success else veh.driveline.final_drive
    mr_star = opt.motor_ratio if opt.success else veh.driveline.motor_ratio
    mr_p = PAPER_OPTIMUM[1]
    traces14 = fig_speed_traces(
        paths["fig14"], veh, track, [(fd, mr_p) for fd in PAPER_FINAL_DRIVES],
        lambda fd, mr: f"final drive {fd:g}",
        f"Figure 14: {track.name}, paper start, motor reduction {mr_p:g}")
    traces15 = fig_speed_traces(
        paths["fig15"], veh, track, [(fd_star, mr) for mr in PAPER_MOTOR_RATIOS],
        lambda fd, mr: f"motor reduction {mr:g}",
        f"Figure 15: {track.name}, paper start, final drive {fd_star:.3g} (our optimum)")
    curves16 = fig_lap_time_vs(paths["fig16"], study, "fd")
    fig_lap_time_vs(paths["fig17"], study, "mr")
    fig_map(paths["map"], study)
    fig_circuits(paths["circuits"], study)
    fig_traction(paths["traction"], veh, [(fd_star, mr_star, "our optimum"),
                                          (*PAPER_OPTIMUM, "paper's optimum")])
    fig_ggv(paths["ggv"], geared(veh, fd_star, mr_star),
            f"{veh.name} at FD {fd_star:.3g}, MR {mr_star:.3g}")
    fig_torque(paths["torque"], veh)
    wait = 0.0
    if ocp_collect is not None:
        t1 = time.perf_counter()
        study.ocp = ocp_collect()
        wait = time.perf_counter() - t1
    _write_csv(paths["grid"], GRID_COLUMNS, grid_rows(study))
    _write_csv(paths["optimum"], OPTIMUM_COLUMNS, optimum_rows(study))
    _write_csv(paths["gain"], GAIN_COLUMNS, gain_rows(study))
    if study.ocp:
        paths["racing_line"] = out / OCP_TABLES["racing_line"]
        _write_csv(paths["racing_line"], RACING_COLUMNS, racing_rows(study))
        for oc in study.ocp:
            fig, traj = racing_line_files(oc)
            paths[f"racing_line:{oc.track.name}"] = out / fig
            fig_racing_line(out / fig, veh, oc)
            if oc.line is not None:
                paths[f"trajectory:{oc.track.name}"] = out / traj
                _write_csv(out / traj, TRAJECTORY_COLUMNS, trajectory_rows(oc.line))
    study.timings["outputs_s"] = time.perf_counter() - t0 - wait
    lt = load_transfer_rows(study)
    paths["load_transfer"] = out / LT_TABLE
    _write_csv(paths["load_transfer"], LT_COLUMNS, lt)
    facts = findings(study, traces14, traces15, curves16)
    paths["report"].write_text(report_md(study, facts) + _load_transfer_section(lt),
                               encoding="utf-8")
    return paths


#: the load-transfer side-by-side table, relative to ``--out``
LT_TABLE = "load_transfer.csv"


def _load_transfer_section(rows: Sequence[tuple[Any, ...]]) -> str:
    """Return the report's section on the optimum and gain with and without load transfer."""
    def f(x: Any, spec: str) -> str:
        try:
            v = float(x)
        except (TypeError, ValueError):
            return "-"
        return format(v, spec) if math.isfinite(v) else "-"

    lines = ["", "## With and without load transfer", "",
             "The QSS optimum of each circuit in its own mode, for the point mass of this "
             "study and for the same car with quasi-steady load transfer (centre of gravity "
             f"{LT_COG_HEIGHT:g} m high, rear drive, an ellipse per axle; "
             "`hybridlap.axles.with_load_transfer`). Table: `load_transfer.csv`.", "",
             "| circuit | mode | model | hybrid FD | hybrid MR | hybrid lap (s) | "
             "engine-only FD | engine-only lap (s) | hybrid gain (%) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for c, m, model, hfd, hmr, ht, efd, et, g in rows:
        lines.append(f"| {c} | {m} | {model} | {f(hfd, '.3f')} | {f(hmr, '.3f')} | "
                     f"{f(ht, '.3f')} | {f(efd, '.3f')} | {f(et, '.3f')} | {f(g, '.2f')} |")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the gear-ratio study; return the exit status (0 ok, 2 bad arguments).

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments (default: ``sys.argv[1:]``); see ``--help``.
    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        prepare_out(args.out, args.force, STUDY_RUN_FILES, create=False)
        fds = args.fd_range if args.fd_range is not None else parse_range(
            QUICK_FD_RANGE if args.quick else DEFAULT_FD_RANGE)
        mrs = args.mr_range if args.mr_range is not None else parse_range(
            QUICK_MR_RANGE if args.quick else DEFAULT_MR_RANGE)
        names = args.track or list(QUICK_TRACKS if args.quick else DEFAULT_TRACKS)
        veh = hybridlap.load_vehicle(args.vehicle)
        tracks = [load_circuit(n, ds=args.ds) for n in names]
    except (_UsageError, InputError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    runner = None if args.no_ocp else OCPRunner(veh, tracks[0].name, jobs=args.jobs,
                                                quick=args.quick, ds=args.ocp_ds,
                                                quiet=args.quiet)
    bar = Progress(total=n_laps(veh, tracks, fds, mrs), unit="lap", desc="gear sweeps",
                   enabled=not args.quiet)
    try:
        try:
            study = run(veh, tracks, fds, mrs, quick=args.quick, progress=bar.update,
                        on_case=runner)
        except InputError as exc:  # no gearing in the ranges moves the car
            bar.close()
            print(f"{PROG}: error: {exc}", file=sys.stderr)
            return 2
        finally:
            bar.close()
        if runner is not None:
            runner.start()  # the workers solve while the figures are drawn
        study.timings["start"] = t0
        study.ocp_off = "--no-ocp" if runner is None else "; ".join(
            f"`{name}`: {why}" for name, why in runner.skipped)

        def collect() -> list[OCPCase]:
            res = runner.collect() if runner is not None else []
            if runner is not None:
                study.timings["ocp_s"] = time.perf_counter() - runner.t0
            return res

        try:
            paths = write_all(study, Path(args.out), ocp_collect=collect)
            paths["run"] = write_run_json(args.out, PROG, args, study.cars,
                                          {"tracks": [t.name for t in study.tracks]})
        except OSError as exc:
            print(f"{PROG}: error: cannot write to {args.out}: {exc.strerror or exc}",
                  file=sys.stderr)
            return 2
    finally:
        if runner is not None:
            runner.close()
    study.timings["total_s"] = time.perf_counter() - t0
    if not args.quiet:
        for c in study.cases:
            o = c.optimum
            if o.success:
                mr = f"motor reduction {o.motor_ratio:6.3f}" if veh.motor is not None \
                    else "no motor"
                print(f"{c.track.name:>20} {c.mode:>8}: final drive {o.final_drive:7.3f}, "
                      f"{mr}, lap {o.lap_time:8.3f} s "
                      f"({o.method}{', ' + o.at_bound if o.at_bound else ''})")
            else:
                print(f"{c.track.name:>20} {c.mode:>8}: no feasible gearing")
        for oc in study.ocp:
            label, res = oc.joint
            g = oc.gain[1]
            if res is not None and res.success:
                print(f"{oc.track.name:>20} {'ocp':>8}: final drive "
                      f"{res.params['final_drive']:7.3f}, motor reduction "
                      f"{res.params['motor_ratio']:6.3f}, lap {res.lap_time:8.3f} s "
                      f"(joint, width; racing-line gain {_f(g, '.1f')} %)")
            else:
                print(f"{oc.track.name:>20} {'ocp':>8}: {_lap_or_status(res)}")
        print(f"wrote {len(paths)} files to {args.out} in {study.timings['total_s']:.1f} s "
              f"(main figure: {paths['map']})")
    return 0
