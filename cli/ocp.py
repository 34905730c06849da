"""``hybridlap ocp``: one minimum-lap-time optimal-control lap from the command line.

::

    hybridlap ocp --vehicle paper --track paper_800m --free final_drive,motor_ratio --json
    hybridlap ocp --vehicle paper --track skidpad --out results/skidpad
    python -m ocp.cli --vehicle paper --track paper_800m --transcription radau --degree 3
    hybridlap ocp --vehicle paper --track paper_800m --battery-budget-kj 20 --json

Energy budgets (:mod:`ocp.budget`): ``--battery-budget-kj X`` caps the lap's net battery
energy (kJ, negative: the lap must charge the battery), ``--charge-sustaining`` holds it at
0, ``--fuel-budget-g X`` caps the fuel (g). They are converted to SI (J, kg) here.

``--out DIR`` writes:

- ``channels.csv``: every channel of the lap along ``s``, each header with its unit
  (``s_m, v_mps, engine_speed_rpm, ...``: :data:`hybridlap.result.FILE_COLUMNS`);
- ``reference.csv``: the servo's reference trajectory, columns ``s_m, t_s, x_m, y_m,
  v_mps, n_m, psi_rad``;
- ``summary.json``: the ``--json`` object plus ``column_units`` (CSV column -> unit);
- ``track_map.png``, ``speed.png``, ``torque_split.png`` (:mod:`ocp.plots`).

Exit status: 0 on success; 1 if the solver did not find a lap (the JSON is still printed,
with ``success`` false and the status); 2 for bad input, with one line
``hybridlap: error: ...`` on stderr; 130 on Ctrl-C (SIGINT), which ends the solve at once
(no recovery, no lap, nothing written).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hybridlap.errors import InputError
from hybridlap.options import Parser as _Parser
from hybridlap.options import UsageError as _UsageError
from hybridlap.options import (
    add_car_options,
    add_force,
    add_output_options,
    finite_number,
    jsonable,
    nonneg_number,
    parse_sets,
    positive_number,
    prepare_out,
    whole_number,
)
from hybridlap.params import RATIO_ALIASES, RATIO_PATHS
from hybridlap.provenance import write_run_json
from hybridlap.result import REFERENCE_COLUMNS, reference_frame
from hybridlap.smoothing import OPTION_HELP as SMOOTHING_HELP
from hybridlap.smoothing import parse_option

from .app import PROG, _one_line, _track_record

#: short names accepted by ``--free`` (the model's, as ``ocp.solve`` takes them)
FREE_ALIASES = RATIO_ALIASES

#: keys always present in the ``--json`` object
JSON_KEYS = ("lap_time_s", "success", "status", "message", "iterations", "solve_time_s",
             "qss_lap_time_s", "final_drive", "motor_ratio", "top_speed_mps", "min_speed_mps",
             "n_points", "transcription", "attempts", "battery_net_j", "battery_used_j",
             "battery_regen_j", "fuel_mass_kg")

#: energy totals copied into the ``--json`` object (None when the lap failed)
ENERGY_KEYS = ("battery_net_j", "battery_used_j", "battery_regen_j", "fuel_mass_kg")

#: columns of ``reference.csv``: (column, channel)

_count = whole_number(10, what="a number of mesh points")
_degree = whole_number(1, 9, what="a degree")


def parse_free(text: str | None) -> tuple[str, ...]:
    """Parse ``--free`` into dotted parameter paths.

    Parameters
    ----------
    text : str or None
        Comma-separated names: short (``final_drive``, ``motor_ratio``) or dotted
        (``driveline.final_drive``, ``driveline.motor_ratio``).

    Returns
    -------
    tuple of str
        Dotted paths, without repeats, in the order given.

    Raises
    ------
    InputError
        For an unknown name or an empty item.
    """
    if text is None:
        return ()
    out: list[str] = []
    for item in text.split(","):
        name = item.strip()
        path = FREE_ALIASES.get(name, name)
        if path not in RATIO_PATHS:
            expected = ", ".join(list(FREE_ALIASES) + list(RATIO_PATHS))
            raise InputError(f"cannot free {name!r}; expected a comma-separated list of "
                             f"{expected}", "--free")
        if path not in out:
            out.append(path)
    return tuple(out)


def build_parser() -> argparse.ArgumentParser:
    """Build the ``hybridlap ocp`` argument parser."""
    p = _Parser(prog=f"{PROG} ocp",
                description="Minimum-lap-time optimal control (CasADi, Ipopt) of one lap, "
                            "with the racing line and optionally the gear ratios.")
    add_car_options(p)
    p.add_argument("--track", required=True, metavar="NAME|PATH",
                   help="bundled circuit name (see 'hybridlap track list') or track file")
    p.add_argument("--free", default=None, metavar="K1,K2",
                   help="optimise these ratios with the lap: final_drive, motor_ratio "
                        "(or driveline.final_drive, driveline.motor_ratio)")
    p.add_argument("--zero-width", action="store_true",
                   help="pin the car to the centreline (no racing line): the QSS problem")
    p.add_argument("--transcription", choices=("trapezoidal", "radau"),
                   default="trapezoidal", help="collocation scheme (default trapezoidal)")
    p.add_argument("--degree", type=_degree, default=None, metavar="D",
                   help="collocation points per interval for radau (default 3)")
    mesh = p.add_mutually_exclusive_group()
    mesh.add_argument("--n", type=_count, default=None, metavar="N",
                      help="mesh points (the track is resampled to N points)")
    mesh.add_argument("--ds", type=positive_number, default=None, metavar="M",
                      help="mesh spacing (m, default 1): the track is loaded at this "
                           "spacing as 'hybridlap qss --ds' loads it")
    p.add_argument("--start", choices=("flying", "standing"), default=None,
                   help="flying lap (periodic; default on closed tracks) or standing "
                        "start (default on open ones; a closed circuit is then cut open "
                        "at its start line)")
    p.add_argument("--v0", type=nonneg_number, default=None, metavar="M_S",
                   help="start speed (m/s) of a standing/open lap (default 0)")
    p.add_argument("--battery-budget-kj", type=finite_number, default=None, metavar="KJ",
                   help="cap on the lap's net battery energy (kJ; negative: charge the "
                        "battery by that much)")
    p.add_argument("--charge-sustaining", action="store_true",
                   help="net battery energy 0 over the lap (not with --battery-budget-kj)")
    p.add_argument("--fuel-budget-g", type=nonneg_number, default=None, metavar="G",
                   help="cap on the lap's fuel (g, >= 0)")
    add_output_options(p, out_help="write channels.csv, reference.csv, summary.json, "
                                   "run.json and figures to DIR")
    add_force(p)
    p.add_argument("--verbose", action="store_true", help="show Ipopt's iteration log")
    p.add_argument("--smoothing", default=None, metavar="M|auto", help=SMOOTHING_HELP)
    return p


#: mesh spacing (m) without ``--n`` or ``--ds``
DEFAULT_DS = 1.0


def _mesh(name: str, n: int | None, ds: float | None, smoothing: Any = None) -> Any:
    """Load the track ``name`` on the OCP's mesh: ``n`` points, or spacing ``ds``.

    With a spacing (``--ds``, default :data:`DEFAULT_DS`) the track is loaded as
    ``hybridlap qss --ds`` loads it (``load_track(name, ds=ds)``: a segment list sampled
    segment by segment, each corner whole), so the OCP's mesh and its comparison QSS lap
    are the ones ``hybridlap qss`` gives with the same arguments. ``--n`` resamples the
    track as loaded by default to exactly ``n`` points. ``smoothing`` is passed to the
    loader (``--smoothing``).
    """
    from hybridlap import load_track

    if n is not None:
        track = load_track(name, smoothing=smoothing)
        return track.resample(track.length / (n if track.closed else n - 1))
    return load_track(name, ds=DEFAULT_DS if ds is None else ds, smoothing=smoothing)


def open_lap(track: Any) -> Any:
    """Return a closed track as an open lap from its start line back to it.

    ``ocp.solve`` solves a closed track as a periodic flying lap; a standing start on a
    closed circuit is the same lap cut open, with the start point repeated at the end
    (``s = length``).
    """
    from dataclasses import replace

    import numpy as np

    if not track.closed:
        return track

    def wrap(a: Any) -> Any:
        return np.append(a, a[0])

    return replace(track, s=np.append(track.s, track.length), kappa=wrap(track.kappa),
                   w_left=wrap(track.w_left), w_right=wrap(track.w_right), x=wrap(track.x),
                   y=wrap(track.y), closed=False)


def ocp_summary(result: Any, transcription: str) -> dict[str, Any]:
    """Return the ``--json`` object of an OCP lap.

    Parameters
    ----------
    result : LapResult
        The OCP lap (successful or not).
    transcription : str
        The transcription's description (e.g. ``"Radau(degree=3)"``), used when the
        result's stats do not carry it.

    Returns
    -------
    dict
        At least the keys of :data:`JSON_KEYS`: ``lap_time_s`` (s, None unless
        ``success``), ``iterations``, ``solve_time_s`` (s), ``qss_lap_time_s`` (s, QSS on
        the centreline at the same ratios), ``final_drive``, ``motor_ratio`` (-),
        ``top_speed_mps``, ``min_speed_mps`` (m/s), ``n_points``, ``transcription`` and
        ``attempts`` (the solver's recovery log), and the energy totals
        ``battery_net_j``, ``battery_used_j``, ``battery_regen_j`` (J) and
        ``fuel_mass_kg`` (kg), and ``objective_s`` (s, the scaled objective: lap time
        plus the small regularisation). Non-finite numbers are None.
    """
    st = result.stats
    ok = bool(result.success)
    out = dict(result.summary())
    out.update({
        "success": ok,
        "status": result.status,
        "message": result.message,
        "lap_time_s": float(result.lap_time) if ok else None,
        "iterations": st.get("iterations"),
        "solve_time_s": st.get("solve_time_s"),
        "qss_lap_time_s": st.get("qss_lap_time_s"),
        "final_drive": result.params.get("final_drive"),
        "motor_ratio": result.params.get("motor_ratio"),
        "top_speed_mps": float(result.top_speed) if ok else None,
        "min_speed_mps": float(result.min_speed) if ok else None,
        "n_points": st.get("n_points", out.get("n_points")),
        "transcription": st.get("transcription", transcription),
        "attempts": list(st.get("attempts", [])),
    })
    out.update({k: (st.get(k) if ok else None) for k in ENERGY_KEYS})
    if "objective" in out:  # the solver's objective, in seconds: the key names its unit
        out["objective_s"] = out.pop("objective")
    return jsonable(out)


def write_outputs(result: Any, qss_result: Any, track: Any, summary: dict[str, Any],
                  out: Path) -> list[Path]:
    """Write the CSVs, the summary and the figures of a lap into ``out``.

    Parameters
    ----------
    result : LapResult
        The OCP lap.
    qss_result : LapResult or None
        QSS on the centreline at the same ratios (for the speed figure).
    track : Track
        The track as meshed (with its real widths).
    summary : dict
        The ``--json`` object.
    out : Path
        Output directory (created).

    Returns
    -------
    list of Path
        The files written. A failed lap writes ``summary.json`` only.

    Raises
    ------
    InputError
        If the directory or a file cannot be written.
    """
    from hybridlap.ocp import plots

    from hybridlap.plots import track_map
    from hybridlap.result import channels_frame

    written: list[Path] = []
    try:
        out.mkdir(parents=True, exist_ok=True)
        units: dict[str, str] = {}
        if result.success and len(result.channels.get("s", [])):
            frame = channels_frame(result)
            units = dict(frame.attrs["units"])
            frame.to_csv(out / "channels.csv", index=False)
            written.append(out / "channels.csv")
            reference_frame(result).to_csv(out / "reference.csv", index=False)
            written.append(out / "reference.csv")
            written.append(track_map(result, track, out / "track_map.png"))
            written.append(plots.speed_trace(result, qss_result, out / "speed.png"))
            written.append(plots.torque_split(result, out / "torque_split.png"))
        body = dict(summary, column_units=units)
        (out / "summary.json").write_text(json.dumps(body, indent=2, allow_nan=False) + "\n",
                                          encoding="utf-8")
        written.append(out / "summary.json")
    except OSError as exc:
        raise InputError(f"cannot write output: {exc.strerror or exc}", str(out),
                         "--out") from None
    return written


def _print_text(s: dict[str, Any], track: Any, start: str, width: bool) -> None:
    def num(v: Any, fmt: str, unit: str = "") -> str:
        return "n/a" if v is None else format(v, fmt) + unit

    print(f"vehicle       {s.get('vehicle', '')}")
    print(f"track         {track.name} ({track.length:.1f} m, "
          f"{'closed' if track.closed else 'open'}, {track.n} points"
          f"{'' if width else ', zero width'})")
    print(f"start         {start}")
    print(f"method        {s['transcription']}")
    free = s.get("free") or "none"
    print(f"gearing       final drive {num(s['final_drive'], '.4g')}, motor ratio "
          f"{num(s['motor_ratio'], '.4g')} (free: {free})")
    print(f"lap time      {num(s['lap_time_s'], '.3f', ' s')}")
    print(f"QSS lap       {num(s['qss_lap_time_s'], '.3f', ' s')} (centreline, same ratios)")
    print(f"speed         {num(s['min_speed_mps'], '.2f')} to "
          f"{num(s['top_speed_mps'], '.2f', ' m/s')}")
    print(f"solver        {num(s['iterations'], 'd')} iterations, "
          f"{num(s['solve_time_s'], '.2f', ' s')} (build {num(s.get('build_time_s'), '.2f')} s)"
          f", {len(s['attempts'])} attempt(s)")
    if s.get("battery_net_j") is not None:
        print(f"battery       net {s['battery_net_j'] / 1e3:.2f} kJ (used "
              f"{s['battery_used_j'] / 1e3:.2f}, regenerated {s['battery_regen_j'] / 1e3:.2f})"
              f", fuel {s['fuel_mass_kg'] * 1e3:.2f} g")
    print(f"status        {s['status']}: {s['message']}")


def run(args: argparse.Namespace) -> int:
    """Solve one OCP lap from parsed arguments; print and write the results."""
    from hybridlap.ocp.problem import SolverOptions
    from hybridlap.ocp.solver import solve
    from hybridlap.ocp.transcription import Radau, Trapezoidal

    from hybridlap import load_vehicle, qss

    free = parse_free(args.free)
    if args.degree is not None and args.transcription != "radau":
        raise InputError("--degree applies to --transcription radau only", "--degree")
    method = Radau(args.degree or 3) if args.transcription == "radau" else Trapezoidal()
    veh = load_vehicle(args.vehicle, overrides=parse_sets(args.set))
    smoothing = parse_option(args.smoothing, "--smoothing", None)
    track = _mesh(args.track, args.n, args.ds, smoothing)
    start = args.start or ("flying" if track.closed else "standing")
    if args.v0 is not None and start == "flying":
        raise InputError("--v0 applies to a standing start (a flying lap is periodic)",
                         "--v0")
    if start == "standing":
        track = open_lap(track)
    width = not args.zero_width
    if args.charge_sustaining and args.battery_budget_kj is not None:
        raise InputError("give either --battery-budget-kj or --charge-sustaining, not both",
                         "--charge-sustaining")
    battery = None if args.battery_budget_kj is None else args.battery_budget_kj * 1e3  # J
    fuel = None if args.fuel_budget_g is None else args.fuel_budget_g * 1e-3  # kg
    if args.out is not None:
        prepare_out(args.out, args.force)
    result = solve(veh, track, free=free, transcription=method, width=width, n=None, ds=None,
                   start=start, v0=args.v0, options=SolverOptions(verbose=args.verbose),
                   battery_budget=battery, charge_sustaining=args.charge_sustaining,
                   fuel_budget=fuel)
    summary = ocp_summary(result, repr(method))
    summary.setdefault("start", start)
    summary.setdefault("free", ",".join(free))
    summary.setdefault("width", width)
    written: list[Path] = []
    if args.out is not None:
        qres = None
        if result.success:  # the comparison lap (stats["qss_lap_time_s"]), with channels
            at = veh.with_({"driveline.final_drive": result.params["final_drive"],
                            "driveline.motor_ratio": result.params["motor_ratio"]})
            qres = qss.solve(at, track, start=start, v0=args.v0 or None)
        written = write_outputs(result, qres, track, summary, Path(args.out))
        written.append(write_run_json(args.out, "hybridlap ocp", args, {"vehicle": veh},
                                      {"track": _track_record(track)}))
    if args.json:
        print(json.dumps(summary, allow_nan=False))
    else:
        _print_text(summary, track, start, width)
        for p in written:
            print(f"wrote {p}")
    if not result.success:
        print(f"{PROG}: ocp failed: {result.status}: {_one_line(result.message)}",
              file=sys.stderr)
        return 1
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``hybridlap ocp``.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments after ``ocp``; default ``sys.argv[1:]``.

    Returns
    -------
    int
        0 on success, 1 if the solver found no lap, 2 for bad input.
    """
    args_list = list(sys.argv[1:] if argv is None else argv)
    try:
        parser = build_parser()
        try:
            args = parser.parse_args(args_list)
        except SystemExit as exc:  # --help
            return int(exc.code or 0) if not isinstance(exc.code, str) else 2
        return run(args)
    except (InputError, _UsageError) as exc:
        print(f"{PROG}: error: {_one_line(str(exc))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())


__all__ = ["ENERGY_KEYS", "FREE_ALIASES", "JSON_KEYS", "REFERENCE_COLUMNS", "build_parser", "main",
           "ocp_summary", "open_lap", "parse_free", "reference_frame", "write_outputs"]
