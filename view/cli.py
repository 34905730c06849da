"""``hybridlap view RUN [RUN ...]``: write the viewer page and open it in a browser."""

from __future__ import annotations

import argparse
import sys
import webbrowser
from collections.abc import Sequence
from pathlib import Path

from hybridlap.errors import InputError
from hybridlap.options import Parser, UsageError, parse_sets, positive_number

PROG = "hybridlap view"
DEFAULT_OUT = "view.html"

EPILOG = """\
RUN is one of:
  DIR                         a 'hybridlap qss --out DIR' or 'hybridlap ocp --out DIR'
                              folder (summary.json, channels.csv)
  DIR                         a study's folder, e.g. results/gear_opt (grid.csv: the
                              lap-time map; racing_line_<circuit>.csv: OCP laps)
  DIR  or  DIR#KEY            a 'hybridlap batch' folder (journal.sqlite): its lap-time
                              map; #KEY (a task key or a unique prefix, shown in the map's
                              hover) or #best also solves that task again from its inputs
  SOLVER:VEHICLE@TRACK[,K=V]  a lap solved now: qss:paper@paper_800m,
                              ocp:paper@skidpad, qss:paper@paper_800m,driveline.final_drive=12

The first lap is the reference of the time and speed differences.

examples:
  hybridlap view out/qss out/ocp
  hybridlap view qss:paper@paper_800m qss:paper@paper_800m,driveline.motor_ratio=3
  hybridlap view --vehicle paper --track skidpad --solver ocp --no-open
  hybridlap view batch_out/gear_grid#best --out grid.html
"""


def build_parser() -> argparse.ArgumentParser:
    """Build the ``hybridlap view`` argument parser."""
    p = Parser(prog=PROG, formatter_class=argparse.RawDescriptionHelpFormatter,
               description="Write one self-contained interactive HTML page (works offline) "
                           "of laps: speed, time delta, gear, rpm, forces, friction-ellipse "
                           "usage and battery energy against distance, the track map "
                           "coloured by speed, the GGV, a table of the runs and a batch's "
                           "lap-time map; open it in a browser.",
               epilog=EPILOG)
    p.add_argument("runs", nargs="*", metavar="RUN", help="a results folder or a lap to "
                   "solve now (see below)")
    p.add_argument("--vehicle", metavar="NAME|PATH", default=None,
                   help="with --track: also solve this car now (bundled name or TOML file)")
    p.add_argument("--track", metavar="NAME|PATH", default=None,
                   help="with --vehicle: the circuit of the lap solved now")
    p.add_argument("--solver", choices=("qss", "ocp"), default="qss",
                   help="method of the lap solved now (default qss)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter of the --vehicle car, in file units; "
                        "repeatable")
    p.add_argument("--ds", type=positive_number, default=None, metavar="M",
                   help="track spacing (m) of the lap solved now (OCP default 2)")
    p.add_argument("--task", default=None, metavar="KEY",
                   help="the task (key prefix, or 'best') of a batch folder given without "
                        "#KEY")
    p.add_argument("--out", default=DEFAULT_OUT, metavar="HTML",
                   help=f"the page to write (default {DEFAULT_OUT})")
    p.add_argument("--title", default=None, help="the page's title")
    p.add_argument("--no-open", action="store_true", help="do not open a browser")
    return p


def open_page(path: Path) -> bool:
    """Open ``path`` in a browser; return whether one was found (never raises)."""
    try:
        return bool(webbrowser.open(path.resolve().as_uri()))
    except Exception:  # noqa: BLE001 - no browser, or a broken one: the page is written
        return False


def run(args: argparse.Namespace) -> int:
    """Load the runs, write the page and open it; return the exit status."""
    from . import page
    from .runs import View, load, solve_run

    if (args.vehicle is None) != (args.track is None):
        raise InputError("give --vehicle and --track together", "--vehicle"
                         if args.vehicle is None else "--track")
    if not args.runs and args.vehicle is None:
        raise UsageError(f"give at least one RUN, or --vehicle and --track (see "
                         f"'{PROG} --help')")
    views: list[View] = []
    for spec in args.runs:
        try:
            views.append(load(spec, task=args.task))
        except InputError as exc:  # name the RUN, whatever the inner file was
            if spec in str(exc):
                raise
            raise InputError(str(exc), f"RUN {spec}") from None
    if args.vehicle is not None:
        views.append(View(runs=[solve_run(args.solver, args.vehicle, args.track,
                                          parse_sets(args.set), ds=args.ds)]))
    runs = [r for v in views for r in v.runs]
    for r in runs:  # two folders both named 'out': label them by their source instead
        if sum(q.label == r.label for q in runs) > 1:
            r.label = r.source
    grids = [g for v in views for g in v.grids]
    title = args.title or "hybridlap view: " + ", ".join(args.runs or [
        f"{args.solver}:{args.vehicle}@{args.track}"])
    out = page(runs, args.out, grids, title=title)
    print(f"wrote {out}")
    for r in runs:
        if not r.has_lap:
            print(f"{PROG}: note: {r.label}: no lap to plot ({r.status})", file=sys.stderr)
    if not args.no_open and not open_page(out):
        print(f"{PROG}: no browser found; open {out.resolve().as_uri()}", file=sys.stderr)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``hybridlap view``.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments after ``view``; default ``sys.argv[1:]``.

    Returns
    -------
    int
        0 when the page was written, 2 for a bad RUN or option (one line on stderr).
    """
    args_list = list(sys.argv[1:] if argv is None else argv)
    try:
        try:
            args = build_parser().parse_args(args_list)
        except SystemExit as exc:  # --help
            return int(exc.code or 0) if not isinstance(exc.code, str) else 2
        return run(args)
    except (InputError, UsageError) as exc:
        print(f"hybridlap: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("hybridlap: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
