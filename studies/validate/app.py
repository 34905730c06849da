"""Validation: OCP against QSS, and both against exact answers, as a report.

``python -m studies.validate`` runs every check below and writes to ``--out`` (default
``results/validate/``):

* ``checks.csv``: one row per check: ``category, name, measured, tolerance, unit, status,
  detail``; ``status`` is ``pass``, ``fail``, ``info`` (reported against public figures,
  not pass/fail) or ``skipped`` (with the reason; never a pass);
* ``report.md`` with the summary table, one section per category and its figures
  (``*.png``); ``plausibility.csv`` (every lap's plausibility measures) and
  ``reference_<circuit>.csv`` (the OCP reference trajectories that were checked).

Categories (``--only`` selects some, comma-separated):

``exact``
    steady circles (with and without downforce), 75 m from rest and the time to top
    speed against ``brentq`` / ``solve_ivp`` on the same force law, QSS and OCP;
``qss_ocp``
    QSS against OCP at zero width on the bundled closed circuits, the mesh convergence
    table, the racing-line gain with width, and QSS re-run along the OCP path;
``energy``
    the work-energy balance of every lap, and the battery and fuel balances against
    the totals each lap reports;
``fs_sanity``
    the paper car on the Formula Student acceleration and skidpad, next to public times;
``logged``
    the imported Paul Ricard logged lap against its logged lateral acceleration / v^2;
``plausibility``
    speed, friction, engine and motor limits, time and energy signs on every lap;
``reference``
    the OCP reference-trajectory export: t(s) from v(s), and the line inside the edges.

``--quick`` (CI, under 3 minutes) runs every kind of check on coarser meshes and fewer
circuits. Exit status: 0 if no check failed, 1 if any failed, 2 for bad arguments or an
unwritable output folder.
"""

from __future__ import annotations

import argparse
import csv
import datetime as _dt
import math
import os
import platform
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hybridlap.errors import InputError
from hybridlap.options import STUDY_RUN_FILES, add_force, prepare_out
from hybridlap.options import Parser as _Parser
from hybridlap.options import UsageError as _UsageError
from hybridlap.provenance import write_run_json
from hybridlap.sysinfo import cpu_model

from .checks import CATEGORIES
from .core import (
    CORNER_CAR,
    FAIL,
    FULL,
    INFO,
    PASS,
    QUICK,
    SKIPPED,
    Check,
    Context,
    Settings,
    eprint,
)

PROG = "python -m studies.validate"
DEFAULT_OUT = "results/validate"
CSV_COLUMNS = ("category", "name", "measured", "tolerance", "unit", "status", "detail")
REPORT = "report.md"
CHECKS = "checks.csv"


def parse_only(values: Sequence[str] | None) -> list[str]:
    """Return the selected categories, in report order, from ``--only`` values.

    Raises
    ------
    _UsageError
        For an unknown category name.
    """
    if not values:
        return list(CATEGORIES)
    want: set[str] = set()
    for v in values:
        for name in (x.strip() for x in v.split(",")):
            if not name:
                continue
            if name not in CATEGORIES:
                raise _UsageError(f"--only: unknown category {name!r}; expected any of "
                                  f"{', '.join(CATEGORIES)}")
            want.add(name)
    if not want:
        raise _UsageError("--only: no category given")
    return [c for c in CATEGORIES if c in want]


def _jobs(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected at least 1 job, got {v}")
    return v


def build_parser() -> argparse.ArgumentParser:
    """Return the command-line parser."""
    p = _Parser(prog=PROG, description=__doc__,
                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=DEFAULT_OUT, metavar="DIR",
                   help=f"output folder (default {DEFAULT_OUT}/)")
    p.add_argument("--quick", action="store_true",
                   help="coarser meshes and fewer circuits, every kind of check (CI)")
    p.add_argument("--only", action="append", default=None, metavar="CATEGORY[,...]",
                   help=f"run only these categories: {', '.join(CATEGORIES)}")
    p.add_argument("--jobs", type=_jobs, default=min(2, os.cpu_count() or 1), metavar="N",
                   help="worker processes for the OCP solves (default: 2, or 1 on one core)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    add_force(p)
    return p


@dataclass
class Run:
    """The outcome of a validation run."""

    checks: list[Check]
    context: Context
    categories: list[str]
    quick: bool
    wall_s: float = 0.0
    timings: dict[str, float] = field(default_factory=dict)
    cpu_s: float = math.nan
    load_start: tuple[float, float, float] | None = None
    load_end: tuple[float, float, float] | None = None

    @property
    def failed(self) -> list[Check]:
        """The failed checks."""
        return [c for c in self.checks if c.status == FAIL]

    def count(self, status: str) -> int:
        """Return the number of checks with ``status``."""
        return sum(c.status == status for c in self.checks)


def run(categories: Sequence[str], settings: Settings, out: Path, jobs: int = 1,
        log: bool = True) -> Run:
    """Plan the laps of the selected categories, solve them, run the checks.

    Parameters
    ----------
    categories : sequence of str
        Category names (keys of :data:`hybridlap.studies.validate.checks.CATEGORIES`).
    settings : Settings
        :data:`FULL` or :data:`QUICK` (or a custom one).
    out : Path
        Output folder (must exist): figures and CSVs are written there.
    jobs : int
        Worker processes for OCP solves.
    log : bool
        Print progress lines to stderr.

    Returns
    -------
    Run
        The checks (a check that raised becomes a failed row naming the exception).
    """
    t0 = time.perf_counter()
    cpu0 = _cpu_seconds()
    load0 = _loadavg()
    say = eprint if log else (lambda msg: None)
    ctx = Context(settings, out, jobs=jobs, log=say, selected=categories)
    timings: dict[str, float] = {}
    checks: list[Check] = []
    reqs = []
    for name in categories:
        try:
            reqs += CATEGORIES[name].plan(ctx)
        except Exception as exc:  # a broken category must not hide the others
            checks.append(Check(name, "planning", math.nan, "-", FAIL, "-",
                                f"{type(exc).__name__}: {exc}"))
    n_ocp = len({r.key for r in reqs if r.solver == "ocp"})
    say(f"{PROG}: {len({r.key for r in reqs})} laps to solve ({n_ocp} OCP, jobs={jobs})")
    ts = time.perf_counter()
    ctx.run_planned(reqs)
    timings["solve"] = time.perf_counter() - ts
    for name in categories:
        tc = time.perf_counter()
        say(f"{PROG}: checking {name}")
        try:
            checks += CATEGORIES[name].check(ctx)
        except Exception as exc:
            import traceback

            traceback.print_exc()
            checks.append(Check(name, "checks raised", math.nan, "-", FAIL, "-",
                                f"{type(exc).__name__}: {exc}"))
        timings[name] = time.perf_counter() - tc
    return Run(checks, ctx, list(categories), settings.quick, time.perf_counter() - t0,
               timings, _cpu_seconds() - cpu0, load0, _loadavg())


def _cpu_seconds() -> float:
    """CPU time (s) of this process and its finished children (the OCP workers)."""
    try:
        import resource
    except ImportError:  # pragma: no cover - not on Windows
        return time.process_time()
    me = resource.getrusage(resource.RUSAGE_SELF)
    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + ch.ru_utime + ch.ru_stime


def _loadavg() -> tuple[float, float, float] | None:
    """Return the 1, 5 and 15 minute load averages, if the platform has them."""
    try:
        return os.getloadavg()
    except (AttributeError, OSError):  # pragma: no cover - not on Windows
        return None


def machine_line(r: Run) -> str:
    """One line on the machine and its load during the run."""
    def la(x: tuple[float, float, float] | None) -> str:
        return "n/a" if x is None else " / ".join(f"{v:.2f}" for v in x)

    return (f"Machine: {os.cpu_count()} logical cores ({cpu_model()}), Python "
            f"{platform.python_version()}, {platform.system()}; load average (1 / 5 / 15 "
            f"min) {la(r.load_start)} at the start, {la(r.load_end)} at the end (other jobs "
            "shared the machine when the load exceeds the workers' count, which inflates the "
            "wall time).")


def write_checks_csv(checks: Sequence[Check], path: Path) -> Path:
    """Write ``checks.csv`` (see :data:`CSV_COLUMNS`)."""
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(CSV_COLUMNS)
        for c in checks:
            w.writerow([c.category, c.name, f"{c.measured:.6g}", c.tolerance, c.unit, c.status,
                        c.detail])
    return path


def _md(text: str) -> str:
    return str(text).replace("|", "\\|")


def _val(c: Check) -> str:
    return "-" if math.isnan(c.measured) else f"{c.measured:.4g}"


def _worst(checks: Sequence[Check], *words: str, lowest: bool = False) -> float:
    """Return the largest (or lowest) pass/fail value of checks naming all ``words``."""
    vals = [c.measured for c in checks if all(w in c.name for w in words)
            and c.status in (PASS, FAIL) and not math.isnan(c.measured)]
    if not vals:
        return math.nan
    return min(vals) if lowest else max(vals)


def _g(x: float, fmt: str = ".1e") -> str:
    return "-" if math.isnan(x) else format(x, fmt)


def key_figures(category: str, checks: Sequence[Check]) -> str:
    """Return one line of a category's key numbers, from its checks (worst cases)."""
    c = [x for x in checks if x.category == category]
    w = _worst
    if category == "exact":
        return (f"circles: QSS {_g(w(c, 'circle', 'QSS'))}, OCP {_g(w(c, 'circle', 'OCP'))}; "
                f"75 m: QSS {_g(w(c, 'from rest', 'QSS time'))}, OCP "
                f"{_g(w(c, 'from rest', 'OCP time'))}; time to top speed: QSS "
                f"{_g(w(c, 'top speed', 'QSS'))}, OCP {_g(w(c, 'top speed', 'OCP'))} "
                "(relative errors)")
    if category == "qss_ocp":
        lo, hi = w(c, "racing line", lowest=True), w(c, "racing line")
        return (f"zero-width OCP-QSS gap <= {_g(w(c, 'zero width'))} over "
                f"{sum('zero width' in x.name for x in c)} circuit laps; racing-line gain "
                f"{_g(100 * lo, '.1f')}-{_g(100 * hi, '.1f')} %; QSS along the OCP path "
                f"{_g(w(c, 'QSS along the OCP path'))}")
    if category == "energy":
        return (f"work-energy (OCP) {_g(w(c, 'work-energy', 'OCP'))}; battery "
                f"{_g(w(c, 'battery energy'))}; fuel {_g(w(c, 'fuel energy'))} (relative)")
    if category == "fs_sanity":
        acc = [x for x in c if x.status == INFO and x.name.endswith("paper, QSS")]
        sk = [x for x in c if x.status == INFO and "OCP racing line" in x.name]
        a = f"75 m {acc[0].measured:.2f} s (public 3.816-5.857 s)" if acc else ""
        k = f"; skidpad {sk[0].measured:.2f} s (public 4.974 s)" if sk else ""
        return a + k + " (reported, not pass/fail)"
    if category == "logged":
        return f"curvature vs a_y/v^2: correlation {_g(w(c, 'a_y / v^2', 'correlation'), '.3f')}"
    if category == "plausibility":
        return (f"friction-ellipse usage - 1 <= {_g(w(c, 'friction-ellipse'))}; limits "
                f"exceeded by <= {_g(max(w(c, 'engine force'), w(c, 'motor force')))} m g")
    if category == "reference":
        return (f"t(s) from v(s): {_g(w(c, 't(s) from v(s)'))}; smallest clearance "
                f"{_g(w(c, 'inside the track edges', lowest=True), '.2f')} m")
    return ""


def summary_table(r: Run) -> list[str]:
    """Return the per-category summary (markdown): counts by status, key figures."""
    lines = ["| category | checks | pass | fail | info | skipped | key figures (worst) |",
             "|---|---|---|---|---|---|---|"]
    for name in r.categories:
        rows = [c for c in r.checks if c.category == name]
        n = {s: sum(c.status == s for c in rows) for s in (PASS, FAIL, INFO, SKIPPED)}
        fail = f"**{n[FAIL]}**" if n[FAIL] else "0"
        lines.append(f"| {CATEGORIES[name].title} | {len(rows)} | {n[PASS]} | {fail} | "
                     f"{n[INFO]} | {n[SKIPPED]} | {_md(key_figures(name, r.checks))} |")
    lines.append(f"| **total** | {len(r.checks)} | {r.count(PASS)} | {r.count(FAIL)} | "
                 f"{r.count(INFO)} | {r.count(SKIPPED)} | |")
    return lines


def regime_lines(r: Run) -> list[str]:
    """Return the report's *Two regimes* section (markdown), or none if not used.

    The paper car at its own gearing (held at the motor's speed cap on most of each
    circuit) next to the corner-limited gearing the exact, mesh and path checks also run
    at (:func:`studies.validate.core.corner_gearing`).

    Parameters
    ----------
    r : Run
        The run.
    """
    cg = r.context.corner_chosen
    if cg is None:
        return []
    return [
        "## Two regimes", "",
        "At its own gearing the paper car is held at its motor's speed cap on most of every "
        "circuit, so checks there mostly test the cap. The circles, straights, mesh "
        "convergence, zero-width and path checks therefore also run at a corner-limited "
        f"gearing, `{CORNER_CAR}`: {cg.method} on `{cg.track}` (QSS, flying laps"
        + ("" if cg.method == "fixed" else
           f", from a {r.context.settings.corner_fd_grid[2]} x "
           f"{r.context.settings.corner_mr_grid[2]} log-spaced grid over final drive "
           f"{r.context.settings.corner_fd_grid[0]:g}-{r.context.settings.corner_fd_grid[1]:g}"
           f" and motor ratio {r.context.settings.corner_mr_grid[0]:g}-"
           f"{r.context.settings.corner_mr_grid[1]:g}, {cg.evaluations} laps")
        + "); recorded in `run.json` (`corner_gearing`).", "",
        f"| gearing | final drive | motor ratio | top speed (m/s) | {cg.track} QSS lap (s) | "
        "share of the lap at the top speed |", "|---|---|---|---|---|---|",
        f"| own (`paper`) | {r.context.cars['paper'].driveline.final_drive:.4g} | "
        f"{r.context.cars['paper'].driveline.motor_ratio:.4g} | {cg.own_top_speed:.2f} | "
        f"{cg.own_lap_time:.3f} | {cg.own_capped_share:.0%} |",
        f"| corner-limited (`{CORNER_CAR}`) | {cg.final_drive:.4g} | {cg.motor_ratio:.4g} | "
        f"{cg.top_speed:.2f} | {cg.lap_time:.3f} | {cg.capped_share:.0%} |", ""]


def write_report(r: Run, out: Path, argv: Sequence[str]) -> Path:
    """Write ``report.md``: summary table, one section per category, timings."""
    cmd = " ".join([PROG, *argv])
    when = _dt.datetime.now().strftime("%Y-%m-%d %H:%M")
    nf = len(r.failed)
    verdict = "**all checks pass**" if not nf else f"**{nf} check{'s' if nf > 1 else ''} " \
        "failed**"
    lines = [
        "# hybridlap validation report", "",
        f"Generated by `{cmd}` on {when}: {r.count(PASS)} pass, {r.count(FAIL)} fail, "
        f"{r.count(INFO)} information, {r.count(SKIPPED)} skipped: {verdict}. Wall time "
        f"{r.wall_s:.0f} s, CPU time {r.cpu_s:.0f} s ({'quick' if r.quick else 'full'} run, "
        f"{r.context.jobs} OCP worker{'s' if r.context.jobs > 1 else ''}).", "",
        machine_line(r), "",
        "Regenerate with `python -m studies.validate` (full run; this run's wall and CPU "
        "times are above; `--out docs/validation` rewrites this committed copy) or "
        "`python -m studies.validate --quick` (CI: coarser meshes, fewer circuits, every "
        "kind of check). The exit status is non-zero if any check fails. "
        "Every row is in `checks.csv`: measured value, tolerance, pass or fail; "
        "*information* rows are reported against public figures and are not pass/fail; "
        "*skipped* rows are not passes.", "",
        "## Summary", "", *summary_table(r), "",
        *regime_lines(r),
        "## All checks", "",
        "| category | check | measured | tolerance | status |", "|---|---|---|---|---|",
    ]
    for c in r.checks:
        st = f"**{c.status}**" if c.status == FAIL else c.status
        unit = "" if c.unit in ("-", "") else f" {c.unit}"
        lines.append(f"| {c.category} | {_md(c.name)} | {_val(c)}{unit} | {_md(c.tolerance)} "
                     f"| {st} |")
    lines.append("")
    for name in r.categories:
        cat = CATEGORIES[name]
        lines += [f"## {cat.title} (`{name}`)", ""]
        lines += r.context.sections.get(name, [])
        rows = [c for c in r.checks if c.category == name]
        if rows:
            lines += ["| check | measured | tolerance | status | detail |",
                      "|---|---|---|---|---|"]
            for c in rows:
                unit = "" if c.unit in ("-", "") else f" {c.unit}"
                lines.append(f"| {_md(c.name)} | {_val(c)}{unit} | {_md(c.tolerance)} | "
                             f"{c.status} | {_md(c.detail)} |")
            lines.append("")
    lines += ["## Run time", "", "| phase | wall time (s) |", "|---|---|"]
    for k, v in r.timings.items():
        lines.append(f"| {'solving all laps' if k == 'solve' else 'checks: ' + k} | {v:.1f} |")
    lines += [f"| total | {r.wall_s:.1f} |", "", f"CPU time {r.cpu_s:.1f} s (this process and "
              "its OCP workers). " + machine_line(r), "",
              f"{len(r.context.laps)} laps solved; time inside the solvers "
              f"{r.context.solve_wall_s:.0f} s (summed over workers).", ""]
    path = out / REPORT
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


def main(argv: Sequence[str] | None = None) -> int:
    """Run the validation; return 0 if no check failed, 1 if any did, 2 on bad usage.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments (default ``sys.argv[1:]``); see ``--help``.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = build_parser().parse_args(argv)
        cats = parse_only(args.only)
        prepare_out(args.out, args.force, STUDY_RUN_FILES, create=False)
    except (_UsageError, InputError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"{PROG}: error: cannot create {out}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    r = run(cats, QUICK if args.quick else FULL, out, jobs=args.jobs, log=not args.quiet)
    try:
        write_checks_csv(r.checks, out / CHECKS)
        write_report(r, out, argv)
        cg = r.context.corner_chosen
        extra: dict[str, Any] = {"circuits": {
            name: {"length_m": float(tr.length), "points": int(tr.n), "closed": tr.closed}
            for name, tr in sorted(r.context.circuits.items())}}
        if cg is not None:
            extra["corner_gearing"] = cg.to_dict()
        # every car of the checks as loaded (the corner-limited one if the run chose it)
        write_run_json(out, PROG, args, vehicles=r.context.cars, extra=extra)
    except OSError as exc:
        print(f"{PROG}: error: cannot write to {out}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    if not args.quiet:
        print(f"{PROG}: {r.count(PASS)} pass, {r.count(FAIL)} fail, {r.count(INFO)} info, "
              f"{r.count(SKIPPED)} skipped in {r.wall_s:.0f} s; report {out / REPORT}")
        for c in r.failed:
            print(f"  FAIL [{c.category}] {c.name}: measured {c.measured:.6g}, "
                  f"tolerance {c.tolerance} ({c.detail})")
    return 1 if r.failed else 0


if __name__ == "__main__":
    sys.exit(main())
